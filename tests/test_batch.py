"""The process pool's start method."""

from __future__ import annotations

import multiprocessing as mp
import threading

import pytest

from kinegrasp_cli.batch import worker_context


@pytest.mark.skipif("fork" not in mp.get_all_start_methods(), reason="no fork on this platform")
def test_workers_fork_only_from_a_single_threaded_parent():
    alone = threading.active_count() == 1  # (an earlier test may have left a thread)
    assert worker_context().get_start_method() == ("fork" if alone else "spawn")
    stop = threading.Event()
    other = threading.Thread(target=stop.wait)
    other.start()
    try:
        assert worker_context().get_start_method() == "spawn"
    finally:
        stop.set()
        other.join()
