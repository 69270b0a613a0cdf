"""Frames of a video as 8-bit PNG images for a person (``mdh frames``), and a contact sheet.

Only the pictures are stretched: RAW 10/12/16-bit frames are mapped to 0..255 between robust
percentiles of the frame's own samples (a monotone map, so the pixel order is kept); 8-bit
frames are written as they are. Raw colour-filter-array frames with a known Bayer pattern
are demosaiced to RGB as :meth:`~mdh_core.io.video.CineReader.read_gray` does; mosaics of
unknown pattern are shown as grey. The readers' raw values are untouched everywhere else.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from mdh_core.errors import MdhInputError
from mdh_core.io.tables import atomic_output_path
from mdh_core.io.video import open_video, rgb_from_bayer
from mdh_core.show.render import put_label

#: Default display percentiles (%) of the samples mapped to 0 and 255.
LOW_PERCENTILE, HIGH_PERCENTILE = 0.5, 99.5
#: Contact sheet: tile width (px, or the frame width if smaller), gutter (px), label band (px).
TILE_WIDTH_PX, GUTTER_PX, LABEL_BAND_PX = 320, 8, 30
#: Contact sheet background (RGB), darker than the label boxes.
SHEET_BACKGROUND_RGB = (48, 48, 48)
#: At most this many frames on one contact sheet.
MAX_SHEET_TILES = 400

_ITEM = re.compile(r"^(\d+)(?:-(\d+)(?::(\d+))?)?$")


@dataclass(frozen=True)
class FramesWritten:
    """What :func:`write_frames` wrote.

    Attributes
    ----------
    frames : tuple of int
        The frame numbers, in the order written.
    paths : tuple of Path
        ``<stem>_<frame>.png`` per frame.
    contact_sheet : Path or None
        ``contact.png`` when asked for.
    """

    frames: tuple
    paths: tuple
    contact_sheet: Path | None


def parse_frame_list(text, n_frames: int, *, what: str = "--frames") -> list[int]:
    """Frame numbers from ``"0,100,200"``, ``"0-100:10"`` (first-last:step, both ends included).

    Parameters
    ----------
    text : str
        Comma-separated items, each ``N``, ``A-B`` or ``A-B:STEP``.
    n_frames : int
        Frames in the video; every number must be in ``0..n_frames-1``.
    what : str
        Name of the option, for messages.

    Returns
    -------
    frames : list of int
        In the order given, repeats dropped.

    Raises
    ------
    MdhInputError
        A malformed item, an empty range, or a frame past the end (one line naming it).
    """
    items = [t.strip() for t in str(text).split(",")]
    if not any(items):
        raise MdhInputError(f"{what}: empty frame list (give e.g. 0,100,200 or 0-100:10)")
    out: dict[int, None] = {}
    for item in items:
        m = _ITEM.match(item)
        if m is None:
            raise MdhInputError(f"{what}: {item!r} is not a frame number or a range FIRST-LAST[:STEP]")
        first = int(m.group(1))
        last = first if m.group(2) is None else int(m.group(2))
        step = 1 if m.group(3) is None else int(m.group(3))
        if last < first or step < 1:
            raise MdhInputError(f"{what}: {item!r} is an empty range (need FIRST <= LAST and STEP >= 1)")
        if last >= n_frames:
            raise MdhInputError(
                f"{what}: frame {last} is past the end (the video has frames 0..{n_frames - 1})")
        out.update(dict.fromkeys(range(first, last + 1, step)))
    return list(out)


def stretch_to_uint8(image, *, low_pct: float = LOW_PERCENTILE, high_pct: float = HIGH_PERCENTILE) -> np.ndarray:
    """8-bit display copy of a frame: uint8 as is, wider samples stretched between percentiles.

    Parameters
    ----------
    image : ndarray, shape (H, W) or (H, W, 3), uint8 or uint16
    low_pct, high_pct : float
        Percentiles (%) of all samples mapped to 0 and 255; values outside are clipped.

    Returns
    -------
    image8 : ndarray of uint8, same shape; a non-decreasing function of the input samples.
    """
    a = np.asarray(image)
    if a.dtype == np.uint8:
        return a.copy()
    lo, hi = np.percentile(a, (low_pct, high_pct))
    hi = max(hi, lo + 1.0)
    out = (a.astype(np.float32) - np.float32(lo)) * np.float32(255.0 / (hi - lo))
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def display_frame(reader, frame: int, *, low_pct: float = LOW_PERCENTILE,
                  high_pct: float = HIGH_PERCENTILE) -> np.ndarray:
    """Frame ``frame`` of an open reader as an 8-bit picture.

    Parameters
    ----------
    reader : mdh_core.io.video.VideoReader
    frame : int

    Returns
    -------
    image8 : ndarray of uint8, shape (H, W) grey or (H, W, 3) RGB
        Raw mosaics with a known ``bayer_pattern`` are demosaiced to RGB (no white balance).
    """
    img = reader.read(frame)
    pattern = getattr(reader, "bayer_pattern", None)
    if img.ndim == 2 and pattern is not None:
        img = rgb_from_bayer(img, pattern)
    return stretch_to_uint8(img, low_pct=low_pct, high_pct=high_pct)


def contact_sheet(tiles, *, tile_width_px: int = TILE_WIDTH_PX) -> np.ndarray:
    """Frames side by side in a grid, each with ``frame N`` written below it.

    Parameters
    ----------
    tiles : sequence of (int, ndarray)
        ``(frame number, 8-bit image (H, W) or (H, W, 3) RGB)``, all of one size.
    tile_width_px : int
        Width of a tile (px); frames narrower than that keep their width.

    Returns
    -------
    sheet : ndarray of uint8, shape (H_sheet, W_sheet, 3), RGB
        ``ceil(sqrt(n))`` columns; tiles separated by ``GUTTER_PX`` of background.
    """
    tiles = list(tiles)
    if not tiles:
        raise ValueError("a contact sheet needs at least one frame")
    h0, w0 = tiles[0][1].shape[:2]
    tw = min(int(tile_width_px), w0)
    th = max(1, round(h0 * tw / w0))
    cols = math.ceil(math.sqrt(len(tiles)))
    rows = math.ceil(len(tiles) / cols)
    cell_w, cell_h = tw + GUTTER_PX, th + LABEL_BAND_PX + GUTTER_PX
    sheet = np.empty((rows * cell_h + GUTTER_PX, cols * cell_w + GUTTER_PX, 3), np.uint8)
    sheet[:] = SHEET_BACKGROUND_RGB
    for i, (frame, img) in enumerate(tiles):
        rgb = img if img.ndim == 3 else cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
        x0 = GUTTER_PX + (i % cols) * cell_w
        y0 = GUTTER_PX + (i // cols) * cell_h
        sheet[y0:y0 + th, x0:x0 + tw] = cv2.resize(rgb, (tw, th), interpolation=cv2.INTER_AREA)
        band = sheet[y0 + th:y0 + th + LABEL_BAND_PX, x0:x0 + tw]
        put_label(band, [f"frame {frame}"], origin=(8, LABEL_BAND_PX - 9), scale=0.5)
    return sheet


def _write_png(path: Path, image8: np.ndarray) -> None:
    bgr = image8 if image8.ndim == 2 else cv2.cvtColor(image8, cv2.COLOR_RGB2BGR)
    with atomic_output_path(path) as tmp:
        if not cv2.imwrite(str(tmp), bgr):
            raise MdhInputError(f"{path}: cannot write the PNG")


def write_frames(video, frames, out_dir, *, contact: bool = False, low_pct: float = LOW_PERCENTILE,
                 high_pct: float = HIGH_PERCENTILE, progress=None) -> FramesWritten:
    """Write frames of a video as ``<stem>_<frame>.png`` (8 bit), optionally ``contact.png``.

    Parameters
    ----------
    video : path-like
        Anything :func:`mdh_core.io.video.open_video` opens.
    frames : str or sequence of int
        A frame list as :func:`parse_frame_list` reads it, or frame numbers.
    out_dir : path-like
        Output folder (created if missing).
    contact : bool
        Also write ``contact.png``: every frame as a labelled tile.
    low_pct, high_pct : float
        Display percentiles, see :func:`stretch_to_uint8`.
    progress : callable or None
        ``progress(iterable, total=, desc=)`` wrapping the frame loop (a progress bar).

    Returns
    -------
    written : FramesWritten

    Raises
    ------
    MdhInputError
        Missing video, a bad frame list or frames past the end (checked before anything is
        written), an output folder that is a file. If a frame fails to decode, the PNGs this
        call wrote are removed again.
    """
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise MdhInputError(f"{out_dir}: --out is a file, not a folder")
    with open_video(video) as reader:
        if isinstance(frames, str):
            numbers = parse_frame_list(frames, reader.n_frames, what=f"{reader.path}: --frames")
        else:
            numbers = parse_frame_list(",".join(str(int(k)) for k in frames), reader.n_frames,
                                       what=f"{reader.path}: frames")
        if contact and len(numbers) > MAX_SHEET_TILES:
            raise MdhInputError(f"--contact-sheet: {len(numbers)} frames, at most {MAX_SHEET_TILES} fit one sheet")
        p = Path(reader.path)
        stem = p.name if p.is_dir() else p.stem
        written, tiles = [], []
        loop = numbers if progress is None else progress(numbers, total=len(numbers), desc="frames")
        try:
            for k in loop:
                img8 = display_frame(reader, k, low_pct=low_pct, high_pct=high_pct)
                path = out_dir / f"{stem}_{k}.png"
                _write_png(path, img8)
                written.append(path)
                if contact:
                    tiles.append((k, _small(img8)))
            sheet_path = None
            if contact:
                sheet_path = out_dir / "contact.png"
                _write_png(sheet_path, contact_sheet(tiles))
        except BaseException:
            for path in written:
                path.unlink(missing_ok=True)
            raise
    return FramesWritten(frames=tuple(numbers), paths=tuple(written), contact_sheet=sheet_path)


def _small(img8: np.ndarray) -> np.ndarray:
    """A copy at most ``TILE_WIDTH_PX`` wide, kept for the contact sheet."""
    h, w = img8.shape[:2]
    if w <= TILE_WIDTH_PX:
        return img8
    return cv2.resize(img8, (TILE_WIDTH_PX, max(1, round(h * TILE_WIDTH_PX / w))), interpolation=cv2.INTER_AREA)
