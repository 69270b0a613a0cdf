"""Issue 17: bad input gives one ``mdh: error:`` line and exit 2 (naming the file, row, target or
option), or exit 0 with a warning where the input is usable; nothing is written before the input is
known to be good; outputs get the user's umask.

Each test mutates a copy of a small synthetic case (:mod:`synthetic.fastcase`, no video: ``mdh solve``
and ``mdh distance``; one with video for the decoders) and runs the verb in this process, reading
file descriptor 2 (``capfd``), so that stray C-library lines count too.
"""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mdh_core.cli import main
from synthetic.fastcase import SynthSpec, make_case

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    """A solvable case without video, and its solved poses (the distance stage's input)."""
    case = make_case(SynthSpec(n_frames=8, n_cameras=2, seed=3), tmp_path_factory.mktemp("fuzzbase"))
    poses_dir = tmp_path_factory.mktemp("fuzzposes")
    assert main(["solve", str(case), "--tracks", str(case.parent / "tracks.csv"), "--out", str(poses_dir)]) == 0
    return case.parent, poses_dir / "poses.csv"


@pytest.fixture
def case(base, tmp_path):
    """A fresh copy of the base case folder (mutate freely)."""
    d = tmp_path / "case"
    shutil.copytree(base[0], d)
    return d


def run(capfd, *argv):
    """``main(argv)`` -> (exit code, stderr lines); stdout and stderr captured at the fd level."""
    capfd.readouterr()
    rc = main([str(a) for a in argv])
    err = [ln for ln in capfd.readouterr().err.splitlines() if ln.strip()]
    return rc, err


def one_error(rc, err, *words):
    """Exit 2 with exactly one stderr line, ``mdh: error: ...`` holding every word."""
    assert rc == 2, err
    assert len(err) == 1, err
    assert err[0].startswith("mdh: error: "), err
    for w in words:
        assert str(w) in err[0], (w, err[0])


def solve(capfd, d, out, *extra, tracks=None):
    return run(capfd, "solve", d / "case.toml", "--tracks", tracks or d / "tracks.csv", "--out", out, *extra)


def edit_json(path, fn):
    data = json.loads(path.read_text())
    fn(data)
    path.write_text(json.dumps(data))


def edit_csv(path, fn):
    """``fn(header, rows)`` edits the rows (lists of str) of a CSV in place."""
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    rows = [ln.split(",") for ln in lines[1:]]
    fn(header, rows)
    path.write_text("\n".join([",".join(header)] + [",".join(r) for r in rows]) + "\n")


def col(header, name):
    return header.index(name)


# ----------------------------------------------------------------------------- the output folder
def test_out_is_a_file_or_below_a_file(case, tmp_path, capfd):
    f = tmp_path / "afile"
    f.write_text("x")
    one_error(*solve(capfd, case, f), "--out", str(f), "not a folder")
    one_error(*solve(capfd, case, f / "sub"), "--out", "below", str(f))
    one_error(*run(capfd, "distance", case / "case.toml", "--poses", case / "truth" / "poses.csv", "--out", f),
              "--out", str(f))
    one_error(*run(capfd, "run", case / "case.toml", "--out", f / "x"), "--out", "below")
    one_error(*run(capfd, "track", case / "case.toml", "--out", f), "--out", str(f))
    assert f.read_text() == "x"


@pytest.mark.skipif(os.geteuid() != 0 or shutil.which("unshare") is None, reason="needs root for a private mount")
def test_out_in_a_read_only_folder(case, tmp_path):
    """A read-only file system (root ignores folder permissions, not a read-only mount)."""
    ro = tmp_path / "ro"
    ro.mkdir()
    cmd = (f"mount -t tmpfs -o ro,size=64k tmpfs {ro} && exec {sys.executable} -m mdh_core.cli solve "
           f"{case / 'case.toml'} --tracks {case / 'tracks.csv'} --out {ro / 'results'}")
    p = subprocess.run(["unshare", "-m", "sh", "-c", cmd], check=False, capture_output=True, text=True, cwd=ROOT,
                       env=dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path)))
    if "mount:" in p.stderr:
        pytest.skip(f"no private mount here: {p.stderr.strip()}")
    err = p.stderr.strip().splitlines()
    assert p.returncode == 2 and len(err) == 1 and err[0].startswith("mdh: error: --out"), p.stderr
    assert "Read-only" in err[0] or "read-only" in err[0], err
    # mdh validate into a read-only results folder (bind-mounted read-only)
    res = tmp_path / "res"
    res.mkdir()
    (res / "tracks.csv").write_text("frame,camera,target,u,v\n")
    cmd = (f"mount --bind {res} {res} && mount -o remount,ro,bind {res} && exec {sys.executable} -m mdh_core.cli "
           f"validate {case} --results {res}")
    p = subprocess.run(["unshare", "-m", "sh", "-c", cmd], check=False, capture_output=True, text=True, cwd=ROOT,
                       env=dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path)))
    err = p.stderr.strip().splitlines()
    assert p.returncode == 2 and len(err) == 1 and err[0].startswith("mdh: error: "), p.stderr
    assert "validation.json" in err[0] and "ead-only" in err[0], err
    assert sorted(q.name for q in res.iterdir()) == ["tracks.csv"]


def test_second_run_into_a_locked_folder(case, tmp_path, capfd):
    """Two runs into one --out: the second is refused while the first holds the folder's lock."""
    from mdh_core.pipeline.checks import LOCK_NAME, output_folder

    out = tmp_path / "shared"
    with output_folder(out):
        assert (out / LOCK_NAME).is_file()
        child = subprocess.run([sys.executable, "-m", "mdh_core.cli", "solve", str(case / "case.toml"),
                                "--tracks", str(case / "tracks.csv"), "--out", str(out)],
                               check=False, capture_output=True, text=True, cwd=ROOT,
                               env=dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path)))
        err = child.stderr.strip().splitlines()
        assert child.returncode == 2 and len(err) == 1, child.stderr
        assert "another mdh process" in err[0] and f"PID {os.getpid()}" in err[0]
        assert not (out / "poses.csv").exists()
    rc, err = solve(capfd, case, out)                       # free again: it runs
    assert rc == 0 and (out / "poses.csv").is_file() and not (out / LOCK_NAME).exists()


# ----------------------------------------------------------------------------- degenerate numbers
@pytest.mark.parametrize("mutate, words", [
    (lambda d: edit_json(d / "calib" / "cam_0.json", lambda j: j["dist"].__setitem__(0, 1e300)),
     ("cam_0.json", "distortion coefficient 0")),
    (lambda d: edit_json(d / "calib" / "cam_0.json", lambda j: (j["K"][0].__setitem__(0, 1e-9),
                                                               j["K"][1].__setitem__(1, 1e-9))),
     ("cam_0.json", "focal lengths")),
    (lambda d: edit_csv(d / "targets" / "car.csv", lambda h, r: r[0].__setitem__(col(h, "x"), "1e300")),
     ("car.csv", "row 2", "column x")),
    (lambda d: edit_csv(d / "tracks.csv", lambda h, r: r[3].__setitem__(col(h, "u"), "1e300")),
     ("tracks.csv", "row 5", "column u")),
    (lambda d: edit_csv(d / "tracks.csv", lambda h, r: [x.__setitem__(col(h, "u"), str(float(x[col(h, "u")]) + 5000))
                                                        for x in r]),
     ("tracks.csv", "far outside", "image")),
    (lambda d: edit_csv(d / "tracks.csv", lambda h, r: r[0].__setitem__(col(h, "frame"), "1" + "0" * 30)),
     ("tracks.csv", "row 2", "column frame")),
    (lambda d: edit_csv(d / "tracks.csv", lambda h, r: r[0].__setitem__(col(h, "v"), "nan")),
     ("tracks.csv", "row 2", "column v")),
    (lambda d: edit_csv(d / "targets" / "head.csv", lambda h, r: [x.__setitem__(col(h, "y"), "0") or
                                                                  x.__setitem__(col(h, "z"), "0") for x in r]),
     ("head.csv", "'head'", "collinear")),
    (lambda d: edit_csv(d / "targets" / "car.csv", lambda h, r: r[0].__setitem__(0, '"C,01"')),
     ("car.csv", "row 2", "'C,01'", "comma")),
    (lambda d: (d / "case.toml").write_text((d / "case.toml").read_text()
                                            + "\n[tracking.targets.C99]\ntarget_radius_px = 4.0\n"),
     ("[tracking.targets.C99]", "no target 'C99'")),
    (lambda d: (d / "tracks.csv").write_text("frame,camera,target,u,v\n"), ("tracks.csv", "no observations")),
    (lambda d: edit_csv(d / "tracks.csv", lambda h, r: r[4].__setitem__(col(h, "target"), 'C"01')),
     ("tracks.csv", "row 6", "target", "quote")),
    (lambda d: edit_csv(d / "tracks.csv", lambda h, r: r[2].__setitem__(col(h, "frame"), "-3")),
     ("tracks.csv", "row 4", "column frame", ">= 0")),
], ids=["dist_1e300", "focal_1e-9", "car_target_1e300", "track_u_1e300", "tracks_5000px_off",
        "frame_1e30", "track_nan", "collinear_head", "comma_in_id", "unknown_tracking_target",
        "header_only_tracks", "quote_in_target", "negative_frame"])
def test_bad_solve_input_is_one_line_before_any_output(case, tmp_path, capfd, mutate, words):
    mutate(case)
    out = tmp_path / "results"
    one_error(*solve(capfd, case, out), *words)
    assert not out.exists() or not any(out.iterdir())


@pytest.mark.parametrize("estimator", ["joint", "two_step"])
def test_identical_image_points_are_an_error_not_an_assertion(case, tmp_path, capfd, estimator):
    edit_csv(case / "tracks.csv", lambda h, r: [x.__setitem__(col(h, "u"), "500") or x.__setitem__(col(h, "v"), "400")
                                                for x in r])
    rc, err = solve(capfd, case, tmp_path / "o", "--estimator", estimator)
    one_error(rc, err)
    assert "OpenCV" not in err[0] or "degenerate" in err[0]


def test_seeds_with_a_huge_frame_number(case):
    from mdh_core.errors import MdhInputError
    from mdh_core.io.tables import read_tracks

    edit_csv(case / "seeds.csv", lambda h, r: r[1].__setitem__(col(h, "frame"), "1" + "0" * 30))
    with pytest.raises(MdhInputError, match=r"seeds.csv: row 3: column frame .* must be below"):
        read_tracks(case / "seeds.csv")


def test_pose_rows_beyond_any_real_value(base, case, tmp_path, capfd):
    poses = tmp_path / "poses.csv"
    shutil.copy(base[1], poses)
    edit_csv(poses, lambda h, r: r[0].__setitem__(col(h, "x"), "1e300"))
    out = tmp_path / "d"
    one_error(*run(capfd, "distance", case / "case.toml", "--poses", poses, "--out", out),
              "poses.csv", "row 2", "column x")
    shutil.copy(base[1], poses)
    edit_csv(poses, lambda h, r: r[0].__setitem__(col(h, "frame"), "9" * 31))
    one_error(*run(capfd, "distance", case / "case.toml", "--poses", poses, "--out", out), "row 2", "column frame")
    assert not out.exists()


# ----------------------------------------------------------------------------- calibration of another camera
def test_calibration_of_another_camera(case, tmp_path, capfd):
    edit_json(case / "calib" / "cam_0.json", lambda j: j.__setitem__("id", "cam_9"))
    rc, err = solve(capfd, case, tmp_path / "a")
    assert rc == 0
    assert len(err) == 1 and err[0].startswith("mdh: warning:") and "'cam_9'" in err[0] and "'cam_0'" in err[0], err
    text = (case / "case.toml").read_text()
    (case / "case.toml").write_text(text.replace('calibration = "calib/cam_0.json"',
                                                 'calibration = "calib/cam_0.json"\ncalibration_id = "cam_9"'))
    rc, err = solve(capfd, case, tmp_path / "b")
    assert rc == 0 and err == []                              # said why: no warning
    (case / "case.toml").write_text(text.replace('calibration = "calib/cam_0.json"',
                                                 'calibration = "calib/cam_0.json"\ncalibration_id = "cam_0"'))
    one_error(*solve(capfd, case, tmp_path / "c"), "calibration_id = 'cam_0'", "camera 'cam_9'")


# ----------------------------------------------------------------------------- errors found before outputs
def test_late_errors_come_before_the_first_output(base, case, tmp_path, capfd):
    out = tmp_path / "o"
    one_error(*solve(capfd, case, out, "--cfc", "1e9"), "--cfc")
    assert not out.exists()
    one_error(*run(capfd, "run", case / "case.toml", "--out", out, "--isomme", "a/b"), "--isomme", "'a/b'")
    assert not out.exists()
    (case / "meshes" / "head.ply").write_text("garbage\n")
    one_error(*run(capfd, "distance", case / "case.toml", "--poses", base[1], "--out", out), "head.ply")
    assert not out.exists()


def test_nan_in_a_part_mesh_is_found_before_outputs(base, case, tmp_path, capfd):
    import trimesh

    m = trimesh.load(case / "meshes" / "steering_wheel.stl", force="mesh", process=False)
    v = np.array(m.vertices)
    v[0, 0] = np.nan
    trimesh.Trimesh(v, m.faces, process=False).export(case / "meshes" / "steering_wheel.stl")
    out = tmp_path / "o"
    one_error(*run(capfd, "distance", case / "case.toml", "--poses", base[1], "--out", out), "steering_wheel.stl")
    assert not out.exists()


def test_validate_with_a_header_only_tracks_file(base, case, tmp_path, capfd):
    res = tmp_path / "res"
    res.mkdir()
    (res / "tracks.csv").write_text("frame,camera,target,u,v\n")
    rc, err = run(capfd, "validate", case, "--results", res)
    assert rc == 0 and err == [], err
    rep = json.loads((res / "validation.json").read_text())
    assert all(v["n"] == 0 for k, v in rep["tracking"].items() if isinstance(v, dict))


# ----------------------------------------------------------------------------- argument errors
@pytest.mark.parametrize("argv, words", [
    (["solve", "c.toml", "--tracks", "t.csv", "--out", "o", "--static-frames", "abc"], ("--static-frames", "'abc'")),
    (["solve", "c.toml", "--tracks", "t.csv", "--out", "o", "--static-frames", "0"], ("--static-frames",)),
    (["calibrate", "panel", "x.png", "--pattern", "chessboard", "--size", "-9x6", "--square", "25", "--out", "c.json"],
     ("--size",)),
    (["calibrate", "panel", "x.png", "--pattern", "chessboard", "--size", "9x6", "--square", "25", "--out", "c.json",
      "--subpix-window", "0"], ("--subpix-window",)),
    (["solve", "c.toml", "--out", "o"], ("--tracks",)),
    (["distance", "c.toml", "--poses", "p.csv", "--out", "o", "--mode", "fast"], ("--mode", "'fast'")),
    (["nosuchverb"], ("nosuchverb",)),
], ids=["static_frames_abc", "static_frames_0", "size_negative", "subpix_0", "missing_option", "bad_choice",
        "bad_verb"])
def test_argument_errors_are_one_line(capfd, argv, words):
    one_error(*run(capfd, *argv), *words)


# ----------------------------------------------------------------------------- umask
@pytest.mark.parametrize("mask", [0o022, 0o027])
def test_outputs_get_the_umask(case, tmp_path, capfd, mask):
    old = os.umask(mask)
    try:
        out = tmp_path / "o"
        rc, _ = solve(capfd, case, out, "--cfc", "60")
    finally:
        os.umask(old)
    assert rc == 0
    files = sorted(out.iterdir())
    assert {p.name for p in files} == {"poses.csv", "cameras.csv", "poses_cfc60.csv"}
    for p in files:
        assert (p.stat().st_mode & 0o777) == 0o666 & ~mask, p
    assert (out.stat().st_mode & 0o777) == 0o777 & ~mask


def test_isomme_folder_and_graph_get_the_umask(tmp_path):
    from mdh_core.crashlab.isomme import IsoChannel, export_isomme
    from mdh_core.io.tables import atomic_output_path

    old = os.umask(0o022)
    try:
        with atomic_output_path(tmp_path / "g.png") as tmp:
            tmp.write_bytes(b"x")
        ch = IsoChannel("11HEAD0000H3ACXV", "a", "m/(s*s)", 0.0, 1e-3, np.zeros(3))
        final = export_isomme(tmp_path / "iso", "T1", [ch])
    finally:
        os.umask(old)
    assert (tmp_path / "g.png").stat().st_mode & 0o777 == 0o644
    assert final.stat().st_mode & 0o777 == 0o755


# ----------------------------------------------------------------------------- C-library lines
@pytest.fixture(scope="module")
def video_case(tmp_path_factory):
    return make_case(SynthSpec(video=True, n_frames=6),
                     tmp_path_factory.mktemp("fuzzvideo")).parent


def test_corrupt_frame_gives_mdh_line_only(video_case, tmp_path, capfd):
    d = tmp_path / "case"
    shutil.copytree(video_case, d)
    frame = sorted((d / "video" / "cam_1").glob("*.png"))[2]
    data = bytearray(frame.read_bytes())
    data[300:310] = bytes(10)                                 # broken image data: libpng has words of its own
    frame.write_bytes(bytes(data))
    out = tmp_path / "o"
    one_error(*run(capfd, "track", d / "case.toml", "--out", out), frame.name)
    assert not (out / "tracks.csv").exists()


def test_broken_mp4_gives_mdh_line_only(video_case, tmp_path, capfd):
    """FFmpeg's ``moov atom not found`` stays off stderr."""
    d = tmp_path / "case"
    shutil.copytree(video_case, d)
    mp4 = d / "cam_1.mp4"
    mp4.write_bytes(b"\x00\x00\x00\x18ftypmp42" + bytes(64))   # an MP4 start and nothing else
    text = (d / "case.toml").read_text()
    (d / "case.toml").write_text(text.replace('video = "video/cam_1"', 'video = "cam_1.mp4"'))
    one_error(*run(capfd, "track", d / "case.toml", "--out", tmp_path / "o"), "cam_1.mp4")


def test_run_checks_meshes_before_tracking(video_case, tmp_path, capfd):
    """``mdh run``: a broken head mesh is reported before tracks.csv, poses.csv, cameras.csv."""
    d = tmp_path / "case"
    shutil.copytree(video_case, d)
    (d / "meshes" / "head.ply").write_bytes(b"ply\nformat ascii 1.0\nelement vertex 3\nend_header\n1 2\n")
    out = tmp_path / "o"
    one_error(*run(capfd, "run", d / "case.toml", "--out", out), "head.ply")
    assert not out.exists()
