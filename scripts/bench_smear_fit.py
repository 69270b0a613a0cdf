"""Cost and accuracy of the model fit on motion-smeared targets (``detectors.SMEAR_FIT_MAX_RADII``).

A sequence of quadrant targets (radius 5 px, on white cards of 1.35 radii on a grey ground, as the
head cards of the synthetic scenes) moving at 0.6-10 px/frame with a shutter of 0.5 (smears of
0.3-5 px, 0.06-1 radii), each frame the mean of 16 exact renders over the exposure
(``targets.render_coverage``), PSF 0.7 px, sensor noise. Tracked with ``correlation_advanced``:

- ``default``: the model fit, smeared targets included below one radius of smear;
- ``first fit for smeared``: smeared targets keep the inverse-compositional fit (the baseline:
  the tracker before the smeared model fit);
- ``model_fit = false``: the inverse-compositional fit alone.

Prints CPU time (the tracking, one process, best of ``--repeat``), measurements per CPU second,
the ratio to the baseline, and the RMS / max error against the exact mid-exposure centres.

Usage::

    .venv/bin/python scripts/bench_smear_fit.py [--frames 40] [--targets 12] [--repeat 3]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without install

from mdh_core.track import detectors as D  # noqa: E402
from mdh_core.track.loop import track_camera  # noqa: E402
from mdh_core.track.targets import add_sensor_noise, render_coverage  # noqa: E402

W, H = 700, 480
RADIUS_PX = 5.0
CARD_RADII = 1.35
SHUTTER = 0.5
N_SUB = 16
PSF_PX = 0.7
WHITE, BLACK, GROUND = 220.0, 25.0, 120.0


class Frames:
    """The rendered sequence (``read_gray``, ``len``, ``image_size``), rendered once."""

    def __init__(self, n_frames, n_targets, rng):
        self.image_size = (W, H)
        cols = math.ceil(n_targets / 3)
        self.start = np.array([[40.0 + 120.0 * (k % cols), 80.0 + 140.0 * (k // cols)] for k in range(n_targets)])
        self.start += rng.random(self.start.shape)
        self.angles = 180.0 * rng.random(n_targets)
        self.n = n_frames
        self.frames = [self._render(f, rng) for f in range(n_frames)]

    def position(self, t):
        """Centres at frame time ``t`` (px): along x, speeding up from 1 to 10 px/frame over the
        sequence (the first target), 0.6 to 6 px/frame (the last)."""
        a = 9.0 / max(self.n - 1, 1)
        scale = np.linspace(1.0, 0.6, len(self.start))[:, None]
        return self.start + scale * np.array([[t + 0.5 * a * t * t, 0.0]])

    def _render(self, f, rng):
        signal = np.full((H, W), GROUND)
        half = math.ceil(CARD_RADII * RADIUS_PX) + 3
        size = 2 * half + 1
        for k in range(N_SUB):
            t = f + ((k + 0.5) / N_SUB - 0.5) * SHUTTER
            for uv, ang in zip(self.position(t), self.angles):
                iu, iv = round(uv[0]), round(uv[1])
                local = (uv[0] - iu + half, uv[1] - iv + half)
                card = render_coverage("dot", (size, size), local, CARD_RADII * RADIUS_PX, supersample=4)
                pat = render_coverage("quadrant", (size, size), local, RADIUS_PX, angle_deg=ang, supersample=4)
                sl = np.s_[iv - half:iv + half + 1, iu - half:iu + half + 1]
                signal[sl] += ((WHITE - GROUND) * card + (BLACK - WHITE) * pat) / N_SUB
        img = cv2.GaussianBlur(signal.astype(np.float32), (0, 0), PSF_PX)
        return add_sensor_noise(img, read_noise_dn=1.5, rng=rng)

    def __len__(self):
        return self.n

    def read_gray(self, i):
        return self.frames[i]


def run(frames, label):
    seeds = {f"T{k}": (0, tuple(frames.position(0.0)[k] + [0.4, -0.3])) for k in range(len(frames.start))}
    opts = {"workers": 1, "target_kind": "quadrant", "target_radius_px": RADIUS_PX, "shutter_fraction": SHUTTER,
            "model_fit": label != "model_fit = false"}
    saved = D.SMEAR_FIT_MAX_RADII
    D.SMEAR_FIT_MAX_RADII = 0.0 if label == "first fit for smeared" else saved
    try:
        t0 = time.process_time()
        tr = track_camera(frames, seeds, "correlation_advanced", opts)
        cpu = time.process_time() - t0
    finally:
        D.SMEAR_FIT_MAX_RADII = saved
    ids = list(seeds)
    err = np.array([np.hypot(*(tr.uv_px[i] - frames.position(float(tr.frame[i]))[ids.index(tr.target[i])]))
                    for i in range(len(tr))])
    return cpu, len(tr), err


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--targets", type=int, default=12)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    frames = Frames(args.frames, args.targets, np.random.default_rng(5))
    speeds = [np.linalg.norm(frames.position(f + 0.05) - frames.position(f - 0.05), axis=1).max() / 0.1
              for f in (0, args.frames - 1)]
    print(f"{args.targets} targets x {args.frames} frames, fastest target {speeds[0]:.1f} -> {speeds[1]:.1f} px/frame, "
          f"shutter {SHUTTER}")
    labels = ("first fit for smeared", "default", "model_fit = false")
    best = {}
    for _ in range(args.repeat):
        for label in labels:
            cpu, n, err = run(frames, label)
            if label not in best or cpu < best[label][0]:
                best[label] = (cpu, n, err)
    base = best[labels[0]][1] / best[labels[0]][0]
    print("| tracking | CPU s | measurements / CPU s | ratio to first fit for smeared | rows | RMS px | max px |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for label in labels:
        cpu, n, err = best[label]
        print(f"| {label} | {cpu:.2f} | {n / cpu:.0f} | {n / cpu / base:.2f} | {n} | "
              f"{math.sqrt(np.mean(err ** 2)):.4f} | {err.max():.4f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
