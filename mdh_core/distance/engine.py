"""Exact minimum distance between a moving body's mesh and static car parts, per frame.

The paper measured the distance from each *vertex* of the head scan to the car part, which
depends on the scan density. mdh computes the exact triangle-to-triangle minimum distance
between the two meshes with a bounding-volume hierarchy (OBBRSS) built once per mesh:
``coal`` (the maintained successor of FCL) when it is installed, else ``python-fcl``.
The body is moved by ``T_car_from_body`` each frame; the objects are in ``car``.

Interpenetration: where the surfaces intersect the distance is reported as **0** (never a
positive value, never a negative depth: mesh-mesh penetration depth is not defined for open
scans), and both closest points are set to one point of the intersection.

``mode="vertices"`` is the paper's method, done exactly: the minimum over the body's vertices
of the point-to-surface distance to the object (vertices are given to the BVH as point
triangles), for the validation study.

:func:`distance_brute_force` and :func:`vertex_distance_brute_force` are vectorised numpy
references (every triangle pair), used by the tests; they are O(N*M), for small meshes only.
"""

import multiprocessing
import os
import tempfile

import numpy as np

from mdh_core.errors import MdhGeometryError, MdhInputError
from mdh_core.geometry.transforms import check_transform

__all__ = [
    "MODES", "DistanceEngine", "compute_distances", "distance_command",
    "distance_brute_force", "vertex_distance_brute_force", "closest_points_segments",
    "available_backends", "default_workers",
]

MODES = ("exact", "vertices")
# --- named tolerances and tuning constants, with their units ---------------------------------
#: A BVH distance at or below this triggers an intersection test (mm); intersecting surfaces
#: then report exactly 0. Well above the round-off of a triangle distance, far below any
#: meaningful clearance.
CONTACT_CHECK_MM = 1e-6
#: Squared lengths below this are treated as zero in the brute-force segment tests (mm^2).
_BRUTE_EPS_MM2 = 1e-18
#: Triangle pairs per chunk in the brute-force references (memory bound, ~100 MB).
_BRUTE_CHUNK_PAIRS = 200_000
#: BVHs are built in two processes at once when the meshes have at least this many
#: triangles in all (below it a process start costs more than it saves).
PARALLEL_BUILD_MIN_TRIANGLES = 200_000
#: Frames are queried in parallel processes when there are at least this many.
PARALLEL_MIN_FRAMES = 200
#: Frames per work unit sent back by a query worker (progress granularity).
_FRAMES_PER_CHUNK = 25


def default_workers():
    """Number of processes for building and querying: the usable CPU cores (at most 8),
    capped by ``MDH_MAX_WORKERS`` (:func:`mdh_core.cpus.usable_cpus`)."""
    from mdh_core.cpus import usable_cpus

    return min(usable_cpus(), 8)


def _fork_context():
    """The ``fork`` multiprocessing context, or None where fork is unavailable (Windows, macOS
    defaults): the BVHs are shared with the workers copy-on-write, never pickled."""
    try:
        return multiprocessing.get_context("fork")
    except ValueError:
        return None


# ----------------------------------------------------------------------------- BVH backends
class _CoalBackend:
    """coal (``pip install coal``): OBBRSS BVH; builds ~2.5x faster than python-fcl."""

    name = "coal"

    def __init__(self):
        import coal
        self._coal = coal
        self._dreq = coal.DistanceRequest()
        self._creq = coal.CollisionRequest(coal.CollisionRequestFlag.CONTACT, 1)
        self._identity = coal.Transform3s()

    def build(self, vertices, faces):
        model = self._coal.BVHModelOBBRSS()
        model.beginModel(len(faces), len(vertices))
        model.addVertices(np.ascontiguousarray(vertices, dtype=np.float64))
        model.addTriangles(np.ascontiguousarray(faces, dtype=np.int64))
        model.endModel()
        return model

    can_save = True

    def save(self, model, path):
        model.saveToBinary(str(path))

    def load(self, path):
        model = self._coal.BVHModelOBBRSS()
        model.loadFromBinary(str(path))
        return model

    def pose(self, R, t):
        return self._coal.Transform3s(np.ascontiguousarray(R), np.ascontiguousarray(t))

    def distance(self, body, pose, obj):
        res = self._coal.DistanceResult()
        d = self._coal.distance(body, pose, obj, self._identity, self._dreq, res)
        # coal returns both nearest points in the world (car) frame
        return float(d), np.array(res.getNearestPoint1()), np.array(res.getNearestPoint2())

    def contact(self, body, pose, obj):
        res = self._coal.CollisionResult()
        self._coal.collide(body, pose, obj, self._identity, self._creq, res)
        if not res.isCollision():
            return None
        c = res.getContact(0)
        return int(c.b1), int(c.b2)


class _FclBackend:
    """python-fcl 0.7 (``import fcl``): OBBRSS BVH."""

    name = "fcl"
    can_save = False

    def __init__(self):
        import fcl
        self._fcl = fcl
        self._dreq = fcl.DistanceRequest(enable_nearest_points=True)
        self._creq = fcl.CollisionRequest(num_max_contacts=1, enable_contact=True)

    def build(self, vertices, faces):
        model = self._fcl.BVHModel()
        model.beginModel(len(vertices), len(faces))
        model.addSubModel(np.ascontiguousarray(vertices, dtype=np.float64),
                          np.ascontiguousarray(faces, dtype=np.int64))
        model.endModel()
        return self._fcl.CollisionObject(model, self._fcl.Transform())

    def pose(self, R, t):
        return self._fcl.Transform(np.ascontiguousarray(R), np.ascontiguousarray(t))

    def distance(self, body, pose, obj):
        body.setTransform(pose)
        res = self._fcl.DistanceResult()
        d = self._fcl.distance(body, obj, self._dreq, res)
        # python-fcl 0.7 returns nearest points in the world frame (checked by the tests)
        return float(d), np.array(res.nearest_points[0]), np.array(res.nearest_points[1])

    def contact(self, body, pose, obj):
        body.setTransform(pose)
        res = self._fcl.CollisionResult()
        n = self._fcl.collide(body, obj, self._creq, res)
        # only the triangle ids are used: python-fcl's mesh-mesh contact ``pos`` is not on
        # both surfaces (found by the tests)
        return (int(res.contacts[0].b1), int(res.contacts[0].b2)) if n else None


_BACKENDS = {"coal": _CoalBackend, "fcl": _FclBackend}


def available_backends():
    """Names of the installed BVH backends, preferred first (subset of ``("coal", "fcl")``)."""
    out = []
    for name, cls in _BACKENDS.items():
        try:
            cls()
        except ImportError:
            continue
        out.append(name)
    return out


def _make_backend(name=None):
    if name is not None:
        if name not in _BACKENDS:
            raise MdhInputError(f"unknown distance backend {name!r}; use one of {', '.join(_BACKENDS)}")
        return _BACKENDS[name]()
    for cls in _BACKENDS.values():
        try:
            return cls()
        except ImportError:
            continue
    raise MdhInputError("no BVH library installed: pip install coal (or python-fcl)")


def _mesh_arrays(mesh, what):
    v = np.asarray(getattr(mesh, "vertices", None) if mesh is not None else None, dtype=np.float64)
    f = np.asarray(getattr(mesh, "faces", None) if mesh is not None else None)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0 or f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
        raise MdhInputError(f"{what}: not a non-empty triangle mesh")
    return v, f.astype(np.int64)


def _spread_bits_10(x):
    """Spread the low 10 bits of each integer in ``x`` so that two zero bits follow each bit."""
    x = np.asarray(x, dtype=np.uint32) & 0x3FF
    x = (x | (x << 16)) & 0x30000FF
    x = (x | (x << 8)) & 0x300F00F
    x = (x | (x << 4)) & 0x30C30C3
    return (x | (x << 2)) & 0x9249249


_MORTON_LUT = _spread_bits_10(np.arange(1024))


def _faces_in_morton_order(vertices, faces):
    """``faces`` sorted by the Morton (Z-order) code of their first vertex on a 1024^3 grid.

    Neighbouring leaves of the BVH then sit close together in memory, which makes the
    traversal 5-15 % faster (measured on the benchmark meshes; more on a scan whose faces
    are shuffled). Costs about 20 ms per 300k faces. Hand-written because it is ten lines of
    bit arithmetic, not worth a dependency.
    """
    p = np.ascontiguousarray(vertices[faces[:, 0]].T)  # (3, F): row reductions are fast
    lo, hi = p.min(axis=1), p.max(axis=1)
    span = float(np.max(hi - lo))
    if not np.isfinite(span) or span <= 0:
        return faces
    q = ((p - lo[:, None]) * (1023.0 / span)).astype(np.int32)
    code = _MORTON_LUT[q[0]] | (_MORTON_LUT[q[1]] << 1) | (_MORTON_LUT[q[2]] << 2)
    return faces[np.argsort(code, kind="stable")]


def _build_and_save(backend_name, meshes, paths):
    """Forked child: build BVHs and save them in binary form (then the parent loads them)."""
    backend = _make_backend(backend_name)
    for (v, f), path in zip(meshes, paths):
        backend.save(backend.build(v, f), path)


def _start(process):
    """Start a process; False where that is not allowed (e.g. inside a daemonic worker)."""
    try:
        process.start()
    except (AssertionError, OSError):
        return False
    return True


#: Size of a saved coal OBBRSS BVH per triangle (measured: 608 bytes), with a margin.
_BVH_BYTES_PER_TRIANGLE = 800
_SHM = "/dev/shm"


def _scratch_dir(n_triangles):
    """Folder for handing BVHs between processes: RAM-backed /dev/shm when it has room
    (saving there is 3x faster than on disk), else the default temporary folder."""
    try:
        st = os.statvfs(_SHM)
    except (AttributeError, OSError):
        return None
    if not os.access(_SHM, os.W_OK) or st.f_bavail * st.f_frsize < 2 * _BVH_BYTES_PER_TRIANGLE * n_triangles:
        return None
    return _SHM


def _build_all(backend, meshes, workers):
    """BVHs for ``meshes`` [(vertices, faces), ...], in two processes when it pays (coal).

    The largest mesh is built here; the others, in a forked process at the same time, unless
    they are together more than the largest (then the split is greedy by triangle count).
    A failed child is not fatal: whatever it did not deliver is built here.
    """
    sizes = [len(f) for _, f in meshes]
    ctx = _fork_context()
    if workers < 2 or len(meshes) < 2 or ctx is None or not backend.can_save \
            or sum(sizes) < PARALLEL_BUILD_MIN_TRIANGLES:
        return [backend.build(v, f) for v, f in meshes]
    mine, theirs, load = [], [], [0, 0]
    for i in sorted(range(len(meshes)), key=lambda i: -sizes[i]):
        (mine if load[0] <= load[1] else theirs).append(i)
        load[0 if load[0] <= load[1] else 1] += sizes[i]
    models = [None] * len(meshes)
    with tempfile.TemporaryDirectory(prefix="mdh_bvh_", dir=_scratch_dir(sum(sizes[i] for i in theirs))) as tmp:
        paths = [os.path.join(tmp, f"{i}.bvh") for i in theirs]
        child = ctx.Process(target=_build_and_save, args=(backend.name, [meshes[i] for i in theirs], paths))
        started = _start(child)
        for i in mine:
            models[i] = backend.build(*meshes[i])
        if started:
            child.join()
            for i, path in zip(theirs, paths):
                if child.exitcode == 0 and os.path.isfile(path):
                    models[i] = backend.load(path)
    return [m if m is not None else backend.build(*meshes[i]) for i, m in enumerate(models)]


# ----------------------------------------------------------------------------- the engine
class DistanceEngine:
    """BVHs of one body and of the objects, built once; exact distances per body pose.

    Parameters
    ----------
    body_mesh : trimesh.Trimesh
        The moving body (e.g. the head) in its own frame, mm.
    object_meshes : dict str -> trimesh.Trimesh
        Static car parts in ``car``, mm.
    mode : {"exact", "vertices"}
        ``"exact"``: triangle-to-triangle minimum distance. ``"vertices"``: the paper's method,
        minimum over the body's vertices of the distance to the object surface.
    backend : {"coal", "fcl"}, optional
        Default: coal if installed, else python-fcl.
    workers : int, optional
        Processes used to build the BVHs (coal only: a forked process builds some and hands
        them over as binary files). Default :func:`default_workers`; 1 builds serially.
    """

    def __init__(self, body_mesh, object_meshes, mode="exact", backend=None, workers=None):
        if mode not in MODES:
            raise MdhInputError(f"distance mode {mode!r}; use one of {', '.join(MODES)}")
        if not object_meshes:
            raise MdhInputError("no objects to measure the distance to")
        self.mode = mode
        self._backend = _make_backend(backend)
        self.backend = self._backend.name
        v, f = _mesh_arrays(body_mesh, "body mesh")
        if mode == "vertices":
            # each vertex becomes a point triangle (i, i, i): the BVH then measures
            # point-to-triangle distances, i.e. exactly the paper's per-vertex distance
            idx = np.arange(len(v), dtype=np.int64)
            f = np.column_stack([idx, idx, idx])
        # faces in Morton order: the triangle ids returned by contact queries index these
        self._body_vf = (v, _faces_in_morton_order(v, f))
        self._objects_vf = {}
        for name, mesh in object_meshes.items():
            ov, of = _mesh_arrays(mesh, f"object {name!r} mesh")
            self._objects_vf[str(name)] = (ov, _faces_in_morton_order(ov, of))
        models = _build_all(self._backend, [self._body_vf, *self._objects_vf.values()],
                            default_workers() if workers is None else int(workers))
        self._body = models[0]
        self._objects = dict(zip(self._objects_vf, models[1:]))

    @property
    def object_names(self):
        """Names of the objects, in the order they were given."""
        return list(self._objects)

    def query(self, T_car_from_body):
        """Minimum distance and closest points of the body to every object at one pose.

        Parameters
        ----------
        T_car_from_body : array-like, shape (4, 4)
            Pose of the body in ``car`` (mm).

        Returns
        -------
        dict str -> (distance_mm, pt_body_car_mm, pt_object_car_mm)
            ``distance_mm`` >= 0 (0 where the surfaces intersect); the closest point on the
            body and on the object, both in ``car``, shape (3,), ``distance_mm`` apart.
        """
        return self._query(check_transform(T_car_from_body, "T_car_from_body"))

    def _query(self, T):
        """:meth:`query` for a transform already checked (float64, (4, 4))."""
        pose = self._backend.pose(T[:3, :3], T[:3, 3])
        out = {}
        for name, obj in self._objects.items():
            d, p_body, p_obj = self._backend.distance(self._body, pose, obj)
            if d <= CONTACT_CHECK_MM:
                pair = self._backend.contact(self._body, pose, obj)
                if pair is not None:
                    hit = self._intersection_point(T, name, *pair)
                    d, p_body, p_obj = 0.0, hit, hit.copy()
                else:
                    d = max(d, 0.0)
            out[name] = (d, p_body, p_obj)
        return out

    def _intersection_point(self, T_car_from_body, name, i_body, i_obj):
        """A point (car, mm) where body triangle ``i_body`` meets object triangle ``i_obj``."""
        bv, bf = self._body_vf
        tri_body = bv[bf[i_body]] @ T_car_from_body[:3, :3].T + T_car_from_body[:3, 3]
        if self.mode == "vertices":
            return tri_body[0]  # a point triangle: the vertex itself lies on the object
        ov, of = self._objects_vf[name]
        _, pa, pb = _tri_tri_closest(tri_body[None], ov[of[i_obj]][None])
        return 0.5 * (pa[0] + pb[0])


def compute_distances(body_mesh, object_meshes, frames, T_car_from_body, mode="exact",
                      progress=None, time_ms=None, body_name="body", backend=None, workers=None):
    """Per-frame minimum distances of one body to every object.

    Parameters
    ----------
    body_mesh : trimesh.Trimesh
        Body mesh in its own frame (mm).
    object_meshes : dict str -> trimesh.Trimesh
        Object meshes in ``car`` (mm).
    frames : array-like of int, shape (F,)
        Frames with a pose (missing frames simply have no entry).
    T_car_from_body : array-like, shape (F, 4, 4)
    mode : {"exact", "vertices"}
    progress : callable(n_done, n_total), optional
        Called after each frame.
    time_ms : array-like, shape (F,), optional
        Time of each frame (ms); default NaN.
    body_name : str
    backend : {"coal", "fcl"}, optional
    workers : int, optional
        Processes (default :func:`default_workers`): BVHs are built two at a time and, from
        ``PARALLEL_MIN_FRAMES`` frames on, frames are shared among forked workers.

    Returns
    -------
    mdh_core.io.tables.DistanceRows
        One row per (frame, object), frames in the given order, objects in dict order.
    """
    from mdh_core.io.tables import DistanceRows

    frames = np.asarray(frames, dtype=np.int64).reshape(-1)
    T = np.asarray(T_car_from_body, dtype=float)
    if T.shape != (len(frames), 4, 4):
        raise MdhInputError(f"T_car_from_body: expected shape ({len(frames)}, 4, 4), got {T.shape}")
    _check_transforms(T, frames)
    time_ms = np.full(len(frames), np.nan) if time_ms is None else np.asarray(time_ms, dtype=float)
    workers = default_workers() if workers is None else max(1, int(workers))
    engine = DistanceEngine(body_mesh, object_meshes, mode=mode, backend=backend, workers=workers)
    names = engine.object_names
    d_mm, p_body, p_obj = _query_all(engine, T, workers, progress)
    n = len(frames) * len(names)
    d_mm, p_body, p_obj = d_mm.reshape(n), p_body.reshape(n, 3), p_obj.reshape(n, 3)
    return DistanceRows(
        np.repeat(frames, len(names)), np.repeat(time_ms, len(names)),
        np.array([body_name] * n, dtype=object), np.array(names * len(frames), dtype=object),
        d_mm, p_body, p_obj)


def _check_transforms(T, frames):
    """Check every pose at once (cheap); on failure, name the first bad frame."""
    try:
        check_transform(T, "T_car_from_body")
    except MdhInputError:
        for f, Ti in zip(frames, T):
            check_transform(Ti, f"T_car_from_body of frame {f}")
        raise


def _query_chunk(engine, T, idx):
    """Distances (k, O) and closest points (k, O, 3) of frames ``idx``."""
    names = engine.object_names
    d = np.empty((len(idx), len(names)))
    pb = np.empty((len(idx), len(names), 3))
    po = np.empty((len(idx), len(names), 3))
    for r, i in enumerate(idx):
        res = engine._query(T[i])  # checked by compute_distances
        for j, name in enumerate(names):
            d[r, j], pb[r, j], po[r, j] = res[name]
    return d, pb, po


def _query_worker(engine, T, chunks, conn):
    """Forked worker: query its chunks, send ``(chunk number, result)`` after each."""
    try:
        for c, idx in chunks:
            conn.send((c, _query_chunk(engine, T, idx)))
    except Exception as exc:  # reported to the parent, which recomputes the chunk
        conn.send((None, f"{type(exc).__name__}: {exc}"))
    finally:
        conn.close()


def _query_all(engine, T, workers, progress):
    """Query every pose; chunks of frames are dealt round-robin to forked workers (the BVHs
    are shared copy-on-write) and the parent, so near and far frames are spread evenly."""
    F = len(T)
    chunks = [np.arange(a, min(a + _FRAMES_PER_CHUNK, F)) for a in range(0, F, _FRAMES_PER_CHUNK)]
    results = [None] * len(chunks)
    done = [0]

    def report(c, res):
        results[c] = res
        done[0] += len(chunks[c])
        if progress is not None:
            progress(done[0], F)

    ctx = _fork_context()
    n_proc = min(workers, len(chunks)) if F >= PARALLEL_MIN_FRAMES and ctx is not None else 1
    procs = []
    for w in range(1, n_proc):
        recv, send = ctx.Pipe(duplex=False)
        p = ctx.Process(target=_query_worker, args=(engine, T, [(c, chunks[c]) for c in range(w, len(chunks), n_proc)], send))
        started = _start(p)
        send.close()
        if started:
            procs.append((p, recv))
        else:
            recv.close()  # its chunks are done below, in this process

    def drain(block):
        for p, recv in procs:
            while not recv.closed and (block or recv.poll()):
                try:
                    c, res = recv.recv()
                except EOFError:
                    recv.close()
                    break
                if c is not None:
                    report(c, res)

    for c in range(0, len(chunks), n_proc):
        report(c, _query_chunk(engine, T, chunks[c]))
        drain(block=False)
    drain(block=True)
    for p, _ in procs:
        p.join()
    for c, res in enumerate(results):  # a worker that failed or died: do its part here
        if res is None:
            report(c, _query_chunk(engine, T, chunks[c]))
    if F == 0:
        k = len(engine.object_names)
        return np.zeros((0, k)), np.zeros((0, k, 3)), np.zeros((0, k, 3))
    return tuple(np.concatenate([r[i] for r in results]) for i in range(3))


# ----------------------------------------------------------------------------- mdh distance
def _curves(rows, several_bodies):
    """Plot curves ``{label: (frame, time_ms, distance_mm)}`` per (body, object) of a distances table."""
    curves = {}
    for body in dict.fromkeys(rows.body):
        for obj in dict.fromkeys(rows.object):
            m = (rows.body == body) & (rows.object == obj)
            if np.any(m):
                label = f"{body} \u2013 {obj}" if several_bodies else obj
                curves[label] = (rows.frame[m], rows.time_ms[m], rows.distance_mm[m])
    return curves


def distance_command(case_path, poses_path, out_dir, mode="exact", progress=None, cfc=None, plotter=None):
    """The ``mdh distance CASE --poses POSES --out DIR`` pipeline.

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
        distance series CFC-filtered (``mdh_core.crashlab.cfc``); the unfiltered outputs are always written.
    plotter : mdh_core.show.plotproc.PlotProcess, optional
        Draws the graphs; default: one started here. The CLI starts it before importing
        anything heavy, so that matplotlib's import runs on the other core.

    Returns
    -------
    mdh_core.io.tables.DistanceRows
        The rows written (unfiltered).

    Raises
    ------
    MdhInputError
        Bad case, meshes or poses; no body with a mesh and a pose; no objects.
    """
    from mdh_core.show.plotproc import PlotProcess

    if mode not in MODES:
        raise MdhInputError(f"distance mode {mode!r}; use one of {', '.join(MODES)}")
    if plotter is not None:
        return _distance_command(case_path, poses_path, out_dir, mode, progress, cfc, plotter)
    # started first, while this process is small: it imports matplotlib on the other core
    # while the meshes load and the BVHs are built
    with PlotProcess() as plotter:
        return _distance_command(case_path, poses_path, out_dir, mode, progress, cfc, plotter)


def _distance_command(case_path, poses_path, out_dir, mode, progress, cfc, plotter):
    from pathlib import Path

    from mdh_core.io.case import load_case
    from mdh_core.io.mesh import load_mesh_mm
    from mdh_core.io.tables import DistanceRows, read_poses, write_distances

    case = load_case(case_path, need_meshes=True)
    if not case.objects:
        raise MdhInputError(f"{case.path}: no [objects.*] table: nothing to measure the distance to")
    poses = read_poses(poses_path)
    bodies = [b for b in case.bodies.values() if b.mesh is not None]
    if not bodies:
        raise MdhInputError(f"{case.path}: no body has a mesh")
    missing = [b.name for b in bodies if b.name not in poses or len(poses[b.name]) == 0]
    if len(missing) == len(bodies):
        raise MdhInputError(f"{poses_path}: no pose rows for body {missing[0]!r} of the case")
    objects = {name: load_mesh_mm(spec.mesh, name) for name, spec in case.objects.items()}
    parts = []
    for body in bodies:
        if body.name not in poses or len(poses[body.name]) == 0:
            continue
        track = poses[body.name]
        mesh = load_mesh_mm(body.mesh, body.name)
        parts.append(compute_distances(mesh, objects, track.frame, track.T_car_from_body, mode=mode,
                                       progress=progress, time_ms=case.time_ms(track.frame),
                                       body_name=body.name))
    rows = DistanceRows(*(np.concatenate([getattr(p, fld) for p in parts]) for fld in
                          ("frame", "time_ms", "body", "object", "distance_mm", "body_xyz_mm", "object_xyz_mm")))
    out_dir = Path(out_dir)
    write_distances(out_dir / "distances.csv", rows)
    curves = _curves(rows, len(bodies) > 1)
    title = f"Minimum distance ({'exact mesh-mesh' if mode == 'exact' else 'vertex method'})"
    plotter.plot_min_distance(curves, out_dir / "min_distance.png", title=title)
    if cfc is not None:
        from mdh_core.crashlab.cfc import filter_distance_rows, filtered_name
        frows = filter_distance_rows(rows, case.fps, cfc)
        write_distances(out_dir / filtered_name("distances.csv", cfc), frows)
        plotter.plot_min_distance(_curves(frows, len(bodies) > 1), out_dir / filtered_name("min_distance.png", cfc),
                                  title=f"{title}, CFC {cfc:g}")
    return rows


# ----------------------------------------------------------------------------- brute force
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
    a_ok, e_ok = a > _BRUTE_EPS_MM2, e > _BRUTE_EPS_MM2
    a_safe, e_safe = np.where(a_ok, a, 1.0), np.where(e_ok, e, 1.0)
    denom = a * e - b * b
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(denom > _BRUTE_EPS_MM2 * np.maximum(a * e, 1.0), np.clip((b * f - c * e) / denom, 0, 1), 0.0)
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


def _tri_tri_closest(ta, tb):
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
    rows = max(1, _BRUTE_CHUNK_PAIRS // len(tb))
    best = (np.inf, None, None)
    for i0 in range(0, len(ta), rows):
        chunk = ta[i0:i0 + rows]
        a = np.repeat(chunk, len(tb), axis=0)
        b = np.tile(tb, (len(chunk), 1, 1))
        d, pa, pb = _tri_tri_closest(a, b)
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
    rows = max(1, _BRUTE_CHUNK_PAIRS // len(tb))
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
