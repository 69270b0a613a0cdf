"""Exact mapping between an OpenCV pinhole camera and Blender camera data (pure numpy, no bpy).

Used by the synthetic renderer (``synthetic/``) and the Blender add-on: both must put the
image of a car-frame point at exactly the pixel that :func:`mdh_core.geometry.camera.project_points`
gives (without distortion: Blender renders a pinhole image; distortion is applied afterwards
by remapping, see ``docs/synthetic.md``).

The mapping (Blender's ``BKE_camera_params_compute_viewplane``; measured to ~0.03 px with
Cycles, see ``shared/notes/blender-headless-facts.md``)
------------------------------------------------------------------------------------------
With ``W, H = image_size`` and ``ycor = pixel_aspect_y / pixel_aspect_x``:

* ``render.resolution_x, resolution_y = W, H``; ``resolution_percentage = 100``.
* ``pixel_aspect_x, pixel_aspect_y = (fy / fx, 1) if fy >= fx else (1, fx / fy)`` (both >= 1,
  as Blender requires), so ``ycor = fx / fy``.
* ``sensor_fit = 'HORIZONTAL'`` (never ``'AUTO'``, whose meaning depends on the image shape);
  ``lens = fx * sensor_width / W`` (mm of lens per mm of sensor: only the ratio matters).
* ``shift_x = ((W - 1) / 2 - cx) / W``; ``shift_y = (cy - (H - 1) / 2) * ycor / W``. Blender
  measures shifts in units of the view-plane width (``'HORIZONTAL'`` fit) and has its pixel
  centres at +0.5, OpenCV at integers: hence the ``(W - 1) / 2`` terms.
* Axes: Blender's camera looks down its -z with +y up, OpenCV's down +z with +y down:
  ``matrix_world = T_world_from_cvcam @ diag(1, -1, -1, 1)`` (:mod:`mdh_core.geometry.frames`).

For a general Blender camera (any ``sensor_fit``), :func:`K_from_blender_camera_params` uses
``viewfac = W`` for a horizontal fit and ``viewfac = ycor * H`` for a vertical one (``'AUTO'``
is horizontal when ``pixel_aspect_x * W >= pixel_aspect_y * H``): ``fx = lens * viewfac /
sensor_size``, ``fy = fx / ycor``, ``cx = (W - 1) / 2 - shift_x * viewfac``, ``cy = (H - 1) / 2 +
shift_y * viewfac / ycor``, where ``sensor_size`` is ``sensor_height`` for a vertical fit and
``sensor_width`` otherwise.

Units: Blender scenes may use any length unit; ``mm_per_blender_unit`` converts translations
(1 for a scene modelled in mm, 1000 for metres).
"""

from __future__ import annotations

import math

import numpy as np

from mdh_core.errors import MdhInputError
from mdh_core.geometry.frames import (
    T_world_from_cvcam_from_blender_matrix_world,
    blender_matrix_world_from_T_world_from_cvcam,
)

__all__ = [
    "DEFAULT_SENSOR_WIDTH_MM",
    "blender_camera_params",
    "K_from_blender_camera_params",
    "apply_blender_camera_params",
    "blender_matrix_world",
    "T_car_from_cam_from_blender_matrix_world",
]

#: Sensor width written into Blender camera data (mm). Only ``lens / sensor_width`` matters.
DEFAULT_SENSOR_WIDTH_MM = 36.0
#: ``K`` must have zero skew and last row (0, 0, 1) within this (px / dimensionless).
K_FORM_TOL = 1e-9

_SENSOR_FITS = ("HORIZONTAL", "VERTICAL", "AUTO")


def _check_K_size(K, image_size):
    K = np.asarray(K, dtype=float)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)):
        raise MdhInputError(f"K: expected a finite 3x3 camera matrix, got shape {K.shape}")
    if abs(K[0, 1]) > K_FORM_TOL or abs(K[1, 0]) > K_FORM_TOL or np.max(np.abs(K[2] - [0, 0, 1])) > K_FORM_TOL:
        raise MdhInputError(f"K: expected [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], got {K.tolist()}")
    if not (K[0, 0] > 0 and K[1, 1] > 0):
        raise MdhInputError(f"K: focal lengths must be positive, got fx={K[0, 0]}, fy={K[1, 1]}")
    size = np.asarray(image_size)
    if size.shape != (2,) or np.any(size != np.round(size)) or np.any(size < 1):
        raise MdhInputError(f"image_size: expected two positive integers [width, height], got {image_size!r}")
    return K, int(size[0]), int(size[1])


def blender_camera_params(K, image_size, sensor_width=DEFAULT_SENSOR_WIDTH_MM):
    """Blender camera and render settings that reproduce an OpenCV pinhole camera exactly.

    Parameters
    ----------
    K : array-like, shape (3, 3)
        OpenCV camera matrix (px), no skew.
    image_size : (int, int)
        ``(width, height)`` px.
    sensor_width : float
        Sensor width to write (mm); any positive value gives the same image.

    Returns
    -------
    dict
        ``lens`` (mm), ``sensor_width`` (mm), ``sensor_fit`` (``'HORIZONTAL'``), ``shift_x``,
        ``shift_y`` (fractions of the view-plane width), ``pixel_aspect_x``, ``pixel_aspect_y``
        (both >= 1), ``resolution_x``, ``resolution_y`` (px), ``resolution_percentage`` (100).
        Camera-data keys: lens, sensor_width, sensor_fit, shift_x, shift_y; the others belong
        to ``scene.render`` (see :func:`apply_blender_camera_params`).
    """
    K, w, h = _check_K_size(K, image_size)
    if not (math.isfinite(sensor_width) and sensor_width > 0):
        raise MdhInputError(f"sensor_width must be positive, got {sensor_width!r}")
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    asp_x, asp_y = (fy / fx, 1.0) if fy >= fx else (1.0, fx / fy)
    ycor = asp_y / asp_x
    return {
        "lens": float(fx * sensor_width / w),
        "sensor_width": float(sensor_width),
        "sensor_fit": "HORIZONTAL",
        "shift_x": float(((w - 1) / 2.0 - cx) / w),
        "shift_y": float((cy - (h - 1) / 2.0) * ycor / w),
        "pixel_aspect_x": float(asp_x),
        "pixel_aspect_y": float(asp_y),
        "resolution_x": w,
        "resolution_y": h,
        "resolution_percentage": 100,
    }


def K_from_blender_camera_params(lens, sensor_width, shift_x, shift_y, resolution_x, resolution_y,
                                 sensor_fit="HORIZONTAL", pixel_aspect_x=1.0, pixel_aspect_y=1.0,
                                 resolution_percentage=100, sensor_height=None):
    """OpenCV camera matrix and image size of a Blender camera (inverse of :func:`blender_camera_params`).

    Accepts ``**blender_camera_params(K, size)`` and also any Blender camera (all fits).

    Parameters
    ----------
    lens, sensor_width : float
        Focal length and sensor width (mm).
    shift_x, shift_y : float
        Lens shift (fractions of the view-plane's larger fitted dimension, as Blender).
    resolution_x, resolution_y : int
        Render resolution (px) before ``resolution_percentage``.
    sensor_fit : {"HORIZONTAL", "VERTICAL", "AUTO"}
    pixel_aspect_x, pixel_aspect_y : float
    resolution_percentage : int
        The image is ``round(resolution * percentage / 100)`` px (Blender truncates; exact for 100).
    sensor_height : float, optional
        Needed for ``'VERTICAL'`` fit (mm).

    Returns
    -------
    K : ndarray, shape (3, 3)
        Camera matrix (px).
    image_size : tuple of int
        ``(width, height)`` px.
    """
    if sensor_fit not in _SENSOR_FITS:
        raise MdhInputError(f"sensor_fit must be one of {', '.join(_SENSOR_FITS)}, got {sensor_fit!r}")
    for name, v in (("lens", lens), ("sensor_width", sensor_width), ("pixel_aspect_x", pixel_aspect_x),
                    ("pixel_aspect_y", pixel_aspect_y)):
        if not (math.isfinite(v) and v > 0):
            raise MdhInputError(f"{name} must be positive, got {v!r}")
    w = int(resolution_x * resolution_percentage // 100)
    h = int(resolution_y * resolution_percentage // 100)
    if w < 1 or h < 1:
        raise MdhInputError(f"resolution {resolution_x}x{resolution_y} at {resolution_percentage} % is empty")
    ycor = pixel_aspect_y / pixel_aspect_x
    fit = sensor_fit
    if fit == "AUTO":
        fit = "HORIZONTAL" if pixel_aspect_x * w >= pixel_aspect_y * h else "VERTICAL"
    if fit == "HORIZONTAL":
        viewfac, sensor = float(w), float(sensor_width)
    else:
        if sensor_height is None or not (math.isfinite(sensor_height) and sensor_height > 0):
            raise MdhInputError(f"sensor_fit {sensor_fit!r} resolves to VERTICAL: a positive sensor_height is needed")
        viewfac, sensor = ycor * h, float(sensor_height)
    fx = lens * viewfac / sensor
    fy = fx / ycor
    cx = (w - 1) / 2.0 - shift_x * viewfac
    cy = (h - 1) / 2.0 + shift_y * viewfac / ycor
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    return K, (w, h)


def apply_blender_camera_params(params, camera_data, render):
    """Write :func:`blender_camera_params` into Blender objects (duck-typed; no bpy import here).

    Parameters
    ----------
    params : dict
        From :func:`blender_camera_params`.
    camera_data : bpy.types.Camera
        Receives ``type = 'PERSP'``, lens, sensor_width, sensor_fit, shift_x, shift_y.
    render : bpy.types.RenderSettings
        ``scene.render``: receives resolution and pixel aspect.
    """
    camera_data.type = "PERSP"
    for key in ("sensor_fit", "sensor_width", "lens", "shift_x", "shift_y"):
        setattr(camera_data, key, params[key])
    for key in ("resolution_x", "resolution_y", "resolution_percentage", "pixel_aspect_x", "pixel_aspect_y"):
        setattr(render, key, params[key])


def blender_matrix_world(T_car_from_cam, T_world_from_car=None, mm_per_blender_unit=1.0):
    """Blender ``camera.matrix_world`` of an OpenCV camera pose.

    Parameters
    ----------
    T_car_from_cam : array-like, shape (4, 4) or (F, 4, 4)
        OpenCV camera pose in ``car`` (mm).
    T_world_from_car : array-like, shape (4, 4), optional
        Pose of the car in the Blender world (mm); identity by default.
    mm_per_blender_unit : float
        1 for a Blender scene in mm, 1000 for one in metres.

    Returns
    -------
    matrix_world : ndarray, shape (4, 4) or (F, 4, 4)
        In Blender units.
    """
    T = np.asarray(T_car_from_cam, dtype=float)
    if T_world_from_car is not None:
        T = np.asarray(T_world_from_car, dtype=float) @ T
    M = blender_matrix_world_from_T_world_from_cvcam(T).copy()
    M[..., :3, 3] /= mm_per_blender_unit
    return M


def T_car_from_cam_from_blender_matrix_world(matrix_world, T_world_from_car=None, mm_per_blender_unit=1.0):
    """Inverse of :func:`blender_matrix_world`: OpenCV ``T_car_from_cam`` (mm) of a Blender camera.

    ``matrix_world`` must be rigid (no scale): Blender's camera scale does not change its image.
    """
    M = np.asarray(matrix_world, dtype=float).copy()
    M[..., :3, 3] *= mm_per_blender_unit
    T = T_world_from_cvcam_from_blender_matrix_world(M)
    if T_world_from_car is not None:
        from mdh_core.geometry.transforms import invert_transform

        T = invert_transform(np.asarray(T_world_from_car, dtype=float)) @ T
    return T
