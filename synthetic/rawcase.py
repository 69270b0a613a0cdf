"""RAW videos of a Blender-rendered case: each camera as a Phantom ``.cine`` or a Photron ``.mraw``.

``[render] format = "cine"`` or ``"mraw"`` (or a camera's own ``format``) in a scenario makes
``mdh synth`` write that camera's frames as the file a high-speed camera writes
(:mod:`synthetic.rawfile`), so that mdh's readers and its time line are tested end to end:

* pixels: the 12-bit (or 8-bit) sensor values of the PNG path (:func:`synthetic.render.render_world`
  renders PNG frames, :func:`write_raw_videos` packs them, 12 bit packed, and removes them);
* header: frame rate ``fps``, bit depth, exposure (``render.exposure_us``, else
  ``motion_blur_shutter`` / fps, else the frame period), black level (CINE ``BlackLevel``), serial
  :data:`SERIAL_BASE` + camera index, trigger time :data:`TRIGGER_TIME_UTC` (one trigger signal for
  every camera);
* trigger: frame 0 of camera ``c`` is image ``first_image_no_c = video_start_frame_c -
  trigger_frame`` relative to the trigger image (CINE ``FirstImageNo``, MRAW ``startFrame``), so a
  camera whose recording started later (``video_start_frame > 0``) has a different trigger offset.

The case's time line is then read back from the headers, as ``mdh init`` does
(:func:`case_timing`, :mod:`mdh_core.io.timing`): ``first_frame_time_ms = min_c first_image_no_c *
1000 / fps`` (time 0 is the trigger) and ``time_offset_ms_c = (first_image_no_c - min) * 1000 / fps``.
"""

from __future__ import annotations

import datetime as _dt
import shutil
from pathlib import Path

import cv2

from mdh_core.errors import MdhInputError

from synthetic.scenario import RAW_FORMATS

__all__ = ["write_raw_videos", "case_timing", "first_image_no", "header_exposure_us", "video_suffixes",
           "TRIGGER_TIME_UTC", "SERIAL_BASE"]

#: Trigger time stamp written into every CINE header (a fixed instant: the files are reproducible).
TRIGGER_TIME_UTC = _dt.datetime(2026, 1, 1, 12, 0, 0, tzinfo=_dt.timezone.utc)
#: Camera serial numbers in the headers: this + the camera's index in the scenario.
SERIAL_BASE = 2000
_SUFFIX = {"cine": ".cine", "mraw": ".mraw"}


def first_image_no(sc, cam_spec):
    """Trigger-relative image number of a camera's video frame 0 (``video_start_frame - trigger_frame``)."""
    return int(cam_spec.video_start_frame) - int(sc.trigger_frame)


def header_exposure_us(sc):
    """Exposure written into the headers (us): ``exposure_us``, else the blur shutter, else 1 / fps."""
    if sc.render.exposure_us > 0:
        return float(sc.render.exposure_us)
    if sc.render.motion_blur_shutter > 0:
        return sc.render.motion_blur_shutter * 1e6 / sc.fps
    return 1e6 / sc.fps


def video_suffixes(sc):
    """Suffix of each camera's ``video`` path in case.toml: ``""`` (frame folder), ``.cine``, ``.mraw``."""
    return {c.id: _SUFFIX.get(sc.camera_format(c.id), "") for c in sc.cameras}


def write_raw_videos(sc, video_dir, keep_frames=False):
    """Pack the rendered PNG frames of every RAW-format camera into its ``.cine`` / ``.mraw``.

    Parameters
    ----------
    sc : synthetic.scenario.Scenario
    video_dir : path-like
        Holds ``<cam>/frame_NNNNNN.png`` (video frames) from :func:`synthetic.render.render_world`;
        receives ``<cam>.cine`` or ``<cam>.mraw`` + ``<cam>.cihx``.
    keep_frames : bool
        Keep the PNG folders (debugging, tests); by default they are removed once the RAW file is
        complete.

    Returns
    -------
    dict cam_id -> Path
        The RAW files written.

    Raises
    ------
    MdhInputError
        A camera's folder does not hold one frame per recorded scenario frame.
    """
    from synthetic import rawfile

    video_dir = Path(video_dir)
    out = {}
    for index, c in enumerate(sc.cameras):
        fmt = sc.camera_format(c.id)
        if fmt not in RAW_FORMATS:
            continue
        folder = video_dir / c.id
        files = sorted(folder.glob("frame_*.png"))
        n = sc.n_frames - c.video_start_frame
        if len(files) != n or (files and files[-1].name != f"frame_{n - 1:06d}.png"):
            raise MdhInputError(f"{folder}: {len(files)} rendered frames, the {fmt} file needs {n} "
                                f"(frames {c.video_start_frame}..{sc.n_frames - 1} of the scenario)")

        def frames(files=files):
            for f in files:
                img = cv2.imread(str(f), cv2.IMREAD_UNCHANGED)
                if img is None:
                    raise MdhInputError(f"{f}: not a readable image")
                yield img

        w, h = c.image_size
        path = video_dir / f"{c.id}{_SUFFIX[fmt]}"
        common = dict(width=int(w), height=int(h), n_frames=n, fps=float(sc.fps), bit_depth=sc.render.bit_depth,
                      first_image_no=first_image_no(sc, c), exposure_us=header_exposure_us(sc),
                      serial=SERIAL_BASE + index)
        if fmt == "cine":
            rawfile.write_cine(path, frames(), trigger_time_utc=TRIGGER_TIME_UTC,
                               cine_name=f"mdh synth {sc.name} {c.id}",
                               black_level_dn=int(round(sc.render.black_level_dn)), **common)
        else:
            rawfile.write_mraw(path, frames(), camera_name=f"mdh synthetic mono camera {index}",
                               saved=TRIGGER_TIME_UTC, **common)
        out[c.id] = path
        if not keep_frames:
            shutil.rmtree(folder)
    return out


def case_timing(sc, videos=None):
    """``first_frame_time_ms``, ``time_offset_ms`` per camera (or None) and their comments.

    With a RAW file for every camera (``videos``) the values are read back from the headers as
    ``mdh init`` does (:func:`mdh_core.io.timing.header_offsets_ms`,
    :func:`~mdh_core.io.timing.trigger_time_ms`) and checked against the scenario; otherwise
    they are the scenario's (``trigger_frame``, ``video_start_frame``), offsets only when a
    camera starts later.

    Parameters
    ----------
    sc : synthetic.scenario.Scenario
    videos : dict cam_id -> Path, optional
        RAW files of :func:`write_raw_videos`.

    Returns
    -------
    first_frame_time_ms : float
    time_offsets_ms : dict cam_id -> float or None
    notes : dict key -> str
        Comment lines for case.toml (``"first_frame_time_ms"`` and camera ids).
    """
    from mdh_core.io import timing
    from mdh_core.io.video_info import read_video_header

    period_ms = 1000.0 / sc.fps
    want = {c.id: c.video_start_frame * period_ms for c in sc.cameras}
    videos = videos or {}
    if all(c.id in videos for c in sc.cameras):
        headers = {c.id: read_video_header(videos[c.id]) for c in sc.cameras}
        offsets = timing.header_offsets_ms(sc.fps, headers)
        t0 = timing.trigger_time_ms(sc.fps, headers)
        if offsets is None or any(abs(offsets[c] - want[c]) > 1e-9 for c in want) or \
                abs(t0 - sc.first_frame_time_ms) > 1e-9:
            raise RuntimeError(f"RAW headers give offsets {offsets} ms and frame 0 at {t0} ms; the scenario says "
                               f"{want} ms and {sc.first_frame_time_ms} ms (a writer bug)")
        lo = min(h.first_image_no for h in headers.values())
        notes = {c: (f"from the video header: frame 0 is image {h.first_image_no:+d} relative to the trigger "
                     f"(earliest camera: image {lo:+d}), at {sc.fps:g} fps") for c, h in headers.items()}
        notes["first_frame_time_ms"] = ("from the video headers: the earliest camera's frame 0 relative to the "
                                        "trigger, so time_ms is the time since the trigger")
        return float(t0), offsets, notes
    notes = {}
    if sc.trigger_frame:
        notes["first_frame_time_ms"] = f"scenario trigger_frame = {sc.trigger_frame}: time_ms is the time since the trigger"
    if not any(want.values()):
        return sc.first_frame_time_ms, None, notes
    for c in sc.cameras:
        notes[c.id] = f"scenario video_start_frame = {c.video_start_frame}: its video frame 0 is case frame {c.video_start_frame}"
    return sc.first_frame_time_ms, want, notes
