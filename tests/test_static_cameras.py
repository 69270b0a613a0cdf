"""`mdh solve` with static cameras (any number, with and without ``T_car_from_cam`` in the
calibration, mixed with dynamic ones), against the synthetic truth.

Reference: ``truth/cameras.csv`` and ``truth/poses.csv`` written by :mod:`synthetic.fastcase`
(the static cameras of ``SynthSpec(static_cameras=...)`` do not vibrate, so their true pose is
one constant ``T_car_from_cam``).
"""

import numpy as np
import pytest

from mdh_core.cli import main
from mdh_core.io.tables import read_camera_poses, read_poses
from synthetic.fastcase import SynthSpec, make_case

N_FRAMES = 40
#: A static camera's solved centre vs the truth (mm; 12 car targets, 0.08 px noise, camera 1.8 m
#: away, fitted to every frame at once; about 0.05 mm seen).
STATIC_CAM_TOL_MM = 0.5
#: A static camera's solved orientation vs the truth (deg; about 0.002 deg seen).
STATIC_CAM_TOL_DEG = 0.02
#: Median centre error of a dynamic (vibrating, 0.3 mm per axis) camera solved per frame (mm).
DYNAMIC_CAM_TOL_MM = 0.5
#: A calibration's ``T_car_from_cam`` is used as it stands (mm and, for the rotation, dimensionless).
EXACT_TOL = 1e-9
#: Median head origin error vs the truth (mm) and head rotation error (deg); about 0.2 mm and
#: 0.15 deg seen.
HEAD_TOL_MM = 1.0
HEAD_TOL_DEG = 0.5


def rotation_error_deg(R_a, R_b):
    """Angle (deg) of ``R_a^T R_b`` for stacks of rotation matrices (..., 3, 3)."""
    c = (np.trace(np.swapaxes(R_a, -1, -2) @ R_b, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


def solve(case_path, out):
    rc = main(["solve", str(case_path), "--tracks", str(case_path.parent / "tracks.csv"), "--out", str(out)])
    assert rc == 0
    return read_camera_poses(out / "cameras.csv"), read_poses(out / "poses.csv")["head"]


def with_pose_calibrations(case_path, cam_ids):
    """A copy of the case whose cameras ``cam_ids`` use ``calib/<id>_with_pose.json`` (true frame-0 pose)."""
    text = case_path.read_text()
    for cid in cam_ids:
        text = text.replace(f'calib/{cid}.json"', f'calib/{cid}_with_pose.json"')
    p = case_path.parent / "case_with_pose.toml"
    p.write_text(text)
    return p


def check_head(case_path, head):
    truth = read_poses(case_path.parent / "truth" / "poses.csv")["head"]
    idx = {f: i for i, f in enumerate(truth.frame)}
    T_true = truth.T_car_from_body[[idx[f] for f in head.frame]]
    assert len(head) == N_FRAMES
    err_mm = np.linalg.norm(head.T_car_from_body[:, :3, 3] - T_true[:, :3, 3], axis=1)
    err_deg = rotation_error_deg(head.T_car_from_body[:, :3, :3], T_true[:, :3, :3])
    assert np.median(err_mm) < HEAD_TOL_MM, np.median(err_mm)
    assert np.median(err_deg) < HEAD_TOL_DEG, np.median(err_deg)


def check_static_camera(cam, T_true, tol_mm, tol_deg):
    """Every frame of ``cam`` (a PoseTrack) has the one pose ``T_true`` within the tolerances."""
    assert len(cam) == N_FRAMES
    np.testing.assert_allclose(cam.T_car_from_body, np.broadcast_to(cam.T_car_from_body[0], cam.T_car_from_body.shape),
                               atol=EXACT_TOL)  # one pose for every frame
    assert np.linalg.norm(cam.T_car_from_body[0, :3, 3] - T_true[:3, 3]) < tol_mm
    assert rotation_error_deg(cam.T_car_from_body[0, :3, :3], T_true[:3, :3]) < tol_deg


@pytest.mark.parametrize("n_cameras", [2, 3])
@pytest.mark.parametrize("calibrated_pose", [False, True], ids=["fitted", "from_calibration"])
def test_all_static_cameras(n_cameras, calibrated_pose, tmp_path):
    spec = SynthSpec(n_frames=N_FRAMES, n_cameras=n_cameras, camera_angle_deg=30, seed=4,
                     static_cameras=tuple(range(n_cameras)))
    case_path = make_case(spec, tmp_path / "case", truth_distances=False)
    cam_ids = [f"cam_{i}" for i in range(n_cameras)]
    assert case_path.read_text().count('orientation = "static"') == n_cameras
    if calibrated_pose:
        case_path = with_pose_calibrations(case_path, cam_ids)
    cams, head = solve(case_path, tmp_path / "out")
    truth = read_camera_poses(case_path.parent / "truth" / "cameras.csv")
    assert set(cams) == set(cam_ids)
    for cid in cam_ids:
        T_true = truth[cid].T_car_from_body
        np.testing.assert_allclose(T_true, np.broadcast_to(T_true[0], T_true.shape), atol=EXACT_TOL)  # truly static
        tol_mm, tol_deg = (EXACT_TOL, EXACT_TOL) if calibrated_pose else (STATIC_CAM_TOL_MM, STATIC_CAM_TOL_DEG)
        check_static_camera(cams[cid], T_true[0], tol_mm, tol_deg)
    check_head(case_path, head)


@pytest.mark.parametrize("calibrated_pose", [False, True], ids=["fitted", "from_calibration"])
def test_one_static_one_dynamic_camera(calibrated_pose, tmp_path):
    spec = SynthSpec(n_frames=N_FRAMES, n_cameras=2, camera_angle_deg=30, seed=5, static_cameras=(1,))
    case_path = make_case(spec, tmp_path / "case", truth_distances=False)
    if calibrated_pose:
        case_path = with_pose_calibrations(case_path, ["cam_1"])
    cams, head = solve(case_path, tmp_path / "out")
    truth = read_camera_poses(case_path.parent / "truth" / "cameras.csv")
    tol_mm, tol_deg = (EXACT_TOL, EXACT_TOL) if calibrated_pose else (STATIC_CAM_TOL_MM, STATIC_CAM_TOL_DEG)
    check_static_camera(cams["cam_1"], truth["cam_1"].T_car_from_body[0], tol_mm, tol_deg)
    # the dynamic camera follows its vibration frame by frame
    T_dyn, T_dyn_true = cams["cam_0"].T_car_from_body, truth["cam_0"].T_car_from_body
    moved_mm = np.linalg.norm(T_dyn_true[:, :3, 3] - T_dyn_true[0, :3, 3], axis=1).max()
    assert moved_mm > 0.1  # the truth does vibrate (0.3 mm amplitude per axis)
    err_mm = np.linalg.norm(T_dyn[:, :3, 3] - T_dyn_true[:, :3, 3], axis=1)
    assert np.median(err_mm) < DYNAMIC_CAM_TOL_MM, np.median(err_mm)
    check_head(case_path, head)
