"""Render time of the crash-test scenarios against the default scenario, at a chosen image size.

For each scenario a few frames of every camera are rendered (Cycles, the scenario's settings);
the image size is scaled (K with it, so the view is the same). Prints the truth time, the Blender
set-up time, seconds per image, the ratio to the ``default`` scenario measured in the same run
(the baseline: the machine's load changes from minute to minute) and the whole scenario's
estimated time (truth + set-up + images x seconds per image).

    .venv/bin/python scripts/bench_synth_crash.py [--size 512] [--frames 0,20,40] [--scenarios crash_hard,...]
"""

import argparse
import dataclasses
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def scaled(sc, size):
    """The scenario with every camera's longer side ``size`` px (K scaled, pixel centres kept)."""
    cams = []
    for c in sc.cameras:
        k = size / max(c.image_size)
        K = np.array(c.K, float)
        K[0, 0] *= k
        K[1, 1] *= k
        K[0, 2] = (K[0, 2] + 0.5) * k - 0.5
        K[1, 2] = (K[1, 2] + 0.5) * k - 0.5
        cams.append(dataclasses.replace(c, K=K, image_size=(round(c.image_size[0] * k), round(c.image_size[1] * k))))
    return dataclasses.replace(sc, cameras=tuple(cams))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", default="default,crash_hard,far_side,onboard_hard")
    ap.add_argument("--frames", default="0,20,36")
    ap.add_argument("--size", type=int, default=512)
    args = ap.parse_args()

    from synthetic.render import render_world
    from synthetic.scenario import load_scenario
    from synthetic.scene import build_world, truth_tracks

    frames = [int(f) for f in args.frames.split(",")]
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench_crash_") as tmp:
        for name in args.scenarios.split(","):
            sc = scaled(load_scenario(name), args.size)
            t0 = time.perf_counter()
            world = build_world(sc)
            truth_tracks(world)
            t_truth = time.perf_counter() - t0
            fr = [f for f in frames if f < sc.n_frames]
            info = render_world(world, Path(tmp) / name, frames=fr)
            n_img = sc.n_frames * len(sc.cameras)
            est = t_truth + info["setup_s"] + n_img * info["seconds_per_image"]
            rows.append((name, sc.cameras[0].image_size, len(sc.cameras), t_truth, info["setup_s"],
                         info["seconds_per_image"], n_img, est))
            print(f"{name}: {info['seconds_per_image']:.2f} s/image", flush=True)
    base = next((r[5] for r in rows if r[0] == "default"), rows[0][5])
    load = os.getloadavg()
    print(f"\nframes {frames}, longer side {args.size} px, load average {load[0]:.1f} {load[1]:.1f} {load[2]:.1f}")
    print(f"{'scenario':14s} {'size':>10s} {'cams':>4s} {'truth s':>8s} {'setup s':>8s} {'s/image':>8s} "
          f"{'x default':>9s} {'images':>6s} {'est. total s':>12s}")
    for name, size, nc, tt, ts, spi, n, est in rows:
        print(f"{name:14s} {size[0]:>4d}x{size[1]:<5d} {nc:4d} {tt:8.1f} {ts:8.1f} {spi:8.2f} {spi / base:9.2f} "
              f"{n:6d} {est:12.0f}")


if __name__ == "__main__":
    main()
