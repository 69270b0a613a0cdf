"""Numpy-only generator of complete analysis cases (contract formats) with exact ground truth.

No rendering and no Blender: the generator writes what the tracker would have produced
(``tracks.csv``, noisy), the exact projections (``truth/tracks.csv``) and the true poses, so
that the pose solvers, ``mdh solve`` benchmarks and ``make demo`` have a known answer.

Frames and geometry (all mm, ms, px; see CONTRACT.md)
-----------------------------------------------------
``car``
    SAE-like, right-handed: x forward, y right, z down. The origin is 700 mm below the centre
    of the driver's head at rest (roughly the seat H-point line). Car reference targets sit on
    the driver-side window frame (y = -650: B-pillar, roof rail, beltline, A-pillar), on the
    far-side door frame (y = +750: B-pillar, roof rail, beltline, A-pillar), on the dashboard
    (x ~ 650-700) and on the roof liner, so they are spread in 3-D (not coplanar). Each car
    target's surface normal points at the mean of the frame-0 camera centres, so with moderate
    camera spreads a car target is visible whenever it is in the image and not hidden behind the
    head (segment camera -> target against the head ellipsoid inflated by
    ``HEAD_OCCLUSION_INFLATE``). The ``n_car_targets`` are picked from 52 candidates on these
    structures: those visible in the most (camera, frame) pairs; among equally visible ones a
    greedy farthest-point selection in 3-D spreads them out.
``head``
    The frame of ``meshes/head.ply`` and ``targets/head.csv``: at rest it is parallel to ``car``
    (x forward = nose direction, y right, z down); the origin is the centre of an ellipsoid with
    full axes 200 (x, length) x 155 (y, breadth) x 230 (z, height) mm, with a nose bump and a
    chin bump in front (compact-support bumps that leave the sides exactly ellipsoidal).
    Head targets lie exactly on the ellipsoid, on the driver-side (-y) flank facing the cameras,
    spread by a Fibonacci spiral over a cap of ``HEAD_TARGET_CAP_DEG`` around -y.
``cam_<i>``
    OpenCV cameras on the driver side (-y) of the car, ``camera_distance_mm`` from a look-at point
    in the middle of the head's path, looking slightly down (elevation ``CAMERA_ELEVATION_DEG``),
    image "down" = the projection of car +z. Camera ``k`` of ``n`` has azimuth
    ``(k - (n - 1) / 2) * dphi`` about the car z axis, with ``dphi`` chosen so that the 3-D angle
    between the optical axes of neighbouring cameras equals ``camera_angle_deg`` exactly.
    One camera: azimuth 0 (perpendicular side view), car and head in one image (6DoF).

Head trajectory (closed form, :func:`head_pose_truth`)
------------------------------------------------------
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

Camera motion (:func:`camera_poses_truth`)
------------------------------------------
``T_car_from_cam(f) = Shift(f) @ T_nominal @ V(f)``: ``V`` is the vibration in the camera
frame, rotation vector ``vibration_amp_deg * sin(2 pi vibration_hz t + phase)`` per axis and
translation ``vibration_amp_mm * sin(2 pi vibration_hz t + phase)`` per axis with ``t = frame /
fps`` s and six random phases per camera. ``onboard``: ``Shift = I`` (camera fixed to the car).
Off-board: the car (sled) moves by ``-car_motion_mm * ramp(u, 0, 1)`` along car x in the world
(world = car at frame 0), so ``Shift = translation(+car_motion_mm * ramp(u, 0, 1), 0, 0)``.

Observations
------------
Visible = in front of the camera, inside the image with ``IMAGE_MARGIN_PX``, surface normal
within ``MAX_VIEW_ANGLE_DEG`` of the direction to the camera centre, and (car targets) not behind
the head. ``truth/tracks.csv`` has the exact projection of every visible target;
``tracks.csv`` adds Gaussian noise ``pixel_noise_px`` per coordinate and a ``quality`` column
(uniform in [0.85, 1]; mis-tracked outlier rows [0.7, 0.95], overlapping, so quality alone does
not give them away; ``truth/tracks.csv`` has quality 1).
Handover: one head target visible at frame 0 has no rows from ``round(0.6 * n_frames)`` on,
another has no rows before ``round(0.4 * n_frames)`` (in truth and in tracks). With
``outlier_px > 0`` one car target in ``cam_0`` is displaced by ``outlier_px`` in a fixed random
direction in frames ``[round(0.25 n), round(0.35 n))`` (only ``tracks.csv``; listed in
``truth/outliers.csv``). ``seeds.csv`` holds each (camera, target)'s first truth row (frame 0
except for the late target) moved by up to ``SEED_OFFSET_MAX_PX``. Everything is deterministic
given ``seed``; each random quantity has its own stream, so e.g. changing ``outlier_px`` does not
change the pixel noise.

Videos (``video = True``)
------------------------
``make_case`` also renders every camera's frames with :mod:`mdh_core.synthvideo` (numpy, fast;
no Blender) into ``video/cam_<i>/frame_000000.png ...``, adds ``video = "video/cam_<i>"`` per camera
and the tracker options ``target_kind`` and per-target ``target_radius_px`` to ``case.toml``, so
the case serves ``mdh track`` and ``mdh run``. In this mode a target is drawn when the rule above
calls it visible, but it has truth rows only where it is whole in the frame: a target whose
white carrier is cut by the image border or (partly) covered by the drawn head, a nearer
target or the optional airbag-like occluder (``occluder = True``) has no row in
``truth/tracks.csv``, ``tracks.csv`` or ``seeds.csv`` (see :mod:`mdh_core.synthvideo`).
Without ``video`` a case has no ``video`` entries: it serves ``mdh solve`` and ``mdh distance``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from mdh_core.geometry.camera import Camera, project_car_points, save_camera_json
from mdh_core.errors import MdhInputError
from mdh_core.io.tables import (
    PointSet,
    PoseTrack,
    Tracks,
    atomic_output_path,
    atomic_write,
    write_camera_poses,
    write_points,
    write_poses,
    write_tracks,
)
from mdh_core.geometry.transforms import invert_transform, transform_from

__all__ = [
    "SynthSpec",
    "SynthCase",
    "generate",
    "make_case",
    "head_motion",
    "head_pose_truth",
    "camera_poses_truth",
    "nominal_T_car_from_cam",
    "head_mesh",
    "steering_wheel_mesh",
    "head_surface_points",
    "visibility",
]

# --- named tolerances and tuning constants, with their units ---------------------------------
#: A target is visible only this far inside the image border (px).
IMAGE_MARGIN_PX = 10.0
#: A target is visible when its normal is within this of the direction to the camera (deg).
MAX_VIEW_ANGLE_DEG = 75.0
#: Seeds are moved from the true first position by a random offset of at most this (px).
SEED_OFFSET_MAX_PX = 1.5
#: The head ellipsoid is inflated by this factor when testing whether it hides a car target
#: (conservative: a target grazing the head outline would not be trackable either).
HEAD_OCCLUSION_INFLATE = 1.10
#: Ideal (undistorted) normalised coordinates beyond this multiple of the image half-size are
#: treated as outside: guards against polynomial distortion folding far points into the image.
IDEAL_EXTENT_FACTOR = 1.5

# --- geometry constants (car frame mm, deg) ---------------------------------------------------
HEAD_START_CAR_MM = (0.0, 0.0, -700.0)
#: Ellipsoid semi-axes of the head (x length, y breadth, z height), mm.
HEAD_SEMI_AXES_MM = (100.0, 77.5, 115.0)
#: Head targets are spread over a cap of this half-angle around the head's -y direction (deg).
HEAD_TARGET_CAP_DEG = 50.0
#: Head mesh: icosphere subdivisions (5 -> 10242 vertices).
HEAD_MESH_SUBDIVISIONS = 5
#: Nose and chin bumps: (unit-ish direction in head frame, angular radius deg, relative height).
HEAD_BUMPS = (
    ((1.0, 0.0, 0.10), 22.0, 0.14),   # nose
    ((0.70, 0.0, 0.72), 28.0, 0.08),  # chin (forward and down)
)
CAMERA_ELEVATION_DEG = 10.0
#: Steering wheel: rim centre (car, mm), column tilt from horizontal (deg), rim centre-line
#: radius and tube radius (mm). The wheel axis points from the rim centre back and up to the head.
WHEEL_CENTRE_CAR_MM = (340.0, 0.0, -420.0)
WHEEL_TILT_DEG = 25.0
WHEEL_MAJOR_RADIUS_MM = 190.0
WHEEL_MINOR_RADIUS_MM = 15.0

# trajectory parameters (see module docstring)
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

HANDOVER_LOST_FROM = 0.6
HANDOVER_NEW_FROM = 0.4
OUTLIER_WINDOW = (0.25, 0.35)

# independent random streams, one per purpose: np.random.default_rng([seed, STREAM])
_RNG_VIBRATION, _RNG_NOISE, _RNG_QUALITY, _RNG_SEEDS, _RNG_OUTLIER, _RNG_LAYOUT = range(6)
# (streams 6, 7, 8 are mdh_core.synthvideo's: target axes, frame noise, background)


@dataclass(frozen=True)
class SynthSpec:
    """Parameters of a synthetic case (see the module docstring for the geometry).

    Attributes
    ----------
    n_frames : int
    fps : float
    n_cameras : int
        1 (6DoF, car and head in one image) or more.
    camera_angle_deg : float
        3-D angle between the optical axes of neighbouring cameras (deg).
    camera_distance_mm : float
        Camera centre to the look-at point in the middle of the head's path (mm).
    image_size : tuple of int
        ``(width, height)`` px.
    focal_px : float
    dist : tuple of float
        OpenCV distortion coefficients.
    onboard : bool
        Cameras fixed to the car (only vibration moves them).
    vibration_amp_deg, vibration_amp_mm, vibration_hz : float
        Camera vibration amplitude per axis (deg, mm) and frequency (Hz).
    car_motion_mm : float
        Off-board cameras: how far the car (sled) moves along car -x in the world over the
        sequence (mm); must be 0 for ``onboard``.
    pixel_noise_px : float
        Standard deviation of the Gaussian noise per image coordinate in ``tracks.csv`` (px).
    n_car_targets, n_head_targets : int
    handover : bool
        One head target is lost from 60 % of the sequence on, another appears at 40 %.
    outlier_px : float
        If > 0, one car target in ``cam_0`` is mis-tracked by this many px in some frames.
    seed : int
    video : bool
        Render the videos too (:mod:`mdh_core.synthvideo`); the parameters below apply only then.
    target_kind : {"quadrant", "dot"}
    target_radius_mm : float
        Radius of the printed pattern (mm); the white carrier disc is twice that.
    bit_depth : {8, 16}
        8-bit PNG, or 16-bit PNG holding 12-bit values (0..4095).
    read_noise_dn : float
        Gaussian read noise per pixel, output DN.
    blur_sigma_px : float
        Gaussian PSF sigma of the lens (px).
    background_dn : float, optional
        Mean background level (output DN); default 45 % of the white level.
    occluder : bool
        An airbag-like bright sphere covers some targets for part of the sequence.
    render_supersample : int
        0: fast analytic target rendering; >= 1: ``targets.render_coverage`` with this
        supersampling (slow reference path).
    """

    n_frames: int = 200
    fps: float = 1000.0
    n_cameras: int = 2
    camera_angle_deg: float = 30.0
    camera_distance_mm: float = 1800.0
    image_size: tuple = (1024, 1024)
    focal_px: float = 1400.0
    dist: tuple = (-0.12, 0.05, 0.0005, -0.0003, 0.0)
    onboard: bool = False
    vibration_amp_deg: float = 0.05
    vibration_amp_mm: float = 0.3
    vibration_hz: float = 35.0
    car_motion_mm: float = 0.0
    pixel_noise_px: float = 0.08
    n_car_targets: int = 12
    n_head_targets: int = 8
    handover: bool = True
    outlier_px: float = 0.0
    seed: int = 0
    video: bool = False
    target_kind: str = "quadrant"
    target_radius_mm: float = 10.0
    bit_depth: int = 8
    read_noise_dn: float = 1.5
    blur_sigma_px: float = 0.6
    background_dn: float | None = None
    occluder: bool = False
    render_supersample: int = 0

    def __post_init__(self):
        def bad(name, why):
            raise MdhInputError(f"SynthSpec: {name} = {getattr(self, name)!r}: {why}")

        if not isinstance(self.n_frames, (int, np.integer)) or self.n_frames < 2:
            bad("n_frames", "an integer >= 2 is needed")
        if not isinstance(self.n_cameras, (int, np.integer)) or self.n_cameras < 1:
            bad("n_cameras", "an integer >= 1 is needed")
        for name in ("fps", "camera_distance_mm", "focal_px"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float, np.number)) and math.isfinite(v) and v > 0):
                bad(name, "a positive number is needed")
        for name in ("vibration_amp_deg", "vibration_amp_mm", "vibration_hz", "car_motion_mm",
                     "pixel_noise_px", "outlier_px"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float, np.number)) and math.isfinite(v) and v >= 0):
                bad(name, "a finite number >= 0 is needed")
        if self.n_cameras > 1 and not (0 < self.camera_angle_deg * (self.n_cameras - 1) < 170):
            bad("camera_angle_deg", "the cameras must span between 0 and 170 degrees")
        if len(tuple(self.image_size)) != 2 or min(self.image_size) < 64:
            bad("image_size", "(width, height) of at least 64 px is needed")
        if self.onboard and self.car_motion_mm != 0:
            bad("car_motion_mm", "must be 0 for onboard cameras (they move with the car)")
        if self.n_car_targets < 4 or self.n_car_targets > len(_car_target_candidates()):
            bad("n_car_targets", f"must be between 4 and {len(_car_target_candidates())}")
        if self.n_head_targets < (5 if self.handover else 4):
            bad("n_head_targets", "at least 4 (5 with handover) are needed")
        if self.target_kind not in ("quadrant", "dot"):
            bad("target_kind", 'use "quadrant" or "dot"')
        if self.bit_depth not in (8, 16):
            bad("bit_depth", "8 or 16 (16-bit PNG holding 12-bit values)")
        for name in ("target_radius_mm",):
            v = getattr(self, name)
            if not (isinstance(v, (int, float, np.number)) and math.isfinite(v) and v > 0):
                bad(name, "a positive number is needed")
        for name in ("read_noise_dn", "blur_sigma_px"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float, np.number)) and math.isfinite(v) and v >= 0):
                bad(name, "a finite number >= 0 is needed")
        if self.background_dn is not None and not (
                isinstance(self.background_dn, (int, float, np.number)) and 0 <= self.background_dn <= 4095):
            bad("background_dn", "a level in [0, 4095] DN (or None) is needed")
        if not isinstance(self.render_supersample, (int, np.integer)) or self.render_supersample < 0:
            bad("render_supersample", "an integer >= 0 is needed")


@dataclass(frozen=True, eq=False)
class SynthCase:
    """An in-memory synthetic case with its exact truth (what :func:`make_case` writes).

    Attributes
    ----------
    spec : SynthSpec
    cameras : tuple of Camera
        Calibrations (no ``T_car_from_cam``), ids ``cam_0 ..``.
    car_targets : PointSet
        Car reference targets in ``car`` (mm), ids ``C01 ..``.
    car_normals_car : ndarray, shape (Nc, 3)
        Unit surface normals of the car targets in ``car``.
    head_targets : PointSet
        Head targets in ``head`` (mm), ids ``H01 ..``.
    head_normals_head : ndarray, shape (Nh, 3)
        Unit outward surface normals of the head targets in ``head``.
    frames : ndarray of int, shape (F,)
    time_ms : ndarray, shape (F,)
    T_car_from_head : ndarray, shape (F, 4, 4)
    T_car_from_cam : dict str -> ndarray (F, 4, 4)
    truth_tracks : Tracks
        Exact projections of every visible target (quality 1).
    tracks : Tracks
        Noisy observations with quality (what a tracker would give).
    seeds : Tracks
        First row of every (camera, target), moved by up to ``SEED_OFFSET_MAX_PX``.
    outliers : Tracks
        The mis-tracked rows of ``tracks`` (empty unless ``outlier_px > 0``).
    handover : dict
        ``lost_target``, ``lost_from_frame``, ``new_target``, ``new_from_frame`` (empty when off).
    drawn_tracks : Tracks, optional
        Video mode: every target drawn in the frames (exact centres): the truth rows plus the
        drawn targets that are not whole in the frame. None without ``video``.
    """

    spec: SynthSpec
    cameras: tuple
    car_targets: PointSet
    car_normals_car: np.ndarray
    head_targets: PointSet
    head_normals_head: np.ndarray
    frames: np.ndarray
    time_ms: np.ndarray
    T_car_from_head: np.ndarray
    T_car_from_cam: dict
    truth_tracks: Tracks
    tracks: Tracks
    seeds: Tracks
    outliers: Tracks
    handover: dict
    drawn_tracks: Tracks | None = None


# ----------------------------------------------------------------------------- closed forms
def _ramp(u, a, b):
    """0 -> 1 with zero slope at both ends, over u in [a, b]."""
    s = np.clip((np.asarray(u, dtype=float) - a) / (b - a), 0.0, 1.0)
    return 0.5 * (1.0 - np.cos(np.pi * s))


def _bump(u, a, b):
    """0 -> 1 -> 0 with zero slope at the ends and the peak, over u in [a, b]."""
    s = np.clip((np.asarray(u, dtype=float) - a) / (b - a), 0.0, 1.0)
    return 0.5 * (1.0 - np.cos(2.0 * np.pi * s))


def _u_of_frames(frames, n_frames):
    return np.asarray(frames, dtype=float) / (n_frames - 1)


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
    lunge = _ramp(u, a, b) - LUNGE_REBOUND * _ramp(u, b, c)
    pa, pb, pc = PITCH_WINDOW
    pitch = PITCH_PEAK_DEG * (_ramp(u, pa, pb) - PITCH_REBOUND * _ramp(u, pb, pc))
    side = _bump(u, *SIDE_WINDOW)
    xyz = np.column_stack([LUNGE_X_MM * lunge, SIDE_Y_MM * side, LUNGE_Z_MM * lunge]) + HEAD_START_CAR_MM
    ypr = np.column_stack([YAW_PEAK_DEG * side, pitch, ROLL_PEAK_DEG * side])
    return xyz, ypr


def head_pose_truth(frames, n_frames):
    """True ``T_car_from_head`` per frame.

    Parameters
    ----------
    frames : array-like of int, shape (F,)
    n_frames : int
        Length of the sequence (sets the normalised time).

    Returns
    -------
    T_car_from_head : ndarray, shape (F, 4, 4)
    """
    xyz, ypr = head_motion(_u_of_frames(frames, n_frames))
    R = Rotation.from_euler("ZYX", ypr, degrees=True).as_matrix()
    return transform_from(R, xyz)


def _car_shift_mm(spec, u):
    """Displacement of the camera world relative to the car along car +x (mm), shape (F,)."""
    if spec.onboard:
        return np.zeros_like(np.asarray(u, dtype=float))
    return spec.car_motion_mm * _ramp(u, 0.0, 1.0)


def _look_at_car_mm(spec):
    """Middle of the head origin's path in the camera world (= car at frame 0), mm."""
    u = np.linspace(0.0, 1.0, 1001)
    xyz, _ = head_motion(u)
    xyz[:, 0] -= _car_shift_mm(spec, u)
    return 0.5 * (xyz.min(axis=0) + xyz.max(axis=0))


def _camera_azimuths_rad(spec):
    if spec.n_cameras == 1:
        return np.zeros(1)
    e = math.radians(CAMERA_ELEVATION_DEG)
    ang = math.radians(spec.camera_angle_deg)
    # both axes at elevation e: cos(ang) = cos^2 e cos(dphi) + sin^2 e
    cos_dphi = (math.cos(ang) - math.sin(e) ** 2) / math.cos(e) ** 2
    dphi = math.acos(max(-1.0, min(1.0, cos_dphi)))
    return (np.arange(spec.n_cameras) - (spec.n_cameras - 1) / 2.0) * dphi


def nominal_T_car_from_cam(spec):
    """Camera poses without vibration, with the car at its frame-0 position.

    Returns
    -------
    T_car_from_cam : ndarray, shape (n_cameras, 4, 4)
    """
    L = _look_at_car_mm(spec)
    e = math.radians(CAMERA_ELEVATION_DEG)
    out = []
    for phi in _camera_azimuths_rad(spec):
        z_cam = np.array([math.cos(e) * math.sin(phi), math.cos(e) * math.cos(phi), math.sin(e)])
        down = np.array([0.0, 0.0, 1.0])
        y_cam = down - (down @ z_cam) * z_cam
        y_cam /= np.linalg.norm(y_cam)
        x_cam = np.cross(y_cam, z_cam)
        R = np.column_stack([x_cam, y_cam, z_cam])
        out.append(transform_from(R, L - spec.camera_distance_mm * z_cam))
    return np.stack(out)


def camera_poses_truth(spec, frames):
    """True ``T_car_from_cam`` per camera and frame (vibration and car motion included).

    Parameters
    ----------
    spec : SynthSpec
    frames : array-like of int, shape (F,)

    Returns
    -------
    dict cam_id -> ndarray, shape (F, 4, 4)
    """
    frames = np.asarray(frames)
    t_s = frames / spec.fps
    u = _u_of_frames(frames, spec.n_frames)
    shift = transform_from(np.broadcast_to(np.eye(3), (len(frames), 3, 3)),
                           np.column_stack([_car_shift_mm(spec, u), np.zeros((len(frames), 2))]))
    rng = np.random.default_rng([spec.seed, _RNG_VIBRATION])
    out = {}
    for i, T_nom in enumerate(nominal_T_car_from_cam(spec)):
        phases = rng.uniform(0.0, 2.0 * np.pi, 6)
        arg = 2.0 * np.pi * spec.vibration_hz * t_s[:, None] + phases[None, :]
        rotvec = math.radians(spec.vibration_amp_deg) * np.sin(arg[:, :3])
        trans = spec.vibration_amp_mm * np.sin(arg[:, 3:])
        V = transform_from(Rotation.from_rotvec(rotvec).as_matrix(), trans)
        out[f"cam_{i}"] = shift @ T_nom @ V
    return out


# ----------------------------------------------------------------------------- head surface
def _unit(v):
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _head_radius_mm(dirs):
    """Radius of the head surface along unit directions (N, 3) in ``head``: ellipsoid x bumps."""
    axes = np.asarray(HEAD_SEMI_AXES_MM)
    r = 1.0 / np.sqrt(np.sum((dirs / axes) ** 2, axis=-1))
    factor = np.ones(len(dirs))
    for d, radius_deg, height in HEAD_BUMPS:
        ang = np.arccos(np.clip(dirs @ _unit(d), -1.0, 1.0))
        s = np.clip(ang / math.radians(radius_deg), 0.0, 1.0)
        factor += height * (1.0 - s**2) ** 2  # compact support: exactly 0 beyond radius_deg
    return r * factor


def head_surface_points(dirs):
    """Points on the head surface and their outward normals, in ``head``.

    Only valid away from the nose/chin bumps for the normals (the targets are placed there).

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
    dirs = _unit(dirs)
    pts = dirs * _head_radius_mm(dirs)[:, None]
    normals = _unit(pts / np.asarray(HEAD_SEMI_AXES_MM) ** 2)
    return pts, normals


def head_mesh():
    """The dummy-like head mesh in ``head`` (mm): ellipsoid with nose and chin, 10242 vertices.

    Returns
    -------
    trimesh.Trimesh
    """
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=HEAD_MESH_SUBDIVISIONS)
    dirs = _unit(sphere.vertices)
    verts = dirs * _head_radius_mm(dirs)[:, None]
    return trimesh.Trimesh(verts, sphere.faces, process=False)


def _wheel_axis_car():
    a = math.radians(WHEEL_TILT_DEG)
    return np.array([-math.cos(a), 0.0, -math.sin(a)])  # towards the driver, upwards (z down)


def steering_wheel_mesh():
    """Steering-wheel rim (torus) in ``car`` (mm), in front of the head.

    Returns
    -------
    trimesh.Trimesh
    """
    import trimesh

    z_axis = _wheel_axis_car()
    x_axis = _unit(np.cross([0.0, 1.0, 0.0], z_axis))
    y_axis = np.cross(z_axis, x_axis)
    T = transform_from(np.column_stack([x_axis, y_axis, z_axis]), WHEEL_CENTRE_CAR_MM)
    return trimesh.creation.torus(WHEEL_MAJOR_RADIUS_MM, WHEEL_MINOR_RADIUS_MM,
                                  major_sections=128, minor_sections=32, transform=T)


def _head_target_layout(n, rng):
    """Fibonacci spiral over the cap around head -y; small random twist about the cap axis."""
    k = np.arange(n) + 0.5
    cos_cap = math.cos(math.radians(HEAD_TARGET_CAP_DEG))
    cos_t = 1.0 - (1.0 - cos_cap) * k / n
    sin_t = np.sqrt(1.0 - cos_t**2)
    az = np.pi * (3.0 - math.sqrt(5.0)) * k + rng.uniform(0.0, 2.0 * np.pi)
    # cap axis -y; the two other axes x (forward) and z (down)
    dirs = np.column_stack([sin_t * np.cos(az), -cos_t, sin_t * np.sin(az)])
    return head_surface_points(dirs)


def _car_target_candidates():
    """Candidate car targets on structures (car frame, mm), interleaved across structures."""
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


# ----------------------------------------------------------------------------- visibility
def visibility(pts_car_mm, normals_car, T_car_from_cam, camera, T_car_from_head=None):
    """Project targets and decide which are visible.

    Parameters
    ----------
    pts_car_mm : ndarray, shape (F, N, 3)
        Target positions in ``car`` per frame (mm).
    normals_car : ndarray, shape (F, N, 3)
        Unit outward normals in ``car``.
    T_car_from_cam : ndarray, shape (F, 4, 4)
    camera : Camera
    T_car_from_head : ndarray, shape (F, 4, 4), optional
        When given, targets hidden behind the (inflated) head ellipsoid are not visible.

    Returns
    -------
    uv_px : ndarray, shape (F, N, 2)
        Exact projections (NaN behind the camera).
    visible : ndarray of bool, shape (F, N)
    """
    uv = project_car_points(pts_car_mm, T_car_from_cam, camera.K, camera.dist)
    w, h = camera.image_size
    m = IMAGE_MARGIN_PX
    inside = (uv[..., 0] >= m) & (uv[..., 0] <= w - 1 - m) & (uv[..., 1] >= m) & (uv[..., 1] <= h - 1 - m)
    pts_cam = np.einsum("fji,fnj->fni", T_car_from_cam[:, :3, :3], pts_car_mm - T_car_from_cam[:, None, :3, 3])
    with np.errstate(divide="ignore", invalid="ignore"):
        xy = pts_cam[..., :2] / pts_cam[..., 2:3]
    half = np.array([w, h]) / 2.0 / np.array([camera.K[0, 0], camera.K[1, 1]])
    ideal_ok = (pts_cam[..., 2] > 0) & np.all(np.abs(xy) <= IDEAL_EXTENT_FACTOR * (half + 1.0), axis=-1)
    centre = T_car_from_cam[:, None, :3, 3]
    to_cam = _unit(centre - pts_car_mm)
    facing = np.sum(to_cam * normals_car, axis=-1) > math.cos(math.radians(MAX_VIEW_ANGLE_DEG))
    visible = inside & ideal_ok & facing & np.all(np.isfinite(uv), axis=-1)
    if T_car_from_head is not None:
        visible &= ~_hidden_by_head(pts_car_mm, centre[:, 0, :], T_car_from_head)
    return uv, visible


def _hidden_by_head(pts_car_mm, centre_car_mm, T_car_from_head):
    """True where the segment camera centre -> point crosses the inflated head ellipsoid."""
    T_head_from_car = invert_transform(T_car_from_head)
    R, t = T_head_from_car[:, :3, :3], T_head_from_car[:, :3, 3]
    scale = HEAD_OCCLUSION_INFLATE * np.asarray(HEAD_SEMI_AXES_MM)
    p = (np.einsum("fij,fnj->fni", R, pts_car_mm) + t[:, None]) / scale
    c = (np.einsum("fij,fj->fi", R, centre_car_mm) + t)[:, None, :] / scale
    d = p - c
    # |c + s d|^2 = 1  ->  a s^2 + 2 b s + (|c|^2 - 1) = 0
    a = np.sum(d * d, axis=-1)
    b = np.sum(c * d, axis=-1)
    cc = np.sum(c * c, axis=-1) - 1.0
    disc = b * b - a * cc
    with np.errstate(invalid="ignore"):
        s0 = (-b - np.sqrt(disc)) / a
        s1 = (-b + np.sqrt(disc)) / a
    return (disc > 0) & (s1 > 0) & (s0 < 1)


# ----------------------------------------------------------------------------- generation
def _cameras(spec):
    w, h = (int(v) for v in spec.image_size)
    K = np.array([[spec.focal_px, 0.0, (w - 1) / 2.0 + 4.0],
                  [0.0, spec.focal_px, (h - 1) / 2.0 - 3.0],
                  [0.0, 0.0, 1.0]])
    return tuple(Camera(f"cam_{i}", (w, h), K, np.asarray(spec.dist, dtype=float))
                 for i in range(spec.n_cameras))


def _choose_car_targets(spec, cameras, T_cams, T_car_from_head, rng):
    """Pick the n candidates visible in the most (camera, frame) pairs, structures interleaved."""
    cand = _car_target_candidates() + rng.uniform(-5.0, 5.0, (len(_car_target_candidates()), 3))
    centres = np.stack([T[0, :3, 3] for T in T_cams.values()])
    normals = _unit(centres.mean(axis=0) - cand)
    F = len(T_car_from_head)
    pts = np.broadcast_to(cand, (F,) + cand.shape)
    nrm = np.broadcast_to(normals, (F,) + cand.shape)
    score = np.zeros(len(cand))
    for cam in cameras:
        _, vis = visibility(pts, nrm, T_cams[cam.id], cam, T_car_from_head)
        score += vis.mean(axis=0)
    order = sorted(range(len(cand)), key=lambda i: (-round(score[i], 6), i))
    n = spec.n_car_targets
    # eligible: the candidates scoring at least as well as the n-th best; among them a greedy
    # farthest-point selection in 3-D spreads the targets (better conditioned orientation)
    eligible = [i for i in order if round(score[i], 6) >= round(score[order[n - 1]], 6)]
    sure = [i for i in order[:n] if round(score[i], 6) > round(score[order[n - 1]], 6)]
    keep = sure or [eligible[0]]
    while len(keep) < n:
        rest = [i for i in eligible if i not in keep]
        gap = [np.min(np.linalg.norm(cand[keep] - cand[i], axis=1)) for i in rest]
        keep.append(rest[int(np.argmax(gap))])
    keep = np.sort(keep)
    return cand[keep], normals[keep]


def _rows(frames, cam_id, ids, uv, visible):
    f_idx, n_idx = np.nonzero(visible)
    return (frames[f_idx], np.full(len(f_idx), cam_id, dtype=object),
            np.asarray(ids, dtype=object)[n_idx], uv[f_idx, n_idx])


def _stack_tracks(parts, quality=None):
    if not parts:
        return Tracks(np.zeros(0, np.int64), np.zeros(0, object), np.zeros(0, object),
                      np.zeros((0, 2)), np.zeros(0))
    fr = np.concatenate([p[0] for p in parts]).astype(np.int64)
    cam = np.concatenate([p[1] for p in parts])
    tgt = np.concatenate([p[2] for p in parts])
    uv = np.concatenate([p[3] for p in parts])
    order = np.lexsort((tgt, cam, fr))
    q = np.ones(len(fr)) if quality is None else quality
    return Tracks(fr[order], cam[order], tgt[order], uv[order], q[order])


def generate(spec):
    """Build a synthetic case in memory (deterministic given ``spec.seed``).

    Parameters
    ----------
    spec : SynthSpec

    Returns
    -------
    SynthCase
    """
    n = spec.n_frames
    frames = np.arange(n)
    time_ms = frames * 1000.0 / spec.fps
    cameras = _cameras(spec)
    T_head = head_pose_truth(frames, n)
    T_cams = camera_poses_truth(spec, frames)

    rng_layout = np.random.default_rng([spec.seed, _RNG_LAYOUT])
    head_pts, head_nrm = _head_target_layout(spec.n_head_targets, rng_layout)
    car_pts, car_nrm = _choose_car_targets(spec, cameras, T_cams, T_head, rng_layout)
    car_ids = [f"C{i + 1:02d}" for i in range(len(car_pts))]
    head_ids = [f"H{i + 1:02d}" for i in range(len(head_pts))]

    head_pts_car = np.einsum("fij,nj->fni", T_head[:, :3, :3], head_pts) + T_head[:, None, :3, 3]
    head_nrm_car = np.einsum("fij,nj->fni", T_head[:, :3, :3], head_nrm)
    car_pts_f = np.broadcast_to(car_pts, (n,) + car_pts.shape)
    car_nrm_f = np.broadcast_to(car_nrm, (n,) + car_nrm.shape)

    proj = {}
    for cam in cameras:
        uv_c, vis_c = visibility(car_pts_f, car_nrm_f, T_cams[cam.id], cam, T_head)
        uv_h, vis_h = visibility(head_pts_car, head_nrm_car, T_cams[cam.id], cam)
        proj[cam.id] = (uv_c, vis_c, uv_h, vis_h)

    handover = {}
    if spec.handover:
        handover = _apply_handover(spec, head_ids, proj, head_nrm)

    drawn = None
    if spec.video:
        from mdh_core.synthvideo import covered_targets

        nc = len(car_ids)
        drawn_vis = {c: np.concatenate([p[1], p[3]], axis=1) for c, p in proj.items()}
        drawn = _stack_tracks([_rows(frames, cam.id, car_ids + head_ids,
                                     np.concatenate([proj[cam.id][0], proj[cam.id][2]], axis=1),
                                     drawn_vis[cam.id]) for cam in cameras])
        covered = covered_targets(spec, cameras, T_cams, T_head, car_pts, car_nrm, head_pts, head_nrm, drawn_vis)
        for cam in cameras:
            uv_c, vis_c, uv_h, vis_h = proj[cam.id]
            proj[cam.id] = (uv_c, vis_c & ~covered[cam.id][:, :nc], uv_h, vis_h & ~covered[cam.id][:, nc:])

    parts = []
    for cam in cameras:
        uv_c, vis_c, uv_h, vis_h = proj[cam.id]
        parts.append(_rows(frames, cam.id, car_ids, uv_c, vis_c))
        parts.append(_rows(frames, cam.id, head_ids, uv_h, vis_h))
    truth = _stack_tracks(parts)

    rng_noise = np.random.default_rng([spec.seed, _RNG_NOISE])
    rng_q = np.random.default_rng([spec.seed, _RNG_QUALITY])
    uv_noisy = truth.uv_px + rng_noise.normal(0.0, spec.pixel_noise_px, truth.uv_px.shape)
    quality = rng_q.uniform(0.85, 1.0, len(truth))
    is_out = np.zeros(len(truth), bool)
    if spec.outlier_px > 0:
        is_out, shift = _outlier_rows(spec, truth, car_ids)
        uv_noisy[is_out] += shift
        quality[is_out] = rng_q.uniform(0.7, 0.95, int(is_out.sum()))
    tracks = Tracks(truth.frame, truth.camera, truth.target, uv_noisy, quality)
    outliers = tracks.select(is_out)

    seeds = _seeds(spec, truth)
    return SynthCase(
        spec, cameras, PointSet(tuple(car_ids), car_pts), car_nrm,
        PointSet(tuple(head_ids), head_pts), head_nrm, frames, time_ms, T_head, T_cams,
        truth, tracks, seeds, outliers, handover, drawn,
    )


def _apply_handover(spec, head_ids, proj, head_nrm):
    """Drop the lost target's rows from 60 % on and the new target's rows before 40 %."""
    n = spec.n_frames
    lost_from = int(round(HANDOVER_LOST_FROM * n))
    new_from = int(round(HANDOVER_NEW_FROM * n))
    vis_all = np.stack([p[3] for p in proj.values()])  # (C, F, Nh)
    seen_everywhere = vis_all.all(axis=0)  # (F, Nh)
    ok_start = seen_everywhere[: lost_from].all(axis=0)
    ok_late = seen_everywhere[new_from:].all(axis=0)
    # lost: the most forward target seen throughout [0, lost_from); new: the most rearward
    # other one seen throughout [new_from, end); fall back to any target seen at frame 0.
    forward = head_nrm[:, 0]
    cand_lost = np.flatnonzero(ok_start) if ok_start.any() else np.flatnonzero(seen_everywhere[0])
    if len(cand_lost) == 0:
        cand_lost = np.arange(len(head_ids))
    lost = int(cand_lost[np.argmax(forward[cand_lost])])
    others = [i for i in range(len(head_ids)) if i != lost]
    cand_new = [i for i in others if ok_late[i]] or others
    new = int(min(cand_new, key=lambda i: forward[i]))
    for uv_c, vis_c, uv_h, vis_h in proj.values():
        vis_h[lost_from:, lost] = False
        vis_h[:new_from, new] = False
    return {"lost_target": head_ids[lost], "lost_from_frame": lost_from,
            "new_target": head_ids[new], "new_from_frame": new_from}


def _outlier_rows(spec, truth, car_ids):
    """Rows of one car target in cam_0 in the outlier window, and their displacement (px)."""
    rng = np.random.default_rng([spec.seed, _RNG_OUTLIER])
    cam0 = truth.camera == "cam_0"
    counts = {t: int(np.sum(cam0 & (truth.target == t))) for t in car_ids}
    target = max(car_ids, key=lambda t: (counts[t], -car_ids.index(t)))
    a = int(round(OUTLIER_WINDOW[0] * spec.n_frames))
    b = max(a + 1, int(round(OUTLIER_WINDOW[1] * spec.n_frames)))
    rows = cam0 & (truth.target == target) & (truth.frame >= a) & (truth.frame < b)
    ang = rng.uniform(0.0, 2.0 * np.pi)
    return rows, spec.outlier_px * np.array([math.cos(ang), math.sin(ang)])


def _seeds(spec, truth):
    rng = np.random.default_rng([spec.seed, _RNG_SEEDS])
    keys = {}
    for i in range(len(truth)):  # truth is sorted by frame: the first row of a key is its first frame
        keys.setdefault((truth.camera[i], truth.target[i]), i)
    idx = np.sort(np.fromiter(keys.values(), dtype=np.int64, count=len(keys)))
    r = SEED_OFFSET_MAX_PX * np.sqrt(rng.uniform(0.0, 1.0, len(idx)))  # uniform over the disc
    ang = rng.uniform(0.0, 2.0 * np.pi, len(idx))
    uv = truth.uv_px[idx] + r[:, None] * np.column_stack([np.cos(ang), np.sin(ang)])
    return Tracks(truth.frame[idx], truth.camera[idx], truth.target[idx], uv, np.full(len(idx), np.nan))


# ----------------------------------------------------------------------------- writing
def _toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (tuple, list)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"no TOML form for {type(v).__name__}")


def _case_toml(sc):
    spec = sc.spec
    lines = [
        ("# Synthetic case written by mdh_core.synthcase (numpy-rendered videos)." if spec.video else
         "# Synthetic case written by mdh_core.synthcase (numpy only, no videos)."),
        "# Frames: car x forward, y right, z down (mm); head frame = meshes/head.ply frame.",
        f"fps = {_toml_value(float(spec.fps))}",
        "first_frame_time_ms = 0.0",
        "",
    ]
    for cam in sc.cameras:
        lines += [f"[cameras.{cam.id}]", f'calibration = "calib/{cam.id}.json"']
        if spec.video:
            lines.append(f'video = "video/{cam.id}"')
        lines += ['orientation = "dynamic"', ""]
    lines += ["[car]", 'targets = "targets/car.csv"', "",
              "[bodies.head]", 'targets = "targets/head.csv"', 'mesh = "meshes/head.ply"',
              'method = "auto"', "",
              "[objects.steering_wheel]", 'mesh = "meshes/steering_wheel.stl"', "",
              "[tracking]", 'algorithm = "correlation_advanced"', 'seeds = "seeds.csv"']
    if spec.video:
        from mdh_core.synthvideo import tracking_radius_px

        lines.append(f"target_kind = {_toml_value(spec.target_kind)}")
        for tid, r in sorted(tracking_radius_px(sc).items()):
            lines += ["", f"[tracking.targets.{tid}]", f"target_radius_px = {_toml_value(round(r, 2))}"]
    lines += ["", "# Generator parameters and truth facts (ignored by the loader).", "[synth]"]
    for f in fields(spec):
        if getattr(spec, f.name) is not None:   # TOML has no null: a missing key means None
            lines.append(f"{f.name} = {_toml_value(getattr(spec, f.name))}")
    lines.append("")
    facts = {f"handover_{k}": v for k, v in sc.handover.items()}
    if len(sc.outliers):
        facts.update(outlier_camera=str(sc.outliers.camera[0]), outlier_target=str(sc.outliers.target[0]),
                     outlier_frames=[int(f) for f in sc.outliers.frame])
    if facts:
        lines.append("[synth.truth]")
        lines += [f"{k} = {_toml_value(v)}" for k, v in facts.items()]
        lines.append("")
    return "\n".join(lines)


def make_case(spec, out_dir, truth_distances=True):
    """Generate a synthetic case and write it in the contract formats.

    Parameters
    ----------
    spec : SynthSpec
    out_dir : path-like
        Created if needed; existing files of the same names are replaced.

    Returns
    -------
    case_path : Path
        ``out_dir / "case.toml"``.

    Notes
    -----
    Layout: ``case.toml``, ``calib/cam_<i>.json`` (no pose) and ``calib/cam_<i>_with_pose.json``
    (true frame-0 ``T_car_from_cam``), ``targets/car.csv``, ``targets/head.csv``,
    ``meshes/head.ply``, ``meshes/steering_wheel.stl``, ``tracks.csv`` (noisy, with
    ``quality``), ``seeds.csv``, ``truth/poses.csv``, ``truth/cameras.csv``,
    ``truth/tracks.csv`` (exact), ``truth/outliers.csv`` (mis-tracked rows of ``tracks.csv``),
    with ``spec.video`` ``video/cam_<i>/frame_000000.png ...`` (:mod:`mdh_core.synthvideo`) and,
    unless ``truth_distances`` is False, ``truth/distances.csv`` (mdh's exact distance engine on
    the true poses).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    sc = generate(spec)
    (out / "calib").mkdir(exist_ok=True)
    for cam in sc.cameras:
        save_camera_json(cam, out / "calib" / f"{cam.id}.json")
        posed = Camera(cam.id, cam.image_size, cam.K, cam.dist, sc.T_car_from_cam[cam.id][0])
        save_camera_json(posed, out / "calib" / f"{cam.id}_with_pose.json")
    write_points(out / "targets" / "car.csv", sc.car_targets)
    write_points(out / "targets" / "head.csv", sc.head_targets)
    for name, mesh in (("head.ply", head_mesh()), ("steering_wheel.stl", steering_wheel_mesh())):
        (out / "meshes").mkdir(exist_ok=True)
        with atomic_output_path(out / "meshes" / name) as tmp:
            mesh.export(tmp)
    write_tracks(out / "tracks.csv", sc.tracks)
    write_tracks(out / "seeds.csv", sc.seeds)
    write_poses(out / "truth" / "poses.csv",
                [PoseTrack("head", sc.frames, sc.T_car_from_head, sc.time_ms)])
    write_camera_poses(out / "truth" / "cameras.csv",
                       [PoseTrack(c, sc.frames, T, sc.time_ms) for c, T in sc.T_car_from_cam.items()])
    write_tracks(out / "truth" / "tracks.csv", sc.truth_tracks)
    write_tracks(out / "truth" / "outliers.csv", sc.outliers)
    if spec.video:
        from mdh_core.synthvideo import write_videos

        write_videos(sc, out)
    if truth_distances:
        from mdh_core.distance.engine import compute_distances
        from mdh_core.io.tables import write_distances
        rows = compute_distances(head_mesh(), {"steering_wheel": steering_wheel_mesh()}, sc.frames,
                                 sc.T_car_from_head, mode="exact", time_ms=sc.time_ms, body_name="head")
        write_distances(out / "truth" / "distances.csv", rows)
    case_path = out / "case.toml"
    with atomic_write(case_path) as f:
        f.write(_case_toml(sc))
    return case_path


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
