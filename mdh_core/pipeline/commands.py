"""The file-level verbs ``mdh solve`` and ``mdh distance``: read the inputs, run a stage, write the
contract files. The CLI (:mod:`mdh_core.cli`) parses arguments and prints; ``mdh run`` is
:func:`mdh_core.pipeline.run.run_case`."""

from mdh_core.pipeline import outputs


def solve_command(case_path, tracks_path, out_dir, cfc=None, method=None, estimator="joint",
                  static_frames=None, smooth=False, progress=None, camera_model=None):
    """``mdh solve CASE --tracks TRACKS --out DIR``.

    Parameters
    ----------
    case_path, tracks_path, out_dir : path-like
        The output folder is created if needed.
    cfc : float, optional
        Also write ``poses_cfc<CLASS>.csv``.
    method, estimator, static_frames, smooth, progress, camera_model
        As :func:`mdh_core.solve.solver.solve_case`.

    Returns
    -------
    solution : mdh_core.solve.solver.SolveResult
    names : list of str
        The files written in ``out_dir``.
    """
    from mdh_core.io.case import load_case
    from mdh_core.io.tables import read_tracks
    from mdh_core.pipeline.checks import (
        check_cfc,
        check_out_path,
        check_solve_inputs,
        output_folder,
    )
    from mdh_core.solve.solver import solve_case

    check_out_path(out_dir)
    case = load_case(case_path)
    check_cfc(cfc, case.fps)
    tracks = read_tracks(tracks_path, cameras=list(case.cameras), targets=case.all_target_ids())
    check_solve_inputs(case, tracks)
    with output_folder(out_dir) as out:
        solution = solve_case(case, tracks, method=method, estimator=estimator, static_frames=static_frames,
                              progress=progress, smooth=smooth, camera_model=camera_model)
        return solution, outputs.write_solution(out, solution, cfc)


def distance_command(case_path, poses_path, out_dir, mode="exact", progress=None, cfc=None, plotter=None):
    """``mdh distance CASE --poses POSES --out DIR``.

    Loads the case's body and object meshes (mm), computes every (body, object) distance for
    every frame with a pose, and writes ``DIR/distances.csv`` (contract table, closest points
    in ``car``) and ``DIR/min_distance.png`` (distance against time per pair, gaps where a
    frame has no pose, the minimum marked). ``time_ms`` follows the case:
    ``first_frame_time_ms + frame * 1000 / fps``.

    Parameters
    ----------
    case_path, poses_path, out_dir : path-like
    mode : {"exact", "vertices"}
    progress : callable(n_done, n_total), optional
        Called after each frame of each body.
    cfc : float, optional
        Also write ``distances_cfc<CLASS>.csv`` and ``min_distance_cfc<CLASS>.png`` with the
        distance series CFC-filtered; the unfiltered outputs are always written.
    plotter : mdh_core.show.plotproc.PlotProcess, optional
        Draws the graphs; default: one started here, first, while this process is small (it
        imports matplotlib on the other core while the meshes load and the BVHs are built).

    Returns
    -------
    mdh_core.io.tables.DistanceRows
        The rows written (unfiltered).

    Raises
    ------
    MdhInputError
        Bad case, meshes or poses; no body with a mesh and a pose; no objects; unknown mode.
    """
    from mdh_core.show.plotproc import PlotProcess

    if plotter is None:
        with PlotProcess() as plotter:
            return distance_command(case_path, poses_path, out_dir, mode, progress, cfc, plotter)
    from mdh_core.distance.stage import distance_case, distance_sigmas_mm
    from mdh_core.io.case import load_case
    from mdh_core.io.tables import read_poses
    from mdh_core.pipeline.checks import (
        check_cfc,
        check_meshes,
        check_out_path,
        output_folder,
    )

    check_out_path(out_dir)
    case = load_case(case_path, need_meshes=True)
    check_cfc(cfc, case.fps)
    poses = read_poses(poses_path)
    check_meshes(case)
    with output_folder(out_dir) as out:
        rows = distance_case(case, poses, mode=mode, progress=progress, poses_source=str(poses_path))
        # the band from the poses' sigma_mm column (poses.csv carries no full covariance)
        outputs.write_distance_outputs(out, case, rows, plotter, mode=mode, cfc=cfc,
                                       sigma_mm=distance_sigmas_mm(rows, poses))
    return rows
