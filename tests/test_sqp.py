"""The direct SLSQP loop (kinegrasp_cli.sqp) against scipy.optimize.minimize(method="SLSQP")."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import Bounds, minimize

from kinegrasp_cli import sqp

direct_only = pytest.mark.skipif(not sqp.direct_available(),
                                 reason="this scipy's SLSQP is not driven directly")


class Problem:
    """A random smooth problem: a Rosenbrock-like objective over n variables, q nonlinear
    equalities and r nonlinear inequalities, box bounds with some sides open.  Every call is
    counted and every callback iterate recorded."""

    def __init__(self, seed: int, n: int = 6, q: int = 2, r: int = 3):
        rng = np.random.default_rng(seed)
        self.A = rng.normal(size=(q, n))
        self.b = rng.normal(size=q) * 0.3
        self.G = rng.normal(size=(r, n))
        self.h = rng.uniform(1.0, 2.0, size=r)
        self.x0 = rng.normal(size=n)
        self.lo = np.where(rng.random(n) < 0.3, -np.inf, -1.5)
        self.hi = np.where(rng.random(n) < 0.3, np.inf, 1.5)
        self.q, self.r = q, r
        self.calls = {"f": 0, "g": 0}
        self.iterates = []

    def fun(self, x):
        self.calls["f"] += 1
        return float(np.sum(100.0 * (x[1:] - x[:-1] ** 2) ** 2 + (1.0 - x[:-1]) ** 2))

    def grad(self, x):
        self.calls["g"] += 1
        g = np.zeros_like(x)
        d = x[1:] - x[:-1] ** 2
        g[1:] += 200.0 * d
        g[:-1] += -400.0 * d * x[:-1] - 2.0 * (1.0 - x[:-1])
        return g

    def ceq(self, x):  # A x + 0.1 sin(x_0) = b
        return self.A @ x + 0.1 * np.sin(x[0]) - self.b

    def jeq(self, x):
        J = self.A.copy()
        J[:, 0] += 0.1 * np.cos(x[0])
        return J

    def cin(self, x):  # h − G x − 0.5 |x|² ≥ 0
        return self.h - self.G @ x - 0.5 * float(x @ x)

    def jin(self, x):
        return -self.G - x[None, :]

    def callback(self, x):
        self.iterates.append(x)

    def constraints(self):
        cons = []
        if self.q:
            cons.append({"type": "eq", "fun": self.ceq, "jac": self.jeq})
        if self.r:
            cons.append({"type": "ineq", "fun": self.cin, "jac": self.jin})
        return cons

    def direct_args(self):
        return ((self.ceq, self.jeq) if self.q else (None, None)) + \
               ((self.cin, self.jin) if self.r else (None, None))


def _scipy(p: Problem, maxiter: int, ftol: float):
    return minimize(p.fun, p.x0, jac=p.grad, method="SLSQP", bounds=Bounds(p.lo, p.hi),
                    constraints=p.constraints(), callback=lambda xk: p.callback(xk),
                    options={"maxiter": maxiter, "ftol": ftol})


@direct_only
@pytest.mark.parametrize("q, r", [(2, 3), (0, 3), (2, 0), (0, 0), (5, 1)])
@pytest.mark.parametrize("seed", range(8))
def test_direct_loop_reproduces_scipy_iterate_for_iterate(seed, q, r):
    maxiter = 40 if seed % 2 else 200
    a, b = Problem(seed, q=q, r=r), Problem(seed, q=q, r=r)
    ref = _scipy(a, maxiter, 1e-9)
    res = sqp.slsqp(b.fun, b.grad, b.x0, b.lo, b.hi, *b.direct_args(), maxiter=maxiter,
                    ftol=1e-9, callback=b.callback, direct=True)
    assert res.status == ref.status and res.nit == ref.nit
    assert res.message == ref.message
    assert np.array_equal(res.x, ref.x) and res.fun == ref.fun
    assert len(b.iterates) == len(a.iterates) and all(
        np.array_equal(u, v) for u, v in zip(a.iterates, b.iterates))
    assert b.calls == a.calls  # the objective is remembered exactly as minimize remembers it


@pytest.mark.parametrize("direct", [True, False])
def test_known_answer(direct):
    """min |x − (2, 1)|² s.t. x_0 + x_1 = 1, x_0 ≤ 0.8, 0 ≤ x: the answer is (0.8, 0.2)."""
    if direct and not sqp.direct_available():
        pytest.skip("this scipy's SLSQP is not driven directly")
    c = np.array([2.0, 1.0])
    res = sqp.slsqp(lambda x: float((x - c) @ (x - c)), lambda x: 2.0 * (x - c),
                    np.array([0.1, 0.1]), np.zeros(2), np.array([0.8, np.inf]),
                    lambda x: np.array([x[0] + x[1] - 1.0]), lambda x: np.array([[1.0, 1.0]]),
                    maxiter=50, ftol=1e-12, direct=direct)
    assert res.status == 0 and res.message == sqp.EXIT_MODES[0]
    np.testing.assert_allclose(res.x, [0.8, 0.2], atol=1e-9)


@pytest.mark.parametrize("direct", [True, False])
def test_a_callback_exception_ends_the_solve(direct):
    if direct and not sqp.direct_available():
        pytest.skip("this scipy's SLSQP is not driven directly")

    class Enough(Exception):
        pass

    p, seen = Problem(3), []

    def stop_at_third(x):
        seen.append(x)
        if len(seen) == 3:
            raise Enough

    with pytest.raises(Enough):
        sqp.slsqp(p.fun, p.grad, p.x0, p.lo, p.hi, *p.direct_args(), maxiter=100,
                  callback=stop_at_third, direct=direct)
    assert len(seen) == 3


@direct_only
@pytest.mark.parametrize("seed", range(4))
def test_a_radius_bounds_every_step(seed):
    """With ``radius`` every point the routine tries lies within radius (in every variable) of
    the iterate it steps from (the last point whose gradient it asked for), while the
    unbounded solve does try longer steps from the same start."""

    def longest_step(radius):
        p, trials = Problem(seed), []
        at = {"x": np.clip(p.x0, p.lo, p.hi)}

        def fun(x):
            trials.append(np.max(np.abs(x - at["x"])))
            return p.fun(x)

        def grad(x):
            at["x"] = x.copy()
            return p.grad(x)

        res = sqp.slsqp(fun, grad, p.x0, p.lo, p.hi, *p.direct_args(), maxiter=100, ftol=1e-9,
                        direct=True, radius=radius)
        assert np.all(res.x >= p.lo) and np.all(res.x <= p.hi) and res.nit > 1
        return max(trials)

    assert longest_step(None) > 0.05
    assert longest_step(0.05) <= 0.05 * (1 + 1e-12)


@direct_only
def test_a_radius_does_not_move_the_answer():
    """The box bounds steps, not the solution: the known answer (0.8, 0.2), 0.7 away from
    the start, is reached in steps of at most 0.1."""
    c = np.array([2.0, 1.0])
    res = sqp.slsqp(lambda x: float((x - c) @ (x - c)), lambda x: 2.0 * (x - c),
                    np.array([0.1, 0.1]), np.zeros(2), np.array([0.8, np.inf]),
                    lambda x: np.array([x[0] + x[1] - 1.0]), lambda x: np.array([[1.0, 1.0]]),
                    maxiter=100, ftol=1e-12, direct=True, radius=0.1)
    assert res.status == 0 and res.nit >= 7  # (0.7 to go in steps of at most 0.1)
    np.testing.assert_allclose(res.x, [0.8, 0.2], atol=1e-9)


@direct_only
def test_iteration_limit_and_start_outside_the_box():
    """The start is clipped into the box, as minimize clips it; the limit is exit mode 9."""
    a, b = Problem(5), Problem(5)
    a.x0 = b.x0 = np.full(6, 5.0)
    ref = _scipy(a, 3, 1e-12)
    res = sqp.slsqp(b.fun, b.grad, b.x0, b.lo, b.hi, *b.direct_args(), maxiter=3, ftol=1e-12,
                    direct=True)
    assert ref.status == res.status == 9 and res.nit == 3
    assert np.array_equal(res.x, ref.x)


def test_direct_available_follows_the_checked_versions(monkeypatch):
    monkeypatch.setattr(sqp.scipy, "__version__", "1.99.0")
    assert not sqp.direct_available()
    monkeypatch.setattr(sqp.scipy, "__version__", "1.17.4")
    assert sqp.direct_available() == (sqp._slsqp_c is not None)
