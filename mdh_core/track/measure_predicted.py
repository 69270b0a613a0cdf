"""Measuring an owner's targets at their predicted image positions in a seed frame.

Shared by the identification of :mod:`mdh_core.track.identify` (a pose from hints, a calibration or
the hint-free search) and the wand / line search of :mod:`mdh_core.track.line_search`: project the
owner's targets with a pose (:func:`project_owner`), measure one near its prediction
(:func:`measure_predicted`: :func:`mdh_core.track.seeding.seed_target`, or a chessboard X-corner,
:func:`measure_x_corner`), and drop two ids measured at one image point (:func:`drop_duplicates`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import cv2
import numpy as np

from mdh_core.errors import MdhInputError
from mdh_core.geometry.camera import project_points
from mdh_core.geometry.transforms import apply_transform
from mdh_core.track.seeding import seed_target

#: A measurement counts as confident at this detector quality or better (dimensionless, [0, 1]);
#: rendered synthetic targets reach 0.95-0.999, chessboard corners 0.9-0.99.
CONFIDENT_QUALITY = 0.8
#: Two targets measured closer than this are both rejected (one image target, two ids), px.
DUPLICATE_PX = 2.0
#: A target is predicted in view when its projection lies this far inside the image, px.
BORDER_MARGIN_PX = 3.0
#: Chessboard X-corners (``corner_half_window_px``): OpenCV ``cornerSubPix`` stops after this
#: many iterations or a step below this, px (as in OpenCV's calibration samples).
CORNER_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.01)


@dataclass(frozen=True)
class Measured:
    """A measurement: ``seed`` (u, v px, quality) and ``model`` (kind, polarity, radius_px), as a
    :class:`mdh_core.track.seeding.SeededTarget` has them (an X-corner's)."""

    seed: object
    model: object


@dataclass(frozen=True)
class MeasuredPoint:
    """An X-corner's centre, px, and quality (dimensionless)."""

    u: float
    v: float
    quality: float


@dataclass(frozen=True)
class MeasuredShape:
    """An X-corner's "model": kind ``x_corner``, polarity, and its half window as the radius, px."""

    kind: str
    polarity: str
    radius_px: float


def measure_x_corner(image, uv_px, half_window_px=5, search_radius_px=4.0):
    """A chessboard X-corner near ``uv_px``: OpenCV ``cornerSubPix`` and a point-symmetry quality.

    Parameters
    ----------
    image : ndarray, shape (h, w)
        Grey image.
    uv_px : (float, float)
        Predicted corner, px.
    half_window_px : int
        ``cornerSubPix`` half window, px (5: an 11 x 11 window).
    search_radius_px : float
        The corner must end within this distance of ``uv_px``, px.

    Returns
    -------
    (u, v, quality) or None
        Corner, px; quality = NCC of the window around it with the window turned by 180 deg
        (1 for an X-corner, -1 for a straight edge, ~0 for texture), clipped to [0, 1]. None when
        the corner leaves the search radius or the window the image.
    """
    img = np.ascontiguousarray(image, dtype=np.float32)
    h, w = img.shape[:2]
    hw = int(half_window_px)
    u0, v0 = float(uv_px[0]), float(uv_px[1])
    if not (hw + 1 <= u0 <= w - hw - 2 and hw + 1 <= v0 <= h - hw - 2):
        return None
    c = cv2.cornerSubPix(img, np.array([[[u0, v0]]], np.float32), (hw, hw), (-1, -1), CORNER_CRITERIA)
    u, v = (float(x) for x in c.reshape(2))
    if not (math.hypot(u - u0, v - v0) <= search_radius_px and hw + 1 <= u <= w - hw - 2 and hw + 1 <= v <= h - hw - 2):
        return None
    patch = cv2.getRectSubPix(img, (2 * hw + 1, 2 * hw + 1), (u, v)).astype(float)
    a = patch - patch.mean()
    b = a[::-1, ::-1]
    den = math.sqrt(float((a * a).sum() * (b * b).sum()))
    q = float((a * b).sum() / den) if den > 0 else 0.0
    return u, v, max(0.0, q)


def project_owner(T_cam_from_obj, pts_mm, K, dist):
    """Projections (N, 2) px and depths (N,) mm of ``pts_mm`` (N, 3) given in the object frame."""
    p_cam = apply_transform(T_cam_from_obj, np.asarray(pts_mm, dtype=float).reshape(-1, 3))
    return project_points(p_cam, K, dist), p_cam[:, 2]


def measure_predicted(image, tid, frame, uv_pred, algorithm, topts, radius_px, where, owner, corner_half_window_px=None):
    """Measure target ``tid`` near ``uv_pred``: (Detection, model) or None when not confident."""
    if corner_half_window_px is not None:
        m = measure_x_corner(image, uv_pred, corner_half_window_px, radius_px)
        if m is None or not m[2] >= max(CONFIDENT_QUALITY, topts.min_quality):
            return None
        return Measured(MeasuredPoint(*m), MeasuredShape("x_corner", "dark", float(corner_half_window_px)))
    try:
        st = seed_target(image, tid, frame, uv_pred, algorithm, replace(topts, seed_search_radius_px=radius_px),
                         where, owner, explain=False)
    except MdhInputError:
        return None
    if not st.seed.quality >= max(CONFIDENT_QUALITY, topts.min_quality):
        return None
    return st


def drop_duplicates(measured):
    """Remove every pair of targets measured at the same image point (two ids, one target)."""
    tids = list(measured)
    bad = set()
    for a in range(len(tids)):
        for b in range(a + 1, len(tids)):
            sa, sb = measured[tids[a]].seed, measured[tids[b]].seed
            if math.hypot(sa.u - sb.u, sa.v - sb.v) < DUPLICATE_PX:
                bad |= {tids[a], tids[b]}
    return {t: s for t, s in measured.items() if t not in bad}
