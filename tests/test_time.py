"""The case time line: per-camera ``time_offset_ms``, header frame rates and trigger positions.

References: the synthetic case's truth poses (``synthetic.fastcase``), the solve of the same
observations without any offset, and the headers of the real CINE/MRAW files in
``/work/shared/data/highspeed_raw`` (chart1.cine: 25 fps, frame 0 is image -123; ball_12bit.mraw:
30 000 fps, start frame 52), read independently with ``struct`` where a header is patched.
"""

import shutil
import struct
import tomllib
import warnings

import numpy as np
import pytest
import trimesh

from mdh_core.cli.main import main
from mdh_core.errors import MdhInputError
from mdh_core.geometry.camera import Camera, save_camera_json
from mdh_core.io.case import load_case
from mdh_core.io.tables import (
    PointSet,
    Tracks,
    read_poses,
    read_tracks,
    write_points,
    write_tracks,
)
from mdh_core.io.timing import FRAME_SHIFT_TOL_FRAMES, tracks_in_case_frames
from mdh_core.pipeline.metrics import surface_error_mm
from mdh_core.solve.solver import solve_case
from synthetic.fastcase import SynthSpec, make_case

from shared_data import RAW_DIR as RAW  # noqa: E402
CINE = RAW / "chart1.cine"
MRAW = RAW / "ball_12bit.mraw"
#: Offset of the shifted camera in the synthetic case, frames (at 1000 fps: ms).
SHIFT_FRAMES = 5
#: Surface error p95 of the head with two cameras, mm (0.08 px noise at 1.8 m; test_solve_cli's bound).
SURFACE_P95_TOL_MM = 2.0
#: The offset solve reproduces the solve of the same observations numbered by case frame, mm.
SAME_SOLVE_TOL_MM = 1e-6
#: Byte offset of ``FirstImageNo`` (int32) in the CINEFILEHEADER (Phantom file format).
CINE_FIRST_IMAGE_NO_AT = 16

needs_raw = pytest.mark.skipif(not (CINE.is_file() and MRAW.is_file()), reason="real high-speed files not here")


@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    d = tmp_path_factory.mktemp("time")
    path = make_case(SynthSpec(n_frames=60, n_cameras=2, camera_angle_deg=30, seed=1), d, truth_distances=False)
    return path, read_tracks(d / "tracks.csv")


def shifted(tracks, camera, n):
    """Tracks of a camera that started recording ``n`` frames late: its video frame = case frame - n."""
    f = tracks.frame - np.where(tracks.camera == camera, n, 0)
    return Tracks(f, tracks.camera, tracks.target, tracks.uv_px, tracks.quality, tracks.source).select(f >= 0)


def with_camera_key(case_path, camera, line, name):
    text = case_path.read_text().replace(f"[cameras.{camera}]\n", f"[cameras.{camera}]\n{line}\n")
    assert line in text
    out = case_path.parent / name
    out.write_text(text)
    return out


def head_errors_mm(case_path, pose):
    truth = read_poses(case_path.parent / "truth" / "poses.csv")["head"]
    idx = {f: i for i, f in enumerate(truth.frame)}
    mesh = trimesh.load(case_path.parent / "meshes" / "head.ply")
    return surface_error_mm(pose.T_car_from_body, truth.T_car_from_body[[idx[f] for f in pose.frame]], mesh.vertices)


def test_whole_frame_offset_gives_the_true_poses(synth):
    case_path, tracks = synth
    video = shifted(tracks, "cam_1", SHIFT_FRAMES)
    case = load_case(with_camera_key(case_path, "cam_1", f"time_offset_ms = {SHIFT_FRAMES * 1.0}", "offset.toml"))
    assert case.cameras["cam_1"].frame_shift == SHIFT_FRAMES and case.cameras["cam_0"].frame_shift == 0
    with warnings.catch_warnings():
        warnings.simplefilter("error")                      # no timing warning once the offset is in
        res = solve_case(case, video)
    head = res.bodies[0]
    assert list(head.frame) == list(range(60))              # case frames, as the truth
    np.testing.assert_allclose(head.time_ms, head.frame * 1.0)   # ms at 1000 fps, first_frame_time_ms 0
    both = head.frame >= SHIFT_FRAMES                       # frames both cameras saw
    assert np.percentile(head_errors_mm(case_path, head)[both], 95) < SURFACE_P95_TOL_MM
    # the same observations numbered by case frame, in a case without offsets: the same solve
    ref = solve_case(load_case(case_path), shifted(tracks, "cam_1", 0).select(
        ~((tracks.camera == "cam_1") & (tracks.frame < SHIFT_FRAMES))))
    assert np.abs(ref.bodies[0].T_car_from_body[:, :3, 3] - head.T_car_from_body[:, :3, 3]).max() < SAME_SOLVE_TOL_MM


def test_missing_offset_is_detected(synth):
    case_path, tracks = synth
    with pytest.warns(UserWarning, match=r"cam_0, cam_1 .* may not be simultaneous .*time_offset_ms") as rec:
        res = solve_case(load_case(case_path), shifted(tracks, "cam_1", SHIFT_FRAMES))
    assert all("\n" not in str(w.message) for w in rec)
    assert np.percentile(head_errors_mm(case_path, res.bodies[0]), 95) > 10 * SURFACE_P95_TOL_MM


def test_rows_before_case_frame_0_are_left_out_with_a_warning(synth):
    case_path, tracks = synth
    case = load_case(with_camera_key(case_path, "cam_1", "time_offset_ms = -3.0", "negative.toml"))
    out, msgs = tracks_in_case_frames(case, tracks)
    m = tracks.camera == "cam_1"
    n_early = int(np.count_nonzero(m & (tracks.frame < 3)))
    assert len(out) == len(tracks) - n_early > 0
    assert out.frame[out.camera == "cam_1"].min() == 0
    np.testing.assert_array_equal(np.sort(out.frame[out.camera == "cam_1"]), np.sort(tracks.frame[m & (tracks.frame >= 3)] - 3))
    assert len(msgs) == 1 and "cam_1" in msgs[0] and f"{n_early} row(s)" in msgs[0]


@pytest.mark.parametrize("offset_ms", [2.5, 0.02])
def test_non_integer_offset_is_refused_in_one_line(synth, offset_ms):
    case_path, _ = synth
    path = with_camera_key(case_path, "cam_1", f"time_offset_ms = {offset_ms}", "half.toml")
    with pytest.raises(MdhInputError, match=rf"\[cameras.cam_1\] time_offset_ms = {offset_ms:g} is {offset_ms:g} frames") as e:
        load_case(path)
    assert str(path) in str(e.value) and "\n" not in str(e.value)


def test_offset_within_the_tolerance_rounds_to_the_frame(synth):
    case_path, _ = synth
    off_ms = 3.0 + 0.5 * FRAME_SHIFT_TOL_FRAMES            # at 1000 fps, ms = frames
    case = load_case(with_camera_key(case_path, "cam_1", f"time_offset_ms = {off_ms}", "near.toml"))
    assert case.cameras["cam_1"].frame_shift == 3 and case.cameras["cam_1"].time_offset_source == "case"


# ----------------------------------------------------------------------------- real video headers
def raw_case(tmp_path, videos, fps, extra=""):
    """A case on real video files: one camera per video (calibrations and car targets only)."""
    (tmp_path / "calib").mkdir(exist_ok=True)
    lines = [f"fps = {fps}", extra, ""]
    for cam, video in videos.items():
        save_camera_json(Camera(cam, (2048, 1080), np.array([[2000.0, 0, 1023.5], [0, 2000.0, 539.5], [0, 0, 1]]),
                                np.zeros(5)), tmp_path / "calib" / f"{cam}.json")
        lines += [f"[cameras.{cam}]", f'calibration = "calib/{cam}.json"', f"video = {str(video)!r}", ""]
    write_points(tmp_path / "car.csv", PointSet(("C1", "C2", "C3", "C4"), 100.0 * np.eye(4, 3)))
    lines += ["[car]", 'targets = "car.csv"', ""]
    path = tmp_path / "case.toml"
    path.write_text("\n".join(lines), encoding="utf-8")
    return path


def patched_cine(tmp_path, first_image_no):
    out = tmp_path / f"chart_{first_image_no}.cine"
    shutil.copyfile(CINE, out)
    with open(out, "r+b") as f:
        f.seek(CINE_FIRST_IMAGE_NO_AT)
        f.write(struct.pack("<i", first_image_no))
    return out


@needs_raw
def test_cine_first_image_no_is_where_the_format_says():
    with open(CINE, "rb") as f:
        head = f.read(CINE_FIRST_IMAGE_NO_AT + 4)
    assert struct.unpack_from("<i", head, CINE_FIRST_IMAGE_NO_AT)[0] == -123


@needs_raw
@pytest.mark.parametrize("video, header_fps", [(CINE, 25.0), (MRAW, 30000.0)])
def test_fps_differing_from_the_header_exits_2(tmp_path, capsys, video, header_fps):
    path = raw_case(tmp_path, {"cam_a": video}, 1000.0)
    assert main(["seed", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert f"fps = 1000 differs from the {header_fps:g} fps of [cameras.cam_a]'s video header" in err
    assert "check_video_fps = false" in err and str(path) in err
    assert load_case(raw_case(tmp_path, {"cam_a": video}, 1000.0, "check_video_fps = false")).fps == 1000.0
    assert load_case(raw_case(tmp_path, {"cam_a": video}, header_fps)).fps == header_fps


@needs_raw
def test_cameras_at_different_rates_are_refused(tmp_path):
    path = raw_case(tmp_path, {"cam_a": CINE, "cam_b": MRAW}, 25.0)
    with pytest.raises(MdhInputError, match=r"\[cameras.cam_b\] video header frame rate 30000 fps differs from "
                                            r"\[cameras.cam_a\]'s 25 fps"):
        load_case(path)


@needs_raw
def test_default_offsets_follow_the_trigger_positions(tmp_path):
    late = patched_cine(tmp_path, -123 + SHIFT_FRAMES)       # started recording 5 frames after chart1.cine
    case = load_case(raw_case(tmp_path, {"cam_a": CINE, "cam_b": late}, 25.0))
    assert case.first_frame_time_ms == 0.0
    a, b = case.cameras["cam_a"], case.cameras["cam_b"]
    assert (a.time_offset_ms, a.frame_shift, a.time_offset_source) == (0.0, 0, "video header")
    assert b.time_offset_ms == pytest.approx(SHIFT_FRAMES * 1000.0 / 25.0, abs=1e-9)    # ms
    assert (b.frame_shift, b.time_offset_source) == (SHIFT_FRAMES, "video header")
    # an offset in the case replaces every header default (the other camera: 0)
    path = with_camera_key(tmp_path / "case.toml", "cam_a", "time_offset_ms = 40.0", "given.toml")
    case = load_case(path)
    assert (case.cameras["cam_a"].frame_shift, case.cameras["cam_b"].frame_shift) == (1, 0)
    assert case.cameras["cam_b"].time_offset_source == "default"


@needs_raw
def test_init_writes_the_header_times(tmp_path, capsys):
    late = patched_cine(tmp_path, -123 + SHIFT_FRAMES)
    calib = tmp_path / "calib"
    calib.mkdir()
    for cam in ("cam_a", "cam_b"):
        save_camera_json(Camera(cam, (2048, 1080), np.array([[2000.0, 0, 1023.5], [0, 2000.0, 539.5], [0, 0, 1]]),
                                np.zeros(5)), calib / f"{cam}.json")
    write_points(tmp_path / "car.csv", PointSet(("C1", "C2", "C3", "C4"), 100.0 * np.eye(4, 3)))
    out = tmp_path / "case"
    assert main(["init", "--out", str(out), "--camera", "cam_a", str(CINE), str(calib / "cam_a.json"),
                 "--camera", "cam_b", str(late), str(calib / "cam_b.json"),
                 "--car-targets", str(tmp_path / "car.csv"), "--no-seed"]) == 0
    text = (out / "case.toml").read_text()
    raw = tomllib.loads(text)
    assert raw["first_frame_time_ms"] == pytest.approx(-123 * 1000.0 / 25.0, abs=1e-9)     # ms before the trigger
    assert raw["cameras"]["cam_a"]["time_offset_ms"] == 0.0
    assert raw["cameras"]["cam_b"]["time_offset_ms"] == pytest.approx(SHIFT_FRAMES * 1000.0 / 25.0, abs=1e-9)
    assert "# from the video header: frame 0 is image -118 relative to the trigger" in text
    case = load_case(out / "case.toml")
    assert case.cameras["cam_b"].time_offset_source == "case"
    # time_ms = time since the trigger: cam_b's video frame 0 is image -118
    assert case.time_ms(case.case_frame("cam_b", 0)) == pytest.approx(-118 * 1000.0 / 25.0, abs=1e-9)
    printed = capsys.readouterr().out
    assert "time_offset_ms cam_a 0, cam_b 200 from the video headers" in printed


@needs_raw
def test_init_fps_override_writes_check_video_fps_false(tmp_path, capsys):
    calib = tmp_path / "cam_a.json"
    save_camera_json(Camera("cam_a", (2048, 1080), np.array([[2000.0, 0, 1023.5], [0, 2000.0, 539.5], [0, 0, 1]]),
                            np.zeros(5)), calib)
    write_points(tmp_path / "car.csv", PointSet(("C1", "C2", "C3", "C4"), 100.0 * np.eye(4, 3)))
    out = tmp_path / "case"
    assert main(["init", "--out", str(out), "--camera", "cam_a", str(CINE), str(calib),
                 "--car-targets", str(tmp_path / "car.csv"), "--no-seed", "--fps", "1000"]) == 0
    assert "--fps 1000 overrides the header frame rate of cam_a (25)" in capsys.readouterr().err
    raw = tomllib.loads((out / "case.toml").read_text())
    assert raw["check_video_fps"] is False and raw["fps"] == 1000.0
    assert load_case(out / "case.toml").check_video_fps is False



# ----------------------------------------------------------------------------- end to end, with video
#: Video frames cut from the start of cam_1 (it started recording this many frames late).
VIDEO_SHIFT_FRAMES = 3


def test_run_on_a_camera_started_late(tmp_path_factory, tmp_path):
    """``mdh run`` + ``mdh validate`` on a video case whose cam_1 lacks its first frames: tracks
    and seeds in cam_1's own video frames, the offset in the case, poses as accurate as test_run's
    (with ``time_offset_ms = 0`` instead the head's surface p95 is about 96 mm)."""
    import json

    import cv2

    d = tmp_path_factory.mktemp("late")
    case_path = make_case(SynthSpec(video=True, n_frames=60, n_cameras=2, image_size=(640, 512), focal_px=1000.0,
                                    seed=5), d)
    n = VIDEO_SHIFT_FRAMES
    for p in sorted((d / "video" / "cam_1").iterdir())[:n]:   # cam_1's video frame f is case frame f + n
        p.unlink()
    late = shifted(read_tracks(d / "truth" / "tracks.csv"), "cam_1", n)
    write_tracks(d / "truth" / "tracks.csv", late)          # truth tracks in video frames, as mdh writes them
    seeds = read_tracks(d / "seeds.csv")
    order = np.flatnonzero(late.camera == "cam_1")
    order = order[np.argsort(late.frame[order], kind="stable")]
    _, at = np.unique(late.target[order].astype(str), return_index=True)
    rows = order[at]                                        # cam_1's seeds: each target's first truth row
    keep = np.flatnonzero(seeds.camera != "cam_1")
    write_tracks(d / "seeds.csv", Tracks(np.r_[seeds.frame[keep], late.frame[rows]],
                                         np.r_[seeds.camera[keep], late.camera[rows]],
                                         np.r_[seeds.target[keep], late.target[rows]],
                                         np.r_[seeds.uv_px[keep], late.uv_px[rows]],
                                         np.full(len(keep) + len(rows), np.nan)))
    with_camera_key(case_path, "cam_1", f"time_offset_ms = {float(n)}", "case.toml")
    out = tmp_path / "results"
    assert main(["run", str(case_path), "--out", str(out)]) == 0
    poses = read_poses(out / "poses.csv")["head"]
    assert poses.frame.max() == 59 and len(poses) >= 60 - n   # case frames, as the truth
    assert int(cv2.VideoCapture(str(out / "overlay.mp4")).get(cv2.CAP_PROP_FRAME_COUNT)) == 60 - n
    assert main(["validate", str(d), "--results", str(out)]) == 0
    v = json.loads((out / "validation.json").read_text())
    assert v["poses"]["head"]["surface_mm"]["p95"] < 1.0      # mm, test_run's bound without offset
    for k, t in v["tracking"].items():
        if isinstance(t, dict) and t.get("n"):
            assert t["rms"] < 0.05, k                         # px, against the truth in video frames
