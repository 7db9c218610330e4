"""Where restarts run: a pool of worker processes, or this process (one worker).

Both ``kinegrasp solve`` (:func:`kinegrasp_cli.batch.run_restarts`) and ``kinegrasp sweep``
(:func:`kinegrasp_cli.sweep.run_sweep`) submit their tasks through one of these executors, so
that a worker is set up the same way for both: SIGINT ignored (the parent handles Ctrl-C),
BLAS limited to one thread (results are then bitwise those of a one-worker run), and a watch
that ends the worker when its parent is gone.

The two executors share one small interface: ``submit(fn, *args) -> Future``,
``wait_any(futures) -> set`` (at least one of them finished), ``result(future)`` (raises
:class:`WorkerDied` when the task's worker died), ``terminate()`` (Ctrl-C: stop now) and
``close()`` (the tasks are done).

Only the public ``concurrent.futures`` and ``multiprocessing`` API is used.  A worker that dies
breaks a ``ProcessPoolExecutor`` for good: every future in flight raises ``BrokenProcessPool``
and so does the next ``submit``; :class:`ProcessPool` then shuts the broken pool down and starts
a new one on the next submit, and it tells the futures of a replaced pool from those of the
current one by remembering which pool each future came from.  Python 3.11 has no public way to
end a pool's busy workers (``terminate_workers`` arrives in 3.14, and is used when present):
``shutdown(cancel_futures=True)`` drops the queued tasks but waits for the running ones, which
may take a restart's whole time limit.  So on Ctrl-C :meth:`ProcessPool.terminate` ends the
processes that ``multiprocessing.active_children()`` lists and that did not exist when the
executor was made: those are its workers, since the process starts no others while a run is in
progress.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing as mp
import os
import signal
import threading
import time
from collections.abc import Callable, Iterable
from concurrent.futures.process import BrokenProcessPool
from typing import Any

__all__ = ["InProcess", "ProcessPool", "WorkerDied", "limit_threads", "worker_context"]


class WorkerDied(Exception):
    """The worker process running the task died (a segfault, ``os._exit``, the OOM killer)."""


def limit_threads() -> None:
    """One BLAS thread in this process (workers run side by side, one restart each)."""
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = "1"
    try:
        from threadpoolctl import threadpool_limits

        threadpool_limits(1)
    except Exception:  # pragma: no cover - threadpoolctl is a dependency; be lenient
        pass


def worker_context() -> mp.context.BaseContext:
    """How worker processes start: forked when that is safe, spawned otherwise.

    A forked worker inherits the imported numpy, scipy and Pinocchio: it starts in milliseconds
    where a spawned one spends about 0.5 s importing them (Example 1's 48 restarts take 1.7 s
    on two workers).  Forking is safe only from a process with no other threads (a thread may
    hold a lock the child would inherit locked), so a parent with threads (a Dask client, a
    caller's thread pool) gets spawned workers.  Results do not depend on the choice.
    """
    if "fork" in mp.get_all_start_methods() and threading.active_count() == 1:
        return mp.get_context("fork")
    return mp.get_context("spawn")


def _start_worker(initializer: Callable[..., None] | None, initargs: tuple) -> None:
    """Every worker's set-up (module docstring), then the caller's initializer."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    limit_threads()
    # A worker never sees EOF on its task queue when the parent is killed (kill -9): it would
    # wait forever.  Exit as soon as the parent is gone.
    parent = os.getppid()

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(1.0)
        os._exit(0)

    threading.Thread(target=watch, name="kinegrasp-parent-watch", daemon=True).start()
    if initializer is not None:
        initializer(*initargs)


class ProcessPool:
    """``workers`` worker processes; a pool that a dying worker broke is replaced on the next
    submit.  initializer(*initargs) runs once in each worker after the common set-up (it builds
    the worker's model, say).  context: how workers start (default :func:`worker_context`)."""

    def __init__(self, workers: int, initializer: Callable[..., None] | None = None,
                 initargs: tuple = (), context: mp.context.BaseContext | None = None):
        if workers < 1:
            raise ValueError(f"ProcessPool: expected at least 1 worker, got {workers}")
        self.workers = workers
        self._initializer = initializer
        self._initargs = initargs
        self._ctx = context if context is not None else worker_context()
        self._pool: cf.ProcessPoolExecutor | None = None
        self._origin: dict[cf.Future, cf.ProcessPoolExecutor] = {}
        self._before = set(mp.active_children())  # (see terminate)

    def _ensure(self) -> cf.ProcessPoolExecutor:
        if self._pool is None:
            self._pool = cf.ProcessPoolExecutor(
                max_workers=self.workers, mp_context=self._ctx, initializer=_start_worker,
                initargs=(self._initializer, self._initargs))
        return self._pool

    def submit(self, fn: Callable[..., Any], *args: Any) -> cf.Future:
        try:
            pool = self._ensure()
            future = pool.submit(fn, *args)
        except BrokenProcessPool:  # a worker died since the last submit
            self._drop()
            pool = self._ensure()
            future = pool.submit(fn, *args)
        self._origin[future] = pool
        return future

    def wait_any(self, futures: Iterable[cf.Future]) -> set[cf.Future]:
        done, _ = cf.wait(list(futures), return_when=cf.FIRST_COMPLETED)
        return done

    def result(self, future: cf.Future) -> Any:
        """The task's result; :class:`WorkerDied` when its worker died (an exception the task
        raised is raised as it is)."""
        pool = self._origin.pop(future, None)
        try:
            return future.result()
        except BrokenProcessPool:
            if pool is not None and pool is self._pool:  # (not a pool replaced already)
                self._drop()
            raise WorkerDied("worker process died") from None

    def _drop(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None

    def terminate(self) -> None:
        """Stop at once: end the workers (busy ones too) and drop every queued task."""
        pool, self._pool = self._pool, None
        self._origin.clear()
        if pool is None:
            return
        stop = getattr(pool, "terminate_workers", None)  # Python >= 3.14
        if stop is not None:
            stop()
            return
        for proc in mp.active_children():
            if proc not in self._before:
                proc.terminate()
        pool.shutdown(wait=False, cancel_futures=True)

    def close(self) -> None:
        """Wait for the workers to exit (every task submitted is done)."""
        self._origin.clear()
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None


class InProcess:
    """One worker, this process: a task runs when it is waited for, in submission order (no
    process start-up), with the same single-threaded BLAS as a pool worker, so that results are
    bitwise those of a pool."""

    workers = 1

    def __init__(self):
        from threadpoolctl import threadpool_limits

        self._limits = threadpool_limits(1)
        self._queue: dict[cf.Future, tuple[Callable[..., Any], tuple]] = {}

    def submit(self, fn: Callable[..., Any], *args: Any) -> cf.Future:
        f: cf.Future = cf.Future()
        self._queue[f] = (fn, args)
        return f

    def wait_any(self, futures: Iterable[cf.Future]) -> set[cf.Future]:
        futures = list(futures)  # (the caller's, in submission order)
        for f in futures:
            if f.done():
                return {f}
        first = futures[0]
        fn, args = self._queue.pop(first)
        first.set_result(fn(*args))
        return {first}

    def result(self, future: cf.Future) -> Any:
        return future.result()

    def terminate(self) -> None:
        self.close()

    def close(self) -> None:
        self._queue.clear()
        self._limits.restore_original_limits()
