"""Seeding speed: ``identify_camera`` on one 1024 x 1024 frame per camera, hint-free vs hinted.

A ``synthetic.fastcase`` case (2 cameras, 12 car + 8 head quadrant targets) is generated in a
temporary folder. Per camera, best of ``--repeat`` wall-clock seconds of:

- (a) the library baseline: ``identify_camera`` with 4 car + 4 head hints from the truth (+0.7 px
  noise) -- the hinted path of ``mdh seed``;
- (b) ``identify_camera`` without hints (whole-frame candidates + pose search + the same
  measurement), and its parts: ``find_candidates`` and ``search_pose`` for the car;

each with the per-target radii in the case (as the generator writes them) and without (as for a
new case, the radius measured per target). Prints seconds, the ratios b / a and, per camera, the
hint-free time with every radius measured over the one with the radii given (same run: the
issue's 2 s a camera for a new case is this ratio times the radii-given time on an unloaded
machine, 1.1-1.3 s).
"""
import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from mdh_core.io.case import load_case
from mdh_core.io.tables import read_tracks
from mdh_core.io.video import open_video
from mdh_core.track.candidates import find_candidates
from mdh_core.track.identify import identify_camera
from mdh_core.track.pose_search import search_pose
from synthetic.fastcase import SynthSpec, make_case


#: The clock of ``best_of``: wall seconds, or with ``--clock cpu`` this process's CPU seconds (on a
#: shared machine far less affected by the other processes; the code is single-threaded with
#: OMP_NUM_THREADS=1, so unloaded they agree).
CLOCKS = {"wall": time.perf_counter, "cpu": time.process_time}
CLOCK = CLOCKS["wall"]


def best_of(f, n):
    t = []
    for _ in range(n):
        t0 = CLOCK()
        f()
        t.append(CLOCK() - t0)
    return min(t)


def hints_for(truth, cam, rng):
    m = (truth.frame == 0) & (truth.camera == cam)
    out = {}
    for prefix in ("C", "H"):
        for t, uv in [(t, uv) for t, uv in zip(truth.target[m], truth.uv_px[m]) if t.startswith(prefix)][:4]:
            out[t] = tuple(uv + rng.normal(0.0, 0.7, 2))
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--clock", choices=sorted(CLOCKS), default="wall",
                    help="wall seconds (default) or this process's CPU seconds (a loaded machine)")
    ap.add_argument("--cases", default="radii given,radii measured",
                    help="comma-separated: radii given, radii measured")
    args = ap.parse_args()
    global CLOCK
    CLOCK = CLOCKS[args.clock]
    labels = [c.strip() for c in args.cases.split(",")]
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        make_case(SynthSpec(video=True, n_frames=2), d)
        truth = read_tracks(d / "truth" / "tracks.csv")
        text = (d / "case.toml").read_text()
        (d / "noradii.toml").write_text("\n".join(ln for ln in text.splitlines()
                                                   if not ln.startswith("target_radius_px")) + "\n")
        rows = []
        for label, case_file in (("radii given", "case.toml"), ("radii measured", "noradii.toml")):
            if label not in labels:
                continue
            case = load_case(d / case_file)
            for cam in sorted(case.cameras):
                r = open_video(case.cameras[cam].video)
                img = r.read_gray(0)
                r.close()
                cal = case.cameras[cam].calibration
                hints = hints_for(truth, cam, rng)
                a = best_of(lambda: identify_camera(case, cam, img, hints=hints), args.repeat)
                b = best_of(lambda: identify_camera(case, cam, img), args.repeat)
                s = identify_camera(case, cam, img)
                cands = find_candidates(img)
                uv = np.array([(c.u, c.v) for c in cands])
                tc = best_of(lambda: find_candidates(img), args.repeat)
                ts = best_of(lambda: search_pose(uv, np.asarray(case.car_targets.xyz_mm), cal.K, cal.dist,
                                                 cal.image_size), args.repeat)
                rows.append((label, cam, a, b, tc, ts, len(s.identified), s.pose_source))
    print(f"{args.clock} seconds, best of {args.repeat}")
    print("| case | camera | hinted s (baseline) | hint-free s | ratio | candidates s | car pose search s | identified |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for label, cam, a, b, tc, ts, n, src in rows:
        print(f"| {label} | {cam} | {a:.2f} | {b:.2f} | {b / a:.2f} | {tc:.2f} | {ts:.2f} | {n} ({src['car']}) |")
    given = {cam: b for label, cam, a, b, *_ in rows if label == "radii given"}
    if not given or len(given) == len(rows):
        return
    print()
    print("| camera | hint-free s, radii given | hint-free s, radii measured | measured / given |")
    print("| --- | --- | --- | --- |")
    for label, cam, a, b, *_ in rows:
        if label == "radii measured":
            print(f"| {cam} | {given[cam]:.2f} | {b:.2f} | {b / given[cam]:.2f} |")


if __name__ == "__main__":
    main()
