"""``mdh report``: the self-contained HTML report of a run and the comparison of runs.

Two tiny numpy-rendered cases are run once (``mdh run``); the first gets a flagged frame
(``poses.csv`` status ``suspect``, as the integrity checks would write it) and loses a target
(the fast case's handover: H04 is gone from 60 % of the sequence). The browser tests open the
pages in headless Chromium through Playwright; without one they skip and say how to get it.
The screenshots are written to the test's tmp folder only: docs/img/report.png and compare.png
are made from a real (Blender-rendered) default case by ``scripts/make_compare_example.py --docs``.
"""

import csv
import hashlib
import json
import os
import re
import shutil
import time
from pathlib import Path

import pytest

from mdh_core.cli import main
from mdh_core.errors import MdhInputError
from mdh_core.show.report import case_inputs, object_interval, write_report
from synthetic.fastcase import SynthSpec, make_case

SPEC = dict(video=True, n_frames=30, n_cameras=2, image_size=(640, 512), focal_px=1000.0)
FLAGGED_FRAME = 7


def _run(case, out):
    assert main(["run", str(case), "--out", str(out)]) == 0
    return out


def _flag_frame(run, frame, status="suspect"):
    """Mark one frame of poses.csv (and summary.json) with ``status``."""
    p = run / "poses.csv"
    with open(p, newline="") as f:
        rows = list(csv.DictReader(f))
    for r in rows:
        if int(r["frame"]) == frame:
            r["status"] = status
    with open(p, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    s = json.loads((run / "summary.json").read_text())
    s["bodies"]["head"][f"{status}_frames"] = [frame]
    (run / "summary.json").write_text(json.dumps(s))


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("report")
    a = make_case(SynthSpec(seed=5, **SPEC), root / "sled_a")
    b = make_case(SynthSpec(seed=1, fps=800.0, pixel_noise_px=0.3, **SPEC), root / "sled_b")   # slower lunge
    ra, rb = _run(a, root / "sled_a" / "run"), _run(b, root / "sled_b" / "run")
    _flag_frame(ra, FLAGGED_FRAME)
    return ra, rb


def _summary(run):
    return json.loads((run / "summary.json").read_text())


def _self_contained(page):
    """Every src/href of the page is a data: URI; no script, no external style sheet or font."""
    refs = re.findall(r'(?:src|href)\s*=\s*"([^"]*)"', page)
    assert refs, "no picture in the page"
    assert all(r.startswith("data:") for r in refs), [r[:40] for r in refs if not r.startswith("data:")]
    assert "<script" not in page.lower() and "<link" not in page.lower()
    assert "url(" not in page and "@import" not in page and "@font-face" not in page


def test_run_report_shows_minimum_lost_target_and_flagged_frame(runs, tmp_path, capsys):
    ra, _ = runs
    out = tmp_path / "report.html"
    assert main(["report", str(ra), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert f"wrote {out}" in printed
    print(printed.strip())                              # size and time, for the record
    page = out.read_text()
    _self_contained(page)
    assert out.stat().st_size < 15e6
    wheel = _summary(ra)["objects"]["steering_wheel"]
    assert f'data-object="steering_wheel">{wheel["min_distance_mm"]:.2f}</span>' in page
    assert f"frame {wheel['frame']}" in page
    lo, hi = wheel["interval_mm"]                      # the run's 95 % interval, not a +-2 sigma fallback
    assert f"[{lo:.2f}, {hi:.2f}] mm (95 %)" in page
    # the flagged frame: a shaded row of the flagged-frames table
    assert re.search(rf'<tr class="suspect"><td>head</td><td class="num">{FLAGGED_FRAME}</td>', page)
    # the lost target (handover): H04 in both cameras, with the frame it was lost from
    lost = re.findall(r'<tr class="missing"><td>(cam_\d)</td><td>(H\d\d)</td><td class="num">(\d+)</td>', page)
    assert ("cam_0", "H04") in {(c, t) for c, t, _ in lost}
    assert all(int(f) >= 12 for c, t, f in lost if t == "H04")
    # the case: hashes of the inputs, the overlay frames, graph and animation
    case_sha = hashlib.sha256((ra.parent / "case.toml").read_bytes()).hexdigest()
    assert case_sha in page
    for role in ("calibration cam_0", "video cam_1", "targets car", "mesh object steering_wheel"):
        assert f"<td>{role}</td>" in page, role
    assert page.count("data:image/jpeg;base64,") == 5     # overlay: the minimum and 2 on each side
    assert page.count("data:image/gif;base64,") == 1
    assert f"overlay.mp4, frame {wheel['frame']} — minimum" in page
    if (ra / "tracking_qc.csv").exists():      # mdh run writes the QA table: it is shown
        assert "tracking_qc.csv: one row per camera and target" in page
        # ... and names the lost target: its row shaded, with its lost frames and their reason
        row = re.search(r'<tr class="suspect"><td>cam_0</td><td>H04</td>(.*?)</tr>', page, re.DOTALL)
        assert row, "H04 (lost) is not a shaded row of the QA table"
        cells = re.findall(r"<td[^>]*>(.*?)</td>", row.group(1))
        assert any(c.isdigit() and int(c) >= 1 for c in cells), cells       # frames_lost
    else:                                        # an older run: the summary's per-camera stats
        assert "tracking_qc.csv" in page and "target-frames lost" in page


def test_run_report_embeds_qc_table_picture_and_interval_when_present(runs, tmp_path):
    ra, _ = runs
    run = tmp_path / "run"
    shutil.copytree(ra, run)
    (run / "tracking_qc.csv").write_text(
        "camera,target,owner,rows,frames_lost,lost_reasons,mean_quality,residual_rms_px,residual_max_px,outlier_frames\n"
        "cam_0,C01,car,30,0,,0.991,0.081,0.2,\n"
        "cam_0,H04,head,18,12,occluded,0.97,0.12,0.43,8;9\n")
    shutil.copy(run / "min_distance.png", run / "qc_residuals.png")
    s = _summary(run)
    s["objects"]["steering_wheel"].update(interval_mm=[60.1, 61.3], interval_level=0.95)   # as mdh run writes it
    (run / "summary.json").write_text(json.dumps(s))
    res = write_report([run], tmp_path / "r.html", case=ra.parent / "case.toml")
    page = res["out"].read_text()
    _self_contained(page)
    assert "<th class=\"num\">residual_<wbr>rms_<wbr>px</th>" in page and "<td>occluded</td>" in page
    assert '<tr class="suspect"><td>cam_0</td><td>H04</td>' in page     # the target with lost frames
    assert "[60.10, 61.30] mm (95 %)" in page
    assert "qc_residuals.png: reprojection residuals" in page
    assert page.count("data:image/png;base64,") == 2                   # graph + QC picture


def test_case_inputs_calibration_rms_and_missing_files(runs, tmp_path):
    ra, _ = runs
    case = tmp_path / "case"
    for sub in ("calib", "targets", "meshes"):
        shutil.copytree(ra.parent / sub, case / sub)
    shutil.copy(ra.parent / "case.toml", case / "case.toml")            # no seeds.csv, no video/
    cal = json.loads((case / "calib" / "cam_0.json").read_text())
    cal["rms_px"] = 0.137
    (case / "calib" / "cam_0.json").write_text(json.dumps(cal))
    info = case_inputs(case / "case.toml")
    rms = {c["id"]: c["rms_px"] for c in info["cameras"]}
    assert rms == {"cam_0": 0.137, "cam_1": None}
    files = {role: (h, what) for role, _, h, what in info["files"]}
    assert files["video cam_0"] == (None, "missing") and files["seeds"] == (None, "missing")
    assert files["calibration cam_0"][0] == hashlib.sha256((case / "calib" / "cam_0.json").read_bytes()).hexdigest()
    page = write_report([ra], tmp_path / "r.html", case=case)["out"].read_text()
    assert '<td class="num">0.137</td>' in page and '<td class="hash">missing</td>' in page


def test_object_interval_forms():
    assert object_interval({"interval": [1.0, 2.0]})[:2] == (1.0, 2.0)
    assert object_interval({"interval": {"lo": 1, "hi": 3, "level": 95}}) == (1.0, 3.0, "95 %")
    assert object_interval({"min_distance_mm": 10.0, "sigma_mm": 0.5}) == (9.0, 11.0, "+-2 sigma")
    assert object_interval({"min_distance_mm": 10.0}) is None
    # what mdh run writes (pipeline/summary.py): interval_mm and interval_level
    assert object_interval({"min_distance_mm": 10.0, "sigma_mm": 0.5, "interval_mm": [9.02, 10.98],
                            "interval_level": 0.95}) == (9.02, 10.98, "95 %")
    assert object_interval({"min_distance_mm": 10.0, "sigma_mm": 0.5, "interval_mm": None,
                            "interval_level": 0.95}) == (9.0, 11.0, "+-2 sigma")


def test_report_errors_are_one_line_naming_the_file(tmp_path, capsys):
    assert main(["report", str(tmp_path / "nowhere"), "--out", str(tmp_path / "r.html")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "nowhere" in err[0] and err[0].startswith("mdh: error:")
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["report", str(empty), "--out", str(tmp_path / "r.html")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(empty / "summary.json") in err[0]
    (empty / "summary.json").write_text("{not json")
    with pytest.raises(MdhInputError, match=r"summary\.json: not valid JSON"):
        write_report([empty], tmp_path / "r.html")
    (empty / "summary.json").write_text("{}")
    (empty / "distances.csv").write_text("frame,time\n0,0\n")
    with pytest.raises(MdhInputError, match=r"distances\.csv: missing column"):
        write_report([empty], tmp_path / "r.html")
    (empty / "distances.csv").unlink()
    (empty / "poses.csv").write_text("frame,time_ms,body,x,y,z,status\nseven,7,head,0,0,0,suspect\n")
    with pytest.raises(MdhInputError, match=r"poses\.csv: line 2: frame = 'seven' is not a number"):
        write_report([empty], tmp_path / "r.html")
    assert not (tmp_path / "r.html").exists()


def _minima_cells(page):
    """``{(object, test): value}`` of the comparison's minima table."""
    return {(o, t): float(v) for o, t, v in
            re.findall(r'class="num min-mm" data-object="([^"]+)" data-test="([^"]+)">([-\d.]+)<', page)}


def test_compare_from_run_folders_and_from_a_batch_folder(runs, tmp_path, capsys):
    ra, rb = runs
    out = tmp_path / "compare.html"
    t0 = time.perf_counter()
    assert main(["report", str(ra), str(rb), "--out", str(out)]) == 0
    print(f"comparison written in {time.perf_counter() - t0:.2f} s")
    assert "comparison of 2 runs" in capsys.readouterr().out
    page = out.read_text()
    _self_contained(page)
    cells = _minima_cells(page)
    sa, sb = (_summary(r)["objects"]["steering_wheel"] for r in (ra, rb))
    la, lb = ra.parent.name, rb.parent.name          # both folders are called run: their parents' names
    assert cells == {("steering_wheel", la): round(sa["min_distance_mm"], 2),
                     ("steering_wheel", lb): round(sb["min_distance_mm"], 2)}
    d = sb["min_distance_mm"] - sa["min_distance_mm"]
    assert f"<td class=\"num\">{d:+.2f}</td>".replace("-0.00", "+0.00") in page   # difference to the first
    dt = sb["time_ms"] - sa["time_ms"]
    assert dt != 0 and f"<td class=\"num\">{dt:+.1f}</td>" in page
    assert "distance curves steering_wheel" in page and "trajectory head" in page
    # a batch output folder: one results folder per case (order of its summary.csv)
    batch = tmp_path / "batch"
    for name, r in (("zeta", rb), ("alpha", ra)):
        shutil.copytree(r, batch / name)
    (batch / "summary.csv").write_text("case,status\nzeta,ok\nalpha,ok\n")
    res = write_report([batch], tmp_path / "batch.html")
    assert res["kind"] == "compare" and [p.name for p in res["runs"]] == ["zeta", "alpha"]
    cells = _minima_cells(res["out"].read_text())
    assert cells == {("steering_wheel", "zeta"): round(sb["min_distance_mm"], 2),
                     ("steering_wheel", "alpha"): round(sa["min_distance_mm"], 2)}
    with pytest.raises(MdhInputError, match="--case applies to a single"):
        write_report([ra, rb], tmp_path / "x.html", case=ra.parent / "case.toml")


# ----------------------------------------------------------------------------- in a browser
def _chromium():
    for p in (os.environ.get("MDH_CHROMIUM"), shutil.which("chromium"), shutil.which("chromium-browser"),
              "/usr/bin/chromium"):
        if p and Path(p).is_file():
            return p
    return None


@pytest.fixture(scope="module")
def browser():
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        pytest.skip("no Playwright: pip install playwright (no browser download needed; "
                    "the tests use Debian's chromium: apt-get install -y chromium)")
    exe = _chromium()
    if exe is None:
        pytest.skip("no Chromium: apt-get install -y chromium (Debian), or set MDH_CHROMIUM to its path")
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=exe, args=["--no-sandbox"])
        yield b
        b.close()


def _open(browser, path):
    """Open a report; returns (page, requests that were not data: URIs or the file itself)."""
    page = browser.new_page(viewport={"width": 1100, "height": 1500})
    url = path.resolve().as_uri()
    outside = []

    def route(r):
        u = r.request.url
        if u.startswith("data:") or u == url:
            r.continue_()
        else:
            outside.append(u)
            r.abort()

    page.route("**/*", route)
    page.on("request", lambda req: None if req.url.startswith("data:") or req.url == url else outside.append(req.url))
    page.goto(url, wait_until="load")
    return page, outside


def _check_in_browser(page, outside):
    images = page.evaluate("Array.from(document.images).map(i => [i.complete, i.naturalWidth, i.src.slice(0, 5)])")
    assert images and all(c and w > 0 and s == "data:" for c, w, s in images), images
    assert outside == []
    pdf = page.pdf(format="A4", print_background=True)
    assert pdf.startswith(b"%PDF") and len(re.findall(rb"/Type\s*/Page\b(?!s)", pdf)) >= 2   # A4 pages


def _screenshot(page, tmp_path, name):
    path = tmp_path / name
    page.screenshot(path=str(path))
    return path


@pytest.mark.slow
def test_run_report_in_chromium(browser, runs, tmp_path):     # browser first: a skip costs no run
    ra, _ = runs
    res = write_report([ra], tmp_path / "report.html")
    print(f"report: {res['bytes'] / 1e6:.2f} MB in {res['seconds']:.2f} s")
    page, outside = _open(browser, res["out"])
    _check_in_browser(page, outside)
    shown = page.evaluate("Object.fromEntries(Array.from(document.querySelectorAll('.min-mm'))"
                          ".map(e => [e.dataset.object, e.textContent]))")
    objs = _summary(ra)["objects"]
    assert {k: float(v) for k, v in shown.items()} == {k: round(o["min_distance_mm"], 2) for k, o in objs.items()}
    text = page.inner_text("body")
    assert "H04" in text and "suspect" in text
    assert _screenshot(page, tmp_path, "report.png").stat().st_size > 0


@pytest.mark.slow
def test_compare_report_in_chromium(browser, runs, tmp_path):
    res = write_report(list(runs), tmp_path / "compare.html")
    print(f"comparison: {res['bytes'] / 1e6:.2f} MB in {res['seconds']:.2f} s")
    page, outside = _open(browser, res["out"])
    _check_in_browser(page, outside)
    shown = page.evaluate("Array.from(document.querySelectorAll('.min-mm'))"
                          ".map(e => [e.dataset.test, parseFloat(e.textContent)])")
    want = [[r.parent.name, round(_summary(r)["objects"]["steering_wheel"]["min_distance_mm"], 2)]
            for r in runs]
    assert shown == want
    assert _screenshot(page, tmp_path, "compare.png").stat().st_size > 0
