"""The distance stage of a case: every body with a mesh and a pose against every object, per frame."""

import numpy as np

from mdh_core.distance.engine import MODES, compute_distances
from mdh_core.errors import MdhInputError
from mdh_core.io.tables import DistanceRows


def distance_case(case, poses, mode="exact", progress=None, poses_source="poses"):
    """Minimum distances of a solved case, in memory.

    Parameters
    ----------
    case : mdh_core.io.case.Case
        Loaded with ``need_meshes=True``; body meshes in each body's frame, object meshes in ``car`` (mm).
    poses : dict str -> mdh_core.io.tables.PoseTrack
        ``T_car_from_body`` per frame of each body (a body without rows, or missing, is skipped).
    mode : {"exact", "vertices"}
        Exact triangle-triangle distance, or the paper's vertex method.
    progress : callable(n_done, n_total), optional
        Called after each frame of each body.
    poses_source : str
        Where the poses come from (a file name), for error messages.

    Returns
    -------
    mdh_core.io.tables.DistanceRows
        One row per (frame, body, object); ``time_ms`` from the case's clock; closest points in ``car``;
        ``status`` the pose's (``rejected`` rows are measured too, for inspection; minima and
        pictures leave them out: :func:`usable_rows`).

    Raises
    ------
    MdhInputError
        Unknown mode, no objects, no body with a mesh, no pose rows for any body with a mesh, bad meshes.
    """
    from mdh_core.io.mesh import load_mesh_mm
    from mdh_core.io.tables import status_of

    if mode not in MODES:
        raise MdhInputError(f"distance mode {mode!r}; use one of {', '.join(MODES)}")
    if not case.objects:
        raise MdhInputError(f"{case.path}: no [objects.*] table: nothing to measure the distance to")
    bodies = [b for b in case.bodies.values() if b.mesh is not None]
    if not bodies:
        raise MdhInputError(f"{case.path}: no body has a mesh")
    posed = [b for b in bodies if b.name in poses and len(poses[b.name])]
    if not posed:
        raise MdhInputError(f"{poses_source}: no pose rows for body {bodies[0].name!r} of the case")
    objects = {name: load_mesh_mm(spec.mesh, name) for name, spec in case.objects.items()}
    parts, statuses = [], []
    for body in posed:
        track = poses[body.name]
        mesh = load_mesh_mm(body.mesh, body.name)
        parts.append(compute_distances(mesh, objects, track.frame, track.T_car_from_body, mode=mode,
                                       progress=progress, time_ms=case.time_ms(track.frame),
                                       body_name=body.name))
        st_of_frame = dict(zip(track.frame.tolist(), status_of(track)))
        statuses.append(np.array([st_of_frame.get(int(f), "ok") for f in parts[-1].frame], dtype=object))
    return DistanceRows(*(np.concatenate([getattr(p, fld) for p in parts]) for fld in
                          ("frame", "time_ms", "body", "object", "distance_mm", "body_xyz_mm", "object_xyz_mm")),
                        status=np.concatenate(statuses))


def usable_rows(rows):
    """(N,) True for distance rows whose pose is not ``rejected`` (those go into minima and pictures)."""
    from mdh_core.io.tables import status_of

    return status_of(rows) != "rejected"


def projected_sigma_mm(cov_6x6, T_car_from_body, p_body_car_mm, p_obj_car_mm):
    """First-order 1-sigma (mm) of distances from body pose covariances, vectorised.

    The distance changes with the body perturbation ``(w, v)`` (rotation about the body origin,
    origin displacement, both in ``car``) by ``n . (w x (p - t) + v)``, ``n`` the unit vector
    from the object's closest point to the body's, ``p`` the body's closest point, ``t`` the
    body origin: ``g = [(p - t) x n, n]``, ``sigma^2 = g^T C g``.

    Parameters
    ----------
    cov_6x6 : ndarray (N, 6, 6)
        Pose covariances, rotation (rad^2) then translation (mm^2), in ``car``.
    T_car_from_body : ndarray (N, 4, 4)
    p_body_car_mm, p_obj_car_mm : ndarray (N, 3)
        The closest points in ``car``, mm.

    Returns
    -------
    sigma_mm : ndarray (N,)
        NaN where the points coincide (no distance direction) or the covariance is unknown.
    """
    C = np.asarray(cov_6x6, float).reshape(-1, 6, 6)
    T = np.asarray(T_car_from_body, float).reshape(-1, 4, 4)
    p = np.asarray(p_body_car_mm, float).reshape(-1, 3)
    d = p - np.asarray(p_obj_car_mm, float).reshape(-1, 3)
    L = np.linalg.norm(d, axis=1)
    n = d / np.where(L < 1e-9, 1.0, L)[:, None]
    g = np.concatenate([np.cross(p - T[:, :3, 3], n), n], axis=1)
    var = np.einsum("ni,nij,nj->n", g, C, g)
    bad = (L < 1e-9) | ~np.isfinite(C).all(axis=(1, 2))
    return np.where(bad, np.nan, np.sqrt(np.maximum(np.nan_to_num(var), 0.0)))


def distance_sigmas_mm(rows, poses, covariances=None):
    """1-sigma (mm) of every distance row, from the pose uncertainty.

    Parameters
    ----------
    rows : mdh_core.io.tables.DistanceRows
    poses : dict str -> mdh_core.io.tables.PoseTrack
        The poses the distances were measured with (their ``sigma_mm`` column, when present, is
        the fallback).
    covariances : dict body -> ndarray (F_b, 6, 6), optional
        Per pose row of ``poses[body]`` (:attr:`mdh_core.solve.solver.SolveResult.covariances`).

    Returns
    -------
    sigma_mm : ndarray (N,)
        With a covariance: the first-order sigma of the distance (:func:`projected_sigma_mm`,
        the pose uncertainty projected on the distance direction). Without one (``mdh
        distance`` from ``poses.csv``): the pose's ``sigma_mm``, the RMS 3-D 1-sigma of the body
        origin, a conservative stand-in. NaN where neither is known.
    """
    out = np.full(len(rows), np.nan)
    for body in dict.fromkeys(rows.body):
        track = poses.get(body)
        if track is None or not len(track):
            continue
        m = np.flatnonzero(rows.body == body)
        order = np.argsort(track.frame, kind="stable")
        pos = np.clip(np.searchsorted(track.frame[order], rows.frame[m]), 0, len(order) - 1)
        idx = order[pos]
        found = track.frame[idx] == rows.frame[m]
        m, idx = m[found], idx[found]
        cov = None if covariances is None else covariances.get(body)
        if cov is not None and len(cov) == len(track) and np.isfinite(cov).all():
            out[m] = projected_sigma_mm(cov[idx], track.T_car_from_body[idx], rows.body_xyz_mm[m],
                                        rows.object_xyz_mm[m])
        elif "sigma_mm" in track.extra:
            out[m] = np.asarray(track.extra["sigma_mm"], float)[idx]
    return out


def distance_curves(rows, several_bodies, sigma_mm=None):
    """Plot curves ``{label: (frame, time_ms, distance_mm, status[, sigma_mm])}`` per (body, object).

    The label is the object's name, or ``"body - object"`` when the case has several bodies.
    ``rejected`` rows are left out (gaps in the line); the fourth element, the rows' ``status``,
    lets the plot mark ``suspect`` and ``filled`` points; the fifth, given ``sigma_mm`` (N,) per
    row (:func:`distance_sigmas_mm`), is the 1-sigma band.
    """
    from mdh_core.io.tables import status_of

    curves = {}
    st = status_of(rows)
    keep = st != "rejected"
    for body in dict.fromkeys(rows.body):
        for obj in dict.fromkeys(rows.object):
            m = (rows.body == body) & (rows.object == obj) & keep
            if np.any(m):
                label = f"{body} \u2013 {obj}" if several_bodies else obj
                curves[label] = (rows.frame[m], rows.time_ms[m], rows.distance_mm[m], st[m])
                if sigma_mm is not None:
                    curves[label] += (np.asarray(sigma_mm, float)[m],)
    return curves
