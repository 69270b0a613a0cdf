"""Tests of ``mdh info`` / ``mdh frames`` (mdh_core.io.video_info, mdh_core.show.frames):
headers against independent parses of the real camera files (xml.etree for the Photron .cihx,
struct per the public Phantom CINE layout) and against files written here (image folders, an
MP4 written with OpenCV, a text .cih); PNG frames against the raw frames (sizes, pixel order)."""

import datetime as dt
import json
import os
import struct
import xml.etree.ElementTree as ET
from pathlib import Path

import cv2
import numpy as np
import pytest

from mdh_core.cli.main import main
from mdh_core.errors import MdhInputError
from mdh_core.io.video import open_video
from mdh_core.io.video_info import VideoHeader, read_video_header
from mdh_core.show.frames import parse_frame_list, stretch_to_uint8, write_frames

from shared_data import SHARED_DATA  # noqa: E402
RAW_DIR = SHARED_DATA / "highspeed_raw"
#: The keys of ``mdh info --json``, in order (documented in docs/video.md).
JSON_KEYS = ["path", "format", "width_px", "height_px", "bit_depth", "dtype", "colour", "bayer_pattern",
             "n_frames", "fps", "duration_ms", "exposure_us", "first_image_no", "trigger_time_utc",
             "camera_model", "camera_serial", "extra"]


def _raw(name):
    p = RAW_DIR / name
    if not p.is_file():
        pytest.skip(f"real camera file {p} absent (set MDH_SHARED_DATA to the shared data folder)")
    return p


def _write_seq(folder, frames, fmt="img_{:03d}.png"):
    folder.mkdir(parents=True, exist_ok=True)
    for k, img in enumerate(frames):
        bgr = img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
        assert cv2.imwrite(str(folder / fmt.format(k)), bgr)
    return folder


def _run(capsys, *argv):
    rc = main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


# --------------------------------------------------------------------------- headers


def _cihx_xml(path):
    data = path.read_bytes()
    start = data.index(b"<?xml")
    end = data.index(b"</cih>") + len(b"</cih>")
    return ET.fromstring(data[start:end])


@pytest.mark.parametrize("name", ["ball_12bit", "beam"])
def test_mraw_header_matches_cihx_xml(name):
    root = _cihx_xml(_raw(f"{name}.cihx"))
    h = read_video_header(_raw(f"{name}.mraw"))
    assert isinstance(h, VideoHeader) and h.format == "photron_mraw"
    assert (h.width_px, h.height_px) == (int(root.findtext("imageDataInfo/resolution/width")),
                                         int(root.findtext("imageDataInfo/resolution/height")))
    assert h.n_frames == int(root.findtext("frameInfo/totalFrame"))
    assert h.fps == float(root.findtext("recordInfo/recordRate"))
    assert h.bit_depth == int(root.findtext("imageDataInfo/effectiveBit/depth")) == 12
    assert h.first_image_no == int(root.findtext("frameInfo/startFrame"))
    assert h.camera_model == root.findtext("deviceInfo/deviceName")
    # exposure: the ns field, and 1/shutterSpeed s agree to 1 ns
    exposure_us = int(root.findtext("recordInfo/shutterSpeedNsec")) / 1000
    assert h.exposure_us == pytest.approx(exposure_us, abs=1e-9)
    assert h.exposure_us == pytest.approx(1e6 / int(root.findtext("recordInfo/shutterSpeed")), abs=1e-3)
    assert h.duration_ms == pytest.approx(h.n_frames * 1000 / h.fps, rel=1e-12)
    assert h.colour == "mono" and h.camera_serial is None  # these headers have no serial number


def test_mraw_known_values():
    """The values a person reads off the README and the cihx (ball: 384x384, 15 frames, 30 kfps)."""
    h = read_video_header(_raw("ball_12bit.mraw"))
    assert (h.width_px, h.height_px, h.n_frames, h.fps, h.exposure_us, h.first_image_no) == (
        384, 384, 15, 30000.0, 20.0, 52)
    h = read_video_header(_raw("beam.cihx"))  # the header path opens the pair as well
    assert (h.width_px, h.height_px, h.n_frames, h.fps, h.exposure_us, h.dtype) == (
        1024, 80, 4, 50000.0, 5.0, "uint16")


def _cine_struct(blob):
    """Fields of the public CINE layout: CINEFILEHEADER (44 bytes), BITMAPINFOHEADER, SETUP."""
    (typ, _hs, compression, _ver, first_movie, total, first_no, count, off_ih, off_setup, _off_io,
     frac, secs) = struct.unpack_from("<2sHHHiIiIIIIII", blob, 0)
    _bisize, width, height, _planes, bitcount = struct.unpack_from("<IiiHH", blob, off_ih)
    s = off_setup  # packed SETUP: offsets of the public Phantom SDK structure
    return {
        "type": typ, "compression": compression, "first_no": first_no, "count": count, "total": total,
        "first_movie": first_movie, "trigger": (secs, frac), "width": width, "height": abs(height),
        "bitcount": bitcount,
        "serial": struct.unpack_from("<I", blob, s + 743)[0],
        "frame_rate": struct.unpack_from("<I", blob, s + 768)[0],
        "camera_version": struct.unpack_from("<I", blob, s + 792)[0],
        "cfa": struct.unpack_from("<I", blob, s + 808)[0],
        "shutter_ns": struct.unpack_from("<I", blob, s + 1568)[0],
        "black": struct.unpack_from("<i", blob, s + 5732)[0],
        "white": struct.unpack_from("<i", blob, s + 5736)[0],
    }


def test_cine_header_matches_struct_parse():
    path = _raw("chart1.cine")
    ref = _cine_struct(path.read_bytes())
    assert ref["type"] == b"CI"
    h = read_video_header(path)
    assert h.format == "phantom_cine"
    assert (h.width_px, h.height_px, h.n_frames) == (ref["width"], ref["height"], ref["count"]) == (2048, 1080, 1)
    assert h.fps == ref["frame_rate"] == 25
    assert h.exposure_us == pytest.approx(ref["shutter_ns"] / 1000, abs=1e-9)
    assert h.first_image_no == ref["first_no"]
    assert h.camera_serial == str(ref["serial"])
    assert h.camera_model.endswith(f"version {ref['camera_version']})")
    assert h.extra["black_level"] == ref["black"] and h.extra["white_level"] == ref["white"]
    assert h.extra["total_image_count"] == ref["total"] and h.extra["first_movie_image_no"] == ref["first_movie"]
    assert ref["compression"] == 2 and ref["cfa"] & 0xFF == 3
    assert (h.colour, h.bayer_pattern, h.bit_depth) == ("cfa", "GBRG", 12)
    secs, frac = ref["trigger"]
    expect = dt.datetime(1970, 1, 1, tzinfo=dt.timezone.utc) + dt.timedelta(seconds=secs + frac / 2**32)
    got = dt.datetime.fromisoformat(h.trigger_time_utc.replace("Z", "+00:00"))
    assert abs((got - expect).total_seconds()) <= 1e-6  # 1 us: the ISO string's resolution


def test_text_cih_header(tmp_path):
    w, h, n = 8, 4, 3
    (tmp_path / "t.mraw").write_bytes(bytes(w * h * n))
    (tmp_path / "t.cih").write_text("\n".join([
        "#Camera Information Header", "Date : 2020/05/04", "Time : 10:11:12",
        "Camera Type : FASTCAM SA5 model 775K-M3", "Record Rate(fps) : 2000", "Shutter Speed(s) : 1/4000",
        "Total Frame : 3", "Start Frame : -10", "Original Total Frame : 100", "Image Width : 8",
        "Image Height : 4", "Color Type : Mono", "Color Bit : 8", "File Format : MRAW",
        "EffectiveBit Depth : 8", "EffectiveBit Side : Lower", ""]))
    got = read_video_header(tmp_path / "t.mraw")
    assert (got.width_px, got.height_px, got.n_frames, got.fps, got.bit_depth) == (w, h, n, 2000.0, 8)
    assert got.exposure_us == pytest.approx(250.0, abs=1e-9)  # 1/4000 s
    assert got.first_image_no == -10 and got.camera_model == "FASTCAM SA5 model 775K-M3"
    assert got.extra["recorded_frames"] == 100 and got.extra["saved"] == "2020/05/04 10:11:12"


@pytest.mark.parametrize("dtype, channels", [(np.uint16, 1), (np.uint8, 3)])
def test_image_folder_header(tmp_path, dtype, channels):
    rng = np.random.default_rng(1)
    shape = (30, 40) if channels == 1 else (30, 40, 3)
    frames = [rng.integers(0, np.iinfo(dtype).max, size=shape, dtype=dtype) for _ in range(5)]
    folder = _write_seq(tmp_path / "seq", frames)
    h = read_video_header(folder)
    assert (h.format, h.width_px, h.height_px, h.n_frames) == ("image_folder", 40, 30, 5)
    assert h.bit_depth == 8 * np.dtype(dtype).itemsize and h.dtype == np.dtype(dtype).name
    assert h.colour == ("mono" if channels == 1 else "rgb")
    assert (h.fps, h.duration_ms, h.exposure_us, h.first_image_no, h.camera_model) == (None,) * 5
    assert h.extra["first_file"] == "img_000.png" and h.extra["last_number"] == 4


def test_mp4_written_with_opencv(tmp_path):
    path = tmp_path / "clip.mp4"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 25.0, (64, 48))
    assert writer.isOpened()
    for k in range(12):
        writer.write(np.full((48, 64, 3), 20 * k, np.uint8))
    writer.release()
    h = read_video_header(path)
    assert (h.format, h.width_px, h.height_px, h.n_frames, h.fps) == ("opencv_video", 64, 48, 12, 25.0)
    assert (h.bit_depth, h.colour, h.duration_ms) == (8, "rgb", pytest.approx(480.0, abs=1e-9))
    assert h.extra["fourcc"].lower() in ("mp4v", "fmp4")  # FFmpeg names MPEG-4 part 2 FMP4


def test_info_cli_json_and_text(capsys):
    path = _raw("ball_12bit.mraw")
    rc, out, err = _run(capsys, "info", str(path), "--json")
    assert rc == 0 and err == ""
    doc = json.loads(out)
    assert list(doc) == JSON_KEYS
    assert (doc["fps"], doc["exposure_us"], doc["camera_serial"], doc["trigger_time_utc"]) == (30000.0, 20.0, None, None)
    rc, out, _ = _run(capsys, "info", str(path))
    assert rc == 0 and "384 x 384 px, 12 bit" in out and "30000 fps" in out and "+52" in out


def test_info_cli_missing_and_unknown(capsys, tmp_path):
    rc, out, err = _run(capsys, "info", str(tmp_path / "nope.cine"))
    assert rc == 2 and out == "" and err.startswith("mdh: error: ") and err.count("\n") == 1 and "nope.cine" in err
    (tmp_path / "x.txt").write_text("hello")
    rc, _, err = _run(capsys, "info", str(tmp_path / "x.txt"))
    assert rc == 2 and "unknown video type" in err


# --------------------------------------------------------------------------- frame lists


def test_parse_frame_list():
    assert parse_frame_list("0,100,200", 201) == [0, 100, 200]
    assert parse_frame_list("0-100:10", 101) == list(range(0, 101, 10))
    assert parse_frame_list(" 5 , 1-3, 5, 2", 6) == [5, 1, 2, 3]
    assert parse_frame_list("7-7", 8) == [7]


@pytest.mark.parametrize("text, message", [
    ("", "empty frame list"), ("a", "'a' is not a frame number"), ("-1", "'-1' is not a frame number"),
    ("1,,2", "'' is not a frame number"), ("5-2", "empty range"), ("0-10:0", "empty range"),
    ("0-10", "frame 10 is past the end"), ("3,99", "frame 99 is past the end")])
def test_parse_frame_list_errors(text, message):
    with pytest.raises(MdhInputError, match=message) as info:
        parse_frame_list(text, 10)
    assert "\n" not in str(info.value) and str(info.value).startswith("--frames: ")


# --------------------------------------------------------------------------- PNG frames


def _assert_same_order(raw, png):
    """Sorting the pixels by their raw value leaves the PNG values non-decreasing (monotone map)."""
    order = np.argsort(raw.reshape(-1), kind="stable")
    assert np.all(np.diff(png.reshape(-1)[order].astype(int)) >= 0)


def test_frames_mraw_sizes_and_pixel_order(tmp_path):
    path = _raw("ball_12bit.mraw")
    res = write_frames(path, "0-14:7", tmp_path / "out")
    assert res.frames == (0, 7, 14)
    assert [p.name for p in res.paths] == ["ball_12bit_0.png", "ball_12bit_7.png", "ball_12bit_14.png"]
    with open_video(path) as r:
        for k, p in zip(res.frames, res.paths):
            png = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
            raw = r.read(k)
            assert png.dtype == np.uint8 and png.shape == raw.shape == (384, 384)
            _assert_same_order(raw, png)
            assert png.min() == 0 and png.max() == 255  # stretched, not divided by 16
            # at most the percentile tails are clipped (0.5 % each side, plus ties at the cut values)
            lo, hi = np.percentile(raw, (0.5, 99.5))
            assert np.mean((raw > lo) & (raw < hi) & ((png == 0) | (png == 255))) < 0.01
    assert sorted(os.listdir(tmp_path / "out")) == sorted(p.name for p in res.paths)  # no temporary files


def test_frames_cine_bayer_to_rgb(tmp_path):
    path = _raw("chart1.cine")
    res = write_frames(path, [0], tmp_path)
    png = cv2.cvtColor(cv2.imread(str(res.paths[0]), cv2.IMREAD_UNCHANGED), cv2.COLOR_BGR2RGB)
    with open_video(path) as r:
        raw = r.read(0)
    assert png.shape == (1080, 2048, 3) and png.dtype == np.uint8
    # independent demosaic: OpenCV's name for a GBRG mosaic (top-left G B / R G) is BayerGR
    rgb = cv2.cvtColor(raw, cv2.COLOR_BayerGR2RGB)
    for c in range(3):
        _assert_same_order(rgb[:, :, c], png[:, :, c])


def test_stretch_keeps_8bit_and_order():
    rng = np.random.default_rng(4)
    img8 = rng.integers(0, 256, size=(20, 30), dtype=np.uint8)
    assert np.array_equal(stretch_to_uint8(img8), img8)
    img16 = rng.integers(1000, 1101, size=(20, 30), dtype=np.uint16)  # a narrow 16-bit range
    img16[0, :2] = (1000, 1100)
    out = stretch_to_uint8(img16, low_pct=0, high_pct=100)
    _assert_same_order(img16, out)
    # with 0/100 % the map is (x - min) * 255 / (max - min), rounded: 1 count apart at most
    # (float32 against float64 arithmetic at the .5 ties)
    expect = np.rint((img16 - 1000.0) * 255 / 100.0)
    assert np.abs(out - expect).max() <= 1 and (out.min(), out.max()) == (0, 255)
    flat = np.full((4, 4), 3000, np.uint16)
    assert stretch_to_uint8(flat).max() == 0  # a uniform frame gives no division by zero


def _count_white_tiles(sheet, min_area):
    mask = np.all(sheet == 255, axis=2).astype(np.uint8)
    _, _, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=4)
    return int(np.sum(stats[1:, cv2.CC_STAT_AREA] >= min_area))


@pytest.mark.parametrize("frames, n_tiles", [("0-6", 7), ("0-6:3", 3), ("4", 1)])
def test_contact_sheet_tiles(tmp_path, capsys, frames, n_tiles):
    folder = _write_seq(tmp_path / "white", [np.full((40, 50), 255, np.uint8)] * 7)
    rc, out, err = _run(capsys, "frames", str(folder), "--frames", frames, "--out", str(tmp_path / "o"),
                        "--contact-sheet")
    assert rc == 0 and "contact.png" in out
    sheet = cv2.imread(str(tmp_path / "o" / "contact.png"), cv2.IMREAD_COLOR)
    assert _count_white_tiles(sheet, min_area=0.9 * 40 * 50) == n_tiles
    pngs = sorted(p.name for p in (tmp_path / "o").glob("white_*.png"))
    assert len(pngs) == n_tiles


def test_frames_errors_write_nothing(tmp_path, capsys):
    rng = np.random.default_rng(3)
    folder = _write_seq(tmp_path / "seq", [rng.integers(0, 65535, (20, 30), dtype=np.uint16) for _ in range(4)])
    out_dir = tmp_path / "o"
    for frames, message in [("0,4", "frame 4 is past the end"), ("0-x", "not a frame number")]:
        rc, out, err = _run(capsys, "frames", str(folder), "--frames", frames, "--out", str(out_dir))
        assert rc == 2 and out == "" and err.count("\n") == 1 and message in err and "--frames" in err
        assert not out_dir.exists() or not any(out_dir.iterdir())
    rc, _, err = _run(capsys, "frames", str(tmp_path / "missing.mraw"), "--frames", "0", "--out", str(out_dir))
    assert rc == 2 and "missing.mraw" in err and "not found" in err
    # a frame that fails to decode half way: the PNGs already written are removed again
    good = (folder / "img_002.png").read_bytes()
    (folder / "img_002.png").write_bytes(good[: len(good) // 2])
    with pytest.raises(MdhInputError, match=r"img_002\.png: frame 2 cannot be decoded"):
        write_frames(folder, "0-3", out_dir)
    assert not any(out_dir.iterdir())


def test_info_into_a_closed_pipe_is_not_an_error():
    """``mdh info X | head -1``: the reader leaves early; mdh stops quietly (no internal error)."""
    import subprocess
    import sys

    cine = RAW_DIR / "chart1.cine"
    if not cine.exists():
        pytest.skip("needs ../shared/data/highspeed_raw/chart1.cine")
    cmd = f"{sys.executable} -m mdh_core.cli info {cine} | true"   # the reader is gone before mdh writes
    r = subprocess.run(["bash", "-o", "pipefail", "-c", cmd], capture_output=True, text=True,
                       cwd=Path(__file__).resolve().parents[1])
    assert "internal error" not in r.stderr and "Traceback" not in r.stderr, r.stderr
