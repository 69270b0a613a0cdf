"""Optional temporal smoothing of a body's pose track: a Rauch-Tung-Striebel smoother.

Per-frame poses are independent measurements with known covariances (from the joint
estimator); a crash head moves smoothly at 1000 fps. The smoother combines both: a
white-jerk motion model (position, velocity, acceleration per coordinate) whose process noise is
set from the largest jerk a dummy head plausibly has, and the per-frame measurement covariance,
which for one camera is strongly anisotropic (depth along the viewing ray is ~10x worse than the
lateral position). Unlike a CFC low-pass, which filters every direction alike, the smoother
trusts each frame exactly as much as its covariance says.

Why hand-written: the state is 18-dimensional with a full 6x6 measurement covariance per frame
and gaps (lost frames); filterpy/pykalman are unmaintained, and the forward-backward recursion is
30 lines of numpy.

Coordinates: translation of the body origin in ``car`` (mm) and the rotation vector
``r = log(R R_ref^T)`` (rad) relative to the track's first rotation; the estimator's covariance of
the left perturbation ``w`` maps to ``r`` through the inverse left Jacobian of SO(3).
"""

import numpy as np
from scipy.spatial.transform import Rotation

from mdh_core.errors import MdhInputError
from mdh_core.geometry.transforms import transform_from

#: Default white-jerk spectral densities: a dummy head reaches ~100 g within ~5 ms in a crash,
#: i.e. jerk ~ 0.2 mm/ms^3, and ~5000 rad/s^2 within ~5 ms, i.e. ~1e-3 rad/ms^3.
DEFAULT_JERK_MM_MS3 = 0.2
DEFAULT_JERK_RAD_MS3 = 1e-3
#: Prior spread of the first frame's rates and accelerations (a head at rest or up to 10 m/s,
#: 100 g; 50 rad/s, 10000 rad/s^2), in ms units.
INITIAL_RATE_MM_MS = 10.0
INITIAL_ACC_MM_MS2 = 1.0
INITIAL_RATE_RAD_MS = 0.05
INITIAL_ACC_RAD_MS2 = 0.01


def _skew(v):
    x, y, z = v
    return np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]])


def inverse_left_jacobian(r):
    """Inverse left Jacobian of SO(3) at rotation vector ``r`` (3,): ``dr = J_l^{-1}(r) dw``."""
    theta = np.linalg.norm(r)
    S = _skew(r)
    if theta < 1e-6:
        return np.eye(3) - 0.5 * S + S @ S / 12.0
    return (np.eye(3) - 0.5 * S
            + (1.0 / theta**2 - (1 + np.cos(theta)) / (2 * theta * np.sin(theta))) * S @ S)


def _transition(dt):
    """Constant-acceleration transition (3x3) and white-jerk process covariance shape (3x3)."""
    A = np.array([[1, dt, dt * dt / 2], [0, 1, dt], [0, 0, 1]])
    Q = np.array([[dt**5 / 20, dt**4 / 8, dt**3 / 6],
                  [dt**4 / 8, dt**3 / 3, dt**2 / 2],
                  [dt**3 / 6, dt**2 / 2, dt]])
    return A, Q


def smooth_poses(frames, time_ms, T_car_from_body, cov, jerk_mm_ms3=DEFAULT_JERK_MM_MS3,
                 jerk_rad_ms3=DEFAULT_JERK_RAD_MS3):
    """RTS-smoothed poses and their covariances.

    Parameters
    ----------
    frames : ndarray of int, shape (F,)
        Frames with a pose (gaps allowed: the smoother predicts through them).
    time_ms : ndarray, shape (F,)
    T_car_from_body : ndarray, shape (F, 4, 4)
    cov : ndarray, shape (F, 6, 6)
        Covariance of the left perturbation ``(w [rad], v [mm])`` of each pose (from
        :func:`mdh_core.solve.pose.solve_joint`), ``v`` being the body origin's displacement in ``car``.
    jerk_mm_ms3, jerk_rad_ms3 : float
        Standard deviation of the white jerk per ms (process noise), translation and rotation.

    Returns
    -------
    T_smooth : ndarray, shape (F, 4, 4)
    cov_smooth : ndarray, shape (F, 6, 6)
        Covariance of ``(w, v)`` after smoothing.
    """
    F = len(frames)
    if F < 3:
        return np.array(T_car_from_body, dtype=float), np.array(cov, dtype=float)
    if not np.all(np.isfinite(cov)):
        raise MdhInputError("smoothing needs the estimator's covariance for every frame")
    R = T_car_from_body[:, :3, :3]
    R_ref = R[0]
    r = Rotation.from_matrix(R @ R_ref.T).as_rotvec()
    # keep the rotation vector continuous (no jump at |r| = pi)
    z = np.concatenate([r, T_car_from_body[:, :3, 3]], axis=1)          # (F, 6)
    Rm = np.zeros((F, 6, 6))
    for f in range(F):
        Jinv = np.eye(6)
        Jinv[:3, :3] = inverse_left_jacobian(r[f])
        Rm[f] = Jinv @ cov[f] @ Jinv.T
    q = np.array([jerk_rad_ms3] * 3 + [jerk_mm_ms3] * 3) ** 2
    n = 18  # state: for each of 6 coordinates (value, rate, acceleration), coordinate-major
    H = np.zeros((6, n))
    H[np.arange(6), 3 * np.arange(6)] = 1.0
    x = np.zeros((F, n))
    P = np.zeros((F, n, n))
    xp = np.zeros((F, n))
    Pp = np.zeros((F, n, n))
    Fs = [None] * F
    x0 = np.zeros(n)
    x0[0::3] = z[0]
    P0 = np.zeros((n, n))
    for k in range(6):
        rot = k < 3
        P0[3 * k + 1, 3 * k + 1] = (INITIAL_RATE_RAD_MS if rot else INITIAL_RATE_MM_MS) ** 2
        P0[3 * k + 2, 3 * k + 2] = (INITIAL_ACC_RAD_MS2 if rot else INITIAL_ACC_MM_MS2) ** 2
    P0[np.ix_(3 * np.arange(6), 3 * np.arange(6))] = Rm[0]
    x[0], P[0] = x0, P0
    xp[0], Pp[0] = x0, P0
    t = np.asarray(time_ms, dtype=float)
    for f in range(1, F):
        A3, Q3 = _transition(t[f] - t[f - 1])
        A = np.kron(np.eye(6), A3)
        Q = np.kron(np.diag(q), Q3)
        Fs[f] = A
        xp[f] = A @ x[f - 1]
        Pp[f] = A @ P[f - 1] @ A.T + Q
        S = H @ Pp[f] @ H.T + Rm[f]
        Kg = np.linalg.solve(S, H @ Pp[f]).T
        x[f] = xp[f] + Kg @ (z[f] - H @ xp[f])
        IKH = np.eye(n) - Kg @ H
        P[f] = IKH @ Pp[f] @ IKH.T + Kg @ Rm[f] @ Kg.T      # Joseph form: stays symmetric PSD
        P[f] = 0.5 * (P[f] + P[f].T)
    xs = x.copy()
    Ps = P.copy()
    for f in range(F - 2, -1, -1):
        G = np.linalg.solve(Pp[f + 1].T, (P[f] @ Fs[f + 1].T).T).T
        xs[f] = x[f] + G @ (xs[f + 1] - xp[f + 1])
        Ps[f] = P[f] + G @ (Ps[f + 1] - Pp[f + 1]) @ G.T
    zs = xs[:, 0::3]
    Rs = Rotation.from_rotvec(zs[:, :3]).as_matrix() @ R_ref
    cov_s = np.zeros((F, 6, 6))
    for f in range(F):
        C = H @ Ps[f] @ H.T
        Jl = np.linalg.inv(inverse_left_jacobian(zs[f, :3]))
        J = np.eye(6)
        J[:3, :3] = Jl
        cov_s[f] = J @ C @ J.T
    return transform_from(Rs, zs[:, 3:]), cov_s
