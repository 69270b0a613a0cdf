"""The one writer of synthetic case folders (contract formats), for both renderers.

:func:`synthetic.fastcase.make_case` (numpy) and :func:`synthetic.synth.write_case` /
:func:`synthetic.synth.synth_command` (Blender) write the same layout with these functions:
``calib/<cam>.json`` (no pose) and ``calib/<cam>_with_pose.json`` (true frame-0
``T_car_from_cam``), ``meshes/<body>.ply``, ``meshes/<object>.stl``, ``truth/poses.csv``,
``truth/cameras.csv``, ``truth/distances.csv`` and ``case.toml`` (:func:`case_toml`, written last
by the callers so that an interrupted run leaves no case file).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mdh_core.geometry.camera import Camera, save_camera_json
from mdh_core.io.toml_text import toml_value
from mdh_core.io.tables import (
    DistanceRows,
    PoseTrack,
    atomic_output_path,
    atomic_write,
    write_camera_poses,
    write_distances,
    write_poses,
)

__all__ = ["case_toml", "write_case_toml", "write_calibrations", "write_meshes",
           "write_motion_truth", "write_distance_truth"]


def _table(name, values):
    return [f"[{name}]"] + [f"{k} = {toml_value(v)}" for k, v in values.items()] + [""]


def case_toml(comments, fps, camera_ids, with_video, bodies, objects, tracking, tracking_targets, facts_comment,
              facts, static_ids=(), video_suffix="", first_frame_time_ms=0.0, time_offsets_ms=None, notes=None):
    """Text of a synthetic ``case.toml``.

    Parameters
    ----------
    comments : sequence of str
        Opening comment lines (with their ``#``).
    fps : float
    camera_ids : sequence of str
        Each gets ``calibration = "calib/<id>.json"``, ``video = "video/<id>"`` when
        ``with_video``, and ``orientation = "dynamic"`` (``"static"`` for those in ``static_ids``).
    with_video : bool
    bodies, objects : sequence of str
        ``[bodies.<b>]`` with ``targets/<b>.csv``, ``meshes/<b>.ply``, ``method = "auto"``;
        ``[objects.<o>]`` with ``meshes/<o>.stl``. The car's targets are ``targets/car.csv``.
    tracking : dict
        ``[tracking]`` options after ``algorithm = "correlation_advanced"`` and ``seeds = "seeds.csv"``.
    tracking_targets : dict target_id -> dict
        ``[tracking.targets.<id>]`` options.
    facts_comment : str
        Comment line before the generator facts (ignored by the loader).
    facts : dict table_name -> dict
        Generator facts, e.g. ``{"synth": {...}}``; an empty table is left out.
    static_ids : sequence of str
        Camera ids written with ``orientation = "static"``.
    video_suffix : str or dict camera id -> str
        Appended to ``video/<id>``: ``""`` for a frame folder, ``".cine"`` or ``".mraw"`` for a RAW file.
    first_frame_time_ms : float
        Time of case frame 0 (ms), e.g. relative to the trigger.
    time_offsets_ms : dict camera id -> float, optional
        ``time_offset_ms`` per camera (default: none written).
    notes : dict key -> str, optional
        A comment line above ``first_frame_time_ms`` (key ``"first_frame_time_ms"``) or above a
        camera's ``time_offset_ms`` (key: the camera id), e.g. where the value came from.

    Returns
    -------
    str
        Ends with a newline.
    """
    notes = notes or {}
    offsets = time_offsets_ms or {}
    note = lambda key: [f"# {notes[key]}"] if key in notes else []  # noqa: E731
    lines = list(comments) + [f"fps = {toml_value(float(fps))}", *note("first_frame_time_ms"),
                              f"first_frame_time_ms = {toml_value(float(first_frame_time_ms))}", ""]
    for cid in camera_ids:
        lines += [f"[cameras.{cid}]", f'calibration = "calib/{cid}.json"']
        if with_video:
            suffix = video_suffix.get(cid, "") if isinstance(video_suffix, dict) else video_suffix
            lines.append(f'video = "video/{cid}{suffix}"')
        lines.append(f'orientation = "{"static" if cid in static_ids else "dynamic"}"')
        if cid in offsets:
            lines += [*note(cid), f"time_offset_ms = {toml_value(float(offsets[cid]))}"]
        lines.append("")
    lines += ["[car]", 'targets = "targets/car.csv"', ""]
    for b in bodies:
        lines += [f"[bodies.{b}]", f'targets = "targets/{b}.csv"', f'mesh = "meshes/{b}.ply"', 'method = "auto"', ""]
    for o in objects:
        lines += [f"[objects.{o}]", f'mesh = "meshes/{o}.stl"', ""]
    lines += _table("tracking", {"algorithm": "correlation_advanced", "seeds": "seeds.csv", **tracking})
    for tid, options in tracking_targets.items():
        lines += _table(f"tracking.targets.{tid}", options)
    lines.append(facts_comment)
    for name, values in facts.items():
        if values:
            lines += _table(name, values)
    return "\n".join(lines)


def write_case_toml(out_dir, text):
    """Write ``out_dir / "case.toml"`` atomically and return its path."""
    case_path = Path(out_dir) / "case.toml"
    with atomic_write(case_path) as f:
        f.write(text)
    return case_path


def write_calibrations(out_dir, cameras, T_car_from_cam):
    """``calib/<id>.json`` (no pose) and ``calib/<id>_with_pose.json`` (frame-0 pose) per camera.

    Parameters
    ----------
    out_dir : path-like
    cameras : iterable of Camera
        Without pose.
    T_car_from_cam : dict cam_id -> ndarray (F, 4, 4)
    """
    out = Path(out_dir)
    for cam in cameras:
        save_camera_json(cam, out / "calib" / f"{cam.id}.json")
        posed = Camera(cam.id, cam.image_size, cam.K, cam.dist, T_car_from_cam[cam.id][0])
        save_camera_json(posed, out / "calib" / f"{cam.id}_with_pose.json")


def write_meshes(out_dir, body_meshes, object_meshes):
    """``meshes/<body>.ply`` (own frame) and ``meshes/<object>.stl`` (``car``), mm.

    Parameters
    ----------
    out_dir : path-like
    body_meshes, object_meshes : dict name -> trimesh.Trimesh
    """
    folder = Path(out_dir) / "meshes"
    folder.mkdir(parents=True, exist_ok=True)
    for meshes, ext in ((body_meshes, "ply"), (object_meshes, "stl")):
        for name, mesh in meshes.items():
            with atomic_output_path(folder / f"{name}.{ext}") as tmp:
                mesh.export(tmp)


def write_motion_truth(out_dir, frames, time_ms, T_car_from_body, T_car_from_cam):
    """``truth/poses.csv`` (every body) and ``truth/cameras.csv`` (every camera).

    Parameters
    ----------
    out_dir : path-like
    frames : ndarray of int, shape (F,)
    time_ms : ndarray, shape (F,)
    T_car_from_body, T_car_from_cam : dict name -> ndarray (F, 4, 4)
    """
    out = Path(out_dir)
    write_poses(out / "truth" / "poses.csv", [PoseTrack(n, frames, T, time_ms) for n, T in T_car_from_body.items()])
    write_camera_poses(out / "truth" / "cameras.csv",
                       [PoseTrack(c, frames, T, time_ms) for c, T in T_car_from_cam.items()])


def write_distance_truth(path, body_meshes, T_car_from_body, object_meshes, frames, time_ms):
    """mdh's exact distance engine on the true poses: every body of ``body_meshes`` to every object.

    Parameters
    ----------
    path : path-like
        ``truth/distances.csv``.
    body_meshes : dict name -> trimesh.Trimesh
        Own frame (mm).
    T_car_from_body : dict name -> ndarray (F, 4, 4)
    object_meshes : dict name -> trimesh.Trimesh
        ``car`` (mm).
    frames : ndarray of int, shape (F,)
    time_ms : ndarray, shape (F,)
    """
    from mdh_core.distance.engine import compute_distances

    parts = [compute_distances(mesh, object_meshes, frames, T_car_from_body[b], mode="exact", time_ms=time_ms,
                               body_name=b) for b, mesh in body_meshes.items()]
    cat = lambda k: np.concatenate([getattr(p, k) for p in parts])  # noqa: E731
    rows = DistanceRows(cat("frame"), cat("time_ms"), cat("body"), cat("object"), cat("distance_mm"),
                        cat("body_xyz_mm"), cat("object_xyz_mm"))
    write_distances(path, rows)


def write_mesh_case(out_dir, body_mesh, object_meshes, frames, T_car_from_body, fps=1000.0,
                    first_frame_time_ms=0.0, body="head"):
    """A case for the distance stage alone: one body with its poses, objects, a nominal camera.

    Writes ``meshes/<body>.ply`` (binary PLY), ``meshes/<object>.stl`` (binary STL, float32),
    ``cam_a.json`` (a 1024 x 1024 pinhole, no distortion), four car and four body targets,
    ``case.toml`` and ``poses.csv`` (``time_ms`` on the case's clock). For tests and benchmarks of
    ``mdh distance``; nothing here is rendered.

    Parameters
    ----------
    out_dir : path-like
    body_mesh : trimesh.Trimesh
        In the body's frame, mm.
    object_meshes : dict str -> trimesh.Trimesh
        In ``car``, mm.
    frames : array-like of int, shape (F,)
    T_car_from_body : ndarray, shape (F, 4, 4)
    fps, first_frame_time_ms : float
    body : str

    Returns
    -------
    pathlib.Path
        The case file.
    """
    import json

    out = Path(out_dir)
    (out / "meshes").mkdir(parents=True, exist_ok=True)
    body_mesh.export(out / "meshes" / f"{body}.ply")
    for name, mesh in object_meshes.items():
        mesh.export(out / "meshes" / f"{name}.stl")
    cam = {"id": "cam_a", "image_size": [1024, 1024], "K": [[2000, 0, 512], [0, 2000, 512], [0, 0, 1]],
           "dist": [0, 0, 0, 0, 0]}
    (out / "cam_a.json").write_text(json.dumps(cam))
    (out / "car.csv").write_text("id,x,y,z\nC1,0,0,0\nC2,500,0,0\nC3,0,500,0\nC4,0,0,500\n")
    (out / f"{body}.csv").write_text("id,x,y,z\nH1,0,0,100\nH2,50,0,90\nH3,0,50,90\nH4,-50,0,90\n")
    frames = np.asarray(frames, dtype=int)
    write_poses(out / "poses.csv", [PoseTrack(body, frames, np.asarray(T_car_from_body, float),
                                              first_frame_time_ms + frames * 1000.0 / fps)])
    objects = "".join(f'[objects.{name}]\nmesh = "meshes/{name}.stl"\n' for name in object_meshes)
    text = (f"fps = {toml_value(float(fps))}\nfirst_frame_time_ms = {toml_value(float(first_frame_time_ms))}\n"
            '[cameras.cam_a]\ncalibration = "cam_a.json"\n[car]\ntargets = "car.csv"\n'
            f'[bodies.{body}]\ntargets = "{body}.csv"\nmesh = "meshes/{body}.ply"\n' + objects)
    write_case_toml(out, text)
    return out / "case.toml"
