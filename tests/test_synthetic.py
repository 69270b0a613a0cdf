"""synthetic/ without bpy: scenarios, meshes, world, truth, post-processing, case writing.

Independent references: cv2.projectPoints (truth projections), trimesh ray casting (visibility,
instead of the python-fcl segment test used by the code), the plane-distance of the head's
vertices (known gap), cv2.undistortPointsIter (distortion maps), image moments (remap).
"""

import math
import sys
import tomllib
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
import trimesh

# `synthetic` is a top-level package of the repository, not (yet) part of the installed `mdh`
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mdh_core.io.case import load_case  # noqa: E402
from mdh_core.errors import MdhInputError
from mdh_core.io.tables import read_distances, read_poses, read_tracks
from synthetic import SCENARIO_DIR, load_scenario, parse_scenario
from synthetic import meshes as M
from synthetic.postprocess import distortion_maps, pattern_texture, render_camera, sensor_image
from synthetic.scene import build_world, truth_tracks
from synthetic.synth import synth_command
from synthetic import world as W
from synthetic.world import seeds_from_truth

SHIPPED = ("default", "sled_6dof", "onboard", "known_gap", "wand", "panel")


def _tiny_raw(**over):
    raw = {
        "name": "tiny", "seed": 7, "n_frames": 5, "fps": 1000.0,
        "render": {"samples": 4},
        "layout": {"distance_mm": 1500.0},
        "camera_defaults": {"image_size": [160, 120], "focal_px": 220.0, "dist": [-0.1, 0.02, 0.0, 0.0, 0.0]},
        "cameras": {"cam_a": {}, "cam_b": {}},
        "car": {"targets": {"n": 6, "diameter_mm": 40.0}},
        "bodies": {"head": {"trajectory": "lunge", "targets": {"n": 5, "diameter_mm": 25.0}}},
        "objects": {"steering_wheel": {}, "dashboard": {}},
    }
    raw.update(over)
    return raw


@pytest.fixture(scope="module")
def tiny_world():
    return build_world(parse_scenario(_tiny_raw()))


# ----------------------------------------------------------------------------- scenarios
@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_scenarios_parse(name):
    sc = load_scenario(name)
    assert sc.path == (SCENARIO_DIR / f"{name}.toml").resolve()
    assert sc.render.engine == "CYCLES"
    assert len(sc.cameras) >= 1 and len(sc.bodies) >= 1


@pytest.mark.parametrize("patch,match", [
    ({"n_frames": 0}, "n_frames"),
    ({"render": {"engine": "EEVEE"}}, "render.engine"),
    ({"render": {"bit_depth": 10}}, "render.bit_depth"),
    ({"render": {"smaples": 4}}, "unknown key render.smaples"),
    ({"cameras": {}}, "no \\[cameras"),
    ({"cameras": {"c": {"dist": [0.1, 0.2, 0.3]}}}, "dist"),
    ({"car": {"targets": {"n": 3}}}, "at least 4 car targets"),
    ({"bodies": {"head": {"mesh": "nope.stl"}}}, "bodies.head.mesh"),
    ({"bodies": {"head": {"trajectory": "keyframes", "keyframes": [[0, 0, 0, 0, 0, 0, 0]]}}}, "keyframes"),
    ({"bodies": {"head": {"targets": {"kind": "checker"}}}}, "kind"),
    ({"objects": {"sunroof": {}}}, "objects.sunroof.mesh"),
    ({"render": {"format": "cine", "bit_depth": 16}}, "render.format.*bit_depth 8 or 12"),
    ({"render": {"format": "avi"}}, "render.format"),
    ({"fps": 999.5, "render": {"format": "mraw", "bit_depth": 12}}, "whole number"),
    ({"cameras": {"c": {"format": "cine", "image_size": [161, 121]}}, "render": {"bit_depth": 12}},
     "cameras.c.format.*odd number"),
    ({"cameras": {"c": {"video_start_frame": 1}}}, "one camera must start at frame 0"),
    ({"cameras": {"c": {}, "d": {"video_start_frame": 4}}}, "video_start_frame = 4"),
    ({"trigger_frame": 5}, "trigger_frame"),
])
def test_bad_scenarios_one_line(patch, match):
    with pytest.raises(MdhInputError, match=match) as ei:
        parse_scenario(_tiny_raw(**patch), "s.toml")
    assert "\n" not in str(ei.value)


def test_a_variant_states_only_what_differs(tmp_path):
    """``base = "crash_hard"``: crash_hard_raw is crash_hard but for its RAW formats and timing."""
    a, b = load_scenario("crash_hard"), load_scenario("crash_hard_raw")
    assert (b.render.format, b.trigger_frame) == ("cine", 4)
    assert [(c.id, c.format, c.video_start_frame) for c in b.cameras] == [("cam_side", "", 0), ("cam_rear", "mraw", 2)]
    assert b.camera_format("cam_side") == "cine" and b.camera_format("cam_rear") == "mraw"
    for k in a.__dict__:
        if k not in ("name", "description", "path", "trigger_frame", "render", "cameras"):
            assert repr(getattr(a, k)) == repr(getattr(b, k)), k
    assert a.render == replace(b.render, format="png")
    for ca, cb in zip(a.cameras, b.cameras):
        assert repr(replace(cb, format="", video_start_frame=0)) == repr(ca)
    (tmp_path / "x.toml").write_text('base = "y.toml"\n')
    (tmp_path / "y.toml").write_text('base = "x.toml"\n')
    with pytest.raises(MdhInputError, match="loop"):
        load_scenario(tmp_path / "x.toml")
    (tmp_path / "z.toml").write_text('base = "nope"\n')
    with pytest.raises(MdhInputError, match="base = 'nope': scenario file not found"):
        load_scenario(tmp_path / "z.toml")


def test_synth_help_lists_the_shipped_scenarios(capsys):
    from mdh_core.cli import main

    assert main(["synth", "--help"]) == 0       # mdh's main returns the exit code
    text = " ".join(capsys.readouterr().out.split())
    for p in SCENARIO_DIR.glob("*.toml"):
        assert p.stem in text


def test_video_format_override(tmp_path):
    """``mdh synth --format``: every camera in one format, checked like the scenario's own keys."""
    sc = load_scenario("crash_hard_raw", video_format="mraw")
    assert {sc.camera_format(c.id) for c in sc.cameras} == {"mraw"}
    assert sc.trigger_frame == 4 and sc.cameras[1].video_start_frame == 2
    assert {load_scenario("crash_hard_raw", video_format="png").camera_format(c.id) for c in sc.cameras} == {"png"}
    (tmp_path / "s16.toml").write_text('base = "default"\n[render]\nbit_depth = 16\n')
    with pytest.raises(MdhInputError, match="render.format = 'cine': needs render.bit_depth 8 or 12"):
        load_scenario(tmp_path / "s16.toml", video_format="cine")
    with pytest.raises(MdhInputError, match="use one of"):
        load_scenario("default", video_format="avi")


def test_onboard_with_sled_motion_rejected():
    raw = _tiny_raw(cameras={"c": {"mount": "onboard"}}, car={"motion_mm": 100.0})
    with pytest.raises(MdhInputError, match="on-board"):
        parse_scenario(raw)


# ----------------------------------------------------------------------------- meshes
def test_head_mesh():
    m = M.head_mesh()
    assert 95_000 <= len(m.vertices) <= 105_000
    assert m.is_watertight and m.is_winding_consistent and m.volume > 0
    d = m.vertices / np.linalg.norm(m.vertices, axis=1, keepdims=True)
    assert np.allclose(np.linalg.norm(m.vertices, axis=1), M.blender_head_radius_mm(d), atol=1e-9)
    # Hybrid-III-like extent: ~200 mm long (plus nose), 155 broad (plus ears), 230 high
    ext = m.bounds[1] - m.bounds[0]
    assert 200 < ext[0] < 225 and 155 < ext[1] < 175 and abs(ext[2] - 230) < 1e-6
    # the ears stick out of the ellipsoid
    assert M.blender_head_radius_mm(np.array([[-0.18, -1.0, 0.30]]))[0] > 1.09 * W.head_radius_mm(
        np.array([[-0.18, -1.0, 0.30]]) / np.linalg.norm([-0.18, -1.0, 0.30]))[0]


def test_head_surface_normal_is_gradient():
    """On the pure ellipsoid part the normal is the ellipsoid gradient (independent formula)."""
    d = np.array([[0.1, -1.0, -0.6], [0.0, -1.0, -0.2]])
    pts, n = M.head_surface(d)
    a = np.asarray(W.HEAD_SEMI_AXES_MM)
    ref = pts / a**2
    ref /= np.linalg.norm(ref, axis=1, keepdims=True)
    assert np.degrees(np.arccos(np.clip(np.sum(n * ref, axis=1), -1, 1))).max() < 1e-4


def test_car_part_meshes():
    for fn in (M.steering_wheel_mesh, M.dashboard_mesh, M.b_pillar_mesh):
        m = fn()
        assert len(m.faces) > 0 and np.all(np.isfinite(m.vertices))
    w = M.steering_wheel_mesh()
    c = np.asarray(W.WHEEL_CENTRE_CAR_MM)
    axis = W.wheel_axis_car()
    rel = w.vertices - c
    along = rel @ axis
    radial = np.linalg.norm(rel - along[:, None] * axis, axis=1)
    r = radial[np.abs(along) <= W.WHEEL_MINOR_RADIUS_MM + 1e-9]   # the rim's slab (not the column)
    assert r.max() == pytest.approx(W.WHEEL_MAJOR_RADIUS_MM + W.WHEEL_MINOR_RADIUS_MM, abs=1.0)


# ----------------------------------------------------------------------------- world and truth
def test_world_deterministic(tiny_world):
    w2 = build_world(parse_scenario(_tiny_raw()))
    for o in tiny_world.targets:
        assert np.array_equal(tiny_world.targets[o].centres_mm, w2.targets[o].centres_mm)
    for c in tiny_world.T_car_from_cam:
        assert np.array_equal(tiny_world.T_car_from_cam[c], w2.T_car_from_cam[c])


def test_head_targets_on_flat_cards_tangent_to_surface(tiny_world):
    ts = tiny_world.targets["head"]
    d = ts.centres_mm / np.linalg.norm(ts.centres_mm, axis=1, keepdims=True)
    pts, n = M.head_surface(d)
    # centre = surface point + standoff along the normal, up to the direction change
    dist = np.einsum("ij,ij->i", ts.centres_mm - pts, n)
    assert np.allclose(dist, 0.3, atol=2e-3)
    assert np.allclose(np.einsum("ij,ij->i", ts.ex, ts.normals), 0.0, atol=1e-12)
    sep = np.linalg.norm(ts.centres_mm[:, None] - ts.centres_mm[None], axis=-1) + np.eye(len(d)) * 1e9
    assert sep.min() > 2 * ts.card_factor * ts.radius_mm


def test_truth_projections_match_opencv(tiny_world):
    truth, radius_px, _ = truth_tracks(tiny_world)
    assert len(truth) > 20
    for i in range(0, len(truth), 7):
        f, cid, tid = truth.frame[i], truth.camera[i], truth.target[i]
        owner = "car" if tid.startswith("C") else "head"
        ts = tiny_world.targets[owner]
        p = ts.centres_mm[ts.ids.index(tid)]
        if owner == "head":
            T = tiny_world.T_car_from_body["head"][f]
            p = T[:3, :3] @ p + T[:3, 3]
        Tc = np.linalg.inv(tiny_world.T_car_from_cam[cid][f])
        cam = tiny_world.cameras[cid]
        uv, _ = cv2.projectPoints(p[None], cv2.Rodrigues(Tc[:3, :3])[0], Tc[:3, 3], cam.K, cam.dist)
        assert np.max(np.abs(uv[0, 0] - truth.uv_px[i])) < 1e-6


def test_visibility_against_trimesh_rays(tiny_world):
    """Every truth row: no mesh crosses the segment camera -> target centre (trimesh rays);
    rows that are missing although in the image and facing must be blocked by something."""
    truth, _, _ = truth_tracks(tiny_world)
    meshes = dict(tiny_world.object_meshes)
    f = 2
    head = tiny_world.body_meshes["head"].copy()
    head.apply_transform(tiny_world.T_car_from_body["head"][f])
    meshes["head"] = head
    scene = trimesh.util.concatenate(list(meshes.values()))
    inter = trimesh.ray.ray_triangle.RayMeshIntersector(scene)
    pts_head = tiny_world.target_points_car("head")[0][f]
    all_ids = tiny_world.targets["car"].ids + tiny_world.targets["head"].ids
    all_pts = np.vstack([tiny_world.targets["car"].centres_mm, pts_head])
    for cid in tiny_world.cameras:
        o = tiny_world.T_car_from_cam[cid][f][:3, 3]
        seen = set(truth.target[(truth.frame == f) & (truth.camera == cid)])
        d = all_pts - o
        L = np.linalg.norm(d, axis=1)
        locs, ray, _ = inter.intersects_location(np.tile(o, (len(d), 1)), d / L[:, None])
        t = np.linalg.norm(locs - o, axis=1)
        blocked = {all_ids[r] for r, tt in zip(ray, t) if tt < L[r] - 0.05}
        assert not (seen & blocked), f"{cid}: rows for blocked targets {seen & blocked}"


def test_seeds_within_offset(tiny_world):
    truth, _, _ = truth_tracks(tiny_world)
    seeds = seeds_from_truth(truth, 1.5, 0)
    assert len(seeds) == len(set(zip(truth.camera, truth.target)))
    offs = []
    for i in range(len(seeds)):
        m = (truth.camera == seeds.camera[i]) & (truth.target == seeds.target[i]) & (truth.frame == seeds.frame[i])
        offs.append(np.linalg.norm(truth.uv_px[m][0] - seeds.uv_px[i]))
    assert max(offs) <= 1.5 + 1e-12
    assert max(offs) > 0.5          # offsets are real (uniform over the disc: most exceed 0.5 px)


def test_occluder_hides_head_targets():
    raw = _tiny_raw(n_frames=9, occluder={"centre_car_mm": [120.0, -300.0, -700.0], "semi_axes_mm": [200.0, 30.0, 200.0],
                                          "deploy_from": 0.3, "deploy_full": 0.6})
    w = build_world(parse_scenario(raw))
    truth, _, _ = truth_tracks(w)
    head = np.char.startswith(truth.target.astype(str), "H")
    early = np.sum(head & (truth.frame == 0))
    late = np.sum(head & (truth.frame == 8))
    assert early > 0 and late == 0


# ----------------------------------------------------------------------------- post-processing
def test_distortion_maps_against_opencv():
    from mdh_core.geometry.camera import Camera
    cam = Camera("c", (200, 150), np.array([[260.0, 0, 103.0], [0, 255.0, 71.0], [0, 0, 1]]),
                 np.array([-0.2, 0.08, 0.001, -0.0005, 0.0]))
    for s in (1, 2):
        K_r, size_r, _ = render_camera(cam, margin_px=3, supersample=s)
        mu, mv = distortion_maps(cam, K_r, s)
        assert mu.shape == (150 * s, 200 * s)
        # every map entry lies inside the render, with the margin
        assert mu.min() > 3 * s - 1 and mu.max() < size_r[0] - 3 * s and mv.min() > 3 * s - 1 and mv.max() < size_r[1] - 3 * s
        # reference: OpenCV's iterative undistortion of the supersampled output pixel centres
        j = np.array([[0, 0], [37, 91], [150 * s - 1, 200 * s - 1]])
        uv = (j[:, ::-1] + 0.5) / s - 0.5
        xy = cv2.undistortPointsIter(uv[:, None].astype(np.float64), cam.K, cam.dist, None, None,
                                     (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12))[:, 0]
        ref_u = K_r[0, 0] * xy[:, 0] + K_r[0, 2]
        assert np.max(np.abs(mu[j[:, 0], j[:, 1]] - ref_u)) < 2e-3


def test_sensor_image_moves_a_blob_to_its_distorted_position():
    """A Gaussian blob rendered at the ideal (render) projection of a point ends up, after remap
    and 2x2 averaging, with its intensity centroid at cv2.projectPoints of that point."""
    from mdh_core.geometry.camera import Camera
    cam = Camera("c", (120, 100), np.array([[150.0, 0, 61.0], [0, 150.0, 48.0], [0, 0, 1]]),
                 np.array([-0.25, 0.05, 0.0, 0.0, 0.0]))
    s = 2
    K_r, (wr, hr), _ = render_camera(cam, 4, s)
    p = np.array([[-80.0, 40.0, 300.0]])
    u_r, v_r = (K_r @ (p[0] / p[0, 2]))[:2]
    X, Y = np.meshgrid(np.arange(wr), np.arange(hr))
    sig = 3.0 * s
    render = np.exp(-((X - u_r) ** 2 + (Y - v_r) ** 2) / (2 * sig**2))
    img = sensor_image(render, distortion_maps(cam, K_r, s), s, 16, 1.0, 0.0, 0.0, np.random.default_rng(0))
    ref, _ = cv2.projectPoints(p, np.zeros(3), np.zeros(3), cam.K, cam.dist)
    w = img.astype(float)
    Xo, Yo = np.meshgrid(np.arange(120), np.arange(100))
    m = np.hypot(Xo - ref[0, 0, 0], Yo - ref[0, 0, 1]) < 12
    cu = np.sum(w[m] * Xo[m]) / np.sum(w[m])
    cv = np.sum(w[m] * Yo[m]) / np.sum(w[m])
    # distortion is not affine over the blob: allow the second-order centroid shift (~0.03 px here)
    assert math.hypot(cu - ref[0, 0, 0], cv - ref[0, 0, 1]) < 0.05


def test_pattern_texture():
    q = pattern_texture("quadrant", 64, 0.5)
    assert q.shape == (64, 64, 4)
    g = q[..., 0]
    assert np.allclose(g, g[::-1, ::-1])                      # point symmetric about the centre
    # Blender rows are bottom-up: the first row is the bottom (y down = +1); top-left (x<0, y<0)
    # is in the last rows, first columns, and is black
    assert g[40, 24] == 0.0 and g[40, 40] == 1.0 and g[24, 24] == 1.0
    d = pattern_texture("dot", 64, 0.5)[..., 0]
    assert d[32, 32] == 0.0 and d[0, 0] == 1.0
    assert abs((1 - d).mean() - math.pi * 0.25 / 4) < 0.01


def test_sensor_bit_depths():
    rng = np.random.default_rng(1)
    lin = np.full((8, 8), 0.5, np.float32)
    maps = (np.tile(np.arange(8, dtype=np.float32), (8, 1)), np.tile(np.arange(8, dtype=np.float32)[:, None], (1, 8)))
    assert sensor_image(lin, maps, 1, 8, 1.0, 0.0, 0.0, rng).dtype == np.uint8
    im12 = sensor_image(np.ones((8, 8), np.float32) * 2, maps, 1, 12, 1.0, 0.0, 0.0, rng)
    assert im12.dtype == np.uint16 and im12.max() == 4095
    noisy = sensor_image(lin, maps, 1, 16, 0.8, 50.0, 0.0, rng)
    assert 20 < noisy.astype(float).std() < 80


# ----------------------------------------------------------------------------- case writing
def _write_toml(raw, p):
    """A scenario dict as TOML (tomllib cannot write; JSON arrays and strings are TOML too)."""
    import json
    lines = []
    for k, v in raw.items():
        if not isinstance(v, dict):
            lines.append(f"{k} = {json.dumps(v)}")
    def table(prefix, d):
        scal = {k: v for k, v in d.items() if not isinstance(v, dict)}
        lines.append(f"[{prefix}]")
        lines.extend(f"{k} = {json.dumps(v)}" for k, v in scal.items())
        for k, v in d.items():
            if isinstance(v, dict):
                table(f"{prefix}.{k}", v)
    for k, v in raw.items():
        if isinstance(v, dict):
            table(k, v)
    p.write_text("\n".join(lines) + "\n")
    return p


def test_case_without_render_loads(tmp_path):
    p = _write_toml(_tiny_raw(), tmp_path / "s.toml")
    case_path = synth_command(p, tmp_path / "case", render=False)
    case = load_case(case_path, need_meshes=True)
    assert set(case.cameras) == {"cam_a", "cam_b"} and "head" in case.bodies
    raw_case = tomllib.loads(case_path.read_text())
    assert raw_case["tracking"]["target_kind"] == "quadrant" and raw_case["tracking"]["target_radius_px"] > 1
    truth = read_tracks(tmp_path / "case" / "truth" / "tracks.csv")
    assert len(truth) > 0
    poses = read_poses(tmp_path / "case" / "truth" / "poses.csv")
    assert len(poses["head"]) == 5
    dist = read_distances(tmp_path / "case" / "truth" / "distances.csv")
    assert set(dist.object) == {"steering_wheel", "dashboard"} and np.all(dist.distance_mm > 0)


def test_trigger_and_late_camera_shift_the_truth(tmp_path, tiny_world):
    """``trigger_frame = 1`` and cam_b's ``video_start_frame = 2``: the truth's times are since the
    trigger, cam_b's truth rows are numbered in its own video frames, and the case says so
    (``first_frame_time_ms``, ``time_offset_ms``). Reference: the world of the same scenario
    without them (``tiny_world``: the timing keys change no pose and no projection)."""
    raw = _tiny_raw(trigger_frame=1, cameras={"cam_a": {}, "cam_b": {"video_start_frame": 2}})
    shifted = synth_command(_write_toml(raw, tmp_path / "b.toml"), tmp_path / "b", render=False)
    case = load_case(shifted)
    assert case.first_frame_time_ms == -1.0
    assert case.cameras["cam_a"].time_offset_ms == 0.0 and case.cameras["cam_b"].time_offset_ms == 2.0
    assert case.cameras["cam_b"].frame_shift == 2
    pb = read_poses(shifted.parent / "truth" / "poses.csv")["head"]
    np.testing.assert_allclose(pb.time_ms, tiny_world.time_ms - 1.0)
    np.testing.assert_allclose(pb.T_car_from_body, tiny_world.T_car_from_body["head"], atol=1e-9)
    ta, _, _ = truth_tracks(tiny_world)
    tb = read_tracks(shifted.parent / "truth" / "tracks.csv")
    for cam, shift in (("cam_a", 0), ("cam_b", 2)):
        a = {(f - shift, t): uv for f, c, t, uv in zip(ta.frame, ta.camera, ta.target, ta.uv_px)
             if c == cam and f >= shift}
        b = {(f, t): uv for f, c, t, uv in zip(tb.frame, tb.camera, tb.target, tb.uv_px) if c == cam}
        assert a.keys() == b.keys() and len(b) > 0
        assert all(np.allclose(a[k], b[k], atol=1e-9) for k in b)     # CSV round trip
    seeds = read_tracks(shifted.parent / "seeds.csv")
    assert seeds.frame[seeds.camera == "cam_b"].max() <= 2     # cam_b's video has frames 0..2


def test_known_gap_is_exact(tmp_path):
    """The plate's face is 14.9 mm from the head mesh (plane distance of the vertices), and the
    distance engine's truth says so."""
    sc = load_scenario("known_gap")
    w = build_world(sc)
    plate = w.object_meshes["plate"]
    head = w.body_meshes["head"].copy()
    head.apply_transform(w.T_car_from_body["head"][0])
    # the face nearest the head: plate vertices with the smallest x; the plate normal is +x
    x_face = plate.vertices[:, 0].min()
    gap = x_face - head.vertices[:, 0].max()
    assert gap == pytest.approx(14.9, abs=1e-9)
    from synthetic.synth import write_truth_distances
    assert write_truth_distances(w, tmp_path / "d.csv")
    d = read_distances(tmp_path / "d.csv")
    assert np.allclose(d.distance_mm, 14.9, atol=1e-6)


def test_targets_crossed_by_a_shadow_edge_have_no_truth_rows():
    """sled_6dof: the B-pillar's shadow crosses car target C03 in every frame (seen in
    the renders: its lower part is dark; detected 1.2 px off). The shadow test flags exactly the
    targets whose centre and rim points trimesh's ray casting finds partly lit by some sun."""
    from synthetic.scene import N_RIM_RAYS, occluders, partly_shadowed, rim_offsets, suns

    w = build_world(load_scenario(SCENARIO_DIR / "sled_6dof.toml"))
    cand = {o: np.ones((len(w.frames), len(w.targets[o].ids)), bool) for o in w.targets}
    flagged = partly_shadowed(w, occluders(w), cand)
    ids = list(w.targets["car"].ids)
    assert flagged["car"][:, ids.index("C03")].all()
    f = 0
    head = w.body_meshes["head"].copy()
    head.apply_transform(w.T_car_from_body["head"][f])
    inter = trimesh.ray.ray_triangle.RayMeshIntersector(trimesh.util.concatenate([*w.object_meshes.values(), head]))
    ts = w.targets["car"]
    for n, tid in enumerate(ids):
        pts = np.vstack([ts.centres_mm[n], ts.centres_mm[n] + rim_offsets(ts.ex[n][None], ts.ey[n][None], ts.radius_mm)[:, 0]])
        assert len(pts) == N_RIM_RAYS + 1
        mixed = False
        for sun in suns(w.scenario):
            if ts.normals[n] @ sun <= math.sin(math.radians(1.0)):
                continue  # faces away from this sun: wholly unlit by it
            hit = inter.intersects_any(pts + 0.05 * sun, np.tile(sun, (len(pts), 1)))
            mixed |= bool(hit.any() and not hit.all())
        assert flagged["car"][f, n] == mixed, tid
    truth, _, _ = truth_tracks(w)
    assert "C03" not in set(truth.target)
