"""Tracking time with scale tracking on against off (``[tracking] scale_tracking``, issue 15).

Six quadrant targets on light cards (320 x 240, 8-bit, blur 0.8 px, noise 1.5 DN) move, turn and
shrink by 20 % over 60 frames, so the ladder (``mdh_core.track.scale``) switches rungs; both
settings track the same frames in one process, alternated, best of ``--repeats``. Prints the
times, the ratio on / off and each setting's RMS error against the exact centres.

Run: ``PYTHONPATH=. .venv/bin/python scripts/bench_scale_tracking.py [--repeats 4]``
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without install

from mdh_core.track.loop import track_camera
from mdh_core.track.targets import add_sensor_noise, render_coverage, tilt_affine

W, H, N_FRAMES = 320, 240, 60
STARTS = [(50.3, 50.7, 7.0), (150.2, 60.4, 6.0), (250.1, 55.5, 8.0), (60.6, 170.2, 5.5), (160.4, 160.8, 6.5),
          (250.2, 175.9, 7.5)]                                    # (u, v, radius px) in frame 0


class Frames:
    """An in-memory reader (``len``, ``image_size``, ``read_gray``)."""

    def __init__(self, frames):
        self.frames = frames
        self.image_size = (W, H)

    def __len__(self):
        return len(self.frames)

    def read_gray(self, i):
        return self.frames[i]


def sequence():
    """(frames, {target: exact centres (F, 2) px})."""
    rng = np.random.default_rng(0)
    t = np.arange(N_FRAMES)
    truth = {f"T{j}": np.column_stack([u + 0.5 * t, v + 0.2 * t]) for j, (u, v, _) in enumerate(STARTS)}
    frames = []
    for i in range(N_FRAMES):
        shrink = 1.0 - 0.2 * i / (N_FRAMES - 1)
        card = np.zeros((H, W), np.float32)
        quad = np.zeros((H, W), np.float32)
        for j, (_, _, r) in enumerate(STARTS):
            aff = tilt_affine(20.0, 30.0 * j)
            uv = truth[f"T{j}"][i]
            card += render_coverage("dot", (W, H), uv, 1.6 * r * shrink, affine=aff, supersample=4)
            quad += render_coverage("quadrant", (W, H), uv, r * shrink, angle_deg=10.0 * j + 0.3 * i, affine=aff,
                                    supersample=4)
        signal = 60.0 + 165.0 * card - 205.0 * quad
        k = 2 * math.ceil(4 * 0.8) + 1
        frames.append(add_sensor_noise(cv2.GaussianBlur(signal, (k, k), 0.8).astype(float), 1.5, rng=rng))
    return frames, truth


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=4)
    args = ap.parse_args()
    frames, truth = sequence()
    seeds = {tid: (0, uv[0] + [0.4, -0.3]) for tid, uv in truth.items()}
    best, rms = {False: math.inf, True: math.inf}, {}
    for _ in range(args.repeats):
        for on in (False, True):
            t0 = time.perf_counter()
            tr = track_camera(Frames(frames), seeds, "correlation_advanced",
                              {"workers": 1, "target_radius_px": 6.5, "scale_tracking": on})
            best[on] = min(best[on], time.perf_counter() - t0)
            err = [np.hypot(*(tr.uv_px[tr.target == tid] - truth[tid][tr.frame[tr.target == tid]]).T)
                   for tid in truth]
            rms[on] = (math.sqrt(np.mean(np.concatenate(err) ** 2)), len(tr.frame))
    print(f"load {' '.join(f'{x:.2f}' for x in os.getloadavg())}; {len(seeds)} targets x {N_FRAMES} frames, "
          f"best of {args.repeats}")
    for on in (False, True):
        print(f"scale_tracking = {str(on).lower():5s}: {best[on]:.3f} s, RMS {rms[on][0]:.4f} px, {rms[on][1]} rows")
    print(f"on / off: {best[True] / best[False]:.3f}")


if __name__ == "__main__":
    main()
