"""Rigid self-symmetries of a target layout (a grid, a ring, a regular polygon, a cube's corners).

A self-symmetry is a permutation ``p`` of the targets (not the identity) with a proper rigid
motion ``T`` (rotation, det +1, and translation) such that ``T @ xyz[i] ~ xyz[p[i]]`` for every
target ``i`` within :data:`mdh_core.tolerances.SYMMETRY_TOL_MM`. An image of such a layout fits
the poses ``T_cam_from_body`` and ``T_cam_from_body @ T`` equally well: which target is which
cannot be told from the image, only by a convention or by hints (see ``docs/seeding.md``).

Search (:func:`rigid_symmetries`): a symmetry preserves every distance, so target ``i`` can only
map to a target with the same sorted distances to the others (its signature, within 2 tol). Three
well spread base targets (the first from the smallest signature class) and every triple of
targets with matching signatures and mutual distances give a hypothesis (Kabsch on the three);
it is verified on every target and refitted on all of them. Cost ~ (class size)^3 Kabsch fits of
N points: milliseconds for 50 targets.

Frames: the layout's own frame (a body's CMM frame), mm.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mdh_core.geometry.transforms import rigid_fit, rotation_angle_deg
from mdh_core.tolerances import SYMMETRY_TOL_MM

#: A hypothesis from three base targets is matched to the nearest targets within this many times
#: the tolerance before the refit on all targets (three points extrapolate their errors).
HYPOTHESIS_SLACK = 4.0


@dataclass(frozen=True)
class Symmetry:
    """One rigid self-symmetry of a layout.

    Attributes
    ----------
    perm : ndarray, shape (N,) int
        Target ``i`` moves onto target ``perm[i]``.
    T_body_from_body : ndarray, shape (4, 4)
        The proper rigid motion (mm), least-squares over all targets: ``T @ xyz[i] ~ xyz[perm[i]]``.
    angle_deg : float
        Its rotation angle, deg.
    residual_mm : float
        Largest ``|T @ xyz[i] - xyz[perm[i]]|``, mm.
    """

    perm: np.ndarray
    T_body_from_body: np.ndarray
    angle_deg: float
    residual_mm: float


def _collinear(c, tol_mm):
    """Unit direction (3,) of the line through centred points ``c`` (N, 3) when all lie within
    ``tol_mm`` of it, else None."""
    vt = np.linalg.svd(c, full_matrices=False)[2]
    d = vt[0]
    off = np.linalg.norm(c - np.outer(c @ d, d), axis=1)
    return d if off.max() <= tol_mm else None


def _verify(pts, T, tol_match_mm, tol_mm):
    """(perm, T refitted, residual mm) when ``T`` maps the layout onto itself, else None."""
    moved = pts @ T[:3, :3].T + T[:3, 3]
    d = np.linalg.norm(moved[:, None] - pts[None], axis=2)
    p = d.argmin(axis=1)
    if d[np.arange(len(pts)), p].max() > tol_match_mm or len(np.unique(p)) != len(pts):
        return None
    T_fit, res, _ = rigid_fit(pts[p], pts)
    if res.max() > tol_mm:
        return None
    return p, T_fit, float(res.max())


def rigid_symmetries(xyz_mm, tol_mm=SYMMETRY_TOL_MM):
    """All rigid self-symmetries of a target layout (the identity excluded).

    Parameters
    ----------
    xyz_mm : array-like, shape (N, 3)
        Target positions in the layout's frame, mm.
    tol_mm : float
        Every target must land within this of its image target, mm.

    Returns
    -------
    list of Symmetry
        Sorted by rotation angle, then permutation; empty for an irregular layout. The symmetry
        group has ``len(result) + 1`` elements. A collinear layout (rotations about its line
        permute nothing) gives at most the half turn that reverses it.
    """
    pts = np.asarray(xyz_mm, dtype=float).reshape(-1, 3)
    n = len(pts)
    if n < 2:
        return []
    c = pts - pts.mean(axis=0)
    line = _collinear(c, tol_mm)
    found = {}
    if line is not None:
        # a half turn about an axis perpendicular to the line through the centroid reverses it
        w = np.cross(line, np.eye(3)[int(np.argmin(np.abs(line)))])
        w /= np.linalg.norm(w)
        R = 2 * np.outer(w, w) - np.eye(3)
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, pts.mean(axis=0) - R @ pts.mean(axis=0)
        moved = pts @ R.T + T[:3, 3]
        d = np.linalg.norm(moved[:, None] - pts[None], axis=2)
        p = d.argmin(axis=1)
        if d[np.arange(n), p].max() <= tol_mm and len(np.unique(p)) == n and (p != np.arange(n)).any():
            found[tuple(p)] = (p, T, float(d[np.arange(n), p].max()))
    else:
        D = np.linalg.norm(pts[:, None] - pts[None], axis=2)
        sig = np.sort(D, axis=1)
        same = np.abs(sig[:, None, :] - sig[None, :, :]).max(axis=2) <= 2 * tol_mm      # (N, N)
        b0 = int(np.argmin(same.sum(axis=1)))
        b1 = int(np.argmax(D[b0]))
        e = (pts[b1] - pts[b0]) / D[b0, b1]
        rel = pts - pts[b0]
        b2 = int(np.argmax(np.linalg.norm(rel - np.outer(rel @ e, e), axis=1)))
        base = pts[[b0, b1, b2]]
        tol_d = 2 * tol_mm
        for c0 in np.nonzero(same[b0])[0]:
            ok1 = same[b1] & (np.abs(D[c0] - D[b0, b1]) <= tol_d)
            for c1 in np.nonzero(ok1)[0]:
                ok2 = same[b2] & (np.abs(D[c0] - D[b0, b2]) <= tol_d) & (np.abs(D[c1] - D[b1, b2]) <= tol_d)
                for c2 in np.nonzero(ok2)[0]:
                    if len({int(c0), int(c1), int(c2)}) < 3 or (c0, c1, c2) == (b0, b1, b2):
                        continue
                    T, _, _ = rigid_fit(pts[[c0, c1, c2]], base)
                    r = _verify(pts, T, HYPOTHESIS_SLACK * tol_mm, tol_mm)
                    if r is not None and (r[0] != np.arange(n)).any():
                        found.setdefault(tuple(int(x) for x in r[0]), r)
    out = [Symmetry(p, T, float(rotation_angle_deg(np.eye(4), T)), res) for p, T, res in found.values()]
    return sorted(out, key=lambda s: (round(s.angle_deg, 6), tuple(s.perm)))


def planar_normal(xyz_mm, tol_mm=SYMMETRY_TOL_MM):
    """Unit normal (3,) of a planar layout (every target within ``tol_mm`` of its best-fit plane),
    else None (3-D or collinear layouts). Its sign is arbitrary: which side is the front is not
    in the target positions."""
    pts = np.asarray(xyz_mm, dtype=float).reshape(-1, 3)
    if len(pts) < 3:
        return None
    c = pts - pts.mean(axis=0)
    _, s, vt = np.linalg.svd(c, full_matrices=False)
    if len(s) < 3 or _collinear(c, tol_mm) is not None:
        return None
    n = vt[2]
    return n if np.abs(c @ n).max() <= tol_mm else None
