"""A plain OpenCV per-frame solution, the reference that mdh's joint estimator must beat.

It is what a user would script with OpenCV alone: per frame and camera ``cv2.solvePnP`` on the car
targets; the body by ``cv2.solvePnP`` in one camera (6DoF, composed with that camera's
orientation) or, with two cameras, ``cv2.triangulatePoints`` of the targets both see and a
Kabsch fit. Kept beside the fast path for benchmarks and tests, like a brute-force reference.
"""

import cv2
import numpy as np

from mdh_core.geometry.camera import undistort_points
from mdh_core.solve.solver import build_observations
from mdh_core.geometry.transforms import invert_transform, rigid_fit, transform_from

_CRIT = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 50, 1e-10)


def _pnp(obj, img, K, dist):
    ok, rvec, tvec = cv2.solvePnP(obj, img, K, dist, flags=cv2.SOLVEPNP_SQPNP)
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, K, dist, rvec, tvec, _CRIT)
    return transform_from(cv2.Rodrigues(rvec)[0], tvec.ravel())


def opencv_baseline(case, tracks, body="head", method="auto"):
    """Per-frame OpenCV poses of one body.

    Parameters
    ----------
    case : Case
    tracks : Tracks
    body : str
    method : {"auto", "6dof", "3d"}
        ``auto``: triangulate with the first two cameras when there are two, else 6DoF.

    Returns
    -------
    frames : ndarray (F,)
        Case frames (each camera's video frame + its ``frame_shift``).
    T_car_from_body : ndarray (F, 4, 4)  (NaN where not solvable)
    """
    from mdh_core.io.timing import tracks_in_case_frames

    tracks, _ = tracks_in_case_frames(case, tracks)         # video frames -> case frames
    frames = np.unique(tracks.frame)
    obs, cam_ids, body_names = build_observations(case, tracks, frames)
    b = body_names.index(body)
    cams = [case.cameras[c].calibration for c in cam_ids]
    use_3d = method == "3d" or (method == "auto" and len(cams) >= 2)
    out = np.full((len(frames), 4, 4), np.nan)
    for f in range(len(frames)):
        mf = obs.frame == f
        T_cam_from_car = {}
        for c, cam in enumerate(cams):
            m = mf & (obs.camera == c) & (obs.body < 0)
            if m.sum() >= 4:
                T_cam_from_car[c] = _pnp(obs.pts_mm[m], obs.uv_px[m], cam.K, cam.dist)
        if use_3d and 0 in T_cam_from_car and 1 in T_cam_from_car:
            m0 = mf & (obs.camera == 0) & (obs.body == b)
            m1 = mf & (obs.camera == 1) & (obs.body == b)
            t0 = {t: i for t, i in zip(obs.target[m0], np.flatnonzero(m0))}
            t1 = {t: i for t, i in zip(obs.target[m1], np.flatnonzero(m1))}
            common = [t for t in t0 if t in t1]
            if len(common) >= 3:
                i0 = [t0[t] for t in common]
                i1 = [t1[t] for t in common]
                x0 = undistort_points(obs.uv_px[i0], cams[0].K, cams[0].dist)
                x1 = undistort_points(obs.uv_px[i1], cams[1].K, cams[1].dist)
                X = cv2.triangulatePoints(T_cam_from_car[0][:3], T_cam_from_car[1][:3], x0.T, x1.T)
                X = (X[:3] / X[3]).T
                out[f] = rigid_fit(X, obs.pts_mm[i0])[0]
                continue
        best = None
        for c in T_cam_from_car:
            m = mf & (obs.camera == c) & (obs.body == b)
            if m.sum() >= 4 and (best is None or m.sum() > best[1].sum()):
                best = (c, m)
        if best is not None:
            c, m = best
            out[f] = invert_transform(T_cam_from_car[c]) @ _pnp(obs.pts_mm[m], obs.uv_px[m], cams[c].K, cams[c].dist)
    return frames, out
