"""Wand calibration: relative poses of two or more cameras from a bar with two lit balls.

A wand (two bright balls a calibrated distance apart) is waved through the measuring volume;
every frame in which the cameras see both balls gives two 3-D points. The cameras' relative
poses follow from the essential matrix (first camera against each other one), the scale from
the wand length, and a sparse bundle adjustment refines all poses (optionally the
intrinsics) and the ball positions. The spread of the reconstructed wand lengths is the
quality measure, as in the classic wand tools (easyWand, Argus).

Frames and units
----------------
* ``ref``: the first camera's OpenCV frame (``cam_<id of camera 1>``), mm. All relative
  poses are ``T_ref_from_cam`` until the optional alignment to the car frame.
* ``car``: when car reference targets (``id,x,y,z``) and their 2-D positions in the cameras
  (``frame,camera,target,u,v``) are given, they are triangulated in ``ref`` and a rigid fit
  gives ``T_car_from_ref``; then each camera gets ``T_car_from_cam``.
* Pixels: OpenCV convention, the centre of the top-left pixel is ``(0, 0)``.

Libraries used and why
----------------------
* Blobs: ``cv2.connectedComponentsWithStats`` on a threshold; the sub-pixel centre is the
  background-subtracted intensity centroid over a window around each blob (a few numpy lines:
  OpenCV's ``SimpleBlobDetector`` rounds to its thresholded contours' moments).
* Essential matrix and pose: ``cv2.findEssentialMat`` (RANSAC) and ``cv2.recoverPose``.
* Bundle adjustment: ``scipy.optimize.least_squares`` (trust-region reflective, sparse
  finite-difference Jacobian from ``jac_sparsity``) through mdh's own projection model.
* Car alignment: ``mdh_core.geometry.triangulate.triangulate_points`` and
  ``mdh_core.geometry.transforms.rigid_fit`` (Kabsch).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import lil_matrix

from mdh_core.calibrate.panel import stereo_geometry
from mdh_core.geometry.camera import Camera, project_points, undistort_points
from mdh_core.errors import MdhGeometryError, MdhInputError
from mdh_core.tolerances import MIN_STEREO_ANGLE_DEG
from mdh_core.geometry.transforms import (
    apply_transform,
    invert_transform,
    rigid_fit,
    rotvec_xyz_from_transform,
    transform_from,
    transform_from_rotvec_xyz,
)
from mdh_core.geometry.triangulate import triangulate_points

# --- named tolerances and tuning constants, with their units ---------------------------------
#: Blob pixels are those brighter than background + this fraction of (peak - background).
BALL_THRESHOLD_FRACTION = 0.5
#: A frame without this much contrast (peak - background) in 8-bit grey levels (scaled for
#: deeper images) has no lit ball.
BALL_MIN_CONTRAST = 20.0
#: Blob area limits, px (smaller: noise; larger: a reflection or a lamp).
BALL_MIN_AREA_PX = 3
BALL_MAX_AREA_PX = 5000
#: Centroid window = blob bounding box grown by this factor of its half size plus 2 px.
BALL_WINDOW_GROW = 1.0
#: Frames used at least (per camera pair for the essential matrix; in total for the bundle).
MIN_WAND_FRAMES = 20
#: RANSAC threshold of the essential matrix, px (converted with the mean focal length).
ESSENTIAL_RANSAC_PX = 1.0
#: A frame's ball correspondence is ambiguous (wand along an epipolar line) when the better
#: assignment's Sampson error is not below this fraction of the other's.
AMBIGUITY_RATIO = 0.25
#: Outlier frames: reprojection error above max(OUTLIER_FLOOR_PX, OUTLIER_SIGMAS * robust
#: sigma of the residuals), or wand length off by more than OUTLIER_SIGMAS * robust sigma of
#: the lengths (robust sigma = 1.4826 * median absolute deviation).
OUTLIER_FLOOR_PX = 0.5
OUTLIER_SIGMAS = 5.0
#: ... and the length limit is at least this fraction of the nominal length (dimensionless).
OUTLIER_LENGTH_FLOOR = 0.005
#: Bundle rounds (adjust, reject outliers, adjust again) at most.
MAX_BUNDLE_ROUNDS = 3
#: least_squares stopping tolerances (relative cost change, scaled step).
BA_FTOL = 1e-10
BA_XTOL = 1e-10
#: least_squares: at most this many residual evaluations per bundle round.
BA_MAX_NFEV = 100
#: Weight of the per-frame wand-length residuals (length - nominal) in the bundle, px per mm.
#: They fix the scale and, with ``refine_intrinsics``, the focal-length/depth direction that
#: the reprojections alone leave almost free. Weak on purpose: 1 mm of length error costs as
#: much as 0.1 px of reprojection error, so the reported length spread stays a measurement.
LENGTH_WEIGHT_PX_PER_MM = 0.1
#: Intrinsics refined per camera with ``refine_intrinsics``.
REFINED_INTRINSICS = ("fx", "fy", "cx", "cy", "k1", "k2")


# --- ball detection ------------------------------------------------------------------------
def detect_balls(image, min_area_px=BALL_MIN_AREA_PX, max_area_px=BALL_MAX_AREA_PX):
    """Sub-pixel centres of the two lit wand balls in one image.

    Parameters
    ----------
    image : ndarray, shape (H, W) (or (H, W, 3) RGB)
        Any bit depth; bright balls on a darker background.
    min_area_px, max_area_px : int
        Thresholded blob area limits, px.

    Returns
    -------
    uv_px : ndarray, shape (2, 2), or None
        The two centres (order arbitrary), px.
    reason : str or None
        Why there is no result (e.g. ``"3 blobs (expected 2)"``), None on success.
    """
    img = np.asarray(image)
    if img.ndim == 3:
        img = img.astype(np.float64).mean(axis=2)
    img = img.astype(np.float64)
    h, w = img.shape
    scale = 1.0 if np.asarray(image).dtype == np.uint8 else max(1.0, img.max() / 255.0)
    background = float(np.median(img))
    peak = float(img.max())
    if peak - background < BALL_MIN_CONTRAST * scale:
        return None, "no lit ball (no bright blob)"
    threshold = background + BALL_THRESHOLD_FRACTION * (peak - background)
    mask = (img > threshold).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    keep = [i for i in range(1, n) if min_area_px <= stats[i, cv2.CC_STAT_AREA] <= max_area_px]
    if len(keep) != 2:
        return None, f"{len(keep)} blobs (expected 2)"
    centres = []
    for i in keep:
        x, y, bw, bh = (int(stats[i, k]) for k in (cv2.CC_STAT_LEFT, cv2.CC_STAT_TOP,
                                                    cv2.CC_STAT_WIDTH, cv2.CC_STAT_HEIGHT))
        if x == 0 or y == 0 or x + bw == w or y + bh == h:
            return None, "a ball touches the image border"
        gu = int(np.ceil(BALL_WINDOW_GROW * bw / 2 + 2))
        gv = int(np.ceil(BALL_WINDOW_GROW * bh / 2 + 2))
        u0, v0 = max(x - gu, 0), max(y - gv, 0)
        u1, v1 = min(x + bw + gu, w), min(y + bh + gv, h)
        win = img[v0:v1, u0:u1]
        other = (labels[v0:v1, u0:u1] > 0) & (labels[v0:v1, u0:u1] != i)
        border = np.concatenate([win[0], win[-1], win[:, 0], win[:, -1]])
        weights = np.clip(win - np.median(border), 0.0, None)
        weights[other] = 0.0
        total = weights.sum()
        vv, uu = np.mgrid[v0:v1, u0:u1]
        centres.append([(weights * uu).sum() / total, (weights * vv).sum() / total])
    return np.array(centres), None


def detect_wand_video(reader, progress=None):
    """Ball centres in every frame of one video.

    Parameters
    ----------
    reader : mdh_core.io.video.VideoReader
    progress : callable, optional
        ``progress(iterable, total=, desc=)`` wrapper (tqdm-like).

    Returns
    -------
    uv_px : ndarray, shape (F, 2, 2)
        NaN where the frame has no usable pair of balls.
    reasons : dict
        frame -> reason for the frames without a result.
    """
    n = len(reader)
    uv = np.full((n, 2, 2), np.nan)
    reasons = {}
    frames = range(n)
    if progress is not None:
        frames = progress(frames, total=n, desc=f"balls {getattr(reader, 'path', '')}")
    for k in frames:
        centres, reason = detect_balls(reader.read_gray(k))
        if centres is None:
            reasons[k] = reason
        else:
            uv[k] = centres
    return uv, reasons


# --- relative orientation ------------------------------------------------------------------
def _sampson_px(E, x1, x2, f_px):
    """Sampson epipolar distance of normalised correspondences, converted to px."""
    h1 = np.column_stack([x1, np.ones(len(x1))])
    h2 = np.column_stack([x2, np.ones(len(x2))])
    Ex1 = h1 @ E.T
    Etx2 = h2 @ E
    num = np.sum(h2 * Ex1, axis=1) ** 2
    den = Ex1[:, 0] ** 2 + Ex1[:, 1] ** 2 + Etx2[:, 0] ** 2 + Etx2[:, 1] ** 2
    return np.sqrt(num / den) * f_px


def match_pair(xy0, xyk, f_px, cam_label):
    """Essential matrix, ball correspondences and relative pose of camera k to camera 0.

    Both ball assignments of every frame go into a RANSAC estimate of E (the wrong ones are
    outliers); each frame then keeps the assignment with the smaller Sampson error, unless
    the two are too close to call (wand along an epipolar line).

    Parameters
    ----------
    xy0, xyk : ndarray, shape (F, 2, 2)
        Undistorted normalised ball coordinates in camera 0 and camera k (NaN: not seen).
    f_px : float
        Mean focal length, px (for thresholds).
    cam_label : str
        For messages.

    Returns
    -------
    T_k_from_0 : ndarray, shape (4, 4)
        Rotation and unit-length translation.
    swap : ndarray of bool, shape (F,)
        True where camera k's balls are in the opposite order to camera 0's.
    usable : ndarray of bool, shape (F,)
        Frames seen by both cameras with an unambiguous, inlier assignment.
    reasons : dict
        frame -> reason for frames seen by both but not usable.
    """
    both = np.isfinite(xy0).all(axis=(1, 2)) & np.isfinite(xyk).all(axis=(1, 2))
    frames = np.flatnonzero(both)
    if len(frames) < MIN_WAND_FRAMES:
        raise MdhGeometryError(
            f"{cam_label}: only {len(frames)} frames in which both cameras see both balls, "
            f"at least {MIN_WAND_FRAMES} are needed")
    a0, b0 = xy0[frames, 0], xy0[frames, 1]
    ak, bk = xyk[frames, 0], xyk[frames, 1]
    p0 = np.concatenate([a0, b0, a0, b0])
    pk = np.concatenate([ak, bk, bk, ak])
    E, _ = cv2.findEssentialMat(p0, pk, np.eye(3), method=cv2.RANSAC, prob=0.9999,
                                threshold=ESSENTIAL_RANSAC_PX / f_px)
    if E is None or E.shape != (3, 3):
        raise MdhGeometryError(f"{cam_label}: no essential matrix found (degenerate wand motion?)")
    thr = 3.0 * ESSENTIAL_RANSAC_PX
    err_keep = np.maximum(_sampson_px(E, a0, ak, f_px), _sampson_px(E, b0, bk, f_px))
    err_swap = np.maximum(_sampson_px(E, a0, bk, f_px), _sampson_px(E, b0, ak, f_px))
    swap_f = err_swap < err_keep
    best = np.minimum(err_keep, err_swap)
    other = np.maximum(err_keep, err_swap)
    ok = (best < thr) & (best < AMBIGUITY_RATIO * other)
    reasons = {}
    for i, f in enumerate(frames):
        if not best[i] < thr:
            reasons[int(f)] = f"{cam_label}: epipolar error {best[i]:.2f} px"
        elif not ok[i]:
            reasons[int(f)] = f"{cam_label}: ambiguous ball match (wand along an epipolar line)"
    sel = frames[ok]
    if len(sel) < MIN_WAND_FRAMES:
        raise MdhGeometryError(
            f"{cam_label}: only {len(sel)} frames with an unambiguous ball match, at least "
            f"{MIN_WAND_FRAMES} are needed")
    swap = np.zeros(len(xy0), bool)
    swap[frames] = swap_f
    xk_sel = np.where(swap[sel, None, None], xyk[sel][:, ::-1], xyk[sel])
    q0 = xy0[sel].reshape(-1, 2)
    qk = xk_sel.reshape(-1, 2)
    _, R, t, _ = cv2.recoverPose(E, q0, qk, np.eye(3))
    usable = np.zeros(len(xy0), bool)
    usable[sel] = True
    return transform_from(R, t.ravel()), swap, usable, reasons


# --- bundle adjustment ---------------------------------------------------------------------
def _intrinsic_vector(cam):
    return np.array([cam.K[0, 0], cam.K[1, 1], cam.K[0, 2], cam.K[1, 2], cam.dist[0], cam.dist[1]])


def _camera_with(cam, vec):
    K = np.array([[vec[0], 0.0, vec[2]], [0.0, vec[1], vec[3]], [0.0, 0.0, 1.0]])
    dist = np.array(cam.dist, float)
    dist[:2] = vec[4:6]
    return Camera(id=cam.id, image_size=cam.image_size, K=K, dist=dist)


@dataclass
class _Problem:
    cams: list
    obs_cam: np.ndarray      # (M,) camera index of each observation
    obs_point: np.ndarray    # (M,) point index (2 * frame_slot + ball)
    obs_uv: np.ndarray       # (M, 2) px
    n_points: int
    length_mm: float
    refine: bool


def _n_pose(n_c):
    """Pose parameters: rotation vector and translation of every camera but the first."""
    return 6 * (n_c - 1)


def _pose_slices(n_c):
    return [None] + [slice(6 * (k - 1), 6 * k) for k in range(1, n_c)]


def _unpack(x, prob):
    n_c = len(prob.cams)
    sl = _pose_slices(n_c)
    T = [np.eye(4)]
    for k in range(1, n_c):
        p = x[sl[k]]
        T.append(transform_from_rotvec_xyz(p[:3], p[3:]))
    off = _n_pose(n_c)
    intr = []
    if prob.refine:
        for k in range(n_c):
            intr.append(x[off + 6 * k: off + 6 * k + 6])
        off += 6 * n_c
    else:
        intr = [_intrinsic_vector(c) for c in prob.cams]
    pts = x[off:].reshape(-1, 3)
    return T, intr, pts


def _residuals(x, prob):
    T_k_from_ref, intr, pts = _unpack(x, prob)
    res = np.empty_like(prob.obs_uv)
    for k, cam in enumerate(prob.cams):
        sel = prob.obs_cam == k
        vec = intr[k]
        K = np.array([[vec[0], 0.0, vec[2]], [0.0, vec[1], vec[3]], [0.0, 0.0, 1.0]])
        dist = np.array(cam.dist, float)
        dist[:2] = vec[4:6]
        p_cam = apply_transform(T_k_from_ref[k], pts[prob.obs_point[sel]])
        uv = project_points(p_cam, K, dist)
        res[sel] = np.nan_to_num(uv - prob.obs_uv[sel], nan=1e3)
    lengths = np.linalg.norm(pts[0::2] - pts[1::2], axis=1)
    return np.concatenate([res.ravel(), LENGTH_WEIGHT_PX_PER_MM * (lengths - prob.length_mm)])


def _sparsity(prob):
    n_c = len(prob.cams)
    n_pose = _n_pose(n_c)
    sl = _pose_slices(n_c)
    n_intr = 6 * n_c if prob.refine else 0
    n_x = n_pose + n_intr + 3 * prob.n_points
    m = len(prob.obs_uv)
    n_f = prob.n_points // 2
    S = lil_matrix((2 * m + n_f, n_x), dtype=int)
    rows = np.arange(m)
    for j in range(2):
        r = 2 * rows + j
        for c in range(3):
            S[r, n_pose + n_intr + 3 * prob.obs_point + c] = 1
        for k in range(n_c):
            rk = r[prob.obs_cam == k]
            if k > 0:
                for c in range(sl[k].start, sl[k].stop):
                    S[rk, c] = 1
            if prob.refine:
                for c in range(6):
                    S[rk, n_pose + 6 * k + c] = 1
    frames = np.arange(n_f)
    for c in range(6):  # length residual of frame f: its two balls' 6 coordinates
        S[2 * m + frames, n_pose + n_intr + 6 * frames + c] = 1
    return S


def _bundle(prob, T_k_from_ref, pts_ref_mm, loss):
    """Adjust; returns T_k_from_ref, intrinsics vectors, points (2F, 3), rescaled so that the
    mean wand length is exactly the nominal one."""
    x0 = [np.concatenate(rotvec_xyz_from_transform(T)) for T in T_k_from_ref[1:]]
    if prob.refine:
        x0 += [_intrinsic_vector(c) for c in prob.cams]
    x0 = np.concatenate(x0 + [pts_ref_mm.ravel()])
    sol = least_squares(_residuals, x0, args=(prob,), jac_sparsity=_sparsity(prob), method="trf",
                        x_scale="jac", loss=loss, f_scale=1.0, ftol=BA_FTOL, xtol=BA_XTOL,
                        max_nfev=BA_MAX_NFEV)
    T, intr, pts = _unpack(sol.x, prob)
    scale = prob.length_mm / np.mean(np.linalg.norm(pts[0::2] - pts[1::2], axis=1))
    T = [transform_from(Tk[:3, :3], Tk[:3, 3] * scale) for Tk in T]
    return T, intr, pts * scale


# --- the calibration -----------------------------------------------------------------------
@dataclass
class WandCalibration:
    """Result of :func:`calibrate_wand`.

    Attributes
    ----------
    cameras : list of Camera
        Intrinsics (refined if asked); ``T_car_from_cam`` set when aligned to the car.
    T_ref_from_cam : ndarray, shape (C, 4, 4)
        Camera poses in the first camera's frame, mm.
    length_mm : float
        Nominal wand length.
    lengths_mm : ndarray, shape (F_used,)
        Reconstructed wand length in each used frame.
    frames : ndarray of int, shape (F_used,)
        The used frame numbers.
    rms_px : ndarray, shape (C,)
        RMS reprojection error per camera over the used frames, px.
    rejected : dict
        frame -> reason, for every frame not used.
    pairs : list of dict
        Per camera k >= 1: baseline to camera 1 (mm), angle between optical axes (deg).
    car_alignment : dict or None
        Residuals of the car-target fit (mm) when aligned.
    warnings : list of str
    """

    cameras: list
    T_ref_from_cam: np.ndarray
    length_mm: float
    lengths_mm: np.ndarray
    frames: np.ndarray
    rms_px: np.ndarray
    rejected: dict
    pairs: list
    car_alignment: dict | None = None
    warnings: list = field(default_factory=list)

    @property
    def length_mean_mm(self):
        return float(np.mean(self.lengths_mm))

    @property
    def length_std_mm(self):
        return float(np.std(self.lengths_mm, ddof=1))


def _robust_sigma(x):
    x = np.asarray(x, float)
    return 1.4826 * float(np.median(np.abs(x - np.median(x))))


def calibrate_wand(uv_px, cameras, length_mm, refine_intrinsics=False, det_reasons=None):
    """Relative poses of C >= 2 cameras from wand footage.

    Parameters
    ----------
    uv_px : ndarray, shape (C, F, 2, 2)
        Ball centres per camera and frame (ball order arbitrary per camera), px; NaN where a
        camera did not see both balls. Frame f of every camera is the same instant.
    cameras : list of Camera
        Initial intrinsics (from panel calibrations), in the order of ``uv_px``.
    length_mm : float
        Calibrated ball centre distance, mm.
    refine_intrinsics : bool
        Also adjust fx, fy, cx, cy, k1, k2 of every camera.
    det_reasons : dict, optional
        frame -> reason from detection, merged into the rejected frames.

    Returns
    -------
    WandCalibration

    Raises
    ------
    MdhGeometryError
        Too few usable frames, no essential matrix.
    """
    uv_px = np.asarray(uv_px, float)
    n_c, n_f = uv_px.shape[:2]
    if n_c < 2:
        raise MdhInputError("wand calibration needs at least two cameras")
    if len(cameras) != n_c:
        raise MdhInputError(f"wand calibration: {len(cameras)} cameras for {n_c} videos")
    if not length_mm > 0:
        raise MdhInputError(f"--length must be > 0 mm, got {length_mm}")
    rejected = dict(det_reasons or {})
    xy = np.stack([undistort_points(uv_px[k], c.K, c.dist) for k, c in enumerate(cameras)])
    ordered = uv_px.copy()
    T_k_from_ref = [np.eye(4)]
    seen = np.isfinite(uv_px).all(axis=(2, 3))  # (C, F)
    usable_any = np.zeros(n_f, bool)
    for k in range(1, n_c):
        f_px = float(np.mean([cameras[0].K[0, 0], cameras[k].K[0, 0]]))
        label = f"{cameras[0].id}/{cameras[k].id}"
        T, swap, usable, reasons = match_pair(xy[0], xy[k], f_px, label)
        for f, r in reasons.items():
            rejected.setdefault(f, r)
        ordered[k, swap] = ordered[k, swap][:, ::-1]
        ordered[k, ~usable] = np.nan
        # scale: wand length triangulated by this pair with a unit baseline
        pts = _triangulate(ordered[[0, k]][:, usable], [cameras[0], cameras[k]], [np.eye(4), T])
        lengths = np.linalg.norm(pts[:, 0] - pts[:, 1], axis=1)
        T = T.copy()
        T[:3, 3] *= length_mm / np.median(lengths)
        T_k_from_ref.append(T)
        usable_any |= usable
    ordered[0, ~usable_any] = np.nan
    ordered[:, ~seen[0]] = np.nan
    frames = np.flatnonzero(usable_any & seen[0])
    in_use = set(frames.tolist())
    for f in range(n_f):
        if f not in in_use:
            rejected.setdefault(f, "not seen by the first camera and another one")
    cams = list(cameras)
    loss = "huber"  # first round: robust to gross mismatches; quadratic below 1 px
    for round_ in range(MAX_BUNDLE_ROUNDS):
        if len(frames) < MIN_WAND_FRAMES:
            raise MdhGeometryError(
                f"wand: only {len(frames)} usable frames, at least {MIN_WAND_FRAMES} are needed")
        obs = ordered[:, frames]                       # (C, Fu, 2, 2)
        pts0 = _triangulate(obs, cams, T_k_from_ref)   # (Fu, 2, 3)
        prob = _build_problem(obs, cams, length_mm, refine_intrinsics, T_k_from_ref)
        T_k_from_ref, intr, pts = _bundle(prob, T_k_from_ref, pts0.reshape(-1, 3), loss)
        cams = [_camera_with(c, v) for c, v in zip(cams, intr)]
        pts = pts.reshape(-1, 2, 3)
        loss = "linear"
        err, lengths = _frame_errors(obs, cams, T_k_from_ref, pts)
        bad = _outliers(err, lengths, length_mm)
        if not bad.any() or round_ == MAX_BUNDLE_ROUNDS - 1:
            break
        for f, reason in zip(frames[bad], _outlier_reasons(err[bad], lengths[bad], length_mm)):
            rejected[int(f)] = reason
        frames = frames[~bad]
    rms = _camera_rms(obs, cams, T_k_from_ref, pts)
    T_ref_from_cam = invert_transform(np.array(T_k_from_ref))
    pairs, warnings = [], []
    for k in range(1, n_c):
        baseline, angle = stereo_geometry(T_k_from_ref[k])
        pairs.append({"camera": cams[k].id, "baseline_mm": baseline, "axis_angle_deg": angle})
        if angle < MIN_STEREO_ANGLE_DEG:
            warnings.append(f"wand: the optical axes of {cams[0].id} and {cams[k].id} are only "
                            f"{angle:.1f} deg apart (< {MIN_STEREO_ANGLE_DEG:g} deg): depth is poorly determined")
    in_use = set(frames.tolist())
    rejected = {int(f): r for f, r in sorted(rejected.items()) if f not in in_use}
    return WandCalibration(cameras=cams, T_ref_from_cam=T_ref_from_cam, length_mm=float(length_mm),
                           lengths_mm=lengths, frames=frames, rms_px=rms, rejected=rejected,
                           pairs=pairs, warnings=warnings)


def _triangulate(obs, cams, T_k_from_ref):
    """obs (C, F, 2, 2) px -> points (F, 2, 3) in ref (NaN where < 2 views)."""
    n_c, n_f = obs.shape[:2]
    uv = obs.reshape(n_c, n_f * 2, 2)
    pts = triangulate_points(uv, [c.K for c in cams], [c.dist for c in cams], np.array(T_k_from_ref))
    return pts.reshape(n_f, 2, 3)


def _build_problem(obs, cams, length_mm, refine, T_k_from_ref):
    n_c, n_f = obs.shape[:2]
    cam_idx, pt_idx, uv = [], [], []
    for k in range(n_c):
        for b in range(2):
            ok = np.isfinite(obs[k, :, b]).all(axis=1)
            f = np.flatnonzero(ok)
            cam_idx.append(np.full(len(f), k))
            pt_idx.append(2 * f + b)
            uv.append(obs[k, f, b])
    return _Problem(cams=list(cams), obs_cam=np.concatenate(cam_idx), obs_point=np.concatenate(pt_idx),
                    obs_uv=np.concatenate(uv), n_points=2 * n_f, length_mm=float(length_mm),
                    refine=bool(refine))


def _frame_errors(obs, cams, T_k_from_ref, pts):
    """Max reprojection error per frame (px) and wand length per frame (mm)."""
    err = np.zeros(obs.shape[1])
    for k, cam in enumerate(cams):
        uv = project_points(apply_transform(T_k_from_ref[k], pts.reshape(-1, 3)), cam.K, cam.dist)
        e = np.linalg.norm(uv.reshape(-1, 2, 2) - obs[k], axis=2).max(axis=1)
        err = np.fmax(err, e)
    return err, np.linalg.norm(pts[:, 0] - pts[:, 1], axis=1)


def _camera_rms(obs, cams, T_k_from_ref, pts):
    rms = []
    for k, cam in enumerate(cams):
        uv = project_points(apply_transform(T_k_from_ref[k], pts.reshape(-1, 3)), cam.K, cam.dist)
        d = np.linalg.norm(uv.reshape(-1, 2, 2) - obs[k], axis=2)
        rms.append(float(np.sqrt(np.nanmean(d ** 2))))
    return np.array(rms)


def _outliers(err, lengths, length_mm):
    err_limit = max(OUTLIER_FLOOR_PX, OUTLIER_SIGMAS * _robust_sigma(err) + np.median(err))
    dl = lengths - length_mm
    len_limit = max(OUTLIER_SIGMAS * _robust_sigma(dl), OUTLIER_LENGTH_FLOOR * length_mm)
    return (err > err_limit) | (np.abs(dl - np.median(dl)) > len_limit)


def _outlier_reasons(err, lengths, length_mm):
    return [f"outlier: reprojection error {e:.2f} px, wand length {l:.2f} mm (nominal {length_mm:g})"
            for e, l in zip(err, lengths)]


# --- car frame -----------------------------------------------------------------------------
def align_to_car(cal, car_points, tracks):
    """Give every camera ``T_car_from_cam`` from car reference targets seen by the cameras.

    The cameras stood still during the wand recording; each target's image position is the
    median over the frames of its rows in ``tracks``. Targets seen by at least two cameras
    are triangulated in the reference frame and fitted (Kabsch) to their car coordinates.

    Parameters
    ----------
    cal : WandCalibration
        Modified in place: ``cameras`` get ``T_car_from_cam``, ``car_alignment`` is set.
    car_points : mdh_core.io.tables.PointSet
        Car targets in the car frame, mm.
    tracks : mdh_core.io.tables.Tracks
        Their 2-D positions (camera ids as in ``cal.cameras``).

    Raises
    ------
    MdhGeometryError
        Fewer than three targets seen by two cameras, or collinear targets.
    """
    cam_ids = [c.id for c in cal.cameras]
    known = car_points.index()
    ids = [t for t in car_points.ids if np.any(tracks.target == t)]
    uv = np.full((len(cam_ids), len(ids), 2), np.nan)
    for j, t in enumerate(ids):
        for k, cid in enumerate(cam_ids):
            sel = (tracks.target == t) & (tracks.camera == cid)
            if sel.any():
                uv[k, j] = np.median(tracks.uv_px[sel], axis=0)
    unknown = sorted(set(tracks.target.tolist()) - set(known))
    if unknown:
        raise MdhInputError(f"{tracks.source}: target {unknown[0]!r} is not in {car_points.source}")
    T_k_from_ref = invert_transform(cal.T_ref_from_cam)
    pts_ref = triangulate_points(uv, [c.K for c in cal.cameras], [c.dist for c in cal.cameras], T_k_from_ref)
    ok = np.isfinite(pts_ref).all(axis=1)
    if ok.sum() < 3:
        raise MdhGeometryError(
            f"{tracks.source}: only {int(ok.sum())} car targets are seen by two cameras, 3 are needed")
    used = [t for t, o in zip(ids, ok) if o]
    T_car_from_ref, residuals, _ = rigid_fit(car_points.subset(used), pts_ref[ok])
    _, _, scale = rigid_fit(car_points.subset(used), pts_ref[ok], with_scale=True)
    cal.cameras = [Camera(id=c.id, image_size=c.image_size, K=c.K, dist=c.dist,
                          T_car_from_cam=T_car_from_ref @ T)
                   for c, T in zip(cal.cameras, cal.T_ref_from_cam)]
    cal.car_alignment = {"targets": used, "residuals_mm": residuals.tolist(),
                         "rms_mm": float(np.sqrt(np.mean(residuals ** 2))),
                         "scale_error_percent": 100.0 * (scale - 1.0),
                         "T_car_from_ref": T_car_from_ref.tolist()}
