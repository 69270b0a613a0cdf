"""Render a :class:`synthetic.scene.World` with headless Blender (``bpy``, Cycles).

The only module of the package that imports ``bpy`` (inside :func:`render_world`).

Scene: Blender units are mm and the Blender world is the ``car`` frame (the car stands still;
off-board cameras move instead, which gives the same images). Bodies, target cards, cameras and
the occluder are keyframed at every frame (LINEAR), so Cycles' motion blur (shutter centred on
the frame) integrates the true motion. Lighting: hard sun lamps (angle 0: sharp shadows, no
shadow noise), no world light. Colour management ``Raw``: pixel values are linear radiance.
Each frame is written as a 16-bit linear PNG, read back, distorted by remapping, noised and
quantised by :mod:`synthetic.postprocess`.
"""

from __future__ import annotations

import contextlib
import io
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from mdh_core.geometry.blender_camera import apply_blender_camera_params, blender_camera_params, blender_matrix_world
from mdh_core.geometry.transforms import quat_from_matrix

from synthetic.postprocess import distortion_maps, pattern_texture, render_camera, sensor_image
from synthetic.imaging import exposure_s_from, flicker_gain, illumination_map
from synthetic.scene import airbag_at, dressing_at, exposure_key_times, poses_at
from synthetic.world import RNG_RENDER

__all__ = ["render_world", "import_bpy", "RENDER_SETTINGS_NOTE"]

#: Pattern texture size (texels per card side).
TEXTURE_SIZE = 1024
#: Segments of a disc card.
DISC_SEGMENTS = 96
#: Camera clipping range (mm).
CLIP_START_MM, CLIP_END_MM = 50.0, 50000.0
#: Grey of the dummy's rubber neck.
DUMMY_NECK_COLOUR = 0.12
#: Cycles motion steps of moving objects with ``exposure_us`` (2^(steps-1) segments per exposure).
MOTION_STEPS = 2
RENDER_SETTINGS_NOTE = "Cycles CPU, no denoising, no adaptive sampling, Blackman-Harris pixel filter, direct light only"


def import_bpy():
    """Import bpy with a private ``BLENDER_USER_RESOURCES`` (never the user's preferences).

    The PyPI bpy 5.0 wheel bundles a module compiled against numpy 1.x; with numpy 2 (which
    OpenCV and coal need) its import prints a long, harmless "numpy.core.multiarray failed to
    import" traceback and "Unable to initialise audio" on stderr. Those lines are swallowed here;
    anything else bpy prints while importing is passed on.
    """
    if "BLENDER_USER_RESOURCES" not in os.environ:
        os.environ["BLENDER_USER_RESOURCES"] = tempfile.mkdtemp(prefix="mdh_blender_")
    if "bpy" in sys.modules:
        return sys.modules["bpy"]
    sys.stdout.flush()
    sys.stderr.flush()
    saved = {fd: os.dup(fd) for fd in (1, 2)}
    # Python-level writes too: the mdh CLI points sys.stderr at a duplicate of fd 2
    # (cli.main._own_stderr), which the fd redirection below does not reach
    py_out = io.StringIO()
    with tempfile.TemporaryFile(mode="w+b") as cap, \
            contextlib.redirect_stdout(py_out), contextlib.redirect_stderr(py_out):
        for fd in saved:
            os.dup2(cap.fileno(), fd)
        try:
            import bpy  # noqa: PLC0415
        finally:
            for fd, keep in saved.items():
                os.dup2(keep, fd)
                os.close(keep)
            cap.seek(0)
            text = cap.read().decode("utf-8", "replace") + py_out.getvalue()
    if "numpy" not in text and "audio" not in text and text.strip():
        sys.stderr.write(text)
    return bpy


def _mesh_object(bpy, name, vertices, faces, uvs=None, smooth=False):
    me = bpy.data.meshes.new(name)
    v = np.asarray(vertices, np.float32)
    f = np.asarray(faces, np.int32)
    me.vertices.add(len(v))
    me.vertices.foreach_set("co", v.ravel())
    me.loops.add(f.size)
    me.loops.foreach_set("vertex_index", f.ravel())
    me.polygons.add(len(f))
    me.polygons.foreach_set("loop_start", np.arange(0, f.size, 3, dtype=np.int32))
    if uvs is not None:
        layer = me.uv_layers.new(name="UVMap")
        layer.data.foreach_set("uv", np.asarray(uvs, np.float32)[f.ravel()].ravel())
    me.update(calc_edges=True)
    me.validate()
    if smooth:
        me.shade_smooth()
    obj = bpy.data.objects.new(name, me)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def _shader(bpy, mat, colour_socket_from=None, value=None, ambient=0.0, specular=0.0, roughness=0.3):
    """Diffuse BSDF (lit by the key sun) + emission ``ambient * albedo`` (the lab's diffuse fill
    light, noise-free: an emission term needs no light sampling; its sampling as a light is off).

    ``specular > 0``: the lit part is ``(1 - specular) * diffuse + specular * glossy`` (white GGX
    lobe of ``roughness``): the sheen of a laminated or printed target, the same on its black
    and its white print, so a highlight lifts the black and lowers the pattern's contrast where
    the card mirrors the key light towards the camera."""
    if mat.node_tree is None:  # Blender < 5.0 (5.0 deprecates use_nodes: always on)
        mat.use_nodes = True
    nt = mat.node_tree
    nodes = nt.nodes
    nodes.clear()
    out = nodes.new("ShaderNodeOutputMaterial")
    bsdf = nodes.new("ShaderNodeBsdfDiffuse")
    if value is not None:
        bsdf.inputs["Color"].default_value = (value, value, value, 1.0)
    shader = bsdf.outputs["BSDF"]
    if specular > 0:
        gloss = nodes.new("ShaderNodeBsdfGlossy")
        gloss.distribution = "GGX"
        gloss.inputs["Color"].default_value = (1.0, 1.0, 1.0, 1.0)
        gloss.inputs["Roughness"].default_value = roughness
        mix = nodes.new("ShaderNodeMixShader")
        mix.inputs["Factor"].default_value = specular
        nt.links.new(bsdf.outputs["BSDF"], mix.inputs[1])
        nt.links.new(gloss.outputs["BSDF"], mix.inputs[2])
        shader = mix.outputs["Shader"]
    if ambient > 0:
        emit = nodes.new("ShaderNodeEmission")
        emit.inputs["Strength"].default_value = ambient
        if value is not None:
            emit.inputs["Color"].default_value = (value, value, value, 1.0)
        add = nodes.new("ShaderNodeAddShader")
        nt.links.new(shader, add.inputs[0])
        nt.links.new(emit.outputs["Emission"], add.inputs[1])
        shader = add.outputs["Shader"]
        if colour_socket_from is not None:
            nt.links.new(colour_socket_from(nodes), emit.inputs["Color"])
        try:
            mat.cycles.emission_sampling = "NONE"
        except AttributeError:   # older Blender: the setting lived elsewhere
            pass
    if colour_socket_from is not None:
        nt.links.new(colour_socket_from(nodes), bsdf.inputs["Color"])
    nt.links.new(shader, out.inputs["Surface"])
    return mat


def _grey_material(bpy, name, value, ambient=0.0):
    return _shader(bpy, bpy.data.materials.new(name), value=value, ambient=ambient)


def _target_material(bpy, name, kind, radius_fraction, ambient=0.0, specular=0.0, roughness=0.3):
    img = bpy.data.images.new(name, TEXTURE_SIZE, TEXTURE_SIZE, float_buffer=True)
    img.colorspace_settings.name = "Non-Color"
    img.pixels.foreach_set(pattern_texture(kind, TEXTURE_SIZE, radius_fraction).ravel())
    img.pack()
    cache = {}

    def tex_colour(nodes):
        if "tex" not in cache:
            tex = nodes.new("ShaderNodeTexImage")
            tex.image = img
            tex.interpolation = "Linear"
            tex.extension = "EXTEND"
            cache["tex"] = tex
        return cache["tex"].outputs["Color"]

    return _shader(bpy, bpy.data.materials.new(name), colour_socket_from=tex_colour, ambient=ambient,
                   specular=specular, roughness=roughness)


def _cards_geometry(ts):
    """Vertices, triangles and UVs of all cards of a TargetSet (owner frame, mm)."""
    s = ts.card_factor * ts.radius_mm
    if ts.card == "disc":
        ang = 2 * np.pi * np.arange(DISC_SEGMENTS) / DISC_SEGMENTS
        a = np.concatenate([[0.0], np.cos(ang)])
        b = np.concatenate([[0.0], np.sin(ang)])
        # the polygon circumscribes the circle of radius s, so the white ring stays complete
        scale = 1.0 / math.cos(math.pi / DISC_SEGMENTS)
        a[1:] *= scale
        b[1:] *= scale
        tri = np.array([[0, 1 + i, 1 + (i + 1) % DISC_SEGMENTS] for i in range(DISC_SEGMENTS)])
    else:
        a = np.array([-1.0, 1.0, 1.0, -1.0])
        b = np.array([-1.0, -1.0, 1.0, 1.0])
        tri = np.array([[0, 1, 2], [0, 2, 3]])
    # winding: counter-clockwise seen from the front (along -n): ex x ey = -n, so (a, b) order
    # with y down must be reversed to face +n
    tri = tri[:, ::-1]
    ex, ey = ts.ex, ts.ey
    V, F, UV = [], [], []
    for i in range(len(ts.ids)):
        pts = ts.centres_mm[i] + s * (a[:, None] * ex[i] + b[:, None] * ey[i])
        F.append(tri + i * len(a))
        V.append(pts)
        UV.append(np.column_stack([(a + 1) / 2, (1 - b) / 2]))
    return np.concatenate(V), np.concatenate(F), np.concatenate(UV)


def _keyframe_poses(obj, T_seq, frames, scale=None):
    """Keyframe location + quaternion (+ scale) at every frame, LINEAR, continuous quaternion signs."""
    obj.rotation_mode = "QUATERNION"
    q = quat_from_matrix(T_seq[:, :3, :3])
    for i in range(1, len(q)):
        if np.dot(q[i], q[i - 1]) < 0:
            q[i] = -q[i]
    for i, f in enumerate(frames):
        obj.location = tuple(T_seq[i, :3, 3])
        obj.rotation_quaternion = tuple(q[i])
        fr = int(f) if float(f).is_integer() else float(f)     # sub-frame keys: exposure_us
        obj.keyframe_insert("location", frame=fr)
        obj.keyframe_insert("rotation_quaternion", frame=fr)
        if scale is not None:
            obj.scale = tuple(scale[i])
            obj.keyframe_insert("scale", frame=fr)
    _linear(obj)


def _linear(obj):
    from bpy_extras import anim_utils

    ad = obj.animation_data
    if ad is None or ad.action is None:
        return
    bag = anim_utils.action_get_channelbag_for_slot(ad.action, ad.action_slot)
    for fc in bag.fcurves:
        for kp in fc.keyframe_points:
            kp.interpolation = "LINEAR"


def _airbag_object(bpy, faces, V_seq, key_t, material):
    """The deforming airbag: one shape key per key time, keyed by hat functions (1 at its time,
    0 at the neighbours', LINEAR) so that every sub-frame is the linear blend of its two nearest
    shapes and Cycles' deformation motion blur follows the inflation."""
    obj = _mesh_object(bpy, "airbag", V_seq[0], faces, smooth=True)
    obj.data.materials.append(material)
    obj.shape_key_add(name="Basis", from_mix=False)
    blocks = []
    for k in range(len(key_t)):
        kb = obj.shape_key_add(name=f"t{k:04d}", from_mix=False)
        kb.data.foreach_set("co", np.asarray(V_seq[k], np.float32).ravel())
        kb.slider_min, kb.slider_max = 0.0, 1.0
        blocks.append(kb)
    for k, kb in enumerate(blocks):
        for j in (k - 1, k, k + 1):
            if 0 <= j < len(key_t):
                kb.value = 1.0 if j == k else 0.0
                t = float(key_t[j])
                kb.keyframe_insert("value", frame=int(t) if t.is_integer() else t)
    from bpy_extras import anim_utils

    ad = obj.data.shape_keys.animation_data
    bag = anim_utils.action_get_channelbag_for_slot(ad.action, ad.action_slot)
    for fc in bag.fcurves:
        for kp in fc.keyframe_points:
            kp.interpolation = "LINEAR"
    obj.cycles.use_deform_motion = True
    obj.cycles.motion_steps = MOTION_STEPS
    return obj


def _sun(bpy, name, from_dir_car, strength):
    d = -np.asarray(from_dir_car, float)
    d /= np.linalg.norm(d)                       # direction the light travels
    ld = bpy.data.lights.new(name, "SUN")
    ld.energy = strength
    ld.angle = 0.0
    obj = bpy.data.objects.new(name, ld)
    bpy.context.scene.collection.objects.link(obj)
    # a sun shines along its local -z: rotate -z onto d
    z = -d
    x = np.cross([0.0, 0.0, 1.0] if abs(z[2]) < 0.9 else [1.0, 0.0, 0.0], z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    M = np.eye(4)
    M[:3, :3] = np.column_stack([x, y, z])
    import mathutils

    obj.matrix_world = mathutils.Matrix(M.tolist())       # rows (a plain nested list would be read as columns)
    return obj


def _setup_scene(bpy, world):
    sc = world.scenario
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    r = scene.render
    r.engine = sc.render.engine
    r.fps = max(1, int(round(sc.fps)))
    r.fps_base = r.fps / sc.fps
    scene.frame_start, scene.frame_end = 0, max(0, sc.n_frames - 1)
    r.use_motion_blur = sc.render.motion_blur_shutter > 0
    if r.use_motion_blur:
        r.motion_blur_shutter = sc.render.motion_blur_shutter
        r.motion_blur_position = "CENTER"
    r.film_transparent = False
    r.threads_mode = "FIXED" if sc.render.threads > 0 else "AUTO"
    if sc.render.threads > 0:
        r.threads = sc.render.threads
    r.image_settings.file_format = "PNG"
    r.image_settings.color_mode = "BW"
    r.image_settings.color_depth = "16"
    r.image_settings.compression = 0
    scene.view_settings.view_transform = "Raw"
    scene.view_settings.look = "None"
    scene.display_settings.display_device = "sRGB"
    if sc.render.engine == "CYCLES":
        cy = scene.cycles
        cy.device = "CPU"
        cy.samples = sc.render.samples
        cy.use_adaptive_sampling = False
        cy.use_denoising = False
        cy.max_bounces = 0
        cy.caustics_reflective = cy.caustics_refractive = False
        cy.pixel_filter_type = "BLACKMAN_HARRIS"
        cy.filter_width = sc.render.pixel_filter_px * sc.render.supersample
        cy.seed = sc.seed
        cy.use_animated_seed = True
        cy.sample_clamp_direct = 0.0
    else:  # Workbench: previews only (biased by ~0.1 px, see docs/synthetic.md)
        scene.display.shading.light = "FLAT"
        scene.display.shading.color_type = "TEXTURE"
        scene.display.render_aa = "32"
    wd = bpy.data.worlds.new("world")
    if wd.node_tree is None:  # Blender < 5.0
        wd.use_nodes = True
    bg = wd.node_tree.nodes.get("Background")
    amb = sc.lighting.ambient
    bg.inputs["Color"].default_value = (amb, amb, amb, 1.0)
    bg.inputs["Strength"].default_value = 0.0 if sc.render.engine == "CYCLES" else 1.0
    scene.world = wd
    return scene


def _build(bpy, world):
    sc = world.scenario
    scene = _setup_scene(bpy, world)
    frames = world.frames
    # poses keyed at the frames, or (exposure_us) at the start, middle and end of every exposure, so that
    # Cycles' motion blur follows the curved path instead of the chord between frames
    key_t = exposure_key_times(world)
    sub = len(key_t) != len(frames)
    T_bodies, T_cams = poses_at(world, key_t) if sub else (world.T_car_from_body, world.T_car_from_cam)
    lit = sc.lighting
    # normalise: a white diffuse surface facing the key and fill suns has radiance 1 - ambient,
    # plus the ambient emission (Cycles: a sun of strength E gives a facing white Lambertian
    # surface the radiance E / pi)
    amb = min(lit.ambient, 0.9)
    total = (lit.key_strength + lit.fill_strength) / (math.pi * (1.0 - amb))
    _sun(bpy, "key", lit.key_from_car, lit.key_strength / total)
    if lit.fill_strength > 0:        # a second light adds light-selection noise in Cycles
        _sun(bpy, "fill", lit.fill_from_car, lit.fill_strength / total)

    for name, mesh in world.object_meshes.items():
        obj = _mesh_object(bpy, name, mesh.vertices, mesh.faces)
        spec = next(o for o in sc.objects if o.name == name)
        obj.data.materials.append(_grey_material(bpy, f"mat_{name}", spec.colour, amb))
    body_objs = {}
    for b in sc.bodies:
        m = world.body_meshes[b.name]
        obj = _mesh_object(bpy, b.name, m.vertices, m.faces, smooth=(b.mesh == "head"))
        obj.data.materials.append(_grey_material(bpy, f"mat_{b.name}", b.colour, amb))
        _keyframe_poses(obj, T_bodies[b.name], key_t)
        if sub:
            obj.cycles.motion_steps = MOTION_STEPS
        body_objs[b.name] = obj
    for owner, ts in world.targets.items():
        v, f, uv = _cards_geometry(ts)
        obj = _mesh_object(bpy, f"targets_{owner}", v, f, uvs=uv)
        obj.data.materials.append(_target_material(bpy, f"pattern_{owner}", ts.kind, 1.0 / ts.card_factor, amb,
                                                   lit.target_specular, lit.target_roughness))
        obj.visible_shadow = False      # thin cards on stand-offs: their shadows would bias neighbours
        if owner != "car":
            obj.parent = body_objs[owner]
    if sub:
        T_dress = dressing_at(sc, T_bodies)
    else:
        T_dress = world.dressing or {}
    for name, (mesh, T_seq) in T_dress.items():
        obj = _mesh_object(bpy, f"dummy_{name}", mesh.vertices, mesh.faces, smooth=(name == "neck"))
        colour = DUMMY_NECK_COLOUR if name == "neck" else sc.dummy.colour
        obj.data.materials.append(_grey_material(bpy, f"mat_dummy_{name}", colour, amb))
        _keyframe_poses(obj, T_seq, key_t)
        if sub:
            obj.cycles.motion_steps = MOTION_STEPS
    if sc.airbag is not None:
        if sub:
            faces, V_seq = airbag_at(sc, key_t * 1000.0 / sc.fps, T_bodies)
        else:
            faces, V_seq = world.airbag_faces, world.airbag_vertices
        _airbag_object(bpy, faces, V_seq, key_t, _grey_material(bpy, "mat_airbag", sc.airbag.colour, amb))
    if sc.occluder is not None:
        bpy.ops.mesh.primitive_uv_sphere_add(segments=96, ring_count=48, radius=1.0)
        occ = bpy.context.active_object
        occ.name = "occluder"
        occ.data.shade_smooth()
        occ.data.materials.append(_grey_material(bpy, "mat_occluder", sc.occluder.colour, amb))
        T = np.broadcast_to(np.eye(4), (len(frames), 4, 4)).copy()
        T[:, :3, 3] = sc.occluder.centre_car_mm
        scale = np.asarray(sc.occluder.semi_axes_mm)[None] * np.maximum(world.occluder_scale, 1e-6)[:, None]
        _keyframe_poses(occ, T, frames, scale=scale)
    cams = {}
    for cid, camera in world.cameras.items():
        cd = bpy.data.cameras.new(cid)
        cd.clip_start, cd.clip_end = CLIP_START_MM, CLIP_END_MM
        obj = bpy.data.objects.new(cid, cd)
        scene.collection.objects.link(obj)
        _keyframe_poses(obj, blender_matrix_world(T_cams[cid]), key_t)
        if sub:
            obj.cycles.motion_steps = MOTION_STEPS
        cams[cid] = obj
    return scene, cams


def render_world(world, video_dir, progress=None, frames=None, keep_render_dir=None):
    """Render every camera's image sequence.

    Parameters
    ----------
    world : synthetic.scene.World
    video_dir : path-like
        Receives ``<cam_id>/frame_<NNNNNN>.png`` (``.tiff`` with ``render.format = "tiff"``; PNG
        for every other format, which :mod:`synthetic.rawcase` then packs into RAW files).
        ``NNNNNN`` is the camera's video frame: scenario frame minus the camera's
        ``video_start_frame`` (a camera that started later has no images of the earlier frames).
    progress : callable(iterable, total=, desc=) or None
        Wraps the (camera, frame) loop, e.g. a tqdm.
    frames : sequence of int, optional
        Scenario frames to render (default: all).
    keep_render_dir : path-like, optional
        Keep the raw linear 16-bit renders there (for debugging).

    Returns
    -------
    dict
        ``seconds_per_image``, ``n_images``, ``setup_s``, ``render_size`` per camera, settings.
    """
    bpy = import_bpy()
    sc = world.scenario
    t0 = time.perf_counter()
    scene, cams = _build(bpy, world)
    setup_s = time.perf_counter() - t0
    video_dir = Path(video_dir)
    frames = list(world.frames if frames is None else frames)
    ext_of = {c.id: "tiff" if sc.camera_format(c.id) == "tiff" else "png" for c in sc.cameras}
    rng = np.random.default_rng([sc.seed, RNG_RENDER])
    start = {c.id: c.video_start_frame for c in sc.cameras}
    jobs = [(cid, f) for cid in world.cameras for f in frames if int(f) >= start[cid]]
    it = progress(jobs, total=len(jobs), desc="rendering") if progress is not None else jobs
    tmp = Path(keep_render_dir) if keep_render_dir else Path(tempfile.mkdtemp(prefix="mdh_render_"))
    tmp.mkdir(parents=True, exist_ok=True)
    prepared = {}
    sizes = {}
    t_render = 0.0
    lit = sc.lighting
    flicker = flicker_gain(world.time_ms / 1000.0, exposure_s_from(sc.render.motion_blur_shutter, sc.fps),
                           lit.flicker_hz, lit.flicker_depth, math.radians(lit.flicker_phase_deg))
    spec_of = {c.id: c for c in sc.cameras}
    frame_index = {int(f): i for i, f in enumerate(world.frames)}
    for cid, f in it:
        camera = world.cameras[cid]
        if cid not in prepared:
            K_r, size_r, _ = render_camera(camera, sc.render.margin_px, sc.render.supersample)
            params = blender_camera_params(K_r, size_r)
            cs = spec_of[cid]
            light_map = None
            if cs.vignetting > 0 or cs.hot_spot > 0:
                light_map = illumination_map(camera.K, camera.image_size, cs.vignetting, cs.hot_spot,
                                             cs.hot_spot_offset, cs.hot_spot_radius)
            prepared[cid] = (params, distortion_maps(camera, K_r, sc.render.supersample), light_map)
            sizes[cid] = list(size_r)
            (video_dir / cid).mkdir(parents=True, exist_ok=True)
        params, maps, light_map = prepared[cid]
        scene.camera = cams[cid]
        apply_blender_camera_params(params, cams[cid].data, scene.render)
        scene.frame_set(int(f))
        raw_path = tmp / f"{cid}_{int(f):06d}.png"
        scene.render.filepath = str(raw_path)
        t1 = time.perf_counter()
        bpy.ops.render.render(write_still=True)
        t_render += time.perf_counter() - t1
        raw = cv2.imread(str(raw_path), cv2.IMREAD_UNCHANGED)
        if raw is None:
            raise RuntimeError(f"Blender wrote no readable image at {raw_path}")
        if raw.ndim == 3:
            raw = raw[..., 0]
        lin = raw.astype(np.float32) / 65535.0
        gain = None
        if lit.flicker_depth > 0 or light_map is not None:
            gain = flicker[frame_index[int(f)]] * (1.0 if light_map is None else light_map)
        img = sensor_image(lin, maps, sc.render.supersample, sc.render.bit_depth, sc.render.white_level,
                           sc.render.read_noise_dn, sc.render.photon_e_per_dn, rng, gain=gain,
                           black_level_dn=sc.render.black_level_dn)
        ext = ext_of[cid]
        out = video_dir / cid / f"frame_{int(f) - start[cid]:06d}.{ext}"
        tmp_out = out.with_name(f".{out.stem}.tmp.{ext}")
        if not cv2.imwrite(str(tmp_out), img):
            raise RuntimeError(f"cannot write {out}")
        os.replace(tmp_out, out)
        if not keep_render_dir:
            raw_path.unlink()
    n = len(jobs)
    return {"engine": sc.render.engine, "samples": sc.render.samples, "supersample": sc.render.supersample,
            "motion_blur_shutter": sc.render.motion_blur_shutter, "exposure_us": sc.render.exposure_us,
            "flicker_hz": lit.flicker_hz if lit.flicker_depth > 0 else 0.0, "flicker_depth": lit.flicker_depth,
            "n_images": n, "setup_s": setup_s,
            "seconds_per_image": t_render / max(n, 1), "render_size": sizes, "note": RENDER_SETTINGS_NOTE}
