"""executor.py: the worker pool that solve and sweep share, and the in-process executor."""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import time

import pytest

from kinegrasp_cli.executor import InProcess, ProcessPool, WorkerDied


def square(x):
    return x * x


def worker_state():
    """What the common set-up leaves in a worker: SIGINT ignored, one BLAS thread."""
    from threadpoolctl import threadpool_info

    blas = {info["num_threads"] for info in threadpool_info()}
    return (signal.getsignal(signal.SIGINT) == signal.SIG_IGN, os.environ["OMP_NUM_THREADS"],
            blas, os.getpid())


def die():
    os._exit(70)


def sleep_then(x):
    time.sleep(60.0)
    return x


def raise_value_error():
    raise ValueError("a task's own error")


_INITIALISED = []


def remember(value):
    _INITIALISED.append(value)


def initialised():
    return list(_INITIALISED)


def _gone(pid: int, deadline: float = 30.0) -> bool:
    """Whether the child ``pid`` has exited within ``deadline`` seconds (a bound, not a speed)."""
    end = time.monotonic() + deadline
    while time.monotonic() < end:
        if pid not in {p.pid for p in mp.active_children()}:
            return True
        time.sleep(0.05)
    return False


def test_a_pool_runs_tasks_in_workers_set_up_alike():
    pool = ProcessPool(2, remember, ("built",))
    try:
        futures = [pool.submit(square, i) for i in range(6)]
        results = set()
        pending = set(futures)
        while pending:
            for f in pool.wait_any(pending):
                pending.discard(f)
                results.add(pool.result(f))
        assert results == {i * i for i in range(6)}
        ignored, omp, blas, pid = pool.result(pool.submit(worker_state))
        assert ignored and omp == "1" and blas <= {1} and pid != os.getpid()
        assert pool.result(pool.submit(initialised)) == ["built"]  # once per worker
    finally:
        pool.close()


def test_a_dying_worker_is_reported_and_the_pool_replaced():
    pool = ProcessPool(1)
    try:
        with pytest.raises(WorkerDied):
            pool.result(pool.submit(die))
        assert pool.result(pool.submit(square, 3)) == 9  # a new pool, on the next submit
        with pytest.raises(ValueError, match="a task's own error"):  # not a dead worker
            pool.result(pool.submit(raise_value_error))
    finally:
        pool.close()


def test_every_task_in_flight_with_a_dying_worker_reports_it():
    pool = ProcessPool(2)
    try:
        slow = pool.submit(sleep_then, 1)
        with pytest.raises(WorkerDied):
            pool.result(pool.submit(die))
        with pytest.raises(WorkerDied):  # the broken pool takes its other tasks with it
            pool.result(slow)
        assert pool.result(pool.submit(square, 4)) == 16
    finally:
        pool.close()


def test_terminate_ends_busy_workers_and_spares_other_children():
    bystander = mp.get_context("spawn").Process(target=time.sleep, args=(60.0,))
    bystander.start()
    pool = ProcessPool(2)
    try:
        pids = {pool.result(pool.submit(worker_state))[3] for _ in range(4)}
        busy = [pool.submit(sleep_then, i) for i in range(2)]
        pool.terminate()
        assert all(_gone(pid) for pid in pids)
        assert all(f.cancelled() or f.done() for f in busy)
        assert bystander.is_alive()
        pool.close()  # (nothing left to close)
    finally:
        bystander.terminate()
        bystander.join()


def test_in_process_runs_each_task_when_waited_for_in_submission_order():
    ex = InProcess()
    order = []
    try:
        futures = [ex.submit(order.append, i) for i in range(3)]
        assert order == []  # nothing runs at submit
        done = ex.wait_any(futures)
        assert done == {futures[0]} and order == [0]
        ex.wait_any(futures[1:])
        assert order == [0, 1]
        assert ex.result(futures[0]) is None
    finally:
        ex.close()


def test_a_pool_needs_a_worker():
    with pytest.raises(ValueError, match="at least 1 worker, got 0"):
        ProcessPool(0)
