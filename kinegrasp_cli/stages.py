"""How a stage of a restart runs an NLP: phase-1 feasibility, the optimizer, the polish.

Every stage of :func:`kinegrasp_cli.solve.solve_restart` solves one :class:`GraspNLP` over a
subset of its variables with the functions here, and gets back a :class:`StageRun`: the point
reached and *why the run stopped* (:class:`StopReason`).  Nothing here raises for a numerical
outcome; a stop that must leave a foreign optimizer's loop from inside one of its callbacks (a
deadline, a target reached, a stall) is caught where the callback was installed and returned as
the run's stop reason.

=========================  ====================================================================
:func:`phase1`             least squares on the violations [1-16]: Newton steps near
                           feasibility, scipy's trust-region reflective algorithm from far
:func:`minimize`           SLSQP (or trust-constr) on the objective, with a stall stop and
                           optional target tests
:func:`run_stage`          phase 1, then (optionally) the optimizer, then a feasibility polish
=========================  ====================================================================
"""

from __future__ import annotations

import enum
import time
from collections.abc import Callable
from typing import NamedTuple

import numpy as np
from scipy.optimize import Bounds, NonlinearConstraint
from scipy.optimize import minimize as scipy_minimize

from .lsq import trust_region_reflective
from .problem import GraspNLP
from .settings import DEFAULT_SETTINGS, SolverSettings
from .sqp import slsqp


class StopReason(enum.Enum):
    """Why a stage's run stopped: the optimizer's own exit, or a test of ours."""

    CONVERGED = "converged"  # the optimizer's convergence test (SLSQP mode 0, trust-constr 1/2)
    FEASIBLE = "feasible"  # a phase-1-only stage reached (or got as near as it could) feasibility
    STALLED = "stalled"  # the best feasible iterate stopped improving (the stall test)
    TARGET_REACHED = "target_reached"  # the stage's ``good_enough`` test held
    PILOT_DONE = "pilot_done"  # a pilot run ended after its iterations
    INCOMPATIBLE = "incompatible"  # SLSQP mode 4: the linearised constraints are incompatible
    OUT_OF_REACH = "out_of_reach"  # the stage's ``hopeless`` test held
    ITERATION_LIMIT = "iteration_limit"  # the optimizer ran out of iterations
    NUMERICAL_FAILURE = "numerical_failure"  # a failed line search, a singular subproblem ...
    NON_FINITE = "non_finite"  # the optimizer returned a non-finite point (its last finite kept)
    TIMEOUT = "timeout"  # the restart's deadline passed


class StageRun(NamedTuple):
    """One stage's run.

    z: the point reached, in the NLP's variables, shape (nz,); None only when the deadline
    passed before the run's first evaluation (the stage's start point is then all there is).
    iterations: the optimizer's iterations (phase-1-only stages: phase 1's evaluations); None
    for a run that timed out.  drop: pilot runs only, the objective at the last iterate over
    that at the first.
    """

    z: np.ndarray | None
    stop: StopReason
    message: str
    iterations: int | None
    drop: float | None = None


class _Interrupt(Exception):
    """Leaves an optimizer's loop from inside one of its callbacks; never leaves this module
    (every function that installs such a callback catches it and returns a StageRun)."""

    def __init__(self, reason: StopReason, x: np.ndarray | None = None, drop: float | None = None):
        super().__init__(reason.value)
        self.reason, self.x, self.drop = reason, x, drop


class _Close(Exception):
    """Phase 1's trust region came within ``handover`` of feasibility at ``x``."""

    def __init__(self, x: np.ndarray):
        super().__init__("close")
        self.x = x


class _Subset:
    """An NLP seen through a subset ``free`` of its variables, the rest fixed at ``z_full``;
    evaluating past ``deadline`` interrupts with TIMEOUT.  Calling it evaluates in full
    (derivatives included); :meth:`values`, the values alone: what an optimizer's trial point
    needs (SLSQP asks for values first and for derivatives only at the points it accepts, and
    rejects most of its trial points: docs/speed.md)."""

    def __init__(self, nlp: GraspNLP, z_full: np.ndarray, free: np.ndarray, deadline: float):
        self.nlp, self.z_full, self.free, self.deadline = nlp, z_full.copy(), free, deadline

    def z(self, x: np.ndarray) -> np.ndarray:
        z = self.z_full.copy()
        z[self.free] = x
        return z

    def expired(self) -> bool:
        return time.monotonic() > self.deadline

    def __call__(self, x: np.ndarray):
        if self.expired():
            raise _Interrupt(StopReason.TIMEOUT)
        return self.nlp.evaluate(self.z(x))

    def values(self, x: np.ndarray):
        if self.expired():
            raise _Interrupt(StopReason.TIMEOUT)
        return self.nlp.values(self.z(x))


def _violation(ev) -> float:
    return max(float(np.max(np.abs(ev.ceq), initial=0.0)), float(-np.min(ev.cin, initial=0.0)))


class _StallWatch:
    """The stall test of :func:`minimize`, run after every iteration.

    Remembers the best iterate feasible to ``stall_violation``; stops (interrupts with STALLED)
    once it has improved by less than ``stall_rtol`` (relative) over the last
    ``stall_iterations`` iterations, unless the current iterate is infeasible and heading lower
    (``stall_lower`` below the best: on its way somewhere better).  ``pilot`` > 0: stops after
    that many iterations instead (PILOT_DONE).
    """

    def __init__(self, full: _Subset, x0: np.ndarray, settings: SolverSettings, stall: bool,
                 pilot: int):
        self.full, self.settings, self.stall, self.pilot = full, settings, stall, pilot
        self.last = x0
        self.history: list[float] = []
        self.best_f, self.best_x, self.improved = np.inf, None, 0

    def __call__(self, xk, *args) -> None:
        s = self.settings
        x = np.array(xk if not hasattr(xk, "x") else xk.x, dtype=float)
        self.last = x
        ev = self.full.values(x)
        self.history.append(ev.f)
        if self.pilot and len(self.history) >= self.pilot:
            h = self.history
            raise _Interrupt(StopReason.PILOT_DONE, x, h[-1] / h[0] if h[0] != 0.0 else 1.0)
        feasible = _violation(ev) <= s.stall_violation
        if feasible and ev.f < self.best_f:
            if (ev.f < self.best_f - s.stall_rtol * max(abs(self.best_f), 1e-12)
                    or self.best_x is None):
                self.improved = len(self.history)
            self.best_f, self.best_x = ev.f, x
        heading_lower = not feasible and ev.f < self.best_f - s.stall_lower * abs(self.best_f)
        if (self.stall and self.best_x is not None and not heading_lower
                and len(self.history) - self.improved >= s.stall_iterations):
            raise _Interrupt(StopReason.STALLED, self.best_x)


def minimize(nlp: GraspNLP, z0: np.ndarray, free: np.ndarray, method: str, max_iter: int,
             tol: float, deadline: float,
             good_enough: Callable[[np.ndarray], bool] | None = None,
             hopeless: Callable[[np.ndarray], bool] | None = None,
             pilot: int = 0, radius: float | None = None,
             settings: SolverSettings = DEFAULT_SETTINGS) -> StageRun:
    """Solve ``nlp`` over the variables ``free`` (index array), the rest fixed at ``z0``.

    good_enough: optional test of a full point z; the solve stops at the first objective
    evaluation where it holds (TARGET_REACHED: a stage that only needs to reach a target, not
    an optimum).  Such a stage has no stall stop: its way to the target may leave the feasible
    set for long.  hopeless: optional test, at every objective evaluation, that the target is
    out of reach (OUT_OF_REACH).  pilot: when > 0, stop after that many iterations
    (PILOT_DONE); the run's ``drop`` is then the objective at the last iterate over that at the
    first.  radius: SLSQP only: no iteration moves a variable of z by more than this (see
    :func:`kinegrasp_cli.sqp.slsqp`).
    """
    full = _Subset(nlp, z0, free, deadline)
    lo, hi = nlp.bounds()
    lo, hi = lo[free], hi[free]
    x0 = np.clip(z0[free], lo, hi)
    if full.expired():
        return StageRun(None, StopReason.TIMEOUT, "time limit reached", None)
    # SLSQP sees the objective divided by its value at x0, so that its identity-Hessian first
    # step and its tolerance depend neither on the objective's unit nor on how far above the
    # optimum a seed starts; trust-constr sees it as it is.
    f0 = max(abs(float(nlp.values(full.z(x0)).f)), 1e-6)
    scale = 1.0 / f0 if method == "slsqp" else 1.0

    def fun(x):
        ev = full.values(x)
        if good_enough is not None and good_enough(full.z(x)):
            raise _Interrupt(StopReason.TARGET_REACHED, x.copy())
        if hopeless is not None and hopeless(full.z(x)):
            raise _Interrupt(StopReason.OUT_OF_REACH, x.copy())
        return scale * ev.f

    def jac(x):
        return scale * full(x).df[free]

    def ceq(x):
        return full.values(x).ceq

    def jeq(x):
        return full(x).Jeq[:, free]

    def cin(x):
        return full.values(x).cin

    def jin(x):
        return full(x).Jin[:, free]

    watch = _StallWatch(full, x0, settings, good_enough is None, pilot)
    eq = (ceq, jeq) if nlp.n_eq else (None, None)
    ineq = (cin, jin) if nlp.n_in else (None, None)
    try:
        if method == "slsqp":
            ftol = settings.slsqp_ftol * min(f0, 1.0) * scale
            res = _slsqp_with_restarts(fun, jac, x0, lo, hi, eq, ineq, max_iter, ftol, watch,
                                       radius, settings.slsqp_restarts)
            stop = slsqp_stop(res)
        else:
            res = _trust_constr(fun, jac, x0, lo, hi, eq, ineq, max_iter, tol)
            stop = trust_constr_stop(res)
        x = np.asarray(res.x, dtype=float)
        message = str(res.message)
        iterations = int(getattr(res, "nit", 0) or 0)
        if (good_enough is None and watch.best_x is not None
                and not (np.all(np.isfinite(x))
                         and _violation(full.values(x)) <= settings.stall_violation)):
            # ended off the feasible set (iteration limit, failed line search): the best
            # feasible iterate it passed is the better answer
            x, message = watch.best_x, message + "; best feasible iterate kept"
        drop = None
    except _Interrupt as stop_:
        stop, drop = stop_.reason, stop_.drop
        x = stop_.x if stop_.x is not None else watch.last
        iterations = {StopReason.TARGET_REACHED: 0,
                      StopReason.TIMEOUT: None}.get(stop, len(watch.history))
        message = {
            StopReason.STALLED: (f"objective stalled: the best feasible iterate improved less "
                                 f"than {settings.stall_rtol:g} (relative) in "
                                 f"{settings.stall_iterations} iterations"),
            StopReason.OUT_OF_REACH: "target out of reach",
            StopReason.PILOT_DONE: "pilot run",
            StopReason.TARGET_REACHED: "target reached",
            StopReason.TIMEOUT: "time limit reached",
        }[stop]
    if not np.all(np.isfinite(x)):
        x, stop = watch.last, StopReason.NON_FINITE
        message = "non-finite iterate; " + message
    return StageRun(full.z(x), stop, message, iterations, drop)


def _slsqp_with_restarts(fun, jac, x0, lo, hi, eq, ineq, max_iter: int, ftol: float, callback,
                         radius: float | None, restarts: int):
    """SLSQP, restarted from its last iterate with a fresh Hessian after a failed line search
    (exit mode 8: usually a stale quasi-Newton Hessian), ``restarts`` times at most."""
    res = slsqp(fun, jac, x0, lo, hi, *eq, *ineq, maxiter=max_iter, ftol=ftol,
                callback=callback, radius=radius)
    nit = res.nit
    for _ in range(restarts):
        if res.status != 8 or nit >= max_iter or not np.all(np.isfinite(res.x)):
            break
        res = slsqp(fun, jac, np.clip(res.x, lo, hi), lo, hi, *eq, *ineq,
                    maxiter=max_iter - nit, ftol=ftol, callback=callback, radius=radius)
        nit += res.nit
    return res._replace(nit=nit)


def _trust_constr(fun, jac, x0, lo, hi, eq, ineq, max_iter: int, tol: float):
    """scipy's trust-constr on the same functions (tolerances from the problem's ``tol``)."""
    cons = []
    if eq[0] is not None:
        cons.append(NonlinearConstraint(eq[0], 0.0, 0.0, jac=eq[1]))
    if ineq[0] is not None:
        cons.append(NonlinearConstraint(ineq[0], 0.0, np.inf, jac=ineq[1]))
    return scipy_minimize(fun, x0, jac=jac, method="trust-constr", bounds=Bounds(lo, hi),
                          constraints=cons,
                          options={"maxiter": max_iter, "gtol": tol, "xtol": tol * 1e-3,
                                   "verbose": 0})


def slsqp_stop(res) -> StopReason:
    """The stop reason of a SLSQP result (scipy's exit modes, :data:`kinegrasp_cli.sqp.EXIT_MODES`).

    0 success, 4 the linearised constraints are incompatible, 9 the iteration limit; the
    others are numerical: 3, 5, 6, 7 the LSQ subproblem's (iteration limit, a singular matrix,
    rank deficiency), 8 the line search (mode 6 is not "infeasible": restarts ending on it
    were verified feasible).
    """
    mode = int(getattr(res, "status", -1))
    return {0: StopReason.CONVERGED, 9: StopReason.ITERATION_LIMIT,
            4: StopReason.INCOMPATIBLE}.get(mode, StopReason.NUMERICAL_FAILURE)


def trust_constr_stop(res) -> StopReason:
    """The stop reason of a trust-constr result (1, 2 converged, 0 the iteration limit)."""
    mode = int(getattr(res, "status", -1))
    if mode in (1, 2):
        return StopReason.CONVERGED
    if mode == 0:
        return StopReason.ITERATION_LIMIT
    return StopReason.NUMERICAL_FAILURE


def phase1(nlp: GraspNLP, z0: np.ndarray, free: np.ndarray, deadline: float,
           max_nfev: int = 200, settings: SolverSettings = DEFAULT_SETTINGS
           ) -> tuple[np.ndarray, int]:
    """Phase-1 feasibility: least squares on the constraint violations over ``free``.

    Residuals are the equality residuals and the hinge ``min(c, 0)`` of the inequalities
    (bounds are kept as bounds).  A start that is feasible already costs one evaluation; a start
    close to feasibility goes to :func:`newton_projection` (a few minimum-norm Gauss-Newton
    steps); whatever that leaves goes to the trust-region reflective least squares (scipy's
    algorithm, :func:`kinegrasp_cli.lsq.trust_region_reflective`), which makes steady progress
    from far away where SLSQP's line search tends to give up.  Past the deadline it returns
    the start (clipped to the bounds).  Returns the point and the number of evaluations.
    """
    ev = _Subset(nlp, z0, free, deadline)
    lo, hi = nlp.bounds()
    lo, hi = lo[free], hi[free]
    n0 = nlp.n_evaluations
    atol = settings.phase1_atol

    def residual(x):
        # (in full: the trust region and Newton's steps are mostly accepted, and an accepted
        # point's Jacobian is asked for next)
        e = ev(x)
        return np.concatenate([e.ceq, np.minimum(e.cin, 0.0)])

    def jacobian(x):
        e = ev(x)
        active = (e.cin < 0.0)[:, None]
        return np.vstack([e.Jeq[:, free], np.where(active, e.Jin[:, free], 0.0)])

    try:
        x, feasible = newton_projection(residual, jacobian, np.clip(z0[free], lo, hi), lo, hi,
                                        settings=settings)
        if feasible:
            return ev.z(x), nlp.n_evaluations - n0

        handover = settings.handover

        def res(x):
            r = residual(x)
            size = float(np.max(np.abs(r), initial=0.0))
            if size <= atol:
                # feasible to working precision: stop here (the trust region's own tolerances
                # are relative and would keep iterating on a residual of 1e-15)
                raise _Interrupt(StopReason.FEASIBLE, x.copy())
            if size <= handover:
                raise _Close(x.copy())
            return r

        # the trust region works from a strictly interior start
        span = np.where(np.isfinite(hi - lo), hi - lo, 1.0)
        for _ in range(2):
            x = np.clip(x, lo + 1e-9 * span, hi - 1e-9 * span)
            try:
                x = trust_region_reflective(res, jacobian, x, lo, hi, max_nfev=max_nfev,
                                            xtol=1e-12, ftol=settings.phase1_ftol, gtol=1e-12).x
                break
            except _Close as close:
                # near feasibility the trust region converges linearly; Newton steps finish
                # in two or three
                x, feasible = newton_projection(residual, jacobian, close.x, lo, hi,
                                                start=settings.handover, settings=settings)
                if feasible:
                    return ev.z(x), nlp.n_evaluations - n0
                handover = 0.0  # Newton did not finish: the trust region goes on alone
    except _Interrupt as stop:
        x = stop.x if stop.reason is StopReason.FEASIBLE else np.clip(z0[free], lo, hi)
    return ev.z(x), nlp.n_evaluations - n0


def newton_projection(residual: Callable[[np.ndarray], np.ndarray],
                      jacobian: Callable[[np.ndarray], np.ndarray], x: np.ndarray,
                      lo: np.ndarray, hi: np.ndarray, start: float | None = None,
                      settings: SolverSettings = DEFAULT_SETTINGS) -> tuple[np.ndarray, bool]:
    """Minimum-norm Gauss-Newton steps ``dx = −J⁺ r`` from a start near feasibility.

    Near a feasible point of an underdetermined system these converge quadratically, where the
    trust-region method spends ten or more evaluations on its radius.  Tried only from a start
    whose largest residual is below ``start`` (default ``settings.newton_start``).  Variables
    at a bound whose step would leave it are held.  Returns (the best point, whether it is
    feasible to ``settings.phase1_atol``); the caller goes on from there when it is not.
    """
    atol = settings.phase1_atol
    start = settings.newton_start if start is None else start
    r = residual(x)
    size = float(np.max(np.abs(r), initial=0.0))
    if size <= atol or size > start:
        return x, size <= atol
    for _ in range(settings.newton_steps):
        J = jacobian(x)
        dx = np.zeros_like(x)
        free = np.ones(x.size, dtype=bool)
        for _ in range(2):  # hold the variables the step would push through their bounds
            dx[free] = -np.linalg.lstsq(J[:, free], r, rcond=None)[0]
            dx[~free] = 0.0
            blocked = ((x <= lo) & (dx < 0.0)) | ((x >= hi) & (dx > 0.0))
            if not np.any(blocked & free):
                break
            free &= ~blocked
        step = 1.0
        for _ in range(settings.newton_halvings + 1):
            x_new = np.clip(x + step * dx, lo, hi)
            r_new = residual(x_new)
            size_new = float(np.max(np.abs(r_new), initial=0.0))
            if size_new < size:
                break
            step *= 0.5
        else:
            return x, False
        x, r, size = x_new, r_new, size_new
        if size <= atol:
            return x, True
    return x, False


def run_stage(nlp: GraspNLP, z: np.ndarray, free: np.ndarray, method: str, max_iter: int,
              tol: float, deadline: float, optimise: bool = True,
              good_enough: Callable[[np.ndarray], bool] | None = None,
              hopeless: Callable[[np.ndarray], bool] | None = None,
              radius: float | None = None,
              settings: SolverSettings = DEFAULT_SETTINGS) -> StageRun:
    """Phase-1 feasibility, then (optionally) the optimizer, then a feasibility polish.

    Without ``optimise`` the run stops FEASIBLE after phase 1 (whether or not it got there:
    the caller measures the violation), its iterations phase 1's evaluations.
    """
    z, nfev = phase1(nlp, z, free, deadline, settings=settings)
    if not optimise:
        return StageRun(z, StopReason.FEASIBLE, "phase-1 feasibility", nfev)
    return optimise_and_polish(nlp, z, free, method, max_iter, tol, deadline, good_enough,
                               hopeless, radius, settings=settings)


def optimise_and_polish(nlp: GraspNLP, z: np.ndarray, free: np.ndarray, method: str,
                        max_iter: int, tol: float, deadline: float,
                        good_enough: Callable[[np.ndarray], bool] | None = None,
                        hopeless: Callable[[np.ndarray], bool] | None = None,
                        radius: float | None = None,
                        settings: SolverSettings = DEFAULT_SETTINGS) -> StageRun:
    """The optimizer from z (after phase 1), then a short feasibility polish: SLSQP often
    stops a hair short of feasibility (a failed line search near the solution), and a few
    Gauss-Newton steps of phase 1 from its final point restore it."""
    run = minimize(nlp, z, free, method, max_iter, tol, deadline, good_enough, hopeless,
                   radius=radius, settings=settings)
    if run.stop is StopReason.TIMEOUT:
        return run
    z, _ = phase1(nlp, run.z, free, deadline, max_nfev=settings.polish_nfev, settings=settings)
    return StageRun(z, run.stop, run.message, run.iterations)


def add_iterations(a: int | None, b: int | None) -> int | None:
    """a + b, None counting as nothing (None only when both are)."""
    if a is None and b is None:
        return None
    return (a or 0) + (b or 0)


__all__ = ["StageRun", "StopReason", "minimize", "newton_projection", "optimise_and_polish",
           "phase1", "run_stage", "slsqp_stop", "trust_constr_stop"]
