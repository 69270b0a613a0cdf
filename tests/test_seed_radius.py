"""The radius measured by seeding against rendered targets of known radius (no Blender).

Independent reference: targets rendered by ``mdh_core.track.targets.render_target`` (area
coverage, exact centre and radius) with a Gaussian blur, on a light square card (half side
CARD_FACTOR radii, as the synthetic car cards) on a dark background, as car targets are seen;
plain dots on a uniform background for the other kind. The radius of the seeded model must lie
within RADIUS_TOL (relative) of the rendered one. The control shows the shape search alone
(without :func:`mdh_core.track.seeding.refine_radius`) is biased low on the card: its square
template reaches past the card onto the dark background.
"""

import math

import numpy as np
import pytest

import mdh_core.track.seeding as seeding
from mdh_core.track.options import TargetOptions
from mdh_core.track.seeding import seed_target
from mdh_core.track.shape import quadrant_carrier_radii, quadrant_extent_radius
from mdh_core.track.targets import render_target, tilt_affine

#: Largest relative radius error of a seeded model (dimensionless).
RADIUS_TOL = 0.05
#: Card half side over the pattern radius (``synthetic.scene.CARD_FACTOR_CAR``).
CARD_FACTOR = 1.6
#: Gaussian PSF sigma of the renders, px.
BLUR_PX = 0.7
#: Gaussian PSF sigma of the dot renders, px (not the template's 0.7 px: the camera's blur is unknown).
DOT_BLUR_PX = 0.9
#: Levels: pattern black, card white, background (dark car), DN (float image).
BLACK, WHITE, BACKGROUND = 10.0, 190.0, 5.0
#: Read noise, DN.
NOISE_DN = 1.5
#: Card radii tested, px (the car targets of the lab's views).
CARD_RADII_PX = (4.0, 5.0, 5.5, 6.5, 8.0, 10.0, 12.0)
#: Supersampling of the card's coverage (per axis).
CARD_SUPERSAMPLE = 8


def _card_coverage(size, centre, half_side_px, angle_deg):
    """Area coverage (0-1) of a square card centred at ``centre``, turned by ``angle_deg``, blurred."""
    n = CARD_SUPERSAMPLE
    off = (np.arange(n) + 0.5) / n - 0.5
    y, x = np.mgrid[0:size, 0:size].astype(np.float64)
    a = math.radians(angle_deg)
    cov = np.zeros((size, size))
    for dy in off:
        for dx in off:
            px, py = x + dx - centre[0], y + dy - centre[1]
            s, t = px * math.cos(a) + py * math.sin(a), -px * math.sin(a) + py * math.cos(a)
            cov += (np.abs(s) <= half_side_px) & (np.abs(t) <= half_side_px)
    cov /= n * n
    # Gaussian blur by separable convolution (4 sigmas)
    k = np.arange(-math.ceil(4 * BLUR_PX), math.ceil(4 * BLUR_PX) + 1)
    g = np.exp(-0.5 * (k / BLUR_PX) ** 2)
    g /= g.sum()
    cov = np.apply_along_axis(lambda r: np.convolve(r, g, mode="same"), 1, cov)
    return np.apply_along_axis(lambda c: np.convolve(c, g, mode="same"), 0, cov)


def _card_target(r, angle, rng):
    size = int(2 * CARD_FACTOR * r + 40)
    c = (size / 2 + rng.uniform(-0.5, 0.5), size / 2 + rng.uniform(-0.5, 0.5))
    pattern = render_target("quadrant", (size, size), c, r, angle_deg=angle, blur_sigma_px=BLUR_PX,
                            black=BLACK, white=WHITE, dtype=np.float64)
    card = _card_coverage(size, c, CARD_FACTOR * r, angle)
    img = BACKGROUND + card * (pattern - BACKGROUND)
    return (img + rng.normal(0.0, NOISE_DN, img.shape)).astype(np.float32), c


def _seeded_radii(rng_seed, algorithm="correlation_advanced", kind=None):
    rng = np.random.default_rng(rng_seed)
    out = []
    for r in CARD_RADII_PX:
        angle = rng.uniform(0.0, 90.0)
        img, c = _card_target(r, angle, rng)
        st = seed_target(img, "T", 0, (c[0] + 1.1, c[1] - 0.8), algorithm, TargetOptions(target_kind=kind))
        assert st.model.kind == "quadrant", (r, st.model)
        assert math.hypot(st.seed.u - c[0], st.seed.v - c[1]) < 0.1, (r, st.seed)
        out.append((r, st.model.radius_px))
    return out


# kind measured too (as in a new case) with the default algorithm; quadrant_symmetry's quality
# tells a card from a bright dot less well, so there the kind is given (as the Blender cases do)
@pytest.mark.parametrize("algorithm,kind", [("correlation_advanced", None), ("quadrant_symmetry", "quadrant")])
def test_quadrant_on_a_card_radius_measured(algorithm, kind):
    for r, got in _seeded_radii(3, algorithm, kind):
        assert abs(got / r - 1.0) < RADIUS_TOL, (r, got)


def test_control_shape_search_alone_is_biased_low_on_a_card(monkeypatch):
    # without the affine refinement the radius is the shape search's: too small on a card
    monkeypatch.setattr(seeding, "refine_radius", lambda image, model, det, *a, **k: (model, det))
    errs = [got / r - 1.0 for r, got in _seeded_radii(3)]
    assert min(errs) < -RADIUS_TOL, errs


@pytest.mark.parametrize("polarity", ["dark", "bright"])
def test_dot_radius_measured(polarity):
    rng = np.random.default_rng(11)
    black, white = (30.0, 220.0) if polarity == "dark" else (220.0, 30.0)
    for r in np.geomspace(3.0, 40.0, 6) * rng.uniform(0.97, 1.03, 6):
        s = int(4 * r + 40)
        c = (s / 2 + rng.uniform(-0.5, 0.5), s / 2 + rng.uniform(-0.5, 0.5))
        img = render_target("dot", (s, s), c, float(r), blur_sigma_px=DOT_BLUR_PX, black=black, white=white,
                            dtype=np.float32) + rng.normal(0.0, NOISE_DN, (s, s)).astype(np.float32)
        st = seed_target(img, "D", 0, (c[0] + 1.1, c[1] - 0.8), "correlation_advanced", TargetOptions())
        assert (st.model.kind, st.model.polarity) == ("dot", polarity), (r, st.model)
        assert abs(st.model.radius_px / r - 1.0) < RADIUS_TOL, (r, st.model.radius_px)


# --- head targets: a quadrant on a narrow white ring (carrier) on mid-grey skin -------------------
#: Ring (carrier) outer radius over the pattern radius: the Blender head targets' 1.35 and around it.
HEAD_RINGS = (1.2, 1.35, 1.6)
#: Tilts of the target plane, degrees, and pattern radii, px (the Blender head targets: 4.4-7 px).
HEAD_TILTS_DEG = (0.0, 35.0, 50.0)
HEAD_RADII_PX = (4.5, 6.0, 8.0)
#: Levels: pattern black, ring white, skin, DN.
HEAD_BLACK, HEAD_WHITE, HEAD_SKIN = 15.0, 200.0, 110.0
#: The affine fit's radius on such targets is 13-17 % small: the extent fit starts from this factor.
HEAD_START_FACTOR = 0.87
#: Largest relative error of the extent radius started from the true view (dimensionless): 5 % on
#: the Blender head targets, up to 7.3 % on these renders (50 deg tilt, 1.2-radii ring).
EXTENT_TOL = 0.08
#: Median relative error of the extent radius over the grid (dimensionless).
EXTENT_MEDIAN_TOL = 0.02
#: Largest error of the measured carrier edge, pattern radii (a 0.7-1.1 px blur over a ring 1 px
#: wide across a 50 deg tilt reads it up to 0.17 radii wider).
CARRIER_TOL_RADII = 0.2


def _head_target(r, ring, tilt, axis, angle, blur, rng):
    """A quadrant of radius ``r`` px on a white ring of ``ring`` radii on skin, tilted; exact coverage."""
    size = int(2 * ring * r + 40)
    c = (size / 2 + rng.uniform(-0.5, 0.5), size / 2 + rng.uniform(-0.5, 0.5))
    aff = tilt_affine(tilt, axis)
    kw = dict(affine=aff, blur_sigma_px=blur, dtype=np.float64)
    pattern = render_target("quadrant", (size, size), c, r, angle_deg=angle, black=HEAD_BLACK, white=HEAD_WHITE, **kw)
    ring_cov = render_target("dot", (size, size), c, ring * r, black=1.0, white=0.0, **kw)
    # the pattern lies inside the ring: skin + ring + the pattern's departure from white (linear, blur included)
    img = HEAD_SKIN + ring_cov * (HEAD_WHITE - HEAD_SKIN) + (pattern - HEAD_WHITE)
    return (img + rng.normal(0.0, NOISE_DN, img.shape)).astype(np.float32), c, aff


def _head_cases(rng_seed):
    rng = np.random.default_rng(rng_seed)
    for r in HEAD_RADII_PX:
        for ring in HEAD_RINGS:
            for tilt in HEAD_TILTS_DEG:
                angle, axis, blur = rng.uniform(0.0, 90.0), rng.uniform(0.0, 180.0), rng.uniform(0.6, 1.1)
                img, c, aff = _head_target(r, ring, tilt, axis, angle, blur, rng)
                yield r, ring, tilt, angle, aff, img, c


def test_extent_radius_on_a_narrow_carrier():
    # started 13 % small (as the affine fit), through the true view: the quarter discs' own extent
    errs = []
    for r, ring, tilt, angle, aff, img, c in _head_cases(21):
        got = quadrant_extent_radius(img, c, HEAD_START_FACTOR * r, angle, aff)
        assert got is not None, (r, ring, tilt)
        errs.append(got / r - 1.0)
        assert abs(errs[-1]) < EXTENT_TOL, (r, ring, tilt, got)
    assert np.median(np.abs(errs)) < EXTENT_MEDIAN_TOL, errs


def test_carrier_edge_measured():
    # the ring's edge in pattern radii; a card of half side CARD_FACTOR radii reads wider than
    # seeding.SEED_NARROW_CARRIER_RADII, every ring of 1.2-1.35 radii narrower (1.6: wider)
    for r, ring, tilt, angle, aff, img, c in _head_cases(22):
        got = quadrant_carrier_radii(img, c, r, angle, aff)
        assert abs(got - ring) < CARRIER_TOL_RADII, (r, ring, tilt, got)
        assert (got < seeding.SEED_NARROW_CARRIER_RADII) == (ring < seeding.SEED_NARROW_CARRIER_RADII), (ring, got)
    rng = np.random.default_rng(23)
    for r in CARD_RADII_PX:
        angle = rng.uniform(0.0, 90.0)
        img, c = _card_target(r, angle, rng)
        assert quadrant_carrier_radii(img, c, r, angle) > seeding.SEED_NARROW_CARRIER_RADII, r
