"""The crash-test world of synthetic/ (issue 20): dummy head, car interior, airbag, new scenario keys.

Fast checks against independent facts: vertex counts and watertightness (trimesh), every vertex on
the analytic surface, the flat skull cap's height, parts disjoint from each other and from the
head at rest (python-fcl), the airbag's extent against its stated size and its dent against the
head's surface, the deforming occluder against a hand-placed segment, the shipped TOMLs.
"""

import math

import numpy as np
import pytest
import trimesh

from mdh_core.errors import MdhInputError
from synthetic.airbag import AirbagGeometry, airbag_template, airbag_vertices, deployment
from synthetic.dummy import (DUMMY_CAP_MM, DUMMY_CAP_BLEND_MM, DUMMY_FACE_MM, NECK_BASE_HEAD_MM, TORSO_SOCKET_MM,
                             HIP_CAR_MM, dummy_head_mesh, dummy_head_radius_mm, torso_mesh, torso_trajectory)
from synthetic.interior import INTERIOR_PARTS, interior_part_mesh
from synthetic.meshes import steering_wheel_mesh
from synthetic.scenario import load_scenario, parse_scenario
from synthetic.world import head_pose_truth, unit, wheel_axis_car


@pytest.fixture(scope="module")
def head():
    return dummy_head_mesh()


def test_dummy_head_has_200k_vertices_watertight_on_its_surface(head):
    assert len(head.vertices) >= 200_000
    assert head.is_watertight and head.volume > 0
    v = np.asarray(head.vertices)
    r = np.linalg.norm(v, axis=1)
    assert np.max(np.abs(r - dummy_head_radius_mm(v))) < 1e-9


def test_dummy_head_has_a_flat_cap_a_face_and_a_nose(head):
    v = np.asarray(head.vertices)
    # the top (z down) is the cap plane, lowered at most by the smooth minimum's k log 2
    assert -DUMMY_CAP_MM <= v[:, 2].min() <= -DUMMY_CAP_MM + DUMMY_CAP_BLEND_MM * math.log(2) + 1e-6
    top = v[v[:, 2] < -DUMMY_CAP_MM + 3.0]
    assert np.ptp(top[:, 0]) > 60.0          # flat over more than 6 cm, not a dome's point
    # the nose stands out of the face plane; the cheeks beside it do not
    assert v[:, 0].max() > DUMMY_FACE_MM + 12.0
    beside = v[(np.abs(v[:, 1]) > 45.0) & (np.abs(v[:, 2]) < 10.0)]
    assert beside[:, 0].max() < DUMMY_FACE_MM


def _fcl(mesh):
    import fcl

    bvh = fcl.BVHModel()
    bvh.beginModel(len(mesh.vertices), len(mesh.faces))
    bvh.addSubModel(np.asarray(mesh.vertices, float), np.asarray(mesh.faces, np.int32))
    bvh.endModel()
    return fcl.CollisionObject(bvh, fcl.Transform())


def test_interior_parts_are_watertight_separate_and_clear_of_the_head():
    import fcl

    parts = {n: interior_part_mesh(n) for n in INTERIOR_PARTS}
    for n, m in parts.items():
        assert m.is_watertight, n
    T0 = head_pose_truth([0], 48)[0]
    h = dummy_head_mesh(65)
    h.apply_transform(T0)
    objs = {n: _fcl(m) for n, m in parts.items()}
    objs["steering_wheel"] = _fcl(steering_wheel_mesh())
    objs["head"] = _fcl(h)
    names = sorted(objs)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            hit = fcl.collide(objs[a], objs[b], fcl.CollisionRequest(), fcl.CollisionResult())
            # the steering column enters the dashboard, as in a car
            assert hit == int({a, b} == {"dash_panel", "steering_wheel"}), (a, b)
    with pytest.raises(MdhInputError):
        interior_part_mesh("sun_roof")


def test_torso_follows_the_neck_base_and_is_closed():
    assert torso_mesh().is_watertight
    T_head = head_pose_truth(np.arange(48), 48)
    T = torso_trajectory(T_head)
    socket = np.einsum("fij,j->fi", T[:, :3, :3], TORSO_SOCKET_MM) + T[:, :3, 3]
    base = np.einsum("fij,j->fi", T_head[:, :3, :3], NECK_BASE_HEAD_MM) + T_head[:, :3, 3]
    # the socket lies on the line from the hip through the neck base, every frame
    d1, d2 = unit(socket - HIP_CAR_MM), unit(base - HIP_CAR_MM)
    assert np.max(np.linalg.norm(np.cross(d1, d2), axis=1)) < 1e-9 and np.all(np.sum(d1 * d2, axis=1) > 0)
    # no twist: the rotation is the smallest one, its angle that between the rest socket and the line
    ang_R = np.arccos(np.clip((np.trace(T[:, :3, :3], axis1=1, axis2=2) - 1) / 2, -1, 1))
    ang = np.arccos(np.clip(d2 @ unit(np.asarray(TORSO_SOCKET_MM, float)), -1, 1))
    assert np.max(np.abs(ang_R - ang)) < 1e-7


def test_airbag_deploys_to_its_size_and_wraps_the_head():
    g = AirbagGeometry(start_ms=5.0, inflate_ms=20.0, radius_mm=300.0, depth_mm=250.0, vent=0.0)
    dirs, faces = airbag_template()
    assert trimesh.Trimesh(dirs, faces).is_watertight
    assert deployment([0.0, 5.0, 25.0, 40.0], g).tolist() == [0.0, 0.0, 1.0, 1.0]
    P = airbag_vertices(30.0, g, dirs)
    c, w = np.asarray(g.mount_car_mm), unit(g.axis_car)
    along = (P - c) @ w
    across = np.linalg.norm((P - c) - along[:, None] * w, axis=1)
    # stated size within the fabric's fold amplitude (a few mm)
    assert along.max() == pytest.approx(250.0, abs=6.0)
    assert across.max() == pytest.approx(300.0, abs=6.0)
    packed = airbag_vertices(0.0, g, dirs)
    assert np.linalg.norm(packed - c, axis=1).max() < 60.0          # inside the hub before it fires
    # a head pushed into the bag: no vertex stays inside its surface
    T = np.eye(4)
    T[:3, 3] = c + 260.0 * w
    dented = airbag_vertices(30.0, g, dirs, dent=(T, dummy_head_radius_mm))
    q = dented - T[:3, 3]
    assert np.all(np.linalg.norm(q, axis=1) >= dummy_head_radius_mm(q) + 2.9)
    assert np.any(np.linalg.norm(dented - P, axis=1) > 30.0)        # and it did dent


def test_deforming_occluder_blocks_only_where_the_bag_is():
    from synthetic.scene import _Occluders

    g = AirbagGeometry(start_ms=5.0, inflate_ms=20.0)
    dirs, faces = airbag_template()
    V = np.stack([airbag_vertices(t, g, dirs) for t in (0.0, 30.0)])
    occ = _Occluders([], [(faces, V)])
    c, w = np.asarray(g.mount_car_mm), unit(g.axis_car)
    a = c + 140.0 * w + np.array([0.0, -1500.0, 0.0])     # a sight line across the inflated bag
    b = c + 140.0 * w + np.array([0.0, 1500.0, 0.0])
    hit = occ.blocked(np.array([0, 1]), np.stack([a, a]), np.stack([b, b]))
    assert hit.tolist() == [False, True]


@pytest.mark.parametrize("name", ["crash_hard", "far_side", "onboard_hard"])
def test_shipped_crash_scenarios_load(name):
    sc = load_scenario(name)
    assert sc.dummy is not None and (sc.airbag is not None) == (name != "far_side")
    assert sc.render.exposure_us > 0
    assert sc.render.motion_blur_shutter == pytest.approx(sc.render.exposure_us * 1e-6 * sc.fps)
    assert sc.bodies[0].mesh == "dummy_head"


def _raw(**render):
    return {"cameras": {"c": {}}, "bodies": {"head": {}}, "render": render}


def test_exposure_keys_are_checked():
    sc = parse_scenario(_raw(exposure_us=250.0), "x.toml")
    assert sc.render.motion_blur_shutter == pytest.approx(0.25)
    with pytest.raises(MdhInputError, match="give one of them"):
        parse_scenario(_raw(exposure_us=250.0, motion_blur_shutter=0.25), "x.toml")
    with pytest.raises(MdhInputError, match="longer than the frame"):
        parse_scenario(_raw(exposure_us=1500.0), "x.toml")
    with pytest.raises(MdhInputError, match="black_level_dn"):
        parse_scenario(_raw(black_level_dn=300.0, bit_depth=8), "x.toml")
    with pytest.raises(MdhInputError, match="airbag.body"):
        parse_scenario({**_raw(), "airbag": {"body": "torso"}}, "x.toml")


def test_wheel_axis_is_the_airbag_axis():
    assert np.allclose(AirbagGeometry().axis_car, wheel_axis_car())
