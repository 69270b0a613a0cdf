"""Head kinematics from film: displacement, velocity, acceleration of a head point, angular velocity.

Frames and sign convention
--------------------------
SAE J211-1 sign convention, the default everywhere: vehicle (``car``) x forward, y right, z down;
the head frame of an anthropomorphic dummy likewise x forward (nose), y right, z down (towards
the chin), right-handed. A lab whose CMM frame (or head mesh frame) uses other axes gives an axes
specification, e.g. ``"x,-y,-z"`` for x forward, y left, z up: :func:`axes_matrix`,
:func:`to_sae_frames`.

Method (documented in docs/crashlab.md)
---------------------------------------
1. The point's trajectory in ``car``, ``p_car(t) = R(t) p_head + t(t)``, is computed from the
   solved poses and CFC-filtered (:func:`mdh_core.crashlab.cfc.cfc_filter`, SAE J211-1) like any
   displacement channel; the filter is linear and time-invariant, so filtering the displacement
   and then differentiating equals differentiating and then filtering the acceleration channel
   (as a lab does with an accelerometer), except within the end extension.
2. Velocity and acceleration are central differences of the filtered trajectory: first
   derivative ``(p[i+1] - p[i-1]) / 2 dt``, second ``(p[i+1] - 2 p[i] + p[i-1]) / dt^2``, and
   second-order one-sided formulas at the two ends (:func:`derivatives`). After a CFC low-pass
   (cut-off far below Nyquist) the differencing error is second order, ``O((2 pi f dt)^2)``.
3. Head-frame components are ``R(t)^T`` times the car-frame vectors, with ``R(t)`` the CFC-filtered
   rotation (:func:`mdh_core.crashlab.cfc.filter_poses`). They are the components along the head axes of
   the point's acceleration *relative to the car*: an accelerometer measures the acceleration
   relative to an inertial frame plus gravity, so for a sled or vehicle test add the car's own
   acceleration (and mind gravity, ~1 g) before comparing absolute values.
4. Angular velocity from the filtered rotation series: with ``R = R_ref exp([r])`` (``R_ref`` the
   run's mean orientation), the body (head-frame) angular velocity is ``w_head = J_r(r) dr/dt``
   with the right Jacobian of SO(3); ``w_car = R w_head``.

Units in files: mm, m/s, m/s^2 and g (``G0_M_S2``), deg/s; the column names carry them.
"""

from __future__ import annotations

import math
import re

import numpy as np
from scipy.spatial.transform import Rotation

from mdh_core.crashlab.cfc import MIN_RUN_SAMPLES, cfc_filter, contiguous_runs, filter_poses, sampling_rate_hz
from mdh_core.errors import MdhInputError
from mdh_core.io.tables import _fmt, _floats, _ints, _read_rows, _strings, atomic_write
from mdh_core.geometry.transforms import transform_from

__all__ = [
    "G0_M_S2",
    "KINEMATICS_COLUMNS",
    "axes_matrix",
    "to_sae_frames",
    "derivatives",
    "angular_velocity",
    "kinematics_table",
    "write_kinematics_csv",
    "read_kinematics_csv",
]

# --- named constants, with their units ---------------------------------
#: Standard gravity (m/s^2), ISO 80000-3; accelerations in g are a / G0_M_S2.
G0_M_S2 = 9.80665
#: Below this rotation angle (rad) the right Jacobian uses its series expansion.
SMALL_ANGLE_RAD = 1e-6

_XYZ = "xyz"


#: Columns of ``kinematics.csv``, in order (``?`` is the axis letter).
KINEMATICS_COLUMNS = (
    ("frame", "time_ms", "body", "cfc_hz", "point_x_head_mm", "point_y_head_mm", "point_z_head_mm")
    + tuple(f"{a}_car_mm" for a in _XYZ)
    + tuple(f"d{a}_car_mm" for a in _XYZ) + ("d_res_mm",)
    + tuple(f"d{a}_head_mm" for a in _XYZ)
    + tuple(f"v{a}_car_m_s" for a in _XYZ) + ("v_res_m_s",)
    + tuple(f"v{a}_head_m_s" for a in _XYZ)
    + tuple(f"a{a}_car_m_s2" for a in _XYZ) + ("a_res_m_s2",)
    + tuple(f"a{a}_car_g" for a in _XYZ) + ("a_res_g",)
    + tuple(f"a{a}_head_m_s2" for a in _XYZ)
    + tuple(f"a{a}_head_g" for a in _XYZ)
    + tuple(f"w{a}_head_deg_s" for a in _XYZ) + ("w_res_deg_s",)
    + tuple(f"w{a}_car_deg_s" for a in _XYZ)
    + ("status",)
)


# ----------------------------------------------------------------------------- axes
_AXIS_RE = re.compile(r"^\s*([+-]?)\s*([xyz])\s*$")


def axes_matrix(spec):
    """Rotation ``R_sae_from_lab`` from an axes specification.

    Parameters
    ----------
    spec : str
        Three comma-separated signed lab axes giving, in order, the SAE J211 x (forward), y
        (right) and z (down) axes in the lab's coordinates: ``"x,y,z"`` is the identity;
        ``"x,-y,-z"`` is a lab frame with x forward, y left, z up; ``"-x,-y,z"`` x rearward,
        y left, z down.

    Returns
    -------
    R_sae_from_lab : ndarray, shape (3, 3)
        ``v_sae = R_sae_from_lab @ v_lab``.

    Raises
    ------
    MdhInputError
        Malformed, an axis used twice, or a reflection (a left-handed lab frame).
    """
    parts = str(spec).split(",")
    if len(parts) != 3:
        raise MdhInputError(f"axes {spec!r}: three comma-separated axes are needed, e.g. x,-y,-z")
    R = np.zeros((3, 3))
    for row, part in enumerate(parts):
        m = _AXIS_RE.match(part)
        if not m:
            raise MdhInputError(f"axes {spec!r}: {part.strip()!r} is not one of x, y, z with an optional sign")
        R[row, _XYZ.index(m.group(2))] = -1.0 if m.group(1) == "-" else 1.0
    if np.any(np.abs(R).sum(axis=0) != 1):
        raise MdhInputError(f"axes {spec!r}: each of x, y, z must appear exactly once")
    if np.linalg.det(R) < 0:
        raise MdhInputError(f"axes {spec!r}: this is a reflection (left-handed frame); a right-handed frame is needed")
    return R


def to_sae_frames(T_car_from_head, car_axes="x,y,z", head_axes="x,y,z"):
    """Express poses in SAE J211 car and head axes.

    Parameters
    ----------
    T_car_from_head : array-like, shape (..., 4, 4)
        Pose of the head (mesh frame) in the lab's car frame (CMM frame), mm.
    car_axes, head_axes : str
        Axes specifications (:func:`axes_matrix`) of the lab's car frame and of the head
        mesh frame.

    Returns
    -------
    T_saecar_from_saehead : ndarray, shape (..., 4, 4)
        ``A_car @ T @ A_head^T`` with ``A = diag(R_sae_from_lab, 1)``.
    """
    A_car = transform_from(axes_matrix(car_axes), np.zeros(3))
    A_head = transform_from(axes_matrix(head_axes), np.zeros(3))
    return A_car @ np.asarray(T_car_from_head, dtype=float) @ A_head.T


# ----------------------------------------------------------------------------- calculus
def derivatives(x, dt_s):
    """First and second time derivatives of a uniformly sampled series (axis 0).

    Interior: central differences ``(x[i+1] - x[i-1]) / 2 dt`` and
    ``(x[i+1] - 2 x[i] + x[i-1]) / dt^2``; ends: second-order one-sided
    (:func:`numpy.gradient` with ``edge_order=2``, and ``(2 x0 - 5 x1 + 4 x2 - x3) / dt^2``).

    Parameters
    ----------
    x : array-like, shape (F, ...)
        At least 4 samples.
    dt_s : float
        Sample period (s).

    Returns
    -------
    dx, ddx : ndarray, shape (F, ...)
        Per second and per second squared (``x`` unit).
    """
    x = np.asarray(x, dtype=float)
    if len(x) < 4:
        raise MdhInputError(f"derivatives: {len(x)} samples, at least 4 are needed")
    dx = np.gradient(x, dt_s, axis=0, edge_order=2)
    ddx = np.empty_like(x)
    ddx[1:-1] = (x[2:] - 2.0 * x[1:-1] + x[:-2]) / dt_s**2
    ddx[0] = (2.0 * x[0] - 5.0 * x[1] + 4.0 * x[2] - x[3]) / dt_s**2
    ddx[-1] = (2.0 * x[-1] - 5.0 * x[-2] + 4.0 * x[-3] - x[-4]) / dt_s**2
    return dx, ddx


def _skew(v):
    z = np.zeros(v.shape[:-1])
    return np.stack([np.stack([z, -v[..., 2], v[..., 1]], -1),
                     np.stack([v[..., 2], z, -v[..., 0]], -1),
                     np.stack([-v[..., 1], v[..., 0], z], -1)], -2)


def _right_jacobian(r):
    """Right Jacobian of SO(3) at rotation vectors ``r`` (F, 3): ``R^T dR = [J_r(r) dr]``."""
    th = np.linalg.norm(r, axis=-1)[..., None, None]
    K = _skew(r)
    small = th < SMALL_ANGLE_RAD
    ths = np.where(small, 1.0, th)
    c1 = np.where(small, 0.5 - th**2 / 24.0, (1.0 - np.cos(ths)) / ths**2)
    c2 = np.where(small, 1.0 / 6.0 - th**2 / 120.0, (ths - np.sin(ths)) / ths**3)
    return np.eye(3) - c1 * K + c2 * (K @ K)


def angular_velocity(R_car_from_head, dt_s):
    """Angular velocity of a uniformly sampled rotation series.

    Parameters
    ----------
    R_car_from_head : array-like, shape (F, 3, 3)
        At least 4 samples, within 150 deg of their mean orientation.
    dt_s : float
        Sample period (s).

    Returns
    -------
    w_head_rad_s, w_car_rad_s : ndarray, shape (F, 3)
        Components in the head frame and in the car frame (rad/s).
    """
    R = np.asarray(R_car_from_head, dtype=float)
    R_ref = Rotation.from_matrix(R).mean().as_matrix()
    r = Rotation.from_matrix(R_ref.T @ R).as_rotvec()
    dr = np.gradient(r, dt_s, axis=0, edge_order=2)
    w_head = np.einsum("fij,fj->fi", _right_jacobian(r), dr)
    return w_head, np.einsum("fij,fj->fi", R, w_head)


# ----------------------------------------------------------------------------- table
def _run_kinematics(T_raw, T_filt, fs_hz, p_head_mm, cfc, method):
    """Kinematics of one contiguous run: dict of (n, 3) arrays (mm, m/s, m/s^2, rad/s)."""
    p_car = np.einsum("fij,j->fi", T_raw[:, :3, :3], p_head_mm) + T_raw[:, :3, 3]
    if cfc is not None:
        p_car = cfc_filter(p_car, fs_hz, cfc, axis=0, method=method)
    dt = 1.0 / fs_hz
    v_mm_s, a_mm_s2 = derivatives(p_car, dt)
    R = T_filt[:, :3, :3]
    w_head, w_car = angular_velocity(R, dt)
    to_head = lambda v: np.einsum("fji,fj->fi", R, v)  # noqa: E731  R^T v
    return {"p_car": p_car, "v_car": v_mm_s / 1000.0, "a_car": a_mm_s2 / 1000.0,
            "v_head": to_head(v_mm_s) / 1000.0, "a_head": to_head(a_mm_s2) / 1000.0,
            "w_head": w_head, "w_car": w_car, "R": R}


def kinematics_table(T_car_from_head, time_ms, frame=None, point_head_mm=(0.0, 0.0, 0.0), cfc=180.0,
                     body="head", method="sae_j211", status=None):
    """Film-derived kinematics of one head point, as the columns of ``kinematics.csv``.

    Parameters
    ----------
    T_car_from_head : array-like, shape (F, 4, 4)
        Solved head poses in SAE J211 axes (:func:`to_sae_frames` for other lab axes), mm.
    time_ms : array-like, shape (F,)
        Increasing; missing frames split the series into runs handled separately.
    frame : array-like of int, shape (F,), optional
        Frame numbers (default ``0 .. F-1``).
    point_head_mm : array-like, shape (3,)
        The point in the head frame (mm); default the origin, the head's centre of gravity.
    cfc : float or None
        CFC class applied to the trajectory and the rotations (default 180, as for head
        accelerations compared at CFC 180); ``None`` differentiates the raw poses (noisy).
    body : str
    method : {"sae_j211", "iso_6487"}
    status : array-like of str, shape (F,), optional
        The poses' ``status`` (``poses.csv``); None: all ``ok``. ``rejected`` poses are left out:
        they split the series like a missing frame and their rows are NaN. ``filled`` poses (a gap
        bridged by a fit, only where the case asks for it) are used, so the filter runs across the
        bridge (the rows near it depend on the fit through the filter); their rows say so in the
        extra column ``status`` (the pose's).

    Returns
    -------
    table : dict str -> ndarray
        Keys :data:`KINEMATICS_COLUMNS` in order, each of length F (``status`` str). Position
        ``?_car_mm`` and displacement from the first sample ``d?_car_mm`` (and its head-frame
        components ``d?_head_mm``) in mm; velocity in m/s; acceleration in m/s^2 and g; angular
        velocity in deg/s. Samples of runs shorter than ``MIN_RUN_SAMPLES`` and of rejected poses
        are NaN.

    Raises
    ------
    MdhInputError
        Bad shapes, non-uniform sampling, or a frame rate too low for ``cfc``.
    """
    T = np.asarray(T_car_from_head, dtype=float)
    t = np.asarray(time_ms, dtype=float)
    if T.ndim != 3 or T.shape[1:] != (4, 4) or len(t) != len(T):
        raise MdhInputError(f"kinematics: poses have shape {T.shape} and time_ms {t.shape}; expected (F, 4, 4) and (F,)")
    if len(T) < MIN_RUN_SAMPLES:
        raise MdhInputError(f"kinematics: {len(T)} poses, at least {MIN_RUN_SAMPLES} consecutive frames are needed")
    p_head = np.asarray(point_head_mm, dtype=float).reshape(3)
    fr = np.arange(len(T)) if frame is None else np.asarray(frame, dtype=np.int64)
    F = len(T)
    st = np.full(F, "ok", dtype=object) if status is None else np.asarray(status, dtype=object)
    if st.shape != (F,):
        raise MdhInputError(f"kinematics: {st.shape} statuses for {F} poses")
    use = np.flatnonzero(st != "rejected")        # a rejected pose is a missing frame here
    if len(use) < MIN_RUN_SAMPLES:
        raise MdhInputError(f"kinematics: {len(use)} poses not rejected, at least {MIN_RUN_SAMPLES} "
                            "consecutive frames are needed")
    fs = sampling_rate_hz(t[use])
    acc = {k: np.full((F, 3), np.nan) for k in ("p_car", "v_car", "a_car", "v_head", "a_head", "w_head", "w_car")}
    R_all = np.full((F, 3, 3), np.nan)
    T_use, t_use = T[use], t[use]
    T_filt = filter_poses(T_use, t_use, cfc, method)
    for run in contiguous_runs(t_use):
        if run.stop - run.start < MIN_RUN_SAMPLES:
            continue
        res = _run_kinematics(T_use[run], T_filt[run], fs, p_head, cfc, method)
        rows = use[run]
        for k in acc:
            acc[k][rows] = res[k]
        R_all[rows] = res["R"]
    first = np.flatnonzero(np.all(np.isfinite(acc["p_car"]), axis=1))
    d_car = acc["p_car"] - (acc["p_car"][first[0]] if len(first) else np.nan)
    d_head = np.einsum("fji,fj->fi", R_all, d_car)
    table = {"frame": fr, "time_ms": t, "body": np.full(F, body, dtype=object),
             "cfc_hz": np.full(F, np.nan if cfc is None else float(cfc))}
    for i, a in enumerate(_XYZ):
        table[f"point_{a}_head_mm"] = np.full(F, p_head[i])

    def put(fmt, vec, res=None, scale=1.0):
        for i, a in enumerate(_XYZ):
            table[fmt.format(a)] = vec[:, i] * scale
        if res:
            table[res] = np.linalg.norm(vec, axis=1) * scale

    put("{}_car_mm", acc["p_car"])
    put("d{}_car_mm", d_car, "d_res_mm")
    put("d{}_head_mm", d_head)
    put("v{}_car_m_s", acc["v_car"], "v_res_m_s")
    put("v{}_head_m_s", acc["v_head"])
    put("a{}_car_m_s2", acc["a_car"], "a_res_m_s2")
    put("a{}_car_g", acc["a_car"], "a_res_g", 1.0 / G0_M_S2)
    put("a{}_head_m_s2", acc["a_head"])
    put("a{}_head_g", acc["a_head"], None, 1.0 / G0_M_S2)
    put("w{}_head_deg_s", acc["w_head"], "w_res_deg_s", 180.0 / math.pi)
    put("w{}_car_deg_s", acc["w_car"], None, 180.0 / math.pi)
    table["status"] = st.copy()
    return {c: table[c] for c in KINEMATICS_COLUMNS}


# ----------------------------------------------------------------------------- files
def write_kinematics_csv(path, table):
    """Write a :func:`kinematics_table` (or several concatenated) as CSV, atomically.

    Columns :data:`KINEMATICS_COLUMNS` first, in order, then any extra keys of ``table``.
    NaN is written as an empty field; ``cfc_hz`` is empty for unfiltered data.
    """
    missing = [c for c in KINEMATICS_COLUMNS if c not in table]
    if missing:
        raise MdhInputError(f"{path}: kinematics table lacks column(s) {', '.join(missing)}")
    cols = list(KINEMATICS_COLUMNS) + [c for c in table if c not in KINEMATICS_COLUMNS]
    n = len(table["frame"])
    with atomic_write(path) as f:
        f.write(",".join(cols) + "\n")
        for i in range(n):
            vals = []
            for c in cols:
                v = table[c][i]
                if c == "frame":
                    vals.append(str(int(v)))
                elif isinstance(v, str):
                    vals.append(v)
                else:
                    vals.append(_fmt(float(v)))
            f.write(",".join(vals) + "\n")


def read_kinematics_csv(path):
    """Read ``kinematics.csv``.

    Returns
    -------
    dict str -> ndarray
        ``frame`` (int), ``body`` and ``status`` (str; files written before the column existed
        have none), every other column as float (NaN for empty fields).

    Raises
    ------
    MdhInputError
        Missing file or the columns ``frame, time_ms, body``.
    """
    cols, lines = _read_rows(path, ("frame", "time_ms", "body"), "kinematics")
    out = {"frame": _ints(path, cols, "frame", lines), "time_ms": _floats(path, cols, "time_ms", lines),
           "body": _strings(path, cols, "body", lines)}
    if "status" in cols:
        out["status"] = _strings(path, cols, "status", lines)
    for c in cols:
        if c in out:
            continue
        try:
            out[c] = np.array([float(v) if v else np.nan for v in cols[c]])
        except ValueError:
            out[c] = np.asarray(cols[c], dtype=object)  # a text column, kept as text
    return out
