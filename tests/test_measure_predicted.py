"""mdh_core.track.measure_predicted: projection of an owner's targets (against OpenCV) and the
duplicate rule (two ids within DUPLICATE_PX of one image point are both dropped)."""

from __future__ import annotations

from types import SimpleNamespace

import cv2
import numpy as np

from mdh_core.geometry.transforms import transform_from
from mdh_core.track.measure_predicted import DUPLICATE_PX, drop_duplicates, project_owner

K = np.array([[900.0, 0.0, 512.0], [0.0, 905.0, 500.0], [0.0, 0.0, 1.0]])
DIST = np.array([-0.2, 0.05, 0.001, -0.0005, 0.0])


def test_project_owner_matches_opencv():
    rng = np.random.default_rng(3)
    pts_mm = rng.uniform(-300.0, 300.0, (12, 3))
    rvec, tvec = np.array([0.2, -0.1, 0.05]), np.array([10.0, -20.0, 2500.0])
    T_cam_from_obj = transform_from(cv2.Rodrigues(rvec)[0], tvec)
    uv, z = project_owner(T_cam_from_obj, pts_mm, K, DIST)
    ref, _ = cv2.projectPoints(pts_mm, rvec, tvec, K, DIST)
    assert np.abs(uv - ref.reshape(-1, 2)).max() < 1e-6                          # px
    assert np.allclose(z, (pts_mm @ cv2.Rodrigues(rvec)[0].T + tvec)[:, 2], atol=1e-9)   # mm


def test_drop_duplicates_drops_both_ids_of_one_point():
    def m(u, v):
        return SimpleNamespace(seed=SimpleNamespace(u=u, v=v, quality=0.99))

    got = drop_duplicates({"A": m(10.0, 10.0), "B": m(10.0 + 0.9 * DUPLICATE_PX, 10.0), "C": m(50.0, 50.0),
                           "D": m(50.0 + 1.1 * DUPLICATE_PX, 50.0)})
    assert sorted(got) == ["C", "D"]
