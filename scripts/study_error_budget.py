"""Error budget of the minimum distance on a rendered case with truth (issue 20).

Decomposes the minimum-distance error of ``mdh run`` into its sources by re-solving the case's
poses from mixtures of exact and measured 2-D tracks (the solver is fast; the distance engine is
not, so the distance error of a pose is taken to first order, see below):

* ``engine``: the distance engine (``mdh distance``, exact mode) with the TRUE poses, at the
  frames around each object's true minimum: what the meshes and the engine alone contribute;
* ``solver, exact 2-D``: the solver fed the exact projections (``truth/tracks.csv``) of the rows
  the tracker measured: the geometry floor (conditioning, integrity checks, outlier rejection);
* ``+ tracking bias``: exact projections plus each (camera, target)'s mean tracking residual
  over the frames (a bias the blur, flicker, vignetting or the airbag's edge give a target);
* ``+ tracking noise``: exact projections plus the measured residual minus that mean (the random part);
* ``car targets measured`` / ``head targets measured``: one kind of target measured, the other
  exact: how much comes through the camera orientations (car targets) and the head targets;
* ``measured``: all as tracked, including the rows the truth has not (targets the airbag
  partly hides): what ``mdh run`` solves;
* ``white noise``: exact projections plus white Gaussian noise of the measured tracking RMS
  (per camera and owner), mean and spread of the minimum-distance error over several draws:
  what an unbiased tracker of that precision gets; the minimum of a noisy series is biased low
  where the true curve is flat at its minimum (a head at rest, a slow approach);
* each also with ``--smooth``.

The distance error of a pose is its first-order change: with the true closest points ``p`` (on
the head, ``car``) and ``q`` (on the object) of each frame (``truth/distances.csv``), the head
point moves to ``T_est T_true^-1 p`` and the distance changes by ``-(dp . n)``, ``n = (q - p) /
|q - p|`` (the closest point's own shift is second order). The minimum-distance error is
``min_f (d_true + e_f) - min_f d_true``. The "measured" row is checked against the engine's
result of the full run (``--results``, its ``validation.json``) where given.

The head model (targets and mesh) of the synthetic cases is the truth's own (``targets/head.csv``
equals ``truth/targets_head.csv``; the mesh is the rendered one), so its share is reported as the
largest target-coordinate difference (0 here) rather than re-solved.

Usage::

    python scripts/study_error_budget.py CASE_DIR RESULTS_DIR [--markdown]

``RESULTS_DIR`` holds the ``tracks.csv`` of ``mdh run`` (and optionally ``validation.json``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without install

from mdh_core.geometry.transforms import apply_transform, invert_transform  # noqa: E402
from mdh_core.io.case import load_case  # noqa: E402
from mdh_core.io.tables import PoseTrack, Tracks, read_distances, read_points, read_poses, read_tracks  # noqa: E402
from mdh_core.solve.solver import solve_case  # noqa: E402

#: Frames either side of each object's true minimum at which the engine is run with true poses.
ENGINE_WINDOW_FRAMES = 2


def _key(tr):
    return list(zip(tr.frame.tolist(), tr.camera.tolist(), tr.target.tolist()))


def matched_tracks(truth, meas):
    """Measured rows that have a truth row, and the truth uv of each (same order)."""
    idx = {k: i for i, k in enumerate(_key(truth))}
    hit = np.array([idx.get(k, -1) for k in _key(meas)])
    m = hit >= 0
    return meas.select(m), truth.uv_px[hit[m]]


def per_target_bias(meas, uv_true):
    """Mean residual ``uv_meas - uv_true`` of each (camera, target), broadcast to the rows (N, 2)."""
    res = meas.uv_px - uv_true
    keys = np.array([f"{c}/{t}" for c, t in zip(meas.camera, meas.target)])
    bias = np.zeros_like(res)
    table = {}
    for k in np.unique(keys):
        m = keys == k
        bias[m] = res[m].mean(axis=0)
        table[k] = (res[m].mean(axis=0), int(m.sum()))
    return bias, table


def with_uv(tr, uv):
    return Tracks(tr.frame, tr.camera, tr.target, np.asarray(uv, dtype=float), tr.quality, tr.source)


def proxy_distance_errors(T_est_by_frame, truth_dist, body):
    """First-order distance error per (object, frame) of the estimated head poses.

    Returns dict object -> (frames, d_true, err) over the frames that have both.
    """
    out = {}
    T_true = truth_dist["T_true"]
    for obj in truth_dist["objects"]:
        m = (truth_dist["rows"].body == body) & (truth_dist["rows"].object == obj)
        fr = truth_dist["rows"].frame[m]
        d = truth_dist["rows"].distance_mm[m]
        p = truth_dist["rows"].body_xyz_mm[m]
        q = truth_dist["rows"].object_xyz_mm[m]
        n = (q - p) / np.maximum(np.linalg.norm(q - p, axis=1, keepdims=True), 1e-12)
        keep, err = [], []
        for i, f in enumerate(fr):
            if f not in T_est_by_frame or f not in T_true:
                continue
            p_b = apply_transform(invert_transform(T_true[f]), p[i:i + 1])
            dp = apply_transform(T_est_by_frame[f], p_b)[0] - p[i]
            keep.append(i)
            err.append(-float(dp @ n[i]))
        keep = np.array(keep, dtype=int)
        out[obj] = (fr[keep], d[keep], np.array(err))
    return out


def min_error(fr, d_true, err, d_true_all):
    if len(fr) == 0:
        return np.nan
    return float(np.min(d_true + err) - np.min(d_true_all))


def solve_rows(case, tracks, smooth, check_integrity=False):
    """Head poses (dict frame -> T_car_from_body) solved from ``tracks``, rejected frames left out.

    The integrity checks are off by default: their pooled residual sigma is ~0 when one kind of
    target is exact, which would reject every frame of a mixed variant.
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sol = solve_case(case, tracks, smooth=smooth, check_integrity=check_integrity)
    body = sol.bodies[0]
    ok = np.array([s != "rejected" for s in body.extra.get("status", ["ok"] * len(body))])
    return {int(f): T for f, T, k in zip(body.frame, body.T_car_from_body, ok) if k}, sol


def engine_with_true_poses(case_dir, truth_dist, body):
    """Engine distance error with the true poses, at the frames around each true minimum."""
    from mdh_core.distance.stage import distance_case
    case = load_case(case_dir / "case.toml", need_meshes=True)
    poses = read_poses(case_dir / "truth" / "poses.csv")[body]
    rows = truth_dist["rows"]
    frames = set()
    for obj in truth_dist["objects"]:
        m = (rows.body == body) & (rows.object == obj)
        f0 = int(rows.frame[m][np.argmin(rows.distance_mm[m])])
        frames.update(range(f0 - ENGINE_WINDOW_FRAMES, f0 + ENGINE_WINDOW_FRAMES + 1))
    sel = np.isin(poses.frame, sorted(frames))
    sub = PoseTrack(poses.name, poses.frame[sel], poses.T_car_from_body[sel], poses.time_ms[sel], {})
    case = dataclasses.replace(case, objects={k: v for k, v in case.objects.items() if k in truth_dist["objects"]})
    got = distance_case(case, {body: sub})
    out = {}
    for obj in truth_dist["objects"]:
        mt = (rows.body == body) & (rows.object == obj)
        td = dict(zip(rows.frame[mt].tolist(), rows.distance_mm[mt]))
        mg = got.object == obj
        e = got.distance_mm[mg] - np.array([td[int(f)] for f in got.frame[mg]])
        out[obj] = float(np.max(np.abs(e)))
    return out


def budget(case_dir, results_dir, with_engine=True, n_draws=10, seed=20):
    case_dir, results_dir = Path(case_dir), Path(results_dir)
    case = load_case(case_dir / "case.toml")
    body = next(iter(case.bodies))
    cams, tids = list(case.cameras), case.all_target_ids()
    truth = read_tracks(case_dir / "truth" / "tracks.csv", cameras=cams, targets=tids)
    meas_all = read_tracks(results_dir / "tracks.csv", cameras=cams, targets=tids)
    meas, uv_true = matched_tracks(truth, meas_all)
    rows = read_distances(case_dir / "truth" / "distances.csv")
    tp = read_poses(case_dir / "truth" / "poses.csv")[body]
    truth_dist = {"rows": rows, "objects": [o for o in dict.fromkeys(rows.object.tolist())],
                  "T_true": {int(f): T for f, T in zip(tp.frame, tp.T_car_from_body)}}
    d_all = {o: rows.distance_mm[(rows.body == body) & (rows.object == o)] for o in truth_dist["objects"]}

    bias, bias_table = per_target_bias(meas, uv_true)
    is_car = np.array([t in set(case.car_targets.ids) for t in meas.target])
    rng = np.random.default_rng(seed)
    owner_key = np.array([f"{c}/{'car' if k else 'head'}" for c, k in zip(meas.camera, is_car)])
    rms = {k: float(np.sqrt(np.mean(np.sum((meas.uv_px[owner_key == k] - uv_true[owner_key == k]) ** 2, axis=1))))
           for k in np.unique(owner_key)}
    sigma_row = np.array([rms[k] for k in owner_key]) / np.sqrt(2.0)        # per axis, px
    variants = {
        "solver, exact 2-D": uv_true,
        "+ tracking bias": uv_true + bias,
        "+ tracking noise (bias removed)": meas.uv_px - bias,
        "car targets measured": np.where(is_car[:, None], meas.uv_px, uv_true),
        "head targets measured": np.where(is_car[:, None], uv_true, meas.uv_px),
        "measured (all rows: the run)": None,
    }
    table = {}
    for name, uv in variants.items():
        for smooth in (False, True):
            T_est, _ = solve_rows(case, meas_all if uv is None else with_uv(meas, uv), smooth)
            pe = proxy_distance_errors(T_est, truth_dist, body)
            origin = [np.linalg.norm(T_est[f][:3, 3] - truth_dist["T_true"][f][:3, 3]) for f in T_est
                      if f in truth_dist["T_true"]]
            table[(name, smooth)] = {
                "min": {o: min_error(*pe[o], d_all[o]) for o in pe},
                "worst": max((float(np.max(np.abs(pe[o][2]))) for o in pe if len(pe[o][2])), default=np.nan),
                "origin_rms": float(np.sqrt(np.mean(np.square(origin)))),
                "origin_mean": np.mean([T_est[f][:3, 3] - truth_dist["T_true"][f][:3, 3] for f in T_est
                                        if f in truth_dist["T_true"]], axis=0),
                "frames": len(T_est),
            }
    # white Gaussian tracking noise of the measured RMS (per camera and owner), n_draws draws: the
    # minimum of a noisy series is biased low where the true curve is flat at its minimum
    for smooth in (False, True):
        draws = []
        for _ in range(n_draws):
            uv = uv_true + rng.normal(size=uv_true.shape) * sigma_row[:, None]
            T_est, _ = solve_rows(case, with_uv(meas, uv), smooth)
            pe = proxy_distance_errors(T_est, truth_dist, body)
            draws.append({o: min_error(*pe[o], d_all[o]) for o in pe})
        table[(f"white noise of the measured RMS, mean of {n_draws} draws", smooth)] = {
            "min": {o: float(np.mean([d[o] for d in draws])) for o in draws[0]},
            "spread": {o: float(np.std([d[o] for d in draws])) for o in draws[0]},
            "worst": np.nan, "origin_rms": np.nan, "origin_mean": np.full(3, np.nan), "frames": 0}
    engine = engine_with_true_poses(case_dir, truth_dist, body) if with_engine else None
    model = {}
    for kind, a, b in (("head", "targets/head.csv", "truth/targets_head.csv"),
                       ("car", "targets/car.csv", "truth/targets_car.csv")):
        pa, pb = read_points(case_dir / a), read_points(case_dir / b)
        ib = {t: i for i, t in enumerate(pb.ids)}
        model[kind] = float(max(np.linalg.norm(p - pb.xyz_mm[ib[t]]) for t, p in zip(pa.ids, pa.xyz_mm)))
    check = None
    vj = results_dir / "validation.json"
    if vj.is_file():
        v = json.loads(vj.read_text())["distances"]
        check = {o: v[f"{body}/{o}"]["min_error_mm"] for o in truth_dist["objects"] if f"{body}/{o}" in v}
    return {"objects": truth_dist["objects"], "table": table, "engine": engine, "model": model,
            "check": check, "bias": bias_table, "rms": rms}


def format_markdown(name, b):
    objs = b["objects"]
    short = [o.replace("steering_wheel", "wheel").replace("dash_panel", "dash") for o in objs]
    lines = [f"| `{name}` source | " + " | ".join(short) + " | worst per frame | origin RMS | origin mean (x, y, z) |",
             "| --- " * (len(objs) + 4) + "|"]
    if b["engine"] is not None:
        lines.append("| engine, true poses (max abs, frames at the minimum) | "
                     + " | ".join(f"{b['engine'][o]:.3f}" for o in objs) + " | | 0 | |")
    for (vname, smooth), r in b["table"].items():
        sp = r.get("spread")
        row = (f"| {vname}{' + smooth' if smooth else ''} | "
               + " | ".join(f"{r['min'][o]:+.3f}" + (f" +- {sp[o]:.3f}" if sp else "") for o in objs)
               + f" | {r['worst']:.2f} | {r['origin_rms']:.3f} | "
               + (", ".join(f"{x:+.2f}" for x in r["origin_mean"]) if np.all(np.isfinite(r["origin_mean"])) else "")
               + " |")
        lines.append(row.replace("+nan", "").replace("nan", ""))
    if b["check"]:
        lines.append("| engine on the run's own poses (validation.json) | "
                     + " | ".join(f"{b['check'].get(o, np.nan):+.3f}" for o in objs) + " | | | |")
    lines.append("")
    lines.append("Measured tracking RMS (matched rows, px): " + "; ".join(f"{k} {v:.3f}" for k, v in b["rms"].items()))
    lines.append(f"Head target model: largest |targets/head.csv - truth| = {b['model']['head']:.3f} mm; "
                 f"car targets {b['model']['car']:.3f} mm.")
    big = sorted(b["bias"].items(), key=lambda kv: -np.linalg.norm(kv[1][0]))[:8]
    lines.append("Largest per-target tracking biases (px, mean over the frames; rows): "
                 + "; ".join(f"{k} ({v[0][0]:+.3f}, {v[0][1]:+.3f}; {v[1]})" for k, v in big))
    return "\n".join(lines)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("case_dir", type=Path)
    ap.add_argument("results_dir", type=Path)
    ap.add_argument("--no-engine", action="store_true", help="skip the engine check with true poses")
    ap.add_argument("--name", default=None)
    a = ap.parse_args()
    b = budget(a.case_dir, a.results_dir, with_engine=not a.no_engine)
    print(format_markdown(a.name or a.case_dir.name, b))


if __name__ == "__main__":
    main()
