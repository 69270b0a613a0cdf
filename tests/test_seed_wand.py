"""Hint-free seeding of wands and few-target bodies (:mod:`mdh_core.track.line_search`).

References: analytic pinhole projections of constructed lines (the line solve, mm and px), and
fast synthetic cases (:mod:`synthetic.fastcase`) into whose frame 0 a wand is drawn at the exact
projections of known car-frame points with the true camera poses (px).
"""

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from mdh_core.geometry.camera import project_points, undistort_points
from mdh_core.geometry.transforms import apply_transform, invert_transform
from mdh_core.io.case import load_case
from mdh_core.io.tables import read_camera_poses, read_tracks
from mdh_core.track.candidates import find_candidates
from mdh_core.track.line_search import (
    SYMMETRY_NOTE,
    body_line,
    min_rotation,
    solve_line_from_rays,
)
from mdh_core.track.seed_outputs import seed_command
from synthetic.fastcase import SynthSpec, make_case

#: Every wand seed within this of its exact projection, px.
SEED_TOL_PX = 0.5
#: Drawn wand dots keep this distance from the image border and from every other target, px.
CLEAR_PX = 30.0
#: Apparent radius of a drawn wand dot, px (its white carrier: twice that).
DOT_RADIUS_PX = 5.0
#: Supersampling of the drawn dots (anti-aliasing).
SUPERSAMPLE = 8


# ----------------------------------------------------------------------------- line solve
def _project_line(C_mm, d, s_mm, K):
    X = C_mm + np.asarray(s_mm, float)[:, None] * d
    return project_points(X, K, np.zeros(5)), X


@pytest.mark.parametrize("s_mm", [(-250.0, 0.0, 250.0), (-300.0, -100.0, 150.0, 420.0)], ids=["3_equal", "4_unequal"])
def test_solve_line_from_rays_matches_analytic_projection(s_mm):
    K = np.array([[900.0, 0.0, 640.0], [0.0, 900.0, 480.0], [0.0, 0.0, 1.0]])
    C = np.array([120.0, -80.0, 1900.0])
    d = np.array([0.8, 0.15, 0.45])
    d /= np.linalg.norm(d)
    uv, X = _project_line(C, d, s_mm, K)
    xy = undistort_points(uv, K, np.zeros(5))
    C_fit, d_fit, rms = solve_line_from_rays(xy, s_mm)
    assert np.abs(C_fit - C).max() < 1e-3                      # mm, exact data
    assert np.abs(d_fit - d).max() < 1e-6
    assert rms * K[0, 0] < 1e-4                                # px
    # 0.3 px noise: the line stays within a few mm of the truth (depth is the weak direction)
    rng = np.random.default_rng(5)
    errs = []
    for _ in range(20):
        xy_n = undistort_points(uv + rng.normal(0.0, 0.3, uv.shape), K, np.zeros(5))
        C_n, d_n, _ = solve_line_from_rays(xy_n, s_mm)
        errs.append(np.linalg.norm(C_n + np.asarray(s_mm)[:, None] * d_n - X, axis=1).max())
    assert np.median(errs) < 40.0                              # mm at 1.9 m, f = 900 px
    # read backwards the points fit as well (the cross-ratio is symmetric), by another 3-D line:
    # one camera cannot tell a wand's ends apart
    rev = solve_line_from_rays(xy[::-1], s_mm)
    assert rev is not None and rev[2] * K[0, 0] < 1e-4 and np.dot(rev[1], d) < 0.999
    if len(s_mm) > 3:                                          # a wrong order of 4 points does not fit
        swapped = solve_line_from_rays(xy[[0, 2, 1, 3]], s_mm)
        assert swapped is None or swapped[2] * K[0, 0] > 1.5


def test_body_line_tolerance():
    pts = np.array([[-250.0, -0.3, 0.0], [0.0, -0.3, 0.5], [250.0, -0.3, 0.0]])
    _, d, s = body_line(pts)
    assert np.allclose(np.abs(d), [1.0, 0.0, 0.0], atol=1e-5) and np.allclose(s, [-250.0, 0.0, 250.0], atol=0.5)
    assert d[0] > 0                                            # first -> last target
    pts[1, 2] = 10.0                                           # 10 mm off the line: not a wand
    assert body_line(pts) is None


# ----------------------------------------------------------------------------- drawn wands in fast cases
def _draw_dots(img, uv_px, radius_px):
    """Dark dots on white carrier discs at ``uv_px`` (N, 2), drawn anti-aliased into ``img``."""
    out = img.astype(np.float64)
    white, black = float(np.percentile(img, 99.5)), float(img.min())
    S = SUPERSAMPLE
    for u, v in uv_px:
        r0 = int(math.ceil(2.5 * radius_px)) + 2
        x0, y0 = int(round(u)) - r0, int(round(v)) - r0
        n = 2 * r0 + 1
        yy, xx = np.mgrid[0:n * S, 0:n * S]
        px = x0 + (xx + 0.5) / S - 0.5
        py = y0 + (yy + 0.5) / S - 0.5
        rr = np.hypot(px - u, py - v)
        hi = np.where(rr <= radius_px, black, np.where(rr <= 2.0 * radius_px, white, np.nan))
        cov = ~np.isnan(hi)
        val = np.where(cov, hi, 0.0).reshape(n, S, n, S).sum(axis=(1, 3)) / S ** 2
        frac = cov.reshape(n, S, n, S).mean(axis=(1, 3))
        patch = out[y0:y0 + n, x0:x0 + n]
        out[y0:y0 + n, x0:x0 + n] = patch * (1.0 - frac) + val
    return np.clip(np.round(out), 0, np.iinfo(img.dtype).max).astype(img.dtype)


def _add_wand(d, s_mm, direction_car, name="wand"):
    """Draw a wand (targets at ``s_mm`` along the body x axis, pointing along ``direction_car`` in the
    car frame) into frame 0 of every camera: see :func:`_add_body`."""
    s_mm = np.asarray(s_mm, float)
    pts_body = np.column_stack([s_mm, np.zeros((len(s_mm), 2))])
    return _add_body(d, pts_body, min_rotation([1.0, 0.0, 0.0], direction_car), name)


def _add_body(d, pts_body_mm, R_car_from_body, name="wand"):
    """Draw a body's targets (N, 3) mm, turned by ``R_car_from_body``, into frame 0 of every camera.

    The body is placed where every target projects into both images, clear of the other targets.
    Returns the car-frame target positions (N, 3) mm, the projections per camera (N, 2) px and
    the targets' ids.
    """
    case = load_case(d / "case.toml")
    poses = read_camera_poses(d / "truth" / "cameras.csv")
    truth = read_tracks(d / "truth" / "tracks.csv")
    cams = {c: (case.cameras[c].calibration, invert_transform(poses[c].T_car_from_body[0])) for c in case.cameras}
    pts_body_mm = np.asarray(pts_body_mm, float)
    car = np.asarray(case.car_targets.xyz_mm, float)
    rng = np.random.default_rng(11)
    for _ in range(2000):
        centre = car.mean(axis=0) + rng.uniform(-400.0, 400.0, 3)
        X = centre + pts_body_mm @ np.asarray(R_car_from_body, float).T
        ok = True
        proj = {}
        for c, (cal, T_cam_from_car) in cams.items():
            uv = project_points(apply_transform(T_cam_from_car, X), cal.K, cal.dist)
            w, h = cal.image_size
            m = (truth.frame == 0) & (truth.camera == c)
            others = truth.uv_px[m]
            gaps = np.linalg.norm(uv[:, None] - uv[None], axis=2) + np.eye(len(uv)) * 1e9
            if (apply_transform(T_cam_from_car, X)[:, 2] <= 0).any() or not (
                    (uv >= CLEAR_PX).all() and (uv[:, 0] <= w - CLEAR_PX).all() and (uv[:, 1] <= h - CLEAR_PX).all()
                    and np.linalg.norm(uv[:, None] - others[None], axis=2).min() > CLEAR_PX
                    and gaps.min() > 2 * CLEAR_PX):
                ok = False
                break
            proj[c] = uv
        if ok:
            break
    else:
        raise AssertionError("no free place for the wand")
    for c, uv in proj.items():
        path = d / "video" / c / "frame_000000.png"
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        cv2.imwrite(str(path), _draw_dots(img, uv, DOT_RADIUS_PX))
    ids = [f"W{i + 1:02d}" for i in range(len(pts_body_mm))]
    (d / "targets" / f"{name}.csv").write_text(
        "id,x,y,z\n" + "".join(f"{t},{p[0]:.3f},{p[1]:.3f},{p[2]:.3f}\n" for t, p in zip(ids, pts_body_mm)))
    text = (d / "case.toml").read_text()
    i = text.index("[tracking]")
    kinds = "".join(f'\n[tracking.targets.{t}]\ntarget_kind = "dot"\n' for t in ids)    # the case's default: quadrant
    (d / "case.toml").write_text(text[:i] + f'[bodies.{name}]\ntargets = "targets/{name}.csv"\n\n' + text[i:] + kinds)
    return X, proj, ids


def _strip_seeds_and_radii(d):
    (d / "seeds.csv").unlink()
    text = (d / "case.toml").read_text()
    keep = [ln for ln in text.splitlines() if not ln.startswith("seeds = ") and not ln.startswith("target_radius_px")]
    (d / "case.toml").write_text("\n".join(keep) + "\n")


@pytest.mark.parametrize("s_mm, direction_car", [
    ((-250.0, 0.0, 250.0), (0.94, 0.34, 0.0)),               # symmetric: the convention (near +x) decides
    ((-150.0, 0.0, 300.0), (-0.9, 0.3, 0.3)),                # unequal spacings pointing backwards: distances decide
    ((-200.0, 200.0), (0.9, -0.2, 0.4)),                      # 2 targets: only a second camera identifies them
], ids=["3_symmetric", "3_unequal_reversed", "2_targets"])
def test_seed_without_hints_identifies_a_wand_in_two_cameras(tmp_path, s_mm, direction_car):
    make_case(SynthSpec(video=True, n_frames=2), tmp_path)
    _strip_seeds_and_radii(tmp_path)
    _, proj, ids = _add_wand(tmp_path, s_mm, direction_car)
    run = seed_command(tmp_path / "case.toml")
    for s in run.cameras:
        assert s.pose_source.get("wand") == "multiview", (s.camera, s.not_identified)
        for t, uv in zip(ids, proj[s.camera]):
            assert t in s.identified, (s.camera, t)
            assert np.hypot(*(np.asarray(s.identified[t].uv_px) - uv)) < SEED_TOL_PX, (s.camera, t)
            assert s.identified[t].kind == "dot" and s.identified[t].polarity == "dark"
        assert (SYMMETRY_NOTE in s.notes.get("wand", "")) == (len(s_mm) == 2 or s_mm[0] == -s_mm[-1])
        # the car and head are still identified
        assert s.pose_source["car"] == "search" and s.pose_source["head"] == "search"


# ----------------------------------------------------------------------------- candidates
def test_candidates_find_a_dark_dot_on_a_light_carrier():
    """Blender-rendered wand dot (scenario ``wand``, cam_1, W03; crop at (203, 161) px): the faint
    saddles at the dot's rim once suppressed its blob, then failed the symmetry test themselves."""
    img = cv2.imread(str(Path(__file__).parent / "data" / "wand_dot_cam1_x203_y161.png"), cv2.IMREAD_UNCHANGED)
    exact_uv = np.array([227.2148517432715 - 203.0, 185.1196724637316 - 161.0])   # truth/tracks.csv
    cands = find_candidates(img)
    d = [np.hypot(c.u - exact_uv[0], c.v - exact_uv[1]) for c in cands]
    assert len(cands) >= 1 and min(d) < SEED_TOL_PX
    c = cands[int(np.argmin(d))]
    assert c.kind == "dot" and c.polarity == "dark"


def test_seed_without_hints_identifies_a_three_target_body_in_two_cameras(tmp_path):
    """3 non-collinear targets (a scalene triangle), turned 150 deg: the 3-D distances decide."""
    make_case(SynthSpec(video=True, n_frames=2), tmp_path)
    _strip_seeds_and_radii(tmp_path)
    tri = np.array([[0.0, 0.0, 0.0], [260.0, 0.0, 0.0], [40.0, 180.0, 0.0]])
    R = cv2.Rodrigues(np.array([0.2, -0.3, math.radians(150.0)]))[0]
    _, proj, ids = _add_body(tmp_path, tri, R)
    run = seed_command(tmp_path / "case.toml")
    for s in run.cameras:
        assert s.pose_source.get("wand") == "multiview", (s.camera, s.not_identified)
        for t, uv in zip(ids, proj[s.camera]):
            assert np.hypot(*(np.asarray(s.identified[t].uv_px) - uv)) < SEED_TOL_PX, (s.camera, t)
        assert "wand" not in s.notes


def test_symmetric_wand_follows_the_convention_unless_a_hint_decides(tmp_path):
    """Equal spacings, the wand pointing backwards (W01 -> W03 along about -x in the car frame): the
    convention labels it reversed; one click of W01 in cam_0 labels it as placed."""
    make_case(SynthSpec(video=True, n_frames=2), tmp_path)
    _strip_seeds_and_radii(tmp_path)
    _, proj, ids = _add_wand(tmp_path, (-250.0, 0.0, 250.0), (-0.94, 0.3, 0.15))
    run = seed_command(tmp_path / "case.toml")
    for s in run.cameras:
        assert SYMMETRY_NOTE in s.notes["wand"]
        for t, uv in zip(ids[::-1], proj[s.camera]):
            assert np.hypot(*(np.asarray(s.identified[t].uv_px) - uv)) < SEED_TOL_PX, (s.camera, t)
    (tmp_path / "seeds.csv").unlink()
    hints = tmp_path / "hints.csv"
    hints.write_text(f"camera,target,u,v\ncam_0,W01,{proj['cam_0'][0][0] + 0.8:.2f},{proj['cam_0'][0][1] - 0.6:.2f}\n")
    run = seed_command(tmp_path / "case.toml", hints_path=hints)
    for s in run.cameras:
        for t, uv in zip(ids, proj[s.camera]):
            assert np.hypot(*(np.asarray(s.identified[t].uv_px) - uv)) < SEED_TOL_PX, (s.camera, t)
