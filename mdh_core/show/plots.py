"""The distance-time graph ``min_distance.png`` of ``mdh distance``.

Uses matplotlib's object API (``Figure`` + Agg canvas, no pyplot state), so it works headless.
"""

import numpy as np

__all__ = ["curve_with_gaps", "plot_min_distance", "min_distance_figure"]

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
        ``filled`` ones as hollow diamonds (``rejected`` rows should not be given).
        ``sigma_mm``: the 1-sigma of each distance, drawn as a band ``d +- sigma``.
    out_png : path-like
        Written atomically (temporary file, then renamed).
    title : str, optional

    Returns
    -------
    dict str -> (min_distance_mm, time_ms_at_min)
        The minimum of every curve, as annotated.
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
    t_all = [np.asarray(c[1], dtype=float) for c in curves.values() if len(c[1])]
    t_mid = 0.5 * (np.nanmin(np.concatenate(t_all)) + np.nanmax(np.concatenate(t_all))) if t_all else 0.0
    for label, curve in curves.items():
        frame, time_ms, distance_mm = curve[:3]
        t, d = curve_with_gaps(frame, time_ms, distance_mm)
        if not np.any(np.isfinite(d)):
            continue
        k = int(np.nanargmin(d))
        minima[label] = (float(d[k]), float(t[k]))
        text = f"min {d[k]:.2f} mm at {t[k]:.1f} ms"
        (line,) = ax.plot(t, d, lw=1.6, label=f"{label} ({text})")
        colour = line.get_color()
        ax.plot([t[k]], [d[k]], "o", ms=8, mfc="none", mew=2, color=colour)
        if len(curve) > 4 and curve[4] is not None:
            _, s = curve_with_gaps(frame, time_ms, curve[4])
            if np.any(np.isfinite(s)):
                ok = np.isfinite(s) & np.isfinite(d)
                band = ax.fill_between(t, d - s, d + s, where=ok, color=colour, alpha=BAND_ALPHA, lw=0,
                                       label=f"{label}: \u00b11 \u03c3")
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
        lowest = min(v[0] for v in minima.values())
        ax.axhline(0.0, color="0.3", lw=0.8, ls="--")
        top = ax.get_ylim()[1]
        ax.set_ylim(min(0.0, lowest) - 0.05 * (top - min(0.0, lowest)), top)
    ax.set_xlabel("time (ms)")
    ax.set_ylabel("minimum distance (mm)")
    ax.set_title(title or "Minimum distance")
    ax.grid(True, alpha=0.3)
    if minima:
        ax.legend(loc="best")
    fig.tight_layout()
    return fig, minima
