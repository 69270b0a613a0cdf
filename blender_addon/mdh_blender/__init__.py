"""MDH Blender add-on (extension format, Blender 4.2 LTS to 5.0).

Turns an analysed mdh case into a scene: car parts (holdouts), the head moving as in the test,
the real cameras with their OpenCV calibration and per-frame pose, the video behind them, and the
closest-point line with the distance. See docs/blender.md.

The bpy-dependent modules are imported in :func:`register`, so that the bpy-free data layer
(:mod:`.data`) can be imported and tested without Blender.
"""


def _classes():
    from . import operators, panel, review_ops

    return operators.CLASSES + panel.CLASSES + review_ops.CLASSES


def register():
    import bpy

    from . import operators
    from . import scene as mdh_scene

    for cls in _classes():
        bpy.utils.register_class(cls)
    bpy.types.Scene.mdh = bpy.props.PointerProperty(type=operators.MDH_Props)
    from . import review, review_ops

    bpy.types.Scene.mdh_review = bpy.props.PointerProperty(type=review_ops.MDH_ReviewProps)
    for handler in (mdh_scene.on_frame_change, review.on_frame_change):
        if handler not in bpy.app.handlers.frame_change_pre:
            bpy.app.handlers.frame_change_pre.append(handler)


def unregister():
    import bpy

    from . import scene as mdh_scene

    from . import review

    for handler in (mdh_scene.on_frame_change, review.on_frame_change):
        if handler in bpy.app.handlers.frame_change_pre:
            bpy.app.handlers.frame_change_pre.remove(handler)
    del bpy.types.Scene.mdh_review
    del bpy.types.Scene.mdh
    for cls in reversed(_classes()):
        bpy.utils.unregister_class(cls)
