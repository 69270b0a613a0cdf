"""The distance-time graph ``min_distance.png`` of ``mdh distance``.

Uses matplotlib's object API (``Figure`` + Agg canvas, no pyplot state), so it works headless.
"""

import numpy as np

from mdh_core.distance.minima import series_minimum

__all__ = ["curve_with_gaps", "plot_min_distance", "min_distance_figure", "plot_qc_residuals",
           "qc_residuals_figure"]

#: Figure size (inches) and resolution (dots per inch) of min_distance.png.
FIGSIZE_IN = (9.0, 5.0)
DPI = 120
#: Opacity of the 1-sigma band around each distance curve.
BAND_ALPHA = 0.2
#: Marker size (points) of the flagged (suspect, filled) frames.
FLAG_MARKER_PT = 5


def curve_with_gaps(frame, time_ms, distance_mm):
    """Sort a curve by frame and insert NaN where frames are missing, so the line breaks.

    Parameters
    ----------
    frame : array-like of int, shape (N,)
    time_ms, distance_mm : array-like, shape (N,)

    Returns
    -------
    time_ms, distance_mm : ndarray, shape (N + number of gaps,)
        A NaN distance (at the mid time) is inserted between two frames more than 1 apart.
    """
    frame = np.asarray(frame, dtype=np.int64)
    order = np.argsort(frame, kind="stable")
    frame = frame[order]
    t = np.asarray(time_ms, dtype=float)[order]
    d = np.asarray(distance_mm, dtype=float)[order]
    gaps = np.flatnonzero(np.diff(frame) > 1) + 1
    t = np.insert(t, gaps, 0.5 * (t[gaps - 1] + t[gaps]) if len(gaps) else [])
    d = np.insert(d, gaps, np.nan)
    return t, d


def plot_min_distance(curves, out_png, title=None):
    """Plot minimum distance against time, one line per object, and mark each minimum.

    Parameters
    ----------
    curves : dict str -> (frame (N,), time_ms (N,), distance_mm (N,)[, status (N,)[, sigma_mm (N,)]])
        One curve per object (label -> data). Frames missing from ``frame`` become gaps in
        the line, not zeros. ``status``: ``suspect`` frames are drawn as hollow squares,
        ``filled`` ones as hollow diamonds (``rejected`` rows should not be given). The marked
        minimum is over the measured (``ok``, ``suspect``) points; a ``filled`` point below it is
        marked and named in the label beside it (:mod:`mdh_core.distance.minima`).
        ``sigma_mm``: the 1-sigma of each distance, drawn as a band ``d +- sigma``.
    out_png : path-like
        Written atomically (temporary file, then renamed).
    title : str, optional

    Returns
    -------
    dict str -> (min_distance_mm, time_ms_at_min)
        The minimum of every curve, as annotated (a measured frame's, unless the curve has only
        filled ones).
    """
    from mdh_core.io.tables import atomic_output_path

    fig, minima = min_distance_figure(curves, title)
    with atomic_output_path(out_png) as tmp:
        fig.savefig(tmp, format="png")
    return minima


def min_distance_figure(curves, title=None):
    """The figure of :func:`plot_min_distance`, not saved: ``(matplotlib Figure, minima)``."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=FIGSIZE_IN, dpi=DPI)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    minima = {}
    lows = []          # each curve's lowest point (a filled one may be below its minimum)
    t_all = [np.asarray(c[1], dtype=float) for c in curves.values() if len(c[1])]
    t_mid = 0.5 * (np.nanmin(np.concatenate(t_all)) + np.nanmax(np.concatenate(t_all))) if t_all else 0.0
    for label, curve in curves.items():
        frame, time_ms, distance_mm = curve[:3]
        t, d = curve_with_gaps(frame, time_ms, distance_mm)
        if not np.any(np.isfinite(d)):
            continue
        # the marked minimum is a measured frame's; a lower filled frame gets its own label
        # (mdh_core.distance.minima)
        st_sorted = None
        if len(curve) > 3 and curve[3] is not None:
            st_sorted = np.asarray(curve[3], dtype=object)[np.argsort(np.asarray(frame), kind="stable")]
            st_sorted = np.insert(st_sorted, np.flatnonzero(np.diff(np.sort(np.asarray(frame))) > 1) + 1, "gap")
        k, k_filled = series_minimum(d, st_sorted)
        minima[label] = (float(d[k]), float(t[k]))
        lows.append(float(np.nanmin(d)))
        sig = np.nan
        if len(curve) > 4 and curve[4] is not None:
            _, s_all = curve_with_gaps(frame, time_ms, curve[4])
            sig = s_all[k]
        pm = f" \u00b1 {sig:.2f}" if np.isfinite(sig) else ""
        text = f"min {d[k]:.2f}{pm} mm at {t[k]:.1f} ms"
        if st_sorted is not None and st_sorted[k] == "filled":
            text += " (filled, not measured)"
        (line,) = ax.plot(t, d, lw=1.6, label=f"{label} ({text})")
        colour = line.get_color()
        ax.plot([t[k]], [d[k]], "o", ms=8, mfc="none", mew=2, color=colour)
        if k_filled is not None:      # a filled frame below the measured minimum: named beside it
            ftext = f"filled frame {d[k_filled]:.2f} mm at {t[k_filled]:.1f} ms (not measured)"
            ax.plot([t[k_filled]], [d[k_filled]], "D", ms=8, mfc="none", mew=2, color=colour,
                    label=f"{label}: {ftext}")
            fright = t[k_filled] <= t_mid
            ax.annotate(ftext, (t[k_filled], d[k_filled]), xytext=(14 if fright else -14, -18),
                        textcoords="offset points", ha="left" if fright else "right", va="top",
                        color=colour, fontsize=9, fontstyle="italic",
                        bbox=dict(boxstyle="round,pad=0.2", fc="white", ec="none", alpha=0.85),
                        arrowprops=dict(arrowstyle="-", color=colour))
        if len(curve) > 4 and curve[4] is not None:
            _, s = curve_with_gaps(frame, time_ms, curve[4])
            if np.any(np.isfinite(s)):
                ok = np.isfinite(s) & np.isfinite(d)
                band = ax.fill_between(t, d - s, d + s, where=ok, color=colour, alpha=BAND_ALPHA, lw=0,
                                       label=f"{label}: \u00b11\u03c3 band")
                band.set_gid("sigma_band")
        if len(curve) > 3:   # flagged poses: hollow markers (suspect squares, filled diamonds)
            st = np.asarray(curve[3], dtype=object)
            for which, marker in (("suspect", "s"), ("filled", "D")):
                m = st == which
                if m.any():
                    ax.plot(np.asarray(time_ms, float)[m], np.asarray(distance_mm, float)[m], marker,
                            ms=FLAG_MARKER_PT, mfc="none", mew=1.2, ls="none", color=colour,
                            label=f"{label}: {which} ({int(m.sum())})")
        right = t[k] <= t_mid  # keep the label inside the axes
        ax.annotate(text, (t[k], d[k]), xytext=(14 if right else -14, 34),
                    textcoords="offset points", ha="left" if right else "right", va="bottom",
                    color=line.get_color(), fontsize=10, fontweight="bold",
                    bbox=dict(boxstyle="round,pad=0.2", fc="white", ec="none", alpha=0.85),
                    arrowprops=dict(arrowstyle="-", color=line.get_color()))
    if minima:
        lowest = min(lows)
        ax.axhline(0.0, color="0.3", lw=0.8, ls="--")
        top = ax.get_ylim()[1]
        ax.set_ylim(min(0.0, lowest) - 0.05 * (top - min(0.0, lowest)), top)
    ax.set_xlabel("time (ms)")
    ax.set_ylabel("minimum distance (mm)")
    ax.set_title(title or "Minimum distance")
    ax.grid(True, alpha=0.3)
    if minima:
        # below the axes: inside them the legend hid a minimum's label (the lowest curve's, at its
        # minimum, where the eye looks first)
        n_entries = len(ax.get_legend_handles_labels()[1])
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=min(3, max(1, (n_entries + 1) // 2)),
                  fontsize=8, frameon=False)
    fig.tight_layout()
    return fig, minima


#: qc_residuals.png: width (inches), height per target row and per panel's frame (inches).
QC_WIDTH_IN = 11.0
QC_ROW_IN = 0.16
QC_PANEL_EXTRA_IN = 1.0
#: Colour (RGB 0..1) of cells with nothing known (no row, not lost: e.g. the target not in view).
QC_EMPTY_RGB = (1.0, 1.0, 1.0)


def _qc_rgb(residual_px, state):
    """RGB image (T, F, 3) of one heat map panel: residual classes, outliers, unsolved, lost."""
    from mdh_core.show import qc

    img = np.empty(state.shape + (3,))
    img[:] = QC_EMPTY_RGB
    r = np.nan_to_num(residual_px, nan=np.inf)
    for colour, m in ((qc.GOOD_RGB, (state == 1) & (r < qc.RESIDUAL_GOOD_PX)),
                      (qc.FAIR_RGB, (state == 1) & (r >= qc.RESIDUAL_GOOD_PX) & (r < qc.RESIDUAL_FAIR_PX)),
                      (qc.BAD_RGB, (state == 1) & (r >= qc.RESIDUAL_FAIR_PX)),
                      (qc.UNSOLVED_RGB, state == 2), (qc.OUTLIER_RGB, state == 3), (qc.LOST_RGB, state == 4)):
        img[m] = np.asarray(colour, float) / 255.0
    return img


def qc_residuals_figure(panels, title=None):
    """The figure of :func:`plot_qc_residuals`, not saved.

    Parameters
    ----------
    panels : list of dict
        One per camera: ``camera`` (str), ``targets`` (list of ``(owner, target)``), ``frames``
        (F,) case frames, ``time_ms`` (F,), ``residual_px`` (T, F), ``state`` (T, F) as
        :func:`mdh_core.show.qc.residual_grid` gives them, and optionally ``outlier_px`` (the
        solver's rejection threshold, px, for the key; the first panel's counts).
    title : str, optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

    from mdh_core.show import qc
    from mdh_core.solve.pose import OUTLIER_RESIDUAL_PX

    panels = [p for p in panels if len(p["targets"])] or panels[:1]
    outlier_px = float(panels[0].get("outlier_px", OUTLIER_RESIDUAL_PX)) if panels else OUTLIER_RESIDUAL_PX
    heights = [max(len(p["targets"]), 2) * QC_ROW_IN + QC_PANEL_EXTRA_IN for p in panels]
    fig = Figure(figsize=(QC_WIDTH_IN, sum(heights) + 1.0), dpi=DPI)
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(panels), 1, squeeze=False, gridspec_kw={"height_ratios": heights})[:, 0]
    for ax, p in zip(axes, panels):
        t = np.asarray(p["time_ms"], float)
        state = np.asarray(p["state"])
        if len(t) and state.size:
            dt = float(np.median(np.diff(t))) if len(t) > 1 else 1.0
            ax.imshow(_qc_rgb(np.asarray(p["residual_px"], float), state), aspect="auto", interpolation="nearest",
                      extent=(t[0] - dt / 2, t[-1] + dt / 2, len(p["targets"]) - 0.5, -0.5))
        ax.set_yticks(range(len(p["targets"])))
        ax.set_yticklabels([f"{o}/{tg}" for o, tg in p["targets"]], fontsize=7)
        owners = [o for o, _ in p["targets"]]
        for k in range(1, len(owners)):
            if owners[k] != owners[k - 1]:
                ax.axhline(k - 0.5, color="k", lw=1.0)
        ax.set_ylabel("owner/target")
        ax.set_title(f"camera {p['camera']}: reprojection residual after the solve", fontsize=10)
        ax.set_xlabel("time (ms)")
    legend = [Patch(color=np.asarray(qc.GOOD_RGB) / 255, label=f"< {qc.RESIDUAL_GOOD_PX:g} px"),
              Patch(color=np.asarray(qc.FAIR_RGB) / 255, label=f"< {qc.RESIDUAL_FAIR_PX:g} px"),
              Patch(color=np.asarray(qc.BAD_RGB) / 255, label=f"\u2265 {qc.RESIDUAL_FAIR_PX:g} px"),
              Patch(color=np.asarray(qc.OUTLIER_RGB) / 255,
                    label=f"outlier (> {outlier_px:.2g} px or pose rejected)"),
              Patch(color=np.asarray(qc.UNSOLVED_RGB) / 255, label="tracked, pose not solved / filled"),
              Patch(color=np.asarray(qc.LOST_RGB) / 255, label="lost"),
              Patch(facecolor=QC_EMPTY_RGB, edgecolor="0.6", label="no row (not in view)")]
    fig.legend(handles=legend, loc="lower center", ncol=4, fontsize=8, frameon=False)
    fig.suptitle(title or "Tracking QA: residual per target and frame")
    fig.tight_layout(rect=(0, 0.5 / (sum(heights) + 1.0), 1, 1))
    return fig


def plot_qc_residuals(panels, out_png, title=None):
    """Write ``qc_residuals.png``: per camera a heat map of targets x time, colour = residual class.

    Parameters
    ----------
    panels : list of dict
        As :func:`qc_residuals_figure` takes them.
    out_png : path-like
        Written atomically.
    title : str, optional

    Returns
    -------
    int
        Panels drawn.
    """
    from mdh_core.io.tables import atomic_output_path

    fig = qc_residuals_figure(panels, title)
    with atomic_output_path(out_png) as tmp:
        fig.savefig(tmp, format="png")
    return len(fig.axes)
