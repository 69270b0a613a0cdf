"""Where the add-on gets the mdh_core contract layer it uses (all numpy only).

The layer: ``errors``, ``tolerances``, ``geometry.frames``, ``geometry.transforms``,
``geometry.blender_camera``, ``geometry.camera``, ``io.tables``, ``io.case``, ``io.timing``,
``io.vertex_distance``, ``show.heatscale``, ``distance.minima`` (case TOML, camera JSON, CSV tables, quaternions, the
head's vertex distances and their colour scale). In the zip built by ``scripts/build_addon.py`` it is
vendored under ``_vendor/mdh_core`` (imports rewritten to relative ones), because Blender's
bundled Python has numpy but neither scipy, OpenCV nor trimesh. Run from the repository
(``mdh blender`` in the project's venv), the installed ``mdh_core`` is used.
"""

import importlib.util

if importlib.util.find_spec(__package__ + "._vendor") is not None:
    from ._vendor.mdh_core import errors  # noqa: F401
    from ._vendor.mdh_core.distance import minima  # noqa: F401
    from ._vendor.mdh_core.geometry import blender_camera, camera, frames, transforms  # noqa: F401
    from ._vendor.mdh_core.io import case, tables, vertex_distance  # noqa: F401
    from ._vendor.mdh_core.show import heatscale  # noqa: F401
    VENDORED = True
else:
    from mdh_core import errors  # noqa: F401
    from mdh_core.distance import minima  # noqa: F401
    from mdh_core.geometry import blender_camera, camera, frames, transforms  # noqa: F401
    from mdh_core.io import case, tables, vertex_distance  # noqa: F401
    from mdh_core.show import heatscale  # noqa: F401
    VENDORED = False

MdhInputError = errors.MdhInputError
MdhGeometryError = errors.MdhGeometryError
