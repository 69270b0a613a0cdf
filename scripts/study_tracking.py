"""Study: tracking algorithm vs tracking error and the noise of the minimum-distance curve.

Usage: ``.venv/bin/python scripts/study_tracking.py [--frames 80] [--workdir /tmp/mdh_studies]``

One numpy-rendered case (``synthetic.fastcase``, ``video=True``: two cameras 30 degrees apart,
640x512 px, f = 1000 px, quadrant targets, blur 0.6 px, read noise 1.5 DN, vibrating cameras,
head-target handover) is run through the whole pipeline (``mdh_core.pipeline.run.run_case``: track,
solve, distance) once per tracking algorithm, by a copy of ``case.toml`` with its ``[tracking]
algorithm`` changed. A seed that an algorithm cannot measure (the tracker stops with a seed error)
is dropped from that algorithm's copy of the seeds file and the run retried (the tracker now
skips such seeds itself, ``on_seed_failure = "skip"``); seeds without any tracked row are counted
and listed (they lower the coverage). Reported against the exact truth: tracking RMS (px and % of a pixel, the
paper's Table 1 unit), coverage, head-surface error, and the errors of the minimum-distance
curve (head to steering wheel): per-frame RMS, high-frequency noise (second-difference
estimate, see ``_study_common``), minimum-distance value and time errors. The paper's Figs. 7-8
show the same effect qualitatively (an MXT tracker at 20 % of a pixel gives a visibly noisy
curve, correlation advanced at 1 % a smooth one; 3.4 % better accuracy).
"""


import numpy as np

import _study_common as sc
from mdh_core.errors import MdhError
from mdh_core.io.tables import read_poses, read_tracks
from synthetic.fastcase import SynthSpec

ALGORITHMS = ("correlation", "centre_of_gravity", "quadrant_symmetry", "correlation_advanced")
PAPER_PCT = {"correlation": "50", "centre_of_gravity": "20", "quadrant_symmetry": "10", "correlation_advanced": "1"}
SEED = 11
#: The error panel of the plot shows +- this (mm); a bad frame's spike goes off scale.
ERR_YLIM_MM = 0.5


KINDS = ("quadrant", "dot")


def study_spec(n_frames, kind):
    return SynthSpec(video=True, n_frames=n_frames, n_cameras=2, image_size=(640, 512), focal_px=1000.0,
                     seed=SEED, target_kind=kind)


def measure(case_path, alg, run_dir, force):
    """Run one algorithm; return its row of figures (or the error message)."""
    case, truth_pose, truth_tracks, verts = sc.load_truth(case_path)
    try:
        summ, dropped = sc.run_dropping_bad_seeds(case_path, alg, run_dir, force=force)
    except MdhError as exc:
        msg = str(exc).splitlines()[0]
        if (run_dir / "tracks.csv").is_file():   # tracking finished, a later stage failed
            miss = sc.untracked_seeds(read_tracks(case_path.parent / "seeds.csv"), read_tracks(run_dir / "tracks.csv"))
            msg += f" ({len(miss)} seeds not tracked: " + ", ".join(f"{c}/{t}" for c, t in miss) + ")"
        return {"algorithm": alg, "error": msg}
    dt = sum(summ["timings_s"].values())   # of the run itself (also when cached)
    tr = read_tracks(run_dir / "tracks.csv")
    err, cov, spurious = sc.tracking_errors_px(truth_tracks, tr)
    dropped = sc.untracked_seeds(read_tracks(case_path.parent / "seeds.csv"), tr)
    est = read_poses(run_dir / "poses.csv")["head"]
    _, T_e, T_t = sc.match_poses(est, truth_pose)
    pm = sc.pose_metrics(T_e, T_t, verts)
    ft, dt_mm = sc.distance_curve(case_path.parent / "truth" / "distances.csv")
    fe, de_mm = sc.distance_curve(run_dir / "distances.csv")
    cm = sc.curve_metrics(ft, dt_mm, fe, de_mm, case.fps)
    return {"algorithm": alg, "track_rms_px": sc.rms(err), "track_p95_px": float(np.percentile(err, 95)),
            "coverage": cov, "spurious": spurious, "rows_over_1px": int(np.sum(err > 1.0)),
            "frames_solved": len(est), **pm, **cm, "run_s": dt, "curve": (fe, de_mm), "truth_curve": (ft, dt_mm),
            "fps": case.fps, "dropped": dropped}


def plot(results, path, kind):
    fig, (ax1, ax2) = sc.new_figure(2, 1, sharex=True)
    ok = [r for r in results if "error" not in r]
    if not ok:
        return
    ft, dt_mm = ok[0]["truth_curve"]
    t_true = ft * 1000.0 / ok[0]["fps"]
    ax1.plot(t_true, dt_mm, "k-", lw=2.5, label="truth")
    ax1.set_ylim(0.8 * dt_mm.min(), 1.1 * dt_mm.max())
    td = dict(zip(ft.tolist(), dt_mm))
    for r in ok:
        fe, de = r["curve"]
        t = fe * 1000.0 / r["fps"]
        ax1.plot(t, de, lw=1, label=f"{r['algorithm']} ({100 * r['track_rms_px']:.1f} % px)")
        ax2.plot(t, de - np.array([td[int(f)] for f in fe]), lw=1, label=r["algorithm"])
    ax1.set_ylabel("min distance (mm)")
    ax1.set_title(f"Head to steering wheel, {kind} targets: full pipeline per tracking algorithm")
    ax1.legend(fontsize=7, loc="upper right")
    ax2.axhline(0.0, color="k", lw=0.8)
    ax2.set_ylim(-ERR_YLIM_MM, ERR_YLIM_MM)
    ax2.set_title(f"error, clipped to +-{ERR_YLIM_MM:g} mm (larger spikes off scale)", fontsize=8)
    ax2.set_ylabel("error (mm)")
    ax2.set_xlabel("time (ms)")
    sc.save_figure(fig, path)


def main():
    args = sc.parse_args(__doc__, frames=80)
    heads = ["targets", "algorithm", "paper Table 1 % px", "tracking RMS % px", "tracking p95 % px", "coverage %",
             "seeds not tracked", "rows > 1 px", "surface p95 mm", "distance RMS mm", "distance HF noise mm",
             "HF noise robust mm", "max distance error mm", "min-distance error mm", "min time error ms", "track+solve+distance s"]
    rows, notes, all_results = [], [], {}
    for kind in KINDS:
        work = args.workdir / "tracking" / kind
        case_path = sc.ensure_case(study_spec(args.frames, kind), work / "case", force=args.force)
        results = [measure(case_path, alg, case_path.parent / f"run_{alg}", args.force) for alg in ALGORITHMS]
        all_results[kind] = results
        for r in results:
            if "error" in r:
                rows.append([kind, r["algorithm"], PAPER_PCT[r["algorithm"]], "failed: " + r["error"]] + [""] * 12)
                continue
            rows.append([kind, r["algorithm"], PAPER_PCT[r["algorithm"]], f"{100 * r['track_rms_px']:.2f}",
                         f"{100 * r['track_p95_px']:.2f}", f"{100 * r['coverage']:.1f}", f"{len(r['dropped'])}",
                         f"{r['rows_over_1px']}", f"{r['surface_p95_mm']:.3f}", f"{r['rms_mm']:.3f}",
                         f"{r['noise_mm']:.3f}", f"{r['noise_robust_mm']:.3f}", f"{r['max_abs_err_mm']:.3f}",
                         f"{r['min_err_mm']:+.3f} ({r['min_err_pct']:+.2f} %)",
                         f"{r['min_time_err_ms']:+.0f}", f"{r['run_s']:.0f}"])
            if r["dropped"]:
                notes.append(f"{kind}/{r['algorithm']}: seeds not tracked (tracker skipped or study dropped): "
                             + ", ".join(f"{c}/{t}" for c, t in r["dropped"]))
        ok = [r for r in results if "error" not in r]
        if ok:
            notes.append(f"{kind}: case {case_path}; true minimum {ok[0]['min_true_mm']:.3f} mm")
        plot(results, (args.plot or sc.docs_img("tracking")).with_name(f"study_tracking_{kind}.png"), kind)
    print(f"{args.frames} frames, 2 cameras 30 deg apart, 640x512 px, f = 1000 px, blur 0.6 px, read noise 1.5 DN")
    print("\n".join(sc.markdown_table(heads, rows)))
    print("\n".join(notes))


if __name__ == "__main__":
    main()
