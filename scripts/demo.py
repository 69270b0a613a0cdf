"""`make demo`: ``mdh demo --out results`` from the source tree (the logic is mdh_core.cli.demo).

Usage: ``python scripts/demo.py [--out DIR] [--frames N] [--renderer auto|numpy|blender]``
(default ``--out results`` beside this folder). From an installed package: ``mdh demo --out DIR``.
"""

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mdh_core.cli.main import main  # noqa: E402

if __name__ == "__main__":
    argv = sys.argv[1:]
    if not any(a == "--out" or a.startswith("--out=") for a in argv):
        argv += ["--out", str(ROOT / "results")]
    sys.exit(main(["demo", *argv]))
