"""Benchmark of the minimum-distance engine (issue 3) against the libraries a user could script.

A procedural 163,842-vertex bumpy head (327,680 triangles) passes a 250,000-triangle steering
wheel rim (torus) in 1000 frames (closest approach ~4 mm). Measured in the same run:

* ``mdh distance`` as a command (a fresh process: start-up, mesh loading, BVH build, 1000
  frames, distances.csv and min_distance.png), wall time and peak memory;
* python-fcl used directly: BVH build + 1000 ``fcl.distance`` queries (the baseline);
* coal used directly (mdh's default backend): build + 1000 queries;
* ``DistanceEngine`` in one process: per-frame query time (mean, p50, p95, max);
* ``compute_distances`` with the default workers (parallel build and queries);
* Open3D ``RaycastingScene.compute_distance`` of all head vertices (the paper's vertex method
  done well) on every 20th frame, and its error against the exact distance;
* trimesh ``proximity.closest_point`` on 1 frame (the 2000 nearest vertices timed, scaled);
* memory: a fresh process building the engine with the head and a 1M-triangle part.

Run: ``.venv/bin/python scripts/bench_distance.py [--frames 1000] [--quick]``.
Large meshes are generated into a temporary folder, nothing is committed.
"""

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import trimesh

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mdh_core.io.tables import read_distances  # noqa: E402
from mdh_core.geometry.transforms import transform_from_rotvec_xyz  # noqa: E402
from synthetic.casefile import write_mesh_case  # noqa: E402


# ----------------------------------------------------------------------------- synthetic scene
def make_head(subdivisions=7):
    """Bumpy ellipsoid head in its own frame, mm: 10*4^s+2 vertices (163,842 for s=7)."""
    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=1.0)
    v = m.vertices
    bump = 1 + 0.03 * np.sin(7 * v[:, 0]) * np.cos(5 * v[:, 1]) + 0.02 * np.sin(11 * v[:, 2])
    return trimesh.Trimesh(v * bump[:, None] * [80.0, 95.0, 115.0], m.faces, process=False)


def make_torus(n_major, n_minor, R=185.0, r=14.0):
    """Torus rim in car (xy plane, centre at the origin), 2*n_major*n_minor triangles, mm."""
    u = np.linspace(0, 2 * np.pi, n_major, endpoint=False)
    w = np.linspace(0, 2 * np.pi, n_minor, endpoint=False)
    U, W = np.meshgrid(u, w, indexing="ij")
    v = np.stack([(R + r * np.cos(W)) * np.cos(U), (R + r * np.cos(W)) * np.sin(U), r * np.sin(W)], -1)
    i, j = np.meshgrid(np.arange(n_major), np.arange(n_minor), indexing="ij")
    a, b = i * n_minor + j, ((i + 1) % n_major) * n_minor + j
    c, d = ((i + 1) % n_major) * n_minor + (j + 1) % n_minor, i * n_minor + (j + 1) % n_minor
    f = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    return trimesh.Trimesh(v.reshape(-1, 3), f, process=False)


def trajectory(n_frames, z_closest):
    """T_car_from_head per frame: a fast dive onto the rim top (x = 185 mm) and rebound.

    Peak speed ~4 mm/ms at 1000 fps, head pitch up to 20 deg, 40 mm lateral drift.
    """
    t = np.arange(n_frames) / max(n_frames - 1, 1)
    s = np.exp(-(((t - 0.5) / 0.06) ** 2))              # 0 far .. 1 at the closest approach
    z = z_closest + 300.0 * (1 - s)
    x = 185.0 + 40.0 * (t - 0.5)
    pitch = np.deg2rad(20.0) * (1 - s) * np.sign(t - 0.5)
    return np.stack([transform_from_rotvec_xyz([0.0, p, 0.0], [xi, 0.0, zi]) for p, xi, zi in zip(pitch, x, z)])


# ----------------------------------------------------------------------------- measurements
def child_peak_rss_mb():
    return resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0


def bench_fcl(head, rim, T):
    import fcl

    def build(m):
        b = fcl.BVHModel()
        b.beginModel(len(m.vertices), len(m.faces))
        b.addSubModel(np.asarray(m.vertices, float), np.asarray(m.faces, np.int64))
        b.endModel()
        return b

    t0 = time.perf_counter()
    oh, orim = fcl.CollisionObject(build(head), fcl.Transform()), fcl.CollisionObject(build(rim), fcl.Transform())
    t_build = time.perf_counter() - t0
    req = fcl.DistanceRequest(enable_nearest_points=True)
    d = np.empty(len(T))
    t0 = time.perf_counter()
    for i, Ti in enumerate(T):
        oh.setTransform(fcl.Transform(Ti[:3, :3], Ti[:3, 3]))
        d[i] = fcl.distance(oh, orim, req, fcl.DistanceResult())
    return t_build, time.perf_counter() - t0, d


def bench_engine(head, rim, T, backend):
    """DistanceEngine in one process (workers=1): build, then per-frame query latency."""
    from mdh_core.distance.engine import DistanceEngine
    t0 = time.perf_counter()
    eng = DistanceEngine(head, {"rim": rim}, backend=backend, workers=1)
    t_build = time.perf_counter() - t0
    d = np.empty(len(T))
    per = np.empty(len(T))
    for i, Ti in enumerate(T):
        ts = time.perf_counter()
        d[i] = eng.query(Ti)["rim"][0]
        per[i] = time.perf_counter() - ts
    return t_build, per, d


def bench_parallel(head, rim, T):
    """compute_distances with the default workers (parallel build and queries)."""
    from mdh_core.distance.engine import compute_distances, default_workers
    t0 = time.perf_counter()
    rows = compute_distances(head, {"rim": rim}, np.arange(len(T)), T)
    return time.perf_counter() - t0, rows.distance_mm, default_workers()


def bench_query_phase(head, rim, T):
    """Wall time of the query phase alone (BVHs built), with the default worker processes:
    what a frame costs in ``mdh distance``. Returns seconds for all frames and the workers."""
    from mdh_core.distance.engine import DistanceEngine, _query_all, default_workers
    eng = DistanceEngine(head, {"rim": rim})
    t0 = time.perf_counter()
    _query_all(eng, np.asarray(T, float), default_workers(), None)
    return time.perf_counter() - t0, default_workers()


def bench_open3d(o3d, head, rim, T, idx):
    t0 = time.perf_counter()
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.asarray(rim.vertices, np.float32)),
                        o3d.core.Tensor(np.asarray(rim.faces, np.uint32)))
    t_build = time.perf_counter() - t0
    v = np.asarray(head.vertices)
    d = np.empty(len(idx))
    t0 = time.perf_counter()
    for k, i in enumerate(idx):
        pts = (v @ T[i][:3, :3].T + T[i][:3, 3]).astype(np.float32)
        d[k] = scene.compute_distance(o3d.core.Tensor(pts)).numpy().min()
    return t_build, (time.perf_counter() - t0) / len(idx), d


def bench_trimesh(head, rim, Ti, n_sample):
    """trimesh proximity of the ``n_sample`` head vertices nearest the rim; seconds per frame
    extrapolated linearly to all vertices. Optimistic for trimesh: a far vertex has many more
    r-tree candidates (with far vertices included it exceeds trimesh's memory limit)."""
    rim_t = trimesh.Trimesh(rim.vertices, rim.faces, process=False)
    rim_t.triangles_tree  # build the r-tree outside the timing, like a BVH build
    pts = trimesh.transform_points(head.vertices, Ti)
    from scipy.spatial import cKDTree
    pick = np.argsort(cKDTree(rim_t.vertices).query(pts)[0])[:n_sample]
    t0 = time.perf_counter()
    _, dist, _ = trimesh.proximity.closest_point(rim_t, pts[pick])
    return (time.perf_counter() - t0) * len(pts) / len(pick), float(dist.min())


def import_open3d():
    """open3d, or None. Its wheel links libusb-1.0; if the system has none, the copy in the
    ``libusb-package`` wheel is preloaded."""
    try:
        import open3d
        return open3d
    except ImportError:
        pass
    try:
        import ctypes
        import libusb_package
        ctypes.CDLL(os.path.join(os.path.dirname(libusb_package.__file__), "libusb-1.0.so"), mode=ctypes.RTLD_GLOBAL)
        import open3d
        return open3d
    except (ImportError, OSError):
        return None


MEMORY_CHILD = r"""
import resource, sys, time
sys.path.insert(0, {root!r}); sys.path.insert(0, {here!r})
import numpy as np
from bench_distance import make_head, make_torus, trajectory
from mdh_core.distance.engine import DistanceEngine
head = make_head(); part = make_torus(2000, 250, R=400.0, r=30.0)   # 1,000,000 triangles
t0 = time.perf_counter(); eng = DistanceEngine(head, {{"part": part}}); tb = time.perf_counter() - t0
T = trajectory(50, 450.0)
t0 = time.perf_counter(); [eng.query(Ti) for Ti in T]; tq = (time.perf_counter() - t0) / len(T)
print(len(part.faces), tb, tq * 1e3, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0)
"""


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--quick", action="store_true", help="smaller meshes (smoke test of the script)")
    ap.add_argument("--core-only", action="store_true",
                    help="skip the slow vertex-method baselines (Open3D, trimesh) and the 1M-triangle run")
    ap.add_argument("--repeat", type=int, default=3,
                    help="runs of the command, the fcl baseline and the query phase (medians reported)")
    args = ap.parse_args()
    sub, nmaj, nmin = (5, 250, 50) if args.quick else (7, 1000, 125)
    head, rim = make_head(sub), make_torus(nmaj, nmin)
    print(f"head: {len(head.vertices)} vertices, {len(head.faces)} triangles; rim: {len(rim.faces)} triangles;"
          f" {args.frames} frames; cpu cores: {os.cpu_count()}")

    # closest approach 4 mm: place the head from one exact query at the nominal pose
    from mdh_core.distance.engine import DistanceEngine
    probe = DistanceEngine(head, {"rim": rim})
    d0 = probe.query(trajectory(3, 160.0)[1])["rim"][0]
    T = trajectory(args.frames, 160.0 - d0 + 4.0)
    del probe
    frames = np.arange(args.frames)

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        write_mesh_case(tmp, head, {"steering_wheel": rim}, frames, T)
        cmd = [sys.executable, "-m", "mdh_core.cli", "distance", str(tmp / "case.toml"),
               "--poses", str(tmp / "poses.csv"), "--out", str(tmp / "out")]
        # the command and the fcl baseline alternate, so that both see the same machine load
        t_cmds, fcl_runs = [], []
        for rep in range(args.repeat):
            t0 = time.perf_counter()
            proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
            t_cmds.append(time.perf_counter() - t0)
            if proc.returncode != 0:
                print(proc.stdout, proc.stderr)
                raise SystemExit("mdh distance failed")
            fcl_runs.append(bench_fcl(head, rim, T))
            print(f"run {rep + 1}/{args.repeat}: mdh distance {t_cmds[-1]:.2f} s, fcl build+queries "
                  f"{fcl_runs[-1][0] + fcl_runs[-1][1]:.2f} s (ratio {t_cmds[-1] / (fcl_runs[-1][0] + fcl_runs[-1][1]):.2f})")
        rss_cmd = child_peak_rss_mb()
        d_cmd = read_distances(tmp / "out" / "distances.csv").distance_mm

    k_med = int(np.argsort([a + b for a, b, _ in fcl_runs])[len(fcl_runs) // 2])
    tb_fcl, tq_fcl, d_fcl = fcl_runs[k_med]  # the median run
    t_cmd = float(np.median(t_cmds))
    ratios = [t / (a + b) for t, (a, b, _) in zip(t_cmds, fcl_runs)]
    t_qphase = [bench_query_phase(head, rim, T) for _ in range(args.repeat)]
    t_q, n_q_workers = float(np.median([t for t, _ in t_qphase])), t_qphase[0][1]
    tb_coal, per_coal, d_coal = bench_engine(head, rim, T, "coal")
    tb_eng_fcl, per_eng_fcl, d_eng_fcl = bench_engine(head, rim, T, "fcl")
    t_par, d_par, n_workers = bench_parallel(head, rim, T)
    fcl_total = tb_fcl + tq_fcl
    exact_min = float(d_coal.min())
    print("\nagreement (mm): max |mdh distance - fcl| = %.2e (STL stores float32), max |coal - fcl| = %.2e,"
          " max |parallel - serial| = %.2e; exact min %.4f mm at frame %d"
          % (np.max(np.abs(d_cmd - d_fcl)), np.max(np.abs(d_coal - d_fcl)), np.max(np.abs(d_par - d_coal)),
             exact_min, int(np.argmin(d_coal))))

    rows.append((f"mdh distance (whole command: start-up, load PLY+STL, build, queries, CSV, PNG; median of {args.repeat})",
                 t_cmd, None, None, rss_cmd))
    rows.append((f"python-fcl direct: build + queries (baseline; median of {args.repeat})", fcl_total, tb_fcl,
                 tq_fcl / len(T) * 1e3, None))
    rows.append((f"mdh query phase alone, {n_q_workers} processes (wall; median of {args.repeat})", t_q, None,
                 t_q / len(T) * 1e3, None))
    rows.append((f"compute_distances, {n_workers} processes (coal; parallel build + queries)", t_par, None,
                 None, None))
    rows.append(("DistanceEngine, 1 process, coal: build + queries", tb_coal + per_coal.sum(), tb_coal,
                 per_coal.mean() * 1e3, None))
    rows.append(("DistanceEngine, 1 process, python-fcl backend", tb_eng_fcl + per_eng_fcl.sum(), tb_eng_fcl,
                 per_eng_fcl.mean() * 1e3, None))

    o3d = None if args.core_only else import_open3d()
    if args.core_only:
        print("SKIP Open3D and trimesh: --core-only")
    elif o3d is not None:
        idx = np.arange(0, len(T), 20)
        tb_o3d, per_o3d, d_o3d = bench_open3d(o3d, head, rim, T, idx)
        rows.append((f"Open3D RaycastingScene.compute_distance, all head vertices ({len(idx)} frames, x{len(T)/len(idx):.0f})",
                     tb_o3d + per_o3d * len(T), tb_o3d, per_o3d * 1e3, None))
        k = int(np.argmin(d_coal[idx]))
        print("vertex method (Open3D, float32) vs exact at frame %d: %.4f vs %.4f mm (error %+.4f mm)"
              % (idx[k], d_o3d[k], d_coal[idx][k], d_o3d[k] - d_coal[idx][k]))
    else:
        print("SKIP Open3D: not installed or not loadable (pip install open3d libusb-package)")

    try:
        if args.core_only:
            raise ImportError
        import rtree  # noqa: F401
        k = int(np.argmin(d_coal))
        n_sample = min(2000, len(head.vertices))
        t_tm, d_tm = bench_trimesh(head, rim, T[k], n_sample)
        rows.append((f"trimesh proximity.closest_point (1 frame; the {n_sample} nearest vertices timed,"
                     f" scaled to all, x{len(T)}; optimistic)", t_tm * len(T), None, t_tm * 1e3, None))
        print("vertex method (trimesh, nearest vertices) vs exact at frame %d: %.4f vs %.4f mm" % (k, d_tm, d_coal[k]))
    except ImportError:
        if not args.core_only:
            print("SKIP trimesh proximity: needs rtree (pip install rtree)")

    print("\n| method | total for %d frames (s) | build (s) | per frame (ms) | ratio to fcl build+queries |" % len(T))
    print("| --- | ---: | ---: | ---: | ---: |")
    for name, total, tb, per, _ in rows:
        print(f"| {name} | {total:.2f} | {'' if tb is None else f'{tb:.2f}'} | "
              f"{'' if per is None else f'{per:.3f}'} | {total / fcl_total:.2f} |")
    print("\nmdh distance / fcl build+queries, run by run: %s (median %.2f)"
          % (", ".join(f"{r:.2f}" for r in ratios), float(np.median(ratios))))
    print("query phase in mdh distance (%d processes): %.3f ms wall per frame (median of %d)"
          % (n_q_workers, t_q / len(T) * 1e3, args.repeat))
    p = np.percentile(per_coal * 1e3, [50, 95, 99])
    print("\nDistanceEngine (coal) per-frame query, ms: mean %.3f, p50 %.3f, p95 %.3f, p99 %.3f, max %.3f"
          % (per_coal.mean() * 1e3, *p, per_coal.max() * 1e3))
    print("frames within 20 mm: %d, their mean query %.3f ms"
          % (np.sum(d_coal < 20), (per_coal[d_coal < 20].mean() * 1e3) if np.any(d_coal < 20) else np.nan))
    print("peak memory of the mdh distance process (largest of it and its workers): %.0f MB" % rss_cmd)
    print("load average during the run: %.2f %.2f %.2f (other jobs share the %d cores)" % (*os.getloadavg(), os.cpu_count()))

    if not (args.quick or args.core_only):
        here = str(Path(__file__).resolve().parent)
        out = subprocess.run([sys.executable, "-c", MEMORY_CHILD.format(root=str(ROOT), here=here)],
                             capture_output=True, text=True)
        if out.returncode == 0:
            n, tb, tq, rss = out.stdout.split()[-4:]
            print(f"1M-triangle part ({n} triangles) + head: build {float(tb):.2f} s, query {float(tq):.3f} ms/frame,"
                  f" peak memory {float(rss):.0f} MB (target < 2048 MB)")
        else:
            print("memory run failed:", out.stderr.strip().splitlines()[-1])


if __name__ == "__main__":
    main()
