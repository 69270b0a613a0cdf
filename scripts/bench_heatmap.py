"""Speed of the head's per-vertex distances (mdh_core.distance.heatmap) against trimesh's exact
``closest_point`` (the library baseline), on the default synthetic case's head and wheel.

Usage: ``python scripts/bench_heatmap.py [--frames 20] [--baseline-vertices 1000]``

The head (10242 vertices) is subdivided to 41k and 164k vertices; frames are spread over the
whole test (far frames, where the head is on the wheel's axis, are the slow ones). Prints the
seconds per frame, vertices per second, the projection to 200k vertices x 1000 frames, and the
ratio to trimesh per vertex (trimesh is timed on a subset of vertices and frames), and the same
queries without the body-side coherence (``coherence_cell_mm = 0``) for the speed-up.
"""

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import trimesh

from mdh_core.distance.heatmap import VertexDistanceField
from mdh_core.io.case import load_case
from mdh_core.io.mesh import load_mesh_mm
from mdh_core.io.tables import read_poses
from synthetic.fastcase import SynthSpec, make_case


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--baseline-vertices", type=int, default=1000)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        case_path = make_case(SynthSpec(), Path(tmp) / "case")
        case = load_case(case_path)
        poses = read_poses(Path(tmp) / "case" / "truth" / "poses.csv")["head"]
        head = load_mesh_mm(case.bodies["head"].mesh)
        wheel = load_mesh_mm(case.objects["steering_wheel"].mesh)
    idx = np.linspace(0, len(poses) - 1, args.frames).astype(int)
    T = poses.T_car_from_body[idx]
    t0 = time.perf_counter()
    field = VertexDistanceField({"steering_wheel": wheel})
    print(f"field: {len(field.samples_car_mm)} samples, built in {time.perf_counter() - t0:.2f} s")
    v = np.asarray(head.vertices)
    f = np.asarray(head.faces)
    meshes = [(v, f)]
    for _ in range(2):
        v, f = trimesh.remesh.subdivide(v, f)
        meshes.append((v, f))
    per_vertex = {}
    cell = field.coherence_cell_mm
    for v, f in meshes:
        best = {}
        for c in (0.0, cell):  # without, then with the body-side coherence, in the same run
            field.coherence_cell_mm = c
            best[c] = np.inf
            for _ in range(2):
                t0 = time.perf_counter()
                field.query(v, T)
                best[c] = min(best[c], time.perf_counter() - t0)
        per_vertex[len(v)] = best[cell] / (len(T) * len(v))
        print(f"{len(v):7d} vertices: {best[cell] / len(T):.3f} s a frame, {len(v) * len(T) / best[cell]:,.0f} vertices/s; "
              f"200k x 1000 frames: {per_vertex[len(v)] * 2e8 / 60:.1f} min; without the coherence "
              f"{best[0.0] / len(T):.3f} s a frame ({best[0.0] / best[cell]:.2f}x)")
    # baseline: trimesh's exact closest point (rtree candidates) on a subset
    sub = meshes[0][0][:: max(1, len(meshes[0][0]) // args.baseline_vertices)]
    pq = trimesh.proximity.ProximityQuery(wheel)
    best = np.inf
    for _ in range(2):
        t0 = time.perf_counter()
        for Ti in T[:: max(1, len(T) // 4)]:
            pq.on_surface(sub @ Ti[:3, :3].T + Ti[:3, 3])
        best = min(best, time.perf_counter() - t0)
    n = len(sub) * len(T[:: max(1, len(T) // 4)])
    print(f"trimesh closest_point: {n / best:,.0f} vertices/s; mdh at 10k vertices is "
          f"{(best / n) / per_vertex[len(meshes[0][0])]:.0f}x faster per vertex")


if __name__ == "__main__":
    main()
