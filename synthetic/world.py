"""The synthetic world both renderers share: head, car parts, targets, motion, cameras, seeds.

The numpy fast path (:mod:`synthetic.fastcase`, :mod:`synthetic.fastvideo`) and the Blender
path (:mod:`synthetic.scene`, :mod:`synthetic.render`) build their scenes from these pieces, so
a head lunge, a camera layout or a seed file means the same in both. No bpy, no rendering.

Frames (all mm, ms, px; see docs/contract.md)
----------------------------------------
``car``
    SAE-like, right-handed: x forward, y right, z down. The origin is 700 mm below the centre
    of the driver's head at rest (``HEAD_START_CAR_MM``, roughly the seat H-point line).
``head``
    At rest parallel to ``car`` (x forward = nose direction, y right, z down); the origin is the
    centre of an ellipsoid with full axes 200 (x, length) x 155 (y, breadth) x 230 (z, height) mm
    (``HEAD_SEMI_AXES_MM``), with a nose and a chin bump (``HEAD_BUMPS``, compact support: the
    sides stay exactly ellipsoidal) and, on the Blender head, two ears (``EAR_BUMPS``).
``cam_<i>``
    OpenCV cameras. :func:`layout_T_car_from_cam` puts cameras on the driver side (-y),
    ``distance_mm`` from a look-at point, looking slightly down (``elevation_deg``), image
    "down" = the projection of car +z; camera ``k`` of ``n`` has azimuth ``(k - (n - 1) / 2) *
    dphi`` about the car z axis, with ``dphi`` chosen so that the 3-D angle between the optical
    axes of neighbouring cameras equals ``angle_deg`` exactly.

Head trajectory (closed form, :func:`head_motion`)
--------------------------------------------------
With ``u = frame / (n_frames - 1)`` in [0, 1], ``ramp(u, a, b) = (1 - cos(pi * clip((u - a) /
(b - a), 0, 1))) / 2`` (0 -> 1) and ``bump(u, a, b) = (1 - cos(2 pi * clip(...))) / 2``
(0 -> 1 -> 0)::

    lunge  = ramp(u, 0.10, 0.55) - 0.4 * ramp(u, 0.55, 0.95)
    x_mm   = 250 * lunge            y_mm = 12 * bump(u, 0.15, 0.90)     z_mm = -700 + 50 * lunge
    pitch  = -35 * (ramp(u, 0.15, 0.60) - 0.7 * ramp(u, 0.60, 0.95))   (deg about car +y)
    yaw    = 4 * bump(u, 0.15, 0.90),   roll = -3 * bump(u, 0.15, 0.90)   (deg about car z, x)
    R_car_from_head = Rz(yaw) @ Ry(pitch) @ Rx(roll),  t = (x_mm, y_mm, z_mm)

Forward (nose-down) flexion is a *negative* rotation about +y in this frame, so the pitch peaks
at -35 deg at u = 0.60 and rebounds to -10.5 deg. The head origin peaks at x = +250 mm.

Camera motion (:func:`camera_motion`)
-------------------------------------
``T_car_from_cam(f) = Shift(f) @ T_nominal @ V(f)``: ``V`` is the vibration in the camera
frame, rotation vector ``amp_deg * sin(2 pi hz t + phase)`` per axis and translation ``amp_mm *
sin(2 pi hz t + phase)`` per axis with ``t = frame / fps`` s and six random phases per camera
(:func:`vibration_phases`). ``Shift`` moves an off-board camera by ``+car_motion_mm * ramp(u, 0,
1)`` along car x (the sled leaves it behind); an on-board camera has no shift.

Random streams
--------------
Every random quantity has its own stream ``np.random.default_rng([seed, STREAM, ...])``, so e.g.
changing the outlier size does not change the pixel noise. The numbers are part of the world
(changing one changes every generated case): see the ``RNG_*`` constants.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

from mdh_core.geometry.transforms import transform_from
from mdh_core.io.tables import Tracks

__all__ = [
    "unit", "ramp", "bump", "normalised_time", "head_motion", "head_pose_truth", "head_acceleration_truth_m_s2",
    "bump_factor", "head_radius_mm", "head_surface_points", "wheel_axis_car", "car_target_candidates",
    "pick_spread_targets", "layout_T_car_from_cam", "vibration_phases", "camera_motion", "within_ideal_extent",
    "segment_crosses_unit_sphere", "seeds_from_truth",
]

# --- random streams: np.random.default_rng([seed, STREAM, ...]) -------------------------------
#: Both paths: the six vibration phases of every camera; the seed offsets.
RNG_VIBRATION = 0
RNG_SEEDS = 3
#: Numpy fast path: pixel noise, quality, outlier direction, target layout, target in-plane
#: axes, frame read noise, background.
RNG_NOISE, RNG_QUALITY, RNG_OUTLIER, RNG_FAST_LAYOUT = 1, 2, 4, 5
RNG_TARGET_AXES, RNG_FRAME_NOISE, RNG_BACKGROUND = 6, 7, 8
#: Blender path: target layout, CMM noise of the target files, render noise.
RNG_SCENE_LAYOUT, RNG_CMM, RNG_RENDER = 1, 2, 4

# --- named tolerances and constants, with their units ---------------------------------------
#: Seeds are moved from the true first position by a random offset of at most this (px).
SEED_OFFSET_MAX_PX = 1.5
#: Ideal (undistorted) normalised coordinates beyond this multiple of the image half-size are
#: treated as outside: guards against polynomial distortion folding far points into the image.
IDEAL_EXTENT_FACTOR = 1.5
#: Elevation of the layout cameras' optical axes (deg, looking down).
CAMERA_ELEVATION_DEG = 10.0

# --- head (head frame, mm, deg) -----------------------------------------------------------------
HEAD_START_CAR_MM = (0.0, 0.0, -700.0)
#: Ellipsoid semi-axes of the head (x length, y breadth, z height), mm.
HEAD_SEMI_AXES_MM = (100.0, 77.5, 115.0)
#: The head ellipsoid is inflated by this factor when testing whether it hides a car target
#: (conservative: a target grazing the head outline would not be trackable either); the numpy
#: videos draw this ellipsoid as the head.
HEAD_OCCLUSION_INFLATE = 1.10
#: That ellipsoid's semi-axes (mm).
HEAD_OCCLUSION_SEMI_AXES_MM = tuple(HEAD_OCCLUSION_INFLATE * a for a in HEAD_SEMI_AXES_MM)
#: Nose and chin bumps: (unit-ish direction in head frame, angular radius deg, relative height).
HEAD_BUMPS = (
    ((1.0, 0.0, 0.10), 22.0, 0.14),   # nose
    ((0.70, 0.0, 0.72), 28.0, 0.08),  # chin (forward and down)
)
#: Ears of the Blender head: (direction in head frame, angular radius deg, relative height);
#: behind and below the middle of each flank, like a Hybrid III's.
EAR_BUMPS = (
    ((-0.18, -1.0, 0.30), 13.0, 0.10),
    ((-0.18, 1.0, 0.30), 13.0, 0.10),
)

# --- steering wheel (car frame, mm, deg) ----------------------------------------------------------
#: Rim centre (car, mm), column tilt from horizontal (deg), rim centre-line radius and tube
#: radius (mm). The wheel axis points from the rim centre back and up to the head.
WHEEL_CENTRE_CAR_MM = (340.0, 0.0, -420.0)
WHEEL_TILT_DEG = 25.0
WHEEL_MAJOR_RADIUS_MM = 190.0
WHEEL_MINOR_RADIUS_MM = 15.0

# --- head trajectory parameters (see the module docstring) ------------------------------------
LUNGE_X_MM = 250.0
LUNGE_Z_MM = 50.0
LUNGE_WINDOW = (0.10, 0.55, 0.95)
LUNGE_REBOUND = 0.4
PITCH_PEAK_DEG = -35.0
PITCH_WINDOW = (0.15, 0.60, 0.95)
PITCH_REBOUND = 0.7
SIDE_WINDOW = (0.15, 0.90)
SIDE_Y_MM = 12.0
YAW_PEAK_DEG = 4.0
ROLL_PEAK_DEG = -3.0


def unit(v):
    """``v`` divided by its norm along the last axis (any shape (..., 3))."""
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


# ----------------------------------------------------------------------------- closed forms
def ramp(u, a, b):
    """0 -> 1 with zero slope at both ends, over u in [a, b] (``0.5 (1 - cos(pi s))``)."""
    s = np.clip((np.asarray(u, dtype=float) - a) / (b - a), 0.0, 1.0)
    return 0.5 * (1.0 - np.cos(np.pi * s))


def bump(u, a, b):
    """0 -> 1 -> 0 with zero slope at the ends and the peak, over u in [a, b]."""
    s = np.clip((np.asarray(u, dtype=float) - a) / (b - a), 0.0, 1.0)
    return 0.5 * (1.0 - np.cos(2.0 * np.pi * s))


def normalised_time(frames, n_frames):
    """``u = frame / (n_frames - 1)`` (0 for a single frame), shape (F,)."""
    return np.asarray(frames, dtype=float) / max(n_frames - 1, 1)


def head_motion(u):
    """The head trajectory in closed form (see the module docstring).

    Parameters
    ----------
    u : array-like, shape (F,)
        Normalised time ``frame / (n_frames - 1)`` in [0, 1].

    Returns
    -------
    xyz_car_mm : ndarray, shape (F, 3)
        Head origin in ``car`` (mm).
    yaw_pitch_roll_deg : ndarray, shape (F, 3)
        ``R_car_from_head = Rz(yaw) @ Ry(pitch) @ Rx(roll)`` (deg).
    """
    u = np.atleast_1d(np.asarray(u, dtype=float))
    a, b, c = LUNGE_WINDOW
    lunge = ramp(u, a, b) - LUNGE_REBOUND * ramp(u, b, c)
    pa, pb, pc = PITCH_WINDOW
    pitch = PITCH_PEAK_DEG * (ramp(u, pa, pb) - PITCH_REBOUND * ramp(u, pb, pc))
    side = bump(u, *SIDE_WINDOW)
    xyz = np.column_stack([LUNGE_X_MM * lunge, SIDE_Y_MM * side, LUNGE_Z_MM * lunge]) + HEAD_START_CAR_MM
    ypr = np.column_stack([YAW_PEAK_DEG * side, pitch, ROLL_PEAK_DEG * side])
    return xyz, ypr


def head_pose_truth(frames, n_frames):
    """True ``T_car_from_head`` per frame of the closed-form lunge.

    Parameters
    ----------
    frames : array-like of int, shape (F,)
    n_frames : int
        Length of the sequence (sets the normalised time).

    Returns
    -------
    T_car_from_head : ndarray, shape (F, 4, 4)
    """
    xyz, ypr = head_motion(normalised_time(frames, n_frames))
    R = Rotation.from_euler("ZYX", ypr, degrees=True).as_matrix()
    return transform_from(R, xyz)


def head_acceleration_truth_m_s2(frames, n_frames, fps):
    """Analytic acceleration of the head origin in ``car`` (m/s^2), shape (F, 3).

    The second derivative of the closed-form lunge (:func:`head_motion`): ramps
    ``0.5 (1 - cos(pi s))`` have ``d2/du2 = pi^2 / (2 w^2) cos(pi s)`` inside their window, the
    side bump ``0.5 (1 - cos(2 pi s))`` has ``2 pi^2 / w^2 cos(2 pi s)``; ``u = frame / (n - 1)``.
    """
    u = np.asarray(frames, dtype=float) / (n_frames - 1)
    dudt = fps / (n_frames - 1)

    def ramp2(a, b):
        w = b - a
        s = (u - a) / w
        return np.where((s > 0) & (s < 1), np.pi**2 / (2 * w * w) * np.cos(np.pi * s), 0.0)

    a, b, c = LUNGE_WINDOW
    lunge2 = ramp2(a, b) - LUNGE_REBOUND * ramp2(b, c)
    s0, s1 = SIDE_WINDOW
    s = (u - s0) / (s1 - s0)
    bump2 = np.where((s > 0) & (s < 1), 2 * np.pi**2 / (s1 - s0) ** 2 * np.cos(2 * np.pi * s), 0.0)
    return np.column_stack([LUNGE_X_MM * lunge2, SIDE_Y_MM * bump2, LUNGE_Z_MM * lunge2]) * dudt**2 / 1000.0


# ----------------------------------------------------------------------------- head surface
def bump_factor(dirs, bumps):
    """``1 + sum height (1 - s^2)^2`` of compact-support bumps (``s`` = angle / bump radius, <= 1).

    Parameters
    ----------
    dirs : ndarray, shape (N, 3)
        Unit directions in ``head``.
    bumps : sequence of (direction, angular radius deg, relative height)

    Returns
    -------
    ndarray, shape (N,)
        Exactly 1 beyond every bump's angular radius.
    """
    factor = np.ones(len(dirs))
    for d, radius_deg, height in bumps:
        ang = np.arccos(np.clip(dirs @ unit(d), -1.0, 1.0))
        s = np.clip(ang / math.radians(radius_deg), 0.0, 1.0)
        factor += height * (1.0 - s**2) ** 2  # compact support: exactly 0 beyond radius_deg
    return factor


def head_radius_mm(dirs, ears=False):
    """Radius of the head surface along unit directions (star-shaped about the head origin).

    Parameters
    ----------
    dirs : ndarray, shape (N, 3)
        Unit directions in ``head`` (not normalised here).
    ears : bool
        The Blender head: times the ears' :func:`bump_factor`.

    Returns
    -------
    ndarray, shape (N,)
        mm: ellipsoid radius times the nose and chin :func:`bump_factor` (and the ears').
    """
    axes = np.asarray(HEAD_SEMI_AXES_MM)
    r = 1.0 / np.sqrt(np.sum((dirs / axes) ** 2, axis=-1)) * bump_factor(dirs, HEAD_BUMPS)
    return r * bump_factor(dirs, EAR_BUMPS) if ears else r


def head_surface_points(dirs):
    """Points on the (ear-less) head surface and their ellipsoid normals, in ``head``.

    Only valid away from the nose/chin bumps for the normals (the numpy targets are placed there).

    Parameters
    ----------
    dirs : array-like, shape (N, 3)
        Directions from the head origin (normalised here).

    Returns
    -------
    pts_head_mm : ndarray, shape (N, 3)
    normals_head : ndarray, shape (N, 3)
        Unit normals of the ellipsoid (gradient direction).
    """
    dirs = unit(dirs)
    pts = dirs * head_radius_mm(dirs)[:, None]
    normals = unit(pts / np.asarray(HEAD_SEMI_AXES_MM) ** 2)
    return pts, normals


def wheel_axis_car():
    """Unit axis of the steering wheel in ``car``: from the rim centre towards the driver, up."""
    a = math.radians(WHEEL_TILT_DEG)
    return np.array([-math.cos(a), 0.0, -math.sin(a)])  # towards the driver, upwards (z down)


# ----------------------------------------------------------------------------- car targets
def car_target_candidates():
    """The 52 candidate car targets on the car's structures, interleaved across structures.

    Driver-side window frame (y = -650: B-pillar, roof rail, beltline, A-pillar), far-side door
    frame (y = +750: B-pillar, roof rail, beltline, A-pillar), dashboard top (x ~ 650-700) and
    roof liner, so any selection is spread in 3-D (not coplanar).

    Returns
    -------
    ndarray, shape (52, 3)
        ``car`` (mm); entry ``i`` of every structure before entry ``i + 1`` of any.
    """
    def seg(p, q, n):
        s = np.linspace(0.0, 1.0, n)[:, None]
        return np.asarray(p, float) + s * (np.asarray(q, float) - np.asarray(p, float))

    near_y, far_y = -650.0, 750.0
    structures = [
        seg((-250, near_y, -440), (-250, near_y, -1000), 5),       # near B-pillar
        seg((-200, near_y, -1020), (600, near_y, -1020), 6),       # near roof rail
        seg((-200, near_y, -420), (600, near_y, -420), 6),         # near beltline
        seg((650, -500, -470), (680, 600, -470), 6),               # dashboard top
        seg((-250, far_y, -400), (-250, far_y, -1000), 5),         # far B-pillar
        seg((-150, far_y, -1050), (600, far_y, -1050), 5),         # far roof rail
        seg((-150, far_y, -420), (600, far_y, -420), 5),           # far beltline
        seg((700, near_y, -480), (400, near_y, -980), 4),          # near A-pillar
        seg((-300, -200, -1090), (500, 300, -1090), 5),            # roof liner
        seg((700, far_y, -460), (380, far_y, -1000), 5),           # far A-pillar
    ]
    n_max = max(len(s) for s in structures)
    out = [s[i] for i in range(n_max) for s in structures if i < len(s)]
    return np.asarray(out)


def pick_spread_targets(cand_mm, score, n):
    """Indices of the ``n`` best-scoring candidates, spread out among equals.

    The candidates scoring better than the ``n``-th best are kept; the rest are chosen among
    those tying with it by greedy farthest-point selection in 3-D (better conditioned
    orientation). Scores are compared rounded to 6 decimals; ties keep candidate order.

    Parameters
    ----------
    cand_mm : ndarray, shape (M, 3)
    score : ndarray, shape (M,)
        E.g. the fraction of (camera, frame) pairs in which a candidate is visible.
    n : int

    Returns
    -------
    ndarray of int, shape (n,)
        Sorted.
    """
    order = sorted(range(len(cand_mm)), key=lambda i: (-round(score[i], 6), i))
    eligible = [i for i in order if round(score[i], 6) >= round(score[order[n - 1]], 6)]
    keep = [i for i in order[:n] if round(score[i], 6) > round(score[order[n - 1]], 6)] or [eligible[0]]
    while len(keep) < n:
        rest = [i for i in eligible if i not in keep]
        gap = [np.min(np.linalg.norm(cand_mm[keep] - cand_mm[i], axis=1)) for i in rest]
        keep.append(rest[int(np.argmax(gap))])
    return np.sort(keep)


# ----------------------------------------------------------------------------- cameras
def layout_T_car_from_cam(n, angle_deg, elevation_deg, distance_mm, look_at_car_mm):
    """Frame-0 poses of ``n`` layout cameras on the driver side (module docstring).

    Parameters
    ----------
    n : int
    angle_deg : float
        3-D angle between the optical axes of neighbouring cameras.
    elevation_deg : float
        The optical axes look down by this.
    distance_mm : float
        Camera centre to the look-at point.
    look_at_car_mm : array-like, shape (3,)

    Returns
    -------
    T_car_from_cam : ndarray, shape (n, 4, 4)
    """
    e = math.radians(elevation_deg)
    dphi = 0.0
    if n > 1:
        ang = math.radians(angle_deg)
        # both axes at elevation e: cos(ang) = cos^2 e cos(dphi) + sin^2 e
        cos_dphi = (math.cos(ang) - math.sin(e) ** 2) / math.cos(e) ** 2
        dphi = math.acos(max(-1.0, min(1.0, cos_dphi)))
    out = []
    for phi in (np.arange(n) - (n - 1) / 2.0) * dphi:
        z_cam = np.array([math.cos(e) * math.sin(phi), math.cos(e) * math.cos(phi), math.sin(e)])
        down = np.array([0.0, 0.0, 1.0])
        y_cam = unit(down - (down @ z_cam) * z_cam)
        R = np.column_stack([np.cross(y_cam, z_cam), y_cam, z_cam])
        out.append(transform_from(R, np.asarray(look_at_car_mm) - distance_mm * z_cam))
    return np.stack(out)


def vibration_phases(seed, n_cameras):
    """Six random vibration phases (rad) per camera, in camera order: list of (6,) arrays."""
    rng = np.random.default_rng([seed, RNG_VIBRATION])
    return [rng.uniform(0.0, 2.0 * np.pi, 6) for _ in range(n_cameras)]


def camera_motion(T_nominal, time_s, phases, amp_deg, amp_mm, hz, shift_x_mm):
    """``T_car_from_cam`` per frame: ``Shift @ T_nominal @ V`` (module docstring).

    Parameters
    ----------
    T_nominal : array-like, shape (4, 4)
        Frame-0 pose without vibration.
    time_s : ndarray, shape (F,)
    phases : ndarray, shape (6,)
        Rotation x, y, z then translation x, y, z phases (rad), :func:`vibration_phases`.
    amp_deg, amp_mm, hz : float
        Vibration amplitude per axis (deg, mm) and frequency (Hz).
    shift_x_mm : ndarray, shape (F,)
        The camera's displacement relative to the car along car +x (0 on board).

    Returns
    -------
    ndarray, shape (F, 4, 4)
    """
    F = len(time_s)
    arg = 2.0 * np.pi * hz * time_s[:, None] + phases[None, :]
    rotvec = math.radians(amp_deg) * np.sin(arg[:, :3])
    trans = amp_mm * np.sin(arg[:, 3:])
    V = transform_from(Rotation.from_rotvec(rotvec).as_matrix(), trans)
    S = transform_from(np.broadcast_to(np.eye(3), (F, 3, 3)), np.column_stack([shift_x_mm, np.zeros((F, 2))]))
    return S @ np.asarray(T_nominal, float) @ V


# ----------------------------------------------------------------------------- visibility pieces
def within_ideal_extent(xy, camera):
    """True where ideal normalised coordinates ``xy`` (..., 2) lie within ``IDEAL_EXTENT_FACTOR``
    times the image half-size (+1): the guard against distortion folding far points inside."""
    w, h = camera.image_size
    half = np.array([w, h]) / 2.0 / np.array([camera.K[0, 0], camera.K[1, 1]])
    return np.all(np.abs(xy) <= IDEAL_EXTENT_FACTOR * (half + 1.0), axis=-1)


def segment_crosses_unit_sphere(c, d):
    """True where the segment ``c + s d``, s in [0, 1], passes through the inside of the unit sphere.

    Parameters
    ----------
    c, d : ndarray, shape (..., 3)
        Start and direction, in coordinates scaled so that the ellipsoid is the unit sphere.

    Returns
    -------
    ndarray of bool, shape (...)
    """
    # |c + s d|^2 = 1  ->  a s^2 + 2 b s + (|c|^2 - 1) = 0
    a = np.sum(d * d, axis=-1)
    b = np.sum(c * d, axis=-1)
    cc = np.sum(c * c, axis=-1) - 1.0
    disc = b * b - a * cc
    with np.errstate(invalid="ignore"):
        s0 = (-b - np.sqrt(disc)) / a
        s1 = (-b + np.sqrt(disc)) / a
    return (disc > 0) & (s1 > 0) & (s0 < 1)


# ----------------------------------------------------------------------------- seeds
def seeds_from_truth(truth, max_offset_px, seed):
    """Seeds like a person's clicks: the first truth row of every (camera, target), moved by a
    random offset of at most ``max_offset_px`` (uniform over the disc; stream ``RNG_SEEDS``).

    Parameters
    ----------
    truth : Tracks
        Sorted by frame (the first row of a key is its first frame).
    max_offset_px : float
    seed : int

    Returns
    -------
    Tracks
        Quality NaN, in truth row order.
    """
    rng = np.random.default_rng([seed, RNG_SEEDS])
    first = {}
    for i in range(len(truth)):
        first.setdefault((truth.camera[i], truth.target[i]), i)
    idx = np.sort(np.fromiter(first.values(), dtype=np.int64, count=len(first)))
    r = max_offset_px * np.sqrt(rng.uniform(0.0, 1.0, len(idx)))
    ang = rng.uniform(0.0, 2.0 * np.pi, len(idx))
    uv = truth.uv_px[idx] + r[:, None] * np.column_stack([np.cos(ang), np.sin(ang)])
    return Tracks(truth.frame[idx], truth.camera[idx], truth.target[idx], uv, np.full(len(idx), np.nan))
