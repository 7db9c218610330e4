"""One restart: the staged pipeline, the restart's outcome and its verification.

The paper initialised its second example "by introducing the constraints sequentially".
kinegrasp does the same for every restart (:func:`solve_restart`); ``docs/algorithm.md`` says
why each stage is there, ``docs/speed.md`` what was measured.

=====  ======================  ============================================================
stage  where                   what
=====  ======================  ============================================================
1      :mod:`.placement`       an opposing finger, two opposing surface sites, a palm pose
                               that spans them from outside (up to ``touch_attempts`` draws
                               until one leads to a touching configuration)
2      :func:`touch`           least squares (phase 1) of reachability, alignment and
                               non-penetration [1-4], palm and fingers at once
3      :func:`squeeze`         rigid statics at q^t with free contact forces and friction
                               loosened, minimising the friction demand Σ (|f_t|/f_n)^(2p);
                               contacts that need more than μ send the restart back to stage
                               1 (up to ``squeeze_attempts`` touching configurations)
4      :mod:`.forces`          the torque signs under the squeeze forces fix the lower bound
                               [16] as ``s_j τ_j ≥ τ^l``; the least-energy balancing forces
5      :func:`rigid_statics`   rigid statics with the torque bounds (the joint energy
                               optimised when the contacts are stiff, else feasibility only)
6      :mod:`.forces`          the compliant seed: springs inverted, finger IK, q^r
7      :func:`compliant`       the full problem: phase 1, the optimizer, a polish (with
                               stiff contacts on q^t relative to q^g, after a pilot)
8      :mod:`.verify`          verification from scratch: only a verified point is feasible
=====  ======================  ============================================================

Every stage returns a :class:`~kinegrasp_cli.stages.StageRun` with its stop reason; a stage
that shows the restart cannot become feasible ends it early (outcome ``STOPPED_EARLY``, the
reason in the message), so the time goes to the next restart.  A restart never raises for a
numerical outcome.
"""

from __future__ import annotations

import dataclasses
import enum
import time
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from .forces import (compliant_seed, demand_at_ceiling, force_unit, forces_of, friction_demand,
                     initial_forces, least_energy_forces, seed_forces, set_forces,
                     squeeze_friction, torque_signs_and_forces)
from .model import Kinestatic
from .placement import (Placement, axis_prior, initial_placement, pinch_axis,
                        pinches_across_axes)
from .problem import GraspNLP, Stage
from .settings import DEFAULT_SETTINGS, SolverSettings
from .stages import (StageRun, StopReason, add_iterations, minimize, optimise_and_polish, phase1,
                     run_stage)
from .verify import Grasp, Verification, verify_grasp
from . import stability
from .geometry import so3_log
from .loaded import load_wrenches


class Outcome(enum.Enum):
    """What a restart achieved (how its last optimizer run ended is a separate field)."""

    VERIFIED = "verified"  # ran to the end; its point verifies from scratch
    INFEASIBLE = "infeasible"  # ran to the end; its point does not verify
    STOPPED_EARLY = "stopped_early"  # a stage showed it cannot become feasible (message: why)
    TIMEOUT = "timeout"  # the time limit ended it (its point so far is kept)
    CRASHED = "crashed"  # it raised (a bug) or killed its worker; no point


class Status(enum.IntEnum):
    """The restart's code in results files (``/restarts/status`` with ``status_names``) and in
    ``kinegrasp solve``'s summary: a function of the outcome and the optimizer's exit
    (:func:`status_code`).  A verified-feasible restart is never INFEASIBLE, nor a CONVERGED
    one infeasible."""

    CONVERGED = 0
    INFEASIBLE = 1
    ITERATION_LIMIT = 2
    NUMERICAL_FAILURE = 3
    TIMEOUT = 4
    CRASHED = 5


STATUS_NAMES = tuple(s.name.lower() for s in Status)

_EXIT_STATUS = {
    StopReason.CONVERGED: Status.CONVERGED, StopReason.FEASIBLE: Status.CONVERGED,
    StopReason.STALLED: Status.CONVERGED, StopReason.TARGET_REACHED: Status.CONVERGED,
    StopReason.PILOT_DONE: Status.CONVERGED, StopReason.INCOMPATIBLE: Status.INFEASIBLE,
    StopReason.OUT_OF_REACH: Status.INFEASIBLE, StopReason.ITERATION_LIMIT: Status.ITERATION_LIMIT,
    StopReason.NUMERICAL_FAILURE: Status.NUMERICAL_FAILURE,
    StopReason.NON_FINITE: Status.NUMERICAL_FAILURE, StopReason.TIMEOUT: Status.TIMEOUT,
}


def status_code(outcome: Outcome, optimizer_exit: StopReason | None, feasible: bool) -> Status:
    """The results-file code of a restart (:class:`Status`).

    CRASHED and TIMEOUT as they are; a restart stopped early is INFEASIBLE; one that ran to the
    end has its last optimizer run's code, except that a converged run whose point does not
    verify is INFEASIBLE, and a verified point from a run whose linearisation failed
    (INCOMPATIBLE, OUT_OF_REACH) is NUMERICAL_FAILURE.
    """
    if outcome is Outcome.CRASHED:
        return Status.CRASHED
    if outcome is Outcome.TIMEOUT:
        return Status.TIMEOUT
    if outcome is Outcome.STOPPED_EARLY or optimizer_exit is None:
        code = Status.INFEASIBLE
    else:
        code = _EXIT_STATUS[optimizer_exit]
    if not feasible and code == Status.CONVERGED:
        return Status.INFEASIBLE
    if feasible and code == Status.INFEASIBLE:
        return Status.NUMERICAL_FAILURE
    return code


class RestartResult(NamedTuple):
    """One restart's outcome (never an exception).

    outcome: what the restart achieved; optimizer_exit: how its last optimizer run ended
    (None for a crash).  feasible: verified (max_violation <= tolerance; a restart stopped
    early or out of time may still be).  objective: the physical objective at its point
    (:func:`physical_objective`), None for a crash.  iterations: the optimizer iterations of
    all its stages, None for a crash.  grasp/verification are None only for a crash.
    stage_violations: per constraint group, the NLP's scaled violation at the final point (for
    the infeasibility diagnosis).  friction_demand: max_c |f_t|/f_n of the squeeze stage, the
    friction this restart's contact geometry needed: that of the squeeze it went on from or,
    when none balanced within μ, the least of its squeezes' (None if none reached an
    equilibrium).  pinches: (principal axis the placement pinched across, whether its squeeze
    balanced within μ) for each squeeze, when placements pinch across an axis
    (:func:`~kinegrasp_cli.placement.axis_prior`).
    """

    restart: int
    seed: int
    outcome: Outcome
    optimizer_exit: StopReason | None
    message: str
    feasible: bool
    objective: float | None
    max_violation: float
    iterations: int | None
    wall_time: float
    grasp: Grasp | None
    verification: Verification | None
    stage_violations: dict
    friction_demand: float | None = None
    pinches: tuple[tuple[int, bool], ...] = ()
    loaded_infeasible: bool = False  # the loaded stage ran and found no feasible point

    @property
    def status(self) -> Status:
        """The results-file code (:func:`status_code`)."""
        return status_code(self.outcome, self.optimizer_exit, self.feasible)


class StageEvent(NamedTuple):
    """What one stage of a restart did, for an ``observe`` callback of :func:`solve_restart`.

    name: "touch" (one per placement), "squeeze", "least_energy_forces", "rigid", "pilot"
    (the few iterations that choose the compliant stage's formulation), "compliant" (its NLP
    has a ``touch_offset`` in the relative formulation) or "loaded" (problems with loads: the
    loaded stage, :func:`loaded`).  nlp: the NLP the stage solved
    (least_energy_forces: the squeeze's); z_start: the point it started from, shape (nz,)
    (None for least_energy_forces, which solves no NLP); run: how it ended (None for
    least_energy_forces).  info: stage-specific values (squeeze: "demand", "failure";
    least_energy_forces: "y", "signs", "F_in", "F" (forces (n, 3) [N]); rigid: "optimise",
    "seed" (the compliant seed probed before it, shape (ny,)), "force_unit"; compliant:
    "y_start").
    """

    name: str
    nlp: GraspNLP | None
    z_start: np.ndarray | None
    run: StageRun | None
    info: dict


Observer = Callable[[StageEvent], None]


class _Context(NamedTuple):
    """What every stage of one restart needs (immutable)."""

    model: Kinestatic
    method: str
    max_iter: int
    tol: float
    deadline: float
    settings: SolverSettings
    observe: Observer | None

    def report(self, name: str, nlp, z_start, run, **info) -> None:
        if self.observe is not None:
            self.observe(StageEvent(name, nlp, None if z_start is None else z_start.copy(),
                                    run, info))


class Touch(NamedTuple):
    """Stages 1-2: the placement, the touching configuration y (shape (ny,)) and its NLP."""

    place: Placement
    y: np.ndarray
    nlp: GraspNLP


class Squeeze(NamedTuple):
    """Stage 3: the run, its NLP, the friction demand at its end (None without an
    equilibrium) and why it failed (None when it balanced within μ)."""

    run: StageRun
    nlp: GraspNLP
    demand: float | None
    failure: str | None


def touch(ctx: _Context, rng: np.random.Generator, avoid: frozenset = frozenset(),
          prior=None) -> Touch:
    """Stages 1-2: placements (pinching across no axis in ``avoid``, axes drawn by ``prior``)
    until one reaches a touching configuration (at most ``touch_attempts``; if none does, the
    closest goes on: later stages often repair it)."""
    model, s = ctx.model, ctx.settings
    best_touch = None
    for _attempt in range(s.touch_attempts):
        # A touching configuration is cheap next to what follows: if the placement does not
        # lead to one, draw another (same restart, same random stream: still deterministic).
        place = initial_placement(model, rng, avoid, prior, settings=s)
        nlp = GraspNLP(model, place.R0, place.align_axes, Stage(touch=True))
        lay = nlp.layout
        idx = np.arange(lay.size)
        # Reach the chosen (opposing) sites with the sites held fixed (freeing γ lets least
        # squares slide the sites together instead); with normal alignment a fixed site also
        # fixes the pad's direction, which over-determines the fingers: the sites are free.
        reach = [idx[lay.pose], idx[lay.qt]]
        if model.alignment:
            reach += [idx[g] for g in lay.gamma]
        z0 = nlp.z_from_y(place.y0)
        run = run_stage(nlp, z0, np.concatenate(reach), ctx.method, ctx.max_iter, ctx.tol,
                        ctx.deadline, optimise=False, settings=s)
        ctx.report("touch", nlp, z0, run)
        y = nlp.y_from_z(run.z)
        violation = nlp.worst_violation(run.z)[1]
        if violation <= 1e-6:
            return Touch(place, y, nlp)
        if best_touch is None or violation < best_touch[0]:
            best_touch = (violation, Touch(place, y, nlp))
    return best_touch[1]


class SqueezeWatch:
    """The squeeze stage's two tests of a point z, sharing one friction-demand evaluation.

    ``reached``: feasible (friction aside, to ``squeeze_reached_violation``) with a demand
    below ``squeeze_target`` · μ.  ``stuck``: the best demand so far is above μ and has not
    fallen by ``squeeze_progress`` in ``squeeze_patience`` evaluations (a squeeze either
    reaches its target or settles on a plateau above μ within about a hundred evaluations).
    """

    def __init__(self, model: Kinestatic, nlp: GraspNLP, settings: SolverSettings,
                 demand: Callable[[GraspNLP, np.ndarray], float] = friction_demand):
        self.model, self.nlp, self.settings, self._friction_demand = model, nlp, settings, demand
        self.best, self.calls, self.since = np.inf, 0, 0
        self._key, self._demand = None, np.inf

    def demand(self, z: np.ndarray) -> float:
        key = z.tobytes()
        if key != self._key:
            self._key, self._demand = key, self._friction_demand(self.nlp, self.nlp.y_from_z(z))
        return self._demand

    def reached(self, z: np.ndarray) -> bool:
        s = self.settings
        return (self.demand(z) <= s.squeeze_target * self.model.mu
                and self.nlp.worst_violation(z)[1] <= s.squeeze_reached_violation)

    def stuck(self, z: np.ndarray) -> bool:
        s = self.settings
        self.calls += 1
        demand = self.demand(z)
        if demand < (1.0 - s.squeeze_progress) * self.best:
            self.best, self.since = demand, self.calls
        return self.best > self.model.mu and self.calls - self.since >= s.squeeze_patience


def squeeze(ctx: _Context, place: Placement, y: np.ndarray, free: np.ndarray) -> Squeeze:
    """Stage 3 from the touching configuration ``y``.

    Friction is not bounded here (μ is loosened, :func:`~kinegrasp_cli.forces.squeeze_friction`)
    so that the demand is measured even when it exceeds μ: that is the diagnosis of a problem
    short of friction.  The squeeze starts just above the stage's floor f_n ≥ F0, not at
    initial_forces' scale (made for torque bounds this stage does not have).
    """
    model, s = ctx.model, ctx.settings
    loose = dataclasses.replace(model, mu=squeeze_friction(model.mu))
    sq = GraspNLP(loose, place.R0, place.align_axes,
                  Stage(rigid=True, tau_lower_scale=0.0, squeeze=1.0, demand_power=s.demand_power))
    F = initial_forces(model, sq, y)  # (its normal forces are positive)
    fn = np.sum(F * sq.surface_points(y).m, axis=1)
    y = set_forces(sq, y, F * (s.squeeze_start * model.F0 / float(np.min(fn))))
    watch = SqueezeWatch(model, sq, s)
    z0 = sq.z_from_y(y)
    run = run_stage(sq, z0, free, "slsqp", ctx.max_iter, ctx.tol, ctx.deadline,
                    good_enough=watch.reached, hopeless=watch.stuck, radius=s.squeeze_step,
                    settings=s)
    out = _squeeze_verdict(ctx, run, sq, loose, watch)
    ctx.report("squeeze", sq, z0, run, demand=out.demand, failure=out.failure)
    return out


def _squeeze_verdict(ctx: _Context, run: StageRun, sq: GraspNLP, loose: Kinestatic,
                     watch: SqueezeWatch) -> Squeeze:
    model = ctx.model
    if run.z is None:  # out of time before its first evaluation
        return Squeeze(run, sq, None, None)
    worst, value = sq.worst_violation(run.z)
    if value > ctx.settings.rigid_abort:
        return Squeeze(run, sq, None, f"no squeezing equilibrium reached ({worst} {value:.2g})")
    demand = watch.demand(run.z)
    if model.contact_model != "PC" and demand > 1.05 * model.mu:
        needs = (f"more than {loose.mu:g}"
                 if demand_at_ceiling(demand, model.mu, ctx.settings) else f"{demand:.3g}")
        return Squeeze(run, sq, demand, f"this contact geometry needs friction {needs} > μ = "
                                        f"{model.mu:g}")
    return Squeeze(run, sq, demand, None)


def stiff_contacts(model: Kinestatic, lay, y: np.ndarray,
                   settings: SolverSettings = DEFAULT_SETTINGS) -> bool:
    """Whether the contact springs are stiff next to the joints at the compliant point ``y``
    (its median |q^g − q^t| over the loaded joints below ``settings.stiff_contacts`` times its
    median |q^r − q^g|): Example 2 0.004, Allegro 0.02, Example 1 0.23."""
    loaded = model.loaded
    deflection = np.abs(y[lay.qg] - y[lay.qt])[loaded]  # contact springs, in the joints
    reference = np.abs(y[lay.qr] - y[lay.qg])[loaded]  # joint springs
    return bool(loaded.any()
                and np.median(deflection) < settings.stiff_contacts * np.median(reference))


def compliant(ctx: _Context, full: GraspNLP, y: np.ndarray, free: np.ndarray,
              refine: bool = False) -> StageRun:
    """Stage 7 from the compliant seed ``y``: returns the run, its ``z`` in ``full``'s variables.

    refine: the seed is the compliant image of an optimised rigid grasp (stiff contacts, see
    ``rigid_optimise``), so what is left is a refinement: SLSQP works on q^t relative to q^g
    from the seed straight away.  Otherwise, with stiff contacts, a pilot of a few iterations
    decides between ``full``'s formulation and the relative one.  Both start from the seed's
    phase-1 point, so a restart that stays with ``full`` ends exactly as it would without the
    pilot (it only costs the pilot's iterations).
    """
    model, s = ctx.model, ctx.settings
    args = (ctx.method, ctx.max_iter, ctx.tol, ctx.deadline)
    model, s = ctx.model, ctx.settings
    args = (ctx.method, ctx.max_iter, ctx.tol, ctx.deadline)
    if ctx.method == "slsqp" and refine:
        return _relative(ctx, full, y, free, ctx.max_iter)
    if ctx.method != "slsqp" or not stiff_contacts(model, full.layout, y, s):
        z0 = full.z_from_y(y)
        run = run_stage(full, z0, free, *args, settings=s)
        ctx.report("compliant", full, z0, run, y_start=y)
        return run
    z, _ = phase1(full, full.z_from_y(y), free, ctx.deadline, settings=s)
    pilot = minimize(full, z, free, *args, pilot=s.pilot_iterations, settings=s)
    ctx.report("pilot", full, z, pilot)
    if pilot.stop is StopReason.TIMEOUT:
        return pilot
    done = pilot.iterations
    if not (pilot.drop is not None and pilot.drop > s.pilot_drop):
        # the objective is falling fast: the usual formulation
        run = optimise_and_polish(full, z, free, *args, settings=s)
        ctx.report("compliant", full, z, run, y_start=full.y_from_z(z))
    else:
        run = _relative(ctx, full, full.y_from_z(z), free, max(ctx.max_iter - done, 1))
    return run._replace(iterations=add_iterations(run.iterations, done))


def _relative(ctx: _Context, full: GraspNLP, y: np.ndarray, free: np.ndarray,
              max_iter: int) -> StageRun:
    """The compliant stage on q^t = q^g + touch_offset · x_t from the point y; the run's ``z``
    is in ``full``'s variables."""
    rel = GraspNLP(ctx.model, full.R0, full.align_axes,
                   dataclasses.replace(full.stage, touch_offset=ctx.settings.touch_offset))
    z0 = rel.z_from_y(y)
    run = run_stage(rel, z0, free, ctx.method, max_iter, ctx.tol, ctx.deadline,
                    settings=ctx.settings)
    ctx.report("compliant", rel, z0, run, y_start=y)
    if run.z is None:
        return run
    return run._replace(z=full.z_from_y(rel.y_from_z(run.z)))


@dataclasses.dataclass
class _Progress:
    """A restart's state as its stages go (the point so far, and what the result reports)."""

    place: Placement | None = None
    y: np.ndarray | None = None
    iterations: int = 0
    demand: float | None = None
    pinches: list[tuple[int, bool]] = dataclasses.field(default_factory=list)

    def count(self, run: StageRun) -> None:
        self.iterations += run.iterations or 0


class _Ending(NamedTuple):
    """How the pipeline ended: ``outcome`` TIMEOUT or STOPPED_EARLY, or None when it ran to
    the end (verification then decides); the last optimizer run's exit; the message."""

    outcome: Outcome | None
    exit: StopReason | None
    message: str
    loaded_infeasible: bool = False


_OUT_OF_TIME = "time limit reached"


class _Squeezed(NamedTuple):
    """Stages 1-3 done: the squeeze's NLP, and the touch layout's free variables."""

    nlp: GraspNLP
    free_rigid: np.ndarray


def _touch_and_squeeze(ctx: _Context, rng: np.random.Generator, prior,
                       p: _Progress) -> _Squeezed | _Ending:
    """Stages 1-3, up to ``squeeze_attempts`` touching configurations until one's squeeze
    balances within μ; a restart none of whose squeezes does stops early with the one that
    needed the least friction (the diagnosis of a problem short of friction)."""
    failed = []  # (demand, failure, run, place, y) of each squeeze short of μ
    avoid: set[int] = set()  # the pinch axes (pinch_axis) of those: not drawn again
    for _attempt in range(ctx.settings.squeeze_attempts):
        t = touch(ctx, rng, frozenset(avoid), prior)
        p.place, p.y = t.place, t.y
        lay = t.nlp.layout
        idx = np.arange(lay.size)
        free_touch = np.concatenate([idx[lay.pose], idx[lay.qt], *[idx[g] for g in lay.gamma]])
        free_rigid = np.concatenate([free_touch, *[idx[f] for f in lay.force]])
        sq = squeeze(ctx, t.place, t.y, free_rigid)
        if sq.run.z is None:
            return _Ending(Outcome.TIMEOUT, StopReason.TIMEOUT, _OUT_OF_TIME)
        p.demand = sq.demand
        if t.place.axis is not None:
            p.pinches.append((t.place.axis, sq.failure is None))
        p.count(sq.run)
        p.y = sq.nlp.y_from_z(sq.run.z)
        if sq.run.stop is StopReason.TIMEOUT:  # the restart ends here, with this point
            return _Ending(Outcome.TIMEOUT, StopReason.TIMEOUT, _OUT_OF_TIME)
        if sq.failure is None:
            return _Squeezed(sq.nlp, free_rigid)
        failed.append((sq.demand, sq.failure, sq.run, t.place, p.y))
        avoid.add(pinch_axis(sq.nlp, p.y))
    # the one that needed the least friction (one without an equilibrium only if all are)
    p.demand, failure, run, p.place, p.y = min(
        failed, key=lambda f: np.inf if f[0] is None else f[0])
    return _Ending(Outcome.STOPPED_EARLY, run.stop, f"{failure}; compliant stage skipped")


def _rigid_and_compliant(ctx: _Context, sq: _Squeezed, p: _Progress) -> _Ending:
    """Stages 4-7 from the squeeze's point ``p.y``."""
    model, s, place = ctx.model, ctx.settings, p.place
    signs, F_in = torque_signs_and_forces(model, sq.nlp, p.y)
    F = least_energy_forces(model, sq.nlp, p.y, signs, F_in, settings=s)
    ctx.report("least_energy_forces", sq.nlp, None, None, y=p.y, signs=signs, F_in=F_in, F=F)
    y = p.y = set_forces(sq.nlp, p.y, F)
    unit = force_unit(model, F)
    rigid = GraspNLP(model, place.R0, place.align_axes, Stage(rigid=True, signs=signs),
                     force_unit=unit)
    # With stiff contacts the compliant optimum lies next to the rigid one: optimise the
    # rigid grasp's joint energy here (fewer variables, one configuration); with soft ones
    # the compliant stage has to move far from any rigid grasp: feasibility only.
    seed = compliant_seed(model, rigid, y, forces_of(rigid, y), settings=s)
    optimised = s.rigid_optimise and stiff_contacts(model, rigid.layout, seed, s)
    z0 = rigid.z_from_y(y)
    run = run_stage(rigid, z0, sq.free_rigid, "slsqp", ctx.max_iter, ctx.tol, ctx.deadline,
                    optimise=optimised, settings=s)
    ctx.report("rigid", rigid, z0, run, optimise=optimised, seed=seed, force_unit=unit)
    if run.z is None:
        return _Ending(Outcome.TIMEOUT, StopReason.TIMEOUT, _OUT_OF_TIME)
    p.count(run)
    p.y = rigid.y_from_z(run.z)
    worst, value = rigid.worst_violation(run.z)
    if value > s.rigid_abort:
        # Without a rigid-body squeeze at the touching configuration, the compliant problem
        # practically never becomes feasible: give the time to the next restart.
        return _Ending(Outcome.STOPPED_EARLY, run.stop,
                       f"rigid-statics stage infeasible ({worst} {value:.2g}); compliant stage "
                       f"skipped")
    if run.stop is StopReason.TIMEOUT:
        return _Ending(Outcome.TIMEOUT, run.stop, run.message)
    if not np.array_equal(p.y, y):  # (a start feasible already keeps its seed)
        seed = compliant_seed(model, rigid, p.y, forces_of(rigid, p.y), settings=s)
    p.y = seed
    full = GraspNLP(model, place.R0, place.align_axes, Stage(signs=signs))
    n_core = full.layout.n_core
    run = compliant(ctx, full, seed, np.arange(n_core), refine=optimised)
    if run.z is None:
        return _Ending(Outcome.TIMEOUT, StopReason.TIMEOUT, _OUT_OF_TIME)
    p.count(run)
    p.y = full.y_from_z(run.z)
    if run.stop is StopReason.TIMEOUT:
        return _Ending(Outcome.TIMEOUT, run.stop, run.message)
    if 1e-9 < full.worst_violation(run.z)[1] < 1e-1:
        # close but not there (typically a failed line search): a longer polish
        z, _ = phase1(full, run.z, np.arange(n_core), ctx.deadline,
                      max_nfev=s.long_polish_nfev, settings=s)
        p.y = full.y_from_z(z)
    if (model.spec.loads and s.loaded_stage and stability.supported(model)
            and full.worst_violation(full.z_from_y(p.y))[1] <= ctx.tol):
        return loaded(ctx, full, p, signs, run)
    return _Ending(None, run.stop, run.message)


def loaded_start(nlp: GraspNLP, y: np.ndarray) -> np.ndarray:
    """The loaded stage's start (``nlp``: its NLP) from an unloaded compliant point y: each
    load's equilibrium of the springs' potential by Newton
    (:func:`kinegrasp_cli.stability.loaded_equilibria`) or, where Newton fails, its first
    step: the linear prediction u = S⁻¹ w with the joints' response."""
    lay = nlp.layout
    out = np.zeros(lay.size)
    out[:y.size] = y
    pt = nlp.point(out, False)
    W = load_wrenches(nlp.model, pt.R, float(pt.statics.fn.mean()))
    grasp = grasp_from_y(nlp, out)
    states = stability.loaded_equilibria(nlp.model, grasp, W)
    first = stability.loaded_equilibria(nlp.model, grasp, W, max_iter=1)
    for k, (st, lin) in enumerate(zip(states, first)):
        st = st if st.converged else lin
        out[lay.loads.q[k]] = st.q
        rot = so3_log(st.rotation)
        out[lay.loads.u[k]] = (np.array([st.translation[0], st.translation[1], rot[2]])
                               if nlp.planar else np.concatenate([st.translation, rot]))
    return out


def loaded(ctx: _Context, full: GraspNLP, p: _Progress, signs, unloaded: StageRun) -> _Ending:
    """Stage 8 (problems with loads): the compliant problem with every load's equilibrium as
    variables and constraints (:mod:`kinegrasp_cli.loaded`), from the unloaded grasp ``p.y``
    and its loaded states.  Its point replaces the unloaded one only when it is feasible."""
    model, s = ctx.model, ctx.settings
    if (model.stability_margin is not None and stability.grasp_stiffness(
            model, grasp_from_y(full, p.y)).smallest_eigenvalue < model.stability_margin - ctx.tol):
        # the verifier throws an unstable grasp out whatever its loaded states (and an
        # unstable grasp's loaded states are mostly lost): not worth the loaded stage
        return _Ending(None, unloaded.stop, f"{unloaded.message}; unstable, loaded stage "
                                            f"skipped")
    nlp = GraspNLP(model, full.R0, full.align_axes, Stage(signs=signs, loads=True))
    lay = nlp.layout
    y0 = loaded_start(nlp, p.y)
    idx = np.arange(lay.size)
    free = np.concatenate([idx[:lay.n_core], idx[lay.n_core + lay.force_dim * model.n:]])
    z0 = nlp.z_from_y(y0)
    if nlp.worst_violation(z0)[1] <= ctx.tol:
        # the unloaded optimum meets every loaded state: it is the loaded problem's optimum
        return _Ending(None, unloaded.stop, f"{unloaded.message}; carries its loads")
    run = run_stage(nlp, z0, free, ctx.method, min(ctx.max_iter, s.loaded_max_iter), ctx.tol,
                    ctx.deadline, settings=s)
    ctx.report("loaded", nlp, z0, run)
    if run.z is None:
        return _Ending(Outcome.TIMEOUT, StopReason.TIMEOUT, _OUT_OF_TIME)
    p.count(run)
    if nlp.worst_violation(run.z)[1] <= ctx.tol:
        p.y = nlp.y_from_z(run.z)[:full.layout.size]
        return _Ending(None, run.stop, f"{unloaded.message}; loaded stage: {run.message}")
    if run.stop is StopReason.TIMEOUT:
        return _Ending(Outcome.TIMEOUT, run.stop, run.message)
    return _Ending(None, unloaded.stop, f"{unloaded.message}; loaded stage infeasible "
                                        f"({nlp.worst_violation(run.z)[0]})", True)


def solve_restart(model: Kinestatic, restart: int, seed: np.random.SeedSequence,
                  prior: tuple[float, float, float] | None = None,
                  settings: SolverSettings = DEFAULT_SETTINGS,
                  observe: Observer | None = None) -> RestartResult:
    """Run one restart end to end; never raises for a numerical failure (it is an outcome).

    prior: weights for drawing the placements' pinch axis
    (:func:`~kinegrasp_cli.placement.axis_prior`; None: uniform).  settings: the tuning
    constants.  observe: called with a :class:`StageEvent` after every stage (for tests and
    studies; it must not change what it is given).
    """
    t_start = time.monotonic()
    spec = model.spec.solver
    ctx = _Context(model, spec.method, spec.max_iter, spec.tolerance,
                   t_start + spec.time_limit, settings, observe)
    rng = np.random.default_rng(seed)
    seed_int = int(seed.generate_state(1, dtype=np.uint32)[0])
    p = _Progress()
    squeezed = _touch_and_squeeze(ctx, rng, prior, p)
    end = _rigid_and_compliant(ctx, squeezed, p) if isinstance(squeezed, _Squeezed) else squeezed
    full = GraspNLP(model, p.place.R0, p.place.align_axes, Stage())
    grasp = grasp_from_y(full, p.y)
    ver = verify_grasp(model, grasp)
    ev = full.evaluate(full.z_from_y(p.y))
    feasible = bool(ver.max_violation <= ctx.tol)
    outcome = end.outcome or (Outcome.VERIFIED if feasible else Outcome.INFEASIBLE)
    return RestartResult(
        restart=restart,
        seed=seed_int,
        outcome=outcome,
        optimizer_exit=end.exit,
        message=end.message,
        feasible=feasible,
        objective=physical_objective(model, grasp, ev.f),
        max_violation=ver.max_violation,
        iterations=p.iterations,
        wall_time=time.monotonic() - t_start,
        grasp=grasp,
        verification=ver,
        stage_violations=full.group_violations(ev),
        friction_demand=p.demand,
        pinches=tuple(p.pinches),
        loaded_infeasible=end.loaded_infeasible,
    )


def crashed_result(restart: int, seed: np.random.SeedSequence, message: str,
                   wall: float = 0.0) -> RestartResult:
    """The result of a restart that raised or killed its worker (no point, no objective)."""
    return RestartResult(
        restart=restart, seed=int(seed.generate_state(1, dtype=np.uint32)[0]),
        outcome=Outcome.CRASHED, optimizer_exit=None, message=message, feasible=False,
        objective=None, max_violation=float("inf"), iterations=None, wall_time=wall, grasp=None,
        verification=None, stage_violations={},
    )


def grasp_from_y(nlp: GraspNLP, y: np.ndarray) -> Grasp:
    """The grasp held in the physical vector ``y`` of ``nlp``."""
    lay = nlp.layout
    return Grasp(
        palm_pose=nlp.palm_pose(y),
        q_touch=y[lay.qt].copy(),
        q_grasp=y[lay.qg].copy(),
        q_ref=y[lay.qr].copy(),
        gamma=tuple(np.asarray(g, dtype=float).copy() for g in nlp.gammas(y)),
    )


def physical_objective(model: Kinestatic, grasp: Grasp, scaled: float) -> float:
    """The objective in physical units: joint energy [J], ||K_q − JᵀK'J||_F [N·m/rad], or
    (robust) the joint energy plus the weighted friction usage in its unit τ0²/min K_q [J]."""
    if model.spec.objective == "joint_energy":
        dq = grasp.q_ref - grasp.q_grasp
        return 0.5 * float(dq @ (model.stiffness * dq))
    if model.spec.objective == "robust":
        return scaled * model.tau0**2 / float(np.min(model.stiffness))
    return scaled * float(np.min(model.stiffness))


__all__ = [
    "STATUS_NAMES", "Outcome", "RestartResult", "SolverSettings", "SqueezeWatch", "StageEvent",
    "Status",
    "StopReason", "axis_prior", "crashed_result", "demand_at_ceiling", "initial_placement",
    "pinches_across_axes", "seed_forces", "solve_restart", "squeeze_friction", "status_code",
]
