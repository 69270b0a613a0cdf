"""Joint pose estimator and triangulation against OpenCV and exact round trips."""

import cv2
import numpy as np
import pytest

from mdh_core.geometry.camera import Camera, project_car_points
from mdh_core.io.case import BodySpec, CameraSpec, Case, TrackingSpec
from mdh_core.errors import MdhGeometryError
from mdh_core.solve.pose import Observations, JointProblem, residuals_jacobians, enough_observations
from mdh_core.solve.solver import solve_case
from mdh_core.io.tables import PointSet, Tracks
from mdh_core.geometry.transforms import (apply_transform, invert_transform, rotation_angle_deg, transform_from,
                                 transform_from_rotvec_xyz)
from mdh_core.geometry.triangulate import triangulate_points, two_step_body_pose

K = np.array([[1400.0, 0, 511.5], [0, 1400.0, 515.0], [0, 0, 1]])
DIST = np.array([-0.12, 0.05, 0.0005, -0.0003, 0.0])


def look_at(cam_pos, target):
    """T_car_from_cam of an OpenCV camera at cam_pos looking at target (z down is 'up' in image)."""
    z = target - cam_pos
    z /= np.linalg.norm(z)
    x = np.cross(z, [0, 0, 1.0])
    x /= np.linalg.norm(x)
    return transform_from(np.c_[x, np.cross(z, x), z], cam_pos)


def scene(n_frames=50, angles_deg=(-15, 15), noise_px=0.0, seed=0, n_car=12, n_head=8):
    rng = np.random.default_rng(seed)
    car = rng.uniform([-350, -350, -1000], [350, 350, -400], (n_car, 3))
    head = rng.normal(size=(n_head, 3))
    head = head / np.linalg.norm(head, axis=1, keepdims=True) * 90
    t = np.linspace(0, 1, n_frames)
    T_head = transform_from_rotvec_xyz(np.c_[0.02 * t, 0.6 * np.sin(np.pi * t), 0.05 * t],
                                       np.c_[250 * t, 10 * t, -700 + 20 * t])
    T_cams = []
    for a in np.radians(angles_deg):
        base = look_at(np.array([1800 * np.sin(a), -1800 * np.cos(a), -700.0]), np.array([0, 0, -700.0]))
        vib = transform_from_rotvec_xyz(np.radians(0.05) * np.c_[np.sin(2 * np.pi * 35e-3 * np.arange(n_frames) + a),
                                                                 np.cos(0.2 * np.arange(n_frames)), 0 * t],
                                        0.3 * np.c_[np.sin(0.3 * np.arange(n_frames)), 0 * t, 0 * t])
        T_cams.append(base[None] @ vib)
    rows = []
    for c, T in enumerate(T_cams):
        uvc = project_car_points(car, T, K, DIST)
        uvh = project_car_points(apply_transform(T_head, head), T, K, DIST)
        for f in range(n_frames):
            rows += [(f, f"cam_{c}", f"C{n}", *uvc[f, n]) for n in range(n_car)]
            rows += [(f, f"cam_{c}", f"H{n}", *uvh[f, n]) for n in range(n_head)]
    uv = np.array([r[3:] for r in rows]) + rng.normal(0, noise_px, (len(rows), 2))
    tracks = Tracks(np.array([r[0] for r in rows]), np.array([r[1] for r in rows], dtype=object),
                    np.array([r[2] for r in rows], dtype=object), uv, np.full(len(rows), np.nan), "tracks.csv")
    cams = {f"cam_{c}": CameraSpec(f"cam_{c}", Camera(f"cam_{c}", (1024, 1024), K, DIST), None, "dynamic")
            for c in range(len(T_cams))}
    case = Case(None, 1000.0, 0.0, cams, PointSet(tuple(f"C{n}" for n in range(n_car)), car, "car.csv"),
                {"head": BodySpec("head", PointSet(tuple(f"H{n}" for n in range(n_head)), head, "head.csv"), None, "auto")},
                {}, TrackingSpec(), {})
    return case, tracks, T_head, T_cams, car, head


def test_exact_roundtrip_two_cameras():
    case, tracks, T_head, T_cams, _, _ = scene()
    res = solve_case(case, tracks)
    b = res.bodies[0]
    assert len(b) == 50
    np.testing.assert_allclose(b.T_car_from_body[:, :3, 3], T_head[:, :3, 3], atol=1e-6)   # mm
    assert rotation_angle_deg(b.T_car_from_body, T_head).max() < 1e-6                      # deg
    for c in range(2):
        np.testing.assert_allclose(res.cameras[c].T_car_from_body, T_cams[c], atol=1e-6)
    assert b.extra["rms_px"].max() < 1e-6


def test_exact_roundtrip_single_camera_6dof():
    case, tracks, T_head, T_cams, _, _ = scene(angles_deg=(0,))
    res = solve_case(case, tracks, method="6dof")
    np.testing.assert_allclose(res.bodies[0].T_car_from_body[:, :3, 3], T_head[:, :3, 3], atol=1e-6)


def test_camera_pose_matches_opencv_lm():
    """With noise, the camera orientation is the same least-squares optimum as OpenCV's LM."""
    case, tracks, _, T_cams, car, _ = scene(n_frames=5, angles_deg=(10,), noise_px=0.3, seed=4)
    res = solve_case(case, tracks)
    for f in range(5):
        m = (tracks.frame == f) & np.char.startswith(tracks.target.astype(str), "C")
        uv = tracks.uv_px[m]
        ok, rvec, tvec = cv2.solvePnP(car, uv, K, DIST, flags=cv2.SOLVEPNP_ITERATIVE)
        rvec, tvec = cv2.solvePnPRefineLM(car, uv, K, DIST, rvec, tvec,
                                          (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 200, 1e-12))
        T_cv = invert_transform(transform_from(cv2.Rodrigues(rvec)[0], tvec.ravel()))
        np.testing.assert_allclose(res.cameras[0].T_car_from_body[f, :3, 3], T_cv[:3, 3], atol=1e-4)  # mm
        assert rotation_angle_deg(res.cameras[0].T_car_from_body[f], T_cv) < 1e-6


def test_jacobians_against_finite_differences():
    case, tracks, T_head, T_cams, car, head = scene(n_frames=2)
    from mdh_core.solve.solver import build_observations
    frames = np.unique(tracks.frame)
    obs, _, _ = build_observations(case, tracks, frames)
    prob = JointProblem(obs, 2, 2, 1, np.array([True, True]))
    Tc = invert_transform(np.stack(T_cams, axis=1))
    Tb = T_head[:, None]
    r0, Jc, Jb = residuals_jacobians(prob, Tc, Tb, [K, K], [DIST, DIST])
    from mdh_core.solve.pose import apply_step
    eps = 1e-6
    for k in range(prob.P):
        d = np.zeros((2, prob.P))
        d[:, k] = eps
        rp = residuals_jacobians(prob, *apply_step(prob, Tc, Tb, d), [K, K], [DIST, DIST])[0]
        d[:, k] = -eps
        rm = residuals_jacobians(prob, *apply_step(prob, Tc, Tb, d), [K, K], [DIST, DIST])[0]
        num = (rp - rm) / (2 * eps)
        slot, j = divmod(k, 6)
        J = np.where((prob.s_cam == slot)[:, None], Jc[:, :, j], 0) + np.where((prob.s_body == slot)[:, None], Jb[:, :, j], 0)
        np.testing.assert_allclose(J, num, atol=1e-3 * max(1, np.abs(num).max()) * 1e-3 + 1e-4)  # px per unit


def test_outlier_is_rejected():
    case, tracks, T_head, _, _, _ = scene(noise_px=0.05, seed=2)
    bad = (tracks.target == "C3") & (tracks.camera == "cam_0") & (tracks.frame % 5 == 0)
    uv = tracks.uv_px.copy()
    uv[bad] += [12.0, -7.0]
    tracks = Tracks(tracks.frame, tracks.camera, tracks.target, uv, tracks.quality, tracks.source)
    res = solve_case(case, tracks)
    err = np.linalg.norm(res.bodies[0].T_car_from_body[:, :3, 3] - T_head[:, :3, 3], axis=1)
    assert res.n_outliers >= bad.sum()
    assert err.max() < 0.5   # mm; without rejection the bad frames are off by several mm


def test_handover_and_lost_frames():
    case, tracks, T_head, _, _, _ = scene(noise_px=0.05, seed=3)
    drop = ((tracks.target == "H0") & (tracks.frame >= 30)) | ((tracks.target == "H1") & (tracks.frame < 20))
    drop |= np.char.startswith(tracks.target.astype(str), "H") & (tracks.frame == 25) & (tracks.camera == "cam_1")
    drop |= np.char.startswith(tracks.target.astype(str), "H") & (tracks.frame == 26)   # head lost in frame 26
    res = solve_case(case, tracks.select(~drop))
    b = res.bodies[0]
    assert 26 not in b.frame and len(b) == 49
    err = np.linalg.norm(b.T_car_from_body[:, :3, 3] - T_head[b.frame, :3, 3], axis=1)
    assert err[b.frame != 25].max() < 0.3      # mm, 3-D tracking
    assert err[b.frame == 25].max() < 2.0      # mm, one camera (6DoF) in that frame: depth is weaker
    assert b.extra["sigma_mm"][b.frame == 25][0] > 2 * np.median(b.extra["sigma_mm"])


def test_covariance_is_calibrated():
    """sigma_mm predicts the actual RMS error of the head origin (within 25 %)."""
    case, tracks, T_head, _, _, _ = scene(n_frames=300, noise_px=0.1, seed=5)
    b = solve_case(case, tracks).bodies[0]
    err = np.linalg.norm(b.T_car_from_body[:, :3, 3] - T_head[:, :3, 3], axis=1)
    rms = np.sqrt(np.mean(err ** 2))
    assert np.median(b.extra["sigma_mm"]) == pytest.approx(rms, rel=0.25)


def test_too_few_and_collinear_car_targets():
    case, tracks, *_ = scene(n_frames=3)
    keep = ~np.isin(tracks.target, [f"C{n}" for n in range(3, 12)])
    with pytest.raises(MdhGeometryError, match="camera cam_0: no frame has >= 4 tracked car targets"):
        solve_case(case, tracks.select(keep))
    line = PointSet(case.car_targets.ids, np.c_[np.arange(12.0) * 50, np.zeros(12), np.zeros(12)], "car.csv")
    case2 = Case(None, 1000.0, 0.0, case.cameras, line, case.bodies, {}, TrackingSpec(), {})
    with pytest.raises(MdhGeometryError, match="collinear"):
        solve_case(case2, tracks)


def test_triangulation_matches_opencv():
    case, tracks, T_head, T_cams, car, head = scene(n_frames=1, noise_px=0.2, seed=6)
    Tc = np.stack([invert_transform(T[0]) for T in T_cams])
    uv = np.stack([tracks.uv_px[(tracks.camera == f"cam_{c}") & np.char.startswith(tracks.target.astype(str), "C")]
                   for c in range(2)])
    X = triangulate_points(uv, [K, K], [DIST, DIST], Tc)
    und = [cv2.undistortPointsIter(uv[c].reshape(-1, 1, 2), K, DIST, None, None,
                                   (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 100, 1e-14)).reshape(-1, 2)
           for c in range(2)]
    Xh = cv2.triangulatePoints(Tc[0, :3], Tc[1, :3], und[0].T, und[1].T)
    np.testing.assert_allclose(X, (Xh[:3] / Xh[3]).T, atol=1e-6)   # mm
    assert np.abs(X - car).max() < 2.0                            # noisy but close


def test_two_step_estimator_exact():
    case, tracks, T_head, T_cams, car, head = scene(n_frames=4)
    res = solve_case(case, tracks, estimator="two_step")
    np.testing.assert_allclose(res.bodies[0].T_car_from_body[:, :3, 3], T_head[:, :3, 3], atol=1e-6)
    Tc = np.stack([invert_transform(T[0]) for T in T_cams])
    uvh = np.stack([project_car_points(apply_transform(T_head[0], head), T[0], K, DIST) for T in T_cams])
    T, res_mm = two_step_body_pose(uvh, [K, K], [DIST, DIST], Tc, head)
    np.testing.assert_allclose(T, T_head[0], atol=1e-6)


def test_enough_observations_rules():
    # frame 0: 4 head targets in camera 0 (6DoF ok); frame 1: 3 targets, each in 2 cameras (3-D ok);
    # frame 2: 3 targets in one camera only (not ok)
    fr = np.array([0] * 4 + [1] * 6 + [2] * 3)
    cam = np.array([0] * 4 + [0, 0, 0, 1, 1, 1] + [0] * 3)
    tg = np.array(["a", "b", "c", "d", "a", "b", "c", "a", "b", "c", "a", "b", "c"], dtype=object)
    obs = Observations(fr, cam, np.zeros(13, dtype=int), np.zeros((13, 3)), np.zeros((13, 2)), tg)
    _, ok = enough_observations(obs, 3, 2, 1)
    assert ok[:, 0].tolist() == [True, True, False]
