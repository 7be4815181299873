"""Ordered results from a pool of spawned worker processes (collect and evaluate).

``in_order(fn, jobs, workers)`` yields ``fn(*job)`` for every job in job order while
``workers`` processes compute ahead; at most ``2 * workers`` jobs are queued or finished
ahead of the one awaited, so memory stays bounded whatever the number of jobs. Workers
are spawned (no forked MuJoCo/OpenGL state), ignore Ctrl-C (the parent handles it), run
single-threaded BLAS/OpenMP unless the caller set those variables, and exit on their own
when the parent dies.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import signal
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Sequence
from typing import Any

THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS")


def _init_worker(parent_pid: int) -> None:
    """Ignore Ctrl-C (the parent handles it) and exit when the parent is gone."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)

    def watch() -> None:
        while True:
            time.sleep(0.5)
            if os.getppid() != parent_pid:
                os._exit(1)

    threading.Thread(target=watch, name="haco-parent-watch", daemon=True).start()


@contextlib.contextmanager
def worker_environ(extra: dict[str, str] | None = None) -> Iterator[None]:
    """Single-threaded numeric libraries (and ``extra``) in the workers started inside,
    unless the caller set those variables."""
    wanted = {k: "1" for k in THREAD_VARS} | (extra or {})
    saved = {k: os.environ.get(k) for k in wanted}
    for k, v in wanted.items():
        os.environ.setdefault(k, v)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def ordered(
    submit: Callable[[Any], Any], fetch: Callable[[Any], Any], jobs: Iterable[Any], window: int
) -> Iterator[Any]:
    """``fetch(submit(job))`` of every job, in job order, with at most ``window`` jobs
    submitted ahead of the one awaited (the pool here, Ray tasks in haco_bench.eval)."""
    pending: deque = deque()
    queue = iter(jobs)
    for job in queue:
        pending.append(submit(job))
        if len(pending) >= window:
            break
    while pending:
        result = fetch(pending.popleft())
        for job in queue:  # refill the window before the caller uses the result
            pending.append(submit(job))
            break
        yield result


def in_order(
    fn: Callable[..., Any],
    jobs: Sequence[tuple],
    workers: int,
    env: dict[str, str] | None = None,
) -> Iterator[Any]:
    """``fn(*job)`` of every job, computed by ``workers`` spawned processes, yielded in job
    order (``fn`` must be a picklable top-level function). ``env`` adds environment
    variables for the workers (unless already set)."""
    if not jobs:
        return
    with worker_environ(env):
        pool = mp.get_context("spawn").Pool(
            workers, initializer=_init_worker, initargs=(os.getpid(),)
        )
    try:
        submit = lambda job: pool.apply_async(fn, job)  # noqa: E731
        yield from ordered(submit, lambda r: r.get(), jobs, 2 * workers)
        pool.close()
        pool.join()
    finally:
        pool.terminate()
