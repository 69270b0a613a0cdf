"""Write the README's pictures of a solved case into docs/img/ (small sizes).

Usage: ``.venv/bin/python scripts/make_docs_pictures.py CASE.toml RESULTS_DIR [--prefix default]``
"""

import argparse
import shutil
from pathlib import Path

import cv2
import numpy as np

from mdh_core.io.case import load_case
from mdh_core.show.pictures import write_animation
from mdh_core.io.tables import read_distances, read_poses

ROOT = Path(__file__).resolve().parents[1]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("case")
    ap.add_argument("results", type=Path)
    ap.add_argument("--prefix", default="default")
    args = ap.parse_args()
    img = ROOT / "docs" / "img"
    case = load_case(args.case)
    body = next(iter(case.bodies))
    pose = read_poses(args.results / "poses.csv")[body]
    dist = read_distances(args.results / "distances.csv")
    from mdh_core.io.vertex_distance import read_vertex_distances, vertex_distance_name

    npz = args.results / vertex_distance_name(body)  # the heat map, when the results have it
    heat = read_vertex_distances(npz) if npz.is_file() else None
    write_animation(case, body, pose, dist, img / f"{args.prefix}_animation.gif", size_wh=(480, 360), heat=heat)
    shutil.copy(args.results / "min_distance.png", img / f"{args.prefix}_min_distance.png")
    shutil.copy(args.results / "overlay.mp4", img / f"{args.prefix}_overlay.mp4")
    # a still of the overlay at the minimum-distance frame, for pages that cannot play video
    i = int(np.argmin(dist.distance_mm))
    cap = cv2.VideoCapture(str(args.results / "overlay.mp4"))
    cap.set(cv2.CAP_PROP_POS_FRAMES, int(dist.frame[i]))
    ok, frame = cap.read()
    if ok:
        cv2.imwrite(str(img / f"{args.prefix}_overlay.png"), frame)
    for p in sorted(img.glob(f"{args.prefix}_*")):
        print(f"{p.relative_to(ROOT)}  {p.stat().st_size // 1024} KB")


if __name__ == "__main__":
    main()
