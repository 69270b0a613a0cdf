"""Tests of scripts/study_error_budget.py: its first-order distance error of a pose and its
per-target bias split.

References: the exact distance of a sphere to a plane (analytic), and the arithmetic mean.
"""

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))

from study_error_budget import min_error, per_target_bias, proxy_distance_errors  # noqa: E402

from mdh_core.geometry.transforms import transform_from  # noqa: E402
from mdh_core.io.tables import DistanceRows, Tracks  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

RADIUS_MM = 80.0
PLANE_X_MM = 300.0          # the object: the plane x = 300 mm (car frame)


def _sphere_plane_truth(centres_mm):
    """Truth rows of a sphere (body origin at its centre) against the plane x = PLANE_X_MM."""
    n = len(centres_mm)
    body = centres_mm + np.array([RADIUS_MM, 0.0, 0.0])
    obj = np.column_stack([np.full(n, PLANE_X_MM), centres_mm[:, 1], centres_mm[:, 2]])
    rows = DistanceRows(np.arange(n), np.arange(n, dtype=float), np.array(["head"] * n, dtype=object),
                        np.array(["plane"] * n, dtype=object), PLANE_X_MM - body[:, 0], body, obj)
    T_true = {f: transform_from(np.eye(3), c) for f, c in enumerate(centres_mm)}
    return {"rows": rows, "objects": ["plane"], "T_true": T_true}


def test_first_order_distance_error_matches_sphere_to_plane():
    """A displaced and rotated sphere: the exact distance change is -dx of its centre (a
    sphere's distance to a plane does not depend on its rotation); the first-order proxy must
    agree to second order in the rotation (|dp| ~ 0.5 mm: error < 0.005 mm)."""
    rng = np.random.default_rng(3)
    centres = np.column_stack([np.linspace(0, 150, 6), np.zeros(6), np.full(6, -700.0)])
    truth = _sphere_plane_truth(centres)
    T_est, exact = {}, []
    for f, c in enumerate(centres):
        d = rng.normal(scale=0.3, size=3)                            # mm
        R = Rotation.from_rotvec(rng.normal(scale=2e-3, size=3)).as_matrix()   # ~0.1 deg
        T_est[f] = transform_from(R, c + d)
        exact.append(-d[0])
    fr, d_true, err = proxy_distance_errors(T_est, truth, "head")["plane"]
    assert np.array_equal(fr, np.arange(6))
    np.testing.assert_allclose(err, exact, atol=0.005)
    # the minimum-distance error: min over frames of (d_true + err) minus the true minimum
    assert abs(min_error(fr, d_true, err, d_true) - (np.min(d_true + np.array(exact)) - d_true.min())) < 0.005


def test_per_target_bias_is_the_mean_residual_per_camera_and_target():
    uv_true = np.zeros((6, 2))
    uv = np.array([[0.1, 0.0], [0.3, 0.2], [0.0, -0.1], [0.0, -0.3], [1.0, 1.0], [0.5, 0.5]])
    tr = Tracks(np.array([0, 1, 0, 1, 0, 1]), np.array(["a", "a", "a", "a", "b", "b"], dtype=object),
                np.array(["T1", "T1", "T2", "T2", "T1", "T1"], dtype=object), uv, np.ones(6))
    bias, table = per_target_bias(tr, uv_true)
    np.testing.assert_allclose(bias[:2], [[0.2, 0.1]] * 2)
    np.testing.assert_allclose(bias[2:4], [[0.0, -0.2]] * 2)
    np.testing.assert_allclose(bias[4:], [[0.75, 0.75]] * 2)
    assert table["a/T1"][1] == 2
