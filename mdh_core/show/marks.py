"""The overlay's target marks as numbers: what to draw, where and in which colour, per camera and frame.

The software overlay (``overlay.mp4``, :func:`mdh_core.show.render.draw_target_marks`) and the
Blender overlay (``mdh blender``, ``blender_addon/mdh_blender/marks.py``) draw the same evidence of
:class:`mdh_core.show.qc.TrackingQC`:

* ``ring``: a tracked target at its measured position, coloured by its residual class
  (:func:`mdh_core.show.qc.residual_class_rgb`: green / yellow / red, blue without a pose);
* ``square``: an outlier (residual above the solver's rejection threshold, or its pose rejected),
  magenta, at its measured position;
* ``dash``: a lost target, a dashed light-grey ring where the solution projects it;
* a cross where the solution projects every tracked target (``uv_pred_px``, NaN without a pose).

This module computes those marks once (numpy) so that the Blender add-on only places them
(bpy in, numpy out). :func:`results_tracking_qc` rebuilds the QA from a results folder
(``tracks.csv``, ``poses.csv``, ``cameras.csv``, ``tracking_report.json``), as ``mdh run`` computes
it from the solution in memory.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from mdh_core.errors import MdhInputError

#: Mark kinds (see the module docstring).
MARK_KINDS = ("ring", "square", "dash")


@dataclass(frozen=True)
class TargetMarks:
    """The marks of one camera, one row per (frame, target) mark.

    Attributes
    ----------
    camera : str
    frame : ndarray of int (N,)
        Case frame.
    target : ndarray of str (N,)
    kind : ndarray of str (N,)
        ``ring``, ``square`` or ``dash`` (:data:`MARK_KINDS`).
    uv_px : ndarray (N, 2)
        Where the mark is drawn, px of the camera's video (OpenCV: centre of the top-left pixel
        is (0, 0)): the measured position of a tracked target, the projection of a lost one.
    uv_pred_px : ndarray (N, 2)
        Where the solution projects the target (NaN without a usable pose).
    residual_px : ndarray (N,)
        ``|uv_px - uv_pred_px|`` of a tracked target; NaN for lost targets and without a pose.
    rgb : ndarray of uint8 (N, 3)
        The mark's colour (RGB 0..255).
    """

    camera: str
    frame: np.ndarray
    target: np.ndarray
    kind: np.ndarray
    uv_px: np.ndarray
    uv_pred_px: np.ndarray
    residual_px: np.ndarray
    rgb: np.ndarray

    def __len__(self):
        return len(self.frame)


def marks_from_qc(qc, camera):
    """The marks of ``camera`` from a :class:`mdh_core.show.qc.TrackingQC`.

    Parameters
    ----------
    qc : mdh_core.show.qc.TrackingQC
    camera : str

    Returns
    -------
    TargetMarks
        Tracked targets first (frame order), then lost ones (frame order).
    """
    from mdh_core.show.qc import LOST_MARK_RGB, residual_class_rgb

    idx = np.flatnonzero(qc.camera == camera)
    idx = idx[np.lexsort((qc.target[idx].astype(str), qc.frame[idx]))]
    lost = sorted(((f, str(t), np.asarray(uv, float)) for (c, f), items in qc.lost_pred.items() if c == camera
                   for t, uv in items), key=lambda r: (r[0], r[1]))
    n_t, n_l = len(idx), len(lost)
    frame = np.concatenate([qc.frame[idx].astype(np.int64), np.array([r[0] for r in lost], np.int64)])
    target = np.array([str(t) for t in qc.target[idx]] + [r[1] for r in lost], dtype=object)
    outlier = qc.outlier[idx].astype(bool)
    kind = np.array(["square" if o else "ring" for o in outlier] + ["dash"] * n_l, dtype=object)
    lost_uv = np.array([r[2] for r in lost], float).reshape(n_l, 2)
    uv = np.concatenate([qc.uv_px[idx].reshape(n_t, 2), lost_uv])
    pred = np.concatenate([qc.uv_pred_px[idx].reshape(n_t, 2), lost_uv])
    residual = np.concatenate([qc.residual_px[idx], np.full(n_l, np.nan)])
    rgb = np.array([residual_class_rgb(r, o) for r, o in zip(qc.residual_px[idx], outlier)]
                   + [LOST_MARK_RGB] * n_l, dtype=np.uint8).reshape(n_t + n_l, 3)
    return TargetMarks(str(camera), frame, target, kind, uv, pred, residual, rgb)


def _outlier_threshold_px(res):
    """The solver's rejection threshold of a results folder, px (``summary.json``'s
    ``outlier_threshold_px``; :data:`~mdh_core.solve.pose.OUTLIER_RESIDUAL_PX` without it)."""
    from mdh_core.solve.pose import OUTLIER_RESIDUAL_PX

    try:
        v = json.loads((res / "summary.json").read_text(encoding="utf-8")).get("outlier_threshold_px")
    except (OSError, ValueError, AttributeError):
        v = None
    return float(v) if isinstance(v, (int, float)) and v > 0 else OUTLIER_RESIDUAL_PX


def results_tracking_qc(case, results_dir):
    """:func:`mdh_core.show.qc.tracking_qc` of a results folder of ``mdh run`` (its files, not the run's memory).

    Parameters
    ----------
    case : mdh_core.io.case.Case
    results_dir : path-like
        Needs ``tracks.csv``, ``poses.csv`` and ``cameras.csv``; ``tracking_report.json`` adds the
        tracker's reasons for the frames lost.

    Returns
    -------
    mdh_core.show.qc.TrackingQC

    Raises
    ------
    MdhInputError
        A required file is missing (one line naming it).
    """
    from mdh_core.io.tables import read_camera_poses, read_poses, read_tracks
    from mdh_core.show.qc import read_tracking_report, tracking_qc

    res = Path(results_dir)
    for name in ("tracks.csv", "poses.csv", "cameras.csv"):
        if not (res / name).is_file():
            raise MdhInputError(f"{res / name}: not found (the target marks need the tracks and the solved poses)")
    report = read_tracking_report(res / "tracking_report.json") if (res / "tracking_report.json").is_file() else None
    solution = SimpleNamespace(bodies=list(read_poses(res / "poses.csv").values()),
                               cameras=list(read_camera_poses(res / "cameras.csv").values()),
                               outlier_px=_outlier_threshold_px(res))
    return tracking_qc(case, read_tracks(res / "tracks.csv"), solution, report)


def results_marks(case, results_dir):
    """The marks of every camera of ``case`` that has observations: dict camera -> :class:`TargetMarks`."""
    qc = results_tracking_qc(case, results_dir)
    return {c: marks_from_qc(qc, c) for c in case.cameras if (qc.camera == c).any() or
            any(k[0] == c for k in qc.lost_pred)}


def blender_mark_locations(uv_px, K, dist, depth_mm):
    """Camera-local Blender positions (mm) of image points, ``depth_mm`` in front of the camera.

    The Blender overlay renders a pinhole image and resamples it through the lens distortion
    (``blender_addon/mdh_blender/data.distortion_uv_map``); a mark placed on the ray of the
    undistorted point lands exactly at ``uv_px`` of the distorted video. Blender's camera looks
    along its local -z with y up; OpenCV's along +z with y down.

    Parameters
    ----------
    uv_px : array-like (N, 2)
        Distorted image points, px (NaN rows stay NaN).
    K : array-like (3, 3)
    dist : array-like
        OpenCV distortion coefficients.
    depth_mm : float
        Distance along the optical axis.

    Returns
    -------
    ndarray (N, 3)
        ``(x, y, z)`` in the Blender camera object's local frame, mm.
    """
    from mdh_core.geometry.camera import undistort_points

    uv = np.asarray(uv_px, float).reshape(-1, 2)
    out = np.full((len(uv), 3), np.nan)
    ok = np.isfinite(uv).all(axis=1)
    if ok.any():
        xy = undistort_points(uv[ok], np.asarray(K, float), np.asarray(dist, float))
        out[ok] = np.column_stack([depth_mm * xy[:, 0], -depth_mm * xy[:, 1], np.full(int(ok.sum()), -depth_mm)])
    return out
