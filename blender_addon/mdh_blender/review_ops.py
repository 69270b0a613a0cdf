"""Operator and sidebar sub-panel of the presentation movie (:mod:`.review`)."""

from __future__ import annotations

import bpy
from bpy.props import EnumProperty, IntProperty, StringProperty

from . import review
from ._deps import errors
from .review_data import PRESETS

PRESET_ITEMS = [("review", "Review", "The whole test from a real camera, slow motion into the minimum, orbit"),
                ("camera", "Camera", "The whole test from a real camera's direction"),
                ("hold", "Hold", "Slow motion into the minimum and a still there"),
                ("orbit", "Orbit", "One turn around the head at the minimum")]
ENGINES = [("CYCLES", "Cycles", "Soft light and shadows (CPU: seconds a frame)"),
           ("WORKBENCH", "Workbench", "Fast preview (flat studio light)"),
           ("EEVEE", "EEVEE", "Needs a GPU to be fast")]
assert tuple(p for p, _, _ in PRESET_ITEMS) == PRESETS


class MDH_ReviewProps(bpy.types.PropertyGroup):
    preset: EnumProperty(name="Preset", items=PRESET_ITEMS, default="review")
    output_path: StringProperty(name="Movie", subtype="FILE_PATH", default="//review.mp4")
    engine: EnumProperty(name="Engine", items=ENGINES, default="CYCLES")
    samples: IntProperty(name="Samples", default=16, min=1, max=4096)
    width: IntProperty(name="Width", default=1280, min=16, max=7680)
    height: IntProperty(name="Height", default=720, min=16, max=4320)


class MDH_OT_render_review(bpy.types.Operator):
    """Presentation movie: heat-mapped head, closest-point line and distance, graph, camera moves"""

    bl_idname = "mdh.render_review"
    bl_label = "Render review movie"

    case_path: StringProperty(name="Case", subtype="FILE_PATH", description="case.toml (empty: the panel's)")
    results_dir: StringProperty(name="Results", subtype="DIR_PATH", description="(empty: the panel's)")
    filepath: StringProperty(name="Output", subtype="FILE_PATH", description="review.mp4, or a folder for PNG frames")
    preset: EnumProperty(name="Preset", items=PRESET_ITEMS, default="review")
    camera: StringProperty(name="Camera", description="Case camera whose direction the shots take (empty: the first)")
    engine: EnumProperty(name="Engine", items=ENGINES, default="CYCLES")
    samples: IntProperty(name="Samples", default=16, min=1, max=4096)
    width: IntProperty(name="Width", default=1280, min=16, max=7680)
    height: IntProperty(name="Height", default=720, min=16, max=4320)
    frame_start: IntProperty(name="First output frame", default=-1, min=-1, description="-1: all")
    frame_end: IntProperty(name="Last output frame", default=-1, min=-1, description="-1: all")

    def execute(self, context):
        p = context.scene.mdh
        case = self.case_path or p.case_path
        results = self.results_dir or p.results_dir
        out = self.filepath or context.scene.mdh_review.output_path
        if not case or not results or not out:
            self.report({"ERROR"}, "choose a case file, a results folder and an output path")
            return {"CANCELLED"}
        try:
            sc = review.build_review(bpy.path.abspath(case), bpy.path.abspath(results), self.preset,
                                     self.camera or None, (self.width, self.height))
            if self.frame_start >= 0:
                sc.frame_start = min(self.frame_start, sc.frame_end)
            if self.frame_end >= 0:
                sc.frame_end = max(sc.frame_start, min(self.frame_end, sc.frame_end))
            res = review.render_review(sc, bpy.path.abspath(out), self.engine, self.samples)
        except errors.MdhError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        self.report({"INFO"}, f"MDH: wrote {res}")
        return {"FINISHED"}

    def invoke(self, context, event):
        r = context.scene.mdh_review
        self.preset, self.engine, self.samples = r.preset, r.engine, r.samples
        self.width, self.height, self.filepath = r.width, r.height, r.output_path
        return self.execute(context)


def draw_review_panel(layout, scene):
    r = scene.mdh_review
    col = layout.column(align=True)
    col.prop(r, "preset")
    col.prop(r, "output_path")
    row = col.row(align=True)
    row.prop(r, "engine", text="")
    row.prop(r, "samples")
    row = col.row(align=True)
    row.prop(r, "width")
    row.prop(r, "height")
    layout.operator("mdh.render_review", icon="RENDER_ANIMATION")


class MDH_PT_review(bpy.types.Panel):
    bl_label = "Review movie"
    bl_idname = "MDH_PT_review"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "MDH"
    bl_parent_id = "MDH_PT_panel"

    def draw(self, context):
        draw_review_panel(self.layout, context.scene)


CLASSES = (MDH_ReviewProps, MDH_OT_render_review, MDH_PT_review)
