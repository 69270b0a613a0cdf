"""Built-in procedural meshes (numpy + trimesh, mm): dummy-like heads, steering wheels, dashboard,
B-pillar, flat plate, calibration wand.

Frames
------
``head``
    :mod:`synthetic.world`'s: x forward (nose), y right, z down, origin at the head's centre
    of gravity (the centre of the skull ellipsoid, full axes 200 x 155 x 230 mm). The surface is
    star-shaped about the origin: radius :func:`synthetic.world.head_radius_mm` along a unit
    direction. The Blender head (:func:`head_mesh`) has the nose, chin and ears, meshed as an
    equi-angular cube sphere of ``HEAD_GRID`` x ``HEAD_GRID`` vertices per cube face (98,306
    vertices for 129); the numpy fast path's head (:func:`simple_head_mesh`) has no ears and is
    an icosphere of 10242 vertices.
Car parts (``car`` frame, x forward, y right, z down)
    Steering wheel (:func:`steering_wheel_rim_mesh`, the numpy path's torus rim; the Blender
    path's :func:`steering_wheel_mesh` adds a hub and three spokes), a dashboard slab, the
    driver-side B-pillar.
``plate`` body / object
    A box ``width x height x thickness`` whose front face is the plane ``y = 0`` of its own
    frame with outward normal ``-y`` (towards the default cameras), centred on the origin in x, z.
``wand`` body
    A bar along x (length ``length_mm``, square section) with its target cards at ``y < 0``.
"""

from __future__ import annotations


import numpy as np
import trimesh

from mdh_core.errors import MdhInputError
from mdh_core.geometry.transforms import transform_from

from synthetic.primitives import cube_sphere_dirs as _cube_sphere_dirs
from synthetic.primitives import cylinder_between as _cylinder_between
from synthetic.world import (
    WHEEL_CENTRE_CAR_MM,
    WHEEL_MAJOR_RADIUS_MM,
    WHEEL_MINOR_RADIUS_MM,
    head_radius_mm,
    unit,
    wheel_axis_car,
)

__all__ = [
    "HEAD_GRID", "HEAD_MESH_SUBDIVISIONS", "blender_head_radius_mm", "head_surface", "head_mesh",
    "simple_head_mesh", "steering_wheel_mesh", "steering_wheel_rim_mesh", "dashboard_mesh", "b_pillar_mesh",
    "plate_mesh", "wand_mesh", "builtin_body_mesh", "builtin_object_mesh",
]

#: Vertices per cube-face edge of the Blender head mesh (6 (n-1)^2 + 2 vertices: 98,306 for 129).
HEAD_GRID = 129
#: The numpy path's head mesh: icosphere subdivisions (5 -> 10242 vertices).
HEAD_MESH_SUBDIVISIONS = 5
# --- named tolerances and tuning constants, with their units ---------------------------------
#: Finite-difference step for surface normals of the radial head function (mm).
NORMAL_FD_STEP_MM = 1e-3


def blender_head_radius_mm(dirs):
    """Radius of the Blender head (nose, chin, ears) along directions ``dirs`` (N, 3) in ``head``
    (mm); ``dirs`` are normalised here."""
    return head_radius_mm(unit(np.atleast_2d(dirs)), ears=True)


def head_surface(dirs):
    """Surface points and outward unit normals of the built-in head along directions.

    The normal is the gradient of ``F(p) = |p| / r(p / |p|)`` (level set 1), by central
    differences of ``NORMAL_FD_STEP_MM`` (error ~1e-8 rad, far below what matters here).

    Parameters
    ----------
    dirs : array-like, shape (N, 3)

    Returns
    -------
    pts_head_mm : ndarray, shape (N, 3)
    normals_head : ndarray, shape (N, 3)
    """
    dirs = unit(np.atleast_2d(dirs))
    pts = dirs * blender_head_radius_mm(dirs)[:, None]

    def F(p):
        n = np.linalg.norm(p, axis=-1)
        return n / blender_head_radius_mm(p / n[:, None])

    h = NORMAL_FD_STEP_MM
    grad = np.column_stack([(F(pts + h * e) - F(pts - h * e)) / (2 * h) for e in np.eye(3)])
    return pts, unit(grad)


def head_mesh(grid=HEAD_GRID):
    """Dummy-like head in ``head`` (mm): skull ellipsoid, nose, chin, ears; ~98k vertices.

    Returns
    -------
    trimesh.Trimesh
        Watertight, outward normals; every vertex lies exactly on :func:`blender_head_radius_mm`.
    """
    m = _cube_sphere_dirs(int(grid))
    d = np.asarray(m.vertices)
    verts = d * blender_head_radius_mm(d)[:, None]
    return trimesh.Trimesh(verts, np.asarray(m.faces), process=False)


def simple_head_mesh():
    """The numpy path's head in ``head`` (mm): ellipsoid with nose and chin, no ears, 10242 vertices.

    Returns
    -------
    trimesh.Trimesh
        An icosphere of ``HEAD_MESH_SUBDIVISIONS`` pushed out to :func:`synthetic.world.head_radius_mm`.
    """
    sphere = trimesh.creation.icosphere(subdivisions=HEAD_MESH_SUBDIVISIONS)
    dirs = unit(sphere.vertices)
    verts = dirs * head_radius_mm(dirs)[:, None]
    return trimesh.Trimesh(verts, sphere.faces, process=False)


def steering_wheel_rim_mesh():
    """Steering-wheel rim (torus) in ``car`` (mm), in front of the head: the numpy path's wheel.

    Returns
    -------
    trimesh.Trimesh
        Centre ``WHEEL_CENTRE_CAR_MM``, axis :func:`synthetic.world.wheel_axis_car`.
    """
    z_axis = wheel_axis_car()
    x_axis = unit(np.cross([0.0, 1.0, 0.0], z_axis))
    y_axis = np.cross(z_axis, x_axis)
    T = transform_from(np.column_stack([x_axis, y_axis, z_axis]), WHEEL_CENTRE_CAR_MM)
    return trimesh.creation.torus(WHEEL_MAJOR_RADIUS_MM, WHEEL_MINOR_RADIUS_MM,
                                  major_sections=128, minor_sections=32, transform=T)


def steering_wheel_mesh():
    """Steering wheel in ``car`` (mm): :func:`steering_wheel_rim_mesh`, a hub and three spokes."""
    rim = steering_wheel_rim_mesh()
    c = np.asarray(WHEEL_CENTRE_CAR_MM, float)
    axis = wheel_axis_car()                                   # towards the driver
    x_axis = unit(np.cross([0.0, 1.0, 0.0], axis))            # in the wheel plane, "up" side
    y_axis = np.cross(axis, x_axis)
    hub = _cylinder_between(c - 40.0 * axis, c + 25.0 * axis, 45.0)
    R = WHEEL_MAJOR_RADIUS_MM
    spokes = [_cylinder_between(c + 30.0 * d, c + (R - 5.0) * d, 11.0) for d in (y_axis, -y_axis, -x_axis)]
    column = _cylinder_between(c - 40.0 * axis, c - 260.0 * axis, 28.0)
    return trimesh.util.concatenate([rim, hub, column, *spokes])


def dashboard_mesh():
    """Dashboard slab in ``car`` (mm): x 560..900, y -760..760, top at z = -440."""
    return trimesh.creation.box(bounds=[[560.0, -760.0, -440.0], [900.0, 760.0, -250.0]])


def b_pillar_mesh():
    """Driver-side B-pillar in ``car`` (mm): x -300..-200, y -640..-580, z -1060..-380."""
    return trimesh.creation.box(bounds=[[-300.0, -640.0, -1060.0], [-200.0, -580.0, -380.0]])


def plate_mesh(width_mm=240.0, height_mm=240.0, thickness_mm=6.0):
    """Flat plate in its own frame: front face ``y = 0`` (normal -y), x, z centred (mm)."""
    for name, v in (("width_mm", width_mm), ("height_mm", height_mm), ("thickness_mm", thickness_mm)):
        if not (isinstance(v, (int, float)) and v > 0):
            raise MdhInputError(f"plate {name} = {v!r}: must be > 0")
    return trimesh.creation.box(bounds=[[-width_mm / 2, 0.0, -height_mm / 2], [width_mm / 2, thickness_mm, height_mm / 2]])


def wand_mesh(length_mm=600.0, section_mm=12.0):
    """Calibration wand in its own frame: a square bar along x, centred on the origin (mm)."""
    h = section_mm / 2.0
    return trimesh.creation.box(bounds=[[-length_mm / 2, 0.5, -h], [length_mm / 2, 0.5 + section_mm, h]])


def _dummy_head_mesh(**params):
    from synthetic.dummy import dummy_head_mesh   # noqa: PLC0415 (200k vertices: built only when named)

    return dummy_head_mesh(**params)


def _interior(name):
    def build():
        from synthetic.interior import interior_part_mesh   # noqa: PLC0415

        return interior_part_mesh(name)
    return build


_BODY_BUILDERS = {"head": head_mesh, "dummy_head": _dummy_head_mesh, "plate": plate_mesh, "wand": wand_mesh}
_OBJECT_BUILDERS = {"steering_wheel": steering_wheel_mesh, "dashboard": dashboard_mesh,
                    "b_pillar": b_pillar_mesh, "plate": plate_mesh,
                    **{n: _interior(n) for n in ("dash_panel", "a_pillar", "roof_rail", "door_trim", "far_door_trim",
                                                 "centre_console", "seat")}}


def _build(builders, name, params, what):
    fn = builders.get(name)
    if fn is None:
        raise MdhInputError(f"unknown builtin {what} mesh {name!r}; use one of {', '.join(builders)}")
    try:
        return fn(**params)
    except TypeError as exc:
        raise MdhInputError(f"builtin {what} mesh {name!r}: bad parameters {sorted(params)} ({exc})") from None


def builtin_body_mesh(name, params=None):
    """A built-in body mesh (``head``, ``plate``, ``wand``) in its own frame (mm)."""
    return _build(_BODY_BUILDERS, name, dict(params or {}), "body")


def builtin_object_mesh(name, params=None):
    """A built-in car-part mesh (``steering_wheel``, ``dashboard``, ``b_pillar``; ``plate`` in its
    own frame: :mod:`synthetic.scene` places it)."""
    return _build(_OBJECT_BUILDERS, name, dict(params or {}), "object")
