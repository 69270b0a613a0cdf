"""``mdh seed``: hinted and calibrated identification of every target in one frame.

References: the synthetic cases' exact projections (``truth/tracks.csv``), OpenCV's own chessboard
corners (``findChessboardCorners`` + ``cornerSubPix``) on real stereo images, analytically placed
points for the pose and corner routines. Tolerances in px.
"""

import json
import shutil
import tomllib

import cv2
import numpy as np
import pytest

from mdh_core.cli.main import main
from mdh_core.geometry.camera import Camera, project_points, save_camera_json
from mdh_core.geometry.transforms import apply_transform, transform_from
from mdh_core.io.case import load_case
from mdh_core.io.tables import read_camera_poses, read_poses, read_tracks
from mdh_core.track.identify import robust_pose
from mdh_core.track.measure_predicted import measure_x_corner
from mdh_core.track.seed_outputs import seed_command, update_case_text
from synthetic.fastcase import SynthSpec, make_case

from shared_data import CHESS_DIR as CHESS  # noqa: E402
#: Hint noise: sigma per image coordinate, px (~1 px radial, as a person clicks).
HINT_SIGMA_PX = 0.7
#: Every seed must lie this close to its reference position, px.
SEED_TOL_PX = 0.5


def _write_hints(path, truth, cams, n_car=4, n_head=4, seed=0, skip=()):
    rng = np.random.default_rng(seed)
    lines = ["camera,target,u,v"]
    for cam in cams:
        m = (truth.frame == 0) & (truth.camera == cam)
        ids, uv = list(truth.target[m]), truth.uv_px[m]
        for prefix, n in (("C", n_car), ("H", n_head)):
            picked = [i for i, t in enumerate(ids) if t.startswith(prefix) and t not in skip][:n]
            for i in picked:
                u, v = uv[i] + rng.normal(0.0, HINT_SIGMA_PX, 2)
                lines.append(f"{cam},{ids[i]},{u:.3f},{v:.3f}")
    path.write_text("\n".join(lines) + "\n")
    return path


def _synth(tmp_path_factory, name, n_cameras, drop_seeds_key):
    d = tmp_path_factory.mktemp(name)
    make_case(SynthSpec(video=True, n_frames=10, n_cameras=n_cameras), d)
    (d / "seeds.csv").unlink()
    if drop_seeds_key:
        text = (d / "case.toml").read_text()
        (d / "case.toml").write_text("\n".join(ln for ln in text.splitlines() if not ln.startswith("seeds = ")) + "\n")
    return d


@pytest.fixture(scope="module")
def synth2(tmp_path_factory):
    return _synth(tmp_path_factory, "seed2", 2, drop_seeds_key=True)


@pytest.fixture(scope="module")
def synth1(tmp_path_factory):
    return _synth(tmp_path_factory, "seed1", 1, drop_seeds_key=False)


def _check_seeds_against_truth(d, seeds_path):
    truth = read_tracks(d / "truth" / "tracks.csv")
    seeds = read_tracks(seeds_path)
    assert len(seeds) > 0
    for cam in load_case(d / "case.toml").cameras:
        m = (truth.frame == 0) & (truth.camera == cam)
        ref = dict(zip(truth.target[m], truth.uv_px[m]))
        s = seeds.camera == cam
        got = dict(zip(seeds.target[s], seeds.uv_px[s]))
        assert set(got) == set(ref), f"{cam}: seeded {sorted(got)} != visible {sorted(ref)}"
        err = {t: float(np.hypot(*(got[t] - ref[t]))) for t in ref}
        assert max(err.values()) < SEED_TOL_PX, err
    assert set(seeds.frame) == {0}


def test_synthetic_two_cameras_hinted(synth2, capsys):
    d = synth2
    before = (d / "case.toml").read_text()
    _write_hints(d / "hints.csv", read_tracks(d / "truth" / "tracks.csv"), ("cam_0", "cam_1"))
    assert main(["seed", str(d / "case.toml"), "--hints", str(d / "hints.csv")]) == 0
    out = capsys.readouterr().out
    assert "cam_0: 19 targets identified" in out
    # the case now names the seeds file, keeps every original line, and still loads
    case = load_case(d / "case.toml")
    assert case.tracking.seeds == (d / "seeds.csv").resolve()
    after = (d / "case.toml").read_text().splitlines()
    it = iter(after)
    assert all(any(ln == a for a in it) for ln in before.splitlines())
    assert case.tracking.options["targets"]["C01"]["polarity"] == "dark"
    _check_seeds_against_truth(d, d / "seeds.csv")
    rep = json.loads((d / "seed_report.json").read_text())
    for cam in ("cam_0", "cam_1"):
        r = rep["cameras"][cam]
        assert r["oriented"] and r["pose_source"] == {"car": "hints", "head": "hints"}
        assert r["pose_rms_px"]["car"] < 0.1 and r["pose_rms_px"]["head"] < 0.1
        assert "H06" in r["not_found"]           # appears only from frame 4 (handover)
        assert max(t["residual_px"] for t in r["identified"].values()) < SEED_TOL_PX
        png = cv2.imread(str(d / f"seeds_{cam}.png"))
        assert png.shape == (1024, 1024, 3)


def test_synthetic_track_and_solve_on_new_seeds(synth2):
    d = synth2
    if not (d / "seeds.csv").exists():
        _write_hints(d / "hints.csv", read_tracks(d / "truth" / "tracks.csv"), ("cam_0", "cam_1"))
        seed_command(d / "case.toml", hints_path=d / "hints.csv")
    out = d / "out"
    assert main(["track", str(d / "case.toml"), "--out", str(out)]) == 0
    assert main(["solve", str(d / "case.toml"), "--tracks", str(out / "tracks.csv"), "--out", str(out)]) == 0
    cams = read_camera_poses(out / "cameras.csv")
    truth = read_camera_poses(d / "truth" / "cameras.csv")
    assert sorted(cams) == ["cam_0", "cam_1"]
    for name, c in cams.items():
        t = truth[name]
        assert len(c) == 10 and list(c.frame) == list(t.frame)
        dx = np.linalg.norm(c.T_car_from_body[:, :3, 3] - t.T_car_from_body[:, :3, 3], axis=1)
        assert dx.max() < 0.5                    # camera centre, mm
    assert len(read_poses(out / "poses.csv")["head"]) >= 1


def test_synthetic_one_camera_hinted(synth1):
    d = synth1
    _write_hints(d / "hints.csv", read_tracks(d / "truth" / "tracks.csv"), ("cam_0",), seed=5)
    run = seed_command(d / "case.toml", hints_path=d / "hints.csv")
    assert not run.seeds_added_to_case            # the case already named seeds.csv
    _check_seeds_against_truth(d, d / "seeds.csv")


def test_car_oriented_from_calibration_without_car_hints(tmp_path):
    make_case(SynthSpec(video=True, n_frames=2, n_cameras=1), tmp_path)
    cam_T = read_camera_poses(tmp_path / "truth" / "cameras.csv")["cam_0"]
    calib = json.loads((tmp_path / "calib" / "cam_0.json").read_text())
    calib["T_car_from_cam"] = cam_T.T_car_from_body[0].tolist()
    (tmp_path / "calib" / "cam_0.json").write_text(json.dumps(calib))
    truth = read_tracks(tmp_path / "truth" / "tracks.csv")
    _write_hints(tmp_path / "hints.csv", truth, ("cam_0",), n_car=0)
    run = seed_command(tmp_path / "case.toml", hints_path=tmp_path / "hints.csv")
    s = run.cameras[0]
    assert s.pose_source == {"car": "calibration", "head": "hints"}
    _check_seeds_against_truth(tmp_path, tmp_path / "seeds.csv")


def test_head_with_two_hints_is_found_by_the_search(tmp_path):
    """Two head hints (< 4): the head's pose comes from the hint-free search, the hints agree with it."""
    make_case(SynthSpec(video=True, n_frames=2, n_cameras=1), tmp_path)
    _write_hints(tmp_path / "hints.csv", read_tracks(tmp_path / "truth" / "tracks.csv"), ("cam_0",), n_head=2)
    run = seed_command(tmp_path / "case.toml", hints_path=tmp_path / "hints.csv")
    s = run.cameras[0]
    assert s.pose_source == {"car": "hints", "head": "search"} and not s.not_identified
    _check_seeds_against_truth(tmp_path, tmp_path / "seeds.csv")


def test_head_hint_contradicting_the_search_is_reported(tmp_path):
    """A head hint 30 px off the searched pose: the head is not identified, the report says which hint."""
    make_case(SynthSpec(video=True, n_frames=2, n_cameras=1), tmp_path)
    truth = read_tracks(tmp_path / "truth" / "tracks.csv")
    _write_hints(tmp_path / "hints.csv", truth, ("cam_0",), n_head=2)
    lines = (tmp_path / "hints.csv").read_text().splitlines()
    i = next(k for k, ln in enumerate(lines) if ln.startswith("cam_0,H"))
    c, t, u, v = lines[i].split(",")
    lines[i] = f"{c},{t},{float(u) + 30.0:.3f},{v}"
    (tmp_path / "hints.csv").write_text("\n".join(lines) + "\n")
    run = seed_command(tmp_path / "case.toml", hints_path=tmp_path / "hints.csv")
    s = run.cameras[0]
    assert s.oriented and f"hint {t} lies" in s.not_identified["head"]
    assert not any(k.startswith("H") for k in s.identified) and len(s.identified) >= 10


# ----------------------------------------------------------------------------- errors
@pytest.fixture()
def err_case(tmp_path):
    make_case(SynthSpec(video=True, n_frames=2, n_cameras=2), tmp_path)
    _write_hints(tmp_path / "hints.csv", read_tracks(tmp_path / "truth" / "tracks.csv"), ("cam_0", "cam_1"))
    return tmp_path


def _one_line_error(capsys, argv):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("mdh: error: ")
    return err[0]


def test_error_camera_not_oriented(err_case, capsys):
    """3 car hints in cam_1 (< 4), no T_car_from_cam, and cam_1's frame shows only 3 targets: the
    pose search cannot orient it; one line naming the counts."""
    truth = read_tracks(err_case / "truth" / "tracks.csv")
    _write_hints(err_case / "h3.csv", truth, ("cam_0", "cam_1"), n_car=4)
    lines = (err_case / "h3.csv").read_text().splitlines()
    cam1_car = [ln for ln in lines if ln.startswith("cam_1,C")]
    (err_case / "h3.csv").write_text("\n".join(ln for ln in lines if ln != cam1_car[0]) + "\n")
    frame0 = err_case / "video" / "cam_1" / "frame_000000.png"
    img = cv2.imread(str(frame0), cv2.IMREAD_UNCHANGED)
    keep = np.zeros(img.shape, bool)
    for ln in cam1_car[1:]:                        # keep the 3 hinted targets, blank the rest
        u, v = (int(round(float(x))) for x in ln.split(",")[2:])
        keep[max(0, v - 20):v + 21, max(0, u - 20):u + 21] = True
    cv2.imwrite(str(frame0), np.where(keep, img, np.median(img)).astype(img.dtype))
    seeds_before = (err_case / "seeds.csv").read_text()
    msg = _one_line_error(capsys, ["seed", str(err_case / "case.toml"), "--hints", str(err_case / "h3.csv")])
    assert "cam_1: 0 car targets identified, 4 needed; 3 candidates unmatched" in msg and "seeds_cam_1.png" in msg
    png = cv2.imread(str(err_case / "seeds_cam_1.png")).astype(int)
    blue = (png[..., 0] > 200) & (png[..., 2] < 80) & (np.abs(png[..., 1] - 160) < 40)   # unmatched candidates
    for ln in cam1_car[1:]:
        u, v = (int(round(float(x))) for x in ln.split(",")[2:])
        assert blue[v - 8:v + 9, u - 8:u + 9].any()
    assert (err_case / "seeds.csv").read_text() == seeds_before     # left unchanged


def test_error_too_few_targets_measured(err_case, capsys):
    """4 car hints orient cam_1, but its frame is blank: nothing measured, one line naming the count."""
    frame0 = err_case / "video" / "cam_1" / "frame_000000.png"
    img = cv2.imread(str(frame0), cv2.IMREAD_UNCHANGED)
    cv2.imwrite(str(frame0), np.full_like(img, 128))
    msg = _one_line_error(capsys, ["seed", str(err_case / "case.toml"), "--hints", str(err_case / "hints.csv")])
    assert msg.startswith("mdh: error: cam_1: 0 car targets identified, 4 needed; see ") and msg.endswith("seeds_cam_1.png")
    rep = json.loads((err_case / "seed_report.json").read_text())
    assert rep["cameras"]["cam_0"]["oriented"] and not rep["cameras"]["cam_1"]["oriented"]


@pytest.mark.parametrize("row, expect", [
    ("cam_0,NOPE,100,100", "unknown target 'NOPE'"),
    ("cam_0,C01,1030,100", "outside the 1024x1024 image"),
    ("cam_9,C01,100,100", "unknown camera 'cam_9'"),
])
def test_error_bad_hint(err_case, capsys, row, expect):
    p = err_case / "bad.csv"
    p.write_text((err_case / "hints.csv").read_text() + row + "\n")
    msg = _one_line_error(capsys, ["seed", str(err_case / "case.toml"), "--hints", str(p)])
    assert expect in msg and "bad.csv" in msg


def test_error_frame_past_end(err_case, capsys):
    msg = _one_line_error(capsys, ["seed", str(err_case / "case.toml"), "--frame", "2",
                                   "--hints", str(err_case / "hints.csv")])
    assert "frame 2 is past the end" in msg and "cam_0" in msg


def test_error_camera_without_calibration(err_case, capsys):
    p = err_case / "case.toml"
    p.write_text("\n".join(ln for ln in p.read_text().splitlines() if ln != 'calibration = "calib/cam_1.json"') + "\n")
    msg = _one_line_error(capsys, ["seed", str(p), "--hints", str(err_case / "hints.csv")])
    assert "[cameras.cam_1] has no calibration" in msg


# ----------------------------------------------------------------------------- units
def test_update_case_text_keeps_the_rest():
    text = ('fps = 1000.0  # c\n[cameras.a]\ncalibration = "x.json"\n\n[tracking]\nalgorithm = "correlation"\n'
            '\n[tracking.targets.C01]\ntarget_radius_px = 5.0\n')
    out = update_case_text(text, "seeds.csv", {"C01": {"polarity": "dark"}, "H 1": {"target_kind": "dot"}})
    raw = tomllib.loads(out)
    assert raw["tracking"]["seeds"] == "seeds.csv" and raw["tracking"]["algorithm"] == "correlation"
    assert raw["tracking"]["targets"]["C01"] == {"target_radius_px": 5.0, "polarity": "dark"}
    assert raw["tracking"]["targets"]["H 1"] == {"target_kind": "dot"}
    assert out.startswith("fps = 1000.0  # c\n")
    raw2 = tomllib.loads(update_case_text('fps = 1.0\n[car]\ntargets = "c.csv"\n', "seeds.csv"))
    assert raw2["tracking"] == {"seeds": "seeds.csv"} and raw2["car"] == {"targets": "c.csv"}


def test_robust_pose_rejects_a_wrong_match():
    rng = np.random.default_rng(2)
    pts = rng.uniform(-300, 300, (10, 3))
    K = np.array([[1000.0, 0, 500], [0, 1000, 400], [0, 0, 1]])
    dist = np.zeros(5)
    R, _ = cv2.Rodrigues(np.array([0.2, -0.3, 0.1]))
    T_true = transform_from(R, [20.0, -10.0, 2000.0])
    uv = project_points(apply_transform(T_true, pts), K, dist)
    uv[3] += (15.0, -7.0)                               # one wrong match, px
    T0 = T_true.copy()
    T0[:3, 3] += (5.0, -5.0, 20.0)                      # a rough start
    ids = [f"P{i}" for i in range(10)]
    T, kept = robust_pose(T0, ids, pts, uv, K, dist)
    assert kept == [i for i in ids if i != "P3"]
    assert np.abs(T[:3, 3] - T_true[:3, 3]).max() < 1e-6          # mm, exact data
    assert np.abs(T[:3, :3] - T_true[:3, :3]).max() < 1e-9


def test_measure_x_corner_on_a_rendered_corner():
    """An ideal X-corner at a known subpixel position (16x supersampled, blurred)."""
    s, u0, v0 = 16, 20.3, 17.6
    yy, xx = np.mgrid[0:48 * s, 0:40 * s]
    xc, yc = (xx + 0.5) / s - 0.5, (yy + 0.5) / s - 0.5     # pixel-centre convention
    a = np.radians(20.0)
    x, y = (xc - u0) * np.cos(a) + (yc - v0) * np.sin(a), -(xc - u0) * np.sin(a) + (yc - v0) * np.cos(a)
    hi = np.where((x > 0) == (y > 0), 40.0, 220.0)
    img = cv2.GaussianBlur(hi.reshape(48, s, 40, s).mean(axis=(1, 3)), (0, 0), 0.8)
    u, v, q = measure_x_corner(img, (u0 + 1.2, v0 - 0.9), 5, 4.0)
    assert abs(u - u0) < 0.05 and abs(v - v0) < 0.05           # px
    assert q > 0.95
    edge = cv2.GaussianBlur(np.where(xc.reshape(48, s, 40, s).mean(axis=(1, 3)) > u0, 40.0, 220.0), (0, 0), 0.8)
    m = measure_x_corner(edge, (u0, v0), 5, 4.0)
    assert m is None or m[2] < 0.2                             # a straight edge is no corner


# ----------------------------------------------------------------------------- real chessboards
#: Reference ``cornerSubPix`` half window, px (15 x 15). OpenCV's samples use 11 (23 x 23): on
#: left02's first row (squares ~28 px, foreshortened, next to the board's white margin) that window
#: pulls the corners 1.6-6.4 px off findChessboardCorners' own corners (which ``mdh seed`` agrees
#: with to 0.1-0.7 px there); 7 stays inside the neighbouring squares and differs from the seed's
#: window (5).
REF_HALF_WINDOW_PX = 7


def _board_corners(gray):
    ok, c = cv2.findChessboardCorners(gray, (9, 6))
    assert ok
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.01)
    w = REF_HALF_WINDOW_PX
    return cv2.cornerSubPix(gray, c, (w, w), (-1, -1), crit).reshape(-1, 2)


@pytest.fixture(scope="module")
def chess_cameras():
    """OpenCV calibrateCamera of each side on its 13 images (5 distortion coefficients)."""
    obj = np.zeros((54, 3), np.float32)
    obj[:, :2] = np.mgrid[0:9, 0:6].T.reshape(-1, 2) * 25.0
    cams = {}
    for side in ("left", "right"):
        views = [_board_corners(cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)) for p in sorted(CHESS.glob(f"{side}*.jpg"))]
        rms, K, dist, _, _ = cv2.calibrateCamera([obj] * len(views), [v.astype(np.float32) for v in views],
                                                 (640, 480), None, None)
        assert rms < 0.6
        cams[side] = Camera(side, (640, 480), K, dist.ravel())
    return cams, obj


@pytest.mark.skipif(not CHESS.is_dir(), reason="real chessboard images not available")
@pytest.mark.parametrize("name", ["left01", "left02", "right05"])
def test_real_chessboard_corners(tmp_path, chess_cameras, name):
    cams, obj = chess_cameras
    gray = cv2.imread(str(CHESS / f"{name}.jpg"), cv2.IMREAD_GRAYSCALE)
    ref = _board_corners(gray)
    (tmp_path / "video").mkdir()
    shutil.copy(CHESS / f"{name}.jpg", tmp_path / "video" / f"{name}.jpg")
    save_camera_json(cams[name[:-2]], tmp_path / "cam.json")
    ids = [f"P{i:02d}" for i in range(54)]
    (tmp_path / "car.csv").write_text("id,x,y,z\n" + "".join(f"{t},{p[0]},{p[1]},{p[2]}\n" for t, p in zip(ids, obj)))
    # a head far behind the camera: its targets are never in view
    (tmp_path / "head.csv").write_text("id,x,y,z\n" + "".join(f"H{i},{x},{y},-5000\n" for i, (x, y) in
                                                               enumerate([(0, 0), (50, 0), (0, 50), (50, 50)])))
    (tmp_path / "case.toml").write_text(
        'fps = 1.0\n[cameras.cam]\ncalibration = "cam.json"\n'
        f'calibration_id = "{name[:-2]}"\nvideo = "video"\n[car]\ntargets = "car.csv"\n'
        '[bodies.head]\ntargets = "head.csv"\n')
    rng = np.random.default_rng(7)
    hinted = (0, 8, 45, 53)                                   # the board's four outer corners
    (tmp_path / "hints.csv").write_text("camera,target,u,v\n" + "".join(
        f"cam,{ids[i]},{ref[i, 0] + rng.normal(0, HINT_SIGMA_PX):.3f},{ref[i, 1] + rng.normal(0, HINT_SIGMA_PX):.3f}\n"
        for i in hinted))
    run = seed_command(tmp_path / "case.toml", hints_path=tmp_path / "hints.csv", corner_half_window_px=5)
    s = run.cameras[0]
    assert "head" in s.not_identified and not s.not_found
    seeds = read_tracks(tmp_path / "seeds.csv")
    got = dict(zip(seeds.target, seeds.uv_px))
    assert sorted(got) == ids                                 # every corner, each named right
    err = np.array([np.hypot(*(got[t] - ref[i])) for i, t in enumerate(ids)])
    assert err.max() < SEED_TOL_PX, err.max()
    assert s.rms_px["car"] < 1.0                              # px: the calibration's own RMS is ~0.4-0.5
