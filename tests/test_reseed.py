"""Several seeds per target and camera: a later seed row re-seeds the target from that frame on
(docs/contract.md "Seeds and hints"), checked against the exact truth of a synthetic video case."""

import numpy as np
import pytest

from mdh_core.cli import main
from mdh_core.io.case import load_case
from mdh_core.io.tables import Tracks, read_tracks, write_tracks
from mdh_core.track.options import TargetOptions
from mdh_core.track.reseed import camera_seed_generations
from mdh_core.track.seeding import SeededTarget
from mdh_core.track.workers import split_targets

RESEED_FRAME = 10
#: Rows of the re-seeded target from RESEED_FRAME on must be this close to the truth, px.
TRUTH_PX = 0.1
#: ... and cover at least this fraction of its truth rows from RESEED_FRAME on.
MIN_COVERAGE = 0.9
#: Before RESEED_FRAME it was tracked from a seed placed on another target: its rows there (if
#: any) are at least this far from its truth, px.
WRONG_MIN_PX = 5.0


@pytest.fixture(scope="module")
def video_case(tmp_path_factory):
    from synthetic.fastcase import SynthSpec, make_case

    spec = SynthSpec(video=True, n_frames=24, n_cameras=1, image_size=(640, 512), focal_px=1000.0, seed=5)
    d = tmp_path_factory.mktemp("reseed")
    case_path = make_case(spec, d, truth_distances=False)
    truth = read_tracks(d / "truth" / "tracks.csv")
    seeds = read_tracks(d / "seeds.csv")
    head = set(load_case(case_path).bodies["head"].targets.ids)
    # a head target with truth rows in every frame, and another head target to mislead its first seed
    full = [t for t in sorted(head) if np.count_nonzero(truth.target == t) == spec.n_frames and t in set(seeds.target)]
    assert len(full) >= 2
    target, decoy = full[0], full[-1]
    return case_path, truth, seeds, target, decoy


def _rows(tracks, target):
    m = tracks.target == target
    return {int(f): uv for f, uv in zip(tracks.frame[m], tracks.uv_px[m])}


def _write_case(case_path, seeds, name):
    """The case with another seeds file (``name``) beside it."""
    write_tracks(case_path.parent / name, seeds)
    text = case_path.read_text()
    assert text.count('seeds = "seeds.csv"') == 1
    out = case_path.parent / f"case_{name[:-4]}.toml"
    out.write_text(text.replace('seeds = "seeds.csv"', f'seeds = "{name}"'))
    return out


def _seeds_with(seeds, target, decoy, truth, reseed):
    """``target``'s frame-0 seed moved onto ``decoy``; with ``reseed`` a second seed row for
    ``target`` at RESEED_FRAME, at its true position + 1 px (a click)."""
    uv = seeds.uv_px.copy()
    t0 = np.flatnonzero((seeds.target == target) & (seeds.frame == 0))[0]
    d0 = np.flatnonzero((seeds.target == decoy) & (seeds.frame == 0))[0]
    uv[t0] = uv[d0]
    rows = [seeds.frame, seeds.camera, seeds.target, uv]
    if reseed:
        true_uv = _rows(truth, target)[RESEED_FRAME]
        rows = [np.append(rows[0], RESEED_FRAME), np.append(rows[1], "cam_0"), np.append(rows[2], target),
                np.vstack([uv, true_uv + [0.7, -0.7]])]
    return Tracks(*rows, np.full(len(rows[0]), np.nan))


@pytest.mark.parametrize("reseed", [True, False])
def test_reseed_restarts_the_target_at_its_frame(video_case, tmp_path, capsys, reseed):
    case_path, truth, seeds, target, decoy = video_case
    case = _write_case(case_path, _seeds_with(seeds, target, decoy, truth, reseed), f"seeds_{reseed}.csv")
    assert main(["track", str(case), "--out", str(tmp_path)]) == 0, capsys.readouterr().err
    got = _rows(read_tracks(tmp_path / "tracks.csv"), target)
    want = _rows(truth, target)
    after = [f for f in want if f >= RESEED_FRAME]
    ok_after = [f for f in after if f in got and np.linalg.norm(got[f] - want[f]) < TRUTH_PX]
    before = [f for f in got if f < RESEED_FRAME]
    assert before                                                  # tracked (on the decoy) before it
    # before the re-seed frame: tracked from the misplaced seed (off its truth), as without re-seed
    assert all(np.linalg.norm(got[f] - want[f]) > WRONG_MIN_PX for f in before), (before, got)
    if reseed:
        assert 0 in got                                            # the first seed was used
        assert len(ok_after) >= MIN_COVERAGE * len(after), (len(ok_after), len(after))
        assert all(np.linalg.norm(got[f] - want[f]) < TRUTH_PX for f in got if f >= RESEED_FRAME)
    else:                                                          # control: the test above can fail
        assert len(ok_after) < MIN_COVERAGE * len(after), (len(ok_after), len(after))


def test_reseed_keeps_the_earlier_rows(video_case, tmp_path, capsys):
    """With a correct first seed, a re-seed changes nothing before its frame (the same rows as
    with one seed) and the rows after it follow the truth."""
    case_path, truth, seeds, target, _ = video_case
    true_uv = _rows(truth, target)[RESEED_FRAME]
    two = Tracks(np.append(seeds.frame, RESEED_FRAME), np.append(seeds.camera, "cam_0"),
                 np.append(seeds.target, target), np.vstack([seeds.uv_px, true_uv + [0.5, 0.5]]),
                 np.full(len(seeds) + 1, np.nan))
    assert main(["track", str(case_path), "--out", str(tmp_path / "one")]) == 0
    assert main(["track", str(_write_case(case_path, two, "seeds_two.csv")), "--out", str(tmp_path / "two")]) == 0
    capsys.readouterr()
    one = _rows(read_tracks(tmp_path / "one" / "tracks.csv"), target)
    got = _rows(read_tracks(tmp_path / "two" / "tracks.csv"), target)
    assert {f for f in one if f < RESEED_FRAME} == {f for f in got if f < RESEED_FRAME}
    for f in one:
        if f < RESEED_FRAME:
            np.testing.assert_array_equal(got[f], one[f])
    want = _rows(truth, target)
    assert all(np.linalg.norm(got[f] - want[f]) < TRUTH_PX for f in got if f >= RESEED_FRAME)
    assert sorted(got) == sorted(set(got))                         # one row per frame


def test_seed_generations_and_split_keep_a_target_together():
    f = np.array([10, 0, 0, 20, 5])
    tr = Tracks(f, np.array(["c", "c", "c", "c", "d"], dtype=object), np.array(["A", "A", "B", "A", "A"], dtype=object),
                np.arange(10.0).reshape(5, 2), np.full(5, np.nan))
    gens = camera_seed_generations(tr, "c")
    assert gens == [{"A": (0, (2.0, 3.0)), "B": (0, (4.0, 5.0))}, {"A": (10, (0.0, 1.0))}, {"A": (20, (6.0, 7.0))}]
    assert camera_seed_generations(tr, "x") == []

    def st(t, f0):
        return SeededTarget(t, f0, None, None, TargetOptions(), None)

    seeded = [st("A", 0), st("B", 0), st("C", 0), st("A", 10), st("B", 12)]
    groups = split_targets(seeded, 2)
    assert [[(s.target, s.frame0) for s in g] for g in groups] == [[("A", 0), ("A", 10), ("C", 0)],
                                                                  [("B", 0), ("B", 12)]]
    assert len(split_targets([st("A", 0), st("A", 5)], 2)) == 1     # one target: one group


def test_solve_checks_correction_frames_against_the_video(video_case, tmp_path, capsys):
    """``mdh solve`` on a case with videos: a correction past the video's last frame (read from
    its header) is a one-line error naming file and row."""
    case_path = video_case[0]
    (case_path.parent / "corr_late.csv").write_text("frame,camera,target,action,u,v\n23,cam_0,C01,drop,,\n"
                                                   "24,cam_0,C01,drop,,\n")
    text = case_path.read_text().replace("[tracking]\n", '[tracking]\ncorrections = "corr_late.csv"\n')
    bad = case_path.parent / "case_late.toml"
    bad.write_text(text)
    assert main(["solve", str(bad), "--tracks", str(case_path.parent / "tracks.csv"), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (f"mdh: error: {case_path.parent / 'corr_late.csv'}: row 3: frame 24 is past the last frame of "
                   f"camera 'cam_0' (frames 0..23)"), err
