"""Study: the paper's known-gap test: static head and a flat plate 14.9 mm apart.

Usage: ``.venv/bin/python scripts/study_known_gap.py [--workdir /tmp/mdh_studies] [--noise-draws 20]``

The paper films a scanned head and a plane with a 14.9 mm object between them; its best result
is 13.51 mm (9.3 % low). Issue 7's target: within 0.2 mm of 14.9 mm.

1. Render the Blender scenario ``synthetic/scenarios/known_gap.toml`` (two cameras 30 degrees
   apart, 512x512 px, 6 static frames; ~1 min) with ``synthetic.synth_command`` (cached).
2. ``mdh run`` on it as it is (``mdh_core.pipeline.run.run_case``, correlation_advanced); the measured
   minimum distance (the smallest over the frames, as ``summary.json`` reports it) and the mean
   over the frames are compared with 14.9 mm.
3. If the tracker stops at a seed (an open problem on Blender footage until the tracker learnt
   ``on_seed_failure = "skip"``), the run is repeated with the seeds it cannot measure removed
   (a user would re-click or drop them) -- reported as a separate row. Seeds without any tracked
   row are listed in either case.
4. Fallback (always computed, labelled as such): the case's own exact truth tracks plus Gaussian
   noise per coordinate equal to the tracking RMS measured in step 2/3 on this footage
   (2-D RMS / sqrt 2; the numpy-video figure of ``study_tracking`` if no run tracked anything),
   ``--noise-draws`` draws, solved and measured like ``mdh run`` does.
"""

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

import _study_common as sc
from mdh_core.io.case import load_case
from mdh_core.distance.engine import compute_distances
from mdh_core.errors import MdhError
from mdh_core.solve.solver import solve_case
from mdh_core.io.tables import Tracks, read_distances, read_tracks

GAP_MM = 14.9
TARGET_MM = 0.2
PAPER_MEASURED_MM = 13.51
#: Used for the fallback only when no run on the Blender footage tracked anything: the 2-D
#: tracking RMS of correlation_advanced on the numpy-rendered quadrant case (study_tracking), px.
FALLBACK_TRACK_RMS_PX = 0.0114


def render(case_dir, force):
    case_path = case_dir / "case.toml"
    if case_path.is_file() and not force:
        return case_path, None
    from synthetic import synth_command

    t0 = time.perf_counter()
    synth_command("known_gap", case_dir)
    return case_path, time.perf_counter() - t0


def run_row(label, case_path, run_dir, truth_tracks, drop_seeds, force):
    try:
        if drop_seeds:
            summ, dropped = sc.run_dropping_bad_seeds(case_path, "correlation_advanced", run_dir, force=force)
        else:
            summ, dropped = sc.run_pipeline(case_path, run_dir, force=force), []
    except MdhError as exc:
        return {"label": label, "error": str(exc).splitlines()[0]}
    rows = read_distances(run_dir / "distances.csv")
    tr = read_tracks(run_dir / "tracks.csv")
    err, cov, _ = sc.tracking_errors_px(truth_tracks, tr)
    dropped = sc.untracked_seeds(read_tracks(case_path.parent / "seeds.csv"), tr)
    obj = summ["objects"]["plate"]
    return {"label": label, "min_mm": obj["min_distance_mm"], "mean_mm": float(np.mean(rows.distance_mm)),
            "std_mm": float(np.std(rows.distance_mm)), "sigma_mm": obj["sigma_mm"], "dropped": dropped,
            "track_rms_px": sc.rms(err), "n_err": len(err), "coverage": cov,
            "frames": int(len(rows))}


def fallback(case_path, sigma_px, draws, seed=7):
    """Truth tracks + N(0, sigma_px) per coordinate, solved and measured ``draws`` times."""
    import trimesh

    case = load_case(case_path)
    truth = read_tracks(case_path.parent / "truth" / "tracks.csv")
    mesh = trimesh.load(case.bodies["head"].mesh, force="mesh")
    plate = trimesh.load(case.objects["plate"].mesh, force="mesh")
    rng = np.random.default_rng(seed)
    mins, means = [], []
    for _ in range(draws):
        noisy = Tracks(truth.frame, truth.camera, truth.target,
                       truth.uv_px + rng.normal(0.0, sigma_px, truth.uv_px.shape), truth.quality)
        b = solve_case(case, noisy).bodies[0]
        rows = compute_distances(mesh, {"plate": plate}, b.frame, b.T_car_from_body, time_ms=b.time_ms,
                                 body_name="head")
        mins.append(float(rows.distance_mm.min()))
        means.append(float(rows.distance_mm.mean()))
    return np.array(mins), np.array(means)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workdir", type=Path, default=sc.DEFAULT_WORKDIR)
    ap.add_argument("--force", action="store_true")
    ap.add_argument("--noise-draws", type=int, default=20)
    args = ap.parse_args()
    work = args.workdir / "known_gap"
    case_path, t_render = render(work / "case", args.force)
    truth_tracks = read_tracks(case_path.parent / "truth" / "tracks.csv")
    d_truth = read_distances(case_path.parent / "truth" / "distances.csv").distance_mm
    runs = [run_row("mdh run (as is)", case_path, work / "run", truth_tracks, False, args.force)]
    if "error" in runs[0]:
        runs.append(run_row("mdh run, unmeasurable seeds dropped", case_path, work / "run_dropped", truth_tracks,
                            True, args.force))
    tracked = [r for r in runs if "error" not in r and r["n_err"]]
    if tracked:
        r = tracked[0]
        rms2d, src = r["track_rms_px"], f"measured on this footage ({r['label']})"
    else:
        rms2d, src = FALLBACK_TRACK_RMS_PX, "numpy-video figure of study_tracking (no run tracked anything)"
    sigma_px = rms2d / math.sqrt(2.0)
    mins, means = fallback(case_path, sigma_px, args.noise_draws)

    heads = ["measurement", "min distance mm", "error vs 14.9 mm", "mean over frames mm", "within 0.2 mm",
             "tracking RMS px", "notes"]
    rows = [["truth poses, mdh distance engine", f"{d_truth.min():.3f}", f"{d_truth.min() - GAP_MM:+.3f}",
             f"{d_truth.mean():.3f}", "yes" if abs(d_truth.min() - GAP_MM) <= TARGET_MM else "no", "-",
             "checks mesh + engine"]]
    for r in runs:
        if "error" in r:
            rows.append([r["label"], "failed", "", "", "", "", r["error"]])
            continue
        note = f"{r['frames']} frames; 1-sigma {r['sigma_mm']:.3f} mm"
        if r["dropped"]:
            note += "; seeds not tracked: " + ", ".join(f"{c}/{t}" for c, t in r["dropped"])
        rows.append([r["label"], f"{r['min_mm']:.3f}", f"{r['min_mm'] - GAP_MM:+.3f} ({100 * (r['min_mm'] - GAP_MM) / GAP_MM:+.2f} %)",
                     f"{r['mean_mm']:.3f}", "yes" if abs(r["min_mm"] - GAP_MM) <= TARGET_MM else "no",
                     f"{r['track_rms_px']:.4f}", note])
    within = np.mean(np.abs(mins - GAP_MM) <= TARGET_MM)
    rows.append([f"FALLBACK: truth tracks + {sigma_px:.4f} px noise ({args.noise_draws} draws)",
                 f"{mins.mean():.3f} +- {mins.std():.3f}", f"{mins.mean() - GAP_MM:+.3f} (worst {np.max(np.abs(mins - GAP_MM)):.3f})",
                 f"{means.mean():.3f}", f"{100 * within:.0f} % of draws", f"{rms2d:.4f} (2-D)", "noise: " + src])
    rows.append(["paper (best of its tests)", f"{PAPER_MEASURED_MM:.2f}",
                 f"{PAPER_MEASURED_MM - GAP_MM:+.2f} ({100 * (PAPER_MEASURED_MM - GAP_MM) / GAP_MM:+.1f} %)", "", "no", "", ""])
    if t_render is not None:
        print(f"rendered the known_gap scenario in {t_render:.0f} s")
    print(f"case: {case_path}")
    print("\n".join(sc.markdown_table(heads, rows)))
    (work / "result.json").write_text(json.dumps({"runs": runs, "fallback_min_mm": mins.tolist(),
                                                  "sigma_px": sigma_px}, default=str, indent=1))


if __name__ == "__main__":
    main()
