"""Frames decoded region by region: the tracker unpacks only the pixels around its targets.

Unpacking a 1024 x 1024 12-bit packed RAW frame (Phantom P12L, Photron 12-bit MRAW) costs
~1-2.5 ms on the 2-core test machine (:func:`mdh_core.io.video.unpack_12bit`); a steadily
tracked target needs a window of ~40 x 40 px, so 16 targets need a few % of the frame. A
:class:`LazyFrame` holds a frame's packed bytes (one ``os.pread``) and unpacks them tile by tile
(:data:`TILE_PX`) when asked for regions (:meth:`LazyFrame.ensure_boxes`,
``frame[v0:v1, u0:u1]``). Anything else that looks at the pixels (``np.asarray(frame)``, any
other attribute or index) gets the whole frame decoded first, so every consumer sees exactly
the pixels the reader's ``read_gray`` gives; only the callers that name their windows (the
tracker's ``correlation_advanced`` fits: ``before_cut`` of
:func:`mdh_core.track.detectors.detect_correlation_advanced_many` and
:func:`~mdh_core.track.detectors.detect_correlation_advanced`) skip the rest of the frame. The
reader thread unpacks each frame around the tracker's last windows before handing it over
(:class:`RegionHints`). Values are bit for bit those of ``read_gray``: the same unpacking of the
same bytes (tests/test_regions.py). Measured on the 1000-frame full-size case
(docs/benchmarks.md, issue 21): 2-3 % less CPU for mdh's tracker, whose measuring costs
~2.5 ms a frame against ~0.9 ms of whole-frame decoding; ~25 % less for a plain OpenCV
``matchTemplate`` loop.

Why by hand: no library decodes part of a packed RAW frame (pyMRAW and pycine unpack whole
files or frames).
"""

from __future__ import annotations

import os

import numpy as np

from mdh_core.io.video import _CINE_BI_PACKED_12L, CineReader, MrawReader, _check_open, _frame_index, unpack_12bit

#: Side of the square tiles a frame is unpacked in, px (even: a tile row starts on a whole
#: 2-pixel, 3-byte group). A tracker window of ~40 px touches 3-4 tiles along each axis.
TILE_PX = 16
_TILE_ROWS = np.arange(TILE_PX)
#: The tracker's windows of a frame are decoded ahead, in the reader thread, for the frames it
#: reads next (up to :data:`mdh_core.track.prefetch.PREFETCH_FRAMES` ahead), grown by this
#: margin, px: a target moving up to ~3 px a frame stays inside; a window that is not (fast
#: motion) is decoded by the tracker itself, as without hints.
HINT_MARGIN_PX = 8
#: Set (to any value but "" or "0") to decode every frame whole, as before (a comparison run).
ENV_FULL_DECODE = "MDH_TRACK_FULL_DECODE"
#: Value of the pixels of a :class:`LazyFrame` not decoded yet: None leaves them undefined
#: (``np.empty``: no 2 MB memset or page faults a frame; nothing reads them, which the tests
#: show by setting 65535, beyond 12 bit).
UNDECODED_VALUE = None


class LazyFrame:
    """One 12-bit packed grey frame, unpacked on demand (module docstring).

    Parameters
    ----------
    packed : ndarray of uint8, shape (height * width * 3 // 2,)
        The frame's bytes, rows top-down, 2 pixels in 3 bytes (big-endian nibbles,
        :func:`mdh_core.io.video.unpack_12bit`).
    width, height : int
        Image size, px; ``width`` even.
    fill : int, optional
        Value of the pixels not decoded yet (default :data:`UNDECODED_VALUE`; None: undefined).

    Attributes
    ----------
    shape : (int, int)
        ``(height, width)``, as the decoded array's.
    dtype : numpy.dtype
        uint16.
    """

    ndim = 2
    dtype = np.dtype(np.uint16)

    def __init__(self, packed, width, height, fill=None):
        if width % 2 or packed.size != width * height * 3 // 2:
            raise ValueError(f"LazyFrame: {packed.size} bytes for a {width}x{height} 12-bit frame (width even)")
        self.shape = (int(height), int(width))
        self.size = int(height) * int(width)
        self._packed = packed
        self._rows = packed.reshape(height, width * 3 // 2)
        fill = UNDECODED_VALUE if fill is None else fill
        self._img = np.empty(self.shape, np.uint16) if fill is None else np.full(self.shape, fill, np.uint16)
        self._tiles_per_row = -(-int(width) // TILE_PX)
        # decoded tiles, by row * tiles per row + column
        self._done = np.zeros(-(-int(height) // TILE_PX) * self._tiles_per_row, bool)
        self._all = False
        self.decoded_px = 0            # pixels decoded so far (statistics)
        self._ahead = ()               # boxes decoded ahead (RegionHints), all tiles done
        self.hints = None              # RegionHints that this frame's tracker windows update

    @property
    def partial(self) -> np.ndarray:
        """The frame's array as decoded so far, shape (h, w) uint16 (use with :meth:`ensure`)."""
        return self._img

    def ensure(self, u0, v0, u1, v1) -> None:
        """Decode the pixels ``[v0:v1, u0:u1]`` (clipped to the image) if not done yet.

        Parameters
        ----------
        u0, v0, u1, v1 : int
            Column and row bounds, px, end excluded (as slices).
        """
        self.ensure_boxes(((u0, v0, u1, v1),))

    def ensure_boxes(self, boxes) -> None:
        """Decode the pixels of every box ``(u0, v0, u1, v1)`` (as :meth:`ensure`), in one pass.

        The tiles of :data:`TILE_PX` px that the boxes touch and that are not decoded yet are
        gathered (one fancy index of their byte rows), unpacked together and scattered into
        the frame: ~10 numpy calls a frame, whatever the number of boxes.
        """
        if self._all or not len(boxes):
            return
        ahead = self._ahead
        if ahead:
            # decoded ahead around the last frames' windows: usually every box is inside one
            n = len(ahead)
            for j, (u0, v0, u1, v1) in enumerate(boxes):
                a = ahead[j % n]
                if a[0] <= u0 and a[1] <= v0 and u1 <= a[2] and v1 <= a[3]:
                    continue
                if not any(a[0] <= u0 and a[1] <= v0 and u1 <= a[2] and v1 <= a[3] for a in ahead):
                    break
            else:
                return
        h, w = self.shape
        t = TILE_PX
        ntx = self._tiles_per_row
        # the tiles of every box, vectorised (a Python loop over ~200 tiles cost ~0.5 ms a frame)
        b = np.array(boxes, np.intp).reshape(-1, 4)
        np.clip(b, 0, (w, h, w, h), out=b)
        b = b[(b[:, 0] < b[:, 2]) & (b[:, 1] < b[:, 3])]
        if not len(b):
            return
        t0 = b[:, :2] // t                                   # first tile column, row
        t1 = (b[:, 2:] - 1) // t                             # last
        span = int((t1 - t0).max()) + 1
        d = np.arange(span)
        cols = t0[:, 0, None] + d                            # (n, span)
        rows = t0[:, 1, None] + d
        ok = (cols <= t1[:, 0, None])[:, None, :] & (rows <= t1[:, 1, None])[:, :, None]
        ids = (rows[:, :, None] * ntx + cols[:, None, :])[ok]
        ids = np.unique(ids[~self._done[ids]])
        if not len(ids):
            return
        self._done[ids] = True
        new = ids.tolist()
        if h % t or w % t:             # edge tiles are partial: one box per tile
            for n in new:
                ty, tx = divmod(n, ntx)
                x0, y0, x1, y1 = tx * t, ty * t, min(w, tx * t + t), min(h, ty * t + t)
                seg = self._rows[y0:y1, x0 * 3 // 2:x1 * 3 // 2]
                self._img[y0:y1, x0:x1] = unpack_12bit(seg).reshape(y1 - y0, x1 - x0)
                self.decoded_px += (y1 - y0) * (x1 - x0)
        else:
            ty, tx = np.divmod(ids, ntx)
            rows = (ty * t)[:, None] + _TILE_ROWS               # (n, t) image rows of each tile
            # a tile's row is one (3 t / 2)-byte element of the packed row, one 2 t-byte one of the image
            packed = self._rows.view(f"V{3 * t // 2}")[rows, tx[:, None]]
            vals = unpack_12bit(packed.view(np.uint8))
            self._img.view(f"V{2 * t}")[rows, tx[:, None]] = vals.view(f"V{2 * t}").reshape(len(new), t)
            self.decoded_px += len(new) * t * t

    def ensure_boxes_and_hint(self, boxes) -> None:
        """:meth:`ensure_boxes`, and hand the boxes to the reader thread as the ones to decode
        ahead in the next frames (:class:`RegionHints`), when this frame has hints."""
        self.ensure_boxes(boxes)
        if self.hints is not None:
            self.hints.set(boxes)

    def decode_ahead(self, hints) -> None:
        """Decode the boxes of ``hints`` now (the reader thread, before the frame is used)."""
        self.hints = hints
        boxes = hints.boxes
        if boxes:
            self.ensure_boxes(boxes)
            self._ahead = boxes

    def full(self) -> np.ndarray:
        """The whole frame, decoded, shape (h, w) uint16 (the array itself, not a copy)."""
        if not self._all:
            h, w = self.shape
            self._img[...] = unpack_12bit(self._packed).reshape(h, w)
            self._all = True
            self.decoded_px = h * w
        return self._img

    def __array__(self, dtype=None, copy=None):
        a = self.full()
        if dtype is not None and np.dtype(dtype) != a.dtype:
            return a.astype(dtype)
        return a.copy() if copy else a

    def __getitem__(self, key):
        box = _slice_box(key, self.shape)
        if box is None:
            return self.full()[key]
        self.ensure(*box)
        return self._img[key]

    def __getattr__(self, name):
        # any other use of the pixels (astype, mean, ...): the whole frame
        if name.startswith("__"):
            raise AttributeError(name)
        return getattr(self.full(), name)


def _slice_box(key, shape):
    """``(u0, v0, u1, v1)`` of a ``[rows, cols]`` index of unit-step slices (or rows only), else None."""
    h, w = shape
    if isinstance(key, slice):
        key = (key,)
    if not isinstance(key, tuple) or not 1 <= len(key) <= 2 or not all(isinstance(s, slice) for s in key):
        return None
    v0, v1, sv = key[0].indices(h)
    u0, u1, su = key[1].indices(w) if len(key) == 2 else (0, w, 1)
    if sv != 1 or su != 1:
        return None
    return u0, v0, u1, v1


class RegionHints:
    """The tracker's last windows, grown by :data:`HINT_MARGIN_PX`, for the reader thread.

    Set by the consumer (:meth:`LazyFrame.ensure_boxes_and_hint`), read by the reader thread
    (:meth:`LazyFrame.decode_ahead`); one reference swapped, no lock needed.

    Attributes
    ----------
    boxes : tuple of (int, int, int, int)
        Pixel boxes ``(u0, v0, u1, v1)``, end excluded.
    """

    def __init__(self):
        self.boxes = ()

    def set(self, boxes) -> None:
        m = HINT_MARGIN_PX
        self.boxes = tuple((int(u0) - m, int(v0) - m, int(u1) + m, int(v1) + m) for u0, v0, u1, v1 in boxes)


def region_reader(reader, hints=None):
    """``read(frame) -> LazyFrame`` for a reader of 12-bit packed grey frames, else None.

    Parameters
    ----------
    reader : VideoReader
        A :class:`~mdh_core.io.video.CineReader` (P12L, mono) or
        :class:`~mdh_core.io.video.MrawReader` (12 bit, not a raw colour mosaic) with an even
        width; other readers (image folders, 8/16-bit, packed 10-bit, colour, video files) and
        the environment variable :data:`ENV_FULL_DECODE` give None (decode whole frames with
        ``read_gray``).

    hints : RegionHints, optional
        Boxes to decode as soon as a frame is read (in the reader's thread); the frames update
        them from the tracker's windows.

    Returns
    -------
    callable or None
        ``read(frame)``: the frame's bytes (one ``os.pread``, the reader's checks) as a
        :class:`LazyFrame`.
    """
    if os.environ.get(ENV_FULL_DECODE, "") not in ("", "0"):
        return None
    w, h = reader.image_size
    if w % 2:
        return None
    if isinstance(reader, CineReader):
        if reader._encoding != _CINE_BI_PACKED_12L or reader._raw_cfa or reader._channels != 1:     # P12L mono only
            return None

        def read(frame):
            k = _frame_index(reader, frame)
            _check_open(reader, k)
            f = LazyFrame(reader._image_bytes(k), w, h)
            if hints is not None:
                f.decode_ahead(hints)
            return f
        return read
    if isinstance(reader, MrawReader):
        if reader._bits != 12 or reader._raw_colour:
            return None

        def read(frame):
            k = _frame_index(reader, frame)
            _check_open(reader, k)
            start = k * reader._frame_bytes
            stop = start + reader._frame_bytes
            if stop > reader._data.size:
                reader.read(k)        # its truncation error
            f = LazyFrame(reader._data.read(start, stop), w, h)
            if hints is not None:
                f.decode_ahead(hints)
            return f
        return read
    return None


def window_access(image, hint=False):
    """``(array, before_cut)`` for a detector call that names its windows.

    Parameters
    ----------
    image : ndarray or LazyFrame
    hint : bool
        The windows are those to decode ahead in the next frames (the tracker's batched fits).

    Returns
    -------
    (ndarray, callable or None)
        For a :class:`LazyFrame`, its partly decoded array and its :meth:`LazyFrame.ensure_boxes`;
        for an array, itself and None.
    """
    if isinstance(image, LazyFrame):
        return image.partial, image.ensure_boxes_and_hint if hint else image.ensure_boxes
    return image, None
