"""Which of a body's targets face away from a camera, judged by the body's mesh.

A head target on the far side of the head is predicted inside the image by the head's pose but
cannot be seen. ``mdh seed`` tells such targets apart from targets that should be visible and were
not found: a target's outward normal is the normal of the body mesh's face nearest to it (the target
list carries no normals), and a target faces away when that normal points away from the camera
centre.

The nearest face is found exactly, but only among the faces that can hold it: a k-d tree
(SciPy's ``cKDTree``) of the face centroids gives the nearest centroid ``c`` of a target ``p``, and
the nearest face lies within ``|p - c| + R`` of ``p`` (``R``: the largest centroid-to-corner distance
of any face), so only the faces whose centroids lie in that ball are measured, with trimesh's exact
point-triangle distance. ``trimesh.proximity.closest_point`` gives the same faces (the reference of
the tests) but first builds an R-tree of every face: 2.9 s on the 406k-face Blender dummy head,
against ~0.3 s here.
"""

from __future__ import annotations

import numpy as np

#: A target farther than this from its body's mesh gets no normal (it is not on the surface the
#: mesh describes: a target on a bracket, a mesh of another part), mm. Head cards stand 0-3 mm off
#: the scanned skin (card thickness, adhesive), a few mm more on the synthetic dummy's curved scalp.
TARGET_ON_MESH_MAX_MM = 10.0
#: A target faces away when the cosine between its outward normal and the direction to the camera
#: centre is below this (dimensionless): beyond 90 deg the mesh's own surface hides it.
FACES_AWAY_MAX_COS = 0.0


def target_normals(mesh, pts_body_mm):
    """Outward unit normals of a body's targets, from the nearest faces of its mesh.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        The body's mesh in the body frame, mm. Its faces must be wound consistently (outward
        normals); otherwise no normal is given.
    pts_body_mm : array_like, shape (N, 3)
        The targets in the body frame, mm.

    Returns
    -------
    normals_body : ndarray, shape (N, 3)
        Unit outward normals in the body frame; NaN rows for a target farther than
        :data:`TARGET_ON_MESH_MAX_MM` from the mesh, or every row when the mesh's winding is not
        consistent.
    """
    pts = np.asarray(pts_body_mm, dtype=float).reshape(-1, 3)
    out = np.full(pts.shape, np.nan)
    if len(pts) == 0 or not mesh.is_winding_consistent:
        return out
    dist_mm, face = nearest_faces(mesh, pts)
    normals = np.asarray(mesh.face_normals)[face]
    if mesh.is_watertight and mesh.volume < 0:      # wound inside out: the faces' normals point in
        normals = -normals
    ok = np.asarray(dist_mm) <= TARGET_ON_MESH_MAX_MM
    out[ok] = normals[ok]
    return out


def nearest_faces(mesh, pts_mm):
    """The nearest face of ``mesh`` to each point, and the distance, exact (see the module's text).

    Parameters
    ----------
    mesh : trimesh.Trimesh
    pts_mm : ndarray, shape (N, 3)
        Points in the mesh's frame, mm.

    Returns
    -------
    dist_mm : ndarray, shape (N,)
    face : ndarray of int, shape (N,)
    """
    from scipy.spatial import cKDTree
    from trimesh.triangles import closest_point

    tri = np.asarray(mesh.triangles, dtype=float)
    centroids = tri.mean(axis=1)
    reach_mm = float(np.linalg.norm(tri - centroids[:, None, :], axis=2).max())
    tree = cKDTree(centroids)
    d_c, _ = tree.query(pts_mm)
    dist_mm, face = np.empty(len(pts_mm)), np.empty(len(pts_mm), dtype=int)
    for i, (p, cand) in enumerate(zip(pts_mm, tree.query_ball_point(pts_mm, d_c + reach_mm))):
        cand = np.asarray(cand, dtype=int)
        d = np.linalg.norm(closest_point(tri[cand], np.repeat(p[None], len(cand), axis=0)) - p, axis=1)
        k = int(np.argmin(d))
        dist_mm[i], face[i] = d[k], cand[k]
    return dist_mm, face


def faces_away(pts_body_mm, normals_body, T_cam_from_body):
    """Which targets face away from the camera.

    Parameters
    ----------
    pts_body_mm : array_like, shape (N, 3)
        Targets in the body frame, mm.
    normals_body : array_like, shape (N, 3)
        Their outward unit normals in the body frame (:func:`target_normals`; NaN: unknown).
    T_cam_from_body : array_like, shape (4, 4)
        The body's pose in the camera frame (OpenCV camera, mm).

    Returns
    -------
    away : ndarray of bool, shape (N,)
        True where the normal is known and its cosine with the direction from the target to the
        camera centre is below :data:`FACES_AWAY_MAX_COS`.
    """
    T = np.asarray(T_cam_from_body, dtype=float)
    pts = np.asarray(pts_body_mm, dtype=float).reshape(-1, 3)
    n = np.asarray(normals_body, dtype=float).reshape(-1, 3)
    pts_cam_mm = pts @ T[:3, :3].T + T[:3, 3]
    n_cam = n @ T[:3, :3].T
    to_cam = -pts_cam_mm / np.linalg.norm(pts_cam_mm, axis=1, keepdims=True)
    cos = np.einsum("ij,ij->i", n_cam, to_cam)
    with np.errstate(invalid="ignore"):
        return np.isfinite(cos) & (cos < FACES_AWAY_MAX_COS)
