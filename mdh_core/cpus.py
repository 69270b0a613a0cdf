"""How many processes mdh may start: the usable CPU cores, capped by ``MDH_MAX_WORKERS``.

The tracker and the distance engine start worker processes. Inside ``mdh batch`` a task has
declared how many CPUs it uses (``--task-cpus``); the batch job sets ``MDH_MAX_WORKERS`` to
that number, so that a task's own workers stay inside its share of the machine. A user can set
the variable too, e.g. on a shared workstation.
"""

import os

__all__ = ["MAX_WORKERS_ENV", "usable_cpus"]

#: Environment variable capping the processes an mdh command starts (an integer >= 1).
MAX_WORKERS_ENV = "MDH_MAX_WORKERS"


def usable_cpus():
    """CPU cores this process may use (its affinity set), capped by ``MDH_MAX_WORKERS``.

    Returns
    -------
    int
        At least 1. A ``MDH_MAX_WORKERS`` that is not a positive integer is ignored.
    """
    try:
        n = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        n = os.cpu_count() or 1
    cap = os.environ.get(MAX_WORKERS_ENV, "").strip()
    if cap.isdigit() and int(cap) >= 1:
        n = min(n, int(cap))
    return max(1, n)
