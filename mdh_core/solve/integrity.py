"""Solver integrity: is each frame's body pose the one its observations support?

Two checks after the per-frame joint solve (:func:`mdh_core.solve.pose.solve_joint`), both per
(frame, body), giving the ``status`` column of ``poses.csv`` (docs/contract.md):

1. **Alternatives of a single view** (:func:`check_alternatives`). A body seen by one camera only
   (6DoF) can have two poses that explain its image almost equally well: the mirror/flip
   ambiguity of a small or nearly planar target set seen nearly face-on. The alternatives are
   OpenCV's ``solvePnPGeneric`` solutions (IPPE's two for a nearly planar set, SQPnP's) and
   the chosen pose flipped by ``FLIP_START_DEG`` about the camera's x and y axes through the
   targets' centroid, each refined by Levenberg-Marquardt (``cv2.solvePnPRefineLM``) with the
   camera pose of the joint solve held. An alternative that differs from the chosen pose by more
   than ``DISTINCT_MM`` or ``DISTINCT_DEG`` and

   - has a smaller RMS residual by more than the factor ``SWITCH_RMS_FACTOR`` while the chosen
     one is more than ``AMBIGUITY_RMS_FACTOR`` above what the noise predicts: the frame is
     re-solved from it (the chosen pose was a local minimum) and stays ``ok`` unless the next
     best alternative is within the ambiguity factor of it;
   - has an RMS residual within ``AMBIGUITY_RMS_FACTOR`` of the chosen one, or of the RMS the
     noise predicts (whichever is larger): ``suspect`` (the image does not tell the two apart).

   The noise ``sigma_px`` comes from the car targets (below) and is estimated first. Only views
   whose geometry can allow a near-equal alternative are compared (few targets, nearly planar,
   or a large rotation sigma: ``ALTERNATIVES_*``), so that the check costs little elsewhere.

2. **Chi-square test of the residual** (:func:`chi_square_status`). ``sum |r|^2 / sigma_px^2``
   of the body's observations against a chi-square with ``2 n_obs - 6`` degrees of freedom;
   ``sigma_px`` (per image coordinate) is estimated from the car targets' residuals of the same
   solve, or ``DEFAULT_SIGMA_PX`` when they are too few. ``p < CHI2_P_SUSPECT``: ``suspect``;
   RMS residual per coordinate beyond ``REJECT_RESIDUAL_FACTOR`` times ``sigma_px``: ``rejected``.

A posteriori variance factor: the joint solve scales every covariance by the pooled residual
variance; a frame whose own residual is larger than that (the frames flagged by the chi-square
test) gets its covariance scaled by its own variance factor ``chi2 / dof`` as well, so that
its sigma_mm grows with the evidence against it (the issue's wrong frame reported 2.2 mm).
"""

import cv2
import numpy as np
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

# --- named thresholds, with their units ---
#: Chi-square test: a frame whose residual has p below this is ``suspect``.
CHI2_P_SUSPECT = 1e-3
#: RMS residual per coordinate beyond this multiple of ``sigma_px``: ``rejected``.
REJECT_RESIDUAL_FACTOR = 5.0
#: Tracking noise per image coordinate (px) when the car targets give too few degrees of freedom.
DEFAULT_SIGMA_PX = 0.1
#: The tracking noise the tests assume is at least this, px per coordinate. Below it a residual
#: measures what the projection model leaves out (a target's thickness and flatness, the lens model,
#: the head scan), not a wrong pose: with the model fit of ``correlation_advanced``
#: (:mod:`mdh_core.track.model_fit`) the static car targets of the fastcase crash gave 0.0037 px
#: and the head, moving 80 px/frame, 0.007 px RMS, so 7 of its 10 right poses failed the test.
SIGMA_FLOOR_PX = 0.01
#: Degrees of freedom the car targets must leave for their ``sigma_px`` to be used.
MIN_SIGMA_DOF = 30
#: An alternative pose is a different pose when it is this far from the chosen one (mm, deg).
DISTINCT_MM = 5.0
DISTINCT_DEG = 5.0
#: An alternative whose RMS residual is within this factor of the chosen one makes the frame ``suspect``.
AMBIGUITY_RMS_FACTOR = 1.5
#: An alternative whose RMS residual is smaller than the chosen one's by this factor replaces it.
SWITCH_RMS_FACTOR = 1.2
#: Perturbed starts: the chosen pose rotated by this about the camera's x and y axes (deg).
FLIP_START_DEG = 40.0
#: A target set is "nearly planar" (IPPE applies) when its smallest principal extent is below
#: this fraction of its largest.
PLANAR_RATIO = 0.1
#: Which single-view poses are compared with their alternatives (the others cost nothing): those
#: seen through at most this many targets, or a nearly planar set (``PLANAR_RATIO``), or whose
#: rotation 1-sigma exceeds ``ALTERNATIVES_SIGMA_DEG`` (deg). A well-conditioned view has no
#: near-equal alternative; a wrong local minimum there fails the chi-square test instead.
ALTERNATIVES_MAX_TARGETS = 5
ALTERNATIVES_SIGMA_DEG = 1.0

STATUS_OK, STATUS_SUSPECT, STATUS_REJECTED, STATUS_FILLED = "ok", "suspect", "rejected", "filled"
_RANK = {STATUS_OK: 0, STATUS_FILLED: 0, STATUS_SUSPECT: 1, STATUS_REJECTED: 2}


def worst(a, b):
    """Element-wise the more severe of two status arrays (``rejected`` > ``suspect`` > ``ok``)."""
    ra = np.vectorize(_RANK.get, otypes=[int])(a) if len(a) else np.zeros(0, int)
    rb = np.vectorize(_RANK.get, otypes=[int])(b) if len(b) else np.zeros(0, int)
    return np.where(rb > ra, b, a).astype(object)


def sigma_px_from_car(cam_rms_px, n_car_obs, n_free_cam_frames):
    """Tracking noise per image coordinate (px) from the car targets' residuals.

    Parameters
    ----------
    cam_rms_px : ndarray, shape (F, C)
        RMS residual length of each camera's car targets per frame (px), NaN where unsolved.
    n_car_obs : ndarray of int, shape (F, C)
        Car-target observations behind each RMS.
    n_free_cam_frames : int
        (frame, camera) orientations estimated from them (6 unknowns each).

    Returns
    -------
    float
        ``sqrt(sum |r|^2 / (2 N - 6 n))``, at least ``SIGMA_FLOOR_PX``, or ``DEFAULT_SIGMA_PX``
        with fewer than ``MIN_SIGMA_DOF`` degrees of freedom.
    """
    ok = np.isfinite(cam_rms_px) & (n_car_obs > 0)
    ss = float(np.sum(cam_rms_px[ok] ** 2 * n_car_obs[ok]))
    dof = 2 * int(n_car_obs[ok].sum()) - 6 * int(n_free_cam_frames)
    if dof < MIN_SIGMA_DOF or ss <= 0:
        return DEFAULT_SIGMA_PX
    return max(float(np.sqrt(ss / dof)), SIGMA_FLOOR_PX)


def chi_square_status(rms_px, n_obs, sigma_px):
    """Status and a posteriori variance factor of each pose from its residual.

    Parameters
    ----------
    rms_px : ndarray, shape (N,)
        RMS residual length of the body's observations (px).
    n_obs : ndarray, shape (N,)
        Observations of the body (2 coordinates each).
    sigma_px : float
        Tracking noise per coordinate (px).

    Returns
    -------
    status : ndarray of str, shape (N,)
    p_value : ndarray, shape (N,)
        NaN where ``2 n_obs - 6 <= 0`` (no redundancy: no test).
    variance_factor : ndarray, shape (N,)
        ``max(1, chi2 / dof)`` where the frame is not ``ok``, else 1.
    """
    rms_px = np.asarray(rms_px, float)
    n_obs = np.asarray(n_obs, float)
    dof = 2 * n_obs - 6
    x2 = rms_px ** 2 * n_obs / sigma_px ** 2
    test = (dof > 0) & np.isfinite(x2)
    p = np.full(len(rms_px), np.nan)
    p[test] = chi2.sf(x2[test], dof[test])
    status = np.full(len(rms_px), STATUS_OK, dtype=object)
    per_coord = np.where(test, np.sqrt(x2 / np.maximum(dof, 1)), 0.0)
    status[test & (p < CHI2_P_SUSPECT)] = STATUS_SUSPECT
    status[test & (per_coord > REJECT_RESIDUAL_FACTOR)] = STATUS_REJECTED
    factor = np.where(status != STATUS_OK, np.maximum(per_coord ** 2, 1.0), 1.0)
    return status, p, factor


def _rms(pts_mm, uv_px, rvec, tvec, K, dist):
    proj, _ = cv2.projectPoints(pts_mm, rvec, tvec, K, dist)
    return float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - uv_px) ** 2, axis=1))))


def _candidates(pts_mm, uv_px, K, dist, T_cam_from_body):
    """Refined alternative poses ``T_cam_from_body`` (4, 4) of one view, and their RMS (px)."""
    obj = np.ascontiguousarray(pts_mm, dtype=np.float64).reshape(-1, 1, 3)
    img = np.ascontiguousarray(uv_px, dtype=np.float64).reshape(-1, 1, 2)
    starts = []
    centred = pts_mm - pts_mm.mean(axis=0)
    sv = np.linalg.svd(centred, compute_uv=False)
    flags = [cv2.SOLVEPNP_SQPNP]
    if sv[-1] < PLANAR_RATIO * sv[0]:
        flags.append(cv2.SOLVEPNP_IPPE)
    for flag in flags:
        try:
            _, rvecs, tvecs, _ = cv2.solvePnPGeneric(obj, img, K, dist, flags=flag)
        except cv2.error:
            continue
        starts += [(np.asarray(r, float).reshape(3), np.asarray(t, float).reshape(3)) for r, t in zip(rvecs, tvecs)]
    # the chosen pose flipped about the camera's x and y axes through the targets' centroid
    R0, t0 = T_cam_from_body[:3, :3], T_cam_from_body[:3, 3]
    c_cam = R0 @ pts_mm.mean(axis=0) + t0
    for axis in (0, 1):
        for sign in (-1.0, 1.0):
            rv = np.zeros(3)
            rv[axis] = sign * np.radians(FLIP_START_DEG)
            dR = Rotation.from_rotvec(rv).as_matrix()
            R = dR @ R0
            starts.append((cv2.Rodrigues(R)[0].ravel(), dR @ (t0 - c_cam) + c_cam))
    out = []
    for rvec, tvec in starts:
        try:
            rvec, tvec = cv2.solvePnPRefineLM(obj, img, K, dist, rvec.reshape(3, 1).copy(), tvec.reshape(3, 1).copy())
        except cv2.error:
            continue
        if not (np.all(np.isfinite(rvec)) and np.all(np.isfinite(tvec))) or tvec[2, 0] <= 0:
            continue
        T = np.eye(4)
        T[:3, :3] = cv2.Rodrigues(rvec)[0]
        T[:3, 3] = tvec.ravel()
        out.append((T, _rms(obj, uv_px, rvec, tvec, K, dist)))
    return out


def _difference(T_a, T_b):
    """Origin distance (mm) and rotation angle (deg) between two poses (4, 4)."""
    d_mm = float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3]))
    d_deg = float(np.degrees(Rotation.from_matrix(T_a[:3, :3] @ T_b[:3, :3].T).magnitude()))
    return d_mm, d_deg


def _distinct(T_a, T_b):
    d_mm, d_deg = _difference(T_a, T_b)
    return d_mm > DISTINCT_MM or d_deg > DISTINCT_DEG


def check_alternatives(pts_mm, uv_px, K, dist, T_cam_from_body, sigma_px=DEFAULT_SIGMA_PX):
    """Compare one single-view body pose with the alternatives its image allows.

    Parameters
    ----------
    pts_mm : ndarray, shape (N, 3)
        The body's targets (body frame, mm) seen in the camera, N >= 4.
    uv_px : ndarray, shape (N, 2)
        Their measured image positions (px).
    K : ndarray (3, 3)
    dist : ndarray
    T_cam_from_body : ndarray (4, 4)
        The chosen pose (mm).
    sigma_px : float
        Tracking noise per coordinate (px). The RMS residual length the noise predicts at the
        true pose, ``sigma_px sqrt((2 N - 6) / N)``, is the floor of the residual comparisons: two
        poses that both fit within the noise are not told apart by their residuals.

    Returns
    -------
    status : {"ok", "suspect"}
    T_cam_from_body_best : ndarray (4, 4) or None
        A clearly better, different pose to re-solve the frame from (None: keep the chosen one).
    detail : dict
        ``rms_px`` (chosen), ``alt_rms_px``, ``alt_mm``, ``alt_deg`` of the closest-in-residual
        distinct alternative (NaN when none).
    """
    obj = np.ascontiguousarray(pts_mm, dtype=np.float64).reshape(-1, 1, 3)
    rv0 = cv2.Rodrigues(T_cam_from_body[:3, :3])[0]
    rms0 = _rms(obj, uv_px, rv0, T_cam_from_body[:3, 3].copy(), K, dist)
    distinct = []
    for T, rms in _candidates(pts_mm, uv_px, K, dist, T_cam_from_body):
        if _distinct(T, T_cam_from_body):
            distinct.append((rms, T, *_difference(T, T_cam_from_body)))
    detail = {"rms_px": rms0, "alt_rms_px": np.nan, "alt_mm": np.nan, "alt_deg": np.nan}
    if not distinct:
        return STATUS_OK, None, detail
    distinct.sort(key=lambda x: x[0])
    rms_a, T_a, d_mm, d_deg = distinct[0]
    detail.update(alt_rms_px=rms_a, alt_mm=d_mm, alt_deg=d_deg)
    n = len(pts_mm)
    floor = sigma_px * np.sqrt(max(2 * n - 6, 1) / n)
    if rms_a * SWITCH_RMS_FACTOR < rms0 and rms0 > AMBIGUITY_RMS_FACTOR * floor:
        # the chosen pose is a worse local minimum: the frame is re-solved from the better one;
        # it stays ambiguous when the chosen pose or another alternative comes close to it
        rivals = [rms0] + [r for r, T, _, _ in distinct[1:] if _distinct(T, T_a)]
        amb = min(rivals) <= AMBIGUITY_RMS_FACTOR * max(rms_a, floor)
        return (STATUS_SUSPECT if amb else STATUS_OK), T_a, detail
    if rms_a <= AMBIGUITY_RMS_FACTOR * max(rms0, floor):
        return STATUS_SUSPECT, None, detail
    return STATUS_OK, None, detail


def _weak_view(pts_mm, sigma_deg):
    """True when a single view of ``pts_mm`` (N, 3) may allow a near-equal alternative pose."""
    if len(pts_mm) <= ALTERNATIVES_MAX_TARGETS or not sigma_deg <= ALTERNATIVES_SIGMA_DEG:
        return True
    sv = np.linalg.svd(pts_mm - pts_mm.mean(axis=0), compute_uv=False)
    return bool(sv[-1] < PLANAR_RATIO * sv[0])


def check_solution(obs, res, cam_free, K, dist):
    """Integrity checks of a joint solve, in place: re-solves frames whose pose was a worse local
    minimum, scales the covariances of frames that fail the chi-square test, and returns the status.

    Parameters
    ----------
    obs : mdh_core.solve.pose.Observations
        The observations ``res`` was solved from (M rows).
    res : mdh_core.solve.pose.JointResult
        Updated in place (poses, covariances, RMS and inliers of re-solved frames; covariances
        of failed frames scaled).
    cam_free : ndarray of bool, shape (C,)
    K, dist : per-camera intrinsics (3, 3) and distortion coefficients

    Returns
    -------
    status : ndarray of str, shape (F, B)
        Per frame and body; meaningful where ``res.body_ok``.
    report : dict
        ``sigma_px`` (the noise the test assumed), ``n_checked`` (single-view poses compared with
        their alternatives), ``switched`` (list of (frame index, body index) re-solved from an
        alternative), ``alternatives`` (dict (f, b) -> detail of :func:`check_alternatives`).
    """
    from mdh_core.geometry.transforms import invert_transform
    from mdh_core.solve.pose import solve_joint

    F, B = res.body_ok.shape
    C = res.cam_ok.shape[1]
    status = np.full((F, B), STATUS_OK, dtype=object)
    report = {"n_checked": 0, "switched": [], "alternatives": {}}
    if B == 0:
        report["sigma_px"] = float("nan")
        return status, report
    kept = res.inlier if len(res.inlier) == len(obs) else np.ones(len(obs), bool)
    car = kept & (obs.body < 0)
    n_car = np.bincount(obs.frame[car] * C + obs.camera[car], minlength=F * C).reshape(F, C)
    n_free = int(np.sum(res.cam_ok & cam_free[None, :]))
    sigma_px = sigma_px_from_car(np.where(res.cam_ok, res.cam_rms_px, np.nan), n_car, n_free)
    report["sigma_px"] = sigma_px
    # --- 1. single-view bodies: alternatives of the image
    m_body = kept & (obs.body >= 0)
    n_cams_seeing = np.zeros((F, B), dtype=int)
    fbc = np.unique(np.stack([obs.frame[m_body], obs.body[m_body], obs.camera[m_body]], 1), axis=0)
    if len(fbc):
        np.add.at(n_cams_seeing, (fbc[:, 0], fbc[:, 1]), 1)
    single = res.body_ok & (n_cams_seeing == 1)
    switch_T = {}
    if single.any():
        order = np.lexsort((obs.body, obs.frame))
        key = obs.frame[order] * B + np.maximum(obs.body[order], 0)
        sel = m_body[order]
        order, key = order[sel], key[sel]
        starts = np.searchsorted(key, np.flatnonzero(single.ravel()))
        ends = np.searchsorted(key, np.flatnonzero(single.ravel()), side="right")
        from mdh_core.solve.pose import sigma_from_cov

        _, sigma_deg = sigma_from_cov(res.body_cov)
        for (f, b), s, e in zip(np.argwhere(single), starts, ends):
            g = order[s:e]
            if not _weak_view(obs.pts_mm[g], sigma_deg[f, b]):
                continue
            c = int(obs.camera[g[0]])
            T_cam_from_body = res.T_cam_from_car[f, c] @ res.T_car_from_body[f, b]
            st, T_best, detail = check_alternatives(obs.pts_mm[g], obs.uv_px[g], K[c], dist[c], T_cam_from_body,
                                                  sigma_px)
            report["n_checked"] += 1
            status[f, b] = st
            if st != STATUS_OK or T_best is not None:
                report["alternatives"][(int(f), int(b))] = detail
            if T_best is not None:
                switch_T[(int(f), int(b))] = invert_transform(res.T_cam_from_car[f, c]) @ T_best
    if switch_T:
        _resolve_frames(obs, res, switch_T, cam_free, K, dist, solve_joint, report)
    # --- 2. chi-square test of every pose's residual
    kept = res.inlier if len(res.inlier) == len(obs) else np.ones(len(obs), bool)
    mb = kept & (obs.body >= 0)
    n_obs = np.bincount(obs.frame[mb] * B + obs.body[mb], minlength=F * B).reshape(F, B)
    ok = res.body_ok
    st2, p, factor = chi_square_status(res.body_rms_px[ok], n_obs[ok], sigma_px)
    status[ok] = worst(status[ok], st2)
    res.body_cov[ok] *= factor[:, None, None]
    report["p_value"] = np.where(ok, 0.0, np.nan)
    report["p_value"][ok] = p
    return status, report


def _resolve_frames(obs, res, switch_T, cam_free, K, dist, solve_joint, report):
    """Re-solve the frames of ``switch_T`` ((f, b) -> T_car_from_body start) and keep each new
    solution where it lowers the body's residual."""
    frames = np.array(sorted({f for f, _ in switch_T}))
    rows = np.flatnonzero(np.isin(obs.frame, frames))
    sub = obs.select(np.isin(obs.frame, frames))
    sub.frame = np.searchsorted(frames, sub.frame)
    Tb0 = res.T_car_from_body[frames].copy()
    for (f, b), T in switch_T.items():
        Tb0[np.searchsorted(frames, f), b] = T
    r2 = solve_joint(sub, res.T_cam_from_car[frames], Tb0, cam_free, res.cam_ok[frames].copy(),
                     res.body_ok[frames].copy(), K, dist)
    scale = (res.sigma_px / max(r2.sigma_px, 1e-12)) ** 2   # the pooled variance of the whole solve
    for (f, b) in switch_T:
        i = int(np.searchsorted(frames, f))
        if not (r2.body_ok[i, b] and r2.body_rms_px[i, b] < res.body_rms_px[f, b]):
            continue
        res.T_car_from_body[f] = r2.T_car_from_body[i]
        res.T_cam_from_car[f] = r2.T_cam_from_car[i]
        res.body_cov[f] = r2.body_cov[i] * scale
        res.body_rms_px[f] = r2.body_rms_px[i]
        res.cam_rms_px[f] = r2.cam_rms_px[i]
        if res.body_ambiguous is not None and r2.body_ambiguous is not None:
            res.body_ambiguous[f] |= r2.body_ambiguous[i]     # the new solution's doubt is kept (consensus.py)
        if len(res.inlier) == len(obs):
            in_f = sub.frame == i
            res.inlier[rows[in_f]] = r2.inlier[in_f]
        report["switched"].append((int(f), int(b)))
