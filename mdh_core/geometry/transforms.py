"""Rigid transforms, quaternions (scalar first) and the Kabsch/Umeyama rigid fit.

All transforms are 4x4 homogeneous matrices named ``T_a_from_b``: ``p_a = T_a_from_b @ p_b``.
Rotation maths is closed-form numpy (no scipy: this module is part of the contract layer the
Blender add-on vendors): the same operations, in the same order, as
:class:`scipy.spatial.transform.Rotation`, which the tests use as the independent reference.
On top: the project's conventions (scalar-first quaternions with ``qw >= 0``, batched 4x4
matrices) and validators.
"""

import numpy as np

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


def _quat_xyzw_from_matrix(R):
    """Unit quaternions ``(x, y, z, w)`` of rotation matrices, shape (N, 3, 3) -> (N, 4).

    Markley's branch choice: the largest of ``R_00, R_11, R_22, trace`` decides which
    quaternion component is computed from a diagonal sum (never a difference of nearly equal
    numbers), the others from off-diagonal sums and differences; then one normalisation.
    Matrices that are not orthonormal to ``1e-12`` (off-diagonal of ``R R^T``) are first
    replaced by their nearest rotation ``U V^T``. Same operations in the same order as
    :meth:`scipy.spatial.transform.Rotation.from_matrix`, so the results are bit-identical.
    """
    R = np.array(R, dtype=float)
    if np.any(np.linalg.det(R) <= 0):
        raise MdhInputError("rotation matrix with a non-positive determinant (not a proper rotation)")
    gram = R @ np.swapaxes(R, -1, -2)
    orthogonal = np.all(np.isclose(gram, np.eye(3), atol=1e-12), axis=(-2, -1))
    if not np.all(orthogonal):
        U, _, Vt = np.linalg.svd(R[~orthogonal], full_matrices=False)
        R[~orthogonal] = U @ Vt
    tr = R[:, 0, 0] + R[:, 1, 1] + R[:, 2, 2]
    choice = np.argmax(np.stack([R[:, 0, 0], R[:, 1, 1], R[:, 2, 2], tr], axis=-1), axis=-1)
    r = lambda i, j: R[:, i, j]  # noqa: E731
    branches = (
        (1 - tr + 2 * r(0, 0), r(1, 0) + r(0, 1), r(2, 0) + r(0, 2), r(2, 1) - r(1, 2)),
        (r(1, 0) + r(0, 1), 1 - tr + 2 * r(1, 1), r(2, 1) + r(1, 2), r(0, 2) - r(2, 0)),
        (r(2, 0) + r(0, 2), r(2, 1) + r(1, 2), 1 - tr + 2 * r(2, 2), r(1, 0) - r(0, 1)),
        (r(2, 1) - r(1, 2), r(0, 2) - r(2, 0), r(1, 0) - r(0, 1), 1 + tr),
    )
    q = np.empty((len(R), 4))
    for b, comps in enumerate(branches):
        m = choice == b
        q[m] = np.stack(comps, axis=-1)[m]
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def _matrix_from_quat_xyzw(q):
    """Rotation matrices of unit quaternions ``(x, y, z, w)``, shape (N, 4) -> (N, 3, 3)."""
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    x2, y2, z2, w2 = x * x, y * y, z * z, w * w
    xy, zw, xz, yw, yz, xw = x * y, z * w, x * z, y * w, y * z, x * w
    return np.stack([
        x2 - y2 - z2 + w2, 2 * (xy - zw), 2 * (xz + yw),
        2 * (xy + zw), -x2 + y2 - z2 + w2, 2 * (yz - xw),
        2 * (xz - yw), 2 * (yz + xw), -x2 - y2 + z2 + w2,
    ], axis=-1).reshape(-1, 3, 3)


def _quat_xyzw_from_rotvec(rotvec):
    """Unit quaternions ``(x, y, z, w)`` of rotation vectors (rad), shape (N, 3) -> (N, 4).

    ``q = (sin(a/2) / a * rotvec, cos(a/2))`` with ``a = |rotvec|``; below ``a = 1e-3`` the
    Taylor series ``1/2 - a^2/48 + a^4/3840`` replaces ``sin(a/2) / a`` (no 0/0).
    """
    angle = np.linalg.norm(rotvec, axis=-1, keepdims=True)
    small = angle <= 1e-3
    angle2 = angle**2
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(small, 0.5 - angle2 / 48 + angle2**2 / 3840, np.sin(angle / 2) / angle)
    return np.concatenate([rotvec * scale, np.cos(angle / 2)], axis=-1)


def _rotvec_from_quat_xyzw(q):
    """Rotation vectors (rad, angle in [0, pi]) of unit quaternions ``(x, y, z, w)``, (N, 4) -> (N, 3).

    ``rotvec = a / sin(a/2) * (x, y, z)`` with ``a = 2 atan2(|xyz|, w)`` after choosing the
    sign with ``w >= 0``; below ``a = 1e-3`` the series ``2 + a^2/12 + 7 a^4/2880``.
    """
    flip = q[:, 3] < 0
    zero_w = q[:, 3] == 0
    flip |= zero_w & (q[:, 0] < 0)
    zero_wx = zero_w & (q[:, 0] == 0)
    flip |= zero_wx & (q[:, 1] < 0)
    flip |= zero_wx & (q[:, 1] == 0) & (q[:, 2] < 0)
    q = np.where(flip[:, None], -q, q)
    angle = 2 * np.arctan2(np.linalg.norm(q[:, :3], axis=-1, keepdims=True), q[:, 3:])
    small = angle <= 1e-3
    angle2 = angle**2
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(small, 2 + angle2 / 12 + 7 * angle2**2 / 2880, angle / np.sin(angle / 2.0))
    return scale * q[:, :3]


def quat_from_matrix(R):
    """Unit quaternions ``(qw, qx, qy, qz)``, scalar first, ``qw >= 0``.

    Closed form (Markley's robust branch choice, see :func:`_quat_xyzw_from_matrix`);
    equal to scipy's ``Rotation.from_matrix(R).as_quat()`` reordered, bit for bit.

    Parameters
    ----------
    R : array-like, shape (..., 3, 3)
        Rotation matrices (not exactly orthonormal ones are first made so, with an SVD).

    Returns
    -------
    q : ndarray, shape (..., 4)
    """
    R = np.asarray(R, dtype=float)
    q_xyzw = _quat_xyzw_from_matrix(R.reshape(-1, 3, 3))
    q = np.concatenate([q_xyzw[:, 3:], q_xyzw[:, :3]], axis=1)
    q[q[:, 0] < 0] *= -1.0
    return q.reshape(R.shape[:-2] + (4,))


def matrix_from_quat(q):
    """Rotation matrices from scalar-first quaternions (normalised here).

    Parameters
    ----------
    q : array-like, shape (..., 4)  ``(qw, qx, qy, qz)``, not all zero

    Returns
    -------
    R : ndarray, shape (..., 3, 3)
    """
    q = np.asarray(q, dtype=float)
    flat = q.reshape(-1, 4)[:, [1, 2, 3, 0]]
    norm = np.linalg.norm(flat, axis=-1, keepdims=True)
    if np.any(norm == 0):
        raise MdhInputError("quaternion (0, 0, 0, 0) is not a rotation")
    R = _matrix_from_quat_xyzw(flat / norm)
    return R.reshape(q.shape[:-1] + (3, 3))


def transform_from_quat_xyz(q, xyz_mm):
    """``T`` from scalar-first quaternions and translations in mm: shapes (..., 4), (..., 3)."""
    return transform_from(matrix_from_quat(q), xyz_mm)


def quat_xyz_from_transform(T):
    """Split ``T`` into scalar-first quaternions (..., 4), ``qw >= 0``, and translations (..., 3)."""
    T = np.asarray(T, dtype=float)
    return quat_from_matrix(T[..., :3, :3]), T[..., :3, 3].copy()


def transform_from_rotvec_xyz(rotvec_rad, xyz_mm):
    """``T`` from rotation vectors (axis * angle, rad) and translations, shapes (..., 3), (..., 3).

    Rodrigues' formula written through the half-angle quaternion, with a Taylor series below
    1e-3 rad (see :func:`_quat_xyzw_from_rotvec`).
    """
    rotvec_rad = np.asarray(rotvec_rad, dtype=float)
    q_xyzw = _quat_xyzw_from_rotvec(rotvec_rad.reshape(-1, 3))
    R = _matrix_from_quat_xyzw(q_xyzw).reshape(rotvec_rad.shape[:-1] + (3, 3))
    return transform_from(R, xyz_mm)


def rotvec_xyz_from_transform(T):
    """Rotation vectors (..., 3) in rad (angle in [0, pi]) and translations (..., 3) of ``T``."""
    T = np.asarray(T, dtype=float)
    R = T[..., :3, :3]
    rv = _rotvec_from_quat_xyzw(_quat_xyzw_from_matrix(R.reshape(-1, 3, 3))).reshape(R.shape[:-2] + (3,))
    return rv, T[..., :3, 3].copy()


def rotation_angle_deg(T_a, T_b):
    """Angle of the relative rotation between two transforms (or batches), degrees, shape (...)."""
    R_a = np.asarray(T_a, dtype=float)[..., :3, :3]
    R_b = np.asarray(T_b, dtype=float)[..., :3, :3]
    R_rel = np.swapaxes(R_a, -1, -2) @ R_b
    # 2 atan2(|q_xyz|, |q_w|): accurate for small angles, unlike arccos of the trace
    q = _quat_xyzw_from_matrix(R_rel.reshape(-1, 3, 3))
    mag = 2 * np.arctan2(np.linalg.norm(q[:, :3], axis=-1), np.abs(q[:, 3]))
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
