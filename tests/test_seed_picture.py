"""``seeds_<camera>.png``: a small frame is enlarged, the marks land at the enlarged positions, and
labels are placed beside their markers without overlapping each other, any marker or the border."""

from __future__ import annotations

import itertools

import numpy as np

from mdh_core.track.identify import CameraSeeding, IdentifiedTarget
from mdh_core.track.seed_outputs import PICTURE_MIN_SIDE_PX, _Labels, draw_seeding

GREEN = (60, 220, 60)


def _overlap(a, b):
    return max(0, min(a[2], b[2]) - max(a[0], b[0])) * max(0, min(a[3], b[3]) - max(a[1], b[1]))


def _seeding(shape, uv_list):
    ident = {f"H{i:02d}": IdentifiedTarget(f"H{i:02d}", "head", uv, uv, 0.03, 0.97, "quadrant", "dark", 4.5)
             for i, uv in enumerate(uv_list)}
    return CameraSeeding("cam", 0, np.full(shape, 100, np.uint16), identified=ident, rms_px={"head": 0.03})


def test_small_frame_is_enlarged_and_marks_follow():
    h, w = 300, 512
    k = -(-PICTURE_MIN_SIDE_PX // w)                     # 2
    out = draw_seeding(_seeding((h, w), [(100.0, 150.0)]))
    assert out.shape == (k * h, k * w, 3) and k == 2
    greenish = (out[..., 1].astype(int) - out[..., 2] > 60) & (out[..., 1].astype(int) - out[..., 0] > 60)
    ys, xs = np.nonzero(greenish)
    # the circle (radius max(6, 1.3 x 4.5) px, times k) is centred at k (u + 0.5) - 0.5
    r = int(max(6.0, 1.3 * 4.5) * k)
    for cu, cv, n_min in ((k * 100.5 - 0.5, k * 150.5 - 0.5, int(4 * r)), (100.0, 150.0, 0)):
        ring = np.hypot(xs - cu, ys - cv)
        assert (np.sum(np.abs(ring - r) < 1.0) > n_min) == (n_min > 0)
    big = draw_seeding(_seeding((1024, 1280), [(100.0, 150.0)]))
    assert big.shape == (1024, 1280, 3)                  # large enough: not enlarged


def test_labels_clear_each_other_the_markers_and_the_border():
    img = np.zeros((400, 400, 3), np.uint8)
    labels = _Labels(img, 0)
    pts = [(120 + 40 * i, 200 + 9 * (i % 2)) for i in range(5)] + [(395, 5), (5, 395)]   # a row, two corners
    r = 6
    markers = [(x - r, y - r, x + r, y + r) for x, y in pts]
    labels.boxes += markers
    for i, p in enumerate(pts):
        labels.place(f"H{i:02d} 0.03", p, r, 0.4, GREEN)
    placed = labels.boxes[len(markers):]
    assert all(b[0] >= 0 and b[1] >= 0 and b[2] < 400 and b[3] < 400 for b in placed), placed
    assert all(_overlap(a, b) == 0 for a, b in itertools.combinations(placed, 2)), placed
    assert all(_overlap(a, m) == 0 for a in placed for m in markers), placed
