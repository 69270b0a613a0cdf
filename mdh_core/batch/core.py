"""``mdh batch``: many cases, or a synthetic parameter sweep, in parallel on Ray.

``mdh batch run CASES... --out DIR``
    One Ray task per case; each writes ``DIR/<case name>/`` exactly as ``mdh run`` does (or, with
    ``--from-tracks``, solve + distance on the case's own ``tracks.csv``), and the driver writes
    ``DIR/summary.csv`` (one row per case and object) and appends to ``DIR/batch.log``.
``mdh batch synth SWEEP.toml --out DIR``
    Expands a sweep (a base scenario plus lists of values), renders each distinct scenario as a
    task, then analyses and validates every point as a task that depends on its render, and
    writes ``DIR/sweep.csv`` (one row per point with its errors). Format: ``docs/batch.md``.

Ray runs in-process on this machine by default (``ray.init(address="local")``); ``--address``
or ``RAY_ADDRESS`` (``ray://HOST:PORT`` for Ray Client, or ``HOST:PORT`` of the GCS) sends the
same tasks to a running cluster, whose nodes must have mdh installed and see the case and
output paths at the same place (shared file system). Task payloads are small dicts of paths and
options; results are small dicts.

Resume: each finished task writes ``.mdh_batch.json`` into its output folder *last*, holding a
key (sha256 over the content of every input file, the mdh version and the options) and the
size of every output. A re-run skips a task whose key matches and whose outputs all exist with
those sizes; an interrupted run (no stamp) is redone. A case that failed on bad input
(:class:`~mdh_core.errors.MdhError`) with unchanged inputs is not retried (it would fail the
same way) unless ``--retry-failed``; internal errors and lost workers are always retried.
Input hashing reuses a file's recorded sha256 when its size and modification time (ns) are
unchanged, as ``git`` and ``make`` do, so a resume does not re-read gigabytes of video.

Failures are isolated: a task catches every exception of its case and returns a one-line error
(the traceback of internal errors goes to ``DIR/<case>/batch_case.log``); a crashed worker
becomes a failed row; the rest of the batch completes.
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import itertools
import json
import logging
import math
import os
import re
import sys
import time
import tomllib
import traceback
from pathlib import Path

from mdh_core import __version__
from mdh_core.errors import MdhError, MdhInputError

__all__ = [
    "batch_run",
    "batch_synth",
    "load_sweep",
    "input_files",
    "inputs_digest",
    "run_case_job",
    "render_job",
    "analyse_point_job",
    "solve_from_tracks",
    "summary_rows",
    "sweep_metrics",
    "add_batch_parser",
    "SUMMARY_COLUMNS",
    "SWEEP_METRIC_COLUMNS",
    "STAMP_NAME",
]

# --- named constants, with their units ---------------------------------
#: The resume stamp in every task's output folder (written last).
STAMP_NAME = ".mdh_batch.json"
#: The driver's log in ``DIR`` (appended) and each task's captured stdout/stderr.
BATCH_LOG_NAME = "batch.log"
CASE_LOG_NAME = "batch_case.log"
#: Resources declared per task (logical CPUs, memory MB); a node runs only as many tasks at once
#: as these fit into its CPUs and memory.
DEFAULT_TASK_CPUS = 1
DEFAULT_TASK_MEMORY_MB = 2048
#: How often the driver wakes up to refresh the progress bar while no task finishes (s).
PROGRESS_POLL_S = 0.5
#: Read size for content hashing (bytes).
HASH_CHUNK_BYTES = 1 << 20
#: Niceness of the workers of a local (in-process) Ray; Ray's default is 15, which starves a
#: batch on a machine where anything else runs.
LOCAL_WORKER_NICENESS = 0
#: Ray retries a task whose worker process died (not application errors: those are caught).
TASK_MAX_RETRIES = 1
#: Longest point/scenario folder name built from the swept values before a hash is used.
MAX_NAME_CHARS = 80
#: Sweep keys that are options of the analysis, not of the scenario renderer.
ANALYSIS_KEYS = ("algorithm", "smooth")
RENDERERS = ("numpy", "blender")

SUMMARY_COLUMNS = (
    "case", "status", "body", "object", "min_distance_mm", "min_time_ms", "min_frame", "sigma_mm",
    "frames_solved", "median_rms_px", "mean_quality", "lost_target_frames", "reused", "seconds",
    "error",
)
SWEEP_METRIC_COLUMNS = (
    "min_distance_mm", "min_distance_error_mm", "min_time_error_ms", "pose_surface_p95_mm",
    "pose_origin_rms_mm", "pose_rotation_rms_deg", "frames_solved", "frames_truth",
    "tracking_rms_px", "tracking_coverage",
)


# ----------------------------------------------------------------------------- small helpers
def _one_line(exc):
    """The one-line error of a task: MdhError messages as they are, others marked internal."""
    if isinstance(exc, MdhError):
        return str(exc)
    return f"internal error: {type(exc).__name__}: {' '.join(str(exc).split())}"


def _sha256_json(obj):
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()


def _fmt(v):
    """CSV cell: floats with 10 significant digits, None/NaN empty, booleans as 0/1."""
    if v is None:
        return ""
    if isinstance(v, bool):
        return str(int(v))
    if isinstance(v, float):
        return "" if not math.isfinite(v) else f"{v:.10g}"
    if isinstance(v, (list, tuple)):
        return "x".join(_fmt(x) for x in v)
    return str(v)


def _safe_name(text):
    return re.sub(r"[^A-Za-z0-9._=+-]+", "_", text).strip("_") or "_"


def _write_csv(path, columns, rows):
    from mdh_core.io.tables import atomic_write

    with atomic_write(path) as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(columns)
        for r in rows:
            w.writerow([_fmt(r.get(c)) for c in columns])


# ----------------------------------------------------------------------------- content hashing
def _referenced_paths(value, base):
    """Every string in a parsed TOML tree that names an existing file or folder beside ``base``."""
    if isinstance(value, dict):
        for v in value.values():
            yield from _referenced_paths(v, base)
    elif isinstance(value, list):
        for v in value:
            yield from _referenced_paths(v, base)
    elif isinstance(value, str) and value and "\n" not in value and len(value) < 4096:
        p = (base / value)
        with contextlib.suppress(OSError):
            if p.exists():
                yield p.resolve()


def input_files(case_path, extra=()):
    """The case file and every file it references (folders: every file inside, recursively).

    Any string of the case TOML that names an existing path relative to the case file counts,
    so inputs added by later versions of the format are hashed too.

    Parameters
    ----------
    case_path : path-like
    extra : iterable of path-like
        More inputs (e.g. the tracks of ``--from-tracks``).

    Returns
    -------
    list of Path
        Sorted, absolute, unique.

    Raises
    ------
    MdhInputError
        The case file is missing or not valid TOML.
    """
    case_path = Path(case_path).resolve()
    if not case_path.is_file():
        raise MdhInputError(f"{case_path}: case file not found")
    try:
        raw = tomllib.loads(case_path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise MdhInputError(f"{case_path}: invalid TOML ({' '.join(str(exc).split())})")
    found = {case_path}
    for p in itertools.chain(_referenced_paths(raw, case_path.parent), (Path(e).resolve() for e in extra)):
        if p.is_dir():
            found.update(q.resolve() for q in p.rglob("*") if q.is_file())
        elif p.is_file():
            found.add(p)
    return sorted(found)


def _file_sha256(path):
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(HASH_CHUNK_BYTES):
            h.update(chunk)
    return h.hexdigest()


def inputs_digest(files, cache=None):
    """sha256 over the names and contents of ``files``.

    Parameters
    ----------
    files : list of Path
    cache : dict, optional
        ``str(path) -> [size, mtime_ns, sha256]`` from a previous stamp: a file whose size and
        modification time are unchanged is not read again.

    Returns
    -------
    digest : str
    records : dict
        The cache for the next run (same form).
    """
    cache = cache or {}
    h = hashlib.sha256()
    records = {}
    for p in files:
        st = p.stat()
        old = cache.get(str(p))
        if old and old[0] == st.st_size and old[1] == st.st_mtime_ns:
            sha = old[2]
        else:
            sha = _file_sha256(p)
        records[str(p)] = [st.st_size, st.st_mtime_ns, sha]
        h.update(f"{p}\0{sha}\n".encode())
    return h.hexdigest(), records


# ----------------------------------------------------------------------------- stamps
def read_stamp(out_dir):
    """The stamp of a task's output folder, or None (missing or unreadable)."""
    try:
        return json.loads((Path(out_dir) / STAMP_NAME).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def _outputs_complete(out_dir, stamp):
    out = Path(out_dir)
    for name, size in stamp.get("outputs", {}).items():
        p = out / name
        if not p.is_file() or p.stat().st_size != size:
            return False
    return True


def _is_current(out_dir, key, retry_failed):
    """The stamp if the task need not run again, else None."""
    st = read_stamp(out_dir)
    if st is None or st.get("key") != key:
        return None
    if st.get("status") == "ok" and _outputs_complete(out_dir, st):
        return st
    if st.get("status") == "failed" and st.get("error_kind") == "input" and not retry_failed:
        return st
    return None


def _write_stamp(out_dir, stamp):
    """List the folder's outputs (sizes) into ``stamp`` and write it atomically, last."""
    from mdh_core.io.tables import atomic_write

    out = Path(out_dir)
    outputs = {}
    for p in sorted(out.rglob("*")):
        rel = p.relative_to(out).as_posix()
        if p.is_file() and rel not in (STAMP_NAME, CASE_LOG_NAME) and not p.name.endswith(".tmp"):
            outputs[rel] = p.stat().st_size
    stamp = dict(stamp, outputs=outputs if stamp.get("status") == "ok" else {}, mdh_version=__version__)
    with atomic_write(out / STAMP_NAME) as f:
        json.dump(stamp, f, indent=1)


def _node_id():
    try:
        import ray
        return ray.get_runtime_context().get_node_id()
    except Exception:  # noqa: BLE001 - outside Ray (direct calls in tests)
        return None


@contextlib.contextmanager
def _captured(log_path):
    """Send the task's prints and warnings into its own log file."""
    with open(log_path, "w", encoding="utf-8") as fh, contextlib.redirect_stdout(fh), \
            contextlib.redirect_stderr(fh):
        yield fh


def _limit_threads(n_cpus):
    """Keep OpenCV's thread pool, and the worker processes of the tracker and the distance
    engine (``MDH_MAX_WORKERS``), inside the task's declared CPUs."""
    from mdh_core.cpus import MAX_WORKERS_ENV

    os.environ[MAX_WORKERS_ENV] = str(max(1, int(n_cpus)))
    with contextlib.suppress(Exception):
        import cv2
        cv2.setNumThreads(max(1, int(n_cpus)))


# ----------------------------------------------------------------------------- one case
def solve_from_tracks(case_path, out_dir, tracks_path, cfc=None, smooth=False, log=print):
    """Solve + distance on existing 2-D tracks (``mdh batch run --from-tracks``).

    Writes ``tracks.csv`` (a copy of the input), ``poses.csv``, ``cameras.csv``,
    ``distances.csv``, ``min_distance.png`` (and the CFC-filtered files with ``cfc``) and
    ``summary.json`` in the form of ``mdh run``'s (``"stage": "solve"``; per camera
    ``lost_target_frames`` is null: without the video the frame count is unknown).

    Returns
    -------
    summary : dict
    """
    from mdh_core.pipeline.run import run_case

    return run_case(case_path, out_dir, cfc=cfc, smooth=smooth, log=log, tracks_path=tracks_path)


def _analyse(case_path, out, stage, cfc, smooth, pictures, tracks):
    if stage == "run":
        from mdh_core.pipeline.run import run_case
        return run_case(case_path, out, cfc=cfc, smooth=smooth, progress=None, pictures=pictures,
                        log=lambda m: print(m, flush=True))
    if stage == "solve":
        return solve_from_tracks(case_path, out, tracks, cfc=cfc, smooth=smooth,
                                 log=lambda m: print(m, flush=True))
    raise MdhInputError(f"unknown batch stage {stage!r}; use 'run' or 'solve'")


def run_case_job(job):
    """One case, inside a Ray worker (or called directly).

    Parameters
    ----------
    job : dict
        ``name``, ``case`` (path), ``out`` (folder), ``stage`` ("run" or "solve"), ``tracks``
        (path or None), ``cfc`` (Hz or None), ``smooth``, ``pictures``, ``key`` (resume key),
        ``inputs`` (hash records for the stamp), ``cpus``.

    Returns
    -------
    dict
        ``name``, ``status`` ("ok"/"failed"), ``error`` (one line or None), ``error_kind``,
        ``summary`` (the summary.json dict or None), ``seconds``, ``node_id``.
    """
    t0 = time.perf_counter()
    out = Path(job["out"])
    out.mkdir(parents=True, exist_ok=True)
    (out / STAMP_NAME).unlink(missing_ok=True)
    _limit_threads(job.get("cpus", 1))
    summary, error, kind = None, None, None
    with _captured(out / CASE_LOG_NAME):
        try:
            summary = _analyse(job["case"], out, job["stage"], job.get("cfc"), job.get("smooth", False),
                               job.get("pictures", True), job.get("tracks"))
        except Exception as exc:  # noqa: BLE001 - isolate the case; the batch goes on
            error, kind = _one_line(exc), "input" if isinstance(exc, MdhError) else "internal"
            print(f"mdh: error: {error}")
            if kind == "internal":
                traceback.print_exc()
    res = {"name": job["name"], "status": "failed" if error else "ok", "error": error, "error_kind": kind,
           "summary": summary, "seconds": time.perf_counter() - t0, "node_id": _node_id()}
    _write_stamp(out, {"key": job["key"], "status": res["status"], "error": error, "error_kind": kind,
                       "inputs": job.get("inputs", {}), "seconds": res["seconds"], "node_id": res["node_id"],
                       "case": str(job["case"])})
    return res


# ----------------------------------------------------------------------------- summary rows
def summary_rows(name, summary, reused=False, seconds=None):
    """``summary.csv`` rows of one case: one per object (or one row without objects).

    ``mean_quality`` is the row-weighted mean tracking quality over the cameras,
    ``lost_target_frames`` their sum (empty when unknown), ``median_rms_px`` and
    ``frames_solved`` the body's.
    """
    rows_q = [(c["rows"], c["mean_quality"]) for c in summary.get("cameras", {}).values()
              if c.get("mean_quality") is not None and c.get("rows")]
    n_q = sum(n for n, _ in rows_q)
    mean_q = sum(n * q for n, q in rows_q) / n_q if n_q else None
    lost = [c.get("lost_target_frames") for c in summary.get("cameras", {}).values()]
    lost = None if not lost or any(v is None for v in lost) else int(sum(lost))
    common = {"case": name, "status": "ok", "mean_quality": mean_q, "lost_target_frames": lost,
              "reused": reused, "seconds": seconds}
    objs = summary.get("objects", {})
    if not objs:
        body = next(iter(summary.get("bodies", {})), None)
        b = summary.get("bodies", {}).get(body, {})
        return [dict(common, body=body, frames_solved=b.get("frames_solved"), median_rms_px=b.get("median_rms_px"))]
    out = []
    for obj, v in objs.items():
        b = summary.get("bodies", {}).get(v["body"], {})
        out.append(dict(common, body=v["body"], object=obj, min_distance_mm=v["min_distance_mm"],
                        min_time_ms=v["time_ms"], min_frame=v["frame"], sigma_mm=v.get("sigma_mm"),
                        frames_solved=b.get("frames_solved"), median_rms_px=b.get("median_rms_px")))
    return out


def _failed_row(name, error, reused=False, seconds=None):
    return {"case": name, "status": "failed", "error": error, "reused": reused, "seconds": seconds}


# ----------------------------------------------------------------------------- Ray plumbing
def _import_ray():
    try:
        import ray
    except ImportError:
        raise MdhInputError("mdh batch needs Ray: pip install 'ray>=2.9,<3' (or pip install 'mdh[batch]')")
    return ray


@contextlib.contextmanager
def ray_session(address=None, num_cpus=None):
    """Connect to Ray for the duration of a batch.

    Parameters
    ----------
    address : str, optional
        ``ray://HOST:PORT`` (Ray Client) or ``HOST:PORT`` of a running cluster's GCS; default
        ``RAY_ADDRESS``, else a new in-process local instance with ``num_cpus`` CPUs (default
        the machine's). An already initialised Ray (e.g. by a caller) is used as it is.
    """
    ray = _import_ray()
    if ray.is_initialized():
        yield ray
        return
    address = address or os.environ.get("RAY_ADDRESS") or None
    quiet = dict(log_to_driver=False, logging_level=logging.ERROR)
    try:
        if address:
            ray.init(address=address, **quiet)
        else:
            # Ray starts workers at nice 15 by default; a local batch is the user's foreground work
            ray.init(address="local", num_cpus=num_cpus or os.cpu_count() or 1, include_dashboard=False,
                     configure_logging=True, _system_config={"worker_niceness": LOCAL_WORKER_NICENESS}, **quiet)
    except Exception as exc:  # noqa: BLE001 - connection problems are the user's to fix
        where = f"the Ray cluster at {address}" if address else "a local Ray instance"
        raise MdhInputError(f"cannot start or reach {where}: {' '.join(str(exc).split())[:300]}")
    try:
        yield ray
    finally:
        ray.shutdown()


def _check_resources(ray, cpus, memory_mb):
    """Refuse a request no alive node can ever satisfy (Ray would wait forever)."""
    nodes = [n for n in ray.nodes() if n.get("Alive")]
    ok = [n for n in nodes if n["Resources"].get("CPU", 0) >= cpus
          and n["Resources"].get("memory", 0) >= memory_mb * 2**20]
    if not ok:
        best = max(nodes, key=lambda n: n["Resources"].get("CPU", 0), default={"Resources": {}})
        raise MdhInputError(
            f"no Ray node has {cpus:g} CPUs and {memory_mb:g} MB memory for a task (largest: "
            f"{best['Resources'].get('CPU', 0):g} CPUs, {best['Resources'].get('memory', 0) / 2**20:.0f} MB); "
            f"lower --task-cpus / --task-memory-mb")


def _remote(ray, fn, cpus, memory_mb):
    return ray.remote(fn).options(num_cpus=cpus, memory=int(memory_mb * 2**20), max_retries=TASK_MAX_RETRIES)


def _wait_all(ray, pending, on_done, progress, total):
    """``ray.wait`` loop: call ``on_done(info, result_or_exception)`` as tasks finish."""
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=total, desc="batch", unit="task", disable=None, file=sys.stderr, leave=True)
    try:
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1, timeout=PROGRESS_POLL_S)
            for ref in done:
                info = pending.pop(ref)
                try:
                    result = ray.get(ref)
                except Exception as exc:  # noqa: BLE001 - a lost worker or node: that task failed
                    result = exc
                on_done(info, result)
                if bar is not None:
                    bar.update(1)
    except BaseException:
        for ref in pending:
            with contextlib.suppress(Exception):
                ray.cancel(ref, force=True)
        raise
    finally:
        if bar is not None:
            bar.close()


class _BatchLog:
    """Lines to ``DIR/batch.log`` (appended, timestamped) and to the caller's ``log``."""

    def __init__(self, out_dir, log):
        self.path = Path(out_dir) / BATCH_LOG_NAME
        self.log = log

    def __call__(self, msg):
        with open(self.path, "a", encoding="utf-8") as f:
            f.write(f"{time.strftime('%Y-%m-%d %H:%M:%S')} {msg}\n")
        if self.log is not None:
            self.log(msg)


# ----------------------------------------------------------------------------- mdh batch run
def case_name(case_path):
    """``DIR/<name>``: the case's folder name for ``.../NAME/case.toml``, else the file stem."""
    p = Path(case_path)
    if p.is_dir():
        return p.resolve().name
    return p.resolve().parent.name if p.name == "case.toml" else p.stem


def _resolve_case_arg(arg):
    p = Path(arg)
    return p / "case.toml" if p.is_dir() else p


def batch_run(cases, out_dir, address=None, from_tracks=False, tracks_name="tracks.csv", cfc=None,
              smooth=False, pictures=True, num_cpus=None, task_cpus=DEFAULT_TASK_CPUS,
              task_memory_mb=DEFAULT_TASK_MEMORY_MB, retry_failed=False, progress=False, log=print):
    """Analyse many cases in parallel on Ray; write ``DIR/<case>/``, ``summary.csv``, ``batch.log``.

    Parameters
    ----------
    cases : list of path-like
        Case TOML files (or folders holding ``case.toml``).
    out_dir : path-like
    address : str, optional
        Ray cluster (see :func:`ray_session`); default ``RAY_ADDRESS`` or local in-process.
    from_tracks : bool
        Solve + distance on each case's existing ``tracks_name`` (beside the case file) instead
        of the whole ``mdh run``.
    cfc : float, optional
        CFC class (Hz) of the filtered extra outputs.
    smooth, pictures : bool
        As ``mdh run`` (``pictures``: animation.gif, overlay.mp4).
    num_cpus : int, optional
        CPUs of the local Ray instance (default the machine's); ignored with a cluster.
    task_cpus, task_memory_mb : float
        Resources declared per task.
    retry_failed : bool
        Also redo cases that failed on bad input with unchanged inputs.
    progress : bool
        Show a progress bar over the batch (stderr; only on a terminal).
    log : callable or None

    Returns
    -------
    dict
        ``rows`` (summary.csv rows), ``ran``, ``reused``, ``failed`` (names), ``results``
        (per case name: the task result), ``seconds``.

    Raises
    ------
    MdhInputError
        No cases, two cases with the same output name, Ray unavailable or resources that no node has.
    """
    t_start = time.perf_counter()
    if not cases:
        raise MdhInputError("mdh batch run: no cases given")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    blog = _BatchLog(out, log)
    stage = "solve" if from_tracks else "run"
    options = {"stage": stage, "cfc": cfc, "smooth": bool(smooth), "pictures": bool(pictures),
               "tracks_name": tracks_name if from_tracks else None, "mdh_version": __version__}
    names = {}
    for c in cases:
        path = _resolve_case_arg(c)
        name = case_name(path)
        if name in names:
            raise MdhInputError(f"cases {names[name]} and {path} would both write {out / name}; "
                                f"give them different folder or file names")
        names[name] = path

    rows_by_name, results, todo = {}, {}, []
    n_reused = 0
    for name, path in names.items():
        case_out = out / name
        tracks = (path.parent / tracks_name) if from_tracks else None
        try:
            old = read_stamp(case_out) or {}
            files = input_files(path, extra=[tracks] if tracks is not None and tracks.is_file() else [])
            digest, records = inputs_digest(files, old.get("inputs"))
        except MdhError as exc:
            rows_by_name[name] = [_failed_row(name, str(exc))]
            results[name] = {"name": name, "status": "failed", "error": str(exc), "summary": None}
            blog(f"{name}: failed: {exc}")
            continue
        key = _sha256_json({"inputs": digest, **options})
        st = _is_current(case_out, key, retry_failed)
        if st is not None:
            n_reused += 1
            summary = _read_summary(case_out) if st["status"] == "ok" else None
            if st["status"] == "ok" and summary is not None:
                rows_by_name[name] = summary_rows(name, summary, reused=True, seconds=st.get("seconds"))
                results[name] = {"name": name, "status": "ok", "error": None, "summary": summary, "reused": True}
                blog(f"{name}: up to date, skipped")
                continue
            if st["status"] == "failed":
                rows_by_name[name] = [_failed_row(name, st.get("error"), reused=True, seconds=st.get("seconds"))]
                results[name] = {"name": name, "status": "failed", "error": st.get("error"), "reused": True}
                blog(f"{name}: failed before with the same inputs, skipped (--retry-failed redoes it): {st.get('error')}")
                continue
            n_reused -= 1
        todo.append({"name": name, "case": str(path), "out": str(case_out), "key": key, "inputs": records,
                     "stage": stage, "tracks": str(tracks) if tracks is not None else None, "cfc": cfc,
                     "smooth": bool(smooth), "pictures": bool(pictures), "cpus": task_cpus})

    if todo:
        blog(f"batch: {len(todo)} case(s) to run, {n_reused} up to date")
        with ray_session(address, num_cpus) as ray:
            _check_resources(ray, task_cpus, task_memory_mb)
            fn = _remote(ray, run_case_job, task_cpus, task_memory_mb)
            pending = {fn.remote(job): job for job in todo}

            def done(job, res):
                name = job["name"]
                if isinstance(res, BaseException):
                    res = {"name": name, "status": "failed", "error": f"ray: {_one_line(res)[:300]}",
                           "summary": None, "seconds": None}
                results[name] = res
                if res["status"] == "ok":
                    rows_by_name[name] = summary_rows(name, res["summary"], seconds=res["seconds"])
                    blog(f"{name}: ok in {res['seconds']:.1f} s")
                else:
                    rows_by_name[name] = [_failed_row(name, res["error"], seconds=res.get("seconds"))]
                    blog(f"{name}: failed: {res['error']}")

            _wait_all(ray, pending, done, progress, len(todo))
    rows = [r for name in names for r in rows_by_name[name]]
    _write_csv(out / "summary.csv", SUMMARY_COLUMNS, rows)
    failed = [n for n in names if results[n]["status"] == "failed"]
    blog(f"batch: {len(names)} case(s): {len(todo)} run, {n_reused} reused, {len(failed)} failed; "
         f"wrote {out / 'summary.csv'}")
    return {"rows": rows, "ran": len(todo), "reused": n_reused, "failed": failed, "results": results,
            "seconds": time.perf_counter() - t_start}


def _read_summary(case_out):
    try:
        return json.loads((Path(case_out) / "summary.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


# ----------------------------------------------------------------------------- sweeps
def _spec_fields():
    from dataclasses import fields

    from synthetic.fastcase import SynthSpec
    return {f.name for f in fields(SynthSpec)}


def _value_name(v):
    if isinstance(v, (list, tuple)):
        return "x".join(_value_name(x) for x in v)
    if isinstance(v, float):
        return f"{v:g}"
    return str(v)


def _point_name(values):
    if not values:
        return "base"
    name = _safe_name("__".join(f"{k}-{_value_name(v)}" for k, v in values.items()))
    if len(name) > MAX_NAME_CHARS:
        name = "p-" + _sha256_json(values)[:16]
    return name


def _set_dotted(tree, key, value):
    parts = key.split(".")
    node = tree
    for p in parts[:-1]:
        node = node.setdefault(p, {})
        if not isinstance(node, dict):
            raise MdhInputError(f"sweep key {key!r}: {p!r} is not a table of the base scenario")
    node[parts[-1]] = value


def load_sweep(path):
    """Read and expand a sweep file (format: ``docs/batch.md``).

    Returns
    -------
    dict
        ``path``, ``renderer``, ``keys`` (swept keys in file order), ``run`` (analysis options),
        ``points``: list of dicts ``name``, ``scenario`` (render folder name), ``params``
        (scenario parameters: SynthSpec keyword arguments, or the nested Blender scenario),
        ``analysis`` (``algorithm``, ``smooth``), ``values`` (this point's swept values).

    Raises
    ------
    MdhInputError
        Bad TOML, unknown keys, a sweep value that is not a non-empty list, zip lists of
        different lengths. (A value that SynthSpec rejects fails only its own points.)
    """
    path = Path(path)
    if not path.is_file():
        raise MdhInputError(f"{path}: sweep file not found")
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise MdhInputError(f"{path}: invalid TOML ({' '.join(str(exc).split())})")
    unknown = set(raw) - {"renderer", "combine", "base", "sweep", "run", "name"}
    if unknown:
        raise MdhInputError(f"{path}: unknown top-level key(s) {', '.join(sorted(unknown))}; "
                            f"use renderer, combine, [base], [sweep], [run]")
    renderer = raw.get("renderer", "numpy")
    if renderer not in RENDERERS:
        raise MdhInputError(f"{path}: renderer = {renderer!r}; use one of {', '.join(RENDERERS)}")
    combine = raw.get("combine", "grid")
    if combine not in ("grid", "zip"):
        raise MdhInputError(f"{path}: combine = {combine!r}; use \"grid\" (every combination) or \"zip\"")
    base = raw.get("base", {})
    sweep = raw.get("sweep", {})
    run = raw.get("run", {})
    for tname, t in (("base", base), ("sweep", sweep), ("run", run)):
        if not isinstance(t, dict):
            raise MdhInputError(f"{path}: [{tname}] must be a table")
    bad_run = set(run) - {"pictures", "cfc"}
    if bad_run:
        raise MdhInputError(f"{path}: [run] unknown key(s) {', '.join(sorted(bad_run))}; use pictures, cfc")
    for k, v in sweep.items():
        if not isinstance(v, list) or not v:
            raise MdhInputError(f"{path}: [sweep] {k} must be a non-empty list of values")
    if renderer == "numpy":
        known = _spec_fields() | set(ANALYSIS_KEYS)
        for tname, t in (("base", base), ("sweep", sweep)):
            bad = sorted(set(t) - known)
            if bad:
                raise MdhInputError(f"{path}: [{tname}] unknown key(s) {', '.join(bad)}; use SynthSpec fields "
                                    f"({', '.join(sorted(_spec_fields()))}) or {', '.join(ANALYSIS_KEYS)}")
    if combine == "zip" and len({len(v) for v in sweep.values()}) > 1:
        raise MdhInputError(f"{path}: combine = \"zip\" needs [sweep] lists of equal length "
                            f"(got {', '.join(f'{k}: {len(v)}' for k, v in sweep.items())})")
    keys = list(sweep)
    combos = (itertools.product(*sweep.values()) if combine == "grid" else zip(*sweep.values())) if keys else [()]
    analysis_base = {"algorithm": base.get("algorithm"), "smooth": bool(base.get("smooth", False))}
    points = []
    for combo in combos:
        values = dict(zip(keys, combo))
        analysis = dict(analysis_base, **{k: v for k, v in values.items() if k in ANALYSIS_KEYS})
        scen_values = {k: v for k, v in values.items() if k not in ANALYSIS_KEYS}
        if renderer == "numpy":
            params = {k: v for k, v in base.items() if k not in ANALYSIS_KEYS}
            params.setdefault("video", True)
            params.update(scen_values)
            params = {k: tuple(v) if isinstance(v, list) else v for k, v in params.items()}
        else:
            params = json.loads(json.dumps({k: v for k, v in base.items() if k not in ANALYSIS_KEYS}))
            for k, v in scen_values.items():
                _set_dotted(params, k, v)
        points.append({"name": _point_name(values), "scenario": _point_name(scen_values), "params": params,
                       "analysis": analysis, "values": values})
    names = [p["name"] for p in points]
    if len(set(names)) != len(names):
        raise MdhInputError(f"{path}: the sweep has repeated points (same values twice in a list?)")
    return {"path": path, "renderer": renderer, "keys": keys, "run": run, "points": points}


def _toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # a JSON string is a valid TOML basic string
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise MdhInputError(f"sweep: no TOML form for value {v!r}")


def dump_toml(tree, prefix=""):
    """A nested dict as TOML text (scalars and arrays first, then sub-tables).

    Hand-written (about 15 lines) rather than adding a TOML-writer dependency: the trees are
    plain parsed TOML (str, int, float, bool, arrays, tables), re-read by ``tomllib``.
    """
    lines = [f"{k} = {_toml_value(v)}" for k, v in tree.items() if not isinstance(v, dict)]
    for k, v in tree.items():
        if isinstance(v, dict):
            name = f"{prefix}.{k}" if prefix else k
            lines += ["", f"[{name}]", dump_toml(v, name)]
    return "\n".join(lines)


def _blender_synth():
    """``synthetic.synth_command`` if the Blender renderer is installed, else a clear error."""
    import importlib.util

    try:
        from synthetic.synth import synth_command
    except ImportError:
        raise MdhInputError("renderer = \"blender\" needs the 'synthetic' package (the Blender renderer) "
                            "importable; it is not installed here (use renderer = \"numpy\")")
    if importlib.util.find_spec("bpy") is None:
        raise MdhInputError("renderer = \"blender\" needs Blender as a Python module: pip install 'bpy==5.0.*'")
    return synth_command


def render_job(job):
    """Render one scenario into ``job["out"]`` (a complete case with ``truth/``).

    Parameters
    ----------
    job : dict
        ``name``, ``renderer``, ``params``, ``out``, ``key``, ``cpus``.

    Returns
    -------
    dict
        ``name``, ``status``, ``error``, ``error_kind``, ``case`` (path of case.toml), ``seconds``.
    """
    t0 = time.perf_counter()
    out = Path(job["out"])
    out.mkdir(parents=True, exist_ok=True)
    (out / STAMP_NAME).unlink(missing_ok=True)
    _limit_threads(job.get("cpus", 1))
    error, kind = None, None
    with _captured(out / CASE_LOG_NAME):
        try:
            if job["renderer"] == "numpy":
                from synthetic.fastcase import SynthSpec, make_case
                make_case(SynthSpec(**job["params"]), out)
            else:
                from mdh_core.io.tables import atomic_write
                synth_command = _blender_synth()
                scen = out.parent / f"{out.name}.scenario.toml"
                with atomic_write(scen) as f:
                    f.write(dump_toml(job["params"]) + "\n")
                synth_command(scen, out)
        except Exception as exc:  # noqa: BLE001 - isolate the point
            error, kind = _one_line(exc), "input" if isinstance(exc, MdhError) else "internal"
            print(f"mdh: error: {error}")
            if kind == "internal":
                traceback.print_exc()
    res = {"name": job["name"], "status": "failed" if error else "ok", "error": error, "error_kind": kind,
           "case": str(out / "case.toml"), "seconds": time.perf_counter() - t0}
    _write_stamp(out, {"key": job["key"], "status": res["status"], "error": error, "error_kind": kind,
                       "seconds": res["seconds"], "params": job["params"]})
    return res


def _case_with_algorithm(case_path, algorithm):
    """``case.toml``, or a sibling ``case.<algorithm>.toml`` with ``[tracking] algorithm`` replaced."""
    from mdh_core.io.case import TRACKING_ALGORITHMS
    from mdh_core.io.tables import atomic_write

    case_path = Path(case_path)
    raw = tomllib.loads(case_path.read_text(encoding="utf-8"))
    if algorithm is None or raw.get("tracking", {}).get("algorithm") == algorithm:
        return case_path
    if algorithm not in TRACKING_ALGORITHMS:
        raise MdhInputError(f"sweep: algorithm = {algorithm!r}; use one of {', '.join(TRACKING_ALGORITHMS)}")
    text = case_path.read_text(encoding="utf-8")
    # replace the algorithm line of the [tracking] table only (the text up to the next header)
    m = re.search(r"^\[tracking\][ \t]*$(.*?)(?=^\[|\Z)", text, flags=re.M | re.S)
    if m is None:
        new = text + f'\n[tracking]\nalgorithm = "{algorithm}"\n'
    else:
        body, n = re.subn(r'^algorithm\s*=.*$', f'algorithm = "{algorithm}"', m.group(1), count=1, flags=re.M)
        if n == 0:
            body = f'\nalgorithm = "{algorithm}"' + body
        new = text[:m.start(1)] + body + text[m.end(1):]
    if tomllib.loads(new).get("tracking", {}).get("algorithm") != algorithm:
        raise MdhInputError(f"{case_path}: could not set [tracking] algorithm = {algorithm!r}")
    variant = case_path.with_name(f"case.{algorithm}.toml")
    with atomic_write(variant) as f:
        f.write(new)
    return variant


def sweep_metrics(report):
    """The key errors of a validation report (one sweep.csv row; the first body and object).

    Returns
    -------
    dict
        ``pose_surface_p95_mm``, ``pose_origin_rms_mm``, ``pose_rotation_rms_deg``,
        ``frames_solved``, ``frames_truth``, ``min_distance_mm`` (estimated),
        ``min_distance_error_mm``, ``min_time_error_ms``, ``tracking_rms_px`` and
        ``tracking_coverage`` (pooled over every camera and target group).
    """
    m = {}
    poses = {b: v for b, v in report.get("poses", {}).items() if not v.get("missing")}
    if poses:
        v = poses[sorted(poses)[0]]
        m.update(pose_surface_p95_mm=v.get("surface_mm", {}).get("p95"),
                 pose_origin_rms_mm=v["translation_mm"].get("rms"),
                 pose_rotation_rms_deg=v["rotation_deg"].get("rms"),
                 frames_solved=v["frames_solved"], frames_truth=v["frames_truth"])
    dists = {k: v for k, v in report.get("distances", {}).items() if not v.get("missing")}
    if dists:
        v = dists[sorted(dists)[0]]
        m.update(min_distance_mm=v["min_est_mm"], min_distance_error_mm=v["min_error_mm"],
                 min_time_error_ms=v["min_time_error_ms"])
    groups = [v for k, v in report.get("tracking", {}).items() if isinstance(v, dict) and v.get("n")]
    if groups:
        n = sum(g["n"] for g in groups)
        m["tracking_rms_px"] = math.sqrt(sum(g["n"] * g["rms"] ** 2 for g in groups) / n)
        truth_rows = sum(g["n"] / g["coverage"] for g in groups if g["coverage"] > 0)
        m["tracking_coverage"] = n / truth_rows if truth_rows else None
    return m


def analyse_point_job(render, job):
    """Run and validate one sweep point on its rendered scenario (after ``render``).

    Parameters
    ----------
    render : dict
        The :func:`render_job` result (Ray passes it once the render task is done).
    job : dict
        ``name``, ``scenario_dir``, ``out``, ``algorithm``, ``smooth``, ``pictures``, ``cfc``,
        ``stage``, ``key``, ``cpus``.

    Returns
    -------
    dict
        ``name``, ``status``, ``error``, ``error_kind``, ``metrics``, ``seconds``, ``node_id``.
    """
    t0 = time.perf_counter()
    out = Path(job["out"])
    out.mkdir(parents=True, exist_ok=True)
    (out / STAMP_NAME).unlink(missing_ok=True)
    _limit_threads(job.get("cpus", 1))
    metrics, error, kind = {}, None, None
    if render["status"] != "ok":
        error, kind = f"render failed: {render['error']}", render.get("error_kind")
    else:
        with _captured(out / CASE_LOG_NAME):
            try:
                from mdh_core.io.tables import atomic_write
                from mdh_core.pipeline.validate import validate

                scen = Path(job["scenario_dir"])
                case_path = _case_with_algorithm(scen / "case.toml", job.get("algorithm"))
                _analyse(case_path, out, job["stage"], job.get("cfc"), job.get("smooth", False),
                         job.get("pictures", False), scen / "tracks.csv")
                report = validate(scen, out)
                if "tracking" in report and job.get("algorithm"):
                    report["tracking"]["algorithm"] = job["algorithm"]
                with atomic_write(out / "validation.json") as f:
                    json.dump(report, f, indent=2)
                metrics = sweep_metrics(report)
            except Exception as exc:  # noqa: BLE001 - isolate the point
                error, kind = _one_line(exc), "input" if isinstance(exc, MdhError) else "internal"
                print(f"mdh: error: {error}")
                if kind == "internal":
                    traceback.print_exc()
    res = {"name": job["name"], "status": "failed" if error else "ok", "error": error, "error_kind": kind,
           "metrics": metrics, "seconds": time.perf_counter() - t0, "node_id": _node_id()}
    _write_stamp(out, {"key": job["key"], "status": res["status"], "error": error, "error_kind": kind,
                       "metrics": metrics, "seconds": res["seconds"], "node_id": res["node_id"]})
    return res


def batch_synth(sweep_path, out_dir, address=None, num_cpus=None, task_cpus=DEFAULT_TASK_CPUS,
                task_memory_mb=DEFAULT_TASK_MEMORY_MB, retry_failed=False, progress=False, log=print):
    """Expand a sweep, render every scenario, run and validate every point; write ``sweep.csv``.

    Layout: ``DIR/scenarios/<scenario>/`` (the rendered cases, with ``truth/``),
    ``DIR/points/<point>/`` (``mdh run`` outputs + ``validation.json``), ``DIR/sweep.csv``
    (one row per point: ``point, status, <swept keys>, <SWEEP_METRIC_COLUMNS>, reused, seconds,
    error``), ``DIR/batch.log``. Parameters as :func:`batch_run`.

    Returns
    -------
    dict
        ``rows`` (sweep.csv rows), ``rendered``, ``ran``, ``reused``, ``failed`` (point names).
    """
    sweep = load_sweep(sweep_path)
    if sweep["renderer"] == "blender":
        _blender_synth()  # fail at once, not once per point
    from mdh_core.crashlab.cfc import parse_cfc

    cfc = parse_cfc(sweep["run"].get("cfc"))
    pictures = bool(sweep["run"].get("pictures", False))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    blog = _BatchLog(out, log)

    renders, rows, todo_points = {}, {}, []
    n_reused = 0
    for p in sweep["points"]:
        sname = p["scenario"]
        if sname not in renders:
            rkey = _sha256_json({"renderer": sweep["renderer"], "params": p["params"], "mdh_version": __version__})
            sdir = out / "scenarios" / sname
            st = _is_current(sdir, rkey, retry_failed)
            renders[sname] = {"job": {"name": sname, "renderer": sweep["renderer"], "params": p["params"],
                                      "out": str(sdir), "key": rkey, "cpus": task_cpus},
                              "done": None if st is None else {"name": sname, "status": st["status"],
                                                               "error": st.get("error"),
                                                               "error_kind": st.get("error_kind")}}
        r = renders[sname]
        video = p["params"].get("video", True) if sweep["renderer"] == "numpy" else True
        stage = "run" if video else "solve"
        pkey = _sha256_json({"render": r["job"]["key"], **p["analysis"], "pictures": pictures, "cfc": cfc,
                             "stage": stage, "mdh_version": __version__})
        pdir = out / "points" / p["name"]
        st = _is_current(pdir, pkey, retry_failed) if r["done"] is not None else None
        if st is not None:
            n_reused += 1
            rows[p["name"]] = _sweep_row(p, {"status": st["status"], "error": st.get("error"),
                                             "metrics": st.get("metrics", {}), "seconds": st.get("seconds")},
                                         reused=True)
            blog(f"{p['name']}: up to date, skipped" if st["status"] == "ok" else
                 f"{p['name']}: failed before with the same inputs, skipped: {st.get('error')}")
            continue
        todo_points.append((p, {"name": p["name"], "scenario_dir": r["job"]["out"], "out": str(pdir),
                                "stage": stage, "key": pkey, "pictures": pictures, "cfc": cfc,
                                "cpus": task_cpus, **p["analysis"]}))

    n_render = 0
    if todo_points:
        need = {p["scenario"] for p, _ in todo_points}
        n_render = sum(1 for s in need if renders[s]["done"] is None)
        blog(f"sweep: {len(sweep['points'])} point(s): {n_render} scenario(s) to render, "
             f"{len(todo_points)} point(s) to run, {n_reused} up to date")
        with ray_session(address, num_cpus) as ray:
            _check_resources(ray, task_cpus, task_memory_mb)
            f_render = _remote(ray, render_job, task_cpus, task_memory_mb)
            f_point = _remote(ray, analyse_point_job, task_cpus, task_memory_mb)
            pending, refs = {}, {}
            for s in sorted(need):
                if renders[s]["done"] is None:
                    ref = f_render.remote(renders[s]["job"])
                    pending[ref] = ("render", s)
                    refs[s] = ref
                else:
                    refs[s] = renders[s]["done"]
            by_name = {p["name"]: p for p, _ in todo_points}
            for p, job in todo_points:
                pending[f_point.remote(refs[p["scenario"]], job)] = ("point", p["name"])

            def done(info, res):
                kind, name = info
                if isinstance(res, BaseException):
                    res = {"name": name, "status": "failed", "error": f"ray: {_one_line(res)[:300]}",
                           "metrics": {}, "seconds": None}
                if kind == "render":
                    blog(f"scenario {name}: rendered in {res['seconds']:.1f} s" if res["status"] == "ok"
                         else f"scenario {name}: render failed: {res['error']}")
                    return
                rows[name] = _sweep_row(by_name[name], res)
                blog(f"{name}: ok in {res['seconds']:.1f} s" if res["status"] == "ok"
                     else f"{name}: failed: {res['error']}")

            _wait_all(ray, pending, done, progress, len(pending))
    columns = ("point", "status", *sweep["keys"], *SWEEP_METRIC_COLUMNS, "reused", "seconds", "error")
    ordered = [rows[p["name"]] for p in sweep["points"]]
    _write_csv(out / "sweep.csv", columns, ordered)
    failed = [r["point"] for r in ordered if r["status"] == "failed"]
    blog(f"sweep: {len(ordered)} point(s): {len(todo_points)} run ({n_render} rendered), {n_reused} reused, "
         f"{len(failed)} failed; wrote {out / 'sweep.csv'}")
    return {"rows": ordered, "rendered": n_render, "ran": len(todo_points), "reused": n_reused, "failed": failed}


def _sweep_row(point, res, reused=False):
    return {"point": point["name"], "status": res["status"], **point["values"], **(res.get("metrics") or {}),
            "reused": reused, "seconds": res.get("seconds"), "error": res.get("error")}


# ----------------------------------------------------------------------------- command line
def _add_ray_options(s):
    s.add_argument("--out", required=True, help="output folder")
    s.add_argument("--address", default=None, metavar="ADDR",
                   help="Ray cluster: ray://HOST:PORT (Ray Client) or HOST:PORT (GCS); default $RAY_ADDRESS, "
                        "else an in-process local Ray")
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
                    progress=not args.no_progress, log=_print_log)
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
    s.add_argument("--no-pictures", action="store_true", help="skip animation.gif and overlay.mp4")
    s.set_defaults(func=cmd_batch_run)

    s = bsub.add_parser("synth", help="render, run and validate a parameter sweep -> DIR/sweep.csv")
    s.add_argument("sweep", metavar="SWEEP.toml", help="sweep file (docs/batch.md)")
    _add_ray_options(s)
    s.set_defaults(func=cmd_batch_synth)
    return b
