"""Image formation after the render: HMI flicker, hot spot and vignetting, exposure (numpy, no bpy).

What a crash-lab camera adds to the scene's radiance, as closed forms that tests check against
their analytic statistics:

* **HMI flicker** (:func:`flicker_gain`). An HMI lamp on a magnetic ballast ripples at twice the
  mains frequency (100 Hz on 50 Hz mains, 120 Hz on 60 Hz); its intensity is
  ``1 + depth * cos(2 pi f t + phase)``. A frame integrates it over its exposure ``T`` centred on
  the frame time ``t``, which gives exactly ``1 + depth * sinc(f T) * cos(2 pi f t + phase)``
  (``sinc(x) = sin(pi x) / (pi x)``). All lights of the scene are the same lamps, so the gain
  multiplies the whole image.
* **Hot spot and vignetting** (:func:`illumination_map`): a fixed gain per output pixel, the
  product of a lens fall-off ``cos(theta)^p`` (``theta`` the field angle of the pixel, ``p`` chosen
  so that the farthest image corner keeps ``1 - vignetting``) and a Gaussian hot spot
  ``1 + hot_spot * exp(-d^2 / (2 sigma^2))`` (the lamps' overlap on the scene; ``d`` in px from the
  spot centre, ``sigma = hot_spot_radius`` times the image half-diagonal).
* **Exposure**: ``exposure_s = shutter_fraction / fps``; the renderer's motion blur integrates
  the motion over the same window, centred on the frame (the truth is the pose at mid-exposure).

The sensor itself (shot noise with a gain in e-/DN, Gaussian read noise, black level, clipping
at full scale, quantisation) is :func:`synthetic.postprocess.sensor_image`;
:func:`sensor_moments` gives its analytic mean and variance for a flat field.
"""

from __future__ import annotations

import math

import numpy as np

from mdh_core.errors import MdhInputError

__all__ = ["flicker_gain", "illumination_map", "sensor_moments", "exposure_s_from"]


def exposure_s_from(shutter_fraction, fps):
    """Exposure time (s) of a shutter given as a fraction of the frame interval."""
    if not fps > 0:
        raise MdhInputError(f"fps must be > 0, got {fps!r}")
    return float(shutter_fraction) / float(fps)


def flicker_gain(time_s, exposure_s=0.0, freq_hz=100.0, depth=0.0, phase_rad=0.0):
    """Mean HMI lamp intensity over each frame's exposure (relative to the lamp's mean).

    Parameters
    ----------
    time_s : array-like, shape (F,)
        Mid-exposure time of each frame (s).
    exposure_s : float
        Exposure time (s); 0 gives the instantaneous intensity.
    freq_hz : float
        Ripple frequency (Hz): 100 for 50 Hz mains, 120 for 60 Hz.
    depth : float
        Ripple amplitude as a fraction of the mean (0.03 = +-3 %), in [0, 1).
    phase_rad : float

    Returns
    -------
    ndarray, shape (F,)
        ``1 + depth * sinc(freq_hz * exposure_s) * cos(2 pi freq_hz time_s + phase_rad)``.
    """
    if not 0.0 <= depth < 1.0:
        raise MdhInputError(f"flicker depth must be in [0, 1), got {depth!r}")
    if not freq_hz >= 0 or not exposure_s >= 0:
        raise MdhInputError(f"flicker frequency and exposure must be >= 0, got {freq_hz!r}, {exposure_s!r}")
    t = np.asarray(time_s, dtype=float)
    return 1.0 + depth * np.sinc(freq_hz * exposure_s) * np.cos(2.0 * np.pi * freq_hz * t + phase_rad)


def illumination_map(K, image_size, vignetting=0.0, hot_spot=0.0, hot_spot_offset=(0.0, 0.0), hot_spot_radius=0.5):
    """Per-pixel gain of lens fall-off and the lamps' hot spot, shape (h, w).

    Parameters
    ----------
    K : array-like, shape (3, 3)
        OpenCV camera matrix (px) of the output image (the field angle uses the pinhole model).
    image_size : (int, int)
        ``(w, h)`` px.
    vignetting : float
        Fraction of the light lost at the image corner farthest from the principal point, in [0, 1).
    hot_spot : float
        Peak extra gain of the hot spot (0.3 = 30 % brighter at its centre), >= 0.
    hot_spot_offset : (float, float)
        Spot centre from the image centre, in image half-widths and half-heights.
    hot_spot_radius : float
        Gaussian sigma in image half-diagonals, > 0.

    Returns
    -------
    ndarray, shape (h, w), float64
        1 everywhere when both effects are 0.
    """
    if not 0.0 <= vignetting < 1.0:
        raise MdhInputError(f"vignetting must be in [0, 1), got {vignetting!r}")
    if not hot_spot >= 0 or not hot_spot_radius > 0:
        raise MdhInputError(f"hot_spot must be >= 0 and hot_spot_radius > 0, got {hot_spot!r}, {hot_spot_radius!r}")
    K = np.asarray(K, dtype=float)
    w, h = int(image_size[0]), int(image_size[1])
    u = np.arange(w, dtype=float)[None, :]
    v = np.arange(h, dtype=float)[:, None]
    x = (u - K[0, 2]) / K[0, 0]
    y = (v - K[1, 2]) / K[1, 1]
    gain = np.ones((h, w))
    if vignetting > 0:
        cos_t = 1.0 / np.sqrt(1.0 + x * x + y * y)
        corners_u = np.array([-0.5, w - 0.5])
        corners_v = np.array([-0.5, h - 0.5])
        cx = (corners_u[:, None] - K[0, 2]) / K[0, 0]
        cy = (corners_v[None, :] - K[1, 2]) / K[1, 1]
        cos_corner = float(np.min(1.0 / np.sqrt(1.0 + cx * cx + cy * cy)))
        p = math.log(1.0 - vignetting) / math.log(cos_corner)
        gain = gain * cos_t**p
    if hot_spot > 0:
        cu = (w - 1) / 2.0 + hot_spot_offset[0] * w / 2.0
        cv = (h - 1) / 2.0 + hot_spot_offset[1] * h / 2.0
        sigma = hot_spot_radius * 0.5 * math.hypot(w, h)
        d2 = (u - cu) ** 2 + (v - cv) ** 2
        gain = gain * (1.0 + hot_spot * np.exp(-d2 / (2.0 * sigma * sigma)))
    return gain


def sensor_moments(signal_dn, photon_e_per_dn, read_noise_dn, black_level_dn=0.0):
    """Analytic mean and variance (DN, DN^2) of one unclipped pixel of
    :func:`synthetic.postprocess.sensor_image`: ``mean = signal + black``,
    ``var = signal / gain + read^2 + 1/12`` (Poisson electrons over the gain, Gaussian read
    noise, uniform quantisation error)."""
    shot = signal_dn / photon_e_per_dn if photon_e_per_dn > 0 else 0.0
    return signal_dn + black_level_dn, shot + read_noise_dn**2 + 1.0 / 12.0
