"""Check a results folder's heat map against its distances.csv (the bounds of docs/outputs.md).

Usage: ``python scripts/check_heatmap.py RESULTS [RESULTS ...]`` (the case from ``summary.json``).

Per frame: the smallest vertex value ``m`` against the exact minimum ``d_min`` of distances.csv
(``d_min <= m <= d_min + e_max + cover(m)`` plus the float16 rounding), and the distance of the
vertex holding ``m`` to the reported closest point on the head (at most ``e_max`` where apart).
"""

import sys

import numpy as np

from mdh_core.io.case import load_case
from mdh_core.io.mesh import load_mesh_mm
from mdh_core.io.tables import read_distances, read_poses
from mdh_core.io.vertex_distance import read_vertex_distances, vertex_distance_name
from mdh_core.pipeline.heatmap import case_of_results


def check(res):
    case = load_case(case_of_results(res))
    rows = read_distances(f"{res}/distances.csv")
    body = next(iter(case.bodies))
    vd = read_vertex_distances(f"{res}/{vertex_distance_name(body)}")
    track = read_poses(f"{res}/poses.csv")[body]
    pose = dict(zip(track.frame.tolist(), track.T_car_from_body))
    head = load_mesh_mm(case.bodies[body].mesh)
    tri = head.vertices[head.faces]
    e_max = float(np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2).max())
    d = vd.distance_mm.astype(float)
    m, am = d.min(axis=1), d.argmin(axis=1)
    sel = [np.flatnonzero((rows.frame == f) & (rows.body == body)) for f in vd.frame]
    best = [s[np.argmin(rows.distance_mm[s])] for s in sel]
    d_min, p_body = rows.distance_mm[best], rows.body_xyz_mm[best]
    v_car = np.array([pose[f][:3, :3] @ vd.vertices_mm[i] + pose[f][:3, 3] for f, i in zip(vd.frame.tolist(), am)])
    off = np.linalg.norm(v_car - p_body, axis=1)
    bound = e_max + vd.cover_of(m) + np.abs(m) * 2.0 ** -10
    ok = bool(np.all(m >= d_min - 1e-6) and np.all(m - d_min <= bound) and np.all(off[d_min > 0] <= e_max))
    print(f"{res}: {len(m)} frames; m - d_min from {(m - d_min).min():.4f} to {(m - d_min).max():.4f} mm "
          f"(bound e_max + cover: {bound.min():.2f}-{bound.max():.2f} mm); vertex of m to the closest point "
          f"at most {off.max():.2f} mm (e_max {e_max:.2f} mm): {'OK' if ok else 'FAILED'}")
    return ok


if __name__ == "__main__":
    results = [check(r) for r in sys.argv[1:]]  # every folder, then the verdict
    sys.exit(0 if all(results) else 1)
