"""haco_bench.parallel.in_order: job order, a job's error, a worker that dies mid-job, the
workers' environment, and workers stopped when the caller stops reading."""

from __future__ import annotations

import os
import signal
import time

import pytest

from haco_bench.errors import WorkerDied
from haco_bench.parallel import in_order


def square(x: int) -> tuple[int, int]:
    return x, x * x


def crash_on(x: int, bad: int) -> int:
    if x == bad:
        os.kill(os.getpid(), signal.SIGSEGV)  # as a crash in native code ends a worker
    return x


def fail_on(x: int, bad: int) -> int:
    if x == bad:
        raise ValueError(f"job {x} failed")
    return x


def test_results_come_in_job_order():
    assert list(in_order(square, [(k,) for k in range(7)], workers=2)) == [
        (k, k * k) for k in range(7)
    ]


def test_a_worker_that_dies_raises_instead_of_hanging():
    got = []
    with pytest.raises(WorkerDied, match="rerun the same command to resume"):
        for x in in_order(crash_on, [(k, 3) for k in range(8)], workers=2):
            got.append(x)
    assert got == list(range(len(got))) and len(got) <= 3  # the jobs before it, in order


def test_a_jobs_error_reaches_the_caller():
    with pytest.raises(ValueError, match="job 2 failed"):
        list(in_order(fail_on, [(k, 2) for k in range(6)], workers=2))


def environ(_: int) -> tuple[str | None, str | None]:
    return os.environ.get("OMP_NUM_THREADS"), os.environ.get("HACO_TEST_VAR")


def test_workers_start_with_single_threaded_libraries_and_the_extra_environment(monkeypatch):
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    got = list(in_order(environ, [(k,) for k in range(5)], workers=2, env={"HACO_TEST_VAR": "x"}))
    assert got == [("1", "x")] * 5
    assert "HACO_TEST_VAR" not in os.environ and "OMP_NUM_THREADS" not in os.environ


def hang_after_first(x: int) -> int:
    if x > 0:
        time.sleep(120)  # a long episode nobody will read
    return os.getpid()


def test_a_caller_that_stops_reading_stops_the_busy_workers():
    t0 = time.monotonic()
    results = in_order(hang_after_first, [(k,) for k in range(4)], workers=2)
    pid = next(results)
    results.close()  # as a caller that breaks out of its loop, or a Ctrl-C
    assert time.monotonic() - t0 < 60  # not waiting out the 120-s jobs
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)
