"""The per-camera measurement loop: prediction, search, loss and re-acquisition.

Each frame every active target of a camera is measured afresh against its fixed model (no
drift; :mod:`mdh_core.track.seeding`). ``correlation_advanced`` also fits the target's local
affine (rotation, scale, shear); only that affine is carried from frame to frame, as the next
frame's starting guess.

1. **Prediction.** The centre of a steadily tracked target is predicted from its last measured
   positions (:func:`mdh_core.track.predict.predict_position`) and measured within
   ``search_radius_px`` of the prediction. **Fast motion** (a head at 10-20 px/frame,
   4 px/frame^2): when that fails, the target is searched around its constant-acceleration
   prediction within a radius grown by its last acceleration (``ACCEL_*``), and, failing that,
   once more after the other steadily tracked targets, predicted from those of them already
   measured. A target without a velocity of its own (just seeded, re-acquired or lost) is
   predicted from its neighbours (:mod:`mdh_core.track.predict`); without any, the
   constant-velocity prediction is used (coasting).
2. **Lost and re-acquired.** A target is lost when the detector finds nothing (occluded, at or
   beyond the image border, fit diverged) or the quality is below ``min_quality`` (or drops by
   more than ``quality_drop``) for ``quality_lost_frames`` consecutive frames (a shorter quality
   dip has no rows, but the target keeps its tracked state). No row is written while it is
   lost. Its prediction follows its neighbours (or, without any, keeps extrapolating for
   ``coast_frames`` frames, then holds)
   and the search radius widens to ``lost_search_radius_px``. The target is re-acquired when a
   measurement within that radius of the prediction has the quality again and is not on top of
   another target measured in the same frame. After ``coast_frames`` (no reference quality left)
   a target whose owner has too few targets measured to check it (the neighbour gate) is taken
   back only from its owner's pose (6., :func:`reacquisition_checked`).
3. **Motion blur** (``shutter_fraction`` > 0). A target moving fast is smeared over the exposure;
   it is matched against its template smeared by its own image displacement during the
   exposure (:func:`motion_blur_px`: its velocity at the frame from its last measurements, or
   from its prediction, times ``shutter_fraction``), and the quality rules judge that match.
   ``shutter_fraction = "auto"`` estimates it from the images (:class:`ShutterEstimate`): the
   tracking starts without a blur model, and the first fast measurements are re-matched with
   templates smeared by :data:`SHUTTER_CANDIDATES` of their velocity; the best mean quality
   (refined by a parabola) is the shutter fraction from then on. A target smeared so much that
   the detector fits its centre only has its local affine refitted first with the unsmeared
   template, kept if it matches better (:data:`BLUR_AFFINE_REFRESH_RADIUS_PX`): else the affine
   stays behind a turning body.
4. **No false locks.** A measurement of a lost, just seeded or re-acquired target, or from a
   retry or a widened search, is rejected when the neighbours disagree
   (:func:`mdh_core.track.predict.passes_neighbour_gate`).
5. **A whole body missed.** When fewer than ``NEIGHBOUR_GATE_MIN`` targets of an owner are
   measured in a frame, so that they cannot predict the others (a head jumping 34-80
   px/frame on the 10-frame compressed crash: every target leaves its search window at
   once), the owner's remaining targets are searched together
   (:mod:`mdh_core.track.group_search`: their common shift by mean correlation).
6. **Acquisition from the geometry** (``geometry``, :mod:`mdh_core.track.acquire`). After each
   frame, the targets of an owner not measured in it are predicted from the pose its measured
   ones give (PnP with the CMM coordinates or the body's target model, from
   :data:`~mdh_core.track.acquire.PNP_MIN_TARGETS` measured targets on) and measured there: a lost one with its
   model (it came back into the image or from behind something), one never tracked in this
   camera is seeded there (not in view in its seed frame); without a reference quality (never
   tracked, or lost past ``coast_frames``) it needs a first acquisition's evidence
   (:func:`mdh_core.track.acquire.acquisition_accepted`: a high quality near the prediction, or
   a lower one right at it).

Every range of frames without a row has a stated reason (:func:`loss_reason`): left the image
(predicted outside or its template cut by the border), occluded (the contrast at the prediction
is gone), rejected (a match off the neighbours' prediction or on another target), quality
(a dip shorter than ``quality_lost_frames``, or lost after that many frames) or not found.
"""

from __future__ import annotations

import math

import numpy as np

from mdh_core.errors import MdhInputError
from mdh_core.io.regions import window_access
from mdh_core.io.tables import Tracks
from mdh_core.track import acquire as acq
from mdh_core.track import detectors
from mdh_core.track import predict
from mdh_core.track.detectors import (
    MOTION_BLUR_FREEZE_RADII,
    detect,
    detect_correlation_advanced_many,
    model_fit_enabled,
    template_size_px,
)
from mdh_core.track.group_search import GROUP_MIN_TARGETS, group_shift
from mdh_core.track.options import resolve_options
from mdh_core.track.predict import (
    neighbour_anchor,
    neighbour_gate_judges,
    neighbour_prediction,
    no_velocity,
    passes_neighbour_gate,
    predict_position,
    rotate_affine,
)
from mdh_core.track.prefetch import prefetch_track_frames
from mdh_core.track.scale import (
    AFFINE_ALGORITHM,
    apparent_radius_px,
    SCALE_CHECK_FRAMES,
    SEED_REMEASURE_RADIUS_PX,
    follow_scale,
    scale_check,
    seed_at_rung,
    switch_rule,
)
from mdh_core.track.seeding import seed_target, seed_targets
from mdh_core.track.wide import (
    MIN_CONTRAST_RATIO,
    WIDE_GROWTH_PX_PER_FRAME,
    WIDE_MAX_RADIUS_PX,
    WIDE_SEARCH_RADIUS_PX,
    intensity_spread,
    wide_search,
)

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
#: quality drops of 0.015-0.025 (synthetic.fastvideo occluder cases, seeds 0-3, correlation_advanced);
#: an uncovered target's quality returns to within ~0.001 of its reference there.
REACQUIRE_DROP_FRACTION = 1.0 / 3.0
#: correlation_advanced: a steadily tracked target is first measured with this search radius,
#: which skips the coarse NCC search (speed); on failure the full radius is tried. The frame's
#: steady targets are measured so together, in one ``detect_correlation_advanced_many``.
FAST_SEARCH_RADIUS_PX = 0.9
#: ... used when the last prediction error was below this, px.
FAST_PATH_MAX_ERROR_PX = 0.5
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
#: Group search (:mod:`mdh_core.track.group_search`): each target is measured within this
#: radius of its own correlation peak at the body's shift (whole px), px.
GROUP_FINE_RADIUS_PX = 2.0
#: Motion blur: ``quality_drop`` grows by this much per px of the target's blur length. A smeared
#: pattern has less contrast left against the same noise (and a path-traced render samples the
#: exposure with a few rays per pixel), so its quality falls with its speed even when it is
#: matched by its blurred template: on the onboard Blender render (shutter 0.5, 8 samples),
#: started at the truth, the median quality falls from 0.983 (blur < 1.5 px) to 0.955 (blur 4.5-6
#: px), single frames to 0.94 (0.005-0.007 per px; scatter +-0.015).
MOTION_BLUR_DROP_PER_PX = 0.01
#: A target smeared by at least ``MOTION_BLUR_FREEZE_RADII`` of its radii is fitted for its centre
#: only (:mod:`mdh_core.track.detectors`), so its local affine would stay as it was while the body
#: turns. It is first fitted afresh with the unsmeared template at the prediction (this search
#: radius, px: no coarse search); the smeared fits there from the old and from the refitted affine
#: are compared, and the affine of the better quality is kept (the refit alone also takes up the
#: smear as a stretch: always using it lost targets where the old affine was still right). On the
#: onboard Blender render (shutter 0.5) the carried affine had fallen ~25 deg and 40 % in scale
#: behind head target H07 after it was lost in frames 12-14, and its smeared fits slipped 1.7 and
#: 2.6 px in frames 16-17; with the comparison, head centre errors RMS 0.104 px, max 0.26 px (were
#: 0.211, 2.63), 317 of the 320 head rows (were 301); with ``"auto"`` 309 rows, RMS 0.099 px.
BLUR_AFFINE_REFRESH_RADIUS_PX = FAST_SEARCH_RADIUS_PX


#: ``shutter_fraction = "auto"``: the shutter fractions tried (exposure / frame interval), ...
SHUTTER_CANDIDATES = (0.0, 0.25, 0.5, 0.75, 1.0)
#: ... on measurements of targets moving at least this many of their radii per frame ...
SHUTTER_ESTIMATE_MIN_SPEED_RADII = 0.6
#: ... until this many measurements are collected (fewer at the end of the video: the estimate
#: is not used). Below this speed the smear of a 0.25 step changes the quality by ~0.005.
SHUTTER_ESTIMATE_SAMPLES = 6


class ShutterEstimate:
    """Running estimate of the shutter fraction from the qualities of re-matched fast targets.

    Attributes
    ----------
    sums : list of float
        Per :data:`SHUTTER_CANDIDATES` entry, the sum of the qualities (0 where not found).
    n : int
        Measurements used.
    value : float or None
        The estimate once ``n`` reaches :data:`SHUTTER_ESTIMATE_SAMPLES`.
    """

    def __init__(self):
        self.sums = [0.0] * len(SHUTTER_CANDIDATES)
        self.n = 0
        self.value = None

    def add(self, image, uv_px, model, algorithm, affine, velocity_px):
        """Re-match one measurement at ``uv_px`` with every candidate smear of ``velocity_px``
        (px/frame); returns the estimate once it is complete, else None."""
        for j, f in enumerate(SHUTTER_CANDIDATES):
            det = detect(image, uv_px, model, algorithm, FAST_SEARCH_RADIUS_PX, affine,
                         (f * velocity_px[0], f * velocity_px[1]))
            self.sums[j] += 0.0 if det is None else det.quality
        self.n += 1
        if self.n >= SHUTTER_ESTIMATE_SAMPLES:
            q = self.sums
            j = max(range(len(q)), key=q.__getitem__)
            f = SHUTTER_CANDIDATES[j]
            if 0 < j < len(q) - 1:
                den = q[j - 1] - 2.0 * q[j] + q[j + 1]
                if den < 0:
                    step = SHUTTER_CANDIDATES[j + 1] - SHUTTER_CANDIDATES[j]
                    f += step * 0.5 * (q[j - 1] - q[j + 1]) / den
            self.value = min(1.0, max(0.0, f))
        return self.value


def motion_blur_px(hist, frame, uv_pred_px, shutter_fraction):
    """A target's displacement during the exposure of ``frame`` (its motion blur), px.

    The velocity at ``frame`` is extrapolated from the target's own last measurements when they
    are in consecutive frames ending at ``frame - 1`` (three: last velocity plus 1.5 times the
    last acceleration; two: the last velocity), else it is the mean velocity from its last
    measurement to its prediction ``uv_pred_px`` (from its neighbours when lost or just seeded).

    Parameters
    ----------
    hist : list of (int, float, float)
        The target's last measurements ``(frame, u_px, v_px)``, oldest first.
    frame : int
        The frame to be measured.
    uv_pred_px : (float, float)
        The target's predicted position in ``frame``, px.
    shutter_fraction : float
        Exposure time / frame interval.

    Returns
    -------
    (float, float) or None
        ``shutter_fraction`` times the velocity (px/frame); None without a shutter.
    """
    if not shutter_fraction > 0:
        return None
    f1, u1, v1 = hist[-1]
    gap = frame - f1
    if gap <= 0:
        return None
    if gap == 1 and len(hist) >= 2 and hist[-2][0] == f1 - 1:
        _, u0, v0 = hist[-2]
        vu, vv = u1 - u0, v1 - v0
        if len(hist) >= 3 and hist[-3][0] == f1 - 2:
            _, um, vm = hist[-3]
            vu += 1.5 * (u1 - 2.0 * u0 + um)
            vv += 1.5 * (v1 - 2.0 * v0 + vm)
    else:
        vu, vv = (uv_pred_px[0] - u1) / gap, (uv_pred_px[1] - v1) / gap
    return shutter_fraction * vu, shutter_fraction * vv


def track_seeded(reader, seeded, algorithm, options=None, camera_id="", progress=None, last_frame=None,
                 report=None, shutter_report=None, geometry=None):
    """Track already-seeded targets through a video (the measurement loop).

    Parameters
    ----------
    reader : VideoReader
        ``read_gray(i)``, ``len()``, ``image_size``.
    seeded : list of SeededTarget
        A target may have several (re-seeds, :mod:`mdh_core.track.reseed`): its track from one
        seed ends at the frame of its next seed, where tracking restarts from that seed.
    algorithm : str
    options : TrackOptions or dict, optional
    camera_id : str
        Written in the rows' camera column.
    progress : callable, optional
        ``progress(iterable, total=, desc=)`` wrapping the frame loop.
    last_frame : int, optional
        Last frame to track (default: the video's last).
    report : list, optional
        Receives one dict ``{"camera", "target", "from_frame", "to_frame", "reason"}`` per range
        of frames in which a target has no row, with its reason (:func:`loss_reason`).
    shutter_report : list, optional
        Receives one dict: the shutter fraction the targets of this call were tracked with,
        ``{"camera", "targets" (sorted ids), "setting" (the option: a number or "auto"),
        "value" (the fraction used: the option, or the estimate from ``from_frame`` on; None for
        "auto" without enough fast measurements to estimate it, when no blur model was used),
        "from_frame" (first frame tracked with ``value``: the estimate is used from the measurement
        that completes it on), "samples" (fast measurements the
        estimate used; 0 for a given number)}``.
    geometry : CameraGeometry, optional
        The camera's intrinsics and the owners' target coordinates
        (:mod:`mdh_core.track.acquire`): each frame, an owner's targets not tracked in it are
        predicted from the pose its tracked ones give, and acquired there (also those never
        seeded in this camera). Default: no acquisition from the geometry.

    Returns
    -------
    Tracks
        One row per target and frame in which it was measured (seed frames included), with
        ``quality``.
    """
    opts = resolve_options(options)
    with model_fit_enabled(opts.model_fit):
        return _track_seeded(reader, seeded, algorithm, opts, camera_id, progress, last_frame, report,
                             shutter_report, geometry)


def _track_seeded(reader, seeded, algorithm, options=None, camera_id="", progress=None, last_frame=None,
                  report=None, shutter_report=None, geometry=None):
    """The loop of :func:`track_seeded`, the model fit already set from its options."""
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
    # scale tracking (mdh_core.track.scale): the model radius follows the fitted apparent size
    scaling = opts.scale_tracking is not False       # True (every rung) or "auto" (large changes only)
    switch_rungs, switch_confirm = switch_rule(opts.scale_tracking)
    scale_fitted = algorithm == AFFINE_ALGORITHM
    estimate = ShutterEstimate() if opts.shutter_fraction == "auto" else None
    shutter = 0.0 if estimate is not None else opts.shutter_fraction
    shutter_used = {"camera": camera_id, "targets": sorted({s.target for s in seeded}),
                    "setting": opts.shutter_fraction, "value": None if estimate is not None else float(shutter),
                    "from_frame": None if estimate is not None else int(start), "samples": 0}
    if shutter_report is not None:
        shutter_report.append(shutter_used)
    # 0: neighbour prediction off; a re-seeded target is one target
    use_neighbours = predict.NEIGHBOUR_COUNT > 0 and len({s.target for s in seeded}) > 1
    # The wide search is for targets without rigid neighbours (none of the same owner): among
    # look-alike neighbours it latched onto the wrong one on the onboard Blender render.
    owner_count = {}
    for o in {s.target: s.owner for s in seeded}.values():
        owner_count[o] = owner_count.get(o, 0) + 1
    # Per-target state, in plain Python lists (cheaper than numpy scalars at this size).
    active = []                        # indices into the lists below
    names, models, tops, hists, affines, lost, last_err, quals = [], [], [], [], [], [], [], []
    dips = []                          # consecutive frames of too low quality while not lost
    owners, starts, anchors = [], [], []   # anchors: (frame, neighbours, affine) or None
    spreads = []                       # intensity spread around the target in its seed frame
    scale_checked = []                 # frame of the last scale check (detectors fitting no affine)
    scale_asks = []                    # consecutive fits / checks asking for another rung (switch_confirm)
    gaps = []                          # open range without rows: [from_frame, kind, worst, limit, n] or None
    report = [] if report is None else report
    current = {}                       # target -> index of its state from its latest seed
    poses = {}                         # owner -> its last pose in this camera (acquire)
    tries = {}                         # target never tracked here -> (seed attempts, last frame)
    owner_spreads = {}                 # owner -> seed-frame spreads of its targets (acquire)
    retry_ok = [False]                 # set by measure(): the failed target may be retried

    def close_gap(k, to_frame):
        g = gaps[k]
        if g is not None:
            report.append({"camera": camera_id, "target": names[k], "from_frame": g[0], "to_frame": to_frame,
                           "reason": loss_reason(*g[1:5], lost_after=opts.quality_lost_frames, declared=g[5])})
            gaps[k] = None

    def note(k, i, kind, value=None, limit=None):
        """Frame i of target k has no row, because of kind (see loss_reason)."""
        g = gaps[k]
        if g is not None and g[1] != kind:
            close_gap(k, i - 1)
            g = None
        if g is None:
            gaps[k] = [i, kind, value, limit, 1, lost[k] > 0]
        else:
            g[4] += 1
            g[5] = lost[k] > 0
            if value is not None and (g[2] is None or value < g[2]):
                g[2] = value

    def fail(k, i=None, kind=None, value=None, limit=None):
        if kind == "quality" and lost[k] == 0:
            if dips[k] + 1 < opts.quality_lost_frames:
                dips[k] += 1           # a quality dip: no row, not lost (yet)
                last_err[k] = math.inf
                note(k, i, kind, value, limit)
                return
            lost[k] = dips[k]          # lost: its dip frames count as lost frames
        dips[k] = 0
        lost[k] += 1
        last_err[k] = math.inf
        if lost[k] > coast:
            quals[k].clear()
        if i is not None:
            note(k, i, kind, value, limit)

    def size_px(k):
        """Target k's apparent radius, px (its model's radius seen through its last affine): what
        the tracker's geometric decisions (clearance, separation, the smear's freeze) go by, so
        that they follow the target's size in the image, not the radius its model started from."""
        return apparent_radius_px(models[k].radius_px, affines[k])

    def give_up(k, i, img, measured, pu, pv, q_min, det, blur=None, rejected=False):
        """Target k was not found around its prediction (pu, pv) in frame i: searched wider
        (coarse to fine); True when a row was written. Else the frame is noted as occluded (no
        contrast left at the prediction), rejected (a match of the quality, but off its
        neighbours' prediction, on another target or beyond the search radius), of too low
        quality, or not found."""
        spread = intensity_spread(img, (pu, pv), models[k].radius_px)
        if spread is None:
            fail(k, i, "left")
            return False
        ratio = spread / spreads[k] if spreads[k] > 0 else 1.0
        best_q = det.quality if det is not None else None
        sep = MIN_SEPARATION_RADII * size_px(k)
        wide_r = min(WIDE_SEARCH_RADIUS_PX + WIDE_GROWTH_PX_PER_FRAME * lost[k], WIDE_MAX_RADIUS_PX)
        cands = wide_search(img, (pu, pv), models[k], algorithm, affines[k], measured, wide_r, blur) \
            if not (use_neighbours and owner_count.get(owners[k], 0) > 1) else []
        for cand in cands:
            if not (0.0 <= cand.u <= w - 1 and 0.0 <= cand.v <= h - 1):
                continue
            if cand.quality < q_min:
                best_q = cand.quality if best_q is None else max(best_q, cand.quality)
                continue
            if not all(math.hypot(cand.u - mu, cand.v - mv) >= sep for mu, mv in measured):
                continue
            if use_neighbours and not passes_neighbour_gate(neighbours_of(k), hists, i, hists[k][-1][1:],
                                                            (cand.u, cand.v)):
                continue
            accept(k, i, cand, pu, pv, measured)
            return True
        half = template_size_px(models[k].radius_px) // 2
        if not (half <= pu <= w - 1 - half and half <= pv <= h - 1 - half):
            fail(k, i, "left")           # its template is cut by the image border
        elif ratio < MIN_CONTRAST_RATIO:
            fail(k, i, "occluded", ratio, MIN_CONTRAST_RATIO)
        elif rejected:
            fail(k, i, "rejected")
        elif best_q is not None:
            fail(k, i, "quality", best_q, q_min)
        else:
            fail(k, i, "not found", None, wide_r)
        return False

    def accept(k, i, det, pu, pv, measured, img=None):
        nonlocal shutter, estimate
        if estimate is not None and img is not None:
            (f0, u0, v0) = hists[k][-1]
            vu, vv = det.u - u0, det.v - v0
            if f0 == i - 1 and math.hypot(vu, vv) >= SHUTTER_ESTIMATE_MIN_SPEED_RADII * models[k].radius_px:
                value = estimate.add(img, (det.u, det.v), models[k], algorithm,
                                     det.affine if det.affine is not None else affines[k], (vu, vv))
                if value is not None:
                    shutter_used.update(value=value, from_frame=i, samples=estimate.n)
                    shutter, estimate = value, None
        close_gap(k, i - 1)
        last_err[k] = math.hypot(det.u - pu, det.v - pv)
        lost[k] = 0
        dips[k] = 0
        hist = hists[k]
        hist.append((i, det.u, det.v))
        if len(hist) > 3:
            del hist[0]
        q_shift = 0.0
        if det.affine is not None:
            affines[k] = det.affine
            if scaling and scale_fitted:
                m, a = follow_scale(models[k], affines[k], None, switch_rungs)
                scale_asks[k] = 0 if m is models[k] else scale_asks[k] + 1
                if scale_asks[k] >= switch_confirm:
                    q_shift = switch_model(k, m, a, det, frame_img[0])
        elif scaling and frame_img[0] is not None and i - scale_checked[k] >= SCALE_CHECK_FRAMES:
            scale_checked[k] = i
            m = scale_check(frame_img[0], models[k], affines[k], (det.u, det.v), switch_rungs)
            scale_asks[k] = 0 if m is models[k] else scale_asks[k] + 1
            if scale_asks[k] >= switch_confirm:
                q_shift = switch_model(k, m, affines[k], det, frame_img[0])
        qk = quals[k]
        qk.append(det.quality + q_shift)
        if len(qk) > REFERENCE_QUALITY_FRAMES:
            del qk[0]
        measured.append((det.u, det.v))
        rows_f.append(i), rows_t.append(names[k]), rows_u.append(det.u), rows_v.append(det.v)
        rows_q.append(det.quality)

    def switch_model(k, model, affine, det, image):
        """Target k, accepted at ``det``, moves to the scale ladder's ``model`` (and ``affine``,
        the same warped shape): its quality with the new model differs (the template's extent and
        blur), so its reference qualities are shifted by the difference in this frame, measured
        again with the new model; returns that shift. When the new model cannot measure it (its
        larger template reaches past the image border), target k keeps its model."""
        scale_asks[k] = 0
        d = detect(image, (det.u, det.v), model, algorithm, SEED_REMEASURE_RADIUS_PX, affine)
        if d is None:
            return 0.0
        models[k], affines[k] = model, affine
        if d.affine is not None:
            affines[k] = d.affine
        shift = d.quality - det.quality
        quals[k][:] = [q + shift for q in quals[k]]
        return shift

    def neighbours_of(k):
        anchor = anchors[k]
        if anchor is None or anchor[0] != hists[k][-1][0]:
            anchor = anchors[k] = neighbour_anchor(k, hists, owners, starts, active) + (affines[k],)
        return anchor

    def add_target(s, i, img, measured):
        """Start tracking seeded target s (a SeededTarget) in frame i: state and seed row."""
        if s.target in current:    # re-seeded: its earlier track ends before this frame
            if current[s.target] in active:
                active.remove(current[s.target])
            close_gap(current[s.target], i - 1)
        k = current[s.target] = len(names)
        model, seed = seed_at_rung(img, s.model, s.seed, algorithm, s.options.min_quality) \
            if opts.scale_tracking is True \
            else (s.model, s.seed)
        names.append(s.target)
        models.append(model)
        tops.append(s.options)
        hists.append([(i, seed.u, seed.v)])
        affines.append(seed.affine)
        lost.append(0)
        dips.append(0)
        last_err.append(math.inf)
        quals.append([seed.quality])
        owners.append(s.owner)
        starts.append(i)
        anchors.append(None)
        spreads.append(intensity_spread(img, (seed.u, seed.v), model.radius_px) or 0.0)
        owner_spreads.setdefault(s.owner, []).append(spreads[-1])
        scale_checked.append(i)
        scale_asks.append(0)
        gaps.append(None)
        rows_f.append(i), rows_t.append(s.target), rows_u.append(seed.u), rows_v.append(seed.v)
        rows_q.append(seed.quality)
        measured.append((seed.u, seed.v))
        active.append(k)

    def acquire(i, img, measured):
        """Frame i is measured: every owner's targets not tracked in it are predicted from the
        pose its tracked ones give (:mod:`mdh_core.track.acquire`) and, where the prediction is
        inside the image, measured there (a lost target with its model; one never tracked in
        this camera is seeded there)."""
        now = {names[k]: k for k in active if hists[k][-1][0] == i}
        for owner, (ids, xyz_mm) in geometry.owners.items():
            have = [j for j, t in enumerate(ids) if t in now]
            if len(have) == len(ids) or len(have) < acq.PNP_MIN_TARGETS:
                continue
            uv_have = [hists[now[ids[j]]][-1][1:] for j in have]
            pose = acq.solve_pose(xyz_mm[have], uv_have, geometry.K, geometry.dist, poses.get(owner))
            if pose is None:
                poses.pop(owner, None)
                continue
            poses[owner] = pose
            missing = [j for j in range(len(ids)) if ids[j] not in now]
            for j, (pu, pv) in zip(missing, acq.project_points(xyz_mm[missing], pose, geometry.K, geometry.dist)):
                t = ids[j]
                k = current.get(t)
                if k is not None and k not in active:
                    k = None
                topts = opts.for_target(t)
                radius = size_px(k) if k is not None else topts.target_radius_px
                margin = acq.ACQUIRE_DEFAULT_MARGIN_PX if radius is None else template_size_px(radius) // 2 + 1.0
                inside = margin <= pu <= w - 1 - margin and margin <= pv <= h - 1 - margin
                if not inside:
                    tries.pop(t, None)
                    continue
                if acq.is_covered((pu, pv), radius, ((hists[m][-1][1], hists[m][-1][2], size_px(m))
                                                     for m in now.values())):
                    continue
                if k is None:
                    n_tried, last = tries.get(t, (0, -math.inf))
                    if n_tried >= acq.ACQUIRE_EVERY_FRAME_TRIES and i - last < acq.ACQUIRE_RETRY_FRAMES:
                        continue
                    tries[t] = (n_tried + 1, i)
                    if not acq.has_target_contrast(img, (pu, pv), radius, owner_spreads.get(owner)):
                        continue     # hidden: the attempt counts (the same retry frames as without the test)
                    try:
                        sd = seed_target(img, t, i, (pu, pv), algorithm, topts, owner=owner, explain=False)
                    except MdhInputError:
                        continue
                    det = sd.seed
                else:
                    if not acq.has_target_contrast(img, (pu, pv), radius, (spreads[k],)):
                        continue     # still hidden: measure() noted the frame (occluded)
                    det = detect(img, (pu, pv), models[k], algorithm, acq.ACQUIRE_SEARCH_RADIUS_PX, affines[k])
                if det is None:
                    continue
                offset = math.hypot(det.u - pu, det.v - pv)
                if k is None or lost[k] > coast:
                    # never tracked here, or its reference quality is gone: a first acquisition's evidence
                    if not acq.acquisition_accepted(det.quality, offset, topts.min_quality):
                        continue
                elif det.quality < quality_floor(k, True, None) or offset > acq.ACQUIRE_MAX_OFFSET_PX:
                    continue
                sep = MIN_SEPARATION_RADII * (size_px(k) if k is not None else sd.model.radius_px)
                if not all(math.hypot(det.u - mu, det.v - mv) >= sep for mu, mv in measured):
                    continue
                if k is None:
                    tries.pop(t, None)
                    add_target(sd, i, img, measured)
                    now[t] = current[t]
                else:
                    reopen(k, i)
                    accept(k, i, det, pu, pv, measured)
                    now[t] = k

    def rescue_groups(ks, i, img, measured):
        """Targets ``ks`` are still to be measured in frame i (failed steady ones and lost or
        just re-acquired ones): those of an owner of which fewer than ``NEIGHBOUR_GATE_MIN``
        targets are measured in frame i yet are searched as a group (:func:`group_shift`); a
        target found at its prediction plus the group's shift with its quality is accepted."""
        if not use_neighbours:
            return
        by_owner = {}
        for k in ks:
            if owners[k] is not None:
                by_owner.setdefault(owners[k], []).append(k)
        for o, group in by_owner.items():
            # NEIGHBOUR_GATE_MIN neighbours measured in frame i (not just seeded there) predict
            # them instead (one gives only a shift: off by the body's rotation)
            if len(group) < GROUP_MIN_TARGETS or sum(owners[j] == o and hists[j][-1][0] == i and starts[j] < i
                                                     for j in active) >= predict.NEIGHBOUR_GATE_MIN:
                continue
            fresh = [k for k in group if hists[k][-1][0] == i - 1]
            if len(fresh) >= GROUP_MIN_TARGETS:
                group = fresh              # lost ones coast apart; they follow from these
            preds = [predict_position(hists[k], i, coast, acceleration) for k in group]
            found = group_shift(img, preds, [models[k] for k in group], [affines[k] for k in group])
            for k, uv in zip(group, found or ()):
                if uv is None:
                    continue
                qu, qv = uv
                det = detect(img, (qu, qv), models[k], algorithm, GROUP_FINE_RADIUS_PX, affines[k])
                if det is None or not 0.0 <= det.u <= w - 1 or not 0.0 <= det.v <= h - 1:
                    continue
                if det.quality < quality_floor(k, lost[k] > 0 or dips[k] > 0, None):
                    continue
                sep = MIN_SEPARATION_RADII * size_px(k)
                if not all(math.hypot(det.u - mu, det.v - mv) >= sep for mu, mv in measured):
                    continue
                accept(k, i, det, qu, qv, measured)

    def reopen(k, i):
        """Target k, already noted as without a row in frame i, is measured in frame i after
        all: its open range of frames without rows ends at i - 1."""
        g = gaps[k]
        if g is not None and g[0] == i:
            gaps[k] = None
        elif g is not None:
            g[4] -= 1

    def quality_floor(k, is_lost, blur):
        """The quality target k needs to be accepted (min_quality, quality_drop)."""
        to = tops[k]
        q_min = to.min_quality
        drop = DEFAULT_QUALITY_DROP.get(algorithm) if to.quality_drop is None else to.quality_drop
        if drop is not None and lost[k] <= coast and quals[k]:
            extra = 0.0 if blur is None else MOTION_BLUR_DROP_PER_PX * math.hypot(blur[0], blur[1])
            q_min = max(q_min, _median(quals[k]) - (drop * REACQUIRE_DROP_FRACTION if is_lost else drop) - extra)
        return q_min

    batched = {}                       # k -> ((pu, pv, blur), affine, detection) of fast_batch()

    def fast_batch(i, img, todo):
        """The fast-path detections of frame i's steady targets (tracked, with a velocity, last
        error small), all in one :func:`detect_correlation_advanced_many`, with the inputs
        :func:`measure` gives them; measure uses a result when its input is the same (else it
        detects again: a target whose state changed in between)."""
        batched.clear()
        keys, guesses, mods, affs, blurs = [], [], [], [], []
        for k in todo:
            hist = hists[k]
            if lost[k] > 0 or not last_err[k] < FAST_PATH_MAX_ERROR_PX or no_velocity(hist):
                continue
            pu, pv = predict_position(hist, i, coast, acceleration)
            radius = tops[k].search_radius_px
            if not (-radius <= pu <= w - 1 + radius and -radius <= pv <= h - 1 + radius):
                continue
            keys.append((k, (pu, pv, motion_blur_px(hist, i, (pu, pv), shutter) if shutter > 0 else None)))
            guesses.append((pu, pv))
            mods.append(models[k])
            affs.append(affines[k])
            blurs.append(keys[-1][1][2])
        if len(keys) < 2:
            return
        # a RAW frame is unpacked only in these windows (mdh_core.io.regions); anything else
        # the loop does with the frame decodes it whole
        image, before_cut = window_access(img, hint=True)
        dets = detect_correlation_advanced_many(image, guesses, mods, FAST_SEARCH_RADIUS_PX, affs, blurs, before_cut)
        for (k, key), a, det in zip(keys, affs, dets):
            batched[k] = (key, a, det)

    def measure(k, i, img, measured, retrying):
        """Measure target k in frame i; True when a row was written. A steadily tracked target
        that fails is not yet counted lost when ``retry_ok[0]`` is set on return."""
        retry_ok[0] = False
        to = tops[k]
        hist = hists[k]
        is_lost = lost[k] > 0
        guess_affine = affines[k]
        pred = None
        if use_neighbours and (retrying or is_lost or no_velocity(hist)):
            pred = neighbour_prediction(neighbours_of(k), hists, i, hist[-1][1:])
            if pred is None and retrying:
                pu, pv = predict_position(hist, i, coast, acceleration)
                return give_up(k, i, img, measured, pu, pv, to.min_quality, None,
                               motion_blur_px(hist, i, (pu, pv), shutter))
        if pred is None:
            pu, pv = predict_position(hist, i, coast, acceleration)
        else:
            pu, pv, a = pred
            guess_affine = rotate_affine(a, anchors[k][2])
        radius = to.lost_search_radius_px if is_lost else to.search_radius_px
        if not (-radius <= pu <= w - 1 + radius and -radius <= pv <= h - 1 + radius):
            fail(k, i, "left")           # predicted outside the image: not measured
            return False
        # Lost for longer than coast_frames: the appearance may have changed for good, so
        # only min_quality applies until the target is re-acquired.
        blur = motion_blur_px(hist, i, (pu, pv), shutter) if shutter > 0 else None
        # in a quality dip only the re-acquisition quality is accepted (a partly covered
        # target correlates well but its centre is biased)
        q_min = quality_floor(k, is_lost or dips[k] > 0, blur)
        model = models[k]
        if is_lost and spreads[k] > 0:
            # no contrast left at the prediction (give_up's "occluded"): no detection there
            spread = intensity_spread(img, (pu, pv), model.radius_px)
            if spread is not None and spread / spreads[k] < MIN_CONTRAST_RATIO:
                return give_up(k, i, img, measured, pu, pv, q_min, None, blur)
        near = None                    # a smeared fit at the prediction, already made (fast path)
        if blur is not None and fast_ok and math.hypot(*blur) >= MOTION_BLUR_FREEZE_RADII * size_px(k):
            # smeared: the fit keeps the affine it starts from, so it is refitted with the
            # unsmeared template first; the smeared fits from the old and the refitted affine
            # are compared and the better one's affine kept (BLUR_AFFINE_REFRESH_RADIUS_PX)
            # (the three fits without the model fit, which moves neither a quality nor an affine:
            # only the one kept is model-fitted, fitted again with it, the same fit)
            polish = detectors.MODEL_FIT
            with model_fit_enabled(False):
                ref = detect(img, (pu, pv), model, algorithm, BLUR_AFFINE_REFRESH_RADIUS_PX, guess_affine, None)
                if ref is not None and ref.affine is not None:
                    near = detect(img, (pu, pv), model, algorithm, BLUR_AFFINE_REFRESH_RADIUS_PX, guess_affine, blur)
                    fresh = detect(img, (pu, pv), model, algorithm, BLUR_AFFINE_REFRESH_RADIUS_PX, ref.affine, blur)
                    if fresh is not None and (near is None or fresh.quality > near.quality):
                        guess_affine, near = ref.affine, fresh
            if near is not None and polish:
                near = detect(img, (pu, pv), model, algorithm, BLUR_AFFINE_REFRESH_RADIUS_PX, guess_affine, blur)
        det = None
        fast = False
        wide = False                   # searched beyond a steady target's search radius
        if fast_ok and not is_lost and not retrying and last_err[k] < FAST_PATH_MAX_ERROR_PX:
            hit = batched.pop(k, None)
            if near is not None:
                det = near             # the smeared fit at the prediction (refreshed affine), made above
            elif hit is not None and hit[0] == (pu, pv, blur) and hit[1] is guess_affine:
                det = hit[2]           # measured with the frame's other steady targets, same input
            else:
                det = detect(img, (pu, pv), model, algorithm, FAST_SEARCH_RADIUS_PX, guess_affine, blur)
            fast = det is not None and det.quality >= q_min
            if not fast:
                det = None
        if det is None:
            det = detect(img, (pu, pv), model, algorithm, radius, guess_affine, blur)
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
                    det = detect(img, (pu, pv), model, algorithm, radius, guess_affine, blur)
                    wide = True
        ok = (det is not None and det.quality >= q_min
              and 0.0 <= det.u <= w - 1 and 0.0 <= det.v <= h - 1)
        if ok and not fast:
            # Not on the fast path (a larger search): it may have latched onto another target
            # or onto the background; check it against the targets measured in this frame.
            sep = MIN_SEPARATION_RADII * size_px(k)
            ok = all(math.hypot(det.u - mu, det.v - mv) >= sep for mu, mv in measured)
            if ok and is_lost:
                ok = math.hypot(det.u - pu, det.v - pv) <= radius
            if ok and use_neighbours and (wide or is_lost or retrying or no_velocity(hist)):
                ok = passes_neighbour_gate(neighbours_of(k), hists, i, hist[-1][1:], (det.u, det.v))
            if ok and is_lost and lost[k] > coast and owner_count.get(owners[k], 0) > 1:
                ok = reacquisition_checked(neighbours_of(k), hists, i, det.quality,
                                           geometry is not None and owners[k] in geometry.owners)
        if not ok:
            if use_neighbours and not is_lost and not retrying and not no_velocity(hist):
                retry_ok[0] = True   # retried after the other steadily tracked targets
                return False
            rejected = det is not None and det.quality >= q_min
            return give_up(k, i, img, measured, pu, pv, q_min, None if rejected else det, blur, rejected)
        accept(k, i, det, pu, pv, measured, img)
        return True

    frames = range(start, n_frames)
    it = prefetch_track_frames(reader, frames)
    if progress is not None:
        it = progress(it, total=len(frames), desc=f"track {camera_id}".strip())
    frame_img = [None]                 # the frame being measured (scale ladder switches)
    for i, img in it:
        frame_img[0] = img
        measured = []                  # (u, v) of targets measured in this frame
        for s in by_start.get(i, ()):
            add_target(s, i, img, measured)
        todo = [k for k in active if hists[k][-1][0] < i]
        # Tracked targets with a velocity first; those of them whose measurement fails are
        # retried at once, predicted from the neighbours measured so far; then the targets
        # without a velocity (just seeded or re-acquired), then lost ones: the latter are
        # predicted from already measured neighbours, and checked against them.
        todo.sort(key=lambda k: 2 * (lost[k] > 0) + no_velocity(hists[k]))
        retry = []
        rescued = False
        if fast_ok:
            fast_batch(i, img, todo)
        for n, k in enumerate(todo):
            if not rescued and (lost[k] > 0 or no_velocity(hists[k])):     # end of the steady ones
                rescued = True
                rescue_groups(retry + todo[n:], i, img, measured)
                for r in retry:
                    if hists[r][-1][0] < i:
                        measure(r, i, img, measured, True)
                retry = []
            if hists[k][-1][0] == i:
                continue                   # measured by the group search
            if not measure(k, i, img, measured, False) and retry_ok[0]:
                retry.append(k)
        if not rescued:
            rescue_groups(retry, i, img, measured)
        for r in retry:
            if hists[r][-1][0] < i:
                measure(r, i, img, measured, True)
        if geometry is not None:
            acquire(i, img, measured)
    for k in active:
        close_gap(k, n_frames - 1)
    return _tracks(rows_f, rows_t, rows_u, rows_v, rows_q, camera_id)


def reacquisition_checked(anchor, hists, frame, quality, has_pose):
    """Whether a lost target's measurement has the evidence to take it back after ``coast_frames``.

    A target lost for longer than ``coast_frames`` has no reference quality left (only
    ``min_quality`` applies). Where fewer than ``NEIGHBOUR_GATE_MIN`` targets of its owner are
    measured to check it (:func:`mdh_core.track.predict.neighbour_gate_judges`), its prediction
    is one neighbour's shift (blind to the body's rotation) or its own coasting: on the Blender
    far_side scene cam_rear H02 (hidden) was so taken back 29 frames on, 50 px from its last
    position, at quality 0.61, and moved the solved head 57 mm. Such a target is taken back only
    by the acquisition from its owner's pose (:mod:`mdh_core.track.acquire`) where the camera
    has one; without one (no geometry) it needs the quality of a first acquisition that no
    pose confirms, :data:`mdh_core.track.acquire.ACQUIRE_MIN_QUALITY`.

    Parameters
    ----------
    anchor : tuple
        The target's neighbour anchor (:func:`mdh_core.track.predict.neighbour_anchor`).
    hists : list of list of (int, float, float)
        Every target's last measurements ``(frame, u_px, v_px)``.
    frame : int
        The current frame.
    quality : float
        The measurement's quality.
    has_pose : bool
        The camera has the owner's target coordinates (acquisition from the geometry).

    Returns
    -------
    bool
    """
    if neighbour_gate_judges(anchor, hists, frame):
        return True                    # the neighbour gate has checked it
    return not has_pose and quality >= acq.ACQUIRE_MIN_QUALITY


def loss_reason(kind, value=None, limit=None, n_frames=1, lost_after=None, declared=True):
    """The reason of a range of frames without rows, in words.

    Parameters
    ----------
    kind : {"left", "occluded", "rejected", "quality", "not found"}
        Predicted outside the image or so near its border that the window leaves it; the
        intensity spread around the prediction fell below ``limit`` times the seed frame's; a
        match of the quality was rejected (off the neighbours' prediction, on another target
        measured in the frame, or beyond the search radius);
        the best match's quality stayed below ``limit``; no match within ``limit`` px.
    value : float, optional
        The lowest contrast ratio (occluded) or best quality seen in the range.
    limit : float, optional
        The threshold it failed.
    n_frames : int
        Frames in the range.
    lost_after : int, optional
        ``quality_lost_frames``: a quality range then says whether the target was declared
        lost (``declared``) or the range was a dip shorter than that.
    declared : bool
        The target was declared lost in the range.

    Returns
    -------
    str
        E.g. ``"left the image"``, ``"occluded (contrast 0.03 < 0.25)"``,
        ``"quality 0.41 < 0.60 for 3 frames"``, ``"quality 0.41 < 0.60 for 4 frames (lost
        after 3)"``, ``"quality 0.67 < 0.96 for 1 frame (a dip, not lost: lost after 3)"``.
    """
    if kind == "left":
        return "left the image"
    if kind == "occluded":
        return f"occluded (contrast {value:.2f} < {limit:.2f})"
    if kind == "rejected":
        return (f"a match off its neighbours' prediction or on another target for {n_frames} "
                f"frame{'s' if n_frames != 1 else ''}")
    if kind == "quality":
        text = f"quality {value:.2f} < {limit:.2f} for {n_frames} frame{'s' if n_frames != 1 else ''}"
        if lost_after is None:
            return text
        return text + (f" (lost after {lost_after})" if declared else f" (a dip, not lost: lost after {lost_after})")
    return f"not found within {limit:.0f} px for {n_frames} frame{'s' if n_frames != 1 else ''}"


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
    with model_fit_enabled(opts.model_fit):
        seeded = seed_targets(reader, seeds, algorithm, opts, where, owners)
    return track_seeded(reader, seeded, algorithm, opts, camera_id, progress)


track_seeded.__doc__ = _track_seeded.__doc__


def concat_tracks(parts):
    """Concatenate :class:`Tracks` (no reordering; the writer sorts)."""
    parts = [p for p in parts if len(p)]
    if not parts:
        return _tracks([], [], [], [], [], "")
    return Tracks(np.concatenate([p.frame for p in parts]), np.concatenate([p.camera for p in parts]),
                  np.concatenate([p.target for p in parts]), np.concatenate([p.uv_px for p in parts]),
                  np.concatenate([p.quality for p in parts]))
