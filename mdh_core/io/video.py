"""Video readers behind one interface: image folders, Phantom .cine, Photron .mraw, AVI/MP4.

Every reader gives random access to frame ``k`` (frames numbered from 0 in the order of the
video's images, see CONTRACT.md) and keeps the camera's native bit depth: 12-bit RAW data
come back as ``uint16`` with values up to 4095, never squashed to 8 bits.

Arrays are ``(H, W)`` for mono (or raw colour-filter-array) frames and ``(H, W, 3)`` RGB for
colour frames; pixel ``(u, v)`` is ``array[v, u]`` with the centre of the top-left pixel at
``(0, 0)`` (OpenCV convention).

Libraries used and why
----------------------
* Image folders: OpenCV ``cv2.imread(IMREAD_UNCHANGED)`` decodes PNG/TIFF/JPEG in 8 and
  16 bit; Pillow reads only the headers (size, mode) for a cheap up-front consistency check.
* Photron MRAW: :mod:`mdh_core.io.cih_header` (mdh's own reader, standard library only)
  parses the .cih/.cihx header. The pixel data are a flat file, so each frame is read with one
  ``os.pread`` (O(1) random access, nothing kept resident between frames, unlike a memory map);
  12-bit packed frames are unpacked one at a time with vectorised numpy shifts and masks.
* Phantom CINE: :mod:`mdh_core.io.cine_header` (mdh's own ``struct`` reader of the
  CINEFILEHEADER, BITMAPINFOHEADER, the SETUP fields used and the image offset table; it also
  holds the Phantom SDK's 10-bit-to-12-bit linearisation table). pycine (LGPL-3, metadata pulling
  in the non-headless OpenCV) was used before; its frame reader re-parses the header for every
  frame, mis-skips annotations longer than 8 bytes, reads only 16-bit or packed-10-bit data and
  rescales values to black/white levels. pims' Cine reader refuses raw CFA
  ("un-interpolated") files such as the lab's colour cameras write, and Vision Research's own
  ``cinereader`` is GPL-3 and needs pandas. The pixel decoding here follows the public CINE
  file-format description: uncompressed 8/16-bit bottom-up rows, packed 10-bit (P10,
  non-linear, linearised to 12 bit) and packed 12-bit (P12L) top-down rows.
* AVI/MP4/MOV/MKV: ``cv2.VideoCapture``, seeking with ``CAP_PROP_POS_FRAMES``.
"""

from __future__ import annotations

import contextlib
import os
import re
import struct
import sys
import threading
from pathlib import Path
from typing import Protocol, runtime_checkable

import cv2
import numpy as np

from mdh_core.errors import MdhInputError
from mdh_core.io.cih_header import CihHeader, read_cih_header
from mdh_core.io.cine_header import P10_TO_LINEAR_12BIT, CineHeader, read_cine_header

#: File name extensions read as frames of an image folder (lower case).
IMAGE_EXTENSIONS = (".png", ".tif", ".tiff", ".jpg", ".jpeg", ".bmp")
#: File name extensions opened with OpenCV's video decoder (lower case).
VIDEO_EXTENSIONS = (".avi", ".mp4", ".mov", ".mkv")
#: At most this many missing frame numbers are listed in a gap error message.
MAX_LISTED_GAPS = 5

#: Phantom CINE ``Setup.CFA`` code (low byte) -> Bayer pattern of the top-left 2x2 pixels,
#: read row by row, of the top-down image. Codes 1 and 2 (old VRI sensors) are ambiguous in
#: the public description and not supported for demosaicing.
CINE_BAYER_FROM_CFA = {3: "GBRG", 4: "RGGB"}
#: Bayer pattern (top-left 2x2, row by row) -> OpenCV conversion code to grey. OpenCV names
#: its codes after the second row's second and third pixels, hence the shifted names; the
#: table is checked against synthetic mosaics in tests/test_video.py.
_CV_BAYER2GRAY = {
    "RGGB": cv2.COLOR_BayerBG2GRAY,
    "GRBG": cv2.COLOR_BayerGB2GRAY,
    "GBRG": cv2.COLOR_BayerGR2GRAY,
    "BGGR": cv2.COLOR_BayerRG2GRAY,
}
_CV_BAYER2RGB = {
    "RGGB": cv2.COLOR_BayerBG2RGB,
    "GRBG": cv2.COLOR_BayerGB2RGB,
    "GBRG": cv2.COLOR_BayerGR2RGB,
    "BGGR": cv2.COLOR_BayerRG2RGB,
}

# CINE constants from the public file-format description.
_CINE_BI_RGB = 0  # uncompressed, rows stored bottom-up
_CINE_BI_PACKED_10 = 256  # P10: 4 pixels in 5 bytes, non-linear code, rows top-down
_CINE_BI_PACKED_12L = 1024  # P12L: 2 pixels in 3 bytes, linear, rows top-down
_CINE_COMPRESSION_JPEG = 1


@runtime_checkable
class VideoReader(Protocol):
    """What every reader offers; see the module docstring for array layout.

    Attributes
    ----------
    path : Path
    n_frames : int
    image_size : tuple of int
        ``(width, height)`` in px.
    dtype : numpy.dtype
        Native sample type, ``uint8`` or ``uint16``.
    bit_depth : int
        Significant bits per sample (8, 10, 12, 16).
    fps : float or None
        Frame rate from the file header (frames/s), None when the format has none.
    """

    path: Path
    n_frames: int
    image_size: tuple[int, int]
    dtype: np.dtype
    bit_depth: int
    fps: float | None

    def __len__(self) -> int: ...

    def read(self, frame: int) -> np.ndarray: ...

    def read_gray(self, frame: int) -> np.ndarray: ...

    def close(self) -> None: ...


# --------------------------------------------------------------------------- helpers


_QUIET_LOCK = threading.Lock()
_quiet = {"depth": 0, "saved": None}


@contextlib.contextmanager
def quiet_stderr():
    """Send file descriptor 2 to ``/dev/null`` for the block: C libraries (libpng's ``libpng error``,
    FFmpeg's ``moov atom not found``) print there on their own, and mdh's one error line is the
    promise. Re-entrant and thread-safe (the first block in saves fd 2, the last out restores it)."""
    with _QUIET_LOCK:
        if _quiet["depth"] == 0:
            try:
                sys.stderr.flush()
                saved = os.dup(2)
                null = os.open(os.devnull, os.O_WRONLY)
                os.dup2(null, 2)
                os.close(null)
                _quiet["saved"] = saved
            except (OSError, ValueError, AttributeError):
                _quiet["saved"] = None
        _quiet["depth"] += 1
    try:
        yield
    finally:
        with _QUIET_LOCK:
            _quiet["depth"] -= 1
            if _quiet["depth"] == 0 and _quiet["saved"] is not None:
                os.dup2(_quiet["saved"], 2)
                os.close(_quiet["saved"])
                _quiet["saved"] = None


def unpack_12bit(packed: np.ndarray) -> np.ndarray:
    """Unpack 12-bit big-endian packed samples (2 samples in 3 bytes).

    Byte layout ``b0 b1 b2`` -> ``s0 = b0 << 4 | b1 >> 4``, ``s1 = (b1 & 0xF) << 8 | b2``,
    as in Photron 12-bit MRAW and Phantom P12L.

    Parameters
    ----------
    packed : ndarray of uint8, shape (3 * n,)

    Returns
    -------
    samples : ndarray of uint16, shape (2 * n,)

    Notes
    -----
    Each 3-byte group is read as the top 3 bytes of a big-endian 32-bit word (a strided view,
    each word overlapping the next group's first byte): ``s0 = word >> 20``,
    ``s1 = (word >> 8) & 0xFFF``, and both are written with one 32-bit store per group
    (``s0 | s1 << 16`` is the little-endian pair ``s0, s1``). Half the passes over the frame of
    three byte columns (13 vs 26 ms a 1024 x 1024 frame, measured on a loaded machine). The last
    group, whose word would reach past the buffer, is unpacked byte by byte.
    """
    a = np.ascontiguousarray(packed, dtype=np.uint8).reshape(-1)
    if a.size % 3:
        raise ValueError(f"12-bit packed data must be a multiple of 3 bytes, got {a.size}")
    n = a.size // 3
    out = np.empty(2 * n, dtype=np.uint16)
    if n == 0:
        return out
    m = n - 1
    if m and sys.byteorder == "little":
        words = np.ndarray((m,), dtype=">u4", buffer=a, offset=0, strides=(3,)).astype(np.uint32)
        pairs = out[:2 * m].view(np.uint32)
        np.right_shift(words, 20, out=pairs)
        words >>= 8
        words &= 0xFFF
        words <<= 16
        pairs |= words
    elif m:
        b0, b1, b2 = a[0:3 * m:3].astype(np.uint16), a[1:3 * m:3].astype(np.uint16), a[2:3 * m:3]
        out[0:2 * m:2] = (b0 << 4) | (b1 >> 4)
        out[1:2 * m:2] = ((b1 & 0x0F) << 8) | b2
    b0, b1, b2 = (int(x) for x in a[-3:])
    out[-2] = (b0 << 4) | (b1 >> 4)
    out[-1] = ((b1 & 0x0F) << 8) | b2
    return out


def unpack_10bit(packed: np.ndarray) -> np.ndarray:
    """Unpack 10-bit big-endian packed samples (4 samples in 5 bytes), as in Phantom P10.

    Parameters
    ----------
    packed : ndarray of uint8, shape (5 * n,)

    Returns
    -------
    samples : ndarray of uint16, shape (4 * n,), values 0..1023
    """
    a = np.asarray(packed, dtype=np.uint8).reshape(-1)
    if a.size % 5:
        raise ValueError(f"10-bit packed data must be a multiple of 5 bytes, got {a.size}")
    b0, b1, b2, b3 = (a[i::5].astype(np.uint16) for i in range(4))
    b4 = a[4::5]
    out = np.empty(4 * b0.size, dtype=np.uint16)
    out[0::4] = (b0 << 2) | (b1 >> 6)
    out[1::4] = ((b1 & 0x3F) << 4) | (b2 >> 4)
    out[2::4] = ((b2 & 0x0F) << 6) | (b3 >> 2)
    out[3::4] = ((b3 & 0x03) << 8) | b4
    return out


def gray_from_rgb(rgb: np.ndarray) -> np.ndarray:
    """Luminance ``0.299 R + 0.587 G + 0.114 B`` (OpenCV weights), same dtype.

    Parameters
    ----------
    rgb : ndarray, shape (H, W, 3), uint8 or uint16

    Returns
    -------
    gray : ndarray, shape (H, W), same dtype
    """
    return cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY)


def gray_from_bayer(raw: np.ndarray, pattern: str) -> np.ndarray:
    """Demosaiced luminance of a raw colour-filter-array image (OpenCV bilinear).

    Parameters
    ----------
    raw : ndarray, shape (H, W), uint8 or uint16
    pattern : {"RGGB", "GRBG", "GBRG", "BGGR"}
        Colours of the top-left 2x2 pixels, row by row.

    Returns
    -------
    gray : ndarray, shape (H, W), same dtype
    """
    return cv2.cvtColor(np.ascontiguousarray(raw), _CV_BAYER2GRAY[pattern])


def rgb_from_bayer(raw: np.ndarray, pattern: str) -> np.ndarray:
    """Demosaiced RGB of a raw colour-filter-array image (OpenCV bilinear), no white balance.

    Parameters
    ----------
    raw : ndarray, shape (H, W), uint8 or uint16
    pattern : {"RGGB", "GRBG", "GBRG", "BGGR"}

    Returns
    -------
    rgb : ndarray, shape (H, W, 3), same dtype
    """
    return cv2.cvtColor(np.ascontiguousarray(raw), _CV_BAYER2RGB[pattern])


def _frame_index(reader, frame) -> int:
    """Validate a frame number against ``reader.n_frames``; return it as int."""
    if isinstance(frame, (bool, np.bool_)) or not isinstance(frame, (int, np.integer)):
        raise MdhInputError(f"{reader.path}: frame {frame!r} is not an integer frame number")
    k = int(frame)
    if not 0 <= k < reader.n_frames:
        raise MdhInputError(
            f"{reader.path}: frame {k} is out of range (the video has frames 0..{reader.n_frames - 1})"
        )
    return k


def _check_open(reader, k: int) -> None:
    if reader._data is None:
        raise MdhInputError(f"{reader.path}: frame {k}: the reader is closed")


class _FileBytes:
    """Random access to a file's bytes with ``os.pread``: O(1) per frame, memory one frame.

    A memory map (used before) keeps every page of the video that was read resident in the
    reading process: a 1000-frame 1024 x 1024 12-bit video is 1.5 GB of RSS per reader by its
    end. ``pread`` into a fresh array costs the same copy as touching the mapped pages, holds
    nothing between reads, and has no shared file position (readers may be used from several
    threads).

    Attributes
    ----------
    size : int
        File size, bytes.
    """

    def __init__(self, path: Path):
        self._fd = os.open(path, os.O_RDONLY | getattr(os, "O_CLOEXEC", 0))
        self.size = os.fstat(self._fd).st_size

    def read(self, start: int, stop: int) -> np.ndarray:
        """Bytes ``start:stop`` (within the file) as a new uint8 array."""
        out = np.empty(stop - start, dtype=np.uint8)
        view, done = memoryview(out), 0
        while done < out.size:
            n = os.preadv(self._fd, [view[done:]], start + done)
            if n <= 0:
                raise OSError(f"unexpected end of file at byte {start + done}")
            done += n
        return out

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __del__(self):
        try:
            self.close()
        except (OSError, AttributeError):
            pass


class _ReaderBase:
    """Shared plumbing: length, context manager, colour-to-grey."""

    path: Path
    n_frames: int

    def __len__(self) -> int:
        return self.n_frames

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        w, h = self.image_size
        return (
            f"{type(self).__name__}({str(self.path)!r}, n_frames={self.n_frames}, "
            f"size={w}x{h}, dtype={np.dtype(self.dtype).name}, bit_depth={self.bit_depth})"
        )

    def read_gray(self, frame: int) -> np.ndarray:
        """Frame ``frame`` as ``(H, W)`` luminance in the native dtype."""
        img = self.read(frame)
        return gray_from_rgb(img) if img.ndim == 3 else img


# --------------------------------------------------------------------------- image folder

_TRAILING_INT = re.compile(r"(\d+)$")


def _pil_header(path: Path):
    """(width, height, mode) from an image header, without decoding the pixels."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as im:
            return im.size[0], im.size[1], im.mode
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as exc:
        raise MdhInputError(f"{path}: not a readable image ({exc})") from None


class ImageFolderReader(_ReaderBase):
    """Frames from a folder of numbered images (PNG, TIFF, JPEG, BMP; 8 or 16 bit).

    Frames are the image files sorted by the integer at the end of their name
    (``img_2.png`` before ``img_10.png``). Frame ``k`` is the ``k``-th file in that order.

    Parameters
    ----------
    path : path-like
        The folder.
    allow_gaps : bool
        If False (default), a missing number in the sequence (e.g. 0001, 0002, 0004) raises
        :class:`MdhInputError` naming it; if True the files present are used in order.

    Attributes
    ----------
    files : list of Path
        The frame files, frame ``k`` is ``files[k]``.
    numbers : list of int
        The trailing number of each frame file.
    """

    fps = None

    def __init__(self, path, *, allow_gaps: bool = False):
        self.path = Path(path)
        self.files, self.numbers = self._list_frames(allow_gaps)
        self.n_frames = len(self.files)
        w0, h0, mode0 = _pil_header(self.files[0])
        for f in self.files[1:]:
            w, h, mode = _pil_header(f)
            if (w, h, mode) != (w0, h0, mode0):
                raise MdhInputError(
                    f"{f}: image is {w}x{h} {mode}, but the first frame {self.files[0].name} "
                    f"is {w0}x{h0} {mode0}; all frames of a folder must match"
                )
        first = self._decode(0)
        self.image_size = (first.shape[1], first.shape[0])
        self.dtype = first.dtype
        self.bit_depth = 8 * first.dtype.itemsize
        self._ndim = first.ndim

    def _list_frames(self, allow_gaps: bool):
        if not self.path.is_dir():
            raise MdhInputError(f"{self.path}: not a folder of images")
        images = sorted(
            p for p in self.path.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_EXTENSIONS
        )
        if not images:
            raise MdhInputError(
                f"{self.path}: no image files ({', '.join(IMAGE_EXTENSIONS)}) in the folder"
            )
        exts = sorted({p.suffix.lower() for p in images})
        if len(exts) > 1:
            raise MdhInputError(f"{self.path}: mixed image types {exts} in one frame folder")
        by_number: dict[int, Path] = {}
        for p in images:
            m = _TRAILING_INT.search(p.stem)
            if m is None:
                raise MdhInputError(f"{p}: image name has no trailing frame number")
            n = int(m.group(1))
            if n in by_number:
                raise MdhInputError(
                    f"{p}: frame number {n} also used by {by_number[n].name}"
                )
            by_number[n] = p
        numbers = sorted(by_number)
        if not allow_gaps:
            missing = sorted(set(range(numbers[0], numbers[-1] + 1)) - set(numbers))
            if missing:
                listed = ", ".join(str(n) for n in missing[:MAX_LISTED_GAPS])
                more = f" and {len(missing) - MAX_LISTED_GAPS} more" if len(missing) > MAX_LISTED_GAPS else ""
                raise MdhInputError(
                    f"{self.path}: image number {listed}{more} missing from the sequence "
                    f"{numbers[0]}..{numbers[-1]} (open with allow_gaps=True to use the files present)"
                )
        return [by_number[n] for n in numbers], numbers

    def _decode(self, k: int) -> np.ndarray:
        f = self.files[k]
        with quiet_stderr():
            img = cv2.imread(str(f), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise MdhInputError(f"{f}: frame {k} cannot be decoded (corrupt or truncated image)")
        if img.dtype not in (np.uint8, np.uint16):
            raise MdhInputError(f"{f}: frame {k} has unsupported sample type {img.dtype}")
        if img.ndim == 3:
            if img.shape[2] == 1:
                img = img[:, :, 0]
            elif img.shape[2] == 4:
                img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
            else:
                img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
        return img

    def read(self, frame: int) -> np.ndarray:
        """Frame ``frame``: ``(H, W)`` or ``(H, W, 3)`` RGB, native dtype."""
        k = _frame_index(self, frame)
        img = self._decode(k)
        w, h = self.image_size
        if img.shape[:2] != (h, w) or img.dtype != self.dtype or img.ndim != self._ndim:
            raise MdhInputError(
                f"{self.files[k]}: frame {k} is {img.shape[1]}x{img.shape[0]} {img.dtype} "
                f"with {1 if img.ndim == 2 else img.shape[2]} channel(s), unlike frame 0 "
                f"({w}x{h} {self.dtype})"
            )
        return img

    def close(self) -> None:
        """Nothing is held open between reads."""


# --------------------------------------------------------------------------- Photron MRAW


def _mraw_pair(path: Path) -> tuple[Path, Path]:
    """(mraw, cih) paths for a given .mraw, .cih or .cihx path."""
    mraw = path.with_suffix(".mraw") if path.suffix.lower() in (".cih", ".cihx") else path
    if path.suffix.lower() in (".cih", ".cihx"):
        cih = path
    else:
        candidates = [path.with_suffix(s) for s in (".cihx", ".cih", ".CIHX", ".CIH")]
        found = [c for c in candidates if c.is_file()]
        if not found:
            raise MdhInputError(f"{path}: no .cihx or .cih header beside the .mraw file")
        cih = found[0]
    if not mraw.is_file():
        raise MdhInputError(f"{mraw}: MRAW file not found (header {cih.name})")
    return mraw, cih


class MrawReader(_ReaderBase):
    """Photron MRAW (mono, 8, 12 packed or 16 bit) with its .cih/.cihx header.

    Frames are read from a memory map of the .mraw file: O(1) per frame.

    Parameters
    ----------
    path : path-like
        The .mraw file (the header is the .cihx or .cih of the same name beside it), or
        the header itself.

    Attributes
    ----------
    header : CihHeader
        The parsed .cih/.cihx header (:mod:`mdh_core.io.cih_header`).
    """

    def __init__(self, path):
        self.path, self.cih_path = _mraw_pair(Path(path))
        cih = read_cih_header(self.cih_path)
        self.header: CihHeader = cih
        w, h = cih.width, cih.height
        self.n_frames = cih.n_frames
        self._bits = cih.color_bit
        effective = cih.effective_bit_depth
        side = cih.effective_bit_side.lower()
        fmt = cih.file_format.lower()
        if fmt != "mraw":
            raise MdhInputError(f"{self.cih_path}: file format {fmt!r} is not MRAW")
        color = (cih.colour_type or "").lower()
        if color not in ("", "mono", "raw"):
            raise MdhInputError(
                f"{self.cih_path}: colour type {color!r} MRAW is not supported (Mono or Raw only)"
            )
        # "Raw" is unprocessed sensor data: mono on a mono camera ("...-M..." model), a Bayer
        # mosaic on a colour one ("...-C..."), whose pattern the header does not give.
        camera = cih.camera_type or ""
        self._raw_colour = color == "raw" and re.search(r"-C(\b|-)", camera) is not None
        if self._bits not in (8, 12, 16):
            raise MdhInputError(f"{self.cih_path}: {self._bits}-bit MRAW is not supported (8, 12, 16)")
        if (w * h * self._bits) % 8:
            raise MdhInputError(f"{self.cih_path}: {w}x{h} at {self._bits} bit is not a whole number of bytes")
        self.image_size = (w, h)
        self.dtype = np.dtype(np.uint8 if self._bits == 8 else np.uint16)
        # 'Higher' puts the significant bits at the top of the 16-bit word: values span 16 bit.
        self.bit_depth = 16 if (self._bits == 16 and side == "higher") else min(effective, self._bits)
        self.fps = cih.fps if cih.fps > 0 else None
        self._frame_bytes = w * h * self._bits // 8
        self._data = _FileBytes(self.path)

    def read(self, frame: int) -> np.ndarray:
        """Frame ``frame`` as ``(H, W)`` uint8/uint16 native values."""
        k = _frame_index(self, frame)
        _check_open(self, k)
        start = k * self._frame_bytes
        stop = start + self._frame_bytes
        if stop > self._data.size:
            raise MdhInputError(
                f"{self.path}: frame {k} is truncated (needs bytes {start}..{stop}, "
                f"the file has {self._data.size})"
            )
        buf = self._data.read(start, stop)
        w, h = self.image_size
        if self._bits == 8:
            img = buf
        elif self._bits == 16:
            img = buf.view("<u2").astype(np.uint16)
        else:
            img = unpack_12bit(buf)
        return img.reshape(h, w)

    def read_gray(self, frame: int) -> np.ndarray:
        """``(H, W)`` grey frame; refused for raw colour-camera mosaics (pattern unknown)."""
        if self._raw_colour:
            raise MdhInputError(
                f"{self.path}: frame {frame}: raw colour MRAW, the header gives no Bayer pattern"
            )
        return self.read(frame)

    def close(self) -> None:
        """Close the file."""
        if self._data is not None:
            self._data.close()
        self._data = None


# --------------------------------------------------------------------------- Phantom CINE


class CineReader(_ReaderBase):
    """Phantom .cine: mono, interpolated colour or raw colour-filter-array (CFA) frames.

    Supported image encodings: uncompressed 8/16 bit (and 24/48-bit interpolated colour),
    packed 10 bit (P10, linearised to 12 bit with the Phantom SDK table, :data:`~mdh_core.io.cine_header.P10_TO_LINEAR_12BIT`)
    and packed 12 bit (P12L). JPEG-compressed files are rejected.

    Parameters
    ----------
    path : path-like

    Attributes
    ----------
    bayer_pattern : str or None
        For raw CFA files, colours of the top-left 2x2 pixels of the returned (top-down)
        image, row by row (e.g. ``"GBRG"`` for CFA code 3), from ``Setup.CFA``.
    first_image_no : int
        Phantom's own number of frame 0 (relative to the trigger).
    black_level, white_level : int
        From the setup, in the file's raw code values (informative; no rescaling is done).
    header : CineHeader
        The parsed headers (:mod:`mdh_core.io.cine_header`; read by :mod:`mdh_core.io.video_info`).
    """

    def __init__(self, path):
        self.path = Path(path)
        hdr = read_cine_header(self.path)
        setup = hdr.setup
        self.header: CineHeader = hdr
        if hdr.compression == _CINE_COMPRESSION_JPEG:
            raise MdhInputError(f"{self.path}: JPEG-compressed CINE is not supported")
        self.n_frames = hdr.image_count
        self.first_image_no = hdr.first_image_no
        w, h = hdr.width, hdr.height
        self._bottom_up = hdr.bottom_up
        self.image_size = (w, h)
        self._encoding = hdr.encoding
        self._bit_count = hdr.bit_count
        self._offsets = hdr.image_offsets
        cfa = setup["CFA"] & 0xFF
        self._channels = 3 if (hdr.compression == 0 and self._bit_count in (24, 48)) else 1
        self._cfa_code = cfa
        self._raw_cfa = hdr.compression == 2 and cfa != 0 and self._channels == 1
        self.bayer_pattern = CINE_BAYER_FROM_CFA.get(cfa) if self._raw_cfa else None
        self.black_level = setup["BlackLevel"]
        self.white_level = setup["WhiteLevel"]
        self.fps = float(setup["FrameRate"]) if setup["FrameRate"] > 0 else None
        if self._encoding == _CINE_BI_PACKED_10:
            self._frame_bytes, self.dtype, self.bit_depth = w * h * 10 // 8, np.dtype(np.uint16), 12
        elif self._encoding == _CINE_BI_PACKED_12L:
            self._frame_bytes, self.dtype, self.bit_depth = w * h * 12 // 8, np.dtype(np.uint16), 12
        elif self._encoding == _CINE_BI_RGB and self._bit_count in (8, 16, 24, 48):
            sample_bytes = 1 if self._bit_count in (8, 24) else 2
            self._frame_bytes = w * h * self._channels * sample_bytes
            self.dtype = np.dtype(np.uint8 if sample_bytes == 1 else np.uint16)
            real = setup["RealBPP"]
            self.bit_depth = real if 0 < real <= 8 * sample_bytes else 8 * sample_bytes
        else:
            raise MdhInputError(
                f"{self.path}: unsupported CINE image encoding (biCompression {self._encoding}, "
                f"{self._bit_count} bit)"
            )
        self._lut = P10_TO_LINEAR_12BIT
        self._data = _FileBytes(self.path)
        self._size = self._data.size

    def _image_bytes(self, k: int) -> np.ndarray:
        off = int(self._offsets[k])
        if off < 0 or off + 8 > self._size:
            raise MdhInputError(f"{self.path}: frame {k} is truncated (image offset {off} beyond the file end {self._size})")
        annotation_size, = struct.unpack("<I", self._data.read(off, off + 4).tobytes())
        if annotation_size < 8:
            raise MdhInputError(f"{self.path}: frame {k} has a corrupt annotation block (size {annotation_size})")
        if off + annotation_size > self._size:
            raise MdhInputError(
                f"{self.path}: frame {k} is truncated (annotation block beyond the file end {self._size})")
        image_size, = struct.unpack("<I", self._data.read(off + annotation_size - 4, off + annotation_size).tobytes())
        if image_size < self._frame_bytes:
            raise MdhInputError(
                f"{self.path}: frame {k} has {image_size} image bytes, {self._frame_bytes} expected"
            )
        start = off + annotation_size
        stop = start + self._frame_bytes
        if stop > self._size:
            raise MdhInputError(
                f"{self.path}: frame {k} is truncated (needs bytes {start}..{stop}, the file has {self._size})"
            )
        return self._data.read(start, stop)

    def read(self, frame: int) -> np.ndarray:
        """Frame ``frame``: ``(H, W)`` mono/raw CFA, or ``(H, W, 3)`` RGB, native values, top row first."""
        k = _frame_index(self, frame)
        _check_open(self, k)
        buf = self._image_bytes(k)
        w, h = self.image_size
        if self._encoding == _CINE_BI_PACKED_10:
            return self._lut[unpack_10bit(buf)].reshape(h, w)
        if self._encoding == _CINE_BI_PACKED_12L:
            return unpack_12bit(buf).reshape(h, w)
        img = buf.view(np.uint8 if self.dtype == np.uint8 else "<u2").astype(self.dtype)
        img = img.reshape((h, w) if self._channels == 1 else (h, w, 3))
        if self._bottom_up:
            img = img[::-1]
        if self._channels == 3:
            img = img[:, :, ::-1]  # stored BGR
        return np.ascontiguousarray(img)

    def read_gray(self, frame: int) -> np.ndarray:
        """``(H, W)`` luminance; raw CFA frames are demosaiced (``bayer_pattern``) first."""
        img = self.read(frame)
        if img.ndim == 3:
            return gray_from_rgb(img)
        if self._raw_cfa:
            if self.bayer_pattern is None:
                raise MdhInputError(
                    f"{self.path}: frame {frame}: CFA code {self._cfa_code} cannot be demosaiced"
                )
            return gray_from_bayer(img, self.bayer_pattern)
        return img

    def close(self) -> None:
        """Close the file."""
        if self._data is not None:
            self._data.close()
        self._data = None


# --------------------------------------------------------------------------- OpenCV video


class OpenCVVideoReader(_ReaderBase):
    """AVI/MP4/MOV/MKV through ``cv2.VideoCapture`` (8-bit RGB frames).

    Random access seeks with ``CAP_PROP_POS_FRAMES`` (skipped when reading the next frame in
    order). ``n_frames`` is the container's frame count as reported by OpenCV.

    Parameters
    ----------
    path : path-like
    """

    def __init__(self, path):
        self.path = Path(path)
        with quiet_stderr():
            self._cap = cv2.VideoCapture(str(self.path))
        if not self._cap.isOpened():
            raise MdhInputError(f"{self.path}: OpenCV cannot open this video")
        self.n_frames = int(self._cap.get(cv2.CAP_PROP_FRAME_COUNT))
        if self.n_frames <= 0:
            raise MdhInputError(f"{self.path}: video reports no frames")
        w = int(self._cap.get(cv2.CAP_PROP_FRAME_WIDTH))
        h = int(self._cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        self.image_size = (w, h)
        self.dtype = np.dtype(np.uint8)
        self.bit_depth = 8
        fps = float(self._cap.get(cv2.CAP_PROP_FPS))
        self.fps = fps if fps > 0 else None
        self._next = 0  # index of the frame that a plain read() would return

    def read(self, frame: int) -> np.ndarray:
        """Frame ``frame`` as ``(H, W, 3)`` uint8 RGB."""
        k = _frame_index(self, frame)
        if self._cap is None:
            raise MdhInputError(f"{self.path}: frame {k}: the reader is closed")
        if k != self._next:
            with quiet_stderr():
                self._cap.set(cv2.CAP_PROP_POS_FRAMES, k)
        with quiet_stderr():
            ok, img = self._cap.read()
        if not ok or img is None:
            self._next = -1  # position unknown: seek on the next read
            raise MdhInputError(f"{self.path}: frame {k} cannot be decoded (corrupt or truncated video)")
        self._next = k + 1
        if img.ndim == 2:
            return img
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)

    def close(self) -> None:
        """Release the decoder."""
        if self._cap is not None:
            self._cap.release()
            self._cap = None


# --------------------------------------------------------------------------- dispatch


def open_video(path, *, allow_gaps: bool = False) -> VideoReader:
    """Open a video by its type: a folder of images, .cine, .mraw (.cih/.cihx), .avi/.mp4/.mov/.mkv.

    Parameters
    ----------
    path : path-like
    allow_gaps : bool
        Image folders only: accept missing numbers in the sequence (see ImageFolderReader).

    Returns
    -------
    reader : VideoReader

    Raises
    ------
    MdhInputError
        Missing path, unknown type, or a corrupt header.
    """
    p = Path(path)
    if not p.exists():
        raise MdhInputError(f"{p}: video not found")
    if p.is_dir():
        return ImageFolderReader(p, allow_gaps=allow_gaps)
    ext = p.suffix.lower()
    if ext == ".cine":
        return CineReader(p)
    if ext in (".mraw", ".cih", ".cihx"):
        return MrawReader(p)
    if ext in VIDEO_EXTENSIONS:
        return OpenCVVideoReader(p)
    raise MdhInputError(
        f"{p}: unknown video type {ext!r} (expected a folder of images, .cine, .mraw, "
        f"{', '.join(VIDEO_EXTENSIONS)})"
    )
