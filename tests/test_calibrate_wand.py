"""Wand calibration on synthetic footage: two blurred bright discs projected through known
cameras (truth), written as PNG folders and run through the command line."""

import json

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mdh_core.calibrate import wand as cw
from mdh_core.geometry.camera import Camera, load_camera_json, project_car_points, save_camera_json
from mdh_core.geometry.transforms import invert_transform, rotation_angle_deg, transform_from
from test_calibrate_panel import run_cli

SIZE = (640, 480)
LENGTH_MM = 500.0
BALL_RADIUS_MM = 12.0
N_FRAMES = 220
OUTLIER_FRAMES = (30, 77, 150)        # camera 2 sees a reflection instead of one ball
THIRD_BLOB_FRAMES = (10, 11)          # a stray light: 3 blobs in camera 1


def _cameras():
    K1 = np.array([[600.0, 0, 321.0], [0, 600.0, 239.0], [0, 0, 1]])
    K2 = np.array([[640.0, 0, 318.0], [0, 641.0, 242.0], [0, 0, 1]])
    d1 = np.array([-0.12, 0.05, 0.0, 0.0, 0.0])
    d2 = np.array([-0.08, 0.02, 0.0005, -0.0003, 0.0])
    # car frame = camera 1 moved: camera 1 at (100, -2000, 300) looking along car +y
    R_car_from_cam1 = Rotation.from_euler("x", -90, degrees=True).as_matrix()
    T_car_from_cam1 = transform_from(R_car_from_cam1, [100.0, -2000.0, 300.0])
    # camera 2: 1400 mm to the right of camera 1, turned 30 deg towards the volume
    R_cam1_from_cam2 = Rotation.from_euler("y", -30, degrees=True).as_matrix()
    T_cam1_from_cam2 = transform_from(R_cam1_from_cam2, [1400.0, 30.0, 100.0])
    T_car_from_cam2 = T_car_from_cam1 @ T_cam1_from_cam2
    return [Camera("cam_a", SIZE, K1, d1, T_car_from_cam1), Camera("cam_b", SIZE, K2, d2, T_car_from_cam2)]


def _wand_points(rng, T_car_from_cam1):
    """Ball centres (F, 2, 3) in the car frame: midpoints in a box 2.5 m in front of camera 1."""
    mid_cam1 = np.column_stack([rng.uniform(-300, 900, N_FRAMES), rng.uniform(-350, 350, N_FRAMES),
                                rng.uniform(2200, 3000, N_FRAMES)])
    d = rng.normal(size=(N_FRAMES, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    a = mid_cam1 - d * LENGTH_MM / 2
    b = mid_cam1 + d * LENGTH_MM / 2
    pts_cam1 = np.stack([a, b], axis=1)
    R, t = T_car_from_cam1[:3, :3], T_car_from_cam1[:3, 3]
    return pts_cam1 @ R.T + t


def _render(uv_list, radii_px, rng):
    """Bright anti-aliased discs, Gaussian blur (PSF), sensor noise; uint8."""
    img = np.zeros((SIZE[1], SIZE[0]), np.float32)
    vv, uu = np.mgrid[0:SIZE[1], 0:SIZE[0]]
    for (u, v), r in zip(uv_list, radii_px):
        u0, u1 = int(max(u - r - 3, 0)), int(min(u + r + 4, SIZE[0]))
        v0, v1 = int(max(v - r - 3, 0)), int(min(v + r + 4, SIZE[1]))
        d = np.hypot(uu[v0:v1, u0:u1] - u, vv[v0:v1, u0:u1] - v)
        img[v0:v1, u0:u1] += 220.0 * np.clip(r + 0.5 - d, 0, 1)
    img = cv2.GaussianBlur(img, (0, 0), 0.8) + 12.0 + rng.normal(0, 0.7, img.shape).astype(np.float32)
    return np.clip(img + 0.5, 0, 255).astype(np.uint8)


@pytest.fixture(scope="module")
def wand_case(tmp_path_factory):
    root = tmp_path_factory.mktemp("wand")
    rng = np.random.default_rng(42)
    cams = _cameras()
    pts_car = _wand_points(rng, cams[0].T_car_from_cam)
    folders, uv_true = [], []
    for k, cam in enumerate(cams):
        folder = root / cam.id
        folder.mkdir()
        uv = project_car_points(pts_car.reshape(-1, 3), cam.T_car_from_cam, cam.K, cam.dist).reshape(-1, 2, 2)
        depth = (pts_car.reshape(-1, 3) - cam.T_car_from_cam[:3, 3]) @ cam.T_car_from_cam[:3, 2]
        radii = (cam.K[0, 0] * BALL_RADIUS_MM / depth).reshape(-1, 2)
        uv_true.append(uv)
        for f in range(N_FRAMES):
            blobs, r = list(uv[f]), list(radii[f])
            if k == 1 and f in OUTLIER_FRAMES:
                blobs[0] = blobs[0] + np.array([9.0, -7.0])
            if k == 0 and f in THIRD_BLOB_FRAMES:
                blobs.append(np.array([30.0, 30.0]))
                r.append(4.0)
            cv2.imwrite(str(folder / f"frame_{f:04d}.png"), _render(blobs, r, rng))
        folders.append(folder)
        save_camera_json(Camera(cam.id, SIZE, cam.K, cam.dist), root / f"{cam.id}.json")
    # car reference targets seen (as 2-D tracks) by both cameras
    car_pts = np.array([[-400.0, 500, -300], [900, 600, -250], [-300, 900, 700], [1000, 1200, 600],
                        [200, 700, 900], [600, 300, -400]])
    with open(root / "car.csv", "w") as fh:
        fh.write("id,x,y,z\n")
        for i, p in enumerate(car_pts):
            fh.write(f"C{i},{p[0]},{p[1]},{p[2]}\n")
    with open(root / "car_tracks.csv", "w") as fh:
        fh.write("frame,camera,target,u,v\n")
        for cam in cams:
            uv = project_car_points(car_pts, cam.T_car_from_cam, cam.K, cam.dist)
            assert np.all((uv > 0) & (uv < SIZE))
            for i, (u, v) in enumerate(uv):
                fh.write(f"0,{cam.id},C{i},{u + rng.normal(0, 0.05)},{v + rng.normal(0, 0.05)}\n")
    return root, cams, folders, np.stack(uv_true)


def test_ball_detector_is_subpixel(wand_case):
    root, cams, folders, uv_true = wand_case
    errs = []
    for f in range(40, 80):
        uv, reason = cw.detect_balls(cv2.imread(str(folders[0] / f"frame_{f:04d}.png"), 0))
        if uv is None:
            continue
        t = uv_true[0, f]
        e = min(np.linalg.norm(uv - t, axis=1).max(), np.linalg.norm(uv[::-1] - t, axis=1).max())
        errs.append(e)
    assert len(errs) >= 30
    assert np.median(errs) < 0.05 and max(errs) < 0.2  # px
    img = cv2.imread(str(folders[0] / "frame_0010.png"), 0)
    assert cw.detect_balls(img) == (None, "3 blobs (expected 2)")
    assert cw.detect_balls(np.full((50, 50), 30, np.uint8))[1].startswith("no lit ball")


def test_wand_cli_recovers_poses_scale_and_car_frame(wand_case, tmp_path, capsys):
    root, cams, folders, _ = wand_case
    out = tmp_path / "out"
    code, err = run_cli(["calibrate", "wand", str(folders[0]), str(folders[1]), "--cameras",
                         str(root / "cam_a.json"), str(root / "cam_b.json"), "--length", str(LENGTH_MM),
                         "--car-targets", str(root / "car.csv"), "--car-tracks", str(root / "car_tracks.csv"),
                         "--out", str(out)], capsys)
    assert code == 0, err
    rep = json.loads((out / "wand.json").read_text())
    T_true = invert_transform(cams[0].T_car_from_cam) @ cams[1].T_car_from_cam  # T_cam1_from_cam2
    T_est = np.array(rep["T_ref_from_cam"]["cam_b"])
    rot_err = float(rotation_angle_deg(T_est, T_true))
    pos_err = float(np.linalg.norm(T_est[:3, 3] - T_true[:3, 3]))
    print(f"wand: rot err {rot_err:.4f} deg, centre err {pos_err:.3f} mm, length "
          f"{rep['length_mean_mm']:.4f} +- {rep['length_std_mm']:.4f} mm, rms {rep['rms_px']}")
    assert rot_err < 0.02
    assert pos_err < 1.0  # mm over a 1.4 m baseline
    assert rep["length_std_mm"] < 0.001 * LENGTH_MM
    assert abs(rep["length_mean_mm"] - LENGTH_MM) < 0.05
    rejected = rep["rejected_frames"]
    for f in OUTLIER_FRAMES + THIRD_BLOB_FRAMES:
        assert str(f) in rejected, f
    assert "3 blobs" in rejected["10"]
    assert rep["n_frames_used"] >= N_FRAMES - 20
    assert rep["pairs"][0]["axis_angle_deg"] == pytest.approx(30.0, abs=0.02)
    # car frame alignment: every camera's T_car_from_cam against the truth
    for cam in cams:
        got = load_camera_json(out / f"{cam.id}.json")
        # 6 targets 2.5..3.5 m away, 0.05 px noise: the fit is good to a few hundredths of a degree
        assert rotation_angle_deg(got.T_car_from_cam, cam.T_car_from_cam) < 0.06
        # lever arm: 0.04 deg over the 3 m from the targets to the camera is 2 mm
        assert np.linalg.norm(got.T_car_from_cam[:3, 3] - cam.T_car_from_cam[:3, 3]) < 3.0
    assert rep["car_alignment"]["rms_mm"] < 1.0


def test_refine_intrinsics_from_a_perturbed_start(wand_case):
    root, cams, folders, uv_true = wand_case
    # detection is tested above; here the exact projections isolate the adjustment
    start = [Camera(c.id, SIZE, c.K * [[1.015], [1.015], [1]], c.dist) for c in cams]
    start = [Camera(c.id, SIZE, np.array([[c.K[0, 0], 0, c.K[0, 2]], [0, c.K[1, 1], c.K[1, 2]], [0, 0, 1]]),
                    c.dist) for c in start]
    cal = cw.calibrate_wand(uv_true, start, LENGTH_MM, refine_intrinsics=True)
    for got, truth in zip(cal.cameras, cams):
        assert got.K[0, 0] == pytest.approx(truth.K[0, 0], rel=1e-3)
        assert got.K[1, 1] == pytest.approx(truth.K[1, 1], rel=1e-3)
    assert cal.length_std_mm < 1e-3 * LENGTH_MM
    fixed = cw.calibrate_wand(uv_true, start, LENGTH_MM, refine_intrinsics=False)
    assert fixed.length_std_mm > 3 * cal.length_std_mm  # wrong focal lengths show in the lengths


def test_wand_bad_inputs(wand_case, tmp_path, capsys):
    root, cams, folders, _ = wand_case
    code, err = run_cli(["calibrate", "wand", str(folders[0]), str(folders[1]), "--cameras",
                         str(root / "cam_a.json"), "--length", "500", "--out", str(tmp_path)], capsys)
    assert code == 2 and "--cameras" in err
    code, err = run_cli(["calibrate", "wand", str(folders[0]), str(tmp_path / "none"), "--cameras",
                         str(root / "cam_a.json"), str(root / "cam_b.json"), "--length", "500",
                         "--out", str(tmp_path)], capsys)
    assert code == 2 and "none" in err
    with pytest.raises(Exception, match="at least two cameras"):
        cw.calibrate_wand(np.zeros((1, 5, 2, 2)), cams[:1], 500.0)
    dark = np.full((2, 30, 2, 2), np.nan)
    with pytest.raises(Exception, match="frames"):
        cw.calibrate_wand(dark, cams, 500.0)
