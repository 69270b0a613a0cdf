"""The tables the ``mdh batch`` driver writes: ``summary.csv`` (cases) and ``sweep.csv`` (points).

Cells: floats with 10 significant digits, None/NaN empty, booleans 0/1, sequences joined by
``x``; one header row, ``\\n`` line ends.
"""

from __future__ import annotations

import csv
import math

__all__ = ["SUMMARY_COLUMNS", "summary_rows", "failed_row", "sweep_row", "write_csv"]

#: ``summary.csv`` columns, in order.
SUMMARY_COLUMNS = (
    "case", "status", "body", "object", "min_distance_mm", "min_time_ms", "min_frame", "sigma_mm",
    "frames_solved", "median_rms_px", "mean_quality", "lost_target_frames", "reused", "seconds",
    "error", "min_status", "filled_min_distance_mm", "filled_min_frame", "ok_min_distance_mm", "ok_min_frame",
)


def _fmt(v):
    """CSV cell: floats with 10 significant digits, None/NaN empty, booleans as 0/1."""
    if v is None:
        return ""
    if isinstance(v, bool):
        return str(int(v))
    if isinstance(v, float):
        return "" if not math.isfinite(v) else f"{v:.10g}"
    if isinstance(v, (list, tuple)):
        return "x".join(_fmt(x) for x in v)
    return str(v)


def write_csv(path, columns, rows):
    """Write ``rows`` (dicts) as a CSV table with ``columns`` (atomically).

    Parameters
    ----------
    path : path-like
    columns : sequence of str
        The header; a row's missing keys are empty cells.
    rows : iterable of dict
    """
    from mdh_core.io.tables import atomic_write

    with atomic_write(path) as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(columns)
        for r in rows:
            w.writerow([_fmt(r.get(c)) for c in columns])



def summary_rows(name, summary, reused=False, seconds=None):
    """``summary.csv`` rows of one case: one per object (or one row without objects).

    ``mean_quality`` is the row-weighted mean tracking quality over the cameras,
    ``lost_target_frames`` their sum (empty when unknown), ``median_rms_px`` and
    ``frames_solved`` the body's. ``min_status`` is the pose status of the minimum's frame
    (``ok``/``suspect``; ``filled`` only when the series has no measured frame) and
    ``filled_min_*`` a gap-filled frame lower than the minimum (reported beside it, never as it);
    ``ok_min_*``, when the minimum's frame is ``suspect``, the minimum over the ``ok`` frames alone
    (``summary.json``'s ``ok_min``; empty otherwise).
    """
    rows_q = [(c["rows"], c["mean_quality"]) for c in summary.get("cameras", {}).values()
              if c.get("mean_quality") is not None and c.get("rows")]
    n_q = sum(n for n, _ in rows_q)
    mean_q = sum(n * q for n, q in rows_q) / n_q if n_q else None
    lost = [c.get("lost_target_frames") for c in summary.get("cameras", {}).values()]
    lost = None if not lost or any(v is None for v in lost) else int(sum(lost))
    common = {"case": name, "status": "ok", "mean_quality": mean_q, "lost_target_frames": lost,
              "reused": reused, "seconds": seconds}
    objs = summary.get("objects", {})
    if not objs:
        body = next(iter(summary.get("bodies", {})), None)
        b = summary.get("bodies", {}).get(body, {})
        return [dict(common, body=body, frames_solved=b.get("frames_solved"), median_rms_px=b.get("median_rms_px"))]
    out = []
    for obj, v in objs.items():
        b = summary.get("bodies", {}).get(v["body"], {})
        filled = v.get("filled_min") or {}
        ok_min = v.get("ok_min") or {}
        out.append(dict(common, body=v["body"], object=obj, min_distance_mm=v["min_distance_mm"],
                        min_time_ms=v["time_ms"], min_frame=v["frame"], sigma_mm=v.get("sigma_mm"),
                        frames_solved=b.get("frames_solved"), median_rms_px=b.get("median_rms_px"),
                        min_status=v.get("status"),
                        filled_min_distance_mm=filled.get("min_distance_mm"),
                        filled_min_frame=filled.get("frame"),
                        ok_min_distance_mm=ok_min.get("min_distance_mm"), ok_min_frame=ok_min.get("frame")))
    return out


def failed_row(name, error, reused=False, seconds=None):
    """The ``summary.csv`` row of a failed case (``case, status, error, reused, seconds``)."""
    return {"case": name, "status": "failed", "error": error, "reused": reused, "seconds": seconds}


def sweep_row(point, res, reused=False):
    """The ``sweep.csv`` row of a point: its swept values, its task's metrics, status and error.

    Parameters
    ----------
    point : dict
        A point of :func:`~mdh_core.batch.sweep.load_sweep` (``name``, ``values``).
    res : dict
        ``status``, ``error``, ``metrics``, ``seconds`` (a task result or a stamp).
    reused : bool
    """
    return {"point": point["name"], "status": res["status"], **point["values"], **(res.get("metrics") or {}),
            "reused": reused, "seconds": res.get("seconds"), "error": res.get("error")}
