"""Panel and stereo calibration: real OpenCV sample images (against OpenCV's own pipeline)
and synthetic renderings (against the truth)."""

import glob
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mdh_core.calibrate import panel as cp
from mdh_core.geometry.camera import load_camera_json, project_points, undistort_points
from mdh_core.geometry.transforms import apply_transform, invert_transform, rotation_angle_deg, transform_from

from shared_data import CHESS_DIR as DATA  # noqa: E402
LEFT = sorted(glob.glob(str(DATA / "left*.jpg")))
RIGHT = sorted(glob.glob(str(DATA / "right*.jpg")))
real_data = pytest.mark.skipif(len(LEFT) != 13 or len(RIGHT) != 13, reason="sample images missing")
PATTERN = cp.Pattern("chessboard", 9, 6, 25.0)
CV_CRIT = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.01)


# ----------------------------------------------------------------------------- CLI helper
def run_cli(argv, capsys=None):
    """Run ``mdh calibrate ...`` through the ``mdh`` command line; returns (exit code, stderr text)."""
    from mdh_core import cli

    code = cli.main(argv)
    err = capsys.readouterr().err if capsys is not None else ""
    return code, err


# ----------------------------------------------------------------------------- OpenCV reference
def opencv_pipeline(files, half_window=11, K=None, dist=None):
    """OpenCV's sample pipeline: findChessboardCorners + cornerSubPix(11x11) + calibrateCamera."""
    obj = np.zeros((54, 3), np.float32)
    obj[:, :2] = np.mgrid[0:9, 0:6].T.reshape(-1, 2) * 25.0
    objs, imgs = [], []
    for f in files:
        g = cv2.imread(f, cv2.IMREAD_GRAYSCALE)
        ok, c = cv2.findChessboardCorners(g, (9, 6), cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
        assert ok, f
        c = cv2.cornerSubPix(g, c, (half_window, half_window), (-1, -1), CV_CRIT)
        objs.append(obj)
        imgs.append(c)
    rms, K, dist, rv, tv, _, _, per_view = cv2.calibrateCameraExtended(objs, imgs, g.shape[::-1], None, None)
    return rms, K, dist.ravel(), objs, imgs, per_view.ravel()


def calibrate_files(files, camera_id, half_window=None, model="standard"):
    views = [cp.detect_view(cv2.imread(f, cv2.IMREAD_GRAYSCALE), PATTERN, Path(f).name,
                            subpix_half_window_px=half_window) for f in files]
    return cp.calibrate_views(views, PATTERN, camera_id=camera_id, model=model)


@real_data
@pytest.mark.parametrize("files,side", [(LEFT, "left"), (RIGHT, "right")])
def test_real_images_match_opencv_pipeline(files, side):
    rms_cv, K_cv, _, _, _, per_view_cv = opencv_pipeline(files)
    # the README's published figures: the reference itself is what we think it is
    assert rms_cv == pytest.approx({"left": 0.41, "right": 0.46}[side], abs=0.01)
    # same detection parameters as OpenCV's sample: the same result
    same = calibrate_files(files, side, half_window=11)
    assert same.rms_px == pytest.approx(rms_cv, rel=0.05)
    assert same.camera.K[0, 0] == pytest.approx(K_cv[0, 0], rel=0.01)
    # per-view RMS through mdh's own projection = OpenCV's per-view errors (px)
    np.testing.assert_allclose(same.view_rms_px, per_view_cv, atol=1e-3)
    # mdh's default (adaptive sub-pixel window): at most OpenCV's error, fx within 1 %
    ours = calibrate_files(files, side)
    assert len(ours.used) == 13
    assert ours.rms_px <= rms_cv
    assert ours.camera.K[0, 0] == pytest.approx(K_cv[0, 0], rel=0.01)
    assert ours.camera.K[1, 1] == pytest.approx(K_cv[1, 1], rel=0.01)


@real_data
def test_real_stereo_matches_opencv_stereocalibrate():
    files_l, files_r = LEFT[:8], RIGHT[:8]
    cal_l = calibrate_files(files_l, "cam_left")
    cal_r = calibrate_files(files_r, "cam_right")
    st = cp.stereo_calibrate(cal_l, cal_r, PATTERN)
    obj = [PATTERN.object_points_mm()[v.ids].astype(np.float32) for v in cal_l.views]
    img_l = [v.uv_px.astype(np.float32) for v in cal_l.views]
    img_r = [v.uv_px.astype(np.float32) for v in cal_r.views]
    rms, _, _, _, _, R, T, _, _ = cv2.stereoCalibrate(
        obj, img_l, img_r, cal_l.camera.K.copy(), cal_l.camera.dist.copy(), cal_r.camera.K.copy(),
        cal_r.camera.dist.copy(),
        (640, 480), flags=cv2.CALIB_FIX_INTRINSIC,
        criteria=(cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 200, 1e-12))
    T_cv = transform_from(R, T.ravel())
    assert rotation_angle_deg(st.T_cam2_from_cam1, T_cv) < 0.01
    assert np.linalg.norm(st.T_cam2_from_cam1[:3, 3] - T_cv[:3, 3]) < 0.05  # mm
    assert st.rms_px == pytest.approx(rms, rel=0.02)
    assert 80 < st.baseline_mm < 86  # with 25 mm squares (the square size is not published)
    assert st.axis_angle_deg < 2 and any("optical axes" in w for w in st.warnings)
    # a grid numbered from the other end in some right views (as OpenCV may do for symmetric
    # grids) gives the same relative pose
    views = [cp.detect_view(cv2.imread(f, cv2.IMREAD_GRAYSCALE), PATTERN, Path(f).name) for f in files_r]
    for i in (1, 4):
        views[i].uv_px = views[i].uv_px[::-1].copy()
    st_flip = cp.stereo_calibrate(cal_l, cp.calibrate_views(views, PATTERN, "cam_right"), PATTERN)
    assert rotation_angle_deg(st_flip.T_cam2_from_cam1, st.T_cam2_from_cam1) < 1e-4
    assert np.linalg.norm(st_flip.T_cam2_from_cam1[:3, 3] - st.T_cam2_from_cam1[:3, 3]) < 1e-3


@real_data
def test_cli_panel_writes_camera_report_and_coverage(tmp_path, capsys):
    out = tmp_path / "cam_left.json"
    code, _ = run_cli(["calibrate", "panel", *LEFT[:6], "--pattern", "chessboard", "--size", "9x6",
                       "--square", "25", "--out", str(out)], capsys)
    assert code == 0
    cam = load_camera_json(out)
    assert cam.id == "cam_left" and cam.image_size == (640, 480) and len(cam.dist) == 5
    report = json.loads((tmp_path / "cam_left.report.json").read_text())
    assert report["n_used"] == 6 and len(report["views"]) == 6
    assert all(v["rms_px"] > 0 for v in report["views"])
    png = cv2.imread(str(tmp_path / "cam_left.coverage.png"))
    assert png.shape == (480, 640, 3)
    assert not list(tmp_path.glob(".*.tmp"))


# ----------------------------------------------------------------------------- bad inputs
@real_data
def test_bad_inputs_give_one_line_errors(tmp_path, capsys):
    base = ["--pattern", "chessboard", "--square", "25", "--out", str(tmp_path / "c.json")]
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((480, 640), 128, np.uint8))
    code, err = run_cli(["calibrate", "panel", str(blank), str(blank), "--size", "9x6", *base], capsys)
    assert code == 2 and "no 9x6 chessboard found" in err and "blank.png" in err
    assert err.count("\n") == 1
    code, err = run_cli(["calibrate", "panel", *LEFT[:3], "--size", "10x7", *base], capsys)
    assert code == 2 and "left01.jpg" in err and "a 9x6 chessboard is in left01.jpg" in err
    code, err = run_cli(["calibrate", "panel", LEFT[0], "--size", "9x6", *base], capsys)
    assert code == 2 and "1 usable view" in err and "left01.jpg" in err
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), cv2.resize(cv2.imread(LEFT[1], 0), (800, 600)))
    code, err = run_cli(["calibrate", "panel", LEFT[0], str(small), LEFT[2], "--size", "9x6", *base], capsys)
    assert code == 2 and "image sizes differ" in err and "small.png" in err and "left01.jpg" in err
    code, err = run_cli(["calibrate", "panel", str(tmp_path / "nope.png"), "--size", "9x6", *base], capsys)
    assert code == 2 and "nope.png" in err
    code, err = run_cli(["calibrate", "panel", LEFT[0], "--size", "9by6", *base], capsys)
    assert code == 2 and "9by6" in err
    assert not (tmp_path / "c.json").exists()


# ----------------------------------------------------------------------------- synthetic panels
K_TRUE = np.array([[620.0, 0.0, 322.0], [0.0, 618.0, 238.5], [0.0, 0.0, 1.0]])
DIST_TRUE = np.array([-0.21, 0.09, 0.0012, -0.0008, -0.02])
SIZE = (640, 480)


def board_coords(K, dist, T_cam_from_board, size):
    """Board-frame (x, y) mm of every pixel's ray hitting the board plane, (H, W, 2)."""
    w, h = size
    vv, uu = np.mgrid[0:h, 0:w].astype(float)
    xy = undistort_points(np.stack([uu, vv], -1), K, dist)
    d = np.concatenate([xy, np.ones(xy.shape[:-1] + (1,))], -1)
    R, t = T_cam_from_board[:3, :3], T_cam_from_board[:3, 3]
    n = R[:, 2]
    s = (n @ t) / (d @ n)
    P = d * s[..., None]
    B = (P - t) @ R  # R^T (P - t)
    return B[..., :2]


def _ramp(x, width):
    return np.clip(x / width, -1.0, 1.0)


def render_panel(pattern, K, dist, T_cam_from_board, size=SIZE, blur=0.7, noise=1.0, seed=0):
    """Anti-aliased rendering of a chessboard or circle grid (uint8)."""
    B = board_coords(K, dist, T_cam_from_board, size) / pattern.square_mm  # squares
    a, b = B[..., 0], B[..., 1]
    fa = np.hypot(*np.gradient(a))  # squares per pixel
    fb = np.hypot(*np.gradient(b))
    gc, gr = pattern.grid_size()
    if pattern.kind == "chessboard":
        # inner corners at integer (i, j); squares from -1 to cols; 0.5 px ramps (box filter)
        val = _ramp(np.sin(np.pi * a), np.pi * fa * 0.5) * _ramp(np.sin(np.pi * b), np.pi * fb * 0.5)
        inside = (a > -1) & (a < gc) & (b > -1) & (b < gr)
        img = np.where(inside, 125 - 95 * val, 225.0)
        margin = (a > -2) & (a < gc + 1) & (b > -2) & (b < gr + 1)
    else:
        r = 0.3
        d = np.hypot(a - np.clip(np.round(a), 0, gc - 1), b - np.clip(np.round(b), 0, gr - 1))
        dark = np.clip((r - d) / np.maximum(fa, fb) + 0.5, 0, 1)
        img = 225 - 195 * dark
        margin = (a > -1) & (a < gc) & (b > -1) & (b < gr)
    img = np.where(margin, img, 110.0)
    img = cv2.GaussianBlur(img, (0, 0), blur) if blur > 0 else img
    img = img + np.random.default_rng(seed).normal(0, noise, img.shape)
    return np.clip(img + 0.5, 0, 255).astype(np.uint8)


def render_charuco(pattern, K, dist, T_cam_from_board, size=SIZE, px_per_square=60, blur=0.7, seed=0):
    board = pattern.charuco_board()
    tex = board.generateImage((pattern.cols * px_per_square, pattern.rows * px_per_square), marginSize=0)
    B = board_coords(K, dist, T_cam_from_board, size) * (px_per_square / pattern.square_mm)
    tex = cv2.copyMakeBorder(tex, px_per_square, px_per_square, px_per_square, px_per_square,
                             cv2.BORDER_CONSTANT, value=255)
    maps = (B + px_per_square - 0.5).astype(np.float32)
    img = cv2.remap(cv2.GaussianBlur(tex.astype(np.float32), (0, 0), 1.0), maps[..., 0], maps[..., 1],
                    cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=110)
    img = cv2.GaussianBlur(img, (0, 0), blur) + np.random.default_rng(seed).normal(0, 1.0, img.shape)
    return np.clip(img * 0.85 + 20, 0, 255).astype(np.uint8)


def board_poses(pattern, n, seed=1, distance=(450.0, 700.0), spread=1.0):
    """Poses T_cam_from_board with the board centre spread over the field of view."""
    rng = np.random.default_rng(seed)
    gc, gr = pattern.grid_size()
    centre = np.array([(gc - 1) / 2, (gr - 1) / 2, 0.0]) * pattern.square_mm
    if pattern.kind == "charuco":
        centre = np.array([pattern.cols / 2, pattern.rows / 2, 0.0]) * pattern.square_mm
    poses = []
    for i in range(n):
        z = rng.uniform(*distance)
        u = rng.uniform(120, 520) if spread else 320
        v = rng.uniform(110, 370) if spread else 240
        ray = np.array([(u - 322) / 620, (v - 238) / 618, 1.0])
        R = Rotation.from_euler("xyz", rng.uniform(-30, 30, 3) * [1, 1, 0.5],
                                degrees=True).as_matrix()
        t = ray * z - R @ centre
        poses.append(transform_from(R, t))
    return poses


@pytest.fixture(scope="module")
def synthetic_chessboard():
    pattern = cp.Pattern("chessboard", 9, 6, 30.0)
    poses = board_poses(pattern, 14)
    images = [render_panel(pattern, K_TRUE, DIST_TRUE, T, seed=i) for i, T in enumerate(poses)]
    return pattern, poses, images


def test_renderer_puts_corners_where_the_truth_projects(synthetic_chessboard):
    pattern, poses, images = synthetic_chessboard
    errs = []
    for T, img in zip(poses, images):
        view = cp.detect_view(img, pattern, "v")
        if view.uv_px is None:
            continue
        truth = project_points(apply_transform(T, pattern.object_points_mm()), K_TRUE, DIST_TRUE)
        # the renderer's board and OpenCV may number the 9x6 grid from opposite ends
        errs.append(min((np.linalg.norm(view.uv_px - t, axis=1) for t in (truth, truth[::-1])),
                        key=np.mean))
    errs = np.concatenate(errs)
    assert len(errs) >= 10 * 54
    assert np.sqrt(np.mean(errs ** 2)) < 0.05  # px
    assert errs.max() < 0.2


def test_synthetic_chessboard_recovers_intrinsics(synthetic_chessboard):
    pattern, poses, images = synthetic_chessboard
    views = [cp.detect_view(img, pattern, f"v{i}") for i, img in enumerate(images)]
    cal = cp.calibrate_views(views, pattern, "cam")
    assert len(cal.used) >= 10
    K = cal.camera.K
    assert K[0, 0] == pytest.approx(620.0, rel=2e-3)
    assert K[1, 1] == pytest.approx(618.0, rel=2e-3)
    assert abs(K[0, 2] - 322.0) < 1.0 and abs(K[1, 2] - 238.5) < 1.0
    assert cal.rms_px < 0.06
    # the distortion model agrees with the truth over the covered image area (px)
    uv = np.concatenate([v.uv_px for v in views if v.accepted])
    ray_true = undistort_points(uv, K_TRUE, DIST_TRUE)
    reproj = project_points(np.column_stack([ray_true, np.ones(len(uv))]), K, cal.camera.dist)
    assert np.abs(reproj - uv).max() < 0.3
    # board poses against the truth (up to the grid's 180 deg symmetry: the board centre)
    used_idx = [int(n[1:]) for n in cal.used]
    centre = pattern.object_points_mm().mean(axis=0)
    for T_est, i in zip(cal.T_cam_from_board, used_idx):
        c_est = apply_transform(T_est, centre[None])[0]
        c_true = apply_transform(poses[i], centre[None])[0]
        assert np.linalg.norm(c_est - c_true) < 2.0  # mm at 450..700 mm
        assert min(rotation_angle_deg(T_est, poses[i]),
                   180.0 - rotation_angle_deg(T_est, poses[i])) < 0.1


def test_rational_model_writes_eight_coefficients(synthetic_chessboard, tmp_path, capsys):
    pattern, _, images = synthetic_chessboard
    folder = tmp_path / "imgs"
    folder.mkdir()
    for i, img in enumerate(images):
        cv2.imwrite(str(folder / f"view_{i}.png"), img)
    out = tmp_path / "cam.json"
    code, _ = run_cli(["calibrate", "panel", str(folder), "--pattern", "chessboard", "--size", "9x6",
                       "--square", "30", "--model", "rational", "--out", str(out)], capsys)
    assert code == 0
    cam = load_camera_json(out)
    assert len(cam.dist) == 8
    assert cam.K[0, 0] == pytest.approx(620.0, rel=5e-3)


def test_blurred_and_partial_views_are_rejected_with_reason(synthetic_chessboard):
    pattern, poses, _ = synthetic_chessboard
    blurred = render_panel(pattern, K_TRUE, DIST_TRUE, poses[0], blur=3.0)
    view = cp.detect_view(blurred, pattern, "blurred.png")
    assert view.uv_px is not None and view.reason.startswith("blurred")
    T = poses[0].copy()
    T[0, 3] += 250.0  # push the board half out of the image
    view = cp.detect_view(render_panel(pattern, K_TRUE, DIST_TRUE, T), pattern, "cut.png")
    assert not view.accepted and ("not found" in view.reason or "partial" in view.reason)


def test_edge_width_of_a_blurred_step_is_2_5_sigma():
    for sigma in (2.0, 3.0, 4.0):  # below 2 px the central-difference slope reads up to 25 % wide
        img = np.zeros((80, 80))
        img[:, 40:] = 200.0
        img = cv2.GaussianBlur(img, (0, 0), sigma)
        pts = np.array([[20.0, 20.0], [60.0, 60.0]])
        assert cp.edge_width_px(img.astype(np.uint8), pts) == pytest.approx(np.sqrt(2 * np.pi) * sigma, rel=0.1)


def test_coverage_warns_when_points_cluster_in_the_centre(synthetic_chessboard):
    grid = np.stack(np.meshgrid(np.linspace(250, 390, 9), np.linspace(180, 300, 6)), -1).reshape(-1, 2)
    cov = cp.coverage_stats([grid], SIZE)
    assert cov["warning"].startswith("poor coverage")
    assert "top-left" in cov["empty_regions"] and "centre" not in cov["empty_regions"]
    assert cov["hull_fraction"] == pytest.approx(140 * 120 / (640 * 480), rel=1e-6)
    full = np.stack(np.meshgrid(np.linspace(5, 634, 40), np.linspace(5, 474, 30)), -1).reshape(-1, 2)
    cov = cp.coverage_stats([full], SIZE)
    assert cov["warning"] == "" and cov["cell_fraction"] == 1.0
    pattern, poses, _ = synthetic_chessboard
    central = board_poses(pattern, 5, seed=3, distance=(800, 900), spread=0)
    views = [cp.detect_view(render_panel(pattern, K_TRUE, DIST_TRUE, T), pattern, f"c{i}")
             for i, T in enumerate(central)]
    cal = cp.calibrate_views(views, pattern, "cam", fix_k3=True)
    assert any("poor coverage" in w for w in cal.warnings)


def test_circle_grid_and_charuco_calibrate():
    circles = cp.Pattern("circles", 7, 5, 28.0)
    poses = board_poses(circles, 8, seed=5)
    views = [cp.detect_view(render_panel(circles, K_TRUE, DIST_TRUE, T, seed=i), circles, f"c{i}")
             for i, T in enumerate(poses)]
    cal = cp.calibrate_views(views, circles, "cam")
    assert len(cal.used) >= 6, [v.reason for v in views]
    assert cal.camera.K[0, 0] == pytest.approx(620.0, rel=0.01)

    charuco = cp.Pattern("charuco", 8, 6, 30.0, marker_mm=22.0)
    poses = board_poses(charuco, 8, seed=6)
    views = [cp.detect_view(render_charuco(charuco, K_TRUE, DIST_TRUE, T, seed=i), charuco, f"h{i}")
             for i, T in enumerate(poses)]
    ok = [v for v in views if v.accepted]
    assert len(ok) >= 6
    # detected ChArUco corners are where the truth projects them (ids -> board corners)
    i = int(ok[0].name[1:])
    truth = project_points(apply_transform(poses[i], charuco.object_points_mm()[ok[0].ids]), K_TRUE, DIST_TRUE)
    assert np.median(np.linalg.norm(ok[0].uv_px - truth, axis=1)) < 0.3
    cal = cp.calibrate_views(views, charuco, "cam")
    assert cal.camera.K[0, 0] == pytest.approx(620.0, rel=0.01)


# ----------------------------------------------------------------------------- synthetic stereo
def test_synthetic_stereo_recovers_relative_pose(tmp_path, capsys):
    pattern = cp.Pattern("chessboard", 9, 6, 30.0)
    poses1 = board_poses(pattern, 8, seed=11, distance=(550, 700))
    # camera 2: 250 mm to the right, turned 25 deg towards the panels
    R21 = Rotation.from_euler("y", 25, degrees=True).as_matrix()
    centre2_in_1 = np.array([250.0, 10.0, 30.0])
    T21 = transform_from(R21, -R21 @ centre2_in_1)
    K2 = np.array([[600.0, 0, 318.0], [0, 601.0, 242.0], [0, 0, 1]])
    D2 = np.array([-0.15, 0.05, 0.0, 0.0, 0.0])
    d1, d2 = tmp_path / "c1", tmp_path / "c2"
    d1.mkdir()
    d2.mkdir()
    for i, T in enumerate(poses1):
        cv2.imwrite(str(d1 / f"a{i:02d}.png"), render_panel(pattern, K_TRUE, DIST_TRUE, T, seed=i))
        cv2.imwrite(str(d2 / f"b{i:02d}.png"), render_panel(pattern, K2, D2, T21 @ T, seed=100 + i))
    out = tmp_path / "out"
    code, err = run_cli(["calibrate", "stereo", "--cam1", str(d1), "--cam2", str(d2), "--ids", "cl", "cr",
                         "--pattern", "chessboard", "--size", "9x6", "--square", "30", "--out", str(out)],
                        capsys)
    assert code == 0, err
    rep = json.loads((out / "stereo.json").read_text())
    T_est = np.array(rep["T_cam2_from_cam1"])
    # 8 pairs, camera 2 sees the panels only near its centre (63 % of the radius)
    assert rotation_angle_deg(T_est, T21) < 0.1
    print("stereo synthetic: rot err deg", rotation_angle_deg(T_est, T21), "centre err mm",
          np.linalg.norm(invert_transform(T_est)[:3, 3] - centre2_in_1))
    assert np.linalg.norm(invert_transform(T_est)[:3, 3] - centre2_in_1) < 1.0  # mm
    assert rep["baseline_mm"] == pytest.approx(np.linalg.norm(centre2_in_1), abs=1.0)
    assert rep["axis_angle_deg"] == pytest.approx(25.0, abs=0.05)
    assert not any("optical axes" in w for w in rep["warnings"])
    assert load_camera_json(out / "cr.json").K[0, 0] == pytest.approx(600.0, rel=3e-3)
    assert (out / "cl.coverage.png").exists()
