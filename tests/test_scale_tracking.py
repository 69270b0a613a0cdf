"""Scale tracking (mdh_core.track.scale): the model radius on a fixed ladder follows the target's size.

A quadrant target on a light card shrinks by 20 % over 30 frames (rendered by
``targets.render_coverage``, Gaussian PSF, sensor noise); its exact centre is the truth.
"""

import math

import cv2
import numpy as np
import pytest
from frames_in_memory import InMemoryFrames

from mdh_core.errors import MdhInputError
from mdh_core.track import loop, scale
from mdh_core.track.detectors import TargetModel
from mdh_core.track.loop import track_camera
from mdh_core.track.options import resolve_options
from mdh_core.track.targets import add_sensor_noise, render_coverage, tilt_affine

W, H, N_FRAMES = 96, 96, 30
RADIUS0_PX = 6.0
SHRINK = 0.2                     # the radius falls linearly to (1 - SHRINK) * RADIUS0_PX
CARD_RADII = 1.6                 # light card around the pattern, pattern radii
TILT_DEG, TILT_AXIS_DEG = 20.0, 30.0


def _gaussian_blur(image, sigma_px):
    k = 2 * math.ceil(4 * sigma_px) + 1
    return cv2.GaussianBlur(np.asarray(image, np.float32), (k, k), sigma_px, borderType=cv2.BORDER_REFLECT)


@pytest.fixture(scope="module")
def shrinking():
    return shrinking_sequence()


def shrinking_sequence(radius0_px=RADIUS0_PX, shrink=SHRINK, n_frames=N_FRAMES, size_px=W):
    """(reader, exact centres (F, 2) px, radius (F,) px) of the shrinking (``shrink`` < 0: growing),
    turning, moving target in ``size_px`` square frames."""
    rng = np.random.default_rng(1)
    t = np.arange(n_frames)
    radius = radius0_px * (1.0 - shrink * t / (n_frames - 1))
    uv = np.column_stack([40.3 + 0.6 * t, 45.7 + 0.3 * t])
    angle = 10.0 + 15.0 * t / (n_frames - 1)
    aff = tilt_affine(TILT_DEG, TILT_AXIS_DEG)
    frames = []
    for i in range(n_frames):
        card = render_coverage("dot", (size_px, size_px), uv[i], CARD_RADII * radius[i], affine=aff, supersample=6)
        quad = render_coverage("quadrant", (size_px, size_px), uv[i], radius[i], angle_deg=angle[i], affine=aff, supersample=6)
        signal = 60.0 + 165.0 * card - 205.0 * quad        # dark surroundings, white card, black quadrants
        frames.append(add_sensor_noise(_gaussian_blur(signal, 0.8).astype(float), 1.5, rng=rng))
    return InMemoryFrames(frames), uv, radius


def _track(reader, uv, radius_px, scale_tracking, model_fit=True):
    tr = track_camera(reader, {"T": (0, uv[0] + [0.4, -0.3])}, "correlation_advanced",
                      {"workers": 1, "target_radius_px": radius_px, "scale_tracking": scale_tracking,
                       "model_fit": model_fit})
    assert list(tr.frame) == list(range(len(uv)))
    return tr.uv_px


def test_ladder_rungs_and_rescaling_keep_the_warped_shape():
    """Rungs are LADDER_BASE_PX * q^k, the nearest one in log scale; a rescaled model times its affine
    is the old one (the warped template's shape); an image-cut template is never rescaled."""
    q = scale.LADDER_RATIO
    for r in np.geomspace(1.2, 140.0, 57):
        rung = scale.ladder_rung_px(r)
        k = math.log(rung / scale.LADDER_BASE_PX) / math.log(q)
        assert abs(k - round(k)) < 1e-9
        assert abs(math.log(rung / r)) <= 0.5 * math.log(q) + 1e-12
    model = TargetModel("quadrant", 5.0, angle_deg=12.0)
    a = np.array([[0.93, 0.12], [-0.05, 0.71]])          # largest singular value 0.940
    r_app = 5.0 * np.linalg.svd(a, compute_uv=False)[0]
    assert scale.apparent_radius_px(5.0, a) == pytest.approx(r_app, rel=1e-12)
    m, a2 = scale.follow_scale(model, a)
    assert m.radius_px == pytest.approx(scale.ladder_rung_px(r_app), rel=1e-12) and m.angle_deg == 12.0
    np.testing.assert_allclose(m.radius_px * a2, 5.0 * a, rtol=1e-12)
    # within the switch band nothing moves (the same objects back)
    for rungs in (1.4, -1.4):
        inside = np.eye(2) * q ** rungs
        same = scale.follow_scale(m, inside, None, scale.SWITCH_RUNGS)
        assert same[0] is m and same[1] is inside
    for rungs in (1.6, -1.6):
        moved = scale.follow_scale(m, np.eye(2) * q ** rungs, None, scale.SWITCH_RUNGS)[0]
        assert moved.radius_px == pytest.approx(m.radius_px * q ** round(rungs), rel=1e-9)   # the nearest rung
    # a detector that fits no affine: the rung from the measured radius, its shape kept
    m3, a3 = scale.follow_scale(model, a, scale_px=4.0)
    assert m3.radius_px == pytest.approx(scale.ladder_rung_px(4.0)) and a3 is a
    cut = TargetModel("quadrant", 5.0, template=np.zeros((9, 9)))
    assert scale.follow_scale(cut, a * 0.5)[0] is cut


def test_scale_tracking_option_checked():
    assert resolve_options({}).scale_tracking == "auto"
    assert resolve_options({"scale_tracking": True}).scale_tracking is True
    assert resolve_options({"scale_tracking": False}).scale_tracking is False
    assert scale.switch_rule(False)[0] == math.inf
    assert scale.LADDER_RATIO ** scale.switch_rule("auto")[0] == pytest.approx(scale.AUTO_SWITCH_RATIO)
    with pytest.raises(MdhInputError, match="scale_tracking"):
        resolve_options({"scale_tracking": "yes"})


def test_shrinking_target_model_follows_and_tracks(shrinking, monkeypatch):
    """Started at the frame-0 radius, the adapting model tracks the target shrinking by 20 % at least
    as well as the fixed one (against the exact centres; measured RMS 0.0085 px adapting, 0.0090 px
    fixed), and its radius ends at the target's last size (measured: rungs 5.92, 5.63, 5.36, 5.10,
    4.86 px, the last for 4.80 px; the model moves only beyond SWITCH_RUNGS, and the affine fit's
    scale reads a few % off on this card)."""
    reader, uv, radius = shrinking
    radii = []                   # the model radius of every measurement (one target: no batched fits)
    real = loop.detect

    def spy(image, uv_px, model, *args, **kwargs):
        radii.append(model.radius_px)
        return real(image, uv_px, model, *args, **kwargs)

    monkeypatch.setattr(loop, "detect", spy)
    adapting = _track(reader, uv, RADIUS0_PX, True)
    monkeypatch.setattr(loop, "detect", real)
    fixed = _track(reader, uv, RADIUS0_PX, False)
    rms = [math.sqrt(np.mean(np.sum((tr - uv) ** 2, axis=1))) for tr in (adapting, fixed)]
    assert rms[0] < 0.015 and rms[0] <= rms[1] + 0.001, rms
    band = scale.LADDER_RATIO ** (scale.SWITCH_RUNGS + 1.0)     # switch band + the fit's ~2.5 % bias
    assert 1.0 / band < radii[-1] / radius[-1] < band, (radii[-1], radius[-1])
    assert len(set(radii)) >= 4                                 # 20 %: ~9 rungs, a switch every >= 1.5


def test_two_starting_radii_give_the_same_tracks(shrinking):
    """Radii 8 % apart (6.0 and 6.48 px, three rungs): with the ladder both runs move to the same rung
    at the seed and follow the same rungs after; the tracks then differ only by what the fits carry
    from their different starts: hence the 2e-3 px bound (measured max 1e-4 px). A fixed model's
    tracks differ by up to 0.004 px since the forward model fit (``[tracking] model_fit``,
    mdh_core.track.model_fit), and by more than 0.005 px without it (measured 0.0146 px): the case
    does tell."""
    reader, uv, _ = shrinking
    d_adapt = np.hypot(*(_track(reader, uv, RADIUS0_PX, True) - _track(reader, uv, 1.08 * RADIUS0_PX, True)).T)
    d_fixed = np.hypot(*(_track(reader, uv, RADIUS0_PX, False) - _track(reader, uv, 1.08 * RADIUS0_PX, False)).T)
    assert d_adapt.max() < 2e-3, d_adapt.max()
    assert d_fixed.max() < 5e-3, d_fixed.max()
    d_ic = np.hypot(*(_track(reader, uv, RADIUS0_PX, False, False)
                      - _track(reader, uv, 1.08 * RADIUS0_PX, False, False)).T)
    assert d_ic.max() > 5e-3 and d_ic.max() > 2.0 * d_fixed.max(), (d_ic.max(), d_fixed.max())


def test_auto_follows_large_changes_only(shrinking):
    """``scale_tracking = "auto"`` (the default) keeps the seed's model through the 20 % shrink (tracks
    equal to a fixed model's, bit for bit), and on a target growing 3x (4 -> 12 px over 80 frames)
    follows it. With the forward model fit a fixed model tracks that growth as well (measured RMS
    0.0067 px both); without it the fixed model is worse (0.0125 against 0.0089 px), which is what
    ``AUTO_SWITCH_RATIO`` was set for."""
    reader, uv, _ = shrinking
    np.testing.assert_array_equal(_track(reader, uv, RADIUS0_PX, "auto"), _track(reader, uv, RADIUS0_PX, False))
    reader, uv, radius = shrinking_sequence(4.0, -2.0, 80, 160)

    def rms(mode, model_fit=True):
        return math.sqrt(np.mean(np.sum((_track(reader, uv, 4.0, mode, model_fit) - uv) ** 2, axis=1)))
    fitted = {mode: rms(mode) for mode in ("auto", False)}
    assert fitted["auto"] < 0.0085 and fitted[False] < 0.0085, fitted
    ic = {mode: rms(mode, False) for mode in ("auto", False)}
    assert ic["auto"] < 0.85 * ic[False], ic
    assert fitted[False] < 0.85 * ic[False], (fitted, ic)
