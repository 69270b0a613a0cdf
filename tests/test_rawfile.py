"""Tests of synthetic.rawfile: Phantom .cine and Photron .mraw + .cihx writers (issue 21).

References, independent of the writers:

* mdh's readers (mdh_core.io.video, cine_header, cih_header) and ``mdh info --json`` for the
  round trip, pixel-exact;
* the real camera files in the shared data (tests/shared_data.py): their header layout, field
  by field, and the bytes of a real 12-bit MRAW frame, which pack_12bit must reproduce from the
  decoded samples;
* a bit-by-bit pure-Python 12-bit packer.
"""

import datetime as dt
import json
import struct
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from mdh_core.cli import main
from mdh_core.errors import MdhInputError
from mdh_core.io.cine_header import read_cine_header
from mdh_core.io.video import open_video
from mdh_core.io.video_info import read_video_header
from synthetic import rawfile
from synthetic.fastcase import SynthSpec, make_case

from shared_data import RAW_DIR

W, H, N = 10, 6, 4
TRIGGER = dt.datetime(2026, 1, 2, 3, 4, 5, 678901, tzinfo=dt.timezone.utc)


def _frames(bits, seed=0):
    rng = np.random.default_rng(seed)
    if bits == 8:
        return [rng.integers(0, 256, (H, W)).astype(np.uint8) for _ in range(N)]
    f = [rng.integers(0, 4096, (H, W)).astype(np.uint16) for _ in range(N)]
    f[0][0, :2] = (0, 4095)      # the extremes
    return f


def _write(kind, path, frames, bits, **kw):
    args = dict(width=W, height=H, n_frames=len(frames), fps=2000.0, bit_depth=bits, first_image_no=-7,
                exposure_us=125.0, **kw)
    if kind == "cine":
        return rawfile.write_cine(path, iter(frames), trigger_time_utc=TRIGGER, serial=4242, **args)
    return rawfile.write_mraw(path, iter(frames), serial=4242, **args)[0]


def _real(name):
    p = RAW_DIR / name
    if not p.is_file():
        pytest.skip(f"real camera file {p} absent (set MDH_SHARED_DATA to the shared data folder)")
    return p


def test_pack_12bit_bit_by_bit():
    rng = np.random.default_rng(1)
    s = rng.integers(0, 4096, 64)
    bits = "".join(f"{int(v):012b}" for v in s)        # big-endian bit stream, 12 bits per sample
    want = bytes(int(bits[i:i + 8], 2) for i in range(0, len(bits), 8))
    assert rawfile.pack_12bit(s).tobytes() == want
    with pytest.raises(ValueError):
        rawfile.pack_12bit(np.array([1, 4096]))


def test_pack_12bit_reproduces_a_real_mraw_frame():
    """A real Photron 12-bit frame, decoded by mdh's reader and re-packed, gives the file's bytes."""
    p = _real("ball_12bit.mraw")
    with open_video(p) as r:
        img = r.read(3)
        frame_bytes = r._frame_bytes
    raw = p.read_bytes()[3 * frame_bytes:4 * frame_bytes]
    assert rawfile.pack_12bit(img).tobytes() == raw


@pytest.mark.parametrize("kind", ["cine", "mraw"])
@pytest.mark.parametrize("bits", [12, 8])
def test_round_trip_pixel_exact(tmp_path, kind, bits):
    frames = _frames(bits)
    path = _write(kind, tmp_path / f"a.{kind}", frames, bits)
    with open_video(path) as r:
        assert (r.n_frames, r.image_size, r.bit_depth) == (N, (W, H), bits)
        assert r.dtype == (np.uint8 if bits == 8 else np.uint16)
        for k in (2, 0, 3, 1):                       # random access
            np.testing.assert_array_equal(r.read(k), frames[k])
            np.testing.assert_array_equal(r.read_gray(k), frames[k])


@pytest.mark.parametrize("kind", ["cine", "mraw"])
def test_header_is_what_mdh_info_reports(tmp_path, kind, capsys):
    path = _write(kind, tmp_path / f"a.{kind}", _frames(12), 12)
    assert main(["info", str(path), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["format"] == {"cine": "phantom_cine", "mraw": "photron_mraw"}[kind]
    assert (info["width_px"], info["height_px"], info["n_frames"], info["bit_depth"]) == (W, H, N, 12)
    assert info["fps"] == 2000.0 and info["duration_ms"] == pytest.approx(2.0)
    assert info["first_image_no"] == -7
    assert info["exposure_us"] == pytest.approx(125.0, abs=1e-9)
    assert info["colour"] == "mono" and info["camera_serial"] == "4242"
    if kind == "cine":
        assert info["trigger_time_utc"] == "2026-01-02T03:04:05.678901Z"
        assert info["extra"]["image_encoding"] == "packed 12 bit"
        assert (info["extra"]["black_level"], info["extra"]["white_level"]) == (0, 4095)
    assert main(["info", str(path)]) == 0
    assert "frame 0 is image -7 relative to the trigger image 0 (-3.5 ms)" in capsys.readouterr().out


def test_cine_layout_matches_a_real_phantom_file(tmp_path):
    """The fixed-layout fields of our CINE header against chart1.cine (written by a Phantom camera)."""
    real = _real("chart1.cine")
    ours = _write("cine", tmp_path / "a.cine", _frames(12), 12)

    def fields(p):
        b = p.read_bytes()
        cfh = struct.unpack_from("<2sHHHiIiIIIIII", b)
        bih = struct.unpack_from("<IiiHHII", b, cfh[8])
        hdr = read_cine_header(p)
        off = int(hdr.image_offsets[0])
        ann = struct.unpack_from("<I", b, off)[0]
        image_size = struct.unpack_from("<I", b, off + ann - 4)[0]
        return dict(magic=cfh[0], header_size=cfh[1], version=cfh[3], off_image_header=cfh[8], off_setup=cfh[9],
                    setup_span=cfh[10] - cfh[9], bi_size=bih[0], height_positive=bih[2] > 0, planes=bih[3],
                    bit_count=bih[4], annotation_size_ok=ann >= 8, image_size_is_bi_size=image_size == bih[6],
                    first_image_after_table=off >= cfh[10] + 8 * cfh[7],
                    total_ge_count=cfh[5] >= cfh[7], first_no_ge_first_movie=cfh[6] >= cfh[4])
    assert fields(ours) == fields(real)
    h_real, h_ours = read_cine_header(real), read_cine_header(ours)
    assert h_ours.setup["Length"] >= h_real.setup["Length"] - 64      # a full-length SETUP block
    # PostTrigger = images from the trigger (image 0) on, as in chart1 (images -175..0, PostTrigger 1)
    assert h_real.setup["PostTrigger"] == h_real.first_movie_image + h_real.total_image_count
    assert h_ours.setup["PostTrigger"] == max(0, h_ours.first_movie_image + h_ours.total_image_count)


def test_cihx_has_every_field_of_a_real_header_that_mdh_reads(tmp_path):
    real = _real("ball_12bit.cihx")
    ours = _write("mraw", tmp_path / "a.mraw", _frames(12), 12).with_suffix(".cihx")

    def tree(p):
        d = p.read_bytes()
        return ET.fromstring(d[d.find(b"<?xml"):d.find(b"</cih>") + 6])

    t_real, t_ours = tree(real), tree(ours)
    for path in ("fileInfo/date", "fileInfo/time", "imageFileInfo/fileFormat", "imageDataInfo/resolution/width",
                 "imageDataInfo/resolution/height", "imageDataInfo/colorInfo/type", "imageDataInfo/colorInfo/bit",
                 "imageDataInfo/effectiveBit/depth", "imageDataInfo/effectiveBit/side", "frameInfo/recordedFrame",
                 "frameInfo/totalFrame", "frameInfo/startFrame", "frameInfo/skipFrame", "recordInfo/recordRate",
                 "recordInfo/shutterSpeed", "recordInfo/shutterSpeedNsec", "deviceInfo/firmware",
                 "deviceInfo/deviceName"):
        a, b = t_real.find(path), t_ours.find(path)
        assert a is not None and b is not None, path
        assert a.text.strip().lstrip("-").replace(".", "").isdigit() == b.text.strip().lstrip("-").replace(
            ".", "").isdigit(), path
    assert t_ours.find("imageFileInfo/fileFormat").text == t_real.find("imageFileInfo/fileFormat").text == "Mraw"
    # the .mraw is the frames and nothing else, as the real one (15 frames of 384 x 384 x 12 bit)
    assert _real("ball_12bit.mraw").stat().st_size == 15 * 384 * 384 * 12 // 8
    assert (tmp_path / "a.mraw").stat().st_size == N * W * H * 12 // 8


@pytest.mark.parametrize("kind", ["cine", "mraw"])
def test_bad_input_leaves_no_file(tmp_path, kind):
    frames = _frames(12)
    path = tmp_path / f"a.{kind}"
    cases = [
        (frames[:2], dict(n_frames=N), "2 frames given"),
        ([f.astype(np.uint16) * 2 for f in frames], {}, "values 0..4095"),
        ([frames[0][:, :4]] + frames[1:], {}, "frame 0 is (6, 4)"),
        (frames, dict(bit_depth=10), "bit_depth 10"),
        (frames, dict(fps=999.5), "fps 999.5"),
    ]
    write = rawfile.write_cine if kind == "cine" else rawfile.write_mraw
    for given, kw, part in cases:
        args = dict(width=W, height=H, n_frames=len(given), fps=1000.0, bit_depth=12) | kw
        with pytest.raises(MdhInputError) as exc:
            write(path, iter(given), **args)
        assert part in str(exc.value) and str(path) in str(exc.value) and "\n" not in str(exc.value)
        assert sorted(p.name for p in tmp_path.iterdir()) == []


@pytest.mark.parametrize("fmt", ["cine", "mraw"])
def test_fastcase_raw_video_equals_png_frames(tmp_path, fmt):
    """SynthSpec(video_format=...) writes the same pixels as the PNG path, and a case mdh loads."""
    kw = dict(video=True, n_frames=3, image_size=(320, 256), focal_px=500.0, bit_depth=16)
    png = make_case(SynthSpec(**kw), tmp_path / "png", truth_distances=False).parent
    raw_case = make_case(SynthSpec(video_format=fmt, **kw), tmp_path / fmt, truth_distances=False)
    assert f'video = "video/cam_1.{fmt}"' in raw_case.read_text()
    for cam in ("cam_0", "cam_1"):
        hdr = read_video_header(raw_case.parent / "video" / f"{cam}.{fmt}")
        assert (hdr.fps, hdr.first_image_no, hdr.bit_depth) == (1000.0, 0, 12)
        with open_video(png / "video" / cam) as a, open_video(raw_case.parent / "video" / f"{cam}.{fmt}") as b:
            for k in range(3):
                np.testing.assert_array_equal(a.read(k), b.read(k))
    from mdh_core.io.case import load_case
    case = load_case(raw_case, need_videos=True)
    assert {c.time_offset_ms for c in case.cameras.values()} == {0.0}


def test_synthspec_refuses_unknown_format():
    with pytest.raises(MdhInputError) as exc:
        SynthSpec(video=True, video_format="avi")
    assert "video_format" in str(exc.value)
