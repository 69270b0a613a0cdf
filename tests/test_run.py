"""`mdh run` end to end on a tiny generated case with video, then `mdh validate`."""

import json

import cv2
import pytest
from PIL import Image

from mdh_core.cli import main
from mdh_core.io.case import load_case
from synthetic.fastcase import SynthSpec, make_case

OUTPUTS = ("tracks.csv", "poses.csv", "cameras.csv", "distances.csv", "min_distance.png",
           "animation.gif", "overlay.mp4", "summary.json", "tracking_qc.csv", "qc_residuals.png",
           "overlay_min_distance.png", "head_vertex_distance.npz")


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
    # ... and its 95 % interval contains the true minimum (truth/distances.csv of the generator)
    import numpy as np
    truth = np.genfromtxt(case.parent / "truth" / "distances.csv", delimiter=",", names=True, dtype=None,
                          encoding="utf-8")
    true_min = float(truth["distance_mm"][truth["object"] == "steering_wheel"].min())
    lo, hi = wheel["interval_mm"]
    assert lo == pytest.approx(wheel["min_distance_mm"] - 1.959964 * wheel["sigma_mm"])
    assert lo <= true_min <= hi, (lo, true_min, hi)
    # the QA table has a row per camera and tracked target, its rows counting tracks.csv's
    import csv
    with open(out / "tracking_qc.csv", newline="") as f:
        qc = list(csv.DictReader(f))
    with open(out / "tracks.csv", newline="") as f:
        tr = list(csv.DictReader(f))
    counts = {}
    for r in tr:
        counts[(r["camera"], r["target"])] = counts.get((r["camera"], r["target"]), 0) + 1
    assert {(r["camera"], r["target"]): int(r["rows_tracked"]) for r in qc} == counts
    report = json.loads((out / "tracking_report.json").read_text())
    assert report["algorithm"] == load_case(case).tracking.algorithm
    for cam, targets in report["cameras"].items():
        for tgt, ranges in targets.items():
            row = next(r for r in qc if (r["camera"], r["target"]) == (cam, tgt))
            assert int(row["frames_lost"]) >= 1 and ranges[0]["reason"] in row["lost_reasons"]


def test_run_bad_case(tmp_path, capsys):
    p = tmp_path / "case.toml"
    p.write_text("fps = 1000\n")
    assert main(["run", str(p), "--out", str(tmp_path / "o")]) == 2
    assert "mdh: error:" in capsys.readouterr().err


def test_run_parses_the_case_once_and_writes_each_output_once(case, tmp_path, monkeypatch):
    """The stages hand objects to each other: the case TOML is parsed once, and every output file
    is renamed into place exactly once (atomic writes end in ``os.replace``; the graph process is
    forked, so the renames are logged to a file, which forked children append to as well)."""
    import os
    import tomllib

    case_text = case.read_text(encoding="utf-8")
    parsed = []
    real_loads, real_replace = tomllib.loads, os.replace
    log_path = tmp_path / "renames.log"

    def loads(text, *a, **k):
        if text == case_text:
            parsed.append(1)
        return real_loads(text, *a, **k)

    def replace(src, dst, *a, **k):
        real_replace(src, dst, *a, **k)
        fd = os.open(log_path, os.O_WRONLY | os.O_CREAT | os.O_APPEND)
        os.write(fd, (os.fspath(dst) + "\n").encode())
        os.close(fd)

    monkeypatch.setattr(tomllib, "loads", loads)
    monkeypatch.setattr(os, "replace", replace)
    out = tmp_path / "results"
    assert main(["run", str(case), "--out", str(out), "--cfc", "60"]) == 0
    assert len(parsed) == 1
    renamed = [os.path.relpath(p, out) for p in log_path.read_text().split()]
    written = sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file())
    assert sorted(renamed) == written  # every file once, none written in place, none twice
    assert set(OUTPUTS) <= set(written)
