"""Contract tables and case loading: round trips and one-line errors for bad input."""

import json

import numpy as np
import pytest

from mdh_core.io.case import load_case
from mdh_core.errors import MdhInputError
from mdh_core.io.tables import (PointSet, PoseTrack, Tracks, read_camera_poses, read_points, read_poses,
                             read_tracks, write_camera_poses, write_points, write_poses, write_tracks)
from mdh_core.geometry.transforms import transform_from_rotvec_xyz


def write(p, text):
    p.write_text(text, encoding="utf-8")
    return p


def test_points_roundtrip(tmp_path):
    pts = PointSet(("A", "B", "C"), np.array([[1.5, 2, 3], [4, 5, 6], [7, 8, 9.25]]))
    write_points(tmp_path / "p.csv", pts)
    back = read_points(tmp_path / "p.csv")
    assert back.ids == pts.ids
    np.testing.assert_array_equal(back.xyz_mm, pts.xyz_mm)


def test_points_extra_columns_any_order(tmp_path):
    p = write(tmp_path / "p.csv", "z,note,id,y,x\n3,a,T1,2,1\n")
    back = read_points(p)
    np.testing.assert_array_equal(back.xyz_mm, [[1, 2, 3]])


@pytest.mark.parametrize("text,msg", [
    ("id,x,y\nA,1,2\n", "missing column"),
    ("id,x,y,z\nA,1,2,3\nA,4,5,6\n", "row 3: duplicate id 'A'"),
    ("id,x,y,z\nA,1,nan,3\n", "row 2: column y is nan"),
    ("id,x,y,z\nA,1,oops,3\n", "row 2: column y is not a number"),
    ("id,x,y,z\nA,1,2\n", "row 2 has 3 fields"),
    ("", "empty file"),
])
def test_points_bad_input(tmp_path, text, msg):
    p = write(tmp_path / "bad.csv", text)
    with pytest.raises(MdhInputError, match=msg) as e:
        read_points(p)
    assert "bad.csv" in str(e.value) and "\n" not in str(e.value)


def test_tracks_roundtrip_and_validation(tmp_path):
    tr = Tracks(np.array([0, 0, 1]), np.array(["c0", "c0", "c0"], dtype=object),
                np.array(["A", "B", "A"], dtype=object), np.array([[1.25, 2], [3, 4], [5, 6]]),
                np.array([0.9, 1.0, 0.5]))
    write_tracks(tmp_path / "t.csv", tr)
    back = read_tracks(tmp_path / "t.csv", cameras=["c0"], targets=["A", "B"])
    np.testing.assert_array_equal(back.uv_px, tr.uv_px)
    np.testing.assert_array_equal(back.quality, tr.quality)
    with pytest.raises(MdhInputError, match="row 2: unknown camera 'c0'"):
        read_tracks(tmp_path / "t.csv", cameras=["x"])
    with pytest.raises(MdhInputError, match="unknown target 'B'"):
        read_tracks(tmp_path / "t.csv", targets=["A"])
    write(tmp_path / "d.csv", "frame,camera,target,u,v\n0,c,A,1,2\n0,c,A,1,2\n")
    with pytest.raises(MdhInputError, match="appears twice"):
        read_tracks(tmp_path / "d.csv")
    write(tmp_path / "n.csv", "frame,camera,target,u,v\n-1,c,A,1,2\n")
    with pytest.raises(MdhInputError, match="must be >= 0"):
        read_tracks(tmp_path / "n.csv")


def test_poses_roundtrip(tmp_path):
    rng = np.random.default_rng(0)
    T = transform_from_rotvec_xyz(rng.normal(0, 1, (4, 3)), rng.normal(0, 100, (4, 3)))
    pt = PoseTrack("head", np.array([0, 1, 2, 5]), T, np.array([0, 1, 2, 5.0]), {"rms_px": np.ones(4)})
    write_poses(tmp_path / "poses.csv", [pt], ("rms_px",))
    header = (tmp_path / "poses.csv").read_text().splitlines()[0]
    assert header == "frame,time_ms,body,qw,qx,qy,qz,x,y,z,rms_px"
    back = read_poses(tmp_path / "poses.csv")["head"]
    np.testing.assert_allclose(back.T_car_from_body, T, atol=1e-12)
    np.testing.assert_array_equal(back.frame, pt.frame)
    write_camera_poses(tmp_path / "cameras.csv", [PoseTrack("cam", pt.frame, T, pt.time_ms)])
    assert (tmp_path / "cameras.csv").read_text().startswith("frame,camera,qw,qx,qy,qz,x,y,z\n")
    np.testing.assert_allclose(read_camera_poses(tmp_path / "cameras.csv")["cam"].T_car_from_body, T, atol=1e-12)


def test_pose_bad_quaternion(tmp_path):
    p = write(tmp_path / "p.csv", "frame,time_ms,body,qw,qx,qy,qz,x,y,z\n0,0,head,1,1,0,0,0,0,0\n")
    with pytest.raises(MdhInputError, match="row 2: quaternion norm"):
        read_poses(p)


def test_atomic_write_leaves_nothing_on_failure(tmp_path):
    from mdh_core.io.tables import atomic_write
    with pytest.raises(RuntimeError):
        with atomic_write(tmp_path / "out.csv") as f:
            f.write("partial")
            raise RuntimeError("interrupted")
    assert list(tmp_path.iterdir()) == []


# ----------------------------------------------------------------------------- case files
def make_case(tmp_path, case_text=None, car="id,x,y,z\nC1,0,0,0\nC2,100,0,0\nC3,0,100,0\nC4,0,0,100\n",
              head="id,x,y,z\nH1,0,0,0\nH2,50,0,0\nH3,0,50,0\nH4,0,0,50\n"):
    (tmp_path / "calib").mkdir(exist_ok=True)
    (tmp_path / "targets").mkdir(exist_ok=True)
    json.dump({"id": "cam_left", "image_size": [1024, 1024],
               "K": [[1000, 0, 511.5], [0, 1000, 511.5], [0, 0, 1]], "dist": [0, 0, 0, 0, 0]},
              open(tmp_path / "calib" / "cam_left.json", "w"))
    write(tmp_path / "targets" / "car.csv", car)
    write(tmp_path / "targets" / "head.csv", head)
    text = case_text or """fps = 1000.0
[cameras.cam_left]
calibration = "calib/cam_left.json"
orientation = "dynamic"
[car]
targets = "targets/car.csv"
[bodies.head]
targets = "targets/head.csv"
method = "auto"
"""
    return write(tmp_path / "case.toml", text)


def test_case_loads(tmp_path):
    case = load_case(make_case(tmp_path))
    assert list(case.cameras) == ["cam_left"] and case.fps == 1000.0
    assert case.time_ms(3) == pytest.approx(3.0)
    assert case.target_owner()["H2"] == "head"


@pytest.mark.parametrize("edit,msg", [
    (lambda t: t.replace("fps = 1000.0", "fps = -1"), "fps must be a positive number"),
    (lambda t: t.replace("calib/cam_left.json", "calib/nope.json"), "calibration = 'calib/nope.json': file not found"),
    (lambda t: t.replace('"dynamic"', '"wobbly"'), "orientation = 'wobbly'"),
    (lambda t: t.replace('method = "auto"', 'method = "4d"'), "method = '4d'"),
    (lambda t: t.replace("[car]", "[carx]"), r"unknown top-level key\(s\) or table\(s\) carx"),
    (lambda t: t.replace("[car]\ntargets = \"targets/car.csv\"\n", ""), r"no \[car\] table"),
    (lambda t: t + "\n[tracking]\nalgorithm = \"magic\"\n", "algorithm = 'magic'"),
    (lambda t: t + "\nnot toml ===\n", "invalid TOML"),
])
def test_case_bad_input(tmp_path, edit, msg):
    base = make_case(tmp_path)
    write(base, edit(base.read_text()))
    with pytest.raises(MdhInputError, match=msg) as e:
        load_case(base)
    assert "\n" not in str(e.value)


def test_case_target_id_clash_and_too_few(tmp_path):
    p = make_case(tmp_path, head="id,x,y,z\nC1,0,0,0\nH2,1,0,0\nH3,0,1,0\n")
    with pytest.raises(MdhInputError, match="'C1' is also a target of 'car'"):
        load_case(p)
    p = make_case(tmp_path, head="id,x,y,z\nH1,0,0,0\n")
    with pytest.raises(MdhInputError, match="1 targets, at least 2"):
        load_case(p)


def test_case_missing_file(tmp_path):
    with pytest.raises(MdhInputError, match="case file not found"):
        load_case(tmp_path / "none.toml")
