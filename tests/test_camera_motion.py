"""Dynamic cameras on a fitted motion model (``camera_model="smooth"``), against exact truth.

References: a synthetic camera trajectory with known Gaussian noise (unit tests of the smoother),
and ``truth/cameras.csv`` / ``truth/poses.csv`` of :mod:`synthetic.fastcase` cases (integration),
some with a step ("jolt") injected into the true camera poses before the tracks are generated.
"""

import warnings

import numpy as np
import pytest
import trimesh

from mdh_core.errors import MdhInputError
from mdh_core.geometry.transforms import invert_transform, transform_from_rotvec_xyz
from mdh_core.io.case import load_case
from mdh_core.io.tables import read_camera_poses, read_poses, read_tracks
from mdh_core.pipeline.metrics import surface_error_mm
from mdh_core.solve.camera_motion import smooth_camera_track
from mdh_core.solve.solver import solve_case
from synthetic import fastcase
from synthetic.fastcase import SynthSpec, make_case

N_FRAMES = 150
#: Smoothed camera centre RMS error relative to per-frame (dimensionless): about 0.35 seen on the
#: 6DoF fastcase (0.05 vs 0.14 mm), about 0.2 on the synthetic track.
CAMERA_RATIO_MAX = 0.6
#: Head-surface p95 may not get worse than per-frame by more than this (mm; 0.05 mm better seen).
HEAD_P95_SLACK_MM = 0.02
#: Jolt injected into the true camera poses from frame JOLT_FRAME on (deg, mm).
JOLT_FRAME = 75
JOLT_DEG = 0.3
JOLT_MM = 2.0
#: Frames either side of the jolt that are checked for smearing.
JOLT_WINDOW = 5
#: Near the jolt, the smoothed head-surface error may exceed per-frame's worst by at most (mm).
JOLT_HEAD_SLACK_MM = 0.3
#: Near the jolt, the smoothed camera centre error may exceed per-frame's worst by at most (mm);
#: a smeared 2 mm step would be off by about 1 mm.
JOLT_CAMERA_SLACK_MM = 0.1
#: Median sigma_mm vs the actual RMS head-origin error (relative; 1.04 seen on the 6DoF case).
SIGMA_CALIBRATION_REL = 0.25
#: Two static-camera results must agree to this (mm, and dimensionless for rotations).
EXACT_TOL = 1e-9


# ----------------------------------------------------------------------------- the smoother alone
def _noisy_track(rng, n=300, step_at=None):
    """Vibrating camera 1.8 m away: two damped modes, known noise; returns truth, noisy, covariance."""
    t = np.arange(n, dtype=float)          # ms at 1000 fps
    rv = np.c_[1e-3 * np.sin(0.2 * t) * np.exp(-t / 400), 7e-4 * np.sin(0.35 * t + 1), 5e-4 * np.cos(0.1 * t)]
    xyz = np.c_[0.3 * np.sin(0.22 * t), 0.2 * np.cos(0.5 * t) * np.exp(-t / 200), 1800 + 0.1 * np.sin(0.3 * t)]
    if step_at is not None:
        rv[step_at:] += np.radians([0.2, -0.1, 0.1])
        xyz[step_at:] += [1.5, -1.0, 0.8]
    T_car_from_cam = transform_from_rotvec_xyz(rv, xyz)
    sig = np.array([2e-4] * 3 + [0.15] * 3)       # rad, mm: the car-target noise of one frame
    cov_z = np.tile(np.diag(sig ** 2), (n, 1, 1))
    noisy = transform_from_rotvec_xyz(rv + rng.normal(0, 1, (n, 3)) * sig[:3],
                                      xyz + rng.normal(0, 1, (n, 3)) * sig[3:])
    # cov of (w_car, dc) -> cov of (w, v) of T_cam_from_car: (w, v) = -R^T (w_car, dc)
    R = noisy[:, :3, :3]
    A = np.zeros((n, 6, 6))
    A[:, :3, :3] = -np.swapaxes(R, 1, 2)
    A[:, 3:, 3:] = -np.swapaxes(R, 1, 2)
    return t, T_car_from_cam, noisy, A @ cov_z @ np.swapaxes(A, 1, 2)


def test_smoother_reduces_camera_noise():
    rng = np.random.default_rng(3)
    t, truth, noisy, cov = _noisy_track(rng)
    T_s, cov_s, info = smooth_camera_track(t, invert_transform(noisy), cov)
    est = invert_transform(T_s)
    err = np.linalg.norm(est[:, :3, 3] - truth[:, :3, 3], axis=1)
    raw = np.linalg.norm(noisy[:, :3, 3] - truth[:, :3, 3], axis=1)
    assert np.sqrt(np.mean(err ** 2)) < CAMERA_RATIO_MAX * np.sqrt(np.mean(raw ** 2))
    assert len(info["jolt_index"]) == 0
    # the smoothed covariance predicts the error (centre RMS, mm) within a factor of two
    pred = np.sqrt(np.mean(np.trace(cov_s[:, 3:, 3:], axis1=1, axis2=2)))
    assert 0.5 < pred / np.sqrt(np.mean(err ** 2)) < 2.0


def test_smoother_keeps_a_step():
    rng = np.random.default_rng(4)
    k = 140
    t, truth, noisy, cov = _noisy_track(rng, step_at=k)
    T_s, _, info = smooth_camera_track(t, invert_transform(noisy), cov)
    est = invert_transform(T_s)
    assert np.any(np.abs(info["jolt_index"] - k) <= 1)
    err = np.linalg.norm(est[:, :3, 3] - truth[:, :3, 3], axis=1)
    raw = np.linalg.norm(noisy[:, :3, 3] - truth[:, :3, 3], axis=1)
    near = slice(k - JOLT_WINDOW, k + JOLT_WINDOW + 1)
    assert err[near].max() < raw[near].max() + JOLT_CAMERA_SLACK_MM


# ----------------------------------------------------------------------------- through solve_case
def _jolt(monkeypatch):
    orig = fastcase.camera_poses_truth

    def with_jolt(spec, frames):
        out = orig(spec, frames)
        J = transform_from_rotvec_xyz(np.radians(JOLT_DEG) * np.array([[0.6, -0.8, 0.3]]),
                                      JOLT_MM * np.array([[0.5, 0.7, -0.5]]))[0]
        m = np.asarray(frames) >= JOLT_FRAME
        for T in out.values():
            T[m] = T[m] @ J
        return out

    monkeypatch.setattr(fastcase, "camera_poses_truth", with_jolt)


def _errors(d, res):
    """Per-frame head-surface error (mm) and first camera's centre error (mm), with their frames."""
    truth = read_poses(d / "truth" / "poses.csv")["head"]
    ti = {f: i for i, f in enumerate(truth.frame)}
    head = res.bodies[0]
    mesh = trimesh.load(d / "meshes" / "head.ply")
    surf = surface_error_mm(head.T_car_from_body, truth.T_car_from_body[[ti[f] for f in head.frame]], mesh.vertices)
    cam = res.cameras[0]
    tc = read_camera_poses(d / "truth" / "cameras.csv")[cam.name]
    ci = {f: i for i, f in enumerate(tc.frame)}
    cerr = np.linalg.norm(cam.T_car_from_body[:, :3, 3] - tc.T_car_from_body[[ci[f] for f in cam.frame], :3, 3], axis=1)
    return head.frame, surf, cam.frame, cerr


def _both(d):
    case = load_case(d / "case.toml")
    tracks = read_tracks(d / "tracks.csv")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return [(res, _errors(d, res)) for res in
                (solve_case(case, tracks), solve_case(case, tracks, camera_model="smooth"))]


@pytest.fixture(scope="module")
def six_dof(tmp_path_factory):
    d = tmp_path_factory.mktemp("cm6")
    make_case(SynthSpec(n_frames=N_FRAMES, n_cameras=1, seed=11), d)
    return _both(d) + [d]


def test_6dof_camera_better_head_not_worse(six_dof):
    (_, (_, s_pf, _, c_pf)), (_, (_, s_sm, _, c_sm)), _ = six_dof
    assert np.sqrt(np.mean(c_sm ** 2)) < CAMERA_RATIO_MAX * np.sqrt(np.mean(c_pf ** 2))
    assert np.percentile(s_sm, 95) <= np.percentile(s_pf, 95) + HEAD_P95_SLACK_MM


def test_6dof_sigma_calibrated(six_dof):
    """The head's sigma_mm (camera covariance propagated) matches its actual origin error."""
    _, (res, _), d = six_dof
    head = res.bodies[0]
    truth = read_poses(d / "truth" / "poses.csv")["head"]
    ti = {f: i for i, f in enumerate(truth.frame)}
    err = np.linalg.norm(head.T_car_from_body[:, :3, 3] - truth.T_car_from_body[[ti[f] for f in head.frame], :3, 3], axis=1)
    assert np.median(head.extra["sigma_mm"]) == pytest.approx(np.sqrt(np.mean(err ** 2)), rel=SIGMA_CALIBRATION_REL)


def test_6dof_jolt_not_smeared(tmp_path, monkeypatch):
    _jolt(monkeypatch)
    make_case(SynthSpec(n_frames=N_FRAMES, n_cameras=1, seed=11), tmp_path)
    (_, (f_pf, s_pf, cf_pf, c_pf)), (_, (f_sm, s_sm, cf_sm, c_sm)) = _both(tmp_path)

    def near(frames):
        return np.abs(frames - JOLT_FRAME) <= JOLT_WINDOW

    assert c_sm[near(cf_sm)].max() < c_pf[near(cf_pf)].max() + JOLT_CAMERA_SLACK_MM
    assert s_sm[near(f_sm)].max() < s_pf[near(f_pf)].max() + JOLT_HEAD_SLACK_MM
    assert np.percentile(s_sm, 95) <= np.percentile(s_pf, 95) + HEAD_P95_SLACK_MM


def test_two_cameras_3d_not_worse(tmp_path):
    make_case(SynthSpec(n_frames=N_FRAMES, n_cameras=2, camera_angle_deg=25, seed=12), tmp_path)
    (_, (_, s_pf, _, c_pf)), (_, (_, s_sm, _, c_sm)) = _both(tmp_path)
    assert np.percentile(s_sm, 95) <= np.percentile(s_pf, 95) + HEAD_P95_SLACK_MM
    assert np.sqrt(np.mean(c_sm ** 2)) < CAMERA_RATIO_MAX * np.sqrt(np.mean(c_pf ** 2))


def test_static_cameras_untouched(tmp_path):
    """All static: nothing changes; mixed: the static camera keeps its one pose, the dynamic one moves."""
    make_case(SynthSpec(n_frames=40, n_cameras=2, static_cameras=(0, 1), seed=5), tmp_path / "all")
    (pf, _), (sm, _) = _both(tmp_path / "all")
    for a, b in zip(pf.cameras, sm.cameras):
        np.testing.assert_allclose(a.T_car_from_body, b.T_car_from_body, atol=EXACT_TOL)
    np.testing.assert_allclose(pf.bodies[0].T_car_from_body, sm.bodies[0].T_car_from_body, atol=EXACT_TOL)
    make_case(SynthSpec(n_frames=40, n_cameras=2, static_cameras=(0,), seed=5), tmp_path / "mixed")
    (pf, _), (sm, _) = _both(tmp_path / "mixed")
    np.testing.assert_allclose(pf.cameras[0].T_car_from_body, sm.cameras[0].T_car_from_body, atol=EXACT_TOL)
    assert np.abs(pf.cameras[1].T_car_from_body - sm.cameras[1].T_car_from_body).max() > EXACT_TOL


def test_bad_camera_model(tmp_path):
    make_case(SynthSpec(n_frames=10, n_cameras=2, seed=6), tmp_path)
    case = load_case(tmp_path / "case.toml")
    tracks = read_tracks(tmp_path / "tracks.csv")
    with pytest.raises(MdhInputError, match="unknown camera model"):
        solve_case(case, tracks, camera_model="spline")
    with pytest.raises(MdhInputError, match="joint estimator"):
        solve_case(case, tracks, camera_model="smooth", estimator="two_step")


def test_camera_model_from_the_case_file(tmp_path):
    """``[solve] camera_model = "smooth"`` in the case is what solve_case does without the argument
    (bit for bit the same as asking for it), and the argument overrides the case."""
    make_case(SynthSpec(n_frames=30, n_cameras=2, static_cameras=(0,), seed=5), tmp_path)
    plain = tmp_path / "case.toml"
    smooth = tmp_path / "case_smooth.toml"
    smooth.write_text(plain.read_text() + '\n[solve]\ncamera_model = "smooth"\n')
    case_plain, case_smooth = load_case(plain), load_case(smooth)
    assert case_plain.solve.camera_model == "per_frame" and case_smooth.solve.camera_model == "smooth"
    tracks = read_tracks(tmp_path / "tracks.csv")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        asked = solve_case(case_plain, tracks, camera_model="smooth")
        from_case = solve_case(case_smooth, tracks)
        overridden = solve_case(case_smooth, tracks, camera_model="per_frame")
        default = solve_case(case_plain, tracks)
    np.testing.assert_array_equal(from_case.cameras[1].T_car_from_body, asked.cameras[1].T_car_from_body)
    np.testing.assert_array_equal(from_case.bodies[0].T_car_from_body, asked.bodies[0].T_car_from_body)
    np.testing.assert_array_equal(overridden.cameras[1].T_car_from_body, default.cameras[1].T_car_from_body)
    assert np.abs(asked.cameras[1].T_car_from_body - default.cameras[1].T_car_from_body).max() > EXACT_TOL
    bad = tmp_path / "case_bad.toml"
    bad.write_text(plain.read_text() + '\n[solve]\ncamera_model = "spline"\n')
    with pytest.raises(MdhInputError, match=r"\[solve\] camera_model = 'spline'"):
        load_case(bad)
