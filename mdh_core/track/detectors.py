"""Subpixel centre detectors for crash targets (quadrant and dot targets).

Every detector takes a 2-D image (uint8, uint16 holding 12-bit data, or float), a guess
``uv_guess_px`` of the target centre, a :class:`TargetModel` and returns a
:class:`Detection` ``(u, v, quality)`` or ``None`` when the target cannot be measured
(too close to the image border, not found within the search radius, fit diverged).
Pixel convention: u right, v down, the centre of the top-left pixel is ``(0, 0)``.
Only a small window around the guess is converted to float32.

What "centre" means (see also :mod:`mdh_core.track.targets`):

- ``quadrant`` target: the crossing point of the two lines that divide the disc into
  black and white quadrants. In an affine (foreshortened) view this is also the centre
  of the ellipse the disc becomes.
- ``dot`` target: the centre of the disc; in an affine view the centre of the ellipse.
  (Under strong perspective the projected disc centre is not the ellipse centre; the
  difference is below 0.01 px for targets of < 20 px in crash-test geometry.)

Algorithms (names in :data:`ALGORITHMS`):

- ``correlation``: normalised cross-correlation (OpenCV ``matchTemplate``) of the
  template with the search window, integer peak refined by a 1-D parabola per axis.
- ``centre_of_gravity``: intensity centroid of the thresholded target pixels in a
  circular window, re-centred until it stops moving.
- ``quadrant_symmetry``: the point ``c`` around which the image is most point-symmetric,
  ``I(c + x) = I(c - x)``, by Gauss-Newton on the symmetric residual. Works for both
  kinds because both patterns (and any affine view of them) are point-symmetric.
- ``correlation_advanced``: least-squares template matching (inverse-compositional
  Lucas-Kanade) of an affine warp (6 parameters) plus gain and bias, after a coarse NCC
  search. The warp's translation is the centre; its 2x2 part is returned as
  ``Detection.affine`` for the tracker's next prediction.
  :func:`detect_correlation_advanced_many` runs the fits of several targets of one frame
  together (the tracker's steady targets, no coarse search): the same results to ~1e-12 px,
  about half the CPU time, as the cost of an iteration at a few hundred template pixels is
  numpy's per-call overhead. Its samples are gathered straight from the frame (no window cut
  out of it and converted) where a fit's window lies inside the image: the same float64
  values, so the same fits bit for bit.

Motion blur (``blur_px`` of :func:`detect`, correlation and correlation_advanced): a target
moving during the exposure is smeared along its image displacement ``b`` (velocity times shutter
fraction). The template is convolved with the point-symmetric segment kernel of ``b`` mapped
into template px by the inverse local affine (:func:`motion_blur_template`), *before* the coarse
NCC search and the least-squares fit; the centre found is the position at mid-exposure (a
symmetric smear of a point-symmetric pattern keeps its centre). Only the template pixels that saw
the target's white ground all through the exposure are used (:data:`MOTION_BLUR_GROUND_RADII`),
and a strongly smeared target is fitted for its centre only (:data:`MOTION_BLUR_FREEZE_RADII`).
"""

from __future__ import annotations

import math
from functools import lru_cache
from collections import OrderedDict
from contextlib import contextmanager
from dataclasses import dataclass, field

import cv2
import numpy as np

from mdh_core.errors import MdhInputError
from mdh_core.io.regions import window_access
from mdh_core.track import model_fit
from mdh_core.track.targets import KINDS, motion_blur_kernel, render_target  # noqa: F401 (re-exported)

ALGORITHMS = ("correlation", "centre_of_gravity", "quadrant_symmetry", "correlation_advanced")
POLARITIES = ("dark", "bright")

#: Default search radius around the guess, px (a person's click or a poor prediction).
DEFAULT_SEARCH_RADIUS_PX = 3.0
# --- named tolerances and tuning constants, with their units ---------------------------------
#: A coarse NCC search runs first when the search radius is at least this, px.
COARSE_SEARCH_MIN_RADIUS_PX = 1.0
#: When the coarse NCC search of correlation_advanced finds no peak with the whole square
#: template, it is retried over the target's disc only, of this many radii (as the seed search).
COARSE_MASK_RADII = 1.2
#: Template half-size = ceil(TEMPLATE_RADIUS_FACTOR * radius + TEMPLATE_MARGIN_PX), px.
TEMPLATE_RADIUS_FACTOR = 1.25
TEMPLATE_MARGIN_PX = 2.0
#: correlation_advanced: Gauss-Newton iterations at most, and the step below which it stops
#: (px for the translation, px per px for the 2x2 part).
LK_MAX_ITER = 20
LK_STEP_TOL_PX = 1e-3
LK_STEP_TOL_AFFINE = 1e-3
#: correlation_advanced: Marquardt damping of the Gauss-Newton normal matrix (dimensionless).
#: It does not move the solution (the fixed point is where the gradient vanishes), it only
#: guards against nearly singular directions (a very thin, strongly tilted target).
LK_DAMPING = 1e-3
#: correlation_advanced: template pixels with a gradient below this fraction of the largest
#: carry no geometric information and are skipped (speed).
LK_GRADIENT_FRACTION = 0.03
#: correlation_advanced: the fitted 2x2 part may not change its singular values by more
#: than this factor from the start value (else the fit diverged).
LK_MAX_AFFINE_CHANGE = 2.0
#: correlation_advanced: a template with fewer usable pixels than this cannot be fitted.
LK_MIN_PIXELS = 8
#: centre_of_gravity / quadrant_symmetry: window radius = factor * radius + margin, px.
COG_WINDOW_FACTOR = 1.3
COG_WINDOW_MARGIN_PX = 1.5
SYM_WINDOW_FACTOR = 1.25
SYM_WINDOW_MARGIN_PX = 1.0
#: quadrant_symmetry near the image border, without the coarse search: the window reaches this far
#: beyond the fit's disc and the search radius, px (the fit's interpolation and centre bounds).
SYM_FIT_SLACK_PX = 4
#: quadrant_symmetry: a target foreshortened below this ratio of its affine's singular values
#: (a tilt beyond ~26 deg) is fitted over an elliptic window, the disc seen through the affine,
#: instead of a disc: the disc reaches past the narrow axis onto what surrounds the target (the
#: head's silhouette, the dark background behind it) and pulls the centre of symmetry off it
#: (tests/test_detectors.py: a 60 deg tilt beside a dark edge is lost with the disc, 0.04 px with
#: the ellipse). Near-frontal targets keep the disc (identical results where the affine is ~round).
SYM_ELLIPSE_MIN_RATIO = 0.9
#: centre_of_gravity: pixels count with weight (threshold - I) where the threshold lies this
#: fraction of the contrast away from the background level (dimensionless).
COG_THRESHOLD_FRACTION = 0.05
#: centre_of_gravity / quadrant_symmetry: iterations at most and the convergence step, px.
ITER_MAX = 20
ITER_STEP_TOL_PX = 2e-4
#: A window needs at least this contrast (max - min) to hold a target (DN).
MIN_CONTRAST_DN = 1e-3
#: Blur of rendered model templates, px (about a real lens + sensor PSF).
TEMPLATE_BLUR_PX = 0.7
#: correlation / correlation_advanced: the search window (template + search radius) and the fit's
#: window (template + slack for the affine) may reach past the image border when the guess lies
#: far enough inside for the template itself (the pattern on its carrier,
#: :func:`template_size_px`) plus this many px (the guess is rounded to a pixel and the centre
#: may end ~1 px from it): every template pixel then lies on an image pixel at the found centre;
#: the rest of the window is the edge rows/columns repeated (``cv2.BORDER_REPLICATE``). Before,
#: a car target of radius 11 px 19 px from the border (template half size 16 px) was not measured.
BORDER_TEMPLATE_MARGIN_PX = 2
#: Number of prepared templates kept in memory.
TEMPLATE_CACHE_SIZE = 256
#: Blur vectors (template px) are rounded to this step for the template cache, px. The kernel
#: stays point-symmetric, so the rounding cannot move the centre; it changes the quality by
#: < 1e-3 for a quadrant of radius 4.5 px.
MOTION_BLUR_CACHE_STEP_PX = 0.05
#: A blurred template is trusted only where the image saw the target's white ground all through
#: the exposure: template pixels ``x`` with ``|x +- b / 2|`` within this many pattern radii of the
#: centre (``b`` the blur in template px). Outside, the image smears in the card's edge and its
#: background, which the template does not hold (the ground around a pattern is unknown beyond
#: its card; a head card of the synthetic scenes has 1.35 radii). On the onboard Blender render
#: 1.3 / 1.45 / 1.6 gave head coverage 90.6 / 92.5 / 90.0 %, RMS 0.115 / 0.113 / 0.212 px (1.6:
#: false locks 3 px off); without the mask the smeared templates failed at 9-12 px/frame.
MOTION_BLUR_GROUND_RADII = 1.45
#: correlation_advanced on a target smeared by at least this many pattern radii (template px):
#: only the centre (and gain, bias) is fitted, the local affine is kept at ``prev_affine``. The
#: smear, and the trusted ground that leaves out its ends, hide the affine: on the onboard Blender
#: render, started at the truth, the fitted stretch along the blur scattered by +-40 % at blurs of
#: 1-1.3 radii; fitting the rest (scale across the blur, rotation) still turned a head target by
#: 29 deg in one frame (36 usable pixels), and carried on, the wrong affine locked it 2-3 px off
#: for 20 frames. The affine is fitted again once the target slows down.
MOTION_BLUR_FREEZE_RADII = 0.5


@dataclass(frozen=True)
class TargetModel:
    """What the tracker knows of a target.

    Attributes
    ----------
    kind : {"quadrant", "dot"}
    radius_px : float
        Approximate apparent radius of the target disc in the image, px.
    template : ndarray, shape (s, s), optional
        Patch whose centre pixel ``(s // 2, s // 2)`` is the target centre (odd size),
        e.g. cut from the first frame with :func:`make_template` or rendered with
        :func:`model_template`. Stored as a read-only float32 copy. ``None``: a rendered
        template of ``kind``/``radius_px``/``angle_deg``/``polarity`` is used.
    polarity : {"dark", "bright"}
        ``"dark"``: the target's black parts are darker than its surroundings (black
        quadrants / a dark dot on a light background); ``"bright"``: the opposite.
    angle_deg : float
        In-plane angle of the quadrant pattern for rendered templates, degrees.
    """

    kind: str
    radius_px: float
    template: np.ndarray | None = field(default=None, compare=False, repr=False)
    polarity: str = "dark"
    angle_deg: float = 0.0

    def __post_init__(self):
        if self.kind not in KINDS:
            raise MdhInputError(f"target kind must be one of {KINDS}, got {self.kind!r}")
        if not (isinstance(self.radius_px, (int, float)) and math.isfinite(self.radius_px)
                and self.radius_px >= 1.0):
            raise MdhInputError(f"target radius must be a number >= 1 px, got {self.radius_px!r}")
        if self.polarity not in POLARITIES:
            raise MdhInputError(f"target polarity must be one of {POLARITIES}, got {self.polarity!r}")
        if self.template is not None:
            t = np.array(self.template, dtype=np.float32)
            if t.ndim != 2 or t.shape[0] != t.shape[1] or t.shape[0] % 2 == 0 or t.shape[0] < 5:
                raise MdhInputError(f"target template must be a square 2-D patch of odd size >= 5, "
                                    f"got shape {t.shape}")
            if not np.all(np.isfinite(t)):
                raise MdhInputError("target template contains NaN or infinite values")
            t.setflags(write=False)
            object.__setattr__(self, "template", t)


@dataclass(frozen=True)
class Detection:
    """A measured target centre.

    Attributes
    ----------
    u, v : float
        Centre, px (pixel-centre convention).
    quality : float
        Match quality in [0, 1], 1 = perfect (normalised correlation or point symmetry).
    affine : ndarray, shape (2, 2), optional
        Fitted local affine, image px per template px (``correlation_advanced`` only).
    """

    u: float
    v: float
    quality: float
    affine: np.ndarray | None = field(default=None, compare=False)


# ----------------------------------------------------------------------------- helpers

def template_size_px(radius_px: float) -> int:
    """Odd template size used for a target of apparent radius ``radius_px``, px."""
    return 2 * math.ceil(TEMPLATE_RADIUS_FACTOR * radius_px + TEMPLATE_MARGIN_PX) + 1


def _keys_weights(frac: float) -> np.ndarray:
    """Keys (a = -0.5) cubic weights for taps at offsets -1, 0, 1, 2 from floor."""
    a = -0.5
    d = np.array([1.0 + frac, frac, 1.0 - frac, 2.0 - frac])
    near = ((a + 2) * d - (a + 3)) * d * d + 1
    far = ((a * d - 5 * a) * d + 8 * a) * d - 4 * a
    return np.where(d <= 1.0, near, far)


def make_template(image, uv_px, size_px) -> np.ndarray:
    """Cut a template centred exactly on ``uv_px`` by bicubic resampling.

    Hand-written (separable Keys cubic, exact fractional weights) because OpenCV's
    ``remap``/``warpAffine`` quantise positions to 1/32 px, which would shift the template
    centre, and with it every later measurement of that target, by up to 1/64 px.

    Parameters
    ----------
    image : ndarray, shape (h, w)
        Frame, any numeric dtype.
    uv_px : (float, float)
        Target centre in ``image``, px.
    size_px : int
        Odd template size, px.

    Returns
    -------
    template : ndarray, shape (size_px, size_px), float32
        ``template[size_px // 2, size_px // 2]`` is the image value at ``uv_px``.
    """
    img = _check_image(image)
    size = int(size_px)
    if size != size_px or size < 5 or size % 2 == 0:
        raise MdhInputError(f"template size must be an odd integer >= 5, got {size_px!r}")
    u, v = _check_uv(uv_px)
    h = size // 2
    iu, iv = math.floor(u), math.floor(v)
    u0, v0 = iu - h - 1, iv - h - 1
    if u0 < 0 or v0 < 0 or u0 + size + 3 > img.shape[1] or v0 + size + 3 > img.shape[0]:
        raise MdhInputError(f"template at ({u:.2f}, {v:.2f}) px with size {size} reaches outside "
                            f"the {img.shape[1]}x{img.shape[0]} image")
    patch = img[v0:v0 + size + 3, u0:u0 + size + 3].astype(np.float64)
    wu, wv = _keys_weights(u - iu), _keys_weights(v - iv)
    rows = sum(wv[k] * patch[k:k + size, :] for k in range(4))
    out = sum(wu[k] * rows[:, k:k + size] for k in range(4))
    return out.astype(np.float32)


_MODEL_TEMPLATES: "OrderedDict[tuple, np.ndarray]" = OrderedDict()


def model_template(model: TargetModel, blur_sigma_px: float = TEMPLATE_BLUR_PX,
                   size_px: int | None = None) -> np.ndarray:
    """The model's template: ``model.template``, or a rendered one (cached).

    A rendered template is float32, black 0 / white 1 (reversed for ``polarity="bright"``),
    angle ``model.angle_deg``, size :func:`template_size_px` (or ``size_px``), blurred by
    ``blur_sigma_px``. ``size_px`` larger than ``model.template``'s pads it with its edge values.

    Returns
    -------
    template : ndarray, shape (s, s), float32, read-only
    """
    if model.template is not None:
        t = model.template
        if size_px is None or size_px <= t.shape[0]:
            return t
        pad = (int(size_px) - t.shape[0]) // 2
        t = cv2.copyMakeBorder(t, pad, pad, pad, pad, cv2.BORDER_REPLICATE)
        t.setflags(write=False)
        return t
    s = template_size_px(model.radius_px) if size_px is None else int(size_px)
    key = (model.kind, float(model.radius_px), model.polarity, float(model.angle_deg), float(blur_sigma_px), s)
    t = _MODEL_TEMPLATES.get(key)
    if t is None:
        black, white = (0.0, 1.0) if model.polarity == "dark" else (1.0, 0.0)
        t = render_target(model.kind, (s, s), (s // 2, s // 2), model.radius_px, angle_deg=model.angle_deg,
                          blur_sigma_px=blur_sigma_px, black=black, white=white, dtype=np.float32)
        t.setflags(write=False)
        _MODEL_TEMPLATES[key] = t
        while len(_MODEL_TEMPLATES) > TEMPLATE_CACHE_SIZE:
            _MODEL_TEMPLATES.popitem(last=False)
    return t


_BLURRED_TEMPLATES: "OrderedDict[tuple, tuple]" = OrderedDict()
_BLURRED_VALID: dict = {}


def _rounded(vec, step):
    """``vec`` (a pair) rounded to multiples of ``step``, with ``-vec`` rounded to the same pair (a
    symmetric kernel's direction is only defined up to its sign)."""
    iu, iv = round(vec[0] / step), round(vec[1] / step)
    if iv < 0 or (iv == 0 and iu < 0):
        iu, iv = -iu, -iv
    return (iu * step, iv * step)


def motion_blur_template(model: TargetModel, blur_tpl_px) -> np.ndarray:
    """The model's template smeared by the target's own motion during the exposure (cached).

    Parameters
    ----------
    model : TargetModel
    blur_tpl_px : (float, float) or None
        Displacement of the target during the exposure in *template* px (an image-space blur
        ``b`` seen through the local affine ``A`` is ``A^-1 b``). None:
        :func:`model_template` itself. A zero blur gives the template itself, but with the
        trusted pixels of a blurred one (so that the quality does not jump with the blur).

    Returns
    -------
    template : ndarray, shape (s, s), float32, read-only
        The template (rendered large enough for the smear, :func:`template_size_px` of the
        radius plus half the blur) convolved with :func:`motion_blur_kernel`; its centre pixel
        is the pattern's position at mid-exposure.
    """
    if blur_tpl_px is None:
        return model_template(model)
    bu, bv = _rounded((float(blur_tpl_px[0]), float(blur_tpl_px[1])), MOTION_BLUR_CACHE_STEP_PX)
    key = (id(model.template), model.kind, float(model.radius_px), model.polarity, float(model.angle_deg), bu, bv)
    t = _BLURRED_TEMPLATES.get(key)
    if t is not None and (model.template is None or t[1] is model.template):
        _BLURRED_TEMPLATES.move_to_end(key)
        return t[0]
    size = template_size_px(model.radius_px + 0.5 * math.hypot(bu, bv))
    base = model_template(model, size_px=size)
    out = cv2.filter2D(np.asarray(base, np.float32), -1, motion_blur_kernel((bu, bv)), borderType=cv2.BORDER_REPLICATE)
    out.setflags(write=False)
    h = size // 2
    yy, xx = np.mgrid[-h:h + 1, -h:h + 1].astype(np.float64)
    ground = (MOTION_BLUR_GROUND_RADII * model.radius_px) ** 2
    valid = (((xx - 0.5 * bu) ** 2 + (yy - 0.5 * bv) ** 2 <= ground)
             & ((xx + 0.5 * bu) ** 2 + (yy + 0.5 * bv) ** 2 <= ground))
    valid.setflags(write=False)
    length = math.hypot(bu, bv)
    _BLURRED_VALID[id(out)] = (valid, length >= MOTION_BLUR_FREEZE_RADII * model.radius_px, (bu, bv))
    _BLURRED_TEMPLATES[key] = (out, model.template)
    while len(_BLURRED_TEMPLATES) > TEMPLATE_CACHE_SIZE:
        old = _BLURRED_TEMPLATES.popitem(last=False)[1][0]
        _BLURRED_VALID.pop(id(old), None)
    return out


def blurred_valid_mask(template: np.ndarray) -> np.ndarray | None:
    """The trusted pixels (bool, read-only) of a template from :func:`motion_blur_template`
    (:data:`MOTION_BLUR_GROUND_RADII`); None for an unblurred template (all pixels)."""
    info = _BLURRED_VALID.get(id(template))
    return None if info is None else info[0]


def _shift_only(template: np.ndarray) -> bool:
    """Whether a template from :func:`motion_blur_template` is smeared by at least
    :data:`MOTION_BLUR_FREEZE_RADII` (correlation_advanced then fits the centre only)."""
    info = _BLURRED_VALID.get(id(template))
    return info is not None and info[1]


def blurred_template(model: TargetModel, affine: np.ndarray, blur_px) -> np.ndarray:
    """The template for a detection with image-space motion blur ``blur_px`` (or None) and
    starting affine ``affine``: the blur is mapped into template px by ``affine^-1``."""
    if blur_px is None:
        return model_template(model)
    b = np.linalg.solve(affine, np.asarray(blur_px, dtype=np.float64).reshape(2))
    return motion_blur_template(model, (float(b[0]), float(b[1])))


def _check_image(image) -> np.ndarray:
    img = np.asarray(image)
    if img.ndim != 2 or img.size == 0 or img.dtype.kind not in "uif":
        raise MdhInputError(f"image must be a 2-D numeric array, got shape {img.shape} dtype {img.dtype}")
    return img


def _check_uv(uv) -> tuple[float, float]:
    if isinstance(uv, tuple) and len(uv) == 2 and all(type(x) is float for x in uv):
        if math.isfinite(uv[0] + uv[1]):        # the tracking loop's guesses: no numpy round trip
            return uv
    a = np.asarray(uv, dtype=np.float64).reshape(-1)
    if a.shape != (2,) or not np.all(np.isfinite(a)):
        raise MdhInputError(f"target position must be a finite (u, v) pair in px, got {uv!r}")
    return float(a[0]), float(a[1])


def _check_affine(prev_affine) -> np.ndarray:
    if prev_affine is None:
        return np.eye(2)
    a = np.asarray(prev_affine, dtype=np.float64)
    ok = a.shape == (2, 2)
    if ok:
        (a00, a01), (a10, a11) = a.tolist()
        # Python floats: np.isfinite / np.linalg.det cost more than the check at this size
        ok = math.isfinite(a00 + a01 + a10 + a11) and abs(a00 * a11 - a01 * a10) >= 1e-6
    if not ok:
        raise MdhInputError(f"prev_affine must be a finite invertible 2x2 matrix, got {np.asarray(prev_affine).tolist()}")
    return a


def _cut(img: np.ndarray, u_c: int, v_c: int, half: int, inside_px: float | None = None) -> np.ndarray | None:
    """float32 copy of the (2 half + 1)^2 window centred on integer pixel (u_c, v_c), or None.

    A window leaving the image is None, unless ``inside_px`` is given and (u_c, v_c) lies at least
    that far inside the image (px): then the missing part is the edge rows/columns repeated.
    """
    v0, u0 = v_c - half, u_c - half
    h, w = img.shape[:2]
    if u0 < 0 or v0 < 0 or u_c + half >= w or v_c + half >= h:
        if inside_px is None or not (inside_px <= u_c <= w - 1 - inside_px and inside_px <= v_c <= h - 1 - inside_px):
            return None
        pads = (max(0, -v0), max(0, v_c + half + 1 - h), max(0, -u0), max(0, u_c + half + 1 - w))
        part = img[max(0, v0):v_c + half + 1, max(0, u0):u_c + half + 1].astype(np.float32)
        return cv2.copyMakeBorder(part, *pads, cv2.BORDER_REPLICATE)
    return img[v0:v_c + half + 1, u0:u_c + half + 1].astype(np.float32)


def _singular_values(a, b, c, d) -> tuple[float, float]:
    """Singular values (largest, smallest) of [[a, b], [c, d]] in closed form."""
    s1 = a * a + b * b + c * c + d * d
    det = abs(a * d - b * c)
    disc = math.sqrt(max(s1 * s1 - 4.0 * det * det, 0.0))
    big = math.sqrt(0.5 * (s1 + disc))
    return big, (det / big if big > 0 else 0.0)


@lru_cache(maxsize=64)
def _quad_offsets(width: int) -> np.ndarray:
    """Flat offsets (4, 1) of a pixel's 2x2 neighbourhood (p00, p10, p01, p11) in a raveled window
    of ``width`` columns (read-only, cached)."""
    off = np.array([[0], [width], [1], [width + 1]], np.intp)
    off.setflags(write=False)
    return off


def _bilinear_flat(flat: np.ndarray, width: int, pos: np.ndarray) -> np.ndarray:
    """Bilinear samples at float positions ``pos`` (2, N) = (u, v) of a float64 window,
    ``flat`` = its pixels raveled (row-major, ``width`` columns).

    Hand-written because OpenCV's remap quantises sample positions to 1/32 px, which biases
    subpixel fits by up to ~0.015 px. One gather of the four neighbours per sample, straight from
    the window, and the two rows interpolated along u together (fewer numpy calls: at a few
    hundred samples their overhead is the cost); the caller checks the bounds
    (``0 <= pos < size - 1`` along each axis; truncation is floor).
    """
    i0 = pos.astype(np.intp)        # = floor: the positions are >= 0
    frac = pos - i0
    base = i0[1] * width
    base += i0[0]
    p = flat.take(base + _quad_offsets(width))      # (4, N): p00, p10, p01, p11
    left = p[:2]
    rows = left + frac[0] * (p[2:] - left)           # (2, N): top (v0), bottom (v0 + 1)
    top = rows[0]
    return top + frac[1] * (rows[1] - top)


def parabola_peak(r: np.ndarray, i: int, j: int) -> tuple[float, float]:
    """Subpixel offset of a correlation peak by 1-D parabolas along each axis.

    Parameters
    ----------
    r : ndarray (H, W)
        Correlation surface; ``(i, j)`` (row, column) is its integer peak, not on the border.

    Returns
    -------
    du, dv : float
        Offsets along columns and rows, px, each in [-0.5, 0.5] (0 where the surface is not concave).
    """
    def one(a, b, c):
        den = a - 2.0 * b + c
        return 0.0 if den >= 0 else min(0.5, max(-0.5, 0.5 * float(a - c) / float(den)))
    return one(r[i, j - 1], r[i, j], r[i, j + 1]), one(r[i - 1, j], r[i, j], r[i + 1, j])


def warp_template(t: np.ndarray, affine: np.ndarray) -> np.ndarray:
    """A square template seen through a 2x2 affine about its centre pixel (same size, bilinear,
    border replicated): ``t`` (N, N) float32, ``affine`` (2, 2) maps template offsets to image offsets."""
    if abs(affine[0, 0] - 1) + abs(affine[0, 1]) + abs(affine[1, 0]) + abs(affine[1, 1] - 1) < 1e-6:
        return t
    h = t.shape[0] // 2
    (a, b), (c, d) = affine.tolist()
    det = a * d - b * c
    ia, ib, ic, id_ = d / det, -b / det, -c / det, a / det
    m = np.array([[ia, ib, h - (ia + ib) * h], [ic, id_, h - (ic + id_) * h]])
    return cv2.warpAffine(t, m, (t.shape[1], t.shape[0]), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                          borderMode=cv2.BORDER_REPLICATE)


@lru_cache(maxsize=256)
def affine_disc_mask(size_px: int, radius_px: float, affine: tuple) -> np.ndarray:
    """float32 mask (size, size): 1 on the disc of ``radius_px`` seen through the 2x2 ``affine``
    (row-major tuple) about the centre pixel, else 0 (read-only, cached)."""
    h = size_px // 2
    yy, xx = np.mgrid[-h:h + 1, -h:h + 1].astype(np.float64)
    inv = np.linalg.inv(np.asarray(affine, dtype=np.float64).reshape(2, 2))
    x = inv[0, 0] * xx + inv[0, 1] * yy
    y = inv[1, 0] * xx + inv[1, 1] * yy
    m = (x * x + y * y <= radius_px * radius_px).astype(np.float32)
    m.setflags(write=False)
    return m


def _ncc_search(img, u, v, tmpl, search_radius_px, mask=None, inside_px=None):
    """Best NCC position of ``tmpl`` (centre pixel = target centre) within the search radius.

    ``mask`` (same shape as ``tmpl``, float32 0/1): correlate over the masked pixels only.
    ``inside_px``: the window may leave the image when the guess lies this far inside (see :func:`_cut`).
    Returns ``(u, v, peak_ncc)`` with a parabola-refined position, or None when the window
    leaves the image or the peak lies on the border of the search area.
    """
    h = tmpl.shape[0] // 2
    r = max(1, math.ceil(search_radius_px))
    iu, iv = int(round(u)), int(round(v))
    win = _cut(img, iu, iv, h + r + 1, inside_px)
    if win is None:
        return None
    if mask is None:
        res = cv2.matchTemplate(win, tmpl, cv2.TM_CCOEFF_NORMED)
    else:
        res = cv2.matchTemplate(win, tmpl, cv2.TM_CCOEFF_NORMED, mask=mask)
        res[~np.isfinite(res)] = -1.0     # constant image under the mask
    _, peak, _, (j, i) = cv2.minMaxLoc(res)
    if i == 0 or j == 0 or i == res.shape[0] - 1 or j == res.shape[1] - 1 or not math.isfinite(peak):
        return None
    du, dv = parabola_peak(res, i, j)
    # res[i, j]: template top-left at window (j, i); its centre at window (j + h, i + h).
    return iu - (h + r + 1) + j + h + du, iv - (h + r + 1) + i + h + dv, float(peak)


def _sampled_square(stack: np.ndarray, cu: float, cv: float, rho: int) -> np.ndarray:
    """Bilinear samples of ``stack`` (k, h, w) at ``(cu + du, cv + dv)``, integer |du|, |dv| <= rho.

    All samples share the fractional part of ``(cu, cv)``, so this is one fixed 2x2 kernel
    over a slice: no gathers (caller checks that the slice lies inside ``stack``).
    Returns (k, 2 rho + 1, 2 rho + 1); ``[:, rho + dv, rho + du]`` is the sample at offset (du, dv).
    """
    iu, iv = math.floor(cu), math.floor(cv)
    fu, fv = cu - iu, cv - iv
    sub = stack[:, iv - rho:iv + rho + 2, iu - rho:iu + rho + 2]
    top = sub[:, :-1, :-1] + fu * (sub[:, :-1, 1:] - sub[:, :-1, :-1])
    bot = sub[:, 1:, :-1] + fu * (sub[:, 1:, 1:] - sub[:, 1:, :-1])
    return top + fv * (bot - top)


def _disc_mask(radius: float, affine=None) -> tuple[int, np.ndarray]:
    """(rho, mask): integer half-size and a boolean disc |(du, dv)| <= radius of shape (2 rho + 1)^2.

    With ``affine`` (2x2, image px per template px, largest singular value <= 1): the disc seen
    through it, ``|affine^-1 (du, dv)| <= radius`` (an ellipse; point-symmetric like the disc).
    """
    rho = int(math.floor(radius))
    dv, du = np.mgrid[-rho:rho + 1, -rho:rho + 1]
    if affine is None:
        return rho, du * du + dv * dv <= radius * radius
    inv = np.linalg.inv(affine)
    x = inv[0, 0] * du + inv[0, 1] * dv
    y = inv[1, 0] * du + inv[1, 1] * dv
    return rho, x * x + y * y <= radius * radius


def _symmetry_window_shape(affine: np.ndarray):
    """The symmetry window's shape for a target seen through ``affine``: the affine scaled to a
    largest singular value of 1 when it foreshortens the target by more than
    :data:`SYM_ELLIPSE_MIN_RATIO`, else None (a disc)."""
    (a, b), (c, d) = affine.tolist()
    s_max, s_min = _singular_values(a, b, c, d)
    if not (s_max > 0 and s_min / s_max < SYM_ELLIPSE_MIN_RATIO):
        return None
    return np.asarray(affine, dtype=float) / s_max


def _symmetry_quality(stack: np.ndarray, cu: float, cv: float, radius: float, shape=None) -> float:
    """1 - |I(c+x) - I(c-x)|^2 / (2 |I - mean|^2) over |x| <= radius, in [0, 1] (stack[0] = I);
    ``shape``: the window's ellipse (see :func:`_disc_mask`)."""
    rho, mask = _disc_mask(radius, shape)
    s = _sampled_square(stack[:1], cu, cv, rho)[0]
    vals = s[mask]
    var = float(np.sum((vals - vals.mean()) ** 2))
    if var <= 0:
        return 0.0
    diff = (s - s[::-1, ::-1])[mask]
    return min(1.0, max(0.0, 1.0 - 0.5 * float(diff @ diff) / var))


def _affine_scale(affine: np.ndarray) -> float:
    """Largest singular value of a 2x2 ``affine`` (closed form: ``np.linalg.norm(a, 2)`` runs an
    SVD, ~0.5 ms per call with its overhead, a third of a tracked measurement)."""
    (a, b), (c, d) = affine.tolist()
    return _singular_values(a, b, c, d)[0]


def _template_inside_px(model, affine: np.ndarray) -> float:
    """How far inside the image a guess must lie for a window to reach past the border, px
    (the template's half size seen through ``affine`` + :data:`BORDER_TEMPLATE_MARGIN_PX`)."""
    return template_size_px(model.radius_px * _affine_scale(affine)) // 2 + BORDER_TEMPLATE_MARGIN_PX


# ----------------------------------------------------------------------------- detectors

def detect_correlation(image, uv_guess_px, model, search_radius_px=DEFAULT_SEARCH_RADIUS_PX, prev_affine=None,
                       blur_px=None):
    """Normalised cross-correlation with a parabolic subpixel peak fit.

    The template (``model.template`` or a rendered one, seen through ``prev_affine`` if
    given) is matched with OpenCV's ``TM_CCOEFF_NORMED`` within ``search_radius_px`` of the
    guess; the integer peak is refined by a 1-D parabola along each axis. The centre is
    the image point under the template's centre pixel (quadrant: line crossing; dot:
    disc centre).

    Parameters
    ----------
    image : ndarray, shape (h, w)
    uv_guess_px : (float, float)
        Guessed centre, px.
    model : TargetModel
    search_radius_px : float
        Largest distance of the centre from the guess, px.
    prev_affine : ndarray, shape (2, 2), optional
        Last known local affine of the target (image px per template px).
    blur_px : (float, float), optional
        The target's displacement during the exposure (image px, its velocity times the
        shutter fraction): the template is smeared by it (:func:`motion_blur_template`), so
        a motion-blurred target is matched by a motion-blurred template and the centre found is
        its position at mid-exposure. None: no motion blur.

    Returns
    -------
    Detection or None
        ``quality`` is the NCC peak value clipped to [0, 1]. None near the border or when
        the peak lies on the edge of the search area.
    """
    img = _check_image(image)
    u, v = _check_uv(uv_guess_px)
    a0 = _check_affine(prev_affine)
    tmpl = warp_template(blurred_template(model, a0, blur_px), a0)
    found = _ncc_search(img, u, v, tmpl, search_radius_px, inside_px=_template_inside_px(model, a0))
    if found is None:
        return None
    fu, fv, peak = found
    return Detection(fu, fv, float(np.clip(peak, 0.0, 1.0)))


def detect_centre_of_gravity(image, uv_guess_px, model, search_radius_px=DEFAULT_SEARCH_RADIUS_PX,
                             prev_affine=None):
    """Thresholded intensity centroid.

    In a circular window of radius ``1.3 r * |prev_affine| + 1.5`` px around the current
    estimate, each pixel weighs ``max(0, t - I)`` (``polarity="dark"``) or
    ``max(0, I - t)`` (``"bright"``), where the threshold ``t`` lies 5 % of the window's
    contrast from the background level; the window is re-centred on the centroid until it
    moves less than 2e-4 px. Quadrant target: the centroid of the two black quarter discs
    (the line crossing, by point symmetry); dot: the centroid of the dot (its centre).
    The window must hold the whole target and nothing else dark (bright).

    Parameters, Returns
    -------------------
    As :func:`detect_correlation`; ``quality`` is the point symmetry of the window about
    the result (1 = perfectly symmetric). None near the border, without contrast, or when
    the centroid leaves the search radius.
    """
    img = _check_image(image)
    u, v = _check_uv(uv_guess_px)
    scale = _affine_scale(_check_affine(prev_affine))
    radius_w = COG_WINDOW_FACTOR * model.radius_px * max(scale, 1.0) + COG_WINDOW_MARGIN_PX
    half = math.ceil(radius_w + search_radius_px + 1)
    iu, iv = int(round(u)), int(round(v))
    win = _cut(img, iu, iv, half)
    if win is None:
        return None
    dark = model.polarity == "dark"
    grid_v, grid_u = np.mgrid[-half:half + 1, -half:half + 1].astype(np.float32)
    grid_u += iu
    grid_v += iv
    cu, cv = u, v
    thr = None
    for _ in range(ITER_MAX):
        inside = (grid_u - cu) ** 2 + (grid_v - cv) ** 2 <= radius_w * radius_w
        vals = win[inside]
        if thr is None:
            lo, hi = np.percentile(vals, [2.0, 98.0])
            if hi - lo < MIN_CONTRAST_DN:
                return None
            thr = hi - COG_THRESHOLD_FRACTION * (hi - lo) if dark else lo + COG_THRESHOLD_FRACTION * (hi - lo)
        w = np.maximum(thr - vals, 0.0) if dark else np.maximum(vals - thr, 0.0)
        wsum = float(w.sum())
        if wsum <= 0:
            return None
        nu = float(np.dot(w, grid_u[inside])) / wsum
        nv = float(np.dot(w, grid_v[inside])) / wsum
        step = math.hypot(nu - cu, nv - cv)
        cu, cv = nu, nv
        if math.hypot(cu - u, cv - v) > search_radius_px:
            return None
        if step < ITER_STEP_TOL_PX:
            break
    q = _symmetry_quality(win[None], cu - iu + half, cv - iv + half, min(radius_w, half - search_radius_px - 2))
    return Detection(cu, cv, q)


def detect_quadrant_symmetry(image, uv_guess_px, model, search_radius_px=DEFAULT_SEARCH_RADIUS_PX,
                             prev_affine=None):
    """Centre of point symmetry of the target pattern.

    Finds ``c`` minimising ``sum_x (I(c + x) - I(c - x))^2`` over integer offsets ``x``
    with ``|x| <= 1.25 r * |prev_affine| + 1`` px (bilinear interpolation, Gauss-Newton
    with image gradients). A quadrant pattern, a dot and every affine view of either are
    point-symmetric about their centre (quadrant: the line crossing; dot: the disc
    centre), so the fit needs no template and no knowledge of rotation or tilt. For a
    guess that may be off by more than 1 px it starts from the peak of the correlation of
    the window with its own 180-degree rotation (which lies at twice the offset).

    The window is a disc, or, when ``prev_affine`` foreshortens the target below
    :data:`SYM_ELLIPSE_MIN_RATIO`, that disc seen through ``prev_affine`` (scaled to a largest
    singular value of 1), in the fit, the coarse search and the quality: an ellipse is
    point-symmetric too, and it keeps a tilted target's surroundings (the head's silhouette
    beside a side target) out of the fit. The seed passes the shape hypothesis it was measured
    through (:mod:`mdh_core.track.seeding`), and the tracker carries it.

    Parameters, Returns
    -------------------
    As :func:`detect_correlation`; ``quality`` is the point symmetry (1 = perfect). None
    near the border, without contrast, or when the fit leaves the search radius.
    """
    img = _check_image(image)
    u, v = _check_uv(uv_guess_px)
    scale = _affine_scale(_check_affine(prev_affine))
    radius_s = SYM_WINDOW_FACTOR * model.radius_px * max(scale, 1.0) + SYM_WINDOW_MARGIN_PX
    # The coarse search shifts the flipped window by up to twice the search radius.
    half = math.ceil(radius_s + 2.0 * search_radius_px + 2)
    iu, iv = int(round(u)), int(round(v))
    win = _cut(img, iu, iv, half)
    coarse = search_radius_px >= COARSE_SEARCH_MIN_RADIUS_PX
    if win is None:
        # Near the border the coarse search's slack (twice the search radius) leaves the image: the
        # fit alone, from the guess, in the window it needs (Blender far_side cam_side C11, radius
        # 10.9 px, 23 px from the border, was lost from frame 2 on).
        half = math.ceil(radius_s + search_radius_px) + SYM_FIT_SLACK_PX
        win = _cut(img, iu, iv, half)
        coarse = False
        if win is None:
            return None
    if float(win.max() - win.min()) < MIN_CONTRAST_DN:
        return None
    cu, cv = u - iu + half, v - iv + half          # window coordinates
    shape = _symmetry_window_shape(_check_affine(prev_affine))
    if coarse:
        rs = math.ceil(radius_s)
        inner = np.ascontiguousarray(win[half - rs:half + rs + 1, half - rs:half + rs + 1][::-1, ::-1])
        if shape is None:
            res = cv2.matchTemplate(win, inner, cv2.TM_CCOEFF_NORMED)
        else:   # the elliptic window (point-symmetric: its flip is itself), padded to the square
            m = np.zeros(inner.shape, dtype=np.float32)
            rho, ell = _disc_mask(radius_s, shape)
            m[rs - rho:rs + rho + 1, rs - rho:rs + rho + 1] = ell
            res = cv2.matchTemplate(win, inner, cv2.TM_CCOEFF_NORMED, mask=m)
            res = np.nan_to_num(res, nan=-1.0, posinf=-1.0, neginf=-1.0)
        _, _, _, (j, i) = cv2.minMaxLoc(res)
        if not (0 < i < res.shape[0] - 1 and 0 < j < res.shape[1] - 1):
            return None
        pj, pi = parabola_peak(res, i, j)
        # The flipped window matches at offset 2 d from the guess; the centre is at d.
        off = res.shape[0] // 2
        cu, cv = half + 0.5 * (j + pj - off), half + 0.5 * (i + pi - off)
    gv, gu = np.gradient(win)
    stack = np.stack([win, gu, gv])
    rho, mask = _disc_mask(radius_s, shape)
    lo, hi = rho + 1, win.shape[0] - rho - 3
    for _ in range(ITER_MAX):
        if not (lo <= cu <= hi and lo <= cv <= hi):
            return None
        smp = _sampled_square(stack, cu, cv, rho)
        # residual I(c+x) - I(c-x) and its derivative wrt c: grad I(c+x) - grad I(c-x)
        diff = (smp - smp[:, ::-1, ::-1])[:, mask]
        res_, ju, jv = diff[0], diff[1], diff[2]
        a11, a12, a22 = float(ju @ ju), float(ju @ jv), float(jv @ jv)
        b1, b2 = float(ju @ res_), float(jv @ res_)
        det = a11 * a22 - a12 * a12
        if not det > 1e-12 * max(1.0, a11 + a22) ** 2:
            return None
        su = -(a22 * b1 - a12 * b2) / det
        sv = -(a11 * b2 - a12 * b1) / det
        n = math.hypot(su, sv)
        if n > 1.0:                               # keep Gauss-Newton steps within a pixel
            su, sv = su / n, sv / n
        cu += su
        cv += sv
        if n < ITER_STEP_TOL_PX:
            break
    fu, fv = cu - half + iu, cv - half + iv
    if math.hypot(fu - u, fv - v) > search_radius_px or not (lo <= cu <= hi and lo <= cv <= hi):
        return None
    q = _symmetry_quality(stack, cu, cv, radius_s, shape)
    return Detection(fu, fv, q)


@dataclass(frozen=True)
class _LkTemplate:
    """Precomputed inverse-compositional data of one template."""
    template: np.ndarray      # kept so that its id stays valid while cached
    xs: np.ndarray            # (N,) template offsets of the used pixels, px
    ys: np.ndarray
    t: np.ndarray             # (N,) template values
    t_c: np.ndarray           # (N,) template values minus their mean
    t_mean: float
    t_ss: float               # sum of t_c ** 2
    g: np.ndarray             # (6, N) (H + damping)^-1 SD^T
    proj: np.ndarray          # (8, N) rows: g, t_c, ones (one matmul per iteration)
    xy: np.ndarray            # (2, N) xs, ys
    g_t: np.ndarray           # (6,) g @ t
    g_sum: np.ndarray         # (6,) g @ ones
    g_t_list: list            # g_t, g_sum as Python floats (the per-iteration 2x2 algebra)
    g_sum_list: list
    extent: float             # largest |offset| used, px
    rows: np.ndarray          # (10, N) xs, ys and proj stacked (the batched fits' per-sample data)


_LK_CACHE: "OrderedDict[tuple, _LkTemplate]" = OrderedDict()
_ADD_REDUCE = np.add.reduce


def _lk_prepare(t: np.ndarray, kind: str) -> _LkTemplate:
    """Inverse-compositional data of template ``t`` (cached while ``t`` lives).

    For a dot the image cannot tell the rotation, so the warp increments are restricted to
    symmetric 2x2 parts (d01 = d10); the rotation then stays that of ``prev_affine``.
    """
    hit = _LK_CACHE.get((id(t), kind))
    if hit is not None and hit.template is t:
        return hit
    h = t.shape[0] // 2
    ty, tx = np.gradient(t.astype(np.float64))
    mag = np.hypot(tx, ty)
    mask = mag > LK_GRADIENT_FRACTION * mag.max() if mag.max() > 0 else np.zeros_like(mag, bool)
    valid = blurred_valid_mask(t)
    if valid is not None:
        mask &= valid
    mask[[0, -1], :] = False
    mask[:, [0, -1]] = False
    if np.count_nonzero(mask) < LK_MIN_PIXELS:
        mask[:] = False                 # nothing to fit (a blur longer than the trusted ground)
    yy, xx = np.mgrid[-h:h + 1, -h:h + 1].astype(np.float64)
    x, y, gx, gy = xx[mask], yy[mask], tx[mask], ty[mask]
    if _shift_only(t):
        # Smeared (MOTION_BLUR_FREEZE_RADII): fit the shift only, the 2x2 part stays at prev_affine.
        sd = np.stack([gx, gy], axis=1)
        expand = np.array([[0, 0], [0, 0], [0, 0], [0, 0], [1, 0], [0, 1]], float)
    elif kind == "dot":
        # Parameters (d00, s, d11, du, dv) with d01 = d10 = s; expand to 6 rows afterwards.
        sd = np.stack([gx * x, gx * y + gy * x, gy * y, gx, gy], axis=1)
        expand = np.array([[1, 0, 0, 0, 0], [0, 1, 0, 0, 0], [0, 1, 0, 0, 0],
                           [0, 0, 1, 0, 0], [0, 0, 0, 1, 0], [0, 0, 0, 0, 1]], float)
    else:
        sd = np.stack([gx * x, gx * y, gy * x, gy * y, gx, gy], axis=1)     # (N, 6)
        expand = np.eye(6)
    hess = sd.T @ sd
    hess += LK_DAMPING * np.diag(np.diag(hess))
    if x.size == 0:
        hess += np.eye(hess.shape[0])   # empty fit (detect returns None): keep solve() defined
    vals = t[mask].astype(np.float64)
    t_mean = float(vals.mean()) if vals.size else 0.0     # empty: no "mean of empty slice" warning
    tc = vals - t_mean
    g = expand @ np.linalg.solve(hess, sd.T)                             # (6, N)
    proj = np.vstack([g, tc[None, :], np.ones((1, x.size))])
    prep = _LkTemplate(template=t, xs=x, ys=y, t=vals, t_c=tc, t_mean=t_mean, t_ss=float(tc @ tc),
                       g=g, proj=proj, xy=np.vstack([x, y]), rows=np.vstack([x, y, proj]),
                       g_t=g @ vals, g_sum=g.sum(axis=1), g_t_list=(g @ vals).tolist(),
                       g_sum_list=g.sum(axis=1).tolist(),
                       extent=float(np.max(np.abs(np.concatenate([x, y])))) if x.size else 0.0)
    _LK_CACHE[(id(t), kind)] = prep
    while len(_LK_CACHE) > TEMPLATE_CACHE_SIZE:
        _LK_CACHE.popitem(last=False)
    return prep


def detect_correlation_advanced(image, uv_guess_px, model, search_radius_px=DEFAULT_SEARCH_RADIUS_PX,
                                prev_affine=None, blur_px=None, before_cut=None):
    """Least-squares template matching with an affine warp and gain/bias.

    Fits ``I(c + A x) = gain * T(x) + bias`` over the template pixels ``x`` (offsets from
    the template's centre pixel) for the centre ``c`` (2), the local affine ``A`` (4) and
    ``gain``, ``bias``, by inverse-compositional Gauss-Newton (Baker & Matthews 2004),
    gain and bias solved in closed form each iteration. Started at ``c`` = guess and
    ``A = prev_affine`` (identity if None); when ``search_radius_px >= 1`` a coarse NCC
    search with the template seen through ``prev_affine`` comes first. The centre is the
    image point ``c`` of the template's centre pixel (quadrant: line crossing; dot: disc
    centre), exact under rotation, scale, shear and foreshortening of the target as long
    as ``prev_affine`` is within about 20 degrees and 20 % of the truth.

    Motion blur (``blur_px``, as :func:`detect_correlation`): the template is smeared along
    ``prev_affine^-1 blur_px`` in template px *before* the coarse NCC search and the fit, so the
    blurred template seen through the affine is the pattern smeared along ``blur_px`` in the
    image; the quality is the correlation with that blurred template. The kernel is
    point-symmetric, so the centre is the position at mid-exposure.

    Parameters, Returns
    -------------------
    As :func:`detect_correlation`; ``quality`` is the final normalised correlation of the
    warped image with the template, ``affine`` the fitted ``A``. ``before_cut(boxes)``, if
    given, is called with the pixel box ``(u0, v0, u1, v1)`` (end excluded) of each window
    before it is cut from ``image`` (the coarse search's, then the fit's): all the pixels read
    (a frame decoded on demand, :class:`mdh_core.io.regions.LazyFrame`). None near the border, if
    the fit diverges (gain <= 0, ``A`` changes by more than a factor 2, the centre leaves
    the search radius) or the coarse search peak lies on the edge of the search area.
    """
    img = _check_image(image)
    u, v = _check_uv(uv_guess_px)
    a0 = _check_affine(prev_affine)
    tmpl = blurred_template(model, a0, blur_px)
    prep = _lk_prepare(tmpl, model.kind)
    if prep.xs.size < LK_MIN_PIXELS:
        return None
    cu, cv = u, v
    inside = _template_inside_px(model, a0)
    if search_radius_px >= COARSE_SEARCH_MIN_RADIUS_PX:
        warped = warp_template(tmpl, a0)
        if before_cut is not None:      # the window of _ncc_search
            reach = warped.shape[0] // 2 + max(1, math.ceil(search_radius_px)) + 1
            iu, iv = int(round(u)), int(round(v))
            before_cut(((iu - reach, iv - reach, iu + reach + 1, iv + reach + 1),))
        valid = blurred_valid_mask(tmpl)
        if valid is None:
            found = _ncc_search(img, u, v, warped, search_radius_px, inside_px=inside)
        else:
            vmask = (warp_template(valid.astype(np.float32), a0) > 0.5).astype(np.float32)
            found = _ncc_search(img, u, v, warped, search_radius_px, mask=vmask, inside_px=inside)
        if found is None:
            # The whole square template fails where the target's surround is not the card's
            # white (a dark background close to the disc): correlate over the disc only.
            mask = affine_disc_mask(warped.shape[0], COARSE_MASK_RADII * model.radius_px,
                                    tuple(a0.ravel().tolist()))
            found = _ncc_search(img, u, v, warped, search_radius_px, mask=mask, inside_px=inside)
        if found is None:
            return None
        cu, cv = found[0], found[1]
    if before_cut is not None:
        before_cut((_lk_box(cu, cv, a0, prep),))
    st = _lk_start(img, u, v, cu, cv, a0, prep, inside, search_radius_px)
    if st is None:
        return None
    iw = None
    for _ in range(LK_MAX_ITER):
        if not st.inside():
            return None
        pos = np.array([[st.m00, st.m01], [st.m10, st.m11]]) @ prep.xy
        pos += ((st.pu,), (st.pv,))
        iw = _bilinear_flat(st.flat, st.width, pos)
        done = st.update((prep.proj @ iw).tolist())
        if done is None:
            return None
        if done:
            break
    st.model = model
    st.base = 0
    return _polished([st.finish(iw)], [st], [st.flat], img.shape)[0]


class _LkState:
    """One inverse-compositional fit in progress (:func:`detect_correlation_advanced`): the warp
    (2x2 ``m``, centre ``pu, pv`` in window px) and its window. Plain Python floats: numpy's
    per-call overhead dominates the 2x2 algebra at this size."""
    __slots__ = ("base", "flat", "g_sum", "g_t", "half", "iu", "iv", "m00", "m01", "m10", "m11", "model", "prep",
                 "pu", "pv", "radius", "s0_max", "s0_min", "u", "v", "width")

    def inside(self) -> bool:
        """Whether every sample position lies in the window ([0, 2 half - 1) along each axis):
        |x|, |y| <= extent over the used pixels bounds them (affine warp)."""
        ext, limit = self.prep.extent, 2 * self.half - 1
        reach_u = (abs(self.m00) + abs(self.m01)) * ext
        reach_v = (abs(self.m10) + abs(self.m11)) * ext
        return not (self.pu - reach_u < 0 or self.pv - reach_v < 0 or self.pu + reach_u >= limit
                    or self.pv + reach_v >= limit)

    def update(self, r) -> bool | None:
        """One Gauss-Newton step from ``r`` = ``proj @ iw`` (8 floats, :class:`_LkTemplate`):
        True when converged, False to go on, None when the fit failed (gain <= 0)."""
        prep = self.prep
        gain = r[6] / prep.t_ss                        # t_c has zero mean
        if not gain > 0:
            return None
        bias = r[7] / prep.xs.size - gain * prep.t_mean
        # d = g @ ((iw - bias) / gain - t), expanded so that only one matmul touches N values;
        # the 6 entries in Python floats (the same IEEE operations as numpy's, without its overhead).
        inv_gain = 1.0 / gain
        g_sum, g_t = self.g_sum, self.g_t
        # d00 d01 d10 d11 du dv, written out (a comprehension's call cost more than its arithmetic)
        d0 = (r[0] - bias * g_sum[0]) * inv_gain - g_t[0]
        d1 = (r[1] - bias * g_sum[1]) * inv_gain - g_t[1]
        d2 = (r[2] - bias * g_sum[2]) * inv_gain - g_t[2]
        d3 = (r[3] - bias * g_sum[3]) * inv_gain - g_t[3]
        d4 = (r[4] - bias * g_sum[4]) * inv_gain - g_t[4]
        d5 = (r[5] - bias * g_sum[5]) * inv_gain - g_t[5]
        # W(x; p) <- W(x; p) o W(x; d)^-1 : A <- A inc^-1, c <- c - A inc^-1 (du, dv)
        i00, i11 = 1.0 + d0, 1.0 + d3
        det = i00 * i11 - d1 * d2
        j00, j01, j10, j11 = i11 / det, -d1 / det, -d2 / det, i00 / det
        m00, m01, m10, m11 = self.m00, self.m01, self.m10, self.m11
        m00, m01, m10, m11 = (m00 * j00 + m01 * j10, m00 * j01 + m01 * j11,
                              m10 * j00 + m11 * j10, m10 * j01 + m11 * j11)
        self.m00, self.m01, self.m10, self.m11 = m00, m01, m10, m11
        shift_u = m00 * d4 + m01 * d5
        shift_v = m10 * d4 + m11 * d5
        self.pu -= shift_u
        self.pv -= shift_v
        return (abs(shift_u) < LK_STEP_TOL_PX and abs(shift_v) < LK_STEP_TOL_PX
                and max(abs(d0), abs(d1), abs(d2), abs(d3)) < LK_STEP_TOL_AFFINE)

    def finish(self, iw) -> Detection | None:
        """The detection from the fitted warp and the last samples ``iw`` (None if it diverged:
        the centre left the search radius, or the 2x2 part changed by more than
        :data:`LK_MAX_AFFINE_CHANGE`)."""
        fu, fv = self.pu - self.half + self.iu, self.pv - self.half + self.iv
        if math.hypot(fu - self.u, fv - self.v) > self.radius + 0.5:
            return None
        m00, m01, m10, m11 = self.m00, self.m01, self.m10, self.m11
        s_max, s_min = _singular_values(m00, m01, m10, m11)
        if s_max > LK_MAX_AFFINE_CHANGE * self.s0_max or s_min < self.s0_min / LK_MAX_AFFINE_CHANGE:
            return None
        prep = self.prep
        iwc = iw - float(_ADD_REDUCE(iw)) / prep.xs.size      # = iw.sum(), without its wrapper
        den = math.sqrt(float(iwc @ iwc) * prep.t_ss)
        q = min(1.0, max(0.0, float(iwc @ prep.t_c) / den)) if den > 0 else 0.0
        return Detection(fu, fv, q, affine=np.array([[m00, m01], [m10, m11]]))


#: correlation_advanced: the inverse-compositional fit of a rendered model is followed by the
#: forward fit of the model over the image's own pixels (:mod:`mdh_core.track.model_fit`), which
#: removes its interpolation bias. False: the inverse-compositional fit alone (studies, tests).
MODEL_FIT = True
#: ... also for a motion-smeared target (its model smeared too, the scale of its warp fitted), while
#: its smear is shorter than this many model radii (template px); a longer smear keeps the first
#: fit. Measured on the Blender renders against the truth (onboard, onboard_hard, crash_hard,
#: crash_hard_raw, far_side head targets, binned by smear): below 0.5 radii 0.074-0.089 -> 0.067-0.088
#: px RMS; 0.5-1 radii 0.076-0.127 -> 0.078-0.121 px; beyond 1 radius (onboard) 0.148 -> 0.153 px,
#: 4 of 48 target-frames lost and one re-acquired 0.6 px off (few trusted pixels: the fit wanders).
SMEAR_FIT_MAX_RADII = 1.0
#: The smear of a model-fitted target's fine model is rounded to this step (template px), so that
#: frames of similar smear share one (the kernel stays point-symmetric: the rounding cannot move
#: the centre); a new fine model costs ~1.5 ms, a new smear each frame of a target.
SMEAR_FIT_STEP_PX = 0.25


@contextmanager
def model_fit_enabled(flag: bool):
    """:data:`MODEL_FIT` set to ``flag`` within the block (the case's ``[tracking] model_fit``)."""
    global MODEL_FIT
    previous, MODEL_FIT = MODEL_FIT, bool(flag)
    try:
        yield
    finally:
        MODEL_FIT = previous


def _polished(dets: list, states: list, srcs: list, image_shape) -> list:
    """The inverse-compositional detections ``dets`` of the fits ``states`` refined by the forward
    fit of their models over the image's own pixels (:func:`mdh_core.track.model_fit.polish_many`),
    for rendered models; a detection stays as it is for a template cut from an image, or where that
    fit cannot be made. ``srcs[i]`` (1-D) holds the window of ``states[i]`` from its ``base``; a
    window padded over the border of the image (``image_shape``: h, w) is fitted over its image
    pixels only."""
    jobs, where = [], []
    for i, (det, st) in enumerate(zip(dets, states)):
        model = st.model
        if det is None or model.template is not None or not MODEL_FIT:
            continue
        tmpl = st.prep.template
        info = _BLURRED_VALID.get(id(tmpl))
        # A smeared target's model is smeared too, and its warp's scale is fitted with the centre:
        # its warp is held from before the smear (MOTION_BLUR_FREEZE_RADII), and on the onboard
        # Blender renders it was up to 20 % off the target's size. A template of the smear's trusted
        # pixels, smeared or not, keeps its ground mask.
        smeared = info is not None and bool(info[2][0] or info[2][1])
        if smeared and math.hypot(*info[2]) >= SMEAR_FIT_MAX_RADII * model.radius_px:
            continue
        blur = None if info is None else info[2]
        half_t = tmpl.shape[0] // 2
        (a00, a01), (a10, a11) = det.affine.tolist()
        fine = model_fit.fine_model(model.kind, model.radius_px, model.polarity, model.angle_deg,
                                    model_fit.PSF_PX, half_t,
                                    model_fit.scale_bin(math.sqrt(abs(a00 * a11 - a01 * a10))),
                                    smear_tpl_px=_rounded(blur, SMEAR_FIT_STEP_PX) if smeared else None)
        h_img, w_img = image_shape[:2]
        jobs.append(model_fit.Job(
            src=srcs[i], base=st.base, width=st.width, size=2 * st.half + 1,
            inside=(max(0, st.half - st.iu), max(0, st.half - st.iv),
                    min(2 * st.half, w_img - 1 - st.iu + st.half), min(2 * st.half, h_img - 1 - st.iv + st.half)),
            centre_uv=(det.u - st.iu + st.half, det.v - st.iv + st.half), affine=det.affine, fine=fine,
            half_px=half_t, blur_tpl_px=blur, fit_scale=smeared,
            ground_radius=None if info is None else MOTION_BLUR_GROUND_RADII * model.radius_px))
        where.append(i)
    if not jobs:
        return dets
    out = list(dets)
    for i, res in zip(where, model_fit.polish_many(jobs, LK_GRADIENT_FRACTION)):
        if res is not None:
            st, (fu, fv) = states[i], res
            # The quality and the affine stay the inverse-compositional fit's (the forward fit holds
            # the affine). The quality: its correlation over the template's pixels drops where a
            # target is partly covered (the forward fit's, weighted by the model's gradient, sees
            # less of the cover: the fastcase crash's cam_0 C01, half under another card, was taken
            # at the re-acquisition quality, 2.8 px off).
            out[i] = Detection(fu - st.half + st.iu, fv - st.half + st.iv, dets[i].quality, affine=dets[i].affine)
    return out


def _lk_half(prep, s0_max) -> int:
    """Half size of the window of a fit (:func:`_lk_start`), px."""
    return math.ceil(prep.extent * math.sqrt(2.0) * s0_max + 4.0)


def _lk_box(cu, cv, a0, prep, s0_max=None) -> tuple:
    """Pixel box ``(u0, v0, u1, v1)`` (end excluded) of the window :func:`_lk_start` cuts
    (``s0_max``: the largest singular value of ``a0``, if known)."""
    if s0_max is None:
        (a, b), (c, d) = a0.tolist()
        s0_max = _singular_values(a, b, c, d)[0]
    half = _lk_half(prep, s0_max)
    iu, iv = int(round(cu)), int(round(cv))
    return iu - half, iv - half, iu + half + 1, iv + half + 1


def _lk_start(img, u, v, cu, cv, a0, prep, inside, search_radius_px) -> _LkState | None:
    """The fit of :func:`detect_correlation_advanced` started at centre (cu, cv) and 2x2 ``a0``,
    with its window cut from ``img`` (None when the window leaves the image)."""
    st = _lk_state(u, v, cu, cv, a0.ravel().tolist(), prep, search_radius_px)
    win = _cut(img, st.iu, st.iv, st.half, inside)
    if win is None:
        return None
    st.flat = win.astype(np.float64).ravel()     # float64: no mixed-type arithmetic later
    st.width = win.shape[1]
    return st


def _lk_state(u, v, cu, cv, m, prep, search_radius_px, s0=None) -> _LkState:
    """The fit of :func:`_lk_start` without its window (``flat``, ``width`` unset), its 2x2 started
    at ``m`` (4 floats, row-major); ``s0``: the singular values of ``m`` if known."""
    m00, m01, m10, m11 = m
    s0_max, s0_min = _singular_values(m00, m01, m10, m11) if s0 is None else s0
    half = _lk_half(prep, s0_max)
    iu, iv = int(round(cu)), int(round(cv))
    st = _LkState()
    st.m00, st.m01, st.m10, st.m11 = m00, m01, m10, m11
    # Window coordinates of the centre; sample positions must stay in [0, 2 half - 1).
    st.pu, st.pv = cu - iu + half, cv - iv + half
    st.half, st.iu, st.iv = half, iu, iv
    st.prep, st.s0_max, st.s0_min = prep, s0_max, s0_min
    st.u, st.v, st.radius = u, v, search_radius_px
    st.g_sum, st.g_t = prep.g_sum_list, prep.g_t_list
    return st


def detect_correlation_advanced_many(image, uv_guesses_px, models, search_radius_px, prev_affines,
                                     blurs_px=None, before_cut=None) -> list:
    """:func:`detect_correlation_advanced` of several targets of one frame, their Gauss-Newton
    iterations run together.

    The same fits as one call per target (equal to ~1e-12 px: only the summation order of
    the sample sums differs), for the tracking loop's steady targets: at a few hundred template
    pixels per target numpy's per-call overhead is the cost of an iteration, so every iteration
    samples and sums the windows of all targets still running in one go (the samples of each
    target gathered from its own window, summed per target with ``np.add.reduceat``) and
    only the 2x2 algebra runs per target. A search radius of
    :data:`COARSE_SEARCH_MIN_RADIUS_PX` or more (a coarse NCC search first) runs one call per
    target.

    Parameters
    ----------
    image : ndarray, shape (h, w)
    uv_guesses_px : sequence of (float, float)
        Guessed centres, px, one per target.
    models : sequence of TargetModel
    search_radius_px : float
        As :func:`detect_correlation_advanced`, for every target.
    prev_affines : sequence of (ndarray (2, 2) or None)
    blurs_px : sequence of ((float, float) or None), optional
    before_cut : callable, optional
        ``before_cut(boxes)`` is called once, before any window is cut from ``image``, with the
        pixel boxes ``(u0, v0, u1, v1)`` (end excluded) of all the windows: all the pixels
        the fits read (a frame decoded on demand: :class:`mdh_core.io.regions.LazyFrame`).
        With a coarse search radius (one call per target) the box is the whole image.

    Returns
    -------
    list of (Detection or None)
        One per target, in order.
    """
    img = _check_image(image)
    n_targets = len(models)
    if len(uv_guesses_px) != n_targets or len(prev_affines) != n_targets or (
            blurs_px is not None and len(blurs_px) != n_targets):
        raise MdhInputError(f"detect_correlation_advanced_many: {len(uv_guesses_px)} guesses, {n_targets} models, "
                            f"{len(prev_affines)} affines" + ("" if blurs_px is None else f", {len(blurs_px)} blurs"))
    blurs_px = [None] * n_targets if blurs_px is None else blurs_px
    if search_radius_px >= COARSE_SEARCH_MIN_RADIUS_PX:
        if before_cut is not None:
            before_cut(((0, 0, img.shape[1], img.shape[0]),))
        return [detect_correlation_advanced(img, uv, m, search_radius_px, a, b)
                for uv, m, a, b in zip(uv_guesses_px, models, prev_affines, blurs_px)]
    out = [None] * n_targets
    todo = []                       # (index, state, inside) of the fits to start
    for k in range(n_targets):
        u, v = _check_uv(uv_guesses_px[k])
        a0 = _check_affine(prev_affines[k])
        model = models[k]
        prep = _lk_prepare(blurred_template(model, a0, blurs_px[k]), model.kind)
        if prep.xs.size < LK_MIN_PIXELS:
            continue
        m = a0.ravel().tolist()
        s0 = _singular_values(*m)
        # = _template_inside_px(model, a0), its scale computed once here
        inside = template_size_px(model.radius_px * s0[0]) // 2 + BORDER_TEMPLATE_MARGIN_PX
        st = _lk_state(u, v, u, v, m, prep, search_radius_px, s0)
        st.model = model
        todo.append((k, st, inside))
    if before_cut is not None and todo:     # the windows' boxes (= _lk_box)
        before_cut([(st.iu - st.half, st.iv - st.half, st.iu + st.half + 1, st.iv + st.half + 1)
                    for _, st, _ in todo])
    # The samples are gathered straight from the frame (no window copied out of it) where the
    # fit's window lies inside the image and the frame's values are exact in float32 (what a
    # cut window holds): the same float64 values, so the same fits bit for bit. Windows over
    # the border (edge pixels repeated) and other frames are cut, as one call does.
    h_img, w_img = img.shape
    direct = img.dtype in _DIRECT_DTYPES and img.flags.c_contiguous
    on_frame, cut = [], []          # (index, state)
    for k, st, inside in todo:
        half, iu, iv = st.half, st.iu, st.iv
        if direct and iu >= half and iv >= half and iu + half < w_img and iv + half < h_img:
            st.base, st.width = (iv - half) * w_img + iu - half, w_img
            on_frame.append((k, st))
            continue
        win = _cut(img, iu, iv, half, inside)
        if win is not None:
            st.flat, st.width = win.astype(np.float64).ravel(), win.shape[1]
            cut.append((k, st))
    srcs = [None] * n_targets
    if on_frame:
        _lk_iterate(img.reshape(-1), on_frame, out, srcs, w_img)
    if cut:
        sizes = np.array([st.flat.size for _, st in cut], np.intp)
        for (_, st), b in zip(cut, (np.cumsum(sizes) - sizes).tolist()):
            st.base = b
        _lk_iterate(np.concatenate([st.flat for _, st in cut]), cut, out, srcs)
    done = [k for k in range(n_targets) if out[k] is not None]
    if done:
        states = {k: st for k, st, _ in todo}
        for k, det in zip(done, _polished([out[k] for k in done], [states[k] for k in done], [srcs[k] for k in done],
                                          img.shape)):
            out[k] = det
    return out


#: Frame dtypes whose values float32 holds exactly (the batched fits sample them in place).
_DIRECT_DTYPES = tuple(np.dtype(t) for t in (np.uint8, np.int8, np.uint16, np.int16, np.float16, np.float32))


def _lk_iterate(src, running, out, srcs, width=None) -> None:
    """The Gauss-Newton iterations of the fits ``running`` ((index, state) pairs) of
    :func:`detect_correlation_advanced_many`, run together; ``out[index]`` receives each result.

    ``src`` (1-D) holds every fit's window: the window of ``st`` starts at ``src[st.base]``, rows
    ``st.width`` apart (``width``: the same for all, the frame's). The per-sample data of all
    fits (template offsets, projections, window offsets) is stacked once; when fits finish,
    the rest is selected from it (one boolean mask) rather than rebuilt from the templates.
    ``srcs[index]`` receives ``src`` for each finished fit (its window, for the model fit).
    """
    states = [st for _, st in running]
    counts_all = np.array([st.prep.xs.size for st in states], np.intp)
    rows_all = np.concatenate([st.prep.rows for st in states], axis=1)         # (10, N): xs, ys, proj
    off_all = np.repeat(np.array([st.base for st in states], np.intp), counts_all)
    w_all = width if width is not None else np.repeat(np.array([st.width for st in states], np.intp), counts_all)
    quad = None if width is None else np.array([[0], [width], [1], [width + 1]], np.intp)
    as_float = src.dtype != np.float64
    running = [(k, st, j) for j, (k, st) in enumerate(running)]
    n_batch = -1
    running = [r for r in running if r[1].inside()]        # else None, as one call
    for it in range(LK_MAX_ITER):
        if not running:
            return
        if len(running) != n_batch:
            n_batch = len(running)
            if n_batch == len(states):
                rows, off, wrep, counts = rows_all, off_all, w_all, counts_all
            else:
                keep = np.zeros(len(states), bool)
                keep[[r[2] for r in running]] = True
                sel = np.repeat(keep, counts_all)
                rows, off, counts = rows_all[:, sel], off_all[sel], counts_all[keep]
                wrep = w_all if width is not None else w_all[sel]
            xs, ys, proj = rows[0], rows[1], rows[2:]
            starts = np.zeros(n_batch, np.intp)
            np.cumsum(counts[:-1], out=starts[1:])
            idx4 = off + quad if width is not None else np.stack([off, off + wrep, off + 1, off + wrep + 1])
            starts_l, counts_l = starts.tolist(), counts.tolist()
        par = np.array([[st.m00, st.m10, st.m01, st.m11, st.pu, st.pv] for _, st, _ in running]).T
        rep = np.repeat(par, counts, axis=1)                       # (6, N): per sample its fit's warp
        pos = rep[0:2] * xs
        pos += rep[2:4] * ys
        pos += rep[4:6]
        i0 = pos.astype(np.intp)        # = floor: the positions are >= 0 (inside())
        frac = pos - i0
        base = i0[1] * wrep
        base += i0[0]
        p = src.take(base + idx4)                                  # (4, N): p00, p10, p01, p11
        if as_float:
            p = p.astype(np.float64)
        left = p[:2]
        rows_uv = left + frac[0] * (p[2:] - left)
        top = rows_uv[0]
        iw = top + frac[1] * (rows_uv[1] - top)
        sums = np.add.reduceat(proj * iw, starts, axis=1).T.tolist()    # (n_running, 8)
        still = []
        last = it == LK_MAX_ITER - 1    # then as one call: finished from the last samples
        for j, r in enumerate(running):
            st = r[1]
            done = st.update(sums[j])
            if done is None:
                continue
            if done or last:
                s0 = starts_l[j]
                out[r[0]] = st.finish(iw[s0:s0 + counts_l[j]])
                srcs[r[0]] = src
            elif st.inside():           # else None, as one call (its next iteration's check)
                still.append(r)
        running = still


_DISPATCH = {
    "correlation": detect_correlation,
    "centre_of_gravity": detect_centre_of_gravity,
    "quadrant_symmetry": detect_quadrant_symmetry,
    "correlation_advanced": detect_correlation_advanced,
}


#: The detectors that model motion blur (``blur_px``); the others are point-symmetric fits that a
#: symmetric smear does not bias, and ignore it.
BLUR_ALGORITHMS = ("correlation", "correlation_advanced")


def detect(image, uv_guess_px, model, algorithm, search_radius_px=DEFAULT_SEARCH_RADIUS_PX, prev_affine=None,
           blur_px=None):
    """Measure one target centre with the named algorithm (see :data:`ALGORITHMS`).

    Parameters
    ----------
    image : ndarray, shape (h, w)
        Frame (uint8, uint16 with 12-bit data, or float).
    uv_guess_px : (float, float)
        Guessed (predicted) centre, px.
    model : TargetModel
    algorithm : str
        One of :data:`ALGORITHMS`.
    search_radius_px : float
        Largest distance of the centre from the guess, px.
    prev_affine : ndarray, shape (2, 2), optional
        Local affine from the previous detection of this target.
    blur_px : (float, float), optional
        Motion blur of the target during the exposure, image px (see
        :func:`detect_correlation`); used by :data:`BLUR_ALGORITHMS`, ignored by the others.

    Returns
    -------
    Detection or None
    """
    fn = _DISPATCH.get(algorithm)
    if fn is None:
        raise MdhInputError(f"tracking algorithm must be one of {ALGORITHMS}, got {algorithm!r}")
    if not isinstance(model, TargetModel):
        raise MdhInputError(f"target model must be a TargetModel, got {type(model).__name__}")
    if not (math.isfinite(search_radius_px) and search_radius_px > 0):
        raise MdhInputError(f"search radius must be positive, got {search_radius_px!r}")
    if fn is detect_correlation_advanced:
        # a frame decoded on demand (RAW video, mdh_core.io.regions): decoded in its windows only;
        # the other detectors read it through np.asarray, which decodes it whole
        image, before_cut = window_access(image)
        return fn(image, uv_guess_px, model, search_radius_px=search_radius_px, prev_affine=prev_affine,
                  blur_px=blur_px, before_cut=before_cut)
    if blur_px is not None and algorithm in BLUR_ALGORITHMS:
        return fn(image, uv_guess_px, model, search_radius_px=search_radius_px, prev_affine=prev_affine,
                  blur_px=blur_px)
    return fn(image, uv_guess_px, model, search_radius_px=search_radius_px, prev_affine=prev_affine)
