"""Exact mesh-mesh distance engine against brute force and analytic answers (mm)."""


import numpy as np
import pytest
import trimesh

from mdh_core.distance.brute import closest_points_segments, distance_brute_force, vertex_distance_brute_force
from mdh_core.distance.engine import DistanceEngine, available_backends, compute_distances
from mdh_core.pipeline.commands import distance_command
from mdh_core.errors import MdhInputError
from mdh_core.geometry.transforms import transform_from_rotvec_xyz

BACKENDS = available_backends()
#: engine vs brute force on the same triangles: both exact, only round-off differs (mm)
EXACT_TOL_MM = 1e-9
#: a returned closest point lies on its surface to this (mm)
ON_SURFACE_TOL_MM = 1e-7


def _moved(mesh, T):
    return trimesh.transform_points(mesh.vertices, T)


def _dist_to_mesh(pt, vertices, faces):
    return vertex_distance_brute_force(np.asarray(pt)[None], vertices, faces)[0]


def _check_result(res, body, T, obj, d_ref):
    d, p_body, p_obj = res
    assert d == pytest.approx(d_ref, abs=EXACT_TOL_MM)
    assert np.linalg.norm(p_body - p_obj) == pytest.approx(d, abs=1e-7)
    assert _dist_to_mesh(p_body, _moved(body, T), body.faces) < ON_SURFACE_TOL_MM
    assert _dist_to_mesh(p_obj, obj.vertices, obj.faces) < ON_SURFACE_TOL_MM


def test_backends_available():
    assert BACKENDS, "neither coal nor python-fcl is importable"


# ----------------------------------------------------------------------------- brute force itself
def test_segment_closest_points_match_dense_sampling():
    rng = np.random.default_rng(1)
    p1, q1, p2, q2 = (rng.normal(size=(100, 3)) * 10 for _ in range(4))
    q2[:20] = p2[:20] + (q1[:20] - p1[:20]) * 0.7   # parallel pairs
    q1[20:30] = p1[20:30]                            # degenerate (point) segments
    c1, c2 = closest_points_segments(p1, q1, p2, q2)
    d = np.linalg.norm(c1 - c2, axis=1)
    s = np.linspace(0, 1, 201)
    a = p1[:, None] + (q1 - p1)[:, None] * s[None, :, None]
    b = p2[:, None] + (q2 - p2)[:, None] * s[None, :, None]
    dense = np.linalg.norm(a[:, :, None] - b[:, None, :], axis=3).min(axis=(1, 2))
    step = np.maximum(np.linalg.norm(q1 - p1, axis=1), np.linalg.norm(q2 - p2, axis=1)) / 200
    assert np.all(d <= dense + 1e-12)          # an exact minimum is never above a sample
    assert np.all(dense - d <= step)           # and the samples come within one step of it


def test_triangle_pair_brute_force_matches_dense_sampling():
    rng = np.random.default_rng(2)
    u, v = np.meshgrid(np.linspace(0, 1, 61), np.linspace(0, 1, 61))
    keep = u + v <= 1
    bary = np.column_stack([1 - u[keep] - v[keep], u[keep], v[keep]])
    for _ in range(20):
        ta, tb = rng.normal(size=(3, 3)) * 10, rng.normal(size=(3, 3)) * 10 + rng.normal(size=3) * 8
        d, pa, pb = distance_brute_force(ta, [[0, 1, 2]], tb, [[0, 1, 2]])
        sa, sb = bary @ ta, bary @ tb
        dense = np.linalg.norm(sa[:, None] - sb[None], axis=2).min()
        step = max(np.ptp(ta, axis=0).max(), np.ptp(tb, axis=0).max()) * 2 / 60
        assert d <= dense + 1e-12 and dense - d <= step
        assert np.linalg.norm(pa - pb) == pytest.approx(d, abs=1e-12)


# ----------------------------------------------------------------------------- engine vs brute force
@pytest.mark.parametrize("backend", BACKENDS)
def test_engine_matches_brute_force_random_poses(backend):
    rng = np.random.default_rng(3)
    body = trimesh.creation.icosphere(subdivisions=1, radius=30.0)
    offset = np.array([1500.0, -700.0, 400.0])  # far from the origin: points must be in car
    obj = trimesh.creation.torus(60.0, 15.0, major_sections=16, minor_sections=8)
    obj.apply_translation(offset)
    engine = DistanceEngine(body, {"rim": obj}, backend=backend)
    n_touch = 0
    for _ in range(12):
        T = transform_from_rotvec_xyz(rng.normal(size=3), offset + rng.normal(size=3) * [60, 60, 40])
        d_ref = distance_brute_force(_moved(body, T), body.faces, obj.vertices, obj.faces)[0]
        res = engine.query(T)["rim"]
        _check_result(res, body, T, obj, d_ref)
        n_touch += d_ref == 0
    assert 0 < n_touch < 12  # both separated and intersecting poses were exercised


@pytest.mark.parametrize("backend", BACKENDS)
def test_interpenetration_reports_zero_never_positive(backend):
    body = trimesh.creation.icosphere(subdivisions=2, radius=25.0)
    obj = trimesh.creation.box((60.0, 60.0, 20.0))
    engine = DistanceEngine(body, {"box": obj}, backend=backend)
    for z in (30.0, 20.0, 10.0, 0.0):  # sphere sinking into the box: 0 from z < 35
        T = transform_from_rotvec_xyz([0.1, 0.2, 0.3], [5.0, -3.0, z])
        d, p_body, p_obj = engine.query(T)["box"]
        assert d == 0.0
        np.testing.assert_array_equal(p_body, p_obj)
        assert _dist_to_mesh(p_body, _moved(body, T), body.faces) < ON_SURFACE_TOL_MM
        assert _dist_to_mesh(p_obj, obj.vertices, obj.faces) < ON_SURFACE_TOL_MM


# ----------------------------------------------------------------------------- analytic cases
@pytest.mark.parametrize("backend", BACKENDS)
def test_sphere_plane(backend):
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=50.0)
    plane = trimesh.Trimesh([[-500, -500, 0], [500, -500, 0], [500, 500, 0], [-500, 500, 0]],
                            [[0, 1, 2], [0, 2, 3]])
    engine = DistanceEngine(sphere, {"floor": plane}, backend=backend)
    T = transform_from_rotvec_xyz([0.3, -0.2, 0.5], [10.0, 20.0, 62.5])
    d, p_body, p_obj = engine.query(T)["floor"]
    # a convex polyhedron above a plane: the distance is its lowest vertex's height
    z_lowest = _moved(sphere, T)[:, 2].min()
    assert d == pytest.approx(z_lowest, abs=EXACT_TOL_MM)
    assert p_obj[2] == pytest.approx(0.0, abs=EXACT_TOL_MM) and p_body[2] == pytest.approx(z_lowest)
    # and the true sphere's 12.5 mm, within the chord sagitta of the tessellation
    edge = np.max(sphere.edges_unique_length)
    assert 12.5 <= d <= 12.5 + 50.0 * (1 - np.cos(edge / 50.0)) + 1e-9


@pytest.mark.parametrize("backend", BACKENDS)
def test_box_box(backend):
    body = trimesh.creation.box((40.0, 40.0, 40.0))
    obj = trimesh.creation.box((20.0, 20.0, 20.0))
    engine = DistanceEngine(body, {"box": obj}, backend=backend)
    # axis aligned: gaps 20 mm in x, 5 mm in y, overlap in z
    d = engine.query(transform_from_rotvec_xyz([0, 0, 0], [50.0, 35.0, 5.0]))["box"][0]
    assert d == pytest.approx(np.hypot(20.0, 5.0), abs=EXACT_TOL_MM)
    # rotated 45 deg about z: a vertical edge 3 mm from the face x = 10
    T = transform_from_rotvec_xyz([0, 0, np.pi / 4], [10.0 + 20.0 * np.sqrt(2) + 3.0, 0.0, 4.0])
    d, p_body, p_obj = engine.query(T)["box"]
    assert d == pytest.approx(3.0, abs=EXACT_TOL_MM)
    assert p_obj[0] == pytest.approx(10.0) and p_body[0] == pytest.approx(13.0)


@pytest.mark.parametrize("backend", BACKENDS)
def test_torus_point(backend):
    R, r, n_major, n_minor = 100.0, 20.0, 128, 64
    torus = trimesh.creation.torus(R, r, major_sections=n_major, minor_sections=n_minor)
    eps = 1e-4  # the "point": a triangle 0.1 um wide
    point = trimesh.Trimesh([[0, 0, 0], [eps, 0, 0], [0, eps, 0]], [[0, 1, 2]])
    engine = DistanceEngine(point, {"torus": torus}, backend=backend)
    sagitta = r * (1 - np.cos(np.pi / n_minor)) + (R + r) * (1 - np.cos(np.pi / n_major))
    for z in (0.0, 30.0, 75.0):
        T = transform_from_rotvec_xyz([0, 0, 0], [0.0, 0.0, z])
        d = engine.query(T)["torus"][0]
        assert abs(d - (np.hypot(R, z) - r)) <= sagitta + eps  # the smooth torus
        d_ref = distance_brute_force(_moved(point, T), point.faces, torus.vertices, torus.faces)[0]
        assert d == pytest.approx(d_ref, abs=EXACT_TOL_MM)  # the tessellated torus


# ----------------------------------------------------------------------------- vertex method
def _coarse_case():
    """A 20-face icosahedron (edges ~105 mm) and a spike 2 mm from the middle of one face."""
    body = trimesh.creation.icosphere(subdivisions=0, radius=100.0)
    c, n = body.triangles_center[0], body.face_normals[0]
    u = np.cross(n, [1.0, 0, 0] if abs(n[0]) < 0.9 else [0, 1.0, 0])
    u /= np.linalg.norm(u)
    w = np.cross(n, u)
    tip, base = c + 2.0 * n, c + 40.0 * n
    spike = trimesh.Trimesh([tip, base + 3 * u, base - 1.5 * u + 2.6 * w, base - 1.5 * u - 2.6 * w],
                            [[0, 1, 2], [0, 2, 3], [0, 3, 1], [1, 3, 2]])
    return body, spike


@pytest.mark.parametrize("backend", BACKENDS)
def test_coarse_mesh_vertex_method_is_wrong_exact_is_not(backend):
    body, spike = _coarse_case()
    T = np.eye(4)
    exact = DistanceEngine(body, {"spike": spike}, backend=backend).query(T)["spike"]
    vert = DistanceEngine(body, {"spike": spike}, mode="vertices", backend=backend).query(T)["spike"]
    d_ref = distance_brute_force(body.vertices, body.faces, spike.vertices, spike.faces)[0]
    assert exact[0] == pytest.approx(2.0, abs=1e-9)       # tip to face plane, by construction
    assert abs(exact[0] - d_ref) < 1e-3                   # the bound; in fact ~1e-12
    _check_result(exact, body, T, spike, d_ref)
    assert vert[0] - exact[0] > 10.0                      # the vertex method misses by > 10 mm
    v_ref = vertex_distance_brute_force(body.vertices, spike.vertices, spike.faces)[0]
    assert vert[0] == pytest.approx(v_ref, abs=EXACT_TOL_MM)


@pytest.mark.parametrize("backend", BACKENDS)
def test_vertex_mode_matches_vertex_brute_force(backend):
    rng = np.random.default_rng(4)
    body = trimesh.creation.icosphere(subdivisions=1, radius=30.0)
    obj = trimesh.creation.torus(60.0, 15.0, major_sections=16, minor_sections=8)
    engine = DistanceEngine(body, {"rim": obj}, mode="vertices", backend=backend)
    for _ in range(6):
        T = transform_from_rotvec_xyz(rng.normal(size=3), rng.normal(size=3) * [60, 60, 40])
        d_ref, pv, po = vertex_distance_brute_force(_moved(body, T), obj.vertices, obj.faces)
        d, p_body, p_obj = engine.query(T)["rim"]
        assert d == pytest.approx(d_ref, abs=EXACT_TOL_MM)
        if d_ref > 0:  # the body point is one of the moved vertices
            assert np.min(np.linalg.norm(_moved(body, T) - p_body, axis=1)) < 1e-7


# ----------------------------------------------------------------------------- batch + pipeline
def test_compute_distances_rows_and_progress():
    body = trimesh.creation.box((10.0, 10.0, 10.0))
    objs = {"a": trimesh.creation.box((10.0, 10.0, 10.0)), "b": trimesh.creation.icosphere(1, 5.0)}
    objs["b"].apply_translation([0, 0, -40.0])
    frames = np.array([3, 4, 7])
    T = np.stack([transform_from_rotvec_xyz([0, 0, 0], [20.0 + k, 0, 0]) for k in range(3)])
    seen = []
    rows = compute_distances(body, objs, frames, T, progress=lambda i, n: seen.append((i, n)),
                             time_ms=frames * 0.5, body_name="head")
    assert seen[-1] == (3, 3) and all(a[0] < b[0] for a, b in zip(seen, seen[1:]))
    np.testing.assert_array_equal(rows.frame, [3, 3, 4, 4, 7, 7])
    assert list(rows.object) == ["a", "b"] * 3 and set(rows.body) == {"head"}
    np.testing.assert_allclose(rows.distance_mm[::2], [10.0, 11.0, 12.0], atol=EXACT_TOL_MM)
    np.testing.assert_allclose(rows.time_ms, np.repeat(frames * 0.5, 2))


@pytest.mark.parametrize("backend", BACKENDS)
def test_parallel_build_and_queries_equal_serial(backend, monkeypatch):
    import mdh_core.distance.engine as dist
    monkeypatch.setattr(dist, "PARALLEL_BUILD_MIN_TRIANGLES", 0)
    rng = np.random.default_rng(5)
    body = trimesh.creation.icosphere(subdivisions=2, radius=30.0)
    objs = {"rim": trimesh.creation.torus(60.0, 15.0, major_sections=24, minor_sections=8),
            "box": trimesh.creation.box((20.0, 30.0, 40.0))}
    frames = np.arange(dist.PARALLEL_MIN_FRAMES + 37)
    T = np.stack([transform_from_rotvec_xyz(rng.normal(size=3), rng.normal(size=3) * 50) for _ in frames])
    seen = []
    par = compute_distances(body, objs, frames, T, workers=2, backend=backend, progress=lambda i, n: seen.append(i))
    ser = compute_distances(body, objs, frames, T, workers=1, backend=backend)
    np.testing.assert_array_equal(par.distance_mm, ser.distance_mm)
    np.testing.assert_array_equal(par.body_xyz_mm, ser.body_xyz_mm)
    np.testing.assert_array_equal(par.object, ser.object)
    assert seen[-1] == len(frames) and seen == sorted(seen)
    # one pose checked against the brute force, the rest follow from serial == parallel
    k = int(np.argmin(ser.distance_mm[::2]))
    d_ref = distance_brute_force(_moved(body, T[k]), body.faces, objs["rim"].vertices, objs["rim"].faces)[0]
    assert par.distance_mm[2 * k] == pytest.approx(d_ref, abs=EXACT_TOL_MM)


def test_bvh_hand_over_folder(monkeypatch, tmp_path):
    """BVHs go through /dev/shm when it has room, else through the default temporary folder;
    the parallel build gives the same distances either way."""
    import tempfile

    if "coal" not in BACKENDS:
        pytest.skip("the parallel BVH build and its hand-over folder are coal's: coal (extra [coal]) is not installed")

    import mdh_core.distance.engine as dist
    if dist.os.access("/dev/shm", dist.os.W_OK):
        assert dist.bvh_scratch_dir(1000) == "/dev/shm"
        assert dist.bvh_scratch_dir(10**15) is None          # more than it can hold
    monkeypatch.setattr(dist, "SHM_DIR", str(tmp_path / "no_such_folder"))
    assert dist.bvh_scratch_dir(1000) is None
    monkeypatch.setattr(dist, "PARALLEL_BUILD_MIN_TRIANGLES", 0)
    used = []
    real = tempfile.TemporaryDirectory
    monkeypatch.setattr(dist.tempfile, "TemporaryDirectory", lambda **kw: (used.append(kw.get("dir")), real(**kw))[1])
    body = trimesh.creation.icosphere(subdivisions=2, radius=30.0)
    objs = {"box": trimesh.creation.box((20.0, 30.0, 40.0)), "rim": trimesh.creation.torus(60.0, 15.0)}
    T = transform_from_rotvec_xyz([0.2, 0.1, 0.0], [0.0, 0.0, 70.0])
    par = DistanceEngine(body, objs, workers=2).query(T)
    ser = DistanceEngine(body, objs, workers=1).query(T)
    assert used == [None]                                  # built in parallel, handed over via /tmp
    for name in objs:
        assert par[name][0] == ser[name][0]


@pytest.mark.parametrize("failure", ["cannot_start", "worker_dies"])
def test_parallel_falls_back_when_workers_fail(failure, monkeypatch):
    import mdh_core.distance.engine as dist
    if failure == "cannot_start":
        monkeypatch.setattr(dist, "_start", lambda process: False)
    else:
        monkeypatch.setattr(dist, "_query_worker", lambda engine, T, chunks, conn: conn.close())
    monkeypatch.setattr(dist, "PARALLEL_BUILD_MIN_TRIANGLES", 0)
    body = trimesh.creation.icosphere(subdivisions=1, radius=30.0)
    objs = {"box": trimesh.creation.box((20.0, 30.0, 40.0)), "ball": trimesh.creation.icosphere(1, 10.0)}
    frames = np.arange(dist.PARALLEL_MIN_FRAMES)
    T = np.stack([transform_from_rotvec_xyz([0.0, 0.0, 0.01 * f], [60.0 + 0.1 * f, 0.0, 0.0]) for f in frames])
    rows = compute_distances(body, objs, frames, T, workers=2)
    ref = compute_distances(body, objs, frames, T, workers=1)
    np.testing.assert_array_equal(rows.distance_mm, ref.distance_mm)
    assert np.all(np.isfinite(rows.distance_mm))


def test_bad_inputs():
    box = trimesh.creation.box((10.0, 10.0, 10.0))
    with pytest.raises(MdhInputError, match="mode"):
        DistanceEngine(box, {"a": box}, mode="vertex")
    with pytest.raises(MdhInputError, match="no objects"):
        DistanceEngine(box, {})
    with pytest.raises(MdhInputError, match="T_car_from_body"):
        DistanceEngine(box, {"a": box}).query(np.eye(3))
    with pytest.raises(MdhInputError, match="shape"):
        compute_distances(box, {"a": box}, [0, 1], np.stack([np.eye(4)]))
    bad = np.stack([np.eye(4)] * 3)
    bad[2, :3, :3] *= 2.0  # not a rotation
    with pytest.raises(MdhInputError, match="frame 12"):
        compute_distances(box, {"a": box}, [10, 11, 12], bad)


def test_morton_order_is_a_permutation_and_changes_no_distance():
    from mdh_core.distance.engine import faces_in_morton_order, spread_bits_10

    x = np.arange(1024)
    y = spread_bits_10(x).astype(np.int64)
    for i in range(10):  # bit i of x lands on bit 3i
        np.testing.assert_array_equal((y >> (3 * i)) & 1, (x >> i) & 1)
    rng = np.random.default_rng(0)
    body = trimesh.creation.icosphere(subdivisions=2, radius=30.0)
    shuffled = trimesh.Trimesh(body.vertices, body.faces[rng.permutation(len(body.faces))], process=False)
    f = faces_in_morton_order(np.asarray(shuffled.vertices), np.asarray(shuffled.faces))
    assert sorted(map(tuple, f)) == sorted(map(tuple, shuffled.faces))
    p = np.asarray(shuffled.vertices)[f[:, 0]]
    jumps_sorted = np.linalg.norm(np.diff(p, axis=0), axis=1).mean()
    jumps_shuffled = np.linalg.norm(np.diff(np.asarray(shuffled.vertices)[shuffled.faces[:, 0]], axis=0), axis=1).mean()
    assert jumps_sorted < 0.3 * jumps_shuffled  # consecutive faces are neighbours in space
    obj = trimesh.creation.box((80.0, 80.0, 10.0))
    engine = DistanceEngine(shuffled, {"box": obj})
    for z in (60.0, 45.0, 20.0):
        T = transform_from_rotvec_xyz([0.3, -0.2, 0.1], [3.0, 4.0, z])
        d_ref = distance_brute_force(_moved(shuffled, T), shuffled.faces, obj.vertices, obj.faces)[0]
        _check_result(engine.query(T)["box"], shuffled, T, obj, d_ref)


def test_distance_path_imports_stay_light():
    """``mdh distance`` starts its graph process before the heavy imports; importing the CLI,
    the engine and the CFC module must not pull in trimesh, matplotlib or scipy.signal."""
    import subprocess
    import sys
    code = ("import sys, mdh_core.cli, mdh_core.distance.engine, mdh_core.crashlab.cfc, mdh_core.show.plotproc\n"
            "heavy = [m for m in ('trimesh', 'matplotlib', 'scipy.signal') if m in sys.modules]\n"
            "print(','.join(heavy))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


def _write_case(tmp_path, body, obj):
    from synthetic.casefile import write_mesh_case
    frames = np.array([0, 1, 2, 5, 6])  # 3 and 4 missing
    T = np.stack([transform_from_rotvec_xyz([0.0, 0.1 * f, 0.0], [0.0, 0.0, 120.0 - 8.0 * f]) for f in frames])
    write_mesh_case(tmp_path, body, {"wheel": obj}, frames, T, fps=2000.0, first_frame_time_ms=-10.0)
    return frames, T


def test_distance_command_writes_contract_files(tmp_path):
    from mdh_core.io.tables import read_distances
    body = trimesh.creation.icosphere(subdivisions=1, radius=60.0)
    obj = trimesh.creation.torus(150.0, 15.0, major_sections=24, minor_sections=8)
    frames, T = _write_case(tmp_path, body, obj)
    distance_command(tmp_path / "case.toml", tmp_path / "poses.csv", tmp_path / "out")
    rows = read_distances(tmp_path / "out" / "distances.csv")
    np.testing.assert_array_equal(rows.frame, frames)
    np.testing.assert_allclose(rows.time_ms, -10.0 + frames * 1000.0 / 2000.0)
    assert set(rows.body) == {"head"} and set(rows.object) == {"wheel"}
    for i in range(len(frames)):
        d_ref = distance_brute_force(_moved(body, T[i]), body.faces, obj.vertices, obj.faces)[0]
        assert rows.distance_mm[i] == pytest.approx(d_ref, abs=1e-5)  # STL stores float32
        assert np.linalg.norm(rows.body_xyz_mm[i] - rows.object_xyz_mm[i]) == pytest.approx(d_ref, abs=1e-5)
    assert (tmp_path / "out" / "min_distance.png").stat().st_size > 10_000
    distance_command(tmp_path / "case.toml", tmp_path / "poses.csv", tmp_path / "outv", mode="vertices")
    vrows = read_distances(tmp_path / "outv" / "distances.csv")
    assert np.all(vrows.distance_mm >= rows.distance_mm - 1e-9)


def test_mdh_distance_console_command_flushes_before_its_fast_exit(tmp_path):
    """The ``mdh`` console entry ends ``mdh distance`` with os._exit: piped output must still
    arrive whole, the exit codes must stay 0 (done) and 2 (bad input)."""
    import subprocess
    import sys
    body = trimesh.creation.icosphere(subdivisions=1, radius=60.0)
    frames, _ = _write_case(tmp_path, body, trimesh.creation.torus(150.0, 15.0, major_sections=24, minor_sections=8))
    run = [sys.executable, "-c", "import mdh_core.cli as c; c.console_main()", "distance", str(tmp_path / "case.toml")]
    ok = subprocess.run(run + ["--poses", str(tmp_path / "poses.csv"), "--out", str(tmp_path / "out")],
                        capture_output=True, text=True)
    assert ok.returncode == 0, ok.stderr
    assert "head - wheel: minimum" in ok.stdout and ok.stdout.rstrip().endswith("min_distance.png")
    assert {p.name for p in (tmp_path / "out").iterdir()} == {"distances.csv", "min_distance.png"}
    bad = subprocess.run(run + ["--poses", str(tmp_path / "nope.csv"), "--out", str(tmp_path / "out2")],
                         capture_output=True, text=True)
    assert bad.returncode == 2
    assert bad.stderr.strip().splitlines() == [f"mdh: error: {tmp_path / 'nope.csv'}: poses file not found"]
    assert not (tmp_path / "out2").exists()


def test_distance_command_errors(tmp_path):
    body = trimesh.creation.icosphere(subdivisions=1, radius=60.0)
    _write_case(tmp_path, body, trimesh.creation.box((10.0, 10.0, 10.0)))
    (tmp_path / "other.csv").write_text("frame,time_ms,body,qw,qx,qy,qz,x,y,z\n0,0,torso,1,0,0,0,0,0,0\n")
    with pytest.raises(MdhInputError, match="head"):
        distance_command(tmp_path / "case.toml", tmp_path / "other.csv", tmp_path / "out")
    with pytest.raises(MdhInputError, match="mode"):
        distance_command(tmp_path / "case.toml", tmp_path / "poses.csv", tmp_path / "out", mode="fast")
    assert not (tmp_path / "out" / "distances.csv").exists()


def test_distance_progress_bar_counts_frames(monkeypatch):
    """``mdh distance`` shows a bar of frames on a terminal only; the counter adaptor follows
    the engine's (done, total) calls, body after body, and closes each bar when it is full."""
    import tqdm as tqdm_module

    from mdh_core.cli.progress import counter_progress

    assert counter_progress("distances") is None  # pytest's stderr is not a terminal
    bars = []

    class Bar:
        monitor_interval = 10

        def __init__(self, total, **kw):
            self.total, self.n, self.closed = total, 0, False
            bars.append(self)

        def update(self, k):
            self.n += k

        def close(self):
            self.closed = True

    monkeypatch.setattr(tqdm_module, "tqdm", Bar)
    update = counter_progress("distances", force=True)
    for done in (25, 50, 60):
        update(done, 60)
    for done in (10, 20):  # a second body
        update(done, 20)
    assert [(b.total, b.n, b.closed) for b in bars] == [(60, 60, True), (20, 20, True)]
    assert Bar.monitor_interval == 0  # no monitor thread while the engine forks
