"""The process pool: its start method, and the pinch-axis prior that a problem's first restarts
learn for the others (with instant fake restarts: the scheduling, not the solver)."""

from __future__ import annotations

import multiprocessing as mp
import threading

import numpy as np
import pytest

import helpers
from kinegrasp_cli import batch
from kinegrasp_cli.batch import crashed_result, learned_prior, prior_restarts, run_batch
from kinegrasp_cli.executor import worker_context
from kinegrasp_cli.model import build_kinestatic
from kinegrasp_cli.placement import axis_prior, initial_placement
from kinegrasp_cli.settings import DEFAULT_SETTINGS

PRIOR_RESTARTS = DEFAULT_SETTINGS.prior_restarts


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


def fake_restart(model, restart, seed, prior=None):
    """Instant: records the prior it was given in its message."""
    return crashed_result(restart, seed, repr(prior))._replace(pinches=helpers.fake_pinches(restart))


def test_axis_prior_weighs_each_axis_by_its_balanced_squeezes():
    r = crashed_result(0, np.random.SeedSequence(0), "")
    rs = [r._replace(pinches=((1, True), (2, False))), r._replace(pinches=((1, True),)),
          r._replace(pinches=((0, False),))]
    # ((s + 1/2) / (n + 1))²: axis 0 (0.5/2)², axis 1 (2.5/3)², axis 2 (0.5/2)²
    w = np.array([0.25, 2.5 / 3, 0.25]) ** 2
    np.testing.assert_allclose(axis_prior(rs), w / w.sum(), rtol=1e-15)
    assert axis_prior([r, r]) is None  # no squeeze across an axis: no prior


def test_only_problems_that_pinch_across_axes_learn_a_prior():
    ex2, ex1 = build_kinestatic(helpers.example2()), build_kinestatic(helpers.example1())
    assert prior_restarts(ex2, PRIOR_RESTARTS + 1) == PRIOR_RESTARTS
    assert prior_restarts(ex2, PRIOR_RESTARTS) == 0  # nobody left to use it
    assert prior_restarts(ex1, 64) == 0  # planar: no axis pinch


@pytest.mark.parametrize("workers", [1, 2])
def test_later_restarts_draw_by_the_prior_the_first_ones_learned(monkeypatch, workers):
    if workers > 1 and worker_context().get_start_method() != "fork":
        pytest.skip("the fake restart reaches workers only by fork")
    monkeypatch.setattr(batch, "solve_restart", fake_restart)
    n = PRIOR_RESTARTS + 5
    b = run_batch(helpers.example2(restarts=n), workers=workers, seed=3)
    assert [r.restart for r in b.results] == list(range(n))
    expected = axis_prior([r for r in b.results if r.restart < PRIOR_RESTARTS])
    assert expected is not None and b.prior == expected == learned_prior(b.results)
    for r in b.results:
        assert r.message == repr(None if r.restart < PRIOR_RESTARTS else expected)


def test_a_placement_draws_its_pinch_axis_by_the_prior():
    model = build_kinestatic(helpers.example2())
    rng = np.random.default_rng(0)
    assert {initial_placement(model, rng, prior=(0.0, 1.0, 0.0)).axis for _ in range(6)} == {1}
    # an axis this restart has found short of friction is not drawn again, whatever its weight
    drawn = {initial_placement(model, rng, frozenset({1}), (0.1, 0.8, 0.1)).axis for _ in range(12)}
    assert drawn == {0, 2}
    # weights that leave nothing to draw fall back to a uniform draw among the allowed axes
    assert initial_placement(model, rng, frozenset({1}), (0.0, 1.0, 0.0)).axis in (0, 2)
    counts = np.bincount([initial_placement(model, rng).axis for _ in range(60)], minlength=3)
    assert counts.min() >= 10  # uniform without a prior
