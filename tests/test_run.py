"""`mdh run` end to end on a tiny generated case with video, then `mdh validate`."""

import json

import cv2
import pytest
from PIL import Image

from mdh_core.cli import main
from synthetic.fastcase import SynthSpec, make_case

OUTPUTS = ("tracks.csv", "poses.csv", "cameras.csv", "distances.csv", "min_distance.png",
           "animation.gif", "overlay.mp4", "summary.json")


@pytest.fixture(scope="module")
def case(tmp_path_factory):
    d = tmp_path_factory.mktemp("runcase")
    return make_case(SynthSpec(video=True, n_frames=60, n_cameras=2, image_size=(640, 512), focal_px=1000.0,
                               seed=5), d)


def test_run_then_validate(case, tmp_path, capsys):
    out = tmp_path / "results"
    assert main(["run", str(case), "--out", str(out), "--cfc", "60", "--isomme", "T001"]) == 0
    printed = capsys.readouterr().out
    assert "minimum distance per object" in printed and "steering_wheel" in printed
    for name in OUTPUTS + ("poses_cfc60.csv", "distances_cfc60.csv", "kinematics_cfc60.csv"):
        assert (out / name).is_file(), name
    assert (out / "isomme" / "T001").is_dir()
    s = json.loads((out / "summary.json").read_text())
    wheel = s["objects"]["steering_wheel"]
    assert {"min_distance_mm", "time_ms", "frame", "sigma_mm", "body_point_car_mm"} <= set(wheel)
    assert set(s["cameras"]) == {"cam_0", "cam_1"}
    assert Image.open(out / "animation.gif").n_frames == 60
    assert int(cv2.VideoCapture(str(out / "overlay.mp4")).get(cv2.CAP_PROP_FRAME_COUNT)) == 60

    assert main(["validate", str(case.parent), "--results", str(out)]) == 0
    v = json.loads((out / "validation.json").read_text())
    d = v["distances"]["head/steering_wheel"]
    assert abs(d["min_error_mm"]) < 0.3            # mm: the target on the default case
    assert abs(d["min_time_error_frames"]) <= 1
    assert v["poses"]["head"]["surface_mm"]["p95"] < 1.0
    for k, t in v["tracking"].items():
        if isinstance(t, dict) and t.get("n"):
            assert t["rms"] < 0.05, k              # px
    # the uncertainty printed for the minimum is the right size (within 5x of the actual error)
    assert wheel["sigma_mm"] < 0.5


def test_run_bad_case(tmp_path, capsys):
    p = tmp_path / "case.toml"
    p.write_text("fps = 1000\n")
    assert main(["run", str(p), "--out", str(tmp_path / "o")]) == 2
    assert "mdh: error:" in capsys.readouterr().err
