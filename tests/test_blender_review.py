"""The presentation movie (``mdh blender RESULTS --preset ...``): shot list (no bpy) and the scene (bpy, tiny).

References: the case's own poses (``truth/poses.csv``), the vertex-distance file and the colour
scale of ``mdh_core.show.heatscale`` (the colours the head must carry), numpy projections of the
look-at point. Tolerances: poses 1e-4 relative (Blender stores float32); colours 1e-6 (float32).
"""

import json
import os
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

from mdh_core.errors import MdhInputError

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "blender_addon"))
from mdh_blender import review_data


def _centre_dir():
    return np.array([500.0, 0.0, -600.0]), np.array([0.3, -1.0, -0.2])


@pytest.mark.parametrize("preset", review_data.PRESETS)
def test_shot_list_counts_and_cameras_look_at_the_minimum(preset):
    frames = np.arange(40)
    c, d = _centre_dir()
    shots = review_data.shot_list(preset, frames, 30, c, d, 100.0, 720 / 1280)
    n_cam = len(frames) if preset in ("review", "camera") else 0
    n_hold = (min(review_data.HOLD_BEFORE, 30) + 1) * review_data.HOLD_REPEAT + review_data.HOLD_STILL \
        if preset in ("review", "hold") else 0
    n_hold += min(review_data.HOLD_AFTER, 9) * review_data.HOLD_REPEAT if preset == "hold" else 0
    n_orbit = review_data.ORBIT_FRAMES if preset in ("review", "orbit") else 0
    assert len(shots.case_frame) == n_cam + n_hold + n_orbit == len(shots.shot)
    T = shots.T_car_from_cvcam
    R = T[:, :3, :3]
    assert np.allclose(np.einsum("nji,njk->nik", R, R), np.eye(3), atol=1e-12)
    to_c = c - T[:, :3, 3]
    z = R[:, :, 2]
    assert np.allclose(np.einsum("ni,ni->n", z, to_c / np.linalg.norm(to_c, axis=1, keepdims=True)), 1.0)
    # image "up" (-y of an OpenCV camera) is the car's up (-z) as far as the view allows
    assert np.all(-R[:, :, 1] @ review_data.UP_CAR > 0.5)
    orbit = np.array([s == "orbit" for s in shots.shot])
    if orbit.any():
        r = np.linalg.norm(to_c[orbit], axis=1)
        assert np.allclose(r, r[0]) and np.all(shots.case_frame[orbit] == 30)
    hold = np.array([s == "hold" for s in shots.shot])
    if hold.any():
        assert np.all(shots.case_frame[hold] <= 30 + review_data.HOLD_AFTER) and (shots.case_frame[hold] == 30).sum() \
            >= review_data.HOLD_STILL


def test_hold_looks_across_the_closest_point_line():
    """The hold camera's view is perpendicular to the line (seen at full length), the camera and
    orbit shots keep the real camera's direction; a camera looking along the line gets a side view."""
    c, d = _centre_dir()
    line = np.array([1.0, -0.6, 0.3])  # partly along the camera's direction: seen foreshortened from it
    shots = review_data.shot_list("review", np.arange(40), 30, c, d, 100.0, 720 / 1280, line_dir_car=line)
    view = shots.T_car_from_cvcam[:, :3, 2]
    u = line / np.linalg.norm(line)
    for name, along in (("hold", 0.0), ("camera", float(np.dot(-d / np.linalg.norm(d), u)))):
        sel = np.array([s == name for s in shots.shot])
        assert np.allclose(view[sel] @ u, along, atol=1e-9)
    assert abs(along) > 0.3  # the case is one where it matters
    h = review_data.hold_direction(d, line)
    assert np.dot(h, d) > 0 and abs(np.linalg.norm(h) - 1.0) < 1e-12  # towards the real camera's side
    # along the line: a horizontal direction across it, on the camera's side
    h = review_data.hold_direction([1.0, 0.0, 0.05], [1.0, 0.0, 0.0])
    assert abs(h[0]) < 1e-12 and abs(h[2]) < 1e-12 and abs(abs(h[1]) - 1.0) < 1e-12


def test_shot_list_errors():
    c, d = _centre_dir()
    with pytest.raises(MdhInputError, match="preset"):
        review_data.shot_list("zoom", np.arange(5), 2, c, d, 100.0, 0.5)
    with pytest.raises(MdhInputError, match="no pose"):
        review_data.shot_list("orbit", np.arange(5), 9, c, d, 100.0, 0.5)


def test_graph_layout_and_colours():
    xy, ticks, top = review_data.graph_layout([0.0, 1.0, 2.0], [300.0, 40.0, 120.0])
    assert top == 300.0 and ticks[0] == 0.0 and ticks[-1] == 300.0
    assert np.allclose(xy[:, 0], [0.0, 0.5, 1.0]) and np.allclose(xy[:, 1], [1.0, 40 / 300, 0.4])
    from mdh_core.show.heatscale import heat_rgb, srgb_to_linear

    c = review_data.heat_colours_linear(np.array([5.0, 60.0, 500.0]))
    assert c.shape == (3, 4) and np.allclose(c[:, :3], srgb_to_linear(heat_rgb([5.0, 60.0, 500.0])), atol=1e-6)


def _is_cut(p, eye, unit, depth, cone):
    v = p - eye
    t = v @ unit
    return bool(t < depth and np.linalg.norm(v - t * unit) < cone * t)


def test_cutaway_cuts_what_lies_between_the_camera_and_the_head_only():
    """Reference: points placed by hand on and off the camera-to-head line (mm)."""
    c, d = _centre_dir()
    r = 100.0
    shots = review_data.shot_list("review", np.arange(40), 30, c, d, r, 720 / 1280)
    n = len(shots.case_frame)
    head_c = c + np.outer(np.linspace(-50.0, 50.0, n), [1.0, 0.0, 0.0])
    eye, unit, depth, cone = review_data.cutaway_keys(shots.T_car_from_cvcam, head_c, r)
    for j in (0, n // 2, n - 1):
        e = shots.T_car_from_cvcam[j][:3, 3]
        dist = np.linalg.norm(head_c[j] - e)
        assert np.allclose(eye[j], e) and np.allclose(unit[j], (head_c[j] - e) / dist)
        assert depth[j] == pytest.approx(dist - review_data.CUT_HEAD_RADII * r, abs=1e-9)
        side = np.cross(unit[j], [0.0, 0.0, 1.0])
        side /= np.linalg.norm(side)
        mid = 0.5 * (e + head_c[j])
        assert _is_cut(mid, eye[j], unit[j], depth[j], cone[j])  # on the line, in front: cut
        assert _is_cut(head_c[j] - 1.2 * r * unit[j] + 0.9 * r * side, eye[j], unit[j], depth[j], cone[j])
        assert not _is_cut(head_c[j] + 0.2 * r * unit[j], eye[j], unit[j], depth[j], cone[j])  # behind the front
        assert not _is_cut(head_c[j] - 1.2 * r * unit[j] + 1.6 * r * side, eye[j], unit[j], depth[j], cone[j])
        assert not _is_cut(e - 10.0 * unit[j], eye[j], unit[j], depth[j], cone[j])  # behind the camera


def test_shot_captions_name_the_view_and_the_speed():
    assert review_data.shot_caption("camera", 1000.0, "cam_side") == "from cam_side's direction, 33x slower than real time"
    assert review_data.shot_caption("hold", 1000.0, "cam_side").endswith(
        f"{1000 * review_data.HOLD_REPEAT // review_data.REVIEW_FPS}x slower than real time")
    assert review_data.shot_caption("camera", 30.0, "c") == "from c's direction, real time"
    assert "time stopped" in review_data.shot_caption("orbit", 1000.0, "c")


# ----------------------------------------------------------------------------- bpy
@pytest.fixture(scope="module")
def results(tmp_path_factory):
    from mdh_core.distance.heatmap import VertexDistanceField
    from mdh_core.io.case import load_case
    from mdh_core.io.mesh import load_mesh_mm
    from mdh_core.io.tables import read_poses
    from mdh_core.io.vertex_distance import VertexDistances, write_vertex_distances
    from synthetic.fastcase import SynthSpec, make_case

    out = tmp_path_factory.mktemp("review")
    case = make_case(SynthSpec(n_frames=12, n_cameras=1, image_size=(240, 200), focal_px=330.0), out / "case")
    res = out / "results"
    res.mkdir()
    for name in ("poses.csv", "cameras.csv", "distances.csv"):
        shutil.copy(out / "case" / "truth" / name, res / name)
    (res / "summary.json").write_text(json.dumps({"case": str(case)}))
    # the npz as mdh heatmap writes it, with coarse samples (the scene is tested here, not the values)
    c = load_case(case)
    head = load_mesh_mm(c.bodies["head"].mesh)
    field = VertexDistanceField({n: load_mesh_mm(o.mesh) for n, o in c.objects.items()}, spacing_mm=6.0)
    track = read_poses(res / "poses.csv")["head"]
    d = field.query(head.vertices, track.T_car_from_body)
    write_vertex_distances(res / "head_vertex_distance.npz",
                           VertexDistances("head", track.frame, track.time_ms, d, head.vertices, field.cover_mm,
                                           field.tier_mm))
    return case, res


@pytest.mark.blender
def test_review_scene_and_frames(results, tmp_path):
    os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="mdh_test_blender_"))
    pytest.importorskip("bpy")
    from mdh_core.io.tables import read_poses
    from mdh_core.io.vertex_distance import read_vertex_distances
    from mdh_core.show.heatscale import heat_rgb, srgb_to_linear
    from synthetic.overlay import review_command

    res = results[1]
    out = tmp_path / "frames"
    r = review_command(res, out, preset="hold", engine="WORKBENCH", size_wh=(96, 64), frames=(0, 1))
    assert r["n_frames"] == 2 and sorted(p.name for p in out.iterdir()) == ["frame_000000.png", "frame_000001.png"]
    import bpy

    sc = bpy.data.scenes["MDH review"]
    head = bpy.data.objects[sc["mdh_review_head"]]
    vd = read_vertex_distances(res / "head_vertex_distance.npz")
    poses = read_poses(res / "poses.csv")["head"]
    for j in (0, len(sc["mdh_review_case_frames"]) - 1):
        sc.frame_set(j)
        f = sc["mdh_review_case_frames"][j]
        dg = sc.view_layers[0].depsgraph  # the review scene is not the window's: evaluate it explicitly
        dg.update()
        M = np.array([list(row) for row in head.evaluated_get(dg).matrix_world])
        T = poses.T_car_from_body[list(poses.frame).index(f)]
        assert np.allclose(M[:3, :3], T[:3, :3], atol=1e-5)
        assert np.allclose(M[:3, 3], T[:3, 3], rtol=1e-6, atol=1e-3)
        rgba = np.empty(4 * len(head.data.vertices), np.float32)
        head.data.color_attributes["mdh_heat"].data.foreach_get("color", rgba)
        want = srgb_to_linear(heat_rgb(vd.at_frame(f)))
        assert np.allclose(rgba.reshape(-1, 4)[:, :3], want, atol=1e-6)
        label = bpy.data.objects["mdh_review_label"]
        assert label.data.body.endswith(" mm")
    with pytest.raises(MdhInputError, match="preset"):
        review_command(res, tmp_path / "x.mp4", preset="zoom")
