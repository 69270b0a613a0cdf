"""Hint-free ``mdh seed`` of bodies that one camera alone cannot orient, and dropping suspect seeds.

References: constructed poses and their exact projections (OpenCV ``projectPoints``), the synthetic
case's exact projections (``truth/tracks.csv``). Tolerances in px and mm.
"""

from types import SimpleNamespace

import cv2
import numpy as np

from mdh_core.geometry.camera import project_points
from mdh_core.geometry.transforms import (
    apply_transform,
    invert_transform,
    transform_from,
)
from mdh_core.io.case import load_case
from mdh_core.io.tables import read_camera_poses, read_tracks
from mdh_core.io.video import open_video
from mdh_core.track import identify
from mdh_core.track.pose_search import MIN_INLIERS, search_pose
from synthetic.fastcase import SynthSpec, make_case

#: A seed within this of the exact projection is right, px (the issue's figure).
SEED_TOL_PX = 0.5
K = np.array([[1400.0, 0, 512.0], [0, 1400.0, 512.0], [0, 0, 1]])
DIST = np.array([-0.1, 0.04, 0.0, 0.0, 0.0])


def _head_layout(seed):
    """10 targets on a sphere of 80 mm radius (a head), the pose seeing the front half from 700 mm."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(10, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    T = transform_from(cv2.Rodrigues(np.array([0.2, -0.3, 0.1]))[0], [10.0, -20.0, 700.0])
    return 80.0 * d, T


def test_body_search_with_five_inliers_finds_the_pose_or_names_the_contenders():
    pts, T = _head_layout(5)
    uv = project_points(apply_transform(T, pts), K, DIST)
    facing = np.argsort(apply_transform(T, pts)[:, 2])[:5]              # the 5 nearest the camera
    rng = np.random.default_rng(1)
    cands = uv[facing] + rng.normal(0.0, 0.1, (5, 2))
    r6 = search_pose(cands, pts, K, DIST, (1024, 1024), inlier_px=1.5)
    assert r6.T_cam_from_car is None and f"{MIN_INLIERS} inliers" in r6.why
    r5 = search_pose(cands, pts, K, DIST, (1024, 1024), inlier_px=1.5, min_inliers=5)
    poses = [r5.T_cam_from_car] if r5.T_cam_from_car is not None else [c[0] for c in r5.contenders]
    assert poses and (r5.T_cam_from_car is not None or "ambiguous" in r5.why)
    # the true pose is the result or one of the contenders: every target projected within 0.5 px
    err = [np.hypot(*(project_points(apply_transform(P, pts), K, DIST) - uv).T).max() for P in poses]
    assert min(err) < SEED_TOL_PX


def _measured(uv, quality):
    return {f"T{i:02d}": SimpleNamespace(seed=SimpleNamespace(u=float(u), v=float(v), quality=float(q)))
            for i, ((u, v), q) in enumerate(zip(uv, quality))}


def test_suspect_measurement_dropped_and_pose_solved_again():
    rng = np.random.default_rng(2)
    pts = rng.uniform(-500.0, 500.0, (8, 3))
    T = transform_from(cv2.Rodrigues(np.array([0.1, 0.2, -0.1]))[0], [0.0, 0.0, 3000.0])
    uv = project_points(apply_transform(T, pts), K, DIST) + rng.normal(0.0, 0.05, (8, 2))
    ids = [f"T{i:02d}" for i in range(8)]
    off = uv.copy()
    off[3] += (0.5, 0.4)                                                 # 0.64 px off its projection
    q = np.full(8, 0.99)
    q[3] = 0.87
    T_new, kept = identify._drop_suspects(T, _measured(off, q), ids, pts, K, DIST)
    assert "T03" not in kept and len(kept) == 7
    res = np.hypot(*(project_points(apply_transform(T_new, pts), K, DIST) - uv).T)
    assert res.max() < 0.2                                               # px: solved on the 7 good ones
    # the same offset at a good quality, or a low quality near the pose, is kept
    assert len(identify._drop_suspects(T, _measured(off, np.full(8, 0.99)), ids, pts, K, DIST)[1]) == 8
    near = uv.copy()
    near[3] += (0.15, 0.1)
    assert len(identify._drop_suspects(T, _measured(near, q), ids, pts, K, DIST)[1]) == 8


def test_body_predicted_from_another_camera(tmp_path):
    """The head identified in cam_0 (hint-free); cam_1 oriented on the car only (its true pose): the
    head is predicted there from cam_0's pose and measured, every head target with a truth row in
    cam_1 found within 0.5 px of its exact projection."""
    make_case(SynthSpec(video=True, n_frames=2), tmp_path)
    case = load_case(tmp_path / "case.toml")
    c0, c1 = list(case.cameras)
    s0 = identify.identify_camera(case, c0, open_video(case.cameras[c0].video).read_gray(0))
    assert "head" in s0.T_cam_from_owner
    s1 = identify.CameraSeeding(c1, 0, open_video(case.cameras[c1].video).read_gray(0))
    T_car_from_cam = read_camera_poses(tmp_path / "truth" / "cameras.csv")[c1].T_car_from_body[0]
    s1.T_cam_from_owner["car"] = invert_transform(T_car_from_cam)
    s1.not_identified["head"] = "not searched by the test"
    out = identify.identify_bodies_from_other_cameras(case, [s0, s1])
    assert out == {(c1, "head"): ""}
    assert s1.pose_source["head"] == identify.OTHER_CAMERA_SOURCE and "head" not in s1.not_identified
    truth = read_tracks(tmp_path / "truth" / "tracks.csv")
    m = (truth.frame == 0) & (truth.camera == c1)
    ref = {t: uv for t, uv in zip(truth.target[m], truth.uv_px[m]) if t in case.bodies["head"].targets.ids}
    got = {t: x.uv_px for t, x in s1.identified.items() if x.owner == "head"}
    assert len(ref) >= 6 and set(got) == set(ref)
    for t, uv in got.items():
        assert np.hypot(uv[0] - ref[t][0], uv[1] - ref[t][1]) < SEED_TOL_PX, t
