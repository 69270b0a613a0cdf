"""``mdh validate``: compare a case's results with its exact ground truth (``truth/``).

Writes ``validation.json`` and prints a table. Each part (tracking, cameras, poses, distances) is
compared when both the result and the truth file exist; a missing result is reported, not an error.
"""

import json
import math
from pathlib import Path

import numpy as np

from mdh_core.io.case import load_case
from mdh_core.errors import MdhInputError
from mdh_core.pipeline.metrics import pose_errors, surface_error_mm
from mdh_core.io.tables import atomic_write, read_camera_poses, read_distances, read_poses, read_tracks
# --- named tolerances and tuning constants, with their units ---------------------------------
#: True distances within this of their minimum count as "at the minimum": where they span
#: several frames (a part the head rests against, a flat approach) the time of the minimum is
#: a window, and the estimated time is scored against that window (mm).
MIN_TIME_TIE_MM = 0.05


def _stats(x):
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    if len(x) == 0:
        return {"n": 0}
    return {"n": int(len(x)), "rms": float(np.sqrt(np.mean(x**2))), "mean": float(np.mean(x)),
            "p95": float(np.percentile(np.abs(x), 95)), "max": float(np.max(np.abs(x)))}


def compare_tracks(truth, result, owner):
    """Per camera and target owner (car / body): centre error of tracked rows vs exact projections."""
    key_t = {(f, c, t): i for i, (f, c, t) in enumerate(zip(truth.frame, truth.camera, truth.target))}
    out = {}
    hits = np.array([key_t.get((f, c, t), -1) for f, c, t in zip(result.frame, result.camera, result.target)],
                    dtype=np.int64)
    m = hits >= 0
    err = np.full(len(result), np.nan)
    err[m] = np.linalg.norm(result.uv_px[m] - truth.uv_px[hits[m]], axis=1)
    for cam in sorted(set(truth.camera)):
        for grp in sorted(set(owner.values())):
            sel_r = (result.camera == cam) & np.array([owner.get(t) == grp for t in result.target], dtype=bool)
            sel_t = (truth.camera == cam) & np.array([owner.get(t) == grp for t in truth.target])
            if not sel_t.any():
                continue
            e = err[sel_r & m]
            out[f"{cam}/{grp}"] = {
                **_stats(e), "coverage": float((sel_r & m).sum() / sel_t.sum()),
                "spurious_rows": int((sel_r & ~m).sum()),
                "rows_over_1px": int(np.sum(e > 1.0)),
            }
    return out


def compare_poses(truth, result, mesh_vertices=None):
    """Pose errors of one body over the frames both have."""
    idx = {f: i for i, f in enumerate(truth.frame)}
    common = np.array([f in idx for f in result.frame], dtype=bool)
    T_est = result.T_car_from_body[common]
    T_true = truth.T_car_from_body[[idx[f] for f in result.frame[common]]]
    trans, rot = pose_errors(T_est, T_true)
    out = {"frames_truth": int(len(truth)), "frames_solved": int(common.sum()),
           "translation_mm": _stats(trans), "rotation_deg": _stats(rot)}
    if mesh_vertices is not None and len(T_est):
        out["surface_mm"] = _stats(surface_error_mm(T_est, T_true, mesh_vertices))
    if "sigma_mm" in result.extra and len(T_est):
        out["predicted_sigma_mm_median"] = float(np.nanmedian(result.extra["sigma_mm"][common]))
    return out


def compare_distances(truth, result, fps):
    """Distance errors per (body, object): per frame, minimum value and its time.

    The time error of the minimum is measured to the nearest true frame within
    ``MIN_TIME_TIE_MM`` of the true minimum: where the truth stays at its minimum over several
    frames (``min_time_unique`` false; the span is ``min_time_window_true_ms``), an estimate
    anywhere in that window is on time.

    The estimated minimum is the one ``summary.json`` reports (over the measured frames:
    :func:`mdh_core.distance.minima.series_minimum`); the per-frame errors leave ``rejected``
    frames out, as every output does.
    """
    from mdh_core.distance.minima import series_minimum
    from mdh_core.io.tables import status_of

    status = status_of(result)
    out = {}
    for body in sorted(set(truth.body)):
        for obj in sorted(set(truth.object[truth.body == body])):
            mt = (truth.body == body) & (truth.object == obj)
            mr = (result.body == body) & (result.object == obj) & (status != "rejected")
            if not mr.any():
                out[f"{body}/{obj}"] = {"missing": True}
                continue
            td = dict(zip(truth.frame[mt], truth.distance_mm[mt]))
            rf, rd = result.frame[mr], result.distance_mm[mr]
            common = np.array([f in td for f in rf])
            err = rd[common] - np.array([td[f] for f in rf[common]])
            d_true, t_true_all = truth.distance_mm[mt], truth.time_ms[mt]
            i_t = int(np.argmin(d_true))
            i_r, _ = series_minimum(rd, status[mr])
            t_true, t_est = t_true_all[i_t], result.time_ms[mr][i_r]
            # every true frame within MIN_TIME_TIE_MM of the minimum is "at the minimum"
            t_tie = t_true_all[d_true <= d_true[i_t] + MIN_TIME_TIE_MM]
            unique = bool(np.ptp(t_tie) <= 1000.0 / fps * 1.5)
            dt = float(t_est - t_true) if unique else float(t_est - t_tie[np.argmin(np.abs(t_tie - t_est))])
            out[f"{body}/{obj}"] = {
                "distance_mm": _stats(err),
                "min_true_mm": float(d_true[i_t]), "min_est_mm": float(rd[i_r]),
                "min_error_mm": float(rd[i_r] - d_true[i_t]),
                "min_time_true_ms": float(t_true), "min_time_est_ms": float(t_est),
                "min_time_unique": unique,
                "min_time_window_true_ms": [float(t_tie.min()), float(t_tie.max())],
                "min_time_error_ms": dt,
                "min_time_error_frames": dt * fps / 1000.0,
            }
    return out


def tracked_algorithm(results_dir, case):
    """The algorithm the results were tracked with: ``tracking_report.json``'s, else the case's.

    A results folder made by ``mdh track CASE_COPY.toml`` (another algorithm than the case folder's
    ``case.toml``) records it in its tracking report; older folders do not, and then the case's
    algorithm is named with ``" (case.toml)"`` after it, as an assumption.
    """
    path = Path(results_dir) / "tracking_report.json"
    try:
        algorithm = json.loads(path.read_text()).get("algorithm")
    except (OSError, ValueError, AttributeError):
        algorithm = None
    return str(algorithm) if algorithm else f"{case.tracking.algorithm} (case.toml)"


def validate(case_dir, results_dir):
    """Compare everything that can be compared; returns the report dict."""
    case_dir = Path(case_dir)
    results_dir = Path(results_dir)
    truth = case_dir / "truth"
    case_path = case_dir / "case.toml" if case_dir.is_dir() else case_dir
    if not case_path.is_file():
        raise MdhInputError(f"{case_dir}: no case.toml in this folder")
    if not truth.is_dir():
        raise MdhInputError(f"{case_dir}: no truth/ folder: only synthetic cases can be validated")
    if not results_dir.is_dir():
        raise MdhInputError(f"{results_dir}: results folder not found")
    case = load_case(case_path)
    report = {"case": str(case_path), "results": str(results_dir), "missing": []}

    def have(name):
        ok = (truth / name).is_file() and (results_dir / name).is_file()
        if not ok:
            report["missing"].append(name)
        return ok

    if have("tracks.csv"):
        report["tracking"] = {"algorithm": tracked_algorithm(results_dir, case),
                              **compare_tracks(read_tracks(truth / "tracks.csv"),
                                               read_tracks(results_dir / "tracks.csv"), case.target_owner())}
    if have("cameras.csv"):
        t, r = read_camera_poses(truth / "cameras.csv"), read_camera_poses(results_dir / "cameras.csv")
        report["cameras"] = {c: compare_poses(t[c], r[c]) for c in t if c in r}
    if have("poses.csv"):
        t, r = read_poses(truth / "poses.csv"), read_poses(results_dir / "poses.csv")
        report["poses"] = {}
        for b in t:
            if b not in r:
                report["poses"][b] = {"missing": True}
                continue
            verts = None
            spec = case.bodies.get(b)
            if spec is not None and spec.mesh is not None and spec.mesh.is_file():
                import trimesh
                verts = np.asarray(trimesh.load(spec.mesh, force="mesh").vertices)
            report["poses"][b] = compare_poses(t[b], r[b], verts)
    if have("distances.csv"):
        report["distances"] = compare_distances(read_distances(truth / "distances.csv"),
                                                read_distances(results_dir / "distances.csv"), case.fps)
    return report


def _fmt(x, nd=3):
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.{nd}f}"


def format_report(rep):
    """The printed table."""
    lines = []
    if "tracking" in rep:
        lines.append(f"tracking ({rep['tracking']['algorithm']}): centre error vs exact projection")
        lines.append(f"  {'camera/targets':<24}{'rows':>7}{'RMS px':>9}{'p95 px':>9}{'max px':>9}{'coverage':>10}")
        for k, v in rep["tracking"].items():
            if k == "algorithm" or not v.get("n"):
                continue
            lines.append(f"  {k:<24}{v['n']:>7}{_fmt(v['rms']):>9}{_fmt(v['p95']):>9}{_fmt(v['max']):>9}{v['coverage']:>9.1%}")
    if "cameras" in rep:
        lines.append("camera orientation (T_car_from_cam) vs truth")
        for c, v in rep["cameras"].items():
            lines.append(f"  {c:<24}centre RMS {_fmt(v['translation_mm'].get('rms'))} mm, "
                         f"rotation RMS {_fmt(v['rotation_deg'].get('rms'), 4)} deg, {v['frames_solved']} frames")
    if "poses" in rep:
        lines.append("body pose (T_car_from_body) vs truth")
        for b, v in rep["poses"].items():
            if v.get("missing"):
                lines.append(f"  {b:<24}missing from the results")
                continue
            s = v.get("surface_mm", {})
            lines.append(f"  {b:<24}origin RMS {_fmt(v['translation_mm'].get('rms'))} mm, rotation RMS "
                         f"{_fmt(v['rotation_deg'].get('rms'), 4)} deg, surface p95 {_fmt(s.get('p95'))} mm, "
                         f"max {_fmt(s.get('max'))} mm, {v['frames_solved']}/{v['frames_truth']} frames")
    if "distances" in rep:
        lines.append("minimum distance vs truth")
        for k, v in rep["distances"].items():
            if v.get("missing"):
                lines.append(f"  {k:<24}missing from the results")
                continue
            lines.append(f"  {k:<24}per-frame RMS {_fmt(v['distance_mm'].get('rms'))} mm; minimum "
                         f"{_fmt(v['min_est_mm'])} mm (truth {_fmt(v['min_true_mm'])}, error "
                         f"{_fmt(v['min_error_mm'])} mm) at {_fmt(v['min_time_est_ms'], 1)} ms "
                         + (f"(truth {_fmt(v['min_time_true_ms'], 1)}, {v['min_time_error_frames']:+.0f} frames)"
                            if v.get("min_time_unique", True) else
                            f"(truth at its minimum from {_fmt(v['min_time_window_true_ms'][0], 1)} to "
                            f"{_fmt(v['min_time_window_true_ms'][1], 1)} ms, {v['min_time_error_frames']:+.0f} frames)"))
    if rep.get("missing"):
        lines.append(f"not compared (file missing in results or truth): {', '.join(rep['missing'])}")
    return "\n".join(lines)


def validate_command(case_dir, results_dir):
    """Run :func:`validate`, write ``results_dir/validation.json`` and return the printed table."""
    rep = validate(case_dir, results_dir)
    with atomic_write(Path(results_dir) / "validation.json") as f:
        json.dump(rep, f, indent=2)
    return format_report(rep)
