"""Tracker throughput: 1000 frames x 12 targets in memory (decode excluded).

Prints measurements/s of (a) a bare detector loop (the library baseline: detect() per
target per frame at the true previous position, no prediction or bookkeeping), (b) the
tracker in one process, (c) the tracker split over 2 worker processes (frames memory-mapped
from a .npy file, i.e. from the page cache, no decoding), and the ratios to (a).
"""
import argparse
import math
import sys
import tempfile
import time
from functools import partial
from pathlib import Path

import cv2
import numpy as np

from mdh_core.track.loop import track_seeded
from mdh_core.track.options import resolve_options
from mdh_core.track.seeding import seed_targets
from mdh_core.track.workers import run_jobs
from mdh_core.track.detectors import detect
from mdh_core.track.targets import add_sensor_noise, render_coverage, tilt_affine


def gaussian_blur(image, sigma_px):
    """Gaussian PSF on the pixel grid (symmetric kernel: a point-symmetric pattern stays
    point-symmetric about its exact centre, so the truth is unchanged)."""
    k = 2 * math.ceil(4 * sigma_px) + 1
    return cv2.GaussianBlur(np.asarray(image, np.float32), (k, k), sigma_px, borderType=cv2.BORDER_REFLECT)

W, H, N_TARGETS = 640, 480, 12


class ArrayReader:
    def __init__(self, frames):
        self.frames = frames
        self.image_size = (frames.shape[2], frames.shape[1])

    def __len__(self):
        return len(self.frames)

    def read_gray(self, i):
        return self.frames[i]

    def close(self):
        pass


def open_npy(path):
    return ArrayReader(np.load(path, mmap_mode="r"))


def make_sequence(n_frames, rng):
    cov = np.zeros((H, W), np.float32)
    centres = []
    for k in range(N_TARGETS):
        c = (80.3 + 160 * (k % 4) + rng.uniform(-5, 5), 100.7 + 140 * (k // 4) + rng.uniform(-5, 5))
        cov += render_coverage("quadrant", (W, H), c, 8.0, angle_deg=15 * k, affine=tilt_affine(20, 30 * k))
        centres.append(c)
    base = (230 - 210 * gaussian_blur(cov, 0.8)).astype(np.float32)
    centres = np.array(centres)
    frames = np.empty((n_frames, H, W), np.uint8)
    truth = np.empty((n_frames, N_TARGETS, 2))
    for i in range(n_frames):
        ang = 20.0 * i / n_frames
        m = cv2.getRotationMatrix2D((W / 2, H / 2), ang, 1.0)
        m[:, 2] += (0.04 * i + 3 * math.sin(i / 50), 2 * math.cos(i / 70) - 2)
        img = cv2.warpAffine(base, m, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        frames[i] = add_sensor_noise(img.astype(np.float64), 1.5, rng=rng)
        truth[i] = centres @ m[:, :2].T + m[:, 2]
    return frames, truth


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--algorithms", default="correlation_advanced,quadrant_symmetry,centre_of_gravity,correlation")
    args = ap.parse_args()
    rng = np.random.default_rng(1)
    frames, truth = make_sequence(args.frames, rng)
    reader = ArrayReader(frames)
    seeds = {f"T{k}": (0, truth[0, k] + [1.0, -0.8]) for k in range(N_TARGETS)}
    tmp = Path(tempfile.mkdtemp()) / "frames.npy"
    np.save(tmp, frames)
    print(f"{args.frames} frames {W}x{H} uint8, {N_TARGETS} quadrant targets, in memory")
    print(f"{'algorithm':<22}{'bare detect/s':>14}{'tracker 1p/s':>14}{'ratio':>7}{'tracker 2p/s':>14}{'ratio':>7}{'rms px':>8}{'rows':>7}")
    for alg in args.algorithms.split(","):
        opts1 = resolve_options({"workers": 1})
        seeded = seed_targets(reader, seeds, alg, opts1)
        # (a) bare detector loop
        models = [s.model for s in seeded]
        aff = [s.seed.affine for s in seeded]
        t0 = time.perf_counter()
        n_bare = 0
        for i in range(1, len(frames)):
            img = frames[i]
            for k in range(N_TARGETS):
                d = detect(img, truth[i - 1, k], models[k], alg, 3.0, aff[k])
                if d is not None and d.affine is not None:
                    aff[k] = d.affine
                n_bare += 1
        bare = n_bare / (time.perf_counter() - t0)
        # (b) tracker, one process
        t0 = time.perf_counter()
        tr = track_seeded(reader, seeded, alg, opts1)
        one = (len(tr) - N_TARGETS) / (time.perf_counter() - t0)
        err = tr.uv_px - truth[tr.frame, [int(t[1:]) for t in tr.target]]
        rms = math.sqrt(np.mean(np.sum(err**2, axis=1)))
        # (c) two worker processes (including their start-up)
        opts2 = resolve_options({"workers": 2})
        t0 = time.perf_counter()
        parts = run_jobs([("cam", partial(open_npy, tmp), len(frames), seeded)], alg, opts2)
        n2 = sum(len(p) for p in parts)
        two = (n2 - N_TARGETS) / (time.perf_counter() - t0)
        print(f"{alg:<22}{bare:>14.0f}{one:>14.0f}{one / bare:>7.2f}{two:>14.0f}{two / bare:>7.2f}{rms:>8.4f}{len(tr):>7}")
        sys.stdout.flush()


if __name__ == "__main__":
    main()
