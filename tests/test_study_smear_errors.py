"""Tests of scripts/study_smear_errors.py: the smear of a truth row and the binned errors.

Reference: a target moving at a constant, known speed (its smear is speed x shutter / radius,
arithmetic) and a run offset by a known amount.
"""

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))

from study_smear_errors import BINS, main, smear_errors  # noqa: E402


def _write(path, rows):
    path.write_text("frame,camera,target,u,v\n" + "".join(f"{f},cam,{t},{u},{v}\n" for f, t, u, v in rows))


def test_smear_bins_and_errors(tmp_path, capsys):
    """H1 moves 4 px/frame (radius 5, shutter 0.5: 0.4 radii), C1 stands still; the run is 0.1 px
    off on H1, exact on C1, and misses C1 in frame 2. The first and last frames have no smear."""
    (tmp_path / "truth").mkdir()
    (tmp_path / "case.toml").write_text('[tracking]\nshutter_fraction = 0.5\ntarget_radius_px = 5.0\n'
                                        '[tracking.targets.C1]\ntarget_radius_px = 8.0\n')
    truth = [(f, "H1", 10.0 + 4.0 * f, 20.0) for f in range(5)] + [(f, "C1", 50.0, 60.0) for f in range(5)]
    _write(tmp_path / "truth" / "tracks.csv", truth)
    run = [(f, t, u + (0.1 if t == "H1" else 0.0), v) for f, t, u, v in truth if (f, t) != (2, "C1")]
    _write(tmp_path / "tracks.csv", run)
    got = smear_errors(tmp_path, tmp_path / "tracks.csv")
    k_h = int(np.searchsorted(BINS, 0.4, side="right") - 1)
    assert set(got) == {("H", k_h), ("C", 0)}
    n, errs = got["H", k_h]
    assert n == 3 and np.allclose(errs, 0.1)
    n, errs = got["C", 0]
    assert n == 3 and len(errs) == 2 and np.allclose(errs, 0.0)
    assert main([str(tmp_path), str(tmp_path / "tracks.csv")]) == 0
    assert "| H | 0.25-0.5 | 3 | 3 | 0.1000 |" in capsys.readouterr().out


def test_missing_file_is_one_line_exit_2(tmp_path, capsys):
    assert main([str(tmp_path)]) == 2
    assert "case.toml: no such file" in capsys.readouterr().err
