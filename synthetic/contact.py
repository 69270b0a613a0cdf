"""Contact sheets of rendered cases: a few frames of every camera on one small PNG (no bpy)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from mdh_core.io.case import load_case
from mdh_core.io.tables import atomic_output_path
from mdh_core.io.video import open_video

__all__ = ["contact_sheet"]


def _to8(img):
    img = np.asarray(img)
    if img.dtype == np.uint8:
        return img
    top = max(1.0, float(np.percentile(img, 99.9)))
    return np.clip(img.astype(np.float64) * 255.0 / top, 0, 255).astype(np.uint8)


def contact_sheet(case_path, out_png, n_frames=4, tile_width=200, title=None):
    """Tile ``n_frames`` evenly spaced frames (columns) of every camera (rows) into one PNG.

    Parameters
    ----------
    case_path : path-like
        A case with videos.
    out_png : path-like
    n_frames : int
    tile_width : int
        Width of each tile, px (height keeps the aspect ratio).
    title : str, optional
        Written on the first tile.

    Returns
    -------
    Path
    """
    case = load_case(case_path, need_videos=True)
    rows = []
    for cid, c in case.cameras.items():
        rd = open_video(c.video, allow_gaps=True)     # previews may render a few frames only
        idx = np.unique(np.linspace(0, len(rd) - 1, n_frames).round().astype(int))
        tiles = []
        for k in idx:
            img = _to8(rd.read_gray(int(k)))
            h = int(round(img.shape[0] * tile_width / img.shape[1]))
            t = cv2.resize(img, (tile_width, h), interpolation=cv2.INTER_AREA)
            t = cv2.cvtColor(t, cv2.COLOR_GRAY2BGR)
            num = rd.numbers[k] if hasattr(rd, "numbers") else k      # the file's frame number
            cv2.putText(t, f"{cid} f{num}", (4, h - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (80, 220, 255), 1, cv2.LINE_AA)
            tiles.append(np.pad(t, ((1, 1), (1, 1), (0, 0)), constant_values=90))
        while len(tiles) < n_frames:
            tiles.append(np.full_like(tiles[0], 40))
        rows.append(np.hstack(tiles))
    width = max(r.shape[1] for r in rows)
    sheet = np.vstack([np.pad(r, ((0, 0), (0, width - r.shape[1]), (0, 0))) for r in rows])
    if title:
        cv2.putText(sheet, title, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (80, 255, 120), 1, cv2.LINE_AA)
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_output_path(out) as tmp:
        cv2.imwrite(str(tmp), sheet, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    return out
