"""OpenCV pinhole camera model: projection with distortion, Jacobians, undistortion, JSON.

Frames and units
----------------
* Camera frame (``cam_<id>``): OpenCV convention, x right, y down, z along the optical
  axis; coordinates in mm.
* Normalised image coordinates: ``(x, y) = (X / Z, Y / Z)`` (dimensionless); "ideal" means
  before distortion, "distorted" after.
* Pixels ``(u, v)``: u right, v down, the centre of the top-left pixel is ``(0, 0)``.

The distortion model is OpenCV's full model with 4, 5, 8, 12 or 14 coefficients in
OpenCV order ``k1 k2 p1 p2 [k3 [k4 k5 k6 [s1 s2 s3 s4 [taux tauy]]]]``: radial (rational)
``(1 + k1 r^2 + k2 r^4 + k3 r^6) / (1 + k4 r^2 + k5 r^4 + k6 r^6)``, tangential ``p1 p2``,
thin prism ``s1..s4`` and the tilted sensor ``taux tauy`` (radians).

Why this is hand-written rather than calling ``cv2.projectPoints``: the pose solvers need
arbitrary batch shapes, float64 throughout, NaN for points behind the camera and the
Jacobian with respect to the camera-frame point, all inside hot loops; a few vectorised
numpy expressions do that with no per-call conversion overhead. ``cv2.projectPoints`` and
``cv2.undistortPointsIter`` are the independent references in ``tests/test_camera.py``.

Like OpenCV's projection, the model has no skew: ``K[0, 1]`` and ``K[1, 0]`` must be 0
(OpenCV silently ignores them, so a non-zero skew is rejected rather than ignored).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mdh_core.errors import MdhInputError
from mdh_core.geometry.transforms import check_transform

# --- named tolerances and tuning constants, with their units ---------------------------------
#: The last row of K must equal (0, 0, 1) within this (dimensionless).
K_LAST_ROW_TOL = 1e-9
#: The skew entries K[0, 1] and K[1, 0] must be 0 within this (px); OpenCV ignores them.
K_SKEW_TOL_PX = 1e-9
#: Undistortion stops iterating for a point once its re-distorted position is within
#: this of the measured one (px).
UNDISTORT_CONVERGED_PX = 1e-10
#: After iterating, a point whose re-projected position is farther than this from the
#: measured pixel (no convergence, outside the invertible region of the model) is NaN (px).
UNDISTORT_MAX_RESIDUAL_PX = 1e-6
#: Newton iterations for undistortion (quadratic convergence: typically 3 to 6 are used).
UNDISTORT_MAX_ITER = 50
#: Step halvings tried per Newton iteration when the full step does not reduce the residual.
UNDISTORT_MAX_HALVINGS = 12

#: Distortion vector lengths that OpenCV accepts.
DIST_LENGTHS = (4, 5, 8, 12, 14)
_N_DIST_FULL = 14


# --- validation ----------------------------------------------------------------------------
def check_camera_matrix(K, name="K"):
    """Validate an OpenCV camera matrix.

    Parameters
    ----------
    K : array-like, shape (3, 3)
        ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`` in px.
    name : str
        Prefix for the error message (e.g. the file and field).

    Returns
    -------
    K : ndarray, shape (3, 3), float64
        A copy.

    Raises
    ------
    MdhInputError
        Wrong shape, non-finite entries, fx or fy not > 0, last row not (0, 0, 1), or a
        non-zero skew (which OpenCV's projection would silently ignore).
    """
    K = _as_float_array(K, name)
    if K.shape != (3, 3):
        raise MdhInputError(f"{name}: expected shape (3, 3), got {K.shape}")
    if not np.all(np.isfinite(K)):
        raise MdhInputError(f"{name}: contains non-finite values (NaN or inf)")
    fx, fy = K[0, 0], K[1, 1]
    if not (fx > 0 and fy > 0):
        raise MdhInputError(f"{name}: fx and fy must be > 0, got fx={fx:g}, fy={fy:g}")
    if np.max(np.abs(K[2] - (0.0, 0.0, 1.0))) > K_LAST_ROW_TOL:
        raise MdhInputError(f"{name}: last row must be [0, 0, 1], got {K[2].tolist()}")
    if abs(K[0, 1]) > K_SKEW_TOL_PX or abs(K[1, 0]) > K_SKEW_TOL_PX:
        raise MdhInputError(
            f"{name}: skew entries K[0][1]={K[0, 1]:g}, K[1][0]={K[1, 0]:g} must be 0 "
            "(the OpenCV camera model has no skew)"
        )
    return K.copy()


def check_dist(dist, name="dist"):
    """Validate OpenCV distortion coefficients.

    Parameters
    ----------
    dist : array-like, shape (n,), (1, n) or (n, 1)
        ``k1 k2 p1 p2 [k3 [k4 k5 k6 [s1 s2 s3 s4 [taux tauy]]]]`` with n in
        {4, 5, 8, 12, 14}; tilt angles in radians.
    name : str
        Prefix for the error message.

    Returns
    -------
    dist : ndarray, shape (n,), float64
        A flat copy.

    Raises
    ------
    MdhInputError
        Not a vector, length not in {4, 5, 8, 12, 14}, or non-finite values.
    """
    d = _as_float_array(dist, name)
    if d.ndim == 2 and 1 in d.shape:
        d = d.ravel()
    if d.ndim != 1:
        raise MdhInputError(f"{name}: expected a flat list of coefficients, got shape {d.shape}")
    if d.size not in DIST_LENGTHS:
        raise MdhInputError(
            f"{name}: expected 4, 5, 8, 12 or 14 coefficients, got {d.size}"
        )
    if not np.all(np.isfinite(d)):
        raise MdhInputError(f"{name}: contains non-finite values (NaN or inf)")
    return d.copy()


def _check_rigid_transform(T, name):
    """One rigid 4x4 transform, via ``mdh_core.geometry.transforms.check_transform`` (tolerance
    ``tolerances.ROTATION_ORTHONORMAL_TOL``); returns a float64 copy."""
    T = _as_float_array(T, name)
    if T.shape != (4, 4):
        raise MdhInputError(f"{name}: expected shape (4, 4), got {T.shape}")
    return check_transform(T, name).copy()


def _as_float_array(value, name):
    try:
        return np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise MdhInputError(f"{name}: not a numeric array") from None


def _check_last_dim(arr, n, name):
    arr = np.asarray(arr, dtype=float)
    if arr.ndim < 1 or arr.shape[-1] != n:
        raise MdhInputError(f"{name}: expected shape (..., {n}), got {arr.shape}")
    return arr


def _pad_dist(dist):
    d = check_dist(dist)
    out = np.zeros(_N_DIST_FULL)
    out[: d.size] = d
    return out


# --- Camera --------------------------------------------------------------------------------
# eq=False: the generated __eq__ would compare ndarrays with ``==`` and fail; identity is used.
@dataclass(frozen=True, eq=False)
class Camera:
    """A calibrated OpenCV pinhole camera.

    Attributes
    ----------
    id : str
        Camera id, e.g. ``"cam_left"``.
    image_size : tuple of int
        ``(width, height)`` in px.
    K : ndarray, shape (3, 3)
        Camera matrix in px (read-only).
    dist : ndarray, shape (n,)
        OpenCV distortion coefficients, n in {4, 5, 8, 12, 14} (read-only).
    T_car_from_cam : ndarray, shape (4, 4), or None
        Optional static orientation: maps camera-frame mm into the car frame (read-only).

    The constructor validates all fields and raises :class:`MdhInputError`.
    """

    id: str
    image_size: tuple[int, int]
    K: np.ndarray
    dist: np.ndarray
    T_car_from_cam: np.ndarray | None = None

    def __post_init__(self):
        if not isinstance(self.id, str) or not self.id:
            raise MdhInputError(f"camera id must be a non-empty string, got {self.id!r}")
        where = f"camera '{self.id}'"
        object.__setattr__(self, "image_size", _check_image_size(self.image_size, f"{where}: image_size"))
        fields = {
            "K": check_camera_matrix(self.K, f"{where}: K"),
            "dist": check_dist(self.dist, f"{where}: dist"),
        }
        if self.T_car_from_cam is not None:
            fields["T_car_from_cam"] = _check_rigid_transform(
                self.T_car_from_cam, f"{where}: T_car_from_cam"
            )
        for key, arr in fields.items():
            arr.setflags(write=False)
            object.__setattr__(self, key, arr)


def _check_image_size(size, name):
    arr = _as_float_array(size, name)
    if arr.shape != (2,):
        raise MdhInputError(f"{name}: expected [width, height], got shape {arr.shape}")
    if not np.all(np.isfinite(arr)) or np.any(arr != np.round(arr)) or np.any(arr <= 0):
        raise MdhInputError(f"{name}: expected two positive integers, got {arr.tolist()}")
    return (int(arr[0]), int(arr[1]))


# --- camera JSON ---------------------------------------------------------------------------
def load_camera_json(path):
    """Read a camera calibration JSON file (contract format).

    Parameters
    ----------
    path : str or os.PathLike
        File with keys ``id``, ``image_size`` ``[w, h]`` px, ``K`` (3x3 px), ``dist``
        (4, 5, 8, 12 or 14 numbers) and optionally ``T_car_from_cam`` (4x4 rigid, mm; ``null``
        means absent). Extra keys are ignored.

    Returns
    -------
    Camera

    Raises
    ------
    MdhInputError
        One line naming the file and the field: missing or unreadable file, invalid JSON,
        missing key, wrong shape, non-finite value, bad dist length, non-rigid transform.
    """
    where = f"camera JSON '{os.fspath(path)}'"
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise MdhInputError(f"{where}: file not found") from None
    except UnicodeDecodeError:
        raise MdhInputError(f"{where}: not UTF-8 text") from None
    except OSError as exc:
        raise MdhInputError(f"{where}: cannot read file: {exc.strerror or exc}") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise MdhInputError(
            f"{where}: invalid JSON at line {exc.lineno} column {exc.colno}: {exc.msg}"
        ) from None
    if not isinstance(data, dict):
        raise MdhInputError(f"{where}: top level must be a JSON object")
    for key in ("id", "image_size", "K", "dist"):
        if key not in data:
            raise MdhInputError(f"{where}: missing field '{key}'")
    cam_id = data["id"]
    if not isinstance(cam_id, str) or not cam_id:
        raise MdhInputError(f"{where}: field 'id' must be a non-empty string, got {cam_id!r}")
    image_size = _check_image_size(data["image_size"], f"{where}: field 'image_size'")
    K = check_camera_matrix(data["K"], f"{where}: field 'K'")
    dist = check_dist(data["dist"], f"{where}: field 'dist'")
    T = data.get("T_car_from_cam")
    if T is not None:
        T = _check_rigid_transform(T, f"{where}: field 'T_car_from_cam'")
    return Camera(id=cam_id, image_size=image_size, K=K, dist=dist, T_car_from_cam=T)


def save_camera_json(camera, path):
    """Write a camera to a calibration JSON file atomically (temp file + ``os.replace``).

    Parameters
    ----------
    camera : Camera
    path : str or os.PathLike
        Destination; an interrupted write leaves no partial file under this name.
        Floats are written with full round-trip precision.
    """
    if not isinstance(camera, Camera):
        raise MdhInputError(f"save_camera_json: expected a Camera, got {type(camera).__name__}")
    data = {
        "id": camera.id,
        "image_size": [int(camera.image_size[0]), int(camera.image_size[1])],
        "K": camera.K.tolist(),
        "dist": camera.dist.tolist(),
    }
    if camera.T_car_from_cam is not None:
        data["T_car_from_cam"] = camera.T_car_from_cam.tolist()
    text = json.dumps(data, indent=2) + "\n"
    _atomic_write_text(Path(path), text)


def _atomic_write_text(path, text):
    # imported here so that mdh_core.io.tables may itself import this module
    from mdh_core.io.tables import atomic_write

    try:
        with atomic_write(path) as fh:
            fh.write(text)
    except OSError as exc:
        raise MdhInputError(f"'{path}': cannot write file: {exc.strerror or exc}") from None


# --- distortion model ----------------------------------------------------------------------
def _tilt_matrix(taux, tauy):
    """OpenCV's ``computeTiltProjectionMatrix`` (tilted sensor), angles in radians."""
    cx, sx = np.cos(taux), np.sin(taux)
    cy, sy = np.cos(tauy), np.sin(tauy)
    rot_x = np.array([[1.0, 0.0, 0.0], [0.0, cx, sx], [0.0, -sx, cx]])
    rot_y = np.array([[cy, 0.0, -sy], [0.0, 1.0, 0.0], [sy, 0.0, cy]])
    rot_xy = rot_y @ rot_x
    proj_z = np.array(
        [
            [rot_xy[2, 2], 0.0, -rot_xy[0, 2]],
            [0.0, rot_xy[2, 2], -rot_xy[1, 2]],
            [0.0, 0.0, 1.0],
        ]
    )
    return proj_z @ rot_xy


def _distort_untilted(x, y, d, jac):
    """Radial (rational), tangential and thin-prism distortion of ideal normalised (x, y).

    Returns ``xd, yd`` and, if ``jac``, the entries ``j00 j01 j10 j11`` of d(xd, yd)/d(x, y).
    Terms whose coefficients are all zero are skipped (the common 5-coefficient case).
    """
    k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4 = d[:12]
    rational = bool(k4 or k5 or k6)
    prism = bool(s1 or s2 or s3 or s4)
    x2, y2, xy = x * x, y * y, x * y
    r2 = x2 + y2
    g = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    if rational:
        den = 1.0 + r2 * (k4 + r2 * (k5 + r2 * k6))
        g = g / den
    xd = x * g + 2.0 * p1 * xy + p2 * (r2 + 2.0 * x2)
    yd = y * g + p1 * (r2 + 2.0 * y2) + 2.0 * p2 * xy
    if prism:
        xd = xd + r2 * (s1 + s2 * r2)
        yd = yd + r2 * (s3 + s4 * r2)
    if not jac:
        return xd, yd
    # dg/d(r^2); for the rational model g = num/den so dg = (dnum - g ddem) / den.
    dg = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
    if rational:
        dg = (dg - g * (k4 + r2 * (2.0 * k5 + 3.0 * k6 * r2))) / den
    cross = 2.0 * xy * dg + 2.0 * p1 * x + 2.0 * p2 * y
    j00 = g + 2.0 * x2 * dg + 2.0 * p1 * y + 6.0 * p2 * x
    j01 = cross
    j10 = cross
    j11 = g + 2.0 * y2 * dg + 6.0 * p1 * y + 2.0 * p2 * x
    if prism:
        px = 2.0 * s1 + 4.0 * s2 * r2
        py = 2.0 * s3 + 4.0 * s4 * r2
        j00, j01 = j00 + px * x, j01 + px * y
        j10, j11 = j10 + py * x, j11 + py * y
    return xd, yd, j00, j01, j10, j11


def _apply_tilt(xd, yd, M, jac_in=None):
    """Project distorted (xd, yd) through the tilt homography M; chain the Jacobian.

    The Jacobian of the homography is in closed form:
    d(a/w)/dq = (dA/dq - (a/w) dW/dq) / w.
    """
    w = M[2, 0] * xd + M[2, 1] * yd + M[2, 2]
    a = (M[0, 0] * xd + M[0, 1] * yd + M[0, 2]) / w
    b = (M[1, 0] * xd + M[1, 1] * yd + M[1, 2]) / w
    if jac_in is None:
        return a, b
    t00 = (M[0, 0] - a * M[2, 0]) / w
    t01 = (M[0, 1] - a * M[2, 1]) / w
    t10 = (M[1, 0] - b * M[2, 0]) / w
    t11 = (M[1, 1] - b * M[2, 1]) / w
    j00, j01, j10, j11 = jac_in
    return a, b, (
        t00 * j00 + t01 * j10,
        t00 * j01 + t01 * j11,
        t10 * j00 + t11 * j10,
        t10 * j01 + t11 * j11,
    )


def _has_tilt(d):
    return bool(d[12] or d[13])


def _distort_full(x, y, d, jac):
    """Full OpenCV distortion incl. tilt; returns xd, yd[, (j00, j01, j10, j11)]."""
    out = _distort_untilted(x, y, d, jac)
    if jac:
        xd, yd, jacobian = out[0], out[1], out[2:]
    else:
        xd, yd = out
    if _has_tilt(d):
        M = _tilt_matrix(d[12], d[13])
        if jac:
            return _apply_tilt(xd, yd, M, jacobian)
        return _apply_tilt(xd, yd, M)
    if jac:
        return xd, yd, jacobian
    return xd, yd


def distort_normalized(xy, dist):
    """Apply the OpenCV distortion model to ideal normalised image coordinates.

    Parameters
    ----------
    xy : array-like, shape (..., 2)
        Ideal (undistorted) normalised coordinates ``(X/Z, Y/Z)``, dimensionless.
    dist : array-like, shape (n,)
        OpenCV distortion coefficients, n in {4, 5, 8, 12, 14}.

    Returns
    -------
    xy_d : ndarray, shape (..., 2)
        Distorted normalised coordinates (incl. the tilted-sensor projection);
        pixels are ``(fx * xd + cx, fy * yd + cy)``.
    """
    xy = _check_last_dim(xy, 2, "xy")
    d = _pad_dist(dist)
    xd, yd = _distort_full(xy[..., 0], xy[..., 1], d, jac=False)
    return np.stack([xd, yd], axis=-1)


# --- projection ----------------------------------------------------------------------------
def _normalise_points(pts_cam_mm):
    """(X/Z, Y/Z, 1/Z) with 1/Z = NaN for Z <= 0 (behind or on the camera plane)."""
    X, Y, Z = pts_cam_mm[..., 0], pts_cam_mm[..., 1], pts_cam_mm[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_z = np.where(Z > 0, 1.0 / Z, np.nan)
    return X * inv_z, Y * inv_z, inv_z


def project_points(pts_cam_mm, K, dist):
    """Project camera-frame points to pixels with the OpenCV model.

    Equals ``cv2.projectPoints(pts, rvec=0, tvec=0, K, dist)`` for points in front of the
    camera.

    Parameters
    ----------
    pts_cam_mm : array-like, shape (..., 3)
        Points in the OpenCV camera frame, mm.
    K : array-like, shape (3, 3)
        Camera matrix, px.
    dist : array-like, shape (n,)
        OpenCV distortion coefficients, n in {4, 5, 8, 12, 14}.

    Returns
    -------
    uv_px : ndarray, shape (..., 2)
        Pixel coordinates. Points with ``z <= 0`` (behind the camera or on its plane)
        give NaN (OpenCV would return a meaningless mirrored projection).
    """
    pts = _check_last_dim(pts_cam_mm, 3, "pts_cam_mm")
    K = check_camera_matrix(K)
    d = _pad_dist(dist)
    x, y, _ = _normalise_points(pts)
    xd, yd = _distort_full(x, y, d, jac=False)
    return np.stack([K[0, 0] * xd + K[0, 2], K[1, 1] * yd + K[1, 2]], axis=-1)


def project_points_jacobian(pts_cam_mm, K, dist):
    """Project camera-frame points and return the analytic Jacobian d uv / d pts.

    Parameters
    ----------
    pts_cam_mm : array-like, shape (..., 3)
        Points in the OpenCV camera frame, mm.
    K : array-like, shape (3, 3)
        Camera matrix, px.
    dist : array-like, shape (n,)
        OpenCV distortion coefficients, n in {4, 5, 8, 12, 14}.

    Returns
    -------
    uv_px : ndarray, shape (..., 2)
        As :func:`project_points` (NaN for ``z <= 0``).
    J : ndarray, shape (..., 2, 3)
        ``J[..., i, j] = d uv_px[..., i] / d pts_cam_mm[..., j]`` in px/mm (NaN for ``z <= 0``).
    """
    pts = _check_last_dim(pts_cam_mm, 3, "pts_cam_mm")
    K = check_camera_matrix(K)
    d = _pad_dist(dist)
    fx, fy = K[0, 0], K[1, 1]
    x, y, inv_z = _normalise_points(pts)
    xd, yd, (j00, j01, j10, j11) = _distort_full(x, y, d, jac=True)
    uv = np.stack([fx * xd + K[0, 2], fy * yd + K[1, 2]], axis=-1)
    # d(x, y)/d(X, Y, Z) = (1/Z) [[1, 0, -x], [0, 1, -y]]
    J = np.empty(pts.shape[:-1] + (2, 3))
    a = fx * inv_z
    b = fy * inv_z
    J[..., 0, 0] = a * j00
    J[..., 0, 1] = a * j01
    J[..., 0, 2] = -a * (j00 * x + j01 * y)
    J[..., 1, 0] = b * j10
    J[..., 1, 1] = b * j11
    J[..., 1, 2] = -b * (j10 * x + j11 * y)
    return uv, J


# --- undistortion --------------------------------------------------------------------------
def undistort_points(uv_px, K, dist):
    """Pixels to ideal normalised coordinates (inverse of the distortion model).

    Solves ``distort(x, y) = measured`` per point with a damped Newton iteration on the
    analytic 2x2 Jacobian (hand-written: OpenCV's fixed-point ``undistortPoints`` iteration
    converges slowly or not at all for strong distortion and cannot report failure), started
    at the distorted position. The tilt homography is inverted exactly first.

    Parameters
    ----------
    uv_px : array-like, shape (..., 2)
        Measured (distorted) pixel coordinates.
    K : array-like, shape (3, 3)
        Camera matrix, px.
    dist : array-like, shape (n,)
        OpenCV distortion coefficients, n in {4, 5, 8, 12, 14}.

    Returns
    -------
    xy_norm : ndarray, shape (..., 2)
        Ideal normalised coordinates ``(X/Z, Y/Z)``; re-projecting them gives ``uv_px``
        within ``UNDISTORT_MAX_RESIDUAL_PX``. Points where no such solution was found
        (non-finite input, outside the invertible region of the model) are NaN.
    """
    uv = _check_last_dim(uv_px, 2, "uv_px")
    K = check_camera_matrix(K)
    d = _pad_dist(dist)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    shape = uv.shape
    u = uv[..., 0].ravel()
    v = uv[..., 1].ravel()
    xd = (u - cx) / fx
    yd = (v - cy) / fy
    if _has_tilt(d):
        M_inv = np.linalg.inv(_tilt_matrix(d[12], d[13]))
        tx, ty = _apply_tilt(xd, yd, M_inv)
    else:
        tx, ty = xd, yd
    if np.any(d[:12]):
        x, y = _newton_undistort(tx, ty, d, fx, fy)
    else:
        x, y = tx.copy(), ty.copy()
    # final check in pixels through the full forward model
    u_re, v_re = _distort_full(x, y, d, jac=False)
    err_px = np.hypot(fx * u_re + cx - u, fy * v_re + cy - v)
    bad = ~(err_px <= UNDISTORT_MAX_RESIDUAL_PX)
    x[bad] = np.nan
    y[bad] = np.nan
    return np.stack([x, y], axis=-1).reshape(shape)


def _newton_undistort(tx, ty, d, fx, fy):
    """Solve _distort_untilted(x, y) = (tx, ty) for flat arrays; returns x, y."""

    def residual_px(x, y, tx_, ty_):
        xd, yd = _distort_untilted(x, y, d, jac=False)
        return np.hypot(fx * (xd - tx_), fy * (yd - ty_))

    x, y = tx.copy(), ty.copy()
    for _ in range(UNDISTORT_MAX_ITER):
        xd, yd, j00, j01, j10, j11 = _distort_untilted(x, y, d, jac=True)
        rx, ry = xd - tx, yd - ty
        err = np.hypot(fx * rx, fy * ry)
        active = np.flatnonzero(err > UNDISTORT_CONVERGED_PX)  # NaN compares False: dropped
        if active.size == 0:
            break
        xa, ya, ea = x[active], y[active], err[active]
        tx_, ty_ = tx[active], ty[active]
        with np.errstate(divide="ignore", invalid="ignore"):
            det = j00[active] * j11[active] - j01[active] * j10[active]
            sx = (j11[active] * rx[active] - j01[active] * ry[active]) / det
            sy = (j00[active] * ry[active] - j10[active] * rx[active]) / det
            xn, yn = xa - sx, ya - sy
            en = residual_px(xn, yn, tx_, ty_)
            step = np.ones_like(xa)
            for _ in range(UNDISTORT_MAX_HALVINGS):
                worse = np.flatnonzero(~(en < ea))
                if worse.size == 0:
                    break
                step[worse] *= 0.5
                xn[worse] = xa[worse] - step[worse] * sx[worse]
                yn[worse] = ya[worse] - step[worse] * sy[worse]
                en[worse] = residual_px(xn[worse], yn[worse], tx_[worse], ty_[worse])
        better = en < ea
        if not np.any(better):
            break
        x[active[better]] = xn[better]
        y[active[better]] = yn[better]
    return x, y


# --- car-frame convenience -----------------------------------------------------------------
def _split_transform(T_car_from_cam, pts, n_last, pts_name):
    """Rotation, translation of T (4,4) or (F,4,4), checking pts against the batch rule."""
    T = np.asarray(T_car_from_cam, dtype=float)
    if T.shape[-2:] != (4, 4) or T.ndim not in (2, 3):
        raise MdhInputError(f"T_car_from_cam: expected shape (4, 4) or (F, 4, 4), got {T.shape}")
    if T.ndim == 3:
        ok = pts.ndim == 2 or (pts.ndim == 3 and pts.shape[0] == T.shape[0])
        if not ok:
            raise MdhInputError(
                f"{pts_name}: with T_car_from_cam of shape {T.shape} expected shape "
                f"(N, {n_last}) or ({T.shape[0]}, N, {n_last}), got {pts.shape}"
            )
    return T[..., :3, :3], T[..., :3, 3]


def project_car_points(pts_car_mm, T_car_from_cam, K, dist):
    """Project car-frame points through a camera pose.

    Parameters
    ----------
    pts_car_mm : array-like, shape (..., 3), or (N, 3) / (F, N, 3) for batched T
        Points in the car frame, mm.
    T_car_from_cam : array-like, shape (4, 4) or (F, 4, 4)
        Rigid camera pose(s), mm (rigidity is assumed, not checked: the inverse uses R^T).
    K : array-like, shape (3, 3)
        Camera matrix, px.
    dist : array-like, shape (n,)
        OpenCV distortion coefficients.

    Returns
    -------
    uv_px : ndarray, shape (..., 2), or (F, N, 2) for batched T
        NaN for points behind the camera.
    """
    pts = _check_last_dim(pts_car_mm, 3, "pts_car_mm")
    R, t = _split_transform(T_car_from_cam, pts, 3, "pts_car_mm")
    if R.ndim == 3:
        t = t[:, None, :]
    # p_cam = R^T (p_car - t); with row vectors: (p_car - t) @ R
    pts_cam_mm = (pts - t) @ R
    return project_points(pts_cam_mm, K, dist)


def ray_car_from_pixel(uv_px, T_car_from_cam, K, dist):
    """Viewing ray of a pixel in the car frame.

    Parameters
    ----------
    uv_px : array-like, shape (..., 2), or (N, 2) / (F, N, 2) for batched T
        Measured (distorted) pixel coordinates.
    T_car_from_cam : array-like, shape (4, 4) or (F, 4, 4)
        Rigid camera pose(s), mm.
    K : array-like, shape (3, 3)
        Camera matrix, px.
    dist : array-like, shape (n,)
        OpenCV distortion coefficients.

    Returns
    -------
    origin_car_mm : ndarray, shape (..., 3)
        Camera centre in the car frame, mm, broadcast to the rays' shape.
    direction_car : ndarray, shape (..., 3)
        Unit direction (towards +z of the camera) in the car frame; NaN where
        :func:`undistort_points` gives NaN.
    """
    uv = _check_last_dim(uv_px, 2, "uv_px")
    R, t = _split_transform(T_car_from_cam, uv, 2, "uv_px")
    xy = undistort_points(uv, K, dist)
    ray_cam = np.concatenate([xy, np.ones(xy.shape[:-1] + (1,))], axis=-1)
    ray_cam /= np.linalg.norm(ray_cam, axis=-1, keepdims=True)
    if R.ndim == 3:
        direction_car = ray_cam @ np.swapaxes(R, -1, -2)
        origin = np.broadcast_to(t[:, None, :], direction_car.shape).copy()
    else:
        direction_car = ray_cam @ R.T
        origin = np.broadcast_to(t, direction_car.shape).copy()
    return origin, direction_car
