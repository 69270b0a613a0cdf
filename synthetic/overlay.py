"""Headless Blender overlay: ``mdh blender CASE --results DIR --out overlay.mp4``.

Runs the MDH add-on's operators (``blender_addon/mdh_blender``) through the ``bpy`` module:
Import case (meshes, head animation, cameras with video, distance display), then Render
overlay from one camera. Importing this module does not import bpy (only calling does), so the
CLI can import it without the ``blender`` extra installed.

Usage::

    mdh blender CASE.toml --results DIR --out overlay.mp4 \
        [--camera cam_0] [--frames 0 199] [--engine CYCLES] [--samples 8] [--opacity 0.8] [--no-marks]

With ``tracks.csv`` and ``cameras.csv`` in the results folder the tracked targets are marked as
in ``overlay.mp4`` (``mdh_core.show.marks``: ring at the measured position coloured by the
residual, square for an outlier, dashed ring for a lost target at its projection, cross at the
solution's projection).
``--out`` ending in ``.mp4`` writes a movie, anything else a folder of ``frame_<n>.png``.
Blender reads image folders and AVI/MP4/MOV/MKV; a camera whose video is a Phantom ``.cine`` or
Photron ``.mraw`` gets no background (export it to an image folder first).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path
from types import SimpleNamespace

#: Where the add-on's package lies in a source checkout (an installed mdh has ``mdh_blender``).
ADDON_PARENT = Path(__file__).resolve().parent.parent / "blender_addon"

ENGINES = ("CYCLES", "EEVEE", "WORKBENCH")


def _mdh_error(msg):
    from mdh_core.errors import MdhInputError

    return MdhInputError(msg)


def ensure_addon():
    """Register the add-on from the repository (idempotent); return the ``bpy`` module."""
    try:
        from synthetic.render import import_bpy
        bpy = import_bpy()
    except ImportError:
        raise _mdh_error("mdh blender needs the bpy module (Blender 5.0, Python 3.11): pip install zstandard requests "
                         "cython, then pip install --no-deps 'bpy==5.0.*' (README \"Blender\")") from None
    if not hasattr(bpy.types, "MDH_OT_import_case"):
        try:
            import mdh_blender  # installed with mdh (pyproject maps it from blender_addon/)
        except ImportError:
            if str(ADDON_PARENT) not in sys.path:
                sys.path.insert(0, str(ADDON_PARENT))
            import mdh_blender

        mdh_blender.register()
    return bpy


def _call(op, **kwargs):
    """Run an operator; its error report (RuntimeError in background mode) -> MdhInputError."""
    try:
        res = op(**kwargs)
    except RuntimeError as exc:
        msg = " ".join(str(exc).split())
        raise _mdh_error(msg.removeprefix("Error: ")) from None
    if "FINISHED" not in res:
        raise _mdh_error(f"Blender operator {op.idname_py()} did not finish ({', '.join(sorted(res))})")


def addon_module(bpy, name):
    """Submodule ``name`` of the registered add-on (from the repository, or an installed extension)."""
    import importlib

    return importlib.import_module(bpy.types.MDH_OT_import_case.__module__.rsplit(".", 1)[0] + "." + name)


def add_target_marks(bpy, scene, case_path, results, cams):
    """Mark the tracked targets of every camera (``mdh_core.show.marks``); {camera: number of marks}.

    Nothing is added (empty dict) when the results folder lacks ``tracks.csv`` or ``cameras.csv``
    (e.g. poses solved elsewhere): the marks are evidence on top of the overlay, not needed for it."""
    from mdh_core.io.case import load_case
    from mdh_core.show.marks import blender_mark_locations, results_marks

    if not all((Path(results) / n).is_file() for n in ("tracks.csv", "poses.csv", "cameras.csv")):
        return {}
    bl_marks = addon_module(bpy, "marks")
    case = load_case(case_path)
    counts = {}
    for cam_id, m in results_marks(case, results).items():
        if cam_id not in cams:
            continue
        cal = case.cameras[cam_id].calibration
        loc = blender_mark_locations(m.uv_px, cal.K, cal.dist, bl_marks.MARK_DEPTH_MM)
        loc_pred = blender_mark_locations(m.uv_pred_px, cal.K, cal.dist, bl_marks.MARK_DEPTH_MM)
        bl_marks.make_target_marks(scene, cams[cam_id], SimpleNamespace(**vars(m), loc_mm=loc, loc_pred_mm=loc_pred))
        counts[cam_id] = len(m)
    return counts


def blender_addon_command(case, results, out, camera=None, frames=None, engine="CYCLES", samples=8,
                          opacity=0.8, marks=True):
    """Build the Blender scene of an analysed case and render the overlay, headless.

    Parameters
    ----------
    case : path-like
        ``case.toml``.
    results : path-like
        Folder with ``poses.csv`` (required), ``cameras.csv`` and ``distances.csv``.
    out : path-like
        ``*.mp4``: H.264 movie; otherwise a folder of ``frame_<n>.png``. Written atomically.
    camera : str, optional
        Case camera id to render from (default: the first camera with a video, else the first).
    frames : (int, int), optional
        First and last frame (inclusive); default every frame with a pose.
    engine : {"CYCLES", "EEVEE", "WORKBENCH"}
        CYCLES (default) and EEVEE honour the car parts' holdouts; WORKBENCH is a fast preview
        that draws the head in front of everything.
    samples : int
        Render samples per pixel (Cycles/EEVEE).
    opacity : float
        Opacity of the rendered head over the video, 0..1.
    marks : bool
        Mark the tracked targets (needs ``tracks.csv`` and ``cameras.csv`` in ``results``; see the
        module docstring).

    Returns
    -------
    dict
        The import summary plus ``out`` (Path), ``camera`` and ``marks`` (number of target marks
        of the rendered camera, over every frame; 0 without marks).

    Raises
    ------
    MdhInputError
        Bad case, results or arguments (one line).
    """
    if engine not in ENGINES:
        raise _mdh_error(f"engine {engine!r}: use one of {', '.join(ENGINES)}")
    if frames is not None and (len(frames) != 2 or int(frames[0]) > int(frames[1]) or int(frames[0]) < 0):
        raise _mdh_error(f"frames {frames!r}: give first and last frame, 0 <= first <= last")
    out = Path(out).resolve()
    os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="mdh_blender_prefs_"))
    case_path = Path(case).resolve()
    bpy = ensure_addon()
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    _call(bpy.ops.mdh.import_case, case_path=str(case_path), results_dir=str(Path(results).resolve()))
    cams = {ob["mdh_camera"]: ob for ob in scene.objects if ob.type == "CAMERA" and "mdh_camera" in ob}
    if not cams:
        raise _mdh_error(f"{case}: no camera has a pose (cameras.csv or T_car_from_cam in the calibration)")
    if camera is None:
        with_video = [c for c in sorted(cams) if "mdh_video_clip" in cams[c]]
        camera = (with_video or sorted(cams))[0]
    elif camera not in cams:
        raise _mdh_error(f"camera {camera!r} is not in the scene (have {', '.join(sorted(cams))})")
    n_marks = add_target_marks(bpy, scene, case_path, results, cams) if marks else {}
    if n_marks:
        addon_module(bpy, "marks").show_marks_of(scene, camera)
    fmt = "MP4" if out.suffix.lower() == ".mp4" else "PNG"
    fs, fe = (-1, -1) if frames is None else (int(frames[0]), int(frames[1]))
    _call(bpy.ops.mdh.render_overlay, camera=camera, filepath=str(out), file_format=fmt, engine=engine,
          samples=int(samples), opacity=float(opacity), frame_start=fs, frame_end=fe)
    summary = {k: scene.get(k) for k in ("mdh_min_frame", "mdh_min_distance_mm")}
    summary.update(out=out, camera=camera, marks=n_marks.get(camera, 0))
    return summary


PRESETS = ("review", "camera", "hold", "orbit")


def review_command(results, out, preset="review", case=None, camera=None, engine="CYCLES", samples=16,
                   size_wh=(1280, 720), frames=None):
    """Render the presentation movie of an analysed case headless (add-on operator ``mdh.render_review``).

    Parameters
    ----------
    results : path-like
        Results folder: ``poses.csv``, ``distances.csv``, ``<body>_vertex_distance.npz``
        (``mdh heatmap RESULTS`` writes it) and ``summary.json`` naming the case.
    out : path-like
        ``*.mp4`` or a folder of PNG frames (``frame_<n>.png``, n = output frame); written atomically.
    preset : {"review", "camera", "hold", "orbit"}
    case : path-like, optional
        Default: the case ``summary.json`` names.
    camera : str, optional
        Case camera whose direction the ``camera`` and ``hold`` shots take.
    engine : {"CYCLES", "EEVEE", "WORKBENCH"}
    samples : int
    size_wh : (int, int)
    frames : (int, int), optional
        First and last *output* frame (inclusive), e.g. to render a part or measure.

    Returns
    -------
    dict
        ``out``, ``n_frames`` (output frames rendered), ``seconds_per_frame`` (with the scene's
        build), ``render_seconds_per_frame`` (rendering only), ``mdh_min_frame``,
        ``mdh_min_distance_mm``.
    """
    import time

    if preset not in PRESETS:
        raise _mdh_error(f"preset {preset!r}: use one of {', '.join(PRESETS)}")
    if engine not in ENGINES:
        raise _mdh_error(f"engine {engine!r}: use one of {', '.join(ENGINES)}")
    if frames is not None and (len(frames) != 2 or int(frames[0]) > int(frames[1]) or int(frames[0]) < 0):
        raise _mdh_error(f"frames {frames!r}: give first and last output frame, 0 <= first <= last")
    from mdh_core.pipeline.heatmap import case_of_results, ensure_full_heatmap

    if case is None:
        case = case_of_results(results)
    ensure_full_heatmap(results, case, log=lambda line: print(f"mdh blender: {line}", file=sys.stderr, flush=True))
    out = Path(out).resolve()
    os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="mdh_blender_prefs_"))
    bpy = ensure_addon()
    bpy.ops.wm.read_homefile(use_empty=True)
    fs, fe = (-1, -1) if frames is None else (int(frames[0]), int(frames[1]))
    t0 = time.perf_counter()
    _call(bpy.ops.mdh.render_review, case_path=str(Path(case).resolve()), results_dir=str(Path(results).resolve()),
          filepath=str(out), preset=preset, camera=camera or "", engine=engine, samples=int(samples),
          width=int(size_wh[0]), height=int(size_wh[1]), frame_start=fs, frame_end=fe)
    elapsed = time.perf_counter() - t0
    sc = bpy.data.scenes["MDH review"]
    n = sc.frame_end - sc.frame_start + 1
    return {"out": out, "n_frames": n, "seconds_per_frame": elapsed / max(n, 1),
            "render_seconds_per_frame": float(sc.get("mdh_render_s", elapsed)) / max(n, 1),
            "mdh_min_frame": sc.get("mdh_min_frame"), "mdh_min_distance_mm": sc.get("mdh_min_distance_mm")}


def main(argv=None):
    ap = argparse.ArgumentParser(description="Render the MDH Blender overlay headless (bpy module).")
    ap.add_argument("case")
    ap.add_argument("--results", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--camera")
    ap.add_argument("--frames", nargs=2, type=int, metavar=("FIRST", "LAST"))
    ap.add_argument("--engine", default="CYCLES", choices=ENGINES)
    ap.add_argument("--samples", type=int, default=8)
    ap.add_argument("--opacity", type=float, default=0.8)
    ap.add_argument("--no-marks", action="store_true", help="do not mark the tracked targets")
    args = ap.parse_args(argv)
    from mdh_core.errors import MdhError

    try:
        res = blender_addon_command(args.case, args.results, args.out, args.camera, args.frames,
                                    args.engine, args.samples, args.opacity, marks=not args.no_marks)
    except MdhError as exc:
        print(f"mdh: error: {exc}", file=sys.stderr)
        return 2
    print(f"mdh blender: wrote {res['out']} (camera {res['camera']})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
