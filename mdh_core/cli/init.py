"""``mdh init --out CASE_DIR --camera ID VIDEO CALIB.json ... --car-targets CAR.csv ...``: a checked
case file from a lab's files, then the seeding of ``mdh seed`` (argument parsing and printing; the
work is :func:`mdh_core.pipeline.init_case.init_case`)."""

from __future__ import annotations

from pathlib import Path

from mdh_core.errors import MdhInputError


def _bodies(values):
    from mdh_core.pipeline.init_case import BodyInput

    out = []
    for v in values or ():
        if len(v) not in (2, 3):
            raise MdhInputError(f"--body {' '.join(v)}: give NAME TARGETS.csv [MESH]")
        out.append(BodyInput(v[0], Path(v[1]), Path(v[2]) if len(v) == 3 else None))
    return out


def cmd_init(args):
    from mdh_core.cli.seed import print_seed_run
    from mdh_core.pipeline.init_case import CameraInput, init_case

    static = set(args.static or ())
    cameras = [CameraInput(c, Path(v), Path(j), "static" if c in static else "dynamic") for c, v, j in args.camera]
    stray = sorted(static - {c.id for c in cameras})
    if stray:
        raise MdhInputError(f"--static {stray[0]}: no --camera of that id")
    run = init_case(args.out, cameras, Path(args.car_targets), _bodies(args.body),
                    [(n, Path(m)) for n, m in args.object or ()], fps=args.fps,
                    first_frame_time_ms=args.first_frame_time_ms, algorithm=args.algorithm,
                    hints_path=args.hints, seed=not args.no_seed, frame=args.frame,
                    corner_half_window_px=args.chessboard_window, force=args.force)
    for cam, h in run.headers.items():
        print(f"{cam}: {h.width_px} x {h.height_px} px, {h.n_frames} frame(s), "
              f"{'no fps in header' if h.fps is None else f'{h.fps:g} frames/s'} ({h.path})")
    targets = ", ".join(f"{o} {n}" for o, n in run.n_targets.items())
    if run.time_offsets_ms is None:
        timing = "no time_offset_ms (no trigger position in every video header)"
    else:
        timing = (f"first_frame_time_ms {run.first_frame_time_ms:g} and time_offset_ms "
                  + ", ".join(f"{c} {t:g}" for c, t in run.time_offsets_ms.items()) + " from the video headers")
    print(f"wrote {run.case_path} (fps {run.fps:g} from the {run.fps_source}; targets: {targets}; {timing})")
    if run.seed is None:
        print(f"not seeded (--no-seed); next: mdh seed {run.case_path} --hints HINTS.csv")
    else:
        print_seed_run(run.seed)
    return 0


def add_init_parser(sub):
    """Add the ``init`` verb to the ``mdh`` sub-parsers."""
    s = sub.add_parser("init", help="a checked case.toml from videos, calibrations, target lists and meshes, "
                                    "then the seeding of mdh seed")
    s.add_argument("--out", required=True, metavar="CASE_DIR", help="folder of the new case.toml (created if needed)")
    s.add_argument("--camera", nargs=3, action="append", required=True, metavar=("ID", "VIDEO", "CALIB"),
                   help="a camera: id, video (.cine, .mraw, .avi/.mp4 or a folder of images) and calibration JSON; "
                        "repeat per camera")
    s.add_argument("--car-targets", required=True, metavar="CAR.csv", help="car reference targets id,x,y,z (mm, car frame)")
    s.add_argument("--body", nargs="+", action="append", metavar="NAME TARGETS [MESH]",
                   help="a body: name, targets id,x,y,z (mm, body frame), optional mesh (.ply/.stl/.obj, body frame); "
                        "repeat per body")
    s.add_argument("--object", nargs=2, action="append", metavar=("NAME", "MESH"),
                   help="a static car part: name and mesh (car frame); repeat per object")
    s.add_argument("--static", action="append", metavar="ID",
                   help="this camera's orientation is static (its calibration's T_car_from_cam); default dynamic")
    s.add_argument("--fps", type=float, default=None,
                   help="frame rate, frames/s (default: the video headers, which must agree; needed for image folders)")
    s.add_argument("--first-frame-time-ms", type=float, default=None, metavar="MS",
                   help="time of case frame 0, ms (default: from the CINE/MRAW headers' trigger position, "
                        "so that time_ms is the time since the trigger; else 0)")
    s.add_argument("--algorithm", default=None, help="[tracking] algorithm (default correlation_advanced)")
    s.add_argument("--hints", default=None, help="clicks CSV camera,target,u,v (px) for the seeding (see mdh seed)")
    s.add_argument("--frame", type=int, default=0, help="frame to seed (default 0)")
    s.add_argument("--chessboard-window", type=int, default=None, metavar="HALF_PX",
                   help="seed chessboard X-corners (see mdh seed)")
    s.add_argument("--no-seed", action="store_true", help="write and check the case only")
    s.add_argument("--force", action="store_true", help="replace an existing case.toml")
    s.set_defaults(func=cmd_init)
