"""Study: head-mesh density and distance method vs the error of the minimum distance.

Usage: ``.venv/bin/python scripts/study_mesh_density.py [--frames 200] [--workdir /tmp/mdh_studies]``

The paper measured the distance from the *vertices* of the head scan to the car part, so the
result depends on the node spacing; using the scanner's full mesh instead of a reduced one gave
"4.8 % incremental accuracy"; it cautions that meshes densified by software add uncertainty.

This isolates the distance step: the true head poses of a ``synthetic.fastcase`` sequence (the
sled-like lunge towards the steering wheel, ``--frames`` frames), the true steering-wheel mesh,
and head meshes of different density, each measured with mdh's exact triangle-triangle distance
(``mode="exact"``) and with the paper's vertex method (``mode="vertices"``: min over the head's
vertices of the point-to-surface distance). Reference ("truth"): the full mesh (icosphere
subdivision 5, 20480 faces; the mesh of every generated case) with the exact method.

Head meshes:
* ``full``: the generated head (20480 faces);
* ``decimated N %``: quadric decimation of the full mesh (``trimesh.simplify_quadric_decimation``,
  fast_simplification) to N % of its faces: a reduced scan;
* ``resampled``: the true surface sampled at a coarser icosphere subdivision (4, 3, 2: 25 %,
  6.25 %, 1.6 %; a coarser scanner) -- vertices exactly on the surface;
* ``densified``: the 5 % decimated mesh loop-subdivided twice (x16 faces, ~80 %): software
  densification, the paper's caution;
* ``dense``: subdivision 7 (327680 faces), for the full mesh's own discretisation error.

Reported per mesh and method: error of the minimum distance (mm and % of the true minimum),
per-frame RMS and max error of the curve, the time error of the minimum, and the largest
deviation of the mesh's vertices from the true surface (radial, mm) and the mean edge length
(the paper's "separation of the nodes").
"""

import json
import time

import numpy as np
import trimesh

import _study_common as sc
from mdh_core.distance.engine import compute_distances
from synthetic.meshes import simple_head_mesh, steering_wheel_rim_mesh
from synthetic.world import head_pose_truth, head_radius_mm

DECIMATE_PCT = (25, 5, 1)
RESAMPLE_SUBDIV = (4, 3, 2)
DENSE_SUBDIV = 7


def icosphere_head(subdivisions):
    """The generated head surface sampled on an icosphere of ``subdivisions`` (head frame, mm)."""
    sphere = trimesh.creation.icosphere(subdivisions=subdivisions)
    dirs = sphere.vertices / np.linalg.norm(sphere.vertices, axis=1, keepdims=True)
    return trimesh.Trimesh(dirs * head_radius_mm(dirs)[:, None], sphere.faces, process=False)


def surface_deviation_mm(mesh):
    """Largest |radius(vertex) - radius of the true surface along it| (mm): 0 for vertices on it."""
    v = np.asarray(mesh.vertices)
    r = np.linalg.norm(v, axis=1)
    return float(np.max(np.abs(r - head_radius_mm(v / r[:, None]))))


def meshes():
    full = simple_head_mesh()
    n = len(full.faces)
    out = [("full (100 %)", full)]
    dec = {}
    for pct in DECIMATE_PCT:
        dec[pct] = full.simplify_quadric_decimation(face_count=int(round(n * pct / 100)))
        out.append((f"decimated {pct} %", dec[pct]))
    for s in RESAMPLE_SUBDIV:
        m = icosphere_head(s)
        out.append((f"resampled subdiv {s} ({100 * len(m.faces) / n:.2g} %)", m))
    v, f = trimesh.remesh.subdivide_loop(dec[5].vertices, dec[5].faces, iterations=2)
    dens = trimesh.Trimesh(v, f, process=False)
    out.append((f"densified: 5 % + loop x2 ({100 * len(dens.faces) / n:.0f} %)", dens))
    out.append((f"dense subdiv {DENSE_SUBDIV} ({100 * len(icosphere_head(DENSE_SUBDIV).faces) / n:.0f} %)",
                icosphere_head(DENSE_SUBDIV)))
    return out


def main():
    args = sc.parse_args(__doc__, frames=200)
    work = args.workdir / "mesh_density"
    work.mkdir(parents=True, exist_ok=True)
    n, fps = args.frames, 1000.0
    frames = np.arange(n)
    time_ms = frames * 1000.0 / fps
    T = head_pose_truth(frames, n)
    wheel = {"steering_wheel": steering_wheel_rim_mesh()}
    results = []
    for name, mesh in meshes():
        for mode in ("exact", "vertices"):
            cache = work / f"{n}_{name.split(' (')[0].replace(' ', '_').replace(':', '')}_{len(mesh.faces)}_{mode}.json"
            if cache.is_file() and not args.force:
                r = json.loads(cache.read_text())
            else:
                t0 = time.perf_counter()
                rows = compute_distances(mesh, wheel, frames, T, mode=mode, time_ms=time_ms, body_name="head")
                r = {"d": rows.distance_mm.tolist(), "s": time.perf_counter() - t0}
                cache.write_text(json.dumps(r))
            results.append((name, len(mesh.faces), len(mesh.vertices), surface_deviation_mm(mesh), mode,
                            np.array(r["d"]), r["s"], float(mesh.edges_unique_length.mean())))
    d_ref = results[0][5]
    assert results[0][4] == "exact"
    heads = ["head mesh", "faces", "vertices", "mean edge mm", "max vertex deviation from true surface mm", "method",
             "min distance mm", "min error mm", "min error %", "curve RMS error mm", "curve max error mm",
             "min time error ms", "distance s"]
    rows = []
    for name, nf, nv, dev, mode, d, secs, edge in results:
        cm = sc.curve_metrics(frames, d_ref, frames, d, fps)
        err = d - d_ref
        rows.append([name, nf, nv, f"{edge:.2f}", f"{dev:.3f}", mode, f"{d.min():.3f}", f"{cm['min_err_mm']:+.3f}",
                     f"{cm['min_err_pct']:+.2f}", f"{sc.rms(err):.3f}", f"{np.max(np.abs(err)):.3f}",
                     f"{cm['min_time_err_ms']:+.0f}", f"{secs:.1f}"])
    print(f"true poses of {n} frames (synthetic.world lunge), head to steering wheel; reference: full mesh, exact "
          f"method, minimum {d_ref.min():.3f} mm at frame {int(np.argmin(d_ref))}")
    print("\n".join(sc.markdown_table(heads, rows)))
    plot(results, frames, d_ref, args.plot or sc.docs_img("mesh_density"))


def plot(results, frames, d_ref, path):
    fig, ax = sc.new_figure()
    i0 = int(np.argmin(d_ref))
    win = slice(max(0, i0 - 40), min(len(frames), i0 + 41))
    names = [r[0] for r in results if r[4] == "exact" and not r[0].startswith(("dense", "resampled subdiv 3",
                                                                                    "resampled subdiv 4"))]
    colour = {n: f"C{i}" for i, n in enumerate(names)}
    for name, nf, nv, dev, mode, d, secs, _ in results:
        if name not in colour:
            continue
        ax.plot(frames[win], (d - d_ref)[win], ls="-" if mode == "exact" else "--", color=colour[name],
                lw=1.2, label=f"{name.split(' (')[0]} ({nf} faces), {mode}")
    ax.axhline(0.0, color="k", lw=0.8)
    ax.axvline(i0, color="grey", lw=0.8, ls=":")
    ax.set_xlabel(f"frame (1 ms each; true minimum at frame {i0}, dotted)")
    ax.set_ylabel("distance error vs full mesh, exact (mm)")
    ax.set_title("Head to steering wheel on the true poses: mesh density (colour), exact (solid) vs vertices (dashed)",
                 fontsize=9)
    lo, hi = ax.get_ylim()
    ax.set_ylim(lo, hi + 0.7 * (hi - lo))   # room for the legend above the curves
    ax.legend(fontsize=6.5, ncol=2, loc="upper left")
    sc.save_figure(fig, path)


if __name__ == "__main__":
    main()
