"""Where the real lab files (``../shared/data``: stereo chessboards, Photron MRAW, Phantom CINE) are.

One resolver for every test: ``$MDH_SHARED_DATA``, else ``shared/data`` beside the checkout, else
``/work/shared/data`` (the project machine's copy, so that a clone in a temporary folder still tests
the real files). Tests that need a file skip when it is absent.
"""

from __future__ import annotations

import os
from pathlib import Path

_CANDIDATES = [Path(os.environ["MDH_SHARED_DATA"])] if os.environ.get("MDH_SHARED_DATA") else []
_CANDIDATES += [Path(__file__).resolve().parents[2] / "shared" / "data", Path("/work/shared/data")]

#: The first candidate folder that exists (the first one when none does: tests then skip).
SHARED_DATA = next((p for p in _CANDIDATES if p.is_dir()), _CANDIDATES[0])
RAW_DIR = SHARED_DATA / "highspeed_raw"
CHESS_DIR = SHARED_DATA / "chessboard_stereo"
