"""``<body>_vertex_distance.npz``: per frame, every body vertex's distance to the nearest car part.

Reader and writer side by side, numpy only (the Blender add-on vendors this module). The file
(``numpy.savez_compressed``) holds:

========================  ==========================  ===============================================
key                       shape, dtype                meaning
========================  ==========================  ===============================================
``frame``                 (F,) int64                  case frames (those of ``poses.csv`` with a pose)
``time_ms``               (F,) float64                their time
``distance_mm``           (F, V) float16              distance of each vertex (mm) to the nearest car
                                                      part, rounded *up* to float16 (never below the
                                                      value computed)
``vertices_mm``           (V, 3) float32              the body mesh's vertices in the body frame
                                                      (mm), in the file's order
``tier_mm``               (K,) float64                ascending value limits of the sampling bound
``cover_mm``              (K+1,) float64              ``cover_mm[k]`` bounds (value - exact distance)
                                                      for values ``v`` with ``k = searchsorted(tier_mm,
                                                      v, 'right')`` (before the float16 rounding);
                                                      default: 0.58 mm below 60 mm, 5.8 mm to 150 mm, 11.0 mm to 250 mm,
                                                      31.8 mm beyond (21.4 without the body-side
                                                      coherence, ``coherence_cell_mm = 0``)
``body``                  () str                      body name
``format``                () str                      ``"mdh-vertex-distance-1"``
``vertex_cell_mm``        () float64, optional        0 (or absent): every vertex measured. Else the
                                                      file is *sampled* (``mdh run``'s, for
                                                      ``animation.gif``): one vertex per cube of this
                                                      size measured, its value given to the cube's
                                                      other vertices, and only the animation's frames
========================  ==========================  ===============================================

The values of a full file are upper bounds (``mdh_core.distance.heatmap``; in a sampled file,
each frame's smallest value still is, and ``cover_mm`` includes the cube's diagonal); float16 rounding is upwards, so
that stays true in the file. float16 keeps 11 significant bits: 0.008 mm steps below 16 mm, 0.06 mm at 100 mm, 0.25 mm at
500 mm. Size before compression: 2 bytes per vertex and frame (10k vertices x 200 frames: 4 MB).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mdh_core.errors import MdhInputError

FORMAT = "mdh-vertex-distance-1"
KEYS = ("frame", "time_ms", "distance_mm", "vertices_mm", "cover_mm", "tier_mm", "body", "format")


def vertex_distance_name(body):
    """File name of a body's vertex distances: ``<body>_vertex_distance.npz``."""
    return f"{body}_vertex_distance.npz"


@dataclass(frozen=True)
class VertexDistances:
    """Per-frame vertex distances of one body (see the module docstring for the fields)."""

    body: str
    frame: np.ndarray
    time_ms: np.ndarray
    distance_mm: np.ndarray
    vertices_mm: np.ndarray
    cover_mm: np.ndarray
    tier_mm: np.ndarray
    #: 0 when every vertex was measured; else the cube size (mm) of the sampled file ``mdh run``
    #: writes (one measured vertex per cube, its value given to the cube's other vertices).
    vertex_cell_mm: float = 0.0

    def cover_of(self, value_mm):
        """Bound (mm) on (value - exact distance) of values of this file (before float16 rounding)."""
        return self.cover_mm[np.searchsorted(self.tier_mm, np.asarray(value_mm, float), side="right")]

    def at_frame(self, frame):
        """(V,) float32 distances of ``frame`` (mm), or None when the file has no such frame."""
        i = int(np.searchsorted(self.frame, frame))
        if i < len(self.frame) and self.frame[i] == frame:
            return self.distance_mm[i].astype(np.float32)
        return None


def float16_up(values_mm):
    """``values_mm`` as float16, rounded towards +inf (never below the input); float16 input is returned as is."""
    if isinstance(values_mm, np.ndarray) and values_mm.dtype == np.float16:
        return values_mm
    v = np.asarray(values_mm, dtype=np.float64)
    h = v.astype(np.float16)
    low = h.astype(np.float64) < v
    h[low] = np.nextafter(h[low], np.float16(np.inf))
    return h


def write_vertex_distances(path, vd):
    """Write :class:`VertexDistances` ``vd`` to ``path`` atomically (compressed npz)."""
    from mdh_core.io.tables import atomic_output_path

    with atomic_output_path(path) as tmp, open(tmp, "wb") as f:
        np.savez_compressed(f, frame=np.asarray(vd.frame, np.int64), time_ms=np.asarray(vd.time_ms, float),
                            distance_mm=float16_up(vd.distance_mm), vertices_mm=np.asarray(vd.vertices_mm, np.float32),
                            cover_mm=np.asarray(vd.cover_mm, np.float64), tier_mm=np.asarray(vd.tier_mm, np.float64),
                            body=np.str_(vd.body), format=np.str_(FORMAT),
                            vertex_cell_mm=np.float64(vd.vertex_cell_mm))
    return Path(path)


def read_vertex_distances(path):
    """Read ``<body>_vertex_distance.npz``.

    Returns
    -------
    VertexDistances
        ``frame`` sorted ascending; ``distance_mm`` (F, V) float16.

    Raises
    ------
    MdhInputError
        Missing or unreadable file, another format, missing keys or inconsistent shapes (one line).
    """
    path = Path(path)
    if not path.is_file():
        raise MdhInputError(f"{path}: vertex distance file not found (mdh heatmap RESULTS writes it)")
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in KEYS if k not in z.files]
            if missing:
                raise MdhInputError(f"{path}: not a vertex distance file (missing {', '.join(missing)})")
            if str(z["format"]) != FORMAT:
                raise MdhInputError(f"{path}: format {str(z['format'])!r}, expected {FORMAT!r}")
            frame, time_ms, d = z["frame"].astype(np.int64), z["time_ms"].astype(float), z["distance_mm"]
            verts, cover, body = z["vertices_mm"], z["cover_mm"].astype(float), str(z["body"])
            tier = z["tier_mm"].astype(float).reshape(-1)
            cell = float(z["vertex_cell_mm"]) if "vertex_cell_mm" in z.files else 0.0
    except (OSError, ValueError) as exc:
        raise MdhInputError(f"{path}: cannot read the vertex distances ({exc})") from None
    if len(cover) != len(tier) + 1:
        raise MdhInputError(f"{path}: cover_mm has {len(cover)} values, expected {len(tier) + 1}")
    if d.ndim != 2 or d.shape[0] != len(frame) or len(time_ms) != len(frame) or verts.shape != (d.shape[1], 3):
        raise MdhInputError(f"{path}: inconsistent shapes (distance_mm {d.shape}, frame {frame.shape}, "
                            f"vertices_mm {verts.shape})")
    order = np.argsort(frame, kind="stable")
    return VertexDistances(body, frame[order], time_ms[order], d[order], verts, cover.reshape(-1), tier, cell)
