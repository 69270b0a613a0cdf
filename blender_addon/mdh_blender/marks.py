"""Tracked-target marks in the Blender overlay: the evidence of the software overlay, as objects.

Thin: the marks (what, where, which colour, per frame) come computed from mdh_core
(``mdh_core.show.marks.results_marks``: numpy arrays); this module only builds flat emissive
objects in front of the case camera and keyframes them. Per camera and target: a ring (tracked,
coloured by its residual class), a square (outlier), a dashed ring (lost, at the solution's
projection) and a cross (the solution's projection of a tracked target), each shown only in the
frames it applies to (CONSTANT keys of ``hide_render`` / ``hide_viewport``, location and colour).

Geometry: every mark is a mesh in pixel units (ring radius, line width as the software overlay's
``mdh_core.show.render.MARK_*``), parented to the camera at ``MARK_DEPTH_MM`` on the ray of its
undistorted image point and scaled by ``depth / f`` (px -> mm), so that the overlay's lens
distortion resampling puts its centre on the measured pixel.
"""

from __future__ import annotations

import bpy
import numpy as np

from . import scene as mdh_scene

#: Depth of the marks in front of the camera (mm): in front of the head, the car parts and the
#: distance label (``scene.LABEL_DEPTH_MM``), behind the clipping start.
MARK_DEPTH_MM = 100.0
#: Sizes in px of the video, as the software overlay (mdh_core.show.render.MARK_*).
RING_PX, LINE_PX, SQUARE_PX, CROSS_PX, CROSS_LINE_PX = 7.0, 2.0, 7.0, 4.0, 1.5
DASH_DEG, GAP_DEG = 20.0, 40.0
#: Colour of the cross at the solution's projection (RGB 0..1, cyan as in overlay.mp4).
CROSS_RGB = (0.0, 1.0, 1.0)
COLL_PREFIX = "MDH marks "


#: The black outline under the dashed rings and the crosses (as overlay.mp4 draws them): width in
#: px and its depth behind the coloured strip (mm, object-local: away from the camera).
OUTLINE_PX, OUTLINE_BEHIND_MM = 3.0, 0.05


def _arc_strip(r_in, r_out, a0, a1, segments, z=0.0):
    a = np.radians(np.linspace(a0, a1, segments + 1))
    verts = [(r * np.cos(t), r * np.sin(t), z) for t in a for r in (r_in, r_out)]
    faces = [(2 * i, 2 * i + 1, 2 * i + 3, 2 * i + 2) for i in range(segments)]
    return verts, faces


def _quad(x0, y0, x1, y1, z=0.0):
    return [(x0, y0, z), (x1, y0, z), (x1, y1, z), (x0, y1, z)], [(0, 1, 2, 3)]


def _mesh(name, parts, outline=()):
    """Mesh of ``parts`` (material slot 0: the object's colour) and ``outline`` (slot 1: black)."""
    verts, faces, slot = [], [], []
    for k, group in enumerate((parts, outline)):
        for v, f in group:
            off = len(verts)
            verts += v
            faces += [tuple(i + off for i in face) for face in f]
            slot += [k] * len(f)
    me = bpy.data.meshes.new(name)
    me.from_pydata(verts, [], faces)
    me.polygons.foreach_set("material_index", np.asarray(slot, dtype=np.int32))
    me.update()
    me.materials.append(marks_material())
    me.materials.append(mdh_scene._material("MDH mark outline", (0.0, 0.0, 0.0, 1.0), emission=True))
    return me


def shape_mesh(shape):
    """Mesh of a mark in px units (centre at the origin, in the xy plane), made once."""
    name = f"MDH mark {shape}"
    me = bpy.data.meshes.get(name)
    if me is not None:
        return me
    h, o, zb = LINE_PX / 2, OUTLINE_PX / 2, -OUTLINE_BEHIND_MM
    outline = []
    if shape == "ring":
        parts = [_arc_strip(RING_PX - h, RING_PX + h, 0.0, 360.0, 32)]
    elif shape == "dash":
        starts = np.arange(0.0, 360.0, DASH_DEG + GAP_DEG)
        parts = [_arc_strip(RING_PX - h, RING_PX + h, a, a + DASH_DEG, 4) for a in starts]
        outline = [_arc_strip(RING_PX - o, RING_PX + o, a, a + DASH_DEG, 4, zb) for a in starts]
    elif shape == "square":
        s = SQUARE_PX
        parts = [_quad(-s - h, -s - h, s + h, -s + h), _quad(-s - h, s - h, s + h, s + h),
                 _quad(-s - h, -s + h, -s + h, s - h), _quad(s - h, -s + h, s + h, s - h)]
    elif shape == "cross":
        c, w = CROSS_PX, CROSS_LINE_PX / 2
        parts = [_quad(-c, -w, c, w), _quad(-w, w, w, c), _quad(-w, -c, w, -w)]
        c, w = CROSS_PX + 0.5, OUTLINE_PX / 2
        outline = [_quad(-c, -w, c, w, zb), _quad(-w, -c, w, c, zb)]
    else:
        raise ValueError(shape)
    return _mesh(name, parts, outline)


def marks_material():
    """Emission shader whose colour is the object's colour (``ob.color``, keyframed), no shadows."""
    name = "MDH mark"
    mat = bpy.data.materials.get(name)
    if mat is not None:
        return mat
    mat = bpy.data.materials.new(name)
    if mat.node_tree is None:  # Blender < 5.0
        mat.use_nodes = True
    nt = mat.node_tree
    nt.nodes.clear()
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    info = nt.nodes.new("ShaderNodeObjectInfo")
    em = nt.nodes.new("ShaderNodeEmission")
    em.inputs["Strength"].default_value = 1.0
    nt.links.new(info.outputs["Color"], em.inputs["Color"])
    nt.links.new(em.outputs[0], out.inputs["Surface"])
    if hasattr(mat, "cycles") and hasattr(mat.cycles, "emission_sampling"):
        mat.cycles.emission_sampling = "NONE"
    return mat


def _linear(rgb_u8):
    """sRGB 0..255 -> scene-linear 0..1 (the overlay's Standard view transform maps it back)."""
    c = np.asarray(rgb_u8, float) / 255.0
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def clear_marks(scene):
    """Remove every camera's marks (objects and collections)."""
    for coll in [c for c in bpy.data.collections if c.name.startswith(COLL_PREFIX)]:
        mdh_scene.clear_collection(coll.name, remove=True)


def _keyframe_mark(ob, frames, loc, rgb, frame_start, n_frames):
    """Show ``ob`` at ``loc`` in ``rgb`` on ``frames`` (unique, sorted), hidden on the others."""
    valid = np.zeros(n_frames, bool)
    valid[frames - frame_start] = True
    idx = np.clip(np.searchsorted(frames, np.arange(frame_start, frame_start + n_frames)), 0, len(frames) - 1)
    all_frames = np.arange(frame_start, frame_start + n_frames)
    mdh_scene.set_keys(ob, "location", all_frames, loc[idx], "CONSTANT")
    if rgb is not None:
        col = np.column_stack([_linear(rgb[idx]), np.ones(n_frames)])
        mdh_scene.set_keys(ob, "color", all_frames, col, "CONSTANT")
    mdh_scene.animate_visibility(ob, frame_start, valid)


def make_target_marks(scene, cam_ob, marks, depth_mm=MARK_DEPTH_MM):
    """Build and keyframe the marks of one camera (replacing earlier ones).

    Parameters
    ----------
    scene : bpy.types.Scene
    cam_ob : bpy.types.Object
        A camera made by ``scene.make_cameras`` (``mdh_K``, ``mdh_dist``).
    marks : mdh_core.show.marks.TargetMarks-like
        ``frame`` (N,), ``target`` (N,), ``kind`` (N,), ``uv_px`` (N, 2), ``uv_pred_px`` (N, 2),
        ``rgb`` (N, 3) uint8, and ``loc_mm`` / ``loc_pred_mm`` (N, 3): camera-local Blender
        positions (``mdh_core.show.marks.blender_mark_locations`` at ``depth_mm``).
    depth_mm : float

    Returns
    -------
    bpy.types.Collection
        ``MDH marks <camera>`` with the mark objects (``ob["mdh_mark"] = (kind, target)``).
    """
    cam_id = cam_ob["mdh_camera"]
    name = COLL_PREFIX + cam_id
    mdh_scene.clear_collection(name, remove=True)
    coll = mdh_scene._collection(scene, name, mdh_scene._collection(scene, mdh_scene.COLL_ROOT))
    K = np.asarray(cam_ob["mdh_K"], float).reshape(3, 3)
    scale = (depth_mm / K[0, 0], depth_mm / K[1, 1], 1.0)
    fs, n = scene.frame_start, scene.frame_end - scene.frame_start + 1
    frame = np.asarray(marks.frame, np.int64)
    in_range = (frame >= fs) & (frame < fs + n)
    in_range &= np.isfinite(np.asarray(marks.loc_mm, float)).all(axis=1)   # undistortion failed: no mark
    kinds = np.asarray(marks.kind).astype(str)
    targets = np.asarray(marks.target).astype(str)

    def new_object(shape, tgt):
        ob = bpy.data.objects.new(f"mdh_mark_{cam_id}_{shape}_{tgt}", shape_mesh(shape))
        ob.parent = cam_ob
        ob.scale = scale
        ob.visible_shadow = False
        ob["mdh_mark"] = [shape, tgt]
        coll.objects.link(ob)
        return ob

    for tgt in sorted(set(targets[in_range])):
        for shape in ("ring", "square", "dash"):
            m = np.flatnonzero(in_range & (targets == tgt) & (kinds == shape))
            if not len(m):
                continue
            m = m[np.unique(frame[m], return_index=True)[1]]
            ob = new_object(shape, tgt)
            _keyframe_mark(ob, frame[m], np.asarray(marks.loc_mm)[m], np.asarray(marks.rgb)[m], fs, n)
        m = np.flatnonzero(in_range & (targets == tgt) & (kinds != "dash")
                           & np.isfinite(np.asarray(marks.loc_pred_mm)).all(axis=1))
        if len(m):
            m = m[np.unique(frame[m], return_index=True)[1]]
            ob = new_object("cross", tgt)
            ob.color = (*_linear(np.array(CROSS_RGB) * 255.0), 1.0)
            _keyframe_mark(ob, frame[m], np.asarray(marks.loc_pred_mm)[m], None, fs, n)
    return coll


def show_marks_of(scene, cam_id):
    """Render only ``cam_id``'s marks (the other cameras' collections are excluded from rendering)."""
    for coll in [c for c in bpy.data.collections if c.name.startswith(COLL_PREFIX)]:
        coll.hide_render = coll.name != COLL_PREFIX + cam_id
