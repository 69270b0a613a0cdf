"""Corrections of 2-D tracks (docs/contract.md "Corrections"): ``frame,camera,target,action,u,v``.

A person's fixes to what the tracker measured, named by ``[tracking] corrections`` and applied
to the 2-D tracks before solving, by every verb that solves (``mdh solve``, ``mdh run``,
``mdh batch run``: all go through :func:`mdh_core.solve.solver.solve_case`, which calls
:func:`correct_case_tracks`). ``tracks.csv`` stays what the tracker measured; the solve result
(and ``summary.json``) reports what was applied.

Actions
-------
``drop``
    Remove the measurement of ``target`` in ``frame`` of ``camera``. ``u, v`` are ignored
    (may be empty). A ``drop`` row that matches no track row is reported (``unmatched``), not
    an error: the tracker may not have measured that target this time.
``set``
    Replace that measurement by ``(u, v)`` px; where there is no such row, the row is added.
    The user asserts the position, so a set row gets quality 1.0 (when the tracks carry
    qualities; NaN otherwise, as the rest of them).

Checks (one-line :class:`MdhInputError` naming file and row): missing columns, an unknown
action, a ``set`` row without finite ``u, v``, an unknown camera or target, a frame past the
camera's video (when its length is known), two rows for the same frame, camera and target.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mdh_core.errors import MdhInputError
from mdh_core.io.tables import Tracks, _ints, _read_rows, _strings

CORRECTION_COLUMNS = ("frame", "camera", "target", "action", "u", "v")
#: Columns every corrections file must have; ``u, v`` may be left out of a file of drops only.
REQUIRED_COLUMNS = ("frame", "camera", "target", "action")
ACTIONS = ("drop", "set")
#: Quality given to a row a ``set`` correction writes (the user asserts the position).
SET_QUALITY = 1.0


@dataclass(frozen=True)
class Corrections:
    """Rows of a corrections file, as read.

    Attributes
    ----------
    frame : ndarray of int, shape (N,)
    camera, target, action : ndarray of str (object), shape (N,)
        ``action`` is ``"drop"`` or ``"set"``.
    uv_px : ndarray, shape (N, 2)
        The position of a ``set`` row, px; NaN for ``drop`` rows.
    line : ndarray of int, shape (N,)
        1-based line of each row in the file, for messages.
    source : str
        The file.
    """

    frame: np.ndarray
    camera: np.ndarray
    target: np.ndarray
    action: np.ndarray
    uv_px: np.ndarray
    line: np.ndarray
    source: str = ""

    def __len__(self):
        return len(self.frame)


def _coordinate(path, cols, name, lines, action):
    """Column ``u`` or ``v``: a finite number on ``set`` rows, empty or a number on ``drop`` rows."""
    raw = cols.get(name, [""] * len(lines))
    out = np.full(len(lines), np.nan)
    for i, s in enumerate(raw):
        if s == "":
            if action[i] == "set":
                raise MdhInputError(f"{path}: row {lines[i]}: action set needs {name} (px), the row has none")
            continue
        try:
            out[i] = float(s)
        except ValueError:
            raise MdhInputError(f"{path}: row {lines[i]}: column {name} is not a number ({s!r})")
        if action[i] == "set" and not math.isfinite(out[i]):
            raise MdhInputError(f"{path}: row {lines[i]}: action set needs a finite {name}, got {s}")
    return out


def read_corrections(path, cameras=None, targets=None, n_frames=None):
    """Read and check a ``frame,camera,target,action,u,v`` table.

    Parameters
    ----------
    path : path-like
    cameras : collection of str, optional
        The case's camera ids: a row naming another camera is an error.
    targets : collection of str, optional
        The case's target ids (car and bodies): a row naming another target is an error.
    n_frames : dict camera -> int, optional
        Frames of each camera's video, where known: a row at or past that frame is an error.

    Returns
    -------
    Corrections

    Raises
    ------
    MdhInputError
        One line naming the file, the row and what is wrong.
    """
    path = Path(path)
    cols, lines = _read_rows(path, REQUIRED_COLUMNS, "corrections")
    frame = _ints(path, cols, "frame", lines)
    camera = _strings(path, cols, "camera", lines)
    target = _strings(path, cols, "target", lines)
    action = np.asarray([a.lower() for a in _strings(path, cols, "action", lines)], dtype=object)
    for i, a in enumerate(action):
        if a not in ACTIONS:
            raise MdhInputError(f"{path}: row {lines[i]}: unknown action {cols['action'][i]!r}; use {' or '.join(ACTIONS)}")
    uv = np.column_stack([_coordinate(path, cols, c, lines, action) for c in "uv"]) if len(lines) else np.zeros((0, 2))
    n_frames = n_frames or {}
    seen = {}
    for i in range(len(lines)):
        if cameras is not None and camera[i] not in cameras:
            raise MdhInputError(f"{path}: row {lines[i]}: unknown camera {camera[i]!r} "
                                f"(the case has {', '.join(sorted(cameras))})")
        if targets is not None and target[i] not in targets:
            raise MdhInputError(f"{path}: row {lines[i]}: unknown target {target[i]!r} (not in the case's target files)")
        n = n_frames.get(camera[i])
        if n is not None and frame[i] >= n:
            raise MdhInputError(f"{path}: row {lines[i]}: frame {frame[i]} is past the last frame of camera "
                                f"{camera[i]!r} (frames 0..{n - 1})")
        key = (int(frame[i]), str(camera[i]), str(target[i]))
        if key in seen:
            raise MdhInputError(f"{path}: row {lines[i]}: a second correction of target {target[i]!r} in frame "
                                f"{frame[i]} of camera {camera[i]!r} (also row {seen[key]}); give one per measurement")
        seen[key] = int(lines[i])
    return Corrections(frame, camera, target, action, uv, np.asarray(lines, dtype=int), str(path))


def apply_corrections(tracks, corrections):
    """Apply corrections to 2-D tracks.

    Parameters
    ----------
    tracks : Tracks
        N rows.
    corrections : Corrections

    Returns
    -------
    corrected : Tracks
        ``tracks`` without the dropped rows, with the set rows replaced and the set rows that
        matched no row appended (quality :data:`SET_QUALITY` where the tracks carry qualities,
        else NaN). Row order otherwise kept.
    report : dict
        ``file``; ``rows`` (corrections read); ``applied``: action -> camera -> rows that
        changed the tracks (a ``set`` that added a row included); ``added``: camera -> rows a
        ``set`` added; ``unmatched``: list of ``{row, frame, camera, target, action}`` of the
        ``drop`` rows that matched no track row.
    """
    key_row = {(int(f), str(c), str(t)): i for i, (f, c, t) in enumerate(zip(tracks.frame, tracks.camera, tracks.target))}
    keep = np.ones(len(tracks), dtype=bool)
    uv = tracks.uv_px.astype(float, copy=True)
    quality = tracks.quality.astype(float, copy=True)
    has_quality = bool(np.isfinite(quality).any())
    set_q = SET_QUALITY if has_quality else np.nan
    applied = {a: {} for a in ACTIONS}
    added = {}
    new = ([], [], [], [])                       # frame, camera, target, uv of added rows
    unmatched = []
    for j in range(len(corrections)):
        f, c, t, a = int(corrections.frame[j]), str(corrections.camera[j]), str(corrections.target[j]), corrections.action[j]
        i = key_row.get((f, c, t))
        if a == "drop":
            if i is None:
                unmatched.append({"row": int(corrections.line[j]), "frame": f, "camera": c, "target": t, "action": a})
                continue
            keep[i] = False
        elif i is None:
            for lst, val in zip(new, (f, c, t, corrections.uv_px[j])):
                lst.append(val)
            added[c] = added.get(c, 0) + 1
        else:
            uv[i] = corrections.uv_px[j]
            quality[i] = set_q
        applied[a][c] = applied[a].get(c, 0) + 1
    n_new = len(new[0])
    corrected = Tracks(
        np.concatenate([tracks.frame[keep], np.asarray(new[0], dtype=np.int64)]),
        np.concatenate([tracks.camera[keep], np.asarray(new[1], dtype=object)]),
        np.concatenate([tracks.target[keep], np.asarray(new[2], dtype=object)]),
        np.concatenate([uv[keep], np.asarray(new[3], dtype=float).reshape(n_new, 2)]),
        np.concatenate([quality[keep], np.full(n_new, set_q)]),
        tracks.source)
    report = {"file": corrections.source, "rows": len(corrections), "applied": applied, "added": added,
              "unmatched": unmatched}
    return corrected, report


def video_frame_counts(case):
    """Frames of each camera's video where it exists and its header opens: camera -> int."""
    from mdh_core.io.video import open_video

    out = {}
    for cam_id, spec in case.cameras.items():
        if spec.video is None or not Path(spec.video).exists():
            continue
        try:
            reader = open_video(spec.video)
        except MdhInputError:
            continue                             # reported by the verbs that read the video
        try:
            out[cam_id] = len(reader)
        finally:
            reader.close()
    return out


def correct_case_tracks(case, tracks, n_frames=None):
    """The case's ``[tracking] corrections`` applied to ``tracks`` (the solvers' one entry point).

    Parameters
    ----------
    case : mdh_core.io.case.Case
    tracks : Tracks
    n_frames : dict camera -> int, optional
        Frames of each camera's video; default: read from the videos' headers where they exist.

    Returns
    -------
    tracks : Tracks
        Corrected (``tracks`` itself when the case names no corrections).
    report : dict or None
        As :func:`apply_corrections`; None without corrections. Drop rows that matched nothing
        are also reported by ``warnings.warn`` (one line).
    """
    path = getattr(case.tracking, "corrections", None)
    if path is None:
        return tracks, None
    if not Path(path).is_file():
        raise MdhInputError(f"{case.path}: [tracking] corrections: file not found ({path})")
    if n_frames is None:
        n_frames = video_frame_counts(case)
    corr = read_corrections(path, cameras=set(case.cameras), targets=case.all_target_ids(), n_frames=n_frames)
    corrected, report = apply_corrections(tracks, corr)
    if report["unmatched"]:
        u = report["unmatched"][0]
        warnings.warn(f"{path}: {len(report['unmatched'])} drop row(s) matched no track row (first: row {u['row']}, "
                      f"target {u['target']!r} in frame {u['frame']} of camera {u['camera']!r})", stacklevel=2)
    return corrected, report


def format_corrections(report):
    """One line for a person: what the corrections changed (``mdh solve``, ``mdh run``)."""
    if report is None:
        return ""
    parts = []
    for a in ACTIONS:
        n = sum(report["applied"][a].values())
        per_cam = ", ".join(f"{c} {k}" for c, k in sorted(report["applied"][a].items()))
        parts.append(f"{n} {a}" + (f" ({per_cam})" if per_cam else ""))
    n_add = sum(report["added"].values())
    line = f"corrections {report['file']}: " + ", ".join(parts)
    if n_add:
        line += f"; {n_add} of the set rows added a measurement"
    if report["unmatched"]:
        line += f"; {len(report['unmatched'])} drop row(s) matched nothing"
    return line
