"""Tests of synthetic.fastcase: written files against independent references.

References: cv2.projectPoints (projection), the closed-form trajectory re-implemented here with
explicit rotation matrices, the ellipsoid equation, a brute-force re-evaluation of the
visibility rule (occlusion by sampling points along the viewing ray), numpy statistics.
"""

import math
import tomllib

import cv2
import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from mdh_core.geometry.camera import load_camera_json
from mdh_core.io.case import load_case
from mdh_core.errors import MdhInputError
from mdh_core.io.tables import read_camera_poses, read_points, read_poses, read_tracks
from synthetic.fastcase import (
    IMAGE_MARGIN_PX,
    MAX_VIEW_ANGLE_DEG,
    SynthSpec,
    generate,
    make_case,
    nominal_T_car_from_cam,
)
from synthetic.world import (
    HEAD_OCCLUSION_INFLATE,
    HEAD_SEMI_AXES_MM,
    SEED_OFFSET_MAX_PX,
    WHEEL_MAJOR_RADIUS_MM,
    WHEEL_MINOR_RADIUS_MM,
    head_pose_truth,
)

#: Exact projections must agree with cv2.projectPoints to this (px).
PROJ_TOL_PX = 1e-9
#: Closed-form poses in the file vs the formula re-implemented here (mm, dimensionless).
POSE_TOL = 1e-9


def _T_from_row(q_wxyz, xyz):
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(np.r_[q_wxyz[1:], q_wxyz[0]]).as_matrix()
    T[:3, 3] = xyz
    return T


def _rows_dict(tracks):
    return {(int(f), c, t): uv for f, c, t, uv in zip(tracks.frame, tracks.camera, tracks.target, tracks.uv_px)}


class Loaded:
    """A case written by make_case and read back through the contract readers."""

    def __init__(self, spec, out_dir):
        self.spec = spec
        self.case_path = make_case(spec, out_dir)
        self.dir = self.case_path.parent
        self.case = load_case(self.case_path, need_meshes=True)
        self.raw = tomllib.loads(self.case_path.read_text())
        ids = self.case.all_target_ids()
        cams = list(self.case.cameras)
        self.tracks = read_tracks(self.dir / "tracks.csv", cameras=cams, targets=ids)
        self.truth = read_tracks(self.dir / "truth" / "tracks.csv", cameras=cams, targets=ids)
        self.seeds = read_tracks(self.dir / "seeds.csv", cameras=cams, targets=ids)
        self.outliers = read_tracks(self.dir / "truth" / "outliers.csv", cameras=cams, targets=ids)
        self.poses = read_poses(self.dir / "truth" / "poses.csv")["head"]
        self.cam_poses = read_camera_poses(self.dir / "truth" / "cameras.csv")
        self.car = read_points(self.dir / "targets" / "car.csv")
        self.head = read_points(self.dir / "targets" / "head.csv")
        # poses rebuilt from the raw quaternion rows with scipy, independent of mdh transforms
        self.T_head = self._pose_matrices(self.dir / "truth" / "poses.csv", "body", "head")
        self.T_cam = {c: self._pose_matrices(self.dir / "truth" / "cameras.csv", "camera", c) for c in cams}

    def _pose_matrices(self, path, key, name):
        import csv

        with open(path, newline="") as f:
            rows = [r for r in csv.DictReader(f) if r[key] == name]
        rows.sort(key=lambda r: int(r["frame"]))
        assert [int(r["frame"]) for r in rows] == list(range(self.spec.n_frames))
        return np.stack([
            _T_from_row(np.array([float(r[k]) for k in ("qw", "qx", "qy", "qz")]),
                        np.array([float(r[k]) for k in "xyz"]))
            for r in rows
        ])

    def points_car(self, frame, target):
        if target in self.car.ids:
            return self.car.subset([target])[0]
        p = self.head.subset([target])[0]
        T = self.T_head[frame]
        return T[:3, :3] @ p + T[:3, 3]


@pytest.fixture(scope="module")
def two_cam(tmp_path_factory):
    return Loaded(SynthSpec(), tmp_path_factory.mktemp("two_cam"))


@pytest.fixture(scope="module")
def one_cam(tmp_path_factory):
    return Loaded(SynthSpec(n_cameras=1, seed=3), tmp_path_factory.mktemp("one_cam"))


@pytest.fixture(scope="module")
def moving(tmp_path_factory):
    """Off-board cameras, sled moving 300 mm, an outlier, odd frame count."""
    spec = SynthSpec(n_frames=151, car_motion_mm=300.0, outlier_px=6.0, seed=7)
    return Loaded(spec, tmp_path_factory.mktemp("moving"))


@pytest.fixture(params=["two_cam", "one_cam", "moving"])
def any_case(request):
    return request.getfixturevalue(request.param)


# ----------------------------------------------------------------------------- files and loading
def test_layout_and_loading(two_cam):
    d = two_cam.dir
    for rel in ("case.toml", "calib/cam_0.json", "calib/cam_1.json", "calib/cam_0_with_pose.json",
                "targets/car.csv", "targets/head.csv", "meshes/head.ply", "meshes/steering_wheel.stl",
                "tracks.csv", "seeds.csv", "truth/poses.csv", "truth/cameras.csv", "truth/tracks.csv"):
        assert (d / rel).is_file(), rel
    c = two_cam.case
    assert c.fps == 1000.0
    assert sorted(c.cameras) == ["cam_0", "cam_1"]
    assert all(cs.orientation == "dynamic" and cs.calibration.T_car_from_cam is None for cs in c.cameras.values())
    assert c.bodies["head"].method == "auto" and c.bodies["head"].mesh.is_file()
    assert c.objects["steering_wheel"].mesh.is_file()
    assert c.tracking.algorithm == "correlation_advanced" and c.tracking.seeds.is_file()
    assert len(c.car_targets) == 12 and len(c.bodies["head"].targets) == 8
    assert all(t.startswith("C") for t in c.car_targets.ids)
    assert all(t.startswith("H") for t in c.bodies["head"].targets.ids)
    assert not (set(c.car_targets.ids) & set(c.bodies["head"].targets.ids))
    # car targets spread in 3-D: RMS distance from their best-fit plane well above zero (mm)
    sv = np.linalg.svd(c.car_targets.xyz_mm - c.car_targets.xyz_mm.mean(axis=0), compute_uv=False)
    assert sv[2] / math.sqrt(len(c.car_targets)) > 100.0
    assert np.isfinite(two_cam.tracks.quality).all()
    assert ((two_cam.tracks.quality > 0) & (two_cam.tracks.quality <= 1)).all()
    # time_ms = frame * 1000 / fps
    np.testing.assert_allclose(two_cam.poses.time_ms, two_cam.poses.frame * 1000.0 / c.fps, rtol=0, atol=1e-12)


def test_with_pose_json_holds_frame0_pose(two_cam):
    for cam_id in two_cam.case.cameras:
        cam = load_camera_json(two_cam.dir / "calib" / f"{cam_id}_with_pose.json")
        np.testing.assert_allclose(cam.T_car_from_cam, two_cam.T_cam[cam_id][0], atol=1e-9)
        bare = two_cam.case.cameras[cam_id].calibration
        np.testing.assert_array_equal(cam.K, bare.K)
        np.testing.assert_array_equal(cam.dist, bare.dist)


def test_deterministic_given_seed(tmp_path):
    a = make_case(SynthSpec(n_frames=20), tmp_path / "a").parent
    b = make_case(SynthSpec(n_frames=20), tmp_path / "b").parent
    c = make_case(SynthSpec(n_frames=20, seed=1), tmp_path / "c").parent
    for rel in ("tracks.csv", "seeds.csv", "truth/cameras.csv", "targets/car.csv", "targets/head.csv"):
        assert (a / rel).read_bytes() == (b / rel).read_bytes(), rel
    assert (a / "tracks.csv").read_bytes() != (c / "tracks.csv").read_bytes()


# ----------------------------------------------------------------------------- projections
def test_truth_tracks_equal_cv2_projection(any_case):
    L = any_case
    worst = 0.0
    for cam_id, cs in L.case.cameras.items():
        K, dist = cs.calibration.K, cs.calibration.dist
        m = L.truth.camera == cam_id
        for f in np.unique(L.truth.frame[m]):
            rows = np.flatnonzero(m & (L.truth.frame == f))
            pts = np.stack([L.points_car(int(f), L.truth.target[i]) for i in rows])
            # into the camera frame with the exact matrix: cv2.Rodrigues loses ~1e-2 px near the
            # 180 deg camera rotations of a side view, so rvec = tvec = 0 is passed to OpenCV
            T_cam_from_car = np.linalg.inv(L.T_cam[cam_id][f])
            pts_cam = pts @ T_cam_from_car[:3, :3].T + T_cam_from_car[:3, 3]
            uv, _ = cv2.projectPoints(pts_cam.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, dist)
            worst = max(worst, np.abs(uv.reshape(-1, 2) - L.truth.uv_px[rows]).max())
    assert worst < PROJ_TOL_PX, f"truth differs from cv2.projectPoints by {worst:.3g} px"


def test_noise_statistics(two_cam):
    L = two_cam
    truth = _rows_dict(L.truth)
    assert len(L.tracks) == len(L.truth)
    res = np.array([uv - truth[(int(f), c, t)] for f, c, t, uv in
                    zip(L.tracks.frame, L.tracks.camera, L.tracks.target, L.tracks.uv_px)])
    sigma = L.spec.pixel_noise_px
    assert abs(res.std() / sigma - 1.0) < 0.10
    assert np.all(np.abs(res.mean(axis=0)) < 0.1 * sigma)
    assert len(L.outliers) == 0


def test_outlier_rows(moving):
    L = moving
    assert len(L.outliers) > 0
    truth = _rows_dict(L.truth)
    noisy = _rows_dict(L.tracks)
    out_keys = {(int(f), c, t) for f, c, t in zip(L.outliers.frame, L.outliers.camera, L.outliers.target)}
    assert len({k[1:] for k in out_keys}) == 1  # one target in one camera
    cam, tgt = next(iter(out_keys))[1:]
    assert cam == "cam_0" and tgt in L.car.ids
    facts = L.raw["synth"]["truth"]
    assert facts["outlier_target"] == tgt and sorted(facts["outlier_frames"]) == sorted(k[0] for k in out_keys)
    sigma, amp = L.spec.pixel_noise_px, L.spec.outlier_px
    for k in out_keys:
        np.testing.assert_allclose(L.outliers.uv_px[L.outliers.frame == k[0]][0], noisy[k])
        assert abs(np.linalg.norm(noisy[k] - truth[k]) - amp) < 6 * sigma
    others = np.array([np.linalg.norm(noisy[k] - truth[k]) for k in noisy if k not in out_keys])
    assert others.max() < 6 * sigma


def test_seeds(any_case):
    L = any_case
    truth = _rows_dict(L.truth)
    first = {}
    for f, c, t in zip(L.truth.frame, L.truth.camera, L.truth.target):
        first[(c, t)] = min(first.get((c, t), f), f)
    seeds = {(c, t): (int(f), uv) for f, c, t, uv in zip(L.seeds.frame, L.seeds.camera, L.seeds.target, L.seeds.uv_px)}
    assert set(seeds) == set(first)
    off = []
    for key, (f, uv) in seeds.items():
        assert f == first[key]
        off.append(np.linalg.norm(uv - truth[(f, *key)]))
    off = np.array(off)
    assert off.max() <= SEED_OFFSET_MAX_PX + 1e-12
    assert off.max() > 0.5  # the seeds really are perturbed


# ----------------------------------------------------------------------------- geometry
def test_head_trajectory_closed_form(tmp_path):
    spec = SynthSpec(n_frames=201)
    L = Loaded(spec, tmp_path)

    def Rz(a):
        c, s = math.cos(a), math.sin(a)
        return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])

    def Ry(a):
        c, s = math.cos(a), math.sin(a)
        return np.array([[c, 0, s], [0, 1.0, 0], [-s, 0, c]])

    def Rx(a):
        c, s = math.cos(a), math.sin(a)
        return np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])

    def ramp(u, a, b):
        s = min(max((u - a) / (b - a), 0.0), 1.0)
        return 0.5 * (1 - math.cos(math.pi * s))

    def bump(u, a, b):
        s = min(max((u - a) / (b - a), 0.0), 1.0)
        return 0.5 * (1 - math.cos(2 * math.pi * s))

    for f in range(0, 201, 5):
        u = f / 200
        lunge = ramp(u, 0.10, 0.55) - 0.4 * ramp(u, 0.55, 0.95)
        side = bump(u, 0.15, 0.90)
        pitch = -35 * (ramp(u, 0.15, 0.60) - 0.7 * ramp(u, 0.60, 0.95))
        R = Rz(math.radians(4 * side)) @ Ry(math.radians(pitch)) @ Rx(math.radians(-3 * side))
        t = np.array([250 * lunge, 12 * side, -700 + 50 * lunge])
        np.testing.assert_allclose(L.T_head[f][:3, :3], R, atol=POSE_TOL)
        np.testing.assert_allclose(L.T_head[f][:3, 3], t, atol=POSE_TOL)
    # landmarks: rest, lunge peak (u = 0.55), pitch peak (u = 0.60), end (u = 1)
    rest = np.eye(4)
    rest[2, 3] = -700.0
    np.testing.assert_allclose(L.T_head[0], rest, atol=POSE_TOL)
    assert abs(L.T_head[110][0, 3] - 250.0) < POSE_TOL
    assert abs(L.T_head[200][0, 3] - 150.0) < POSE_TOL
    nose = L.T_head[120][:3, :3] @ [1.0, 0, 0]  # nose down (+z) by 35 deg (yaw 4 deg besides)
    assert abs(math.degrees(math.asin(nose[2])) - 35.0) < 1e-9
    np.testing.assert_allclose(head_pose_truth(np.arange(201), 201), L.T_head, atol=POSE_TOL)


def test_optical_axis_angle(two_cam):
    for angle in (20.0, 30.0, 45.0):
        T = nominal_T_car_from_cam(SynthSpec(camera_angle_deg=angle))
        assert abs(math.degrees(math.acos(T[0, :3, 2] @ T[1, :3, 2])) - angle) < 1e-9
    z0 = two_cam.T_cam["cam_0"][:, :3, 2]
    z1 = two_cam.T_cam["cam_1"][:, :3, 2]
    ang = np.degrees(np.arccos(np.clip(np.sum(z0 * z1, axis=1), -1, 1)))
    assert np.abs(ang - two_cam.spec.camera_angle_deg).max() < 0.1
    # both cameras are on the driver side (-y), level or above the head, looking at it
    for T in two_cam.T_cam.values():
        assert T[0, 1, 3] < -1000 and T[0, 2, 3] < -700


def test_camera_motion(moving):
    spec = moving.spec
    for cam_id, T in moving.T_cam.items():
        dx = T[:, 0, 3] - T[0, 0, 3]
        assert abs(dx[-1] - spec.car_motion_mm) < 2 * math.sqrt(3) * spec.vibration_amp_mm
        # only x changes beyond vibration, and the motion is monotone up to vibration
        assert np.abs(T[:, 1:3, 3] - T[0, 1:3, 3]).max() < 2 * math.sqrt(3) * spec.vibration_amp_mm + 1e-9
    onboard = generate(SynthSpec(onboard=True, n_frames=100))
    amp = math.radians(onboard.spec.vibration_amp_deg) * math.sqrt(3)
    for T in onboard.T_car_from_cam.values():
        R_mean = Rotation.from_matrix(T[:, :3, :3]).mean().as_matrix()
        dev = np.linalg.norm(Rotation.from_matrix(np.swapaxes(T[:, :3, :3], 1, 2) @ R_mean).as_rotvec(), axis=1)
        assert dev.max() < 2 * amp and dev.max() > 0.2 * amp  # vibrates, within the amplitude
    still = generate(SynthSpec(vibration_amp_deg=0.0, vibration_amp_mm=0.0, n_frames=30))
    for T in still.T_car_from_cam.values():
        assert np.abs(T - T[0]).max() < 1e-12


def test_head_targets_on_ellipsoid_and_meshes(two_cam):
    a = np.asarray(HEAD_SEMI_AXES_MM)
    p = two_cam.head.xyz_mm
    np.testing.assert_allclose(np.sum((p / a) ** 2, axis=1), 1.0, atol=1e-12)
    assert np.all(p[:, 1] < -40)  # on the driver-side flank, facing the cameras
    head = trimesh.load(two_cam.case.bodies["head"].mesh)
    assert 5000 <= len(head.vertices) <= 20000 and head.is_watertight
    lo, hi = head.bounds
    np.testing.assert_allclose(hi[1:] - lo[1:], [155.0, 230.0], atol=1e-6)
    assert lo[0] == pytest.approx(-100.0) and 105.0 < hi[0] < 125.0  # nose bump in front
    # the targets are on the faceted mesh too (facet sag of a 10k-vertex ellipsoid < 0.1 mm)
    _, dist, _ = trimesh.proximity.closest_point_naive(head, p)
    assert dist.max() < 0.1
    wheel = trimesh.load(two_cam.case.objects["steering_wheel"].mesh)
    assert wheel.is_watertight
    assert wheel.bounds[1, 1] - wheel.bounds[0, 1] == pytest.approx(2 * (WHEEL_MAJOR_RADIUS_MM + WHEEL_MINOR_RADIUS_MM))
    assert wheel.bounds[0, 0] > 200.0  # in front of the head at rest (head front at x ~ +114)


@pytest.fixture(scope="module")
def stress(tmp_path_factory):
    """Wide camera spread, every car candidate, many head targets: the visibility rule bites."""
    spec = SynthSpec(n_frames=60, n_car_targets=47, n_head_targets=20, camera_angle_deg=100.0, seed=2)
    return Loaded(spec, tmp_path_factory.mktemp("stress"))


@pytest.mark.parametrize("name", ["two_cam", "stress"])
def test_visibility_rule_brute_force(name, request):
    """Every truth row satisfies the rule, and every (frame, camera, target) satisfying it has a row
    (except the handover drops); occlusion checked by sampling points along the ray."""
    L = request.getfixturevalue(name)
    n_hidden = n_away = n_outside = 0
    a = np.asarray(HEAD_SEMI_AXES_MM)
    cos_max = math.cos(math.radians(MAX_VIEW_ANGLE_DEG))
    truth = set(_rows_dict(L.truth))
    facts = L.raw["synth"]["truth"]
    frames = range(0, L.spec.n_frames, 7)
    s = np.linspace(0.0, 1.0, 400)[1:-1]
    head_n = L.head.xyz_mm / a**2
    head_n /= np.linalg.norm(head_n, axis=1, keepdims=True)
    for cam_id, cs in L.case.cameras.items():
        w, h = cs.calibration.image_size
        for f in frames:
            T = L.T_cam[cam_id][f]
            C = T[:3, 3]
            T_cam_from_car = np.linalg.inv(T)
            for ids, is_head in ((L.car.ids, False), (L.head.ids, True)):
                pts = np.stack([L.points_car(f, t) for t in ids])
                pts_cam = pts @ T_cam_from_car[:3, :3].T + T_cam_from_car[:3, 3]
                uv, _ = cv2.projectPoints(pts_cam.reshape(-1, 1, 3), np.zeros(3), np.zeros(3),
                                          cs.calibration.K, cs.calibration.dist)
                uv = uv.reshape(-1, 2)
                inside = ((uv >= IMAGE_MARGIN_PX) & (uv <= np.array([w, h]) - 1 - IMAGE_MARGIN_PX)).all(axis=1)
                if is_head:
                    n = head_n @ L.T_head[f][:3, :3].T
                    facing = np.sum(n * (C - pts), axis=1) / np.linalg.norm(C - pts, axis=1) > cos_max
                    ok = inside & facing
                    n_away += int(np.sum(inside & ~facing))
                else:
                    # car target normals point at the mean frame-0 camera centre (documented)
                    n = np.mean([T_c[0, :3, 3] for T_c in L.T_cam.values()], axis=0) - pts
                    facing = np.sum(n * (C - pts), axis=1) / np.linalg.norm(C - pts, axis=1) / np.linalg.norm(n, axis=1) > cos_max
                    inside &= facing
                    # samples along the ray camera -> target, expressed in head frame
                    Th = np.linalg.inv(L.T_head[f])
                    ray = C + s[None, :, None] * (pts[:, None, :] - C)
                    rh = ray @ Th[:3, :3].T + Th[:3, 3]
                    hidden = (np.sum((rh / (HEAD_OCCLUSION_INFLATE * a)) ** 2, axis=2) < 1).any(axis=1)
                    ok = inside & ~hidden
                    n_hidden += int(np.sum(inside & hidden))
                n_outside += int(np.sum(~inside))
                for t, v in zip(ids, ok):
                    if t == facts.get("handover_lost_target") and f >= facts["handover_lost_from_frame"]:
                        v = False
                    if t == facts.get("handover_new_target") and f < facts["handover_new_from_frame"]:
                        v = False
                    assert ((f, cam_id, t) in truth) == bool(v), (f, cam_id, t)
    if name == "stress":  # the rule's three exclusions really occur, so this test can fail
        assert n_hidden > 0 and n_away > 0 and n_outside > 0, (n_hidden, n_away, n_outside)


def test_handover(two_cam):
    L = two_cam
    facts = L.raw["synth"]["truth"]
    n = L.spec.n_frames
    lost, new = facts["handover_lost_target"], facts["handover_new_target"]
    assert lost != new and lost in L.head.ids and new in L.head.ids
    assert facts["handover_lost_from_frame"] == round(0.6 * n) and facts["handover_new_from_frame"] == round(0.4 * n)
    for tr in (L.truth, L.tracks):
        for cam_id in L.case.cameras:
            fl = tr.frame[(tr.target == lost) & (tr.camera == cam_id)]
            fn = tr.frame[(tr.target == new) & (tr.camera == cam_id)]
            assert fl.min() == 0 and fl.max() == facts["handover_lost_from_frame"] - 1
            assert fn.min() == facts["handover_new_from_frame"] and fn.max() == n - 1
    no = generate(SynthSpec(n_frames=40, handover=False))
    assert no.handover == {}


def test_enough_targets_every_frame(any_case):
    L = any_case
    owner = L.case.target_owner()
    for cam_id in L.case.cameras:
        for f in range(L.spec.n_frames):
            m = (L.truth.frame == f) & (L.truth.camera == cam_id)
            who = [owner[t] for t in L.truth.target[m]]
            assert who.count("car") >= 6, (cam_id, f)
            assert who.count("head") >= 4, (cam_id, f)


@pytest.mark.parametrize("kw", [dict(onboard=True), dict(n_cameras=3, camera_angle_deg=25.0),
                                dict(n_cameras=1, car_motion_mm=200.0)])
def test_enough_targets_variants(kw):
    sc = generate(SynthSpec(n_frames=60, **kw))
    car = set(sc.car_targets.ids)
    tr = sc.truth_tracks
    for cam in sc.cameras:
        for f in sc.frames:
            m = (tr.frame == f) & (tr.camera == cam.id)
            n_car = sum(t in car for t in tr.target[m])
            assert n_car >= 6 and m.sum() - n_car >= 4, (kw, cam.id, f)


@pytest.mark.parametrize("kw", [dict(n_frames=1), dict(n_cameras=0), dict(fps=0.0), dict(pixel_noise_px=-1.0),
                                dict(onboard=True, car_motion_mm=10.0), dict(n_car_targets=3),
                                dict(n_head_targets=4), dict(n_cameras=3, camera_angle_deg=90.0)])
def test_bad_spec_raises(kw):
    with pytest.raises(MdhInputError) as exc:
        SynthSpec(**kw)
    assert "\n" not in str(exc.value)
