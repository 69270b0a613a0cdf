"""Fast numpy rendering of the videos of a synthetic case (``SynthSpec(video=True)``).

This is the quick CI path for ``mdh track`` / ``mdh run`` end to end (cases from
:mod:`synthetic.fastcase`); the photoreal truth path is Blender (:mod:`synthetic.render`).
Everything here is deterministic given ``spec.seed``.

What a frame shows (painter's order, far to near)
-------------------------------------------------
1. A background: grey with low-frequency structure (a bicubically upsampled random grid and a
   vignette), fixed per camera.
2. The car targets farther from the camera centre than the head origin.
3. The head: the silhouette of the occlusion ellipsoid (``world.HEAD_OCCLUSION_SEMI_AXES_MM``:
   ``HEAD_OCCLUSION_INFLATE`` x the head semi-axes, the same ellipsoid that decides which car
   targets are hidden), a flat light grey with a vertical shading gradient. No nose or chin.
4. The other targets (head targets, nearer car targets), far to near.
5. With ``spec.occluder``: an airbag-like bright sphere (see :func:`occluder_sphere`) between
   ``cam_0`` and the front of the head, inflating during ``OCCLUDER_WINDOW`` of the sequence.

Every target is a flat printed sticker in its tangent plane: the ``kind`` pattern
(``mdh_core.track.targets``: quadrant or dot) of radius ``target_radius_mm`` on a white carrier disc of
``CARRIER_RADIUS_FACTOR`` times that radius. In-plane axes ``e1, e2`` (perpendicular to the
target normal, random twist per target) define the pattern's x and y.

Perspective model. Each target is drawn through the exact map between its plane and the image:
for pixel offsets ``(du, dv)`` from the exact centre projection, the plane coordinates ``(a, b)``
(mm, along ``e1, e2``) are a cubic polynomial without constant term fitted to the exact
(distorted) projections of a ``MAP_FIT_GRID`` grid over the carrier (:func:`plane_maps`); so the
centre maps exactly to the pattern centre, and the map matches the exact projection to ~1e-5 px
(tests/test_fastvideo.py). A plain local affine ``J = d uv / d(a, b)`` would be off by up to
0.034 px at the pattern rim (10 mm targets, 640x512 px, f = 1000 px) and 0.049 px (1024 px,
f = 1400 px), median 0.013 px (:func:`affine_error_px`): the perspective bending across a target
is not negligible at the 0.01 px level, hence the cubic map. ``J`` is still used to convert plane
distances into px for the blur profile.

Pixel model. By default (``render_supersample = 0``) a target is rendered analytically: the
pattern convolved with a Gaussian PSF of variance ``blur_sigma_px^2 + 1/12`` px^2 (the 1/12 is the
variance of the unit pixel box, which this model approximates by a Gaussian): each straight
edge becomes ``Phi(d / sigma)`` of the signed distance ``d`` (px), the disc edge uses the first-
order signed distance to the ellipse, and the quadrant wedge uses ``Phi(a) Phi(b) + Phi(-a)
Phi(-b)`` (exact for perpendicular image lines). Hand-written because
``targets.render_coverage`` (supersampled exact box integration) costs 5-18 ms per target
(supersample 4-8, measured), i.e. 0.1-0.4 s per 20-target frame, while this costs ~0.5 ms; the
edges sit exactly where the plane map puts them (the quadrant's line crossing exactly at the
centre projection), only the blur profile across an edge is approximate, and
tests/test_fastvideo.py bounds its difference from ``render_coverage``. With
``render_supersample = s >= 1`` the targets are rendered with ``targets.render_coverage`` (the
slow reference path; affine model, with ``J``).

Truth consistency. Drawn = the targets :func:`synthetic.fastcase.visibility` calls visible (after the handover drops).
A drawn target is *absent from the truth* when it is not whole in the frame or too close to
the border to be measured: its carrier (plus ``COVER_MARGIN_PX`` and 3 blur sigmas) or a
template matcher's window (``TRACK_WINDOW_*``) reaches outside the image, or something drawn
after it (the head, a nearer target's carrier, the occluder) comes within its pattern radius +
``COVER_MARGIN_PX`` + 3 blur sigmas. So every truth row is a
complete, unobstructed target, and a partly covered target is still drawn (the tracker must
notice it, ``tracker``'s ``quality_drop``) but has no truth row.

Frames are written as ``video/cam_<i>/frame_000000.png ...``: 8 bit, or 16-bit PNG holding
12-bit values (0..4095); or, with ``spec.video_format`` ``"cine"`` / ``"mraw"``, as one Phantom
``video/cam_<i>.cine`` or Photron ``video/cam_<i>.mraw`` + ``.cihx`` per camera (8 bit or 12 bit
packed, :mod:`synthetic.rawfile`). Noise: Gaussian read noise ``read_noise_dn`` (output DN), then
rounding and clipping.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from scipy.special import ndtr

from mdh_core.geometry.camera import project_car_points, project_points_jacobian
from mdh_core.track.targets import render_coverage

from synthetic.world import HEAD_OCCLUSION_SEMI_AXES_MM, RNG_BACKGROUND, RNG_FRAME_NOISE, RNG_TARGET_AXES

__all__ = [
    "CameraViews",
    "target_axes",
    "scene_targets",
    "camera_views",
    "covered_targets",
    "occluder_sphere",
    "silhouette_px",
    "analytic_coverage",
    "plane_maps",
    "cubic_monomials",
    "render_frame",
    "write_videos",
    "affine_error_px",
    "levels",
    "tracking_radius_px",
]

# --- named tolerances / thresholds, with their units ---------------------------------
#: Radius of a target's white carrier disc over the pattern radius (dimensionless). With 10 mm
#: targets the head layout's ~37 mm spacing keeps the 15 mm carriers apart.
CARRIER_RADIUS_FACTOR = 1.5
#: Variance of the unit pixel box (px^2), added to the PSF variance by the analytic renderer.
PIXEL_BOX_VARIANCE_PX2 = 1.0 / 12.0
#: A target patch reaches this many PSF sigmas beyond the carrier (dimensionless).
PATCH_REACH_SIGMAS = 4.0
#: A target is absent from the truth when the image border comes within its carrier radius +
#: this + 3 blur sigmas of its centre, or something drawn after it (the head, the occluder, a
#: nearer target's carrier) within its pattern radius + this + 3 blur sigmas (px).
COVER_MARGIN_PX = 2.0
#: A target is also absent from the truth when a template matcher's window cannot fit in the
#: image: radius TRACK_WINDOW_FACTOR * pattern radius + TRACK_WINDOW_MARGIN_PX around the centre
#: (the tracker's correlation_advanced window is ~1.77 r + 6.8 px, plus a seed search of 4 px).
TRACK_WINDOW_FACTOR = 1.8
TRACK_WINDOW_MARGIN_PX = 11.0
#: The exact plane-from-pixel map of a target is fitted by a cubic polynomial (no constant term,
#: so the centre maps exactly to the pattern centre) to the projections of a grid of this many
#: points per axis over the carrier square.
MAP_FIT_GRID = 6

# --- appearance (fractions of the white level) ----------------------------------------------
BACKGROUND_MEAN = 0.45
BACKGROUND_CONTRAST = 0.35
#: Random grid (columns, rows) upsampled to the background: low-frequency structure.
BACKGROUND_GRID = (7, 5)
BACKGROUND_VIGNETTE = 0.15
HEAD_LEVEL = 0.66
HEAD_SHADE = 0.15
OCCLUDER_LEVEL = 0.97
OCCLUDER_SHADE = 0.08
#: Points on a projected silhouette outline.
SILHOUETTE_POINTS = 256
#: cv2.fillPoly fractional bits for anti-aliased blobs.
FILL_SHIFT_BITS = 4
PNG_COMPRESSION = 1
#: ``SynthSpec.video_format`` values and the suffix of a camera's ``video`` path in case.toml.
VIDEO_FORMATS = ("png", "cine", "mraw")
VIDEO_SUFFIXES = {"png": "", "cine": ".cine", "mraw": ".mraw"}
#: RAW headers: trigger-relative number of frame 0 (0: frame 0 is the trigger image, matching the
#: case's ``first_frame_time_ms = 0``; equal for every camera, so no camera time offset).
RAW_FIRST_IMAGE_NO = 0
#: RAW headers: exposure as a fraction of the frame period (informative: the renderer has no
#: motion blur tied to it).
RAW_EXPOSURE_FRACTION = 0.5

# --- occluder (airbag) geometry ----------------------------------------------------------------
#: Active in frames [round(a n), round(b n)).
OCCLUDER_WINDOW = (0.30, 0.55)
#: Full radius (mm); it inflates from OCCLUDER_START_FRACTION of it over the first
#: OCCLUDER_GROWTH of the window.
OCCLUDER_RADIUS_MM = 35.0
OCCLUDER_START_FRACTION = 0.3
OCCLUDER_GROWTH = 0.4
#: Its centre lies this fraction of the way from cam_0's nominal centre to the head origin at
#: the middle of the window moved OCCLUDER_FORWARD_MM along car +x.
OCCLUDER_DEPTH_FRACTION = 0.55
OCCLUDER_FORWARD_MM = 60.0

#: (black, white) levels and the largest value per bit depth (16 bit holds 12-bit data).
LEVELS_DN = {8: (20.0, 230.0), 16: (240.0, 3000.0)}
MAX_DN = {8: 255, 16: 4095}

def levels(spec):
    """``(black, white, background, max_dn)`` in output DN for a spec."""
    black, white = LEVELS_DN[int(spec.bit_depth)]
    bg = BACKGROUND_MEAN * white if spec.background_dn is None else float(spec.background_dn)
    return black, white, bg, MAX_DN[int(spec.bit_depth)]


def _sigma_px(spec):
    return math.sqrt(spec.blur_sigma_px ** 2 + PIXEL_BOX_VARIANCE_PX2)


def _cover_margin_px(spec):
    return COVER_MARGIN_PX + 3.0 * spec.blur_sigma_px


# ----------------------------------------------------------------------------- geometry
def target_axes(normals, seed, stream):
    """In-plane unit axes of flat targets, perpendicular to their normals, random twist.

    Parameters
    ----------
    normals : ndarray, shape (N, 3)
        Unit normals in the targets' own frame.
    seed, stream : int
        ``np.random.default_rng([seed, RNG_TARGET_AXES, stream])``.

    Returns
    -------
    axes : ndarray, shape (N, 2, 3)
        ``e1, e2`` (same frame as ``normals``), ``e1 x e2 = n``.
    """
    n = np.asarray(normals, dtype=float)
    rng = np.random.default_rng([int(seed), RNG_TARGET_AXES, int(stream)])
    twist = rng.uniform(0.0, 2.0 * np.pi, len(n))
    ref = np.where(np.abs(n[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    a = np.cross(ref, n)
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b = np.cross(n, a)
    c, s = np.cos(twist)[:, None], np.sin(twist)[:, None]
    e1 = c * a + s * b
    e2 = np.cross(n, e1)
    return np.stack([e1, e2], axis=1)


def scene_targets(car_pts, car_nrm, head_pts, head_nrm, T_car_from_head, seed):
    """Every target of a case in ``car`` per frame, car targets first.

    Parameters
    ----------
    car_pts, car_nrm : ndarray, shape (Nc, 3)
        Car targets and unit normals in ``car`` (mm).
    head_pts, head_nrm : ndarray, shape (Nh, 3)
        Head targets and unit normals in ``head`` (mm).
    T_car_from_head : ndarray, shape (F, 4, 4)
    seed : int
        For the in-plane axes (:func:`target_axes`, stream 0 car, 1 head).

    Returns
    -------
    pts_car_mm : ndarray, shape (F, N, 3)
    axes_car : ndarray, shape (F, N, 2, 3)
        In-plane axes ``e1, e2``.
    is_head : ndarray of bool, shape (N,)
    """
    F = len(T_car_from_head)
    car_ax = target_axes(car_nrm, seed, 0)
    head_ax = target_axes(head_nrm, seed, 1)
    R, t = T_car_from_head[:, :3, :3], T_car_from_head[:, :3, 3]
    h_pts = np.einsum("fij,nj->fni", R, head_pts) + t[:, None]
    h_ax = np.einsum("fij,nkj->fnki", R, head_ax)
    pts = np.concatenate([np.broadcast_to(car_pts, (F,) + car_pts.shape), h_pts], axis=1)
    axes = np.concatenate([np.broadcast_to(car_ax, (F,) + car_ax.shape), h_ax], axis=1)
    is_head = np.r_[np.zeros(len(car_pts), bool), np.ones(len(head_pts), bool)]
    return pts, axes, is_head


@dataclass(frozen=True)
class CameraViews:
    """How every target of a case appears in one camera, per frame.

    Attributes
    ----------
    ids : tuple of str
        Car targets then head targets, shape (N,).
    is_head : ndarray of bool, shape (N,)
    uv_px : ndarray, shape (F, N, 2)
        Exact projections of the centres.
    J_px_per_mm : ndarray, shape (F, N, 2, 2)
        ``d uv / d(a, b)`` for the plane point ``P + a e1 + b e2``.
    range_mm : ndarray, shape (F, N)
        Distance from the camera centre (painter's order).
    head_range_mm : ndarray, shape (F,)
        Distance of the head origin from the camera centre.
    """

    ids: tuple
    is_head: np.ndarray
    uv_px: np.ndarray
    J_px_per_mm: np.ndarray
    range_mm: np.ndarray
    head_range_mm: np.ndarray


def _views(pts_car, axes_car, is_head, ids, T_car_from_cam, T_car_from_head, camera):
    R, t = T_car_from_cam[:, :3, :3], T_car_from_cam[:, :3, 3]
    pts_cam = np.einsum("fji,fnj->fni", R, pts_car - t[:, None])
    uv, J3 = project_points_jacobian(pts_cam, camera.K, camera.dist)
    axes_cam = np.einsum("fji,fnkj->fnki", R, axes_car)            # (F, N, 2, 3)
    J = np.einsum("fnij,fnkj->fnik", J3, axes_cam)                   # (F, N, 2, 2)
    rng_mm = np.linalg.norm(pts_car - t[:, None], axis=-1)
    head_rng = np.linalg.norm(T_car_from_head[:, :3, 3] - t, axis=-1)
    return CameraViews(tuple(ids), is_head, uv, J, rng_mm, head_rng)


def camera_views(sc, cam_id):
    """:class:`CameraViews` of camera ``cam_id`` of a :class:`~synthetic.fastcase.SynthCase`."""
    cam = next(c for c in sc.cameras if c.id == cam_id)
    pts, axes, is_head = scene_targets(sc.car_targets.xyz_mm, sc.car_normals_car, sc.head_targets.xyz_mm,
                                        sc.head_normals_head, sc.T_car_from_head, sc.spec.seed)
    ids = tuple(sc.car_targets.ids) + tuple(sc.head_targets.ids)
    return _views(pts, axes, is_head, ids, sc.T_car_from_cam[cam_id], sc.T_car_from_head, cam)


def silhouette_px(semi_axes_mm, T_car_from_body, T_car_from_cam, camera, n=SILHOUETTE_POINTS):
    """Image outline of an ellipsoid (centred on its body origin, axes along the body axes).

    The contour generator seen from the camera centre ``C`` is a planar ellipse: in coordinates
    scaled by the semi-axes the ellipsoid is the unit sphere, and the tangent points form the
    circle of centre ``c / |c|^2`` and radius ``sqrt(1 - 1 / |c|^2)`` perpendicular to ``c``.

    Parameters
    ----------
    semi_axes_mm : (3,) float
    T_car_from_body, T_car_from_cam : ndarray, shape (4, 4)
    camera : Camera

    Returns
    -------
    outline_px : ndarray, shape (n, 2), or None
        None when the camera is inside the ellipsoid or a point is behind the camera.
    """
    S = np.asarray(semi_axes_mm, dtype=float)
    T_body_from_car = np.linalg.inv(T_car_from_body)
    C_body = T_body_from_car[:3, :3] @ T_car_from_cam[:3, 3] + T_body_from_car[:3, 3]
    c = C_body / S
    cc = float(c @ c)
    if cc <= 1.0:
        return None
    k = c / math.sqrt(cc)
    ref = np.array([1.0, 0.0, 0.0]) if abs(k[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    a = np.cross(k, ref)
    a /= np.linalg.norm(a)
    b = np.cross(k, a)
    th = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)[:, None]
    q = c / cc + math.sqrt(1.0 - 1.0 / cc) * (np.cos(th) * a + np.sin(th) * b)
    p_car = (q * S) @ T_car_from_body[:3, :3].T + T_car_from_body[:3, 3]
    uv = project_car_points(p_car, T_car_from_cam, camera.K, camera.dist)
    return None if not np.all(np.isfinite(uv)) else uv


def occluder_sphere(spec, frames, T_car_from_cam0_nominal, head_origin_mid_car_mm):
    """The airbag-like occluder: centre (car, mm) and radius per frame (0 when inactive).

    Parameters
    ----------
    spec : SynthSpec
    frames : ndarray of int, shape (F,)
    T_car_from_cam0_nominal : ndarray, shape (4, 4)
        cam_0 without vibration.
    head_origin_mid_car_mm : ndarray, shape (3,)
        Head origin (car) at the middle of the window.

    Returns
    -------
    centre_car_mm : ndarray, shape (3,)
    radius_mm : ndarray, shape (F,)
    """
    n = spec.n_frames
    a, b = (int(round(w * n)) for w in OCCLUDER_WINDOW)
    b = max(b, a + 1)
    C0 = T_car_from_cam0_nominal[:3, 3]
    target = np.asarray(head_origin_mid_car_mm, float) + [OCCLUDER_FORWARD_MM, 0.0, 0.0]
    centre = C0 + OCCLUDER_DEPTH_FRACTION * (target - C0)
    f = np.asarray(frames, dtype=float)
    s = np.clip((f - a) / max(1.0, OCCLUDER_GROWTH * (b - a)), 0.0, 1.0)
    grow = OCCLUDER_START_FRACTION + (1.0 - OCCLUDER_START_FRACTION) * 0.5 * (1.0 - np.cos(np.pi * s))
    radius = np.where((f >= a) & (f < b), OCCLUDER_RADIUS_MM * grow, 0.0)
    return centre, radius


def _sphere_T(centre):
    T = np.eye(4)
    T[:3, 3] = centre
    return T


# ----------------------------------------------------------------------------- truth hiding
def covered_targets(spec, cameras, T_car_from_cam, T_car_from_head, car_pts, car_nrm, head_pts, head_nrm,
                    drawn, occluder=None):
    """Which drawn targets are not whole in the frame (absent from the truth in video mode).

    Parameters
    ----------
    spec : SynthSpec
    cameras : sequence of Camera
    T_car_from_cam : dict cam_id -> ndarray (F, 4, 4)
    T_car_from_head : ndarray, shape (F, 4, 4)
    car_pts, car_nrm : ndarray, shape (Nc, 3)
        Car targets and normals in ``car``.
    head_pts, head_nrm : ndarray, shape (Nh, 3)
        Head targets and normals in ``head``.
    drawn : dict cam_id -> ndarray of bool, shape (F, Nc + Nh)
        The targets drawn (car first).
    occluder : (centre_car_mm (3,), radius_mm (F,)), optional
        The occluder when ``spec.occluder`` (:func:`synthetic.fastcase.occluder_truth`).

    Returns
    -------
    dict cam_id -> ndarray of bool, shape (F, Nc + Nh)
        True where a drawn target is cut by the image border or (partly) covered by the head,
        a nearer target's carrier or the occluder (module docstring).
    """
    F = len(T_car_from_head)
    pts, axes, is_head = scene_targets(car_pts, car_nrm, head_pts, head_nrm, T_car_from_head, spec.seed)
    ids = [str(i) for i in range(len(is_head))]
    margin = _cover_margin_px(spec)
    occ_centre, occ_radius = occluder if spec.occluder else (None, None)
    head_axes = np.asarray(HEAD_OCCLUSION_SEMI_AXES_MM)
    out = {}
    for cam in cameras:
        T_cam = T_car_from_cam[cam.id]
        v = _views(pts, axes, is_head, ids, T_cam, T_car_from_head, cam)
        smax = np.linalg.norm(v.J_px_per_mm, ord=2, axis=(-2, -1))            # (F, N) px per mm
        r_carrier = CARRIER_RADIUS_FACTOR * spec.target_radius_mm * smax          # px
        reach = spec.target_radius_mm * smax + margin                             # pattern + margin, px
        w, h = cam.image_size
        u, vv = v.uv_px[..., 0], v.uv_px[..., 1]
        rb = np.maximum(r_carrier + margin, TRACK_WINDOW_FACTOR * spec.target_radius_mm * smax + TRACK_WINDOW_MARGIN_PX)
        cov = ~((u - rb >= 0) & (vv - rb >= 0) & (u + rb <= w - 1) & (vv + rb <= h - 1))
        d = drawn[cam.id]
        for f in range(F):
            idx = np.flatnonzero(d[f])
            if len(idx) == 0:
                continue
            pos = v.uv_px[f, idx]
            # the head is drawn after the car targets farther than its origin
            poly = silhouette_px(head_axes, T_car_from_head[f], T_cam[f], cam)
            if poly is not None:
                behind = ~is_head[idx] & (v.range_mm[f, idx] > v.head_range_mm[f])
                for j in idx[behind]:
                    cov[f, j] |= _poly_dist(poly, v.uv_px[f, j]) > -reach[f, j]
            if spec.occluder and occ_radius[f] > 0:
                poly = silhouette_px([occ_radius[f]] * 3, _sphere_T(occ_centre), T_cam[f], cam)
                if poly is not None:
                    for j in idx:
                        cov[f, j] |= _poly_dist(poly, v.uv_px[f, j]) > -reach[f, j]
            # a nearer target's carrier is drawn after it
            gap = np.linalg.norm(pos[:, None] - pos[None, :], axis=-1)
            near = v.range_mm[f, idx][None, :] < v.range_mm[f, idx][:, None]
            hit = near & (gap < reach[f, idx][:, None] + r_carrier[f, idx][None, :])
            cov[f, idx] |= hit.any(axis=1)
        out[cam.id] = cov & d
    return out


def _poly_dist(poly_px, uv):
    """Signed distance (px) of a point from a closed outline, positive inside (OpenCV)."""
    return cv2.pointPolygonTest(poly_px.astype(np.float32).reshape(-1, 1, 2),
                                (float(uv[0]), float(uv[1])), True)


# ----------------------------------------------------------------------------- rendering
def _edge(d_px, sigma):
    return ndtr(d_px / sigma)


def _coverages(kind, wx, wy, Mi, radius, carrier, sigma):
    """Black-pattern and carrier coverage at pixels whose plane coordinates are (wx, wy).

    ``Mi`` (2x2, plane units per px) is the inverse Jacobian at the centre: it converts plane
    distances from the edges into px for the PSF profile (the edge *positions* come from
    ``wx, wy`` alone).
    """
    rho = np.hypot(wx, wy)
    gx = Mi[0, 0] * wx + Mi[1, 0] * wy            # rho * grad(rho) w.r.t. (u, v)
    gy = Mi[0, 1] * wx + Mi[1, 1] * wy
    g = np.hypot(gx, gy)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_grad = np.where(g > 0, rho / g, 1.0 / np.linalg.norm(Mi, 2))   # px per plane unit
    cover_carrier = _edge((carrier - rho) * inv_grad, sigma)
    disc = _edge((radius - rho) * inv_grad, sigma)
    if kind == "dot":
        return disc, cover_carrier
    a = _edge(wx * (1.0 / math.hypot(Mi[0, 0], Mi[0, 1])), sigma)
    b = _edge(wy * (1.0 / math.hypot(Mi[1, 0], Mi[1, 1])), sigma)
    return disc * (a * b + (1.0 - a) * (1.0 - b)), cover_carrier


def analytic_coverage(kind, size_wh, centre_uv_px, radius_px, affine, blur_sigma_px=0.0):
    """Black-pattern coverage by the analytic Gaussian-PSF model (as ``targets.render_coverage``).

    The affine special case of the renderer (the renderer itself uses the exact perspective map
    of each target's plane), for comparison with ``targets.render_coverage``.

    Parameters
    ----------
    kind : {"quadrant", "dot"}
    size_wh : (int, int)
    centre_uv_px : (float, float)
    radius_px : float
        Pattern radius in pattern units (px before ``affine``).
    affine : array-like, shape (2, 2)
        Image px per pattern unit.
    blur_sigma_px : float

    Returns
    -------
    coverage : ndarray, shape (h, w), float in [0, 1]
    """
    w, h = (int(s) for s in size_wh)
    dv, du = np.mgrid[0:h, 0:w].astype(float)
    du -= centre_uv_px[0]
    dv -= centre_uv_px[1]
    Mi = np.linalg.inv(np.asarray(affine, float))
    sigma = math.sqrt(blur_sigma_px ** 2 + PIXEL_BOX_VARIANCE_PX2)
    wx = Mi[0, 0] * du + Mi[0, 1] * dv
    wy = Mi[1, 0] * du + Mi[1, 1] * dv
    black, _ = _coverages(kind, wx, wy, Mi, float(radius_px), CARRIER_RADIUS_FACTOR * float(radius_px), sigma)
    return black


def cubic_monomials(du, dv):
    """Cubic monomials without the constant term, the basis of :func:`plane_maps`.

    Returns
    -------
    ndarray, shape du.shape + (9,)
        ``du, dv, du^2, du dv, dv^2, du^3, du^2 dv, du dv^2, dv^3``.
    """
    return np.stack([du, dv, du * du, du * dv, dv * dv, du ** 3, du * du * dv, du * dv * dv, dv ** 3], axis=-1)


def plane_maps(pts_car, axes_car, T_car_from_cam, camera, extent_mm):
    """Cubic maps from pixel offsets to target-plane coordinates, fitted to exact projections.

    For each target the plane points ``P + a e1 + b e2`` on a ``MAP_FIT_GRID`` x
    ``MAP_FIT_GRID`` grid over ``[-extent, extent]^2`` are projected exactly (distortion
    included); ``(a, b)`` is then fitted as a cubic polynomial of ``(du, dv) / scale`` (offsets
    from the exact centre projection) without a constant term, so the centre maps to (0, 0)
    exactly.

    Parameters
    ----------
    pts_car : ndarray, shape (N, 3)
    axes_car : ndarray, shape (N, 2, 3)
    T_car_from_cam : ndarray, shape (4, 4)
    camera : Camera
    extent_mm : float

    Returns
    -------
    uv_px : ndarray, shape (N, 2)
        Exact centre projections.
    coef : ndarray, shape (N, 9, 2)
        ``(a, b) = cubic_monomials(du / scale, dv / scale) @ coef`` in mm.
    scale : ndarray, shape (N,)
        px, the grid's image extent.
    """
    g = np.linspace(-extent_mm, extent_mm, MAP_FIT_GRID)
    A, B = np.meshgrid(g, g)
    ab = np.column_stack([A.ravel(), B.ravel()])                           # (G, 2) mm
    R, t = T_car_from_cam[:3, :3], T_car_from_cam[:3, 3]
    P = pts_car[:, None, :] + np.einsum("gk,nkd->ngd", ab, axes_car)       # (N, G, 3)
    pts_cam = np.concatenate([pts_car[:, None, :], P], axis=1) @ R - t @ R
    uv_all = _project_cam(pts_cam, camera)
    uv0, uv = uv_all[:, 0], uv_all[:, 1:]
    d = uv - uv0[:, None]
    scale = np.maximum(np.abs(d).max(axis=(1, 2)), 1e-9)
    X = cubic_monomials(d[..., 0] / scale[:, None], d[..., 1] / scale[:, None])  # (N, G, 9)
    XtX = np.einsum("ngi,ngj->nij", X, X)
    Xty = np.einsum("ngi,gk->nik", X, ab)
    return uv0, np.linalg.solve(XtX, Xty), scale


def _cubic(du, dv, c):
    """``cubic_monomials(du, dv) @ c`` on the grid du (W,) x dv (H, 1), nested in dv (fast)."""
    p0 = du * (c[0] + du * (c[2] + du * c[5]))
    p1 = c[1] + du * (c[3] + du * c[6])
    p2 = c[4] + du * c[7]
    return p0 + dv * (p1 + dv * (p2 + dv * c[8]))


def _project_cam(pts_cam, camera):
    from mdh_core.geometry.camera import project_points

    return project_points(pts_cam, camera.K, camera.dist)


def _patch_box(uv, J, carrier_mm, sigma, w, h):
    hu = carrier_mm * math.hypot(J[0, 0], J[0, 1]) + PATCH_REACH_SIGMAS * sigma + 1.0
    hv = carrier_mm * math.hypot(J[1, 0], J[1, 1]) + PATCH_REACH_SIGMAS * sigma + 1.0
    u0, u1 = max(0, math.floor(uv[0] - hu)), min(w - 1, math.ceil(uv[0] + hu))
    v0, v1 = max(0, math.floor(uv[1] - hv)), min(h - 1, math.ceil(uv[1] + hv))
    return u0, u1, v0, v1


def _draw_target(img, spec, uv, J, coef, scale, black, white):
    """Composite one target (pattern on its white carrier) into ``img`` (float32 DN)."""
    h, w = img.shape
    r_mm = spec.target_radius_mm
    carrier_mm = CARRIER_RADIUS_FACTOR * r_mm
    sigma = _sigma_px(spec)
    u0, u1, v0, v1 = _patch_box(uv, J, carrier_mm, sigma, w, h)
    if u0 > u1 or v0 > v1:
        return
    if spec.render_supersample == 0:
        du = (np.arange(u0, u1 + 1, dtype=float) - uv[0]) / scale
        dv = (np.arange(v0, v1 + 1, dtype=float)[:, None] - uv[1]) / scale
        wx, wy = (_cubic(du, dv, coef[:, k]) for k in (0, 1))
        cb, cc = _coverages(spec.target_kind, wx, wy, np.linalg.inv(J), r_mm, carrier_mm, sigma)
    else:
        size = (u1 - u0 + 1, v1 - v0 + 1)
        c = (uv[0] - u0, uv[1] - v0)
        ss, blur = int(spec.render_supersample), spec.blur_sigma_px
        cb = render_coverage(spec.target_kind, size, c, r_mm, 0.0, J, ss, blur)
        cc = render_coverage("dot", size, c, carrier_mm, 0.0, J, ss, blur)
    region = img[v0:v1 + 1, u0:u1 + 1]
    region *= (1.0 - cc).astype(np.float32)
    region += (white * cc - (white - black) * cb).astype(np.float32)


def _draw_blob(img, poly_px, level, shade):
    """Anti-aliased filled outline, level shaded from (1 + shade) at the top to (1 - shade)."""
    h, w = img.shape
    u0, v0 = np.floor(poly_px.min(axis=0)).astype(int) - 1
    u1, v1 = np.ceil(poly_px.max(axis=0)).astype(int) + 1
    u0, v0, u1, v1 = max(0, u0), max(0, v0), min(w - 1, u1), min(h - 1, v1)
    if u0 > u1 or v0 > v1:
        return
    mask = np.zeros((v1 - v0 + 1, u1 - u0 + 1), np.uint8)
    # +0.5: fillPoly's pixel (0, 0) covers [0, 1) in its fixed-point coordinates
    pts = np.rint((poly_px - [u0, v0] + 0.5) * (1 << FILL_SHIFT_BITS)).astype(np.int32)
    cv2.fillPoly(mask, [pts.reshape(-1, 1, 2)], 255, cv2.LINE_AA, FILL_SHIFT_BITS)
    m = mask.astype(np.float32) / 255.0
    vs = np.arange(v0, v1 + 1, dtype=np.float32)[:, None]
    top, bottom = poly_px[:, 1].min(), poly_px[:, 1].max()
    s = (vs - top) / max(1.0, bottom - top)
    shaded = level * (1.0 + shade * (1.0 - 2.0 * s))
    region = img[v0:v1 + 1, u0:u1 + 1]
    region *= 1.0 - m
    region += m * shaded


def _background(spec, cam_index, w, h):
    _, _, bg, _ = levels(spec)
    rng = np.random.default_rng([spec.seed, RNG_BACKGROUND, cam_index])
    gw, gh = BACKGROUND_GRID
    grid = rng.uniform(-1.0, 1.0, (gh, gw)).astype(np.float32)
    up = cv2.resize(grid, (w, h), interpolation=cv2.INTER_CUBIC)
    up /= max(1e-6, float(np.abs(up).max()))
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    r2 = ((xx - (w - 1) / 2) / (w / 2)) ** 2 + ((yy - (h - 1) / 2) / (h / 2)) ** 2
    return (bg * (1.0 + BACKGROUND_CONTRAST * up) * (1.0 - BACKGROUND_VIGNETTE * 0.5 * r2)).astype(np.float32)


class _Renderer:
    """Per-camera state (views, drawn mask, background) for rendering its frames."""

    def __init__(self, sc, cam_index):
        self.sc = sc
        self.spec = sc.spec
        self.cam = sc.cameras[cam_index]
        self.index = cam_index
        self.pts, self.axes, _ = scene_targets(sc.car_targets.xyz_mm, sc.car_normals_car, sc.head_targets.xyz_mm,
                                                sc.head_normals_head, sc.T_car_from_head, sc.spec.seed)
        self.views = camera_views(sc, self.cam.id)
        col = {t: k for k, t in enumerate(self.views.ids)}
        dr = sc.drawn_tracks
        m = dr.camera == self.cam.id
        self.drawn = np.zeros(self.views.range_mm.shape, bool)
        self.drawn[dr.frame[m], [col[t] for t in dr.target[m]]] = True
        w, h = self.cam.image_size
        self.background = _background(self.spec, cam_index, w, h)
        if self.spec.occluder:
            self.occ_centre, self.occ_radius = sc.occluder

    def signal(self, f):
        """Noise-free frame ``f`` in DN, float32 (h, w)."""
        spec, v = self.spec, self.views
        black, white, _, _ = levels(spec)
        img = self.background.copy()
        T_cam = self.sc.T_car_from_cam[self.cam.id][f]
        idx = np.flatnonzero(self.drawn[f])
        idx = idx[np.argsort(-v.range_mm[f, idx], kind="stable")]          # far to near
        extent = CARRIER_RADIUS_FACTOR * spec.target_radius_mm
        _, coef, scale = plane_maps(self.pts[f, idx], self.axes[f, idx], T_cam, self.cam, extent)
        maps = {j: (coef[k], scale[k]) for k, j in enumerate(idx)}
        first = [j for j in idx if not v.is_head[j] and v.range_mm[f, j] > v.head_range_mm[f]]
        rest = [j for j in idx if j not in set(first)]
        for j in first:
            _draw_target(img, spec, v.uv_px[f, j], v.J_px_per_mm[f, j], *maps[j], black, white)
        poly = silhouette_px(np.asarray(HEAD_OCCLUSION_SEMI_AXES_MM), self.sc.T_car_from_head[f], T_cam, self.cam)
        if poly is not None:
            _draw_blob(img, poly, HEAD_LEVEL * white, HEAD_SHADE)
        for j in rest:
            _draw_target(img, spec, v.uv_px[f, j], v.J_px_per_mm[f, j], *maps[j], black, white)
        if spec.occluder and self.occ_radius[f] > 0:
            poly = silhouette_px([self.occ_radius[f]] * 3, _sphere_T(self.occ_centre), T_cam, self.cam)
            if poly is not None:
                _draw_blob(img, poly, OCCLUDER_LEVEL * white, OCCLUDER_SHADE)
        return img

    def frame(self, f, noise=True):
        """Frame ``f`` with read noise, rounded and clipped: uint8 or uint16 (12-bit values)."""
        spec = self.spec
        img = self.signal(f)
        if noise and spec.read_noise_dn > 0:
            # OpenCV's generator (thread-local, seeded per frame): 3.5x faster than numpy's for a
            # megapixel frame (10 vs 36 ms measured), deterministic for a given OpenCV build
            noise_img = np.empty_like(img)
            seed = int(np.random.default_rng([spec.seed, RNG_FRAME_NOISE, self.index, int(f)]).integers(1, 2**31 - 1))
            cv2.setRNGSeed(seed)
            cv2.randn(noise_img, 0.0, float(spec.read_noise_dn))
            img += noise_img
        _, _, _, max_dn = levels(spec)
        np.rint(img, out=img)
        np.clip(img, 0, max_dn, out=img)
        return img.astype(np.uint8 if spec.bit_depth == 8 else np.uint16)


def render_frame(sc, cam_id, frame, noise=True):
    """One frame of a video-mode synthetic case.

    Parameters
    ----------
    sc : SynthCase
        From :func:`synthetic.fastcase.generate` with ``spec.video = True``.
    cam_id : str
    frame : int
    noise : bool
        False: the noise-free signal in DN (float32), not quantised.

    Returns
    -------
    image : ndarray, shape (h, w)
        uint8, or uint16 with 12-bit values (``bit_depth = 16``); float32 when ``noise`` is False.
    """
    k = [c.id for c in sc.cameras].index(cam_id)
    r = _Renderer(sc, k)
    return r.frame(int(frame)) if noise else r.signal(int(frame))


def _rendered_in_order(renderer, n_frames, ex, in_flight):
    """Frames ``0..n_frames-1`` of ``renderer`` in order, rendered in ``ex`` with at most
    ``in_flight`` frames submitted ahead (memory bounded by frames in flight, not the sequence)."""
    pending = []
    for f in range(n_frames):
        pending.append(ex.submit(renderer.frame, f))
        if len(pending) >= in_flight:
            yield pending.pop(0).result()
    for fut in pending:
        yield fut.result()


def write_videos(sc, out_dir, workers=2):
    """Write every camera's frames in ``sc.spec.video_format``.

    * ``"png"``: ``out_dir/video/<cam_id>/frame_000000.png ...``. Stale ``frame_*.png`` files in
      those folders are removed first; each frame is written atomically (temporary file + rename).
    * ``"cine"``: ``out_dir/video/<cam_id>.cine`` (Phantom, packed 12 bit or 8 bit).
    * ``"mraw"``: ``out_dir/video/<cam_id>.mraw`` + ``.cihx`` (Photron, packed 12 bit or 8 bit).

    RAW headers (:mod:`synthetic.rawfile`): frame rate ``spec.fps``, exposure
    :data:`RAW_EXPOSURE_FRACTION` of the frame period, frame 0 is the trigger image
    (:data:`RAW_FIRST_IMAGE_NO`, so the case's ``first_frame_time_ms = 0`` is the trigger), serial
    ``1000 + camera index``. Frames are rendered (and PNG-encoded) in ``workers`` threads (OpenCV
    and most numpy work release the GIL; every frame's noise is seeded by its own number, so the
    output does not depend on the scheduling); RAW files are written in frame order with at most
    ``2 * workers`` frames in flight.

    Returns
    -------
    dict cam_id -> Path
        The frame folders (``"png"``) or the ``.cine`` / ``.mraw`` files.
    """
    from concurrent.futures import ThreadPoolExecutor

    from mdh_core.io.tables import atomic_write

    from synthetic import rawfile

    spec = sc.spec
    fmt = spec.video_format
    params = [cv2.IMWRITE_PNG_COMPRESSION, PNG_COMPRESSION]
    out = {}

    def one(renderer, folder, f):
        ok, buf = cv2.imencode(".png", renderer.frame(f), params)
        if not ok:
            raise RuntimeError(f"PNG encoding of {folder.name} frame {f} failed")
        with atomic_write(folder / f"frame_{f:06d}.png", "wb") as fh:
            fh.write(buf.tobytes())

    n = len(sc.frames)
    with ThreadPoolExecutor(max_workers=max(1, int(workers))) as ex:
        for k, cam in enumerate(sc.cameras):
            r = _Renderer(sc, k)
            if fmt == "png":
                folder = Path(out_dir) / "video" / cam.id
                folder.mkdir(parents=True, exist_ok=True)
                for old in folder.glob("frame_*.png"):
                    old.unlink()
                for fut in [ex.submit(one, r, folder, f) for f in range(n)]:
                    fut.result()
                out[cam.id] = folder
                continue
            w, h = cam.image_size
            path = Path(out_dir) / "video" / f"{cam.id}{VIDEO_SUFFIXES[fmt]}"
            write = rawfile.write_cine if fmt == "cine" else rawfile.write_mraw
            write(path, _rendered_in_order(r, n, ex, 2 * max(1, int(workers))), width=int(w), height=int(h),
                  n_frames=n, fps=float(spec.fps), bit_depth=8 if spec.bit_depth == 8 else 12,
                  first_image_no=RAW_FIRST_IMAGE_NO, exposure_us=RAW_EXPOSURE_FRACTION * 1e6 / float(spec.fps),
                  serial=1000 + k)
            out[cam.id] = path
    return out


# ----------------------------------------------------------------------------- checks, hints
def affine_error_px(sc, n_angles=32):
    """Largest deviation of the affine target model from the exact projection, per drawn row.

    For points ``P + r (cos t e1 + sin t e2)`` on the pattern rim (``r = target_radius_mm``),
    ``|project(point) - (uv + J r (cos t, sin t))|`` maximised over ``t``.

    Returns
    -------
    err_px : ndarray, shape (len(sc.drawn_tracks),)
        In the row order of ``sc.drawn_tracks``.
    """
    dr = sc.drawn_tracks
    err = np.zeros(len(dr))
    th = np.linspace(0.0, 2.0 * np.pi, n_angles, endpoint=False)
    rim = sc.spec.target_radius_mm * np.column_stack([np.cos(th), np.sin(th)])     # (A, 2) mm
    pts, axes, _ = scene_targets(sc.car_targets.xyz_mm, sc.car_normals_car, sc.head_targets.xyz_mm,
                                  sc.head_normals_head, sc.T_car_from_head, sc.spec.seed)
    for cam in sc.cameras:
        v = camera_views(sc, cam.id)
        col = {t: k for k, t in enumerate(v.ids)}
        rows = np.flatnonzero(dr.camera == cam.id)
        f = dr.frame[rows]
        j = np.array([col[t] for t in dr.target[rows]], dtype=int)
        p = pts[f, j][:, None, :] + np.einsum("ak,nkd->nad", rim, axes[f, j])          # (R, A, 3)
        T = sc.T_car_from_cam[cam.id][f]
        exact = project_car_points(p, T, cam.K, cam.dist)
        lin = v.uv_px[f, j][:, None, :] + np.einsum("nik,ak->nai", v.J_px_per_mm[f, j], rim)
        err[rows] = np.linalg.norm(exact - lin, axis=-1).max(axis=1)
    return err


def tracking_radius_px(sc):
    """Apparent pattern radius of each target in its seed rows: ``r sqrt(|det J|)``, px.

    Returns
    -------
    dict target_id -> float
        Mean over the cameras' seed frames (the tracker's per-target ``target_radius_px``).
    """
    out = {}
    for cam in sc.cameras:
        v = camera_views(sc, cam.id)
        col = {t: k for k, t in enumerate(v.ids)}
        m = sc.seeds.camera == cam.id
        for f, t in zip(sc.seeds.frame[m], sc.seeds.target[m]):
            J = v.J_px_per_mm[int(f), col[t]]
            out.setdefault(str(t), []).append(sc.spec.target_radius_mm * math.sqrt(abs(np.linalg.det(J))))
    return {t: float(np.mean(r)) for t, r in out.items()}
