"""Read speed of mdh's own RAW readers against pyMRAW and pycine, measured in the same run.

For every real file in ``shared/data/highspeed_raw`` (see its README.md) it times, best of
``--repeats`` wall-clock runs:

* header parse: :func:`mdh_core.io.cih_header.read_cih_header` vs ``pyMRAW.get_cih``, and
  :func:`mdh_core.io.cine_header.read_cine_header` vs ``pycine.file.read_header``;
* frames read and unpacked (frames/s): mdh opens the file and reads every frame in order
  (``open_video`` + ``read(k)``, memory map + vectorised numpy unpacking), and reads frames in a
  random order from an open reader; pyMRAW loads the whole file (``pyMRAW.load_video``, numba
  unpacking, numba compilation/cache load done before the timing); pycine reads the frames with
  ``pycine.raw.read_frames`` (its P10 linearisation and black/white rescale included).

pyMRAW and pycine are not mdh dependencies any more: their rows are printed only when they are
importable. Run: ``.venv/bin/python scripts/bench_video.py`` (``MDH_SHARED_DATA`` points to the
shared data folder if it is not ``../shared/data`` beside the repository).
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import time
from pathlib import Path

import numpy as np

from mdh_core.io.cih_header import read_cih_header
from mdh_core.io.cine_header import read_cine_header
from mdh_core.io.video import open_video

DATA = Path(os.environ.get("MDH_SHARED_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))
RAW_DIR = DATA / "highspeed_raw"
#: Frames read in random order from an open reader.
RANDOM_READS = 200
MRAW_FILES = ("ball_12bit.cihx", "beam.cihx")
CINE_FILES = ("chart1.cine",)


def best_time_s(fn, repeats):
    """Best wall time of ``repeats`` calls of ``fn`` (s)."""
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _optional(module):
    try:
        return __import__(module, fromlist=["_"])
    except ImportError:
        return None


def _mdh_all_frames(path):
    with open_video(path) as r:
        for k in range(len(r)):
            r.read(k)


def _mdh_random(path, order, repeats):
    with open_video(path) as r:
        return best_time_s(lambda: [r.read(int(k)) for k in order], repeats)


def _row(what, n_frames, t_s, ref_t_s=None):
    ratio = "" if ref_t_s is None else f"  x{ref_t_s / t_s:6.2f} vs reference"
    print(f"  {what:<44s} {n_frames / t_s:10.0f} frames/s  ({t_s * 1e3:8.3f} ms){ratio}")


def _header_row(what, t_s, ref_t_s=None):
    ratio = "" if ref_t_s is None else f"  x{ref_t_s / t_s:6.2f} vs reference"
    print(f"  {what:<44s} {t_s * 1e6:10.1f} us per parse{ratio}")


def bench_mraw(cihx, repeats, rng):
    pyMRAW = _optional("pyMRAW")
    h = read_cih_header(cihx)
    n = h.n_frames
    print(f"{cihx.with_suffix('.mraw').name}: {n} frames {h.width}x{h.height}, {h.color_bit} bit")
    t_hdr = best_time_s(lambda: read_cih_header(cihx), repeats)
    t_ref_hdr = best_time_s(lambda: pyMRAW.get_cih(str(cihx)), repeats) if pyMRAW else None
    if pyMRAW:
        _header_row("header: pyMRAW.get_cih (reference)", t_ref_hdr)
    _header_row("header: mdh read_cih_header", t_hdr, t_ref_hdr)
    t_ref = None
    if pyMRAW:
        pyMRAW.load_video(str(cihx))  # numba compile / cache load outside the timing
        t_ref = best_time_s(lambda: np.asarray(pyMRAW.load_video(str(cihx))[0]), repeats)
        _row("frames: pyMRAW.load_video, whole file (ref)", n, t_ref)
    _row("frames: mdh open + read every frame", n, best_time_s(lambda: _mdh_all_frames(cihx), repeats), t_ref)
    order = rng.integers(0, n, size=RANDOM_READS)
    _row("frames: mdh read, random order, open reader", RANDOM_READS, _mdh_random(cihx, order, repeats),
         None if t_ref is None else t_ref * RANDOM_READS / n)


def bench_cine(path, repeats):
    raw = _optional("pycine.raw")
    pfile = _optional("pycine.file")
    h = read_cine_header(path)
    n = h.image_count
    print(f"{path.name}: {n} frame(s) {h.width}x{h.height}, encoding {h.encoding}")
    t_hdr = best_time_s(lambda: read_cine_header(path), repeats)
    t_ref_hdr = best_time_s(lambda: pfile.read_header(str(path)), repeats) if pfile else None
    if pfile:
        _header_row("header: pycine.file.read_header (reference)", t_ref_hdr)
    _header_row("header: mdh read_cine_header", t_hdr, t_ref_hdr)
    t_ref = None
    if raw:
        t_ref = best_time_s(lambda: list(raw.read_frames(str(path))[0]), repeats)
        _row("frames: pycine.raw.read_frames (reference)", n, t_ref)
    _row("frames: mdh open + read every frame", n, best_time_s(lambda: _mdh_all_frames(path), repeats), t_ref)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=15, help="timed runs per figure (best is kept)")
    args = ap.parse_args(argv)
    print(f"bench_video {datetime.date.today()}  python {platform.python_version()}  numpy {np.__version__}  "
          f"best of {args.repeats}")
    rng = np.random.default_rng(0)
    for name in MRAW_FILES:
        bench_mraw(RAW_DIR / name, args.repeats, rng)
    for name in CINE_FILES:
        bench_cine(RAW_DIR / name, args.repeats)


if __name__ == "__main__":
    main()
