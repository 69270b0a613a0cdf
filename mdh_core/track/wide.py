"""Wide search (coarse to fine) and the local contrast test used to tell why a target is lost.

When a target is not found around its prediction (a fast target without rigid neighbours, just
seeded or re-acquired, or one that is lost), :func:`wide_search` correlates the target's
template, seen through its last local affine, over a window of ``WIDE_SEARCH_RADIUS_PX`` around
the prediction at half resolution (normalised cross-correlation, ``cv2.matchTemplate``), then
the fine detector runs at the best peak not on top of an already measured target.
:func:`local_contrast` compares the intensity spread around the prediction with the target's
own (from its seed frame): a target covered by a uniform patch has none left.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from mdh_core.track.detectors import blurred_template, detect, model_template, warp_template

#: Radius of the wide search around the prediction, px (a target at 20 px/frame whose
#: constant-velocity prediction is off by its acceleration, or that was just seeded).
WIDE_SEARCH_RADIUS_PX = 24.0
#: A lost target's wide search radius grows by this much per frame lost, px (its prediction
#: coasts at constant velocity: off by half its acceleration times the frames squared) ...
WIDE_GROWTH_PX_PER_FRAME = 12.0
#: ... up to this radius, px.
WIDE_MAX_RADIUS_PX = 96.0
#: The coarse search runs at 1 / this resolution.
WIDE_SEARCH_DOWNSAMPLE = 2
#: Targets smaller than this radius, px, are searched at full resolution (too few pixels at half).
WIDE_SEARCH_MIN_RADIUS_PX = 6.0
#: Coarse peaks below this normalised correlation are not refined.
WIDE_MIN_NCC = 0.5
#: Coarse peaks compared: the best one is refined only when the next best (more than a target
#: radius away) correlates less than this fraction of it; otherwise the match is ambiguous (a
#: look-alike target close by) and nothing is returned.
WIDE_AMBIGUITY_RATIO = 0.85
#: Search radius of the fine detector around a coarse peak, px.
WIDE_FINE_RADIUS_PX = 2.0
#: Quadrant templates are tried turned by these angles from the last affine, deg (the pattern
#: repeats every 90 deg; the fine detector converges within ~20 deg).
WIDE_TURNS_DEG = (0.0, 22.5, -22.5, 45.0)
#: Intensity spread measured within this many target radii of the prediction.
CONTRAST_WINDOW_RADII = 1.25
#: A target whose surroundings keep less than this fraction of its seed-frame intensity
#: spread (standard deviation) is occluded (covered by something uniform).
MIN_CONTRAST_RATIO = 0.25


def intensity_spread(image, uv_px, radius_px):
    """Standard deviation of the image in the square of half-size ``CONTRAST_WINDOW_RADII *
    radius_px`` around ``uv_px``.

    Parameters
    ----------
    image : ndarray, shape (h, w)
    uv_px : (float, float)
        Window centre, px.
    radius_px : float
        Target radius, px.

    Returns
    -------
    float or None
        In image units (DN); None when the window is not inside the image.
    """
    half = max(2, math.ceil(CONTRAST_WINDOW_RADII * radius_px))
    iu, iv = round(uv_px[0]), round(uv_px[1])
    h, w = image.shape[:2]
    if iu - half < 0 or iv - half < 0 or iu + half >= w or iv + half >= h:
        return None
    return float(np.std(image[iv - half:iv + half + 1, iu - half:iu + half + 1], dtype=np.float64))


def _peaks(res, n, exclude_rc, exclude_radius):
    """Up to ``n`` local maxima of ``res`` (row, col, value), best first, none within
    ``exclude_radius`` cells of an ``exclude_rc`` point, none on the border."""
    res = res.copy()
    hh, ww = res.shape
    yy, xx = np.mgrid[0:hh, 0:ww]
    for r, c in exclude_rc:
        res[(yy - r) ** 2 + (xx - c) ** 2 <= exclude_radius ** 2] = -1.0
    out = []
    for _ in range(n):
        _, peak, _, (j, i) = cv2.minMaxLoc(res)
        if not math.isfinite(peak) or peak < WIDE_MIN_NCC:
            break
        if 0 < i < hh - 1 and 0 < j < ww - 1:
            out.append((i, j, float(peak)))
        res[(yy - i) ** 2 + (xx - j) ** 2 <= exclude_radius ** 2] = -1.0
    return out


def wide_search(image, uv_pred_px, model, algorithm, affine, avoid_uv_px=(), radius_px=WIDE_SEARCH_RADIUS_PX,
                blur_px=None):
    """Coarse-to-fine search for a target far from its prediction.

    Parameters
    ----------
    image : ndarray, shape (h, w)
    uv_pred_px : (float, float)
        Predicted centre, px.
    model : TargetModel
    algorithm : str
        The fine detector (:data:`mdh_core.track.detectors.ALGORITHMS`).
    affine : ndarray, shape (2, 2), or None
        Last local affine of the target (image px per template px).
    avoid_uv_px : sequence of (float, float)
        Centres of targets already measured in this frame, px: no peak within one target
        radius of them is tried.
    radius_px : float
        Search radius around the prediction, px.
    blur_px : (float, float), optional
        The target's motion blur during the exposure, image px
        (:func:`mdh_core.track.detectors.detect`): the coarse and the fine search use the
        template smeared by it.

    Returns
    -------
    list of Detection
        The fine detection at the best coarse peak (empty when there is none, it is ambiguous
        or the fine detector fails).
    """
    img = np.asarray(image, dtype=np.float32)
    a0 = np.eye(2) if affine is None else np.asarray(affine, dtype=np.float64)
    base = model_template(model) if blur_px is None else blurred_template(model, a0, blur_px)
    f = WIDE_SEARCH_DOWNSAMPLE if model.radius_px >= WIDE_SEARCH_MIN_RADIUS_PX else 1
    th = base.shape[0] // 2
    reach = int(math.ceil(radius_px)) + th
    h, w = img.shape
    iu, iv = round(uv_pred_px[0]), round(uv_pred_px[1])
    u0, v0 = max(0, iu - reach), max(0, iv - reach)
    u1, v1 = min(w, iu + reach + 1), min(h, iv + reach + 1)
    if u1 - u0 <= base.shape[1] + 2 or v1 - v0 <= base.shape[0] + 2:
        return []
    win = img[v0:v1, u0:u1]
    if f > 1:
        win = cv2.resize(win, None, fx=1.0 / f, fy=1.0 / f, interpolation=cv2.INTER_AREA)
    res, best_affine = None, a0
    for turn in (WIDE_TURNS_DEG if model.kind == "quadrant" else (0.0,)):
        c, s_ = math.cos(math.radians(turn)), math.sin(math.radians(turn))
        a = a0 @ np.array([[c, -s_], [s_, c]])
        tmpl = warp_template(base if blur_px is None else blurred_template(model, a, blur_px), a)
        if f > 1:
            tmpl = cv2.resize(tmpl, None, fx=1.0 / f, fy=1.0 / f, interpolation=cv2.INTER_AREA)
        if win.shape[0] <= tmpl.shape[0] or win.shape[1] <= tmpl.shape[1]:
            return []
        r = cv2.matchTemplate(win, tmpl, cv2.TM_CCOEFF_NORMED)
        r[~np.isfinite(r)] = -1.0
        if res is None or r.max() > res.max():
            best_affine = a
        res = r if res is None else np.maximum(res, r)
    # result cell (r, c): template centre at window (c + tc, r + tc) (downsampled px)
    tc = (tmpl.shape[0] - 1) / 2.0

    def to_uv(r, c):
        return u0 + (c + tc + 0.5) * f - 0.5, v0 + (r + tc + 0.5) * f - 0.5

    avoid = [((av - v0 + 0.5) / f - 0.5 - tc, (au - u0 + 0.5) / f - 0.5 - tc) for au, av in avoid_uv_px]
    peaks = _peaks(res, 2, avoid, model.radius_px / f)
    if not peaks or (len(peaks) > 1 and peaks[1][2] >= WIDE_AMBIGUITY_RATIO * peaks[0][2]):
        return []
    pu, pv = to_uv(peaks[0][0], peaks[0][1])
    if math.hypot(pu - uv_pred_px[0], pv - uv_pred_px[1]) > radius_px + f:
        return []
    det = detect(image, (pu, pv), model, algorithm, WIDE_FINE_RADIUS_PX + f, best_affine, blur_px)
    return [] if det is None else [det]
