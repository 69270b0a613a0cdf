"""Figure of the targets' gloss: the same crops of a matte and a glossy render of a scenario.

Usage: PYTHONPATH=. python scripts/plot_specular_targets.py MATTE_CASE GLOSS_CASE OUT_PNG LABEL
       CAM:FRAME:TARGET[,TARGET...] ...

Each CAM:FRAME:TARGETS gives one row: a 160 x 160 px crop (shown at 2x) of camera CAM at frame FRAME
centred on the mean truth position of TARGETS (truth/tracks.csv of GLOSS_CASE), the matte render
on the left, the glossy one on the right, both scaled alike (12-bit DN, white at 0.8 of full scale).
The two cases must be renders of the same scenario (same seed) that differ only in the gloss.
"""
import csv
import sys
from pathlib import Path

import cv2
import numpy as np

from mdh_core.io.case import load_case
from mdh_core.io.video import open_video

CROP_PX = 160
ZOOM = 2


def _crop(case_dir, cam, frame, uv):
    case = load_case(Path(case_dir) / "case.toml", need_videos=True)
    img = open_video(case.cameras[cam].video, allow_gaps=True).read_gray(frame).astype(float)
    h, w = img.shape
    u0 = int(np.clip(round(uv[0]) - CROP_PX // 2, 0, w - CROP_PX))
    v0 = int(np.clip(round(uv[1]) - CROP_PX // 2, 0, h - CROP_PX))
    c = img[v0:v0 + CROP_PX, u0:u0 + CROP_PX]
    c8 = np.clip(c * 255.0 / (0.8 * 4095.0), 0, 255).astype(np.uint8)
    c8 = cv2.resize(c8, None, fx=ZOOM, fy=ZOOM, interpolation=cv2.INTER_NEAREST)
    return cv2.cvtColor(c8, cv2.COLOR_GRAY2BGR)


def main(argv):
    matte, gloss, out, label = argv[:4]
    rows_spec = argv[4:]
    with open(Path(gloss) / "truth" / "tracks.csv", newline="") as fh:
        truth = list(csv.DictReader(fh))
    rows = []
    for spec in rows_spec:
        cam, frame, targets = spec.split(":")
        frame, targets = int(frame), targets.split(",")
        pts = [(float(r["u"]), float(r["v"])) for r in truth
               if r["camera"] == cam and int(r["frame"]) == frame and r["target"] in targets]
        if not pts:
            raise SystemExit(f"{spec}: no truth row for these targets in that frame")
        uv = np.mean(pts, axis=0)
        tiles = []
        for case_dir, name in ((matte, "matte"), (gloss, label)):
            t = _crop(case_dir, cam, frame, uv)
            cv2.putText(t, f"{name}: {cam} f{frame} {'+'.join(targets)}", (6, 18),
                        cv2.FONT_HERSHEY_SIMPLEX, 0.4, (80, 255, 120), 1, cv2.LINE_AA)
            tiles.append(t)
        gap = np.full((tiles[0].shape[0], 8, 3), 255, np.uint8)
        rows.append(np.hstack([tiles[0], gap, tiles[1]]))
    sep = np.full((8, rows[0].shape[1], 3), 255, np.uint8)
    sheet = rows[0]
    for r in rows[1:]:
        sheet = np.vstack([sheet, sep, r])
    cv2.imwrite(out, sheet, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    print("wrote", out, sheet.shape)


if __name__ == "__main__":
    main(sys.argv[1:])
