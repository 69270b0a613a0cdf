"""Hint-free orientation of the car in a camera: robust pose search over candidates and the CMM list.

Given the candidates of a frame (:func:`mdh_core.track.candidates.find_candidates`), the car's
targets (CMM, mm) and the camera's intrinsics, every correspondence of three well spread
candidates (:data:`BASE_CANDIDATES` chosen by farthest-point sampling, so that a cluster such as
the head's targets gives few) with three car targets gives up to four poses (P3P, Grunert's
quartic solved for all hypotheses at once as companion-matrix eigenvalues; the pose of each
solution by Kabsch). Each pose is scored by its inliers: car targets in front of the camera whose
projection lies within :data:`INLIER_PX` of a candidate (looked up in a label image of
the candidates, undistorted). The leading poses are refined on their inliers and recounted within
:data:`REFINED_INLIER_PX`, scored by inliers minus targets projected in the image without a
candidate. The best pose wins unless a pose with a conflicting assignment scores nearly as well
(:data:`AMBIGUITY_MARGIN`) or it has fewer than :data:`MIN_INLIERS` inliers.

A symmetric layout (``symmetries``, :func:`mdh_core.geometry.symmetry.rigid_symmetries`) fits
``T_cam_from_car @ T_sym`` as well as ``T_cam_from_car``: a rival whose assignment is the best's
relabelled by a self-symmetry is not a different scene and does not make the search ambiguous;
the result lists every symmetric pose instead (``symmetric``), for the caller to choose by a
convention or by hints.

Frames: ``T_cam_from_car`` maps car mm to camera mm (x right, y down, z forward).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from itertools import combinations, permutations

import cv2
import numpy as np

#: Candidates used to form the three-point hypotheses (the rest only score them).
BASE_CANDIDATES = 10
#: A car target whose projection lies this close to a candidate is an inlier, px.
INLIER_PX = 3.0
#: A pose needs this many inliers (3 of them are its own hypothesis).
MIN_INLIERS = 6
#: The best pose must have this many more inliers than any pose that assigns differently.
AMBIGUITY_MARGIN = 2
#: Hypotheses whose image triangle is smaller than this (any side), px, are skipped.
MIN_BASE_SIDE_PX = 20.0
#: The leading distinct poses (by inliers) are refined on their inliers and recounted within
#: REFINED_INLIER_PX, px; the result and the ambiguity test use the refined counts.
REFINE_TOP = 30
REFINED_INLIER_PX = 1.0
#: Hypotheses processed per batch (memory); the search stops after a batch once the best pose has
#: been found, without a rival within AMBIGUITY_MARGIN, from this many different candidate triples.
BATCH = 20000
CONFIRMATIONS = 3


def _assign(R, t, tgt, ideal, K, tol_px, image_size=None):
    """Candidate per target (-1 none) within ``tol_px`` of its projection; a candidate nearest to
    two targets serves neither. With ``image_size`` also the number of targets projected inside
    the image (undistorted, 3 px in)."""
    pc = tgt @ R.T + t
    a = np.full(len(tgt), -1, np.int64)
    ok = pc[:, 2] > 0
    uv = pc[:, :2] / np.where(ok, pc[:, 2], 1.0)[:, None] * K.diagonal()[:2] + K[:2, 2]
    if image_size is not None:
        w, h = image_size
        n_view = int((ok & (uv[:, 0] >= 3) & (uv[:, 0] <= w - 4) & (uv[:, 1] >= 3) & (uv[:, 1] <= h - 4)).sum())
    if not ok.any() or not len(ideal):
        return a if image_size is None else (a, n_view)
    d = np.linalg.norm(uv[:, None, :] - ideal[None], axis=2)
    j = d.argmin(axis=1)
    hit = ok & (d[np.arange(len(tgt)), j] <= tol_px)
    a[hit] = j[hit]
    vals, counts = np.unique(a[a >= 0], return_counts=True)
    a[np.isin(a, vals[counts > 1])] = -1
    return a if image_size is None else (a, n_view)


def _refine(a, R, t, tgt, xn, ideal, K, image_size, min_inliers=MIN_INLIERS):
    """(score, assignment tuple, R, t, n_inliers) after refining the pose on its inliers (twice,
    reassigning within REFINED_INLIER_PX), or None when fewer than ``min_inliers`` remain.

    score = inliers - targets projected in the image without a candidate (a pose that fits a
    dense pattern of other targets by shrinking the car into it predicts targets where none is)."""
    a = np.asarray(a, dtype=np.int64)
    a = np.where(np.isin(a, np.unique(a[a >= 0])[np.unique(a[a >= 0], return_counts=True)[1] > 1]), -1, a)
    for _ in range(2):
        sel = np.nonzero(a >= 0)[0]
        if len(sel) < min_inliers:
            return None
        rvec, _ = cv2.Rodrigues(R)
        rvec, tvec = cv2.solvePnPRefineLM(tgt[sel].reshape(-1, 1, 3).astype(np.float64),
                                          xn[a[sel]].reshape(-1, 1, 2).astype(np.float64), np.eye(3), None,
                                          rvec.copy(), np.asarray(t, np.float64).reshape(3, 1).copy())
        R, t = cv2.Rodrigues(rvec)[0], tvec.ravel()
        a, n_view = _assign(R, t, tgt, ideal, K, REFINED_INLIER_PX, image_size)
    n = int((a >= 0).sum())
    return (n - max(0, n_view - n), tuple(int(x) for x in a), R, t, n) if n >= min_inliers else None


def _symmetric_to(a, b, perms):
    """True when assignment ``b`` is assignment ``a`` relabelled by one of the permutations
    ``perms`` (``b[i] == a[p[i]]`` wherever both assign, and no candidate serves two targets)."""
    a = np.asarray(a, dtype=np.int64)
    return any(not _conflicts(tuple(int(x) for x in a[np.asarray(p)]), b) for p in perms)


def _conflicts(a, b):
    """True when two assignments (candidate index per target, -1 none) disagree on a target or candidate."""
    seen = {}
    for i, (x, y) in enumerate(zip(a, b)):
        if x >= 0 and y >= 0 and x != y:
            return True
        if x >= 0:
            seen[x] = i
    return any(y >= 0 and y in seen and seen[y] != i for i, y in enumerate(b))


@dataclass
class PoseSearchResult:
    """Outcome of :func:`search_pose`.

    Attributes
    ----------
    T_cam_from_car : ndarray (4, 4) or None
        Best pose (camera mm from car mm); None when none is accepted.
    assignment : dict target -> candidate index
        The best pose's inliers.
    n_inliers, n_second : int
        Inliers (within REFINED_INLIER_PX after refinement) of the best pose and of the best pose
        that assigns differently. Poses are ranked by inliers minus the targets they project into
        the image without a candidate.
    n_hypotheses : int
        Three-point hypotheses tried.
    why : str
        Empty when accepted, else why not.
    symmetric : list of (ndarray (4, 4), dict target -> candidate index)
        With ``symmetries`` given and the pose accepted: the other poses that fit exactly as well,
        ``T_cam_from_car @ T_sym`` with the assignment relabelled (one per self-symmetry).
    n_symmetric_found : int
        Leading poses the search itself found that are such relabellings of the best.
    contenders : list of (ndarray (4, 4), dict target -> candidate index)
        When the result is ambiguous: the best pose and its rivals (the refined poses that assign
        differently and score within AMBIGUITY_MARGIN), best first, for the caller to tell apart
        by other evidence (``mdh seed`` measures each one's predicted targets).
    """

    T_cam_from_car: np.ndarray | None
    assignment: dict
    n_inliers: int
    n_second: int
    n_hypotheses: int
    why: str
    symmetric: list = field(default_factory=list)
    n_symmetric_found: int = 0
    contenders: list = field(default_factory=list)


def _farthest_points(xy, k):
    """Indices of ``k`` points of ``xy`` (N, 2) by farthest-point sampling from point 0."""
    n = len(xy)
    if n <= k:
        return list(range(n))
    chosen = [0]
    d = np.linalg.norm(xy - xy[0], axis=1)
    while len(chosen) < k:
        i = int(np.argmax(d))
        chosen.append(i)
        d = np.minimum(d, np.linalg.norm(xy - xy[i], axis=1))
    return chosen


def p3p_grunert(bearings, points):
    """All P3P solutions of many hypotheses at once (Grunert 1841, as in Haralick et al. 1994).

    Parameters
    ----------
    bearings : ndarray, shape (N, 3, 3)
        Unit viewing rays of the three image points per hypothesis (camera frame).
    points : ndarray, shape (N, 3, 3)
        The three object points per hypothesis, mm (object frame).

    Returns
    -------
    R : ndarray, shape (K, 3, 3)
    t : ndarray, shape (K, 3)
        ``x_cam = R @ x_obj + t`` (mm) for each real solution with positive depths.
    hyp : ndarray, shape (K,) int
        The hypothesis each solution belongs to.
    """
    j1, j2, j3 = bearings[:, 0], bearings[:, 1], bearings[:, 2]
    P1, P2, P3 = points[:, 0], points[:, 1], points[:, 2]
    ca = np.einsum("ij,ij->i", j2, j3)
    cb = np.einsum("ij,ij->i", j1, j3)
    cg = np.einsum("ij,ij->i", j1, j2)
    a2 = np.sum((P2 - P3) ** 2, axis=1)
    b2 = np.sum((P1 - P3) ** 2, axis=1)
    c2 = np.sum((P1 - P2) ** 2, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        amc = (a2 - c2) / b2
        apc = (a2 + c2) / b2
        A4 = (amc - 1) ** 2 - 4 * c2 / b2 * ca ** 2
        A3 = 4 * (amc * (1 - amc) * cb - (1 - apc) * ca * cg + 2 * c2 / b2 * ca ** 2 * cb)
        A2 = 2 * (amc ** 2 - 1 + 2 * amc ** 2 * cb ** 2 + 2 * (b2 - c2) / b2 * ca ** 2
                  - 4 * apc * ca * cb * cg + 2 * (b2 - a2) / b2 * cg ** 2)
        A1 = 4 * (-amc * (1 + amc) * cb + 2 * a2 / b2 * cg ** 2 * cb - (1 - apc) * ca * cg)
        A0 = (1 + amc) ** 2 - 4 * a2 / b2 * cg ** 2
        n = len(A4)
        ok = np.isfinite(A4) & (np.abs(A4) > 1e-12)
        comp = np.zeros((n, 4, 4))
        comp[:, 0, :] = -np.stack([A3, A2, A1, A0], axis=1) / np.where(ok, A4, 1.0)[:, None]
        comp[:, 1, 0] = comp[:, 2, 1] = comp[:, 3, 2] = 1.0
        comp[~ok] = 0.0
        roots = np.linalg.eigvals(comp)                     # (n, 4)
        real = ok[:, None] & (np.abs(roots.imag) < 1e-6 * np.maximum(1.0, np.abs(roots.real)))
        v = roots.real
        hyp = np.broadcast_to(np.arange(n)[:, None], v.shape)[real]
        v = v[real]
        amc_, ca_, cb_, cg_, c2_ = amc[hyp], ca[hyp], cb[hyp], cg[hyp], c2[hyp]
        u = ((-1 + amc_) * v ** 2 - 2 * amc_ * cb_ * v + 1 + amc_) / (2 * (cg_ - v * ca_))
        s1sq = c2_ / (1 + u ** 2 - 2 * u * cg_)
        good = np.isfinite(u) & (s1sq > 0) & (u > 0) & (v > 0)
    hyp, u, v, s1 = hyp[good], u[good], v[good], np.sqrt(s1sq[good])
    Xc = np.stack([s1[:, None] * bearings[hyp, 0], (u * s1)[:, None] * bearings[hyp, 1],
                   (v * s1)[:, None] * bearings[hyp, 2]], axis=1)        # (K, 3, 3) camera mm
    Xo = points[hyp]
    mc, mo = Xc.mean(axis=1), Xo.mean(axis=1)
    H = np.einsum("kia,kib->kab", Xo - mo[:, None], Xc - mc[:, None])
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.einsum("kab,kbc->kac", U, Vt)))
    D = np.zeros_like(H)
    D[:, 0, 0] = D[:, 1, 1] = 1.0
    D[:, 2, 2] = d
    R = np.einsum("kba,kbc,kdc->kad", Vt, D, U)                    # V D U^T
    t = mc - np.einsum("kab,kb->ka", R, mo)
    return R, t, hyp


def _undistort(uv_px, K, dist):
    """Normalised image coordinates (N, 2) of pixel points (N, 2)."""
    p = np.asarray(uv_px, dtype=np.float64).reshape(-1, 1, 2)
    return cv2.undistortPoints(p, np.asarray(K, float), np.asarray(dist, float)).reshape(-1, 2)


def search_pose(cand_uv_px, targets_mm, K, dist, image_size, inlier_px=INLIER_PX,
                base_candidates=BASE_CANDIDATES, symmetries=(), min_inliers=MIN_INLIERS):
    """Best ``T_cam_from_car`` from candidates and car targets without any correspondence given.

    Parameters
    ----------
    cand_uv_px : ndarray, shape (N, 2)
        Candidates, px, best first (the first ``base_candidates`` spread ones form hypotheses).
    targets_mm : ndarray, shape (M, 3)
        Car targets (CMM), car frame, mm.
    K : ndarray (3, 3)
    dist : sequence of float
        OpenCV distortion coefficients.
    image_size : (int, int)
        (width, height) px.
    inlier_px : float
        Inlier distance, px (on the undistorted image).
    base_candidates : int
    symmetries : sequence of Symmetry, optional
        The targets' rigid self-symmetries (``perm`` (M,), ``T_body_from_body`` (4, 4) mm): poses
        related by one are not rivals; the accepted result lists them in ``symmetric``.
    min_inliers : int
        Inliers a pose needs (default :data:`MIN_INLIERS`). Below that, poses with down to
        ``min_inliers - AMBIGUITY_MARGIN + 1`` inliers are kept as possible rivals too (a rival that
        assigns differently with one inlier fewer makes the result ambiguous); the caller must
        confirm such a pose (``mdh seed`` measures the predicted targets and needs MIN_INLIERS).

    Returns
    -------
    PoseSearchResult
    """
    cand = np.asarray(cand_uv_px, dtype=float).reshape(-1, 2)
    tgt = np.asarray(targets_mm, dtype=float).reshape(-1, 3)
    K = np.asarray(K, dtype=float)
    n_c, n_t = len(cand), len(tgt)
    if n_c < 3 or n_t < 3:
        return PoseSearchResult(None, {}, 0, 0, 0, f"{n_c} candidates and {n_t} targets, 3 of each needed")
    xn = _undistort(cand, K, dist)
    ideal = xn * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
    # label image of the candidates (undistorted px), margin for undistortion
    w, h = image_size
    pad = int(max(w, h) * 0.25)
    lab = np.full((h + 2 * pad, w + 2 * pad), -1, np.int32)
    for i in range(n_c - 1, -1, -1):          # weakest first, so the best candidate wins overlaps
        cv2.circle(lab, (int(round((ideal[i, 0] + pad) * 16)), int(round((ideal[i, 1] + pad) * 16))),
                   int(round(inlier_px * 16)), int(i), -1, cv2.LINE_8, 4)
    bear = np.concatenate([xn, np.ones((n_c, 1))], axis=1)
    bear /= np.linalg.norm(bear, axis=1, keepdims=True)
    base = _farthest_points(cand[: max(base_candidates * 2, base_candidates)], base_candidates)
    ctrip = [c for c in combinations(base, 3)
             if min(np.linalg.norm(cand[c[0]] - cand[c[1]]), np.linalg.norm(cand[c[1]] - cand[c[2]]),
                    np.linalg.norm(cand[c[0]] - cand[c[2]])) >= MIN_BASE_SIDE_PX]
    ttrip = np.array(list(permutations(range(n_t), 3)), dtype=np.int64)
    if not ctrip or not len(ttrip):
        return PoseSearchResult(None, {}, 0, 0, 0, "no well spread triple of candidates")
    d1 = [cand[c[1]] - cand[c[0]] for c in ctrip]
    d2 = [cand[c[2]] - cand[c[0]] for c in ctrip]
    area = [abs(a[0] * b[1] - a[1] * b[0]) for a, b in zip(d1, d2)]
    ctrip = np.array(ctrip, dtype=np.int64)[np.argsort(area)[::-1]]      # large triangles first
    K_ = K[:2, :2].diagonal()
    min_inliers = int(min_inliers)
    keep_min = min_inliers if min_inliers >= MIN_INLIERS else max(3, min_inliers - AMBIGUITY_MARGIN + 1)
    perms = [np.asarray(sym.perm, dtype=np.int64) for sym in symmetries]
    best = []                  # (n_inliers, assignment per target (-1 none), R, t, candidate triple index)
    n_h = 0
    per_batch = max(1, BATCH // len(ttrip))
    n1 = 0
    for s in range(0, len(ctrip), per_batch):
        ci = np.arange(s, min(s + per_batch, len(ctrip)))
        hc = np.repeat(ctrip[ci], len(ttrip), axis=0)
        hci = np.repeat(ci, len(ttrip))
        ht = np.tile(ttrip, (len(ci), 1))
        n_h += len(hc)
        R, t, hyp = p3p_grunert(bear[hc], tgt[ht])
        if len(R):
            pc = np.einsum("kab,mb->kma", R, tgt) + t[:, None, :]          # (K, M, 3)
            z = pc[..., 2]
            with np.errstate(divide="ignore", invalid="ignore"):
                uu = pc[..., 0] / z * K_[0] + K[0, 2] + pad
                vv = pc[..., 1] / z * K_[1] + K[1, 2] + pad
            inside = (z > 0) & (uu >= 0) & (uu < lab.shape[1] - 1) & (vv >= 0) & (vv < lab.shape[0] - 1)
            iu = np.where(inside, uu, 0).astype(np.int64)
            iv = np.where(inside, vv, 0).astype(np.int64)
            a = np.where(inside, lab[iv, iu], -1)                          # (K, M) candidate per target
            n_in = (a >= 0).sum(axis=1)
            for k in np.nonzero(n_in >= keep_min)[0]:
                best.append((int(n_in[k]), tuple(int(x) for x in a[k]), R[k], t[k], int(hci[hyp[k]])))
        if best:
            best.sort(key=lambda b: -b[0])
            n1, a1 = best[0][0], best[0][1]
            confirmed = {b[4] for b in best if b[0] >= max(min_inliers, n1 - AMBIGUITY_MARGIN)
                         and (not _conflicts(a1, b[1]) or _symmetric_to(a1, b[1], perms))}
            rivals = [b for b in best if b[0] > n1 - AMBIGUITY_MARGIN and _conflicts(a1, b[1])
                      and not _symmetric_to(a1, b[1], perms)]
            if n1 >= min_inliers and len(confirmed) >= CONFIRMATIONS and not rivals:
                break
    if not best:
        return PoseSearchResult(None, {}, 0, 0, n_h, f"no pose with {min_inliers} inliers")
    # refine the leading poses on their inliers and recount them tightly: a pose that fits by
    # chance within inlier_px (a dense grid of other targets) cannot fit them all within REFINED_INLIER_PX
    refined, seen = [], set()
    for n_in, a, R, t, _ in best:
        if a in seen:
            continue
        seen.add(a)
        r = _refine(a, R, t, tgt, xn, ideal, K, image_size, keep_min)
        if r is not None:
            refined.append(r)
        if len(seen) >= REFINE_TOP:
            break
    if not refined:
        return PoseSearchResult(None, {}, 0, 0, n_h, f"no pose with {min_inliers} inliers after refinement")
    refined.sort(key=lambda b: (-b[0], -b[4]))
    s1, a1, R1, t1, n1 = refined[0]
    conflicting = [b for b in refined[1:] if _conflicts(a1, b[1])]
    relabelled = [b for b in conflicting if _symmetric_to(a1, b[1], perms)]
    rival = max((b for b in conflicting if not any(b is r for r in relabelled)), key=lambda b: b[0], default=None)
    s2, n2 = (rival[0], rival[4]) if rival is not None else (-len(tgt), 0)
    assignment = {i: x for i, x in enumerate(a1) if x >= 0}
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R1, t1
    why = ""
    if len(assignment) < min_inliers:
        why = f"best pose has {len(assignment)} inliers, {min_inliers} needed"
    elif s2 > s1 - AMBIGUITY_MARGIN:
        why = (f"ambiguous: two poses that label the targets differently fit {n1} and {n2} targets "
               f"({n1 - s1} and {n2 - s2} more predicted in view without a candidate)")
    def pose(b):
        T_b = np.eye(4)
        T_b[:3, :3], T_b[:3, 3] = b[2], b[3]
        return T_b, {i: x for i, x in enumerate(b[1]) if x >= 0}

    contenders = []
    if why.startswith("ambiguous"):
        contenders = [pose(refined[0])] + [pose(b) for b in conflicting if not any(b is r for r in relabelled)
                                           and b[0] > s1 - AMBIGUITY_MARGIN]
    symmetric = []
    if not why:
        a1_ = np.asarray(a1, dtype=np.int64)
        for sym, p in zip(symmetries, perms):
            a_sym = a1_[p]
            symmetric.append((T @ np.asarray(sym.T_body_from_body, dtype=float),
                              {i: int(x) for i, x in enumerate(a_sym) if x >= 0}))
    return PoseSearchResult(T if not why else None, assignment, len(assignment), n2, n_h, why, symmetric,
                            len(relabelled), contenders)
