"""Progress bars of the ``mdh`` command: tqdm on a terminal, nothing when output is piped.

Library code takes a ``progress`` callable and never prints; the verbs pass these.
"""

import sys


def frame_progress():
    """A tqdm wrapper when stderr is a terminal, else a pass-through."""
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover - tqdm is a dependency
        return None

    def wrap(it, total=None, desc=None):
        return tqdm(it, total=total, desc=desc, disable=None, leave=False, file=sys.stderr,
                    mininterval=0.5, unit="frame")

    return wrap


def counter_progress(desc, force=False):
    """``callable(n_done, n_total)`` drawing a tqdm bar of frames on a terminal, else None.

    For the engines that report progress as counts (``mdh distance``). tqdm's monitor thread is
    turned off: the distance engine forks processes while the bar is shown.
    """
    if not (force or sys.stderr.isatty()):
        return None
    from tqdm import tqdm

    tqdm.monitor_interval = 0
    bars = {}

    def update(done, total):
        bar = bars.get(total)
        if bar is None or bar.n > done:  # first call, or the next body's frames
            if bar is not None:
                bar.close()
            bar = bars[total] = tqdm(total=total, desc=desc, leave=False, file=sys.stderr,
                                     mininterval=0.5, unit="frame")
        bar.update(done - bar.n)
        if done >= total:
            bar.close()
            bars.pop(total, None)

    return update
