"""Frames decoded region by region (mdh_core.io.regions): the same pixels as ``read_gray``, and a
tracker that reads no pixel it did not decode (undecoded pixels poisoned with 65535)."""

from __future__ import annotations

import numpy as np
import pytest

from mdh_core.io import regions
from mdh_core.io.regions import LazyFrame, region_reader, window_access
from mdh_core.io.video import open_video
from synthetic import rawfile

POISON = 65535        # beyond 12 bit: any consumer that reads an undecoded pixel sees it


def _write(kind, path, frames, bits=12):
    h, w = frames[0].shape
    args = dict(width=w, height=h, n_frames=len(frames), fps=1000.0, bit_depth=bits)
    if kind == "cine":
        rawfile.write_cine(path, iter(frames), **args)
        return path
    return rawfile.write_mraw(path, iter(frames), **args)[0]


def _frames(h, w, n=3, seed=0):
    rng = np.random.default_rng(seed)
    return [rng.integers(0, 4096, (h, w)).astype(np.uint16) for _ in range(n)]


@pytest.mark.parametrize("kind", ["cine", "mraw"])
@pytest.mark.parametrize("size", [(64, 96), (50, 70)])     # tiles whole; edge tiles partial
def test_lazy_frame_equals_read_gray_in_every_box(tmp_path, kind, size):
    h, w = size
    frames = _frames(h, w)
    path = _write(kind, tmp_path / f"v.{kind}", frames)
    rng = np.random.default_rng(1)
    with open_video(path) as r:
        read = region_reader(r)
        assert read is not None
        for k in range(len(frames)):
            f = LazyFrame(read(k)._packed, w, h, fill=POISON)
            want = r.read_gray(k)
            assert f.shape == want.shape and f.dtype == want.dtype and f.ndim == 2
            boxes = [tuple(int(x) for x in (rng.integers(-10, w), rng.integers(-10, h))) for _ in range(6)]
            boxes = [(u, v, u + int(rng.integers(1, 30)), v + int(rng.integers(1, 30))) for u, v in boxes]
            f.ensure_boxes(boxes)
            covered = np.zeros((h, w), bool)
            for u0, v0, u1, v1 in boxes:
                covered[max(0, v0):max(0, v1), max(0, u0):max(0, u1)] = True
            np.testing.assert_array_equal(f.partial[covered], want[covered])
            assert f.decoded_px == int(np.count_nonzero(f.partial != POISON)) < h * w
            # slices decode what they name, negative bounds as numpy reads them
            np.testing.assert_array_equal(f[3:17, -20:-2], want[3:17, -20:-2])
            np.testing.assert_array_equal(f[-5:], want[-5:])
            # anything else sees the whole frame
            np.testing.assert_array_equal(f[::2, 1], want[::2, 1])
            np.testing.assert_array_equal(np.asarray(f, dtype=np.float32), want.astype(np.float32))
            assert f.mean() == pytest.approx(float(want.mean()))
            np.testing.assert_array_equal(f.partial, want)


def test_region_reader_only_for_12bit_packed_grey(tmp_path, monkeypatch):
    frames8 = [f.astype(np.uint8) for f in _frames(8, 16)]
    with open_video(_write("cine", tmp_path / "a.cine", frames8, bits=8)) as r:
        assert region_reader(r) is None
    with open_video(_write("mraw", tmp_path / "b.mraw", frames8, bits=8)) as r:
        assert region_reader(r) is None
    with open_video(_write("cine", tmp_path / "c.cine", _frames(8, 16))) as r:
        assert region_reader(r) is not None
        monkeypatch.setenv(regions.ENV_FULL_DECODE, "1")
        assert region_reader(r) is None
    assert window_access(np.zeros((2, 2)))[1] is None


def test_batched_fits_read_only_their_boxes():
    """detect_correlation_advanced_many on a poisoned LazyFrame (only the boxes it names are
    decoded) gives the fits of the whole image, bit for bit; the boxes hold every window."""
    from mdh_core.track.detectors import TargetModel, detect_correlation_advanced_many

    from mdh_core.track.targets import render_target

    h, w = 128, 160
    centres = [(40.3, 50.7), (110.2, 30.1), (80.6, 90.4)]
    parts = [render_target("quadrant", (w, h), c, 9.0, blur_sigma_px=0.7, black=300, white=2800,
                           dtype=np.float64) for c in centres]     # quadrant targets, radius 9 px
    floor = parts[0][0, 0]                                        # the background level
    img = np.round(floor + sum(p - floor for p in parts)).astype(np.uint16)
    packed = rawfile.pack_12bit(img.ravel())
    models = [TargetModel("quadrant", 9.0) for _ in centres]
    guesses = [(cu + 0.4, cv - 0.3) for cu, cv in centres]
    affines = [np.eye(2)] * 3
    want = detect_correlation_advanced_many(img, guesses, models, 0.9, affines)
    f = LazyFrame(packed, w, h, fill=POISON)
    seen = []

    def before_cut(boxes):
        seen.extend(boxes)
        f.ensure_boxes(boxes)
    got = detect_correlation_advanced_many(f.partial, guesses, models, 0.9, affines, None, before_cut)
    assert len(seen) == 3 and f.decoded_px < h * w
    for a, b in zip(want, got):
        assert a is not None and b is not None
        assert (a.u, a.v, a.quality) == (b.u, b.v, b.quality)
        np.testing.assert_array_equal(a.affine, b.affine)


@pytest.mark.parametrize("fmt, occluder", [("cine", True), ("mraw", False)])
def test_tracker_on_lazy_frames_equals_whole_frames(tmp_path, fmt, occluder, monkeypatch):
    """The whole tracking stage (seeding, batched fits, losses, acquisition) on RAW video: the
    rows with frames decoded on demand (undecoded pixels poisoned) equal those with whole
    frames, exactly. With an occluder most frames have a target lost, searched wide or
    acquired (whole frame); without, most frames are decoded only around the targets."""
    from mdh_core.io.case import load_case
    from mdh_core.track.stage import seed_case, track_seeded_case
    from synthetic.fastcase import SynthSpec, make_case

    spec = SynthSpec(video=True, n_frames=16, image_size=(480, 384), focal_px=1000.0, bit_depth=16,
                     video_format=fmt, occluder=occluder)
    case = load_case(make_case(spec, tmp_path / "case", truth_distances=False), need_videos=True)
    monkeypatch.setattr(regions, "UNDECODED_VALUE", POISON)
    decoded = []
    real_init = LazyFrame.__init__

    def init(self, *a, **k):
        real_init(self, *a, **k)
        decoded.append(self)
    monkeypatch.setattr(LazyFrame, "__init__", init)
    lazy = track_seeded_case(seed_case(case))
    partial = sum(f.decoded_px < f.size for f in decoded)
    assert decoded and (occluder or partial > len(decoded) // 2), (partial, len(decoded))
    monkeypatch.setenv(regions.ENV_FULL_DECODE, "1")
    n_lazy = len(decoded)
    whole = track_seeded_case(seed_case(case))
    assert len(decoded) == n_lazy           # no LazyFrame with the variable set
    assert len(lazy) == len(whole) > 0
    key = np.lexsort((lazy.target.astype(str), lazy.camera.astype(str), lazy.frame))
    key2 = np.lexsort((whole.target.astype(str), whole.camera.astype(str), whole.frame))
    for a, b in ((lazy.frame, whole.frame), (lazy.target, whole.target), (lazy.uv_px, whole.uv_px),
                 (lazy.quality, whole.quality)):
        np.testing.assert_array_equal(a[key], b[key2])
