"""Benchmark ``mdh batch run`` (Ray, local) against running the same cases one after another.

Baseline: ``mdh_core.pipeline.run.run_case`` on each case in turn in one process (what ``for c in ...;
mdh run`` does, minus the interpreter start-ups, so the baseline is favoured). Batch: the same
cases through :func:`mdh_core.batch.batch_run` with an in-process local Ray, measured twice:
including Ray's start-up (a cold ``mdh batch run``) and with Ray already up (the steady state
of a long batch). Every case is a tiny numpy-rendered video case (one camera, 640 x 512 px).

Usage: python scripts/bench_batch.py [--cases 8] [--frames 40] [--num-cpus 2]
"""

import argparse
import contextlib
import io
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mdh_core.batch import batch_run  # noqa: E402
from mdh_core.pipeline.run import run_case  # noqa: E402
from synthetic.fastcase import SynthSpec, make_case  # noqa: E402


def _warm():
    """Import what a case task needs (a cold worker spends seconds on it)."""
    import mdh_core.distance.engine  # noqa: F401
    import mdh_core.show.pictures  # noqa: F401
    import mdh_core.pipeline.run  # noqa: F401
    import mdh_core.track.stage  # noqa: F401
    time.sleep(0.5)   # keep both workers busy so each one warms up


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=8)
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--num-cpus", type=int, default=os.cpu_count() or 1)
    args = ap.parse_args()
    root = Path(tempfile.mkdtemp(prefix="bench_batch_"))
    try:
        cases = [make_case(SynthSpec(video=True, image_size=(640, 512), focal_px=1000.0, n_frames=args.frames,
                                     n_cameras=1, seed=s), root / "cases" / f"c{s}")
                 for s in range(args.cases)]
        print(f"load average before: {os.getloadavg()[0]:.2f}")
        print(f"{len(cases)} cases: 1 camera, 640x512 px, {args.frames} frames; {os.cpu_count()} cores, "
              f"Ray with {args.num_cpus} CPUs")

        t0 = time.perf_counter()
        seq_failed = 0
        for c in cases:
            try:
                with contextlib.redirect_stdout(io.StringIO()):
                    run_case(c, root / "seq" / c.parent.name, log=lambda m: None)
            except Exception:  # noqa: BLE001 - counted, as the batch counts them
                seq_failed += 1
        t_seq = time.perf_counter() - t0

        t0 = time.perf_counter()
        res = batch_run(cases, root / "batch_cold", num_cpus=args.num_cpus, log=None)
        t_cold = time.perf_counter() - t0

        import ray
        from mdh_core.batch.cluster import LOCAL_WORKER_NICENESS
        ray.init(address="local", num_cpus=args.num_cpus, include_dashboard=False, log_to_driver=False,
                 logging_level="ERROR", _system_config={"worker_niceness": LOCAL_WORKER_NICENESS})
        try:
            ray.get([ray.remote(_warm).remote() for _ in range(args.num_cpus)])  # workers with imports done
            t0 = time.perf_counter()
            res_w = batch_run(cases, root / "batch_warm", log=None)
            t_warm = time.perf_counter() - t0
        finally:
            ray.shutdown()
        t0 = time.perf_counter()
        res_r = batch_run(cases, root / "batch_warm", log=None)
        t_resume = time.perf_counter() - t0

        print(f"one after another (run_case loop)   {t_seq:7.2f} s  ({seq_failed} failed)")
        print(f"mdh batch run, cold (Ray start-up)  {t_cold:7.2f} s  ({len(res['failed'])} failed)  "
              f"speed-up {t_seq / t_cold:.2f}x")
        print(f"mdh batch run, Ray already up       {t_warm:7.2f} s  ({len(res_w['failed'])} failed)  "
              f"speed-up {t_seq / t_warm:.2f}x")
        print(f"load average after: {os.getloadavg()[0]:.2f} (other processes on the machine slow every line)")
        print(f"re-run (resume, all up to date)     {t_resume:7.2f} s  ({res_r['ran']} run, {res_r['reused']} reused)")
    finally:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
