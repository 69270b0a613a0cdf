"""``mdh init``: write a checked case file from a lab's files, then seed it as ``mdh seed`` does.

:func:`init_case` checks every input before anything is written:

- each camera's video opens (:func:`mdh_core.io.video.open_video`; header by
  :func:`mdh_core.io.video_info.read_video_header`), its calibration loads and its ``image_size``
  equals the video's frame size;
- ``fps`` is the videos' frame rate: every camera must agree (else an error naming them); a video
  whose header has no frame rate (a folder of images) needs ``fps=``; an ``fps`` given overrides
  the headers (a warning names those that differ, e.g. an AVI exported at 30 frames/s);
- the car and body target files read (``id,x,y,z``; ids unique across the case), every mesh loads
  (:func:`mdh_core.io.mesh.load_mesh_mm`);
- the hints file, if any, exists.

It then writes ``case.toml`` in ``case_dir`` with every path relative to ``case_dir`` (the files
stay where they are), loads it back with :func:`mdh_core.io.case.load_case` (videos and meshes
required) and, unless ``seed=False``, runs :func:`mdh_core.track.seed_outputs.seed_command` on it
(the same code and outputs as ``mdh seed``). A failure at any step leaves no ``case.toml``: a case
file that was there before (``force=True``) is put back; the seeding's picture and report stay
for inspection.

Time (:mod:`mdh_core.io.timing`): when every camera's header gives the trigger position of its
frame 0 (Phantom CINE ``FirstImageNo``, Photron MRAW ``startFrame``), ``case.toml`` gets
``first_frame_time_ms = min_c first_image_no_c * 1000 / fps`` (unless given) and per camera
``time_offset_ms = (first_image_no_c - min_c first_image_no) * 1000 / fps``, each commented with
the header it came from, so that ``time_ms`` is the time since the trigger. Otherwise no
``time_offset_ms`` is written (the loader's default applies). An ``fps`` that overrides a CINE/MRAW
header rate also writes ``check_video_fps = false`` (else the loader would refuse the case).
"""

from __future__ import annotations

import contextlib
import json
import os
import warnings
from dataclasses import dataclass
from pathlib import Path

from mdh_core.errors import MdhInputError
from mdh_core.io.case import ORIENTATIONS, TRACKING_ALGORITHMS, load_case
from mdh_core.io.tables import atomic_write, read_points
from mdh_core.io.toml_text import toml_key

#: Relative difference below which two frame rates count as equal.
FPS_RTOL = 1e-6


@dataclass(frozen=True)
class CameraInput:
    """One camera for :func:`init_case`: id, video (file or folder), calibration JSON, orientation."""

    id: str
    video: Path
    calibration: Path
    orientation: str = "dynamic"


@dataclass(frozen=True)
class BodyInput:
    """One body for :func:`init_case`: name, targets CSV (body frame, mm), mesh (optional)."""

    name: str
    targets: Path
    mesh: Path | None = None


@dataclass
class InitRun:
    """What :func:`init_case` did.

    Attributes
    ----------
    case_path : Path
        The written ``case.toml``.
    fps : float
        The case's frame rate (frames/s).
    fps_source : str
        ``"header of <camera>"`` or ``"fps option"``.
    headers : dict camera -> VideoHeader
    n_targets : dict owner -> int
        Target count of the car and of each body.
    seed : SeedRun or None
        The seeding's result (None with ``seed=False``).
    time_offsets_ms : dict camera -> float or None
        The ``time_offset_ms`` written from the video headers (None: none written).
    first_frame_time_ms : float
        The ``first_frame_time_ms`` written, ms.
    """

    case_path: Path
    fps: float
    fps_source: str
    headers: dict
    n_targets: dict
    seed: object = None
    time_offsets_ms: dict | None = None
    first_frame_time_ms: float = 0.0


def _key(name, what):
    if not isinstance(name, str) or not name or any(c in name for c in '"\\\n\r\t'):
        raise MdhInputError(f"{what} {name!r}: a non-empty name without quotes, backslashes or line breaks is needed")
    return toml_key(name)


def _rel(path, case_dir):
    """``path`` relative to ``case_dir``, with forward slashes."""
    return Path(os.path.relpath(Path(path).resolve(), case_dir)).as_posix()


def _must_exist(path, what):
    p = Path(path)
    if not p.exists():
        raise MdhInputError(f"{p}: {what} not found")
    return p


def _check_cameras(cameras):
    from mdh_core.geometry.camera import load_camera_json
    from mdh_core.io.video_info import read_video_header

    if not cameras:
        raise MdhInputError("--camera: at least one camera is needed")
    headers, calibs = {}, {}
    for cam in cameras:
        _key(cam.id, "--camera")
        if cam.id in headers:
            raise MdhInputError(f"--camera {cam.id}: camera given twice")
        if cam.orientation not in ORIENTATIONS:
            raise MdhInputError(f"--camera {cam.id}: orientation {cam.orientation!r}; use one of {', '.join(ORIENTATIONS)}")
        _must_exist(cam.video, f"camera {cam.id!r}: video")
        header = read_video_header(cam.video)
        calib = load_camera_json(_must_exist(cam.calibration, f"camera {cam.id!r}: calibration"))
        size = (header.width_px, header.height_px)
        if tuple(calib.image_size) != size:
            raise MdhInputError(f"{cam.calibration}: camera {cam.id!r}: calibration image_size "
                                f"{list(calib.image_size)} differs from the video's {list(size)} px ({cam.video})")
        if cam.orientation == "static" and calib.T_car_from_cam is None:
            raise MdhInputError(f"{cam.calibration}: camera {cam.id!r} is static but the calibration has no T_car_from_cam")
        headers[cam.id], calibs[cam.id] = header, calib
    return headers, calibs


def _choose_fps(headers, fps):
    """The case's fps and where it came from (see the module docstring)."""
    have = {c: h.fps for c, h in headers.items() if h.fps is not None}
    if fps is not None:
        if not isinstance(fps, (int, float)) or not fps > 0 or fps == float("inf"):
            raise MdhInputError(f"--fps {fps!r}: a positive frame rate (frames/s) is needed")
        off = {c: f for c, f in have.items() if abs(f - fps) > FPS_RTOL * fps}
        if off:
            warnings.warn(f"--fps {fps:g} overrides the header frame rate of "
                          + ", ".join(f"{c} ({f:g})" for c, f in off.items()))
        return float(fps), "fps option"
    missing = [c for c, h in headers.items() if h.fps is None]
    if missing:
        raise MdhInputError(f"--camera {missing[0]}: the video {headers[missing[0]].path} has no frame rate in its "
                            f"header; give --fps")
    first = next(iter(have))
    for c, f in have.items():
        if abs(f - have[first]) > FPS_RTOL * have[first]:
            raise MdhInputError(f"--camera {c}: frame rate {f:g} frames/s differs from camera {first}'s "
                                f"{have[first]:g}; all cameras must agree (or give --fps)")
    return float(have[first]), f"header of {first}"


def _header_times(headers, fps, first_frame_time_ms):
    """``first_frame_time_ms``, ``time_offset_ms`` per camera (or None), comments and
    ``check_video_fps`` for the case text, from the headers (see the module docstring)."""
    from mdh_core.io import timing

    timed = {c: (h if Path(h.path).suffix.lower() in timing.HEADER_SUFFIXES else None) for c, h in headers.items()}
    notes = {}
    offsets = timing.header_offsets_ms(fps, timed)
    if offsets is not None:
        for c, h in timed.items():
            notes[c] = (f"from the video header: frame 0 is image {h.first_image_no:+d} relative to the trigger "
                        f"(earliest camera: image {min(x.first_image_no for x in timed.values()):+d}), at {fps:g} fps")
        if first_frame_time_ms is None:
            first_frame_time_ms = timing.trigger_time_ms(fps, timed)
            notes["first_frame_time_ms"] = ("from the video headers: the earliest camera's frame 0 relative to the "
                                            "trigger, so time_ms is the time since the trigger")
    off = [c for c, h in timed.items() if h is not None and h.fps is not None and abs(h.fps - fps) > timing.VIDEO_FPS_RTOL * h.fps]
    if off:
        notes["check_video_fps"] = ("fps given to mdh init overrides the header frame rate of "
                                    + ", ".join(f"{c} ({timed[c].fps:g} fps)" for c in off))
    return (0.0 if first_frame_time_ms is None else first_frame_time_ms), offsets, notes, not off


def _check_points(car_targets, bodies):
    owners, counts, names = {}, {}, {"car"}
    lists = [("car", _must_exist(car_targets, "car targets"), "car targets")]
    for b in bodies:
        _key(b.name, "--body")
        if b.name in names:
            raise MdhInputError(f"--body {b.name}: body given twice (or named car)")
        names.add(b.name)
        lists.append((b.name, _must_exist(b.targets, f"body {b.name!r}: targets"), f"{b.name} targets"))
    for owner, path, what in lists:
        pts = read_points(path, what)
        need = 1 if owner == "car" else 3
        if len(pts) < need:
            raise MdhInputError(f"{path}: {what}: {len(pts)} target(s), at least {need} needed"
                                + ("" if owner == "car" else " (4 for 6DoF)"))
        for t in pts.ids:
            if t in owners:
                raise MdhInputError(f"{path}: target id {t!r} is also a target of {owners[t]!r}; ids must be unique in a case")
            owners[t] = owner
        counts[owner] = len(pts)
    return counts


def _check_meshes(bodies, objects):
    from mdh_core.io.mesh import load_mesh_mm

    for b in bodies:
        if b.mesh is not None:
            load_mesh_mm(_must_exist(b.mesh, f"body {b.name!r}: mesh"))
    seen = set()
    for name, mesh in objects:
        _key(name, "--object")
        if name in seen:
            raise MdhInputError(f"--object {name}: object given twice")
        seen.add(name)
        load_mesh_mm(_must_exist(mesh, f"object {name!r}: mesh"))


def case_text(case_dir, cameras, car_targets, bodies=(), objects=(), fps=1000.0, first_frame_time_ms=0.0,
              algorithm=None, time_offsets_ms=None, notes=None, check_video_fps=True):
    """The TOML text of a case; every path relative to ``case_dir``.

    Parameters
    ----------
    case_dir : path-like
        The folder the case file will be in.
    cameras : list of CameraInput
    car_targets : path-like
    bodies : list of BodyInput
    objects : list of (name, mesh path)
    fps : float
        frames/s.
    first_frame_time_ms : float
        ms.
    algorithm : str, optional
        ``[tracking] algorithm`` (default: none written, the loader's default).
    time_offsets_ms : dict camera id -> float, optional
        ``time_offset_ms`` per camera, ms (default: none written).
    notes : dict, optional
        Comments written above keys: ``"first_frame_time_ms"``, ``"check_video_fps"`` or a camera id
        (above its ``time_offset_ms``).
    check_video_fps : bool
        False writes ``check_video_fps = false``.

    Returns
    -------
    str
    """
    d = Path(case_dir).resolve()
    s = json.dumps
    notes = notes or {}
    offsets = time_offsets_ms or {}

    def note(key):
        return [f"# {notes[key]}"] if key in notes else []

    lines = ["# written by mdh init; paths are relative to this file", f"fps = {float(fps)!r}",
             *note("first_frame_time_ms"), f"first_frame_time_ms = {float(first_frame_time_ms)!r}"]
    if not check_video_fps:
        lines += [*note("check_video_fps"), "check_video_fps = false"]
    lines.append("")
    for c in cameras:
        lines += [f"[cameras.{_key(c.id, '--camera')}]", f"calibration = {s(_rel(c.calibration, d))}",
                  f"video = {s(_rel(c.video, d))}", f"orientation = {s(c.orientation)}"]
        if c.id in offsets:
            lines += [*note(c.id), f"time_offset_ms = {float(offsets[c.id])!r}"]
        lines.append("")
    lines += ["[car]", f"targets = {s(_rel(car_targets, d))}", ""]
    for b in bodies:
        lines += [f"[bodies.{_key(b.name, '--body')}]", f"targets = {s(_rel(b.targets, d))}"]
        if b.mesh is not None:
            lines.append(f"mesh = {s(_rel(b.mesh, d))}")
        lines.append("")
    for name, mesh in objects:
        lines += [f"[objects.{_key(name, '--object')}]", f"mesh = {s(_rel(mesh, d))}", ""]
    if algorithm is not None:
        lines += ["[tracking]", f"algorithm = {s(algorithm)}", ""]
    return "\n".join(lines)


def init_case(case_dir, cameras, car_targets, bodies=(), objects=(), *, fps=None, first_frame_time_ms=None,
              algorithm=None, hints_path=None, seed=True, frame=0, corner_half_window_px=None, force=False):
    """``mdh init``: check the inputs, write ``case_dir/case.toml``, load it back, seed it.

    Parameters
    ----------
    case_dir : path-like
        Folder of the new case (created if needed).
    cameras : list of CameraInput
    car_targets : path-like
        Car reference targets ``id,x,y,z`` (car frame, mm).
    bodies : list of BodyInput
    objects : list of (name, mesh path)
        Static car parts, meshes in the car frame (mm).
    fps : float, optional
        frames/s; default: the videos' headers (which must agree).
    first_frame_time_ms : float, optional
        ms; default: the trigger time of the earliest camera's frame 0 when every header has the
        trigger position (see the module docstring), else 0.
    algorithm : str, optional
        Tracking algorithm written to ``[tracking]``.
    hints_path : path-like, optional
        Clicks ``camera,target,u,v`` (px) for the seeding.
    seed : bool
        Run the seeding of ``mdh seed`` on the new case.
    frame : int
        Frame to seed (from 0).
    corner_half_window_px : int, optional
        Seed chessboard X-corners (``mdh seed --chessboard-window``), half window px.
    force : bool
        Replace an existing ``case.toml``.

    Returns
    -------
    InitRun

    Raises
    ------
    MdhInputError
        One line naming the file or option: a missing or unreadable file, a calibration whose image
        size differs from its video, cameras whose frame rates disagree, a video without fps and no
        ``fps``, an existing case file without ``force``, a failed seeding. No ``case.toml`` is left.
    """
    from mdh_core.track.seed_outputs import seed_command

    case_dir = Path(case_dir)
    case_path = case_dir / "case.toml"
    if case_dir.exists() and not case_dir.is_dir():
        raise MdhInputError(f"--out {case_dir}: exists and is not a folder")
    if case_path.exists() and not force:
        raise MdhInputError(f"{case_path}: a case file is already there (give --force to replace it)")
    if algorithm is not None and algorithm not in TRACKING_ALGORITHMS:
        raise MdhInputError(f"--algorithm {algorithm!r}: use one of {', '.join(TRACKING_ALGORITHMS)}")
    if first_frame_time_ms is not None and (
            not isinstance(first_frame_time_ms, (int, float)) or not abs(first_frame_time_ms) < float("inf")):
        raise MdhInputError(f"--first-frame-time-ms {first_frame_time_ms!r}: a finite number (ms) is needed")
    cameras, bodies = list(cameras), list(bodies)
    objects = [(n, Path(m)) for n, m in objects]
    headers, _ = _check_cameras(cameras)
    fps_value, fps_source = _choose_fps(headers, fps)
    counts = _check_points(car_targets, bodies)
    _check_meshes(bodies, objects)
    if hints_path is not None:
        _must_exist(hints_path, "--hints file")
    first_frame_time_ms, offsets, notes, check_fps = _header_times(headers, fps_value, first_frame_time_ms)

    case_dir.mkdir(parents=True, exist_ok=True)
    text = case_text(case_dir, cameras, car_targets, bodies, objects, fps_value, first_frame_time_ms, algorithm,
                     offsets, notes, check_fps)
    previous = case_path.read_bytes() if case_path.exists() else None
    with atomic_write(case_path) as f:
        f.write(text)
    try:
        load_case(case_path, need_videos=True, need_meshes=True)
        run = None
        if seed:
            run = seed_command(case_path, frame=frame, hints_path=hints_path,
                               corner_half_window_px=corner_half_window_px)
    except BaseException:
        if previous is None:
            with contextlib.suppress(FileNotFoundError):
                case_path.unlink()
        else:
            with atomic_write(case_path, "wb") as f:
                f.write(previous)
        raise
    return InitRun(case_path, fps_value, fps_source, headers, counts, run, offsets, first_frame_time_ms)
