"""Full-size ``mdh run``: 2 cameras x 1000 frames x 1024 x 1024 12-bit RAW, stage by stage (issue 21).

The case (generated once, cached under ``--cache``): ``SynthSpec(video=True, n_frames=1000,
image_size=(1024, 1024), bit_depth=16, n_car_targets=9, n_head_targets=8, video_format="cine")``:
about 16 targets per camera (31 400 measurements at 1000 frames), Phantom CINE packed 12 bit
(:mod:`synthetic.rawfile`; ``--format mraw`` for Photron MRAW).

``mdh run`` runs in a child process (wall time and peak RSS of that process tree from
``os.wait4``); its stage times are those of ``summary.json`` (``timings_s``). Next to each stage,
the best alternative measured in the same run, on the same data:

* decode: every frame of both cameras through mdh's reader (``read_gray``), against a
  pyMRAW-style numpy ``memmap`` + column unpack of the same file, and against ``cv2.imread`` of the
  same frames as 16-bit PNG (the first ``--png-frames`` frames, written once into the cache);
* track: measurements/s of ``mdh run``'s tracking stage (seeding, decoding, measuring), against an
  OpenCV loop on the same targets and frames: decode, ``cv2.matchTemplate`` (TM_CCOEFF_NORMED,
  template cut at the seed, window around the previous position) + ``minMaxLoc`` +
  ``cv2.cornerSubPix``, one process; its RMS error against ``truth/tracks.csv`` is printed
  with mdh's;
* pictures: ``animation.gif`` + ``overlay.mp4``, against writing the overlay's frames (both
  cameras decoded, scaled to the overlay size, tiled) with plain ``cv2.VideoWriter`` and no drawing.

Run: ``.venv/bin/python scripts/bench_pipeline.py [--frames N] [--cache DIR] [--format cine|mraw]``
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

from _study_common import ensure_case  # noqa: E402

from mdh_core.io.case import load_case  # noqa: E402
from mdh_core.io.tables import read_tracks  # noqa: E402
from mdh_core.io.video import open_video  # noqa: E402
from mdh_core.show.pictures import OVERLAY_FPS, OVERLAY_MAX_HEIGHT, display_tile, overlay_step  # noqa: E402
from synthetic.fastcase import SynthSpec  # noqa: E402

#: The issue's goals (2-core machine, 1000 frames).
GOAL_WALL_S, GOAL_RSS_MB, GOAL_RATE, GOAL_PICTURES_S = 45.0, 2048.0, 5000.0, 15.0
#: OpenCV baseline: template half-size and search margin around the previous position (px), and
#: cornerSubPix's half window (px) and stop criteria.
CV_TEMPLATE_HALF_PX = 12
CV_SEARCH_PX = 6
CV_SUBPIX_HALF_PX = 4
CV_SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 30, 1e-3)
#: OpenCV baseline on frames decoded in regions: the cornerSubPix patch is the search window
#: grown by this, px (its window half size plus 4 px of movement).
CV_SUBPIX_PATCH_PX = CV_SUBPIX_HALF_PX + 4
#: Interval of the RSS samples of the mdh run process tree (s).
RSS_SAMPLE_S = 0.2


def case_spec(n_frames, fmt):
    return SynthSpec(video=True, n_frames=n_frames, image_size=(1024, 1024), bit_depth=16, n_car_targets=9,
                     n_head_targets=8, video_format=fmt)


def _tree_rss_mb(root_pid):
    """Sum of the resident set sizes of ``root_pid`` and its descendants (MB), from /proc."""
    kids, rss = {}, {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/stat") as f:
                parts = f.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        kids.setdefault(int(parts[1]), []).append(int(d))
        rss[int(d)] = int(parts[21]) * os.sysconf("SC_PAGE_SIZE")
    total, todo = 0, [root_pid]
    while todo:
        p = todo.pop()
        total += rss.get(p, 0)
        todo += kids.get(p, [])
    return total / 2**20


def run_mdh(case_path, out_dir, env):
    """``mdh run`` in a child process: (summary, wall s, peak summed RSS MB of the process tree, peak
    RSS MB of its largest process, CPU s (user + system) of the tree, output text).

    The tree's RSS is sampled every :data:`RSS_SAMPLE_S` (a process's RSS counts the pages of a
    memory-mapped video it has touched); ``ru_maxrss`` of ``wait4`` is the largest RSS any one
    process of the tree reached."""
    import threading

    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "mdh_core", "run", str(case_path), "--out", str(out_dir)],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    peak = [0.0]
    done = threading.Event()

    def sample():
        while not done.wait(RSS_SAMPLE_S):
            peak[0] = max(peak[0], _tree_rss_mb(proc.pid))

    th = threading.Thread(target=sample, daemon=True)
    th.start()
    out = proc.stdout.read()
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    done.set()
    th.join()
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        sys.exit(f"mdh run failed ({proc.returncode}):\n{out}")
    cpu = usage.ru_utime + usage.ru_stime      # the child and its waited-for descendants (the workers)
    return json.loads((Path(out_dir) / "summary.json").read_text()), wall, peak[0], usage.ru_maxrss / 1024.0, cpu, out


def decode_mdh(videos):
    t0 = time.perf_counter()
    n = 0
    for v in videos:
        with open_video(v) as r:
            for k in range(len(r)):
                r.read_gray(k)
                n += 1
    return (time.perf_counter() - t0) / n


def decode_memmap(videos):
    """pyMRAW-style numpy decoding: memmap, (n, 3) byte columns, shifts (pyMRAW's non-numba path)."""
    t0 = time.perf_counter()
    n = 0
    for v in videos:
        with open_video(v) as r:
            w, h = r.image_size
            fb = w * h * 3 // 2
            offsets = [int(o) + 8 for o in r.header.image_offsets] if v.suffix == ".cine" else \
                [k * fb for k in range(len(r))]
        mm = np.memmap(v, dtype=np.uint8, mode="r")
        for off in offsets:
            b = mm[off:off + fb].reshape(-1, 3).astype(np.uint16).T
            img = np.empty(w * h, np.uint16)
            img[0::2] = (b[0] << 4) | (b[1] >> 4)
            img[1::2] = ((b[1] & 0xF) << 8) | b[2]
            img.reshape(h, w)
            n += 1
        del mm
    return (time.perf_counter() - t0) / n


def decode_png(video, cache, n_png):
    """cv2.imread of ``n_png`` frames of ``video`` as 16-bit PNG (written once), s/frame."""
    folder = cache / f"png_{video.stem}_{n_png}"
    if not (folder / f"frame_{n_png - 1:06d}.png").is_file():
        folder.mkdir(parents=True, exist_ok=True)
        with open_video(video) as r:
            for k in range(n_png):
                cv2.imwrite(str(folder / f"frame_{k:06d}.png"), r.read(k), [cv2.IMWRITE_PNG_COMPRESSION, 1])
    t0 = time.perf_counter()
    for k in range(n_png):
        cv2.imread(str(folder / f"frame_{k:06d}.png"), cv2.IMREAD_UNCHANGED)
    return (time.perf_counter() - t0) / n_png


def opencv_tracking(case, seeds, truth, regions=False):
    """matchTemplate + cornerSubPix loop over the seeded targets: (measurements/s, RMS px vs truth, n,
    wall s, CPU s).

    ``regions=False``: every frame decoded whole (``read_gray``) and converted to float32, as a
    plain OpenCV loop would. ``regions=True``: the frames as mdh's tracker gets them on RAW video
    (:class:`mdh_core.io.regions.LazyFrame`, one ``pread`` a frame), only the search window and
    the ``cornerSubPix`` patch of each target unpacked (all of a frame's in one
    ``ensure_boxes``, as mdh's batched fits) and converted (the patch is the search window grown
    by :data:`CV_SUBPIX_PATCH_PX`)."""
    from mdh_core.io.regions import region_reader

    truth_uv = {(int(f), c, t): uv for f, c, t, uv in zip(truth.frame, truth.camera, truth.target, truth.uv_px)}
    half, srch = CV_TEMPLATE_HALF_PX, CV_SEARCH_PX
    t0, c0 = time.perf_counter(), time.process_time()
    n, err = 0, []
    for cam, spec in case.cameras.items():
        m = seeds.camera == cam
        with open_video(spec.video) as r:
            w, h = r.image_size
            read = region_reader(r) if regions else None
            if regions and read is None:
                sys.exit(f"{spec.video}: no region decoding for this video")
            pos = {}
            tmpl = {}
            first = {}
            for f, t, uv in zip(seeds.frame[m], seeds.target[m], seeds.uv_px[m]):
                first.setdefault(int(f), []).append((str(t), np.asarray(uv, float)))
            for k in range(len(r)):
                img = read(k) if regions else r.read_gray(k).astype(np.float32)
                for t, uv in first.get(k, ()):
                    u, v = int(round(uv[0])), int(round(uv[1]))
                    if half <= u < w - half and half <= v < h - half:
                        tmpl[t] = np.array(img[v - half:v + half + 1, u - half:u + half + 1], np.float32)
                        pos[t] = uv
                if regions:
                    # every window of the frame (search window + cornerSubPix patch) in one
                    # ensure_boxes, as mdh's batched fits do (the seeds' templates
                    # above: LazyFrame slicing decodes them)
                    reach = half + srch + CV_SUBPIX_PATCH_PX
                    boxes = [(int(round(p[0])) - reach, int(round(p[1])) - reach, int(round(p[0])) + reach + 1,
                              int(round(p[1])) + reach + 1) for p in pos.values()]
                    img.ensure_boxes(boxes)
                    frame = img.partial
                for t in list(pos):
                    u, v = int(round(pos[t][0])), int(round(pos[t][1]))
                    x0, y0, x1, y1 = u - half - srch, v - half - srch, u + half + srch + 1, v + half + srch + 1
                    if x0 < 0 or y0 < 0 or x1 > w or y1 > h:
                        del pos[t]
                        continue
                    if regions:
                        g = CV_SUBPIX_PATCH_PX
                        px0, py0 = max(0, x0 - g), max(0, y0 - g)
                        patch = frame[py0:min(h, y1 + g), px0:min(w, x1 + g)].astype(np.float32)
                        win = patch[y0 - py0:y1 - py0, x0 - px0:x1 - px0]
                    else:
                        patch, px0, py0 = img, 0, 0
                        win = img[y0:y1, x0:x1]
                    res = cv2.matchTemplate(win, tmpl[t], cv2.TM_CCOEFF_NORMED)
                    _, score, _, best = cv2.minMaxLoc(res)
                    if score < 0.5:
                        continue
                    c = np.array([[[x0 - px0 + best[0] + half, y0 - py0 + best[1] + half]]], np.float32)
                    c = cv2.cornerSubPix(patch, c, (CV_SUBPIX_HALF_PX, CV_SUBPIX_HALF_PX), (-1, -1),
                                         CV_SUBPIX_CRITERIA)
                    pos[t] = c[0, 0].astype(float) + (px0, py0)
                    n += 1
                    want = truth_uv.get((k, cam, t))
                    if want is not None:
                        err.append(np.linalg.norm(pos[t] - want))
    dt, cpu = time.perf_counter() - t0, time.process_time() - c0
    return n / dt, float(np.sqrt(np.mean(np.square(err)))) if err else float("nan"), n, dt, cpu


def mdh_track(case_path, out_dir, env):
    """``mdh track`` in a child process: (rows, seconds seeding + tracking as it prints them, CPU s
    of the process tree from ``wait4``)."""
    import re

    proc = subprocess.Popen([sys.executable, "-m", "mdh_core", "track", str(case_path), "--out", str(out_dir)],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    out = proc.stdout.read()
    _, status, usage = os.wait4(proc.pid, 0)
    if os.waitstatus_to_exitcode(status) != 0:
        sys.exit(f"mdh track failed:\n{out}")
    m = re.search(r"(\d+) rows in ([\d.]+) s .*; ([\d.]+) s in all\)", out)
    if m is None:
        sys.exit(f"mdh track: no timing line in its output:\n{out}")
    return int(m.group(1)), float(m.group(3)), usage.ru_utime + usage.ru_stime


def tracking_comparison(case_path, case, truth, out_dir, env, repeats):
    """``mdh track`` and the two OpenCV loops, alternated ``repeats`` times (so that they share the
    machine's load): per method the list of (measurements/s, CPU s, RMS px, measurements)."""
    seeds = read_tracks(case.tracking.seeds)
    runs = {"mdh": [], "cv": [], "cv_regions": []}
    for _ in range(repeats):
        n, s, cpu = mdh_track(case_path, out_dir, env)
        runs["mdh"].append((n / s, cpu, rms_vs_truth(read_tracks(Path(out_dir) / "tracks.csv"), truth), n))
        for key, regions in (("cv", False), ("cv_regions", True)):
            rate, rms, n_cv, _, cpu_cv = opencv_tracking(case, seeds, truth, regions)
            runs[key].append((rate, cpu_cv, rms, n_cv))
    return runs


def opencv_pictures(case, out_path):
    """The overlay's frames (the same stride; decoded, scaled, tiled) written with plain cv2.VideoWriter: s."""
    t0 = time.perf_counter()
    readers = [open_video(s.video) for s in case.cameras.values()]
    try:
        w0, h0 = readers[0].image_size
        hh = min(OVERLAY_MAX_HEIGHT, h0)
        ww = int(round(w0 * hh / h0))
        vw = cv2.VideoWriter(str(out_path), cv2.VideoWriter_fourcc(*"mp4v"), float(OVERLAY_FPS),
                             (ww * len(readers), hh))
        n = min(len(r) for r in readers)
        for k in range(0, n, overlay_step(n)):
            tiles = [display_tile(r.read(k), r.bit_depth, (ww, hh))
                     for r in readers]
            vw.write(np.concatenate(tiles, axis=1))
        vw.release()
    finally:
        for r in readers:
            r.close()
    return time.perf_counter() - t0


def rms_vs_truth(tracks, truth):
    truth_uv = {(int(f), c, t): uv for f, c, t, uv in zip(truth.frame, truth.camera, truth.target, truth.uv_px)}
    e = [np.linalg.norm(uv - truth_uv[k]) for k, uv in
         zip(zip(tracks.frame.astype(int), tracks.camera, tracks.target), tracks.uv_px) if k in truth_uv]
    return float(np.sqrt(np.mean(np.square(e))))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=1000, help="frames per camera (default 1000)")
    ap.add_argument("--cache", type=Path, default=Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache"))
                    / "mdh_bench_pipeline", help="where the generated case and runs are kept")
    ap.add_argument("--format", choices=("cine", "mraw"), default="cine")
    ap.add_argument("--png-frames", type=int, default=100, help="frames decoded as PNG for the imread baseline")
    ap.add_argument("--skip-baselines", action="store_true", help="only mdh run")
    ap.add_argument("--validate", action="store_true", help="also mdh validate the run (accuracy)")
    ap.add_argument("--track-only", action="store_true",
                    help="only the tracking comparison (mdh track against the OpenCV loops), no mdh run")
    ap.add_argument("--track-repeats", type=int, default=2,
                    help="mdh track and the OpenCV loops, alternated this many times (default 2)")
    args = ap.parse_args()

    cache = args.cache
    cache.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    case_path = ensure_case(case_spec(args.frames, args.format), cache / f"case_{args.frames}_{args.format}")
    gen_s = time.perf_counter() - t0
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), str(ROOT / "blender_addon")]))
    if args.track_only:
        case = load_case(case_path, need_videos=True)
        truth = read_tracks(case_path.parent / "truth" / "tracks.csv")
        print(f"load before: {' '.join(f'{x:.2f}' for x in os.getloadavg())} (1, 5, 15 min), {os.cpu_count()} cores")
        runs = tracking_comparison(case_path, case, truth, cache / f"track_{args.frames}_{args.format}", env,
                                   args.track_repeats)
        print(f"load after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
        for k, v in runs.items():
            print(f"{k:11s} " + "; ".join(f"{r[0]:.0f}/s, {r[3] / r[1]:.0f} per CPU s, RMS {r[2]:.4f} px, n {r[3]}"
                                          for r in v))
        b = {k: max(v) for k, v in runs.items()}
        print(f"best: mdh / OpenCV whole frames {b['mdh'][0] / b['cv'][0]:.2f}x; mdh / OpenCV region decoding "
              f"{b['mdh'][0] / b['cv_regions'][0]:.2f}x")
        return
    out_dir = cache / f"run_{args.frames}_{args.format}"
    summary, wall, rss_mb, rss_one_mb, cpu_s, log = run_mdh(case_path, out_dir, env)
    tim = summary["timings_s"]
    tracks = read_tracks(out_dir / "tracks.csv")
    truth = read_tracks(case_path.parent / "truth" / "tracks.csv")
    n_meas = len(tracks)
    rate = n_meas / tim["track_s"]
    case = load_case(case_path, need_videos=True)
    videos = [Path(s.video) for s in case.cameras.values()]
    n_frames_total = sum(len(open_video(v)) for v in videos)

    print(f"case: {case_path} ({len(videos)} cameras x {args.frames} frames x 1024 x 1024, 12-bit "
          f"{args.format}, {n_meas} measurements; generated/cached in {gen_s:.1f} s)")
    print(f"load: {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f} {os.getloadavg()[2]:.2f} (1, 5, 15 min), "
          f"{os.cpu_count()} cores")
    rows = []
    if not args.skip_baselines:
        dec = decode_mdh(videos)
        dec_mm = decode_memmap(videos)
        dec_png = decode_png(videos[0], cache, min(args.png_frames, args.frames))
        cv_pic = opencv_pictures(case, cache / "opencv_overlay.mp4")
        runs = tracking_comparison(case_path, case, truth, cache / f"track_{args.frames}_{args.format}", env,
                                   args.track_repeats)
        best = {k: max(v) for k, v in runs.items()}          # by measurements/s
        cpu_best = {k: max(r[3] / r[1] for r in v) for k, v in runs.items()}     # measurements per CPU s
        rows.append(("decode (all frames, one thread)", f"{dec * n_frames_total:.1f} s ({dec * 1e3:.2f} ms/frame)",
                     f"numpy memmap unpack {dec_mm * 1e3:.2f} ms/frame; cv2.imread 16-bit PNG {dec_png * 1e3:.2f} "
                     f"ms/frame", f"{dec_mm / dec:.2f}x / {dec_png / dec:.2f}x"))
        rows.append(("track in `mdh run` (seeding + decoding + measuring)",
                     f"{tim['track_s']:.1f} s, {rate:.0f} measurements/s, RMS {rms_vs_truth(tracks, truth):.4f} px",
                     "(measured apart from the baselines: see the next rows)", ""))
        rows.append((f"track, `mdh track` alternated with the loops (best of {args.track_repeats}; seeding + "
                     "decoding + measuring, 2 processes)",
                     f"{best['mdh'][0]:.0f} measurements/s ({', '.join(f'{r[0]:.0f}' for r in runs['mdh'])}), "
                     f"RMS {best['mdh'][2]:.4f} px; {cpu_best['mdh']:.0f} per CPU s",
                     f"OpenCV matchTemplate + cornerSubPix, one process, whole frames decoded: {best['cv'][0]:.0f} "
                     f"measurements/s ({', '.join(f'{r[0]:.0f}' for r in runs['cv'])}), RMS {best['cv'][2]:.4f} px "
                     f"({best['cv'][3]} measurements); {cpu_best['cv']:.0f} per CPU s",
                     f"{best['mdh'][0] / best['cv'][0]:.2f}x (per CPU s {cpu_best['mdh'] / cpu_best['cv']:.2f}x)"))
        cvr = ", ".join(f"{r[0]:.0f}" for r in runs["cv_regions"])
        rows.append(("", "", f"the same loop decoding only its windows (mdh's region decoding): "
                     f"{best['cv_regions'][0]:.0f} measurements/s ({cvr}), "
                     f"RMS {best['cv_regions'][2]:.4f} px; {cpu_best['cv_regions']:.0f} per CPU s",
                     f"{best['mdh'][0] / best['cv_regions'][0]:.2f}x (per CPU s "
                     f"{cpu_best['mdh'] / cpu_best['cv_regions']:.2f}x)"))
    else:
        rows.append(("track", f"{tim['track_s']:.1f} s, {rate:.0f} measurements/s", "", ""))
    rows.append(("solve", f"{tim['solve_s']:.1f} s", "", ""))
    rows.append(("distance", f"{tim['distance_s']:.1f} s", "", ""))
    if not args.skip_baselines:
        rows.append(("pictures (animation.gif, overlay.mp4)", f"{tim['pictures_s']:.1f} s",
                     f"plain cv2.VideoWriter of the decoded, scaled, tiled frames: {cv_pic:.1f} s",
                     f"{cv_pic / tim['pictures_s']:.2f}x"))
    else:
        rows.append(("pictures", f"{tim['pictures_s']:.1f} s", "", ""))
    rows.append(("whole mdh run (wall, child process)", f"{wall:.1f} s",
                 f"CPU time (user + system) of mdh run and its workers: {cpu_s:.1f} s", ""))
    rows.append(("peak RSS (sum over mdh run and its workers, sampled)", f"{rss_mb:.0f} MB",
                 f"largest single process: {rss_one_mb:.0f} MB", ""))
    print("| stage | mdh | best alternative, same run | alternative time / mdh time |")
    print("| --- | --- | --- | --- |")
    for r in rows:
        print("| " + " | ".join(r) + " |")
    goals = [("wall", wall <= GOAL_WALL_S, f"{wall:.1f} s <= {GOAL_WALL_S:g} s"),
             ("memory", rss_mb <= GOAL_RSS_MB, f"{rss_mb:.0f} MB <= {GOAL_RSS_MB:g} MB"),
             ("tracking rate", rate >= GOAL_RATE, f"{rate:.0f}/s >= {GOAL_RATE:g}/s"),
             ] + ([] if args.skip_baselines else [
                 ("faster than the OpenCV loop", best["mdh"][0] > best["cv"][0],
                  f"{best['mdh'][0] / best['cv'][0]:.2f}x; {best['mdh'][0] / best['cv_regions'][0]:.2f}x the loop "
                  "with region decoding")]) + [
             ("pictures", tim["pictures_s"] <= GOAL_PICTURES_S, f"{tim['pictures_s']:.1f} s <= {GOAL_PICTURES_S:g} s")]
    print("goals (issue 21, for 1000 frames): " + "; ".join(f"{n} {'met' if ok else 'NOT met'} ({t})"
                                                            for n, ok, t in goals))
    if args.validate:
        res = subprocess.run([sys.executable, "-m", "mdh_core", "validate", str(case_path.parent), "--results",
                              str(out_dir)], env=env, capture_output=True, text=True)
        print(res.stdout[-3000:])
        v = json.loads((out_dir / "validation.json").read_text())
        d = v["distances"]["head/steering_wheel"]
        print(f"validate: min distance error {d['min_error_mm']:+.4f} mm, time error {d['min_time_error_frames']} "
              f"frames; head surface p95 {v['poses']['head']['surface_mm']['p95']:.4f} mm")
    print("mdh run log:\n" + "\n".join("  " + line for line in log.strip().splitlines()[-12:]))


if __name__ == "__main__":
    main()
