"""Isolation of one ``mdh batch`` task: its output folder, its CPUs, its log, its errors.

A task catches every exception of its work and returns a one-line error (the traceback of
internal errors goes to the task's ``batch_case.log``), so the rest of the batch completes.
"""

from __future__ import annotations

import contextlib
import os
import time
import traceback
from pathlib import Path

from mdh_core.batch.hashing import STAMP_NAME
from mdh_core.errors import MdhError

__all__ = ["one_line_error", "limit_threads", "node_id", "start_task", "run_isolated"]


def one_line_error(exc):
    """The one-line error of a task: MdhError messages as they are, others marked internal.

    Parameters
    ----------
    exc : BaseException

    Returns
    -------
    str
        ``str(exc)`` for an :class:`~mdh_core.errors.MdhError`, else ``"internal error: TYPE:
        message"`` with the message's whitespace (newlines too) collapsed to single spaces.
    """
    if isinstance(exc, MdhError):
        return str(exc)
    return f"internal error: {type(exc).__name__}: {' '.join(str(exc).split())}"


def limit_threads(n_cpus):
    """Keep OpenCV's thread pool, and the worker processes of the tracker and the distance
    engine (``MDH_MAX_WORKERS``), inside the task's declared CPUs.

    Parameters
    ----------
    n_cpus : float
        The task's declared CPUs; rounded down, at least 1.
    """
    from mdh_core.cpus import MAX_WORKERS_ENV

    os.environ[MAX_WORKERS_ENV] = str(max(1, int(n_cpus)))
    with contextlib.suppress(Exception):
        import cv2
        cv2.setNumThreads(max(1, int(n_cpus)))


def node_id():
    """The Ray node this task runs on (hex id), or None outside Ray (direct calls)."""
    try:
        import ray
        return ray.get_runtime_context().get_node_id()
    except Exception:  # noqa: BLE001 - outside Ray (direct calls in tests)
        return None


def start_task(job):
    """Begin a task: create its output folder, drop its old stamp, cap its threads.

    Parameters
    ----------
    job : dict
        ``out`` (the task's output folder) and ``cpus`` (declared CPUs, default 1).

    Returns
    -------
    out : Path
        The output folder.
    t0 : float
        ``time.perf_counter()`` at the start (s), for the task's ``seconds``.
    """
    t0 = time.perf_counter()
    out = Path(job["out"])
    out.mkdir(parents=True, exist_ok=True)
    (out / STAMP_NAME).unlink(missing_ok=True)
    limit_threads(job.get("cpus", 1))
    return out, t0


def run_isolated(log_path, work):
    """Run ``work(log)`` with every exception caught and every message in ``log_path``.

    The task's standard output and error (third-party prints, warnings) go to ``log_path``
    (written anew) too. An exception becomes one line ``mdh: error: MESSAGE`` in the log, and
    for an internal error (not an :class:`~mdh_core.errors.MdhError`) its traceback.

    Parameters
    ----------
    log_path : path-like
        The task's log file.
    work : callable
        ``work(log)``, ``log(message)`` writing one line to the log file.

    Returns
    -------
    value
        What ``work`` returned, or None when it raised.
    error : str or None
        The one-line error (:func:`one_line_error`).
    error_kind : str or None
        "input" (an MdhError: bad input, retried only on request) or "internal".
    """
    with open(log_path, "w", encoding="utf-8") as fh, contextlib.redirect_stdout(fh), \
            contextlib.redirect_stderr(fh):
        def log(msg):
            fh.write(f"{msg}\n")
            fh.flush()

        try:
            return work(log), None, None
        except Exception as exc:  # noqa: BLE001 - isolate the task; the batch goes on
            error, kind = one_line_error(exc), "input" if isinstance(exc, MdhError) else "internal"
            log(f"mdh: error: {error}")
            if kind == "internal":
                traceback.print_exc(file=fh)
            return None, error, kind
