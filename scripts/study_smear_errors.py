"""Tracking error against the truth, binned by how far each target moved during the exposure.

For a rendered case (``mdh synth``: ``case.toml`` with ``[tracking] shutter_fraction`` and per-target
``target_radius_px``, ``truth/tracks.csv``) and a ``tracks.csv`` of a run on it, every truth row
whose target has truth rows in the frames before and after gets its smear, the truth's speed (px
per frame, central difference) times the shutter fraction, in the target's radii; the run's error
at that row (px) is binned by it, per owner (car ``C*``, head ``H*``). A truth row the run did not
track counts in the bin's ``truth`` but not its ``tracked``.

Usage::

    .venv/bin/python scripts/study_smear_errors.py CASE_DIR [TRACKS_CSV]

``TRACKS_CSV`` defaults to ``CASE_DIR/run/tracks.csv``. Used for docs/validation.md ("With the
model fit of smeared targets").
"""

from __future__ import annotations

import argparse
import csv
import sys
import tomllib
from pathlib import Path

import numpy as np

#: Bin edges, target radii of smear.
BINS = (0.0, 0.25, 0.5, 1.0, 1.5, np.inf)


def _rows(path):
    with open(path, newline="") as fh:
        return {(int(r["frame"]), r["camera"], r["target"]): np.array([float(r["u"]), float(r["v"])])
                for r in csv.DictReader(fh)}


def smear_errors(case_dir: Path, tracks_csv: Path) -> dict:
    """``{(owner letter, bin index): (n_truth, errors_px)}`` (see the module docstring)."""
    with open(case_dir / "case.toml", "rb") as fh:
        tracking = tomllib.load(fh).get("tracking", {})
    shutter = float(tracking.get("shutter_fraction", 0.0))
    default_r = float(tracking.get("target_radius_px", 5.0) or 5.0)
    radius = {k: float(v.get("target_radius_px", default_r)) for k, v in tracking.get("targets", {}).items()}
    truth, run = _rows(case_dir / "truth" / "tracks.csv"), _rows(tracks_csv)
    out = {}
    for (f, cam, tid), uv in truth.items():
        before, after = truth.get((f - 1, cam, tid)), truth.get((f + 1, cam, tid))
        if before is None or after is None:
            continue
        smear = np.linalg.norm(after - before) / 2.0 * shutter / radius.get(tid, default_r)
        k = int(np.searchsorted(BINS, smear, side="right") - 1)
        n, errs = out.get((tid[0], k), (0, []))
        if (f, cam, tid) in run:
            errs.append(float(np.linalg.norm(run[f, cam, tid] - uv)))
        out[tid[0], k] = (n + 1, errs)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("case_dir", type=Path)
    ap.add_argument("tracks_csv", type=Path, nargs="?")
    args = ap.parse_args(argv)
    tracks = args.tracks_csv or args.case_dir / "run" / "tracks.csv"
    for path in (args.case_dir / "case.toml", args.case_dir / "truth" / "tracks.csv", tracks):
        if not path.is_file():
            print(f"error: {path}: no such file", file=sys.stderr)
            return 2
    print("| owner | smear, radii | truth rows | tracked | RMS px | max px |")
    print("| --- | --- | --- | --- | --- | --- |")
    for (owner, k), (n, errs) in sorted(smear_errors(args.case_dir, tracks).items()):
        e = np.array(errs) if errs else np.array([np.nan])
        print(f"| {owner} | {BINS[k]:g}-{BINS[k + 1]:g} | {n} | {len(errs)} | {np.sqrt(np.nanmean(e ** 2)):.4f} | "
              f"{np.nanmax(e):.4f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
