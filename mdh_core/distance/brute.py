"""Brute-force references of the distance engine: every triangle pair, vectorised numpy.

Kept beside the fast path (:mod:`mdh_core.distance.engine`), as trimesh keeps its references:
the tests measure the BVH engine against these. They are O(N*M), for small meshes only.
"""

import numpy as np

from mdh_core.errors import MdhGeometryError

__all__ = ["distance_brute_force", "vertex_distance_brute_force", "closest_points_segments", "tri_tri_closest"]

#: Squared lengths below this are treated as zero in the brute-force segment tests (mm^2).
BRUTE_EPS_MM2 = 1e-18
#: Triangle pairs per chunk in the brute-force references (memory bound, ~100 MB).
BRUTE_CHUNK_PAIRS = 200_000


def closest_points_segments(p1, q1, p2, q2):
    """Closest points between segments ``p1-q1`` and ``p2-q2`` (vectorised).

    Hand-written (Ericson, *Real-Time Collision Detection*, 5.1.9) because neither numpy nor
    trimesh offers a vectorised segment-segment distance; tested against dense sampling.

    Parameters
    ----------
    p1, q1, p2, q2 : ndarray, shape (N, 3)
        Segment end points, mm, one frame.

    Returns
    -------
    c1, c2 : ndarray, shape (N, 3)
        Closest point on the first and on the second segment.
    """
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a = np.einsum("ij,ij->i", d1, d1)
    e = np.einsum("ij,ij->i", d2, d2)
    f = np.einsum("ij,ij->i", d2, r)
    c = np.einsum("ij,ij->i", d1, r)
    b = np.einsum("ij,ij->i", d1, d2)
    a_ok, e_ok = a > BRUTE_EPS_MM2, e > BRUTE_EPS_MM2
    a_safe, e_safe = np.where(a_ok, a, 1.0), np.where(e_ok, e, 1.0)
    denom = a * e - b * b
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(denom > BRUTE_EPS_MM2 * np.maximum(a * e, 1.0), np.clip((b * f - c * e) / denom, 0, 1), 0.0)
        t = (b * s + f) / e_safe
        s = np.where(t < 0, np.clip(-c / a_safe, 0, 1), np.where(t > 1, np.clip((b - c) / a_safe, 0, 1), s))
        t = np.clip(t, 0, 1)
    # degenerate segments (points)
    s = np.where(~a_ok, 0.0, np.where(~e_ok, np.clip(-c / a_safe, 0, 1), s))
    t = np.where(~e_ok, 0.0, np.where(~a_ok, np.clip(f / e_safe, 0, 1), t))
    return p1 + d1 * s[:, None], p2 + d2 * t[:, None]


def _segment_triangle_hits(p, q, tri):
    """Intersection of segments ``p-q`` (N,3) with triangles (N,3,3): (hit (N,), point (N,3))."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    n = np.cross(b - a, c - a)
    dp = np.einsum("ij,ij->i", n, p - a)
    dq = np.einsum("ij,ij->i", n, q - a)
    crosses = (dp * dq <= 0) & (dp != dq)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(crosses, dp / np.where(dp != dq, dp - dq, 1.0), 0.0)
    x = p + (q - p) * s[:, None]
    inside = np.ones(len(p), dtype=bool)
    for u, v in ((a, b), (b, c), (c, a)):
        inside &= np.einsum("ij,ij->i", np.cross(v - u, x - u), n) >= 0
    return crosses & inside, x


def tri_tri_closest(ta, tb):
    """Closest points of triangle pairs ta (N,3,3), tb (N,3,3): (d (N,), pa (N,3), pb (N,3))."""
    import trimesh  # lazily: importing mdh_core.distance.engine stays light (trimesh costs ~0.4 s)

    cand_a, cand_b = [], []
    for k in range(3):  # vertex of A to triangle B, vertex of B to triangle A
        cand_a.append(ta[:, k]); cand_b.append(trimesh.triangles.closest_point(tb, ta[:, k]))
        cand_a.append(trimesh.triangles.closest_point(ta, tb[:, k])); cand_b.append(tb[:, k])
    for i in range(3):  # edge-edge
        for j in range(3):
            ca, cb = closest_points_segments(ta[:, i], ta[:, (i + 1) % 3], tb[:, j], tb[:, (j + 1) % 3])
            cand_a.append(ca); cand_b.append(cb)
    pa, pb = np.stack(cand_a, 1), np.stack(cand_b, 1)  # (N, 15, 3)
    dist = np.linalg.norm(pa - pb, axis=2)
    for k in range(3):  # an edge piercing the other triangle: distance 0
        for e, t in ((ta, tb), (tb, ta)):
            hit, x = _segment_triangle_hits(e[:, k], e[:, (k + 1) % 3], t)
            pa = np.concatenate([pa, x[:, None]], 1)
            pb = np.concatenate([pb, x[:, None]], 1)
            dist = np.concatenate([dist, np.where(hit, 0.0, np.inf)[:, None]], 1)
    best = np.argmin(dist, axis=1)
    r = np.arange(len(ta))
    return dist[r, best], pa[r, best], pb[r, best]


def distance_brute_force(vertices_a, faces_a, vertices_b, faces_b):
    """Exact minimum distance between two triangle meshes by testing every triangle pair.

    The reference for :class:`DistanceEngine` (O(N*M): small meshes only). For two
    triangles the minimum is at a vertex-triangle or edge-edge pair, or 0 where an edge
    pierces the other triangle.

    Parameters
    ----------
    vertices_a : ndarray, shape (Va, 3)
    faces_a : ndarray of int, shape (Fa, 3)
    vertices_b : ndarray, shape (Vb, 3)
    faces_b : ndarray of int, shape (Fb, 3)
        Both meshes in the same frame, mm.

    Returns
    -------
    distance_mm : float
        >= 0; 0 where the surfaces intersect.
    pt_a_mm, pt_b_mm : ndarray, shape (3,)
        Closest points on mesh A and on mesh B (same frame as the input).
    """
    ta = np.asarray(vertices_a, float)[np.asarray(faces_a)]
    tb = np.asarray(vertices_b, float)[np.asarray(faces_b)]
    if len(ta) == 0 or len(tb) == 0:
        raise MdhGeometryError("distance_brute_force: a mesh has no triangles")
    rows = max(1, BRUTE_CHUNK_PAIRS // len(tb))
    best = (np.inf, None, None)
    for i0 in range(0, len(ta), rows):
        chunk = ta[i0:i0 + rows]
        a = np.repeat(chunk, len(tb), axis=0)
        b = np.tile(tb, (len(chunk), 1, 1))
        d, pa, pb = tri_tri_closest(a, b)
        k = int(np.argmin(d))
        if d[k] < best[0]:
            best = (float(d[k]), pa[k], pb[k])
    return best


def vertex_distance_brute_force(points, vertices_b, faces_b):
    """Paper's vertex method by brute force: min over points of the distance to mesh B.

    Parameters
    ----------
    points : ndarray, shape (N, 3)
        e.g. the head's vertices moved into ``car``, mm.
    vertices_b, faces_b : ndarray, shapes (V, 3), (F, 3)
        Mesh B in the same frame.

    Returns
    -------
    distance_mm : float
    pt_mm : ndarray (3,)
        The vertex achieving the minimum.
    pt_b_mm : ndarray (3,)
        Its closest point on mesh B.
    """
    import trimesh

    pts = np.asarray(points, float).reshape(-1, 3)
    tb = np.asarray(vertices_b, float)[np.asarray(faces_b)]
    rows = max(1, BRUTE_CHUNK_PAIRS // len(tb))
    best = (np.inf, None, None)
    for i0 in range(0, len(pts), rows):
        chunk = pts[i0:i0 + rows]
        p = np.repeat(chunk, len(tb), axis=0)
        c = trimesh.triangles.closest_point(np.tile(tb, (len(chunk), 1, 1)), p)
        d = np.linalg.norm(p - c, axis=1)
        k = int(np.argmin(d))
        if d[k] < best[0]:
            best = (float(d[k]), p[k], c[k])
    return best
