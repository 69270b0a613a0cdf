"""Issue 16, targets lost without cause: the group search, the acquisition from the geometry,
re-acquisition after an occlusion, quality dips (numpy-rendered fastcase cases, exact truth).

References: the synthetic generator's exact projections (``truth/tracks.csv``: targets whole in
the frame; ``drawn_tracks``: every target drawn, also partly cut or covered) and true head
poses. Tolerances in px against those exact centres.
"""

from __future__ import annotations

import csv
import json
import math

import cv2
import numpy as np
import pytest

from mdh_core.cli import main
from mdh_core.io.tables import read_tracks, write_tracks
from mdh_core.track import acquire, loop
from mdh_core.track.detectors import TargetModel
from mdh_core.track.group_search import group_shift
from mdh_core.track.options import resolve_options
from mdh_core.track.targets import render_coverage
from synthetic.fastcase import SynthSpec, generate, make_case

#: Share of the truth target-frames that must be tracked.
MIN_COVERAGE = 0.95
#: Largest centre error of a tracked row against its exact projection, px.
MAX_ERROR_PX = 0.1
#: A row without a truth row (a target drawn but cut by the border or partly covered) must lie
#: this close to its exact drawn centre, px (else it latched onto something else).
EXTRA_ROW_PX = 1.0
#: A target entering the view is acquired within this many frames of its first truth row.
ACQUIRE_WITHIN_FRAMES = 1


def _rows(tracks):
    return {(int(f), c, t): uv for f, c, t, uv in zip(tracks.frame, tracks.camera, tracks.target, tracks.uv_px)}


def _figures(spec, case_path, out_dir):
    """Tracked rows vs the exact truth: coverage, largest error, largest error of extra rows."""
    got = _rows(read_tracks(out_dir / "tracks.csv"))
    truth = _rows(read_tracks(case_path.parent / "truth" / "tracks.csv"))
    drawn = _rows(generate(spec).drawn_tracks)
    common = [k for k in truth if k in got]
    err = [float(np.linalg.norm(got[k] - truth[k])) for k in common]
    extra = [float(np.linalg.norm(got[k] - drawn[k])) if k in drawn else math.inf for k in got if k not in truth]
    return dict(coverage=len(common) / len(truth), max=max(err), extra_max=max(extra, default=0.0)), got, truth


@pytest.fixture(scope="module")
def ten_frames(tmp_path_factory):
    spec = SynthSpec(video=True, n_frames=10)
    return spec, make_case(spec, tmp_path_factory.mktemp("ten") / "case", truth_distances=False)


def test_ten_frame_case_tracks_its_targets_and_solves_the_head(ten_frames, tmp_path, capsys):
    """The 10-frame fastcase crash (head at up to 80 px/frame, 44 px/frame^2): before issue 16
    all head targets were lost at frame 2 (coverage 0.69, head solved in 2 of 10 frames)."""
    spec, case = ten_frames
    out = tmp_path / "run"
    assert main(["run", str(case), "--out", str(out)]) == 0, capsys.readouterr().err
    fig, _, _ = _figures(spec, case, out)
    assert fig["coverage"] >= MIN_COVERAGE and fig["max"] < MAX_ERROR_PX, fig
    assert fig["extra_max"] < EXTRA_ROW_PX, fig
    with open(out / "poses.csv") as f:
        solved = {int(r["frame"]) for r in csv.DictReader(f) if r["body"] == "head" and r["status"] == "ok"}
    assert solved == set(range(spec.n_frames)), sorted(solved)


def test_ten_frame_case_without_group_search_loses_the_head(ten_frames, tmp_path, capsys, monkeypatch):
    """Control: without the group search and the acquisition from the geometry the head's
    targets are lost, so the test above can fail."""
    monkeypatch.setattr(loop, "group_shift", lambda *a, **k: None)
    monkeypatch.setattr(acquire, "PNP_MIN_TARGETS", 10**6)
    spec, case = ten_frames
    out = tmp_path / "o"
    assert main(["track", str(case), "--out", str(out)]) == 0, capsys.readouterr().err
    fig, _, _ = _figures(spec, case, out)
    assert fig["coverage"] < MIN_COVERAGE, fig


def _without_seed(case, camera, target):
    """Delete the seed rows of one target in one camera."""
    path = case.parent / "seeds.csv"
    seeds = read_tracks(path)
    write_tracks(path, seeds.select(~((seeds.camera == camera) & (seeds.target == target))))


def test_unseeded_car_target_acquired_from_the_geometry(tmp_path, capsys):
    """A car target without a seed is predicted from the car's pose (PnP on the tracked car
    targets) and tracked from its seed frame on, to within MAX_ERROR_PX."""
    spec = SynthSpec(video=True, n_frames=10)
    case = make_case(spec, tmp_path / "case", truth_distances=False)
    _without_seed(case, "cam_0", "C05")
    out = tmp_path / "o"
    assert main(["track", str(case), "--out", str(out)]) == 0, capsys.readouterr().err
    fig, got, truth = _figures(spec, case, out)
    keys = [k for k in truth if k[1:] == ("cam_0", "C05")]
    assert len(keys) == spec.n_frames
    err = [float(np.linalg.norm(got[k] - truth[k])) if k in got else math.inf for k in keys]
    assert max(err) < MAX_ERROR_PX, err
    assert fig["extra_max"] < EXTRA_ROW_PX, fig


def test_car_target_entering_the_view_is_acquired(tmp_path, capsys, monkeypatch):
    """The sled moves the car 150 mm: car target C05 enters cam_1's image from the left at
    frame 5 (first truth row; its pattern is whole from frame 3), unseeded. It is acquired within
    ACQUIRE_WITHIN_FRAMES of that and tracked to within MAX_ERROR_PX; without the acquisition
    it is never tracked (control)."""
    spec = SynthSpec(video=True, n_frames=20, car_motion_mm=150.0, handover=False)
    case = make_case(spec, tmp_path / "case", truth_distances=False)
    truth = _rows(read_tracks(case.parent / "truth" / "tracks.csv"))
    keys = sorted(k for k in truth if k[1:] == ("cam_1", "C05"))
    first = keys[0][0]
    assert first > 0, "the case no longer has a target entering the view"
    _without_seed(case, "cam_1", "C05")         # the generator seeds it at its first truth row
    out = tmp_path / "o"
    assert main(["track", str(case), "--out", str(out)]) == 0, capsys.readouterr().err
    fig, got, _ = _figures(spec, case, out)
    mine = sorted(f for f, c, t in got if (c, t) == ("cam_1", "C05"))
    assert mine and mine[0] <= first + ACQUIRE_WITHIN_FRAMES, (mine, first)
    err = [float(np.linalg.norm(got[k] - truth[k])) if k in got else math.inf
           for k in keys if k[0] > first + ACQUIRE_WITHIN_FRAMES]
    assert max(err) < MAX_ERROR_PX, err
    assert fig["extra_max"] < EXTRA_ROW_PX, fig

    monkeypatch.setattr(acquire, "PNP_MIN_TARGETS", 10**6)
    out2 = tmp_path / "o2"
    assert main(["track", str(case), "--out", str(out2)]) == 0, capsys.readouterr().err
    got2 = _rows(read_tracks(out2 / "tracks.csv"))
    assert not any((c, t) == ("cam_1", "C05") for _, c, t in got2)


def _cover(case, camera, frames, uv_px, half_px):
    """Paint a uniform square (the frame's median grey) over ``uv_px`` in the given frames."""
    folder = case.parent / "video" / camera
    for f in frames:
        path = folder / f"frame_{f:06d}.png"
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        u, v = int(round(uv_px[f][0])), int(round(uv_px[f][1]))
        img[v - half_px:v + half_px + 1, u - half_px:u + half_px + 1] = np.median(img)
        cv2.imwrite(str(path), img)


def test_occluded_car_target_comes_back(tmp_path, capsys):
    """A car target covered for 3 frames has no rows there, reported as occluded, and is
    tracked again to within MAX_ERROR_PX from the first uncovered frame."""
    spec = SynthSpec(video=True, n_frames=10)
    case = make_case(spec, tmp_path / "case", truth_distances=False)
    truth = _rows(read_tracks(case.parent / "truth" / "tracks.csv"))
    covered = (3, 4, 5)
    uv = {f: truth[(f, "cam_0", "C07")] for f in covered}
    _cover(case, "cam_0", covered, uv, 24)
    out = tmp_path / "o"
    assert main(["track", str(case), "--out", str(out)]) == 0, capsys.readouterr().err
    got = _rows(read_tracks(out / "tracks.csv"))
    assert not any((f, "cam_0", "C07") in got for f in covered)
    after = [k for k in truth if k[1:] == ("cam_0", "C07") and k[0] > max(covered)]
    err = [float(np.linalg.norm(got[k] - truth[k])) if k in got else math.inf for k in after]
    assert after and max(err) < MAX_ERROR_PX, err
    report = json.loads((out / "tracking_report.json").read_text())["cameras"]["cam_0"]["C07"]
    assert [(r["from_frame"], r["to_frame"]) for r in report] == [(3, 5)], report
    assert report[0]["reason"].startswith("occluded"), report


def test_quality_lost_frames_is_checked():
    """The option must be an integer >= 1, in a one-line error naming it."""
    assert resolve_options({"quality_lost_frames": 2}).quality_lost_frames == 2
    assert resolve_options({}).quality_lost_frames == 3
    for bad in (0, 1.5, True):
        with pytest.raises(Exception, match="quality_lost_frames"):
            resolve_options({"quality_lost_frames": bad})


#: The group search's per-target start (the whole pixel of its correlation peak) must lie
#: within this of the exact centre, px (rounding alone: up to 0.71 px).
GROUP_START_PX = 1.0


def _constellation(centres_px, radius_px=7.0, size=(400, 300)):
    """Grey image with dark quadrant targets at ``centres_px`` (exact coverage rendering)."""
    img = np.full((size[1], size[0]), 200.0)
    for uv in centres_px:
        img -= 150.0 * render_coverage("quadrant", size, uv, radius_px, supersample=4)
    return img.astype(np.float32)


def test_group_shift_finds_a_body_moved_far_from_its_predictions():
    """Eight look-alike targets 30 px apart, all 45 px from their predictions (each a further
    +-4 px off: rotation): every start lies within GROUP_START_PX of its exact centre, where a
    per-target search would find a neighbour as often as itself."""
    rng = np.random.default_rng(3)
    grid = [(100.0 + 30.0 * a + 0.3 * b, 100.0 + 30.0 * b) for a in range(4) for b in range(2)]
    jitter = rng.uniform(-4.0, 4.0, (len(grid), 2))
    true = [(u + 45.0 + du, v - 12.0 + dv) for (u, v), (du, dv) in zip(grid, jitter)]
    model = TargetModel("quadrant", 7.0)
    found = group_shift(_constellation(true), grid, [model] * len(grid), [None] * len(grid))
    assert found is not None and all(f is not None for f in found), found
    err = [math.hypot(f[0] - t[0], f[1] - t[1]) for f, t in zip(found, true)]
    assert max(err) <= GROUP_START_PX, err


def test_group_shift_without_the_body_finds_nothing():
    """Control: the same predictions on an image without targets (noise) return None."""
    rng = np.random.default_rng(4)
    img = (200.0 + rng.normal(0.0, 3.0, (300, 400))).astype(np.float32)
    grid = [(100.0 + 30.0 * a, 100.0 + 30.0 * b) for a in range(4) for b in range(2)]
    model = TargetModel("quadrant", 7.0)
    assert group_shift(img, grid, [model] * len(grid), [None] * len(grid)) is None


def _set_tracking_option(case, line):
    """Add ``line`` to the case's ``[tracking]`` table."""
    text = case.read_text()
    assert "\n[tracking]\n" in text
    case.write_text(text.replace("\n[tracking]\n", f"\n[tracking]\n{line}\n", 1))


@pytest.mark.parametrize("lost_after", [3, 1])
def test_one_frame_quality_dip_is_not_a_loss(tmp_path, capsys, lost_after):
    """Half of car target C07's pattern is covered in frame 4 only: that frame has no row (its
    quality drops), the target is tracked again from frame 5 to within MAX_ERROR_PX, and the
    report calls frame 4 a dip, not a loss, unless ``quality_lost_frames = 1``."""
    spec = SynthSpec(video=True, n_frames=10)
    case = make_case(spec, tmp_path / "case", truth_distances=False)
    if lost_after != 3:
        _set_tracking_option(case, f"quality_lost_frames = {lost_after}")
    truth = _rows(read_tracks(case.parent / "truth" / "tracks.csv"))
    path = case.parent / "video" / "cam_0" / "frame_000004.png"
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    u, v = (int(round(x)) for x in truth[(4, "cam_0", "C07")])
    img[v - 8:v + 9, u + 4:u + 9] = np.median(img)          # C07's radius: 5.7 px
    cv2.imwrite(str(path), img)
    out = tmp_path / "o"
    assert main(["track", str(case), "--out", str(out)]) == 0, capsys.readouterr().err
    got = _rows(read_tracks(out / "tracks.csv"))
    assert (4, "cam_0", "C07") not in got
    err = [float(np.linalg.norm(got[(f, "cam_0", "C07")] - truth[(f, "cam_0", "C07")])) for f in range(5, 10)]
    assert max(err) < MAX_ERROR_PX, err
    report = json.loads((out / "tracking_report.json").read_text())["cameras"]["cam_0"]["C07"]
    assert [(r["from_frame"], r["to_frame"]) for r in report] == [(4, 4)], report
    assert report[0]["reason"].startswith("quality"), report
    assert report[0]["reason"].endswith("(a dip, not lost: lost after 3)" if lost_after == 3 else "(lost after 1)"), \
        report


def test_each_owner_is_acquired_by_one_worker_group():
    """Split over worker groups, an owner's targets are acquired only by the first group that
    tracks one of its seeded targets (no target acquired twice); a group without any gets no
    geometry."""
    from types import SimpleNamespace

    from mdh_core.track.workers import group_geometry

    geo = acquire.CameraGeometry(np.eye(3), np.zeros(5), {"car": ((), np.zeros((0, 3))),
                                                          "head": ((), np.zeros((0, 3)))})
    st = [SimpleNamespace(owner=o) for o in ("car", "head", "car", None)]
    out = group_geometry(geo, [[st[0]], [st[1], st[2]], [st[3]]])
    assert set(out[0].owners) == {"car"} and set(out[1].owners) == {"head"} and out[2] is None
    assert group_geometry(None, [[st[0]]]) == [None]


def test_untracked_target_of_unknown_radius_is_kept_clear_of_measured_cards():
    """The clearance rule (``acquire.is_covered``): with the target's radius known, a measured
    centre within ACQUIRE_CLEARANCE_RADII of it covers the prediction; with the radius unknown
    (an ``mdh seed`` case writes radii only for the targets it found), the measured target's own
    radius counts (far_side cam_side C02, 8 px from C12's centre under its card, radius 5 px)."""
    c12 = [(53.27, 285.14, 5.02)]
    c02 = (53.27 + 8.0 * math.cos(0.3), 285.14 - 8.0 * math.sin(0.3))
    assert acquire.is_covered(c02, None, c12)                      # 8 px < 2 x 5.02
    assert acquire.is_covered(c02, 4.26, c12)                      # 8 px < 2 x 4.26
    assert not acquire.is_covered(c02, 3.9, c12)                   # 8 px > 2 x 3.9
    assert not acquire.is_covered(c02, None, [(53.27, 285.14, 3.9)])
    assert not acquire.is_covered(c02, None, [])
    far = [(53.27 + 40.0, 285.14, 10.0), (0.0, 0.0, 50.0)]
    assert not acquire.is_covered(c02, None, far) and acquire.is_covered(c02, None, far + c12)
