"""mdh validate's distance comparison: minimum value and its time against hand-made curves."""

import numpy as np
import pytest

from mdh_core.io.tables import DistanceRows
from mdh_core.pipeline.validate import MIN_TIME_TIE_MM
from mdh_core.pipeline.validate import compare_distances, format_report, tracked_algorithm


def _rows(frames, d_mm, fps=1000.0, obj="steering_wheel"):
    frames = np.asarray(frames)
    n = len(frames)
    return DistanceRows(frames, frames * 1000.0 / fps, np.array(["head"] * n, dtype=object),
                        np.array([obj] * n, dtype=object), np.asarray(d_mm, float),
                        np.zeros((n, 3)), np.zeros((n, 3)))


def test_sharp_minimum_time_error_in_frames():
    f = np.arange(100)
    truth = _rows(f, 10 + np.abs(f - 40.0))         # sharp V at frame 40
    est = _rows(f, 10.2 + np.abs(f - 43.0))         # 0.2 mm high, 3 frames late
    v = compare_distances(truth, est, fps=1000.0)["head/steering_wheel"]
    assert v["min_time_unique"] is True
    assert v["min_time_error_ms"] == pytest.approx(3.0) and v["min_time_error_frames"] == pytest.approx(3.0)
    assert v["min_error_mm"] == pytest.approx(0.2)
    assert v["distance_mm"]["rms"] == pytest.approx(np.sqrt(np.mean((0.2 + np.abs(f - 43.0) - np.abs(f - 40.0)) ** 2)))


def test_flat_minimum_is_a_window_and_the_error_is_to_the_window():
    f = np.arange(200)
    d_true = np.where(f < 50, 80 - f, 30.0)          # reaches 30 mm at frame 50, then rests there
    truth = _rows(f, d_true, obj="b_pillar")
    inside = _rows(f, np.where(f == 150, d_true - 0.01, d_true), obj="b_pillar")   # minimum at frame 150
    v = compare_distances(truth, inside, fps=1000.0)["head/b_pillar"]
    assert v["min_time_unique"] is False
    assert v["min_time_window_true_ms"] == [50.0, 199.0]
    assert v["min_time_error_ms"] == 0.0               # truth's argmin is frame 50: 100 frames away
    early = _rows(f, np.where(f == 44, 29.5, d_true), obj="b_pillar")               # 6 frames before it
    v = compare_distances(truth, early, fps=1000.0)["head/b_pillar"]
    assert v["min_time_error_frames"] == pytest.approx(-6.0)
    text = format_report({"distances": {"head/b_pillar": v}})
    assert "truth at its minimum from 50.0 to 199.0 ms" in text


def test_tie_tolerance_decides_uniqueness():
    f = np.arange(20)
    d = 5 + np.abs(f - 10.0)
    d[12] = 5 + 0.5 * MIN_TIME_TIE_MM                # a second frame practically at the minimum
    v = compare_distances(_rows(f, d), _rows(f, d), fps=1000.0)["head/steering_wheel"]
    assert v["min_time_unique"] is False and v["min_time_window_true_ms"] == [10.0, 12.0]
    assert v["min_time_error_ms"] == 0.0


def test_validate_names_the_algorithm_the_results_were_tracked_with(tmp_path):
    # results tracked from a case copy with another algorithm than the case folder's case.toml
    from types import SimpleNamespace
    case = SimpleNamespace(tracking=SimpleNamespace(algorithm="correlation_advanced"))
    (tmp_path / "tracking_report.json").write_text('{"cameras": {}, "algorithm": "quadrant_symmetry"}')
    assert tracked_algorithm(tmp_path, case) == "quadrant_symmetry"
    # an older report without the key (or none at all): the case's, marked as assumed
    (tmp_path / "tracking_report.json").write_text('{"cameras": {}}')
    assert tracked_algorithm(tmp_path, case) == "correlation_advanced (case.toml)"
    (tmp_path / "tracking_report.json").unlink()
    assert tracked_algorithm(tmp_path, case) == "correlation_advanced (case.toml)"
