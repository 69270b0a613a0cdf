"""Target marks (mdh_core.show.marks): from a results folder as from the run's memory; kinds,
colours and positions against references computed here; Blender camera-local positions against
cv2.projectPoints.

Tolerances: residuals from the files vs in memory 2e-3 px (poses.csv keeps 6 decimals of mm and
quaternion: ~1e-4 px here); positions re-projected 1e-6 px.
"""

import warnings

import cv2
import numpy as np
import pytest
from marks_case import (
    CORRUPT,
    CORRUPT_CAM,
    CORRUPT_FRAMES,
    DELETED_CAM,
    DELETED_FRAMES,
    make_results,
)

from mdh_core.errors import MdhInputError
from mdh_core.show import qc as Q
from mdh_core.show.marks import (
    blender_mark_locations,
    marks_from_qc,
    results_marks,
    results_tracking_qc,
)

FILE_TOL_PX = 2e-3
PROJ_TOL_PX = 1e-6


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    return make_results(tmp_path_factory.mktemp("marks"))


def test_results_qc_equals_the_runs(built):
    case = built["case"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref = Q.tracking_qc(case, built["tracks"], built["solution"])
    got = results_tracking_qc(case, built["results"])
    assert len(got) == len(ref)
    key = lambda q: np.lexsort((q.target.astype(str), q.camera.astype(str), q.frame))
    a, b = key(got), key(ref)
    assert (got.target[a] == ref.target[b]).all() and (got.frame[a] == ref.frame[b]).all()
    np.testing.assert_allclose(got.uv_px[a], ref.uv_px[b], atol=1e-9)
    fin = np.isfinite(ref.residual_px[b])
    assert (np.isfinite(got.residual_px[a]) == fin).all()
    err = np.abs(got.residual_px[a][fin] - ref.residual_px[b][fin]).max()
    print(f"MEASURED residual files vs memory: max {err:.2e} px")
    assert err < FILE_TOL_PX
    assert (got.outlier[a] == ref.outlier[b]).all()
    assert set(got.lost_pred) == set(ref.lost_pred)


def test_marks_kinds_colours_positions(built):
    case, tracks, deleted = built["case"], built["tracks"], built["deleted"]
    marks = results_marks(case, built["results"])
    assert set(marks) == set(case.cameras)
    for cam, m in marks.items():
        tr = tracks.camera == cam
        tracked = m.kind != "dash"
        assert tracked.sum() == tr.sum()                       # one ring or square per observation
        for f, t, uv in zip(m.frame[tracked], m.target[tracked], m.uv_px[tracked]):
            row = tr & (tracks.frame == f) & (tracks.target == t)
            np.testing.assert_array_equal(uv, tracks.uv_px[row][0])
        # colour classes recomputed from the thresholds
        res = m.residual_px[tracked]
        exp = np.where(m.kind[tracked] == "square", 4,
                       np.where(~np.isfinite(res), 3, np.where(res < 0.1, 0, np.where(res < 0.3, 1, 2))))
        lut = np.array([Q.GOOD_RGB, Q.FAIR_RGB, Q.BAD_RGB, Q.UNSOLVED_RGB, Q.OUTLIER_RGB])
        np.testing.assert_array_equal(m.rgb[tracked], lut[exp])
        np.testing.assert_allclose(np.linalg.norm(m.uv_px - m.uv_pred_px, axis=1)[tracked], res, atol=1e-9)
    # the corrupted target is a square exactly in the corrupted frames, with residual ~ the offset
    m = marks[CORRUPT_CAM]
    sq = m.kind == "square"
    assert set(zip(m.target[sq], m.frame[sq])) == {(CORRUPT, f) for f in CORRUPT_FRAMES}
    assert (m.residual_px[sq] > 10.0).all()
    # the deleted target is a dashed ring at the solution's projection in the deleted frames
    m = marks[DELETED_CAM]
    da = m.kind == "dash"
    assert set(zip(m.target[da], m.frame[da])) == {(deleted, f) for f in DELETED_FRAMES}
    assert (m.rgb[da] == Q.LOST_MARK_RGB).all()
    # ... which is where the target was tracked before and after (it moves < 3 px per frame here)
    near = tracks.uv_px[(tracks.camera == DELETED_CAM) & (tracks.target == deleted)
                        & (tracks.frame == DELETED_FRAMES[0] - 1)][0]
    assert np.linalg.norm(m.uv_px[da][0] - near) < 3.0


def test_blender_locations_project_back(built):
    cal = built["case"].cameras[CORRUPT_CAM].calibration
    rng = np.random.default_rng(1)
    w, h = cal.image_size
    uv = np.column_stack([rng.uniform(0, w - 1, 50), rng.uniform(0, h - 1, 50)])
    uv[3] = np.nan
    loc = blender_mark_locations(uv, cal.K, cal.dist, 100.0)
    assert np.isnan(loc[3]).all()
    ok = np.isfinite(uv).all(axis=1)
    np.testing.assert_allclose(loc[ok, 2], -100.0)
    p_cv = loc[ok] * [1.0, -1.0, -1.0]                         # Blender camera local -> OpenCV camera
    proj, _ = cv2.projectPoints(p_cv.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), cal.K, np.asarray(cal.dist))
    err = np.abs(proj[:, 0] - uv[ok]).max()
    print(f"MEASURED mark location re-projected: max {err:.2e} px")
    assert err < PROJ_TOL_PX


def test_missing_file_is_one_line(built, tmp_path):
    with pytest.raises(MdhInputError, match="cameras.csv: not found"):
        (tmp_path / "tracks.csv").write_text((built["results"] / "tracks.csv").read_text())
        (tmp_path / "poses.csv").write_text((built["results"] / "poses.csv").read_text())
        results_tracking_qc(built["case"], tmp_path)


def test_marks_from_an_empty_camera(built):
    qc = results_tracking_qc(built["case"], built["results"])
    m = marks_from_qc(qc, "no_such_camera")
    assert len(m) == 0 and m.uv_px.shape == (0, 2) and m.rgb.shape == (0, 3)


# ----------------------------------------------------------------------------- the Blender overlay
#: Blender's projection of a mark object's centre vs the software overlay's pixel (float32 locations
#: at 100 mm: ~1e-5 px), its colour vs the sRGB-decoded one; a rendered ring's centroid (px).
BLENDER_TOL_PX = 0.01
COLOUR_TOL = 1e-5
RENDER_CENTROID_TOL_PX = 0.3


@pytest.fixture(scope="module")
def blender_scene(built):
    pytest.importorskip("bpy")
    from synthetic.overlay import add_target_marks, addon_module, ensure_addon

    bpy = ensure_addon()
    bpy.ops.wm.read_homefile(use_empty=True)
    assert bpy.ops.mdh.import_case(case_path=str(built["case_path"]), results_dir=str(built["results"])) == {"FINISHED"}
    scene = bpy.context.scene
    sc = addon_module(bpy, "scene")
    cams = sc.case_cameras(scene)
    counts = add_target_marks(bpy, scene, built["case_path"], built["results"], cams)
    return {"bpy": bpy, "scene": scene, "sc": sc, "marks_mod": addon_module(bpy, "marks"), "cams": cams,
            "counts": counts}


def _blender_pixels(bpy, scene, cam_ob, pts_world, cal):
    """Blender's pinhole projection of world points (the renderer's matrices), then the lens
    distortion with cv2.projectPoints: where the overlay shows them (px)."""
    r = scene.render
    P = np.array(cam_ob.calc_matrix_camera(bpy.context.evaluated_depsgraph_get(), x=r.resolution_x,
                                           y=r.resolution_y, scale_x=r.pixel_aspect_x, scale_y=r.pixel_aspect_y))
    V = np.linalg.inv(np.array([list(row) for row in cam_ob.matrix_world]))
    h = (P @ V @ np.column_stack([pts_world, np.ones(len(pts_world))]).T).T
    ndc = h[:, :2] / h[:, 3:4]
    u = (ndc[:, 0] + 1) / 2 * r.resolution_x - 0.5
    v = (1 - ndc[:, 1]) / 2 * r.resolution_y - 0.5
    K = cal.K
    xy1 = np.column_stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones(len(u))])
    proj, _ = cv2.projectPoints(xy1.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, np.asarray(cal.dist))
    return proj[:, 0]


@pytest.mark.blender
def test_blender_marks_where_the_software_overlay_draws_them(built, blender_scene):
    bpy, scene, sc, cams = (blender_scene[k] for k in ("bpy", "scene", "sc", "cams"))
    case = built["case"]
    marks = results_marks(case, built["results"])
    assert blender_scene["counts"] == {c: len(m) for c, m in marks.items()}
    worst, checked = 0.0, 0
    for cam, frames in ((CORRUPT_CAM, (0, CORRUPT_FRAMES[0])), (DELETED_CAM, (DELETED_FRAMES[1],))):
        cam_ob, m, cal = cams[cam], marks[cam], case.cameras[cam].calibration
        sc.apply_camera_render_settings(scene, cam_ob)
        obs = [ob for ob in bpy.data.collections["MDH marks " + cam].objects]
        for f in frames:
            scene.frame_set(f)
            at = m.frame == f
            expected = {(k, t) for k, t in zip(m.kind[at], m.target[at])}
            expected |= {("cross", t) for k, t, p in zip(m.kind[at], m.target[at], m.uv_pred_px[at])
                         if k != "dash" and np.isfinite(p).all()}
            shown = [ob for ob in obs if not ob.hide_render]
            assert {tuple(ob["mdh_mark"]) for ob in shown} == expected
            for ob in shown:
                shape, tgt = ob["mdh_mark"]
                i = np.flatnonzero(at & (m.target == tgt))[0]
                want = m.uv_pred_px[i] if shape == "cross" else m.uv_px[i]
                got = _blender_pixels(bpy, scene, cam_ob, np.array([ob.matrix_world.translation]), cal)[0]
                worst = max(worst, float(np.abs(got - want).max()))
                checked += 1
                if shape != "cross":
                    lin = blender_scene["marks_mod"]._linear(m.rgb[i])
                    np.testing.assert_allclose(np.array(ob.color[:3]), lin, atol=COLOUR_TOL)
            kinds = {ob["mdh_mark"][0] for ob in shown}
            assert ("square" in kinds) == (cam == CORRUPT_CAM and f in CORRUPT_FRAMES)
            assert ("dash" in kinds) == (cam == DELETED_CAM)
    print(f"MEASURED Blender mark centres vs software overlay: max {worst:.2e} px over {checked} marks")
    assert worst < BLENDER_TOL_PX


@pytest.mark.blender
def test_blender_rendered_marks(built, blender_scene, tmp_path):
    scene, sc, cams = (blender_scene[k] for k in ("scene", "sc", "cams"))
    case, f = built["case"], CORRUPT_FRAMES[0]
    m = results_marks(case, built["results"])[CORRUPT_CAM]
    blender_scene["marks_mod"].show_marks_of(scene, CORRUPT_CAM)
    sc.render_overlay(scene, cams[CORRUPT_CAM], tmp_path / "png", "PNG", "CYCLES", 4, 1.0, f, f)
    img = cv2.imread(str(tmp_path / "png" / f"frame_{f:06d}.png"))[..., ::-1].astype(int)   # RGB
    h, w = img.shape[:2]
    yy, xx = np.mgrid[0:h, 0:w]

    def near_colour(uv, rgb, r_in, r_out):
        d = np.hypot(xx - uv[0], yy - uv[1])
        sel = (d >= r_in) & (d <= r_out) & (np.abs(img - rgb).max(axis=2) <= 40)
        return sel

    at = (m.frame == f)
    sq = np.flatnonzero(at & (m.kind == "square"))[0]
    sel = near_colour(m.uv_px[sq], Q.OUTLIER_RGB, 0.0, 10.0)
    assert sel.sum() > 30                                       # the magenta square (perimeter ~56 px)
    # a green ring alone (no other mark within 3 ring radii), the nearest such to the principal point
    # (far from it the lens distortion bends the ring: its pixels' centroid moves off the centre)
    rings = np.flatnonzero(at & (m.kind == "ring") & (m.rgb == Q.GOOD_RGB).all(axis=1))
    uv_all = m.uv_px[at]
    alone = [i for i in rings if np.sort(np.linalg.norm(uv_all - m.uv_px[i], axis=1))[1] > 21.0]
    assert alone
    K = case.cameras[CORRUPT_CAM].calibration.K
    i = min(alone, key=lambda k: np.hypot(*(m.uv_px[k] - K[:2, 2])))
    sel = near_colour(m.uv_px[i], Q.GOOD_RGB, 4.0, 10.0)
    assert sel.sum() > 0.6 * 2 * np.pi * 7 * 2
    # centroid weighted by closeness to the ring's colour (a hard threshold is biased by the
    # anti-aliased edges over the head's shading)
    wgt = np.clip(1.0 - np.abs(img - Q.GOOD_RGB).max(axis=2) / 80.0, 0.0, None)
    d = np.hypot(xx - m.uv_px[i][0], yy - m.uv_px[i][1])
    wgt[(d < 4.0) | (d > 10.0)] = 0.0
    c = np.array([(wgt * xx).sum(), (wgt * yy).sum()]) / wgt.sum()
    print(f"MEASURED rendered ring centroid - measured position: {c - m.uv_px[i]} px")
    assert np.abs(c - m.uv_px[i]).max() < RENDER_CENTROID_TOL_PX
