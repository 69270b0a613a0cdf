"""``summary.json`` of a run: minima per object with their 1-sigma, tracking and solve figures.

One writer for ``mdh run`` and ``mdh batch run`` (also ``--from-tracks``), and the one-screen
text ``mdh run`` prints.
"""

import numpy as np

#: Two-sided 95 % quantile of the normal distribution: ``interval_mm`` is ``min +- Z_95 sigma``.
Z_95 = 1.959963984540054
INTERVAL_LEVEL = 0.95


def distance_sigma_mm(cov_6x6, T_car_from_body, p_body_car, p_obj_car):
    """1-sigma of a minimum distance from the body pose covariance (first order).

    The distance changes with the body perturbation ``(w, v)`` (rotation about the body origin,
    origin displacement, both in ``car``) by ``n . (w x (p - t) + v)``, ``n`` the unit vector
    from the object's closest point to the body's, ``p`` the body's closest point, ``t`` the body
    origin: ``g = [ (p - t) x n, n ]``, ``sigma^2 = g^T C g``.

    Parameters
    ----------
    cov_6x6 : ndarray (6, 6)
        Pose covariance, rotation (rad^2) then translation (mm^2), in ``car``.
    T_car_from_body : ndarray (4, 4)
    p_body_car, p_obj_car : ndarray (3,)
        The closest points in ``car``, mm.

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


def objects_summary(rows, solution):
    """Per object: minimum distance, its frame and time, closest points and 1-sigma.

    The minimum is over the measured frames (pose ``ok`` or ``suspect``); ``rejected`` frames never
    count and a ``filled`` frame never gives it while a measured one exists
    (:mod:`mdh_core.distance.minima`).

    Parameters
    ----------
    rows : mdh_core.io.tables.DistanceRows
    solution : mdh_core.solve.solver.SolveResult
        Its ``bodies`` (poses) and ``covariances`` give the 1-sigma.

    Returns
    -------
    dict object -> dict (``body``, ``min_distance_mm``, ``frame``, ``time_ms``, ``status``,
    ``body_point_car_mm``, ``object_point_car_mm``, ``sigma_mm``, ``interval_mm``, ``interval_level``,
    ``filled_min``)
        ``status`` is the pose status of the minimum's frame (``filled`` only when the series has
        no measured frame). ``sigma_mm`` is the first-order 1-sigma of the minimum from the pose
        covariance of its frame (:func:`distance_sigma_mm`); ``interval_mm`` ``[lo, hi]`` =
        ``min +- Z_95 sigma`` (95 %, normal errors), None when the sigma is unknown.
        ``filled_min`` is ``{"min_distance_mm", "frame", "time_ms"}`` of a filled frame lower than
        the minimum (not measured: reported beside it), else None. ``ok_min``, when the minimum's
        frame is ``suspect``: the same of the minimum over the ``ok`` frames alone (None when there
        is none), so that a minimum resting on a doubtful pose shows what the trusted frames give.
    """
    from mdh_core.distance.minima import series_minimum
    from mdh_core.io.tables import status_of

    out = {}
    pose_by_body = {b.name: b for b in solution.bodies}
    status = status_of(rows)
    for body, obj in dict.fromkeys(zip(rows.body, rows.object)):
        idx = np.flatnonzero((rows.body == body) & (rows.object == obj))
        k, k_filled = series_minimum(rows.distance_mm[idx], status[idx])
        if k is None:
            continue
        i = int(idx[k])
        pb = pose_by_body[body]
        fi = int(np.flatnonzero(pb.frame == rows.frame[i])[0])
        d_mm = float(rows.distance_mm[i])
        sigma = distance_sigma_mm(solution.covariances[body][fi], pb.T_car_from_body[fi],
                                  rows.body_xyz_mm[i], rows.object_xyz_mm[i])
        ok_min = None
        if status[i] == "suspect":
            st_ok = np.where(status[idx] == "ok", "ok", "rejected")
            k_ok, _ = series_minimum(rows.distance_mm[idx], st_ok)
            if k_ok is not None:
                j = int(idx[k_ok])
                ok_min = {"min_distance_mm": float(rows.distance_mm[j]), "frame": int(rows.frame[j]),
                          "time_ms": float(rows.time_ms[j])}
        filled_min = None
        if k_filled is not None:
            j = int(idx[k_filled])
            filled_min = {"min_distance_mm": float(rows.distance_mm[j]), "frame": int(rows.frame[j]),
                          "time_ms": float(rows.time_ms[j])}
        out[obj] = {
            "body": body, "min_distance_mm": d_mm, "frame": int(rows.frame[i]),
            "time_ms": float(rows.time_ms[i]), "status": str(status[i]),
            "body_point_car_mm": rows.body_xyz_mm[i].tolist(),
            "object_point_car_mm": rows.object_xyz_mm[i].tolist(),
            "sigma_mm": sigma,
            "interval_mm": [d_mm - Z_95 * sigma, d_mm + Z_95 * sigma] if np.isfinite(sigma) else None,
            "interval_level": INTERVAL_LEVEL,
            "filled_min": filled_min,
            "ok_min": ok_min,
        }
    return out


def bodies_summary(solution):
    """Per body: frames solved, median reprojection RMS (px) and median position sigma (mm), and
    the frames whose ``status`` is not ``ok`` (``suspect_frames``, ``rejected_frames``,
    ``filled_frames``)."""
    from mdh_core.io.tables import status_of

    out = {}
    for b in solution.bodies:
        st = status_of(b)
        measured = st != "filled"
        out[b.name] = {"frames_solved": int(measured.sum()),
                       "median_rms_px": float(np.nanmedian(b.extra["rms_px"][measured])) if measured.any() else None,
                       "median_sigma_mm": float(np.nanmedian(b.extra["sigma_mm"][measured])) if measured.any() else None}
        for which in ("suspect", "rejected", "filled"):
            out[b.name][f"{which}_frames"] = [int(f) for f in b.frame[st == which]]
    return out


def format_integrity(bodies):
    """Lines naming each body's flagged frames (from :func:`bodies_summary`), none when all are ok."""
    lines = []
    for name, v in bodies.items():
        for which in ("suspect", "rejected", "filled"):
            fr = v.get(f"{which}_frames") or []
            if fr:
                shown = ", ".join(map(str, fr[:12])) + (f", ... ({len(fr)} in all)" if len(fr) > 12 else "")
                lines.append(f"body {name}: {len(fr)} {which} frame(s): {shown}")
    return lines


def tracking_summary(tracks, seeds, n_frames_by_camera):
    """Per camera: rows, mean quality, targets seeded, target-frames lost after their seed.

    Parameters
    ----------
    tracks, seeds : mdh_core.io.tables.Tracks
    n_frames_by_camera : dict camera -> int
        Frames of each camera's video.
    """
    out = {}
    for cam in sorted(set(seeds.camera)):
        m = tracks.camera == cam
        ms = seeds.camera == cam
        n = n_frames_by_camera.get(cam)
        lost = 0
        first = {}                     # target -> its first seed frame (later rows re-seed it)
        for t, f0 in zip(seeds.target[ms], seeds.frame[ms]):
            first[t] = min(int(f0), first.get(t, int(f0)))
        for t, f0 in first.items():
            seen = np.count_nonzero(m & (tracks.target == t))
            if n is not None:
                lost += max(0, int(n - f0) - seen)
        q = tracks.quality[m]
        out[cam] = {"rows": int(m.sum()), "targets_seeded": len(first),
                    "mean_quality": float(np.nanmean(q)) if m.any() else None,
                    "lost_target_frames": int(lost)}
    return out


def given_tracks_summary(tracks):
    """Per camera, for tracks given rather than tracked (``--from-tracks``): the targets in the
    tracks count as seeded; without the video the target-frames lost are unknown (None)."""
    out = {}
    for cam in sorted(set(tracks.camera)):
        m = tracks.camera == cam
        q = tracks.quality[m]
        out[cam] = {"rows": int(m.sum()), "targets_seeded": int(len(set(tracks.target[m]))),
                    "mean_quality": float(np.nanmean(q)) if np.isfinite(q).any() else None,
                    "lost_target_frames": None}
    return out


def format_tracking(seeded_case, n_rows, track_s, total_s):
    """The line ``mdh track`` and ``mdh run`` print after tracking.

    Parameters
    ----------
    seeded_case : mdh_core.track.stage.SeededCase
    n_rows : int
        Rows of the tracks table.
    track_s, total_s : float
        Seconds spent tracking (decoding included), and in all (with loading and seeding).
    """
    return (f"tracked {seeded_case.n_targets} targets in {len(seeded_case.jobs)} camera(s) with "
            f"{seeded_case.algorithm}: {n_rows} rows in {track_s:.2f} s "
            f"({n_rows / max(track_s, 1e-9):.0f} measurements/s incl. decoding; {total_s:.2f} s in all)")


def format_summary(summary, out_dir):
    """The one-screen summary printed at the end of ``mdh run``."""
    lines = ["", "minimum distance per object"]
    for obj, v in summary["objects"].items():
        iv = v.get("interval_mm")
        ci = f", 95 % [{iv[0]:.2f}, {iv[1]:.2f}]" if iv else ""
        lines.append(f"  {obj:<22}{v['min_distance_mm']:8.2f} mm +- {v['sigma_mm']:.2f} (1 sigma{ci}) "
                     f"at {v['time_ms']:.1f} ms (frame {v['frame']}"
                     + (", a filled frame: not measured)" if v.get("status") == "filled" else
                        ", a suspect pose)" if v.get("status") == "suspect" else ")"))
        om = v.get("ok_min")
        if om:
            lines.append(f"  {'':<22}over the ok frames alone: {om['min_distance_mm']:.2f} mm "
                         f"at {om['time_ms']:.1f} ms (frame {om['frame']})")
        fm = v.get("filled_min")
        if fm:
            lines.append(f"  {'':<22}a filled (not measured) frame is lower: {fm['min_distance_mm']:.2f} mm "
                         f"at {fm['time_ms']:.1f} ms (frame {fm['frame']})")
    lines.append("tracking per camera")
    for cam, v in summary["cameras"].items():
        q = "-" if v["mean_quality"] is None else f"{v['mean_quality']:.3f}"
        sh = v.get("shutter_fraction") or {}
        auto = ""
        if sh.get("setting") == "auto":
            val = sh.get("value")
            auto = (", shutter_fraction auto: not estimated (no blur model)" if val is None else
                    f", shutter_fraction auto: {val:.2f}" if not isinstance(val, list) else
                    ", shutter_fraction auto: " + "/".join("-" if x is None else f"{x:.2f}" for x in val))
        lines.append(f"  {cam:<22}{v['rows']:7d} rows, {v['targets_seeded']} targets, mean quality {q}, "
                     f"{v['lost_target_frames']} target-frames lost{auto}")
    for b, v in summary["bodies"].items():
        lines.append(f"body {b}: {v['frames_solved']} frames solved, median rms {v['median_rms_px']:.3f} px, "
                     f"median sigma {v['median_sigma_mm']:.3f} mm")
    lines += format_integrity(summary["bodies"])
    if summary.get("corrections"):
        from mdh_core.io.corrections import format_corrections
        lines.append(format_corrections(summary["corrections"]))
    for w in summary.get("warnings", []):
        lines.append(f"warning: {w}")
    t = summary["timings_s"]
    lines.append("time: " + ", ".join(f"{k[:-2]} {v:.1f} s" for k, v in t.items()))
    lines.append(f"outputs in {out_dir}/: tracks.csv poses.csv cameras.csv distances.csv min_distance.png "
                 f"tracking_qc.csv qc_residuals.png animation.gif overlay.mp4 {summary.get('kinematics', '')} summary.json")
    return "\n".join(lines)
