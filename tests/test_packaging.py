"""The package as others see it (issue 19): distribution name and licences, package data, the
``python -m mdh_core`` entry, the documented interface, one BVH library, and Blender's own
validator on the add-on's zip."""

import importlib.util
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
MANIFEST = tomllib.loads((ROOT / "blender_addon" / "mdh_blender" / "blender_manifest.toml").read_text(encoding="utf-8"))


def _blender_ext_script():
    """``blender_ext.py`` (Blender's extension tool) inside the installed bpy package, or None.

    Found without importing bpy (slow): ``bpy/<version>/scripts/addons_core/bl_pkg/cli/``."""
    spec = importlib.util.find_spec("bpy")
    if spec is None:
        return None
    roots = list(spec.submodule_search_locations or []) or [str(Path(spec.origin).parent)]
    for root in roots:
        hits = sorted(Path(root).glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
        if hits:
            return hits[-1]
    return None


def test_addon_zip_passes_blenders_own_validator(tmp_path):
    script = _blender_ext_script()
    if script is None:
        pytest.skip("bpy is not installed: no blender_ext.py to validate the add-on with")
    r = subprocess.run([sys.executable, str(ROOT / "scripts" / "build_addon.py"), "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    zpath = Path(r.stdout.strip().splitlines()[-1])
    v = subprocess.run([sys.executable, str(script), "validate", str(zpath)], capture_output=True, text=True,
                       timeout=120)
    assert v.returncode == 0, v.stdout + v.stderr
    assert "Success" in v.stdout, v.stdout + v.stderr
    import zipfile
    assert "LICENSE" in zipfile.ZipFile(zpath).namelist()


def test_manifest_licence_and_tagline():
    assert MANIFEST["license"] == ["SPDX:GPL-3.0-or-later"]
    tagline = MANIFEST["tagline"]
    assert len(tagline) <= 64 and not tagline.endswith((".", "!", "?"))
    assert "GNU GENERAL PUBLIC LICENSE" in (ROOT / "blender_addon" / "mdh_blender" / "LICENSE").read_text(encoding="utf-8")


def test_distribution_name_licence_and_build_system():
    project = PYPROJECT["project"]
    assert project["name"] != "mdh"  # taken on the package index by an unrelated project
    assert project["license"] == "MIT AND GPL-3.0-or-later"
    for f in project["license-files"]:
        assert (ROOT / f).is_file(), f
    assert "MIT License" in (ROOT / "LICENSE").read_text(encoding="utf-8")
    req = PYPROJECT["build-system"]["requires"]
    assert any(re.fullmatch(r"setuptools>=(\d+)", r) and int(r.split(">=")[1]) >= 77 for r in req), req
    assert project["scripts"]["mdh"] == "mdh_core.cli:console_main"
    assert "blender" not in project["optional-dependencies"]  # bpy 5.0's numpy<2 cannot resolve with numpy 2


def test_one_required_bvh_library():
    names = {re.split(r"[<>=!\[ ;]", d, maxsplit=1)[0].lower() for d in PYPROJECT["project"]["dependencies"]}
    assert "python-fcl" in names and "coal" not in names
    assert any(d.startswith("coal") for d in PYPROJECT["project"]["optional-dependencies"]["coal"])


def test_every_package_and_its_data_is_declared():
    tool = PYPROJECT["tool"]["setuptools"]
    declared = set(tool["packages"])
    dirs = {"mdh_core": ROOT / "mdh_core", "synthetic": ROOT / "synthetic",
            "mdh_blender": ROOT / "blender_addon" / "mdh_blender"}
    found = set()
    for pkg, folder in dirs.items():
        for d in [folder, *[p for p in folder.rglob("*") if p.is_dir() and p.name != "__pycache__"]]:
            if any(d.glob("*.py")) or any(d.glob("*.toml")):
                found.add(".".join([pkg, *d.relative_to(folder).parts]))
    assert found <= declared, sorted(found - declared)
    data = tool["package-data"]
    assert "*.toml" in data["synthetic.scenarios"] and any((ROOT / "synthetic" / "scenarios").glob("*.toml"))
    assert {"blender_manifest.toml", "LICENSE"} <= set(data["mdh_blender"])


def test_python_m_mdh_core_is_the_mdh_command():
    r = subprocess.run([sys.executable, "-m", "mdh_core", "--version"], capture_output=True, text=True,
                       cwd=ROOT, timeout=120)
    assert r.returncode == 0 and r.stdout.startswith("mdh "), r.stdout + r.stderr
    h = subprocess.run([sys.executable, "-m", "mdh_core", "--help"], capture_output=True, text=True,
                       cwd=ROOT, timeout=120)
    assert h.returncode == 0
    assert "docs/contract.md" in " ".join(h.stdout.split()) and "demo" in h.stdout
    assert "CONTRACT.md" not in h.stdout


def test_contract_reference_is_shipped_and_names_every_verb():
    text = (ROOT / "docs" / "contract.md").read_text(encoding="utf-8")
    for verb in ("track", "solve", "distance", "run", "synth", "validate", "info", "frames", "seed", "init",
                 "report", "demo"):
        assert f"`mdh {verb}" in text, verb
    for topic in ("time_offset_ms", "status", "corrections", "tracking_report.json", "T_car_from_cam"):
        assert topic in text, topic


def test_install_hints_name_the_distribution():
    bad = re.compile(r"pip install[^\n]*['\" ]mdh(\[|['\" ]|$)", re.M)
    hits = []
    for folder in ("mdh_core", "synthetic", "scripts", "docs", "blender_addon"):
        for f in (ROOT / folder).rglob("*"):
            if f.suffix in (".py", ".md", ".toml") and bad.search(f.read_text(encoding="utf-8", errors="replace")):
                hits.append(str(f.relative_to(ROOT)))
    if bad.search((ROOT / "README.md").read_text(encoding="utf-8")):
        hits.append("README.md")
    assert not hits, hits


def test_no_bvh_library_is_a_one_line_error(monkeypatch):
    from mdh_core.distance import engine
    from mdh_core.errors import MdhInputError

    class Missing:
        def __init__(self):
            raise ImportError("not installed")

    monkeypatch.setattr(engine, "_BACKENDS", {"coal": Missing, "fcl": Missing})
    with pytest.raises(MdhInputError) as exc:
        engine._make_backend()
    assert "\n" not in str(exc.value) and "python-fcl" in str(exc.value)
    with pytest.raises(MdhInputError) as exc:
        engine._make_backend("coal")
    assert "\n" not in str(exc.value) and "mdh-crashlab[coal]" in str(exc.value)


def test_demo_refuses_a_folder_it_did_not_write(tmp_path):
    (tmp_path / "thesis.tex").write_text("keep me")
    r = subprocess.run([sys.executable, "-m", "mdh_core", "demo", "--out", str(tmp_path)],
                       capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 2 and r.stderr.startswith("mdh: error: --out"), r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    assert (tmp_path / "thesis.tex").read_text() == "keep me"
