"""``mdh batch run`` and ``mdh batch synth``: the command line of :mod:`mdh_core.batch`."""

from __future__ import annotations

from pathlib import Path

from mdh_core.batch import DEFAULT_TASK_CPUS, DEFAULT_TASK_MEMORY_MB, batch_run, batch_synth
from mdh_core.errors import MdhError, MdhInputError

__all__ = ["add_batch_parser", "cmd_batch_run", "cmd_batch_synth"]


def _add_ray_options(s):
    s.add_argument("--out", required=True, help="output folder")
    s.add_argument("--address", default=None, metavar="ADDR",
                   help="Ray cluster: ray://HOST:PORT (Ray Client) or HOST:PORT (GCS); default $RAY_ADDRESS, "
                        "else an in-process local Ray; a cluster's auth token: $RAY_AUTH_TOKEN, the file "
                        "$RAY_AUTH_TOKEN_PATH or ~/.ray/auth_token (docs/batch.md)")
    s.add_argument("--num-cpus", type=int, default=None, metavar="N",
                   help="CPUs of the local Ray instance (default all); ignored with a cluster")
    s.add_argument("--task-cpus", type=float, default=DEFAULT_TASK_CPUS, metavar="N",
                   help=f"CPUs declared per task (default {DEFAULT_TASK_CPUS})")
    s.add_argument("--task-memory-mb", type=float, default=DEFAULT_TASK_MEMORY_MB, metavar="MB",
                   help=f"memory declared per task (default {DEFAULT_TASK_MEMORY_MB} MB)")
    s.add_argument("--retry-failed", action="store_true",
                   help="also redo tasks that failed on bad input although their inputs did not change")
    s.add_argument("--no-progress", action="store_true", help="no progress bar")


def _print_log(m):
    print(m, flush=True)


def cmd_batch_run(args):
    from mdh_core.crashlab.cfc import parse_cfc

    if args.task_cpus <= 0 or args.task_memory_mb <= 0:
        raise MdhInputError("--task-cpus and --task-memory-mb must be positive")
    res = batch_run(args.cases, args.out, address=args.address, from_tracks=args.from_tracks,
                    tracks_name=args.tracks_name, cfc=parse_cfc(args.cfc), smooth=args.smooth,
                    pictures=not args.no_pictures, num_cpus=args.num_cpus, task_cpus=args.task_cpus,
                    task_memory_mb=args.task_memory_mb, retry_failed=args.retry_failed,
                    progress=not args.no_progress, log=_print_log, camera_model=args.camera_model)
    if res["failed"]:
        first = res["failed"][0]
        raise MdhError(f"{len(res['failed'])} of {len(res['results'])} case(s) failed (first: {first}: "
                       f"{res['results'][first]['error']}); see {Path(args.out) / 'summary.csv'}")
    return 0


def cmd_batch_synth(args):
    if args.task_cpus <= 0 or args.task_memory_mb <= 0:
        raise MdhInputError("--task-cpus and --task-memory-mb must be positive")
    res = batch_synth(args.sweep, args.out, address=args.address, num_cpus=args.num_cpus,
                      task_cpus=args.task_cpus, task_memory_mb=args.task_memory_mb,
                      retry_failed=args.retry_failed, progress=not args.no_progress, log=_print_log)
    if res["failed"]:
        first = next(r for r in res["rows"] if r["status"] == "failed")
        raise MdhError(f"{len(res['failed'])} of {len(res['rows'])} sweep point(s) failed (first: "
                       f"{first['point']}: {first['error']}); see {Path(args.out) / 'sweep.csv'}")
    return 0


def add_batch_parser(subparsers):
    """Add ``mdh batch run`` and ``mdh batch synth`` to the ``mdh`` sub-command parsers."""
    b = subparsers.add_parser("batch", help="many cases or a synthetic sweep in parallel on Ray -> summary.csv / sweep.csv")
    bsub = b.add_subparsers(dest="batch_verb", metavar="BATCH_VERB", required=True)

    s = bsub.add_parser("run", help="analyse many cases in parallel -> DIR/<case>/ and DIR/summary.csv")
    s.add_argument("cases", nargs="+", metavar="CASE", help="case TOML files (or folders holding case.toml)")
    _add_ray_options(s)
    s.add_argument("--from-tracks", action="store_true",
                   help="solve + distance on each case's existing tracks (no tracking, no pictures)")
    s.add_argument("--tracks-name", default="tracks.csv", metavar="NAME",
                   help="with --from-tracks: the tracks file beside each case file (default tracks.csv)")
    s.add_argument("--smooth", action="store_true", help="RTS-smooth the poses (see mdh solve --smooth)")
    s.add_argument("--cfc", default=None, metavar="CLASS", help="also write CFC-filtered outputs (see mdh run)")
    from mdh_core.io.case import CAMERA_MODELS
    s.add_argument("--camera-model", choices=CAMERA_MODELS, default=None,
                   help="dynamic cameras per_frame or smooth for every case (see mdh run --camera-model); "
                        "default: each case's [solve] camera_model")
    s.add_argument("--no-pictures", action="store_true", help="skip animation.gif and overlay.mp4")
    s.set_defaults(func=cmd_batch_run)

    s = bsub.add_parser("synth", help="render, run and validate a parameter sweep -> DIR/sweep.csv")
    s.add_argument("sweep", metavar="SWEEP.toml", help="sweep file (docs/batch.md)")
    _add_ray_options(s)
    s.set_defaults(func=cmd_batch_synth)
    return b
