"""The add-on's Blender-specific, bpy-free data: a case and a results folder as ``scene.py`` needs them.

Contract files are read by the contract layer (``mdh_core.io.case``, ``mdh_core.io.tables``,
``mdh_core.geometry.camera``, ``mdh_core.geometry.transforms``: numpy only, vendored in the zip,
see :mod:`._deps`). This module adds only what the add-on needs on top: meshes that must exist,
the closest object per frame, Blender's fps and keyframe conventions, the compositor's UV map.

Frames and units: ``car`` is Blender's world frame; lengths in mm (one Blender unit = 1 mm);
time in ms; ``T_a_from_b`` 4x4 as in docs/contract.md.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import _deps
from ._deps import MdhInputError, minima


def load_case(path):
    """A case (``mdh_core.io.case.load_case``) whose body and object meshes exist (they are imported).

    Videos may be missing (no background then); a body may have no mesh (it is not shown).

    Returns
    -------
    mdh_core.io.case.Case
    """
    case = _deps.case.load_case(path)
    meshes = [(f"[bodies.{n}] mesh", b.mesh) for n, b in case.bodies.items()]
    meshes += [(f"[objects.{n}] mesh", o.mesh) for n, o in case.objects.items()]
    for where, mesh in meshes:
        if mesh is not None and not mesh.exists():
            raise MdhInputError(f"{case.path}: {where}: mesh not found ({mesh})")
    return case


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
    status : ndarray of str, shape (F,), optional  pose status of each frame (``distances.csv``);
        None for files without the column (all measured)
    """

    body: str
    frame: np.ndarray
    time_ms: np.ndarray
    object: tuple
    distance_mm: np.ndarray
    body_xyz_mm: np.ndarray
    object_xyz_mm: np.ndarray
    status: np.ndarray = None

    def argmin(self):
        """Index of the minimum distance, by mdh's rule (``mdh_core.distance.minima``): over the
        measured (``ok``/``suspect``) frames; a ``filled`` frame only when none is measured
        (rejected frames are not in the series)."""
        k, _ = minima.series_minimum(self.distance_mm, self.status)
        if k is None:
            raise MdhInputError(f"{self.body}: no frame with a finite distance")
        return int(k)


def closest_object_per_frame(rows):
    """Reduce ``mdh_core.io.tables.DistanceRows`` to dict body -> :class:`DistanceSeries`.

    Per body and frame the row with the smallest ``distance_mm`` is kept (ties: first in the file).
    Rows of ``rejected`` poses are left out (as in mdh's own minima, graphs and pictures).
    """
    out = {}
    status = None if getattr(rows, "status", None) is None else np.asarray(rows.status, dtype=object)
    for name in dict.fromkeys(rows.body):
        idx = np.flatnonzero(rows.body == name)
        if status is not None:
            idx = idx[status[idx] != "rejected"]
            if not len(idx):
                continue
        order = idx[np.lexsort((rows.distance_mm[idx], rows.frame[idx]))]
        keep = order[np.r_[True, np.diff(rows.frame[order]) != 0]]
        out[str(name)] = DistanceSeries(str(name), rows.frame[keep], rows.time_ms[keep],
                                        tuple(str(o) for o in rows.object[keep]), rows.distance_mm[keep],
                                        rows.body_xyz_mm[keep], rows.object_xyz_mm[keep],
                                        None if status is None else status[keep])
    return out


@dataclass(frozen=True)
class Results:
    """A results folder (``folder``): ``poses`` from ``poses.csv`` (required) and, when present,
    ``camera_poses`` from ``cameras.csv`` (both dicts name -> ``mdh_core.io.tables.PoseTrack``)
    and ``distances`` from ``distances.csv`` (dict body -> :class:`DistanceSeries`)."""

    folder: Path
    poses: dict
    camera_poses: dict = field(default_factory=dict)
    distances: dict = field(default_factory=dict)


def load_results(folder):
    """Read ``poses.csv`` and, when present, ``cameras.csv`` and ``distances.csv``."""
    folder = Path(folder)
    if not folder.is_dir():
        raise MdhInputError(f"{folder}: results folder not found")
    tables = _deps.tables
    poses = tables.read_poses(folder / "poses.csv")
    cams = tables.read_camera_poses(folder / "cameras.csv") if (folder / "cameras.csv").is_file() else {}
    dists = {}
    if (folder / "distances.csv").is_file():
        dists = closest_object_per_frame(tables.read_distances(folder / "distances.csv"))
    return Results(folder, poses, cams, dists)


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
    return T[:, :3, 3].copy(), continuous_quats(_deps.transforms.quat_from_matrix(T[:, :3, :3]))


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


def distortion_uv_map(K, dist, image_size):
    """UV map that turns a pinhole render into the distorted camera image (compositor Map UV).

    Output pixel ``(i, j)`` (OpenCV: column i, row j from the top) samples the pinhole render at
    the undistorted position of pixel ``(i, j)`` (``mdh_core.geometry.camera.undistort_points``,
    the full OpenCV model). Blender's UV convention: ``(0, 0)`` is the bottom-left corner of the
    image and ``(1, 1)`` the top-right one, pixel centres at ``(i + 0.5) / W``; image rows are
    stored bottom-up.

    Parameters
    ----------
    K : array-like, shape (3, 3)  px
    dist : array-like, shape (n,)  OpenCV coefficients
    image_size : (width, height)  px

    Returns
    -------
    uv : ndarray, shape (H, W, 2), float32
        Rows bottom-up (Blender's pixel order); ``-1`` where undistortion fails (left empty).
    """
    K = np.asarray(K, dtype=float)
    w, h = int(image_size[0]), int(image_size[1])
    jj, ii = np.mgrid[0:h, 0:w]
    xy = _deps.camera.undistort_points(np.stack([ii, jj], axis=-1).astype(float), K, dist)
    u_ideal, v_ideal = xy[..., 0] * K[0, 0] + K[0, 2], xy[..., 1] * K[1, 1] + K[1, 2]
    uv = np.stack([(u_ideal + 0.5) / w, 1.0 - (v_ideal + 0.5) / h], axis=-1)
    uv[~np.isfinite(uv)] = -1.0
    return uv[::-1].astype(np.float32)
