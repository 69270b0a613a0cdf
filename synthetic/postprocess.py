"""From a Blender pinhole render to sensor data (numpy + OpenCV, no bpy).

Blender renders an undistorted pinhole image; lens distortion is applied afterwards:

1. :func:`render_camera` chooses the pinhole camera to render: the same focal lengths times
   ``supersample``, covering every ideal (undistorted) position that a pixel of the distorted
   image sees, plus ``margin_px``.
2. :func:`distortion_maps` gives, for every (supersampled) pixel of the distorted image, the
   position in the render that it sees (exact inverse distortion by
   :func:`mdh_core.geometry.camera.undistort_points`).
3. :func:`sensor_image` remaps (bilinear), averages ``supersample x supersample`` blocks (a box
   filter: the pixel's area integral), scales to digital numbers, adds shot and read noise and
   quantises to the bit depth.

Pixel conventions: OpenCV's (centre of the top-left pixel at (0, 0)) for every image here.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from mdh_core.geometry.camera import undistort_points
from mdh_core.errors import MdhInputError
from mdh_core.track.targets import add_sensor_noise

__all__ = ["render_camera", "distortion_maps", "sensor_image", "pattern_texture", "full_scale_dn",
           "BORDER_SAMPLES"]

#: Samples per image edge used to find the ideal-image extent of a distorted image.
BORDER_SAMPLES = 256


def full_scale_dn(bit_depth):
    """Largest digital number of a bit depth (8 -> 255, 12 -> 4095, 16 -> 65535)."""
    if bit_depth not in (8, 12, 16):
        raise MdhInputError(f"bit depth must be 8, 12 or 16, got {bit_depth!r}")
    return float(2**bit_depth - 1)


def render_camera(camera, margin_px=6, supersample=1):
    """Pinhole camera to render so that remapping gives ``camera``'s distorted image.

    Parameters
    ----------
    camera : mdh_core.geometry.camera.Camera
    margin_px : int
        Extra border around the needed ideal extent (output px).
    supersample : int
        Render px per output px.

    Returns
    -------
    K_render : ndarray, shape (3, 3)
        ``fx_r = s fx``, ``cx_r = s (cx - u_min + 0.5) - 0.5`` (likewise y), where ``u_min`` is the
        left edge of the rendered ideal region in output px.
    size_render : (int, int)
    origin_px : (float, float)
        ``(u_min, v_min)``: ideal output-pixel coordinate of the render's top-left pixel corner
        plus 0.5 (so render pixel j covers ideal u in ``u_min - 0.5 + [j, j + 1] / s``).
    """
    w, h = camera.image_size
    K = camera.K
    s = int(supersample)
    if np.any(np.asarray(camera.dist) != 0):
        tu = np.linspace(-0.5, w - 0.5, BORDER_SAMPLES)
        tv = np.linspace(-0.5, h - 0.5, BORDER_SAMPLES)
        one = np.ones(BORDER_SAMPLES)
        edge = np.concatenate([
            np.column_stack([-0.5 * one, tv]), np.column_stack([(w - 0.5) * one, tv]),
            np.column_stack([tu, -0.5 * one]), np.column_stack([tu, (h - 0.5) * one])])
        xy = undistort_points(edge, K, camera.dist)
        if not np.all(np.isfinite(xy)):
            raise MdhInputError(f"camera {camera.id}: the distortion model cannot be inverted at the image border")
        u = K[0, 0] * xy[:, 0] + K[0, 2]
        v = K[1, 1] * xy[:, 1] + K[1, 2]
        u_lo, u_hi, v_lo, v_hi = u.min(), u.max(), v.min(), v.max()
    else:
        u_lo, u_hi, v_lo, v_hi = -0.5, w - 0.5, -0.5, h - 0.5
    u_min = math.floor(u_lo + 0.5) - margin_px
    v_min = math.floor(v_lo + 0.5) - margin_px
    wr = (math.ceil(u_hi + 0.5) + margin_px - u_min) * s
    hr = (math.ceil(v_hi + 0.5) + margin_px - v_min) * s
    K_r = np.array([[s * K[0, 0], 0.0, s * (K[0, 2] - u_min + 0.5) - 0.5],
                    [0.0, s * K[1, 1], s * (K[1, 2] - v_min + 0.5) - 0.5],
                    [0.0, 0.0, 1.0]])
    return K_r, (int(wr), int(hr)), (float(u_min), float(v_min))


def distortion_maps(camera, K_render, supersample=1):
    """``cv2.remap`` maps from the render to the (supersampled) distorted image.

    Returns
    -------
    map_u, map_v : ndarray, shape (s h, s w), float32
        Render pixel coordinates seen by each supersampled output pixel.
    """
    w, h = camera.image_size
    s = int(supersample)
    sub = (np.arange(s) + 0.5) / s - 0.5
    us = (np.arange(w)[:, None] + sub[None, :]).ravel()
    vs = (np.arange(h)[:, None] + sub[None, :]).ravel()
    U, V = np.meshgrid(us, vs)
    xy = undistort_points(np.stack([U, V], axis=-1), camera.K, camera.dist)
    if not np.all(np.isfinite(xy)):
        raise MdhInputError(f"camera {camera.id}: the distortion model cannot be inverted inside the image")
    map_u = K_render[0, 0] * xy[..., 0] + K_render[0, 2]
    map_v = K_render[1, 1] * xy[..., 1] + K_render[1, 2]
    return map_u.astype(np.float32), map_v.astype(np.float32)


def sensor_image(render_linear, maps, supersample, bit_depth, white_level, read_noise_dn, photon_e_per_dn, rng,
                 gain=None, black_level_dn=0.0):
    """Sensor data from a linear render.

    Parameters
    ----------
    render_linear : ndarray, shape (hr, wr), float
        Linear radiance, 1.0 = a white surface under the full key + fill light.
    maps : (map_u, map_v)
        From :func:`distortion_maps`.
    supersample : int
    bit_depth : {8, 12, 16}
        8 -> uint8; 12 and 16 -> uint16 (12-bit data keeps values <= 4095).
    white_level : float
        Fraction of full scale that radiance 1.0 reaches.
    read_noise_dn : float
        Gaussian read noise (DN of this bit depth).
    photon_e_per_dn : float
        Electrons per DN for photon shot noise; 0 = no shot noise.
    rng : numpy.random.Generator
    gain : float or ndarray, shape (h, w), optional
        Light reaching each output pixel relative to the render: the lamps' flicker over the
        exposure times the hot spot and vignetting (:mod:`synthetic.imaging`); None = 1.
    black_level_dn : float
        Offset added after the noise, before clipping to ``[0, full scale]`` (DN).

    Returns
    -------
    image : ndarray, shape (h, w), uint8 or uint16
    """
    img = cv2.remap(np.asarray(render_linear, np.float32), maps[0], maps[1], cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_REPLICATE)
    s = int(supersample)
    if s > 1:
        h, w = img.shape[0] // s, img.shape[1] // s
        img = img.reshape(h, s, w, s).mean(axis=(1, 3))
    fs = full_scale_dn(bit_depth)
    signal = img.astype(np.float64) * white_level * fs
    if gain is not None:
        signal = signal * gain
    dtype = np.uint8 if bit_depth == 8 else np.uint16
    out = add_sensor_noise(signal, read_noise_dn, photon_e_per_dn if photon_e_per_dn > 0 else None, np.float64, rng)
    if black_level_dn:
        out = out + black_level_dn
    return np.clip(np.rint(out), 0, fs).astype(dtype)


def pattern_texture(kind, size=1024, radius_fraction=None, card="square"):
    """Printed target pattern as a float texture in Blender's row order (bottom row first).

    Texture coordinates ``(s, t)`` in [0, 1]^2 map to pattern coordinates ``x = 2 s - 1``,
    ``y = 1 - 2 t`` (in card half-sizes; y down like the image). Quadrant: the disc of radius
    ``radius_fraction`` is black where ``x y > 0``; dot: the disc is black. White elsewhere.
    The texel is area-sampled (4 x 4 samples) so that edges are antialiased symmetrically.

    Returns
    -------
    rgba : ndarray, shape (size, size, 4), float32
    """
    if kind not in ("quadrant", "dot"):
        raise MdhInputError(f"target kind must be quadrant or dot, got {kind!r}")
    r = float(radius_fraction)
    k = 4
    sub = (np.arange(k) + 0.5) / k
    idx = (np.arange(size)[:, None] + sub[None, :]).ravel() / size
    S, T = np.meshgrid(idx, idx)        # rows: t (bottom first), columns: s
    x, y = 2 * S - 1, 1 - 2 * T
    inside = x * x + y * y <= r * r
    black = inside & (x * y > 0) if kind == "quadrant" else inside
    val = 1.0 - black.reshape(size, k, size, k).mean(axis=(1, 3))
    rgba = np.ones((size, size, 4), np.float32)
    rgba[..., :3] = val[..., None]
    return rgba

