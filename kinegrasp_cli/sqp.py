"""SLSQP driven directly: scipy's C routine, without ``minimize``'s per-call machinery.

scipy (1.16 on) implements Kraft's SLSQP in C (``scipy.optimize._slsqplib.slsqp``) and drives
it from Python in ``_minimize_slsqp``: a reverse-communication loop that asks for the objective
and constraints, or their gradients, at the routine's current point.  Around that loop
``minimize`` standardises the bounds and constraints (Python loops over the variables), wraps
the objective in a memoising ``ScalarFunction``, copies every point into an ``OptimizeResult``
for the callback and assembles the constraint arrays through lists of dicts.  On kinegrasp's
stages that machinery cost about as much as the C routine itself.

:func:`slsqp` is the same loop over the same routine, for what kinegrasp needs (bounds, exact
gradients, one equality and one inequality block): it hands the routine bitwise the same
numbers in the same order, so its iterates are scipy's own (the tests compare them).  The loop
is written against scipy's private interface, which scipy may change: it runs on the versions
it was checked on (``DIRECT_SCIPY``) and falls back to ``scipy.optimize.minimize`` on any
other, with the same results.  One thing the loop adds: a ``radius`` bounding every step (a
box around each iterate, renewed between iterations), which ``minimize`` cannot do; the
fallback runs without it.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np
import scipy
from scipy.optimize import Bounds, minimize

try:  # scipy >= 1.16: the C implementation and its reverse-communication entry point
    from scipy.optimize._slsqplib import slsqp as _slsqp_c
except ImportError:  # pragma: no cover - older scipy: the Fortran routine, another interface
    _slsqp_c = None

# scipy (major, minor) versions whose _slsqplib.slsqp interface this loop was checked against
# (1.16.3 and 1.17.1: bitwise the iterates of minimize(method="SLSQP"), tests/test_sqp.py).
DIRECT_SCIPY = ((1, 16), (1, 17))

EXIT_MODES = {
    0: "Optimization terminated successfully",
    1: "Function evaluation required (f & c)",
    2: "More equality constraints than independent variables",
    3: "More than 3*n iterations in LSQ subproblem",
    4: "Inequality constraints incompatible",
    5: "Singular matrix E in LSQ subproblem",
    6: "Singular matrix C in LSQ subproblem",
    7: "Rank-deficient equality constraint subproblem HFTI",
    8: "Positive directional derivative for linesearch",
    9: "Iteration limit reached",
}


def _scipy_version() -> tuple[int, int]:
    major, minor = scipy.__version__.split(".")[:2]
    return int(major), int(minor)


def direct_available() -> bool:
    """Whether :func:`slsqp` drives the C routine itself (else it calls ``minimize``)."""
    return _slsqp_c is not None and _scipy_version() in DIRECT_SCIPY


class SQPResult(NamedTuple):
    x: np.ndarray  # shape (n,), the routine's last point
    fun: float  # the objective there
    nit: int  # major iterations
    status: int  # scipy's exit mode (EXIT_MODES)
    message: str


Vector = Callable[[np.ndarray], np.ndarray]


def slsqp(fun: Callable[[np.ndarray], float], grad: Vector, x0: np.ndarray,
          lo: np.ndarray, hi: np.ndarray,
          ceq: Vector | None = None, jeq: Vector | None = None,
          cin: Vector | None = None, jin: Vector | None = None,
          maxiter: int = 100, ftol: float = 1e-6,
          callback: Callable[[np.ndarray], None] | None = None,
          direct: bool | None = None, radius: float | None = None) -> SQPResult:
    """Minimise fun(x) subject to ceq(x) = 0, cin(x) ≥ 0 and lo ≤ x ≤ hi, by SLSQP.

    The same as ``minimize(fun, x0, jac=grad, method="SLSQP", bounds=Bounds(lo, hi),
    constraints=[{"type": "eq", ...}, {"type": "ineq", ...}], callback=callback,
    options={"maxiter": maxiter, "ftol": ftol})``, iterate for iterate.  grad, jeq, jin: the
    exact derivatives (shapes (n,), (m_eq, n), (m_in, n)).  callback(x): after every major
    iteration, with a copy of the iterate; an exception it raises ends the solve (and
    propagates), as do those of the functions.  direct: None chooses by
    :func:`direct_available`; False forces ``minimize`` (the tests compare the two).
    radius: when given, no iteration moves any variable by more than radius: the routine's
    bounds are the box ``[x − radius, x + radius]`` around each iterate x, within lo..hi,
    renewed at every accepted iterate (before the next quadratic subproblem; the routine keeps
    no other record of them).  A trust region of fixed size on the quasi-Newton step; the
    solution is not confined (the box moves with the iterates).  ``minimize`` has no such
    option: the fallback (direct False) ignores it, and its iterates then differ.
    """
    if direct is None:
        direct = direct_available()
    if not direct:
        return _with_minimize(fun, grad, x0, lo, hi, ceq, jeq, cin, jin, maxiter, ftol, callback)
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    x = np.clip(np.asarray(x0, dtype=float).reshape(-1), lo, hi)
    n = x.size
    # (minimize sizes the constraints by evaluating them at the start, as here)
    meq = np.atleast_1d(ceq(x)).size if ceq is not None else 0
    mieq = np.atleast_1d(cin(x)).size if cin is not None else 0
    m = meq + mieq
    xl = np.where(np.isfinite(lo), lo, np.nan)  # the C routine marks a missing bound by NaN
    xu = np.where(np.isfinite(hi), hi, np.nan)

    def box(x):  # (finite everywhere: x ± radius bounds the open sides too)
        xl[:] = np.maximum(lo, x - radius)
        xu[:] = np.minimum(hi, x + radius)

    if radius is not None:
        box(x)
    state = {"acc": ftol, "alpha": 0.0, "f0": 0.0, "gs": 0.0, "h1": 0.0, "h2": 0.0, "h3": 0.0,
             "h4": 0.0, "t": 0.0, "t0": 0.0, "tol": 10.0 * ftol, "exact": 0, "inconsistent": 0,
             "reset": 0, "iter": 0, "itermax": int(maxiter), "line": 0, "m": m, "meq": meq,
             "mode": 0, "n": n}
    indices = np.zeros(max(m + 2 * n + 2, 1), dtype=np.int32)
    # scipy's worst-case workspace of the routine and its LSQ/LSEI/LDP/NNLS subproblems
    size = (n * (n + 1) // 2 + 3 * m * n - (m + 5 * n + 7) * meq + 9 * m + 8 * n * n + 35 * n
            + meq * meq + 28)
    if mieq == 0:
        size += 2 * n * (n + 1)
    buffer = np.zeros(max(size, 1))
    mult = np.zeros(max(1, m + 2 * n + 2))
    C = np.zeros((max(1, m), n), order="F")
    d = np.zeros(max(1, m))

    # The objective and its gradient are remembered for the last point, as minimize's
    # ScalarFunction does: the routine asks for the objective again at a point it has (and
    # functions with side effects, such as a patience counter, must see the same calls).
    memo = {"x": x.copy(), "f": None, "g": None}

    def objective(x):
        if not np.array_equal(x, memo["x"]):
            memo.update(x=x.copy(), f=None, g=None)
        if memo["f"] is None:
            memo["f"] = float(fun(x.copy()))
        return memo["f"]

    def gradient(x):
        if not np.array_equal(x, memo["x"]):
            memo.update(x=x.copy(), f=None, g=None)
        if memo["g"] is None:
            memo["g"] = np.atleast_1d(grad(x.copy()))
        return memo["g"]

    def constraints(x):
        if meq:
            d[:meq] = np.atleast_1d(ceq(x)).ravel()
        if mieq:
            d[meq:m] = np.atleast_1d(cin(x)).ravel()

    def normals(x):
        if meq:
            C[:meq] = np.atleast_2d(jeq(x))
        if mieq:
            C[meq:m] = np.atleast_2d(jin(x))

    fx, g = objective(x), gradient(x)
    normals(x)
    constraints(x)
    done = 0
    while True:
        _slsqp_c(state, fx, g, C, d, x, mult, xl, xu, buffer, indices)
        mode = state["mode"]
        if mode == 1:
            fx = objective(x)
            constraints(x)
        elif mode == -1:
            g = gradient(x)
            normals(x)
            if radius is not None:
                box(x)
        if state["iter"] > done and callback is not None:
            callback(x.copy())
        if abs(mode) != 1:
            break
        done = state["iter"]
    return SQPResult(x, fx, int(state["iter"]), int(mode), EXIT_MODES.get(int(mode), "unknown"))


def _with_minimize(fun, grad, x0, lo, hi, ceq, jeq, cin, jin, maxiter, ftol, callback) -> SQPResult:
    cons = []
    if ceq is not None:
        cons.append({"type": "eq", "fun": ceq, "jac": jeq})
    if cin is not None:
        cons.append({"type": "ineq", "fun": cin, "jac": jin})
    res = minimize(fun, x0, jac=grad, method="SLSQP", bounds=Bounds(lo, hi), constraints=cons,
                   callback=None if callback is None else (lambda xk: callback(xk)),
                   options={"maxiter": maxiter, "ftol": ftol})
    return SQPResult(np.asarray(res.x, dtype=float), float(res.fun), int(res.nit),
                     int(res.status), str(res.message))
