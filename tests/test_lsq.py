"""Small least squares (kinegrasp_cli.lsq): box Levenberg-Marquardt (known minima, bounds,
stopping rules) and the trust-region reflective method (scipy's iterates, bounds, budget)."""

from __future__ import annotations

import numpy as np

import pytest
from scipy.optimize import least_squares

from kinegrasp_cli.lsq import box_levenberg_marquardt, trust_region_reflective


class _Rosenbrock:
    """r = (10 (x1 − x0²), 1 − x0): the banana valley, minimum 0 at (1, 1); counts calls."""

    def __init__(self):
        self.calls = 0

    def __call__(self, x):
        self.calls += 1
        r = np.array([10.0 * (x[1] - x[0] ** 2), 1.0 - x[0]])
        J = np.array([[-20.0 * x[0], 10.0], [-1.0, 0.0]])
        return r, J


def test_rosenbrock_reaches_the_minimum_and_counts_its_evaluations():
    fun = _Rosenbrock()
    fit = box_levenberg_marquardt(fun, np.array([-1.2, 1.0]), np.full(2, -np.inf),
                                  np.full(2, np.inf), max_nfev=200, ftol=0.0, cost_tol=1e-24)
    np.testing.assert_allclose(fit.x, [1.0, 1.0], atol=1e-10)
    assert fit.cost <= 1e-24
    assert fit.nfev == fun.calls < 200


def test_minimum_outside_the_box_ends_on_its_face():
    # r = x − c with c outside [0, 1]²: the box's nearest point, the gradient pressing outward
    c = np.array([2.0, 0.3])
    fit = box_levenberg_marquardt(lambda x: (x - c, np.eye(2)), np.array([0.5, 0.9]),
                                  np.zeros(2), np.ones(2), ftol=0.0)
    np.testing.assert_allclose(fit.x, [1.0, 0.3], atol=1e-12)
    np.testing.assert_allclose(fit.cost, 0.5, atol=1e-12)


def test_budget_and_cost_target_stop_it():
    fun = _Rosenbrock()
    fit = box_levenberg_marquardt(fun, np.array([-1.2, 1.0]), np.full(2, -np.inf),
                                  np.full(2, np.inf), max_nfev=5, ftol=0.0)
    assert fun.calls == fit.nfev == 5
    # a start that meets the cost target costs one evaluation
    fun = _Rosenbrock()
    fit = box_levenberg_marquardt(fun, np.array([1.0, 1.0]), np.full(2, -np.inf),
                                  np.full(2, np.inf), cost_tol=1e-30)
    assert fun.calls == fit.nfev == 1
    np.testing.assert_array_equal(fit.x, [1.0, 1.0])


def test_a_flat_residual_stops_without_moving():
    # zero Jacobian: no step can be predicted to help; the start is returned
    fit = box_levenberg_marquardt(lambda x: (np.ones(1), np.zeros((1, 2))), np.array([0.2, 0.4]),
                                  np.full(2, -1.0), np.full(2, 1.0), max_nfev=50)
    np.testing.assert_array_equal(fit.x, [0.2, 0.4])
    assert fit.nfev < 50


# ----------------------------------------------------------------- trust-region reflective
def _bounded_problem(rng):
    """A random overdetermined nonlinear least-squares problem within a box (some sides open)
    whose minimum has a residual (no exact zero, where rounding decides when to stop)."""
    n = int(rng.integers(2, 10))
    m = n + int(rng.integers(1, 10))
    A, C, b = rng.normal(size=(m, n)), 0.5 * rng.normal(size=(m, n)), rng.normal(size=m)

    def fun(x):
        return A @ x + 0.5 * np.sin(C @ x) + b

    def jac(x):
        return A + 0.5 * np.cos(C @ x)[:, None] * C

    lo = np.where(rng.random(n) < 0.7, -rng.random(n), -np.inf)
    hi = np.where(rng.random(n) < 0.7, rng.random(n), np.inf)
    x0 = np.clip(0.3 * rng.normal(size=n), lo + 1e-3, hi - 1e-3)
    return fun, jac, x0, lo, hi


def test_trust_region_takes_scipys_iterates():
    # The same algorithm as least_squares(method="trf"): the same end point (to rounding) and
    # the same number of evaluations, bounds active or not, on all but the rare problem where
    # rounding moves a termination test by one step.
    rng = np.random.default_rng(1)
    same, active = 0, 0
    for _ in range(100):
        fun, jac, x0, lo, hi = _bounded_problem(rng)
        ref = least_squares(fun, x0, jac=jac, bounds=(lo, hi), method="trf")
        fit = trust_region_reflective(fun, jac, x0, lo, hi)
        np.testing.assert_allclose(fit.x, ref.x, rtol=0, atol=1e-7)
        np.testing.assert_allclose(fit.cost, ref.cost, rtol=1e-10)
        same += fit.nfev == ref.nfev and np.max(np.abs(fit.x - ref.x)) <= 1e-12
        active += bool(np.any(ref.active_mask))
    assert same >= 95
    assert active >= 30  # the comparison covers steps cut back and reflected at the bounds


def test_trust_region_minimum_on_a_face_and_rosenbrock():
    c = np.array([2.0, 0.3])
    fit = trust_region_reflective(lambda x: x - c, lambda x: np.eye(2), np.array([0.5, 0.9]),
                                  np.zeros(2), np.ones(2), ftol=1e-12, xtol=1e-12, gtol=1e-12)
    np.testing.assert_allclose(fit.x, [1.0, 0.3], atol=1e-9)
    assert np.all((fit.x >= 0.0) & (fit.x <= 1.0))
    fun = _Rosenbrock()
    fit = trust_region_reflective(lambda x: fun(x)[0], lambda x: fun(x)[1], np.array([-1.2, 1.0]),
                                  np.full(2, -np.inf), np.full(2, np.inf), max_nfev=200,
                                  ftol=1e-15, xtol=1e-15, gtol=1e-15)
    np.testing.assert_allclose(fit.x, [1.0, 1.0], atol=1e-8)


def test_trust_region_budget_and_exceptions():
    calls = []

    def fun(x):
        calls.append(x.copy())
        return _Rosenbrock()(x)[0]

    fit = trust_region_reflective(fun, lambda x: _Rosenbrock()(x)[1], np.array([-1.2, 1.0]),
                                  np.full(2, -np.inf), np.full(2, np.inf), max_nfev=6,
                                  ftol=0.0, xtol=0.0, gtol=0.0)
    assert fit.nfev == len(calls) == 6

    class Stop(Exception):
        pass

    def stop_at_third(x):
        calls.append(x)
        if len(calls) == 3:
            raise Stop
        return _Rosenbrock()(x)[0]

    calls.clear()
    with pytest.raises(Stop):
        trust_region_reflective(stop_at_third, lambda x: _Rosenbrock()(x)[1], np.array([-1.2, 1.0]),
                                np.full(2, -np.inf), np.full(2, np.inf))


def test_trust_region_stops_on_a_zero_gradient_whatever_gtol():
    # a stationary start (r = x² at x = 0) is returned as it is, even with gtol = 0
    fit = trust_region_reflective(lambda x: x * x, lambda x: np.diag(2.0 * x), np.zeros(2),
                                  np.full(2, -1.0), np.full(2, 1.0), ftol=0.0, xtol=0.0, gtol=0.0)
    np.testing.assert_array_equal(fit.x, [0.0, 0.0])
    assert fit.nfev == 1
