"""``[tracking] corrections``: reading, one-line errors, and their effect on the solved poses
against the synthetic truth (one-camera fast case, 6DoF)."""

import json

import numpy as np
import pytest

from mdh_core.cli import main
from mdh_core.errors import MdhInputError
from mdh_core.io.case import load_case
from mdh_core.io.corrections import SET_QUALITY, apply_corrections, read_corrections
from mdh_core.io.tables import Tracks, read_poses, read_tracks, write_tracks
from synthetic.fastcase import SynthSpec, make_case

N_FRAMES = 40
CORRUPT_FRAME = 20
#: Every head row of the corrupted frame is moved by this, px (consistently, so the solver's
#: outlier test cannot see it: the whole head pose moves).
CORRUPT_SHIFT_PX = (15.0, 0.0)
#: Head position error of this case without any corruption, mm: median 1.5, max 4.2 over its
#: 40 frames (one camera 1.8 m away, 0.08 px noise; the error is mostly along the view).
NORMAL_MAX_MM = 5.0
#: The corrupted frame's head is off by ~19 mm; required: more than this, mm.
CORRUPT_MIN_MM = 10.0


@pytest.fixture(scope="module")
def corrupted(tmp_path_factory):
    """A one-camera case whose head rows in CORRUPT_FRAME are shifted, and corrections that drop
    one of them and set the others to their true (exact) projections."""
    d = tmp_path_factory.mktemp("corr")
    case_path = make_case(SynthSpec(n_frames=N_FRAMES, n_cameras=1, seed=3), d, truth_distances=False)
    tracks = read_tracks(d / "tracks.csv")
    truth = read_tracks(d / "truth" / "tracks.csv")
    head = sorted(load_case(case_path).bodies["head"].targets.ids)
    m = (tracks.frame == CORRUPT_FRAME) & np.isin(tracks.target, head)
    assert m.sum() >= 6
    uv = tracks.uv_px.copy()
    uv[m] += CORRUPT_SHIFT_PX
    write_tracks(d / "tracks_corrupted.csv", Tracks(tracks.frame, tracks.camera, tracks.target, uv, tracks.quality))
    truth_uv = {(int(f), c, t): p for f, c, t, p in zip(truth.frame, truth.camera, truth.target, truth.uv_px)}
    targets = sorted(tracks.target[m])
    lines = ["frame,camera,target,action,u,v", f"{CORRUPT_FRAME},cam_0,{targets[0]},drop,,"]
    for t in targets[1:]:
        u, v = truth_uv[(CORRUPT_FRAME, "cam_0", t)]
        lines.append(f"{CORRUPT_FRAME},cam_0,{t},set,{float(u)!r},{float(v)!r}")
    (d / "corrections.csv").write_text("\n".join(lines) + "\n")
    text = case_path.read_text()
    assert text.count("[tracking]\n") == 1
    corrected = d / "case_corrected.toml"
    corrected.write_text(text.replace("[tracking]\n", '[tracking]\ncorrections = "corrections.csv"\n'))
    return case_path, corrected, len(targets)


def _head_error_mm(case_dir, poses_csv):
    """Head position error against the truth, mm, per solved frame: dict frame -> mm."""
    truth = read_poses(case_dir / "truth" / "poses.csv")["head"]
    got = read_poses(poses_csv)["head"]
    idx = {int(f): i for i, f in enumerate(truth.frame)}
    return {int(f): float(np.linalg.norm(T[:3, 3] - truth.T_car_from_body[idx[int(f)], :3, 3]))
            for f, T in zip(got.frame, got.T_car_from_body)}


def test_solve_with_corrections_fixes_the_corrupted_frame(corrupted, tmp_path, capsys):
    plain, corrected, n_rows = corrupted
    tracks = plain.parent / "tracks_corrupted.csv"
    assert main(["solve", str(plain), "--tracks", str(tracks), "--out", str(tmp_path / "a")]) == 0
    assert main(["solve", str(corrected), "--tracks", str(tracks), "--out", str(tmp_path / "b")]) == 0
    out = capsys.readouterr().out
    assert f"1 drop (cam_0 1), {n_rows - 1} set (cam_0 {n_rows - 1})" in out
    without = _head_error_mm(plain.parent, tmp_path / "a" / "poses.csv")
    with_ = _head_error_mm(plain.parent, tmp_path / "b" / "poses.csv")
    assert without[CORRUPT_FRAME] > CORRUPT_MIN_MM, without[CORRUPT_FRAME]
    assert with_[CORRUPT_FRAME] < NORMAL_MAX_MM, with_[CORRUPT_FRAME]
    others = [f for f in with_ if f != CORRUPT_FRAME]
    assert len(others) == N_FRAMES - 1 and max(with_[f] for f in others) < NORMAL_MAX_MM
    # the tracks file itself is not changed by solving
    assert len(read_tracks(tracks)) == len(read_tracks(plain.parent / "tracks.csv"))


def test_run_from_tracks_reports_corrections_in_summary(corrupted, tmp_path):
    """``mdh batch run --from-tracks`` (run_case with tracks): tracks.csv stays as given, the
    summary lists the corrections."""
    from mdh_core.pipeline.run import run_case

    _, corrected, n_rows = corrupted
    given = corrected.parent / "tracks_corrupted.csv"
    summary = run_case(corrected, tmp_path, tracks_path=given, pictures=False)
    on_disk = json.loads((tmp_path / "summary.json").read_text())
    for s in (summary, on_disk):
        c = s["corrections"]
        assert c["applied"] == {"drop": {"cam_0": 1}, "set": {"cam_0": n_rows - 1}}
        assert c["added"] == {} and c["unmatched"] == [] and c["rows"] == n_rows
    np.testing.assert_array_equal(read_tracks(tmp_path / "tracks.csv").uv_px, read_tracks(given).uv_px)
    assert _head_error_mm(corrected.parent, tmp_path / "poses.csv")[CORRUPT_FRAME] < NORMAL_MAX_MM


def _tracks(rows, quality=True):
    f, c, t, u, v = zip(*rows)
    q = np.linspace(0.8, 0.9, len(rows)) if quality else np.full(len(rows), np.nan)
    return Tracks(np.array(f, dtype=np.int64), np.array(c, dtype=object), np.array(t, dtype=object),
                  np.column_stack([u, v]).astype(float), q)


def test_apply_drop_set_add_and_unmatched(tmp_path):
    tr = _tracks([(0, "c", "A", 1.0, 2.0), (0, "c", "B", 3.0, 4.0), (1, "c", "A", 5.0, 6.0)])
    p = tmp_path / "c.csv"
    p.write_text("action,frame,camera,target,u,v\nDROP,0,c,A,,\nset,1,c,A,50.5,60.5\nset,2,c,B,7,8\ndrop,5,c,B,,\n")
    corr = read_corrections(p, cameras={"c"}, targets={"A", "B"}, n_frames={"c": 10})
    out, rep = apply_corrections(tr, corr)
    rows = {(int(f), t): (tuple(uv), q) for f, t, uv, q in zip(out.frame, out.target, out.uv_px, out.quality)}
    assert set(rows) == {(0, "B"), (1, "A"), (2, "B")}
    assert rows[(0, "B")] == ((3.0, 4.0), tr.quality[1])          # untouched
    assert rows[(1, "A")] == ((50.5, 60.5), SET_QUALITY)          # replaced, asserted by the user
    assert rows[(2, "B")] == ((7.0, 8.0), SET_QUALITY)            # added
    assert rep["applied"] == {"drop": {"c": 1}, "set": {"c": 2}} and rep["added"] == {"c": 1}
    assert rep["unmatched"] == [{"row": 5, "frame": 5, "camera": "c", "target": "B", "action": "drop"}]
    # tracks without qualities stay without
    out, _ = apply_corrections(_tracks([(1, "c", "A", 5.0, 6.0)], quality=False), corr)
    assert np.isnan(out.quality).all()
    # a file of drops only may leave out u, v
    p.write_text("frame,camera,target,action\n0,c,A,drop\n")
    assert len(read_corrections(p)) == 1


@pytest.mark.parametrize("body, expect", [
    ("0,c,A,move,1,2\n", "row 2: unknown action 'move'; use drop or set"),
    ("0,c,A,set,,2\n", "row 2: action set needs u (px), the row has none"),
    ("0,c,A,set,1,nan\n", "row 2: action set needs a finite v, got nan"),
    ("0,c,A,set,1,x\n", "row 2: column v is not a number ('x')"),
    ("0,d,A,drop,,\n", "row 2: unknown camera 'd' (the case has c)"),
    ("0,c,Z,drop,,\n", "row 2: unknown target 'Z'"),
    ("10,c,A,drop,,\n", "row 2: frame 10 is past the last frame of camera 'c' (frames 0..9)"),
    ("0,c,A,drop,,\n0,c,A,set,1,2\n", "row 3: a second correction of target 'A' in frame 0 of camera 'c' (also row 2)"),
    ("-1,c,A,drop,,\n", "row 2: column frame must be >= 0"),
])
def test_read_errors_are_one_line(tmp_path, body, expect):
    p = tmp_path / "c.csv"
    p.write_text("frame,camera,target,action,u,v\n" + body)
    with pytest.raises(MdhInputError) as exc:
        read_corrections(p, cameras={"c"}, targets={"A"}, n_frames={"c": 10})
    msg = str(exc.value)
    assert msg.startswith(f"{p}: ") and expect in msg and "\n" not in msg, msg


def test_missing_corrections_file_is_an_error(corrupted, tmp_path, capsys):
    plain, _, _ = corrupted
    bad = plain.parent / "case_missing.toml"
    bad.write_text(plain.read_text().replace("[tracking]\n", '[tracking]\ncorrections = "nope.csv"\n'))
    assert main(["solve", str(bad), "--tracks", str(plain.parent / "tracks.csv"), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("mdh: error: ") and "[tracking] corrections: file not found" in err and "\n" not in err
