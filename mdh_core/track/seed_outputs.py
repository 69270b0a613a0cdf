"""``mdh seed``: identify the targets of one frame and write the seeds, the case's target tables,
pictures and a report (see ``docs/seeding.md``).

:func:`seed_command` runs :func:`mdh_core.track.identify.identify_camera` on every camera and writes,
beside the case file:

- the seeds file that ``[tracking] seeds`` names (``seeds.csv``, added to ``[tracking]``, when the
  case names none): one row ``frame,camera,target,u,v,quality`` per identified target and camera;
  the file is replaced (re-seed rows added by hand are not kept);
- per target, into ``[tracking.targets.<id>]``: the measured ``target_kind`` and ``polarity`` when
  every camera agrees, and ``target_radius_px`` when the cameras' radii agree within
  :data:`RADIUS_AGREEMENT` (the case format has no per-camera option: otherwise the radius is
  left to the tracker, which measures it per camera from the seed); nothing for chessboard corners
  (``corner_half_window_px``). Keys the case gives are kept;
  the rest of the case file is kept as it is;
- ``seeds_<camera>.png``: the frame, each identified target (green: id and residual px), the
  hint-free search's unmatched candidates (blue circles), each
  target predicted in view but not found (red), each predicted in view but facing away from the
  camera by its body's mesh (grey, :mod:`mdh_core.track.facing`), the hints (yellow); a frame
  smaller than :data:`PICTURE_MIN_SIDE_PX` enlarged by an integer factor, each label placed
  beside its marker where it overlaps no other label and stays in the picture;
- ``seed_report.json``: per camera the identified targets with residuals, the not found, the pose
  RMS and source per owner, and notes per owner (a wand labelled by the symmetry convention:
  "identified up to symmetry").

Wands and bodies with too few targets for the pose search are identified after every camera by
triangulating between the oriented cameras (:func:`mdh_core.track.line_search.identify_bodies_multiview`);
then a body still not identified in some oriented camera is predicted there from its pose in another
camera (:func:`mdh_core.track.identify.identify_bodies_from_other_cameras`).

A camera whose car targets cannot be identified stops the command after its picture and the
report are written (the seeds file and the case are then left unchanged).
"""

from __future__ import annotations

import json
import math
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from mdh_core.errors import MdhInputError
from mdh_core.io.case import load_case
from mdh_core.io.tables import Tracks, atomic_write, write_tracks
from mdh_core.io.toml_text import toml_key, toml_value
from mdh_core.io.video import open_video
from mdh_core.track.identify import identify_bodies_from_other_cameras, identify_camera, read_hints
from mdh_core.track.line_search import identify_bodies_multiview, identify_lines
from mdh_core.track.options import resolve_options

#: Radii measured in several cameras are written as one ``target_radius_px`` when max/min stays
#: below this ratio (else the tracker measures the radius per camera).
RADIUS_AGREEMENT = 1.15
#: ``seeds_<camera>.png`` of a frame whose longer side is below this is enlarged by the smallest
#: integer factor reaching it, px (on a 512 px Blender frame the ids and residuals of a head's
#: targets, 15-25 px apart, overlapped into one blot).
PICTURE_MIN_SIDE_PX = 1024


@dataclass
class SeedRun:
    """What :func:`seed_command` did.

    Attributes
    ----------
    cameras : list of CameraSeeding
    seeds_path, report_path : Path
    pictures : list of Path
    case_keys_added : dict target -> dict key -> value
        Per-target keys written into the case.
    seeds_added_to_case : bool
        ``seeds = "seeds.csv"`` was added to ``[tracking]``.
    """

    cameras: list
    seeds_path: Path
    report_path: Path
    pictures: list
    case_keys_added: dict
    seeds_added_to_case: bool


def update_case_text(text, seeds_name=None, per_target=None):
    """The case file's text with ``[tracking] seeds`` and per-target keys added, the rest as it is.

    Parameters
    ----------
    text : str
        The case TOML.
    seeds_name : str, optional
        Add ``seeds = "<seeds_name>"`` to ``[tracking]`` (the table is appended when missing).
    per_target : dict target -> dict key -> str or float, optional
        Keys added to ``[tracking.targets.<id>]`` (inserted under an existing header, else the
        table is appended).

    Returns
    -------
    str
        Valid TOML (checked).
    """
    lines = text.splitlines()
    appended = []

    def header_index(pattern):
        rx = re.compile(r"^\s*\[\s*" + pattern + r"\s*\]\s*(#.*)?$")
        return next((i for i, ln in enumerate(lines) if rx.match(ln)), None)

    if seeds_name is not None:
        i = header_index(r"tracking")
        line = f"seeds = {json.dumps(seeds_name)}"
        if i is None:
            appended += ["", "[tracking]", line]
        else:
            lines.insert(i + 1, line)
    for tid, keys in (per_target or {}).items():
        if not keys:
            continue
        body = [f"{k} = {toml_value(v)}" for k, v in keys.items()]
        pat = r"tracking\s*\.\s*targets\s*\.\s*(" + re.escape(tid) + "|" + re.escape(json.dumps(tid)) + ")"
        i = header_index(pat)
        if i is None:
            appended += ["", f"[tracking.targets.{toml_key(tid)}]", *body]
        else:
            lines[i + 1:i + 1] = body
    out = "\n".join(lines + appended) + "\n"
    tomllib.loads(out)   # a bug here must not leave a broken case: raises before anything is written
    return out


def _case_keys(case, cameras):
    """Per-target keys to add to the case: kind, polarity, radius measured (see module docstring)."""
    given_default = {k for k in ("target_kind", "polarity", "target_radius_px") if case.tracking.options.get(k) is not None}
    per_raw = case.tracking.options.get("targets", {}) or {}
    out = {}
    ids = sorted({t for s in cameras for t in s.identified})
    for tid in ids:
        seen = [s.identified[tid] for s in cameras if tid in s.identified]
        given = given_default | {k for k, v in per_raw.get(tid, {}).items() if v is not None}
        keys = {}
        kinds, pols = {t.kind for t in seen}, {t.polarity for t in seen}
        if "target_kind" not in given and len(kinds) == 1:
            keys["target_kind"] = kinds.pop()
        if "polarity" not in given and len(pols) == 1:
            keys["polarity"] = pols.pop()
        radii = [t.radius_px for t in seen]
        if "target_radius_px" not in given and max(radii) <= RADIUS_AGREEMENT * min(radii):
            keys["target_radius_px"] = round(float(np.mean(radii)), 2)
        out[tid] = keys
    return out


def split_facing_away(case, results):
    """Move each body target predicted but not found that faces away from its camera (by the
    body's mesh) from ``not_found`` to ``faces_away``, in every camera's seeding (in place).

    Parameters
    ----------
    case : Case
    results : list of CameraSeeding
        Bodies without a mesh, or with a mesh that is missing or wound inconsistently, are left
        as they are (their targets stay "not found").
    """
    from mdh_core.io.mesh import load_mesh_mm
    from mdh_core.track.facing import faces_away, target_normals

    for body in case.bodies.values():
        todo = [s for s in results if body.name in s.T_cam_from_owner
                and any(t in body.targets.ids for t in s.not_found)]
        if body.mesh is None or not body.mesh.is_file() or not todo:
            continue
        ids = list(body.targets.ids)
        pts_body_mm = np.asarray(body.targets.xyz_mm, dtype=float)
        normals_body = target_normals(load_mesh_mm(body.mesh), pts_body_mm)
        for s in todo:
            away = faces_away(pts_body_mm, normals_body, s.T_cam_from_owner[body.name])
            for j, t in enumerate(ids):
                if away[j] and t in s.not_found:
                    s.faces_away[t] = s.not_found.pop(t)


def draw_seeding(seeding, hints=None):
    """The picture of one camera's identification: BGR uint8 image (k h, k w, 3).

    ``k`` is 1, or the integer factor that brings a frame smaller than :data:`PICTURE_MIN_SIDE_PX`
    up to it (marks drawn at ``k (u + 0.5) - 0.5``). Labels go to the first of eight places around
    their marker that stays inside the picture and clears every label placed before (identified
    targets first), else to the place overlapping least.
    """
    img = np.asarray(seeding.image, dtype=float)
    hi = float(np.percentile(img, 99.9)) or 1.0
    grey = np.clip(img * (255.0 / hi), 0, 255).astype(np.uint8)
    k = max(1, -(-PICTURE_MIN_SIDE_PX // max(grey.shape[:2])))
    if k > 1:
        grey = cv2.resize(grey, None, fx=k, fy=k, interpolation=cv2.INTER_LINEAR)
    out = cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR)
    scale = max(0.4, min(out.shape[:2]) / 2000.0)
    font = cv2.FONT_HERSHEY_SIMPLEX
    green, red, yellow, grey_away = (60, 220, 60), (40, 40, 255), (0, 230, 255), (150, 150, 150)
    labels = _Labels(out, font)

    def at(u, v):
        return round(k * (u + 0.5) - 0.5), round(k * (v + 0.5) - 0.5)

    for tid, (u, v) in (hints or {}).items():
        cv2.drawMarker(out, at(u, v), yellow, cv2.MARKER_CROSS, 10 * k, 1, cv2.LINE_AA)
    taken = np.array([t.uv_px for t in seeding.identified.values()], dtype=float).reshape(-1, 2)
    for c in getattr(seeding, "candidates", ()):       # hint-free search: candidates left unmatched (blue)
        if not len(taken) or np.min(np.hypot(taken[:, 0] - c.u, taken[:, 1] - c.v)) >= 2.0:
            cv2.circle(out, at(c.u, c.v), 5 * k, (255, 160, 0), 1, cv2.LINE_AA)
    marks = []
    for t in seeding.identified.values():
        r = int(max(6, t.radius_px * 1.3) * k)
        cv2.circle(out, at(*t.uv_px), r, green, 1, cv2.LINE_AA)
        marks.append((f"{t.target} {t.residual_px:.2f}", at(*t.uv_px), r, scale, green))
    for tid, (u, v) in seeding.faces_away.items():
        cv2.drawMarker(out, at(u, v), grey_away, cv2.MARKER_TILTED_CROSS, 8 * k, 1, cv2.LINE_AA)
        marks.append((f"{tid} (back)", at(u, v), 4 * k, 0.8 * scale, grey_away))
    for tid, (u, v) in seeding.not_found.items():
        cv2.drawMarker(out, at(u, v), red, cv2.MARKER_TILTED_CROSS, 14 * k, 2, cv2.LINE_AA)
        marks.append((f"{tid} ?", at(u, v), 7 * k, scale, red))
    rms = ", ".join(f"{o} {r:.2f} px" for o, r in seeding.rms_px.items()) or "no pose"
    title = (f"{seeding.camera} frame {seeding.frame}: {len(seeding.identified)} identified, "
             f"{len(seeding.not_found)} not found (red)"
             + (f", {len(seeding.faces_away)} facing away (grey)" if seeding.faces_away else "") + f"; RMS {rms}")
    lines = [title]
    if cv2.getTextSize(title, font, scale, 1)[0][0] > out.shape[1] - 16:    # too wide: the RMS below
        lines = title.split("; ", 1)
    step = int(22 * scale / 0.5)
    for n, line in enumerate(lines, start=1):
        (w, h), _ = cv2.getTextSize(line, font, scale, 1)
        labels.boxes.append((8, n * step - h, 8 + w, n * step + 4))
        _outlined_text(out, line, (8, n * step), font, scale, (255, 255, 255))
    # every marker is an obstacle to every label (a label over a neighbour's circle is misread as its)
    labels.boxes += [(p[0] - r, p[1] - r, p[0] + r, p[1] + r) for _, p, r, _, _ in marks]
    for text, p, r, sc, colour in marks:
        labels.place(text, p, r, sc, colour)
    return out


def _outlined_text(out, text, org, font, scale, colour):
    """``text`` at ``org`` (px, baseline left) in ``colour`` over a black outline (legible on any grey)."""
    cv2.putText(out, text, org, font, scale, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(out, text, org, font, scale, colour, 1, cv2.LINE_AA)


class _Labels:
    """Greedy placement of marker labels on a picture: no label over another or over a marker, none cut
    by the border; a label not at its first place gets a leader line to its marker."""

    #: Places tried around a marker of radius r, in order: (dx, dy) in units of (r + 2 px) for the
    #: label box's corner nearest to the marker (right-up first, as before).
    _PLACES = ((1, -1), (1, 1), (-1, -1), (-1, 1), (0, -1.4), (0, 1.4), (1.4, 0), (-1.4, 0))

    def __init__(self, out, font):
        self.out, self.font, self.boxes = out, font, []

    def place(self, text, p, r, scale, colour):
        (w, h), base = cv2.getTextSize(text, self.font, scale, 1)
        H, W = self.out.shape[:2]
        best = None
        own = (p[0] - r, p[1] - r, p[0] + r, p[1] + r)
        for n, (dx, dy) in enumerate(self._PLACES):
            x0 = p[0] + dx * (r + 2) - (w if dx < 0 else w / 2 if dx == 0 else 0)
            y1 = p[1] + dy * (r + 2) + (h + base if dy > 0 else (h + base) / 2 if dy == 0 else 0)
            box = (int(x0), int(y1 - h - base), int(x0 + w), int(y1))
            inside = box[0] >= 0 and box[1] >= 0 and box[2] < W and box[3] < H
            overlap = sum(max(0, min(box[2], b[2]) - max(box[0], b[0])) * max(0, min(box[3], b[3]) - max(box[1], b[1]))
                          for b in self.boxes if b != own)
            cost = (not inside, overlap)
            if best is None or cost < best[0]:
                best = (cost, box, n)
            if inside and overlap == 0:
                break
        _, box, n = best
        self.boxes.append(box)
        if n:
            # from the marker's edge to the nearest point of the label's box
            q = (min(max(p[0], box[0]), box[2]), min(max(p[1], box[1]), box[3]))
            d = math.hypot(q[0] - p[0], q[1] - p[1])
            if d > r:
                e = (round(p[0] + (q[0] - p[0]) * r / d), round(p[1] + (q[1] - p[1]) * r / d))
                cv2.line(self.out, e, (int(q[0]), int(q[1])), colour, 1, cv2.LINE_AA)
        _outlined_text(self.out, text, (box[0], box[3] - base), self.font, scale, colour)


def seeding_report(seeding):
    """JSON-ready dict of one camera's identification (px, dimensionless quality)."""
    return {
        "frame": seeding.frame,
        "oriented": seeding.oriented,
        "pose_source": seeding.pose_source,
        "pose_rms_px": seeding.rms_px,
        "notes": seeding.notes,
        "n_identified": len(seeding.identified),
        "identified": {t.target: {"owner": t.owner, "u": t.uv_px[0], "v": t.uv_px[1], "residual_px": t.residual_px,
                                  "quality": t.quality, "kind": t.kind, "polarity": t.polarity,
                                  "radius_px": t.radius_px} for t in seeding.identified.values()},
        "not_found": {t: {"predicted_u": uv[0], "predicted_v": uv[1]} for t, uv in seeding.not_found.items()},
        "faces_away": {t: {"predicted_u": uv[0], "predicted_v": uv[1]} for t, uv in seeding.faces_away.items()},
        "not_in_view": sorted(seeding.not_in_view),
        "not_identified": seeding.not_identified,
        "symmetry": getattr(seeding, "symmetry", {}),
    }


def _write_png(path, bgr):
    ok, buf = cv2.imencode(".png", bgr)
    if not ok:
        raise MdhInputError(f"{path}: OpenCV could not encode the picture")
    with atomic_write(path, "wb") as f:
        f.write(buf.tobytes())


def seed_command(case_path, frame=0, hints_path=None, corner_half_window_px=None):
    """``mdh seed``: identify every camera's targets in ``frame`` and write the outputs.

    Parameters
    ----------
    case_path : path-like
        The case TOML; outputs are written beside it.
    frame : int
        Video frame number (from 0), the same in every camera: with per-camera ``time_offset_ms``
        each camera seeds its own video frame ``frame`` (seeds rows carry video frames).
    hints_path : path-like, optional
        Clicks ``camera,target,u,v`` (px).
    corner_half_window_px : int, optional
        Measure the targets as chessboard X-corners (see ``identify_camera``), half window px.

    Returns
    -------
    SeedRun

    Raises
    ------
    MdhInputError
        A bad hint, a frame past the end of a video, a camera without video; a camera that cannot
        be oriented (after its picture and the report are written).
    """
    case = load_case(case_path)
    case_path = case.path
    opts = resolve_options(case.tracking.options, f"{case_path}: [tracking]")
    if not isinstance(frame, int) or frame < 0:
        raise MdhInputError(f"--frame {frame!r}: a frame number >= 0 is needed")
    images = {}
    for cam_id, spec in case.cameras.items():
        if spec.video is None or not spec.video.exists():
            raise MdhInputError(f"{case_path}: [cameras.{cam_id}] video: "
                                f"{'none given' if spec.video is None else f'not found ({spec.video})'}")
        reader = open_video(spec.video)
        try:
            n = len(reader)
            if frame >= n:
                raise MdhInputError(f"{spec.video}: camera {cam_id!r}: frame {frame} is past the end of the video "
                                    f"(frames 0..{n - 1})")
            images[cam_id] = reader.read_gray(frame)
        finally:
            reader.close()
    sizes = {c: (im.shape[1], im.shape[0]) for c, im in images.items()}
    hints = read_hints(hints_path, case, sizes) if hints_path is not None else {}
    results = [identify_camera(case, c, images[c], frame, hints.get(c), opts,
                               corner_half_window_px=corner_half_window_px) for c in case.cameras]
    if corner_half_window_px is None:      # wands and few-target bodies: a line fit per camera, then
        identify_lines(case, results, hints, options=opts)     # triangulated between oriented cameras
        why_multiview = identify_bodies_multiview(case, results, hints, options=opts)
        for s in results:
            for owner, why in why_multiview.items():
                if why and owner in s.not_identified:
                    s.not_identified[owner] += f"; multiview: {why}"
        identify_bodies_from_other_cameras(case, results, hints, options=opts)   # a body found in another camera
        split_facing_away(case, results)
    folder = case_path.parent
    pictures = []
    for s in results:
        p = folder / f"seeds_{s.camera}.png"
        _write_png(p, draw_seeding(s, hints.get(s.camera)))
        pictures.append(p)
    report_path = folder / "seed_report.json"
    report = {"case": str(case_path), "frame": frame, "hints": None if hints_path is None else str(hints_path),
              "cameras": {s.camera: seeding_report(s) for s in results}}
    failed = [s for s in results if not s.oriented]
    seeds_path = case.tracking.seeds or folder / "seeds.csv"
    # chessboard X-corners are measured by cornerSubPix, not as tracker targets: no kind/radius to write
    keys = {} if failed or corner_half_window_px is not None else _case_keys(case, results)
    report["case_keys_added"] = keys
    with atomic_write(report_path) as f:
        json.dump(report, f, indent=2)
        f.write("\n")
    if failed:
        s = failed[0]
        raise MdhInputError(f"{s.camera}: {s.not_identified['car']}; see {folder / f'seeds_{s.camera}.png'}")
    rows = [(frame, s.camera, t.target, t.uv_px, t.quality) for s in results for t in s.identified.values()]
    tracks = Tracks(np.array([r[0] for r in rows], dtype=int), np.array([r[1] for r in rows], dtype=object),
                    np.array([r[2] for r in rows], dtype=object),
                    np.array([r[3] for r in rows], dtype=float).reshape(-1, 2),
                    np.array([r[4] for r in rows], dtype=float), str(seeds_path))
    write_tracks(seeds_path, tracks)
    add_seeds = case.tracking.seeds is None
    new_text = update_case_text(case_path.read_text(encoding="utf-8"), "seeds.csv" if add_seeds else None, keys)
    with atomic_write(case_path) as f:
        f.write(new_text)
    load_case(case_path)   # the written case still loads
    return SeedRun(results, Path(seeds_path), report_path, pictures, keys, add_seeds)
