"""Tests of mdh_core.io.video against independent reads (pyMRAW, pycine, struct parses, numpy
bit unpacking) on the real camera files in shared/data and on synthetic files made here."""

import os
import shutil
import struct

import cv2
import numpy as np
import pytest

from mdh_core.errors import MdhInputError
from mdh_core.io.video import (
    CineReader,
    ImageFolderReader,
    MrawReader,
    OpenCVVideoReader,
    VideoReader,
    gray_from_bayer,
    gray_from_rgb,
    open_video,
    rgb_from_bayer,
)

from shared_data import SHARED_DATA  # noqa: E402
RAW_DIR = SHARED_DATA / "highspeed_raw"
#: read_gray vs 0.299 R + 0.587 G + 0.114 B in float (counts): OpenCV uses 15-bit fixed-point
#: weights, so rounding 0.5 plus a weight error of ~1e-5 times 65535 for 16-bit data.
GRAY_TOL_COUNTS = 1.5


def _raw(name):
    p = RAW_DIR / name
    if not p.is_file():
        pytest.skip(f"real camera file {p} absent (set MDH_SHARED_DATA to the shared data folder)")
    return p


# ------------------------------------------------------------------ independent bit unpacking


def _unpack_bits_msb(buf, bits):
    """Samples of ``bits`` bits, most significant bit first, via np.unpackbits (independent
    of the shift-and-mask code in mdh_core.io.video)."""
    b = np.unpackbits(np.frombuffer(bytes(buf), dtype=np.uint8)).reshape(-1, bits)
    weights = (1 << np.arange(bits - 1, -1, -1)).astype(np.uint32)
    return (b.astype(np.uint32) @ weights).astype(np.uint16)


def _pack_bits_msb(samples, bits):
    """Inverse of _unpack_bits_msb: pack samples MSB first into bytes."""
    s = np.asarray(samples, dtype=np.uint32).reshape(-1, 1)
    b = ((s >> np.arange(bits - 1, -1, -1)) & 1).astype(np.uint8)
    return np.packbits(b.reshape(-1)).tobytes()


# ------------------------------------------------------------------ Photron MRAW, real files


@pytest.mark.parametrize(
    "name, shape, vmin, vmax, fps",
    [("ball_12bit", (15, 384, 384), 84, 4095, 30000.0), ("beam", (4, 80, 1024), None, 4095, 50000.0)],
)
def test_mraw_real_matches_pymraw(name, shape, vmin, vmax, fps):
    pyMRAW = pytest.importorskip("pyMRAW")  # no longer a dependency; stored checksums in test_raw_readers

    mraw = _raw(f"{name}.mraw")
    ref, _ = pyMRAW.load_video(str(mraw.with_suffix(".cihx")))
    ref = np.asarray(ref)
    with open_video(mraw) as r:
        assert isinstance(r, MrawReader) and isinstance(r, VideoReader)
        assert (len(r), r.image_size, r.dtype, r.bit_depth, r.fps) == (
            shape[0], (shape[2], shape[1]), np.dtype(np.uint16), 12, fps)
        order = np.random.default_rng(0).permutation(len(r))
        frames = {int(k): r.read(k) for k in order}  # random access order
        got = np.stack([frames[k] for k in range(len(r))])
        assert np.array_equal(r.read_gray(1), frames[1])
    assert got.shape == ref.shape == shape and got.dtype == np.uint16
    assert np.array_equal(got, ref)
    assert got.max() == vmax and (vmin is None or got.min() == vmin)


def test_mraw_12bit_unpack_independent():
    mraw = _raw("ball_12bit.mraw")
    nbytes = 384 * 384 * 12 // 8
    raw = mraw.read_bytes()[7 * nbytes:8 * nbytes]
    with open_video(mraw.with_suffix(".cihx")) as r:  # the header path dispatches too
        assert np.array_equal(r.read(7), _unpack_bits_msb(raw, 12).reshape(384, 384))


def test_mraw_truncated_names_frame(tmp_path):
    src = _raw("ball_12bit.mraw")
    dst = tmp_path / "cut.mraw"
    dst.write_bytes(src.read_bytes()[:-1000])  # last frame loses its tail
    shutil.copy(src.with_suffix(".cihx"), tmp_path / "cut.cihx")
    with open_video(dst) as r:
        assert r.read(13).shape == (384, 384)
        with pytest.raises(MdhInputError, match=r"cut\.mraw: frame 14 is truncated"):
            r.read(14)
    with pytest.raises(MdhInputError, match="frame 0: the reader is closed"):
        r.read(0)


def test_mraw_missing_header(tmp_path):
    p = tmp_path / "lonely.mraw"
    p.write_bytes(b"\0" * 64)
    with pytest.raises(MdhInputError, match="no .cihx or .cih header"):
        open_video(p)


def _write_cih(path, w, h, n, bits, fps=1000, depth=None, side="Lower", ctype="Mono"):
    lines = [
        "#Camera Information Header",
        f"Record Rate(fps) : {fps}",
        f"Total Frame : {n}",
        f"Image Width : {w}",
        f"Image Height : {h}",
        f"Color Type : {ctype}",
        f"Color Bit : {bits}",
        "File Format : MRAW",
        f"EffectiveBit Depth : {depth or bits}",
        f"EffectiveBit Side : {side}",
        "",
    ]
    path.write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize("bits", [8, 12, 16])
def test_mraw_synthetic_cih_all_depths(tmp_path, bits):
    rng = np.random.default_rng(bits)
    w, h, n = 12, 6, 5
    frames = rng.integers(0, 2 ** bits, size=(n, h, w), dtype=np.uint16)
    if bits == 8:
        data = frames.astype(np.uint8).tobytes()
    elif bits == 16:
        data = frames.astype("<u2").tobytes()
    else:
        data = _pack_bits_msb(frames.reshape(-1), 12)
    (tmp_path / "syn.mraw").write_bytes(data)
    _write_cih(tmp_path / "syn.cih", w, h, n, bits)
    with open_video(tmp_path / "syn.mraw") as r:
        assert r.dtype == (np.uint8 if bits == 8 else np.uint16) and r.bit_depth == bits
        assert r.fps == 1000.0 and r.image_size == (w, h)
        for k in (3, 0, 4, 1):
            assert np.array_equal(r.read(k), frames[k])


def test_mraw_colour_rejected(tmp_path):
    (tmp_path / "c.mraw").write_bytes(b"\0" * 24)
    _write_cih(tmp_path / "c.cih", 2, 2, 1, 8, ctype="Color")
    with pytest.raises(MdhInputError, match="colour type 'color'"):
        open_video(tmp_path / "c.mraw")


# ------------------------------------------------------------------ Phantom CINE

# Offsets from the public CINE file-format description (CINEFILEHEADER is 44 bytes,
# BITMAPINFOHEADER 40 bytes, both little endian).
_CFH = struct.Struct("<2sHHHiIiIIIIQ")
_BIH = struct.Struct("<IiiHHIIiiII")


def _parse_cine_headers(blob):
    cfh = dict(zip(
        ["type", "header_size", "compression", "version", "first_movie_image", "total_count",
         "first_no", "count", "off_bih", "off_setup", "off_offsets", "trigger"],
        _CFH.unpack_from(blob, 0)))
    bih = dict(zip(
        ["size", "width", "height", "planes", "bit_count", "compression", "size_image",
         "xppm", "yppm", "clr_used", "clr_important"],
        _BIH.unpack_from(blob, cfh["off_bih"])))
    offsets = struct.unpack_from(f"<{cfh['count']}q", blob, cfh["off_offsets"])
    return cfh, bih, offsets


def test_cine_real_header_and_pixels_independent():
    path = _raw("chart1.cine")
    blob = path.read_bytes()
    cfh, bih, offsets = _parse_cine_headers(blob)
    assert cfh["type"] == b"CI" and bih["compression"] == 256  # packed 10 bit
    with open_video(path) as r:
        assert isinstance(r, CineReader)
        assert (len(r), r.image_size) == (cfh["count"], (bih["width"], bih["height"]))
        assert (r.dtype, r.bit_depth, r.bayer_pattern, r.fps) == (np.dtype(np.uint16), 12, "GBRG", 25.0)
        got = r.read(0)
    # Independent pixel read: annotation block, then P10 data unpacked bit by bit, then the
    # SDK linearisation table.
    try:
        from pycine.linLUT import linLUT
    except ImportError:  # pycine is gone: mdh's copy, whose sha256 test_raw_readers checks
        from mdh_core.io.cine_header import P10_TO_LINEAR_12BIT as linLUT

    off = offsets[0]
    ann = struct.unpack_from("<I", blob, off)[0]
    nbytes = struct.unpack_from("<I", blob, off + ann - 4)[0]
    codes = _unpack_bits_msb(blob[off + ann:off + ann + nbytes], 10)
    expect = np.asarray(linLUT)[codes].reshape(bih["height"], bih["width"])
    assert got.shape == (1080, 2048) and got.dtype == np.uint16
    assert np.array_equal(got, expect)
    assert got.max() == 4095


def test_cine_real_matches_pycine_reader():
    read_frames = pytest.importorskip("pycine.raw").read_frames

    path = _raw("chart1.cine")
    frames, _, bpp = read_frames(str(path))
    ref = next(frames)
    with open_video(path) as r:
        got = r.read(0)
    # pycine rescales the linearised values from [64, 4064] to [0, 4095]; mdh keeps them.
    assert bpp == 12 and ref.shape == got.shape == (1080, 2048) and ref.max() == 4095
    assert np.array_equal(np.interp(got, [64, 4064], [0, 4095]).astype(np.uint16), ref)


def test_cine_real_bayer_orientation_colour_chart():
    """The chart's red/green/blue/yellow patches come out in those colours, and the white patch
    in the bottom-left corner: checks both the GBRG pattern and the top-down row order."""
    with open_video(_raw("chart1.cine")) as r:
        raw = r.read(0)
        gray = r.read_gray(0)
    rgb = rgb_from_bayer(raw, "GBRG").astype(float)

    def patch(u_px, v_px):
        return rgb[v_px - 20:v_px + 20, u_px - 20:u_px + 20].reshape(-1, 3).mean(axis=0)

    red, green, blue = patch(940, 660), patch(580, 680), patch(260, 700)
    yellow, white = patch(1280, 650), patch(260, 960)
    assert red[0] > 2 * red[1] and red[0] > 2 * red[2]
    assert green[1] > 2 * green[0] and green[1] > 2 * green[2]
    assert blue[2] > 1.4 * blue[1] > 1.4 * blue[0]
    assert min(yellow[:2]) > 2.5 * yellow[2]
    assert white.min() > 3900
    # read_gray is the luminance of that demosaic
    expect = rgb[600:700, 900:1000] @ np.array([0.299, 0.587, 0.114])
    assert np.abs(gray[600:700, 900:1000] - expect).max() <= GRAY_TOL_COUNTS


def _synthetic_cine(path, template, frames, encoding, annotation=8):
    """Write a CINE with the template's header/setup and new frames.

    encoding: "u16" (BI_RGB 16 bit, bottom-up), "u8", "p12" (P12L, top-down), "rgb48".
    """
    cfh, bih, _ = _parse_cine_headers(template)
    head = bytearray(template[:cfh["off_offsets"]])
    n, h, w = frames.shape[:3]
    bit_count, comp = {"u16": (16, 0), "u8": (8, 0), "p12": (16, 1024), "rgb48": (48, 0)}[encoding]
    compression = 0  # grey / interpolated colour
    # CINEFILEHEADER: Compression, ImageCount, TotalImageCount
    struct.pack_into("<H", head, 4, compression)
    struct.pack_into("<I", head, 12, n)
    struct.pack_into("<I", head, 20, n)
    blobs = []
    for f in frames:
        if encoding == "u16":
            data = f[::-1].astype("<u2").tobytes()
        elif encoding == "u8":
            data = f[::-1].astype(np.uint8).tobytes()
        elif encoding == "rgb48":
            data = f[::-1, :, ::-1].astype("<u2").tobytes()
        else:
            data = _pack_bits_msb(f.reshape(-1), 12)
        blobs.append(data)
    struct.pack_into("<iiHHII", head, cfh["off_bih"] + 4, w, h, 1, bit_count, comp, len(blobs[0]))
    # Setup.CFA is at byte 808 of the packed SETUP (Phantom SDK layout)
    struct.pack_into("<I", head, cfh["off_setup"] + 808, 0)
    table_at = len(head)
    pos = table_at + 8 * n
    offsets, body = [], bytearray()
    for data in blobs:
        offsets.append(pos + len(body))
        body += struct.pack("<I", annotation) + b"\xab" * (annotation - 8) + struct.pack("<I", len(data))
        body += data
    path.write_bytes(bytes(head) + struct.pack(f"<{n}q", *offsets) + bytes(body))
    return path


@pytest.mark.parametrize("encoding, bits", [("u16", 12), ("u8", 8), ("p12", 12), ("rgb48", 12)])
def test_cine_synthetic_encodings(tmp_path, encoding, bits):
    template = _raw("chart1.cine").read_bytes()
    rng = np.random.default_rng(7)
    shape = (4, 6, 10, 3) if encoding == "rgb48" else (4, 6, 10)
    frames = rng.integers(0, 2 ** bits, size=shape, dtype=np.uint16)
    p = _synthetic_cine(tmp_path / f"{encoding}.cine", template, frames, encoding, annotation=24)
    with open_video(p) as r:
        assert len(r) == 4 and r.image_size == (10, 6) and r.bayer_pattern is None
        assert r.dtype == (np.uint8 if encoding == "u8" else np.uint16)
        for k in (2, 0, 3, 1):
            got = r.read(k)
            assert got.dtype == r.dtype and np.array_equal(got, frames[k])
        if encoding == "rgb48":
            expect = frames[1].astype(float) @ np.array([0.299, 0.587, 0.114])
            assert np.abs(r.read_gray(1) - expect).max() <= GRAY_TOL_COUNTS
        else:
            assert np.array_equal(r.read_gray(1), frames[1])


def test_cine_truncated_names_frame(tmp_path):
    template = _raw("chart1.cine").read_bytes()
    frames = np.random.default_rng(1).integers(0, 4096, size=(3, 4, 8), dtype=np.uint16)
    p = _synthetic_cine(tmp_path / "t.cine", template, frames, "u16")
    p.write_bytes(p.read_bytes()[:-10])
    with open_video(p) as r:
        assert np.array_equal(r.read(1), frames[1])
        with pytest.raises(MdhInputError, match=r"t\.cine: frame 2 is truncated"):
            r.read(2)
    real = tmp_path / "chart_cut.cine"
    real.write_bytes(template[: len(template) // 2])
    with open_video(real) as r, pytest.raises(MdhInputError, match="frame 0 is truncated"):
        r.read(0)
    stub = tmp_path / "stub.cine"
    stub.write_bytes(template[:30])
    with pytest.raises(MdhInputError, match="stub.cine"):
        open_video(stub)


def test_cine_not_a_cine(tmp_path):
    p = tmp_path / "fake.cine"
    p.write_bytes(b"XY" + b"\0" * 20000)
    with pytest.raises(MdhInputError, match="not a Phantom CINE"):
        open_video(p)


# ------------------------------------------------------------------ Bayer helpers


@pytest.mark.parametrize("pattern", ["RGGB", "GRBG", "GBRG", "BGGR"])
def test_bayer_tables_on_uniform_mosaic(pattern):
    rgb_true = {"R": 1000, "G": 2000, "B": 3000}
    raw = np.zeros((10, 12), dtype=np.uint16)
    for i in range(2):
        for j in range(2):
            raw[i::2, j::2] = rgb_true[pattern[2 * i + j]]
    inner = (slice(2, -2), slice(2, -2))
    assert np.all(rgb_from_bayer(raw, pattern)[inner] == (1000, 2000, 3000))
    lum = 0.299 * 1000 + 0.587 * 2000 + 0.114 * 3000
    assert np.abs(gray_from_bayer(raw, pattern)[inner].astype(float) - lum).max() <= GRAY_TOL_COUNTS


def test_gray_from_rgb_weights():
    rgb = np.random.default_rng(3).integers(0, 65536, size=(5, 7, 3), dtype=np.uint16)
    expect = rgb.astype(float) @ np.array([0.299, 0.587, 0.114])
    got = gray_from_rgb(rgb)
    assert got.dtype == np.uint16 and np.abs(got - expect).max() <= GRAY_TOL_COUNTS


# ------------------------------------------------------------------ image folders


def _write_seq(folder, frames, numbers, fmt="frame_{:04d}.png"):
    folder.mkdir(exist_ok=True)
    for f, n in zip(frames, numbers):
        img = f if f.ndim == 2 else cv2.cvtColor(f, cv2.COLOR_RGB2BGR)
        assert cv2.imwrite(str(folder / fmt.format(n)), img)
    return folder


@pytest.mark.parametrize(
    "dtype, channels, ext",
    [(np.uint8, 1, "png"), (np.uint16, 1, "png"), (np.uint16, 3, "png"), (np.uint16, 1, "tif"),
     (np.uint16, 3, "tiff"), (np.uint8, 3, "tif")],
)
def test_folder_lossless_native_depth(tmp_path, dtype, channels, ext):
    rng = np.random.default_rng(5)
    top = np.iinfo(dtype).max
    shape = (4, 9, 13) if channels == 1 else (4, 9, 13, 3)
    frames = rng.integers(0, top + 1, size=shape, dtype=dtype)
    frames[0].flat[0] = top  # the full range must survive
    folder = _write_seq(tmp_path / "seq", frames, range(1, 5), "img_{:04d}." + ext)
    with open_video(folder) as r:
        assert isinstance(r, ImageFolderReader)
        assert (len(r), r.image_size, r.dtype, r.bit_depth, r.fps) == (
            4, (13, 9), np.dtype(dtype), 8 * np.dtype(dtype).itemsize, None)
        for k in (3, 1, 0, 2):
            assert np.array_equal(r.read(k), frames[k])
        if channels == 3:
            expect = frames[2].astype(float) @ np.array([0.299, 0.587, 0.114])
            assert np.abs(r.read_gray(2) - expect).max() <= GRAY_TOL_COUNTS


def test_folder_jpeg(tmp_path):
    frames = np.zeros((2, 32, 32, 3), dtype=np.uint8)
    frames[:, :, :16] = (200, 40, 40)
    folder = _write_seq(tmp_path / "jpg", frames, [0, 1], "{:d}.jpg")
    with open_video(folder) as r:
        got = r.read(1)
        assert got.shape == (32, 32, 3) and got.dtype == np.uint8
        # lossy: the red half stays red (RGB order), within JPEG error (counts)
        assert np.abs(got[8:24, 2:12].astype(int) - (200, 40, 40)).max() < 12


def test_folder_natural_sort(tmp_path):
    frames = np.arange(12, dtype=np.uint8)[:, None, None] * np.ones((1, 3, 4), np.uint8)
    folder = _write_seq(tmp_path / "nat", frames, range(1, 13), "shot{:d}.png")
    (folder / "notes.txt").write_text("not an image")
    with open_video(folder) as r:
        assert r.numbers == list(range(1, 13))
        assert [r.read(k)[0, 0] for k in range(12)] == list(range(12))


def test_folder_gap_reported(tmp_path):
    frames = np.zeros((4, 3, 4), dtype=np.uint8) + np.arange(4, dtype=np.uint8)[:, None, None]
    folder = _write_seq(tmp_path / "gap", frames, [1, 2, 4, 5])
    with pytest.raises(MdhInputError, match=r"image number 3 missing from the sequence 1\.\.5"):
        open_video(folder)
    with open_video(folder, allow_gaps=True) as r:
        assert len(r) == 4 and r.numbers == [1, 2, 4, 5]
        assert r.read(2)[0, 0] == 2  # frame 2 is file 0004


def test_folder_corrupt_and_truncated(tmp_path):
    frames = np.random.default_rng(2).integers(0, 65536, size=(3, 40, 50), dtype=np.uint16)
    folder = _write_seq(tmp_path / "bad", frames, [0, 1, 2])
    good = (folder / "frame_0001.png").read_bytes()
    (folder / "frame_0001.png").write_bytes(good[: len(good) // 2])  # header intact, data cut
    with open_video(folder) as r:
        assert np.array_equal(r.read(2), frames[2])
        with pytest.raises(MdhInputError, match=r"frame_0001\.png: frame 1 cannot be decoded"):
            r.read(1)
    (folder / "frame_0002.png").write_bytes(b"garbage, not a PNG" * 10)
    with pytest.raises(MdhInputError, match=r"frame_0002\.png: not a readable image"):
        open_video(folder)


def test_folder_mismatched_size(tmp_path):
    folder = _write_seq(tmp_path / "mix", [np.zeros((4, 5), np.uint8)] * 2, [0, 1])
    cv2.imwrite(str(folder / "frame_0002.png"), np.zeros((4, 6), np.uint8))
    with pytest.raises(MdhInputError, match=r"frame_0002\.png: image is 6x4"):
        open_video(folder)
    cv2.imwrite(str(folder / "frame_0002.png"), np.zeros((4, 5), np.uint16))
    with pytest.raises(MdhInputError, match=r"frame_0002\.png: image is 5x4 I;16"):
        open_video(folder)


def test_folder_mismatch_found_lazily(tmp_path):
    """A frame replaced after opening is caught when read."""
    folder = _write_seq(tmp_path / "lazy", [np.zeros((4, 5), np.uint8)] * 3, [0, 1, 2])
    with open_video(folder) as r:
        cv2.imwrite(str(folder / "frame_0001.png"), np.zeros((4, 7), np.uint8))
        with pytest.raises(MdhInputError, match=r"frame 1 is 7x4 uint8 .*unlike frame 0"):
            r.read(1)


def test_folder_duplicate_number_and_empty(tmp_path):
    folder = _write_seq(tmp_path / "dup", [np.zeros((2, 2), np.uint8)] * 2, [1, 1], "a{:d}.png")
    cv2.imwrite(str(folder / "b1.png"), np.zeros((2, 2), np.uint8))
    with pytest.raises(MdhInputError, match="frame number 1 also used"):
        open_video(folder)
    (tmp_path / "empty").mkdir()
    with pytest.raises(MdhInputError, match="no image files"):
        open_video(tmp_path / "empty")


# ------------------------------------------------------------------ AVI through OpenCV

_BITS, _CELL = 6, 16  # frame number drawn as 6 black/white cells of 16x16 px


def _draw_number(k, h=48, w=_BITS * _CELL):
    img = np.zeros((h, w, 3), np.uint8)
    for b in range(_BITS):
        if (k >> b) & 1:
            img[:, b * _CELL:(b + 1) * _CELL] = 255
    img[32:, :, 0] = 255  # a red stripe below (R channel) to check RGB order
    img[32:, :, 1:] = 0
    return img


def _decode_number(img):
    cells = img[4:28].reshape(24, _BITS, _CELL, 3).mean(axis=(0, 2, 3))
    return int(sum(1 << b for b in range(_BITS) if cells[b] > 128))


def _write_avi(path, n, fps=250.0):
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (_BITS * _CELL, 48))
    assert vw.isOpened()
    for k in range(n):
        vw.write(cv2.cvtColor(_draw_number(k), cv2.COLOR_RGB2BGR))
    vw.release()
    return path


def test_avi_exact_random_seek(tmp_path):
    p = _write_avi(tmp_path / "count.avi", 50)
    with open_video(p) as r:
        assert isinstance(r, OpenCVVideoReader)
        assert (len(r), r.image_size, r.dtype, r.bit_depth) == (50, (96, 48), np.dtype(np.uint8), 8)
        assert r.fps == pytest.approx(250.0)
        order = list(np.random.default_rng(4).permutation(50)) + [10, 11, 12, 12, 49, 0]
        for k in order:
            img = r.read(k)
            assert img.shape == (48, 96, 3)
            assert _decode_number(img) == k
        red = r.read(3)[40, 50].astype(int)
        assert red[0] > 200 and red[1] < 50 and red[2] < 50
        assert r.read_gray(5).shape == (48, 96)
        with pytest.raises(MdhInputError, match=r"count\.avi: frame 50 is out of range"):
            r.read(50)


def test_avi_truncated_names_frame(tmp_path):
    p = _write_avi(tmp_path / "whole.avi", 50)
    cut = tmp_path / "cut.avi"
    cut.write_bytes(p.read_bytes()[: p.stat().st_size // 2])
    with open_video(cut) as r:
        assert _decode_number(r.read(5)) == 5
        with pytest.raises(MdhInputError, match=r"cut\.avi: frame 49 cannot be decoded"):
            r.read(49)
        assert _decode_number(r.read(6)) == 6  # a failed read leaves the reader usable


def test_avi_corrupt_file(tmp_path):
    p = tmp_path / "junk.avi"
    p.write_bytes(b"RIFF" + os.urandom(2000))
    with pytest.raises(MdhInputError, match="junk.avi"):
        open_video(p)


# ------------------------------------------------------------------ dispatch and protocol


def test_open_video_errors(tmp_path):
    with pytest.raises(MdhInputError, match="video not found"):
        open_video(tmp_path / "nope.cine")
    (tmp_path / "clip.xyz").write_bytes(b"1")
    with pytest.raises(MdhInputError, match="unknown video type '.xyz'"):
        open_video(tmp_path / "clip.xyz")


def test_frame_index_checks(tmp_path):
    folder = _write_seq(tmp_path / "idx", [np.zeros((2, 3), np.uint8)] * 2, [0, 1])
    r = open_video(folder)
    with pytest.raises(MdhInputError, match=r"frame -1 is out of range \(the video has frames 0\.\.1\)"):
        r.read(-1)
    with pytest.raises(MdhInputError, match="not an integer"):
        r.read(1.0)
    assert r.read(np.int64(1)).shape == (2, 3)
    r.close()
