"""Exact minimum distance between a moving body's mesh and static car parts, per frame.

The paper measured the distance from each *vertex* of the head scan to the car part, which
depends on the scan density. mdh computes the exact triangle-to-triangle minimum distance
between the two meshes with a bounding-volume hierarchy (OBBRSS) built once per mesh:
``python-fcl`` (required), or ``coal`` (the maintained successor of FCL, the optional extra
``mdh-crashlab[coal]``) when it is installed: same distances, its BVH build is ~1.5x faster and
runs in two processes; 318 MB installed against python-fcl's 43 MB (README "Install footprint").
The body is moved by ``T_car_from_body`` each frame; the objects are in ``car``.

Interpenetration: where the surfaces intersect the distance is reported as **0** (never a
positive value, never a negative depth: mesh-mesh penetration depth is not defined for open
scans), and both closest points are set to one point of the intersection.

``mode="vertices"`` is the paper's method, done exactly: the minimum over the body's vertices
of the point-to-surface distance to the object (vertices are given to the BVH as point
triangles), for the validation study.

:mod:`mdh_core.distance.brute` keeps the brute-force references beside this fast path (every
triangle pair, vectorised numpy), for the tests; they are O(N*M), for small meshes only.
"""

import multiprocessing
import os
import tempfile

import numpy as np

from mdh_core.distance.brute import tri_tri_closest
from mdh_core.errors import MdhInputError
from mdh_core.geometry.transforms import check_transform

__all__ = ["MODES", "DistanceEngine", "compute_distances", "available_backends", "default_workers"]

MODES = ("exact", "vertices")
# --- named tolerances and tuning constants, with their units ---------------------------------
#: A BVH distance at or below this triggers an intersection test (mm); intersecting surfaces
#: then report exactly 0. Well above the round-off of a triangle distance, far below any
#: meaningful clearance.
CONTACT_CHECK_MM = 1e-6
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
    """coal (optional: ``pip install 'mdh-crashlab[coal]'``): OBBRSS BVH; builds ~1.5x faster than python-fcl."""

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
        try:
            return _BACKENDS[name]()
        except ImportError:
            hint = "'mdh-crashlab[coal]'" if name == "coal" else "'python-fcl>=0.7,<0.8'"
            raise MdhInputError(f"distance backend {name!r} is not installed: pip install {hint}") from None
    for cls in _BACKENDS.values():
        try:
            return cls()
        except ImportError:
            continue
    raise MdhInputError("no BVH library installed for mesh distances: pip install 'python-fcl>=0.7,<0.8' "
                        "(or 'mdh-crashlab[coal]')")


def _mesh_arrays(mesh, what):
    v = np.asarray(getattr(mesh, "vertices", None) if mesh is not None else None, dtype=np.float64)
    f = np.asarray(getattr(mesh, "faces", None) if mesh is not None else None)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0 or f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
        raise MdhInputError(f"{what}: not a non-empty triangle mesh")
    return v, f.astype(np.int64)


def spread_bits_10(x):
    """Spread the low 10 bits of each integer in ``x`` so that two zero bits follow each bit."""
    x = np.asarray(x, dtype=np.uint32) & 0x3FF
    x = (x | (x << 16)) & 0x30000FF
    x = (x | (x << 8)) & 0x300F00F
    x = (x | (x << 4)) & 0x30C30C3
    return (x | (x << 2)) & 0x9249249


_MORTON_LUT = spread_bits_10(np.arange(1024))


def faces_in_morton_order(vertices, faces):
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


def _build_and_save(backend_name, meshes, paths, parent_pid=None):
    """Forked child: build BVHs and save them in binary form (then the parent loads them)."""
    from mdh_core.procs import die_with_parent

    die_with_parent(parent_pid)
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
SHM_DIR = "/dev/shm"


def bvh_scratch_dir(n_triangles):
    """Folder for handing BVHs between processes: RAM-backed /dev/shm when it has room
    (saving there is 3x faster than on disk), else the default temporary folder."""
    try:
        st = os.statvfs(SHM_DIR)
    except (AttributeError, OSError):
        return None
    if not os.access(SHM_DIR, os.W_OK) or st.f_bavail * st.f_frsize < 2 * _BVH_BYTES_PER_TRIANGLE * n_triangles:
        return None
    return SHM_DIR


#: Prefix of the BVH hand-over folders: ``mdh_bvh_<PID>_...`` (the PID of the run that made it).
BVH_PREFIX = "mdh_bvh_"


def remove_stale_bvh_dirs(scratch=None):
    """Remove the BVH hand-over folders in ``scratch`` (default: the temporary folder) whose run is
    gone (killed before it could remove them); returns the folders removed."""
    import re
    import shutil

    folder = scratch or tempfile.gettempdir()
    removed = []
    try:
        names = os.listdir(folder)
    except OSError:
        return removed
    for name in names:
        m = re.match(rf"^{BVH_PREFIX}(\d+)_", name)
        if not m:
            continue
        pid = int(m.group(1))
        if pid == os.getpid():
            continue
        try:
            os.kill(pid, 0)
            continue  # alive
        except ProcessLookupError:
            pass
        except PermissionError:
            continue
        shutil.rmtree(os.path.join(folder, name), ignore_errors=True)
        removed.append(os.path.join(folder, name))
    return removed


def _build_all(backend, meshes, workers):
    """BVHs for ``meshes`` [(vertices, faces), ...], in two processes when it pays (coal).

    The largest mesh is built here; the others, in a forked process at the same time, unless
    they are together more than the largest (then the split is greedy by triangle count).
    A failed child is not fatal: whatever it did not deliver is built here.
    """
    for folder in (SHM_DIR, None):  # what killed runs left
        remove_stale_bvh_dirs(folder)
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
    scratch = bvh_scratch_dir(sum(sizes[i] for i in theirs))
    with tempfile.TemporaryDirectory(prefix=f"{BVH_PREFIX}{os.getpid()}_", dir=scratch) as tmp:
        paths = [os.path.join(tmp, f"{i}.bvh") for i in theirs]
        child = ctx.Process(target=_build_and_save, args=(backend.name, [meshes[i] for i in theirs], paths,
                                                          os.getpid()))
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
        Default: coal if installed (the extra ``[coal]``), else python-fcl (required).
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
        self._body_vf = (v, faces_in_morton_order(v, f))
        self._objects_vf = {}
        for name, mesh in object_meshes.items():
            ov, of = _mesh_arrays(mesh, f"object {name!r} mesh")
            self._objects_vf[str(name)] = (ov, faces_in_morton_order(ov, of))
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
        _, pa, pb = tri_tri_closest(tri_body[None], ov[of[i_obj]][None])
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


def _query_worker(engine, T, chunks, conn, parent_pid=None, inherited=()):
    """Forked worker: query its chunks, send ``(chunk number, result)`` after each. It dies with its
    parent and closes the pipe ends it inherited (its own read end, the earlier workers')."""
    from mdh_core.procs import die_with_parent

    die_with_parent(parent_pid)
    for other in inherited:
        other.close()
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
        p = ctx.Process(target=_query_worker, args=(engine, T, [(c, chunks[c]) for c in range(w, len(chunks), n_proc)],
                                                   send, os.getpid(), [recv] + [r for _, r in procs]))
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
