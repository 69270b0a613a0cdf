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


def distance_curves(rows, several_bodies):
    """Plot curves ``{label: (frame, time_ms, distance_mm)}`` per (body, object) of a distances table.

    The label is the object's name, or ``"body - object"`` when the case has several bodies.
    ``rejected`` rows are left out (gaps in the line); a fourth element, the rows' ``status``,
    lets the plot mark ``suspect`` and ``filled`` points.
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
    return curves
