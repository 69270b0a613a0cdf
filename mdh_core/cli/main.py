"""The ``mdh`` command line (the verbs of docs/contract.md, plus extensions).

Every verb exits 0 on success, 2 with a one-line ``mdh: error: ...`` on bad input, and 1 with a
one-line ``mdh: internal error: ...`` on a bug (``--debug`` shows the traceback).
"""

import argparse
import contextlib
import errno
import os
import sys
import time
import warnings
from pathlib import Path

from mdh_core import __version__
from mdh_core.cli.argtypes import positive_int
from mdh_core.cli.progress import counter_progress, frame_progress
from mdh_core.errors import MdhError

EXIT_OK, EXIT_BUG, EXIT_INPUT = 0, 1, 2


def _warn_one_line(message, category, filename, lineno, file=None, line=None):
    print(f"mdh: warning: {message}", file=sys.stderr)


# ----------------------------------------------------------------------------- verbs
def cmd_solve(args):
    import numpy as np

    from mdh_core.crashlab.cfc import parse_cfc
    from mdh_core.pipeline.commands import solve_command

    cfc = parse_cfc(args.cfc)
    t0 = time.perf_counter()
    res, names = solve_command(args.case, args.tracks, args.out, cfc=cfc, method=args.method,
                               estimator=args.estimator, static_frames=args.static_frames,
                               smooth=args.smooth, progress=frame_progress(), camera_model=args.camera_model)
    out = Path(args.out)
    dt = time.perf_counter() - t0
    print(f"solved {len(res.bodies)} bodies and {len(res.cameras)} cameras in {dt:.2f} s "
          f"({res.n_outliers} outlier observations rejected)")
    print(f"{'body':<14}{'frames':>8}{'rms px':>9}{'sigma mm':>10}{'sigma deg':>11}")
    for b in res.bodies:
        if len(b):
            print(f"{b.name:<14}{len(b):>8}{np.nanmedian(b.extra['rms_px']):>9.3f}"
                  f"{np.nanmedian(b.extra['sigma_mm']):>10.3f}{np.nanmedian(b.extra['sigma_deg']):>11.4f}")
        else:
            print(f"{b.name:<14}{0:>8}  (no frame solved)")
    from mdh_core.pipeline.summary import bodies_summary, format_integrity
    for line in format_integrity(bodies_summary(res)):
        print(line)
    if res.corrections is not None:
        from mdh_core.io.corrections import format_corrections
        print(format_corrections(res.corrections))
    print(f"wrote {out / 'poses.csv'} and {out / 'cameras.csv'}")
    if cfc is not None:
        print(f"wrote {out / names[-1]} (CFC {cfc:g} filtered; poses.csv stays unfiltered)")
    return EXIT_OK


def cmd_distance(args):
    from mdh_core.crashlab.cfc import parse_cfc
    from mdh_core.show.plotproc import PlotProcess

    cfc = parse_cfc(args.cfc)
    # the graph process starts before the heavy imports (trimesh, scipy, coal), so that
    # matplotlib's import runs on the other core in the meantime
    with PlotProcess() as plotter:
        from mdh_core.pipeline.commands import distance_command

        rows = distance_command(args.case, args.poses, args.out, mode=args.mode, cfc=cfc, plotter=plotter,
                                progress=counter_progress("distances"))
    import numpy as np

    from mdh_core.distance.minima import series_minimum
    from mdh_core.io.tables import status_of
    status = status_of(rows)
    for body in dict.fromkeys(rows.body):
        for obj in dict.fromkeys(rows.object):
            m = np.flatnonzero((rows.body == body) & (rows.object == obj))
            k, k_filled = series_minimum(rows.distance_mm[m], status[m])
            if k is None:
                print(f"{body} - {obj}: no measured frame (all rejected)")
                continue
            i = m[k]
            note = ", a filled frame: not measured" if status[i] == "filled" else ""
            print(f"{body} - {obj}: minimum {rows.distance_mm[i]:.2f} mm at {rows.time_ms[i]:.1f} ms "
                  f"(frame {rows.frame[i]}{note})")
            if k_filled is not None:
                j = m[k_filled]
                print(f"{body} - {obj}: a filled (not measured) frame is lower: {rows.distance_mm[j]:.2f} mm "
                      f"at {rows.time_ms[j]:.1f} ms (frame {rows.frame[j]})")
    print(f"wrote {Path(args.out) / 'distances.csv'} and {Path(args.out) / 'min_distance.png'}")
    return EXIT_OK


def cmd_track(args):
    from mdh_core.io.case import load_case
    from mdh_core.io.tables import write_tracks
    from mdh_core.pipeline.checks import check_out_path, output_folder
    from mdh_core.pipeline.summary import format_tracking
    from mdh_core.track.stage import seed_case, track_seeded_case, write_tracking_report

    t_start = time.perf_counter()
    check_out_path(args.out)
    case = load_case(args.case, need_videos=True)
    from mdh_core.track.workers import prestarted_workers

    with output_folder(args.out) as folder, prestarted_workers(case) as pool:   # they start during the seeding
        seeded = seed_case(case, algorithm=args.algorithm)
        t_track = time.perf_counter()
        lost_ranges = []
        shutter_used = []
        tracks = track_seeded_case(seeded, progress=frame_progress(), report=lost_ranges, shutter_report=shutter_used,
                                   pool=pool)
        dt = time.perf_counter() - t_track
        out = folder / "tracks.csv"
        write_tracks(out, tracks)
        write_tracking_report(folder / "tracking_report.json", lost_ranges, shutter_used,
                              algorithm=seeded.algorithm)
    print(format_tracking(seeded, len(tracks), dt, time.perf_counter() - t_start))
    print(f"wrote {out}")
    return EXIT_OK


def cmd_validate(args):
    from mdh_core.pipeline.validate import validate_command

    print(validate_command(args.case_dir, args.results))
    print(f"wrote {Path(args.results) / 'validation.json'}")
    return EXIT_OK


def cmd_run(args):
    from mdh_core.crashlab.cfc import parse_cfc
    from mdh_core.pipeline.run import run_case
    from mdh_core.pipeline.summary import format_summary

    summary = run_case(args.case, args.out, cfc=parse_cfc(args.cfc), smooth=args.smooth, camera_model=args.camera_model,
                       progress=frame_progress(), log=lambda m: print(m, flush=True), isomme_test=args.isomme,
                       heatmap=not args.no_heatmap)
    print(format_summary(summary, args.out))
    return EXIT_OK


def _shipped_scenarios():
    """Names of the scenarios shipped in synthetic/scenarios/ (for --help), read from the folder."""
    import importlib.util

    spec = importlib.util.find_spec("synthetic")        # located, not imported (no numpy for --help)
    roots = list(spec.submodule_search_locations or []) if spec is not None else []
    names = sorted({p.stem for r in roots for p in (Path(r) / "scenarios").glob("*.toml")})
    return ", ".join(names) if names else "(none: the synthetic package is not installed)"


def cmd_synth(args):
    try:
        from synthetic import synth_command
    except ImportError as exc:
        raise MdhError(f"the synthetic-footage package is not installed ({exc})")
    case = synth_command(args.scenario, args.out, progress=frame_progress(), render=not args.no_render,
                         frames=None if args.frames is None else range(args.frames), video_format=args.format)
    print(f"wrote the case {case} (truth in {Path(case).parent / 'truth'})")
    return EXIT_OK


def cmd_heatmap(args):
    from mdh_core.pipeline.heatmap import heatmap_command

    path = heatmap_command(args.results, case_path=args.case, body=args.body)
    print(f"wrote {path}")
    return EXIT_OK


def cmd_blender(args):
    from synthetic.overlay import blender_addon_command

    if args.preset is not None:  # the presentation movie: mdh blender RESULTS --preset review --out review.mp4
        from synthetic.overlay import review_command

        results, case = (args.results, args.case) if args.results else (args.case, None)
        res = review_command(results, args.out, preset=args.preset, case=case, camera=args.camera,
                             engine=args.engine, samples=args.samples if args.samples is not None else 16,
                             size_wh=tuple(args.size), frames=tuple(args.frames) if args.frames else None)
        print(f"wrote {res['out']} ({res['n_frames']} frames, {res['render_seconds_per_frame']:.2f} s a frame with "
              f"{args.engine}, {res['seconds_per_frame']:.2f} s with the scene's build; minimum {res['mdh_min_distance_mm']:.2f} mm at frame {res['mdh_min_frame']})")
        return EXIT_OK
    if not args.results:
        from mdh_core.errors import MdhInputError
        raise MdhInputError("mdh blender CASE needs --results DIR (or --preset for a results folder)")
    res = blender_addon_command(args.case, args.results, args.out, camera=args.camera,
                                frames=tuple(args.frames) if args.frames else None,
                                engine=args.engine, samples=args.samples if args.samples is not None else 8,
                                opacity=args.opacity, marks=not args.no_marks)
    print(f"wrote {res['out']} (camera {res['camera']}; {res['marks']} target marks; "
          f"minimum {res['mdh_min_distance_mm']:.2f} mm at frame {res['mdh_min_frame']})")
    return EXIT_OK


def _verb_of(argv):
    """The verb a command line names (first non-option word), or None."""
    for a in argv:
        if not a.startswith("-"):
            return a
    return None


def _camera_model_argument(s):
    from mdh_core.io.case import CAMERA_MODELS

    s.add_argument("--camera-model", choices=CAMERA_MODELS, default=None,
                   help="dynamic cameras: free in every frame (per_frame), or on a trajectory "
                        "over all frames with a motion model fitted to the data, the bodies re-solved "
                        "per frame on it (smooth; the bodies' own motion is not smoothed); default: "
                        "the case's [solve] camera_model, itself per_frame by default")




class _Parser(argparse.ArgumentParser):
    """argparse with mdh's one-line errors: ``mdh: error: <verb> <option>: <problem>``, exit 2
    (argparse prints its usage block; ``mdh VERB --help`` still shows it)."""

    def error(self, message):
        prog = self.prog[len("mdh"):].strip() if self.prog.startswith("mdh") else self.prog
        msg = " ".join(str(message).split())
        sys.stderr.write(f"mdh: error: {prog + ': ' if prog else ''}{msg} (see mdh {prog + ' ' if prog else ''}--help)\n")
        sys.exit(EXIT_INPUT)


def build_parser(verb=None):
    """The argument parser. ``verb``: the verb being run; verbs whose parsers import heavy modules
    (``calibrate``: OpenCV calibration and SciPy's optimisers) are only built in full when run,
    so that every other command starts fast; ``--help`` still lists them."""
    p = _Parser(
        prog="mdh",
        description="Minimum Distance of the Head: photogrammetry for crash and sled tests. "
                    "Units: mm, ms, px; frames, file formats and verbs: docs/contract.md (the "
                    "interface promise); every case key: docs/case-reference.md.")
    p.add_argument("--version", action="version", version=f"mdh {__version__}")
    p.add_argument("--debug", action="store_true", help="show tracebacks of internal errors")
    sub = p.add_subparsers(dest="verb", metavar="VERB", parser_class=_Parser)

    s = sub.add_parser("track", help="track the targets of a case's videos -> tracks.csv")
    s.add_argument("case", help="case TOML")
    s.add_argument("--out", required=True, help="output folder")
    s.add_argument("--algorithm", default=None, help="override the case's tracking algorithm")
    s.set_defaults(func=cmd_track)

    s = sub.add_parser("solve", help="camera orientations and body poses per frame -> poses.csv, cameras.csv")
    s.add_argument("case", help="case TOML")
    s.add_argument("--tracks", required=True, help="2-D tracks CSV (frame,camera,target,u,v)")
    s.add_argument("--out", required=True, help="output folder")
    s.add_argument("--method", choices=("auto", "3d", "6dof"), default=None,
                   help="override every body's method: 3d (two or more cameras) or 6dof (one camera)")
    s.add_argument("--estimator", choices=("joint", "two_step"), default="joint",
                   help="joint reprojection minimisation (default) or triangulation + rigid fit")
    s.add_argument("--static-frames", type=positive_int, default=None, metavar="N",
                   help="static cameras without T_car_from_cam: orient from the first N frames (default all)")
    s.add_argument("--cfc", default=None, metavar="CLASS",
                   help="also write CFC-filtered poses (poses_cfcCLASS.csv): 60, 180, 600, 1000 or a custom class in Hz")
    s.add_argument("--smooth", action="store_true",
                   help="RTS-smooth each body's poses with a white-jerk motion model weighted by the "
                        "per-frame covariances (default: every frame solved on its own)")
    _camera_model_argument(s)
    s.set_defaults(func=cmd_solve)

    s = sub.add_parser("distance", help="minimum distance body mesh to every object mesh -> distances.csv, min_distance.png")
    s.add_argument("case", help="case TOML")
    s.add_argument("--poses", required=True, help="poses CSV")
    s.add_argument("--out", required=True, help="output folder")
    s.add_argument("--mode", choices=("exact", "vertices"), default="exact",
                   help="exact triangle-triangle distance (default) or the paper's vertex method")
    s.add_argument("--cfc", default=None, metavar="CLASS",
                   help="also write CFC-filtered distances (distances_cfcCLASS.csv, min_distance_cfcCLASS.png)")
    s.set_defaults(func=cmd_distance)

    s = sub.add_parser("run", help="the whole case: track, solve, distance, pictures -> all outputs + summary.json")
    s.add_argument("case", help="case TOML")
    s.add_argument("--out", required=True, help="output folder")
    s.add_argument("--smooth", action="store_true", help="RTS-smooth the poses (see mdh solve --smooth)")
    _camera_model_argument(s)
    s.add_argument("--cfc", default=None, metavar="CLASS",
                   help="also write CFC-filtered poses (poses_cfcCLASS.csv): 60, 180, 600, 1000 or a custom class in Hz")
    s.add_argument("--isomme", default=None, metavar="TESTNO",
                   help="also export head kinematics and distances as an ISO-MME test folder DIR/isomme/TESTNO")
    s.add_argument("--no-heatmap", action="store_true",
                   help="skip the head's per-vertex distances (<body>_vertex_distance.npz, docs/outputs.md)")
    s.set_defaults(func=cmd_run)

    s = sub.add_parser("heatmap", help="per-vertex head distances of a results folder -> <body>_vertex_distance.npz")
    s.add_argument("results", help="results folder (poses.csv; summary.json names the case)")
    s.add_argument("--case", default=None, help="case TOML (default: the one summary.json names)")
    s.add_argument("--body", default=None, help="body (default: the first with a mesh and poses)")
    s.set_defaults(func=cmd_heatmap)

    s = sub.add_parser("synth", help="render a synthetic case with exact ground truth (headless Blender)")
    s.add_argument("scenario", help=f"scenario TOML, or a shipped name: {_shipped_scenarios()}")
    s.add_argument("--out", required=True, help="case folder to write")
    s.add_argument("--no-render", action="store_true", help="write the case and truth without videos (no Blender needed)")
    s.add_argument("--frames", type=positive_int, default=None, help="render only the first N frames")
    s.add_argument("--format", default=None, choices=("png", "tiff", "cine", "mraw"),
                   help="write every camera in this format: frame folders (png, tiff) or a Phantom .cine / "
                        "Photron .mraw + .cihx per camera (default: the scenario's render.format)")
    s.set_defaults(func=cmd_synth)

    s = sub.add_parser("validate", help="compare results with a synthetic case's truth/ -> validation.json")
    s.add_argument("case_dir", help="a case folder with case.toml and truth/")
    s.add_argument("--results", required=True, help="results folder (tracks/poses/cameras/distances CSV)")
    s.set_defaults(func=cmd_validate)
    s = sub.add_parser("blender", help="headless Blender through the add-on: overlay.mp4, or with --preset the "
                                       "presentation movie (review.mp4)")
    s.add_argument("case", help="case TOML (overlay); with --preset: the results folder (or the case with --results)")
    s.add_argument("--results", default=None, help="results folder (poses.csv, cameras.csv, distances.csv)")
    s.add_argument("--out", required=True, help="output MP4 (or a folder for PNG frames)")
    s.add_argument("--preset", choices=("review", "camera", "hold", "orbit"), default=None,
                   help="presentation movie: heat-mapped head, graph, camera moves (docs/blender.md)")
    s.add_argument("--size", type=int, nargs=2, metavar=("W", "H"), default=(1280, 720), help="--preset movie size (px)")
    s.add_argument("--camera", default=None, help="camera id (default: the first)")
    s.add_argument("--frames", type=int, nargs=2, metavar=("FIRST", "LAST"), default=None,
                   help="case frames (overlay) or output frames (--preset) to render")
    s.add_argument("--engine", choices=("CYCLES", "EEVEE", "WORKBENCH"), default="CYCLES")
    s.add_argument("--samples", type=int, default=None, help="render samples (default 8; --preset: 16)")
    s.add_argument("--opacity", type=float, default=0.8)
    s.add_argument("--no-marks", action="store_true",
                   help="do not mark the tracked targets (default: as overlay.mp4, from tracks.csv)")
    s.set_defaults(func=cmd_blender)

    from mdh_core.cli.compare import add_compare_parser
    add_compare_parser(sub)
    from mdh_core.cli.report import add_report_parser
    add_report_parser(sub)
    from mdh_core.cli.video import add_video_parsers
    add_video_parsers(sub)
    if verb == "calibrate":
        from mdh_core.cli.calibrate import add_calibrate_parser
        add_calibrate_parser(sub)
    else:
        sub.add_parser("calibrate", help="camera calibration: panel (chessboard, circles, ChArUco), stereo, wand")
    from mdh_core.cli.batch import add_batch_parser
    add_batch_parser(sub)
    from mdh_core.cli.seed import add_seed_parser
    add_seed_parser(sub)
    from mdh_core.cli.init import add_init_parser
    add_init_parser(sub)
    from mdh_core.cli.demo import add_demo_parser
    add_demo_parser(sub)
    return p


def main(argv=None):
    argv = sys.argv[1:] if argv is None else list(argv)
    quiet_c_libraries()
    parser = build_parser(_verb_of(argv))
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse: --help, --version (0) or a one-line error (2)
        return exc.code if isinstance(exc.code, int) else EXIT_INPUT
    if not getattr(args, "verb", None):
        parser.print_help()
        return EXIT_INPUT
    warnings.showwarning = _warn_one_line
    own = _own_stderr()
    try:
        return _run_verb(args)
    finally:
        if own is not None:
            own[1].flush()
            sys.stderr = own[0]
            own[1].close()


def _own_stderr():
    """Point ``sys.stderr`` at a duplicate of file descriptor 2 (returns ``(old, new)``, or None).

    :func:`mdh_core.io.video.quiet_stderr` sends fd 2 to /dev/null around C-library calls that
    print on their own; mdh's own lines (errors, warnings, progress bars) go through ``sys.stderr``
    and so keep reaching the terminal meanwhile. Only when ``sys.stderr`` is fd 2 itself.
    """
    import io

    try:
        if sys.stderr is None or sys.stderr.fileno() != 2:
            return None
        sys.stderr.flush()
        fd = os.dup(2)
    except (AttributeError, OSError, ValueError, io.UnsupportedOperation):
        return None
    old = sys.stderr
    new = io.TextIOWrapper(io.FileIO(fd, "w", closefd=True), encoding=getattr(old, "encoding", None) or "utf-8",
                           errors="backslashreplace", line_buffering=True, write_through=True)
    sys.stderr = new
    return old, new


def _run_verb(args):
    """Run the verb; map exceptions to one line and an exit code."""
    try:
        return args.func(args)
    except MdhError as exc:
        print(f"mdh: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except BrokenPipeError:
        # the reader of stdout went away (``mdh info X | head``): not an error, as for any Unix tool;
        # stdout is pointed at devnull so that the interpreter's final flush does not fail again
        with contextlib.suppress(OSError, ValueError):
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_OK
    except OSError as exc:
        if exc.errno not in _ENVIRONMENT_ERRNOS:
            if args.debug:
                raise
            return _internal_error(exc)
        where = f"{exc.filename}: " if exc.filename else ""
        reason = "no space left on the device (disk full)" if exc.errno == errno.ENOSPC else exc.strerror
        print(f"mdh: error: {where}{reason}", file=sys.stderr)
        return EXIT_INPUT
    except KeyboardInterrupt:
        print("mdh: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # noqa: BLE001 - the CLI's last line of defence
        if args.debug:
            raise
        return _internal_error(exc)


#: ``OSError`` numbers that are the machine's state, not a bug: a full disk or quota, a read-only
#: file system, no permission, a file where a folder belongs (and the reverse).
_ENVIRONMENT_ERRNOS = (errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM, errno.ENOTDIR,
                       errno.EISDIR, errno.EEXIST, errno.ENAMETOOLONG)


def _internal_error(exc):
    msg = " ".join(str(exc).split())
    print(f"mdh: internal error: {type(exc).__name__}: {msg} (run with --debug for the traceback)",
          file=sys.stderr)
    return EXIT_BUG


def quiet_c_libraries():
    """Keep OpenCV's and FFmpeg's own log lines off stderr: mdh's one error line is the promise
    (a C library that still prints is silenced around the call, :func:`mdh_core.io.video.quiet_stderr`)."""
    os.environ.setdefault("OPENCV_LOG_LEVEL", "OFF")
    os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")
    os.environ.setdefault("OPENCV_VIDEOIO_DEBUG", "0")
    if "cv2" in sys.modules:
        with contextlib.suppress(Exception):
            sys.modules["cv2"].setLogLevel(0)


#: Verbs that end with ``os._exit`` in :func:`console_main` (see there).
_FAST_EXIT_VERBS = ("distance",)


def console_main():
    """Entry point of the ``mdh`` command.

    ``mdh distance`` leaves through ``os._exit`` once its output is flushed: freeing half a
    gigabyte of BVHs at interpreter shutdown costs about 0.1 s, and there is nothing left to
    clean up (its processes are joined, its temporary folders removed, its files renamed into
    place). Every other verb exits normally.
    """
    argv = sys.argv[1:]
    rc = main(argv)
    if _verb_of(argv) in _FAST_EXIT_VERBS:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(rc)
    sys.exit(rc)


if __name__ == "__main__":
    console_main()
