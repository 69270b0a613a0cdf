"""Where the add-on gets the mdh_core modules it uses (all pure numpy).

In the zip built by ``scripts/build_addon.py`` they are vendored under ``_vendor/mdh_core``
(imports rewritten to relative ones), because Blender's bundled Python has numpy but neither
scipy, OpenCV nor trimesh, and the rest of mdh_core imports those at module level. Run from the
repository (``mdh blender`` in the project's venv), the installed ``mdh_core`` is used.
"""

import importlib.util

if importlib.util.find_spec(__package__ + "._vendor") is not None:
    from ._vendor.mdh_core import errors  # noqa: F401
    from ._vendor.mdh_core.geometry import blender_camera, frames  # noqa: F401
    VENDORED = True
else:
    from mdh_core import errors  # noqa: F401
    from mdh_core.geometry import blender_camera, frames  # noqa: F401
    VENDORED = False

MdhInputError = errors.MdhInputError
MdhGeometryError = errors.MdhGeometryError
