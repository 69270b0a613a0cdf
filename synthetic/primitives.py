"""Mesh primitives the procedural meshes build on (numpy + trimesh, mm): a cube-sphere and a
cylinder between two points. Their own module so that ``synthetic.meshes`` and
``synthetic.dummy`` both use them without importing each other."""

from __future__ import annotations

import math

import numpy as np
import trimesh

from synthetic.world import unit

__all__ = ["cube_sphere_dirs", "cylinder_between"]


def cube_sphere_dirs(n):
    """Unit directions of an equi-angular cube sphere, n x n per face; merged vertices and faces."""
    a = np.tan(np.linspace(-math.pi / 4, math.pi / 4, n))
    A, B = np.meshgrid(a, a, indexing="ij")
    one = np.ones_like(A)
    faces_xyz = [(one, A, B), (-one, B, A), (A, one, B), (B, -one, A), (A, B, one), (B, A, -one)]
    verts, tris = [], []
    idx = np.arange(n * n).reshape(n, n)
    quad = np.stack([idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]], axis=-1).reshape(-1, 4)
    for k, (x, y, z) in enumerate(faces_xyz):
        off = k * n * n
        verts.append(np.column_stack([x.ravel(), y.ravel(), z.ravel()]))
        tris.append(np.concatenate([quad[:, [0, 1, 2]], quad[:, [0, 2, 3]]]) + off)
    v = unit(np.concatenate(verts))
    f = np.concatenate(tris)
    m = trimesh.Trimesh(v, f, process=False)
    m.merge_vertices(digits_vertex=9)
    # outward winding: on a sphere a face's normal must point along its centroid
    # (done by hand: trimesh's fix_normals needs networkx)
    faces = np.asarray(m.faces).copy()
    tri = np.asarray(m.vertices)[faces]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    flip = np.einsum("ij,ij->i", nrm, tri.mean(axis=1)) < 0
    faces[flip] = faces[flip][:, ::-1]
    return trimesh.Trimesh(np.asarray(m.vertices), faces, process=False)


def cylinder_between(p, q, radius, sections=24):
    """A trimesh cylinder of ``radius`` (mm) from point ``p`` to ``q`` (mm, any frame)."""
    p, q = np.asarray(p, float), np.asarray(q, float)
    axis = q - p
    length = float(np.linalg.norm(axis))
    z = axis / length
    x = unit(np.cross(z, [0.0, 0.0, 1.0] if abs(z[2]) < 0.9 else [1.0, 0.0, 0.0]))
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, y, z])
    T[:3, 3] = 0.5 * (p + q)
    return trimesh.creation.cylinder(radius=radius, height=length, sections=sections, transform=T)
