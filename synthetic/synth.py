"""``mdh synth SCENARIO --out CASE_DIR``: a complete case with exact truth, rendered by Blender.

Layout written into ``CASE_DIR`` (paths relative to ``case.toml``)::

    case.toml                       the case (contract format) + [tracking] target_kind, target_radius_px
    scenario.toml                   copy of the scenario it was made from
    calib/<cam>.json                OpenCV calibration (no pose)
    calib/<cam>_with_pose.json      ... with the true frame-0 T_car_from_cam
    video/<cam>/frame_NNNNNN.png    the rendered sequence (png or tiff; 8, 12-in-16 or 16 bit), or
    video/<cam>.cine, .mraw + .cihx   ... as a Phantom / Photron RAW file (format "cine" / "mraw")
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
from dataclasses import replace
from pathlib import Path

import numpy as np

from mdh_core.errors import MdhInputError
from mdh_core.io.tables import PointSet, Tracks, atomic_write, write_points, write_tracks

from synthetic import casefile, rawcase
from synthetic.scenario import load_scenario
from synthetic.scene import build_world, cmm_points, truth_affines, truth_tracks
from synthetic.world import seeds_from_truth

__all__ = ["synth_command", "write_case", "blender_case_toml", "write_truth_distances"]


def blender_case_toml(world, radius_px, with_video, ext, truth=None, timing=None):
    """Text of the ``case.toml`` of a rendered (or truth-only) scenario case.

    Parameters
    ----------
    world : synthetic.scene.World
    radius_px : ndarray, shape (N,)
        Apparent pattern radius of every truth row (px); their median is the default
        ``target_radius_px``.
    with_video : bool
        Cameras get ``video = "video/<cam>"``.
    ext : str
        The image format named in the facts (``render.format``).
    truth : Tracks, optional
        The truth rows of ``radius_px``: every target then gets its own median radius (and the
        car targets their kind when it differs from the head's).
    timing : (first_frame_time_ms, time_offsets_ms, notes), optional
        From :func:`synthetic.rawcase.case_timing` (default: the scenario's, no RAW headers).

    Returns
    -------
    str
    """
    sc = world.scenario
    head = next((b for b in sc.bodies if b.name == "head"), sc.bodies[0])
    tracking = {"target_kind": world.targets[head.name].kind,
                "target_radius_px": float(np.round(np.median(radius_px), 2)) if len(radius_px) else 0.0,
                "polarity": "dark"}
    if sc.render.motion_blur_shutter > 0:     # the exposure as a fraction of the frame interval: a camera setting
        tracking["shutter_fraction"] = float(sc.render.motion_blur_shutter)
    # per-target overrides the tracker understands: car targets' kind (when it differs from the
    # head's) and every target's apparent radius (median over its truth rows)
    car_kind = world.targets["car"].kind
    head_kind = world.targets[head.name].kind
    per_target = {}
    if truth is not None and len(radius_px):
        for tid in dict.fromkeys(truth.target):
            m = truth.target == tid
            per_target[tid] = {"target_radius_px": float(np.round(np.median(radius_px[m]), 2))}
            if car_kind != head_kind and tid in world.targets["car"].ids:
                per_target[tid]["target_kind"] = car_kind
    facts = {"scenario": sc.name, "seed": sc.seed, "n_frames": sc.n_frames, "engine": sc.render.engine,
             "samples": sc.render.samples, "bit_depth": sc.render.bit_depth, "image_format": ext}
    comments = [f"# Synthetic case rendered by `mdh synth` from scenario {sc.name!r} (seed {sc.seed}).",
                "# Frames: car x forward, y right, z down (mm). Truth in truth/."]
    t0, offsets, notes = timing if timing is not None else rawcase.case_timing(sc)
    return casefile.case_toml(comments, sc.fps, list(world.cameras), with_video, [b.name for b in sc.bodies],
                              list(world.object_meshes), tracking, per_target,
                              "# Scenario facts (ignored by the loader).", {"synth": facts},
                              video_suffix=rawcase.video_suffixes(sc) if with_video else "",
                              first_frame_time_ms=t0, time_offsets_ms=offsets, notes=notes)


def video_frame_truth(world, truth, *per_row):
    """Truth rows renumbered to each camera's video frames (``frame - video_start_frame``).

    Rows of frames a camera did not record (before its ``video_start_frame``) are dropped;
    ``per_row`` arrays (one value per truth row) are filtered alike. Sorted by frame, camera, target.

    Returns
    -------
    (Tracks, *arrays)
    """
    start = {c.id: c.video_start_frame for c in world.scenario.cameras}
    shift = np.array([start[c] for c in truth.camera], dtype=np.int64)
    frame = truth.frame - shift
    keep = frame >= 0
    order = np.lexsort((truth.target[keep], truth.camera[keep], frame[keep]))
    idx = np.flatnonzero(keep)[order]
    out = Tracks(frame[idx], truth.camera[idx], truth.target[idx], truth.uv_px[idx], truth.quality[idx])
    return (out, *(np.asarray(a)[idx] for a in per_row))


def write_case(world, out_dir):
    """Write everything but the videos and ``case.toml``; return the truth tracks' radii (px)."""
    sc = world.scenario
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    casefile.write_calibrations(out, world.cameras.values(), world.T_car_from_cam)
    for owner, ts in world.targets.items():
        write_points(out / "targets" / f"{owner}.csv", PointSet(ts.ids, cmm_points(world, owner)))
        write_points(out / "truth" / f"targets_{owner}.csv", PointSet(ts.ids, ts.centres_mm))
    casefile.write_meshes(out, world.body_meshes, world.object_meshes)
    truth, radius_px, _ = truth_tracks(world)
    aff = truth_affines(world, truth, radius_px)
    truth, radius_px, aff = video_frame_truth(world, truth, radius_px, aff)
    write_tracks(out / "truth" / "tracks.csv", truth)
    with atomic_write(out / "truth" / "radius_px.csv") as f:
        f.write("frame,camera,target,radius_px,a00,a01,a10,a11\n")
        for i in range(len(truth)):
            a = aff[i].ravel()
            f.write(f"{truth.frame[i]},{truth.camera[i]},{truth.target[i]},{radius_px[i]:.4f},"
                    f"{a[0]:.6f},{a[1]:.6f},{a[2]:.6f},{a[3]:.6f}\n")
    write_tracks(out / "seeds.csv", seeds_from_truth(truth, sc.seed_offset_max_px, sc.seed))
    # truth times on the case's clock: time since the trigger (scenario trigger_frame)
    casefile.write_motion_truth(out, world.frames, world.time_ms + sc.first_frame_time_ms, world.T_car_from_body,
                                world.T_car_from_cam)
    write_truth_distances(world, out / "truth" / "distances.csv")
    if sc.path is not None:
        shutil.copyfile(sc.path, out / "scenario.toml")
    return truth, radius_px


def write_truth_distances(world, path):
    """Distances of the head (or the only body) to every object flagged ``distance``.

    mdh's own exact engine on the true poses (:func:`synthetic.casefile.write_distance_truth`).

    Returns
    -------
    bool
        False (nothing written) when no object is flagged or the engine is not in the build.
    """
    try:
        import mdh_core.distance.engine  # noqa: F401
    except ImportError:       # the engine is an optional part of the build
        return False
    objects = {o.name: world.object_meshes[o.name] for o in world.scenario.objects if o.distance}
    if not objects:
        return False
    bodies = {b: m for b, m in world.body_meshes.items() if b == "head" or len(world.body_meshes) == 1}
    casefile.write_distance_truth(path, bodies, world.T_car_from_body, objects, world.frames,
                                  world.time_ms + world.scenario.first_frame_time_ms)
    return True


def synth_command(scenario_path, out_dir, progress=None, render=True, frames=None, keep_frames=False,
                  video_format=None):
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
        Render only these frames (previews); the truth still covers every frame. A preview
        writes PNG frames whatever the format (a RAW file holds the whole sequence).
    keep_frames : bool
        With a RAW format, keep the rendered PNG frames beside the RAW files (tests, debugging).
    video_format : {"png", "tiff", "cine", "mraw"}, optional
        Write every camera in this format, whatever the scenario says (``mdh synth --format``).

    Returns
    -------
    case_path : Path
        ``out_dir / "case.toml"``.

    Raises
    ------
    MdhInputError
        Bad scenario (one line naming the file and key), or bpy missing when rendering.
    """
    sc = load_scenario(scenario_path, video_format=video_format)
    out = Path(out_dir)
    t0 = time.perf_counter()
    world = build_world(sc)
    truth_rows, radius_px = write_case(world, out)
    t_truth = time.perf_counter() - t0
    info = {"scenario": sc.name, "truth_s": t_truth}
    if render:
        import importlib.util

        from synthetic.render import render_world

        if importlib.util.find_spec("bpy") is None:
            raise MdhInputError("mdh synth needs Blender as a Python module: pip install zstandard requests cython, "
                                "then pip install --no-deps 'bpy==5.0.*' (README \"Blender\"; "
                                "or --no-render for truth only)")
        video = out / "video"
        if frames is None and video.exists():
            shutil.rmtree(video)
        info.update(render_world(world, video, progress=progress, frames=frames))
    timing = None
    if render and frames is None and any(sc.camera_format(c.id) in rawcase.RAW_FORMATS for c in sc.cameras):
        videos = rawcase.write_raw_videos(sc, out / "video", keep_frames=keep_frames)
        info["raw_videos"] = {c: str(p.relative_to(out)) for c, p in videos.items()}
        timing = rawcase.case_timing(sc, videos)
    elif render and frames is not None:
        # a preview: frame folders (PNG for a RAW format)
        png = lambda fmt: "png" if fmt in rawcase.RAW_FORMATS else fmt  # noqa: E731
        sc_png = replace(sc, render=replace(sc.render, format=png(sc.render.format)),
                         cameras=tuple(replace(c, format=png(c.format) if c.format else "") for c in sc.cameras))
        world = replace(world, scenario=sc_png)
    info["total_s"] = time.perf_counter() - t0
    with atomic_write(out / "truth" / "render.json") as f:
        json.dump(info, f, indent=2)
    return casefile.write_case_toml(out, blender_case_toml(world, radius_px, render, sc.render.format, truth_rows,
                                                           timing))
