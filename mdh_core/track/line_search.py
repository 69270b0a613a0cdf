"""Hint-free identification of bodies the P3P pose search cannot orient: wands and few-target bodies.

The pose search (:mod:`mdh_core.track.pose_search`) needs :data:`~mdh_core.track.pose_search.MIN_INLIERS`
targets and a non-degenerate layout. A calibration wand (2-4 targets on a line) or a body with
only 3 targets never passes it. Two methods, both run on the candidates the car (and the other
owners) left unmatched:

- **One camera, collinear body of >= 3 targets** (:func:`identify_line_in_camera`, called from
  :func:`mdh_core.track.identify.identify_camera`): ordered sets of candidates collinear in the
  undistorted image are fitted by :func:`solve_line_from_rays` (3-D line position and direction
  from the rays and the model's spacings along the line, least squares); the set whose
  reprojection stays within :data:`LINE_FIT_PX` is taken when it is the only one.
- **Two or more oriented cameras, any body with few targets** (:func:`identify_bodies_multiview`,
  called by :func:`mdh_core.track.seed_outputs.seed_command` after every camera): the unmatched
  candidates are triangulated between every pair of cameras (car poses from the car search) and
  the 3-D points matched to the model by their distances (:data:`DISTANCE_TOL_MM`). This labels
  every camera consistently and overrides the one-camera result.

Symmetric layouts (a wand with equal spacings read backwards fits as well) are decided by a
convention: the labelling whose rotation ``R_car_from_body`` is nearest the identity (for a line:
the body direction first -> last target nearest the model's direction, in the car frame), as labs
measure a body's CMM coordinates roughly aligned with the car. The seeding notes it ("identified up
to symmetry"). Hints of the body's targets, when given, pick the labelling instead.

A collinear body's pose is defined up to the roll about its line; the pose built here has the
minimal rotation, which projects every target exactly (they lie on the line within
:data:`COLLINEAR_TOL_MM`). The targets are then measured with the tracker's detector like the
others (kind, polarity, radius).
"""

from __future__ import annotations

import itertools
import math

import numpy as np
from scipy.optimize import least_squares

from mdh_core.geometry.camera import undistort_points
from mdh_core.geometry.transforms import (
    apply_transform,
    invert_transform,
    rigid_fit,
    transform_from,
)
from mdh_core.geometry.triangulate import triangulate_points
from mdh_core.track.measure_predicted import (
    BORDER_MARGIN_PX,
    DUPLICATE_PX,
    drop_duplicates,
    measure_predicted,
    project_owner,
)
from mdh_core.track.pose_search import MIN_INLIERS

#: A body is collinear when every target lies this close to the targets' best-fit line, mm.
COLLINEAR_TOL_MM = 2.0
#: Bodies with fewer targets than the pose search's inliers (or collinear) are few-target bodies.
FEW_TARGETS = MIN_INLIERS
#: Candidates within this distance of the image line through two others are on it, px.
LINE_IMAGE_TOL_PX = 2.0
#: A line fitted to candidates must reproject within this of every candidate, px.
LINE_FIT_PX = 1.5
#: Two candidates triangulated into one point must reproject within this in both cameras, px.
TRIANGULATION_PX = 2.0
#: A triangulated distance matches a model distance within this plus DISTANCE_TOL_REL times it, mm.
DISTANCE_TOL_MM = 6.0
DISTANCE_TOL_REL = 0.02
#: Targets matched in 3-D needed to identify a body (all of a body with fewer), count.
MIN_MATCHED = 3
#: Labellings whose RMS distance error lies within this of the best are equally good (symmetry), mm.
SYMMETRY_MARGIN_MM = 2.0
#: A hint must lie this close to the projection of its target's labelling, px.
HINT_PX = 5.0
#: Measured centres farther than this from their target's final prediction are rejected, px.
MEASURED_OUTLIER_PX = 1.5
#: Search radius of the measurement around the prediction, px (the prediction comes from
#: candidates good to ~0.5 px).
MEASURE_RADIUS_PX = 4.0
#: The one-camera line search gives up above this many ordered candidate sets (combinatorics).
MAX_LINE_SETS = 20000
#: A body's multi-view matching gives up above this many 3-D hypotheses.
MAX_HYPOTHESES = 60
#: Note of a labelling chosen by the symmetry convention.
SYMMETRY_NOTE = "identified up to symmetry"


# ----------------------------------------------------------------------------- geometry
def body_line(pts_body_mm, tol_mm=COLLINEAR_TOL_MM):
    """The line of a collinear body, or None.

    Parameters
    ----------
    pts_body_mm : ndarray, shape (N, 3)
        Targets in the body frame, mm.
    tol_mm : float
        Largest distance of a target from the best-fit line, mm.

    Returns
    -------
    (centre_mm, dir_body, s_mm) or None
        A point on the line (the targets' centroid) (3,), the unit direction (3,) from the first
        target towards the last, and each target's coordinate along it (N,) mm. None for fewer
        than 2 targets or targets off the line.
    """
    p = np.asarray(pts_body_mm, dtype=float).reshape(-1, 3)
    if len(p) < 2:
        return None
    c = p.mean(axis=0)
    vt = np.linalg.svd(p - c)[2]
    d = vt[0]
    if np.dot(p[-1] - p[0], d) < 0:
        d = -d
    s = (p - c) @ d
    off = np.linalg.norm(p - c - s[:, None] * d, axis=1)
    if off.max() > tol_mm or np.ptp(s) <= 0:
        return None
    return c, d, s


def solve_line_from_rays(xy_norm, s_mm):
    """A 3-D line from the rays of >= 3 of its points with known coordinates along it.

    Each point ``X_i = C + s_i d`` (camera frame, ``|d| = 1``) lies on its ray ``lambda_i (x_i, y_i, 1)``:
    the linear system ``lambda_i r_i - C - s_i d = 0`` is solved by SVD (scale from ``|d| = 1``),
    then refined by least squares on the normalised image residuals.

    Parameters
    ----------
    xy_norm : ndarray, shape (N, 2)
        Undistorted normalised image coordinates of the points, N >= 3.
    s_mm : ndarray, shape (N,)
        Their coordinates along the line, mm (distinct).

    Returns
    -------
    centre_cam_mm : ndarray (3,)
        The line's point at ``s = 0``, camera frame, mm.
    dir_cam : ndarray (3,)
        Unit direction (towards increasing ``s``).
    rms_norm : float
        RMS image residual in normalised coordinates (multiply by the focal length for px).
    None when the points lie behind the camera.
    """
    xy = np.asarray(xy_norm, dtype=float).reshape(-1, 2)
    s = np.asarray(s_mm, dtype=float).ravel()
    n = len(xy)
    r = np.column_stack([xy, np.ones(n)])
    A = np.zeros((3 * n, 6 + n))
    for i in range(n):
        A[3 * i:3 * i + 3, 0:3] = -np.eye(3)
        A[3 * i:3 * i + 3, 3:6] = -s[i] * np.eye(3)
        A[3 * i:3 * i + 3, 6 + i] = r[i]
    x = np.linalg.svd(A)[2][-1]
    nd = np.linalg.norm(x[3:6])
    if nd == 0:
        return None
    x = x / nd
    if np.mean(x[6:]) < 0:
        x = -x
    C0, d0 = x[0:3], x[3:6]

    def resid(p):
        d = p[3:6] / np.linalg.norm(p[3:6])
        X = p[0:3] + s[:, None] * d
        return (X[:, :2] / X[:, 2:3] - xy).ravel()

    if np.any((C0 + s[:, None] * d0)[:, 2] <= 0):
        return None
    sol = least_squares(resid, np.concatenate([C0, d0]), method="lm")
    C, d = sol.x[0:3], sol.x[3:6] / np.linalg.norm(sol.x[3:6])
    if np.any((C + s[:, None] * d)[:, 2] <= 0):
        return None
    return C, d, float(np.sqrt(np.mean(sol.fun ** 2)))


def min_rotation(a, b):
    """The rotation (3, 3) of least angle taking unit vector ``a`` onto unit vector ``b``."""
    a = np.asarray(a, float) / np.linalg.norm(a)
    b = np.asarray(b, float) / np.linalg.norm(b)
    v = np.cross(a, b)
    c = float(np.dot(a, b))
    if np.linalg.norm(v) < 1e-12:
        if c > 0:
            return np.eye(3)
        axis = np.cross(a, [1.0, 0.0, 0.0])
        if np.linalg.norm(axis) < 1e-6:
            axis = np.cross(a, [0.0, 1.0, 0.0])
        axis /= np.linalg.norm(axis)
        return 2.0 * np.outer(axis, axis) - np.eye(3)
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx / (1.0 + c)


def line_pose(centre_mm, dir_unit, line_body):
    """``T_frame_from_body`` (4, 4) of a collinear body from its line in some frame.

    ``centre_mm`` (3,) is the line's point at ``s = 0`` (the body targets' centroid) and
    ``dir_unit`` (3,) its direction, in the frame; ``line_body`` as from :func:`body_line`. The
    roll about the line is the least rotation taking the body direction onto ``dir_unit``.
    """
    c_body, d_body, _ = line_body
    R = min_rotation(d_body, dir_unit)
    return transform_from(R, np.asarray(centre_mm, float) - R @ c_body)


def _rotation_angle(R):
    return math.acos(max(-1.0, min(1.0, (np.trace(R) - 1.0) / 2.0)))


# ----------------------------------------------------------------------------- measuring
def _free_candidates(seeding):
    """Indices of the seeding's candidates not within DUPLICATE_PX of an identified target."""
    taken = np.array([t.uv_px for t in seeding.identified.values()], dtype=float).reshape(-1, 2)
    return [i for i, c in enumerate(seeding.candidates)
            if not len(taken) or np.min(np.hypot(taken[:, 0] - c.u, taken[:, 1] - c.v)) >= DUPLICATE_PX]


def _clear_owner(seeding, owner, ids):
    for t in ids:
        seeding.identified.pop(t, None)
        seeding.not_found.pop(t, None)
        if t in seeding.not_in_view:
            seeding.not_in_view.remove(t)
    for d in (seeding.T_cam_from_owner, seeding.rms_px, seeding.pose_source, seeding.not_identified, seeding.notes):
        d.pop(owner, None)


def _measure_targets(seeding, owner, points, T_cam_from_body, cam, algorithm, opts):
    """Measure every target of ``owner`` predicted in view: dict target -> measurement."""
    ids = list(points.ids)
    w, h = cam.image_size
    uv, z = project_owner(T_cam_from_body, np.asarray(points.xyz_mm, float), cam.K, cam.dist)
    out = {}
    for i, tid in enumerate(ids):
        u, v = uv[i]
        if z[i] > 0 and BORDER_MARGIN_PX <= u <= w - 1 - BORDER_MARGIN_PX and BORDER_MARGIN_PX <= v <= h - 1 - BORDER_MARGIN_PX:
            st = measure_predicted(seeding.image, tid, seeding.frame, (u, v), algorithm, opts.for_target(tid),
                          MEASURE_RADIUS_PX, f"camera {cam.id!r}, ", owner)
            if st is not None:
                out[tid] = st
    return drop_duplicates(out)


def _record(seeding, owner, points, T_cam_from_body, measured, cam, source, note=None, min_identified=2):
    """Fill ``seeding`` with the measured targets within MEASURED_OUTLIER_PX of the final prediction."""
    from mdh_core.track.identify import IdentifiedTarget  # identify imports this module
    ids = list(points.ids)
    w, h = cam.image_size
    uv, z = project_owner(T_cam_from_body, np.asarray(points.xyz_mm, float), cam.K, cam.dist)
    good = {t: m for t, m in measured.items()
            if math.hypot(m.seed.u - uv[ids.index(t), 0], m.seed.v - uv[ids.index(t), 1]) <= MEASURED_OUTLIER_PX}
    _clear_owner(seeding, owner, ids)
    if len(good) < min_identified:
        seeding.not_identified[owner] = f"{len(good)} {owner} targets measured at their {source} prediction, {min_identified} needed"
        return False
    res = []
    for i, tid in enumerate(ids):
        if tid in good:
            st = good[tid]
            r = math.hypot(st.seed.u - uv[i, 0], st.seed.v - uv[i, 1])
            res.append(r)
            seeding.identified[tid] = IdentifiedTarget(
                tid, owner, (float(st.seed.u), float(st.seed.v)), (float(uv[i, 0]), float(uv[i, 1])), float(r),
                float(st.seed.quality), st.model.kind, st.model.polarity, float(st.model.radius_px))
        elif z[i] > 0 and BORDER_MARGIN_PX <= uv[i, 0] <= w - 1 - BORDER_MARGIN_PX and BORDER_MARGIN_PX <= uv[i, 1] <= h - 1 - BORDER_MARGIN_PX:
            seeding.not_found[tid] = (float(uv[i, 0]), float(uv[i, 1]))
        else:
            seeding.not_in_view.append(tid)
    seeding.T_cam_from_owner[owner] = T_cam_from_body
    seeding.rms_px[owner] = float(np.sqrt(np.mean(np.square(res))))
    seeding.pose_source[owner] = source
    if note:
        seeding.notes[owner] = note
    return True


def _hints_agree(hints_by_cam, labels_uv_by_cam):
    """True when every hint lies within HINT_PX of its target's labelled position (cameras, px)."""
    for cam, hints in hints_by_cam.items():
        for t, (u, v) in hints.items():
            p = labels_uv_by_cam.get(cam, {}).get(t)
            if p is None or math.hypot(p[0] - u, p[1] - v) > HINT_PX:
                return False
    return True


# ----------------------------------------------------------------------------- one camera
def identify_lines(case, seedings, hints=None, options=None, algorithm=None):
    """The one-camera line search for every few-target body the pose search left unidentified.

    Runs after :func:`mdh_core.track.identify.identify_camera` (which cannot orient a body of fewer
    than 6 or collinear targets by P3P) on every oriented camera; fills each seeding in place.

    Parameters
    ----------
    case : mdh_core.io.case.Case
    seedings : list of CameraSeeding
    hints : dict camera -> dict target -> (u, v) px, optional
    options : TrackOptions, optional
        Default: the case's ``[tracking]`` options.
    algorithm : str, optional
        Default: the case's tracking algorithm.
    """
    from mdh_core.track.options import resolve_options

    opts = resolve_options(case.tracking.options if options is None else options)
    algorithm = algorithm or case.tracking.algorithm
    hints = hints or {}
    for s in seedings:
        if not s.oriented:
            continue
        cam = case.cameras[s.camera].calibration
        for owner, body in case.bodies.items():
            if owner not in s.not_identified or not is_few_target_body(body.targets):
                continue
            cam_hints = {t: uv for t, uv in (hints.get(s.camera) or {}).items() if t in set(body.targets.ids)}
            why = s.not_identified[owner]
            why_line = identify_line_in_camera(s, owner, body.targets, cam, algorithm, opts, cam_hints)
            if why_line:
                s.not_identified[owner] = f"{why}; line search: {why_line}"


def identify_line_in_camera(seeding, owner, points, cam, algorithm, opts, hints=None):
    """Identify a collinear body of >= 3 targets in one camera from the unmatched candidates.

    Needs the car's pose in the camera (``seeding.T_cam_from_owner["car"]``) for the symmetry
    convention. Fills ``seeding`` (pose source ``"line"``) and returns ``""``, or returns why not.
    """
    pts = np.asarray(points.xyz_mm, float)
    line = body_line(pts)
    if line is None or len(pts) < 3:
        return (f"{len(pts)} targets" + ("" if line is not None else ", not collinear")
                + ": the one-camera line search needs >= 3 collinear targets (a second camera triangulates)")
    if "car" not in seeding.T_cam_from_owner:
        return "the car is not oriented"
    _, d_body, s = line
    order = np.argsort(s)
    s_sorted = s[order]
    free = _free_candidates(seeding)
    uv = np.array([(seeding.candidates[i].u, seeding.candidates[i].v) for i in free], float).reshape(-1, 2)
    n = len(pts)
    if len(uv) < 3:
        return f"{len(uv)} unmatched candidates, 3 needed for the line search"
    xy = undistort_points(uv, cam.K, cam.dist)
    f_px = float(np.sqrt(cam.K[0, 0] * cam.K[1, 1]))
    tol = LINE_IMAGE_TOL_PX / f_px
    k = min(n, len(uv))
    fits = []          # (rms_px, candidate indices, target indices, C_cam, d_cam), both in order of s
    n_sets = 0
    for a, b in itertools.combinations(range(len(uv)), 2):
        e = xy[b] - xy[a]
        L = np.linalg.norm(e)
        if L == 0:
            continue
        e = e / L
        rel = xy - xy[a]
        t = rel @ e
        off = np.abs(rel @ np.array([-e[1], e[0]]))
        inner = [i for i in range(len(uv)) if i not in (a, b) and off[i] <= tol and 0 < t[i] < L]
        for mid in itertools.combinations(inner, k - 2):
            seq = [a, *sorted(mid, key=lambda i: t[i]), b]
            for seq_r in (seq, seq[::-1]):                          # both orders: the labelling decides
                for sub in itertools.combinations(range(n), k):      # which targets the candidates are
                    n_sets += 1
                    if n_sets > MAX_LINE_SETS:
                        return f"more than {MAX_LINE_SETS} collinear candidate sets"
                    sol = solve_line_from_rays(xy[seq_r], s_sorted[list(sub)])
                    if sol is not None and sol[2] * f_px <= LINE_FIT_PX:
                        fits.append((sol[2] * f_px, [free[i] for i in seq_r], [int(order[j]) for j in sub], *sol[:2]))
    if not fits:
        return f"no {k} unmatched candidates on a line fit the spacings within {LINE_FIT_PX} px"
    sets = {frozenset(f[1]) for f in fits}
    if len(sets) > 1:
        return f"{len(sets)} sets of collinear candidates fit the spacings: ambiguous"
    T_car_from_cam = invert_transform(seeding.T_cam_from_owner["car"])
    R_cc = T_car_from_cam[:3, :3]
    ids = list(points.ids)
    hints = dict(hints or {})
    choices = []
    for rms, cand_idx, tgt_idx, C, d in fits:
        lab_uv = {ids[j]: (seeding.candidates[c].u, seeding.candidates[c].v) for c, j in zip(cand_idx, tgt_idx)}
        if hints and not _hints_agree({cam.id: hints}, {cam.id: lab_uv}):
            continue
        angle = math.acos(max(-1.0, min(1.0, float(np.dot(R_cc @ d, d_body)))))
        choices.append((angle, rms, C, d))
    if not choices:
        return "no labelling of the collinear candidates agrees with the hints"
    angle, rms, C, d = min(choices, key=lambda c: (c[0], c[1]))
    note = SYMMETRY_NOTE + " (one camera: either order fits; body direction nearest the model's in the car frame)" \
        if len(choices) > 1 else None
    T_car_from_body = line_pose(apply_transform(T_car_from_cam, C[None])[0], R_cc @ d, line)
    T = seeding.T_cam_from_owner["car"] @ T_car_from_body
    measured = _measure_targets(seeding, owner, points, T, cam, algorithm, opts)
    # re-solve the line from the measured centres (the candidates are good to ~0.5 px)
    if len(measured) >= 3:
        tids = list(measured)
        xy_m = undistort_points(np.array([(measured[t].seed.u, measured[t].seed.v) for t in tids]), cam.K, cam.dist)
        sol = solve_line_from_rays(xy_m, s[[ids.index(t) for t in tids]])
        if sol is not None and sol[2] * f_px <= LINE_FIT_PX:
            T_cl = line_pose(sol[0], sol[1], line)
            T = T_cl
    if not _record(seeding, owner, points, T, measured, cam, "line", note, min_identified=3):
        return seeding.not_identified.pop(owner)
    return ""


# ----------------------------------------------------------------------------- several cameras
def is_few_target_body(points):
    """True for a body the pose search cannot orient: fewer than FEW_TARGETS targets, or collinear."""
    pts = np.asarray(points.xyz_mm, float)
    return len(pts) < FEW_TARGETS or body_line(pts) is not None


def _match(P_car, hyp_cands, pts_body):
    """Assignments of body targets to 3-D hypotheses whose pairwise distances match the model.

    Returns a list of (rms_mm, {target index: hypothesis index}) of the largest size found.
    """
    n, m = len(pts_body), len(P_car)
    D_model = np.linalg.norm(pts_body[:, None] - pts_body[None], axis=2)
    D_hyp = np.linalg.norm(P_car[:, None] - P_car[None], axis=2)
    best = [0, []]
    need = min(MIN_MATCHED, n)

    def conflict(h1, h2):
        return any(hyp_cands[h1].get(c) == i for c, i in hyp_cands[h2].items())

    def rec(i, assign):
        if len(assign) + (n - i) < max(best[0], need):
            return
        if i == n:
            k = len(assign)
            errs = [D_hyp[assign[a], assign[b]] - D_model[a, b] for a, b in itertools.combinations(sorted(assign), 2)]
            rms = float(np.sqrt(np.mean(np.square(errs)))) if errs else 0.0
            if k > best[0]:
                best[0], best[1] = k, []
            best[1].append((rms, dict(assign)))
            return
        for h in range(m):
            if h in assign.values():
                continue
            ok = True
            for a, hb in assign.items():
                dm = D_model[i, a]
                if abs(D_hyp[h, hb] - dm) > DISTANCE_TOL_MM + DISTANCE_TOL_REL * dm or conflict(h, hb):
                    ok = False
                    break
            if ok:
                assign[i] = h
                rec(i + 1, assign)
                del assign[i]
        rec(i + 1, assign)

    rec(0, {})
    return best[1] if best[0] >= need else []


def identify_bodies_multiview(case, seedings, hints=None, algorithm=None, options=None):
    """Identify few-target bodies (:func:`is_few_target_body`) by triangulating between cameras.

    Run after every camera's :func:`~mdh_core.track.identify.identify_camera`: for each few-target
    body not oriented by hints or the pose search in some oriented camera, the free candidates of
    every pair of oriented cameras are triangulated, matched to the model by 3-D distances, the
    labelling chosen (hints, else the symmetry convention), ``T_car_from_body`` fitted, and every
    oriented camera measured at its projection (pose source ``"multiview"``, replacing a one-camera
    line result). Needs >= 2 oriented cameras; otherwise nothing changes.

    Parameters
    ----------
    case : Case
    seedings : list of CameraSeeding
        Modified in place.
    hints : dict camera -> dict target -> (u, v) px, optional
    algorithm : str, optional
    options : TrackOptions, optional

    Returns
    -------
    dict body -> str
        Per body tried: ``""`` when identified, else why not.
    """
    from mdh_core.track.candidates import find_candidates
    from mdh_core.track.options import resolve_options
    opts = resolve_options(case.tracking.options if options is None else options)
    algorithm = algorithm or case.tracking.algorithm
    hints = hints or {}
    cams = [s for s in seedings if s.oriented]
    out = {}
    if len(cams) < 2:
        return out
    for body in case.bodies.values():
        points = body.targets
        if not is_few_target_body(points):
            continue
        if all(s.pose_source.get(body.name) in ("hints", "search") for s in cams):
            continue
        if any(s.pose_source.get(body.name) == "hints" for s in cams):
            continue
        ids = list(points.ids)
        pts = np.asarray(points.xyz_mm, float)
        for s in cams:
            if not s.candidates:
                s.candidates = find_candidates(s.image)
        # the body's own one-camera result is not "taken": clear it before collecting free candidates
        saved = {s.camera: {t: s.identified.pop(t) for t in ids if t in s.identified} for s in cams}
        free = {s.camera: _free_candidates(s) for s in cams}
        for s in cams:
            s.identified.update(saved[s.camera])
        P_list, hyp = [], []
        for sa, sb in itertools.combinations(cams, 2):
            ca, cb = case.cameras[sa.camera].calibration, case.cameras[sb.camera].calibration
            for ia in free[sa.camera]:
                for ib in free[sb.camera]:
                    uv = np.array([[[sa.candidates[ia].u, sa.candidates[ia].v]], [[sb.candidates[ib].u, sb.candidates[ib].v]]])
                    Ts = np.stack([sa.T_cam_from_owner["car"], sb.T_cam_from_owner["car"]])
                    X = triangulate_points(uv, [ca.K, cb.K], [ca.dist, cb.dist], Ts)[0]
                    if not np.isfinite(X).all():
                        continue
                    ok = True
                    for T, c, u in ((Ts[0], ca, uv[0, 0]), (Ts[1], cb, uv[1, 0])):
                        p, z = project_owner(T, X[None], c.K, c.dist)
                        if z[0] <= 0 or math.hypot(*(p[0] - u)) > TRIANGULATION_PX:
                            ok = False
                            break
                    if ok:
                        P_list.append(X)
                        hyp.append({sa.camera: ia, sb.camera: ib})
        if len(hyp) > MAX_HYPOTHESES:
            out[body.name] = f"{len(hyp)} triangulated candidate pairs, more than {MAX_HYPOTHESES}"
            continue
        P = np.array(P_list, float).reshape(-1, 3)
        matches = _match(P, hyp, pts)
        if not matches:
            out[body.name] = (f"{len(hyp)} candidate pairs triangulated, no {min(MIN_MATCHED, len(pts))} of them at the "
                              f"model's distances within {DISTANCE_TOL_MM:g} mm")
            continue
        line = body_line(pts)
        choices = []
        for rms, assign in matches:
            sel = sorted(assign)
            Q, X = pts[sel], P[[assign[i] for i in sel]]
            if line is None and (len(sel) < 3 or _rank_collinear(X)):
                continue                  # a non-collinear body seen as a line: no pose
            if line is not None:
                c_b, d_b, _ = line
                s_sel = (Q - c_b) @ d_b
                # the 3-D line through the triangulated points, oriented along increasing s
                Xc = X.mean(axis=0)
                d_c = np.linalg.svd(X - Xc)[2][0]
                if np.dot(X[np.argmax(s_sel)] - X[np.argmin(s_sel)], d_c) < 0:
                    d_c = -d_c
                centre = Xc - np.mean(s_sel) * d_c
                T_car_from_body = line_pose(centre, d_c, line)
                angle = math.acos(max(-1.0, min(1.0, float(np.dot(d_c, d_b)))))
            else:
                T_car_from_body = rigid_fit(X, Q)[0]
                angle = _rotation_angle(T_car_from_body[:3, :3])
            lab_uv = {s.camera: {ids[i]: (s.candidates[hyp[assign[i]][s.camera]].u, s.candidates[hyp[assign[i]][s.camera]].v)
                                 for i in assign if s.camera in hyp[assign[i]]} for s in cams}
            if hints and not _hints_agree({c: {t: uv for t, uv in h.items() if t in ids} for c, h in hints.items()}, lab_uv):
                continue
            choices.append((rms, angle, frozenset(assign.values()), T_car_from_body))
        if not choices:
            out[body.name] = "no labelling of the triangulated candidates agrees with the hints"
            continue
        best_rms = min(c[0] for c in choices)
        best_set = min(choices, key=lambda c: c[0])[2]
        tied = [c for c in choices if c[2] == best_set and c[0] <= best_rms + SYMMETRY_MARGIN_MM]
        chosen = min(tied, key=lambda c: (c[1], c[0]))
        note = (SYMMETRY_NOTE + f" ({len(tied)} labellings fit; R_car_from_body nearest identity)") if len(tied) > 1 else None
        T_car_from_body = chosen[3]
        measured = {}
        for s in cams:
            cal = case.cameras[s.camera].calibration
            measured[s.camera] = _measure_targets(s, body.name, points, s.T_cam_from_owner["car"] @ T_car_from_body,
                                                  cal, algorithm, opts)
        T_car_from_body = _refit_from_measurements(case, cams, measured, ids, pts, line, T_car_from_body)
        n_ok = 0
        for s in cams:
            cal = case.cameras[s.camera].calibration
            n_ok += _record(s, body.name, points, s.T_cam_from_owner["car"] @ T_car_from_body, measured[s.camera], cal,
                            "multiview", note, min_identified=1)
        out[body.name] = "" if n_ok else "no target measured at the triangulated pose"
    return out


def _rank_collinear(X_mm):
    """True when the points (N, 3) mm lie on a line within COLLINEAR_TOL_MM (degenerate for Kabsch)."""
    return body_line(X_mm) is not None


def _refit_from_measurements(case, cams, measured, ids, pts, line, T_car_from_body):
    """``T_car_from_body`` refitted to the measured centres triangulated (targets seen by >= 2 cameras)."""
    tids = [t for t in ids if sum(t in measured[s.camera] for s in cams) >= 2]
    if len(tids) < 2 or (line is None and len(tids) < 3):
        return T_car_from_body
    uv = np.full((len(cams), len(tids), 2), np.nan)
    for v, s in enumerate(cams):
        for j, t in enumerate(tids):
            if t in measured[s.camera]:
                uv[v, j] = (measured[s.camera][t].seed.u, measured[s.camera][t].seed.v)
    X = triangulate_points(uv, [case.cameras[s.camera].calibration.K for s in cams],
                           [case.cameras[s.camera].calibration.dist for s in cams],
                           np.stack([s.T_cam_from_owner["car"] for s in cams]))
    Q = pts[[ids.index(t) for t in tids]]
    if line is not None:
        c_b, d_b, _ = line
        s_sel = (Q - c_b) @ d_b
        Xc = X.mean(axis=0)
        d_c = np.linalg.svd(X - Xc)[2][0]
        if np.dot(d_c, T_car_from_body[:3, :3] @ d_b) < 0:
            d_c = -d_c
        return line_pose(Xc - np.mean(s_sel) * d_c, d_c, line)
    if _rank_collinear(X):
        return T_car_from_body
    return rigid_fit(X, Q)[0]
