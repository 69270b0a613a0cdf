"""Seeds without a target kind, polarity or radius (mdh_core.track.seeding / shape): the kind,
a dot's polarity and the radius are measured from the seed frame.

Synthetic targets (``mdh_core.track.targets``, exact centres and radii) and the real high-speed
files of shared/data: the Photron ball (a dark ball, r ~ 63 px, falling over 15 frames) and the
Phantom colour chart (its white patch, ~300 x 283 px, taken as a bright dot), each tracked by
``mdh track`` from one click ~1 px off the centre, against an independent reference per frame:
the centroid (``cv2.moments``) of the target's filled outline after thresholding.
"""

import json
import re

import cv2
import numpy as np
import pytest

from mdh_core.cli import main
from mdh_core.errors import MdhInputError
from mdh_core.io.tables import read_tracks
from mdh_core.io.video import open_video
from mdh_core.track.detectors import template_size_px
from mdh_core.track.options import TargetOptions
from mdh_core.track.seeding import seed_target
from mdh_core.track.shape import measure_target_shape
from mdh_core.track.targets import render_target

from shared_data import SHARED_DATA as SHARED  # noqa: E402
RAW = SHARED / "highspeed_raw"
#: A measured radius may differ from the rendered one by this fraction (the issue's 5 %).
RADIUS_TOL = 0.05
#: Synthetic seeds: largest centre error, px (noise 1.5 DN, blur 0.8 px; measured <= 0.03 px).
SYNTH_CENTRE_TOL_PX = 0.1


def _raw(name):
    """The shared-data file ``name``; the test is skipped without it."""
    return RAW / name if (RAW / name).is_file() else pytest.skip(f"{RAW / name} absent (set MDH_SHARED_DATA)")


def _synthetic(kind, radius_px, polarity, rng):
    """A target of ``kind``/``radius_px``/``polarity`` in an image just large enough: (image, centre_uv_px)."""
    size = template_size_px(radius_px) + 60
    centre = (size / 2 + 0.3, size / 2 - 0.2)
    black, white = (20.0, 230.0) if polarity == "dark" else (230.0, 20.0)
    img = render_target(kind, (size, size), centre, radius_px, angle_deg=20.0, blur_sigma_px=0.8,
                        noise_sigma=1.5, black=black, white=white, rng=rng)
    return img, centre


SYNTH = [("dot", r, p) for r in (2.0, 10.0, 60.0, 150.0) for p in ("dark", "bright")] + \
        [("quadrant", r, "dark") for r in (3.0, 8.0, 20.0, 45.0)]


@pytest.mark.parametrize("kind,radius_px,polarity", SYNTH)
def test_seed_alone_measures_kind_polarity_radius(kind, radius_px, polarity):
    img, (u, v) = _synthetic(kind, radius_px, polarity, np.random.default_rng(int(radius_px)))
    s = seed_target(img, "T", 0, (u + 0.8, v + 0.6), "correlation_advanced", TargetOptions())
    assert (s.model.kind, s.model.polarity) == (kind, polarity)
    assert abs(s.model.radius_px / radius_px - 1.0) <= RADIUS_TOL
    assert np.hypot(s.seed.u - u, s.seed.v - v) <= SYNTH_CENTRE_TOL_PX


def test_given_kind_and_radius_win():
    img, (u, v) = _synthetic("dot", 10.0, "dark", np.random.default_rng(3))
    s = seed_target(img, "T", 0, (u + 0.8, v + 0.6), "centre_of_gravity", TargetOptions(target_radius_px=12.0))
    assert s.model.radius_px == 12.0 and s.model.kind == "dot"
    fit = measure_target_shape(img, (u + 0.8, v + 0.6), kind="quadrant")
    assert fit.kind == "quadrant" and fit.polarity == "dark"
    fit = measure_target_shape(img, (u + 0.8, v + 0.6), polarity="bright")
    assert fit.polarity == "bright" and fit.score < 0.5


def test_seed_on_nothing_says_what_was_tried():
    img, (u, v) = _synthetic("dot", 20.0, "dark", np.random.default_rng(4))
    with pytest.raises(MdhInputError) as exc:
        seed_target(img, "T7", 3, (u + 9.0, v), "correlation_advanced", TargetOptions(), where="s.csv: camera 'c', ")
    msg = str(exc.value)
    assert "\n" not in msg
    for part in ("s.csv: camera 'c', target 'T7', frame 3", f"({u + 9:.2f}, {v:.2f})", "no quadrant target found, nor a dot",
                 "dark quadrants of radius 2.5-48 px", "dark or bright dots of radius 1.8-165 px", "within 4 px", "best within 16 px: dark dot r="):
        assert part in msg, msg
    far = re.search(r"best within 16 px: dark dot r=([0-9.]+) px \(NCC [0-9.]+\) ([0-9.]+) px away$", msg)
    # the wide search's peak is located to its level's pixel (2 px for r = 20 px): distance to 1 px
    assert far and abs(float(far.group(1)) / 20.0 - 1.0) <= RADIUS_TOL and abs(float(far.group(2)) - 9.0) <= 1.0, msg


def _one_camera_case(root, video, size_wh, seed_uv_px, algorithm):
    """case.toml, calibration, one car target ``P`` and ONE seed (frame 0); no kind, polarity or radius."""
    root.mkdir(parents=True, exist_ok=True)
    w, h = size_wh
    (root / "cam.json").write_text(json.dumps({
        "id": "cam_0", "image_size": [w, h], "K": [[2.0 * w, 0, (w - 1) / 2], [0, 2.0 * w, (h - 1) / 2], [0, 0, 1]],
        "dist": [0, 0, 0, 0, 0]}))
    (root / "car.csv").write_text("id,x,y,z\nP,0,0,0\n")
    (root / "seeds.csv").write_text(f"frame,camera,target,u,v\n0,cam_0,P,{seed_uv_px[0]!r},{seed_uv_px[1]!r}\n")
    tables = {"cameras.cam_0": {"calibration": "cam.json", "video": str(video), "orientation": "static"},
              "car": {"targets": "car.csv"}, "tracking": {"algorithm": algorithm, "seeds": "seeds.csv"}}
    from mdh_core.io.video_info import read_video_header

    toml = [f"fps = {float(read_video_header(video).fps)!r}"] + [f"\n[{name}]\n" + "\n".join(f"{k} = {json.dumps(v)}" for k, v in keys.items())
                               for name, keys in tables.items()]
    (root / "case.toml").write_text("\n".join(toml) + "\n")
    return root / "case.toml"


def _outline_centroid(image, uv_px, threshold_dn, bright):
    """Centroid (cv2.moments) of the filled outer contour of the thresholded blob holding uv_px, px."""
    mask = (image > threshold_dn) if bright else (image < threshold_dn)
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    inside = [c for c in contours if cv2.pointPolygonTest(c, (float(uv_px[0]), float(uv_px[1])), False) > 0]
    assert len(inside) == 1
    m = cv2.moments(inside[0])
    return m["m10"] / m["m00"], m["m01"] / m["m00"]


def _track(tmp_path, video, size_wh, seed_uv_px, algorithm, capsys):
    case = _one_camera_case(tmp_path / "case", video, size_wh, seed_uv_px, algorithm)
    rc = main(["track", str(case), "--out", str(tmp_path / "out")])
    assert rc == 0, capsys.readouterr().err
    return read_tracks(tmp_path / "out" / "tracks.csv")


#: Ball (dark on a light ground, a bright highlight inside): threshold halfway, DN (values 84..4095).
BALL_THRESHOLD_DN = 1500.0
#: Tracked ball centre vs the outline centroid, px, per algorithm (measured: correlation_advanced
#: and correlation <= 0.07, quadrant_symmetry <= 0.33; centre_of_gravity is pulled ~1.5 px up by
#: the highlight, which it leaves out of the dark pixels it weighs).
BALL_TOL_PX = {"correlation_advanced": 0.15, "correlation": 0.15, "quadrant_symmetry": 0.5, "centre_of_gravity": 2.0}


@pytest.mark.parametrize("algorithm", sorted(BALL_TOL_PX))
def test_photron_ball_tracks_from_one_click(tmp_path, algorithm, capsys):
    video = _raw("ball_12bit.mraw")
    reader = open_video(video)
    frames = [reader.read_gray(i) for i in range(len(reader))]
    reader.close()
    ref = [(175.0, 110.0)]                      # inside the ball in frame 0 (looked at: ball_12bit frame 0)
    for f in frames:
        ref.append(_outline_centroid(f, ref[-1], BALL_THRESHOLD_DN, bright=False))
    ref = ref[1:]
    tracks = _track(tmp_path, video, (384, 384), (ref[0][0] + 0.8, ref[0][1] - 0.6), algorithm, capsys)
    assert sorted(tracks.frame.tolist()) == list(range(len(frames)))
    err = [np.hypot(*(tracks.uv_px[tracks.frame == i][0] - np.array(ref[i]))) for i in range(len(frames))]
    print(f"ball {algorithm}: |tracked - outline centroid| max {max(err):.3f} px, mean {np.mean(err):.3f} px")
    assert max(err) <= BALL_TOL_PX[algorithm], err


#: Chart: its white patch (row 3, column 4 of the 6 x 4 patches; ~3500 DN) on the black grid
#: (~300 DN); the grey neighbours stay below this threshold, DN.
CHART_THRESHOLD_DN = 2750.0
#: A point inside the white patch (looked at: chart1 frame 0 written to PNG), px.
CHART_PATCH_UV_PX = (1231.0, 650.0)
#: Tracked patch centre vs the outline centroid, px (measured: quadrant_symmetry 0.23,
#: centre_of_gravity 0.65 (the patch's corners lie outside its window), correlation 1.0 (a disc
#: template on a slightly skewed square: 1.13)). correlation_advanced cannot measure it: its affine
#: fit of a disc to a square diverges (quality 0.04).
CHART_TOL_PX = {"quadrant_symmetry": 0.4, "centre_of_gravity": 0.8, "correlation": 1.5}


@pytest.mark.parametrize("algorithm", sorted(CHART_TOL_PX))
def test_phantom_chart_patch_tracks_from_one_click(tmp_path, algorithm, capsys):
    video = _raw("chart1.cine")
    reader = open_video(video)
    frame = reader.read_gray(0)
    size = reader.image_size
    reader.close()
    ref = _outline_centroid(frame, CHART_PATCH_UV_PX, CHART_THRESHOLD_DN, bright=True)
    tracks = _track(tmp_path, video, size, (ref[0] - 0.7, ref[1] + 0.7), algorithm, capsys)
    assert tracks.frame.tolist() == [0]
    err = float(np.hypot(*(tracks.uv_px[0] - np.array(ref))))
    print(f"chart {algorithm}: |tracked - outline centroid| {err:.3f} px")
    assert err <= CHART_TOL_PX[algorithm]
