"""Acquisition from the geometry: untracked targets predicted from the pose of their owner.

A car target that was not in view in the seed frame (not seeded), or that left the image and
came back, has no prediction of its own. Its CMM coordinates are known, so are the camera's
intrinsics (``K``, ``dist``): the camera's pose relative to the car in a frame follows from the
car targets tracked in it (``cv2.solvePnP``, :func:`solve_pose`), and every untracked car
target projects into the frame (:func:`project_points`). The loop
(:func:`mdh_core.track.loop.track_seeded`) starts tracking one where its prediction lies inside
the image with its template margin and the tracker's detector finds it there, within
:data:`ACQUIRE_MAX_OFFSET_PX` and with its quality; where the image around the prediction has
no target's contrast (:func:`has_target_contrast`) no attempt is made. A body's untracked targets are predicted the
same way when at least :data:`PNP_MIN_TARGETS` of its targets are tracked in that camera (its
target model, body frame). One PnP per owner, frame and camera, and only when one of the
owner's targets is not tracked in that frame.

Frames: ``T_cam_from_<owner>`` (as ``rvec_cam_from_owner``, ``tvec_cam_from_owner_mm``) maps the
owner's frame (car, or the body's) in mm to the camera frame in mm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from mdh_core.track.wide import intensity_spread

#: A pose needs at least this many tracked targets of the owner in the frame.
PNP_MIN_TARGETS = 4
#: A pose whose RMS reprojection error on its own targets exceeds this is not used, px
#: (tracked targets are measured to ~0.02 px; a mis-tracked one or a wrong model shows).
PNP_MAX_RMS_PX = 1.0
#: The detector searches within this radius of the predicted centre, px ...
ACQUIRE_SEARCH_RADIUS_PX = 4.0
#: ... and a target is acquired only within this distance of its prediction, px (the PnP
#: prediction from the car's tracked targets is good to ~0.1 px on the synthetic cases).
ACQUIRE_MAX_OFFSET_PX = 3.0
#: A target never tracked in the camera (or lost for longer than ``coast_frames``, its reference
#: quality gone) is acquired at its prediction with at least this quality (dimensionless; above
#: ``min_quality``) anywhere within ACQUIRE_MAX_OFFSET_PX: an unobstructed rendered or Blender
#: car target seeds at 0.97-0.998 (:data:`mdh_core.track.seeding.SEED_ACCEPT_QUALITY`); one half
#: hidden behind a nearer target seeded at 0.81 on the synthetic crash and drifted by 9 px ...
ACQUIRE_MIN_QUALITY = 0.95
#: ... or with at least this quality when it lies within ACQUIRE_CONSISTENT_OFFSET_PX of the
#: prediction (the quality ``mdh seed`` identifies a target at,
#: :data:`mdh_core.track.measure_predicted.CONFIDENT_QUALITY`). Blender head targets turning into view
#: first measure 0.84-0.93 (crash_hard cam_side H04 frame 18: 0.86, 0.15 px from the prediction,
#: 0.16 px from the truth; onboard_hard H08 frame 18: 0.93, 0.09 px; far_side cam_side H09: 0.88,
#: 0.21 px), ...
ACQUIRE_CONSISTENT_MIN_QUALITY = 0.8
#: ... px: a head pose from 4-6 of its targets in one camera predicts the others to 0.02-0.16 px
#: there; C10 of onboard_hard, partly under C11's card, measures 0.82-0.92 px off its prediction
#: at quality 0.89-0.91 (not acquired).
ACQUIRE_CONSISTENT_OFFSET_PX = 0.5
#: A prediction within this many of the target's radii of a target measured in the frame is
#: not tried: the nearer target covers it (a card is twice its pattern's radius). A target whose
#: radius is not known yet (a case seeded by ``mdh seed``, which writes radii only for the targets
#: it found) is kept this many of the measured target's radii away: far_side cam_side C02, under
#: C12's card 8 px from its centre with one quadrant showing, was otherwise seeded 2.9 px off its
#: prediction at quality 0.99 and spoilt the camera's frame-0 orientation (0.77 px RMS).
ACQUIRE_CLEARANCE_RADII = 2.0
#: A target whose prediction is inside the image is tried every frame this many times; then
#: (hidden behind something) every ACQUIRE_RETRY_FRAMES frames, until it leaves the image.
ACQUIRE_EVERY_FRAME_TRIES = 3
ACQUIRE_RETRY_FRAMES = 8
#: Margin from the image border of a prediction worth trying when the target's radius is not
#: known yet (not given, never measured), px.
ACQUIRE_DEFAULT_MARGIN_PX = 16.0
#: A target never tracked in the camera is seeded at its prediction (a shape search of ~30 ms:
#: 156 masked ``matchTemplate`` calls) only where the image around the prediction
#: (:func:`mdh_core.track.wide.intensity_spread`, the target's radius) has at least this
#: fraction of the intensity spread of the least contrasted of its owner's tracked targets
#: when they were seeded (dimensionless; the least, not the median, so that a target in a darker
#: part of the scene than its owner's others is still tried). Measured on every acquisition
#: attempt of the shipped hard scenarios (crash_hard, onboard_hard, far_side; generated seeds)
#: and of the issue-21 bench case: the accepted ones had 0.61-2.45 (lowest: crash_hard cam_rear
#: H06 at frame 26, turning into view), the failed ones of hidden targets 0.03-0.23 (the bench's
#: H06, hidden until its seed in frame 400, was tried 52 times in each camera at 0.020-0.022:
#: 1.5 of the camera's 4.2 CPU s). The loop's own test of an occluded lost target
#: (:data:`mdh_core.track.wide.MIN_CONTRAST_RATIO`, against the target's own seed) uses the
#: same 0.25.
ACQUIRE_MIN_CONTRAST_RATIO = 0.25


@dataclass(frozen=True)
class CameraGeometry:
    """What the tracker needs to predict a camera's untracked targets.

    Attributes
    ----------
    K : ndarray, shape (3, 3)
        Camera matrix, px.
    dist : ndarray, shape (n,)
        OpenCV distortion coefficients.
    owners : dict str -> (tuple of str, ndarray shape (N, 3))
        Per owner (``"car"`` or a body name): its target ids and their coordinates in the
        owner's frame, mm (car: CMM; body: the body's target model).
    """

    K: np.ndarray
    dist: np.ndarray
    owners: dict


def case_geometry(case, camera_ids=None):
    """The :class:`CameraGeometry` of every camera of a case.

    Parameters
    ----------
    case : mdh_core.io.case.Case
    camera_ids : iterable of str, optional
        Default: all cameras of the case.

    Returns
    -------
    dict str -> CameraGeometry
    """
    owners = {"car": (tuple(case.car_targets.ids), np.asarray(case.car_targets.xyz_mm, float))}
    for name, body in case.bodies.items():
        owners[name] = (tuple(body.targets.ids), np.asarray(body.targets.xyz_mm, float))
    out = {}
    for cam_id in (case.cameras if camera_ids is None else camera_ids):
        cal = case.cameras[cam_id].calibration
        out[cam_id] = CameraGeometry(np.asarray(cal.K, float), np.asarray(cal.dist, float), owners)
    return out


def project_points(xyz_mm, pose, K, dist):
    """Project points of the owner's frame into the image.

    Parameters
    ----------
    xyz_mm : ndarray, shape (N, 3)
        Points in the owner's frame, mm.
    pose : (ndarray shape (3,), ndarray shape (3,))
        ``(rvec_cam_from_owner, tvec_cam_from_owner_mm)``.
    K : ndarray, shape (3, 3)
    dist : ndarray, shape (n,)

    Returns
    -------
    uv_px : ndarray, shape (N, 2)
        Projections, px; NaN for points not in front of the camera.
    """
    xyz_mm = np.asarray(xyz_mm, float).reshape(-1, 3)
    R = cv2.Rodrigues(pose[0])[0]
    z = xyz_mm @ R[2] + pose[1][2]
    uv, _ = cv2.projectPoints(xyz_mm, pose[0], pose[1], K, dist)
    uv = uv.reshape(-1, 2)
    uv[z <= 0] = np.nan
    return uv


def solve_pose(xyz_mm, uv_px, K, dist, guess=None):
    """The pose of the owner in the camera from its tracked targets (PnP).

    Parameters
    ----------
    xyz_mm : ndarray, shape (N, 3)
        The tracked targets in the owner's frame, mm, N >= :data:`PNP_MIN_TARGETS`.
    uv_px : ndarray, shape (N, 2)
        Their measured centres, px.
    K : ndarray, shape (3, 3)
    dist : ndarray, shape (n,)
    guess : (ndarray, ndarray), optional
        The last frame's pose, the starting point of the iterative solver.

    Returns
    -------
    (rvec_cam_from_owner, tvec_cam_from_owner_mm) or None
        None with fewer than :data:`PNP_MIN_TARGETS` targets, when the solver fails or the
        RMS reprojection error exceeds :data:`PNP_MAX_RMS_PX`.
    """
    obj = np.ascontiguousarray(np.asarray(xyz_mm, float).reshape(-1, 3))
    img = np.ascontiguousarray(np.asarray(uv_px, float).reshape(-1, 2))
    if len(obj) < PNP_MIN_TARGETS:
        return None
    starts = ([guess] if guess is not None else []) + [None]
    for start in starts:
        try:
            if start is None:
                ok, rvec, tvec = cv2.solvePnP(obj, img, K, dist, flags=cv2.SOLVEPNP_SQPNP)
                if ok:
                    rvec, tvec = cv2.solvePnPRefineLM(obj, img, K, dist, rvec, tvec)
            else:
                ok, rvec, tvec = cv2.solvePnP(obj, img, K, dist, start[0].copy(), start[1].copy(),
                                              useExtrinsicGuess=True, flags=cv2.SOLVEPNP_ITERATIVE)
        except cv2.error:
            continue
        if not ok:
            continue
        pose = (rvec.reshape(3), tvec.reshape(3))
        uv = project_points(obj, pose, K, dist)
        err = uv - img
        if np.all(np.isfinite(err)) and float(np.sqrt(np.mean(np.sum(err ** 2, axis=1)))) <= PNP_MAX_RMS_PX:
            return pose
    return None


def is_covered(uv_px, radius_px, measured_uvr):
    """Whether an untracked target's prediction lies under a target measured in the frame.

    Parameters
    ----------
    uv_px : (float, float)
        The prediction, px.
    radius_px : float or None
        The target's radius, px; None when not known yet.
    measured_uvr : iterable of (float, float, float)
        The targets measured in the frame: centre u, v and radius, px.

    Returns
    -------
    bool
        True when a measured centre lies within :data:`ACQUIRE_CLEARANCE_RADII` times
        ``radius_px`` of the prediction, or (``radius_px`` None) within that many of the measured
        target's own radius.
    """
    u, v = uv_px
    return any(math.hypot(u - mu, v - mv) < ACQUIRE_CLEARANCE_RADII * (radius_px if radius_px is not None else mr)
               for mu, mv, mr in measured_uvr)


def has_target_contrast(image, uv_px, radius_px, reference_spreads):
    """Whether the image around an untracked target's prediction could hold the target.

    A cheap test before seeding a never-tracked target there
    (:func:`mdh_core.track.seeding.seed_target`, ~30 ms) or detecting a lost one there: the
    intensity spread around the prediction must reach :data:`ACQUIRE_MIN_CONTRAST_RATIO` times
    the smallest of ``reference_spreads`` (the loop passes the spreads of the owner's targets in
    their seed frames for a never-tracked target, the target's own for a lost one). A hidden
    target shows the surface in front of it, or a smooth one; a target in view its pattern's
    contrast.

    Parameters
    ----------
    image : ndarray or LazyFrame, shape (h, w)
        The frame (only the window around ``uv_px`` is read).
    uv_px : (float, float)
        The prediction, px.
    radius_px : float or None
        The target's apparent radius, px (the window is
        :data:`mdh_core.track.wide.CONTRAST_WINDOW_RADII` of it). None (not known yet): True.
    reference_spreads : sequence of float or None
        Intensity spreads around seeded targets, image units (DN); None, empty or all zero:
        True (nothing to compare with).

    Returns
    -------
    bool
        False only when the spread is below the fraction (the loop then makes no attempt there;
        the window off the image: True).
    """
    refs = [s for s in (reference_spreads or ()) if s > 0.0]
    if radius_px is None or not refs:
        return True
    spread = intensity_spread(image, uv_px, radius_px)
    return spread is None or spread >= ACQUIRE_MIN_CONTRAST_RATIO * min(refs)


def acquisition_accepted(quality, offset_px, min_quality):
    """Whether a measurement at a target's pose prediction is enough to start tracking it.

    For a target never tracked in the camera, or lost for longer than ``coast_frames`` (its
    reference quality is gone): the evidence a first acquisition needs.

    Parameters
    ----------
    quality : float
        The measurement's quality (dimensionless, [0, 1]).
    offset_px : float
        Its distance from the prediction (:func:`project_points` of the owner's pose), px.
    min_quality : float
        The target's ``min_quality`` option.

    Returns
    -------
    bool
        True when the quality reaches :data:`ACQUIRE_MIN_QUALITY` within
        :data:`ACQUIRE_MAX_OFFSET_PX`, or :data:`ACQUIRE_CONSISTENT_MIN_QUALITY` within
        :data:`ACQUIRE_CONSISTENT_OFFSET_PX` (the pose confirms what the lower quality alone
        does not); never below ``min_quality``.
    """
    if not (np.isfinite(quality) and np.isfinite(offset_px)) or quality < min_quality:
        return False
    if offset_px <= ACQUIRE_CONSISTENT_OFFSET_PX and quality >= ACQUIRE_CONSISTENT_MIN_QUALITY:
        return True
    return offset_px <= ACQUIRE_MAX_OFFSET_PX and quality >= ACQUIRE_MIN_QUALITY
