"""``animation.gif`` and ``overlay.mp4`` of a solved case (software renderer of :mod:`mdh_core.show.render`)."""


import numpy as np

from mdh_core.errors import MdhInputError
from mdh_core.show.render import (Mp4Writer, draw_head_overlay, draw_marks_legend, draw_target_marks, is_closed,
                                  put_label, render_animation_frames, simplify_for_display, write_gif)
from mdh_core.geometry.transforms import apply_transform, invert_transform
from mdh_core.track.prefetch import prefetch_map

#: At most this many frames in the GIF (every k-th frame is drawn), shown at GIF_FRAME_MS each.
GIF_MAX_FRAMES = 200
GIF_FRAME_MS = 40
#: Overlay video: display frame rate and the largest height of the tiled camera views (px).
OVERLAY_FPS = 30
OVERLAY_MAX_HEIGHT = 540
#: At most this many frames in the overlay video (every k-th frame is drawn, :func:`overlay_step`):
#: 500 frames at OVERLAY_FPS is a 17 s slow motion of a 1000-frame (1 s at 1000 fps) test, every
#: second frame; each frame is still in tracks.csv, tracking_qc.csv and ``mdh frames``.
OVERLAY_MAX_FRAMES = 500
#: Overlay frames read and scaled ahead of the drawing, in a background thread.
OVERLAY_PREFETCH_FRAMES = 4
#: The overlay's head is drawn with about this many faces: in a 540-px tile of a 1024-px camera the
#: head is ~100 px across, ~10 px^2 per front face; the outline stays smooth. The painter's loop
#: costs per face, and halving from 3000 halved the overlay's drawing time (issue 21).
OVERLAY_FACES_HEAD = 1500


def _closest_rows(distances, body):
    """frame -> list of (object, distance_mm, p_body (3,), p_obj (3,)) for one body."""
    out = {}
    if distances is None:
        return out
    m = distances.body == body
    for f, o, d, a, b in zip(distances.frame[m], distances.object[m], distances.distance_mm[m],
                             distances.body_xyz_mm[m], distances.object_xyz_mm[m]):
        out.setdefault(int(f), []).append((str(o), float(d), a, b))
    return out


def _labels(rows, time_ms, colours):
    lines = [f"t = {time_ms:7.1f} ms"]
    for o, d, _, _ in rows:
        lines.append((f"{o}: {d:6.1f} mm", colours[o]))
    return lines


def _object_colours(case):
    from mdh_core.show.render import object_colour
    return {name: object_colour(k) for k, name in enumerate(case.objects)}


def _load_mesh(path):
    import trimesh

    m = trimesh.load(path, force="mesh")
    return np.asarray(m.vertices, dtype=float), np.asarray(m.faces, dtype=np.int64)


def write_animation(case, body, pose, distances, out_path, size_wh=(640, 480), progress=None, heat=None):
    """The head moving relative to the static car, with the closest-point lines and labels.

    With ``heat`` (``mdh_core.io.vertex_distance.VertexDistances`` of ``body``) the head is coloured
    by its distance heat map and a distance-time graph runs under the view (:mod:`mdh_core.show.heat`).

    Parameters
    ----------
    case : Case
    body : str
    pose : PoseTrack of the body
    distances : DistanceRows or None
    out_path : path of the GIF
    """
    spec = case.bodies[body]
    if spec.mesh is None:
        raise MdhInputError(f"{case.path}: body {body!r} has no mesh to animate")
    if heat is not None:
        from mdh_core.show.heat import write_heat_animation
        return write_heat_animation(case, body, pose, distances, heat, out_path, size_wh, progress,
                                    GIF_MAX_FRAMES, GIF_FRAME_MS)
    hv, hf = _load_mesh(spec.mesh)
    objects = {name: _load_mesh(o.mesh) for name, o in case.objects.items()}
    step = max(1, int(np.ceil(len(pose) / GIF_MAX_FRAMES)))
    idx = np.arange(0, len(pose), step)
    rows = _closest_rows(distances, body)
    colours = _object_colours(case)
    labels = [_labels(rows.get(int(pose.frame[i]), []), float(case.time_ms(pose.frame[i])), colours) for i in idx]
    gaps = [[(a, b, colours[o]) for o, _, a, b in rows.get(int(pose.frame[i]), [])] for i in idx]
    frames = []
    it = progress(range(len(idx)), total=len(idx), desc="animation") if progress else None
    it = iter(it) if it is not None else None

    def keep(img):
        frames.append(img)
        if it is not None:
            next(it, None)

    render_animation_frames(hv, hf, objects, pose.T_car_from_body[idx], labels, gaps, size_wh,
                            frame_callback=keep)
    write_gif(out_path, frames, GIF_FRAME_MS)
    return len(frames)


def _qc_by_camera_frame(qc):
    """(camera, case frame) -> observation indices of a TrackingQC (empty without one)."""
    if qc is None or not len(qc):
        return {}
    order = np.lexsort((qc.frame, qc.camera.astype(str)))
    out = {}
    for i in order:
        out.setdefault((qc.camera[i], int(qc.frame[i])), []).append(i)
    return out


def _scaled_uv(uv, s):
    """Video pixels -> overlay pixels of an image resized by ``s`` (pixel centres kept)."""
    return s * (np.asarray(uv, float) + 0.5) - 0.5


def overlay_step(n_frames, max_frames=None):
    """Frame stride of ``overlay.mp4``: every frame up to :data:`OVERLAY_MAX_FRAMES`, else every k-th.

    Parameters
    ----------
    n_frames : int
        Case frames all cameras have.
    max_frames : int, optional
        Default :data:`OVERLAY_MAX_FRAMES`.

    Returns
    -------
    int
        ``ceil(n_frames / max_frames)``, at least 1.
    """
    cap = OVERLAY_MAX_FRAMES if max_frames is None else int(max_frames)
    return max(1, -(-int(n_frames) // cap))


def write_overlay(case, body, pose, camera_poses, distances, out_path, progress=None, frame_step=None, qc=None,
                  stills=None):
    """The head drawn over each camera's video, cameras side by side, as MP4.

    With ``qc`` every tracked target is marked where it was measured (a ring coloured by its
    residual, a cross where the solution projects it, outliers as squares) and the lost ones at
    their prediction (dashed grey rings), with a key (:func:`mdh_core.show.render.draw_target_marks`).

    Each frame is read once per camera and scaled to the tile size while still grey (one channel)
    by :func:`_overlay_base`, in a background thread, while :func:`_overlay_tile` draws the
    previous frames; the tiles are encoded once, in order, in a third thread while the next
    frame is drawn.

    Parameters
    ----------
    case : Case (cameras need videos)
    body : str
    pose : PoseTrack
    camera_poses : dict camera -> PoseTrack of ``T_car_from_cam``
    distances : DistanceRows or None
    out_path : path of the MP4
    frame_step : int, optional
        Draw every this many frames; default :func:`overlay_step` (every frame up to
        :data:`OVERLAY_MAX_FRAMES` frames).
    qc : mdh_core.show.qc.TrackingQC, optional
        The observations and lost targets to mark.
    stills : dict case frame -> path, optional
        Also write these frames of the video as PNG images (atomically), drawn as the video's
        frames are, also when the stride skips them in the video.

    Returns
    -------
    int
        Frames written to the video: every ``frame_step``-th of the case frames every camera's
        video has (camera ``c`` shows its video frame ``case frame - frame_shift_c``,
        :mod:`mdh_core.io.timing`).
    """
    from concurrent.futures import ThreadPoolExecutor

    from mdh_core.io.video import open_video

    spec = case.bodies[body]
    if spec.mesh is None:
        raise MdhInputError(f"{case.path}: body {body!r} has no mesh to draw")
    hv, hf = _load_mesh(spec.mesh)
    hv, hf = simplify_for_display(hv, hf, OVERLAY_FACES_HEAD)
    cams = [c for c in case.cameras if case.cameras[c].video is not None and c in camera_poses]
    if not cams:
        raise MdhInputError(f"{case.path}: no camera has both a video and a solved orientation")
    readers = {c: open_video(case.cameras[c].video) for c in cams}
    try:
        sizes = {c: readers[c].image_size for c in cams}
        h = min(OVERLAY_MAX_HEIGHT, max(s[1] for s in sizes.values()))
        widths = {c: int(round(sizes[c][0] * h / sizes[c][1])) for c in cams}
        total_w = sum(widths.values())
        total_w += total_w % 2
        ctx = dict(case=case, cams=cams, readers=readers, h=h, widths=widths, pose=pose,
                   pose_idx={int(f): i for i, f in enumerate(pose.frame)},
                   cam_poses=camera_poses,
                   cam_idx={c: {int(f): i for i, f in enumerate(camera_poses[c].frame)} for c in cams},
                   rows=_closest_rows(distances, body), colours=_object_colours(case), qc=qc,
                   marks=_qc_by_camera_frame(qc), shift={c: case.cameras[c].frame_shift for c in cams},
                   tris=hv[hf], closed=is_closed(hf))
        shift = ctx["shift"]
        first = max(shift.values())
        last = min(shift[c] + len(readers[c]) for c in cams)
        step = overlay_step(last - first) if frame_step is None else int(frame_step)
        frames = range(first, last, step)
        extra = sorted(f for f in (stills or {}) if first <= f < last and (f - first) % step)

        def bases(f):
            return [_overlay_base(ctx, c, f) for c in cams]

        def composed(f, tiles):
            frame = np.concatenate([_overlay_tile(ctx, c, f, img) for c, img in zip(cams, tiles)], axis=1)
            if frame.shape[1] != total_w:
                frame = np.concatenate([frame, np.zeros((h, total_w - frame.shape[1], 3), np.uint8)], axis=1)
            return frame

        writer = Mp4Writer(out_path, OVERLAY_FPS, (total_w, h))
        ok = False
        try:
            # the frames are read and scaled in a background thread (GIL released) while this one draws
            it = prefetch_map(bases, frames, OVERLAY_PREFETCH_FRAMES, name="mdh-overlay-reader")
            if progress:
                it = progress(it, total=len(frames), desc="overlay")
            # each frame is encoded in another thread (cv2 releases the GIL) while the next is drawn;
            # one frame in flight keeps them in order and an encoding error is raised here
            with ThreadPoolExecutor(1, thread_name_prefix="mdh-overlay-writer") as encoder:
                pending = None
                for f, tiles in it:
                    frame = composed(f, tiles)
                    if pending is not None:
                        pending.result()
                    pending = encoder.submit(writer.write, frame)
                    if stills and f in stills:
                        _write_png(stills[f], frame)
                if pending is not None:
                    pending.result()
            for f in extra:
                _write_png(stills[f], composed(f, bases(f)))
            ok = True
        finally:
            writer.close(ok)
    finally:
        for r in readers.values():
            r.close()
    return len(frames)


def _overlay_base(ctx, c, f):
    """Camera ``c``'s video frame at case frame ``f``, scaled to its tile (BGR uint8)."""
    reader = ctx["readers"][c]
    return display_tile(reader.read(f - ctx["shift"][c]), reader.bit_depth, (ctx["widths"][c], ctx["h"]))


def _overlay_tile(ctx, c, f, img):
    """Draw camera ``c``'s tile of overlay frame ``f`` (case frame) on ``img`` (its
    :func:`_overlay_base`, modified and returned): the head at its solved pose, the closest-point
    lines, the QA marks and the label."""
    case, w = ctx["case"], ctx["widths"][c]
    reader = ctx["readers"][c]
    shift = ctx["shift"][c]
    sc = w / reader.image_size[0]
    cal = case.cameras[c].calibration
    K = scaled_K(cal.K, sc)
    lines = [f"{c}  frame {f - shift}  t = {float(case.time_ms(f)):.1f} ms"]
    pose_idx, cam_idx = ctx["pose_idx"], ctx["cam_idx"][c]
    if f in pose_idx and f in cam_idx:
        T_cam_from_car = invert_transform(ctx["cam_poses"][c].T_car_from_body[cam_idx[f]])
        T = T_cam_from_car @ ctx["pose"].T_car_from_body[pose_idx[f]]
        gap = []
        for o, d, a, b in ctx["rows"].get(f, []):
            lines.append((f"{o}: {d:.1f} mm", ctx["colours"][o]))
            pa, pb = apply_transform(T_cam_from_car, np.array([a, b]))
            gap.append((pa, pb, ctx["colours"][o]))
        draw_head_overlay(img, ctx["tris"], T, K, cal.dist, (), gap, closed=ctx["closed"])
    else:
        lines.append("head pose not solved in this frame")
    qc = ctx["qc"]
    if qc is not None:
        _draw_marks(img, qc, ctx["marks"].get((c, f), ()), qc.lost_pred.get((c, f), ()), sc,
                    legend=c == ctx["cams"][0])
    put_label(img, lines, scale=0.6)
    return img


def _write_png(path, image_bgr):
    """One BGR image as PNG, atomically."""
    import cv2

    from mdh_core.io.tables import atomic_output_path

    with atomic_output_path(path) as tmp:
        if not cv2.imwrite(str(tmp), image_bgr):
            raise MdhInputError(f"{path}: cannot write the PNG")


def _draw_marks(img, qc, idx, lost, s, legend=True):
    """The QA marks of one tile: observations ``idx`` of ``qc`` and ``lost`` predictions, scaled by
    ``s``; with ``legend`` their key (drawn in the first camera's tile only)."""
    measured = [(qc.target[i], _scaled_uv(qc.uv_px[i], s), _scaled_uv(qc.uv_pred_px[i], s), qc.residual_px[i],
                 bool(qc.outlier[i])) for i in idx]
    draw_target_marks(img, measured, [(t, _scaled_uv(uv, s)) for t, uv in lost])
    if legend:
        draw_marks_legend(img, qc.outlier_px)


def scaled_K(K, s):
    """Camera matrix of the image resized by ``s`` (pixel centres: ``u' = s (u + 0.5) - 0.5``)."""
    K2 = np.array(K, dtype=float)
    K2[0, 0] *= s
    K2[1, 1] *= s
    K2[0, 2] = s * (K2[0, 2] + 0.5) - 0.5
    K2[1, 2] = s * (K2[1, 2] + 0.5) - 0.5
    return K2


def display_tile(img, bit_depth, size_wh):
    """Native video frame (mono or RGB, 8 or 16 bit) -> BGR uint8 of ``size_wh`` for drawing.

    Scaled (``cv2.INTER_AREA``) while still one channel and native depth, then mapped to 8 bit
    (``value * 255 / (2**bit_depth - 1)``, rounded, saturated) and to BGR: three times fewer samples
    to resize than scaling the BGR image.

    Parameters
    ----------
    img : ndarray, shape (H, W) or (H, W, 3) RGB, uint8 or uint16
    bit_depth : int
        Significant bits of the samples.
    size_wh : (int, int)
        Output width and height, px.

    Returns
    -------
    ndarray of uint8, shape (size_wh[1], size_wh[0], 3), BGR
    """
    import cv2

    a = np.asarray(img)
    if (a.shape[1], a.shape[0]) != tuple(size_wh):
        a = cv2.resize(a, tuple(int(x) for x in size_wh), interpolation=cv2.INTER_AREA)
    if a.dtype != np.uint8:
        a = cv2.convertScaleAbs(a, alpha=255.0 / (2 ** int(bit_depth or 16) - 1))
    if a.ndim == 2:
        return cv2.cvtColor(a, cv2.COLOR_GRAY2BGR)
    return cv2.cvtColor(a, cv2.COLOR_RGB2BGR)
