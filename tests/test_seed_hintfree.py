"""Hint-free ``mdh seed``: whole-frame candidates, the P3P pose search, and the seeding without hints.

References: constructed poses (P3P), the synthetic cases' exact projections (``truth/tracks.csv``)
and the projection of every car target with the true camera pose (``truth/cameras.csv``), for
targets drawn near the border that have no truth row. Tolerances in px.
"""

import json

import cv2
import numpy as np
import pytest

from mdh_core.geometry.camera import project_points
from mdh_core.geometry.transforms import apply_transform, invert_transform, transform_from
from mdh_core.io.case import load_case
from mdh_core.io.tables import read_camera_poses, read_tracks
from mdh_core.track.candidates import find_candidates, point_symmetry
from mdh_core.track.pose_search import p3p_grunert, search_pose
from mdh_core.track.seed_outputs import seed_command
from synthetic.fastcase import SynthSpec, make_case

#: Every seed within this of the exact projection, px.
SEED_TOL_PX = 0.5


def _strip_seeds_and_radii(d):
    (d / "seeds.csv").unlink()
    text = (d / "case.toml").read_text()
    keep = [ln for ln in text.splitlines() if not ln.startswith("seeds = ") and not ln.startswith("target_radius_px")]
    (d / "case.toml").write_text("\n".join(keep) + "\n")


def _exact_projections(d, cam):
    case = load_case(d / "case.toml")
    cal = case.cameras[cam].calibration
    T_car_from_cam = read_camera_poses(d / "truth" / "cameras.csv")[cam].T_car_from_body[0]
    pts = {}
    for ps in [case.car_targets] + [b.targets for b in case.bodies.values()]:
        pts.update(zip(ps.ids, np.asarray(ps.xyz_mm, dtype=float)))
    return cal, T_car_from_cam, pts


# ----------------------------------------------------------------------------- P3P
def test_p3p_grunert_recovers_constructed_poses():
    rng = np.random.default_rng(1)
    n = 500
    P = rng.uniform(-500.0, 500.0, (n, 3, 3))
    B = np.zeros_like(P)
    truth = []
    for i in range(n):
        R = cv2.Rodrigues(rng.normal(0.0, 1.0, 3))[0]
        t = np.array([0.0, 0.0, 2500.0]) + rng.normal(0.0, 100.0, 3)
        Xc = P[i] @ R.T + t
        B[i] = Xc / np.linalg.norm(Xc, axis=1, keepdims=True)
        truth.append((R, t))
    R, t, hyp = p3p_grunert(B, P)
    found = np.zeros(n, bool)
    for k, i in enumerate(hyp):
        if np.abs(R[k] - truth[i][0]).max() < 1e-6 and np.abs(t[k] - truth[i][1]).max() < 1e-3:
            found[i] = True
        # every returned solution reproduces its bearings
        Xc = P[i] @ R[k].T + t[k]
        assert np.allclose(Xc / np.linalg.norm(Xc, axis=1, keepdims=True), B[i], atol=1e-6)
    assert found.all()


# ----------------------------------------------------------------------------- candidates
@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    d = tmp_path_factory.mktemp("hintfree2")
    make_case(SynthSpec(video=True, n_frames=2), d)
    return d


@pytest.mark.parametrize("cam", ["cam_0", "cam_1"])
def test_candidates_recall_and_false_positives(synth, cam):
    img = cv2.imread(str(synth / "video" / cam / "frame_000000.png"), cv2.IMREAD_UNCHANGED)
    cands = find_candidates(img)
    truth = read_tracks(synth / "truth" / "tracks.csv")
    m = (truth.frame == 0) & (truth.camera == cam)
    uv = truth.uv_px[m]
    P = np.array([(c.u, c.v) for c in cands])
    D = np.linalg.norm(uv[:, None] - P[None], axis=2)
    assert D.min(axis=1).max() < 1.0                           # every visible target found, within 1 px
    assert len(cands) - len(set(D.argmin(axis=1))) <= 6        # few false positives (measured: 3-5)
    assert all(c.kind == "quadrant" for c, d in zip(cands, D.min(axis=0)) if d < 1.0)


def test_point_symmetry_of_edge_and_cross():
    img = np.zeros((41, 41), np.float32)
    img[:, 20:] = 1.0                                          # a vertical edge through the centre
    assert point_symmetry(img, 19.5, 20.0, 6)[0] < -0.99                  # the edge lies at u = 19.5
    img[20:, :] = 1.0 - img[20:, :]                            # a chessboard cross
    assert point_symmetry(img, 19.5, 19.5, 6)[0] > 0.99
    assert point_symmetry(np.ones((41, 41)), 20.0, 20.0, 6) == (0.0, 0.0)


# ----------------------------------------------------------------------------- pose search
def test_search_pose_rejects_a_symmetric_layout():
    """A planar layout symmetric under a half turn seen head-on: two poses fit every candidate."""
    g = np.array([(x, y, 0.0) for x in (-300.0, 0.0, 300.0) for y in (-200.0, 200.0)])
    K = np.array([[1000.0, 0, 512.0], [0, 1000.0, 512.0], [0, 0, 1]])
    T = transform_from(np.eye(3), [0.0, 0.0, 3000.0])
    uv = project_points(apply_transform(T, g), K, np.zeros(5))
    r = search_pose(uv, g, K, np.zeros(5), (1024, 1024))
    assert r.T_cam_from_car is None and "ambiguous" in r.why and r.n_second >= r.n_inliers - 1


def test_search_pose_finds_the_car_among_distractors():
    rng = np.random.default_rng(3)
    pts = rng.uniform(-600.0, 600.0, (12, 3))
    K = np.array([[1400.0, 0, 512.0], [0, 1400.0, 512.0], [0, 0, 1]])
    dist = np.array([-0.1, 0.04, 0.0, 0.0, 0.0])
    T = transform_from(cv2.Rodrigues(np.array([0.3, -0.2, 0.1]))[0], [20.0, -30.0, 2500.0])
    uv = project_points(apply_transform(T, pts), K, dist)[:10]          # 2 targets not seen
    cands = np.concatenate([uv + rng.normal(0, 0.3, uv.shape), rng.uniform(50, 970, (8, 2))])
    order = rng.permutation(len(cands))
    r = search_pose(cands[order], pts, K, dist, (1024, 1024))
    assert r.T_cam_from_car is not None and r.n_inliers >= 10
    inv = np.argsort(order)
    for i in range(10):
        assert r.assignment[i] == inv[i]
    assert np.abs(r.T_cam_from_car[:3, 3] - T[:3, 3]).max() < 20.0      # mm, from 3 points + noise


# ----------------------------------------------------------------------------- mdh seed without hints
@pytest.mark.parametrize("spec", [SynthSpec(video=True, n_frames=2),
                                  SynthSpec(video=True, n_frames=2, n_cameras=1, seed=3),
                                  SynthSpec(video=True, n_frames=2, target_kind="dot", seed=1)],
                         ids=["two_cameras", "one_camera_seed3", "dots_seed1"])
def test_seed_without_hints(tmp_path, spec):
    make_case(spec, tmp_path)
    _strip_seeds_and_radii(tmp_path)
    run = seed_command(tmp_path / "case.toml")
    truth = read_tracks(tmp_path / "truth" / "tracks.csv")
    seeds = read_tracks(tmp_path / "seeds.csv")
    n_visible = n_good = 0
    for s in run.cameras:
        assert s.pose_source == {"car": "search", "head": "search"}
        cal, T_car_from_cam, pts = _exact_projections(tmp_path, s.camera)
        m = (truth.frame == 0) & (truth.camera == s.camera)
        ref = dict(zip(truth.target[m], truth.uv_px[m]))
        k = seeds.camera == s.camera
        got = dict(zip(seeds.target[k], seeds.uv_px[k]))
        n_visible += len(ref)
        n_good += sum(1 for t in ref if t in got and np.hypot(*(got[t] - ref[t])) < SEED_TOL_PX)
        for t, uv in got.items():                   # no wrong id: every seed at its own target's projection
            owner_T = T_car_from_cam if t.startswith("C") else None
            if t in ref:
                exact = ref[t]
            else:                                   # drawn near the border, no truth row: car targets only
                assert owner_T is not None, t
                exact = project_points(apply_transform(invert_transform(owner_T), pts[t][None]), cal.K, cal.dist)[0]
            assert np.hypot(*(uv - exact)) < SEED_TOL_PX, (s.camera, t)
    assert n_good >= 0.98 * n_visible
    rep = json.loads((tmp_path / "seed_report.json").read_text())
    assert all(c["pose_source"]["car"] == "search" for c in rep["cameras"].values())
