"""Tests of mdh_core.track.targets (synthetic targets) and mdh_core.track.detectors (subpixel centres).

References: analytic pixel coverage and moments for the renderer; the exact centres the
renderer was given for the detectors; OpenCV cornerSubPix (started at the truth) as the
library baseline. Errors are in px unless a name says % of a pixel.
"""

import math

import cv2
import numpy as np
import pytest

from mdh_core.track.detectors import (ALGORITHMS, Detection, TargetModel, detect, detect_correlation_advanced,
                                make_template, model_template, template_size_px)
from mdh_core.errors import MdhInputError
from mdh_core.track.targets import add_sensor_noise, render_coverage, render_target, tilt_affine, view_matrix

SIZE = 81
BLACK, WHITE = 240.0, 3000.0                  # 12-bit levels, DN
NOISE = dict(noise_sigma=4.0, photon_e_per_dn=4.0)   # ~1 % of white: realistic high-speed sensor

#: RMS centre error bounds per algorithm and condition, px. The measured values
#: (docs/benchmarks_tracking.md) are 2-10x smaller, except for "clean": an unblurred,
#: axis-aligned quadrant is the worst case for every interpolating method (pixel locking:
#: correlation_advanced measures ~0.02 px RMS there, 0.005 px at other angles).
#: Correlation's parabola fit is the crude one (the paper quotes 50 % of a pixel for it).
RMS_BOUND_PX = {
    "correlation": {"clean": 0.20, "noisy": 0.20, "tilted": 0.25},
    "centre_of_gravity": {"clean": 0.03, "noisy": 0.03, "tilted": 0.03},
    "quadrant_symmetry": {"clean": 0.03, "noisy": 0.03, "tilted": 0.03},
    "correlation_advanced": {"clean": 0.025, "noisy": 0.02, "tilted": 0.015},
}


def _case(kind, condition, rng):
    """One random target image and its truth: (image uint16, centre (2,), M (2, 2), radius)."""
    r = float(rng.choice([8.0, 11.0, 14.0]))
    c = np.array([SIZE // 2 + rng.random(), SIZE // 2 + rng.random()])
    if condition == "clean":
        ang, aff, blur, noise = 0.0, None, 0.0, {}
    elif condition == "noisy":
        ang, aff, blur, noise = 0.0, None, 0.7, NOISE
    else:   # rotated and foreshortened (tilt up to 60 degrees), blurred and noised
        ang = float(rng.uniform(0, 360)) if kind == "quadrant" else 0.0
        aff, blur, noise = tilt_affine(rng.uniform(20, 60), rng.uniform(0, 180)), 0.7, NOISE
    img = render_target(kind, (SIZE, SIZE), c, r, angle_deg=ang, affine=aff, blur_sigma_px=blur,
                        black=BLACK, white=WHITE, dtype=np.uint16, rng=rng, **noise)
    return img, c, view_matrix(ang, aff), r


@pytest.fixture(scope="module")
def cases():
    rng = np.random.default_rng(7)
    return {(kind, cond): [_case(kind, cond, rng) for _ in range(12)]
            for kind in ("quadrant", "dot") for cond in ("clean", "noisy", "tilted")}


def _rms(errs):
    e = np.asarray(errs)
    return math.sqrt(float(np.mean(np.sum(e ** 2, axis=1))))


# ----------------------------------------------------------------------------- renderer

def test_quadrant_coverage_matches_analytic_near_the_cross():
    # Near the crossing (inside the disc) the black area of a pixel is a sum of rectangles.
    c = (20.37, 19.71)
    cov = render_coverage("quadrant", (41, 41), c, 15.0)
    k = np.arange(41)
    fu = np.clip(k + 0.5 - c[0], 0, 1)          # part of pixel u with x > 0
    fv = np.clip(k + 0.5 - c[1], 0, 1)
    ref = np.outer(fv, fu) + np.outer(1 - fv, 1 - fu)   # x*y > 0: bottom-right + top-left
    assert np.abs(cov[12:28, 12:28] - ref[12:28, 12:28]).max() < 0.02


def test_dot_area_and_moments_match_the_ellipse():
    c = np.array([40.23, 39.61])
    m = view_matrix(30.0, tilt_affine(50.0, 20.0))
    cov = render_coverage("dot", (81, 81), c, 12.0, affine=m).astype(np.float64)
    area = cov.sum()
    assert area == pytest.approx(math.pi * 144.0 * abs(np.linalg.det(m)), rel=1e-3)
    v, u = np.mgrid[:81, :81]
    d = np.stack([u - c[0], v - c[1]], axis=-1)
    centroid = (cov[..., None] * d).sum((0, 1)) / area
    assert np.abs(centroid).max() < 0.003
    second = np.einsum("ij,ija,ijb->ab", cov, d, d) / area
    # Disc of radius r: covariance r^2/4 I in the target plane -> r^2/4 M M^T; pixel box adds 1/12.
    expected = 144.0 / 4.0 * m @ m.T + np.eye(2) / 12.0
    assert np.allclose(second, expected, rtol=0.01, atol=0.01)


@pytest.mark.parametrize("kind", ["quadrant", "dot"])
def test_render_is_exactly_point_symmetric_about_its_centre(kind):
    # With 2c on the pixel grid the grid is symmetric about c: the image must be too.
    c = (30.5, 30.0)
    img = render_target(kind, (61, 61), c, 10.0, angle_deg=23.0, affine=tilt_affine(40, 70),
                        blur_sigma_px=0.7, dtype=np.float32)
    # u' = 61 - u (columns 1..60), v' = 60 - v (all rows)
    assert np.abs(img[:, 1:] - img[::-1, 1:][:, ::-1]).max() < 1e-5
    assert np.abs(img[:, 1:] - img[:, 1:][::-1]).max() > 0.1     # and it is not trivially symmetric


def test_quadrant_orientation_and_levels():
    img = render_target("quadrant", (41, 41), (20, 20), 10.0, dtype=np.uint8)
    assert img[24, 24] == 20 and img[16, 16] == 20          # x*y > 0: black
    assert img[16, 24] == 230 and img[24, 16] == 230        # other quadrants white
    assert img[20, 38] == 230                               # background white
    img90 = render_target("quadrant", (41, 41), (20, 20), 10.0, angle_deg=90, dtype=np.uint8)
    assert img90[16, 24] == 20 and img90[24, 24] == 230


def test_sensor_noise_statistics():
    rng = np.random.default_rng(3)
    flat = np.full((200, 200), 2000.0)
    img = add_sensor_noise(flat, read_noise_dn=4.0, photon_e_per_dn=4.0, dtype=np.uint16, rng=rng)
    expected_sd = math.sqrt(2000.0 / 4.0 + 16.0 + 1.0 / 12.0)   # shot + read + quantisation, DN
    assert img.astype(float).mean() == pytest.approx(2000.0, abs=0.5)
    assert img.astype(float).std() == pytest.approx(expected_sd, rel=0.03)


@pytest.mark.parametrize("kwargs", [dict(kind="star"), dict(radius_px=-1.0), dict(size_wh=(0, 10)),
                                    dict(affine=np.zeros((2, 2))), dict(dtype=np.int32)])
def test_render_rejects_bad_input(kwargs):
    args = dict(kind="dot", size_wh=(31, 31), centre_uv_px=(15, 15), radius_px=5.0)
    args.update(kwargs)
    with pytest.raises(MdhInputError):
        render_target(**args)


# ----------------------------------------------------------------------------- detectors

@pytest.mark.parametrize("algorithm", ALGORITHMS)
@pytest.mark.parametrize("kind", ["quadrant", "dot"])
@pytest.mark.parametrize("condition", ["clean", "noisy", "tilted"])
def test_centre_accuracy(cases, algorithm, kind, condition):
    rng = np.random.default_rng(11)
    errs = []
    for img, c, m, r in cases[(kind, condition)]:
        # A tracker's previous affine: within 5 degrees and 5 % of the truth.
        m_prev = view_matrix(rng.uniform(-5, 5)) @ m * rng.uniform(0.95, 1.05)
        guess = c + rng.uniform(-1.2, 1.2, 2)
        d = detect(img, guess, TargetModel(kind, r), algorithm, prev_affine=m_prev)
        assert d is not None, f"{algorithm} lost a {kind} target at {c}"
        assert 0.0 <= d.quality <= 1.0
        errs.append((d.u - c[0], d.v - c[1]))
    assert _rms(errs) < RMS_BOUND_PX[algorithm][condition]


def test_correlation_advanced_beats_corner_subpix_started_at_truth(cases):
    ours, ocv = [], []
    for img, c, m, r in cases[("quadrant", "tilted")] + cases[("quadrant", "noisy")]:
        d = detect(img, c + 0.8, TargetModel("quadrant", r), "correlation_advanced", prev_affine=m)
        ours.append((d.u - c[0], d.v - c[1]))
        w = int(np.clip(math.floor(0.55 * r * np.linalg.svd(m, compute_uv=False)[1]), 2, 5))
        crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 100, 1e-4)
        p = cv2.cornerSubPix(img.astype(np.float32), np.array([[c]], np.float32), (w, w), (-1, -1), crit)
        ocv.append(tuple(p[0, 0] - c))
    assert _rms(ours) < 0.5 * _rms(ocv)


@pytest.mark.parametrize("kind", ["quadrant", "dot"])
def test_correlation_advanced_fits_the_local_affine(cases, kind):
    for img, c, m, r in cases[(kind, "tilted")]:
        start = view_matrix(8.0) @ m * 1.08 if kind == "quadrant" else m * 1.08
        d = detect_correlation_advanced(img, c + 0.5, TargetModel(kind, r), prev_affine=start)
        if kind == "quadrant":
            # The blur is isotropic in the image, not in the warped template: the fitted
            # scale absorbs part of it, so the affine is good to a few % (prediction only).
            assert np.linalg.norm(d.affine - m) / np.linalg.norm(m) < 0.1
        else:   # a dot's rotation is not observable: compare A A^T (its ellipse)
            assert np.allclose(d.affine @ d.affine.T, m @ m.T, rtol=0.1, atol=0.05)


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_guess_2p5_px_off_converges(algorithm):
    rng = np.random.default_rng(5)
    for k in range(6):
        kind = ("quadrant", "dot")[k % 2]
        img, c, m, r = _case(kind, "tilted", rng)
        ang = rng.uniform(0, 2 * math.pi)
        d = detect(img, c + 2.5 * np.array([math.cos(ang), math.sin(ang)]), TargetModel(kind, r), algorithm,
                   prev_affine=m)
        assert d is not None
        assert math.hypot(d.u - c[0], d.v - c[1]) < (0.4 if algorithm == "correlation" else 0.05)


@pytest.mark.parametrize("algorithm", ALGORITHMS)
@pytest.mark.parametrize("uv", [(4.0, 40.0), (40.0, 78.5), (-3.0, 40.0), (500.0, 10.0)])
def test_target_at_or_beyond_the_border_gives_none(algorithm, uv):
    img = render_target("quadrant", (SIZE, SIZE), (min(max(uv[0], 0), 80), min(max(uv[1], 0), 80)), 10.0,
                        dtype=np.uint8)
    assert detect(img, uv, TargetModel("quadrant", 10.0), algorithm) is None


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_flat_or_noise_image_gives_none_or_low_quality(algorithm):
    rng = np.random.default_rng(2)
    flat = np.full((SIZE, SIZE), 1000, np.uint16)
    assert detect(flat, (40, 40), TargetModel("quadrant", 10.0), algorithm) is None
    noise = rng.integers(0, 4096, (SIZE, SIZE)).astype(np.uint16)
    d = detect(noise, (40, 40), TargetModel("quadrant", 10.0), algorithm)
    assert d is None or d.quality < 0.5


def _card_on_dark_background(rng, edge_radii=1.5, r=6.0):
    """A quadrant target whose white card ends ``edge_radii`` radii from its centre on one
    side, dark beyond (a card against the black car interior); exact centre and a guess."""
    c = np.array([40.0, 40.0]) + rng.uniform(-0.5, 0.5, 2)
    img = render_target("quadrant", (80, 80), c, r, blur_sigma_px=0.7, black=20, white=220,
                        dtype=np.float32, angle_deg=rng.uniform(-10, 10))
    yy, xx = np.mgrid[0:80, 0:80]
    beyond = [xx - c[0], c[0] - xx, yy - c[1], c[1] - yy][rng.integers(4)]
    img[beyond > edge_radii * r] = 10.0
    return img, c, c + rng.uniform(-3, 3, 2)


def test_correlation_advanced_next_to_a_dark_background(monkeypatch):
    """The coarse search with the whole square template loses some targets whose card ends
    half a radius outside the disc; the retry over the disc only finds every one of them."""
    from mdh_core.track import detectors

    model = TargetModel("quadrant", 6.0)

    def run():
        rng = np.random.default_rng(1)
        found, errs = 0, []
        for _ in range(200):
            img, c, guess = _card_on_dark_background(rng)
            d = detect_correlation_advanced(img, guess, model, search_radius_px=4.0)
            if d is not None:
                found += 1
                errs.append(math.hypot(d.u - c[0], d.v - c[1]))
        return found, np.sqrt(np.mean(np.square(errs)))

    found, rms = run()
    assert found == 200 and rms < 0.02                      # px
    monkeypatch.setattr(detectors, "affine_disc_mask", lambda *a: None)   # no masked retry
    found_unmasked, _ = run()
    assert found_unmasked < 200                             # the case the retry exists for


def test_quality_is_near_one_for_a_clean_match(cases):
    img, c, m, r = cases[("quadrant", "noisy")][0]
    for alg in ALGORITHMS:
        d = detect(img, c + 0.3, TargetModel("quadrant", r), alg)
        assert d.quality > 0.9, alg


@pytest.mark.parametrize("dtype", [np.uint8, np.float32, np.float64])
def test_dtypes_give_the_same_centre(dtype):
    c = (40.37, 39.82)
    img16 = render_target("quadrant", (SIZE, SIZE), c, 10.0, blur_sigma_px=0.7, black=BLACK, white=WHITE,
                          dtype=np.uint16)
    other = render_target("quadrant", (SIZE, SIZE), c, 10.0, blur_sigma_px=0.7, dtype=dtype)
    model = TargetModel("quadrant", 10.0)
    for alg in ALGORITHMS:
        a, b = detect(img16, (40, 40), model, alg), detect(other, (40, 40), model, alg)
        tol = 0.01 if dtype == np.uint8 and alg != "correlation" else 0.003
        if alg == "correlation":
            tol = 0.05
        assert math.hypot(a.u - b.u, a.v - b.v) < tol, alg


# ----------------------------------------------------------------------------- templates

def test_make_template_at_integer_position_is_the_slice():
    rng = np.random.default_rng(0)
    img = rng.integers(0, 4096, (50, 60)).astype(np.uint16)
    t = make_template(img, (30, 20), 11)
    assert t.dtype == np.float32
    assert np.allclose(t, img[15:26, 25:36].astype(np.float32), atol=1e-3)


def test_make_template_at_subpixel_position_matches_a_centred_render():
    c = (40.31, 39.77)
    img = render_target("quadrant", (SIZE, SIZE), c, 10.0, angle_deg=15, blur_sigma_px=1.0, dtype=np.float32)
    s = template_size_px(10.0)
    ref = render_target("quadrant", (s, s), (s // 2, s // 2), 10.0, angle_deg=15, blur_sigma_px=1.0,
                        dtype=np.float32)
    t = make_template(img, c, s)
    assert np.abs(t - ref).max() < 0.03                      # of a contrast of 1 (bicubic error)
    assert np.abs(t - ref).mean() < 0.003


def test_cut_template_tracks_a_moved_rotated_target_exactly():
    rng = np.random.default_rng(4)
    m0 = tilt_affine(30, 10)
    c0 = np.array([40.42, 40.13])
    frame0 = render_target("quadrant", (SIZE, SIZE), c0, 12.0, affine=m0, blur_sigma_px=0.7, black=BLACK,
                           white=WHITE, dtype=np.uint16, rng=rng, **NOISE)
    model = TargetModel("quadrant", 12.0, template=make_template(frame0, c0, template_size_px(12.0)))
    errs = []
    for k in range(8):
        c = c0 + rng.uniform(-1, 1, 2)
        m = view_matrix(rng.uniform(-12, 12)) @ m0
        img = render_target("quadrant", (SIZE, SIZE), c, 12.0, angle_deg=0, affine=m, blur_sigma_px=0.7,
                            black=BLACK, white=WHITE, dtype=np.uint16, rng=rng, **NOISE)
        d = detect(img, c + 0.6, model, "correlation_advanced")
        errs.append((d.u - c[0], d.v - c[1]))
        # the fitted affine is the motion relative to the template's pose
        assert np.linalg.norm(d.affine - m @ np.linalg.inv(m0)) < 0.05
    assert _rms(errs) < 0.025


def test_model_template_is_centred_and_read_only():
    t = model_template(TargetModel("dot", 9.0))
    assert t.shape == (template_size_px(9.0),) * 2 and t.shape[0] % 2 == 1
    v, u = np.mgrid[:t.shape[0], :t.shape[1]]
    w = 1.0 - t
    h = t.shape[0] // 2
    assert abs((w * u).sum() / w.sum() - h) < 1e-3 and abs((w * v).sum() / w.sum() - h) < 1e-3
    with pytest.raises(ValueError):
        t[0, 0] = 5.0


# ----------------------------------------------------------------------------- API

def test_target_model_and_detection_api():
    src = np.zeros((11, 11), np.uint8)
    m = TargetModel("quadrant", 5.0, template=src)
    src[0, 0] = 99
    assert m.template[0, 0] == 0 and m.template.dtype == np.float32 and not m.template.flags.writeable
    assert TargetModel("dot", 5.0) == TargetModel("dot", 5.0)
    d = Detection(1.0, 2.0, 0.5)
    assert d.affine is None


@pytest.mark.parametrize("kwargs", [dict(kind="cross"), dict(radius_px=0.5), dict(radius_px=float("nan")),
                                    dict(polarity="grey"), dict(template=np.zeros((10, 10))),
                                    dict(template=np.zeros((9, 11))), dict(template=np.full((9, 9), np.nan))])
def test_target_model_rejects_bad_input(kwargs):
    args = dict(kind="dot", radius_px=8.0)
    args.update(kwargs)
    with pytest.raises(MdhInputError):
        TargetModel(**args)


@pytest.mark.parametrize("call", [
    lambda img, m: detect(img, (40, 40), m, "mxt"),
    lambda img, m: detect(img, (np.nan, 40), m, "correlation"),
    lambda img, m: detect(img[None], (40, 40), m, "correlation"),
    lambda img, m: detect(img, (40, 40), "quadrant", "correlation"),
    lambda img, m: detect(img, (40, 40), m, "correlation", search_radius_px=0),
    lambda img, m: detect(img, (40, 40), m, "correlation_advanced", prev_affine=np.zeros((2, 2))),
    lambda img, m: make_template(img, (40, 40), 10),
    lambda img, m: make_template(img, (2, 40), 11),
])
def test_detect_rejects_bad_input(call):
    img = render_target("quadrant", (SIZE, SIZE), (40, 40), 10.0)
    with pytest.raises(MdhInputError):
        call(img, TargetModel("quadrant", 10.0))


#: A target near the border is measured this close to its true centre, px (as far from the border).
NEAR_BORDER_TOL_PX = 0.05


@pytest.mark.parametrize("algorithm", ["correlation", "correlation_advanced"])
@pytest.mark.parametrize("side", ["left", "right", "top", "bottom"])
def test_template_inside_but_search_window_past_the_border_is_measured(algorithm, side):
    # Blender sled_6dof C01: radius 11 px, 19 px from the border. The template (half size 16 px)
    # lies inside the image, the search window (+ search radius) and correlation_advanced's fit
    # window (+ affine slack) do not: they are completed by repeating the edge.
    r, gap = 11.0, 19.3
    c = {"left": (gap, 40.4), "right": (SIZE - 1 - gap, 40.4), "top": (40.4, gap), "bottom": (40.4, SIZE - 1 - gap)}[side]
    img = render_target("quadrant", (SIZE, SIZE), c, r, angle_deg=10.0, blur_sigma_px=0.7, black=30, white=220,
                        dtype=np.float32)
    d = detect(img, (c[0] + 0.8, c[1] - 0.6), TargetModel("quadrant", r, angle_deg=10.0), algorithm,
               search_radius_px=2.5)
    assert d is not None
    tol = NEAR_BORDER_TOL_PX if algorithm == "correlation_advanced" else 0.4
    assert math.hypot(d.u - c[0], d.v - c[1]) < tol


@pytest.mark.parametrize("side", ["left", "right", "top", "bottom"])
def test_quadrant_symmetry_fits_from_the_guess_where_the_coarse_window_leaves_the_image(side):
    # Blender far_side cam_side C11: radius 10.9 px, ~23 px from the border; the coarse search's
    # window (disc + twice the search radius) leaves the image, the fit's own window does not
    # (before: None, the target lost from frame 2 on)
    r, gap, search = 10.9, 22.4, 3.0
    c = {"left": (gap, 40.4), "right": (SIZE - 1 - gap, 40.4), "top": (40.4, gap), "bottom": (40.4, SIZE - 1 - gap)}[side]
    img = render_target("quadrant", (SIZE, SIZE), c, r, angle_deg=10.0, blur_sigma_px=0.7, black=30, white=220,
                        dtype=np.float32)
    d = detect(img, (c[0] + 0.8, c[1] - 0.6), TargetModel("quadrant", r, angle_deg=10.0), "quadrant_symmetry",
               search_radius_px=search)
    assert d is not None
    assert math.hypot(d.u - c[0], d.v - c[1]) < NEAR_BORDER_TOL_PX
    # closer still, the fit's own window leaves the image too: None
    c2 = (SIZE - 1 - 15.0, 40.4)
    img2 = render_target("quadrant", (SIZE, SIZE), c2, r, angle_deg=10.0, blur_sigma_px=0.7, black=30, white=220,
                         dtype=np.float32)
    assert detect(img2, c2, TargetModel("quadrant", r, angle_deg=10.0), "quadrant_symmetry",
                  search_radius_px=search) is None


def test_bilinear_flat_matches_scipy_linear_interpolation():
    """The fit's hand-written bilinear sampler (one gather from the raveled window) against
    scipy.ndimage.map_coordinates(order=1) at random subpixel positions: equal to 1e-9 DN."""
    from scipy.ndimage import map_coordinates

    from mdh_core.track.detectors import _bilinear_flat

    rng = np.random.default_rng(3)
    win = rng.uniform(0, 4095, (23, 31))
    pos = np.vstack([rng.uniform(0, 31 - 1 - 1e-9, 500), rng.uniform(0, 23 - 1 - 1e-9, 500)])  # (u, v)
    got = _bilinear_flat(win.ravel(), win.shape[1], pos)
    ref = map_coordinates(win, pos[::-1], order=1)
    assert np.max(np.abs(got - ref)) < 1e-9
    # integer positions give the pixels themselves
    iu, iv = np.array([0, 5, 29]), np.array([0, 7, 21])
    assert np.array_equal(_bilinear_flat(win.ravel(), win.shape[1], np.vstack([iu, iv]).astype(float)), win[iv, iu])


@pytest.mark.parametrize("max_iter", [20, 2])
def test_correlation_advanced_many_equals_one_call_per_target(monkeypatch, max_iter):
    """The batched fits of one frame (the tracker's steady targets) against one
    detect_correlation_advanced per target: the same centres to 1e-9 px, qualities to 1e-12, the
    same failures (a target at the image edge), also when the iterations run out (max_iter=2);
    and the centres of the targets fitted without a blur against the rendered truth (0.05 px;
    the others are fitted with a smeared template, to exercise that path, on sharp targets)."""
    from mdh_core.track import detectors as D

    monkeypatch.setattr(D, "LK_MAX_ITER", max_iter)
    rng = np.random.default_rng(11)
    tiles, truths, models, affines, blurs = [], [], [], [], []
    specs = [("quadrant", 8.0, 20.0, None), ("dot", 11.0, 0.0, None), ("quadrant", 6.0, 65.0, (2.5, -1.0)),
             ("dot", 7.0, 0.0, (0.0, 1.5)), ("quadrant", 9.0, 10.0, None)]
    for n, (kind, r, ang, blur) in enumerate(specs):
        aff = tilt_affine(35.0, 40.0 * n) if n % 2 else None
        c = np.array([40.0 + rng.random(), 40.0 + rng.random()])
        tiles.append(render_target(kind, (80, 80), c, r, angle_deg=ang, affine=aff, blur_sigma_px=0.7,
                                   black=BLACK, white=WHITE, dtype=np.uint16, rng=rng, **NOISE))
        truths.append(c + (80.0 * n, 0.0))
        models.append(TargetModel(kind, r, angle_deg=ang))
        affines.append(view_matrix(0.0, aff))      # the model's template holds the rotation
        blurs.append(blur)
    img = np.hstack(tiles)
    guesses = [(float(t[0]) + 0.3, float(t[1]) - 0.2) for t in truths]
    # a target whose window leaves the image: None both ways
    guesses.append((2.0, 40.0))
    models.append(TargetModel("quadrant", 8.0))
    affines.append(None)
    blurs.append(None)
    many = D.detect_correlation_advanced_many(img, guesses, models, 0.9, affines, blurs)
    one = [D.detect_correlation_advanced(img, g, m, 0.9, a, b) for g, m, a, b in zip(guesses, models, affines, blurs)]
    assert [d is None for d in many] == [d is None for d in one]
    assert many[-1] is None and all(d is not None for d in many[:-1]), [d is None for d in many]
    for a, b in zip(many[:-1], one[:-1]):
        assert abs(a.u - b.u) < 1e-9 and abs(a.v - b.v) < 1e-9
        assert abs(a.quality - b.quality) < 1e-12
        assert np.max(np.abs(a.affine - b.affine)) < 1e-9
    if max_iter == 20:
        err = [math.hypot(d.u - t[0], d.v - t[1]) for d, t, b in zip(many, truths, blurs) if b is None]
        assert max(err) < 0.05, err


@pytest.mark.parametrize("max_iter", [20, 3])
def test_correlation_advanced_many_in_place_equals_cut_windows(monkeypatch, max_iter):
    """The batched fits sample a uint16 / uint8 frame in place (no window cut from it); reference:
    the same call on the frame as float64 (not exact in float32, so every window is cut and
    converted, the way one call per target reads it). Bit for bit the same detections, failures
    and affines, with targets inside, one whose window is padded over the border (edge pixels
    repeated, cut on both paths), one out of reach (None), fits that end at different iterations
    (max_iter=3) and a non-contiguous view of the frame."""
    from mdh_core.track import detectors as D

    monkeypatch.setattr(D, "LK_MAX_ITER", max_iter)
    paths = []                  # (sample source dtype, fits) of each batch

    def spy(src, running, out, srcs, width=None, _run=D._lk_iterate):
        paths.append((src.dtype, len(running)))
        return _run(src, running, out, srcs, width)
    monkeypatch.setattr(D, "_lk_iterate", spy)
    rng = np.random.default_rng(5)
    size = (300, 120)
    img = np.full((size[1], size[0]), WHITE, np.float64)
    truths, models, affines = [], [], []
    for n, (kind, r, c) in enumerate([("quadrant", 8.0, (60.3, 60.6)), ("dot", 9.0, (150.7, 58.2)),
                                      ("quadrant", 6.0, (240.1, 61.9)), ("quadrant", 8.0, (16.4, 30.2))]):
        aff = tilt_affine(30.0, 50.0 * n) if n % 2 else None
        img = np.minimum(img, render_target(kind, size, c, r, affine=aff, blur_sigma_px=0.7, black=BLACK,
                                            white=WHITE, dtype=np.float64))
        truths.append(c)
        models.append(TargetModel(kind, r))
        affines.append(view_matrix(0.0, aff))
    frame16 = np.clip(np.round(img + rng.normal(0.0, 20.0, img.shape)), 0, 4095).astype(np.uint16)
    guesses = [(c[0] + 0.4, c[1] - 0.3) for c in truths] + [(3.0, 60.0)]
    models.append(TargetModel("quadrant", 8.0))
    affines.append(None)
    for frame in (frame16, (frame16 >> 4).astype(np.uint8)):
        paths.clear()
        got = D.detect_correlation_advanced_many(frame, guesses, models, 0.9, affines)
        # three fits sampled in place, the one over the border from its cut window
        assert paths == [(frame.dtype, 3), (np.float64, 1)], paths
        want = D.detect_correlation_advanced_many(frame.astype(np.float64), guesses, models, 0.9, affines)
        view = np.zeros((frame.shape[0], frame.shape[1] + 7), frame.dtype)
        view[:, 3:-4] = frame
        strided = D.detect_correlation_advanced_many(view[:, 3:-4], guesses, models, 0.9, affines)
        assert [d is None for d in want] == [False] * 4 + [True]
        for a, b, c in zip(got[:4], want[:4], strided[:4]):
            assert (a.u, a.v, a.quality) == (b.u, b.v, b.quality) == (c.u, c.v, c.quality)
            assert np.array_equal(a.affine, b.affine) and np.array_equal(a.affine, c.affine)
        assert got[4] is None and strided[4] is None
        if max_iter == 20:      # and the fits find the targets (the uint8 frame: coarser values)
            assert max(math.hypot(d.u - t[0], d.v - t[1]) for d, t in zip(got, truths)) < 0.05


@pytest.mark.parametrize("tilt_deg", [40.0, 60.0])
def test_quadrant_symmetry_elliptic_window_beside_a_dark_edge(tilt_deg):
    """A tilted head target beside the head's silhouette (a dark half-plane 1.5 px past its narrow
    axis): the symmetry window seen through the target's affine stays on the target.

    Reference: the exact centre given to the renderer. With the round window (no affine) the dark
    edge inside the window pulls the centre of symmetry off by > 0.5 px or loses the target.
    """
    from mdh_core.track.detectors import SYM_ELLIPSE_MIN_RATIO
    assert math.cos(math.radians(tilt_deg)) < SYM_ELLIPSE_MIN_RATIO
    r, size = 5.0, 41
    A = tilt_affine(tilt_deg, 30.0)
    U, sv, _ = np.linalg.svd(A)
    errs_round, errs_ell = [], []
    for k in range(6):
        rng = np.random.default_rng(k)
        c = np.array([20.0 + rng.random(), 20.0 + rng.random()])
        img = render_target("quadrant", (size, size), c, r, angle_deg=10.0, affine=A, black=300.0, white=2500.0,
                            dtype=np.float32, blur_sigma_px=0.6)
        yy, xx = np.mgrid[0:size, 0:size]
        across = (xx - c[0]) * U[0, 1] + (yy - c[1]) * U[1, 1]          # along the narrow axis, px
        img = np.where(across > r * sv[1] + 1.5, 80.0, img).astype(np.float32)
        guess = (c[0] + 0.4, c[1] - 0.3)
        model = TargetModel("quadrant", r, polarity="dark")
        for aff, errs in ((None, errs_round), (A, errs_ell)):
            d = detect(img, guess, model, "quadrant_symmetry", 3.0, aff)
            errs.append(math.inf if d is None else math.hypot(d.u - c[0], d.v - c[1]))
    assert max(errs_ell) < 0.15
    assert max(errs_round) > 0.5      # the failure the elliptic window removes
