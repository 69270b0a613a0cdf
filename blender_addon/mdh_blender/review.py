"""bpy layer of the presentation ("review") movie: its own scene ``MDH review``. Thin: bpy <-> numpy.

The scene: the car parts in a neutral grey, the head coloured per frame by its distance heat map
(a colour attribute rewritten by a frame handler from ``<body>_vertex_distance.npz``), soft studio
light (three large area lights), the closest-point line with its distance as text beside it, and a
graph (distance against time, a cursor at the current time, the minimum marked) fixed in the
camera's view. One camera, keyed per output frame from :func:`.review_data.shot_list`; output
frame ``j`` shows case frame ``case_frame[j]`` (slow motion repeats frames, poses are never
interpolated). The overlay scene of :mod:`.scene` is left untouched.
"""

from __future__ import annotations

import math
from pathlib import Path

import bpy
import numpy as np
from bpy.app.handlers import persistent

from . import data, review_data
from . import scene as mdh_scene
from ._deps import MdhInputError, blender_camera, vertex_distance

SCENE_NAME = "MDH review"
HEAT_ATTRIBUTE = "mdh_heat"
LEGEND_ATTRIBUTE = "mdh_legend"
#: The car part closest at the minimum (light, opaque) and the others (darker, so they stay context).
CAR_NEAR_COLOUR = (0.62, 0.60, 0.56, 1.0)
CAR_COLOUR = (0.20, 0.21, 0.23, 1.0)
#: Opacity of a car part in front of the head (the cutaway, ``review_data.cut_depth_mm``).
CUT_OPACITY = 0.12
LINE_COLOUR = (0.0, 0.0, 0.0, 1.0)
WORLD_COLOUR = (0.045, 0.049, 0.058, 1.0)
TEXT_COLOUR = (0.92, 0.92, 0.93, 1.0)
#: The HUD (graph, legend, title): depth in front of the camera (mm); the graph's rectangle as
#: fractions of the image (left, bottom, width, height) from the bottom-left corner.
HUD_DEPTH_MM = 100.0
GRAPH_RECT = (0.025, 0.035, 0.40, 0.25)
#: The colour bar: its rectangle as fractions of the image (left, bottom, width, height).
LEGEND_RECT = (0.935, 0.30, 0.022, 0.46)
#: Line radius and end-point sphere radius of the closest-point display (mm).
REVIEW_LINE_RADIUS_MM = 2.2
REVIEW_END_RADIUS_MM = 4.5

#: Height of the distance text beside the closest-point line, as a fraction of the image width.
LABEL_WIDTH_FRACTION = 0.030
#: Bottom-right note: the scene draws the case's measured objects only.
NOT_DRAWN_NOTE = "parts drawn: the measured ones only (no airbag, no belt)"
#: Irradiance of the key light at the head (W per scene unit^2, tuned by eye).
LIGHT_IRRADIANCE = 2.2e-1

_HEAT_CACHE = {}


# ----------------------------------------------------------------------------- small builders
def _emission(name, colour, strength=1.0):
    mat = mdh_scene._material(name, colour, emission=True)
    mat.node_tree.nodes["Emission"].inputs["Strength"].default_value = strength
    return mat


def _principled(name, colour, roughness=0.5, attribute=None):
    mat = bpy.data.materials.get(name) or bpy.data.materials.new(name)
    mat.diffuse_color = colour
    if mat.node_tree is None:
        mat.use_nodes = True
    nt = mat.node_tree
    nt.nodes.clear()
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    sh = nt.nodes.new("ShaderNodeBsdfPrincipled")
    sh.inputs["Base Color"].default_value = colour
    sh.inputs["Roughness"].default_value = roughness
    if attribute is not None:
        at = nt.nodes.new("ShaderNodeVertexColor")
        at.layer_name = attribute
        nt.links.new(at.outputs["Color"], sh.inputs["Base Color"])
    nt.links.new(sh.outputs[0], out.inputs["Surface"])
    return mat


def _car_material(name, colour, roughness, frames, cut):
    """A car part's material: principled, see-through (``CUT_OPACITY``) where it lies between
    the camera and the head (``review_data.cutaway_keys``: the cone's values are Value nodes keyed
    per output frame; Cycles and EEVEE, Workbench shows the parts opaque)."""
    eye, unit, depth, cone = cut
    mat = _principled(name, colour, roughness)
    nt = mat.node_tree
    out = nt.nodes["Material Output"]
    sh = nt.nodes["Principled BSDF"]
    node = nt.nodes.new

    def value(key, values):
        v = node("ShaderNodeValue")
        v.name = key
        v.outputs[0].default_value = float(values[0])
        mdh_scene.set_keys(nt, f'nodes["{key}"].outputs[0].default_value', frames, values, "CONSTANT")
        return v.outputs[0]

    def vec(key, xyz):
        cx = node("ShaderNodeCombineXYZ")
        for i, axis in enumerate("XYZ"):
            nt.links.new(value(f"{key}_{axis}", xyz[:, i]), cx.inputs[axis])
        return cx.outputs[0]

    def vmath(op, a, b=None):
        m = node("ShaderNodeVectorMath")
        m.operation = op
        nt.links.new(a, m.inputs[0])
        if b is not None:
            nt.links.new(b, m.inputs[1])
        return m

    def math(op, a, b):
        m = node("ShaderNodeMath")
        m.operation = op
        for i, x in enumerate((a, b)):
            if isinstance(x, float):
                m.inputs[i].default_value = x
            else:
                nt.links.new(x, m.inputs[i])
        return m.outputs[0]

    geo = node("ShaderNodeNewGeometry")
    u = vec("mdh_cut_unit", unit)
    v = vmath("SUBTRACT", geo.outputs["Position"], vec("mdh_cut_eye", eye)).outputs[0]
    t = vmath("DOT_PRODUCT", v, u).outputs["Value"]
    sc_ = vmath("SCALE", u)
    nt.links.new(t, sc_.inputs["Scale"])
    perp = vmath("LENGTH", vmath("SUBTRACT", v, sc_.outputs[0]).outputs[0]).outputs["Value"]
    front = math("LESS_THAN", t, value("mdh_cut_depth", depth))
    inside = math("LESS_THAN", perp, math("MULTIPLY", t, value("mdh_cut_cone", cone)))
    cut_f = math("MULTIPLY", front, inside)
    opacity = math("MULTIPLY_ADD", cut_f, CUT_OPACITY - 1.0)  # cut * (CUT_OPACITY - 1) + 1
    opacity.node.inputs[2].default_value = 1.0
    tr = node("ShaderNodeBsdfTransparent")
    mix = node("ShaderNodeMixShader")
    nt.links.new(opacity, mix.inputs["Fac"])
    nt.links.new(tr.outputs[0], mix.inputs[1])
    nt.links.new(sh.outputs[0], mix.inputs[2])
    nt.links.new(mix.outputs[0], out.inputs["Surface"])
    if hasattr(mat, "surface_render_method"):
        mat.surface_render_method = "BLENDED"  # EEVEE: sort the see-through parts
    return mat


def _quad_mesh(name, x0, y0, x1, y1, z):
    me = bpy.data.meshes.new(name)
    me.from_pydata([(x0, y0, z), (x1, y0, z), (x1, y1, z), (x0, y1, z)], [], [(0, 1, 2, 3)])
    me.update()
    return me


def _polyline_mesh(name, xy, z, half_width):
    """A ribbon (quads) along ``xy`` (N, 2) at depth ``z``, ``half_width`` wide on each side."""
    xy = np.asarray(xy, float)
    t = np.gradient(xy, axis=0)
    t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-12)
    n = np.column_stack([-t[:, 1], t[:, 0]]) * half_width
    left, right = xy + n, xy - n
    verts = [(x, y, z) for x, y in left] + [(x, y, z) for x, y in right]
    N = len(xy)
    faces = [(i, i + 1, N + i + 1, N + i) for i in range(N - 1)]
    me = bpy.data.meshes.new(name)
    me.from_pydata(verts, [], faces)
    me.update()
    return me


def _text(name, coll, body, size, mat, align="LEFT"):
    cu = bpy.data.curves.new(name, "FONT")
    cu.body = body
    cu.size = size
    cu.align_x = align
    ob = bpy.data.objects.new(name, cu)
    coll.objects.link(ob)
    cu.materials.append(mat)
    return ob


def _link(coll, ob):
    coll.objects.link(ob)
    return ob


# ----------------------------------------------------------------------------- scene
def _new_scene(size_wh):
    old = bpy.data.scenes.get(SCENE_NAME)
    if old is not None:
        for ob in list(old.objects):
            bpy.data.objects.remove(ob, do_unlink=True)
        bpy.data.scenes.remove(old)
    sc = bpy.data.scenes.new(SCENE_NAME)
    us = sc.unit_settings
    us.system, us.scale_length, us.length_unit = "METRIC", 0.001, "MILLIMETERS"
    sc.render.resolution_x, sc.render.resolution_y = int(size_wh[0]), int(size_wh[1])
    sc.render.resolution_percentage = 100
    sc.render.fps, sc.render.fps_base = review_data.REVIEW_FPS, 1.0
    sc.render.use_lock_interface = True  # the handler edits mesh data while rendering
    sc.view_settings.view_transform = "Standard"  # the heat colours and the graph as the scale defines them
    sc.view_settings.look = "None"
    world = bpy.data.worlds.new("MDH review world")
    sc.world = world
    if world.node_tree is None:
        world.use_nodes = True
    bg = world.node_tree.nodes.get("Background")
    bg.inputs["Color"].default_value = WORLD_COLOUR
    bg.inputs["Strength"].default_value = 1.0
    world.color = WORLD_COLOUR[:3]
    return sc


def _studio_lights(sc, coll, target, dist_mm, view_dir):
    """Key, fill and rim area lights around ``target`` (car frame, up = -z), large and soft."""
    up = review_data.UP_CAR
    d = np.asarray(view_dir, float)
    d = d - np.dot(d, up) * up
    d /= max(np.linalg.norm(d), 1e-9)
    side = np.cross(up, d)
    rigs = (("key", 35.0, 40.0, 1.0, 1.0), ("fill", -50.0, 10.0, 0.35, 1.3), ("rim", 170.0, 50.0, 0.7, 0.8))
    for name, az, el, power, size in rigs:
        a, e = math.radians(az), math.radians(el)
        v = math.cos(e) * (math.cos(a) * d + math.sin(a) * side) + math.sin(e) * up
        pos = np.asarray(target) + 3.0 * dist_mm * v
        li = bpy.data.lights.new(f"mdh_review_{name}", "AREA")
        li.shape = "DISK"
        li.size = size * dist_mm
        # Blender's lights fall off with distance in scene units (mm): power ~ 4 pi r^2 x irradiance
        li.energy = power * LIGHT_IRRADIANCE * 4.0 * math.pi * float(np.linalg.norm(pos - np.asarray(target))) ** 2
        ob = _link(coll, bpy.data.objects.new(f"mdh_review_{name}", li))
        T = review_data.look_at(pos, target)  # area lights shine down their -z, as cameras look
        ob.matrix_world = _to_matrix(blender_camera.blender_matrix_world(T))


def _to_matrix(M):
    import mathutils

    return mathutils.Matrix(np.asarray(M, float).tolist())


def _keys_pose(ob, T_world):
    frames = np.arange(len(T_world))
    loc, quat = data.loc_quat_from_T(T_world)
    ob.rotation_mode = "QUATERNION"
    ob.location, ob.rotation_quaternion = loc[0], quat[0]
    mdh_scene.set_keys(ob, "location", frames, loc, "CONSTANT")
    mdh_scene.set_keys(ob, "rotation_quaternion", frames, quat, "CONSTANT")


def build_review(case_path, results_dir, preset="review", camera=None, size_wh=(1280, 720)):
    """Build the scene ``MDH review`` of an analysed case; returns it (it is not made the window's scene).

    Parameters
    ----------
    case_path, results_dir : path-like
        ``case.toml``; the results folder with ``poses.csv``, ``distances.csv`` and
        ``<body>_vertex_distance.npz`` (``mdh heatmap RESULTS`` writes it).
    preset : {"review", "camera", "hold", "orbit"}
    camera : str, optional
        Case camera whose direction the ``camera`` and ``hold`` shots take (default: the first
        with a pose).
    size_wh : (int, int)
        Output size (px).
    """
    case = data.load_case(case_path)
    results = data.load_results(results_dir)
    body = next((b for b in results.distances if b in results.poses and case.bodies[b].mesh is not None), None)
    if body is None:
        raise MdhInputError(f"{results.folder}: no body with poses, distances and a mesh")
    vd_path = Path(results.folder) / vertex_distance.vertex_distance_name(body)
    vd = vertex_distance.read_vertex_distances(vd_path)
    series, track = results.distances[body], results.poses[body]
    i_min = series.argmin()
    f_min = int(series.frame[i_min])
    p_obj = series.object_xyz_mm[i_min]
    pose_of = {int(f): T for f, T in zip(track.frame, track.T_car_from_body)}
    if f_min not in pose_of:
        raise MdhInputError(f"{results.folder / 'poses.csv'}: no pose at frame {f_min} of the minimum distance")
    # the real camera's direction (its pose at the minimum, or the calibration's)
    cams = [c for c in case.cameras if c in results.camera_poses or case.cameras[c].calibration.T_car_from_cam is not None]
    if not cams:
        raise MdhInputError(f"{case.path}: no camera has a pose")
    cam_id = camera or cams[0]
    if cam_id not in cams:
        raise MdhInputError(f"camera {cam_id!r}: not in the case or without a pose (have {', '.join(cams)})")
    cs = results.camera_poses.get(cam_id)
    if cs is not None:
        k = int(np.argmin(np.abs(cs.frame - f_min)))
        cam_centre = cs.T_car_from_body[k][:3, 3]
    else:
        cam_centre = case.cameras[cam_id].calibration.T_car_from_cam[:3, 3]

    sc = _new_scene(size_wh)
    coll = sc.collection
    # meshes: car parts (materials below, once the shots are known), head with the heat attribute
    parts = {name: mdh_scene.import_mesh(part.mesh, f"mdh_review_obj_{name}", coll) for name, part in case.objects.items()}
    head = mdh_scene.import_mesh(case.bodies[body].mesh, f"mdh_review_{body}", coll)
    if len(head.data.vertices) != len(vd.vertices_mm):
        raise MdhInputError(f"{vd_path}: {len(vd.vertices_mm)} vertices, Blender imported {len(head.data.vertices)} "
                            f"from {case.bodies[body].mesh}: run mdh heatmap again")
    co = np.empty(3 * len(head.data.vertices), np.float32)
    head.data.vertices.foreach_get("co", co)
    if np.abs(co.reshape(-1, 3) - vd.vertices_mm).max() > 1e-3:
        raise MdhInputError(f"{vd_path}: the vertices differ from {case.bodies[body].mesh} (another mesh?)")
    for poly in head.data.polygons:
        poly.use_smooth = True
    head.data.color_attributes.new(HEAT_ATTRIBUTE, "FLOAT_COLOR", "POINT")
    head.data.materials.clear()
    head.data.materials.append(_principled("MDH review head", (0.8, 0.8, 0.8, 1.0), 0.45, HEAT_ATTRIBUTE))

    # shots
    head_r = float(np.linalg.norm(vd.vertices_mm - vd.vertices_mm.mean(axis=0), axis=1).max())
    look_min = 0.5 * (p_obj + pose_of[f_min][:3, :3] @ vd.vertices_mm.mean(axis=0) + pose_of[f_min][:3, 3])
    view_dir = cam_centre - look_min
    head_centre = vd.vertices_mm.mean(axis=0).astype(float)

    def centre_of_frame(f):
        T = pose_of.get(f, pose_of[f_min])
        return 0.5 * (p_obj + T[:3, :3] @ head_centre + T[:3, 3])

    aspect = size_wh[1] / size_wh[0]
    shots = review_data.shot_list(preset, np.array(sorted(pose_of)), f_min, look_min, view_dir, head_r, aspect,
                                  centre_of_frame, p_obj - series.body_xyz_mm[i_min])
    n = len(shots.case_frame)
    keys = np.arange(n)
    sc.frame_start, sc.frame_end = 0, n - 1
    head_c = np.stack([pose_of[int(f)][:3, :3] @ head_centre + pose_of[int(f)][:3, 3] for f in shots.case_frame])
    # car parts: the one closest at the minimum light, the others dark; see-through in front of the head
    cut = review_data.cutaway_keys(shots.T_car_from_cvcam, head_c, head_r)
    near_name = series.object[i_min]
    near_mat = _car_material("MDH review near part", CAR_NEAR_COLOUR, 0.5, keys, cut)
    car_mat = _car_material("MDH review car", CAR_COLOUR, 0.6, keys, cut)
    for name, ob in parts.items():
        ob.data.materials.clear()
        ob.data.materials.append(near_mat if name == near_name else car_mat)
    # head pose per output frame (the case frame's pose, CONSTANT keys)
    _keys_pose(head, np.stack([pose_of[int(f)] for f in shots.case_frame]))
    # camera
    cd = bpy.data.cameras.new("mdh_review_camera")
    cd.sensor_fit, cd.sensor_width, cd.lens = "HORIZONTAL", review_data.SENSOR_MM, review_data.LENS_MM
    cd.clip_start, cd.clip_end = mdh_scene.CLIP_START_MM, mdh_scene.CLIP_END_MM
    cam = _link(coll, bpy.data.objects.new("mdh_review_camera", cd))
    _keys_pose(cam, blender_camera.blender_matrix_world(shots.T_car_from_cvcam))
    sc.camera = cam
    _studio_lights(sc, coll, look_min, review_data.framing_distance_mm(head_r, aspect), view_dir)
    # closest-point line, end spheres, label (keys per output frame from distances.csv)
    _distance_display(sc, coll, series, shots, head_c)
    _graph(sc, coll, cam, case, series, shots, size_wh)
    _legend(coll, cam, size_wh)
    _title(sc, coll, cam, case, body, series, shots, cam_id, size_wh)
    sc["mdh_review"] = 1
    sc["mdh_review_vd"] = str(vd_path)
    sc["mdh_review_case_frames"] = [int(f) for f in shots.case_frame]
    sc["mdh_review_head"] = head.name
    sc["mdh_review_shots"] = "\n".join(shots.shot)
    sc["mdh_min_frame"], sc["mdh_min_distance_mm"] = f_min, float(series.distance_mm[i_min])
    sc["mdh_fps"], sc["mdh_first_frame_time_ms"] = float(case.fps), float(case.first_frame_time_ms)
    _HEAT_CACHE[str(vd_path)] = vd
    sc.frame_set(0)
    update_review(sc)
    return sc


def _distance_display(sc, coll, series, shots, head_centres):
    idx = {int(f): i for i, f in enumerate(series.frame)}
    rows = np.array([idx.get(int(f), -1) for f in shots.case_frame])
    have = rows >= 0
    r = np.where(have, rows, 0)
    p0, p1 = series.body_xyz_mm[r], series.object_xyz_mm[r]
    frames = np.arange(len(rows))
    mat = _emission("MDH review line", LINE_COLOUR)
    line = _link(coll, bpy.data.objects.new("mdh_review_line", mdh_scene._cylinder_mesh("mdh_review_line")))
    line.data.materials.append(mat)
    v = p1 - p0
    length = np.linalg.norm(v, axis=1)
    unit = np.where(length[:, None] > 1e-9, v / np.maximum(length, 1e-12)[:, None], (0.0, 0.0, 1.0))
    line.rotation_mode = "QUATERNION"
    mdh_scene.set_keys(line, "location", frames, p0, "CONSTANT")
    mdh_scene.set_keys(line, "rotation_quaternion", frames, mdh_scene.quat_z_to(unit), "CONSTANT")
    mdh_scene.set_keys(line, "scale", frames, np.column_stack([np.full(len(r), REVIEW_LINE_RADIUS_MM)] * 2
                                                              + [np.maximum(length, 1e-3)]), "CONSTANT")
    obs = [line]
    for tag, pts in (("body", p0), ("object", p1)):
        ob = _link(coll, bpy.data.objects.new(f"mdh_review_{tag}_point",
                                              mdh_scene._sphere_mesh(f"mdh_review_{tag}_point", REVIEW_END_RADIUS_MM)))
        ob.data.materials.append(mat)
        mdh_scene.set_keys(ob, "location", frames, pts, "CONSTANT")
        obs.append(ob)
    for ob in obs:
        mdh_scene.set_keys(ob, "hide_render", frames, (~have).astype(float), "CONSTANT")
    label = _text("mdh_review_label", coll, "", 1.0, _emission("MDH review label", (0.0, 0.0, 0.0, 1.0), 1.0))
    label.data.extrude = 0.0
    label["mdh_dist_mm"] = [float(series.distance_mm[i]) if h else -1.0 for i, h in zip(r, have)]
    label["mdh_obj"] = "\n".join(series.object[i] if h else "" for i, h in zip(r, have))
    label["mdh_at"] = [[float(x) for x in 0.5 * (a + b)] for a, b in zip(p0, p1)]
    c = bpy.data.objects["mdh_review_camera"]
    label.parent = c
    label.matrix_parent_inverse.identity()
    hw, hh = _hud_size((sc.render.resolution_x, sc.render.resolution_y))
    label["mdh_hud"] = [hw, hh]
    label.data.size = LABEL_WIDTH_FRACTION * 2 * hw
    label.data.offset = 0.025 * label.data.size  # a heavier stroke: readable over the scene
    label.visible_shadow = False
    # a white plate behind the text (unit square, scaled to the text in update_review)
    plate = _link(coll, bpy.data.objects.new("mdh_review_label_plate", _quad_mesh("mdh_review_label_plate", 0.0, 0.0,
                                                                                  1.0, 1.0, 0.0)))
    plate.data.materials.append(_emission("MDH review plate", (0.97, 0.97, 0.96, 1.0)))
    plate.parent = label
    plate.matrix_parent_inverse.identity()
    plate.visible_shadow = False
    label["mdh_cam_T"] = [float(v) for v in _camera_matrices(shots).reshape(-1)]
    label["mdh_head_c"] = [[float(x) for x in c] for c in head_centres]


def _camera_matrices(shots):
    """Blender ``matrix_world`` of the review camera per output frame, (N, 4, 4)."""
    return blender_camera.blender_matrix_world(shots.T_car_from_cvcam)


def _camera_matrix_at(cam, j):
    label = bpy.data.objects.get("mdh_review_label")
    T = np.asarray(label["mdh_cam_T"], float).reshape(-1, 4, 4)
    return T[min(max(int(j), 0), len(T) - 1)]


def _hud_size(size_wh):
    """Half width and half height (mm) of the view at ``HUD_DEPTH_MM`` in front of the review camera."""
    hw = HUD_DEPTH_MM * 0.5 * review_data.SENSOR_MM / review_data.LENS_MM
    return hw, hw * size_wh[1] / size_wh[0]


def _graph(sc, coll, cam, case, series, shots, size_wh):
    """The distance-time graph, parented to the camera (fixed in the image)."""
    hw, hh = _hud_size(size_wh)
    L, B, Wf, Hf = GRAPH_RECT
    x0, y0 = -hw + 2 * hw * L, -hh + 2 * hh * B
    gw, gh = 2 * hw * Wf, 2 * hh * Hf
    z = -HUD_DEPTH_MM
    pad_l, pad_b, pad_t, pad_r = 0.1 * gw, 0.2 * gh, 0.26 * gh, 0.04 * gw
    ax0, ay0, aw, ah = x0 + pad_l, y0 + pad_b, gw - pad_l - pad_r, gh - pad_b - pad_t
    t_ms = np.asarray(case.time_ms(series.frame), float)
    xy, ticks, d_top = review_data.graph_layout(t_ms, series.distance_mm)
    pts = np.column_stack([ax0 + xy[:, 0] * aw, ay0 + xy[:, 1] * ah])
    ink = _emission("MDH review ink", (0.08, 0.08, 0.09, 1.0))
    grid = _emission("MDH review grid", (0.75, 0.75, 0.76, 1.0))
    curve_mat = _emission("MDH review curve", (0.05, 0.25, 0.6, 1.0))
    red = _emission("MDH review min", (0.75, 0.03, 0.03, 1.0))
    panel = _emission("MDH review panel", (0.94, 0.94, 0.95, 1.0))
    hud = [(_link(coll, bpy.data.objects.new("mdh_review_graph_bg", _quad_mesh("mdh_review_graph_bg", x0, y0, x0 + gw,
                                                                              y0 + gh, z - 0.02))), panel)]
    lw = 0.0022 * hw
    for tk in ticks:
        y = ay0 + tk / d_top * ah
        hud.append((_link(coll, bpy.data.objects.new("mdh_review_grid", _quad_mesh("mdh_review_grid", ax0, y - lw / 2,
                                                                                   ax0 + aw, y + lw / 2, z - 0.01))), grid))
        t = _text("mdh_review_tick", coll, f"{tk:g}", 0.085 * gh, ink, "RIGHT")
        t.location = (ax0 - 0.015 * gw, y - 0.03 * gh, z)
        hud.append((t, None))
    hud.append((_link(coll, bpy.data.objects.new("mdh_review_curve", _polyline_mesh("mdh_review_curve", pts, z, 1.6 * lw))),
                curve_mat))
    for tick in review_data.nice_ticks(t_ms.min(), t_ms.max(), 5):
        t = _text("mdh_review_ttick", coll, f"{tick:g}", 0.085 * gh, ink, "CENTER")
        t.location = (ax0 + (tick - t_ms.min()) / max(np.ptp(t_ms), 1e-9) * aw, y0 + 0.03 * gh, z)
        hud.append((t, None))
    title = _text("mdh_review_title", coll, "closest distance (mm) / time (ms)", 0.095 * gh, ink)
    title.location = (ax0, y0 + gh - 0.14 * gh, z)
    hud.append((title, None))
    i_min = series.argmin()
    pm = pts[i_min]
    dot = _link(coll, bpy.data.objects.new("mdh_review_min_dot", mdh_scene._sphere_mesh("mdh_review_min_dot", 0.018 * gh)))
    dot.location = (pm[0], pm[1], z + 0.01)
    hud.append((dot, red))
    ml = _text("mdh_review_min_label", coll, f"min {series.distance_mm[i_min]:.1f} mm at {t_ms[i_min]:.1f} ms",
               0.095 * gh, red, "RIGHT")
    ml.location = (x0 + gw - pad_r, y0 + gh - 0.14 * gh, z)
    hud.append((ml, None))
    # the minimum: a thin red line down to the time axis
    mline = _link(coll, bpy.data.objects.new("mdh_review_min_line", _quad_mesh("mdh_review_min_line", pm[0] - lw / 2, ay0,
                                                                               pm[0] + lw / 2, pm[1], z - 0.005)))
    hud.append((mline, red))
    # cursor: a thin bar keyed per output frame at the case frame's time
    cursor = _link(coll, bpy.data.objects.new("mdh_review_cursor", _quad_mesh("mdh_review_cursor", -lw, 0.0, lw, 1.0,
                                                                              z + 0.005)))
    hud.append((cursor, ink))
    knob = _link(coll, bpy.data.objects.new("mdh_review_knob", mdh_scene._sphere_mesh("mdh_review_knob", 0.014 * gh)))
    hud.append((knob, ink))
    tf = np.asarray(case.time_ms(shots.case_frame), float)
    cx = ax0 + (tf - t_ms.min()) / max(np.ptp(t_ms), 1e-9) * aw
    d_now = np.interp(tf, t_ms, series.distance_mm)
    cy = np.maximum(d_now / d_top * ah, 1e-3)
    keys = np.arange(len(cx))
    mdh_scene.set_keys(cursor, "location", keys, np.column_stack([cx, np.full(len(cx), ay0), np.zeros(len(cx))]),
                       "CONSTANT")
    mdh_scene.set_keys(cursor, "scale", keys, np.column_stack([np.ones(len(cx)), cy, np.ones(len(cx))]), "CONSTANT")
    mdh_scene.set_keys(knob, "location", keys, np.column_stack([cx, ay0 + cy, np.full(len(cx), z + 0.01)]), "CONSTANT")
    for ob, mat in hud:
        ob.parent = cam
        ob.matrix_parent_inverse.identity()
        if mat is not None:
            ob.data.materials.append(mat)
        ob.visible_shadow = False  # Cycles: the graph casts no shadow into the scene
        if hasattr(ob, "visible_diffuse"):
            ob.visible_diffuse = ob.visible_glossy = False


def _to_hud(coll, cam, items):
    """Parent ``(object, material or None)`` pairs to the camera; no shadows, no reflections."""
    for ob, mat in items:
        ob.parent = cam
        ob.matrix_parent_inverse.identity()
        if mat is not None:
            ob.data.materials.append(mat)
        ob.visible_shadow = False
        if hasattr(ob, "visible_diffuse"):
            ob.visible_diffuse = ob.visible_glossy = False


def _legend(coll, cam, size_wh):
    """The heat map's colour bar (mm) on the right of the image, with the scale's ticks."""
    from ._deps import heatscale

    hw, hh = _hud_size(size_wh)
    L, B, Wf, Hf = LEGEND_RECT
    x0, y0, w, h = -hw + 2 * hw * L, -hh + 2 * hh * B, 2 * hw * Wf, 2 * hh * Hf
    z = -HUD_DEPTH_MM
    span = 1.1  # a little of the flat "far" colour above the last tick; ticks equally spaced
    pos = np.linspace(0.0, span, 221)
    d = np.where(pos <= 1.0, heatscale.heat_bar_distance(np.minimum(pos, 1.0)), 2.0 * heatscale.HEAT_TICKS_MM[-1])
    ys = y0 + pos / span * h
    verts = [(x, y, z) for y in ys for x in (x0, x0 + w)]
    faces = [(2 * i, 2 * i + 1, 2 * i + 3, 2 * i + 2) for i in range(len(d) - 1)]
    me = bpy.data.meshes.new("mdh_review_legend")
    me.from_pydata(verts, [], faces)
    me.update()
    attr = me.color_attributes.new(LEGEND_ATTRIBUTE, "FLOAT_COLOR", "POINT")
    attr.data.foreach_set("color", np.repeat(review_data.heat_colours_linear(d), 2, axis=0).ravel())
    mat = bpy.data.materials.get("MDH review legend") or bpy.data.materials.new("MDH review legend")
    nt = mat.node_tree
    nt.nodes.clear()
    out, em, vc = (nt.nodes.new(t) for t in ("ShaderNodeOutputMaterial", "ShaderNodeEmission", "ShaderNodeVertexColor"))
    vc.layer_name = LEGEND_ATTRIBUTE
    nt.links.new(vc.outputs["Color"], em.inputs["Color"])
    nt.links.new(em.outputs[0], out.inputs["Surface"])
    if hasattr(mat.cycles, "emission_sampling"):
        mat.cycles.emission_sampling = "NONE"
    items = [(_link(coll, bpy.data.objects.new("mdh_review_legend", me)), mat)]
    ink = _emission("MDH review text", TEXT_COLOUR)
    size = 0.042 * hh
    last = heatscale.HEAT_TICKS_MM[-1]
    for tk in heatscale.HEAT_TICKS_MM:
        y = y0 + float(heatscale.heat_bar_position(tk)) / span * h
        t = _text("mdh_review_legend_tick", coll, f"\u2265 {tk:g}" if tk == last else f"{tk:g}", size, ink, "RIGHT")
        t.location = (x0 - 0.25 * w, y - 0.35 * size, z)
        items.append((t, None))
        items.append((_link(coll, bpy.data.objects.new("mdh_review_legend_mark", _quad_mesh(
            "mdh_review_legend_mark", x0 - 0.15 * w, y - 0.004 * hh, x0, y + 0.004 * hh, z))), ink))
    t = _text("mdh_review_legend_title", coll, "distance\nto car\n(mm)", size, ink, "CENTER")
    t.location = (x0 + 0.5 * w, y0 + h + 3.4 * size, z)
    items.append((t, None))
    _to_hud(coll, cam, items)


def _title(sc, coll, cam, case, body, series, shots, cam_id, size_wh):
    """Top-left: the case and body, then per frame the time, the closest part and the shot."""
    hw, hh = _hud_size(size_wh)
    x, y = -hw + 0.025 * 2 * hw, hh - 0.07 * 2 * hh
    z = -HUD_DEPTH_MM
    ink = _emission("MDH review text", TEXT_COLOUR)
    grey = _emission("MDH review caption", (0.62, 0.63, 0.66, 1.0))
    red = _emission("MDH review min tag", (0.95, 0.25, 0.2, 1.0))
    name = Path(case.path).parent.name
    t1 = _text("mdh_review_head_title", coll, f"{name}: {body} to the car parts", 0.068 * hh, ink)
    t1.location = (x, y, z)
    t2 = _text("mdh_review_now", coll, "", 0.05 * hh, ink)
    t2.location = (x, y - 0.1 * hh, z)
    t3 = _text("mdh_review_caption", coll, "", 0.04 * hh, grey)
    t3.location = (x, y - 0.18 * hh, z)
    t4 = _text("mdh_review_min_tag", coll, "", 0.05 * hh, red)
    t4.location = (x, y - 0.27 * hh, z)
    t3["mdh_captions"] = "\n".join(review_data.shot_caption(sh, case.fps, cam_id) for sh in shots.shot)
    # bottom right: what is not drawn (mdh measures only the case's objects: no airbag, no belt)
    t5 = _text("mdh_review_not_drawn", coll, NOT_DRAWN_NOTE, 0.036 * hh, grey, "RIGHT")
    t5.location = (hw - 0.025 * 2 * hw, -hh + 0.05 * 2 * hh, z)
    _to_hud(coll, cam, [(t1, None), (t2, None), (t3, None), (t4, None), (t5, None)])


# ----------------------------------------------------------------------------- per-frame update
def _heat(scene):
    path = scene.get("mdh_review_vd")
    if path is None:
        return None
    vd = _HEAT_CACHE.get(path)
    if vd is None and Path(path).is_file():
        vd = _HEAT_CACHE[path] = vertex_distance.read_vertex_distances(path)
    return vd


def case_frame_of(scene, frame):
    cf = scene["mdh_review_case_frames"]
    return int(cf[min(max(int(frame), 0), len(cf) - 1)])


def update_review(scene):
    """Heat colours of the head, distance text and its place, the graph's current value."""
    if "mdh_review" not in scene:
        return
    j = min(max(scene.frame_current, 0), len(scene["mdh_review_case_frames"]) - 1)
    f = case_frame_of(scene, j)
    head = bpy.data.objects.get(scene["mdh_review_head"])
    vd = _heat(scene)
    if head is not None and vd is not None:
        values = vd.at_frame(f)
        attr = head.data.color_attributes.get(HEAT_ATTRIBUTE)
        if attr is not None:
            rgba = review_data.heat_colours_linear(values if values is not None else np.full(len(head.data.vertices),
                                                                                             np.nan))
            attr.data.foreach_set("color", rgba.ravel())
            head.data.update()
    label = bpy.data.objects.get("mdh_review_label")
    cam = scene.camera
    if label is not None and cam is not None:
        d = float(label["mdh_dist_mm"][j])
        label.data.body = f"{d:.1f} mm" if d >= 0 else ""
        # the text lives in the camera's view plane (parented to it, in front of everything) at the
        # projection of the closest points, a little up and right of them
        at = np.asarray(label["mdh_at"][j], float)
        M = _camera_matrix_at(cam, j)
        p = M[:3, :3].T @ (at - M[:3, 3])  # Blender camera frame: looks down -z
        hw, hh = label["mdh_hud"]
        c = M[:3, :3].T @ (np.asarray(label["mdh_head_c"][j], float) - M[:3, 3])
        if p[2] < -1e-6 and c[2] < -1e-6:
            x, y = p[0] * HUD_DEPTH_MM / -p[2], p[1] * HUD_DEPTH_MM / -p[2]
            cx, cy = c[0] * HUD_DEPTH_MM / -c[2], c[1] * HUD_DEPTH_MM / -c[2]
            # beside the middle of the line, on its upper side (the line runs from the head's side
            # of the image through the midpoint: the head-centre-to-midpoint direction), so the
            # text covers neither the heat map nor the part at the line's far end
            u = np.array([x - cx, y - cy])
            u = u / np.linalg.norm(u) if np.linalg.norm(u) > 1e-9 else np.array([1.0, 0.0])
            n = np.array([-u[1], u[0]])
            n = n if n[1] >= 0 else -n
            gap = 0.035 * hw
            size = label.data.size
            right = n[0] < 0 if abs(n[0]) > 0.5 else cx > x  # the text runs away from the head
            label.data.align_x = "RIGHT" if right else "LEFT"
            lx, ly = x + gap * n[0], y + gap * n[1] + 0.1 * size
            label.location = (float(np.clip(lx, -0.95 * hw, 0.95 * hw)), float(np.clip(ly, -0.9 * hh, 0.9 * hh)),
                              -HUD_DEPTH_MM)
            _fit_plate(label, right)
        else:
            label.data.body = ""
            _fit_plate(label, False)
    f_min = scene.get("mdh_min_frame")
    t_ms = scene["mdh_first_frame_time_ms"] + f * 1000.0 / scene["mdh_fps"]
    now = bpy.data.objects.get("mdh_review_now")
    if now is not None:
        d = float(label["mdh_dist_mm"][j]) if label is not None else -1.0
        part = label["mdh_obj"].split("\n")[j] if label is not None else ""
        now.data.body = f"t = {t_ms:.1f} ms   closest: {part.replace('_', ' ')} {d:.1f} mm" if d >= 0 else \
            f"t = {t_ms:.1f} ms"
    cap = bpy.data.objects.get("mdh_review_caption")
    if cap is not None:
        lines = cap["mdh_captions"].split("\n")
        cap.data.body = lines[min(j, len(lines) - 1)]
    tag = bpy.data.objects.get("mdh_review_min_tag")
    if tag is not None:
        tag.data.body = "minimum of the test" if f == f_min else ""


def _fit_plate(label, right):
    """Scale the label's white plate to its text (width estimated from the characters)."""
    plate = next((c for c in label.children if c.name.startswith("mdh_review_label_plate")), None)
    if plate is None:
        return
    size = label.data.size
    n = len(label.data.body)
    if n == 0:
        plate.scale = (1e-6, 1e-6, 1.0)
        return
    w, pad = 0.58 * size * n, 0.25 * size
    plate.scale = (w + 2 * pad, size + 1.1 * pad, 1.0)
    plate.location = ((-w if right else 0.0) - pad, -0.32 * size - 0.5 * pad, -0.05)


@persistent
def on_frame_change(scene, depsgraph=None):
    """Handler (registered by the add-on): refresh the review scene for the new frame."""
    update_review(scene)


# ----------------------------------------------------------------------------- render
def render_review(scene, out, engine="CYCLES", samples=16):
    """Render the review scene to ``out`` (``*.mp4`` or a folder of PNG frames), atomically.

    Returns
    -------
    Path
    """
    out = Path(out)
    mdh_scene.configure_engine(scene, engine, samples)
    if engine == "CYCLES":
        scene.cycles.use_denoising = True
        scene.cycles.use_adaptive_sampling = True
        scene.cycles.max_bounces = 4
    if engine == "WORKBENCH":
        sh = scene.display.shading
        sh.light, sh.color_type = "STUDIO", "VERTEX"
        sh.show_shadows = False  # its hard shadow edges cut across the heat map
    r = scene.render
    r.film_transparent = False
    r.use_compositing = False
    fmt = "MP4" if out.suffix.lower() == ".mp4" else "PNG"
    # rendering only (the scene is built before)
    scene["mdh_render_s"] = mdh_scene.render_to(scene, out, fmt, "review_")
    return out
