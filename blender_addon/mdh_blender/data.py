"""The add-on's bpy-free data layer: contract files -> numpy arrays (stdlib + numpy only).

Why not ``mdh_core.io.case`` / ``mdh_core.io.tables``: they import ``mdh_core.geometry.transforms``, which
imports scipy at module level, and Blender's bundled Python has no scipy (nor OpenCV or
trimesh). Shipping scipy wheels for every platform would add ~40 MB per platform to the zip for
two quaternion formulas. So this module reads exactly the parts of the contract formats the
add-on needs (case TOML, camera JSON, poses/cameras/distances CSV), with the same checks and
one-line :class:`MdhInputError` messages; ``tests/test_blender_addon_data.py`` checks it against
``mdh_core.io.case`` / ``mdh_core.io.tables`` / ``mdh_core.geometry.transforms`` on the same files.

Frames and units: ``car`` is Blender's world frame; lengths in mm (one Blender unit = 1 mm);
time in ms; ``T_a_from_b`` 4x4 as in CONTRACT.md.
"""

from __future__ import annotations

import csv
import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ._deps import MdhInputError

# --- named tolerances, with their units ---------------------------------
#: Quaternion norms in files must be within this of 1 (same as mdh_core.io.tables:
#: ``QUATERNION_NORM_TOL * 100``; dimensionless).
QUAT_NORM_FILE_TOL = 1e-4
#: A 4x4 from a calibration file is rigid when ||R^T R - I||_max is below this (as
#: ``mdh_core.tolerances.ROTATION_ORTHONORMAL_TOL``; dimensionless).
ROTATION_ORTHONORMAL_TOL = 1e-6

DIST_LENGTHS = (4, 5, 8, 12, 14)
POSE_COLUMNS = ("frame", "body", "qw", "qx", "qy", "qz", "x", "y", "z")
CAMERA_POSE_COLUMNS = ("frame", "camera", "qw", "qx", "qy", "qz", "x", "y", "z")
DISTANCE_COLUMNS = ("frame", "time_ms", "body", "object", "distance_mm",
                    "body_x", "body_y", "body_z", "object_x", "object_y", "object_z")


# ----------------------------------------------------------------------------- case
@dataclass(frozen=True)
class CameraData:
    """One case camera: OpenCV calibration (px), optional static pose, video path."""

    id: str
    image_size: tuple          # (width, height) px
    K: np.ndarray              # (3, 3) px
    dist: np.ndarray           # (n,) OpenCV order
    T_car_from_cam: np.ndarray | None  # (4, 4) mm, OpenCV camera frame
    video: Path | None


@dataclass(frozen=True)
class CaseData:
    """What the add-on needs from a case file (paths resolved, all checked)."""

    path: Path
    fps: float
    first_frame_time_ms: float
    cameras: dict              # id -> CameraData
    bodies: dict               # name -> mesh Path or None
    objects: dict              # name -> mesh Path

    def time_ms(self, frame):
        """``first_frame_time_ms + frame * 1000 / fps`` (CONTRACT.md), array-like frame."""
        return self.first_frame_time_ms + np.asarray(frame, dtype=float) * 1000.0 / self.fps


def _number(value, where, positive=False):
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if not ok or (positive and value <= 0):
        raise MdhInputError(f"{where} must be a {'positive ' if positive else ''}number (got {value!r})")
    return float(value)


def _path(case_path, value, where, must_exist=True):
    if not isinstance(value, str) or not value:
        raise MdhInputError(f"{case_path}: {where} must be a path string")
    p = (case_path.parent / value).resolve()
    if must_exist and not p.exists():
        raise MdhInputError(f"{case_path}: {where} = {value!r}: not found ({p})")
    return p


def _table(raw, key, case_path):
    val = raw.get(key, {})
    if not isinstance(val, dict):
        raise MdhInputError(f"{case_path}: [{key}] must be a table")
    return val


def load_camera_json(path, cam_id=None):
    """Read a contract camera JSON (K, dist, image_size, optional T_car_from_cam).

    Returns
    -------
    CameraData
        ``video`` is None (it belongs to the case).
    """
    path = Path(path)
    try:
        raw = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise MdhInputError(f"{path}: cannot read camera file ({exc.__class__.__name__})")
    except json.JSONDecodeError as exc:
        raise MdhInputError(f"{path}: invalid JSON ({exc.msg} at line {exc.lineno})")
    if not isinstance(raw, dict):
        raise MdhInputError(f"{path}: expected a JSON object")
    for key in ("image_size", "K", "dist"):
        if key not in raw:
            raise MdhInputError(f"{path}: missing field {key!r}")
    try:
        size = np.asarray(raw["image_size"], dtype=float)
        K = np.asarray(raw["K"], dtype=float)
        dist = np.asarray(raw["dist"], dtype=float).ravel()
    except (TypeError, ValueError):
        raise MdhInputError(f"{path}: image_size, K and dist must be numeric arrays")
    if size.shape != (2,) or np.any(size != np.round(size)) or np.any(size < 1):
        raise MdhInputError(f"{path}: image_size must be two positive integers [width, height]")
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise MdhInputError(f"{path}: K must be a finite 3x3 matrix with fx, fy > 0")
    if dist.size not in DIST_LENGTHS or not np.all(np.isfinite(dist)):
        raise MdhInputError(f"{path}: dist must have 4, 5, 8, 12 or 14 finite entries (got {dist.size})")
    T = None
    if raw.get("T_car_from_cam") is not None:
        T = check_rigid(raw["T_car_from_cam"], f"{path}: T_car_from_cam")
    return CameraData(cam_id or str(raw.get("id", path.stem)), (int(size[0]), int(size[1])), K, dist, T, None)


def check_rigid(T, name):
    """A rigid 4x4 transform as float64, or :class:`MdhInputError` naming ``name``."""
    try:
        T = np.asarray(T, dtype=float)
    except (TypeError, ValueError):
        raise MdhInputError(f"{name}: not a numeric 4x4 matrix")
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise MdhInputError(f"{name}: expected a finite 4x4 matrix, got shape {T.shape}")
    R = T[:3, :3]
    err = float(np.abs(R.T @ R - np.eye(3)).max())
    if np.abs(T[3] - [0, 0, 0, 1]).max() > ROTATION_ORTHONORMAL_TOL or err > ROTATION_ORTHONORMAL_TOL \
            or np.linalg.det(R) <= 0:
        raise MdhInputError(f"{name}: not a rigid transform (orthonormality error {err:.2g})")
    return T


def load_case(path):
    """Read a case TOML (CONTRACT.md "Case file"): fps, cameras, body and object meshes.

    Meshes must exist (the add-on imports them); videos may be missing (no background then).

    Returns
    -------
    CaseData
    """
    case_path = Path(path).resolve()
    if not case_path.is_file():
        raise MdhInputError(f"{path}: case file not found")
    try:
        raw = tomllib.loads(case_path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise MdhInputError(f"{case_path}: invalid TOML ({exc})")
    except UnicodeDecodeError:
        raise MdhInputError(f"{case_path}: not a UTF-8 text file")
    fps = _number(raw.get("fps"), f"{case_path}: fps", positive=True)
    t0 = _number(raw.get("first_frame_time_ms", 0.0), f"{case_path}: first_frame_time_ms")
    cams = _table(raw, "cameras", case_path)
    if not cams:
        raise MdhInputError(f"{case_path}: no [cameras] table")
    cameras = {}
    for cam_id, spec in cams.items():
        where = f"[cameras.{cam_id}]"
        if not isinstance(spec, dict) or "calibration" not in spec:
            raise MdhInputError(f"{case_path}: {where} has no calibration")
        cam = load_camera_json(_path(case_path, spec["calibration"], f"{where} calibration"), cam_id)
        video = None
        if "video" in spec:
            video = _path(case_path, spec["video"], f"{where} video", must_exist=False)
            video = video if video.exists() else None
        cameras[cam_id] = CameraData(cam.id, cam.image_size, cam.K, cam.dist, cam.T_car_from_cam, video)
    bodies = {}
    for name, spec in _table(raw, "bodies", case_path).items():
        if not isinstance(spec, dict):
            raise MdhInputError(f"{case_path}: [bodies.{name}] must be a table")
        bodies[name] = _path(case_path, spec["mesh"], f"[bodies.{name}] mesh") if "mesh" in spec else None
    objects = {}
    for name, spec in _table(raw, "objects", case_path).items():
        if not isinstance(spec, dict) or "mesh" not in spec:
            raise MdhInputError(f"{case_path}: [objects.{name}] has no mesh")
        objects[name] = _path(case_path, spec["mesh"], f"[objects.{name}] mesh")
    return CaseData(case_path, fps, t0, cameras, bodies, objects)


# ----------------------------------------------------------------------------- CSV tables
def _read_csv(path, required, what):
    """Columns (name -> list of str) and 1-based file line numbers of a contract CSV."""
    path = Path(path)
    if not path.is_file():
        raise MdhInputError(f"{path}: {what} file not found")
    try:
        with open(path, newline="", encoding="utf-8-sig") as f:
            reader = csv.reader(f)
            header = [h.strip() for h in next(reader, [])]
            missing = [c for c in required if c not in header]
            if missing:
                raise MdhInputError(f"{path}: missing column(s) {', '.join(missing)} (header is {','.join(header)})")
            cols = {h: [] for h in header}
            lines = []
            for lineno, row in enumerate(reader, start=2):
                if not row or all(not c.strip() for c in row):
                    continue
                if len(row) != len(header):
                    raise MdhInputError(f"{path}: row {lineno} has {len(row)} fields, the header has {len(header)}")
                for h, c in zip(header, row):
                    cols[h].append(c.strip())
                lines.append(lineno)
    except UnicodeDecodeError:
        raise MdhInputError(f"{path}: not a UTF-8 text CSV file")
    except csv.Error as exc:
        raise MdhInputError(f"{path}: malformed CSV ({exc})")
    return cols, lines


def _column(path, cols, lines, name, kind=float):
    out = []
    for s, line in zip(cols[name], lines):
        try:
            v = kind(s)
        except ValueError:
            raise MdhInputError(f"{path}: row {line}: column {name} is not {'an integer' if kind is int else 'a number'} ({s!r})")
        if kind is float and not math.isfinite(v):
            raise MdhInputError(f"{path}: row {line}: column {name} is {s}, a finite number is needed")
        if kind is int and v < 0:
            raise MdhInputError(f"{path}: row {line}: column {name} must be >= 0 ({s})")
        out.append(v)
    return np.asarray(out, dtype=np.int64 if kind is int else float)


@dataclass(frozen=True)
class PoseSeries:
    """``T_car_from_<name>`` per frame, frames sorted ascending.

    Attributes
    ----------
    name : str
    frame : ndarray of int, shape (F,)
    T_car_from_body : ndarray, shape (F, 4, 4)  mm
    """

    name: str
    frame: np.ndarray
    T_car_from_body: np.ndarray


def _read_poses(path, key, columns, what):
    cols, lines = _read_csv(path, columns, what)
    frame = _column(path, cols, lines, "frame", int)
    names = np.asarray(cols[key], dtype=object)
    for n, line in zip(names, lines):
        if not n:
            raise MdhInputError(f"{path}: row {line}: column {key} is empty")
    q = np.column_stack([_column(path, cols, lines, c) for c in ("qw", "qx", "qy", "qz")]) if lines else np.zeros((0, 4))
    xyz = np.column_stack([_column(path, cols, lines, c) for c in "xyz"]) if lines else np.zeros((0, 3))
    norm = np.linalg.norm(q, axis=1)
    bad = np.flatnonzero(np.abs(norm - 1.0) > QUAT_NORM_FILE_TOL)
    if len(bad):
        raise MdhInputError(f"{path}: row {lines[bad[0]]}: quaternion norm is {norm[bad[0]]:.6g}, a unit quaternion is needed")
    out = {}
    for name in dict.fromkeys(names):
        m = names == name
        order = np.argsort(frame[m], kind="stable")
        fr = frame[m][order]
        dup = np.flatnonzero(np.diff(fr) == 0)
        if len(dup):
            raise MdhInputError(f"{path}: {key} {name!r} has two rows for frame {fr[dup[0]]}")
        T = np.zeros((len(fr), 4, 4))
        T[:, :3, :3] = matrix_from_quat(q[m][order])
        T[:, :3, 3] = xyz[m][order]
        T[:, 3, 3] = 1.0
        out[str(name)] = PoseSeries(str(name), fr, T)
    return out


def read_poses(path):
    """``poses.csv`` -> dict body -> :class:`PoseSeries`."""
    return _read_poses(path, "body", POSE_COLUMNS, "poses")


def read_camera_poses(path):
    """``cameras.csv`` (``T_car_from_cam`` per frame) -> dict camera -> :class:`PoseSeries`."""
    return _read_poses(path, "camera", CAMERA_POSE_COLUMNS, "cameras")


@dataclass(frozen=True)
class DistanceSeries:
    """Per frame, the closest object to one body (minimum over the objects of the file).

    Attributes
    ----------
    body : str
    frame : ndarray of int, shape (F,)  sorted
    time_ms : ndarray, shape (F,)
    object : tuple of str, length F
    distance_mm : ndarray, shape (F,)  negative = penetration depth
    body_xyz_mm, object_xyz_mm : ndarray, shape (F, 3)  closest points in ``car``
    """

    body: str
    frame: np.ndarray
    time_ms: np.ndarray
    object: tuple
    distance_mm: np.ndarray
    body_xyz_mm: np.ndarray
    object_xyz_mm: np.ndarray

    def argmin(self):
        """Index of the overall minimum distance."""
        return int(np.argmin(self.distance_mm))


def read_min_distances(path):
    """``distances.csv`` -> dict body -> :class:`DistanceSeries` of the closest object per frame."""
    cols, lines = _read_csv(path, DISTANCE_COLUMNS, "distances")
    frame = _column(path, cols, lines, "frame", int)
    t = _column(path, cols, lines, "time_ms")
    d = _column(path, cols, lines, "distance_mm")
    pb = np.column_stack([_column(path, cols, lines, c) for c in ("body_x", "body_y", "body_z")]) if lines else np.zeros((0, 3))
    po = np.column_stack([_column(path, cols, lines, c) for c in ("object_x", "object_y", "object_z")]) if lines else np.zeros((0, 3))
    body = np.asarray(cols["body"], dtype=object)
    obj = np.asarray(cols["object"], dtype=object)
    out = {}
    for name in dict.fromkeys(body):
        idx = np.flatnonzero(body == name)
        # per frame, the row with the smallest distance (ties: first in the file)
        order = idx[np.lexsort((d[idx], frame[idx]))]
        keep = order[np.r_[True, np.diff(frame[order]) != 0]]
        out[str(name)] = DistanceSeries(str(name), frame[keep], t[keep], tuple(str(o) for o in obj[keep]),
                                        d[keep], pb[keep], po[keep])
    return out


# ----------------------------------------------------------------------------- rotations
def matrix_from_quat(q):
    """Rotation matrices from scalar-first quaternions ``(qw, qx, qy, qz)`` (normalised here).

    Closed form (hand-written because scipy is not available in Blender's Python);
    checked against ``mdh_core.geometry.transforms.matrix_from_quat`` in the tests.

    Parameters
    ----------
    q : array-like, shape (..., 4)

    Returns
    -------
    R : ndarray, shape (..., 3, 3)
    """
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    R = np.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ], axis=-1)
    return R.reshape(q.shape[:-1] + (3, 3))


def quat_from_matrix(R):
    """Scalar-first unit quaternions of rotation matrices, ``qw >= 0``.

    Shepperd's method: per matrix, the largest of ``1 + trace``, ``1 + 2 R_ii - trace``
    decides which component is computed from a square root (numerically stable everywhere).

    Parameters
    ----------
    R : array-like, shape (..., 3, 3)

    Returns
    -------
    q : ndarray, shape (..., 4)
    """
    R = np.asarray(R, dtype=float)
    M = R.reshape(-1, 3, 3)
    tr = np.trace(M, axis1=1, axis2=2)
    diag = np.stack([M[:, 0, 0], M[:, 1, 1], M[:, 2, 2]], axis=1)
    cand = np.column_stack([1 + tr, 1 + 2 * diag - tr[:, None]])  # (N, 4): w, x, y, z
    k = np.argmax(cand, axis=1)
    s = np.sqrt(np.maximum(cand[np.arange(len(M)), k], 1e-300))
    q = np.empty((len(M), 4))
    r = lambda i, j: M[:, i, j]  # noqa: E731
    # each branch: the chosen component = s / 2, the others from off-diagonal sums / differences
    branches = [
        np.column_stack([s, r(2, 1) - r(1, 2), r(0, 2) - r(2, 0), r(1, 0) - r(0, 1)]),
        np.column_stack([r(2, 1) - r(1, 2), s, r(0, 1) + r(1, 0), r(0, 2) + r(2, 0)]),
        np.column_stack([r(0, 2) - r(2, 0), r(0, 1) + r(1, 0), s, r(1, 2) + r(2, 1)]),
        np.column_stack([r(1, 0) - r(0, 1), r(0, 2) + r(2, 0), r(1, 2) + r(2, 1), s]),
    ]
    for b in range(4):
        m = k == b
        q[m] = branches[b][m]
        q[m] /= 2.0 * s[m, None]
        q[m, b] = s[m] / 2.0
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 0] < 0] *= -1.0
    return q.reshape(R.shape[:-2] + (4,))


def continuous_quats(q):
    """Flip signs so consecutive quaternions have a non-negative dot product (shape (F, 4)).

    ``q`` and ``-q`` are the same rotation; keyframes must not jump between them or linear
    interpolation between frames (sub-frame motion blur) would swing through a large angle.
    """
    q = np.array(q, dtype=float)
    for i in range(1, len(q)):
        if np.dot(q[i], q[i - 1]) < 0:
            q[i] = -q[i]
    return q


def loc_quat_from_T(T):
    """Blender ``location`` (mm) and ``rotation_quaternion`` (w, x, y, z) of rigid transforms.

    Parameters
    ----------
    T : array-like, shape (F, 4, 4)

    Returns
    -------
    loc : ndarray, shape (F, 3)
    quat : ndarray, shape (F, 4)  sign-continuous along F
    """
    T = np.asarray(T, dtype=float)
    return T[:, :3, 3].copy(), continuous_quats(quat_from_matrix(T[:, :3, :3]))


# ----------------------------------------------------------------------------- frames
def frame_coverage(frames, frame_start, frame_end):
    """Boolean mask over ``frame_start..frame_end`` (inclusive): True where ``frames`` has a row."""
    frames = np.asarray(frames, dtype=np.int64)
    mask = np.zeros(frame_end - frame_start + 1, dtype=bool)
    inside = (frames >= frame_start) & (frames <= frame_end)
    mask[frames[inside] - frame_start] = True
    return mask


def scene_fps(fps):
    """Blender ``render.fps`` (int 1..32767) and ``fps_base`` with ``fps / fps_base == fps``."""
    fps = float(fps)
    fps_int = int(min(32767, max(1, round(fps))))
    return fps_int, fps_int / fps


@dataclass(frozen=True)
class Results:
    """A results folder: poses (required), camera poses and distances (optional)."""

    folder: Path
    poses: dict
    camera_poses: dict = field(default_factory=dict)
    distances: dict = field(default_factory=dict)


def load_results(folder):
    """Read ``poses.csv`` and, when present, ``cameras.csv`` and ``distances.csv``."""
    folder = Path(folder)
    if not folder.is_dir():
        raise MdhInputError(f"{folder}: results folder not found")
    poses = read_poses(folder / "poses.csv")
    cams = read_camera_poses(folder / "cameras.csv") if (folder / "cameras.csv").is_file() else {}
    dists = read_min_distances(folder / "distances.csv") if (folder / "distances.csv").is_file() else {}
    return Results(folder, poses, cams, dists)


# ----------------------------------------------------------------------------- lens distortion
#: Fixed-point iterations of the undistortion (each shrinks the error by ~|d(distortion)/dx|,
#: 0.1-0.3 for lab lenses: 40 iterations reach float64 precision).
UNDISTORT_ITERATIONS = 40
#: An output pixel whose undistorted position re-distorts farther than this from it is left
#: empty (outside the model's invertible region) (px).
UNDISTORT_MAX_RESIDUAL_PX = 1e-6


def _distort_normalized(x, y, d):
    """OpenCV distortion of ideal normalised coordinates (12 coefficients, no tilt)."""
    k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4 = d
    r2 = x * x + y * y
    radial = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x) + s1 * r2 + s2 * r2 * r2
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y + s3 * r2 + s4 * r2 * r2
    return xd, yd, radial


def _dist12(dist):
    d = np.zeros(14)
    dist = np.asarray(dist, dtype=float).ravel()
    d[: len(dist)] = dist
    if np.any(d[12:] != 0):
        raise MdhInputError("lens distortion with a tilted sensor (taux, tauy) is not supported by the Blender overlay")
    return d[:12]


def undistort_pixels(uv_px, K, dist):
    """Ideal (pinhole) pixel positions of distorted pixels, OpenCV model (no tilt).

    Hand-written fixed-point iteration (as ``cv2.undistortPoints``) because OpenCV is not
    available in Blender's Python; checked against OpenCV in the tests.

    Parameters
    ----------
    uv_px : ndarray, shape (N, 2)
        Distorted pixel positions (OpenCV convention).
    K : ndarray, shape (3, 3)
    dist : array-like
        4, 5, 8 or 12 OpenCV coefficients (14 with zero tilt).

    Returns
    -------
    uv_ideal_px : ndarray, shape (N, 2)
        NaN where the iteration does not converge to ``UNDISTORT_MAX_RESIDUAL_PX``.
    """
    d = _dist12(dist)
    K = np.asarray(K, dtype=float)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    uv = np.asarray(uv_px, dtype=float)
    xd, yd = (uv[:, 0] - cx) / fx, (uv[:, 1] - cy) / fy
    x, y = xd.copy(), yd.copy()
    for _ in range(UNDISTORT_ITERATIONS):
        ex, ey, radial = _distort_normalized(x, y, d)
        x = (xd - (ex - x * radial)) / radial
        y = (yd - (ey - y * radial)) / radial
    ex, ey, _ = _distort_normalized(x, y, d)
    bad = ~(np.hypot((ex - xd) * fx, (ey - yd) * fy) <= UNDISTORT_MAX_RESIDUAL_PX)
    out = np.column_stack([x * fx + cx, y * fy + cy])
    out[bad] = np.nan
    return out


def distortion_uv_map(K, dist, image_size):
    """UV map that turns a pinhole render into the distorted camera image (compositor Map UV).

    Output pixel ``(i, j)`` (OpenCV: column i, row j from the top) samples the pinhole render at
    the undistorted position of pixel ``(i, j)``. Blender's UV convention: ``(0, 0)`` is the
    bottom-left corner of the image and ``(1, 1)`` the top-right one, pixel centres at
    ``(i + 0.5) / W``; image rows are stored bottom-up.

    Returns
    -------
    uv : ndarray, shape (H, W, 2), float32
        Rows bottom-up (Blender's pixel order); ``-1`` where undistortion fails (left empty).
    """
    w, h = int(image_size[0]), int(image_size[1])
    jj, ii = np.mgrid[0:h, 0:w]
    ideal = undistort_pixels(np.column_stack([ii.ravel(), jj.ravel()]).astype(float), K, dist)
    uv = np.column_stack([(ideal[:, 0] + 0.5) / w, 1.0 - (ideal[:, 1] + 0.5) / h]).reshape(h, w, 2)
    uv[~np.isfinite(uv)] = -1.0
    return uv[::-1].astype(np.float32)
