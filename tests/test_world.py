"""Tests of synthetic.world and synthetic.casefile, the pieces both synthetic paths share.

References: brute-force sampling (segment against sphere), the angle between optical axes from
their dot product, rotation angles from the matrix trace, the ellipsoid equation, hand-worked
selections, numpy statistics, tomllib (the TOML writer read back).
"""

import math
import tomllib

import numpy as np
import pytest

from mdh_core.geometry.camera import Camera
from mdh_core.io.tables import Tracks
from synthetic import casefile, world


def test_segment_crosses_unit_sphere_against_sampling():
    rng = np.random.default_rng(0)
    c = rng.uniform(-2.5, 2.5, (4000, 3))
    d = rng.uniform(-4.0, 4.0, (4000, 3))
    got = world.segment_crosses_unit_sphere(c, d)
    s = np.linspace(0.0, 1.0, 4001)
    r_min = np.linalg.norm(c[:, None, :] + s[None, :, None] * d[:, None, :], axis=-1)
    inside = (r_min < 1.0).any(axis=1)
    # sampling misses only grazing segments: compare away from the surface
    clear = np.abs(r_min.min(axis=1) - 1.0) > 1e-3
    assert got.sum() > 200 and (~got).sum() > 2000
    np.testing.assert_array_equal(got[clear], inside[clear])


@pytest.mark.parametrize("n, angle, elev", [(1, 30.0, 10.0), (2, 30.0, 10.0), (3, 25.0, 20.0)])
def test_layout_cameras_have_the_angle_distance_and_elevation(n, angle, elev):
    look = np.array([100.0, 5.0, -690.0])
    T = world.layout_T_car_from_cam(n, angle, elev, 1500.0, look)
    z = T[:, :3, 2]
    for k in range(n - 1):
        assert math.degrees(math.acos(np.clip(z[k] @ z[k + 1], -1, 1))) == pytest.approx(angle, abs=1e-9)
    np.testing.assert_allclose(np.linalg.norm(look - T[:, :3, 3], axis=1), 1500.0, atol=1e-9)
    np.testing.assert_allclose(np.degrees(np.arcsin(z[:, 2])), elev, atol=1e-9)   # looking down (+z)
    assert np.all(z[:, 1] > 0)                                                     # from the driver side
    # image "down" (y) is the projection of car +z: in the plane of the optical axis and car z
    np.testing.assert_allclose(np.einsum("ni,ni->n", T[:, :3, 1], np.cross(z, [0.0, 0.0, 1.0])), 0.0, atol=1e-12)
    assert np.all(T[:, 2, 1] > 0)
    for R in T[:, :3, :3]:
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)


def test_camera_motion_shift_and_vibration_amplitude():
    T0 = np.eye(4)
    T0[:3, 3] = [1.0, -1500.0, -700.0]
    t = np.array([0.0, 0.25])                        # hz = 1: sin(2 pi t + 0) = 0, then 1
    T = world.camera_motion(T0, t, np.zeros(6), 0.5, 0.3, 1.0, np.array([0.0, 7.0]))
    np.testing.assert_allclose(T[0], T0, atol=1e-12)
    # frame 1: rotation vector (a, a, a), a = 0.5 deg -> angle sqrt(3) a; translation 0.3 per axis
    ang = math.degrees(math.acos((np.trace(T[1, :3, :3]) - 1.0) / 2.0))
    assert ang == pytest.approx(math.sqrt(3.0) * 0.5, rel=1e-9)
    # Shift @ T0 @ V with T0's rotation = I: V's translation, T0's, the shift
    np.testing.assert_allclose(T[1, :3, 3], [0.3, 0.3, 0.3] + T0[:3, 3] + [7.0, 0.0, 0.0], atol=1e-12)


def test_vibration_phases_are_per_camera_and_seeded():
    a, b = world.vibration_phases(3, 2), world.vibration_phases(3, 2)
    assert len(a) == 2 and all(p.shape == (6,) for p in a)
    np.testing.assert_array_equal(a[1], b[1])
    assert not np.array_equal(a[0], a[1])
    assert all(np.all((p >= 0) & (p < 2 * np.pi)) for p in a)


def test_pick_spread_targets_by_hand():
    cand = np.array([[0.0, 0, 0], [1, 0, 0], [10, 0, 0], [5, 0, 0], [9, 0, 0]])
    score = np.array([0.9, 0.5, 0.5, 0.5, 0.2])
    # 0 is sure; among the tied 1, 2, 3 the farthest from 0 is 2, then the farthest from {0, 2} is 3
    np.testing.assert_array_equal(world.pick_spread_targets(cand, score, 3), [0, 2, 3])
    np.testing.assert_array_equal(world.pick_spread_targets(cand, score, 1), [0])
    np.testing.assert_array_equal(world.pick_spread_targets(cand, score, 5), [0, 1, 2, 3, 4])


def test_head_radius_is_the_ellipsoid_away_from_the_bumps_and_bumps_have_compact_support():
    d = world.unit(np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [-0.3, -0.8, -0.5]]))
    r = world.head_radius_mm(d)
    p = d * r[:, None]
    np.testing.assert_allclose(np.sum((p / np.asarray(world.HEAD_SEMI_AXES_MM)) ** 2, axis=1), 1.0, atol=1e-12)
    np.testing.assert_array_equal(world.bump_factor(d, world.HEAD_BUMPS), 1.0)
    nose = world.unit(np.array([world.HEAD_BUMPS[0][0]]))
    assert world.bump_factor(nose, world.HEAD_BUMPS[:1])[0] == pytest.approx(1.0 + world.HEAD_BUMPS[0][2])
    ear = world.unit(np.array([world.EAR_BUMPS[0][0]]))
    assert world.head_radius_mm(ear, ears=True)[0] == pytest.approx(
        world.head_radius_mm(ear)[0] * (1.0 + world.EAR_BUMPS[0][2]))


def test_within_ideal_extent():
    cam = Camera("c", (200, 100), np.array([[100.0, 0, 99.5], [0, 100.0, 49.5], [0, 0, 1]]), np.zeros(5))
    # half extents 1.0 and 0.5 -> limits 1.5 * 2 = 3.0 and 1.5 * 1.5 = 2.25
    xy = np.array([[2.99, 0.0], [3.01, 0.0], [0.0, 2.24], [0.0, -2.26]])
    np.testing.assert_array_equal(world.within_ideal_extent(xy, cam), [True, False, True, False])


def test_seeds_from_truth_first_rows_within_the_offset():
    n = 4000
    frame = np.repeat(np.arange(2), n)
    target = np.tile([f"T{i}" for i in range(n)], 2).astype(object)
    truth = Tracks(frame, np.full(2 * n, "cam_0", object), target, np.zeros((2 * n, 2)), np.ones(2 * n))
    s = world.seeds_from_truth(truth, 1.5, 7)
    assert len(s) == n and np.all(s.frame == 0)
    r = np.linalg.norm(s.uv_px, axis=1)
    assert r.max() <= 1.5
    # uniform over the disc: E[r^2] = R^2 / 2 (std of the mean ~ 0.009 here)
    assert np.mean(r ** 2) == pytest.approx(1.5 ** 2 / 2, abs=0.04)
    np.testing.assert_array_equal(world.seeds_from_truth(truth, 1.5, 7).uv_px, s.uv_px)


def test_case_toml_reads_back():
    text = casefile.case_toml(["# hello"], 1000, ["cam_0", "cam_1"], True, ["head"], ["wheel"],
                              {"target_kind": "dot", "target_radius_px": 5.25}, {"C01": {"target_radius_px": 4.5}},
                              "# facts", {"synth": {"seed": 3, "dist": (0.1, -0.2), "name": 'a "b"'},
                                          "synth.truth": {}})
    assert text.endswith("\n") and "[synth.truth]" not in text
    d = tomllib.loads(text)
    assert d["fps"] == 1000.0 and d["cameras"]["cam_1"] == {
        "calibration": "calib/cam_1.json", "video": "video/cam_1", "orientation": "dynamic"}
    assert d["bodies"]["head"]["mesh"] == "meshes/head.ply" and d["objects"]["wheel"]["mesh"] == "meshes/wheel.stl"
    assert d["tracking"]["target_kind"] == "dot" and d["tracking"]["targets"]["C01"]["target_radius_px"] == 4.5
    assert d["synth"] == {"seed": 3, "dist": [0.1, -0.2], "name": 'a "b"'}
