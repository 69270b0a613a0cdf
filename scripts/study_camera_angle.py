"""Study: angle between the two cameras (5 to 90 degrees) vs head-pose and minimum-distance error.

Usage: ``.venv/bin/python scripts/study_camera_angle.py [--frames 80] [--workdir /tmp/mdh_studies]``

The paper: "a 20 degree differential is ideal ... less than 20 degrees will produce high errors on
the perpendicular to the camera axis"; at 90 degrees flat stickers are not seen by both cameras.

Two measurements per angle (``synthetic.fastcase`` scene, two vibrating cameras at the given
3-D angle between their optical axes, 640x512 px, f = 1000 px; only the angle changes):

* **video**: the full pipeline (numpy-rendered video, ``mdh track`` with correlation_advanced,
  ``mdh solve``, ``mdh distance``), 3 cases per angle (seeds 5-7, ``--frames`` frames each, pooled); a seed the
  tracker cannot measure (it stops with a seed error) is dropped and the run retried (counted);
* **tracks**: generated tracks (exact projections + Gaussian noise) with a per-coordinate sigma
  equal to the measured tracking noise of the video runs (pooled over all angles: 2-D RMS /
  sqrt(2), rounded to 0.001 px), 3 seeds x 200 frames per angle, solved by the joint estimator (mdh's default: all
  observations of a frame at once) and by ``--estimator two_step`` (classic triangulation +
  rigid fit, what the paper's 3-D method does). More frames and seeds than the video path for the
  same cost; the geometry (ray angle at the head targets) is what is varied, and the noise is the
  one mdh measures on its own rendered footage.

Reported: head-surface error p95 (largest displacement of the head mesh, per frame), per-frame
minimum-distance RMS error, the error of the minimum (value), and the median number of head
targets seen by both cameras.
"""

import json
import math
import time

import numpy as np

import _study_common as sc
from mdh_core.io.case import load_case
from mdh_core.errors import MdhError
from mdh_core.solve.solver import solve_case
from mdh_core.io.tables import read_poses, read_tracks
from mdh_core.distance.engine import compute_distances
from synthetic.fastcase import SynthSpec

ANGLES_DEG = (5, 10, 15, 20, 30, 45, 60, 75, 90)
VIDEO_SEEDS = (5, 6, 7)
TRACK_SEEDS = (0, 1, 2)
TRACK_FRAMES = 200
COMMON = dict(n_cameras=2, image_size=(640, 512), focal_px=1000.0)


def both_seen(tracks, head_ids):
    """Median over frames of the number of head targets tracked in both cameras."""
    m = np.isin(tracks.target, list(head_ids))
    keys = {}
    for f, c, t in zip(tracks.frame[m], tracks.camera[m], tracks.target[m]):
        keys.setdefault((int(f), str(t)), set()).add(str(c))
    per_frame = {}
    for (f, _), cams in keys.items():
        per_frame[f] = per_frame.get(f, 0) + (len(cams) >= 2)
    return float(np.median(list(per_frame.values()))) if per_frame else 0.0


def evaluate(case_path, est_track, truth_pose, verts, fps, dist_path=None):
    """Pose and distance figures of one solved head track (distances computed when no file)."""
    import trimesh

    _, T_e, T_t = sc.match_poses(est_track, truth_pose)
    pm = sc.pose_metrics(T_e, T_t, verts)
    ft, d_t = sc.distance_curve(case_path.parent / "truth" / "distances.csv")
    if dist_path is None:
        case = load_case(case_path)
        mesh = trimesh.load(case.bodies["head"].mesh, force="mesh")
        objs = {n: trimesh.load(o.mesh, force="mesh") for n, o in case.objects.items()}
        rows = compute_distances(mesh, objs, est_track.frame, est_track.T_car_from_body, mode="exact",
                                 time_ms=est_track.time_ms, body_name="head")
        fe, d_e = rows.frame, rows.distance_mm
    else:
        fe, d_e = sc.distance_curve(dist_path)
    return {**pm, **sc.curve_metrics(ft, d_t, fe, d_e, fps)}


def video_one(angle, seed, work, frames, force):
    """Full pipeline on one rendered case: figures, or ``{"error": ...}``."""
    spec = SynthSpec(video=True, n_frames=frames, camera_angle_deg=float(angle), seed=seed, **COMMON)
    d = work / (f"video_{angle:02d}" if seed == VIDEO_SEEDS[0] else f"video_{angle:02d}_s{seed}")
    case_path = sc.ensure_case(spec, d / "case", force=force)
    run = case_path.parent / "run"   # inside the case folder: regenerating the case drops it
    case, truth_pose, truth_tracks, verts = sc.load_truth(case_path)
    try:
        sc.run_dropping_bad_seeds(case_path, "correlation_advanced", run, force=force)
    except MdhError as exc:
        return {"error": str(exc).splitlines()[0]}
    tr = read_tracks(run / "tracks.csv")
    err, cov, _ = sc.tracking_errors_px(truth_tracks, tr)
    est = read_poses(run / "poses.csv")["head"]
    out = evaluate(case_path, est, truth_pose, verts, case.fps, run / "distances.csv")
    out.update(n_err=len(err), sum_sq=float(np.sum(err**2)), coverage=cov,
               both=both_seen(tr, case.bodies["head"].targets.ids),
               dropped=len(sc.untracked_seeds(read_tracks(case_path.parent / "seeds.csv"), tr)))
    return out


def video_row(angle, work, frames, force):
    """The full pipeline at one angle, pooled over :data:`VIDEO_SEEDS`."""
    parts = [video_one(angle, s, work, frames, force) for s in VIDEO_SEEDS]
    ok = [p for p in parts if "error" not in p]
    if not ok:
        return {"error": parts[0]["error"]}
    n_err = sum(p["n_err"] for p in ok)
    sum_sq = sum(p["sum_sq"] for p in ok)
    return {"surface_p95_mm": float(np.mean([p["surface_p95_mm"] for p in ok])),
            "rms_mm": float(np.sqrt(np.mean([p["rms_mm"] ** 2 for p in ok]))),
            "min_abs_err_mm": float(np.mean([abs(p["min_err_mm"]) for p in ok])),
            "track_rms_px": math.sqrt(sum_sq / n_err), "n_err": n_err, "sum_sq": sum_sq,
            "both": float(np.median([p["both"] for p in ok])), "dropped": sum(p["dropped"] for p in ok),
            "n_ok": len(ok), "failed": [p["error"] for p in parts if "error" in p]}


def tracks_rows(angle, work, sigma_px, force):
    """Generated tracks at ``sigma_px``: pooled figures over the seeds, per estimator."""
    res = {}
    for est_name in ("joint", "two_step"):
        parts = []
        for seed in TRACK_SEEDS:
            spec = SynthSpec(n_frames=TRACK_FRAMES, camera_angle_deg=float(angle), seed=seed,
                             pixel_noise_px=round(sigma_px, 5), **COMMON)
            case_path = sc.ensure_case(spec, work / f"tracks_{angle:02d}_s{seed}" / "case", force=force)
            case, truth_pose, _, verts = sc.load_truth(case_path)
            tracks = read_tracks(case_path.parent / "tracks.csv")
            cache = case_path.parent / f"{est_name}.json"   # dropped with the case when it is regenerated
            if cache.is_file() and not force:
                parts.append(json.loads(cache.read_text()))
                continue
            try:
                b = solve_case(case, tracks, estimator=est_name).bodies[0]
                r = evaluate(case_path, b, truth_pose, verts, case.fps)
                r["both"] = both_seen(tracks, case.bodies["head"].targets.ids)
            except MdhError as exc:
                r = {"error": str(exc).splitlines()[0]}
            cache.write_text(json.dumps(r))
            parts.append(r)
        ok = [p for p in parts if "error" not in p]
        if not ok:
            res[est_name] = {"error": parts[0]["error"]}
            continue
        res[est_name] = {"surface_p95_mm": float(np.mean([p["surface_p95_mm"] for p in ok])),
                         "rms_mm": float(np.sqrt(np.mean([p["rms_mm"] ** 2 for p in ok]))),
                         "min_abs_err_mm": float(np.mean([abs(p["min_err_mm"]) for p in ok])),
                         "both": float(np.median([p["both"] for p in ok])), "n_ok": len(ok)}
    return res


def plot(angles, video, tracks, sigma_px, path):
    fig, (ax1, ax2) = sc.new_figure(1, 2)
    va = [a for a in angles if "error" not in video[a]]
    styles = (("tracks", "joint", "s--", "C1"), ("tracks", "two_step", "^:", "C2"))
    for ax, key in ((ax1, "surface_p95_mm"), (ax2, "rms_mm")):
        ax.plot(va, [video[a][key] for a in va], "o-", color="C0", label=f"video + mdh track (joint, {len(VIDEO_SEEDS)} seeds)")
        for _, est, mk, col in styles:
            ta = [a for a in angles if "error" not in tracks[a][est]]
            ax.plot(ta, [tracks[a][est][key] for a in ta], mk, color=col,
                    label=f"tracks {sigma_px:.3f} px ({est.replace('_', '-')}, 3 seeds)")
        ax.axvline(20.0, color="grey", lw=0.8, ls="--")
        ax.set_xlabel("angle between cameras (deg)")
        ax.set_yscale("log")
        ax.grid(True, which="both", alpha=0.3)
    ax1.set_ylabel("head-surface error p95 (mm)")
    ax2.set_ylabel("min-distance RMS error per frame (mm)")
    ax1.set_title("Head pose (dashed line: the paper's 20 deg)", fontsize=10)
    ax2.set_title("Head to steering wheel distance", fontsize=10)
    ax1.legend(fontsize=7)
    sc.save_figure(fig, path)


def fmt(x, nd=3):
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.{nd}f}"


def main():
    args = sc.parse_args(__doc__, frames=80)
    work = args.workdir / "camera_angle"
    t0 = time.perf_counter()
    video = {a: video_row(a, work, args.frames, args.force) for a in ANGLES_DEG}
    ok = [v for v in video.values() if "error" not in v]
    rms2d = math.sqrt(sum(v["sum_sq"] for v in ok) / sum(v["n_err"] for v in ok))
    sigma_px = round(rms2d / math.sqrt(2.0), 3)   # rounded: the generated cases stay cached
    t1 = time.perf_counter()
    tracks = {a: tracks_rows(a, work, sigma_px, args.force) for a in ANGLES_DEG}
    t2 = time.perf_counter()
    heads = ["angle deg", "video: seeds not tracked", "video: tracking RMS px", "video: head targets in both cams", "video: surface p95 mm",
             "video: distance RMS mm", "video: abs min-distance error mm",
             "tracks joint: surface p95 mm", "tracks joint: distance RMS mm", "tracks joint: abs min error mm",
             "tracks two-step: surface p95 mm", "tracks two-step: distance RMS mm", "tracks two-step: abs min error mm"]
    rows = []
    for a in ANGLES_DEG:
        v = video[a]
        r = [str(a)]
        if "error" in v:
            r += ["failed: " + v["error"], "", "", "", "", ""]
        else:
            r += [str(v["dropped"]), fmt(v["track_rms_px"], 4), fmt(v["both"], 0), fmt(v["surface_p95_mm"]), fmt(v["rms_mm"]),
                  fmt(v["min_abs_err_mm"])]
        for est in ("joint", "two_step"):
            t = tracks[a][est]
            r += (["failed: " + t["error"], "", ""] if "error" in t else
                  [fmt(t["surface_p95_mm"]), fmt(t["rms_mm"]), fmt(t["min_abs_err_mm"])])
        rows.append(r)
    print(f"video: {len(VIDEO_SEEDS)} seeds x {args.frames} frames per angle; tracks: {len(TRACK_SEEDS)} seeds x "
          f"{TRACK_FRAMES} frames, sigma = {sigma_px:.4f} px per coordinate (= video tracking RMS "
          f"{rms2d:.4f} px / sqrt 2); time: video {t1 - t0:.0f} s, tracks {t2 - t1:.0f} s")
    print("\n".join(sc.markdown_table(heads, rows)))
    plot(ANGLES_DEG, video, tracks, sigma_px, args.plot or sc.docs_img("camera_angle"))


if __name__ == "__main__":
    main()
