"""Headless Blender overlay without the mdh CLI (same as ``mdh blender``); the code is
:mod:`synthetic.overlay`.

Usage::

    python scripts/mdh_blender_overlay.py CASE.toml --results DIR --out overlay.mp4 \
        [--camera cam_0] [--frames 0 199] [--engine CYCLES] [--samples 8] [--opacity 0.8]
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from synthetic.overlay import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
