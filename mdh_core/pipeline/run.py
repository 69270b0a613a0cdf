"""``mdh run``: the whole case, track -> solve -> distance -> pictures, with ``summary.json``."""

import json
import time
from pathlib import Path

import numpy as np

from mdh_core.errors import MdhError


def distance_sigma_mm(cov_6x6, T_car_from_body, p_body_car, p_obj_car):
    """1-sigma of a minimum distance from the body pose covariance (first order).

    The distance changes with the body perturbation ``(w, v)`` (rotation about the body origin,
    origin displacement, both in ``car``) by ``n . (w x (p - t) + v)``, ``n`` the unit vector
    from the object's closest point to the body's, ``p`` the body's closest point, ``t`` the body
    origin: ``g = [ (p - t) x n, n ]``, ``sigma^2 = g^T C g``.

    Parameters
    ----------
    cov_6x6 : ndarray (6, 6)
    T_car_from_body : ndarray (4, 4)
    p_body_car, p_obj_car : ndarray (3,)

    Returns
    -------
    float (mm), NaN when the points coincide or the covariance is unknown
    """
    d = np.asarray(p_body_car, float) - np.asarray(p_obj_car, float)
    L = np.linalg.norm(d)
    if L < 1e-9 or not np.all(np.isfinite(cov_6x6)):
        return float("nan")
    n = d / L
    g = np.concatenate([np.cross(np.asarray(p_body_car, float) - T_car_from_body[:3, 3], n), n])
    return float(np.sqrt(max(g @ cov_6x6 @ g, 0.0)))


def tracking_summary(tracks, seeds, n_frames_by_camera):
    """Per camera: rows, mean quality, targets seeded, target-frames lost after their seed."""
    out = {}
    for cam in sorted(set(seeds.camera)):
        m = tracks.camera == cam
        ms = seeds.camera == cam
        n = n_frames_by_camera.get(cam)
        lost = 0
        for t, f0 in zip(seeds.target[ms], seeds.frame[ms]):
            seen = np.count_nonzero(m & (tracks.target == t))
            if n is not None:
                lost += max(0, int(n - f0) - seen)
        q = tracks.quality[m]
        out[cam] = {"rows": int(m.sum()), "targets_seeded": int(ms.sum()),
                    "mean_quality": float(np.nanmean(q)) if m.any() else None,
                    "lost_target_frames": int(lost)}
    return out


def run_case(case_path, out_dir, cfc=None, smooth=False, progress=None, pictures=True, log=print,
             isomme_test=None):
    """Run every stage of a case and write all outputs into ``out_dir``.

    Returns
    -------
    summary : dict (also written as ``summary.json``)
    """
    from mdh_core.io.case import load_case
    from mdh_core.distance.engine import distance_command
    from mdh_core.solve.solver import solve_case, write_solve_outputs
    from mdh_core.io.tables import atomic_write, read_tracks, write_tracks
    from mdh_core.track.stage import track_case
    from mdh_core.io.video import open_video

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    timings = {}
    case = load_case(case_path, need_videos=True, need_meshes=True)

    t0 = time.perf_counter()
    log("1/4 tracking targets")
    tracks = track_case(case, progress=progress)
    write_tracks(out / "tracks.csv", tracks)
    timings["track_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    log("2/4 solving camera orientations and head poses")
    tracks = read_tracks(out / "tracks.csv", cameras=list(case.cameras), targets=case.all_target_ids())
    res = solve_case(case, tracks, smooth=smooth, progress=progress)
    write_solve_outputs(out, res, cfc)
    timings["solve_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    log("3/4 minimum distances")
    rows = distance_command(case_path, out / "poses.csv", out, cfc=cfc)
    timings["distance_s"] = time.perf_counter() - t0

    summary = {"case": str(case.path), "fps": case.fps, "objects": {}, "cameras": {}, "bodies": {}}
    pose_by_body = {b.name: b for b in res.bodies}
    for key in dict.fromkeys(zip(rows.body, rows.object)):
        body, obj = key
        m = (rows.body == body) & (rows.object == obj)
        i = int(np.argmin(np.where(m, rows.distance_mm, np.inf)))
        pb = pose_by_body[body]
        fi = int(np.flatnonzero(pb.frame == rows.frame[i])[0])
        cov = res.covariances[body][fi]
        summary["objects"][obj] = {
            "body": body, "min_distance_mm": float(rows.distance_mm[i]), "frame": int(rows.frame[i]),
            "time_ms": float(rows.time_ms[i]), "body_point_car_mm": rows.body_xyz_mm[i].tolist(),
            "object_point_car_mm": rows.object_xyz_mm[i].tolist(),
            "sigma_mm": distance_sigma_mm(cov, pb.T_car_from_body[fi], rows.body_xyz_mm[i], rows.object_xyz_mm[i]),
        }
    seeds = read_tracks(case.tracking.seeds)
    n_frames = {}
    for c, spec in case.cameras.items():
        with open_video(spec.video) as r:
            n_frames[c] = len(r)
    summary["cameras"] = tracking_summary(tracks, seeds, n_frames)
    for b in res.bodies:
        summary["bodies"][b.name] = {"frames_solved": int(len(b)),
                                     "median_rms_px": float(np.nanmedian(b.extra["rms_px"])) if len(b) else None,
                                     "median_sigma_mm": float(np.nanmedian(b.extra["sigma_mm"])) if len(b) else None}
    # head kinematics from film (CFC 180 unless another class is asked for)
    from mdh_core.crashlab.kinematics import kinematics_table, write_kinematics_csv
    from mdh_core.crashlab.cfc import filtered_name
    kin_cfc = 180.0 if cfc is None else cfc
    tables = []
    for b in res.bodies:
        if len(b) >= 8:
            try:
                tables.append(kinematics_table(b.T_car_from_body, b.time_ms, b.frame, cfc=kin_cfc, body=b.name))
            except MdhError as exc:
                log(f"kinematics of {b.name} skipped: {exc}")
    if tables:
        merged = {k: np.concatenate([t[k] for t in tables]) for k in tables[0]}
        write_kinematics_csv(out / filtered_name("kinematics.csv", kin_cfc), merged)
        summary["kinematics"] = filtered_name("kinematics.csv", kin_cfc)
        if isomme_test:
            from mdh_core.crashlab.isomme import distance_channels, export_isomme, kinematics_channels
            chans = kinematics_channels(tables[0]) + distance_channels(rows, case.fps, case.first_frame_time_ms)
            export_isomme(out / "isomme", isomme_test, chans)
            summary["isomme"] = str(out / "isomme" / isomme_test)
    summary["outlier_observations"] = res.n_outliers
    summary["warnings"] = res.warnings

    if pictures:
        from mdh_core.show.pictures import write_animation, write_overlay
        t0 = time.perf_counter()
        log("4/4 pictures: animation.gif, overlay.mp4")
        body = next(iter(case.bodies))
        from mdh_core.io.tables import read_camera_poses, read_distances, read_poses
        poses = read_poses(out / "poses.csv")
        if body in poses and len(poses[body]):
            write_animation(case, body, poses[body], read_distances(out / "distances.csv"),
                            out / "animation.gif", progress=progress)
            write_overlay(case, body, poses[body], read_camera_poses(out / "cameras.csv"),
                          read_distances(out / "distances.csv"), out / "overlay.mp4", progress=progress)
        timings["pictures_s"] = time.perf_counter() - t0
    summary["timings_s"] = timings
    with atomic_write(out / "summary.json") as f:
        json.dump(summary, f, indent=2)
    return summary


def format_summary(summary, out_dir):
    """The one-screen summary printed at the end of ``mdh run``."""
    lines = ["", "minimum distance per object"]
    for obj, v in summary["objects"].items():
        lines.append(f"  {obj:<22}{v['min_distance_mm']:8.2f} mm +- {v['sigma_mm']:.2f} (1 sigma) "
                     f"at {v['time_ms']:.1f} ms (frame {v['frame']})")
    lines.append("tracking per camera")
    for cam, v in summary["cameras"].items():
        q = "-" if v["mean_quality"] is None else f"{v['mean_quality']:.3f}"
        lines.append(f"  {cam:<22}{v['rows']:7d} rows, {v['targets_seeded']} targets, mean quality {q}, "
                     f"{v['lost_target_frames']} target-frames lost")
    for b, v in summary["bodies"].items():
        lines.append(f"body {b}: {v['frames_solved']} frames solved, median rms {v['median_rms_px']:.3f} px, "
                     f"median sigma {v['median_sigma_mm']:.3f} mm")
    for w in summary.get("warnings", []):
        lines.append(f"warning: {w}")
    t = summary["timings_s"]
    lines.append("time: " + ", ".join(f"{k[:-2]} {v:.1f} s" for k, v in t.items()))
    lines.append(f"outputs in {out_dir}/: tracks.csv poses.csv cameras.csv distances.csv min_distance.png "
                 f"animation.gif overlay.mp4 {summary.get('kinematics', '')} summary.json")
    return "\n".join(lines)


__all__ = ["run_case", "format_summary", "distance_sigma_mm", "MdhError"]
