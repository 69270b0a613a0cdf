"""Operating envelope of mdh on crash-test footage: error against shutter, airbag coverage, target size.

Runs (or reuses) ``mdh batch synth scripts/envelope_sweep.toml --out WORKDIR`` (Blender renderer,
the ``crash_hard`` world at 384 x 384 px, 16 frames; one axis at a time around the base, see the
sweep file), then reads every point's ``validation.json`` and its scenario's ``truth/`` and writes

* ``docs/img/envelope_shutter.png``: error against the exposure (us) and the blur it causes (px);
* ``docs/img/envelope_airbag.png``: error against the head target-frames the airbag hides;
* ``docs/img/envelope_target.png``: error against the head targets' apparent radius (px);
* a Markdown table on stdout (docs/validation.md, "Operating envelope").

Error measures (all from :func:`mdh_core.pipeline.validate.validate`, against the exact truth):
minimum-distance error per object (mm), the worst per-frame distance error over all objects (mm),
tracking RMS (px) and coverage pooled over cameras for the head targets, frames without a head
pose. Airbag coverage: the head truth rows (camera, frame, target) that a truth-only case of the
base scenario *without* the airbag has and the point's truth lacks (``--no-airbag-truth``, made with
``mdh synth SCEN --no-render`` when missing), and the fewest head targets any camera sees in a frame.
Blur: the largest head-target image speed (px per ms, from ``truth/tracks.csv``) times the exposure.

Usage::

    python scripts/study_envelope.py                 # run the sweep (resumes), plots, table
    python scripts/study_envelope.py --no-run        # only read an existing WORKDIR
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # run from a checkout without install

SWEEP = ROOT / "scripts" / "envelope_sweep.toml"
KEY_EXPOSURE = "render.exposure_us"
KEY_RADIUS = "airbag.radius_mm"
KEY_START = "airbag.start_ms"
KEY_DIAMETER = "bodies.head.targets.diameter_mm"
FIG_SIZE_IN = (9.0, 4.2)
FIG_DPI = 100
#: The issue's aims for two cameras (mm): minimum distance, and every frame with a pose.
AIM_MIN_MM = 0.1
AIM_FRAME_MM = 0.5


def read_rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def head_rows(tracks_csv, head_ids):
    """Set of (frame, camera, target) truth rows of the head targets."""
    return {(int(r["frame"]), r["camera"], r["target"]) for r in read_rows(tracks_csv) if r["target"] in head_ids}


def head_ids_of(case_dir):
    return {r["id"] if "id" in r else r["target"] for r in read_rows(case_dir / "targets" / "head.csv")}


def blur_px(case_dir, head_ids, exposure_us, fps):
    """Largest head-target image displacement during one exposure (px), from the truth tracks."""
    rows = [r for r in read_rows(case_dir / "truth" / "tracks.csv") if r["target"] in head_ids]
    by = {}
    for r in rows:
        by.setdefault((r["camera"], r["target"]), {})[int(r["frame"])] = (float(r["u"]), float(r["v"]))
    speed_px_per_ms = 0.0
    frame_ms = 1000.0 / fps
    for tr in by.values():
        for f, uv in tr.items():
            if f + 1 in tr:
                speed_px_per_ms = max(speed_px_per_ms, float(np.hypot(*np.subtract(tr[f + 1], uv))) / frame_ms)
    return speed_px_per_ms * exposure_us / 1000.0


def point_metrics(work, row, ref_rows):
    """Everything one point contributes to the plots and the table."""
    point = work / "points" / row["point"]
    val = json.loads((point / "validation.json").read_text())
    scen_dir = _scenario_dir(work, row)
    scen = tomllib.loads((scen_dir / "scenario.toml").read_text())
    ids = head_ids_of(scen_dir)
    rows = head_rows(scen_dir / "truth" / "tracks.csv", ids)
    n_frames = int(scen["n_frames"])
    cams = sorted({c for _, c, _ in rows})
    fewest = min(sum(1 for (f, c, _) in rows if f == fr and c == cam) for fr in range(n_frames) for cam in cams)
    hidden = len(ref_rows - rows) if ref_rows is not None else None
    frames_hidden = (len({f for f, _, _ in ref_rows - rows}) if ref_rows is not None else None)
    most_hidden = None
    if ref_rows is not None:
        gone = ref_rows - rows
        most_hidden = max([sum(1 for (f, c, _) in gone if f == fr and c == cam) for fr in range(n_frames) for cam in cams])
    radius = [float(r["radius_px"]) for r in read_rows(scen_dir / "truth" / "radius_px.csv") if r["target"] in ids]
    tr = val["tracking"]
    head_keys = [k for k in tr if isinstance(tr[k], dict) and k.endswith("/head")]
    n = sum(tr[k]["n"] for k in head_keys)
    rms = float(np.sqrt(sum(tr[k]["rms"] ** 2 * tr[k]["n"] for k in head_keys) / max(n, 1)))
    cov = float(np.mean([tr[k]["coverage"] for k in head_keys]))
    pose = val["poses"]["head"]
    dist = val["distances"]
    return {
        "point": row["point"], "status": row["status"],
        "exposure_us": float(row[KEY_EXPOSURE]), "airbag_radius_mm": float(row[KEY_RADIUS]),
        "airbag_start_ms": float(row[KEY_START]), "diameter_mm": float(row[KEY_DIAMETER]),
        "blur_px": blur_px(scen_dir, ids, float(row[KEY_EXPOSURE]), float(scen["fps"])),
        "radius_px": float(np.median(radius)), "hidden_target_frames": hidden, "frames_hidden": frames_hidden,
        "most_hidden_at_once": most_hidden,
        "fewest_head_targets": fewest, "head_rms_px": rms, "head_coverage": cov,
        "min_err_mm": {k.split("/")[1]: v["min_error_mm"] for k, v in dist.items()},
        "worst_frame_mm": max(v["distance_mm"]["max"] for v in dist.values()),
        "surface_p95_mm": pose.get("surface_mm", {}).get("p95", float("nan")),
        "no_pose": int(pose["frames_truth"]) - int(pose["frames_solved"]),
        "frames": int(pose["frames_truth"]),
    }


def _scenario_dir(work, row):
    """The rendered scenario a point ran on (the case path in its validation.json; a failed point:
    the scenario of the same name, as no analysis option is swept here)."""
    vpath = work / "points" / row["point"] / "validation.json"
    if not vpath.is_file():
        return work / "scenarios" / row["point"]
    return Path(json.loads(vpath.read_text())["case"]).parent


def failed_metrics(work, row, objs):
    """A point whose analysis failed: its scenario's geometry, NaN errors and the one-line error."""
    scen_dir = _scenario_dir(work, row)
    ids = head_ids_of(scen_dir)
    radius = [float(r["radius_px"]) for r in read_rows(scen_dir / "truth" / "radius_px.csv") if r["target"] in ids]
    scen = tomllib.loads((scen_dir / "scenario.toml").read_text())
    nan = float("nan")
    return {"point": row["point"], "status": "failed", "error": row["error"],
            "exposure_us": float(row[KEY_EXPOSURE]), "airbag_radius_mm": float(row[KEY_RADIUS]),
            "airbag_start_ms": float(row[KEY_START]), "diameter_mm": float(row[KEY_DIAMETER]),
            "blur_px": blur_px(scen_dir, ids, float(row[KEY_EXPOSURE]), float(scen["fps"])),
            "radius_px": float(np.median(radius)), "hidden_target_frames": None, "frames_hidden": None,
            "most_hidden_at_once": None, "fewest_head_targets": -1, "head_rms_px": nan, "head_coverage": nan,
            "min_err_mm": dict.fromkeys(objs, nan), "worst_frame_mm": nan, "surface_p95_mm": nan,
            "no_pose": int(scen["n_frames"]), "frames": int(scen["n_frames"])}


def plot_axis(pts, xkey, xlabel, path, title, x2=None):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pts = sorted(pts, key=lambda p: p[xkey])
    x = [p[xkey] for p in pts]
    fig, (a1, a2) = plt.subplots(1, 2, figsize=FIG_SIZE_IN, dpi=FIG_DPI, sharex=True)
    objs = sorted(pts[0]["min_err_mm"])
    for o in objs:
        a1.plot(x, [abs(p["min_err_mm"][o]) for p in pts], "o-", lw=1, ms=3, label=o)
    a1.plot(x, [p["worst_frame_mm"] for p in pts], "ks--", lw=2, label="worst frame, any part")
    a1.axhline(AIM_MIN_MM, color="tab:green", lw=0.8, ls=":")
    a1.axhline(AIM_FRAME_MM, color="tab:red", lw=0.8, ls=":")
    a1.text(x[0], AIM_MIN_MM, " aim, min distance", va="bottom", fontsize=7, color="tab:green")
    a1.text(x[0], AIM_FRAME_MM, " aim, every frame", va="bottom", fontsize=7, color="tab:red")
    for p in pts:
        if p["status"] != "ok":
            a1.axvline(p[xkey], color="tab:red", lw=6, alpha=0.25)
            a1.annotate("mdh fails:\nno head pose\n(head targets\nnot found)", (p[xkey], 0.62), fontsize=7,
                        xycoords=("data", "axes fraction"), xytext=(4, 0), textcoords="offset points",
                        color="tab:red")
        elif p["no_pose"]:
            a1.annotate(f"{p['no_pose']} fr no pose", (p[xkey], p["worst_frame_mm"]), fontsize=7,
                        xytext=(3, 3), textcoords="offset points", color="tab:red")
    a1.set_xlabel(xlabel)
    a1.set_ylabel("|error| (mm, log scale)")
    a1.set_yscale("log")
    a1.set_ylim(0.005, 30)
    a1.set_title("minimum-distance error per part", fontsize=9)
    a1.legend(fontsize=6, loc="upper left", ncol=2)
    a1.margins(x=0.12)
    a1.grid(alpha=0.3)
    a2.plot(x, [p["head_rms_px"] for p in pts], "o-", color="tab:blue", label="head tracking RMS (px)")
    a2.set_xlabel(xlabel)
    a2.set_ylabel("head tracking RMS (px)", color="tab:blue")
    a2.set_ylim(bottom=0)
    a3 = a2.twinx()
    a3.plot(x, [100 * p["head_coverage"] for p in pts], "s--", color="tab:orange", label="head coverage (%)")
    a3.set_ylabel("head coverage (% of truth rows)", color="tab:orange")
    a3.set_ylim(0, 105)
    a2.set_title("head tracking", fontsize=9)
    a2.grid(alpha=0.3)
    if x2 is not None:
        for p in pts:
            if p["status"] == "ok":
                dx = -70 if p[xkey] == max(x) else 3  # the last label left of its point, clear of the right axis
                a2.annotate(x2(p), (p[xkey], p["head_rms_px"]), fontsize=7, xytext=(dx, -10), textcoords="offset points")
            else:
                a2.annotate(x2(p) + "\n(failed)", (p[xkey], 0.1), xycoords=("data", "axes fraction"), fontsize=7,
                            color="tab:red")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workdir", type=Path, default=Path("/tmp/mdh_studies/envelope"))
    ap.add_argument("--no-run", action="store_true", help="only read an existing workdir")
    ap.add_argument("--no-airbag-truth", type=Path, default=None,
                    help="truth-only case of the base scenario without [airbag] (default WORKDIR/noairbag)")
    ap.add_argument("--img", type=Path, default=ROOT / "docs" / "img")
    args = ap.parse_args()
    work = args.workdir
    if not args.no_run:
        subprocess.run([sys.executable, "-m", "mdh_core", "batch", "synth", str(SWEEP), "--out", str(work),
                        "--no-progress"], check=False, cwd=ROOT, stdout=sys.stderr)
    rows = read_rows(work / "sweep.csv")
    sweep = tomllib.loads(SWEEP.read_text())["sweep"]
    base = {k: v[0] for k, v in sweep.items()}
    ok = [r for r in rows if r["status"] == "ok"]
    for r in rows:
        if r["status"] != "ok":
            print(f"point {r['point']} failed: {r['error']}", file=sys.stderr)
    # reference: the base scenario's truth without the airbag
    noab = args.no_airbag_truth or work / "noairbag"
    base_row = next(r for r in ok if all(float(r[k]) == float(v) for k, v in base.items()))
    base_scen = _scenario_dir(work, base_row)
    if not (noab / "truth" / "tracks.csv").is_file():
        text = (base_scen / "scenario.toml").read_text()
        out, skip = [], False
        for line in text.splitlines():
            if line.startswith("["):
                skip = line.strip() == "[airbag]"
            if not skip:
                out.append(line)
        scen_file = work / "noairbag.scenario.toml"
        scen_file.write_text("\n".join(out) + "\n")
        subprocess.run([sys.executable, "-m", "mdh_core", "synth", str(scen_file), "--out", str(noab), "--no-render"],
                       check=True, cwd=ROOT, stdout=sys.stderr)
    ref_all = head_rows(noab / "truth" / "tracks.csv", head_ids_of(noab))
    pts = []
    for r in ok:
        same_targets = float(r[KEY_DIAMETER]) == float(base[KEY_DIAMETER])
        pts.append(point_metrics(work, r, ref_all if same_targets else None))
    objs = sorted(pts[0]["min_err_mm"])
    pts += [failed_metrics(work, r, objs) for r in rows if r["status"] != "ok"]
    ok = [r for r in rows if r["status"] == "ok"] + [r for r in rows if r["status"] != "ok"]

    def on_axis(keys):
        return [p for p, r in zip(pts, ok) if all(float(r[k]) == float(base[k]) for k in base if k not in keys)]

    args.img.mkdir(parents=True, exist_ok=True)
    plot_axis(on_axis({KEY_EXPOSURE}), "exposure_us", "exposure (us)", args.img / "envelope_shutter.png",
              "crash_hard world, 2 cameras, 384 px: error vs shutter (labels: largest head blur)",
              x2=lambda p: f"{p['blur_px']:.1f} px blur")
    plot_axis(on_axis({KEY_RADIUS, KEY_START}), "hidden_target_frames",
              "head target-frames hidden by the airbag (both cameras)", args.img / "envelope_airbag.png",
              "error vs airbag coverage (labels: fewest head targets in a camera, frames with any hidden)",
              x2=lambda p: f"min {p['fewest_head_targets']} tg, {p['frames_hidden']} fr")
    plot_axis(on_axis({KEY_DIAMETER}), "radius_px", "head target pattern radius (px, median)",
              args.img / "envelope_target.png", "error vs target size (labels: printed diameter)",
              x2=lambda p: f"{p['diameter_mm']:.0f} mm")
    print("| exposure us (blur px) | airbag radius mm, start ms (head target-frames hidden; most in one camera at once; frames) | fewest head targets | "
          "head target d mm (radius px) | head RMS px (coverage) | surface p95 mm | "
          + " | ".join(objs) + " | worst frame mm | no pose |")
    print("|" + " --- |" * (8 + len(objs)))
    for p in pts:
        if p["status"] != "ok":
            print(f"| {p['exposure_us']:.0f} ({p['blur_px']:.1f}) | {p['airbag_radius_mm']:.0f}, {p['airbag_start_ms']:.0f} "
                  f"| - | {p['diameter_mm']:.0f} ({p['radius_px']:.1f}) | failed: {p['error']} |"
                  + " |" * (len(objs) + 3))
            continue
        hid = ("-" if p["hidden_target_frames"] is None else
               f"{p['hidden_target_frames']}, up to {p['most_hidden_at_once']} at once, {p['frames_hidden']} fr")
        print(f"| {p['exposure_us']:.0f} ({p['blur_px']:.1f}) | {p['airbag_radius_mm']:.0f}, {p['airbag_start_ms']:.0f} "
              f"({hid}) | {p['fewest_head_targets']} | {p['diameter_mm']:.0f} ({p['radius_px']:.1f}) | "
              f"{p['head_rms_px']:.3f} ({100 * p['head_coverage']:.0f} %) | {p['surface_p95_mm']:.2f} | "
              + " | ".join(f"{p['min_err_mm'][o]:+.3f}" for o in objs)
              + f" | {p['worst_frame_mm']:.2f} | {p['no_pose']} of {p['frames']} |")
    (work / "envelope.json").write_text(json.dumps(pts, indent=1))


if __name__ == "__main__":
    main()
