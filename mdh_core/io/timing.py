"""The case's one time line: per-camera ``time_offset_ms``, frame rates from the video headers.

Case frame ``k`` is at ``time_ms = first_frame_time_ms + k * 1000 / fps``; camera ``c``'s video
frame ``f`` is at ``first_frame_time_ms + time_offset_ms_c + f * 1000 / fps``. So video frame
``f`` of camera ``c`` shows case frame ``k = f + frame_shift_c`` with
``frame_shift_c = time_offset_ms_c * fps / 1000``, which must be a whole number of frames
(within :data:`FRAME_SHIFT_TOL_FRAMES`): frames of different cameras are matched by time, exactly.

* ``tracks.csv``, seeds, corrections and hints: ``frame`` is the camera's own video frame index
  (what a person reads in that video).
* ``poses.csv``, ``cameras.csv``, ``distances.csv``, ``kinematics.csv``: ``frame`` is the case
  frame and ``time_ms = first_frame_time_ms + frame * 1000 / fps``.

Without offsets (all 0) the two numberings coincide, as before.

Default offsets from the video headers (:func:`header_offsets_ms`): when no camera of the case
gives ``time_offset_ms`` and every camera's video is a Phantom CINE or Photron MRAW whose header
has the trigger-relative number of its frame 0 (``first_image_no``), camera ``c``'s offset is
``(first_image_no_c - min_c first_image_no) * 1000 / fps``: the camera that started recording
first has offset 0, so case frame 0 is its video frame 0 and no case frame is negative.
``first_frame_time_ms`` keeps its own default 0; ``mdh init`` writes
``first_frame_time_ms = min_c first_image_no * 1000 / fps`` so that ``time_ms`` is the time since
the trigger.
"""

from __future__ import annotations

from pathlib import Path

from mdh_core.errors import MdhInputError

#: A camera's ``time_offset_ms * fps / 1000`` must be within this many frames of a whole number
#: (1 % of a frame period); otherwise its frames fall between the case frames and the case is refused.
FRAME_SHIFT_TOL_FRAMES = 0.01
#: Relative difference between the case ``fps`` and a video header's frame rate beyond which the
#: case is refused (unless ``check_video_fps = false``); also between two cameras' header rates.
VIDEO_FPS_RTOL = 1e-4
#: Video formats whose header gives the frame rate and the trigger position mdh checks and uses.
HEADER_SUFFIXES = (".cine", ".mraw")


def frame_shift(case_path, cam_id, time_offset_ms, fps):
    """Case frames between a camera's video frame and the case frame at the same instant.

    Parameters
    ----------
    case_path : path-like
        The case file (for the message).
    cam_id : str
    time_offset_ms : float
        The camera's ``time_offset_ms``, ms.
    fps : float
        The case frame rate, frames/s.

    Returns
    -------
    int
        ``frame_shift``: video frame ``f`` of the camera is case frame ``f + frame_shift``.

    Raises
    ------
    MdhInputError
        The offset is not a whole number of frames (within :data:`FRAME_SHIFT_TOL_FRAMES`).
    """
    shift_frames = time_offset_ms * fps / 1000.0
    whole = round(shift_frames)
    if abs(shift_frames - whole) > FRAME_SHIFT_TOL_FRAMES:
        raise MdhInputError(
            f"{case_path}: [cameras.{cam_id}] time_offset_ms = {time_offset_ms:g} is {shift_frames:.4g} frames at "
            f"{fps:g} fps, not a whole number of frames (within {FRAME_SHIFT_TOL_FRAMES:g}); mdh matches the "
            f"cameras' frames by time and does not interpolate between frames")
    return int(whole)


def header_of(video):
    """The :class:`~mdh_core.io.video_info.VideoHeader` of a CINE/MRAW video that exists, else None.

    Also None where the video readers are not installed: in the Blender add-on's vendored core
    (no OpenCV), which cannot show CINE/MRAW videos anyway (write offsets into the case, as
    ``mdh init`` does, to keep them there).
    """
    if video is None or Path(video).suffix.lower() not in HEADER_SUFFIXES or not Path(video).is_file():
        return None
    import importlib

    try:   # imported by name: the add-on's build (scripts/build_addon.py) vendors no video reader
        video_info = importlib.import_module("mdh_core.io.video_info")
    except ImportError:
        return None
    return video_info.read_video_header(video)


def check_header_fps(case_path, fps, headers):
    """Refuse a case whose ``fps`` differs from a video header's rate, or cameras at different rates.

    Parameters
    ----------
    case_path : path-like
    fps : float
        The case frame rate, frames/s.
    headers : dict camera id -> VideoHeader or None

    Raises
    ------
    MdhInputError
        One line naming the camera(s), both rates and ``check_video_fps = false``.
    """
    rates = {c: h.fps for c, h in headers.items() if h is not None and h.fps is not None}
    if not rates:
        return
    first = next(iter(rates))
    for c, r in rates.items():
        if abs(r - rates[first]) > VIDEO_FPS_RTOL * rates[first]:
            raise MdhInputError(
                f"{case_path}: [cameras.{c}] video header frame rate {r:g} fps differs from [cameras.{first}]'s "
                f"{rates[first]:g} fps: mdh needs one frame rate for every camera of a case (set the case fps and "
                f"check_video_fps = false only if the headers are wrong)")
    for c, r in rates.items():
        if abs(r - fps) > VIDEO_FPS_RTOL * r:
            raise MdhInputError(
                f"{case_path}: fps = {fps:g} differs from the {r:g} fps of [cameras.{c}]'s video header "
                f"({headers[c].path}); correct fps, or set check_video_fps = false to keep it")


def header_offsets_ms(fps, headers):
    """Default ``time_offset_ms`` per camera from the headers' trigger positions, or None.

    Parameters
    ----------
    fps : float
        The case frame rate, frames/s.
    headers : dict camera id -> VideoHeader or None

    Returns
    -------
    dict camera id -> float or None
        ``(first_image_no_c - min first_image_no) * 1000 / fps`` ms; None unless every camera's
        header gives ``first_image_no``.
    """
    nos = {c: (None if h is None else h.first_image_no) for c, h in headers.items()}
    if not nos or any(n is None for n in nos.values()):
        return None
    first = min(nos.values())
    return {c: (n - first) * 1000.0 / fps for c, n in nos.items()}


def trigger_time_ms(fps, headers):
    """Time of the earliest camera's frame 0 relative to the trigger, ms (None without trigger info).

    ``min_c first_image_no * 1000 / fps``: with it as ``first_frame_time_ms`` and the offsets of
    :func:`header_offsets_ms`, ``time_ms`` is the time since the trigger.
    """
    nos = [None if h is None else h.first_image_no for h in headers.values()]
    if not nos or any(n is None for n in nos):
        return None
    return min(nos) * 1000.0 / fps


def tracks_in_case_frames(case, tracks):
    """2-D tracks with each row's video frame replaced by its case frame (``frame + frame_shift``).

    Rows that fall before case frame 0 (a camera with a negative offset recording before
    ``first_frame_time_ms``) are left out, with one message line per camera (the caller warns).

    Parameters
    ----------
    case : mdh_core.io.case.Case
    tracks : mdh_core.io.tables.Tracks
        ``frame`` = each camera's video frame.

    Returns
    -------
    tracks : Tracks
        ``frame`` = case frame.
    messages : list of str
        The warnings to issue.
    """
    import numpy as np

    from mdh_core.io.tables import Tracks

    shift = {c: spec.frame_shift for c, spec in case.cameras.items()}
    if not any(shift.values()) or len(tracks) == 0:
        return tracks, []
    frame = tracks.frame + np.array([shift.get(c, 0) for c in tracks.camera], dtype=tracks.frame.dtype)
    out = Tracks(frame, tracks.camera, tracks.target, tracks.uv_px, tracks.quality, tracks.source)
    msgs = []
    early = frame < 0
    for c in sorted(set(tracks.camera[early])):
        n = int(np.count_nonzero(early & (tracks.camera == c)))
        msgs.append(f"{tracks.source}: camera {c}: {n} row(s) before case frame 0 (time_offset_ms = "
                    f"{case.cameras[c].time_offset_ms:g}) left out; set first_frame_time_ms earlier to keep them")
    return (out.select(~early) if early.any() else out), msgs


#: A body seen by two or more cameras whose median reprojection rms exceeds this many times the
#: car targets' median rms (dimensionless) ...
TIMING_SUSPECT_RMS_RATIO = 4.0
#: ... and this many px gets a warning that the cameras' frames may not be simultaneous (a
#: missing or wrong ``time_offset_ms``). On the synthetic two-camera case (0.08 px noise) a
#: 5-frame offset left out gives 1.2 px against 0.17 px of the car; with it 0.10 against 0.09.
TIMING_SUSPECT_RMS_MIN_PX = 0.5


def timing_suspect_message(body, cam_ids, body_rms_px, car_rms_px):
    """One warning line when a multi-camera body fits much worse than the car targets, else None.

    Parameters
    ----------
    body : str
    cam_ids : list of str
        The case's cameras (two or more).
    body_rms_px : ndarray (F,)
        The body's reprojection rms per frame, px (NaN where not solved).
    car_rms_px : ndarray (F, C)
        Each camera's car-target reprojection rms per frame, px (NaN where not solved).

    Returns
    -------
    str or None
    """
    import numpy as np

    b, c = body_rms_px[np.isfinite(body_rms_px)], car_rms_px[np.isfinite(car_rms_px)]
    if len(cam_ids) < 2 or not len(b) or not len(c):
        return None
    b_px, c_px = float(np.median(b)), float(np.median(c))
    if b_px <= TIMING_SUSPECT_RMS_MIN_PX or b_px <= TIMING_SUSPECT_RMS_RATIO * c_px:
        return None
    return (f"body {body!r}: median reprojection rms {b_px:.2f} px in cameras {', '.join(cam_ids)} against "
            f"{c_px:.2f} px of the car targets: the cameras' frames may not be simultaneous (check each "
            f"[cameras.<id>] time_offset_ms) or a calibration is off")
