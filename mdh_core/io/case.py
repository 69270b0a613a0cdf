"""Loading and validating a case file (TOML, see docs/contract.md "Case file").

Paths in a case are relative to the case file. Everything a later stage needs is checked here,
so that a wrong path, column, duplicate id or too few targets is reported at once, in one line
naming the file and the problem.
"""

import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mdh_core.errors import MdhInputError, did_you_mean, unknown_names
from mdh_core.io.tables import PointSet, read_points

ORIENTATIONS = ("dynamic", "static")
METHODS = ("auto", "3d", "6dof")
TRACKING_ALGORITHMS = ("correlation_advanced", "correlation", "centre_of_gravity", "quadrant_symmetry")
VIDEO_SUFFIXES = (".cine", ".mraw", ".avi", ".mp4", ".mov", ".mkv")

# The keys a case accepts, table by table: the one list that ``docs/case-reference.md`` documents
# and ``tests/test_case_reference.py`` checks. Any other key or table is an error naming it.
TOP_LEVEL_KEYS = ("fps", "first_frame_time_ms", "check_video_fps")
CASE_TABLES = ("cameras", "car", "bodies", "objects", "tracking", "solve")
#: Tables the loader accepts with any content and does not read (generator facts of synthetic cases).
IGNORED_TABLES = ("synth",)
CAMERA_KEYS = ("calibration", "calibration_id", "video", "orientation", "time_offset_ms")
CAR_KEYS = ("targets",)
BODY_KEYS = ("targets", "mesh", "method")
#: Targets a body needs: 2 (a calibration wand, identified and tracked per target in 2+ cameras).
MIN_BODY_TARGETS = 2
OBJECT_KEYS = ("mesh",)
#: ``[tracking]`` keys read here; its other keys are tracker options, checked (when the case is
#: loaded, and again by the verbs that track) by ``mdh_core.track.options.resolve_options``.
TRACKING_KEYS = ("algorithm", "seeds", "corrections")
#: ``[solve]`` keys: choices of the solver that belong to the case (not to a verb's options).
SOLVE_KEYS = ("fill_gaps_ms", "camera_model")
#: ``[solve] camera_model`` values (:mod:`mdh_core.solve.camera_motion` takes them from here).
CAMERA_MODELS = ("per_frame", "smooth")
#: A calibration's focal lengths must lie in this range, px (a 1 px focal length is no lens).
FOCAL_RANGE_PX = (1.0, 1e7)
#: Distortion coefficients beyond this in magnitude are no real lens (OpenCV fails on them).
MAX_ABS_DIST = 1e5
#: A 2-D track or seed may lie at most this many image sizes outside its camera's image.
TRACK_IMAGE_MARGIN = 1.0


@dataclass(frozen=True)
class CameraSpec:
    """One camera of a case: its calibration (``mdh_core.geometry.camera.Camera``), video and orientation mode.

    ``time_offset_ms``: its video frame 0 is at ``first_frame_time_ms + time_offset_ms`` (ms);
    ``frame_shift``: its video frame ``f`` is case frame ``f + frame_shift`` (see
    :mod:`mdh_core.io.timing`); ``time_offset_source``: ``"case"``, ``"video header"`` or ``"default"``.
    """

    id: str
    calibration: object
    video: Path | None
    orientation: str
    time_offset_ms: float = 0.0
    frame_shift: int = 0
    time_offset_source: str = "default"


@dataclass(frozen=True)
class BodySpec:
    """A rigid body (e.g. the head): targets in its own frame, its mesh, the solving method."""

    name: str
    targets: PointSet
    mesh: Path | None
    method: str


@dataclass(frozen=True)
class ObjectSpec:
    """A static car part: its mesh in the car frame."""

    name: str
    mesh: Path


@dataclass(frozen=True)
class TrackingSpec:
    algorithm: str = "correlation_advanced"
    seeds: Path | None = None
    options: dict = field(default_factory=dict)
    #: ``[tracking] corrections`` (read and applied before solving: :mod:`mdh_core.io.corrections`).
    corrections: Path | None = None


@dataclass(frozen=True)
class SolveSpec:
    """``[solve]``: ``fill_gaps_ms``: bridge pose gaps up to this long (ms, :mod:`mdh_core.solve.gaps`); 0: never.
    ``camera_model``: dynamic cameras ``"per_frame"`` (free in every frame) or ``"smooth"`` (on a
    fitted motion model, :mod:`mdh_core.solve.camera_motion`); a verb's ``--camera-model`` overrides it."""

    fill_gaps_ms: float = 0.0
    camera_model: str = "per_frame"


@dataclass(frozen=True)
class Case:
    """A loaded, validated case.

    Attributes
    ----------
    path : Path
        The case file.
    fps : float
    first_frame_time_ms : float
    cameras : dict str -> CameraSpec
    car_targets : PointSet
        Car reference targets in ``car`` (mm).
    bodies : dict str -> BodySpec
    objects : dict str -> ObjectSpec
    tracking : TrackingSpec
    raw : dict
        The parsed TOML, for options added by later versions.
    check_video_fps : bool
        ``fps`` was checked against the CINE/MRAW video headers (:mod:`mdh_core.io.timing`).
    solve : SolveSpec
        The ``[solve]`` table.
    """

    path: Path
    fps: float
    first_frame_time_ms: float
    cameras: dict
    car_targets: PointSet
    bodies: dict
    objects: dict
    tracking: TrackingSpec
    raw: dict
    check_video_fps: bool = True
    solve: SolveSpec = field(default_factory=SolveSpec)

    def time_ms(self, frame):
        """``time_ms = first_frame_time_ms + frame * 1000 / fps`` (array-like frame)."""
        return self.first_frame_time_ms + np.asarray(frame, dtype=float) * 1000.0 / self.fps

    def case_frame(self, camera, video_frame):
        """Case frame(s) of a camera's video frame(s): ``video_frame + frame_shift`` (array-like)."""
        return np.asarray(video_frame) + self.cameras[camera].frame_shift

    def video_frame(self, camera, case_frame):
        """A camera's video frame(s) at case frame(s): ``case_frame - frame_shift`` (array-like)."""
        return np.asarray(case_frame) - self.cameras[camera].frame_shift

    def all_target_ids(self):
        """Every target id of the case (car and bodies)."""
        ids = set(self.car_targets.ids)
        for b in self.bodies.values():
            ids |= set(b.targets.ids)
        return ids

    def target_owner(self):
        """Dict target id -> ``"car"`` or the body name."""
        owner = {t: "car" for t in self.car_targets.ids}
        for b in self.bodies.values():
            owner.update({t: b.name for t in b.targets.ids})
        return owner


def _resolve(case_path, value, where, must_exist=True, kind="file"):
    if not isinstance(value, str) or not value:
        raise MdhInputError(f"{case_path}: {where} must be a path string")
    p = (case_path.parent / value).resolve()
    if must_exist and not p.exists():
        raise MdhInputError(f"{case_path}: {where} = {value!r}: {kind} not found ({p})")
    return p


def _table(raw, key, case_path, required=False):
    val = raw.get(key, {})
    if not isinstance(val, dict):
        raise MdhInputError(f"{case_path}: [{key}] must be a table (got {val!r})")
    if required and key not in raw:
        raise MdhInputError(f"{case_path}: no [{key}] table")
    if required and not val:
        raise MdhInputError(f"{case_path}: [{key}] is empty")
    return val


def _check_keys(spec, allowed, case_path, where):
    unknown = sorted(set(spec) - set(allowed))
    if unknown:
        raise MdhInputError(f"{case_path}: {where} unknown key(s) {unknown_names(unknown, allowed)}; "
                            f"use {', '.join(allowed)}")


def _one_of(value, allowed, case_path, where, key):
    """``value`` if it is one of ``allowed``, else a one-line error naming the table and key."""
    if isinstance(value, str) and value in allowed:
        return value
    raise MdhInputError(f"{case_path}: {where} {key} = {value!r}; use one of {', '.join(allowed)}"
                        f"{did_you_mean(value, allowed)}")


def _toml_error(case_path, text, exc):
    """One line for a TOML syntax error: tomllib's message and the offending line's text."""
    import re

    m = re.search(r"at line (\d+)", str(exc))
    lines = text.splitlines()
    if m and 1 <= int(m.group(1)) <= len(lines):
        n = int(m.group(1))
        return MdhInputError(f"{case_path}: invalid TOML ({exc}): {lines[n - 1].strip()!r}")
    return MdhInputError(f"{case_path}: invalid TOML ({exc})")


def _number(spec, key, default, case_path, where):
    val = spec.get(key, default)
    if not isinstance(val, (int, float)) or isinstance(val, bool) or not np.isfinite(val):
        raise MdhInputError(f"{case_path}: {where}{key} must be a number (got {val!r})")
    return float(val)


def load_case(path, need_videos=False, need_meshes=False):
    """Load and validate a case file.

    Parameters
    ----------
    path : path-like
        The case TOML.
    need_videos : bool
        Check that every camera's video exists (``mdh track``).
    need_meshes : bool
        Check that every body and object mesh exists (``mdh distance``).

    Returns
    -------
    Case

    Raises
    ------
    MdhInputError
        One line naming the file and the problem.
    """
    from mdh_core.geometry.camera import load_camera_json  # camera model lives in its own module
    from mdh_core.track.options import OPTION_KEYS, resolve_options

    case_path = Path(path).resolve()
    if not case_path.is_file():
        raise MdhInputError(f"{path}: case file not found")
    try:
        text = case_path.read_text(encoding="utf-8")
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise _toml_error(case_path, text, exc)
    except UnicodeDecodeError:
        raise MdhInputError(f"{case_path}: not a UTF-8 text file")

    unknown = sorted(set(raw) - set(TOP_LEVEL_KEYS) - set(CASE_TABLES) - set(IGNORED_TABLES))
    if unknown:
        raise MdhInputError(f"{case_path}: unknown top-level key(s) or table(s) "
                            f"{unknown_names(unknown, TOP_LEVEL_KEYS + CASE_TABLES + IGNORED_TABLES)}; "
                            f"use {', '.join(TOP_LEVEL_KEYS)}, [{'], ['.join(CASE_TABLES + IGNORED_TABLES)}]")
    fps = raw.get("fps")
    if not isinstance(fps, (int, float)) or isinstance(fps, bool) or not np.isfinite(fps) or fps <= 0:
        raise MdhInputError(f"{case_path}: fps must be a positive number (got {fps!r})")
    t0 = _number(raw, "first_frame_time_ms", 0.0, case_path, "")
    check_fps = raw.get("check_video_fps", True)
    if not isinstance(check_fps, bool):
        raise MdhInputError(f"{case_path}: check_video_fps must be true or false (got {check_fps!r})")

    cameras = {}
    for cam_id, spec in _table(raw, "cameras", case_path, required=True).items():
        where = f"[cameras.{cam_id}]"
        if not isinstance(spec, dict):
            raise MdhInputError(f"{case_path}: {where} must be a table (got {spec!r})")
        _check_keys(spec, CAMERA_KEYS, case_path, where)
        if "calibration" not in spec:
            raise MdhInputError(f"{case_path}: {where} has no calibration")
        calib_path = _resolve(case_path, spec["calibration"], f"{where} calibration")
        calib = load_camera_json(calib_path)
        _check_calibration(case_path, where, cam_id, spec, calib, calib_path)
        video = None
        if "video" in spec:
            video = _resolve(case_path, spec["video"], f"{where} video", must_exist=need_videos, kind="video")
        elif need_videos:
            raise MdhInputError(f"{case_path}: {where} has no video")
        orientation = _one_of(spec.get("orientation", "dynamic"), ORIENTATIONS, case_path, where, "orientation")
        offset_ms = _number(spec, "time_offset_ms", 0.0, case_path, f"{where} ") if "time_offset_ms" in spec else None
        cameras[cam_id] = CameraSpec(cam_id, calib, video, orientation, offset_ms or 0.0, 0,
                                     "default" if offset_ms is None else "case")
    cameras = _camera_times(case_path, raw, float(fps), cameras, check_fps)

    car = _table(raw, "car", case_path, required=True)
    _check_keys(car, CAR_KEYS, case_path, "[car]")
    if "targets" not in car:
        raise MdhInputError(f"{case_path}: [car] has no targets")
    car_targets = read_points(_resolve(case_path, car["targets"], "[car] targets"), "car targets")
    if len(car_targets) == 0:
        raise MdhInputError(f"{car_targets.source}: no car targets")

    bodies = {}
    all_ids = {t: "car" for t in car_targets.ids}
    for name, spec in _table(raw, "bodies", case_path).items():
        where = f"[bodies.{name}]"
        if not isinstance(spec, dict):
            raise MdhInputError(f"{case_path}: {where} must be a table (got {spec!r})")
        _check_keys(spec, BODY_KEYS, case_path, where)
        if "targets" not in spec:
            raise MdhInputError(f"{case_path}: {where} has no targets")
        targets = read_points(_resolve(case_path, spec["targets"], f"{where} targets"), f"{name} targets")
        if len(targets) < MIN_BODY_TARGETS:
            raise MdhInputError(f"{targets.source}: body {name!r} has {len(targets)} targets, at least "
                                f"{MIN_BODY_TARGETS} are needed (a 2-target wand; 4 for 6DoF)")
        for t in targets.ids:
            if t in all_ids:
                raise MdhInputError(f"{targets.source}: target id {t!r} is also a target of {all_ids[t]!r}; ids must be unique in a case")
            all_ids[t] = name
        mesh = None
        if "mesh" in spec:
            mesh = _resolve(case_path, spec["mesh"], f"{where} mesh", must_exist=need_meshes, kind="mesh")
        elif need_meshes:
            raise MdhInputError(f"{case_path}: {where} has no mesh")
        method = _one_of(spec.get("method", "auto"), METHODS, case_path, where, "method")
        bodies[name] = BodySpec(name, targets, mesh, method)

    objects = {}
    for name, spec in _table(raw, "objects", case_path).items():
        where = f"[objects.{name}]"
        if not isinstance(spec, dict):
            raise MdhInputError(f"{case_path}: {where} must be a table (got {spec!r})")
        _check_keys(spec, OBJECT_KEYS, case_path, where)
        if "mesh" not in spec:
            raise MdhInputError(f"{case_path}: {where} has no mesh")
        objects[name] = ObjectSpec(name, _resolve(case_path, spec["mesh"], f"{where} mesh", must_exist=need_meshes, kind="mesh"))

    tr = _table(raw, "tracking", case_path)
    _check_keys(tr, TRACKING_KEYS + tuple(sorted(OPTION_KEYS)), case_path, "[tracking]")
    algorithm = _one_of(tr.get("algorithm", "correlation_advanced"), TRACKING_ALGORITHMS, case_path, "[tracking]",
                        "algorithm")
    seeds = _resolve(case_path, tr["seeds"], "[tracking] seeds", must_exist=need_videos) if "seeds" in tr else None
    corrections = _resolve(case_path, tr["corrections"], "[tracking] corrections", must_exist=False) \
        if "corrections" in tr else None
    options = {k: v for k, v in tr.items() if k not in TRACKING_KEYS}
    per_target = options.get("targets", {})
    if isinstance(per_target, dict):
        stray = sorted(set(per_target) - set(all_ids))
        if stray:
            raise MdhInputError(f"{case_path}: [tracking.targets.{stray[0]}]: no target {stray[0]!r} in the case "
                                f"(its car and body target files){did_you_mean(stray[0], sorted(all_ids))}")
    resolve_options(options, f"{case_path}: [tracking]")  # every tracker option checked now, for every verb

    sv = _table(raw, "solve", case_path)
    _check_keys(sv, SOLVE_KEYS, case_path, "[solve]")
    fill_ms = _number(sv, "fill_gaps_ms", 0.0, case_path, "[solve] ")
    if fill_ms < 0:
        raise MdhInputError(f"{case_path}: [solve] fill_gaps_ms = {fill_ms:g}; a number of ms >= 0 is needed")
    camera_model = sv.get("camera_model", "per_frame")
    if camera_model not in CAMERA_MODELS:
        raise MdhInputError(f"{case_path}: [solve] camera_model = {camera_model!r}; use one of "
                            f"{', '.join(repr(m) for m in CAMERA_MODELS)}")

    return Case(case_path, float(fps), float(t0), cameras, car_targets, bodies, objects,
                TrackingSpec(algorithm, seeds, options, corrections=corrections), raw, check_fps,
                SolveSpec(fill_ms, camera_model))


def _check_calibration(case_path, where, cam_id, spec, calib, calib_path):
    """A camera's calibration must be its own (JSON ``id``) and a lens OpenCV can use."""
    import warnings

    fx, fy = calib.K[0, 0], calib.K[1, 1]
    lo, hi = FOCAL_RANGE_PX
    if not (lo <= fx <= hi and lo <= fy <= hi):
        raise MdhInputError(f"{calib_path}: camera {cam_id!r}: focal lengths fx={fx:g}, fy={fy:g} px are "
                            f"not a real lens (allowed {lo:g} to {hi:g} px)")
    big = np.flatnonzero(np.abs(calib.dist) > MAX_ABS_DIST)
    if len(big):
        raise MdhInputError(f"{calib_path}: camera {cam_id!r}: distortion coefficient {int(big[0])} is "
                            f"{calib.dist[big[0]]:g}, not a real lens (|dist| must be <= {MAX_ABS_DIST:g})")
    if "calibration_id" in spec:
        want = spec["calibration_id"]
        if not isinstance(want, str) or not want:
            raise MdhInputError(f"{case_path}: {where} calibration_id must be a non-empty string (got {want!r})")
        if want != calib.id:
            raise MdhInputError(f"{case_path}: {where} calibration_id = {want!r}, but {calib_path} is the "
                                f"calibration of camera {calib.id!r}")
    elif calib.id != cam_id:
        warnings.warn(f"{case_path}: {where} uses {calib_path}, the calibration of camera {calib.id!r}, not "
                      f"{cam_id!r}; if that is right, say calibration_id = {calib.id!r} in {where}", stacklevel=3)


def check_tracks_in_images(case, tracks):
    """Every 2-D row must lie near its camera's image (within :data:`TRACK_IMAGE_MARGIN` image sizes).

    Raises
    ------
    MdhInputError
        Naming the file, frame, camera and target of the first row far outside.
    """
    for cam_id, spec in case.cameras.items():
        m = np.flatnonzero(tracks.camera == cam_id)
        if not len(m):
            continue
        size = np.asarray(spec.calibration.image_size, dtype=float)
        uv = tracks.uv_px[m]
        out = np.flatnonzero(((uv < -TRACK_IMAGE_MARGIN * size) | (uv > (1 + TRACK_IMAGE_MARGIN) * size)).any(axis=1))
        if len(out):
            i = m[out[0]]
            raise MdhInputError(
                f"{tracks.source}: frame {tracks.frame[i]}, camera {cam_id!r}, target {tracks.target[i]!r}: "
                f"(u, v) = ({tracks.uv_px[i, 0]:g}, {tracks.uv_px[i, 1]:g}) px is far outside the "
                f"{int(size[0])}x{int(size[1])} image")


def check_bodies_solvable(case):
    """A body with a mesh (whose distances are wanted) needs targets that are not all on one line.

    Raises
    ------
    MdhGeometryError
        Naming the body and its target file.
    """
    from mdh_core.errors import MdhGeometryError
    from mdh_core.geometry.transforms import check_not_collinear

    for name, body in case.bodies.items():
        if body.mesh is None:
            continue
        try:
            check_not_collinear(body.targets.xyz_mm, f"{body.targets.source}: body {name!r}")
        except MdhGeometryError as exc:
            raise MdhGeometryError(f"{exc}; its pose cannot be solved (a body with a mesh needs 3 or more "
                                   f"targets off one line)") from None


def _camera_times(case_path, raw, fps, cameras, check_fps):
    """The cameras with their time offsets and frame shifts (:mod:`mdh_core.io.timing`): the CINE/MRAW
    headers' frame rates checked against ``fps``, their trigger positions as the default offsets."""
    from dataclasses import replace

    from mdh_core.io.timing import (
        check_header_fps,
        frame_shift,
        header_of,
        header_offsets_ms,
    )

    headers = {c: header_of(spec.video) for c, spec in cameras.items()}
    if check_fps:
        check_header_fps(case_path, fps, headers)
    if all(spec.time_offset_source == "default" for spec in cameras.values()):
        defaults = header_offsets_ms(fps, headers)
        if defaults is not None:
            cameras = {c: replace(spec, time_offset_ms=defaults[c], time_offset_source="video header")
                       for c, spec in cameras.items()}
    return {c: replace(spec, frame_shift=frame_shift(case_path, c, spec.time_offset_ms, fps))
            for c, spec in cameras.items()}
