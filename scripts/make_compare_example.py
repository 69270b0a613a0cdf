"""The README's comparison example: two variants of the default scenario, rendered with Blender,
analysed, reported and compared; screenshots of both pages for docs/img.

The pair: the default head lunge (250 mm forward excursion) and the same lunge scaled by 1.08
(``[bodies.head] lunge_scale``: 270 mm, the head 20 mm further forward at its peak, as with a
softer belt load limiter). Everything else (cameras, airbag, targets, seeds, noise) is the same.

Usage (from a checkout; 5-13 min per render and 1-3 min per run on 2 busy cores; steps whose outputs
exist are skipped)::

    .venv/bin/python scripts/make_compare_example.py --out sled_tests [--docs]

Runs, in ``--out`` (so that the pages show paths as a user's)::

    mdh synth default --out excursion_250mm
    mdh synth scenarios/excursion_270mm.toml --out excursion_270mm
    mdh run excursion_250mm/case.toml --out excursion_250mm/results
    mdh run excursion_270mm/case.toml --out excursion_270mm/results
    mdh report excursion_250mm/results --out report.html
    mdh report excursion_250mm/results excursion_270mm/results --out compare.html

then screenshots ``report.html`` and ``compare.html`` in headless Chromium (Playwright with
``/usr/bin/chromium`` or ``$MDH_CHROMIUM``) to ``report.png`` / ``compare.png``, and renders the
Blender overlay with its target marks at the minimum (``mdh blender excursion_250mm/case.toml
--results excursion_250mm/results --out blender_overlay --camera cam_0 --frames F F``) to
``blender_overlay_default.png``; ``--docs`` copies the three to ``docs/img/``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from synthetic.world import LUNGE_X_MM  # the lunge's forward travel, 250 mm

DEFAULT_SCENARIO = ROOT / "synthetic" / "scenarios" / "default.toml"
#: The variant: the lunge scaled by this factor (the world's lunge goes 250 mm forward).
LUNGE_SCALE = 1.08
BASE, VARIANT = "excursion_250mm", "excursion_270mm"
#: Screenshot sizes (px): the run report down to its tracking QA table, the comparison to its first curves.
VIEWPORTS = {"report": {"width": 1100, "height": 2600}, "compare": {"width": 1100, "height": 1500}}


def variant_scenario_text(base_text, lunge_scale=LUNGE_SCALE, name=VARIANT):
    """The default scenario's text with ``lunge_scale`` set on the head and a new name."""
    old_traj, old_name = 'trajectory = "lunge"\n', 'name = "default"\n'
    if base_text.count(old_traj) != 1 or base_text.count(old_name) != 1:
        raise SystemExit(f"{DEFAULT_SCENARIO}: expected one '{old_traj.strip()}' and one '{old_name.strip()}'")
    fwd = LUNGE_X_MM * lunge_scale
    line = (f"lunge_scale = {lunge_scale}   # the head travels {fwd - LUNGE_X_MM:.0f} mm further forward "
            f"({fwd:.0f} mm instead of {LUNGE_X_MM:.0f} mm)\n")
    return base_text.replace(old_name, f'name = "{name}"\n').replace(old_traj, old_traj + line)


def mdh(args, cwd):
    """Run ``python -m mdh_core ARGS`` in ``cwd`` (this checkout first on the path)."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), str(ROOT / "blender_addon"), env.get("PYTHONPATH", "")])
    print("$ mdh " + " ".join(args), flush=True)
    subprocess.run([sys.executable, "-m", "mdh_core", *args], cwd=cwd, env=env, check=True)


def screenshot(html, png, viewport):
    """Screenshot the top of a page (``viewport``: width, height px) in headless Chromium."""
    from playwright.sync_api import sync_playwright

    exe = os.environ.get("MDH_CHROMIUM") or shutil.which("chromium") or "/usr/bin/chromium"
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=exe, args=["--no-sandbox"])
        page = b.new_page(viewport=viewport)
        page.goto(Path(html).resolve().as_uri(), wait_until="load")
        page.screenshot(path=str(png))
        b.close()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("sled_tests"))
    ap.add_argument("--docs", action="store_true", help="copy report.png and compare.png to docs/img/")
    args = ap.parse_args(argv)
    out = args.out.resolve()
    (out / "scenarios").mkdir(parents=True, exist_ok=True)
    scen = out / "scenarios" / f"{VARIANT}.toml"
    scen.write_text(variant_scenario_text(DEFAULT_SCENARIO.read_text()))
    for name, source in ((BASE, "default"), (VARIANT, f"scenarios/{VARIANT}.toml")):
        if not (out / name / "case.toml").is_file():
            mdh(["synth", source, "--out", name], out)
        if not (out / name / "results" / "summary.json").is_file():
            mdh(["run", f"{name}/case.toml", "--out", f"{name}/results"], out)
    mdh(["report", f"{BASE}/results", "--out", "report.html"], out)
    mdh(["report", f"{BASE}/results", f"{VARIANT}/results", "--out", "compare.html"], out)
    for page in ("report", "compare"):
        screenshot(out / f"{page}.html", out / f"{page}.png", VIEWPORTS[page])
        if args.docs:
            shutil.copy(out / f"{page}.png", ROOT / "docs" / "img" / f"{page}.png")
    summary = json.loads((out / BASE / "results" / "summary.json").read_text())
    f = int(summary["objects"]["steering_wheel"]["frame"])
    mdh(["blender", f"{BASE}/case.toml", "--results", f"{BASE}/results", "--out", "blender_overlay",
         "--camera", "cam_0", "--frames", str(f), str(f)], out)
    shutil.copy(out / "blender_overlay" / f"frame_{f:06d}.png", out / "blender_overlay_default.png")
    if args.docs:
        shutil.copy(out / "blender_overlay_default.png", ROOT / "docs" / "img" / "blender_overlay_default.png")
    for name in (BASE, VARIANT):
        s = json.loads((out / name / "results" / "summary.json").read_text())
        for obj, o in s["objects"].items():
            print(f"{name:18s} {obj:16s} {o['min_distance_mm']:8.2f} mm at {o['time_ms']:.1f} ms (frame {o['frame']})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
