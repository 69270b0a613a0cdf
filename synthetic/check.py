"""Measure rendered target centres against ``truth/tracks.csv`` (no bpy).

Each truth row is measured in its image by a subpixel detector of :mod:`mdh_core.track.detectors`
started from the truth position (``correlation_advanced`` by default: least-squares matching of a
rendered model template through an affine warp, started from the pattern's true local affine;
``quadrant_symmetry`` is template-free; given the true affine, its window on an oblique target is
the disc seen through it, which keeps a nearby silhouette out), and the detected centre is compared with the exact projection. Rows whose target lies near an occluding silhouette are kept: the truth says the
whole pattern (and a rim around it) is visible.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

from mdh_core.io.case import load_case
from mdh_core.track.detectors import TargetModel, detect
from mdh_core.io.tables import read_tracks

__all__ = ["measure_case"]

# --- named tolerances and tuning constants, with their units ---------------------------------
#: Rows whose apparent radius is below this are skipped (detectors need a few px), px.
MIN_RADIUS_PX = 2.5


def measure_case(case_path, algorithm="correlation_advanced", frames=None, search_radius_px=1.0,
                 min_radius_px=MIN_RADIUS_PX, use_affine=True):
    """Detected minus true centres of every truth row of a rendered case.

    Parameters
    ----------
    case_path : path-like
        A case written by :func:`synthetic.synth_command` (with videos).
    algorithm : str
        A detector name of :data:`mdh_core.track.detectors.ALGORITHMS`.
    frames : collection of int, optional
        Only these frames.
    search_radius_px : float
        Passed to the detector (the guess is the truth).
    use_affine : bool
        Start the detector from the true local affine of the pattern (``truth/radius_px.csv``),
        as a tracker does from the previous frame; the template is a rendered model of the
        pattern (no information from the rendered image).

    Returns
    -------
    dict
        ``err_px`` (N, 2) detected - truth, ``rows`` (Tracks of the measured rows),
        ``radius_px`` (N,), ``n_failed`` (detector returned None), ``rms_px`` (2-D RMS),
        ``max_px``.
    """
    case = load_case(case_path, need_videos=True)
    truth = read_tracks(Path(case.path).parent / "truth" / "tracks.csv")
    opts = case.tracking.options
    kind = opts.get("target_kind", "quadrant")
    radius_guess = float(opts.get("target_radius_px", 5.0))
    radius_file = Path(case.path).parent / "truth" / "radius_px.csv"
    radii = _read_radii(radius_file) if radius_file.exists() else {}
    car_kind = opts.get("car_target_kind", kind)   # older cases; now per target in [tracking.targets.<id>]
    car_ids = set(case.car_targets.ids)
    videos = {cid: Path(c.video) for cid, c in case.cameras.items()}
    errs, keep, rads, failed = [], [], [], 0
    cache = {}
    for i in range(len(truth)):
        f, cid, tid = int(truth.frame[i]), str(truth.camera[i]), str(truth.target[i])
        if frames is not None and f not in frames:
            continue
        r, affine = radii.get((f, cid, tid), (radius_guess, None))
        if r < min_radius_px:
            continue
        key = (cid, f)
        if key not in cache:
            cache.clear()
            cache[key] = _read_frame(videos[cid], f)
        if cache[key] is None:
            continue
        model = TargetModel(car_kind if tid in car_ids else kind, r)
        det = detect(cache[key], truth.uv_px[i], model, algorithm, search_radius_px=search_radius_px,
                     prev_affine=affine if use_affine else None)
        if det is None:
            failed += 1
            continue
        errs.append((det.u - truth.uv_px[i, 0], det.v - truth.uv_px[i, 1]))
        keep.append(i)
        rads.append(r)
    err = np.asarray(errs).reshape(-1, 2)
    rms = float(math.sqrt(np.mean(np.sum(err**2, axis=1)))) if len(err) else float("nan")
    return {"err_px": err, "rows": truth.select(np.asarray(keep, dtype=np.int64)), "radius_px": np.asarray(rads),
            "n_failed": failed, "rms_px": rms, "max_px": float(np.max(np.linalg.norm(err, axis=1))) if len(err) else float("nan")}


def _read_frame(folder, frame):
    """Frame ``frame`` of a synthetic image folder by its file name (partial renders have gaps);
    None when it was not rendered."""
    for ext in ("png", "tiff"):
        p = folder / f"frame_{frame:06d}.{ext}"
        if p.exists():
            img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
            return img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    return None


def _read_radii(path):
    import csv

    out = {}
    with open(path, newline="", encoding="utf-8") as fh:
        for row in csv.DictReader(fh):
            a = None
            if "a00" in row:
                a = np.array([[float(row["a00"]), float(row["a01"])], [float(row["a10"]), float(row["a11"])]])
            out[(int(row["frame"]), row["camera"], row["target"])] = (float(row["radius_px"]), a)
    return out
