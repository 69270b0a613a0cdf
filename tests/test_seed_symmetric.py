"""Hint-free seeding of a symmetric body (a 5 x 4 dot grid) by exact projection.

Two cameras look at the grid; the candidates are the exact projections (plus 0.1 px noise and a
few false candidates). Reference: the true ``T_car_from_body`` the projections were made with,
near the identity, so the nearest-to-car-axes convention must reproduce the true labelling in
both cameras (every target predicted within 0.5 px of its own true projection). Hints, when
given, must decide instead; the car itself has no reference frame and is refused. Units px, mm.
"""

from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from mdh_core.geometry.camera import project_points
from mdh_core.geometry.transforms import (
    apply_transform,
    invert_transform,
    transform_from,
)
from mdh_core.track.identify import choose_nearest_car_axes, search_owner_pose

#: A target's prediction must lie this close to its true projection, px.
LABEL_TOL_PX = 0.5

K = np.array([[1400.0, 0, 512.0], [0, 1400.0, 512.0], [0, 0, 1]])
DIST = np.array([-0.12, 0.05, 0.0005, -0.0003, 0.0])
CAM = SimpleNamespace(K=K, dist=DIST, image_size=(1024, 1024))
# grid in the body frame, measured in place (the body frame near the car's): an upright panel in
# the x-z plane facing -y, ids P01..P20 column by column (x over 5 columns, z over 4 rows)
GRID_MM = np.array([(x, 0.0, z) for x in np.arange(5) * 50.0 - 100.0 for z in np.arange(4) * 50.0 - 75.0])
IDS = [f"P{i + 1:02d}" for i in range(len(GRID_MM))]
BODY = SimpleNamespace(ids=IDS, xyz_mm=GRID_MM)
#: The half turn about the grid's normal through its centre maps target i to target 19 - i.
HALF_TURN = {IDS[i]: IDS[len(IDS) - 1 - i] for i in range(len(IDS))}


def _T_cam_from_car(azimuth_deg):
    """A camera 1500 mm from the car point (0, 0, -700) mm, looking at it (car z up, camera y down)."""
    a = np.radians(azimuth_deg)
    centre = np.array([1500.0 * np.sin(a), -1500.0 * np.cos(a), -700.0])
    z = np.array([0.0, 0.0, -700.0]) - centre
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R_cam_from_car = np.stack([x, y, z])
    return transform_from(R_cam_from_car, -R_cam_from_car @ centre)


def _T_car_from_body(angle_about_normal_deg=6.0):
    """The body moved off its measured place: tilted 5 deg and turned about its normal (y)."""
    R_tilt = cv2.Rodrigues(np.radians([3.0, 0.0, -4.0]))[0]
    R_turn = cv2.Rodrigues(np.radians([0.0, angle_about_normal_deg, 0.0]))[0]
    return transform_from(R_tilt @ R_turn, [100.0, 0.0, -700.0])


def _candidates(T_cam_from_body, seed):
    rng = np.random.default_rng(seed)
    uv = project_points(apply_transform(T_cam_from_body, GRID_MM), K, DIST)
    false_uv = uv.mean(axis=0) + rng.uniform(-150.0, 150.0, (3, 2))         # false candidates near the grid
    cands = np.concatenate([uv + rng.normal(0, 0.1, uv.shape), false_uv])
    return cands[rng.permutation(len(cands))], dict(zip(IDS, uv))


def _labels_px(T, truth_uv, relabel=None):
    """Largest distance between each target's prediction with ``T`` and the true projection of
    the target it should be (``relabel[t]``, default itself), px."""
    pred = project_points(apply_transform(T, GRID_MM), K, DIST)
    return max(np.hypot(*(pred[i] - truth_uv[(relabel or {}).get(t, t)])) for i, t in enumerate(IDS))


@pytest.mark.parametrize("azimuths", [(-15.0, 15.0)])
def test_symmetric_body_is_labelled_identically_in_both_cameras(azimuths):
    T_car_from_body = _T_car_from_body()
    for k, az in enumerate(azimuths):
        T_cam_from_car = _T_cam_from_car(az)
        cands, truth_uv = _candidates(T_cam_from_car @ T_car_from_body, k)
        T, why, sym = search_owner_pose(cands, BODY, CAM, "panel", {}, T_cam_from_car)
        assert T is not None, why
        assert sym["labelled_by"] == "nearest_car_axes" and sym["n_fold"] == 4
        assert sym["angle_deg"] < 10.0 and sym["next_angle_deg"] > 170.0     # true rotation: ~8 deg
        assert _labels_px(T, truth_uv) < LABEL_TOL_PX
        T_car_from_body_est = invert_transform(T_cam_from_car) @ T
        assert np.abs(T_car_from_body_est[:3, 3] - T_car_from_body[:3, 3]).max() < 2.0     # mm


def test_hints_override_the_convention():
    T_car_from_body = _T_car_from_body()
    T_cam_from_car = _T_cam_from_car(10.0)
    cands, truth_uv = _candidates(T_cam_from_car @ T_car_from_body, 3)
    # one click says P01 is where the convention's P20 is: the lab's labelling is the half turn
    hints = {"P01": tuple(truth_uv[HALF_TURN["P01"]] + 0.7)}
    T, why, sym = search_owner_pose(cands, BODY, CAM, "panel", hints, T_cam_from_car)
    assert T is not None, why
    assert sym["labelled_by"] == "hints"
    assert _labels_px(T, truth_uv, HALF_TURN) < LABEL_TOL_PX
    # a click agreeing with the convention keeps it
    T, why, sym = search_owner_pose(cands, BODY, CAM, "panel", {"P07": tuple(truth_uv["P07"])}, T_cam_from_car)
    assert T is not None and sym["labelled_by"] == "hints" and _labels_px(T, truth_uv) < LABEL_TOL_PX


def test_equally_near_labellings_and_the_car_are_refused():
    T_cam_from_car = _T_cam_from_car(0.0)
    # turned 90 deg about its normal: the true and the half-turned labelling are both 90 deg off
    cands, _ = _candidates(T_cam_from_car @ _T_car_from_body(90.0), 4)
    T, why, sym = search_owner_pose(cands, BODY, CAM, "panel", {}, T_cam_from_car)
    assert T is None and sym is None and "hints" in why and "symmetric" in why
    # the car: no frame to refer to
    cands, _ = _candidates(T_cam_from_car @ _T_car_from_body(), 5)
    T, why, _ = search_owner_pose(cands, BODY, CAM, "car", {}, None)
    assert T is None and "symmetric" in why and "T_car_from_cam" in why


def test_irregular_body_has_no_symmetry_note():
    rng = np.random.default_rng(11)
    body = SimpleNamespace(ids=IDS, xyz_mm=GRID_MM + np.c_[rng.uniform(-15, 15, (20, 2)), np.zeros(20)])
    T_cam_from_car = _T_cam_from_car(0.0)
    T_cam_from_body = T_cam_from_car @ _T_car_from_body()
    uv = project_points(apply_transform(T_cam_from_body, body.xyz_mm), K, DIST)
    T, why, sym = search_owner_pose(uv, body, CAM, "panel", {}, T_cam_from_car)
    assert T is not None and sym is None, why
    assert np.abs(project_points(apply_transform(T, body.xyz_mm), K, DIST) - uv).max() < LABEL_TOL_PX


def test_nearest_car_axes_drops_options_seen_from_behind():
    T_cam_from_car = np.eye(4)
    front = transform_from(np.eye(3), [0.0, 0.0, 1000.0])                       # camera on the body's -z side
    flip = transform_from(np.diag([1.0, -1.0, -1.0]), [0.0, 0.0, 1000.0])      # camera on its +z side
    k, angles = choose_nearest_car_axes([front, flip], T_cam_from_car)
    assert k == 0 and angles[1] == pytest.approx(180.0)
    k, angles = choose_nearest_car_axes([front, flip], T_cam_from_car, front_normal_body=np.array([0.0, 0.0, 1.0]))
    assert k == 1 and np.isinf(angles[0])


def test_a_symmetric_visible_part_of_an_irregular_layout_is_ambiguous_with_a_clear_message():
    """One extra target far outside the image makes the layout irregular; the visible grid still
    fits two labellings: refused, and the message says so without 'N identified, 4 needed'."""
    body = SimpleNamespace(ids=IDS + ["P21"], xyz_mm=np.vstack([GRID_MM, [[3000.0, 0.0, 0.0]]]))
    T_cam_from_car = _T_cam_from_car(0.0)
    cands, _ = _candidates(T_cam_from_car @ _T_car_from_body(), 6)
    T, why, sym = search_owner_pose(cands, body, CAM, "panel", {}, T_cam_from_car)
    assert T is None and sym is None
    assert why.startswith("pose search: ambiguous: two poses that label the targets differently fit 20 and 20")
    assert "needed" not in why


def test_report_and_summary_say_up_to_symmetry(capsys):
    from mdh_core.cli.seed import print_seed_run
    from mdh_core.track.identify import CameraSeeding
    from mdh_core.track.seed_outputs import seeding_report

    msg = "identified up to symmetry (4-fold), labelled by the nearest-to-car-axes convention (...)"
    s = CameraSeeding("cam_0", 0, np.zeros((4, 4)), symmetry={"panel": {"n_fold": 4, "labelled_by": "nearest_car_axes",
                                                                        "message": msg}})
    assert seeding_report(s)["symmetry"]["panel"]["n_fold"] == 4
    print_seed_run(SimpleNamespace(cameras=[s], case_keys_added={}, seeds_added_to_case=False, seeds_path="seeds.csv",
                                   report_path="seed_report.json", pictures=[]))
    assert f"  panel: {msg}" in capsys.readouterr().out
