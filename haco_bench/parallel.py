"""Ordered results from a pool of spawned worker processes (collect and evaluate).

``in_order(fn, jobs, workers)`` yields ``fn(*job)`` for every job in job order while
``workers`` processes compute ahead; at most ``2 * workers`` jobs are queued or finished
ahead of the one awaited, so memory stays bounded whatever the number of jobs. Workers
are spawned (no forked MuJoCo/OpenGL state), ignore Ctrl-C (the parent handles it), run
single-threaded BLAS/OpenMP unless the caller set those variables, and exit on their own
when the parent dies. A worker that dies mid-job raises ``WorkerDied`` in the parent
(``multiprocessing.Pool`` would wait for its result forever).
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from multiprocessing.context import SpawnContext, SpawnProcess
from typing import Any

from haco_bench.errors import WorkerDied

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
    variables for the workers (unless already set). A worker that dies without a result
    (a signal, the OOM killer, a crash in native code) raises ``WorkerDied``, never a hang;
    the other workers are stopped, as they are when ``fn`` raises or the caller stops."""
    if not jobs:
        return
    context = _WorkerContext(env)
    pool = ProcessPoolExecutor(
        workers, mp_context=context, initializer=_init_worker, initargs=(os.getpid(),)
    )
    finished = False
    try:
        yield from ordered(lambda job: pool.submit(fn, *job), _result, jobs, 2 * workers)
        finished = True
    finally:
        if not finished:  # no wait for episodes nobody will read
            for proc in context.started:
                if proc.is_alive():
                    proc.terminate()
        pool.shutdown(wait=True, cancel_futures=True)


class _WorkerProcess(SpawnProcess):
    """A spawned process whose environment is `worker_environ(env)` at its start."""

    env: dict[str, str] | None = None

    def start(self) -> None:
        with worker_environ(self.env):
            super().start()


class _WorkerContext(SpawnContext):
    """The spawn context, its processes started as `_WorkerProcess`: the executor starts
    workers when jobs arrive, not when it is made, so the environment goes with each start.
    ``started`` lists every process it made, for `in_order` to stop (the executor's own
    list is private)."""

    def __init__(self, env: dict[str, str] | None) -> None:
        self.env = env
        self.started: list[_WorkerProcess] = []

    def Process(self, *args: Any, **kwargs: Any) -> _WorkerProcess:  # noqa: N802 (multiprocessing's name)
        proc = _WorkerProcess(*args, **kwargs)
        proc.env = self.env
        self.started.append(proc)
        return proc


def _result(future: Future) -> Any:
    try:
        return future.result()
    except BrokenProcessPool as err:
        raise WorkerDied(
            "a worker process died without returning its result (killed by a signal or the "
            "out-of-memory killer, or a crash in native code: see `dmesg`); what finished "
            "before it is kept: rerun the same command to resume"
        ) from err
