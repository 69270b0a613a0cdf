"""Tests of synthetic.fastvideo: numpy-rendered videos of synthetic cases, end to end.

References: the truth projections (cv2.projectPoints, via tests/test_fastcase.py), the
tracker's measurements against them, the pose solver against the true poses,
targets.render_coverage (supersampled exact pixel integration) for the analytic renderer,
cv2.projectPoints / cv2.undistortPoints for the plane maps and silhouettes, a segment-sphere
test for the occluder.
"""

import math

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mdh_core.io.case import load_case
from mdh_core.cli import main
from mdh_core.track.detectors import TargetModel, detect
from mdh_core.errors import MdhInputError
from mdh_core.io.tables import read_poses, read_tracks
from mdh_core.track.targets import render_coverage, tilt_affine
from mdh_core.track.options import TargetOptions, resolve_options
from mdh_core.track.seeding import seed_target
from mdh_core.io.video import open_video
from synthetic import fastvideo as sv
from synthetic.fastcase import SynthSpec, generate, make_case, occluder_truth
from synthetic.world import HEAD_OCCLUSION_SEMI_AXES_MM

#: Tracked centres vs exact projections, RMS over the matched rows (px) (measured 0.014).
TRACK_RMS_PX = 0.05
#: Share of truth rows the tracker must reproduce (measured 0.965; the misses are the handover
#: target seeded at peak head speed, which the tracker loses).
TRACK_COVERAGE = 0.95
#: Solved head pose vs truth, worst frame (measured 0.07 mm, 0.05 deg; 0.66 mm, 0.28 deg with the
#: occluder).
POSE_TOL_MM = 1.5
POSE_TOL_DEG = 0.5
#: Analytic renderer vs render_coverage (supersample 8): worst pixel and RMS, fraction of contrast
#: (measured 0.137 at the crossing of a tilted, sheared quadrant, where the PSF model is only
#: approximate; RMS <= 0.0065).
COVERAGE_MAX_DIFF = 0.15
COVERAGE_RMS_DIFF = 0.01
#: Detected centre on analytic renders vs the exact centre (px) (measured <= 0.004, as on
#: render_coverage images).
DETECT_TOL_PX = 0.01
#: Cubic plane maps vs exact projection (px).
PLANE_MAP_TOL_PX = 1e-3
#: A tracked row the truth leaves out must lie this close to its target's exact projection, px.
EXTRA_ROW_TOL_PX = 0.1

SMALL = dict(image_size=(640, 512), focal_px=1000.0)


def _rows(tracks):
    return {(int(f), c, t): uv for f, c, t, uv in zip(tracks.frame, tracks.camera, tracks.target, tracks.uv_px)}


@pytest.fixture(scope="module")
def tracked(tmp_path_factory):
    """A 40-frame, 2-camera video case, tracked and solved through the CLI."""
    root = tmp_path_factory.mktemp("video_case")
    spec = SynthSpec(video=True, n_frames=40, **SMALL)
    case = make_case(spec, root / "case", truth_distances=False)
    rc_track = main(["track", str(case), "--out", str(root / "track")])
    rc_solve = main(["solve", str(case), "--tracks", str(root / "track" / "tracks.csv"), "--out", str(root / "solve")])
    return dict(spec=spec, case=case, root=root, rc_track=rc_track, rc_solve=rc_solve)


def test_case_layout_and_frames(tracked):
    case = load_case(tracked["case"], need_videos=True)
    spec = tracked["spec"]
    for cam_id, cs in case.cameras.items():
        assert cs.video == (tracked["case"].parent / "video" / cam_id).resolve()
        with open_video(cs.video) as r:
            assert len(r) == spec.n_frames and r.image_size == spec.image_size and r.dtype == np.uint8
            img = r.read(0)
            assert 0 < img.min() and img.max() < 255   # levels 20..230 plus noise: not clipped
    opts = resolve_options(case.tracking.options)   # the tracker accepts the written options
    assert opts.default.target_kind == "quadrant"
    assert set(opts.per_target) == set(read_tracks(case.tracking.seeds).target)   # every seeded target
    assert all(2.0 < o.target_radius_px < 15.0 for o in opts.per_target.values())


def test_track_matches_truth(tracked):
    assert tracked["rc_track"] == 0
    d = tracked["case"].parent
    truth = _rows(read_tracks(d / "truth" / "tracks.csv"))
    got = _rows(read_tracks(tracked["root"] / "track" / "tracks.csv"))
    common = [k for k in got if k in truth]
    err = np.linalg.norm(np.array([got[k] - truth[k] for k in common]), axis=1)
    rms = float(np.sqrt(np.mean(err ** 2)))
    coverage = len(common) / len(truth)
    extra = len(got) - len(common)
    print(f"tracking vs truth: rms {rms:.4f} px, max {err.max():.4f} px, coverage {coverage:.3f}, "
          f"{extra} rows not in truth")
    assert rms < TRACK_RMS_PX
    assert coverage > TRACK_COVERAGE
    # rows the truth leaves out (a target whose white card the border or a neighbour cuts, which the
    # tracker acquires from the geometry when its pattern is whole) must still be on the target
    extra_err = _extra_row_errors_px(tracked["case"], got, truth)
    assert len(extra_err) == extra
    assert not len(extra_err) or extra_err.max() < EXTRA_ROW_TOL_PX, np.sort(extra_err)[-5:]


def _extra_row_errors_px(case_path, got, truth):
    """Distance, px, of every tracked row without a truth row to its target's exact projection."""
    from mdh_core.geometry.camera import project_points
    from mdh_core.geometry.transforms import apply_transform, invert_transform
    from mdh_core.io.tables import read_camera_poses

    d = case_path.parent
    case = load_case(case_path)
    cams = read_camera_poses(d / "truth" / "cameras.csv")
    poses = read_poses(d / "truth" / "poses.csv")
    car_ids = list(case.car_targets.ids)
    errs = []
    for (f, c, t), uv in got.items():
        if (f, c, t) in truth:
            continue
        cal = case.cameras[c].calibration
        T_cam_from_car = invert_transform(cams[c].T_car_from_body[int(np.flatnonzero(cams[c].frame == f)[0])])
        if t in car_ids:
            pts_mm, T = np.asarray(case.car_targets.xyz_mm)[car_ids.index(t)], T_cam_from_car
        else:
            body = next(b for b in case.bodies.values() if t in b.targets.ids)
            track = poses[body.name]
            pts_mm = np.asarray(body.targets.xyz_mm)[list(body.targets.ids).index(t)]
            T = T_cam_from_car @ track.T_car_from_body[int(np.flatnonzero(track.frame == f)[0])]
        errs.append(float(np.hypot(*(uv - project_points(apply_transform(T, pts_mm[None]), cal.K, cal.dist)[0]))))
    return np.array(errs)


def test_solve_close_to_truth(tracked):
    assert tracked["rc_solve"] == 0
    d = tracked["case"].parent
    got = read_poses(tracked["root"] / "solve" / "poses.csv")["head"]
    ref = read_poses(d / "truth" / "poses.csv")["head"]
    idx = {int(f): i for i, f in enumerate(ref.frame)}
    assert len(got.frame) == tracked["spec"].n_frames
    dt, da = [], []
    for T, f in zip(got.T_car_from_body, got.frame):
        Tr = ref.T_car_from_body[idx[int(f)]]
        dt.append(np.linalg.norm(T[:3, 3] - Tr[:3, 3]))
        da.append(math.degrees(Rotation.from_matrix(T[:3, :3].T @ Tr[:3, :3]).magnitude()))
    print(f"head pose vs truth: max {max(dt):.3f} mm, {max(da):.3f} deg")
    assert max(dt) < POSE_TOL_MM and max(da) < POSE_TOL_DEG


# ----------------------------------------------------------------------------- truth rules
def _segment_hits_sphere(c, p, centre, radius):
    d = p - c
    s = np.clip(np.dot(centre - c, d) / np.dot(d, d), 0.0, 1.0)
    return np.linalg.norm(c + s * d - centre) < radius


def test_occluder_rows_absent_from_truth():
    spec = SynthSpec(video=True, occluder=True, n_frames=40, **SMALL)
    sc = generate(spec)
    plain = generate(SynthSpec(video=True, n_frames=40, **SMALL))
    truth, drawn = _rows(sc.truth_tracks), _rows(sc.drawn_tracks)
    assert set(truth) <= set(drawn) and set(_rows(plain.drawn_tracks)) == set(drawn)
    centre, radius = occluder_truth(spec, sc.frames)
    assert (radius > 0).sum() == round(0.55 * 40) - round(0.30 * 40)
    head = dict(zip(sc.head_targets.ids, sc.head_targets.xyz_mm))
    n_hidden = 0
    for (f, c, t) in drawn:
        if t not in head or radius[f] == 0:
            continue
        T = sc.T_car_from_head[f]
        p = T[:3, :3] @ head[t] + T[:3, 3]
        if _segment_hits_sphere(sc.T_car_from_cam[c][f][:3, 3], p, centre, radius[f]):
            n_hidden += 1
            assert (f, c, t) not in truth, (f, c, t)
    assert n_hidden >= 10   # the occluder really hides head targets
    lost = set(_rows(plain.truth_tracks)) - set(truth)
    assert lost and all(radius[f] > 0 for f, _, _ in lost)   # only while it is there
    # the blob is drawn over a hidden target's centre
    f, c, t = next(k for k in sorted(lost) if k[2] in head and radius[k[0]] > 0.8 * sv.OCCLUDER_RADIUS_MM)
    img = sv.render_frame(sc, c, f, noise=False)
    u, v = np.rint(drawn[(f, c, t)]).astype(int)
    _, white, _, _ = sv.levels(spec)
    assert img[v, u] > 0.85 * white


def test_truth_is_subset_of_drawn_with_exact_centres():
    sc = generate(SynthSpec(video=True, n_frames=30, **SMALL))
    truth, drawn = _rows(sc.truth_tracks), _rows(sc.drawn_tracks)
    assert 0.7 * len(drawn) < len(truth) < len(drawn)   # 0.82 measured: border and cover rules
    for k, uv in truth.items():
        assert np.array_equal(uv, drawn[k])
    no_video = generate(SynthSpec(n_frames=30, **SMALL))   # drawn = what the plain rule calls visible
    assert set(_rows(no_video.truth_tracks)) == set(drawn)


# ----------------------------------------------------------------------------- formats, determinism
def test_16bit_keeps_12bit_values_and_is_measurable(tmp_path):
    spec = SynthSpec(video=True, n_frames=3, bit_depth=16, read_noise_dn=15.0, **SMALL)
    case = make_case(spec, tmp_path, truth_distances=False)
    sc = generate(spec)
    seeds = read_tracks(case.parent / "seeds.csv")
    radius = load_case(case).tracking.options["targets"]
    errs = []
    for cam in sc.cameras:
        with open_video(case.parent / "video" / cam.id) as r:
            img = r.read(0)
        assert img.dtype == np.uint16 and img.max() <= 4095 and img.max() > 2500 and img.min() >= 0
        truth = _rows(sc.truth_tracks)
        m = (seeds.camera == cam.id) & (seeds.frame == 0)
        for t, uv in zip(seeds.target[m], seeds.uv_px[m]):
            topts = TargetOptions(target_radius_px=radius[t]["target_radius_px"])
            st = seed_target(img, t, 0, uv, "correlation_advanced", topts)
            errs.append(np.linalg.norm([st.seed.u, st.seed.v] - truth[(0, cam.id, t)]))
    print(f"16-bit seeds: rms {np.sqrt(np.mean(np.square(errs))):.4f} px over {len(errs)}")
    assert np.sqrt(np.mean(np.square(errs))) < TRACK_RMS_PX


def test_deterministic_given_seed(tmp_path):
    kw = dict(video=True, n_frames=3, image_size=(320, 256), focal_px=500.0)
    a = make_case(SynthSpec(**kw), tmp_path / "a", truth_distances=False).parent
    b = make_case(SynthSpec(**kw), tmp_path / "b", truth_distances=False).parent
    c = make_case(SynthSpec(seed=1, **kw), tmp_path / "c", truth_distances=False).parent
    for f in range(3):
        rel = f"video/cam_1/frame_{f:06d}.png"
        assert (a / rel).read_bytes() == (b / rel).read_bytes(), rel
        assert (a / rel).read_bytes() != (c / rel).read_bytes(), rel
    assert (a / "case.toml").read_bytes() == (b / "case.toml").read_bytes()


def test_bad_spec_raises():
    for kw in (dict(target_kind="cross"), dict(bit_depth=12), dict(target_radius_mm=0.0),
               dict(read_noise_dn=-1.0), dict(render_supersample=-1)):
        with pytest.raises(MdhInputError) as exc:
            SynthSpec(video=True, **kw)
        assert "\n" not in str(exc.value)


# ----------------------------------------------------------------------------- rendering models
@pytest.mark.parametrize("kind", ["quadrant", "dot"])
def test_analytic_coverage_vs_render_coverage(kind):
    size, radius = (48, 48), 9.0
    for tilt, axis, centre in ((0.0, 0.0, (23.0, 24.0)), (50.0, 30.0, (23.37, 24.81)), (65.0, 100.0, (24.5, 23.25))):
        A = tilt_affine(tilt, axis) @ np.array([[1.0, 0.15], [0.0, 1.0]])    # foreshortened and sheared
        ref = render_coverage(kind, size, centre, radius, 0.0, A, 8, 0.6)
        ours = sv.analytic_coverage(kind, size, centre, radius, A, 0.6)
        diff = ours - ref
        assert np.abs(diff).max() < COVERAGE_MAX_DIFF and np.sqrt(np.mean(diff ** 2)) < COVERAGE_RMS_DIFF
        img = 230.0 - 210.0 * ours
        model = TargetModel(kind, radius)
        det = detect(img, (centre[0] + 0.6, centre[1] - 0.5), model, "correlation_advanced", 3.0, A)
        assert math.hypot(det.u - centre[0], det.v - centre[1]) < DETECT_TOL_PX, (tilt, det)


def test_supersampled_reference_path_matches():
    spec = dict(video=True, n_frames=3, read_noise_dn=0.0, **SMALL)
    fast = generate(SynthSpec(**spec))
    slow = generate(SynthSpec(render_supersample=4, **spec))
    a = sv.render_frame(fast, "cam_0", 1, noise=False)
    b = sv.render_frame(slow, "cam_0", 1, noise=False)
    black, white, _, _ = sv.levels(fast.spec)
    diff = (a - b) / (white - black)
    assert np.abs(diff).max() < COVERAGE_MAX_DIFF and np.sqrt(np.mean(diff ** 2)) < COVERAGE_RMS_DIFF


def test_plane_maps_against_cv2_projection():
    sc = generate(SynthSpec(video=True, n_frames=20, **SMALL))
    pts, axes, _ = sv.scene_targets(sc.car_targets.xyz_mm, sc.car_normals_car, sc.head_targets.xyz_mm,
                                     sc.head_normals_head, sc.T_car_from_head, sc.spec.seed)
    rng = np.random.default_rng(0)
    extent = sv.CARRIER_RADIUS_FACTOR * sc.spec.target_radius_mm
    worst_px = 0.0
    for cam in sc.cameras:
        views = sv.camera_views(sc, cam.id)
        for f in (0, 9, 19):
            T = sc.T_car_from_cam[cam.id][f]
            uv0, coef, scale = sv.plane_maps(pts[f], axes[f], T, cam, extent)
            np.testing.assert_allclose(uv0, views.uv_px[f], atol=1e-9)
            ab = rng.uniform(-extent, extent, (len(pts[f]), 20, 2))
            P = pts[f][:, None, :] + np.einsum("ngk,nkd->ngd", ab, axes[f])
            Tinv = np.linalg.inv(T)
            pc = P.reshape(-1, 3) @ Tinv[:3, :3].T + Tinv[:3, 3]
            uv, _ = cv2.projectPoints(pc.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), cam.K, cam.dist)
            d = (uv.reshape(len(pts[f]), 20, 2) - uv0[:, None]) / scale[:, None, None]
            ab_fit = sv.cubic_monomials(d[..., 0], d[..., 1]) @ coef
            # plane error (mm) -> px through the local Jacobian
            err_px = np.linalg.norm(np.einsum("nij,ngj->ngi", views.J_px_per_mm[f], ab_fit - ab), axis=-1)
            worst_px = max(worst_px, err_px.max())
    aff = sv.affine_error_px(sc)
    print(f"plane map error {worst_px:.2e} px; an affine model would be off by up to {aff.max():.4f} px")
    assert worst_px < PLANE_MAP_TOL_PX
    assert aff.max() > 10 * worst_px      # the perspective terms the cubic map keeps are real


def test_silhouette_rays_are_tangent():
    sc = generate(SynthSpec(video=True, n_frames=10, **SMALL))
    axes_mm = np.asarray(HEAD_OCCLUSION_SEMI_AXES_MM)
    cam = sc.cameras[1]
    for f in (0, 5, 9):
        T_cam, T_head = sc.T_car_from_cam[cam.id][f], sc.T_car_from_head[f]
        poly = sv.silhouette_px(axes_mm, T_head, T_cam, cam, n=64)
        xy = cv2.undistortPointsIter(poly.reshape(-1, 1, 2), cam.K, cam.dist, None, None,
                                     (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)).reshape(-1, 2)
        d_cam = np.column_stack([xy, np.ones(len(xy))])
        Th = np.linalg.inv(T_head) @ T_cam
        c = Th[:3, 3] / axes_mm
        d = (d_cam @ Th[:3, :3].T) / axes_mm
        # min over s of |c + s d| is 1 for a tangent ray (scaled coordinates: unit sphere)
        s = -np.sum(c * d, axis=1) / np.sum(d * d, axis=1)
        closest = np.linalg.norm(c + s[:, None] * d, axis=1)
        np.testing.assert_allclose(closest, 1.0, atol=1e-6)
