"""Sweeps of ``mdh batch synth``: the sweep file, its expansion into points, their metrics.

A sweep is a base scenario plus lists of values (format: ``docs/batch.md``); every point is
one combination, named from its swept values. Points that differ only in the analysis options
(:data:`ANALYSIS_KEYS`) share one rendered scenario.
"""

from __future__ import annotations

import itertools
import json
import math
import re
from pathlib import Path

from mdh_core.batch.hashing import read_toml, sha256_json
from mdh_core.errors import MdhInputError

__all__ = ["load_sweep", "sweep_metrics", "SWEEP_METRIC_COLUMNS", "ANALYSIS_KEYS", "RENDERERS"]

#: Longest point/scenario folder name built from the swept values before a hash is used.
MAX_NAME_CHARS = 80
#: Sweep keys that are options of the analysis, not of the scenario renderer.
ANALYSIS_KEYS = ("algorithm", "smooth", "camera_model")
RENDERERS = ("numpy", "blender")
#: ``sweep.csv`` metric columns (:func:`sweep_metrics`), after the swept keys.
SWEEP_METRIC_COLUMNS = (
    "min_distance_mm", "min_distance_error_mm", "min_time_error_ms", "pose_surface_p95_mm",
    "pose_origin_rms_mm", "pose_rotation_rms_deg", "frames_solved", "frames_truth",
    "tracking_rms_px", "tracking_coverage",
)


def _safe_name(text):
    return re.sub(r"[^A-Za-z0-9._=+-]+", "_", text).strip("_") or "_"


def _spec_fields():
    from dataclasses import fields

    from synthetic.fastcase import SynthSpec
    return {f.name for f in fields(SynthSpec)}


def _value_name(v):
    if isinstance(v, (list, tuple)):
        return "x".join(_value_name(x) for x in v)
    if isinstance(v, float):
        return f"{v:g}"
    return str(v)


def _point_name(values):
    if not values:
        return "base"
    name = _safe_name("__".join(f"{k}-{_value_name(v)}" for k, v in values.items()))
    if len(name) > MAX_NAME_CHARS:
        name = "p-" + sha256_json(values)[:16]
    return name


def _set_dotted(tree, key, value):
    parts = key.split(".")
    node = tree
    for p in parts[:-1]:
        node = node.setdefault(p, {})
        if not isinstance(node, dict):
            raise MdhInputError(f"sweep key {key!r}: {p!r} is not a table of the base scenario")
    node[parts[-1]] = value


def load_sweep(path):
    """Read and expand a sweep file (format: ``docs/batch.md``).

    Returns
    -------
    dict
        ``path``, ``renderer``, ``keys`` (swept keys in file order), ``run`` (analysis options),
        ``points``: list of dicts ``name``, ``scenario`` (render folder name), ``params``
        (scenario parameters: SynthSpec keyword arguments, or the nested Blender scenario),
        ``analysis`` (``algorithm``, ``smooth``, ``camera_model``), ``values`` (this point's swept values).

    Raises
    ------
    MdhInputError
        Bad TOML, unknown keys, a sweep value that is not a non-empty list, zip lists of
        different lengths. (A value that SynthSpec rejects fails only its own points.)
    """
    path = Path(path)
    raw = read_toml(path, "sweep file")
    unknown = set(raw) - {"renderer", "combine", "base", "sweep", "run", "name"}
    if unknown:
        raise MdhInputError(f"{path}: unknown top-level key(s) {', '.join(sorted(unknown))}; "
                            f"use renderer, combine, [base], [sweep], [run]")
    renderer = raw.get("renderer", "numpy")
    if renderer not in RENDERERS:
        raise MdhInputError(f"{path}: renderer = {renderer!r}; use one of {', '.join(RENDERERS)}")
    combine = raw.get("combine", "grid")
    if combine not in ("grid", "zip"):
        raise MdhInputError(f"{path}: combine = {combine!r}; use \"grid\" (every combination) or \"zip\"")
    base = raw.get("base", {})
    sweep = raw.get("sweep", {})
    run = raw.get("run", {})
    for tname, t in (("base", base), ("sweep", sweep), ("run", run)):
        if not isinstance(t, dict):
            raise MdhInputError(f"{path}: [{tname}] must be a table")
    bad_run = set(run) - {"pictures", "cfc"}
    if bad_run:
        raise MdhInputError(f"{path}: [run] unknown key(s) {', '.join(sorted(bad_run))}; use pictures, cfc")
    for k, v in sweep.items():
        if not isinstance(v, list) or not v:
            raise MdhInputError(f"{path}: [sweep] {k} must be a non-empty list of values")
    if renderer == "numpy":
        known = _spec_fields() | set(ANALYSIS_KEYS)
        for tname, t in (("base", base), ("sweep", sweep)):
            bad = sorted(set(t) - known)
            if bad:
                raise MdhInputError(f"{path}: [{tname}] unknown key(s) {', '.join(bad)}; use SynthSpec fields "
                                    f"({', '.join(sorted(_spec_fields()))}) or {', '.join(ANALYSIS_KEYS)}")
    if combine == "zip" and len({len(v) for v in sweep.values()}) > 1:
        raise MdhInputError(f"{path}: combine = \"zip\" needs [sweep] lists of equal length "
                            f"(got {', '.join(f'{k}: {len(v)}' for k, v in sweep.items())})")
    keys = list(sweep)
    combos = (itertools.product(*sweep.values()) if combine == "grid" else zip(*sweep.values())) if keys else [()]
    analysis_base = {"algorithm": base.get("algorithm"), "smooth": bool(base.get("smooth", False)),
                     "camera_model": base.get("camera_model")}
    from mdh_core.io.case import CAMERA_MODELS
    for cm in [analysis_base["camera_model"]] + list(sweep.get("camera_model", [])):
        if cm is not None and cm not in CAMERA_MODELS:
            raise MdhInputError(f"{path}: camera_model = {cm!r}; use one of {', '.join(CAMERA_MODELS)}")
    points = []
    for combo in combos:
        values = dict(zip(keys, combo))
        analysis = dict(analysis_base, **{k: v for k, v in values.items() if k in ANALYSIS_KEYS})
        scen_values = {k: v for k, v in values.items() if k not in ANALYSIS_KEYS}
        if renderer == "numpy":
            params = {k: v for k, v in base.items() if k not in ANALYSIS_KEYS}
            params.setdefault("video", True)
            params.update(scen_values)
            params = {k: tuple(v) if isinstance(v, list) else v for k, v in params.items()}
        else:
            params = json.loads(json.dumps({k: v for k, v in base.items() if k not in ANALYSIS_KEYS}))
            for k, v in scen_values.items():
                _set_dotted(params, k, v)
        points.append({"name": _point_name(values), "scenario": _point_name(scen_values), "params": params,
                       "analysis": analysis, "values": values})
    names = [p["name"] for p in points]
    if len(set(names)) != len(names):
        raise MdhInputError(f"{path}: the sweep has repeated points (same values twice in a list?)")
    return {"path": path, "renderer": renderer, "keys": keys, "run": run, "points": points}


def sweep_metrics(report):
    """The key errors of a validation report (one sweep.csv row; the first body and object).

    Returns
    -------
    dict
        ``pose_surface_p95_mm``, ``pose_origin_rms_mm``, ``pose_rotation_rms_deg``,
        ``frames_solved``, ``frames_truth``, ``min_distance_mm`` (estimated),
        ``min_distance_error_mm``, ``min_time_error_ms``, ``tracking_rms_px`` and
        ``tracking_coverage`` (pooled over every camera and target group).
    """
    m = {}
    poses = {b: v for b, v in report.get("poses", {}).items() if not v.get("missing")}
    if poses:
        v = poses[sorted(poses)[0]]
        m.update(pose_surface_p95_mm=v.get("surface_mm", {}).get("p95"),
                 pose_origin_rms_mm=v["translation_mm"].get("rms"),
                 pose_rotation_rms_deg=v["rotation_deg"].get("rms"),
                 frames_solved=v["frames_solved"], frames_truth=v["frames_truth"])
    dists = {k: v for k, v in report.get("distances", {}).items() if not v.get("missing")}
    if dists:
        v = dists[sorted(dists)[0]]
        m.update(min_distance_mm=v["min_est_mm"], min_distance_error_mm=v["min_error_mm"],
                 min_time_error_ms=v["min_time_error_ms"])
    groups = [v for k, v in report.get("tracking", {}).items() if isinstance(v, dict) and v.get("n")]
    if groups:
        n = sum(g["n"] for g in groups)
        m["tracking_rms_px"] = math.sqrt(sum(g["n"] * g["rms"] ** 2 for g in groups) / n)
        truth_rows = sum(g["n"] / g["coverage"] for g in groups if g["coverage"] > 0)
        m["tracking_coverage"] = n / truth_rows if truth_rows else None
    return m
