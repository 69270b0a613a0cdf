"""Benchmark of the synthetic renderer: time per image and centre accuracy against samples.

For each setting (Cycles at several sample counts, and Workbench, the fast OpenGL engine that
must not be used for truth) a few frames of a scenario are rendered and every truth row is
measured with mdh_core's detectors started from the truth. Prints seconds per image, the
time ratio against Workbench (the fastest engine: the "library baseline"), and the RMS / max
error of detected vs true centres (px).

    .venv/bin/python scripts/bench_synth.py [--scenario default] [--frames 0,24,40] [--samples 4,8,16]
"""

import argparse
import dataclasses
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="default")
    ap.add_argument("--frames", default="0,24,40")
    ap.add_argument("--samples", default="4,8,16")
    ap.add_argument("--no-workbench", action="store_true")
    args = ap.parse_args()

    from synthetic.check import measure_case
    from synthetic.render import render_world
    from synthetic.scenario import load_scenario
    from synthetic.scene import build_world
    from synthetic.synth import blender_case_toml, write_case

    frames = [int(f) for f in args.frames.split(",")]
    sc = load_scenario(args.scenario)
    settings = [("CYCLES", int(s)) for s in args.samples.split(",")]
    if not args.no_workbench:
        settings.append(("BLENDER_WORKBENCH", 1))
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for engine, samples in settings:
            sc2 = dataclasses.replace(sc, render=dataclasses.replace(sc.render, engine=engine, samples=samples))
            world = build_world(sc2)
            out = Path(tmp) / f"{engine}_{samples}"
            _, radius_px = write_case(world, out)
            info = render_world(world, out / "video", frames=frames)
            (out / "case.toml").write_text(blender_case_toml(world, radius_px, True, sc2.render.format))
            acc = {alg: measure_case(out / "case.toml", algorithm=alg, frames=set(frames))
                   for alg in ("correlation_advanced", "quadrant_symmetry")}
            rows.append((engine, samples, info["seconds_per_image"], acc))
            print(f"{engine:18s} {samples:3d} spp: {info['seconds_per_image']:.2f} s/image", flush=True)
    base = next((r[2] for r in rows if r[0] == "BLENDER_WORKBENCH"), min(r[2] for r in rows))
    print(f"\nscenario {sc.name}, frames {frames}, images {sc.cameras[0].image_size} x {len(sc.cameras)} cameras")
    print(f"{'engine':18s} {'spp':>4s} {'s/image':>8s} {'x base':>7s} {'rms ca':>7s} {'max ca':>7s} {'rms qs':>7s} {'max qs':>7s} {'rows':>5s}")
    for engine, samples, spi, acc in rows:
        ca, qs = acc["correlation_advanced"], acc["quadrant_symmetry"]
        print(f"{engine:18s} {samples:4d} {spi:8.2f} {spi / base:7.2f} {ca['rms_px']:7.4f} {ca['max_px']:7.3f} "
              f"{qs['rms_px']:7.4f} {qs['max_px']:7.3f} {len(ca['err_px']):5d}")
    print("(ca = correlation_advanced, qs = quadrant_symmetry; px; base = Workbench time per image)")


if __name__ == "__main__":
    main()
