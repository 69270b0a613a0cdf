"""Solver integrity (issue 16): wrong-pose frames flagged, corrupted frames rejected and left out of
minima, sigma coverage against synthetic truth, gap filling, the status column.

Truth is the generator's (synthetic.fastcase); tolerances are stated in their units.
"""

import json
import warnings

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from mdh_core.geometry.transforms import invert_transform
from mdh_core.io.case import load_case
from mdh_core.io.tables import (
    PointSet,
    PoseTrack,
    Tracks,
    read_camera_poses,
    read_points,
    read_poses,
    read_tracks,
    status_of,
    write_points,
    write_poses,
    write_tracks,
)
from mdh_core.solve.solver import solve_case
from synthetic.fastcase import SynthSpec, make_case

#: Mahalanobis bound of a 6-D pose error at the 3-sigma probability (99.73 %).
CHI2_6_3SIGMA = chi2.ppf(0.9973, 6)
CHI2_3_3SIGMA = chi2.ppf(0.9973, 3)


def solve(case_path, tracks=None, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        case = load_case(case_path)
        return solve_case(case, tracks if tracks is not None else read_tracks(case_path.parent / "tracks.csv"), **kw)


def pose_error(case_path, track):
    """Per row: (w rad, v mm) error of the solved pose against the truth, shape (N, 6)."""
    truth = read_poses(case_path.parent / "truth" / "poses.csv")["head"]
    idx = {f: i for i, f in enumerate(truth.frame)}
    Tt = truth.T_car_from_body[[idx[f] for f in track.frame]]
    T = track.T_car_from_body
    w = Rotation.from_matrix(T[:, :3, :3] @ np.swapaxes(Tt[:, :3, :3], 1, 2)).as_rotvec()
    return np.concatenate([w, T[:, :3, 3] - Tt[:, :3, 3]], axis=1)


def head_tracks_replaced(case_dir, pts_head_mm, noise_px, seed):
    """The case's car-target rows with new head targets ``pts_head_mm`` projected at the true poses
    (plus Gaussian noise), written as the case's head targets; returns the Tracks."""
    case = load_case(case_dir / "case.toml")
    ids = tuple(f"H{i + 1:02d}" for i in range(len(pts_head_mm)))
    write_points(case_dir / "targets" / "head.csv", PointSet(ids, pts_head_mm, "head"))
    tr = read_tracks(case_dir / "tracks.csv")
    car = np.array([t in set(case.car_targets.ids) for t in tr.target])
    truth = read_poses(case_dir / "truth" / "poses.csv")["head"]
    cam = read_camera_poses(case_dir / "truth" / "cameras.csv")["cam_0"]
    calib = case.cameras["cam_0"].calibration
    rng = np.random.default_rng(seed)
    fr, uv = [], []
    for i, f in enumerate(truth.frame):
        T = invert_transform(cam.T_car_from_body[i]) @ truth.T_car_from_body[i]
        p, _ = cv2.projectPoints(pts_head_mm, cv2.Rodrigues(T[:3, :3])[0], T[:3, 3], calib.K, calib.dist)
        uv.append(p.reshape(-1, 2) + rng.normal(0, noise_px, (len(ids), 2)))
        fr += [f] * len(ids)
    n = len(fr)
    return Tracks(np.concatenate([tr.frame[car], fr]).astype(int),
                  np.concatenate([tr.camera[car], ["cam_0"] * n]).astype(object),
                  np.concatenate([tr.target[car], list(ids) * len(truth.frame)]).astype(object),
                  np.concatenate([tr.uv_px[car], np.concatenate(uv)]), np.ones(len(car.nonzero()[0]) + n), "tracks.csv")


def test_flip_ambiguity_of_a_small_planar_target_set_is_flagged(tmp_path):
    """One camera, a 60 mm square of 5 nearly coplanar head targets seen nearly face-on, 0.08 px noise:
    some frames' 6DoF solutions land on the mirror pose (~30 mm, ~25 deg off, the issue's class)."""
    d = tmp_path / "flip"
    case_path = make_case(SynthSpec(n_frames=100, n_cameras=1, seed=5, handover=False), d, truth_distances=False)
    head = read_points(d / "targets" / "head.csv", "head")
    c = head.xyz_mm.mean(axis=0)
    n = c / np.linalg.norm(c)                     # the target cap faces the camera
    u = np.cross(n, [0.0, 0.0, 1.0])
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    depth = np.random.default_rng(0).normal(0, 0.3, 5)
    half_mm = 30.0
    pts = np.array([c + half_mm * (a * u + b * v) + e * n
                    for (a, b), e in zip([(-1, -1), (1, -1), (1, 1), (-1, 1), (0.3, -0.1)], depth)])
    tracks = head_tracks_replaced(d, pts, 0.08, seed=1)

    plain = solve(case_path, tracks, check_integrity=False).bodies[0]
    res = solve(case_path, tracks)
    checked = res.bodies[0]
    cov = res.covariances["head"]

    def wrong(track, cov):
        e = pose_error(case_path, track)
        return np.einsum("fi,fij,fj->f", e, np.linalg.inv(cov), e) > CHI2_6_3SIGMA

    e_plain = pose_error(case_path, plain)
    w_plain = wrong(plain, solve(case_path, tracks, check_integrity=False).covariances["head"])
    assert w_plain.sum() >= 1                                   # the class exists without the checks
    assert np.all(np.linalg.norm(e_plain[w_plain, 3:], axis=1) > 10.0)   # mm: a different pose, not noise
    st = status_of(checked)
    w = wrong(checked, cov)
    assert w.any() or res.integrity["switched"]["head"]
    assert np.all(st[w] != "ok"), checked.frame[w & (st == "ok")]    # every wrong pose is flagged
    assert (st == "ok").sum() >= 10                             # ... and not every frame is


@pytest.fixture(scope="module")
def coverage_cases(tmp_path_factory):
    out = {}
    for n_cams in (1, 2):
        d = tmp_path_factory.mktemp(f"cov{n_cams}")
        out[n_cams] = make_case(SynthSpec(n_frames=300, n_cameras=n_cams, seed=40 + n_cams), d, truth_distances=False)
    return out


@pytest.mark.parametrize("n_cams", [1, 2])
def test_sigma_covers_the_true_error(coverage_cases, n_cams):
    """>= 99 % of frames have the true origin and rotation error inside 3 sigma: the reported
    sqrt-trace sigma_mm / sigma_deg, and the full covariance (Mahalanobis at the 3-sigma probability)."""
    case_path = coverage_cases[n_cams]
    res = solve(case_path)
    b = res.bodies[0]
    cov = res.covariances["head"]
    e = pose_error(case_path, b)
    assert len(b) == 300
    assert np.mean(np.linalg.norm(e[:, 3:], axis=1) <= 3 * b.extra["sigma_mm"]) >= 0.99
    assert np.mean(np.degrees(np.linalg.norm(e[:, :3], axis=1)) <= 3 * b.extra["sigma_deg"]) >= 0.99
    m_v = np.einsum("fi,fij,fj->f", e[:, 3:], np.linalg.inv(cov[:, 3:, 3:]), e[:, 3:])
    m_w = np.einsum("fi,fij,fj->f", e[:, :3], np.linalg.inv(cov[:, :3, :3]), e[:, :3])
    assert np.mean(m_v <= CHI2_3_3SIGMA) >= 0.99 and np.mean(m_w <= CHI2_3_3SIGMA) >= 0.99
    # and it is not covered by an inflated sigma: the mean Mahalanobis distance is ~ its dof (3)
    assert 2.0 < m_v.mean() < 4.5
    # clean cases are hardly flagged (chi-square p < 1e-3 by chance)
    assert np.mean(status_of(b) == "ok") >= 0.98
    assert 0.06 < res.integrity["sigma_px"] < 0.10             # px, the generator's 0.08


def test_corrupted_frame_rejected_and_left_out_of_minima(tmp_path):
    """Two cameras; in one frame every head target in cam_1 is moved by 0.9 px in a random direction
    (below the outlier gate, OUTLIER_FLOOR_PX = 1 px on these 0.08 px residuals: no observation is
    dropped as an outlier): the chi-square test rejects it, its distance row is kept with status
    rejected and the summary's minimum leaves it out."""
    from mdh_core.distance.stage import distance_case
    from mdh_core.pipeline.outputs import stored_poses
    from mdh_core.pipeline.summary import bodies_summary, objects_summary

    d = tmp_path / "bad"
    case_path = make_case(SynthSpec(n_frames=60, n_cameras=2, seed=7), d, truth_distances=False)
    tr = read_tracks(d / "tracks.csv")
    bad_frame = 30
    m = (tr.frame == bad_frame) & (tr.camera == "cam_1") & np.array([t.startswith("H") for t in tr.target])
    uv = tr.uv_px.copy()
    ang = np.random.default_rng(0).uniform(0, 2 * np.pi, m.sum())
    uv[m] += 0.9 * np.column_stack([np.cos(ang), np.sin(ang)])
    tracks = Tracks(tr.frame, tr.camera, tr.target, uv, tr.quality, tr.source)
    res = solve(case_path, tracks)
    assert res.n_outliers == 0 and res.outlier_px == 1.0        # below the gate, as the docstring says
    b = res.bodies[0]
    st = status_of(b)
    assert st[b.frame == bad_frame][0] == "rejected"
    assert np.sum(st == "rejected") == 1
    i = int(np.flatnonzero(b.frame == bad_frame)[0])
    assert b.extra["sigma_mm"][i] > 3 * np.median(b.extra["sigma_mm"])   # a posteriori factor
    case = load_case(case_path, need_meshes=True)
    rows = distance_case(case, stored_poses(res.bodies))
    assert set(rows.status[rows.frame == bad_frame]) == {"rejected"}
    # make the rejected frame the closest one: the minimum must come from another frame
    rows.distance_mm[rows.frame == bad_frame] = -100.0
    s = objects_summary(rows, res)
    assert s["steering_wheel"]["frame"] != bad_frame and s["steering_wheel"]["min_distance_mm"] > -100.0
    assert bodies_summary(res)["head"]["rejected_frames"] == [bad_frame]


def _drop_head_rows(d, frames):
    tr = read_tracks(d / "tracks.csv")
    keep = ~(np.isin(tr.frame, frames) & np.array([t.startswith("H") for t in tr.target]))
    write_tracks(d / "tracks.csv", Tracks(tr.frame[keep], tr.camera[keep], tr.target[keep], tr.uv_px[keep],
                                          tr.quality[keep], tr.source))


def test_gap_filling(tmp_path):
    """Three missing head frames: bridged within 1 mm / 0.5 deg of truth with fill_gaps_ms = 5, status
    filled, sigma largest in the gap's middle; nothing filled without the key or with a shorter limit."""
    d = tmp_path / "gap"
    case_path = make_case(SynthSpec(n_frames=80, n_cameras=2, seed=9), d, truth_distances=False)
    gap = [40, 41, 42]
    _drop_head_rows(d, gap)
    plain = solve(case_path).bodies[0]
    assert not np.isin(gap, plain.frame).any() and "filled" not in set(status_of(plain))
    text = case_path.read_text()
    (d / "short.toml").write_text(text + "\n[solve]\nfill_gaps_ms = 2.0\n")
    assert "filled" not in set(status_of(solve(d / "short.toml").bodies[0]))   # a 3 ms gap > 2 ms
    (d / "fill.toml").write_text(text + "\n[solve]\nfill_gaps_ms = 5.0\n")
    res = solve(d / "fill.toml")
    b = res.bodies[0]
    st = status_of(b)
    filled = st == "filled"
    assert list(b.frame[filled]) == gap and len(b) == 80
    e = pose_error(case_path, b)
    assert np.all(np.linalg.norm(e[filled, 3:], axis=1) < 1.0)                # mm
    assert np.all(np.degrees(np.linalg.norm(e[filled, :3], axis=1)) < 0.5)    # deg
    sig = b.extra["sigma_mm"][filled]
    assert sig[1] > sig[0] and sig[1] > sig[2] and sig[1] > np.median(b.extra["sigma_mm"][~filled])
    assert np.all(np.linalg.norm(e[filled, 3:], axis=1) <= 3 * sig)
    assert res.covariances["head"].shape == (80, 6, 6)
    # poses.csv carries the status; rows round-trip
    write_poses(tmp_path / "poses.csv", res.bodies, ("rms_px", "sigma_mm", "sigma_deg", "n_obs", "status"))
    back = read_poses(tmp_path / "poses.csv")["head"]
    assert list(back.frame[status_of(back) == "filled"]) == gap


def test_poses_without_status_still_read(tmp_path):
    T = np.tile(np.eye(4), (3, 1, 1))
    write_poses(tmp_path / "old.csv", [PoseTrack("head", np.arange(3), T, np.arange(3.0), {"rms_px": np.ones(3)})],
                ("rms_px",))
    old = read_poses(tmp_path / "old.csv")["head"]
    assert "status" not in old.extra and list(status_of(old)) == ["ok"] * 3
    (tmp_path / "bad.csv").write_text((tmp_path / "old.csv").read_text().replace("rms_px", "status"))
    with pytest.raises(Exception, match="status"):
        read_poses(tmp_path / "bad.csv")


def test_unknown_solve_key_is_an_error(tmp_path):
    from mdh_core.errors import MdhInputError

    case_path = make_case(SynthSpec(n_frames=10, n_cameras=1, seed=3), tmp_path, truth_distances=False)
    (tmp_path / "typo.toml").write_text(case_path.read_text() + "\n[solve]\nfill_gap_ms = 5.0\n")
    with pytest.raises(MdhInputError, match="did you mean 'fill_gaps_ms'"):
        load_case(tmp_path / "typo.toml")
    (tmp_path / "neg.toml").write_text(case_path.read_text() + "\n[solve]\nfill_gaps_ms = -1\n")
    with pytest.raises(MdhInputError, match="fill_gaps_ms"):
        load_case(tmp_path / "neg.toml")


def test_summary_json_lists_flagged_frames(tmp_path):
    """``mdh run --from-tracks`` path: summary.json carries the integrity block and per-body lists."""
    from mdh_core.pipeline.run import run_case

    case_path = make_case(SynthSpec(n_frames=30, n_cameras=2, seed=4), tmp_path / "c")
    _drop_head_rows(tmp_path / "c", [10, 11])
    (tmp_path / "c" / "fill.toml").write_text(case_path.read_text() + "\n[solve]\nfill_gaps_ms = 3.0\n")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        run_case(tmp_path / "c" / "fill.toml", tmp_path / "out", tracks_path=tmp_path / "c" / "tracks.csv")
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert s["bodies"]["head"]["filled_frames"] == [10, 11]
    assert s["integrity"]["filled"] == {"head": 2}
