"""Group search: the common image shift of a rigid body's targets that all missed their predictions.

A body that accelerates hard between two frames (the compressed synthetic crash: the head
jumps 34 px from rest, then 74 px, then slows by 44 px/frame) leaves every one of its targets
outside its search window at once. None is measured, so none can predict the others
(:mod:`mdh_core.track.predict`), and the per-target wide search is off for targets with rigid
neighbours (among look-alike neighbours it latches onto the wrong one). The targets of one
body move together, though: :func:`group_shift` correlates every target's template over a
window of ``radius_px`` around its own prediction (normalised cross-correlation,
``cv2.matchTemplate``, at the target's last local affine) and averages the correlation maps
over the targets, aligned by the shift. A wrong shift lines up at most a few targets with a
look-alike neighbour; the true one lines up all of them. The peak of the mean map is the
body's shift; each target is then measured at its prediction plus that shift.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from mdh_core.track.detectors import model_template, warp_template

#: Radius of the group search around each target's prediction, px (the compressed crash's
#: largest change of velocity in one frame is 44 px; a lost body's coasting prediction drifts).
GROUP_SEARCH_RADIUS_PX = 96.0
#: A group search needs at least this many targets of the body with a window in the image.
GROUP_MIN_TARGETS = 2
#: The mean correlation at the peak must reach this (dimensionless) ...
GROUP_MIN_NCC = 0.5
#: ... and every other peak (farther than GROUP_PEAK_SEPARATION_PX away) must stay below this
#: fraction of it, or the shift is ambiguous and nothing is returned.
GROUP_AMBIGUITY_RATIO = 0.85
#: The targets' own prediction errors differ by the body's rotation and scale change (up to
#: +-5 px on the 10-frame compressed crash): each target's correlation map is widened by a
#: maximum filter of this radius before averaging, px, and its own peak is taken within it.
GROUP_SPREAD_PX = 6
#: Peaks of the mean map closer than this are one peak, px.
GROUP_PEAK_SEPARATION_PX = 2.0 * GROUP_SPREAD_PX
#: A target's own correlation peak must reach this to be returned (dimensionless).
GROUP_TARGET_MIN_NCC = 0.5


def group_shift(image, preds_px, models, affines, radius_px=GROUP_SEARCH_RADIUS_PX):
    """The common shift of a body's targets from their predictions, by mean correlation.

    Parameters
    ----------
    image : ndarray, shape (h, w)
    preds_px : sequence of (float, float), length n
        Each target's predicted centre, px.
    models : sequence of TargetModel, length n
    affines : sequence of (ndarray, shape (2, 2), or None), length n
        Each target's last local affine (image px per template px).
    radius_px : float
        Largest shift searched, px.

    Returns
    -------
    list of ((float, float) or None), length n, or None
        Per target, its own correlation peak within :data:`GROUP_SPREAD_PX` of its prediction
        plus the body's shift (whole px; the detector refines it), None where that peak is
        below :data:`GROUP_TARGET_MIN_NCC` or outside the image; None for all when fewer than
        :data:`GROUP_MIN_TARGETS` targets have a window in the image, or the mean map's peak
        is below :data:`GROUP_MIN_NCC` or ambiguous (:data:`GROUP_AMBIGUITY_RATIO`).
    """
    img = np.asarray(image, dtype=np.float32)
    h, w = img.shape
    r = int(math.ceil(radius_px))
    n_map = 2 * r + 1
    total = np.zeros((n_map, n_map), np.float32)
    count = np.zeros((n_map, n_map), np.float32)
    used = 0
    maps = []
    spread = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * GROUP_SPREAD_PX + 1, 2 * GROUP_SPREAD_PX + 1))
    for j, ((pu, pv), model, affine) in enumerate(zip(preds_px, models, affines)):
        tmpl = model_template(model)
        if affine is not None:
            tmpl = warp_template(tmpl, np.asarray(affine, dtype=np.float64))
        th = tmpl.shape[0] // 2
        iu, iv = int(round(pu)), int(round(pv))
        # window such that result cell (y, x) <-> template centre at (iu - r + x, iv - r + y)
        u0, v0 = iu - r - th, iv - r - th
        u1, v1 = iu + r + th + 1, iv + r + th + 1
        cu0, cv0, cu1, cv1 = max(0, u0), max(0, v0), min(w, u1), min(h, v1)
        if cu1 - cu0 <= tmpl.shape[1] + 2 or cv1 - cv0 <= tmpl.shape[0] + 2:
            continue
        res = cv2.matchTemplate(img[cv0:cv1, cu0:cu1], tmpl, cv2.TM_CCOEFF_NORMED)
        res[~np.isfinite(res)] = 0.0
        y0, x0 = cv0 - v0, cu0 - u0
        maps.append((j, iu, iv, x0, y0, res))
        total[y0:y0 + res.shape[0], x0:x0 + res.shape[1]] += cv2.dilate(res, spread)
        count[y0:y0 + res.shape[0], x0:x0 + res.shape[1]] += 1.0
        used += 1
    if used < GROUP_MIN_TARGETS:
        return None
    # mean over all the targets (one out of the image at a shift counts 0 there); a shift that
    # keeps fewer than GROUP_MIN_TARGETS of them in the image does not count
    mean = np.where(count >= GROUP_MIN_TARGETS, total / used, -1.0)
    _, best, _, (x, y) = cv2.minMaxLoc(mean)
    if not best >= GROUP_MIN_NCC:
        return None
    yy, xx = np.ogrid[0:n_map, 0:n_map]
    # only local maxima away from the best compete (its flank is not a rival)
    far = (yy - y) ** 2 + (xx - x) ** 2 > GROUP_PEAK_SEPARATION_PX ** 2
    rivals = mean[far & (mean >= cv2.dilate(mean, np.ones((3, 3), np.uint8))) & (mean > -1.0)]
    if rivals.size and rivals.max() >= GROUP_AMBIGUITY_RATIO * best:
        return None
    out = [None] * len(preds_px)
    for j, iu, iv, x0, y0, res in maps:
        # this target's own peak within GROUP_SPREAD_PX of the group's shift
        cx, cy = x - x0, y - y0
        a0, a1 = max(0, cy - GROUP_SPREAD_PX), min(res.shape[0], cy + GROUP_SPREAD_PX + 1)
        b0, b1 = max(0, cx - GROUP_SPREAD_PX), min(res.shape[1], cx + GROUP_SPREAD_PX + 1)
        if a1 <= a0 or b1 <= b0:
            continue
        _, peak, _, (px, py) = cv2.minMaxLoc(res[a0:a1, b0:b1])
        if peak >= GROUP_TARGET_MIN_NCC:
            out[j] = (float(iu - r + x0 + b0 + px), float(iv - r + y0 + a0 + py))
    return out
