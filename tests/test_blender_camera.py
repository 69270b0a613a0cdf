"""mdh_core.geometry.blender_camera: OpenCV K <-> Blender camera data, and matrix_world.

Independent reference: a direct transcription of Blender's view-plane construction
(``BKE_camera_params_compute_viewplane`` + ``window_translate``/``perspective_m4`` of the
render pipeline) projecting a point through the resulting frustum into Blender pixel
coordinates (pixel centres at +0.5), then shifted by 0.5 to OpenCV's convention; compared with
``cv2.projectPoints``. Tolerances: 1e-9 px (both are exact closed forms in float64).
"""

import cv2
import numpy as np
import pytest

from mdh_core.geometry.blender_camera import (
    K_from_blender_camera_params,
    T_car_from_cam_from_blender_matrix_world,
    apply_blender_camera_params,
    blender_camera_params,
    blender_matrix_world,
)
from mdh_core.errors import MdhInputError
from mdh_core.geometry.transforms import transform_from
from scipy.spatial.transform import Rotation

TOL_PX = 1e-9


def _blender_project(p_blcam, params, sensor_height=None):
    """Blender's pinhole: Blender-camera point (x right, y up, looking -z) -> OpenCV pixel."""
    w = params["resolution_x"] * params["resolution_percentage"] // 100
    h = params["resolution_y"] * params["resolution_percentage"] // 100
    ax, ay = params["pixel_aspect_x"], params["pixel_aspect_y"]
    ycor = ay / ax
    fit = params["sensor_fit"]
    if fit == "AUTO":
        fit = "HORIZONTAL" if ax * w >= ay * h else "VERTICAL"
    sensor = params["sensor_width"] if fit == "HORIZONTAL" else sensor_height
    viewfac = w if fit == "HORIZONTAL" else ycor * h
    clip = 0.1
    pixsize = sensor * clip / params["lens"] / viewfac
    xmin, xmax = -0.5 * w, 0.5 * w
    ymin, ymax = -0.5 * ycor * h, 0.5 * ycor * h
    dx, dy = params["shift_x"] * viewfac, params["shift_y"] * viewfac
    xmin, xmax, ymin, ymax = ((xmin + dx) * pixsize, (xmax + dx) * pixsize,
                              (ymin + dy) * pixsize, (ymax + dy) * pixsize)
    # intersect with the near plane z = -clip, then map the view plane linearly onto pixels
    x, y, z = p_blcam[..., 0], p_blcam[..., 1], p_blcam[..., 2]
    xp, yp = x * clip / -z, y * clip / -z
    u_bl = (xp - xmin) / (xmax - xmin) * w          # Blender: pixel i covers [i, i + 1]
    v_bl = (ymax - yp) / (ymax - ymin) * h          # from the top row down
    return np.stack([u_bl - 0.5, v_bl - 0.5], axis=-1)


def _cases():
    return [
        (np.array([[1400.0, 0, 515.5], [0, 1400.0, 508.5], [0, 0, 1]]), (1024, 1024)),
        (np.array([[812.3, 0, 300.1], [0, 845.9, 190.7], [0, 0, 1]]), (640, 400)),   # fy > fx
        (np.array([[950.0, 0, 170.2], [0, 901.0, 260.0], [0, 0, 1]]), (320, 480)),   # fx > fy, portrait
        (np.array([[120.0, 0, 47.0], [0, 120.0, 48.5], [0, 0, 1]]), (96, 96)),
    ]


@pytest.mark.parametrize("K,size", _cases())
def test_projection_matches_opencv(K, size):
    rng = np.random.default_rng(1)
    params = blender_camera_params(K, size)
    assert params["sensor_fit"] == "HORIZONTAL"
    assert params["pixel_aspect_x"] >= 1.0 and params["pixel_aspect_y"] >= 1.0
    pts_cv = np.column_stack([rng.uniform(-300, 300, 50), rng.uniform(-300, 300, 50), rng.uniform(500, 3000, 50)])
    uv_cv, _ = cv2.projectPoints(pts_cv, np.zeros(3), np.zeros(3), K, np.zeros(5))
    pts_bl = pts_cv * [1.0, -1.0, -1.0]
    uv_bl = _blender_project(pts_bl, params)
    assert np.max(np.abs(uv_bl - uv_cv[:, 0])) < TOL_PX


@pytest.mark.parametrize("K,size", _cases())
def test_round_trip(K, size):
    K2, size2 = K_from_blender_camera_params(**blender_camera_params(K, size, sensor_width=23.7))
    assert size2 == size
    assert np.max(np.abs(K2 - K)) < 1e-9


@pytest.mark.parametrize("fit", ["VERTICAL", "AUTO"])
def test_general_blender_camera_inverse(fit):
    """Any Blender camera: the K found projects like Blender itself."""
    params = {"lens": 35.0, "sensor_width": 36.0, "sensor_fit": fit, "shift_x": 0.031, "shift_y": -0.052,
              "pixel_aspect_x": 1.0, "pixel_aspect_y": 1.1, "resolution_x": 400, "resolution_y": 700,
              "resolution_percentage": 100}
    K, size = K_from_blender_camera_params(**params, sensor_height=24.0)
    assert size == (400, 700)
    rng = np.random.default_rng(2)
    pts_cv = np.column_stack([rng.uniform(-200, 200, 20), rng.uniform(-300, 300, 20), rng.uniform(800, 2000, 20)])
    uv_cv, _ = cv2.projectPoints(pts_cv, np.zeros(3), np.zeros(3), K, np.zeros(5))
    uv_bl = _blender_project(pts_cv * [1.0, -1.0, -1.0], params, sensor_height=24.0)
    assert np.max(np.abs(uv_bl - uv_cv[:, 0])) < TOL_PX


def test_known_values():
    """Hand-computed: W=100, cx = 49.5 (centre) -> shift 0; cx = 39.5 -> shift_x = 0.1."""
    K = np.array([[200.0, 0, 39.5], [0, 200.0, 54.5], [0, 0, 1]])
    p = blender_camera_params(K, (100, 80), sensor_width=36.0)
    assert p["lens"] == pytest.approx(72.0)
    assert p["shift_x"] == pytest.approx(0.1)
    assert p["shift_y"] == pytest.approx(0.15)
    assert (p["resolution_x"], p["resolution_y"]) == (100, 80)


def test_matrix_world_round_trip_and_axes():
    R = Rotation.from_euler("xyz", [10, -20, 30], degrees=True).as_matrix()
    T = transform_from(R, [100.0, -1800.0, -650.0])
    M = blender_matrix_world(T, mm_per_blender_unit=1000.0)
    # Blender camera looks down its -z: the OpenCV optical axis is -M[:3, 2]
    assert np.allclose(-M[:3, 2], R[:, 2])
    assert np.allclose(M[:3, 1], -R[:, 1])          # Blender +y up = OpenCV -y
    assert np.allclose(M[:3, 3], T[:3, 3] / 1000.0)
    T_world = transform_from(np.eye(3), [5.0, 0, 0])
    M2 = blender_matrix_world(T, T_world_from_car=T_world)
    assert np.allclose(T_car_from_cam_from_blender_matrix_world(M2, T_world_from_car=T_world), T)
    batch = np.stack([T, T])
    assert np.allclose(T_car_from_cam_from_blender_matrix_world(blender_matrix_world(batch, mm_per_blender_unit=10.0),
                                                                mm_per_blender_unit=10.0), batch)


def test_apply_params_duck_typed():
    class Obj:
        pass
    cam, render = Obj(), Obj()
    p = blender_camera_params(np.array([[500.0, 0, 60], [0, 510.0, 40], [0, 0, 1]]), (128, 96))
    apply_blender_camera_params(p, cam, render)
    assert cam.type == "PERSP" and cam.sensor_fit == "HORIZONTAL" and cam.lens == p["lens"]
    assert render.resolution_x == 128 and render.pixel_aspect_x == p["pixel_aspect_x"]


@pytest.mark.parametrize("K,size", [
    (np.array([[100.0, 1.0, 50], [0, 100.0, 50], [0, 0, 1]]), (100, 100)),   # skew
    (np.array([[-100.0, 0, 50], [0, 100.0, 50], [0, 0, 1]]), (100, 100)),   # negative focal
    (np.eye(3), (100.5, 100)),                                              # non-integer size
])
def test_bad_input(K, size):
    with pytest.raises(MdhInputError):
        blender_camera_params(K, size)


def test_vertical_fit_needs_sensor_height():
    with pytest.raises(MdhInputError, match="sensor_height"):
        K_from_blender_camera_params(35.0, 36.0, 0.0, 0.0, 100, 100, sensor_fit="VERTICAL")
