"""Scenario files (TOML) for synthetic crash footage: parsing and validation (no bpy).

The format is documented in ``docs/synthetic.md``; shipped examples are in
``synthetic/scenarios/``. Every error is an :class:`mdh_core.errors.MdhInputError` whose one-line
message names the file and the key.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mdh_core.errors import MdhInputError
from mdh_core.track.targets import KINDS

from synthetic.airbag import AirbagGeometry
from synthetic.world import CAMERA_ELEVATION_DEG, SEED_OFFSET_MAX_PX

__all__ = [
    "Scenario", "RenderSpec", "CameraSpec", "TargetSpec", "BodySpec", "ObjectSpec", "OccluderSpec",
    "LightingSpec", "DummySpec", "AirbagSpec", "load_scenario", "RAW_FORMATS", "FORMATS", "parse_scenario", "SCENARIO_DIR", "BUILTIN_BODY_MESHES",
    "BUILTIN_OBJECT_MESHES", "TRAJECTORIES", "LAYOUTS",
]

SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"
ENGINES = ("CYCLES", "BLENDER_WORKBENCH")
BIT_DEPTHS = (8, 12, 16)
FORMATS = ("png", "tiff", "cine", "mraw")
#: Formats written as one high-speed-camera RAW file per camera (:mod:`synthetic.rawfile`).
RAW_FORMATS = ("cine", "mraw")
#: Bit depths the RAW writers store (12: packed; 8: one byte per sample).
RAW_BIT_DEPTHS = (8, 12)
MOUNTS = ("offboard", "onboard")
TRAJECTORIES = ("lunge", "static", "keyframes")
LAYOUTS = ("head_side", "head_back", "grid", "line")
BUILTIN_BODY_MESHES = ("head", "dummy_head", "plate", "wand")
BUILTIN_OBJECT_MESHES = ("steering_wheel", "dashboard", "b_pillar", "plate", "dash_panel", "a_pillar", "roof_rail",
                         "door_trim", "far_door_trim", "centre_console", "seat")


@dataclass(frozen=True)
class RenderSpec:
    """How images are rendered and turned into sensor data (see docs/synthetic.md)."""

    engine: str = "CYCLES"
    samples: int = 8
    supersample: int = 1
    margin_px: int = 6
    motion_blur_shutter: float = 0.0
    bit_depth: int = 8
    format: str = "png"
    read_noise_dn: float = 0.6
    photon_e_per_dn: float = 0.0
    white_level: float = 0.8
    threads: int = 0
    pixel_filter_px: float = 1.5
    exposure_us: float = 0.0                # > 0: motion_blur_shutter = exposure_us * 1e-6 * fps, sub-frame keys
    black_level_dn: float = 0.0


@dataclass(frozen=True)
class LightingSpec:
    """Crash-lab lighting: a hard key light (sun, from the cameras' side), an optional second sun
    (off by default: two lights add light-selection noise), and an ambient fill (``ambient`` is
    the fraction of a white surface's radiance that comes from it; rendered as emission)."""

    key_from_car: tuple = (0.0, -1.0, -0.5)
    fill_from_car: tuple = (0.6, -1.0, -0.2)
    key_strength: float = 1.0
    fill_strength: float = 0.0
    ambient: float = 0.3
    flicker_hz: float = 100.0               # HMI ripple: twice the mains frequency
    flicker_depth: float = 0.0              # amplitude, fraction of the mean (0 = steady light)
    flicker_phase_deg: float = 0.0
    target_specular: float = 0.0            # glossy share of the targets' reflection (0 = matte)
    target_roughness: float = 0.3           # GGX roughness of that gloss


@dataclass(frozen=True)
class CameraSpec:
    """One camera: OpenCV intrinsics, frame-0 pose in the car, mount and vibration."""

    id: str
    image_size: tuple
    K: np.ndarray
    dist: tuple
    mount: str = "offboard"
    T_car_from_cam: np.ndarray | None = None   # None: from the layout
    layout_index: int = 0
    vibration_amp_deg: float = 0.0
    vibration_amp_mm: float = 0.0
    vibration_hz: float = 35.0
    vignetting: float = 0.0                 # light lost at the farthest image corner (fraction)
    hot_spot: float = 0.0                   # peak extra gain of the lamps' hot spot
    hot_spot_offset: tuple = (0.0, 0.0)     # in image half-sizes from the centre
    hot_spot_radius: float = 0.5            # Gaussian sigma in image half-diagonals
    video_start_frame: int = 0              # scenario frame shown by the video's frame 0 (started later)
    format: str = ""                        # "" = render.format; else this camera's video format


@dataclass(frozen=True)
class TargetSpec:
    """Targets of the car or of a body."""

    n: int = 8
    kind: str = "quadrant"
    diameter_mm: float = 20.0
    layout: str = "head_side"
    spacing_mm: float = 40.0
    rows: int = 0
    cols: int = 0
    measurement_noise_mm: float = 0.0


@dataclass(frozen=True)
class BodySpec:
    """A moving rigid body (head, wand, panel): mesh in its own frame, targets, trajectory."""

    name: str
    mesh: str = "head"                      # builtin name or a file path (resolved)
    mesh_params: dict = field(default_factory=dict)
    trajectory: str = "lunge"
    pose: tuple = (0.0, 0.0, -700.0, 0.0, 0.0, 0.0)   # x y z mm, yaw pitch roll deg
    keyframes: tuple = ()                   # ((frame, x, y, z, yaw, pitch, roll), ...)
    lunge_scale: float = 1.0
    targets: TargetSpec = field(default_factory=TargetSpec)
    colour: float = 0.55


@dataclass(frozen=True)
class ObjectSpec:
    """A static car part (mesh in the car frame)."""

    name: str
    mesh: str
    mesh_params: dict = field(default_factory=dict)
    colour: float = 0.35
    distance: bool = True


@dataclass(frozen=True)
class OccluderSpec:
    """An airbag-like ellipsoid that deploys (grows) and hides part of the scene."""

    centre_car_mm: tuple = (330.0, -470.0, -700.0)
    semi_axes_mm: tuple = (190.0, 45.0, 170.0)
    deploy_from: float = 0.35
    deploy_full: float = 0.5
    colour: float = 0.85


@dataclass(frozen=True)
class DummySpec:
    """Render-only neck and torso of a crash dummy following body ``body`` (they also hide targets)."""

    body: str = "head"
    colour: float = 0.3


@dataclass(frozen=True)
class AirbagSpec:
    """A driver airbag deploying from the steering-wheel hub (:mod:`synthetic.airbag`; its defaults)."""

    start_ms: float = AirbagGeometry.start_ms
    inflate_ms: float = AirbagGeometry.inflate_ms
    radius_mm: float = AirbagGeometry.radius_mm
    depth_mm: float = AirbagGeometry.depth_mm
    vent: float = AirbagGeometry.vent
    body: str = "head"          # the body that dents it ("" = none)
    colour: float = 0.8


@dataclass(frozen=True)
class Scenario:
    """A parsed scenario file.

    Attributes
    ----------
    name, description : str
    path : Path or None
    seed : int
    n_frames : int
    fps : float
    render : RenderSpec
    lighting : LightingSpec
    cameras : tuple of CameraSpec
    layout : dict
        ``angle_deg``, ``distance_mm``, ``elevation_deg``: placement of cameras without a pose.
    car_motion_mm : float
        Off-board cameras: sled travel along car -x over the sequence (mm).
    car_targets : TargetSpec
    bodies : tuple of BodySpec
    objects : tuple of ObjectSpec
    occluder : OccluderSpec or None
    seed_offset_max_px : float
    """

    name: str
    description: str
    path: Path | None
    seed: int
    n_frames: int
    fps: float
    render: RenderSpec
    lighting: LightingSpec
    cameras: tuple
    layout: dict
    car_motion_mm: float
    car_targets: TargetSpec
    bodies: tuple
    objects: tuple
    occluder: OccluderSpec | None
    seed_offset_max_px: float = SEED_OFFSET_MAX_PX
    dummy: DummySpec | None = None
    airbag: AirbagSpec | None = None
    trigger_frame: int = 0                  # scenario frame of the trigger image (time 0 of the case)

    def camera_format(self, cam_id):
        """Video format of one camera: its own ``format``, else ``render.format``."""
        c = next(c for c in self.cameras if c.id == cam_id)
        return c.format or self.render.format

    @property
    def first_frame_time_ms(self):
        """Time of scenario frame 0 relative to the trigger (ms): ``-trigger_frame * 1000 / fps``."""
        return -self.trigger_frame * 1000.0 / self.fps


# ----------------------------------------------------------------------------- helpers
class _Reader:
    """Typed access to a TOML table with one-line errors naming file and key."""

    def __init__(self, where, table, prefix=""):
        self.where, self.table, self.prefix = where, table, prefix
        self.used = set()

    def _bad(self, key, why):
        raise MdhInputError(f"{self.where}: {self.prefix}{key} = {self.table.get(key)!r}: {why}")

    def get(self, key, default):
        self.used.add(key)
        return self.table.get(key, default)

    def number(self, key, default, lo=None, hi=None, positive=False, integer=False):
        v = self.get(key, default)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            self._bad(key, "a number is needed")
        if integer and v != int(v):
            self._bad(key, "an integer is needed")
        if positive and not v > 0:
            self._bad(key, "must be > 0")
        if lo is not None and v < lo:
            self._bad(key, f"must be >= {lo}")
        if hi is not None and v > hi:
            self._bad(key, f"must be <= {hi}")
        return int(v) if integer else float(v)

    def choice(self, key, default, options):
        v = self.get(key, default)
        if v not in options:
            self._bad(key, f"use one of {', '.join(map(str, options))}")
        return v

    def vector(self, key, default, n=None):
        v = self.get(key, default)
        if v is None:
            return None
        try:
            arr = np.asarray(v, dtype=float)
        except (TypeError, ValueError):
            self._bad(key, "a list of numbers is needed")
        if not np.all(np.isfinite(arr)) or (n is not None and arr.shape != (n,)):
            self._bad(key, f"a list of {n} finite numbers is needed" if n else "finite numbers are needed")
        return tuple(float(x) for x in arr)

    def table_of(self, key):
        v = self.get(key, {})
        if not isinstance(v, dict):
            self._bad(key, "a table is needed")
        return v

    def string(self, key, default):
        v = self.get(key, default)
        if not isinstance(v, str) or not v:
            self._bad(key, "a non-empty string is needed")
        return v

    def check_unknown(self):
        extra = sorted(set(self.table) - self.used)
        if extra:
            raise MdhInputError(f"{self.where}: unknown key {self.prefix}{extra[0]} (misspelt?)")


def full_scale(bit_depth):
    """Largest digital number of a bit depth (DN)."""
    return float(2**bit_depth - 1)


def _look_at(position, target, up_car):
    """OpenCV camera pose from a position, a look-at point and an image-up direction (car)."""
    z = np.asarray(target, float) - np.asarray(position, float)
    z /= np.linalg.norm(z)
    down = -np.asarray(up_car, float)
    y = down - (down @ z) * z
    if np.linalg.norm(y) < 1e-9:
        raise MdhInputError("camera look-at: the 'up' direction is parallel to the viewing direction")
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, y, z])
    T[:3, 3] = position
    return T


def _camera(where, cam_id, raw, index, defaults):
    r = _Reader(where, raw, f"cameras.{cam_id}.")
    size = r.vector("image_size", defaults.get("image_size", (512, 512)), 2)
    if any(s != int(s) or s < 32 for s in size):
        r._bad("image_size", "two integers >= 32 are needed")
    w, h = int(size[0]), int(size[1])
    if "K" in raw:
        K = np.asarray(r.get("K", None), dtype=float)
        if K.shape != (3, 3) or not np.all(np.isfinite(K)):
            r._bad("K", "a 3x3 matrix is needed")
    else:
        f = r.number("focal_px", defaults.get("focal_px", 700.0), positive=True)
        fy = r.number("focal_y_px", f, positive=True)
        off = r.vector("principal_offset_px", defaults.get("principal_offset_px", (4.0, -3.0)), 2)
        K = np.array([[f, 0.0, (w - 1) / 2.0 + off[0]], [0.0, fy, (h - 1) / 2.0 + off[1]], [0.0, 0.0, 1.0]])
    dist = r.vector("dist", defaults.get("dist", (0.0, 0.0, 0.0, 0.0, 0.0)))
    if len(dist) not in (4, 5, 8, 12, 14):
        r._bad("dist", "4, 5, 8, 12 or 14 OpenCV coefficients are needed")
    mount = r.choice("mount", defaults.get("mount", "offboard"), MOUNTS)
    T = None
    if "T_car_from_cam" in raw:
        T = np.asarray(r.get("T_car_from_cam", None), dtype=float)
        if T.shape != (4, 4):
            r._bad("T_car_from_cam", "a 4x4 matrix is needed")
    elif "position_mm" in raw:
        pos = r.vector("position_mm", None, 3)
        look = r.vector("look_at_mm", None, 3)
        if look is None:
            r._bad("look_at_mm", "needed with position_mm")
        up = r.vector("up_car", (0.0, 0.0, -1.0), 3)
        T = _look_at(pos, look, up)
    vib = {k: r.number(k, defaults.get(k, d), lo=0.0) for k, d in
           (("vibration_amp_deg", 0.0), ("vibration_amp_mm", 0.0), ("vibration_hz", 35.0))}
    light = {"vignetting": r.number("vignetting", defaults.get("vignetting", 0.0), lo=0.0, hi=0.95),
             "hot_spot": r.number("hot_spot", defaults.get("hot_spot", 0.0), lo=0.0, hi=4.0),
             "hot_spot_offset": r.vector("hot_spot_offset", defaults.get("hot_spot_offset", (0.0, 0.0)), 2),
             "hot_spot_radius": r.number("hot_spot_radius", defaults.get("hot_spot_radius", 0.5), positive=True)}
    timing = {"video_start_frame": r.number("video_start_frame", defaults.get("video_start_frame", 0), lo=0,
                                            integer=True),
              "format": r.choice("format", defaults.get("format", ""), ("",) + FORMATS)}
    r.check_unknown()
    return CameraSpec(cam_id, (w, h), K, dist, mount, T, index, **vib, **light, **timing)


def _targets(where, raw, prefix, default_layout, default_n):
    r = _Reader(where, raw, prefix)
    spec = TargetSpec(
        n=r.number("n", default_n, lo=1, integer=True),
        kind=r.choice("kind", "quadrant", KINDS),
        diameter_mm=r.number("diameter_mm", 20.0, positive=True),
        layout=r.choice("layout", default_layout, LAYOUTS + ("car",)),
        spacing_mm=r.number("spacing_mm", 40.0, positive=True),
        rows=r.number("rows", 0, lo=0, integer=True),
        cols=r.number("cols", 0, lo=0, integer=True),
        measurement_noise_mm=r.number("measurement_noise_mm", 0.0, lo=0.0),
    )
    r.check_unknown()
    return spec


def _mesh_ref(where, r, key, default, builtins, base):
    v = r.get(key, default)
    params = {}
    if isinstance(v, dict):
        params = {k: x for k, x in v.items() if k != "builtin" and k != "file"}
        v = v.get("builtin") or v.get("file")
        if v is None:
            r._bad(key, "a table needs 'builtin' or 'file'")
    if not isinstance(v, str) or not v:
        r._bad(key, "a builtin mesh name or a file path is needed")
    if v in builtins:
        return v, params
    p = (base / v).resolve() if base is not None else Path(v).resolve()
    if not p.is_file():
        r._bad(key, f"neither a builtin ({', '.join(builtins)}) nor an existing file ({p})")
    return str(p), params


def _body(where, name, raw, base):
    r = _Reader(where, raw, f"bodies.{name}.")
    default_mesh = "head" if name == "head" else name if name in BUILTIN_BODY_MESHES else "head"
    mesh, params = _mesh_ref(where, r, "mesh", default_mesh, BUILTIN_BODY_MESHES, base)
    traj = r.choice("trajectory", "lunge", TRAJECTORIES)
    pose = r.vector("pose", (0.0, 0.0, -700.0, 0.0, 0.0, 0.0), 6)
    keys = r.get("keyframes", [])
    try:
        keyframes = tuple(tuple(float(x) for x in k) for k in keys)
    except (TypeError, ValueError):
        r._bad("keyframes", "a list of [frame, x, y, z, yaw, pitch, roll] is needed")
    if any(len(k) != 7 for k in keyframes):
        r._bad("keyframes", "each keyframe is [frame, x_mm, y_mm, z_mm, yaw_deg, pitch_deg, roll_deg]")
    if traj == "keyframes":
        frames = [k[0] for k in keyframes]
        if len(keyframes) < 2 or any(b <= a for a, b in zip(frames, frames[1:])):
            r._bad("keyframes", "at least two keyframes with increasing frame numbers are needed")
    default_layout = {"head": "head_side", "dummy_head": "head_side", "plate": "grid",
                      "wand": "line"}.get(mesh, "head_side")
    targets = _targets(where, r.table_of("targets"), f"bodies.{name}.targets.", default_layout, 8)
    spec = BodySpec(name, mesh, params, traj, pose, keyframes,
                    r.number("lunge_scale", 1.0, lo=0.0), targets, r.number("colour", 0.55, lo=0.0, hi=1.0))
    r.check_unknown()
    return spec


def _check_video_timing(where, cameras, render, n_frames, fps):
    """Every camera's ``video_start_frame`` leaves it >= 2 frames and one camera starts at 0;
    RAW formats get a bit depth, frame rate and image size their headers can hold."""
    for c in cameras:
        if c.video_start_frame > 0 and c.video_start_frame > n_frames - 2:
            raise MdhInputError(f"{where}: cameras.{c.id}.video_start_frame = {c.video_start_frame}: the camera "
                                f"must record at least 2 of the {n_frames} frames")
    if min(c.video_start_frame for c in cameras) != 0:
        raise MdhInputError(f"{where}: cameras.*.video_start_frame: one camera must start at frame 0 "
                            "(the case's frame 0 is the earliest camera's first frame)")
    for c in cameras:
        fmt = c.format or render.format
        if fmt not in RAW_FORMATS:
            continue
        key = f"cameras.{c.id}.format" if c.format else "render.format"
        if render.bit_depth not in RAW_BIT_DEPTHS:
            raise MdhInputError(f"{where}: {key} = {fmt!r}: needs render.bit_depth 8 or 12 "
                                f"(the RAW writers store no {render.bit_depth}-bit data)")
        if not float(fps).is_integer():
            raise MdhInputError(f"{where}: {key} = {fmt!r}: needs a whole number of frames/s (fps = {fps:g}): "
                                "the CINE header stores an integer rate")
        w, h = c.image_size
        if render.bit_depth == 12 and (w * h) % 2:
            raise MdhInputError(f"{where}: {key} = {fmt!r}: {w} x {h} px is an odd number of pixels, which "
                                "12-bit packing cannot store")


def parse_scenario(raw, where="scenario", base=None):
    """Build a :class:`Scenario` from a parsed TOML dict.

    Parameters
    ----------
    raw : dict
    where : str
        Name for messages (the file).
    base : Path, optional
        Folder against which mesh paths are resolved.

    Returns
    -------
    Scenario
    """
    r = _Reader(where, raw)
    n_frames = r.number("n_frames", 60, lo=1, integer=True)
    fps = r.number("fps", 1000.0, positive=True)

    rr = _Reader(where, r.table_of("render"), "render.")
    render = RenderSpec(
        engine=rr.choice("engine", "CYCLES", ENGINES),
        samples=rr.number("samples", 8, lo=1, integer=True),
        supersample=rr.number("supersample", 1, lo=1, hi=4, integer=True),
        margin_px=rr.number("margin_px", 6, lo=0, integer=True),
        motion_blur_shutter=rr.number("motion_blur_shutter", 0.0, lo=0.0, hi=1.0),
        bit_depth=rr.choice("bit_depth", 8, BIT_DEPTHS),
        format=rr.choice("format", "png", FORMATS),
        read_noise_dn=rr.number("read_noise_dn", 0.6, lo=0.0),
        photon_e_per_dn=rr.number("photon_e_per_dn", 0.0, lo=0.0),
        white_level=rr.number("white_level", 0.8, positive=True, hi=1.0),
        threads=rr.number("threads", 0, lo=0, integer=True),
        pixel_filter_px=rr.number("pixel_filter_px", 1.5, positive=True, hi=4.0),
        exposure_us=rr.number("exposure_us", 0.0, lo=0.0),
        black_level_dn=rr.number("black_level_dn", 0.0, lo=0.0),
    )
    if render.exposure_us > 0:
        if "motion_blur_shutter" in rr.table:
            raise MdhInputError(f"{where}: render.exposure_us and render.motion_blur_shutter: give one of them")
        shutter = render.exposure_us * 1e-6 * fps
        if shutter > 1.0:
            raise MdhInputError(f"{where}: render.exposure_us = {render.exposure_us}: longer than the frame "
                                f"interval ({1e6 / fps:.1f} us at {fps:g} fps)")
        render = RenderSpec(**{**render.__dict__, "motion_blur_shutter": shutter})
    if render.black_level_dn >= full_scale(render.bit_depth):
        raise MdhInputError(f"{where}: render.black_level_dn = {render.black_level_dn}: must be below full scale")
    rr.check_unknown()

    rl = _Reader(where, r.table_of("lighting"), "lighting.")
    d = LightingSpec()
    lighting = LightingSpec(rl.vector("key_from_car", d.key_from_car, 3), rl.vector("fill_from_car", d.fill_from_car, 3),
                            rl.number("key_strength", d.key_strength, lo=0.0),
                            rl.number("fill_strength", d.fill_strength, lo=0.0), rl.number("ambient", d.ambient, lo=0.0),
                            rl.number("flicker_hz", d.flicker_hz, lo=0.0),
                            rl.number("flicker_depth", d.flicker_depth, lo=0.0, hi=0.5),
                            rl.number("flicker_phase_deg", d.flicker_phase_deg),
                            rl.number("target_specular", d.target_specular, lo=0.0, hi=1.0),
                            rl.number("target_roughness", d.target_roughness, lo=0.02, hi=1.0))
    rl.check_unknown()

    ry = _Reader(where, r.table_of("layout"), "layout.")
    layout = {"angle_deg": ry.number("angle_deg", 30.0, lo=0.0, hi=170.0),
              "distance_mm": ry.number("distance_mm", 1800.0, positive=True),
              "elevation_deg": ry.number("elevation_deg", CAMERA_ELEVATION_DEG, lo=-80.0, hi=80.0)}
    ry.check_unknown()

    cam_defaults = r.table_of("camera_defaults")
    cams_raw = r.table_of("cameras")
    if not cams_raw:
        raise MdhInputError(f"{where}: no [cameras.<id>] table")
    cameras = []
    for i, (cam_id, c) in enumerate(cams_raw.items()):
        if not isinstance(c, dict):
            raise MdhInputError(f"{where}: cameras.{cam_id} must be a table")
        cameras.append(_camera(where, cam_id, c, i, cam_defaults))
    if len({c.id for c in cameras}) != len(cameras):
        raise MdhInputError(f"{where}: camera ids must be unique")
    _check_video_timing(where, cameras, render, n_frames, fps)
    trigger_frame = r.number("trigger_frame", 0, lo=0, hi=n_frames - 1, integer=True)

    rc = _Reader(where, r.table_of("car"), "car.")
    car_motion = rc.number("motion_mm", 0.0, lo=0.0)
    car_targets = _targets(where, rc.table_of("targets"), "car.targets.", "car", 12)
    rc.check_unknown()
    if car_targets.n < 4:
        raise MdhInputError(f"{where}: car.targets.n = {car_targets.n}: at least 4 car targets are needed")
    if car_motion > 0 and any(c.mount == "onboard" for c in cameras):
        raise MdhInputError(f"{where}: car.motion_mm = {car_motion}: an on-board camera moves with the car; "
                            "give the sled travel only with off-board cameras")

    bodies = []
    for name, b in r.table_of("bodies").items():
        if not isinstance(b, dict):
            raise MdhInputError(f"{where}: bodies.{name} must be a table")
        bodies.append(_body(where, name, b, base))
    if not bodies:
        raise MdhInputError(f"{where}: no [bodies.<name>] table (e.g. [bodies.head])")

    objects = []
    for name, o in r.table_of("objects").items():
        ro = _Reader(where, o if isinstance(o, dict) else {"mesh": o}, f"objects.{name}.")
        default = name if name in BUILTIN_OBJECT_MESHES else None
        mesh, params = _mesh_ref(where, ro, "mesh", default, BUILTIN_OBJECT_MESHES, base)
        params = {**params, **ro.table_of("params")}
        objects.append(ObjectSpec(name, mesh, params, ro.number("colour", 0.35, lo=0.0, hi=1.0),
                                  bool(ro.get("distance", True))))
        ro.check_unknown()

    occluder = None
    if "occluder" in raw:
        ro = _Reader(where, r.table_of("occluder"), "occluder.")
        d = OccluderSpec()
        occluder = OccluderSpec(ro.vector("centre_car_mm", d.centre_car_mm, 3), ro.vector("semi_axes_mm", d.semi_axes_mm, 3),
                                ro.number("deploy_from", d.deploy_from, lo=0.0, hi=1.0),
                                ro.number("deploy_full", d.deploy_full, lo=0.0, hi=1.0),
                                ro.number("colour", d.colour, lo=0.0, hi=1.0))
        if not occluder.deploy_full > occluder.deploy_from:
            raise MdhInputError(f"{where}: occluder.deploy_full must be later than occluder.deploy_from")
        ro.check_unknown()

    dummy = None
    if "dummy" in raw:
        rd = _Reader(where, r.table_of("dummy"), "dummy.")
        dummy = DummySpec(rd.string("body", "head"), rd.number("colour", 0.3, lo=0.0, hi=1.0))
        rd.check_unknown()
        if dummy.body not in {b.name for b in bodies}:
            raise MdhInputError(f"{where}: dummy.body = {dummy.body!r}: no such body")
    airbag = None
    if "airbag" in raw:
        ra = _Reader(where, r.table_of("airbag"), "airbag.")
        d = AirbagSpec()
        airbag = AirbagSpec(ra.number("start_ms", d.start_ms, lo=0.0),
                            ra.number("inflate_ms", d.inflate_ms, positive=True),
                            ra.number("radius_mm", d.radius_mm, lo=50.0, hi=600.0),
                            ra.number("depth_mm", d.depth_mm, lo=50.0, hi=600.0),
                            ra.number("vent", d.vent, lo=0.0, hi=0.8), str(ra.get("body", d.body)),
                            ra.number("colour", d.colour, lo=0.0, hi=1.0))
        ra.check_unknown()
        if airbag.body and airbag.body not in {b.name for b in bodies}:
            raise MdhInputError(f"{where}: airbag.body = {airbag.body!r}: no such body")

    sc = Scenario(
        name=r.string("name", Path(where).stem), description=str(r.get("description", "")),
        path=None, seed=r.number("seed", 0, lo=0, integer=True), n_frames=n_frames, fps=fps,
        render=render, lighting=lighting, cameras=tuple(cameras), layout=layout, car_motion_mm=car_motion,
        car_targets=car_targets, bodies=tuple(bodies), objects=tuple(objects), occluder=occluder,
        seed_offset_max_px=r.number("seed_offset_max_px", SEED_OFFSET_MAX_PX, lo=0.0),
        dummy=dummy, airbag=airbag, trigger_frame=trigger_frame,
    )
    r.used |= {"camera_defaults"}
    r.check_unknown()
    return sc


def load_scenario(path, video_format=None):
    """Read and validate a scenario TOML file.

    Parameters
    ----------
    path : path-like
        A file, or the name of a shipped scenario (``"default"`` -> ``synthetic/scenarios/default.toml``).
        A file with ``base = "<name or file>"`` is laid over that scenario (its tables merged key
        by key): a variant states only what differs.
    video_format : {"png", "tiff", "cine", "mraw"}, optional
        Write every camera in this format (overrides ``render.format`` and each camera's
        ``format``; checked like them).

    Returns
    -------
    Scenario
    """
    p = _scenario_path(path)
    raw = _read_with_base(p, ())
    if video_format is not None:
        if video_format not in FORMATS:
            raise MdhInputError(f"video format {video_format!r}: use one of {', '.join(FORMATS)}")
        cams = raw.get("cameras") if isinstance(raw.get("cameras"), dict) else {}
        raw = _merged(raw, {"render": {"format": video_format},
                            "cameras": {c: {"format": ""} for c, v in cams.items() if isinstance(v, dict)}})
    sc = parse_scenario(raw, str(p), p.parent)
    return Scenario(**{**sc.__dict__, "path": p.resolve()})


def _scenario_path(path, relative_to=None):
    p = Path(path)
    if relative_to is not None and not p.is_absolute() and (relative_to / p).is_file():
        p = relative_to / p
    if not p.is_file() and (SCENARIO_DIR / f"{p.name}.toml").is_file() and p.suffix == "":
        p = SCENARIO_DIR / f"{p.name}.toml"
    if not p.is_file():
        raise MdhInputError(f"{path}: scenario file not found")
    return p


def _read_with_base(p, seen):
    """A scenario file's table; with ``base = "<name or file>"`` laid over that scenario's table
    (tables merged key by key, other values replaced), so a variant states only what differs."""
    try:
        raw = tomllib.loads(p.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise MdhInputError(f"{p}: invalid TOML ({exc})") from None
    except UnicodeDecodeError:
        raise MdhInputError(f"{p}: not a UTF-8 text file") from None
    if "base" not in raw:
        return raw
    base = raw.pop("base")
    if not isinstance(base, str) or not base:
        raise MdhInputError(f"{p}: base = {base!r}: the name or file of another scenario is needed")
    try:
        bp = _scenario_path(base, p.parent)
    except MdhInputError:
        raise MdhInputError(f"{p}: base = {base!r}: scenario file not found") from None
    if bp.resolve() in seen or bp.resolve() == p.resolve():
        raise MdhInputError(f"{p}: base = {base!r}: scenarios based on each other in a loop")
    return _merged(_read_with_base(bp, seen + (p.resolve(),)), raw)


def _merged(base, over):
    out = dict(base)
    for k, v in over.items():
        out[k] = _merged(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out
