"""RTS pose smoother: exact on polynomial motion, reduces noise as its covariance predicts."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mdh_core.solve.smooth import inverse_left_jacobian, smooth_poses
from mdh_core.geometry.transforms import rotation_angle_deg, transform_from_rotvec_xyz


def test_inverse_left_jacobian_against_finite_differences():
    rng = np.random.default_rng(0)
    r = rng.normal(0, 0.5, 3)
    J = np.zeros((3, 3))
    eps = 1e-7
    for k in range(3):
        w = np.zeros(3)
        w[k] = eps
        rp = (Rotation.from_rotvec(w) * Rotation.from_rotvec(r)).as_rotvec()
        rm = (Rotation.from_rotvec(-w) * Rotation.from_rotvec(r)).as_rotvec()
        J[:, k] = (rp - rm) / (2 * eps)
    np.testing.assert_allclose(inverse_left_jacobian(r), J, atol=1e-7)


def test_quadratic_motion_passes_unchanged():
    """A white-jerk model has no bias on constant-acceleration motion (noise-free input); only the
    finite prior on the first frame's rates (10 mm/ms) pulls the first frames, by micrometres."""
    t = np.arange(80.0)
    T = transform_from_rotvec_xyz(np.c_[0 * t, 1e-4 * t**2, 0 * t], np.c_[0.02 * t**2, 3 * t, -700 + 0 * t])
    cov = np.tile(np.diag([1e-6] * 3 + [0.25] * 3), (80, 1, 1))
    Ts, _ = smooth_poses(np.arange(80), t, T, cov)
    np.testing.assert_allclose(Ts[:, :3, 3], T[:, :3, 3], atol=0.01)       # mm
    np.testing.assert_allclose(Ts[20:, :3, 3], T[20:, :3, 3], atol=1e-4)   # mm, after the start
    assert rotation_angle_deg(Ts, T).max() < 1e-3                           # deg


def test_noise_reduction_matches_covariance_with_gap():
    rng = np.random.default_rng(1)
    t = np.arange(300.0)
    xyz = np.c_[125 * (1 - np.cos(np.pi * t / 300)), 0 * t, -700 + 0 * t]
    rv = np.c_[0 * t, -0.3 * (1 - np.cos(np.pi * t / 300)), 0 * t]
    sig = np.array([2e-3] * 3 + [1.0, 0.3, 0.3])
    noisy_rv = rv + rng.normal(0, 1, (300, 3)) * sig[:3]
    noisy_xyz = xyz + rng.normal(0, 1, (300, 3)) * sig[3:]
    keep = np.ones(300, dtype=bool)
    keep[140:150] = False                                   # a gap: frames lost
    T_noisy = transform_from_rotvec_xyz(noisy_rv, noisy_xyz)[keep]
    cov = np.tile(np.diag(sig**2), (keep.sum(), 1, 1))
    Ts, cs = smooth_poses(np.flatnonzero(keep), t[keep], T_noisy, cov)
    err = np.linalg.norm(Ts[:, :3, 3] - xyz[keep], axis=1)
    raw = np.linalg.norm(T_noisy[:, :3, 3] - xyz[keep], axis=1)
    assert np.sqrt(np.mean(err**2)) < 0.5 * np.sqrt(np.mean(raw**2))
    pred = np.sqrt(np.trace(cs[:, 3:, 3:], axis1=1, axis2=2))
    assert np.median(pred) == pytest.approx(np.sqrt(np.mean(err**2)), rel=0.35)
