"""Tracking options: the case's ``[tracking]`` table, per-target overrides, checked.

The reference table for users is ``docs/case-reference.md``.

Options (case file ``[tracking]`` table, all optional)
-----------------------------------------------------
``target_kind``           ``"quadrant"`` or ``"dot"``; default: measured per target from its seed
                          frame (the better NCC of both kinds, :mod:`mdh_core.track.shape`).
``target_radius_px``      Apparent target radius, px; default: measured per target from its
                          seed frame (quadrants 2.5-48 px, dots 2-150 px).
``polarity``              ``"dark"`` (black pattern on a light ground) or ``"bright"``; default:
                          a dot's measured per target from its seed frame, a quadrant's dark.
                          A kind, radius or polarity given always wins over the measured one.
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
``quality_lost_frames``   A target whose quality stays below ``min_quality`` / ``quality_drop``
                          for this many consecutive frames is declared lost (default 3); before
                          that a bad frame only has no row: the target keeps its reference
                          quality and its tracked state (it is accepted again only with the
                          re-acquisition quality, as a partly covered target's centre is biased).
``prediction``            ``"velocity"`` (default) or ``"acceleration"``.
``shutter_fraction``      Exposure time as a fraction of the frame interval, in [0, 1] (default 0:
                          no motion-blur model). With a shutter, correlation and
                          correlation_advanced match every target against its template smeared
                          by its own motion during the exposure (its image velocity from its
                          track, or from its neighbours, times ``shutter_fraction``); the centre
                          is the position at mid-exposure, the frame time for a shutter centred
                          on the frame. ``"auto"``: estimated from the first fast targets.
``workers``               Processes for large jobs (default ``min(2, cpu count)``; never more than
                          the usable cores, capped by ``MDH_MAX_WORKERS``).
``scale_tracking``        ``"auto"`` (default): a rendered model's radius follows the target's
                          apparent size once that has changed by more than 25 % (a target
                          approaching or leaving the camera; :mod:`mdh_core.track.scale`);
                          ``true``: it follows every 2.5 % step of a fixed ladder of radii, from
                          the seed on; ``false``: the seed's model radius is kept for the whole
                          track. A given or measured radius is the starting value.
``model_fit``             ``true`` (default): ``correlation_advanced`` finishes every fit of a rendered
                          model (not of a smeared target) with a least-squares fit of the model over
                          the image's own pixels (:mod:`mdh_core.track.model_fit`): no interpolation
                          bias, and a centre that does not depend on the model radius (10x less on
                          isolated targets). ``false``: the inverse-compositional fit alone, about
                          twice as fast to track.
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
from dataclasses import dataclass, fields, replace

from mdh_core.errors import MdhInputError, did_you_mean, unknown_names

#: Target patterns the tracker knows (rendered by :mod:`mdh_core.track.targets`); defined here so that
#: the case loader (and the Blender add-on, which vendors it) can check options without OpenCV.
KINDS = ("quadrant", "dot")

TEMPLATES = ("rendered", "image")
PREDICTIONS = ("velocity", "acceleration")
SEED_FAILURES = ("skip", "error")
POLARITIES = ("dark", "bright")


@dataclass(frozen=True)
class TargetOptions:
    """Tracking options of one target (case ``[tracking]`` keys, see the module docstring)."""

    target_kind: str | None = None
    target_radius_px: float | None = None
    polarity: str | None = None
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
    quality_lost_frames : int
        Consecutive frames of too low quality after which a target is declared lost.
    prediction : {"velocity", "acceleration"}
    workers : int
    on_seed_failure : {"skip", "error"}
    shutter_fraction : float or "auto"
        Exposure / frame interval, 0 = no motion-blur model; ``"auto"``: estimated from the
        images (:class:`mdh_core.track.loop.ShutterEstimate`).
    scale_tracking : bool or "auto"
        The model radius follows the target's apparent size (:mod:`mdh_core.track.scale`): ``True``
        every ladder step, ``"auto"`` changes beyond ``scale.AUTO_SWITCH_RATIO``, ``False`` never.
    model_fit : bool
        correlation_advanced's forward model fit (``detectors.MODEL_FIT``) on or off.
    """

    default: TargetOptions = TargetOptions()
    per_target: dict | None = None
    coast_frames: int = 25
    prediction: str = "velocity"
    workers: int = 1
    on_seed_failure: str = "skip"
    shutter_fraction: float | str = 0.0
    quality_lost_frames: int = 3
    scale_tracking: bool | str = "auto"
    model_fit: bool = True

    def for_target(self, target_id: str) -> TargetOptions:
        """The options of target ``target_id``: its overrides, else the defaults."""
        return (self.per_target or {}).get(target_id, self.default)


_TARGET_KEYS = {f.name for f in fields(TargetOptions)}
_JOB_KEYS = {"coast_frames", "quality_lost_frames", "prediction", "workers", "on_seed_failure", "shutter_fraction",
             "scale_tracking", "model_fit"}
#: Keys of ``[tracking.targets.<id>]`` and of ``[tracking]`` besides ``algorithm`` and ``seeds``
#: (read by ``load_case``); ``docs/case-reference.md`` documents them, its test checks that.
PER_TARGET_KEYS = frozenset(_TARGET_KEYS)
OPTION_KEYS = frozenset(_TARGET_KEYS | _JOB_KEYS | {"targets"})


def _check_target_option(key, value, where):
    def bad(expect):
        return MdhInputError(f"{where}: {key} = {value!r}; {expect}")

    if key in ("target_kind", "polarity", "target_radius_px", "quality_drop") and value is None:
        return None                       # measured from the seed frame / automatic
    if key in ("target_kind", "polarity", "template"):
        allowed = {"target_kind": KINDS, "polarity": POLARITIES, "template": TEMPLATES}[key]
        if value not in allowed:
            raise bad(f"use one of {', '.join(allowed)}{did_you_mean(value, allowed)}")
        return value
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
        known = sorted(_TARGET_KEYS | _JOB_KEYS | {"targets"})
        raise MdhInputError(f"{where}: unknown option(s) {unknown_names(unknown, known)}; known: {', '.join(known)}")
    default = TargetOptions(**{k: _check_target_option(k, v, where) for k, v in raw.items() if k in _TARGET_KEYS})
    per_target = {}
    for tid, spec in per_raw.items():
        w = f"{where.rstrip(']')}.targets.{tid}]" if where.endswith("]") else f"{where} targets.{tid}"
        if not isinstance(spec, dict):
            raise MdhInputError(f"{w}: must be a table")
        bad = sorted(set(spec) - _TARGET_KEYS)
        if bad:
            raise MdhInputError(f"{w}: unknown option(s) {unknown_names(bad, _TARGET_KEYS)}; "
                                f"known: {', '.join(sorted(_TARGET_KEYS))}")
        per_target[str(tid)] = replace(default, **{k: _check_target_option(k, v, w) for k, v in spec.items()})
    coast = raw.get("coast_frames", 25)
    if not isinstance(coast, int) or isinstance(coast, bool) or coast < 0:
        raise MdhInputError(f"{where}: coast_frames = {coast!r}; an integer >= 0 is needed")
    q_lost = raw.get("quality_lost_frames", 3)
    if not isinstance(q_lost, int) or isinstance(q_lost, bool) or q_lost < 1:
        raise MdhInputError(f"{where}: quality_lost_frames = {q_lost!r}; an integer >= 1 is needed")
    prediction = raw.get("prediction", "velocity")
    if prediction not in PREDICTIONS:
        raise MdhInputError(f"{where}: prediction = {prediction!r}; use one of {', '.join(PREDICTIONS)}"
                            f"{did_you_mean(prediction, PREDICTIONS)}")
    workers = raw.get("workers", min(2, os.cpu_count() or 1))
    if not isinstance(workers, int) or isinstance(workers, bool) or workers < 1:
        raise MdhInputError(f"{where}: workers = {workers!r}; an integer >= 1 is needed")
    on_fail = raw.get("on_seed_failure", "skip")
    if on_fail not in SEED_FAILURES:
        raise MdhInputError(f"{where}: on_seed_failure = {on_fail!r}; use one of {', '.join(SEED_FAILURES)}"
                            f"{did_you_mean(on_fail, SEED_FAILURES)}")
    shutter = raw.get("shutter_fraction", 0.0)
    if shutter != "auto" and (not isinstance(shutter, (int, float)) or isinstance(shutter, bool)
                              or not math.isfinite(shutter) or not 0.0 <= shutter <= 1.0):
        raise MdhInputError(f"{where}: shutter_fraction = {shutter!r}; a number in [0, 1] is needed "
                            f"(exposure time / frame interval, 0 = no motion-blur model) or \"auto\"")
    scale = raw.get("scale_tracking", "auto")
    if not (isinstance(scale, bool) or scale == "auto"):
        raise MdhInputError(f"{where}: scale_tracking = {scale!r}; \"auto\", true or false is needed")
    model_fit = raw.get("model_fit", True)
    if not isinstance(model_fit, bool):
        raise MdhInputError(f"{where}: model_fit = {model_fit!r}; true or false is needed")
    return TrackOptions(default, per_target, coast, prediction, workers, on_fail,
                        shutter if shutter == "auto" else float(shutter), q_lost, scale, model_fit)
