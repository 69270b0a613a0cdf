"""The Blender add-on's bpy-free layer and its zip build (no bpy needed).

References: ``mdh_core.io.case`` / ``mdh_core.io.tables`` / ``mdh_core.geometry.transforms`` (scipy) read the
same files; the add-on's stdlib+numpy readers must agree with them. Tolerances: 1e-12 for
values parsed from the same text (both are float64), 1e-12 for quaternion formulas.
"""

import ast
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mdh_core.io import tables

from mdh_core.geometry import transforms
from mdh_core.io.case import load_case as core_load_case
from mdh_core.distance.engine import distance_command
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


def test_case_matches_mdh_core(case_dir):
    case, _ = case_dir
    mine, ref = data.load_case(case), core_load_case(case)
    assert mine.fps == ref.fps and mine.first_frame_time_ms == ref.first_frame_time_ms
    assert set(mine.cameras) == set(ref.cameras)
    for cid, cam in mine.cameras.items():
        rc = ref.cameras[cid].calibration
        assert cam.image_size == tuple(rc.image_size)
        assert np.abs(cam.K - rc.K).max() < TOL
        assert np.abs(cam.dist - np.asarray(rc.dist)[: len(cam.dist)]).max() < TOL
    assert mine.bodies["head"] == ref.bodies["head"].mesh
    assert mine.objects["steering_wheel"] == ref.objects["steering_wheel"].mesh
    assert np.allclose(mine.time_ms([0, 3]), ref.time_ms([0, 3]), rtol=0, atol=TOL)


def test_poses_and_cameras_match_mdh_core(case_dir):
    _, res = case_dir
    for mine_all, ref_all in ((data.read_poses(res / "poses.csv"), tables.read_poses(res / "poses.csv")),
                              (data.read_camera_poses(res / "cameras.csv"), tables.read_camera_poses(res / "cameras.csv"))):
        assert set(mine_all) == set(ref_all)
        for name, mine in mine_all.items():
            ref = ref_all[name]
            assert np.array_equal(mine.frame, ref.frame)
            assert np.abs(mine.T_car_from_body - ref.T_car_from_body).max() < 1e-12 * 1000
    assert 4 not in data.read_poses(res / "poses.csv")["head"].frame


def test_min_distances_match_brute_force_over_rows(case_dir):
    _, res = case_dir
    rows = tables.read_distances(res / "distances.csv")
    mine = data.read_min_distances(res / "distances.csv")["head"]
    for k, f in enumerate(mine.frame):
        m = (rows.frame == f) & (rows.body == "head")
        j = np.flatnonzero(m)[np.argmin(rows.distance_mm[m])]
        assert mine.distance_mm[k] == rows.distance_mm[j] and mine.object[k] == rows.object[j]
        assert np.array_equal(mine.body_xyz_mm[k], rows.body_xyz_mm[j])
        assert np.array_equal(mine.object_xyz_mm[k], rows.object_xyz_mm[j])
    assert set(mine.frame) == set(rows.frame)


def test_quaternions_match_scipy():
    rng = np.random.default_rng(3)
    R = Rotation.random(500, random_state=4).as_matrix()
    # near-singular cases for the trace branch: half turns about each axis and near them
    extra = [Rotation.from_rotvec(np.pi * np.eye(3)[i] + 1e-9 * rng.normal(size=3)).as_matrix() for i in range(3)]
    R = np.concatenate([R, np.stack(extra), np.eye(3)[None]])
    q = data.quat_from_matrix(R)
    q_ref = transforms.quat_from_matrix(R)
    assert np.abs(q - q_ref).max() < 1e-9  # half turns: qw ~ 0, the sign convention is ill-posed there
    assert np.abs(data.matrix_from_quat(q) - R).max() < TOL * 100
    assert np.abs(data.matrix_from_quat(q_ref) - transforms.matrix_from_quat(q_ref)).max() < TOL
    assert np.all(q[:, 0] >= 0)


def test_continuous_quats_and_loc_quat():
    rv = np.linspace(0, 1, 50)[:, None] * np.array([0.0, 0.0, 2 * np.pi * 0.9])  # passes qw = 0
    T = transforms.transform_from_rotvec_xyz(rv, np.arange(150.0).reshape(50, 3))
    loc, q = data.loc_quat_from_T(T)
    assert np.all(np.sum(q[1:] * q[:-1], axis=1) > 0)  # no sign jumps
    assert np.abs(data.matrix_from_quat(q) - T[:, :3, :3]).max() < 1e-12
    assert np.array_equal(loc, T[:, :3, 3])


def test_scene_fps_and_coverage():
    for fps in (1000.0, 25.0, 29.97, 100000.0, 0.5):
        i, base = data.scene_fps(fps)
        assert 1 <= i <= 32767 and abs(i / base - fps) < 1e-9 * fps
    m = data.frame_coverage([2, 3, 5, 9], 2, 6)
    assert m.tolist() == [True, True, False, True, False]


def test_bad_inputs_raise_one_line(case_dir, tmp_path):
    _, res = case_dir
    bad = tmp_path / "poses.csv"
    bad.write_text("frame,time_ms,body,qw,qx,qy,qz,x,y,z\n0,0,head,2,0,0,0,0,0,0\n")
    with pytest.raises(MdhInputError, match=r"row 2: quaternion norm"):
        data.read_poses(bad)
    bad.write_text("frame,body,qw,qx,qy,qz,x,y\n")
    with pytest.raises(MdhInputError, match="missing column"):
        data.read_poses(bad)
    bad.write_text("frame,time_ms,body,qw,qx,qy,qz,x,y,z\n0,0,head,1,0,0,0,0,0,abc\n")
    with pytest.raises(MdhInputError, match="row 2: column z is not a number"):
        data.read_poses(bad)
    with pytest.raises(MdhInputError, match="results folder not found"):
        data.load_results(tmp_path / "nope")
    toml = tmp_path / "case.toml"
    toml.write_text('fps = -3\n[cameras.a]\ncalibration = "x.json"\n')
    with pytest.raises(MdhInputError, match="fps must be a positive number"):
        data.load_case(toml)
    toml.write_text('fps = 1000\n[cameras.a]\ncalibration = "x.json"\n')
    with pytest.raises(MdhInputError, match="calibration = 'x.json': not found"):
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
])
def test_undistort_pixels_matches_opencv(dist):
    import cv2

    K = np.array([[330.0, 0, 123.5], [0, 310.0, 96.5], [0, 0, 1]])
    rng = np.random.default_rng(5)
    uv = np.column_stack([rng.uniform(0, 239, 400), rng.uniform(0, 199, 400)])
    mine = data.undistort_pixels(uv, K, dist)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-14)
    ref = cv2.undistortPointsIter(uv[:, None], K, np.asarray(dist), None, K, crit)[:, 0]
    assert np.all(np.isfinite(mine))
    assert np.abs(mine - ref).max() < 1e-6
    # and the ideal positions re-distort onto the pixels (projection of a ray through them)
    ray = np.column_stack([(mine[:, 0] - K[0, 2]) / K[0, 0], (mine[:, 1] - K[1, 2]) / K[1, 1], np.ones(len(mine))])
    back, _ = cv2.projectPoints(ray, np.zeros(3), np.zeros(3), K, np.asarray(dist))
    assert np.abs(back[:, 0] - uv).max() < 1e-6


def test_distortion_uv_map_convention():
    K = np.array([[330.0, 0, 123.5], [0, 330.0, 96.5], [0, 0, 1]])
    w, h = 240, 200
    ident = data.distortion_uv_map(K, np.zeros(5), (w, h))
    assert ident.shape == (h, w, 2) and ident.dtype == np.float32
    # row 0 of Blender's pixels is the bottom image row (OpenCV v = h - 1); UV of pixel centres
    assert np.allclose(ident[0, 0], [0.5 / w, 0.5 / h]) and np.allclose(ident[-1, -1], [1 - 0.5 / w, 1 - 0.5 / h])
    dist = (-0.3, 0.1, 0.001, -0.0008, 0.0)
    uvm = data.distortion_uv_map(K, dist, (w, h))
    i, j = 17, 150  # OpenCV pixel (u, v) = (17, 150)
    ideal = data.undistort_pixels(np.array([[i, j]], float), K, dist)[0]
    assert np.allclose(uvm[h - 1 - j, i], [(ideal[0] + 0.5) / w, 1 - (ideal[1] + 0.5) / h], atol=1e-7)
    with pytest.raises(MdhInputError, match="tilted sensor"):
        data.undistort_pixels(np.zeros((1, 2)), K, np.r_[np.zeros(12), 0.01, 0.0])
