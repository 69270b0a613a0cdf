"""Mesh loading: formats, units warnings, degenerate faces, bad files."""

import warnings

import numpy as np
import pytest
import trimesh

from mdh_core.errors import MdhInputError
from mdh_core.io.mesh import MdhMeshWarning, MdhUnitsWarning, load_mesh_mm, mesh_extent_mm


def _no_warnings_load(path, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        return load_mesh_mm(path, **kw)


@pytest.mark.parametrize("suffix", [".stl", ".ply", ".obj"])
def test_formats_round_trip_in_mm(tmp_path, suffix):
    box = trimesh.creation.box((200.0, 150.0, 100.0))
    box.apply_translation([10.0, -20.0, 30.0])
    path = tmp_path / f"part{suffix}"
    box.export(path)
    mesh = _no_warnings_load(path)
    assert len(mesh.faces) == 12
    np.testing.assert_allclose(mesh.bounds, box.bounds, atol=1e-4)  # STL is float32: 1e-4 mm
    assert mesh.metadata["name"] == "part"
    assert mesh_extent_mm(mesh) == pytest.approx(200.0, abs=1e-4)
    assert load_mesh_mm(path, name="wheel").metadata["name"] == "wheel"


@pytest.mark.parametrize("size, unit", [((0.2, 0.15, 0.25), "metres"), ((8.0, 6.0, 9.0), "inches")])
def test_extent_warnings_name_the_extent(tmp_path, size, unit):
    path = tmp_path / "head.ply"
    trimesh.creation.box(size).export(path)
    with pytest.warns(MdhUnitsWarning) as rec:
        load_mesh_mm(path)
    msg = str(rec[0].message)
    assert unit in msg and f"{max(size):.4g}" in msg and "head.ply" in msg


def test_degenerate_faces_dropped_with_count(tmp_path):
    v = np.array([[0, 0, 0], [100, 0, 0], [0, 100, 0], [0, 0, 100], [50, 0, 0]], float)
    f = np.array([[0, 1, 2], [0, 2, 3], [0, 1, 4],  # collinear: zero area
                  [1, 1, 2]])                       # repeated index
    path = tmp_path / "deg.ply"
    trimesh.Trimesh(v, f, process=False).export(path)
    with pytest.warns(MdhMeshWarning, match="dropped 2 degenerate"):
        mesh = load_mesh_mm(path)
    np.testing.assert_array_equal(mesh.faces, f[:2])


def test_missing_unsupported_and_empty(tmp_path):
    with pytest.raises(MdhInputError, match="not found"):
        load_mesh_mm(tmp_path / "nope.stl")
    (tmp_path / "part.step").write_text("ISO-10303-21;")
    with pytest.raises(MdhInputError, match="unsupported"):
        load_mesh_mm(tmp_path / "part.step")
    (tmp_path / "empty.obj").write_text("")
    with pytest.raises(MdhInputError, match="empty.obj"):
        load_mesh_mm(tmp_path / "empty.obj")


def test_point_cloud_is_not_a_mesh(tmp_path):
    path = tmp_path / "cloud.ply"
    trimesh.PointCloud(np.random.default_rng(0).normal(size=(50, 3)) * 100).export(path)
    with pytest.raises(MdhInputError, match="no triangles"):
        load_mesh_mm(path)


def test_lines_only_obj_is_not_a_mesh(tmp_path):
    path = tmp_path / "lines.obj"
    path.write_text("v 0 0 0\nv 100 0 0\nv 0 100 0\nl 1 2\nl 2 3\n")
    with pytest.raises(MdhInputError, match="lines.obj"):
        load_mesh_mm(path)


def test_all_degenerate_is_an_error(tmp_path):
    path = tmp_path / "flat.obj"
    path.write_text("v 0 0 0\nv 100 0 0\nv 200 0 0\nf 1 2 3\n")
    with pytest.raises(MdhInputError, match="degenerate"):
        load_mesh_mm(path)


@pytest.mark.parametrize("suffix, encoding", [(".stl", "binary"), (".stl", "ascii"), (".ply", "binary"), (".ply", "ascii")])
def test_fast_single_part_reader_matches_trimesh_load(tmp_path, suffix, encoding):
    """load_mesh_mm parses one-part STL/PLY with trimesh's format parser directly (no scene):
    the vertices and faces must be exactly those of ``trimesh.load``."""
    m = trimesh.creation.icosphere(subdivisions=3, radius=90.0)
    m.apply_translation([5.0, -7.0, 11.0])
    path = tmp_path / f"head{suffix}"
    m.export(path, encoding=encoding) if suffix == ".ply" else path.write_bytes(
        trimesh.exchange.stl.export_stl_ascii(m).encode() if encoding == "ascii" else trimesh.exchange.stl.export_stl(m))
    ref = trimesh.load(str(path), force="mesh", process=False)
    got = _no_warnings_load(path)
    np.testing.assert_array_equal(got.vertices, ref.vertices)
    np.testing.assert_array_equal(got.faces, ref.faces)


def test_multi_solid_ascii_stl_is_merged(tmp_path):
    """Several solids in one ASCII STL take the general path and are merged into one mesh."""
    a = trimesh.creation.box((100.0, 100.0, 100.0))
    b = trimesh.creation.box((100.0, 100.0, 100.0))
    b.apply_translation([300.0, 0.0, 0.0])
    text = "".join(trimesh.exchange.stl.export_stl_ascii(m).replace("solid \n", f"solid s{i}\n", 1)
                   for i, m in enumerate((a, b)))
    path = tmp_path / "two.stl"
    path.write_text(text)
    mesh = _no_warnings_load(path)
    assert len(mesh.faces) == 24
    assert mesh_extent_mm(mesh) == pytest.approx(400.0, abs=1e-4)


def test_quad_ply_is_triangulated_as_by_trimesh_load(tmp_path):
    """A PLY of quads takes the general path (trimesh.load triangulates), not the fast one."""
    v = np.array([[0, 0, 0], [100, 0, 0], [100, 100, 0], [0, 100, 0], [0, 0, 100], [100, 0, 100]], float)
    quads = [[0, 1, 2, 3], [0, 1, 5, 4]]
    text = ("ply\nformat ascii 1.0\nelement vertex 6\nproperty float x\nproperty float y\nproperty float z\n"
            "element face 2\nproperty list uchar int vertex_indices\nend_header\n"
            + "".join(f"{a} {b} {c}\n" for a, b, c in v) + "".join("4 " + " ".join(map(str, q)) + "\n" for q in quads))
    path = tmp_path / "quads.ply"
    path.write_text(text)
    mesh = _no_warnings_load(path)
    ref = trimesh.load(str(path), force="mesh", process=False)
    assert len(mesh.faces) == 4
    np.testing.assert_array_equal(mesh.faces, ref.faces)
