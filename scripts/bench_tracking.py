"""Benchmark of the subpixel target centre detectors (the paper's Table 1, measured).

Part 1, accuracy: crash-like targets rendered with exact subpixel centres
(mdh_core.track.targets: supersampled area integration), quadrant discs and dots of radius
8-15 px, any rotation, tilted up to 60 degrees about a random axis, 12-bit data. Three
conditions: ideal (no blur, no noise; 12-bit quantisation only), blurred (Gaussian PSF
sigma 0.7 px), and blurred with realistic sensor noise (photon shot noise at 4 e-/DN and
4 DN read noise; black 240 DN, white 3000 DN, so about 1 % noise on white). Each
detector starts 1.5 px from the truth (search radius 3 px) with the previous frame's
local affine known to within 5 degrees and 5 %, as in tracking; rendered frontal
templates. Printed: RMS centre error in % of a pixel, next to the paper's Table 1 and
OpenCV's cornerSubPix started AT the truth (window half-size chosen per target so that it
stays inside the disc, see docs/benchmarks_tracking.md).

Part 2, speed: 1000 frames x 12 moving, rotating, tilting targets (512 x 512, 12-bit,
noise as above), tracked with a constant-velocity prediction and the previous affine;
templates cut from frame 0. Only the detector calls are timed (rendering excluded).
Printed: measurements per second per algorithm, RMS error of the tracked sequence, and
the time ratio to an OpenCV matchTemplate (TM_CCOEFF_NORMED + minMaxLoc) baseline on the
same windows.

Run: .venv/bin/python scripts/bench_tracking.py [--quick]
"""

from __future__ import annotations

import argparse
import math
import os
import time

import cv2
import numpy as np

from mdh_core.track.detectors import ALGORITHMS, TargetModel, detect, make_template, model_template, template_size_px
from mdh_core.track.targets import add_sensor_noise, render_coverage, tilt_affine, view_matrix

PAPER_PCT = {"correlation": "50", "centre_of_gravity": "20", "quadrant_symmetry": "10",
             "correlation_advanced": "1", "cornerSubPix (at truth)": "-"}
BLACK_DN, WHITE_DN = 240.0, 3000.0
E_PER_DN, READ_DN = 4.0, 4.0
BLUR_PX = 0.7
CONDITIONS = {"ideal": (0.0, False), "blur 0.7": (BLUR_PX, False), "blur 0.7 + noise": (BLUR_PX, True)}
GUESS_OFFSET_PX = 1.5
SEARCH_RADIUS_PX = 3.0


def render_patch(kind, size, centre, radius, angle, affine, blur, noisy, rng, supersample=8):
    """12-bit uint16 image of one target (see mdh_core.track.targets)."""
    cov = render_coverage(kind, (size, size), centre, radius, angle, affine, supersample, blur)
    sig = WHITE_DN + (BLACK_DN - WHITE_DN) * cov.astype(np.float64)
    return add_sensor_noise(sig, READ_DN if noisy else 0.0, E_PER_DN if noisy else None, np.uint16, rng)


def corner_subpix_at_truth(img, c, radius, m):
    """cv2.cornerSubPix started at the true centre; window half-size kept inside the disc."""
    s_min = np.linalg.svd(m, compute_uv=False)[1]
    w = int(np.clip(math.floor(0.55 * radius * s_min), 2, 5))
    pts = np.array([[c]], np.float32)
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 100, 1e-4)
    out = cv2.cornerSubPix(img.astype(np.float32), pts, (w, w), (-1, -1), crit)
    return out[0, 0].astype(np.float64)


def accuracy(n_per_cell, rng):
    """errors[(kind, condition, algorithm)] -> (n, 2) errors px, and failure counts."""
    errors, fails = {}, {}
    models = {}
    size = 81
    for kind in ("quadrant", "dot"):
        for cond, (blur, noisy) in CONDITIONS.items():
            for k in range(n_per_cell):
                r = float(rng.uniform(8.0, 15.0))
                r = round(r * 2) / 2                       # a few distinct radii: cached templates
                c = np.array([size // 2 + rng.random(), size // 2 + rng.random()])
                ang = float(rng.uniform(0, 360)) if kind == "quadrant" else 0.0
                aff = tilt_affine(rng.uniform(0, 60), rng.uniform(0, 180))
                m = view_matrix(ang, aff)
                img = render_patch(kind, size, c, r, ang, aff, blur, noisy, rng)
                m_prev = view_matrix(rng.uniform(-5, 5)) @ m * rng.uniform(0.95, 1.05)
                th = rng.uniform(0, 2 * np.pi)
                guess = c + GUESS_OFFSET_PX * np.array([math.cos(th), math.sin(th)])
                model = models.setdefault((kind, r), TargetModel(kind, r))
                for alg in ALGORITHMS:
                    d = detect(img, guess, model, alg, search_radius_px=SEARCH_RADIUS_PX, prev_affine=m_prev)
                    key = (kind, cond, alg)
                    if d is None:
                        fails[key] = fails.get(key, 0) + 1
                    else:
                        errors.setdefault(key, []).append((d.u - c[0], d.v - c[1]))
                if kind == "quadrant":
                    key = (kind, cond, "cornerSubPix (at truth)")
                    errors.setdefault(key, []).append(tuple(corner_subpix_at_truth(img, c, r, m) - c))
    return {k: np.array(v) for k, v in errors.items()}, fails


def rms_pct(e):
    return 100.0 * math.sqrt(float(np.mean(np.sum(e ** 2, axis=1)))) if len(e) else float("nan")


def print_accuracy(errors, fails, n):
    algs = list(ALGORITHMS) + ["cornerSubPix (at truth)"]
    conds = list(CONDITIONS)
    print(f"\n### Centre accuracy: RMS error in % of a pixel ({n} targets per cell; failures in brackets)\n")
    head = "| algorithm | paper Table 1 | " + " | ".join(f"quadrant: {c}" for c in conds) + " | " + \
        " | ".join(f"dot: {c}" for c in conds) + " |"
    print(head)
    print("|" + " --- |" * (2 + 2 * len(conds)))
    for alg in algs:
        cells = []
        for kind in ("quadrant", "dot"):
            for cond in conds:
                e = errors.get((kind, cond, alg))
                if e is None:
                    cells.append("n/a")
                    continue
                f = fails.get((kind, cond, alg), 0)
                cells.append(f"{rms_pct(e):.2f}" + (f" ({f})" if f else ""))
        print(f"| {alg} | {PAPER_PCT[alg]} | " + " | ".join(cells) + " |")
    print("\n95th percentile of |error| in % of a pixel:\n")
    print("| algorithm | " + " | ".join(f"quadrant: {c}" for c in conds) + " | " +
          " | ".join(f"dot: {c}" for c in conds) + " |")
    print("|" + " --- |" * (1 + 2 * len(conds)))
    for alg in algs:
        cells = []
        for kind in ("quadrant", "dot"):
            for cond in conds:
                e = errors.get((kind, cond, alg))
                cells.append("n/a" if e is None else f"{100 * np.percentile(np.hypot(e[:, 0], e[:, 1]), 95):.2f}")
        print(f"| {alg} | " + " | ".join(cells) + " |")


def sequence_truth(n_frames, n_targets, rng):
    """Smooth trajectories: centre (F, T, 2) px, 2x2 view matrices (F, T, 2, 2), radii, kinds."""
    t = np.arange(n_frames)[:, None]
    grid = np.array([(80 + 117 * (i % 4), 110 + 145 * (i // 4)) for i in range(n_targets)], float)
    amp = rng.uniform(15, 30, (n_targets, 2))
    period = rng.uniform(120, 200, (n_targets, 2))
    phase = rng.uniform(0, 2 * np.pi, (n_targets, 2))
    uv = grid[None] + amp[None] * np.sin(2 * np.pi * t[..., None] / period[None] + phase[None])
    ang = rng.uniform(0, 90, n_targets)[None] + 25 * np.sin(2 * np.pi * t / rng.uniform(150, 250, n_targets))
    tilt = 25 + 25 * np.sin(2 * np.pi * t / rng.uniform(150, 250, n_targets) + rng.uniform(0, 6, n_targets))
    axis = rng.uniform(0, 180, n_targets)
    mats = np.array([[view_matrix(ang[f, i], tilt_affine(tilt[f, i], axis[i])) for i in range(n_targets)]
                     for f in range(n_frames)])
    radii = rng.choice([8.0, 10.0, 12.0, 15.0], n_targets)
    kinds = ["quadrant" if i % 3 else "dot" for i in range(n_targets)]
    return uv, mats, radii, kinds


def render_frame(uv, mats, radii, kinds, rng, size=(512, 512)):
    """One 12-bit frame: targets pasted as patches, blurred, noised."""
    cov = np.zeros((size[1], size[0]), np.float32)
    for (u, v), m, r, kind in zip(uv, mats, radii, kinds):
        half = int(r * 1.6) + 6
        iu, iv = int(round(u)), int(round(v))
        cov[iv - half:iv + half + 1, iu - half:iu + half + 1] = render_coverage(
            kind, (2 * half + 1, 2 * half + 1), (u - iu + half, v - iv + half), r, affine=m, supersample=4,
            blur_sigma_px=BLUR_PX)
    sig = WHITE_DN + (BLACK_DN - WHITE_DN) * cov.astype(np.float64)
    return add_sensor_noise(sig, READ_DN, E_PER_DN, np.uint16, rng)


def speed(n_frames, n_unique, rng):
    """Track n_frames (ping-pong over n_unique rendered frames) with every algorithm."""
    n_t = 12
    uv, mats, radii, kinds = sequence_truth(n_unique, n_t, rng)
    t0 = time.perf_counter()
    frames = [render_frame(uv[f], mats[f], radii, kinds, rng) for f in range(n_unique)]
    t_render = time.perf_counter() - t0
    cycle = list(range(n_unique)) + list(range(n_unique - 2, 0, -1))
    order = [cycle[i % len(cycle)] for i in range(n_frames)]
    # Seeds: a click 1.5 px off, refined by point symmetry; templates cut from frame 0.
    models = []
    for i in range(n_t):
        seed = uv[0, i] + np.array([1.0, -1.1])
        d = detect(frames[0], seed, TargetModel(kinds[i], radii[i]), "quadrant_symmetry")
        tmpl = make_template(frames[0], (d.u, d.v), template_size_px(radii[i]))
        models.append(TargetModel(kinds[i], float(radii[i]), template=tmpl))
    results = {}
    for alg in ALGORITHMS:
        pos = [np.array(uv[0, i]) for i in range(n_t)]     # tracker state: last and previous centre
        prev = [p.copy() for p in pos]
        aff = [None] * n_t
        err, lost, t_det, cpu_det = [], 0, 0.0, 0.0
        for f in order[1:]:
            img = frames[f]
            guesses = [2 * pos[i] - prev[i] for i in range(n_t)]
            t0, c0 = time.perf_counter(), time.process_time()
            dets = [detect(img, guesses[i], models[i], alg, search_radius_px=SEARCH_RADIUS_PX, prev_affine=aff[i])
                    for i in range(n_t)]
            t_det += time.perf_counter() - t0
            cpu_det += time.process_time() - c0
            for i, d in enumerate(dets):
                if d is None:                                # re-acquire from the truth (counted)
                    lost += 1
                    prev[i] = pos[i] = uv[f, i].copy()
                    continue
                prev[i], pos[i] = pos[i], np.array([d.u, d.v])
                if d.affine is not None:
                    aff[i] = d.affine
                err.append(pos[i] - uv[f, i])
        results[alg] = (t_det, cpu_det, len(order[1:]) * n_t, np.array(err), lost)
    # Baseline: OpenCV matchTemplate on the same windows (cut + float32 + match + minMaxLoc).
    t_mt, cpu_mt, n_mt = 0.0, 0.0, 0
    r_s = math.ceil(SEARCH_RADIUS_PX)
    for f in order[1:]:
        img = frames[f]
        t0, c0 = time.perf_counter(), time.process_time()
        for i in range(n_t):
            tm = model_template(models[i])
            h = tm.shape[0] // 2 + r_s + 1
            iu, iv = int(round(uv[f, i, 0])), int(round(uv[f, i, 1]))
            win = img[iv - h:iv + h + 1, iu - h:iu + h + 1].astype(np.float32)
            cv2.minMaxLoc(cv2.matchTemplate(win, tm, cv2.TM_CCOEFF_NORMED))
        t_mt += time.perf_counter() - t0
        cpu_mt += time.process_time() - c0
        n_mt += n_t
    return results, (t_mt, cpu_mt, n_mt), t_render


def print_speed(results, baseline, n_frames):
    t_mt, cpu_mt, n_mt = baseline
    print(f"\n### Speed: {n_frames} frames x 12 targets (512x512, 12-bit), detector calls only\n")
    print("| algorithm | wall s | measurements/s (wall) | CPU s | measurements/s (CPU) | "
          "x matchTemplate (CPU) | tracked RMS error % px | lost |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for alg, (t, cpu, n, e, lost) in results.items():
        print(f"| {alg} | {t:.2f} | {n / t:.0f} | {cpu:.2f} | {n / cpu:.0f} | {(cpu / n) / (cpu_mt / n_mt):.1f} | "
              f"{rms_pct(e):.2f} | {lost} |")
    print(f"| OpenCV matchTemplate (baseline, integer peak) | {t_mt:.2f} | {n_mt / t_mt:.0f} | {cpu_mt:.2f} | "
          f"{n_mt / cpu_mt:.0f} | 1.0 | - | - |")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer samples (a smoke run)")
    ap.add_argument("--seed", type=int, default=20240607)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    n_acc, n_frames, n_unique = (40, 100, 50) if args.quick else (300, 1000, 200)
    t0 = time.perf_counter()
    errors, fails = accuracy(n_acc, rng)
    t_acc = time.perf_counter() - t0
    print_accuracy(errors, fails, n_acc)
    results, baseline, t_render = speed(n_frames, n_unique, rng)
    print_speed(results, baseline, n_frames)
    print(f"\n(1-min load average at the end: {os.getloadavg()[0]:.1f}; accuracy part {t_acc:.0f} s; speed part rendered {n_unique} frames in {t_render:.0f} s, "
          f"played back and forth to {n_frames} frames; cv2 threads: {cv2.getNumThreads()}; "
          f"total {time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
