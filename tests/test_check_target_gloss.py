"""scripts/check_target_gloss.py: the GGX lobe and the highlight's lift (analytic references)."""
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import quad

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))

from check_target_gloss import card_lift, ggx_d, longest_run


@pytest.mark.parametrize("roughness", [0.3, 0.4, 0.6])
def test_ggx_d_is_a_normalised_distribution(roughness):
    # the projected microfacet area integrates to 1: 2 pi int D(theta) cos sin dtheta = 1
    a = roughness ** 2
    val, _ = quad(lambda t: ggx_d(np.cos(t), a) * np.cos(t) * np.sin(t), 0, np.pi / 2, points=[a], limit=200)
    assert 2 * np.pi * val == pytest.approx(1.0, abs=1e-6)


def test_lift_at_the_mirror_direction_and_away_from_it():
    s, r, amb = 0.05, 0.4, 0.3
    theta = np.radians(20.0)
    L = np.array([np.sin(theta), 0.0, np.cos(theta)])
    V = np.array([-np.sin(theta), 0.0, np.cos(theta)])
    n = np.array([0.0, 0.0, 1.0])         # bisects L and V: the mirror direction
    # peak of GGX, 1 / (pi alpha^2), by hand
    expect = s * np.pi * (1 - amb) / (np.pi * r ** 4) / (4 * np.cos(theta)) / ((1 - s) * (1 - amb) * np.cos(theta) + amb)
    assert card_lift(n, V, L, s, r, amb) == pytest.approx(expect, rel=1e-12)
    # tilting the card by 30 deg drops the lobe by > 20x; facing away from the camera gives 0
    t = np.radians(30.0)
    n_tilt = np.array([np.sin(t), 0.0, np.cos(t)])
    assert card_lift(n_tilt, V, L, s, r, amb) < expect / 20
    assert card_lift(-n, V, L, s, r, amb) == 0.0
    assert card_lift(n, V, L, 0.0, r, amb) == 0.0


def test_longest_run_against_brute_force():
    rng = np.random.default_rng(3)
    for _ in range(50):
        m = rng.random(rng.integers(0, 30)) < 0.6
        brute = max([j - i for i in range(len(m) + 1) for j in range(i, len(m) + 1) if m[i:j].all()], default=0)
        assert longest_run(m) == brute
