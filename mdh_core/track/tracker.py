"""Drift-free multi-target tracking of crash targets in video, and the ``mdh track`` pipeline.

How a target is tracked
-----------------------
1. **Seed.** A person's click (a row of the case's seeds file, up to ~2 px off) gives the
   target's position in the frame where its tracking starts. In that frame the target's
   apparent radius (unless given) and in-plane angle are estimated by normalised
   cross-correlation with rendered targets over a grid of radii and angles
   (:func:`estimate_target_shape`), and the centre is measured with the chosen algorithm.
   The shape is also searched over foreshortening hypotheses (:func:`seed_shape_hypotheses`:
   tilts about several axes, scored by NCC over the target's disc only) and the best of them
   refined by the detector, unless the untilted model already fits (``SEED_ACCEPT_QUALITY``).
   A seed where no target reaches ``min_quality`` (or outside the image or video) is skipped
   with a warning naming camera, target, frame and why (``on_seed_failure = "skip"``,
   default) or is an error (``"error"``).
2. **Model, once.** The target model (:class:`mdh_core.track.detectors.TargetModel`) is fixed from
   then on: a rendered pattern of the estimated kind/radius/angle (``template = "rendered"``,
   default) or a patch cut once from the seed frame at the measured centre
   (``template = "image"``). It is never re-cut from tracked positions, so errors do not
   accumulate (no drift): every frame's centre is measured afresh against the same model.
   ``correlation_advanced`` also fits the target's local affine (rotation, scale, shear); only
   that affine is carried from frame to frame, as the next frame's starting guess.
3. **Prediction.** Each frame, the centre of a steadily tracked target is predicted from its
   last measured positions (constant velocity; constant acceleration with
   ``prediction = "acceleration"``) and measured within ``search_radius_px`` of the prediction.
   **Fast motion** (a head at 10-20 px/frame, 4 px/frame^2): when that fails, the target is
   searched around its constant-acceleration prediction within a radius grown by its last
   acceleration (``ACCEL_*``), and, failing that, once more after the other steadily tracked
   targets, predicted from those of them already measured (step 4).
4. **Neighbour prediction.** Targets on one rigid body move together, so a target without a
   velocity of its own -- just seeded (a handover target seeded mid-sequence at peak head
   speed), or lost -- is predicted from its neighbours: the targets of the same owner (car or
   body; ``owner`` of :class:`SeededTarget`, all targets of the camera when unknown) that were
   measured in its *anchor frame* (its last measurement; for a seed, only targets tracked
   before it). Of those, the :data:`NEIGHBOUR_COUNT` nearest ones that are already measured in
   the current frame (steadily tracked targets are measured first) give a least-squares 2-D
   similarity (rotation, scale, shift) from their anchor-frame to their current positions; it
   maps the target's anchor position to the prediction (and its last local affine to the
   starting guess). One neighbour gives a shift. Without any, the constant-velocity prediction
   is used (coasting). On the synthetic crash cases (head up to 9 px/frame, 1 px/frame^2) this
   predicts a target 10 frames after its last measurement to <= 2.5 px (median 0.5 px), where
   coasting is off by up to 57 px (median 23 px).
5. **Lost and re-acquired.** A target is lost when the detector finds nothing (occluded, at or
   beyond the image border, fit diverged) or the quality is below ``min_quality``. No row is
   written while it is lost. Its prediction follows its neighbours (or, without any, keeps
   extrapolating for ``coast_frames`` frames, then holds) and the search radius widens to
   ``lost_search_radius_px``. The target is re-acquired when a measurement within that radius
   of the prediction has the quality again and is not on top of another target measured in
   the same frame.
6. **No false locks.** A measurement of a lost, just seeded or re-acquired target, or from a
   retry or a widened search, is rejected when at least ``NEIGHBOUR_GATE_MIN`` neighbours are
   measured and the position they predict lies more than ``NEIGHBOUR_GATE_PX`` (+
   ``NEIGHBOUR_GATE_PER_FRAME_PX`` per frame since its last measurement) away from it.

Frames are read once (in a prefetch thread) and every target of the frame is measured;
large jobs are split over ``workers`` processes (by camera, then by groups of targets: whole
owners when there are enough of them, so the neighbour prediction sees the same neighbours).

Options (case file ``[tracking]`` table, all optional)
-----------------------------------------------------
``target_kind``           ``"quadrant"`` (default) or ``"dot"``.
``target_radius_px``      Apparent target radius, px; default: estimated per target from its
                          seed frame.
``polarity``              ``"dark"`` (default: black pattern on a light ground) or ``"bright"``.
``template``              ``"rendered"`` (default) or ``"image"`` (cut from the seed frame).
``min_quality``           Measurements below this quality in [0, 1] count as lost (default 0.6).
``quality_drop``          A measurement whose quality lies more than this below the median of
                          the target's last few qualities counts as lost: a target partly
                          covered (an airbag sliding over it) still correlates well but its
                          centre is biased; its quality drops suddenly. Default 0.03 for the
                          algorithms whose quality does not depend on the target's rotation and
                          tilt (correlation_advanced, quadrant_symmetry, centre_of_gravity),
                          off for plain ``correlation`` (its quality falls as the target turns
                          away from the seed pattern).
``search_radius_px``      Search radius around the prediction while tracked, px (default 3).
``seed_search_radius_px`` Search radius around a seed click, px (default 4).
``lost_search_radius_px`` Search radius around the prediction while lost, px (default 6).
``coast_frames``          Frames a lost target's prediction keeps moving (default 25).
``prediction``            ``"velocity"`` (default) or ``"acceleration"``.
``workers``               Processes for large jobs (default ``min(2, cpu count)``; never more than
                          the usable cores, capped by ``MDH_MAX_WORKERS``).
``on_seed_failure``       ``"skip"`` (default: a seed that cannot be measured leaves that target
                          untracked in that camera, with a one-line warning) or ``"error"``.
``[tracking.targets.<id>]`` Per-target overrides of ``target_kind``, ``target_radius_px``,
                          ``polarity``, ``template``, ``min_quality``, ``quality_drop``,
                          ``search_radius_px``,
                          ``seed_search_radius_px``, ``lost_search_radius_px``.
"""

from __future__ import annotations

import math
import os
import queue
import threading
import time
import warnings
from concurrent.futures import ProcessPoolExecutor, wait, FIRST_COMPLETED
from dataclasses import dataclass, replace, fields
from functools import lru_cache, partial
from pathlib import Path

import cv2
import numpy as np

from mdh_core.track.detectors import (ALGORITHMS, Detection, TargetModel, _parabola_peak, _warp_template, affine_disc_mask, detect,
                        make_template, template_size_px)
from mdh_core.errors import MdhInputError
from mdh_core.io.tables import Tracks, read_tracks, write_tracks
from mdh_core.track.targets import KINDS, render_target, tilt_affine

#: Radii tried when estimating a target's apparent radius from its seed frame, px
#: (geometric steps of ~9 %; correlation_advanced's affine fit absorbs the rest).
RADIUS_GRID_PX = tuple(float(r) for r in np.geomspace(2.5, 48.0, 34))
#: In-plane angles tried for quadrant targets, degrees (the pattern repeats every 180 deg);
#: the largest angle error, 7.5 deg, is well inside correlation_advanced's ~20 deg reach.
ANGLE_GRID_DEG = tuple(float(a) for a in np.arange(0.0, 180.0, 15.0))
#: Supersampling of the cheap templates used only for the radius/angle grid search.
SHAPE_SEARCH_SUPERSAMPLE = 2
#: Blur of those templates, px (as detectors.TEMPLATE_BLUR_PX).
SHAPE_SEARCH_BLUR_PX = 0.7
# --- named tolerances and tuning constants, with their units ---------------------------------
#: A re-acquired target must be at least this many of its radii away from every target
#: already measured in the same frame (else it latched onto a neighbour).
MIN_SEPARATION_RADII = 1.0
#: The reference quality of a target (for ``quality_drop``) is the median of its last this many
#: accepted qualities.
REFERENCE_QUALITY_FRAMES = 5
#: Default ``quality_drop`` per algorithm (quality in [0, 1]); missing: the test is off. 0.03 is
#: ~10x the frame-to-frame quality scatter on noisy synthetic targets, and rejected every
#: measurement biased by more than 0.02 px by a sliding edge (tests/test_tracker.py).
DEFAULT_QUALITY_DROP = {"correlation_advanced": 0.03, "quadrant_symmetry": 0.03, "centre_of_gravity": 0.03}
#: A lost target is re-acquired (within ``coast_frames``) only with a quality at most this fraction
#: of ``quality_drop`` below its reference: a target emerging from behind an airbag edge is
#: partly covered for a few frames, and those measurements are biased by up to 0.25 px at
#: quality drops of 0.015-0.025 (synthvideo occluder cases, seeds 0-3, correlation_advanced);
#: an uncovered target's quality returns to within ~0.001 of its reference there.
REACQUIRE_DROP_FRACTION = 1.0 / 3.0
#: correlation_advanced: a steadily tracked target is first measured with this search radius,
#: which skips the coarse NCC search (speed); on failure the full radius is tried.
FAST_SEARCH_RADIUS_PX = 0.9
#: ... used when the last prediction error was below this, px.
FAST_PATH_MAX_ERROR_PX = 0.5
#: A fitted similarity whose scale lies outside this range (dimensionless) is implausible for a
#: rigid body between two frames a few ms apart (neighbours nearly coincident or mis-measured):
#: the mean shift of the neighbours is used instead.
NEIGHBOUR_SCALE_RANGE = (0.7, 1.4)
#: A seed whose untilted model, measured from the click, reaches this quality is accepted without
#: the hypothesis search (speed: ~0.05 s a seed with a known radius, ~0.3 s without; rendered
#: synthetic targets reach 0.99, Blender-rendered car targets 0.99-0.998, head targets on the
#: curved head 0.97-0.985).
SEED_ACCEPT_QUALITY = 0.98
#: A seed refined from a hypothesis may end this far beyond ``seed_search_radius_px`` from the
#: click, px (the detectors' own allowance for the final subpixel step).
SEED_REFINE_SLACK_PX = 0.5
#: Fast motion: a steadily tracked target (3 consecutive measurements) not found around its
#: prediction is searched around its constant-acceleration prediction when its last
#: acceleration is at least this, px/frame^2, ...
ACCEL_FALLBACK_MIN_PX = 0.5
#: ... with the search radius grown by this many times that acceleration (on the compressed
#: synthetic crash, 18 px/frame and 4.4 px/frame^2, the change of acceleration between frames
#: stays below ~0.95 times the acceleration once it is above 1 px/frame^2), ...
ACCEL_RADIUS_FACTOR = 1.0
#: ... to at most this radius, px.
ACCEL_MAX_RADIUS_PX = 12.0
#: Neighbour gate: a measurement of a lost, just seeded or re-acquired target, or one from a
#: retry or a widened search, is rejected (no row: a false lock) when
#: at least NEIGHBOUR_GATE_MIN neighbours of the same owner are measured in this frame and in the
#: target's last frame, and the position they predict (their similarity) lies farther than
#: NEIGHBOUR_GATE_PX + NEIGHBOUR_GATE_PER_FRAME_PX * (frames since the last measurement - 1)
#: from it, px. On the exact tracks of the compressed crash (18 px/frame) that prediction is off
#: by at most 0.59 px one frame on, 1.7 px three frames on, 4.3 px ten frames on; another
#: target's pattern lies at least two card radii (~10 px) away.
NEIGHBOUR_GATE_MIN = 2
NEIGHBOUR_GATE_PX = 1.5
NEIGHBOUR_GATE_PER_FRAME_PX = 0.5
#: Below this many measurements in all, no worker processes are started: a spawned worker
#: costs 1-2 s to start (imports), and one process already measures ~4000/s with
#: correlation_advanced while its reader thread decodes on the other core. Splitting one
#: camera's targets over processes decodes that video once per process, so it pays only when
#: measuring costs more than decoding (many targets, raw .cine/.mraw video).
PARALLEL_MIN_MEASUREMENTS = 30000
#: Frames decoded ahead of the measurement by the reader thread.
PREFETCH_FRAMES = 8
#: Worker processes report progress every this many frames.
PROGRESS_CHUNK_FRAMES = 20
#: Neighbour prediction: at most this many neighbours (the nearest in the anchor frame that are
#: measured in the current frame) define the similarity; 0 switches it off. 3 was the best of
#: 1-6 on the synthetic crash cases (2-3: max error 2.5 px 10 frames on; an affine from 3 points
#: is unstable when they are nearly collinear, up to 1e5 px; translation only: up to 13 px).
NEIGHBOUR_COUNT = 3
#: ... chosen among this many nearest targets measured in the anchor frame.
NEIGHBOUR_CANDIDATES = 8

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
#: The this many best hypotheses (distinct peaks or shapes) are refined by the detector.
SEED_REFINE_COUNT = 3
#: ... starting at the hypothesis' NCC peak with this search radius, px (below
#: detectors.COARSE_SEARCH_MIN_RADIUS_PX: no coarse, unmasked search again).
SEED_REFINE_RADIUS_PX = 0.99


TEMPLATES = ("rendered", "image")
PREDICTIONS = ("velocity", "acceleration")
SEED_FAILURES = ("skip", "error")
POLARITIES = ("dark", "bright")


# ----------------------------------------------------------------------------- options
@dataclass(frozen=True)
class TargetOptions:
    """Tracking options of one target (case ``[tracking]`` keys, see the module docstring)."""

    target_kind: str = "quadrant"
    target_radius_px: float | None = None
    polarity: str = "dark"
    template: str = "rendered"
    min_quality: float = 0.6
    quality_drop: float | None = None
    search_radius_px: float = 3.0
    seed_search_radius_px: float = 4.0
    lost_search_radius_px: float = 6.0


@dataclass(frozen=True)
class TrackOptions:
    """Resolved tracking options: defaults for all targets, per-target overrides, job options.

    Attributes
    ----------
    default : TargetOptions
    per_target : dict str -> TargetOptions
    coast_frames : int
    prediction : {"velocity", "acceleration"}
    workers : int
    on_seed_failure : {"skip", "error"}
    """

    default: TargetOptions = TargetOptions()
    per_target: dict | None = None
    coast_frames: int = 25
    prediction: str = "velocity"
    workers: int = 1
    on_seed_failure: str = "skip"

    def for_target(self, target_id: str) -> TargetOptions:
        return (self.per_target or {}).get(target_id, self.default)


_TARGET_KEYS = {f.name for f in fields(TargetOptions)}
_JOB_KEYS = {"coast_frames", "prediction", "workers", "on_seed_failure"}


def _check_target_option(key, value, where):
    def bad(expect):
        return MdhInputError(f"{where}: {key} = {value!r}; {expect}")

    if key in ("target_kind", "polarity", "template"):
        allowed = {"target_kind": KINDS, "polarity": POLARITIES, "template": TEMPLATES}[key]
        if value not in allowed:
            raise bad(f"use one of {', '.join(allowed)}")
        return value
    if key in ("target_radius_px", "quality_drop") and value is None:
        return None
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
        raise bad("a number is needed")
    value = float(value)
    if key in ("min_quality", "quality_drop") and not 0.0 <= value <= 1.0:
        raise bad("it must lie in [0, 1]")
    if key == "target_radius_px" and value < 1.0:
        raise bad("it must be >= 1 px")
    if key.endswith("search_radius_px") and value <= 0:
        raise bad("it must be > 0 px")
    return value


def resolve_options(raw=None, where="[tracking]") -> TrackOptions:
    """Check and complete the tracking options of a case.

    Parameters
    ----------
    raw : dict or TrackOptions, optional
        The case's ``[tracking]`` keys other than ``algorithm`` and ``seeds``
        (``case.tracking.options``), see the module docstring.
    where : str
        Prefix for error messages (the case file and table).

    Returns
    -------
    TrackOptions

    Raises
    ------
    MdhInputError
        Unknown key or invalid value, naming it.
    """
    if isinstance(raw, TrackOptions):
        return raw
    raw = dict(raw or {})
    per_raw = raw.pop("targets", {})
    if not isinstance(per_raw, dict):
        raise MdhInputError(f"{where}: targets must be a table of per-target tables")
    unknown = sorted(set(raw) - _TARGET_KEYS - _JOB_KEYS)
    if unknown:
        raise MdhInputError(f"{where}: unknown option(s) {', '.join(unknown)} "
                            f"(known: {', '.join(sorted(_TARGET_KEYS | _JOB_KEYS | {'targets'}))})")
    default = TargetOptions(**{k: _check_target_option(k, v, where) for k, v in raw.items() if k in _TARGET_KEYS})
    per_target = {}
    for tid, spec in per_raw.items():
        w = f"{where.rstrip(']')}.targets.{tid}]" if where.endswith("]") else f"{where} targets.{tid}"
        if not isinstance(spec, dict):
            raise MdhInputError(f"{w}: must be a table")
        bad = sorted(set(spec) - _TARGET_KEYS)
        if bad:
            raise MdhInputError(f"{w}: unknown option(s) {', '.join(bad)} (known: {', '.join(sorted(_TARGET_KEYS))})")
        per_target[str(tid)] = replace(default, **{k: _check_target_option(k, v, w) for k, v in spec.items()})
    coast = raw.get("coast_frames", 25)
    if not isinstance(coast, int) or isinstance(coast, bool) or coast < 0:
        raise MdhInputError(f"{where}: coast_frames = {coast!r}; an integer >= 0 is needed")
    prediction = raw.get("prediction", "velocity")
    if prediction not in PREDICTIONS:
        raise MdhInputError(f"{where}: prediction = {prediction!r}; use one of {', '.join(PREDICTIONS)}")
    workers = raw.get("workers", min(2, os.cpu_count() or 1))
    if not isinstance(workers, int) or isinstance(workers, bool) or workers < 1:
        raise MdhInputError(f"{where}: workers = {workers!r}; an integer >= 1 is needed")
    on_fail = raw.get("on_seed_failure", "skip")
    if on_fail not in SEED_FAILURES:
        raise MdhInputError(f"{where}: on_seed_failure = {on_fail!r}; use one of {', '.join(SEED_FAILURES)}")
    return TrackOptions(default, per_target, coast, prediction, workers, on_fail)


# ----------------------------------------------------------------------------- seed: shape, model
@lru_cache(maxsize=2048)
def _search_template(kind: str, radius_px: float, angle_deg: float, polarity: str) -> np.ndarray:
    """Cheap rendered template (coarse supersampling) for the radius/angle grid search."""
    s = template_size_px(radius_px)
    black, white = (0.0, 1.0) if polarity == "dark" else (1.0, 0.0)
    t = render_target(kind, (s, s), (s // 2, s // 2), radius_px, angle_deg=angle_deg,
                      supersample=SHAPE_SEARCH_SUPERSAMPLE, blur_sigma_px=SHAPE_SEARCH_BLUR_PX,
                      black=black, white=white, dtype=np.float32)
    t.setflags(write=False)
    return t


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
            res = cv2.matchTemplate(win, _search_template(kind, r, a, polarity), cv2.TM_CCOEFF_NORMED)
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
                          search_radius_px=4.0):
    """Shape hypotheses of the target near ``uv_px``, best first, by a masked NCC grid search.

    Every radius (``radius_px``, or the untilted estimate of :func:`estimate_target_shape`
    times :data:`SEED_RADIUS_FACTORS`) x in-plane angle (:data:`ANGLE_GRID_DEG`, quadrant
    only) x foreshortening (:data:`SEED_TILTS_DEG` about :data:`SEED_TILT_AXES_DEG`) is
    rendered, seen through its affine, and correlated (OpenCV ``TM_CCOEFF_NORMED`` with a
    mask of :data:`SEED_MASK_RADII` radii: the disc only, whatever surrounds the target) with
    the image within ``search_radius_px`` of ``uv_px``.

    Parameters
    ----------
    image : ndarray, shape (h, w)
    uv_px : (float, float)
        Approximate centre (a click), px.
    kind : {"quadrant", "dot"}
    polarity : {"dark", "bright"}
    radius_px : float, optional
        Known radius, px.
    search_radius_px : float
        How far the centre may lie from ``uv_px``, px.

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
        untilted = _masked_search(img, iu, iv, u, v, r_search, search_radius_px, kind, polarity,
                                  RADIUS_GRID_PX, angles, [np.eye(2)])
        if not untilted:
            return []
        radii = tuple(untilted[0][1] * f for f in SEED_RADIUS_FACTORS)
    else:
        radii = (float(radius_px),)
    out = _masked_search(img, iu, iv, u, v, r_search, search_radius_px, kind, polarity, radii, angles,
                         _seed_affines())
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
            base = _search_template(kind, r, a, polarity)
            for aff in affines:
                mask = affine_disc_mask(s, SEED_MASK_RADII * r, tuple(aff.ravel().tolist()))
                res = cv2.matchTemplate(win, _warp_template(base, aff), cv2.TM_CCOEFF_NORMED, mask=mask)
                res[~np.isfinite(res)] = -1.0     # constant image under the mask
                inner = res[1:-1, 1:-1]           # a peak on the edge lies outside the search area
                i, j = np.unravel_index(int(np.argmax(inner)), inner.shape)
                i, j = i + 1, j + 1
                du, dv = _parabola_peak(res, i, j)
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


def seed_target(image, target_id, frame0, uv_seed_px, algorithm, topts: TargetOptions, where="", owner=None):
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
    radius, angle, score = estimate_target_shape(image, (u, v), topts.target_kind, topts.polarity,
                                                 topts.target_radius_px, topts.seed_search_radius_px)
    if not math.isfinite(score):
        raise MdhInputError(f"{at}: seed ({u:.2f}, {v:.2f}) px is too close to the image border to measure a target")
    # Candidates: the untilted model measured from the click, and the best foreshortening
    # hypotheses refined from their peaks; the best quality within the seed radius wins.
    model = TargetModel(topts.target_kind, radius, polarity=topts.polarity, angle_deg=angle)
    det = detect(image, (u, v), model, algorithm, search_radius_px=topts.seed_search_radius_px)
    best = (model, det) if det is not None else None
    hyps = [] if det is not None and det.quality >= SEED_ACCEPT_QUALITY else seed_shape_hypotheses(
        image, (u, v), topts.target_kind, topts.polarity, topts.target_radius_px, topts.seed_search_radius_px)
    reach = topts.seed_search_radius_px + SEED_REFINE_SLACK_PX
    for _, r_h, a_h, aff_h, uv_h in _distinct(hyps, SEED_REFINE_COUNT):
        m_h = TargetModel(topts.target_kind, r_h, polarity=topts.polarity, angle_deg=a_h)
        d_h = detect(image, uv_h, m_h, algorithm, SEED_REFINE_RADIUS_PX, aff_h)
        if d_h is None or math.hypot(d_h.u - u, d_h.v - v) > reach:
            continue
        if best is None or d_h.quality > best[1].quality:
            best = (m_h, d_h)
    model, det = best if best is not None else (model, None)
    radius = model.radius_px
    if det is None or not det.quality >= topts.min_quality:
        q = "no measurement" if det is None else f"quality {det.quality:.2f} < min_quality {topts.min_quality:g}"
        raise MdhInputError(f"{at}: no {topts.target_kind} target found within {topts.seed_search_radius_px:g} px "
                            f"of the seed ({u:.2f}, {v:.2f}) px with {algorithm} ({q})")
    if topts.template == "image":
        scale = 1.0 if det.affine is None else float(np.linalg.norm(det.affine, 2))
        r_img = max(1.0, radius * scale)
        cut = make_template(image, (det.u, det.v), template_size_px(r_img)) if _fits(image, det, r_img) else None
        if cut is None:
            raise MdhInputError(f"{at}: the target at ({det.u:.2f}, {det.v:.2f}) px is too close to the border "
                                f"to cut a template (use template = \"rendered\")")
        model = TargetModel(topts.target_kind, r_img, template=cut, polarity=topts.polarity)
        det = Detection(det.u, det.v, det.quality, None)
    return SeededTarget(str(target_id), int(frame0), model, det, topts, None if owner is None else str(owner))


def _fits(image, det, radius_px):
    half = template_size_px(radius_px) // 2 + 2
    return (half <= det.u < image.shape[1] - half - 1) and (half <= det.v < image.shape[0] - half - 1)


# ----------------------------------------------------------------------------- frame reading
def _prefetch(reader, frames):
    """Yield ``(frame, grey image)`` for ``frames``, decoded in a background thread.

    Decoding (OpenCV, numpy I/O) releases the GIL, so it overlaps the measurements.
    """
    q: queue.Queue = queue.Queue(maxsize=PREFETCH_FRAMES)
    stop = threading.Event()
    done = object()

    def work():
        try:
            for i in frames:
                if stop.is_set():
                    return
                q.put((i, reader.read_gray(i)))
            q.put((done, None))
        except BaseException as exc:  # noqa: BLE001 - handed to the consumer
            q.put((done, exc))

    th = threading.Thread(target=work, name="mdh-frame-reader", daemon=True)
    th.start()
    try:
        while True:
            i, img = q.get()
            if i is done:
                if img is not None:
                    raise img
                return
            yield i, img
    finally:
        stop.set()
        while th.is_alive():          # unblock a full queue so the thread can end
            try:
                q.get_nowait()
            except queue.Empty:
                th.join(0.05)


# ----------------------------------------------------------------------------- tracking loop
def _predict(hist, frame, coast_frames, acceleration):
    """Predicted (u, v) at ``frame`` from the last measurements ``hist`` [(f, u, v), ...]."""
    f1, u1, v1 = hist[-1]
    if len(hist) == 1:
        return u1, v1
    f0, u0, v0 = hist[-2]
    dt = min(frame - f1, coast_frames)
    if acceleration and len(hist) == 3 and frame == f1 + 1 and f1 - f0 == 1 and hist[0][0] == f0 - 1:
        fm, um, vm = hist[0]
        return 3.0 * u1 - 3.0 * u0 + um, 3.0 * v1 - 3.0 * v0 + vm   # quadratic through 3 frames
    k = dt / (f1 - f0)
    return u1 + k * (u1 - u0), v1 + k * (v1 - v0)


def fit_similarity(src_px, dst_px):
    """Least-squares 2-D similarity ``z -> a z + b`` mapping points ``src_px`` onto ``dst_px``.

    Closed form in complex numbers (Umeyama without reflection), hand-written because it runs for
    every lost target in every frame: for 3 points it costs 10 us, against 24 us for
    ``numpy.linalg.lstsq`` (arrays built per call) and 14 us for ``cv2.estimateAffinePartial2D``
    (robust LMEDS/RANSAC, which 1-3 points cannot use; measured), and it takes 1 point (shift).

    Parameters
    ----------
    src_px, dst_px : sequence of (float, float), length n >= 1
        Corresponding image points, px (e.g. neighbours in the anchor and current frame).

    Returns
    -------
    a : complex
        Rotation and scale (``|a|`` scale, ``arg a`` rotation, image axes u right, v down).
        1 (a pure shift) for one point, coincident points, or a scale outside
        :data:`NEIGHBOUR_SCALE_RANGE`.
    b : complex
        Shift, px (``u + 1j v``).
    """
    n = len(src_px)
    p = [complex(u, v) for u, v in src_px]
    q = [complex(u, v) for u, v in dst_px]
    pc, qc = sum(p) / n, sum(q) / n
    a = 1.0 + 0.0j
    if n >= 2:
        num = sum((pi - pc).conjugate() * (qi - qc) for pi, qi in zip(p, q))
        den = sum(abs(pi - pc) ** 2 for pi in p)
        if den > 1e-6:
            a = num / den
            if not NEIGHBOUR_SCALE_RANGE[0] <= abs(a) <= NEIGHBOUR_SCALE_RANGE[1]:
                a = 1.0 + 0.0j
    return a, qc - a * pc


def _anchor(k, hists, owners, starts, candidates):
    """Neighbours of target ``k`` in its anchor frame (its last measurement).

    Returns ``(fa, [(j, u_j, v_j), ...])``: up to :data:`NEIGHBOUR_CANDIDATES` other targets of
    the same owner measured in frame ``fa``, nearest first (for a just-seeded target only those
    seeded before ``fa``: already tracked).
    """
    fa, ua, va = hists[k][-1]
    seeded_now = starts[k] == fa
    found = []
    for j in candidates:
        if j == k or owners[j] != owners[k] or (seeded_now and starts[j] >= fa):
            continue
        for f, u, v in hists[j]:
            if f == fa:
                found.append(((u - ua) ** 2 + (v - va) ** 2, j, u, v))
                break
    found.sort()
    return fa, [(j, u, v) for _, j, u, v in found[:NEIGHBOUR_CANDIDATES]]


def _neighbour_fit(anchor, hists, frame):
    """Similarity ``(a, b, n)`` (:func:`fit_similarity`) from the anchor-frame to the ``frame``
    positions of the :data:`NEIGHBOUR_COUNT` nearest neighbours measured in ``frame`` (``n`` of
    them), or None without any."""
    src, dst = [], []
    for j, u, v in anchor[1]:
        fj, uj, vj = hists[j][-1]
        if fj == frame:
            src.append((u, v))
            dst.append((uj, vj))
            if len(src) == NEIGHBOUR_COUNT:
                break
    if not src:
        return None
    a, b = fit_similarity(src, dst)
    return a, b, len(src)


def _neighbour_prediction(anchor, hists, frame, uv_anchor_px):
    """Prediction at ``frame`` from the neighbours of an anchor, or None without any.

    Returns ``(u, v, a)``: the anchor position mapped through the similarity ``a`` (complex
    rotation and scale, :func:`fit_similarity`) fitted to the :data:`NEIGHBOUR_COUNT` nearest
    neighbours measured in ``frame``.
    """
    fit = _neighbour_fit(anchor, hists, frame)
    if fit is None:
        return None
    a, b, _ = fit
    z = a * complex(*uv_anchor_px) + b
    return z.real, z.imag, a


def _no_velocity(hist):
    """True when a target's last two measurements ``hist`` are not in consecutive frames (just
    seeded, or re-acquired after a gap: the mean velocity over the gap is no prediction)."""
    return len(hist) == 1 or hist[-2][0] != hist[-1][0] - 1


def _rotate_affine(a, affine):
    """``S @ affine`` for the similarity ``a`` (complex) as the 2x2 ``S``; None stays None."""
    if affine is None or a == 1:
        return affine
    s = np.array([[a.real, -a.imag], [a.imag, a.real]])
    return s @ affine


def track_seeded(reader, seeded, algorithm, options=None, camera_id="", progress=None, last_frame=None):
    """Track already-seeded targets through a video (the measurement loop).

    Parameters
    ----------
    reader : VideoReader
        ``read_gray(i)``, ``len()``, ``image_size``.
    seeded : list of SeededTarget
    algorithm : str
    options : TrackOptions or dict, optional
    camera_id : str
        Written in the rows' camera column.
    progress : callable, optional
        ``progress(iterable, total=, desc=)`` wrapping the frame loop.
    last_frame : int, optional
        Last frame to track (default: the video's last).

    Returns
    -------
    Tracks
        One row per target and frame in which it was measured (seed frames included), with
        ``quality``.
    """
    opts = resolve_options(options)
    n_frames = len(reader) if last_frame is None else min(len(reader), last_frame + 1)
    w, h = reader.image_size
    rows_f, rows_t, rows_u, rows_v, rows_q = [], [], [], [], []
    if not seeded:
        return _tracks(rows_f, rows_t, rows_u, rows_v, rows_q, camera_id)
    start = min(s.frame0 for s in seeded)
    by_start = {}
    for s in seeded:
        by_start.setdefault(s.frame0, []).append(s)
    acceleration = opts.prediction == "acceleration"
    coast = opts.coast_frames
    fast_ok = algorithm == "correlation_advanced"
    use_neighbours = NEIGHBOUR_COUNT > 0 and len(seeded) > 1
    # Per-target state, in plain Python lists (cheaper than numpy scalars at this size).
    active = []                        # indices into the lists below
    names, models, tops, hists, affines, lost, last_err, quals = [], [], [], [], [], [], [], []
    owners, starts, anchors = [], [], []   # anchors: (frame, neighbours, affine) or None
    retry_ok = [False]                 # set by measure(): the failed target may be retried

    def fail(k):
        lost[k] += 1
        last_err[k] = math.inf
        if lost[k] > coast:
            quals[k].clear()

    def neighbours_of(k):
        anchor = anchors[k]
        if anchor is None or anchor[0] != hists[k][-1][0]:
            anchor = anchors[k] = _anchor(k, hists, owners, starts, active) + (affines[k],)
        return anchor

    def measure(k, i, img, measured, retrying):
        """Measure target k in frame i; True when a row was written. A steadily tracked target
        that fails is not yet counted lost when ``retry_ok[0]`` is set on return."""
        retry_ok[0] = False
        to = tops[k]
        hist = hists[k]
        is_lost = lost[k] > 0
        guess_affine = affines[k]
        pred = None
        if use_neighbours and (retrying or is_lost or _no_velocity(hist)):
            pred = _neighbour_prediction(neighbours_of(k), hists, i, hist[-1][1:])
            if pred is None and retrying:
                fail(k)
                return False
        if pred is None:
            pu, pv = _predict(hist, i, coast, acceleration)
        else:
            pu, pv, a = pred
            guess_affine = _rotate_affine(a, anchors[k][2])
        radius = to.lost_search_radius_px if is_lost else to.search_radius_px
        if not (-radius <= pu <= w - 1 + radius and -radius <= pv <= h - 1 + radius):
            lost[k] += 1             # predicted outside the image: not measured
            if lost[k] > coast:
                quals[k].clear()
            return False
        # Lost for longer than coast_frames: the appearance may have changed for good, so
        # only min_quality applies until the target is re-acquired.
        q_min = to.min_quality
        drop = DEFAULT_QUALITY_DROP.get(algorithm) if to.quality_drop is None else to.quality_drop
        if drop is not None and lost[k] <= coast and quals[k]:
            q_min = max(q_min, _median(quals[k]) - (drop * REACQUIRE_DROP_FRACTION if is_lost else drop))
        model = models[k]
        det = None
        fast = False
        wide = False                   # searched beyond a steady target's search radius
        if fast_ok and not is_lost and not retrying and last_err[k] < FAST_PATH_MAX_ERROR_PX:
            det = detect(img, (pu, pv), model, algorithm, FAST_SEARCH_RADIUS_PX, guess_affine)
            fast = det is not None and det.quality >= q_min
            if not fast:
                det = None
        if det is None:
            det = detect(img, (pu, pv), model, algorithm, radius, guess_affine)
            steady = not is_lost and not retrying and len(hist) == 3 and hist[0][0] == i - 3 and hist[1][0] == i - 2
            if steady and not (det is not None and det.quality >= q_min):
                # Accelerating target: the constant-velocity prediction is off by the
                # acceleration; search around the constant-acceleration prediction, wider by
                # the acceleration (the change of acceleration is below it on crash motion).
                (_, um, vm), (_, u0, v0), (_, u1, v1) = hist
                acc = math.hypot(u1 - 2.0 * u0 + um, v1 - 2.0 * v0 + vm)
                if acc >= ACCEL_FALLBACK_MIN_PX:
                    pu, pv = 3.0 * u1 - 3.0 * u0 + um, 3.0 * v1 - 3.0 * v0 + vm
                    radius = min(radius + ACCEL_RADIUS_FACTOR * acc, ACCEL_MAX_RADIUS_PX)
                    det = detect(img, (pu, pv), model, algorithm, radius, guess_affine)
                    wide = True
        ok = (det is not None and det.quality >= q_min
              and 0.0 <= det.u <= w - 1 and 0.0 <= det.v <= h - 1)
        if ok and not fast:
            # Not on the fast path (a larger search): it may have latched onto another target
            # or onto the background; check it against the targets measured in this frame.
            sep = MIN_SEPARATION_RADII * model.radius_px
            ok = all(math.hypot(det.u - mu, det.v - mv) >= sep for mu, mv in measured)
            if ok and is_lost:
                ok = math.hypot(det.u - pu, det.v - pv) <= radius
            if ok and use_neighbours and (wide or is_lost or retrying or _no_velocity(hist)):
                anchor = neighbours_of(k)
                fit = _neighbour_fit(anchor, hists, i)
                if fit is not None and fit[2] >= NEIGHBOUR_GATE_MIN:
                    z = fit[0] * complex(*hist[-1][1:]) + fit[1]
                    gate = NEIGHBOUR_GATE_PX + NEIGHBOUR_GATE_PER_FRAME_PX * (i - anchor[0] - 1)
                    ok = abs(z - complex(det.u, det.v)) <= gate
        if not ok:
            if use_neighbours and not is_lost and not retrying and not _no_velocity(hist):
                retry_ok[0] = True   # retried after the other steadily tracked targets
            else:
                fail(k)
            return False
        last_err[k] = math.hypot(det.u - pu, det.v - pv)
        lost[k] = 0
        hist.append((i, det.u, det.v))
        if len(hist) > 3:
            del hist[0]
        if det.affine is not None:
            affines[k] = det.affine
        qk = quals[k]
        qk.append(det.quality)
        if len(qk) > REFERENCE_QUALITY_FRAMES:
            del qk[0]
        measured.append((det.u, det.v))
        rows_f.append(i), rows_t.append(names[k]), rows_u.append(det.u), rows_v.append(det.v)
        rows_q.append(det.quality)
        return True

    frames = range(start, n_frames)
    it = _prefetch(reader, frames)
    if progress is not None:
        it = progress(it, total=len(frames), desc=f"track {camera_id}".strip())
    for i, img in it:
        measured = []                  # (u, v) of targets measured in this frame
        for s in by_start.get(i, ()):
            k = len(names)
            names.append(s.target)
            models.append(s.model)
            tops.append(s.options)
            hists.append([(i, s.seed.u, s.seed.v)])
            affines.append(s.seed.affine)
            lost.append(0)
            last_err.append(math.inf)
            quals.append([s.seed.quality])
            owners.append(s.owner)
            starts.append(i)
            anchors.append(None)
            rows_f.append(i), rows_t.append(s.target), rows_u.append(s.seed.u), rows_v.append(s.seed.v)
            rows_q.append(s.seed.quality)
            measured.append((s.seed.u, s.seed.v))
            active.append(k)
        todo = [k for k in active if hists[k][-1][0] < i]
        # Tracked targets with a velocity first; those of them whose measurement fails are
        # retried at once, predicted from the neighbours measured so far; then the targets
        # without a velocity (just seeded or re-acquired), then lost ones: the latter are
        # predicted from already measured neighbours, and checked against them.
        todo.sort(key=lambda k: 2 * (lost[k] > 0) + _no_velocity(hists[k]))
        retry = []
        for k in todo:
            if retry and (lost[k] > 0 or _no_velocity(hists[k])):     # end of the steady ones
                for r in retry:
                    measure(r, i, img, measured, True)
                retry = []
            if not measure(k, i, img, measured, False) and retry_ok[0]:
                retry.append(k)
        for r in retry:
            measure(r, i, img, measured, True)
    return _tracks(rows_f, rows_t, rows_u, rows_v, rows_q, camera_id)


def _median(values):
    """Median of a short list of floats (pure Python: faster than numpy at this size)."""
    s = sorted(values)
    n = len(s)
    return s[n // 2] if n % 2 else 0.5 * (s[n // 2 - 1] + s[n // 2])


def _tracks(rows_f, rows_t, rows_u, rows_v, rows_q, camera_id, source=""):
    n = len(rows_f)
    return Tracks(np.asarray(rows_f, dtype=np.int64), np.full(n, camera_id, dtype=object),
                  np.asarray(rows_t, dtype=object),
                  np.column_stack([rows_u, rows_v]).astype(float) if n else np.zeros((0, 2)),
                  np.asarray(rows_q, dtype=float), source)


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


def track_camera(reader, seeds, algorithm, options=None, camera_id="", progress=None, owners=None):
    """Track the seeded targets of one camera's video.

    Parameters
    ----------
    reader : VideoReader
        From :func:`mdh_core.io.video.open_video` (``read_gray``, ``len``, ``image_size``).
    seeds : dict target_id -> (frame0, (u, v))
        Where each target's tracking starts: frame and approximate centre, px.
    algorithm : str
        One of ``detectors.ALGORITHMS``.
    options : dict or TrackOptions, optional
        The case's ``[tracking]`` options (module docstring).
    camera_id : str
        Camera column of the rows and prefix of error messages.
    progress : callable, optional
        ``progress(iterable, total=, desc=)``.
    owners : dict target_id -> str, optional
        ``Case.target_owner()`` (``"car"`` or body name): restricts the neighbour prediction to
        targets of the same owner. Default: all targets of the camera are neighbours.

    Returns
    -------
    Tracks
        Rows ``frame, camera, target, u, v, quality`` (u, v in px), one per measured target
        and frame; none while a target is lost.

    Raises
    ------
    MdhInputError
        With ``on_seed_failure = "error"``: a seed outside the video or the image, or where no
        target is found (default: such targets are skipped with a warning).
    """
    opts = resolve_options(options)
    where = f"camera {camera_id!r}: " if camera_id else ""
    seeded = seed_targets(reader, seeds, algorithm, opts, where, owners)
    return track_seeded(reader, seeded, algorithm, opts, camera_id, progress)


# ----------------------------------------------------------------------------- parallel jobs
_PROGRESS_QUEUE = None


def _worker_init(q):
    global _PROGRESS_QUEUE
    _PROGRESS_QUEUE = q


def _queue_progress(it, total=None, desc=None):
    """Progress callable of worker processes: reports frame counts to the parent's queue."""
    n = 0
    for x in it:
        yield x
        n += 1
        if n == PROGRESS_CHUNK_FRAMES:
            _PROGRESS_QUEUE.put(n)
            n = 0
    if n:
        _PROGRESS_QUEUE.put(n)


def _run_job(open_reader, seeded, algorithm, options, camera_id):
    reader = open_reader()
    try:
        return track_seeded(reader, seeded, algorithm, options, camera_id,
                            progress=_queue_progress if _PROGRESS_QUEUE is not None else None)
    finally:
        reader.close()


def _split(seeded, n_groups):
    """Split targets into ``n_groups`` groups of similar size.

    With at least ``n_groups`` known owners, whole owners go to one group each (largest owner
    first into the smallest group), so every target keeps all its neighbours for the
    neighbour prediction and the rows equal a single process's. Otherwise round robin by seed
    order.
    """
    n_groups = max(1, min(n_groups, len(seeded)))
    by_owner = {}
    for s in seeded:
        by_owner.setdefault(s.owner, []).append(s)
    if n_groups == 1 or None in by_owner or len(by_owner) < n_groups:
        return [seeded[g::n_groups] for g in range(n_groups)]
    groups = [[] for _ in range(n_groups)]
    for members in sorted(by_owner.values(), key=len, reverse=True):
        min(groups, key=len).extend(members)
    return groups


def run_jobs(jobs, algorithm, options, progress=None):
    """Track several (camera, video, seeded targets) jobs, in worker processes if worth it.

    Parameters
    ----------
    jobs : list of (camera_id, open_reader, n_frames, list of SeededTarget)
        ``open_reader()`` returns the camera's VideoReader; it must be picklable (e.g.
        ``functools.partial(mdh_core.io.video.open_video, path)``) to run in worker processes.
    algorithm : str
    options : TrackOptions
    progress : callable, optional

    Returns
    -------
    list of Tracks
        One per job group (a camera's targets may be split over several groups).
    """
    opts = resolve_options(options)
    from mdh_core.cpus import usable_cpus

    # never more processes than the cores this process may use (MDH_MAX_WORKERS: mdh batch's
    # --task-cpus), whatever the case asks for
    opts = replace(opts, workers=min(opts.workers, usable_cpus()))
    work = sum(n * len(s) for _, _, n, s in jobs)
    total_frames = 0
    tasks = []
    n_cams = max(1, len(jobs))
    for cam, open_reader, n, seeded in jobs:
        groups = _split(seeded, max(1, opts.workers // n_cams)) if opts.workers > 1 else [seeded]
        for g in groups:
            tasks.append((open_reader, g, cam))
            total_frames += n - min((s.frame0 for s in g), default=n)
    if opts.workers <= 1 or len(tasks) <= 1 or work < PARALLEL_MIN_MEASUREMENTS:
        out = []
        for cam, open_reader, n, seeded in jobs:
            reader = open_reader()
            try:
                out.append(track_seeded(reader, seeded, algorithm, opts, cam, progress))
            finally:
                reader.close()
        return out
    import multiprocessing as mp

    ctx = mp.get_context("spawn")     # fork is unsafe with OpenCV's and tqdm's threads
    q = ctx.Queue()
    with ProcessPoolExecutor(max_workers=min(opts.workers, len(tasks)), mp_context=ctx,
                             initializer=_worker_init, initargs=(q,)) as ex:
        futures = [ex.submit(_run_job, opener, g, algorithm, opts, cam) for opener, g, cam in tasks]

        def ticks():
            pending = set(futures)
            while pending:
                try:
                    n = q.get(timeout=0.2)
                    for _ in range(n):
                        yield None
                except queue.Empty:
                    pass
                done, pending = wait(pending, timeout=0, return_when=FIRST_COMPLETED)
                for f in done:
                    f.result()          # re-raise a worker's error at once
        it = ticks()
        if progress is not None:
            it = progress(it, total=total_frames, desc="track")
        for _ in it:
            pass
        return [f.result() for f in futures]


def concat_tracks(parts):
    """Concatenate :class:`Tracks` (no reordering; the writer sorts)."""
    parts = [p for p in parts if len(p)]
    if not parts:
        return _tracks([], [], [], [], [], "")
    return Tracks(np.concatenate([p.frame for p in parts]), np.concatenate([p.camera for p in parts]),
                  np.concatenate([p.target for p in parts]), np.concatenate([p.uv_px for p in parts]),
                  np.concatenate([p.quality for p in parts]))


# ----------------------------------------------------------------------------- mdh track
def seeds_failed_everywhere(jobs):
    """True when no job (camera) has a seeded target left."""
    return not any(s for *_, s in jobs)


def track_command(case_path, out_dir, algorithm=None, progress=None) -> Path:
    """``mdh track CASE --out DIR``: track every seeded target of every camera -> ``tracks.csv``.

    Parameters
    ----------
    case_path : path-like
        The case TOML (its ``[tracking]`` table: ``algorithm``, ``seeds``, options).
    out_dir : path-like
        Output folder; ``tracks.csv`` is written atomically.
    algorithm : str, optional
        Overrides the case's algorithm.
    progress : callable, optional
        ``progress(iterable, total=, desc=)`` (the CLI's progress bar).

    Returns
    -------
    Path
        The written ``tracks.csv``.

    Raises
    ------
    MdhInputError
        Missing seeds, a seeded camera without video, bad options; seeds outside the
        image/video or on no target with ``on_seed_failure = "error"`` (default: skipped with a
        warning; an error only when no seed at all can be measured).
    """
    from mdh_core.io.case import load_case
    from mdh_core.io.video import open_video

    t_start = time.perf_counter()
    case = load_case(case_path, need_videos=True)
    algorithm = algorithm or case.tracking.algorithm
    if algorithm not in ALGORITHMS:
        raise MdhInputError(f"tracking algorithm {algorithm!r} is unknown; use one of {', '.join(ALGORITHMS)}")
    if case.tracking.seeds is None:
        raise MdhInputError(f"{case.path}: [tracking] has no seeds file (seeds = \"seeds.csv\")")
    opts = resolve_options(case.tracking.options, f"{case.path}: [tracking]")
    seeds = read_tracks(case.tracking.seeds, cameras=list(case.cameras), targets=case.all_target_ids())
    if len(seeds) == 0:
        raise MdhInputError(f"{case.tracking.seeds}: no seed rows")
    owners = case.target_owner()
    jobs = []
    for cam_id, spec in case.cameras.items():
        m = seeds.camera == cam_id
        if not m.any():
            warnings.warn(f"camera {cam_id!r} has no seeds in {case.tracking.seeds}; it is not tracked")
            continue
        cam_seeds = {}
        for f, t, uv in zip(seeds.frame[m], seeds.target[m], seeds.uv_px[m]):
            if t in cam_seeds:
                raise MdhInputError(f"{case.tracking.seeds}: target {t!r} has more than one seed in camera {cam_id!r} "
                                    f"(frames {cam_seeds[t][0]} and {f}); give one seed per target and camera")
            cam_seeds[str(t)] = (int(f), (float(uv[0]), float(uv[1])))
        if spec.video is None:
            raise MdhInputError(f"{case.path}: camera {cam_id!r} has seeds but no video")
        reader = open_video(spec.video)
        try:
            cal_size = tuple(getattr(spec.calibration, "image_size", reader.image_size))
            if tuple(reader.image_size) != cal_size:
                warnings.warn(f"camera {cam_id!r}: video {spec.video} is {reader.image_size[0]}x{reader.image_size[1]} "
                              f"but its calibration says {cal_size[0]}x{cal_size[1]}")
            seeded = seed_targets(reader, cam_seeds, algorithm, opts,
                                  where=f"{case.tracking.seeds}: camera {cam_id!r}, ", owners=owners)
            jobs.append((cam_id, partial(open_video, spec.video), len(reader), seeded))
        finally:
            reader.close()
    if seeds_failed_everywhere(jobs):
        raise MdhInputError(f"{case.tracking.seeds}: no seed could be measured in any camera (see the warnings)")
    t_track = time.perf_counter()
    tracks = concat_tracks(run_jobs(jobs, algorithm, opts, progress))
    dt = time.perf_counter() - t_track
    out = Path(out_dir) / "tracks.csv"
    write_tracks(out, tracks)
    n_targets = sum(len(s) for *_, s in jobs)
    print(f"tracked {n_targets} targets in {len(jobs)} camera(s) with {algorithm}: {len(tracks)} rows "
          f"in {dt:.2f} s ({len(tracks) / max(dt, 1e-9):.0f} measurements/s incl. decoding; "
          f"{time.perf_counter() - t_start:.2f} s in all)")
    print(f"wrote {out}")
    return out
