"""Read speed of mdh_core.io.video on the real ball_12bit.mraw (15 frames, 384x384, 12-bit packed).

Compares random access to single frames (``MrawReader.read``) with pyMRAW's own full load
(``pyMRAW.load_video``, numba unpacking of the whole file), both measured in this run, and
prints frames/s and their ratio. Run: ``.venv/bin/python scripts/bench_video.py``.
"""

import os
import time
from pathlib import Path

import numpy as np

from mdh_core.io.video import open_video

DATA = Path(os.environ.get("MDH_SHARED_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))


def best_time_s(fn, repeats=21):
    """Best wall time of ``repeats`` calls of fn (s)."""
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main():
    import pyMRAW

    cihx = DATA / "highspeed_raw" / "ball_12bit.cihx"
    mraw = cihx.with_suffix(".mraw")
    pyMRAW.load_video(str(cihx))  # numba compile / cache load outside the timing
    n = pyMRAW.get_cih(str(cihx))["Total Frame"]
    t_full = best_time_s(lambda: np.asarray(pyMRAW.load_video(str(cihx))[0]))
    fps_full = n / t_full

    rng = np.random.default_rng(0)
    order = rng.integers(0, n, size=300)
    with open_video(mraw) as r:
        t_rand = best_time_s(lambda: [r.read(k) for k in order])
        t_open = best_time_s(lambda: open_video(mraw).close())
    fps_rand = order.size / t_rand

    # one frame needed: pyMRAW must load the whole file; mdh opens and reads one frame
    t_one_pymraw = t_full
    with open_video(mraw) as r:
        t_one_mdh = t_open + best_time_s(lambda: r.read(7))

    print(f"ball_12bit.mraw, {n} frames 384x384 12-bit packed")
    print(f"  pyMRAW.load_video full load   : {fps_full:10.0f} frames/s  ({t_full * 1e3:.2f} ms)")
    print(f"  mdh MrawReader.read random    : {fps_rand:10.0f} frames/s  ({t_rand / order.size * 1e3:.3f} ms/frame)")
    print(f"  ratio mdh random / pyMRAW full: {fps_rand / fps_full:10.2f}")
    print(f"  one frame from a closed file  : mdh {t_one_mdh * 1e3:.2f} ms (open {t_open * 1e3:.2f} ms) "
          f"vs pyMRAW {t_one_pymraw * 1e3:.2f} ms, ratio {t_one_pymraw / t_one_mdh:.2f}")


if __name__ == "__main__":
    main()
