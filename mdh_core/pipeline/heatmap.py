"""``mdh heatmap RESULTS``: the head's per-vertex distances of a results folder -> ``<body>_vertex_distance.npz``.

``mdh run`` writes the same file (its ``heatmap`` step, :func:`write_heatmap`); this verb makes it
for results written before, or by ``mdh solve``/``mdh distance``.
"""

import json
from pathlib import Path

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


def write_heatmap(out_dir, case, poses, body=None, progress=None):
    """Compute and write ``out_dir/<body>_vertex_distance.npz`` (atomically); returns its path.

    ``poses``: dict body -> PoseTrack (``T_car_from_body`` per frame), as written to ``poses.csv``.
    """
    from mdh_core.distance.heatmap import heatmap_case
    from mdh_core.io.vertex_distance import vertex_distance_name, write_vertex_distances

    vd = heatmap_case(case, poses, body=body, progress=progress)
    return write_vertex_distances(Path(out_dir) / vertex_distance_name(vd.body), vd)


def heatmap_command(results_dir, case_path=None, body=None, progress=None):
    """``mdh heatmap RESULTS [--case CASE] [--body NAME]``: reads ``RESULTS/poses.csv``; returns the file written."""
    from mdh_core.io.case import load_case
    from mdh_core.io.tables import read_poses

    results = Path(results_dir)
    case = load_case(case_path if case_path is not None else case_of_results(results), need_meshes=True)
    poses = read_poses(results / "poses.csv")
    return write_heatmap(results, case, poses, body=body, progress=progress)
