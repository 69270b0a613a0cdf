"""Ray plumbing of ``mdh batch``: the session, the resources of a task, remote tasks, the wait loop.

Ray runs in-process on this machine by default (``ray.init(address="local")``); an address
(``ray://HOST:PORT`` for Ray Client, or ``HOST:PORT`` of the GCS) or ``RAY_ADDRESS`` sends the
same tasks to a running cluster. Token authentication is Ray's own: Ray reads ``RAY_AUTH_MODE``
and the token (``RAY_AUTH_TOKEN``, else the file ``RAY_AUTH_TOKEN_PATH``, else
``~/.ray/auth_token``) once per process, when the process first uses Ray.
"""

from __future__ import annotations

import contextlib
import logging
import os
import sys

from mdh_core.errors import MdhInputError

__all__ = [
    "DEFAULT_TASK_CPUS",
    "DEFAULT_TASK_MEMORY_MB",
    "LOCAL_WORKER_NICENESS",
    "import_ray",
    "ray_session",
    "check_resources",
    "remote_task",
    "wait_all",
]

#: Resources declared per task (logical CPUs, memory MB); a node runs only as many tasks at once
#: as these fit into its CPUs and memory.
DEFAULT_TASK_CPUS = 1
DEFAULT_TASK_MEMORY_MB = 2048
#: How often the driver wakes up to refresh the progress bar while no task finishes (s).
PROGRESS_POLL_S = 0.5
#: Niceness of the workers of a local (in-process) Ray; Ray's default is 15, which starves a
#: batch on a machine where anything else runs.
LOCAL_WORKER_NICENESS = 0
#: Ray retries a task whose worker process died (not application errors: those are caught).
TASK_MAX_RETRIES = 1


def import_ray():
    """The ``ray`` module.

    Raises
    ------
    MdhInputError
        Ray is not installed (with the command that installs it).
    """
    try:
        import ray
    except ImportError:
        raise MdhInputError("mdh batch needs Ray: pip install 'ray>=2.9,<3' (or pip install 'mdh-crashlab[batch]')")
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
    num_cpus : int, optional

    Yields
    ------
    module
        ``ray``, initialised; shut down afterwards if this session started it.

    Raises
    ------
    MdhInputError
        Ray is missing, or the cluster cannot be reached (Ray's reason on one line, e.g. its
        token authentication message for a driver without the cluster's token).
    """
    ray = import_ray()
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


def check_resources(ray, cpus, memory_mb):
    """Refuse a request no alive node can ever satisfy (Ray would wait forever).

    Parameters
    ----------
    ray : module
        Initialised.
    cpus : float
        Logical CPUs per task.
    memory_mb : float
        Memory per task (MB, 2**20 bytes).

    Raises
    ------
    MdhInputError
        No alive node has both (naming the largest node).
    """
    nodes = [n for n in ray.nodes() if n.get("Alive")]
    ok = [n for n in nodes if n["Resources"].get("CPU", 0) >= cpus
          and n["Resources"].get("memory", 0) >= memory_mb * 2**20]
    if not ok:
        best = max(nodes, key=lambda n: n["Resources"].get("CPU", 0), default={"Resources": {}})
        raise MdhInputError(
            f"no Ray node has {cpus:g} CPUs and {memory_mb:g} MB memory for a task (largest: "
            f"{best['Resources'].get('CPU', 0):g} CPUs, {best['Resources'].get('memory', 0) / 2**20:.0f} MB); "
            f"lower --task-cpus / --task-memory-mb")


def remote_task(ray, fn, cpus, memory_mb):
    """``fn`` as a Ray remote function declaring ``cpus`` CPUs and ``memory_mb`` MB.

    A task whose worker dies is retried :data:`TASK_MAX_RETRIES` times.
    """
    return ray.remote(fn).options(num_cpus=cpus, memory=int(memory_mb * 2**20), max_retries=TASK_MAX_RETRIES)


def wait_all(ray, pending, on_done, progress, total):
    """``ray.wait`` loop: call ``on_done(info, result_or_exception)`` as tasks finish.

    Parameters
    ----------
    ray : module
    pending : dict
        ``ObjectRef -> info``; emptied as the tasks finish.
    on_done : callable
        ``on_done(info, result)``; ``result`` is the exception when the task was lost (a
        dead worker or node).
    progress : bool
        Show a bar of finished tasks (tqdm on stderr, only on a terminal).
    total : int
        Tasks of the bar.

    Interrupted (e.g. Ctrl-C), the unfinished tasks are cancelled.
    """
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
