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
