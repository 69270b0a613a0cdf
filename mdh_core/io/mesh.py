"""Mesh loading (STL, PLY, OBJ through trimesh) in millimetres, with input checks.

A body's mesh is given in the body's own frame (e.g. ``head``), an object's mesh in ``car``;
both in mm. :func:`load_mesh_mm` refuses empty and non-triangle files, warns when the extent
of the mesh suggests metres or inches, and drops degenerate faces with a count.
"""

import warnings
from pathlib import Path

import numpy as np
import trimesh

from mdh_core.errors import MdhInputError

__all__ = ["MdhUnitsWarning", "MdhMeshWarning", "load_mesh_mm", "mesh_extent_mm", "MESH_SUFFIXES"]

#: File types :func:`load_mesh_mm` reads.
MESH_SUFFIXES = (".stl", ".ply", ".obj")
# --- named tolerances and tuning constants, with their units ---------------------------------
#: A mesh whose largest bounding-box side is below this is probably in metres (mm).
#: (A head is ~200 mm, a steering wheel ~400 mm; in metres they are 0.2 and 0.4.)
METRES_EXTENT_BELOW_MM = 5.0
#: A mesh whose largest side is in [METRES_EXTENT_BELOW_MM, this) is probably in inches (mm).
#: (A head is ~8 in, a steering wheel ~15 in.)
INCHES_EXTENT_BELOW_MM = 40.0
#: A face whose area is at or below this is degenerate and is dropped (mm^2).
DEGENERATE_FACE_AREA_MM2 = 1e-12


class MdhUnitsWarning(UserWarning):
    """The extent of a mesh suggests it is not in millimetres."""


class MdhMeshWarning(UserWarning):
    """A mesh was repaired on loading (degenerate faces dropped)."""


def mesh_extent_mm(mesh):
    """Largest side of the axis-aligned bounding box of ``mesh`` (mm, in the mesh's frame)."""
    v = np.asarray(mesh.vertices)
    return float(np.max(v.max(axis=0) - v.min(axis=0))) if len(v) else 0.0


def _check_units(path, mesh):
    ext = mesh_extent_mm(mesh)
    if ext < METRES_EXTENT_BELOW_MM:
        warnings.warn(
            f"{path}: mesh extent is {ext:.4g} (largest bounding-box side); meshes must be in mm, "
            f"this suggests metres (scale by 1000)", MdhUnitsWarning, stacklevel=3)
    elif ext < INCHES_EXTENT_BELOW_MM:
        warnings.warn(
            f"{path}: mesh extent is {ext:.4g} (largest bounding-box side); meshes must be in mm, "
            f"this suggests inches (scale by 25.4)", MdhUnitsWarning, stacklevel=3)


def _drop_degenerate(path, vertices, faces):
    """Faces with a repeated vertex index or an area <= DEGENERATE_FACE_AREA_MM2 are dropped."""
    v0 = vertices[faces[:, 0]]
    e1 = vertices[faces[:, 1]] - v0
    e2 = vertices[faces[:, 2]] - v0
    # |e1 x e2| by components (np.cross is ~3x slower on (N, 3) arrays)
    area2 = np.sqrt((e1[:, 1] * e2[:, 2] - e1[:, 2] * e2[:, 1]) ** 2 + (e1[:, 2] * e2[:, 0] - e1[:, 0] * e2[:, 2]) ** 2
                    + (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]) ** 2)
    repeated = (faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2]) | (faces[:, 0] == faces[:, 2])
    bad = repeated | (0.5 * area2 <= DEGENERATE_FACE_AREA_MM2)
    n_bad = int(np.count_nonzero(bad))
    if n_bad == len(faces):
        raise MdhInputError(f"{path}: all {n_bad} faces are degenerate (zero area)")
    if n_bad:
        warnings.warn(f"{path}: dropped {n_bad} degenerate (zero-area) faces of {len(faces)}",
                      MdhMeshWarning, stacklevel=3)
        faces = faces[~bad]
    return faces


def _read_single_mesh(path):
    """(vertices, faces) of a one-part STL or PLY file through trimesh's format parser, or
    (None, None) for anything else (OBJ, several parts, no faces).

    ``trimesh.load`` wraps the same parser in a scene, then merges and copies it: 0.12 s of
    overhead for a 250k-triangle STL whose parsing takes 4 ms.
    """
    ext = path.suffix.lower().lstrip(".")
    if ext not in ("stl", "ply"):
        return None, None
    loader = trimesh.exchange.load.mesh_loaders.get(ext)
    if loader is None:
        return None, None
    with open(path, "rb") as fh:
        kwargs = loader(fh, file_type=ext)
    if not isinstance(kwargs, dict) or kwargs.get("faces") is None or kwargs.get("vertices") is None:
        return None, None
    faces = np.asarray(kwargs["faces"])
    if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0 or faces.dtype.kind not in "iu":
        return None, None  # quads, polygons, nothing: trimesh.load triangulates or reports
    return kwargs["vertices"], faces


#: Meshes loaded in this process: (path, mtime_ns, size, name) -> mesh (copies are handed out).
_LOADED = {}


def load_mesh_mm(path, name=None):
    """Load a triangle mesh (STL, PLY or OBJ) whose coordinates are in mm.

    Parameters
    ----------
    path : path-like
        Mesh file. A file holding several parts (an OBJ with groups, a scene) is merged into one.
    name : str, optional
        Stored in ``mesh.metadata["name"]``; default: the file's stem.

    Returns
    -------
    mesh : trimesh.Trimesh
        Vertices (V, 3) float64 in mm, in the file's frame; faces (F, 3). Vertices are not
        merged or reordered (``process=False``), so a loaded STL keeps three vertices per face.

    Raises
    ------
    MdhInputError
        Missing or unreadable file, unsupported suffix, no triangles (a point cloud or lines),
        non-finite coordinates, faces indexing missing vertices, or only degenerate faces.

    Warns
    -----
    MdhUnitsWarning
        The largest bounding-box side suggests metres or inches; the message names the extent.
    MdhMeshWarning
        Degenerate faces were dropped; the message gives their count.
    """
    path = Path(path)
    if not path.is_file():
        raise MdhInputError(f"{path}: mesh file not found")
    st = path.stat()
    key = (str(path.resolve()), st.st_mtime_ns, st.st_size, name)
    if key in _LOADED:
        return _LOADED[key].copy()
    mesh = _load_mesh_mm(path, name)
    if len(_LOADED) >= 16:
        _LOADED.clear()  # a case has a few meshes; a batch moves on to other cases
    _LOADED[key] = mesh
    return mesh.copy()


def _load_mesh_mm(path, name):
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise MdhInputError(f"{path}: unsupported mesh type {path.suffix!r}; use one of {', '.join(MESH_SUFFIXES)}")
    try:
        vertices, faces = _read_single_mesh(path)
        if vertices is None:
            loaded = trimesh.load(str(path), force="mesh", process=False)
            is_mesh = isinstance(loaded, trimesh.Trimesh)
            vertices, faces = getattr(loaded, "vertices", None), getattr(loaded, "faces", None)
        else:
            is_mesh = True
    except Exception as exc:  # trimesh raises many types for broken files
        raise MdhInputError(f"{path}: cannot read mesh ({type(exc).__name__}: {exc})")
    faces = np.asarray(faces if faces is not None else np.zeros((0, 3)), dtype=np.int64)
    vertices = np.asarray(vertices if vertices is not None else np.zeros((0, 3)), dtype=np.float64)
    if not is_mesh or len(faces) == 0:
        raise MdhInputError(f"{path}: no triangles in the file ({len(vertices)} vertices, 0 faces): "
                            f"a triangle mesh is needed, not a point cloud or lines")
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise MdhInputError(f"{path}: faces are not triangles (shape {faces.shape})")
    if not np.all(np.isfinite(vertices)):
        raise MdhInputError(f"{path}: vertex coordinates contain NaN or infinite values")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise MdhInputError(f"{path}: faces index vertices that do not exist ({len(vertices)} vertices)")
    faces = _drop_degenerate(path, vertices, faces)
    mesh = trimesh.Trimesh(vertices, faces, process=False, validate=False)
    mesh.metadata["name"] = name if name is not None else path.stem
    mesh.metadata["file"] = str(path)
    _check_units(path, mesh)
    return mesh
