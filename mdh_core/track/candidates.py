"""Target candidates in a whole frame, without hints: saddles (quadrant targets) and blobs (dots).

Both come from the scale-normalised Hessian determinant of the frame smoothed at a few scales
(:data:`SCALES_PX`): ``D = sigma**4 (Lxx Lyy - Lxy**2)`` on the image scaled to [0, 1] by its own
range. A quadrant target's centre (two dark quarter discs touching) is a saddle, ``D`` strongly
negative; a dot's centre is a blob, ``D`` strongly positive (``Lxx + Lyy < 0``: bright, ``> 0``:
dark). Straight edges and smooth shading give ``D`` near 0. Local extrema of ``|D|`` above
:data:`MIN_RESPONSE` are kept, refined to subpixel by a parabola over the 3 x 3 neighbourhood,
and merged across scales and kinds within :data:`MERGE_PX` (the strongest kept; a saddle wins
over a blob at the same spot: a quadrant target's light carrier is itself a bright blob). A
candidate that fails the contrast or symmetry tests does not suppress a much stronger neighbour
(:data:`RESCUE_RATIO`): the faint rim saddles of a dark dot on a light carrier would hide the dot.

The candidates are positions for the hint-free pose search (:mod:`mdh_core.track.identify`),
good to about a pixel; each identified target is measured afterwards by the tracker's seeding.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

#: Gaussian scales searched, px. A quadrant target of radius r gives its strongest saddle near
#: sigma ~ r / 2; synthetic and lab targets have radii of about 3-30 px.
SCALES_PX = (1.2, 2.0, 3.2, 5.0, 8.0)
#: Smallest |scale-normalised Hessian determinant| kept (image scaled to [0, 1]); a rendered
#: quadrant target on its carrier reaches 0.01-0.06, noise of 1.5 DN in 8 bit < 0.001.
MIN_RESPONSE = 0.004
#: Smallest point symmetry kept (:func:`point_symmetry`; rendered targets 0.97-1.0).
MIN_SYMMETRY = 0.8
#: Smallest contrast kept: the window's standard deviation on the image scaled to [0, 1] by its
#: range (a black-on-white target fills ~a third of it; smooth shading stays below ~0.03).
MIN_CONTRAST = 0.08
#: Candidates less symmetric than this are moved to their most symmetric position nearby (hill
#: climbing in steps of REFINE_STEP_PX, at most REFINE_ITERATIONS steps).
REFINE_BELOW_SYMMETRY = 0.9
REFINE_FROM_SYMMETRY = 0.4
REFINE_STEP_PX = 1.0
REFINE_ITERATIONS = 4
#: Candidates closer than this are one candidate, px.
MERGE_PX = 3.0
#: A candidate that fails the contrast or symmetry test still suppresses its neighbours within
#: MERGE_PX unless they respond this many times more strongly (dimensionless): the weak rim
#: saddles of a dark dot on a light carrier (|D| ~0.02) beside the dot's blob (|D| ~1).
RESCUE_RATIO = 10.0


@dataclass(frozen=True)
class Candidate:
    """A target candidate.

    Attributes
    ----------
    u, v : float
        Position, px (image x right, y down; pixel centres at integers).
    kind : {"quadrant", "dot"}
    polarity : {"dark", "bright"}
        For a dot; ``"dark"`` for a quadrant target.
    radius_px : float
        Rough apparent radius, px (2 x the best scale).
    quality : float
        ``|D|`` at the best scale (dimensionless, larger is more target-like).
    """

    u: float
    v: float
    kind: str
    polarity: str
    radius_px: float
    quality: float


def _subpixel(r, i, j):
    h, w = r.shape
    du = dv = 0.0
    if 0 < j < w - 1:
        a, b, c = r[i, j - 1], r[i, j], r[i, j + 1]
        den = a - 2 * b + c
        if den != 0:
            du = float(np.clip(0.5 * (a - c) / den, -0.5, 0.5))
    if 0 < i < h - 1:
        a, b, c = r[i - 1, j], r[i, j], r[i + 1, j]
        den = a - 2 * b + c
        if den != 0:
            dv = float(np.clip(0.5 * (a - c) / den, -0.5, 0.5))
    return j + du, i + dv


def find_candidates(image, scales_px=SCALES_PX, min_response=MIN_RESPONSE, min_symmetry=MIN_SYMMETRY, min_contrast=MIN_CONTRAST, border_px=3):
    """Saddle (quadrant) and blob (dot) candidates in a whole frame.

    Parameters
    ----------
    image : ndarray, shape (h, w)
        Grey image, any numeric dtype.
    scales_px : sequence of float
        Gaussian scales, px.
    min_response : float
        Smallest |scale-normalised Hessian determinant| kept (image scaled to [0, 1]).
    border_px : int
        Candidates this close to the image border are dropped, px.

    Returns
    -------
    list of Candidate
        Strongest first.
    """
    img = np.asarray(image, dtype=np.float32)
    lo, hi = float(img.min()), float(img.max())
    if not hi > lo:
        return []
    img = (img - lo) / (hi - lo)
    h, w = img.shape
    found = []          # (quality, is_saddle, u, v, kind, polarity, radius)
    for s in scales_px:
        g = cv2.GaussianBlur(img, (0, 0), s)
        lxx = cv2.Sobel(g, cv2.CV_32F, 2, 0, ksize=3)
        lyy = cv2.Sobel(g, cv2.CV_32F, 0, 2, ksize=3)
        lxy = cv2.Sobel(g, cv2.CV_32F, 1, 1, ksize=3)         # all three are 4x the derivative
        det = (s ** 4) * (lxx * lyy - lxy * lxy)
        tr = lxx + lyy
        b = int(border_px + 2 * s)
        for sign, is_saddle in ((-1.0, True), (1.0, False)):
            r = sign * det
            peak = (r >= cv2.dilate(r, np.ones((5, 5), np.uint8))) & (r > min_response)
            peak[:b, :] = peak[-b:, :] = False
            peak[:, :b] = peak[:, -b:] = False
            for i, j in zip(*np.nonzero(peak)):
                u, v = _subpixel(r, i, j)
                if is_saddle:
                    found.append((float(r[i, j]), True, u, v, "quadrant", "dark", 2.0 * s))
                else:
                    found.append((float(r[i, j]), False, u, v, "dot", "bright" if tr[i, j] < 0 else "dark", 2.0 * s))
    # merge: saddles first (strongest first), then blobs; a candidate suppresses the others within
    # MERGE_PX, except that one failing the contrast or symmetry test does not suppress a
    # neighbour RESCUE_RATIO times stronger (the faint rim saddles of a dark dot on a light
    # carrier must not hide the dot's strong blob)
    found.sort(key=lambda f: (not f[1], -f[0]))
    out, failed = [], []           # failed: (u, v, response)
    cells_out, cells_failed = {}, {}   # (i, j) cell of MERGE_PX -> entries there: only the 3 x 3 cells around are compared

    def _near(cells, u, v):
        ci, cj = int(u // MERGE_PX), int(v // MERGE_PX)
        return [k for di in (-1, 0, 1) for dj in (-1, 0, 1) for k in cells.get((ci + di, cj + dj), ())
                if (u - k[0]) ** 2 + (v - k[1]) ** 2 < MERGE_PX ** 2]

    for f in found:
        u, v = f[2], f[3]
        if _near(cells_out, u, v) or any(f[0] < RESCUE_RATIO * g[2] for g in _near(cells_failed, u, v)):
            continue
        half = max(3, int(round(1.5 * f[6])))
        sym, contrast = point_symmetry(img, u, v, half)
        if contrast >= min_contrast and REFINE_FROM_SYMMETRY <= sym < REFINE_BELOW_SYMMETRY:
            u, v, sym = _refine_symmetry(img, u, v, half)     # a flat-topped blob's peak may lie a few px off its centre
        if contrast >= min_contrast and sym >= min_symmetry:
            if not _near(cells_out, u, v):
                out.append(Candidate(u, v, f[4], f[5], f[6], sym))
                cells_out.setdefault((int(u // MERGE_PX), int(v // MERGE_PX)), []).append((u, v))
        else:
            failed.append((f[2], f[3], f[0]))
            cells_failed.setdefault((int(f[2] // MERGE_PX), int(f[3] // MERGE_PX)), []).append((f[2], f[3], f[0]))
    out.sort(key=lambda c: -c.quality)
    return out


def _refine_symmetry(img, u, v, half_px):
    """The position of best point symmetry on a grid of +-REFINE_STEPS px around (u, v): (u, v, symmetry)."""
    best = (point_symmetry(img, u, v, half_px)[0], u, v)
    for _ in range(REFINE_ITERATIONS):
        u0, v0 = best[1], best[2]
        for du in (-REFINE_STEP_PX, 0.0, REFINE_STEP_PX):
            for dv in (-REFINE_STEP_PX, 0.0, REFINE_STEP_PX):
                if du or dv:
                    q = point_symmetry(img, u0 + du, v0 + dv, half_px)[0]
                    if q > best[0]:
                        best = (q, u0 + du, v0 + dv)
        if (best[1], best[2]) == (u0, v0):
            break
    return best[1], best[2], best[0]


def point_symmetry(image, u, v, half_px):
    """NCC of the ``(2 half_px + 1)`` square window centred at (u, v) with itself turned by 180 deg.

    Returns (symmetry, contrast): symmetry 1 for a point-symmetric pattern (a quadrant target's or
    a dot's centre), about 0 for noise, -1 for an edge through (u, v), 0 for a flat window or one
    leaving the image; contrast: the window's standard deviation (image units).
    """
    img = np.asarray(image, dtype=np.float32)
    h, w = img.shape
    if not (half_px + 1 <= u <= w - half_px - 2 and half_px + 1 <= v <= h - half_px - 2):
        return 0.0, 0.0
    patch = cv2.getRectSubPix(img, (2 * half_px + 1, 2 * half_px + 1), (float(u), float(v))).astype(np.float64)
    a = patch - patch.mean()
    b = a[::-1, ::-1]
    den = float(np.sqrt((a * a).sum() * (b * b).sum()))
    return (float((a * b).sum() / den) if den > 0 else 0.0), float(a.std())
