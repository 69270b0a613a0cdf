"""Make docs/img/blender_overlay.png and docs/img/blender_panel.png, and time the engines.

Usage: ``.venv/bin/python blender_addon/make_screenshots.py [--out docs/img] [--no-timing] [--panel-only]``

* Overlay: the default synthetic case (``synthetic.fastcase.SynthSpec()``: 2 cameras,
  1024 x 1024 px, OpenCV distortion) with a synthetic "video" for ``cam_0`` drawn here with
  numpy/OpenCV: a grey gradient and every visible target at its exact (distorted) projection
  from ``truth/tracks.csv`` (car targets white, head targets black). Results = the truth poses
  and camera poses; distances from ``mdh_core.distance.engine``. The frame of minimum distance is
  rendered through ``blender_addon_command`` (Cycles), so the black head-target dots must lie
  on the rendered head. The generator's noisy ``tracks.csv`` in the results gives the target
  marks (``mdh_core.show.marks``: rings at the tracked positions coloured by their residual
  against the truth poses, crosses at the projections, dashed rings where a target has no row).
* Panel: the bpy module has no windows, so no real screenshot can be taken. The panel's own
  ``draw_panel(layout, scene)`` is run against a layout object that records every row, property
  (with its RNA name and current value), operator and label, and the recording is drawn with
  Pillow in Blender's default dark theme colours. Same content and order as in Blender; the
  widget look is an approximation.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "scripts"))


def make_case(out):
    from mdh_core.io import tables
    from mdh_core.geometry import transforms
    from mdh_core.geometry.camera import load_camera_json
    from mdh_core.pipeline.commands import distance_command
    from synthetic.fastcase import SynthSpec, make_case as synth
    from synthetic.meshes import steering_wheel_rim_mesh

    case = synth(SynthSpec(), out / "case")
    spec = SynthSpec()
    w, h = spec.image_size
    tracks = tables.read_tracks(out / "case" / "truth" / "tracks.csv")
    vid = out / "case" / "video" / "cam_0"
    vid.mkdir(parents=True)
    yy, xx = np.mgrid[0:h, 0:w]
    base = np.dstack([70 + 40 * xx / w, 75 + 30 * yy / h, 80 + 0 * xx]).astype(np.uint8)
    cam = load_camera_json(out / "case" / "calib" / "cam_0.json")
    T_cams = tables.read_camera_poses(out / "case" / "truth" / "cameras.csv")["cam_0"].T_car_from_body
    wheel = steering_wheel_rim_mesh()
    for f in range(spec.n_frames):
        img = base.copy()
        # the steering wheel as the video would show it (exact distorted projection, flat grey)
        pts_cam = transforms.apply_transform(transforms.invert_transform(T_cams[f]), wheel.vertices)
        uv, _ = cv2.projectPoints(pts_cam, np.zeros(3), np.zeros(3), cam.K, np.asarray(cam.dist))
        for tri in np.round(uv[:, 0][wheel.faces] * 16).astype(np.int32):
            cv2.fillConvexPoly(img, tri, (40, 40, 45), cv2.LINE_AA, shift=4)
        m = (tracks.frame == f) & (tracks.camera == "cam_0")
        for t, (u, v) in zip(tracks.target[m], tracks.uv_px[m]):
            colour = (0, 0, 0) if t.startswith("H") else (255, 255, 255)
            cv2.circle(img, (int(round(u * 16)), int(round(v * 16))), 6 * 16, colour, -1, cv2.LINE_AA, shift=4)
        cv2.imwrite(str(vid / f"frame_{f:06d}.png"), img)
    text = case.read_text().replace('calibration = "calib/cam_0.json"\n',
                                    'calibration = "calib/cam_0.json"\nvideo = "video/cam_0"\n')
    case.write_text(text)
    res = out / "results"
    res.mkdir()
    shutil.copy(out / "case" / "truth" / "poses.csv", res / "poses.csv")
    shutil.copy(out / "case" / "truth" / "cameras.csv", res / "cameras.csv")
    shutil.copy(out / "case" / "tracks.csv", res / "tracks.csv")  # the generator's noisy tracks: target marks
    rows = distance_command(case, res / "poses.csv", res)
    return case, res, int(rows.frame[np.argmin(rows.distance_mm)])


# ----------------------------------------------------------------------------- panel drawing
class Recorder:
    """Stands in for ``bpy.types.UILayout``: records what the panel draws."""

    def __init__(self, kind="column", items=None):
        self.kind, self.items = kind, [] if items is None else items

    def _child(self, kind):
        child = Recorder(kind)
        self.items.append(child)
        return child

    def column(self, align=False):
        return self._child("column")

    def row(self, align=False):
        return self._child("row")

    def box(self):
        return self._child("box")

    def prop(self, data, name, text=None):
        rna = data.bl_rna.properties[name]
        value = getattr(data, name)
        if rna.type == "ENUM":
            value = next((i.name for i in rna.enum_items if i.identifier == value), value) if value else ""
            if not value:
                try:  # dynamic enum (camera): its first item
                    value = data.bl_rna.properties[name].enum_items_static[0].name
                except (IndexError, AttributeError):
                    value = str(getattr(data, name))
        self.items.append(("prop", rna.name if text is None else text, value, rna.type))

    def operator(self, idname, icon=None, text=None):
        import bpy

        mod, op = idname.split(".")
        label = text or getattr(getattr(bpy.ops, mod), op).get_rna_type().name
        self.items.append(("operator", label))

    def label(self, text=""):
        self.items.append(("label", text))

    def header(self, text):
        """A sub-panel's header (``bl_parent_id``): Blender draws it as a collapsible bar."""
        self.items.append(("header", text))


def draw_recording(rec, path, width=360):
    from PIL import Image, ImageDraw, ImageFont

    import matplotlib

    font_path = Path(matplotlib.__file__).parent / "mpl-data" / "fonts" / "ttf" / "DejaVuSans.ttf"
    font = ImageFont.truetype(str(font_path), 13)
    bold = ImageFont.truetype(str(font_path.with_name("DejaVuSans-Bold.ttf")), 13)
    img = Image.new("RGB", (width, 900), (48, 48, 48))
    d = ImageDraw.Draw(img)
    d.rectangle([0, 0, width, 28], fill=(61, 61, 61))
    d.text((12, 7), "\u25be  MDH", font=bold, fill=(230, 230, 230))
    y = [38]
    row_h = 24

    def widget(x0, x1, item):
        kind = item[0]
        top, bot = y[0], y[0] + row_h - 4
        if kind == "header":
            d.rectangle([x0 - 10, top - 2, x1 + 10, bot + 2], fill=(61, 61, 61))
            d.text((x0 + 2, top + 3), "\u25be  " + item[1], font=bold, fill=(230, 230, 230))
        elif kind == "operator":
            d.rounded_rectangle([x0, top, x1, bot], 4, fill=(84, 84, 84), outline=(30, 30, 30))
            tw = d.textlength(item[1], font=font)
            d.text(((x0 + x1 - tw) / 2, top + 3), item[1], font=font, fill=(230, 230, 230))
        elif kind == "label":
            d.text((x0 + 4, top + 3), item[1], font=font, fill=(220, 220, 220))
        else:
            _, name, value, typ = item
            split = x0 + (0.38 * (x1 - x0) if name else 0)
            if name:
                tw = d.textlength(name, font=font)
                d.text((split - tw - 6, top + 3), name, font=font, fill=(200, 200, 200))
            fill = (29, 29, 29) if typ in ("STRING", "ENUM") else (84, 84, 84)
            d.rounded_rectangle([split, top, x1, bot], 4, fill=fill, outline=(30, 30, 30))
            if typ == "FLOAT" and isinstance(value, float) and 0 <= value <= 1:  # factor slider
                d.rounded_rectangle([split, top, split + value * (x1 - split), bot], 4, fill=(71, 114, 179))
            text = f"{value:.3f}" if isinstance(value, float) else str(value)
            if typ == "STRING" and len(text) > 30:
                text = "\u2026" + text[-29:]
            if typ == "ENUM":
                text += "  \u25be"
            d.text((split + 6, top + 3), text, font=font, fill=(230, 230, 230))

    def walk(node, x0, x1):
        if node.kind == "row":
            leaves = [i for i in node.items if not isinstance(i, Recorder)]
            n = max(1, len(leaves))
            step = (x1 - x0) / n
            for k, item in enumerate(leaves):
                widget(x0 + k * step + (2 if k else 0), x0 + (k + 1) * step, item)
            y[0] += row_h
            return
        if node.kind == "box":
            start = y[0]
            y[0] += 6
            for item in node.items:
                walk(item, x0 + 8, x1 - 8) if isinstance(item, Recorder) else (widget(x0 + 8, x1 - 8, item), y.__setitem__(0, y[0] + row_h - 4))
            d.rounded_rectangle([x0, start, x1, y[0] + 4], 5, outline=(70, 70, 70))
            y[0] += 12
            return
        for item in node.items:
            if isinstance(item, Recorder):
                walk(item, x0, x1)
            else:
                widget(x0, x1, item)
                y[0] += row_h
        y[0] += 6

    walk(rec, 10, width - 10)
    img.crop((0, 0, width, y[0] + 6)).save(path, optimize=True)


def _draw_panel(scene, f_min, out):
    """docs/img/blender_panel.png: the MDH panel and its Review movie sub-panel, as recorded."""
    scene.frame_set(f_min)
    scene.mdh.case_path, scene.mdh.results_dir = "//sled_042/case.toml", "//sled_042/results/"
    scene.mdh.output_path = "//overlay.mp4"
    sys.path.insert(0, str(ROOT / "blender_addon"))
    from mdh_blender import panel, review_ops

    rec = Recorder()
    panel.draw_panel(rec, scene)
    scene.mdh_review.output_path = "//review.mp4"
    sub = rec.column()
    sub.header(review_ops.MDH_PT_review.bl_label)  # the sub-panel under MDH (bl_parent_id)
    review_ops.draw_review_panel(sub, scene)
    draw_recording(rec, out / "blender_panel.png")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "docs" / "img"))
    ap.add_argument("--no-timing", action="store_true")
    ap.add_argument("--panel-only", action="store_true", help="only blender_panel.png (the case is imported, not rendered)")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="mdh_shots_prefs_"))
    from synthetic.overlay import blender_addon_command

    with tempfile.TemporaryDirectory(prefix="mdh_shots_") as tmp:
        tmp = Path(tmp)
        t = time.perf_counter()
        case, res, f_min = make_case(tmp)
        print(f"case + video + distances: {time.perf_counter() - t:.1f} s; minimum distance at frame {f_min}")
        t = time.perf_counter()
        if args.panel_only:
            from synthetic.overlay import _call, ensure_addon

            bpy = ensure_addon()
            bpy.ops.wm.read_homefile(use_empty=True)
            _call(bpy.ops.mdh.import_case, case_path=str(Path(case).resolve()), results_dir=str(Path(res).resolve()))
            _draw_panel(bpy.context.scene, f_min, out)
            print(f"wrote {out / 'blender_panel.png'}")
            return
        blender_addon_command(case, res, tmp / "shot", camera="cam_0", frames=(f_min, f_min), engine="CYCLES",
                              samples=8, opacity=0.7)
        print(f"blender_addon_command, 1 frame, Cycles 8 samples, 1024 x 1024: {time.perf_counter() - t:.1f} s")
        img = cv2.imread(str(tmp / "shot" / f"frame_{f_min:06d}.png"))
        cv2.imwrite(str(out / "blender_overlay.png"), cv2.resize(img, (512, 512), interpolation=cv2.INTER_AREA),
                    [cv2.IMWRITE_PNG_COMPRESSION, 9])
        import bpy

        for engine in () if args.no_timing else ("WORKBENCH", "CYCLES", "EEVEE"):
            kw = dict(camera="cam_0", file_format="PNG", engine=engine, samples=16, opacity=0.7)
            bpy.ops.mdh.render_overlay(filepath=str(tmp / f"warm_{engine}"), frame_start=f_min, frame_end=f_min, **kw)
            t = time.perf_counter()
            bpy.ops.mdh.render_overlay(filepath=str(tmp / f"t_{engine}"), frame_start=f_min, frame_end=f_min + 2, **kw)
            print(f"{engine}: {(time.perf_counter() - t) / 3:.2f} s per frame (1024 x 1024, 16 samples, "
                  "distortion + video compositing, after a warm-up frame)")
        import bpy

        _draw_panel(bpy.context.scene, f_min, out)
    print(f"wrote {out / 'blender_overlay.png'} and {out / 'blender_panel.png'}")


if __name__ == "__main__":
    main()
