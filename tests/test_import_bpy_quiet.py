"""``synthetic.render.import_bpy`` under the mdh CLI: the PyPI bpy 5.0 wheel's harmless NumPy 1.x
warning and stack trace are swallowed also when ``sys.stderr`` is the CLI's duplicate of fd 2
(``mdh_core.cli.main._own_stderr``; before, ``make demo`` printed the traceback on its first step)."""

import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = [pytest.mark.blender]

ROOT = Path(__file__).resolve().parents[1]

CODE = """
from mdh_core.cli.main import _own_stderr
_own_stderr()
from synthetic.render import import_bpy
bpy = import_bpy()
print("bpy", bpy.app.version_string)
"""


def test_bpy_import_is_quiet_under_the_cli_stderr():
    pytest.importorskip("bpy")
    out = subprocess.run([sys.executable, "-c", CODE], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("bpy 5."), out.stdout
    assert "NumPy 1.x" not in out.stderr and "Traceback" not in out.stderr, out.stderr
