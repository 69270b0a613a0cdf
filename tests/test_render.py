"""Software renderer: pixels where the projection says, decimation, GIF/MP4 outputs."""

import cv2
import numpy as np
import pytest
import trimesh

from mdh_core.geometry.camera import project_points
from mdh_core.show.render import (Mp4Writer, draw_head_overlay, draw_meshes, facing_camera, is_closed,
                             simplify_for_display, write_gif)
from mdh_core.geometry.transforms import transform_from

K = np.array([[500.0, 0, 159.5], [0, 500.0, 119.5], [0, 0, 1]])


def test_triangle_lands_where_projected():
    """Painted pixels = pixel centres inside the projected triangle, up to a 1-px boundary band."""
    img = np.zeros((240, 320, 3), np.uint8)
    tri = np.array([[[-60.0, -50, 1000], [70, -40, 1000], [5, 65, 1000]]])
    draw_meshes(img, tri, np.array([[255, 255, 255]]), K)
    uv = project_points(tri[0], K, np.zeros(5))
    poly = uv.astype(np.float32).reshape(-1, 1, 2)
    yy, xx = np.mgrid[0:240, 0:320]
    # cv2.pointPolygonTest: signed distance of each pixel centre, positive inside
    inside_dist = -np.array([cv2.pointPolygonTest(poly, (float(x), float(y)), True)
                             for x, y in zip(xx.ravel(), yy.ravel())]).reshape(240, 320)
    painted = img[:, :, 0] > 0
    assert painted[inside_dist < -1.0].all()          # px: every pixel well inside is painted
    assert not painted[inside_dist > 1.0].any()       # px: nothing well outside is painted


def test_painter_order_near_over_far():
    img = np.zeros((240, 320, 3), np.uint8)
    far = np.array([[-50.0, -50, 2000], [50, -50, 2000], [0, 50, 2000]])
    near = far * [0.5, 0.5, 0.5]
    draw_meshes(img, np.stack([near, far]), np.array([[0, 0, 255], [255, 0, 0]]), K)
    assert tuple(img[120, 160]) == (0, 0, 255)     # the near (red) triangle covers the centre


def test_decimation_and_closed():
    m = trimesh.creation.icosphere(subdivisions=5, radius=100)
    v, f = simplify_for_display(m.vertices, m.faces, 2000)
    assert len(f) <= 2300 and len(f) > 500
    assert np.abs(np.linalg.norm(v, axis=1) - 100).max() < 5.0   # mm: still the sphere
    assert is_closed(m.faces) and not is_closed(m.faces[:-1])
    tris_cam = m.vertices[m.faces] + [0, 0, 1000]
    front = facing_camera(tris_cam)
    assert 0.4 < front.mean() < 0.6


def test_overlay_silhouette_matches_projection():
    m = trimesh.creation.icosphere(subdivisions=3, radius=80)
    img = np.full((240, 320, 3), 90, np.uint8)
    T = transform_from(np.eye(3), [10.0, -5.0, 1500.0])
    dist = np.array([-0.1, 0.02, 0, 0, 0])
    mask = draw_head_overlay(img, m.vertices[m.faces], T, K, dist, ["t = 1 ms"], closed=True)
    # every mesh vertex projects inside (or on the 1-px edge of) the silhouette
    uv = project_points(m.vertices + T[:3, 3], K, dist)
    inside = cv2.dilate(mask, np.ones((3, 3), np.uint8))[np.round(uv[:, 1]).astype(int), np.round(uv[:, 0]).astype(int)]
    assert inside.min() == 255
    # and the silhouette's area is the projected disc's (radius ~ f r / z)
    r_px = 500 * 80 / 1500
    assert (mask > 0).sum() == pytest.approx(np.pi * r_px**2, rel=0.08)


#: Mean error of a GIF's smoothed shading, DN.
GIF_SHADE_DN = 1.2


def test_gif_keeps_smooth_shading(tmp_path):
    """A shaded two-colour gradient with more shades than the palette holds comes back, as the eye
    averages it (a 1.5 px Gaussian), within GIF_SHADE_DN on average (error diffusion keeps the local
    mean; the undithered palette's flat patches missed by more)."""
    from PIL import Image
    yy, xx = np.mgrid[0:120, 0:160] / np.array([119.0, 159.0])[:, None, None]
    a, b = np.array([200.0, 80.0, 30.0]), np.array([40.0, 180.0, 90.0])       # BGR ends of the ramp
    img = (a * (1 - xx[..., None]) + b * xx[..., None]) * (0.4 + 0.6 * yy[..., None])
    frames = [np.clip(img + 3 * k, 0, 255).astype(np.uint8) for k in range(3)]
    write_gif(tmp_path / "g.gif", frames)
    im = Image.open(tmp_path / "g.gif")
    for k in range(3):
        im.seek(k)
        back = cv2.cvtColor(np.asarray(im.convert("RGB")), cv2.COLOR_RGB2BGR).astype(float)
        err = np.abs(cv2.GaussianBlur(back, (0, 0), 1.5) - cv2.GaussianBlur(frames[k].astype(float), (0, 0), 1.5))
        assert err.mean() < GIF_SHADE_DN


def test_gif_and_mp4_frame_counts(tmp_path):
    from PIL import Image
    frames = [np.full((48, 64, 3), 20 * i, np.uint8) for i in range(5)]
    write_gif(tmp_path / "a.gif", frames)
    im = Image.open(tmp_path / "a.gif")
    assert im.n_frames == 5
    w = Mp4Writer(tmp_path / "v.mp4", 30, (64, 48))
    for f in frames:
        w.write(f)
    w.close()
    assert int(cv2.VideoCapture(str(tmp_path / "v.mp4")).get(cv2.CAP_PROP_FRAME_COUNT)) == 5
    w = Mp4Writer(tmp_path / "x.mp4", 30, (64, 48))
    w.write(frames[0])
    w.close(ok=False)
    assert not (tmp_path / "x.mp4").exists() and not list(tmp_path.glob(".x*"))



def _draw_meshes_whole_image(image, tris_cam, colours_bgr, K, scale=1.0, alpha=1.0):
    """Reference of draw_meshes' box cropping: the painter's loop, mask and blend over the whole image."""
    uv = project_points(tris_cam.reshape(-1, 3), K, np.zeros(5)).reshape(-1, 3, 2) * scale + (scale - 1) / 2.0
    h, w = image.shape[:2]
    on = (uv[..., 0].max(axis=1) >= 0) & (uv[..., 1].max(axis=1) >= 0) & (uv[..., 0].min(axis=1) < w) & (
        uv[..., 1].min(axis=1) < h)                      # triangles off the image are not drawn
    tris_cam, colours_bgr, uv = tris_cam[on], np.asarray(colours_bgr)[on], uv[on]
    order = np.argsort(-tris_cam[:, :, 2].mean(axis=1), kind="stable")
    pts = np.round(uv[order] * 16).astype(np.int32)
    layer = image.copy()
    mask = np.zeros(image.shape[:2], np.uint8)
    for p, c in zip(pts, np.asarray(colours_bgr, float)[order].tolist()):
        cv2.fillConvexPoly(layer, p, c, cv2.LINE_8, 4)
    cv2.fillPoly(mask, list(pts), 255, cv2.LINE_8, 4)
    if alpha == 1.0:
        return layer, mask
    m = mask > 0
    out = image.copy()
    out[m] = (alpha * layer[m] + (1 - alpha) * image[m]).astype(np.uint8)
    return out, mask


@pytest.mark.parametrize("alpha, scale", [(1.0, 1.0), (0.35, 1.0), (1.0, 2.0)])
def test_draw_meshes_box_equals_whole_image(alpha, scale):
    """draw_meshes paints and blends only in the triangles' bounding box: the same pixels and mask
    as over the whole image, also for triangles cut by the image's edges."""
    rng = np.random.default_rng(3)
    img = rng.integers(0, 256, (240 * int(scale), 320 * int(scale), 3), dtype=np.uint8)
    for centre in ([0.0, 0.0, 1000.0], [330.0, 0.0, 1000.0], [-310.0, -230.0, 1000.0]):   # inside, cut by edges
        tris = np.asarray(centre) + rng.normal(0, 40, (60, 3, 3))
        cols = rng.uniform(0, 255, (60, 3))
        ref, ref_mask = _draw_meshes_whole_image(img, tris, cols, K, scale, alpha)
        got = img.copy()
        mask = draw_meshes(got, tris, cols, K, scale=scale, alpha=alpha)
        np.testing.assert_array_equal(got, ref)
        np.testing.assert_array_equal(mask, ref_mask)
        assert 0 < (mask > 0).sum() < mask.size


def test_incremental_animation_equals_painting_everything():
    """The GIF's incremental drawing (car parts painted once) gives the pixels of painting every
    triangle every frame, with car parts behind, around and in front of the head."""
    from mdh_core.show.render import render_animation_frames

    head = trimesh.creation.icosphere(subdivisions=3, radius=80)
    ring = trimesh.creation.annulus(r_min=120, r_max=160, height=30)
    plate = trimesh.creation.box(extents=(20, 400, 400))
    plate.apply_translation((-250, 0, 0))
    objects = {"ring": (np.asarray(ring.vertices), np.asarray(ring.faces)),
               "plate": (np.asarray(plate.vertices), np.asarray(plate.faces))}
    T = np.stack([transform_from(np.eye(3), [x, 10.0 * k, 0.0]) for k, x in enumerate(np.linspace(-150, 150, 7))])
    labels = [[f"frame {k}"] for k in range(len(T))]
    gaps = [[(np.array([x, 0, 0]), np.array([x + 50, 0, 0]))] for x in np.linspace(-150, 150, 7)]
    frames = {True: [], False: []}
    for inc in (True, False):
        render_animation_frames(head.vertices, head.faces, objects, T, labels, gaps, size_wh=(160, 120),
                                frame_callback=frames[inc].append, incremental=inc)
    assert len(frames[True]) == len(frames[False]) == len(T)
    for a, b in zip(frames[True], frames[False]):
        np.testing.assert_array_equal(a, b)
    assert len({f.tobytes() for f in frames[True]}) == len(T)         # the head moves


def test_overlay_stride_and_tile():
    from mdh_core.show.pictures import OVERLAY_MAX_FRAMES, display_tile, overlay_step

    assert [overlay_step(n) for n in (2, 60, OVERLAY_MAX_FRAMES, OVERLAY_MAX_FRAMES + 1, 1000, 1001)] == \
        [1, 1, 1, 2, 2, 3]
    assert overlay_step(1000, max_frames=100) == 10
    # 12-bit frame -> BGR tile: area-averaged, then value * 255 / 4095, rounded (independent reference)
    rng = np.random.default_rng(0)
    img = rng.integers(0, 4096, (64, 80)).astype(np.uint16)
    tile = display_tile(img, 12, (40, 32))
    ref = img.reshape(32, 2, 40, 2).mean(axis=(1, 3)) * 255.0 / 4095.0
    assert tile.shape == (32, 40, 3) and tile.dtype == np.uint8
    assert (tile[:, :, 0] == tile[:, :, 2]).all()
    # DN (8 bit): the 16-bit resize rounds to a whole 12-bit value (0.5 * 255 / 4095), then the 8-bit rounding
    assert np.abs(tile[:, :, 1].astype(float) - ref).max() <= 0.5 + 0.5 * 255 / 4095 + 1e-9
    assert display_tile(np.full((4, 4), 4095, np.uint16), 12, (4, 4)).min() == 255


def test_view_of_surfaces_in_contact_is_finite():
    """A zero gap (head touching a part) has no gap direction: the view looks across the line from
    the head to the contact instead (was a 0 / 0 and a "K: non-finite" error)."""
    from mdh_core.show.render import frame_view, render_animation_frames

    head = trimesh.creation.icosphere(subdivisions=2, radius=80)
    ring = trimesh.creation.annulus(r_min=120, r_max=160, height=30)
    objects = {"ring": (np.asarray(ring.vertices), np.asarray(ring.faces))}
    contact = np.array([80.0, 0.0, 0.0])
    hull = np.asarray(head.vertices)
    T_cam, K = frame_view(hull, contact, contact, np.asarray(ring.vertices)[ring.faces], (160, 120))
    assert np.all(np.isfinite(T_cam)) and np.all(np.isfinite(K))
    # the contact point lies inside the image
    p = T_cam[:3, :3] @ contact + T_cam[:3, 3]
    uv = (K @ (p / p[2]))[:2]
    assert p[2] > 0 and 0 <= uv[0] < 160 and 0 <= uv[1] < 120
    frames = []
    render_animation_frames(head.vertices, head.faces, objects, np.eye(4)[None], [["f0"]],
                            [[(contact, contact)]], size_wh=(160, 120), frame_callback=frames.append)
    assert len(frames) == 1 and frames[0].std() > 0
