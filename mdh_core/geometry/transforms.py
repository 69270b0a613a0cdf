"""Rigid transforms, quaternions (scalar first) and the Kabsch/Umeyama rigid fit.

All transforms are 4x4 homogeneous matrices named ``T_a_from_b``: ``p_a = T_a_from_b @ p_b``.
Rotation maths is delegated to :class:`scipy.spatial.transform.Rotation`; this module adds
the project's conventions (scalar-first quaternions with ``qw >= 0``, batched 4x4 matrices)
and validators.
"""

import numpy as np
from scipy.spatial.transform import Rotation

from mdh_core.errors import MdhGeometryError, MdhInputError
from mdh_core.tolerances import ROTATION_ORTHONORMAL_TOL

# --- named tolerances, with their units ---
#: Points whose spread perpendicular to their best-fit line is below this are collinear (mm).
COLLINEAR_SPREAD_MM = 1e-3


__all__ = [
    "check_transform",
    "transform_from",
    "invert_transform",
    "apply_transform",
    "quat_from_matrix",
    "matrix_from_quat",
    "transform_from_quat_xyz",
    "quat_xyz_from_transform",
    "transform_from_rotvec_xyz",
    "rotvec_xyz_from_transform",
    "rotation_angle_deg",
    "rigid_fit",
    "check_not_collinear",
]


def check_transform(T, name="transform"):
    """Validate a rigid 4x4 transform (or a batch of them) and return it as float arrays.

    Parameters
    ----------
    T : array-like, shape (4, 4) or (..., 4, 4)
    name : str
        Used in the error message (e.g. ``"cam_left.json: T_car_from_cam"``).

    Returns
    -------
    T : ndarray, shape like the input, float64

    Raises
    ------
    MdhInputError
        Wrong shape, non-finite entries, last row not ``0 0 0 1``, or a rotation block
        that is not orthonormal with determinant +1 (tolerance ``ROTATION_ORTHONORMAL_TOL``).
    """
    try:
        T = np.asarray(T, dtype=float)
    except (TypeError, ValueError):
        raise MdhInputError(f"{name}: not a numeric 4x4 matrix")
    if T.ndim < 2 or T.shape[-2:] != (4, 4):
        raise MdhInputError(f"{name}: expected a 4x4 matrix, got shape {T.shape}")
    if not np.all(np.isfinite(T)):
        raise MdhInputError(f"{name}: contains NaN or infinite values")
    if np.max(np.abs(T[..., 3, :] - [0, 0, 0, 1])) > ROTATION_ORTHONORMAL_TOL:
        raise MdhInputError(f"{name}: last row must be 0 0 0 1")
    R = T[..., :3, :3]
    err = np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)).max()
    if err > ROTATION_ORTHONORMAL_TOL or np.any(np.linalg.det(R) <= 0):
        raise MdhInputError(
            f"{name}: rotation part is not a proper rotation (orthonormality error {err:.2g})"
        )
    return T


def transform_from(R, t):
    """Build ``T`` from rotation matrices and translations.

    Parameters
    ----------
    R : array-like, shape (..., 3, 3)
    t : array-like, shape (..., 3)

    Returns
    -------
    T : ndarray, shape (..., 4, 4)
    """
    R = np.asarray(R, dtype=float)
    t = np.asarray(t, dtype=float)
    shape = np.broadcast_shapes(R.shape[:-2], t.shape[:-1])
    T = np.zeros(shape + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def invert_transform(T):
    """Inverse of rigid transforms: ``T_b_from_a`` from ``T_a_from_b``.

    Parameters
    ----------
    T : array-like, shape (..., 4, 4)

    Returns
    -------
    T_inv : ndarray, shape (..., 4, 4)
    """
    T = np.asarray(T, dtype=float)
    R_t = np.swapaxes(T[..., :3, :3], -1, -2)
    t = T[..., :3, 3]
    return transform_from(R_t, -np.einsum("...ij,...j->...i", R_t, t))


def apply_transform(T, pts):
    """Map points: ``p_a = T_a_from_b @ p_b``.

    Parameters
    ----------
    T : array-like, shape (4, 4) or (F, 4, 4)
    pts : array-like, shape (N, 3) or (F, N, 3)

    Returns
    -------
    pts_a : ndarray, shape (N, 3), or (F, N, 3) when either input is batched
    """
    T = np.asarray(T, dtype=float)
    pts = np.asarray(pts, dtype=float)
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    if T.ndim == 2:
        return pts @ R.T + t
    if pts.ndim == 2:
        return np.einsum("fij,nj->fni", R, pts) + t[:, None, :]
    return np.einsum("fij,fnj->fni", R, pts) + t[:, None, :]


def quat_from_matrix(R):
    """Unit quaternions ``(qw, qx, qy, qz)``, scalar first, ``qw >= 0``.

    Parameters
    ----------
    R : array-like, shape (..., 3, 3)

    Returns
    -------
    q : ndarray, shape (..., 4)
    """
    R = np.asarray(R, dtype=float)
    flat = R.reshape(-1, 3, 3)
    q_xyzw = Rotation.from_matrix(flat).as_quat()
    q = np.concatenate([q_xyzw[:, 3:], q_xyzw[:, :3]], axis=1)
    q[q[:, 0] < 0] *= -1.0
    return q.reshape(R.shape[:-2] + (4,))


def matrix_from_quat(q):
    """Rotation matrices from scalar-first quaternions (normalised here).

    Parameters
    ----------
    q : array-like, shape (..., 4)  ``(qw, qx, qy, qz)``

    Returns
    -------
    R : ndarray, shape (..., 3, 3)
    """
    q = np.asarray(q, dtype=float)
    flat = q.reshape(-1, 4)
    R = Rotation.from_quat(flat[:, [1, 2, 3, 0]]).as_matrix()
    return R.reshape(q.shape[:-1] + (3, 3))


def transform_from_quat_xyz(q, xyz_mm):
    """``T`` from scalar-first quaternions and translations in mm: shapes (..., 4), (..., 3)."""
    return transform_from(matrix_from_quat(q), xyz_mm)


def quat_xyz_from_transform(T):
    """Split ``T`` into scalar-first quaternions (..., 4), ``qw >= 0``, and translations (..., 3)."""
    T = np.asarray(T, dtype=float)
    return quat_from_matrix(T[..., :3, :3]), T[..., :3, 3].copy()


def transform_from_rotvec_xyz(rotvec_rad, xyz_mm):
    """``T`` from rotation vectors (axis * angle, rad) and translations, shapes (..., 3), (..., 3)."""
    rotvec_rad = np.asarray(rotvec_rad, dtype=float)
    R = Rotation.from_rotvec(rotvec_rad.reshape(-1, 3)).as_matrix().reshape(rotvec_rad.shape[:-1] + (3, 3))
    return transform_from(R, xyz_mm)


def rotvec_xyz_from_transform(T):
    """Rotation vectors (..., 3) in rad and translations (..., 3) of ``T``."""
    T = np.asarray(T, dtype=float)
    R = T[..., :3, :3]
    rv = Rotation.from_matrix(R.reshape(-1, 3, 3)).as_rotvec().reshape(R.shape[:-2] + (3,))
    return rv, T[..., :3, 3].copy()


def rotation_angle_deg(T_a, T_b):
    """Angle of the relative rotation between two transforms (or batches), degrees, shape (...)."""
    R_a = np.asarray(T_a, dtype=float)[..., :3, :3]
    R_b = np.asarray(T_b, dtype=float)[..., :3, :3]
    R_rel = np.swapaxes(R_a, -1, -2) @ R_b
    # rotation-vector magnitude: accurate for small angles, unlike arccos of the trace
    mag = Rotation.from_matrix(R_rel.reshape(-1, 3, 3)).magnitude()
    return np.degrees(mag).reshape(R_rel.shape[:-2])


def check_not_collinear(pts_mm, name="points", min_spread_mm=COLLINEAR_SPREAD_MM):
    """Raise :class:`MdhGeometryError` when points are (nearly) collinear or coincident.

    Parameters
    ----------
    pts_mm : array-like, shape (N, 3)
    name : str
        What the points are, for the message.
    min_spread_mm : float
        Required RMS distance of the points from their best-fit line (mm).
    """
    pts = np.asarray(pts_mm, dtype=float)
    if len(pts) < 3:
        raise MdhGeometryError(f"{name}: {len(pts)} points, at least 3 non-collinear points are needed")
    centred = pts - pts.mean(axis=0)
    s = np.linalg.svd(centred, compute_uv=False)
    spread = s[1] / np.sqrt(len(pts)) if len(s) > 1 else 0.0
    if spread < min_spread_mm:
        raise MdhGeometryError(
            f"{name}: the {len(pts)} points are collinear (spread {spread:.3g} mm off their line)"
        )


def rigid_fit(pts_a_mm, pts_b_mm, weights=None, with_scale=False):
    """Kabsch/Umeyama least-squares fit ``T_a_from_b`` with ``pts_a ~ T_a_from_b @ pts_b``.

    Parameters
    ----------
    pts_a_mm, pts_b_mm : array-like, shape (N, 3)
        Corresponding points in frames ``a`` and ``b``.
    weights : array-like, shape (N,), optional
        Non-negative weights.
    with_scale : bool
        Umeyama similarity: also fit a uniform scale (returned separately).

    Returns
    -------
    T_a_from_b : ndarray, shape (4, 4)
        Rigid part (rotation and translation; the scale is not folded in).
    residuals_mm : ndarray, shape (N,)
        ``|pts_a - s * R pts_b - t|`` per point.
    scale : float
        1.0 unless ``with_scale``.

    Raises
    ------
    MdhGeometryError
        Fewer than 3 points or collinear points (rotation about their line undetermined).
    """
    a = np.asarray(pts_a_mm, dtype=float)
    b = np.asarray(pts_b_mm, dtype=float)
    if a.shape != b.shape or a.ndim != 2 or a.shape[1] != 3:
        raise MdhInputError(f"rigid_fit: shapes {a.shape} and {b.shape} do not match (N, 3)")
    check_not_collinear(b, "rigid fit source points")
    w = np.ones(len(a)) if weights is None else np.asarray(weights, dtype=float)
    w = w / w.sum()
    mu_a = w @ a
    mu_b = w @ b
    A = a - mu_a
    B = b - mu_b
    cov = (A * w[:, None]).T @ B
    U, S, Vt = np.linalg.svd(cov)
    D = np.eye(3)
    D[2, 2] = np.sign(np.linalg.det(U @ Vt)) or 1.0
    R = U @ D @ Vt
    scale = 1.0
    if with_scale:
        var_b = np.sum(w * np.sum(B**2, axis=1))
        scale = float(np.sum(S * np.diag(D)) / var_b)
    t = mu_a - scale * R @ mu_b
    residuals = np.linalg.norm(a - (scale * b @ R.T + t), axis=1)
    return transform_from(R, t), residuals, scale
