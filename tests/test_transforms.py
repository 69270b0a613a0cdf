"""Transforms, quaternions and the rigid fit against independent references."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mdh_core.errors import MdhGeometryError, MdhInputError
from mdh_core.geometry.frames import T_CVCAM_FROM_BLCAM, blender_matrix_world_from_T_world_from_cvcam
from mdh_core.geometry import transforms as tf

TOL = 1e-12  # dimensionless / mm on unit-scale data


def random_T(rng, n=None):
    shape = () if n is None else (n,)
    R = Rotation.random(n, random_state=rng.integers(1 << 30)).as_matrix()
    return tf.transform_from(R, rng.normal(0, 500, shape + (3,)))


def test_invert_and_apply_roundtrip():
    rng = np.random.default_rng(1)
    T = random_T(rng, 5)
    pts = rng.normal(0, 100, (7, 3))
    back = tf.apply_transform(tf.invert_transform(T), tf.apply_transform(T, pts))
    np.testing.assert_allclose(back, np.broadcast_to(pts, back.shape), atol=1e-9)
    np.testing.assert_allclose(tf.invert_transform(T) @ T, np.broadcast_to(np.eye(4), T.shape), atol=1e-12)
    np.testing.assert_allclose(tf.invert_transform(T[0]), np.linalg.inv(T[0]), atol=1e-12)


def test_quaternion_convention_scalar_first_positive():
    rng = np.random.default_rng(2)
    T = random_T(rng, 50)
    q, xyz = tf.quat_xyz_from_transform(T)
    assert np.all(q[:, 0] >= 0)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(tf.transform_from_quat_xyz(q, xyz), T, atol=1e-12)
    # 90 degrees about z: (cos 45, 0, 0, sin 45)
    Rz = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    np.testing.assert_allclose(tf.quat_from_matrix(Rz), [np.sqrt(0.5), 0, 0, np.sqrt(0.5)], atol=1e-12)


def test_rotation_angle():
    R = Rotation.from_rotvec([0, 0.3, 0]).as_matrix()
    assert tf.rotation_angle_deg(np.eye(4), tf.transform_from(R, [0, 0, 0])) == pytest.approx(np.degrees(0.3), abs=1e-9)


@pytest.mark.parametrize("bad,msg", [
    (np.eye(3), "4x4"),
    (np.diag([1, 1, 2, 1.0]), "rotation"),
    (np.diag([1, 1, -1, 1.0]), "rotation"),
    (np.full((4, 4), np.nan), "NaN"),
])
def test_check_transform_rejects(bad, msg):
    with pytest.raises(MdhInputError, match=msg):
        tf.check_transform(bad, "x.json: T")


def test_rigid_fit_exact_and_noisy_against_svd_free_reference():
    rng = np.random.default_rng(3)
    T = random_T(rng)
    b = rng.normal(0, 100, (10, 3))
    a = tf.apply_transform(T, b)
    T_fit, res, s = tf.rigid_fit(a, b)
    np.testing.assert_allclose(T_fit, T, atol=1e-9)
    assert res.max() < 1e-9 and s == 1.0
    # reference: scipy's align_vectors on the centred sets (independent implementation)
    noisy = a + rng.normal(0, 0.1, a.shape)
    T_fit, _, _ = tf.rigid_fit(noisy, b)
    R_ref, _ = Rotation.align_vectors(noisy - noisy.mean(0), b - b.mean(0))
    np.testing.assert_allclose(T_fit[:3, :3], R_ref.as_matrix(), atol=1e-9)


def test_umeyama_scale():
    rng = np.random.default_rng(4)
    T = random_T(rng)
    b = rng.normal(0, 100, (10, 3))
    a = 2.5 * b @ T[:3, :3].T + T[:3, 3]
    T_fit, res, s = tf.rigid_fit(a, b, with_scale=True)
    assert s == pytest.approx(2.5, rel=1e-12)
    np.testing.assert_allclose(T_fit[:3, :3], T[:3, :3], atol=1e-9)


def test_rigid_fit_collinear_is_an_error():
    b = np.c_[np.arange(5.0), np.zeros(5), np.zeros(5)]
    with pytest.raises(MdhGeometryError, match="collinear"):
        tf.rigid_fit(b, b)


def test_blender_flip_defined_once_and_involutive():
    np.testing.assert_array_equal(T_CVCAM_FROM_BLCAM @ T_CVCAM_FROM_BLCAM, np.eye(4))
    T = random_T(np.random.default_rng(5))
    M = blender_matrix_world_from_T_world_from_cvcam(T)
    # Blender's camera looks down its -z: that is the OpenCV camera's +z
    np.testing.assert_allclose(-M[:3, 2], T[:3, 2], atol=1e-12)
    np.testing.assert_allclose(M[:3, 1], -T[:3, 1], atol=1e-12)
