"""`mdh solve` end to end on generated cases, and its one-line errors."""

import numpy as np
import pytest
import trimesh

from mdh_core.solve.baseline import opencv_baseline
from mdh_core.io.case import load_case
from mdh_core.cli import main
from mdh_core.pipeline.metrics import surface_error_mm
from mdh_core.io.tables import read_camera_poses, read_poses, read_tracks
from synthetic.fastcase import SynthSpec, make_case


@pytest.fixture(scope="module")
def two_cam(tmp_path_factory):
    d = tmp_path_factory.mktemp("two")
    return make_case(SynthSpec(n_frames=120, n_cameras=2, camera_angle_deg=30, seed=1), d)


@pytest.fixture(scope="module")
def one_cam(tmp_path_factory):
    d = tmp_path_factory.mktemp("one")
    return make_case(SynthSpec(n_frames=120, n_cameras=1, seed=2), d)


def run_solve(case_path, out, *extra):
    return main(["solve", str(case_path), "--tracks", str(case_path.parent / "tracks.csv"),
                 "--out", str(out), *extra])


def surface_p95(case_path, frames, T):
    truth = read_poses(case_path.parent / "truth" / "poses.csv")["head"]
    idx = {f: i for i, f in enumerate(truth.frame)}
    ok = np.isfinite(T[:, 0, 0])
    mesh = trimesh.load(case_path.parent / "meshes" / "head.ply")
    e = surface_error_mm(T[ok], truth.T_car_from_body[[idx[f] for f in frames[ok]]], mesh.vertices)
    return np.percentile(e, 95)


@pytest.mark.parametrize("which", ["two_cam", "one_cam"])
def test_solve_beats_or_equals_opencv(which, request, tmp_path, capsys):
    case_path = request.getfixturevalue(which)
    assert run_solve(case_path, tmp_path) == 0
    poses = read_poses(tmp_path / "poses.csv")["head"]
    cams = read_camera_poses(tmp_path / "cameras.csv")
    assert len(poses) == 120 and set(cams) == set(load_case(case_path).cameras)
    assert {"rms_px", "sigma_mm", "sigma_deg"} <= set(poses.extra)
    ours = surface_p95(case_path, poses.frame, poses.T_car_from_body)
    fr, T_cv = opencv_baseline(load_case(case_path), read_tracks(case_path.parent / "tracks.csv"))
    ref = surface_p95(case_path, fr, T_cv)
    assert ours <= ref * 1.001, (ours, ref)            # mm: never worse than plain OpenCV
    if which == "two_cam":
        assert ours < 0.9 * ref                         # and clearly better with two cameras
        assert ours < 2.0                               # mm, sigma 0.08 px at 1.8 m
    # camera orientations follow the vibration (truth per frame)
    truth = read_camera_poses(case_path.parent / "truth" / "cameras.csv")
    for cid, tr in cams.items():
        err = np.linalg.norm(tr.T_car_from_body[:, :3, 3] - truth[cid].T_car_from_body[:, :3, 3], axis=1)
        assert np.median(err) < 5.0                    # mm, camera centre 1.8 m away


def test_static_orientation_from_calibration(two_cam, tmp_path):
    text = two_cam.read_text().replace('calib/cam_0.json"\norientation = "dynamic"',
                                       'calib/cam_0_with_pose.json"\norientation = "static"')
    assert "static" in text
    p = two_cam.parent / "case_static.toml"
    p.write_text(text)
    assert main(["solve", str(p), "--tracks", str(two_cam.parent / "tracks.csv"), "--out", str(tmp_path)]) == 0
    cams = read_camera_poses(tmp_path / "cameras.csv")
    truth0 = read_camera_poses(two_cam.parent / "truth" / "cameras.csv")["cam_0"].T_car_from_body[0]
    np.testing.assert_allclose(cams["cam_0"].T_car_from_body, np.broadcast_to(truth0, (120, 4, 4)), atol=1e-9)


def test_two_step_and_methods(two_cam, tmp_path):
    assert run_solve(two_cam, tmp_path / "a", "--estimator", "two_step") == 0
    assert run_solve(two_cam, tmp_path / "b", "--method", "6dof") == 0
    assert len(read_poses(tmp_path / "a" / "poses.csv")["head"]) == 120


def test_small_angle_warning(tmp_path, capsys):
    p = make_case(SynthSpec(n_frames=10, n_cameras=2, camera_angle_deg=10, seed=3), tmp_path / "c")
    assert run_solve(p, tmp_path / "r") == 0
    err = capsys.readouterr().err
    assert "degrees apart" in err and "< 20" in err


def test_bad_inputs_give_one_line_errors(two_cam, one_cam, tmp_path, capsys):
    tracks = (two_cam.parent / "tracks.csv").read_text().splitlines()
    cases = {
        "unknown_target.csv": "\n".join(tracks[:3] + ["0,cam_0,NOPE,1,2,1"]) + "\n",
        "bad_camera.csv": "\n".join(tracks[:3] + ["0,cam_9,C01,1,2,1"]) + "\n",
        "nan.csv": "\n".join(tracks[:3] + ["0,cam_1,C01,nan,2,1"]) + "\n",
        "columns.csv": "frame,cam,target,u,v\n0,cam_0,C01,1,2\n",
        "few.csv": "\n".join(tracks[:3]) + "\n",
    }
    expect = {"unknown_target.csv": "unknown target 'NOPE'", "bad_camera.csv": "unknown camera 'cam_9'",
              "nan.csv": "column u is nan", "columns.csv": "missing column(s) camera",
              "few.csv": "no frame has >= 4 tracked car targets"}
    for name, text in cases.items():
        (tmp_path / name).write_text(text)
        rc = main(["solve", str(two_cam), "--tracks", str(tmp_path / name), "--out", str(tmp_path / "o")])
        err = capsys.readouterr().err.strip()
        assert rc == 2, name
        assert err.startswith("mdh: error:") and expect[name] in err and "\n" not in err, err
        assert not (tmp_path / "o" / "poses.csv").exists()
    rc = main(["solve", str(one_cam), "--tracks", str(one_cam.parent / "tracks.csv"), "--out", str(tmp_path / "o"),
               "--method", "3d"])
    assert rc == 2 and "needs two or more cameras" in capsys.readouterr().err
    rc = main(["solve", str(tmp_path / "missing.toml"), "--tracks", "x.csv", "--out", str(tmp_path)])
    assert rc == 2 and "case file not found" in capsys.readouterr().err
