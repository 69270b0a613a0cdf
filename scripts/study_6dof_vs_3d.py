"""Study: single-camera 6DoF vs two-camera 3-D tracking of the head, same scene, same noise.

Usage: ``.venv/bin/python scripts/study_6dof_vs_3d.py [--frames 80] [--workdir /tmp/mdh_studies]``

The paper: "6DoF has a 13 % increase uncertainty respect to the 3D methodology".

Scene: ``synthetic.fastcase``, two vibrating cameras 30 degrees apart, 640x512 px, f = 1000 px,
8 head targets, head-target handover. The *same* tracks are solved as

* ``3d``: both cameras, joint estimator (mdh default);
* ``3d two-step``: both cameras, triangulation + rigid fit (the classic 3-D method);
* ``6dof``: ``--method 6dof``, per frame only the camera that sees most head targets (the car
  targets of both cameras still orient the cameras);

each also with ``--smooth`` (RTS smoother; joint estimator only). A further row solves a
one-camera case (the camera perpendicular to the car, ``n_cameras = 1``: the set-up a 6DoF user
would choose; different camera position, so not the same scene).

Noise: generated tracks (exact projections + Gaussian noise) at 0.08 px per coordinate (a
typical commercial tracker) and at 0.008 px (mdh's own tracking RMS on rendered video,
``study_tracking``: 0.011 px 2-D), 3 seeds x 200 frames, pooled; and the full pipeline's tracks
(numpy-rendered video tracked by ``mdh track``, ``--frames`` frames). Errors: head origin RMS,
rotation RMS, head-surface error p95, per-frame distance RMS (head to steering wheel) and the
mean absolute error of the minimum; ``vs 3d`` = surface p95 relative to the ``3d`` row of the
same noise.
"""

import json

import numpy as np

import _study_common as sc
from mdh_core.distance.engine import compute_distances
from mdh_core.errors import MdhError
from mdh_core.solve.solver import solve_case
from mdh_core.io.case import load_case
from mdh_core.io.tables import read_tracks, write_tracks
from mdh_core.track.stage import track_case
from synthetic.fastcase import SynthSpec

SEEDS = (0, 1, 2)
N_FRAMES = 200
NOISES_PX = (0.08, 0.008)
COMMON = dict(image_size=(640, 512), focal_px=1000.0)
VARIANTS = (("3d", "3d", "joint", False), ("3d --smooth", "3d", "joint", True),
            ("3d two-step", "3d", "two_step", False),
            ("6dof (same 2-camera tracks)", "6dof", "joint", False),
            ("6dof --smooth (same tracks)", "6dof", "joint", True))


def figures(case_path, tracks, method, estimator, smooth, cache):
    """Pose and distance figures of one solve (cached as JSON)."""
    import trimesh

    if cache.is_file():
        return json.loads(cache.read_text())
    case, truth_pose, _, verts = sc.load_truth(case_path)
    try:
        b = solve_case(case, tracks, method=method, estimator=estimator, smooth=smooth).bodies[0]
    except MdhError as exc:
        return {"error": str(exc).splitlines()[0]}
    _, T_e, T_t = sc.match_poses(b, truth_pose)
    out = sc.pose_metrics(T_e, T_t, verts)
    mesh = trimesh.load(case.bodies["head"].mesh, force="mesh")
    objs = {n: trimesh.load(o.mesh, force="mesh") for n, o in case.objects.items()}
    rows = compute_distances(mesh, objs, b.frame, b.T_car_from_body, time_ms=b.time_ms, body_name="head")
    ft, d_t = sc.distance_curve(case_path.parent / "truth" / "distances.csv")
    out.update(sc.curve_metrics(ft, d_t, rows.frame, rows.distance_mm, case.fps))
    out["frames_solved"] = int(len(b))
    cache.write_text(json.dumps(out))
    return out


def pool(parts):
    ok = [p for p in parts if "error" not in p]
    if not ok:
        return {"error": parts[0]["error"]}
    return {"origin_rms_mm": float(np.sqrt(np.mean([p["origin_rms_mm"] ** 2 for p in ok]))),
            "rot_rms_deg": float(np.sqrt(np.mean([p["rot_rms_deg"] ** 2 for p in ok]))),
            "surface_p95_mm": float(np.mean([p["surface_p95_mm"] for p in ok])),
            "rms_mm": float(np.sqrt(np.mean([p["rms_mm"] ** 2 for p in ok]))),
            "min_abs_err_mm": float(np.mean([abs(p["min_err_mm"]) for p in ok])), "n": len(ok)}


def main():
    args = sc.parse_args(__doc__, frames=80)
    work = args.workdir / "6dof_vs_3d"
    table = []   # (noise label, variant label, pooled figures)
    for noise in NOISES_PX:
        label = f"tracks {noise:g} px"
        per_variant = {v[0]: [] for v in VARIANTS}
        per_variant["6dof, 1-camera case"] = []
        per_variant["6dof, 1-camera case --smooth"] = []
        for seed in SEEDS:
            d = work / f"n{noise:g}_s{seed}"
            cp = sc.ensure_case(SynthSpec(n_frames=N_FRAMES, seed=seed, pixel_noise_px=noise, **COMMON),
                                d / "case2", force=args.force)
            tr = read_tracks(cp.parent / "tracks.csv")
            for name, method, est, smooth in VARIANTS:
                per_variant[name].append(figures(cp, tr, method, est, smooth,
                                                 cp.parent / f"{name.replace(' ', '_').replace('(', '').replace(')', '')}.json"))
            cp1 = sc.ensure_case(SynthSpec(n_frames=N_FRAMES, seed=seed, pixel_noise_px=noise, n_cameras=1, **COMMON),
                                 d / "case1", force=args.force)
            tr1 = read_tracks(cp1.parent / "tracks.csv")
            per_variant["6dof, 1-camera case"].append(figures(cp1, tr1, "6dof", "joint", False, cp1.parent / "one_cam.json"))
            per_variant["6dof, 1-camera case --smooth"].append(
                figures(cp1, tr1, "6dof", "joint", True, cp1.parent / "one_cam_smooth.json"))
        table += [(label, k, pool(v)) for k, v in per_variant.items()]
    # full pipeline: rendered video, mdh track, then the same solves on the tracked rows
    d = work / "video"
    cp = sc.ensure_case(SynthSpec(video=True, n_frames=args.frames, seed=11, **COMMON), d / "case", force=args.force)
    run = cp.parent / "run"   # inside the case folder: regenerating the case drops it
    if args.force or not (run / "tracks.csv").is_file():
        write_tracks(run / "tracks.csv", track_case(load_case(cp, need_videos=True)))
    tr = read_tracks(run / "tracks.csv")
    err, _, _ = sc.tracking_errors_px(read_tracks(cp.parent / "truth" / "tracks.csv"), tr)
    vlabel = f"video, mdh track ({sc.rms(err):.4f} px)"
    for name, method, est, smooth in VARIANTS:
        fig = figures(cp, tr, method, est, smooth, run / f"{name.replace(' ', '_').replace('(', '').replace(')', '')}.json")
        table.append((vlabel, name, pool([fig])))

    heads = ["tracks", "solve", "origin RMS mm", "rotation RMS deg", "surface p95 mm", "surface p95 vs 3d",
             "distance RMS mm", "distance RMS vs 3d", "abs min-distance error mm"]
    ref = {lab: f for lab, name, f in table if name == "3d" and "error" not in f}
    rows = []
    for lab, name, f in table:
        if "error" in f:
            rows.append([lab, name, "failed: " + f["error"]] + [""] * 6)
            continue
        r = ref.get(lab)
        rel = (lambda k: f"{100 * (f[k] / r[k] - 1):+.0f} %") if r else (lambda k: "-")
        rows.append([lab, name, f"{f['origin_rms_mm']:.3f}", f"{f['rot_rms_deg']:.4f}", f"{f['surface_p95_mm']:.3f}",
                     rel("surface_p95_mm"), f"{f['rms_mm']:.3f}", rel("rms_mm"), f"{f['min_abs_err_mm']:.3f}"])
    print(f"generated tracks: {len(SEEDS)} seeds x {N_FRAMES} frames per noise level; video: {args.frames} frames")
    print("\n".join(sc.markdown_table(heads, rows)))


if __name__ == "__main__":
    main()
