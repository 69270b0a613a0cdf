"""``mdh demo --out DIR``: make the bundled default case, run the whole pipeline through the ``mdh``
command (what ``make demo`` runs; works from an installed package, outside the source tree).

The default case: two vibrating off-board cameras 30 degrees apart, a sled-like head lunge with
pitch and rebound towards a steering wheel, a head-target handover, 1000 fps. Its footage is
rendered with exact ground truth, then ``mdh run`` tracks, solves, measures and draws, and
``mdh validate`` compares every result with the truth.

Renderers: ``blender`` (default when the bpy module is installed: ``mdh synth default``, Cycles,
a few minutes) or ``numpy`` (fast, printed targets on a plain background; ``--frames`` applies).
"""

from __future__ import annotations

import importlib.util
import shutil
import subprocess
import sys
import time
from pathlib import Path

from mdh_core.errors import MdhError, MdhInputError

#: File that marks a folder as written by ``mdh demo`` (only such a folder is replaced).
MARKER = ".mdh_demo"

LOOK_AT = [("min_distance.png", "distance against time, minimum marked"),
           ("animation.gif", "the head moving relative to the static car"),
           ("overlay.mp4", "the head drawn over both camera videos"),
           ("summary.json", "minimum distance, time, uncertainty, tracking quality"),
           ("validation.json", "every error against the exact truth"),
           ("case/", "the case itself: case.toml, videos, calibrations, targets, meshes, truth/")]


def _mdh(*args):
    """Run one ``mdh`` verb in a fresh process of this Python; its wall time in s."""
    cmd = [sys.executable, "-m", "mdh_core", *map(str, args)]
    print("\n$ mdh " + " ".join(map(str, args)), flush=True)
    t0 = time.perf_counter()
    r = subprocess.run(cmd)
    if r.returncode != 0:
        raise MdhError(f"demo: 'mdh {args[0]}' failed with exit code {r.returncode}")
    return time.perf_counter() - t0


def prepare_out(out: Path):
    """Empty ``out`` if it is a previous demo's folder; refuse any other non-empty folder."""
    if out.exists():
        if not out.is_dir():
            raise MdhInputError(f"--out {out}: exists and is not a folder")
        if any(out.iterdir()):
            older_demo = (out / "summary.json").is_file() and (out / "case" / "truth").is_dir()
            if not (out / MARKER).exists() and not older_demo:
                raise MdhInputError(f"--out {out}: a non-empty folder not written by mdh demo; give a new or empty one")
            shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / MARKER).write_text("written by mdh demo; `mdh demo --out` replaces this folder\n", encoding="utf-8")


def run_demo(out, frames=150, renderer="auto"):
    t_start = time.perf_counter()
    out = Path(out)
    prepare_out(out)
    case_dir = out / "case"
    if renderer == "auto":
        renderer = "blender" if importlib.util.find_spec("bpy") else "numpy"
        if renderer == "numpy":
            print("bpy is not installed: rendering the default case with the numpy renderer")
    if renderer == "blender":
        _mdh("synth", "default", "--out", case_dir)
        case_path = case_dir / "case.toml"
    else:
        from synthetic.fastcase import SynthSpec, make_case

        print(f"rendering the default case ({frames} frames at 1000 fps, 2 cameras) into {case_dir}", flush=True)
        case_path = make_case(SynthSpec(n_frames=frames, video=True), case_dir)
    _mdh("run", case_path, "--out", out)
    _mdh("validate", case_dir, "--results", out)
    print(f"\ndemo done in {time.perf_counter() - t_start:.0f} s. Look at:")
    for name, what in LOOK_AT:
        print(f"  {out / name}  {what}")


def cmd_demo(args):
    run_demo(args.out, frames=args.frames, renderer=args.renderer)
    return 0


def add_demo_parser(sub):
    from mdh_core.cli.argtypes import positive_int

    s = sub.add_parser("demo", help="render the bundled default case and run the whole pipeline on it -> DIR")
    s.add_argument("--out", required=True, type=Path,
                   help="output folder (new or empty; a previous demo's folder is replaced)")
    s.add_argument("--frames", type=positive_int, default=150, help="frames of the numpy renderer (default 150)")
    s.add_argument("--renderer", choices=("auto", "numpy", "blender"), default="auto",
                   help="auto: Blender when the bpy module is installed, else numpy")
    s.set_defaults(func=cmd_demo)
