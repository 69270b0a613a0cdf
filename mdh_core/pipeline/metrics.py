"""Error measures against ground truth (validation, benchmarks, tests)."""

import numpy as np
from scipy.spatial import ConvexHull

from mdh_core.geometry.transforms import apply_transform, rotation_angle_deg


def hull_points(pts_mm):
    """Vertices of the convex hull of a point set, shape (H, 3).

    The largest displacement of a rigid body's points under a rigid error transform is a
    maximum of a convex function (``|A p + b|``), so it is attained at a hull vertex: evaluating
    the hull is exact and much cheaper than every mesh vertex.
    """
    pts = np.asarray(pts_mm, dtype=float)
    if len(pts) < 5:
        return pts
    return pts[ConvexHull(pts).vertices]


def surface_error_mm(T_est, T_true, pts_body_mm):
    """Largest displacement of the body's points between estimated and true poses, per frame.

    Parameters
    ----------
    T_est, T_true : ndarray, shape (F, 4, 4)
        ``T_car_from_body`` estimated and true.
    pts_body_mm : ndarray, shape (N, 3)
        Points of the body (e.g. the head mesh's vertices), body frame.

    Returns
    -------
    err_mm : ndarray, shape (F,)
        ``max_i |T_est p_i - T_true p_i|`` (mm).
    """
    h = hull_points(pts_body_mm)
    d = apply_transform(np.asarray(T_est), h) - apply_transform(np.asarray(T_true), h)
    return np.linalg.norm(d, axis=2).max(axis=1)


def pose_errors(T_est, T_true):
    """Translation error of the body origin (mm) and rotation error (deg), each shape (F,)."""
    T_est = np.asarray(T_est)
    T_true = np.asarray(T_true)
    return (np.linalg.norm(T_est[:, :3, 3] - T_true[:, :3, 3], axis=1),
            rotation_angle_deg(T_est, T_true))
