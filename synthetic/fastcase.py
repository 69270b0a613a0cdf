"""Numpy fast path: complete analysis cases (contract formats) with exact ground truth.

No Blender: the generator writes what the tracker would have produced (``tracks.csv``, noisy),
the exact projections (``truth/tracks.csv``) and the true poses, so that the pose solvers,
``mdh solve`` benchmarks and ``make demo`` have a known answer; with ``video = True`` it also
renders the videos in numpy (:mod:`synthetic.fastvideo`). The world (frames, head, head
trajectory, camera layout and motion, car-target candidates, seeds, random streams) is
:mod:`synthetic.world`'s, shared with the Blender path.

The scene of a :class:`SynthSpec`
---------------------------------
Car reference targets: ``n_car_targets`` of :func:`synthetic.world.car_target_candidates`
(jittered by up to 5 mm), those visible in the most (camera, frame) pairs, spread by
:func:`synthetic.world.pick_spread_targets`. Each car target's surface normal points at the mean
of the frame-0 camera centres, so with moderate camera spreads a car target is visible whenever
it is in the image and not hidden behind the head (segment camera -> target against the head
ellipsoid inflated by ``HEAD_OCCLUSION_INFLATE``).
Head targets lie exactly on the head ellipsoid, on the driver-side (-y) flank facing the
cameras, spread by a Fibonacci spiral over a cap of ``HEAD_TARGET_CAP_DEG`` around -y.
Cameras ``cam_<i>``: :func:`synthetic.world.layout_T_car_from_cam` with ``camera_angle_deg``,
``CAMERA_ELEVATION_DEG`` and ``camera_distance_mm`` from the middle of the head's path. One
camera: azimuth 0 (perpendicular side view), car and head in one image (6DoF).
The head moves along :func:`synthetic.world.head_motion` (:func:`head_pose_truth`); the cameras
vibrate (:func:`synthetic.world.camera_motion`): ``onboard`` cameras are fixed to the car;
off-board, the car (sled) moves by ``-car_motion_mm * ramp(u, 0, 1)`` along car x in the world
(world = car at frame 0).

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
``make_case`` also renders every camera's frames with :mod:`synthetic.fastvideo` (numpy, fast;
no Blender) into ``video/cam_<i>/frame_000000.png ...``, adds ``video = "video/cam_<i>"`` per camera
and the tracker options ``target_kind`` and per-target ``target_radius_px`` to ``case.toml``, so
the case serves ``mdh track`` and ``mdh run``. In this mode a target is drawn when the rule above
calls it visible, but it has truth rows only where it is whole in the frame: a target whose
white carrier is cut by the image border or (partly) covered by the drawn head, a nearer
target or the optional airbag-like occluder (``occluder = True``) has no row in
``truth/tracks.csv``, ``tracks.csv`` or ``seeds.csv`` (see :mod:`synthetic.fastvideo`).
Without ``video`` a case has no ``video`` entries: it serves ``mdh solve`` and ``mdh distance``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from mdh_core.errors import MdhInputError
from mdh_core.geometry.camera import Camera, project_car_points
from mdh_core.geometry.transforms import invert_transform
from mdh_core.io.tables import PointSet, Tracks, write_points, write_tracks

from synthetic import fastvideo
from synthetic.casefile import (
    case_toml,
    write_calibrations,
    write_case_toml,
    write_distance_truth,
    write_meshes,
    write_motion_truth,
)
from synthetic.meshes import simple_head_mesh, steering_wheel_rim_mesh
from synthetic.world import (
    CAMERA_ELEVATION_DEG,
    HEAD_OCCLUSION_INFLATE,
    HEAD_SEMI_AXES_MM,
    RNG_FAST_LAYOUT,
    RNG_NOISE,
    RNG_OUTLIER,
    RNG_QUALITY,
    SEED_OFFSET_MAX_PX,
    camera_motion,
    car_target_candidates,
    head_motion,
    head_pose_truth,
    head_surface_points,
    layout_T_car_from_cam,
    normalised_time,
    pick_spread_targets,
    ramp,
    seeds_from_truth,
    segment_crosses_unit_sphere,
    unit,
    vibration_phases,
    within_ideal_extent,
)

__all__ = [
    "SynthSpec",
    "SynthCase",
    "generate",
    "make_case",
    "camera_poses_truth",
    "nominal_T_car_from_cam",
    "occluder_truth",
    "visibility",
]

# --- named tolerances and tuning constants, with their units ---------------------------------
#: A target is visible only this far inside the image border (px).
IMAGE_MARGIN_PX = 10.0
#: A target is visible when its normal is within this of the direction to the camera (deg).
MAX_VIEW_ANGLE_DEG = 75.0
#: Head targets are spread over a cap of this half-angle around the head's -y direction (deg).
HEAD_TARGET_CAP_DEG = 50.0

HANDOVER_LOST_FROM = 0.6
HANDOVER_NEW_FROM = 0.4
OUTLIER_WINDOW = (0.25, 0.35)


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
    static_cameras : tuple of int
        Indices of the cameras that do not vibrate (fixed in ``car``: needs ``onboard`` or
        ``car_motion_mm = 0``); ``case.toml`` gives them ``orientation = "static"`` (with
        ``calib/cam_<i>.json``, without pose: the solver fits their ``T_car_from_cam``).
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
        Render the videos too (:mod:`synthetic.fastvideo`); the parameters below apply only then.
    target_kind : {"quadrant", "dot"}
    target_radius_mm : float
        Radius of the printed pattern (mm); the white carrier disc is twice that.
    bit_depth : {8, 16}
        8-bit PNG, or 16-bit PNG holding 12-bit values (0..4095); with a RAW ``video_format``,
        8-bit or 12-bit packed samples.
    video_format : {"png", "cine", "mraw"}
        How the frames are written (:func:`synthetic.fastvideo.write_videos`): a folder of PNG
        files per camera, a Phantom ``video/cam_<i>.cine`` or a Photron ``video/cam_<i>.mraw`` +
        ``.cihx`` (:mod:`synthetic.rawfile`; header frame rate ``fps``, frame 0 = trigger image).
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
    static_cameras: tuple = ()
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
    video_format: str = "png"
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
        if not all(isinstance(i, (int, np.integer)) and 0 <= i < self.n_cameras for i in self.static_cameras):
            bad("static_cameras", f"camera indices in 0..{self.n_cameras - 1} are needed")
        if self.static_cameras and not self.onboard and self.car_motion_mm != 0:
            bad("static_cameras", "static cameras need onboard cameras or car_motion_mm = 0 (fixed in car)")
        if self.onboard and self.car_motion_mm != 0:
            bad("car_motion_mm", "must be 0 for onboard cameras (they move with the car)")
        if self.n_car_targets < 4 or self.n_car_targets > len(car_target_candidates()):
            bad("n_car_targets", f"must be between 4 and {len(car_target_candidates())}")
        if self.n_head_targets < (5 if self.handover else 4):
            bad("n_head_targets", "at least 4 (5 with handover) are needed")
        if self.target_kind not in ("quadrant", "dot"):
            bad("target_kind", 'use "quadrant" or "dot"')
        if self.bit_depth not in (8, 16):
            bad("bit_depth", "8 or 16 (16-bit PNG holding 12-bit values)")
        if self.video_format not in fastvideo.VIDEO_FORMATS:
            bad("video_format", f"one of {', '.join(fastvideo.VIDEO_FORMATS)}")
        if self.video_format != "png" and not float(self.fps).is_integer():
            bad("fps", "a whole number of frames/s is needed for RAW video (the CINE header stores an integer rate)")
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
    occluder : tuple, optional
        ``(centre_car_mm (3,), radius_mm (F,))`` of the airbag-like occluder
        (:func:`occluder_truth`) when ``spec.occluder``, else None.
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
    occluder: tuple | None = None


# ----------------------------------------------------------------------------- cameras
def _car_shift_mm(spec, u):
    """Displacement of the camera world relative to the car along car +x (mm), shape (F,)."""
    if spec.onboard:
        return np.zeros_like(np.asarray(u, dtype=float))
    return spec.car_motion_mm * ramp(u, 0.0, 1.0)


def _look_at_car_mm(spec):
    """Middle of the head origin's path in the camera world (= car at frame 0), mm."""
    u = np.linspace(0.0, 1.0, 1001)
    xyz, _ = head_motion(u)
    xyz[:, 0] -= _car_shift_mm(spec, u)
    return 0.5 * (xyz.min(axis=0) + xyz.max(axis=0))


def nominal_T_car_from_cam(spec):
    """Camera poses without vibration, with the car at its frame-0 position.

    Returns
    -------
    T_car_from_cam : ndarray, shape (n_cameras, 4, 4)
    """
    return layout_T_car_from_cam(spec.n_cameras, spec.camera_angle_deg, CAMERA_ELEVATION_DEG,
                                 spec.camera_distance_mm, _look_at_car_mm(spec))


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
    shift = _car_shift_mm(spec, normalised_time(frames, spec.n_frames))
    phases = vibration_phases(spec.seed, spec.n_cameras)
    still = set(spec.static_cameras)
    return {f"cam_{i}": camera_motion(T_nom, t_s, phases[i], 0.0 if i in still else spec.vibration_amp_deg,
                                      0.0 if i in still else spec.vibration_amp_mm, spec.vibration_hz, shift)
            for i, T_nom in enumerate(nominal_T_car_from_cam(spec))}


def occluder_truth(spec, frames):
    """The airbag-like occluder of a spec: :func:`synthetic.fastvideo.occluder_sphere` between
    ``cam_0``'s nominal centre and the head origin at the middle of its window.

    Returns
    -------
    centre_car_mm : ndarray, shape (3,)
    radius_mm : ndarray, shape (F,)
        0 outside ``fastvideo.OCCLUDER_WINDOW``.
    """
    n = spec.n_frames
    mid = 0.5 * (fastvideo.OCCLUDER_WINDOW[0] + fastvideo.OCCLUDER_WINDOW[1]) * (n - 1)
    head_mid = head_pose_truth(np.array([mid]), n)[0, :3, 3]
    return fastvideo.occluder_sphere(spec, frames, nominal_T_car_from_cam(spec)[0], head_mid)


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
    ideal_ok = (pts_cam[..., 2] > 0) & within_ideal_extent(xy, camera)
    centre = T_car_from_cam[:, None, :3, 3]
    to_cam = unit(centre - pts_car_mm)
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
    return segment_crosses_unit_sphere(c, p - c)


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
    cand = car_target_candidates() + rng.uniform(-5.0, 5.0, (len(car_target_candidates()), 3))
    centres = np.stack([T[0, :3, 3] for T in T_cams.values()])
    normals = unit(centres.mean(axis=0) - cand)
    F = len(T_car_from_head)
    pts = np.broadcast_to(cand, (F,) + cand.shape)
    nrm = np.broadcast_to(normals, (F,) + cand.shape)
    score = np.zeros(len(cand))
    for cam in cameras:
        _, vis = visibility(pts, nrm, T_cams[cam.id], cam, T_car_from_head)
        score += vis.mean(axis=0)
    keep = pick_spread_targets(cand, score, spec.n_car_targets)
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

    rng_layout = np.random.default_rng([spec.seed, RNG_FAST_LAYOUT])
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
    occluder = occluder_truth(spec, frames) if spec.occluder else None
    if spec.video:
        nc = len(car_ids)
        drawn_vis = {c: np.concatenate([p[1], p[3]], axis=1) for c, p in proj.items()}
        drawn = _stack_tracks([_rows(frames, cam.id, car_ids + head_ids,
                                     np.concatenate([proj[cam.id][0], proj[cam.id][2]], axis=1),
                                     drawn_vis[cam.id]) for cam in cameras])
        covered = fastvideo.covered_targets(spec, cameras, T_cams, T_head, car_pts, car_nrm, head_pts, head_nrm,
                                            drawn_vis, occluder)
        for cam in cameras:
            uv_c, vis_c, uv_h, vis_h = proj[cam.id]
            proj[cam.id] = (uv_c, vis_c & ~covered[cam.id][:, :nc], uv_h, vis_h & ~covered[cam.id][:, nc:])

    parts = []
    for cam in cameras:
        uv_c, vis_c, uv_h, vis_h = proj[cam.id]
        parts.append(_rows(frames, cam.id, car_ids, uv_c, vis_c))
        parts.append(_rows(frames, cam.id, head_ids, uv_h, vis_h))
    truth = _stack_tracks(parts)

    rng_noise = np.random.default_rng([spec.seed, RNG_NOISE])
    rng_q = np.random.default_rng([spec.seed, RNG_QUALITY])
    uv_noisy = truth.uv_px + rng_noise.normal(0.0, spec.pixel_noise_px, truth.uv_px.shape)
    quality = rng_q.uniform(0.85, 1.0, len(truth))
    is_out = np.zeros(len(truth), bool)
    if spec.outlier_px > 0:
        is_out, shift = _outlier_rows(spec, truth, car_ids)
        uv_noisy[is_out] += shift
        quality[is_out] = rng_q.uniform(0.7, 0.95, int(is_out.sum()))
    tracks = Tracks(truth.frame, truth.camera, truth.target, uv_noisy, quality)
    outliers = tracks.select(is_out)

    seeds = seeds_from_truth(truth, SEED_OFFSET_MAX_PX, spec.seed)
    return SynthCase(
        spec, cameras, PointSet(tuple(car_ids), car_pts), car_nrm,
        PointSet(tuple(head_ids), head_pts), head_nrm, frames, time_ms, T_head, T_cams,
        truth, tracks, seeds, outliers, handover, drawn, occluder,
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
    rng = np.random.default_rng([spec.seed, RNG_OUTLIER])
    cam0 = truth.camera == "cam_0"
    counts = {t: int(np.sum(cam0 & (truth.target == t))) for t in car_ids}
    target = max(car_ids, key=lambda t: (counts[t], -car_ids.index(t)))
    a = int(round(OUTLIER_WINDOW[0] * spec.n_frames))
    b = max(a + 1, int(round(OUTLIER_WINDOW[1] * spec.n_frames)))
    rows = cam0 & (truth.target == target) & (truth.frame >= a) & (truth.frame < b)
    ang = rng.uniform(0.0, 2.0 * np.pi)
    return rows, spec.outlier_px * np.array([math.cos(ang), math.sin(ang)])




# ----------------------------------------------------------------------------- writing
def _case_toml(sc):
    spec = sc.spec
    tracking, per_target = {}, {}
    if spec.video:
        tracking["target_kind"] = spec.target_kind
        per_target = {tid: {"target_radius_px": round(r, 2)}
                      for tid, r in sorted(fastvideo.tracking_radius_px(sc).items())}
    facts = {f"handover_{k}": v for k, v in sc.handover.items()}
    if len(sc.outliers):
        facts.update(outlier_camera=str(sc.outliers.camera[0]), outlier_target=str(sc.outliers.target[0]),
                     outlier_frames=[int(f) for f in sc.outliers.frame])
    # TOML has no null: a missing key means None
    params = {f.name: getattr(spec, f.name) for f in fields(spec) if getattr(spec, f.name) is not None}
    comment = ("# Synthetic case written by synthetic.fastcase (numpy-rendered videos)." if spec.video else
               "# Synthetic case written by synthetic.fastcase (numpy only, no videos).")
    return case_toml([comment, "# Frames: car x forward, y right, z down (mm); head frame = meshes/head.ply frame."],
                     spec.fps, [c.id for c in sc.cameras], spec.video, ["head"], ["steering_wheel"], tracking,
                     per_target, "# Generator parameters and truth facts (ignored by the loader).",
                     {"synth": params, "synth.truth": facts},
                     static_ids=[f"cam_{i}" for i in spec.static_cameras],
                     video_suffix=fastvideo.VIDEO_SUFFIXES[spec.video_format])


def make_case(spec, out_dir, truth_distances=True):
    """Generate a synthetic case and write it in the contract formats.

    Parameters
    ----------
    spec : SynthSpec
    out_dir : path-like
        Created if needed; existing files of the same names are replaced.
    truth_distances : bool
        Write ``truth/distances.csv`` (mdh's exact distance engine on the true poses).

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
    with ``spec.video`` ``video/cam_<i>/frame_000000.png ...`` or ``video/cam_<i>.cine`` /
    ``.mraw`` + ``.cihx`` (``spec.video_format``, :mod:`synthetic.fastvideo`) and,
    unless ``truth_distances`` is False, ``truth/distances.csv``.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    sc = generate(spec)
    write_calibrations(out, sc.cameras, sc.T_car_from_cam)
    write_points(out / "targets" / "car.csv", sc.car_targets)
    write_points(out / "targets" / "head.csv", sc.head_targets)
    head, wheel = simple_head_mesh(), steering_wheel_rim_mesh()
    write_meshes(out, {"head": head}, {"steering_wheel": wheel})
    write_tracks(out / "tracks.csv", sc.tracks)
    write_tracks(out / "seeds.csv", sc.seeds)
    write_motion_truth(out, sc.frames, sc.time_ms, {"head": sc.T_car_from_head}, sc.T_car_from_cam)
    write_tracks(out / "truth" / "tracks.csv", sc.truth_tracks)
    write_tracks(out / "truth" / "outliers.csv", sc.outliers)
    if spec.video:
        fastvideo.write_videos(sc, out)
    if truth_distances:
        write_distance_truth(out / "truth" / "distances.csv", {"head": head}, {"head": sc.T_car_from_head},
                             {"steering_wheel": wheel}, sc.frames, sc.time_ms)
    return write_case_toml(out, _case_toml(sc))
