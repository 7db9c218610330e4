"""One restart: staged initialisation, the scipy solves, status mapping and verification.

The paper initialised its second example "by introducing the constraints sequentially".
kinegrasp does the same for every restart (:func:`solve_restart`):

1. **Placement** (:func:`initial_placement`): an opposing finger and two opposing surface
   sites; the palm spans them from outside the object (with normal alignment, the hand is first
   shaped so that the pads face each other, :func:`facing_shape`, and the sites pinch across
   a principal axis of the object, drawn by the weights the problem's first restarts learned:
   :func:`axis_prior`).  Up to ``TOUCH_ATTEMPTS`` placements are drawn until one leads to a
   touching configuration (if none does, the closest goes on).
2. **Touch**: least squares (phase 1) of reachability, alignment and non-penetration [1-4],
   palm and fingers at once.
3. **Squeeze**: rigid statics at q^t with free contact forces, every contact pushing, no torque
   bounds and friction unbounded; the objective is the friction demand Σ (|f_t|/f_n)^(2p), so
   the contacts slide to where a squeeze balances with the least friction (until the demand
   is within μ, or has settled above it: :class:`_SqueezeWatch`).  Contacts that need more
   than μ send the restart back to step 1 (up to ``SQUEEZE_ATTEMPTS`` touching configurations
   in all); a restart none of whose squeezes balances within μ stops here and reports the one
   that needed the least friction (that is the diagnosis of a problem short of friction).
4. **Torque signs**: each loaded joint's torque sign under the squeeze forces fixes the lower
   bound [16] as the linear ``s_j τ_j ≥ τ^l`` from now on (the smooth ``τ² ≥ τ^l²`` has no
   gradient at τ = 0); then the least-energy balancing forces at that geometry
   (:func:`least_energy_forces`).
5. **Rigid statics** with the torque bounds: when the contacts are stiff next to the joints
   (:func:`stiff_contacts`, probed on the compliant seed of the stage's start), the optimizer
   minimises the rigid grasp's joint energy, next to which the compliant optimum lies;
   otherwise feasibility only (phase 1).  Its forces are in units of the start's
   (:func:`force_unit`).
6. **Compliant seed** (:func:`compliant_seed`): contact springs inverted, finger IK for q^g,
   q^r = q^g + K_q⁻¹ Jᵀ W.
7. **Full problem**: phase 1, the optimizer (SLSQP or trust-constr) on the objective (SLSQP
   stops at a stall of its best feasible iterate and returns it), a feasibility polish, and a
   longer polish if still short.  From the image of an optimised rigid grasp (stiff
   contacts), or when the contacts are stiff and the objective barely moves in the first
   iterations, the optimizer works on q^t relative to q^g instead (:func:`_compliant_stage`).
   Every phase 1 tries a few Gauss-Newton steps first (:func:`_newton_projection`) when it
   starts near feasibility, and hands over to them from the trust region once it gets
   there.
8. **Verification** from scratch (:mod:`kinegrasp_cli.verify`): only a verified point is
   feasible, whatever the optimizer said.

Every stage runs on the exact Jacobians of :mod:`kinegrasp_cli.problem`; a stage that cannot
reach feasibility ends the restart early (status ``infeasible`` with the reason), so the time
goes to the next restart.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import time
from collections.abc import Callable
from typing import NamedTuple

import numpy as np
from scipy.optimize import Bounds, NonlinearConstraint, minimize

from .geometry import least_aligned_axis, rotation_aligning, rotation_z, skew, skews, so3_exp
from .lsq import box_levenberg_marquardt, trust_region_reflective
from .model import Kinestatic
from .problem import GraspNLP, Layout, Stage
from .sqp import slsqp
from .verify import Grasp, Verification, verify_grasp


class Status(enum.IntEnum):
    """How a restart ended.  Feasibility is separate: it is decided by verification; a
    verified-feasible restart is never INFEASIBLE, nor a CONVERGED one infeasible."""

    CONVERGED = 0
    INFEASIBLE = 1
    ITERATION_LIMIT = 2
    NUMERICAL_FAILURE = 3
    TIMEOUT = 4
    CRASHED = 5


STATUS_NAMES = tuple(s.name.lower() for s in Status)


class RestartResult(NamedTuple):
    """One restart's outcome (never an exception).

    feasible: verified (max_violation <= tolerance).  grasp/verification are None only for a
    restart that crashed before producing a point.  friction_demand: max_c |f_t|/f_n of the
    squeeze stage, the friction this restart's contact geometry needed: that of the squeeze it
    went on from or, when none balanced within μ, the least of its squeezes' (NaN if none
    reached an equilibrium).
    stage_violations: per constraint group, the
    NLP's scaled violation at the final point (for the infeasibility diagnosis).
    pinches: (principal axis the placement pinched across, whether its squeeze balanced
    within μ) for each squeeze, when placements pinch across an axis (:func:`axis_prior`).
    """

    restart: int
    seed: int
    status: Status
    message: str
    feasible: bool
    objective: float
    max_violation: float
    iterations: int
    wall_time: float
    grasp: Grasp | None
    verification: Verification | None
    stage_violations: dict
    friction_demand: float = float("nan")
    pinches: tuple[tuple[int, bool], ...] = ()


# Fresh-Hessian restarts of SLSQP after a failed line search (exit mode 8).
SLSQP_RESTARTS = 3
# SLSQP sees each stage's objective divided by its value at the stage's start point (times
# OBJECTIVE_START), so that its identity-Hessian first step and its tolerance do not depend on
# the objective's unit or on how far above the optimum a seed starts (Example 1's compliant
# seeds start near 4 natural units, Allegro's near 1e4).
OBJECTIVE_START = 1.0
# SLSQP objective tolerance: absolute in the NLP's nondimensional objective, relative to the
# start value when that is below 1.  (Example 1, 32 restarts: 1e-9 and 1e-7 give the same
# optima to 1e-11, in 45 and 41 compliant-stage iterations per restart; most of the iterations
# saved are the stall test's, below.)
SLSQP_FTOL = 1e-7
BACKOFF = 1.0
# Scaled violation of the rigid-statics stage above which a restart stops early.
RIGID_ABORT = 1e-2
# Exponent p of the friction-demand objective Σ (|f_t|/f_n)^(2p): larger is closer to the max.
DEMAND_POWER = 4
# The squeeze stage stops once its friction demand is below this fraction of μ, and gives up
# when its best demand is above μ and has not fallen by SQUEEZE_PROGRESS (relative) in
# SQUEEZE_PATIENCE objective evaluations (:class:`_SqueezeWatch`) ...
SQUEEZE_TARGET = 1.0
# ... at a point feasible (friction aside) to this scaled violation; the polish that follows
# the optimizer makes it feasible to PHASE1_ATOL.  With 1e-9, which SLSQP's iterates rarely
# meet, a squeeze ran on to its least demand (Example 2: 0.375-0.394, 150-600 evaluations),
# at contacts that cost the compliant stage more energy.  Example 2, 64 restarts, seeds 0-3,
# 1e-4 against 1e-9 (target 0.9): as many verified (51, 46, 45, 46 against 51, 46, 45, 47),
# 5-15% more grasps per CPU-s, paired ratio of the optima 0.74, 0.82, 0.76, 0.59 (median
# 0.16-0.17 instead of 0.19-0.30 J); 1e-6 and 1e-5 0.96-0.98 and 0.61-0.82, 1e-3 0.56-0.73
# (seeds 2, 3).  Then a target of 1.0 against 0.9: 51, 46, 45, 47 verified against 51, 46,
# 45, 46, 7-20% faster, paired 0.85, 0.75, 0.73, 0.83 (0.97: 0.85, 0.78, 0.76, 0.94; 0.8:
# 1.35, 1.22).  The less a squeeze minimises the friction it needs, the less joint energy
# the grasp needs.  Example 1 and Allegro: the same grasps either way.
SQUEEZE_REACHED_VIOLATION = 1e-4
# The squeeze starts with its weakest contact pushing at SQUEEZE_START · F0 (its floor is F0).
# Example 2, 64 restarts, seeds 0-3: 95 of 256 verified (1.1: 100, 3 on seeds 0-1: 53 of
# 128), against 68 of 256 from initial_forces' own scale; Example 1 55 of 64 (57), Allegro 32
# of 32 (32).
SQUEEZE_START = 1.5
# The squeeze's SLSQP moves no variable (natural units) by more than SQUEEZE_STEP in one
# iteration (a box around each iterate: :func:`kinegrasp_cli.sqp.slsqp`).  Unbounded, 80% of
# its first trial steps on Example 2 were rejected by the line search (8 restarts: 2453 of
# 3051) and the squeeze slid the contacts far in few steps, to geometries the compliant
# stage then paid for.  Example 2, 64 restarts, seeds 0-3, with the pinch-axis prior: 57,
# 56, 55, 60 verified -> 61, 62, 60, 62; 2.76, 2.61, 2.15, 2.24 -> 3.32, 3.23, 2.39, 2.56
# grasps per CPU-s; paired ratios of the optima 0.868, 0.899, 0.813, 0.949, the median
# optimum 0.106-0.148 -> 0.068 J, the best the same.  Example 1: the same grasps; Allegro (32
# restarts): as many, paired 0.988, as fast.  The same box on every SLSQP stage: Example 2
# alike, Example 1 and Allegro 3-9% slower.  Seeds 4 and 5 (not used to choose): 58 -> 63 and
# 59 -> 62 verified, +24% and +25%, paired 0.880 and 0.868.  Every radius from 0.1 to 0.5
# verifies more restarts; the optima are sensitive to it (seeds 0 and 1: 0.2 paired 1.016 /
# 1.188, 0.5 1.137 / 0.969, median 0.148 J): docs/speed.md.
SQUEEZE_STEP = 0.3
SQUEEZE_PROGRESS = 0.01
SQUEEZE_PATIENCE = 100
# Touching configurations (each from up to TOUCH_ATTEMPTS placements) tried per restart until
# one's squeeze balances within μ.  A squeeze that fails is an early and cheap verdict on the
# contact geometry (Example 2: 180 ms, against 830 ms for a restart that goes on to a grasp),
# and a new placement is as likely to pass as the first.  Example 2, 64 restarts, seeds 0 and
# 1: 27 and 24 verified with 1, 51 and 46 with 3, 60 and 58 with 5, at 1.18 / 0.96, 1.11 /
# 0.97 and 1.13 / 1.03 verified grasps per CPU-s, the same optima (median and best).  A
# problem short of friction everywhere (configs/example2_paper.yaml) takes that many times
# longer to diagnose: 3 is the compromise.  A new placement does not pinch across an axis
# whose squeeze fell short (:func:`pinch_axis`): Example 2, 64 restarts, seeds 0-3, 58, 51, 51,
# 49 verified instead of 57, 49, 49, 44, 0-12% more grasps per CPU-s, paired ratios of the
# optima 0.95, 0.94, 0.97, 1.00 (a third of its placements pinch across the thin axis, and
# all of those squeezes fail).
SQUEEZE_ATTEMPTS = 3
# Placements tried per restart until one leads to a touching configuration (if none does, the
# closest goes on: later stages often repair it; on Allegro, whose fixed sites never all touch,
# they always do).  Example 1, 64 restarts: 73% verified with 3, 89% with 5, at the same
# verified grasps per CPU-second; Allegro, 32 restarts: 84%, 91% and 88% with 3, 5 and 8, at
# 0.82, 0.88 and 0.67 grasps per CPU-second.  A retried squeeze did not pay on Example 2 (as
# many grasps for twice the time).
TOUCH_ATTEMPTS = 5
# Without normal alignment: joint draws per placement until the tips do not cross.  Example 1,
# seed 0, 64 restarts: 87 of its 152 placements crossed and 85 of those did not touch; with
# the redraw, 73 placements (9 not touching), 22.1 → 26.0 grasps per CPU-s, the same optima.
UNCROSS_DRAWS = 8
# The placement's hand shape (:func:`facing_shape`): evaluations per try, and the relative
# cost reduction below which a try has converged.
FACING_NFEV = 60
FACING_FTOL = 1e-8
# Evaluations of the compliant seed's finger IK.
IK_NFEV = 30
# Function evaluations of the feasibility polish after each optimizer run.
POLISH_NFEV = 30
# Stall test of the optimizer (stages without a target): the best iterate feasible to
# STALL_VIOLATION (scaled) has improved by less than STALL_RTOL (relative) over the last
# STALL_ITERATIONS iterations, and the current iterate is feasible or its objective is not
# STALL_LOWER (relative) below that best.  The optimizer then stops and that best iterate is
# the result.  Seed 0: with 10 iterations instead of 30, Example 1 (64 restarts), Example 2
# (64) and Allegro (32) end at the same optima (median and best to 4 digits), Example 1 in
# 20 instead of 38 iterations per restart (its SLSQP finds its optimum within about ten, then
# creeps along at a violation near 1e-2); 5 gave no more.
STALL_ITERATIONS = 10
STALL_RTOL = 1e-6
# A best iterate within 1e-4 is polished to feasibility by the phase 1 that follows.  With
# 1e-6 Allegro's SLSQP rarely had one (its iterates creep at 1e-5 .. 1e-2) and ran to the
# iteration limit: 1e-4 gives 1.60-1.62 instead of 1.21 grasps per CPU-s (seeds 0, 1; 63 of
# 64 verified against 64, the same optima to 1%), and the same grasps on Examples 1 and 2
# (seeds 0-3).  1e-3 changed Example 2's (23 of 64 verified instead of 27, seed 0).
STALL_VIOLATION = 1e-4
STALL_LOWER = 1e-3
LONG_POLISH_NFEV = 200
# Largest scaled residual at which phase 1 counts a point as feasible and stops.
PHASE1_ATOL = 1e-11
# Phase 1 also stops when a trust-region step reduces the squared residual by less than this
# fraction: it has found a local least-squares minimum that is not feasible (an unreachable
# placement), and iterating on to 1e-12 cost Allegro's touch stage 770 evaluations per restart
# (190 at 1e-4, with as many restarts ending feasible).
PHASE1_FTOL = 1e-4


class _Timeout(Exception):
    pass


class _Feasible(Exception):
    """Phase 1 reached feasibility (to PHASE1_ATOL) at ``x``."""

    def __init__(self, x: np.ndarray):
        super().__init__("feasible")
        self.x = x


class _Stalled(_Feasible):
    """The optimizer is feasible and its objective has stopped improving, at ``x``."""


class _Close(_Feasible):
    """Phase 1's trust region came within HANDOVER of feasibility at ``x``."""


class _Pilot(_Feasible):
    """A pilot run ended after its iterations at ``x``; ``drop``: its objective's last value
    over its first."""

    def __init__(self, x: np.ndarray, drop: float):
        super().__init__(x)
        self.drop = drop


class _Hopeless(_Feasible):
    """A stage's target is out of reach (its ``hopeless`` test holds) at ``x``."""


class _Abort(Exception):
    """A stage showed the restart cannot become feasible; ``run`` is where it stopped."""

    def __init__(self, message: str, run: _Run):
        super().__init__(message)
        self.run = run


class _Run(NamedTuple):
    z: np.ndarray
    status: Status
    message: str
    iterations: int
    drop: float = math.nan  # pilot runs: the objective's last value over its first


class _Subset:
    """An NLP seen through a subset ``free`` of its variables, the rest fixed at ``z_full``;
    evaluating past ``deadline`` raises _Timeout.  Calling it evaluates in full (derivatives
    included); :meth:`values`, the values alone: what an optimizer's trial point needs.
    SLSQP asks for values first and for derivatives only at the points it accepts: 62% of
    its points on Example 2 and 42% on Example 1 are trials it rejects, and their values
    alone cost 0.33-0.48 of a full evaluation.  The same grasps (Examples 1 and 2, 64
    restarts: identical objectives), in 9% (Example 2, median of 3 paired runs) and about
    10% (Example 1, 6 runs) less CPU time.  (The trust region and Newton's steps in phase 1
    are mostly accepted, 37% rejected: there an accepted point would pay for its values
    twice, and phase 1 evaluates in full.)"""

    def __init__(self, nlp: GraspNLP, z_full: np.ndarray, free: np.ndarray, deadline: float):
        self.nlp, self.z_full, self.free, self.deadline = nlp, z_full.copy(), free, deadline

    def z(self, x: np.ndarray) -> np.ndarray:
        z = self.z_full.copy()
        z[self.free] = x
        return z

    def __call__(self, x: np.ndarray):
        if time.monotonic() > self.deadline:
            raise _Timeout
        return self.nlp.evaluate(self.z(x))

    def values(self, x: np.ndarray):
        if time.monotonic() > self.deadline:
            raise _Timeout
        return self.nlp.values(self.z(x))


def _minimize(nlp: GraspNLP, z0: np.ndarray, free: np.ndarray, method: str, max_iter: int,
              tol: float, deadline: float,
              good_enough: Callable[[np.ndarray], bool] | None = None,
              hopeless: Callable[[np.ndarray], bool] | None = None,
              pilot: int = 0, radius: float | None = None) -> _Run:
    """Solve ``nlp`` over the variables ``free`` (index array), the rest fixed at ``z0``.

    good_enough: optional test of a full point z; the solve stops at the first objective
    evaluation where it holds (a stage that only needs to reach a target, not an optimum).
    Such a stage has no stall stop: its way to the target may leave the feasible set for long.
    hopeless: optional test, at every objective evaluation, that the target is out of reach;
    the solve then stops with status INFEASIBLE at that point.
    pilot: when > 0, stop after that many iterations; the run's ``drop`` is then the
    objective at the last iterate over that at the first.
    radius: SLSQP only: no iteration moves a variable of z by more than this (see
    :func:`kinegrasp_cli.sqp.slsqp`).
    """
    full = _Subset(nlp, z0, free, deadline)
    lo, hi = nlp.bounds()
    lo, hi = lo[free], hi[free]
    x0 = np.clip(z0[free], lo, hi)
    # SLSQP: the objective is OBJECTIVE_START at x0 (see there); trust-constr as it is.
    f0 = max(abs(float(full.values(x0).f)), 1e-6)
    scale = OBJECTIVE_START / f0 if method == "slsqp" else 1.0

    def fun(x):
        ev = full.values(x)
        if good_enough is not None and good_enough(full.z(x)):
            raise _Feasible(x.copy())
        if hopeless is not None and hopeless(full.z(x)):
            raise _Hopeless(x.copy())
        return scale * ev.f

    def jac(x):
        ev = full(x)
        return scale * ev.df[free]

    def ceq(x):
        return full.values(x).ceq

    def jeq(x):
        return full(x).Jeq[:, free]

    def cin(x):
        return full.values(x).cin

    def jin(x):
        return full(x).Jin[:, free]

    last = {"x": x0}
    drop = math.nan
    history: list[float] = []
    # The best feasible iterate (to STALL_VIOLATION): its objective, point and iteration, and
    # the iteration of the last improvement by more than STALL_RTOL.
    best = {"f": np.inf, "x": None, "improved": 0}

    def violation(ev) -> float:
        return max(float(np.max(np.abs(ev.ceq), initial=0.0)), float(-np.min(ev.cin, initial=0.0)))

    def remember(xk, *args):
        x = np.array(xk if not hasattr(xk, "x") else xk.x, dtype=float)
        last["x"] = x
        # Stop once the best feasible objective has not improved for STALL_ITERATIONS: SLSQP on
        # these problems often creeps along the constraint manifold, or wanders off and back,
        # for hundreds of iterations after it has found its optimum.
        ev = full.values(x)
        history.append(ev.f)
        if pilot and len(history) >= pilot:
            raise _Pilot(x, history[-1] / history[0] if history[0] != 0.0 else 1.0)
        feasible = violation(ev) <= STALL_VIOLATION
        if feasible and ev.f < best["f"]:
            if ev.f < best["f"] - STALL_RTOL * max(abs(best["f"]), 1e-12) or best["x"] is None:
                best["improved"] = len(history)
            best["f"], best["x"] = ev.f, x
        # An infeasible iterate well below the best feasible objective is on its way somewhere
        # better (Example 2's compliant stage: stopping there lost its best optima, 0.15 J ->
        # 0.20 J); one at about the same objective is creeping (Example 1).
        heading_lower = not feasible and ev.f < best["f"] - STALL_LOWER * abs(best["f"])
        if (good_enough is None and best["x"] is not None and not heading_lower
                and len(history) - best["improved"] >= STALL_ITERATIONS):
            raise _Stalled(best["x"])

    try:
        if method == "slsqp":
            ftol = SLSQP_FTOL * min(f0, 1.0) * scale
            eq = (ceq, jeq) if nlp.n_eq else (None, None)
            ineq = (cin, jin) if nlp.n_in else (None, None)
            res = slsqp(fun, jac, x0, lo, hi, *eq, *ineq, maxiter=max_iter, ftol=ftol,
                        callback=remember, radius=radius)
            nit = res.nit
            # A failed line search usually means a stale quasi-Newton Hessian: restart from the
            # last iterate with a fresh one (a few times at most).
            for _ in range(SLSQP_RESTARTS):
                if res.status != 8 or nit >= max_iter or not np.all(np.isfinite(res.x)):
                    break
                res = slsqp(fun, jac, np.clip(res.x, lo, hi), lo, hi, *eq, *ineq,
                            maxiter=max_iter - nit, ftol=ftol, callback=remember,
                            radius=radius)
                nit += res.nit
            res = res._replace(nit=nit)
            status = _slsqp_status(res)
        else:
            cons = []
            if nlp.n_eq:
                cons.append(NonlinearConstraint(ceq, 0.0, 0.0, jac=jeq))
            if nlp.n_in:
                cons.append(NonlinearConstraint(cin, 0.0, np.inf, jac=jin))
            res = minimize(fun, x0, jac=jac, method="trust-constr", bounds=Bounds(lo, hi),
                           constraints=cons,
                           options={"maxiter": max_iter, "gtol": tol, "xtol": tol * 1e-3,
                                    "verbose": 0})
            status = _trust_status(res)
        x = np.asarray(res.x, dtype=float)
        message = str(res.message)
        iterations = int(getattr(res, "nit", 0) or 0)
        if (good_enough is None and best["x"] is not None
                and not (np.all(np.isfinite(x)) and violation(full.values(x)) <= STALL_VIOLATION)):
            # ended off the feasible set (iteration limit, failed line search): the best
            # feasible iterate it passed is the better answer
            x, message = best["x"], message + "; best feasible iterate kept"
    except _Stalled as done:
        x, status = done.x, Status.CONVERGED
        message = (f"objective stalled: the best feasible iterate improved less than "
                   f"{STALL_RTOL:g} (relative) in {STALL_ITERATIONS} iterations")
        iterations = len(history)
    except _Hopeless as stop:
        x, status, message, iterations = stop.x, Status.INFEASIBLE, "target out of reach", len(history)
    except _Pilot as stop:
        x, status, message, iterations = stop.x, Status.CONVERGED, "pilot run", len(history)
        drop = stop.drop
    except _Feasible as done:
        x, status, message, iterations = done.x, Status.CONVERGED, "target reached", 0
    except _Timeout:
        x, status, message, iterations = last["x"], Status.TIMEOUT, "time limit reached", -1
    if not np.all(np.isfinite(x)):
        x, status = last["x"], Status.NUMERICAL_FAILURE
        message = "non-finite iterate; " + message
    return _Run(full.z(x), status, message, iterations, drop)


def _phase1(nlp: GraspNLP, z0: np.ndarray, free: np.ndarray, deadline: float,
            max_nfev: int = 200) -> tuple[np.ndarray, int]:
    """Phase-1 feasibility: least squares on the constraint violations over ``free``.

    Residuals are the equality residuals and the hinge ``min(c, 0)`` of the inequalities
    (bounds are kept as bounds).  A start that is feasible already costs one evaluation; a start
    close to feasibility goes to :func:`_newton_projection` (a few minimum-norm Gauss-Newton
    steps); whatever that leaves goes to the trust-region reflective least squares (scipy's
    algorithm, :func:`kinegrasp_cli.lsq.trust_region_reflective`), which makes steady progress
    from far away where SLSQP's line search tends to give up.  Returns the point and the number
    of evaluations.
    """
    ev = _Subset(nlp, z0, free, deadline)
    lo, hi = nlp.bounds()
    lo, hi = lo[free], hi[free]
    n0 = nlp.n_evaluations

    def residual(x):
        # (in full: the trust region and Newton's steps are mostly accepted, and an accepted
        # point's Jacobian is asked for next; the values alone first made Example 1 slower)
        e = ev(x)
        return np.concatenate([e.ceq, np.minimum(e.cin, 0.0)])

    def jacobian(x):
        e = ev(x)
        active = (e.cin < 0.0)[:, None]
        return np.vstack([e.Jeq[:, free], np.where(active, e.Jin[:, free], 0.0)])

    try:
        x, feasible = _newton_projection(residual, jacobian, np.clip(z0[free], lo, hi), lo, hi)
        if feasible:
            return ev.z(x), nlp.n_evaluations - n0

        handover = HANDOVER

        def res(x):
            r = residual(x)
            size = float(np.max(np.abs(r), initial=0.0))
            if size <= PHASE1_ATOL:
                # feasible to working precision: stop here (the trust region's own tolerances are
                # relative and would keep iterating on a residual of 1e-15)
                raise _Feasible(x.copy())
            if size <= handover:
                raise _Close(x.copy())
            return r

        # the trust region works from a strictly interior start
        span = np.where(np.isfinite(hi - lo), hi - lo, 1.0)
        for _ in range(2):
            x = np.clip(x, lo + 1e-9 * span, hi - 1e-9 * span)
            try:
                x = trust_region_reflective(res, jacobian, x, lo, hi, max_nfev=max_nfev,
                                            xtol=1e-12, ftol=PHASE1_FTOL, gtol=1e-12).x
                break
            except _Close as close:
                # near feasibility the trust region converges linearly (a factor of about 4
                # per two evaluations on Example 1); Newton steps finish in two or three
                x, feasible = _newton_projection(residual, jacobian, close.x, lo, hi,
                                                 start=HANDOVER)
                if feasible:
                    return ev.z(x), nlp.n_evaluations - n0
                handover = 0.0  # Newton did not finish: the trust region goes on alone
    except _Feasible as done:
        x = done.x
    except _Timeout:
        x = np.clip(z0[free], lo, hi)
    return ev.z(x), nlp.n_evaluations - n0


# Phase 1 hands over from the trust region to Newton projection once the largest residual is
# below this.
HANDOVER = 1e-3
# Newton projection: tried from a start whose largest residual is below NEWTON_START; at most
# NEWTON_STEPS steps, each halved at most NEWTON_HALVINGS times until the residual decreases.
NEWTON_START = 1e-2
NEWTON_STEPS = 8
NEWTON_HALVINGS = 3


def _newton_projection(residual: Callable[[np.ndarray], np.ndarray],
                       jacobian: Callable[[np.ndarray], np.ndarray], x: np.ndarray,
                       lo: np.ndarray, hi: np.ndarray,
                       start: float = NEWTON_START) -> tuple[np.ndarray, bool]:
    """Minimum-norm Gauss-Newton steps ``dx = −J⁺ r`` from a start near feasibility.

    Near a feasible point of an underdetermined system these converge quadratically, where the
    trust-region method spends ten or more evaluations on its radius.  Variables at a bound
    whose step would leave it are held.  Returns (the best point, whether it is feasible to
    PHASE1_ATOL); the caller goes on from there when it is not.
    """
    r = residual(x)
    size = float(np.max(np.abs(r), initial=0.0))
    if size <= PHASE1_ATOL or size > start:
        return x, size <= PHASE1_ATOL
    for _ in range(NEWTON_STEPS):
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
        for _ in range(NEWTON_HALVINGS + 1):
            x_new = np.clip(x + step * dx, lo, hi)
            r_new = residual(x_new)
            size_new = float(np.max(np.abs(r_new), initial=0.0))
            if size_new < size:
                break
            step *= 0.5
        else:
            return x, False
        x, r, size = x_new, r_new, size_new
        if size <= PHASE1_ATOL:
            return x, True
    return x, False


class _SqueezeWatch:
    """The squeeze stage's two tests of a point z, sharing one friction-demand evaluation.

    ``reached``: feasible (friction aside, to SQUEEZE_REACHED_VIOLATION) with a demand below
    SQUEEZE_TARGET · μ.
    ``stuck``: the best demand so far is above μ and has not fallen by SQUEEZE_PROGRESS in
    SQUEEZE_PATIENCE evaluations.  Measured on Example 2 (μ 0.45): a squeeze either reaches
    its target or settles within about a hundred evaluations on a plateau above μ (0.51: a
    pinch across the thin axis, off its centre), where it used to spend up to 1700 more.
    """

    def __init__(self, model: Kinestatic, nlp: GraspNLP):
        self.model, self.nlp = model, nlp
        self.best, self.calls, self.since = np.inf, 0, 0
        self._key, self._demand = None, np.inf

    def demand(self, z: np.ndarray) -> float:
        key = z.tobytes()
        if key != self._key:
            self._key, self._demand = key, friction_demand(self.nlp, self.nlp.y_from_z(z))
        return self._demand

    def reached(self, z: np.ndarray) -> bool:
        return (self.demand(z) <= SQUEEZE_TARGET * self.model.mu
                and self.nlp.worst_violation(z)[1] <= SQUEEZE_REACHED_VIOLATION)

    def stuck(self, z: np.ndarray) -> bool:
        self.calls += 1
        demand = self.demand(z)
        if demand < (1.0 - SQUEEZE_PROGRESS) * self.best:
            self.best, self.since = demand, self.calls
        return self.best > self.model.mu and self.calls - self.since >= SQUEEZE_PATIENCE


def _slsqp_status(res) -> Status:
    # scipy SLSQP exit modes (sqp.EXIT_MODES): 0 success, 4 the linearised inequalities are
    # incompatible, 9 iteration limit; the others are numerical: 3, 5, 6, 7 the LSQ
    # subproblem's (iteration limit, a singular matrix, rank deficiency), 8 the line search.
    # (Mode 6 was reported "infeasible" until 15 December: a parallel gripper's restarts
    # ended on it at verified-feasible grasps, "infeasible" beside "8 of 8 verified".)
    mode = int(getattr(res, "status", -1))
    if mode == 0:
        return Status.CONVERGED
    if mode == 9:
        return Status.ITERATION_LIMIT
    if mode == 4:
        return Status.INFEASIBLE
    return Status.NUMERICAL_FAILURE


def _trust_status(res) -> Status:
    mode = int(getattr(res, "status", -1))
    if mode in (1, 2):
        return Status.CONVERGED
    if mode == 0:
        return Status.ITERATION_LIMIT
    return Status.NUMERICAL_FAILURE


# ------------------------------------------------------------------------------ initialisation
class Placement(NamedTuple):
    R0: np.ndarray  # (3, 3)
    y0: np.ndarray  # full physical vector (q^g, q^r copied from q^t)
    align_axes: np.ndarray  # (n, 3)
    axis: int = -1  # the principal axis it pinches across (-1: none drawn)


def _axis_pinch(model: Kinestatic) -> bool:
    """Whether placements put the thumb's site on a principal axis of the object (normal
    alignment, a spatial object, a thumb opposing two or more fingers)."""
    return model.alignment and not model.planar and model.n >= 3


def pinches_across_axes(model: Kinestatic) -> bool:
    """Whether the axis a placement pinches across is a random draw that matters: an axis
    pinch (:func:`_axis_pinch`) with a site that is not fixed."""
    return _axis_pinch(model) and any(g is None for g in model.gamma_fixed)


# The restarts that learn which pinch axes balance (:func:`axis_prior`): restarts 0 to
# PRIOR_RESTARTS - 1 of a problem draw the axis uniformly, and the later ones by what those
# found.  On Example 2 the axis decides most outcomes: of 109 squeezes (64 restarts, seed 0)
# those ending across the 80 mm axis balanced within μ 55 times in 64, across the thin axis
# never in 45.  (8: about 14 squeezes on Example 2, enough to tell its balancing axis, for an
# eighth of its 64 restarts drawn uniformly; not tuned.)
PRIOR_RESTARTS = 8


def axis_prior(results) -> tuple[float, float, float] | None:
    """Weights for drawing the pinch axis, from the squeezes of ``results`` (RestartResult,
    normally the first PRIOR_RESTARTS restarts): the square of ``(s_k + 1/2) / (n_k + 1)``
    for axis k (n_k squeezes across it, s_k of them within μ: the estimate of its chance to
    balance), normalised; None when none pinched.  Example 2, seeds 0-3: (0.04, 0.93, 0.03),
    (0.06, 0.91, 0.03), (0.10, 0.88, 0.02), (0.15, 0.83, 0.02).  Squared, against the
    estimates themselves ((0.15, 0.72, 0.13) on seed 0), 64 restarts, one worker, seeds 0-3:
    228 instead of 219 verified (uniform draws: 205), 1.86 instead of 1.74 grasps per CPU-s
    (1.60); seeds 10 and 11, squared against uniform: 115 against 109, 1.89 against 1.65."""
    n, ok = np.zeros(3), np.zeros(3)
    for r in results:
        for k, balanced in r.pinches:
            n[k] += 1
            ok[k] += balanced
    if not n.any():
        return None
    w = ((ok + 0.5) / (n + 1.0)) ** 2
    return tuple(float(x) for x in w / w.sum())


def initial_placement(model: Kinestatic, rng: np.random.Generator,
                      avoid: frozenset = frozenset(), prior=None) -> Placement:
    """Stage 1: contact sites that oppose each other, and a palm pose that reaches for them.

    Each restart draws an opposing finger (a "thumb"; weights favour fingertips far from the
    others at the neutral configuration, :func:`~kinegrasp_cli.model.opposition_weights`) to
    oppose the rest.  It samples the thumb's site ``p_A`` on the surface (within its region;
    with normal alignment, where a principal axis of the object pierces it), casts a ray along
    the inward normal to the far side for the site ``p_B`` of the other fingers, turns the palm
    (random roll about the axis) so that the hand's opposition axis (thumb tip → centroid of
    the other tips) runs from ``p_A`` to ``p_B`` and places it so that the fingertips'
    midpoint sits between the two sites.  The other fingers' sites are spread around ``p_B``
    like their fingertips.  Joints start at a random perturbation
    of the neutral configuration (without normal alignment, drawn again while the tips cross:
    :func:`_crossed`).  ``avoid``: principal axes (0, 1, 2) not to pinch across (those whose
    squeeze this restart found short of friction; all three allowed again if it names all).
    ``prior``: weights of the three axes (:func:`axis_prior`), None for a uniform draw.
    """
    hand, surface, planar, table = model.hand, model.surface, model.planar, model.table
    lo, hi = hand.lower, hand.upper
    half = np.where(np.isfinite(hi - lo), 0.5 * (hi - lo), 0.5)

    def draw():
        qt = np.clip(hand.neutral() + 0.5 * half * rng.uniform(-1.0, 1.0, size=model.m), lo, hi)
        return qt, hand.kinematics(qt)

    qt, kin = draw()
    A = int(rng.choice(model.n, p=model.opposition))
    B = tuple(c for c in range(model.n) if c != A) or (A,)
    if not model.alignment and B[0] != A:
        # Without alignment the hand keeps the drawn shape, and the palm is turned by the tips:
        # tips that have crossed (finger A's beyond the others', seen from the finger roots;
        # Example 1's mid-range shape does) would reach each other's sides of the object.
        for _draw in range(UNCROSS_DRAWS):
            if not _crossed(hand, kin, A, B):
                break
            qt, kin = draw()
    tip_A = kin.p_HC[A]
    tips_B = kin.p_HC[list(B)]
    mid_B = tips_B.mean(axis=0)
    opp_H = mid_B - tip_A
    opp_H /= max(float(np.linalg.norm(opp_H)), 1e-12)

    # Sites: the thumb's within its region, the others' across the object.
    cand = table.candidates(model.gamma_bounds[A], model.gamma_fixed[A], surface)
    axis_pinch = _axis_pinch(model)  # (B then holds two fingers or more)
    k_ax = -1
    if axis_pinch:
        # Head-on pads balance best across a principal axis of the object: put the opposing
        # site where the inward normal is (close to) ∓e_k.  Every placement does so since the
        # sites drawn anywhere for half of them mostly landed on Example 2's flat faces, a pinch
        # across the thin axis that never balanced within μ (seed 0: 32 of 32 such squeezes
        # failed, 4 of 28 across the 80 mm axis).  Example 2, 64 restarts, seeds 0-3: 57, 49,
        # 49, 44 verified instead of 51, 46, 45, 47, at 1.38, 1.28, 1.15, 1.10 instead of 1.20,
        # 1.11, 1.07, 1.18 grasps per CPU-s, paired ratios of the optima 0.90, 1.04, 1.05, 0.76.
        allowed = [k for k in range(3) if k not in avoid] or [0, 1, 2]
        w = np.array([prior[k] for k in allowed]) if prior is not None else None
        if w is not None and w.sum() > 0.0:
            k_ax = int(allowed[int(rng.choice(len(allowed), p=w / w.sum()))])
        elif avoid:  # axes whose pinch this restart has squeezed short of friction already
            k_ax = int(rng.choice(allowed))
        else:
            k_ax = int(rng.integers(3))
        want = np.zeros(3)
        want[k_ax] = rng.choice((-1.0, 1.0))
        kA = table.nearest(-want * model.L, want, model.L, cand)
    else:
        kA = int(rng.choice(cand))
    g_A = table.gammas[kA] if model.gamma_fixed[A] is None else model.gamma_fixed[A]
    p_A, m_A = surface.points(g_A), surface.normals(g_A)
    p_B = far_side(surface, p_A, m_A, model.L)
    axis = p_B - p_A
    axis /= max(float(np.linalg.norm(axis)), 1e-12)
    if model.alignment and len(B) and B[0] != A:
        # With normal alignment the pads must face the surface head-on: shape the hand so that
        # the opposing pad faces the others across the sites' distance, then turn it so that
        # the opposing pad's normal is the inward normal at its site.
        qt = facing_shape(model, rng, A, B, float(np.linalg.norm(p_B - p_A)))
        kin = hand.kinematics(qt)
        tip_A, tips_B = kin.p_HC[A], kin.p_HC[list(B)]
        mid_B = tips_B.mean(axis=0)
        u_A = kin.u_HC[A]
        if planar:
            theta = math.atan2(m_A[1], m_A[0]) - math.atan2(u_A[1], u_A[0])
            R = rotation_z(theta)
        else:
            R = rotation_aligning(u_A, m_A)
            roll = rng.uniform(-math.pi, math.pi)
            if axis_pinch:
                # and the other fingers side by side along the longest remaining object axis
                spread = R @ (tips_B[-1] - tips_B[0])
                spread -= (spread @ m_A) * m_A
                axes_left = [i for i in range(3) if i != k_ax]
                longest = max(axes_left, key=lambda i: model.spec.object.semi_axes[i])
                target = np.eye(3)[longest] * rng.choice((-1.0, 1.0))
                if np.linalg.norm(spread) > 1e-9:
                    sp = spread / np.linalg.norm(spread)
                    roll = math.atan2(float(m_A @ np.cross(sp, target)), float(sp @ target))
            R = so3_exp(roll * m_A) @ R
        t = p_A - R @ tip_A
        # the other fingers' sites: nearest to where their tips are, normals matching the pads
        return _placement(model, rng, A, B, qt, kin, R, t, g_A, R @ mid_B + t,
                          theta if planar else 0.0)._replace(axis=k_ax)
    if planar:
        theta = math.atan2(axis[1], axis[0]) - math.atan2(opp_H[1], opp_H[0])
        R = rotation_z(theta)
    else:
        roll = rng.uniform(-math.pi, math.pi)
        R = so3_exp(roll * axis) @ rotation_aligning(opp_H, axis)
    # Back the palm off along its approach direction (palm → fingertips, orthogonal to the
    # opposition axis) until the fingertips sit in front of the object, not inside it: least
    # squares then closes the fingers around the object rather than through it.
    mid_tips = 0.5 * (tip_A + mid_B)
    a_H = mid_tips - (mid_tips @ opp_H) * opp_H
    a_W = R @ (a_H / max(float(np.linalg.norm(a_H)), 1e-12))
    extent = float(np.max(table.points @ a_W)) - float((0.5 * (p_A + p_B)) @ a_W)
    t = 0.5 * (p_A + p_B) - R @ mid_tips - BACKOFF * max(extent, 0.0) * a_W
    return _placement(model, rng, A, B, qt, kin, R, t, g_A, p_B, theta if planar else 0.0)


def _crossed(hand, kin, A: int, B: tuple[int, ...]) -> bool:
    """Whether finger A's tip lies beyond the other fingers' tips as seen along the line from
    A's root (its first chain point) to theirs: their chains then cross."""
    roots = [kin.p_HR[np.flatnonzero(hand.chain_finger == c)[0]]
             if np.any(hand.chain_finger == c) else kin.p_HC[c] for c in (A, *B)]
    along = np.mean(roots[1:], axis=0) - roots[0]
    return float((kin.p_HC[list(B)].mean(axis=0) - kin.p_HC[A]) @ along) < 0.0


def _placement(model: Kinestatic, rng, A: int, B: tuple[int, ...], qt, kin, R, t, g_A, p_B,
               theta: float) -> Placement:
    """Assemble a placement: the other fingers' sites spread around ``p_B`` like their tips."""
    surface, planar, table = model.surface, model.planar, model.table
    tips_B = kin.p_HC[list(B)]
    mid_B = tips_B.mean(axis=0)
    gam: list[np.ndarray] = [np.zeros(0)] * model.n
    gam[A] = np.asarray(g_A, dtype=float)
    m_B = surface.normals(surface.gamma_from_point(p_B))
    for c, tip in zip(B, tips_B):
        if model.gamma_fixed[c] is not None:
            gam[c] = model.gamma_fixed[c]
            continue
        offset = R @ (tip - mid_B)
        offset -= (offset @ m_B) * m_B
        want_u = (R @ kin.u_HC[c]) if model.alignment else None
        k = table.nearest(p_B + offset, want_u, model.L,
                          table.candidates(model.gamma_bounds[c], None, surface))
        gam[c] = table.gammas[k]

    lay = Layout(planar, model.m, tuple(0 if g is not None else surface.dim for g in model.gamma_fixed),
                 model.torsion)
    y = np.zeros(lay.size)
    y[lay.trans] = t[: 2 if planar else 3]
    if planar:
        y[lay.rot] = theta
    y[lay.qt] = qt
    y[lay.qg] = qt
    y[lay.qr] = qt
    axes = np.zeros((model.n, 3))
    for c in range(model.n):
        sl = lay.gamma[c]
        if sl.stop > sl.start:
            y[sl] = gam[c]
        axes[c] = least_aligned_axis(surface.normals(np.asarray(gam[c], dtype=float)))
    return Placement(np.eye(3) if planar else R, y, axes)


def facing_shape(model: Kinestatic, rng: np.random.Generator, A: int, B: tuple[int, ...],
                 span: float, tries: int = 3) -> np.ndarray:
    """A joint configuration whose opposing pad (finger A) faces the pads of fingers B.

    Least squares on ``u_A + u_c = 0`` and ``(p_c − p_A)·u_A = span`` for c in B (pads
    antiparallel, tips ``span`` apart along the opposing pad's normal), within joint limits,
    from random starts; the best of ``tries``.  Shape (m,).
    """
    hand = model.hand
    lo, hi = hand.lower, hand.upper
    lo_f = np.where(np.isfinite(lo), lo, -math.pi)
    hi_f = np.where(np.isfinite(hi), hi, math.pi)
    scale = 1.0 / model.L

    sep = model.min_separation
    pairs = [(c, d) for i, c in enumerate(B) for d in B[i + 1:]] if sep > 0 else []

    def fun(q):
        """Residuals and their Jacobian, shape (p,) and (p, m), from one kinematics call."""
        k = hand.kinematics(q, chains=False)
        uA, pA = k.u_HC[A], k.p_HC[A]
        du = -(skews(k.u_HC) @ k.Jw_HL)  # (n, 3, m)
        r = [k.u_HC[c] + uA for c in B]
        rows = [du[c] + du[A] for c in B]
        r.append(np.array([scale * ((k.p_HC[c] - pA) @ uA - span) for c in B]))
        rows.append(np.array([scale * ((k.J_HC[c] - k.J_HC[A]).T @ uA + du[A].T @ (k.p_HC[c] - pA))
                              for c in B]))
        if pairs:  # the other fingers' tips at least min_separation apart (hinge)
            hinge, dhinge = [], []
            for c, d in pairs:
                diff = k.p_HC[c] - k.p_HC[d]
                dist = float(np.linalg.norm(diff))
                active = 0.0 < dist < sep
                hinge.append(scale * (dist - sep) if active else 0.0)
                dhinge.append(scale * (diff / dist) @ (k.J_HC[c] - k.J_HC[d]) if active
                              else np.zeros(model.m))
            r.append(np.array(hinge))
            rows.append(np.array(dhinge))
        return np.concatenate(r), np.vstack(rows)

    best = None
    for _ in range(tries):
        fit = box_levenberg_marquardt(fun, rng.uniform(lo_f, hi_f), lo_f, hi_f,
                                      max_nfev=FACING_NFEV, ftol=FACING_FTOL)
        if best is None or fit.cost < best.cost:
            best = fit
        if best.cost < 1e-4:
            break
    return np.clip(best.x, lo, hi)


def far_side(surface, p: np.ndarray, m: np.ndarray, L: float) -> np.ndarray:
    """Where the ray from surface point p along the inward normal m leaves the object [m].

    Bisection on the implicit function (the object is star-shaped about its centre and convex
    for the supported shapes), shape (3,) -> (3,).
    """
    lo, hi = 1e-6 * L, 4.0 * L
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        if float(surface.implicit(p + mid * m)) < 0.0:
            lo = mid
        else:
            hi = mid
    return surface.radial_projection(p + lo * m)


def initial_forces(model: Kinestatic, nlp: GraspNLP, y: np.ndarray) -> np.ndarray:
    """Squeezing contact forces for a touching configuration, shape (n, 3), world [N].

    The least-squares forces that balance the object best with unit total normal force and
    small tangential parts, clipped into the friction cones, then scaled so that the joint
    torques at q^t fall inside [τ^l, τ^u].
    """
    hand, lay, n, m = model.hand, nlp.layout, model.n, model.m
    R = nlp.palm_rotation(y)
    kt = hand.kinematics(y[lay.qt])
    gam = nlp.gammas(y)
    s = np.array([model.surface.points(np.asarray(g, dtype=float)) for g in gam])
    mW = np.array([model.surface.normals(np.asarray(g, dtype=float)) for g in gam])
    pc = model.contact_model != "PC"
    L = model.L

    # min |ΣF|² + |Σ s×F|²/L² + ρ Σ|F_t|²  s.t.  Σ m_c·F_c = n
    rows = [np.hstack([np.eye(3)] * n) * 10.0, np.hstack([skew(s[c]) for c in range(n)]) * (10.0 / L)]
    rho = 1.0 if pc else 1e6
    for c in range(n):
        P = np.zeros((3, 3 * n))
        P[:, 3 * c:3 * c + 3] = np.eye(3) - np.outer(mW[c], mW[c])
        rows.append(P * math.sqrt(rho))
    A = np.vstack(rows)
    C = np.concatenate(list(mW))[None, :]
    KKT = np.block([[A.T @ A, C.T], [C, np.zeros((1, 1))]])
    rhs = np.zeros(3 * n + 1)
    rhs[-1] = float(n)
    F = np.linalg.lstsq(KKT, rhs, rcond=None)[0][: 3 * n].reshape(n, 3)
    for c in range(n):
        fn = max(float(F[c] @ mW[c]), 0.2)
        ft = F[c] - (F[c] @ mW[c]) * mW[c]
        lim = 0.8 * model.mu * fn if pc else 0.0
        nt = float(np.linalg.norm(ft))
        if nt > lim:
            ft *= lim / max(nt, 1e-300)
        F[c] = fn * mW[c] + ft

    tau_unit = np.zeros(m)
    for c in range(n):
        tau_unit += kt.J_HC[c].T @ (R.T @ F[c])
    loaded = model.loaded
    at = np.abs(tau_unit[loaded])
    at = np.maximum(at, 1e-9 * max(float(at.max(initial=0.0)), 1e-300))
    lo_scale = float(np.max(model.tau_lower[loaded] / at, initial=0.0))
    hi_scale = float(np.min(model.tau_upper[loaded] / at, initial=np.inf))
    if lo_scale > 0:
        scale = min(1.3 * lo_scale, 0.8 * hi_scale) if np.isfinite(hi_scale) else 1.3 * lo_scale
    elif np.isfinite(hi_scale):
        scale = 0.3 * hi_scale
    else:
        scale = model.tau0 / float(np.max(at))
    return F * scale


def set_forces(nlp: GraspNLP, y: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Write world contact forces (n, 3) into the rigid stage's force block of ``y``."""
    y = y.copy()
    lay, d = nlp.layout, nlp.dpos
    mW = None
    for c, sl in enumerate(lay.force):
        if nlp.model.contact_model == "PC":
            if mW is None:
                mW = [nlp.surface.normals(np.asarray(g, dtype=float)) for g in nlp.gammas(y)]
            y[sl.start] = float(F[c] @ mW[c])
        else:
            y[sl.start:sl.start + d] = F[c, :d]
    return y


def forces_of(nlp: GraspNLP, y: np.ndarray) -> np.ndarray:
    """World contact forces (n, 3) held in the rigid stage's force block of ``y``."""
    lay, d = nlp.layout, nlp.dpos
    F = np.zeros((nlp.model.n, 3))
    for c, sl in enumerate(lay.force):
        if nlp.model.contact_model == "PC":
            g = nlp.gammas(y)[c]
            F[c] = y[sl.start] * nlp.surface.normals(np.asarray(g, dtype=float))
        else:
            F[c, :d] = y[sl.start:sl.start + d]
    return F


def friction_demand(nlp: GraspNLP, y: np.ndarray) -> float:
    """max_c |f_t| / f_n of the rigid stage's forces in ``y``: the friction the grasp needs."""
    F = forces_of(nlp, y)
    # (the squeeze asks at every evaluation: the NLP's few-point path, not the batched array
    # code of surface.normals, which cost 11% of Example 2's time here)
    mW = nlp.surface_points(y).m
    fn = np.sum(F * mW, axis=1)
    ft = np.linalg.norm(F - fn[:, None] * mW, axis=1)
    with np.errstate(over="ignore"):  # a contact that does not push needs infinite friction
        return float(np.max(ft / np.maximum(fn, 1e-300)))


def torque_signs_and_forces(model: Kinestatic, nlp: GraspNLP, y: np.ndarray):
    """Signs of the loaded joints' torques under the rigid forces in ``y`` and those forces
    scaled so that every loaded joint meets its lower bound with margin (within the upper).

    Returns (signs (m,) as a tuple, forces (n, 3)).
    """
    lay = nlp.layout
    R = nlp.palm_rotation(y)
    kt = model.hand.kinematics(y[lay.qt])
    F = forces_of(nlp, y)
    tau = sum(kt.J_HC[c].T @ (R.T @ F[c]) for c in range(model.n))
    signs = np.where(tau >= 0.0, 1.0, -1.0)
    loaded = model.loaded
    at = np.maximum(np.abs(tau[loaded]), 1e-12 * max(float(np.abs(tau).max()), 1e-300))
    scale = 1.5 * float(np.max(model.tau_lower[loaded] / at, initial=0.0))
    cap = 0.8 * float(np.min(model.tau_upper[loaded] / at, initial=np.inf))
    if scale <= 0.0:
        scale = min(1.0, cap) if np.isfinite(cap) else 1.0
    return tuple(signs), F * min(scale, cap)


# Least-energy seed forces (:func:`least_energy_forces`): the share of μ they may use, the
# factor over τ^l they must reach, the share of τ^u they may use, and SLSQP's iterations.
ENERGY_FRICTION = 0.9
ENERGY_LOWER = 1.1
ENERGY_UPPER = 0.9
ENERGY_ITERATIONS = 100


def force_unit(model: Kinestatic, F: np.ndarray) -> float:
    """The rigid stage's force unit in F0 (:class:`GraspNLP`'s ``force_unit``): the root mean
    square of the start's contact forces F (n, 3), at least F0.

    In units of F0 the start forces of Example 2 are 20–45 (its lower torque bounds, over the
    SAH's short distal levers) while every other variable of z is of order 1, so SLSQP's
    identity first Hessian and phase 1's trust region take steps in the forces that are tiny
    next to the rest.  In units of their own size, on the same restarts (one worker, 64
    restarts, seeds 0–3): as many verified (55, 50, 49, 51), rigid-stage iterations 192 /
    200 / 198 / 173 → 136 / 104 / 103 / 99 per run, 7–37% more grasps per CPU-s, optima
    restart by restart 0.94–1.00 of the old (geometric means of the ratios); the largest force
    instead of the RMS: 14–31% and 0.92–1.04.  Allegro (32 restarts, seeds 0–5; unit about
    6): 32 of 32 every time, 2–19% more grasps per CPU-s, ratios 0.991–1.031 (about 1% higher
    optima on average).  Example 1's start forces are below F0 (unit 1: bitwise unchanged).
    The squeeze keeps F0: its forces start at SQUEEZE_START F0, and in these units it was
    slower with higher optima (docs/speed.md).
    """
    rms = math.sqrt(float(np.mean(np.sum(F * F, axis=1)))) / model.F0
    return max(1.0, rms) if math.isfinite(rms) else 1.0


def least_energy_forces(model: Kinestatic, nlp: GraspNLP, y: np.ndarray, signs, F: np.ndarray
                        ) -> np.ndarray:
    """The contact forces (n, 3), world [N], that balance the object at the touching
    configuration in ``y`` with the least joint energy ½ τᵀ K_q⁻¹ τ (τ = Σ J_c(q^t)ᵀ F_c):
    within ENERGY_FRICTION μ of the cones [10], each loaded joint's torque of sign ``signs``
    at least ENERGY_LOWER τ^l [16] and at most ENERGY_UPPER τ^u [15].

    A small convex problem in the forces alone (the geometry is held), solved by SLSQP from
    the forces ``F`` of :func:`torque_signs_and_forces`; F is returned when that fails (the
    bounds cannot all be met at this geometry: the rigid stage then moves it).  PCWF only
    (other contact models: F).  The compliant stage starts from these forces: its seed's
    energy halves (Examples 1 and 2).  Example 2, 64 restarts, seeds 0, 1, 2: as many
    verified, median optima 0.297, 0.296, 0.301 J against 0.416, 0.302, 0.301 J, 5-12% less
    CPU time.
    """
    if model.contact_model != "PCWF":
        return F
    lay, n, dims = nlp.layout, model.n, nlp.dpos
    R = nlp.palm_rotation(y)
    kt = model.hand.kinematics(y[lay.qt], chains=False)
    gam = nlp.gamma_array(y)
    S, M = model.surface.points(gam), model.surface.normals(gam)
    F0, L, tau0 = model.F0, model.L, model.tau0
    # τ = A f and the object's wrench W f, over the forces' free components f (n·dims, in F0)
    A = np.concatenate([kt.J_HC[c].T @ R.T[:, :dims] for c in range(n)], axis=1) * (F0 / tau0)
    W = np.vstack([np.hstack([np.eye(3)[:, :dims]] * n),
                   np.hstack([skew(S[c])[:, :dims] / L for c in range(n)])])
    W = W[[0, 1, 5]] if model.planar else W
    Md = M[:, :dims]
    loaded = np.flatnonzero(model.loaded)
    lower = loaded[model.tau_lower[loaded] > 0]
    upper = loaded[np.isfinite(model.tau_upper[loaded])]
    sg = np.asarray(signs, dtype=float)
    # linear torque rows G f ≥ h: the lower bounds, then ∓ the upper ones
    G = np.vstack([sg[lower, None] * A[lower], -A[upper], A[upper]])
    h = np.concatenate([ENERGY_LOWER * model.tau_lower[lower],
                        -ENERGY_UPPER * model.tau_upper[upper],
                        -ENERGY_UPPER * model.tau_upper[upper]]) / tau0
    Kinv = float(np.min(model.stiffness)) / model.stiffness  # energy in τ0² / min K
    mu, eps = ENERGY_FRICTION * model.mu, 1e-3

    def energy(f):
        tau = A @ f
        return 0.5 * float(tau @ (Kinv * tau)), (Kinv * tau) @ A

    def cones(f):
        Fc = f.reshape(n, dims)
        fn = np.sum(Fc * Md, axis=1)
        Ft = Fc - fn[:, None] * Md
        sq = np.sqrt(np.sum(Ft * Ft, axis=1) + eps**2)
        J = np.zeros((n, n * dims))
        for c in range(n):
            J[c, c * dims:(c + 1) * dims] = mu * Md[c] - Ft[c] / sq[c]
        return mu * fn - sq, J

    f0 = (F[:, :dims] / F0).reshape(-1)
    unbounded = np.full(f0.size, np.inf)
    res = slsqp(lambda f: energy(f)[0], lambda f: energy(f)[1], f0, -unbounded, unbounded,
                lambda f: W @ f, lambda f: W,
                lambda f: np.concatenate([cones(f)[0], G @ f - h]),
                lambda f: np.vstack([cones(f)[1], G]),
                maxiter=ENERGY_ITERATIONS, ftol=1e-10)
    f = np.asarray(res.x, dtype=float)
    ok = (np.all(np.isfinite(f)) and float(np.max(np.abs(W @ f), initial=0.0)) <= 1e-9
          and float(np.min(np.concatenate([cones(f)[0], G @ f - h]), initial=0.0)) >= -1e-9
          and energy(f)[0] < energy(f0)[0])
    if not ok:
        return F
    out = np.zeros((n, 3))
    out[:, :dims] = f.reshape(n, dims) * F0
    return out


def compliant_seed(model: Kinestatic, nlp: GraspNLP, y: np.ndarray, F: np.ndarray) -> np.ndarray:
    """(q^g, q^r) consistent with contact forces F (n, 3) at a touching configuration.

    Inverts the contact springs for the fingertip displacements, solves the finger IK for q^g
    (damped Gauss-Newton within the joint limits) and sets q^r = q^g + K_q⁻¹ Σ J^T W with the
    forces the achieved displacements produce.
    """
    hand, lay, n, m = model.hand, nlp.layout, model.n, model.m
    R = nlp.palm_rotation(y)
    qt = y[lay.qt]
    kt = hand.kinematics(qt)
    mW = np.array([model.surface.normals(np.asarray(g, dtype=float)) for g in nlp.gammas(y)])
    k_n, k_t, _ = model.k_contact
    pc = model.contact_model != "PC"
    L = model.L
    D = np.zeros((n, 3))
    for c in range(n):
        fn = float(F[c] @ mW[c])
        ft = F[c] - fn * mW[c]
        D[c] = (fn / k_n) * mW[c] + (ft / k_t if pc and k_t > 0 else 0.0)
    # Where they are out of the finger's reach (Example 1: the springs want 9 mm on fingers
    # 25 mm long), the nearest reachable point; phase 1 repairs the rest.
    qg = fingertip_ik(hand, qt, kt.p_HC + D @ R, L)  # palm frame: p^t + R^T Δ
    kg = hand.kinematics(qg, chains=False)
    tau = np.zeros(m)
    for c in range(n):
        Dw = R @ (kg.p_HC[c] - kt.p_HC[c])
        dn = float(mW[c] @ Dw)
        Fc = k_n * dn * mW[c] + (k_t * (Dw - dn * mW[c]) if pc else 0.0)
        tau += kg.J_HC[c].T @ (R.T @ Fc)
    y = y.copy()
    y[lay.qg] = qg
    y[lay.qr] = qg + tau / model.stiffness
    return y


def fingertip_ik(hand, q0: np.ndarray, target: np.ndarray, L: float) -> np.ndarray:
    """Joint configuration whose contact points are nearest ``target`` (n, 3, palm frame) [m],
    within the joint limits, from ``q0`` (m,), shape (m,).

    Box Levenberg-Marquardt (:mod:`kinegrasp_cli.lsq`), to 1e-9 L.  (Its predecessor, undamped
    Gauss-Newton steps, settled into a two-cycle 4-6 mm from Example 1's targets.)
    """

    def fun(q):
        k = hand.kinematics(q, chains=False)
        return (k.p_HC - target).reshape(-1), k.J_HC.reshape(-1, q.size)

    return box_levenberg_marquardt(fun, q0, hand.lower, hand.upper, max_nfev=IK_NFEV,
                                   cost_tol=0.5 * (1e-9 * L) ** 2).x


def seed_forces(model: Kinestatic, nlp: GraspNLP, y: np.ndarray) -> np.ndarray:
    """A compliant (q^g, q^r) seed directly from a touching configuration (no rigid stage)."""
    return compliant_seed(model, nlp, y, initial_forces(model, nlp, y))


# ----------------------------------------------------------------------------------- restart
def grasp_from_y(nlp: GraspNLP, y: np.ndarray) -> Grasp:
    lay = nlp.layout
    return Grasp(
        palm_pose=nlp.palm_pose(y),
        q_touch=y[lay.qt].copy(),
        q_grasp=y[lay.qg].copy(),
        q_ref=y[lay.qr].copy(),
        gamma=tuple(np.asarray(g, dtype=float).copy() for g in nlp.gammas(y)),
    )


def _stage(nlp: GraspNLP, z: np.ndarray, free: np.ndarray, method: str, max_iter: int, tol: float,
           deadline: float, optimise: bool = True,
           good_enough: Callable[[np.ndarray], bool] | None = None,
           hopeless: Callable[[np.ndarray], bool] | None = None,
           radius: float | None = None) -> _Run:
    """Phase-1 feasibility, then (optionally) the optimizer, then a feasibility polish.

    SLSQP often stops a hair short of feasibility (a failed line search near the solution); a
    few Gauss-Newton steps of the phase-1 least squares from its final point restore it.
    """
    z, nfev = _phase1(nlp, z, free, deadline)
    if not optimise:
        return _Run(z, Status.CONVERGED, "phase-1 feasibility", nfev)
    return _optimise(nlp, z, free, method, max_iter, tol, deadline, good_enough, hopeless,
                     radius)


def _optimise(nlp: GraspNLP, z: np.ndarray, free: np.ndarray, method: str, max_iter: int,
              tol: float, deadline: float,
              good_enough: Callable[[np.ndarray], bool] | None = None,
              hopeless: Callable[[np.ndarray], bool] | None = None,
              radius: float | None = None) -> _Run:
    """The optimizer from z (after phase 1), then the feasibility polish (see :func:`_stage`)."""
    run = _minimize(nlp, z, free, method, max_iter, tol, deadline, good_enough, hopeless,
                    radius=radius)
    if run.status == Status.TIMEOUT:
        return run
    z, _ = _phase1(nlp, run.z, free, deadline, max_nfev=POLISH_NFEV)
    return _Run(z, run.status, run.message, max(run.iterations, 0))


# The compliant stage on q^t relative to q^g (Stage.touch_offset) when the contacts are stiff
# (the seed's median |q^g − q^t| below STIFF_CONTACTS times its median |q^r − q^g| over the
# loaded joints) and a PILOT_ITERATIONS-iteration pilot of the usual formulation leaves the
# objective above PILOT_DROP of its first iterate (the seed's forces are about right: what is
# left is a refinement that the stiff springs make creep).  On the same restarts (paired
# ratio: geometric mean of the objective ratios): Allegro (32) 1.47 → 3.41 grasps per CPU-s,
# 32 instead of 31 verified, paired 0.950 (seed 1: 1.54 → 2.91, 32 of 32, 0.978).  Example 2
# (64, seeds 0-3; stiff, but its objectives fall 6-30× in five iterations): as many verified,
# paired 0.999 / 1.039 / 1.000 / 1.000, ±3% CPU; Example 1 (soft contacts: ratio 0.23)
# unchanged.  Alone, the relative formulation made Example 2's optima 26% worse and Example 1
# 1.7× slower (docs/speed.md, "Tried").
STIFF_CONTACTS = 0.1
PILOT_ITERATIONS = 5
PILOT_DROP = 0.3
TOUCH_OFFSET = 0.01
# Optimise the rigid stage's joint energy when the contacts are stiff (stiff_contacts).
RIGID_OPTIMISE = True


def stiff_contacts(model: Kinestatic, lay, y: np.ndarray) -> bool:
    """Whether the contact springs are stiff next to the joints at the compliant point ``y``
    (its median |q^g − q^t| over the loaded joints below STIFF_CONTACTS times its median
    |q^r − q^g|): Example 2 0.004, Allegro 0.02, Example 1 0.23."""
    loaded = model.loaded
    deflection = np.abs(y[lay.qg] - y[lay.qt])[loaded]  # contact springs, in the joints
    reference = np.abs(y[lay.qr] - y[lay.qg])[loaded]  # joint springs
    return bool(loaded.any() and np.median(deflection) < STIFF_CONTACTS * np.median(reference))


def _compliant_stage(model: Kinestatic, full: GraspNLP, y: np.ndarray, free: np.ndarray,
                     method: str, max_iter: int, tol: float, deadline: float,
                     refine: bool = False) -> _Run:
    """Stage 7 from the compliant seed ``y``: returns the run, its ``z`` in ``full``'s variables.

    refine: the seed is the compliant image of an optimised rigid grasp (stiff contacts, see
    RIGID_OPTIMISE), so what is left is a refinement: SLSQP works on q^t relative to q^g from
    the seed straight away.  (Example 2, seeds 0-3, 32 restarts: 12 / 12 / 1 / 8% less CPU
    time than with the pilot below, which took that formulation on nearly every such
    restart, as many verified, paired ratios 1.005 / 1.043 / 0.950 / 1.004; Allegro 7 and
    20% less, ratios 1.000.)  Otherwise, with stiff contacts, a pilot of a few iterations
    decides between ``full``'s formulation and the relative one (see STIFF_CONTACTS).  Both
    start from the seed's phase-1 point, so a restart that stays with ``full`` ends exactly as
    it would without the pilot (it only costs the pilot's iterations).
    """
    if method == "slsqp" and refine:
        return _relative_stage(model, full, y, free, method, max_iter, tol, deadline)
    if method != "slsqp" or not stiff_contacts(model, full.layout, y):
        return _stage(full, full.z_from_y(y), free, method, max_iter, tol, deadline)
    z, _ = _phase1(full, full.z_from_y(y), free, deadline)
    pilot = _minimize(full, z, free, method, PILOT_ITERATIONS, tol, deadline,
                      pilot=PILOT_ITERATIONS)
    if pilot.status == Status.TIMEOUT:
        return pilot
    done = max(pilot.iterations, 0)
    if not pilot.drop > PILOT_DROP:  # the objective is falling fast: the usual formulation
        run = _optimise(full, z, free, method, max_iter, tol, deadline)
        return run._replace(iterations=run.iterations + done)
    run = _relative_stage(model, full, full.y_from_z(z), free, method, max(max_iter - done, 1),
                          tol, deadline)
    return run._replace(iterations=run.iterations + done)


def _relative_stage(model: Kinestatic, full: GraspNLP, y: np.ndarray, free: np.ndarray,
                    method: str, max_iter: int, tol: float, deadline: float) -> _Run:
    """The compliant stage on q^t = q^g + TOUCH_OFFSET · x_t from the point y; the run's ``z``
    is in ``full``'s variables."""
    rel = GraspNLP(model, full.R0, full.align_axes,
                   dataclasses.replace(full.stage, touch_offset=TOUCH_OFFSET))
    run = _stage(rel, rel.z_from_y(y), free, method, max_iter, tol, deadline)
    return run._replace(z=full.z_from_y(rel.y_from_z(run.z)))


def squeeze_friction(mu: float) -> float:
    """The friction coefficient the squeeze allows for a problem's μ: loosened to max(2μ, 1), so
    that a contact geometry's demand is measured even where it exceeds μ."""
    return max(2.0 * mu, 1.0)


# A squeeze that ends at the friction it allows, to within DEMAND_AT_CEILING of it (its
# equilibrium then sits on the loosened cone, up to the stage's tolerances: Example 2 with
# 20 mm finger separation, 1.0009 against 1), measured only a lower bound of its geometry's
# demand: the geometry needs more.
DEMAND_AT_CEILING = 1e-3


def demand_at_ceiling(demand: float, mu: float) -> bool:
    """Whether a squeeze's friction demand is only the bound its loosened cone sets."""
    return bool(demand >= (1.0 - DEMAND_AT_CEILING) * squeeze_friction(mu))


def _squeeze(model: Kinestatic, place: Placement, y: np.ndarray, free: np.ndarray, max_iter: int,
             tol: float, deadline: float):
    """Stage 3 from the touching configuration ``y``: returns (run, its NLP, the friction
    demand at its end (NaN without an equilibrium), why it failed or None)."""
    # Friction is not bounded here (μ is loosened) so that the demand is measured even when it
    # exceeds μ: that is the diagnosis of a problem short of friction.
    loose = dataclasses.replace(model, mu=squeeze_friction(model.mu))
    sq = GraspNLP(loose, place.R0, place.align_axes,
                  Stage(rigid=True, tau_lower_scale=0.0, squeeze=1.0, demand_power=DEMAND_POWER))
    # Start at a squeeze just above the stage's floor f_n ≥ F0, not at initial_forces' scale
    # (made for the torque bounds, which this stage does not have): the equilibrium residual
    # grows with the forces, and from Example 2's (about 30 in natural units) phase 1 moved the
    # contacts far.  (initial_forces' normal forces are positive.)
    F = initial_forces(model, sq, y)
    fn = np.sum(F * sq.surface_points(y).m, axis=1)
    y = set_forces(sq, y, F * (SQUEEZE_START * model.F0 / float(np.min(fn))))
    watch = _SqueezeWatch(model, sq)
    run = _stage(sq, sq.z_from_y(y), free, "slsqp", max_iter, tol, deadline,
                 good_enough=watch.reached, hopeless=watch.stuck, radius=SQUEEZE_STEP)
    worst, value = sq.worst_violation(run.z)
    if value > RIGID_ABORT:
        return run, sq, float("nan"), f"no squeezing equilibrium reached ({worst} {value:.2g})"
    demand = watch.demand(run.z)
    if model.contact_model != "PC" and demand > 1.05 * model.mu:
        needs = (f"more than {loose.mu:g}" if demand_at_ceiling(demand, model.mu)
                 else f"{demand:.3g}")
        return run, sq, demand, f"this contact geometry needs friction {needs} > μ = {model.mu:g}"
    return run, sq, demand, None


def _touch(model: Kinestatic, rng: np.random.Generator, method: str, max_iter: int, tol: float,
           deadline: float, avoid: frozenset = frozenset(), prior=None
           ) -> tuple[Placement, np.ndarray, GraspNLP]:
    """Stages 1-2: placements (pinching across no axis in ``avoid``, axes drawn by ``prior``)
    until one reaches a touching configuration (at most TOUCH_ATTEMPTS; if none does, the
    closest).  Returns (placement, y, the touch NLP)."""
    best_touch = None
    for _attempt in range(TOUCH_ATTEMPTS):
        # A touching configuration is cheap next to what follows: if the placement does not
        # lead to one, draw another (same restart, same random stream: still deterministic).
        place = initial_placement(model, rng, avoid, prior)
        touch = GraspNLP(model, place.R0, place.align_axes, Stage(touch=True))
        lay = touch.layout
        idx = np.arange(lay.size)
        # Reach the chosen (opposing) sites with the sites held fixed; later stages let them
        # slide.  Freeing γ here lets least squares slide the sites together instead.  With
        # normal alignment a fixed site also fixes the pad's direction, which over-determines
        # the fingers: the sites are free then.
        reach = [idx[lay.pose], idx[lay.qt]]
        if model.alignment:
            reach += [idx[g] for g in lay.gamma]
        # Palm and fingers at once.  (A fit of the fingers alone first, with the palm held,
        # used to precede this: without it Example 1 verifies 59 of 64 restarts instead of
        # 55 at 20.6 instead of 14.8 grasps per CPU-s, Example 2 94 of 256 instead of 95
        # (seeds 0-3), Allegro 32 of 32 either way.)
        run = _stage(touch, touch.z_from_y(place.y0), np.concatenate(reach), method, max_iter,
                     tol, deadline, optimise=False)
        y = touch.y_from_z(run.z)
        violation = touch.worst_violation(run.z)[1]
        if violation <= 1e-6:
            return place, y, touch
        if best_touch is None or violation < best_touch[0]:
            best_touch = (violation, place, y, touch)
    # none touched: go on from the closest (Allegro, 32 restarts: 91% verified, where going on
    # from the last attempt gave 56%)
    return best_touch[1:]


def pinch_axis(nlp: GraspNLP, y: np.ndarray) -> int:
    """The principal object axis (0, 1, 2) that the contact normals in ``y`` line up with most
    (the largest Σ_c |m_c,k|): the axis a pinch squeezes across."""
    return int(np.argmax(np.sum(np.abs(nlp.surface_points(y).m), axis=0)))


def solve_restart(model: Kinestatic, restart: int, seed: np.random.SeedSequence,
                  prior: tuple[float, float, float] | None = None) -> RestartResult:
    """Run one restart end to end; never raises for a numerical failure (it is a status).

    prior: weights for drawing the placements' pinch axis (:func:`axis_prior`; None: uniform).
    """
    t_start = time.monotonic()
    spec = model.spec.solver
    deadline = t_start + spec.time_limit
    rng = np.random.default_rng(seed)
    seed_int = int(seed.generate_state(1, dtype=np.uint32)[0])
    tol, method, max_iter = spec.tolerance, spec.method, spec.max_iter
    iterations = 0
    final = None
    demand = float("nan")
    pinches: list[tuple[int, bool]] = []
    try:
        failed = []  # (demand, failure, run, place, y) of each squeeze short of μ
        avoid: set[int] = set()  # the pinch axes (pinch_axis) of those: not drawn again
        for _attempt in range(SQUEEZE_ATTEMPTS):
            place, y, touch = _touch(model, rng, method, max_iter, tol, deadline,
                                     frozenset(avoid), prior)
            lay = touch.layout
            idx = np.arange(lay.size)
            free_touch = np.concatenate([idx[lay.pose], idx[lay.qt], *[idx[g] for g in lay.gamma]])
            free_rigid = np.concatenate([free_touch, *[idx[f] for f in lay.force]])
            run, sq, demand, failure = _squeeze(model, place, y, free_rigid, max_iter, tol,
                                                deadline)
            if place.axis >= 0:
                pinches.append((place.axis, failure is None))
            iterations += run.iterations
            y = sq.y_from_z(run.z)
            if run.status == Status.TIMEOUT:
                raise _Timeout  # the restart ends here, with this attempt's point
            if failure is None:
                break
            failed.append((demand, failure, run, place, y))
            avoid.add(pinch_axis(sq, y))
        if failure is not None:
            # no placement balanced within μ: the restart reports the one that needed the
            # least friction (one without an equilibrium, NaN, only if all are)
            demand, failure, run, place, y = min(
                failed, key=lambda f: np.nan_to_num(f[0], nan=np.inf))
            raise _Abort(failure, run)
        signs, F = torque_signs_and_forces(model, sq, y)
        F = least_energy_forces(model, sq, y, signs, F)
        y = set_forces(sq, y, F)
        rigid = GraspNLP(model, place.R0, place.align_axes, Stage(rigid=True, signs=signs),
                         force_unit=force_unit(model, F))
        # With stiff contacts the compliant optimum lies next to the rigid one: optimise the
        # rigid grasp's joint energy here (fewer variables, one configuration).  With soft
        # ones (Example 1) feasibility only: the compliant stage has to move far from any
        # rigid grasp, and optimising this one cost it 2.2× the time at 10% more energy.
        seed = compliant_seed(model, rigid, y, forces_of(rigid, y))
        optimised = RIGID_OPTIMISE and stiff_contacts(model, rigid.layout, seed)
        run = _stage(rigid, rigid.z_from_y(y), free_rigid, "slsqp", max_iter, tol, deadline,
                     optimise=optimised)
        iterations += run.iterations
        y_start, y = y, rigid.y_from_z(run.z)
        worst, value = rigid.worst_violation(run.z)
        if value > RIGID_ABORT:
            # Without a rigid-body squeeze at the touching configuration, the compliant problem
            # practically never becomes feasible: give the time to the next restart.
            raise _Abort(f"rigid-statics stage infeasible ({worst} {value:.2g})", run)
        if run.status != Status.TIMEOUT:
            if not np.array_equal(y, y_start):  # (a start feasible already is kept)
                seed = compliant_seed(model, rigid, y, forces_of(rigid, y))
            y = seed
            full = GraspNLP(model, place.R0, place.align_axes, Stage(signs=signs))
            run = _compliant_stage(model, full, y, idx[: lay.n_core], method, max_iter, tol,
                                   deadline, refine=optimised)
            iterations += run.iterations
            y = full.y_from_z(run.z)
            if 1e-9 < full.worst_violation(run.z)[1] < 1e-1 and run.status != Status.TIMEOUT:
                # close but not there (typically a failed line search): a longer polish
                z, _ = _phase1(full, run.z, idx[: lay.n_core], deadline, max_nfev=LONG_POLISH_NFEV)
                y = full.y_from_z(z)
        final = run
    except _Abort as stop:
        final = _Run(stop.run.z, Status.INFEASIBLE, f"{stop}; compliant stage skipped", iterations)
    except _Timeout:
        final = _Run(np.zeros(0), Status.TIMEOUT, "time limit reached", iterations)
    full = GraspNLP(model, place.R0, place.align_axes, Stage())
    grasp = grasp_from_y(full, y)
    ver = verify_grasp(model, grasp)
    ev = full.evaluate(full.z_from_y(y))
    feasible = bool(ver.max_violation <= tol)
    status = final.status
    if not feasible and status == Status.CONVERGED:
        status = Status.INFEASIBLE
    elif feasible and status == Status.INFEASIBLE:  # (the optimizer's linearisation failed)
        status = Status.NUMERICAL_FAILURE
    return RestartResult(
        restart=restart,
        seed=seed_int,
        status=status,
        message=final.message,
        feasible=feasible,
        objective=physical_objective(model, grasp, ev.f),
        max_violation=ver.max_violation,
        iterations=iterations,
        wall_time=time.monotonic() - t_start,
        grasp=grasp,
        verification=ver,
        stage_violations=full.group_violations(ev),
        friction_demand=demand,
        pinches=tuple(pinches),
    )


def physical_objective(model: Kinestatic, grasp: Grasp, scaled: float) -> float:
    """The objective in physical units: joint energy [J], or ||K_q − JᵀK'J||_F [N·m/rad]."""
    if model.spec.objective == "joint_energy":
        dq = grasp.q_ref - grasp.q_grasp
        return 0.5 * float(dq @ (model.stiffness * dq))
    return scaled * float(np.min(model.stiffness))
