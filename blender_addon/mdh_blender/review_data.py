"""bpy-free data of the presentation ("review") scene: shot list, camera paths, graph geometry.

Frames and units: ``car`` is Blender's world (mm, car z points down, so "up" is -z); output
frames are numbered from 0 at ``REVIEW_FPS``; a shot's ``case_frame`` is the contract frame whose
pose, heat map and distance are shown (no pose is interpolated: slow motion repeats frames).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._deps import MdhInputError

PRESETS = ("review", "camera", "hold", "orbit")
#: Output frame rate of the review movie (frames per second).
REVIEW_FPS = 30
#: Slow-motion hold: case frames before/after the minimum, output frames per case frame, and
#: output frames the minimum is held still.
HOLD_BEFORE, HOLD_AFTER, HOLD_REPEAT, HOLD_STILL = 24, 6, 3, 24
#: Orbit: output frames for one turn, elevation above the head (deg).
ORBIT_FRAMES, ORBIT_ELEVATION_DEG = 120, 15.0
#: The one lens of the review camera (mm, 36 mm sensor width: 40 deg horizontal field of view).
LENS_MM, SENSOR_MM = 50.0, 36.0
#: Framing: the head's radius times this is half the image height (camera distance follows).
FRAME_HEAD_RADII = 2.2
#: Cutaway (:func:`cutaway_keys`): car parts between the camera and the head (nearer than its
#: centre minus CUT_HEAD_RADII head radii, inside a cone of CUT_CONE_RADII head radii around it)
#: are drawn see-through, so nothing hides the head.
CUT_HEAD_RADII, CUT_CONE_RADII = 0.5, 1.25
#: Up in the car frame (car z points down).
UP_CAR = np.array([0.0, 0.0, -1.0])


@dataclass(frozen=True)
class Shots:
    """Per output frame (N,): the case frame shown, the shot's name and the camera pose.

    Attributes
    ----------
    case_frame : ndarray of int (N,)
    shot : tuple of str (N,)  ``"camera"``, ``"hold"`` or ``"orbit"``
    T_car_from_cvcam : ndarray (N, 4, 4)
        OpenCV-convention camera pose (x right, y down, z forward) in ``car``.
    """

    case_frame: np.ndarray
    shot: tuple
    T_car_from_cvcam: np.ndarray


def look_at(eye, target, up=UP_CAR):
    """``T_car_from_cvcam`` (4, 4) of a camera at ``eye`` looking at ``target``, ``up`` up in the image."""
    eye, target = np.asarray(eye, float), np.asarray(target, float)
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, float))  # image right; then y = z x x points down the image (car down)
    if np.linalg.norm(x) < 1e-9:
        x = np.cross(z, [1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, y, z])
    T[:3, 3] = eye
    return T


def framing_distance_mm(head_radius_mm, aspect_hw):
    """Camera distance (mm) at which ``FRAME_HEAD_RADII`` head radii are half the image height."""
    half_h = 0.5 * SENSOR_MM * aspect_hw  # sensor height (mm) / 2 at fit HORIZONTAL
    return FRAME_HEAD_RADII * head_radius_mm * LENS_MM / half_h


def hold_direction(view_dir_car, line_dir_car):
    """Unit direction of the ``hold`` camera: across the closest-point line, near the real camera's.

    The real camera's direction with its component along the line removed, so the line is seen
    at its full length (perpendicular to the view); if the camera looks along the line, the
    horizontal direction perpendicular to it.

    Parameters
    ----------
    view_dir_car : (3,)  direction from the look-at point towards the real camera
    line_dir_car : (3,)  closest-point line at the minimum (head point to part point), ``car``
    """
    d = np.asarray(view_dir_car, float)
    d = d / np.linalg.norm(d)
    u = np.asarray(line_dir_car, float)
    n = np.linalg.norm(u)
    if not n > 1e-9:
        return d
    u = u / n
    h = d - np.dot(d, u) * u
    if np.linalg.norm(h) < 0.2:  # the camera looks (almost) along the line
        h = np.cross(u, UP_CAR)
        if np.linalg.norm(h) < 1e-9:
            h = np.cross(u, [1.0, 0.0, 0.0])
        h = h if np.dot(h, d) >= 0 else -h
    return h / np.linalg.norm(h)


def shot_list(preset, frames, f_min, centre_min_car, view_dir_car, head_radius_mm, aspect_hw,
              centre_of_frame=None, line_dir_car=None):
    """Output frames of a preset.

    Parameters
    ----------
    preset : {"review", "camera", "hold", "orbit"}
        ``camera``: the whole test from the real camera's direction; ``hold``: slow motion into the
        minimum (each case frame ``HOLD_REPEAT`` times) and a still; ``orbit``: one turn around the
        head at the minimum; ``review``: the three in that order.
    frames : array of int
        Case frames with a pose (sorted).
    f_min : int
        Case frame of the minimum distance.
    centre_min_car : (3,)
        Where the camera looks at the minimum (mm, ``car``): between the head and the contact.
    view_dir_car : (3,)
        Direction from the look-at point towards the real camera.
    head_radius_mm, aspect_hw : float
        Framing (head size; image height / width).
    centre_of_frame : callable(frame) -> (3,), optional
        Look-at point of the ``camera`` shot per case frame (default ``centre_min_car``).
    line_dir_car : (3,), optional
        Closest-point line at the minimum: the ``hold`` shot looks across it
        (:func:`hold_direction`); default: the real camera's direction.

    Returns
    -------
    Shots
    """
    if preset not in PRESETS:
        raise MdhInputError(f"preset {preset!r}: use one of {', '.join(PRESETS)}")
    frames = np.asarray(frames, dtype=np.int64)
    if f_min not in set(frames.tolist()):
        raise MdhInputError(f"frame {f_min} of the minimum distance has no pose")
    d = np.asarray(view_dir_car, float)
    d = d / np.linalg.norm(d)
    dist = framing_distance_mm(head_radius_mm, aspect_hw)
    c_min = np.asarray(centre_min_car, float)
    cf, names, poses = [], [], []
    if preset in ("review", "camera"):
        for f in frames:
            c = c_min if centre_of_frame is None else np.asarray(centre_of_frame(int(f)), float)
            cf.append(int(f))
            names.append("camera")
            poses.append(look_at(c + 1.6 * dist * d, c))
    if preset in ("review", "hold"):
        d_cam, d = d, (d if line_dir_car is None else hold_direction(d, line_dir_car))
        i = int(np.searchsorted(frames, f_min))
        seq = frames[max(0, i - HOLD_BEFORE):i + 1]
        n = len(seq) * HOLD_REPEAT + HOLD_STILL
        zoom = np.linspace(1.6, 1.0, n)  # dolly in towards the minimum
        k = 0
        for f in seq:
            for _ in range(HOLD_REPEAT):
                cf.append(int(f)); names.append("hold"); poses.append(look_at(c_min + zoom[k] * dist * d, c_min))
                k += 1
        for _ in range(HOLD_STILL):
            cf.append(int(f_min)); names.append("hold"); poses.append(look_at(c_min + zoom[k] * dist * d, c_min))
            k += 1
        tail = frames[i + 1:i + 1 + HOLD_AFTER] if preset == "hold" else frames[:0]
        for f in tail:
            for _ in range(HOLD_REPEAT):
                cf.append(int(f)); names.append("hold"); poses.append(look_at(c_min + dist * d, c_min))
        d = d_cam
    if preset in ("review", "orbit"):
        # orbit about the car's vertical (-z) through the look-at point, starting at the camera's side
        up = UP_CAR
        h = d - np.dot(d, up) * up
        h = h / np.linalg.norm(h) if np.linalg.norm(h) > 1e-9 else np.array([1.0, 0.0, 0.0])
        side = np.cross(up, h)
        el = np.radians(ORBIT_ELEVATION_DEG)
        for a in np.linspace(0.0, 2 * np.pi, ORBIT_FRAMES, endpoint=False):
            v = np.cos(el) * (np.cos(a) * h + np.sin(a) * side) + np.sin(el) * up
            cf.append(int(f_min)); names.append("orbit"); poses.append(look_at(c_min + dist * v, c_min))
    return Shots(np.array(cf, dtype=np.int64), tuple(names), np.stack(poses))


def cutaway_keys(T_car_from_cvcam, head_centre_car, head_radius_mm):
    """Per output frame, the cone through which the car parts in front of the head are see-through.

    A surface point ``p`` is see-through when it lies between the camera and the head and inside
    the cone from the camera around the head's silhouette: with ``v = p - eye``, ``t = v . unit``,
    ``t < depth_mm`` and ``|v - t unit| < cone * t``. So nothing hides the head, and parts beside
    or behind it stay as they are.

    Parameters
    ----------
    T_car_from_cvcam : (N, 4, 4)
        Review camera poses (OpenCV convention).
    head_centre_car : (N, 3)
        The head's centre per output frame (mm, ``car``).
    head_radius_mm : float

    Returns
    -------
    eye : ndarray (N, 3)  camera centre (mm, ``car``)
    unit : ndarray (N, 3)  unit vector from the camera to the head's centre
    depth_mm : ndarray (N,)  distance along ``unit`` up to which parts are cut, never negative
    cone : ndarray (N,)  radius of the cone per mm along ``unit``
    """
    T = np.asarray(T_car_from_cvcam, float)
    c = np.asarray(head_centre_car, float)
    eye = T[:, :3, 3].copy()
    v = c - eye
    dist = np.linalg.norm(v, axis=1)
    unit = v / np.maximum(dist, 1e-9)[:, None]
    r = float(head_radius_mm)
    depth = np.maximum(dist - CUT_HEAD_RADII * r, 0.0)
    cone = CUT_CONE_RADII * r / np.maximum(dist, 1e-9)
    return eye, unit, depth, cone


def shot_caption(shot, case_fps, camera):
    """What an output frame of ``shot`` shows, for the frame's corner: view and playback speed."""
    if shot == "orbit":
        return "orbit at the minimum, time stopped"
    repeat = HOLD_REPEAT if shot == "hold" else 1
    slow = float(case_fps) * repeat / REVIEW_FPS
    speed = f"{slow:.0f}x slower than real time" if slow >= 1.5 else "real time"
    what = "slow motion into the minimum" if shot == "hold" else f"from {camera}'s direction"
    return f"{what}, {speed}"


def nice_ticks(lo, hi, n=4):
    """About ``n`` round values (1, 2, 2.5 or 5 x 10^k apart) from ``lo`` to ``hi``."""
    raw = max(float(hi) - float(lo), 1e-9) / n
    mag = 10.0 ** np.floor(np.log10(raw))
    step = mag * min(m for m in (1.0, 2.0, 2.5, 5.0, 10.0) if m * mag >= raw)
    return np.arange(np.ceil(lo / step) * step, hi + 1e-9 * step, step)


def graph_layout(time_ms, distance_mm):
    """The distance-time curve in graph units: x in 0..1 (time), y in 0..1 (0 mm at the bottom).

    Returns
    -------
    xy : ndarray (N, 2)
    y_ticks_mm : ndarray  round values from 0 to the top of the axis
    d_top_mm : float
    """
    t = np.asarray(time_ms, float)
    d = np.asarray(distance_mm, float)
    ok = np.isfinite(t) & np.isfinite(d)
    t, d = t[ok], d[ok]
    if len(t) < 2:
        raise MdhInputError("the distance curve needs at least two frames with a distance")
    raw = max(float(d.max()), 1.0) / 4
    mag = 10.0 ** np.floor(np.log10(raw))
    step = mag * min(m for m in (1.0, 2.0, 2.5, 5.0, 10.0) if m * mag >= raw)
    d_top = float(np.ceil(max(float(d.max()), 1.0) / step) * step)
    x = (t - t.min()) / max(float(t.max() - t.min()), 1e-9)
    return np.column_stack([x, d / d_top]), np.arange(0.0, d_top + 1e-9, step), d_top


def heat_colours_linear(distance_mm):
    """Linear RGBA (V, 4) float32 of the heat scale, for a Blender colour attribute."""
    from ._deps import heatscale

    rgb = heatscale.srgb_to_linear(heatscale.heat_rgb(distance_mm))
    return np.concatenate([rgb, np.ones((len(rgb), 1))], axis=1).astype(np.float32)
