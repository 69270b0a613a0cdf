"""Tests for mdh_core.geometry.camera against independent references.

References: cv2.projectPoints (projection, distortion), central finite differences
(Jacobians), cv2.undistortPointsIter (undistortion), exact ideal coordinates X/Z, Y/Z of
synthetic points (round trips), and per-frame loops with cv2 for batched shapes.
"""

import dataclasses
import json
import os

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mdh_core.geometry.camera import (
    Camera,
    check_camera_matrix,
    check_dist,
    distort_normalized,
    load_camera_json,
    project_car_points,
    project_points,
    project_points_jacobian,
    ray_car_from_pixel,
    save_camera_json,
    undistort_points,
)
from mdh_core.errors import MdhInputError

#: projection vs cv2.projectPoints: 1e-9 px per 1000 px of pixel magnitude, i.e.
#: |uv - uv_cv| <= 1e-9 px * max(1, |uv_cv| / 1000 px) (1e-12 relative, a few thousand ULP
#: of float64). In-image points (|uv| <= ~1.6e3 px) are held to ~1e-9 px absolute.
PROJECT_ATOL_PX = 1e-9
PROJECT_SCALE_PX = 1e3
#: distorted normalised coordinates vs cv2 with K = I (dimensionless, |xy| <= ~0.6).
DISTORT_ATOL = 1e-12
#: Jacobian vs central differences with step 1e-3 mm at depths 400..2500 mm (px/mm);
#: the truncation error is ~h^2 f / Z^3 ~ 1e-9 px/mm, the rounding error ~1e-10 px/mm.
JAC_ATOL_PX_PER_MM = 1e-6
FD_STEP_MM = 1e-3
#: undistortion round trip in normalised coordinates (dimensionless; 1e-12 ~ 1e-9 px).
UNDISTORT_ATOL = 1e-12
#: re-projected undistorted points vs the measured pixels and vs cv2 (px), from the brief.
REPROJECT_ATOL_PX = 1e-6

K_TEST = np.array([[1210.0, 0.0, 515.3], [0.0, 1195.5, 498.7], [0.0, 0.0, 1.0]])
#: Moderate, realistic coefficients for every term of the 14-coefficient model.
DIST14 = np.array(
    [-0.21, 0.07, 0.0012, -0.0018, -0.012,  # k1 k2 p1 p2 k3
     0.03, -0.008, 0.002,                  # k4 k5 k6
     0.0011, -0.0004, -0.0009, 0.0003,     # s1 s2 s3 s4
     0.012, -0.017]                        # taux tauy (rad)
)
N_DIST = (4, 5, 8, 12, 14)


def _dist(n, seed=0):
    """DIST14[:n] perturbed by up to 20 % per coefficient (deterministic)."""
    rng = np.random.default_rng(seed)
    return DIST14[:n] * rng.uniform(0.8, 1.2, n)


def _points_cam(rng, shape, max_norm=0.45):
    """Points in front of the camera with |X/Z|, |Y/Z| <= max_norm, mm."""
    z = rng.uniform(400.0, 2500.0, shape)
    xy = rng.uniform(-max_norm, max_norm, shape + (2,)) * z[..., None]
    return np.concatenate([xy, z[..., None]], axis=-1)


def _cv_project(pts_cam_mm, K, dist):
    pts = np.ascontiguousarray(pts_cam_mm.reshape(-1, 3))
    uv, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), K, dist)
    return uv.reshape(pts_cam_mm.shape[:-1] + (2,))


def assert_px_close(uv, uv_ref):
    """Pixel agreement within PROJECT_ATOL_PX relative to the magnitude (see above)."""
    uv, uv_ref = np.asarray(uv), np.asarray(uv_ref)
    assert uv.shape == uv_ref.shape
    np.testing.assert_array_equal(np.isnan(uv), np.isnan(uv_ref))
    tol = PROJECT_ATOL_PX * np.maximum(1.0, np.abs(uv_ref) / PROJECT_SCALE_PX)
    err = np.abs(uv - uv_ref)
    ok = np.isnan(uv_ref) | (err <= tol)
    assert np.all(ok), f"max error {np.nanmax(err):.3g} px at |uv| {np.abs(uv_ref)[~ok].max():.3g}"


def _random_T(rng):
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    T[:3, 3] = rng.uniform(-1000, 1000, 3)
    return T


# --- projection ----------------------------------------------------------------------------
@pytest.mark.parametrize("n", N_DIST)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_project_points_matches_opencv(n, seed):
    rng = np.random.default_rng(100 + seed)
    pts = _points_cam(rng, (500,))
    dist = _dist(n, seed)
    uv = project_points(pts, K_TEST, dist)
    assert_px_close(uv, _cv_project(pts, K_TEST, dist))


@pytest.mark.parametrize(
    "active",
    [slice(0, 2), slice(2, 4), slice(4, 5), slice(5, 8), slice(8, 12), slice(12, 14)],
    ids=["k1k2", "p1p2", "k3", "k4-k6", "s1-s4", "tau"],
)
def test_project_points_single_term_matches_opencv(active):
    # each group alone (others exactly 0) exercises the skip-zero-terms fast paths
    rng = np.random.default_rng(7)
    pts = _points_cam(rng, (300,))
    dist = np.zeros(14)
    dist[active] = DIST14[active] * 3.0
    uv = project_points(pts, K_TEST, dist)
    assert_px_close(uv, _cv_project(pts, K_TEST, dist))


@pytest.mark.parametrize("n", N_DIST)
def test_distort_normalized_matches_opencv_identity_K(n):
    rng = np.random.default_rng(11)
    xy = rng.uniform(-0.5, 0.5, (400, 2))
    dist = _dist(n, 3)
    pts = np.concatenate([xy, np.ones((400, 1))], axis=1)
    ref = _cv_project(pts, np.eye(3), dist)
    np.testing.assert_allclose(distort_normalized(xy, dist), ref, rtol=0, atol=DISTORT_ATOL)


def test_project_points_behind_camera_is_nan():
    pts = np.array([[10.0, 20.0, 1000.0], [10.0, 20.0, 0.0], [10.0, 20.0, -1000.0],
                    [1.0, 1.0, np.nan]])
    uv = project_points(pts, K_TEST, DIST14)
    assert np.all(np.isfinite(uv[0]))
    assert np.all(np.isnan(uv[1:]))
    uv_j, J = project_points_jacobian(pts, K_TEST, DIST14)
    np.testing.assert_array_equal(np.isnan(uv_j), np.isnan(uv))
    assert np.all(np.isfinite(J[0])) and np.all(np.isnan(J[1:]))


def test_project_points_batched_shapes():
    rng = np.random.default_rng(3)
    pts = _points_cam(rng, (4, 6, 5))
    uv = project_points(pts, K_TEST, DIST14)
    assert uv.shape == (4, 6, 5, 2)
    assert_px_close(uv, _cv_project(pts, K_TEST, DIST14))
    single = project_points(pts[1, 2, 3], K_TEST, DIST14)
    assert single.shape == (2,)
    np.testing.assert_array_equal(single, uv[1, 2, 3])
    uv_j, J = project_points_jacobian(pts, K_TEST, DIST14)
    assert uv_j.shape == (4, 6, 5, 2) and J.shape == (4, 6, 5, 2, 3)
    np.testing.assert_array_equal(uv_j, uv)


# --- Jacobian ------------------------------------------------------------------------------
def _fd_jacobian(pts, K, dist):
    J = np.empty(pts.shape[:-1] + (2, 3))
    for j in range(3):
        e = np.zeros(3)
        e[j] = FD_STEP_MM
        J[..., j] = (project_points(pts + e, K, dist) - project_points(pts - e, K, dist)) / (
            2 * FD_STEP_MM
        )
    return J


@pytest.mark.parametrize("n", N_DIST)
def test_jacobian_matches_central_differences(n):
    rng = np.random.default_rng(20 + n)
    pts = _points_cam(rng, (10, 30), max_norm=0.5)
    dist = _dist(n, n)
    uv, J = project_points_jacobian(pts, K_TEST, dist)
    np.testing.assert_allclose(uv, project_points(pts, K_TEST, dist), rtol=0, atol=1e-12)
    J_fd = _fd_jacobian(pts, K_TEST, dist)
    assert np.max(np.abs(J)) > 0.1  # the comparison is not trivially between zeros
    np.testing.assert_allclose(J, J_fd, rtol=0, atol=JAC_ATOL_PX_PER_MM)


def test_jacobian_strong_tilt_and_prism():
    # larger tilt and prism terms make the closed-form tilt chain rule dominate
    rng = np.random.default_rng(5)
    pts = _points_cam(rng, (200,))
    dist = DIST14.copy()
    dist[8:12] *= 20.0
    dist[12:14] = [0.15, -0.2]
    assert_px_close(
        project_points(pts, K_TEST, dist), _cv_project(pts, K_TEST, dist))
    _, J = project_points_jacobian(pts, K_TEST, dist)
    np.testing.assert_allclose(J, _fd_jacobian(pts, K_TEST, dist), rtol=0, atol=JAC_ATOL_PX_PER_MM)


def test_jacobian_no_distortion_is_pinhole():
    # analytic reference: u = fx X/Z + cx -> du/dX = fx/Z, du/dZ = -fx X/Z^2
    pts = np.array([[100.0, -50.0, 800.0]])
    _, J = project_points_jacobian(pts, K_TEST, np.zeros(4))
    fx, fy = K_TEST[0, 0], K_TEST[1, 1]
    X, Y, Z = pts[0]
    ref = np.array([[fx / Z, 0.0, -fx * X / Z**2], [0.0, fy / Z, -fy * Y / Z**2]])
    np.testing.assert_allclose(J[0], ref, rtol=1e-14, atol=0)


# --- undistortion --------------------------------------------------------------------------
@pytest.mark.parametrize("n", N_DIST)
def test_undistort_round_trip(n):
    rng = np.random.default_rng(40 + n)
    pts = _points_cam(rng, (7, 60))
    dist = _dist(n, 2 * n)
    uv = _cv_project(pts, K_TEST, dist)
    xy = undistort_points(uv, K_TEST, dist)
    assert xy.shape == (7, 60, 2)
    np.testing.assert_allclose(xy, pts[..., :2] / pts[..., 2:], rtol=0, atol=UNDISTORT_ATOL)


@pytest.mark.parametrize("n", N_DIST)
def test_undistort_matches_opencv_iter(n):
    rng = np.random.default_rng(60 + n)
    dist = _dist(n, 5 * n)
    uv = np.column_stack([rng.uniform(0, 1024, 500), rng.uniform(0, 1024, 500)])
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 1000, 1e-14)
    xy_cv = cv2.undistortPointsIter(uv.reshape(-1, 1, 2), K_TEST, dist, None, None, criteria)
    xy_cv = xy_cv.reshape(-1, 2)
    xy = undistort_points(uv, K_TEST, dist)
    uv_re = _cv_project(np.column_stack([xy, np.ones(len(xy))]), K_TEST, dist)
    uv_re_cv = _cv_project(np.column_stack([xy_cv, np.ones(len(xy))]), K_TEST, dist)
    np.testing.assert_allclose(uv_re, uv, rtol=0, atol=REPROJECT_ATOL_PX)
    np.testing.assert_allclose(uv_re, uv_re_cv, rtol=0, atol=REPROJECT_ATOL_PX)
    # same solution, not just another pre-image: 1e-6 px / 1200 px ~ 1e-9 normalised
    np.testing.assert_allclose(xy, xy_cv, rtol=0, atol=REPROJECT_ATOL_PX / K_TEST[0, 0])


def test_undistort_strong_barrel_and_outside_model_is_nan():
    # x_d = x (1 + k1 r^2) with k1 = -0.5 reaches at most r_d = sqrt(8/27) ~ 0.544 (at r^2 = 2/3)
    dist = np.array([-0.5, 0.0, 0.0, 0.0])
    f, c = K_TEST[0, 0], K_TEST[0, 2]
    r_ideal = np.array([0.1, 0.5, 0.75])
    r_dist = r_ideal * (1 - 0.5 * r_ideal**2)
    uv = np.column_stack([c + f * np.append(r_dist, 0.6), np.full(4, K_TEST[1, 2])])
    xy = undistort_points(uv, K_TEST, dist)
    np.testing.assert_allclose(xy[:3, 0], r_ideal, rtol=0, atol=UNDISTORT_ATOL)
    np.testing.assert_allclose(xy[:3, 1], 0.0, rtol=0, atol=UNDISTORT_ATOL)
    assert np.all(np.isnan(xy[3]))  # r_d = 0.6 has no pre-image
    assert np.all(np.isnan(undistort_points([np.nan, 3.0], K_TEST, dist)))


def test_undistort_no_distortion_is_pinhole_inverse():
    uv = np.array([[0.0, 0.0], [1023.0, 700.5]])
    xy = undistort_points(uv, K_TEST, np.zeros(5))
    ref = (uv - K_TEST[[0, 1], 2]) / K_TEST[[0, 1], [0, 1]]
    np.testing.assert_allclose(xy, ref, rtol=0, atol=1e-15)


# --- car-frame convenience -----------------------------------------------------------------
def _cv_project_car(pts_car, T_car_from_cam, K, dist):
    T_cam_from_car = np.linalg.inv(T_car_from_cam)
    rvec, _ = cv2.Rodrigues(T_cam_from_car[:3, :3])
    uv, _ = cv2.projectPoints(pts_car, rvec, T_cam_from_car[:3, 3], K, dist)
    return uv.reshape(-1, 2)


def _scene(rng, n_frames, n_pts):
    """Camera poses and car points in front of each camera."""
    Ts = np.stack([_random_T(rng) for _ in range(n_frames)])
    pts_cam = _points_cam(rng, (n_frames, n_pts))
    pts_car = np.einsum("fij,fnj->fni", Ts[:, :3, :3], pts_cam) + Ts[:, None, :3, 3]
    return Ts, pts_car


def test_project_car_points_single_and_batched():
    rng = np.random.default_rng(9)
    Ts, pts_car = _scene(rng, 5, 12)
    dist = _dist(8)
    uv = project_car_points(pts_car[0], Ts[0], K_TEST, dist)
    assert_px_close(uv, _cv_project_car(pts_car[0], Ts[0], K_TEST, dist))
    uv_b = project_car_points(pts_car, Ts, K_TEST, dist)  # (F,4,4) with (F,N,3)
    assert uv_b.shape == (5, 12, 2)
    for f in range(5):
        assert_px_close(uv_b[f], _cv_project_car(pts_car[f], Ts[f], K_TEST, dist))
    # (F,4,4) with (N,3): the same points seen by every pose; points behind a camera -> NaN
    uv_s = project_car_points(pts_car[0], Ts, K_TEST, dist)
    assert uv_s.shape == (5, 12, 2)
    np.testing.assert_allclose(uv_s[0], uv[0:12], rtol=0, atol=1e-12)
    for f in range(1, 5):
        pts_cam = (pts_car[0] - Ts[f, :3, 3]) @ Ts[f, :3, :3]
        front = pts_cam[:, 2] > 0
        assert np.all(np.isnan(uv_s[f][~front]))
        assert_px_close(
            uv_s[f][front], _cv_project_car(pts_car[0][front], Ts[f], K_TEST, dist))


def test_project_car_points_bad_batch_shape():
    rng = np.random.default_rng(1)
    Ts, pts_car = _scene(rng, 3, 4)
    with pytest.raises(MdhInputError, match="pts_car_mm"):
        project_car_points(pts_car[:2], Ts, K_TEST, DIST14)
    with pytest.raises(MdhInputError, match="T_car_from_cam"):
        project_car_points(pts_car[0], Ts[:, :3], K_TEST, DIST14)


@pytest.mark.parametrize("batched", [False, True])
def test_ray_car_from_pixel_passes_through_point(batched):
    rng = np.random.default_rng(13)
    Ts, pts_car = _scene(rng, 4, 9)
    dist = DIST14
    if batched:
        uv = project_car_points(pts_car, Ts, K_TEST, dist)
        origin, direction = ray_car_from_pixel(uv, Ts, K_TEST, dist)
        centres = np.broadcast_to(Ts[:, None, :3, 3], pts_car.shape)
        target = pts_car
    else:
        uv = project_car_points(pts_car[2], Ts[2], K_TEST, dist)
        origin, direction = ray_car_from_pixel(uv, Ts[2], K_TEST, dist)
        centres = np.broadcast_to(Ts[2, :3, 3], pts_car[2].shape)
        target = pts_car[2]
    assert origin.shape == target.shape and direction.shape == target.shape
    np.testing.assert_allclose(origin, centres, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(direction, axis=-1), 1.0, rtol=0, atol=1e-14)
    to_point = target - origin
    # distance of the point from the ray, mm: 1e-6 mm at <= 2.6 m is ~4e-10 rad
    miss_mm = np.linalg.norm(np.cross(to_point, direction), axis=-1)
    assert np.max(miss_mm) < 1e-6
    assert np.all(np.einsum("...i,...i->...", to_point, direction) > 0)


def test_ray_car_from_pixel_batched_with_shared_pixels():
    rng = np.random.default_rng(17)
    Ts = np.stack([_random_T(rng) for _ in range(3)])
    uv = np.array([[100.0, 200.0], [515.3, 498.7], [900.0, 50.0]])
    origin, direction = ray_car_from_pixel(uv, Ts, K_TEST, DIST14)
    assert origin.shape == (3, 3, 3) and direction.shape == (3, 3, 3)
    for f in range(3):
        o_f, d_f = ray_car_from_pixel(uv, Ts[f], K_TEST, DIST14)
        np.testing.assert_allclose(direction[f], d_f, rtol=0, atol=1e-15)
        np.testing.assert_allclose(origin[f], o_f, rtol=0, atol=0)
    # the principal point looks along the camera's z axis
    np.testing.assert_allclose(direction[:, 1], Ts[:, :3, 2], rtol=0, atol=1e-3)


# --- validation ----------------------------------------------------------------------------
def test_check_camera_matrix_rejects():
    assert check_camera_matrix(K_TEST.tolist()).dtype == float
    bad = {
        "shape": np.eye(4),
        "non-finite": np.where(np.eye(3) == 1, np.nan, 0.0),
        "fx and fy": np.diag([-1.0, 1.0, 1.0]),
        "last row": np.array([[1.0, 0, 0], [0, 1, 0], [0, 0, 2]]),
        "skew": np.array([[1.0, 0.5, 0], [0, 1, 0], [0, 0, 1]]),
    }
    for what, K in bad.items():
        with pytest.raises(MdhInputError, match=what):
            check_camera_matrix(K, name="Kx")


def test_check_dist():
    for n in N_DIST:
        assert check_dist(np.zeros(n)).shape == (n,)
    assert check_dist([[0.1, 0.2, 0.0, 0.0, 0.3]]).shape == (5,)  # OpenCV's (1, n) layout
    for n in (0, 3, 6, 7, 13, 15):
        with pytest.raises(MdhInputError, match=f"got {n}"):
            check_dist(np.zeros(n))
    with pytest.raises(MdhInputError, match="non-finite"):
        check_dist([0.0, np.inf, 0.0, 0.0])
    with pytest.raises(MdhInputError, match="shape"):
        check_dist(np.zeros((2, 5)))


def test_camera_is_frozen_validated_and_read_only():
    cam = Camera("cam_a", (1024, 1024), K_TEST.tolist(), list(DIST14[:5]))
    assert cam.K.dtype == float and cam.dist.shape == (5,)
    with pytest.raises(dataclasses.FrozenInstanceError):
        cam.id = "other"
    with pytest.raises(ValueError):
        cam.K[0, 0] = 1.0
    with pytest.raises(MdhInputError, match="image_size"):
        Camera("cam_a", (1024.5, 1024), K_TEST, DIST14[:5])
    with pytest.raises(MdhInputError, match="T_car_from_cam"):
        Camera("cam_a", (1024, 1024), K_TEST, DIST14[:5], T_car_from_cam=2 * np.eye(4))


# --- JSON ----------------------------------------------------------------------------------
@pytest.mark.parametrize("with_T", [False, True])
def test_json_round_trip(tmp_path, with_T):
    rng = np.random.default_rng(21)
    T = _random_T(rng) if with_T else None
    cam = Camera("cam_left", (1280, 800), K_TEST, _dist(14, 4), T_car_from_cam=T)
    path = tmp_path / "cam_left.json"
    path.write_text("old content")  # overwritten atomically
    save_camera_json(cam, path)
    assert os.listdir(tmp_path) == ["cam_left.json"]  # no temp file left behind
    back = load_camera_json(path)
    assert back.id == cam.id and back.image_size == (1280, 800)
    np.testing.assert_array_equal(back.K, cam.K)  # float repr round-trips exactly
    np.testing.assert_array_equal(back.dist, cam.dist)
    if with_T:
        np.testing.assert_array_equal(back.T_car_from_cam, T)
    else:
        assert back.T_car_from_cam is None
        assert "T_car_from_cam" not in json.loads(path.read_text())


def test_load_contract_example(tmp_path):
    path = tmp_path / "c.json"
    path.write_text(json.dumps({
        "id": "cam_left", "image_size": [1024, 1024],
        "K": [[1000.0, 0, 512], [0, 1000.0, 512], [0, 0, 1]],
        "dist": [-0.1, 0.01, 0, 0, 0], "T_car_from_cam": None, "comment": "extra keys ok",
    }))
    cam = load_camera_json(str(path))
    assert cam.dist.shape == (5,) and cam.T_car_from_cam is None


def _good_json():
    return {
        "id": "cam_left",
        "image_size": [1024, 1024],
        "K": K_TEST.tolist(),
        "dist": DIST14[:5].tolist(),
        "T_car_from_cam": np.eye(4).tolist(),
    }


def _bad_cases():
    def edit(fn):
        data = _good_json()
        fn(data)
        return json.dumps(data)

    rot_scaled = np.eye(4)
    rot_scaled[:3, :3] *= 1.01
    reflection = np.diag([1.0, 1.0, -1.0, 1.0])
    return {
        "invalid_json": ('{"id": "cam_left", "K": [[1, 0', "invalid JSON"),
        "not_object": ("[1, 2, 3]", "JSON object"),
        "missing_K": (edit(lambda d: d.pop("K")), "missing field 'K'"),
        "missing_id": (edit(lambda d: d.pop("id")), "missing field 'id'"),
        "K_shape": (edit(lambda d: d.update(K=[[1.0, 0, 0], [0, 1, 0]])), "'K'.*shape"),
        "K_ragged": (edit(lambda d: d.update(K=[[1.0, 0, 0], [0, 1]])), "'K'.*numeric"),
        "dist_6": (edit(lambda d: d.update(dist=[0.0] * 6)), "'dist'.*got 6"),
        "dist_nan": (edit(lambda d: d.update(dist=[0.0, float("nan"), 0, 0])), "'dist'.*non-finite"),
        "K_nan": (edit(lambda d: d["K"][0].__setitem__(2, float("nan"))), "'K'.*non-finite"),
        "T_not_rigid": (edit(lambda d: d.update(T_car_from_cam=rot_scaled.tolist())),
                        "'T_car_from_cam'.*not a proper rotation"),
        "T_reflection": (edit(lambda d: d.update(T_car_from_cam=reflection.tolist())),
                         "'T_car_from_cam'.*not a proper rotation"),
        "T_shape": (edit(lambda d: d.update(T_car_from_cam=np.eye(3).tolist())),
                    "'T_car_from_cam'.*shape"),
        "image_size": (edit(lambda d: d.update(image_size=[1024])), "'image_size'"),
        "id_type": (edit(lambda d: d.update(id=3)), "'id'"),
    }


@pytest.mark.parametrize("case", list(_bad_cases()))
def test_bad_json_raises_one_line_error_naming_file(tmp_path, case):
    text, pattern = _bad_cases()[case]
    path = tmp_path / f"bad_{case}.json"
    path.write_text(text)
    with pytest.raises(MdhInputError, match=pattern) as info:
        load_camera_json(path)
    message = str(info.value)
    assert str(path) in message
    assert "\n" not in message


def test_missing_file_raises(tmp_path):
    path = tmp_path / "nope.json"
    with pytest.raises(MdhInputError, match="not found") as info:
        load_camera_json(path)
    assert str(path) in str(info.value)


def test_good_json_loads(tmp_path):
    # the fixture of the bad cases is itself valid, so every bad case fails for its own reason
    path = tmp_path / "good.json"
    path.write_text(json.dumps(_good_json()))
    cam = load_camera_json(path)
    np.testing.assert_array_equal(cam.T_car_from_cam, np.eye(4))

