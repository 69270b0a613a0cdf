"""``mdh calibrate``: panel, stereo and wand camera calibration (argument parsing and printing).

Verbs (see ``docs/calibration.md``)::

    mdh calibrate panel IMAGES... --pattern chessboard --size 9x6 --square 25 --out cam.json
    mdh calibrate stereo --cam1 IMAGES... --cam2 IMAGES... --pattern ... --out DIR
    mdh calibrate wand VIDEO_1 VIDEO_2 [...] --cameras C1.json C2.json [...] --length MM --out DIR

The files are read and written by :mod:`mdh_core.calibrate.files`, the numerics are in
:mod:`mdh_core.calibrate.panel` and :mod:`mdh_core.calibrate.wand`.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from mdh_core.calibrate import panel as cp
from mdh_core.calibrate import wand as cw
from mdh_core.calibrate.files import (calibrate_images, detect_wand_videos, panel_report, wand_report,
                                      write_json, write_panel_outputs)
from mdh_core.cli.argtypes import positive_int
from mdh_core.errors import MdhInputError
from mdh_core.geometry.camera import load_camera_json, save_camera_json


def pattern_from_args(args):
    cols, rows = cp.parse_size(args.size)
    return cp.Pattern(kind=args.pattern, cols=cols, rows=rows, square_mm=float(args.square),
                      marker_mm=args.marker, dictionary=args.dictionary)


def _print_panel(cal):
    cam = cal.camera
    print(f"{cam.id}: {len(cal.used)} of {len(cal.views)} views used, RMS {cal.rms_px:.3f} px")
    for v in cal.views:
        if not v.accepted:
            print(f"  rejected {v.name}: {v.reason}")
    print(f"  fx {cam.K[0, 0]:.2f} fy {cam.K[1, 1]:.2f} cx {cam.K[0, 2]:.2f} cy {cam.K[1, 2]:.2f} px "
          f"(+- {cal.intrinsics_std['fx']:.2f}, {cal.intrinsics_std['fy']:.2f}, "
          f"{cal.intrinsics_std['cx']:.2f}, {cal.intrinsics_std['cy']:.2f})")
    print("  dist " + " ".join(f"{d:.5g}" for d in cam.dist))
    worst = int(np.argmax(cal.view_rms_px))
    print(f"  per-view RMS {cal.view_rms_px.min():.3f}..{cal.view_rms_px.max():.3f} px "
          f"(worst {cal.used[worst]}); coverage: {100 * cal.coverage['cell_fraction']:.0f} % of cells, "
          f"{100 * cal.coverage['radius_fraction']:.0f} % of the radius")


def _emit(messages):
    for m in messages:
        warnings.warn(m, stacklevel=2)


def _calibrate_args(inputs, pattern, args, camera_id):
    return calibrate_images(inputs, pattern, camera_id, every=args.every, max_blur_px=args.max_blur,
                            subpix_half_window_px=args.subpix_window, model=args.model, fix_k3=args.fix_k3,
                            max_view_rms_px=args.max_view_rms)


# --- verbs ---------------------------------------------------------------------------------
def cmd_panel(args):
    """``mdh calibrate panel``: one camera from panel images -> camera JSON, report, PNG."""
    pattern = pattern_from_args(args)
    out = Path(args.out)
    camera_id = args.id or out.stem
    cal, first = _calibrate_args(args.images, pattern, args, camera_id)
    png_path = write_panel_outputs(cal, first, pattern, out)
    report_path = out.with_name(out.stem + ".report.json")
    write_json(report_path, panel_report(cal, pattern))
    _print_panel(cal)
    _emit(cal.warnings)
    print(f"wrote {out}, {report_path} and {png_path}")
    return 0


def cmd_stereo(args):
    """``mdh calibrate stereo``: two cameras, same panel poses -> 2 camera JSON, stereo.json."""
    pattern = pattern_from_args(args)
    out = Path(args.out)
    id1, id2 = args.ids
    if id1 == id2:
        raise MdhInputError(f"--ids: the two cameras need different ids, got {id1!r} twice")
    cal1, first1 = _calibrate_args(args.cam1, pattern, args, id1)
    cal2, first2 = _calibrate_args(args.cam2, pattern, args, id2)
    st = cp.stereo_calibrate(cal1, cal2, pattern)
    for cal, first in ((cal1, first1), (cal2, first2)):
        write_panel_outputs(cal, first, pattern, out / f"{cal.camera.id}.json")
    report = {"T_cam2_from_cam1": st.T_cam2_from_cam1.tolist(), "cam1": id1, "cam2": id2,
              "baseline_mm": st.baseline_mm, "axis_angle_deg": st.axis_angle_deg,
              "rms_px": st.rms_px, "pairs": [list(p) for p in st.pairs],
              "cameras": [panel_report(cal1, pattern), panel_report(cal2, pattern)],
              "warnings": cal1.warnings + cal2.warnings + st.warnings}
    write_json(out / "stereo.json", report)
    _print_panel(cal1)
    _print_panel(cal2)
    t = st.T_cam2_from_cam1[:3, 3]
    print(f"stereo {id1} -> {id2}: {len(st.pairs)} pairs, RMS {st.rms_px:.3f} px, baseline "
          f"{st.baseline_mm:.2f} mm, optical axes {st.axis_angle_deg:.2f} deg apart, "
          f"t = ({t[0]:.2f}, {t[1]:.2f}, {t[2]:.2f}) mm")
    _emit(cal1.warnings + cal2.warnings + st.warnings)
    print(f"wrote {out / (id1 + '.json')}, {out / (id2 + '.json')} and {out / 'stereo.json'}")
    return 0


def cmd_wand(args):
    """``mdh calibrate wand``: relative poses from wand footage -> camera JSONs, wand.json."""
    if len(args.videos) < 2:
        raise MdhInputError("mdh calibrate wand needs at least two videos")
    if len(args.cameras) != len(args.videos):
        raise MdhInputError(f"--cameras: {len(args.cameras)} camera JSON files for "
                            f"{len(args.videos)} videos; give one per video, in the same order")
    cams = [load_camera_json(p) for p in args.cameras]
    ids = [c.id for c in cams]
    if len(set(ids)) != len(ids):
        raise MdhInputError(f"--cameras: camera ids must differ, got {', '.join(ids)}")
    uv, reasons, n_frames = detect_wand_videos(args.videos, cams, args.cameras)
    cal = cw.calibrate_wand(np.stack(uv), cams, args.length, refine_intrinsics=args.refine_intrinsics,
                            det_reasons=reasons)
    if (args.car_targets is None) != (args.car_tracks is None):
        raise MdhInputError("--car-targets and --car-tracks go together")
    if args.car_targets is not None:
        from mdh_core.io.tables import read_points, read_tracks

        car = read_points(args.car_targets, "car targets")
        tracks = read_tracks(args.car_tracks, cameras=ids)
        cw.align_to_car(cal, car, tracks)
    out = Path(args.out)
    for cam in cal.cameras:
        save_camera_json(cam, out / f"{cam.id}.json")
    report = wand_report(cal, args.videos)
    write_json(out / "wand.json", report)
    print(f"wand: {len(cal.frames)} of {n_frames} frames used; wand length {cal.length_mean_mm:.3f} "
          f"+- {cal.length_std_mm:.3f} mm (nominal {cal.length_mm:g} mm, std "
          f"{100 * cal.length_std_mm / cal.length_mm:.3f} %)")
    for cam, rms in zip(cal.cameras, cal.rms_px):
        print(f"  {cam.id}: RMS {rms:.3f} px, fx {cam.K[0, 0]:.2f} fy {cam.K[1, 1]:.2f}")
    for p in cal.pairs:
        print(f"  {cal.cameras[0].id} -> {p['camera']}: baseline {p['baseline_mm']:.1f} mm, "
              f"optical axes {p['axis_angle_deg']:.1f} deg apart")
    if cal.car_alignment:
        a = cal.car_alignment
        print(f"  car frame: {len(a['targets'])} targets, RMS {a['rms_mm']:.3f} mm, "
              f"scale error {a['scale_error_percent']:.3f} %")
    _emit(cal.warnings)
    print(f"wrote {len(cal.cameras)} camera JSON files and {out / 'wand.json'}")
    return 0


# --- argparse ------------------------------------------------------------------------------
def _add_panel_options(s):
    s.add_argument("--pattern", choices=cp.PATTERNS, required=True, help="calibration panel type")
    s.add_argument("--size", required=True, metavar="COLSxROWS",
                   help="chessboard: inner corners; circles: circles; charuco: squares")
    s.add_argument("--square", type=float, required=True, metavar="MM",
                   help="square size (circles: centre spacing), mm")
    s.add_argument("--marker", type=float, default=None, metavar="MM",
                   help="ChArUco marker size, mm (default 0.75 * square)")
    s.add_argument("--dictionary", default="DICT_4X4_50", help="ChArUco ArUco dictionary (default DICT_4X4_50)")
    s.add_argument("--model", choices=cp.MODELS, default="standard",
                   help="distortion model: standard (k1 k2 p1 p2 k3) or rational (8 coefficients)")
    s.add_argument("--fix-k3", action="store_true", help="keep k3 = 0")
    s.add_argument("--max-blur", type=float, default=cp.BLUR_MAX_EDGE_WIDTH_PX, metavar="PX",
                   help=f"reject views with wider edges (default {cp.BLUR_MAX_EDGE_WIDTH_PX:g} px)")
    s.add_argument("--max-view-rms", type=float, default=None, metavar="PX",
                   help="reject views with a larger RMS error and calibrate again")
    s.add_argument("--subpix-window", type=positive_int, default=None, metavar="PX",
                   help="chessboard cornerSubPix half window (default adaptive; OpenCV samples use 11)")
    s.add_argument("--every", type=positive_int, default=1, metavar="N", help="video input: use every N-th frame")


def add_calibrate_parser(subparsers):
    """Add ``calibrate {panel,stereo,wand}`` to an argparse subparsers object.

    Each sub-verb sets ``func(args) -> 0``; bad input raises :class:`mdh_core.errors.MdhError`.
    """
    p = subparsers.add_parser("calibrate", help="camera calibration: panel, stereo or wand")
    sub = p.add_subparsers(dest="calibrate_verb", metavar="KIND", required=True)

    s = sub.add_parser("panel", help="intrinsics of one camera from panel images -> camera JSON")
    s.add_argument("images", nargs="+", metavar="IMAGES", help="image files, folders or a video")
    _add_panel_options(s)
    s.add_argument("--id", default=None, help="camera id (default: the --out file name)")
    s.add_argument("--out", required=True, metavar="CAM.json",
                   help="camera JSON; also writes CAM.report.json and CAM.coverage.png")
    s.set_defaults(func=cmd_panel)

    s = sub.add_parser("stereo", help="two cameras seeing the same panel -> relative pose")
    s.add_argument("--cam1", nargs="+", required=True, metavar="IMAGES", help="camera 1 images")
    s.add_argument("--cam2", nargs="+", required=True, metavar="IMAGES",
                   help="camera 2 images, the same panel poses in the same order")
    s.add_argument("--ids", nargs=2, default=("cam_1", "cam_2"), metavar=("ID1", "ID2"))
    _add_panel_options(s)
    s.add_argument("--out", required=True, metavar="DIR",
                   help="writes ID1.json, ID2.json, their coverage PNGs and stereo.json")
    s.set_defaults(func=cmd_stereo)

    s = sub.add_parser("wand", help="relative poses of 2+ cameras from a two-ball wand")
    s.add_argument("videos", nargs="+", metavar="VIDEO", help="one synchronised video per camera")
    s.add_argument("--cameras", nargs="+", required=True, metavar="CAM.json",
                   help="initial intrinsics per video (panel calibrations), same order")
    s.add_argument("--length", type=float, required=True, metavar="MM", help="ball centre distance, mm")
    s.add_argument("--refine-intrinsics", action="store_true", help="also adjust fx fy cx cy k1 k2")
    s.add_argument("--car-targets", default=None, metavar="CSV", help="car reference targets id,x,y,z")
    s.add_argument("--car-tracks", default=None, metavar="CSV",
                   help="their image positions frame,camera,target,u,v: align to the car frame")
    s.add_argument("--out", required=True, metavar="DIR", help="writes <id>.json per camera and wand.json")
    s.set_defaults(func=cmd_wand)
    return p
