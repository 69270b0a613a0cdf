"""The Blender add-on through the bpy module: zip install, import, animation, cameras, render.

Independent references: ``mdh_core.io.tables.read_poses`` (the file's poses), ``cv2.projectPoints``
(the OpenCV camera), polygons of the head mesh filled with ``cv2.fillPoly`` (the expected
silhouette), and the background frames this test writes itself.

Tolerances (stated units):
* Poses: rotation entries 1e-6; translations 1e-6 relative to max(1 mm, |t|). Blender stores
  F-curve values and matrices as float32, whose half-ulp at the head's ~700 mm from the car
  origin is 3e-5 mm: an absolute 1e-6 mm is not representable in Blender.
* Projection through the Blender camera vs cv2.projectPoints: 0.1 px (measured ~1e-4 px).
* Rendered silhouette vs filled projected triangles: IoU >= 0.97, every mismatching pixel within
  1.5 px of the expected outline, silhouette centroids within 0.15 px (pixel-quantised masks);
  with lens distortion (resampled render) IoU >= 0.93 and centroids within 0.2 px, where the
  distortion itself moves the centroid by more than 1 px.
"""

import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="mdh_test_blender_"))
bpy = pytest.importorskip("bpy")
cv2 = pytest.importorskip("cv2")

from mdh_core.io import tables  # noqa: E402

from mdh_core.geometry import transforms
from mdh_core.io.case import load_case  # noqa: E402
from mdh_core.pipeline.commands import distance_command  # noqa: E402
from synthetic.fastcase import SynthSpec, make_case  # noqa: E402
from synthetic.meshes import simple_head_mesh, steering_wheel_rim_mesh  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "scripts"))
import build_addon  # noqa: E402

pytestmark = pytest.mark.blender

W, H = 240, 200
N_FRAMES = 16
MISSING = (6, 7)  # frames without a head pose in the results
ROT_TOL = 1e-6
TRANS_REL_TOL = 1e-6
PROJ_TOL_PX = 0.1


def _background(frame, h=H, w=W):
    """Background frame: smooth gradient, a grid, and a block whose grey level encodes the frame."""
    yy, xx = np.mgrid[0:h, 0:w]
    img = np.zeros((h, w, 3), np.uint8)
    img[..., 0] = (30 + 50 * xx / w).astype(np.uint8)
    img[..., 1] = (30 + 50 * yy / h).astype(np.uint8)
    img[..., 2] = 50
    img[(xx % 40 == 0) | (yy % 40 == 0)] = 100
    img[h - 10:, w - 10:] = 10 * frame + 5
    return img


def _make_case(out, dist=(0.0, 0.0, 0.0, 0.0, 0.0), n_cameras=2, pan_deg=0.0):
    spec = SynthSpec(n_frames=N_FRAMES, n_cameras=n_cameras, image_size=(W, H), focal_px=330.0, dist=dist)
    case = make_case(spec, out / "case")
    for i in range(n_cameras):
        vid = out / "case" / "video" / f"cam_{i}"
        vid.mkdir(parents=True)
        for f in range(N_FRAMES):
            cv2.imwrite(str(vid / f"frame_{f:06d}.png"), _background(f))
    text = case.read_text()
    for i in range(n_cameras):
        text = text.replace(f'calibration = "calib/cam_{i}.json"\n',
                            f'calibration = "calib/cam_{i}.json"\nvideo = "video/cam_{i}"\n')
    if n_cameras > 1:  # a pillar between cam_1 and the head at frame 0 (holdout test)
        import trimesh

        T_cam1 = tables.read_camera_poses(out / "case/truth/cameras.csv")["cam_1"].T_car_from_body[0]
        head0 = tables.read_poses(out / "case/truth/poses.csv")["head"].T_car_from_body[0][:3, 3]
        centre = head0 + 0.3 * (T_cam1[:3, 3] - head0)
        trimesh.creation.box(extents=(40.0, 40.0, 400.0), transform=transforms.transform_from(np.eye(3), centre)
                             ).export(out / "case" / "meshes" / "pillar.stl")
        text += '\n[objects.pillar]\nmesh = "meshes/pillar.stl"\n'
    case.write_text(text)
    res = out / "results"
    res.mkdir()
    shutil.copy(out / "case/truth/cameras.csv", res / "cameras.csv")
    if pan_deg:  # pan the cameras: the head lands off-centre, where distortion moves it by pixels
        a = np.radians(pan_deg)
        R_pan = transforms.transform_from([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]], np.zeros(3))
        cams = tables.read_camera_poses(res / "cameras.csv")
        tables.write_camera_poses(res / "cameras.csv", [
            tables.PoseTrack(c, tr.frame, tr.T_car_from_body @ R_pan, tr.time_ms) for c, tr in cams.items()])
    rows = (out / "case/truth/poses.csv").read_text().splitlines()
    keep = [rows[0]] + [r for r in rows[1:] if int(r.split(",")[0]) not in MISSING]
    (res / "poses.csv").write_text("\n".join(keep) + "\n")
    distance_command(case, res / "poses.csv", res)
    return case, res


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    out = tmp_path_factory.mktemp("blender_addon")
    zpath = build_addon.build(out / "dist")
    case, res = _make_case(out)
    return {"out": out, "zip": zpath, "case": case, "results": res}


@pytest.fixture(scope="module")
def addon(built):
    """Install the built zip as an extension (user_default repo) and enable it."""
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.extensions.package_install_files(filepath=str(built["zip"]), repo="user_default",
                                             enable_on_install=True)
    return sys.modules["bl_ext.user_default.mdh_blender"]


@pytest.fixture(scope="module")
def scene(addon, built):
    bpy.ops.wm.read_homefile(use_empty=True)
    res = bpy.ops.mdh.import_case(case_path=str(built["case"]), results_dir=str(built["results"]))
    assert res == {"FINISHED"}
    return bpy.context.scene


def _matrix(ob):
    return np.array([list(r) for r in ob.matrix_world], dtype=float)


def test_zip_installs_registers_and_uses_vendored_core(addon):
    assert hasattr(bpy.types, "MDH_OT_import_case") and hasattr(bpy.types, "MDH_PT_panel")
    for op in ("import_case", "animate_head", "cameras_from_calibration", "distance_display", "render_overlay"):
        assert hasattr(bpy.ops.mdh, op)
    deps = sys.modules["bl_ext.user_default.mdh_blender._deps"]
    assert deps.VENDORED
    assert deps.blender_camera.__name__ == "bl_ext.user_default.mdh_blender._vendor.mdh_core.geometry.blender_camera"


def test_scene_units_fps_range_and_meshes(scene, built):
    us = scene.unit_settings
    assert (us.system, us.length_unit) == ("METRIC", "MILLIMETERS") and abs(us.scale_length - 0.001) < 1e-9
    assert scene.render.fps == 1000 and scene.render.fps_base == 1.0
    assert (scene.frame_start, scene.frame_end) == (0, N_FRAMES - 1)
    head = scene.objects["mdh_head"]
    v = np.empty(len(head.data.vertices) * 3, np.float32)
    head.data.vertices.foreach_get("co", v)
    ref = np.asarray(simple_head_mesh().vertices)
    assert np.abs(v.reshape(-1, 3) - ref).max() < 1e-4  # float32 of mm coordinates
    wheel = scene.objects["mdh_obj_steering_wheel"]
    w = np.empty(len(wheel.data.vertices) * 3, np.float32)
    wheel.data.vertices.foreach_get("co", w)
    assert np.abs(np.sort(w.reshape(-1, 3), axis=0) - np.sort(steering_wheel_rim_mesh().vertices, axis=0)).max() < 1e-3
    assert wheel.is_holdout and np.allclose(_matrix(wheel), np.eye(4))


def test_video_clip_starts_at_the_cameras_case_frame(addon, built):
    """Scene frames are case frames: a camera whose video frame 0 is case frame 3 (time_offset_ms)
    has its clip start at scene frame 3; without an offset at 0."""
    video = built["case"].parent / "video" / "cam_0"
    assert addon.scene.load_video_clip(video, 3).frame_start == 3
    assert addon.scene.load_video_clip(video).frame_start == 0


def test_head_world_matrix_equals_poses(scene, built):
    poses = tables.read_poses(built["results"] / "poses.csv")["head"]
    head = scene.objects["mdh_head"]
    worst_rot = worst_rel = 0.0
    for f in (0, 3, 5, 8, 11, N_FRAMES - 1):
        scene.frame_set(f)
        M = _matrix(head)
        T = poses.T_car_from_body[list(poses.frame).index(f)]
        worst_rot = max(worst_rot, np.abs(M[:3, :3] - T[:3, :3]).max())
        worst_rel = max(worst_rel, np.abs(M[:3, 3] - T[:3, 3]).max() / max(1.0, np.linalg.norm(T[:3, 3])))
        assert not head.hide_render
    print(f"MEASURED pose: rotation {worst_rot:.2e}, translation relative {worst_rel:.2e}")
    assert worst_rot < ROT_TOL and worst_rel < TRANS_REL_TOL, (worst_rot, worst_rel)


def test_frames_without_pose_hide_the_head(scene):
    head = scene.objects["mdh_head"]
    label = scene.objects["mdh_distance_label"]
    for f in range(scene.frame_start, scene.frame_end + 1):
        scene.frame_set(f)
        assert head.hide_render == (f in MISSING) and head.hide_viewport == (f in MISSING)
        assert head["mdh_pose_valid"] == (0.0 if f in MISSING else 1.0)
        assert ("no pose" in label.data.body) == (f in MISSING)


def test_label_and_minimum_marker(scene, built):
    dist = tables.read_distances(built["results"] / "distances.csv")
    i = int(np.argmin(dist.distance_mm))
    markers = [m for m in scene.timeline_markers if m.name.startswith("MDH min")]
    assert len(markers) == 1 and markers[0].frame == dist.frame[i]
    scene.frame_set(int(dist.frame[i]))
    assert f"d = {dist.distance_mm[i]:.1f} mm" in scene.objects["mdh_distance_label"].data.body
    assert f"t = {dist.time_ms[i]:.2f} ms" in scene.objects["mdh_distance_label"].data.body
    # the closest-point line runs from the body point to the object point
    line = scene.objects["mdh_distance_line"]
    M = _matrix(line)
    p0, p1 = dist.body_xyz_mm[i], dist.object_xyz_mm[i]
    assert np.abs(M[:3, 3] - p0).max() < 1e-3
    assert np.abs(M[:3, :3] @ [0, 0, 1.0] - (p1 - p0)).max() < 1e-3


def test_single_step_operators_rebuild(scene, built):
    """Animate head, Camera from calibration and Distance display redo their part in place."""
    poses = tables.read_poses(built["results"] / "poses.csv")["head"]
    assert bpy.ops.mdh.animate_head() == {"FINISHED"}
    assert bpy.ops.mdh.cameras_from_calibration() == {"FINISHED"}
    assert bpy.ops.mdh.distance_display() == {"FINISHED"}
    assert sorted(o.name for o in bpy.data.collections["MDH cameras"].objects) == ["mdh_cam_0", "mdh_cam_1"]
    assert len([m for m in scene.timeline_markers if m.name.startswith("MDH min")]) == 1
    assert len([o for o in scene.objects if o.name.startswith("mdh_distance_label")]) == 1
    scene.frame_set(9)
    T = poses.T_car_from_body[list(poses.frame).index(9)]
    assert np.abs(_matrix(scene.objects["mdh_head"]) - T).max() < 1e-6 * 1000
    scene.frame_set(MISSING[0])
    assert scene.objects["mdh_head"].hide_render


def _blender_project(scene, cam_ob, pts_world):
    """Project world points with the camera's own projection matrix (what the renderer uses)."""
    r = scene.render
    P = np.array(cam_ob.calc_matrix_camera(bpy.context.evaluated_depsgraph_get(), x=r.resolution_x,
                                           y=r.resolution_y, scale_x=r.pixel_aspect_x, scale_y=r.pixel_aspect_y))
    V = np.linalg.inv(_matrix(cam_ob))
    h = (P @ V @ np.column_stack([pts_world, np.ones(len(pts_world))]).T).T
    ndc = h[:, :2] / h[:, 3:4]
    return np.column_stack([(ndc[:, 0] + 1) / 2 * r.resolution_x - 0.5, (1 - ndc[:, 1]) / 2 * r.resolution_y - 0.5])


def test_head_target_projects_like_opencv(scene, built, addon):
    case = load_case(built["case"])
    pts_head = case.bodies["head"].targets.xyz_mm
    cams = tables.read_camera_poses(built["results"] / "cameras.csv")
    head = scene.objects["mdh_head"]
    worst = 0.0
    for cam_id in ("cam_0", "cam_1"):
        cam_ob = scene.objects[f"mdh_{cam_id}"]
        addon.scene.apply_camera_render_settings(scene, cam_ob)
        calib = case.cameras[cam_id].calibration
        for f in (0, 9, N_FRAMES - 1):
            scene.frame_set(f)
            pts_world = transforms.apply_transform(_matrix(head), pts_head)  # through Blender's head
            uv_bl = _blender_project(scene, cam_ob, pts_world)
            T_car_from_cam = cams[cam_id].T_car_from_body[f]
            T_cam_from_car = transforms.invert_transform(T_car_from_cam)
            pts_cam_ref = transforms.apply_transform(T_cam_from_car, transforms.apply_transform(
                tables.read_poses(built["results"] / "poses.csv")["head"].T_car_from_body[
                    list(tables.read_poses(built["results"] / "poses.csv")["head"].frame).index(f)], pts_head))
            uv_cv, _ = cv2.projectPoints(pts_cam_ref, np.zeros(3), np.zeros(3), calib.K, np.asarray(calib.dist))
            worst = max(worst, np.abs(uv_bl - uv_cv[:, 0]).max())
    print(f"MEASURED projection: worst {worst:.2e} px")
    assert worst < PROJ_TOL_PX, worst


def _projected_mask(mesh, T_car_from_head, T_car_from_cam, K, dist, size):
    """Expected silhouette: every projected triangle filled (1/16 px subpixel vertices)."""
    pts_cam = transforms.apply_transform(transforms.invert_transform(T_car_from_cam) @ T_car_from_head, mesh.vertices)
    uv, _ = cv2.projectPoints(pts_cam, np.zeros(3), np.zeros(3), K, np.asarray(dist))
    tri = np.round(uv[:, 0][mesh.faces] * 16).astype(np.int32)
    mask = np.zeros((size[1], size[0]), np.uint8)
    for t in tri:  # one call per triangle: fillPoly on all at once would apply an even-odd rule
        cv2.fillConvexPoly(mask, t, 1, lineType=cv2.LINE_8, shift=4)
    return mask.astype(bool)


def _check_silhouette(got, expected):
    inter, union = (got & expected).sum(), (got | expected).sum()
    iou = inter / union
    edge = expected ^ cv2.erode(expected.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    d_edge = cv2.distanceTransform((~edge).astype(np.uint8), cv2.DIST_L2, 5)
    bad = got ^ expected
    c_got = np.argwhere(got).mean(axis=0)
    c_exp = np.argwhere(expected).mean(axis=0)
    return iou, float(d_edge[bad].max()) if bad.any() else 0.0, float(np.abs(c_got - c_exp).max())


def test_rendered_overlay_shows_head_where_projected(scene, built, tmp_path, addon):
    case = load_case(built["case"])
    calib = case.cameras["cam_0"].calibration
    cams = tables.read_camera_poses(built["results"] / "cameras.csv")
    poses = tables.read_poses(built["results"] / "poses.csv")["head"]
    bpy.data.collections["MDH distance"].hide_render = True  # only the head over the video
    try:
        f = 2
        res = bpy.ops.mdh.render_overlay(camera="cam_0", filepath=str(tmp_path / "png"), file_format="PNG",
                                         engine="CYCLES", samples=16, opacity=1.0, frame_start=f, frame_end=f)
        assert res == {"FINISHED"}
    finally:
        bpy.data.collections["MDH distance"].hide_render = False
    img = cv2.imread(str(tmp_path / "png" / f"frame_{f:06d}.png"))
    bg = _background(f)
    got = np.abs(img.astype(int) - bg.astype(int)).max(axis=2) > 6
    expected = _projected_mask(simple_head_mesh(), poses.T_car_from_body[list(poses.frame).index(f)],
                               cams["cam_0"].T_car_from_body[f], calib.K, calib.dist, (W, H))
    wheel = _projected_mask(steering_wheel_rim_mesh(), np.eye(4), cams["cam_0"].T_car_from_body[f], calib.K,
                            calib.dist, (W, H))
    import trimesh

    pillar = _projected_mask(trimesh.load(built["case"].parent / "meshes" / "pillar.stl"), np.eye(4),
                             cams["cam_0"].T_car_from_body[f], calib.K, calib.dist, (W, H))
    assert expected.sum() > 500 and not (expected & (wheel | pillar)).any()  # no car part hides the head
    iou, edge_px, centroid_px = _check_silhouette(got, expected)
    print(f"MEASURED silhouette: IoU {iou:.4f}, mismatch within {edge_px:.2f} px of the outline, centroid {centroid_px:.3f} px")
    assert iou >= 0.97 and edge_px <= 1.5 and centroid_px <= 0.15, (iou, edge_px, centroid_px)
    # away from the head the video shows unchanged, and it is the video's frame f
    far = ~cv2.dilate(expected.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    assert np.abs(img[far].astype(int) - bg[far].astype(int)).max() <= 1
    assert np.abs(img[H - 8:, W - 8:].astype(int) - (10 * f + 5)).max() <= 1


def test_holdout_car_part_hides_the_head(scene, built, tmp_path):
    """Frame 0 from cam_1: a pillar (car part, holdout) stands between the camera and the head.
    Where it covers the head the video shows; elsewhere on the head the head shows; the pillar
    itself is never drawn."""
    case = load_case(built["case"])
    calib = case.cameras["cam_1"].calibration
    T_cam = tables.read_camera_poses(built["results"] / "cameras.csv")["cam_1"].T_car_from_body[0]
    poses = tables.read_poses(built["results"] / "poses.csv")["head"]
    import trimesh

    pillar = trimesh.load(built["case"].parent / "meshes" / "pillar.stl")
    head_m = _projected_mask(simple_head_mesh(), poses.T_car_from_body[0], T_cam, calib.K, calib.dist, (W, H))
    pillar_m = _projected_mask(pillar, np.eye(4), T_cam, calib.K, calib.dist, (W, H))
    k5 = np.ones((5, 5), np.uint8)  # 2 px from every edge: Cycles' pixel filter is 1.5 px wide
    covered = cv2.erode((head_m & pillar_m).astype(np.uint8), k5).astype(bool)
    head_only = cv2.erode((head_m & ~pillar_m).astype(np.uint8), k5).astype(bool)
    pillar_only = cv2.erode((pillar_m & ~head_m).astype(np.uint8), k5).astype(bool)
    assert covered.sum() > 50 and head_only.sum() > 200 and pillar_only.sum() > 50
    bpy.data.collections["MDH distance"].hide_render = True
    try:
        assert bpy.ops.mdh.render_overlay(camera="cam_1", filepath=str(tmp_path / "png"), file_format="PNG",
                                          engine="CYCLES", samples=8, opacity=1.0, frame_start=0,
                                          frame_end=0) == {"FINISHED"}
    finally:
        bpy.data.collections["MDH distance"].hide_render = False
    img = cv2.imread(str(tmp_path / "png" / "frame_000000.png")).astype(int)
    diff = np.abs(img - _background(0).astype(int)).max(axis=2)
    assert (diff[head_only] > 6).mean() > 0.99
    assert diff[covered].max() <= 1 and diff[pillar_only].max() <= 1


def test_headless_command_writes_mp4(built, tmp_path):
    from synthetic.overlay import blender_addon_command

    out = tmp_path / "overlay.mp4"
    summary = blender_addon_command(built["case"], built["results"], out, camera="cam_0", frames=(2, 4),
                                    engine="CYCLES", samples=4)
    assert summary["camera"] == "cam_0" and out.is_file()
    cap = cv2.VideoCapture(str(out))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 3 and cap.get(cv2.CAP_PROP_FPS) == 1000
    ok, frame = cap.read()
    assert ok and frame.shape == (H, W, 3)
    # H.264 is lossy: compare regions, the head (first frame = frame 2) is far from the background
    case = load_case(built["case"])
    calib = case.cameras["cam_0"].calibration
    cams = tables.read_camera_poses(built["results"] / "cameras.csv")
    poses = tables.read_poses(built["results"] / "poses.csv")["head"]
    m = _projected_mask(simple_head_mesh(), poses.T_car_from_body[list(poses.frame).index(2)],
                        cams["cam_0"].T_car_from_body[2], calib.K, calib.dist, (W, H))
    inner = cv2.erode(m.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    d = np.abs(frame.astype(int) - _background(2).astype(int)).max(axis=2)
    assert np.median(d[inner]) > 40 and np.median(d[~cv2.dilate(m.astype(np.uint8), np.ones((9, 9))).astype(bool)]) < 6


def test_headless_command_bad_input_is_one_line(built, tmp_path):
    from synthetic.overlay import blender_addon_command

    from mdh_core.errors import MdhInputError

    with pytest.raises(MdhInputError, match="results folder not found") as exc:
        blender_addon_command(built["case"], tmp_path / "missing", tmp_path / "o.mp4")
    assert "\n" not in str(exc.value)
    with pytest.raises(MdhInputError, match="camera 'cam_9' is not in the scene"):
        blender_addon_command(built["case"], built["results"], tmp_path / "o.mp4", camera="cam_9")


def test_mdh_blender_verb(built, tmp_path, capsys):
    """``mdh blender`` through the CLI: the add-on package is found as installed (``mdh_blender``
    is part of the mdh distribution), PNG frames are written, bad input is one line, exit 2."""
    from mdh_core import cli

    out = tmp_path / "png"
    assert cli.main(["blender", str(built["case"]), "--results", str(built["results"]), "--out", str(out),
                     "--frames", "2", "3", "--engine", "WORKBENCH"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["frame_000002.png", "frame_000003.png"]
    assert "wrote" in capsys.readouterr().out
    assert cli.main(["blender", str(built["case"]), "--results", str(tmp_path / "nope"), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "results folder not found" in err[0]


def test_zip_addon_runs_without_scipy_cv2_trimesh(built, tmp_path):
    """A fresh bpy process where scipy, cv2, trimesh and mdh_core cannot be imported (as in
    Blender's bundled Python): install the zip, import the case, render one frame."""
    code = f"""
import importlib.abc, os, sys
BLOCK = ('scipy', 'cv2', 'trimesh', 'mdh_core')
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path, target=None):
        if name.split('.')[0] in BLOCK:
            raise ImportError('blocked: ' + name)
sys.meta_path.insert(0, Block())
os.environ['BLENDER_USER_RESOURCES'] = {str(tmp_path / 'prefs')!r}
import bpy
bpy.ops.wm.read_homefile(use_empty=True)
bpy.ops.extensions.package_install_files(filepath={str(built['zip'])!r}, repo='user_default', enable_on_install=True)
assert bpy.ops.mdh.import_case(case_path={str(built['case'])!r}, results_dir={str(built['results'])!r}) == {{'FINISHED'}}
assert bpy.ops.mdh.render_overlay(camera='cam_0', filepath={str(tmp_path / 'png')!r}, file_format='PNG',
                                  engine='WORKBENCH', frame_start=3, frame_end=3) == {{'FINISHED'}}
print('MODULES', sorted({{m.split('.')[0] for m in sys.modules}} & set(BLOCK)))
"""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "MODULES []" in r.stdout
    assert (tmp_path / "png" / "frame_000003.png").is_file()


def test_distorted_camera_overlay_matches_opencv(addon, tmp_path):
    """A camera with OpenCV distortion (head off-centre, where it moves it by pixels): the pinhole
    render is resampled by a compositor Map UV node with the add-on's undistortion map; the
    silhouette must sit where cv2.projectPoints (with the distortion) puts the head."""
    dist = (-0.3, 0.1, 0.001, -0.0008, 0.0)
    case_path, res = _make_case(tmp_path, dist=dist, n_cameras=1, pan_deg=12.0)
    bpy.ops.wm.read_homefile(use_empty=True)
    assert bpy.ops.mdh.import_case(case_path=str(case_path), results_dir=str(res)) == {"FINISHED"}
    bpy.data.collections["MDH distance"].hide_render = True
    f = 12
    assert bpy.ops.mdh.render_overlay(camera="cam_0", filepath=str(tmp_path / "png"), file_format="PNG",
                                      engine="CYCLES", samples=16, opacity=1.0, frame_start=f,
                                      frame_end=f) == {"FINISHED"}
    img = cv2.imread(str(tmp_path / "png" / f"frame_{f:06d}.png"))
    got = np.abs(img.astype(int) - _background(f).astype(int)).max(axis=2) > 6
    calib = load_case(case_path).cameras["cam_0"].calibration
    T_cam = tables.read_camera_poses(res / "cameras.csv")["cam_0"].T_car_from_body[f]
    T_head = tables.read_poses(res / "poses.csv")["head"].T_car_from_body[f - len(MISSING)]
    assert tables.read_poses(res / "poses.csv")["head"].frame[f - len(MISSING)] == f
    expected = _projected_mask(simple_head_mesh(), T_head, T_cam, calib.K, calib.dist, (W, H))
    pinhole = _projected_mask(simple_head_mesh(), T_head, T_cam, calib.K, np.zeros(5), (W, H))
    shift = np.abs(np.argwhere(expected).mean(axis=0) - np.argwhere(pinhole).mean(axis=0)).max()
    iou, edge_px, centroid_px = _check_silhouette(got, expected)
    print(f"MEASURED distorted silhouette: IoU {iou:.4f}, edge {edge_px:.2f} px, centroid {centroid_px:.3f} px "
          f"(distortion moves the centroid by {shift:.2f} px)")
    assert shift > 1.0  # the test can tell a distorted overlay from a pinhole one
    # bilinear resampling softens the outline by up to a pixel, so a thresholded mask gains a
    # rim: IoU is lower than for the pinhole render; outline and centroid stay tight
    assert iou >= 0.93 and edge_px <= 1.5 and centroid_px <= 0.2, (iou, edge_px, centroid_px)
