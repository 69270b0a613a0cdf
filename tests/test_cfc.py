"""CFC filter (SAE J211-1 / ISO 6487): corridor, zero phase, step and half-sine responses."""

import math
import warnings

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.signal import freqz

from mdh_core.crashlab.cfc import (
    CFC_CLASSES,
    cfc_coefficients,
    cfc_design_frequency_hz,
    cfc_filter,
    cfc_response_db,
    corridor_db,
    end_pad_samples,
    filter_distance_rows,
    filter_poses,
    filter_series,
    filtered_name,
    parse_cfc,
)
from mdh_core.errors import MdhInputError
from mdh_core.io.tables import DistanceRows
from mdh_core.geometry.transforms import transform_from


def _measured_gain(fs, cfc, f_hz):
    """Amplitude and phase of the filtered sine at f_hz, by least squares on the middle third."""
    n = max(int(round(6.0 * fs / f_hz)), int(0.3 * fs), 2000)
    t = np.arange(n) / fs
    y = cfc_filter(np.sin(2 * np.pi * f_hz * t), fs, cfc)
    mid = slice(n // 3, 2 * n // 3)
    A = np.column_stack([np.sin(2 * np.pi * f_hz * t[mid]), np.cos(2 * np.pi * f_hz * t[mid])])
    (s, c), *_ = np.linalg.lstsq(A, y[mid], rcond=None)
    return math.hypot(s, c), math.atan2(c, s)


@pytest.mark.parametrize("cfc", CFC_CLASSES)
def test_measured_response_inside_corridor_and_zero_phase(cfc):
    fs = 20.0 * cfc  # above the standards' usual 8-10 x CFC
    freqs = np.geomspace(1.0, 0.45 * fs, 14)
    for f in freqs:
        gain, phase = _measured_gain(fs, cfc, f)
        g_db = 20 * math.log10(gain)
        lo, hi = corridor_db(f, cfc)
        assert lo - 1e-9 <= g_db <= hi + 1e-9, (cfc, f, g_db, lo, hi)
        if g_db > -60:  # phase is measurable: the two-pass filter has none
            assert abs(phase) < 1e-6, (cfc, f, phase)
        # the measured gain is the closed form of the digital filter
        assert g_db == pytest.approx(float(cfc_response_db(f, fs, cfc)), abs=1e-6 + 1e-6 * abs(g_db))


@pytest.mark.parametrize("cfc", CFC_CLASSES)
@pytest.mark.parametrize("method", ["sae_j211", "iso_6487"])
def test_closed_form_response_equals_freqz_and_fits_corridor(cfc, method):
    fs = 10.0 * cfc
    b, a = cfc_coefficients(fs, cfc, method)
    f = np.geomspace(0.1, 0.499 * fs, 500)
    _, h = freqz(b, a, worN=f, fs=fs)
    two_pass_db = 20 * np.log10(np.abs(h) ** 2)
    np.testing.assert_allclose(cfc_response_db(f, fs, cfc, method), two_pass_db, atol=1e-9)
    lo, hi = corridor_db(f, cfc)
    assert np.all(two_pass_db >= lo) and np.all(two_pass_db <= hi)
    # the standard's landmark, about -3 dB at 1.65 CFC, holds where warping is negligible
    g_fn = float(cfc_response_db(1.65 * cfc, 1000.0 * cfc, cfc, method))
    assert -3.3 < g_fn < -2.6


def test_corridor_rejects_a_wrong_filter():
    """The corridor check can fail: a 2-pole (one pass) filter at the class overshoots upper limits."""
    cfc, fs = 180.0, 10000.0
    b, a = cfc_coefficients(fs, cfc * 3.0)  # cut-off three times too high
    f = np.geomspace(1, 0.49 * fs, 400)
    _, h = freqz(b, a, worN=f, fs=fs)
    lo, hi = corridor_db(f, cfc)
    assert np.any(20 * np.log10(np.abs(h) ** 2) > hi)


def _analytic_impulse(tau, wc):
    """Inverse Fourier transform of 1 / (1 + (w / wc)^4), the analog phaseless 4-pole filter."""
    x = wc * np.abs(tau) / math.sqrt(2)
    return wc / 2.0 * np.exp(-x) * np.sin(x + math.pi / 4)


def _analytic_step(t, wc):
    half, _ = quad(_analytic_impulse, 0.0, abs(t), args=(wc,), limit=200, epsabs=1e-13)
    return 0.5 + math.copysign(half, t) if t != 0 else 0.5


@pytest.mark.parametrize("cfc", CFC_CLASSES)
def test_step_response_matches_analytic_analog_filter(cfc):
    # at fs = 1000 CFC the bilinear warping is (pi * 2.0775 / 1000)^2 ~ 4e-5 relative
    fs = 1000.0 * cfc
    n = int(40.0 / cfc * fs)
    x = np.zeros(n)
    x[n // 2:] = 1.0
    y = cfc_filter(x, fs, cfc)
    wc = 2 * math.pi * cfc_design_frequency_hz(cfc)
    t = (np.arange(n) - (n // 2 - 0.5)) / fs  # the step sits between samples n/2 - 1 and n/2
    idx = np.arange(n // 2 - int(8 / cfc * fs), n // 2 + int(8 / cfc * fs), max(1, int(fs / cfc / 40)))
    ref = np.array([_analytic_step(t[i], wc) for i in idx])
    assert np.max(np.abs(y[idx] - ref)) < 2e-4
    # overshoot of the phaseless 4-pole Butterworth, independently from the analytic response
    t_peak = np.linspace(0, 8 / cfc, 801)
    overshoot_ref = max(_analytic_step(tt, wc) for tt in t_peak) - 1.0
    assert y.max() - 1.0 == pytest.approx(overshoot_ref, abs=2e-4)
    assert overshoot_ref > 0.01  # it does overshoot (about 4 %), so the check is not vacuous


@pytest.mark.parametrize("cfc,duration_ms", [(60, 20.0), (180, 6.0), (600, 2.0), (1000, 1.0)])
def test_half_sine_pulse_matches_frequency_domain_filter(cfc, duration_ms):
    fs = 20.0 * cfc
    n = 4096
    t = np.arange(n) / fs
    t0 = n // 2 / fs
    pulse = np.where((t >= t0) & (t <= t0 + duration_ms / 1000), np.sin(np.pi * (t - t0) / (duration_ms / 1000)), 0.0)
    y = cfc_filter(pulse, fs, cfc)
    # independent: multiply the spectrum by the closed-form zero-phase response (padded FFT)
    L = 8 * n
    X = np.fft.rfft(pulse, L)
    f = np.fft.rfftfreq(L, 1 / fs)
    wa = math.tan(math.pi * cfc_design_frequency_hz(cfc) / fs)
    H = 1.0 / (1.0 + (np.tan(np.pi * f / fs) / wa) ** 4)
    H[-1] = 0.0 if L % 2 == 0 else H[-1]  # Nyquist: tan -> inf, gain 0
    ref = np.fft.irfft(X * H, L)[:n]
    assert np.max(np.abs(y - ref)) < 1e-9
    # the class smooths a pulse of its own time scale: peak attenuated, area kept
    assert y.max() < 1.0
    assert y.sum() == pytest.approx(pulse.sum(), rel=1e-9)


def _standard_recursion(x, fs, cfc, factor):
    """SAE J211-1 Appendix C / ISO 6487 Annex A written out as in the standard's text:
    mirror-inverted extension, recursion started at the mean of the first 10 samples,
    forward then backward pass, extension removed. Pure Python, independent of scipy."""
    n = len(x)
    npad = min(max(int(math.ceil(0.01 * fs)), 100), n - 1)
    ext = [2 * x[0] - x[npad - k] for k in range(npad)] + list(x) + [2 * x[-1] - x[n - 2 - k] for k in range(npad)]
    T = 1.0 / fs
    wd = 2 * math.pi * cfc * factor
    wa = math.sin(wd * T / 2) / math.cos(wd * T / 2)
    den = 1 + math.sqrt(2) * wa + wa * wa
    a0 = wa * wa / den
    a1, a2 = 2 * a0, a0
    b1 = -2 * (wa * wa - 1) / den
    b2 = (-1 + math.sqrt(2) * wa - wa * wa) / den

    def one_pass(seq):
        y = [sum(seq[:10]) / 10.0] * 2 + [0.0] * (len(seq) - 2)
        for i in range(2, len(seq)):
            y[i] = a0 * seq[i] + a1 * seq[i - 1] + a2 * seq[i - 2] + b1 * y[i - 1] + b2 * y[i - 2]
        return y

    y = one_pass(one_pass(ext)[::-1])[::-1]
    return np.array(y[npad:npad + n]), npad


@pytest.mark.parametrize("cfc", [60, 180, 1000])
@pytest.mark.parametrize("method,factor", [("sae_j211", 2.0775), ("iso_6487", 1.25 / 0.6)])
def test_matches_the_standards_recursion_written_out(cfc, method, factor):
    fs = 10000.0
    rng = np.random.default_rng(3)
    t = np.arange(1800) / fs
    x = 40 * np.sin(2 * np.pi * 25 * t) + 10 * np.sign(np.sin(2 * np.pi * 70 * t)) + rng.normal(0, 2, len(t))
    ref, npad = _standard_recursion(list(x), fs, cfc, factor)
    y = cfc_filter(x, fs, cfc, method=method)
    assert npad == end_pad_samples(len(x), fs)
    scale = np.abs(x).max()
    # the start-up choice (mean of 10 vs steady state) decays inside the extension; away from
    # the ends the two are the same filter to rounding
    assert np.max(np.abs(y - ref)) < 2e-4 * scale
    n = len(x)
    assert np.max(np.abs(y[n // 4:3 * n // 4] - ref[n // 4:3 * n // 4])) < 1e-9 * scale


def test_agrees_with_pyisomme_iso6487():
    pyisomme_channel = pytest.importorskip("pyisomme.channel")
    pd = pytest.importorskip("pandas")
    fs = 10000.0
    t = np.arange(-0.02, 0.15, 1 / fs)
    x = np.where((t > 0) & (t < 0.03), 50 * np.sin(np.pi * t / 0.03), 0.0)
    for letter, cfc in zip("ABCD", (1000, 600, 180, 60)):
        ch = pyisomme_channel.Channel(code="11HEAD0000H3ACX0", data=pd.DataFrame(x.copy(), index=t), unit="m/(s*s)")
        ch.info["Sampling interval"] = 1 / fs
        ref = np.asarray(ch.cfc(letter, method="ISO-6487").get_data())
        np.testing.assert_allclose(cfc_filter(x, fs, cfc, method="iso_6487")[200:-200], ref[200:-200], atol=1e-8)


def test_bad_input_messages():
    with pytest.raises(MdhInputError, match="CFC 600 needs a sampling rate above 2493 Hz"):
        cfc_filter(np.zeros(100), 1000.0, 600)
    with pytest.raises(MdhInputError, match="NaN"):
        cfc_filter(np.r_[np.zeros(50), np.nan, np.zeros(50)], 1000.0, 60)
    with pytest.raises(MdhInputError, match="at least"):
        cfc_filter(np.zeros(3), 1000.0, 60)
    assert parse_cfc("CFC180") == 180.0 and parse_cfc(" 60 ") == 60.0 and parse_cfc(62.5) == 62.5
    assert parse_cfc("none") is None and parse_cfc(None) is None
    for bad in ("abc", "-60", "inf"):
        with pytest.raises(MdhInputError):
            parse_cfc(bad)
    assert filtered_name("poses.csv", 180) == "poses_cfc180.csv"
    assert filtered_name("poses.csv", None) == "poses.csv"


def test_filter_series_splits_at_gaps_and_drops_short_runs():
    fs = 1000.0
    t = np.r_[np.arange(0, 80), np.arange(90, 150), np.arange(160, 162)].astype(float)
    x = np.sin(t / 7.0) + 0.1 * np.cos(t)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        y = filter_series(x, t, 60)
    assert any("dropped" in str(m.message) for m in w)
    np.testing.assert_allclose(y[:80], cfc_filter(x[:80], fs, 60), atol=1e-12)
    np.testing.assert_allclose(y[80:140], cfc_filter(x[80:140], fs, 60), atol=1e-12)
    assert np.all(np.isnan(y[140:]))
    with pytest.raises(MdhInputError, match="not uniformly sampled"):
        filter_series(x[:10], np.r_[0, 1, 2, 3.3, 4, 5, 6, 7, 8, 9.0], 60)


def test_filter_poses_fixed_axis_is_the_angle_filter():
    fs, cfc = 1000.0, 60.0
    rng = np.random.default_rng(5)
    t_ms = np.arange(300) * 1000 / fs
    angle = 0.6 * np.sin(2 * np.pi * 4 * t_ms / 1000) + rng.normal(0, 0.01, len(t_ms))
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    from scipy.spatial.transform import Rotation

    R = Rotation.from_rotvec(angle[:, None] * axis).as_matrix()
    xyz = np.column_stack([100 * np.sin(t_ms / 50), rng.normal(0, 0.2, len(t_ms)), -700 + t_ms / 10])
    Tf = filter_poses(transform_from(R, xyz), t_ms, cfc)
    rv = Rotation.from_matrix(Tf[:, :3, :3]).as_rotvec()
    np.testing.assert_allclose(rv @ axis, cfc_filter(angle, fs, cfc), atol=1e-9)
    np.testing.assert_allclose(np.cross(rv, axis), 0.0, atol=1e-9)
    np.testing.assert_allclose(Tf[:, :3, 3], cfc_filter(xyz, fs, cfc), atol=1e-9)
    assert filter_poses(transform_from(R, xyz), t_ms, None) is not None


def test_filter_distance_rows_filters_distance_only():
    fs = 1000.0
    fr = np.r_[np.arange(100), np.arange(100)]
    n = len(fr)
    d = np.r_[50 + 10 * np.sin(np.arange(100) / 9.0), 80 + np.cos(np.arange(100) / 5.0)]
    rows = DistanceRows(fr, fr * 1.0, np.full(n, "head", object), np.r_[np.full(100, "a", object), np.full(100, "b", object)],
                        d, np.random.default_rng(0).normal(size=(n, 3)), np.zeros((n, 3)))
    out = filter_distance_rows(rows, fs, 60)
    np.testing.assert_allclose(out.distance_mm[:100], cfc_filter(d[:100], fs, 60), atol=1e-12)
    np.testing.assert_allclose(out.distance_mm[100:], cfc_filter(d[100:], fs, 60), atol=1e-12)
    np.testing.assert_array_equal(out.body_xyz_mm, rows.body_xyz_mm)
