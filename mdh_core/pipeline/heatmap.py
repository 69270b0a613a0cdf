"""``mdh heatmap RESULTS``: the head's per-vertex distances of a results folder -> ``<body>_vertex_distance.npz``.

``mdh run`` writes the same file (its ``heatmap`` step, :func:`write_heatmap`); this verb makes it
for results written before, or by ``mdh solve``/``mdh distance``.
"""

import json
from pathlib import Path

import numpy as np

from mdh_core.errors import MdhInputError


def case_of_results(results_dir):
    """The case TOML a results folder was made from (``summary.json``'s ``case``)."""
    results = Path(results_dir)
    if not results.is_dir():
        raise MdhInputError(f"{results}: results folder not found")
    summary = results / "summary.json"
    if not summary.is_file():
        raise MdhInputError(f"{results}: no summary.json naming the case: give the case with --case")
    try:
        case = json.loads(summary.read_text(encoding="utf-8")).get("case")
    except (OSError, ValueError) as exc:
        raise MdhInputError(f"{summary}: cannot read ({exc})") from None
    if not case or not Path(case).is_file():
        raise MdhInputError(f"{summary}: case {case!r} not found: give the case with --case")
    return Path(case)


#: ``mdh run``'s heat map is *sampled* (for ``animation.gif``; ``mdh heatmap`` measures every vertex
#: and frame, for ``mdh blender --preset``): one head vertex per RUN_VERTEX_CELL_MM cube, car parts
#: sampled every RUN_SPACING_MM, only the animation's frames. Bound on value - exact below 60 mm:
#: 2 / sqrt(3) + 4 sqrt(3) = 8.1 mm, under the colour scale's 10 mm steps; ~15x faster than full.
RUN_VERTEX_CELL_MM = 4.0
RUN_SPACING_MM = 2.0


def write_heatmap(out_dir, case, poses, body=None, progress=None, frames=None, vertex_cell_mm=0.0,
                  spacing_mm=None):
    """Compute and write ``out_dir/<body>_vertex_distance.npz`` (atomically); returns its path.

    ``poses``: dict body -> PoseTrack (``T_car_from_body`` per frame), as written to ``poses.csv``;
    ``frames``, ``vertex_cell_mm``, ``spacing_mm``: see :func:`mdh_core.distance.heatmap.heatmap_case`.
    """
    from mdh_core.distance.heatmap import heatmap_case
    from mdh_core.io.vertex_distance import vertex_distance_name, write_vertex_distances

    from mdh_core.distance.heatmap import SAMPLE_SPACING_MM

    vd = heatmap_case(case, poses, body=body, progress=progress, frames=frames, vertex_cell_mm=vertex_cell_mm,
                      spacing_mm=SAMPLE_SPACING_MM if spacing_mm is None else spacing_mm)
    return write_vertex_distances(Path(out_dir) / vertex_distance_name(vd.body), vd)


def write_run_heatmap(out_dir, case, poses, progress=None):
    """``mdh run``'s sampled heat map: the frames ``animation.gif`` draws, RUN_VERTEX_CELL_MM cubes."""
    from mdh_core.io.tables import status_of
    from mdh_core.show.heat import animation_frames

    frames = set()
    for tr in poses.values():
        st = status_of(tr)
        frames.update(int(f) for f in animation_frames(np.asarray(tr.frame)[st != "rejected"]))
    return write_heatmap(out_dir, case, poses, progress=progress, frames=sorted(frames),
                         vertex_cell_mm=RUN_VERTEX_CELL_MM, spacing_mm=RUN_SPACING_MM)


def heatmap_command(results_dir, case_path=None, body=None, progress=None):
    """``mdh heatmap RESULTS [--case CASE] [--body NAME]``: reads ``RESULTS/poses.csv``; returns the file written."""
    from mdh_core.io.case import load_case
    from mdh_core.io.tables import read_poses

    results = Path(results_dir)
    case = load_case(case_path if case_path is not None else case_of_results(results), need_meshes=True)
    poses = read_poses(results / "poses.csv")
    return write_heatmap(results, case, poses, body=body, progress=progress)


def ensure_full_heatmap(results_dir, case_path=None, log=None):
    """Make sure ``RESULTS/<body>_vertex_distance.npz`` measures every vertex and pose frame.

    ``mdh run``'s file is sampled (:func:`write_run_heatmap`); the Blender review movie colours every
    frame of the full mesh, so a missing, sampled or incomplete file is computed again
    (:func:`heatmap_command`). Returns the file's path. ``log``: callable(str) for the one line
    said when it is computed.
    """
    from mdh_core.io.case import load_case
    from mdh_core.io.tables import read_poses, status_of
    from mdh_core.io.vertex_distance import read_vertex_distances, vertex_distance_name

    results = Path(results_dir)
    case_file = case_path if case_path is not None else case_of_results(results)
    case = load_case(case_file, need_meshes=True)
    poses = read_poses(results / "poses.csv")
    names = [b for b, spec in case.bodies.items() if spec.mesh is not None and b in poses and len(poses[b])]
    if not names:
        raise MdhInputError(f"{case.path}: no body has both a mesh and poses")
    body = names[0]
    path = results / vertex_distance_name(body)
    tr = poses[body]
    need = set(int(f) for f in np.asarray(tr.frame)[status_of(tr) != "rejected"])
    if path.is_file():
        vd = read_vertex_distances(path)
        if vd.vertex_cell_mm == 0 and need <= set(int(f) for f in vd.frame):
            return path
        why = "sampled by mdh run" if vd.vertex_cell_mm else "not every frame"
    else:
        why = "missing"
    if log is not None:
        log(f"{path.name}: {why}: measuring every vertex of every frame (mdh heatmap)")
    return write_heatmap(results, case, poses, body=body)
