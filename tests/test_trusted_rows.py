"""Derived results use only trustworthy poses (issue 16): rejected rows never count, a filled row
is never the reported minimum without saying so, and neither spikes the kinematics."""

from types import SimpleNamespace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mdh_core.batch.summary import SUMMARY_COLUMNS, summary_rows
from mdh_core.crashlab.cfc import filter_distance_rows
from mdh_core.crashlab.isomme import distance_channels
from mdh_core.crashlab.kinematics import (
    kinematics_table,
    read_kinematics_csv,
    write_kinematics_csv,
)
from mdh_core.distance.minima import series_minimum
from mdh_core.geometry.transforms import transform_from
from mdh_core.io.tables import DistanceRows, PoseTrack
from mdh_core.pipeline.outputs import cfc_filtered_poses
from mdh_core.pipeline.summary import format_summary, objects_summary
from mdh_core.pipeline.validate import compare_distances
from mdh_core.show.plots import min_distance_figure

FPS = 1000.0
N = 60
BAD = 30          # the frame that is corrupted (rejected) or bridged (filled)


def _rows(status, distance_mm):
    n = len(distance_mm)
    fr = np.arange(n)
    return DistanceRows(fr, fr * 1000.0 / FPS, np.full(n, "head", dtype=object), np.full(n, "wheel", dtype=object),
                        np.asarray(distance_mm, float), np.zeros((n, 3)), np.tile([0.0, 0.0, 1.0], (n, 1)),
                        status=np.asarray(status, dtype=object))


def _parabola():
    """Distances with their true minimum 20 mm at frame 40; frame BAD made the lowest of all."""
    d = 20.0 + 0.01 * (np.arange(N) - 40.0) ** 2
    d[BAD] = 5.0
    return d


def test_series_minimum_rules():
    d = np.array([9.0, 3.0, 1.0, 4.0, np.nan, 2.0])
    assert series_minimum(d) == (2, None)
    st = np.array(["ok", "suspect", "rejected", "ok", "ok", "filled"], dtype=object)
    # rejected frame 2 never counts; filled frame 5 (2 mm) is below the measured 3 mm: reported beside it
    assert series_minimum(d, st) == (1, 5)
    st[5] = "ok"
    assert series_minimum(d, st) == (5, None)
    # only filled and rejected rows: the filled minimum, itself flagged by its status
    assert series_minimum(d, ["rejected", "filled", "rejected", "filled", "ok", "rejected"]) == (1, None)
    assert series_minimum(d, ["rejected"] * 4 + ["ok", "rejected"]) == (None, None)   # only NaN left


@pytest.mark.parametrize("which", ["rejected", "filled"])
def test_summary_plot_and_validation_minimum_leave_out_the_untrusted_frame(which):
    d = _parabola()
    st = np.full(N, "ok", dtype=object)
    st[BAD] = which
    rows = _rows(st, d)
    T = np.tile(np.eye(4), (N, 1, 1))
    body = PoseTrack("head", np.arange(N), T, np.arange(N) * 1.0, {"status": st})
    solution = SimpleNamespace(bodies=[body], covariances={"head": np.tile(np.eye(6) * 1e-4, (N, 1, 1))})
    s = objects_summary(rows, solution)["wheel"]
    assert s["frame"] == 40 and s["min_distance_mm"] == pytest.approx(20.0, abs=1e-12) and s["status"] == "ok"
    if which == "filled":
        assert s["filled_min"] == {"min_distance_mm": 5.0, "frame": BAD, "time_ms": BAD * 1.0}
    else:
        assert s["filled_min"] is None
    # mdh batch's summary.csv row says the same: the measured minimum, its status, the filled one beside it
    row = summary_rows("case", {"objects": {"wheel": s}, "bodies": {}, "cameras": {}})[0]
    assert row["min_distance_mm"] == pytest.approx(20.0) and row["min_frame"] == 40 and row["min_status"] == "ok"
    assert (row["filled_min_distance_mm"], row["filled_min_frame"]) == ((5.0, BAD) if which == "filled" else (None, None))
    assert {"min_status", "filled_min_distance_mm", "filled_min_frame"} <= set(SUMMARY_COLUMNS)
    text = format_summary({"objects": {"wheel": s}, "cameras": {}, "bodies": {}, "timings_s": {}}, "out")
    assert ("a filled (not measured) frame is lower: 5.00 mm" in text) == (which == "filled")
    # the graph marks the measured minimum; a lower filled frame is named beside it
    fig, minima = min_distance_figure({"wheel": (rows.frame[st != "rejected"], rows.time_ms[st != "rejected"],
                                                 d[st != "rejected"], st[st != "rejected"])})
    assert minima["wheel"] == pytest.approx((20.0, 40.0))
    labels = fig.axes[0].get_legend_handles_labels()[1]
    assert any("min 20.00 mm at 40.0 ms" in lab for lab in labels)
    assert any("filled frame 5.00 mm at 30.0 ms (not measured)" in lab for lab in labels) == (which == "filled")
    # mdh validate judges the minimum the summary reports
    truth = _rows(np.full(N, "ok", dtype=object), 20.0 + 0.01 * (np.arange(N) - 40.0) ** 2)
    v = compare_distances(truth, rows, FPS)["head/wheel"]
    assert v["min_est_mm"] == pytest.approx(20.0) and v["min_error_mm"] == pytest.approx(0.0, abs=1e-12)


def test_summary_of_a_series_with_only_filled_frames_says_so():
    st = np.array(["filled"] * 5, dtype=object)
    rows = _rows(st, [5.0, 4.0, 3.0, 4.0, 5.0])
    body = PoseTrack("head", np.arange(5), np.tile(np.eye(4), (5, 1, 1)), np.arange(5) * 1.0, {"status": st})
    s = objects_summary(rows, SimpleNamespace(bodies=[body], covariances={"head": np.tile(np.eye(6), (5, 1, 1))}))
    assert s["wheel"]["status"] == "filled" and s["wheel"]["frame"] == 2 and s["wheel"]["filled_min"] is None
    text = format_summary({"objects": s, "cameras": {}, "bodies": {}, "timings_s": {}}, "out")
    assert "a filled frame: not measured" in text


def _poses():
    """A head accelerating smoothly (analytic), 1 kHz; frame BAD displaced by 8 mm."""
    t_s = np.arange(N) / FPS
    xyz = np.column_stack([100.0 * np.sin(2 * np.pi * 8.0 * t_s), 5e3 * t_s ** 2, -700.0 + 0 * t_s])
    R = Rotation.from_rotvec(np.outer(0.3 * np.sin(2 * np.pi * 5.0 * t_s), [0, 0, 1.0])).as_matrix()
    T = transform_from(R, xyz)
    T_bad = T.copy()
    T_bad[BAD, :3, 3] += [8.0, 0.0, 0.0]
    return T, T_bad, t_s * 1000.0


def test_kinematics_leave_a_rejected_pose_out():
    """A rejected 8 mm outlier: the acceleration equals that of the series with the frame missing
    (to 1e-9 m/s^2), the row is NaN; without the status the outlier spikes it by > 100 g."""
    T, T_bad, t_ms = _poses()
    fr = np.arange(N)
    st = np.full(N, "ok", dtype=object)
    st[BAD] = "rejected"
    got = kinematics_table(T_bad, t_ms, fr, cfc=None, status=st)
    keep = fr != BAD
    gap = kinematics_table(T[keep], t_ms[keep], fr[keep], cfc=None)
    np.testing.assert_allclose(got["a_res_m_s2"][keep], gap["a_res_m_s2"], rtol=0, atol=1e-9)
    assert np.isnan(got["a_res_m_s2"][BAD]) and got["status"][BAD] == "rejected"
    spiked = kinematics_table(T_bad, t_ms, fr, cfc=None)
    assert np.nanmax(spiked["a_res_g"]) > np.nanmax(got["a_res_g"]) + 100.0
    # CFC-filtered too (the filter would spread the outlier over its neighbours)
    got180 = kinematics_table(T_bad, t_ms, fr, cfc=180, status=st)
    gap180 = kinematics_table(T[keep], t_ms[keep], fr[keep], cfc=180)
    np.testing.assert_allclose(got180["a_res_m_s2"][keep], gap180["a_res_m_s2"], rtol=0, atol=1e-9)


def test_kinematics_use_filled_poses_and_flag_them(tmp_path):
    """A filled pose is used (the run is not split) and its row says filled, also in the file."""
    T, _, t_ms = _poses()
    st = np.full(N, "ok", dtype=object)
    st[BAD] = "filled"
    got = kinematics_table(T, t_ms, cfc=180, status=st)
    ref = kinematics_table(T, t_ms, cfc=180)
    np.testing.assert_array_equal(got["a_res_m_s2"], ref["a_res_m_s2"])
    p = tmp_path / "kinematics_cfc180.csv"
    write_kinematics_csv(p, got)
    back = read_kinematics_csv(p)
    assert list(back["status"]).count("filled") == 1 and back["status"][BAD] == "filled"


def test_filtered_outputs_and_isomme_leave_rejected_rows_out():
    d = _parabola()
    st = np.full(N, "ok", dtype=object)
    st[BAD] = "rejected"
    rows = _rows(st, d)
    f = filter_distance_rows(rows, FPS, 180)
    keep = np.arange(N) != BAD
    ref = filter_distance_rows(_rows(np.full(N - 1, "ok", dtype=object), d[keep]), FPS, 180)
    assert np.isnan(f.distance_mm[BAD])
    # two runs (the rejected frame splits the series), each filtered on its own
    ref_a = filter_distance_rows(_rows(np.full(BAD, "ok", dtype=object), d[:BAD]), FPS, 180)
    np.testing.assert_allclose(f.distance_mm[:BAD], ref_a.distance_mm, rtol=0, atol=1e-12)
    assert not np.allclose(f.distance_mm[keep], ref.distance_mm)    # not one series bridged over it
    ch = distance_channels(rows, FPS)[0]
    assert np.isnan(ch.values[BAD]) and np.isfinite(np.delete(ch.values, BAD)).all()
    _, T_bad, t_ms = _poses()
    body = PoseTrack("head", np.arange(N), T_bad, t_ms, {"status": st})
    (fp,) = cfc_filtered_poses([body], 180)
    assert BAD not in fp.frame and len(fp) == N - 1


def test_a_minimum_on_a_suspect_pose_names_the_ok_frames_minimum():
    """The minimum is over ok and suspect frames; when it falls on a suspect one, the summary says so
    and gives the minimum over the ok frames beside it (brute force: the smallest ok value)."""
    d = _parabola()
    st = np.full(N, "ok", dtype=object)
    st[BAD] = "suspect"
    st[41] = "suspect"
    rows = _rows(st, d)
    body = PoseTrack("head", np.arange(N), np.tile(np.eye(4), (N, 1, 1)), np.arange(N) * 1.0, {"status": st})
    solution = SimpleNamespace(bodies=[body], covariances={"head": np.tile(np.eye(6) * 1e-4, (N, 1, 1))})
    s = objects_summary(rows, solution)["wheel"]
    assert s["frame"] == BAD and s["status"] == "suspect" and s["min_distance_mm"] == 5.0
    ok = st == "ok"
    j = int(np.flatnonzero(ok)[np.argmin(d[ok])])
    assert s["ok_min"] == {"min_distance_mm": float(d[j]), "frame": j, "time_ms": j * 1.0} and j == 40
    text = format_summary({"objects": {"wheel": s}, "cameras": {}, "bodies": {}, "timings_s": {}}, "out")
    assert "(frame 30, a suspect pose)" in text and "over the ok frames alone: 20.00 mm at 40.0 ms (frame 40)" in text
    # mdh batch's summary.csv row carries it too
    row = summary_rows("case", {"objects": {"wheel": s}, "bodies": {}, "cameras": {}})[0]
    assert row["min_status"] == "suspect" and row["min_frame"] == BAD
    assert (row["ok_min_distance_mm"], row["ok_min_frame"]) == (float(d[j]), j)
    assert {"ok_min_distance_mm", "ok_min_frame"} <= set(SUMMARY_COLUMNS)
    st[BAD] = "ok"                          # the minimum on an ok frame: nothing beside it
    s = objects_summary(_rows(st, d), SimpleNamespace(bodies=[PoseTrack("head", np.arange(N), np.tile(np.eye(4), (N, 1, 1)),
                                                                         np.arange(N) * 1.0, {"status": st})],
                                                      covariances=solution.covariances))["wheel"]
    assert s["ok_min"] is None and s["status"] == "ok"
    row = summary_rows("case", {"objects": {"wheel": s}, "bodies": {}, "cameras": {}})[0]
    assert (row["ok_min_distance_mm"], row["ok_min_frame"]) == (None, None)
