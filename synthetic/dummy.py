"""A crash-dummy-like head, neck and torso built in code (numpy + trimesh, mm).

Frames
------
``head`` (as :mod:`synthetic.world`): x forward (nose), y right, z down, origin at the centre of
the skull ellipsoid (semi-axes ``HEAD_SEMI_AXES_MM``, 100 x 77.5 x 115 mm). The dummy head is
star-shaped about the origin: its surface is ``r(d) d`` for unit directions ``d`` with
:func:`dummy_head_radius_mm`, built from

* the skull ellipsoid, cut by a **flat skull cap** (a plane ``DUMMY_CAP_MM`` above the origin,
  joined by a smooth minimum of ``DUMMY_CAP_BLEND_MM``) with a shallow seam groove around it,
  like the removable skull cap of a Hybrid III;
* a flattened **face** (a plane ``DUMMY_FACE_MM`` ahead of the origin, smooth minimum);
* anisotropic compact-support bumps (``DUMMY_FEATURES``): nose, brow ridge, eye sockets (dents),
  cheeks, mouth groove, chin, ears.

Meshed as an equi-angular cube sphere of ``DUMMY_GRID`` vertices per face edge (203,138
vertices for 185): watertight, every vertex exactly on the surface.

Neck and torso (:func:`neck_mesh`, :func:`torso_mesh`) are render-only dressing: the neck is a
stack of rubber-like discs fixed to the head (``head`` frame), the torso a rounded chest block in
its own ``torso`` frame (origin at the hip pivot, axes parallel to ``car`` at rest) that
:func:`torso_trajectory` rotates about the hip so that its neck socket follows the neck's base.
"""

from __future__ import annotations

import math

import numpy as np
import trimesh

from mdh_core.geometry.transforms import transform_from

from synthetic.world import HEAD_SEMI_AXES_MM, unit

__all__ = ["DUMMY_GRID", "DUMMY_FEATURES", "dummy_head_radius_mm", "dummy_head_surface", "dummy_head_mesh",
           "dummy_feature_dirs", "neck_mesh", "torso_mesh", "torso_trajectory", "NECK_BASE_HEAD_MM", "HIP_CAR_MM"]

#: Vertices per cube-face edge of the dummy head (6 (n-1)^2 + 2 vertices: 203,138 for 185).
DUMMY_GRID = 185
#: The flat top: plane z = -DUMMY_CAP_MM (head frame, mm), blended over this width (mm).
DUMMY_CAP_MM = 100.0
DUMMY_CAP_BLEND_MM = 4.0
#: Seam groove of the skull cap: depth (mm), angle from the top (deg), half-width (deg).
DUMMY_SEAM = (0.8, 33.0, 1.2)
#: The face plane x = DUMMY_FACE_MM, blended over this width (mm), within this half-angle of +x (deg).
DUMMY_FACE_MM = 90.0
DUMMY_FACE_BLEND_MM = 6.0
#: Features: (centre direction in head, half-width across (deg, about the vertical), half-height
#: (deg), relative height (+ bump, - dent)).
DUMMY_FEATURES = (
    ((1.0, 0.0, 0.02), 9.0, 17.0, 0.20),       # nose
    ((1.0, 0.0, -0.30), 38.0, 7.0, 0.045),     # brow ridge
    ((1.0, -0.36, -0.17), 10.0, 8.0, -0.05),   # eye sockets
    ((1.0, 0.36, -0.17), 10.0, 8.0, -0.05),
    ((1.0, -0.55, 0.12), 16.0, 14.0, 0.03),    # cheeks
    ((1.0, 0.55, 0.12), 16.0, 14.0, 0.03),
    ((1.0, 0.0, 0.40), 17.0, 2.2, -0.018),     # mouth groove
    ((0.80, 0.0, 0.62), 24.0, 13.0, 0.08),     # chin
    ((-0.18, -1.0, 0.30), 10.0, 15.0, 0.11),   # ears
    ((-0.18, 1.0, 0.30), 10.0, 15.0, 0.11),
)
#: Base of the neck in ``head`` (mm) and its length and radii (mm).
NECK_TOP_HEAD_MM = (-10.0, 0.0, 60.0)
NECK_LENGTH_MM = 190.0
NECK_RADII_MM = (44.0, 37.0)
NECK_DISCS = 7
NECK_BASE_HEAD_MM = (-10.0, 0.0, 60.0 + NECK_LENGTH_MM - 40.0)
#: Hip pivot of the torso (car, mm) and the torso's neck socket in ``torso`` (mm).
HIP_CAR_MM = (-120.0, 0.0, 0.0)
TORSO_SOCKET_MM = (100.0, 0.0, -480.0)
#: Finite-difference step for the surface normals (mm).
NORMAL_FD_STEP_MM = 1e-3


def _smooth_min(a, b, k):
    """``-k log(exp(-a/k) + exp(-b/k))``: a smooth minimum (within ``k log 2`` of min(a, b))."""
    m = np.minimum(a, b)
    return m - k * np.log(np.exp(-(a - m) / k) + np.exp(-(b - m) / k))


def _feature_factor(d):
    """``1 + sum h (1 - s^2)^2`` over the features, ``s^2 = (a_across / w)^2 + (a_up / h)^2``."""
    f = np.ones(len(d))
    down = np.array([0.0, 0.0, 1.0])
    for c, w_deg, h_deg, height in DUMMY_FEATURES:
        c = unit(c)
        ez = unit(down - (down @ c) * c)
        ey = np.cross(ez, c)
        dc = d @ c
        a1 = np.arctan2(d @ ey, dc)
        a2 = np.arctan2(d @ ez, dc)
        s2 = (a1 / math.radians(w_deg)) ** 2 + (a2 / math.radians(h_deg)) ** 2
        f += np.where((dc > 0) & (s2 < 1.0), height * (1.0 - np.minimum(s2, 1.0)) ** 2, 0.0)
    return f


def dummy_head_radius_mm(dirs):
    """Radius of the dummy head along directions ``dirs`` (N, 3) in ``head`` (normalised here), mm."""
    d = unit(np.atleast_2d(dirs))
    axes = np.asarray(HEAD_SEMI_AXES_MM)
    r = 1.0 / np.sqrt(np.sum((d / axes) ** 2, axis=-1))
    with np.errstate(divide="ignore"):
        r_cap = np.where(d[:, 2] < -1e-6, DUMMY_CAP_MM / np.maximum(-d[:, 2], 1e-6), 1e6)
        r_face = np.where(d[:, 0] > 1e-6, DUMMY_FACE_MM / np.maximum(d[:, 0], 1e-6), 1e6)
    r = _smooth_min(r, r_cap, DUMMY_CAP_BLEND_MM)
    r = _smooth_min(r, r_face, DUMMY_FACE_BLEND_MM)
    depth, at_deg, half_deg = DUMMY_SEAM
    ang = np.degrees(np.arccos(np.clip(-d[:, 2], -1.0, 1.0)))
    r = r - depth * np.exp(-0.5 * ((ang - at_deg) / half_deg) ** 2)
    return r * _feature_factor(d)


def dummy_head_surface(dirs):
    """Surface points and outward unit normals of the dummy head along ``dirs`` (N, 3), ``head``.

    Normals: gradient of ``F(p) = |p| / r(p / |p|)`` by central differences of
    ``NORMAL_FD_STEP_MM``.
    """
    d = unit(np.atleast_2d(dirs))
    pts = d * dummy_head_radius_mm(d)[:, None]

    def F(p):
        n = np.linalg.norm(p, axis=-1)
        return n / dummy_head_radius_mm(p / n[:, None])

    h = NORMAL_FD_STEP_MM
    grad = np.column_stack([(F(pts + h * e) - F(pts - h * e)) / (2 * h) for e in np.eye(3)])
    return pts, unit(grad)


def dummy_feature_dirs():
    """Directions and angular radii (deg) of the face and ear features (targets keep clear of them)."""
    return tuple((c, max(w, h)) for c, w, h, _ in DUMMY_FEATURES)


def dummy_head_mesh(grid=DUMMY_GRID):
    """The dummy head in ``head`` (mm): watertight cube-sphere mesh, ``6 (grid-1)^2 + 2`` vertices."""
    from synthetic.primitives import cube_sphere_dirs as _cube_sphere_dirs

    m = _cube_sphere_dirs(int(grid))
    d = np.asarray(m.vertices)
    return trimesh.Trimesh(d * dummy_head_radius_mm(d)[:, None], np.asarray(m.faces), process=False)


def _cylinder(p, q, radius, sections=40):
    from synthetic.primitives import cylinder_between as _cylinder_between

    return _cylinder_between(p, q, radius, sections)


def neck_mesh():
    """The neck in ``head`` (mm): ``NECK_DISCS`` alternating rubber discs along -z... +z (down)."""
    top = np.asarray(NECK_TOP_HEAD_MM, float)
    step = NECK_LENGTH_MM / NECK_DISCS
    parts = []
    for i in range(NECK_DISCS):
        a = top + [0.0, 0.0, i * step]
        b = a + [0.0, 0.0, step]
        parts.append(_cylinder(a, b, NECK_RADII_MM[i % 2]))
    return trimesh.util.concatenate(parts)


def torso_mesh():
    """Chest, shoulders and abdomen in ``torso`` (mm): convex hull of rounded sections (watertight).

    At rest the torso frame is the car frame moved to ``HIP_CAR_MM``: the chest rises from the
    hip (z 0) to the shoulders (z -500), 230 mm deep, 420 mm across the shoulders.
    """
    rings = []
    # (z, x centre, half depth, half width): pelvis -> waist -> chest -> shoulders
    for z, xc, hd, hw in ((-20.0, 40.0, 110.0, 170.0), (-200.0, 60.0, 105.0, 160.0), (-360.0, 70.0, 120.0, 190.0),
                          (-470.0, 70.0, 105.0, 210.0), (-520.0, 70.0, 70.0, 150.0)):
        t = np.linspace(0, 2 * np.pi, 48, endpoint=False)
        c, s = np.cos(t), np.sin(t)
        # superellipse (exponent 4): rounded box section
        x = xc + hd * np.sign(c) * np.abs(c) ** 0.5
        y = hw * np.sign(s) * np.abs(s) ** 0.5
        rings.append(np.column_stack([x, y, np.full_like(x, z)]))
    return trimesh.convex.convex_hull(np.concatenate(rings))


def torso_trajectory(T_car_from_head):
    """``T_car_from_torso`` per frame: the smallest rotation about the hip that turns the torso's
    neck socket (``TORSO_SOCKET_MM``) onto the line from the hip to the neck's base
    (``NECK_BASE_HEAD_MM`` on the head): the torso leans forward in a frontal test and sideways in
    a far-side one, without twisting. Shape (F, 4, 4)."""
    T = np.asarray(T_car_from_head, float)
    base = np.einsum("fij,j->fi", T[:, :3, :3], NECK_BASE_HEAD_MM) + T[:, :3, 3]
    hip = np.asarray(HIP_CAR_MM)
    a = unit(np.asarray(TORSO_SOCKET_MM, float))
    out = []
    for b in unit(base - hip):
        axis = np.cross(a, b)
        s, c = np.linalg.norm(axis), float(a @ b)
        if s < 1e-12:
            R = np.eye(3)
        else:
            k = axis / s
            K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
            R = np.eye(3) + s * K + (1.0 - c) * K @ K          # Rodrigues
        out.append(transform_from(R, hip))
    return np.stack(out)
