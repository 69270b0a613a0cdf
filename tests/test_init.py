"""``mdh init``: a synthetic case's parts re-assembled into a new case folder, and its bad inputs.

Reference: the synthetic case's exact projections (``truth/tracks.csv``) for the seeds; ``mdh run``
accepting the new case for the run itself.
"""

import json
import tomllib
from pathlib import Path

import numpy as np
import pytest

from mdh_core.cli.main import main
from mdh_core.io.case import load_case
from mdh_core.io.tables import read_tracks
from synthetic.fastcase import SynthSpec, make_case

#: Every seed must lie this close to its exact projection, px (as in tests/test_seed.py).
SEED_TOL_PX = 0.5
CAMS = ("cam_0", "cam_1")


@pytest.fixture(scope="module")
def src(tmp_path_factory):
    d = tmp_path_factory.mktemp("init_src")
    make_case(SynthSpec(video=True, n_frames=10), d)
    return d


def _argv(src, out, cams=CAMS, calib="{}_with_pose.json", extra=()):
    argv = ["init", "--out", str(out), "--fps", "1000"]
    for c in cams:
        argv += ["--camera", c, str(src / "video" / c), str(src / "calib" / calib.format(c))]
    argv += ["--car-targets", str(src / "targets" / "car.csv"),
             "--body", "head", str(src / "targets" / "head.csv"), str(src / "meshes" / "head.ply"),
             "--object", "steering_wheel", str(src / "meshes" / "steering_wheel.stl")]
    return argv + list(extra)


def _head_hints(src, path, cams=CAMS):
    truth = read_tracks(src / "truth" / "tracks.csv")
    rng = np.random.default_rng(3)
    lines = ["camera,target,u,v"]
    for cam in cams:
        m = (truth.frame == 0) & (truth.camera == cam)
        picked = [(t, uv) for t, uv in zip(truth.target[m], truth.uv_px[m]) if t.startswith("H")][:4]
        lines += [f"{cam},{t},{u:.3f},{v:.3f}" for t, (u, v) in ((t, uv + rng.normal(0, 0.7, 2)) for t, uv in picked)]
    path.write_text("\n".join(lines) + "\n")
    return path


def _seed_errors(src, seeds_path, owners=("C", "H")):
    """Seeded (camera, target) -> px from its exact frame-0 position.

    Every target of these owners with a truth row must be seeded. A car target whose carrier the
    image border cuts is drawn but has no truth row; if seeded, its reference is its projection
    through the calibration's true frame-0 ``T_car_from_cam``.
    """
    from mdh_core.geometry.camera import load_camera_json, project_car_points
    from mdh_core.io.tables import read_points

    truth = read_tracks(src / "truth" / "tracks.csv")
    seeds = read_tracks(seeds_path)
    car = read_points(src / "targets" / "car.csv")
    err = {}
    for cam in CAMS:
        m = (truth.frame == 0) & (truth.camera == cam)
        ref = {t: uv for t, uv in zip(truth.target[m], truth.uv_px[m]) if t[0] in owners}
        s = seeds.camera == cam
        got = dict(zip(seeds.target[s], seeds.uv_px[s]))
        assert set(ref) <= set(got), f"{cam}: seeded {sorted(got)}, visible {sorted(ref)}"
        extra = sorted(set(got) - set(ref))
        assert all(t.startswith("C") for t in extra), extra
        c = load_camera_json(src / "calib" / f"{cam}_with_pose.json")
        uv = project_car_points(car.xyz_mm, c.T_car_from_cam, c.K, c.dist)
        ref.update({t: uv[car.ids.index(t)] for t in extra})
        err.update({(cam, t): float(np.hypot(*(got[t] - ref[t]))) for t in got})
    return err


def test_init_seeds_from_calibrated_poses_and_runs(src, tmp_path, capsys):
    out = tmp_path / "case"
    hints = _head_hints(src, tmp_path / "hints.csv")      # head only: the car is oriented by T_car_from_cam
    assert main(_argv(src, out, extra=["--hints", str(hints)])) == 0
    printed = capsys.readouterr().out
    assert "fps 1000 from the fps option; targets: car 12, head 8" in printed
    case = load_case(out / "case.toml", need_videos=True, need_meshes=True)
    assert case.fps == 1000.0 and sorted(case.cameras) == list(CAMS)
    # paths relative to the case folder, pointing at the original files (nothing copied)
    text = (out / "case.toml").read_text()
    raw = tomllib.loads(text)
    assert not Path(raw["cameras"]["cam_0"]["video"]).is_absolute()
    assert case.cameras["cam_0"].video == (src / "video" / "cam_0").resolve()
    assert case.bodies["head"].mesh == (src / "meshes" / "head.ply").resolve()
    assert not (out / "video").exists() and "time_offset_ms =" not in text
    rep = json.loads((out / "seed_report.json").read_text())
    for cam in CAMS:
        assert rep["cameras"][cam]["pose_source"] == {"car": "calibration", "head": "hints"}
        assert (out / f"seeds_{cam}.png").is_file()
    err = _seed_errors(src, out / "seeds.csv")
    assert max(err.values()) < SEED_TOL_PX, err
    assert main(["run", str(out / "case.toml"), "--out", str(tmp_path / "results")]) == 0
    for name in ("tracks.csv", "poses.csv", "distances.csv"):
        assert (tmp_path / "results" / name).is_file()


def test_init_without_hints_names_the_car_targets(src, tmp_path, capsys):
    """No hints: the car from the calibrated poses, the head by the hint-free pose search."""
    out = tmp_path / "case"
    assert main(_argv(src, out)) == 0
    rep = json.loads((out / "seed_report.json").read_text())
    for cam in CAMS:
        assert rep["cameras"][cam]["pose_source"]["car"] == "calibration"
    err = _seed_errors(src, out / "seeds.csv")   # the head's targets too, found without hints
    assert max(err.values()) < SEED_TOL_PX, err
    # the same seeding as mdh seed: init --no-seed, then mdh seed, gives the same seeds and case
    other = tmp_path / "other"
    assert main(_argv(src, other, extra=["--no-seed"])) == 0
    assert not (other / "seeds.csv").exists()
    assert main(["seed", str(other / "case.toml")]) == 0
    assert (other / "seeds.csv").read_text() == (out / "seeds.csv").read_text()
    assert (other / "case.toml").read_text() == (out / "case.toml").read_text()


def test_init_no_seed_writes_only_the_case(src, tmp_path):
    out = tmp_path / "case"
    assert main(_argv(src, out, calib="{}.json", extra=["--no-seed", "--algorithm", "centre_of_gravity"])) == 0
    assert sorted(p.name for p in out.iterdir()) == ["case.toml"]
    case = load_case(out / "case.toml")
    assert case.tracking.algorithm == "centre_of_gravity" and case.tracking.seeds is None


# ----------------------------------------------------------------------------- errors
def _one_line_error(capsys, argv, out):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("mdh: error: "), err
    assert not (out / "case.toml").exists()
    return err[0]


def test_error_missing_files(src, tmp_path, capsys):
    out = tmp_path / "case"
    argv = _argv(src, out)
    for i, expect in ((argv.index("cam_1") + 2, "calibration not found"), (argv.index("cam_0") + 1, "video not found"),
                      (argv.index("--car-targets") + 1, "car targets not found"),
                      (argv.index("steering_wheel") + 1, "mesh not found")):
        bad = list(argv)
        bad[i] = str(tmp_path / "missing")
        assert expect in _one_line_error(capsys, bad, out)
    assert "--hints file not found" in _one_line_error(capsys, argv + ["--hints", str(tmp_path / "h.csv")], out)


def test_error_image_size_mismatch(src, tmp_path, capsys):
    calib = json.loads((src / "calib" / "cam_1.json").read_text())
    calib["image_size"] = [1000, 1024]
    (tmp_path / "small.json").write_text(json.dumps(calib))
    argv = _argv(src, tmp_path / "case")
    argv[argv.index("cam_1") + 2] = str(tmp_path / "small.json")
    line = _one_line_error(capsys, argv, tmp_path / "case")
    assert "small.json: camera 'cam_1': calibration image_size [1000, 1024] differs from the video's [1024, 1024]" in line


def _video_with_fps(src, tmp_path, cam, fps):
    """The camera's frames as an MJPG AVI at ``fps`` (a header with a frame rate)."""
    import cv2

    path = tmp_path / f"{cam}.avi"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (1024, 1024), False)
    for p in sorted((src / "video" / cam).glob("*.png")):
        w.write(cv2.imread(str(p), cv2.IMREAD_GRAYSCALE))
    w.release()
    return path


def test_fps_from_headers_and_disagreement(src, tmp_path, capsys):
    a, b = _video_with_fps(src, tmp_path, "cam_0", 1000.0), _video_with_fps(src, tmp_path, "cam_1", 500.0)
    out = tmp_path / "case"

    def argv(v0, v1, extra=()):
        x = _argv(src, out, extra=["--no-seed", *extra])
        x.remove("--fps"), x.remove("1000")
        x[x.index("cam_0") + 1], x[x.index("cam_1") + 1] = str(v0), str(v1)
        return x

    line = _one_line_error(capsys, argv(a, b), out)
    assert "--camera cam_1: frame rate 500 frames/s differs from camera cam_0's 1000" in line
    line = _one_line_error(capsys, argv(a, src / "video" / "cam_1"), out)
    assert "has no frame rate in its header; give --fps" in line
    assert main(argv(a, a)) == 0
    assert load_case(out / "case.toml").fps == 1000.0
    assert "fps 1000 from the header of cam_0" in capsys.readouterr().out
    # --fps overrides disagreeing headers, with a warning naming them
    assert main(argv(a, b, ["--fps", "1000", "--force"])) == 0
    assert "overrides the header frame rate of cam_1 (500)" in capsys.readouterr().err


def test_error_existing_case_and_force(src, tmp_path, capsys):
    out = tmp_path / "case"
    out.mkdir()
    (out / "case.toml").write_text("old\n")
    assert main(_argv(src, out, extra=["--no-seed"])) == 2
    assert "already there (give --force" in capsys.readouterr().err
    assert (out / "case.toml").read_text() == "old\n"
    # a failed seeding (too few hints to orient a camera without pose) puts the old case back
    hints = tmp_path / "h.csv"
    hints.write_text("camera,target,u,v\ncam_0,C01,500,500\n")
    assert main(_argv(src, out, calib="{}.json", extra=["--force", "--hints", str(hints)])) == 2
    assert (out / "case.toml").read_text() == "old\n"
    assert main(_argv(src, out, extra=["--no-seed", "--force"])) == 0
    assert load_case(out / "case.toml").fps == 1000.0


def test_error_failed_seeding_leaves_no_case(src, tmp_path, capsys):
    out = tmp_path / "case"
    hints = tmp_path / "bad_hints.csv"
    hints.write_text("camera,target,u,v\ncam_0,NOPE,10,10\n")       # the seeding fails on it
    msg = _one_line_error(capsys, _argv(src, out, extra=["--hints", str(hints)]), out)
    assert "unknown target 'NOPE'" in msg


def test_error_duplicate_ids_and_static_without_pose(src, tmp_path, capsys):
    out = tmp_path / "case"
    argv = _argv(src, out, extra=["--body", "head2", str(src / "targets" / "head.csv")])
    assert "target id 'H01' is also a target of 'head'" in _one_line_error(capsys, argv, out)
    argv = _argv(src, out, calib="{}.json", extra=["--static", "cam_0"])
    assert "is static but the calibration has no T_car_from_cam" in _one_line_error(capsys, argv, out)
    argv = _argv(src, out, extra=["--static", "cam_9"])
    assert "--static cam_9: no --camera of that id" in _one_line_error(capsys, argv, out)
