"""Tests of mdh_core.batch: ``mdh batch run`` / ``mdh batch synth`` on Ray.

References: ``mdh run`` / ``mdh solve`` / ``mdh distance`` on the same case (per-case outputs
must be byte-identical), numpy minima over ``distances.csv`` and the mean of ``tracks.csv``'s
quality (summary.csv), ``hashlib.sha256`` (content hash), ``tomllib`` (TOML writer), the
synthetic generator's known pixel noise (sweep tracking errors: Gaussian sigma per coordinate
-> 2-D RMS sigma * sqrt(2)), ``mdh validate`` (sweep.csv columns).
"""

import csv
import hashlib
import json
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from contextlib import suppress
from pathlib import Path

import numpy as np
import pytest

ray = pytest.importorskip("ray")

from mdh_core import cli  # noqa: E402
from mdh_core.batch import (  # noqa: E402
    STAMP_NAME,
    batch_run,
    batch_synth,
    case_with_algorithm,
    input_files,
    inputs_digest,
    load_sweep,
)
from mdh_core.batch.isolation import run_isolated  # noqa: E402
from mdh_core.errors import MdhInputError  # noqa: E402
from mdh_core.io.tables import read_distances, read_tracks  # noqa: E402
from synthetic.fastcase import SynthSpec, make_case  # noqa: E402

#: Tiny video cases: one camera (6DoF), 40 frames of 640 x 512 px (~2 s per mdh run).
TINY = dict(video=True, image_size=(640, 512), focal_px=1000.0, n_frames=40, n_cameras=1)
#: summary.csv writes 10 significant digits: relative agreement with the float values.
CSV_REL = 1e-9
#: Sweep: measured tracking RMS of the noisy synthetic tracks vs sigma * sqrt(2) (relative);
#: ~1600 rows give a statistical spread of ~2 %.
NOISE_RMS_REL = 0.1
#: Sweep on rendered videos: pose surface error p95 (mm) and tracking RMS (px) bounds
#: (measured 0.11 mm and 0.014 px on the 2-camera 40-frame case).
SWEEP_SURFACE_P95_MM = 0.5
SWEEP_TRACK_RMS_PX = 0.05


def _mdh(*argv):
    return cli.main([str(a) for a in argv])


def _read_csv(path):
    with open(path, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def _mtimes(folder):
    return {p: p.stat().st_mtime_ns for p in Path(folder).rglob("*") if p.is_file()}


@pytest.fixture(scope="module")
def cases(tmp_path_factory):
    root = tmp_path_factory.mktemp("batch_cases")
    good1 = make_case(SynthSpec(seed=0, **TINY), root / "good1")
    good2 = make_case(SynthSpec(seed=5, **TINY), root / "good2")
    broken = make_case(SynthSpec(seed=7, **TINY), root / "broken")
    seeds = (root / "broken" / "seeds.csv").read_text()
    (root / "broken" / "seeds.csv").write_text("frame,camera,target,u\n0,cam_0,C01,3.0\n")
    return dict(root=root, good1=good1, good2=good2, broken=broken, broken_seeds=seeds)


@pytest.fixture(scope="module")
def first_batch(cases):
    """The batch of 3 through the CLI, with its own in-process Ray start-up."""
    out = cases["root"] / "out"
    if ray.is_initialized():               # (only when run out of order with -k)
        ray.shutdown()
    rc = _mdh("batch", "run", cases["good1"], cases["good2"], cases["broken"], "--out", out,
              "--num-cpus", 2, "--no-progress")
    assert not ray.is_initialized()       # the batch shut its Ray down
    ref = cases["root"] / "ref_good1"
    rc_ref = _mdh("run", cases["good1"], "--out", ref)
    return dict(out=out, rc=rc, ref=ref, rc_ref=rc_ref)


@pytest.fixture(scope="module")
def ray_local():
    """One in-process Ray for the later tests (batch functions reuse an initialised Ray)."""
    if not ray.is_initialized():
        ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False,
                 logging_level="ERROR")
    yield ray
    ray.shutdown()



def same_table(a, b, rtol=1e-9, atol=1e-9):
    """Two CSV tables equal: same header and text columns, numbers equal to 1e-9 (relative or absolute).

    Byte equality is too strict across processes: BLAS/OpenCV thread counts (capped per Ray task)
    change summation order and so the last printed digit.
    """
    import csv
    ra = list(csv.reader(open(a)))
    rb = list(csv.reader(open(b)))
    if len(ra) != len(rb) or ra[0] != rb[0]:
        return False
    for x, y in zip(ra[1:], rb[1:]):
        for u, v in zip(x, y):
            if u == v:
                continue
            try:
                if not np.isclose(float(u), float(v), rtol=rtol, atol=atol):
                    return False
            except ValueError:
                return False
    return True

# ----------------------------------------------------------------------------- batch run
def test_batch_outputs_equal_mdh_run(first_batch):
    assert first_batch["rc"] == 2          # one case failed -> exit 2, the rest completed
    assert first_batch["rc_ref"] == 0
    got, ref = first_batch["out"] / "good1", first_batch["ref"]
    names = {p.name for p in got.iterdir()} - {STAMP_NAME, "batch_case.log"}
    assert names == {p.name for p in ref.iterdir()}
    assert {"tracks.csv", "poses.csv", "cameras.csv", "distances.csv", "min_distance.png",
            "animation.gif", "overlay.mp4", "summary.json"} <= names
    for name in ("tracks.csv", "poses.csv", "cameras.csv", "distances.csv"):
        assert same_table(got / name, ref / name), name
    s_got = json.loads((got / "summary.json").read_text())
    s_ref = json.loads((ref / "summary.json").read_text())
    assert s_got["objects"] == s_ref["objects"] and s_got["cameras"] == s_ref["cameras"]


def test_summary_csv_against_outputs(first_batch, cases):
    rows = _read_csv(first_batch["out"] / "summary.csv")
    assert [r["case"] for r in rows] == ["good1", "good2", "broken"]
    for r in rows[:2]:
        assert r["status"] == "ok" and r["error"] == "" and r["reused"] == "0"
        d = read_distances(first_batch["out"] / r["case"] / "distances.csv")
        i = int(np.argmin(d.distance_mm))
        assert r["object"] == "steering_wheel" and r["body"] == "head"
        assert float(r["min_distance_mm"]) == pytest.approx(d.distance_mm[i], rel=CSV_REL)
        assert float(r["min_time_ms"]) == pytest.approx(d.time_ms[i], rel=CSV_REL, abs=1e-9)
        assert int(r["min_frame"]) == d.frame[i]
        tr = read_tracks(first_batch["out"] / r["case"] / "tracks.csv")
        assert float(r["mean_quality"]) == pytest.approx(np.mean(tr.quality), rel=1e-7)
        assert float(r["sigma_mm"]) > 0 and int(r["frames_solved"]) == TINY["n_frames"]
        assert float(r["median_rms_px"]) < 0.1
    bad = rows[2]
    assert bad["status"] == "failed" and bad["min_distance_mm"] == ""
    assert "seeds.csv" in bad["error"] and "missing column" in bad["error"] and "\n" not in bad["error"]
    log = (first_batch["out"] / "batch.log").read_text()
    assert f"broken: failed: {bad['error']}" in log
    assert "good1: ok" in log and "good2: ok" in log


def test_resume_does_no_work(first_batch, cases):
    out = first_batch["out"]
    before = _mtimes(out / "good1") | _mtimes(out / "good2") | _mtimes(out / "broken")
    res = batch_run([cases["good1"], cases["good2"], cases["broken"]], out, log=None)
    assert res["ran"] == 0 and res["reused"] == 3 and res["failed"] == ["broken"]
    assert not ray.is_initialized()        # nothing to do: Ray was not even started
    after = _mtimes(out / "good1") | _mtimes(out / "good2") | _mtimes(out / "broken")
    assert after == before
    rows = _read_csv(out / "summary.csv")
    assert [r["reused"] for r in rows] == ["1", "1", "1"] and rows[2]["status"] == "failed"


def test_rerun_after_changes(first_batch, cases, ray_local):
    """Content change -> re-run; same content with a new mtime -> skipped; fixed case -> runs."""
    out = first_batch["out"]
    with open(cases["good2"], "a", encoding="utf-8") as f:
        f.write("\n# edited\n")
    seeds1 = cases["good1"].parent / "seeds.csv"
    os.utime(seeds1, ns=(time.time_ns(), time.time_ns() + 10**9))   # touched, same content
    (cases["root"] / "broken" / "seeds.csv").write_text(cases["broken_seeds"])
    before1 = _mtimes(out / "good1")
    res = batch_run([cases["good1"], cases["good2"], cases["broken"]], out, log=None)
    assert res["ran"] == 2 and res["reused"] == 1 and res["failed"] == []
    assert res["results"]["good1"].get("reused") is True
    assert _mtimes(out / "good1") == before1
    rows = _read_csv(out / "summary.csv")
    assert [r["status"] for r in rows] == ["ok", "ok", "ok"]
    assert [r["reused"] for r in rows] == ["1", "0", "0"]


def test_interrupted_case_is_redone(first_batch, cases, ray_local):
    """A case whose stamp is missing or whose output is truncated counts as not done."""
    out = first_batch["out"]
    (out / "good1" / STAMP_NAME).unlink()
    poses2 = (out / "good2" / "poses.csv").read_bytes()
    with open(out / "good2" / "poses.csv", "a") as f:
        f.write("garbage\n")
    res = batch_run([cases["good1"], cases["good2"], cases["broken"]], out, log=None)
    assert res["ran"] == 2 and res["reused"] == 1 and res["failed"] == []
    assert (out / "good2" / "poses.csv").read_bytes() == poses2
    assert same_table(out / "good1" / "poses.csv", first_batch["ref"] / "poses.csv")


def test_from_tracks_equals_solve_and_distance(tmp_path, ray_local):
    case = make_case(SynthSpec(n_frames=30, seed=3), tmp_path / "nv")       # no video
    res = batch_run([case], tmp_path / "out", from_tracks=True, log=None)
    assert res["failed"] == [] and res["ran"] == 1
    ref = tmp_path / "ref"
    assert _mdh("solve", case, "--tracks", case.parent / "tracks.csv", "--out", ref) == 0
    assert _mdh("distance", case, "--poses", ref / "poses.csv", "--out", ref) == 0
    got = tmp_path / "out" / "nv"
    for name in ("poses.csv", "cameras.csv", "distances.csv"):
        assert same_table(got / name, ref / name), name
    s = json.loads((got / "summary.json").read_text())
    d = read_distances(ref / "distances.csv")
    assert s["stage"] == "solve"
    assert s["objects"]["steering_wheel"]["min_distance_mm"] == pytest.approx(d.distance_mm.min(), rel=1e-12)
    # the run mode of the same case is a different job (no video: fails, one line)
    res2 = batch_run([case], tmp_path / "out", log=None)
    assert res2["ran"] == 1 and res2["failed"] == ["nv"] and "no video" in res2["results"]["nv"]["error"]
    # --camera-model is honoured and part of the resume key: the same case with it runs again
    res3 = batch_run([case], tmp_path / "out", from_tracks=True, camera_model="smooth", log=None)
    assert res3["ran"] == 1 and res3["reused"] == 0 and res3["failed"] == []
    ref_sm = tmp_path / "ref_smooth"
    assert _mdh("solve", case, "--tracks", case.parent / "tracks.csv", "--out", ref_sm, "--camera-model", "smooth") == 0
    assert same_table(got / "cameras.csv", ref_sm / "cameras.csv")
    assert not same_table(ref_sm / "cameras.csv", ref / "cameras.csv")


def test_resources_no_node_can_give(cases, ray_local, tmp_path):
    with pytest.raises(MdhInputError, match="no Ray node has"):
        batch_run([cases["good1"]], tmp_path / "o", task_memory_mb=1e9, log=None)


def test_bad_batch_input(cases, tmp_path, capsys):
    other = tmp_path / "x" / "good1"
    shutil.copytree(cases["good1"].parent, other)
    assert _mdh("batch", "run", cases["good1"], other / "case.toml", "--out", tmp_path / "o") == 2
    assert "would both write" in capsys.readouterr().err
    res = batch_run([tmp_path / "nope.toml"], tmp_path / "o2", log=None)     # isolated, no Ray
    assert res["failed"] == ["nope"] and "case file not found" in res["results"]["nope"]["error"]


# ----------------------------------------------------------------------------- isolation
def test_run_isolated_one_line_errors_and_log(tmp_path):
    """Value, bad input (no traceback) and internal error (traceback) of one task, all in its log."""
    log_path = tmp_path / "task.log"

    def fine(log):
        log("step 1")
        print("a third-party print")
        return {"x": 1}

    assert run_isolated(log_path, fine) == ({"x": 1}, None, None)
    assert log_path.read_text() == "step 1\na third-party print\n"

    def bad_input(log):
        raise MdhInputError("seeds.csv: missing column(s) v")

    assert run_isolated(log_path, bad_input) == (None, "seeds.csv: missing column(s) v", "input")
    assert log_path.read_text() == "mdh: error: seeds.csv: missing column(s) v\n"    # written anew

    def bug(log):
        log("working")
        raise ZeroDivisionError("division\nby zero")

    value, error, kind = run_isolated(log_path, bug)
    assert (value, error, kind) == (None, "internal error: ZeroDivisionError: division by zero", "internal")
    text = log_path.read_text()
    assert text.startswith(f"working\nmdh: error: {error}\nTraceback (most recent call last):\n")
    assert "in bug" in text and text.endswith("ZeroDivisionError: division\nby zero\n")


# ----------------------------------------------------------------------------- hashing, TOML
def test_inputs_digest_is_a_content_hash(tmp_path):
    a, b = tmp_path / "a.bin", tmp_path / "b.bin"
    a.write_bytes(b"alpha" * 1000)
    b.write_bytes(b"beta")
    digest, rec = inputs_digest([a, b])
    assert rec[str(a)][2] == hashlib.sha256(b"alpha" * 1000).hexdigest()
    ref = hashlib.sha256(f"{a}\0{rec[str(a)][2]}\n{b}\0{rec[str(b)][2]}\n".encode()).hexdigest()
    assert digest == ref
    # unchanged size + mtime: the recorded sha is trusted (no re-read) ...
    fake = {str(a): rec[str(a)][:2] + ["0" * 64], str(b): rec[str(b)]}
    assert inputs_digest([a, b], fake)[0] != digest
    # ... a content change with the same size is seen because the mtime moves
    a.write_bytes(b"alphA" * 1000)
    os.utime(a, ns=(rec[str(a)][1] + 10**9, rec[str(a)][1] + 10**9))
    assert inputs_digest([a, b], rec)[0] != digest


def test_input_files_of_a_video_case(cases):
    files = input_files(cases["good1"])
    root = cases["good1"].parent
    rel = {p.relative_to(root).as_posix() for p in files}
    frames = {f"video/cam_0/frame_{i:06d}.png" for i in range(TINY["n_frames"])}
    assert frames <= rel
    assert {"case.toml", "calib/cam_0.json", "targets/car.csv", "targets/head.csv", "meshes/head.ply",
            "meshes/steering_wheel.stl", "seeds.csv"} <= rel
    assert not any(r.startswith("truth/") for r in rel)


def test_case_with_algorithm(cases):
    import tomllib
    p = case_with_algorithm(cases["good1"], "correlation")
    a, b = tomllib.loads(cases["good1"].read_text()), tomllib.loads(p.read_text())
    assert p.parent == cases["good1"].parent and b["tracking"]["algorithm"] == "correlation"
    b["tracking"]["algorithm"] = a["tracking"]["algorithm"]
    assert a == b
    assert case_with_algorithm(cases["good1"], None) == cases["good1"]
    with pytest.raises(MdhInputError, match="algorithm"):
        case_with_algorithm(cases["good1"], "magic")


# ----------------------------------------------------------------------------- sweeps
def _sweep_file(path, text):
    path.write_text(text)
    return path


def test_load_sweep_expansion_and_errors(tmp_path):
    s = load_sweep(_sweep_file(tmp_path / "s.toml", """
[base]
n_frames = 20
image_size = [640, 512]
[sweep]
camera_angle_deg = [10, 20, 30]
algorithm = ["correlation", "correlation_advanced"]
"""))
    assert len(s["points"]) == 6 and s["keys"] == ["camera_angle_deg", "algorithm"]
    p = s["points"][1]
    assert p["values"] == {"camera_angle_deg": 10, "algorithm": "correlation_advanced"}
    assert p["params"] == {"n_frames": 20, "image_size": (640, 512), "camera_angle_deg": 10, "video": True}
    assert p["scenario"] == "camera_angle_deg-10" and p["name"] == "camera_angle_deg-10__algorithm-correlation_advanced"
    assert len({q["scenario"] for q in s["points"]}) == 3
    z = load_sweep(_sweep_file(tmp_path / "z.toml", 'combine = "zip"\n[sweep]\nseed = [1, 2]\npixel_noise_px = [0.1, 0.2]\n'))
    assert [q["values"] for q in z["points"]] == [{"seed": 1, "pixel_noise_px": 0.1}, {"seed": 2, "pixel_noise_px": 0.2}]
    for text, msg in [("[sweep]\ncamera_angel_deg = [1]\n", "unknown key"),
                      ('combine = "zip"\n[sweep]\nseed = [1, 2]\nfps = [1.0]\n', "equal length"),
                      ("[sweep]\nseed = 3\n", "non-empty list"),
                      ('renderer = "povray"\n', "renderer"),
                      ("[sweep\n", "invalid TOML")]:
        with pytest.raises(MdhInputError, match=msg):
            load_sweep(_sweep_file(tmp_path / "bad.toml", text))


def test_blender_renderer_missing_is_a_clear_error(tmp_path, capsys):
    f = _sweep_file(tmp_path / "b.toml", 'renderer = "blender"\n[base]\nn_frames = 5\n[sweep]\n"layout.distance_mm" = [1500.0]\n')
    assert _mdh("batch", "synth", f, "--out", tmp_path / "o") == 2
    err = capsys.readouterr().err
    assert "blender" in err.lower() and err.count("\n") == 1


def test_synth_sweep_solve_only_noise(tmp_path, ray_local):
    """Without video the points run solve + distance on the noisy synthetic tracks."""
    f = _sweep_file(tmp_path / "noise.toml", """
[base]
video = false
n_frames = 40
[sweep]
pixel_noise_px = [0.05, 0.5]
""")
    res = batch_synth(f, tmp_path / "o", log=None)
    assert res["failed"] == [] and res["rendered"] == 2 and res["ran"] == 2
    rows = _read_csv(tmp_path / "o" / "sweep.csv")
    assert [float(r["pixel_noise_px"]) for r in rows] == [0.05, 0.5]
    for r in rows:
        sigma = float(r["pixel_noise_px"])
        assert float(r["tracking_rms_px"]) == pytest.approx(sigma * math.sqrt(2), rel=NOISE_RMS_REL)
        assert int(r["frames_solved"]) == int(r["frames_truth"]) == 40
    assert float(rows[1]["pose_surface_p95_mm"]) > 3 * float(rows[0]["pose_surface_p95_mm"])


def test_synth_sweep_videos(tmp_path, ray_local):
    f = _sweep_file(tmp_path / "sweep.toml", """
[base]
n_frames = 40
n_cameras = 2
image_size = [640, 512]
focal_px = 1000.0
[sweep]
camera_angle_deg = [30, 200]
algorithm = ["correlation_advanced", "quadrant_symmetry"]
""")
    out = tmp_path / "o"
    assert _mdh("batch", "synth", f, "--out", out, "--no-progress") == 2       # the 200 deg points fail
    rows = _read_csv(out / "sweep.csv")
    assert [(r["camera_angle_deg"], r["algorithm"], r["status"]) for r in rows] == [
        ("30", "correlation_advanced", "ok"), ("30", "quadrant_symmetry", "ok"),
        ("200", "correlation_advanced", "failed"), ("200", "quadrant_symmetry", "failed")]
    for r in rows[2:]:
        assert "render failed" in r["error"] and "camera_angle_deg" in r["error"]
    for r in rows[:2]:
        assert float(r["pose_surface_p95_mm"]) < SWEEP_SURFACE_P95_MM
        assert float(r["tracking_rms_px"]) < SWEEP_TRACK_RMS_PX
        assert int(r["frames_solved"]) == 40
        # the columns are the validation report's numbers (checked through mdh validate)
        pdir = out / "points" / r["point"]
        vdir = tmp_path / ("v_" + r["point"])
        shutil.copytree(pdir, vdir)
        assert _mdh("validate", out / "scenarios" / "camera_angle_deg-30", "--results", vdir) == 0
        rep = json.loads((vdir / "validation.json").read_text())
        assert float(r["pose_surface_p95_mm"]) == pytest.approx(rep["poses"]["head"]["surface_mm"]["p95"], rel=CSV_REL)
        assert float(r["min_distance_error_mm"]) == pytest.approx(
            rep["distances"]["head/steering_wheel"]["min_error_mm"], rel=CSV_REL, abs=1e-12)
    # the two algorithms really tracked differently, on one render
    t_adv = read_tracks(out / "points" / rows[0]["point"] / "tracks.csv")
    t_cor = read_tracks(out / "points" / rows[1]["point"] / "tracks.csv")
    assert len(t_adv) > 0 and len(t_cor) > 0
    assert not (len(t_adv) == len(t_cor) and np.array_equal(t_adv.uv_px, t_cor.uv_px))
    assert sorted(p.name for p in (out / "scenarios").iterdir() if p.is_dir()) == \
        ["camera_angle_deg-200", "camera_angle_deg-30"]
    # resume: nothing to render or run
    res = batch_synth(f, out, log=None)
    assert res["ran"] == 0 and res["rendered"] == 0 and res["reused"] == 4


# ----------------------------------------------------------------------------- cluster
#: A token for the token-authenticated test cluster (Ray's tokens are 32 hex characters).
TEST_TOKEN = "0123456789abcdef" * 2
#: Ray's own message for a driver without a token (kept by mdh as the one-line error).
NO_TOKEN_MESSAGE = "Token authentication is enabled on this client, but it has no token"


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _clean_env(home, **extra):
    """This machine's environment without Ray's address and auth variables, HOME = ``home``.

    Ray reads ``RAY_AUTH_MODE`` and the token once per process, so every driver of the cluster
    test is a new process (as a user's ``mdh`` is): a local Ray that an earlier test started in
    the pytest process cannot leave it a stale mode or token.
    """
    env = {k: v for k, v in os.environ.items()
           if k not in ("RAY_ADDRESS", "RAY_AUTH_MODE", "RAY_AUTH_TOKEN", "RAY_AUTH_TOKEN_PATH")}
    return dict(env, HOME=str(home), **extra)


def _mdh_process(env, *argv):
    """``mdh ARGV`` in a new process; (exit code, stderr)."""
    r = subprocess.run([sys.executable, "-m", "mdh_core.cli", *map(str, argv)], env=env,
                       stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, timeout=600)
    return r.returncode, r.stderr


def _mdh_on_cluster(env, *argv, attempts=3):
    """``mdh ARGV`` against the test cluster, retried: Ray's client proxier starts a per-driver
    server on a port of a fixed range (23000+) and a just-freed port can be taken for a moment
    by another process; a real failure fails every attempt. Returns (exit code, stderr of
    every attempt)."""
    errors = []
    for k in range(attempts):
        rc, err = _mdh_process(env, *argv)
        errors.append(err)
        if rc == 0:
            break
        time.sleep(3 * (k + 1))
    return rc, "\n---\n".join(errors)


def _cluster_node_ids(env, address):
    code = ("import json, ray; ray.init(address=%r, log_to_driver=False, logging_level='ERROR'); "
            "print(json.dumps([n['NodeID'] for n in ray.nodes()])); ray.shutdown()" % address)
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-500:]
    return set(json.loads(r.stdout.strip().splitlines()[-1]))


@pytest.mark.slow
@pytest.mark.parametrize("auth", ["disabled", "token"])
def test_same_batch_on_a_ray_cluster(cases, first_batch, tmp_path, auth):
    """A 2-CPU head started with ``ray start --head`` on loopback; --address ray://, RAY_ADDRESS.

    ``disabled``: the cluster and the drivers run with ``RAY_AUTH_MODE=disabled``. ``token``:
    Ray's default token authentication; the head reads the token from ``RAY_AUTH_TOKEN_PATH``,
    the ``ray://`` driver from ``RAY_AUTH_TOKEN_PATH``, the GCS driver from ``RAY_AUTH_TOKEN``
    (as Ray documents); a driver without a token fails with Ray's one-line message. Every
    driver has an empty HOME (no ``~/.ray/auth_token``).
    """
    ray_bin = Path(sys.executable).with_name("ray")
    if not ray_bin.is_file():
        pytest.skip("no ray executable beside the Python interpreter")
    gcs, client = _free_port(), _free_port()
    temp = tempfile.mkdtemp(prefix="ray", dir="/tmp")       # short: Ray's socket paths are limited
    home = tmp_path / "home"                                 # no ~/.ray for the drivers
    home.mkdir()
    token_file = Path(temp) / "auth_token"
    token_file.write_text(TEST_TOKEN)
    if auth == "disabled":
        head_auth = by_path = by_value = {"RAY_AUTH_MODE": "disabled"}  # loopback test cluster
    else:
        head_auth = by_path = {"RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN_PATH": str(token_file)}
        by_value = {"RAY_AUTH_TOKEN": TEST_TOKEN}
    log = open(Path(temp) / "start.log", "w")
    proc = subprocess.Popen([str(ray_bin), "start", "--head", "--block", f"--port={gcs}", "--num-cpus=2",
                             "--include-dashboard=false", "--node-ip-address=127.0.0.1",
                             f"--ray-client-server-port={client}", f"--temp-dir={temp}",
                             "--disable-usage-stats"], stdout=log, stderr=subprocess.STDOUT,
                            env=_clean_env(home, **head_auth), start_new_session=True)
    try:
        t0 = time.time()
        while "Ray runtime started" not in (Path(temp) / "start.log").read_text():
            if proc.poll() is not None or time.time() - t0 > 60:
                pytest.skip(f"ray start failed in this sandbox: {(Path(temp) / 'start.log').read_text()[-300:]}")
            time.sleep(0.5)
        out = tmp_path / "cluster"
        argv = ("batch", "run", cases["good1"], "--out", out, "--address", f"ray://127.0.0.1:{client}",
                "--no-progress")
        if auth == "token":
            rc, err = _mdh_process(_clean_env(home), *argv)
            assert rc == 2 and NO_TOKEN_MESSAGE in err and err.count("\n") == 1, err
            assert not (out / "good1").exists()
        rc, err = _mdh_on_cluster(_clean_env(home, **by_path), *argv)
        assert rc == 0, err
        for name in ("tracks.csv", "poses.csv", "distances.csv"):
            assert same_table(out / "good1" / name, first_batch["ref"] / name), name
        stamp = json.loads((out / "good1" / STAMP_NAME).read_text())
        # the same work through RAY_ADDRESS (GCS address), solve-only on the case's tracks
        nv = make_case(SynthSpec(n_frames=20, seed=4), tmp_path / "nv")
        env_gcs = _clean_env(home, RAY_ADDRESS=f"127.0.0.1:{gcs}", **by_value)
        rc, err = _mdh_on_cluster(env_gcs, "batch", "run", nv, "--from-tracks", "--out", tmp_path / "cluster2",
                                  "--no-progress")
        assert rc == 0, err
        rows = _read_csv(tmp_path / "cluster2" / "summary.csv")
        assert [(r["case"], r["status"], r["reused"]) for r in rows] == [("nv", "ok", "0")]
        stamp2 = json.loads((tmp_path / "cluster2" / "nv" / STAMP_NAME).read_text())
        cluster_nodes = _cluster_node_ids(env_gcs, f"127.0.0.1:{gcs}")
        assert stamp["node_id"] in cluster_nodes and stamp2["node_id"] in cluster_nodes
        assert not (home / ".ray").exists()                 # no driver made itself a token
    finally:
        with suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGINT)              # ray start --block stops its processes
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(10)
        log.close()
        shutil.rmtree(temp, ignore_errors=True)
