"""The restart pipeline's tuning constants, in one frozen dataclass.

Every stage of a restart (:mod:`kinegrasp_cli.solve`) reads its constants from a
:class:`SolverSettings` passed down from :func:`kinegrasp_cli.solve.solve_restart` (default:
``SolverSettings()``), so a test or a study can vary one without touching module globals.  The
defaults are the tuned values; the measurements behind them are in ``docs/speed.md`` (section
"The restart's settings, with the measurements behind them") and the stages they belong to in
``docs/algorithm.md``.  Scaled violations are in the NLP's natural units (:mod:`kinegrasp_cli.problem`).
"""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class SolverSettings:
    """Tuning constants of one restart (defaults: the tuned values).  Immutable and picklable."""

    # ---- placement (stage 1)
    touch_attempts: int = 5
    """Placements per touching configuration: a touch is cheap next to what follows it."""
    uncross_draws: int = 8
    """Without normal alignment, joint draws per placement until the tips do not cross."""
    facing_nfev: int = 60
    """Evaluations per try of the placement's hand shape (``facing_shape``): it converges well within."""
    facing_ftol: float = 1e-8
    """Relative cost reduction below which a try of the hand shape has converged."""
    prior_restarts: int = 8
    """Restarts that draw the pinch axis uniformly and teach the later ones (``axis_prior``)."""

    # ---- squeeze (stage 3)
    squeeze_attempts: int = 3
    """Touching configurations per restart until a squeeze balances within μ: a failed squeeze
    is an early, cheap verdict, but a problem short of friction takes that many times longer
    to diagnose."""
    demand_power: int = 4
    """Exponent p of the friction demand Σ (|f_t|/f_n)^(2p): larger is closer to the max."""
    squeeze_target: float = 1.0
    """A squeeze stops once its demand is below this fraction of μ: the less it minimises the
    friction it needs, the less joint energy the grasp needs."""
    squeeze_reached_violation: float = 1e-4
    """... at a point feasible (friction aside) to this scaled violation; the polish after the
    optimizer makes it feasible to ``phase1_atol``."""
    squeeze_start: float = 1.5
    """The squeeze starts with its weakest contact pushing at this multiple of F0 (its floor)."""
    squeeze_step: float = 0.3
    """The squeeze's SLSQP moves no variable by more than this per iteration [natural units]:
    unbounded, it slid the contacts far in few steps, to geometries the later stages paid for."""
    squeeze_progress: float = 0.01
    """A squeeze above μ gives up when its best demand has not fallen by this (relative) ..."""
    squeeze_patience: int = 100
    """... in this many objective evaluations (squeezes settle on a plateau within about that)."""
    demand_at_ceiling: float = 1e-3
    """A squeeze demand within this (relative) of the loosened cone is only a lower bound."""

    # ---- rigid statics (stages 4-5)
    rigid_abort: float = 1e-2
    """Scaled violation of a squeeze or rigid stage above which the restart stops early: the
    compliant problem practically never becomes feasible from there."""
    loaded_stage: bool = True
    """Problems with loads: the compliant stage again with every load's equilibrium as variables
    (stage 8, kinegrasp_cli.loaded); False leaves the loads to the verifier and robust.py."""
    loaded_max_iter: int = 100
    """The loaded stage's optimizer iterations at most: it starts next to the unloaded optimum,
    and its NLP (every loaded state) costs several times the compliant one per iteration."""
    rigid_optimise: bool = True
    """With stiff contacts, optimise the rigid grasp's joint energy (the compliant optimum lies
    next to it); with soft ones the rigid stage reaches feasibility only either way."""
    energy_friction: float = 0.9
    """Share of μ the least-energy seed forces may use (margin for the stages that move them)."""
    energy_lower: float = 1.1
    """Factor over τ^l the least-energy seed forces' torques must reach (margin, as above)."""
    energy_upper: float = 0.9
    """Share of τ^u the least-energy seed forces' torques may use (margin, as above)."""
    energy_iterations: int = 100
    """SLSQP iterations of the least-energy forces (a small convex problem: plenty)."""

    # ---- compliant seed and stage (stages 6-7)
    ik_nfev: int = 30
    """Evaluations of the compliant seed's finger IK (phase 1 repairs what it leaves)."""
    stiff_contacts: float = 0.1
    """Contacts are stiff when the seed's median |q^g − q^t| is below this times its median
    |q^r − q^g| (loaded joints): the compliant optimum then creeps in the usual variables."""
    pilot_iterations: int = 5
    """Iterations of the pilot that chooses the compliant stage's formulation (stiff contacts)."""
    pilot_drop: float = 0.3
    """A pilot whose objective ends above this fraction of its start switches to q^t relative
    to q^g (the seed's forces are about right: what is left is a refinement)."""
    touch_offset: float = 0.01
    """Scale of q^t − q^g in the relative formulation (``Stage.touch_offset``) [rad]."""
    long_polish_nfev: int = 200
    """Evaluations of the longer polish of a compliant stage that ends close to feasibility."""

    # ---- the optimizer (every stage)
    slsqp_restarts: int = 3
    """Fresh-Hessian restarts of SLSQP after a failed line search (exit mode 8)."""
    slsqp_ftol: float = 1e-7
    """SLSQP's objective tolerance, absolute in the normalised objective (relative to the start
    below 1): smaller gives the same optima in more iterations."""
    stall_iterations: int = 10
    """The optimizer stops when its best feasible iterate has not improved for this many
    iterations: SLSQP creeps along the constraint manifold long after its optimum."""
    stall_rtol: float = 1e-6
    """Relative improvement of the best feasible iterate that counts as progress."""
    stall_violation: float = 1e-4
    """Scaled violation at which an iterate counts as feasible for the stall test (the polish
    that follows makes it feasible)."""
    stall_lower: float = 1e-3
    """An infeasible iterate this far (relative) below the best feasible objective is heading
    somewhere better: no stall stop then."""
    polish_nfev: int = 30
    """Evaluations of the feasibility polish after each optimizer run."""

    # ---- phase 1 (feasibility least squares, every stage)
    phase1_atol: float = 1e-11
    """Largest scaled residual at which phase 1 counts a point as feasible and stops."""
    phase1_ftol: float = 1e-4
    """Phase 1 stops when a trust-region step reduces the squared residual by less than this
    (relative): a local least-squares minimum that is not feasible."""
    handover: float = 1e-3
    """Largest residual at which phase 1 hands over from the trust region to Newton steps
    (the trust region converges only linearly near feasibility)."""
    newton_start: float = 1e-2
    """Newton projection is tried first from a start whose largest residual is below this."""
    newton_steps: int = 8
    """Newton steps at most (they converge quadratically near a feasible point)."""
    newton_halvings: int = 3
    """Halvings of a Newton step at most until the residual decreases."""

    def __post_init__(self) -> None:
        bad = [f"{f.name}: expected at least {_AT_LEAST.get(f.name, 0)}, got {getattr(self, f.name)!r}"
               for f in dataclasses.fields(self)
               if not getattr(self, f.name) >= _AT_LEAST.get(f.name, 0)]  # (NaN fails too)
        if bad:
            raise ValueError("invalid SolverSettings:\n  " + "\n  ".join(bad))


# Fields that must be at least 1 (the others at least 0): the loops and budgets a restart
# cannot do without.
_AT_LEAST = {name: 1 for name in (
    "touch_attempts", "squeeze_attempts", "facing_nfev", "demand_power", "squeeze_patience",
    "energy_iterations", "ik_nfev", "pilot_iterations", "long_polish_nfev", "stall_iterations",
    "polish_nfev")}

DEFAULT_SETTINGS = SolverSettings()
"""The tuned defaults (what every entry point uses unless given other settings)."""

__all__ = ["DEFAULT_SETTINGS", "SolverSettings"]
