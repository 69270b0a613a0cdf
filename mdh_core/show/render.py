"""Fast software pictures: the head animated against the static car (GIF) and the head drawn
over the real video (MP4).

Why hand-written: the outputs must be produced on a server without a GPU or Blender (the Blender
add-on gives the presentation-quality version). pyrender/Open3D need an OpenGL context;
matplotlib's 3-D axes have no depth ordering and take seconds a frame. A painter's algorithm on
display-decimated meshes with ``cv2.fillConvexPoly``, rendered at 2x and downsampled, takes a few
ms a frame and looks clean at the sizes these pictures are viewed.
"""

import numpy as np
import cv2

from mdh_core.geometry.camera import project_points
from mdh_core.geometry.transforms import apply_transform, invert_transform, transform_from

#: Display meshes are decimated to about this many faces (visual only; distances use full meshes).
DISPLAY_FACES_HEAD = 6000
DISPLAY_FACES_OBJECT = 6000
#: Colours (BGR) of the head and of the car parts, and of the closest-point line.
HEAD_BGR = (60, 140, 235)
OBJECT_BGR = (170, 160, 150)
LINE_BGR = (40, 40, 220)
#: One colour per object (BGR) for closest-point lines and their labels, in case order: matplotlib's
#: tab10 cycle, so each object has the colour of its curve in min_distance.png.
OBJECT_LINE_BGR = ((180, 119, 31), (14, 127, 255), (44, 160, 44), (40, 39, 214), (189, 103, 148))


def object_colour(k):
    """Colour of the k-th object's closest-point line."""
    return OBJECT_LINE_BGR[k % len(OBJECT_LINE_BGR)]
#: Overlay: head fill opacity and outline colour.
OVERLAY_ALPHA = 0.35
OVERLAY_EDGE_BGR = (0, 215, 255)


# ----------------------------------------------------------------------------- meshes
def simplify_for_display(vertices, faces, max_faces):
    """Vertex-clustering decimation (display only).

    Parameters
    ----------
    vertices : ndarray, shape (V, 3)
    faces : ndarray of int, shape (T, 3)
    max_faces : int

    Returns
    -------
    vertices, faces : ndarrays of the simplified mesh (about ``max_faces`` faces or fewer)
    """
    vertices = np.asarray(vertices, dtype=float)
    faces = np.asarray(faces, dtype=np.int64)
    if len(faces) <= max_faces:
        return vertices, faces
    extent = np.ptp(vertices, axis=0).max()
    cell = extent / np.sqrt(max_faces / 2.0)   # ~2 faces per occupied surface cell
    for _ in range(12):
        key = np.floor(vertices / cell).astype(np.int64)
        _, inv = np.unique(key, axis=0, return_inverse=True)
        inv = inv.reshape(-1)
        sums = np.zeros((inv.max() + 1, 3))
        np.add.at(sums, inv, vertices)
        v_new = sums / np.bincount(inv)[:, None]
        f_new = inv[faces]
        keep = (f_new[:, 0] != f_new[:, 1]) & (f_new[:, 1] != f_new[:, 2]) & (f_new[:, 0] != f_new[:, 2])
        f_new = f_new[keep]
        if len(f_new) <= max_faces * 1.15:
            return v_new, f_new
        cell *= 1.25
    return v_new, f_new


def is_closed(faces):
    """True when every edge of the mesh is shared by exactly two faces (watertight, orientable
    winding assumed), so back faces can be culled."""
    f = np.asarray(faces, dtype=np.int64)
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    return bool(len(counts)) and bool(np.all(counts == 2))


# ----------------------------------------------------------------------------- drawing
def _shade(normals_cam, base_bgr, light_cam=(0.3, -0.5, -1.0)):
    light = np.asarray(light_cam, dtype=float)
    light /= np.linalg.norm(light)
    lam = np.abs(normals_cam @ light)                      # two-sided Lambert (scans have mixed winding)
    k = 0.35 + 0.65 * lam
    return (np.asarray(base_bgr, dtype=float)[None, :] * k[:, None]).clip(0, 255)


def draw_meshes(image, tris_cam, colours_bgr, K, dist=None, scale=1.0, alpha=1.0, want_mask=True,
                front=None):
    """Paint triangles (camera frame, mm) into ``image`` far to near (painter's algorithm).

    Parameters
    ----------
    image : ndarray (H, W, 3) uint8, modified in place
    tris_cam : ndarray, shape (T, 3, 3)
        Triangles in the OpenCV camera frame.
    colours_bgr : ndarray, shape (T, 3)
    K : ndarray (3, 3); dist : distortion or None
    scale : float
        Pixel scale of ``image`` relative to K (supersampling).
    alpha : float
        Opacity of the painted triangles.
    front : ndarray of bool (T,), optional
        Triangles to draw (e.g. front faces of closed meshes; back faces of a closed mesh are
        always hidden behind its front faces, so culling them changes nothing but the time).

    Returns
    -------
    mask : ndarray (H, W) uint8, 255 where any triangle was painted
    """
    d = np.zeros(5) if dist is None else np.asarray(dist, dtype=float)
    in_front = (tris_cam[:, :, 2] > 1.0).all(axis=1)
    if front is not None:
        in_front &= front
    tris = tris_cam[in_front]
    col = np.asarray(colours_bgr)[in_front]
    uv = project_points(tris.reshape(-1, 3), K, d).reshape(-1, 3, 2) * scale + (scale - 1) / 2.0
    ok = np.isfinite(uv).all(axis=(1, 2))
    tris, col, uv = tris[ok], col[ok], uv[ok]
    h, w = image.shape[:2]
    on = ((uv[:, :, 0].max(axis=1) >= 0) & (uv[:, :, 1].max(axis=1) >= 0)
          & (uv[:, :, 0].min(axis=1) < w) & (uv[:, :, 1].min(axis=1) < h))
    tris, col, uv = tris[on], col[on], uv[on]
    order = np.argsort(-tris[:, :, 2].mean(axis=1), kind="stable")   # ties in input order
    pts = np.round(uv[order] * 16).astype(np.int32)       # 4 fractional bits
    cols = np.asarray(col[order], dtype=float).tolist()      # OpenCV takes a list as a colour
    mask = np.zeros(image.shape[:2], np.uint8)
    if not len(pts):
        return mask
    # Everything is drawn in the triangles' bounding box only (issue 21: the mask, copy and blend
    # of a whole 540-px tile cost twice the painting of a ~100-px head). Whole-pixel shifts of the
    # 4-fractional-bit vertices rasterise identically, and the box is clipped where the image is.
    x0, y0 = (max(int(v) // 16 - 2, 0) for v in pts.reshape(-1, 2).min(axis=0))
    x1, y1 = (min(int(v) // 16 + 3, n) for v, n in zip(pts.reshape(-1, 2).max(axis=0), (w, h)))
    if x1 <= x0 or y1 <= y0:
        return mask
    pts = list(pts - np.array([x0 * 16, y0 * 16], np.int32))    # a list: the loop's cheapest iteration
    box = image[y0:y1, x0:x1]
    layer = box.copy() if alpha < 1.0 else box
    for p, c in zip(pts, cols):
        cv2.fillConvexPoly(layer, p, c, cv2.LINE_8, 4)
    if want_mask or alpha < 1.0:
        box_mask = mask[y0:y1, x0:x1]
        cv2.fillPoly(box_mask, pts, 255, cv2.LINE_8, 4)
    if alpha < 1.0:
        m = box_mask > 0
        box[m] = (alpha * layer[m] + (1 - alpha) * box[m]).astype(np.uint8)
    return mask


def facing_camera(tris_cam):
    """(T,) True for triangles whose outward normal (counter-clockwise winding) faces the camera."""
    n = np.cross(tris_cam[:, 1] - tris_cam[:, 0], tris_cam[:, 2] - tris_cam[:, 0])
    return np.einsum("ij,ij->i", n, tris_cam.mean(axis=1)) < 0


def _face_normals(tris):
    n = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


def put_label(image, lines, origin=(12, 28), scale=0.7):
    """Text lines with a dark box behind them (readable on any background).

    ``lines``: strings, or ``(text, bgr)`` pairs whose colour is shown as a swatch before the text.
    """
    y = origin[1]
    for item in lines:
        text, swatch = (item, None) if isinstance(item, str) else item
        (tw, th), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, 2)
        x0 = origin[0] + (th + 8 if swatch is not None else 0)
        cv2.rectangle(image, (origin[0] - 6, y - th - 6), (x0 + tw + 6, y + base + 2), (25, 25, 25), -1)
        if swatch is not None:
            cv2.rectangle(image, (origin[0], y - th), (origin[0] + th, y), tuple(int(c) for c in swatch), -1)
        cv2.putText(image, text, (x0, y), cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), 2, cv2.LINE_AA)
        y += th + base + 12


# ----------------------------------------------------------------------------- animation
def look_at_cam_from_car(eye_car, target_car, up_car=(0.0, 0.0, -1.0)):
    """``T_cam_from_car`` of an OpenCV camera at ``eye`` looking at ``target`` (``up`` up in the image)."""
    eye = np.asarray(eye_car, dtype=float)
    z = np.asarray(target_car, dtype=float) - eye
    z /= np.linalg.norm(z)
    up = np.asarray(up_car, dtype=float)
    x = np.cross(z, up)  # image right; y = z x x then points down the image, away from up_car
    if np.linalg.norm(x) < 1e-6:
        x = np.cross(z, [1.0, 0, 0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return invert_transform(transform_from(np.c_[x, y, z], eye))


def choose_view(head_pts_car, gap_a_car, gap_b_car, size_wh, up_car=(0.0, 0.0, -1.0)):
    """A view that shows the gap side-on and frames the head's whole trajectory.

    Parameters
    ----------
    head_pts_car : ndarray (N, 3)
        Points the view must contain (e.g. head hull at every rendered frame, object points near it).
    gap_a_car, gap_b_car : ndarray (3,)
        Closest points at the minimum-distance frame.

    Returns
    -------
    T_cam_from_car : (4, 4), K : (3, 3)
    """
    gap = np.asarray(gap_b_car, float) - np.asarray(gap_a_car, float)
    g = gap / max(np.linalg.norm(gap), 1e-9)
    up = np.asarray(up_car, dtype=float)
    side = np.cross(g, up)
    if np.linalg.norm(side) < 1e-6:
        side = np.cross(g, [0, 1.0, 0])
    side /= np.linalg.norm(side)
    centre = np.asarray(head_pts_car, float).mean(axis=0)
    radius = np.linalg.norm(head_pts_car - centre, axis=1).max()
    view_dir = side * np.cos(np.radians(20)) + up * np.sin(np.radians(20))   # slightly from above
    w, h = size_wh
    dist_mm = radius / np.tan(np.radians(18)) * 1.1
    T = look_at_cam_from_car(centre + view_dir * dist_mm, centre, up_car)
    # fit the projected points into the image with a 6 % margin (focal length and principal point)
    p = apply_transform(T, np.asarray(head_pts_car, float))
    xy = p[:, :2] / p[:, 2:3]
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    f = 0.88 * min(w / max(hi[0] - lo[0], 1e-9), h / max(hi[1] - lo[1], 1e-9))
    mid = (lo + hi) / 2
    K = np.array([[f, 0, (w - 1) / 2 - f * mid[0]], [0, f, (h - 1) / 2 - f * mid[1]], [0, 0, 1.0]])
    return T, K


def display_object_triangles(objects):
    """The car parts as drawn: each simplified for display, their triangles stacked.

    Parameters
    ----------
    objects : dict name -> (vertices (V, 3) mm, faces (F, 3) int), in ``car``

    Returns
    -------
    tris_car : ndarray (T, 3, 3), mm
    closed : ndarray of bool (T,)
        Whether each triangle's part is closed (its back faces can be culled).
    """
    tris, closed = [], []
    for v, f in objects.values():
        v2, f2 = simplify_for_display(v, f, DISPLAY_FACES_OBJECT)
        tris.append(np.asarray(v2)[f2])
        closed.append(np.full(len(f2), is_closed(f2)))
    return (np.concatenate(tris) if tris else np.zeros((0, 3, 3)),
            np.concatenate(closed) if closed else np.zeros(0, dtype=bool))


def frame_view(hull_car, gap_a_car, gap_b_car, obj_tris_car, size_wh):
    """:func:`choose_view` of the head hull and the car-part points nearest it (the 30 % nearest
    corners of ``obj_tris_car``, at most ~400 of them), so the view frames the parts the head meets.
    Surfaces in contact (``gap_a_car == gap_b_car``) have no gap direction: the view then looks
    across the line from the hull's centre to the contact point.

    Returns
    -------
    T_cam_from_car : (4, 4), K : (3, 3)
    """
    pts = np.asarray(hull_car, float)
    a, b = np.asarray(gap_a_car, float), np.asarray(gap_b_car, float)
    if np.linalg.norm(b - a) < 1e-6:   # contact: choose_view's gap direction would be 0 / 0
        b = a + (a - pts.mean(axis=0))
    near = np.asarray(obj_tris_car, float).reshape(-1, 3)
    if len(near):
        d = np.linalg.norm(near - pts.mean(axis=0), axis=1)
        near = near[d < np.percentile(d, 30)]
        pts = np.concatenate([pts, near[:: max(1, len(near) // 400)]])
    return choose_view(pts, a, b, size_wh)


def render_animation_frames(head_vertices, head_faces, objects, T_car_from_head, labels, gaps,
                            size_wh=(640, 480), supersample=2, frame_callback=None, incremental=True):
    """Frames of the head moving relative to the static car.

    Parameters
    ----------
    head_vertices, head_faces : head mesh (head frame, mm)
    objects : dict name -> (vertices_car, faces)
    T_car_from_head : ndarray (F, 4, 4)
    labels : list of F lists of str
        Text lines for each frame.
    gaps : list of F lists of (p_head_car (3,), p_obj_car (3,)[, bgr]) to draw as lines
    size_wh : (int, int)
    frame_callback : callable(image_bgr), optional
        Called with each finished frame (avoids holding all frames).
    incremental : bool
        Paint the static car parts once and only the head and the car triangles not behind it
        per frame (default); False paints every triangle every frame (the same pixels, slower:
        the reference of tests/test_render.py).

    Returns
    -------
    n_frames : int
    """
    hv, hf = simplify_for_display(head_vertices, head_faces, DISPLAY_FACES_HEAD)
    head_closed = is_closed(hf)
    obj_tris, obj_closed = display_object_triangles(objects)
    # view from all head positions and the gap at the minimum
    hull = hv[np.linspace(0, len(hv) - 1, 200).astype(int)]
    pts = apply_transform(T_car_from_head, hull).reshape(-1, 3)
    all_gaps = [g for frame in gaps for g in frame]
    if all_gaps:
        dists = [np.linalg.norm(np.asarray(g[1]) - np.asarray(g[0])) for g in all_gaps]
        a, b = all_gaps[int(np.argmin(dists))][:2]
    else:
        a, b = pts.mean(axis=0), pts.mean(axis=0) + [1.0, 0, 0]
    T_cam_from_car, K = frame_view(pts, a, b, obj_tris, size_wh)
    s = supersample
    W, H = size_wh[0] * s, size_wh[1] * s
    obj_cam = apply_transform(T_cam_from_car, obj_tris.reshape(-1, 3)).reshape(-1, 3, 3)
    obj_col = _shade(_face_normals(obj_cam), OBJECT_BGR)
    obj_front = facing_camera(obj_cam) | ~obj_closed
    obj_depth = obj_cam[:, :, 2].mean(axis=1)
    # Drawn incrementally: the static car parts are painted once into a background. The painter's
    # order paints a car triangle farther than every head triangle (by mean depth) before the
    # head, so only the car triangles not farther than the head's farthest one are repainted with
    # the head each frame, in depth order, over that background: the same pixels as painting all.
    background = np.full((H, W, 3), 245, np.uint8)
    if incremental:
        draw_meshes(background, obj_cam, obj_col, K, scale=s, want_mask=False, front=obj_front)
    head_tris = hv[hf]
    n = 0
    for i in range(len(T_car_from_head)):
        T = T_cam_from_car @ T_car_from_head[i]
        h_cam = apply_transform(T, head_tris.reshape(-1, 3)).reshape(-1, 3, 3)
        near = obj_depth <= h_cam[:, :, 2].mean(axis=1).max(initial=-np.inf) if incremental else slice(None)
        tris = np.concatenate([obj_cam[near], h_cam])
        col = np.concatenate([obj_col[near], _shade(_face_normals(h_cam), HEAD_BGR)])
        front = np.concatenate([obj_front[near], facing_camera(h_cam) if head_closed else np.ones(len(h_cam), bool)])
        img = background.copy()
        draw_meshes(img, tris, col, K, scale=s, want_mask=False, front=front)
        for k, gap in enumerate(gaps[i]):
            pa, pb = gap[0], gap[1]
            colour = gap[2] if len(gap) > 2 else object_colour(k)
            uv = project_points(apply_transform(T_cam_from_car, np.array([pa, pb])), K, np.zeros(5)) * s
            if np.isfinite(uv).all():
                p0, p1 = tuple(np.round(uv[0] * 16).astype(int)), tuple(np.round(uv[1] * 16).astype(int))
                cv2.line(img, p0, p1, colour, 2 * s, cv2.LINE_AA, 4)
                for p in (p0, p1):
                    cv2.circle(img, p, 4 * s * 16, colour, -1, cv2.LINE_AA, 4)   # radius in 1/16 px too
        img = cv2.resize(img, size_wh, interpolation=cv2.INTER_AREA)
        put_label(img, labels[i])
        if frame_callback is not None:
            frame_callback(img)
        n += 1
    return n


#: Palette size of ``animation.gif`` (GIF's largest), shared by all its frames.
GIF_COLOURS = 256


def write_gif(path, frames_bgr, frame_ms=40):
    """Write frames (list of BGR uint8 images) as a looping GIF, atomically."""
    from concurrent.futures import ThreadPoolExecutor

    from PIL import Image

    from mdh_core.cpus import usable_cpus
    from mdh_core.io.tables import atomic_output_path

    rgb = [Image.fromarray(cv2.cvtColor(f, cv2.COLOR_BGR2RGB)) for f in frames_bgr]
    # one palette for the whole animation, from a strip of sample frames: no flicker, and fast
    picks = rgb[:: max(1, len(rgb) // 6)][:6]
    strip = Image.new("RGB", (picks[0].width, picks[0].height * len(picks)))
    for k, im in enumerate(picks):
        strip.paste(im, (0, k * picks[0].height))
    pal = strip.quantize(colors=GIF_COLOURS, method=Image.Quantize.MEDIANCUT)
    # error diffusion: a shaded heat map has more shades than any palette holds; without it they
    # collapsed into flat patches (mean error 2.7 DN on the default scenario's animation, the chin
    # brown), with it 0.6 DN for a file 1.7 times the size (5 ms a 640 x 480 frame, in C without
    # the GIL: two threads halve it, with identical output)
    with ThreadPoolExecutor(max(1, min(2, usable_cpus())), thread_name_prefix="mdh-gif") as ex:
        imgs = list(ex.map(lambda im: im.quantize(palette=pal, dither=Image.Dither.FLOYDSTEINBERG), rgb))
    with atomic_output_path(path) as tmp:
        imgs[0].save(tmp, save_all=True, append_images=imgs[1:], duration=frame_ms, loop=0, optimize=False)


# ----------------------------------------------------------------------------- overlay
def draw_head_overlay(frame_bgr, head_tris_head, T_cam_from_head, K, dist, label_lines=(), gap_cam=None,
                      closed=False):
    """Draw the head (semi-transparent, outlined) over one video frame, in place.

    Parameters
    ----------
    frame_bgr : ndarray (H, W, 3) uint8
    head_tris_head : ndarray (T, 3, 3)
        Head triangles in the head frame (display-decimated).
    T_cam_from_head : ndarray (4, 4)
    K, dist : the camera's calibration
    gap_cam : list of (p_a, p_b, bgr) closest points in the camera frame, optional

    Returns
    -------
    mask : ndarray (H, W) uint8, the head's silhouette
    """
    tris = apply_transform(T_cam_from_head, head_tris_head.reshape(-1, 3)).reshape(-1, 3, 3)
    col = _shade(_face_normals(tris), HEAD_BGR)
    mask = draw_meshes(frame_bgr, tris, col, K, dist, alpha=OVERLAY_ALPHA,
                       front=facing_camera(tris) if closed else None)
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    cv2.drawContours(frame_bgr, contours, -1, OVERLAY_EDGE_BGR, 2, cv2.LINE_AA)
    for pa, pb, colour in gap_cam or ():
        uv = project_points(np.array([pa, pb], dtype=float), K, dist)
        if np.isfinite(uv).all():
            p0, p1 = (tuple(np.round(p * 16).astype(int)) for p in uv)
            cv2.line(frame_bgr, p0, p1, colour, 2, cv2.LINE_AA, 4)
    if label_lines:
        put_label(frame_bgr, list(label_lines), scale=0.6)
    return mask


#: Overlay target marks (px of the overlay video): ring radius, cross half-size, outlier square
#: half-size, line widths, dash length of the lost targets' rings (degrees of arc).
MARK_RING_PX = 7
MARK_CROSS_PX = 4
MARK_SQUARE_PX = 7
MARK_LINE_PX = 2
MARK_DASH_DEG = 20
MARK_GAP_DEG = 40
#: Colour (BGR) of the cross at the solution's projection (drawn over a black outline).
MARK_CROSS_BGR = (255, 255, 0)
MARK_TEXT_SCALE = 0.35


def _bgr(rgb):
    return (int(rgb[2]), int(rgb[1]), int(rgb[0]))


def _cross(img, uv, colour, half=MARK_CROSS_PX):
    x, y = (int(round(c)) for c in uv)
    for c, t in (((0, 0, 0), 3), (colour, 1)):
        cv2.line(img, (x - half, y), (x + half, y), c, t, cv2.LINE_AA)
        cv2.line(img, (x, y - half), (x, y + half), c, t, cv2.LINE_AA)


def dashed_circle(img, centre, radius, colour, thickness=1, dash_deg=MARK_DASH_DEG, gap_deg=MARK_GAP_DEG):
    """A dashed circle: arcs of ``dash_deg`` separated by ``gap_deg`` degrees, in place."""
    c = tuple(int(round(v)) for v in centre)
    for a in range(0, 360, dash_deg + gap_deg):
        cv2.ellipse(img, c, (radius, radius), 0, a, a + dash_deg, colour, thickness, cv2.LINE_AA)


def draw_target_marks(img, measured, lost=(), label=True):
    """Draw tracked and lost targets over an overlay tile, in place.

    Parameters
    ----------
    img : ndarray (H, W, 3) uint8
    measured : iterable of (target, uv_px (2,), uv_pred_px (2,) or NaN, residual_px, outlier)
        Positions in ``img``'s pixels. A tracked target gets a ring at its measured position,
        coloured by its residual (:func:`mdh_core.show.qc.residual_class_rgb`), a white cross
        where the solution projects it, and its id; an outlier a magenta square and a line to
        the projection.
    lost : iterable of (target, uv_pred_px (2,))
        Targets the tracker lost: a dashed grey ring at the solution's projection.
    label : bool
        Write the ids.
    """
    from mdh_core.show.qc import LOST_MARK_RGB, residual_class_rgb

    h, w = img.shape[:2]

    def inside(uv):
        return np.isfinite(uv).all() and -20 <= uv[0] < w + 20 and -20 <= uv[1] < h + 20

    for tgt, uv in lost:
        if inside(uv):
            dashed_circle(img, uv, MARK_RING_PX, (0, 0, 0), MARK_LINE_PX + 1)
            dashed_circle(img, uv, MARK_RING_PX, _bgr(LOST_MARK_RGB), MARK_LINE_PX)
            if label:
                cv2.putText(img, str(tgt), (int(uv[0]) + MARK_RING_PX + 2, int(uv[1]) + 4), cv2.FONT_HERSHEY_SIMPLEX,
                            MARK_TEXT_SCALE, _bgr(LOST_MARK_RGB), 1, cv2.LINE_AA)
    for tgt, uv, pred, res, outlier in measured:
        uv = np.asarray(uv, float)
        if not inside(uv):
            continue
        colour = _bgr(residual_class_rgb(res, outlier))
        c = (int(round(uv[0])), int(round(uv[1])))
        pred = np.asarray(pred, float)
        if outlier:
            cv2.rectangle(img, (c[0] - MARK_SQUARE_PX, c[1] - MARK_SQUARE_PX),
                          (c[0] + MARK_SQUARE_PX, c[1] + MARK_SQUARE_PX), colour, MARK_LINE_PX, cv2.LINE_AA)
            if inside(pred):
                cv2.line(img, c, (int(round(pred[0])), int(round(pred[1]))), colour, 1, cv2.LINE_AA)
        else:
            cv2.circle(img, c, MARK_RING_PX, colour, MARK_LINE_PX, cv2.LINE_AA)
        if inside(pred):
            _cross(img, pred, MARK_CROSS_BGR)
        if label:
            cv2.putText(img, str(tgt), (c[0] + MARK_RING_PX + 2, c[1] + 4), cv2.FONT_HERSHEY_SIMPLEX,
                        MARK_TEXT_SCALE, colour, 1, cv2.LINE_AA)


def draw_marks_legend(img, outlier_px=None):
    """The key of :func:`draw_target_marks` in the tile's lower left corner, in place (``outlier_px``:
    the solver's rejection threshold, px; None: :data:`~mdh_core.solve.pose.OUTLIER_RESIDUAL_PX`)."""
    from mdh_core.show.qc import (BAD_RGB, FAIR_RGB, GOOD_RGB, LOST_MARK_RGB, OUTLIER_RGB, RESIDUAL_FAIR_PX,
                                  RESIDUAL_GOOD_PX, UNSOLVED_RGB)
    from mdh_core.solve.pose import OUTLIER_RESIDUAL_PX

    items = [("ring", GOOD_RGB, f"residual < {RESIDUAL_GOOD_PX:g} px"),
             ("ring", FAIR_RGB, f"< {RESIDUAL_FAIR_PX:g} px"),
             ("ring", BAD_RGB, f">= {RESIDUAL_FAIR_PX:g} px"),
             ("square", OUTLIER_RGB, f"outlier (> {OUTLIER_RESIDUAL_PX if outlier_px is None else outlier_px:.2g} px"
                                     " / rejected)"),
             ("dash", LOST_MARK_RGB, "lost (at prediction)"),
             ("ring", UNSOLVED_RGB, "no pose"),
             ("cross", MARK_CROSS_BGR[::-1], "solution")]
    h = img.shape[0]
    row_px, x0 = 16, 10
    y0 = h - 8 - row_px * len(items)
    (tw, _), _ = cv2.getTextSize(items[3][2], cv2.FONT_HERSHEY_SIMPLEX, 0.4, 1)
    cv2.rectangle(img, (x0 - 6, y0 - 4), (x0 + 24 + tw + 8, h - 4), (25, 25, 25), -1)
    for k, (kind, rgb, text) in enumerate(items):
        cy = y0 + row_px * k + row_px // 2
        c = (x0 + 8, cy)
        colour = _bgr(rgb)
        if kind == "ring":
            cv2.circle(img, c, 5, colour, 2, cv2.LINE_AA)
        elif kind == "square":
            cv2.rectangle(img, (c[0] - 5, cy - 5), (c[0] + 5, cy + 5), colour, 2, cv2.LINE_AA)
        elif kind == "dash":
            dashed_circle(img, c, 5, colour, 2, 40, 50)
        else:
            _cross(img, c, colour)
        cv2.putText(img, text, (x0 + 22, cy + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1, cv2.LINE_AA)


class Mp4Writer:
    """``cv2.VideoWriter`` (mp4v) into a temporary file beside ``path``, renamed on ``close(ok=True)``.

    The temporary file is named ``.<stem>.mdh<PID>-....mp4`` (a later run removes it if this one is
    killed: :func:`mdh_core.io.tables.remove_stale_temporaries`). OpenCV does not report failed
    writes, so ``close`` checks the finished file (it must open and hold every frame written) before
    renaming it: a full disk leaves no incomplete ``overlay.mp4``; FFmpeg's own messages are kept off
    stderr (:func:`mdh_core.io.video.quiet_stderr`).
    """

    def __init__(self, path, fps, size_wh):
        import os
        import tempfile
        from pathlib import Path

        from mdh_core.errors import MdhError
        from mdh_core.io.tables import temp_prefix, write_error
        from mdh_core.io.video import quiet_stderr

        self.path = Path(path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=temp_prefix(self.path.stem), suffix=".mp4", dir=self.path.parent)
        except OSError as exc:
            raise write_error(self.path, exc) from None
        os.close(fd)
        self.tmp = Path(tmp)
        self.size = tuple(int(x) for x in size_wh)
        self.n_written = 0
        with quiet_stderr():
            self._w = cv2.VideoWriter(str(self.tmp), cv2.VideoWriter_fourcc(*"mp4v"), float(fps), self.size)
        if not self._w.isOpened():
            self.tmp.unlink(missing_ok=True)
            raise MdhError(f"{path}: OpenCV cannot write MP4 (mp4v) on this machine")

    def write(self, img):
        from mdh_core.io.video import quiet_stderr

        if (img.shape[1], img.shape[0]) != self.size:
            img = cv2.resize(img, self.size, interpolation=cv2.INTER_AREA)
        with quiet_stderr():
            self._w.write(img)
        self.n_written += 1

    def _complete(self):
        """The temporary file opens as a video of every frame written (and is on the disk)."""
        import os

        from mdh_core.io.video import quiet_stderr

        fd = os.open(self.tmp, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        with quiet_stderr():
            cap = cv2.VideoCapture(str(self.tmp))
            try:
                n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) if cap.isOpened() else -1
            finally:
                cap.release()
        return n == self.n_written

    def close(self, ok=True):
        import errno
        import os

        from mdh_core.io.tables import _finish, write_error
        from mdh_core.io.video import quiet_stderr

        with quiet_stderr():
            self._w.release()
        if not ok:
            self.tmp.unlink(missing_ok=True)
            return
        try:
            if not self._complete():
                st = os.statvfs(self.tmp.parent)
                full = st.f_bavail * st.f_frsize < 1 << 20
                raise OSError(errno.ENOSPC if full else errno.EIO,
                              "no space left on the device" if full else "the video file is incomplete")
            _finish(self.tmp, self.path)
        except OSError as exc:
            self.tmp.unlink(missing_ok=True)
            raise write_error(self.path, exc) from None
