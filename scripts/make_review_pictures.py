"""Render the review movie's frames at the minimum (docs/img/review_min_<preset>.jpg) and time them.

Usage::

    PYTHONPATH=.:blender_addon .venv/bin/python scripts/make_review_pictures.py CASE RESULTS \
        [--out docs/img] [--presets hold,orbit,camera,review] [--engine CYCLES] [--samples 16]

For each preset the scene ``MDH review`` is built once (``mdh_blender.review.build_review``, as
``mdh blender RESULTS --preset P`` does) and one output frame at the minimum is rendered at
1280 x 720: ``camera`` its frame of the minimum, ``hold`` the last frame of its still,
``orbit`` the frame 98/120 of the turn (66 deg from the real camera's side towards the front:
the face, where the head comes closest), ``review`` the frame 108/120 of its orbit (36 deg
towards the front). The PNG is
written as a JPEG (quality 90). Prints the render time per frame (the scene's build excluded)
and the load average.
RESULTS must hold the full ``head_vertex_distance.npz`` (``mdh heatmap RESULTS --case CASE``).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import cv2

#: Which output frame of the shots at the minimum each preset's picture shows.
SHOT_OF_PRESET = {"review": "orbit", "camera": "camera", "hold": "hold", "orbit": "orbit"}


def frame_at_minimum(preset, case_frames, shots, f_min):
    """Output frame shown for ``preset`` (see the module docstring)."""
    js = [j for j in range(len(case_frames)) if case_frames[j] == f_min and shots[j] == SHOT_OF_PRESET[preset]]
    if preset == "orbit":
        return js[len(js) * 98 // 120]
    if preset == "review":
        return js[len(js) * 108 // 120]
    return js[-1] if preset == "hold" else js[0]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("case")
    ap.add_argument("results")
    ap.add_argument("--out", default="docs/img")
    ap.add_argument("--presets", default="hold,orbit,camera,review")
    ap.add_argument("--engine", default="CYCLES", choices=("CYCLES", "EEVEE", "WORKBENCH"))
    ap.add_argument("--samples", type=int, default=16)
    args = ap.parse_args(argv)
    os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="mdh_review_pictures_"))
    from synthetic.overlay import ensure_addon

    bpy = ensure_addon()
    from mdh_blender import review

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for preset in args.presets.split(","):
        bpy.ops.wm.read_homefile(use_empty=True)
        t0 = time.perf_counter()
        sc = review.build_review(args.case, args.results, preset, None, (1280, 720))
        build_s = time.perf_counter() - t0
        j = frame_at_minimum(preset, list(sc["mdh_review_case_frames"]), sc["mdh_review_shots"].split("\n"),
                             sc["mdh_min_frame"])
        sc.frame_start = sc.frame_end = j
        with tempfile.TemporaryDirectory(prefix="mdh_review_pictures_") as tmp:
            review.render_review(sc, Path(tmp) / "frames", args.engine, args.samples)
            img = cv2.imread(str(Path(tmp) / "frames" / f"frame_{j:06d}.png"))
        path = out / f"review_min_{preset}.jpg"
        cv2.imwrite(str(path), img, [cv2.IMWRITE_JPEG_QUALITY, 90])
        print(f"{preset}: output frame {j} of {len(sc['mdh_review_case_frames'])}, build {build_s:.1f} s, "
              f"render {sc['mdh_render_s']:.1f} s ({args.engine}, {args.samples} samples), "
              f"load average {os.getloadavg()[0]:.1f}; wrote {path} ({path.stat().st_size // 1024} kB)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
