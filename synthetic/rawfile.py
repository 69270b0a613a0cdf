"""Write a camera's frames as high-speed camera RAW files: Phantom ``.cine`` and Photron ``.mraw`` + ``.cihx``.

Synthetic cases (:mod:`synthetic.fastcase`, ``SynthSpec(video_format="cine" | "mraw")``, and the
Blender path's ``[render] format = "cine" | "mraw"``, :mod:`synthetic.rawcase`) use these
so that ``mdh track`` / ``mdh run`` read the formats the lab's cameras write, through mdh's own
readers (:mod:`mdh_core.io.video`, :mod:`mdh_core.io.cine_header`, :mod:`mdh_core.io.cih_header`),
and so that the header facts mdh uses (frame rate, trigger position, exposure, bit depth) come
from a real header, not from the case file.

Why hand-written: no Python library writes either format (pycine and pyMRAW only read; Phantom's
and Photron's SDKs are Windows binaries). Both are simple: the layouts below are the ones mdh's
readers parse, cross-checked field by field against the real files in
``/work/shared/data/highspeed_raw/`` (tests/test_rawfile.py).

Phantom CINE (Vision Research "Cine File Format"; offsets as in :mod:`mdh_core.io.cine_header`):
    a 44-byte CINEFILEHEADER, a 40-byte BITMAPINFOHEADER, the SETUP block
    (:data:`CINE_SETUP_BLOCK_BYTES` bytes, all zero but the fields of
    :data:`mdh_core.io.cine_header.SETUP_FIELDS` that mdh reads), the int64 image offset table,
    then per image an 8-byte annotation block (its size, 8, and the image's byte count) and the
    pixels. 12-bit data are packed 12 bit (P12L, 2 samples in 3 bytes, big-endian bit order, rows
    top-down); 8-bit data are uncompressed, rows bottom-up; ``biHeight`` is positive, as in the
    files Phantom cameras write.

Photron MRAW (FASTCAM Viewer file description): the ``.mraw`` holds the frames one after the
    other with no header, 12 bit packed the same way (8 bit: one byte per sample); the ``.cihx``
    beside it is an XML document ``<cih>`` with the fields :mod:`mdh_core.io.cih_header` reads
    (resolution, ``colorInfo/bit``, ``effectiveBit``, ``frameInfo/totalFrame`` and
    ``startFrame``, ``recordInfo/recordRate``, ``shutterSpeed`` and ``shutterSpeedNsec``,
    ``deviceInfo``). Real ``.cihx`` files start with a binary preamble before ``<?xml``; readers
    (mdh's and pyMRAW's) skip to the XML, so none is written.

Frames are taken from an iterable and written one at a time: memory is one frame, whatever the
length. Files are written under a temporary name and renamed when complete (no half-written
file under the final name).
"""

from __future__ import annotations

import datetime as _dt
import math
import os
import struct
import tempfile
from pathlib import Path
from xml.sax.saxutils import escape

import numpy as np

from mdh_core.errors import MdhInputError
from mdh_core.io.cine_header import BITMAPINFOHEADER_BYTES, CINEFILEHEADER_BYTES, IMAGE_OFFSET_BYTES, SETUP_FIELDS

__all__ = ["pack_12bit", "write_cine", "write_mraw", "RAW_BIT_DEPTHS"]

#: Significant bits per sample the writers store: 8 (one byte) or 12 (packed, 2 samples in 3 bytes).
RAW_BIT_DEPTHS = (8, 12)
#: Bytes of the SETUP block written: the span between ``OffSetup`` and ``OffImageOffsets`` of the
#: real Phantom file chart1.cine (v4001 camera software), which covers every SETUP field mdh reads.
CINE_SETUP_BLOCK_BYTES = 10428
#: Bytes of the per-image annotation block: its own size (uint32) and the image size (uint32), no text.
CINE_ANNOTATION_BYTES = 8
#: CINE file version, ``CINEFILEHEADER.Version`` (chart1.cine has 1).
CINE_VERSION = 1
#: ``BITMAPINFOHEADER.biCompression``: uncompressed, and packed 12 bit (P12L).
CINE_BI_RGB = 0
CINE_BI_PACKED_12L = 1024
#: ``CINEFILEHEADER.Compression`` 0: grey (mono), not raw CFA.
CINE_COMPRESSION_GREY = 0
#: Camera version written in the SETUP (``CameraVersion``): 0 = not a real camera.
CINE_CAMERA_VERSION = 0
#: Fractions of a second in a CINE TIME64 (units of 2**-32 s).
TIME64_FRACTIONS = 2 ** 32
_CFH = struct.Struct("<2sHHHiIiIIIIII")
_BIH = struct.Struct("<IiiHHIIiiII")
#: Nanoseconds per microsecond, microseconds per second.
_NS_PER_US = 1000
_US_PER_S = 1e6


def pack_12bit(samples: np.ndarray) -> np.ndarray:
    """Pack 12-bit samples, 2 in 3 bytes, big-endian bit order (Photron MRAW, Phantom P12L).

    The inverse of :func:`mdh_core.io.video.unpack_12bit`: ``s0, s1`` -> ``b0 = s0 >> 4``,
    ``b1 = (s0 & 0xF) << 4 | s1 >> 8``, ``b2 = s1 & 0xFF``.

    Parameters
    ----------
    samples : ndarray of integers, any shape with an even number of elements, values 0..4095

    Returns
    -------
    packed : ndarray of uint8, shape (3 * samples.size // 2,)
    """
    s = np.asarray(samples).reshape(-1)
    if s.size % 2:
        raise ValueError(f"12-bit packing needs an even number of samples, got {s.size}")
    if s.size and (int(s.min()) < 0 or int(s.max()) > 4095):
        raise ValueError(f"12-bit packing needs values 0..4095, got {int(s.min())}..{int(s.max())}")
    s = s.astype(np.uint16, copy=False)
    s0, s1 = s[0::2], s[1::2]
    out = np.empty(3 * s0.size, dtype=np.uint8)
    out[0::3] = s0 >> 4
    out[1::3] = ((s0 & 0x0F) << 4) | (s1 >> 8)
    out[2::3] = s1 & 0xFF
    return out


def _check(path, width, height, n_frames, fps, bit_depth, exposure_us):
    def bad(what):
        raise MdhInputError(f"{path}: cannot write the RAW video: {what}")

    if bit_depth not in RAW_BIT_DEPTHS:
        bad(f"bit_depth {bit_depth!r} is not one of {RAW_BIT_DEPTHS}")
    ints = isinstance(width, (int, np.integer)) and isinstance(height, (int, np.integer))
    if not (ints and width > 0 and height > 0):
        bad(f"image size {width!r} x {height!r} px is not two positive integers")
    if bit_depth == 12 and (width * height) % 2:
        bad(f"{width} x {height} px has an odd number of pixels, which 12-bit packing cannot store")
    if not (isinstance(n_frames, (int, np.integer)) and n_frames >= 1):
        bad(f"n_frames {n_frames!r} is not a positive integer")
    if not (math.isfinite(fps) and fps > 0 and float(fps).is_integer()):
        bad(f"fps {fps!r} is not a positive whole number of frames/s (the CINE header stores an integer rate)")
    if not (math.isfinite(exposure_us) and 0 < exposure_us <= _US_PER_S / fps):
        bad(f"exposure {exposure_us!r} us is not in (0, 1/fps]")


def _frame_bytes(img, k, width, height, bit_depth, path):
    """One frame's pixel bytes (P12L / MRAW 12-bit packed, or 8-bit), top row first."""
    a = np.asarray(img)
    if a.shape != (height, width):
        raise MdhInputError(f"{path}: frame {k} is {a.shape}, expected ({height}, {width})")
    if bit_depth == 8:
        if a.dtype != np.uint8:
            raise MdhInputError(f"{path}: frame {k} is {a.dtype}, 8-bit RAW needs uint8")
        return a
    if a.dtype.kind not in "ui" or (a.size and int(a.max()) > 4095):
        raise MdhInputError(f"{path}: frame {k}: 12-bit RAW needs integer values 0..4095")
    return pack_12bit(a)


class _AtomicFile:
    """A binary file written under a temporary name beside ``path`` and renamed on success."""

    def __init__(self, path: Path):
        self.path = Path(path)

    def __enter__(self):
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, self.tmp = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=".tmp", dir=self.path.parent)
        self.f = os.fdopen(fd, "wb")
        return self.f

    def __exit__(self, exc_type, *rest):
        try:
            self.f.close()
            if exc_type is None:
                os.chmod(self.tmp, 0o666 & ~_umask())
                os.replace(self.tmp, self.path)
        finally:
            if os.path.exists(self.tmp):
                os.unlink(self.tmp)
        return False


def _umask():
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _write_frames(f, frames, n_frames, width, height, bit_depth, path, per_frame_prefix=b"", bottom_up=False):
    count = 0
    for k, img in enumerate(frames):
        if k >= n_frames:
            raise MdhInputError(f"{path}: more than the {n_frames} frames announced in the header")
        data = _frame_bytes(img, k, width, height, bit_depth, path)
        if bottom_up:
            data = np.ascontiguousarray(data[::-1])
        f.write(per_frame_prefix)
        f.write(memoryview(np.ascontiguousarray(data)).cast("B"))
        count += 1
    if count != n_frames:
        raise MdhInputError(f"{path}: {count} frames given, the header announces {n_frames}")


def _time64(trigger_time_utc):
    """(seconds since 1970 UTC, fractions in 2**-32 s) of a datetime (None: 0, 0)."""
    if trigger_time_utc is None:
        return 0, 0
    t = trigger_time_utc.astimezone(_dt.timezone.utc)
    epoch = _dt.datetime(1970, 1, 1, tzinfo=_dt.timezone.utc)
    us = (t - epoch) // _dt.timedelta(microseconds=1)
    seconds, micro = divmod(us, 1_000_000)
    return int(seconds), min(TIME64_FRACTIONS - 1, round(micro * TIME64_FRACTIONS / 1_000_000))


def write_cine(path, frames, *, width, height, n_frames, fps, bit_depth=12, first_image_no=0,
               exposure_us=None, trigger_time_utc=None, serial=0, cine_name="mdh synthetic", black_level_dn=0):
    """Write mono frames as a Phantom ``.cine`` file.

    Parameters
    ----------
    path : path-like
        The ``.cine`` file (replaced if it exists).
    frames : iterable of ndarray, shape (height, width)
        ``n_frames`` frames in order, uint16 values 0..4095 (``bit_depth`` 12) or uint8 (8).
    width, height : int
        Image size, px.
    n_frames : int
    fps : float
        Frame rate, frames/s (a whole number: ``Setup.FrameRate`` is an integer).
    bit_depth : {12, 8}
        12: packed 12 bit (P12L); 8: uncompressed 8 bit.
    first_image_no : int
        Trigger-relative number of frame 0 (``FirstImageNo``; the trigger image is 0).
    exposure_us : float, optional
        Exposure per frame, us (default: 1/fps). Stored as ``ShutterNs`` (ns) and ``Shutter`` (us).
    trigger_time_utc : datetime, optional
        Trigger time (``TriggerTime``, TIME64); None writes 0 (unknown).
    serial : int
        Camera serial number (``Setup.Serial``).
    cine_name : str
        ``Setup.CineName`` (at most 255 latin-1 characters).
    black_level_dn : int
        ``Setup.BlackLevel``: the sensor's dark level in the data (DN), 0..full scale - 1.

    Returns
    -------
    Path

    Raises
    ------
    MdhInputError
        A bad parameter, a frame of the wrong shape, type or range, or not ``n_frames`` frames;
        nothing is left under ``path``.
    """
    path = Path(path)
    exposure_us = float(_US_PER_S / fps if exposure_us is None else exposure_us)
    _check(path, width, height, n_frames, fps, bit_depth, exposure_us)
    if not (isinstance(black_level_dn, (int, np.integer)) and 0 <= black_level_dn < 2 ** bit_depth - 1):
        raise MdhInputError(f"{path}: cannot write the RAW video: black level {black_level_dn!r} DN is not an "
                            f"integer in [0, {2 ** bit_depth - 1})")
    frame_bytes = width * height * bit_depth // 8
    off_bih = CINEFILEHEADER_BYTES
    off_setup = off_bih + BITMAPINFOHEADER_BYTES
    off_offsets = off_setup + CINE_SETUP_BLOCK_BYTES
    off_first = off_offsets + IMAGE_OFFSET_BYTES * n_frames
    stride = CINE_ANNOTATION_BYTES + frame_bytes
    offsets = off_first + stride * np.arange(n_frames, dtype="<i8")
    seconds, fractions = _time64(trigger_time_utc)
    head = _CFH.pack(b"CI", CINEFILEHEADER_BYTES, CINE_COMPRESSION_GREY, CINE_VERSION, int(first_image_no),
                     int(n_frames), int(first_image_no), int(n_frames), off_bih, off_setup, off_offsets,
                     fractions, seconds)
    packed = bit_depth == 12
    # biHeight > 0 as Phantom cameras write it (chart1.cine too): uncompressed rows are stored
    # bottom-up; packed rows are top-down whatever its sign (the file-format description).
    bih = _BIH.pack(BITMAPINFOHEADER_BYTES, width, height, 1, 16 if packed else 8,
                    CINE_BI_PACKED_12L if packed else CINE_BI_RGB, frame_bytes, 0, 0, 0, 0)
    setup = bytearray(CINE_SETUP_BLOCK_BYTES)
    name = cine_name.encode("latin-1")[:255]
    values = {
        "Length": CINE_SETUP_BLOCK_BYTES, "Serial": int(serial), "FrameRate": int(fps),
        "Shutter": int(round(exposure_us)), "PostTrigger": max(0, int(first_image_no) + int(n_frames)),
        "CameraVersion": CINE_CAMERA_VERSION, "FirmwareVersion": 0, "CFA": 0, "RealBPP": bit_depth,
        "ShutterNs": int(round(exposure_us * _NS_PER_US)), "BlackLevel": int(black_level_dn), "WhiteLevel": 2 ** bit_depth - 1,
        "CineName": name,
    }
    for key, (offset, code) in SETUP_FIELDS.items():
        struct.pack_into(code, setup, offset, values[key])
    annotation = struct.pack("<II", CINE_ANNOTATION_BYTES, frame_bytes)
    with _AtomicFile(path) as f:
        f.write(head)
        f.write(bih)
        f.write(setup)
        f.write(offsets.tobytes())
        _write_frames(f, frames, n_frames, width, height, bit_depth, path, annotation, bottom_up=not packed)
    return path


def _cihx_text(width, height, n_frames, fps, bit_depth, first_image_no, exposure_us, camera_name, serial, saved):
    shutter_per_s = int(round(_US_PER_S / exposure_us))
    rows = [
        '<?xml version="1.0" encoding="utf-8"?>',
        "<cih>",
        "    <fileInfo>",
        "        <version>1.0</version>",
        f"        <date>{saved.year}/{saved.month}/{saved.day}</date>",
        f"        <time>{saved:%H:%M:%S}</time>",
        "    </fileInfo>",
        "    <imageFileInfo>",
        "        <fileFormat>Mraw</fileFormat>",
        f"        <resolution><width>{width}</width><height>{height}</height></resolution>",
        "    </imageFileInfo>",
        "    <imageDataInfo>",
        f"        <resolution><width>{width}</width><height>{height}</height></resolution>",
        f"        <colorInfo><type>Mono</type><bit>{bit_depth}</bit></colorInfo>",
        f"        <effectiveBit><depth>{bit_depth}</depth><side>Lower</side></effectiveBit>",
        "    </imageDataInfo>",
        "    <frameInfo>",
        f"        <recordedFrame>{n_frames}</recordedFrame>",
        f"        <totalFrame>{n_frames}</totalFrame>",
        f"        <startFrame>{int(first_image_no)}</startFrame>",
        "        <skipFrame>1</skipFrame>",
        "    </frameInfo>",
        "    <recordInfo>",
        f"        <recordRate>{fps:g}</recordRate>",
        f"        <shutterSpeed>{shutter_per_s}</shutterSpeed>",
        f"        <shutterSpeedNsec>{int(round(exposure_us * _NS_PER_US))}</shutterSpeedNsec>",
        "    </recordInfo>",
        "    <deviceInfo>",
        "        <firmware>0</firmware>",
        f"        <deviceName>{escape(camera_name)}</deviceName>",
        f"        <serialNo>{int(serial)}</serialNo>",
        "    </deviceInfo>",
        "</cih>",
    ]
    return ("\r\n".join(rows) + "\r\n").encode("utf-8")


def write_mraw(path, frames, *, width, height, n_frames, fps, bit_depth=12, first_image_no=0,
               exposure_us=None, camera_name="mdh synthetic mono camera", serial=0, saved=None):
    """Write mono frames as a Photron ``.mraw`` with its ``.cihx`` XML header beside it.

    Parameters
    ----------
    path : path-like
        The ``.mraw`` file; the header is ``path`` with suffix ``.cihx``. Both are replaced.
    frames : iterable of ndarray, shape (height, width)
        ``n_frames`` frames in order, uint16 values 0..4095 (``bit_depth`` 12) or uint8 (8).
    width, height : int
    n_frames : int
    fps : float
        Record rate, frames/s.
    bit_depth : {12, 8}
        ``colorInfo/bit``: 12 packed, or 8.
    first_image_no : int
        ``frameInfo/startFrame``: trigger-relative number of frame 0.
    exposure_us : float, optional
        Exposure per frame, us (default 1/fps): ``shutterSpeedNsec`` and ``shutterSpeed`` (1/s).
    camera_name : str
        ``deviceInfo/deviceName``. Must not look like a Photron colour model (``-C``): mdh reads
        those as raw colour mosaics.
    serial : int
        ``deviceInfo/serialNo``.
    saved : datetime, optional
        ``fileInfo/date`` and ``time`` (default: now, UTC).

    Returns
    -------
    (Path, Path)
        The ``.mraw`` and the ``.cihx``.

    Raises
    ------
    MdhInputError
        As :func:`write_cine`; neither file is left half-written.
    """
    path = Path(path)
    exposure_us = float(_US_PER_S / fps if exposure_us is None else exposure_us)
    _check(path, width, height, n_frames, fps, bit_depth, exposure_us)
    saved = saved or _dt.datetime.now(_dt.timezone.utc)
    cihx = path.with_suffix(".cihx")
    with _AtomicFile(path) as f:
        _write_frames(f, frames, n_frames, width, height, bit_depth, path)
    with _AtomicFile(cihx) as f:
        f.write(_cihx_text(width, height, n_frames, fps, bit_depth, first_image_no, exposure_us, camera_name,
                           serial, saved))
    return path, cihx
