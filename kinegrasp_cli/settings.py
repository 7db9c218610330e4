"""The package's tuning constants, in frozen dataclasses: the restart pipeline's
(:class:`SolverSettings`), the model builder's checks (:class:`ModelSettings`), the runs of many
restarts (:class:`BatchSettings`) and the problem file's presets and limits (:class:`InputRules`).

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
    margin_raise: float = 0.2
    """A restart that fails only its loads is solved again with the friction margin raised by
    this, then twice and three times this (:mod:`kinegrasp_cli.robust`): on the Allegro hand a
    push of half the mean normal force needs a friction usage of about 0.4-0.5
    (docs/robustness.md)."""
    margin_raises: int = 3
    """Raises of the friction margin tried at most."""
    margin_cap: float = 0.9
    """The raised margin never exceeds this (cones of a tenth of μ at the least)."""
    continuation_loaded_stage: bool = False
    """Run the loaded stage again within the raised margins after it found no feasible point
    at the stated one (False: the verifier alone judges the tighter cones' grasps; 4 times
    faster on configs/example2_robust.yaml, docs/robustness.md)."""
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


@dataclasses.dataclass(frozen=True)
class ModelSettings:
    """How the model (:mod:`kinegrasp_cli.model`, ``hand``, ``shapes``) resolves units, checks a
    problem and evaluates the hand and the surfaces."""

    torque_unit_floor: float = 1e-3
    """A lower torque bound is the torque unit τ0 only when it is at least this fraction of the
    problem's smallest other torque scale (a tenth of its smallest finite upper bound, or
    min K_q · 0.1 rad).  A bound far below the other torques made the contact-spring rows
    ill-conditioned (k_n L² / τ0 grows as it shrinks) and the absolute tolerances meaningless:
    Example 1 verified 3 of 4 restarts at τ^l = 1e-11 N·m, 1 of 4 at 3e-12, and at 1e-300 every
    restart crashed; with the floor 4 of 4 at each.  The shipped bounds are 0.17-6 times that
    smallest scale."""
    unit_range: float = 1e100
    """L [m] and τ0 [N·m] must lie within this factor of 1 in SI (an object of 1e-150 m
    divided by zero in every restart); outside, the problem is refused naming the key."""
    scale_range: float = 1e12
    """The hand's size, every stiffness and every finite upper torque bound must lie within
    this factor of 1 in natural units, for residuals, their squares and the Jacobians to stay
    finite in double precision (the shipped problems are within 1e4)."""
    arm_samples: int = 3
    """Probe configurations at which a loaded joint's moment arms are measured: a contact on
    the joint's axis has none at any of them, any other point some at almost all."""
    arm_zero: float = 1e-9
    """A moment arm below this times L [m/rad] is none (the joint cannot be turned)."""
    fingertip_allowance: float = 0.05
    """A fingertip's collision shape may sink this fraction of its radius into the object at
    the touching configuration, so that its clearance row is not degenerate with reach and
    alignment, which put the contact point, on the shape's surface, on the object."""
    frame_jacobian_calls: int = 8
    """Up to this many frames, one getFrameJacobian per frame is cheaper than the batched
    route through Pinocchio's data.J (~0.75 µs per frame against ~6 µs for any number)."""
    derivative_eps: float = 1e-12
    """Clip of a superquadric's bases |x/a|, |y/b|, |z/c| in second derivatives with a
    negative exponent (ε > 1): the values stay finite at the surface's creases."""
    q_tiny: float = 1e-150
    """Below this, a superquadric's (|x/a|^{2/ε2} + |y/b|^{2/ε2}) counts as 0 in derivatives."""
    weight_grid: int = 20000
    """Directions on which a surface's area weight is bounded for sampling it uniformly."""
    nlp_constants_kept: int = 64
    """Stages whose constants a model keeps (``GraspNLP._build``; one per torque-sign pattern
    and stage kind: a handful per problem), the oldest dropped first."""
    projection_iterations: int = 40
    """Newton steps at most of a point's projection onto the surface (:mod:`clearance`)."""
    projection_tol: float = 1e-13
    """A projection has converged when its step is below this times L (times the largest
    squared semi-axis for an ellipsoid's root)."""
    segment_iterations: int = 40
    """Newton steps at most along a capsule's segment for its closest point to the object."""
    segment_tol: float = 1e-12
    """The segment's closest point has converged when its step is below this times L."""
    clearance_samples: int = 20000
    """The verifier's clearance check samples the surface at this many points (planar: a
    fifth), roughly uniform by area, before refining near the closest one."""
    segment_samples: int = 129
    """...and each segment at this many points (finger pairs, and inside the object)."""
    sample_rounds: int = 50
    """Rejection rounds of ``Surface.sample_gammas`` before it resamples by weight instead: the
    shipped and test surfaces accept within a few, but a very elongated one (semi-axes 1e30
    and 0.04 m) accepts almost nothing, and the loop would not end."""


DEFAULT_MODEL_SETTINGS = ModelSettings()


@dataclasses.dataclass(frozen=True)
class BatchSettings:
    """How many restarts are ranked and run (:mod:`kinegrasp_cli.batch`, :mod:`kinegrasp_cli.sweep`)."""

    duplicate_tol: float = 1e-6
    """Two verified grasps are one when every joint angle [rad] of the three configurations and
    the palm pose (translation / object size, rotation matrix entries) agree to this."""
    model_cache: int = 8
    """Models a sweep worker keeps (one per point it meets; a grid's points come in order)."""
    worker_attempts: int = 2
    """A sweep task whose worker dies this many times is recorded as CRASHED (the first death
    may be another task's: the task then runs again alone)."""


BATCH_SETTINGS = BatchSettings()


@dataclasses.dataclass(frozen=True)
class InputRules:
    """The problem file's presets and limits (docs/problem-format.md; :mod:`kinegrasp_cli.config`)."""

    robust_friction_margin: float = 0.2
    """``robust: true``'s friction margin: what a grasp needs beyond the paper's model to hold
    when replayed in physics and pushed (docs/robustness.md)."""
    robust_stability_margin: float = 0.0
    """``robust: true``'s stability margin: a grasp stiffness that is positive definite."""
    robust_push: float = 0.5
    """``robust: true``'s load ``{push: β}``: simulate's default push."""
    friction_margin_max: float = 0.9
    """A friction margin leaves (1 − margin) μ: above 0.9 almost no friction would be left."""
    tolerance_min: float = 1e-14
    """Verified grasps reach violations of 1e-16 to 1e-12 (Example 1 at 1e-12: 13 of 16
    restarts verified, at 1e-13 8 of 16): a smaller tolerance verifies by chance."""
    tolerance_max: float = 1e-2
    """A larger tolerance calls a grasp whose springs or equilibrium are off by more than a
    percent feasible."""
    cylinder_rounding: float = 0.1
    """A cylinder's default rounding ε1 (its superquadric exponents (rounding, 1))."""
    unit_tol: float = 1e-12
    """A pad normal this close to unit length is kept bit for bit (a dump reads back equal)."""


INPUT_RULES = InputRules()

__all__ = ["BATCH_SETTINGS", "DEFAULT_MODEL_SETTINGS", "DEFAULT_SETTINGS", "INPUT_RULES",
           "BatchSettings", "InputRules", "ModelSettings", "SolverSettings"]
