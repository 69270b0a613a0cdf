"""Which rows a reported minimum distance may come from (one rule for every output).

A pose's ``status`` (``poses.csv``, docs/contract.md) decides:

- ``ok`` and ``suspect`` rows are *measured*: the minimum of a (body, object) series is taken over them;
- ``rejected`` rows never count (kept in ``distances.csv`` for inspection only);
- ``filled`` rows were bridged over a tracking gap by a fit (``[solve] fill_gaps_ms``): not measured.
  They never give the reported minimum while the series has a measured row; where a filled row is
  lower than the measured minimum, it is reported beside it (``filled_min`` in ``summary.json``,
  a second label on ``min_distance.png``, a second line of ``mdh distance``). A series with only
  filled rows reports their minimum, with status ``filled``.

Used by ``summary.json`` (:mod:`mdh_core.pipeline.summary`), ``min_distance.png``
(:mod:`mdh_core.show.plots`), ``mdh distance`` and ``mdh validate``.
"""

import numpy as np

__all__ = ["MEASURED_STATUSES", "measured_mask", "series_minimum"]

#: Pose statuses whose distances are measured (the reported minimum comes from these).
MEASURED_STATUSES = ("ok", "suspect")


def measured_mask(status, n=None):
    """(N,) True where ``status`` is ``ok`` or ``suspect``; all True for ``status`` None (length ``n``)."""
    if status is None:
        return np.ones(int(n), dtype=bool)
    return np.isin(np.asarray(status, dtype=object), MEASURED_STATUSES)


def series_minimum(distance_mm, status=None):
    """The reported minimum of one distance series, and a lower filled row if there is one.

    Parameters
    ----------
    distance_mm : array-like, shape (N,)
        One (body, object) series, mm; NaN entries are ignored.
    status : array-like of str, shape (N,), optional
        The poses' status per row; None: all ``ok``.

    Returns
    -------
    i_min : int or None
        Index of the minimum over the measured rows (``ok``, ``suspect``), or over the ``filled``
        rows when there is no measured one; None when neither has a finite distance.
    i_filled : int or None
        Index of the lowest ``filled`` row when it is below the measured minimum (so reported
        beside it, never as it); None otherwise, and when ``i_min`` is itself a filled row.
    """
    d = np.asarray(distance_mm, dtype=float)
    st = np.full(len(d), "ok", dtype=object) if status is None else np.asarray(status, dtype=object)
    finite = np.isfinite(d)
    measured = measured_mask(st) & finite
    filled = (st == "filled") & finite

    def lowest(mask):
        return int(np.argmin(np.where(mask, d, np.inf))) if mask.any() else None

    i_meas, i_fill = lowest(measured), lowest(filled)
    if i_meas is None:
        return i_fill, None
    if i_fill is not None and d[i_fill] < d[i_meas]:
        return i_meas, i_fill
    return i_meas, None
