"""SAE J211-1 / ISO 6487 channel frequency class (CFC) filtering of film-derived series.

The filter
----------
SAE J211-1 (MAR95) Appendix C defines the CFC filter as a 2-pole Butterworth low-pass
(bilinear transform, pre-warped) run once forward and once backward over the data, which
gives a phaseless 4-pole response::

    wd = 2 pi CFC * 2.0775          (design angular frequency, rad/s)
    wa = sin(wd T / 2) / cos(wd T / 2)
    a0 = wa^2 / (1 + sqrt(2) wa + wa^2),  a1 = 2 a0,  a2 = a0
    b1 = -2 (wa^2 - 1) / (1 + sqrt(2) wa + wa^2)
    b2 = (-1 + sqrt(2) wa - wa^2) / (1 + sqrt(2) wa + wa^2)
    Y[t] = a0 X[t] + a1 X[t-1] + a2 X[t-2] + b1 Y[t-1] + b2 Y[t-2]

(``T`` the sample period in s.) ISO 6487:2015 Annex A uses the same recursion with
``wd = 2 pi CFC * 1.25 / 0.6`` (factor 2.0833); ``method="iso_6487"`` selects it. Both factors
put the -3 dB point of the two-pass response at about 1.65 CFC; the difference (0.28 % in the
design frequency) is far inside the corridor. Cross-checked against the public descriptions:
weisang.com "CFC Filter Calculation" (ISO 6487 coefficients, SAE ``wd``), docs.websat.io
"Butterworth Filter" (same formulas) and the ISO-6487 / SAE-J211-1 code paths of pyisomme 1.1.0
(``pyisomme/channel.py``), which this module agrees with (see tests/test_cfc.py).

The recursion itself is run by :func:`scipy.signal.filtfilt` with the standard's coefficients
(a proven implementation of forward-backward IIR filtering; nothing here is hand-written but the
coefficient formulas).

End treatment
-------------
ISO 6487:2015 Annex A (as implemented by pyisomme) extends the data at both ends by
``max(10 ms, 100 samples)`` (at most ``N - 1`` samples) of point-reflected ("mirror-inverted")
data, ``x[-k] = 2 x[0] - x[k]``, filters, and discards the extension; the recursion is started
at the mean of the first 10 extended samples. Here ``filtfilt(padtype="odd")`` builds exactly that
extension, and starts each pass in the filter's steady state at the first extended sample
(``lfilter_zi``), a start-up choice that only affects the discarded extension to first order.
Consequence for differentiated film data: the odd extension keeps position and velocity
continuous at the ends but forces the second derivative towards zero there, so accelerations in
the first and last ~2/CFC s of a record are not reliable (as for any filtered sensor channel
without pre-/post-trigger data).

Frequency-response corridor
---------------------------
SAE J211-1 Figure 1 / ISO 6487 Figure 1 with its table: for each class the breakpoints are
``FL = 0.1 Hz``, ``FH = CFC``, ``FN`` = 1650, 1000, 300, 100 Hz (CFC 1000, 600, 180, 60) and
the limits ``a = +/-0.5 dB`` (FL..FH), ``b = +0.5 / -1 dB`` (at FH), ``c = +0.5 / -4 dB`` (at FN),
beyond FN the upper limit falls at ``d = -9 dB/octave`` down to ``g = -30 dB`` and then at
``e = -24 dB/octave``; the lower limit is ``f = -inf`` beyond FN. The breakpoints are transcribed
from the standards' figure and table (the search corpora of this project hold no copy of the
table: verify against your copy of SAE J211-1 / ISO 6487); where the figure leaves room for
reading (how the lower limit runs between FL and FH, whether ``g`` is a floor or a knee), the
stricter reading is taken, so passing this corridor implies passing the standard's. For a custom
class ``FN = 1.65 CFC`` (the ratio of the standard classes 180 and 60).
"""

from __future__ import annotations

import math
import warnings

import numpy as np

from mdh_core.errors import MdhInputError

__all__ = [
    "CFC_CLASSES",
    "parse_cfc",
    "cfc_design_frequency_hz",
    "cfc_coefficients",
    "cfc_filter",
    "cfc_response_db",
    "corridor_db",
    "corridor_violations",
    "end_pad_samples",
    "contiguous_runs",
    "sampling_rate_hz",
    "filter_tag",
    "filtered_name",
    "filter_series",
    "filter_poses",
    "filter_distance_rows",
]

# --- named constants and tolerances, with their units ---------------------------------
#: The standard channel frequency classes (Hz).
CFC_CLASSES = (60, 180, 600, 1000)
#: SAE J211-1 Appendix C: design frequency = CFC * this factor (dimensionless).
SAE_J211_DESIGN_FACTOR = 2.0775
#: ISO 6487:2015 Annex A: design frequency = CFC * 1.25 / 0.6 (dimensionless).
ISO_6487_DESIGN_FACTOR = 1.25 / 0.6
#: End extension of ISO 6487 Annex A: at least this long (ms) ...
END_PAD_MS = 10.0
#: ... and at least this many samples (never more than N - 1).
END_PAD_MIN_SAMPLES = 100
#: Corridor break frequency FN (Hz) per standard class, SAE J211-1 / ISO 6487 Figure 1.
CORRIDOR_FN_HZ = {1000: 1650.0, 600: 1000.0, 180: 300.0, 60: 100.0}
#: FN / CFC for a custom class (dimensionless).
CORRIDOR_FN_RATIO = 1.65
#: Corridor low break frequency FL (Hz).
CORRIDOR_FL_HZ = 0.1
#: Samples closer than this fraction of the median period to the expected time are uniform.
UNIFORM_SAMPLING_TOL = 1e-3
#: Two samples further apart than this many median periods start a new contiguous run.
GAP_FACTOR = 1.5
#: Contiguous runs shorter than this (samples) cannot be filtered; they are dropped with a warning.
MIN_RUN_SAMPLES = 4
#: Rotation vectors relative to the run's mean orientation must stay below this (deg), far from
#: the 180 deg branch cut of the logarithm.
MAX_ROTATION_FROM_MEAN_DEG = 150.0

METHODS = {"sae_j211": SAE_J211_DESIGN_FACTOR, "iso_6487": ISO_6487_DESIGN_FACTOR}


# ----------------------------------------------------------------------------- design
def parse_cfc(value):
    """Read a CFC class from the command line or a file.

    Parameters
    ----------
    value : str, int, float or None
        ``60``, ``"180"``, ``"CFC600"``, ``"cfc 1000"``, or any positive number (a custom
        class, Hz). ``None``, ``""``, ``"none"`` and ``"0"`` mean unfiltered.

    Returns
    -------
    float or None
        The class in Hz, or ``None`` for unfiltered.

    Raises
    ------
    MdhInputError
        Not a positive number.
    """
    if value is None:
        return None
    if isinstance(value, (int, float, np.number)) and not isinstance(value, bool):
        num = float(value)
    else:
        s = str(value).strip().lower().replace(" ", "")
        if s in ("", "none", "0", "unfiltered"):
            return None
        s = s[3:] if s.startswith("cfc") else s
        try:
            num = float(s)
        except ValueError:
            raise MdhInputError(
                f"CFC class {value!r}: use 60, 180, 600, 1000 or a positive number of Hz"
            )
    if num == 0:
        return None
    if not (math.isfinite(num) and num > 0):
        raise MdhInputError(f"CFC class {value!r}: a positive number of Hz is needed")
    return num


def _design_factor(method):
    try:
        return METHODS[method]
    except KeyError:
        raise MdhInputError(f"CFC method {method!r}: use one of {', '.join(METHODS)}")


def cfc_design_frequency_hz(cfc, method="sae_j211"):
    """Design frequency of the 2-pole section, ``CFC * 2.0775`` (SAE) or ``* 2.0833`` (ISO), Hz."""
    return float(cfc) * _design_factor(method)


def _check_rate(fs_hz, cfc, method):
    if not (math.isfinite(fs_hz) and fs_hz > 0):
        raise MdhInputError(f"CFC filter: sampling rate {fs_hz!r} Hz, a positive number is needed")
    fd = cfc_design_frequency_hz(cfc, method)
    if fd >= 0.5 * fs_hz:
        raise MdhInputError(
            f"CFC {cfc:g} needs a sampling rate above {2 * fd:.0f} Hz (design frequency "
            f"{fd:.0f} Hz below Nyquist); the data are sampled at {fs_hz:g} Hz"
        )


def cfc_coefficients(fs_hz, cfc, method="sae_j211"):
    """Coefficients of the standard's 2-pole section, in :func:`scipy.signal.lfilter` form.

    Parameters
    ----------
    fs_hz : float
        Sampling rate (Hz).
    cfc : float
        Channel frequency class (Hz).
    method : {"sae_j211", "iso_6487"}

    Returns
    -------
    b : ndarray, shape (3,)
        ``(a0, a1, a2)`` of the standard (numerator).
    a : ndarray, shape (3,)
        ``(1, -b1, -b2)`` (denominator; the standard writes the feedback with a plus sign).
    """
    _check_rate(fs_hz, cfc, method)
    T = 1.0 / fs_hz
    wd = 2.0 * math.pi * cfc_design_frequency_hz(cfc, method)
    wa = math.sin(wd * T / 2.0) / math.cos(wd * T / 2.0)
    den = 1.0 + math.sqrt(2.0) * wa + wa * wa
    a0 = wa * wa / den
    b1 = -2.0 * (wa * wa - 1.0) / den
    b2 = (-1.0 + math.sqrt(2.0) * wa - wa * wa) / den
    return np.array([a0, 2.0 * a0, a0]), np.array([1.0, -b1, -b2])


def end_pad_samples(n_samples, fs_hz):
    """Length of the ISO 6487 end extension: ``max(10 ms, 100 samples)``, at most ``N - 1``."""
    return int(min(max(math.ceil(END_PAD_MS * 1e-3 * fs_hz), END_PAD_MIN_SAMPLES), n_samples - 1))


def cfc_filter(x, fs_hz, cfc, axis=0, method="sae_j211"):
    """Phaseless CFC filtering (SAE J211-1 Appendix C, ISO 6487 end treatment).

    Parameters
    ----------
    x : array-like, shape (..., N, ...)
        Uniformly sampled data, time along ``axis``; any unit (the filter has unit DC gain).
    fs_hz : float
        Sampling rate (Hz), e.g. the camera's fps.
    cfc : float
        Channel frequency class (Hz): 60, 180, 600, 1000 or a custom value.
    axis : int
        Time axis.
    method : {"sae_j211", "iso_6487"}
        Design-frequency factor 2.0775 (SAE, default) or 1.25 / 0.6 (ISO).

    Returns
    -------
    y : ndarray, same shape as ``x``
        Filtered data, same unit.

    Raises
    ------
    MdhInputError
        Non-finite samples, fewer than ``MIN_RUN_SAMPLES`` samples, or a sampling rate too low
        for the class (design frequency at or above Nyquist).
    """
    x = np.asarray(x, dtype=float)
    if x.ndim == 0:
        raise MdhInputError("CFC filter: a series of samples is needed, got a scalar")
    n = x.shape[axis]
    if n < MIN_RUN_SAMPLES:
        raise MdhInputError(f"CFC filter: {n} samples, at least {MIN_RUN_SAMPLES} are needed")
    if not np.all(np.isfinite(x)):
        raise MdhInputError("CFC filter: the series contains NaN or infinite samples (fill or split gaps first)")
    from scipy.signal import filtfilt  # imported here: scipy.signal costs ~0.4 s to import

    b, a = cfc_coefficients(fs_hz, cfc, method)
    return filtfilt(b, a, x, axis=axis, padtype="odd", padlen=end_pad_samples(n, fs_hz))


# ----------------------------------------------------------------------------- response
def cfc_response_db(f_hz, fs_hz, cfc, method="sae_j211"):
    """Closed-form magnitude response of the two-pass digital filter (dB).

    The bilinear-transformed 2-pole Butterworth section has ``|H|^2 = 1 / (1 + (tan(pi f T) /
    wa)^4)``; the forward and backward passes multiply two such magnitudes, so the phaseless
    filter has ``|H| = 1 / (1 + (tan(pi f T) / wa)^4)``.

    Parameters
    ----------
    f_hz : array-like
        Frequencies below Nyquist (Hz).
    fs_hz, cfc : float
    method : {"sae_j211", "iso_6487"}

    Returns
    -------
    gain_db : ndarray, shape like ``f_hz``
    """
    _check_rate(fs_hz, cfc, method)
    T = 1.0 / fs_hz
    wa = math.tan(math.pi * cfc_design_frequency_hz(cfc, method) * T)
    r = np.tan(np.pi * np.asarray(f_hz, dtype=float) * T) / wa
    return -20.0 * np.log10(1.0 + r**4)


def _fn_hz(cfc):
    for k, fn in CORRIDOR_FN_HZ.items():
        if abs(cfc - k) < 1e-9:
            return fn
    return CORRIDOR_FN_RATIO * float(cfc)


def corridor_db(f_hz, cfc):
    """Frequency-response corridor of a channel frequency class (see the module docstring).

    Parameters
    ----------
    f_hz : array-like
        Frequencies (Hz), ``>= FL = 0.1 Hz``.
    cfc : float

    Returns
    -------
    lower_db, upper_db : ndarray, shape like ``f_hz``
        ``lower_db`` is ``-inf`` beyond FN.
    """
    f = np.asarray(f_hz, dtype=float)
    fh, fn, fl = float(cfc), _fn_hz(cfc), CORRIDOR_FL_HZ
    lf = np.log2(np.maximum(f, fl))
    # lower: -0.5 dB up to FH (stricter than the figure's slope to -1 dB at FH), then a straight
    # line in log-frequency from -1 dB at FH to -4 dB at FN, -inf beyond FN
    lower = np.where(f <= fh, -0.5, -1.0 + (-3.0) * (lf - math.log2(fh)) / (math.log2(fn) - math.log2(fh)))
    lower = np.where(f > fn, -np.inf, lower)
    # upper: +0.5 dB up to FN, then -9 dB/octave down to -30 dB, then -24 dB/octave
    octaves = np.maximum(lf - math.log2(fn), 0.0)
    knee = (0.5 + 30.0) / 9.0  # octaves above FN where -9 dB/octave reaches -30 dB
    upper = np.where(octaves <= knee, 0.5 - 9.0 * octaves, -30.0 - 24.0 * (octaves - knee))
    return lower, upper


def corridor_violations(fs_hz, cfc, method="sae_j211", n_points=400):
    """Frequencies below Nyquist where the digital filter leaves the class's corridor.

    Returns
    -------
    list of (f_hz, gain_db, lower_db, upper_db)
        Empty when the filter, at this sampling rate, is inside the corridor everywhere.
    """
    f = np.geomspace(CORRIDOR_FL_HZ, 0.499 * fs_hz, n_points)
    g = cfc_response_db(f, fs_hz, cfc, method)
    lo, hi = corridor_db(f, cfc)
    bad = (g < lo) | (g > hi)
    return [(float(f[i]), float(g[i]), float(lo[i]), float(hi[i])) for i in np.flatnonzero(bad)]


# ----------------------------------------------------------------------------- sampled series
def sampling_rate_hz(time_ms):
    """Sampling rate (Hz) from a time axis: 1000 / median step."""
    t = np.asarray(time_ms, dtype=float)
    if len(t) < 2:
        raise MdhInputError("CFC filter: at least 2 time samples are needed to know the sampling rate")
    dt = float(np.median(np.diff(t)))
    if not (math.isfinite(dt) and dt > 0):
        raise MdhInputError("CFC filter: time_ms must increase")
    return 1000.0 / dt


def contiguous_runs(time_ms):
    """Split a time axis into runs of uniformly spaced samples.

    Parameters
    ----------
    time_ms : array-like, shape (F,)
        Increasing times (ms); missing frames appear as gaps.

    Returns
    -------
    runs : list of slice
        Index ranges of the runs, in order.

    Raises
    ------
    MdhInputError
        Non-increasing times, or steps inside a run that are not uniform.
    """
    t = np.asarray(time_ms, dtype=float)
    if len(t) == 0:
        return []
    if len(t) == 1:
        return [slice(0, 1)]
    d = np.diff(t)
    if np.any(~np.isfinite(d)) or np.any(d <= 0):
        i = int(np.flatnonzero(~(d > 0))[0])
        raise MdhInputError(f"time_ms must increase: sample {i + 1} ({t[i + 1]!r} ms) after {t[i]!r} ms")
    dt = float(np.median(d))
    breaks = np.flatnonzero(d > GAP_FACTOR * dt)
    steps = d / dt
    for i in np.flatnonzero(d <= GAP_FACTOR * dt):
        if abs(steps[i] - 1.0) > UNIFORM_SAMPLING_TOL:
            raise MdhInputError(
                f"time_ms is not uniformly sampled: step {d[i]:.6g} ms at {t[i]:.6g} ms, the median step is {dt:.6g} ms"
            )
    edges = np.concatenate([[0], breaks + 1, [len(t)]])
    return [slice(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:])]


def filter_series(x, time_ms, cfc, method="sae_j211"):
    """CFC-filter a series that may have gaps (missing frames), run by run.

    Parameters
    ----------
    x : array-like, shape (F, ...)
        Samples along axis 0.
    time_ms : array-like, shape (F,)
    cfc : float or None
        ``None``: returned unchanged.
    method : {"sae_j211", "iso_6487"}

    Returns
    -------
    y : ndarray, shape (F, ...)
        Filtered; samples of runs shorter than ``MIN_RUN_SAMPLES`` are NaN (with a warning).
    """
    x = np.asarray(x, dtype=float)
    if cfc is None:
        return x.copy()
    fs = sampling_rate_hz(time_ms)
    y = np.full_like(x, np.nan)
    for run in contiguous_runs(time_ms):
        n = run.stop - run.start
        if n < MIN_RUN_SAMPLES:
            warnings.warn(f"CFC {cfc:g}: {n} isolated sample(s) at {float(np.asarray(time_ms)[run.start]):.6g} ms "
                          f"cannot be filtered and are dropped")
            continue
        y[run] = cfc_filter(x[run], fs, cfc, axis=0, method=method)
    return y


def filter_tag(cfc):
    """``"cfc180"`` for 180, ``"cfc62.5"`` for a custom 62.5; ``""`` for unfiltered."""
    return "" if cfc is None else f"cfc{float(cfc):g}"


def filtered_name(name, cfc):
    """Output file name of a filtered table: ``poses.csv`` -> ``poses_cfc180.csv``."""
    if cfc is None:
        return name
    stem, dot, suffix = name.rpartition(".")
    return f"{stem}_{filter_tag(cfc)}.{suffix}" if dot else f"{name}_{filter_tag(cfc)}"


def _rotvec_rel(R, R_ref):
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(np.swapaxes(R_ref, -1, -2) @ R).as_rotvec()


def filter_poses(T_car_from_body, time_ms, cfc, method="sae_j211"):
    """CFC-filter a pose series: translations directly, rotations as rotation vectors.

    Rotations are filtered as the rotation vector ``r(t) = log(R_ref^T R(t))`` relative to the
    run's mean orientation ``R_ref`` (:meth:`scipy.spatial.transform.Rotation.mean`), then mapped
    back with ``R_ref exp(r)``. Why this chart: it has three parameters and needs no
    renormalisation (a filtered unit quaternion is not unit); for a rotation about a fixed axis
    it is exactly the CFC filter applied to the rotation angle, which is what a lab does with an
    angle channel; taken about the mean orientation the angles stay well inside the chart
    (< ``MAX_ROTATION_FROM_MEAN_DEG``), and its non-linearity matters only where the rotation
    axis itself changes quickly, at second order in the angular excursion.

    Parameters
    ----------
    T_car_from_body : array-like, shape (F, 4, 4)
    time_ms : array-like, shape (F,)
        Increasing; gaps (missing frames) split the series into runs filtered separately.
    cfc : float or None
        ``None``: returned unchanged (a copy).
    method : {"sae_j211", "iso_6487"}

    Returns
    -------
    T_filtered : ndarray, shape (F, 4, 4)
        Runs shorter than ``MIN_RUN_SAMPLES`` are NaN (with a warning).

    Raises
    ------
    MdhInputError
        Bad shapes, non-uniform sampling, a sampling rate too low for the class, or a rotation
        further than ``MAX_ROTATION_FROM_MEAN_DEG`` from the run's mean orientation.
    """
    from scipy.spatial.transform import Rotation

    from mdh_core.geometry.transforms import transform_from

    T = np.asarray(T_car_from_body, dtype=float)
    t = np.asarray(time_ms, dtype=float)
    if T.ndim != 3 or T.shape[1:] != (4, 4) or len(t) != len(T):
        raise MdhInputError(f"filter_poses: T has shape {T.shape} and time_ms {t.shape}; expected (F, 4, 4) and (F,)")
    if cfc is None:
        return T.copy()
    fs = sampling_rate_hz(t)
    out = np.full_like(T, np.nan)
    for run in contiguous_runs(t):
        n = run.stop - run.start
        if n < MIN_RUN_SAMPLES:
            warnings.warn(f"CFC {cfc:g}: {n} isolated pose(s) at {t[run.start]:.6g} ms cannot be filtered and are dropped")
            continue
        R = T[run, :3, :3]
        R_ref = Rotation.from_matrix(R).mean().as_matrix()
        rv = _rotvec_rel(R, R_ref)
        worst = float(np.degrees(np.max(np.linalg.norm(rv, axis=1))))
        if worst > MAX_ROTATION_FROM_MEAN_DEG:
            raise MdhInputError(
                f"filter_poses: the body turns {worst:.0f} deg away from its mean orientation in the run "
                f"starting at {t[run.start]:.6g} ms (at most {MAX_ROTATION_FROM_MEAN_DEG:.0f} deg can be filtered)"
            )
        rv_f = cfc_filter(rv, fs, cfc, axis=0, method=method)
        xyz_f = cfc_filter(T[run, :3, 3], fs, cfc, axis=0, method=method)
        out[run] = transform_from(R_ref @ Rotation.from_rotvec(rv_f).as_matrix(), xyz_f)
    return out


def filter_distance_rows(rows, fs_hz, cfc, method="sae_j211"):
    """CFC-filter the ``distance_mm`` of a distances table, per (body, object) series.

    Only ``distance_mm`` is filtered: the closest points jump between mesh features from frame
    to frame, so filtering them would give points on neither mesh; they are kept as computed.

    Parameters
    ----------
    rows : mdh_core.io.tables.DistanceRows
    fs_hz : float
        Frame rate (Hz); frames missing from a series split it into separately filtered runs.
    cfc : float or None
    method : {"sae_j211", "iso_6487"}

    Returns
    -------
    mdh_core.io.tables.DistanceRows
        Same rows and order; ``distance_mm`` filtered (NaN for runs too short to filter). Rows
        whose pose is ``rejected`` are left out of the series (a gap) and are NaN.
    """
    from dataclasses import replace

    from mdh_core.io.tables import status_of

    if cfc is None:
        return rows
    dist = np.array(rows.distance_mm, dtype=float)
    rejected = status_of(rows) == "rejected"
    dist[rejected] = np.nan
    keys = list(zip(rows.body, rows.object))
    for key in dict.fromkeys(keys):
        idx = np.flatnonzero([k == key for k in keys])
        idx = idx[~rejected[idx]]
        if not len(idx):
            continue
        idx = idx[np.argsort(rows.frame[idx], kind="stable")]
        t_ms = rows.frame[idx] * 1000.0 / fs_hz
        dist[idx] = filter_series(dist[idx], t_ms, cfc, method)
    return replace(rows, distance_mm=dist)
