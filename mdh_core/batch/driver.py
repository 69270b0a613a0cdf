"""The driver of ``mdh batch``: which tasks to run, running them on Ray, the tables and the log.

``batch_run``
    One task per case; each writes ``DIR/<case name>/`` exactly as ``mdh run`` does (or, with
    ``from_tracks``, solve + distance on the case's own ``tracks.csv``), and the driver writes
    ``DIR/summary.csv`` (one row per case and object) and appends to ``DIR/batch.log``.
``batch_synth``
    Expands a sweep, renders each distinct scenario as a task, then analyses and validates every
    point as a task that depends on its render, and writes ``DIR/sweep.csv`` (one row per point
    with its errors).

Tasks whose stamp is current are not run again (:mod:`mdh_core.batch.hashing`); when nothing is
left to do, Ray is not started. Messages go to ``DIR/batch.log`` and to the caller's ``log``.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from mdh_core import __version__
from mdh_core.batch.cluster import (
    DEFAULT_TASK_CPUS,
    DEFAULT_TASK_MEMORY_MB,
    check_resources,
    ray_session,
    remote_task,
    wait_all,
)
from mdh_core.batch.hashing import current_stamp, input_files, inputs_digest, read_stamp, sha256_json
from mdh_core.batch.isolation import one_line_error
from mdh_core.batch.jobs import analyse_point_job, blender_synth_command, render_job, run_case_job
from mdh_core.batch.summary import SUMMARY_COLUMNS, failed_row, summary_rows, sweep_row, write_csv
from mdh_core.batch.sweep import SWEEP_METRIC_COLUMNS, load_sweep
from mdh_core.errors import MdhError, MdhInputError

__all__ = ["batch_run", "batch_synth", "case_name", "BATCH_LOG_NAME"]

#: The driver's log in ``DIR`` (appended, one timestamped line per message).
BATCH_LOG_NAME = "batch.log"


def _batch_logger(out_dir, log):
    """Lines to ``DIR/batch.log`` (appended, timestamped) and to the caller's ``log``."""
    path = Path(out_dir) / BATCH_LOG_NAME

    def blog(msg):
        with open(path, "a", encoding="utf-8") as f:
            f.write(f"{time.strftime('%Y-%m-%d %H:%M:%S')} {msg}\n")
        if log is not None:
            log(msg)

    return blog


def case_name(case_path):
    """``DIR/<name>``: the case's folder name for ``.../NAME/case.toml``, else the file stem."""
    p = Path(case_path)
    if p.is_dir():
        return p.resolve().name
    return p.resolve().parent.name if p.name == "case.toml" else p.stem


def _resolve_case_arg(arg):
    p = Path(arg)
    return p / "case.toml" if p.is_dir() else p


def batch_run(cases, out_dir, address=None, from_tracks=False, tracks_name="tracks.csv", cfc=None,
              smooth=False, pictures=True, num_cpus=None, task_cpus=DEFAULT_TASK_CPUS,
              task_memory_mb=DEFAULT_TASK_MEMORY_MB, retry_failed=False, progress=False, log=None,
              camera_model=None):
    """Analyse many cases in parallel on Ray; write ``DIR/<case>/``, ``summary.csv``, ``batch.log``.

    Parameters
    ----------
    cases : list of path-like
        Case TOML files (or folders holding ``case.toml``).
    out_dir : path-like
    address : str, optional
        Ray cluster (see :func:`~mdh_core.batch.cluster.ray_session`); default ``RAY_ADDRESS`` or local in-process.
    from_tracks : bool
        Solve + distance on each case's existing ``tracks_name`` (beside the case file) instead
        of the whole ``mdh run``.
    cfc : float, optional
        CFC class (Hz) of the filtered extra outputs.
    smooth, pictures : bool
        As ``mdh run`` (``pictures``: animation.gif, overlay.mp4).
    num_cpus : int, optional
        CPUs of the local Ray instance (default the machine's); ignored with a cluster.
    task_cpus, task_memory_mb : float
        Resources declared per task.
    retry_failed : bool
        Also redo cases that failed on bad input with unchanged inputs.
    progress : bool
        Show a progress bar over the batch (stderr; only on a terminal).
    log : callable, optional
        ``log(message)`` for every line of ``batch.log`` (the CLI prints them); None: only the file.
    camera_model : {"per_frame", "smooth"}, optional
        Overrides every case's ``[solve] camera_model`` (which, being in the case file, is in the
        resume key already); part of the resume key.

    Returns
    -------
    dict
        ``rows`` (summary.csv rows), ``ran``, ``reused``, ``failed`` (names), ``results``
        (per case name: the task result), ``seconds``.

    Raises
    ------
    MdhInputError
        No cases, two cases with the same output name, Ray unavailable or resources that no node has.
    """
    t_start = time.perf_counter()
    if not cases:
        raise MdhInputError("mdh batch run: no cases given")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    blog = _batch_logger(out, log)
    stage = "solve" if from_tracks else "run"
    if camera_model is not None:
        from mdh_core.solve.camera_motion import check_camera_model
        check_camera_model(camera_model)
    options = {"stage": stage, "cfc": cfc, "smooth": bool(smooth), "camera_model": camera_model,
               "pictures": bool(pictures),
               "tracks_name": tracks_name if from_tracks else None, "mdh_version": __version__}
    names = {}
    for c in cases:
        path = _resolve_case_arg(c)
        name = case_name(path)
        if name in names:
            raise MdhInputError(f"cases {names[name]} and {path} would both write {out / name}; "
                                f"give them different folder or file names")
        names[name] = path

    rows_by_name, results, todo = {}, {}, []
    n_reused = 0
    for name, path in names.items():
        case_out = out / name
        tracks = (path.parent / tracks_name) if from_tracks else None
        try:
            old = read_stamp(case_out) or {}
            files = input_files(path, extra=[tracks] if tracks is not None and tracks.is_file() else [])
            digest, records = inputs_digest(files, old.get("inputs"))
        except MdhError as exc:
            rows_by_name[name] = [failed_row(name, str(exc))]
            results[name] = {"name": name, "status": "failed", "error": str(exc), "summary": None}
            blog(f"{name}: failed: {exc}")
            continue
        key = sha256_json({"inputs": digest, **options})
        st = current_stamp(case_out, key, retry_failed)
        if st is not None:
            n_reused += 1
            summary = _read_summary(case_out) if st["status"] == "ok" else None
            if st["status"] == "ok" and summary is not None:
                rows_by_name[name] = summary_rows(name, summary, reused=True, seconds=st.get("seconds"))
                results[name] = {"name": name, "status": "ok", "error": None, "summary": summary, "reused": True}
                blog(f"{name}: up to date, skipped")
                continue
            if st["status"] == "failed":
                rows_by_name[name] = [failed_row(name, st.get("error"), reused=True, seconds=st.get("seconds"))]
                results[name] = {"name": name, "status": "failed", "error": st.get("error"), "reused": True}
                blog(f"{name}: failed before with the same inputs, skipped (--retry-failed redoes it): {st.get('error')}")
                continue
            n_reused -= 1
        todo.append({"name": name, "case": str(path), "out": str(case_out), "key": key, "inputs": records,
                     "stage": stage, "tracks": str(tracks) if tracks is not None else None, "cfc": cfc,
                     "smooth": bool(smooth), "camera_model": camera_model, "pictures": bool(pictures),
                     "cpus": task_cpus})

    if todo:
        blog(f"batch: {len(todo)} case(s) to run, {n_reused} up to date")
        with ray_session(address, num_cpus) as ray:
            check_resources(ray, task_cpus, task_memory_mb)
            fn = remote_task(ray, run_case_job, task_cpus, task_memory_mb)
            pending = {fn.remote(job): job for job in todo}

            def done(job, res):
                name = job["name"]
                if isinstance(res, BaseException):
                    res = {"name": name, "status": "failed", "error": f"ray: {one_line_error(res)[:300]}",
                           "summary": None, "seconds": None}
                results[name] = res
                if res["status"] == "ok":
                    rows_by_name[name] = summary_rows(name, res["summary"], seconds=res["seconds"])
                    blog(f"{name}: ok in {res['seconds']:.1f} s")
                else:
                    rows_by_name[name] = [failed_row(name, res["error"], seconds=res.get("seconds"))]
                    blog(f"{name}: failed: {res['error']}")

            wait_all(ray, pending, done, progress, len(todo))
    rows = [r for name in names for r in rows_by_name[name]]
    write_csv(out / "summary.csv", SUMMARY_COLUMNS, rows)
    failed = [n for n in names if results[n]["status"] == "failed"]
    blog(f"batch: {len(names)} case(s): {len(todo)} run, {n_reused} reused, {len(failed)} failed; "
         f"wrote {out / 'summary.csv'}")
    return {"rows": rows, "ran": len(todo), "reused": n_reused, "failed": failed, "results": results,
            "seconds": time.perf_counter() - t_start}


def _read_summary(case_out):
    try:
        return json.loads((Path(case_out) / "summary.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None



def batch_synth(sweep_path, out_dir, address=None, num_cpus=None, task_cpus=DEFAULT_TASK_CPUS,
                task_memory_mb=DEFAULT_TASK_MEMORY_MB, retry_failed=False, progress=False, log=None):
    """Expand a sweep, render every scenario, run and validate every point; write ``sweep.csv``.

    Layout: ``DIR/scenarios/<scenario>/`` (the rendered cases, with ``truth/``),
    ``DIR/points/<point>/`` (``mdh run`` outputs + ``validation.json``), ``DIR/sweep.csv``
    (one row per point: ``point, status, <swept keys>, <SWEEP_METRIC_COLUMNS>, reused, seconds,
    error``), ``DIR/batch.log``. Parameters as :func:`batch_run`.

    Returns
    -------
    dict
        ``rows`` (sweep.csv rows), ``rendered``, ``ran``, ``reused``, ``failed`` (point names).
    """
    sweep = load_sweep(sweep_path)
    if sweep["renderer"] == "blender":
        blender_synth_command()  # fail at once, not once per point
    from mdh_core.crashlab.cfc import parse_cfc

    cfc = parse_cfc(sweep["run"].get("cfc"))
    pictures = bool(sweep["run"].get("pictures", False))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    blog = _batch_logger(out, log)

    renders, rows, todo_points = {}, {}, []
    n_reused = 0
    for p in sweep["points"]:
        sname = p["scenario"]
        if sname not in renders:
            rkey = sha256_json({"renderer": sweep["renderer"], "params": p["params"], "mdh_version": __version__})
            sdir = out / "scenarios" / sname
            st = current_stamp(sdir, rkey, retry_failed)
            renders[sname] = {"job": {"name": sname, "renderer": sweep["renderer"], "params": p["params"],
                                      "out": str(sdir), "key": rkey, "cpus": task_cpus},
                              "done": None if st is None else {"name": sname, "status": st["status"],
                                                               "error": st.get("error"),
                                                               "error_kind": st.get("error_kind")}}
        r = renders[sname]
        video = p["params"].get("video", True) if sweep["renderer"] == "numpy" else True
        stage = "run" if video else "solve"
        pkey = sha256_json({"render": r["job"]["key"], **p["analysis"], "pictures": pictures, "cfc": cfc,
                             "stage": stage, "mdh_version": __version__})
        pdir = out / "points" / p["name"]
        st = current_stamp(pdir, pkey, retry_failed) if r["done"] is not None else None
        if st is not None:
            n_reused += 1
            rows[p["name"]] = sweep_row(p, {"status": st["status"], "error": st.get("error"),
                                             "metrics": st.get("metrics", {}), "seconds": st.get("seconds")},
                                         reused=True)
            blog(f"{p['name']}: up to date, skipped" if st["status"] == "ok" else
                 f"{p['name']}: failed before with the same inputs, skipped: {st.get('error')}")
            continue
        todo_points.append((p, {"name": p["name"], "scenario_dir": r["job"]["out"], "out": str(pdir),
                                "stage": stage, "key": pkey, "pictures": pictures, "cfc": cfc,
                                "cpus": task_cpus, **p["analysis"]}))

    n_render = 0
    if todo_points:
        need = {p["scenario"] for p, _ in todo_points}
        n_render = sum(1 for s in need if renders[s]["done"] is None)
        blog(f"sweep: {len(sweep['points'])} point(s): {n_render} scenario(s) to render, "
             f"{len(todo_points)} point(s) to run, {n_reused} up to date")
        with ray_session(address, num_cpus) as ray:
            check_resources(ray, task_cpus, task_memory_mb)
            f_render = remote_task(ray, render_job, task_cpus, task_memory_mb)
            f_point = remote_task(ray, analyse_point_job, task_cpus, task_memory_mb)
            pending, refs = {}, {}
            for s in sorted(need):
                if renders[s]["done"] is None:
                    ref = f_render.remote(renders[s]["job"])
                    pending[ref] = ("render", s)
                    refs[s] = ref
                else:
                    refs[s] = renders[s]["done"]
            by_name = {p["name"]: p for p, _ in todo_points}
            for p, job in todo_points:
                pending[f_point.remote(refs[p["scenario"]], job)] = ("point", p["name"])

            def done(info, res):
                kind, name = info
                if isinstance(res, BaseException):
                    res = {"name": name, "status": "failed", "error": f"ray: {one_line_error(res)[:300]}",
                           "metrics": {}, "seconds": None}
                if kind == "render":
                    blog(f"scenario {name}: rendered in {res['seconds']:.1f} s" if res["status"] == "ok"
                         else f"scenario {name}: render failed: {res['error']}")
                    return
                rows[name] = sweep_row(by_name[name], res)
                blog(f"{name}: ok in {res['seconds']:.1f} s" if res["status"] == "ok"
                     else f"{name}: failed: {res['error']}")

            wait_all(ray, pending, done, progress, len(pending))
    columns = ("point", "status", *sweep["keys"], *SWEEP_METRIC_COLUMNS, "reused", "seconds", "error")
    ordered = [rows[p["name"]] for p in sweep["points"]]
    write_csv(out / "sweep.csv", columns, ordered)
    failed = [r["point"] for r in ordered if r["status"] == "failed"]
    blog(f"sweep: {len(ordered)} point(s): {len(todo_points)} run ({n_render} rendered), {n_reused} reused, "
         f"{len(failed)} failed; wrote {out / 'sweep.csv'}")
    return {"rows": ordered, "rendered": n_render, "ran": len(todo_points), "reused": n_reused, "failed": failed}

