"""Identifying targets in one frame from a few clicks (hints) or a calibrated orientation: ``mdh seed``.

For each camera of a case, in one frame (default 0):

1. The pose of the car in the camera, ``T_cam_from_car``: by PnP (OpenCV SQPnP + Levenberg-Marquardt)
   from >= :data:`MIN_HINTS` hints of car targets (``camera,target,u,v``: clicks, about 1 px off),
   else from the calibration JSON's ``T_car_from_cam``. A body's pose in the camera
   (``T_cam_from_body``) comes from >= :data:`MIN_HINTS` hints of that body's targets; a body
   without them is reported as not identified.
2. Every target of the car (body) is projected with that pose; the targets whose projection lies
   in the image are measured near the prediction (:func:`mdh_core.track.seeding.seed_target`: kind,
   polarity and radius measured unless the case gives them, then the centre with the case's
   algorithm); measurements of quality below
   :data:`mdh_core.track.measure_predicted.CONFIDENT_QUALITY` are dropped.
3. The pose is re-solved from all measured targets, robustly (the worst reprojection residual
   above :data:`OUTLIER_PX` is dropped and the pose solved again, until none is left), and
   steps 2-3 are repeated once with the tighter prediction (:data:`ROUNDS`).

A symmetric target layout (a grid, a ring; :func:`mdh_core.geometry.symmetry.rigid_symmetries`)
fits the image equally in every relabelling by a self-symmetry. For a body the search then labels
its targets by the **nearest-to-car-axes** convention (:func:`choose_nearest_car_axes`): the
relabelling whose ``R_car_from_body`` is nearest the identity, i.e. the body's CMM frame most
nearly aligned with the car's (bodies are usually measured in place, in car coordinates). Every
camera sees the same body in the same car frame, so every camera picks the same labelling. Hints
(1-3 of the body's targets) decide instead. For the car there is no such reference: a symmetric
car layout is refused (hints or ``T_car_from_cam`` needed).

The result per camera (:class:`CameraSeeding`) holds the identified targets (measured centre,
residual to the final pose's projection, kind, polarity, radius), the predicted targets not found,
and the pose RMS per owner. Nothing here prints or writes; :mod:`mdh_core.track.seed_outputs`
writes the seeds file, the case's per-target tables, the pictures and the report.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from mdh_core.errors import MdhInputError
from mdh_core.geometry.symmetry import rigid_symmetries
from mdh_core.geometry.transforms import invert_transform, rotation_angle_deg, transform_from
from mdh_core.io.tables import _read_rows, _floats, _strings
from mdh_core.track.candidates import find_candidates
from mdh_core.track.measure_predicted import (
    BORDER_MARGIN_PX,
    DUPLICATE_PX,
    drop_duplicates,
    measure_predicted,
    project_owner,
)
from mdh_core.track.options import resolve_options
from mdh_core.track.pose_search import AMBIGUITY_MARGIN, MIN_INLIERS, search_pose

#: Hints (clicks) of an owner's targets needed to orient it in a camera (PnP).
MIN_HINTS = 4
#: Measured targets of an owner needed for its pose (PnP).
MIN_MEASURED = 4
#: Search radius around the prediction, px, per round: the first prediction (from 4 clicks about
#: 1 px off, extrapolated across the image) may be several px off; the second comes from every
#: measured target.
ROUND_SEARCH_RADIUS_PX = (6.0, 2.5)
#: Rounds of predict -> measure -> re-solve.
ROUNDS = len(ROUND_SEARCH_RADIUS_PX)
#: A target measured in no round so far is not measured again while its prediction moved less than
#: this since, px: the later round's search lies inside the earlier one's (speed: a hidden target
#: whose radius is measured costs ~0.2 s a round).
RETRY_MIN_MOVE_PX = 1.0
#: A measured target whose reprojection residual exceeds this is rejected as a wrong match, px.
OUTLIER_PX = 1.5
#: A target rejected as an outlier in one round and measured again (a new shape) in the next is
#: kept only with a residual up to this, px (a correct one is measured within ~0.3 px).
REMEASURED_MAX_RESIDUAL_PX = 0.5
#: Without hints or a calibrated pose, a few hints (1-3) must agree with the searched pose this
#: well, px (clicks are ~1 px off, the searched pose is refined on its inliers).
HINT_AGREEMENT_PX = 5.0
#: Hint-free pose search: inlier distance for the car's and for a body's targets, px. A body's
#: targets lie close together (a head's within ~100 px), where 3 px let poses that assign
#: differently gather 6-7 inliers; the candidates are within ~0.4 px of the targets.
SEARCH_INLIER_PX = 3.0
BODY_SEARCH_INLIER_PX = 1.5
#: A body whose pose search finds no pose with ``pose_search.MIN_INLIERS`` (6) inliers is searched
#: again needing this many (a head showing 6 targets to one camera, one of them no candidate:
#: Blender onboard_hard H10, foreshortened and motion-blurred); such a pose is kept only when
#: ``pose_search.MIN_INLIERS`` of the body's targets are then measured at its prediction.
BODY_FEW_SEARCH_INLIERS = 5
#: A measurement of quality below this whose reprojection residual exceeds both
#: SUSPECT_MIN_RESIDUAL_PX and SUSPECT_RESIDUAL_RATIO times the RMS residual of the owner's other
#: targets is dropped (and the pose solved again without it): a target partly hidden by a nearer
#: card is measured with a lower quality and off its centre (Blender onboard_hard C10: quality 0.87,
#: 0.63 px, the others' RMS 0.11 px). Correct seeds of the Blender scenarios: quality 0.85-0.999,
#: residuals up to 0.35 px and at most 3.2 times the others' RMS.
SUSPECT_QUALITY = 0.9
#: An ambiguous few-inlier body search (:data:`BODY_FEW_SEARCH_INLIERS`) is decided by the targets
#: measured at each contender's prediction that reproject within this, px (Blender onboard_hard:
#: the true pose 6 of 6 within 0.04 px; a wrong one, H02 and H06 swapped, 6 measured of which 4 within
#: 0.5 px, up to 0.85 px).
ARBITRATION_RESIDUAL_PX = 0.5
SUSPECT_MIN_RESIDUAL_PX = 0.4
SUSPECT_RESIDUAL_RATIO = 4.0
#: Nearest-to-car-axes convention for a symmetric body: the chosen labelling's ``R_car_from_body``
#: must be this much nearer the identity than the next one, deg; else the cameras could choose
#: differently (pose noise ~0.1-1 deg) and the body is refused (hints needed).
CONVENTION_MARGIN_DEG = 10.0
@dataclass(frozen=True)
class IdentifiedTarget:
    """One target identified in one camera image.

    Attributes
    ----------
    target, owner : str
        Target id; ``"car"`` or the body name.
    uv_px : (float, float)
        Measured centre, px.
    predicted_uv_px : (float, float)
        Projection with the final pose of its owner, px.
    residual_px : float
        ``|uv_px - predicted_uv_px|``, px.
    quality : float
        Detector quality in [0, 1].
    kind, polarity : str
    radius_px : float
        Measured (or given) apparent radius, px.
    """

    target: str
    owner: str
    uv_px: tuple
    predicted_uv_px: tuple
    residual_px: float
    quality: float
    kind: str
    polarity: str
    radius_px: float


@dataclass
class CameraSeeding:
    """The identification in one camera.

    Attributes
    ----------
    camera : str
    frame : int
    image : ndarray, shape (h, w)
        The frame (grey), for the picture.
    identified : dict target -> IdentifiedTarget
    not_found : dict target -> (u, v) px
        Predicted in view but not measured confidently (or rejected as an outlier).
    faces_away : dict target -> (u, v) px
        Predicted in view but facing away from the camera by its body's mesh (moved here from
        ``not_found`` by ``mdh seed``, :mod:`mdh_core.track.facing`).
    not_in_view : list of str
        Predicted outside the image (or behind the camera).
    not_identified : dict owner -> str
        Owners (car, bodies) without a pose in this camera, and why.
    T_cam_from_owner : dict owner -> ndarray (4, 4)
        Final pose of the car / each body in the camera frame (mm).
    rms_px : dict owner -> float
        RMS reprojection residual of the owner's identified targets, px.
    pose_source : dict owner -> str
        ``"hints"``, ``"calibration"``, ``"search"`` (hint-free pose search), ``"line"`` (one-camera
        line search of a wand), ``"multiview"`` (triangulated between cameras), see
        :mod:`mdh_core.track.line_search`, or ``"other_camera"`` (a body predicted from its pose in
        another camera, :func:`identify_bodies_from_other_cameras`).
    notes : dict owner -> str
        Remarks on an owner's identification, e.g. "identified up to symmetry" (a wand with equal
        spacings, labelled by the convention of :mod:`mdh_core.track.line_search`).
    candidates : list of Candidate
        The whole-frame candidates, when the pose search ran (else empty).
    symmetry : dict owner -> dict
        Owners identified up to a symmetry of their layout by the pose search: ``n_fold``
        (labellings that fit equally), ``labelled_by`` (``"nearest_car_axes"`` or ``"hints"``),
        ``angle_deg`` / ``next_angle_deg`` (rotation of ``R_car_from_body`` from the identity of
        the chosen and of the next labelling, deg; convention only) and ``message``.
    """

    camera: str
    frame: int
    image: np.ndarray
    identified: dict = field(default_factory=dict)
    not_found: dict = field(default_factory=dict)
    faces_away: dict = field(default_factory=dict)
    not_in_view: list = field(default_factory=list)
    not_identified: dict = field(default_factory=dict)
    T_cam_from_owner: dict = field(default_factory=dict)
    rms_px: dict = field(default_factory=dict)
    pose_source: dict = field(default_factory=dict)
    notes: dict = field(default_factory=dict)
    candidates: list = field(default_factory=list)
    symmetry: dict = field(default_factory=dict)

    @property
    def oriented(self):
        """True when the car's pose in this camera was found."""
        return "car" in self.T_cam_from_owner


def read_hints(path, case, image_sizes=None):
    """Read a hints file ``camera,target,u,v`` (clicks, px) and check it against the case.

    Parameters
    ----------
    path : path-like
    case : Case
    image_sizes : dict camera -> (width, height) px, optional
        Default: each camera calibration's ``image_size``.

    Returns
    -------
    dict camera -> dict target -> (u, v) px

    Raises
    ------
    MdhInputError
        One line naming the file and row: an unknown camera or target, a point outside the image,
        a target hinted twice in one camera.
    """
    cols, lines = _read_rows(path, ("camera", "target", "u", "v"), "hints")
    cams = _strings(path, cols, "camera", lines)
    tgts = _strings(path, cols, "target", lines)
    u = _floats(path, cols, "u", lines)
    v = _floats(path, cols, "v", lines)
    known = case.all_target_ids()
    out = {}
    for row, c, t, uu, vv in zip(lines, cams, tgts, u, v):
        c, t = str(c), str(t)
        if c not in case.cameras:
            raise MdhInputError(f"{path}: row {row}: unknown camera {c!r} (the case has {', '.join(sorted(case.cameras))})")
        if t not in known:
            raise MdhInputError(f"{path}: row {row}: unknown target {t!r} (not in the case's target files)")
        w, h = (image_sizes or {}).get(c) or case.cameras[c].calibration.image_size
        if not (-0.5 <= uu <= w - 0.5 and -0.5 <= vv <= h - 0.5):
            raise MdhInputError(f"{path}: row {row}: camera {c!r}, target {t!r}: hint ({uu:g}, {vv:g}) px is "
                                f"outside the {w}x{h} image")
        cam = out.setdefault(c, {})
        if t in cam:
            raise MdhInputError(f"{path}: row {row}: target {t!r} is hinted twice in camera {c!r}")
        cam[t] = (float(uu), float(vv))
    return out


def _rt(T):
    rvec, _ = cv2.Rodrigues(np.asarray(T[:3, :3], dtype=np.float64))
    return rvec, np.asarray(T[:3, 3], dtype=np.float64).reshape(3, 1)


def pnp_pose(pts_mm, uv_px, K, dist, T_init=None):
    """``T_cam_from_obj`` (4, 4) fitted to ``uv_px`` (N, 2) px of ``pts_mm`` (N, 3) mm, N >= 4.

    SQPnP (or ``T_init``) refined by OpenCV's Levenberg-Marquardt on all points.
    """
    obj = np.ascontiguousarray(pts_mm, dtype=np.float64).reshape(-1, 1, 3)
    img = np.ascontiguousarray(uv_px, dtype=np.float64).reshape(-1, 1, 2)
    K = np.asarray(K, dtype=np.float64)
    dist = np.asarray(dist, dtype=np.float64)
    if T_init is None:
        ok, rvec, tvec = cv2.solvePnP(obj, img, K, dist, flags=cv2.SOLVEPNP_SQPNP)
        if not ok:
            return None
    else:
        rvec, tvec = _rt(T_init)
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, K, dist, rvec.copy(), tvec.copy())
    return transform_from(cv2.Rodrigues(rvec)[0], tvec.ravel())


def robust_pose(T_init, ids, pts_mm, uv_px, K, dist):
    """Pose from measured targets, rejecting reprojection outliers one at a time.

    Starting at ``T_init`` (4, 4) the pose is refined on all measurements; while the largest
    residual exceeds :data:`OUTLIER_PX` that measurement is dropped and the pose refined again.

    Returns
    -------
    T_cam_from_obj : ndarray (4, 4) or None
        None when fewer than :data:`MIN_MEASURED` measurements remain.
    kept : list of str
        Ids of the inliers.
    """
    ids = list(ids)
    pts = np.asarray(pts_mm, dtype=float).reshape(-1, 3)
    uv = np.asarray(uv_px, dtype=float).reshape(-1, 2)
    keep = np.ones(len(ids), bool)
    T = T_init
    while keep.sum() >= MIN_MEASURED:
        T = pnp_pose(pts[keep], uv[keep], K, dist, T)
        res = np.linalg.norm(project_owner(T, pts, K, dist)[0] - uv, axis=1)
        res[~keep] = -1.0
        worst = int(np.argmax(res))
        if res[worst] <= OUTLIER_PX:
            return T, [i for i, k in zip(ids, keep) if k]
        keep[worst] = False
    return None, []


def _identify_owner(seeding, owner, points, T0, source, cam, algorithm, opts, corner_half_window_px=None,
                    min_measured=MIN_MEASURED):
    """Predict, measure and re-solve the targets of one owner in one camera (fills ``seeding``); the
    owner counts as identified with ``min_measured`` targets measured or more."""
    K, dist = cam.K, cam.dist
    w, h = cam.image_size
    image = seeding.image
    ids = list(points.ids)
    pts = np.asarray(points.xyz_mm, dtype=float)
    where = f"camera {cam.id!r}, "
    T = T0
    measured = {}
    fixed = {}
    again = set()
    failed = {}                 # target -> (prediction px, search radius px) where nothing was measured
    for rnd, search_px in enumerate(ROUND_SEARCH_RADIUS_PX):
        uv_pred, z = project_owner(T, pts, K, dist)
        measured = {}
        for i, tid in enumerate(ids):
            u, v = uv_pred[i]
            if not (z[i] > 0 and BORDER_MARGIN_PX <= u <= w - 1 - BORDER_MARGIN_PX
                    and BORDER_MARGIN_PX <= v <= h - 1 - BORDER_MARGIN_PX):
                continue
            if tid in failed and failed[tid][1] >= search_px and math.hypot(
                    u - failed[tid][0][0], v - failed[tid][0][1]) < RETRY_MIN_MOVE_PX:
                continue
            topts = fixed.get(tid) or opts.for_target(tid)
            st = measure_predicted(image, tid, seeding.frame, (u, v), algorithm, topts, search_px, where, owner,
                          corner_half_window_px)
            if st is None:
                failed[tid] = ((u, v), search_px)
            else:
                failed.pop(tid, None)
                measured[tid] = st
                if rnd == 0 and corner_half_window_px is None:     # the shape measured once is kept for the next round (speed, stability)
                    m = st.model
                    fixed[tid] = replace(topts, target_kind=m.kind, polarity=m.polarity, target_radius_px=m.radius_px)
        measured = drop_duplicates(measured)
        if len(measured) < MIN_MEASURED:
            break
        sel = [ids.index(t) for t in measured]
        T_new, kept = robust_pose(T, list(measured), pts[sel], [(s.seed.u, s.seed.v) for s in measured.values()], K, dist)
        if T_new is None:
            break
        T = T_new
        measured = {t: measured[t] for t in kept}
        again |= {t for t in fixed if t not in measured}     # an outlier's shape is measured again, ...
        fixed = {t: o for t, o in fixed.items() if t in measured}
    uv_pred, z = project_owner(T, pts, K, dist)
    in_view = [(z[i] > 0 and BORDER_MARGIN_PX <= uv_pred[i, 0] <= w - 1 - BORDER_MARGIN_PX
                and BORDER_MARGIN_PX <= uv_pred[i, 1] <= h - 1 - BORDER_MARGIN_PX) for i in range(len(ids))]
    # ... and kept only when it agrees with the pose of the others this well (a partly hidden target
    # measured 1.1 px off at quality 0.84 after its first shape was rejected: Blender default C11).
    measured = {t: st for t, st in measured.items() if t not in again or math.hypot(
        st.seed.u - uv_pred[ids.index(t), 0], st.seed.v - uv_pred[ids.index(t), 1]) <= REMEASURED_MAX_RESIDUAL_PX}
    if len(measured) > MIN_MEASURED and corner_half_window_px is None:
        T, measured = _drop_suspects(T, measured, ids, pts, K, dist)
        uv_pred, z = project_owner(T, pts, K, dist)
    oriented = len(measured) >= min_measured
    res = []
    for i, tid in enumerate(ids):
        if tid in measured and oriented:
            st = measured[tid]
            r = math.hypot(st.seed.u - uv_pred[i, 0], st.seed.v - uv_pred[i, 1])
            res.append(r)
            seeding.identified[tid] = IdentifiedTarget(
                tid, owner, (float(st.seed.u), float(st.seed.v)), (float(uv_pred[i, 0]), float(uv_pred[i, 1])),
                float(r), float(st.seed.quality), st.model.kind, st.model.polarity, float(st.model.radius_px))
        elif in_view[i]:
            seeding.not_found[tid] = (float(uv_pred[i, 0]), float(uv_pred[i, 1]))
        else:
            seeding.not_in_view.append(tid)
    if oriented:
        seeding.T_cam_from_owner[owner] = T
        seeding.rms_px[owner] = float(np.sqrt(np.mean(np.square(res))))
        seeding.pose_source[owner] = source
    else:
        seeding.not_identified[owner] = (f"{len(measured)} {owner} targets identified, {min_measured} needed")
    return len(measured)


def _drop_suspects(T, measured, ids, pts, K, dist):
    """Drop the measurements of low quality that reproject far off (see :data:`SUSPECT_QUALITY`) and
    re-solve the pose without them: (T, measured)."""
    sel = [ids.index(t) for t in measured]
    uv = np.array([(st.seed.u, st.seed.v) for st in measured.values()], dtype=float)
    res = np.hypot(*(uv - project_owner(T, pts[sel], K, dist)[0]).T)
    drop = []
    for k, (t, st) in enumerate(measured.items()):
        others = np.delete(res, k)
        rms = float(np.sqrt(np.mean(np.square(others))))
        if (st.seed.quality < SUSPECT_QUALITY and res[k] > SUSPECT_MIN_RESIDUAL_PX
                and res[k] > SUSPECT_RESIDUAL_RATIO * rms):
            drop.append(t)
    if not drop or len(measured) - len(drop) < MIN_MEASURED:
        return T, measured
    kept = {t: st for t, st in measured.items() if t not in drop}
    sel = [ids.index(t) for t in kept]
    T_new = pnp_pose(pts[sel], [(st.seed.u, st.seed.v) for st in kept.values()], K, dist, T)
    return T_new, kept


def identify_camera(case, cam_id, image, frame=0, hints=None, options=None, algorithm=None,
                    corner_half_window_px=None):
    """Identify the car's and the bodies' targets in one camera image.

    Parameters
    ----------
    case : Case
    cam_id : str
    image : ndarray, shape (h, w)
        The frame, grey.
    frame : int
    hints : dict target -> (u, v) px, optional
        This camera's clicks.
    options : TrackOptions or dict, optional
        Default: the case's ``[tracking]`` options.
    algorithm : str, optional
        Default: the case's tracking algorithm.
    corner_half_window_px : int, optional
        Measure every target as a chessboard X-corner
        (:func:`mdh_core.track.measure_predicted.measure_x_corner`, OpenCV ``cornerSubPix`` with this
        half window, px) instead of the tracker's detector: a
        chessboard corner is not a quadrant target on a light carrier (the squares continue
        past its disc), the tracker's detectors miss or bias it.

    Returns
    -------
    CameraSeeding
        ``oriented`` False when the car could not be oriented (``not_identified["car"]`` says why).
    """
    spec = case.cameras[cam_id]
    cam = spec.calibration
    opts = resolve_options(case.tracking.options if options is None else options)
    algorithm = algorithm or case.tracking.algorithm
    hints = dict(hints or {})
    seeding = CameraSeeding(cam_id, int(frame), np.asarray(image))
    owners = [("car", case.car_targets)] + [(b.name, b.targets) for b in case.bodies.values()]
    for owner, points in owners:
        hinted = [t for t in points.ids if t in hints]
        T0, source, min_measured = None, None, MIN_MEASURED
        if len(hinted) >= MIN_HINTS:
            sel = [list(points.ids).index(t) for t in hinted]
            T0 = pnp_pose(np.asarray(points.xyz_mm)[sel], [hints[t] for t in hinted], cam.K, cam.dist)
            source = "hints"
        elif owner == "car" and cam.T_car_from_cam is not None:
            T0, source = invert_transform(np.asarray(cam.T_car_from_cam, dtype=float)), "calibration"
        elif corner_half_window_px is None and (owner == "car" or seeding.oriented):
            T0, why, min_measured = _search_owner_pose(seeding, owner, points, cam, {t: hints[t] for t in hinted},
                                                       algorithm, opts)
            if T0 is None:
                seeding.not_identified[owner] = why
                continue
            source = "search"
        if T0 is None:
            why = f"{len(hinted)} hints, {MIN_HINTS} needed"
            if owner == "car":
                why += " (and no T_car_from_cam in the calibration)"
            seeding.not_identified[owner] = why
            continue
        _identify_owner(seeding, owner, points, T0, source, cam, algorithm, opts, corner_half_window_px,
                        min_measured)
        if owner not in seeding.T_cam_from_owner:
            seeding.symmetry.pop(owner, None)
    return seeding


#: Pose source of a body identified in this camera from its pose in another camera
#: (:func:`identify_bodies_from_other_cameras`).
OTHER_CAMERA_SOURCE = "other_camera"


def identify_bodies_from_other_cameras(case, seedings, hints=None, algorithm=None, options=None):
    """Identify a body in the cameras where it was not found, from its pose in another camera.

    Run after every camera's :func:`identify_camera`: a body not identified in an oriented camera
    (too few of its targets among that camera's candidates for the pose search: a head showing 5
    targets to a side camera) but identified in another oriented camera is predicted with
    ``T_cam_from_car @ inv(T_src_from_car) @ T_src_from_body`` (the body's car-frame pose from the
    source camera: the one that identified most of its targets, then the lower pose RMS) and
    measured, re-solved and checked exactly as from hints (:func:`_identify_owner`, pose source
    :data:`OTHER_CAMERA_SOURCE`). The labelling of a symmetric body is the source camera's. Hints of
    the body in that camera (1-3; 4 orient it anyway) must agree with the prediction within
    :data:`HINT_AGREEMENT_PX`.

    Parameters
    ----------
    case : Case
    seedings : list of CameraSeeding
        Modified in place.
    hints : dict camera -> dict target -> (u, v) px, optional
    algorithm : str, optional
        Default: the case's tracking algorithm.
    options : TrackOptions or dict, optional
        Default: the case's ``[tracking]`` options.

    Returns
    -------
    dict (camera, body) -> str
        Per camera and body tried: ``""`` when identified, else why not.
    """
    opts = resolve_options(case.tracking.options if options is None else options)
    algorithm = algorithm or case.tracking.algorithm
    hints = hints or {}
    cams = [s for s in seedings if s.oriented]
    out = {}
    for body in case.bodies.values():
        owner, points = body.name, body.targets
        ids = list(points.ids)
        sources = [s for s in cams if owner in s.T_cam_from_owner]
        if not sources:
            continue
        src = max(sources, key=lambda s: (sum(t.owner == owner for t in s.identified.values()),
                                          -s.rms_px.get(owner, math.inf)))
        T_car_from_body = invert_transform(src.T_cam_from_owner["car"]) @ src.T_cam_from_owner[owner]
        for s in cams:
            if owner in s.T_cam_from_owner:
                continue
            cam = case.cameras[s.camera].calibration
            T0 = s.T_cam_from_owner["car"] @ T_car_from_body
            hinted = {t: uv for t, uv in (hints.get(s.camera) or {}).items() if t in ids}
            if hinted:
                p = project_owner(T0, np.asarray(points.xyz_mm, dtype=float)[[ids.index(t) for t in hinted]],
                             cam.K, cam.dist)[0]
                worst = max(math.hypot(p[k, 0] - uv[0], p[k, 1] - uv[1]) for k, uv in enumerate(hinted.values()))
                if worst > HINT_AGREEMENT_PX:
                    out[(s.camera, owner)] = (f"{owner}'s pose from {src.camera} puts a hint {worst:.1f} px from "
                                              f"its prediction")
                    continue
            why = s.not_identified.pop(owner, None)
            _identify_owner(s, owner, points, T0, OTHER_CAMERA_SOURCE, cam, algorithm, opts)
            if owner in s.T_cam_from_owner:
                s.notes.setdefault(owner, f"pose from camera {src.camera}")
                out[(s.camera, owner)] = ""
            else:
                s.not_identified[owner] = (f"{why}; " if why else "") + \
                    f"from {src.camera}'s pose: {s.not_identified.get(owner, 'not found')}"
                out[(s.camera, owner)] = s.not_identified[owner]
    return out


def choose_nearest_car_axes(T_cam_from_body_options, T_cam_from_car, front_normal_body=None, centroid_body_mm=None):
    """The nearest-to-car-axes labelling of a symmetric body: index into the options and the angles.

    Parameters
    ----------
    T_cam_from_body_options : sequence of ndarray (4, 4)
        Poses of the body in the camera that fit the image equally (camera mm from body mm), one
        per labelling.
    T_cam_from_car : ndarray (4, 4)
        The car's pose in the same camera (camera mm from car mm).
    front_normal_body : ndarray (3,), optional
        The side of a planar layout its targets face (body frame): options that put the camera
        behind it (camera centre on the other side of the plane through ``centroid_body_mm``) are
        dropped. The case format has no target normals, so ``mdh seed`` passes none.
    centroid_body_mm : ndarray (3,), optional
        A point of that plane, body mm (default: the origin).

    Returns
    -------
    best : int or None
        Index of the option whose ``R_car_from_body`` (``inv(T_cam_from_car) @ T_cam_from_body``)
        has the smallest rotation angle; None when every option is dropped.
    angles_deg : ndarray (len(options),)
        Rotation angle of each option's ``R_car_from_body`` from the identity, deg (inf: dropped).
    """
    T_car_from_cam = invert_transform(np.asarray(T_cam_from_car, dtype=float))
    angles = []
    for T in T_cam_from_body_options:
        T = np.asarray(T, dtype=float)
        a = float(rotation_angle_deg(np.eye(4), T_car_from_cam @ T))
        if front_normal_body is not None:
            cam_centre_body = -T[:3, :3].T @ T[:3, 3]
            c0 = np.zeros(3) if centroid_body_mm is None else np.asarray(centroid_body_mm, dtype=float)
            if float(np.dot(cam_centre_body - c0, front_normal_body)) <= 0:
                a = math.inf
        angles.append(a)
    angles = np.array(angles)
    if not len(angles) or not np.isfinite(angles).any():
        return None, angles
    return int(np.argmin(angles)), angles


def search_owner_pose(uv_px, points, cam, owner, hints=None, T_cam_from_car=None, min_inliers=None, arbitrate=None):
    """An owner's pose by the hint-free search on candidates: (T_cam_from_owner, why, symmetry).

    Parameters
    ----------
    uv_px : ndarray, shape (N, 2)
        Candidates, px, best first (those of targets already identified left out).
    points : PointSet
        The owner's targets (``ids``, ``xyz_mm`` in the owner's frame, mm).
    cam : calibration
        ``K``, ``dist``, ``image_size``.
    owner : str
        ``"car"`` or the body's name.
    hints : dict target -> (u, v) px, optional
        1-3 clicks of the owner's targets: they must agree with the pose, and choose among the
        labellings of a symmetric layout.
    T_cam_from_car : ndarray (4, 4), optional
        The car's pose in this camera (for a body: the nearest-to-car-axes convention).
    min_inliers : int, optional
        Inliers the search needs (default ``pose_search.MIN_INLIERS``; see
        :data:`BODY_FEW_SEARCH_INLIERS`).
    arbitrate : callable, optional
        ``arbitrate(T_cam_from_owner) -> int``: the owner's targets measured at that pose's
        prediction (within :data:`ARBITRATION_RESIDUAL_PX` of the pose re-solved on them). An
        ambiguous search of a layout without self-symmetry is then decided by it: the pose of the
        most, at least ``pose_search.MIN_INLIERS`` and ``pose_search.AMBIGUITY_MARGIN`` more than
        any other contender's.

    Returns
    -------
    T_cam_from_owner : ndarray (4, 4) or None
    why : str
        Empty when found, else why not (one line).
    symmetry : dict or None
        See :attr:`CameraSeeding.symmetry`; None for a layout without self-symmetry.
    """
    hints = dict(hints or {})
    uv = np.asarray(uv_px, dtype=float).reshape(-1, 2)
    pts = np.asarray(points.xyz_mm, dtype=float)
    ids = list(points.ids)
    syms = rigid_symmetries(pts)
    res = search_pose(uv, pts, cam.K, cam.dist, cam.image_size,
                      inlier_px=SEARCH_INLIER_PX if owner == "car" else BODY_SEARCH_INLIER_PX, symmetries=syms,
                      **({} if min_inliers is None else {"min_inliers": min_inliers}))
    if res.T_cam_from_car is None and arbitrate is not None and not syms and len(res.contenders) > 1:
        counts = [int(arbitrate(T)) for T, _ in res.contenders]
        order = np.argsort(counts)[::-1]
        if counts[order[0]] >= MIN_INLIERS and counts[order[0]] >= counts[order[1]] + AMBIGUITY_MARGIN:
            T_a, a_a = res.contenders[int(order[0])]
            res = replace(res, T_cam_from_car=T_a, assignment=a_a, n_inliers=len(a_a), why="")
    n_unmatched = len(uv) - len(res.assignment)
    pose = "T_car_from_cam" if owner == "car" else f"{MIN_HINTS} hints"
    if res.T_cam_from_car is None:
        if "ambiguous" in res.why or res.n_inliers >= MIN_MEASURED:
            return None, (f"pose search: {res.why}; {n_unmatched} candidates unmatched (no hints, no "
                          f"{pose})"), None
        return None, (f"{res.n_inliers} {owner} targets identified, {MIN_MEASURED} needed; {n_unmatched} candidates "
                      f"unmatched (no hints, no {pose}; pose search: {res.why})"), None
    options = [(res.T_cam_from_car, res.assignment)] + list(res.symmetric)
    symmetry = None
    T0, assignment = options[0]
    if len(options) > 1:
        n_fold = len(options)
        hinted = [t for t in hints if t in ids]
        if hinted:
            def worst_px(T):
                p = project_owner(T, pts[[ids.index(t) for t in hinted]], cam.K, cam.dist)[0]
                return max(math.hypot(p[k, 0] - hints[t][0], p[k, 1] - hints[t][1]) for k, t in enumerate(hinted))
            k = int(np.argmin([worst_px(T) for T, _ in options]))
            T0, assignment = options[k]
            symmetry = {"n_fold": n_fold, "labelled_by": "hints",
                        "message": f"identified up to symmetry ({n_fold}-fold), labelled by the hints"}
        elif owner == "car" or T_cam_from_car is None:
            return None, (f"the {owner}'s {len(pts)} targets are laid out symmetrically ({n_fold} labellings fit "
                          f"the image equally, {res.n_inliers} targets each) and there is no frame to tell them "
                          f"apart: give hints (one click of a target that the symmetry moves can decide, "
                          f"{MIN_HINTS} give the pose) or T_car_from_cam in the calibration"), None
        else:
            k, angles = choose_nearest_car_axes([T for T, _ in options], T_cam_from_car)
            nxt = float(np.sort(angles)[1])
            if nxt - angles[k] < CONVENTION_MARGIN_DEG:
                return None, (f"the {owner}'s targets are laid out symmetrically ({n_fold} labellings fit equally) "
                              f"and two labellings are about as near the car's axes ({angles[k]:.1f} and "
                              f"{nxt:.1f} deg): give hints of {owner} targets"), None
            T0, assignment = options[k]
            symmetry = {"n_fold": n_fold, "labelled_by": "nearest_car_axes", "angle_deg": round(float(angles[k]), 2),
                        "next_angle_deg": round(nxt, 2),
                        "message": (f"identified up to symmetry ({n_fold}-fold), labelled by the nearest-to-car-axes "
                                    f"convention (R_car_from_body {angles[k]:.1f} deg from the identity, the next "
                                    f"labelling {nxt:.1f} deg); give hints to override")}
    sel = sorted(assignment)
    T = pnp_pose(pts[sel], uv[[assignment[i] for i in sel]], cam.K, cam.dist, T0)
    for t, (u, v) in hints.items():
        p = project_owner(T, pts[ids.index(t)][None], cam.K, cam.dist)[0][0]
        if math.hypot(p[0] - u, p[1] - v) > HINT_AGREEMENT_PX:
            return None, (f"{res.n_inliers} {owner} targets identified by the pose search, but hint {t} lies "
                          f"{math.hypot(p[0] - u, p[1] - v):.1f} px from its prediction; {MIN_HINTS} hints needed"), None
    return T, "", symmetry


def _search_owner_pose(seeding, owner, points, cam, hints, algorithm, opts):
    """An owner's pose by the hint-free search (:func:`search_owner_pose`): (T_cam_from_owner, "",
    measured targets needed) or (None, why, None); a symmetric layout's labelling is noted in
    ``seeding.symmetry``.

    The candidates within :data:`DUPLICATE_PX` of a target already identified (the car's, for a
    body) are left out. A body is searched again with :data:`BODY_FEW_SEARCH_INLIERS` when the
    first search finds no pose; that pose needs ``pose_search.MIN_INLIERS`` measured targets.
    """
    if not seeding.candidates:
        seeding.candidates = find_candidates(seeding.image)
    taken = np.array([t.uv_px for t in seeding.identified.values()], dtype=float).reshape(-1, 2)
    cands = [c for c in seeding.candidates
             if not len(taken) or np.min(np.hypot(taken[:, 0] - c.u, taken[:, 1] - c.v)) >= DUPLICATE_PX]
    uv = np.array([(c.u, c.v) for c in cands], dtype=float).reshape(-1, 2)
    T_car = None if owner == "car" else seeding.T_cam_from_owner.get("car")
    T, why, symmetry = search_owner_pose(uv, points, cam, owner, hints, T_car)
    min_measured = MIN_MEASURED
    if T is None and owner != "car" and BODY_FEW_SEARCH_INLIERS < MIN_INLIERS <= len(points.ids):
        def measured_at(T_try):
            trial = CameraSeeding(seeding.camera, seeding.frame, seeding.image, identified=dict(seeding.identified))
            _identify_owner(trial, owner, points, T_try, "search", cam, algorithm, opts, None, MIN_INLIERS)
            if owner not in trial.T_cam_from_owner:
                return 0
            return sum(t.owner == owner and t.residual_px <= ARBITRATION_RESIDUAL_PX for t in trial.identified.values())

        T2, _, sym2 = search_owner_pose(uv, points, cam, owner, hints, T_car, BODY_FEW_SEARCH_INLIERS, measured_at)
        if T2 is not None:
            T, why, symmetry, min_measured = T2, "", sym2, MIN_INLIERS
    if symmetry is not None:
        seeding.symmetry[owner] = symmetry
    return T, why, (min_measured if T is not None else None)
