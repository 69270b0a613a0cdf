"""Batched Levenberg-Marquardt for the joint per-frame problem of :mod:`mdh_core.solve.pose`:
the observations, residuals and Jacobians, the normal equations, the damped steps.

Why hand-written: OpenCV's ``solvePnP`` handles one camera and one rigid set; scipy's
``least_squares`` solves one problem at a time (a Python call per frame is 20x slower here and
cannot share the camera unknowns between car and head observations). The per-frame problem is
tiny (6 to 24 unknowns) so batched dense normal equations are exact and fast.

Parametrisation (left perturbations, first order):
- camera: ``p_cam' = Rot(w_c) p_cam + v_c`` (in the camera frame);
- body: ``p_car' = Rot(w_b) (p_car - t_b) + t_b + v_b`` (rotation about the body origin, so ``v_b``
  is the displacement of the body origin in ``car`` and its covariance is the origin's).
"""

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from mdh_core.geometry.camera import project_points_jacobian

# --- named tolerances, with their units ---
#: Levenberg-Marquardt stops when the step is below this (rad for rotations, mm for translations).
LM_STEP_TOL = 1e-10
#: Maximum Levenberg-Marquardt iterations per frame.
LM_MAX_ITER = 30


#: Huber threshold for the robust stage (px): residuals beyond it get weight k/|r|.
HUBER_PX = 1.0
#: Initial Levenberg-Marquardt damping (relative to diag(H)).
LM_LAMBDA0 = 1e-3


@dataclass
class Observations:
    """2-D observations of one batch of frames, flattened.

    Attributes
    ----------
    frame : ndarray of int, shape (M,)
        Frame index into the batch (0..F-1).
    camera : ndarray of int, shape (M,)
        Camera index (0..C-1).
    body : ndarray of int, shape (M,)
        Body index (0..B-1), or -1 for a car reference target.
    pts_mm : ndarray, shape (M, 3)
        The target's position in its own frame (``car`` for car targets, the body frame else).
    uv_px : ndarray, shape (M, 2)
        Measured image position.
    target : ndarray of object, shape (M,)
        Target id (for messages and outlier reports).
    """

    frame: np.ndarray
    camera: np.ndarray
    body: np.ndarray
    pts_mm: np.ndarray
    uv_px: np.ndarray
    target: np.ndarray

    def __len__(self):
        return len(self.frame)

    def select(self, mask):
        return Observations(*(getattr(self, k)[mask] for k in
                              ("frame", "camera", "body", "pts_mm", "uv_px", "target")))


def _skew(p):
    """Cross-product matrices, shape (..., 3, 3), of vectors (..., 3)."""
    z = np.zeros(p.shape[:-1])
    x, y, w = p[..., 0], p[..., 1], p[..., 2]
    return np.stack([np.stack([z, -w, y], -1), np.stack([w, z, -x], -1), np.stack([-y, x, z], -1)], -2)


class JointProblem:
    """Index bookkeeping of the joint estimator's batched normal equations.

    Parameters
    ----------
    obs : Observations
        Every observation of the batch (car targets have ``body == -1``).
    n_frames, n_cams, n_bodies : int
    cam_free : ndarray of bool, shape (n_cams,)
        Cameras whose ``T_cam_from_car`` is estimated per frame (dynamic); the others are fixed.

    Each frame has ``n_slots`` parameter slots of 6 (rotation vector in rad, translation in mm):
    one per free camera, then one per body.
    """

    def __init__(self, obs, n_frames, n_cams, n_bodies, cam_free):
        self.obs = obs
        self.F, self.C, self.B = n_frames, n_cams, n_bodies
        self.cam_slot = np.full(n_cams, -1)
        free = np.flatnonzero(cam_free)
        self.cam_slot[free] = np.arange(len(free))
        self.n_slots = len(free) + n_bodies
        self.P = 6 * self.n_slots
        self.s_cam = self.cam_slot[obs.camera]                           # (M,) -1 if fixed
        self.s_body = np.where(obs.body >= 0, len(free) + obs.body, -1)   # (M,) -1 for car targets
        # rank of each observation within its frame, for the dense per-frame Jacobian
        order = np.argsort(obs.frame, kind="stable")
        counts = np.bincount(obs.frame, minlength=n_frames)
        starts = np.cumsum(counts) - counts
        self.rank = np.empty(len(obs), dtype=int)
        self.rank[order] = np.arange(len(obs)) - np.repeat(starts, counts)
        self.m_max = int(counts.max(initial=1))


def residuals_jacobians(prob, T_cam_from_car, T_car_from_body, K, dist):
    """Reprojection residuals and their Jacobian blocks.

    Parameters
    ----------
    prob : JointProblem
    T_cam_from_car : ndarray, shape (F, C, 4, 4)
    T_car_from_body : ndarray, shape (F, B, 4, 4)
    K, dist : list of per-camera intrinsics (3, 3) and distortion coefficients

    Returns
    -------
    r : ndarray, shape (M, 2)
        Projected minus measured image position, px.
    J_cam, J_body : ndarray, shape (M, 2, 6)
        d r / d (rotation vector, translation) of the observation's camera slot (left perturbation
        in ``cam``) and body slot (rotation about the body origin, then translation, in ``car``);
        zero where the slot is fixed or absent.
    """
    o = prob.obs
    is_body = o.body >= 0
    if prob.B:
        Tb = T_car_from_body[o.frame, np.maximum(o.body, 0)]             # (M, 4, 4)
    else:
        Tb = np.broadcast_to(np.eye(4), (len(o), 4, 4))
    p_car = np.where(is_body[:, None],
                     np.einsum("mij,mj->mi", Tb[:, :3, :3], o.pts_mm) + Tb[:, :3, 3], o.pts_mm)
    Tc = T_cam_from_car[o.frame, o.camera]
    R_c = Tc[:, :3, :3]
    p_cam = np.einsum("mij,mj->mi", R_c, p_car) + Tc[:, :3, 3]
    uv = np.empty((len(o), 2))
    Jp = np.empty((len(o), 2, 3))
    for c in range(prob.C):
        m = o.camera == c
        if m.any():
            uv[m], Jp[m] = project_points_jacobian(p_cam[m], K[c], dist[c])
    r = uv - o.uv_px
    # camera slot: d p_cam / d(w_c, v_c) = [-[p_cam]x, I]
    J_cam = np.concatenate([-Jp @ _skew(p_cam), Jp], axis=2)
    # body slot: d p_cam / d(w_b, v_b) = R_c [-[p_car - t_b]x, I]
    JR = Jp @ R_c
    J_body = np.concatenate([-JR @ _skew(p_car - Tb[:, :3, 3]), JR], axis=2)
    J_body[~is_body] = 0.0
    J_cam[prob.s_cam < 0] = 0.0
    return r, J_cam, J_body


def _assemble(prob, r, J_cam, J_body, w):
    """Normal equations H (F, P, P) and gradient g (F, P) from weighted residuals.

    The observations of each frame are scattered into a dense, zero-padded per-frame Jacobian
    (F, 2 * M_max, P), so that ``J^T W J`` of all frames is one batched matrix product.
    """
    F, P = prob.F, prob.P
    o = prob.obs
    J = np.zeros((F, 2 * prob.m_max, P))
    R = np.zeros((F, 2 * prob.m_max))
    rows = 2 * prob.rank[:, None] + np.arange(2)                       # (M, 2)
    f = o.frame[:, None, None]
    sw = np.sqrt(w)[:, None]
    ar6 = np.arange(6)
    for si, Ji in ((prob.s_cam, J_cam), (prob.s_body, J_body)):
        m = si >= 0
        if m.any():
            J[f[m], rows[m][:, :, None], (6 * si[m])[:, None, None] + ar6] = Ji[m] * sw[m][:, :, None]
    R[o.frame[:, None], rows] = r * sw
    Jt = np.swapaxes(J, 1, 2)
    return Jt @ J, (Jt @ R[:, :, None])[:, :, 0]


def _cost_per_frame(prob, r, w):
    rho = np.where(w < 1.0, HUBER_PX * (2 * np.linalg.norm(r, axis=1) - HUBER_PX), np.sum(r * r, axis=1))
    return np.bincount(prob.obs.frame, rho, minlength=prob.F)


def _huber_weights(r, robust):
    if not robust:
        return np.ones(len(r))
    n = np.linalg.norm(r, axis=1)
    return np.where(n > HUBER_PX, HUBER_PX / np.maximum(n, 1e-300), 1.0)


def apply_step(prob, T_cam_from_car, T_car_from_body, delta):
    """Poses after a step ``delta`` (F, 6 * n_slots): each slot's left perturbation
    ``exp([w]) T``, ``T[:3, 3] + v`` (rad, mm); returns new ``(T_cam_from_car, T_car_from_body)``."""
    Tc = T_cam_from_car.copy()
    Tb = T_car_from_body.copy()
    for c in range(prob.C):
        s = prob.cam_slot[c]
        if s < 0:
            continue
        d = delta[:, 6 * s: 6 * s + 6]
        dR = Rotation.from_rotvec(d[:, :3]).as_matrix()
        Tc[:, c, :3, :3] = dR @ Tc[:, c, :3, :3]
        Tc[:, c, :3, 3] = np.einsum("fij,fj->fi", dR, Tc[:, c, :3, 3]) + d[:, 3:]
    n_cam = prob.n_slots - prob.B
    for b in range(prob.B):
        s = n_cam + b
        d = delta[:, 6 * s: 6 * s + 6]
        dR = Rotation.from_rotvec(d[:, :3]).as_matrix()
        Tb[:, b, :3, :3] = dR @ Tb[:, b, :3, :3]
        Tb[:, b, :3, 3] = Tb[:, b, :3, 3] + d[:, 3:]
    return Tc, Tb


def _active_slot_mask(prob, cam_ok, body_ok):
    """(F, P) True where the slot's unknowns are estimated in that frame."""
    act = np.zeros((prob.F, prob.n_slots), dtype=bool)
    for c in range(prob.C):
        if prob.cam_slot[c] >= 0:
            act[:, prob.cam_slot[c]] = cam_ok[:, c]
    act[:, prob.n_slots - prob.B:] = body_ok
    return np.repeat(act, 6, axis=1)


def _lm(prob, Tc, Tb, K, dist, active, robust, n_iter):
    """Batched Levenberg-Marquardt; returns poses, final residuals, Jacobians and weights."""
    F, P = prob.F, prob.P
    lam = np.full(F, LM_LAMBDA0)
    r, Jc, Jb = residuals_jacobians(prob, Tc, Tb, K, dist)
    w = _huber_weights(r, robust)
    cost = _cost_per_frame(prob, r, w)
    eye = np.eye(P)
    for _ in range(n_iter):
        H, g = _assemble(prob, r, Jc, Jb, w)
        H = np.where(active[:, :, None] & active[:, None, :], H, 0.0)
        g[~active] = 0.0
        d = np.einsum("fii->fi", H)
        scale = np.where(active, np.maximum(d, 1e-12), 1.0)
        A = H + (lam[:, None] * scale)[:, :, None] * eye + np.where(active, 0.0, 1.0)[:, :, None] * eye
        delta = -np.linalg.solve(A, g[:, :, None])[:, :, 0]
        Tc_n, Tb_n = apply_step(prob, Tc, Tb, delta)
        r_n, Jc_n, Jb_n = residuals_jacobians(prob, Tc_n, Tb_n, K, dist)
        w_n = _huber_weights(r_n, robust)
        cost_n = _cost_per_frame(prob, r_n, w_n)
        better = cost_n <= cost * (1 + 1e-12)
        if not better.any():
            lam *= 10.0
            continue
        mo = better[prob.obs.frame]
        Tc = np.where(better[:, None, None, None], Tc_n, Tc)
        Tb = np.where(better[:, None, None, None], Tb_n, Tb)
        r = np.where(mo[:, None], r_n, r)
        Jc = np.where(mo[:, None, None], Jc_n, Jc)
        Jb = np.where(mo[:, None, None], Jb_n, Jb)
        w = np.where(mo, w_n, w)
        cost = np.where(better, cost_n, cost)
        lam = np.clip(np.where(better, lam / 3.0, lam * 10.0), 1e-12, 1e8)
        step = np.abs(delta).max(axis=1)
        if np.all(step[better] < LM_STEP_TOL) and better.all():
            break
    return Tc, Tb, r, Jc, Jb, w


def _usable(obs, cam_ok, body_ok):
    """(M,) True for observations whose camera and body are determined in their frame."""
    use = cam_ok[obs.frame, obs.camera]
    if body_ok.shape[1]:
        use &= (obs.body < 0) | body_ok[obs.frame, np.maximum(obs.body, 0)]
    else:
        use &= obs.body < 0
    return use
