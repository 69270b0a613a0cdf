"""Panel (chessboard, circle grid, ChArUco) camera calibration and two-camera stereo.

Frames and units
----------------
* ``board``: the panel's own frame, origin at the first corner / circle, x along the
  columns, y along the rows, z = 0 on the panel; mm.
* ``cam_<id>``: OpenCV camera frame (x right, y down, z along the optical axis), mm.
* Pixels ``(u, v)``: OpenCV convention, the centre of the top-left pixel is ``(0, 0)``.

Libraries used and why
----------------------
* Detection: OpenCV ``findChessboardCorners`` + ``cornerSubPix`` (chessboard),
  ``findCirclesGrid`` (symmetric circle grid; its blob centres are already sub-pixel),
  ``aruco.CharucoDetector`` (ChArUco, sub-pixel chessboard corners between the markers).
* Single-camera calibration: ``cv2.calibrateCameraExtended`` (Zhang's planar init + LM),
  standard (5) or rational (8) distortion model.
* Stereo: a joint bundle adjustment with ``scipy.optimize.least_squares`` over the board
  poses and ``T_cam2_from_cam1`` with the intrinsics fixed (as ``cv2.stereoCalibrate`` with
  ``CALIB_FIX_INTRINSIC``). Hand-written (a few lines of residuals) so that it runs through
  mdh's own projection model and reuses the sparse machinery of the wand calibration;
  ``cv2.stereoCalibrate`` is its independent reference in the tests.
* Blur of circle grids and ChArUco boards: ``edge_width_px`` (hand-written: OpenCV's
  ``estimateChessboardSharpness`` needs a complete chessboard).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import lil_matrix
from scipy.spatial.transform import Rotation

from mdh_core.geometry.camera import Camera, project_points
from mdh_core.errors import MdhGeometryError, MdhInputError
from mdh_core.tolerances import MIN_STEREO_ANGLE_DEG
from mdh_core.geometry.transforms import (
    apply_transform,
    invert_transform,
    rotation_angle_deg,
    rotvec_xyz_from_transform,
    transform_from_rotvec_xyz,
)

# --- named tolerances and tuning constants, with their units ---------------------------------
#: Views whose pattern edges are wider than this (10 %..90 % rise, px) are rejected as blurred.
#: OpenCV's documentation calls < ~3 px sharp; real hand-held views reach 3.5 px.
BLUR_MAX_EDGE_WIDTH_PX = 5.0
#: Views with a detected point closer than this to the image border are rejected as partial
#: (the sub-pixel window would be cut by the border), px.
BORDER_MARGIN_PX = 3.0
#: cornerSubPix half window by default = this fraction of the view's smallest corner spacing
#: (px), within [SUBPIX_MIN_HALF_WINDOW_PX, SUBPIX_MAX_HALF_WINDOW_PX]: a window reaching the
#: next parallel grid line biases the corner (OpenCV's samples use a fixed 11 px half window,
#: which doubles the RMS error on its own 640x480 stereo images; see docs/calibration.md).
SUBPIX_WINDOW_FRACTION = 0.35
SUBPIX_MIN_HALF_WINDOW_PX = 2
SUBPIX_MAX_HALF_WINDOW_PX = 15
#: cornerSubPix stopping criteria (iterations, px): OpenCV's samples.
SUBPIX_MAX_ITER = 30
SUBPIX_EPS_PX = 0.01
#: At least this many accepted views are needed for a calibration.
MIN_VIEWS = 3
#: A ChArUco view needs at least this many corners (homography initialisation and a
#: meaningful pose).
MIN_CHARUCO_CORNERS = 6
#: A view whose RMS error exceeds this factor times the median of the views is flagged as
#: suspect in the report (it is rejected only with ``max_view_rms_px``).
SUSPECT_VIEW_FACTOR = 3.0
#: Warn when fewer than this fraction of the coverage cells hold a detected point.
COVERAGE_WARN_CELLS = 0.6
#: Warn when the farthest point from the image centre reaches less than this fraction of the
#: half diagonal: the distortion at the image corners is then extrapolated.
COVERAGE_WARN_RADIUS = 0.8
#: Stereo bundle adjustment: stopping tolerance on the cost (relative) and the step (scaled).
BA_FTOL = 1e-10
BA_XTOL = 1e-10
#: Stereo bundle adjustment: at most this many residual evaluations.
BA_MAX_NFEV = 200
#: Relative poses within this angle (deg) count as agreeing when resolving grid flips.
FLIP_VOTE_DEG = 3.0
#: Coverage grid: the image is cut into this many cells across (rows: same cell shape).
COVERAGE_GRID_COLS = 8

PATTERNS = ("chessboard", "circles", "charuco")
MODELS = ("standard", "rational")
_MODEL_FLAGS = {"standard": 0, "rational": cv2.CALIB_RATIONAL_MODEL}


# --- pattern -------------------------------------------------------------------------------
@dataclass(frozen=True)
class Pattern:
    """A calibration panel.

    Attributes
    ----------
    kind : str
        ``"chessboard"`` (``cols x rows`` inner corners), ``"circles"`` (symmetric grid of
        ``cols x rows`` circles) or ``"charuco"`` (``cols x rows`` squares, markers in the
        white squares, OpenCV's layout).
    cols, rows : int
    square_mm : float
        Corner-to-corner (chessboard, ChArUco) or centre-to-centre (circles) spacing, mm.
    marker_mm : float or None
        ChArUco marker side, mm (default 0.75 * square_mm).
    dictionary : str
        ChArUco ArUco dictionary name, e.g. ``"DICT_4X4_50"``.
    """

    kind: str
    cols: int
    rows: int
    square_mm: float
    marker_mm: float | None = None
    dictionary: str = "DICT_4X4_50"

    def __post_init__(self):
        if self.kind not in PATTERNS:
            raise MdhInputError(f"unknown pattern {self.kind!r}, expected one of {', '.join(PATTERNS)}")
        least = 3 if self.kind == "charuco" else 2
        if self.cols < least or self.rows < least:
            raise MdhInputError(f"pattern size {self.cols}x{self.rows}: both must be at least {least}")
        if not self.square_mm > 0:
            raise MdhInputError(f"pattern square size must be > 0 mm, got {self.square_mm}")
        if self.kind == "charuco":
            if not hasattr(cv2.aruco, self.dictionary):
                raise MdhInputError(f"unknown ArUco dictionary {self.dictionary!r} (e.g. DICT_4X4_50)")
            if not 0 < self.marker_size_mm < self.square_mm:
                raise MdhInputError(
                    f"ChArUco marker size {self.marker_size_mm} mm must be between 0 and the "
                    f"square size {self.square_mm} mm")

    @property
    def marker_size_mm(self):
        """ChArUco marker side, mm."""
        return self.marker_mm if self.marker_mm is not None else 0.75 * self.square_mm

    @property
    def label(self):
        """E.g. ``"9x6 chessboard"``."""
        return f"{self.cols}x{self.rows} {self.kind}"

    def grid_size(self):
        """(cols, rows) of the detected point grid (ChArUco: inner corners)."""
        if self.kind == "charuco":
            return self.cols - 1, self.rows - 1
        return self.cols, self.rows

    def object_points_mm(self):
        """Board-frame positions of all detectable points, shape (N, 3), mm, z = 0.

        Index ``i`` is point id ``i`` (row-major: ``i = row * cols + col``, as OpenCV orders
        chessboard corners, circle centres and ChArUco corner ids). ChArUco: OpenCV's board
        frame, whose origin is the board's outer corner (the first inner corner is at
        ``(square, square)``).
        """
        if self.kind == "charuco":
            return self.charuco_board().getChessboardCorners().astype(np.float64)
        gc, gr = self.grid_size()
        pts = np.zeros((gc * gr, 3))
        pts[:, :2] = np.mgrid[0:gc, 0:gr].T.reshape(-1, 2) * self.square_mm
        return pts

    def charuco_board(self):
        """The OpenCV ``CharucoBoard`` (ChArUco only)."""
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard((self.cols, self.rows), self.square_mm, self.marker_size_mm,
                                      dictionary)


def parse_size(text):
    """``"9x6"`` -> ``(9, 6)``; raises MdhInputError naming the text."""
    parts = str(text).lower().replace("*", "x").split("x")
    try:
        cols, rows = (int(p) for p in parts)
    except ValueError:
        raise MdhInputError(f"--size {text!r}: expected COLSxROWS, e.g. 9x6") from None
    return cols, rows


# --- detection -----------------------------------------------------------------------------
@dataclass
class ViewDetection:
    """The pattern points found in one image.

    Attributes
    ----------
    name : str
        Image file (or ``video#frame``).
    image_size : tuple of int
        ``(width, height)``, px.
    uv_px : ndarray, shape (N, 2), or None
        Detected points (None when nothing usable was found).
    ids : ndarray, shape (N,), int, or None
        Index of each point in ``Pattern.object_points_mm()``.
    edge_width_px : float
        Blur measure (10..90 % edge rise width), NaN when not measured.
    reason : str or None
        Why the view was rejected; None for an accepted view.
    """

    name: str
    image_size: tuple
    uv_px: np.ndarray | None = None
    ids: np.ndarray | None = None
    edge_width_px: float = float("nan")
    reason: str | None = None

    @property
    def accepted(self):
        return self.reason is None


def to_uint8(image):
    """Grey 8-bit copy of an image (2-D uint8/uint16/float or (H, W, 3) RGB).

    Integer images wider than 8 bit are scaled by their maximum so that 12-bit data in
    uint16 keep their contrast.
    """
    img = np.asarray(image)
    if img.ndim == 3:
        img = cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_RGB2GRAY)
    if img.dtype == np.uint8:
        return img
    img = img.astype(np.float64)
    top = img.max()
    if top <= 0:
        return np.zeros(img.shape, np.uint8)
    return np.clip(img * (255.0 / top) + 0.5, 0, 255).astype(np.uint8)


def edge_width_px(gray, uv_px):
    """Blur of the pattern region as an edge width, px (about the 10 %..90 % rise).

    For a step edge of contrast C blurred by a Gaussian of sigma s the steepest gradient is
    C / (s sqrt(2 pi)), so ``C / max_gradient = s sqrt(2 pi) = 2.51 s``, within 2 % of the
    10..90 % rise width 2.56 s. C is the 2..98 percentile range of the region's grey values,
    the gradient the 99.5th percentile of the Sobel magnitude (px^-1). Sampling flattens the
    slope of very sharp edges: the measure reads 6 % wide at s = 2 px and 25 % at s = 1 px.

    Parameters
    ----------
    gray : ndarray, shape (H, W)
    uv_px : ndarray, shape (N, 2)
        The detected points; the region is their bounding box, padded by 10 %.

    Returns
    -------
    float
    """
    h, w = gray.shape
    lo = uv_px.min(axis=0)
    hi = uv_px.max(axis=0)
    pad = 0.1 * (hi - lo) + 2.0
    u0, v0 = np.maximum(np.floor(lo - pad).astype(int), 0)
    u1, v1 = np.minimum(np.ceil(hi + pad).astype(int) + 1, (w, h))
    crop = gray[v0:v1, u0:u1].astype(np.float32)
    # Sobel 3x3 sums 8 times the central difference slope: divide to get grey levels per px
    gx = cv2.Sobel(crop, cv2.CV_32F, 1, 0, ksize=3) / 8.0
    gy = cv2.Sobel(crop, cv2.CV_32F, 0, 1, ksize=3) / 8.0
    grad = np.percentile(np.hypot(gx, gy)[1:-1, 1:-1], 99.5)
    contrast = np.percentile(crop, 98) - np.percentile(crop, 2)
    if grad <= 0:
        return float("inf")
    return float(contrast / grad)


def _near_border(uv_px, image_size, margin_px):
    w, h = image_size
    return bool(np.any((uv_px < margin_px) | (uv_px > np.array([w - 1, h - 1]) - margin_px)))


def adaptive_half_window_px(corners_px, size):
    """Default cornerSubPix half window for one chessboard view, px (int).

    Parameters
    ----------
    corners_px : ndarray, shape (cols * rows, 2)
        Coarse corners, row-major.
    size : (cols, rows)
    """
    grid = np.asarray(corners_px, float).reshape(size[1], size[0], 2)
    spacing = min(np.linalg.norm(np.diff(grid, axis=0), axis=2).min(),
                  np.linalg.norm(np.diff(grid, axis=1), axis=2).min())
    half = int(SUBPIX_WINDOW_FRACTION * spacing)
    return int(np.clip(half, SUBPIX_MIN_HALF_WINDOW_PX, SUBPIX_MAX_HALF_WINDOW_PX))


def _subpix(gray, corners, size, half_window_px):
    if half_window_px is None:
        half_window_px = adaptive_half_window_px(corners.reshape(-1, 2), size)
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, SUBPIX_MAX_ITER, SUBPIX_EPS_PX)
    win = (int(half_window_px), int(half_window_px))
    return cv2.cornerSubPix(gray, np.ascontiguousarray(corners, np.float32), win, (-1, -1), crit)


def _find_grid(gray, pattern, size=None, half_window_px=None):
    """Full-grid detection (chessboard / circles); returns (N, 2) px or None."""
    size = size or (pattern.cols, pattern.rows)
    if pattern.kind == "chessboard":
        flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
        ok, corners = cv2.findChessboardCorners(gray, size, flags=flags)
        if not ok:
            return None
        return _subpix(gray, corners, size, half_window_px).reshape(-1, 2).astype(np.float64)
    ok, centres = cv2.findCirclesGrid(gray, size, flags=cv2.CALIB_CB_SYMMETRIC_GRID)
    if not ok:
        # dark circles on white are found directly; bright circles on a dark panel inverted
        ok, centres = cv2.findCirclesGrid(255 - gray, size, flags=cv2.CALIB_CB_SYMMETRIC_GRID)
    return centres.reshape(-1, 2).astype(np.float64) if ok else None


def _find_charuco(gray, pattern):
    detector = cv2.aruco.CharucoDetector(pattern.charuco_board())
    corners, ids, _, marker_ids = detector.detectBoard(gray)
    n_markers = 0 if marker_ids is None else len(marker_ids)
    if ids is None or len(ids) == 0:
        return None, None, n_markers
    return corners.reshape(-1, 2).astype(np.float64), ids.ravel().astype(int), n_markers


def detect_view(image, pattern, name, max_blur_px=BLUR_MAX_EDGE_WIDTH_PX, subpix_half_window_px=None):
    """Find the pattern in one image and decide whether the view is usable.

    Parameters
    ----------
    image : ndarray, shape (H, W) or (H, W, 3)
        Any bit depth (converted with :func:`to_uint8`).
    pattern : Pattern
    name : str
        For the report.
    max_blur_px : float
        Views with a wider edge width are rejected as blurred (px).
    subpix_half_window_px : int, optional
        Chessboard ``cornerSubPix`` half window (px); default adaptive
        (:func:`adaptive_half_window_px`). OpenCV's samples use 11.

    Returns
    -------
    ViewDetection
        ``reason`` says why a view is rejected: pattern not found, partial (points at the
        image border, too few ChArUco corners) or blurred.
    """
    gray = to_uint8(image)
    size = (gray.shape[1], gray.shape[0])
    view = ViewDetection(name=name, image_size=size)
    n_total = len(pattern.object_points_mm())
    if pattern.kind == "charuco":
        uv, ids, n_markers = _find_charuco(gray, pattern)
        if uv is None:
            view.reason = (f"pattern not found ({n_markers} markers, no corners)" if n_markers
                           else "pattern not found")
            return view
        view.uv_px, view.ids = uv, ids
        if len(ids) < MIN_CHARUCO_CORNERS:
            view.reason = f"partial: only {len(ids)} of {n_total} corners (at least {MIN_CHARUCO_CORNERS})"
            return view
        view.edge_width_px = edge_width_px(gray, uv)
    else:
        uv = _find_grid(gray, pattern, half_window_px=subpix_half_window_px)
        if uv is None:
            view.reason = "pattern not found"
            return view
        view.uv_px, view.ids = uv, np.arange(len(uv))
        if pattern.kind == "chessboard":
            sharp, _ = cv2.estimateChessboardSharpness(gray, (pattern.cols, pattern.rows),
                                                       uv.astype(np.float32).reshape(-1, 1, 2))
            view.edge_width_px = float(sharp[0])
        else:
            view.edge_width_px = edge_width_px(gray, uv)
    if _near_border(view.uv_px, size, BORDER_MARGIN_PX):
        view.reason = f"partial: points within {BORDER_MARGIN_PX:g} px of the image border"
    elif not view.edge_width_px <= max_blur_px:
        view.reason = f"blurred: edge width {view.edge_width_px:.2f} px > {max_blur_px:g} px"
    return view


def size_hint(images, pattern, n_try=3):
    """A hint when the pattern was found in no image: is it there with another size?

    Tries the common mistakes (squares counted instead of inner corners, cols and rows
    swapped are the same board for OpenCV) on the first ``n_try`` images.

    Returns
    -------
    str
        ``""`` or e.g. ``"; a 8x5 chessboard is in left01.jpg: --size counts inner corners"``.
    """
    if pattern.kind == "charuco":
        return ""
    candidates = [(pattern.cols - 1, pattern.rows - 1), (pattern.cols + 1, pattern.rows + 1),
                  (pattern.cols - 1, pattern.rows), (pattern.cols, pattern.rows - 1)]
    for name, image in images[:n_try]:
        gray = to_uint8(image)
        for cols, rows in candidates:
            if min(cols, rows) < 2:
                continue
            if _find_grid(gray, pattern, (cols, rows)) is not None:
                what = "inner corners" if pattern.kind == "chessboard" else "circles"
                return f"; a {cols}x{rows} {pattern.kind} is in {name}: --size counts {what}"
    return ""


# --- single-camera calibration ----------------------------------------------------------------
@dataclass
class PanelCalibration:
    """Result of :func:`calibrate_views`.

    Attributes
    ----------
    camera : Camera
    model : str
        ``"standard"`` or ``"rational"``.
    rms_px : float
        Overall RMS reprojection error over all points of the used views, px.
    views : list of ViewDetection
        Every input view; rejected ones carry a ``reason``.
    used : list of str
        Names of the views used, in order.
    view_rms_px : ndarray, shape (n_used,)
        RMS reprojection error per used view, px.
    T_cam_from_board : ndarray, shape (n_used, 4, 4)
        Board pose per used view, mm.
    intrinsics_std : dict
        One-sigma uncertainty of fx, fy, cx, cy (px) and the distortion terms.
    coverage : dict
        See :func:`coverage_stats`.
    warnings : list of str
    """

    camera: Camera
    model: str
    rms_px: float
    views: list
    used: list
    view_rms_px: np.ndarray
    T_cam_from_board: np.ndarray
    intrinsics_std: dict
    coverage: dict
    warnings: list = field(default_factory=list)


def check_image_sizes(views):
    """All views must have the same image size; raises naming two files that differ."""
    first = views[0]
    for v in views[1:]:
        if tuple(v.image_size) != tuple(first.image_size):
            raise MdhInputError(
                f"image sizes differ: {v.name} is {v.image_size[0]}x{v.image_size[1]} px, "
                f"{first.name} is {first.image_size[0]}x{first.image_size[1]} px")


def _object_and_image_points(views, pattern):
    obj_all = pattern.object_points_mm()
    obj = [obj_all[v.ids].astype(np.float32) for v in views]
    img = [v.uv_px.astype(np.float32).reshape(-1, 1, 2) for v in views]
    return obj, img


def _dist_names(n):
    return ["k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6", "s1", "s2", "s3", "s4", "taux", "tauy"][:n]


def view_errors_px(camera, T_cam_from_board, views, pattern):
    """Reprojection error per view through mdh's camera model.

    Returns
    -------
    errors : list of ndarray, shape (N_i,)
        Distance detected - projected, px, per point of each view.
    """
    obj_all = pattern.object_points_mm()
    out = []
    for T, v in zip(T_cam_from_board, views):
        uv = project_points(apply_transform(T, obj_all[v.ids]), camera.K, camera.dist)
        out.append(np.linalg.norm(uv - v.uv_px, axis=1))
    return out


def calibrate_views(views, pattern, camera_id="cam", model="standard", fix_k3=False,
                    max_view_rms_px=None):
    """Calibrate one camera from its panel views.

    Parameters
    ----------
    views : list of ViewDetection
        All views (accepted and rejected), same image size.
    pattern : Pattern
    camera_id : str
    model : {"standard", "rational"}
        OpenCV's 5-coefficient or 8-coefficient (rational) distortion model.
    fix_k3 : bool
        Keep k3 at 0 (standard model; useful with poor coverage).
    max_view_rms_px : float, optional
        Reject views whose RMS error exceeds this (px) and calibrate again once.

    Returns
    -------
    PanelCalibration

    Raises
    ------
    MdhInputError
        Fewer than ``MIN_VIEWS`` accepted views (the message names them and the rejected
        ones' reasons).
    """
    if model not in MODELS:
        raise MdhInputError(f"unknown model {model!r}, expected one of {', '.join(MODELS)}")
    check_image_sizes(views)
    used = _check_enough(views, pattern)
    flags = _MODEL_FLAGS[model] | (cv2.CALIB_FIX_K3 if fix_k3 else 0)
    result = _run_calibration(used, pattern, views[0].image_size, flags, camera_id)
    if max_view_rms_px is not None:
        bad = [v for v, e in zip(used, result[1]) if e > max_view_rms_px]
        for v, e in zip(used, result[1]):
            if e > max_view_rms_px:
                v.reason = f"reprojection error {e:.3f} px > {max_view_rms_px:g} px"
        if bad:
            used = _check_enough(views, pattern)
            result = _run_calibration(used, pattern, views[0].image_size, flags, camera_id)
    camera, view_rms, T_cam_from_board, rms, std = result
    warnings = []
    median = float(np.median(view_rms))
    for v, e in zip(used, view_rms):
        if e > SUSPECT_VIEW_FACTOR * median:
            warnings.append(f"{camera_id}: view {v.name} has an RMS error of {e:.3f} px, "
                            f"{e / median:.1f} times the median {median:.3f} px (suspect view)")
    coverage = coverage_stats([v.uv_px for v in used], views[0].image_size)
    if coverage["warning"]:
        warnings.append(f"{camera_id}: {coverage['warning']}")
    return PanelCalibration(camera=camera, model=model, rms_px=rms, views=views,
                            used=[v.name for v in used], view_rms_px=view_rms,
                            T_cam_from_board=T_cam_from_board, intrinsics_std=std,
                            coverage=coverage, warnings=warnings)


def _check_enough(views, pattern):
    used = [v for v in views if v.accepted]
    if len(used) >= MIN_VIEWS:
        return used
    rejected = [v for v in views if not v.accepted]
    listed = "; ".join(f"{v.name}: {v.reason}" for v in rejected[:4])
    more = f"; and {len(rejected) - 4} more" if len(rejected) > 4 else ""
    names = ", ".join(v.name for v in used) or "none"
    why = f"; rejected: {listed}{more}" if rejected else ""
    raise MdhInputError(
        f"{len(used)} usable view(s) of the {pattern.label} ({names}), at least {MIN_VIEWS} "
        f"are needed{why}")


def _run_calibration(used, pattern, image_size, flags, camera_id):
    obj, img = _object_and_image_points(used, pattern)
    try:
        rms, K, dist, rvecs, tvecs, std_in, _, _ = cv2.calibrateCameraExtended(
            obj, img, tuple(image_size), None, None, flags=flags)
    except cv2.error as exc:
        raise MdhGeometryError(f"{camera_id}: OpenCV calibration failed: {exc.err}") from None
    dist = dist.ravel()
    n_dist = 8 if flags & cv2.CALIB_RATIONAL_MODEL else 5
    dist = dist[:n_dist]
    camera = Camera(id=camera_id, image_size=tuple(image_size), K=K, dist=dist)
    T = transform_from_rotvec_xyz(np.array(rvecs).reshape(-1, 3), np.array(tvecs).reshape(-1, 3))
    errs = view_errors_px(camera, T, used, pattern)
    view_rms = np.array([np.sqrt(np.mean(e ** 2)) for e in errs])
    rms_px = float(np.sqrt(np.mean(np.concatenate(errs) ** 2)))
    std_in = std_in.ravel()
    std = {"fx": std_in[0], "fy": std_in[1], "cx": std_in[2], "cy": std_in[3]}
    std.update(dict(zip(_dist_names(n_dist), std_in[4:4 + n_dist])))
    std = {k: float(v) for k, v in std.items()}
    del rms  # recomputed through mdh's model above (equal to OpenCV's, tested)
    return camera, view_rms, T, rms_px, std


# --- coverage ------------------------------------------------------------------------------
_REGION_NAMES = (("top-left", "top", "top-right"), ("left", "centre", "right"),
                 ("bottom-left", "bottom", "bottom-right"))


def coverage_stats(uv_list, image_size, grid_cols=COVERAGE_GRID_COLS):
    """How well the detected points cover the image.

    Parameters
    ----------
    uv_list : list of ndarray, shape (N_i, 2)
        Detected points of the used views, px.
    image_size : (width, height)
    grid_cols : int
        Cells across; rows so that cells are about square.

    Returns
    -------
    dict
        ``grid`` [cols, rows]; ``counts`` (rows, cols) points per cell; ``cell_fraction``
        occupied cells / all cells; ``hull_fraction`` area of the convex hull of all points /
        image area; ``radius_fraction`` farthest point from the image centre / half diagonal;
        ``empty_regions`` the ninths of the image (e.g. ``"top-left"``) without any point;
        ``warning`` a sentence, or ``""`` when the coverage is fine.
    """
    w, h = image_size
    pts = np.concatenate([np.asarray(p, float).reshape(-1, 2) for p in uv_list])
    grid_rows = max(1, int(round(grid_cols * h / w)))
    ci = np.clip((pts[:, 0] + 0.5) * grid_cols / w, 0, grid_cols - 1).astype(int)
    ri = np.clip((pts[:, 1] + 0.5) * grid_rows / h, 0, grid_rows - 1).astype(int)
    counts = np.zeros((grid_rows, grid_cols), int)
    np.add.at(counts, (ri, ci), 1)
    cell_fraction = float(np.mean(counts > 0))
    hull = cv2.convexHull(pts.astype(np.float32))
    hull_fraction = float(cv2.contourArea(hull) / (w * h))
    centre = np.array([(w - 1) / 2.0, (h - 1) / 2.0])
    radius_fraction = float(np.max(np.linalg.norm(pts - centre, axis=1)) / np.hypot(w / 2.0, h / 2.0))
    r9 = np.clip((pts[:, 1] + 0.5) * 3 / h, 0, 2).astype(int)
    c9 = np.clip((pts[:, 0] + 0.5) * 3 / w, 0, 2).astype(int)
    seen = set(zip(r9.tolist(), c9.tolist()))
    empty = [_REGION_NAMES[r][c] for r in range(3) for c in range(3) if (r, c) not in seen]
    problems = []
    if cell_fraction < COVERAGE_WARN_CELLS:
        problems.append(f"points in only {100 * cell_fraction:.0f} % of the image cells "
                        f"(want {100 * COVERAGE_WARN_CELLS:.0f} %)")
    if radius_fraction < COVERAGE_WARN_RADIUS:
        problems.append(f"the farthest point reaches {100 * radius_fraction:.0f} % of the way to "
                        f"the image corners (want {100 * COVERAGE_WARN_RADIUS:.0f} %)")
    if empty:
        problems.append(f"no points in the {', '.join(empty)} of the image")
    warning = ""
    if problems:
        warning = ("poor coverage: " + "; ".join(problems)
                   + ": distortion there is extrapolated, not measured; add views with the panel there")
    return {"grid": [grid_cols, grid_rows], "counts": counts.tolist(),
            "cell_fraction": cell_fraction, "hull_fraction": hull_fraction,
            "radius_fraction": radius_fraction, "empty_regions": empty, "warning": warning}


def coverage_image(uv_list, image_size, coverage, background=None, title=""):
    """A picture of where in the image the points were.

    Parameters
    ----------
    uv_list : list of ndarray, shape (N_i, 2)
        Points of each used view, px (one colour per view).
    image_size : (width, height)
    coverage : dict
        From :func:`coverage_stats` (grid and counts; empty cells are shaded red).
    background : ndarray, shape (H, W), optional
        A grey image shown dimmed underneath.
    title : str
        First text line.

    Returns
    -------
    ndarray, shape (H, W, 3), uint8, BGR (for ``cv2.imwrite``)
    """
    w, h = image_size
    if background is None:
        canvas = np.full((h, w, 3), 40, np.uint8)
    else:
        canvas = cv2.cvtColor((to_uint8(background) // 3).astype(np.uint8), cv2.COLOR_GRAY2BGR)
    gc, gr = coverage["grid"]
    counts = np.asarray(coverage["counts"])
    shade = canvas.copy()
    for r in range(gr):
        for c in range(gc):
            x0, x1 = int(round(c * w / gc)), int(round((c + 1) * w / gc)) - 1
            y0, y1 = int(round(r * h / gr)), int(round((r + 1) * h / gr)) - 1
            if counts[r, c] == 0:
                cv2.rectangle(shade, (x0, y0), (x1, y1), (0, 0, 170), -1)
            cv2.rectangle(canvas, (x0, y0), (x1, y1), (90, 90, 90), 1)
    canvas = cv2.addWeighted(shade, 0.45, canvas, 0.55, 0)
    radius = max(2, int(round(min(w, h) / 200)))
    for i, uv in enumerate(uv_list):
        hue = int(180 * i / max(1, len(uv_list)))
        colour = cv2.cvtColor(np.uint8([[[hue, 220, 255]]]), cv2.COLOR_HSV2BGR)[0, 0].tolist()
        for u, v in np.asarray(uv).reshape(-1, 2):
            cv2.circle(canvas, (int(round(u)), int(round(v))), radius, colour, -1, cv2.LINE_AA)
    pts = np.concatenate([np.asarray(p, np.float32).reshape(-1, 2) for p in uv_list])
    hull = cv2.convexHull(pts).astype(np.int32)
    cv2.polylines(canvas, [hull], True, (255, 255, 255), 1, cv2.LINE_AA)
    scale = max(0.4, min(w, h) / 900)
    lines = [title] if title else []
    lines.append(f"cells {100 * coverage['cell_fraction']:.0f} %  hull {100 * coverage['hull_fraction']:.0f} %"
                 f"  radius {100 * coverage['radius_fraction']:.0f} %  (red: no points)")
    if coverage["warning"]:
        lines.append("POOR COVERAGE: edge distortion extrapolated")
    for k, text in enumerate(lines):
        y = int(22 * scale * 1.6 * (k + 1))
        cv2.putText(canvas, text, (8, y), cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(canvas, text, (8, y), cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), 1, cv2.LINE_AA)
    return canvas


# --- stereo --------------------------------------------------------------------------------
@dataclass
class StereoCalibration:
    """Result of :func:`stereo_calibrate`.

    Attributes
    ----------
    T_cam2_from_cam1 : ndarray, shape (4, 4)
        Maps camera-1 coordinates (mm) into camera 2.
    baseline_mm : float
        Distance between the two camera centres.
    axis_angle_deg : float
        Angle between the optical axes.
    rms_px : float
        RMS reprojection error of the joint adjustment over both cameras.
    pairs : list of (str, str)
        The image pairs used.
    warnings : list of str
    """

    T_cam2_from_cam1: np.ndarray
    baseline_mm: float
    axis_angle_deg: float
    rms_px: float
    pairs: list
    warnings: list = field(default_factory=list)


def stereo_geometry(T_cam2_from_cam1):
    """Baseline (mm) and angle between the optical axes (deg) of a relative pose."""
    T = np.asarray(T_cam2_from_cam1, float)
    centre2_in_cam1 = invert_transform(T)[:3, 3]
    # optical axis of camera 2 in camera 1: R_cam1_from_cam2 @ e_z = third row of R_cam2_from_cam1
    cos_angle = np.clip(T[2, 2], -1.0, 1.0)
    return float(np.linalg.norm(centre2_in_cam1)), float(np.degrees(np.arccos(cos_angle)))


def _mean_relative_pose(T_a, T_b):
    """Average of T_b[i] @ inv(T_a[i]): rotation mean (chordal) and median translation."""
    rel = T_b @ invert_transform(T_a)
    R = Rotation.from_matrix(rel[:, :3, :3]).mean().as_matrix()
    t = np.median(rel[:, :3, 3], axis=0)
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = R, t
    return out


def _pose_params(T):
    rv, t = rotvec_xyz_from_transform(T)
    return np.concatenate([rv, t])


def _pose_from_params(p):
    return transform_from_rotvec_xyz(p[:3], p[3:6])


def stereo_calibrate(cal1, cal2, pattern):
    """Relative pose of two panel-calibrated cameras that saw the same panel positions.

    Views are paired by position in ``cal1.views`` / ``cal2.views`` (the i-th image of each
    camera shows the same panel pose). Pairs where both views were used in the single
    calibrations enter a joint bundle adjustment (intrinsics fixed) of the board poses in
    camera 1 and ``T_cam2_from_cam1``, started from the average of the per-view relative poses.

    Parameters
    ----------
    cal1, cal2 : PanelCalibration
    pattern : Pattern

    Returns
    -------
    StereoCalibration

    Raises
    ------
    MdhInputError
        The two image lists differ in length, or fewer than ``MIN_VIEWS`` usable pairs.
    """
    if len(cal1.views) != len(cal2.views):
        raise MdhInputError(
            f"stereo: {len(cal1.views)} images for {cal1.camera.id} but {len(cal2.views)} for "
            f"{cal2.camera.id}; give one image per camera of each panel pose, in the same order")
    idx1 = {n: i for i, n in enumerate(cal1.used)}
    idx2 = {n: i for i, n in enumerate(cal2.used)}
    pairs, T1, T2, obs = [], [], [], []
    obj_all = pattern.object_points_mm()
    for v1, v2 in zip(cal1.views, cal2.views):
        if v1.name not in idx1 or v2.name not in idx2:
            continue
        common = np.intersect1d(v1.ids, v2.ids)
        if len(common) < MIN_CHARUCO_CORNERS:
            continue
        pairs.append((v1.name, v2.name))
        T1.append(cal1.T_cam_from_board[idx1[v1.name]])
        T2.append(cal2.T_cam_from_board[idx2[v2.name]])
        row1 = {int(c): k for k, c in enumerate(v1.ids)}
        row2 = {int(c): k for k, c in enumerate(v2.ids)}
        uv1 = v1.uv_px[[row1[int(c)] for c in common]]
        uv2 = v2.uv_px[[row2[int(c)] for c in common]]
        obs.append((obj_all[common], uv1, uv2))
    if len(pairs) < MIN_VIEWS:
        raise MdhInputError(
            f"stereo: only {len(pairs)} image pair(s) with the {pattern.label} usable in both "
            f"cameras ({cal1.camera.id}, {cal2.camera.id}), at least {MIN_VIEWS} are needed")
    if pattern.kind != "charuco":
        T2, obs = _resolve_grid_flips(np.array(T1), np.array(T2), obs, pattern)
    T_init = _mean_relative_pose(np.array(T1), np.array(T2))
    T_c2c1, rms = _stereo_bundle(cal1.camera, cal2.camera, np.array(T1), T_init, obs)
    baseline, angle = stereo_geometry(T_c2c1)
    warnings = []
    if angle < MIN_STEREO_ANGLE_DEG:
        warnings.append(f"stereo {cal1.camera.id}/{cal2.camera.id}: the optical axes are only "
                        f"{angle:.1f} deg apart (< {MIN_STEREO_ANGLE_DEG:g} deg): depth is poorly "
                        "determined")
    return StereoCalibration(T_cam2_from_cam1=T_c2c1, baseline_mm=baseline, axis_angle_deg=angle,
                             rms_px=rms, pairs=pairs, warnings=warnings)


def _resolve_grid_flips(T1, T2, obs, pattern):
    """Make both cameras number each view's grid from the same end.

    OpenCV numbers a chessboard with one odd and one even side from a fixed end, but a
    symmetric grid (both odd, both even, circle grids) may be numbered from either end, and
    then the two cameras disagree on the board frame. Each pair's camera-2 numbering is kept
    or reversed (board pose ``T2 @ F``, F the 180 deg turn about the board centre) so that its
    relative pose agrees with the candidate that most pairs support.
    """
    centre = pattern.object_points_mm().mean(axis=0)
    F = np.diag([-1.0, -1.0, 1.0, 1.0])
    F[:2, 3] = 2.0 * centre[:2]
    cand = np.stack([T2 @ invert_transform(T1), T2 @ F @ invert_transform(T1)], axis=1)  # (n, 2, 4, 4)
    flat = cand.reshape(-1, 4, 4)
    ang = rotation_angle_deg(flat[:, None], flat[None, :])  # (2n, 2n)
    support = (ang.reshape(len(flat), len(T1), 2).min(axis=2) < FLIP_VOTE_DEG).sum(axis=1)
    ref = flat[int(np.argmax(support))]
    flip = rotation_angle_deg(cand[:, 1], ref[None]) < rotation_angle_deg(cand[:, 0], ref[None])
    n_pts = len(pattern.object_points_mm())
    T2 = T2.copy()
    obs = list(obs)
    for i in np.flatnonzero(flip):
        T2[i] = T2[i] @ F
        obj, uv1, uv2 = obs[i]
        # camera 2's point k is grid point n-1-k: reverse its rows to match camera 1's ids
        obs[i] = (obj, uv1, uv2[::-1].copy()) if len(uv2) == n_pts else obs[i]
    return T2, obs


def _stereo_bundle(cam1, cam2, T_cam1_from_board, T_init, obs):
    """Joint LM over 6 (relative pose) + 6 per board pose; returns T_cam2_from_cam1, RMS px."""
    n_views = len(obs)
    x0 = np.concatenate([_pose_params(T_init)] + [_pose_params(T) for T in T_cam1_from_board])
    sizes = [len(o[0]) for o in obs]
    offsets = np.concatenate([[0], np.cumsum(sizes)]) * 4
    n_res = int(offsets[-1])

    def residuals(x):
        T21 = _pose_from_params(x[:6])
        out = np.empty(n_res)
        for i, (obj, uv1, uv2) in enumerate(obs):
            T1 = _pose_from_params(x[6 + 6 * i: 12 + 6 * i])
            p1 = apply_transform(T1, obj)
            r1 = project_points(p1, cam1.K, cam1.dist) - uv1
            r2 = project_points(apply_transform(T21, p1), cam2.K, cam2.dist) - uv2
            out[offsets[i]:offsets[i + 1]] = np.concatenate([r1.ravel(), r2.ravel()])
        return out

    sparsity = lil_matrix((n_res, 6 + 6 * n_views), dtype=int)
    for i in range(n_views):
        a, b = offsets[i], offsets[i + 1]
        sparsity[a:b, 6 + 6 * i: 12 + 6 * i] = 1
        sparsity[a + 2 * sizes[i]:b, :6] = 1  # only camera-2 residuals depend on T21
    sol = least_squares(residuals, x0, jac_sparsity=sparsity, method="trf", x_scale="jac",
                        ftol=BA_FTOL, xtol=BA_XTOL, max_nfev=BA_MAX_NFEV)
    rms = float(np.sqrt(np.mean(sol.fun.reshape(-1, 2) ** 2) * 2))
    return _pose_from_params(sol.x[:6]), rms
