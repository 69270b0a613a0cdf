"""Targets facing away from a camera, by the body's mesh (mdh_core.track.facing), against the
analytic answer on a sphere, and in ``mdh seed``'s outputs."""

import numpy as np
import trimesh

from mdh_core.track.facing import (
    TARGET_ON_MESH_MAX_MM,
    faces_away,
    nearest_faces,
    target_normals,
)


def _sphere_targets(radius_mm, n=40, seed=0):
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True) * radius_mm


def test_nearest_faces_equal_trimesh_closest_point():
    """The k-d tree search finds the faces (and distances) trimesh's R-tree query finds, on an
    irregular mesh (a bumpy sphere of uneven triangles) and points from on it to far off it."""
    rng = np.random.default_rng(4)
    mesh = trimesh.creation.icosphere(subdivisions=3, radius=100.0)
    mesh.vertices *= 1.0 + 0.15 * rng.random((len(mesh.vertices), 1))
    d = rng.normal(size=(60, 3))
    pts = d / np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(60.0, 200.0, (60, 1))
    dist_mm, face = nearest_faces(mesh, pts)
    _, ref_mm, ref_face = trimesh.proximity.closest_point(mesh, pts)
    np.testing.assert_allclose(dist_mm, ref_mm, atol=1e-9)
    same = face == ref_face      # a tie (the point nearest an edge or corner) may name the other face
    tri = mesh.triangles[face[~same]]
    got = trimesh.triangles.closest_point(tri, pts[~same])
    np.testing.assert_allclose(np.linalg.norm(got - pts[~same], axis=1), ref_mm[~same], atol=1e-9)


def test_normals_on_a_sphere_are_radial_and_outward():
    mesh = trimesh.creation.icosphere(subdivisions=4, radius=100.0)
    pts = _sphere_targets(102.0)                   # cards 2 mm off the surface
    n = target_normals(mesh, pts)
    radial = pts / np.linalg.norm(pts, axis=1, keepdims=True)
    # icosphere(4) faces span ~4.5 deg: each face normal is within that of the radial direction
    assert np.all(np.einsum("ij,ij->i", n, radial) > np.cos(np.radians(4.5)))


def test_inside_out_and_off_mesh_targets():
    mesh = trimesh.creation.icosphere(subdivisions=3, radius=100.0)
    flipped = mesh.copy()
    flipped.invert()                               # wound inside out, still watertight
    pts = _sphere_targets(101.0, n=10)
    radial = pts / np.linalg.norm(pts, axis=1, keepdims=True)
    assert np.all(np.einsum("ij,ij->i", target_normals(flipped, pts), radial) > 0.99)
    far = np.array([[0.0, 0.0, 100.0 + TARGET_ON_MESH_MAX_MM + 5.0]])
    assert np.isnan(target_normals(mesh, far)).all()


def test_faces_away_matches_the_analytic_horizon():
    # sphere of radius 100 mm centred 1000 mm in front of the camera (OpenCV: +z forward): a surface
    # point p faces the camera centre c exactly when (c - p) . p_hat > 0, i.e. -(p + centre) . p_hat > 0
    mesh = trimesh.creation.icosphere(subdivisions=5, radius=100.0)
    pts = _sphere_targets(100.0, n=400, seed=3)
    centre_cam = np.array([30.0, -20.0, 1000.0])
    T_cam_from_body = np.eye(4)
    T_cam_from_body[:3, 3] = centre_cam
    away = faces_away(pts, target_normals(mesh, pts), T_cam_from_body)
    radial = pts / 100.0
    cos_true = np.einsum("ij,ij->i", radial, -(pts + centre_cam)) / np.linalg.norm(pts + centre_cam, axis=1)
    clear = np.abs(cos_true) > 0.05              # leave out the horizon, where the faceting decides
    assert clear.sum() > 300
    np.testing.assert_array_equal(away[clear], cos_true[clear] < 0)
    # a rotated body: the same answer with the points and the pose turned together
    R = trimesh.transformations.rotation_matrix(0.7, [1, 2, 3])[:3, :3]
    T2 = np.eye(4)
    T2[:3, :3] = R.T
    T2[:3, 3] = centre_cam
    mesh_r = mesh.copy()
    mesh_r.vertices = mesh.vertices @ R.T
    pts_r = pts @ R.T
    np.testing.assert_array_equal(faces_away(pts_r, target_normals(mesh_r, pts_r), T2)[clear], away[clear])


def test_unknown_normals_never_face_away():
    pts = np.array([[0.0, 0.0, 100.0]])
    T = np.eye(4)
    T[2, 3] = 1000.0
    assert not faces_away(pts, np.full((1, 3), np.nan), T).any()


def test_seed_moves_back_facing_head_targets(tmp_path):
    """``split_facing_away`` on the synthetic case's head: every target it calls back-facing is hidden
    by the head mesh itself (a ray from the camera centre meets the mesh before the target: trimesh's
    ray casting, an independent test), and every target it keeps is not hidden."""
    from mdh_core.io.case import load_case
    from mdh_core.io.mesh import load_mesh_mm
    from mdh_core.track.identify import CameraSeeding
    from mdh_core.track.seed_outputs import seeding_report, split_facing_away
    from synthetic.fastcase import SynthSpec, make_case

    make_case(SynthSpec(video=False, n_frames=2), tmp_path)
    case = load_case(tmp_path / "case.toml")
    head = case.bodies["head"]
    mesh = load_mesh_mm(head.mesh)
    pts_head_mm = np.asarray(head.targets.xyz_mm, dtype=float)
    centre = mesh.bounds.mean(axis=0)
    n_away = []
    for turn_deg in (0.0, 90.0, 180.0):
        T = np.eye(4)
        T[:3, :3] = trimesh.transformations.rotation_matrix(np.radians(turn_deg), [0, 1, 0])[:3, :3]
        T[:3, 3] = -T[:3, :3] @ centre + [0.0, 0.0, 1500.0]
        s = CameraSeeding("cam_x", 0, np.zeros((4, 4)))
        s.T_cam_from_owner["head"] = T
        s.not_found = {t: (1.0, 2.0) for t in head.targets.ids}
        split_facing_away(case, [s])
        assert set(s.faces_away) | set(s.not_found) == set(head.targets.ids)
        # ray casting in the head frame from the camera centre to each target (0.5 mm short of it)
        cam_head = np.linalg.inv(T)[:3, 3]
        d = pts_head_mm - cam_head
        length = np.linalg.norm(d, axis=1)
        hits = trimesh.ray.ray_triangle.RayMeshIntersector(mesh).intersects_location(
            np.repeat(cam_head[None], len(d), axis=0), d / length[:, None])
        first = np.full(len(d), np.inf)
        for loc, i in zip(hits[0], hits[1]):
            first[i] = min(first[i], np.linalg.norm(loc - cam_head))
        hidden = first < length - 0.5
        for j, t in enumerate(head.targets.ids):
            assert hidden[j] == (t in s.faces_away), f"{turn_deg} deg: {t} hidden {hidden[j]}"
        n_away.append(len(s.faces_away))
        assert seeding_report(s)["faces_away"].keys() == s.faces_away.keys()
    assert all(0 < n < len(head.targets.ids) for n in n_away), n_away   # some each way, every turn
