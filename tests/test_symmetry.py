"""Rigid self-symmetries of target layouts (:mod:`mdh_core.geometry.symmetry`).

References: brute force over every permutation (small sets: Kabsch on all targets, the largest
residual within the tolerance) and the analytic rotation groups: a square in 3-D (D4, 8
elements: the rotations about its normal and the half turns about its in-plane axes), a 5 x 4
grid (D2, 4), a regular hexagon (D6, 12), a cube's corners (the octahedral group, 24). Units mm.
"""

from itertools import permutations

import numpy as np
import pytest

from mdh_core.geometry.symmetry import planar_normal, rigid_symmetries
from mdh_core.geometry.transforms import apply_transform, rigid_fit, transform_from
from mdh_core.tolerances import SYMMETRY_TOL_MM


def _brute_force(pts, tol_mm):
    out = set()
    for p in permutations(range(len(pts))):
        if p == tuple(range(len(pts))):
            continue
        T, res, _ = rigid_fit(pts[list(p)], pts)
        if res.max() <= tol_mm and np.linalg.det(T[:3, :3]) > 0:
            out.add(p)
    return out


def _polygon(n, r_mm=100.0):
    a = np.arange(n) * 2 * np.pi / n
    return np.stack([r_mm * np.cos(a), r_mm * np.sin(a), np.zeros(n)], axis=1)


RNG = np.random.default_rng(7)
SMALL = {
    "square": np.array([[0, 0, 0], [100, 0, 0], [100, 100, 0], [0, 100, 0]], float),
    "rectangle": np.array([[0, 0, 0], [150, 0, 0], [150, 100, 0], [0, 100, 0]], float),
    "grid_3x2": np.array([(x, y, 0) for x in (0, 50, 100) for y in (0, 50)], float),
    "hexagon": _polygon(6),
    "pentagon_off_plane_centre": np.vstack([_polygon(5), [[0, 0, 80.0]]]),
    "irregular": RNG.uniform(0, 300, (6, 3)),
    "isosceles": np.array([[0, 0, 0], [200, 0, 0], [100, 150, 0], [100, 50, 40]], float),
}


@pytest.mark.parametrize("name", sorted(SMALL))
def test_symmetries_equal_brute_force(name):
    pts = SMALL[name]
    got = {tuple(int(x) for x in s.perm) for s in rigid_symmetries(pts)}
    assert got == _brute_force(pts, SYMMETRY_TOL_MM)


@pytest.mark.parametrize("pts, n_nontrivial", [
    (SMALL["square"], 7),
    (np.array([(x, y, 0) for x in range(5) for y in range(4)], float) * 50.0, 3),
    (_polygon(6), 11),
    (np.array([(x, y, z) for x in (0, 1) for y in (0, 1) for z in (0, 1)], float) * 100.0, 23),
    (_polygon(24, 400.0), 47),
    (RNG.uniform(-500, 500, (50, 3)), 0),
], ids=["square", "grid_5x4", "hexagon", "cube", "ring_24", "irregular_50"])
def test_symmetry_group_orders(pts, n_nontrivial):
    T_any = transform_from(np.array([[0, -1, 0], [0.6, 0, -0.8], [0.8, 0, 0.6]]), [10.0, -20.0, 300.0])
    pts = apply_transform(T_any, pts)                         # the layout's frame does not matter
    syms = rigid_symmetries(pts)
    assert len(syms) == n_nontrivial
    for s in syms:                                            # each one maps the layout onto itself
        assert np.linalg.det(s.T_body_from_body[:3, :3]) == pytest.approx(1.0, abs=1e-9)
        assert np.abs(apply_transform(s.T_body_from_body, pts) - pts[s.perm]).max() < 1e-6
        assert sorted(s.perm) == list(range(len(pts))) and (s.perm != np.arange(len(pts))).any()


def test_symmetries_tolerate_measurement_noise_and_reject_a_moved_target():
    g = np.array([(x, y, 0) for x in range(5) for y in range(4)], float) * 50.0
    noisy = g + np.random.default_rng(2).normal(0, 0.1, g.shape)          # CMM noise 0.1 mm
    assert len(rigid_symmetries(noisy)) == 3
    moved = g.copy()
    moved[0, 0] += 5.0                                                    # one target 5 mm off
    assert rigid_symmetries(moved) == []


def test_planar_normal():
    g = np.array([(x, y, 0) for x in range(5) for y in range(4)], float) * 50.0
    n = planar_normal(g)
    assert n is not None and abs(abs(n[2]) - 1.0) < 1e-9
    cube = np.array([(x, y, z) for x in (0, 1) for y in (0, 1) for z in (0, 1)], float) * 100.0
    assert planar_normal(cube) is None
