"""The head's per-vertex distance heat map against brute force and the exact engine (mm).

References: ``trimesh.triangles.closest_point`` over every (vertex, triangle) pair (exact
point-to-surface distance, brute force), and the exact triangle-to-triangle engine
(:func:`mdh_core.distance.engine.compute_distances`, what ``distances.csv`` holds).

Bounds checked (derived in :mod:`mdh_core.distance.heatmap`):
* every value is >= the exact vertex distance and <= it + ``cover_of(value)`` (0.58 mm below
  60 mm); float32 rounding is upwards, so no tolerance below;
* per frame, the smallest vertex value ``m`` satisfies ``d_min <= m <= d_min + e_max + cover(m)``,
  ``e_max`` the head mesh's longest edge, and the vertex holding it lies within ``e_max`` of the
  head's closest point where the surfaces are apart (the contact of a convex head with a torus
  is a single point; where they intersect, along a curve, only the value bound is checked).
"""

import math

import numpy as np
import pytest
import trimesh

from mdh_core.distance.engine import compute_distances
from mdh_core.distance.heatmap import (
    SAMPLE_SPACING_MM,
    TIER_BELOW_MM,
    VertexDistanceField,
    surface_samples,
    vertex_distances,
    vertex_sampling_bound_mm,
)
from mdh_core.errors import MdhInputError
from mdh_core.geometry.transforms import transform_from_rotvec_xyz
from mdh_core.io.vertex_distance import (
    VertexDistances,
    float16_up,
    read_vertex_distances,
    write_vertex_distances,
)
from mdh_core.show.heatscale import (
    HEAT_TICKS_MM,
    heat_bar_distance,
    heat_bar_position,
    heat_rgb,
)

#: float32 products/sums in the brute-force reference vs float64 in the field (mm)
ROUND_MM = 1e-6


def _brute_vertex_distances(points, mesh):
    """(N,) exact distance of each point to the mesh surface (every triangle)."""
    tri = mesh.vertices[mesh.faces]
    out = np.empty(len(points))
    for i, p in enumerate(points):
        cp = trimesh.triangles.closest_point(tri, np.repeat(p[None], len(tri), axis=0))
        out[i] = np.linalg.norm(cp - p, axis=1).min()
    return out


def test_surface_samples_cover_every_surface_point():
    mesh = trimesh.creation.torus(60.0, 12.0, major_sections=24, minor_sections=8)
    s = surface_samples(mesh.vertices, mesh.faces, 2.0)
    pts, _ = trimesh.sample.sample_surface(mesh, 3000, seed=4)
    from scipy.spatial import cKDTree

    d, _ = cKDTree(s).query(pts)
    assert d.max() <= 2.0 / math.sqrt(3.0) + 1e-9
    assert d.max() > 0.3  # the bound is not vacuous: the samples are not the surface itself
    assert len(s) > len(mesh.vertices)


def test_values_bracket_the_brute_force_distance():
    rng = np.random.default_rng(0)
    obj = trimesh.creation.torus(80.0, 15.0, major_sections=32, minor_sections=10)
    field = VertexDistanceField({"rim": obj})
    # points near the rim (fine tier), at mid range and far away on the axis (near ties)
    near = obj.vertices[rng.choice(len(obj.vertices), 40)] + rng.normal(0, 8.0, (40, 3))
    mid = rng.normal(0, 1, (30, 3)) * [60, 60, 60] + [0, 0, 90]
    far = np.c_[rng.normal(0, 5, (20, 2)), rng.uniform(200, 400, 20)]
    pts = np.concatenate([near, mid, far])
    got = field.query(pts, np.eye(4)).astype(float)
    ref = _brute_vertex_distances(pts, obj)
    assert np.all(got >= ref - ROUND_MM)
    assert np.all(got <= ref + field.cover_of(got) + ROUND_MM)
    fine = got < field.tier_mm[0]
    assert fine.sum() >= 30 and (~fine).sum() >= 20
    assert np.all(got[fine] - ref[fine] <= SAMPLE_SPACING_MM / math.sqrt(3.0) + ROUND_MM)


def test_body_side_coherence_keeps_the_bracket_and_is_used():
    """A dense cloud far from the rim (most points take their cube's value plus the gap) and one
    reaching into the fine tier: values bracket the brute force (trimesh) by :meth:`cover_of`."""
    rng = np.random.default_rng(1)
    obj = trimesh.creation.torus(80.0, 15.0, major_sections=32, minor_sections=10)
    field = VertexDistanceField({"rim": obj})
    far = rng.normal(0, 1, (600, 3)) * 3.0 + [0.0, 0.0, 360.0]  # dense: many points per 3 mm cube
    across = np.c_[np.full(300, 80.0), np.zeros(300), np.linspace(20.0, 340.0, 300)] + rng.normal(0, 0.5, (300, 3))
    pts = np.concatenate([far, across])
    got = field.query(pts, np.eye(4)).astype(float)
    ref = _brute_vertex_distances(pts, obj)
    assert np.all(got >= ref - ROUND_MM)
    assert np.all(got <= ref + field.cover_of(got) + ROUND_MM)
    assert field.cover_of(1000.0) == pytest.approx(0.5774 + 12 * math.sqrt(3) + 6 * math.sqrt(3), abs=1e-3)
    # the coherence is used: without it the far values differ (each point asked itself)
    field.coherence_cell_mm = 0.0
    plain = field.query(pts, np.eye(4)).astype(float)
    assert np.any(np.abs(got - plain) > 0.1) and np.all(plain[got < TIER_BELOW_MM[0]] == got[got < TIER_BELOW_MM[0]])


@pytest.fixture(scope="module")
def approach():
    """A small head sweeping past a rim, to contact and beyond (12 poses), with exact distances."""
    head = trimesh.creation.icosphere(subdivisions=3, radius=70.0)
    head = trimesh.Trimesh(head.vertices * [1.0, 0.85, 1.1], head.faces, process=False)
    rim = trimesh.creation.torus(150.0, 14.0, major_sections=64, minor_sections=16)
    # head centre moves from far above the rim's tube towards it, ending slightly inside (0 mm)
    centres = np.c_[np.full(12, 150.0), np.linspace(-40, 10, 12), np.linspace(330, 80, 12)]
    T = np.stack([transform_from_rotvec_xyz([0.05 * k, -0.03 * k, 0.02], c) for k, c in enumerate(centres)])
    rows = compute_distances(head, {"rim": rim}, np.arange(12), T, workers=1)
    d = vertex_distances(head, {"rim": rim}, T, workers=1)
    return head, rim, T, rows, d


def test_nearest_coloured_vertex_agrees_with_the_exact_minimum(approach):
    head, rim, T, rows, d = approach
    e_max = float(head.edges_unique_length.max())
    field = VertexDistanceField({"rim": rim})
    bound = vertex_sampling_bound_mm(head.vertices, head.faces)
    assert bound == pytest.approx(e_max + SAMPLE_SPACING_MM / math.sqrt(3.0))
    assert rows.distance_mm.min() == 0.0 and rows.distance_mm.max() > 150.0  # contact and far
    for f in range(len(T)):
        m, i = float(d[f].min()), int(np.argmin(d[f]))
        d_min = rows.distance_mm[f]
        assert m >= d_min - ROUND_MM, f"frame {f}: vertex value {m} below the exact minimum {d_min}"
        assert m <= d_min + e_max + float(field.cover_of(m)) + ROUND_MM, f"frame {f}"
        if d_min > 0:  # intersecting surfaces meet along a curve: no single closest point there
            v_car = T[f, :3, :3] @ head.vertices[i] + T[f, :3, 3]
            assert np.linalg.norm(v_car - rows.body_xyz_mm[f]) <= e_max + 1e-9, f"frame {f}"


def test_file_round_trip_never_rounds_down(tmp_path, approach):
    head, d = approach[0], approach[4]
    vd = VertexDistances("head", np.arange(12)[::-1].copy(), np.arange(12)[::-1] * 1.0, d[::-1],
                         head.vertices, np.array([0.5, 5.0]), np.array([60.0]))
    path = write_vertex_distances(tmp_path / "head_vertex_distance.npz", vd)
    back = read_vertex_distances(path)
    assert back.body == "head" and list(back.frame) == list(range(12))
    assert back.distance_mm.dtype == np.float16
    stored = back.distance_mm.astype(np.float64)
    assert np.all(stored >= d) and np.all(stored - d <= np.abs(d) * 2.0 ** -10 + 1e-7)
    assert np.array_equal(back.at_frame(5), stored[5].astype(np.float32)) and back.at_frame(99) is None
    assert back.cover_of([10.0, 70.0]).tolist() == [0.5, 5.0]
    x = np.array([1e-3, 0.1, 3.3333, 99.99, 512.3])
    assert np.all(float16_up(x).astype(float) >= x)


def test_bad_vertex_distance_files(tmp_path):
    with pytest.raises(MdhInputError, match="not found"):
        read_vertex_distances(tmp_path / "nope.npz")
    bad = tmp_path / "bad.npz"
    np.savez(bad, frame=np.arange(3))
    with pytest.raises(MdhInputError, match="missing"):
        read_vertex_distances(bad)
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip")
    with pytest.raises(MdhInputError, match="cannot read"):
        read_vertex_distances(junk)
    with pytest.raises(MdhInputError, match="no objects"):
        VertexDistanceField({})


def test_colour_scale_fixed_points():
    rgb = heat_rgb([0.0, 5.0, 10.0, 250.0, 500.0, np.nan])
    assert rgb[0, 0] > 0.7 and rgb[0, 2] < 0.1 and np.allclose(rgb[1], rgb[0], atol=0.05)  # red under 10 mm
    assert rgb[3, 2] > rgb[3, 0] and np.allclose(rgb[3], rgb[4])  # blue from 250 mm on
    assert np.allclose(rgb[5], 0.5)
    # structure up to 250 mm: every 50 mm step from 100 mm on is a visibly different colour
    steps = heat_rgb([100.0, 150.0, 200.0, 250.0])
    assert np.all(np.linalg.norm(np.diff(steps, axis=0), axis=1) > 0.15)
    # the colour bar gives each tick interval the same height, and its inverse is exact
    pos = heat_bar_position(HEAT_TICKS_MM)
    assert np.allclose(np.diff(pos), 1.0 / (len(HEAT_TICKS_MM) - 1)) and pos[0] == 0.0 and pos[-1] == 1.0
    d = np.array([3.0, 17.0, 60.0, 120.0, 249.0])
    assert np.allclose(heat_bar_distance(heat_bar_position(d)), d)


def test_software_animation_colours_the_contact_red(approach):
    from mdh_core.show.heat import render_heat_frames

    head, rim, T, rows, d = approach
    frames = []
    closest = [("rim", rows.distance_mm[f], rows.body_xyz_mm[f], rows.object_xyz_mm[f]) for f in range(len(T))]
    render_heat_frames(head.vertices, head.faces, {"rim": (rim.vertices, rim.faces)}, T[[0, 11]], d[[0, 11]],
                       np.array([0.0, 11.0]), [closest[0], closest[11]], (rows.time_ms * 0 + np.arange(12), rows.distance_mm),
                       size_wh=(200, 160), frame_callback=frames.append)
    assert len(frames) == 2 and frames[0].shape == (160, 200, 3)

    def red_px(img):  # BGR: strong red, little green/blue, in the 3-D view (left of the colour bar)
        v = img[: int(160 * 0.7), :140].astype(int)
        return int(((v[..., 2] > 150) & (v[..., 1] < 90) & (v[..., 0] < 90)).sum())

    assert red_px(frames[0]) == 0  # far: no vertex under 25 mm
    assert red_px(frames[1]) > 5   # contact: the touching part of the head is red



def test_incremental_heat_animation_equals_painting_everything():
    """The heat GIF's incremental drawing (car parts painted once) gives the pixels of painting
    every triangle every frame, with car parts behind, around and in front of the head."""
    from mdh_core.show.heat import render_heat_frames

    head = trimesh.creation.icosphere(subdivisions=3, radius=80)
    ring = trimesh.creation.annulus(r_min=120, r_max=160, height=30)
    plate = trimesh.creation.box(extents=(20, 400, 400))
    plate.apply_translation((-250, 0, 0))
    objects = {"ring": (np.asarray(ring.vertices), np.asarray(ring.faces)),
               "plate": (np.asarray(plate.vertices), np.asarray(plate.faces))}
    xs = np.linspace(-150, 150, 5)
    T = np.stack([transform_from_rotvec_xyz([0.0, 0.0, 0.1 * k], [x, 10.0 * k, 0.0]) for k, x in enumerate(xs)])
    values = np.stack([np.linspace(0.0, 40.0 + 5 * k, len(head.vertices)) for k in range(len(T))])
    values[2] = np.nan                                     # a frame without distances: grey head
    closest = [("ring", 50.0, np.array([x, 0, 0]), np.array([x + 50, 0, 0])) for x in xs]
    closest[3] = None
    curve = (np.arange(len(T), dtype=float), np.full(len(T), 50.0))
    frames = {True: [], False: []}
    for inc in (True, False):
        render_heat_frames(head.vertices, head.faces, objects, T, values, np.arange(len(T), dtype=float), closest,
                           curve, size_wh=(200, 160), frame_callback=frames[inc].append, incremental=inc)
    assert len(frames[True]) == len(frames[False]) == len(T)
    for a, b in zip(frames[True], frames[False]):
        np.testing.assert_array_equal(a, b)
    assert len({f.tobytes() for f in frames[True]}) == len(T)         # the head moves

def test_mdh_heatmap_verb(tmp_path, capsys):
    import json
    import shutil

    from mdh_core.cli import main
    from mdh_core.io.mesh import load_mesh_mm
    from mdh_core.io.tables import read_poses
    from synthetic.fastcase import SynthSpec, make_case

    case = make_case(SynthSpec(n_frames=3, n_cameras=1, image_size=(240, 200), focal_px=330.0), tmp_path / "case")
    res = tmp_path / "res"
    res.mkdir()
    shutil.copy(tmp_path / "case" / "truth" / "poses.csv", res / "poses.csv")
    assert main(["heatmap", str(res)]) == 2  # no summary.json naming the case: one line, exit 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "summary.json" in err[0]
    (res / "summary.json").write_text(json.dumps({"case": str(case)}))
    assert main(["heatmap", str(res)]) == 0
    vd = read_vertex_distances(res / "head_vertex_distance.npz")
    head = load_mesh_mm(tmp_path / "case" / "meshes" / "head.ply")
    wheel = load_mesh_mm(tmp_path / "case" / "meshes" / "steering_wheel.stl")
    T = read_poses(res / "poses.csv")["head"].T_car_from_body
    got = vd.distance_mm.astype(float)
    assert got.shape == (3, len(head.vertices)) and np.allclose(vd.vertices_mm, head.vertices, atol=1e-4)
    some = np.arange(0, len(head.vertices), len(head.vertices) // 12)  # brute force on a few vertices
    for f in range(3):
        ref = _brute_vertex_distances(head.vertices[some] @ T[f, :3, :3].T + T[f, :3, 3], wheel)
        g = got[f, some]
        assert np.all(g >= ref - ROUND_MM)
        assert np.all(g <= ref + vd.cover_of(g) + g * 2.0 ** -10 + ROUND_MM)

    # mdh run's sampled file: one vertex per 4 mm cube, 2 mm car samples; each vertex within the cube's
    # diagonal of a measured one (the distance is 1-Lipschitz), so below it by at most that diagonal
    # and above it by at most the file's (grown) cover; the frame minimum never below the exact one.
    from mdh_core.distance.engine import compute_distances
    from mdh_core.pipeline.heatmap import (
        RUN_VERTEX_CELL_MM,
        ensure_full_heatmap,
        write_run_heatmap,
    )

    full = got
    poses = read_poses(res / "poses.csv")
    write_run_heatmap(res, load_case_for(case), poses)
    sv = read_vertex_distances(res / "head_vertex_distance.npz")
    diag = RUN_VERTEX_CELL_MM * math.sqrt(3.0)
    assert sv.vertex_cell_mm == RUN_VERTEX_CELL_MM and list(sv.frame) == [0, 1, 2]
    exact = compute_distances(head, {"steering_wheel": wheel}, np.arange(3), T, workers=1).distance_mm
    s = sv.distance_mm.astype(float)
    assert len(np.unique(s[0])) < len(head.vertices) / 3          # really sampled: cubes share values
    for f in range(3):
        assert s[f].min() >= exact[f] - ROUND_MM
        ref = _brute_vertex_distances(head.vertices[some] @ T[f, :3, :3].T + T[f, :3, 3], wheel)
        g = s[f, some]
        assert np.all(g >= ref - diag - ROUND_MM)
        assert np.all(g <= ref + sv.cover_of(g) + g * 2.0 ** -10 + ROUND_MM)
    # the Blender review needs every vertex: a sampled file is measured again, once, then kept
    said = []
    ensure_full_heatmap(res, log=said.append)
    assert len(said) == 1 and "sampled" in said[0]
    again = read_vertex_distances(res / "head_vertex_distance.npz")
    assert again.vertex_cell_mm == 0 and np.array_equal(again.distance_mm.astype(float), full)
    ensure_full_heatmap(res, log=said.append)
    assert len(said) == 1


def load_case_for(case_path):
    from mdh_core.io.case import load_case

    return load_case(case_path, need_meshes=True)
