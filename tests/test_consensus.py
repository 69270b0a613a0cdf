"""Consensus check of the robust stage (mdh_core/solve/consensus.py): a gross outlier among few
observations of the head must be rejected, not kept while good observations are dropped.

Scenes from ``tests/test_pose.scene`` (analytic cameras 1800 mm from the head, f = 1400 px, head
targets on a 90 mm sphere, 12 car targets, noise-free), frame 1 of 2: the observation of head
target H0 in camera cam_0 is displaced by a gross offset (px).
"""

import numpy as np
import pytest

from mdh_core.geometry.transforms import invert_transform, rotation_angle_deg
from mdh_core.solve.pose import solve_joint
from mdh_core.solve.solver import _pnp, build_observations, solve_case
from tests.test_pose import scene

#: Noise-free observations: the recovered pose must be exact to solver precision (mm, deg).
EXACT_MM, EXACT_DEG = 1e-3, 1e-4


def _displaced(n_head, angles, seed, disp_px):
    case, tracks, T_head, _, _, _ = scene(n_frames=2, angles_deg=angles, seed=seed, n_head=n_head)
    m = (tracks.frame == 1) & (tracks.camera == "cam_0") & (tracks.target == "H0")
    assert m.sum() == 1
    tracks.uv_px[m] += disp_px
    return case, tracks, T_head


def _joint(case, tracks):
    """solve_joint on the scene, initial poses as solve_case makes them (SQPnP on all observations)."""
    frames = np.unique(tracks.frame)
    obs, cam_ids, _ = build_observations(case, tracks, frames)
    F, C = len(frames), len(cam_ids)
    K = [case.cameras[c].calibration.K for c in cam_ids]
    dist = [case.cameras[c].calibration.dist for c in cam_ids]
    Tc0 = np.zeros((F, C, 4, 4))
    Tb0 = np.zeros((F, 1, 4, 4))
    for f in range(F):
        for c in range(C):
            m = (obs.frame == f) & (obs.camera == c) & (obs.body < 0)
            Tc0[f, c] = _pnp(obs.pts_mm[m], obs.uv_px[m], K[c], dist[c], "cam")
        m = (obs.frame == f) & (obs.camera == 0) & (obs.body == 0)
        Tb0[f, 0] = invert_transform(Tc0[f, 0]) @ _pnp(obs.pts_mm[m], obs.uv_px[m], K[0], dist[0], "head")
    res = solve_joint(obs, Tc0, Tb0, np.ones(C, bool), np.ones((F, C), bool), np.ones((F, 1), bool), K, dist)
    head1 = np.flatnonzero((obs.frame == 1) & (obs.body == 0))
    outlier = head1[(obs.camera[head1] == 0) & (obs.target[head1] == "H0")]
    return res, head1, outlier


def _errors(T, T_true):
    return float(np.linalg.norm(T[:3, 3] - T_true[:3, 3])), float(rotation_angle_deg(T, T_true))


@pytest.mark.parametrize("n_head, angles, seed, disp", [
    # main (ac968d9) solve_joint: kept H0 (the outlier), H1, H2, H5 and rejected the good H3 and H4:
    # 165.9 mm / 13.4 deg off (mdh solve: status rejected)
    (6, (0,), 6, (0.0, 30.0)),
    # main: the same wrong set kept (H0, H1, H2, H5), 235.4 mm / 19.2 deg off (rejected)
    (6, (0,), 6, (-35.0, 0.0)),
    # main, 2 cameras (8 observations of 4 targets): all 8 rejected, no head pose in the frame
    (4, (-15, 15), 0, (30.0, 0.0)),
])
def test_outlier_is_rejected_and_good_observations_kept(n_head, angles, seed, disp):
    case, tracks, T_head = _displaced(n_head, angles, seed, np.array(disp))
    res, head1, outlier = _joint(case, tracks)
    assert res.body_ok[1, 0]
    assert not res.inlier[outlier].any()
    good = np.setdiff1d(head1, outlier)
    assert res.inlier[good].all(), f"good observations dropped: {np.flatnonzero(~res.inlier[good])}"
    err_mm, err_deg = _errors(res.T_car_from_body[1, 0], T_head[1])
    assert err_mm < EXACT_MM and err_deg < EXACT_DEG, (err_mm, err_deg)
    assert not res.body_ambiguous[1, 0]


def test_cli_path_gives_the_true_pose():
    """Through solve_case (the path of `mdh solve`): the frame has its true pose from all 5 good
    observations (main: 4 observations, the outlier among them, 165.9 mm off, status rejected)."""
    case, tracks, T_head = _displaced(6, (0,), 6, np.array([0.0, 30.0]))
    body = solve_case(case, tracks).bodies[0]
    i = int(np.flatnonzero(body.frame == 1)[0])
    assert body.extra["n_obs"][i] == 5
    err_mm, err_deg = _errors(body.T_car_from_body[i], T_head[1])
    assert err_mm < EXACT_MM and err_deg < EXACT_DEG


def test_outlier_that_cannot_be_told_is_flagged():
    """5 observations in one camera, H0 (15, 10) px off: leaving out H0 and leaving out H3 give two
    4-observation sets that poses fit equally well (exactly), so the image cannot tell the
    outlier: the frame must come out ``suspect``, never ``ok`` (main: kept H0, rejected H3,
    372.1 mm / 8.4 deg off, status rejected; here the true pose, flagged suspect)."""
    case, tracks, _ = _displaced(5, (0,), 0, np.array([15.0, 10.0]))
    res, _, _ = _joint(case, tracks)
    assert res.body_ambiguous[1, 0]
    body = solve_case(case, tracks).bodies[0]
    i = np.flatnonzero(body.frame == 1)
    assert len(i) == 0 or body.extra["status"][i[0]] != "ok"


def _assert_no_silently_wrong_pose(body, T_true, label):
    """Frame 1 of ``body`` has no pose, a flagged one (not ``ok``), or the true one (mm, deg)."""
    i = np.flatnonzero(body.frame == 1)
    if len(i) and body.extra["status"][i[0]] == "ok":
        err_mm, err_deg = _errors(body.T_car_from_body[i[0]], T_true)
        assert err_mm < EXACT_MM and err_deg < EXACT_DEG, (label, err_mm, err_deg)


@pytest.mark.parametrize("seed", [0, 1])
def test_four_observations_never_a_silently_wrong_pose(seed):
    """4 observations in one camera (the PnP minimum) with one 25-45 px off: no redundancy to find
    the outlier. Each frame must have no pose, or a flagged one, or the true one."""
    for disp in ([30.0, 0.0], [0.0, 30.0], [-25.0, 20.0], [40.0, -10.0], [0.0, -45.0]):
        case, tracks, T_head = _displaced(4, (0,), seed, np.array(disp))
        _assert_no_silently_wrong_pose(solve_case(case, tracks).bodies[0], T_head[1], disp)


def test_subsets_are_every_leave_one_and_leave_two_out():
    from math import comb

    from mdh_core.solve.consensus import (
        CONSENSUS_MIN_SUBSET,
        CONSENSUS_PAIRS_MAX_OBS,
        _subsets,
    )
    for n in range(CONSENSUS_MIN_SUBSET, 14):
        masks = _subsets(n)
        n_pairs = comb(n, 2) if (n - 2 >= CONSENSUS_MIN_SUBSET and n <= CONSENSUS_PAIRS_MAX_OBS) else 0
        n_single = n if n - 1 >= CONSENSUS_MIN_SUBSET else 0
        assert len(masks) == n_single + n_pairs
        assert len({tuple(m) for m in masks}) == len(masks)
        assert np.all(masks.sum(axis=1) >= CONSENSUS_MIN_SUBSET)
        assert np.all(n - masks.sum(axis=1) <= 2)


def _car_displaced(n_car, seed, disp_px):
    case, tracks, T_head, T_cams, _, _ = scene(n_frames=2, angles_deg=(0,), seed=seed, n_car=n_car)
    m = (tracks.frame == 1) & (tracks.camera == "cam_0") & (tracks.target == "C0")
    tracks.uv_px[m] += disp_px
    return case, tracks, T_head, T_cams


def test_dynamic_camera_outlier_among_five_car_targets():
    """One dynamic camera seeing 5 car targets, C0 30 px off in frame 1. main: the robust stage
    rejected 4 of the 5 car targets (the camera lost its orientation) but the head stayed ``ok`` at
    its robust pose with no observation left behind it: 184.1 mm off, status ok. Now: C0 alone
    rejected, camera and head exact."""
    case, tracks, T_head, T_cams = _car_displaced(5, 1, np.array([30.0, 0.0]))
    res = solve_case(case, tracks)
    assert res.n_outliers == 1
    body, cam = res.bodies[0], res.cameras[0]
    i = int(np.flatnonzero(body.frame == 1)[0])
    j = int(np.flatnonzero(cam.frame == 1)[0])
    assert body.extra["status"][i] == "ok"
    err_mm, err_deg = _errors(body.T_car_from_body[i], T_head[1])
    assert err_mm < EXACT_MM and err_deg < EXACT_DEG, (err_mm, err_deg)
    cam_mm, cam_deg = _errors(cam.T_car_from_body[j], T_cams[0][1])
    assert cam_mm < EXACT_MM and cam_deg < EXACT_DEG, (cam_mm, cam_deg)


@pytest.mark.parametrize("seed", [0, 3])
def test_dynamic_camera_with_four_car_targets_never_a_silently_wrong_head(seed):
    """4 car targets (the PnP minimum), C0 25-41 px off: the outlier cannot be told. main gave a
    head 26-39 mm (seed 0) and 81-208 mm (seed 3) off with status ok; the frame must now have no
    head pose, or a flagged one, or the true one. (Not covered: an outlier that the robust stage
    does not reject at all, e.g. seed 1 with (0, 30) px, where all 4 residuals stay below 3 px.)"""
    for disp in ([30.0, 0.0], [0.0, 30.0], [-25.0, 20.0], [40.0, -10.0]):
        case, tracks, T_head, _ = _car_displaced(4, seed, np.array(disp))
        _assert_no_silently_wrong_pose(solve_case(case, tracks).bodies[0], T_head[1], disp)


def test_a_re_solved_frame_keeps_its_ambiguity():
    """integrity._resolve_frames adopts a re-solved frame's pose; the consensus's doubt about it
    (``body_ambiguous``) comes along, so the solver marks that frame suspect (a fake re-solve that is
    better and ambiguous; the other frame untouched)."""
    from dataclasses import replace as dc_replace

    from mdh_core.solve.integrity import _resolve_frames
    from mdh_core.solve.pose import JointResult, Observations

    F, B, C = 2, 1, 1
    eye = np.tile(np.eye(4), (F, C, 1, 1))
    res = JointResult(eye.copy(), np.tile(np.eye(4), (F, B, 1, 1)), np.ones((F, C), bool), np.ones((F, B), bool),
                      np.tile(np.eye(6), (F, B, 1, 1)), np.full((F, B), 2.0), np.full((F, C), 0.5),
                      np.ones(4, bool), 1.0, np.zeros((F, B), bool))
    obs = Observations(np.array([0, 0, 1, 1]), np.zeros(4, int), np.zeros(4, int), np.zeros((4, 3)),
                       np.zeros((4, 2)), np.array(["H1", "H2", "H1", "H2"], dtype=object))

    def fake_solve_joint(sub, Tc, Tb, cam_free, cam_ok, body_ok, K, dist):
        n = len(np.unique(sub.frame))
        return dc_replace(res, T_cam_from_car=Tc, T_car_from_body=Tb, cam_ok=cam_ok, body_ok=body_ok,
                          body_cov=np.tile(np.eye(6), (n, B, 1, 1)), body_rms_px=np.full((n, B), 1.0),
                          cam_rms_px=np.full((n, C), 0.5), inlier=np.ones(len(sub.frame), bool),
                          body_ambiguous=np.ones((n, B), bool))

    report = {"switched": []}
    _resolve_frames(obs, res, {(1, 0): np.eye(4)}, np.zeros(C, bool), [np.eye(3)], [np.zeros(5)],
                    fake_solve_joint, report)
    assert report["switched"] == [(1, 0)]
    assert res.body_ambiguous.tolist() == [[False], [True]] and res.body_rms_px[1, 0] == 1.0


@pytest.mark.parametrize("noise_px, rejected", [(0.02, True), (0.4, False)])
def test_moderate_outlier_rejected_when_the_residuals_are_small(noise_px, rejected):
    """The rejection threshold follows the batch's residuals (``outlier_threshold_px``): with the
    tracker's 0.02 px noise a target 2 px off (a half-hidden card seeded off centre: far_side C02)
    is rejected (threshold OUTLIER_FLOOR_PX) and the head pose keeps to the noise; with 0.4 px noise
    the threshold stays at OUTLIER_RESIDUAL_PX and the observation is kept, as it was before."""
    from mdh_core.solve.pose import OUTLIER_FLOOR_PX, OUTLIER_RESIDUAL_PX, outlier_threshold_px

    case, tracks, T_head = _displaced(6, (-15, 15), 3, np.array([1.6, -1.2]))
    tracks.uv_px[...] += np.random.default_rng(1).normal(0.0, noise_px, tracks.uv_px.shape)
    res, head1, outlier = _joint(case, tracks)
    assert res.outlier_px == (OUTLIER_FLOOR_PX if rejected else OUTLIER_RESIDUAL_PX)
    assert res.inlier[outlier].any() != rejected
    good = np.setdiff1d(head1, outlier)
    assert res.inlier[good].all()
    if rejected:       # against the same observations without the displaced one (brute force)
        m = np.ones(len(tracks), bool)
        m[(tracks.frame == 1) & (tracks.camera == "cam_0") & (tracks.target == "H0")] = False
        ref, _, _ = _joint(case, tracks.select(m))
        err_mm, err_deg = _errors(res.T_car_from_body[1, 0], ref.T_car_from_body[1, 0])
        assert err_mm < EXACT_MM and err_deg < EXACT_DEG, (err_mm, err_deg)
    # the rule itself
    assert outlier_threshold_px(np.full(50, 0.03)) == OUTLIER_FLOOR_PX
    assert outlier_threshold_px(np.full(50, 0.2)) == pytest.approx(2.0)
    assert outlier_threshold_px(np.full(50, 0.5)) == OUTLIER_RESIDUAL_PX
    assert outlier_threshold_px(np.array([np.nan])) == OUTLIER_RESIDUAL_PX


def test_results_folder_gives_its_outlier_threshold(tmp_path):
    """The marks drawn from a results folder (Blender add-on, ``mdh blender``) use the solver's
    threshold from ``summary.json``; without it (an older folder) OUTLIER_RESIDUAL_PX."""
    import json

    from mdh_core.show.marks import _outlier_threshold_px
    from mdh_core.solve.pose import OUTLIER_RESIDUAL_PX

    assert _outlier_threshold_px(tmp_path) == OUTLIER_RESIDUAL_PX
    (tmp_path / "summary.json").write_text(json.dumps({"outlier_threshold_px": 1.0}))
    assert _outlier_threshold_px(tmp_path) == 1.0
    (tmp_path / "summary.json").write_text("not json")
    assert _outlier_threshold_px(tmp_path) == OUTLIER_RESIDUAL_PX
