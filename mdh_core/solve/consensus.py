"""Consensus re-check of the robust stage: the largest self-consistent set of a body's observations.

The robust stage of :func:`mdh_core.solve.pose.solve_joint` (Huber weights, from the initial poses)
finds a *compromise*. With few observations of a body in a frame (4-8 head targets, often one
camera), one gross outlier (a target locked 10-50 px off) can pull that compromise so far that the
outlier ends below ``OUTLIER_RESIDUAL_PX`` and good observations above it: the rejection step would
keep the outlier and drop the good ones.

Here, for every (frame, body) where the robust stage rejects one or more of the body's
observations (only those: a clean frame rejects nothing and pays nothing), poses are hypothesised
from subsets of the body's observations in that frame that leave out ``1..CONSENSUS_MAX_LEAVE_OUT``
of them (exhaustive, so a single outlier among any number of observations is always left out by
one hypothesis, and two by one hypothesis when ``n <= CONSENSUS_PAIRS_MAX_OBS``). Each subset is
fitted by plain least squares (the batched Levenberg-Marquardt of ``pose.py``, cameras held at their
robust-stage orientation) from two starts: OpenCV SQPnP on the subset's observations in the camera
that sees most of them, and the robust-stage pose. Every hypothesis is scored by the number of the
body's observations within ``outlier_px`` (consensus), ties by the RMS of those. The robust-stage
result is replaced only by a hypothesis with *strictly more* inliers, so where it already was the
consensus nothing changes (bit-identical poses downstream).

Why not a redescending loss (Tukey) from a robust start: it needs a start inside the basin of the
right solution, which is exactly what the outlier spoils; the exhaustive subsets guarantee the
right basin for up to ``CONSENSUS_MAX_LEAVE_OUT`` outliers at a cost of ``n + n(n-1)/2`` tiny
fits per affected (frame, body), all in one batched solve.

What it cannot do: tell the outlier when no redundancy is left. With 4 observations in one camera,
every 3-subset fits its 3 points exactly and all hypotheses tie; when the largest consensus is
reached by two or more *different* observation sets that fit about equally well
(``CONSENSUS_TIE_RMS_RATIO``, ``CONSENSUS_TIE_RMS_PX``) the (frame, body) is reported ambiguous,
and the solver marks the pose ``suspect`` (never a silently wrong ``ok``).
"""

from itertools import combinations

import cv2
import numpy as np

from mdh_core.geometry.transforms import invert_transform
from mdh_core.solve.joint_lm import (
    JointProblem,
    Observations,
    _active_slot_mask,
    _lm,
    residuals_jacobians,
)
from mdh_core.tolerances import MIN_POINTS_RIGID_FIT

#: Largest number of a body's observations a hypothesis leaves out (1: one outlier; 2: two).
CONSENSUS_MAX_LEAVE_OUT = 2
#: Leave-two-out subsets only up to this many observations of the body in the frame
#: (n (n - 1) / 2 = 45 pairs at 10); above it leave-one-out only, which still catches one outlier.
CONSENSUS_PAIRS_MAX_OBS = 10
#: Smallest subset fitted (points): 3 points are the minimum that fixes a rigid pose (6 unknowns,
#: 6 equations in one camera; in one camera up to the P3P ambiguity, which the scoring resolves
#: when a 4th observation exists).
CONSENSUS_MIN_SUBSET = MIN_POINTS_RIGID_FIT
#: Levenberg-Marquardt iterations per hypothesis (at most): scoring needs the pose to well within
#: OUTLIER_RESIDUAL_PX, not to solver precision (the winner is polished with the full iterations
#: afterwards); from SQPnP on a clean subset LM converges in 3-5 iterations.
CONSENSUS_LM_ITER = 10
#: A rival observation set of the same consensus size ties with the best one (the outlier cannot be
#: told) when its inlier RMS (px) is within this factor of the best one's (the ratio of the
#: alternatives check, ``integrity.ALT_RMS_RATIO``) ...
CONSENSUS_TIE_RMS_RATIO = 1.5
#: ... or below this (px): 5x the default 0.1 px target noise (``integrity.REJECT_RESIDUAL_FACTOR``
#: times ``DEFAULT_SIGMA_PX``), beyond which the chi-square test would reject the rival anyway, so
#: a rival fitting its inliers worse than this is not a plausible explanation of the image.
CONSENSUS_TIE_RMS_PX = 0.5


def _subsets(n):
    """Keep-masks (H, n) of the hypotheses for ``n`` observations (leave 1..k out, >= min size)."""
    out = []
    for k in range(1, CONSENSUS_MAX_LEAVE_OUT + 1):
        if n - k < CONSENSUS_MIN_SUBSET or (k >= 2 and n > CONSENSUS_PAIRS_MAX_OBS):
            break
        for drop in combinations(range(n), k):
            m = np.ones(n, dtype=bool)
            m[list(drop)] = False
            out.append(m)
    return np.array(out, dtype=bool).reshape(-1, n)


def _sqpnp(pts_mm, uv_px, K, dist):
    """``T_cam_from_obj`` (4, 4) from OpenCV SQPnP, or None when the points are degenerate."""
    if len(pts_mm) < CONSENSUS_MIN_SUBSET:
        return None
    try:
        ok, rvec, tvec = cv2.solvePnP(pts_mm.astype(np.float64), uv_px.astype(np.float64), K, dist,
                                      flags=cv2.SOLVEPNP_SQPNP)
    except cv2.error:   # degenerate subset (coincident image points): the other start remains
        return None
    if not ok or not np.all(np.isfinite(tvec)):
        return None
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(rvec)[0]
    T[:3, 3] = tvec.ravel()
    return T


def _pnp_start(pts_mm, uv_px, cams, T_cam_from_car, K, dist, fallback):
    """``T_car_from_body`` from SQPnP in the camera that sees most of the subset, else ``fallback``."""
    c = int(np.bincount(cams).argmax())
    m = cams == c
    T = _sqpnp(pts_mm[m], uv_px[m], K[c], dist[c])
    return fallback if T is None else invert_transform(T_cam_from_car[c]) @ T


def consensus_bodies(sub, r, bad, T_cam_from_car, T_car_from_body, K, dist, outlier_px, n_iter):
    """Replace the robust stage's rejections by the largest consensus, per (frame, body).

    Parameters
    ----------
    sub : mdh_core.solve.pose.Observations
        The M observations the robust stage was solved from.
    r : ndarray, shape (M, 2)
        Their residuals at the robust-stage poses (px).
    bad : ndarray of bool, shape (M,)
        Rejected by the robust stage (``|r| > outlier_px``).
    T_cam_from_car : ndarray, shape (F, C, 4, 4)
        Robust-stage camera orientations (mm); held fixed here.
    T_car_from_body : ndarray, shape (F, B, 4, 4)
        Robust-stage body poses (mm).
    K, dist : per-camera intrinsics (3, 3) and distortion coefficients
    outlier_px : float
        Inlier threshold of the consensus count (px).
    n_iter : int
        Levenberg-Marquardt iterations of the caller; hypotheses get at most ``CONSENSUS_LM_ITER``.

    Returns
    -------
    bad : ndarray of bool, shape (M,)
        Rejections after the consensus (changed only for (frame, body) whose consensus grew).
    T_car_from_body : ndarray, shape (F, B, 4, 4)
        Poses to polish from (the winning hypothesis where it replaced the robust result).
    ambiguous : ndarray of bool, shape (F, B)
        The largest consensus is reached by two or more different observation sets.
    """

    F, C = T_cam_from_car.shape[:2]
    B = T_car_from_body.shape[1]
    bad = bad.copy()
    Tb_out = T_car_from_body.copy()
    ambiguous = np.zeros((F, B), dtype=bool)
    units = np.unique(np.stack([sub.frame[bad & (sub.body >= 0)], sub.body[bad & (sub.body >= 0)]], 1), axis=0)
    if len(units) == 0:
        return bad, Tb_out, ambiguous
    # --- hypotheses of every unit, as the frames of one batched fit (one body slot, cameras fixed)
    fit_rows, fit_h, score_rows, score_h, h_unit, Tc_h, Tb_h = [], [], [], [], [], [], []
    unit_rows = []
    for u, (f, b) in enumerate(units):
        rows = np.flatnonzero((sub.frame == f) & (sub.body == b))
        unit_rows.append(rows)
        masks = _subsets(len(rows))
        for m in masks:
            g = rows[m]
            starts = (_pnp_start(sub.pts_mm[g], sub.uv_px[g], sub.camera[g], T_cam_from_car[f], K, dist,
                                 T_car_from_body[f, b]), T_car_from_body[f, b])
            for T0 in starts:
                h = len(h_unit)
                fit_rows.append(g)
                fit_h.append(np.full(len(g), h))
                score_rows.append(rows)
                score_h.append(np.full(len(rows), h))
                h_unit.append(u)
                Tc_h.append(T_cam_from_car[f])
                Tb_h.append(T0)
    H = len(h_unit)
    unit_rows_keep = [~bad[rows] for rows in unit_rows]
    scores = []
    if H:
        _, Tb_h, scores = _polish_and_score(sub, np.zeros(len(sub), dtype=int), np.zeros(C, dtype=bool),
                                            (fit_rows, fit_h), (score_rows, score_h), np.stack(Tc_h),
                                            np.stack(Tb_h)[:, None], np.ones((H, C), dtype=bool), K, dist,
                                            n_iter, outlier_px)
    for (f, b), h in zip(units, _winners(units, unit_rows, unit_rows_keep, h_unit, r, scores, bad, ambiguous)):
        if h is not None:
            Tb_out[f, b] = Tb_h[h, 0]
    return bad, Tb_out, ambiguous


def _winners(units, unit_rows, keep, h_unit, r, scores, bad, ambiguous):
    """Per unit (a frame's body or camera), the hypothesis that replaces the robust result (:func:`_choose`).

    Parameters
    ----------
    units : list of (frame, slot)
    unit_rows : list of ndarray of int
        Each unit's observation rows (disjoint).
    keep : list of ndarray of bool
        The robust stage's inliers among each unit's rows.
    h_unit : list of int
        The unit of each hypothesis.
    r : ndarray, shape (M, 2)
        Residuals at the robust-stage poses, px.
    scores : list
        Each hypothesis's :func:`_scores` entry.
    bad : ndarray of bool, shape (M,)
        Rejections; a winner's rows are set to its outliers, in place.
    ambiguous : ndarray of bool, shape (F, S)
        Set per unit, in place.

    Returns
    -------
    list of int or None
        Per unit, the winning hypothesis's index, None to keep the robust result.
    """
    h_unit = np.array(h_unit, dtype=int)
    e0 = np.linalg.norm(r, axis=1)
    out = []
    for u, (f, x) in enumerate(units):
        rows = unit_rows[u]
        hs = np.flatnonzero(h_unit == u)
        best, ambiguous[f, x] = _choose(keep[u], e0[rows], [scores[h] for h in hs])
        if best is None:
            out.append(None)
            continue
        bad[rows] = ~scores[hs[best]][0]
        out.append(int(hs[best]))
    return out


def _polish_and_score(sub, body, cam_free, fit, score, Tc_h, Tb_h, cam_ok_h, K, dist, n_iter, outlier_px):
    """Polish H hypotheses on their own observations (plain Levenberg-Marquardt from their starts)
    and score each on the observations it is judged on (:func:`_scores`).

    Parameters
    ----------
    sub : Observations
        The robust stage's observations.
    body : ndarray of int, shape (M,)
        Body index of each row in the hypotheses' problems (0: the one body; ``sub.body``: car rows).
    cam_free : ndarray of bool, shape (C,)
        Cameras estimated per hypothesis (none for a body's hypotheses).
    fit, score : (list of ndarray, list of ndarray)
        Rows of ``sub`` and their hypothesis index, per hypothesis: fitted on / scored on.
    Tc_h : ndarray, shape (H, C, 4, 4)
    Tb_h : ndarray, shape (H, B, 4, 4)
        Starts (B = 1 for a body's hypotheses, 0 for a camera's).
    cam_ok_h : ndarray of bool, shape (H, C)
        The free camera each hypothesis estimates.
    K, dist, n_iter, outlier_px
        As :func:`consensus_bodies`.

    Returns
    -------
    (ndarray (H, C, 4, 4), ndarray (H, B, 4, 4), list)
        The polished poses and the scores.
    """
    H, C, B = len(Tc_h), len(cam_free), Tb_h.shape[1]

    def observations(rows, hyps):
        r, h = np.concatenate(rows), np.concatenate(hyps)
        return Observations(h, sub.camera[r], body[r], sub.pts_mm[r], sub.uv_px[r], sub.target[r]), h

    hyp, _ = observations(*fit)
    prob = JointProblem(hyp, H, C, B, cam_free)
    active = _active_slot_mask(prob, cam_ok_h, np.ones((H, B), dtype=bool))
    Tc_h, Tb_h, _, _, _, _ = _lm(prob, Tc_h, Tb_h, K, dist, active, robust=False,
                                 n_iter=min(n_iter, CONSENSUS_LM_ITER))
    every, sh = observations(*score)
    r_h, _, _ = residuals_jacobians(JointProblem(every, H, C, B, cam_free), Tc_h, Tb_h, K, dist)
    return Tc_h, Tb_h, _scores(r_h, sh, score[0], H, outlier_px)


def _scores(r_h, sh, score_rows, n_hyp, outlier_px):
    """Each hypothesis's score from the residuals of the observations it is judged on.

    Parameters
    ----------
    r_h : ndarray, shape (M, 2)
        Residuals, px, of every scored observation under its hypothesis.
    sh : ndarray of int, shape (M,)
        The hypothesis of each row (rows grouped by hypothesis, in order).
    score_rows : list of ndarray
        Per hypothesis, its scored rows (only their lengths are used).
    n_hyp : int
    outlier_px : float
        An observation within this of its projection is an inlier, px.

    Returns
    -------
    list of (ndarray of bool, int, float), one per hypothesis
        Its rows' inlier flags (in ``score_rows`` order), its inlier count and the RMS of its
        inliers' residuals, px (the form :func:`_choose` takes).
    """
    e_h = np.linalg.norm(r_h, axis=1)
    inl_h = e_h <= outlier_px
    count_h = np.bincount(sh, inl_h, minlength=n_hyp)
    rms_h = np.sqrt(np.bincount(sh, np.where(inl_h, e_h ** 2, 0.0), minlength=n_hyp) / np.maximum(count_h, 1))
    starts_h = np.cumsum([0] + [len(x) for x in score_rows])
    return [(inl_h[starts_h[h]:starts_h[h + 1]], int(count_h[h]), float(rms_h[h])) for h in range(n_hyp)]


def _choose(keep0, e0_px, hyps):
    """The winning hypothesis of one unit and whether the unit is ambiguous.

    Parameters
    ----------
    keep0 : ndarray of bool, shape (n,)
        The robust stage's inliers among the unit's n observations.
    e0_px : ndarray, shape (n,)
        Their residual norms at the robust-stage pose (px).
    hyps : list of (inlier mask (n,), inlier count, inlier RMS px)

    Returns
    -------
    best : int or None
        Index into ``hyps`` of the replacement, None to keep the robust result.
    ambiguous : bool
        Two or more different observation sets reach the largest consensus about equally well.
    """
    n0 = int(keep0.sum())
    rms0 = float(np.sqrt(np.mean(e0_px[keep0] ** 2))) if n0 else 0.0
    n_max = max([n0] + [h[1] for h in hyps])
    cand = [(tuple(m), rms, i) for i, (m, n, rms) in enumerate(hyps) if n == n_max]
    if n_max == n0:
        cand.append((tuple(keep0), rms0, None))
    tie_px = max(CONSENSUS_TIE_RMS_RATIO * min(c[1] for c in cand), CONSENSUS_TIE_RMS_PX)
    # the winner: the robust result unless a hypothesis explains more observations, or as many
    # but through a different set that the robust compromise fits clearly worse (it kept the outlier)
    best = None
    if n_max > n0 or (n0 and rms0 > tie_px):
        w = min((c for c in cand if c[2] is not None), key=lambda c: c[1])
        if w[0] != tuple(keep0):
            best = w[2]
    # the observation sets that explain the largest consensus about as well as the best one
    return best, bool(n_max > 0 and len({c[0] for c in cand if c[1] <= tie_px}) > 1)


def consensus_cameras(sub, r, bad, T_cam_from_car, cam_free, K, dist, outlier_px, n_iter):
    """The same consensus check for the per-frame orientation of dynamic cameras (car targets).

    Parameters
    ----------
    sub, r, bad, K, dist, outlier_px, n_iter
        As :func:`consensus_bodies`.
    T_cam_from_car : ndarray, shape (F, C, 4, 4)
        Robust-stage camera orientations (mm).
    cam_free : ndarray of bool, shape (C,)
        Dynamic cameras (only those are checked; a static camera is fitted to many frames).

    Returns
    -------
    bad : ndarray of bool, shape (M,)
    T_cam_from_car : ndarray, shape (F, C, 4, 4)
        Orientations to polish from.
    ambiguous : ndarray of bool, shape (F, C)
        The camera's largest consensus of car targets is reached by two or more different sets.
    """

    F, C = T_cam_from_car.shape[:2]
    bad = bad.copy()
    Tc_out = T_cam_from_car.copy()
    ambiguous = np.zeros((F, C), dtype=bool)
    sel = bad & (sub.body < 0) & cam_free[sub.camera]
    units = np.unique(np.stack([sub.frame[sel], sub.camera[sel]], 1), axis=0)
    if len(units) == 0:
        return bad, Tc_out, ambiguous
    fit_rows, fit_h, score_rows, score_h, h_unit, Tc_h, ok_h = [], [], [], [], [], [], []
    unit_rows = []
    for u, (f, c) in enumerate(units):
        rows = np.flatnonzero((sub.frame == f) & (sub.camera == c) & (sub.body < 0))
        unit_rows.append(rows)
        for m in _subsets(len(rows)):
            g = rows[m]
            T_pnp = _sqpnp(sub.pts_mm[g], sub.uv_px[g], K[c], dist[c])
            starts = [T_cam_from_car[f, c]] + ([] if T_pnp is None else [T_pnp])
            for T0 in starts:
                h = len(h_unit)
                Tc = T_cam_from_car[f].copy()
                Tc[c] = T0
                fit_rows.append(g)
                fit_h.append(np.full(len(g), h))
                score_rows.append(rows)
                score_h.append(np.full(len(rows), h))
                h_unit.append(u)
                Tc_h.append(Tc)
                ok = np.zeros(C, dtype=bool)
                ok[c] = True
                ok_h.append(ok)
    H = len(h_unit)
    scores = []
    if H:
        Tc_h, _, scores = _polish_and_score(sub, sub.body, cam_free, (fit_rows, fit_h), (score_rows, score_h),
                                            np.stack(Tc_h), np.zeros((H, 0, 4, 4)), np.stack(ok_h), K, dist,
                                            n_iter, outlier_px)
    keep = [~bad[rows] for rows in unit_rows]
    for (f, c), h in zip(units, _winners(units, unit_rows, keep, h_unit, r, scores, bad, ambiguous)):
        if h is not None:
            Tc_out[f, c] = Tc_h[h, c]
    return bad, Tc_out, ambiguous
