"""Fast, independently moving targets: followed from their seeds, lost only for a reason, re-acquired.

A generated sequence (exact subpixel centres from :mod:`mdh_core.track.targets`): quadrant
discs of 9-15 px radius on square white stickers on grey, each on its own path (no rigid
neighbours: every target is its own owner) at up to 20 px/frame and 5 px/frame^2, turning by
up to 35 degrees and foreshortened by up to 40 degrees, blur 0.7 px, sensor noise; seeds off by
1.5 px. One target is covered by a grey patch for some frames, one leaves the image.
"""

import json
import math

import cv2
import numpy as np
import pytest

from mdh_core.track import loop
from mdh_core.track.loop import track_seeded
from mdh_core.track.options import resolve_options
from mdh_core.track.seeding import seed_targets
from mdh_core.track.stage import tracking_report, write_tracking_report
from mdh_core.track.targets import add_sensor_noise, render_coverage, tilt_affine

from frames_in_memory import InMemoryFrames

W_PX, H_PX = 640, 480
N_FRAMES = 24
BLUR_PX = 0.7
READ_NOISE_DN = 1.0
GREY_DN, WHITE_DN, BLACK_DN = 110.0, 225.0, 20.0
#: Sticker half-width in target radii.
STICKER_HALF_RADII = 1.9
SEED_OFFSET_PX = 1.5
#: Coverage of uncrowded, fully visible target-frames required (1: all).
MIN_COVERAGE = 1.0
#: RMS centre error over those target-frames, px.
RMS_TOL_PX = 0.02
#: Largest single error, px.
MAX_TOL_PX = 0.08
#: Frames in which the occluded target is fully covered.
OCCLUDED_FRAMES = range(9, 14)
#: A target-frame is crowded when another target's centre is within this many radii (sum).
CROWD_RADII = 3.0
#: Visible: the sticker lies inside the image with this margin, px.
VISIBLE_MARGIN_PX = 4.0

# (radius px, centre px, amplitude px (u, v), angular rate rad/frame, phase, angle deg, tilt deg, tilt axis deg)
TARGETS = {
    "T1": (9.0, (110.0, 120.0), (70.0, 30.0), 0.25, 0.0, 10.0, 30.0, 20.0),     # 20 px/frame peak
    "T2": (12.0, (320.0, 120.0), (60.0, 40.0), 0.2, 1.0, 40.0, 20.0, 100.0),
    "T3": (15.0, (530.0, 150.0), (40.0, 45.0), 0.25, 2.0, 70.0, 40.0, 60.0),
    "T4": (10.0, (120.0, 350.0), (60.0, 50.0), 0.22, 3.0, 5.0, 25.0, 150.0),    # occluded
    "T5": (11.0, (330.0, 360.0), (50.0, 40.0), 0.25, 4.0, 25.0, 35.0, 0.0),
}
#: T6 leaves the image: it moves right at this speed, px/frame, from u = 480 px.
LEAVING = ("T6", 13.0, 480.0, 350.0, 15.0)


def _truth(tid, frame):
    """Exact centre (u, v) px, in-plane angle deg and tilt affine of target ``tid`` in ``frame``."""
    if tid == LEAVING[0]:
        _, _, u0, v0, speed = LEAVING
        return (u0 + speed * frame, v0 + 2.0 * math.sin(0.3 * frame)), 15.0 + 2.0 * frame, tilt_affine(20.0, 45.0)
    r, c, amp, rate, phase, ang, tilt, axis = TARGETS[tid]
    s = math.sin(rate * frame + phase) - math.sin(phase)
    s2 = math.sin(1.3 * rate * frame + phase) - math.sin(phase)
    uv = (c[0] + amp[0] * s, c[1] + amp[1] * s2)
    turn = 35.0 * math.sin(0.25 * frame)              # up to 35 deg, ~9 deg/frame at most
    return uv, ang + turn, tilt_affine(tilt * (0.6 + 0.4 * math.cos(0.2 * frame)), axis)


def _radius(tid):
    return LEAVING[1] if tid == LEAVING[0] else TARGETS[tid][0]


def _ids():
    return list(TARGETS) + [LEAVING[0]]


def _sticker(uv, half_px, affine, angle_deg):
    """Coverage (h, w) of a square sticker of half-width ``half_px`` turned with its target."""
    a = math.radians(angle_deg)
    rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], float) * half_px
    pts = (affine @ rot @ corners.T).T + uv
    img = np.zeros((H_PX, W_PX), np.uint8)
    shift = 4
    cv2.fillConvexPoly(img, np.round((pts + 0.5) * (1 << shift) - 0.5).astype(np.int32), 255, cv2.LINE_AA, shift)
    return cv2.GaussianBlur(img.astype(np.float32) / 255.0, (5, 5), BLUR_PX)


def render(frame, rng, occlude=True):
    """One 8-bit frame of the sequence, shape (H_PX, W_PX)."""
    img = np.full((H_PX, W_PX), GREY_DN, np.float32)
    for tid in _ids():
        uv, ang, aff = _truth(tid, frame)
        r = _radius(tid)
        if not (-3 * r < uv[0] < W_PX + 3 * r):
            continue
        white = _sticker(uv, STICKER_HALF_RADII * r, aff, ang)
        img += (WHITE_DN - GREY_DN) * white
        if -r < uv[0] < W_PX + r:
            cov = render_coverage("quadrant", (W_PX, H_PX), uv, r, ang, aff, supersample=8, blur_sigma_px=BLUR_PX)
            img -= (WHITE_DN - BLACK_DN) * cov
    if occlude and frame in OCCLUDED_FRAMES:
        (u, v), _, _ = _truth("T4", frame)
        half = int(2.6 * _radius("T4"))
        iu, iv = round(u), round(v)
        img[iv - half:iv + half + 1, iu - half:iu + half + 1] = GREY_DN
    return add_sensor_noise(img.astype(np.float64), READ_NOISE_DN, dtype=np.uint8, rng=rng)


@pytest.fixture(scope="module")
def tracked():
    rng = np.random.default_rng(7)
    frames = [render(i, rng) for i in range(N_FRAMES)]
    reader = InMemoryFrames(frames)
    seeds = {}
    for k, tid in enumerate(_ids()):
        (u, v), _, _ = _truth(tid, 0)
        a = 2.0 * math.pi * k / len(_ids()) + 0.3
        seeds[tid] = (0, (u + SEED_OFFSET_PX * math.cos(a), v + SEED_OFFSET_PX * math.sin(a)))
    opts = resolve_options({"target_kind": "quadrant", "workers": 1})
    seeded = seed_targets(reader, seeds, "correlation_advanced", opts, owners={t: t for t in seeds})
    assert {s.target for s in seeded} == set(seeds)
    report = []
    tracks = track_seeded(reader, seeded, "correlation_advanced", opts, "cam", report=report)
    return reader, seeded, opts, tracks, report


def _visible(tid, frame):
    (u, v), _, _ = _truth(tid, frame)
    m = STICKER_HALF_RADII * 1.5 * _radius(tid) + VISIBLE_MARGIN_PX
    return m <= u <= W_PX - 1 - m and m <= v <= H_PX - 1 - m and not (tid == "T4" and frame in OCCLUDED_FRAMES)


def _uncrowded(tid, frame):
    uv = np.array(_truth(tid, frame)[0])
    return all(np.linalg.norm(uv - _truth(o, frame)[0]) > CROWD_RADII * (_radius(tid) + _radius(o))
               for o in _ids() if o != tid)


def _evaluate(tracks):
    got = {(int(f), t): uv for f, t, uv in zip(tracks.frame, tracks.target, tracks.uv_px)}
    want = [(f, t) for t in _ids() for f in range(N_FRAMES) if _visible(t, f) and _uncrowded(t, f)]
    err = np.array([np.linalg.norm(got[k] - _truth(k[1], k[0])[0]) for k in want if k in got])
    coverage = len(err) / len(want)
    return coverage, float(np.sqrt(np.mean(err**2))) if len(err) else math.inf, float(err.max(initial=0.0)), got


def test_sequence_is_fast_and_independent():
    """The generator does what the tests below rely on: 20 px/frame, no two targets alike in motion."""
    speeds = [np.linalg.norm(np.subtract(_truth(t, f + 1)[0], _truth(t, f)[0])) for t in TARGETS for f in range(N_FRAMES - 1)]
    assert 19.0 <= max(speeds) <= 21.0
    assert all(_uncrowded(t, 0) for t in _ids())


def test_fast_targets_followed_from_their_seeds(tracked):
    """Every uncrowded, visible target-frame is tracked, to 0.02 px RMS."""
    _, _, _, tracks, _ = tracked
    coverage, rms, worst, _ = _evaluate(tracks)
    assert coverage >= MIN_COVERAGE and rms <= RMS_TOL_PX and worst <= MAX_TOL_PX, (coverage, rms, worst)


def test_without_wide_search_fast_targets_are_lost(tracked, monkeypatch):
    """Control: without the wide search the fast targets are lost (the test above can fail)."""
    reader, seeded, opts, _, _ = tracked
    monkeypatch.setattr(loop, "wide_search", lambda *a, **k: [])
    coverage, _, _, _ = _evaluate(track_seeded(reader, seeded, "correlation_advanced", opts, "cam"))
    assert coverage < 0.9, coverage


def test_occluded_target_reported_and_reacquired(tracked):
    _, _, _, tracks, report = tracked
    _, _, _, got = _evaluate(tracks)
    assert not any((f, "T4") in got for f in OCCLUDED_FRAMES)
    t4 = [r for r in report if r["target"] == "T4"]
    assert len(t4) == 1, t4
    assert t4[0]["from_frame"] == OCCLUDED_FRAMES[0] and t4[0]["to_frame"] == OCCLUDED_FRAMES[-1], t4
    assert t4[0]["reason"].startswith("occluded (contrast "), t4
    after = OCCLUDED_FRAMES[-1] + 1
    assert (after, "T4") in got and np.linalg.norm(got[after, "T4"] - _truth("T4", after)[0]) < MAX_TOL_PX


def test_leaving_target_reported(tracked, tmp_path):
    _, _, _, tracks, report = tracked
    tid = LEAVING[0]
    ranges = [r for r in report if r["target"] == tid]
    assert ranges and ranges[-1]["to_frame"] == N_FRAMES - 1 and ranges[-1]["reason"] == "left the image", ranges
    last_row = max(int(f) for f, t in zip(tracks.frame, tracks.target) if t == tid)
    assert ranges[0]["from_frame"] == last_row + 1
    # the only ranges are the occlusion and the exit; written as JSON, grouped by camera and target
    assert {r["target"] for r in report} == {"T4", tid}, report
    path = tmp_path / "tracking_report.json"
    write_tracking_report(path, report)
    data = json.loads(path.read_text())
    assert data == tracking_report(report)
    assert data["cameras"]["cam"][tid][-1] == {"from_frame": ranges[-1]["from_frame"], "to_frame": N_FRAMES - 1,
                                               "reason": "left the image"}
