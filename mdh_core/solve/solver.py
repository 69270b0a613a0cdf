"""The ``mdh solve`` pipeline: a case and its 2-D tracks -> body poses and camera poses per frame.

Stages
1. Build the observation list (car targets -> camera orientation; body targets -> body pose).
2. Static cameras: one ``T_cam_from_car`` from the calibration file, or fitted to the car
   targets of the first frames (all observations of those frames in one least-squares problem).
3. Initial values per frame: OpenCV SQPnP for each dynamic camera and each body seen by a camera
   with >= 4 of its targets; triangulation + rigid fit when only 3-D tracking can see the body.
4. The joint estimator of :mod:`mdh_core.solve.pose` over all frames at once.
"""

import warnings
from dataclasses import dataclass

import cv2
import numpy as np

from mdh_core.errors import MdhGeometryError, MdhInputError
from mdh_core.solve.pose import (
    OUTLIER_RESIDUAL_PX,
    Observations,
    enough_observations,
    sigma_from_cov,
    solve_joint,
)
from mdh_core.io.tables import PoseTrack
from mdh_core.tolerances import MIN_POINTS_6DOF, MIN_POINTS_PNP, MIN_STEREO_ANGLE_DEG
from mdh_core.geometry.transforms import check_not_collinear, invert_transform, rigid_fit, transform_from
from mdh_core.geometry.triangulate import triangulate_points

ESTIMATORS = ("joint", "two_step")


@dataclass
class SolveResult:
    """Poses of every body and camera, per frame.

    Attributes
    ----------
    bodies : list of PoseTrack
        ``T_car_from_body`` with extra columns ``rms_px``, ``sigma_mm``, ``sigma_deg``, ``n_obs``.
    cameras : list of PoseTrack
        ``T_car_from_cam`` per frame, with extra column ``rms_px`` (car targets).
    warnings : list of str
    n_outliers : int
        Observations rejected as mis-tracked.
    covariances : dict body -> ndarray (F_b, 6, 6)
        Covariance of each body pose row (perturbation ``(w rad, v mm)`` about the body origin, in
        ``car``), NaN for the two-step estimator.
    corrections : dict or None
        What the case's ``[tracking] corrections`` changed (:func:`mdh_core.io.corrections.apply_corrections`).
    integrity : dict or None
        What :mod:`mdh_core.solve.integrity` found (``sigma_px``, ``n_checked``, ``switched``
        frames per body) and ``filled`` (rows bridged per body, :mod:`mdh_core.solve.gaps`).
    outlier_px : float
        The threshold above which observations were rejected as mis-tracked, px
        (:func:`mdh_core.solve.pose.outlier_threshold_px`; the QC pictures mark the same).
    """

    bodies: list
    cameras: list
    warnings: list
    n_outliers: int
    covariances: dict
    corrections: dict | None = None
    integrity: dict | None = None
    outlier_px: float = OUTLIER_RESIDUAL_PX


def _pnp(pts_mm, uv_px, K, dist, name):
    """OpenCV SQPnP then iterative refinement: ``T_cam_from_obj`` (4, 4)."""
    obj = np.ascontiguousarray(pts_mm, dtype=np.float64).reshape(-1, 1, 3)
    img = np.ascontiguousarray(uv_px, dtype=np.float64).reshape(-1, 1, 2)
    try:
        ok, rvec, tvec = cv2.solvePnP(obj, img, K, dist, flags=cv2.SOLVEPNP_SQPNP)
    except cv2.error:  # OpenCV asserts on degenerate data (coincident image points, no spread)
        ok = False
    if not ok:
        raise MdhGeometryError(f"{name}: OpenCV could not find an initial pose (the {len(obj)} image points "
                               f"are degenerate: coincident or without spread)")
    proj, _ = cv2.projectPoints(obj, rvec, tvec, K, dist)
    if np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - uv_px) ** 2, axis=1))) > 3.0 and len(obj) >= 6:
        ok2, rvec2, tvec2, _ = cv2.solvePnPRansac(obj, img, K, dist, reprojectionError=3.0,
                                                   flags=cv2.SOLVEPNP_SQPNP)
        if ok2:
            rvec, tvec = rvec2, tvec2
    return transform_from(cv2.Rodrigues(rvec)[0], tvec.ravel())


def build_observations(case, tracks, frames):
    """Flatten the tracks into :class:`~mdh_core.solve.pose.Observations` of the batch ``frames``.

    Returns
    -------
    obs : Observations
    cam_ids : list of str
    body_names : list of str
    """
    cam_ids = list(case.cameras)
    body_names = list(case.bodies)
    cam_index = {c: i for i, c in enumerate(cam_ids)}
    point_of = {t: (-1, p) for t, p in zip(case.car_targets.ids, case.car_targets.xyz_mm)}
    for b, name in enumerate(body_names):
        tg = case.bodies[name].targets
        point_of.update({t: (b, p) for t, p in zip(tg.ids, tg.xyz_mm)})
    known = np.array([t in point_of for t in tracks.target])
    if not known.all():
        t = tracks.target[~known][0]
        raise MdhInputError(f"{tracks.source}: unknown target {t!r} (not in the case's target files)")
    body = np.array([point_of[t][0] for t in tracks.target], dtype=int)
    pts = np.array([point_of[t][1] for t in tracks.target], dtype=float).reshape(-1, 3)
    fidx = np.searchsorted(frames, tracks.frame)
    cam = np.array([cam_index[c] for c in tracks.camera], dtype=int)
    return Observations(fidx, cam, body, pts, tracks.uv_px.astype(float), tracks.target), cam_ids, body_names


def _static_camera_pose(case, cam_id, c, obs, static_frames):
    """``T_cam_from_car`` of a static camera: from its calibration, else fitted to many frames."""
    calib = case.cameras[cam_id].calibration
    if calib.T_car_from_cam is not None:
        return invert_transform(calib.T_car_from_cam)
    m = (obs.camera == c) & (obs.body < 0)
    if static_frames is not None:
        m &= obs.frame < static_frames
    if len(np.unique(obs.target[m])) < MIN_POINTS_PNP:
        raise MdhGeometryError(
            f"camera {cam_id}: static orientation needs >= {MIN_POINTS_PNP} car targets, "
            f"{len(np.unique(obs.target[m]))} are tracked")
    sub = obs.select(m)
    check_not_collinear(sub.pts_mm, f"camera {cam_id}: car targets it sees")
    T0 = _pnp(sub.pts_mm, sub.uv_px, calib.K, calib.dist, f"camera {cam_id}")
    sub.frame = np.zeros(len(sub), dtype=int)   # one pose for all frames ...
    sub.camera = np.zeros(len(sub), dtype=int)  # ... of this one camera: index 0 of [calib.K]
    res = solve_joint(sub, T0[None, None], np.zeros((1, 0, 4, 4)), np.array([True]),
                      np.array([[True]]), np.zeros((1, 0), dtype=bool), [calib.K], [calib.dist])
    return res.T_cam_from_car[0, 0]


def _restrict_6dof(obs, n_frames, n_cams, b):
    """Keep, per frame, only the observations of body ``b`` in the camera that sees most of it."""
    m = obs.body == b
    cnt = np.bincount(obs.frame[m] * n_cams + obs.camera[m], minlength=n_frames * n_cams).reshape(n_frames, n_cams)
    best = cnt.argmax(axis=1)
    keep = ~m | (obs.camera == best[obs.frame])
    return keep


def _stereo_angles(T_car_from_cam, cam_ok, body_pos_car, body_ok):
    """Median angle (deg) at the body between the viewing rays of each camera pair."""
    F, C = cam_ok.shape
    out = {}
    centres = T_car_from_cam[:, :, :3, 3]
    for i in range(C):
        for j in range(i + 1, C):
            m = cam_ok[:, i] & cam_ok[:, j] & body_ok
            if not m.any():
                continue
            a = centres[m, i] - body_pos_car[m]
            b = centres[m, j] - body_pos_car[m]
            cos = np.sum(a * b, 1) / np.linalg.norm(a, axis=1) / np.linalg.norm(b, axis=1)
            out[(i, j)] = float(np.median(np.degrees(np.arccos(np.clip(cos, -1, 1)))))
    return out


def solve_case(case, tracks, method=None, estimator="joint", static_frames=None, progress=None,
               smooth=False, n_frames=None, check_integrity=True, camera_model=None):
    """Solve every camera orientation and body pose of a case, frame by frame.

    Parameters
    ----------
    case : mdh_core.io.case.Case
    tracks : mdh_core.io.tables.Tracks
        As measured; ``frame`` = each camera's video frame. The case's ``[tracking] corrections``
        are applied here (every verb that solves comes through this function), then the rows are
        mapped to case frames by the cameras' ``frame_shift`` (:mod:`mdh_core.io.timing`). The
        poses' ``frame`` is the case frame.
    method : {"auto", "3d", "6dof"}, optional
        Overrides every body's ``method`` from the case.
    estimator : {"joint", "two_step"}
        ``joint``: minimise the reprojection error of all observations at once (default).
        ``two_step``: triangulate the body targets, then rigid-fit (needs two cameras).
    static_frames : int, optional
        Static cameras without ``T_car_from_cam``: fit to the first this many frames (default all).
    progress : callable, optional
        ``progress(iterable, total=, desc=)`` wrapper (e.g. tqdm) for the per-frame stages.
    smooth : bool
        Apply the RTS smoother of :mod:`mdh_core.solve.smooth` to each body's poses (joint estimator
        only); the per-frame solution stays the default.
    n_frames : dict camera -> int, optional
        Frames of each camera's video, for checking the corrections (default: from the video
        headers where the videos exist).
    check_integrity : bool
        Check every pose (:mod:`mdh_core.solve.integrity`: single-view alternatives, chi-square of
        the residual) and give it a ``status``; joint estimator only. Gaps up to the case's
        ``[solve] fill_gaps_ms`` are then filled (:mod:`mdh_core.solve.gaps`).
    camera_model : {"per_frame", "smooth"}, optional
        Default: the case's ``[solve] camera_model`` (itself ``per_frame`` by default).
        ``per_frame``: each dynamic camera's orientation is free in every frame. ``smooth``: its
        trajectory over all frames follows a motion model fitted to the data, and the bodies are
        re-solved per frame on it (:mod:`mdh_core.solve.camera_motion`; joint estimator only;
        the integrity checks then see the cameras as fixed).

    Returns
    -------
    SolveResult
    """
    if estimator not in ESTIMATORS:
        raise MdhInputError(f"unknown estimator {estimator!r}; use one of {', '.join(ESTIMATORS)}")
    from mdh_core.solve.camera_motion import check_camera_model
    if camera_model is None:
        camera_model = case.solve.camera_model
    check_camera_model(camera_model)
    if camera_model != "per_frame" and estimator != "joint":
        raise MdhInputError(f"camera model {camera_model!r} needs the joint estimator")
    prog = progress or (lambda it, **kw: it)
    from mdh_core.io.corrections import correct_case_tracks
    tracks, corrections = correct_case_tracks(case, tracks, n_frames=n_frames)

    from mdh_core.io.timing import tracks_in_case_frames
    tracks, msgs = tracks_in_case_frames(case, tracks)     # video frames -> case frames (time_offset_ms)
    if len(tracks) == 0:
        raise MdhInputError(f"{tracks.source}: no observations")
    frames = np.unique(tracks.frame)
    F = len(frames)
    obs, cam_ids, body_names = build_observations(case, tracks, frames)
    C, B = len(cam_ids), len(body_names)
    K = [case.cameras[c].calibration.K for c in cam_ids]
    dist = [case.cameras[c].calibration.dist for c in cam_ids]
    cam_free = np.array([case.cameras[c].orientation == "dynamic" for c in cam_ids])

    check_not_collinear(case.car_targets.xyz_mm, f"{case.car_targets.source}: car targets")
    methods = []
    for b, name in enumerate(body_names):
        mth = method or case.bodies[name].method
        if mth == "3d" and C < 2:
            raise MdhInputError(f"{case.path}: body {name!r}: method 3d needs two or more cameras, the case has {C}")
        if mth == "6dof" and len(case.bodies[name].targets) < MIN_POINTS_6DOF:
            raise MdhInputError(f"{case.bodies[name].targets.source}: 6DoF needs >= {MIN_POINTS_6DOF} targets on {name!r}")
        if mth == "6dof":
            obs = obs.select(_restrict_6dof(obs, F, C, b))
        methods.append(mth)

    # --- camera orientations: static ones fixed, dynamic ones initialised per frame
    Tc0 = np.tile(np.eye(4), (F, C, 1, 1))
    cam_ok, _ = enough_observations(obs, F, C, B)
    for c, cam_id in enumerate(cam_ids):
        if not cam_free[c]:
            Tc0[:, c] = _static_camera_pose(case, cam_id, c, obs, static_frames)
            cam_ok[:, c] = True
    if not cam_ok.any(axis=0).all():
        c = int(np.flatnonzero(~cam_ok.any(axis=0))[0])
        raise MdhGeometryError(
            f"camera {cam_ids[c]}: no frame has >= {MIN_POINTS_PNP} tracked car targets, its orientation cannot be solved")
    car = obs.body < 0
    groups = _frame_camera_groups(obs, C)
    for f in prog(range(F), total=F, desc="initial poses"):
        for c in range(C):
            if not (cam_free[c] and cam_ok[f, c]):
                continue
            g = groups[f * C + c]
            g = g[car[g]]
            try:
                check_not_collinear(obs.pts_mm[g], "car targets")
                Tc0[f, c] = _pnp(obs.pts_mm[g], obs.uv_px[g], K[c], dist[c], cam_ids[c])
            except MdhGeometryError:
                cam_ok[f, c] = False
    use = cam_ok[obs.frame, obs.camera]
    _, body_ok = enough_observations(obs.select(use), F, C, B)
    if "3d" in methods:
        # 3-D tracking: >= 3 targets each seen by two cameras (no single-camera solution)
        _, ok3 = enough_observations(obs.select(use), F, C, B, min_mono=np.iinfo(np.int64).max)
        for b, mth in enumerate(methods):
            if mth == "3d":
                body_ok[:, b] &= ok3[:, b]

    # --- body initial poses
    Tb0 = np.tile(np.eye(4), (F, B, 1, 1))
    for f in prog(range(F), total=F, desc="initial body poses") if B else ():
        for b in range(B):
            if not body_ok[f, b]:
                continue
            best = None
            for c in range(C):
                g = groups.get(f * C + c)
                if g is None or not cam_ok[f, c]:
                    continue
                g = g[obs.body[g] == b]
                if len(g) >= MIN_POINTS_6DOF and (best is None or len(g) > len(best[1])):
                    best = (c, g)
            try:
                if best is not None:
                    c, g = best
                    T_cam_from_body = _pnp(obs.pts_mm[g], obs.uv_px[g], K[c], dist[c], body_names[b])
                    Tb0[f, b] = invert_transform(Tc0[f, c]) @ T_cam_from_body
                else:
                    Tb0[f, b] = _triangulated_init(obs, groups, f, b, C, cam_ok, Tc0, K, dist)
            except MdhGeometryError:
                body_ok[f, b] = False
    if B and not body_ok.any(axis=0).all():
        b = int(np.flatnonzero(~body_ok.any(axis=0))[0])
        raise MdhGeometryError(
            f"body {body_names[b]}: no frame has enough tracked targets (>= {MIN_POINTS_6DOF} in one camera, "
            f"or >= 3 seen by two cameras)")

    status, integrity = np.full((F, B), "ok", dtype=object), None
    if estimator == "joint":
        res = solve_joint(obs, Tc0, Tb0, cam_free, cam_ok, body_ok, K, dist)
        ambiguous = res.body_ambiguous.copy()   # outlier that cannot be told (solve/consensus.py)
        if camera_model == "smooth":   # --- hook: dynamic cameras on a motion model (camera_motion.py)
            from mdh_core.solve.camera_motion import smooth_camera_solution
            res, _ = smooth_camera_solution(obs, res, cam_free, K, dist, case.time_ms(frames))
            ambiguous |= res.body_ambiguous
        if check_integrity:
            from mdh_core.solve.integrity import check_solution
            status, integrity = check_solution(obs, res, cam_free & (camera_model == "per_frame"), K, dist)
            if res.body_ambiguous is not None:   # frames the check re-solved (integrity._resolve_frames)
                ambiguous |= res.body_ambiguous
        if np.any(ambiguous & res.body_ok):
            from mdh_core.solve.integrity import STATUS_OK, STATUS_SUSPECT, worst
            status = worst(status, np.where(ambiguous & res.body_ok, STATUS_SUSPECT, STATUS_OK))
    else:
        res = solve_joint(obs.select(obs.body < 0), Tc0, np.zeros((F, 0, 4, 4)), cam_free, cam_ok,
                          np.zeros((F, 0), dtype=bool), K, dist)
        res = _two_step(obs, res, body_ok, K, dist, B, C, F, prog)

    # --- outputs
    T_car_from_cam = invert_transform(res.T_cam_from_car)
    time_ms = case.time_ms(frames)
    cameras_out = [PoseTrack(cid, frames[res.cam_ok[:, c]], T_car_from_cam[res.cam_ok[:, c], c],
                             time_ms[res.cam_ok[:, c]], {"rms_px": res.cam_rms_px[res.cam_ok[:, c], c]})
                   for c, cid in enumerate(cam_ids)]
    if smooth:
        if estimator != "joint":
            raise MdhInputError("smoothing needs the joint estimator (its covariances)")
        from mdh_core.solve.smooth import smooth_poses
        for b in range(B):
            ok = res.body_ok[:, b]
            if ok.sum() >= 3:
                T_s, cov_s = smooth_poses(frames[ok], time_ms[ok], res.T_car_from_body[ok, b], res.body_cov[ok, b])
                res.T_car_from_body[ok, b] = T_s
                res.body_cov[ok, b] = cov_s
    sigma_mm, sigma_deg = sigma_from_cov(res.body_cov)
    n_obs = np.zeros((F, B))
    kept = obs.select(res.inlier) if len(res.inlier) == len(obs) else obs
    for b in range(B):
        n_obs[:, b] = np.bincount(kept.frame[kept.body == b], minlength=F)
    bodies_out = []
    covariances = {}
    for b, name in enumerate(body_names):
        ok = res.body_ok[:, b]
        covariances[name] = res.body_cov[ok, b]
        bodies_out.append(PoseTrack(name, frames[ok], res.T_car_from_body[ok, b], time_ms[ok], {
            "rms_px": res.body_rms_px[ok, b], "sigma_mm": sigma_mm[ok, b], "sigma_deg": sigma_deg[ok, b],
            "n_obs": n_obs[ok, b], "status": status[ok, b]}))
        if C >= 2 and methods[b] != "6dof":
            from mdh_core.io.timing import timing_suspect_message

            suspect = timing_suspect_message(name, cam_ids, res.body_rms_px[ok, b],
                                             np.where(res.cam_ok, res.cam_rms_px, np.nan))
            if suspect:
                msgs.append(suspect)
            angles = _stereo_angles(T_car_from_cam, res.cam_ok, res.T_car_from_body[:, b, :3, 3], ok)
            for (i, j), a in angles.items():
                if a < MIN_STEREO_ANGLE_DEG:
                    msgs.append(f"cameras {cam_ids[i]} and {cam_ids[j]} see body {name!r} only {a:.1f} degrees apart "
                                f"(< {MIN_STEREO_ANGLE_DEG:g}): its position along the viewing direction is poorly determined")
    if integrity is not None:
        from mdh_core.solve.gaps import fill_gaps
        bodies_out, covariances, filled = fill_gaps(bodies_out, covariances, case.fps, case.solve.fill_gaps_ms,
                                                    case.time_ms)
        integrity = {"sigma_px": integrity["sigma_px"], "n_checked": integrity["n_checked"],
                     "switched": {name: [int(frames[f]) for f, bb in integrity["switched"] if bb == b]
                                  for b, name in enumerate(body_names)}, "filled": filled}
    for m in msgs:
        warnings.warn(m, stacklevel=2)
    n_out = int((~res.inlier).sum() - (~(cam_ok[obs.frame, obs.camera])).sum()) if len(res.inlier) == len(obs) else 0
    return SolveResult(bodies_out, cameras_out, msgs, max(n_out, 0), covariances, corrections, integrity,
                       res.outlier_px)


def _frame_camera_groups(obs, n_cams):
    """Dict ``frame * n_cams + camera`` -> indices of that frame's observations in that camera."""
    order = np.lexsort((obs.camera, obs.frame))
    key = obs.frame[order] * n_cams + obs.camera[order]
    starts = np.flatnonzero(np.r_[True, np.diff(key) != 0])
    ends = np.r_[starts[1:], len(order)]
    return {int(key[s]): order[s:e] for s, e in zip(starts, ends)}


def _triangulated_init(obs, groups, f, b, C, cam_ok, Tc0, K, dist):
    """Initial ``T_car_from_body`` from targets seen by two or more cameras (DLT + Kabsch)."""
    per_cam = {}
    for c in range(C):
        g = groups.get(f * C + c)
        if g is not None and cam_ok[f, c]:
            g = g[obs.body[g] == b]
            per_cam[c] = {str(obs.target[i]): i for i in g}
    names = sorted(set().union(*[set(d) for d in per_cam.values()])) if per_cam else []
    cams = sorted(per_cam)
    uv = np.full((len(cams), len(names), 2), np.nan)
    pts = np.zeros((len(names), 3))
    for k, c in enumerate(cams):
        for n, t in enumerate(names):
            i = per_cam[c].get(t)
            if i is not None:
                uv[k, n] = obs.uv_px[i]
                pts[n] = obs.pts_mm[i]
    X = triangulate_points(uv, [K[c] for c in cams], [dist[c] for c in cams], Tc0[f, cams])
    ok = np.isfinite(X).all(axis=1)
    if ok.sum() < 3:
        raise MdhGeometryError("too few triangulated targets")
    T, _, _ = rigid_fit(X[ok], pts[ok])
    return T


def _two_step(obs, cam_res, body_ok, K, dist, B, C, F, prog):
    """Replace the body poses by triangulation + rigid fit with the solved cameras."""
    from mdh_core.solve.pose import JointResult

    Tb = np.tile(np.eye(4), (F, B, 1, 1))
    ok = body_ok.copy()
    rms = np.full((F, B), np.nan)
    groups = _frame_camera_groups(obs, C)
    for f in prog(range(F), total=F, desc="triangulation"):
        for b in range(B):
            if not ok[f, b]:
                continue
            try:
                Tb[f, b] = _triangulated_init(obs, groups, f, b, C, cam_res.cam_ok, cam_res.T_cam_from_car, K, dist)
            except MdhGeometryError:
                ok[f, b] = False
    return JointResult(cam_res.T_cam_from_car, Tb, cam_res.cam_ok, ok, np.full((F, B, 6, 6), np.nan), rms,
                       cam_res.cam_rms_px, np.ones(len(obs), dtype=bool), cam_res.sigma_px,
                       outlier_px=cam_res.outlier_px)
