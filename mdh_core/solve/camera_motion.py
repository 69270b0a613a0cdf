"""Camera trajectories over all frames: a motion model for dynamic cameras (``--camera-model smooth``).

A dynamic camera moves only by its mount's vibration and, off board, by the car's rigid motion;
both are smooth at high frame rates compared with the per-frame noise of a pose fitted to a few
car targets. This module estimates each dynamic camera's trajectory ``T_car_from_cam(t)`` from
all frames at once, then re-solves every body pose per frame with the cameras fixed to that
trajectory (the bodies keep their per-frame freedom: no smoothing of the head's own motion).

Steps (:func:`smooth_camera_solution`)
1. Per-frame camera poses from the car targets alone, with their covariance ``sigma^2 H^-1``.
2. For each dynamic camera, a Rauch-Tung-Striebel smoother of its centre ``c`` (mm, in ``car``)
   and rotation vector ``r`` (rad, relative to the first frame, in ``car``) with a white-jerk
   model per coordinate. The six jerk spectral densities are **estimated from the data**: they
   maximise the likelihood of the Kalman filter's innovations (the prediction-error
   decomposition), so a camera that vibrates harder or faster gets a looser model, and a still
   one a stiffer one; nothing is tuned to a vibration frequency.
3. Shocks: a sudden jolt of the mount is not smooth. A frame whose innovation is improbable under
   the fitted model (normalised innovation squared beyond ``JOLT_CHI2``, 6 degrees of freedom)
   starts a new segment, the model is re-fitted and the segments are smoothed independently, so a
   step is not smeared over its neighbours.
4. Every body is re-solved per frame with the cameras fixed to the smoothed trajectory
   (:func:`mdh_core.solve.pose.solve_joint`); its covariance adds the camera's smoothed covariance
   propagated through ``d body / d camera = -H_bb^-1 H_bc`` of that frame.

Coordinates: the estimator's camera perturbation ``(w, v)`` of ``T_cam_from_car`` (``R' = Rot(w) R``,
``t' = Rot(w) t + v``, in ``cam``) maps to the left rotation in ``car`` and the centre displacement
as ``w_car = -R_car_from_cam w`` and ``dc = -R_car_from_cam v`` (first order).
"""

import numpy as np
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from mdh_core.errors import MdhInputError
from mdh_core.geometry.transforms import invert_transform, transform_from
from mdh_core.io.case import CAMERA_MODELS  # the values of [solve] camera_model
from mdh_core.solve.pose import (
    JointProblem,
    JointResult,
    residuals_jacobians,
    solve_joint,
)
from mdh_core.solve.smooth import inverse_left_jacobian

#: Per-frame false-alarm probability of the jolt test (a frame beyond it starts a new segment).
JOLT_FALSE_ALARM = 1e-6
#: Normalised innovation squared (6 degrees of freedom) beyond which a frame is a jolt.
JOLT_CHI2 = float(chi2.isf(JOLT_FALSE_ALARM, 6))
#: At most this many jolts per camera are split off (then the rest is smoothed as it is).
MAX_JOLTS = 8
#: Segments shorter than this many frames are kept per frame (too short to fit a motion model).
MIN_SEGMENT_FRAMES = 8
#: Bounds of the fitted white-jerk standard deviations per ms (rad/ms^3, mm/ms^3): from far below
#: any camera's vibration to beyond per-frame independence at 1000 fps.
JERK_RAD_MS3_BOUNDS = (1e-9, 1.0)
JERK_MM_MS3_BOUNDS = (1e-6, 1e3)
#: Prior spread of the first frame's rates and accelerations of a segment (ms units): cameras on a
#: sled moving up to 10 m/s, decelerating at up to 100 g; rotation rates up to 50 rad/s.
INITIAL_RATE_MM_MS = 10.0
INITIAL_ACC_MM_MS2 = 1.0
INITIAL_RATE_RAD_MS = 0.05
INITIAL_ACC_RAD_MS2 = 0.01
#: Grid steps (decades) of the likelihood fit of the jerk levels: the whole range at the first,
#: then 3 x 3 grids around each of the FIT_N_REFINED best points at each of the others (the
#: last, 1/16 decade, is a 15 % resolution in jerk).
FIT_STEPS_DECADES = (1.0, 0.5, 0.25, 0.125, 0.0625)
FIT_N_REFINED = 3


def check_camera_model(camera_model):
    """Raise :class:`MdhInputError` unless ``camera_model`` is one of :data:`CAMERA_MODELS`."""
    if camera_model not in CAMERA_MODELS:
        raise MdhInputError(f"unknown camera model {camera_model!r}; use one of {', '.join(CAMERA_MODELS)}")


# ----------------------------------------------------------------------------- per-frame cameras
def camera_covariances(obs, T_cam_from_car, cam_ok, K, dist):
    """Covariance of each per-frame camera pose fitted to its car targets.

    Parameters
    ----------
    obs : Observations
        Car-target observations (``body == -1``) used in the fit.
    T_cam_from_car : ndarray, shape (F, C, 4, 4)
    cam_ok : ndarray of bool, shape (F, C)
    K, dist : per-camera intrinsics

    Returns
    -------
    cov_wv : ndarray, shape (F, C, 6, 6)
        Covariance of the perturbation ``(w [rad], v [mm])`` of ``T_cam_from_car`` (NaN where not ok).
    sigma_px : ndarray, shape (C,)
        Pooled residual standard deviation per camera (px).
    """
    F, C = cam_ok.shape
    prob = JointProblem(obs, F, C, 0, np.ones(C, dtype=bool))
    r, J_cam, _ = residuals_jacobians(prob, T_cam_from_car, np.zeros((F, 0, 4, 4)), K, dist)
    H = np.zeros((F, C, 6, 6))
    np.add.at(H, (obs.frame, obs.camera), np.einsum("mki,mkj->mij", J_cam, J_cam))
    sigma_px = np.ones(C)
    for c in range(C):
        m = obs.camera == c
        n_par = 6 * int(cam_ok[:, c].sum())
        dof = 2 * int(m.sum()) - n_par
        if dof > 0:
            sigma_px[c] = np.sqrt(np.sum(r[m] ** 2) / dof)
    cov = np.full((F, C, 6, 6), np.nan)
    cov[cam_ok] = np.linalg.inv(H[cam_ok]) * (sigma_px[np.nonzero(cam_ok)[1]] ** 2)[:, None, None]
    return cov, sigma_px


def _centre_coordinates(T_cam_from_car, cov_wv):
    """Per-frame ``z = (r, c)`` (rad, mm) of a camera, its covariance, and the reference rotation.

    Parameters
    ----------
    T_cam_from_car : ndarray, shape (F, 4, 4)
    cov_wv : ndarray, shape (F, 6, 6)

    Returns
    -------
    z : ndarray, shape (F, 6)
        Rotation vector of ``R_car_from_cam R_ref^T`` (rad), then the camera centre in ``car`` (mm).
    cov_z : ndarray, shape (F, 6, 6)
    R_ref : ndarray, shape (3, 3)
    """
    T_car_from_cam = invert_transform(T_cam_from_car)
    R = T_car_from_cam[:, :3, :3]
    R_ref = R[0]
    r = Rotation.from_matrix(R @ R_ref.T).as_rotvec()
    z = np.concatenate([r, T_car_from_cam[:, :3, 3]], axis=1)
    A = np.zeros((len(z), 6, 6))
    for f in range(len(z)):
        A[f, :3, :3] = -inverse_left_jacobian(r[f]) @ R[f]
        A[f, 3:, 3:] = -R[f]
    return z, A @ cov_wv @ np.swapaxes(A, 1, 2), R_ref


def _from_centre_coordinates(z, cov_z, R_ref):
    """Inverse of :func:`_centre_coordinates`: ``T_cam_from_car`` (F, 4, 4) and ``cov_wv`` (F, 6, 6)."""
    R = Rotation.from_rotvec(z[:, :3]).as_matrix() @ R_ref
    A_inv = np.zeros((len(z), 6, 6))
    for f in range(len(z)):
        Rt = R[f].T
        A_inv[f, :3, :3] = -Rt @ np.linalg.inv(inverse_left_jacobian(z[f, :3]))
        A_inv[f, 3:, 3:] = -Rt
    return invert_transform(transform_from(R, z[:, 3:])), A_inv @ cov_z @ np.swapaxes(A_inv, 1, 2)


# ----------------------------------------------------------------------------- the smoother
def _white_jerk(dt):
    """Constant-acceleration transition (3, 3) and unit white-jerk process covariance (3, 3), dt in ms."""
    A = np.array([[1, dt, dt * dt / 2], [0, 1, dt], [0, 0, 1]])
    Q = np.array([[dt**5 / 20, dt**4 / 8, dt**3 / 6],
                  [dt**4 / 8, dt**3 / 3, dt**2 / 2],
                  [dt**3 / 6, dt**2 / 2, dt]])
    return A, Q


def _prior(z0, cov0):
    n = 18
    x0 = np.zeros(n)
    x0[0::3] = z0
    P0 = np.zeros((n, n))
    for k in range(6):
        rot = k < 3
        P0[3 * k + 1, 3 * k + 1] = (INITIAL_RATE_RAD_MS if rot else INITIAL_RATE_MM_MS) ** 2
        P0[3 * k + 2, 3 * k + 2] = (INITIAL_ACC_RAD_MS2 if rot else INITIAL_ACC_MM_MS2) ** 2
    P0[np.ix_(3 * np.arange(6), 3 * np.arange(6))] = cov0
    return x0, P0


def rts_smooth(time_ms, z, cov_z, jerk, smooth=True):
    """Kalman filter (and RTS smoother) of 6 coordinates with a white-jerk model each.

    Parameters
    ----------
    time_ms : ndarray, shape (F,)
    z : ndarray, shape (F, 6)
        Measurements (rotation vector rad, centre mm).
    cov_z : ndarray, shape (F, 6, 6)
        Their covariances.
    jerk : ndarray, shape (6,)
        White-jerk standard deviation per ms of each coordinate (rad/ms^3 or mm/ms^3).
    smooth : bool
        False: the forward filter only (for the likelihood).

    Returns
    -------
    z_s : ndarray, shape (F, 6)
        Smoothed coordinates (the filtered ones if ``smooth`` is False).
    cov_s : ndarray, shape (F, 6, 6)
    loglik : float
        Log-likelihood of the innovations (without the constant).
    nis : ndarray, shape (F,)
        Normalised innovation squared per frame (0 for the first).
    """
    F = len(z)
    n = 18
    idx = 3 * np.arange(6)
    x0, P0 = _prior(z[0], cov_z[0])
    x = np.zeros((F, n))
    P = np.zeros((F, n, n))
    xp = np.zeros((F, n))
    Pp = np.zeros((F, n, n))
    x[0], P[0], xp[0], Pp[0] = x0, P0, x0, P0
    q = np.asarray(jerk, float) ** 2
    dts = np.diff(np.asarray(time_ms, float))
    cache = {}
    As = [None] * F
    nis = np.zeros(F)
    loglik = 0.0
    for f in range(1, F):
        dt = float(dts[f - 1])
        if dt not in cache:
            A3, Q3 = _white_jerk(dt)
            cache[dt] = (np.kron(np.eye(6), A3), np.kron(np.diag(q), Q3))
        A, Q = cache[dt]
        As[f] = A
        xp[f] = A @ x[f - 1]
        Pp[f] = A @ P[f - 1] @ A.T + Q
        PHt = Pp[f][:, idx]
        S = PHt[idx] + cov_z[f]
        nu = z[f] - xp[f][idx]
        L = np.linalg.cholesky(S)
        a = np.linalg.solve(L, nu)
        nis[f] = a @ a
        loglik -= 0.5 * nis[f] + np.sum(np.log(np.diag(L)))
        Kg = np.linalg.solve(S, PHt.T).T
        x[f] = xp[f] + Kg @ nu
        P[f] = Pp[f] - Kg @ PHt.T
        P[f] = 0.5 * (P[f] + P[f].T)
    if not smooth:
        return x[:, idx], P[:, idx][:, :, idx], loglik, nis
    xs = x.copy()
    Ps = P.copy()
    for f in range(F - 2, -1, -1):
        G = np.linalg.solve(Pp[f + 1], As[f + 1] @ P[f]).T
        xs[f] = x[f] + G @ (xs[f + 1] - xp[f + 1])
        Ps[f] = P[f] + G @ (Ps[f + 1] - Pp[f + 1]) @ G.T
    return xs[:, idx], Ps[:, idx][:, :, idx], loglik, nis


def log_likelihoods(time_ms, z, cov_z, jerks):
    """Innovation log-likelihoods of many white-jerk levels at once (the forward filter, batched).

    Parameters
    ----------
    time_ms : ndarray, shape (F,)
    z : ndarray, shape (F, 6)
    cov_z : ndarray, shape (F, 6, 6)
    jerks : ndarray, shape (G, 6)
        Candidate white-jerk standard deviations (rad/ms^3, mm/ms^3).

    Returns
    -------
    loglik : ndarray, shape (G,)
        As :func:`rts_smooth` returns for each candidate (without the constant).
    """
    F = len(z)
    G = len(jerks)
    idx = 3 * np.arange(6)
    x0, P0 = _prior(z[0], cov_z[0])
    x = np.tile(x0, (G, 1))
    P = np.tile(P0, (G, 1, 1))
    q = np.asarray(jerks, float) ** 2
    dts = np.diff(np.asarray(time_ms, float))
    cache = {}
    loglik = np.zeros(G)
    for f in range(1, F):
        dt = float(dts[f - 1])
        if dt not in cache:
            A3, Q3 = _white_jerk(dt)
            Q = np.zeros((G, 18, 18))
            for k in range(6):
                Q[:, 3 * k:3 * k + 3, 3 * k:3 * k + 3] = q[:, k, None, None] * Q3
            cache[dt] = (np.kron(np.eye(6), A3), Q)
        A, Q = cache[dt]
        x = x @ A.T
        P = A @ P @ A.T + Q
        PHt = P[:, :, idx]                                   # (G, 18, 6)
        S = PHt[:, idx, :] + cov_z[f]
        nu = z[f] - x[:, idx]
        L = np.linalg.cholesky(S)
        a = np.linalg.solve(L, nu[:, :, None])[:, :, 0]
        loglik -= 0.5 * np.sum(a * a, axis=1) + np.sum(np.log(np.diagonal(L, axis1=1, axis2=2)), axis=1)
        Kg = np.swapaxes(np.linalg.solve(S, np.swapaxes(PHt, 1, 2)), 1, 2)   # (G, 18, 6)
        x = x + (Kg @ nu[:, :, None])[:, :, 0]
        P = P - Kg @ np.swapaxes(PHt, 1, 2)
        P = 0.5 * (P + np.swapaxes(P, 1, 2))
    return loglik


def fit_jerk(segments, start_jerk=None):
    """Maximum-likelihood white-jerk standard deviations of one camera's coordinates.

    Two levels are fitted, one for the three rotation coordinates and one for the three centre
    coordinates (a mount's vibration has no preferred axis known in advance), by a grid search in
    their logarithms, then 3 x 3 grids around the few best points with halving steps
    (:data:`FIT_STEPS_DECADES`, :data:`FIT_N_REFINED`).

    Parameters
    ----------
    segments : list of (time_ms (F,), z (F, 6), cov_z (F, 6, 6))
        The camera's smooth stretches (between jolts); their likelihoods add.
    start_jerk : ndarray, shape (6,), optional
        Centre of the refinement (a previous fit, e.g. before a jolt was split off); default the
        whole range first.

    Returns
    -------
    jerk : ndarray, shape (6,)
        rad/ms^3 for the rotation coordinates, mm/ms^3 for the centre.
    """
    lo = np.log10(np.array([JERK_RAD_MS3_BOUNDS[0], JERK_MM_MS3_BOUNDS[0]]))
    hi = np.log10(np.array([JERK_RAD_MS3_BOUNDS[1], JERK_MM_MS3_BOUNDS[1]]))

    def loglik(grid):
        jerks = np.repeat(10.0 ** grid, 3, axis=1)
        return sum(log_likelihoods(t, z, c, jerks) for t, z, c in segments)

    steps = FIT_STEPS_DECADES
    if start_jerk is None:
        axes = [np.arange(lo[i], hi[i] + 1e-9, steps[0]) for i in range(2)]
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 2)
        # the likelihood can have a second, flat maximum at a bound: refine the best few
        centres = grid[np.argsort(-loglik(grid))[:FIT_N_REFINED]]
    else:
        centres = np.clip(np.log10(np.asarray(start_jerk, float)[[0, 3]]), lo, hi)[None]
    offsets = np.stack(np.meshgrid(np.arange(-1, 2), np.arange(-1, 2), indexing="ij"), -1).reshape(-1, 2)
    for step in steps[1:]:       # 3 x 3 around each centre, halving the step
        cand = np.clip(centres[:, None, :] + step * offsets[None], lo, hi)       # (n, 9, 2)
        ll = loglik(cand.reshape(-1, 2)).reshape(cand.shape[:2])
        centres = cand[np.arange(len(cand)), np.argmax(ll, axis=1)]
        best = ll.max(axis=1)
    centre = centres[int(np.argmax(best))]
    return np.repeat(10.0 ** centre, 3)


def smooth_camera_track(time_ms, T_cam_from_car, cov_wv):
    """Smoothed trajectory of one camera, with jolts kept as discontinuities.

    Parameters
    ----------
    time_ms : ndarray, shape (F,)
        Times of the frames with a camera pose (gaps allowed).
    T_cam_from_car : ndarray, shape (F, 4, 4)
        Per-frame poses from the car targets.
    cov_wv : ndarray, shape (F, 6, 6)
        Their covariance (perturbation ``(w, v)``, :func:`camera_covariances`).

    Returns
    -------
    T_cam_from_car_s : ndarray, shape (F, 4, 4)
    cov_wv_s : ndarray, shape (F, 6, 6)
    info : dict
        ``jerk`` (6,) fitted white-jerk standard deviations, ``jolt_index`` (indices into the
        ``F`` frames where a new segment starts).
    """
    z, cov_z, R_ref = _centre_coordinates(T_cam_from_car, cov_wv)
    F = len(z)
    starts = [0]
    jerk = None
    for _ in range(MAX_JOLTS + 1):
        bounds = list(zip(starts, starts[1:] + [F]))
        segs = [(time_ms[a:b], z[a:b], cov_z[a:b]) for a, b in bounds if b - a >= MIN_SEGMENT_FRAMES]
        if not segs:
            break
        jerk = fit_jerk(segs, start_jerk=jerk)
        worst, worst_f = 0.0, None
        for a, b in bounds:
            if b - a < MIN_SEGMENT_FRAMES:
                continue
            nis = rts_smooth(time_ms[a:b], z[a:b], cov_z[a:b], jerk, smooth=False)[3]
            k = int(np.argmax(nis))
            if nis[k] > max(worst, JOLT_CHI2):
                worst, worst_f = nis[k], a + k
        if worst_f is None or len(starts) > MAX_JOLTS:
            break
        starts = sorted(starts + [worst_f])
    z_s, cov_s = z.copy(), cov_z.copy()
    if jerk is not None:
        for a, b in zip(starts, starts[1:] + [F]):
            if b - a >= MIN_SEGMENT_FRAMES:
                z_s[a:b], cov_s[a:b], _, _ = rts_smooth(time_ms[a:b], z[a:b], cov_z[a:b], jerk)
    T_s, cov_wv_s = _from_centre_coordinates(z_s, cov_s, R_ref)
    return T_s, cov_wv_s, {"jerk": jerk, "jolt_index": np.array(starts[1:], dtype=int)}


# ----------------------------------------------------------------------------- the hook
def smooth_camera_solution(obs, res, cam_free, K, dist, time_ms):
    """Replace a per-frame joint solution by one with smoothed dynamic-camera trajectories.

    Parameters
    ----------
    obs : Observations
        All observations of the batch (car and body targets).
    res : JointResult
        The per-frame joint solution (its camera poses start the camera-only fit).
    cam_free : ndarray of bool, shape (C,)
        Dynamic cameras; static ones are left as they are.
    K, dist : per-camera intrinsics
    time_ms : ndarray, shape (F,)
        Time of each frame of the batch.

    Returns
    -------
    JointResult
        Cameras on their smoothed trajectories; bodies re-solved per frame with the cameras fixed,
        ``body_cov`` including the propagated camera covariance.
    info : dict camera index -> dict
        The :func:`smooth_camera_track` info of each dynamic camera.
    """
    F, C = res.cam_ok.shape
    B = res.body_ok.shape[1]
    if not np.any(cam_free):
        return res, {}
    # 1. per-frame cameras from the car targets alone
    car = obs.body < 0
    cam_res = solve_joint(obs.select(car), res.T_cam_from_car, np.zeros((F, 0, 4, 4)), cam_free,
                          res.cam_ok, np.zeros((F, 0), dtype=bool), K, dist)
    car_obs = obs.select(car).select(cam_res.inlier)
    cov_wv, _ = camera_covariances(car_obs, cam_res.T_cam_from_car, cam_res.cam_ok, K, dist)
    # 2-3. smoothed trajectories
    Tc = cam_res.T_cam_from_car.copy()
    cam_cov = np.zeros((F, C, 6, 6))
    info = {}
    for c in np.flatnonzero(cam_free):
        ok = cam_res.cam_ok[:, c]
        if ok.sum() < MIN_SEGMENT_FRAMES:
            cam_cov[ok, c] = cov_wv[ok, c]
            continue
        Tc[ok, c], cam_cov[ok, c], info[int(c)] = smooth_camera_track(time_ms[ok], Tc[ok, c], cov_wv[ok, c])
    # 4. bodies per frame with the cameras fixed
    fixed = np.zeros(C, dtype=bool)
    out = solve_joint(obs, Tc, res.T_car_from_body, fixed, cam_res.cam_ok, res.body_ok & cam_res.cam_ok.any(1)[:, None],
                      K, dist)
    if B:
        out.body_cov = out.body_cov + _propagated_camera_covariance(obs.select(out.inlier), out, cam_cov,
                                                                    cam_free, K, dist)
    return out, info


def _propagated_camera_covariance(obs, res, cam_cov, cam_free, K, dist):
    """Body covariance (F, B, 6, 6) caused by the cameras' covariance: ``G cov_cam G^T`` summed over
    the dynamic cameras, ``G = -H_bb^-1 H_bc`` from the body's observations of each frame."""
    F, C = res.cam_ok.shape
    B = res.body_ok.shape[1]
    m = (obs.body >= 0) & res.body_ok[obs.frame, np.maximum(obs.body, 0)]
    o = obs.select(m)
    prob = JointProblem(o, F, C, B, np.ones(C, dtype=bool))
    _, J_cam, J_body = residuals_jacobians(prob, res.T_cam_from_car, res.T_car_from_body, K, dist)
    H_bb = np.zeros((F, B, 6, 6))
    H_bc = np.zeros((F, B, C, 6, 6))
    np.add.at(H_bb, (o.frame, o.body), np.einsum("mki,mkj->mij", J_body, J_body))
    np.add.at(H_bc, (o.frame, o.body, o.camera), np.einsum("mki,mkj->mij", J_body, J_cam))
    extra = np.zeros((F, B, 6, 6))
    ok = res.body_ok
    H_inv = np.zeros_like(H_bb)
    H_inv[ok] = np.linalg.inv(H_bb[ok])
    for c in np.flatnonzero(cam_free):
        G = -H_inv @ H_bc[:, :, c]
        extra += G @ cam_cov[:, None, c] @ np.swapaxes(G, -1, -2)
    extra[~ok] = 0.0
    return extra


__all__ = ["CAMERA_MODELS", "JointResult", "camera_covariances", "check_camera_model", "fit_jerk",
           "log_likelihoods", "rts_smooth", "smooth_camera_solution", "smooth_camera_track"]
