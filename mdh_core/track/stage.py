"""The tracking stage: every seeded target of every camera of a case -> :class:`Tracks`.

:func:`track_case` is :func:`seed_case` (read the case's seeds, seed the targets in each
camera's video: :mod:`mdh_core.track.seeding`) then :func:`track_seeded_case` (track them:
:mod:`mdh_core.track.loop`, in worker processes for large jobs: :mod:`mdh_core.track.workers`)
and returns the rows. Nothing is written and
nothing printed: ``mdh track`` writes ``tracks.csv``; problems that do not stop the stage
(a camera without seeds, a seed that cannot be measured) are reported by ``warnings.warn``.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from functools import partial

from mdh_core.errors import MdhInputError
from mdh_core.io.tables import Tracks, read_tracks
from mdh_core.io.video import open_video
from mdh_core.track.acquire import case_geometry
from mdh_core.track.detectors import ALGORITHMS
from mdh_core.track.loop import concat_tracks
from mdh_core.track.options import TrackOptions, resolve_options
from mdh_core.track.reseed import camera_seed_generations, seed_generations
from mdh_core.track.workers import prestarted_workers, run_jobs


@dataclass(frozen=True)
class SeededCase:
    """A case's targets seeded in every camera that has seeds, ready to track.

    Attributes
    ----------
    algorithm : str
        One of ``detectors.ALGORITHMS``.
    options : TrackOptions
        The case's resolved ``[tracking]`` options.
    jobs : tuple of (str, callable, int, list of SeededTarget)
        Per camera with seeds: camera id, ``open_reader()`` (picklable), number of frames, its
        seeded targets (empty when every seed of the camera failed), as
        :func:`mdh_core.track.workers.run_jobs` takes them.
    seeds : Tracks
        The seeds file's rows, as read.
    geometry : dict str -> CameraGeometry, optional
        Per camera, what the acquisition from the geometry needs
        (:mod:`mdh_core.track.acquire`); None: no such acquisition.
    """

    algorithm: str
    options: TrackOptions
    jobs: tuple
    seeds: Tracks
    geometry: dict | None = None

    @property
    def n_frames(self) -> dict:
        """Frames of each seeded camera's video: camera id -> int."""
        return {cam_id: n for cam_id, _, n, _ in self.jobs}

    @property
    def n_targets(self) -> int:
        """Seeded targets, summed over the cameras (a re-seeded target counts once)."""
        return sum(len({s.target for s in seeded}) for *_, seeded in self.jobs)


def seed_case(case, algorithm=None) -> SeededCase:
    """Read a case's seeds and seed every target in every camera (step 1 of :func:`track_case`).

    Parameters
    ----------
    case : mdh_core.io.case.Case
        Loaded with its videos (``load_case(path, need_videos=True)``); its ``[tracking]``
        table gives ``algorithm``, ``seeds`` and the options (:mod:`mdh_core.track.options`).
    algorithm : str, optional
        One of ``detectors.ALGORITHMS``; overrides the case's algorithm.

    Returns
    -------
    SeededCase

    Raises
    ------
    MdhInputError
        Unknown algorithm, missing seeds, a seeded camera without video, bad options; seeds
        outside the image/video or on no target with ``on_seed_failure = "error"`` (default:
        skipped with a warning; an error only when no seed at all can be measured).
    """
    algorithm = algorithm or case.tracking.algorithm
    if algorithm not in ALGORITHMS:
        raise MdhInputError(f"tracking algorithm {algorithm!r} is unknown; use one of {', '.join(ALGORITHMS)}")
    if case.tracking.seeds is None:
        raise MdhInputError(f"{case.path}: [tracking] has no seeds file (seeds = \"seeds.csv\")")
    opts = resolve_options(case.tracking.options, f"{case.path}: [tracking]")
    seeds = read_tracks(case.tracking.seeds, cameras=list(case.cameras), targets=case.all_target_ids())
    if len(seeds) == 0:
        raise MdhInputError(f"{case.tracking.seeds}: no seed rows")
    owners = case.target_owner()
    jobs = []
    for cam_id, spec in case.cameras.items():
        if not (seeds.camera == cam_id).any():
            warnings.warn(f"camera {cam_id!r} has no seeds in {case.tracking.seeds}; it is not tracked")
            continue
        cam_seeds = camera_seed_generations(seeds, cam_id)
        if spec.video is None:
            raise MdhInputError(f"{case.path}: camera {cam_id!r} has seeds but no video")
        reader = open_video(spec.video)
        try:
            cal_size = tuple(getattr(spec.calibration, "image_size", reader.image_size))
            if tuple(reader.image_size) != cal_size:
                warnings.warn(f"camera {cam_id!r}: video {spec.video} is {reader.image_size[0]}x{reader.image_size[1]} "
                              f"but its calibration says {cal_size[0]}x{cal_size[1]}")
            seeded = seed_generations(reader, cam_seeds, algorithm, opts,
                                      where=f"{case.tracking.seeds}: camera {cam_id!r}, ", owners=owners)
            jobs.append((cam_id, partial(open_video, spec.video), len(reader), seeded))
        finally:
            reader.close()
    if not any(seeded for *_, seeded in jobs):
        raise MdhInputError(f"{case.tracking.seeds}: no seed could be measured in any camera (see the warnings)")
    geometry = case_geometry(case, [cam_id for cam_id, *_ in jobs])
    return SeededCase(algorithm, opts, tuple(jobs), seeds, geometry)


def track_seeded_case(seeded_case, progress=None, report=None, shutter_report=None, pool=None) -> Tracks:
    """Track the seeded targets of a case (step 2 of :func:`track_case`).

    Parameters
    ----------
    seeded_case : SeededCase
        From :func:`seed_case`.
    progress : callable, optional
        ``progress(iterable, total=, desc=)`` wrapping the frame loop (the CLI's progress bar).
    report : list, optional
        Receives one dict ``{"camera", "target", "from_frame", "to_frame", "reason"}`` per range
        of frames in which a seeded target has no row (:func:`tracking_report` groups them).
    shutter_report : list, optional
        Receives the shutter fraction used per camera and group of targets (the option, or its
        estimate with ``shutter_fraction = "auto"``; :func:`mdh_core.track.loop.track_seeded`).
    pool : WorkerPool, optional
        Worker processes started before the seeding
        (:func:`mdh_core.track.workers.prestarted_workers`), used if the jobs run in workers.

    Returns
    -------
    Tracks
        As :func:`track_case`.
    """
    return concat_tracks(run_jobs(list(seeded_case.jobs), seeded_case.algorithm, seeded_case.options, progress,
                                  report=report, geometry=seeded_case.geometry, shutter_report=shutter_report,
                                  pool=pool))


def tracking_report(ranges, shutter=None, algorithm=None) -> dict:
    """The ranges of frames without rows, grouped as ``tracking_report.json`` stores them.

    Parameters
    ----------
    ranges : list of dict
        ``{"camera", "target", "from_frame", "to_frame", "reason"}``, as
        :func:`track_seeded_case` reports them.
    shutter : list of dict, optional
        The shutter fractions used (``shutter_report`` of :func:`track_seeded_case`).
    algorithm : str, optional
        The tracking algorithm used (``SeededCase.algorithm``: the case's, or the one a command
        line gave instead), stored as ``"algorithm"`` so that ``mdh validate`` names it.

    Returns
    -------
    dict
        ``{"cameras": {camera: {target: [{"from_frame", "to_frame", "reason"}, ...]}}}``, frames
        in order; cameras and targets sorted. With ``shutter``, also ``{"shutter_fraction":
        {camera: [{"targets", "setting", "value", "from_frame", "samples"}, ...]}}``, one entry
        per group of targets tracked together (one, unless the tracking was split over workers).
    """
    cams = {}
    for r in sorted(ranges, key=lambda r: (r["camera"], r["target"], r["from_frame"])):
        cams.setdefault(r["camera"], {}).setdefault(r["target"], []).append(
            {"from_frame": int(r["from_frame"]), "to_frame": int(r["to_frame"]), "reason": r["reason"]})
    out = {"cameras": cams}
    if algorithm is not None:
        out["algorithm"] = str(algorithm)
    if shutter is not None:
        used = {}
        for g in sorted(shutter, key=lambda g: (g["camera"], g["targets"])):
            used.setdefault(g["camera"], []).append({k: g[k] for k in ("targets", "setting", "value", "from_frame",
                                                                        "samples")})
        out["shutter_fraction"] = used
    return out


def shutter_summary(shutter):
    """Per camera, the shutter fraction its targets were tracked with (``summary.json``).

    Returns
    -------
    dict camera -> {"setting", "value"}
        ``value``: the fraction used (a number), None for ``"auto"`` that could not be estimated
        (no blur model used), or a list per group of targets when the groups differ
        (:func:`tracking_report` has the details).
    """
    out = {}
    for g in shutter:
        out.setdefault(g["camera"], []).append(g)
    res = {}
    for cam, groups in sorted(out.items()):
        values = [g["value"] for g in sorted(groups, key=lambda g: g["targets"])]
        res[cam] = {"setting": groups[0]["setting"],
                    "value": values[0] if len(set(values)) == 1 else values}
    return res


def write_tracking_report(path, ranges, shutter=None, algorithm=None):
    """Write :func:`tracking_report` of ``ranges`` (``shutter``, ``algorithm``) as JSON to ``path`` (atomically)."""
    import json

    from mdh_core.io.tables import atomic_write

    with atomic_write(path) as f:
        json.dump(tracking_report(ranges, shutter, algorithm), f, indent=1)
        f.write("\n")


def track_case(case, algorithm=None, progress=None) -> Tracks:
    """Track every seeded target of every camera of a case (the ``mdh track`` stage).

    :func:`seed_case` then :func:`track_seeded_case`.

    Parameters
    ----------
    case : mdh_core.io.case.Case
        Loaded with its videos (``load_case(path, need_videos=True)``).
    algorithm : str, optional
        One of ``detectors.ALGORITHMS``; overrides the case's algorithm.
    progress : callable, optional
        ``progress(iterable, total=, desc=)`` wrapping the frame loop (the CLI's progress bar).

    Returns
    -------
    Tracks
        Rows ``frame, camera, target, u, v, quality`` (u, v in px), one per measured target
        and frame, seed frames included; none while a target is lost. Unsorted
        (``write_tracks`` sorts).

    Raises
    ------
    MdhInputError
        As :func:`seed_case`.
    """
    with prestarted_workers(case) as pool:     # their start overlaps the seeding
        return track_seeded_case(seed_case(case, algorithm), progress, pool=pool)
