"""Tracking QA of a solved case: every 2-D observation against the solution, and the targets lost.

One pass over the tracks (numpy, per camera and owner) gives each observation's reprojection
residual after the solve; the tracker's ``tracking_report.json`` and the gaps in the tracks give
the frames each target was lost in, and the solved poses where it should have been. From these:
``tracking_qc.csv`` (one row per camera and target, :func:`write_tracking_qc`), the heat map
``qc_residuals.png`` (:func:`mdh_core.show.plots.plot_qc_residuals`) and the target marks of
``overlay.mp4`` (:func:`mdh_core.show.pictures.write_overlay`).

Colours: a residual below :data:`RESIDUAL_GOOD_PX` is green, below :data:`RESIDUAL_FAIR_PX`
yellow, above it red; an observation is an outlier (magenta) when its residual exceeds the
solver's rejection threshold :data:`mdh_core.solve.pose.OUTLIER_RESIDUAL_PX` or the integrity
checks rejected its frame's pose; lost targets are grey.
"""

from __future__ import annotations

import csv
import warnings
from dataclasses import dataclass, field

import numpy as np

from mdh_core.geometry.camera import project_points
from mdh_core.geometry.transforms import invert_transform
from mdh_core.solve.pose import OUTLIER_RESIDUAL_PX

#: Residual classes (px): below GOOD green, below FAIR yellow, above red; above
#: OUTLIER_RESIDUAL_PX (the solver's rejection threshold) an outlier.
RESIDUAL_GOOD_PX = 0.1
RESIDUAL_FAIR_PX = 0.3
#: Colours (RGB 0..255) of the classes, shared by the overlay rings and the heat map.
GOOD_RGB = (40, 200, 60)
FAIR_RGB = (245, 210, 30)
BAD_RGB = (230, 40, 30)
OUTLIER_RGB = (230, 30, 230)
LOST_RGB = (150, 150, 150)
#: The lost targets' dashed rings in the overlay: a lighter grey (over a black outline) that shows on video.
LOST_MARK_RGB = (215, 215, 215)
#: Observation measured but without a usable pose in its frame (not solved, or filled).
UNSOLVED_RGB = (90, 170, 255)
#: Owner name of the car's targets in ``tracking_qc.csv``.
CAR_OWNER = "car"
#: The reason given for frames without a row that the tracker's report does not name.
NO_ROW_REASON = "no row in the tracks"
#: Columns of ``tracking_qc.csv``.
QC_COLUMNS = ("camera", "target", "owner", "rows_tracked", "frames_lost", "lost_reasons", "mean_quality",
              "rows_solved", "residual_rms_px", "residual_max_px", "outlier_frames")
#: Pose statuses whose frames give a residual (``filled`` poses are interpolated, ``rejected`` not trusted).
RESIDUAL_STATUSES = ("ok", "suspect")


def residual_class_rgb(residual_px, outlier=False):
    """The colour (RGB) of a residual's class; NaN (no usable pose) is :data:`UNSOLVED_RGB`."""
    if outlier:
        return OUTLIER_RGB
    if not np.isfinite(residual_px):
        return UNSOLVED_RGB
    if residual_px < RESIDUAL_GOOD_PX:
        return GOOD_RGB
    if residual_px < RESIDUAL_FAIR_PX:
        return FAIR_RGB
    return BAD_RGB


@dataclass
class TrackingQC:
    """Every observation of a case against its solution, and the frames each target was lost.

    Attributes
    ----------
    frame : ndarray of int (M,)
        Case frame of each observation (video frame + the camera's ``frame_shift``).
    camera, target, owner : ndarray of str (M,)
    uv_px : ndarray (M, 2)
        Measured position (after the case's corrections), px of the camera's video.
    uv_pred_px : ndarray (M, 2)
        Where the solution projects the target (NaN without a usable pose).
    residual_px : ndarray (M,)
        ``|uv - uv_pred|``; NaN where the owner's pose is missing, ``filled`` or ``rejected``.
    outlier : ndarray of bool (M,)
        Residual above ``outlier_px`` or the owner's pose ``rejected`` in that frame.
    quality : ndarray (M,)
    lost : dict (camera, target) -> ndarray of int
        Case frames the target had no row in: the tracker's report ranges and the gaps
        between its first and last row.
    lost_reasons : dict (camera, target) -> dict reason -> number of frames
    lost_pred : dict (camera, case frame) -> list of (target, uv_pred_px (2,))
        Where the solution puts the lost targets (frames with usable poses only).
    outlier_px : float
        The solver's rejection threshold of this solution, px (``SolveResult.outlier_px``;
        :data:`~mdh_core.solve.pose.OUTLIER_RESIDUAL_PX` for a solution without one).
    """

    frame: np.ndarray
    camera: np.ndarray
    target: np.ndarray
    owner: np.ndarray
    uv_px: np.ndarray
    uv_pred_px: np.ndarray
    residual_px: np.ndarray
    outlier: np.ndarray
    quality: np.ndarray
    lost: dict = field(default_factory=dict)
    lost_reasons: dict = field(default_factory=dict)
    lost_pred: dict = field(default_factory=dict)
    outlier_px: float = OUTLIER_RESIDUAL_PX

    def __len__(self):
        return len(self.frame)

    def at(self, camera, frame):
        """Indices of the observations of ``camera`` in case frame ``frame``."""
        return np.flatnonzero((self.camera == camera) & (self.frame == frame))


def _pose_lookup(track):
    """frame -> row index of a PoseTrack (sorted arrays for vectorised lookups)."""
    order = np.argsort(track.frame, kind="stable")
    return track.frame[order], order


def _rows_of(lookup, frames):
    """Row index per frame (-1 where the track has no row)."""
    f_sorted, order = lookup
    if not len(f_sorted):
        return np.full(len(frames), -1)
    pos = np.clip(np.searchsorted(f_sorted, frames), 0, len(f_sorted) - 1)
    return np.where(f_sorted[pos] == frames, order[pos], -1)


def _predict(case, cam, owner, pts_mm, frames, cam_tracks, body_tracks):
    """Projected positions (N, 2) of owner points in ``cam`` per case frame, NaN without a usable
    pose; and (N,) the owner pose's status ("" for the car, "none" where there is no pose)."""
    n = len(frames)
    uv = np.full((n, 2), np.nan)
    status = np.full(n, "none", dtype=object)
    ct = cam_tracks.get(cam)
    if ct is None:
        return uv, status
    ci = _rows_of(_pose_lookup(ct), frames)
    if owner == CAR_OWNER:
        ok = ci >= 0
        status[ok] = ""
        T = invert_transform(ct.T_car_from_body[ci[ok]]) if ok.any() else np.zeros((0, 4, 4))
    else:
        bt = body_tracks.get(owner)
        if bt is None:
            return uv, status
        bi = _rows_of(_pose_lookup(bt), frames)
        from mdh_core.io.tables import status_of

        st = status_of(bt)
        have = (ci >= 0) & (bi >= 0)
        status[have] = st[bi[have]]
        ok = have & np.isin(status, RESIDUAL_STATUSES)
        T = (invert_transform(ct.T_car_from_body[ci[ok]]) @ bt.T_car_from_body[bi[ok]]) if ok.any() \
            else np.zeros((0, 4, 4))
    if ok.any():
        cal = case.cameras[cam].calibration
        p_cam = np.einsum("nij,nj->ni", T[:, :3, :3], pts_mm[ok]) + T[:, :3, 3]
        good = p_cam[:, 2] > 1.0
        uv_ok = np.full((int(ok.sum()), 2), np.nan)
        uv_ok[good] = project_points(p_cam[good], cal.K, cal.dist)
        uv[ok] = uv_ok
    return uv, status


def _lost_frames(tracks_video, report, shift):
    """(camera, target) -> (case frames without a row, {frame: reason})."""
    lost = {}
    by_key = {}
    for cam, tgt, f in zip(tracks_video.camera, tracks_video.target, tracks_video.frame):
        by_key.setdefault((str(cam), str(tgt)), []).append(int(f))
    for (cam, tgt), frames in by_key.items():
        fr = np.unique(frames)
        gaps = np.setdiff1d(np.arange(fr[0], fr[-1] + 1), fr)
        if len(gaps):
            lost[(cam, tgt)] = dict.fromkeys(gaps.tolist(), NO_ROW_REASON)
    for cam, targets in ((report or {}).get("cameras") or {}).items():
        for tgt, ranges in targets.items():
            have = set(by_key.get((cam, tgt), ()))
            d = lost.setdefault((cam, tgt), {})
            for r in ranges:
                for f in range(int(r["from_frame"]), int(r["to_frame"]) + 1):
                    if f not in have:
                        d[f] = str(r["reason"])
    out = {}
    for (cam, tgt), d in lost.items():
        if d:
            s = shift.get(cam, 0)
            out[(cam, tgt)] = {f + s: why for f, why in sorted(d.items())}
    return out


def tracking_qc(case, tracks, solution, report=None, n_frames=None):
    """Residuals of every observation after the solve, and the lost targets.

    Parameters
    ----------
    case : mdh_core.io.case.Case
    tracks : mdh_core.io.tables.Tracks
        As measured (video frames); the case's corrections are applied here as the solver does.
    solution : mdh_core.solve.solver.SolveResult
    report : dict, optional
        ``tracking_report.json`` as read (``{"cameras": {camera: {target: [{"from_frame",
        "to_frame", "reason"}]}}}``, video frames).
    n_frames : dict camera -> int, optional
        For the corrections (see :func:`mdh_core.io.corrections.correct_case_tracks`).

    Returns
    -------
    TrackingQC
    """
    from mdh_core.io.corrections import correct_case_tracks
    from mdh_core.io.timing import tracks_in_case_frames

    with warnings.catch_warnings():        # the solver has warned about the same rows already
        warnings.simplefilter("ignore")
        tracks, _ = correct_case_tracks(case, tracks, n_frames=n_frames)
    shift = {c: spec.frame_shift for c, spec in case.cameras.items()}
    lost_video = _lost_frames(tracks, report, shift)
    tracks, _ = tracks_in_case_frames(case, tracks)

    point_of = {str(t): (CAR_OWNER, p) for t, p in zip(case.car_targets.ids, case.car_targets.xyz_mm)}
    for name, body in case.bodies.items():
        point_of.update({str(t): (name, p) for t, p in zip(body.targets.ids, body.targets.xyz_mm)})
    cam_tracks = {t.name: t for t in solution.cameras if len(t)}
    body_tracks = {t.name: t for t in solution.bodies if len(t)}

    M = len(tracks)
    target = np.asarray(tracks.target).astype(str).astype(object)
    camera = np.asarray(tracks.camera).astype(str).astype(object)
    owner = np.array([point_of.get(t, ("?", None))[0] for t in target], dtype=object)
    pts = np.array([point_of[t][1] if t in point_of else (np.nan,) * 3 for t in target], float).reshape(-1, 3)
    frame = np.asarray(tracks.frame, dtype=np.int64)
    uv = np.asarray(tracks.uv_px, float).reshape(-1, 2)
    pred = np.full((M, 2), np.nan)
    status = np.full(M, "none", dtype=object)
    for cam in dict.fromkeys(camera):
        for own in dict.fromkeys(owner[camera == cam]):
            m = np.flatnonzero((camera == cam) & (owner == own))
            pred[m], status[m] = _predict(case, cam, own, pts[m], frame[m], cam_tracks, body_tracks)
    residual = np.linalg.norm(uv - pred, axis=1)
    with np.errstate(invalid="ignore"):
        outlier_px = float(getattr(solution, "outlier_px", OUTLIER_RESIDUAL_PX))
        outlier = (residual > outlier_px) | (status == "rejected")

    lost, reasons, lost_pred = {}, {}, {}
    for (cam, tgt), d in lost_video.items():
        fr = np.fromiter(d.keys(), dtype=np.int64, count=len(d))
        lost[(cam, tgt)] = fr
        counts = {}
        for why in d.values():
            counts[why] = counts.get(why, 0) + 1
        reasons[(cam, tgt)] = counts
        if tgt in point_of and cam in case.cameras:
            own, p = point_of[tgt]
            uvp, _ = _predict(case, cam, own, np.tile(p, (len(fr), 1)), fr, cam_tracks, body_tracks)
            for f, u in zip(fr, uvp):
                if np.isfinite(u).all():
                    lost_pred.setdefault((cam, int(f)), []).append((tgt, u))
    q = np.asarray(tracks.quality, float) if tracks.quality is not None else np.full(M, np.nan)
    return TrackingQC(frame, camera, target, owner, uv, pred, residual, outlier, q, lost, reasons, lost_pred,
                      outlier_px)


def qc_table(qc, case=None):
    """One row per camera and target of a :class:`TrackingQC` (the rows of ``tracking_qc.csv``).

    Parameters
    ----------
    qc : TrackingQC
    case : mdh_core.io.case.Case, optional
        Names the owner of targets that are only lost (never tracked).

    Returns
    -------
    list of dict
        Keys :data:`QC_COLUMNS`: ``rows_tracked`` (observations), ``frames_lost`` and
        ``lost_reasons`` (``"reason: n; ..."``, most frames first), ``mean_quality`` (of the
        observations), ``rows_solved`` (observations with a residual), ``residual_rms_px`` and
        ``residual_max_px`` over those (outliers included), ``outlier_frames``; sorted by camera,
        owner, target. NaN where there is nothing to average.
    """
    owner_of = {}
    if case is not None:
        owner_of.update({str(t): CAR_OWNER for t in case.car_targets.ids})
        for name, body in case.bodies.items():
            owner_of.update({str(t): name for t in body.targets.ids})
    owner_of.update(zip(qc.target, qc.owner))
    keys = set(zip(qc.camera, qc.target)) | set(qc.lost)
    order = np.lexsort((qc.target.astype(str), qc.camera.astype(str))) if len(qc) else np.zeros(0, int)
    groups = {}
    for i in order:
        groups.setdefault((qc.camera[i], qc.target[i]), []).append(i)
    rows = []
    for cam, tgt in keys:
        idx = np.asarray(groups.get((cam, tgt), []), dtype=np.int64)
        r = qc.residual_px[idx]
        solved = r[np.isfinite(r)]
        q = qc.quality[idx]
        why = qc.lost_reasons.get((cam, tgt), {})
        rows.append({
            "camera": cam, "target": tgt, "owner": owner_of.get(tgt, "?"),
            "rows_tracked": int(len(idx)),
            "frames_lost": int(len(qc.lost.get((cam, tgt), ()))),
            "lost_reasons": "; ".join(f"{k}: {v}" for k, v in sorted(why.items(), key=lambda kv: (-kv[1], kv[0]))),
            "mean_quality": float(np.nanmean(q)) if np.isfinite(q).any() else float("nan"),
            "rows_solved": int(len(solved)),
            "residual_rms_px": float(np.sqrt(np.mean(solved ** 2))) if len(solved) else float("nan"),
            "residual_max_px": float(solved.max()) if len(solved) else float("nan"),
            "outlier_frames": int(len(np.unique(qc.frame[idx][qc.outlier[idx]]))),
        })
    rows.sort(key=lambda r: (r["camera"], r["owner"] != CAR_OWNER, r["owner"], r["target"]))
    return rows


def write_tracking_qc(path, rows):
    """Write :func:`qc_table` rows as ``tracking_qc.csv`` (atomically; NaN as an empty field).

    Parameters
    ----------
    path : path-like
    rows : list of dict
    """
    from mdh_core.io.tables import atomic_write

    def cell(v):
        if isinstance(v, float):
            return "" if not np.isfinite(v) else f"{v:.4f}"
        return v

    with atomic_write(path) as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(QC_COLUMNS)
        for r in rows:
            w.writerow([cell(r[c]) for c in QC_COLUMNS])


def read_tracking_report(path):
    """``tracking_report.json`` as a dict, or None when the file does not exist."""
    import json
    from pathlib import Path

    p = Path(path)
    if not p.is_file():
        return None
    return json.loads(p.read_text())


def residual_grid(qc, camera):
    """The heat map data of one camera: targets x case frames.

    Returns
    -------
    targets : list of (owner, target)
        Rows, the car's targets first.
    frames : ndarray of int (F,)
        Every case frame from the first to the last observation or loss of the camera.
    residual_px : ndarray (T, F)
        NaN where there is no residual.
    state : ndarray of int8 (T, F)
        0 no row (nothing known), 1 measured with a residual, 2 measured without a usable pose,
        3 outlier, 4 lost.
    """
    m = qc.camera == camera
    lost_keys = [k for k in qc.lost if k[0] == camera]
    owner_of = dict(zip(qc.target[m], qc.owner[m]))
    tg = set(qc.target[m]) | {t for _, t in lost_keys}
    targets = sorted(((owner_of.get(t, "?"), t) for t in tg), key=lambda ot: (ot[0] != CAR_OWNER, ot[0], ot[1]))
    all_f = [qc.frame[m]] + [qc.lost[k] for k in lost_keys]
    all_f = np.concatenate(all_f) if any(len(a) for a in all_f) else np.zeros(0, np.int64)
    if not len(all_f):
        return targets, np.zeros(0, np.int64), np.zeros((len(targets), 0)), np.zeros((len(targets), 0), np.int8)
    f0, f1 = int(all_f.min()), int(all_f.max())
    frames = np.arange(f0, f1 + 1)
    row = {t: k for k, (_, t) in enumerate(targets)}
    res = np.full((len(targets), len(frames)), np.nan)
    state = np.zeros((len(targets), len(frames)), np.int8)
    ri = np.array([row[t] for t in qc.target[m]], dtype=np.int64)
    fi = qc.frame[m] - f0
    r = qc.residual_px[m]
    res[ri, fi] = r
    state[ri, fi] = np.where(qc.outlier[m], 3, np.where(np.isfinite(r), 1, 2))
    for k in lost_keys:
        state[row[k[1]], qc.lost[k] - f0] = 4
    return targets, frames, res, state
