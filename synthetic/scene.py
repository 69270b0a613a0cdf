"""The synthetic world in numpy: meshes, targets, per-frame poses, visibility and exact truth.

Everything the renderer draws and every truth file comes from one :class:`World`, built by
:func:`build_world` from a :class:`synthetic.scenario.Scenario`, deterministically from its seed
(one random stream per purpose, :mod:`synthetic.world`'s, whose head, trajectory, camera layout
and motion, car-target candidates and seeds it shares with the numpy fast path). No bpy.

Frames: ``car`` (x forward, y right, z down, mm; the renderer's world), each body's own frame
(its mesh and targets), OpenCV ``cam_<id>``. See ``docs/synthetic.md``.

Targets
-------
A target is a flat card (a disc on a body, a square on the car) tangent to the surface and
``TARGET_STANDOFF_MM`` proud of it, carrying the printed pattern (quadrant or dot of radius
``diameter_mm / 2``) as an image texture. Its **centre** is the 3-D centre of the card's
pattern, and its truth position in an image is the exact OpenCV projection (with distortion) of
that point. Pattern axes on the card: ``ex`` (pattern x, image "right" when seen head-on) and
``ey = cross(-n, ex)`` (pattern y, "down"), ``n`` the card's outward normal.

Visibility (a truth row exists)
-------------------------------
In front of the camera; the centre at least ``apparent radius + IMAGE_MARGIN_PX`` inside the
image; the normal within ``MAX_VIEW_ANGLE_DEG`` of the direction to the camera; and the segments
from the camera centre to the centre and to ``N_RIM_RAYS`` points on a circle of
``RIM_RAY_FACTOR`` x the pattern radius hit no mesh (bodies at their pose, car parts) and not the
deployed occluder. A target crossed by a shadow edge (some of those points lit by a sun, some
not, :func:`partly_shadowed`) has no row either: the edge moves its apparent centre (1.2 px for
the B-pillar's shadow on car target C03 of ``sled_6dof``). Cards cast no shadows in this test.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation, Slerp

from mdh_core.errors import MdhInputError
from mdh_core.geometry.camera import Camera, project_car_points
from mdh_core.geometry.transforms import transform_from
from mdh_core.io.mesh import load_mesh_mm
from mdh_core.io.tables import Tracks

from synthetic import meshes as _meshes
from synthetic.airbag import AirbagGeometry, airbag_template, airbag_vertices
from synthetic.dummy import (dummy_feature_dirs, dummy_head_radius_mm, dummy_head_surface, neck_mesh, torso_mesh,
                             torso_trajectory)
from synthetic.world import (
    EAR_BUMPS,
    HEAD_BUMPS,
    HEAD_START_CAR_MM,
    RNG_CMM,
    RNG_SCENE_LAYOUT,
    camera_motion,
    car_target_candidates,
    head_motion,
    layout_T_car_from_cam,
    normalised_time,
    pick_spread_targets,
    ramp,
    segment_crosses_unit_sphere,
    unit,
    vibration_phases,
    within_ideal_extent,
)

__all__ = ["World", "TargetSet", "build_world", "body_trajectory", "camera_trajectories", "occluders",
           "visibility", "rim_offsets", "suns", "partly_shadowed", "truth_tracks", "truth_affines", "cmm_points"]

# --- named tolerances / thresholds, with their units ---------------------------------
#: Target cards sit this far above the surface along its normal (mm).
TARGET_STANDOFF_MM = 0.3
#: White margin of a card around the pattern: card radius (disc) or half side (square) over the
#: pattern radius (dimensionless).
CARD_FACTOR_BODY = 1.35
CARD_FACTOR_CAR = 1.6
#: A target counts as visible only with its centre this far inside the image beyond its
#: apparent radius (px).
IMAGE_MARGIN_PX = 4.0
#: ... and its normal within this of the direction to the camera (deg).
MAX_VIEW_ANGLE_DEG = 60.0
#: A mesh hit counts as occluding when it is this much nearer than the target point (mm).
OCCLUSION_EPS_MM = 0.05
#: Head targets keep this angular distance from the nose, chin and ear bumps (deg).
BUMP_CLEARANCE_DEG = 8.0
#: Smallest gap between neighbouring head target cards (mm).
CARD_GAP_MM = 3.0
#: Occlusion is tested along the rays to the centre and to this many rim points ...
N_RIM_RAYS = 12
#: ... on a circle of this many pattern radii (slightly outside the printed pattern).
RIM_RAY_FACTOR = 1.15
#: Axis and half-angle of the cap on which ``head_side`` targets are laid out (head frame):
#: the driver-side flank, tilted up over the ear.
HEAD_CAP_AXIS = (0.0, -1.0, -0.35)
HEAD_CAP_DEG = 48.0
#: ... and of ``head_back`` targets: the driver-side flank and the back of the head, where a
#: crash lab sticks them (the face is hidden by the airbag).
HEAD_BACK_CAP_AXIS = (-0.55, -0.8, -0.3)
HEAD_BACK_CAP_DEG = 62.0
#: Candidate directions on that cap (dimensionless count).
HEAD_CAP_CANDIDATES = 600
#: Car target candidates: only every k-th frame is used to rank them (speed).
CAR_CHOICE_FRAMES = 12

# ----------------------------------------------------------------------------- data
@dataclass(frozen=True, eq=False)
class TargetSet:
    """Targets of the car or of one body, in that frame (mm).

    Attributes
    ----------
    owner : str
        ``"car"`` or the body name.
    ids : tuple of str
    centres_mm, normals, ex : ndarray, shape (N, 3)
        Pattern centre, outward card normal, pattern x axis (unit, perpendicular to the normal).
    kind : {"quadrant", "dot"}
    radius_mm : float
        Pattern radius.
    card : {"disc", "square"}
    card_factor : float
        Card radius or half side over ``radius_mm``.
    """

    owner: str
    ids: tuple
    centres_mm: np.ndarray
    normals: np.ndarray
    ex: np.ndarray
    kind: str
    radius_mm: float
    card: str
    card_factor: float

    @property
    def ey(self):
        return np.cross(-self.normals, self.ex)


@dataclass(frozen=True, eq=False)
class World:
    """Everything needed to render a scenario and write its truth.

    Attributes
    ----------
    scenario : Scenario
    frames : ndarray of int, shape (F,)
    time_ms : ndarray, shape (F,)
    cameras : dict str -> mdh_core.geometry.camera.Camera   (no pose)
    T_car_from_cam : dict str -> ndarray (F, 4, 4)
    body_meshes : dict str -> trimesh.Trimesh  (own frame)
    T_car_from_body : dict str -> ndarray (F, 4, 4)
    object_meshes : dict str -> trimesh.Trimesh (car frame)
    targets : dict owner -> TargetSet   (``"car"`` and each body)
    occluder_scale : ndarray, shape (F,)
        Deployment 0..1 of the occluder (zeros when there is none).
    look_at_mm : ndarray, shape (3,)
        Look-at point of the layout cameras (car, mm).
    dressing : dict str -> (trimesh.Trimesh, ndarray (F, 4, 4)) or None
        Render-only moving meshes that hide targets (the dummy's neck and torso).
    airbag_faces : ndarray (M, 3) or None
    airbag_vertices : ndarray (F, V, 3) or None
        The deforming airbag (:mod:`synthetic.airbag`) at every frame (car, mm).
    """

    scenario: object
    frames: np.ndarray
    time_ms: np.ndarray
    cameras: dict
    T_car_from_cam: dict
    body_meshes: dict
    T_car_from_body: dict
    object_meshes: dict
    targets: dict
    occluder_scale: np.ndarray
    look_at_mm: np.ndarray = None
    dressing: dict = None           # name -> (trimesh in its frame, T_car_from_part (F, 4, 4)): neck, torso
    airbag_faces: np.ndarray = None  # (M, 3)
    airbag_vertices: np.ndarray = None  # (F, V, 3), car mm

    def target_points_car(self, owner):
        """Centres and normals of ``owner``'s targets in ``car`` per frame, (F, N, 3) each."""
        ts = self.targets[owner]
        F = len(self.frames)
        if owner == "car":
            return (np.broadcast_to(ts.centres_mm, (F,) + ts.centres_mm.shape),
                    np.broadcast_to(ts.normals, (F,) + ts.normals.shape))
        T = self.T_car_from_body[owner]
        pts = np.einsum("fij,nj->fni", T[:, :3, :3], ts.centres_mm) + T[:, None, :3, 3]
        nrm = np.einsum("fij,nj->fni", T[:, :3, :3], ts.normals)
        return pts, nrm


# ----------------------------------------------------------------------------- trajectories
def body_trajectory(body, frames, n_frames):
    """``T_car_from_body`` per frame for a :class:`BodySpec` (F, 4, 4)."""
    frames = np.asarray(frames)
    if body.trajectory == "lunge":
        xyz, ypr = head_motion(normalised_time(frames, n_frames))
        start = np.asarray(HEAD_START_CAR_MM)
        xyz = start + body.lunge_scale * (xyz - start)
        R = Rotation.from_euler("ZYX", body.lunge_scale * ypr, degrees=True).as_matrix()
        return transform_from(R, xyz)
    if body.trajectory == "static":
        p = np.asarray(body.pose)
        R = Rotation.from_euler("ZYX", p[3:], degrees=True).as_matrix()
        return np.broadcast_to(transform_from(R, p[:3]), (len(frames), 4, 4)).copy()
    k = np.asarray(body.keyframes)
    kf = k[:, 0]
    f = np.clip(frames.astype(float), kf[0], kf[-1])
    xyz = np.column_stack([np.interp(f, kf, k[:, i]) for i in (1, 2, 3)])
    rots = Rotation.from_euler("ZYX", k[:, 4:7], degrees=True)
    R = Slerp(kf, rots)(f).as_matrix()
    return transform_from(R, xyz)


def camera_trajectories(sc, frames, look_at):
    """``T_car_from_cam`` per camera and frame (:func:`synthetic.world.camera_motion`).

    Cameras without a pose are placed by :func:`synthetic.world.layout_T_car_from_cam` with the
    scenario's ``[layout]`` around ``look_at`` (car, mm); off-board cameras shift by
    ``+car_motion_mm * ramp(u, 0, 1)`` along car x (the sled leaves them behind).

    Returns
    -------
    dict cam_id -> ndarray (F, 4, 4)
    """
    frames = np.asarray(frames)
    t_s = frames / sc.fps
    u = normalised_time(frames, sc.n_frames)
    layout_cams = [c.id for c in sc.cameras if c.T_car_from_cam is None]
    nominal = dict(zip(layout_cams, layout_T_car_from_cam(len(layout_cams), sc.layout["angle_deg"],
                                                          sc.layout["elevation_deg"], sc.layout["distance_mm"],
                                                          look_at))) if layout_cams else {}
    phases = vibration_phases(sc.seed, len(sc.cameras))
    out = {}
    for cam, ph in zip(sc.cameras, phases):
        T0 = cam.T_car_from_cam if cam.T_car_from_cam is not None else nominal[cam.id]
        shift_x = np.zeros(len(frames)) if cam.mount == "onboard" else sc.car_motion_mm * ramp(u, 0.0, 1.0)
        out[cam.id] = camera_motion(T0, t_s, ph, cam.vibration_amp_deg, cam.vibration_amp_mm, cam.vibration_hz,
                                    shift_x)
    return out


# ----------------------------------------------------------------------------- targets
def _perp_axis(normals, ref):
    """Unit pattern x axes perpendicular to ``normals``, as close as possible to ``ref``."""
    ref = np.broadcast_to(np.asarray(ref, float), normals.shape)
    ex = ref - np.sum(ref * normals, axis=-1, keepdims=True) * normals
    bad = np.linalg.norm(ex, axis=-1) < 1e-6
    if np.any(bad):
        alt = np.cross(normals[bad], [0.0, 0.0, 1.0])
        alt[np.linalg.norm(alt, axis=-1) < 1e-6] = [1.0, 0.0, 0.0]
        ex[bad] = alt
    return unit(ex)


def _fibonacci_cap(n, axis, cap_deg, twist):
    axis = unit(axis)
    a = unit(np.cross(axis, [0.0, 0.0, 1.0]))
    b = np.cross(axis, a)
    k = np.arange(n) + 0.5
    cos_t = 1.0 - (1.0 - math.cos(math.radians(cap_deg))) * k / n
    sin_t = np.sqrt(1.0 - cos_t**2)
    az = np.pi * (3.0 - math.sqrt(5.0)) * k + twist
    return cos_t[:, None] * axis + sin_t[:, None] * (np.cos(az)[:, None] * a + np.sin(az)[:, None] * b)


def _near_bumps(dirs, radius_mm, bumps=None):
    bumps = tuple(HEAD_BUMPS) + tuple(EAR_BUMPS) if bumps is None else bumps
    near = np.zeros(len(dirs), bool)
    r_ang = math.degrees(radius_mm * CARD_FACTOR_BODY / 80.0)     # card's angular radius on the head
    for d, radius_deg, _ in bumps:
        ang = np.degrees(np.arccos(np.clip(dirs @ unit(d), -1, 1)))
        near |= ang < radius_deg + r_ang + BUMP_CLEARANCE_DEG
    return near


def _surface_along(mesh, dirs):
    """Outermost hit of rays from the origin along ``dirs`` with the mesh, and its face normal."""
    origins = np.zeros_like(dirs)
    tri, ray, loc = trimesh.ray.ray_triangle.ray_triangle_id(
        mesh.triangles, origins, dirs, tree=mesh.triangles_tree, multiple_hits=True,
        triangles_normal=mesh.face_normals)
    pts = np.full(dirs.shape, np.nan)
    nrm = np.full(dirs.shape, np.nan)
    best = np.full(len(dirs), -np.inf)
    t = np.einsum("ij,ij->i", loc, dirs[ray])
    for i in range(len(ray)):
        if t[i] > best[ray[i]]:
            best[ray[i]] = t[i]
            pts[ray[i]] = loc[i]
            nrm[ray[i]] = mesh.face_normals[tri[i]]
    return pts, nrm


def _head_side_layout(body, mesh, rng):
    """``n`` targets on the driver-side flank: candidates on a dense Fibonacci cap (away from the
    nose, chin and ears on the built-in head), then greedy farthest-point selection from the one
    nearest the cap axis, so the cards are spread and do not overlap."""
    spec = body.targets
    r = spec.diameter_mm / 2.0
    cap_axis, cap_deg = ((HEAD_BACK_CAP_AXIS, HEAD_BACK_CAP_DEG) if spec.layout == "head_back"
                         else (HEAD_CAP_AXIS, HEAD_CAP_DEG))
    dirs = _fibonacci_cap(HEAD_CAP_CANDIDATES, cap_axis, cap_deg, rng.uniform(0.0, 2.0 * np.pi))
    if body.mesh == "head":
        dirs = dirs[~_near_bumps(dirs, r)]
        pts, nrm = _meshes.head_surface(dirs)
    elif body.mesh == "dummy_head":
        feats = tuple((c, deg, 0.0) for c, deg in dummy_feature_dirs())
        dirs = dirs[~_near_bumps(dirs, r, feats)]
        pts, nrm = dummy_head_surface(dirs)
    else:
        pts, nrm = _surface_along(mesh, dirs)
        ok = np.all(np.isfinite(pts), axis=1)
        if not ok.any():
            raise MdhInputError(f"bodies.{body.name}: the mesh is not hit along the target cap directions "
                                "(a head_side layout needs a closed mesh around its origin)")
        pts, nrm = pts[ok], nrm[ok]
    axis = unit(cap_axis)
    keep = [int(np.argmax(unit(pts) @ axis))]
    gap = np.linalg.norm(pts - pts[keep[0]], axis=1)
    while len(keep) < min(spec.n, len(pts)):
        keep.append(int(np.argmax(gap)))
        gap = np.minimum(gap, np.linalg.norm(pts - pts[keep[-1]], axis=1))
    sel = pts[keep]
    d = np.linalg.norm(sel[:, None] - sel[None], axis=-1) + np.eye(len(sel)) * 1e9
    need = 2.0 * CARD_FACTOR_BODY * r + CARD_GAP_MM
    if len(keep) < spec.n or d.min() < need:
        raise MdhInputError(f"bodies.{body.name}.targets: {spec.n} targets of {spec.diameter_mm} mm do not fit "
                            f"on the head's side without overlapping (cards need {need:.0f} mm apart); "
                            "use fewer or smaller targets")
    order = np.lexsort((sel[:, 0], np.round(sel[:, 2] / 10.0)))      # ids row by row, top first
    pts, nrm = pts[keep][order], nrm[keep][order]
    return pts, nrm, _perp_axis(nrm, [1.0, 0.0, 0.0])


def _grid_layout(body, mesh):
    spec = body.targets
    cols = spec.cols or int(math.ceil(math.sqrt(spec.n)))
    rows = spec.rows or int(math.ceil(spec.n / cols))
    xs = (np.arange(cols) - (cols - 1) / 2.0) * spec.spacing_mm
    zs = (np.arange(rows) - (rows - 1) / 2.0) * spec.spacing_mm
    X, Z = np.meshgrid(xs, zs)
    pts = np.column_stack([X.ravel(), np.zeros(X.size), Z.ravel()])[: spec.n]
    nrm = np.tile([0.0, -1.0, 0.0], (len(pts), 1))
    return pts, nrm, np.tile([1.0, 0.0, 0.0], (len(pts), 1))


def _line_layout(body, mesh):
    spec = body.targets
    xs = (np.arange(spec.n) - (spec.n - 1) / 2.0) * spec.spacing_mm
    pts = np.column_stack([xs, np.zeros(spec.n), np.zeros(spec.n)])
    nrm = np.tile([0.0, -1.0, 0.0], (spec.n, 1))
    return pts, nrm, np.tile([1.0, 0.0, 0.0], (spec.n, 1))


def _body_targets(body, mesh, rng, prefix):
    layout = body.targets.layout
    if layout in ("head_side", "head_back"):
        pts, nrm, ex = _head_side_layout(body, mesh, rng)
    elif layout == "grid":
        pts, nrm, ex = _grid_layout(body, mesh)
    elif layout == "line":
        pts, nrm, ex = _line_layout(body, mesh)
    else:
        raise MdhInputError(f"bodies.{body.name}.targets.layout = {layout!r}: not a body layout")
    centres = pts + TARGET_STANDOFF_MM * nrm
    ids = tuple(f"{prefix}{i + 1:02d}" for i in range(len(centres)))
    card = "disc" if layout in ("head_side", "head_back") else "square"
    return TargetSet(body.name, ids, centres, nrm, ex, body.targets.kind, body.targets.diameter_mm / 2.0,
                     card, CARD_FACTOR_BODY if card == "disc" else CARD_FACTOR_CAR)


def _body_prefix(name, taken):
    p = "H" if name == "head" else name[:1].upper()
    while p in taken or p == "C":
        p = p + name[len(p):len(p) + 1].upper() if len(p) < len(name) else p + "X"
    taken.add(p)
    return p


# ----------------------------------------------------------------------------- occlusion
class _Occluders:
    """Segment occlusion tests against all meshes of the world.

    python-fcl collision of each mesh's BVH with the segment as a degenerate triangle
    ``(origin, point, point)``: exact, and ~45x faster than trimesh's rtree ray casting (both
    were compared on the same 2,000 rays against the 196k-face head: identical hits).
    """

    def __init__(self, world_parts, deforming=()):
        import fcl

        self._fcl = fcl
        self.parts = []
        for mesh, T in world_parts:
            self.parts.append((fcl.CollisionObject(self._bvh(mesh.vertices, mesh.faces), fcl.Transform()), T))
        # meshes whose vertices change per frame (the airbag): (faces (M, 3), vertices (F, V, 3))
        self.deforming = [(np.asarray(f, np.int32), np.asarray(v, np.float64)) for f, v in deforming]
        self._deform_cache = {}
        self._req = fcl.CollisionRequest()

    def _bvh(self, vertices, faces):
        bvh = self._fcl.BVHModel()
        v = np.asarray(vertices, dtype=np.float64)
        f = np.asarray(faces, dtype=np.int32)
        bvh.beginModel(len(v), len(f))
        bvh.addSubModel(v, f)
        bvh.endModel()
        return bvh

    def _deformed(self, k, frame):
        key = (k, int(frame))
        if key not in self._deform_cache:
            if len(self._deform_cache) > 64:
                self._deform_cache.clear()
            f, v = self.deforming[k]
            self._deform_cache[key] = self._fcl.CollisionObject(self._bvh(v[int(frame)], f), self._fcl.Transform())
        return self._deform_cache[key]

    def blocked(self, f_idx, origins_car, points_car):
        """True where the segment origin -> point (shortened by ``OCCLUSION_EPS_MM``) crosses a
        mesh; ``f_idx`` (per segment) selects each moving mesh's pose."""
        fcl = self._fcl
        seg = points_car - origins_car
        length = np.linalg.norm(seg, axis=1)
        ends = points_car - OCCLUSION_EPS_MM * seg / length[:, None]
        hit = np.zeros(len(points_car), bool)
        tri = np.array([[0, 1, 2]], dtype=np.int32)
        order = np.argsort(f_idx, kind="stable")
        current = None
        objs = [obj for obj, _ in self.parts]
        for i in order:
            if current != f_idx[i]:
                current = f_idx[i]
                for obj, T in self.parts:
                    if T is not None:
                        obj.setTransform(fcl.Transform(T[current, :3, :3], T[current, :3, 3]))
                objs = [obj for obj, _ in self.parts] + [self._deformed(k, current) for k in range(len(self.deforming))]
            s = fcl.BVHModel()
            s.beginModel(3, 1)
            s.addSubModel(np.array([origins_car[i], ends[i], ends[i] + 1e-7]), tri)
            s.endModel()
            so = fcl.CollisionObject(s, fcl.Transform())
            for obj in objs:
                if fcl.collide(obj, so, self._req, fcl.CollisionResult()) > 0:
                    hit[i] = True
                    break
        return hit


def _occluder_blocks(occ, scale, origins, points):
    """Segment origin -> point crosses the occluder ellipsoid scaled by ``scale`` (per ray)."""
    axes = np.asarray(occ.semi_axes_mm)[None, :] * np.maximum(scale, 1e-9)[:, None]
    c = (origins - np.asarray(occ.centre_car_mm)) / axes
    dvec = (points - origins) / axes
    return (scale > 0) & segment_crosses_unit_sphere(c, dvec)


def rim_offsets(ex, ey, radius_mm):
    """Offsets (mm) from target centres to ``N_RIM_RAYS`` points on a circle of ``RIM_RAY_FACTOR``
    pattern radii in the card plane: shape (N_RIM_RAYS,) + ex.shape, for pattern axes ``ex, ey``."""
    ang = 2.0 * np.pi * np.arange(N_RIM_RAYS) / N_RIM_RAYS
    r = RIM_RAY_FACTOR * radius_mm
    return r * (np.cos(ang)[:, None, None] * ex[None] + np.sin(ang)[:, None, None] * ey[None])  # (K, ..., 3)


def visibility(world_parts, occluder, occluder_scale, camera, T_car_from_cam, pts_car, nrm_car, ex_car, ey_car,
               radius_mm, frame_idx=None):
    """Exact projections and visibility of targets in one camera.

    Parameters
    ----------
    world_parts : list of (trimesh.Trimesh, ndarray (F, 4, 4) or None), or _Occluders
        Occluding meshes with their ``T_car_from_part`` per frame (None: car-fixed), or the
        prepared BVHs of :func:`occluders`.
    occluder : OccluderSpec or None
    occluder_scale : ndarray, shape (F,)
    camera : mdh_core.geometry.camera.Camera
    T_car_from_cam : ndarray, shape (F, 4, 4)
    pts_car, nrm_car, ex_car, ey_car : ndarray, shape (F, N, 3)
        Target centres (mm), normals, pattern axes in ``car``.
    radius_mm : float
        Pattern radius.
    frame_idx : ndarray of int, optional
        Frames (indices into the F axis) to evaluate; default all.

    Returns
    -------
    uv_px : ndarray, shape (F', N, 2)
    visible : ndarray of bool, shape (F', N)
    radius_px : ndarray, shape (F', N)
        Apparent pattern radius (px, pinhole estimate ``fx r / depth``).
    """
    fi = np.arange(len(T_car_from_cam)) if frame_idx is None else np.asarray(frame_idx)
    T = T_car_from_cam[fi]
    P, Nn, EX, EY = pts_car[fi], nrm_car[fi], ex_car[fi], ey_car[fi]
    uv = project_car_points(P, T, camera.K, camera.dist)
    centre = T[:, None, :3, 3]
    depth = np.einsum("fj,fnj->fn", T[:, :3, 2], P - centre)
    with np.errstate(divide="ignore", invalid="ignore"):
        r_px = camera.K[0, 0] * radius_mm / depth
    w, h = camera.image_size
    m = r_px + IMAGE_MARGIN_PX
    ok = (depth > 0) & np.all(np.isfinite(uv), axis=-1)
    ok &= (uv[..., 0] >= m) & (uv[..., 0] <= w - 1 - m) & (uv[..., 1] >= m) & (uv[..., 1] <= h - 1 - m)
    # guard against polynomial distortion folding far-off points into the image
    with np.errstate(divide="ignore", invalid="ignore"):
        xy = np.einsum("fji,fnj->fni", T[:, :3, :2], P - centre) / depth[..., None]
    ok &= within_ideal_extent(xy, camera)
    to_cam = unit(centre - P)
    ok &= np.sum(to_cam * Nn, axis=-1) > math.cos(math.radians(MAX_VIEW_ANGLE_DEG))
    f_i, n_i = np.nonzero(ok)
    if len(f_i):
        rim = rim_offsets(EX[f_i, n_i], EY[f_i, n_i], radius_mm)           # (K, M, 3)
        pts = np.concatenate([P[f_i, n_i][None], P[f_i, n_i][None] + rim])   # (K+1, M, 3)
        K1 = pts.shape[0]
        origins = np.broadcast_to(centre[f_i, 0][None], pts.shape).reshape(-1, 3)
        frames_rep = np.broadcast_to(fi[f_i][None], (K1, len(f_i))).reshape(-1)
        flat = pts.reshape(-1, 3)
        occ = world_parts if isinstance(world_parts, _Occluders) else _Occluders(world_parts)
        blocked = occ.blocked(frames_rep, origins, flat)
        if occluder is not None:
            blocked |= _occluder_blocks(occluder, occluder_scale[frames_rep], origins, flat)
        blocked = blocked.reshape(K1, -1).any(axis=0)
        ok[f_i[blocked], n_i[blocked]] = False
    return uv, ok, r_px


# ----------------------------------------------------------------------------- car targets
def _car_targets(sc, cameras, T_cams, parts, occ_scale):
    """Pick ``n`` of :func:`synthetic.world.car_target_candidates`: the most visible over the
    (camera, frame) pairs, spread by :func:`synthetic.world.pick_spread_targets`."""
    spec = sc.car_targets
    rng = np.random.default_rng([sc.seed, RNG_SCENE_LAYOUT, 1])
    cand = car_target_candidates() + rng.uniform(-5.0, 5.0, (len(car_target_candidates()), 3))
    if spec.n > len(cand):
        raise MdhInputError(f"car.targets.n = {spec.n}: at most {len(cand)} car targets are available")
    centres = np.stack([T[0, :3, 3] for T in T_cams.values()])
    normals = unit(centres.mean(axis=0) - cand)
    ex = _perp_axis(normals, [1.0, 0.0, 0.0])
    ey = np.cross(-normals, ex)
    F = len(next(iter(T_cams.values())))
    fi = np.unique(np.linspace(0, F - 1, min(F, CAR_CHOICE_FRAMES)).round().astype(int))
    b = lambda a: np.broadcast_to(a, (F,) + a.shape)  # noqa: E731
    score = np.zeros(len(cand))
    r = spec.diameter_mm / 2.0
    for cam in cameras.values():
        _, vis, _ = visibility(parts, sc.occluder, occ_scale, cam, T_cams[cam.id], b(cand), b(normals), b(ex), b(ey),
                               r, frame_idx=fi)
        score += vis.mean(axis=0)
    n = spec.n
    keep = pick_spread_targets(cand, score, n)
    ids = tuple(f"C{i + 1:02d}" for i in range(n))
    return TargetSet("car", ids, cand[keep], normals[keep], ex[keep], spec.kind, r, "square", CARD_FACTOR_CAR)


# ----------------------------------------------------------------------------- world
def _load_mesh(ref, params, builtin_fn, what):
    if "/" in ref or "\\" in ref or ref.lower().endswith((".stl", ".ply", ".obj")):
        return load_mesh_mm(ref)
    return builtin_fn(ref, params)


def _place_plate(spec, mesh, body_meshes, T_bodies):
    """Object plate: ``gap_mm`` from body ``body`` along ``direction_car`` at frame 0 (the min
    distance of a mesh to a plane is attained at a vertex, so this gap is exact), or at
    ``centre_car_mm`` facing ``normal_car``."""
    p = dict(spec.mesh_params)
    size = {k: p.pop(k) for k in ("width_mm", "height_mm", "thickness_mm") if k in p}
    mesh = _meshes.plate_mesh(**size)
    d = unit(np.asarray(p.pop("direction_car", (1.0, 0.0, 0.0)), float))
    if "gap_mm" in p:
        body = p.pop("body", "head")
        gap = float(p.pop("gap_mm"))
        if body not in body_meshes:
            raise MdhInputError(f"objects.{spec.name}.params.body = {body!r}: no such body")
        T = T_bodies[body][0]
        v = np.asarray(body_meshes[body].vertices) @ T[:3, :3].T + T[:3, 3]
        support = v[np.argmax(v @ d)]
        centre = support + (float(np.max(v @ d) - support @ d) + gap) * d
    else:
        centre = np.asarray(p.pop("centre_car_mm", (400.0, 0.0, -700.0)), float)
    if p:
        raise MdhInputError(f"objects.{spec.name}.params: unknown key {sorted(p)[0]}")
    # plate frame: front face y = 0 with normal -y; map -y onto -d (the face looks back at the body)
    y_axis = d
    x_axis = _perp_axis(y_axis[None], [0.0, 0.0, 1.0] if abs(d[2]) < 0.9 else [1.0, 0.0, 0.0])[0]
    z_axis = np.cross(x_axis, y_axis)
    T = transform_from(np.column_stack([x_axis, y_axis, z_axis]), centre)
    out = mesh.copy()
    out.apply_transform(T)
    return out


def build_world(sc):
    """Build the :class:`World` of a scenario (deterministic given ``sc.seed``).

    Parameters
    ----------
    sc : Scenario

    Returns
    -------
    World
    """
    frames = np.arange(sc.n_frames)
    time_ms = frames * 1000.0 / sc.fps
    cameras = {c.id: Camera(c.id, c.image_size, c.K, np.asarray(c.dist, float)) for c in sc.cameras}

    body_meshes, T_bodies = {}, {}
    for b in sc.bodies:
        body_meshes[b.name] = _load_mesh(b.mesh, b.mesh_params, _meshes.builtin_body_mesh, "body")
        T_bodies[b.name] = body_trajectory(b, frames, sc.n_frames)

    object_meshes = {}
    for o in sc.objects:
        if o.mesh == "plate":
            object_meshes[o.name] = _place_plate(o, None, body_meshes, T_bodies)
        else:
            object_meshes[o.name] = _load_mesh(o.mesh, o.mesh_params, _meshes.builtin_object_mesh, "object")

    # look-at point of layout cameras: the middle of the first body's path
    first = T_bodies[sc.bodies[0].name][:, :3, 3]
    look_at = 0.5 * (first.min(axis=0) + first.max(axis=0))
    if sc.car_motion_mm > 0:
        look_at = look_at + [0.5 * sc.car_motion_mm, 0.0, 0.0]
    T_cams = camera_trajectories(sc, frames, look_at)

    occ_scale = np.zeros(len(frames))
    if sc.occluder is not None:
        occ_scale = ramp(normalised_time(frames, sc.n_frames), sc.occluder.deploy_from, sc.occluder.deploy_full)

    dressing = dressing_at(sc, T_bodies)
    bag_faces = bag_v = None
    if sc.airbag is not None:
        bag_faces, bag_v = airbag_at(sc, time_ms, T_bodies)
    parts = _Occluders([(body_meshes[n], T_bodies[n]) for n in body_meshes]
                       + [(m, None) for m in object_meshes.values()] + list(dressing.values()),
                       [(bag_faces, bag_v)] if bag_v is not None else ())
    rng = np.random.default_rng([sc.seed, RNG_SCENE_LAYOUT])
    targets = {"car": _car_targets(sc, cameras, T_cams, parts, occ_scale)}
    taken = set()
    for b in sc.bodies:
        targets[b.name] = _body_targets(b, body_meshes[b.name], rng, _body_prefix(b.name, taken))
    return World(sc, frames, time_ms, cameras, T_cams, body_meshes, T_bodies, object_meshes, targets, occ_scale,
                 np.asarray(look_at, float), dressing, bag_faces, bag_v)


def _radius_fn(body):
    """Radial surface function of a built-in head (unit dirs (N, 3) -> mm), for the airbag's dent."""
    if body.mesh == "dummy_head":
        return dummy_head_radius_mm
    if body.mesh == "head":
        return _meshes.blender_head_radius_mm
    raise MdhInputError(f"airbag.body = {body.name!r}: the airbag wraps only a built-in head (head, dummy_head)")


def dressing_at(sc, T_bodies):
    """The dummy's neck and torso with their ``T_car_from_part`` at the poses ``T_bodies`` (dict
    name -> (K, 4, 4)); {} without a ``[dummy]`` table."""
    if sc.dummy is None:
        return {}
    T_head = T_bodies[sc.dummy.body]
    return {"neck": (neck_mesh(), T_head), "torso": (torso_mesh(), torso_trajectory(T_head))}


def airbag_geometry(sc):
    """The :class:`synthetic.airbag.AirbagGeometry` of a scenario's ``[airbag]``."""
    a = sc.airbag
    return AirbagGeometry(a.start_ms, a.inflate_ms, a.radius_mm, a.depth_mm, a.vent, seed=sc.seed)


def airbag_at(sc, t_ms, T_bodies):
    """Airbag faces (M, 3) and vertices (K, V, 3) at times ``t_ms`` (K,), dented by the head at
    its poses ``T_bodies[airbag.body]`` (K, 4, 4)."""
    g = airbag_geometry(sc)
    dirs, faces = airbag_template()
    dent_body = next((b for b in sc.bodies if b.name == sc.airbag.body), None)
    fn = _radius_fn(dent_body) if dent_body is not None else None
    V = np.stack([airbag_vertices(float(t), g, dirs, None if fn is None else (T_bodies[dent_body.name][k], fn))
                  for k, t in enumerate(np.asarray(t_ms, float))])
    return faces, V


def exposure_key_times(world, offsets=(-0.5, 0.0, 0.5)):
    """Times (in frames, float) at which the renderer keys poses so that its motion blur follows
    the true (curved) motion over each exposure: every frame ``f`` plus ``offsets`` times the
    shutter fraction (``f - s/2 .. f + s/2``; the exposure is centred on the frame). Just the
    frames without ``render.exposure_us``. Shape (K,), sorted, unique."""
    s = world.scenario.render.motion_blur_shutter
    f = world.frames.astype(float)
    if not (world.scenario.render.exposure_us > 0 and s > 0):
        return f
    return np.unique(np.round((f[:, None] + s * np.asarray(offsets)[None, :]).ravel(), 9))


def poses_at(world, t_frames):
    """``T_car_from_body`` per body and ``T_car_from_cam`` per camera at any (fractional) frame times.

    Returns
    -------
    bodies, cameras : dict name -> ndarray (K, 4, 4)
    """
    sc = world.scenario
    t = np.asarray(t_frames, float)
    bodies = {b.name: body_trajectory(b, t, sc.n_frames) for b in sc.bodies}
    return bodies, camera_trajectories(sc, t, world.look_at_mm)


def occluders(world):
    """Prepared occlusion BVHs of every mesh of the world (bodies at their poses, car parts)."""
    return _Occluders([(world.body_meshes[n], world.T_car_from_body[n]) for n in world.body_meshes]
                      + [(m, None) for m in world.object_meshes.values()] + list((world.dressing or {}).values()),
                      [(world.airbag_faces, world.airbag_vertices)] if world.airbag_vertices is not None else ())


def _hide_behind_cards(per_owner):
    """Cards are not in the occlusion meshes: a target whose rim circle overlaps, in the image,
    the bounding circle of a nearer card is hidden (conservative 2-D test per frame)."""
    uv = np.concatenate([p[2] for p in per_owner], axis=1)               # (F, N, 2)
    rim = np.concatenate([RIM_RAY_FACTOR * p[4] for p in per_owner], axis=1)
    card = np.concatenate([p[1].card_factor * (math.sqrt(2.0) if p[1].card == "square" else 1.0) * p[4]
                           for p in per_owner], axis=1)
    depth = np.concatenate([p[5] for p in per_owner], axis=1)
    d = np.linalg.norm(uv[:, :, None] - uv[:, None, :], axis=-1)        # (F, N, N): i hidden by j
    cover = (d < rim[:, :, None] + card[:, None, :]) & (depth[:, None, :] < depth[:, :, None])
    cover &= np.isfinite(d)
    n = uv.shape[1]
    cover[:, np.arange(n), np.arange(n)] = False
    hidden = cover.any(axis=2)
    k = 0
    for p in per_owner:
        m = p[3].shape[1]
        p[3][hidden[:, k:k + m]] = False
        k += m


def _pattern_axes_car(world, owner, shape):
    """Pattern axes ``ex``, ``ey`` of ``owner``'s targets in ``car`` per frame, each ``shape`` (F, N, 3)."""
    ts = world.targets[owner]
    if owner == "car":
        return np.broadcast_to(ts.ex, shape), np.broadcast_to(ts.ey, shape)
    R = world.T_car_from_body[owner][:, :3, :3]
    return np.einsum("fij,nj->fni", R, ts.ex), np.einsum("fij,nj->fni", R, ts.ey)


#: A shadow ray starts this far from the target towards the sun (outside every mesh), mm.
SHADOW_RAY_LENGTH_MM = 20000.0
#: A sun this close to a target's card plane (deg above it) lights it not at all.
SHADOW_MIN_ELEVATION_DEG = 1.0


def suns(sc):
    """Unit directions (car) towards the suns the renderer places for a scenario: the key, and
    the fill if it has any strength. List of ndarray (3,)."""
    lit = sc.lighting
    dirs = [np.asarray(lit.key_from_car, float)]
    if lit.fill_strength > 0:
        dirs.append(np.asarray(lit.fill_from_car, float))
    return [d / np.linalg.norm(d) for d in dirs]


def partly_shadowed(world, parts, candidates):
    """Targets that a shadow edge crosses: some of their points lit by a sun, some not.

    For each sun, segments from ``SHADOW_RAY_LENGTH_MM`` towards the sun to the centre and
    the ``N_RIM_RAYS`` rim points (as for visibility) are tested against every mesh and the
    occluder. A target whose points disagree has a shadow edge across its pattern, which moves
    its apparent centre: it gets no truth row. A target wholly in a sun's shadow (or facing away
    from it) is evenly lit by what remains, and keeps its row.

    Parameters
    ----------
    world : World
    parts : _Occluders
    candidates : dict owner -> ndarray of bool, shape (F, N)
        The (frame, target) pairs to test (those visible in some camera).

    Returns
    -------
    dict owner -> ndarray of bool, shape (F, N)
    """
    out = {}
    for owner, cand in candidates.items():
        ts = world.targets[owner]
        P, N = world.target_points_car(owner)
        EX, EY = _pattern_axes_car(world, owner, P.shape)
        part = np.zeros(cand.shape, bool)
        for sun in suns(world.scenario):
            lit_side = cand & (np.einsum("fnj,j->fn", N, sun) > math.sin(math.radians(SHADOW_MIN_ELEVATION_DEG)))
            f_i, n_i = np.nonzero(lit_side)
            if not len(f_i):
                continue
            rim = rim_offsets(EX[f_i, n_i], EY[f_i, n_i], ts.radius_mm)            # (K, M, 3)
            pts = np.concatenate([P[f_i, n_i][None], P[f_i, n_i][None] + rim])      # (K+1, M, 3)
            flat = pts.reshape(-1, 3)
            origins = flat + SHADOW_RAY_LENGTH_MM * sun
            frames_rep = np.broadcast_to(f_i[None], pts.shape[:2]).reshape(-1)
            dark = parts.blocked(frames_rep, origins, flat)
            if world.scenario.occluder is not None:
                dark |= _occluder_blocks(world.scenario.occluder, world.occluder_scale[frames_rep], origins, flat)
            dark = dark.reshape(pts.shape[:2])
            mixed = dark.any(axis=0) & ~dark.all(axis=0)
            part[f_i[mixed], n_i[mixed]] = True
        out[owner] = part
    return out


def truth_tracks(world):
    """Exact projections of every visible target centre, all cameras.

    A target crossed by a shadow edge (:func:`partly_shadowed`) has no row in any camera.

    Returns
    -------
    tracks : mdh_core.io.tables.Tracks
        Quality 1, sorted by frame, camera, target.
    radius_px : ndarray, shape (N,)
        Apparent pattern radius of each row (px).
    kinds : ndarray of str, shape (N,)
    """
    parts = occluders(world)
    fr, cam, tgt, uv_all, rad, kinds = [], [], [], [], [], []
    per_camera = []
    for cid, camera in world.cameras.items():
        per_owner = []
        for owner, ts in world.targets.items():
            P, N = world.target_points_car(owner)
            EX, EY = _pattern_axes_car(world, owner, P.shape)
            uv, vis, r_px = visibility(parts, world.scenario.occluder, world.occluder_scale, camera,
                                       world.T_car_from_cam[cid], P, N, EX, EY, ts.radius_mm)
            depth = np.einsum("fj,fnj->fn", world.T_car_from_cam[cid][:, :3, 2],
                              P - world.T_car_from_cam[cid][:, None, :3, 3])
            per_owner.append((owner, ts, uv, vis, r_px, depth))
        _hide_behind_cards(per_owner)
        per_camera.append((cid, per_owner))
    seen = {}
    for _, per_owner in per_camera:
        for owner, _, _, vis, _, _ in per_owner:
            seen[owner] = seen.get(owner, np.zeros(vis.shape, bool)) | vis
    shadowed = partly_shadowed(world, parts, seen)
    for cid, per_owner in per_camera:
        for owner, ts, uv, vis, r_px, _ in per_owner:
            vis = vis & ~shadowed[owner]
            f_i, n_i = np.nonzero(vis)
            fr.append(world.frames[f_i])
            cam.append(np.full(len(f_i), cid, dtype=object))
            tgt.append(np.asarray(ts.ids, dtype=object)[n_i])
            uv_all.append(uv[f_i, n_i])
            rad.append(r_px[f_i, n_i])
            kinds.append(np.full(len(f_i), ts.kind, dtype=object))
    fr = np.concatenate(fr).astype(np.int64)
    cam, tgt = np.concatenate(cam), np.concatenate(tgt)
    order = np.lexsort((tgt, cam, fr))
    uv = np.concatenate(uv_all)[order]
    tracks = Tracks(fr[order], cam[order], tgt[order], uv, np.ones(len(fr)))
    return tracks, np.concatenate(rad)[order], np.concatenate(kinds)[order]


def truth_affines(world, truth, radius_px):
    """Local affine of each truth row's pattern in its image (image px per pattern px).

    ``A = J * radius_mm / radius_px`` with ``J`` (2 x 2) the derivative of the distorted projection
    with respect to mm along the card's pattern axes (ex, ey) at the centre (central differences of
    0.05 mm): the ``prev_affine`` a detector needs for a template of radius ``radius_px`` with the
    quadrant pattern's axes along (x, y).

    Returns
    -------
    ndarray, shape (N, 2, 2)
    """
    out = np.zeros((len(truth), 2, 2))
    h = 0.05
    owner_of = {t: o for o, ts in world.targets.items() for t in ts.ids}
    for i in range(len(truth)):
        f, cid, tid = int(truth.frame[i]), truth.camera[i], truth.target[i]
        o = owner_of[tid]
        ts = world.targets[o]
        k = ts.ids.index(tid)
        c, ex, ey = ts.centres_mm[k], ts.ex[k], ts.ey[k]
        if o != "car":
            T = world.T_car_from_body[o][f]
            c, ex, ey = T[:3, :3] @ c + T[:3, 3], T[:3, :3] @ ex, T[:3, :3] @ ey
        pts = np.array([c + h * ex, c - h * ex, c + h * ey, c - h * ey])
        cam = world.cameras[cid]
        uv = project_car_points(pts, world.T_car_from_cam[cid][f], cam.K, cam.dist)
        J = np.column_stack([(uv[0] - uv[1]) / (2 * h), (uv[2] - uv[3]) / (2 * h)])
        out[i] = J * ts.radius_mm / radius_px[i]
    return out


def cmm_points(world, owner):
    """Target positions as a CMM would report them: truth plus Gaussian noise of the stated
    ``measurement_noise_mm`` per coordinate (mm)."""
    ts = world.targets[owner]
    spec = world.scenario.car_targets if owner == "car" else next(b.targets for b in world.scenario.bodies
                                                                   if b.name == owner)
    k = 0 if owner == "car" else 1 + [b.name for b in world.scenario.bodies].index(owner)
    rng = np.random.default_rng([world.scenario.seed, RNG_CMM, k])
    return ts.centres_mm + rng.normal(0.0, spec.measurement_noise_mm, ts.centres_mm.shape)
