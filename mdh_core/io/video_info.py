"""A video's header as a person reads it: size, bit depth, frame rate, frames, trigger, exposure, camera.

:func:`read_video_header` opens the video with :func:`mdh_core.io.video.open_video` (so every
check the readers make applies) and adds what each format's header says beyond that:

* Phantom CINE: the CINEFILEHEADER (first image number relative to the trigger, trigger time)
  and the SETUP block (exposure ``ShutterNs``, camera version and serial, black/white level),
  as parsed by :mod:`mdh_core.io.cine_header` for :class:`~mdh_core.io.video.CineReader`.
* Photron MRAW: the ``.cihx`` XML (``frameInfo/startFrame``, ``recordInfo/shutterSpeedNsec``,
  ``deviceInfo/deviceName``...) or the ``.cih`` text lines (``Start Frame : 52``), as parsed by
  :mod:`mdh_core.io.cih_header` for :class:`~mdh_core.io.video.MrawReader`.
* Image folders: size, bit depth and count from the images; no rate, exposure or camera.
* AVI/MP4/MOV/MKV: OpenCV's frame count, size, rate and codec (FourCC).

Units are in the field names; None where the file does not say.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
from dataclasses import dataclass, field

import cv2

from mdh_core.io.video import CineReader, ImageFolderReader, MrawReader, OpenCVVideoReader, open_video

#: Value of :attr:`VideoHeader.format` per reader.
FORMAT_NAMES = {
    CineReader: "phantom_cine",
    MrawReader: "photron_mraw",
    ImageFolderReader: "image_folder",
    OpenCVVideoReader: "opencv_video",
}
#: What each format is called in the printed header.
FORMAT_TITLES = {
    "phantom_cine": "Phantom CINE",
    "photron_mraw": "Photron MRAW",
    "image_folder": "image folder",
    "opencv_video": "video (OpenCV)",
}


@dataclass(frozen=True)
class VideoHeader:
    """What a video's header says, in mdh's units (px, frames/s, us).

    Attributes
    ----------
    path : str
        The video as given (for MRAW the ``.mraw`` file).
    format : str
        ``"phantom_cine"``, ``"photron_mraw"``, ``"image_folder"`` or ``"opencv_video"``.
    width_px, height_px : int
        Frame size in px.
    bit_depth : int
        Significant bits per sample of the frames mdh reads (8, 10, 12, 16).
    dtype : str
        Sample type of the frames mdh reads, ``"uint8"`` or ``"uint16"``.
    colour : str
        ``"mono"``, ``"rgb"`` or ``"cfa"`` (raw colour-filter-array mosaic).
    bayer_pattern : str or None
        For ``"cfa"``, the colours of the top-left 2x2 pixels (``"GBRG"``), None if unknown.
    n_frames : int
        Frames in the file; mdh numbers them 0..n_frames-1.
    fps : float or None
        Frame rate, frames/s.
    duration_ms : float or None
        ``n_frames * 1000 / fps``.
    exposure_us : float or None
        Exposure (shutter) time per frame, microseconds.
    first_image_no : int or None
        The camera's number of frame 0 relative to the trigger (Phantom ``FirstImageNo``,
        Photron ``startFrame``): frame ``k`` is image ``first_image_no + k``, the trigger
        image is number 0.
    trigger_time_utc : str or None
        Trigger time, ISO 8601 UTC (Phantom CINE only).
    camera_model, camera_serial : str or None
    extra : dict
        Format-specific fields (str -> str, int or float), e.g. CINE ``black_level``.
    """

    path: str
    format: str
    width_px: int
    height_px: int
    bit_depth: int
    dtype: str
    colour: str
    bayer_pattern: str | None
    n_frames: int
    fps: float | None
    duration_ms: float | None
    exposure_us: float | None
    first_image_no: int | None
    trigger_time_utc: str | None
    camera_model: str | None
    camera_serial: str | None
    extra: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        """The fields as a JSON-ready dict (the keys of ``mdh info --json``, in this order)."""
        return dataclasses.asdict(self)


def read_video_header(path) -> VideoHeader:
    """Read a video's header.

    Parameters
    ----------
    path : path-like
        Anything :func:`mdh_core.io.video.open_video` opens.

    Returns
    -------
    header : VideoHeader

    Raises
    ------
    MdhInputError
        Missing file, unknown type or corrupt header (one line naming the file).
    """
    with open_video(path) as reader:
        fmt = FORMAT_NAMES[type(reader)]
        own = {
            "phantom_cine": _cine_fields,
            "photron_mraw": _mraw_fields,
            "image_folder": _folder_fields,
            "opencv_video": _opencv_fields,
        }[fmt](reader)
        w, h = reader.image_size
        fps = reader.fps
        return VideoHeader(
            path=str(reader.path), format=fmt, width_px=int(w), height_px=int(h),
            bit_depth=int(reader.bit_depth), dtype=str(reader.dtype), n_frames=int(reader.n_frames),
            fps=fps, duration_ms=None if fps is None else reader.n_frames * 1000.0 / fps, **own,
        )


def _fields(colour="mono", bayer_pattern=None, exposure_us=None, first_image_no=None,
            trigger_time_utc=None, camera_model=None, camera_serial=None, extra=None):
    """The format-specific part of a VideoHeader, with None for what is unknown."""
    return dict(colour=colour, bayer_pattern=bayer_pattern, exposure_us=exposure_us,
                first_image_no=first_image_no, trigger_time_utc=trigger_time_utc,
                camera_model=camera_model, camera_serial=camera_serial, extra=extra or {})


# --------------------------------------------------------------------------- Phantom CINE

def _cine_time_utc(seconds: int, fractions: int) -> str | None:
    """ISO 8601 UTC of a CINE TIME64 (seconds since 1970 + fractions in units of 2**-32 s)."""
    if not seconds:
        return None
    stamp = _dt.datetime.fromtimestamp(seconds, tz=_dt.timezone.utc)
    stamp += _dt.timedelta(microseconds=round(fractions * 1e6 / 2**32))
    return stamp.isoformat(timespec="microseconds").replace("+00:00", "Z")


def _cine_fields(reader: CineReader) -> dict:
    hdr = reader.header
    setup = hdr.setup
    cfa_code = setup["CFA"] & 0xFF
    if hdr.compression == 0 and hdr.bit_count in (24, 48):
        colour = "rgb"
    elif hdr.compression == 2 and cfa_code:
        colour = "cfa"
    else:
        colour = "mono"
    # ShutterNs (ns) exists since setup version ~ 2006; older files only have Shutter (us).
    exposure_us = setup["ShutterNs"] / 1000.0 if setup["ShutterNs"] else (float(setup["Shutter"]) or None)
    serial = setup["Serial"]
    version = setup["CameraVersion"]
    extra = {
        "camera_version": version,
        "firmware_version": setup["FirmwareVersion"],
        "cine_name": setup["CineName"].strip(),
        "real_bpp": setup["RealBPP"],
        "cfa_code": cfa_code,
        "black_level": setup["BlackLevel"],
        "white_level": setup["WhiteLevel"],
        "post_trigger_frames": setup["PostTrigger"],
        "total_image_count": hdr.total_image_count,
        "first_movie_image_no": hdr.first_movie_image,
        "image_encoding": {0: "uncompressed", 256: "packed 10 bit", 1024: "packed 12 bit"}.get(
            hdr.encoding, str(hdr.encoding)),
    }
    return _fields(
        colour=colour, bayer_pattern=reader.bayer_pattern, exposure_us=exposure_us,
        first_image_no=reader.first_image_no,
        trigger_time_utc=_cine_time_utc(hdr.trigger_seconds, hdr.trigger_fractions),
        camera_model=f"Phantom (camera version {version})" if version else None,
        camera_serial=str(serial) if serial else None, extra=extra,
    )


# --------------------------------------------------------------------------- Photron MRAW

def _mraw_fields(reader: MrawReader) -> dict:
    cih = reader.header
    extra = {"header_file": cih.path.name, "colour_type": cih.colour_type, "saved": cih.saved,
             "firmware": cih.firmware, "recorded_frames": cih.recorded_frames,
             "effective_bit_side": cih.effective_bit_side}
    return _fields(
        colour="cfa" if reader._raw_colour else "mono", exposure_us=cih.exposure_us,
        first_image_no=cih.start_frame, camera_model=cih.camera_type or None,
        camera_serial=cih.camera_serial or None,
        extra={k: v for k, v in extra.items() if v is not None},
    )


# --------------------------------------------------------------------------- folders, OpenCV

def _folder_fields(reader: ImageFolderReader) -> dict:
    first = reader.read(0)
    return _fields(colour="rgb" if first.ndim == 3 else "mono", extra={
        "first_file": reader.files[0].name, "last_file": reader.files[-1].name,
        "first_number": reader.numbers[0], "last_number": reader.numbers[-1]})


def _opencv_fields(reader: OpenCVVideoReader) -> dict:
    code = int(reader._cap.get(cv2.CAP_PROP_FOURCC))
    fourcc = "".join(chr((code >> (8 * i)) & 0xFF) for i in range(4)).strip("\0 ") if code > 0 else ""
    extra = {"fourcc": fourcc} if fourcc.isprintable() and fourcc else {}
    return _fields(colour="rgb", extra=extra)


# --------------------------------------------------------------------------- text

def format_header(header: VideoHeader) -> str:
    """The header as lines of text for a person (what ``mdh info`` prints)."""
    h = header
    unknown = "not in the file"
    colour = {"mono": "mono", "rgb": "colour (RGB)",
              "cfa": f"raw colour mosaic ({h.bayer_pattern or 'pattern unknown'})"}[h.colour]
    rows = [
        ("size", f"{h.width_px} x {h.height_px} px, {h.bit_depth} bit ({h.dtype}), {colour}"),
        ("frames", f"{h.n_frames} (mdh frames 0..{h.n_frames - 1})"),
        ("frame rate", unknown if h.fps is None else f"{h.fps:g} fps ({h.duration_ms:.6g} ms recorded)"),
        ("exposure", unknown if h.exposure_us is None else f"{h.exposure_us:.6g} us"),
        ("trigger", unknown if h.first_image_no is None else
         f"frame 0 is image {h.first_image_no:+d} relative to the trigger image 0"
         + ("" if h.fps is None else f" ({h.first_image_no * 1000.0 / h.fps:+.6g} ms)")),
    ]
    if h.trigger_time_utc:
        rows.append(("trigger time", h.trigger_time_utc))
    if h.camera_model or h.camera_serial:
        rows.append(("camera", f"{h.camera_model or 'model unknown'}, serial {h.camera_serial or 'unknown'}"))
    rows += [(k.replace("_", " "), str(v)) for k, v in h.extra.items()]
    width = max(len(k) for k, _ in rows)
    return "\n".join([f"{h.path}: {FORMAT_TITLES[h.format]}"] + [f"  {k:<{width}}  {v}" for k, v in rows])
