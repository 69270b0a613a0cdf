"""Issue 15: the evidence a target needs to be (re-)acquired (constructed image sequences, exact truth).

A head of 6 quadrant targets moves in front of a pinhole camera; every frame is rendered from
the exact projections (``render_coverage``), so the truth of every target is known, also of a
hidden one (no pattern drawn). Two rules are checked:

1. a target lost for longer than ``coast_frames`` whose owner has too few targets measured to
   check it (one neighbour: a shift blind to the head's rotation) is not taken back at a wrong
   place (the Blender far_side bug: cam_rear H02, hidden, taken back 50 px off at quality 0.61);
2. a target never tracked is acquired from the head's pose at a quality below
   ``ACQUIRE_MIN_QUALITY`` when it lies within ``ACQUIRE_CONSISTENT_OFFSET_PX`` of the pose's
   prediction, and not when it lies off it.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from mdh_core.track import acquire, loop
from mdh_core.track.detectors import TargetModel, detect
from mdh_core.track.loop import track_seeded
from mdh_core.track.options import resolve_options
from mdh_core.track.seeding import seed_targets
from mdh_core.track.targets import render_coverage

from frames_in_memory import InMemoryFrames

W_PX, H_PX = 400, 300
K = np.array([[800.0, 0.0, 200.0], [0.0, 800.0, 150.0], [0.0, 0.0, 1.0]])
DIST = np.zeros(5)
RADIUS_PX = 6.0
BACKGROUND_DN, BLACK_DN = 200.0, 50.0
#: Head targets in the head frame, mm (a slightly curved patch; 800 px focal length at 1 m:
#: 0.8 px per mm).
HEAD_MM = np.array([[-60.0, -40.0, 5.0], [0.0, -45.0, 0.0], [60.0, -40.0, 6.0],
                    [-55.0, 35.0, 3.0], [5.0, 40.0, -4.0], [58.0, 38.0, 8.0]])
IDS = tuple(f"H{i + 1}" for i in range(len(HEAD_MM)))
N_FRAMES = 24
OPTIONS = {"target_kind": "quadrant", "polarity": "dark", "target_radius_px": RADIUS_PX, "coast_frames": 4,
           "workers": 1}
#: A row of a target must lie this close to its exact projection, px (a noisy H6 below: up to
#: 0.24 px).
MAX_ERROR_PX = 0.3


def _pose(frame):
    """rvec, tvec of the head in the camera in ``frame``: 0.4 deg/frame about y, 0.6 mm/frame in x."""
    rvec = np.array([0.15, math.radians(0.4 * frame), 0.05])
    tvec = np.array([-20.0 + 0.6 * frame, 5.0, 1000.0])
    return rvec, tvec


def _truth(frame):
    """Exact projections of every head target in ``frame``: id -> (u, v) px."""
    uv, _ = cv2.projectPoints(HEAD_MM, *_pose(frame), K, DIST)
    return dict(zip(IDS, uv.reshape(-1, 2)))


def _render(draw, noise_dn, seed=0):
    """Frames with the patterns ``draw(frame) -> [(centre_uv_px, noisy)]``; ``noisy`` ones get
    pixel noise of ``noise_dn`` over their card (a lower quality, no bias)."""
    rng = np.random.default_rng(seed)
    frames = []
    for f in range(N_FRAMES):
        img = np.full((H_PX, W_PX), BACKGROUND_DN)
        for uv, is_noisy in draw(f):
            img -= (BACKGROUND_DN - BLACK_DN) * render_coverage("quadrant", (W_PX, H_PX), uv, RADIUS_PX,
                                                                 supersample=4)
            if is_noisy:
                iu, iv, h = int(np.rint(uv[0])), int(np.rint(uv[1])), int(2 * RADIUS_PX)
                img[iv - h:iv + h + 1, iu - h:iu + h + 1] += rng.normal(0.0, noise_dn, (2 * h + 1, 2 * h + 1))
        img += rng.normal(0.0, 1.0, img.shape)
        frames.append(np.clip(img, 0, 255).astype(np.uint8))
    return InMemoryFrames(frames)


#: Pixel noise over a "noisy" card, DN: the look-alike's quality falls to ~0.85, H6's to ~0.9
#: (checked in the tests).
DECOY_NOISE_DN = 55.0
H6_NOISE_DN = 40.0


def _geometry():
    return acquire.CameraGeometry(K, DIST, {"head": (IDS, HEAD_MM)})


def _track(reader, seeded_ids, geometry):
    opts = resolve_options(OPTIONS)
    truth0 = _truth(0)
    seeds = {t: (0, tuple(truth0[t] + 0.7)) for t in seeded_ids}
    seeded = seed_targets(reader, seeds, "correlation_advanced", opts, owners={t: "head" for t in IDS})
    assert {s.target for s in seeded} == set(seeded_ids)
    tracks = track_seeded(reader, seeded, "correlation_advanced", opts, "cam", geometry=geometry)
    return {(int(f), t): uv for f, t, uv in zip(tracks.frame, tracks.target, tracks.uv_px)}


#: Rule 1: H1 hides from this frame on; its look-alike appears this many px beside its exact
#: position (inside ``lost_search_radius_px`` = 6 px of its neighbour-shift prediction) once it
#: has been lost for longer than ``coast_frames``.
HIDE_FROM = 3
DECOY_FROM = HIDE_FROM + OPTIONS["coast_frames"] + 3
DECOY_OFFSET_PX = np.array([4.0, 1.0])


def _decoy_scene(noisy_decoy):
    """H1 and H2 visible (the others never drawn); H1 hidden from HIDE_FROM, a look-alike beside
    it from DECOY_FROM."""
    def draw(f):
        tr = _truth(f)
        out = [(tr["H2"], False)]
        if f < HIDE_FROM:
            out.append((tr["H1"], False))
        elif f >= DECOY_FROM:
            out.append((tr["H1"] + DECOY_OFFSET_PX, noisy_decoy))
        return out
    return _render(draw, DECOY_NOISE_DN, seed=1)


def _wrong_rows(rows):
    tr = {f: _truth(f) for f in range(N_FRAMES)}
    return sorted(f for (f, t), uv in rows.items() if t == "H1" and f >= HIDE_FROM
                  and np.hypot(*(uv - tr[f]["H1"])) > MAX_ERROR_PX)


@pytest.mark.parametrize("with_geometry", [True, False])
def test_hidden_target_not_taken_back_at_a_wrong_place(with_geometry, monkeypatch):
    """H1 (hidden, one neighbour H2) gets no row at its look-alike: with the head's target model
    (too few targets for a pose) it waits for the pose; without, the look-alike's quality
    (0.6-0.95: noisy) is below a first acquisition's. Control: with the old rule (any quality
    above ``min_quality``) it is taken back there, so the test can fail."""
    reader = _decoy_scene(noisy_decoy=not with_geometry)
    geometry = _geometry() if with_geometry else None
    q = detect(reader.read_gray(DECOY_FROM), tuple(_truth(DECOY_FROM)["H1"] + DECOY_OFFSET_PX),
               TargetModel("quadrant", RADIUS_PX), "correlation_advanced", 2.0).quality
    assert resolve_options(OPTIONS).for_target("H1").min_quality < q < (1.0 if with_geometry else acquire.ACQUIRE_MIN_QUALITY), q
    rows = _track(reader, ("H1", "H2"), geometry)
    assert all((f, "H2") in rows for f in range(N_FRAMES))
    assert all((f, "H1") in rows for f in range(HIDE_FROM))
    assert _wrong_rows(rows) == []

    monkeypatch.setattr(loop, "reacquisition_checked", lambda *a, **k: True)
    wrong = _wrong_rows(_track(reader, ("H1", "H2"), geometry))
    assert wrong and wrong[0] >= DECOY_FROM, wrong


def _acquire_scene(offset_px):
    """Every target drawn; H6 noisy (lower quality) and drawn ``offset_px`` beside its projection."""
    def draw(f):
        tr = _truth(f)
        return [(tr[t] + (offset_px if t == "H6" else 0.0), t == "H6") for t in IDS]
    return _render(draw, H6_NOISE_DN, seed=2)


def test_unseeded_target_acquired_at_a_lower_quality_where_the_pose_predicts_it(monkeypatch):
    """H6, never seeded, quality ~0.91: acquired from the pose of H1-H5 in its first frames
    and tracked to within MAX_ERROR_PX; not acquired with the 0.95 bar alone (control)."""
    reader = _acquire_scene(np.zeros(2))
    q = detect(reader.read_gray(0), tuple(_truth(0)["H6"]), TargetModel("quadrant", RADIUS_PX),
               "correlation_advanced", 2.0).quality
    assert acquire.ACQUIRE_CONSISTENT_MIN_QUALITY < q < acquire.ACQUIRE_MIN_QUALITY, q
    rows = _track(reader, IDS[:5], _geometry())
    mine = sorted(f for f, t in rows if t == "H6")
    assert mine and mine[0] <= acquire.ACQUIRE_EVERY_FRAME_TRIES, mine
    err = [float(np.hypot(*(rows[(f, "H6")] - _truth(f)["H6"]))) for f in mine]
    assert max(err) < MAX_ERROR_PX, err

    monkeypatch.setattr(acquire, "ACQUIRE_CONSISTENT_MIN_QUALITY", 1.01)
    rows = _track(reader, IDS[:5], _geometry())
    assert not any(t == "H6" for _, t in rows)


def test_unseeded_target_off_its_prediction_is_not_acquired():
    """The same H6 drawn 1.5 px beside its projection (a look-alike, or a target partly
    covered): no row (beyond ACQUIRE_CONSISTENT_OFFSET_PX, below ACQUIRE_MIN_QUALITY)."""
    reader = _acquire_scene(np.array([1.5, 0.0]))
    rows = _track(reader, IDS[:5], _geometry())
    assert all((f, t) in rows for f in range(N_FRAMES) for t in IDS[:5])
    assert not any(t == "H6" for _, t in rows)
