"""``mdh synth SCENARIO --out CASE_DIR``: a complete case with exact truth, rendered by Blender.

Layout written into ``CASE_DIR`` (paths relative to ``case.toml``)::

    case.toml                       the case (contract format) + [tracking] target_kind, target_radius_px
    scenario.toml                   copy of the scenario it was made from
    calib/<cam>.json                OpenCV calibration (no pose)
    calib/<cam>_with_pose.json      ... with the true frame-0 T_car_from_cam
    video/<cam>/frame_NNNNNN.png    the rendered sequence (png or tiff; 8, 12-in-16 or 16 bit)
    targets/car.csv                 car reference targets, car frame (CMM-like: + stated noise)
    targets/<body>.csv              body targets, body frame (CMM-like)
    meshes/<body>.ply, meshes/<object>.stl
    seeds.csv                       first position of every (camera, target), off by <= 1.5 px
    truth/poses.csv                 T_car_from_body per frame (every body)
    truth/cameras.csv               T_car_from_cam per frame
    truth/tracks.csv                exact projections of every visible, unoccluded target centre
    truth/distances.csv             mdh's distance engine on the true poses
    truth/targets_<owner>.csv       exact target centres (no CMM noise)
    truth/radius_px.csv             apparent pattern radius (px) and local affine of every truth row
    truth/render.json               engine settings and timing

``case.toml`` is written last, so an interrupted run leaves no case file.
"""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

import numpy as np

from mdh_core.geometry.camera import Camera, save_camera_json
from mdh_core.errors import MdhInputError
from mdh_core.io.tables import (PointSet, PoseTrack, atomic_output_path, atomic_write, write_camera_poses,
                             write_points, write_poses, write_tracks)

from .scenario import load_scenario
from .scene import build_world, cmm_points, seeds_from_truth, truth_affines, truth_tracks

__all__ = ["synth_command", "write_case"]


def _q(v):
    return '"' + str(v).replace("\\", "\\\\").replace('"', '\\"') + '"'


def _case_toml(world, radius_px, with_video, ext, truth=None):
    sc = world.scenario
    head = next((b for b in sc.bodies if b.name == "head"), sc.bodies[0])
    lines = [f"# Synthetic case rendered by `mdh synth` from scenario {sc.name!r} (seed {sc.seed}).",
             "# Frames: car x forward, y right, z down (mm). Truth in truth/.",
             f"fps = {float(sc.fps)!r}", "first_frame_time_ms = 0.0", ""]
    for cid in world.cameras:
        lines += [f"[cameras.{cid}]", f'calibration = "calib/{cid}.json"']
        if with_video:
            lines.append(f'video = "video/{cid}"')
        lines += ['orientation = "dynamic"', ""]
    lines += ["[car]", 'targets = "targets/car.csv"', ""]
    for b in sc.bodies:
        lines += [f"[bodies.{b.name}]", f'targets = "targets/{b.name}.csv"', f'mesh = "meshes/{b.name}.ply"',
                  'method = "auto"', ""]
    for name in world.object_meshes:
        lines += [f"[objects.{name}]", f'mesh = "meshes/{name}.stl"', ""]
    lines += ["[tracking]", 'algorithm = "correlation_advanced"', 'seeds = "seeds.csv"',
              f"target_kind = {_q(world.targets[head.name].kind)}",
              f"target_radius_px = {float(np.round(np.median(radius_px), 2)) if len(radius_px) else 0.0!r}",
              'polarity = "dark"', ""]
    # per-target overrides the tracker understands: car targets' kind (when it differs from the
    # head's) and every target's apparent radius (median over its truth rows)
    car_kind = world.targets["car"].kind
    head_kind = world.targets[head.name].kind
    if truth is not None and len(radius_px):
        for tid in dict.fromkeys(truth.target):
            m = truth.target == tid
            lines += [f"[tracking.targets.{tid}]",
                      f"target_radius_px = {float(np.round(np.median(radius_px[m]), 2))!r}"]
            if car_kind != head_kind and tid in world.targets["car"].ids:
                lines.append(f"target_kind = {_q(car_kind)}")
            lines.append("")
    lines += ["# Scenario facts (ignored by the loader).", "[synth]", f"scenario = {_q(sc.name)}",
              f"seed = {sc.seed}", f"n_frames = {sc.n_frames}", f"engine = {_q(sc.render.engine)}",
              f"samples = {sc.render.samples}", f"bit_depth = {sc.render.bit_depth}",
              f"image_format = {_q(ext)}", ""]
    return "\n".join(lines)


def write_case(world, out_dir):
    """Write everything but the videos and ``case.toml``; return the truth tracks' radii (px)."""
    sc = world.scenario
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for cid, cam in world.cameras.items():
        save_camera_json(cam, out / "calib" / f"{cid}.json")
        posed = Camera(cid, cam.image_size, cam.K, cam.dist, world.T_car_from_cam[cid][0])
        save_camera_json(posed, out / "calib" / f"{cid}_with_pose.json")
    for owner, ts in world.targets.items():
        write_points(out / "targets" / f"{owner}.csv", PointSet(ts.ids, cmm_points(world, owner)))
        write_points(out / "truth" / f"targets_{owner}.csv", PointSet(ts.ids, ts.centres_mm))
    (out / "meshes").mkdir(exist_ok=True)
    for name, mesh in world.body_meshes.items():
        with atomic_output_path(out / "meshes" / f"{name}.ply") as tmp:
            mesh.export(tmp)
    for name, mesh in world.object_meshes.items():
        with atomic_output_path(out / "meshes" / f"{name}.stl") as tmp:
            mesh.export(tmp)
    truth, radius_px, _ = truth_tracks(world)
    write_tracks(out / "truth" / "tracks.csv", truth)
    aff = truth_affines(world, truth, radius_px)
    with atomic_write(out / "truth" / "radius_px.csv") as f:
        f.write("frame,camera,target,radius_px,a00,a01,a10,a11\n")
        for i in range(len(truth)):
            a = aff[i].ravel()
            f.write(f"{truth.frame[i]},{truth.camera[i]},{truth.target[i]},{radius_px[i]:.4f},"
                    f"{a[0]:.6f},{a[1]:.6f},{a[2]:.6f},{a[3]:.6f}\n")
    write_tracks(out / "seeds.csv", seeds_from_truth(truth, sc.seed_offset_max_px, sc.seed))
    write_poses(out / "truth" / "poses.csv",
                [PoseTrack(n, world.frames, T, world.time_ms) for n, T in world.T_car_from_body.items()])
    write_camera_poses(out / "truth" / "cameras.csv",
                       [PoseTrack(c, world.frames, T, world.time_ms) for c, T in world.T_car_from_cam.items()])
    _write_distances(world, out / "truth" / "distances.csv")
    if sc.path is not None:
        shutil.copyfile(sc.path, out / "scenario.toml")
    return truth, radius_px


def _write_distances(world, path):
    """Distances of every body to every object flagged ``distance`` (mdh's own engine)."""
    try:
        from mdh_core.distance.engine import compute_distances
        from mdh_core.io.tables import DistanceRows, write_distances
    except ImportError:       # the engine is an optional part of the build
        return False
    objects = {o.name: world.object_meshes[o.name] for o in world.scenario.objects if o.distance}
    if not objects:
        return False
    parts = [compute_distances(world.body_meshes[b], objects, world.frames, world.T_car_from_body[b],
                               time_ms=world.time_ms, body_name=b)
             for b in world.body_meshes if b == "head" or len(world.body_meshes) == 1]
    cat = lambda k: np.concatenate([getattr(p, k) for p in parts])  # noqa: E731
    rows = DistanceRows(cat("frame"), cat("time_ms"), cat("body"), cat("object"), cat("distance_mm"),
                        cat("body_xyz_mm"), cat("object_xyz_mm"))
    write_distances(path, rows)
    return True


def synth_command(scenario_path, out_dir, progress=None, render=True, frames=None):
    """The ``mdh synth SCENARIO --out CASE_DIR`` pipeline.

    Parameters
    ----------
    scenario_path : path-like
        Scenario TOML, or the name of a shipped one (``"default"``, ``"sled_6dof"``, ...).
    out_dir : path-like
        Case folder (created; files of the same names are replaced).
    progress : callable(iterable, total=, desc=) or None
        Wraps the rendering loop (one step per camera image), e.g. a tqdm (which shows the
        time left).
    render : bool
        False: write the case and truth without videos (no bpy needed; the case then has no
        ``video`` entries).
    frames : sequence of int, optional
        Render only these frames (previews); the truth still covers every frame.

    Returns
    -------
    case_path : Path
        ``out_dir / "case.toml"``.

    Raises
    ------
    MdhInputError
        Bad scenario (one line naming the file and key), or bpy missing when rendering.
    """
    sc = load_scenario(scenario_path)
    out = Path(out_dir)
    t0 = time.perf_counter()
    world = build_world(sc)
    truth_rows, radius_px = write_case(world, out)
    t_truth = time.perf_counter() - t0
    info = {"scenario": sc.name, "truth_s": t_truth}
    if render:
        import importlib.util

        from .render import render_world

        if importlib.util.find_spec("bpy") is None:
            raise MdhInputError("mdh synth needs Blender as a Python module: pip install 'bpy==5.0.*' "
                                "(or pass render=False for truth only)")
        video = out / "video"
        if frames is None and video.exists():
            shutil.rmtree(video)
        info.update(render_world(world, video, progress=progress, frames=frames))
    info["total_s"] = time.perf_counter() - t0
    with atomic_write(out / "truth" / "render.json") as f:
        json.dump(info, f, indent=2)
    case_path = out / "case.toml"
    with atomic_write(case_path) as f:
        f.write(_case_toml(world, radius_px, render, "png" if sc.render.format == "png" else "tiff", truth_rows))
    return case_path
