"""N-view triangulation and the explicit two-step 3-D path (triangulate, then rigid fit).

The joint estimator in :mod:`mdh_core.solve.pose` is mdh's default; this two-step path is what
classic 3-D tracking tools do and is kept for comparison (validation study) and as an
initialiser.
"""

import numpy as np

from mdh_core.geometry.camera import undistort_points
from mdh_core.errors import MdhGeometryError
from mdh_core.tolerances import MIN_POINTS_RIGID_FIT
from mdh_core.geometry.transforms import rigid_fit


def triangulate_points(uv_px, K, dist, T_cam_from_car):
    """Linear N-view (DLT) triangulation of points seen by V >= 2 cameras.

    The pixel positions are undistorted first; the homogeneous system of each point is solved by
    SVD: for two views the same equations, unweighted, as ``cv2.triangulatePoints`` on
    undistorted normalised coordinates, extended to V views.

    Parameters
    ----------
    uv_px : ndarray, shape (V, N, 2)
        Image positions of N points in V cameras (NaN where a camera does not see the point).
    K : sequence of V ndarrays (3, 3)
    dist : sequence of V ndarrays
    T_cam_from_car : ndarray, shape (V, 4, 4)

    Returns
    -------
    pts_car_mm : ndarray, shape (N, 3)
        NaN for points seen by fewer than two cameras.
    """
    uv_px = np.asarray(uv_px, dtype=float)
    V, N, _ = uv_px.shape
    xy = np.stack([undistort_points(uv_px[v], K[v], dist[v]) for v in range(V)])   # (V, N, 2)
    Pm = np.asarray(T_cam_from_car, dtype=float)[:, :3, :]                          # (V, 3, 4)
    rows = np.concatenate([xy[..., 0:1] * Pm[:, None, 2, :] - Pm[:, None, 0, :],
                           xy[..., 1:2] * Pm[:, None, 2, :] - Pm[:, None, 1, :]], axis=0)  # (2V, N, 4)
    seen = np.isfinite(uv_px).all(axis=2)                                             # (V, N)
    rows = np.where(np.concatenate([seen, seen])[:, :, None], rows, 0.0)
    A = np.transpose(np.nan_to_num(rows), (1, 0, 2))                                 # (N, 2V, 4)
    _, _, Vt = np.linalg.svd(A)
    X = Vt[:, -1, :]
    pts = X[:, :3] / X[:, 3:4]
    pts[seen.sum(axis=0) < 2] = np.nan
    return pts


def two_step_body_pose(uv_px, K, dist, T_cam_from_car, pts_body_mm):
    """Body pose by triangulating its targets, then a Kabsch rigid fit to their body coordinates.

    Parameters
    ----------
    uv_px : ndarray, shape (V, N, 2)
        The body's N targets in V cameras (NaN where not seen).
    K, dist : per-camera intrinsics
    T_cam_from_car : ndarray, shape (V, 4, 4)
    pts_body_mm : ndarray, shape (N, 3)
        The targets in the body frame.

    Returns
    -------
    T_car_from_body : ndarray, shape (4, 4)
    residuals_mm : ndarray, shape (n_used,)
        Rigid-fit residuals of the triangulated targets.

    Raises
    ------
    MdhGeometryError
        Fewer than three targets triangulated.
    """
    pts_car = triangulate_points(uv_px, K, dist, T_cam_from_car)
    ok = np.isfinite(pts_car).all(axis=1)
    if ok.sum() < MIN_POINTS_RIGID_FIT:
        raise MdhGeometryError(
            f"only {ok.sum()} targets are seen by two cameras, {MIN_POINTS_RIGID_FIT} are needed for 3-D tracking")
    T, res, _ = rigid_fit(pts_car[ok], np.asarray(pts_body_mm, dtype=float)[ok])
    return T, res
