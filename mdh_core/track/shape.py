"""Measuring a target's kind, polarity and radius from its seed frame (a click alone).

:func:`measure_target_shape` correlates rendered targets with the image near a click: every
kind not given (``quadrant``, ``dot``), both polarities of a dot unless one is given (a quadrant
target is dark unless given: :data:`QUADRANT_POLARITIES`), and a radius grid unless the radius is
given. Both polarities come from one correlation: a bright template is
``1 - dark``, so its normalised cross-correlation (NCC) is the negative of the dark one's.

Radius grids (unless the radius is given):

- quadrant targets: :data:`QUADRANT_RADII_PX` (2.5-48 px, always at full resolution, 12 in-plane
  angles: the search of earlier versions);
- dots: :data:`DOT_RADII_PX` (1.8-165 px, to measure 2-150 px), coarse to fine: a radius above
  :data:`FULL_RES_MAX_RADIUS_PX` is correlated on the window around the click downsampled
  (``cv2.INTER_AREA``) by the power of two that brings it to 12-24 px, so every radius costs
  about the same.

For both kinds the window is sized from the radius (``detectors.template_size_px``); a radius
whose disc (plus the search radius and :data:`DOT_EDGE_PX`) does not fit in the image is not
tried, one whose template margin only does is tried with the image's edge repeated (a car target
of radius 11 px 19 px from the border was measured as 9 px or not at all).

The grid is searched coarse to fine (:data:`RADIUS_COARSE_STEP`, :data:`ANGLE_COARSE_STEP`,
:data:`ANGLE_FINE_SPAN_DEG`): every 3rd radius at every 2nd angle, then the radii within 3 grid
steps of the best at the angles within 30 deg of its angle (about a quarter of the correlations;
the same radii as the whole grid on rendered targets). The best grid radius is refined by a
parabola through the NCC peaks of it and its two grid neighbours over log radius (grid steps of
~9 %, refined to ~1 %).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from mdh_core.track.detectors import template_size_px
from mdh_core.track.targets import KINDS, render_target

#: Quadrant radii tried, px (geometric steps of ~9 %; correlation_advanced's affine fit absorbs the rest).
QUADRANT_RADII_PX = tuple(float(r) for r in np.geomspace(2.5, 48.0, 34))
#: Dot radii tried, px: ~9 % steps from 1.8 to 165 px (a 2 px or a 150 px dot has grid neighbours).
DOT_RADII_PX = tuple(float(r) for r in np.geomspace(1.8, 165.0, 53))
#: Radii up to this are correlated at full resolution, px; larger ones on a window downsampled by
#: 2, 4, 8, ... to at most this radius.
FULL_RES_MAX_RADIUS_PX = 24.0
#: A template's margin (background ring) may reach past the image border when its disc and
#: this many px around it lie inside; the missing background is the edge pixels repeated.
DOT_EDGE_PX = 2.0
#: In-plane angles tried for quadrant targets, degrees (the pattern repeats every 180 deg);
#: the largest angle error, 7.5 deg, is well inside correlation_advanced's ~20 deg reach.
ANGLE_GRID_DEG = tuple(float(a) for a in np.arange(0.0, 180.0, 15.0))
#: Polarities tried for a quadrant target whose polarity is not given: dark only. A dark and a
#: bright quadrant pattern differ only outside the disc (the bright one is the dark one turned by
#: 90 deg), so on a target seen badly (a carrier cut by a nearer object) the background's noise
#: would decide; quadrant stickers are black on white.
QUADRANT_POLARITIES = ("dark",)
#: Coarse to fine (radius measured): first every RADIUS_COARSE_STEP-th grid radius (~30 % steps)
#: at every ANGLE_COARSE_STEP-th grid angle (30 deg steps for quadrants: at most 15 deg off, the
#: NCC still peaks at the right radius), then the grid radii within RADIUS_COARSE_STEP steps of
#: the best coarse radius at the grid angles within ANGLE_FINE_SPAN_DEG of its angle (the
#: refinement of the log radius uses these, so all fine radii share the angles). About a quarter
#: of the correlations of the whole grid (quadrants 72 + 35 instead of 408).
RADIUS_COARSE_STEP = 3
ANGLE_COARSE_STEP = 2
ANGLE_FINE_SPAN_DEG = 30.0
#: Supersampling of the cheap templates used only for the grid search.
SHAPE_SEARCH_SUPERSAMPLE = 2
#: Blur of those templates, px (as detectors.TEMPLATE_BLUR_PX).
SHAPE_SEARCH_BLUR_PX = 0.7


@lru_cache(maxsize=2048)
def search_template(kind: str, radius_px: float, angle_deg: float, polarity: str) -> np.ndarray:
    """Cheap rendered template (coarse supersampling) for the grid search, read-only float32.

    Shape (s, s) with ``s = detectors.template_size_px(radius_px)``, target centre at (s // 2, s // 2);
    levels 0 (black part) and 1 for ``"dark"``, swapped for ``"bright"``.
    """
    s = template_size_px(radius_px)
    black, white = (0.0, 1.0) if polarity == "dark" else (1.0, 0.0)
    t = render_target(kind, (s, s), (s // 2, s // 2), radius_px, angle_deg=angle_deg,
                      supersample=SHAPE_SEARCH_SUPERSAMPLE, blur_sigma_px=SHAPE_SEARCH_BLUR_PX,
                      black=black, white=white, dtype=np.float32)
    t.setflags(write=False)
    return t


@dataclass(frozen=True)
class ShapeFit:
    """The best rendered target near a click.

    Attributes
    ----------
    kind : {"quadrant", "dot"}
    polarity : {"dark", "bright"}
    radius_px : float
        Apparent radius, px (refined between grid radii when measured).
    angle_deg : float
        In-plane angle, degrees (0 for dots).
    score : float
        NCC peak in [-1, 1]; -inf when no template fitted inside the image.
    u, v : float
        Where the peak lies, px (to the searched level's pixel: 1 px up to
        :data:`FULL_RES_MAX_RADIUS_PX`, 2, 4, ... px above).
    """

    kind: str
    polarity: str
    radius_px: float
    angle_deg: float
    score: float
    u: float = math.nan
    v: float = math.nan


def _level_factor(radius_px: float) -> int:
    """Downsampling factor (1, 2, 4, ...) that brings ``radius_px`` to <= FULL_RES_MAX_RADIUS_PX."""
    f = 1
    while radius_px / f > FULL_RES_MAX_RADIUS_PX:
        f *= 2
    return f


def _window(img, iu, iv, half_px, f, inside_px=None):
    """Square window of ``2 * half_px + 1`` coarse px around (iu, iv), downsampled by ``f``.

    None when it leaves the image, unless ``inside_px`` is given and (iu, iv) lies at least that
    far inside: then the missing part is the image's edge row/column repeated (``BORDER_REPLICATE``).
    """
    n = (2 * half_px + 1) * f
    u0, v0 = iu - half_px * f - f // 2, iv - half_px * f - f // 2
    h, w = img.shape[:2]
    pads = (max(0, -v0), max(0, v0 + n - h), max(0, -u0), max(0, u0 + n - w))
    if any(pads):
        if inside_px is None or not (inside_px <= iu < w - inside_px and inside_px <= iv < h - inside_px):
            return None
        win = img[v0 + pads[0]:v0 + n - pads[1], u0 + pads[2]:u0 + n - pads[3]].astype(np.float32)
        win = cv2.copyMakeBorder(win, *pads, cv2.BORDER_REPLICATE)
    else:
        win = img[v0:v0 + n, u0:u0 + n].astype(np.float32)
    return win if f == 1 else cv2.resize(win, (2 * half_px + 1, 2 * half_px + 1), interpolation=cv2.INTER_AREA)


def _peaks(img, iu, iv, kind, radius_px, search_radius_px, angles):
    """Best dark and bright NCC of one radius: ((score, angle_deg, u, v) dark, (...) bright), or None.

    Peaks anywhere in the square of +-``search_radius_px`` (at the searched level) around (iu, iv).
    """
    f = 1 if kind == "quadrant" else _level_factor(radius_px)    # quadrants: full resolution, as before
    r_c = radius_px / f
    rs = max(1, math.ceil(search_radius_px / f))
    s = template_size_px(r_c)
    half = s // 2 + rs
    # The template's margin may reach past the image (the background repeated) when the disc lies inside.
    win = _window(img, iu, iv, half, f, radius_px + search_radius_px + DOT_EDGE_PX)
    if win is None:
        return None
    origin = iu - half * f - f // 2 + (s // 2) * f + (f - 1) / 2.0, iv - half * f - f // 2 + (s // 2) * f + (f - 1) / 2.0
    dark, bright = (-math.inf, 0.0, math.nan, math.nan), (-math.inf, 0.0, math.nan, math.nan)
    for a in angles:
        res = cv2.matchTemplate(win, search_template(kind, r_c, a, "dark"), cv2.TM_CCOEFF_NORMED)
        res[~np.isfinite(res)] = 0.0      # constant window: no correlation
        lo, hi, (j_lo, i_lo), (j_hi, i_hi) = cv2.minMaxLoc(res)
        if hi > dark[0]:
            dark = (float(hi), a, origin[0] + j_hi * f, origin[1] + i_hi * f)
        if -lo > bright[0]:
            bright = (float(-lo), a, origin[0] + j_lo * f, origin[1] + i_lo * f)
    return dark, bright


def _refine_log_radius(radii, scores, k):
    """Parabola vertex over log radius through grid points k-1, k, k+1 (the grid radius at an end)."""
    if k == 0 or k == len(radii) - 1 or not all(math.isfinite(scores[i]) for i in (k - 1, k, k + 1)):
        return radii[k]
    y0, y1, y2 = scores[k - 1], scores[k], scores[k + 1]
    den = y0 - 2.0 * y1 + y2
    if den >= 0:
        return radii[k]
    x = min(max(0.5 * (y0 - y2) / den, -0.5), 0.5)
    step = math.log(radii[k + 1] / radii[k - 1]) / 2.0
    return radii[k] * math.exp(x * step)


def radius_grid_px(kind: str) -> tuple:
    """The radii tried for ``kind`` when the radius is measured, px."""
    return QUADRANT_RADII_PX if kind == "quadrant" else DOT_RADII_PX


def measure_target_shape(image, uv_px, kind=None, polarity=None, radius_px=None, search_radius_px=4.0):
    """Kind, polarity, radius and in-plane angle of the target centred near ``uv_px``.

    Parameters
    ----------
    image : ndarray, shape (h, w)
        Grey image (any numeric dtype).
    uv_px : (float, float)
        The click, px.
    kind : {"quadrant", "dot"}, optional
        Known kind (default: both tried).
    polarity : {"dark", "bright"}, optional
        Known polarity (default: both tried for dots, :data:`QUADRANT_POLARITIES` for quadrants).
    radius_px : float, optional
        Known apparent radius, px (default: measured over :func:`radius_grid_px`).
    search_radius_px : float
        How far the target centre may lie from ``uv_px``, px.

    Returns
    -------
    ShapeFit
        The best NCC over all hypotheses (score -inf when none fits inside the image).
    """
    img = np.asarray(image)
    iu, iv = int(round(float(uv_px[0]))), int(round(float(uv_px[1])))
    best = ShapeFit(kind or KINDS[0], polarity or "dark", float(radius_px or radius_grid_px(kind or KINDS[0])[0]),
                    0.0, -math.inf)
    for k in (kind,) if kind else KINDS:
        radii = radius_grid_px(k) if radius_px is None else (float(radius_px),)
        angles = ANGLE_GRID_DEG if k == "quadrant" else (0.0,)
        pols = (polarity,) if polarity else QUADRANT_POLARITIES if k == "quadrant" else ("dark", "bright")
        for p, (scores, hyps) in _search_radii(img, iu, iv, k, radii, angles, search_radius_px, pols).items():
            i = int(np.argmax(scores))
            if scores[i] > best.score:
                r = radii[i] if radius_px is not None else _refine_log_radius(radii, scores, i)
                _, a, pu, pv = hyps[i]
                best = ShapeFit(k, p, float(r), float(a), float(scores[i]), float(pu), float(pv))
    return best


def angles_near(angles, centre_deg, span_deg):
    """The grid angles within ``span_deg`` of ``centre_deg`` (modulo 180 deg)."""
    return tuple(a for a in angles if abs((a - centre_deg + 90.0) % 180.0 - 90.0) <= span_deg + 1e-9)


def _search_radii(img, iu, iv, kind, radii, angles, search_radius_px, pols):
    """Best NCC per radius of each polarity in ``pols``, coarse to fine when ``radii`` is a grid.

    Returns dict polarity -> (scores, hypotheses): ``scores[i]`` the best NCC of ``radii[i]``
    (-inf when not tried or not inside the image), ``hypotheses[i]`` (score, angle_deg, u, v).
    The fine stage's radii all share one angle set (per polarity), as the log-radius parabola
    (:func:`_refine_log_radius`) needs.
    """
    n = len(radii)
    none = (-math.inf, 0.0, math.nan, math.nan)

    def run(idx, angs):
        got = {}
        for i in idx:
            pk = _peaks(img, iu, iv, kind, radii[i], search_radius_px, angs)
            got[i] = pk if pk is not None else (none, none)
        return got

    def table(got, p):
        j = 0 if p == "dark" else 1
        hyps = [got[i][j] if i in got else none for i in range(n)]
        return [h[0] for h in hyps], hyps

    if n <= 2 * RADIUS_COARSE_STEP + 1:
        got = run(range(n), angles)
        return {p: table(got, p) for p in pols}
    coarse_idx = sorted(set(range(0, n, RADIUS_COARSE_STEP)) | {n - 1})
    coarse = run(coarse_idx, angles[::ANGLE_COARSE_STEP])
    out = {}
    fine_cache = {}
    for p in pols:
        scores, hyps = table(coarse, p)
        k = int(np.argmax(scores))
        if not math.isfinite(scores[k]):
            out[p] = (scores, hyps)
            continue
        angs = angles_near(angles, hyps[k][1], ANGLE_FINE_SPAN_DEG) if len(angles) > 1 else angles
        idx = range(max(0, k - RADIUS_COARSE_STEP), min(n, k + RADIUS_COARSE_STEP + 1))
        key = (idx.start, idx.stop, angs)
        if key not in fine_cache:          # dark and bright come from one correlation
            fine_cache[key] = run(idx, angs)
        out[p] = table(fine_cache[key], p)
    return out




#: Extent fit (:func:`quadrant_extent_radius`): the rays sampled in each quarter sector lie within
#: this of the sector's bisector, degrees ...
EXTENT_SECTOR_SPAN_DEG = 38.0
#: ... this many rays per sector (evenly over the span) ...
EXTENT_RAYS_PER_SECTOR = 11
#: ... sampled from this to this many model radii along each ray (dimensionless) ...
EXTENT_T_RANGE = (0.3, 1.35)
#: ... in steps of this many px (bilinear interpolation of the pixels).
EXTENT_STEP_PX = 0.25
#: The pattern's radius is searched within these factors on the model radius (dimensionless) ...
EXTENT_FACTOR_RANGE = (0.75, 1.35)
#: ... on a grid of this relative step (refined by a parabola through the best and its neighbours) ...
EXTENT_FACTOR_STEP = 0.015
#: ... with the camera's blur (Gaussian sigma, px) one of these; the best fit's blur and its
#: neighbours are refined by a parabola too (blur and radius are confounded on a small target:
#: 0.1 px of blur moves the radius of a 3.5 px quadrant by ~3 %).
EXTENT_BLURS_PX = (0.3, 0.45, 0.6, 0.75, 0.9, 1.05, 1.2, 1.4, 1.65, 1.9, 2.2)
#: The fast fit descends that grid from this blur, px (the cameras' usual 0.6-1.1 px).
EXTENT_START_BLUR_PX = 0.9
#: The pixel's blurred footprint (a Gaussian convolved with the 1 px box) is integrated over this
#: many kernel samples per axis.
EXTENT_KERNEL_SAMPLES = 11
#: The view is then refined from the extent along this many groups of ray directions (contiguous
#: runs of the rays of the dark sectors, each group's radius fitted alone at the blur found), an
#: ellipse fitted to them by linear least squares, at most this many rounds (each resampled
#: through the view so far, for the carrier to cancel; the first round from an affine fit biased by
#: the carrier overshoots, the next converge) ...
EXTENT_DIRECTION_GROUPS = 4
EXTENT_SHAPE_ROUNDS = 6
#: ... or until the fitted ellipse's axes lie within this of the view's (relative, on the squared axes).
EXTENT_SHAPE_TOL = 0.01
#: ... unless the ellipse's axes differ by more than this factor (dimensionless).
EXTENT_MAX_ANISOTROPY = 1.6


@lru_cache(maxsize=256)
def _extent_kernel(sigma_px):
    """Offsets (k, 2) px and weights (k,) of a pixel's footprint: a 2D Gaussian of sigma
    ``sigma_px`` px convolved with the 1 px box (each axis: ``Phi((x + 1/2) / s) - Phi((x - 1/2) / s)``).
    Cached: read-only arrays."""
    off, w = _extent_kernel_arrays(float(sigma_px))
    off.flags.writeable = False
    w.flags.writeable = False
    return off, w


def _extent_kernel_arrays(sigma_px):
    from scipy.special import ndtr
    reach = 3.0 * sigma_px + 0.5
    x = np.linspace(-reach, reach, EXTENT_KERNEL_SAMPLES)
    w1 = ndtr((x + 0.5) / sigma_px) - ndtr((x - 0.5) / sigma_px)
    gx, gy = np.meshgrid(x, x)
    w = np.outer(w1, w1).ravel()
    return np.stack([gx.ravel(), gy.ravel()], axis=1), w / w.sum()


def _bilinear_taps(points_px, shape_hw):
    """Bilinear interpolation of pixel values at ``points_px`` (n, 2) (u, v) px.

    Returns (pixels (p, 2) int (u, v), index (n, 4) into pixels, weights (n, 4)); pixels are clipped
    to the image.
    """
    h, w = shape_hw
    base = np.floor(points_px).astype(np.int64)
    fr = points_px - base
    corners = np.array([[0, 0], [1, 0], [0, 1], [1, 1]])
    pix = base[:, None, :] + corners[None]                            # (n, 4, 2)
    pix[..., 0] = np.clip(pix[..., 0], 0, w - 1)
    pix[..., 1] = np.clip(pix[..., 1], 0, h - 1)
    wts = np.stack([(1 - fr[:, 0]) * (1 - fr[:, 1]), fr[:, 0] * (1 - fr[:, 1]),
                    (1 - fr[:, 0]) * fr[:, 1], fr[:, 0] * fr[:, 1]], axis=1)
    lin = pix[..., 1] * w + pix[..., 0]
    uniq, index = np.unique(lin.ravel(), return_inverse=True)
    return np.stack([uniq % w, uniq // w], axis=1), index.reshape(-1, 4), wts


def quadrant_extent_radius(image, uv_px, radius_px, angle_deg, shape=None, polarity="dark", reference=False,
                           blur_px=None):
    """Apparent radius of a quadrant target from its pattern's own extent, px, or None.

    The two dark quarter discs end at the pattern's radius; the carrier (the white ring or card
    around them) and its surroundings are the same along a dark sector's ray and along the white
    sector's ray 90 deg from it, so the difference of the two, ``D(t) = I(white ray, t) -
    I(dark ray, t)``, is the pattern alone (``white - dark`` inside the quarter discs' radius, 0
    beyond it, blurred): a narrow carrier (a head target's 1.35-radii ring on skin), which biases
    a correlation over the pattern and its surroundings low (the affine fit: -13 to -17 % at
    35-50 deg tilt), cancels. ``D`` is sampled (bilinear interpolation of the pixels) along
    :data:`EXTENT_RAYS_PER_SECTOR` rays within :data:`EXTENT_SECTOR_SPAN_DEG` of each sector's
    bisector (the two dark sectors against the two white ones) over :data:`EXTENT_T_RANGE` model
    radii and fitted (level and offset by linear least squares) with the same difference taken
    from a model image: the exact pattern of radius ``f * radius_px`` seen through the view,
    blurred by a Gaussian of sigma ``b`` and integrated over each pixel (:func:`_extent_kernel`),
    interpolated at the same points: (1) ``f`` over :data:`EXTENT_FACTOR_RANGE` (grid
    :data:`EXTENT_FACTOR_STEP`) and ``b`` over :data:`EXTENT_BLURS_PX` through the given view, the
    least squared residual winning, both refined by parabolas; (2) the view refined by an ellipse
    fitted to the extent along groups of directions (:func:`_extent_view`: the given view comes
    from a fit the carrier biased too, a head target's by up to 0.2 in the minor axis); (3) (1)
    again through that view, unless its radius leaves :data:`EXTENT_FACTOR_RANGE` of (1)'s. The
    blurred pattern is modelled, not a step: a small target's edge is blurred over much of its
    radius (a blurred step fitted alone: +10 to +25 % at 3.5 px). The extent is seen along the
    dark sectors only: the view's other axis is extrapolated (its error, not the carrier's, limits
    the result: 5-7 % at 50 deg tilt on 4.5-6 px renders).

    Parameters
    ----------
    image : ndarray, shape (h, w)
        Grey image.
    uv_px : (float, float)
        The target's centre, px.
    radius_px : float
        Model radius, px (the tilt convention of ``seeding``: the view's largest singular value
        is 1, so ``radius_px`` is the apparent semi-major axis).
    angle_deg : float
        The pattern's in-plane angle, degrees (``targets.view_matrix``).
    shape : array-like, shape (2, 2), optional
        Foreshortening of the view (largest singular value 1), default identity.
    polarity : {"dark", "bright"}
        Which level the quarter discs have.
    reference : bool
        False (default, ~6 times faster): every fit's residuals over the whole factor grid at once,
        from cumulative sums over the kernel samples' edge ramps (:func:`_extent_fit`), and the blur
        grid descended from :data:`EXTENT_START_BLUR_PX` (then from the blur found) instead of
        scanned; True: the brute-force reference (:func:`_extent_fit_reference`: each factor's model
        coverage evaluated anew, every blur fitted). The residuals are the same (to rounding), the
        blur the same where the best residual is unimodal in the blur (``tests/test_extent_fast.py``).
    blur_px : float, optional
        The fast path's first descent starts at the grid blur nearest this, px (the camera's blur as
        another fit measured it; default :data:`EXTENT_START_BLUR_PX`). Ignored by the reference.

    Returns
    -------
    float or None
        The fitted radius, px (the semi-major axis of the fitted view); the radius through the
        given view when the refined one leaves :data:`EXTENT_FACTOR_RANGE` of it; None when the
        fit through the given view has no contrast of the expected sign or lies at an end of
        :data:`EXTENT_FACTOR_RANGE`.
    """
    c = np.array([float(uv_px[0]), float(uv_px[1])])
    img = np.asarray(image)
    mv = float(radius_px) * (np.eye(2) if shape is None else np.asarray(shape, dtype=float)) @ _rotation(angle_deg)
    factors = np.exp(np.arange(math.log(EXTENT_FACTOR_RANGE[0]), math.log(EXTENT_FACTOR_RANGE[1]) + 1e-9,
                               math.log1p(EXTENT_FACTOR_STEP)))
    fit = _extent_fit_reference if reference else _extent_fit
    # the fast path descends the blur grid (from EXTENT_START_BLUR_PX, then from the blur found), the
    # reference scans it
    # 1. scale and blur through the given shape
    got = _extent_scale_blur(_extent_samples(img, c, mv, polarity), mv, factors, fit,
                             None if reference else EXTENT_START_BLUR_PX if blur_px is None else blur_px)
    if got is None:
        return None
    f, sigma = got
    mv = f * mv
    r_given = float(np.linalg.norm(mv, 2))
    # 2. the view refined from the pattern's extent along groups of directions (:func:`_extent_view`;
    #    the given view comes from a fit the carrier biased too)
    mv = _extent_view(img, c, mv, sigma, factors, polarity, True, fit)
    # 3. scale and blur again through the fitted view
    got = _extent_scale_blur(_extent_samples(img, c, mv, polarity), mv, factors, fit,
                             None if reference else sigma)
    r_fit = math.nan if got is None else float(got[0] * np.linalg.norm(mv, 2))
    # a refined view whose radius leaves the searched range around the given view's is not used
    # (the ellipse, seen along the dark sectors only, extrapolated: +65 % once on 270 renders)
    if not EXTENT_FACTOR_RANGE[0] <= r_fit / r_given <= EXTENT_FACTOR_RANGE[1]:
        return r_given
    return r_fit


def _extent_view(img, c, mv, sigma, factors, polarity, free, fit):
    """The view ``mv`` (2x2, image px per pattern radius) refined from the pattern's extent.

    The samples' rays are split into :data:`EXTENT_DIRECTION_GROUPS` groups of directions; each
    group's radius ``rho_g`` (in radii of ``mv``) is fitted alone (blur ``sigma`` px) and the edge's
    ellipse ``rho_g^2 u_g' Q u_g = 1`` (``u_g`` the group's direction in the pattern frame) by linear
    least squares: ``Q`` diagonal (``free`` False: the pattern's axes, the dividing lines, kept) or
    any symmetric (``free`` True); ``mv`` then maps the unit circle onto that ellipse, over up to
    :data:`EXTENT_SHAPE_ROUNDS` rounds (each resampled through the view so far). ``fit`` is
    :func:`_extent_fit` or :func:`_extent_fit_reference`.
    """
    for _ in range(EXTENT_SHAPE_ROUNDS):
        smp = _extent_samples(img, c, mv, polarity)
        rows, rhs = [], []
        # one model evaluation serves every group (``fit`` with a list of selections)
        per_group = fit(smp, mv, sigma, factors, [smp["group"] == g for g in range(EXTENT_DIRECTION_GROUPS)])
        for g, (ssr, level) in enumerate(per_group):
            k = int(np.argmin(ssr))
            if level[k] <= 0.0 or k == 0 or k == len(factors) - 1:
                continue
            rho_g = factors[k] * (1.0 + EXTENT_FACTOR_STEP) ** _parabola_vertex(ssr, k)
            ux, uy = smp["group_dir"][g]
            rows.append([ux * ux, 2.0 * ux * uy, uy * uy] if free else [ux * ux, uy * uy])
            rhs.append(1.0 / rho_g ** 2)
        if len(rows) < (3 if free else 2):
            break
        q, *_ = np.linalg.lstsq(np.array(rows), np.array(rhs), rcond=None)
        qm = np.array([[q[0], q[1]], [q[1], q[2]]]) if free else np.diag(q)
        ev, evec = np.linalg.eigh(qm)
        if ev.min() <= 0.0 or math.sqrt(ev.max() / ev.min()) > EXTENT_MAX_ANISOTROPY:
            break
        mv = mv @ (evec @ np.diag(ev ** -0.5) @ evec.T)               # maps the unit circle onto the edge
        if np.abs(ev - 1.0).max() <= EXTENT_SHAPE_TOL:
            break
    return mv


def _extent_samples(img, c, mv, polarity):
    """Sample points of the extent fit for the view ``mv`` (2x2, image px per pattern radius) at ``c``.

    Returns dict: ``n`` rays' samples per sector pair, bilinear taps (``pix`` (p, 2) int px, ``index``,
    ``wts``), ``y`` pixel centres minus ``c`` (p, 2) px and ``diff`` (n,) the white-ray minus
    dark-ray image values (sign flipped for a bright pattern).
    """
    # imported here: scipy.sparse costs ~0.13 s of each tracking interpreter's start (the parent
    # and its two workers), and only the radius measurement of a target without a given radius needs it
    import scipy.sparse

    r_px = float(np.linalg.norm(mv, 2))
    t = np.arange(EXTENT_T_RANGE[0] * r_px, EXTENT_T_RANGE[1] * r_px + 1e-9, EXTENT_STEP_PX) / r_px
    half = math.radians(EXTENT_SECTOR_SPAN_DEG)
    offs = np.linspace(-half, half, EXTENT_RAYS_PER_SECTOR)
    pts = []
    for centres in ((45.0, 225.0), (135.0, 315.0)):                    # dark sectors, then white
        phi = (np.radians(centres)[:, None] + offs[None, :]).ravel()
        d = np.stack([np.cos(phi), np.sin(phi)])                      # (2, rays) pattern directions
        uv = (mv @ d)[:, :, None] * t[None, None, :]                  # (2, rays, samples) image offsets
        pts.append(uv.reshape(2, -1).T + c)
    n = len(pts[0])
    pix, index, wts = _bilinear_taps(np.concatenate(pts), img.shape[:2])
    smp = {"n": n, "pix": pix, "index": index, "wts": wts, "y": pix - c}
    # direction groups: contiguous runs of ray offsets (the same in both dark sectors)
    ray_off = (np.arange(n) // len(t)) % EXTENT_RAYS_PER_SECTOR
    smp["group"] = ray_off * EXTENT_DIRECTION_GROUPS // EXTENT_RAYS_PER_SECTOR
    off_group = np.arange(EXTENT_RAYS_PER_SECTOR) * EXTENT_DIRECTION_GROUPS // EXTENT_RAYS_PER_SECTOR
    smp["group_dir"] = [(math.cos(a), math.sin(a)) for a in
                        (math.radians(45.0) + float(np.mean(offs[off_group == g]))
                         for g in range(EXTENT_DIRECTION_GROUPS))]
    # white-ray minus dark-ray bilinear sampling as one sparse (n, p) operator (the fast fit's)
    # (each row: the white ray's 4 taps, then the dark ray's 4 negated; built from CSR arrays directly)
    data = np.concatenate([wts[n:], -wts[:n]], axis=1).ravel()
    cols = np.concatenate([index[n:], index[:n]], axis=1).ravel()
    smp["op"] = scipy.sparse.csr_matrix((data, cols, np.arange(0, 8 * n + 1, 8)), shape=(n, len(pix)))
    diff = _extent_sample(smp, img[pix[:, 1], pix[:, 0]].astype(np.float64))
    smp["diff"] = diff if polarity == "dark" else -diff
    return smp


def _extent_sample(smp, values):
    """White-ray minus dark-ray bilinear samples of pixel ``values`` (one per ``smp["pix"]``)."""
    s = np.sum(values[smp["index"]] * smp["wts"], axis=1)
    n = smp["n"]
    return s[n:] - s[:n]


def _extent_fit_reference(smp, mv, sigma, factors, select=None):
    """Least-squares fit of ``smp["diff"]`` by ``level * model + offset``, the model the pattern of
    view ``f * mv`` blurred by ``sigma`` px, for each ``f`` in ``factors``: (ssr, level) arrays.

    The brute-force reference of :func:`_extent_fit` (each factor's coverage evaluated anew).
    ``select``: None (every sample), a boolean mask (n,), or a list of masks (then a list of
    (ssr, level), one per mask).
    """
    if isinstance(select, list):
        return [_extent_fit_reference(smp, mv, sigma, factors, s) for s in select]
    off, w = _extent_kernel(sigma)
    p = (smp["y"][:, None, :] + off[None, :, :]) @ np.linalg.inv(mv).T  # (pixels, k, 2) pattern radii
    rho = np.hypot(p[..., 0], p[..., 1])
    # each kernel sample covers a cell of ~h pattern radii: its coverage is linear across an edge
    # (the fitted residual is then continuous in the view, as the simplex search needs)
    h = (off[1, 0] - off[0, 0]) / float(np.linalg.norm(mv, 2))
    sector = np.clip(np.sign(p[..., 0] * p[..., 1]) * np.minimum(np.abs(p[..., 0]), np.abs(p[..., 1])) / h + 0.5,
                     0.0, 1.0)
    sel = np.ones(smp["n"], dtype=bool) if select is None else select
    d = smp["diff"][sel] - smp["diff"][sel].mean()
    dd = float(d @ d)
    ssr, level = np.empty(len(factors)), np.empty(len(factors))
    for i, f in enumerate(factors):
        cover = np.clip((f - rho) / h + 0.5, 0.0, 1.0) * sector
        x = -_extent_sample(smp, cover @ w)[sel]                      # dark coverage: white-ray minus dark-ray
        x = x - x.mean()
        xx = float(x @ x)
        level[i] = float(x @ d) / xx if xx > 0 else 0.0
        ssr[i] = dd - level[i] * float(x @ d)
    return ssr, level


def _extent_fit(smp, mv, sigma, factors, select=None):
    """:func:`_extent_fit_reference` for every factor at once (same arguments and result).

    Each kernel sample's coverage is a ramp in the factor ``f``: ``clip((f - rho) / h + 1/2, 0, 1)
    = ((f - a)+ - (f - b)+) / h`` with ``a, b = rho -+ h/2``, times its (f-independent) sector
    coverage and weight ``c``. A pixel's model value at each grid factor ``f_i`` is then
    ``sum_{a < f_i} c (f_i - a) - sum_{b < f_i} c (f_i - b)``: the weights and weighted breakpoints
    binned by grid interval (``np.bincount``) and summed cumulatively over the grid. Exact (no
    approximation of the reference's model), in ``O(pixels x kernel + pixels x factors)``.
    """
    off, w = _extent_kernel(float(sigma))
    mi = np.linalg.inv(mv)
    yu = smp["y"][:, 0:1] + off[None, :, 0]                           # (pixels, k) px
    yv = smp["y"][:, 1:2] + off[None, :, 1]
    p0, p1 = mi[0, 0] * yu + mi[0, 1] * yv, mi[1, 0] * yu + mi[1, 1] * yv  # pattern radii
    rho = np.sqrt(p0 * p0 + p1 * p1)
    h = (off[1, 0] - off[0, 0]) / float(np.linalg.norm(mv, 2))
    sector = np.copysign(np.minimum(np.abs(p0), np.abs(p1)), p0 * p1)
    sector *= 1.0 / h
    sector += 0.5
    np.clip(sector, 0.0, 1.0, out=sector)
    npix, nf = len(rho), len(factors)
    f = np.asarray(factors, dtype=float)
    # a ramp below the grid (b < f_0) covers its weight at every factor, one above it (a >= f_n)
    # none: only the others are binned
    live = sector > 0.0
    lo, hi = rho - 0.5 * h, rho + 0.5 * h
    full = np.flatnonzero(live & (hi < f[0]))
    ramp = np.flatnonzero(live & (lo < f[-1]) & (hi >= f[0]))
    cw = (sector * w[None, :]).ravel()                                # coverage weight per kernel sample
    k = rho.shape[1]
    model = np.broadcast_to(np.bincount(full // k, cw[full], npix)[:, None], (npix, nf)).copy()
    c_r = cw[ramp] / h
    # both breakpoints of every ramp, the second's weight negated; each contributes to the grid
    # factors f_i > brk (i >= its count of grid points <= brk)
    brk = np.concatenate([lo.ravel()[ramp], hi.ravel()[ramp]])
    cwb = np.concatenate([c_r, -c_r])
    base = (ramp // k) * (nf + 1)
    idx = np.concatenate([base, base]) + _grid_count(f, brk)
    cum_w = np.cumsum(np.bincount(idx, cwb, npix * (nf + 1)).reshape(npix, nf + 1)[:, :nf], axis=1)
    cum_wb = np.cumsum(np.bincount(idx, cwb * brk, npix * (nf + 1)).reshape(npix, nf + 1)[:, :nf], axis=1)
    model += f[None, :] * cum_w - cum_wb                              # (pixels, factors) dark coverage
    x_all = -(smp["op"] @ model)                                      # (n, factors) dark coverage: white minus dark
    masks = select if isinstance(select, list) else [select]
    out = []
    for sel in masks:
        sel = np.ones(smp["n"], dtype=bool) if sel is None else sel
        d = smp["diff"][sel] - smp["diff"][sel].mean()
        x = x_all[sel] - x_all[sel].mean(axis=0)
        xx = np.einsum("ij,ij->j", x, x)
        xd = x.T @ d
        level = np.where(xx > 0, xd / np.where(xx > 0, xx, 1.0), 0.0)
        out.append((float(d @ d) - level * xd, level))
    return out if isinstance(select, list) else out[0]


def _grid_count(grid, x):
    """Number of ``grid`` points (sorted, > 0) at or below each ``x``: ``searchsorted(grid, x, "right")``,
    from logarithms when the grid is geometric (3 times faster; an ``x`` within rounding of a grid
    point may count it or not, which the ramps' zero slope there makes immaterial)."""
    n = len(grid)
    if n < 3 or grid[0] <= 0.0:
        return np.searchsorted(grid, x, side="right")
    l0, step = math.log(grid[0]), math.log(grid[1] / grid[0])
    if step <= 0.0 or np.abs(np.diff(np.log(grid)) - step).max() > 1e-9:
        return np.searchsorted(grid, x, side="right")
    i = np.floor((np.log(np.maximum(x, 1e-300)) - l0) / step).astype(np.intp) + 1
    return np.clip(i, 0, n, out=i)


def _extent_scale_blur(smp, mv, factors, fit, start_blur_px=None):
    """Best (factor, blur px) over ``factors`` x :data:`EXTENT_BLURS_PX` (parabola-refined), or None
    (no contrast of the expected sign, or the factor at an end of the grid).

    ``fit`` is :func:`_extent_fit` or :func:`_extent_fit_reference`. ``start_blur_px`` None: every
    blur of the grid is fitted (the reference); else a descent over the blur grid from the grid
    blur nearest it, to the first blur whose neighbours both fit worse (the same blur as the full
    scan where the best residual over the factors is unimodal in the blur; its neighbours, which
    the parabolas need, are fitted on the way).
    """
    def one(sigma):
        ssr, level = fit(smp, mv, sigma, factors)
        k = int(np.argmin(ssr))
        x = _parabola_vertex(ssr, k)
        return float(ssr[k]), k, float(factors[k] * (1.0 + EXTENT_FACTOR_STEP) ** x), level[k]

    nb = len(EXTENT_BLURS_PX)
    if start_blur_px is None:
        per_blur = [one(sigma) for sigma in EXTENT_BLURS_PX]
    else:
        got = {}
        j = int(np.argmin(np.abs(np.asarray(EXTENT_BLURS_PX) - float(start_blur_px))))
        while True:
            for i in (j - 1, j, j + 1):
                if 0 <= i < nb and i not in got:
                    got[i] = one(EXTENT_BLURS_PX[i])
            best = min((i for i in (j - 1, j, j + 1) if i in got), key=lambda i: got[i][0])
            if best == j:
                break
            j = best
        # blurs not fitted lie beyond a worse neighbour: never the minimum, never a parabola's point
        per_blur = [got.get(i, (math.inf, 0, math.nan, 0.0)) for i in range(nb)]
    j = int(np.argmin([b[0] for b in per_blur]))
    _, k, f_j, level = per_blur[j]
    if level <= 0.0 or k == 0 or k == len(factors) - 1:
        return None
    xb = _parabola_vertex([b[0] for b in per_blur], j)
    sigma = EXTENT_BLURS_PX[j]
    if xb != 0.0:                                                     # between blur grid points
        jn = j + (1 if xb > 0 else -1)
        f_j = f_j + abs(xb) * (per_blur[jn][2] - f_j)
        sigma = sigma + abs(xb) * (EXTENT_BLURS_PX[jn] - sigma)
    return f_j, sigma


def _parabola_vertex(values, k):
    """Offset in [-0.5, 0.5] grid steps of the vertex through values k-1, k, k+1 (0 at an end)."""
    if k == 0 or k == len(values) - 1:
        return 0.0
    y0, y1, y2 = values[k - 1], values[k], values[k + 1]
    den = y0 - 2.0 * y1 + y2
    return 0.0 if den <= 0 else min(max(0.5 * (y0 - y2) / den, -0.5), 0.5)


def _rotation(angle_deg):
    a = math.radians(float(angle_deg))
    return np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])


#: Carrier width (:func:`quadrant_carrier_radii`): the white sectors' rays are sampled out to this
#: many radii ...
CARRIER_T_MAX = 2.3
#: ... the carrier's level taken over this range of radii, the surroundings' over the last
#: this many radii sampled ...
CARRIER_INNER_T = (0.6, 0.9)
CARRIER_OUTER_SPAN_T = 0.3
#: ... and no edge is seen when they differ by less than this fraction of the pattern's contrast
#: (a target on a surface as light as its carrier: the carrier is unbounded).
CARRIER_MIN_STEP = 0.25


def quadrant_carrier_radii(image, uv_px, radius_px, angle_deg, shape=None, polarity="dark"):
    """Where a quadrant target's carrier ends along its white sectors, in pattern radii (inf: no edge).

    Along the white sectors' bisectors (:data:`EXTENT_SECTOR_SPAN_DEG`, :data:`EXTENT_RAYS_PER_SECTOR`
    rays each, view as in :func:`quadrant_extent_radius`) the image is the carrier's level out to
    the carrier's edge (a head target's ring: 1.35 radii; a car target's square card of half side
    1.6 radii: 1.6-2.3 radii), then its surroundings'. Returns the first radius beyond
    :data:`CARRIER_INNER_T` where the ray-averaged profile crosses the mean of the two levels
    (linear interpolation), or inf when the surroundings are not darker than the carrier (for a
    dark pattern; lighter for a bright one) by :data:`CARRIER_MIN_STEP` of the pattern's contrast,
    or no crossing lies within :data:`CARRIER_T_MAX`.

    Parameters
    ----------
    image : ndarray, shape (h, w)
    uv_px : (float, float)
        The target's centre, px.
    radius_px : float
        Model radius, px (the unit of the result).
    angle_deg : float
        In-plane angle, degrees.
    shape : array-like, shape (2, 2), optional
        Foreshortening (largest singular value 1), default identity.
    polarity : {"dark", "bright"}
        Unused: the contrast's sign is measured.

    Returns
    -------
    float
        The carrier's edge in radii of ``radius_px`` (dimensionless), or inf.
    """
    c = np.array([float(uv_px[0]), float(uv_px[1])])
    img = np.asarray(image, dtype=np.float32)
    m = float(radius_px) * (np.eye(2) if shape is None else np.asarray(shape, dtype=float)) @ _rotation(angle_deg)
    r_px = float(np.linalg.norm(m, 2))
    t = np.arange(0.0, CARRIER_T_MAX * r_px + 1e-9, EXTENT_STEP_PX) / r_px
    half = math.radians(EXTENT_SECTOR_SPAN_DEG)
    offs = np.linspace(-half, half, EXTENT_RAYS_PER_SECTOR)
    prof = []
    for centres in ((45.0, 225.0), (135.0, 315.0)):                    # dark sectors, then white
        phi = (np.radians(centres)[:, None] + offs[None, :]).ravel()
        uv = (m @ np.stack([np.cos(phi), np.sin(phi)]))[:, :, None] * t[None, None, :] + c[:, None, None]
        vals = cv2.remap(img, uv[0].astype(np.float32), uv[1].astype(np.float32), cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_REPLICATE)
        prof.append(vals.mean(axis=0))
    dark, white = prof
    inner = (t >= CARRIER_INNER_T[0]) & (t <= CARRIER_INNER_T[1])
    level_in = float(white[inner].mean())
    level_out = float(white[t >= t[-1] - CARRIER_OUTER_SPAN_T].mean())
    contrast = level_in - float(dark[inner].mean())                  # carrier minus quarter discs
    # an edge only where the surroundings lie on the quarter discs' side of the carrier (a small
    # target on a uniform surface: the white sectors brighten outwards, out of the discs' blur)
    if (level_in - level_out) * np.sign(contrast) < CARRIER_MIN_STEP * abs(contrast):
        return math.inf
    mid = 0.5 * (level_in + level_out)
    above = (white - mid) * np.sign(level_in - level_out) > 0.0
    for i in np.nonzero(t > CARRIER_INNER_T[1])[0]:
        if not above[i]:
            a, b = white[i - 1] - mid, white[i] - mid
            return float(t[i - 1] + (t[i] - t[i - 1]) * a / (a - b))
    return math.inf
