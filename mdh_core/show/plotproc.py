"""A plotting process started before the heavy work of a command.

Importing matplotlib, loading its fonts and drawing the first graph costs about 0.5 s, a sixth
of a whole ``mdh distance`` run. :class:`PlotProcess` forks a small process at the start of the
command; it imports matplotlib and draws a throw-away figure while the main process loads
meshes and builds BVHs, then draws the real graphs when asked. The second core, idle while
the meshes load, does the import.

Where ``fork`` is unavailable (Windows, inside some worker pools) or the process dies, the
graphs are drawn in the calling process instead: the same files, only later.
"""

import multiprocessing
import os
import signal

__all__ = ["PlotProcess"]

#: Longest wait for one graph from the process (s); then it is stopped and the graph drawn here.
#: A graph takes about 0.15 s; this only guards against a process stuck after fork.
PLOT_TIMEOUT_S = 120.0


def _warm_up():
    """Draw one throw-away graph through the real code path into memory (imports matplotlib
    and Pillow, loads the fonts, runs the layout and the PNG writer once; writes no file)."""
    import io

    import numpy as np

    from mdh_core.io import tables  # noqa: F401 - plot_min_distance writes through tables.atomic_output_path
    from mdh_core.show.plots import min_distance_figure

    frame = np.arange(3)
    fig, _ = min_distance_figure({"a": (frame, frame * 1.0, frame + 1.0)}, title="warm-up")
    fig.savefig(io.BytesIO(), format="png")


def _serve(conn, parent_end=None, parent_pid=None):
    """Forked process: warm up, then draw ``plot_min_distance(**kwargs)`` per message.

    It dies with its parent (:func:`mdh_core.procs.die_with_parent`) and closes the parent's end of
    the pipe it inherited, so that a parent killed by ``SIGKILL`` gives it EOF, never a wait forever."""
    from mdh_core.procs import die_with_parent

    die_with_parent(parent_pid)
    if parent_end is not None:
        parent_end.close()
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's; it stops us
    from mdh_core.show import plots

    try:
        _warm_up()
    except Exception:  # noqa: BLE001 - a failed warm-up only costs time; the real call reports
        pass
    while True:
        try:
            kwargs = conn.recv()
        except (EOFError, OSError):
            return
        if kwargs is None:
            return
        try:
            func = getattr(plots, kwargs.pop("_plot", "plot_min_distance"))
            reply = ("ok", func(**kwargs))
        except Exception as exc:  # noqa: BLE001 - sent back and raised in the parent
            reply = ("error", exc)
        try:
            conn.send(reply)
        except Exception:  # noqa: BLE001 - an exception that does not pickle
            conn.send(("error", RuntimeError(f"{type(reply[1]).__name__}: {reply[1]}")))


class PlotProcess:
    """Draw ``min_distance.png`` graphs in a process warmed up in advance.

    Use as a context manager around the command's work::

        with PlotProcess() as plotter:
            ...                                   # load, build, query
            plotter.plot_min_distance(curves, out_png, title=...)

    Parameters
    ----------
    start : bool
        False draws in the calling process (no fork), e.g. for very small jobs.
    """

    def __init__(self, start=True):
        self._proc = self._conn = None
        if not start:
            return
        try:
            ctx = multiprocessing.get_context("fork")
        except ValueError:
            return
        parent, child = ctx.Pipe()
        proc = ctx.Process(target=_serve, args=(child, parent, os.getpid()), daemon=True, name="mdh-plot")
        try:
            proc.start()
        except (AssertionError, OSError):  # e.g. inside a daemonic worker
            parent.close()
            return
        finally:
            child.close()
        self._proc, self._conn = proc, parent

    @property
    def process(self):
        """The graph process (``multiprocessing.Process``), or None when graphs are drawn in this
        process (not started, stopped, or given up on)."""
        return self._proc

    def plot_min_distance(self, curves, out_png, title=None):
        """Same as :func:`mdh_core.show.plots.plot_min_distance`; exceptions are re-raised here."""
        return self._plot("plot_min_distance", {"curves": curves, "out_png": str(out_png), "title": title})

    def plot_qc_residuals(self, panels, out_png, title=None):
        """Same as :func:`mdh_core.show.plots.plot_qc_residuals`; exceptions are re-raised here."""
        return self._plot("plot_qc_residuals", {"panels": panels, "out_png": str(out_png), "title": title})

    def _plot(self, name, kwargs):
        """``mdh_core.show.plots.<name>(**kwargs)`` in the process (or here when it is gone)."""
        if self._conn is not None:
            try:
                self._conn.send(dict(kwargs, _plot=name))
                if not self._conn.poll(PLOT_TIMEOUT_S):
                    raise TimeoutError
                status, value = self._conn.recv()
            except (EOFError, OSError, TimeoutError):
                self._kill()  # the process died or hangs: draw here
            else:
                if status == "error":
                    raise value
                return value
        from mdh_core.show import plots

        return getattr(plots, name)(**kwargs)

    def _kill(self):
        if self._proc is not None:
            self._proc.kill()
        self.close()

    def close(self):
        """Stop the process (idempotent)."""
        if self._conn is not None:
            try:
                self._conn.send(None)
            except OSError:  # BrokenPipeError included
                pass
            self._conn.close()
            self._conn = None
        if self._proc is not None:
            self._proc.join(timeout=5)
            if self._proc.is_alive():
                self._proc.terminate()
                self._proc.join()
            self._proc = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False
