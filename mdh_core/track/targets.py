"""Synthetic crash-target images with exact subpixel centres.

Used by the detector tests, the tracking benchmark and, through
:func:`mdh_core.track.detectors.model_template`, as template models for the tracker.

Target geometry (in the target's own plane, offsets ``p = (x, y)`` in px before the
view transform, x right, y down like the image):

- ``"quadrant"``: a disc of radius ``radius_px`` split into four quadrants by the
  lines ``x = 0`` and ``y = 0``. The quadrants with ``x * y > 0`` (top-left and
  bottom-right at ``angle_deg = 0``) have the ``black`` level, the other two and the
  background outside the disc the ``white`` level (a printed sticker on a light
  surface: two black quarter discs that touch at the centre).
  **Centre**: the crossing point of the two dividing lines (= the disc centre).
- ``"dot"``: a disc of radius ``radius_px`` at the ``black`` level on a ``white``
  background. **Centre**: the disc centre. For a bright dot on a dark background
  pass ``black`` > ``white``.

The pattern is mapped into the image by ``uv = centre_uv_px + M @ p`` with
``M = affine @ R(angle_deg)``; ``R`` rotates by ``angle_deg`` (clockwise on screen,
since v points down). An affine view keeps the centre at ``centre_uv_px`` exactly.

Pixel values are area integrals over the pixel footprint of the pattern blurred by an
optional Gaussian PSF (computed on a grid ``supersample`` times finer than the pixels,
symmetric about each pixel centre, with edge cells integrated on a lattice), then noised
(photon shot noise and Gaussian read noise) and quantised. Pixel ``(u, v)`` covers ``[u - 0.5, u + 0.5] x
[v - 0.5, v + 0.5]`` (the centre of the top-left pixel is ``(0, 0)``).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from mdh_core.errors import MdhInputError
from mdh_core.track.options import KINDS  # re-exported: the patterns rendered here

#: Default (black, white) levels per output dtype; uint16 means 12-bit data (DN).
DEFAULT_LEVELS = {
    np.dtype(np.uint8): (20.0, 230.0),
    np.dtype(np.uint16): (240.0, 3000.0),
    np.dtype(np.float32): (0.0, 1.0),
    np.dtype(np.float64): (0.0, 1.0),
}
#: Fine cells (1/supersample px) on an edge of the pattern are integrated with a Fibonacci
#: lattice of this many samples (a rank-1 lattice with generator EDGE_LATTICE_GENERATOR):
#: every sample has its own u and its own v, so even an edge parallel to a pixel axis is
#: located to 1/(89 supersample) px (a regular n x n grid would quantise it to 1/n of a cell
#: and bias the centre by up to half that).
EDGE_LATTICE_SIZE = 89
EDGE_LATTICE_GENERATOR = 55
#: The Gaussian blur kernel is truncated at this many sigmas (dimensionless).
BLUR_TRUNCATE_SIGMAS = 4.0


def view_matrix(angle_deg: float = 0.0, affine=None) -> np.ndarray:
    """The 2x2 matrix ``M = affine @ R(angle_deg)`` mapping target offsets to image offsets.

    Parameters
    ----------
    angle_deg : float
        In-plane rotation of the pattern, degrees (clockwise on screen, v down).
    affine : array-like, shape (2, 2), optional
        Local affine of the view (foreshortening, scale, shear), image px per target px.

    Returns
    -------
    M : ndarray, shape (2, 2), float64
    """
    a = math.radians(float(angle_deg))
    rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    if affine is None:
        return rot
    aff = np.asarray(affine, dtype=np.float64)
    if aff.shape != (2, 2) or not np.all(np.isfinite(aff)) or abs(np.linalg.det(aff)) < 1e-9:
        raise MdhInputError(f"target affine must be a finite, invertible 2x2 matrix, got {aff.tolist()}")
    return aff @ rot


def tilt_affine(tilt_deg: float, axis_deg: float = 0.0, scale: float = 1.0) -> np.ndarray:
    """Affine of a flat target seen tilted by ``tilt_deg`` about an in-image axis.

    The target is foreshortened by ``cos(tilt)`` perpendicular to the tilt axis, which
    makes ``axis_deg`` with the u axis.

    Returns
    -------
    affine : ndarray, shape (2, 2), image px per target px
    """
    a = math.radians(axis_deg)
    rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    return scale * rot @ np.diag([1.0, math.cos(math.radians(tilt_deg))]) @ rot.T


def _pattern(kind: str, x: np.ndarray, y: np.ndarray, radius: float) -> np.ndarray:
    """Fraction of ``black`` (1) or ``white`` (0) at target-plane points."""
    inside = x * x + y * y <= radius * radius
    if kind == "quadrant":
        return (inside & (x * y > 0)).astype(np.float32)
    return inside.astype(np.float32)


def _edge_lattice() -> tuple[np.ndarray, np.ndarray]:
    """Sample offsets (du, dv) in (-0.5, 0.5) of the Fibonacci lattice, point-symmetric about 0.

    With centred indices k = -(n-1)/2 .. (n-1)/2 (n odd), du = k / n and dv = cmod(k g, n) / n,
    where cmod maps to -(n-1)/2 .. (n-1)/2; both are odd functions of k, so the lattice is
    symmetric about the pixel centre and keeps rendered centres exact.
    """
    n, g = EDGE_LATTICE_SIZE, EDGE_LATTICE_GENERATOR
    k = np.arange(n) - (n - 1) // 2
    cm = (k * g + (n - 1) // 2) % n - (n - 1) // 2
    return k / n, cm / n


def _check_render_args(kind, size_wh, centre_uv_px, radius_px, supersample, blur_sigma_px, noise_sigma):
    if kind not in KINDS:
        raise MdhInputError(f"target kind must be one of {KINDS}, got {kind!r}")
    w, h = (int(s) for s in size_wh)
    if w < 1 or h < 1:
        raise MdhInputError(f"image size must be positive, got {tuple(size_wh)}")
    c = np.asarray(centre_uv_px, dtype=np.float64)
    if c.shape != (2,) or not np.all(np.isfinite(c)):
        raise MdhInputError(f"target centre must be a finite (u, v) pair, got {centre_uv_px!r}")
    if not (math.isfinite(radius_px) and radius_px > 0):
        raise MdhInputError(f"target radius must be positive, got {radius_px!r}")
    if int(supersample) < 1:
        raise MdhInputError(f"supersample must be >= 1, got {supersample!r}")
    if blur_sigma_px < 0 or noise_sigma < 0:
        raise MdhInputError(f"blur and noise sigmas must be >= 0, got {blur_sigma_px!r}, {noise_sigma!r}")
    return w, h, c


def render_coverage(kind, size_wh, centre_uv_px, radius_px, angle_deg=0.0, affine=None, supersample=8,
                    blur_sigma_px=0.0):
    """Fraction of each pixel covered by the pattern's ``black`` part, optionally blurred.

    The pattern is integrated over fine cells of 1/``supersample`` px (cells on an edge of the
    pattern with a Fibonacci lattice, see ``EDGE_LATTICE_SIZE``), the fine image is blurred by
    the Gaussian PSF (a continuous-domain blur, sampled 8x finer than the pixels), and the fine
    cells are averaged over each pixel's footprint. Blurring the pixel image instead would
    model a kernel of deltas at integer offsets, whose result is not smooth between pixels.
    Only the bounding box of the target (plus the PSF's reach) is rendered.

    Parameters
    ----------
    kind : {"quadrant", "dot"}
    size_wh : (int, int)
        Image width and height, px.
    centre_uv_px : (float, float)
        Exact target centre, px (pixel-centre convention, see module doc).
    radius_px : float
        Disc radius in the target plane, px (before ``affine``).
    angle_deg, affine
        See :func:`view_matrix`.
    supersample : int
        Fine cells per pixel along each axis.
    blur_sigma_px : float
        Gaussian PSF sigma, px (0: none).

    Returns
    -------
    coverage : ndarray, shape (h, w), float32 in [0, 1]
    """
    w, h, c = _check_render_args(kind, size_wh, centre_uv_px, radius_px, supersample, blur_sigma_px, 0.0)
    m = view_matrix(angle_deg, affine)
    m_inv = np.linalg.inv(m)
    s = int(supersample)
    pad = 1.0 + (math.ceil(BLUR_TRUNCATE_SIGMAS * blur_sigma_px) if blur_sigma_px > 0 else 0)
    half_u = radius_px * math.hypot(m[0, 0], m[0, 1]) + pad
    half_v = radius_px * math.hypot(m[1, 0], m[1, 1]) + pad
    u0, u1 = max(0, math.floor(c[0] - half_u)), min(w - 1, math.ceil(c[0] + half_u))
    v0, v1 = max(0, math.floor(c[1] - half_v)), min(h - 1, math.ceil(c[1] + half_v))
    cov = np.zeros((h, w), np.float32)
    if u0 > u1 or v0 > v1:
        return cov
    # Fine-cell centres, symmetric about each pixel centre: (k + 0.5) / s - 0.5.
    sub = (np.arange(s) + 0.5) / s - 0.5
    du = (np.arange(u0, u1 + 1)[:, None] + sub[None, :]).ravel() - c[0]
    dv = (np.arange(v0, v1 + 1)[:, None] + sub[None, :]).ravel() - c[1]
    dU, dV = np.meshgrid(du, dv)
    fine = _pattern(kind, m_inv[0, 0] * dU + m_inv[0, 1] * dV, m_inv[1, 0] * dU + m_inv[1, 1] * dV,
                    float(radius_px))
    # Cells whose 3x3 neighbourhood holds both values lie on an edge: integrate them properly.
    k3 = np.ones((3, 3), np.uint8)
    edge = cv2.dilate(fine, k3) != cv2.erode(fine, k3)
    ev, eu = np.nonzero(edge)
    lu, lv = _edge_lattice()
    eU = du[eu][:, None] + lu[None, :] / s
    eV = dv[ev][:, None] + lv[None, :] / s
    fine[ev, eu] = _pattern(kind, m_inv[0, 0] * eU + m_inv[0, 1] * eV, m_inv[1, 0] * eU + m_inv[1, 1] * eV,
                            float(radius_px)).mean(axis=1)
    if blur_sigma_px > 0:
        sig = blur_sigma_px * s
        k = 2 * math.ceil(BLUR_TRUNCATE_SIGMAS * sig) + 1
        fine = cv2.GaussianBlur(fine, (k, k), sigmaX=sig, sigmaY=sig, borderType=cv2.BORDER_REFLECT)
    nv, nu = v1 - v0 + 1, u1 - u0 + 1
    cov[v0:v1 + 1, u0:u1 + 1] = fine.reshape(nv, s, nu, s).mean(axis=(1, 3))
    return cov


def gaussian_blur(image: np.ndarray, sigma_px: float) -> np.ndarray:
    """Gaussian blur of a pixel image (reflecting border), float32.

    Note: blurring *pixels* models a PSF made of deltas at integer offsets; the result is
    not smooth between pixels, so subpixel-exact truth should pass ``blur_sigma_px`` to
    :func:`render_coverage` / :func:`render_target` instead (blur on the fine grid).
    """
    img = np.asarray(image, dtype=np.float32)
    if sigma_px <= 0:
        return img.copy()
    k = 2 * math.ceil(BLUR_TRUNCATE_SIGMAS * sigma_px) + 1
    return cv2.GaussianBlur(img, (k, k), sigmaX=sigma_px, sigmaY=sigma_px, borderType=cv2.BORDER_REFLECT)


def add_sensor_noise(signal_dn, read_noise_dn=0.0, photon_e_per_dn=None, dtype=np.uint16, rng=None):
    """Photon shot noise and Gaussian read noise, then quantisation to ``dtype``.

    Parameters
    ----------
    signal_dn : ndarray, shape (h, w), float
        Noise-free mean signal in digital numbers (DN).
    read_noise_dn : float
        Standard deviation of additive Gaussian read noise, DN.
    photon_e_per_dn : float, optional
        Conversion gain, electrons per DN; the signal in electrons is Poisson distributed.
        ``None``: no shot noise.
    dtype : numpy dtype
        uint8 or uint16 (rounded and clipped to the dtype's range) or float32/float64
        (no rounding or clipping).
    rng : numpy.random.Generator, optional

    Returns
    -------
    image : ndarray, shape (h, w), ``dtype``
    """
    rng = np.random.default_rng() if rng is None else rng
    out = np.asarray(signal_dn, dtype=np.float64)
    if photon_e_per_dn is not None:
        if photon_e_per_dn <= 0:
            raise MdhInputError(f"photon_e_per_dn must be positive, got {photon_e_per_dn!r}")
        out = rng.poisson(np.clip(out, 0, None) * photon_e_per_dn) / photon_e_per_dn
    if read_noise_dn > 0:
        out = out + rng.normal(0.0, read_noise_dn, size=out.shape)
    dt = np.dtype(dtype)
    if dt.kind == "f":
        return out.astype(dt)
    if dt not in (np.dtype(np.uint8), np.dtype(np.uint16)):
        raise MdhInputError(f"image dtype must be uint8, uint16 or float, got {dt}")
    info = np.iinfo(dt)
    return np.clip(np.rint(out), info.min, info.max).astype(dt)


def render_target(kind, size_wh, centre_uv_px, radius_px, angle_deg=0.0, affine=None, supersample=8,
                  blur_sigma_px=0.0, noise_sigma=0.0, black=None, white=None, dtype=np.uint8, rng=None,
                  photon_e_per_dn=None):
    """Render one target with an exact subpixel centre.

    Parameters
    ----------
    kind : {"quadrant", "dot"}
        See the module docstring for the patterns and their centres.
    size_wh : (int, int)
        Image width and height, px.
    centre_uv_px : (float, float)
        Exact centre, px; the centre of the top-left pixel is (0, 0).
    radius_px : float
        Disc radius in the target plane, px (the image radius when ``affine`` is None).
    angle_deg : float
        In-plane rotation, degrees.
    affine : array-like, shape (2, 2), optional
        View affine (foreshortening/scale/shear) applied after the rotation, see
        :func:`tilt_affine`.
    supersample : int
        Area-integration samples per pixel along each axis.
    blur_sigma_px : float
        Gaussian PSF sigma, px (0: none).
    noise_sigma : float
        Gaussian read noise sigma, DN (0: none).
    black, white : float, optional
        Levels of the pattern's black part and of its white part/background, DN.
        Default per dtype: uint8 (20, 230), uint16 = 12-bit (240, 3000), float (0, 1).
    dtype : numpy dtype
        uint8, uint16 or float32/float64.
    rng : numpy.random.Generator, optional
        Noise source.
    photon_e_per_dn : float, optional
        Conversion gain (e-/DN) for photon shot noise; ``None``: no shot noise.

    Returns
    -------
    image : ndarray, shape (h, w), ``dtype``
    """
    dt = np.dtype(dtype)
    if dt not in DEFAULT_LEVELS:
        raise MdhInputError(f"image dtype must be uint8, uint16 or float, got {dt}")
    lo, hi = DEFAULT_LEVELS[dt]
    black = lo if black is None else float(black)
    white = hi if white is None else float(white)
    _check_render_args(kind, size_wh, centre_uv_px, radius_px, supersample, blur_sigma_px, noise_sigma)
    cov = render_coverage(kind, size_wh, centre_uv_px, radius_px, angle_deg, affine, supersample, blur_sigma_px)
    signal = white + (black - white) * cov.astype(np.float64)
    return add_sensor_noise(signal, noise_sigma, photon_e_per_dn, dt, rng)


#: The blur line of :func:`motion_blur_kernel` is integrated by this many samples per px (midpoint
#: rule, >= 2 samples).
MOTION_BLUR_SAMPLES_PER_PX = 4


def motion_blur_kernel(blur_px) -> np.ndarray:
    """Point-symmetric kernel of a uniform motion along the segment ``[-blur_px / 2, blur_px / 2]``.

    The segment is integrated by the midpoint rule (:data:`MOTION_BLUR_SAMPLES_PER_PX`), each
    sample splatted bilinearly; samples come in pairs ``+s, -s``, so the kernel is exactly
    point-symmetric about its centre pixel and blurring a point-symmetric pattern with it
    cannot move the pattern's centre.

    Parameters
    ----------
    blur_px : (float, float)
        Displacement (u, v) of the pattern during the exposure, px.

    Returns
    -------
    kernel : ndarray, shape (2 m + 1, 2 m + 1), float32
        Sums to 1; centre pixel ``(m, m)``.
    """
    bu, bv = float(blur_px[0]), float(blur_px[1])
    length = math.hypot(bu, bv)
    m = math.ceil(0.5 * length) + 1
    k = np.zeros((2 * m + 1, 2 * m + 1), np.float64)
    n = max(2, math.ceil(MOTION_BLUR_SAMPLES_PER_PX * length))
    f = (np.arange(n) + 0.5) / n - 0.5
    x, y = m + f * bu, m + f * bv
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = x - x0, y - y0
    x0, y0 = x0.astype(np.intp), y0.astype(np.intp)
    # the four bilinear splats of each sample, in the order of the samples (np.add.at sums in order)
    rows = np.stack([y0, y0, y0 + 1, y0 + 1], axis=1).ravel()
    cols = np.stack([x0, x0 + 1, x0, x0 + 1], axis=1).ravel()
    wts = np.stack([(1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy], axis=1).ravel()
    np.add.at(k, (rows, cols), wts)
    k = 0.5 * (k + k[::-1, ::-1])          # exact symmetry against rounding of the splats
    return (k / k.sum()).astype(np.float32)
