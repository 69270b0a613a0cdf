"""The distance-time graph: gaps for missing frames, minima, a readable PNG."""

import numpy as np
import pytest

from mdh_core.show.plots import curve_with_gaps, plot_min_distance


def test_missing_frames_become_nan_breaks_not_zeros():
    frame = np.array([5, 0, 1, 2, 6, 9])
    t = frame * 0.25
    d = frame + 10.0
    tt, dd = curve_with_gaps(frame, t, d)
    # sorted; a NaN between 2|5 and between 6|9; no zeros invented
    np.testing.assert_allclose(dd, [10, 11, 12, np.nan, 15, 16, np.nan, 19])
    np.testing.assert_allclose(tt[[0, 1, 2, 4, 5, 7]], [0, 0.25, 0.5, 1.25, 1.5, 2.25])
    assert tt[3] == pytest.approx(0.875) and tt[6] == pytest.approx(1.875)
    assert not np.any(dd == 0)


def test_plot_marks_minima_and_writes_png(tmp_path):
    import matplotlib.image as mpimg
    frame = np.arange(0, 200)
    keep = (frame < 80) | (frame > 90)  # a gap
    t = frame * 0.5
    curves = {"steering_wheel": (frame[keep], t[keep], (30 + 0.01 * (frame - 120.0) ** 2)[keep]),
              "a_pillar": (frame, t, 50 - 0.1 * frame)}
    out = tmp_path / "out" / "min_distance.png"
    minima = plot_min_distance(curves, out, title="test")
    assert minima["steering_wheel"] == pytest.approx((30.0, 60.0))
    assert minima["a_pillar"] == pytest.approx((50 - 19.9, 99.5))
    img = mpimg.imread(out)
    assert img.shape[0] >= 500 and img.shape[1] >= 1000  # 9x5 in at 120 dpi
    assert [p.name for p in out.parent.iterdir()] == ["min_distance.png"]  # no temp file left


def test_plot_with_zero_and_all_nan_curve(tmp_path):
    curves = {"part": ([0, 1, 2], [0.0, 1.0, 2.0], [3.0, 0.0, 2.0]),
              "never_seen": ([0, 1], [0.0, 1.0], [np.nan, np.nan])}
    minima = plot_min_distance(curves, tmp_path / "p.png")
    assert minima == {"part": (0.0, 1.0)}
    assert (tmp_path / "p.png").stat().st_size > 5000


def _curves():
    frame = np.arange(0, 120)
    return {"steering_wheel": (frame, frame * 0.5, 20 + 0.01 * (frame - 60.0) ** 2)}


@pytest.mark.parametrize("start", [True, False])
def test_plot_process_draws_the_same_png_as_in_process(tmp_path, start):
    import matplotlib.image as mpimg

    from mdh_core.show.plotproc import PlotProcess

    ref = tmp_path / "ref.png"
    plot_min_distance(_curves(), ref, title="t")
    out = tmp_path / "out.png"
    with PlotProcess(start=start) as plotter:
        assert (plotter.process is not None) == start
        minima = plotter.plot_min_distance(_curves(), out, title="t")
    assert minima["steering_wheel"] == pytest.approx((20.0, 30.0))
    np.testing.assert_array_equal(mpimg.imread(out), mpimg.imread(ref))
    assert plotter.process is None  # stopped on leaving the block


def test_plot_process_reraises_errors_and_survives_a_dead_process(tmp_path):
    from mdh_core.show.plotproc import PlotProcess

    with PlotProcess() as plotter:
        with pytest.raises(TypeError):  # a bad argument fails in the process, raised here
            plotter.plot_min_distance({"x": (1, 2, 3)}, tmp_path / "bad.png")
        plotter.process.kill()
        plotter.process.join()
        out = tmp_path / "after_kill.png"
        plotter.plot_min_distance(_curves(), out)  # drawn in this process instead
        assert out.is_file()


def test_plot_process_that_hangs_is_stopped_and_the_graph_drawn_here(tmp_path, monkeypatch):
    import os
    import signal

    from mdh_core.show import plotproc

    monkeypatch.setattr(plotproc, "PLOT_TIMEOUT_S", 0.5)
    with plotproc.PlotProcess() as plotter:
        os.kill(plotter.process.pid, signal.SIGSTOP)  # stuck: never answers
        proc = plotter.process
        out = tmp_path / "p.png"
        plotter.plot_min_distance(_curves(), out)
        assert out.is_file() and plotter.process is None and not proc.is_alive()


def test_plot_draws_the_sigma_band_and_hollow_flagged_markers():
    from matplotlib.collections import PolyCollection

    from mdh_core.show.plots import min_distance_figure

    frame = np.arange(0, 50)
    t = frame * 1.0
    d = 40 + 0.05 * (frame - 25.0) ** 2
    s = np.full(50, 2.0)
    s[30:] = 5.0
    st = np.full(50, "ok", dtype=object)
    st[10], st[20] = "suspect", "filled"
    fig, minima = min_distance_figure({"wheel": (frame, t, d, st, s)})
    ax = fig.axes[0]
    bands = [c for c in ax.collections if isinstance(c, PolyCollection) and c.get_gid() == "sigma_band"]
    assert len(bands) == 1
    v = np.concatenate([p.vertices for p in bands[0].get_paths()])
    # the band's edges are d - s and d + s (at t = 40 ms: d = 51.25, s = 5)
    at40 = v[np.isclose(v[:, 0], 40.0)][:, 1]
    assert at40.min() == pytest.approx(51.25 - 5.0) and at40.max() == pytest.approx(51.25 + 5.0)
    at5 = v[np.isclose(v[:, 0], 5.0)][:, 1]
    assert at5.min() == pytest.approx(60.0 - 2.0) and at5.max() == pytest.approx(60.0 + 2.0)
    flagged = {ln.get_label().split(": ")[1].split(" ")[0]: ln for ln in ax.lines if ": " in ln.get_label()}
    assert set(flagged) == {"suspect", "filled"}
    for name, ln in flagged.items():
        assert ln.get_markerfacecolor() == "none"            # hollow
        assert list(ln.get_xdata()) == [10.0 if name == "suspect" else 20.0]
    assert "\u00b1 2.00 mm" in ax.get_legend().get_texts()[0].get_text()
    # no sigma: no band
    fig, _ = min_distance_figure({"wheel": (frame, t, d, st)})
    assert not [c for c in fig.axes[0].collections if c.get_gid() == "sigma_band"]
