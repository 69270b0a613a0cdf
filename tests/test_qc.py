"""Tracking QA: tracking_qc.csv against residuals recomputed here, the overlay's marks, the heat map."""

import csv
import warnings

import cv2
import numpy as np
import pytest

from mdh_core.io.case import load_case
from mdh_core.io.tables import Tracks, read_tracks, status_of
from synthetic.fastcase import SynthSpec, make_case

#: The corrupted target (moved by OFFSET_PX in CORRUPT_FRAMES of CORRUPT_CAM) and the deleted one.
CORRUPT, CORRUPT_CAM, CORRUPT_FRAMES, OFFSET_PX = "H02", "cam_0", (5, 6, 7, 8), 12.0
DELETED_CAM, DELETED_FRAMES = "cam_1", (10, 11, 12, 13, 14)
#: The deleted target is the car target of DELETED_CAM farthest from the others (its marks stand alone).
DELETED = None


@pytest.fixture(scope="module")
def solved(tmp_path_factory):
    """A 20-frame case with video; one target's track corrupted, another's rows deleted, solved."""
    from mdh_core.solve.solver import solve_case

    d = tmp_path_factory.mktemp("qccase")
    path = make_case(SynthSpec(video=True, n_frames=20), d)
    case = load_case(path, need_videos=True, need_meshes=True)
    assert all(c.frame_shift == 0 for c in case.cameras.values())   # video frame = case frame here
    t = read_tracks(d / "tracks.csv", cameras=list(case.cameras), targets=case.all_target_ids())
    global DELETED
    m = (t.camera == DELETED_CAM) & (t.frame == DELETED_FRAMES[0])
    uv, names = t.uv_px[m], t.target[m]
    gap = [np.delete(np.linalg.norm(uv - u, axis=1), k).min() for k, u in enumerate(uv)]
    car = [n.startswith("C") and np.count_nonzero((t.target == n) & (t.camera == DELETED_CAM)) == 20
           for n in names]
    DELETED = names[int(np.argmax(np.where(car, gap, -1)))]
    for tgt, cam in ((CORRUPT, CORRUPT_CAM), (DELETED, DELETED_CAM)):   # both tracked in every frame
        assert np.count_nonzero((t.target == tgt) & (t.camera == cam)) == 20
    uv = t.uv_px.astype(float).copy()
    bad = (t.target == CORRUPT) & (t.camera == CORRUPT_CAM) & np.isin(t.frame, CORRUPT_FRAMES)
    uv[bad] += [OFFSET_PX, 0.0]
    keep = ~((t.target == DELETED) & (t.camera == DELETED_CAM) & np.isin(t.frame, DELETED_FRAMES))
    tracks = Tracks(t.frame[keep], t.camera[keep], t.target[keep], uv[keep], t.quality[keep], t.source)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        solution = solve_case(case, tracks)
    return case, tracks, solution


def _reference_residuals(case, tracks, solution):
    """(camera, target) -> residuals (px) per frame, with cv2.projectPoints, in frames whose pose is
    ok or suspect; and the frames of each (camera, target)."""
    cams = {c.name: c for c in solution.cameras}
    bodies = {b.name: b for b in solution.bodies}
    owner = {t: ("car", p) for t, p in zip(case.car_targets.ids, case.car_targets.xyz_mm)}
    for name, b in case.bodies.items():
        owner.update({t: (name, p) for t, p in zip(b.targets.ids, b.targets.xyz_mm)})
    out = {}
    for f, cam, tgt, uv in zip(tracks.frame, tracks.camera, tracks.target, tracks.uv_px):
        ct = cams[cam]
        i = np.flatnonzero(ct.frame == f)
        if not len(i):
            continue
        T = np.linalg.inv(ct.T_car_from_body[i[0]])
        name, p = owner[tgt]
        if name != "car":
            bt = bodies[name]
            j = np.flatnonzero(bt.frame == f)
            if not len(j) or status_of(bt)[j[0]] not in ("ok", "suspect"):
                continue
            T = T @ bt.T_car_from_body[j[0]]
        cal = case.cameras[cam].calibration
        rvec, _ = cv2.Rodrigues(T[:3, :3])
        proj, _ = cv2.projectPoints(np.asarray(p, float).reshape(1, 1, 3), rvec, T[:3, 3], cal.K, cal.dist)
        out.setdefault((cam, tgt), {})[int(f)] = float(np.linalg.norm(proj.ravel() - uv))
    return out


def _read_qc(path):
    with open(path, newline="") as f:
        return {(r["camera"], r["target"]): r for r in csv.DictReader(f)}


def test_tracking_qc_table_against_recomputed_residuals(solved, tmp_path):
    from mdh_core.show.qc import NO_ROW_REASON, QC_COLUMNS, qc_table, tracking_qc, write_tracking_qc
    from mdh_core.solve.pose import OUTLIER_RESIDUAL_PX

    case, tracks, solution = solved
    qc = tracking_qc(case, tracks, solution)
    write_tracking_qc(tmp_path / "tracking_qc.csv", qc_table(qc, case))
    assert (tmp_path / "tracking_qc.csv").read_text().splitlines()[0] == ",".join(QC_COLUMNS)
    table = _read_qc(tmp_path / "tracking_qc.csv")
    ref = _reference_residuals(case, tracks, solution)
    keys = set(zip(tracks.camera, tracks.target))
    assert set(table) == keys
    for (cam, tgt), row in table.items():
        m = (tracks.camera == cam) & (tracks.target == tgt)
        assert int(row["rows_tracked"]) == m.sum()
        assert row["owner"] == ("car" if tgt.startswith("C") else "head")
        assert float(row["mean_quality"]) == pytest.approx(np.mean(tracks.quality[m]), abs=1e-4)
        r = np.array(list(ref.get((cam, tgt), {}).values()))
        assert int(row["rows_solved"]) == len(r)
        if len(r):
            assert float(row["residual_rms_px"]) == pytest.approx(np.sqrt(np.mean(r ** 2)), abs=2e-4)
            assert float(row["residual_max_px"]) == pytest.approx(r.max(), abs=2e-4)
    # the corrupted target: an outlier in exactly the corrupted frames (or their pose rejected)
    bad = table[(CORRUPT_CAM, CORRUPT)]
    assert int(bad["outlier_frames"]) == len(CORRUPT_FRAMES)
    assert float(bad["residual_max_px"]) > OUTLIER_RESIDUAL_PX
    # the other targets are not outliers, and fit to well under a pixel
    clean = [r for k, r in table.items() if k != (CORRUPT_CAM, CORRUPT)]
    assert all(int(r["outlier_frames"]) == 0 for r in clean)
    assert max(float(r["residual_max_px"]) for r in clean) < 0.5
    # the deleted target: lost in exactly the deleted frames, with a reason
    lost = table[(DELETED_CAM, DELETED)]
    assert int(lost["frames_lost"]) == len(DELETED_FRAMES)
    assert lost["lost_reasons"] == f"{NO_ROW_REASON}: {len(DELETED_FRAMES)}"
    assert all(int(r["frames_lost"]) == 0 for k, r in table.items() if k != (DELETED_CAM, DELETED))
    # predicted where the truth puts it
    truth = read_tracks(case.path.parent / "truth" / "tracks.csv")
    for f in DELETED_FRAMES:
        p = [u for t, u in qc.lost_pred[(DELETED_CAM, f)] if t == DELETED]
        m = (truth.camera == DELETED_CAM) & (truth.target == DELETED) & (truth.frame == f)
        assert len(p) == 1 and np.linalg.norm(p[0] - truth.uv_px[m][0]) < 0.5   # px


def test_tracking_qc_reasons_from_the_trackers_report(solved):
    from mdh_core.show.qc import qc_table, tracking_qc

    case, tracks, solution = solved
    report = {"cameras": {DELETED_CAM: {DELETED: [{"from_frame": 10, "to_frame": 12, "reason": "occluded"},
                                                  {"from_frame": 13, "to_frame": 19, "reason": "left the image"}]}}}
    rows = {(r["camera"], r["target"]): r for r in qc_table(tracking_qc(case, tracks, solution, report), case)}
    r = rows[(DELETED_CAM, DELETED)]
    # frames 15..19 have rows: the report's range does not count them
    assert r["frames_lost"] == 5
    assert r["lost_reasons"] == "occluded: 3; left the image: 2"


def test_residual_grid_states(solved):
    from mdh_core.show.qc import residual_grid, tracking_qc

    case, tracks, solution = solved
    qc = tracking_qc(case, tracks, solution)
    targets, frames, res, state = residual_grid(qc, DELETED_CAM)
    k = [t for _, t in targets].index(DELETED)
    assert list(frames) == list(range(20))
    assert set(np.flatnonzero(state[k] == 4)) == set(DELETED_FRAMES)
    assert targets[0][0] == "car"
    targets, frames, res, state = residual_grid(qc, CORRUPT_CAM)
    k = [t for _, t in targets].index(CORRUPT)
    assert set(np.flatnonzero(state[k] == 3)) == set(CORRUPT_FRAMES)
    assert np.nanmax(res[k]) > 10.0


def _ring_fraction(img, centre, radius, rgb, tol=40):
    """Fraction of the pixels on a circle about ``centre`` within ``tol`` of colour ``rgb``."""
    a = np.radians(np.arange(0, 360, 5))
    x = np.round(centre[0] + radius * np.cos(a)).astype(int)
    y = np.round(centre[1] + radius * np.sin(a)).astype(int)
    px = img[y, x][:, ::-1].astype(int)         # BGR -> RGB
    return np.mean(np.abs(px - np.asarray(rgb)).max(axis=1) <= tol)


def test_overlay_frame_marks_targets(solved, tmp_path):
    from mdh_core.pipeline.outputs import stored_poses
    from mdh_core.show import qc as Q
    from mdh_core.show.pictures import OVERLAY_MAX_HEIGHT, write_overlay
    from mdh_core.show.render import MARK_LINE_PX, MARK_RING_PX, MARK_SQUARE_PX

    case, tracks, solution = solved
    qc = Q.tracking_qc(case, tracks, solution)
    f_lost, f_bad = 12, 6
    stills = {f_lost: tmp_path / "lost.png", f_bad: tmp_path / "bad.png"}
    poses = stored_poses(solution.bodies)
    write_overlay(case, "head", poses["head"], stored_poses(solution.cameras), None, tmp_path / "o.mp4",
                  qc=qc, stills=stills, frame_step=6)
    plain = tmp_path / "plain.png"          # the same frame without the marks
    write_overlay(case, "head", poses["head"], stored_poses(solution.cameras), None, tmp_path / "p.mp4",
                  stills={f_lost: plain}, frame_step=6)
    w_img, h_img = case.cameras["cam_0"].calibration.image_size
    s = OVERLAY_MAX_HEIGHT / h_img
    tile_w = int(round(w_img * s))
    x_off = {c: k * tile_w for k, c in enumerate(case.cameras)}

    def at(cam, uv):
        return (x_off[cam] + s * (uv[0] + 0.5) - 0.5, s * (uv[1] + 0.5) - 0.5)

    img = cv2.imread(str(stills[f_bad]))
    # a clean target (the one farthest from the others, away from the text boxes): a green ring at
    # its measured position
    i = qc.at("cam_0", f_bad)
    uv = np.array([at("cam_0", u) for u in qc.uv_px[i]])
    gap = np.array([np.delete(np.linalg.norm(uv - u, axis=1), k).min() for k, u in enumerate(uv)])
    usable = (qc.residual_px[i] < Q.RESIDUAL_GOOD_PX) & (uv[:, 1] > 100) & (uv[:, 1] < img.shape[0] - 150) \
        & (uv[:, 0] > 20) & (uv[:, 0] < tile_w - 60)
    k = int(np.argmax(np.where(usable, gap, -1)))
    assert usable[k] and gap[k] > 4 * MARK_RING_PX
    assert _ring_fraction(img, uv[k], MARK_RING_PX, Q.GOOD_RGB) > 0.8
    # ... and no green ring where there is no target
    assert _ring_fraction(img, uv[k] + [0, 2 * MARK_RING_PX], MARK_RING_PX, Q.GOOD_RGB) < 0.2
    # the corrupted one: a magenta square at the measured (wrong) position
    m = (tracks.camera == CORRUPT_CAM) & (tracks.target == CORRUPT) & (tracks.frame == f_bad)
    cx, cy = at(CORRUPT_CAM, tracks.uv_px[m][0])
    edge = img[int(round(cy)) + MARK_SQUARE_PX, int(round(cx)) - 3:int(round(cx)) + 4][:, ::-1].astype(int)
    assert (np.abs(edge - Q.OUTLIER_RGB).max(axis=1) <= 40).mean() > 0.8
    # the lost one: marks drawn about its prediction (the centroid of the pixels the marks changed,
    # left of the id label, is the predicted position)
    img, ref = cv2.imread(str(stills[f_lost])), cv2.imread(str(plain))
    p = [u for t, u in qc.lost_pred[(DELETED_CAM, f_lost)] if t == DELETED][0]
    cx, cy = at(DELETED_CAM, p)
    r = MARK_RING_PX + MARK_LINE_PX
    x0, y0 = int(round(cx)) - r, int(round(cy)) - r
    box = np.abs(img[y0:y0 + 2 * r + 1, x0:x0 + 2 * r + 1].astype(int)
                 - ref[y0:y0 + 2 * r + 1, x0:x0 + 2 * r + 1]).max(axis=2) > 40
    yy, xx = np.nonzero(box)
    assert len(yy) > 2 * np.pi * MARK_RING_PX * 0.3
    assert np.hypot(xx.mean() + x0 - cx, yy.mean() + y0 - cy) < 1.5      # px


def test_target_marks_on_a_plain_image():
    """The marks themselves: a ring of the residual's colour, a dashed grey ring, a magenta square."""
    from mdh_core.show import qc as Q
    from mdh_core.show.render import MARK_RING_PX, MARK_SQUARE_PX, draw_target_marks

    img = np.full((200, 300, 3), 60, np.uint8)
    draw_target_marks(img, [("A", (50.0, 50.0), (50.3, 50.0), 0.05, False),
                            ("B", (150.0, 50.0), (150.0, 50.2), 0.2, False),
                            ("C", (250.0, 50.0), (250.0, 50.0), 0.5, False),
                            ("D", (50.0, 150.0), (62.0, 150.0), 12.0, True)],
                      [("E", (150.0, 150.0))])
    for centre, rgb in (((50, 50), Q.GOOD_RGB), ((150, 50), Q.FAIR_RGB), ((250, 50), Q.BAD_RGB)):
        assert _ring_fraction(img, centre, MARK_RING_PX, rgb) > 0.9
    assert Q.residual_class_rgb(0.05) == Q.GOOD_RGB and Q.residual_class_rgb(0.2) == Q.FAIR_RGB
    assert Q.residual_class_rgb(0.5) == Q.BAD_RGB and Q.residual_class_rgb(0.05, outlier=True) == Q.OUTLIER_RGB
    dashes = _ring_fraction(img, (150, 150), MARK_RING_PX, Q.LOST_MARK_RGB)
    assert 0.2 < dashes < 0.85                        # dashed: part of the circle (solid rings > 0.9)
    edge = img[150 + MARK_SQUARE_PX, 45:56][:, ::-1].astype(int)
    assert (np.abs(edge - Q.OUTLIER_RGB).max(axis=1) <= 40).all()
    corner = img[150 + MARK_SQUARE_PX, 50 + MARK_SQUARE_PX][::-1].astype(int)   # a square, not a ring
    assert np.abs(corner - Q.OUTLIER_RGB).max() <= 40


def test_qc_heat_map_png(solved, tmp_path):
    import matplotlib.image as mpimg

    from mdh_core.pipeline.outputs import qc_panels
    from mdh_core.show import qc as Q
    from mdh_core.show.plots import plot_qc_residuals, qc_residuals_figure

    case, tracks, solution = solved
    panels = qc_panels(case, Q.tracking_qc(case, tracks, solution))
    assert [p["camera"] for p in panels] == list(case.cameras)
    fig = qc_residuals_figure(panels)
    axes = fig.axes
    assert len(axes) == 2 and all(ax.get_xlabel() == "time (ms)" for ax in axes)
    # the lost cells are grey, the outlier cells magenta in the drawn image
    k = panels[1]["targets"].index(("car", DELETED))
    im = axes[1].images[0].get_array()
    np.testing.assert_allclose(im[k, list(DELETED_FRAMES)], np.tile(np.asarray(Q.LOST_RGB) / 255, (5, 1)))
    k = panels[0]["targets"].index(("head", CORRUPT))
    im = axes[0].images[0].get_array()
    np.testing.assert_allclose(im[k, list(CORRUPT_FRAMES)], np.tile(np.asarray(Q.OUTLIER_RGB) / 255, (4, 1)))
    assert plot_qc_residuals(panels, tmp_path / "qc_residuals.png") == 2
    assert mpimg.imread(tmp_path / "qc_residuals.png").shape[1] >= 1000


def test_distance_sigmas_match_the_scalar_formula(solved):
    from mdh_core.distance.stage import distance_case, distance_sigmas_mm
    from mdh_core.pipeline.outputs import stored_poses
    from mdh_core.pipeline.summary import distance_sigma_mm

    case, tracks, solution = solved
    poses = stored_poses(solution.bodies)
    rows = distance_case(case, poses)
    s = distance_sigmas_mm(rows, poses, solution.covariances)
    b = poses["head"]
    for i in range(0, len(rows), 3):
        fi = int(np.flatnonzero(b.frame == rows.frame[i])[0])
        ref = distance_sigma_mm(solution.covariances["head"][fi], b.T_car_from_body[fi], rows.body_xyz_mm[i],
                                rows.object_xyz_mm[i])
        assert s[i] == pytest.approx(ref, rel=1e-9)
    # without covariances: the pose's sigma_mm (the documented conservative stand-in)
    s2 = distance_sigmas_mm(rows, poses)
    np.testing.assert_allclose(s2, b.extra["sigma_mm"][np.searchsorted(b.frame, rows.frame)])
