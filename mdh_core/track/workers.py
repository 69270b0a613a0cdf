"""Tracking jobs in worker processes: targets split into groups, progress handed back.

Large jobs are split over ``workers`` processes (by camera, then by groups of targets: whole
owners when there are enough of them, so the neighbour prediction sees the same neighbours and
the rows equal a single process's). Never more processes than the usable cores
(:func:`mdh_core.cpus.usable_cpus`, capped by ``MDH_MAX_WORKERS``).
"""

from __future__ import annotations

import contextlib
import queue
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import replace

from mdh_core.track.loop import track_seeded
from mdh_core.track.options import resolve_options

#: Below this many measurements in all, no worker processes are started: a spawned worker
#: costs 1-2 s to start (imports), and one process already measures ~4000/s with
#: correlation_advanced while its reader thread decodes on the other core. Splitting one
#: camera's targets over processes decodes that video once per process, so it pays only when
#: measuring costs more than decoding (many targets, raw .cine/.mraw video).
PARALLEL_MIN_MEASUREMENTS = 30000
#: Worker processes report progress every this many frames.
PROGRESS_CHUNK_FRAMES = 20


_PROGRESS_QUEUE = None


def _worker_init(q):
    global _PROGRESS_QUEUE
    _PROGRESS_QUEUE = q
    from mdh_core.procs import die_with_parent

    die_with_parent()  # a kill -9 of mdh takes its tracking workers along (issue 17)


def _queue_progress(it, total=None, desc=None):
    """Progress callable of worker processes: reports frame counts to the parent's queue."""
    n = 0
    for x in it:
        yield x
        n += 1
        if n == PROGRESS_CHUNK_FRAMES:
            _PROGRESS_QUEUE.put(n)
            n = 0
    if n:
        _PROGRESS_QUEUE.put(n)


def _warm():
    """Nothing: a task that makes a worker process start (and import mdh) now."""
    return None


class WorkerPool:
    """Tracking worker processes (spawned) and their progress queue.

    Started by :func:`prestarted_workers` before the seeding, so that the workers' start (1-2 s
    of imports each) overlaps it; :func:`run_jobs` starts its own otherwise.

    Parameters
    ----------
    n_workers : int
        Processes, at least 1.
    warm : bool
        Start every process now (one empty task each), not at the first job.
    """

    def __init__(self, n_workers, warm=False):
        import multiprocessing as mp

        ctx = mp.get_context("spawn")     # fork is unsafe with OpenCV's and tqdm's threads
        self.n_workers = int(n_workers)
        self.queue = ctx.Queue()
        self.executor = ProcessPoolExecutor(max_workers=self.n_workers, mp_context=ctx, initializer=_worker_init,
                                            initargs=(self.queue,))
        if warm:
            for _ in range(self.n_workers):
                self.executor.submit(_warm)

    def close(self):
        """Wait for the running jobs and end the processes."""
        self.executor.shutdown(wait=True, cancel_futures=True)


def expected_work(case):
    """(usable worker processes, measurements expected) of tracking ``case``: seeds per camera
    times its frames, before seeding (an upper bound: seeds that fail are not tracked).

    Returns
    -------
    (int, int)
        (0, 0) when the case's tracking inputs are not readable (:func:`mdh_core.track.stage.seed_case`
        reports why).
    """
    from mdh_core.cpus import usable_cpus
    from mdh_core.errors import MdhInputError
    from mdh_core.io.tables import read_tracks
    from mdh_core.io.video import open_video

    try:
        opts = resolve_options(case.tracking.options, f"{case.path}: [tracking]")
        seeds = read_tracks(case.tracking.seeds, cameras=list(case.cameras), targets=case.all_target_ids())
        work = 0
        for cam_id, spec in case.cameras.items():
            n_targets = len(set(seeds.target[seeds.camera == cam_id]))
            if n_targets and spec.video is not None:
                with open_video(spec.video) as r:
                    work += n_targets * len(r)
    except (MdhInputError, OSError, TypeError, ValueError):
        return 0, 0
    return min(opts.workers, usable_cpus()), work


@contextlib.contextmanager
def prestarted_workers(case):
    """The tracking workers of ``case``, started now when :func:`run_jobs` will want them.

    Yields
    ------
    WorkerPool or None
        Pass it to :func:`run_jobs` (``pool=``; :func:`mdh_core.track.stage.track_seeded_case`);
        None when the tracking will run in this process (one core, a small job). Closed on exit.
    """
    n, work = expected_work(case)
    pool = WorkerPool(n, warm=True) if n > 1 and work >= PARALLEL_MIN_MEASUREMENTS else None
    try:
        yield pool
    finally:
        if pool is not None:
            pool.close()


def _run_job(open_reader, seeded, algorithm, options, camera_id, geometry=None):
    reader = open_reader()
    report, shutter = [], []
    try:
        tracks = track_seeded(reader, seeded, algorithm, options, camera_id,
                              progress=_queue_progress if _PROGRESS_QUEUE is not None else None, report=report,
                              geometry=geometry, shutter_report=shutter)
        return tracks, report, shutter
    finally:
        reader.close()


def split_targets(seeded, n_groups):
    """Split targets into ``n_groups`` groups of similar size.

    With at least ``n_groups`` known owners, whole owners go to one group each (largest owner
    first into the smallest group), so every target keeps all its neighbours for the
    neighbour prediction and the rows equal a single process's. Otherwise round robin by target
    (in seed order; all seeds of a re-seeded target go to the same group).

    Parameters
    ----------
    seeded : list of SeededTarget
    n_groups : int
        Wanted number of groups (at most one per target are made, at least 1).

    Returns
    -------
    list of list of SeededTarget
    """
    n_groups = max(1, min(n_groups, len(seeded)))
    by_owner = {}
    for s in seeded:
        by_owner.setdefault(s.owner, []).append(s)
    if n_groups == 1 or None in by_owner or len(by_owner) < n_groups:
        # round robin by target: a re-seeded target's seeds stay in one group (one track)
        by_target = {}
        for s in seeded:
            by_target.setdefault(s.target, []).append(s)
        n_groups = min(n_groups, len(by_target))
        targets = list(by_target)
        return [[s for t in targets[g::n_groups] for s in by_target[t]] for g in range(n_groups)]
    groups = [[] for _ in range(n_groups)]
    for members in sorted(by_owner.values(), key=len, reverse=True):
        min(groups, key=len).extend(members)
    return groups


def group_geometry(geometry, groups):
    """The acquisition geometry of each group of a camera's targets (:func:`split_targets`).

    Each owner's targets are acquired by one group only: the first that tracks any of its
    seeded targets (so no target is acquired twice).

    Parameters
    ----------
    geometry : CameraGeometry or None
    groups : list of list of SeededTarget

    Returns
    -------
    list of (CameraGeometry or None), one per group
    """
    if geometry is None:
        return [None] * len(groups)
    taken = set()
    out = []
    for g in groups:
        mine = {}
        for s in g:
            if s.owner in geometry.owners and s.owner not in taken:
                mine[s.owner] = geometry.owners[s.owner]
        taken.update(mine)
        out.append(replace(geometry, owners=mine) if mine else None)
    return out


def run_jobs(jobs, algorithm, options, progress=None, report=None, geometry=None, shutter_report=None, pool=None):
    """Track several (camera, video, seeded targets) jobs, in worker processes if worth it.

    Parameters
    ----------
    jobs : list of (camera_id, open_reader, n_frames, list of SeededTarget)
        ``open_reader()`` returns the camera's VideoReader; it must be picklable (e.g.
        ``functools.partial(mdh_core.io.video.open_video, path)``) to run in worker processes.
    algorithm : str
    options : TrackOptions
    progress : callable, optional
    report : list, optional
        Receives the ranges of frames without rows, with their reasons (see
        :func:`mdh_core.track.loop.track_seeded`).
    geometry : dict str -> CameraGeometry, optional
        Per camera id, for the acquisition from the geometry (:mod:`mdh_core.track.acquire`).
    shutter_report : list, optional
        Receives the shutter fraction each group of targets was tracked with (one dict per job
        group, see :func:`mdh_core.track.loop.track_seeded`).
    pool : WorkerPool, optional
        Worker processes already started (:func:`prestarted_workers`), used when the jobs are
        run in workers (else started here); not closed here.

    Returns
    -------
    list of Tracks
        One per job group (a camera's targets may be split over several groups).
    """
    opts = resolve_options(options)
    from mdh_core.cpus import usable_cpus

    # never more processes than the cores this process may use (MDH_MAX_WORKERS: mdh batch's
    # --task-cpus), whatever the case asks for
    opts = replace(opts, workers=min(opts.workers, usable_cpus()))
    work = sum(n * len(s) for _, _, n, s in jobs)
    total_frames = 0
    tasks = []
    n_cams = max(1, len(jobs))
    for cam, open_reader, n, seeded in jobs:
        groups = split_targets(seeded, max(1, opts.workers // n_cams)) if opts.workers > 1 else [seeded]
        for g, geo in zip(groups, group_geometry((geometry or {}).get(cam), groups)):
            tasks.append((open_reader, g, cam, geo))
            total_frames += n - min((s.frame0 for s in g), default=n)
    if opts.workers <= 1 or len(tasks) <= 1 or work < PARALLEL_MIN_MEASUREMENTS:
        out = []
        for cam, open_reader, n, seeded in jobs:
            reader = open_reader()
            try:
                out.append(track_seeded(reader, seeded, algorithm, opts, cam, progress, report=report,
                                        geometry=(geometry or {}).get(cam), shutter_report=shutter_report))
            finally:
                reader.close()
        return out
    own = pool is None
    if own:
        pool = WorkerPool(min(opts.workers, len(tasks)))
    try:
        ex, q = pool.executor, pool.queue
        futures = [ex.submit(_run_job, opener, g, algorithm, opts, cam, geo) for opener, g, cam, geo in tasks]

        def ticks():
            pending = set(futures)
            while pending:
                try:
                    n = q.get(timeout=0.2)
                    for _ in range(n):
                        yield None
                except queue.Empty:
                    pass
                done, pending = wait(pending, timeout=0, return_when=FIRST_COMPLETED)
                for f in done:
                    f.result()          # re-raise a worker's error at once
        it = ticks()
        if progress is not None:
            it = progress(it, total=total_frames, desc="track")
        for _ in it:
            pass
        results = [f.result() for f in futures]
        if report is not None:
            for _, part, _ in results:
                report.extend(part)
        if shutter_report is not None:
            for _, _, part in results:
                shutter_report.extend(part)
        return [tracks for tracks, _, _ in results]
    finally:
        if own:
            pool.close()
