"""Does the airbag cast shadows? Render one frame of crash_hard twice (Cycles, no sensor model):
the airbag casting shadows (as shipped) and not; the difference is its cast shadow.

Usage: PYTHONPATH=. python scripts/check_airbag_shadow.py CAMERA FRAME [OUT_DIR]
(e.g. cam_rear 26). Prints the number of pixels the shadow darkens by > 0.02 (linear radiance,
1 = a white surface under the full light) and writes OUT_DIR/<cam>_<frame>_shadow.png (those
pixels tinted red) and the renders. Needs bpy; ~1 min for the world and two 534 x 534 renders.
"""
import sys

import cv2
import numpy as np

from mdh_core.geometry.blender_camera import (
    apply_blender_camera_params,
    blender_camera_params,
)
from synthetic.postprocess import render_camera
from synthetic.render import _build, import_bpy
from synthetic.scenario import load_scenario
from synthetic.scene import build_world

cam_id, f = sys.argv[1], int(sys.argv[2])
out_dir = sys.argv[3] if len(sys.argv) > 3 else "/tmp"
sc = load_scenario("crash_hard")
world = build_world(sc)
bpy = import_bpy()
scene, cams = _build(bpy, world)
camera = world.cameras[cam_id]
K_r, size_r, _ = render_camera(camera, sc.render.margin_px, sc.render.supersample)
apply_blender_camera_params(blender_camera_params(K_r, size_r), cams[cam_id].data, scene.render)
scene.camera = cams[cam_id]
scene.frame_set(f)
bag = bpy.data.objects["airbag"]
out = {}
for flag in (True, False):
    bag.visible_shadow = flag
    p = f"{out_dir}/{cam_id}_{f}_{int(flag)}.png"
    scene.render.filepath = p
    bpy.ops.render.render(write_still=True)
    out[flag] = cv2.imread(p, cv2.IMREAD_UNCHANGED).astype(float) / 65535
    if out[flag].ndim == 3:
        out[flag] = out[flag][..., 0]
d = out[False] - out[True]          # > 0 where the airbag's shadow darkens the scene
print("pixels darkened by > 0.02:", int((d > 0.02).sum()), "of", d.size, "max", d.max())
lit = np.clip(out[True] * 255 * 1.3, 0, 255).astype(np.uint8)
vis = cv2.cvtColor(lit, cv2.COLOR_GRAY2BGR)
vis[d > 0.02] = (0.5 * vis[d > 0.02] + [0, 0, 127]).astype(np.uint8)
cv2.imwrite(f"{out_dir}/{cam_id}_{f}_shadow.png", vis)
cv2.imwrite(f"{out_dir}/{cam_id}_{f}_noshadow.png", np.clip(out[False] * 255 * 1.3, 0, 255).astype(np.uint8))
