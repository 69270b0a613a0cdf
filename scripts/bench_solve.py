"""Benchmark of ``mdh solve``: accuracy against a plain OpenCV per-frame solution, and speed.

Usage::

    .venv/bin/python scripts/bench_solve.py [--frames 1000] [--workdir /tmp/mdh_bench_solve]

Accuracy: generated cases (numpy, exact truth) with pixel noise sigma = 0.08 px, vibrating
cameras and a head-target handover, solved through the ``mdh solve`` command; the head-surface
error is the largest displacement of any head-mesh point between the solved and the true pose,
p95 over frames. Speed: 1000 frames, 2 cameras, 20 targets (12 car + 8 head), in-process,
best of 3, against the OpenCV loop (SQPnP + LM per camera and frame, triangulation + Kabsch).
"""

import argparse
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import trimesh

from mdh_core.solve.baseline import opencv_baseline
from mdh_core.io.case import load_case
from mdh_core.pipeline.metrics import pose_errors, surface_error_mm
from mdh_core.solve.solver import solve_case
from mdh_core.io.tables import read_poses, read_tracks
from synthetic.fastcase import SynthSpec, make_case


def errors_vs_truth(case_dir, frames, T_est):
    truth = read_poses(case_dir / "truth" / "poses.csv")["head"]
    idx = {f: i for i, f in enumerate(truth.frame)}
    ok = np.isfinite(T_est[:, 0, 0])
    T_true = truth.T_car_from_body[[idx[f] for f in frames[ok]]]
    mesh = trimesh.load(case_dir / "meshes" / "head.ply")
    surf = surface_error_mm(T_est[ok], T_true, mesh.vertices)
    trans, rot = pose_errors(T_est[ok], T_true)
    return {"p95_surface_mm": np.percentile(surf, 95), "rms_origin_mm": np.sqrt(np.mean(trans ** 2)),
            "p95_rot_deg": np.percentile(rot, 95), "frames": int(ok.sum())}


def accuracy(workdir, n_frames):
    rows = []
    for label, spec in [
        ("1 camera (6DoF)", SynthSpec(n_frames=n_frames, n_cameras=1, seed=11)),
        ("2 cameras 25 deg (3-D)", SynthSpec(n_frames=n_frames, n_cameras=2, camera_angle_deg=25, seed=12)),
        ("2 cameras 30 deg (3-D)", SynthSpec(n_frames=n_frames, n_cameras=2, camera_angle_deg=30, seed=13)),
        ("2 cameras 35 deg (3-D)", SynthSpec(n_frames=n_frames, n_cameras=2, camera_angle_deg=35, seed=14)),
    ]:
        d = workdir / label.split()[0] / f"{spec.camera_angle_deg:g}"
        case_path = make_case(spec, d)
        case = load_case(case_path)
        fr, T_cv = opencv_baseline(case, read_tracks(d / "tracks.csv"))
        ref = errors_vs_truth(d, fr, T_cv)
        for extra in ((), ("--smooth",)):
            out = d / ("results" + "".join(extra).replace("--", "_"))
            subprocess.run([sys.executable, "-m", "mdh_core.cli", "solve", str(case_path), "--tracks",
                            str(d / "tracks.csv"), "--out", str(out), *extra], check=True, capture_output=True)
            est = read_poses(out / "poses.csv")["head"]
            ours = errors_vs_truth(d, est.frame, est.T_car_from_body)
            rows.append((label + (" `--smooth`" if extra else ""), ours, ref))
    return rows


def speed(workdir, n_frames):
    d = workdir / "speed"
    case_path = make_case(SynthSpec(n_frames=n_frames, n_cameras=2, n_car_targets=12, n_head_targets=8,
                                    seed=21), d)
    case = load_case(case_path)
    tracks = read_tracks(d / "tracks.csv")
    t_mdh = min(_timed(lambda: solve_case(case, tracks)) for _ in range(3))
    t_cv = min(_timed(lambda: opencv_baseline(case, tracks)) for _ in range(3))
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "mdh_core.cli", "solve", str(case_path), "--tracks",
                    str(d / "tracks.csv"), "--out", str(d / "results")], check=True, capture_output=True)
    t_cli = time.perf_counter() - t0
    return len(tracks), t_mdh, t_cv, t_cli


def _timed(fn):
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--accuracy-frames", type=int, default=300)
    ap.add_argument("--workdir", type=Path, default=Path("/tmp/mdh_bench_solve"))
    args = ap.parse_args()
    print("## mdh solve: head-surface error (p95 over frames), sigma = 0.08 px, vibrating cameras, handover\n")
    print("| case | mdh p95 surface mm | OpenCV p95 surface mm | OpenCV / mdh | mdh origin RMS mm | OpenCV origin RMS mm | mdh p95 rot deg | OpenCV p95 rot deg |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for label, o, r in accuracy(args.workdir, args.accuracy_frames):
        print(f"| {label} | {o['p95_surface_mm']:.3f} | {r['p95_surface_mm']:.3f} | "
              f"{r['p95_surface_mm'] / o['p95_surface_mm']:.2f} | {o['rms_origin_mm']:.3f} | "
              f"{r['rms_origin_mm']:.3f} | {o['p95_rot_deg']:.3f} | {r['p95_rot_deg']:.3f} |")
    n_obs, t_mdh, t_cv, t_cli = speed(args.workdir, args.frames)
    print(f"\n## mdh solve speed: {args.frames} frames, 2 cameras, 20 targets ({n_obs} observations)\n")
    print("| what | seconds | ratio to OpenCV loop |")
    print("| --- | --- | --- |")
    print(f"| mdh solve_case (joint estimator), best of 3 | {t_mdh:.3f} | {t_mdh / t_cv:.2f} |")
    print(f"| OpenCV loop (SQPnP + LM, triangulatePoints + Kabsch), best of 3 | {t_cv:.3f} | 1.00 |")
    print(f"| `mdh solve` command, start-up and CSV I/O included | {t_cli:.3f} | {t_cli / t_cv:.2f} |")


if __name__ == "__main__":
    main()
