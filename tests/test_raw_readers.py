"""Tests of mdh's own RAW header readers (mdh_core.io.cine_header, mdh_core.io.cih_header) and
packed-sample unpacking (issue 19).

References, independent of the code under test:

* decoded frames and ``mdh info`` headers of the real files stored in
  tests/data/highspeed_raw_reference.json, computed with the readers of before issue 19
  (headers parsed by pyMRAW 0.33 / pycine 0.3.2), so the tests still mean something once
  those libraries are gone;
* pyMRAW's and pycine's own parses, when they are importable;
* a bit-by-bit pure-Python unpacker for the 10- and 12-bit packings.
"""

import hashlib
import json
import shutil
import struct
from pathlib import Path

import numpy as np
import pytest

from mdh_core.errors import MdhInputError
from mdh_core.io.cih_header import read_cih_header
from mdh_core.io.cine_header import P10_TO_LINEAR_12BIT, read_cine_header
from mdh_core.io.video import open_video, unpack_10bit, unpack_12bit
from mdh_core.io.video_info import read_video_header

from shared_data import SHARED_DATA  # noqa: E402
RAW_DIR = SHARED_DATA / "highspeed_raw"
REFERENCE = json.loads((Path(__file__).parent / "data" / "highspeed_raw_reference.json").read_text())
REAL_FILES = sorted(REFERENCE["files"])
#: sha256 of the 1024 P10 linearisation values as little-endian uint16, from pycine 0.3.2's
#: ``linLUT`` (computed 2026-12-18 with ``hashlib.sha256(np.asarray(linLUT).astype("<u2"))``).
P10_LUT_SHA256 = "0bbeacd109d805facf267ddbb943f1f6bf96520ee8069085301fc83436b52993"


def _raw(name):
    p = RAW_DIR / name
    if not p.is_file():
        pytest.skip(f"real camera file {p} absent (set MDH_SHARED_DATA to the shared data folder)")
    return p


def _one_line_error(excinfo, *parts):
    msg = str(excinfo.value)
    assert "\n" not in msg
    for part in parts:
        assert part in msg, (part, msg)


# ------------------------------------------------------------------ real files, stored values


@pytest.mark.parametrize("name", REAL_FILES)
def test_real_frames_match_stored_checksums(name):
    ref = REFERENCE["files"][name]["frames"]
    with open_video(_raw(name)) as r:
        for k, want in ref.items():
            img = r.read(int(k))
            assert list(img.shape) == want["shape"] and img.dtype == np.uint16
            a = np.ascontiguousarray(img).astype("<u2")
            assert int(a.sum(dtype=np.int64)) == want["sum"]
            assert (int(a.min()), int(a.max())) == (want["min"], want["max"])
            assert hashlib.sha256(a.tobytes()).hexdigest() == want["sha256"]


@pytest.mark.parametrize("name", REAL_FILES)
def test_real_headers_match_stored(name):
    got = read_video_header(_raw(name)).to_dict()
    assert Path(got.pop("path")).name == name
    want = dict(REFERENCE["files"][name]["header"])
    want.pop("path")
    assert got == want


def test_p10_table_is_the_phantom_table():
    a = P10_TO_LINEAR_12BIT
    assert a.shape == (1024,) and a.dtype == np.uint16 and not a.flags.writeable
    assert hashlib.sha256(a.astype("<u2").tobytes()).hexdigest() == P10_LUT_SHA256
    assert np.all(np.diff(a.astype(int)) >= 0) and (a[0], a[-1]) == (2, 4095)
    try:
        from pycine.linLUT import linLUT
    except ImportError:
        return
    assert np.array_equal(a, np.asarray(linLUT))


# ------------------------------------------------------------------ against pyMRAW / pycine


@pytest.mark.parametrize("name", ["ball_12bit", "beam"])
def test_cihx_matches_pymraw(name):
    pyMRAW = pytest.importorskip("pyMRAW")
    cihx = _raw(f"{name}.cihx")
    ref = pyMRAW.get_cih(str(cihx))
    h = read_cih_header(cihx)
    assert (h.width, h.height, h.n_frames) == (ref["Image Width"], ref["Image Height"], ref["Total Frame"])
    assert (h.color_bit, h.effective_bit_depth, h.effective_bit_side) == (
        ref["Color Bit"], ref["EffectiveBit Depth"], ref["EffectiveBit Side"])
    assert (h.fps, h.file_format, h.camera_type) == (ref["Record Rate(fps)"], ref["File Format"], ref["Camera Type"])
    assert h.recorded_frames == ref["Original Total Frame"]
    assert h.exposure_us == pytest.approx(1e6 / ref["Shutter Speed(s)"], rel=1e-6)
    ref_frames, _ = pyMRAW.load_video(str(cihx))
    with open_video(cihx) as r:
        for k in (0, h.n_frames - 1, 1):
            assert np.array_equal(r.read(k), np.asarray(ref_frames[k]))


def test_text_cih_matches_pymraw(tmp_path):
    pyMRAW = pytest.importorskip("pyMRAW")
    p = tmp_path / "t.cih"
    p.write_text("\n".join([
        "#Camera Information Header", "Date : 2020/05/04", "Camera Type : FASTCAM SA-X2 type 1080K-M1",
        "Record Rate(fps) : 20000", "Shutter Speed(s) : 1/40000", "Total Frame : 9", "Start Frame : -3",
        "Original Total Frame : 100", "Image Width : 640", "Image Height : 480", "Color Type : Mono",
        "Color Bit : 12", "File Format : MRAW", "EffectiveBit Depth : 12", "EffectiveBit Side : Lower", "", ""]))
    ref = pyMRAW.get_cih(str(p))
    h = read_cih_header(p)
    assert (h.width, h.height, h.n_frames, h.color_bit, h.fps) == (
        ref["Image Width"], ref["Image Height"], ref["Total Frame"], ref["Color Bit"], ref["Record Rate(fps)"])
    assert (h.start_frame, h.recorded_frames, h.camera_type, h.colour_type) == (
        ref["Start Frame"], ref["Original Total Frame"], ref["Camera Type"], ref["Color Type"])
    assert h.exposure_us == pytest.approx(25.0, abs=1e-12)


def test_cine_header_matches_pycine():
    pycine_file = pytest.importorskip("pycine.file")
    path = _raw("chart1.cine")
    ref = pycine_file.read_header(str(path))
    cfh, bih, setup = ref["cinefileheader"], ref["bitmapinfoheader"], ref["setup"]
    h = read_cine_header(path)
    assert (h.compression, h.version, h.first_movie_image, h.total_image_count, h.first_image_no,
            h.image_count) == (cfh.Compression, cfh.Version, cfh.FirstMovieImage, cfh.TotalImageCount,
                               cfh.FirstImageNo, cfh.ImageCount)
    assert (h.trigger_seconds, h.trigger_fractions) == (cfh.TriggerTime.seconds, cfh.TriggerTime.fractions)
    assert (h.width, h.height, h.bottom_up, h.bit_count, h.encoding, h.image_bytes) == (
        bih.biWidth, abs(bih.biHeight), bih.biHeight > 0, bih.biBitCount, bih.biCompression, bih.biSizeImage)
    for name, value in h.setup.items():
        want = getattr(setup, name)
        assert value == (want.decode("latin-1") if isinstance(want, bytes) else want), name
    assert list(h.image_offsets) == list(ref["pImage"])


# ------------------------------------------------------------------ unpacking vs bit by bit


def _unpack_bit_by_bit(data: bytes, bits: int) -> list:
    """Samples of ``bits`` bits, most significant bit first, one bit at a time."""
    out, value, n = [], 0, 0
    for byte in data:
        for i in range(7, -1, -1):
            value = (value << 1) | ((byte >> i) & 1)
            n += 1
            if n == bits:
                out.append(value)
                value, n = 0, 0
    return out


def _pack_bit_by_bit(samples, bits: int) -> bytes:
    """Inverse of _unpack_bit_by_bit."""
    out, byte, n = bytearray(), 0, 0
    for s in samples:
        for i in range(bits - 1, -1, -1):
            byte = (byte << 1) | ((int(s) >> i) & 1)
            n += 1
            if n == 8:
                out.append(byte)
                byte, n = 0, 0
    assert n == 0
    return bytes(out)


@pytest.mark.parametrize("bits, unpack, group_bytes", [(10, unpack_10bit, 5), (12, unpack_12bit, 3)])
def test_unpack_matches_bit_by_bit(bits, unpack, group_bytes):
    rng = np.random.default_rng(bits)
    data = rng.integers(0, 256, size=group_bytes * 997, dtype=np.uint8)
    got = unpack(data)
    assert got.dtype == np.uint16 and got.shape == (997 * 8 * group_bytes // bits,)
    assert got.tolist() == _unpack_bit_by_bit(data.tobytes(), bits)
    samples = rng.integers(0, 2 ** bits, size=4000)
    samples[:2] = (0, 2 ** bits - 1)
    assert unpack(np.frombuffer(_pack_bit_by_bit(samples, bits), np.uint8)).tolist() == samples.tolist()
    with pytest.raises(ValueError, match=f"multiple of {group_bytes} bytes"):
        unpack(data[:-1])


# ------------------------------------------------------------------ bad files


def test_cine_bad_files(tmp_path):
    blob = _raw("chart1.cine").read_bytes()
    off_setup, off_offsets = struct.unpack_from("<II", blob, 28)
    cases = {
        "short.cine": (blob[:30], "truncated CINE header (30 bytes"),
        "nobih.cine": (blob[:60], "image header at byte 44"),
        "nosetup.cine": (blob[:off_setup + 100], f"setup block at byte {off_setup}"),
        "notable.cine": (blob[:off_offsets + 4], "image offset table of 1 images"),
        "magic.cine": (b"XX" + blob[2:], "not a Phantom CINE file"),
        "empty.cine": (b"", "truncated CINE header (0 bytes"),
    }
    for name, (data, message) in cases.items():
        p = tmp_path / name
        p.write_bytes(data)
        with pytest.raises(MdhInputError) as info:
            open_video(p)
        _one_line_error(info, str(p), message)
    cut = tmp_path / "cut.cine"
    cut.write_bytes(blob[:-100])  # frame data cut
    with open_video(cut) as r, pytest.raises(MdhInputError) as info:
        r.read(0)
    _one_line_error(info, str(cut), "frame 0 is truncated")


def test_mraw_bad_headers(tmp_path):
    src = _raw("beam.mraw")
    xml = src.with_suffix(".cihx").read_bytes()
    cases = {
        "notxml": (xml.replace(b"</cih>", b"</ci>"), ".cihx", "no <cih> ... </cih>"),
        "broken": (xml.replace(b"<width>", b"<width", 1), ".cihx", "not valid XML"),
        "nowidth": (xml.replace(b"<width>1024</width>", b""), ".cihx", "lacks the field imageDataInfo/resolution/width"),
        "badrate": (xml.replace(b"<recordRate>50000</recordRate>", b"<recordRate>fast</recordRate>"), ".cihx",
                    "recordInfo/recordRate is 'fast', not a number"),
        "nobits": (b"Image Width : 4\nImage Height : 2\nTotal Frame : 1\nRecord Rate(fps) : 10\n", ".cih",
                   "lacks the field Color Bit"),
        "text": (b"hello\n", ".cih", "not a .cih header"),
    }
    for stem, (data, ext, message) in cases.items():
        assert data != xml
        shutil.copy(src, tmp_path / f"{stem}.mraw")
        (tmp_path / f"{stem}{ext}").write_bytes(data)
        with pytest.raises(MdhInputError) as info:
            open_video(tmp_path / f"{stem}.mraw")
        _one_line_error(info, f"{stem}{ext}", message)


def test_mraw_truncated_frame_data(tmp_path):
    src = _raw("beam.mraw")
    shutil.copy(src.with_suffix(".cihx"), tmp_path / "b.cihx")
    frame_bytes = 1024 * 80 * 12 // 8
    (tmp_path / "b.mraw").write_bytes(src.read_bytes()[:3 * frame_bytes - 1])
    with open_video(tmp_path / "b.mraw") as r:
        assert r.read(1).shape == (80, 1024)
        with pytest.raises(MdhInputError) as info:
            r.read(2)
    _one_line_error(info, "b.mraw", "frame 2 is truncated")
