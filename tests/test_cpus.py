"""MDH_MAX_WORKERS caps the processes of the tracker and the distance engine (mdh batch's
--task-cpus sets it)."""

import os

import pytest

from mdh_core.cpus import MAX_WORKERS_ENV, usable_cpus


def _cores():
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


@pytest.mark.parametrize("value, expected", [("1", 1), ("999", None), ("", None), ("0", None),
                                             ("-2", None), ("two", None)])
def test_usable_cpus_is_capped_by_the_variable(monkeypatch, value, expected):
    monkeypatch.setenv(MAX_WORKERS_ENV, value)
    assert usable_cpus() == (expected if expected is not None else _cores())


def test_distance_default_workers_follow_the_cap(monkeypatch):
    from mdh_core.distance.engine import default_workers

    monkeypatch.delenv(MAX_WORKERS_ENV, raising=False)
    assert default_workers() == min(_cores(), 8)
    monkeypatch.setenv(MAX_WORKERS_ENV, "1")
    assert default_workers() == 1


def test_batch_task_sets_the_cap_from_its_cpus(monkeypatch):
    from mdh_core.batch.isolation import limit_threads

    monkeypatch.setenv(MAX_WORKERS_ENV, "")  # restored by monkeypatch after the test
    limit_threads(0.5)
    assert os.environ[MAX_WORKERS_ENV] == "1"
    limit_threads(3)
    assert os.environ[MAX_WORKERS_ENV] == "3"
