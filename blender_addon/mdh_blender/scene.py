"""bpy layer: builds the MDH scene from :mod:`.data` arrays. Thin: bpy <-> numpy only.

Blender conventions used (works in Blender 4.2 LTS to 5.0):

* World frame = ``car``; one Blender unit = 1 mm (``unit_settings.scale_length = 0.001``,
  ``length_unit = 'MILLIMETERS'``), so file coordinates go into Blender unchanged.
* Scene frame number = the contract's frame number (from 0); ``render.fps / fps_base`` = case fps.
* Poses are keyframed on every frame that has one, LINEAR between frames, quaternions
  sign-continuous; frames without a pose hide the head (``hide_render``/``hide_viewport`` keyed
  CONSTANT) and set its custom property ``mdh_pose_valid`` to 0.
* Camera intrinsics via :func:`mdh_core.geometry.blender_camera.blender_camera_params`, matrix_world via
  :func:`mdh_core.geometry.blender_camera.blender_matrix_world` (``T_car_from_cam @ diag(1, -1, -1, 1)``).
"""

from __future__ import annotations

import math
import os
import re
import shutil
import tempfile
from pathlib import Path

import bpy
import numpy as np
from bpy.app.handlers import persistent

from . import data
from ._deps import MdhInputError, blender_camera

COLL_ROOT = "MDH"
COLL_CAR = "MDH car"
COLL_BODIES = "MDH bodies"
COLL_CAMERAS = "MDH cameras"
COLL_DISTANCE = "MDH distance"

#: Radius of the closest-point line (mm) and of its end-point spheres (mm).
LINE_RADIUS_MM = 1.5
END_SPHERE_RADIUS_MM = 4.0
#: Camera clipping range (mm): the head is 0.5-5 m from a crash-test camera.
CLIP_START_MM = 10.0
CLIP_END_MM = 100000.0
#: Distance label: depth in front of the camera (mm), text height as a fraction of the image
#: height (at least LABEL_MIN_HEIGHT_PX) and its top-left margin in text heights.
LABEL_DEPTH_MM = 200.0
LABEL_HEIGHT_FRACTION = 1.0 / 36.0
LABEL_MIN_HEIGHT_PX = 10.0
LABEL_MARGIN = 0.6
HEAD_COLOUR = (0.95, 0.55, 0.15, 1.0)
LINE_COLOUR = (1.0, 0.05, 0.05, 1.0)

MOVIE_SUFFIXES = (".avi", ".mp4", ".mov", ".mkv", ".mpg", ".mpeg", ".webm")
IMAGE_SUFFIXES = (".png", ".tif", ".tiff", ".jpg", ".jpeg", ".bmp", ".exr")

_INTERP = {"CONSTANT": 0, "LINEAR": 1}


# ----------------------------------------------------------------------------- collections
def _collection(scene, name, parent=None):
    coll = bpy.data.collections.get(name)
    if coll is None:
        coll = bpy.data.collections.new(name)
    parent = parent or scene.collection
    if coll.name not in parent.children:
        parent.children.link(coll)
    return coll


def _remove_datablock(datablock):
    for kind, store in ((bpy.types.Mesh, bpy.data.meshes), (bpy.types.Camera, bpy.data.cameras),
                        (bpy.types.Curve, bpy.data.curves), (bpy.types.Light, bpy.data.lights)):
        if isinstance(datablock, kind):
            store.remove(datablock)
            return


def clear_collection(name, remove=False):
    """Delete the objects (and their now unused data) of collection ``name``."""
    coll = bpy.data.collections.get(name)
    if coll is None:
        return
    for ob in list(coll.objects):
        datablock = ob.data
        bpy.data.objects.remove(ob, do_unlink=True)
        if datablock is not None and datablock.users == 0:
            _remove_datablock(datablock)
    if remove:
        bpy.data.collections.remove(coll)


def clear_markers(scene):
    for m in [m for m in scene.timeline_markers if m.name.startswith("MDH")]:
        scene.timeline_markers.remove(m)


def clear_mdh(scene):
    """Remove everything a previous import created (objects, their data, markers)."""
    for name in (COLL_CAR, COLL_BODIES, COLL_CAMERAS, COLL_DISTANCE, COLL_ROOT):
        clear_collection(name, remove=True)
    clear_markers(scene)
    for act in [a for a in bpy.data.actions if a.name.startswith("MDH") and a.users == 0]:
        bpy.data.actions.remove(act)


# ----------------------------------------------------------------------------- scene
def setup_scene(scene, case, frame_start, frame_end):
    """Units (1 BU = 1 mm), fps from the case, frame range, case metadata on the scene."""
    us = scene.unit_settings
    us.system = "METRIC"
    us.scale_length = 0.001
    us.length_unit = "MILLIMETERS"
    scene.render.fps, scene.render.fps_base = data.scene_fps(case.fps)
    scene.frame_start, scene.frame_end = int(frame_start), int(frame_end)
    scene.frame_current = int(frame_start)
    scene["mdh_case"] = str(case.path)
    scene["mdh_fps"] = float(case.fps)
    scene["mdh_first_frame_time_ms"] = float(case.first_frame_time_ms)
    for screen in bpy.data.screens:  # viewport clipping in mm (only when there is a UI)
        for area in screen.areas:
            for space in area.spaces:
                if space.type == "VIEW_3D":
                    space.clip_start, space.clip_end = 1.0, CLIP_END_MM


def _material(name, colour, emission=False):
    mat = bpy.data.materials.get(name) or bpy.data.materials.new(name)
    mat.diffuse_color = colour  # Workbench / viewport solid colour
    if mat.node_tree is None:  # Blender < 5.0 (5.0 deprecates use_nodes: always on)
        mat.use_nodes = True
    nt = mat.node_tree
    nt.nodes.clear()
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    if emission:
        sh = nt.nodes.new("ShaderNodeEmission")
        sh.inputs["Strength"].default_value = 1.0
        sh.inputs["Color"].default_value = colour
        if hasattr(mat, "cycles") and hasattr(mat.cycles, "emission_sampling"):
            mat.cycles.emission_sampling = "NONE"
    else:
        sh = nt.nodes.new("ShaderNodeBsdfPrincipled")
        sh.inputs["Base Color"].default_value = colour
        sh.inputs["Roughness"].default_value = 0.6
    nt.links.new(sh.outputs[0], out.inputs["Surface"])
    return mat


def import_mesh(path, name, coll):
    """Import a PLY/STL/OBJ mesh unchanged (mm, no axis conversion) as object ``name``."""
    path = Path(path)
    suffix = path.suffix.lower()
    ops = {".ply": bpy.ops.wm.ply_import, ".stl": bpy.ops.wm.stl_import, ".obj": bpy.ops.wm.obj_import}
    if suffix not in ops:
        raise MdhInputError(f"{path}: unsupported mesh format {suffix!r} (use .ply, .stl or .obj)")
    before = set(bpy.data.objects)
    kwargs = {"filepath": str(path), "forward_axis": "Y", "up_axis": "Z", "global_scale": 1.0}
    if suffix != ".obj":
        kwargs["use_scene_unit"] = False
    ops[suffix](**kwargs)
    new = [ob for ob in bpy.data.objects if ob not in before and ob.type == "MESH"]
    if len(new) != 1:
        raise MdhInputError(f"{path}: expected one mesh object, the importer made {len(new)}")
    ob = new[0]
    for c in list(ob.users_collection):
        c.objects.unlink(ob)
    coll.objects.link(ob)
    ob.name = ob.data.name = name
    ob.matrix_world.identity()
    return ob


def import_meshes(scene, case):
    """Head/body meshes (body frame) and car-part meshes (car frame) -> objects, mm.

    Returns
    -------
    bodies, objects : dict name -> bpy.types.Object
    """
    root = _collection(scene, COLL_ROOT)
    c_car, c_bodies = _collection(scene, COLL_CAR, root), _collection(scene, COLL_BODIES, root)
    bodies, objects = {}, {}
    body_mat = _material("MDH head", HEAD_COLOUR)
    for name, body in case.bodies.items():
        if body.mesh is None:
            continue
        ob = import_mesh(body.mesh, f"mdh_{name}", c_bodies)
        ob.data.materials.clear()
        ob.data.materials.append(body_mat)
        ob["mdh_body"] = name
        bodies[name] = ob
    car_mat = _material("MDH car part", (0.55, 0.6, 0.65, 1.0))
    for name, part in case.objects.items():
        ob = import_mesh(part.mesh, f"mdh_obj_{name}", c_car)
        ob.data.materials.clear()
        ob.data.materials.append(car_mat)
        ob["mdh_object"] = name
        ob.is_holdout = True  # Cycles/EEVEE: the car part hides the head, the video shows through
        objects[name] = ob
    return bodies, objects


# ----------------------------------------------------------------------------- keyframes
def _action(id_data, name):
    ad = id_data.animation_data or id_data.animation_data_create()
    if ad.action is None:
        ad.action = bpy.data.actions.new(name)
    return ad.action


def _fcurve(action, id_data, path, index=0):
    """Get or create an F-curve (slotted actions in 4.4+; ``action.fcurves`` before)."""
    if hasattr(action, "fcurve_ensure_for_datablock"):
        return action.fcurve_ensure_for_datablock(id_data, path, index=index)
    fc = action.fcurves.find(path, index=index)
    return fc or action.fcurves.new(path, index=index)


def set_keys(id_data, path, frames, values, interpolation="LINEAR", action_name=None):
    """Replace the keyframes of ``id_data.path`` by ``values`` at ``frames``.

    Parameters
    ----------
    id_data : bpy.types.ID
    path : str
        RNA path, e.g. ``"location"``.
    frames : array-like of int, shape (F,)
    values : array-like, shape (F,) or (F, C)
        One column per array index of the property.
    interpolation : {"LINEAR", "CONSTANT"}
    """
    frames = np.asarray(frames, dtype=np.float64)
    values = np.asarray(values, dtype=np.float64)
    values = values[:, None] if values.ndim == 1 else values
    action = _action(id_data, action_name or f"MDH {id_data.name}")
    for i in range(values.shape[1]):
        fc = _fcurve(action, id_data, path, i)
        kp = fc.keyframe_points
        kp.clear()
        kp.add(len(frames))
        co = np.empty(2 * len(frames), dtype=np.float32)
        co[0::2], co[1::2] = frames, values[:, i]
        kp.foreach_set("co", co)
        kp.foreach_set("handle_left", co)
        kp.foreach_set("handle_right", co)
        kp.foreach_set("interpolation", np.full(len(frames), _INTERP[interpolation], dtype=np.int32))
        fc.update()


def animate_rigid(ob, frames, T_world_from_local, action_name=None):
    """Keyframe ``ob``'s location (mm) and quaternion so that ``matrix_world == T`` at ``frames``."""
    loc, quat = data.loc_quat_from_T(T_world_from_local)
    ob.rotation_mode = "QUATERNION"
    ob.scale = (1.0, 1.0, 1.0)
    ob.location, ob.rotation_quaternion = loc[0], quat[0]
    set_keys(ob, "location", frames, loc, action_name=action_name)
    set_keys(ob, "rotation_quaternion", frames, quat, action_name=action_name)


def animate_visibility(ob, frame_start, valid):
    """Hide ``ob`` (render and viewport) in frames where ``valid`` is False (CONSTANT keys)."""
    frames = np.arange(frame_start, frame_start + len(valid))
    hidden = (~np.asarray(valid, dtype=bool)).astype(float)
    ob["mdh_pose_valid"] = 1.0
    set_keys(ob, "hide_render", frames, hidden, "CONSTANT")
    set_keys(ob, "hide_viewport", frames, hidden, "CONSTANT")
    set_keys(ob, '["mdh_pose_valid"]', frames, 1.0 - hidden, "CONSTANT")


def animate_head(scene, ob, series):
    """Keyframe ``T_car_from_<body>`` on every frame of ``series``; hide frames without a pose.

    Returns
    -------
    n_missing : int
        Frames in the scene range without a pose (the head is hidden there).
    """
    animate_rigid(ob, series.frame, series.T_car_from_body)
    valid = data.frame_coverage(series.frame, scene.frame_start, scene.frame_end)
    animate_visibility(ob, scene.frame_start, valid)
    return int((~valid).sum())


# ----------------------------------------------------------------------------- cameras
def find_image_sequence(folder):
    """First image of a folder of frames, sorted by the integer at the end of the name."""
    folder = Path(folder)
    imgs = [p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES]
    numbered = [(int(m.group(1)), p) for p in imgs if (m := re.search(r"(\d+)$", p.stem))]
    if not numbered:
        raise MdhInputError(f"{folder}: no numbered images (e.g. frame_000000.png) for the video background")
    return min(numbered)[1]


def load_video_clip(video, frame_shift=0):
    """A MovieClip of the case's video whose first image shows at scene frame ``frame_shift``, or None.

    Scene frames are case frames; a camera's video frame ``f`` is case frame ``f + frame_shift``
    (its ``time_offset_ms``, :mod:`mdh_core.io.timing`).

    Image folders and AVI/MP4/MOV/MKV load directly; Phantom .cine and Photron .mraw cannot be
    read by Blender (convert them to an image folder first, e.g. with ``mdh blender``).
    """
    if video is None or not Path(video).exists():
        return None
    video = Path(video)
    if video.is_dir():
        first = find_image_sequence(video)
    elif video.suffix.lower() in MOVIE_SUFFIXES:
        first = video
    else:
        return None
    clip = bpy.data.movieclips.load(str(first), check_existing=frame_shift == 0)
    clip.frame_start = int(frame_shift)  # video frame 0 = case frame frame_shift = scene frame
    clip.frame_offset = 0
    return clip


def make_cameras(scene, case, results):
    """One Blender camera per case camera: exact OpenCV intrinsics, per-frame pose, video.

    The pose is ``T_car_from_cam`` from ``cameras.csv`` on every frame it has, else the static
    ``T_car_from_cam`` of the calibration file; a camera with neither is skipped.

    Returns
    -------
    cams : dict id -> bpy.types.Object
    skipped : list of str
    """
    coll = _collection(scene, COLL_CAMERAS, _collection(scene, COLL_ROOT))
    cams, skipped = {}, []
    for cam_id, spec in case.cameras.items():
        cam = spec.calibration  # mdh_core.geometry.camera.Camera
        series = results.camera_poses.get(cam_id)
        if series is None and cam.T_car_from_cam is None:
            skipped.append(cam_id)
            continue
        params = blender_camera.blender_camera_params(cam.K, cam.image_size)
        cd = bpy.data.cameras.new(f"mdh_{cam_id}")
        cd.type = "PERSP"
        for key in ("sensor_fit", "sensor_width", "lens", "shift_x", "shift_y"):
            setattr(cd, key, params[key])
        cd.clip_start, cd.clip_end = CLIP_START_MM, CLIP_END_MM
        ob = bpy.data.objects.new(f"mdh_{cam_id}", cd)
        coll.objects.link(ob)
        ob["mdh_camera"] = cam_id
        ob["mdh_K"] = [float(v) for v in cam.K.ravel()]
        ob["mdh_image_size"] = [int(v) for v in cam.image_size]
        ob["mdh_dist"] = [float(v) for v in cam.dist]
        if series is not None:
            M = blender_camera.blender_matrix_world(series.T_car_from_body)
            animate_rigid(ob, series.frame, M)
        else:
            M = blender_camera.blender_matrix_world(cam.T_car_from_cam)
            loc, quat = data.loc_quat_from_T(M[None])
            ob.rotation_mode = "QUATERNION"
            ob.location, ob.rotation_quaternion = loc[0], quat[0]
        clip = load_video_clip(spec.video, getattr(spec, "frame_shift", 0))
        if clip is not None:
            bg = cd.background_images.new()
            bg.source = "MOVIE_CLIP"
            bg.clip = clip
            bg.alpha = 1.0
            cd.show_background_images = True
            ob["mdh_video_clip"] = clip.name
        cams[cam_id] = ob
    if cams and scene.camera is None:
        scene.camera = next(iter(cams.values()))
    return cams, skipped


def apply_camera_render_settings(scene, cam_ob):
    """Make ``cam_ob`` the scene camera and the render resolution / pixel aspect its own."""
    K = np.asarray(cam_ob["mdh_K"], dtype=float).reshape(3, 3)
    size = tuple(int(v) for v in cam_ob["mdh_image_size"])
    params = blender_camera.blender_camera_params(K, size)
    blender_camera.apply_blender_camera_params(params, cam_ob.data, scene.render)
    scene.camera = cam_ob
    label = bpy.data.objects.get("mdh_distance_label")
    if label is not None:
        place_label(label, cam_ob)


def case_cameras(scene):
    """Camera objects made by :func:`make_cameras`, by case camera id."""
    return {ob["mdh_camera"]: ob for ob in scene.objects if ob.type == "CAMERA" and "mdh_camera" in ob}


# ----------------------------------------------------------------------------- distance display
def _cylinder_mesh(name, segments=16):
    """Unit cylinder along +z from z = 0 to 1, radius 1 (scaled per frame)."""
    a = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    ring = np.column_stack([np.cos(a), np.sin(a)])
    verts = [(x, y, 0.0) for x, y in ring] + [(x, y, 1.0) for x, y in ring]
    faces = [(i, (i + 1) % segments, segments + (i + 1) % segments, segments + i) for i in range(segments)]
    faces += [tuple(range(segments - 1, -1, -1)), tuple(range(segments, 2 * segments))]
    me = bpy.data.meshes.new(name)
    me.from_pydata(verts, [], faces)
    me.update()
    return me


def _sphere_mesh(name, radius, n_u=16, n_v=8):
    me = bpy.data.meshes.new(name)
    verts = [(0.0, 0.0, radius)]
    for j in range(1, n_v):
        th = math.pi * j / n_v
        verts += [(radius * math.sin(th) * math.cos(2 * math.pi * i / n_u),
                   radius * math.sin(th) * math.sin(2 * math.pi * i / n_u), radius * math.cos(th)) for i in range(n_u)]
    verts.append((0.0, 0.0, -radius))
    faces = [(0, 1 + (i + 1) % n_u, 1 + i) for i in range(n_u)]
    for j in range(n_v - 2):
        r0, r1 = 1 + j * n_u, 1 + (j + 1) * n_u
        faces += [(r0 + i, r0 + (i + 1) % n_u, r1 + (i + 1) % n_u, r1 + i) for i in range(n_u)]
    last = len(verts) - 1
    r0 = 1 + (n_v - 2) * n_u
    faces += [(r0 + i, r0 + (i + 1) % n_u, last) for i in range(n_u)]
    me.from_pydata(verts, [], faces)
    me.update()
    return me


def quat_z_to(direction):
    """Quaternions (w, x, y, z) rotating +z onto unit ``direction`` (F, 3); (F, 4)."""
    d = np.asarray(direction, dtype=float)
    q = np.column_stack([1.0 + d[:, 2], -d[:, 1], d[:, 0], np.zeros(len(d))])
    flip = q[:, 0] < 1e-9  # direction ~ -z: half turn about x
    q[flip] = (0.0, 1.0, 0.0, 0.0)
    return data.continuous_quats(q / np.linalg.norm(q, axis=1, keepdims=True))


def make_distance_display(scene, series, case):
    """Animated closest-point line, end spheres, label text and a marker at the minimum.

    Parameters
    ----------
    series : data.DistanceSeries
        Closest object per frame (car frame, mm).

    Returns
    -------
    i_min : int
        Index into ``series`` of the minimum distance.
    """
    coll = _collection(scene, COLL_DISTANCE, _collection(scene, COLL_ROOT))
    mat = _material("MDH distance", LINE_COLOUR, emission=True)
    line = bpy.data.objects.new("mdh_distance_line", _cylinder_mesh("mdh_distance_line"))
    coll.objects.link(line)
    line.data.materials.append(mat)
    p0, p1 = series.body_xyz_mm, series.object_xyz_mm
    v = p1 - p0
    length = np.linalg.norm(v, axis=1)
    unit = np.where(length[:, None] > 1e-9, v / np.maximum(length, 1e-12)[:, None], (0.0, 0.0, 1.0))
    line.rotation_mode = "QUATERNION"
    set_keys(line, "location", series.frame, p0)
    set_keys(line, "rotation_quaternion", series.frame, quat_z_to(unit))
    scale = np.column_stack([np.full(len(length), LINE_RADIUS_MM), np.full(len(length), LINE_RADIUS_MM),
                             np.maximum(length, 1e-3)])
    set_keys(line, "scale", series.frame, scale)
    valid = data.frame_coverage(series.frame, scene.frame_start, scene.frame_end)
    ends = []
    for tag, pts in (("body", p0), ("object", p1)):
        ob = bpy.data.objects.new(f"mdh_distance_{tag}_point", _sphere_mesh(f"mdh_distance_{tag}_point", END_SPHERE_RADIUS_MM))
        coll.objects.link(ob)
        ob.data.materials.append(mat)
        set_keys(ob, "location", series.frame, pts)
        ends.append(ob)
    for ob in [line, *ends]:
        set_keys(ob, "hide_render", np.arange(scene.frame_start, scene.frame_end + 1), (~valid).astype(float), "CONSTANT")

    txt = bpy.data.curves.new("mdh_distance_label", "FONT")
    label = bpy.data.objects.new("mdh_distance_label", txt)
    coll.objects.link(label)
    label.data.materials.append(_material("MDH label", (1.0, 1.0, 1.0, 1.0), emission=True))
    label["mdh_label_frames"] = [int(f) for f in series.frame]
    label["mdh_label_dist_mm"] = [float(d) for d in series.distance_mm]
    label["mdh_label_objects"] = "\n".join(series.object)
    i_min = series.argmin()
    f_min, d_min = int(series.frame[i_min]), float(series.distance_mm[i_min])
    t_min = float(case.time_ms(f_min))
    scene.timeline_markers.new(f"MDH min {d_min:.1f} mm at {t_min:.2f} ms", frame=f_min)
    scene["mdh_min_frame"], scene["mdh_min_distance_mm"] = f_min, d_min
    cam = scene.camera
    if cam is not None and "mdh_K" in cam:
        place_label(label, cam)
    update_labels(scene)
    return i_min


def place_label(label, cam_ob):
    """Parent the label to ``cam_ob`` at the image's top-left corner (size relative to the image)."""
    K = np.asarray(cam_ob["mdh_K"], dtype=float).reshape(3, 3)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    height_px = max(LABEL_MIN_HEIGHT_PX, LABEL_HEIGHT_FRACTION * float(cam_ob["mdh_image_size"][1]))
    z = LABEL_DEPTH_MM
    u, v = LABEL_MARGIN * height_px, (1.0 + LABEL_MARGIN) * height_px  # baseline of the first line
    label.parent = cam_ob
    label.matrix_parent_inverse.identity()
    # Blender camera frame: x right, y up, looking down -z (OpenCV: y down, z forward)
    label.location = ((u - cx) / fx * z, -(v - cy) / fy * z, -z)
    label.rotation_euler = (0.0, 0.0, 0.0)
    label.scale = (1.0, 1.0, 1.0)
    label.data.size = height_px / fy * z


def label_text(scene, ob, frame):
    """The label of ``frame``: distance to the closest object (mm) and time (ms)."""
    t_ms = scene.get("mdh_first_frame_time_ms", 0.0) + frame * 1000.0 / scene.get("mdh_fps", 1000.0)
    frames = np.asarray(ob["mdh_label_frames"], dtype=np.int64)
    i = int(np.searchsorted(frames, frame))
    no_pose = frame in set(ob.get("mdh_no_pose_frames", []))
    if i < len(frames) and frames[i] == frame and not no_pose:
        name = ob["mdh_label_objects"].split("\n")[i]
        return f"d = {ob['mdh_label_dist_mm'][i]:.1f} mm ({name})\nt = {t_ms:.2f} ms, frame {frame}"
    return f"no {'pose' if no_pose else 'distance'}\nt = {t_ms:.2f} ms, frame {frame}"


def update_labels(scene):
    for ob in scene.objects:
        if ob.type == "FONT" and "mdh_label_frames" in ob:
            ob.data.body = label_text(scene, ob, scene.frame_current)


@persistent
def on_frame_change(scene, depsgraph=None):
    """Handler (registered by the add-on): refresh the distance label text."""
    update_labels(scene)


# ----------------------------------------------------------------------------- lights, render
def ensure_light(scene):
    """A sun along car +z (down) and a grey world, so the head is shaded but readable."""
    coll = _collection(scene, COLL_ROOT)
    if bpy.data.objects.get("mdh_sun") is None:
        sun = bpy.data.objects.new("mdh_sun", bpy.data.lights.new("mdh_sun", "SUN"))
        sun.data.energy = 3.0
        sun.rotation_euler = (math.radians(200.0), math.radians(20.0), 0.0)
        coll.objects.link(sun)
    if scene.world is None:
        scene.world = bpy.data.worlds.new("MDH world")
    scene.world.color = (0.35, 0.35, 0.35)
    if scene.world.node_tree is None:  # Blender < 5.0
        scene.world.use_nodes = True
    bg = scene.world.node_tree.nodes.get("Background")
    if bg is not None:
        bg.inputs["Color"].default_value = (0.35, 0.35, 0.35, 1.0)
        bg.inputs["Strength"].default_value = 1.0


def _compositor(scene):
    """An empty compositor tree and the socket that receives the final image (4.2 and 5.0)."""
    if hasattr(scene, "compositing_node_group"):  # Blender 5.0: node group with an output
        tree = bpy.data.node_groups.get("MDH overlay")
        if tree is not None:
            bpy.data.node_groups.remove(tree)
        tree = bpy.data.node_groups.new("MDH overlay", "CompositorNodeTree")
        tree.interface.new_socket("Image", in_out="OUTPUT", socket_type="NodeSocketColor")
        out = tree.nodes.new("NodeGroupOutput")
        scene.compositing_node_group = tree
        return tree, out.inputs[0]
    scene.use_nodes = True  # Blender 4.x
    tree = scene.node_tree
    tree.nodes.clear()
    out = tree.nodes.new("CompositorNodeComposite")
    return tree, out.inputs["Image"]


def _alpha_over_inputs(node):
    if "Background" in node.inputs:  # 5.0
        return node.inputs["Background"], node.inputs["Foreground"], node.inputs["Factor"]
    return node.inputs[1], node.inputs[2], node.inputs[0]


def distortion_uv_image(cam_ob):
    """Float image holding :func:`data.distortion_uv_map` of the camera (made once per camera)."""
    name = f"MDH distortion {cam_ob['mdh_camera']}"
    w, h = (int(v) for v in cam_ob["mdh_image_size"])
    img = bpy.data.images.get(name)
    if img is None or tuple(img.size) != (w, h):
        if img is not None:
            bpy.data.images.remove(img)
        img = bpy.data.images.new(name, w, h, alpha=True, float_buffer=True)
        img.colorspace_settings.name = "Non-Color"
    uv = data.distortion_uv_map(np.asarray(cam_ob["mdh_K"]).reshape(3, 3), cam_ob["mdh_dist"], (w, h))
    px = np.zeros((h, w, 4), dtype=np.float32)
    px[..., :2] = uv
    px[..., 2] = np.all(uv >= 0.0, axis=2)  # Map UV reads the third channel as the UV's alpha
    px[..., 3] = 1.0
    img.pixels.foreach_set(px.ravel())
    img.update()
    return img


def setup_overlay_compositor(scene, clip, opacity, uv_image=None):
    """Render layer alpha-over the camera's video clip (or the bare render without video).

    With ``uv_image`` (:func:`distortion_uv_image`) the pinhole render is resampled into the
    distorted camera image (compositor Map UV) before it is laid over the video. Blender's own
    Movie Distortion node is not used: in Blender 5.0 it shifts its output by a whole pixel
    depending on the principal point (measured), and it knows only k1-k3, p1, p2.
    """
    tree, out_socket = _compositor(scene)
    rl = tree.nodes.new("CompositorNodeRLayers")
    rl.scene = scene
    fg_socket = rl.outputs["Image"]
    if uv_image is not None:  # lens distortion: resample the pinhole render (Map UV, bilinear)
        uvn = tree.nodes.new("CompositorNodeImage")
        uvn.image = uv_image
        mu = tree.nodes.new("CompositorNodeMapUV")
        if "Interpolation" in mu.inputs:  # 5.0
            mu.inputs["Interpolation"].default_value = "Bilinear"
        tree.links.new(fg_socket, mu.inputs["Image"])
        tree.links.new(uvn.outputs["Image"], mu.inputs["UV"])
        fg_socket = mu.outputs["Image"]
    if clip is None:
        tree.links.new(fg_socket, out_socket)
        return tree
    mc = tree.nodes.new("CompositorNodeMovieClip")
    mc.clip = clip
    ao = tree.nodes.new("CompositorNodeAlphaOver")
    bg, fg, fac = _alpha_over_inputs(ao)
    fac.default_value = float(opacity)
    tree.links.new(mc.outputs["Image"], bg)
    tree.links.new(fg_socket, fg)
    tree.links.new(ao.outputs["Image"], out_socket)
    return tree


def configure_engine(scene, engine, samples):
    """Render engine and samples. Holdouts need CYCLES or EEVEE; WORKBENCH ignores them."""
    names = {"CYCLES": ("CYCLES",), "EEVEE": ("BLENDER_EEVEE", "BLENDER_EEVEE_NEXT"),  # 5.0, 4.2-4.x
             "WORKBENCH": ("BLENDER_WORKBENCH",)}
    for name in names[engine]:
        try:
            scene.render.engine = name
            break
        except TypeError:  # not an engine of this Blender version
            continue
    if engine == "CYCLES":
        scene.cycles.device = "CPU"
        scene.cycles.samples = int(samples)
        scene.cycles.use_denoising = False
        scene.cycles.use_adaptive_sampling = False
    elif engine == "EEVEE":
        scene.eevee.taa_render_samples = int(samples)
    else:
        # each AA sample is a full pass (seconds a frame on software OpenGL); FXAA is one cheap filter
        scene.display.render_aa = "8" if samples >= 8 else "5" if samples >= 5 else "FXAA" if samples >= 2 else "OFF"
        scene.display.shading.light = "STUDIO"
        scene.display.shading.color_type = "MATERIAL"


def configure_output(scene, out_path, file_format):
    """Render output: ``'MP4'`` (H.264 in an MPEG-4 container) or ``'PNG'`` (RGB 8 bit)."""
    r = scene.render
    settings = r.image_settings
    if file_format == "MP4":
        if hasattr(settings, "media_type"):  # 5.0
            settings.media_type = "VIDEO"
        settings.file_format = "FFMPEG"
        r.ffmpeg.format = "MPEG4"
        r.ffmpeg.codec = "H264"
        r.ffmpeg.constant_rate_factor = "HIGH"
        r.ffmpeg.audio_codec = "NONE"
    else:
        if hasattr(settings, "media_type"):
            settings.media_type = "IMAGE"
        settings.file_format = "PNG"
        settings.color_mode = "RGB"
        settings.color_depth = "8"
    r.filepath = str(out_path)
    r.use_file_extension = True


def render_overlay(scene, cam_ob, out, file_format="MP4", engine="CYCLES", samples=8, opacity=0.8,
                   frame_start=None, frame_end=None):
    """Render the head (and distance display) over the camera's video, written atomically.

    Parameters
    ----------
    out : path-like
        MP4: the movie file. PNG: a folder that receives ``frame_<n>.png`` (n = contract frame).
    frame_start, frame_end : int, optional
        Inclusive; default the scene's range.

    Returns
    -------
    Path
        ``out``.
    """
    out = Path(out)
    apply_camera_render_settings(scene, cam_ob)
    configure_engine(scene, engine, samples)
    r = scene.render
    r.film_transparent = True
    r.use_compositing = True
    r.use_lock_interface = True  # the label handler edits data while rendering
    scene.view_settings.view_transform = "Standard"  # the video's pixels stay unchanged
    scene.view_settings.look = "None"
    scene.view_settings.exposure, scene.view_settings.gamma = 0.0, 1.0
    clip = bpy.data.movieclips.get(cam_ob.get("mdh_video_clip", ""))
    dist = np.asarray(cam_ob["mdh_dist"], dtype=float)
    uv_image = distortion_uv_image(cam_ob) if np.any(dist != 0.0) else None
    setup_overlay_compositor(scene, clip, opacity, uv_image)
    old_range = scene.frame_start, scene.frame_end
    scene.frame_start = old_range[0] if frame_start is None else int(frame_start)
    scene.frame_end = old_range[1] if frame_end is None else int(frame_end)
    try:
        render_to(scene, out, file_format, "overlay_")
    finally:
        scene.frame_start, scene.frame_end = old_range
    return out


def render_to(scene, out, file_format, prefix):
    """Render ``scene``'s frame range to ``out`` atomically: an MP4 file, or a folder of PNG frames.

    Blender writes into a temporary folder beside ``out``; the movie (or the folder) replaces
    ``out`` only when the render has finished, so an interrupted render leaves no half output.

    Parameters
    ----------
    scene : bpy.types.Scene
    out : pathlib.Path
    file_format : {"MP4", "PNG"}
    prefix : str
        File name prefix of the movie Blender writes (``frame_######`` for PNG frames).

    Returns
    -------
    float
        Seconds spent rendering.
    """
    import time

    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        configure_output(scene, tmp / (prefix if file_format == "MP4" else "frame_######"), file_format)
        t0 = time.perf_counter()
        bpy.ops.render.render(animation=True, scene=scene.name)
        seconds = time.perf_counter() - t0
        if file_format == "MP4":
            movies = sorted(tmp.glob("*.mp4"))
            if len(movies) != 1:
                raise MdhInputError(f"{out}: Blender wrote {len(movies)} movie files, expected 1")
            os.replace(movies[0], out)
        else:
            if out.exists():
                shutil.rmtree(out) if out.is_dir() else out.unlink()
            os.replace(tmp, out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return seconds


# ----------------------------------------------------------------------------- one click
def _loaded(scene):
    """The case and results the scene was imported from (``mdh.import_case``)."""
    if "mdh_case" not in scene or "mdh_results" not in scene:
        raise MdhInputError("no MDH case in this scene: run Import case first")
    return data.load_case(scene["mdh_case"]), data.load_results(scene["mdh_results"])


def body_objects(scene):
    return {ob["mdh_body"]: ob for ob in scene.objects if "mdh_body" in ob}


def step_animate(scene, results):
    """Keyframe every body with poses; returns body -> number of frames without a pose."""
    bodies = body_objects(scene)
    missing = {}
    for name, series in results.poses.items():
        if name in bodies:
            ob = bodies[name]
            if ob.animation_data is not None:
                ob.animation_data_clear()
            missing[name] = animate_head(scene, ob, series)
    return missing


def step_cameras(scene, case, results):
    clear_collection(COLL_CAMERAS)
    return make_cameras(scene, case, results)


def step_distance(scene, case, results):
    """Closest-point display of the first body with distances; returns body -> (frame, mm)."""
    clear_collection(COLL_DISTANCE)
    clear_markers(scene)
    body = next((b for b in results.distances if b in body_objects(scene)), None)
    if body is None:
        return {}
    s = results.distances[body]
    i = make_distance_display(scene, s, case)
    cover = data.frame_coverage(results.poses[body].frame, scene.frame_start, scene.frame_end) \
        if body in results.poses else np.zeros(scene.frame_end - scene.frame_start + 1, bool)
    label = bpy.data.objects["mdh_distance_label"]
    label["mdh_no_pose_frames"] = [int(f) for f in np.flatnonzero(~cover) + scene.frame_start] or [-1]
    update_labels(scene)
    return {body: (int(s.frame[i]), float(s.distance_mm[i]))}


def reanimate(scene):
    case, results = _loaded(scene)
    return step_animate(scene, results)


def rebuild_cameras(scene):
    case, results = _loaded(scene)
    return step_cameras(scene, case, results)


def rebuild_distance(scene):
    case, results = _loaded(scene)
    if not results.distances:
        raise MdhInputError(f"{results.folder}: no distances.csv")
    return step_distance(scene, case, results)


def import_case(scene, case_path, results_dir, cameras=True, distances=True):
    """Everything: meshes, head animation, cameras with video, distance display, light.

    Returns
    -------
    summary : dict
        ``frames`` (start, end), ``bodies``, ``objects``, ``cameras``, ``skipped_cameras``,
        ``missing_pose_frames`` (body -> count), ``min_distance`` (body -> (frame, mm)).
    """
    case = data.load_case(case_path)
    results = data.load_results(results_dir)
    if not results.poses:
        raise MdhInputError(f"{results.folder / 'poses.csv'}: no poses")
    unknown = [b for b in results.poses if b not in case.bodies]
    if unknown:
        raise MdhInputError(f"{results.folder / 'poses.csv'}: body {unknown[0]!r} is not in the case {case.path}")
    all_frames = np.concatenate([s.frame for s in results.poses.values()])
    clear_mdh(scene)
    setup_scene(scene, case, int(all_frames.min()), int(all_frames.max()))
    scene["mdh_results"] = str(results.folder)
    bodies, objects = import_meshes(scene, case)
    missing = step_animate(scene, results)
    cams, skipped = make_cameras(scene, case, results) if cameras else ({}, [])
    mins = step_distance(scene, case, results) if distances and results.distances else {}
    ensure_light(scene)
    return {"frames": (scene.frame_start, scene.frame_end), "bodies": sorted(bodies), "objects": sorted(objects),
            "cameras": sorted(cams), "skipped_cameras": skipped, "missing_pose_frames": missing,
            "min_distance": mins}
