"""`make demo`: make the bundled default case, run the whole pipeline through the `mdh` command.

The default case: two vibrating off-board cameras 30 degrees apart, a sled-like head lunge with
pitch and rebound towards a steering wheel, a head-target handover, 1000 fps. Its footage is
rendered with exact ground truth, then `mdh run` tracks, solves, measures and draws, and
`mdh validate` compares every result with the truth.

Renderers: ``blender`` (default when the bpy module is installed: `mdh synth default`, Cycles,
a few minutes) or ``numpy`` (fast, printed targets on a plain background; ``--frames`` applies).
"""

import argparse
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def mdh(*args):
    cmd = [sys.executable, "-m", "mdh_core.cli", *map(str, args)]
    print("\n$ mdh " + " ".join(map(str, args)), flush=True)
    t0 = time.perf_counter()
    r = subprocess.run(cmd)
    if r.returncode != 0:
        sys.exit(f"demo: 'mdh {args[0]}' failed with exit code {r.returncode}")
    return time.perf_counter() - t0


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "results")
    ap.add_argument("--frames", type=int, default=150)
    ap.add_argument("--renderer", choices=("auto", "numpy", "blender"), default="auto",
                    help="auto: Blender when the bpy module is installed, else numpy")
    args = ap.parse_args()
    sys.path.insert(0, str(ROOT))
    t_start = time.perf_counter()
    out = args.out
    if out.exists():
        shutil.rmtree(out)
    case_dir = out / "case"
    if args.renderer == "auto":
        import importlib.util
        args.renderer = "blender" if importlib.util.find_spec("bpy") else "numpy"
        if args.renderer == "numpy":
            print("bpy is not installed: rendering the default case with the numpy renderer")
    if args.renderer == "blender":
        mdh("synth", ROOT / "synthetic" / "scenarios" / "default.toml", "--out", case_dir)
        case_path = case_dir / "case.toml"
    else:
        from synthetic.fastcase import SynthSpec, make_case

        print(f"rendering the default case ({args.frames} frames at 1000 fps, 2 cameras) into {case_dir}",
              flush=True)
        case_path = make_case(SynthSpec(n_frames=args.frames, video=True), case_dir)
    mdh("run", case_path, "--out", out)
    mdh("validate", case_dir, "--results", out)
    print(f"\ndemo done in {time.perf_counter() - t_start:.0f} s. Look at:")
    for name, what in [("min_distance.png", "distance against time, minimum marked"),
                       ("animation.gif", "the head moving relative to the static car"),
                       ("overlay.mp4", "the head drawn over both camera videos"),
                       ("summary.json", "minimum distance, time, uncertainty, tracking quality"),
                       ("validation.json", "every error against the exact truth"),
                       ("case/", "the case itself: case.toml, videos, calibrations, targets, meshes, truth/")]:
        print(f"  {out / name}  {what}")


if __name__ == "__main__":
    main()
