"""Many cases at once, locally or on a Ray cluster: hashing, scheduling, sweeps, isolation.

Modules: :mod:`~mdh_core.batch.driver` (``batch_run``, ``batch_synth``: what to run, the
tables, the log), :mod:`~mdh_core.batch.jobs` (the tasks), :mod:`~mdh_core.batch.isolation`
(one task's folder, CPUs, log and errors), :mod:`~mdh_core.batch.cluster` (Ray),
:mod:`~mdh_core.batch.hashing` (inputs, digests, stamps: resume), :mod:`~mdh_core.batch.sweep`
(sweep files, points, metrics), :mod:`~mdh_core.batch.summary` (summary.csv / sweep.csv rows).
The command line is :mod:`mdh_core.cli.batch`; formats are in ``docs/batch.md``.
"""

from mdh_core.batch.cluster import DEFAULT_TASK_CPUS, DEFAULT_TASK_MEMORY_MB, ray_session
from mdh_core.batch.driver import batch_run, batch_synth, case_name
from mdh_core.batch.hashing import STAMP_NAME, input_files, inputs_digest, read_stamp
from mdh_core.batch.jobs import analyse_point_job, case_with_algorithm, render_job, run_case_job
from mdh_core.batch.summary import SUMMARY_COLUMNS, summary_rows
from mdh_core.batch.sweep import SWEEP_METRIC_COLUMNS, load_sweep, sweep_metrics

__all__ = [
    "batch_run",
    "batch_synth",
    "load_sweep",
    "input_files",
    "inputs_digest",
    "read_stamp",
    "case_name",
    "case_with_algorithm",
    "run_case_job",
    "render_job",
    "analyse_point_job",
    "summary_rows",
    "sweep_metrics",
    "ray_session",
    "SUMMARY_COLUMNS",
    "SWEEP_METRIC_COLUMNS",
    "STAMP_NAME",
    "DEFAULT_TASK_CPUS",
    "DEFAULT_TASK_MEMORY_MB",
]
