"""Time the heat map's k-d tree tiers (``mdh_core.distance.heatmap.TIER_*``) on a case's own head and poses.

Usage::

    PYTHONPATH=. .venv/bin/python scripts/bench_heat_tiers.py CASE POSES [--frames 0,10,20,26] [--repeat 2]

Compares, in the same run, the tier settings before the 250 mm colour scale (12/3 mm cubes,
limits 150/60 mm), one 3 mm tier up to 250 mm, and the default (12/6/3 mm cubes, limits
250/150/60 mm): best time per frame of ``--repeat`` runs, each tier's bound (``cover_mm``, mm) and
the share of vertices under 250 mm. Prints the load average.
"""

import argparse
import os
import sys
import time

import numpy as np

import mdh_core.distance.heatmap as hm
from mdh_core.io.case import load_case
from mdh_core.io.mesh import load_mesh_mm
from mdh_core.io.tables import read_poses

CONFIGS = {"before (12,3)/(150,60)": ((12.0, 3.0), (150.0, 60.0)),
           "3 mm tier to 250 (12,3)/(250,60)": ((12.0, 3.0), (250.0, 60.0)),
           "default (12,6,3)/(250,150,60)": ((12.0, 6.0, 3.0), (250.0, 150.0, 60.0))}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("case")
    ap.add_argument("poses")
    ap.add_argument("--body", default="head")
    ap.add_argument("--frames", default="0,10,20,26")
    ap.add_argument("--repeat", type=int, default=2)
    args = ap.parse_args(argv)
    case = load_case(args.case)
    tr = read_poses(args.poses)[args.body]
    T = tr.T_car_from_body[np.isin(tr.frame, [int(f) for f in args.frames.split(",")])]
    v = np.asarray(load_mesh_mm(case.bodies[args.body].mesh, args.body).vertices, float)
    objs = {n: load_mesh_mm(o.mesh, n) for n, o in case.objects.items()}
    best = {}
    saved = hm.TIER_CELLS_MM, hm.TIER_BELOW_MM
    try:
        for rep in range(args.repeat):
            for name, (cells, below) in CONFIGS.items():
                hm.TIER_CELLS_MM, hm.TIER_BELOW_MM = cells, below
                field = hm.VertexDistanceField(objs)
                t0 = time.perf_counter()
                d = field.query(v, T)
                dt = (time.perf_counter() - t0) / len(T)
                best[name] = min(best.get(name, np.inf), dt)
                if rep == 0:
                    print(f"{name}: cover_mm {np.round(field.cover_mm, 2).tolist()}, "
                          f"under 250 mm {100 * float((d < 250).mean()):.1f} %", flush=True)
    finally:
        hm.TIER_CELLS_MM, hm.TIER_BELOW_MM = saved
    base = best["before (12,3)/(150,60)"]
    for name, dt in best.items():
        print(f"{name}: {dt:.2f} s a frame ({dt / base:.1f}x), {len(v)} vertices, {len(T)} frames")
    print(f"load average {os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
