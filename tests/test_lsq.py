"""Box Levenberg-Marquardt (kinegrasp_cli.lsq): known minima, bounds, stopping rules."""

from __future__ import annotations

import numpy as np

from kinegrasp_cli.lsq import box_levenberg_marquardt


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
