"""The result files of a case, written from the in-memory stages.

One writer per output, shared by ``mdh solve``, ``mdh distance``, ``mdh run`` and ``mdh batch``:
``poses.csv`` / ``cameras.csv`` of a solution, ``distances.csv`` / ``min_distance.png``, and their
CFC-filtered copies. CFC filtering of results happens here and nowhere else
(:func:`cfc_filtered_poses`, :func:`cfc_filtered_distances`; kinematics filter their own
derivatives in :mod:`mdh_core.crashlab.kinematics`).
"""

from pathlib import Path

import numpy as np

from mdh_core.io.tables import PoseTrack, write_camera_poses, write_distances, write_poses
from mdh_core.geometry.transforms import quat_xyz_from_transform, transform_from_quat_xyz

#: Extra columns of ``poses.csv`` (per body and frame) and of ``cameras.csv``.
POSE_EXTRA_COLUMNS = ("rms_px", "sigma_mm", "sigma_deg", "n_obs", "status")
CAMERA_EXTRA_COLUMNS = ("rms_px",)


def as_stored(track):
    """A pose track as a reader of its file sees it.

    ``poses.csv`` holds a quaternion and a translation per row (exact decimal floats); its
    reader rebuilds ``T`` from them. The stages after the solve use this view, so that
    ``mdh run`` and ``mdh solve`` + ``mdh distance`` give byte-identical files.

    Parameters
    ----------
    track : mdh_core.io.tables.PoseTrack

    Returns
    -------
    mdh_core.io.tables.PoseTrack
        Same frames, times and extra columns; ``T`` (F, 4, 4) rebuilt from its quaternion.
    """
    q, xyz_mm = quat_xyz_from_transform(track.T_car_from_body)
    return PoseTrack(track.name, track.frame, transform_from_quat_xyz(q, xyz_mm), track.time_ms, track.extra)


def stored_poses(tracks):
    """``{name: as_stored(track)}`` of the tracks with at least one row (as a poses file reads back)."""
    return {t.name: as_stored(t) for t in tracks if len(t)}


def cfc_filtered_poses(bodies, cfc):
    """CFC-filtered copies of body pose tracks (translations directly, rotations as rotation vectors).

    Parameters
    ----------
    bodies : list of PoseTrack
    cfc : float
        Channel frequency class (Hz).

    Returns
    -------
    list of PoseTrack
        Frames the filter could produce, with the extra column ``cfc_hz``. ``rejected`` poses are
        left out before filtering (a gap: they would spread into their neighbours).
    """
    from mdh_core.crashlab.cfc import filter_poses
    from mdh_core.io.tables import status_of

    out = []
    for b in bodies:
        use = status_of(b) != "rejected"
        if not use.any():
            continue
        frame, T, t_ms = b.frame[use], b.T_car_from_body[use], b.time_ms[use]
        Tf = filter_poses(T, t_ms, cfc)
        ok = np.isfinite(Tf[:, 0, 0])
        out.append(PoseTrack(b.name, frame[ok], Tf[ok], t_ms[ok], {"cfc_hz": np.full(ok.sum(), float(cfc))}))
    return out


def cfc_filtered_distances(rows, fps, cfc):
    """CFC-filtered copy of a distances table (``distance_mm`` per (body, object) series)."""
    from mdh_core.crashlab.cfc import filter_distance_rows

    return filter_distance_rows(rows, fps, cfc)


def write_solution(out_dir, solution, cfc=None):
    """Write ``poses.csv`` and ``cameras.csv`` (contract tables with the extra columns) and, when a
    CFC class is given, ``poses_cfc<CLASS>.csv`` (the unfiltered poses are always written).

    Parameters
    ----------
    out_dir : path-like
        An existing folder.
    solution : mdh_core.solve.solver.SolveResult
    cfc : float, optional

    Returns
    -------
    names : list of str
        The files written, in ``out_dir``.
    """
    from mdh_core.crashlab.cfc import filtered_name

    out = Path(out_dir)
    write_poses(out / "poses.csv", solution.bodies, POSE_EXTRA_COLUMNS)
    write_camera_poses(out / "cameras.csv", solution.cameras, CAMERA_EXTRA_COLUMNS)
    names = ["poses.csv", "cameras.csv"]
    if cfc is not None:
        names.append(filtered_name("poses.csv", cfc))
        write_poses(out / names[-1], cfc_filtered_poses(solution.bodies, cfc), ("cfc_hz",))
    return names


def write_distance_outputs(out_dir, case, rows, plotter, mode="exact", cfc=None, sigma_mm=None):
    """Write ``distances.csv`` and ``min_distance.png`` (and, with ``cfc``, their filtered copies).

    Parameters
    ----------
    out_dir : path-like
        An existing folder.
    case : mdh_core.io.case.Case
        For the clock (``fps``) and the number of bodies with a mesh (curve labels).
    rows : mdh_core.io.tables.DistanceRows
    plotter : mdh_core.show.plotproc.PlotProcess
        Draws the graphs (a process started early, so that matplotlib imports on the other core).
    mode : {"exact", "vertices"}
        Names the method in the graph's title.
    cfc : float, optional
        Also the ``_cfc<CLASS>`` table and graph of the filtered series.
    sigma_mm : ndarray (N,), optional
        1-sigma of each row (:func:`mdh_core.distance.stage.distance_sigmas_mm`): the graphs draw
        the band ``distance +- sigma`` (the filtered graph the sigma of the same frame).

    Returns
    -------
    list of str
        ``distances.csv``, ``min_distance.png`` and the filtered pair's names, all in ``out_dir``.
    """
    from mdh_core.crashlab.cfc import filtered_name
    from mdh_core.distance.stage import distance_curves

    out = Path(out_dir)
    several = sum(b.mesh is not None for b in case.bodies.values()) > 1
    write_distances(out / "distances.csv", rows)
    title = f"Minimum distance ({'exact mesh-mesh' if mode == 'exact' else 'vertex method'})"
    plotter.plot_min_distance(distance_curves(rows, several, sigma_mm), out / "min_distance.png", title=title)
    names = ["distances.csv", "min_distance.png"]
    if cfc is not None:
        frows = cfc_filtered_distances(rows, case.fps, cfc)
        fsigma = None
        if sigma_mm is not None:
            of = {(b, o, int(f)): s for b, o, f, s in zip(rows.body, rows.object, rows.frame, sigma_mm)}
            fsigma = np.array([of.get((b, o, int(f)), np.nan) for b, o, f in zip(frows.body, frows.object, frows.frame)])
        names += [filtered_name("distances.csv", cfc), filtered_name("min_distance.png", cfc)]
        write_distances(out / names[-2], frows)
        plotter.plot_min_distance(distance_curves(frows, several, fsigma), out / names[-1],
                                  title=f"{title}, CFC {cfc:g}")
    return names


def write_tracking_qc(out_dir, case, tracks, solution, report=None, n_frames=None):
    """Write ``tracking_qc.csv`` (one row per camera and target) and return the QA data.

    Parameters
    ----------
    out_dir : path-like
        An existing folder.
    case : mdh_core.io.case.Case
    tracks : mdh_core.io.tables.Tracks
        As measured (``tracks.csv``).
    solution : mdh_core.solve.solver.SolveResult
    report : dict, optional
        ``tracking_report.json``'s content (the tracker's reasons for the frames lost).
    n_frames : dict camera -> int, optional
        Frames per video (for the corrections).

    Returns
    -------
    mdh_core.show.qc.TrackingQC
        For :func:`plot_tracking_qc` and the overlay.
    """
    from mdh_core.show.qc import qc_table, tracking_qc, write_tracking_qc as write_table

    qc = tracking_qc(case, tracks, solution, report, n_frames=n_frames)
    write_table(Path(out_dir) / "tracking_qc.csv", qc_table(qc, case))
    return qc


def qc_panels(case, qc):
    """The heat map panels of ``qc_residuals.png``, one per camera of the case with observations."""
    from mdh_core.show.qc import residual_grid

    panels = []
    for cam in case.cameras:
        targets, frames, res, state = residual_grid(qc, cam)
        if targets:
            panels.append({"camera": cam, "targets": targets, "frames": frames,
                           "time_ms": np.asarray(case.time_ms(frames), float), "residual_px": res, "state": state,
                           "outlier_px": qc.outlier_px})
    return panels


def plot_tracking_qc(out_dir, case, qc, plotter):
    """Draw ``qc_residuals.png`` (:func:`mdh_core.show.plots.plot_qc_residuals`) with ``plotter``.

    Returns
    -------
    list of str
        ``["qc_residuals.png"]``, or empty when no camera has observations.
    """
    panels = qc_panels(case, qc)
    if not panels:
        return []
    plotter.plot_qc_residuals(panels, Path(out_dir) / "qc_residuals.png")
    return ["qc_residuals.png"]
