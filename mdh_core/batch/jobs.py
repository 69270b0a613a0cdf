"""The tasks of ``mdh batch``: one case, one scenario render, one sweep point.

Each runs inside a Ray worker (or is called directly), writes into its own output folder and
returns a small dict; every exception of its work becomes a one-line error
(:func:`~mdh_core.batch.isolation.run_isolated`), and its stamp is written last
(:func:`~mdh_core.batch.hashing.write_stamp`).
"""

from __future__ import annotations

import json
import re
import time
import tomllib
from pathlib import Path

from mdh_core.batch.hashing import CASE_LOG_NAME, write_stamp
from mdh_core.batch.isolation import node_id, run_isolated, start_task
from mdh_core.batch.sweep import sweep_metrics
from mdh_core.io.toml_text import dump_toml
from mdh_core.errors import MdhInputError

__all__ = [
    "run_case_job",
    "render_job",
    "analyse_point_job",
    "case_with_algorithm",
    "blender_synth_command",
]


def _analyse(case_path, out, stage, cfc, smooth, pictures, tracks, log, camera_model=None):
    """``mdh run`` on one case (stage ``run``), or its solve + distance from given tracks (``solve``);
    ``camera_model`` None: the case's ``[solve] camera_model``."""
    from mdh_core.pipeline.run import run_case

    if stage not in ("run", "solve"):
        raise MdhInputError(f"unknown batch stage {stage!r}; use 'run' or 'solve'")
    return run_case(case_path, out, cfc=cfc, smooth=smooth, progress=None, pictures=pictures, log=log,
                    tracks_path=tracks if stage == "solve" else None, camera_model=camera_model)


def run_case_job(job):
    """One case, inside a Ray worker (or called directly).

    Parameters
    ----------
    job : dict
        ``name``, ``case`` (path), ``out`` (folder), ``stage`` ("run" or "solve"), ``tracks``
        (path or None), ``cfc`` (Hz or None), ``smooth``, ``camera_model`` (None: the case's),
        ``pictures``, ``key`` (resume key),
        ``inputs`` (hash records for the stamp), ``cpus``.

    Returns
    -------
    dict
        ``name``, ``status`` ("ok"/"failed"), ``error`` (one line or None), ``error_kind``,
        ``summary`` (the summary.json dict or None), ``seconds``, ``node_id``.
    """
    out, t0 = start_task(job)
    summary, error, kind = run_isolated(out / CASE_LOG_NAME, lambda log: _analyse(
        job["case"], out, job["stage"], job.get("cfc"), job.get("smooth", False), job.get("pictures", True),
        job.get("tracks"), log, job.get("camera_model")))
    res = {"name": job["name"], "status": "failed" if error else "ok", "error": error, "error_kind": kind,
           "summary": summary, "seconds": time.perf_counter() - t0, "node_id": node_id()}
    write_stamp(out, {"key": job["key"], "status": res["status"], "error": error, "error_kind": kind,
                      "inputs": job.get("inputs", {}), "seconds": res["seconds"], "node_id": res["node_id"],
                      "case": str(job["case"])})
    return res


def blender_synth_command():
    """``synthetic.synth.synth_command`` (the Blender renderer).

    Raises
    ------
    MdhInputError
        The ``synthetic`` package or ``bpy`` is not importable (one line, with what to install).
    """
    import importlib.util

    try:
        from synthetic.synth import synth_command
    except ImportError:
        raise MdhInputError("renderer = \"blender\" needs the 'synthetic' package (the Blender renderer) "
                            "importable; it is not installed here (use renderer = \"numpy\")")
    if importlib.util.find_spec("bpy") is None:
        raise MdhInputError("renderer = \"blender\" needs Blender as a Python module: pip install zstandard "
                             "requests cython, then pip install --no-deps 'bpy==5.0.*' (README \"Blender\")")
    return synth_command



def render_job(job):
    """Render one scenario into ``job["out"]`` (a complete case with ``truth/``).

    Parameters
    ----------
    job : dict
        ``name``, ``renderer``, ``params``, ``out``, ``key``, ``cpus``.

    Returns
    -------
    dict
        ``name``, ``status``, ``error``, ``error_kind``, ``case`` (path of case.toml), ``seconds``.
    """
    out, t0 = start_task(job)

    def render(log):
        if job["renderer"] == "numpy":
            from synthetic.fastcase import SynthSpec, make_case
            make_case(SynthSpec(**job["params"]), out)
        else:
            from mdh_core.io.tables import atomic_write
            synth_command = blender_synth_command()
            scen = out.parent / f"{out.name}.scenario.toml"
            with atomic_write(scen) as f:
                f.write(dump_toml(job["params"]) + "\n")
            synth_command(scen, out)

    _, error, kind = run_isolated(out / CASE_LOG_NAME, render)
    res = {"name": job["name"], "status": "failed" if error else "ok", "error": error, "error_kind": kind,
           "case": str(out / "case.toml"), "seconds": time.perf_counter() - t0}
    write_stamp(out, {"key": job["key"], "status": res["status"], "error": error, "error_kind": kind,
                      "seconds": res["seconds"], "params": job["params"]})
    return res


def case_with_algorithm(case_path, algorithm):
    """``case.toml``, or a sibling ``case.<algorithm>.toml`` with ``[tracking] algorithm`` replaced.

    Only the ``algorithm`` line of the ``[tracking]`` table changes (added when missing); every
    other line, comment included, stays as it is.

    Parameters
    ----------
    case_path : path-like
        A case TOML.
    algorithm : str or None
        One of :data:`mdh_core.io.case.TRACKING_ALGORITHMS`; None (or the case's own) keeps
        the case.

    Returns
    -------
    Path
        ``case_path`` itself, or the variant written beside it.

    Raises
    ------
    MdhInputError
        An unknown algorithm, or a case whose ``[tracking]`` table could not be edited.
    """
    from mdh_core.io.case import TRACKING_ALGORITHMS
    from mdh_core.io.tables import atomic_write

    case_path = Path(case_path)
    raw = tomllib.loads(case_path.read_text(encoding="utf-8"))
    if algorithm is None or raw.get("tracking", {}).get("algorithm") == algorithm:
        return case_path
    if algorithm not in TRACKING_ALGORITHMS:
        raise MdhInputError(f"sweep: algorithm = {algorithm!r}; use one of {', '.join(TRACKING_ALGORITHMS)}")
    text = case_path.read_text(encoding="utf-8")
    # replace the algorithm line of the [tracking] table only (the text up to the next header)
    m = re.search(r"^\[tracking\][ \t]*$(.*?)(?=^\[|\Z)", text, flags=re.M | re.S)
    if m is None:
        new = text + f'\n[tracking]\nalgorithm = "{algorithm}"\n'
    else:
        body, n = re.subn(r'^algorithm\s*=.*$', f'algorithm = "{algorithm}"', m.group(1), count=1, flags=re.M)
        if n == 0:
            body = f'\nalgorithm = "{algorithm}"' + body
        new = text[:m.start(1)] + body + text[m.end(1):]
    if tomllib.loads(new).get("tracking", {}).get("algorithm") != algorithm:
        raise MdhInputError(f"{case_path}: could not set [tracking] algorithm = {algorithm!r}")
    variant = case_path.with_name(f"case.{algorithm}.toml")
    with atomic_write(variant) as f:
        f.write(new)
    return variant


def analyse_point_job(render, job):
    """Run and validate one sweep point on its rendered scenario (after ``render``).

    Parameters
    ----------
    render : dict
        The :func:`render_job` result (Ray passes it once the render task is done).
    job : dict
        ``name``, ``scenario_dir``, ``out``, ``algorithm``, ``smooth``, ``camera_model``, ``pictures``, ``cfc``,
        ``stage``, ``key``, ``cpus``.

    Returns
    -------
    dict
        ``name``, ``status``, ``error``, ``error_kind``, ``metrics``, ``seconds``, ``node_id``.
    """
    out, t0 = start_task(job)
    metrics, error, kind = {}, None, None
    if render["status"] != "ok":
        error, kind = f"render failed: {render['error']}", render.get("error_kind")
    else:
        def analyse(log):
            from mdh_core.io.tables import atomic_write
            from mdh_core.pipeline.validate import validate

            scen = Path(job["scenario_dir"])
            case_path = case_with_algorithm(scen / "case.toml", job.get("algorithm"))
            _analyse(case_path, out, job["stage"], job.get("cfc"), job.get("smooth", False),
                     job.get("pictures", False), scen / "tracks.csv", log, job.get("camera_model"))
            report = validate(scen, out)
            if "tracking" in report and job.get("algorithm"):
                report["tracking"]["algorithm"] = job["algorithm"]
            with atomic_write(out / "validation.json") as f:
                json.dump(report, f, indent=2)
            return sweep_metrics(report)

        metrics, error, kind = run_isolated(out / CASE_LOG_NAME, analyse)
        metrics = metrics if metrics is not None else {}
    res = {"name": job["name"], "status": "failed" if error else "ok", "error": error, "error_kind": kind,
           "metrics": metrics, "seconds": time.perf_counter() - t0, "node_id": node_id()}
    write_stamp(out, {"key": job["key"], "status": res["status"], "error": error, "error_kind": kind,
                      "metrics": metrics, "seconds": res["seconds"], "node_id": res["node_id"]})
    return res
