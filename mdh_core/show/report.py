"""``mdh report``: one self-contained HTML page of a run, or a comparison of several runs.

A report is a single file a lab can mail or archive: every picture is embedded as a ``data:``
URI, the style sheet is inline, there are no scripts, fonts or links to fetch. It prints to A4
(``@page`` in ``report.css``; tables rows, pictures and cards are not split across pages).

One results folder (the output of ``mdh run``) gives the run report: the case (cameras,
calibrations with their RMS when the calibration file records one, targets, meshes, the mdh
version, SHA-256 of the input files), the minimum distance per object with its uncertainty and
time, ``min_distance.png``, overlay frames at the minimum and around it (read from
``overlay.mp4``), ``animation.gif``, the tracking QA (``tracking_qc.csv`` and
``qc_residuals.png`` when the run wrote them, else the per-camera statistics of
``summary.json``), warnings, lost targets (``tracking_report.json``) and flagged frames
(``poses.csv`` rows whose status is not ``ok``).

Several results folders (or a ``mdh batch run`` output folder, which holds one results folder
per case) give the comparison: distance curves per object overlaid on the time axis of the
files (time zero = the case's time zero), a table of minima, times and intervals with the
differences to the first test, and the body trajectories in the car frame.

Only ``summary.json`` is required in a results folder; a missing optional file leaves its
section with a note. Errors are one line (:class:`mdh_core.errors.MdhInputError`) naming the
file.
"""

from __future__ import annotations

import base64
import csv
import datetime as _dt
import hashlib
import html
import io
import json
import math
import string
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mdh_core import __version__
from mdh_core.errors import MdhInputError
from mdh_core.io.tables import atomic_write

__all__ = ["RunResults", "load_run", "expand_inputs", "write_report", "run_report_html",
           "compare_report_html", "case_inputs", "file_sha256", "video_header_sha256",
           "object_interval", "flagged_frames", "lost_targets", "overlay_frames"]

_HERE = Path(__file__).resolve().parent
#: Overlay frames: the minimum's frame and this many on each side.
OVERLAY_FRAMES_EACH_SIDE = 2
#: Overlay frames are scaled to at most this width (px) and stored as JPEG of this quality.
OVERLAY_MAX_WIDTH_PX = 900
OVERLAY_JPEG_QUALITY = 82
#: Bytes of a video file hashed as its "header" (the whole file for smaller ones).
VIDEO_HEADER_BYTES = 1 << 20
#: Figure width (inches) and resolution of the comparison figures.
FIG_WIDTH_IN = 9.0
FIG_DPI = 110
#: Frames status values that are flagged in the report (poses.csv ``status``).
FLAGGED_STATUSES = ("suspect", "rejected", "filled")


# ----------------------------------------------------------------------------- reading a run
@dataclass
class RunResults:
    """One results folder, read.

    Attributes
    ----------
    folder : Path
    label : str
        Short name shown in comparisons (the folder name).
    summary : dict
        ``summary.json``.
    case_path : Path or None
        The case file (``--case``, else the one ``summary.json`` records), None when not found.
    poses, distances, tracking_qc : list of dict or None
        Rows of ``poses.csv``, ``distances.csv``, ``tracking_qc.csv`` (None when absent).
    tracking_report : dict or None
        ``tracking_report.json``.
    notes : list of str
        What is missing or could not be read (shown as warnings).
    """

    folder: Path
    label: str
    summary: dict
    case_path: Path | None
    poses: list | None = None
    distances: list | None = None
    tracking_qc: list | None = None
    tracking_report: dict | None = None
    notes: list = field(default_factory=list)


def _read_json(path):
    try:
        with open(path, encoding="utf-8") as f:
            data = json.load(f)
    except FileNotFoundError:
        raise MdhInputError(f"{path}: not found (is this a results folder of mdh run?)") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise MdhInputError(f"{path}: cannot be read ({exc})") from None
    except json.JSONDecodeError as exc:
        raise MdhInputError(f"{path}: not valid JSON (line {exc.lineno}: {exc.msg})") from None
    if not isinstance(data, dict):
        raise MdhInputError(f"{path}: a JSON object is expected")
    return data


def _read_csv(path, required=()):
    """Rows of a CSV file as dicts (None when the file does not exist)."""
    path = Path(path)
    if not path.is_file():
        return None
    try:
        with open(path, newline="", encoding="utf-8") as f:
            reader = csv.DictReader(f)
            rows = list(reader)
            header = reader.fieldnames or []
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise MdhInputError(f"{path}: cannot be read ({exc})") from None
    missing = [c for c in required if c not in header]
    if missing:
        raise MdhInputError(f"{path}: missing column(s) {', '.join(missing)}")
    return rows


def _float(path, row, key, lineno):
    try:
        return float(row[key])
    except (TypeError, ValueError):
        raise MdhInputError(f"{path}: line {lineno}: {key} = {row.get(key)!r} is not a number") from None


def _find_case(folder, summary, case):
    if case is not None:
        p = Path(case)
        if p.is_dir():
            p = p / "case.toml"
        if not p.is_file():
            raise MdhInputError(f"{p}: case file not found (--case)")
        return p
    rec = summary.get("case")
    if not isinstance(rec, str) or not rec:
        return None
    for p in (Path(rec), folder / rec, folder.parent / Path(rec).name, folder.parent / Path(rec).parent.name / "case.toml"):
        if p.is_file():
            return p
    return None


def load_run(folder, case=None, label=None):
    """Read a results folder of ``mdh run``.

    Parameters
    ----------
    folder : path-like
        Holds ``summary.json`` (required) and the run's other outputs (optional).
    case : path-like, optional
        The case file (or its folder); default: the case ``summary.json`` records.
    label : str, optional
        Name in comparisons; default the folder name.

    Returns
    -------
    RunResults

    Raises
    ------
    MdhInputError
        No folder, no or broken ``summary.json``, a CSV without its columns, ``--case`` missing.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise MdhInputError(f"{folder}: results folder not found")
    summary = _read_json(folder / "summary.json")
    if not isinstance(summary.get("objects", {}), dict):
        raise MdhInputError(f"{folder / 'summary.json'}: 'objects' must be a table of objects")
    run = RunResults(folder=folder, label=label or folder.resolve().name, summary=summary,
                     case_path=_find_case(folder, summary, case))
    if run.case_path is None:
        run.notes.append(f"case file {summary.get('case')!r} (recorded in summary.json) not found: "
                         "case, calibrations and input hashes are not shown (use --case)")
    run.poses = _read_csv(folder / "poses.csv", ("frame", "time_ms", "body", "x", "y", "z"))
    run.distances = _read_csv(folder / "distances.csv", ("frame", "time_ms", "body", "object", "distance_mm"))
    run.tracking_qc = _read_csv(folder / "tracking_qc.csv", ("camera", "target"))
    if (folder / "tracking_report.json").is_file():
        run.tracking_report = _read_json(folder / "tracking_report.json")
    for name, rows in (("poses.csv", run.poses), ("distances.csv", run.distances)):
        if rows is None:
            run.notes.append(f"{name} not in the results folder")
    return run


def expand_inputs(paths):
    """Results folders named on the command line; a batch output folder gives its case folders.

    Parameters
    ----------
    paths : list of path-like
        Results folders (``summary.json`` inside) or ``mdh batch run`` output folders (one
        results folder per case; the order of their ``summary.csv`` when there is one, else by name).

    Returns
    -------
    list of Path

    Raises
    ------
    MdhInputError
        A path that is neither.
    """
    out = []
    for p in map(Path, paths):
        if not p.exists():
            raise MdhInputError(f"{p}: results folder not found")
        if (p / "summary.json").is_file() or not p.is_dir():
            out.append(p)
            continue
        subs = sorted(d for d in p.iterdir() if d.is_dir() and (d / "summary.json").is_file())
        if not subs:
            raise MdhInputError(f"{p / 'summary.json'}: not found, and no case folder of a batch "
                                "output inside holds one (is this a results folder of mdh run?)")
        order = _batch_order(p / "summary.csv")
        subs.sort(key=lambda d: (order.get(d.name, len(order)), d.name))
        out.extend(subs)
    return out


def _batch_order(summary_csv):
    rows = _read_csv(summary_csv) or []
    order = {}
    for r in rows:
        name = r.get("case") or r.get("name")
        if name:
            order.setdefault(Path(name).name, len(order))
            order.setdefault(Path(name).parent.name, len(order))
    return order


# ----------------------------------------------------------------------------- numbers
def object_interval(obj):
    """The uncertainty interval of an object's minimum in ``summary.json``, if recorded.

    Parameters
    ----------
    obj : dict
        One entry of ``summary["objects"]``.

    Returns
    -------
    tuple or None
        ``(low_mm, high_mm, label)``: from ``obj["interval_mm"]`` and ``obj["interval_level"]``
        (what ``mdh run`` writes, docs/outputs.md), or ``obj["interval"]`` (a pair, or a table with
        ``low``/``high`` or ``lo``/``hi`` or ``lower``/``upper`` keys, optional ``level``), else
        ``min +- 2 sigma_mm`` labelled ``"+-2 sigma"``, else None.
    """
    iv = obj.get("interval_mm") if obj.get("interval_mm") is not None else obj.get("interval")
    level = obj.get("interval_level") if obj.get("interval_mm") is not None else None
    lo = hi = None
    if isinstance(iv, (list, tuple)) and len(iv) == 2:
        lo, hi = iv
    elif isinstance(iv, dict):
        for k, v in iv.items():
            kl = k.lower()
            if not isinstance(v, (int, float)):
                if kl in ("level", "confidence", "kind", "method"):
                    level = v
                continue
            if kl in ("level", "confidence", "probability", "coverage"):
                level = v
            elif kl.startswith(("low", "lo_", "min")) or kl in ("lo", "lower_mm", "low_mm"):
                lo = v
            elif kl.startswith(("high", "hi_", "max", "up")) or kl in ("hi", "upper_mm", "high_mm"):
                hi = v
    if _finite(lo) and _finite(hi):
        if isinstance(level, (int, float)):
            lab = f"{level * 100:g} %" if level <= 1 else f"{level:g} %"
        else:
            lab = str(level) if level else "interval"
        return float(lo), float(hi), lab
    m, s = obj.get("min_distance_mm"), obj.get("sigma_mm")
    if _finite(m) and _finite(s):
        return float(m) - 2 * float(s), float(m) + 2 * float(s), "+-2 sigma"
    return None


def _finite(x):
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _fmt(x, nd=2, unit=""):
    if not _finite(x):
        return "—"
    return f"{x:.{nd}f}{unit}"


def flagged_frames(run):
    """Rows of ``poses.csv`` whose status is suspect, rejected or filled.

    Parameters
    ----------
    run : RunResults

    Returns
    -------
    list of dict
        ``frame`` (int), ``time_ms``, ``body``, ``status``, ``rms_px``, ``n_obs`` (as strings from the file).
    """
    out = []
    path = run.folder / "poses.csv"
    for i, r in enumerate(run.poses or [], start=2):
        st = (r.get("status") or "ok").strip()
        if st in FLAGGED_STATUSES:
            out.append({"frame": int(_float(path, r, "frame", i)), "time_ms": r.get("time_ms", ""), "body": r.get("body", ""),
                        "status": st, "rms_px": r.get("rms_px", ""), "n_obs": r.get("n_obs", "")})
    # frames summary.json flags without a poses.csv row (e.g. rejected and left out)
    seen = {(f["body"], f["frame"]) for f in out}
    for body, b in (run.summary.get("bodies") or {}).items():
        if not isinstance(b, dict):
            continue
        for st in FLAGGED_STATUSES:
            for fr in b.get(f"{st}_frames") or []:
                if isinstance(fr, (int, float)) and (body, int(fr)) not in seen:
                    out.append({"frame": int(fr), "time_ms": "", "body": body, "status": st, "rms_px": "", "n_obs": ""})
                    seen.add((body, int(fr)))
    out.sort(key=lambda f: (f["body"], f["frame"]))
    return out


def lost_targets(run):
    """Lost-target ranges of ``tracking_report.json``.

    Returns
    -------
    list of tuple
        ``(camera, target, from_frame, to_frame, reason)``.
    """
    out = []
    cams = (run.tracking_report or {}).get("cameras") or {}
    for cam, targets in cams.items():
        if not isinstance(targets, dict):
            continue
        for tgt, ranges in targets.items():
            for r in ranges if isinstance(ranges, list) else []:
                if isinstance(r, dict):
                    out.append((cam, tgt, r.get("from_frame"), r.get("to_frame"), str(r.get("reason", ""))))
    return out


# ----------------------------------------------------------------------------- case and hashes
def file_sha256(path):
    """SHA-256 (hex) of a whole file."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def video_header_sha256(path):
    """SHA-256 identifying a video without reading all of it.

    Parameters
    ----------
    path : path-like
        A video file (its first ``VIDEO_HEADER_BYTES`` bytes and its size are hashed) or an
        image folder (the sorted file names with their sizes, and the first image's bytes).

    Returns
    -------
    digest : str
    what : str
        What was hashed, for the report.
    """
    p = Path(path)
    h = hashlib.sha256()
    if p.is_dir():
        files = sorted(q for q in p.iterdir() if q.is_file())
        for q in files:
            h.update(f"{q.name}\t{q.stat().st_size}\n".encode())
        if files:
            h.update(files[0].read_bytes())
        return h.hexdigest(), f"folder: {len(files)} file names and sizes + first file"
    size = p.stat().st_size
    with open(p, "rb") as f:
        h.update(f.read(VIDEO_HEADER_BYTES))
    h.update(str(size).encode())
    return h.hexdigest(), ("whole file" if size <= VIDEO_HEADER_BYTES else f"first {VIDEO_HEADER_BYTES >> 20} MiB + size")


def case_inputs(case_path):
    """The case's inputs: cameras, calibrations, targets, meshes and their hashes.

    Parameters
    ----------
    case_path : Path

    Returns
    -------
    dict
        ``cameras`` (list of dict: id, calibration, video, orientation, image_size, focal_px,
        rms_px), ``files`` (list of (role, path, sha256, what hashed)), ``targets`` (list of
        (set, file, count)), ``meshes`` (list of (name, file)), ``raw`` (the TOML).

    Raises
    ------
    MdhInputError
        The case file is not valid TOML.
    """
    case_path = Path(case_path)
    try:
        raw = tomllib.loads(case_path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise MdhInputError(f"{case_path}: cannot be read ({exc})") from None
    except tomllib.TOMLDecodeError as exc:
        raise MdhInputError(f"{case_path}: not valid TOML ({exc})") from None
    base = case_path.parent
    files = [("case", case_path, file_sha256(case_path), "whole file")]
    info = {"cameras": [], "files": files, "targets": [], "meshes": [], "raw": raw}

    def add(role, rel, video=False):
        if not isinstance(rel, str):
            return None
        p = base / rel
        if not p.exists():
            files.append((role, p, None, "missing"))
            return None
        if video:
            files.append((role, p, *video_header_sha256(p)))
        elif p.is_file():
            files.append((role, p, file_sha256(p), "whole file"))
        return p

    for cid, c in (raw.get("cameras") or {}).items():
        if not isinstance(c, dict):
            continue
        cam = {"id": cid, "calibration": c.get("calibration"), "video": c.get("video"),
               "orientation": c.get("orientation", ""), "image_size": None, "focal_px": None, "rms_px": None}
        cp = add(f"calibration {cid}", c.get("calibration"))
        if cp is not None:
            try:
                cal = json.loads(cp.read_text(encoding="utf-8"))
            except (OSError, UnicodeDecodeError, json.JSONDecodeError):
                cal = {}
            if isinstance(cal, dict):
                cam["image_size"] = cal.get("image_size")
                K = cal.get("K")
                if isinstance(K, list) and len(K) == 3 and all(isinstance(r, list) and len(r) == 3 for r in K):
                    cam["focal_px"] = (K[0][0], K[1][1])
                rms = cal.get("rms_px")
                if isinstance(rms, dict):
                    rms = rms.get(cid)
                cam["rms_px"] = rms if _finite(rms) else None
        add(f"video {cid}", c.get("video"), video=True)
        info["cameras"].append(cam)
    sets = [("car", (raw.get("car") or {}).get("targets"))]
    sets += [(f"body {b}", s.get("targets")) for b, s in (raw.get("bodies") or {}).items() if isinstance(s, dict)]
    for name, rel in sets:
        p = add(f"targets {name}", rel)
        n = None
        if p is not None and p.is_file():
            try:
                n = max(0, sum(1 for line in p.read_text(encoding="utf-8").splitlines() if line.strip()) - 1)
            except (OSError, UnicodeDecodeError):
                n = None
        info["targets"].append((name, rel, n))
    meshes = [(f"body {b}", s.get("mesh")) for b, s in (raw.get("bodies") or {}).items() if isinstance(s, dict)]
    meshes += [(f"object {o}", s.get("mesh")) for o, s in (raw.get("objects") or {}).items() if isinstance(s, dict)]
    for name, rel in meshes:
        if rel:
            add(f"mesh {name}", rel)
            info["meshes"].append((name, rel))
    tr = raw.get("tracking") or {}
    if isinstance(tr, dict):
        add("seeds", tr.get("seeds"))
        add("corrections", tr.get("corrections"))
    return info


# ----------------------------------------------------------------------------- pictures
def _data_uri(data, mime):
    return f"data:{mime};base64,{base64.b64encode(data).decode('ascii')}"


def _file_uri(path):
    mime = {".png": "image/png", ".gif": "image/gif", ".jpg": "image/jpeg", ".jpeg": "image/jpeg"}[path.suffix.lower()]
    return _data_uri(path.read_bytes(), mime)


def _figure_png(fig):
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=FIG_DPI)
    return buf.getvalue()


def _overlay_first_frame(case_path):
    """Case frame of the overlay's first picture (the largest camera frame shift), 0 if unknown."""
    if case_path is None:
        return 0
    try:
        from mdh_core.io.case import load_case

        case = load_case(case_path)
        shifts = [c.frame_shift for c in case.cameras.values() if c.video is not None]
        return max(shifts) if shifts else 0
    except Exception:  # noqa: BLE001 - a case that no longer loads only costs the frame labels
        return 0


def overlay_frames(run, frames):
    """Frames of ``overlay.mp4`` as JPEG data URIs.

    Parameters
    ----------
    run : RunResults
    frames : list of int
        Case frames wanted.

    Returns
    -------
    list of (int, str)
        ``(frame, data URI)`` of the frames the video has, in the order asked.
    """
    path = run.folder / "overlay.mp4"
    if not path.is_file() or not frames:
        return []
    import cv2

    first = _overlay_first_frame(run.case_path)
    cap = cv2.VideoCapture(str(path))
    out = []
    try:
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        for f in frames:
            i = f - first
            if not 0 <= i < max(n, 0):
                continue
            cap.set(cv2.CAP_PROP_POS_FRAMES, i)
            ok, img = cap.read()
            if not ok or img is None:
                continue
            h, w = img.shape[:2]
            if w > OVERLAY_MAX_WIDTH_PX:
                img = cv2.resize(img, (OVERLAY_MAX_WIDTH_PX, int(round(h * OVERLAY_MAX_WIDTH_PX / w))),
                                 interpolation=cv2.INTER_AREA)
            ok, jpg = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, OVERLAY_JPEG_QUALITY])
            if ok:
                out.append((f, _data_uri(jpg.tobytes(), "image/jpeg")))
    finally:
        cap.release()
    return out


def _frames_around(run, centre):
    name = "distances.csv" if run.distances else "poses.csv"
    fr = sorted({int(_float(run.folder / name, r, "frame", i))
                 for i, r in enumerate(run.distances or run.poses or [], start=2)})
    if not fr:
        return [centre]
    step = max(1, round(len(fr) / 20))
    want = [centre + k * step for k in range(-OVERLAY_FRAMES_EACH_SIDE, OVERLAY_FRAMES_EACH_SIDE + 1)]
    return [f for f in want if fr[0] <= f <= fr[-1]]


# ----------------------------------------------------------------------------- HTML pieces
def _e(x):
    return html.escape(str(x), quote=True)


def _table(header, rows, num=(), row_class=None, wide=False, break_underscores=False):
    """An HTML table; ``num``: indices of right-aligned columns; ``row_class(i)``: a class per row;
    ``wide``: the page's width; ``break_underscores``: headers may wrap after ``_`` (file column names)."""
    def th(c):
        return _e(c).replace("_", "_<wbr>") if break_underscores else _e(c)
    h = "".join(f'<th class="num">{th(c)}</th>' if i in num else f"<th>{th(c)}</th>" for i, c in enumerate(header))
    body = []
    for k, r in enumerate(rows):
        cls = row_class(k) if row_class else ""
        cells = "".join(c if isinstance(c, _Raw) else (f'<td class="num">{_e(c)}</td>' if i in num else f"<td>{_e(c)}</td>")
                        for i, c in enumerate(r))
        body.append(f'<tr class="{_e(cls)}">{cells}</tr>' if cls else f"<tr>{cells}</tr>")
    cls = ' class="wide"' if wide else ""
    return f"<table{cls}><thead><tr>{h}</tr></thead><tbody>{''.join(body)}</tbody></table>"


def _path_cell(p):
    """A table cell holding a path: it may wrap anywhere (a long path must not widen the page)."""
    return _Raw(f'<td class="path">{_e(str(p))}</td>')


def _kv_table(pairs):
    rows = "".join(f"<tr><th>{_e(k)}</th><td>{_e(v)}</td></tr>" for k, v in pairs)
    return f'<table class="kv"><tbody>{rows}</tbody></table>'


class _Raw(str):
    """A table cell already written as HTML (``<td ...>...</td>``)."""


def _figure(uri, caption, alt, cls=""):
    c = f' class="{cls}"' if cls else ""
    return (f'<figure{c}><img src="{uri}" alt="{_e(alt)}">'
            f"<figcaption>{_e(caption)}</figcaption></figure>")


def _page(title, body):
    tpl = string.Template((_HERE / "report.html").read_text(encoding="utf-8"))
    css = (_HERE / "report.css").read_text(encoding="utf-8")
    now = _dt.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z")
    return tpl.substitute(title=_e(title), css=css, body=body, version=_e(__version__), generated=_e(now))


def _minima_section(run):
    objs = run.summary.get("objects") or {}
    if not objs:
        return "<h2>Minimum distance</h2><p>summary.json lists no object.</p>"
    cards, rows = [], []
    for name, o in objs.items():
        if not isinstance(o, dict):
            continue
        iv = object_interval(o)
        ivs = f"[{iv[0]:.2f}, {iv[1]:.2f}] mm ({iv[2]})" if iv else "—"
        m = o.get("min_distance_mm")
        cards.append(f'<div class="card"><div class="muted">{_e(o.get("body", ""))} – {_e(name)}</div>'
                     f'<div class="big"><span class="min-mm" data-object="{_e(name)}">{_e(_fmt(m))}</span> mm</div>'
                     f'<div>at {_e(_fmt(o.get("time_ms"), 1))} ms (frame {_e(o.get("frame", "—"))})</div>'
                     f'<div class="muted">1 sigma {_e(_fmt(o.get("sigma_mm"), 3))} mm; {_e(ivs)}</div></div>')
        bp, op = o.get("body_point_car_mm"), o.get("object_point_car_mm")
        pt = (lambda p: ", ".join(f"{v:.1f}" for v in p) if isinstance(p, list) and all(map(_finite, p)) else "—")
        rows.append((name, o.get("body", ""), _fmt(m), _fmt(o.get("sigma_mm"), 3), ivs, _fmt(o.get("time_ms"), 1),
                     o.get("frame", "—"), pt(bp), pt(op)))
    table = _table(("object", "body", "minimum mm", "sigma mm", "interval", "time ms", "frame",
                    "body point (car, mm)", "object point (car, mm)"), rows, num=(2, 3, 5, 6))
    return f'<h2>Minimum distance per object</h2><div class="key">{"".join(cards)}</div>{table}'


def _case_section(run, info):
    s = run.summary
    out = ["<h2>Case</h2>"]
    meta = [("results folder", str(run.folder.resolve())), ("case file", str(run.case_path) if run.case_path else "not found"),
            ("fps", _fmt(s.get("fps"), 1)), ("mdh (report)", __version__)]
    if s.get("mdh_version"):
        meta.append(("mdh (run)", s["mdh_version"]))
    out.append(_kv_table(meta))
    if info is None:
        return "".join(out)
    cams = []
    for c in info["cameras"]:
        size = "×".join(map(str, c["image_size"])) if isinstance(c["image_size"], list) else "—"
        f = f"{c['focal_px'][0]:.1f} / {c['focal_px'][1]:.1f}" if c["focal_px"] else "—"
        cams.append((c["id"], c["calibration"] or "—", c["video"] or "—", c["orientation"], size, f,
                     _fmt(c["rms_px"], 3) if c["rms_px"] is not None else "not recorded"))
    out.append("<h3>Cameras and calibrations</h3>")
    out.append(_table(("camera", "calibration", "video", "orientation", "image px", "fx / fy px", "calib RMS px"),
                      cams, num=(5, 6)))
    out.append("<h3>Targets and meshes</h3>")
    rows = [(n, rel or "—", "" if k is None else k) for n, rel, k in info["targets"]]
    rows += [(n, rel, "mesh") for n, rel in info["meshes"]]
    out.append(_table(("set", "file", "targets"), rows, num=(2,)))
    out.append("<h3>Input files (SHA-256)</h3>")
    rows = [(role, _rel(p, run.case_path.parent), _Raw(f'<td class="hash">{_e(h or "missing")}</td>'), what)
            for role, p, h, what in info["files"]]
    out.append(_table(("input", "file", "sha256", "hashed"), rows, wide=True))
    return "".join(out)


def _rel(p, base):
    try:
        return str(Path(p).relative_to(base))
    except ValueError:
        return str(p)


def _qa_section(run):
    out = ['<h2>Tracking quality</h2>']
    qc = run.tracking_qc
    if qc:
        cols = list(qc[0].keys())
        numeric = {i for i, c in enumerate(cols) if c not in ("camera", "target", "owner", "lost_reasons", "outlier_frames")}

        def cls(k):
            r = qc[k]
            try:
                return "suspect" if float(r.get("frames_lost") or 0) > 0 else ""
            except ValueError:
                return ""
        rows = [[_num_text(r.get(c, "")) if i in numeric else r.get(c, "") for i, c in enumerate(cols)] for r in qc]
        out.append('<p class="muted">tracking_qc.csv: one row per camera and target (rows with lost frames shaded).</p>')
        out.append(_table(cols, rows, num=numeric, row_class=cls, wide=True, break_underscores=True))
    else:
        cams = run.summary.get("cameras") or {}
        rows = [(c, v.get("rows", "—"), v.get("targets_seeded", "—"), _fmt(v.get("mean_quality"), 3),
                 v.get("lost_target_frames", "—")) for c, v in cams.items() if isinstance(v, dict)]
        out.append('<p class="muted">Per-camera tracking statistics of summary.json (this run wrote no tracking_qc.csv).</p>')
        out.append(_table(("camera", "rows", "targets seeded", "mean quality", "target-frames lost"), rows,
                          num=(1, 2, 3, 4)))
    bodies = run.summary.get("bodies") or {}
    rows = [(b, v.get("frames_solved", "—"), _fmt(v.get("median_rms_px"), 3), _fmt(v.get("median_sigma_mm"), 3),
             len(v.get("suspect_frames") or []), len(v.get("rejected_frames") or []), len(v.get("filled_frames") or []))
            for b, v in bodies.items() if isinstance(v, dict)]
    if rows:
        out.append("<h3>Solved bodies</h3>")
        out.append(_table(("body", "frames solved", "median rms px", "median sigma mm", "suspect", "rejected", "filled"),
                          rows, num=(1, 2, 3, 4, 5, 6)))
    if (run.folder / "qc_residuals.png").is_file():
        out.append(_figure(_file_uri(run.folder / "qc_residuals.png"), "qc_residuals.png: reprojection residuals",
                           "tracking residuals"))
    return "".join(out)


def _num_text(v):
    try:
        x = float(v)
    except (TypeError, ValueError):
        return v
    if x.is_integer():
        return str(int(x))
    return f"{x:.3f}"


def _warnings_section(run):
    out = ["<h2>Warnings, lost targets and flagged frames</h2>"]
    warns = [str(w) for w in run.summary.get("warnings") or []] + run.notes
    if warns:
        out.append('<ul class="warnings">' + "".join(f"<li>{_e(w)}</li>" for w in warns) + "</ul>")
    else:
        out.append('<p class="ok">No warning.</p>')
    flagged = flagged_frames(run)
    out.append("<h3>Flagged frames (poses.csv status)</h3>")
    if flagged:
        out.append(_table(("body", "frame", "time ms", "status", "rms px", "observations"),
                          [(f["body"], f["frame"], f["time_ms"], f["status"], _num_text(f["rms_px"]), _num_text(f["n_obs"]))
                           for f in flagged], num=(1, 2, 4, 5), row_class=lambda k: flagged[k]["status"]))
    elif run.poses is None:
        out.append("<p>poses.csv not in the results folder.</p>")
    else:
        out.append('<p class="ok">No suspect, rejected or filled frame.</p>')
    lost = lost_targets(run)
    out.append("<h3>Lost targets (tracking_report.json)</h3>")
    if lost:
        out.append(_table(("camera", "target", "from frame", "to frame", "reason"), lost, num=(2, 3),
                          row_class=lambda k: "missing"))
    elif run.tracking_report is None:
        out.append("<p>tracking_report.json not in the results folder.</p>")
    else:
        out.append('<p class="ok">No target was lost.</p>')
    return "".join(out)


def _pictures_section(run):
    out = ['<section class="pictures"><h2>Pictures</h2>']
    p = run.folder / "min_distance.png"
    if p.is_file():
        out.append(_figure(_file_uri(p), "min_distance.png: minimum distance against time", "minimum distance graph"))
    else:
        out.append("<p>min_distance.png not in the results folder.</p>")
    objs = [o for o in (run.summary.get("objects") or {}).values() if isinstance(o, dict)]
    mins = [o for o in objs if _finite(o.get("min_distance_mm")) and isinstance(o.get("frame"), int)]
    if mins:
        best = min(mins, key=lambda o: o["min_distance_mm"])
        frames = overlay_frames(run, _frames_around(run, best["frame"]))
        if frames:
            out.append(f"<h3>Overlay at the minimum (frame {best['frame']}) and around it</h3><div class=\"frames\">")
            frames.sort(key=lambda fu: (fu[0] != best["frame"], fu[0]))
            for f, uri in frames:
                tag = " — minimum" if f == best["frame"] else ""
                out.append(_figure(uri, f"overlay.mp4, frame {f}{tag}", f"overlay frame {f}",
                                   cls="at-min" if tag else ""))
            out.append("</div>")
        else:
            out.append("<p>overlay.mp4 not in the results folder (or has not the minimum's frames).</p>")
    p = run.folder / "animation.gif"
    if p.is_file():
        out.append("<h3>Animation</h3>")
        out.append(_figure(_file_uri(p), "animation.gif: the head against the static car (animated on screen)",
                           "animation"))
    out.append("</section>")
    return "".join(out)


def run_report_html(run):
    """The HTML page of one run.

    Parameters
    ----------
    run : RunResults

    Returns
    -------
    str
    """
    info = case_inputs(run.case_path) if run.case_path is not None else None
    title = f"mdh report — {run.case_path.parent.name if run.case_path else run.label}"
    head = (f"<h1>{_e(title)}</h1><p class=\"meta\">Results {_e(run.folder.resolve())}; case "
            f"{_e(run.case_path or 'not found')}</p>")
    body = head + _minima_section(run) + _warnings_section(run) + _qa_section(run) + _case_section(run, info) + \
        _pictures_section(run)
    return _page(title, body)


# ----------------------------------------------------------------------------- comparison
def _curves(run):
    """``{(body, object): (time_ms, distance_mm)}`` sorted by frame, NaN-broken at gaps."""
    from mdh_core.show.plots import curve_with_gaps

    if run.distances is None:
        raise MdhInputError(f"{run.folder / 'distances.csv'}: not found (needed to compare)")
    acc = {}
    path = run.folder / "distances.csv"
    for i, r in enumerate(run.distances, start=2):
        key = (r["body"], r["object"])
        acc.setdefault(key, []).append((_float(path, r, "frame", i), _float(path, r, "time_ms", i),
                                        _float(path, r, "distance_mm", i)))
    out = {}
    for key, rows in acc.items():
        a = np.array(rows)
        out[key] = curve_with_gaps(a[:, 0].astype(np.int64), a[:, 1], a[:, 2])
    return out


def _trajectories(run):
    """``{body: (time_ms, xyz)}`` of the non-rejected rows of ``poses.csv``."""
    acc = {}
    path = run.folder / "poses.csv"
    for i, r in enumerate(run.poses or [], start=2):
        if (r.get("status") or "ok").strip() == "rejected":
            continue
        acc.setdefault(r["body"], []).append([_float(path, r, k, i) for k in ("frame", "time_ms", "x", "y", "z")])
    out = {}
    for b, rows in acc.items():
        a = np.array(rows)
        a = a[np.argsort(a[:, 0], kind="stable")]
        out[b] = (a[:, 1], a[:, 2:5])
    return out


def _colours(n):
    import matplotlib

    cmap = matplotlib.colormaps["tab10"]
    return [cmap(i % 10) for i in range(n)]


def _distance_figure(runs, curves, key):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(FIG_WIDTH_IN, 5.6))
    ax, dx = fig.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": [3, 1.4]})
    cols = _colours(len(runs))
    ref = curves[0].get(key)
    for run, cv, col in zip(runs, curves, cols):
        if key not in cv:
            continue
        t, d = cv[key]
        ax.plot(t, d, color=col, lw=1.6, label=run.label)
        o = (run.summary.get("objects") or {}).get(key[1]) or {}
        if _finite(o.get("min_distance_mm")) and _finite(o.get("time_ms")):
            ax.plot([o["time_ms"]], [o["min_distance_mm"]], "o", color=col, ms=5)
        if ref is not None:
            ok = np.isfinite(ref[1])
            if ok.sum() >= 2:
                dd = d - np.interp(t, ref[0][ok], ref[1][ok], left=np.nan, right=np.nan)
                dx.plot(t, dd, color=col, lw=1.2)
    ax.set_ylabel("minimum distance (mm)")
    ax.set_title(f"{key[0]} – {key[1]}")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    dx.set_ylabel(f"minus {runs[0].label}\n(mm)", fontsize=8)
    dx.set_xlabel("time (ms, time zero of each case)")
    dx.grid(alpha=0.3)
    fig.tight_layout()
    return _figure_png(fig)


def _trajectory_figure(runs, trajs, body):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(FIG_WIDTH_IN, 6.2))
    axes = fig.subplots(3, 1, sharex=True)
    for run, tr, col in zip(runs, trajs, _colours(len(runs))):
        if body not in tr:
            continue
        t, xyz = tr[body]
        for k, ax in enumerate(axes):
            ax.plot(t, xyz[:, k], color=col, lw=1.4, label=run.label)
    for k, ax in enumerate(axes):
        ax.set_ylabel(f"{'xyz'[k]} car (mm)")
        ax.grid(alpha=0.3)
    axes[0].set_title(f"{body}: origin in the car frame")
    axes[0].legend(fontsize=8, loc="best")
    axes[-1].set_xlabel("time (ms, time zero of each case)")
    fig.tight_layout()
    return _figure_png(fig)


def _unique_labels(runs):
    """Tell the runs apart: folder names, else their parents' (``sled_a/run`` -> ``sled_a``), else both."""
    names = [r.label for r in runs]
    if len(set(names)) == len(names):
        return
    parents = [r.folder.resolve().parent.name for r in runs]
    both = [f"{p}/{n}" for p, n in zip(parents, names)]
    use = parents if len(set(parents)) == len(parents) else both
    for r, lab in zip(runs, use):
        r.label = lab


def _signed(x, nd):
    return "—" if not _finite(x) else f"{x + 0.0:+.{nd}f}".replace("-0." + "0" * nd, "+0." + "0" * nd)


def compare_report_html(runs):
    """The HTML page comparing several runs (the first is the reference).

    Parameters
    ----------
    runs : list of RunResults
        Two or more.

    Returns
    -------
    str
    """
    _unique_labels(runs)
    curves = [_curves(r) for r in runs]
    trajs = [_trajectories(r) for r in runs]
    title = f"mdh comparison — {len(runs)} tests"
    out = [f"<h1>{_e(title)}</h1><p class=\"meta\">Reference (differences are to it): {_e(runs[0].label)}</p>"]
    rows = []
    for i, r in enumerate(runs):
        rows.append((i + 1, r.label, _path_cell(r.case_path or "not found"), _path_cell(r.folder.resolve()),
                     len(flagged_frames(r)), len({(c, t) for c, t, *_ in lost_targets(r)})))
    out.append("<h2>Tests</h2>")
    out.append(_table(("#", "test", "case", "results", "flagged frames", "lost (camera, target)"), rows, num=(0, 4, 5)))
    keys = list(dict.fromkeys(k for cv in curves for k in cv))
    ref_objs = runs[0].summary.get("objects") or {}
    out.append("<h2>Minima</h2>")
    rows = []
    for _, obj in keys:
        ro = ref_objs.get(obj) or {}
        for r in runs:
            o = (r.summary.get("objects") or {}).get(obj) or {}
            iv = object_interval(o) if o else None
            m, t = o.get("min_distance_mm"), o.get("time_ms")
            dm = m - ro["min_distance_mm"] if _finite(m) and _finite(ro.get("min_distance_mm")) else None
            dt = t - ro["time_ms"] if _finite(t) and _finite(ro.get("time_ms")) else None
            rows.append((obj, r.label,
                         _Raw(f'<td class="num min-mm" data-object="{_e(obj)}" data-test="{_e(r.label)}">{_e(_fmt(m))}</td>'),
                         _fmt(o.get("sigma_mm"), 3), f"[{iv[0]:.2f}, {iv[1]:.2f}] ({iv[2]})" if iv else "—",
                         _fmt(t, 1), o.get("frame", "—"), "ref." if r is runs[0] else _signed(dm, 2),
                         "ref." if r is runs[0] else _signed(dt, 1)))
    out.append(_table(("object", "test", "minimum mm", "sigma mm", "interval mm", "time ms", "frame",
                       "Δ minimum mm", "Δ time ms"), rows, num=(2, 3, 5, 6, 7, 8), wide=True))
    out.append("<h2>Distance curves</h2>")
    for key in keys:
        out.append(_figure(_data_uri(_distance_figure(runs, curves, key), "image/png"),
                           f"{key[0]} – {key[1]}: distance against time, and the difference to {runs[0].label}",
                           f"distance curves {key[1]}"))
    bodies = list(dict.fromkeys(b for tr in trajs for b in tr))
    out.append("<h2>Trajectories in the car frame</h2>")
    if not bodies:
        out.append("<p>No poses.csv in the results folders.</p>")
    for b in bodies:
        out.append(_figure(_data_uri(_trajectory_figure(runs, trajs, b), "image/png"),
                           f"{b}: x, y, z of the body origin in the car frame against time", f"trajectory {b}"))
    notes = [(r.label, n) for r in runs for n in [*map(str, r.summary.get("warnings") or []), *r.notes]]
    if notes:
        out.append("<h2>Warnings</h2><ul class=\"warnings\">" +
                   "".join(f"<li>{_e(lab)}: {_e(n)}</li>" for lab, n in notes) + "</ul>")
    return _page(title, "".join(out))


# ----------------------------------------------------------------------------- entry point
def write_report(results, out, case=None):
    """Write the report of one run, or the comparison of several, to one HTML file.

    Parameters
    ----------
    results : list of path-like
        Results folders of ``mdh run`` and/or ``mdh batch run`` output folders. One run gives the
        run report; two or more give the comparison.
    out : path-like
        The HTML file (written atomically).
    case : path-like, optional
        The case file of a single run (default: the one its ``summary.json`` records).

    Returns
    -------
    dict
        ``out`` (Path), ``kind`` ("run" or "compare"), ``runs`` (list of Path), ``bytes``,
        ``seconds``.

    Raises
    ------
    MdhInputError
        No results, a broken results folder, ``case`` given for a comparison.
    """
    t0 = time.perf_counter()
    folders = expand_inputs(results)
    if not folders:
        raise MdhInputError("no results folder given")
    if case is not None and len(folders) > 1:
        raise MdhInputError("--case applies to a single results folder (each run of a comparison "
                            "finds its case in its summary.json)")
    runs = [load_run(f, case=case) for f in folders]
    page = run_report_html(runs[0]) if len(runs) == 1 else compare_report_html(runs)
    data = page.encode("utf-8")
    out = Path(out)
    with atomic_write(out, "wb") as f:
        f.write(data)
    return {"out": out, "kind": "run" if len(runs) == 1 else "compare", "runs": folders, "bytes": len(data),
            "seconds": time.perf_counter() - t0}
