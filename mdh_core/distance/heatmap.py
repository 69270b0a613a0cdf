"""Per frame, every body vertex's distance (mm) to the nearest car part: the head's heat map.

Method (the bound is exact, not empirical). Every triangle of the car parts is split into
``n^2`` similar sub-triangles, ``n = ceil(longest edge / spacing)``, and the sub-triangles'
corners are the *surface samples* (static, in ``car``). The value of a vertex ``p`` is its
distance to the nearest sample, found with a k-d tree (``scipy.spatial.cKDTree``, built once):

* it is never below the exact point-to-surface distance ``D(p)`` (a sample lies on the surface);
* below 60 mm it is at most ``spacing / sqrt(3)`` (0.58 mm) above it (farther, the bound is
  looser: :class:`VertexDistanceField`): the surface point ``q`` nearest to
  ``p`` lies in a sub-triangle with edges <= ``spacing``; for barycentric weights ``a_k`` of
  ``q``, ``min_k |q - v_k|^2 <= sum_k a_k |q - v_k|^2 = sum_{i<j} a_i a_j |v_i - v_j|^2 <=
  spacing^2 / 3``, and ``|p - v_k| <= D(p) + |q - v_k|``.

Against the exact mesh-to-mesh minimum ``d_min`` of ``distances.csv`` (triangle to triangle),
the smallest vertex value ``m`` of a frame therefore satisfies
``d_min <= m <= d_min + e_max + cover(m)`` (:meth:`VertexDistanceField.cover_of`), plus the
float16 rounding in the file (2^-11 relative, upwards), ``e_max`` the body mesh's longest edge: the body's
closest point lies in a triangle whose corners are within ``e_max`` of it, and ``D`` is
1-Lipschitz (:func:`vertex_sampling_bound_mm`). Intersecting surfaces (``d_min = 0``) give
vertices near 0, never negative (the value is unsigned).

Why hand-written (the sampling, 20 lines): python-fcl/coal answer one query at a time (~10 us
each: 2000 s for 200k vertices x 1000 frames), trimesh's ``closest_point`` is slower still; a k-d
tree of surface samples answers all vertices of a frame in one vectorised call, with a bound
chosen by the spacing. Measured in ``scripts/bench_heatmap.py`` (docs/benchmarks.md).
"""

import math

import numpy as np

from mdh_core.errors import MdhInputError
from mdh_core.geometry.transforms import check_transform

__all__ = [
    "SAMPLE_SPACING_MM",
    "VertexDistanceField",
    "heatmap_case",
    "surface_samples",
    "vertex_distances",
    "vertex_sampling_bound_mm",
]

#: Largest edge of the sub-triangles whose corners sample the car parts (mm): the values are at
#: most SAMPLE_SPACING_MM / sqrt(3) = 0.58 mm above the exact distance (far below the heat map's
#: 10 mm colour steps). Samples: about 1.2 per mm^2 of car-part surface.
SAMPLE_SPACING_MM = 1.0
#: Tiers of the vertex query (coarse to fine, :class:`VertexDistanceField`): cube size (mm) of each
#: coarse tier, and the value (mm) below which a vertex is asked again of the next finer tier.
#: Values below 60 mm are within 0.58 mm of the exact distance, 60-150 mm within 5.8 mm,
#: 150-250 mm within 11.0 mm (the colour scale's steps there are 50 mm); the scale is flat from
#: 250 mm on. (A 3 mm tier up to 250 mm costs 5.6x the old 150 mm limit on crash_hard's head,
#: these three tiers 2.6x: docs/benchmarks.md.)
TIER_CELLS_MM = (12.0, 6.0, 3.0)
TIER_BELOW_MM = (250.0, 150.0, 60.0)
#: Body-side coherence (:meth:`VertexDistanceField.query_points`): the query points are grouped in
#: cubes of this size (mm); one point per cube is asked of the tiers, and a point whose lower
#: bound from it is at least ``TIER_BELOW_MM[0]`` takes its value plus their distance (the distance
#: is 1-Lipschitz) instead of its own query. Widens the bound of the values above 250 mm (blue, the
#: flat end of the colour scale) by ``2 * cell * sqrt(3)`` (10.4 mm); 0 turns it off.
COHERENCE_CELL_MM = 3.0
#: Frames per k-d tree call (bounds the memory of one call to ~50 MB at 200k vertices).
_FRAMES_PER_CALL = 8


def _barycentric_grid(n):
    """(P, 3) barycentric coordinates ``(i, j, n - i - j) / n`` of the corners of ``n^2`` sub-triangles."""
    i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
    keep = i + j <= n
    i, j = i[keep], j[keep]
    return np.stack([i, j, n - i - j], axis=1) / float(n)


def surface_samples(vertices, faces, spacing_mm=SAMPLE_SPACING_MM):
    """Points on a triangle mesh such that every surface point is within ``spacing/sqrt(3)`` of one.

    Parameters
    ----------
    vertices : ndarray (V, 3), mm
    faces : ndarray of int (T, 3)
    spacing_mm : float
        Longest edge of the sub-triangles.

    Returns
    -------
    points : ndarray (P, 3), mm, same frame as ``vertices``
        Every mesh vertex and the corners of each triangle's ``n^2`` sub-triangles (shared
        edges are sampled once per triangle: duplicates are harmless).
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    tri = v[f]  # (T, 3, 3)
    edges = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2).max(axis=1)
    n_sub = np.maximum(1, np.ceil(edges / float(spacing_mm) - 1e-9)).astype(np.int64)
    parts = [v]
    for n in np.unique(n_sub):
        if n == 1:
            continue  # the corners are the mesh's vertices
        w = _barycentric_grid(int(n))  # (P, 3)
        parts.append(np.einsum("pk,tkc->tpc", w, tri[n_sub == n]).reshape(-1, 3))
    return np.concatenate(parts)


def vertex_sampling_bound_mm(vertices, faces, spacing_mm=SAMPLE_SPACING_MM):
    """Bound on (smallest vertex value - exact mesh minimum), mm: longest body edge + spacing/sqrt(3)."""
    v = np.asarray(vertices, dtype=np.float64)
    tri = v[np.asarray(faces, dtype=np.int64)]
    e_max = float(np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2).max())
    return e_max + spacing_mm / math.sqrt(3.0)


class VertexDistanceField:
    """The car parts' distance function, sampled once: vertex distances for any body pose.

    A k-d tree of points on a thin curved part answers slowly for a point that is almost equally
    far from much of the part (a head on the steering wheel's axis: every rim point is a near
    tie), in proportion to the number of points. So the samples are asked in tiers, coarse to
    fine: tier ``k`` keeps one fine sample per ``TIER_CELLS_MM[k]`` cube (the last tier, all
    samples); every vertex is asked of the coarsest tier, and a vertex whose value is below
    ``TIER_BELOW_MM[k]`` is asked again of tier ``k + 1`` (the search bounded by that limit
    plus the tier's cover: no sample beyond it can be the nearest). A tier's value is at most
    ``cover_mm[k] = spacing/sqrt(3) + cell*sqrt(3)`` above the exact distance (the nearest fine
    sample is within ``spacing/sqrt(3)`` of the nearest surface point, its cube's representative
    within ``cell*sqrt(3)`` of it). Hence, for the defaults: a value below 60 mm is within 0.58 mm
    of the exact distance, one in 60-150 mm within 5.8 mm, one in 150-250 mm within 11.0 mm, a
    larger one within 21.4 mm, or
    31.8 mm with the body-side coherence of :meth:`query_points` (:meth:`cover_of`), and none is
    below it.

    Parameters
    ----------
    object_meshes : dict str -> mesh with ``vertices`` (V, 3) and ``faces`` (T, 3), in ``car``, mm
    spacing_mm : float
        :data:`SAMPLE_SPACING_MM` by default.
    """

    def __init__(self, object_meshes, spacing_mm=SAMPLE_SPACING_MM):
        from scipy.spatial import cKDTree

        if not object_meshes:
            raise MdhInputError("no objects to measure the vertex distances to")
        if not (spacing_mm > 0 and math.isfinite(spacing_mm)):
            raise MdhInputError(f"sample spacing {spacing_mm!r} mm: must be a positive number")
        pts = []
        for name, mesh in object_meshes.items():
            v = np.asarray(getattr(mesh, "vertices", None), dtype=np.float64)
            f = np.asarray(getattr(mesh, "faces", None))
            if v.ndim != 2 or v.shape[1:] != (3,) or f.ndim != 2 or f.shape[1:] != (3,) or not len(f):
                raise MdhInputError(f"object {name!r} mesh: not a non-empty triangle mesh")
            pts.append(surface_samples(v, f, spacing_mm))
        s = np.concatenate(pts)
        self.samples_car_mm = s
        self.spacing_mm = float(spacing_mm)
        fine_cover = self.spacing_mm / math.sqrt(3.0)
        self._trees, covers = [], []
        for cell in TIER_CELLS_MM:
            self._trees.append(cKDTree(s[_one_per_cube(s, cell)]))
            covers.append(fine_cover + cell * math.sqrt(3.0))
        self._trees.append(cKDTree(s))
        #: Tier limits (mm): a value below ``tier_mm[k]`` comes from a finer tier than ``k``.
        self.tier_mm = np.array(TIER_BELOW_MM[::-1], dtype=float)  # ascending
        #: ``cover_mm[k]``: bound (mm) on value - exact distance for values in tier band ``k``
        #: (``k = searchsorted(tier_mm, value, 'right')``): finest first.
        self.cover_mm = np.array([fine_cover] + covers[::-1], dtype=float)
        self.coherence_cell_mm = float(COHERENCE_CELL_MM)
        self.cover_mm[-1] += 2.0 * self.coherence_cell_mm * math.sqrt(3.0)

    def cover_of(self, value_mm):
        """Bound (mm) on (value - exact distance) for values from :meth:`query`."""
        return self.cover_mm[np.searchsorted(self.tier_mm, np.asarray(value_mm, float), side="right")]

    def query_points(self, pts_car_mm, workers=-1):
        """Distances (mm, float64) of points in ``car``: upper bounds, at most :meth:`cover_of` above
        the exact distance to the car parts.

        Body-side coherence first (why by hand: no library query uses the Lipschitz bound of a
        distance field between query points): the points are grouped in ``coherence_cell_mm``
        cubes, the first point ``r`` of each cube is asked of the tiers (value ``U_r``, exact
        distance ``D(r) >= U_r - cover(U_r)``), and a point ``v`` with
        ``L = U_r - cover(U_r) - |v - r| >= TIER_BELOW_MM[0]`` gets ``U_r + |v - r|``: never below
        ``D(v)`` (``D(v) <= D(r) + |v - r|``) and at most ``cover(U_r) + 2 |v - r|`` above it. The
        others are asked of the tiers themselves. A head far from every part (most of its
        vertices, most of the time) is then asked at about one point per cube.
        """
        q = np.asarray(pts_car_mm, dtype=np.float64).reshape(-1, 3)
        cell = self.coherence_cell_mm
        if cell <= 0 or len(q) < 2:
            return self._query_tiers(q, workers)
        ijk = np.floor(q / cell).astype(np.int64)
        ijk -= ijk.min(axis=0)
        n = ijk.max(axis=0) + 1
        _, first, inv = np.unique((ijk[:, 0] * n[1] + ijk[:, 1]) * n[2] + ijk[:, 2], return_index=True,
                                  return_inverse=True)
        if len(first) > 0.5 * len(q):  # points sparser than the cubes (a coarse mesh): no gain
            return self._query_tiers(q, workers)
        u_rep = self._query_tiers(q[first], workers)
        tier_cover = self.cover_mm.copy()
        tier_cover[-1] -= 2.0 * cell * math.sqrt(3.0)  # the tiers' own bound, without the coherence
        low_rep = u_rep - tier_cover[np.searchsorted(self.tier_mm, u_rep, side="right")]
        gap = np.linalg.norm(q - q[first][inv], axis=1)
        far = low_rep[inv] - gap >= TIER_BELOW_MM[0]
        out = np.empty(len(q))
        out[far] = u_rep[inv[far]] + gap[far]
        near = np.flatnonzero(~far)
        out[near] = self._query_tiers(q[near], workers)
        return out

    def _query_tiers(self, q, workers):
        """Distances (mm) of points (N, 3) to the nearest sample (tiers, coarse to fine)."""
        if not len(q):
            return np.empty(0)
        d, _ = self._trees[0].query(q, k=1, workers=workers)
        covers = self.cover_mm[::-1]  # coarse first, as the trees (the search limits use covers[1:])
        for k, below in enumerate(TIER_BELOW_MM):
            idx = np.flatnonzero(d < below)
            if not len(idx):
                break
            dk, _ = self._trees[k + 1].query(q[idx], k=1, workers=workers,
                                             distance_upper_bound=below + covers[k + 1] + 1e-9)
            d[idx] = np.minimum(d[idx], dk)
        return d

    def query(self, pts_body_mm, T_car_from_body, workers=-1):
        """Distances (mm) of body points to the nearest car part, per pose.

        Parameters
        ----------
        pts_body_mm : ndarray (V, 3)
            Points (the body's vertices) in the body frame.
        T_car_from_body : ndarray (4, 4) or (F, 4, 4)
        workers : int
            Threads of the k-d tree queries (-1: all cores).

        Returns
        -------
        distance_mm : ndarray (V,) or (F, V), float32
            Upper bounds of the exact point-to-surface distances (float32 rounded up), at most
            :meth:`cover_of` above them.
        """
        T = np.asarray(T_car_from_body, dtype=np.float64)
        single = T.ndim == 2
        T = T[None] if single else T
        check_transform(T, "T_car_from_body")
        p = np.asarray(pts_body_mm, dtype=np.float64)
        out = np.empty((len(T), len(p)), dtype=np.float32)
        for a in range(0, len(T), _FRAMES_PER_CALL):
            Tc = T[a:a + _FRAMES_PER_CALL]
            q = np.einsum("fij,vj->fvi", Tc[:, :3, :3], p) + Tc[:, None, :3, 3]
            out[a:a + len(Tc)] = _float32_up(self.query_points(q, workers)).reshape(len(Tc), len(p))
        return out[0] if single else out


def _one_per_cube(points, cell):
    """Sorted indices of the first point in each occupied ``cell``-sized cube (one 1-D key: fast)."""
    ijk = np.floor(points / cell).astype(np.int64)
    ijk -= ijk.min(axis=0)
    n = ijk.max(axis=0) + 1
    key = (ijk[:, 0] * n[1] + ijk[:, 1]) * n[2] + ijk[:, 2]
    _, first = np.unique(key, return_index=True)
    return np.sort(first)


def _float32_up(values):
    """float64 -> float32 rounded towards +inf (never below the input)."""
    v = np.asarray(values, dtype=np.float64)
    f = v.astype(np.float32)
    low = f.astype(np.float64) < v
    f[low] = np.nextafter(f[low], np.float32(np.inf))
    return f


def vertex_distances(body_mesh, object_meshes, T_car_from_body, spacing_mm=SAMPLE_SPACING_MM, workers=-1):
    """Per frame, each body vertex's distance (mm) to the nearest object: (F, V) float32.

    See :class:`VertexDistanceField` (this builds one and queries every pose).
    """
    field = VertexDistanceField(object_meshes, spacing_mm)
    return field.query(np.asarray(body_mesh.vertices, dtype=np.float64), T_car_from_body, workers=workers)


def heatmap_case(case, poses, body=None, spacing_mm=SAMPLE_SPACING_MM, progress=None, frames=None,
                 vertex_cell_mm=0.0):
    """The vertex distances of one body of a solved case, for ``<body>_vertex_distance.npz``.

    Parameters
    ----------
    case : mdh_core.io.case.Case
    poses : dict str -> mdh_core.io.tables.PoseTrack
    body : str, optional
        Default: the first body with a mesh and poses.
    progress : callable(n_done, n_total), optional
    frames : array_like of int, optional
        Case frames to compute (those with a pose); default every frame of the body's poses.
    vertex_cell_mm : float
        0 (default): every vertex is measured. Else one vertex per cube of this size (mm, in the
        body frame) is measured and its value given to the cube's other vertices (a *sampled*
        file, ``mdh run``'s for ``animation.gif``): a frame's smallest value is still never below
        the exact minimum (it is a measured vertex's), and ``cover_mm`` grows by the cube's
        diagonal (every vertex is within it of its cube's measured vertex; the distance is
        1-Lipschitz).

    Returns
    -------
    mdh_core.io.vertex_distance.VertexDistances
        ``distance_mm`` (F, V) float16, rounded up (as the file stores it).
    """
    from mdh_core.io.mesh import load_mesh_mm
    from mdh_core.io.vertex_distance import VertexDistances, float16_up

    if not case.objects:
        raise MdhInputError(f"{case.path}: no [objects.*] table: nothing to measure the distance to")
    names = [b for b, spec in case.bodies.items() if spec.mesh is not None and b in poses and len(poses[b])]
    if body is None:
        if not names:
            raise MdhInputError(f"{case.path}: no body has both a mesh and poses")
        body = names[0]
    elif body not in names:
        raise MdhInputError(f"{case.path}: body {body!r} has no mesh or no poses")
    if not (np.isfinite(vertex_cell_mm) and vertex_cell_mm >= 0):
        raise MdhInputError(f"vertex_cell_mm {vertex_cell_mm!r}: give a cube size >= 0 mm")
    track = poses[body]
    mesh = load_mesh_mm(case.bodies[body].mesh, body)
    field = VertexDistanceField({n: load_mesh_mm(o.mesh, n) for n, o in case.objects.items()}, spacing_mm)
    order = np.argsort(track.frame, kind="stable")
    if frames is not None:
        order = order[np.isin(track.frame[order], np.asarray(frames, np.int64))]
    frames, T = track.frame[order], track.T_car_from_body[order]
    verts = np.asarray(mesh.vertices, float)
    cover = np.asarray(field.cover_mm, float)
    if vertex_cell_mm > 0:
        _, rep, inverse = np.unique(np.floor(verts / vertex_cell_mm).astype(np.int64), axis=0,
                                    return_index=True, return_inverse=True)
        inverse = inverse.reshape(-1)
        query_verts = verts[rep]
        cover = cover + vertex_cell_mm * math.sqrt(3.0)
    else:
        query_verts, inverse = verts, None
    # float16 as stored (2 bytes a vertex and frame), rounded up chunk by chunk
    d = np.empty((len(frames), len(verts)), dtype=np.float16)
    step = 4 * _FRAMES_PER_CALL
    for a in range(0, len(frames), step):
        chunk = float16_up(field.query(query_verts, T[a:a + step]))
        d[a:a + step] = chunk if inverse is None else chunk[:, inverse]
        if progress is not None:
            progress(min(a + step, len(frames)), len(frames))
    return VertexDistances(body, frames, np.asarray(case.time_ms(frames), float), d,
                           np.asarray(mesh.vertices, np.float32), cover, field.tier_mm, float(vertex_cell_mm))
