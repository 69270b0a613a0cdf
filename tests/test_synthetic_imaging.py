"""Image formation of the synthetic footage (synthetic.imaging, synthetic.postprocess.sensor_image)
against closed forms: the sensor's mean and variance, clipping, the flicker's frequency (FFT) and
its exposure average (numerical integral), vignetting at the corner, the hot spot's peak."""

import math

import numpy as np
import pytest

from mdh_core.errors import MdhInputError
from synthetic.imaging import flicker_gain, illumination_map, sensor_moments
from synthetic.postprocess import sensor_image

N = 512


def _identity_maps(n):
    U, V = np.meshgrid(np.arange(n, dtype=np.float32), np.arange(n, dtype=np.float32))
    return U, V


@pytest.mark.parametrize("level,gain_e,read,black", [(0.3, 4.0, 2.0, 64.0), (0.7, 1.5, 6.0, 0.0)])
def test_sensor_statistics_match_the_analytic_moments(level, gain_e, read, black):
    rng = np.random.default_rng(1)
    img = sensor_image(np.full((N, N), level, np.float32), _identity_maps(N), 1, 12, 0.8, read, gain_e, rng,
                       black_level_dn=black)
    assert img.dtype == np.uint16 and img.max() <= 4095
    signal = level * 0.8 * 4095.0
    mean, var = sensor_moments(signal, gain_e, read, black)
    x = img.astype(np.float64)
    # standard errors over 262k pixels: mean ~ sqrt(var / n) ~ 0.03 DN, variance ~ var sqrt(2 / n) ~ 0.3 %
    assert abs(x.mean() - mean) < 0.1
    assert abs(x.var() / var - 1.0) < 0.015


def test_sensor_clips_at_full_scale_and_keeps_dark_pixels_at_the_black_level():
    rng = np.random.default_rng(2)
    bright = sensor_image(np.full((64, 64), 2.0, np.float32), _identity_maps(64), 1, 12, 0.8, 2.0, 4.0, rng,
                          black_level_dn=64.0)
    assert np.all(bright == 4095)
    dark = sensor_image(np.zeros((N, N), np.float32), _identity_maps(N), 1, 12, 0.8, 2.0, 4.0, rng,
                        black_level_dn=64.0)
    assert abs(dark.mean() - 64.0) < 0.05 and abs(dark.std() - math.sqrt(4.0 + 1 / 12)) < 0.05


def test_gain_map_scales_the_mean_signal():
    g = np.linspace(0.5, 1.2, N)[None, :].repeat(N, axis=0)
    img = sensor_image(np.full((N, N), 0.5, np.float32), _identity_maps(N), 1, 16, 0.8, 0.0, 0.0,
                       np.random.default_rng(3), gain=g)
    expect = np.rint(0.5 * 0.8 * 65535.0 * g)
    assert np.max(np.abs(img - expect)) <= 0.5


@pytest.mark.parametrize("hz", [100.0, 120.0])
def test_flicker_frequency_by_fft_and_amplitude_after_exposure(hz):
    fps, n = 1000.0, 1000
    t = np.arange(n) / fps
    g = flicker_gain(t, exposure_s=500e-6, freq_hz=hz, depth=0.04, phase_rad=0.3)
    spec = np.abs(np.fft.rfft(g - g.mean())) * 2 / n
    freqs = np.fft.rfftfreq(n, 1 / fps)
    k = int(np.argmax(spec))
    assert freqs[k] == pytest.approx(hz, abs=1.0)
    # the exposure averages the ripple: amplitude depth * sinc(f T), T = 0.5 ms
    assert spec[k] == pytest.approx(0.04 * np.sinc(hz * 500e-6), rel=1e-6)


def test_flicker_equals_the_numerical_mean_over_the_exposure():
    t = np.array([0.0123, 0.0301])
    T = 400e-6
    tau = np.linspace(-T / 2, T / 2, 20001)
    inst = 1 + 0.05 * np.cos(2 * np.pi * 100.0 * (t[:, None] + tau[None]) + 1.0)
    numeric = np.trapezoid(inst, tau, axis=1) / T
    assert np.allclose(flicker_gain(t, T, 100.0, 0.05, 1.0), numeric, atol=1e-9)
    with pytest.raises(MdhInputError):
        flicker_gain(t, T, 100.0, 1.5)


def test_vignetting_reaches_its_corner_value_and_hot_spot_its_peak():
    K = np.array([[400.0, 0, 255.5], [0, 400.0, 191.5], [0, 0, 1]])
    v = illumination_map(K, (512, 384), vignetting=0.3)
    assert v.max() == pytest.approx(1.0, abs=1e-5)
    # pixel (0, 0) is half a pixel inside the corner the fall-off is defined at
    assert v[0, 0] == pytest.approx(0.7, abs=0.002)
    h = illumination_map(K, (512, 384), hot_spot=0.25, hot_spot_offset=(0.5, 0.0), hot_spot_radius=0.2)
    iy, ix = np.unravel_index(np.argmax(h), h.shape)
    assert h.max() == pytest.approx(1.25, abs=1e-3)
    assert abs(ix - (255.5 + 128)) <= 0.5 and abs(iy - 191.5) <= 0.5
    assert np.all(illumination_map(K, (512, 384)) == 1.0)
