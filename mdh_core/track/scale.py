"""Scale tracking: the tracker's target model follows the target's apparent size.

A rendered target model (:class:`mdh_core.track.detectors.TargetModel`) has a radius, px; the
detectors see it through the target's local affine (``correlation_advanced`` fits it, the others
are given the seed's shape). The template's blur, its window and the card it reaches over are
those of the model radius, so a fixed model radius makes the tracks depend on the radius the
track *started* from (a case's ``target_radius_px`` or ``mdh seed``'s measurement of frame 0),
and a target that shrinks or grows during the test (a head turning away: 5.1 -> 4.4 px on the
Blender ``far_side`` render) is fitted with a model of the wrong size (docs/seeding.md).

Here the model radius lives on a fixed geometric ladder, rungs ``r_k = LADDER_BASE_PX *
LADDER_RATIO ** k`` (the same for every target, camera and run). The apparent radius is the model
radius times the affine's largest singular value (the convention of
:func:`mdh_core.track.seeding.refine_radius`: a tilt shrinks one axis, the other keeps the
radius). Whenever it lies nearer another rung than the model's (in log scale: outside the rung's
interval ``[r_k q^-1/2, r_k q^1/2]``), the model is re-rendered at the nearest rung and the
affine divided by the ratio, so the warped template keeps its shape: ``model.radius_px *
affine`` is unchanged. Two runs that measure about the same apparent radius therefore use the
same model whatever radius they started from, and a shrinking target moves down the ladder. The
rung is a function of the apparent radius alone (no hysteresis): a target whose size hovers at a
rung boundary may change rung back and forth, which costs a cached template look-up
(``detectors.model_template`` caches by radius).

Only rendered models (``template = "rendered"``) are rescaled; a template cut from the image
(``template = "image"``) keeps its pixels. ``[tracking] scale_tracking = true`` follows every rung
(:data:`SWITCH_RUNGS`) and moves the seed's model to its rung; the default, ``"auto"``, keeps the
seed's model until the target's size has changed by more than :data:`AUTO_SWITCH_RATIO` (on the
Blender scenarios following every rung moved the hint-free and generated cases' minima apart
rather than together, docs/seeding.md, "Scale tracking"; large changes are tracked better with
the model following them); ``false`` never changes the model.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

#: Base of the radius ladder, px: rungs ``LADDER_BASE_PX * LADDER_RATIO ** k`` (a fixed origin, so that
#: runs and targets share rungs).
LADDER_BASE_PX = 1.0
#: Ratio of neighbouring rungs (dimensionless): 2.5 % steps, a model at most 1.25 % off the apparent
#: radius (the affine takes up the rest). The radius a fixed model starts from moved the minima of
#: the Blender sled_6dof render by up to 0.04 mm between starts 2-3 % apart (docs/seeding.md), so
#: the step is kept about that size; finer steps re-render more often on noisy fitted scales (the
#: affine's scale scatters by ~1 % frame to frame on a 5 px head target), coarser ones leave more of
#: the start in the template's blur and window.
LADDER_RATIO = 1.025
#: While tracking, the model moves to the rung of the fitted apparent radius only once that lies more
#: than this many rungs (in log scale) from the model's radius (0.5: always the nearest rung, as at the
#: seed). The affine fit's scale depends on the model radius it is fitted with, not smoothly: on a
#: 5 px quadrant on a light card, blurred by 1 px, models of 4.86 and 4.98 px fitted the same frame
#: at apparent radii 5.07 and 4.93 px (2.7 %, more than a rung), so with the nearest rung the model
#: switched back and forth every frame; 1.5 rungs (3.7 %) keeps it where that scatter leaves it.
SWITCH_RUNGS = 1.5
#: ... and only once this many consecutive fits (or scale checks) of the target ask for it: on the
#: Blender sled_6dof render, head targets of 4-5 px switched rungs 24 times in 40 frames (19 targets)
#: with single fits deciding, back and forth between neighbouring rungs (their fitted scale scatters
#: by up to ~5 % frame to frame).
SWITCH_CONFIRM = 3
#: ``scale_tracking = "auto"`` (the default): the seed's model is kept (no move to a rung at the seed)
#: until the fitted apparent radius lies more than this factor from the model's radius in
#: :data:`AUTO_SWITCH_CONFIRM` fits in a row, then the model moves to the rung of the apparent
#: radius. The affine fit carries moderate changes of size well, and within them the ladder's rung
#: choices moved the Blender scenarios' minima (docs/seeding.md, "Scale tracking"), whose targets
#: change size by at most ~15 % (far_side's head targets 5.1 -> 4.4 px); a fixed model tracks large
#: changes with more error: a target growing 4 -> 12 px over 80 frames, 0.0125 px RMS fixed against
#: 0.0089 px with this rule (0.0065 px following every rung), ``tests/test_scale_tracking.py``'s
#: sequence. At 1.25 the Blender onboard and onboard_hard head targets switched on fits of a
#: motion-blurred target (tracks within 0.05 px of the fixed model's, no better against the truth).
AUTO_SWITCH_RATIO = 1.4
#: ... in this many consecutive fits: crash_hard cam_side H10, turning into view at a grazing angle,
#: was fitted 34 % small (3.6 px for a 5.5 px model) in 3 frames in a row, then 5.1-5.3 px again; a
#: real change of 40 % builds up over tens of frames at 1000 fps.
AUTO_SWITCH_CONFIRM = 8
#: Smallest model radius, px (``TargetModel`` needs >= 1 px).
MIN_MODEL_RADIUS_PX = 1.0

_LOG_Q = math.log(LADDER_RATIO)


def apparent_radius_px(radius_px: float, affine) -> float:
    """The target's apparent radius, px: ``radius_px`` times the largest singular value of the 2x2
    ``affine`` (image px per template px; None: the identity)."""
    if affine is None:
        return float(radius_px)
    (a, b), (c, d) = np.asarray(affine, dtype=float).tolist()
    # largest singular value of [[a, b], [c, d]] in closed form (np.linalg.norm(., 2) runs an SVD)
    s1 = a * a + b * b + c * c + d * d
    det = a * d - b * c
    return float(radius_px) * math.sqrt(0.5 * (s1 + math.sqrt(max(s1 * s1 - 4.0 * det * det, 0.0))))


def ladder_rung_px(radius_px: float) -> float:
    """The ladder rung nearest to ``radius_px`` in log scale, px (at least :data:`MIN_MODEL_RADIUS_PX`)."""
    k = round(math.log(max(float(radius_px), MIN_MODEL_RADIUS_PX) / LADDER_BASE_PX) / _LOG_Q)
    return max(LADDER_BASE_PX * LADDER_RATIO ** k, MIN_MODEL_RADIUS_PX)


def follow_scale(model, affine, scale_px=None, switch_rungs=0.5):
    """``(model, affine)`` with the model at the rung of the apparent radius.

    Parameters
    ----------
    model : TargetModel
        The current model (radius px).
    affine : ndarray, shape (2, 2), or None
        Its local affine, image px per template px (None: the identity).
    scale_px : float, optional
        The apparent radius, px, measured otherwise, for a detector that fits no affine
        (``quadrant_symmetry``, ``centre_of_gravity``, ``correlation``): it decides the rung and
        ``affine`` (the seed's shape, which carries no scale for them) is returned unchanged.
    switch_rungs : float
        The model moves only when the apparent radius lies more than this many rungs from its
        radius (log scale; 0.5: whenever another rung is nearer; see :data:`SWITCH_RUNGS`); it
        then moves to the rung nearest to the apparent radius.

    Returns
    -------
    (TargetModel, ndarray or None)
        The inputs themselves when the model already sits at the nearest rung or holds a template
        cut from the image; else the model at the rung (``template`` None: rendered by the
        detectors) and, without ``scale_px``, ``affine * old_radius / new_radius`` (the identity
        scaled, for None), so that ``radius * affine`` is unchanged.
    """
    if model.template is not None:
        return model, affine
    r_app = apparent_radius_px(model.radius_px, affine) if scale_px is None else float(scale_px)
    if not (math.isfinite(r_app) and r_app > 0):
        return model, affine
    if abs(math.log(r_app / model.radius_px)) <= switch_rungs * _LOG_Q:
        return model, affine
    rung = ladder_rung_px(r_app)
    if abs(math.log(rung / model.radius_px)) < 1e-9:
        return model, affine
    if scale_px is not None:
        return replace(model, radius_px=rung), affine
    ratio = model.radius_px / rung
    base = np.eye(2) if affine is None else np.asarray(affine, dtype=float)
    return replace(model, radius_px=rung), base * ratio


#: The algorithm whose fit measures the apparent size (its affine's scale); the others are given
#: one fit of it at the seed and every :data:`SCALE_CHECK_FRAMES` frames.
AFFINE_ALGORITHM = "correlation_advanced"
#: The seed is measured again with its model at the rung, within this radius of the first seed
#: measurement, px (below ``detectors.COARSE_SEARCH_MIN_RADIUS_PX``: no coarse search, the fit only).
SEED_REMEASURE_RADIUS_PX = 0.9
#: Detectors that fit no affine: the apparent radius is measured by one ``correlation_advanced`` fit
#: at the accepted centre every this many frames of a track (a head target shrinks by ~15 % over 40
#: frames on the Blender far_side render, ~0.4 % a frame: a rung of 2.5 % every ~6 frames).
SCALE_CHECK_FRAMES = 5
#: At most this many fits move a seed's model along the ladder to its fixed point (seed_at_rung).
SEED_RUNG_ITER = 4
#: ... then at most this many steps down to a lower fixed point (seed_at_rung).
SEED_RUNG_DOWN = 2


def seed_at_rung(image, model, seed, algorithm, min_quality):
    """A seeded target's model moved to the rung of its apparent radius in the seed frame, and its seed
    measured again with that model (so the seed row, too, depends on the image rather than on the
    radius the seed started from).

    The affine fit's scale depends a little on the model radius it is fitted with (see
    :data:`SWITCH_RUNGS`), so the rung is iterated to a fixed point: the target is fitted with the
    model at the rung of the last fitted apparent radius until that rung repeats
    (:data:`SEED_RUNG_ITER` fits at most); when the fits cycle between rungs, the smallest rung of the
    cycle is taken; and when the rung below a fixed point is a fixed point too (a size at a rung
    boundary: two starts 0.2 % apart reached neighbouring rungs on the Blender sled_6dof render), the
    lower one (:data:`SEED_RUNG_DOWN`). Each fit starts at the seed's centre, so two seeds of
    different radii that reach the same rung end with the same model.

    Parameters
    ----------
    image : ndarray, shape (h, w)
        The seed frame.
    model : TargetModel
        The seed's model.
    seed : Detection
        Its measurement in ``image`` (``affine``: the fitted one, or the seed's shape hypothesis).
    algorithm : str
        The tracking algorithm.
    min_quality : float
        A measurement at the rung below this quality is not used.

    Returns
    -------
    (TargetModel, Detection)
        ``(model, seed)`` unchanged when the model is cut from the image or a measurement at a rung
        fails.
    """
    # deferred: detectors imports OpenCV; this module's ladder is also used without it (tests)
    from mdh_core.track.detectors import detect

    if model.template is not None:
        return model, seed
    uv = (seed.u, seed.v)
    fitted = algorithm == AFFINE_ALGORITHM

    def size(m, a):
        """(fit of correlation_advanced, its apparent radius px) with model m from affine a, or None."""
        fit = detect(image, uv, m, AFFINE_ALGORITHM, SEED_REMEASURE_RADIUS_PX, a)
        if fit is None or fit.affine is None:
            return None
        return fit, apparent_radius_px(m.radius_px, fit.affine)

    if fitted:
        cur, a_cur, r_app = model, seed.affine, apparent_radius_px(model.radius_px, seed.affine)
    else:
        got = size(model, seed.affine)
        if got is None:
            return model, seed
        cur, a_cur, r_app = model, seed.affine, got[1]
    visited, best = [], None
    for _ in range(SEED_RUNG_ITER):
        rung = ladder_rung_px(r_app)
        last = rung in visited
        if last:                                    # a cycle: its smallest rung
            rung = min(visited[visited.index(rung):])
        m = replace(model, radius_px=rung)
        a = None if a_cur is None else np.asarray(a_cur, dtype=float) * (cur.radius_px / rung) if fitted else a_cur
        got = size(m, a)
        if got is None:
            break
        best = (m, got[0] if fitted else None)
        visited.append(rung)
        if last or ladder_rung_px(got[1]) == rung:
            break
        cur, a_cur, r_app = m, (got[0].affine if fitted else a_cur), got[1]
    if best is None:
        return model, seed
    # a fixed point may have a neighbour below that is one too (the fitted size at a rung boundary):
    # the lower one is taken, whichever the iteration reached first
    for _ in range(SEED_RUNG_DOWN):
        m_b, a_b = best[0], (best[1].affine if fitted else seed.affine)
        down = ladder_rung_px(m_b.radius_px / LADDER_RATIO)
        m_d = replace(model, radius_px=down)
        got = size(m_d, np.asarray(a_b, dtype=float) * (m_b.radius_px / down) if fitted else a_b)
        if got is None or ladder_rung_px(got[1]) != down:
            break
        best = (m_d, got[0] if fitted else None)
    m, d = best
    if not fitted:
        d = detect(image, uv, m, algorithm, SEED_REMEASURE_RADIUS_PX, seed.affine)
        if d is not None and d.affine is None:
            d = replace(d, affine=seed.affine)
    if d is None or not d.quality >= min_quality:
        return model, seed
    return m, d


def switch_rule(scale_tracking) -> tuple[float, int]:
    """``(switch_rungs, confirm)`` for the ``[tracking] scale_tracking`` option: the model moves when
    the apparent radius lies more than ``switch_rungs`` rungs from it (:func:`follow_scale`) in
    ``confirm`` consecutive fits. ``True``: :data:`SWITCH_RUNGS`, :data:`SWITCH_CONFIRM`; ``"auto"``:
    the rungs of :data:`AUTO_SWITCH_RATIO`, :data:`AUTO_SWITCH_CONFIRM`; ``False``: never (infinite)."""
    if scale_tracking is True:
        return SWITCH_RUNGS, SWITCH_CONFIRM
    if scale_tracking == "auto":
        return math.log(AUTO_SWITCH_RATIO) / _LOG_Q, AUTO_SWITCH_CONFIRM
    return math.inf, SWITCH_CONFIRM


def scale_check(image, model, affine, uv_px, switch_rungs=SWITCH_RUNGS):
    """For a detector that fits no affine: ``model``, or the model at the rung of the apparent radius
    one ``correlation_advanced`` fit measures at ``uv_px`` (its start: ``affine``, the seed's shape)
    when that lies more than ``switch_rungs`` from it; ``model`` itself when that fit fails."""
    from mdh_core.track.detectors import detect

    if model.template is not None:
        return model
    fit = detect(image, uv_px, model, AFFINE_ALGORITHM, SEED_REMEASURE_RADIUS_PX, affine)
    if fit is None or fit.affine is None:
        return model
    return follow_scale(model, affine, apparent_radius_px(model.radius_px, fit.affine), switch_rungs)[0]
