"""Gap filling of a body's pose track (``[solve] fill_gaps_ms``; never by default).

A gap is a run of consecutive frames without a pose (or whose pose is ``rejected``: those
rows stay as they are and are not bridged) between two frames with one. Its length is
``n_missing * 1000 / fps`` ms; gaps up to ``fill_gaps_ms`` are bridged by a cubic polynomial in
time fitted (least squares) to up to ``FILL_NEIGHBOURS`` poses on each side of the gap: the
translation of the body origin in ``car`` (mm) directly, the rotation as the rotation vector
relative to the last pose before the gap (for small rotations across a gap this is SLERP's
tangent space; with one pose on a side the fit is linear, i.e. SLERP between the two). Filled
rows have ``status = "filled"``, ``n_obs = 0``, ``rms_px`` NaN.

Covariance of a filled pose: the fit is linear in the neighbours, ``x(t) = sum_k w_k(t) x_k``, so
its covariance is ``sum_k w_k^2 C_k`` (neighbours independent, as the per-frame solve makes them),
plus the motion model's: a white jerk (:mod:`mdh_core.solve.smooth`'s densities) integrated over
the time ``tau`` to the nearest posed frame, variance ``q^2 tau^5 / 20`` per coordinate. The sigma
grows from the gap's edges to its middle.
"""

from itertools import pairwise

import numpy as np
from scipy.spatial.transform import Rotation

from mdh_core.geometry.transforms import transform_from
from mdh_core.solve.smooth import DEFAULT_JERK_MM_MS3, DEFAULT_JERK_RAD_MS3

#: Posed frames used on each side of a gap.
FILL_NEIGHBOURS = 3
#: Degree of the fitted polynomial (cubic) when both sides have >= 2 poses; else linear.
FILL_DEGREE = 3


def find_gaps(frames, usable, fps, fill_gaps_ms):
    """Runs of missing frames to bridge.

    Parameters
    ----------
    frames : ndarray of int, shape (N,)
        Frames with a pose row, sorted.
    usable : ndarray of bool, shape (N,)
        Rows that may serve as neighbours (not ``rejected``).
    fps : float
    fill_gaps_ms : float

    Returns
    -------
    list of (i_before, i_after, missing_frames)
        Row indices (into ``frames``) of the usable poses around the gap and the frames to fill.
    """
    idx = np.flatnonzero(usable)
    out = []
    dt_ms = 1000.0 / fps
    for a, b in pairwise(idx):
        n_missing = int(frames[b] - frames[a]) - 1
        if n_missing <= 0 or n_missing * dt_ms > fill_gaps_ms + 1e-9:
            continue
        have = set(frames[a + 1:b].tolist())              # rejected rows inside: kept, not filled
        missing = np.array([f for f in range(int(frames[a]) + 1, int(frames[b])) if f not in have], dtype=int)
        if len(missing):
            out.append((int(a), int(b), missing))
    return out


def _fit_weights(t_k, t, degree):
    """Weights ``w`` (len(t), len(t_k)) of a least-squares polynomial fit evaluated at ``t``."""
    A = np.vander(t_k, degree + 1)
    return np.vander(t, degree + 1) @ np.linalg.pinv(A)


def fill_track(frames, time_ms, T_car_from_body, cov, usable, fps, fill_gaps_ms, time_of):
    """Poses and covariances of the frames in the gaps of one track.

    Parameters
    ----------
    frames : ndarray of int, shape (N,)
    time_ms : ndarray, shape (N,)
    T_car_from_body : ndarray, shape (N, 4, 4)
    cov : ndarray, shape (N, 6, 6)
        Pose covariance ``(w rad, v mm)`` per row (NaN allowed: then the filled covariance is NaN).
    usable : ndarray of bool, shape (N,)
    fps : float
    fill_gaps_ms : float
    time_of : callable
        Case frame(s) -> time_ms.

    Returns
    -------
    frames_f : ndarray of int (G,)
    time_ms_f : ndarray (G,)
    T_f : ndarray (G, 4, 4)
    cov_f : ndarray (G, 6, 6)
    """
    fr_out, T_out, cov_out = [], [], []
    idx = np.flatnonzero(usable)
    for a, b, missing in find_gaps(frames, usable, fps, fill_gaps_ms):
        ia = int(np.searchsorted(idx, a))
        ib = int(np.searchsorted(idx, b))
        left = idx[max(0, ia - FILL_NEIGHBOURS + 1): ia + 1]
        right = idx[ib: ib + FILL_NEIGHBOURS]
        nb = np.concatenate([left, right])
        degree = FILL_DEGREE if (len(left) >= 2 and len(right) >= 2) else 1
        t0 = time_ms[a]
        t_k = time_ms[nb] - t0
        t = time_of(missing) - t0
        W = _fit_weights(t_k, t, degree)                     # (G, n)
        R_ref = Rotation.from_matrix(T_car_from_body[a, :3, :3])
        rv = (Rotation.from_matrix(T_car_from_body[nb, :3, :3]) * R_ref.inv()).as_rotvec()  # (n, 3)
        xyz = T_car_from_body[nb, :3, 3]
        rv_f = W @ rv
        xyz_f = W @ xyz
        R_f = (Rotation.from_rotvec(rv_f) * R_ref).as_matrix()
        tau = np.minimum(np.abs(t), np.abs(time_ms[b] - t0 - t))   # ms to the nearest posed frame
        c = np.einsum("gk,kij->gij", W ** 2, cov[nb])
        c[:, :3, :3] += np.eye(3) * (DEFAULT_JERK_RAD_MS3 ** 2 * tau ** 5 / 20.0)[:, None, None]
        c[:, 3:, 3:] += np.eye(3) * (DEFAULT_JERK_MM_MS3 ** 2 * tau ** 5 / 20.0)[:, None, None]
        fr_out.append(missing)
        T_out.append(transform_from(R_f, xyz_f))
        cov_out.append(c)
    if not fr_out:
        return np.zeros(0, int), np.zeros(0), np.zeros((0, 4, 4)), np.zeros((0, 6, 6))
    fr = np.concatenate(fr_out)
    return fr, time_of(fr), np.concatenate(T_out), np.concatenate(cov_out)


def fill_gaps(tracks, covariances, fps, fill_gaps_ms, time_of):
    """Bridge every body track's gaps up to ``fill_gaps_ms``; returns new tracks and covariances.

    Parameters
    ----------
    tracks : list of mdh_core.io.tables.PoseTrack
        With the extra columns of the solver (``status`` included).
    covariances : dict name -> ndarray (N, 6, 6)
    fps : float
    fill_gaps_ms : float
        0 or None: nothing is filled.
    time_of : callable
        Case frame(s) -> time_ms.

    Returns
    -------
    tracks : list of PoseTrack
        Rows merged in frame order; filled rows have ``status = "filled"``.
    covariances : dict
    n_filled : dict name -> int
    """
    from mdh_core.io.tables import PoseTrack, status_of
    from mdh_core.solve.pose import sigma_from_cov

    n_filled = {t.name: 0 for t in tracks}
    if not fill_gaps_ms:
        return tracks, covariances, n_filled
    out, cov_out = [], dict(covariances)
    for tr in tracks:
        st = status_of(tr)
        fr, tm, T, cov = fill_track(tr.frame, tr.time_ms, tr.T_car_from_body, covariances[tr.name],
                                    st != "rejected", fps, fill_gaps_ms, time_of)
        if len(fr) == 0:
            out.append(tr)
            continue
        sig_mm, sig_deg = sigma_from_cov(cov)
        new_extra = {"rms_px": np.full(len(fr), np.nan), "sigma_mm": sig_mm, "sigma_deg": sig_deg,
                     "n_obs": np.zeros(len(fr)), "status": np.full(len(fr), "filled", dtype=object)}
        frames = np.concatenate([tr.frame, fr])
        order = np.argsort(frames, kind="stable")
        extra = {}
        for k in set(tr.extra) | set(new_extra):
            old = tr.extra.get(k, np.full(len(tr), "ok" if k == "status" else np.nan, dtype=object if k == "status" else float))
            new = new_extra.get(k, np.full(len(fr), np.nan))
            extra[k] = np.concatenate([np.asarray(old, dtype=object if k == "status" else float), new])[order]
        out.append(PoseTrack(tr.name, frames[order], np.concatenate([tr.T_car_from_body, T])[order],
                             np.concatenate([tr.time_ms, tm])[order], extra))
        cov_out[tr.name] = np.concatenate([covariances[tr.name], cov])[order]
        n_filled[tr.name] = len(fr)
    return out, cov_out, n_filled
