"""A car interior built in code: one watertight mesh per part (``car`` frame, mm; numpy + trimesh).

``car``: x forward, y right, z down, origin 700 mm below the driver's head centre at rest
(:mod:`synthetic.world`). The driver sits at y = 0; the near (driver-side) door is at y ~ -600,
the far side at y ~ +750 (where :func:`synthetic.world.car_target_candidates` puts their
reference targets, just proud of these parts on the cameras' side).

Parts (each a convex hull of its corner points, so watertight, and disjoint from the others and
from the head at rest; the steering wheel is :func:`synthetic.meshes.steering_wheel_mesh`, whose
column enters the dashboard):

=================  ==========================================================================
``dash_panel``     dashboard: a top at z = -440 from the windscreen base back to a rounded lip
                   over the knees, with an instrument-cluster hood in front of the driver
``a_pillar``       driver-side A-pillar: a 70 x 60 mm beam from the dashboard corner up and back
                   to the roof
``roof_rail``      driver-side roof rail above the door opening
``door_trim``      driver-side door trim below the beltline with an arm rest
``far_door_trim``  the far-side door's trim (y ~ +720)
``centre_console`` between the seats: the far-side head's target (y 230..430)
``seat``           the driver's seat back and head rest (render and occlusion; no distance)
=================  ==========================================================================
"""

from __future__ import annotations

import numpy as np
import trimesh

from mdh_core.errors import MdhInputError

__all__ = ["INTERIOR_PARTS", "interior_part_mesh"]


def _hull(points):
    return trimesh.convex.convex_hull(np.asarray(points, float))


def _prism(profile_xz, y0, y1):
    """Convex prism: a convex (x, z) profile extruded over y in [y0, y1]."""
    p = np.asarray(profile_xz, float)
    return _hull(np.concatenate([np.column_stack([p[:, 0], np.full(len(p), y), p[:, 1]]) for y in (y0, y1)]))


def _rounded_box(lo, hi, r, n=8):
    """Convex hull of a box's corners rounded by spheres of radius ``r`` (mm)."""
    lo, hi = np.asarray(lo, float) + r, np.asarray(hi, float) - r
    s = trimesh.creation.icosphere(subdivisions=2, radius=r).vertices
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    return _hull((corners[:, None, :] + s[None]).reshape(-1, 3))


def _beam(p, q, half_w, half_h, up):
    """Box beam from ``p`` to ``q`` (mm) with half-sizes across (``half_w``, along ``up`` x axis)."""
    p, q = np.asarray(p, float), np.asarray(q, float)
    a = (q - p) / np.linalg.norm(q - p)
    u = np.asarray(up, float)
    u = u - (u @ a) * a
    u /= np.linalg.norm(u)
    v = np.cross(a, u)
    pts = [e + su * half_h * u + sv * half_w * v for e in (p, q) for su in (-1, 1) for sv in (-1, 1)]
    return _hull(pts)


def dash_panel_mesh():
    """Dashboard (car, mm): top z = -440, rear lip x 560, lower face sloping to the knees, and the
    instrument-cluster hood (x 560..640, |y| < 210) in front of the driver."""
    body = _prism([(560.0, -440.0), (900.0, -450.0), (900.0, -240.0), (640.0, -240.0), (545.0, -330.0)],
                  -760.0, 760.0)
    t = np.linspace(0.0, np.pi, 17)
    hood = _prism(np.column_stack([600.0 - 45.0 * np.cos(t), -440.0 - 55.0 * np.sin(t) - 1.0]), -210.0, 210.0)
    hood_pts = np.asarray(hood.vertices)
    hood_pts[:, 2] = np.minimum(hood_pts[:, 2], -441.0)
    return trimesh.util.concatenate([body, _hull(hood_pts)])


def a_pillar_mesh():
    """Driver-side A-pillar (car, mm): from the dashboard's corner (x 705, z -460) to the roof
    (x 385, z -1000), across y -640..-580."""
    return _beam((690.0, -610.0, -490.0), (400.0, -610.0, -975.0), 30.0, 30.0, (1.0, 0.0, 0.6))


def roof_rail_mesh():
    """Driver-side roof rail (car, mm): x -320..720, y -640..-560, z -1065..-1000."""
    return _rounded_box((-320.0, -640.0, -1065.0), (720.0, -560.0, -1000.0), 12.0)


def door_trim_mesh():
    """Driver-side door trim (car, mm): panel x -190..535, y -615..-565, z -415..-80, and an arm
    rest (y to -520) at z -260..-215."""
    panel = _rounded_box((-190.0, -615.0, -415.0), (535.0, -565.0, -80.0), 10.0)
    arm = _rounded_box((-60.0, -570.0, -262.0), (420.0, -520.0, -212.0), 15.0)
    return trimesh.util.concatenate([panel, arm])


def far_door_trim_mesh():
    """Far-side door trim (car, mm): x -190..535, y 690..740, z -415..-80."""
    return _rounded_box((-190.0, 690.0, -415.0), (535.0, 740.0, -80.0), 10.0)


def centre_console_mesh():
    """Centre console (car, mm): x 150..535, y 230..430, top z -280 (an arm rest), down to z -40."""
    return _prism([(150.0, -280.0), (470.0, -280.0), (535.0, -320.0), (535.0, -40.0), (150.0, -40.0)], 230.0, 430.0)


def seat_mesh():
    """Driver seat back and head rest (car, mm), behind the torso and the head."""
    back = _rounded_box((-340.0, -260.0, -640.0), (-200.0, 260.0, -40.0), 30.0)
    rest = _rounded_box((-250.0, -130.0, -880.0), (-165.0, 130.0, -690.0), 25.0)
    return trimesh.util.concatenate([back, rest])


INTERIOR_PARTS = {
    "dash_panel": dash_panel_mesh,
    "a_pillar": a_pillar_mesh,
    "roof_rail": roof_rail_mesh,
    "door_trim": door_trim_mesh,
    "far_door_trim": far_door_trim_mesh,
    "centre_console": centre_console_mesh,
    "seat": seat_mesh,
}


def interior_part_mesh(name):
    """One interior part's mesh (car, mm) by name (see the module docstring)."""
    fn = INTERIOR_PARTS.get(name)
    if fn is None:
        raise MdhInputError(f"unknown interior part {name!r}; use one of {', '.join(INTERIOR_PARTS)}")
    return fn()
