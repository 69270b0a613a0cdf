"""Tests of the tracker (mdh_core.track: seeding, predict, loop, workers, stage) and ``mdh track``,
on rendered image sequences with exact truth.

The sequence: six quadrant targets on a 320x240 image, each on a known subpixel trajectory
with in-plane rotation (up to 30 degrees over the sequence) and changing foreshortening
(tilt up to 30 degrees); ``H1`` is covered by a grey rectangle (an airbag) in frames
OCCLUDED, ``H2`` moves out of the right image border. Pixel values are area integrals
(``targets.render_coverage``), blurred (PSF sigma 0.8 px) and noised (read noise 1.5 DN), so
the truth is the exact centre, independent of every detector.
"""

import json
import math
from dataclasses import replace

import cv2
import numpy as np
import pytest

from mdh_core.track import loop, predict, workers
from mdh_core.track.loop import concat_tracks, track_camera, track_seeded
from mdh_core.track.options import TargetOptions, resolve_options
from mdh_core.track.predict import (fit_similarity, neighbour_anchor, neighbour_prediction, predict_position,
                                    rotate_affine)
from mdh_core.track.seeding import (SeededTarget, estimate_target_shape, seed_shape_hypotheses, seed_target,
                                    seed_targets)
from mdh_core.track.stage import seed_case, track_case
from mdh_core.track import acquire
from mdh_core.track.workers import run_jobs, split_targets
from mdh_core.cli import main
from mdh_core.track.detectors import ALGORITHMS, template_size_px
from mdh_core.errors import MdhInputError
from mdh_core.io.case import load_case
from mdh_core.io.tables import read_tracks
from mdh_core.track.targets import add_sensor_noise, render_coverage, tilt_affine

from frames_in_memory import InMemoryFrames


def gaussian_blur(image, sigma_px):
    """Gaussian PSF on the pixel grid (symmetric kernel: a point-symmetric pattern stays
    point-symmetric about its exact centre, so the truth is unchanged)."""
    k = 2 * math.ceil(4 * sigma_px) + 1
    return cv2.GaussianBlur(np.asarray(image, np.float32), (k, k), sigma_px, borderType=cv2.BORDER_REFLECT)


def rotation_matrix(angle_deg):
    """2x2 rotation by ``angle_deg`` (image axes u right, v down)."""
    a = math.radians(angle_deg)
    return np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])


W, H = 320, 240
N_FRAMES = 40
RADIUS_PX = 8.0
BLUR_PX = 0.8
OCCLUDED = range(14, 22)            # frames in which H1 is fully covered
GREY_DN = 128.0
#: Per algorithm: largest RMS and largest single error against the truth, px. Measured on this
#: sequence (8-bit, 1.5 DN noise): correlation_advanced 0.007 RMS / 0.025 max, quadrant_symmetry
#: 0.009 / 0.024, centre_of_gravity 0.011 / 0.034, correlation 0.09 / 0.23 (its template does
#: not follow the rotation and tilt).
TOLERANCE_PX = {
    "correlation_advanced": (0.05, 0.15),
    "quadrant_symmetry": (0.05, 0.15),
    "centre_of_gravity": (0.10, 0.30),
    "correlation": (0.15, 0.40),
}
#: Algorithms whose quality stays above min_quality while the targets rotate by 30 degrees:
#: these must measure every fully visible frame. Plain correlation compares against the
#: unrotated seed pattern and may drop frames.
ROTATION_INVARIANT = ("correlation_advanced", "quadrant_symmetry", "centre_of_gravity")


def _trajectories(n_frames=N_FRAMES):
    """Truth per target: dict id -> (uv_px (F, 2), angle_deg (F,), affine (F, 2, 2))."""
    t = np.arange(n_frames, dtype=float)
    s = t / (n_frames - 1)
    out = {}

    def put(tid, u, v, angle, tilt, axis):
        aff = np.stack([tilt_affine(a, axis) for a in tilt])
        out[tid] = (np.column_stack([u, v]), angle, aff)

    put("C1", 60.3 + 1.3 * t + 0.004 * t**2, 60.7 + 0.45 * t, 30.0 * s, 20 + 10 * s, 10.0)
    put("C2", 160.2 + 15 * np.cos(0.08 * t), 80.4 + 15 * np.sin(0.08 * t), 10 + 30 * s, 25 * s, 60.0)
    put("C3", 230.1 + 0.3 * np.sin(0.9 * t), 50.5 + 0.2 * np.cos(1.3 * t), -30.0 * s, 15 + 0 * s, -30.0)
    put("H1", 100.6 + 0.8 * t, 170.2 - 0.3 * t, 20 * s, 10 + 15 * s, 90.0)        # occluded
    put("H2", 262.4 + 2.2 * t, 150.8 + 0.2 * t, -25 * s, 20 + 0 * s, 0.0)          # leaves the image
    put("H3", 40.2 + 0.5 * t, 200.9 - 0.7 * t, 45 + 30 * s, 30 - 10 * s, 120.0)
    return out


def _occluder(truth, frame):
    """Rectangle (u0, v0, u1, v1) px covering H1 in ``frame`` (with a margin)."""
    (u, v) = truth["H1"][0][frame]
    m = RADIUS_PX + 6
    return int(u - m), int(v - m), int(u + m) + 1, int(v + m) + 1


def render_frame(truth, frame, rng, dtype=np.uint8):
    """One frame of the sequence (all targets composited, then blur, occluder, noise)."""
    cov = np.zeros((H, W), np.float32)
    for uv, angle, aff in truth.values():
        cov += render_coverage("quadrant", (W, H), uv[frame], RADIUS_PX, angle_deg=angle[frame],
                               affine=aff[frame], supersample=6)
    black, white = (20.0, 230.0) if dtype == np.uint8 else (240.0, 3000.0)
    signal = white + (black - white) * gaussian_blur(cov, BLUR_PX).astype(np.float64)
    if frame in OCCLUDED:
        u0, v0, u1, v1 = _occluder(truth, frame)
        signal[v0:v1, u0:u1] = GREY_DN * (1 if dtype == np.uint8 else 16)
    return add_sensor_noise(signal, 1.5 if dtype == np.uint8 else 24.0, dtype=dtype, rng=rng)


def write_case(root, truth, frames, seed_offsets=None, seeds=None, options="", algorithm="correlation_advanced"):
    """A case folder: case.toml, calibration JSON, target CSVs, seeds.csv, video/cam_0/*.png."""
    root.mkdir(parents=True, exist_ok=True)
    (root / "video" / "cam_0").mkdir(parents=True, exist_ok=True)
    for i, img in enumerate(frames):
        cv2.imwrite(str(root / "video" / "cam_0" / f"frame_{i:04d}.png"), img)
    (root / "calib").mkdir(exist_ok=True)
    (root / "calib" / "cam_0.json").write_text(json.dumps({
        "id": "cam_0", "image_size": [W, H], "K": [[400.0, 0, 160.0], [0, 400.0, 120.0], [0, 0, 1]],
        "dist": [0, 0, 0, 0, 0]}))
    (root / "car.csv").write_text("id,x,y,z\nC1,0,0,0\nC2,100,0,0\nC3,0,100,0\n")
    (root / "head.csv").write_text("id,x,y,z\nH1,0,0,0\nH2,50,0,0\nH3,0,50,0\nH4,0,0,50\n")
    if seeds is None:
        seeds = {tid: (0, uv[0] + seed_offsets[tid]) for tid, (uv, _, _) in truth.items()}
    lines = ["frame,camera,target,u,v"] + [f"{f},cam_0,{t},{float(uv[0])!r},{float(uv[1])!r}" for t, (f, uv) in seeds.items()]
    (root / "seeds.csv").write_text("\n".join(lines) + "\n")
    (root / "case.toml").write_text(f"""fps = 1000.0

[cameras.cam_0]
calibration = "calib/cam_0.json"
video = "video/cam_0"
orientation = "static"

[car]
targets = "car.csv"

[bodies.head]
targets = "head.csv"

[tracking]
algorithm = "{algorithm}"
seeds = "seeds.csv"
{options}
""")
    return root / "case.toml"


def _offsets(truth, rng, max_px=1.5):
    """Seed click errors: random directions, lengths in [0.5, max_px] px."""
    out = {}
    for tid in truth:
        a, r = rng.uniform(0, 2 * math.pi), rng.uniform(0.5, max_px)
        out[tid] = np.array([r * math.cos(a), r * math.sin(a)])
    return out


@pytest.fixture(scope="module")
def sequence():
    truth = _trajectories()
    rng = np.random.default_rng(7)
    frames = [render_frame(truth, i, rng) for i in range(N_FRAMES)]
    return truth, frames


@pytest.fixture(scope="module")
def case_8bit(sequence, tmp_path_factory):
    truth, frames = sequence
    root = tmp_path_factory.mktemp("case8")
    return write_case(root, truth, frames, _offsets(truth, np.random.default_rng(3)))


def _visibility(truth, tid, frame):
    """'must' (fully visible with room for the detector window), 'never', or 'maybe'."""
    u, v = truth[tid][0][frame]
    if tid == "H1" and frame in OCCLUDED:
        return "never"
    if not (0 <= u <= W - 1 and 0 <= v <= H - 1):
        return "never"
    # Detector windows reach about a template half-size plus the search radius (and the
    # affine's stretch) beyond the centre.
    margin = template_size_px(RADIUS_PX) // 2 * 1.5 + 8
    if margin <= u <= W - 1 - margin and margin <= v <= H - 1 - margin:
        return "must"
    return "maybe"


def _errors(tracks, truth):
    """Per row: error vector (N, 2) px, plus the (target, frame) keys."""
    err, keys = [], []
    for f, t, uv in zip(tracks.frame, tracks.target, tracks.uv_px):
        err.append(uv - truth[t][0][f])
        keys.append((t, int(f)))
    return np.array(err), keys


# ----------------------------------------------------------------------------- through the CLI
@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_track_cli_moving_rotating_occluded(case_8bit, sequence, tmp_path, algorithm, capsys):
    truth, _ = sequence
    out = tmp_path / "out"
    rc = main(["track", str(case_8bit), "--out", str(out), "--algorithm", algorithm])
    assert rc == 0, capsys.readouterr().err
    tracks = read_tracks(out / "tracks.csv")
    assert np.isfinite(tracks.quality).all() and (tracks.quality >= 0.6).all() and (tracks.quality <= 1).all()
    assert set(tracks.camera) == {"cam_0"}
    err, keys = _errors(tracks, truth)
    got = set(keys)
    # No row while a target is occluded or outside the image.
    never = {(t, f) for t in truth for f in range(N_FRAMES) if _visibility(truth, t, f) == "never"}
    assert not (got & never), sorted(got & never)
    # Every row is accurate (rows near the border included).
    rms_tol, max_tol = TOLERANCE_PX[algorithm]
    dist = np.hypot(err[:, 0], err[:, 1])
    assert math.sqrt(np.mean(dist**2)) < rms_tol, (algorithm, math.sqrt(np.mean(dist**2)))
    assert dist.max() < max_tol, (algorithm, keys[int(dist.argmax())], dist.max())
    # Seeds are measured (refined), not copied: seed rows are on the truth.
    seed_err = [d for d, (t, f) in zip(dist, keys) if f == 0]
    assert len(seed_err) == len(truth) and max(seed_err) < max_tol
    if algorithm in ROTATION_INVARIANT:
        must = {(t, f) for t in truth for f in range(N_FRAMES) if _visibility(truth, t, f) == "must"}
        assert must <= got, sorted(must - got)[:10]
    # Re-acquisition after the occlusion: H1 has rows after OCCLUDED ends (all of them for the
    # rotation-invariant algorithms, checked above).
    assert any(("H1", f) in got for f in range(OCCLUDED.stop, N_FRAMES))
    assert any(("H1", f) in got for f in range(0, OCCLUDED.start))
    # H2 leaves the image: tracked while inside, then no rows.
    h2 = sorted(f for t, f in keys if t == "H2")
    assert h2[0] == 0 and h2 == list(range(h2[-1] + 1))


def test_track_case_in_memory_equals_cli(case_8bit, sequence, tmp_path, capsys):
    """The stage: ``track_case`` on a loaded case returns the rows ``mdh track`` writes (against
    the truth), writes no file and prints nothing; ``mdh track`` prints its two lines."""
    truth, _ = sequence
    before = sorted(p.name for p in case_8bit.parent.rglob("*"))
    tracks = track_case(load_case(case_8bit, need_videos=True))
    assert capsys.readouterr().out == ""
    assert sorted(p.name for p in case_8bit.parent.rglob("*")) == before
    err, keys = _errors(tracks, truth)
    assert len(keys) > 0 and np.hypot(err[:, 0], err[:, 1]).max() < TOLERANCE_PX["correlation_advanced"][1]
    seeded = seed_case(load_case(case_8bit, need_videos=True), algorithm="correlation_advanced")
    assert seeded.n_targets == len(truth) and [job[0] for job in seeded.jobs] == ["cam_0"]
    assert main(["track", str(case_8bit), "--out", str(tmp_path / "o")]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith(f"tracked {len(truth)} targets in 1 camera(s) with correlation_advanced: {len(tracks)} rows")
    assert out[1] == f"wrote {tmp_path / 'o' / 'tracks.csv'}"
    written = read_tracks(tmp_path / "o" / "tracks.csv")
    key = lambda tr: sorted((int(f), c, t, u, v) for f, c, t, (u, v) in zip(tr.frame, tr.camera, tr.target, tr.uv_px))
    assert key(written) == key(tracks)


def test_track_correlation_advanced_16bit_rms(sequence, tmp_path):
    """16-bit (12-bit data) PNGs, through the CLI: correlation_advanced within 0.05 px RMS."""
    truth = sequence[0]
    rng = np.random.default_rng(11)
    frames = [render_frame(truth, i, rng, dtype=np.uint16) for i in range(N_FRAMES)]
    case = write_case(tmp_path / "c16", truth, frames, _offsets(truth, rng))
    assert main(["track", str(case), "--out", str(tmp_path / "o")]) == 0
    tracks = read_tracks(tmp_path / "o" / "tracks.csv")
    err, keys = _errors(tracks, truth)
    assert math.sqrt(np.mean(np.sum(err**2, axis=1))) < 0.05
    assert ("H1", OCCLUDED.stop) in set(keys) and ("H1", OCCLUDED.start) not in set(keys)


def test_image_template_and_acceleration_options(case_8bit, sequence, tmp_path):
    """template = "image" (cut once from the seed frame), prediction = "acceleration",
    per-target radius: same rows and accuracy as the rendered model."""
    truth, frames = sequence
    opts = ('template = "image"\nprediction = "acceleration"\n'
            '[tracking.targets.C1]\ntarget_radius_px = 8.0\n')
    case = write_case(tmp_path / "c", truth, frames, _offsets(truth, np.random.default_rng(3)), options=opts)
    assert main(["track", str(case), "--out", str(tmp_path / "o")]) == 0
    tracks = read_tracks(tmp_path / "o" / "tracks.csv")
    err, keys = _errors(tracks, truth)
    # The template is cut at the measured seed centre, so its seed error (< 0.02 px here)
    # stays as a constant offset; still no drift.
    assert math.sqrt(np.mean(np.sum(err**2, axis=1))) < 0.05
    must = {(t, f) for t in truth for f in range(N_FRAMES) if _visibility(truth, t, f) == "must"}
    assert must <= set(keys)


# ----------------------------------------------------------------------------- partial occlusion
def _sheet_edge_u(frame):
    """Right edge (u, px) of a grey sheet sliding right over H1 from frame 8, back from 24."""
    if frame < 8:
        return -1.0
    return 80 + 2.5 * (min(frame, 24) - 8) - (5.0 * (frame - 24) if frame > 24 else 0.0)


@pytest.fixture(scope="module")
def sliding_sheet(sequence):
    truth = sequence[0]
    rng = np.random.default_rng(17)
    frames = []
    for i in range(N_FRAMES):
        uv, angle, aff = truth["H1"]
        cov = render_coverage("quadrant", (W, H), uv[i], RADIUS_PX, angle_deg=angle[i], affine=aff[i], supersample=6)
        signal = 230 - 210 * gaussian_blur(cov, BLUR_PX).astype(np.float64)
        signal[150:200, :max(0, int(_sheet_edge_u(i)))] = GREY_DN
        frames.append(add_sensor_noise(signal, 1.5, rng=rng))
    return truth["H1"][0], InMemoryFrames(frames)


@pytest.mark.parametrize("algorithm", ROTATION_INVARIANT)
def test_partial_occlusion_gives_no_biased_rows(sliding_sheet, algorithm):
    """An edge sliding over the target: rows stay accurate (the quality drop marks the target
    lost before the bias grows), none while the centre is covered, re-acquired afterwards."""
    uv, reader = sliding_sheet
    tr = track_camera(reader, {"H1": (0, uv[0] + [1.0, 0.5])}, algorithm, {"workers": 1})
    err = np.hypot(*(tr.uv_px - uv[tr.frame]).T)
    assert err.max() < 0.05, (algorithm, tr.frame[err.argmax()], err.max())
    covered = [f for f in range(N_FRAMES) if _sheet_edge_u(f) > uv[f][0]]
    assert covered and not set(covered) & set(tr.frame.tolist())
    assert set(range(8)) <= set(tr.frame.tolist())
    assert set(range(27, N_FRAMES)) <= set(tr.frame.tolist())     # re-acquired


def test_partial_occlusion_without_quality_drop_is_biased(sliding_sheet):
    """Control: with the relative-quality test off, correlation_advanced does report biased
    rows of the half-covered target (so the test above can fail)."""
    uv, reader = sliding_sheet
    tr = track_camera(reader, {"H1": (0, uv[0] + [1.0, 0.5])}, "correlation_advanced",
                              {"workers": 1, "quality_drop": 1.0})
    err = np.hypot(*(tr.uv_px - uv[tr.frame]).T)
    assert err.max() > 0.08


# ----------------------------------------------------------------------------- no drift
def test_no_drift_long_sequence():
    """Over 300 frames of a target moving 0.37 px/frame and rotating 60 degrees, the error stays
    bounded: the last 50 frames are no worse than the first 50 (a template re-cut from tracked
    positions would random-walk)."""
    n = 300
    rng = np.random.default_rng(5)
    t = np.arange(n)
    uv = np.column_stack([40.3 + 0.37 * t, 60.8 + 6 * np.sin(t / 40)])
    angle = 60.0 * t / n

    class Frames:
        image_size = (200, 120)

        def __len__(self):
            return n

        def read_gray(self, i):
            cov = render_coverage("quadrant", (200, 120), uv[i], 7.0, angle_deg=angle[i], supersample=6)
            return add_sensor_noise(230 - 210 * gaussian_blur(cov, 0.8).astype(float), 1.5, rng=rng)

    tr = track_camera(Frames(), {"T": (0, uv[0] + [1.1, -0.9])}, "correlation_advanced", {"workers": 1})
    assert list(tr.frame) == list(range(n))
    err = np.hypot(*(tr.uv_px - uv).T)
    assert err.max() < 0.1
    first, last = np.sqrt(np.mean(err[:50] ** 2)), np.sqrt(np.mean(err[-50:] ** 2))
    assert last < 2 * first + 0.01, (first, last)


# ----------------------------------------------------------------------------- units
def test_estimate_target_shape_radius_and_angle():
    for r_true, a_true in ((4.0, 0.0), (7.5, 37.0), (15.0, 100.0), (25.0, 160.0)):
        s = int(4 * r_true + 30)
        cov = render_coverage("quadrant", (s, s), (s / 2 + 0.3, s / 2 - 0.2), r_true, angle_deg=a_true)
        img = (230 - 210 * gaussian_blur(cov, 0.7)).astype(np.float32)
        r, a, score = estimate_target_shape(img, (s / 2 + 1.2, s / 2 + 0.8))
        assert abs(math.log(r / r_true)) < 0.06, (r, r_true)
        assert abs((a - a_true + 90) % 180 - 90) <= 7.5 + 1e-9, (a, a_true)
        assert score > 0.9


def test_predict_velocity_acceleration_coast():
    hist = [(3, 10.0, 5.0), (4, 11.0, 5.5), (5, 12.5, 6.5)]
    assert predict_position(hist, 6, 25, False) == pytest.approx((14.0, 7.5))
    # quadratic through 10, 11, 12.5 -> 14.5 (second difference 0.5)
    assert predict_position(hist, 6, 25, True) == pytest.approx((14.5, 8.0))
    # lost: keeps moving coast_frames frames after the last measurement, then holds
    assert predict_position(hist, 9, 25, True) == pytest.approx((12.5 + 4 * 1.5, 6.5 + 4 * 1.0))
    assert predict_position(hist, 50, 10, False) == pytest.approx((12.5 + 10 * 1.5, 6.5 + 10))
    # a gap in the history: velocity over the gap
    assert predict_position([(0, 0.0, 0.0), (4, 2.0, 4.0)], 5, 25, True) == pytest.approx((2.5, 5.0))


def test_parallel_jobs_equal_serial(sequence, tmp_path, monkeypatch):
    """Splitting the targets over two worker processes gives the same rows as one process."""
    from functools import partial

    from mdh_core.io.video import open_video

    truth, frames = sequence
    folder = tmp_path / "v"
    folder.mkdir()
    for i, img in enumerate(frames[:20]):
        cv2.imwrite(str(folder / f"f{i:03d}.png"), img)
    seeds = {t: (0, uv[0] + 0.7) for t, (uv, _, _) in truth.items()}
    reader = open_video(folder)
    opts = resolve_options({"workers": 2})
    seeded = seed_targets(reader, seeds, "correlation_advanced", opts)
    serial = track_seeded(reader, seeded, "correlation_advanced", opts, "cam_0")
    monkeypatch.setattr(workers, "PARALLEL_MIN_MEASUREMENTS", 0)
    calls = []
    parts = run_jobs([("cam_0", partial(open_video, folder), len(reader), seeded)],
                             "correlation_advanced", opts,
                             progress=lambda it, total, desc: (calls.append(total), it)[1])
    assert len(parts) == 2 and calls == [2 * 20]
    par = concat_tracks(parts)
    key = lambda tr: sorted((int(f), t, round(u, 9), round(v, 9)) for f, t, (u, v) in zip(tr.frame, tr.target, tr.uv_px))
    assert key(par) == key(serial) and len(serial) > 0
    # workers started ahead (mdh run starts them before the seeding): the same rows
    pool = workers.WorkerPool(2, warm=True)
    try:
        pooled = run_jobs([("cam_0", partial(open_video, folder), len(reader), seeded)], "correlation_advanced",
                          opts, pool=pool)
    finally:
        pool.close()
    assert len(pooled) == 2 and key(concat_tracks(pooled)) == key(serial)
    # MDH_MAX_WORKERS (mdh batch --task-cpus) caps the case's workers: one process, one part
    monkeypatch.setenv("MDH_MAX_WORKERS", "1")
    capped = run_jobs([("cam_0", partial(open_video, folder), len(reader), seeded)],
                              "correlation_advanced", opts)
    assert len(capped) == 1 and key(capped[0]) == key(serial)


def test_expected_work_before_seeding(case_8bit):
    """The work that decides whether workers are started ahead: seeded targets x frames per camera."""
    case = load_case(case_8bit, need_videos=True)
    seeds = read_tracks(case.tracking.seeds)
    n_frames = {c: len(open_video_of(case, c)) for c in case.cameras}
    want = sum(len(set(seeds.target[seeds.camera == c])) * n for c, n in n_frames.items())
    n, work = workers.expected_work(case)
    assert work == want > 0 and n >= 1
    with workers.prestarted_workers(case) as pool:       # far below PARALLEL_MIN_MEASUREMENTS
        assert pool is None
    from dataclasses import replace

    bad = replace(case, tracking=replace(case.tracking, seeds=case_8bit.parent / "missing.csv"))
    assert workers.expected_work(bad) == (0, 0)           # seed_case reports the problem


def open_video_of(case, cam):
    from mdh_core.io.video import open_video

    return open_video(case.cameras[cam].video)


# ----------------------------------------------------------------------------- errors
def _run_err(case, out, capsys):
    rc = main(["track", str(case), "--out", str(out)])
    err = capsys.readouterr().err.strip()
    return rc, err


def test_error_missing_seeds_file(case_8bit, tmp_path, capsys):
    case = tmp_path / "case.toml"
    text = case_8bit.read_text().replace('seeds = "seeds.csv"', 'seeds = "nope.csv"')
    case.write_text(text.replace('"calib/', f'"{case_8bit.parent}/calib/').replace('"video/', f'"{case_8bit.parent}/video/')
                    .replace('"car.csv"', f'"{case_8bit.parent}/car.csv"').replace('"head.csv"', f'"{case_8bit.parent}/head.csv"'))
    rc, err = _run_err(case, tmp_path / "o", capsys)
    assert rc == 2 and len(err.splitlines()) == 1 and "nope.csv" in err
    assert not (tmp_path / "o" / "tracks.csv").exists()


@pytest.mark.parametrize("what, seed, expect", [
    ("outside", (0, (400.0, 20.0)), "outside the 320x240 image"),
    ("no target", (0, (300.0, 20.0)), "no quadrant target found"),
    ("frame", (99, (60.0, 60.0)), "seed frame 99 is outside the video"),
])
def test_error_bad_seed(sequence, tmp_path, capsys, what, seed, expect):
    truth, frames = sequence
    seeds = {t: (0, uv[0]) for t, (uv, _, _) in truth.items()}
    seeds["C2"] = (seed[0], np.array(seed[1]))
    case = write_case(tmp_path / "c", truth, frames[:3], seeds=seeds, options='on_seed_failure = "error"')
    rc, err = _run_err(case, tmp_path / "o", capsys)
    assert rc == 2 and len(err.splitlines()) == 1, err
    assert err.startswith("mdh: error:") and expect in err and "'C2'" in err and "cam_0" in err, err
    assert not (tmp_path / "o" / "tracks.csv").exists()


@pytest.mark.parametrize("what, seed, expect", [
    ("outside", (0, (400.0, 20.0)), "outside the 320x240 image"),
    ("no target", (0, (300.0, 20.0)), "no quadrant target found"),
    ("frame", (99, (60.0, 60.0)), "seed frame 99 is outside the video"),
])
def test_bad_seed_skipped_by_default(sequence, tmp_path, capsys, what, seed, expect):
    """Default on_seed_failure = "skip": the target is not tracked in that camera, one warning
    line names camera, target, frame and why, the other targets are tracked as usual."""
    truth, frames = sequence
    seeds = {t: (0, uv[0]) for t, (uv, _, _) in truth.items()}
    seeds["C2"] = (seed[0], np.array(seed[1]))
    case = write_case(tmp_path / "c", truth, frames[:3], seeds=seeds)
    rc, err = _run_err(case, tmp_path / "o", capsys)
    assert rc == 0, err
    warn = [line for line in err.splitlines() if line.startswith("mdh: warning:")]
    assert len(warn) == 1, err
    assert expect in warn[0] and "'C2'" in warn[0] and "cam_0" in warn[0] and f"frame {seed[0]}" in warn[0], warn
    tracks = read_tracks(tmp_path / "o" / "tracks.csv")
    assert "C2" not in set(tracks.target) and set(tracks.target) == set(truth) - {"C2"}
    assert len(tracks) == 3 * (len(truth) - 1)


def test_all_seeds_failing_is_an_error(sequence, tmp_path, capsys):
    truth, frames = sequence
    seeds = {t: (0, np.array([300.0, 20.0])) for t in truth}
    case = write_case(tmp_path / "c", truth, frames[:3], seeds=seeds)
    rc, err = _run_err(case, tmp_path / "o", capsys)
    assert rc == 2 and err.splitlines()[-1].startswith("mdh: error:") and "no seed could be measured" in err, err
    assert not (tmp_path / "o" / "tracks.csv").exists()


def test_error_camera_without_video_and_bad_options(sequence, tmp_path, capsys):
    truth, frames = sequence
    case = write_case(tmp_path / "c", truth, frames[:3], seed_offsets={t: np.zeros(2) for t in truth})
    text = case.read_text()
    case.write_text(text.replace('video = "video/cam_0"\n', ""))
    rc, err = _run_err(case, tmp_path / "o", capsys)
    assert rc == 2 and len(err.splitlines()) == 1 and "cam_0" in err and "video" in err, err
    case.write_text(text.replace('video = "video/cam_0"', 'video = "video/missing"'))
    rc, err = _run_err(case, tmp_path / "o", capsys)
    assert rc == 2 and len(err.splitlines()) == 1 and "missing" in err, err
    for opt, expect in (("min_quality = 1.5", "min_quality"), ("target_kind = \"cross\"", "target_kind"),
                        ("serch_radius_px = 3", "serch_radius_px"), ("workers = 0", "workers"),
                        ("on_seed_failure = \"ignore\"", "on_seed_failure")):
        case.write_text(text + opt + "\n")
        rc, err = _run_err(case, tmp_path / "o", capsys)
        assert rc == 2 and len(err.splitlines()) == 1 and expect in err, err


def test_resolve_options_defaults_and_overrides():
    o = resolve_options({"min_quality": 0.7, "targets": {"A": {"target_kind": "dot", "target_radius_px": 5}}})
    assert o.default.min_quality == 0.7 and o.default.target_kind is None     # None: measured per seed
    assert o.for_target("A").target_kind == "dot" and o.for_target("A").target_radius_px == 5.0
    assert o.for_target("A").min_quality == 0.7 and o.for_target("B") is o.default
    with pytest.raises(MdhInputError, match="targets.A"):
        resolve_options({"targets": {"A": {"coast_frames": 3}}})


# ----------------------------------------------------------------------------- neighbour prediction
def _similarity_lstsq(src, dst):
    """Reference: the 4-parameter similarity by numpy least squares on the linear system
    ``[u -v 1 0; v u 0 1] (ar, ai, bu, bv) = (u', v')``."""
    rows, rhs = [], []
    for (u, v), (u2, v2) in zip(src, dst):
        rows += [[u, -v, 1.0, 0.0], [v, u, 0.0, 1.0]]
        rhs += [u2, v2]
    ar, ai, bu, bv = np.linalg.lstsq(np.array(rows), np.array(rhs), rcond=None)[0]
    return complex(ar, ai), complex(bu, bv)


def test_fit_similarity_against_opencv_and_lstsq():
    rng = np.random.default_rng(2)
    for _ in range(20):
        n = int(rng.integers(2, 7))
        src = rng.uniform(0, 640, (n, 2))
        scale, ang = rng.uniform(0.8, 1.25), rng.uniform(-0.5, 0.5)
        a_true = scale * complex(math.cos(ang), math.sin(ang))
        z = a_true * (src @ [1, 1j]) + complex(*rng.uniform(-50, 50, 2))
        dst = np.column_stack([z.real, z.imag])
        a, b = fit_similarity(src.tolist(), dst.tolist())
        assert abs(a - a_true) < 1e-9
        # exact points: OpenCV's 4-DoF estimate (partial affine) is the same transform (to its
        # iterative refinement's ~2e-5 px on the shift)
        M, _ = cv2.estimateAffinePartial2D(src.reshape(-1, 1, 2), dst.reshape(-1, 1, 2), method=cv2.LMEDS)
        np.testing.assert_allclose([a.real, a.imag], [M[0, 0], M[1, 0]], atol=1e-6)
        np.testing.assert_allclose([b.real, b.imag], [M[0, 2], M[1, 2]], atol=1e-4)
        # noisy points: the least-squares optimum
        noisy = dst + rng.normal(0, 0.5, dst.shape)
        a, b = fit_similarity(src.tolist(), noisy.tolist())
        a_ref, b_ref = _similarity_lstsq(src, noisy)
        assert abs(a - a_ref) < 1e-9 and abs(b - b_ref) < 1e-6
    # one point: a shift; an implausible scale (neighbours nearly coincident): the mean shift
    assert fit_similarity([(3.0, 4.0)], [(5.5, 3.0)]) == (1, complex(2.5, -1.0))
    a, b = fit_similarity([(0.0, 0.0), (1.0, 0.0)], [(10.0, 0.0), (13.0, 0.0)])
    assert a == 1 and b == pytest.approx(complex(11.0, 0.0))     # shifts 10 and 12


def test_split_keeps_owners_together():
    def st(t, owner):
        return SeededTarget(t, 0, None, None, TargetOptions(), owner)

    seeded = [st("C1", "car"), st("H1", "head"), st("C2", "car"), st("H2", "head"), st("C3", "car")]
    groups = split_targets(seeded, 2)
    assert sorted([s.target for s in g] for g in groups) == [["C1", "C2", "C3"], ["H1", "H2"]]
    # fewer owners than groups, or unknown owners: round robin
    assert [[s.target for s in g] for g in split_targets(seeded, 3)] == [["C1", "H2"], ["H1", "C3"], ["C2"]]
    anon = [replace(s, owner=None) for s in seeded]
    assert [[s.target for s in g] for g in split_targets(anon, 2)] == [["C1", "C2", "C3"], ["H1", "H2"]]


#: Synthetic crash cases (synthetic.fastvideo): head targets up to 9 px/frame and 1 px/frame^2,
#: a handover target seeded at 40 % of the sequence at peak head speed.
CRASH = dict(video=True, n_frames=60, n_cameras=2, image_size=(640, 512), focal_px=1000.0)
#: Required on them (measured after the neighbour prediction, seeds 0-3: coverage 1.000 of the
#: truth rows, handover and re-acquired targets 1.000, RMS 0.011-0.014 px, max 0.041 px; before
#: it: coverage 0.964 / 0.90-0.91 with the occluder, handover 0.06, re-acquired 0.0 for 5 of
#: 6 occluded targets, and re-acquisitions on wrong targets up to 33 px off).
CRASH_COVERAGE = 0.95
CRASH_HANDOVER_COVERAGE = 0.95
CRASH_REACQUIRED = 0.90
CRASH_RMS_PX = 0.05
CRASH_MAX_PX = 0.15
#: A row without truth (a target partly covered, drawn but not whole) must still be on its
#: target, px (else it latched onto another target or the background).
CRASH_EXTRA_ROW_PX = 1.0


@pytest.fixture(scope="module")
def crash_cases(tmp_path_factory):
    from synthetic.fastcase import SynthSpec, make_case

    root = tmp_path_factory.mktemp("crash")
    specs = {"handover": SynthSpec(seed=1, **CRASH), "occluder": SynthSpec(seed=2, occluder=True, **CRASH)}
    return {k: (spec, make_case(spec, root / k, truth_distances=False)) for k, spec in specs.items()}


def _crash_figures(spec, case_path, out_dir, capsys):
    """Track a synthetic crash case through the CLI and compare with its exact truth."""
    from mdh_core.io.case import load_case
    from synthetic.fastcase import generate
    from synthetic.fastvideo import OCCLUDER_WINDOW

    assert main(["track", str(case_path), "--out", str(out_dir)]) == 0, capsys.readouterr().err

    def rows(tr):
        return {(int(f), c, t): uv for f, c, t, uv in zip(tr.frame, tr.camera, tr.target, tr.uv_px)}

    got = rows(read_tracks(out_dir / "tracks.csv"))
    truth = rows(read_tracks(case_path.parent / "truth" / "tracks.csv"))
    sc = generate(spec)
    assert rows(sc.truth_tracks).keys() == truth.keys()
    drawn = rows(sc.drawn_tracks)
    common = [k for k in truth if k in got]
    err = np.array([np.linalg.norm(got[k] - truth[k]) for k in common])
    extra_err = [np.linalg.norm(got[k] - drawn[k]) if k in drawn else math.inf for k in got if k not in truth]
    fig = dict(coverage=len(common) / len(truth), rms=float(np.sqrt(np.mean(err**2))), max=float(err.max()),
               extra_max=max(extra_err, default=0.0))
    new, f_new = sc.handover["new_target"], sc.handover["new_from_frame"]
    for cam in ("cam_0", "cam_1"):
        keys = [k for k in truth if k[1] == cam and k[2] == new]
        assert keys and min(k[0] for k in keys) >= f_new
        fig[f"handover_{cam}"] = sum(k in got for k in keys) / len(keys)
    if spec.occluder:
        # occluded = head targets with truth rows without the occluder but not with it (cam_0)
        owner = load_case(case_path).target_owner()
        plain = rows(generate(replace(spec, occluder=False)).truth_tracks)
        a, b = (int(round(w * spec.n_frames)) for w in OCCLUDER_WINDOW)
        hidden = {t for (f, c, t) in set(plain) - set(truth) if c == "cam_0" and owner[t] != "car"}
        fig["reacquired"] = {}
        for t in sorted(hidden):
            after = [k for k in truth if k[1] == "cam_0" and k[2] == t and k[0] >= b]
            if len(after) >= 5:          # not the handover's lost target (no rows from 60 % on)
                fig["reacquired"][t] = sum(k in got for k in after) / len(after)
        assert len(fig["reacquired"]) >= 3, fig
    print(fig)
    return fig


def test_crash_handover_target_tracked_from_its_seed(crash_cases, tmp_path, capsys):
    """A target seeded mid-sequence at peak head speed gets its motion from its neighbours."""
    spec, case = crash_cases["handover"]
    fig = _crash_figures(spec, case, tmp_path / "o", capsys)
    assert fig["handover_cam_0"] >= CRASH_HANDOVER_COVERAGE and fig["handover_cam_1"] >= CRASH_HANDOVER_COVERAGE, fig
    assert fig["coverage"] >= CRASH_COVERAGE and fig["rms"] < CRASH_RMS_PX and fig["max"] < CRASH_MAX_PX, fig
    assert fig["extra_max"] < CRASH_EXTRA_ROW_PX, fig


def test_crash_occluded_targets_reacquired(crash_cases, tmp_path, capsys):
    """After ~10 frames behind an airbag-like sphere the head targets are found again: their
    prediction follows their tracked neighbours (a coasting one overshoots by tens of px)."""
    spec, case = crash_cases["occluder"]
    fig = _crash_figures(spec, case, tmp_path / "o", capsys)
    assert all(v >= CRASH_REACQUIRED for v in fig["reacquired"].values()), fig
    assert fig["handover_cam_0"] >= CRASH_HANDOVER_COVERAGE and fig["handover_cam_1"] >= CRASH_HANDOVER_COVERAGE, fig
    assert fig["coverage"] >= CRASH_COVERAGE and fig["rms"] < CRASH_RMS_PX and fig["max"] < CRASH_MAX_PX, fig
    assert fig["extra_max"] < CRASH_EXTRA_ROW_PX, fig


def test_crash_without_neighbour_prediction_fails(crash_cases, tmp_path, capsys, monkeypatch):
    """Control: with the neighbour prediction, the wide search and the acquisition from the
    geometry off (constant velocity and coasting only), the handover target is lost after its
    seed and the occluded targets are not re-acquired, so the two tests above can fail."""
    monkeypatch.setattr(predict, "NEIGHBOUR_COUNT", 0)
    monkeypatch.setattr(loop, "wide_search", lambda *a, **k: [])
    monkeypatch.setattr(acquire, "PNP_MIN_TARGETS", 10**6)
    spec, case = crash_cases["occluder"]
    fig = _crash_figures(spec, case, tmp_path / "o", capsys)
    assert fig["handover_cam_0"] < 0.5 and fig["handover_cam_1"] < 0.5, fig
    assert sum(v < CRASH_REACQUIRED for v in fig["reacquired"].values()) >= 3, fig
    assert fig["coverage"] < CRASH_COVERAGE, fig


def test_anchor_neighbours_same_owner_and_prediction():
    """Neighbours: same owner, measured in the anchor frame, nearest first; for a just-seeded
    target only targets tracked before. The prediction maps the anchor position through the
    neighbours' similarity (reference: the true similarity applied to the target)."""
    a_true, b_true = 1.05 * complex(math.cos(0.2), math.sin(0.2)), complex(7.0, -3.0)

    def move(u, v):
        z = a_true * complex(u, v) + b_true
        return z.real, z.imag

    start = {"T": (100.0, 100.0), "H1": (130.0, 100.0), "H2": (100.0, 160.0), "H3": (60.0, 60.0),
             "H4": (300.0, 300.0), "C1": (101.0, 101.0), "N": (105.0, 100.0)}
    names = list(start)
    owners = ["head"] * 5 + ["car", "head"]
    starts = [10, 0, 0, 0, 0, 0, 10]          # T and N seeded in frame 10
    hists = [[(10, *start[t])] if s == 10 else [(9, *start[t]), (10, *start[t])] for t, s in zip(names, starts)]
    fa, cand = neighbour_anchor(0, hists, owners, starts, range(len(names)))
    assert fa == 10 and [names[j] for j, _, _ in cand] == ["H1", "H3", "H2", "H4"]   # no C1 (car), no N (new)
    # frame 11: H1, H2, H4 measured (moved rigidly), H3 not (lost)
    for t in ("H1", "H2", "H4"):
        hists[names.index(t)].append((11, *move(*start[t])))
    anchor = (fa, cand, None)
    u, v, a = neighbour_prediction(anchor, hists, 11, start["T"])
    assert (u, v) == pytest.approx(move(*start["T"]), abs=1e-9) and abs(a - a_true) < 1e-12
    # uses the NEIGHBOUR_COUNT nearest measured ones: H1, H2, H4 (3); none measured -> None
    assert neighbour_prediction(anchor, hists, 12, start["T"]) is None
    # the guess for the local affine turns and scales with them
    np.testing.assert_allclose(rotate_affine(a, np.eye(2)),
                               1.05 * np.array([[math.cos(0.2), -math.sin(0.2)], [math.sin(0.2), math.cos(0.2)]]))


# ----------------------------------------------------------------------------- seed: foreshortening
#: The foreshortened head target of the Blender render /tmp/sc/bl (cam_0, H02): local affine
#: (image px per target px, up to the sign: a quadrant pattern repeats every 180 degrees).
H02_AFFINE = np.array([[0.643, 0.185], [0.200, 0.894]])


def _card_near_black(centre, radius_px, affine, rng):
    """A light card (200 DN, radius 1.35 r) with a black quadrant pattern, foreshortened by
    ``affine``, on a mid-grey surface (105 DN) whose silhouette against a black background
    (0 DN) runs 1.5 px beyond the card's right edge (as near a head's silhouette)."""
    size = (64, 64)
    card = render_coverage("dot", size, centre, 1.35 * radius_px, affine=affine, supersample=6)
    pattern = render_coverage("quadrant", size, centre, radius_px, affine=affine, supersample=6)
    uu = np.arange(size[0])[None, :].repeat(size[1], axis=0)
    extent_u = 1.35 * radius_px * math.hypot(affine[0, 0], affine[0, 1])
    surface = np.where(uu > centre[0] + extent_u + 1.5, 0.0, 105.0)
    signal = (surface * (1 - card) + 200.0 * card) * (1 - pattern)
    return add_sensor_noise(gaussian_blur(signal, 0.7).astype(np.float64), 1.5, rng=rng)


@pytest.mark.parametrize("radius", [5.6, None])
def test_seed_foreshortened_light_card_next_to_black(radius):
    """A light card with a dark pattern on a grey surface next to black, foreshortened as the
    Blender head target H02: the seed is found from a 1.1 px click (known or estimated radius)
    and on its exact centre; the untilted NCC search from the click (the old seed) is not."""
    rng = np.random.default_rng(4)
    centre = np.array([31.3, 32.6])
    img = _card_near_black(centre, 5.6, H02_AFFINE, rng)
    click = centre + [0.8, -0.75]
    topts = TargetOptions(target_radius_px=radius)
    s = seed_target(img, "H02", 0, click, "correlation_advanced", topts)
    assert math.hypot(s.seed.u - centre[0], s.seed.v - centre[1]) < 0.05, s.seed
    assert s.seed.quality > 0.9
    # the fitted affine is the truth's (up to the pattern's 180 degree symmetry), within 10 %
    fitted = s.seed.affine @ rotation_matrix(s.model.angle_deg) * s.model.radius_px / 5.6
    assert min(np.abs(fitted - H02_AFFINE).max(), np.abs(fitted + H02_AFFINE).max()) < 0.1, fitted
    # control: the untilted model with the coarse (unmasked) search from the click fails
    from mdh_core.track.detectors import TargetModel, detect
    old = detect(img, click, TargetModel("quadrant", 5.6), "correlation_advanced", 4.0)
    assert old is None or math.hypot(old.u - centre[0], old.v - centre[1]) > 0.5


def test_seed_shape_hypotheses_rank_the_true_foreshortening_first():
    """Masked NCC over the disc: on a clean foreshortened target the best hypothesis is the
    grid point nearest the true affine (tilt 35 deg about 60 deg, pattern angle 30 deg)."""
    true_aff = tilt_affine(35.0, 60.0)
    cov = render_coverage("quadrant", (64, 64), (32.2, 31.7), 7.0, angle_deg=30.0, affine=true_aff, supersample=6)
    img = (230 - 210 * gaussian_blur(cov, 0.7)).astype(np.float32)
    hyps = seed_shape_hypotheses(img, (33.0, 31.0), radius_px=7.0)
    score, r, angle, aff, (u, v) = hyps[0]
    np.testing.assert_allclose(aff, true_aff, atol=1e-12)
    assert angle == 30.0 and r == 7.0 and score > 0.95
    assert math.hypot(u - 32.2, v - 31.7) < 0.3
    assert all(h[0] <= score for h in hyps)


# ----------------------------------------------------------------------------- fast motion
#: The crash compressed to 30 frames: head targets up to 18-20 px/frame and 4.4 px/frame^2.
FAST = dict(video=True, n_frames=30, n_cameras=2, image_size=(640, 512), focal_px=1000.0, seed=5)
#: Required there (measured with the acceleration fallback, the retry from neighbours and the
#: neighbour gate: coverage 1.000, max error 0.038 px, no false row; before them coverage 0.65,
#: 14 rows 20-44 px off (false locks); seeds 6, 7, 9: coverage 1.000, max 0.039 px).
FAST_COVERAGE = 0.90
FAST_MAX_PX = 0.5


@pytest.fixture(scope="module")
def fast_case(tmp_path_factory):
    from synthetic.fastcase import SynthSpec, make_case

    spec = SynthSpec(**FAST)
    return spec, make_case(spec, tmp_path_factory.mktemp("fast"), truth_distances=False)


def _fast_figures(spec, case_path, out_dir, capsys):
    from synthetic.fastcase import generate

    assert main(["track", str(case_path), "--out", str(out_dir)]) == 0, capsys.readouterr().err

    def rows(tr):
        return {(int(f), c, t): uv for f, c, t, uv in zip(tr.frame, tr.camera, tr.target, tr.uv_px)}

    got = rows(read_tracks(out_dir / "tracks.csv"))
    truth = rows(read_tracks(case_path.parent / "truth" / "tracks.csv"))
    drawn = rows(generate(spec).drawn_tracks)
    common = [k for k in truth if k in got]
    err = np.array([np.linalg.norm(got[k] - truth[k]) for k in common])
    extra = [np.linalg.norm(got[k] - drawn[k]) if k in drawn else math.inf for k in got if k not in truth]
    return dict(coverage=len(common) / len(truth), max=float(err.max()), extra_max=max(extra, default=0.0))


def test_fast_motion_followed_without_false_locks(fast_case, tmp_path, capsys):
    spec, case = fast_case
    fig = _fast_figures(spec, case, tmp_path / "o", capsys)
    assert fig["coverage"] >= FAST_COVERAGE and fig["max"] < FAST_MAX_PX, fig
    assert fig["extra_max"] < CRASH_EXTRA_ROW_PX, fig


def test_fast_motion_without_fallbacks_fails(fast_case, tmp_path, capsys, monkeypatch):
    """Control: without the acceleration fallback, the wide search, the group search and the
    neighbour gate the head targets are lost and false locks are written, so the test above can
    fail."""
    monkeypatch.setattr(loop, "ACCEL_FALLBACK_MIN_PX", math.inf)
    monkeypatch.setattr(loop, "wide_search", lambda *a, **k: [])
    monkeypatch.setattr(loop, "group_shift", lambda *a, **k: None)
    monkeypatch.setattr(predict, "NEIGHBOUR_GATE_MIN", 10**6)
    spec, case = fast_case
    fig = _fast_figures(spec, case, tmp_path / "o", capsys)
    assert fig["coverage"] < FAST_COVERAGE or fig["max"] > FAST_MAX_PX, fig
