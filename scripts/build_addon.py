"""Build the Blender extension zip: ``blender_addon/mdh_blender`` + vendored pure-numpy mdh_core.

Usage: ``python scripts/build_addon.py [--out dist/]`` -> ``dist/mdh_blender-<version>.zip``.

The zip holds the extension folder's files at its top level (as ``blender --command extension
build`` makes them) plus ``_vendor/mdh_core/`` with the mdh_core modules the add-on imports
(``VENDORED``, dotted names below mdh_core), their ``from mdh_core.x.y import`` lines rewritten
to relative imports (``from .y import`` or ``from ..x.y import``). The
build fails if a vendored module imports, at module level, anything outside the standard
library, numpy and the other vendored modules (Blender's Python has numpy but not scipy, cv2
or trimesh), or imports a non-vendored mdh_core module anywhere (even inside a function).
"""

from __future__ import annotations

import argparse
import ast
import re
import sys
import tomllib
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
ADDON_DIR = ROOT / "blender_addon" / "mdh_blender"
CORE_DIR = ROOT / "mdh_core"
#: The contract layer: the mdh_core modules the add-on imports (see blender_addon/mdh_blender/_deps.py)
#: and everything they import, even inside functions.
VENDORED = ("errors", "tolerances", "geometry.frames", "geometry.transforms", "geometry.blender_camera",
            "geometry.camera", "io.tables", "io.case", "io.timing", "track.options", "io.vertex_distance",
            "show.heatscale", "distance.minima")
#: Third-party modules a vendored module may import at module level (bundled with Blender).
ALLOWED_THIRD_PARTY = {"numpy"}
EXCLUDE = re.compile(r"(__pycache__|\.pyc$|\.pyo$|~$)")


def _module_level_imports(tree):
    """Top-level module names imported outside functions (absolute imports only)."""
    names = set()
    for node in tree.body:
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0] if not node.module.startswith("mdh_core") else node.module)
        elif isinstance(node, ast.ImportFrom) and node.level == 1:
            names.add(f"mdh_core.{node.module or ''}")
    return names


def _relative(name, target):
    """``from mdh_core.<target> import`` seen from vendored module ``name``, as a relative module."""
    depth = name.count(".")  # 0 for mdh_core/errors.py, 1 for mdh_core/geometry/frames.py
    return "." * (depth + 1) + target


def vendored_source(name):
    """Source of ``mdh_core/<name>.py`` (``name`` dotted) with its mdh_core imports made relative; checked."""
    rel_path = name.replace(".", "/") + ".py"
    path = CORE_DIR / rel_path
    src = path.read_text(encoding="utf-8")
    tree = ast.parse(src)
    for mod in _module_level_imports(tree):
        if mod.startswith("mdh_core"):
            sub = mod.split(".", 1)[1] if "." in mod else ""
            if sub not in VENDORED:
                raise SystemExit(f"build_addon: mdh_core/{rel_path} imports {mod} at module level; vendor it too")
        elif mod not in sys.stdlib_module_names and mod not in ALLOWED_THIRD_PARTY and mod != "__future__":
            raise SystemExit(f"build_addon: mdh_core/{rel_path} imports {mod!r}, which Blender's Python lacks")
    src = re.sub(r"^(\s*)from mdh_core\.([\w.]+) import",
                 lambda m: f"{m.group(1)}from {_relative(name, m.group(2))} import", src, flags=re.M)
    for node in ast.walk(tree):  # imports inside functions too: they run in Blender as well
        if isinstance(node, ast.ImportFrom) and node.level == 0 and (node.module or "").startswith("mdh_core."):
            if node.module.split(".", 1)[1] not in VENDORED:
                raise SystemExit(f"build_addon: mdh_core/{rel_path} line {node.lineno} imports {node.module}; vendor it too")
    if re.search(r"^\s*(import mdh_core|from mdh_core)", src, flags=re.M):
        raise SystemExit(f"build_addon: mdh_core/{rel_path} has an import form this script cannot rewrite")
    return src


def build(out_dir):
    """Write the zip and return its path."""
    manifest = tomllib.loads((ADDON_DIR / "blender_manifest.toml").read_text(encoding="utf-8"))
    for key in ("schema_version", "id", "version", "name", "type", "blender_version_min", "license", "maintainer", "tagline"):
        if key not in manifest:
            raise SystemExit(f"build_addon: blender_manifest.toml has no {key!r}")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    zpath = out_dir / f"{manifest['id']}-{manifest['version']}.zip"
    tmp = zpath.with_suffix(".zip.tmp")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
        for f in sorted(ADDON_DIR.rglob("*")):
            rel = f.relative_to(ADDON_DIR).as_posix()
            if f.is_file() and not EXCLUDE.search(rel) and not rel.startswith("_vendor/"):
                z.write(f, rel)
        z.writestr("_vendor/__init__.py", '"""Vendored pure-numpy mdh_core modules (built by scripts/build_addon.py)."""\n')
        z.writestr("_vendor/mdh_core/__init__.py", '"""Subset of mdh_core: ' + ", ".join(VENDORED) + '."""\n')
        packages = sorted({name.rsplit(".", 1)[0] for name in VENDORED if "." in name})
        for pkg in packages:
            z.writestr(f"_vendor/mdh_core/{pkg.replace('.', '/')}/__init__.py", f'"""Vendored mdh_core.{pkg}."""\n')
        for name in VENDORED:
            z.writestr(f"_vendor/mdh_core/{name.replace('.', '/')}.py", vendored_source(name))
    tmp.replace(zpath)
    return zpath


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "dist"), help="output folder (default dist/)")
    args = ap.parse_args(argv)
    print(build(args.out))


if __name__ == "__main__":
    main()
