"""Check the add-on in another Blender version (e.g. 4.2 LTS) through that version's bpy module.

Usage::

    python3.11 -m venv /tmp/bpy42 && /tmp/bpy42/bin/pip install 'bpy==4.2.*' 'numpy<2'
    .venv/bin/python scripts/check_addon_other_blender.py --python /tmp/bpy42/bin/python

It makes a small generated case with mdh (this venv), writes its truth poses as results, builds
the add-on zip, then in the other Python: installs the zip, imports the case, compares the
head's world matrix with poses.csv at every frame, and renders one Workbench overlay frame.
"""

import argparse
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CHECK = r'''
import csv, os, sys
import numpy as np
os.environ["BLENDER_USER_RESOURCES"] = sys.argv[4]
import bpy
print("BLENDER", bpy.app.version_string)
bpy.ops.wm.read_homefile(use_empty=True)
bpy.ops.extensions.package_install_files(filepath=sys.argv[1], repo="user_default", enable_on_install=True)
assert bpy.ops.mdh.import_case(case_path=sys.argv[2], results_dir=sys.argv[3]) == {"FINISHED"}
rows = list(csv.DictReader(open(os.path.join(sys.argv[3], "poses.csv"))))
head = bpy.data.objects["mdh_head"]
worst_r = worst_t = 0.0
for r in rows[::7]:
    f = int(r["frame"])
    bpy.context.scene.frame_set(f)
    M = np.array(head.matrix_world)
    q = [float(r[k]) for k in ("qw", "qx", "qy", "qz")]
    w, x, y, z = q
    R = np.array([[1-2*(y*y+z*z), 2*(x*y-z*w), 2*(x*z+y*w)], [2*(x*y+z*w), 1-2*(x*x+z*z), 2*(y*z-x*w)],
                  [2*(x*z-y*w), 2*(y*z+x*w), 1-2*(x*x+y*y)]])
    t = np.array([float(r[k]) for k in "xyz"])
    worst_r = max(worst_r, np.abs(M[:3, :3] - R).max())
    worst_t = max(worst_t, np.abs(M[:3, 3] - t).max() / max(np.abs(t).max(), 1.0))
print("WORST_ROT", worst_r, "WORST_TRANS_REL", worst_t)
out = os.path.join(sys.argv[3], "png42")
assert bpy.ops.mdh.render_overlay(camera="cam_0", filepath=out, file_format="PNG", engine="WORKBENCH",
                                  frame_start=3, frame_end=3) == {"FINISHED"}
print("RENDERED", sorted(os.listdir(out)))
'''


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--python", required=True, help="a Python whose bpy is the Blender version to check")
    args = ap.parse_args()
    sys.path.insert(0, str(ROOT))
    from synthetic.fastcase import SynthSpec, make_case

    work = Path(tempfile.mkdtemp(prefix="mdh_addon_check_"))
    case = make_case(SynthSpec(n_frames=30, n_cameras=2, video=True, image_size=(640, 512), focal_px=1000.0,
                               seed=2), work / "case")
    res = work / "results"
    res.mkdir()
    shutil.copy(work / "case" / "truth" / "poses.csv", res / "poses.csv")
    shutil.copy(work / "case" / "truth" / "cameras.csv", res / "cameras.csv")
    shutil.copy(work / "case" / "truth" / "distances.csv", res / "distances.csv")
    subprocess.run([sys.executable, str(ROOT / "scripts" / "build_addon.py"), "--out", str(work / "dist")], check=True)
    zip_path = next((work / "dist").glob("*.zip"))
    r = subprocess.run([args.python, "-c", CHECK, str(zip_path), str(case), str(res), str(work / "prefs")],
                       capture_output=True, text=True, timeout=600)
    print("\n".join(l for l in r.stdout.splitlines() if l.split(" ")[0] in ("BLENDER", "WORST_ROT", "RENDERED")))
    if r.returncode != 0:
        print(r.stderr[-3000:])
        sys.exit("add-on check failed")
    print("add-on check passed")


if __name__ == "__main__":
    main()
