"""Forked helper processes that never outlive mdh.

A child forked by mdh (the graph process, the BVH builder, the distance query workers) calls
:func:`die_with_parent` first: on Linux the kernel sends it ``SIGKILL`` when its parent dies, so a
``kill -9`` of mdh leaves no process behind (holding mdh's stdout/stderr open); elsewhere nothing
changes.
"""

import os
import signal
import sys

#: ``prctl`` option: the signal a process gets when its parent thread dies (linux/prctl.h).
PR_SET_PDEATHSIG = 1


def die_with_parent(parent_pid=None, sig=signal.SIGKILL):
    """Ask the kernel to send ``sig`` to this process when its parent dies (Linux ``prctl``).

    Parameters
    ----------
    parent_pid : int, optional
        The parent's PID as the child was forked: if the parent is already gone (the child was
        re-parented before the request took effect), the child exits at once.
    sig : int
        Default ``SIGKILL``.

    Returns
    -------
    bool
        The request was made (False off Linux or without ``prctl``).
    """
    if not sys.platform.startswith("linux"):
        return False
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        ok = libc.prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False
    if parent_pid is not None and os.getppid() != parent_pid:
        os._exit(0)
    return ok
