"""Seeding a target: its kind, shape (radius, in-plane angle, foreshortening) and fixed model.

A person's click (a row of the case's seeds file, up to ~2 px off) gives the target's
position in the frame where its tracking starts. In that frame the target's kind, a dot's
polarity and the apparent radius (each unless the case gives it) and the in-plane angle are
estimated by normalised cross-correlation with rendered targets over a grid of radii and angles
(:func:`mdh_core.track.shape.measure_target_shape`: quadrants 2.5-48 px, dots 2-150 px coarse to
fine), and the centre is measured with the chosen algorithm. Without a given kind both kinds are
measured and the better detector quality wins (:data:`QUADRANT_PREFERENCE`,
:data:`KIND_ACCEPT_QUALITY`). The shape is also searched over foreshortening hypotheses
(:func:`seed_shape_hypotheses`: tilts about several axes, scored by NCC over the target's disc
only) and the best of them refined by the detector, unless the untilted model already fits
(:data:`SEED_ACCEPT_QUALITY`). A measured radius is finally refined by the tracker's own
affine fit (:func:`refine_radius`: the shape search's square template reaches past a car
target's card onto the dark car and measured it 10-25 % small). A seed where no target
reaches ``min_quality`` (or outside the image or video) is skipped with a warning naming
camera, target, frame, what was tried and the best fits near the click
(``on_seed_failure = "skip"``, default) or is an error (``"error"``).

The target model (:class:`mdh_core.track.detectors.TargetModel`) is fixed from then on: a
rendered pattern of the estimated kind/radius/angle (``template = "rendered"``, default) or a
patch cut once from the seed frame at the measured centre (``template = "image"``).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, replace

import cv2
import numpy as np

from mdh_core.errors import MdhInputError
from mdh_core.track.detectors import (ALGORITHMS, TEMPLATE_BLUR_PX, Detection, TargetModel, parabola_peak,
                                      warp_template, affine_disc_mask, detect, make_template, template_size_px)
from mdh_core.track.options import TargetOptions, resolve_options
from mdh_core.track.shape import (ANGLE_FINE_SPAN_DEG, ANGLE_GRID_DEG, QUADRANT_RADII_PX,
                                  DOT_RADII_PX, RADIUS_COARSE_STEP, angles_near, measure_target_shape,
                                  quadrant_carrier_radii, quadrant_extent_radius, search_template)
from mdh_core.track.targets import KINDS, render_target, tilt_affine

#: Radii tried when estimating a quadrant target's apparent radius from its seed frame, px
#: (geometric steps of ~9 %; correlation_advanced's affine fit absorbs the rest); dots: see
#: :mod:`mdh_core.track.shape`.
RADIUS_GRID_PX = QUADRANT_RADII_PX
#: A seed whose kind is not given is measured as each kind; the best detector quality wins, but a
#: dot must beat a quadrant by this much (dimensionless): a quadrant pattern holds dot-like parts
#: (its black quarter discs), a dot no quadrant. On a foreshortened quadrant on a light card (the
#: Blender head target H02) the untilted NCC favours a bright or a tiny dark dot (0.44-0.51 vs
#: 0.07-0.31) and a 1.8 px dark dot on a black quarter still reaches quality 0.951 vs 0.955.
QUADRANT_PREFERENCE = 0.02
#: ... unless the kind of the better NCC reaches this quality: the other kind is not measured
#: (speed; rendered dots and quadrants reach 0.99-0.999, the Photron ball 0.993).
KIND_ACCEPT_QUALITY = 0.99
#: When no target is found within the seed search radius, the error names the best fit within
#: this many seed search radii (at least WIDE_SEARCH_MIN_PX), px.
WIDE_SEARCH_FACTOR = 4.0
WIDE_SEARCH_MIN_PX = 16.0
#: A seed whose untilted model, measured from the click, reaches this quality is accepted without
#: the hypothesis search (speed: ~0.05 s a seed with a known radius, ~0.3 s without; rendered
#: synthetic targets reach 0.99, Blender-rendered car targets 0.99-0.998, head targets on the
#: curved head 0.97-0.985).
SEED_ACCEPT_QUALITY = 0.98
#: A measured quadrant radius whose untilted model stays below SEED_ACCEPT_QUALITY (or finds
#: nothing) is refined (:func:`refine_radius`, from the click when nothing was found) before the
#: hypothesis search, which is skipped when the refined model reaches that quality (speed: the
#: shape search's radius on a light card is biased low, by up to half on the synthetic cards,
#: its untilted quality below SEED_ACCEPT_QUALITY, the refined one above it).
SEED_REFINE_BEFORE_HYPOTHESES = True
#: ... from the click (the untilted model found nothing) only when the shape search's NCC reaches
#: this (dimensionless; synthetic cards whose radius it found 2.3 times too small: 0.64-0.71, hidden
#: targets 0.15-0.25, where the refinement only costs time).
SEED_REFINE_FROM_CLICK_MIN_SCORE = 0.5
#: ... and the untilted model's detection, if any, lies farther than this from the click, px (it
#: locked onto another feature: 4.4 px off on a synthetic card whose radius it found 2.5 times too small).
SEED_REFINE_FROM_CLICK_MIN_OFFSET_PX = 1.0
#: Dots of a larger radius are not searched for foreshortening, px (at full resolution a
#: 150 px dot's hypotheses take seconds; so large a target is seen close up, little tilted).
SEED_HYPOTHESES_MAX_RADIUS_PX = 48.0
#: A seed refined from a hypothesis may end this far beyond ``seed_search_radius_px`` from the
#: click, px (the detectors' own allowance for the final subpixel step).
SEED_REFINE_SLACK_PX = 0.5

#: Seed: foreshortening hypotheses searched besides the in-plane angle and the radius: tilts of
#: the target plane, degrees (cos 55 deg = 0.57: a target seen at a grazing angle near a head's
#: silhouette), ...
SEED_TILTS_DEG = (0.0, 35.0, 55.0)
#: ... about these in-image axes, degrees (a tilt about axis a equals one about a + 180).
SEED_TILT_AXES_DEG = (0.0, 30.0, 60.0, 90.0, 120.0, 150.0)
#: ... and, when the radius is estimated, these factors on the radius found by the masked,
#: untilted search (a tilted target looks smaller across its tilt axis, never larger: on the
#: Blender renders that search found 0.54-1.0 of the true radius of head targets near the
#: silhouette, 0.95-1.05 elsewhere).
SEED_RADIUS_FACTORS = (1.0, 1.26, 1.59, 2.0)
#: The hypotheses are scored by NCC over the target's disc only: a mask of this many radii (seen
#: through the hypothesis' affine). Outside the disc a target's surroundings are unknown (a light
#: card on a grey head next to a black background): the whole template there (white) dragged the
#: NCC peak off the target by 4-5 px on Blender renders (/tmp/sc/bl, H02).
SEED_MASK_RADII = 1.2
#: The untilted radius search (radius measured) runs coarse to fine: every
#: ``shape.RADIUS_COARSE_STEP``-th grid radius at every grid angle (coarser angles miss strongly
#: foreshortened head targets, Blender known_gap H04), then the grid radii within that many steps
#: of the best at the angles within ``shape.ANGLE_FINE_SPAN_DEG`` of its angle: under half the
#: correlations. It does not start from the unmasked fit, whose radius on a card against a dark
#: background can be 2.5 px for a 7 px target (Blender known_gap C04). The tilted search then
#: tries the grid angles within this of the untilted best (deg; correlation_advanced refines the
#: angle, ~20 deg reach).
SEED_TILT_ANGLE_SPAN_DEG = 15.0
#: The this many best hypotheses (distinct peaks or shapes) are refined by the detector.
SEED_REFINE_COUNT = 3
#: ... starting at the hypothesis' NCC peak with this search radius, px (below
#: detectors.COARSE_SEARCH_MIN_RADIUS_PX: no coarse, unmasked search again).
SEED_REFINE_RADIUS_PX = 0.99
#: A measured radius is finally refined by the tracker's own affine fit (correlation_advanced,
#: :func:`refine_radius`): the model radius is multiplied by the largest singular value of the
#: fitted affine (the disc's apparent semi-major axis over the model radius), this many times
#: at most ...
SEED_RADIUS_REFINE_ITER = 4
#: ... or until that factor lies within this of 1 (dimensionless) ...
SEED_RADIUS_REFINE_TOL = 0.005
#: ... and the fit's affine, over that factor, within this of the identity (largest element).
SEED_RADIUS_REFINE_SHAPE_TOL = 0.01
#: Each start stays within this factor of its start radius (the detector rejects a fit whose
#: affine changes by more than ``detectors.LK_MAX_AFFINE_CHANGE`` = 2 anyway).
SEED_RADIUS_REFINE_MAX_FACTOR = 1.6
#: The refinement starts at these factors on the measured apparent radius (the affine fit
#: reaches ~20-50 % in scale: a square template reaching past a rotated card onto a dark
#: background has measured 3 px for 5-8 px targets); the best correlation_advanced quality of
#: the refined starts wins.
SEED_RADIUS_REFINE_STARTS = (1.0, 1.5, 2.25, 3.4)
#: ... the starts after the first only when the first fails or stays below this quality
#: (dimensionless; speed: refined Blender car targets reach 0.99-0.998 from the first start,
#: head targets 0.91-0.98).
SEED_RADIUS_REFINE_RESTART_QUALITY = 0.9
#: ... then at these in-plane angles added to a quadrant model's, degrees (a shape search that
#: matched a card's corner has put a quadrant pattern 80-100 deg off: a dark pattern turned by
#: 90 deg is the bright one, which the affine fit cannot turn back).
SEED_RADIUS_REFINE_ANGLES_DEG = (0.0, 90.0)
#: The best start is refined again with its templates blurred by these, px (sorted, holding
#: ``detectors.TEMPLATE_BLUR_PX``), from the template's blur towards the neighbour of the better
#: quality while the quality rises: an image blurred more than the template looks larger to the
#: affine fit (a 3 px quadrant blurred by 0.8 px measured 9 % large with the template's 0.7 px
#: only, 1 % with these).
SEED_RADIUS_REFINE_BLURS_PX = (0.3, 0.5, 0.7, 0.9, 1.1, 1.4)
#: A quadrant's refined radius is finally measured from the pattern's own extent
#: (``shape.quadrant_extent_radius``: the dark quarter discs' edge against the white sectors, through
#: the affine fit's shape and centre), which the carrier's width does not bias (the affine fit
#: measured Blender head targets, on a 1.35-radii ring on skin, up to 14 % small).
RADIUS_FROM_EXTENT = True
#: ... when the carrier is narrow: it ends (``shape.quadrant_carrier_radii``, in radii of the
#: pattern's extent) within this many radii along the white sectors. Measured: Blender head targets
#: (a 1.35-radii ring) 1.39-1.46, one at 58 deg tilt 1.61; rendered 1.35-radii rings 1.35-1.52 (the
#: most at 50 deg tilt); car targets (a card of 1.6 radii half side) 1.63-1.77. There the affine fit
#: is within ~4 % and the extent, whose view is less well determined, was up to 10 % off.
SEED_NARROW_CARRIER_RADII = 1.55
#: The affine fit that measures the radius (the tracker's detector with an affine warp).
RADIUS_REFINE_ALGORITHM = "correlation_advanced"
#: The refinement's iterations render their templates through the shape of the affine fitted so
#: far (blur in image px, as the camera blurs; the tracker's template warped by a foreshortening
#: affine is blurred less across the tilt axis, which biased its fitted scale low by 2-5 % at
#: 35-50 deg tilt) with this supersampling (with another tracking algorithm than
#: correlation_advanced the refined model is measured with the tracker's template):
#: 2 renders ~16 times faster than the tracker's 8 and moves the refined radius by < 0.5 % on
#: rendered targets.
RADIUS_REFINE_SUPERSAMPLE = 2


def estimate_target_shape(image, uv_px, kind="quadrant", polarity="dark", radius_px=None,
                          search_radius_px=4.0):
    """Apparent radius and in-plane angle of the target near ``uv_px``, by an NCC grid search.

    Rendered targets of every radius in :data:`RADIUS_GRID_PX` (or only ``radius_px``) and,
    for quadrant targets, every angle in :data:`ANGLE_GRID_DEG` are correlated (OpenCV
    ``TM_CCOEFF_NORMED``) with the image within ``search_radius_px`` of ``uv_px``; the best
    peak wins. A template that is too small leaves part of the pattern in its margin, one that
    is too large puts pattern where the image has background, so the peak lies at the
    target's radius (to a grid step, ~9 %).

    Parameters
    ----------
    image : ndarray, shape (h, w)
    uv_px : (float, float)
        Approximate centre (a click), px.
    kind : {"quadrant", "dot"}
    polarity : {"dark", "bright"}
    radius_px : float, optional
        Known radius, px: only the angle is searched.
    search_radius_px : float
        How far the centre may lie from ``uv_px``, px.

    Returns
    -------
    radius_px : float
    angle_deg : float
        0 for dots.
    score : float
        The best NCC peak, in [-1, 1]; -inf when no template fits inside the image there.
    """
    img = np.asarray(image)
    u, v = float(uv_px[0]), float(uv_px[1])
    iu, iv = int(round(u)), int(round(v))
    r_search = max(1, math.ceil(search_radius_px))
    radii = RADIUS_GRID_PX if radius_px is None else (float(radius_px),)
    angles = ANGLE_GRID_DEG if kind == "quadrant" else (0.0,)
    best = (radii[0], 0.0, -math.inf)
    for r in radii:
        half = template_size_px(r) // 2 + r_search
        v0, u0 = iv - half, iu - half
        if u0 < 0 or v0 < 0 or iu + half >= img.shape[1] or iv + half >= img.shape[0]:
            continue
        win = img[v0:iv + half + 1, u0:iu + half + 1].astype(np.float32)
        for a in angles:
            res = cv2.matchTemplate(win, search_template(kind, r, a, polarity), cv2.TM_CCOEFF_NORMED)
            peak = float(res.max())
            if math.isfinite(peak) and peak > best[2]:
                best = (r, a, peak)
    return best


def _seed_affines():
    """The foreshortening hypotheses: list of 2x2 affines (identity first)."""
    out = [np.eye(2)]
    for t in SEED_TILTS_DEG:
        if t > 0:
            out.extend(tilt_affine(t, a) for a in SEED_TILT_AXES_DEG)
    return out


def seed_shape_hypotheses(image, uv_px, kind="quadrant", polarity="dark", radius_px=None,
                          search_radius_px=4.0, radius_grid_px=None):
    """Shape hypotheses of the target near ``uv_px``, best first, by a masked NCC grid search.

    Every radius (``radius_px``, or the untilted estimate of :func:`estimate_target_shape`
    times :data:`SEED_RADIUS_FACTORS`) x in-plane angle (:data:`ANGLE_GRID_DEG`, quadrant
    only) x foreshortening (:data:`SEED_TILTS_DEG` about :data:`SEED_TILT_AXES_DEG`) is
    rendered, seen through its affine, and correlated (OpenCV ``TM_CCOEFF_NORMED`` with a
    mask of :data:`SEED_MASK_RADII` radii: the disc only, whatever surrounds the target) with
    the image within ``search_radius_px`` of ``uv_px``.

    Parameters
    ----------
    image, uv_px, kind, polarity, search_radius_px
        As for :func:`estimate_target_shape`.
    radius_px : float, optional
        Known radius, px (default: estimated, see above).
    radius_grid_px : tuple of float, optional
        Radii of the untilted estimate when ``radius_px`` is None, px (default
        :data:`RADIUS_GRID_PX`; one radius already measured: only the factors are searched).

    Returns
    -------
    list of (score, radius_px, angle_deg, affine, (u, v))
        ``affine`` (2, 2) image px per template px (applied after the rotation by
        ``angle_deg``), ``(u, v)`` the NCC peak, px (parabola-refined). Only peaks inside the
        search area; sorted by score (NCC in [-1, 1]), best first. Empty near the border.
    """
    img = np.asarray(image)
    u, v = float(uv_px[0]), float(uv_px[1])
    iu, iv = int(round(u)), int(round(v))
    r_search = max(1, math.ceil(search_radius_px))
    angles = ANGLE_GRID_DEG if kind == "quadrant" else (0.0,)
    if radius_px is None:
        grid = radius_grid_px or RADIUS_GRID_PX
        untilted = _coarse_to_fine(img, iu, iv, u, v, r_search, search_radius_px, kind, polarity, grid, angles)
        if not untilted:
            return []
        radii = tuple(untilted[0][1] * f for f in SEED_RADIUS_FACTORS)
        if len(angles) > 1 and len(grid) > 1:
            angles = angles_near(angles, untilted[0][2], SEED_TILT_ANGLE_SPAN_DEG)
    else:
        radii = (float(radius_px),)
    out = _masked_search(img, iu, iv, u, v, r_search, search_radius_px, kind, polarity, radii, angles,
                         _seed_affines())
    out.sort(key=lambda h: -h[0])
    return out


def _coarse_to_fine(img, iu, iv, u, v, r_search, search_radius_px, kind, polarity, grid, angles):
    """Untilted masked peaks over ``grid`` x ``angles``, coarse to fine (see SEED_TILT_ANGLE_SPAN_DEG)."""
    eye = [np.eye(2)]
    step = RADIUS_COARSE_STEP
    if len(grid) <= 2 * step + 1:
        return _masked_search(img, iu, iv, u, v, r_search, search_radius_px, kind, polarity, grid, angles, eye)
    coarse_idx = sorted(set(range(0, len(grid), step)) | {len(grid) - 1})
    coarse = _masked_search(img, iu, iv, u, v, r_search, search_radius_px, kind, polarity,
                            [grid[i] for i in coarse_idx], angles, eye)
    if not coarse:
        return []
    k = grid.index(coarse[0][1])
    fine_angles = angles_near(angles, coarse[0][2], ANGLE_FINE_SPAN_DEG) if len(angles) > 1 else angles
    fine = _masked_search(img, iu, iv, u, v, r_search, search_radius_px, kind, polarity,
                          grid[max(0, k - step):k + step + 1], fine_angles, eye)
    out = fine + coarse
    out.sort(key=lambda h: -h[0])
    return out


def _masked_search(img, iu, iv, u, v, r_search, search_radius_px, kind, polarity, radii, angles, affines):
    """Masked NCC peaks of every radius x angle x affine (see :func:`seed_shape_hypotheses`)."""
    out = []
    for r in radii:
        s = template_size_px(r)
        half = s // 2 + r_search
        v0, u0 = iv - half, iu - half
        if u0 < 0 or v0 < 0 or iu + half >= img.shape[1] or iv + half >= img.shape[0]:
            continue
        win = img[v0:iv + half + 1, u0:iu + half + 1].astype(np.float32)
        for a in angles:
            base = search_template(kind, r, a, polarity)
            for aff in affines:
                mask = affine_disc_mask(s, SEED_MASK_RADII * r, tuple(aff.ravel().tolist()))
                res = cv2.matchTemplate(win, warp_template(base, aff), cv2.TM_CCOEFF_NORMED, mask=mask)
                res[~np.isfinite(res)] = -1.0     # constant image under the mask
                inner = res[1:-1, 1:-1]           # a peak on the edge lies outside the search area
                i, j = np.unravel_index(int(np.argmax(inner)), inner.shape)
                i, j = i + 1, j + 1
                du, dv = parabola_peak(res, i, j)
                pu, pv = u0 + j + s // 2 + du, v0 + i + s // 2 + dv
                if math.hypot(pu - u, pv - v) <= search_radius_px:
                    out.append((float(res[i, j]), r, a, aff, (pu, pv)))
    out.sort(key=lambda h: -h[0])
    return out


def _distinct(hypotheses, count):
    """The ``count`` best hypotheses that differ in peak position (>= 1 px) or shape."""
    picked = []
    for h in hypotheses:
        if all(math.hypot(h[4][0] - p[4][0], h[4][1] - p[4][1]) >= 1.0
               or np.abs(h[3] @ _rot(h[2]) - p[3] @ _rot(p[2])).max() > 0.15 for p in picked):
            picked.append(h)
            if len(picked) == count:
                break
    return picked


def _rot(angle_deg):
    a = math.radians(angle_deg)
    return np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])


@dataclass(frozen=True)
class SeededTarget:
    """A target ready to track: its fixed model and its measurement in the seed frame.

    Attributes
    ----------
    target : str
    frame0 : int
        Seed frame (tracking starts there).
    model : TargetModel
        Fixed for the whole track (no drift).
    seed : Detection
        Centre measured in ``frame0``, px.
    options : TargetOptions
    owner : str, optional
        ``"car"`` or the body name (``Case.target_owner()``): the neighbour prediction uses only
        targets of the same owner. None: unknown (all targets of the camera are neighbours).
    """

    target: str
    frame0: int
    model: TargetModel
    seed: Detection
    options: TargetOptions
    owner: str | None = None


def _measure_seed(image, uv_px, fit, algorithm, topts):
    """The best (model, detection) of a shape fit near the click: untilted, else foreshortened.

    Candidates: the untilted model of ``fit`` measured from the click, and (unless it reaches
    :data:`SEED_ACCEPT_QUALITY`, itself or, radius measured, refined by :func:`refine_radius`:
    :data:`SEED_REFINE_BEFORE_HYPOTHESES`) the best foreshortening hypotheses refined from their
    peaks; the best quality within the seed radius wins. Detection None: nothing measured.
    """
    u, v = uv_px
    kind, polarity, radius = fit.kind, fit.polarity, fit.radius_px
    model = TargetModel(kind, radius, polarity=polarity, angle_deg=fit.angle_deg)
    det = detect(image, (u, v), model, algorithm, search_radius_px=topts.seed_search_radius_px)
    best = (model, det) if det is not None else None
    # A measured dot radius is kept as the base of the radius factors (its grid reaches beyond
    # the quadrant grid's 48 px); a measured quadrant radius is searched again over the disc only.
    grid = (radius,) if topts.target_radius_px is None and kind == "dot" else None
    accepted = det is not None and det.quality >= SEED_ACCEPT_QUALITY
    reach = topts.seed_search_radius_px + SEED_REFINE_SLACK_PX
    measured = topts.target_radius_px is None and topts.template == "rendered"
    if measured and not accepted and SEED_REFINE_BEFORE_HYPOTHESES and kind == "quadrant":
        # the untilted model's radius and shape refined first, from its detection, then from the click
        # (the untilted model found nothing or something else: its radius can be 40 % of the target's
        # on a card): reaching the acceptance quality, it is the seed without the hypothesis search
        starts = [] if det is None else [det]
        if fit.score >= SEED_REFINE_FROM_CLICK_MIN_SCORE and (
                det is None or math.hypot(det.u - u, det.v - v) > SEED_REFINE_FROM_CLICK_MIN_OFFSET_PX):
            starts.append(Detection(u, v, -math.inf, None))
        for start in starts:
            refined = refine_radius(image, model, start, algorithm, (u, v), reach,
                                    accept_quality=SEED_ACCEPT_QUALITY)
            if refined[1] is not start and refined[1].quality >= SEED_ACCEPT_QUALITY:
                return refined
    hyps = [] if accepted or (kind == "dot" and radius > SEED_HYPOTHESES_MAX_RADIUS_PX) else seed_shape_hypotheses(
        image, (u, v), kind, polarity, topts.target_radius_px, topts.seed_search_radius_px, grid)
    for _, r_h, a_h, aff_h, uv_h in _distinct(hyps, SEED_REFINE_COUNT):
        m_h = TargetModel(kind, r_h, polarity=polarity, angle_deg=a_h)
        d_h = detect(image, uv_h, m_h, algorithm, SEED_REFINE_RADIUS_PX, aff_h)
        if d_h is None or math.hypot(d_h.u - u, d_h.v - v) > reach:
            continue
        if d_h.affine is None and aff_h is not None:
            # a detector that fits no affine (quadrant_symmetry: its window follows it) was measured
            # through the hypothesis' shape: the track starts from that shape
            d_h = replace(d_h, affine=np.asarray(aff_h, dtype=float))
        if best is None or d_h.quality > best[1].quality:
            best = (m_h, d_h)
    if best is not None and measured:
        best = refine_radius(image, best[0], best[1], algorithm, (u, v), reach)
    return best if best is not None else (model, None)


def refine_radius(image, model, det, algorithm, uv_click_px=None, reach_px=math.inf, accept_quality=None):
    """The model's radius rescaled to the size the tracker's affine fit measures, and its detection.

    The shape search's radius is biased where the target's surroundings are not the template's
    white: its square template (``detectors.template_size_px``, 1.25 radii + 2 px) reaches past a
    car target's light card (1.6 radii) onto the dark car the more the larger the radius, so the
    NCC peaks 10-25 % below the true radius (Blender ``default``: 4.5 px for 5.5 px). The
    inverse-compositional affine fit of ``correlation_advanced`` uses only the template's pixels
    of strong gradient (the pattern's edges), not the card's edge: its affine scales the model
    to the target. From each start (:data:`SEED_RADIUS_REFINE_STARTS` times the apparent radius,
    the affine's shape kept; the later starts, and :data:`SEED_RADIUS_REFINE_ANGLES_DEG`, only
    while no start reached :data:`SEED_RADIUS_REFINE_RESTART_QUALITY`) the target is fitted with
    a template rendered through the shape fitted so far (:func:`_seen_model`), the radius
    multiplied by the fitted affine's largest singular value (the tilt hypotheses' convention: a
    tilt shrinks one axis, the other keeps the radius), the shape updated, and the fit repeated
    (:data:`SEED_RADIUS_REFINE_ITER`, :data:`SEED_RADIUS_REFINE_TOL`,
    :data:`SEED_RADIUS_REFINE_SHAPE_TOL`); the refined start of the best quality wins and is fitted
    again with the template's blur stepped through :data:`SEED_RADIUS_REFINE_BLURS_PX` while the
    quality rises (the camera's blur and the scale are confounded on small targets). The quality
    is not maximised over the radius itself: on sharp renders it keeps rising with the radius (a
    foreshortened head target: 0.975 at its 5.6 px, 0.989 at 7.4 px with the affine shrinking).

    Parameters
    ----------
    image : ndarray, shape (h, w)
    model : TargetModel
        Rendered model with the measured radius, px.
    det : Detection
        Its detection (centre px, quality, affine or None: identity).
    algorithm : str
        The tracking algorithm: the refined model is measured with it (correlation_advanced: the
        last fit is the measurement).
    uv_click_px : (float, float), optional
        The click, px: a refined detection farther than ``reach_px`` from it is not used.
    reach_px : float
        See ``uv_click_px``, px.
    accept_quality : float, optional
        With ``algorithm`` correlation_advanced: a refined fit of a lower quality is not used
        (``(model, det)`` returned; its radius is then not measured from the extent, the slow part).

    Returns
    -------
    (TargetModel, Detection)
        The refined model and its detection, or ``(model, det)`` unchanged when no fit succeeds.
    """
    a0 = np.eye(2) if det.affine is None else np.asarray(det.affine, dtype=float)
    k0 = float(np.linalg.norm(a0, 2))
    best = None
    angles = SEED_RADIUS_REFINE_ANGLES_DEG if model.kind == "quadrant" else (0.0,)
    for da, start in ((da, f) for da in angles for f in SEED_RADIUS_REFINE_STARTS):
        if best is not None and best[0] >= SEED_RADIUS_REFINE_RESTART_QUALITY:
            break
        r_s = max(1.0, float(model.radius_px) * k0 * start)
        m_s = replace(model, angle_deg=(model.angle_deg + da) % 180.0) if da else model
        got = _fit_scale(image, m_s, r_s, a0 / k0, (det.u, det.v), TEMPLATE_BLUR_PX)
        if got is not None and (best is None or got[0] > best[0]):
            best = got
    if best is None:
        return model, det
    # The camera's blur, which a fit of the scale confounds: from the template's blur towards the
    # neighbour of the better quality, while the quality rises.
    blurs = SEED_RADIUS_REFINE_BLURS_PX
    i0 = blurs.index(TEMPLATE_BLUR_PX)
    blur = TEMPLATE_BLUR_PX
    for direction in (-1, 1):
        i, moved = i0 + direction, False
        while 0 <= i < len(blurs):
            got = _fit_scale(image, best[1], best[1].radius_px, best[2], best[3], blurs[i])
            if got is None or got[0] <= best[0]:
                break
            best, moved, blur, i = got, True, blurs[i], i + direction
        if moved:
            break
    q, m, shape, uv = best
    if accept_quality is not None and algorithm == RADIUS_REFINE_ALGORITHM and not q >= accept_quality:
        return model, det
    if m.kind == "quadrant" and RADIUS_FROM_EXTENT:
        # The affine fit's edges include the carrier's (a head target's narrow ring on skin: 14 %
        # small); the quarter discs' own extent, seen through the fitted shape, is the radius.
        r_ext = quadrant_extent_radius(image, uv, m.radius_px, m.angle_deg, shape, m.polarity, blur_px=blur)
        if r_ext is not None:
            carrier = quadrant_carrier_radii(image, uv, m.radius_px, m.angle_deg, shape, m.polarity)
            if carrier * m.radius_px / r_ext < SEED_NARROW_CARRIER_RADII:
                m = replace(m, radius_px=r_ext)
    # correlation_advanced: the last fit is the measurement (its template is the tracker's seen through
    # the fitted shape, blurred as the image; rendering the tracker's own costs 5-15 ms a target)
    d = Detection(uv[0], uv[1], q, shape) if algorithm == RADIUS_REFINE_ALGORITHM else \
        detect(image, uv, m, algorithm, SEED_REFINE_RADIUS_PX, shape)
    if d is None or (uv_click_px is not None and math.hypot(d.u - uv_click_px[0], d.v - uv_click_px[1]) > reach_px):
        return model, det
    return m, d


def _fit_scale(image, model, r_s, shape, uv, blur_px):
    """Fixed-point iteration of :func:`refine_radius` from radius ``r_s`` px and ``shape`` (2x2, largest
    singular value 1) at ``uv`` px, templates blurred by ``blur_px``: (quality, model, shape, uv) or None."""
    r, d = r_s, None
    for _ in range(SEED_RADIUS_REFINE_ITER):
        d = detect(image, uv, _seen_model(model, r, shape, blur_px), RADIUS_REFINE_ALGORITHM, SEED_REFINE_RADIUS_PX)
        if d is None or d.affine is None:
            return None
        full = d.affine @ shape                   # image px per untilted template px
        k = float(np.linalg.norm(full, 2))
        r_new = min(max(r * k, r_s / SEED_RADIUS_REFINE_MAX_FACTOR, 1.0), r_s * SEED_RADIUS_REFINE_MAX_FACTOR)
        step = float(np.abs(d.affine / k - np.eye(2)).max())
        r, shape, uv = r_new, full / k, (d.u, d.v)
        if abs(k - 1.0) <= SEED_RADIUS_REFINE_TOL and step <= SEED_RADIUS_REFINE_SHAPE_TOL:
            break
    return d.quality, replace(model, radius_px=r), shape, uv


def _seen_model(model, radius_px, shape, blur_px):
    """``model`` at ``radius_px`` with its template rendered as seen through ``shape`` (2x2, largest
    singular value 1), blurred by ``blur_px`` in image px, at :data:`RADIUS_REFINE_SUPERSAMPLE`."""
    s = template_size_px(radius_px)
    black, white = (0.0, 1.0) if model.polarity == "dark" else (1.0, 0.0)
    t = render_target(model.kind, (s, s), (s // 2, s // 2), radius_px, angle_deg=model.angle_deg, affine=shape,
                      supersample=RADIUS_REFINE_SUPERSAMPLE, blur_sigma_px=blur_px,
                      black=black, white=white, dtype=np.float32)
    return TargetModel(model.kind, radius_px, template=t, polarity=model.polarity, angle_deg=model.angle_deg)


def seed_target(image, target_id, frame0, uv_seed_px, algorithm, topts: TargetOptions, where="", owner=None,
                explain=True):
    """Build a target's fixed model from its seed frame and measure its seed position.

    Parameters
    ----------
    image : ndarray, shape (h, w)
        The seed frame (grey).
    target_id : str
    frame0 : int
    uv_seed_px : (float, float)
        The click, px.
    algorithm : str
        One of ``detectors.ALGORITHMS``.
    topts : TargetOptions
    where : str
        Prefix for error messages (seeds file, camera).
    owner : str, optional
        The target's owner (``"car"`` or a body name), see :class:`SeededTarget`.
    explain : bool
        When no target is found, the error names the best fit a little farther from the click
        (a second, wider shape search: ~0.1 s). False: it does not (``mdh seed`` measures every
        predicted target, many of them hidden, and drops the message).

    Returns
    -------
    SeededTarget

    Raises
    ------
    MdhInputError
        The seed lies outside the image or no target of sufficient quality is found there.
    """
    h, w = image.shape[:2]
    u, v = float(uv_seed_px[0]), float(uv_seed_px[1])
    at = f"{where}target {target_id!r}, frame {frame0}"
    if not (-0.5 <= u <= w - 0.5 and -0.5 <= v <= h - 0.5):
        raise MdhInputError(f"{at}: seed ({u:.2f}, {v:.2f}) px is outside the {w}x{h} image")
    # Kind not given: both kinds' best fits are measured; the best detector quality wins (a light card
    # holding a foreshortened quadrant pattern is also a bright dot: the NCC alone cannot tell).
    fits = [measure_target_shape(image, (u, v), k, topts.polarity, topts.target_radius_px, topts.seed_search_radius_px)
            for k in ((topts.target_kind,) if topts.target_kind else KINDS)]
    fits = sorted((f for f in fits if math.isfinite(f.score)), key=lambda f: -f.score)
    if not fits:
        raise MdhInputError(f"{at}: seed ({u:.2f}, {v:.2f}) px is too close to the image border to measure a target")
    tried = []
    for f in fits:
        tried.append((f, *_measure_seed(image, (u, v), f, algorithm, topts)))
        if tried[-1][2] is not None and tried[-1][2].quality >= KIND_ACCEPT_QUALITY:
            break
    fit, model, det = max(tried, key=lambda t: -math.inf if t[2] is None else
                          t[2].quality + (QUADRANT_PREFERENCE if t[1].kind == "quadrant" else 0.0))
    kind, polarity = model.kind, model.polarity
    radius = model.radius_px
    if det is None or not det.quality >= topts.min_quality:
        raise MdhInputError(_no_target_message(image, at, (u, v), algorithm, topts, fit, det, explain))
    if topts.template == "image":
        scale = 1.0 if det.affine is None else float(np.linalg.norm(det.affine, 2))
        r_img = max(1.0, radius * scale)
        cut = make_template(image, (det.u, det.v), template_size_px(r_img)) if _fits(image, det, r_img) else None
        if cut is None:
            raise MdhInputError(f"{at}: the target at ({det.u:.2f}, {det.v:.2f}) px is too close to the border "
                                f"to cut a template (use template = \"rendered\")")
        model = TargetModel(kind, r_img, template=cut, polarity=polarity)
        det = Detection(det.u, det.v, det.quality, None)
    return SeededTarget(str(target_id), int(frame0), model, det, topts, None if owner is None else str(owner))


def _no_target_message(image, at, uv_px, algorithm, topts, fit, det, wide_search=True):
    """One line: what was tried near the seed, the best fit there and the best fit a little farther."""
    u, v = uv_px
    sr = topts.seed_search_radius_px

    def tried(kind):
        pol = topts.polarity or ("dark" if kind == "quadrant" else "dark or bright")
        if topts.target_radius_px is not None:
            return f"{pol} {kind}s of radius {topts.target_radius_px:g} px"
        grid = RADIUS_GRID_PX if kind == "quadrant" else DOT_RADII_PX
        return f"{pol} {kind}s of radius {grid[0]:.3g}-{grid[-1]:.3g} px"

    what = (f"no {topts.target_kind} target found: tried {tried(topts.target_kind)}" if topts.target_kind else
            f"no quadrant target found, nor a dot: tried {tried('quadrant')} and {tried('dot')}")
    q = "no measurement" if det is None else f"quality {det.quality:.2f} < min_quality {topts.min_quality:g}"
    if not wide_search:
        return (f"{at}: {what} centred within {sr:g} px of the seed ({u:.2f}, {v:.2f}) px with {algorithm}: "
                f"best there {_describe(fit)}, {q}")
    wide_px = max(WIDE_SEARCH_FACTOR * sr, WIDE_SEARCH_MIN_PX)
    wide = measure_target_shape(image, uv_px, topts.target_kind, topts.polarity, topts.target_radius_px, wide_px)
    far = (f"best within {wide_px:g} px: {_describe(wide)} {math.hypot(wide.u - u, wide.v - v):.1f} px away"
           if math.isfinite(wide.score) else f"nothing fits within {wide_px:g} px")
    return (f"{at}: {what} centred within {sr:g} px of the seed ({u:.2f}, {v:.2f}) px with {algorithm}: "
            f"best there {_describe(fit)}, {q}; {far}")


def _describe(fit):
    return f"{fit.polarity} {fit.kind} r={fit.radius_px:.1f} px (NCC {fit.score:.2f})"


def _fits(image, det, radius_px):
    half = template_size_px(radius_px) // 2 + 2
    return (half <= det.u < image.shape[1] - half - 1) and (half <= det.v < image.shape[0] - half - 1)


def seed_targets(reader, seeds, algorithm, options=None, where="", owners=None):
    """Seed every target (read each seed frame once): list of :class:`SeededTarget`.

    Parameters
    ----------
    reader : VideoReader
    seeds : dict target_id -> (frame0, (u, v) px)
    algorithm : str
    options : TrackOptions or dict, optional
    where : str
        Error message prefix (seeds file, camera).
    owners : dict target_id -> str, optional
        ``Case.target_owner()``: neighbours for the prediction are taken among the same owner's
        targets only.

    Returns
    -------
    list of SeededTarget
        With ``on_seed_failure = "skip"`` (default) without the targets whose seed failed (each
        reported by ``warnings.warn``, one line naming camera, target, frame and why).

    Raises
    ------
    MdhInputError
        A bad algorithm; with ``on_seed_failure = "error"`` the first seed that fails.
    """
    opts = resolve_options(options)
    owners = owners or {}
    if algorithm not in ALGORITHMS:
        raise MdhInputError(f"tracking algorithm must be one of {', '.join(ALGORITHMS)}, got {algorithm!r}")
    n = len(reader)
    by_frame = {}

    def failed(exc):
        if opts.on_seed_failure == "error":
            raise exc
        warnings.warn(f"{exc}; target not tracked in this camera (on_seed_failure = \"skip\")", stacklevel=3)

    for tid, (f0, uv) in seeds.items():
        if not 0 <= int(f0) < n:
            failed(MdhInputError(f"{where}target {tid!r}, frame {f0}: seed frame {f0} is outside the video "
                                 f"(frames 0..{n - 1})"))
            continue
        by_frame.setdefault(int(f0), []).append((tid, uv))
    out = []
    for f0 in sorted(by_frame):
        img = reader.read_gray(f0)
        for tid, uv in by_frame[f0]:
            try:
                out.append(seed_target(img, tid, f0, uv, algorithm, opts.for_target(tid), where, owners.get(tid)))
            except MdhInputError as exc:
                failed(exc)
    return out
