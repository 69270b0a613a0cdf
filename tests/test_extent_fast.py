"""The fast extent fit (``shape.quadrant_extent_radius``) against its brute-force reference and
against the true radius.

Independent references: (1) ``shape._extent_fit_reference``, which evaluates the model coverage
anew for every radius factor (the original grid), for the residual tables; (2)
``quadrant_extent_radius(..., reference=True)``, which also scans the whole blur grid instead of
descending it, for the fitted radius; (3) the analytic radius of targets rendered by
``targets.render_target`` (area coverage, Gaussian blur, noise) with a known radius, angle,
foreshortening and polarity, plain or on a narrow white ring on grey (a head target's carrier).
"""

import math

import numpy as np
import pytest

from mdh_core.track import shape
from mdh_core.track.shape import quadrant_extent_radius
from mdh_core.track.targets import render_target, tilt_affine

#: Largest relative difference of the residual tables of the fast and the reference fit
#: (dimensionless; both evaluate the same sums, in another order).
TABLE_RTOL = 1e-9
#: Largest difference of the fast and the reference fitted radius: relative and absolute (px),
#: whichever is larger.
RADIUS_MATCH_RTOL = 0.005
RADIUS_MATCH_ATOL_PX = 0.05
#: Largest relative error of the fast radius against the rendered one, started 10 % small
#: through the true view (dimensionless; measured: +2.6 % at 4 px, where blur and radius are
#: confounded, within 1.6 % from 6 px; plain patterns up to 55 deg tilt, rings at 25-40 deg).
TRUE_RADIUS_RTOL = 0.04
#: Levels, DN: pattern black, pattern white, skin around a ring; read noise, DN.
BLACK, WHITE, SKIN, NOISE_DN = 15.0, 200.0, 110.0, 1.5


def _patch(r, angle, tilt, axis, blur, polarity="dark", ring=None, seed=0):
    """A quadrant of radius ``r`` px (semi-major axis) seen through a tilt, and its view; optionally on
    a white ring of ``ring`` radii on skin (the pattern's white outside the ring becomes skin)."""
    rng = np.random.default_rng(seed)
    size = int(2 * 1.5 * r + 24)
    c = (size / 2 + rng.uniform(-0.5, 0.5), size / 2 + rng.uniform(-0.5, 0.5))
    aff = tilt_affine(tilt, axis)
    black, white = (BLACK, WHITE) if polarity == "dark" else (WHITE, BLACK)
    kw = {"affine": aff, "blur_sigma_px": blur, "dtype": np.float64}
    img = render_target("quadrant", (size, size), c, r, angle_deg=angle, black=black, white=white, **kw)
    if ring is not None:
        ring_cov = render_target("dot", (size, size), c, ring * r, black=1.0, white=0.0, **kw)
        img = SKIN + ring_cov * (white - SKIN) + (img - white)
    return (img + rng.normal(0.0, NOISE_DN, img.shape)).astype(np.float32), c, aff


def _factors():
    lo, hi = shape.EXTENT_FACTOR_RANGE
    return np.exp(np.arange(math.log(lo), math.log(hi) + 1e-9, math.log1p(shape.EXTENT_FACTOR_STEP)))


@pytest.mark.parametrize("r", [4.0, 12.0, 30.0])
def test_fast_fit_tables_equal_reference(r):
    # the residual and level tables over the factor grid, for the whole sample set and per group
    img, c, aff = _patch(r, 23.0, 40.0, 70.0, 0.9, seed=int(r))
    mv = 0.9 * r * aff @ shape._rotation(23.0)
    smp = shape._extent_samples(img, np.array(c), mv, "dark")
    groups = [smp["group"] == g for g in range(shape.EXTENT_DIRECTION_GROUPS)]
    for sigma in (0.3, 2.2):
        got, ref = shape._extent_fit(smp, mv, sigma, _factors()), shape._extent_fit_reference(smp, mv, sigma, _factors())
        for a, b in zip(got, ref):
            np.testing.assert_allclose(a, b, rtol=TABLE_RTOL, atol=TABLE_RTOL * np.abs(b).max())
    for (a_ssr, a_lvl), (b_ssr, b_lvl) in zip(shape._extent_fit(smp, mv, 0.6, _factors(), groups),
                                              shape._extent_fit_reference(smp, mv, 0.6, _factors(), groups)):
        np.testing.assert_allclose(a_ssr, b_ssr, rtol=TABLE_RTOL, atol=TABLE_RTOL * np.abs(b_ssr).max())
        np.testing.assert_allclose(a_lvl, b_lvl, rtol=TABLE_RTOL, atol=TABLE_RTOL * np.abs(b_lvl).max())


# r px, angle deg, tilt deg, tilt axis deg, blur px, polarity, ring radii (None: plain)
MATCH_CASES = [
    (4.0, 10.0, 0.0, 0.0, 0.7, "dark", None),
    (5.0, 37.0, 35.0, 20.0, 1.3, "dark", 1.35),
    (7.0, 61.0, 50.0, 110.0, 0.5, "bright", None),
    (9.0, 80.0, 20.0, 45.0, 1.8, "dark", 1.35),
    (14.0, 5.0, 45.0, 160.0, 0.9, "bright", 1.2),
]


@pytest.mark.parametrize("case", MATCH_CASES)
def test_fast_radius_matches_brute_force(case):
    r, angle, tilt, axis, blur, polarity, ring = case
    img, c, aff = _patch(r, angle, tilt, axis, blur, polarity, ring, seed=7)
    start = 0.88 * r
    fast = quadrant_extent_radius(img, c, start, angle, aff, polarity)
    ref = quadrant_extent_radius(img, c, start, angle, aff, polarity, reference=True)
    assert fast is not None and ref is not None, case
    assert abs(fast - ref) <= max(RADIUS_MATCH_RTOL * ref, RADIUS_MATCH_ATOL_PX), (case, fast, ref)


# r px, angle deg, tilt deg, tilt axis deg, blur px, polarity, ring radii
TRUE_CASES = [
    (4.0, 30.0, 0.0, 0.0, 0.6, "dark", None),
    (10.0, 75.0, 55.0, 15.0, 1.0, "dark", None),
    (25.0, 12.0, 30.0, 100.0, 1.5, "bright", None),
    (60.0, 50.0, 40.0, 60.0, 2.0, "dark", None),
    (6.0, 40.0, 40.0, 140.0, 0.8, "dark", 1.35),
    (20.0, 66.0, 25.0, 30.0, 1.2, "bright", 1.35),
]


@pytest.mark.parametrize("case", TRUE_CASES)
def test_fast_radius_against_true_radius(case):
    r, angle, tilt, axis, blur, polarity, ring = case
    img, c, aff = _patch(r, angle, tilt, axis, blur, polarity, ring, seed=11)
    got = quadrant_extent_radius(img, c, 0.9 * r, angle, aff, polarity)
    assert got is not None, case
    assert abs(got / r - 1.0) < TRUE_RADIUS_RTOL, (case, got)
