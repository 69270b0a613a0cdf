"""Shared helpers of the validation studies of issue 7 (``scripts/study_*.py``).

Each study generates (or renders) its cases under ``--workdir`` (default ``/tmp/mdh_studies``)
and skips work already done: a generated case is reused when its ``spec.txt`` stamp equals the
``repr`` of the :class:`~synthetic.fastcase.SynthSpec` asked for, a pipeline run is reused when
its ``summary.json`` (or ``distances.csv``) exists. ``--force`` redoes everything.

Error measures (all against the case's exact truth in ``truth/``)
-----------------------------------------------------------------
* tracking: ``|uv_tracked - uv_true|`` per row (px), RMS over all rows;
* pose: origin and rotation error, head-surface error = largest displacement of the head mesh
  between estimated and true pose (:func:`mdh_core.pipeline.metrics.surface_error_mm`);
* distance curve: per-frame error ``d_est - d_true`` (mm): RMS, bias, the high-frequency noise
  ``RMS(second difference of the error) / sqrt(6)`` (the standard deviation of white noise that
  gives the same second-difference RMS: for white noise of sigma s, ``Var(e[i+1] - 2 e[i] +
  e[i-1]) = 6 s^2``; a slowly varying bias does not contribute; also a robust version from the
  median absolute second difference, which a few bad frames do not dominate), and the minimum distance's
  value and time errors (:func:`mdh_core.pipeline.validate.compare_distances`).
"""

from __future__ import annotations

import argparse
import json
import math
import re
import shutil
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without install

from mdh_core.io.case import load_case  # noqa: E402
from mdh_core.pipeline.metrics import pose_errors, surface_error_mm  # noqa: E402
from mdh_core.io.tables import read_distances, read_poses, read_tracks  # noqa: E402
from synthetic.fastcase import make_case  # noqa: E402

DEFAULT_WORKDIR = Path("/tmp/mdh_studies")
#: Figure size of the study plots: 8 x 4.5 in at 100 dpi = 800 x 450 px.
FIG_SIZE_IN = (8.0, 4.5)
FIG_DPI = 100
#: Second difference of white noise of sigma s has variance 6 s^2 (1 + 4 + 1).
SECOND_DIFF_VAR_FACTOR = 6.0
#: Median absolute value of a zero-mean Gaussian times this = its sigma (robust noise figure).
MAD_TO_SIGMA = 1.4826


def parse_args(doc, **defaults):
    """Common command line: ``--workdir``, ``--force`` and ``--frames`` (default per study)."""
    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    ap.add_argument("--workdir", type=Path, default=DEFAULT_WORKDIR,
                    help=f"cache folder for cases and runs (default {DEFAULT_WORKDIR})")
    ap.add_argument("--force", action="store_true", help="redo cached cases and runs")
    ap.add_argument("--frames", type=int, default=defaults.get("frames", 80))
    ap.add_argument("--plot", type=Path, default=defaults.get("plot"),
                    help="PNG to write (default docs/img/study_<name>.png)")
    return ap.parse_args()


def ensure_case(spec, case_dir, force=False):
    """A generated case for ``spec`` in ``case_dir``, made only when missing or different.

    Returns
    -------
    Path of ``case.toml``
    """
    case_dir = Path(case_dir)
    stamp = case_dir / "spec.txt"
    case_path = case_dir / "case.toml"
    if not force and case_path.is_file() and stamp.is_file() and stamp.read_text() == repr(spec):
        return case_path
    if case_dir.exists():
        shutil.rmtree(case_dir)
    make_case(spec, case_dir)
    stamp.write_text(repr(spec))
    return case_path


def case_with_algorithm(case_path, algorithm, seeds_name=None):
    """A copy of ``case.toml`` next to it (relative paths stay valid) with ``[tracking] algorithm``
    set to ``algorithm`` (and ``seeds`` to ``seeds_name`` when given); returns its path."""
    case_path = Path(case_path)
    text = case_path.read_text()
    new, n = re.subn(r'(?m)^algorithm\s*=\s*"[^"]*"', f'algorithm = "{algorithm}"', text, count=1)
    if n != 1:
        raise SystemExit(f"{case_path}: no [tracking] algorithm line to replace")
    if seeds_name is not None:
        new, n = re.subn(r'(?m)^seeds\s*=\s*"[^"]*"', f'seeds = "{seeds_name}"', new, count=1)
        if n != 1:
            raise SystemExit(f"{case_path}: no [tracking] seeds line to replace")
    out = case_path.with_name(f"case_{algorithm}.toml")
    out.write_text(new)
    return out


#: A seed error of the tracker names the camera and the target: ``camera 'cam_0', target 'C06'``.
_SEED_ERROR_RE = re.compile(r"camera '([^']+)', target '([^']+)'")


def run_dropping_bad_seeds(case_path, algorithm, out_dir, force=False, max_drops=40, smooth=False):
    """:func:`run_pipeline` with ``algorithm``; a seed the algorithm cannot measure (the tracker
    raises naming camera and target) is removed from a per-algorithm copy of the seeds file and
    the run is retried. Returns ``(summary, dropped)`` with ``dropped`` a list of
    ``(camera, target)``; the list is cached in ``out_dir/dropped_seeds.json``."""
    from mdh_core.errors import MdhError
    from mdh_core.io.tables import write_tracks

    case_path = Path(case_path)
    out_dir = Path(out_dir)
    cache = out_dir / "dropped_seeds.json"
    if not force and cache.is_file() and (out_dir / "summary.json").is_file():
        return json.loads((out_dir / "summary.json").read_text()), [tuple(x) for x in json.loads(cache.read_text())]
    seeds = read_tracks(case_path.parent / "seeds.csv")
    seeds_name = f"seeds_{algorithm}.csv"
    dropped = []
    while True:
        keep = np.array([(str(c), str(t)) not in dropped for c, t in zip(seeds.camera, seeds.target)], dtype=bool)
        write_tracks(case_path.parent / seeds_name, seeds.select(keep))
        alt = case_with_algorithm(case_path, algorithm, seeds_name)
        try:
            summ = run_pipeline(alt, out_dir, smooth=smooth, force=True)
            break
        except MdhError as exc:
            m = _SEED_ERROR_RE.search(str(exc))
            if m is None or len(dropped) >= max_drops or "seed" not in str(exc):
                raise
            dropped.append((m.group(1), m.group(2)))
    out_dir.mkdir(parents=True, exist_ok=True)
    cache.write_text(json.dumps(dropped))
    return summ, dropped


def run_pipeline(case_path, out_dir, smooth=False, force=False):
    """``mdh run`` (track, solve, distance; no pictures) into ``out_dir``, cached by
    ``summary.json``; returns the summary dict."""
    from mdh_core.pipeline.run import run_case

    out_dir = Path(out_dir)
    summ = out_dir / "summary.json"
    if not force and summ.is_file():
        return json.loads(summ.read_text())
    return run_case(case_path, out_dir, smooth=smooth, pictures=False, log=lambda *a, **k: None)


def tracking_errors_px(truth, result):
    """Per-row centre error (px) of ``result`` rows that have a truth row, and the coverage.

    Returns
    -------
    err_px : ndarray (N,)
        ``|uv_result - uv_truth|`` of the matched rows.
    coverage : float
        Matched rows / truth rows.
    spurious : int
        Result rows without a truth row (targets tracked where they are not whole).
    """
    key = {(int(f), str(c), str(t)): i for i, (f, c, t) in enumerate(zip(truth.frame, truth.camera, truth.target))}
    hits = np.array([key.get((int(f), str(c), str(t)), -1)
                     for f, c, t in zip(result.frame, result.camera, result.target)], dtype=int)
    m = hits >= 0
    err = np.linalg.norm(result.uv_px[m] - truth.uv_px[hits[m]], axis=1)
    return err, float(m.sum() / max(len(truth), 1)), int((~m).sum())


def untracked_seeds(seeds, tracks):
    """``(camera, target)`` pairs of ``seeds`` without any row in ``tracks`` (the tracker skipped
    the seed, ``on_seed_failure = "skip"``, or the run dropped it), sorted."""
    have = set(zip(tracks.camera.astype(str), tracks.target.astype(str)))
    return sorted({(str(c), str(t)) for c, t in zip(seeds.camera, seeds.target)} - have)


def rms(x):
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x**2))) if len(x) else float("nan")


def pose_metrics(T_est, T_true, verts_head_mm):
    """Origin RMS (mm), rotation RMS (deg), head-surface error p95 and max (mm)."""
    trans, rot = pose_errors(T_est, T_true)
    surf = surface_error_mm(T_est, T_true, verts_head_mm)
    return {"origin_rms_mm": rms(trans), "rot_rms_deg": rms(rot),
            "surface_p95_mm": float(np.percentile(surf, 95)), "surface_max_mm": float(surf.max())}


def curve_metrics(frames_true, d_true_mm, frames_est, d_est_mm, fps):
    """Errors of an estimated minimum-distance curve against the true one.

    Parameters
    ----------
    frames_true, d_true_mm : ndarray (F,)
    frames_est, d_est_mm : ndarray (G,)
        Frames need not be complete; only common frames enter the per-frame errors.
    fps : float

    Returns
    -------
    dict: ``rms_mm``, ``bias_mm``, ``noise_mm`` (second-difference estimate over runs of
    consecutive frames), ``noise_robust_mm`` (the same from the median absolute second
    difference: insensitive to a few bad frames), ``max_abs_err_mm``, ``min_true_mm``, ``min_est_mm``, ``min_err_mm``, ``min_err_pct``,
    ``min_time_err_ms``, ``frames``.
    """
    td = dict(zip(np.asarray(frames_true).tolist(), np.asarray(d_true_mm, float)))
    fe = np.asarray(frames_est)
    common = np.array([int(f) in td for f in fe], dtype=bool)
    f_c = fe[common]
    order = np.argsort(f_c)
    f_c = f_c[order]
    err = (np.asarray(d_est_mm, float)[common] - np.array([td[int(f)] for f in fe[common]]))[order]
    consecutive = (np.diff(f_c[:-1]) == 1) & (np.diff(f_c[1:]) == 1)
    d2 = (err[2:] - 2 * err[1:-1] + err[:-2])[consecutive]
    i_t = int(np.argmin(d_true_mm))
    i_e = int(np.argmin(d_est_mm))
    min_true = float(np.asarray(d_true_mm)[i_t])
    min_est = float(np.asarray(d_est_mm)[i_e])
    return {"rms_mm": rms(err), "bias_mm": float(np.mean(err)),
            "noise_mm": math.sqrt(np.mean(d2**2) / SECOND_DIFF_VAR_FACTOR) if len(d2) else float("nan"),
            "noise_robust_mm": (MAD_TO_SIGMA * float(np.median(np.abs(d2))) / math.sqrt(SECOND_DIFF_VAR_FACTOR)
                                if len(d2) else float("nan")),
            "max_abs_err_mm": float(np.max(np.abs(err))) if len(err) else float("nan"),
            "min_true_mm": min_true, "min_est_mm": min_est, "min_err_mm": min_est - min_true,
            "min_err_pct": 100.0 * (min_est - min_true) / min_true,
            "min_time_err_ms": (float(np.asarray(frames_est)[i_e]) - float(np.asarray(frames_true)[i_t])) * 1000.0 / fps,
            "frames": int(common.sum())}


def distance_curve(path, body="head", obj=None):
    """``(frames, distance_mm)`` of one body/object pair of a ``distances.csv`` (first object
    when ``obj`` is None)."""
    rows = read_distances(path)
    obj = obj or str(rows.object[0])
    m = (rows.body == body) & (rows.object == obj)
    return rows.frame[m], rows.distance_mm[m]


def load_truth(case_path):
    """The case, its true head poses, truth tracks and the head mesh vertices."""
    import trimesh

    case_path = Path(case_path)
    case = load_case(case_path)
    truth_dir = case_path.parent / "truth"
    poses = read_poses(truth_dir / "poses.csv")["head"]
    verts = np.asarray(trimesh.load(case.bodies["head"].mesh, force="mesh").vertices)
    return case, poses, read_tracks(truth_dir / "tracks.csv"), verts


def match_poses(est, truth):
    """Estimated and true ``T_car_from_body`` on the frames both have: (frames, T_est, T_true)."""
    idx = {int(f): i for i, f in enumerate(truth.frame)}
    keep = np.array([int(f) in idx for f in est.frame], dtype=bool)
    fr = est.frame[keep]
    return fr, est.T_car_from_body[keep], truth.T_car_from_body[[idx[int(f)] for f in fr]]


def markdown_table(headers, rows):
    """A markdown table (list of lines) of already formatted cells."""
    out = ["| " + " | ".join(headers) + " |", "| " + " | ".join("---" for _ in headers) + " |"]
    out += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return out


def new_figure(nrows=1, ncols=1, **kw):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt.subplots(nrows, ncols, figsize=FIG_SIZE_IN, dpi=FIG_DPI, **kw)


def save_figure(fig, path):
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=FIG_DPI)
    plt.close(fig)
    print(f"plot: {path}")


def docs_img(name):
    """``docs/img/study_<name>.png`` of this checkout."""
    return Path(__file__).resolve().parents[1] / "docs" / "img" / f"study_{name}.png"
