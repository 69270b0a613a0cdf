"""measure_target_shape's coarse-to-fine radius search against rendered targets of known shape.

Independent reference: targets rendered by ``mdh_core.track.targets.render_target`` (area
coverage, blur, sensor-like noise) at a known radius, angle and polarity; the measured radius must
lie within RADIUS_TOL of it and kind and polarity must be right, over the radii the lab sees
(3-40 px). Tolerances are relative (radius) and in px (position).
"""

import math

import numpy as np
import pytest

from mdh_core.track.shape import (
    DOT_RADII_PX,
    FULL_RES_MAX_RADIUS_PX,
    QUADRANT_RADII_PX,
    RADIUS_COARSE_STEP,
    angles_near,
    measure_target_shape,
)
from mdh_core.track.targets import render_target

#: Largest relative radius error (the grid refined by a parabola over log radius: ~1 %).
RADIUS_TOL = 0.03
#: Largest distance of the NCC peak from the true centre, px: the integer peak at full resolution
#: (+ the click's rounding), twice that for a dot searched on the window downsampled by 2.
PEAK_TOL_PX = 1.0


def _target(kind, polarity, r, angle, rng):
    s = int(4 * r + 40)
    c = (s / 2 + rng.uniform(-0.5, 0.5), s / 2 + rng.uniform(-0.5, 0.5))
    black, white = (30, 220) if polarity == "dark" else (220, 30)
    img = render_target(kind, (s, s), c, r, angle_deg=angle, blur_sigma_px=0.8, black=black, white=white,
                        dtype=np.float32)
    return img + rng.normal(0.0, 2.0, img.shape).astype(np.float32), c


@pytest.mark.parametrize("kind,polarity", [("quadrant", "dark"), ("dot", "dark"), ("dot", "bright")])
def test_radius_kind_and_polarity_measured_from_a_click(kind, polarity):
    rng = np.random.default_rng(7)
    for r in np.geomspace(3.0, 40.0, 7) * rng.uniform(0.97, 1.03, 7):
        angle = rng.uniform(0.0, 180.0) if kind == "quadrant" else 0.0
        img, c = _target(kind, polarity, float(r), angle, rng)
        fit = measure_target_shape(img, (c[0] + 1.2, c[1] - 0.7))
        assert (fit.kind, fit.polarity) == (kind, polarity), (r, fit)
        assert abs(fit.radius_px / r - 1.0) < RADIUS_TOL, (r, fit)
        level = 2 if kind == "dot" and fit.radius_px > FULL_RES_MAX_RADIUS_PX else 1
        assert math.hypot(fit.u - c[0], fit.v - c[1]) <= PEAK_TOL_PX * level, (r, fit)


def test_grids_are_long_enough_for_the_coarse_stage():
    # the coarse stage must sample every grid; the fine stage spans the coarse steps around the best
    assert len(QUADRANT_RADII_PX) > 2 * RADIUS_COARSE_STEP + 1 and len(DOT_RADII_PX) > 2 * RADIUS_COARSE_STEP + 1


def test_angles_near_wraps_at_180_deg():
    assert angles_near((0.0, 15.0, 30.0, 150.0, 165.0), 170.0, 30.0) == (0.0, 15.0, 150.0, 165.0)
