"""Acquisition of a never-tracked target skips hidden predictions (issue 21).

A target with no track in a camera is seeded at its pose prediction (a ~30 ms shape search);
where the image around the prediction has no contrast
(:func:`mdh_core.track.acquire.has_target_contrast`) the attempt is skipped, on the same retry
frames, so that the rows are those without the test.
"""

from __future__ import annotations

import numpy as np
import pytest

from mdh_core.cli import main
from mdh_core.io.tables import read_tracks, write_tracks
from mdh_core.track import acquire, loop
from mdh_core.track.wide import CONTRAST_WINDOW_RADII
from synthetic.fastcase import SynthSpec, make_case
from tests.test_acquire import _cover, _rows

#: The hidden target: a car target of cam_0, unseeded there, covered in the first frames.
CAMERA, TARGET = "cam_0", "C05"
#: It is covered (uniform grey) in frames 0 .. HIDDEN_FRAMES - 1 ...
HIDDEN_FRAMES = 6
#: ... so that the first acquisition attempt after it is uncovered is the scheduled retry:
#: ACQUIRE_EVERY_FRAME_TRIES tries in frames 0-2, then every ACQUIRE_RETRY_FRAMES frames.
FIRST_RETRY = acquire.ACQUIRE_EVERY_FRAME_TRIES - 1 + acquire.ACQUIRE_RETRY_FRAMES
N_FRAMES = FIRST_RETRY + 2


def _pattern(radius_px=6.0, contrast_dn=800.0, size=41):
    """A quadrant target on a 1000 DN background, centre at the middle pixel, with 2 DN noise."""
    yy, xx = np.mgrid[0:size, 0:size].astype(float) - size // 2
    ang = np.arctan2(yy, xx)
    disc = np.hypot(xx, yy) <= radius_px
    dark = disc & ((np.floor(ang / (np.pi / 2)) % 2) == 0)
    img = np.full((size, size), 1000.0) + contrast_dn * (disc & ~dark) - contrast_dn * dark
    return img + np.random.default_rng(0).normal(0.0, 2.0, img.shape)


def test_contrast_test_against_the_window_std():
    """The test compares numpy's std of the CONTRAST_WINDOW_RADII window with the fraction of
    the least reference: a target passes, plain noise and a 1/5-contrast ghost do not; a
    target of 1/3 the contrast passes when one reference is as faint as the target was."""
    img = _pattern()
    c = (20.0, 20.0)
    half = int(np.ceil(CONTRAST_WINDOW_RADII * 6.0))
    spread = float(np.std(img[20 - half:21 + half, 20 - half:21 + half]))
    refs = [spread, 0.9 * spread, 1.2 * spread]
    assert acquire.has_target_contrast(img, c, 6.0, refs)
    noise = 1000.0 + np.random.default_rng(1).normal(0.0, 2.0, img.shape)
    assert not acquire.has_target_contrast(noise, c, 6.0, refs)
    ghost = 1000.0 + (img - 1000.0) / 5.0          # 0.2 of the contrast < ACQUIRE_MIN_CONTRAST_RATIO
    assert not acquire.has_target_contrast(ghost, c, 6.0, refs)
    faint = 1000.0 + (img - 1000.0) / 3.0          # a target in a darker part of the scene
    assert acquire.has_target_contrast(faint, c, 6.0, [spread, 4.0 * spread, 4.0 * spread])
    assert not acquire.has_target_contrast(faint, c, 6.0, [2.0 * spread, 4.0 * spread])
    assert acquire.has_target_contrast(noise, c, None, refs)       # radius unknown: tried
    assert acquire.has_target_contrast(noise, c, 6.0, [])          # nothing to compare with
    assert acquire.has_target_contrast(noise, (1.0, 1.0), 6.0, refs)  # window off the image: tried


@pytest.fixture(scope="module")
def hidden_case(tmp_path_factory):
    spec = SynthSpec(video=True, n_frames=N_FRAMES)
    case = make_case(spec, tmp_path_factory.mktemp("hidden") / "case", truth_distances=False)
    path = case.parent / "seeds.csv"
    seeds = read_tracks(path)
    write_tracks(path, seeds.select(~((seeds.camera == CAMERA) & (seeds.target == TARGET))))
    truth = _rows(read_tracks(case.parent / "truth" / "tracks.csv"))
    assert all((f, CAMERA, TARGET) in truth for f in range(N_FRAMES)), "the target must be in view"
    hidden = range(HIDDEN_FRAMES)
    _cover(case, CAMERA, hidden, {f: truth[(f, CAMERA, TARGET)] for f in hidden}, 24)
    return case, truth


def _track(case, out, monkeypatch, capsys):
    """Track the case in one process; the frames the target's seed attempts were made in."""
    attempts = []
    seed = loop.seed_target

    def counted(img, target, frame, *args, **kwargs):
        if target == TARGET:
            attempts.append(frame)
        return seed(img, target, frame, *args, **kwargs)

    monkeypatch.setattr(loop, "seed_target", counted)
    assert main(["track", str(case), "--out", str(out)]) == 0, capsys.readouterr().err
    return attempts, _rows(read_tracks(out / "tracks.csv"))


def test_hidden_target_costs_no_seed_attempt_and_is_acquired_on_its_retry(hidden_case, tmp_path, monkeypatch,
                                                                          capsys):
    """Covered in frames 0-5 and predicted in view, the target costs no seed attempt there
    (without the test: one in each of frames 0, 1, 2, all failing); uncovered, it is acquired
    at its first scheduled retry (frame 10), within ACQUIRE_RETRY_FRAMES of reappearing, and every
    row equals the rows tracked without the test."""
    case, truth = hidden_case
    attempts, got = _track(case, tmp_path / "with", monkeypatch, capsys)
    assert attempts == [FIRST_RETRY], attempts
    mine = sorted(f for f, c, t in got if (c, t) == (CAMERA, TARGET))
    assert mine and mine[0] == FIRST_RETRY <= HIDDEN_FRAMES + acquire.ACQUIRE_RETRY_FRAMES, mine
    err = max(float(np.linalg.norm(got[(f, CAMERA, TARGET)] - truth[(f, CAMERA, TARGET)])) for f in mine)
    assert err < 0.1, err

    monkeypatch.setattr(acquire, "ACQUIRE_MIN_CONTRAST_RATIO", 0.0)      # control: every attempt made
    attempts0, got0 = _track(case, tmp_path / "without", monkeypatch, capsys)
    assert attempts0 == [0, 1, 2, FIRST_RETRY], attempts0
    assert got0.keys() == got.keys()
    assert all(np.array_equal(got0[k], got[k]) for k in got)
