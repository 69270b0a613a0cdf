"""``mdh run``: the whole case in memory, track -> solve -> distance -> pictures, with ``summary.json``.

The case is parsed once; each stage takes the previous stage's objects, and each output file is
written once (:mod:`mdh_core.pipeline.outputs`). ``mdh batch run --from-tracks`` is the same run
from given 2-D tracks: no tracking, no pictures.
"""

import json
import time
from pathlib import Path

import numpy as np

from mdh_core.errors import MdhError, MdhInputError
from mdh_core.pipeline import outputs
from mdh_core.pipeline.summary import bodies_summary, given_tracks_summary, objects_summary, tracking_summary


#: The ``overlay.mp4`` frame at the first body's smallest distance, as PNG (for ``mdh report``).
OVERLAY_STILL = "overlay_min_distance.png"


def _quiet(message):
    """The default ``log``: library code does not print."""


def run_case(case_path, out_dir, cfc=None, smooth=False, progress=None, pictures=True, log=_quiet,
             isomme_test=None, tracks_path=None, camera_model=None, heatmap=True):
    """Run every stage of a case and write all outputs into ``out_dir``.

    Parameters
    ----------
    case_path : path-like
        The case TOML.
    out_dir : path-like
        Created if needed.
    cfc : float, optional
        Also write CFC-filtered poses and distances; the kinematics use this class (default 180).
    smooth : bool
        RTS-smooth the poses (see ``mdh solve --smooth``).
    progress : callable, optional
        ``progress(iterable, total=, desc=)`` wrapper (a progress bar) for the per-frame stages.
    pictures : bool
        Write ``animation.gif`` and ``overlay.mp4``.
    log : callable(str), optional
        Receives one line per stage (the CLI prints them); default: nothing.
    isomme_test : str, optional
        Also export head kinematics and distances as the ISO-MME test ``out_dir/isomme/<test>``.
    camera_model : {"per_frame", "smooth"}, optional
        Dynamic cameras per frame, or on a fitted motion model (see ``mdh solve --camera-model``);
        default: the case's ``[solve] camera_model``.
    heatmap : bool
        Write the first body's per-vertex distances, ``<body>_vertex_distance.npz``
        (:mod:`mdh_core.pipeline.heatmap`), which ``animation.gif`` and ``mdh blender`` colour the head with.
    tracks_path : path-like, optional
        Solve from these 2-D tracks instead of tracking the videos (``mdh batch run --from-tracks``):
        the tracks are copied to ``tracks.csv``; no kinematics, ISO-MME or pictures.

    Returns
    -------
    summary : dict (also written as ``summary.json``)
    """
    from mdh_core.io.case import load_case
    from mdh_core.io.tables import read_tracks
    from mdh_core.pipeline.checks import (
        check_bodies_solvable,
        check_cfc,
        check_isomme_test,
        check_meshes,
        check_out_path,
        check_tracks_in_images,
        output_folder,
    )

    from_tracks = tracks_path is not None
    check_out_path(out_dir)
    check_isomme_test(isomme_test)
    case = load_case(case_path, need_videos=not from_tracks, need_meshes=True)
    check_cfc(cfc, case.fps)
    check_bodies_solvable(case)
    if from_tracks:
        tracks_path = Path(tracks_path)
        if not tracks_path.is_file():
            raise MdhInputError(f"{tracks_path}: tracks file not found (--from-tracks reads the case's tracks)")
        tracks = read_tracks(tracks_path, cameras=list(case.cameras), targets=case.all_target_ids())
        check_tracks_in_images(case, tracks)
    check_meshes(case)
    with output_folder(out_dir) as out:
        return _run(case, out, from_tracks, tracks if from_tracks else None, cfc, smooth, progress, pictures,
                    log, isomme_test, camera_model, heatmap)


def _run(case, out, from_tracks, tracks, cfc, smooth, progress, pictures, log, isomme_test, camera_model,
         heatmap=True):
    """:func:`run_case` once its inputs are checked and ``out`` is locked."""
    from mdh_core.distance.stage import distance_case, distance_sigmas_mm
    from mdh_core.io.corrections import format_corrections
    from mdh_core.io.tables import atomic_write, write_tracks
    from mdh_core.show.plotproc import PlotProcess
    from mdh_core.solve.solver import solve_case

    timings = {}
    t0 = time.perf_counter()
    if from_tracks:
        log("1/2 solving camera orientations and body poses from existing tracks")
        write_tracks(out / "tracks.csv", tracks)
    else:
        from mdh_core.pipeline.summary import format_tracking
        from mdh_core.track.stage import seed_case, track_seeded_case, write_tracking_report
        from mdh_core.track.workers import prestarted_workers

        log("1/4 tracking targets")
        with prestarted_workers(case) as pool:     # the workers start while the seeding runs
            seeded = seed_case(case)
            t_track = time.perf_counter()
            lost_ranges, shutter_used = [], []
            tracks = track_seeded_case(seeded, progress=progress, report=lost_ranges, shutter_report=shutter_used,
                                       pool=pool)
            track_s = time.perf_counter() - t_track
        write_tracks(out / "tracks.csv", tracks)
        write_tracking_report(out / "tracking_report.json", lost_ranges, shutter_used,
                              algorithm=seeded.algorithm)
        log(format_tracking(seeded, len(tracks), track_s, time.perf_counter() - t0))
        timings["track_s"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        log("2/4 solving camera orientations and head poses")
    # tracks.csv stays what the tracker measured; the case's corrections are applied by solve_case
    solution = solve_case(case, tracks, smooth=smooth, progress=progress, camera_model=camera_model,
                          n_frames=None if from_tracks else seeded.n_frames)
    if solution.corrections is not None:
        log(format_corrections(solution.corrections))
    outputs.write_solution(out, solution, cfc)
    report = None
    if not from_tracks:
        from mdh_core.track.stage import tracking_report
        report = tracking_report(lost_ranges)
    qc = outputs.write_tracking_qc(out, case, tracks, solution, report,
                                   n_frames=None if from_tracks else seeded.n_frames)
    timings["solve_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    log("2/2 minimum distances" if from_tracks else "3/4 minimum distances")
    with PlotProcess() as plotter:
        poses = outputs.stored_poses(solution.bodies)
        rows = distance_case(case, poses, poses_source=str(out / "poses.csv"))
        sigma_mm = distance_sigmas_mm(rows, poses, solution.covariances)
        outputs.write_distance_outputs(out, case, rows, plotter, cfc=cfc, sigma_mm=sigma_mm)
        outputs.plot_tracking_qc(out, case, qc, plotter)
    timings["distance_s"] = time.perf_counter() - t0
    if heatmap and not from_tracks:
        from mdh_core.pipeline.heatmap import write_run_heatmap

        t0 = time.perf_counter()
        write_run_heatmap(out, case, poses)
        timings["heatmap_s"] = time.perf_counter() - t0

    summary = {"case": str(case.path)}
    if from_tracks:
        summary["stage"] = "solve"
    summary.update({"fps": case.fps, "objects": objects_summary(rows, solution)})
    if from_tracks:
        summary["cameras"] = given_tracks_summary(tracks)
    else:
        summary["cameras"] = tracking_summary(tracks, seeded.seeds, seeded.n_frames)
        from mdh_core.track.stage import shutter_summary
        for cam, v in shutter_summary(shutter_used).items():
            if cam in summary["cameras"]:
                summary["cameras"][cam]["shutter_fraction"] = v
    summary["bodies"] = bodies_summary(solution)
    summary["corrections"] = solution.corrections
    if not from_tracks:
        summary.update(_kinematics(case, solution, rows, out, cfc, isomme_test, log))
    summary["integrity"] = solution.integrity
    summary["outlier_observations"] = solution.n_outliers
    summary["outlier_threshold_px"] = solution.outlier_px
    summary["warnings"] = solution.warnings

    if pictures and not from_tracks:
        t0 = time.perf_counter()
        log("4/4 pictures: animation.gif, overlay.mp4")
        write_pictures(case, solution, rows, out, progress=progress, qc=qc)
        timings["pictures_s"] = time.perf_counter() - t0
    summary["timings_s"] = timings
    with atomic_write(out / "summary.json") as f:
        json.dump(summary, f, indent=2)
    return summary


def _kinematics(case, solution, rows, out, cfc, isomme_test, log):
    """Head kinematics from film (CFC 180 unless another class is asked for) and the optional
    ISO-MME export; returns the summary entries. Rejected poses are left out of both (gaps);
    filled ones are used and flagged (``status``; :func:`mdh_core.crashlab.kinematics.kinematics_table`)."""
    from mdh_core.crashlab.cfc import filtered_name
    from mdh_core.crashlab.kinematics import kinematics_table, write_kinematics_csv
    from mdh_core.io.tables import status_of

    kin_cfc = 180.0 if cfc is None else cfc
    tables = []
    for b in solution.bodies:
        if len(b) >= 8:
            try:
                tables.append(kinematics_table(b.T_car_from_body, b.time_ms, b.frame, cfc=kin_cfc, body=b.name,
                                               status=status_of(b)))
            except MdhError as exc:
                log(f"kinematics of {b.name} skipped: {exc}")
    entries = {}
    if tables:
        merged = {k: np.concatenate([t[k] for t in tables]) for k in tables[0]}
        write_kinematics_csv(out / filtered_name("kinematics.csv", kin_cfc), merged)
        entries["kinematics"] = filtered_name("kinematics.csv", kin_cfc)
        if isomme_test:
            from mdh_core.crashlab.isomme import distance_channels, export_isomme, kinematics_channels

            chans = kinematics_channels(tables[0]) + distance_channels(rows, case.fps, case.first_frame_time_ms)
            export_isomme(out / "isomme", isomme_test, chans)
            entries["isomme"] = str(out / "isomme" / isomme_test)
    return entries


def _vertex_distances_if_any(out, body):
    """The body's ``<body>_vertex_distance.npz`` in ``out`` (the heat map of the pictures), or None."""
    from mdh_core.io.vertex_distance import read_vertex_distances, vertex_distance_name

    path = Path(out) / vertex_distance_name(body)
    return read_vertex_distances(path) if path.is_file() else None


def write_pictures(case, solution, distances, out_dir, progress=None, qc=None):
    """``animation.gif``, ``overlay.mp4`` and its frame at the smallest distance (:data:`OVERLAY_STILL`)
    of the case's first body, when it has poses.

    Parameters
    ----------
    case : mdh_core.io.case.Case
        With videos.
    solution : mdh_core.solve.solver.SolveResult
    distances : mdh_core.io.tables.DistanceRows
    out_dir : path-like
    progress : callable, optional
    qc : mdh_core.show.qc.TrackingQC, optional
        Draws the targets in ``overlay.mp4`` (measured, predicted, outliers, lost).

    Returns
    -------
    names : list of str
        The files written.
    """
    from mdh_core.show.pictures import write_animation, write_overlay

    from mdh_core.distance.stage import usable_rows
    from mdh_core.io.tables import DistanceRows, PoseTrack, status_of

    out = Path(out_dir)
    body = next(iter(case.bodies))
    poses = outputs.stored_poses(solution.bodies)
    if body not in poses:
        return []
    # rejected poses are left out of the pictures (CONTRACT.md)
    tr = poses[body]
    keep = status_of(tr) != "rejected"
    poses[body] = PoseTrack(tr.name, tr.frame[keep], tr.T_car_from_body[keep], tr.time_ms[keep],
                            {k: np.asarray(v)[keep] for k, v in tr.extra.items()})
    use = usable_rows(distances)
    distances = DistanceRows(*(getattr(distances, k)[use] for k in
                               ("frame", "time_ms", "body", "object", "distance_mm", "body_xyz_mm", "object_xyz_mm")),
                             status=None if distances.status is None else distances.status[use])
    if not len(poses[body]):
        return []
    heat = _vertex_distances_if_any(out, body)
    write_animation(case, body, poses[body], distances, out / "animation.gif", progress=progress, heat=heat)
    stills = {}
    m = distances.body == body
    if m.any():     # the overlay frame at the body's smallest distance, as a still for reports
        stills[int(distances.frame[m][np.argmin(distances.distance_mm[m])])] = out / OVERLAY_STILL
    write_overlay(case, body, poses[body], outputs.stored_poses(solution.cameras), distances,
                  out / "overlay.mp4", progress=progress, qc=qc, stills=stills)
    return ["animation.gif", "overlay.mp4"] + ([OVERLAY_STILL] if (out / OVERLAY_STILL).is_file() else [])
