"""``animation.gif`` with the head's distance heat map, a colour bar and the distance-time graph.

Drawn with the software renderer's pieces (:mod:`mdh_core.show.render`: painter's algorithm,
view choice, shading); the head's faces are coloured by :mod:`mdh_core.show.heatscale` from the
per-vertex distances of ``<body>_vertex_distance.npz`` (:mod:`mdh_core.distance.heatmap`). Under
the 3-D view, a strip with the distance against time: the curve up to the current time drawn
bold, a cursor at the current time, the minimum marked and labelled.
"""

import cv2
import numpy as np

from mdh_core.geometry.camera import project_points
from mdh_core.geometry.transforms import apply_transform
from mdh_core.show.heatscale import (
    HEAT_TICKS_MM,
    heat_bar_distance,
    heat_bar_position,
    heat_rgb,
)
from mdh_core.show.render import (
    DISPLAY_FACES_HEAD,
    OBJECT_BGR,
    _face_normals,
    display_object_triangles,
    draw_meshes,
    facing_camera,
    frame_view,
    is_closed,
    put_label,
    simplify_for_display,
)

#: Height of the graph strip as a fraction of the frame height.
GRAPH_FRACTION = 0.27
#: Colours (BGR): graph background, axes and text, curve, cursor, minimum mark, closest-point line.
GRAPH_BG_BGR = (250, 250, 250)
GRAPH_AXIS_BGR = (90, 90, 90)
CURVE_BGR = (140, 80, 30)
CURSOR_BGR = (40, 40, 40)
MIN_BGR = (30, 30, 200)
GAP_LINE_BGR = (20, 20, 20)
#: Light direction in the camera frame for the shading of the heat-coloured head.
LIGHT_CAM = (0.3, -0.5, -1.0)


def display_vertex_values(vertices, faces, values_per_vertex, max_faces=DISPLAY_FACES_HEAD):
    """Display-decimated head and, per display vertex, the smallest value of the original vertices
    nearest to it (a cluster's closest vertex keeps its colour).

    Returns
    -------
    dv : (Vd, 3), df : (Fd, 3), src : (V,) int
        ``src[i]`` is the display vertex of original vertex ``i`` (values: ``np.minimum.at``).
    """
    from scipy.spatial import cKDTree

    dv, df = simplify_for_display(vertices, faces, max_faces)
    _, src = cKDTree(dv).query(np.asarray(vertices, float))
    return dv, df, src


def _display_values(values, src, n_display):
    out = np.full(n_display, np.inf)
    with np.errstate(invalid="ignore"):   # a frame without values (NaN): NaN propagates, drawn grey
        np.minimum.at(out, src, np.asarray(values, float))
    return out


def _shade_colours(normals_cam, rgb01):
    light = np.asarray(LIGHT_CAM, float)
    light /= np.linalg.norm(light)
    k = 0.45 + 0.55 * np.abs(normals_cam @ light)
    return (rgb01[:, ::-1] * 255.0 * k[:, None]).clip(0, 255)


def draw_colour_bar(img, x0, y0, height, scale=1.0):
    """Vertical colour bar of the heat scale with its ticks (mm, equally spaced), in place; top = 0 mm."""
    w = int(14 * scale)
    span = 1.08  # a little of the flat "far" colour below the last tick
    pos = np.arange(height) / max(height - 1, 1) * span
    rgb = heat_rgb(np.where(pos <= 1.0, heat_bar_distance(np.minimum(pos, 1.0)), 2.0 * HEAT_TICKS_MM[-1]))
    bar = (rgb[:, ::-1] * 255).astype(np.uint8)[:, None, :].repeat(w, axis=1)
    img[y0:y0 + height, x0:x0 + w] = bar
    cv2.rectangle(img, (x0, y0), (x0 + w, y0 + height), GRAPH_AXIS_BGR, 1)
    for t in HEAT_TICKS_MM:
        y = y0 + int(round(float(heat_bar_position(t)) / span * (height - 1)))
        cv2.line(img, (x0 + w, y), (x0 + w + 4, y), GRAPH_AXIS_BGR, 1)
        label = f"{t}" + ("+" if t == HEAT_TICKS_MM[-1] else "")
        cv2.putText(img, label, (x0 + w + 6, y + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.38 * scale, (40, 40, 40), 1,
                    cv2.LINE_AA)
    cv2.putText(img, "mm", (x0 - 2, y0 + height + 14), cv2.FONT_HERSHEY_SIMPLEX, 0.38 * scale, (40, 40, 40), 1,
                cv2.LINE_AA)


def nice_ticks(lo, hi, n=4):
    """About ``n`` round tick values (1, 2, 2.5 or 5 x 10^k apart) covering ``lo..hi``."""
    span = max(float(hi) - float(lo), 1e-9)
    raw = span / n
    mag = 10.0 ** np.floor(np.log10(raw))
    step = mag * min((m for m in (1.0, 2.0, 2.5, 5.0, 10.0) if m * mag >= raw), default=10.0)
    return np.arange(np.ceil(lo / step) * step, hi + 1e-9 * step, step), step


def draw_distance_graph(img, rect, time_ms, distance_mm, t_now_ms, title="closest distance"):
    """Distance-time curve in ``rect`` = (x, y, w, h) of ``img``, in place.

    The curve is drawn thin, bold up to ``t_now_ms``; a cursor at ``t_now_ms`` with the current
    value; the minimum marked with a dot and its value and time.
    """
    x, y, w, h = rect
    cv2.rectangle(img, (x, y), (x + w, y + h), GRAPH_BG_BGR, -1)
    t = np.asarray(time_ms, float)
    d = np.asarray(distance_mm, float)
    ok = np.isfinite(t) & np.isfinite(d)
    if ok.sum() < 2:
        return
    t, d = t[ok], d[ok]
    left, right, top, bottom = x + 46, x + w - 12, y + 20, y + h - 22
    t0, t1 = float(t.min()), float(t.max())
    d_ticks, d_step = nice_ticks(0.0, max(d.max(), 1.0))
    d_top = float(np.ceil(max(d.max(), 1.0) / d_step) * d_step)
    d_ticks = np.arange(0.0, d_top + 1e-9, d_step)

    def px(tt, dd):
        u = left + (np.asarray(tt) - t0) / max(t1 - t0, 1e-9) * (right - left)
        v = bottom - np.asarray(dd) / d_top * (bottom - top)
        return np.stack([u, v], axis=-1)

    for dv in d_ticks:
        yy = int(round(px(t0, dv)[1]))
        cv2.line(img, (left, yy), (right, yy), (225, 225, 225), 1)
        cv2.putText(img, f"{dv:.0f}", (x + 6, yy + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.36, GRAPH_AXIS_BGR, 1, cv2.LINE_AA)
    cv2.line(img, (left, bottom), (right, bottom), GRAPH_AXIS_BGR, 1)
    cv2.line(img, (left, top), (left, bottom), GRAPH_AXIS_BGR, 1)
    for tick in nice_ticks(t0, t1, 6)[0]:
        uu = int(round(px(tick, 0)[0]))
        cv2.line(img, (uu, bottom), (uu, bottom + 3), GRAPH_AXIS_BGR, 1)
        cv2.putText(img, f"{tick:g}", (uu - 10, bottom + 15), cv2.FONT_HERSHEY_SIMPLEX, 0.36, GRAPH_AXIS_BGR, 1,
                    cv2.LINE_AA)
    cv2.putText(img, f"{title} (mm) vs time (ms)", (left + 4, y + 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (40, 40, 40), 1,
                cv2.LINE_AA)
    pts = np.round(px(t, d) * 16).astype(np.int32)
    cv2.polylines(img, [pts], False, (200, 180, 160), 1, cv2.LINE_AA, 4)
    past = t <= t_now_ms
    if past.sum() >= 2:
        cv2.polylines(img, [pts[past]], False, CURVE_BGR, 2, cv2.LINE_AA, 4)
    i_min = int(np.argmin(d))
    pm = px(t[i_min], d[i_min])
    cv2.circle(img, tuple(np.round(pm * 16).astype(int)), 5 * 16, MIN_BGR, -1, cv2.LINE_AA, 4)
    label = f"min {d[i_min]:.1f} mm at {t[i_min]:.1f} ms"
    (tw, th), _ = cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, 0.45, 1)
    lx = int(min(max(pm[0] + 10, left + 2), right - tw - 2))
    ly = int(max(pm[1] - 10, top + th + 2))
    cv2.rectangle(img, (lx - 3, ly - th - 3), (lx + tw + 3, ly + 4), (255, 255, 255), -1)
    cv2.rectangle(img, (lx - 3, ly - th - 3), (lx + tw + 3, ly + 4), MIN_BGR, 1)
    cv2.putText(img, label, (lx, ly), cv2.FONT_HERSHEY_SIMPLEX, 0.45, MIN_BGR, 1, cv2.LINE_AA)
    if t0 <= t_now_ms <= t1:
        uc = int(round(px(t_now_ms, 0)[0]))
        cv2.line(img, (uc, top), (uc, bottom), CURSOR_BGR, 1, cv2.LINE_AA)
        d_now = float(np.interp(t_now_ms, t, d))
        pc = px(t_now_ms, d_now)
        cv2.circle(img, tuple(np.round(pc * 16).astype(int)), 4 * 16, CURSOR_BGR, -1, cv2.LINE_AA, 4)


def closest_series(distances, body):
    """Per frame of ``body``: the smallest distance over the objects and its closest points.

    Returns
    -------
    dict frame -> (object, distance_mm, p_body_car (3,), p_obj_car (3,))
    """
    out = {}
    if distances is None:
        return out
    m = np.flatnonzero(distances.body == body)
    for i in m:
        f = int(distances.frame[i])
        if f not in out or distances.distance_mm[i] < out[f][1]:
            out[f] = (str(distances.object[i]), float(distances.distance_mm[i]), distances.body_xyz_mm[i],
                      distances.object_xyz_mm[i])
    return out


def render_heat_frames(head_vertices, head_faces, objects, T_car_from_head, vertex_values, time_ms,
                       closest, curve, size_wh=(640, 480), supersample=2, frame_callback=None, titles=None,
                       incremental=True):
    """Frames of the heat-coloured head moving relative to the static car, with the graph strip.

    Parameters
    ----------
    head_vertices, head_faces : the full head mesh (head frame, mm), as in the vertex-distance file
    objects : dict name -> (vertices_car, faces)
    T_car_from_head : ndarray (F, 4, 4)
    vertex_values : ndarray (F, V)
        Distance of each head vertex (mm) in each frame (NaN rows: no colour, grey).
    time_ms : (F,)
    closest : list of F (object, distance_mm, p_body_car, p_obj_car) or None
    curve : (time_ms (N,), distance_mm (N,))
        The whole distance-time curve (all frames, not only the drawn ones).
    titles : list of F lists of label lines, optional
    incremental : bool
        Paint the static car parts once and only the head and the car triangles not behind it per
        frame (default, as :func:`mdh_core.show.render.render_animation_frames`); False paints every
        triangle every frame (the same pixels, slower: the reference of tests/test_heatmap.py).

    Returns
    -------
    n_frames : int
    """
    W, H = size_wh
    gh = int(round(H * GRAPH_FRACTION))
    vh = H - gh
    dv, df, src = display_vertex_values(head_vertices, head_faces, None)
    head_closed = is_closed(df)
    obj_tris, obj_closed = display_object_triangles(objects)
    hull = dv[np.linspace(0, len(dv) - 1, 200).astype(int)]
    pts = apply_transform(T_car_from_head, hull).reshape(-1, 3)
    valid = [c for c in closest if c is not None]
    if valid:
        c = min(valid, key=lambda c: c[1])
        a, b = np.asarray(c[2], float), np.asarray(c[3], float)
    else:
        a, b = pts.mean(axis=0), pts.mean(axis=0) + [1.0, 0, 0]
    T_cam_from_car, K = frame_view(pts, a, b, obj_tris, (W, vh))
    s = supersample
    obj_cam = apply_transform(T_cam_from_car, obj_tris.reshape(-1, 3)).reshape(-1, 3, 3)
    obj_col = _shade_colours(_face_normals(obj_cam), np.tile(np.asarray(OBJECT_BGR[::-1], float) / 255, (len(obj_cam), 1)))
    obj_front = facing_camera(obj_cam) | ~obj_closed
    obj_depth = obj_cam[:, :, 2].mean(axis=1)
    # Incremental (issue 21), as render_animation_frames: the car triangles farther than every head
    # triangle (mean depth) are painted before the head in the painter's order, so once, into a
    # background; per frame only the head and the car triangles not behind it, in depth order.
    background = np.full((vh * s, W * s, 3), 242, np.uint8)
    if incremental:
        draw_meshes(background, obj_cam, obj_col, K, scale=s, want_mask=False, front=obj_front)
    head_tris = dv[df]
    n = 0
    for i in range(len(T_car_from_head)):
        T = T_cam_from_car @ T_car_from_head[i]
        h_cam = apply_transform(T, head_tris.reshape(-1, 3)).reshape(-1, 3, 3)
        val = _display_values(vertex_values[i], src, len(dv))
        face_val = val[df].mean(axis=1)
        head_col = _shade_colours(_face_normals(h_cam), heat_rgb(np.where(np.isfinite(face_val), face_val, np.nan)))
        near = obj_depth <= h_cam[:, :, 2].mean(axis=1).max(initial=-np.inf) if incremental else slice(None)
        tris = np.concatenate([obj_cam[near], h_cam])
        col = np.concatenate([obj_col[near], head_col])
        front = np.concatenate([obj_front[near], facing_camera(h_cam) if head_closed else np.ones(len(h_cam), bool)])
        img = background.copy()
        draw_meshes(img, tris, col, K, scale=s, want_mask=False, front=front)
        c = closest[i]
        if c is not None:
            uv = project_points(apply_transform(T_cam_from_car, np.array([c[2], c[3]])), K, np.zeros(5)) * s
            if np.isfinite(uv).all():
                p0, p1 = (tuple(np.round(p * 16).astype(int)) for p in uv)
                cv2.line(img, p0, p1, GAP_LINE_BGR, 2 * s, cv2.LINE_AA, 4)
                for p in (p0, p1):
                    cv2.circle(img, p, 3 * s * 16, GAP_LINE_BGR, -1, cv2.LINE_AA, 4)
        view = cv2.resize(img, (W, vh), interpolation=cv2.INTER_AREA)
        if c is not None and np.isfinite(uv).all():
            mid = (uv.mean(axis=0) / s).astype(int)
            text = f"{c[1]:.1f} mm"
            (tw, th), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, 0.55, 2)
            org = (int(np.clip(mid[0] + 10, 4, W - tw - 4)), int(np.clip(mid[1] - 10, th + 4, vh - 4)))
            cv2.rectangle(view, (org[0] - 3, org[1] - th - 4), (org[0] + tw + 3, org[1] + 5), (255, 255, 255), -1)
            cv2.putText(view, text, org, cv2.FONT_HERSHEY_SIMPLEX, 0.55, (20, 20, 20), 2, cv2.LINE_AA)
        draw_colour_bar(view, W - 52, 40, min(150, vh - 70))
        if titles is not None:
            put_label(view, titles[i], scale=0.55)
        frame = np.full((H, W, 3), 255, np.uint8)
        frame[:vh] = view
        draw_distance_graph(frame, (0, vh, W, gh), curve[0], curve[1], float(time_ms[i]))
        if frame_callback is not None:
            frame_callback(frame)
        n += 1
    return n


def animation_frames(frame, max_frames=200):
    """The frames ``animation.gif`` draws of a body's pose frames: every k-th, at most ``max_frames``.

    Parameters
    ----------
    frame : ndarray of int (N,)
        The body's pose frames (rejected ones left out), in order.
    max_frames : int

    Returns
    -------
    ndarray of int
        ``frame[::k]``, ``k = ceil(N / max_frames)`` (at least 1).
    """
    frame = np.asarray(frame)
    return frame[::max(1, int(np.ceil(len(frame) / max_frames)))]


def write_heat_animation(case, body, pose, distances, vd, out_path, size_wh=(640, 480), progress=None,
                         max_frames=200, frame_ms=40):
    """``animation.gif`` with the heat map and the graph (the hook of :func:`mdh_core.show.pictures.write_animation`).

    Parameters
    ----------
    case, body, pose, distances : as :func:`mdh_core.show.pictures.write_animation`
    vd : mdh_core.io.vertex_distance.VertexDistances
        The body's per-vertex distances; its vertices are the mesh drawn.

    Returns
    -------
    int
        Frames written.
    """
    from mdh_core.io.mesh import load_mesh_mm
    from mdh_core.show.render import write_gif

    objects = {}
    for name, o in case.objects.items():
        m = load_mesh_mm(o.mesh, name)
        objects[name] = (np.asarray(m.vertices, float), np.asarray(m.faces, np.int64))
    head = load_mesh_mm(case.bodies[body].mesh, body)
    if len(head.vertices) != len(vd.vertices_mm):
        from mdh_core.errors import MdhInputError
        raise MdhInputError(f"{case.bodies[body].mesh}: {len(head.vertices)} vertices, the vertex distances have "
                            f"{len(vd.vertices_mm)}: run mdh heatmap again")
    step = max(1, int(np.ceil(len(pose) / max_frames)))
    idx = np.arange(0, len(pose), step)
    frames = pose.frame[idx]        # = animation_frames(pose.frame, max_frames): mdh run's heat map frames
    time_ms = np.asarray(case.time_ms(frames), float)
    values = np.full((len(idx), len(head.vertices)), np.nan, np.float32)
    for k, f in enumerate(frames):
        row = vd.at_frame(int(f))
        if row is not None:
            values[k] = row
    cl = closest_series(distances, body)
    closest = [cl.get(int(f)) for f in frames]
    cf = np.array(sorted(cl))
    curve = (np.asarray(case.time_ms(cf), float), np.array([cl[f][1] for f in cf])) if len(cf) else ([], [])
    titles = [[f"t = {t:6.1f} ms   frame {int(f)}"] for t, f in zip(time_ms, frames)]
    out = []
    it = iter(progress(range(len(idx)), total=len(idx), desc="animation")) if progress else None

    def keep(img):
        out.append(img)
        if it is not None:
            next(it, None)

    render_heat_frames(np.asarray(head.vertices, float), np.asarray(head.faces, np.int64), objects,
                       pose.T_car_from_body[idx], values, time_ms, closest, curve, size_wh, frame_callback=keep,
                       titles=titles)
    write_gif(out_path, out, frame_ms)
    return len(out)
