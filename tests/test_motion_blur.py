"""Motion-blurred targets: the blur model of the detectors and of the tracker (``shutter_fraction``).

The reference images are independent of the blur model under test: every frame averages
:data:`N_SUB` renders of the targets (:func:`mdh_core.track.targets.render_coverage`, exact
subpixel centres) at sub-frame times spread over a shutter centred on the frame time, so the
true centre of a frame is the target's position at the frame time (mid-exposure). The targets
are quadrants of radius :data:`RADIUS_PX` on a white card of :data:`CARD_RADII` radii on a grey
ground (as the head cards of the synthetic scenes), with sensor noise.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from mdh_core.errors import MdhInputError
from mdh_core.track.detectors import TargetModel, detect, model_template, motion_blur_kernel, motion_blur_template
from mdh_core.track.loop import SHUTTER_ESTIMATE_SAMPLES, ShutterEstimate, motion_blur_px, track_camera
from mdh_core.track.options import resolve_options
from mdh_core.track.targets import add_sensor_noise, render_coverage

W, H = 480, 200
RADIUS_PX = 5.0
CARD_RADII = 1.35
PSF_SIGMA_PX = 0.7
SHUTTER = 0.5
N_SUB = 16
N_FRAMES = 25
WHITE_DN, BLACK_DN, GROUND_DN = 220.0, 25.0, 120.0
NOISE_DN = 1.5
#: Tracked with the blur model: largest RMS and largest single error against the truth, px
#: (measured 2026-12-18: 0.019 RMS, 0.05 max with the model fit of the smeared model below one
#: radius of smear, 0.020 / 0.05 with the inverse-compositional fit alone; without the blur model
#: 42 of the 100 target-frames are measured).
BLUR_RMS_TOL_PX, BLUR_MAX_TOL_PX = 0.05, 0.2


def _patch(kind, centre_uv_px, radius_px, angle_deg, half):
    """Coverage of one pattern in a (2 half + 1)^2 patch around the rounded centre, and the
    patch's top-left pixel."""
    iu, iv = round(centre_uv_px[0]), round(centre_uv_px[1])
    size = 2 * half + 1
    local = (centre_uv_px[0] - iu + half, centre_uv_px[1] - iv + half)
    cov = render_coverage(kind, (size, size), local, radius_px, angle_deg=angle_deg, supersample=4)
    return cov.astype(np.float64), iu - half, iv - half


def render_blurred(positions_px, angles_deg, shutter):
    """One frame: each target's card and pattern averaged over ``N_SUB`` sub-frame poses.

    Parameters
    ----------
    positions_px : callable t -> (n, 2)
        Target centres at (fractional) frame time ``t``, px.
    angles_deg : callable t -> (n,)
        Pattern angles at ``t``, deg.
    shutter : float
        Exposure / frame interval; the exposure is centred on the frame time.
    """
    def frame(f):
        signal = np.full((H, W), GROUND_DN)
        half = math.ceil(CARD_RADII * RADIUS_PX) + 3
        for k in range(N_SUB):
            t = f + ((k + 0.5) / N_SUB - 0.5) * shutter
            for uv, ang in zip(positions_px(t), angles_deg(t)):
                card, u0, v0 = _patch("dot", uv, CARD_RADII * RADIUS_PX, 0.0, half)
                pat, _, _ = _patch("quadrant", uv, RADIUS_PX, ang, half)
                sl = np.s_[v0:v0 + 2 * half + 1, u0:u0 + 2 * half + 1]
                signal[sl] += ((WHITE_DN - GROUND_DN) * card + (BLACK_DN - WHITE_DN) * pat) / N_SUB
        k = 2 * math.ceil(4 * PSF_SIGMA_PX) + 1
        return cv2.GaussianBlur(signal.astype(np.float32), (k, k), PSF_SIGMA_PX, borderType=cv2.BORDER_REFLECT)
    return frame


#: Four head targets (a rigid body: one shift and rotation), from 8 to 15 px/frame.
OFFSETS_PX = np.array([[-14.0, -22.0], [15.0, -20.0], [-16.0, 21.0], [14.0, 23.0]])


#: The head speeds up from 1 to 8 px/frame over the first RAMP_FRAMES frames (it is seeded at
#: rest), then from 8 to 15 px/frame at the last frame.
RAMP_FRAMES = 4


def _travel_px(t):
    """Distance along the path at frame time t (speed 1 + 1.75 t, then 8 + 0.35 (t - 4))."""
    t = float(t)
    if t < RAMP_FRAMES:
        return t + 0.875 * t * t
    s = t - RAMP_FRAMES
    return RAMP_FRAMES + 0.875 * RAMP_FRAMES ** 2 + 8.0 * s + 0.175 * s * s


def head_positions(t):
    """Centres at frame time ``t``, px: along a slightly curved path, the body turning."""
    d = _travel_px(t)
    centre = np.array([40.3 + 0.99 * d, 100.7 + 0.14 * d - 0.0004 * d * d])
    a = math.radians(0.6 * t)
    rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    return centre[None, :] + OFFSETS_PX @ rot.T


def head_angles(t):
    return np.array([10.0, 35.0, -20.0, 60.0]) + 0.6 * float(t)


class Frames:
    """Lazy reader of the rendered sequence (``read_gray``, ``len``, ``image_size``)."""

    image_size = (W, H)

    def __init__(self, shutter):
        self.render = render_blurred(head_positions, head_angles, shutter)
        self.rng = np.random.default_rng(7)
        self.cache = {}

    def __len__(self):
        return N_FRAMES

    def read_gray(self, i):
        if i not in self.cache:
            self.cache[i] = add_sensor_noise(self.render(i), NOISE_DN, rng=self.rng)
        return self.cache[i]


@pytest.fixture(scope="module")
def blurred_frames():
    fr = Frames(SHUTTER)
    for i in range(N_FRAMES):
        fr.read_gray(i)
    return fr


def _track(frames, shutter_fraction):
    ids = [f"H{j + 1}" for j in range(len(OFFSETS_PX))]
    p0 = head_positions(0.0)
    seeds = {tid: (0, tuple(p0[j] + [0.6, -0.4])) for j, tid in enumerate(ids)}
    opts = {"workers": 1, "target_kind": "quadrant", "target_radius_px": RADIUS_PX,
            "shutter_fraction": shutter_fraction}
    tr = track_camera(frames, seeds, "correlation_advanced", opts, owners={tid: "head" for tid in ids})
    truth = {f: head_positions(float(f)) for f in range(N_FRAMES)}
    err = np.array([np.hypot(*(tr.uv_px[i] - truth[int(tr.frame[i])][ids.index(tr.target[i])]))
                    for i in range(len(tr))])
    return tr, err, len(ids) * N_FRAMES


def test_speeds_of_the_sequence():
    """After the ramp the sequence moves the targets 8-15 px/frame (the onboard head's range and
    beyond) for 20 frames."""
    speeds = [np.linalg.norm(head_positions(f + 0.05) - head_positions(f - 0.05), axis=1) / 0.1
              for f in range(RAMP_FRAMES, N_FRAMES)]
    assert len(speeds) >= 20
    assert 7.5 < np.min(speeds) and 14.5 < np.max(speeds) < 16.0


def test_blurred_sequence_tracked_fully_and_accurately(blurred_frames):
    """With shutter_fraction = 0.5 every target is measured in every frame (20 frames at
    8-15 px/frame, smeared 4-7.5 px), within BLUR_RMS_TOL_PX RMS of the mid-exposure centre."""
    tr, err, n_expected = _track(blurred_frames, SHUTTER)
    assert len(tr) == n_expected
    rms = float(np.sqrt(np.mean(err ** 2)))
    assert rms < BLUR_RMS_TOL_PX, rms
    assert err.max() < BLUR_MAX_TOL_PX, err.max()


def test_blurred_sequence_old_path_fails(blurred_frames):
    """Control: without the blur model (shutter_fraction = 0) the same sequence loses targets
    or measures them worse than the tolerance."""
    tr, err, n_expected = _track(blurred_frames, 0.0)
    rms = float(np.sqrt(np.mean(err ** 2))) if len(err) else math.inf
    assert len(tr) < n_expected or rms >= BLUR_RMS_TOL_PX or err.max() >= BLUR_MAX_TOL_PX, (len(tr), rms)


@pytest.mark.parametrize("speed_px", [8.0, 12.0, 15.0])
def test_detector_blurred_template_at_the_mid_exposure_centre(speed_px):
    """One smeared target (exact sub-frame average), started 0.5 px off with its true angle:
    the blurred template finds the mid-exposure centre within 0.03 px, quality > 0.98."""
    direction = np.array([math.cos(0.4), math.sin(0.4)])
    c = np.array([40.37, 30.61])

    def pos(t):
        return (c + speed_px * direction * t)[None, :]

    frame = render_blurred(pos, lambda t: np.array([25.0]), SHUTTER)
    img = add_sensor_noise(frame(0), NOISE_DN, rng=np.random.default_rng(3))
    a = math.radians(25.0)
    aff = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    model = TargetModel("quadrant", RADIUS_PX)
    det = detect(img, tuple(c + [0.5, -0.3]), model, "correlation_advanced", 3.0, aff,
                 blur_px=tuple(SHUTTER * speed_px * direction))
    assert det is not None
    assert math.hypot(det.u - c[0], det.v - c[1]) < 0.03
    assert det.quality > 0.98


def test_motion_blur_kernel_symmetric_and_normalised():
    k = motion_blur_kernel((4.3, -1.7))
    assert abs(float(k.sum()) - 1.0) < 1e-6
    np.testing.assert_allclose(k, k[::-1, ::-1], atol=1e-7)
    yy, xx = np.mgrid[:k.shape[0], :k.shape[1]] - k.shape[0] // 2
    # second moment along the blur: a uniform segment of length L has variance L^2 / 12
    length = math.hypot(4.3, -1.7)
    n = np.array([4.3, -1.7]) / length
    var = float((k * (xx * n[0] + yy * n[1]) ** 2).sum())
    assert abs(var - length ** 2 / 12) < 0.1 * length ** 2 / 12


def test_zero_blur_template_is_the_template():
    model = TargetModel("quadrant", RADIUS_PX)
    np.testing.assert_allclose(motion_blur_template(model, (0.0, 0.0)), model_template(model), atol=1e-6)
    assert motion_blur_template(model, None) is model_template(model)


def test_motion_blur_px_from_the_track():
    hist = [(3, 10.0, 5.0), (4, 18.0, 6.0), (5, 27.0, 7.0)]       # velocity 9, acceleration 1 px/frame
    bu, bv = motion_blur_px(hist, 6, (37.0, 8.0), 0.5)
    assert abs(bu - 0.5 * (9.0 + 1.5)) < 1e-12 and abs(bv - 0.5) < 1e-12
    assert motion_blur_px(hist, 6, (37.0, 8.0), 0.0) is None
    # after a gap: the mean velocity to the prediction
    bu, bv = motion_blur_px([(2, 0.0, 0.0)], 5, (30.0, 3.0), 0.5)
    assert abs(bu - 5.0) < 1e-12 and abs(bv - 0.5) < 1e-12


def test_shutter_fraction_option():
    assert resolve_options({}).shutter_fraction == 0.0
    assert resolve_options({"shutter_fraction": 0.5}).shutter_fraction == 0.5
    for bad in (-0.1, 1.5, "half", True, float("nan")):
        with pytest.raises(MdhInputError, match="shutter_fraction"):
            resolve_options({"shutter_fraction": bad})


@pytest.mark.parametrize("shutter", [0.25, 0.5, 0.75])
def test_shutter_estimate_from_the_images(shutter):
    """``shutter_fraction = "auto"``: re-matching 6 fast measurements (5-10 px/frame, exact
    sub-frame averaged renders) with the candidate smears recovers the shutter within 0.1."""
    est = ShutterEstimate()
    model = TargetModel("quadrant", RADIUS_PX)
    rng = np.random.default_rng(11)
    value = None
    for j in range(SHUTTER_ESTIMATE_SAMPLES):
        speed = 5.0 + j
        direction = np.array([math.cos(0.3 * j), math.sin(0.3 * j)])
        c = np.array([60.3 + 0.1 * j, 40.6 - 0.07 * j])
        frame = render_blurred(lambda t, c=c, d=direction, s=speed: (c + s * d * t)[None, :],
                               lambda t: np.array([15.0]), shutter)
        img = add_sensor_noise(frame(0), NOISE_DN, rng=rng)
        a = math.radians(15.0)
        aff = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
        value = est.add(img, tuple(c), model, "correlation_advanced", aff, tuple(speed * direction))
    assert value is not None
    assert abs(value - shutter) < 0.1, value


def test_auto_shutter_option():
    assert resolve_options({"shutter_fraction": "auto"}).shutter_fraction == "auto"


def test_auto_shutter_records_the_value_used(blurred_frames):
    """``shutter_fraction = "auto"`` on the blurred sequence: the estimate the tracking used is
    recorded (a candidate-range value, from the frame in which it was complete, with its sample
    count); a given shutter is recorded as itself, from the first frame."""
    from mdh_core.track.loop import SHUTTER_CANDIDATES, track_seeded
    from mdh_core.track.seeding import seed_targets

    ids = [f"H{j + 1}" for j in range(len(OFFSETS_PX))]
    p0 = head_positions(0.0)
    seeds = {tid: (0, tuple(p0[j] + [0.6, -0.4])) for j, tid in enumerate(ids)}
    used = {}
    for setting in ("auto", SHUTTER):
        opts = resolve_options({"workers": 1, "target_kind": "quadrant", "target_radius_px": RADIUS_PX,
                                "shutter_fraction": setting})
        seeded = seed_targets(blurred_frames, seeds, "correlation_advanced", opts, "", {t: "head" for t in ids})
        report = []
        track_seeded(blurred_frames, seeded, "correlation_advanced", opts, "cam", shutter_report=report)
        assert len(report) == 1
        used[setting] = report[0]
    assert used[SHUTTER] == {"camera": "cam", "targets": sorted(ids), "setting": SHUTTER, "value": SHUTTER,
                             "from_frame": 0, "samples": 0}
    u = used["auto"]
    assert u["setting"] == "auto" and u["targets"] == sorted(ids) and u["samples"] == SHUTTER_ESTIMATE_SAMPLES
    assert min(SHUTTER_CANDIDATES) <= u["value"] <= max(SHUTTER_CANDIDATES) and 0 < u["from_frame"] < N_FRAMES
    # the estimate itself (0.71 for the render's 0.5 here: the first fast targets accelerate, and
    # their velocity is the one-sided difference to the frame before)
    assert abs(u["value"] - SHUTTER) < 0.3, u
