"""The Blender add-on's bpy-free layer and its zip build (no bpy needed).

The add-on reads contract files with the contract layer (tested in test_tables_case.py,
test_camera.py, test_transforms.py); here: what data.py adds (references: brute force over the
rows, scipy's Rotation, OpenCV's undistortion), the zip build, and the vendored layer under
numpy 1.26 (the generation Blender bundles).
"""

import ast
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mdh_core.io import tables

from mdh_core.geometry import camera, transforms
from mdh_core.io.case import load_case as core_load_case
from mdh_core.pipeline.commands import distance_command
from mdh_core.errors import MdhInputError
from synthetic.fastcase import SynthSpec, make_case

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "blender_addon"))
from mdh_blender import data  # noqa: E402  (bpy-free: register() imports the bpy modules)

sys.path.insert(0, str(ROOT / "scripts"))
import build_addon  # noqa: E402

TOL = 1e-12


@pytest.fixture(scope="module")
def case_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("addon_data")
    spec = SynthSpec(n_frames=12, n_cameras=2, image_size=(320, 240), focal_px=420.0)
    case = make_case(spec, out / "case")
    res = out / "results"
    res.mkdir()
    shutil.copy(out / "case/truth/cameras.csv", res / "cameras.csv")
    poses = (out / "case/truth/poses.csv").read_text().splitlines()
    (res / "poses.csv").write_text("\n".join(poses[:5] + poses[7:]) + "\n")  # frames 4, 5 missing
    distance_command(case, res / "poses.csv", res)
    return case, res


def test_load_case_is_the_contract_layers_and_needs_meshes(case_dir, tmp_path):
    case, _ = case_dir
    mine, ref = data.load_case(case), core_load_case(case)
    assert type(mine) is type(ref) and mine.fps == ref.fps and set(mine.cameras) == set(ref.cameras)
    assert mine.bodies["head"].mesh == ref.bodies["head"].mesh
    assert mine.objects["steering_wheel"].mesh.is_file()
    moved = tmp_path / "case"
    shutil.copytree(Path(case).parent, moved)
    mesh = core_load_case(moved / Path(case).name).objects["steering_wheel"].mesh
    mesh.unlink()
    with pytest.raises(MdhInputError, match=r"\[objects.steering_wheel\] mesh: mesh not found"):
        data.load_case(moved / Path(case).name)


def test_results_are_the_contract_tables(case_dir):
    _, res = case_dir
    results = data.load_results(res)
    for mine_all, ref_all in ((results.poses, tables.read_poses(res / "poses.csv")),
                              (results.camera_poses, tables.read_camera_poses(res / "cameras.csv"))):
        assert set(mine_all) == set(ref_all)
        for name, mine in mine_all.items():
            assert np.array_equal(mine.frame, ref_all[name].frame)
            assert np.array_equal(mine.T_car_from_body, ref_all[name].T_car_from_body)
    assert 4 not in results.poses["head"].frame


def test_min_distances_match_brute_force_over_rows(case_dir):
    _, res = case_dir
    rows = tables.read_distances(res / "distances.csv")
    mine = data.load_results(res).distances["head"]
    for k, f in enumerate(mine.frame):
        m = (rows.frame == f) & (rows.body == "head")
        j = np.flatnonzero(m)[np.argmin(rows.distance_mm[m])]
        assert mine.distance_mm[k] == rows.distance_mm[j] and mine.object[k] == rows.object[j]
        assert np.array_equal(mine.body_xyz_mm[k], rows.body_xyz_mm[j])
        assert np.array_equal(mine.object_xyz_mm[k], rows.object_xyz_mm[j])
    assert set(mine.frame) == set(rows.frame)
    assert mine.distance_mm[mine.argmin()] == rows.distance_mm[rows.body == "head"].min()


def test_minimum_leaves_rejected_and_filled_frames_out(case_dir):
    """The add-on's minimum follows mdh's rule (mdh_core.distance.minima): a rejected frame is not in
    the series, a filled one is not the minimum while a measured frame exists."""
    _, res = case_dir
    rows = tables.read_distances(res / "distances.csv")
    head = rows.body == "head"
    d = rows.distance_mm.copy()
    f_low = int(rows.frame[head][np.argmax(rows.distance_mm[head])])   # made the lowest of all below
    status = np.full(len(d), "ok", dtype=object)
    for which in ("rejected", "filled"):
        d2 = d.copy()
        d2[head & (rows.frame == f_low)] = -5.0
        st = status.copy()
        st[head & (rows.frame == f_low)] = which
        r2 = tables.DistanceRows(rows.frame, rows.time_ms, rows.body, rows.object, d2, rows.body_xyz_mm,
                                 rows.object_xyz_mm, status=st)
        series = data.closest_object_per_frame(r2)["head"]
        assert (f_low in set(series.frame)) == (which == "filled")
        k = series.argmin()
        true_min = d[head & (rows.frame != f_low)].min()
        assert series.distance_mm[k] == true_min and series.frame[k] != f_low
    # without a status column every frame counts (files written before it existed)
    plain = data.closest_object_per_frame(rows)["head"]
    assert plain.status is None and plain.distance_mm[plain.argmin()] == d[head].min()


def test_continuous_quats_and_loc_quat():
    rv = np.linspace(0, 1, 50)[:, None] * np.array([0.0, 0.0, 2 * np.pi * 0.9])  # passes qw = 0
    T = transforms.transform_from_rotvec_xyz(rv, np.arange(150.0).reshape(50, 3))
    loc, q = data.loc_quat_from_T(T)
    assert np.all(np.sum(q[1:] * q[:-1], axis=1) > 0)  # no sign jumps
    R_ref = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix()  # scipy as the independent reference
    assert np.abs(R_ref - T[:, :3, :3]).max() < 1e-12
    assert np.array_equal(loc, T[:, :3, 3])


def test_scene_fps_and_coverage():
    for fps in (1000.0, 25.0, 29.97, 100000.0, 0.5):
        i, base = data.scene_fps(fps)
        assert 1 <= i <= 32767 and abs(i / base - fps) < 1e-9 * fps
    m = data.frame_coverage([2, 3, 5, 9], 2, 6)
    assert m.tolist() == [True, True, False, True, False]


def test_bad_inputs_raise_one_line(tmp_path):
    bad = tmp_path / "poses.csv"
    for text, msg in (("frame,time_ms,body,qw,qx,qy,qz,x,y,z\n0,0,head,2,0,0,0,0,0,0\n", r"poses.csv: row 2: quaternion norm"),
                      ("frame,body,qw,qx,qy,qz,x,y\n", "missing column"),
                      ("frame,time_ms,body,qw,qx,qy,qz,x,y,z\n0,0,head,1,0,0,0,0,0,abc\n", "row 2: column z is not a number")):
        bad.write_text(text)
        with pytest.raises(MdhInputError, match=msg) as exc:
            data.load_results(tmp_path)
        assert "\n" not in str(exc.value)
    with pytest.raises(MdhInputError, match="results folder not found"):
        data.load_results(tmp_path / "nope")
    toml = tmp_path / "case.toml"
    toml.write_text('fps = -3\n[cameras.a]\ncalibration = "x.json"\n')
    with pytest.raises(MdhInputError, match="fps must be a positive number"):
        data.load_case(toml)
    toml.write_text('fps = 1000\n[cameras.a]\ncalibration = "x.json"\n')
    with pytest.raises(MdhInputError, match="calibration = 'x.json': file not found"):
        data.load_case(toml)


def test_build_zip_vendors_numpy_only_modules(tmp_path):
    z = build_addon.build(tmp_path)
    with zipfile.ZipFile(z) as zf:
        names = set(zf.namelist())
        assert {"blender_manifest.toml", "__init__.py", "operators.py", "panel.py", "scene.py", "data.py"} <= names
        assert not any("__pycache__" in n for n in names)
        for mod in build_addon.VENDORED:
            src = zf.read(f"_vendor/mdh_core/{mod.replace('.', '/')}.py").decode()
            tree = ast.parse(src)
            for node in tree.body:  # module-level imports: stdlib, numpy or a vendored sibling
                if isinstance(node, ast.ImportFrom) and node.level == 0:
                    assert node.module.split(".")[0] in sys.stdlib_module_names | {"numpy", "__future__"}, node.module
                if isinstance(node, ast.ImportFrom) and node.level >= 1:  # relative: resolve to mdh_core.<dotted>
                    base = mod.split(".")[: len(mod.split(".")) - node.level]
                    assert ".".join(base + [node.module]) in build_addon.VENDORED, (mod, node.module)
        # the add-on's own modules never import scipy, cv2, trimesh or mdh_core.<non-vendored>
        for n in names - {"blender_manifest.toml"}:
            if n.endswith(".py"):
                src = zf.read(n).decode()
                for bad in ("import scipy", "import cv2", "import trimesh", "from scipy", "from cv2", "from trimesh"):
                    assert bad not in src, (n, bad)


def test_zip_data_layer_imports_without_scipy_cv2(tmp_path):
    """Extract the zip; import its data layer in a Python where scipy, cv2, trimesh and
    mdh_core cannot be imported: it must use the vendored modules."""
    z = build_addon.build(tmp_path / "dist")
    pkg = tmp_path / "ext" / "mdh_blender"
    with zipfile.ZipFile(z) as zf:
        zf.extractall(pkg)
    code = f"""
import sys, importlib.abc
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path, target=None):
        if name.split('.')[0] in ('scipy', 'cv2', 'trimesh', 'mdh_core', 'bpy'):
            raise ImportError('blocked: ' + name)
sys.meta_path.insert(0, Block())
sys.path.insert(0, {str(tmp_path / 'ext')!r})
from mdh_blender import data, _deps
assert _deps.VENDORED
p = _deps.blender_camera.blender_camera_params([[400., 0, 159.5], [0, 400., 119.5], [0, 0, 1]], (320, 240))
assert abs(p['shift_x']) < 1e-12 and abs(p['lens'] - 45.0) < 1e-12, p
print(sorted(m for m in sys.modules if m.split('.')[0] in ('scipy', 'cv2', 'trimesh', 'mdh_core')))
"""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"


@pytest.mark.parametrize("dist", [
    (-0.3, 0.1, 0.001, -0.0008, 0.0),
    (0.05, -0.02, -0.0004, 0.0006, 0.01, 0.02, -0.01, 0.005),
    (-0.1, 0.03, 0.0002, 0.0001, 0.0, 0.0, 0.0, 0.0, 0.001, -0.0005, 0.0007, 0.0002),
    (-0.1, 0.03, 0.0002, 0.0001, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.01, -0.005),  # tilted sensor
])
def test_distortion_uv_map_matches_opencv(dist):
    """Map UV output pixel (i, j) -> the OpenCV-undistorted position of pixel (i, j), in Blender's
    UV convention: rows bottom-up, (0, 0) the bottom-left corner, pixel centres at (i + 0.5) / W."""
    import cv2

    K = np.array([[330.0, 0, 123.5], [0, 310.0, 96.5], [0, 0, 1]])
    w, h = 240, 200
    uvm = data.distortion_uv_map(K, dist, (w, h))
    assert uvm.shape == (h, w, 2) and uvm.dtype == np.float32
    jj, ii = np.mgrid[0:h, 0:w]
    pix = np.column_stack([ii.ravel(), jj.ravel()]).astype(float)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-14)
    ideal = cv2.undistortPointsIter(pix[:, None], K, np.asarray(dist), None, K, crit)[:, 0]
    ref = np.column_stack([(ideal[:, 0] + 0.5) / w, 1.0 - (ideal[:, 1] + 0.5) / h]).reshape(h, w, 2)[::-1]
    assert np.all(uvm > -1)
    assert np.abs(uvm - ref).max() < 1e-6


def test_distortion_uv_map_identity_convention():
    K = np.array([[330.0, 0, 123.5], [0, 330.0, 96.5], [0, 0, 1]])
    w, h = 240, 200
    ident = data.distortion_uv_map(K, np.zeros(5), (w, h))
    # row 0 of Blender's pixels is the bottom image row (OpenCV v = h - 1); UV of pixel centres
    assert np.allclose(ident[0, 0], [0.5 / w, 0.5 / h]) and np.allclose(ident[-1, -1], [1 - 0.5 / w, 1 - 0.5 / h])


#: The interpreter with numpy 1.26 only (``make venv`` creates it), the generation Blender 4.x bundles.
NP126_PYTHON = ROOT / ".venv-np126" / "bin" / "python"

_NP126_CHECKS = """
import json, sys, zipfile, importlib, importlib.abc
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path, target=None):
        if name.split('.')[0] in ('scipy', 'cv2', 'trimesh', 'mdh_core', 'bpy'):
            raise ImportError('blocked: ' + name)
sys.meta_path.insert(0, Block())
ext, case_path, results, calib, out, vendored = sys.argv[1:7]
sys.path.insert(0, ext)
import numpy as np
mods = {m: importlib.import_module('mdh_blender._vendor.mdh_core.' + m) for m in vendored.split(',')}
from mdh_blender import data, _deps
assert _deps.VENDORED
tf, cam = mods['geometry.transforms'], mods['geometry.camera']
case = data.load_case(case_path)
res = data.load_results(results)
c = cam.load_camera_json(calib)
q = np.load(out + '.in.npz')
arrays = {
    'numpy': np.array(np.__version__),
    'fps': np.array(case.fps),
    'K': np.stack([s.calibration.K for s in case.cameras.values()]),
    'json_K': c.K, 'json_dist': c.dist,
    'poses': np.concatenate([p.T_car_from_body for p in res.poses.values()]),
    'cams': np.concatenate([p.T_car_from_body for p in res.camera_poses.values()]),
    'dist_mm': np.concatenate([d.distance_mm for d in res.distances.values()]),
    'quat': tf.quat_from_matrix(q['R']), 'matrix': tf.matrix_from_quat(q['q']),
    'rotvec': tf.rotvec_xyz_from_transform(tf.transform_from(q['R'], np.zeros(3)))[0],
    'from_rotvec': tf.transform_from_rotvec_xyz(q['rv'], np.zeros(3)),
    'xy': cam.undistort_points(q['uv'], c.K, [-0.3, 0.1, 0.001, -0.0008, 0.0]),
}
np.savez(out, **arrays)
print(sorted(m for m in sys.modules if m.split('.')[0] in ('scipy', 'cv2', 'trimesh', 'mdh_core')))
"""


def test_vendored_layer_under_numpy_126(case_dir, tmp_path):
    """The zip's contract layer in a Python with numpy 1.26 and nothing else: reads a case, camera
    JSON, poses / cameras / distances CSVs written by the full mdh, and its quaternion and
    undistortion maths equal the project's (same numbers to 1e-12)."""
    if not NP126_PYTHON.is_file():
        msg = f"{NP126_PYTHON} is missing: `make venv` creates it (python3.11 -m venv, numpy==1.26.*)"
        if os.environ.get("CI"):
            pytest.fail(msg)
        pytest.skip(msg)
    case, res = case_dir
    z = build_addon.build(tmp_path / "dist")
    with zipfile.ZipFile(z) as zf:
        zf.extractall(tmp_path / "ext" / "mdh_blender")
    calib = next(iter(core_load_case(case).cameras.values())).calibration
    calib_json = tmp_path / "cam.json"
    camera.save_camera_json(calib, calib_json)
    rng = np.random.default_rng(21)
    R = np.concatenate([Rotation.random(200, random_state=22).as_matrix(),
                        Rotation.from_rotvec(np.pi * np.eye(3) * (1 - 1e-9)).as_matrix(), np.eye(3)[None]])
    inputs = {"R": R, "q": rng.normal(size=(200, 4)), "rv": rng.normal(size=(200, 3)),
              "uv": rng.uniform(0, 300, (100, 2))}
    out = tmp_path / "np126"
    np.savez(str(out) + ".in.npz", **inputs)
    r = subprocess.run([str(NP126_PYTHON), "-c", _NP126_CHECKS, str(tmp_path / "ext"), str(case), str(res),
                        str(calib_json), str(out), ",".join(build_addon.VENDORED)],
                       capture_output=True, text=True, timeout=300, env={"PATH": os.environ.get("PATH", "")})
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"
    got = np.load(str(out) + ".npz")
    assert str(got["numpy"]).startswith("1.26.")
    ref_case, results = core_load_case(case), data.load_results(res)
    expected = {
        "fps": ref_case.fps, "K": np.stack([s.calibration.K for s in ref_case.cameras.values()]),
        "json_K": calib.K, "json_dist": calib.dist,
        "poses": np.concatenate([p.T_car_from_body for p in tables.read_poses(res / "poses.csv").values()]),
        "cams": np.concatenate([p.T_car_from_body for p in tables.read_camera_poses(res / "cameras.csv").values()]),
        "dist_mm": np.concatenate([d.distance_mm for d in results.distances.values()]),
        "quat": transforms.quat_from_matrix(R), "matrix": transforms.matrix_from_quat(inputs["q"]),
        "rotvec": transforms.rotvec_xyz_from_transform(transforms.transform_from(R, np.zeros(3)))[0],
        "from_rotvec": transforms.transform_from_rotvec_xyz(inputs["rv"], np.zeros(3)),
        "xy": camera.undistort_points(inputs["uv"], calib.K, [-0.3, 0.1, 0.001, -0.0008, 0.0]),
    }
    for key, ref in expected.items():
        assert got[key].shape == np.shape(ref), key
        np.testing.assert_allclose(got[key], ref, rtol=0, atol=1e-12, err_msg=key)


def test_build_fails_loudly_on_imports_blender_lacks(monkeypatch, tmp_path):
    monkeypatch.setattr(build_addon, "VENDORED", build_addon.VENDORED + ("io.video",))  # imports cv2
    with pytest.raises(SystemExit, match="io/video.py imports .*Blender's Python lacks|io/video.py imports mdh_core"):
        build_addon.build(tmp_path)
    # io.case imports geometry.camera inside load_case: not vendoring camera is an error too
    monkeypatch.setattr(build_addon, "VENDORED", tuple(m for m in build_addon.VENDORED if m not in ("io.video", "geometry.camera")))
    with pytest.raises(SystemExit, match=r"io/case.py line \d+ imports mdh_core.geometry.camera; vendor it too"):
        build_addon.build(tmp_path)
