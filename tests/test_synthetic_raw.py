"""``mdh synth`` with RAW output (issue 20): a Blender render written as a Phantom ``.cine`` and a
Photron ``.mraw`` + ``.cihx``, read back by mdh's readers, its headers, time line and a run on it.

One Blender run (module-scoped fixture): 2 cameras 192 x 144, 4 scenario frames, Cycles 4 spp,
12 bit with a black level; ``cam_a`` a CINE, ``cam_b`` an MRAW that started recording one frame
later (``video_start_frame = 1``), the trigger at scenario frame 1. References, independent of
the RAW writers: the PNG frames the same render writes (``keep_frames``, the PNG path's code),
decoded by OpenCV; the scenario's numbers for the header fields and the time line.
"""

import json
import os
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np
import pytest

os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="mdh_test_blender_"))
bpy = pytest.importorskip("bpy")

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mdh_core.cli import main  # noqa: E402
from mdh_core.io.case import load_case  # noqa: E402
from mdh_core.io.tables import read_poses, read_tracks  # noqa: E402
from mdh_core.io.video import open_video  # noqa: E402
from mdh_core.io.video_info import read_video_header  # noqa: E402
from synthetic import synth_command  # noqa: E402

pytestmark = [pytest.mark.blender, pytest.mark.slow]

FPS = 1000.0
N_FRAMES = 4
TINY_RAW = f"""
name = "tiny_raw"
seed = 12
n_frames = {N_FRAMES}
fps = {FPS}
trigger_frame = 1
[render]
samples = 4
bit_depth = 12
format = "cine"
exposure_us = 250.0
black_level_dn = 64.0
photon_e_per_dn = 3.0
read_noise_dn = 2.0
[lighting]
target_specular = 0.1
[layout]
angle_deg = 30.0
distance_mm = 1300.0
[camera_defaults]
image_size = [192, 144]
focal_px = 300.0
dist = [-0.15, 0.04, 0.0, 0.0, 0.0]
[cameras.cam_a]
[cameras.cam_b]
format = "mraw"
video_start_frame = 1
[car.targets]
n = 12
diameter_mm = 45.0
[bodies.head]
trajectory = "lunge"
lunge_scale = 0.1
[bodies.head.targets]
n = 5
diameter_mm = 34.0
[objects.steering_wheel]
"""
#: Trigger-relative image number of each camera's frame 0: video_start_frame - trigger_frame.
FIRST_IMAGE_NO = {"cam_a": -1, "cam_b": 0}
#: Tracked vs true centres, 95th percentile per camera and owner (px): 4 spp, 12-bit noise.
TRACK_P95_PX = 0.5


@pytest.fixture(scope="module")
def raw_case(tmp_path_factory):
    d = tmp_path_factory.mktemp("synth_raw")
    (d / "tiny_raw.toml").write_text(TINY_RAW)
    return synth_command(d / "tiny_raw.toml", d / "case", keep_frames=True)


def test_raw_files_hold_the_png_values(raw_case):
    video = raw_case.parent / "video"
    assert sorted(p.name for p in video.iterdir() if p.is_file()) == ["cam_a.cine", "cam_b.cihx", "cam_b.mraw"]
    for cam, start in (("cam_a", 0), ("cam_b", 1)):
        pngs = sorted((video / cam).glob("frame_*.png"))
        assert len(pngs) == N_FRAMES - start
        with open_video(video / f"{cam}{'.cine' if cam == 'cam_a' else '.mraw'}") as rd:
            assert len(rd) == N_FRAMES - start
            for k, p in enumerate(pngs):
                want = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
                got = rd.read(k)
                assert want.dtype == np.uint16 and want.max() <= 4095 and want.min() >= 0
                assert got.shape == want.shape == (144, 192)
                np.testing.assert_array_equal(got.astype(np.int64), want.astype(np.int64))
        # the black level is in the data: the darkest pixels sit near 64 DN, not at 0
        assert 40 <= np.percentile(want, 0.5) <= 90


def test_raw_headers(raw_case):
    video = raw_case.parent / "video"
    a = read_video_header(video / "cam_a.cine")
    b = read_video_header(video / "cam_b.mraw")
    for h, cam in ((a, "cam_a"), (b, "cam_b")):
        assert h.fps == FPS and h.bit_depth == 12 and (h.width_px, h.height_px) == (192, 144)
        assert h.first_image_no == FIRST_IMAGE_NO[cam]
        assert abs(h.exposure_us - 250.0) < 1e-6
    assert (a.n_frames, b.n_frames) == (4, 3)
    assert a.format == "phantom_cine" and b.format == "photron_mraw"
    assert a.extra["black_level"] == 64


def test_case_time_line_from_the_headers(raw_case):
    text = raw_case.read_text()
    assert 'video = "video/cam_a.cine"' in text and 'video = "video/cam_b.mraw"' in text
    case = load_case(raw_case, need_videos=True, need_meshes=True)
    assert case.first_frame_time_ms == -1.0                # frame 0 of cam_a is image -1: 1 ms before the trigger
    assert case.cameras["cam_a"].time_offset_ms == 0.0
    assert case.cameras["cam_b"].time_offset_ms == 1.0     # started one frame (1 ms) later
    assert case.cameras["cam_b"].frame_shift == 1
    poses = read_poses(raw_case.parent / "truth" / "poses.csv")["head"]
    np.testing.assert_allclose(poses.time_ms, -1.0 + np.arange(N_FRAMES) * 1000.0 / FPS)
    truth = read_tracks(raw_case.parent / "truth" / "tracks.csv")
    assert truth.frame[truth.camera == "cam_b"].max() <= N_FRAMES - 2   # video frames of cam_b: 0..2
    assert truth.frame[truth.camera == "cam_a"].max() == N_FRAMES - 1


def test_track_and_validate_on_the_raw_case(raw_case, tmp_path):
    """``mdh track`` reads both RAW files; ``mdh validate`` matches its rows to the truth in each
    camera's own video frames. A slip of one frame in cam_b (which started a frame later) would
    put its head rows ~3 px (the head's image motion per frame here) off; car targets would still fit."""
    out = tmp_path / "res"
    assert main(["track", str(raw_case), "--out", str(out)]) == 0
    assert main(["validate", str(raw_case.parent), "--results", str(out)]) == 0
    rep = json.loads((out / "validation.json").read_text())["tracking"]
    for cam in ("cam_a", "cam_b"):
        for owner in ("car", "head"):
            s = rep[f"{cam}/{owner}"]
            assert s["n"] >= 3, (cam, owner, s)
            assert s["p95"] < TRACK_P95_PX, (cam, owner, s)
