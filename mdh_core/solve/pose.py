"""Joint per-frame pose estimation: camera orientations and body poses from 2-D observations.

One estimator serves every case (docs/solver.md explains the maths):

- each *dynamic* camera ``c`` has an unknown ``T_cam_from_car`` per frame, observed through the
  car reference targets it sees;
- each body ``b`` has an unknown ``T_car_from_body`` per frame, observed through its targets in
  every camera that sees them.

All unknowns of a frame are estimated together by minimising the reprojection error of all
observations of that frame (Levenberg-Marquardt with Huber weights, then outlier rejection, checked
against the largest consensus of the body's observations where it rejects any
(:mod:`mdh_core.solve.consensus`), and a final plain least-squares polish). With two or more
cameras this is 3-D tracking (the head's depth comes from the baseline); with one camera it is
single-camera 6DoF. Frames are independent and solved as one vectorised batch: the normal
equations of all frames are assembled with ``np.bincount`` and solved with batched
``np.linalg.solve``.

The batched Levenberg-Marquardt machinery (observations, residuals and Jacobians, the normal
equations, the damped steps) is :mod:`mdh_core.solve.joint_lm`.
"""

from dataclasses import dataclass

import numpy as np

from mdh_core.solve.joint_lm import (  # noqa: F401  (re-exported: the solver's public names)
    HUBER_PX,
    LM_LAMBDA0,
    LM_MAX_ITER,
    LM_STEP_TOL,
    JointProblem,
    Observations,
    _active_slot_mask,
    _assemble,
    _lm,
    _usable,
    apply_step,
    residuals_jacobians,
)
from mdh_core.tolerances import MIN_POINTS_6DOF, MIN_POINTS_PNP, MIN_POINTS_RIGID_FIT

# --- named tolerances, with their units ---
#: Observations with a reprojection residual above this are rejected as mis-tracked (px) ...
OUTLIER_RESIDUAL_PX = 3.0
#: ... and, where the batch's residuals are small, already above this many times their median
#: (dimensionless; a 2-D Gaussian's residual norms have their median at 1.18 sigma, so 10 medians
#: are ~12 sigma: no good observation reaches it) ...
OUTLIER_MEDIANS = 10.0
#: ... but never below this (px). On the Blender far_side render a car target half under another's
#: card was seeded 2.9 px off at quality 0.99: under 3 px it was kept and moved the camera's
#: orientation in that frame by 0.6 mm (camera RMS 0.77 px against 0.05 px); the residuals of every
#: shipped scenario's runs stay below 0.3 px, so the floor leaves them as they were.
OUTLIER_FLOOR_PX = 1.0


def outlier_threshold_px(residual_norm_px, cap_px=OUTLIER_RESIDUAL_PX):
    """The rejection threshold for a batch's residuals, px.

    Parameters
    ----------
    residual_norm_px : ndarray, shape (M,)
        Reprojection residual norms after the robust stage, px.
    cap_px : float
        The largest threshold (:data:`OUTLIER_RESIDUAL_PX`), px.

    Returns
    -------
    float
        ``min(cap_px, max(OUTLIER_FLOOR_PX, OUTLIER_MEDIANS * median))``; ``cap_px`` without
        finite residuals.
    """
    r = np.asarray(residual_norm_px, dtype=float)
    r = r[np.isfinite(r)]
    if not r.size:
        return float(cap_px)
    return float(min(cap_px, max(OUTLIER_FLOOR_PX, OUTLIER_MEDIANS * float(np.median(r)))))


@dataclass
class JointResult:
    """Result of :func:`solve_joint`.

    Attributes
    ----------
    T_cam_from_car : ndarray, shape (F, C, 4, 4)
    T_car_from_body : ndarray, shape (F, B, 4, 4)
    cam_ok : ndarray of bool, shape (F, C)
    body_ok : ndarray of bool, shape (F, B)
    body_cov : ndarray, shape (F, B, 6, 6)
        Covariance of the body perturbation ``(w [rad], v [mm])`` (``v``: body origin in car).
    body_rms_px : ndarray, shape (F, B)
        RMS reprojection residual of the body's observations (px).
    cam_rms_px : ndarray, shape (F, C)
    inlier : ndarray of bool, shape (M,)
        Observations kept (False: rejected as outliers).
    sigma_px : float
        Pooled residual standard deviation used for the covariances (px).
    body_ambiguous : ndarray of bool, shape (F, B), or None
        The robust stage's consensus check (:mod:`mdh_core.solve.consensus`) found two or more
        different observation sets of the body equally consistent in that frame: the outlier
        cannot be told, the solver marks the pose ``suspect``. None: not checked.
    outlier_px : float
        The rejection threshold used (px, :func:`outlier_threshold_px` or the one given).
    """

    T_cam_from_car: np.ndarray
    T_car_from_body: np.ndarray
    cam_ok: np.ndarray
    body_ok: np.ndarray
    body_cov: np.ndarray
    body_rms_px: np.ndarray
    cam_rms_px: np.ndarray
    inlier: np.ndarray
    sigma_px: float
    body_ambiguous: np.ndarray = None
    outlier_px: float = OUTLIER_RESIDUAL_PX


def solve_joint(obs, T_cam_from_car0, T_car_from_body0, cam_free, cam_ok, body_ok, K, dist,
                n_iter=LM_MAX_ITER, outlier_px=None):
    """Estimate all camera and body poses of a batch of frames.

    Parameters
    ----------
    obs : Observations
        M observations; ``frame`` indexes the batch, ``camera`` the C cameras, ``body`` the B bodies.
    T_cam_from_car0 : ndarray, shape (F, C, 4, 4)
        Initial (for fixed cameras: final) camera orientations, mm.
    T_car_from_body0 : ndarray, shape (F, B, 4, 4)
        Initial body poses, mm.
    cam_free : ndarray of bool, shape (C,)
        True for dynamic cameras (estimated per frame), False for fixed ones.
    cam_ok, body_ok : ndarray of bool, shapes (F, C), (F, B)
        Which unknowns can be estimated in which frame (enough observations); observations of a
        camera or body that is not ok in their frame are ignored.
    K : sequence of C ndarrays (3, 3)
    dist : sequence of C ndarrays
    n_iter : int
    outlier_px : float, optional
        Observations whose residual exceeds this after the robust stage are rejected (px); None:
        :func:`outlier_threshold_px` of the robust stage's residuals.

    Returns
    -------
    JointResult
    """
    F, C = cam_ok.shape
    B = body_ok.shape[1]
    inlier = _usable(obs, cam_ok, body_ok)
    Tc = np.array(T_cam_from_car0, dtype=float)
    Tb = np.array(T_car_from_body0, dtype=float)
    ambiguous = np.zeros((F, B), dtype=bool)
    for stage in ("robust", "polish"):
        sub = obs.select(inlier)
        prob = JointProblem(sub, F, C, B, cam_free)
        active = _active_slot_mask(prob, cam_ok, body_ok)
        Tc, Tb, r, Jc, Jb, w = _lm(prob, Tc, Tb, K, dist, active,
                                   robust=(stage == "robust"), n_iter=n_iter)
        if stage == "robust":
            r_norm = np.linalg.norm(r, axis=1)
            if outlier_px is None:
                outlier_px = outlier_threshold_px(r_norm)
            bad = r_norm > outlier_px
            if B and np.any(bad & (sub.body >= 0)):
                # the compromise may have kept an outlier and dropped good ones: largest consensus
                from mdh_core.solve.consensus import consensus_bodies

                bad, Tb, amb = consensus_bodies(sub, r, bad, Tc, Tb, K, dist, outlier_px, n_iter)
                ambiguous |= amb
            if np.any(bad & (sub.body < 0) & cam_free[sub.camera]):
                # the same for the dynamic cameras' car targets; an ambiguous camera makes every
                # body it sees in that frame ambiguous
                from mdh_core.solve.consensus import consensus_cameras

                bad, Tc, amb_c = consensus_cameras(sub, r, bad, Tc, cam_free, K, dist, outlier_px, n_iter)
                if B and amb_c.any():
                    m = (sub.body >= 0) & amb_c[sub.frame, sub.camera]
                    ambiguous[sub.frame[m], sub.body[m]] = True
            idx = np.flatnonzero(inlier)
            inlier[idx[bad]] = False
            if bad.any():
                ok_c, _ = enough_observations(obs.select(inlier), F, C, B)
                cam_ok = cam_ok & (ok_c | ~cam_free[None, :])
                # a body counts only its observations in cameras still determined (a camera that
                # lost its car targets must not leave a body "ok" with no observation behind it)
                inlier &= _usable(obs, cam_ok, body_ok)
                _, ok_b = enough_observations(obs.select(inlier), F, C, B)
                body_ok = body_ok & ok_b
                inlier &= _usable(obs, cam_ok, body_ok)
    # covariance from the final (unweighted) normal equations
    H, _ = _assemble(prob, r, Jc, Jb, np.ones(len(sub)))
    r2 = np.sum(r * r, axis=1)
    n_par = active.sum()
    dof = max(2 * len(sub) - n_par, 1)
    sigma2 = float(r2.sum() / dof)
    H = np.where(active[:, :, None] & active[:, None, :], H, 0.0) + np.eye(prob.P) * (~active)[:, :, None]
    cov = np.linalg.pinv(H, hermitian=True) * sigma2
    n_cam_slots = prob.n_slots - B
    body_cov = np.stack([cov[:, 6 * (n_cam_slots + b): 6 * (n_cam_slots + b) + 6,
                             6 * (n_cam_slots + b): 6 * (n_cam_slots + b) + 6] for b in range(B)], axis=1) \
        if B else np.zeros((F, 0, 6, 6))

    def rms(mask_fn, n):
        out = np.full((F, n), np.nan)
        for k in range(n):
            m = mask_fn(k)
            s = np.bincount(sub.frame[m], r2[m], minlength=F)
            c = np.bincount(sub.frame[m], minlength=F)
            out[:, k] = np.where(c > 0, np.sqrt(s / np.maximum(c, 1)), np.nan)
        return out

    body_rms = rms(lambda b: sub.body == b, B)
    cam_rms = rms(lambda c: (sub.camera == c) & (sub.body < 0), C)
    return JointResult(Tc, Tb, cam_ok.copy(), body_ok.copy(), body_cov, body_rms, cam_rms,
                       inlier, np.sqrt(sigma2), ambiguous & body_ok,
                       OUTLIER_RESIDUAL_PX if outlier_px is None else float(outlier_px))


def enough_observations(obs, n_frames, n_cams, n_bodies, min_cam=MIN_POINTS_PNP,
                        min_mono=MIN_POINTS_6DOF, min_multi=MIN_POINTS_RIGID_FIT):
    """Which unknowns the observations determine, per frame.

    A camera is determined by >= ``min_cam`` car targets. A body is determined when one camera
    sees >= ``min_mono`` of its targets (6DoF), or >= ``min_multi`` of its targets are each seen
    by two or more cameras (3-D); only observations in determined cameras count for a body
    (fixed cameras: pass their observations with ``cam_ok`` True in the caller).

    Returns
    -------
    cam_ok : ndarray of bool, shape (F, C)
    body_ok : ndarray of bool, shape (F, B)
    """
    F, C, B = n_frames, n_cams, n_bodies
    car = obs.body < 0
    cam_count = np.bincount(obs.frame[car] * C + obs.camera[car], minlength=F * C).reshape(F, C)
    cam_ok = cam_count >= min_cam
    body_ok = np.zeros((F, B), dtype=bool)
    if B == 0 or (~car).sum() == 0:
        return cam_ok, body_ok
    m = ~car
    fb = obs.frame[m] * B + obs.body[m]
    mono = np.bincount(fb * C + obs.camera[m], minlength=F * B * C).reshape(F, B, C).max(axis=2)
    _, tcode = np.unique(obs.target[m].astype(str), return_inverse=True)
    key = fb.astype(np.int64) * (tcode.max() + 1) + tcode
    keys, n_cams_seen = np.unique(key, return_counts=True)
    multi_fb = keys[n_cams_seen >= 2] // (tcode.max() + 1)
    multi = np.bincount(multi_fb, minlength=F * B).reshape(F, B)
    body_ok = (mono >= min_mono) | (multi >= min_multi)
    return cam_ok, body_ok


def sigma_from_cov(cov):
    """1-sigma figures from body covariances (..., 6, 6).

    Returns
    -------
    sigma_mm : ndarray (...)
        ``sqrt(trace)`` of the origin-translation covariance: RMS 3-D 1-sigma of the body origin (mm).
    sigma_deg : ndarray (...)
        ``sqrt(trace)`` of the rotation covariance, in degrees.
    """
    sigma_deg = np.degrees(np.sqrt(np.maximum(np.trace(cov[..., :3, :3], axis1=-2, axis2=-1), 0)))
    sigma_mm = np.sqrt(np.maximum(np.trace(cov[..., 3:, 3:], axis1=-2, axis2=-1), 0))
    return sigma_mm, sigma_deg
