"""A small solved case with one outlier target and one lost target, written as a results folder.

Shared by ``tests/test_marks.py`` (mdh_core) and ``tests/test_blender_marks.py`` (the add-on).
"""

import warnings

import numpy as np

from mdh_core.io.case import load_case
from mdh_core.io.tables import Tracks, read_tracks, write_tracks

#: Corrupted target (moved OFFSET_PX in CORRUPT_FRAMES of CORRUPT_CAM) and deleted frames of a car target.
CORRUPT, CORRUPT_CAM, CORRUPT_FRAMES, OFFSET_PX = "H02", "cam_0", (4, 5), 12.0
DELETED_CAM, DELETED_FRAMES = "cam_1", (6, 7, 8)
N_FRAMES = 12


def make_results(d, image_size=(320, 256), focal_px=420.0):
    """Case and results folder (``tracks.csv`` as corrupted, ``poses.csv``, ``cameras.csv``).

    Returns
    -------
    dict
        ``case`` (Case), ``case_path``, ``results`` (Path), ``tracks`` (the corrupted Tracks),
        ``solution`` (SolveResult in memory), ``deleted`` (the car target deleted in DELETED_CAM).
    """
    from mdh_core.pipeline.commands import solve_command
    from mdh_core.solve.solver import solve_case
    from synthetic.fastcase import SynthSpec, make_case

    path = make_case(SynthSpec(n_frames=N_FRAMES, image_size=image_size, focal_px=focal_px), d / "case")
    case = load_case(path)
    t = read_tracks(d / "case" / "tracks.csv", cameras=list(case.cameras), targets=case.all_target_ids())
    car = [str(n) for n in dict.fromkeys(t.target[t.camera == DELETED_CAM])
           if str(n).startswith("C") and np.count_nonzero((t.target == n) & (t.camera == DELETED_CAM)) == N_FRAMES]
    deleted = car[len(car) // 2]
    assert np.count_nonzero((t.target == CORRUPT) & (t.camera == CORRUPT_CAM)) == N_FRAMES
    uv = t.uv_px.astype(float).copy()
    uv[(t.target == CORRUPT) & (t.camera == CORRUPT_CAM) & np.isin(t.frame, CORRUPT_FRAMES)] += [OFFSET_PX, 0.0]
    keep = ~((t.target == deleted) & (t.camera == DELETED_CAM) & np.isin(t.frame, DELETED_FRAMES))
    tracks = Tracks(t.frame[keep], t.camera[keep], t.target[keep], uv[keep], t.quality[keep], t.source)
    res = d / "results"
    res.mkdir()
    write_tracks(res / "tracks.csv", tracks)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        solve_command(path, res / "tracks.csv", res)
        solution = solve_case(case, tracks)
    return {"case": case, "case_path": path, "results": res, "tracks": tracks, "solution": solution,
            "deleted": deleted}
