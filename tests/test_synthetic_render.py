"""synthetic/ through bpy: render a tiny scenario and detect its targets against the truth.

One Blender run (module-scoped fixture): 2 cameras 128 x 96, 3 frames, Cycles 8 spp, lens
distortion by remap. Checks: the case loads with videos and meshes, the image folders open,
and the target centres detected in the rendered images (mdh_core.track.detectors'
``correlation_advanced`` with a rendered model template, started from the truth and the
pattern's true local affine) match ``truth/tracks.csv`` (exact projections). The reference is
independent of the renderer: OpenCV-model projection of the 3-D centres vs Cycles' image of
textured cards, measured with a template that owes nothing to the render.
"""

import os
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="mdh_test_blender_"))
bpy = pytest.importorskip("bpy")

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mdh_core.io.case import load_case  # noqa: E402
from mdh_core.io.video import open_video  # noqa: E402
from synthetic import synth_command  # noqa: E402
from synthetic.check import measure_case  # noqa: E402

pytestmark = [pytest.mark.blender, pytest.mark.slow]

#: Detected vs true centres, RMS over all measured rows (px). The issue asks < 0.05 px on the
#: default scenario; this tiny one (small targets, 8 spp) must stay below this.
RMS_TOL_PX = 0.08
#: No single row may be off by more than this (px).
MAX_TOL_PX = 0.35

TINY = """
name = "tiny"
seed = 11
n_frames = 3
fps = 1000.0
[render]
samples = 8
read_noise_dn = 0.5
[layout]
angle_deg = 30.0
distance_mm = 700.0
[camera_defaults]
image_size = [128, 96]
focal_px = 260.0
dist = [-0.15, 0.04, 0.0, 0.0, 0.0]
[cameras.cam_a]
[cameras.cam_b]
[car.targets]
n = 6
diameter_mm = 40.0
[bodies.head]
trajectory = "lunge"
lunge_scale = 0.3
[bodies.head.targets]
n = 5
diameter_mm = 30.0
[objects.steering_wheel]
"""


@pytest.fixture(scope="module")
def tiny_case(tmp_path_factory):
    d = tmp_path_factory.mktemp("synth")
    (d / "tiny.toml").write_text(TINY)
    calls = []

    def progress(it, total=None, desc=None):
        calls.append(total)
        return it

    case_path = synth_command(d / "tiny.toml", d / "case", progress=progress)
    assert calls == [6]
    return case_path


def test_case_loads_with_videos(tiny_case):
    case = load_case(tiny_case, need_videos=True, need_meshes=True)
    for cid, c in case.cameras.items():
        rd = open_video(c.video)
        assert len(rd) == 3
        img = rd.read_gray(0)
        assert img.shape == (96, 128) and img.dtype == np.uint8
        assert img.max() > 150 and img.min() < 30          # lit white cards, black background
    assert case.tracking.options["target_kind"] == "quadrant"


def test_detected_centres_match_truth(tiny_case):
    res = measure_case(tiny_case, algorithm="correlation_advanced")
    n = len(res["err_px"])
    print(f"\ntiny scenario: {n} rows, RMS {res['rms_px']:.4f} px, max {res['max_px']:.3f} px, "
          f"failed {res['n_failed']}")
    # in a 128 x 96 image many targets are within the detector's window (~17 px) of the border,
    # where it declines to measure: most rows, not all, are measured
    assert n >= 15 and n >= 0.6 * (n + res["n_failed"])
    assert res["rms_px"] < RMS_TOL_PX
    assert res["max_px"] < MAX_TOL_PX
    # no systematic offset (a half-pixel convention error would show here as ~0.5 px)
    assert np.all(np.abs(res["err_px"].mean(axis=0)) < 0.03)
