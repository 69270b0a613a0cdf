"""Final least-squares fit of a rendered target model over the image's own pixels.

``correlation_advanced``'s inverse-compositional fit (:mod:`mdh_core.track.detectors`) samples the
*image* at the template's pixel positions seen through the warp, by bilinear interpolation. That
interpolation is not symmetric about a sub-pixel centre, so the fitted centre carries a bias that
depends on where the template's samples fall between the image pixels: on the target's sub-pixel
phase and on the model radius (the warp's scale). On an isolated, noiseless 4.5 px quadrant
rendered with an exact PSF (``scripts``-free check in ``tests/test_model_fit.py``), model radii
from 0.89 to 1.15 of the target's moved the inverse-compositional centre by up to 0.025 px, and a
cubic interpolator or a blurred window cut it only to ~0.015 px.

Here the roles are swapped (forward-additive Gauss-Newton, Lucas & Kanade 1981): the image is read
at its pixel centres, exactly, and the *model* is evaluated at each pixel's position in template
coordinates, ``I(p) ~ gain * M(A^-1 (p - c)) + bias``, from a copy of the model rendered
:data:`FINE_SUPERSAMPLE` times finer than the template (:func:`fine_model`), whose bilinear
interpolation is exact to ~1e-3 of the contrast. The fit starts from the inverse-compositional
result (a few hundredths of a px off) and fits the centre, gain and bias with that fit's 2x2 warp
held: for a point-symmetric pattern the centre does not couple to the symmetric error of the warp
(the spread over model radii is the same fitting the warp too, tests/test_model_fit.py), and it
costs half as much. On an isolated, noiseless 4.5 px quadrant with an exact PSF the spread over
model radii 0.89-1.15 falls from 0.025 to 0.0016 px and the error from 0.008 to 0.0005 px RMS.

The model's PSF and pixel footprint are in *image* px (:data:`PSF_PX`, seen through the warp's
scale), so the model compared with the image does not depend on the radius the model started
from. The pixels fitted are fixed at the start: those whose position in template coordinates lies
on the template with a model gradient above ``LK_GRADIENT_FRACTION`` of its largest (all of them,
no holes), weighted from 0 at that threshold up (:data:`POLISH_WEIGHT_RAMP`) so that a pixel
enters the fit smoothly.

A motion-smeared target (``detectors.motion_blur_template``) is fitted with its model smeared the
same way (:func:`fine_model`'s ``smear_tpl_px``), over the template pixels that saw its ground all
through the exposure, and with the scale of its warp fitted too (:attr:`Job.fit_scale`): the
tracker holds a strongly smeared target's warp from before the smear, and on the onboard Blender
renders that warp was up to 20 % off the target's size. On an isolated quadrant smeared by 2-4 px,
with model radii 6 % off and the warp held at the model's size, the error falls from 0.013-0.018
to 0.004-0.009 px RMS (tests/test_model_fit.py); on the onboard renders the minima's error
against the truth fell by up to 0.66 mm (docs/validation.md).

Hand-written: OpenCV's ``findTransformECC`` fits a warp the same way but samples the image
(``remap``, positions quantised to 1/32 px), and no library fits a model over image pixels.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass

import cv2
import numpy as np

from mdh_core.track.targets import motion_blur_kernel, render_coverage

#: The fine model has this many samples per template px along each axis (odd: a template pixel's
#: footprint is a whole number of fine samples centred on it).
FINE_SUPERSAMPLE = 5
#: The model's scale (image px per template px) is rounded to this geometric step for its cache
#: (dimensionless): 2 %, a blur at most 1 % off (the PSF is symmetric: its error does not move the centre).
SCALE_STEP = 1.02
#: The image's PSF the model assumes, sigma in image px (``detectors.TEMPLATE_BLUR_PX``'s value, which
#: there is in template px).
PSF_PX = 0.7
#: Gauss-Newton iterations at most, and the centre step below which the fit stops, px.
POLISH_MAX_ITER = 6
POLISH_STEP_TOL_PX = 1e-4
#: The fit is discarded (the inverse-compositional result kept) if it moves the centre by more than
#: this from its start, px: the start is within a few hundredths of a px of the fixed point.
POLISH_MAX_SHIFT_PX = 0.5
#: Marquardt damping of the normal matrix (dimensionless, as ``detectors.LK_DAMPING``).
POLISH_DAMPING = 1e-6
#: A pixel's weight rises linearly from 0 at the gradient threshold (``grad_fraction`` of the largest)
#: to 1 at this much above it (fraction of the largest gradient).
POLISH_WEIGHT_RAMP = 0.1
#: Fewer usable pixels than this: no polish.
POLISH_MIN_PIXELS = 12

#: The fine tables live side by side in one array (per process), so that one ``take`` samples
#: the tables of every target of a frame: this many samples (float32, 4 rows: 64 MB).
ARENA_SAMPLES = 4_000_000

#: The unsmeared fine coverages are kept (up to this many bytes) for the smeared models built from
#: them: a smeared target's smear changes every frame, and rendering the pattern is 3/4 of the cost.
COVERAGE_CACHE_BYTES = 32_000_000

_FINE: "OrderedDict[tuple, tuple]" = OrderedDict()
_COVERAGE: "OrderedDict[tuple, np.ndarray]" = OrderedDict()
_ARENA = {"array": None, "used": 0}


def _place(size):
    """Room for ``size`` samples: ``(arena, offset)``. A full arena is replaced by a new one and the
    cache emptied (tables handed out before stay valid: they keep the old array alive); a table
    larger than a quarter of an arena gets an array of its own."""
    if size > ARENA_SAMPLES // 4:
        return np.empty((4, size), np.float32), 0
    arr = _ARENA["array"]
    if arr is None or _ARENA["used"] + size > ARENA_SAMPLES:
        arr = _ARENA["array"] = np.empty((4, ARENA_SAMPLES), np.float32)
        _ARENA["used"] = 0
        _FINE.clear()
    offset = _ARENA["used"]
    _ARENA["used"] += size
    return arr, offset


def scale_bin(scale: float) -> float:
    """``scale`` (image px per template px) rounded to the geometric grid :data:`SCALE_STEP`."""
    return SCALE_STEP ** round(math.log(max(float(scale), 1e-6)) / math.log(SCALE_STEP))


def fine_model(kind, radius_px, polarity, angle_deg, psf_px, half_px, scale=1.0, smear_tpl_px=None):
    """The model of a target seen at ``scale`` image px per template px, sampled
    :data:`FINE_SUPERSAMPLE` times finer than the template (cached).

    The pattern (in template px) is blurred by the image's own PSF ``psf_px`` and pixel footprint
    (1 image px), both in *image* px: a Gaussian of ``sqrt(psf_px^2 + 1/12) / scale`` template px
    (a pixel's box has the variance 1/12 px^2). So the model the image is compared with is the same
    in the image whatever model radius it started from (the radius only sets ``scale``; the
    template's own blur and pixel integration are in template px, which a model 4 % off the
    target's size carries into the image as a 4 % different blur).

    Parameters
    ----------
    kind, radius_px, polarity, angle_deg
        As :class:`mdh_core.track.detectors.TargetModel` (template px).
    psf_px : float
        The PSF sigma, image px.
    half_px : int
        Half size of the template, template px: the fine grid covers ``[-half_px - 1, half_px + 1]``.
    scale : float
        Image px per template px (:func:`scale_bin` of the fit's ``sqrt(det A)``).
    smear_tpl_px : (float, float), optional
        The target's displacement during the exposure, template px: the pattern is smeared along
        it (``targets.motion_blur_kernel``, sampled on the fine grid) after its PSF.

    Returns
    -------
    table : ndarray, shape (4, n * n), float32
        Value (black 0, white 1; reversed for ``polarity="bright"``), its gradient along x and y
        (per template px) and the gradient's magnitude at fine sample ``(row, col)``, raveled
        row-major.
    n : int
        Fine samples per row.
    centre : float
        Fine index of the template's centre (the pattern's centre) along each axis.
    gradient_max : float
        The largest gradient magnitude of the table, per template px.
    arena, offset
        ``table`` is ``arena[:, offset:offset + n * n]`` (:func:`_place`).
    """
    smear = (0.0, 0.0) if smear_tpl_px is None else (float(smear_tpl_px[0]), float(smear_tpl_px[1]))
    key = (kind, float(radius_px), polarity, float(angle_deg), float(psf_px), int(half_px), float(scale), smear)
    hit = _FINE.get(key)
    if hit is not None:
        _FINE.move_to_end(key)
        return hit
    ss = FINE_SUPERSAMPLE
    reach = int(half_px) + 2
    n = 2 * reach * ss + 1
    c = reach * ss
    # PSF and pixel footprint in template px, less the box of the fine cells render_coverage integrates
    sigma_tpl = math.sqrt(max((psf_px ** 2 + 1.0 / 12.0) / scale ** 2 - 1.0 / (12.0 * ss * ss), 1e-6))
    cov = _coverage(kind, float(radius_px), float(angle_deg), n, sigma_tpl * ss)
    if smear != (0.0, 0.0):
        kernel = motion_blur_kernel((smear[0] * ss, smear[1] * ss))
        cov = cv2.filter2D(cov, -1, kernel.astype(np.float64), borderType=cv2.BORDER_REPLICATE)
    val = 1.0 - cov if polarity == "dark" else cov
    gy, gx = np.gradient(val)
    gx *= ss
    gy *= ss
    arena, offset = _place(n * n)
    table = arena[:, offset:offset + n * n]                     # (4, n * n): value, d/dx, d/dy, |grad|
    table[0] = val.ravel()
    table[1] = gx.ravel()
    table[2] = gy.ravel()
    table[3] = np.hypot(gx, gy).ravel()
    out = (table, n, float(c), float(table[3].max()), arena, offset)
    _FINE[key] = out
    return out


def _coverage(kind, radius_px, angle_deg, n, sigma_fine):
    """The pattern's coverage on the fine grid (n x n, centred), blurred by ``sigma_fine`` fine
    samples (float64, read-only; cached within :data:`COVERAGE_CACHE_BYTES`)."""
    key = (kind, radius_px, angle_deg, n, sigma_fine)
    cov = _COVERAGE.get(key)
    if cov is not None:
        _COVERAGE.move_to_end(key)
        return cov
    c = (n - 1) / 2
    cov = render_coverage(kind, (n, n), (c, c), radius_px * FINE_SUPERSAMPLE, angle_deg=angle_deg, supersample=1,
                          blur_sigma_px=sigma_fine).astype(np.float64)
    cov.setflags(write=False)
    _COVERAGE[key] = cov
    total = sum(a.nbytes for a in _COVERAGE.values())
    while total > COVERAGE_CACHE_BYTES and len(_COVERAGE) > 1:
        total -= _COVERAGE.popitem(last=False)[1].nbytes
    return cov


def _sample(table, n, centre, x, y):
    """Bilinear samples (3, N) of the fine table at template offsets ``x``, ``y`` (N,); None if any
    lies off the table."""
    fx = x * FINE_SUPERSAMPLE + centre
    fy = y * FINE_SUPERSAMPLE + centre
    ix = fx.astype(np.intp)          # = floor where >= 0; a negative one fails the bounds test
    iy = fy.astype(np.intp)
    if min(fx.min(), fy.min()) < 0 or max(ix.max(), iy.max()) >= n - 1:
        return None
    fx -= ix
    fy -= iy
    base = iy * n
    base += ix
    p = table[:3].take(base + _offsets(n), axis=1)      # (3, 4, N): p00, p10, p01, p11
    top = p[:, 0] + fx * (p[:, 1] - p[:, 0])
    bot = p[:, 2] + fx * (p[:, 3] - p[:, 2])
    top += fy * (bot - top)
    return top


_OFFSETS: dict = {}


def _offsets(n):
    off = _OFFSETS.get(n)
    if off is None:
        off = _OFFSETS[n] = np.array([[0], [1], [n], [n + 1]], np.intp)
    return off


def polish_reference(values, pix_uv, centre_uv, affine, fine, half_px, grad_fraction, ground=None,
                     fit_scale=False):
    """The fit of :func:`polish_many` for one target, written plainly and iterated to
    :data:`POLISH_STEP_TOL_PX`: its reference (tests).

    Parameters
    ----------
    values : callable
        ``values(pu, pv)`` -> the image values (float64) at integer pixel positions (arrays of the
        same shape), in the caller's window coordinates.
    pix_uv : (ndarray, ndarray)
        Candidate pixel positions ``(pu, pv)`` (int, 1-D), window coordinates.
    centre_uv : (float, float)
        Start centre, window px.
    affine : ndarray, shape (2, 2)
        The warp, image px per template px (held).
    fine : tuple
        :func:`fine_model`'s result.
    half_px : int
        Template half size, template px: pixels beyond it (in template coordinates) are not used.
    grad_fraction : float
        Pixels whose model gradient (nearest fine sample) lies below this fraction of the largest are
        not used; above it they are weighted as in :func:`polish_many`.
    ground : (float, (float, float)), optional
        ``(ground_radius, blur_tpl_px)`` of :class:`Job`: only pixels ``y`` with ``|y +- b / 2| <=
        ground_radius`` (template px) are used.
    fit_scale : bool
        Fit the warp's scale too (:attr:`Job.fit_scale`).

    Returns
    -------
    (u, v) or None
        The fitted centre, window px.
    """
    table, n, c_f, gmax = fine[:4]
    pu, pv = (np.asarray(p) for p in pix_uv)
    cu, cv = float(centre_uv[0]), float(centre_uv[1])
    ai = np.linalg.inv(np.asarray(affine, np.float64))
    y = ai @ np.vstack([pu - cu, pv - cv])
    keep = (np.abs(y[0]) <= half_px) & (np.abs(y[1]) <= half_px)
    if ground is not None:
        g, (bx, by) = ground[0], (0.5 * ground[1][0], 0.5 * ground[1][1])
        keep &= (np.hypot(y[0] - bx, y[1] - by) <= g) & (np.hypot(y[0] + bx, y[1] + by) <= g)
    fx = np.rint(y[0, keep] * FINE_SUPERSAMPLE + c_f).astype(np.intp)
    fy = np.rint(y[1, keep] * FINE_SUPERSAMPLE + c_f).astype(np.intp)
    rel = table[3].take(fy * n + fx) / gmax - grad_fraction
    use = rel > 0
    w = np.minimum(1.0, rel[use] / POLISH_WEIGHT_RAMP)
    pu_u, pv_u = pu[keep][use], pv[keep][use]
    img = values(pu_u, pv_u)
    gain = bias = None
    scale = 1.0                           # the warp is affine * scale
    for _ in range(POLISH_MAX_ITER * 5):
        y = ai @ np.vstack([pu_u - cu, pv_u - cv]) / scale
        m, mx, my = (np.asarray(t, np.float64) for t in _sample(table, n, c_f, y[0], y[1]))
        if gain is None:
            a = np.stack([m, np.ones_like(m)], axis=1)
            gain, bias = np.linalg.lstsq(a * np.sqrt(w)[:, None], img * np.sqrt(w), rcond=None)[0]
        r = img - gain * m - bias
        cols = [-gain * (mx * ai[0, 0] + my * ai[1, 0]) / scale, -gain * (mx * ai[0, 1] + my * ai[1, 1]) / scale,
                m, np.ones_like(m)]
        if fit_scale:                     # d/d(log scale) of M(A^-1 (p - c) / scale)
            cols.append(-gain * (mx * y[0] + my * y[1]))
        jac = np.stack(cols, axis=1)
        step = np.linalg.solve(jac.T @ (jac * w[:, None]), jac.T @ (r * w))
        cu, cv = cu + step[0], cv + step[1]
        gain, bias = gain + step[2], bias + step[3]
        if fit_scale:
            scale *= math.exp(step[4])
        if max(abs(step[0]), abs(step[1])) < POLISH_STEP_TOL_PX:
            return cu, cv
    return None


@dataclass
class Job:
    """One target's fit for :func:`polish_many`.

    Attributes
    ----------
    src : ndarray, 1-D
        Holds the target's window from ``src[base]``, rows ``width`` apart (a frame raveled, or
        windows cut from it and concatenated).
    base, width : int
    size : int
        The window is ``size`` x ``size`` px.
    inside : (int, int, int, int)
        ``(u0, v0, u1, v1)``, window px (ends included): the window's pixels that are image pixels
        (a window over the image border repeats its edge beyond them).
    centre_uv : (float, float)
        Start centre, window px.
    affine : ndarray, shape (2, 2)
        The warp of the inverse-compositional fit, image px per template px (held).
    fine : tuple
        :func:`fine_model`'s result.
    half_px : int
        Template half size, template px.
    ground_radius : float, optional
        A motion-blurred template: only pixels ``y`` with ``|y +- b / 2| <= ground_radius`` (template
        px, ``b`` = ``blur_tpl_px``) are used (``detectors.MOTION_BLUR_GROUND_RADII``).
    blur_tpl_px : (float, float), optional
        The template's motion blur, template px.
    fit_scale : bool
        Fit a scale of the warp too (:data:`POLISH_SCALE_RANGE`): a smeared target's warp is held
        from before its smear (``detectors.MOTION_BLUR_FREEZE_RADII``), up to ~20 % off its size.
    """

    src: np.ndarray
    base: int
    width: int
    size: int
    centre_uv: tuple
    affine: np.ndarray
    fine: tuple
    half_px: int
    inside: tuple | None = None
    ground_radius: float | None = None
    blur_tpl_px: tuple | None = None
    fit_scale: bool = False


#: :func:`polish_many` runs at least this many Gauss-Newton iterations (from the inverse-compositional
#: result, a few hundredths of a px off), and then on until every fit's centre step is below
#: ``POLISH_STEP_TOL_PX`` (at most ``POLISH_MAX_ITER``).
POLISH_ITERATIONS = 2
#: ... and keeps a fit whose last centre step is below this, px (else the caller's result stands).
POLISH_CONVERGED_PX = 1e-3


def _groups(js, array_of):
    """``[(array, sel)]``: the distinct arrays ``array_of(job)`` of the jobs ``js`` (by identity) and
    which jobs hold each (a list of job indices)."""
    groups = {}
    for j, job in enumerate(js):
        arr = array_of(job)
        groups.setdefault(id(arr), (arr, []))[1].append(j)
    return list(groups.values())


#: A fitted scale (:attr:`Job.fit_scale`) stays within this factor of the start warp's, and within
#: the fine table (which reaches 2 template px beyond the template): else the fit is discarded.
POLISH_SCALE_RANGE = 1.25
_TRI = {n: np.triu_indices(n) for n in (5, 6)}


def _scale_bounds(half):
    """Lowest and highest scale factors (arrays like ``half``) a fit of a template of half size
    ``half`` may reach: its pixels (within ``half`` template px at the start) stay on the table."""
    return np.maximum(half / (half + 1.8), 1.0 / POLISH_SCALE_RANGE), np.full_like(half, POLISH_SCALE_RANGE)


def polish_many(jobs, grad_fraction):
    """Forward-additive Gauss-Newton fits of several targets' centres (with gain and bias; each
    target's 2x2 warp held) over their image pixels, run together (:data:`POLISH_ITERATIONS` to
    :data:`POLISH_MAX_ITER` iterations; the reference, one target written plainly, is
    :func:`polish_reference`).

    The pixels of a target are those whose position in template coordinates lies on the template
    with a model gradient above ``grad_fraction`` of the largest: all of them, without holes (the
    template's own pixels seen through a warp of scale != 1 would leave holes or doubles, and with
    them a bias where model and image differ). All targets' samples are concatenated (ordered by
    target), sampled with one ``take`` (the fine tables share one array, :func:`_place`) and summed
    per target with ``np.add.reduceat``: an iteration costs a fixed number of numpy calls whatever
    the number of targets. A fit that has converged stops moving, so that a target's result does
    not depend on the others in its batch.

    Parameters
    ----------
    jobs : sequence of Job
    grad_fraction : float
        Pixels whose model gradient (at the nearest fine sample) lies below this fraction of the
        largest are not used; above it they are weighted up to 1 over :data:`POLISH_WEIGHT_RAMP`.

    Returns
    -------
    list of ((float, float) or None)
        Per job the fitted centre, window px, or None where the fit cannot be made or does not
        converge near its start (the caller keeps its own result).
    """
    out = [None] * len(jobs)
    aff_all = np.array([job.affine for job in jobs], np.float64).reshape(-1, 2, 2)
    det_all = aff_all[:, 0, 0] * aff_all[:, 1, 1] - aff_all[:, 0, 1] * aff_all[:, 1, 0]
    live = [k for k in np.flatnonzero(det_all > 0).tolist() if jobs[k].size > 2]
    if not live:
        return out
    js = [jobs[k] for k in live]
    nj = len(js)
    cu = np.array([j.centre_uv[0] for j in js], np.float64)
    cv = np.array([j.centre_uv[1] for j in js], np.float64)
    aff = aff_all[live]
    det = det_all[live]
    ai = np.empty_like(aff)                                                  # (J, 2, 2), closed form
    ai[:, 0, 0] = aff[:, 1, 1] / det
    ai[:, 0, 1] = -aff[:, 0, 1] / det
    ai[:, 1, 0] = -aff[:, 1, 0] / det
    ai[:, 1, 1] = aff[:, 0, 0] / det
    # --- the pixels: every window pixel whose position in template coordinates lies on the template
    # with a model gradient (at the nearest fine sample) above grad_fraction of the largest; the
    # candidates are each target's box of the template seen through the start warp, concatenated
    half = np.array([j.half_px for j in js], np.float64)
    box = np.array([j.inside if j.inside is not None else (0, 0, j.size - 1, j.size - 1) for j in js], np.float64)
    reach_u = (np.abs(aff[:, 0, 0]) + np.abs(aff[:, 0, 1])) * half
    reach_v = (np.abs(aff[:, 1, 0]) + np.abs(aff[:, 1, 1])) * half
    u0 = np.maximum(box[:, 0], np.floor(cu - reach_u)).astype(np.intp)
    u1 = np.minimum(box[:, 2], np.ceil(cu + reach_u)).astype(np.intp)
    v0 = np.maximum(box[:, 1], np.floor(cv - reach_v)).astype(np.intp)
    v1 = np.minimum(box[:, 3], np.ceil(cv + reach_v)).astype(np.intp)
    nu = np.maximum(u1 - u0 + 1, 0)
    n_box = nu * np.maximum(v1 - v0 + 1, 0)
    owner = np.repeat(np.arange(nj), n_box)
    k = np.arange(owner.size) - np.repeat(np.cumsum(n_box) - n_box, n_box)
    nu_o = nu[owner]
    k_v, k_u = np.divmod(k, nu_o)
    u = (u0[owner] + k_u).astype(np.float64)
    v = (v0[owner] + k_v).astype(np.float64)
    du = u - cu[owner]
    dv = v - cv[owner]
    i00, i01, i10, i11 = (ai[:, 0, 0].take(owner), ai[:, 0, 1].take(owner), ai[:, 1, 0].take(owner),
                          ai[:, 1, 1].take(owner))
    x = i00 * du + i01 * dv
    y = i10 * du + i11 * dv
    h_o = half[owner]
    keep = (np.abs(x) <= h_o) & (np.abs(y) <= h_o)
    ground = [(j.ground_radius ** 2, 0.5 * j.blur_tpl_px[0], 0.5 * j.blur_tpl_px[1])
              if j.ground_radius is not None and j.blur_tpl_px is not None else (math.inf, 0.0, 0.0) for j in js]
    if any(g[0] < math.inf for g in ground):
        g2, bx, by = (np.array(col).take(owner) for col in zip(*ground))
        keep &= ((x - bx) ** 2 + (y - by) ** 2 <= g2) & ((x + bx) ** 2 + (y + by) ** 2 <= g2)
    owner, u, v, x, y = owner[keep], u[keep], v[keep], x[keep], y[keep]
    ss = float(FINE_SUPERSAMPLE)
    offset_j = np.array([j.fine[5] for j in js], np.intp)
    nrow_j = np.array([j.fine[1] for j in js], np.intp)
    centre_j = np.array([j.fine[2] for j in js], np.float64)
    gmax_j = np.array([j.fine[3] for j in js], np.float64)
    nrow_o = nrow_j[owner]
    fx = np.rint(x * ss + centre_j[owner]).astype(np.intp)
    fy = np.rint(y * ss + centre_j[owner]).astype(np.intp)
    near = offset_j[owner] + fy * nrow_o + fx
    arenas = _groups(js, lambda job: job.fine[4])
    grad_o = np.empty(owner.size, np.float32)
    for arr, members in arenas:
        sel = np.isin(owner, members) if len(arenas) > 1 else slice(None)
        grad_o[sel] = arr[3].take(near[sel])
    rel = grad_o / gmax_j[owner] - grad_fraction
    use = rel > 0
    owner, u, v = owner[use], u[use], v[use]
    # weights rising from 0 at the gradient threshold: a pixel enters the fit smoothly as the warp
    # (or the model radius) moves it across the threshold
    wts = np.minimum(1.0, rel[use] / POLISH_WEIGHT_RAMP)
    sw = np.sqrt(wts)
    counts = np.bincount(owner, minlength=nj)
    npx = owner.size
    ok = counts >= POLISH_MIN_PIXELS
    if not ok.any():
        return out
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    nonempty = counts > 0
    red_starts = starts[nonempty]                   # reduceat: segments of the targets with pixels
    base = np.array([j.base for j in js], np.intp)
    width = np.array([j.width for j in js], np.intp)
    flat = base[owner] + v.astype(np.intp) * width[owner] + u.astype(np.intp)
    img = np.empty(npx)
    groups = _groups(js, lambda job: job.src)
    for src, members in groups:
        sel = np.isin(owner, members) if len(groups) > 1 else slice(None)
        img[sel] = src.take(flat[sel])
    # --- the fine tables: one take per arena
    offset = offset_j[owner]
    nrow = nrow_j[owner]
    centre = centre_j[owner]
    corner_offsets = np.stack([np.zeros_like(nrow), np.ones_like(nrow), nrow, nrow + 1])   # (4, N)
    arena_of = None if len(arenas) == 1 else [(arr, np.isin(owner, m)) for arr, m in arenas]
    arena0 = arenas[0][0]
    count = np.zeros(nj)
    count[nonempty] = np.add.reduceat(wts, red_starts)
    count = np.maximum(count, 1e-12)
    s_i = np.zeros(nj)
    s_i[nonempty] = np.add.reduceat(wts * img, red_starts)
    u_start, v_start = cu.copy(), cv.copy()
    running = np.ones(nj, bool)
    last_step = np.full(nj, np.inf)
    i00, i01, i10, i11 = (ai[:, 0, 0].take(owner), ai[:, 0, 1].take(owner), ai[:, 1, 0].take(owner),
                          ai[:, 1, 1].take(owner))
    gain = bias = None
    ones = np.ones(npx)
    # the scale of the warps that fit one (Job.fit_scale): parameter 4, the log of the factor
    fit_s = np.array([j.fit_scale for j in js], bool)
    n_par = 5 if fit_s.any() else 4
    tri_i, tri_j = _TRI[n_par + 1]
    scale = np.ones(nj)
    s_lo, s_hi = _scale_bounds(half)
    fit_o = fit_s.take(owner).astype(np.float64) if n_par == 5 else None
    for it in range(POLISH_MAX_ITER):
        du = u - cu.take(owner)
        dv = v - cv.take(owner)
        if n_par == 5:
            inv_o = (1.0 / scale).take(owner)
            du *= inv_o
            dv *= inv_o
        tx = i00 * du + i01 * dv                  # template px
        ty = i10 * du + i11 * dv
        fx = tx * ss + centre
        fy = ty * ss + centre
        # on the table: the pixels lie within the template (|y| <= half), the table reaches 2 template
        # px further, and no step moves a centre by more than POLISH_MAX_SHIFT_PX (below)
        ix = np.floor(fx)
        iy = np.floor(fy)
        fx -= ix
        fy -= iy
        idx4 = corner_offsets + (offset + iy.astype(np.intp) * nrow + ix.astype(np.intp))    # (4, N)
        if arena_of is None:
            c = arena0[:3].take(idx4, axis=1)                                   # (3, 4, N)
        else:
            c = np.empty((3, 4, npx), np.float32)
            for arr, sel in arena_of:
                c[:, :, sel] = arr[:3].take(idx4[:, sel], axis=1)
        top = c[:, 0] + fx * (c[:, 1] - c[:, 0])
        top += fy * (c[:, 2] + fx * (c[:, 3] - c[:, 2]) - top)
        m, mx, my = top
        if gain is None:        # the start's gain and bias, closed form
            wm = wts * m
            sums = np.zeros((nj, 3))
            sums[nonempty] = np.add.reduceat(np.stack([wm, wm * m, wm * img]), red_starts, axis=1).T
            s_m, s_mm, s_mi = sums.T
            den = s_mm - s_m * s_m / count
            gain = np.where(den > 0, (s_mi - s_m * s_i / count) / np.where(den > 0, den, 1.0), 0.0)
            ok &= gain > 0
            bias = (s_i - gain * s_m) / count
        go = gain.take(owner)
        r = img - go * m - bias.take(owner)
        gmx, gmy = go * mx, go * my
        # rows: the Jacobian of (cu, cv, gain, bias[, log scale]) and the residual, weighted (sqrt w)
        if n_par == 4:
            jr = np.stack([-(gmx * i00 + gmy * i10), -(gmx * i01 + gmy * i11), m, ones, r])
        else:
            jr = np.stack([-(gmx * i00 + gmy * i10) * inv_o, -(gmx * i01 + gmy * i11) * inv_o, m, ones,
                           -(gmx * tx + gmy * ty) * fit_o, r])
        jr *= sw
        red = np.zeros((nj, tri_i.size))
        red[nonempty] = np.add.reduceat(jr[tri_i] * jr[tri_j], red_starts, axis=1).T
        normal = np.empty((nj, n_par + 1, n_par + 1))
        normal[:, tri_i, tri_j] = red
        normal[:, tri_j, tri_i] = red
        hess = normal[:, :n_par, :n_par]
        diag = np.einsum("jii->ji", hess)
        diag += np.where(diag > 0, POLISH_DAMPING * diag, 1.0)       # (a held scale: a zero row, step 0)
        step = np.linalg.solve(hess, normal[:, :n_par, n_par:])[:, :, 0]
        # diverging (or NaN): stopped at its start, so that its pixels stay on the table
        far = ~(np.hypot(cu + step[:, 0] - u_start, cv + step[:, 1] - v_start) <= POLISH_MAX_SHIFT_PX)
        if n_par == 5:
            new_scale = scale * np.exp(step[:, 4])
            far |= ~((new_scale >= s_lo) & (new_scale <= s_hi))
        if far.any():
            ok &= ~far
            running &= ~far
            cu[far], cv[far] = u_start[far], v_start[far]
            scale[far] = 1.0
        step[~running] = 0.0      # a converged fit stays where it is: its result does not depend on its batch
        cu += step[:, 0]
        cv += step[:, 1]
        gain = gain + step[:, 2]
        bias = bias + step[:, 3]
        if n_par == 5:
            scale *= np.exp(step[:, 4])
        last_step = np.where(running, np.hypot(step[:, 0], step[:, 1]), last_step)
        if it + 1 >= POLISH_ITERATIONS:
            running &= np.abs(step[:, :2]).max(axis=1) >= POLISH_STEP_TOL_PX
            if not (running & ok).any():
                break
    shift = np.hypot(cu - u_start, cv - v_start)
    ok &= (np.isfinite(cu) & np.isfinite(cv) & (shift <= POLISH_MAX_SHIFT_PX) & (last_step < POLISH_CONVERGED_PX))
    for j in np.flatnonzero(ok).tolist():
        out[live[j]] = (float(cu[j]), float(cv[j]))
    return out

