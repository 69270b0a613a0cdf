"""Hint-free seeding on every shipped ``mdh synth`` scenario, end to end (issue 15).

For each scenario in ``synthetic/scenarios/`` the whole sequence is rendered (``mdh synth``, cached
under ``--workdir``), then:

1. a copy of the case loses its generated ``seeds.csv`` and every per-target kind, polarity and
   radius (``[tracking] target_kind/polarity/target_radius_px`` and ``[tracking.targets.*]``);
2. ``mdh seed`` runs on the copy with no hints;
3. every target visible in the seed frame (a row of ``truth/tracks.csv``) is checked: seeded within
   :data:`SEED_TOLERANCE_PX` of its true projection under the right id, seeded too far, missing; a
   seeded target that is not in the truth rows counts as wrong unless it lies within the tolerance
   of its exact projection (the truth leaves out targets it considers hidden);
4. ``mdh run`` runs on both cases (generated seeds and mdh's own) and the minimum distance of every
   (body, object) pair is compared (the issue asks for the same minima within
   :data:`MINIMUM_TOLERANCE_MM`);
5. with ``--decompose`` also on a third case, the generated seeds with mdh's own kinds and radii
   (``<scenario>_mix``): own minus mix is what the seeds (which targets, from which frame) change,
   mix minus generated what the radii change;
6. with ``--perturb-radii 0.98,1.02`` also on the generated case with every ``target_radius_px``
   multiplied by each factor (``<scenario>_r0.98``, ...): how far the minima move when nothing but
   the radii the tracker starts from changes by that much (the sensitivity the 0.02 mm comparison
   runs into);
7. every minimum is also compared with the truth's (``truth/distances.csv``): the accuracy of the
   generated and of the hint-free case (last table).

Usage::

    .venv/bin/python scripts/study_seed_hintfree.py [--scenarios default,wand] [--workdir DIR] [--force] [--decompose]
        [--perturb-radii 0.98,1.02]

Prints a Markdown table (the one in docs/seeding.md, "without hints, Blender") and writes
``seed_hintfree.json`` into the work folder. Rendering the six older scenarios takes about 5-8
minutes on the 2-core machine, the three hard ones (crash_hard, onboard_hard, far_side: interior,
airbag, motion blur, 12-bit noise) several times that; seeding and the two runs per scenario take
2-8 minutes each on a loaded machine. A scenario folder that already holds ``case.toml`` and
``truth/tracks.csv`` is reused (copy earlier renders in rather than render again).

The generated ``seeds.csv`` seeds every target at its first truth row, so a target that comes into
view later (a head target turning towards the camera) has a later seed row; ``mdh seed`` seeds one
frame, and such a target is then tracked only if the tracker acquires it from the geometry
(``mdh_core.track.acquire``). The minima comparison includes that difference.
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout without install

from mdh_core.geometry.camera import project_points  # noqa: E402
from mdh_core.geometry.transforms import apply_transform, invert_transform  # noqa: E402
from mdh_core.io.case import load_case  # noqa: E402
from mdh_core.io.tables import read_camera_poses, read_distances, read_poses, read_tracks  # noqa: E402

#: A seed within this distance of the target's true projection is right, px (the issue's figure).
SEED_TOLERANCE_PX = 0.5
#: mdh's own seeds must give the same minimum distances as the generated ones within this, mm.
MINIMUM_TOLERANCE_MM = 0.02
DEFAULT_WORKDIR = Path("/tmp/mdh_seed_study")
SCENARIO_DIR = Path(__file__).resolve().parents[1] / "synthetic" / "scenarios"

#: Lines of a generated case.toml that give away what the seeding must find itself.
_GIVEAWAY = re.compile(r"^\s*(seeds|target_kind|polarity|target_radius_px)\s*=")
_TARGET_TABLE = re.compile(r"^\s*\[tracking\.targets\.")


def strip_case_text(text):
    """The case text without seeds, kinds, polarities and radii (the ``[tracking.targets.*]`` tables).

    Parameters
    ----------
    text : str
        A generated ``case.toml``.

    Returns
    -------
    str
    """
    out, in_target_table = [], False
    for line in text.splitlines():
        if line.lstrip().startswith("["):
            in_target_table = bool(_TARGET_TABLE.match(line))
            if in_target_table:
                continue
        if in_target_table or _GIVEAWAY.match(line):
            continue
        out.append(line)
    return "\n".join(out) + "\n"


def render(name, workdir, force):
    """Render scenario ``name`` into ``workdir/name`` (reused when its truth exists)."""
    from synthetic import synth_command

    d = workdir / name
    if force or not (d / "truth" / "tracks.csv").exists() or not (d / "case.toml").exists():
        shutil.rmtree(d, ignore_errors=True)
        t = time.perf_counter()
        synth_command(SCENARIO_DIR / f"{name}.toml", d)
        print(f"{name}: rendered in {time.perf_counter() - t:.0f} s", flush=True)
    return d


def hint_free_copy(src):
    """Copy case folder ``src`` to ``src_hf`` without its seeds and target shapes; the new case path."""
    dst = src.parent / f"{src.name}_hf"
    shutil.rmtree(dst, ignore_errors=True)
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns("run", "run_*", "seeds.csv", "seed_report.json",
                                                             "seeds_*.png"))
    case_path = dst / "case.toml"
    case_path.write_text(strip_case_text(case_path.read_text(encoding="utf-8")), encoding="utf-8")
    return case_path


def mixed_copy(src, case_hf):
    """Case folder ``src_mix``: the hint-free case (own kinds and radii) with the generated seeds."""
    dst = src.parent / f"{src.name}_mix"
    shutil.rmtree(dst, ignore_errors=True)
    shutil.copytree(case_hf.parent, dst, ignore=shutil.ignore_patterns("run", "run_*", "seeds_*.png"))
    shutil.copyfile(src / "seeds.csv", dst / "seeds.csv")
    return dst / "case.toml"


_RADIUS_LINE = re.compile(r"^(\s*target_radius_px\s*=\s*)([0-9.eE+-]+)", re.MULTILINE)


def perturbed_copy(src, factor):
    """Case folder ``src_r<factor>``: the generated case with every ``target_radius_px`` times ``factor``."""
    dst = src.parent / f"{src.name}_r{factor:g}"
    shutil.rmtree(dst, ignore_errors=True)
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns("run", "run_*", "seeds_*.png"))
    case_path = dst / "case.toml"
    text = case_path.read_text(encoding="utf-8")
    case_path.write_text(_RADIUS_LINE.sub(lambda m: f"{m.group(1)}{float(m.group(2)) * factor:.4f}", text),
                         encoding="utf-8")
    return case_path


def score_seeds(case_dir, frame=0):
    """Compare ``case_dir/seeds.csv`` with the truth of ``frame``, per camera.

    Returns
    -------
    dict camera -> dict with ``visible``, ``right``, ``off`` (list of (target, px)), ``missing``,
    ``wrong`` (targets seeded under an id whose true projection is farther than the tolerance).
    """
    case = load_case(case_dir / "case.toml")
    truth = read_tracks(case_dir / "truth" / "tracks.csv")
    seeds = read_tracks(case.tracking.seeds)
    cams_T = read_camera_poses(case_dir / "truth" / "cameras.csv")
    poses = read_poses(case_dir / "truth" / "poses.csv") if (case_dir / "truth" / "poses.csv").exists() else {}
    out = {}
    for cam_id, spec in case.cameras.items():
        m = (truth.frame == frame) & (truth.camera == cam_id)
        ref = dict(zip(truth.target[m], truth.uv_px[m]))
        s = (seeds.camera == cam_id) & (seeds.frame == frame)
        got = dict(zip(seeds.target[s], seeds.uv_px[s]))
        # exact projections of every target (also those the truth rows leave out)
        cal = spec.calibration
        i_cam = int(np.flatnonzero(cams_T[cam_id].frame == frame)[0])
        T_cam_from_car = invert_transform(cams_T[cam_id].T_car_from_body[i_cam])
        proj = dict(zip(case.car_targets.ids, project_points(
            apply_transform(T_cam_from_car, np.asarray(case.car_targets.xyz_mm, dtype=float)), cal.K, cal.dist)))
        for name, body in case.bodies.items():
            if name not in poses or not np.any(poses[name].frame == frame):
                continue
            T_car_from_body = poses[name].T_car_from_body[int(np.flatnonzero(poses[name].frame == frame)[0])]
            pts_cam = apply_transform(T_cam_from_car @ T_car_from_body, np.asarray(body.targets.xyz_mm, dtype=float))
            proj.update(zip(body.targets.ids, project_points(pts_cam, cal.K, cal.dist)))
        err = {t: float(np.hypot(*(got[t] - (ref[t] if t in ref else proj.get(t, (np.inf, np.inf))))))
               for t in got}
        out[cam_id] = {
            "visible": len(ref),
            "right": sum(1 for t in ref if t in got and err[t] < SEED_TOLERANCE_PX),
            "off": [(t, round(err[t], 3)) for t in ref if t in got and err[t] >= SEED_TOLERANCE_PX],
            "missing": [t for t in ref if t not in got],
            "wrong": [t for t in got if err[t] >= SEED_TOLERANCE_PX],
            "extra_ok": [t for t in got if t not in ref and err[t] < SEED_TOLERANCE_PX],
        }
    return out


def minima(run_dir):
    """(body, object) -> minimum distance, mm, from ``run_dir/distances.csv`` (empty without objects)."""
    p = run_dir / "distances.csv"
    if not p.exists():
        return {}
    rows = read_distances(p)
    out = {}
    for key in sorted(set(zip(rows.body, rows.object))):
        m = (rows.body == key[0]) & (rows.object == key[1])
        out[f"{key[0]}-{key[1]}"] = float(np.min(rows.distance_mm[m]))
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", default=",".join(sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))))
    ap.add_argument("--workdir", type=Path, default=DEFAULT_WORKDIR)
    ap.add_argument("--force", action="store_true", help="re-render the scenarios")
    ap.add_argument("--no-run", action="store_true", help="seed only, no mdh run comparison")
    ap.add_argument("--decompose", action="store_true",
                    help="also run the generated seeds with mdh's own radii (seeds vs radii effect)")
    ap.add_argument("--perturb-radii", default="",
                    help="comma-separated factors: also run the generated case with its radii times each")
    args = ap.parse_args()
    from mdh_core.errors import MdhError
    from mdh_core.pipeline.run import run_case
    from mdh_core.track.seed_outputs import seed_command

    args.workdir.mkdir(parents=True, exist_ok=True)
    results = {}
    for name in args.scenarios.split(","):
        src = render(name, args.workdir, args.force)
        case_hf = hint_free_copy(src)
        t = time.perf_counter()
        try:
            run = seed_command(case_hf)
            seed_s = time.perf_counter() - t
            notes = {c.camera: c.not_identified for c in run.cameras if c.not_identified}
        except MdhError as e:
            print(f"{name}: mdh seed failed: {e}", flush=True)
            results[name] = {"error": str(e)}
            continue
        score = score_seeds(case_hf.parent)
        r = {"seed_s": seed_s, "cameras": score, "not_identified": notes}
        if not args.no_run and load_case(src / "case.toml").objects:    # calibration scenes: nothing to measure
            mins = {}
            cases = [("generated", src / "case.toml"), ("own", case_hf)]
            if args.decompose:
                cases.append(("mix", mixed_copy(src, case_hf)))
            factors = [float(f) for f in args.perturb_radii.split(",") if f.strip()]
            cases += [(f"radii_x{f:g}", perturbed_copy(src, f)) for f in factors]
            for label, case_path in cases:
                out = case_path.parent / "run"
                run_case(case_path, out, pictures=False)
                mins[label] = minima(out)
            r["minima_generated_mm"], r["minima_own_mm"] = mins["generated"], mins["own"]
            r["max_minimum_difference_mm"] = max(
                (abs(mins["generated"][k] - mins["own"].get(k, np.inf)) for k in mins["generated"]), default=0.0)
            if "mix" in mins:
                r["minima_generated_seeds_own_radii_mm"] = mins["mix"]
            for label in mins:
                if label.startswith("radii_x"):
                    r[f"minima_generated_{label}_mm"] = mins[label]
            truth = src / "truth" / "distances.csv"
            if truth.exists():
                r["minima_truth_mm"] = minima(truth.parent)
        results[name] = r
        print(f"{name}: {json.dumps(r)}", flush=True)
    (args.workdir / "seed_hintfree.json").write_text(json.dumps(results, indent=2) + "\n", encoding="utf-8")

    print("\n| scenario | camera | visible | seeded within 0.5 px | wrong id | missing | seeding s | "
          "max minimum difference mm |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    tot_v = tot_r = tot_w = 0
    for name, r in results.items():
        if "error" in r:
            print(f"| {name} | - | - | - | - | - | - | seed failed: {r['error']} |")
            continue
        for i, (cam, s) in enumerate(r["cameras"].items()):
            dmin = r.get("max_minimum_difference_mm")
            dtxt = "-" if dmin is None or not r.get("minima_generated_mm") else f"{dmin:.4f}"
            print(f"| {name} | {cam} | {s['visible']} | {s['right']} | {len(s['wrong'])} | "
                  f"{' '.join(s['missing']) or '-'} | {r['seed_s']:.1f} | {dtxt if i == 0 else ''} |")
            tot_v, tot_r, tot_w = tot_v + s["visible"], tot_r + s["right"], tot_w + len(s["wrong"])
    if tot_v:
        print(f"\nall: {tot_r} of {tot_v} visible targets seeded within {SEED_TOLERANCE_PX} px "
              f"({100.0 * tot_r / tot_v:.1f} %), {tot_w} wrong ids")
    print("\n| scenario | minimum, own minus generated, mm | seeds: own minus mix | radii: mix minus generated |")
    print("| --- | --- | --- | --- |")
    for name, r in results.items():
        g, o, m = r.get("minima_generated_mm"), r.get("minima_own_mm") or {}, r.get("minima_generated_seeds_own_radii_mm")
        if not g:
            continue
        for k in g:
            part = k.split("-", 1)[1]
            d_own = f"{o[k] - g[k]:+.4f}" if k in o else "-"
            d_seed = f"{o[k] - m[k]:+.4f}" if m and k in o and k in m else "-"
            d_rad = f"{m[k] - g[k]:+.4f}" if m and k in m else "-"
            print(f"| {name} {part} | {d_own} | {d_seed} | {d_rad} |")
    perturbed = sorted({k for r in results.values() for k in r if k.startswith("minima_generated_radii_x")})
    if perturbed:
        labels = [k[len("minima_generated_radii_"):-len("_mm")] for k in perturbed]
        print("\n| scenario | part | own minus generated, mm | " +
              " | ".join(f"radii {lab} minus generated, mm" for lab in labels) + " |")
        print("| --- | --- | --- | " + " | ".join("---" for _ in labels) + " |")
        for name, r in results.items():
            g, o = r.get("minima_generated_mm"), r.get("minima_own_mm") or {}
            for k in g or {}:
                cells = [f"{r[p][k] - g[k]:+.4f}" if k in r.get(p, {}) else "-" for p in perturbed]
                d_own = f"{o[k] - g[k]:+.4f}" if k in o else "-"
                print(f"| {name} | {k.split('-', 1)[1]} | {d_own} | " + " | ".join(cells) + " |")
    print("\n| scenario | parts | generated: mean / max abs(minimum - truth), mm | hint-free: mean / max, mm | "
          "hint-free within 0.02 mm of generated |")
    print("| --- | --- | --- | --- | --- |")
    e_all_g, e_all_o, n_all, ok_all = [], [], 0, 0
    for name, r in results.items():
        g, o, t = r.get("minima_generated_mm"), r.get("minima_own_mm") or {}, r.get("minima_truth_mm") or {}
        keys = [k for k in (g or {}) if k in t and k in o]
        if not keys:
            continue
        e_g = [abs(g[k] - t[k]) for k in keys]
        e_o = [abs(o[k] - t[k]) for k in keys]
        ok = sum(abs(o[k] - g[k]) <= MINIMUM_TOLERANCE_MM for k in keys)
        e_all_g, e_all_o, n_all, ok_all = e_all_g + e_g, e_all_o + e_o, n_all + len(keys), ok_all + ok
        print(f"| {name} | {len(keys)} | {np.mean(e_g):.3f} / {max(e_g):.3f} | {np.mean(e_o):.3f} / {max(e_o):.3f} | "
              f"{ok} of {len(keys)} |")
    if n_all:
        print(f"| all | {n_all} | {np.mean(e_all_g):.3f} / {max(e_all_g):.3f} | "
              f"{np.mean(e_all_o):.3f} / {max(e_all_o):.3f} | {ok_all} of {n_all} |")


if __name__ == "__main__":
    main()
