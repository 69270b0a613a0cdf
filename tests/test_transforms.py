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


def _scipy_quat_wxyz(R):
    q = Rotation.from_matrix(R).as_quat()
    q = np.concatenate([q[:, 3:], q[:, :3]], axis=1)
    q[q[:, 0] < 0] *= -1.0
    return q


def _hard_rotations():
    """Random rotations plus the branch edges: near identity, half turns about each axis (and
    near them), near-orthonormal matrices (re-orthonormalised) and a batch of shape (2, 3)."""
    rng = np.random.default_rng(11)
    R = Rotation.random(2000, random_state=12).as_matrix()
    half = [Rotation.from_rotvec(np.pi * np.eye(3)[i] + eps * rng.normal(size=3)).as_matrix()
            for i in range(3) for eps in (0.0, 1e-9, 1e-6)]
    tiny = Rotation.from_rotvec(rng.normal(size=(50, 3)) * 10.0 ** rng.uniform(-12, -2, (50, 1))).as_matrix()
    noisy = R[:50] + rng.normal(size=(50, 3, 3)) * 1e-9
    return np.concatenate([R, np.stack(half), tiny, noisy, np.eye(3)[None]])


def test_quaternions_equal_scipy_including_edges_and_batches():
    R = _hard_rotations()
    q = tf.quat_from_matrix(R)
    np.testing.assert_allclose(q, _scipy_quat_wxyz(R), rtol=0, atol=1e-12)
    assert np.all(q[:, 0] >= 0)
    np.testing.assert_allclose(tf.quat_from_matrix(R[:6].reshape(2, 3, 3, 3)), q[:6].reshape(2, 3, 4), rtol=0, atol=0)
    q_any = np.random.default_rng(13).normal(size=(500, 4))  # not normalised, any sign
    ref = Rotation.from_quat(q_any[:, [1, 2, 3, 0]]).as_matrix()
    np.testing.assert_allclose(tf.matrix_from_quat(q_any), ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(tf.matrix_from_quat(q_any[:6].reshape(3, 2, 4)), ref[:6].reshape(3, 2, 3, 3), rtol=0, atol=1e-12)
    with pytest.raises(MdhInputError, match="not a rotation"):
        tf.matrix_from_quat([0.0, 0.0, 0.0, 0.0])
    with pytest.raises(MdhInputError, match="determinant"):
        tf.quat_from_matrix(np.diag([1.0, 1.0, -1.0]))


def test_rotvec_and_angle_equal_scipy_including_edges():
    rng = np.random.default_rng(14)
    rv = np.concatenate([rng.normal(size=(1000, 3)),
                         rng.normal(size=(50, 3)) * 10.0 ** rng.uniform(-12, -3.5, (50, 1)),  # Taylor branch
                         np.pi * np.eye(3) * (1 - 1e-9), np.zeros((1, 3))])
    T = tf.transform_from_rotvec_xyz(rv, np.zeros(3))
    np.testing.assert_allclose(T[:, :3, :3], Rotation.from_rotvec(rv).as_matrix(), rtol=0, atol=1e-12)
    np.testing.assert_allclose(tf.transform_from_rotvec_xyz(rv[:6].reshape(2, 3, 3), np.zeros(3))[..., :3, :3],
                               T[:6, :3, :3].reshape(2, 3, 3, 3), rtol=0, atol=0)
    R = _hard_rotations()
    rv_back, _ = tf.rotvec_xyz_from_transform(tf.transform_from(R, np.zeros(3)))
    np.testing.assert_allclose(rv_back, Rotation.from_matrix(R).as_rotvec(), rtol=0, atol=1e-12)
    Ta, Tb = tf.transform_from(R[:-1], np.zeros(3)), tf.transform_from(R[1:], np.zeros(3))
    ref_deg = np.degrees(Rotation.from_matrix(np.swapaxes(R[:-1], -1, -2) @ R[1:]).magnitude())
    np.testing.assert_allclose(tf.rotation_angle_deg(Ta, Tb), ref_deg, rtol=0, atol=1e-10)
    assert tf.rotation_angle_deg(Ta[:6].reshape(2, 3, 4, 4), Tb[:6].reshape(2, 3, 4, 4)).shape == (2, 3)


def test_transforms_module_imports_neither_scipy_nor_cv2():
    import subprocess
    import sys

    code = ("import sys; import mdh_core.geometry.transforms, mdh_core.geometry.camera, mdh_core.io.case; "
            "print(sorted({m.split('.')[0] for m in sys.modules} & {'scipy', 'cv2', 'trimesh'}))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"
