"""The forward model fit of ``correlation_advanced`` (mdh_core.track.model_fit), issue 15.

References: targets rendered by ``targets.render_target`` with an exact PSF (area integration of
the blurred pattern) at known sub-pixel centres; the fine model against the template it refines;
the batched fit against the one-target reference (``polish_reference``), iterated to 1e-8 px.
Tolerances in px.
"""

import math

import numpy as np
import pytest

from mdh_core.track import detectors as D
from mdh_core.track import model_fit as MF
from mdh_core.track.detectors import TargetModel
from mdh_core.track.targets import render_target, tilt_affine

#: Model radii from this factor below to this above the target's: the spread of the fitted centre.
RADII = np.linspace(0.89, 1.15, 10)
#: With the model fit the centre moves by at most this over RADII (noiseless, blur 0.5-1.2 px;
#: measured 0.0015-0.0023 px), and lies within ACCURACY_PX RMS of the truth (measured 0.0003-0.0010).
SPREAD_PX = 0.004
ACCURACY_PX = 0.002
#: Without it (the inverse-compositional fit alone) the spread is at least this (measured
#: 0.019-0.029 px): the test can tell.
IC_SPREAD_MIN_PX = 0.012


def _image(r, c, blur, affine=None, noise=0.0, seed=0):
    img = render_target("quadrant", (64, 64), c, r, angle_deg=20, affine=affine, supersample=8,
                        blur_sigma_px=blur, black=0.05, white=0.9, dtype=np.float64)
    if noise:
        img = img + np.random.default_rng(seed).normal(0.0, noise, img.shape)
    return img


def _centres(img, c, r, affine=None):
    out = []
    for f in RADII:
        d = D.detect(img, (c[0] + 0.3, c[1] - 0.2), TargetModel("quadrant", float(r * f), angle_deg=20),
                     "correlation_advanced", 2.0, affine)
        assert d is not None
        out.append((d.u - c[0], d.v - c[1]))
    return np.array(out)


@pytest.mark.parametrize("r, blur", [(4.5, 0.5), (4.5, 0.8), (4.5, 1.2), (8.0, 0.8)])
def test_centre_does_not_follow_the_model_radius(r, blur, monkeypatch):
    rng = np.random.default_rng(int(10 * r + 10 * blur))
    spread, rms, spread_ic = [], [], []
    for _ in range(3):
        c = (30 + rng.random(), 31 + rng.random())
        img = _image(r, c, blur)
        e = _centres(img, c, r)
        spread.append(np.ptp(e, axis=0).max())
        rms.append(math.sqrt(np.mean(np.sum(e ** 2, axis=1))))
        monkeypatch.setattr(D, "MODEL_FIT", False)
        spread_ic.append(np.ptp(_centres(img, c, r), axis=0).max())
        monkeypatch.setattr(D, "MODEL_FIT", True)
    assert max(spread) < SPREAD_PX, spread
    assert max(rms) < ACCURACY_PX, rms
    assert max(spread_ic) > IC_SPREAD_MIN_PX, spread_ic


def test_tilted_target_on_a_small_card_with_noise():
    """A head-like target: 40 deg tilt, a card of 1.35 radii on a darker, sloping skin, 1 % noise:
    the centre moves by at most 0.004 px between model radii 2 % below and above the target's
    (measured 0.0013 max; the inverse-compositional fit alone 0.010)."""
    from mdh_core.track.targets import render_coverage

    rng = np.random.default_rng(4)
    aff = tilt_affine(40, 30)
    moved = []
    for k in range(6):
        c = (30 + rng.random(), 31 + rng.random())
        q = _image(4.5, c, 0.7, aff)
        cov = render_coverage("dot", (64, 64), c, 4.5 * 1.35, affine=aff, supersample=8, blur_sigma_px=0.7)
        yy, xx = np.mgrid[0:64, 0:64]
        img = cov * q + (1 - cov) * (0.45 + 0.004 * (xx - 32) + 0.002 * (yy - 32))
        img = img + rng.normal(0, 0.01, img.shape)
        e = []
        for f in (0.98, 1.02):
            d = D.detect(img, (c[0] + 0.2, c[1] - 0.2), TargetModel("quadrant", 4.5 * f, angle_deg=20),
                         "correlation_advanced", 2.0, aff)
            e.append((d.u, d.v))
        moved.append(math.hypot(e[0][0] - e[1][0], e[0][1] - e[1][1]))
    assert max(moved) < 0.004, moved


def test_fine_model_is_the_template_between_its_pixels():
    """At the template's own pixels the fine model (scale 1) equals the rendered template to 3e-3 of
    the contrast (measured 1.9e-3: the PSF and pixel footprint as one Gaussian against the
    template's exact box), point-symmetric about the centre to 1e-6."""
    for kind, r in (("quadrant", 5.0), ("dot", 7.3)):
        t = D.model_template(TargetModel(kind, r))
        h = t.shape[0] // 2
        table, n, c = MF.fine_model(kind, r, "dark", 0.0, MF.PSF_PX, h)[:3]
        yy, xx = np.mgrid[-h:h + 1, -h:h + 1]
        idx = ((yy * MF.FINE_SUPERSAMPLE + c).astype(int) * n + (xx * MF.FINE_SUPERSAMPLE + c).astype(int)).ravel()
        assert np.abs(table[0][idx].reshape(t.shape) - t).max() < 3e-3
        v = table[0].reshape(n, n)
        assert np.abs(v - v[::-1, ::-1]).max() < 1e-6


def _jobs(monkeypatch, smeared=False):
    """Fits of quadrants and dots (tilted, model radii off) as correlation_advanced hands them over;
    ``smeared``: quadrants smeared by 2-5 px (their fits also fit the scale, over the trusted ground)."""
    jobs = []
    real = MF.polish_many

    def spy(js, frac):
        jobs.extend(js)
        return real(js, frac)
    monkeypatch.setattr(MF, "polish_many", spy)
    rng = np.random.default_rng(7)
    for k in range(8):
        if smeared:
            b = (2.0 + 3.0 * rng.random(), 2.0 * rng.random() - 1.0)
            c = (30 + rng.random(), 31 + rng.random())
            model = TargetModel("quadrant", 5.0 * (0.95 + 0.1 * rng.random()), angle_deg=20)
            D.detect(_smeared(c, 5.0, b), (c[0] + 0.2, c[1] - 0.1), model, "correlation_advanced", 2.0, None, blur_px=b)
            continue
        kind = "dot" if k % 3 == 2 else "quadrant"
        r = 4.0 + 4.0 * rng.random()
        aff = tilt_affine(35 * rng.random(), 180 * rng.random())
        c = (30 + rng.random(), 31 + rng.random())
        img = render_target(kind, (64, 64), c, r, angle_deg=20, affine=aff, supersample=8, blur_sigma_px=0.8,
                            black=0.05, white=0.9, dtype=np.float64)
        D.detect(img, (c[0] + 0.2, c[1] - 0.1), TargetModel(kind, r * (0.95 + 0.1 * rng.random()), angle_deg=20),
                 "correlation_advanced", 2.0, aff)
    monkeypatch.setattr(MF, "polish_many", real)
    return jobs


@pytest.mark.parametrize("smeared", [False, True])
def test_batched_fit_equals_the_reference(smeared, monkeypatch):
    """polish_many (all targets together) against polish_reference (one target, written plainly,
    iterated to 1e-8 px) on the same pixels: within 1e-6 px; smeared targets with their scale."""
    jobs = _jobs(monkeypatch, smeared)
    assert len(jobs) == 8 and all(job.fit_scale == smeared for job in jobs)
    monkeypatch.setattr(MF, "POLISH_STEP_TOL_PX", 1e-8)
    monkeypatch.setattr(MF, "POLISH_MAX_ITER", 40)
    fast = MF.polish_many(jobs, D.LK_GRADIENT_FRACTION)
    for job, got in zip(jobs, fast):
        assert got is not None
        size = job.size
        pv, pu = np.mgrid[0:size, 0:size]

        def values(qu, qv, job=job):
            return job.src[job.base + qv * job.width + qu].astype(np.float64)
        ground = None if job.ground_radius is None else (job.ground_radius, job.blur_tpl_px)
        ref = MF.polish_reference(values, (pu.ravel(), pv.ravel()), job.centre_uv, job.affine, job.fine,
                                  job.half_px, D.LK_GRADIENT_FRACTION, ground, job.fit_scale)
        assert ref is not None
        assert math.hypot(got[0] - ref[0], got[1] - ref[1]) < 1e-6


def test_a_fit_does_not_depend_on_its_batch(monkeypatch):
    """A target's fit is the same bit for bit alone and among others, smeared (scale fitted) or not
    (parallel jobs split targets differently: tests/test_tracker.py::test_parallel_jobs_equal_serial)."""
    jobs = _jobs(monkeypatch) + _jobs(monkeypatch, smeared=True)
    together = MF.polish_many(jobs, D.LK_GRADIENT_FRACTION)
    for job, got in zip(jobs, together):
        alone = MF.polish_many([job], D.LK_GRADIENT_FRACTION)[0]
        assert alone[0] == got[0] and alone[1] == got[1]


def test_fit_that_cannot_be_made_keeps_the_inverse_compositional_result():
    """A window too small, a warp that is not invertible: None (the caller keeps its own fit)."""
    m = TargetModel("quadrant", 5.0)
    t = D.model_template(m)
    fine = MF.fine_model("quadrant", 5.0, "dark", 0.0, MF.PSF_PX, t.shape[0] // 2)
    src = np.zeros(9)
    job = MF.Job(src=src, base=0, width=3, size=3, centre_uv=(1.0, 1.0), affine=np.eye(2), fine=fine,
                 half_px=t.shape[0] // 2)
    singular = MF.Job(src=np.zeros(41 * 41), base=0, width=41, size=41, centre_uv=(20.0, 20.0),
                      affine=np.zeros((2, 2)), fine=fine, half_px=t.shape[0] // 2)
    assert MF.polish_many([job, singular], D.LK_GRADIENT_FRACTION) == [None, None]


def test_model_fit_option_checked_and_used():
    """``[tracking] model_fit``: a boolean, true by default; false tracks with the
    inverse-compositional fit alone (the tracks differ, by the bias the model fit removes)."""
    from frames_in_memory import InMemoryFrames

    from mdh_core.errors import MdhInputError
    from mdh_core.track.loop import track_camera
    from mdh_core.track.options import resolve_options

    assert resolve_options({}).model_fit is True
    assert resolve_options({"model_fit": False}).model_fit is False
    with pytest.raises(MdhInputError, match="model_fit"):
        resolve_options({"model_fit": "yes"})
    c = (40.37, 41.81)
    frames = [(_image(6.0, (c[0] + 0.1 * f, c[1]), 0.8) * 3000).astype(np.uint16) for f in range(4)]
    truth = np.array([(c[0] + 0.1 * f, c[1]) for f in range(4)])
    err = {}
    for fit in (True, False):
        tr = track_camera(InMemoryFrames(frames), {"T": (0, (c[0] + 0.4, c[1] - 0.3))}, "correlation_advanced",
                          {"workers": 1, "target_kind": "quadrant", "target_radius_px": 6.0, "model_fit": fit})
        err[fit] = np.abs(tr.uv_px - truth).max()
    assert D.MODEL_FIT is True                  # restored after the run
    assert err[True] < 0.002 < err[False], err


def _smeared(c, r, b, seed_angle=20.0, card=1.35, n_sub=32, psf=0.7, size=64):
    """A quadrant of radius ``r`` on a white card of ``card`` radii on a grey ground, moving uniformly
    by ``b`` px during the exposure centred on ``c``: the mean of ``n_sub`` exact renders along the
    path (``render_coverage``, independent of the blur model under test), then the PSF ``psf`` px."""
    import cv2
    from mdh_core.track.targets import render_coverage

    img = np.zeros((size, size))
    for k in range(n_sub):
        f = (k + 0.5) / n_sub - 0.5
        at = (c[0] + f * b[0], c[1] + f * b[1])
        card_cov = render_coverage("dot", (size, size), at, card * r, supersample=4)
        pattern = render_coverage("quadrant", (size, size), at, r, angle_deg=seed_angle, supersample=4)
        img += (0.45 + 0.45 * card_cov - 0.85 * pattern) / n_sub
    return cv2.GaussianBlur(img, (0, 0), psf)


def test_smeared_fine_model_is_the_moving_pattern_averaged():
    """The fine model smeared by ``b`` (template px) equals the mean of the unsmeared model rendered
    at 64 positions along the segment (an exact average, not the kernel): within 3e-3 of the
    contrast inside the table (measured 1.9e-3), and point-symmetric about its centre to 1e-6."""
    from mdh_core.track.targets import render_coverage

    r, h, b = 5.0, 12, (3.2, -1.1)
    table, n, c = MF.fine_model("quadrant", r, "dark", 20.0, MF.PSF_PX, h, smear_tpl_px=b)[:3]
    ss = MF.FINE_SUPERSAMPLE
    sigma = math.sqrt(MF.PSF_PX ** 2 + 1.0 / 12.0 - 1.0 / (12.0 * ss * ss))
    mean = np.zeros((n, n))
    for k in range(64):
        f = (k + 0.5) / 64 - 0.5
        mean += render_coverage("quadrant", (n, n), (c + f * b[0] * ss, c + f * b[1] * ss), r * ss, angle_deg=20.0,
                                supersample=1, blur_sigma_px=sigma * ss) / 64
    inner = np.s_[3 * ss:-3 * ss, 3 * ss:-3 * ss]
    v = table[0].reshape(n, n)
    assert np.abs((1.0 - mean)[inner] - v[inner]).max() < 3e-3
    assert np.abs(v - v[::-1, ::-1]).max() < 1e-6


#: A target smeared by up to 0.8 radii (below detectors.SMEAR_FIT_MAX_RADII), its warp held at the
#: model's size (the tracker's frozen warp, MOTION_BLUR_FREEZE_RADII) with model radii 6 % below to
#: 6 % above the target's: the centre is within this of the truth, RMS over 3 positions and 5 radii
#: (noiseless; measured 0.0042 / 0.0091 px for smears of 2.1 / 4.1 px), where the
#: inverse-compositional fit alone is at least SMEAR_IC_RATIO_MIN times as far off (measured
#: 0.0132 / 0.0182 px).
SMEAR_RMS_PX = 0.012
SMEAR_IC_RATIO_MIN = 1.5


@pytest.mark.parametrize("b", [(2.0, 0.5), (4.0, 1.0)])
def test_smeared_target_fitted_with_its_smear_and_scale(b, monkeypatch):
    rng = np.random.default_rng(3)
    err = {True: [], False: []}
    for _ in range(3):
        c = (30 + rng.random(), 31 + rng.random())
        img = _smeared(c, 5.0, b)
        for fit in (True, False):
            monkeypatch.setattr(D, "MODEL_FIT", fit)
            for f in np.linspace(0.94, 1.06, 5):
                d = D.detect(img, (c[0] + 0.2, c[1] - 0.2), TargetModel("quadrant", 5.0 * f, angle_deg=20),
                             "correlation_advanced", 2.0, None, blur_px=b)
                assert d is not None
                err[fit].append((d.u - c[0], d.v - c[1]))
    rms = {fit: math.sqrt(np.mean(np.sum(np.square(e), axis=1))) for fit, e in err.items()}
    assert rms[True] < SMEAR_RMS_PX, rms
    assert rms[False] > SMEAR_IC_RATIO_MIN * rms[True], rms


def test_long_smear_keeps_the_first_fit(monkeypatch):
    """A smear of SMEAR_FIT_MAX_RADII model radii or more is not model-fitted: the same centre with
    and without the model fit; just below it, a different one."""
    c, r = (30.4, 31.7), 5.0
    got = {}
    for length in (1.05 * D.SMEAR_FIT_MAX_RADII * r, 0.9 * D.SMEAR_FIT_MAX_RADII * r):
        b = (length, 0.0)
        img = _smeared(c, r, b)
        for fit in (True, False):
            monkeypatch.setattr(D, "MODEL_FIT", fit)
            d = D.detect(img, (c[0] + 0.2, c[1] - 0.2), TargetModel("quadrant", r, angle_deg=20),
                         "correlation_advanced", 2.0, None, blur_px=b)
            got[length, fit] = (d.u, d.v)
    long_, short = 1.05 * D.SMEAR_FIT_MAX_RADII * r, 0.9 * D.SMEAR_FIT_MAX_RADII * r
    assert got[long_, True] == got[long_, False]
    assert got[short, True] != got[short, False]


def _smeared_dot(c, r, b, polarity, n_sub=32, psf=0.7, size=64):
    """A dot of radius ``r`` (dark on a white card of 2 radii, or bright on a dark one) moving by ``b``
    px during the exposure: the mean of exact renders along the path, then the PSF."""
    import cv2
    from mdh_core.track.targets import render_coverage

    img = np.zeros((size, size))
    for k in range(n_sub):
        f = (k + 0.5) / n_sub - 0.5
        at = (c[0] + f * b[0], c[1] + f * b[1])
        card = render_coverage("dot", (size, size), at, 2.0 * r, supersample=4)
        dot = render_coverage("dot", (size, size), at, r, supersample=4)
        img += ((0.45 + 0.45 * card - 0.85 * dot) if polarity == "dark" else (0.2 + 0.1 * card + 0.6 * dot)) / n_sub
    return cv2.GaussianBlur(img, (0, 0), psf)


@pytest.mark.parametrize("polarity, r, b", [("dark", 5.0, (3.0, 1.0)), ("bright", 5.0, (1.5, 0.5)),
                                             ("dark", 9.0, (5.4, 2.7))])
def test_smeared_dot_fitted_with_its_smear(polarity, r, b, monkeypatch):
    """Dots smeared by 0.3-0.7 radii, model radii 5 % off, no warp given: within 0.004 px RMS of the
    truth with the model fit (measured 0.0007-0.0020), the first fit alone at least twice as far
    (measured 0.0047-0.0075)."""
    rng = np.random.default_rng(3)
    err = {True: [], False: []}
    for _ in range(3):
        c = (30 + rng.random(), 31 + rng.random())
        img = _smeared_dot(c, r, b, polarity)
        for fit in (True, False):
            monkeypatch.setattr(D, "MODEL_FIT", fit)
            for f in (0.95, 1.0, 1.05):
                d = D.detect(img, (c[0] + 0.2, c[1] - 0.2), TargetModel("dot", r * f, polarity=polarity),
                             "correlation_advanced", 2.0, None, blur_px=b)
                assert d is not None
                err[fit].append((d.u - c[0], d.v - c[1]))
    rms = {fit: math.sqrt(np.mean(np.sum(np.square(e), axis=1))) for fit, e in err.items()}
    assert rms[True] < 0.004, rms
    assert rms[False] > 2.0 * rms[True], rms
