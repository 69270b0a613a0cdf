"""Benchmark of ``mdh solve``: accuracy against a plain OpenCV per-frame solution, and speed.

Usage::

    .venv/bin/python scripts/bench_solve.py [--frames 1000] [--workdir /tmp/mdh_bench_solve]

Accuracy: generated cases (numpy, exact truth) with pixel noise sigma = 0.08 px, vibrating
cameras and a head-target handover, solved through the ``mdh solve`` command; the head-surface
error is the largest displacement of any head-mesh point between the solved and the true pose,
p95 over frames. Speed: 1000 frames, 2 cameras, 20 targets (12 car + 8 head), in-process,
best of 3, against the OpenCV loop (SQPnP + LM per camera and frame, triangulation + Kabsch).

Camera model (``--camera-model smooth``, :mod:`mdh_core.solve.camera_motion`): the 1-camera 6DoF
case and variants of its camera vibration (amplitude x0.3 and x3, 150 Hz instead of 35 Hz, a
jolt: a step of 0.3 deg and 2 mm in the true camera pose from frame 150 on, injected into the
truth before the tracks are generated), per-frame vs smoothed camera: head-surface p95, camera
centre RMS error, the worst errors within 5 frames of the jolt, and the bound of any camera model:
the same per-frame body solve with the camera on its true trajectory.
"""

import argparse
import contextlib
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import trimesh

from mdh_core.geometry.transforms import invert_transform, transform_from_rotvec_xyz
from mdh_core.io.case import load_case
from mdh_core.io.tables import read_camera_poses, read_poses, read_tracks
from mdh_core.pipeline.metrics import pose_errors, surface_error_mm
from mdh_core.solve.baseline import opencv_baseline
from mdh_core.solve.solver import solve_case
from synthetic import fastcase
from synthetic.fastcase import SynthSpec, make_case

#: The jolt variant: from this frame on, the true camera pose is offset by a step (deg, mm).
JOLT_FRAME = 150
JOLT_DEG = 0.3
JOLT_MM = 2.0
#: Frames either side of the jolt whose worst errors are reported.
JOLT_WINDOW = 5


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
        for extra in ((), ("--smooth",), ("--camera-model", "smooth")):
            out = d / ("results" + "_".join(extra).replace("--", "_"))
            subprocess.run([sys.executable, "-m", "mdh_core.cli", "solve", str(case_path), "--tracks",
                            str(d / "tracks.csv"), "--out", str(out), *extra], check=True, capture_output=True)
            est = read_poses(out / "poses.csv")["head"]
            ours = errors_vs_truth(d, est.frame, est.T_car_from_body)
            rows.append((label + (f" `{' '.join(extra)}`" if extra else ""), ours, ref))
    return rows


@contextlib.contextmanager
def jolted_cameras(frame, deg, mm):
    """Make :func:`synthetic.fastcase.make_case` add a step to every true camera pose from ``frame`` on."""
    orig = fastcase.camera_poses_truth

    def with_jolt(spec, frames):
        out = orig(spec, frames)
        J = transform_from_rotvec_xyz(np.radians(deg) * np.array([[0.6, -0.8, 0.3]]), mm * np.array([[0.5, 0.7, -0.5]]))[0]
        m = np.asarray(frames) >= frame
        for T in out.values():
            T[m] = T[m] @ J
        return out

    fastcase.camera_poses_truth = with_jolt
    try:
        yield
    finally:
        fastcase.camera_poses_truth = orig


@contextlib.contextmanager
def true_camera_trajectory(case, truth_cam):
    """Make ``camera_model="smooth"`` put the camera on its true trajectory (the bound of any camera model)."""
    from mdh_core.solve import camera_motion

    orig = camera_motion.smooth_camera_track
    t_true = case.time_ms(truth_cam.frame)

    def exact(time_ms, T_cam_from_car, cov_wv):
        idx = np.searchsorted(t_true, time_ms)
        return invert_transform(truth_cam.T_car_from_body[idx]), np.zeros_like(cov_wv), {}

    camera_motion.smooth_camera_track = exact
    try:
        yield
    finally:
        camera_motion.smooth_camera_track = orig


def camera_variants(workdir, n_frames):
    """Per-frame vs smoothed camera model on the 6DoF case and variants of its camera vibration."""
    base = {"n_frames": n_frames, "n_cameras": 1, "seed": 11}
    rows = []
    for label, spec, jolt in [
        ("35 Hz, 0.05 deg / 0.3 mm (bench case)", SynthSpec(**base), False),
        ("amplitude x0.3", SynthSpec(**base, vibration_amp_deg=0.015, vibration_amp_mm=0.09), False),
        ("amplitude x3", SynthSpec(**base, vibration_amp_deg=0.15, vibration_amp_mm=0.9), False),
        ("150 Hz", SynthSpec(**base, vibration_hz=150.0), False),
        (f"jolt at frame {JOLT_FRAME} ({JOLT_DEG:g} deg, {JOLT_MM:g} mm step)", SynthSpec(**base), True),
    ]:
        d = workdir / "camera_model" / label.split()[0].replace(",", "")
        with jolted_cameras(JOLT_FRAME, JOLT_DEG, JOLT_MM) if jolt else contextlib.nullcontext():
            case_path = make_case(spec, d)
        case = load_case(case_path)
        tracks = read_tracks(d / "tracks.csv")
        fr, T_cv = opencv_baseline(case, tracks)
        ref = errors_vs_truth(d, fr, T_cv)
        truth_cam = read_camera_poses(d / "truth" / "cameras.csv")["cam_0"]
        truth = read_poses(d / "truth" / "poses.csv")["head"]
        mesh = trimesh.load(d / "meshes" / "head.ply")
        row = {"label": label, "opencv": ref["p95_surface_mm"]}
        for model in ("per_frame", "smooth", "true"):
            if model == "true":
                with true_camera_trajectory(case, truth_cam):
                    res = solve_case(case, tracks, camera_model="smooth")
            else:
                res = solve_case(case, tracks, camera_model=model)
            head, cam = res.bodies[0], res.cameras[0]
            ti = {f: i for i, f in enumerate(truth.frame)}
            surf = surface_error_mm(head.T_car_from_body, truth.T_car_from_body[[ti[f] for f in head.frame]],
                                    mesh.vertices)
            ci = {f: i for i, f in enumerate(truth_cam.frame)}
            c_err = np.linalg.norm(cam.T_car_from_body[:, :3, 3]
                                   - truth_cam.T_car_from_body[[ci[f] for f in cam.frame], :3, 3], axis=1)
            near_h = np.abs(head.frame - JOLT_FRAME) <= JOLT_WINDOW
            near_c = np.abs(cam.frame - JOLT_FRAME) <= JOLT_WINDOW
            row[model] = {"p95": np.percentile(surf, 95), "cam_rms": np.sqrt(np.mean(c_err ** 2)),
                          "near_head": surf[near_h].max() if jolt else np.nan,
                          "near_cam": c_err[near_c].max() if jolt else np.nan}
        rows.append(row)
    return rows


def speed(workdir, n_frames):
    d = workdir / "speed"
    case_path = make_case(SynthSpec(n_frames=n_frames, n_cameras=2, n_car_targets=12, n_head_targets=8,
                                    seed=21), d)
    case = load_case(case_path)
    tracks = read_tracks(d / "tracks.csv")
    t_mdh = min(_timed(lambda: solve_case(case, tracks)) for _ in range(3))
    t_cv = min(_timed(lambda: opencv_baseline(case, tracks)) for _ in range(3))
    t_smooth = _timed(lambda: solve_case(case, tracks, camera_model="smooth"))
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "mdh_core.cli", "solve", str(case_path), "--tracks",
                    str(d / "tracks.csv"), "--out", str(d / "results")], check=True, capture_output=True)
    t_cli = time.perf_counter() - t0
    return len(tracks), t_mdh, t_cv, t_cli, t_smooth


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
    print("\n## mdh solve `--camera-model smooth`: 1 camera (6DoF), camera vibration variants\n")
    print("| camera motion | per-frame p95 surface mm | smooth p95 surface mm | OpenCV p95 surface mm | "
          "smooth / OpenCV | true camera p95 surface mm (bound) | per-frame camera centre RMS mm | "
          "smooth camera centre RMS mm | "
          f"worst head / camera error within {JOLT_WINDOW} frames of the jolt, per-frame -> smooth mm |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for r in camera_variants(args.workdir, args.accuracy_frames):
        p, s = r["per_frame"], r["smooth"]
        jolt = (f"{p['near_head']:.3f} -> {s['near_head']:.3f} / {p['near_cam']:.3f} -> {s['near_cam']:.3f}"
                if np.isfinite(p["near_head"]) else "")
        print(f"| {r['label']} | {p['p95']:.3f} | {s['p95']:.3f} | {r['opencv']:.3f} | {s['p95'] / r['opencv']:.2f} | "
              f"{r['true']['p95']:.3f} | "
              f"{p['cam_rms']:.3f} | {s['cam_rms']:.3f} | {jolt} |")
    n_obs, t_mdh, t_cv, t_cli, t_smooth = speed(args.workdir, args.frames)
    print(f"\n## mdh solve speed: {args.frames} frames, 2 cameras, 20 targets ({n_obs} observations)\n")
    print("| what | seconds | ratio to OpenCV loop |")
    print("| --- | --- | --- |")
    print(f"| mdh solve_case (joint estimator), best of 3 | {t_mdh:.3f} | {t_mdh / t_cv:.2f} |")
    print(f"| mdh solve_case `camera_model=\"smooth\"`, one run | {t_smooth:.3f} | {t_smooth / t_cv:.2f} |")
    print(f"| OpenCV loop (SQPnP + LM, triangulatePoints + Kabsch), best of 3 | {t_cv:.3f} | 1.00 |")
    print(f"| `mdh solve` command, start-up and CSV I/O included | {t_cli:.3f} | {t_cli / t_cv:.2f} |")


if __name__ == "__main__":
    main()
