"""The restart's stages: phase 1, the optimizer runs (kinegrasp_cli.stages) and the pipeline's
stages seen through the public ``observe`` hook of ``solve_restart`` (no private function is
patched: a restructuring that keeps the behaviour keeps these tests)."""

from __future__ import annotations

import dataclasses
import math
import time

import helpers
import numpy as np
import pytest
from helpers import ALLEGRO, REPO, SHARED_HANDS, allegro_sphere, example1

from kinegrasp_cli.batch import restart_seeds
from kinegrasp_cli.config import load_problem
from kinegrasp_cli.model import build_kinestatic
from kinegrasp_cli.placement import pinch_axis
from kinegrasp_cli.problem import GraspNLP
from kinegrasp_cli.settings import SolverSettings
from kinegrasp_cli.solve import Outcome, SqueezeWatch, Status, solve_restart
from kinegrasp_cli.specs import FingerSpec, HandSpec
from kinegrasp_cli.stages import StopReason, minimize, newton_projection, phase1
from kinegrasp_cli.verify import verify_grasp

S = SolverSettings()
NO_BOUNDS = (np.full(2, -np.inf), np.full(2, np.inf))


def _restart(model, i, seed=0, settings=S):
    """Restart i of seed ``seed``, and the StageEvents it reported."""
    events = []
    r = solve_restart(model, i, restart_seeds(seed, i + 1)[i], settings=settings,
                      observe=events.append)
    return r, events


def _named(events, name):
    return [e for e in events if e.name == name]


# ------------------------------------------------------------------ Newton projection
class _Counted:
    """A residual r(x) with Jacobian, counting residual evaluations."""

    def __init__(self, r, J):
        self.r, self.J, self.calls = r, J, 0

    def residual(self, x):
        self.calls += 1
        return self.r(x)


def test_newton_projection_reaches_the_circle_in_a_few_steps():
    # one equation, two unknowns: the minimum-norm step is radial, convergence quadratic
    circle = _Counted(lambda x: np.array([x @ x - 1.0]), lambda x: 2.0 * x[None, :])
    x0 = np.array([1.05, 0.02])
    x, ok = newton_projection(circle.residual, circle.J, x0, *NO_BOUNDS, start=1.0)
    assert ok
    assert abs(x @ x - 1.0) <= S.phase1_atol
    assert circle.calls <= 8  # (quadratic convergence: 5 residuals from a residual of 0.1)
    # radial: the direction of x0 is kept
    assert math.atan2(x[1], x[0]) == pytest.approx(math.atan2(x0[1], x0[0]), abs=1e-9)


def test_newton_projection_holds_a_variable_at_its_bound():
    # x0 + x1 = 1 with x0 <= 0.2: the minimum-norm step would push x0 past its bound
    line = _Counted(lambda x: np.array([x[0] + x[1] - 1.0]), lambda x: np.array([[1.0, 1.0]]))
    lo, hi = np.array([0.0, -np.inf]), np.array([0.2, np.inf])
    x, ok = newton_projection(line.residual, line.J, np.array([0.2, 0.7]), lo, hi, start=1.0)
    assert ok
    assert x[0] == 0.2 and x[1] == pytest.approx(0.8, abs=1e-12)


def test_newton_projection_leaves_far_starts_and_failures_to_the_caller():
    circle = _Counted(lambda x: np.array([x @ x - 1.0]), lambda x: 2.0 * x[None, :])
    x0 = np.array([3.0, 0.0])
    x, ok = newton_projection(circle.residual, circle.J, x0, *NO_BOUNDS, start=1.0)
    assert not ok and np.array_equal(x, x0) and circle.calls == 1
    # no real solution (x² + 1 = 0): no step decreases the residual, the start comes back
    imaginary = _Counted(lambda x: np.array([x @ x + 0.5]), lambda x: 2.0 * x[None, :])
    x, ok = newton_projection(imaginary.residual, imaginary.J, np.array([0.0, 0.0]),
                              *NO_BOUNDS, start=1.0)
    assert not ok and np.array_equal(x, [0.0, 0.0])


def test_newton_projection_takes_its_step_budget_from_the_settings():
    circle = _Counted(lambda x: np.array([x @ x - 1.0]), lambda x: 2.0 * x[None, :])
    x, ok = newton_projection(circle.residual, circle.J, np.array([1.05, 0.02]), *NO_BOUNDS,
                              start=1.0, settings=SolverSettings(newton_steps=1))
    assert not ok and abs(x @ x - 1.0) < 0.1  # one step: closer, not there


# ----------------------------------------------------------------------- phase 1
@pytest.fixture(scope="module")
def compliant_start():
    """Example 1's compliant-stage NLP and the start point the pipeline gives it (of the
    first of its restarts that verifies)."""
    model = build_kinestatic(example1(tau_lower=0.005))
    for restart in range(4):
        r, events = _restart(model, restart)
        stages = _named(events, "compliant")
        assert len(stages) <= 1  # (soft contacts: the usual formulation, once)
        if r.feasible and stages:
            return model, stages[0].nlp, stages[0].z_start
    pytest.fail("none of four restarts verified")


def test_phase1_from_a_feasible_point_costs_one_evaluation(compliant_start):
    _, nlp, z0 = compliant_start
    core = np.arange(nlp.layout.n_core)
    z, _ = phase1(nlp, z0, core, deadline=math.inf)
    assert nlp.worst_violation(z)[1] <= S.phase1_atol
    before = nlp.n_evaluations
    z2, n = phase1(nlp, z, core, deadline=math.inf)
    assert n <= 1 and nlp.n_evaluations - before <= 1
    np.testing.assert_array_equal(z2, z)


def test_phase1_reaches_feasibility_from_beyond_newtons_start(compliant_start):
    """From Example 1's compliant seed (residual about 0.4, beyond Newton's start) the trust
    region hands over to Newton steps; without the handover (0) the trust region goes on
    alone, to the same tolerance."""
    _, nlp, z0 = compliant_start
    core = np.arange(nlp.layout.n_core)
    assert nlp.worst_violation(z0)[1] > S.newton_start
    for settings in (S, SolverSettings(handover=0.0)):
        z, n = phase1(nlp, z0, core, deadline=math.inf, settings=settings)
        assert nlp.worst_violation(z)[1] <= S.phase1_atol
        assert n <= 200


def test_phase1_past_its_deadline_returns_the_start(compliant_start):
    _, nlp, z0 = compliant_start
    core = np.arange(nlp.layout.n_core)
    z, _ = phase1(nlp, z0, core, deadline=time.monotonic() - 1.0)
    lo, hi = nlp.bounds()
    np.testing.assert_array_equal(z[core], np.clip(z0[core], lo[core], hi[core]))


# ------------------------------------------------------------------- the optimizer
class _ScaledObjective:
    """The same NLP with its objective multiplied by ``factor``."""

    def __init__(self, nlp: GraspNLP, factor: float):
        self._nlp, self._factor = nlp, factor

    def __getattr__(self, name):
        return getattr(self._nlp, name)

    def evaluate(self, z):
        ev = self._nlp.evaluate(z)
        return ev._replace(f=self._factor * ev.f, df=self._factor * ev.df)

    def values(self, z):
        ev = self._nlp.values(z)
        return ev._replace(f=self._factor * ev.f)


class _ValuesInFull(_ScaledObjective):
    """The same NLP evaluating every point in full (derivatives too)."""

    def __init__(self, nlp: GraspNLP):
        super().__init__(nlp, 1.0)

    def values(self, z):
        return self._nlp.evaluate(z)


def test_slsqp_runs_do_not_depend_on_the_objective_unit(compliant_start):
    # The optimizer sees the objective rescaled to a fixed value at its start point, so a
    # change of energy unit (J vs mJ) changes neither the iterates nor the result.
    _, nlp, z0 = compliant_start
    core = np.arange(nlp.layout.n_core)
    z0, _ = phase1(nlp, z0, core, deadline=math.inf)
    # the first iterates agree to rounding (later, SLSQP's creeping phase amplifies rounding:
    # a full run may stop a few iterations apart, a few 1e-3 further along)
    short = [minimize(_ScaledObjective(nlp, k), z0, core, "slsqp", 6, 1e-6, math.inf)
             for k in (1.0, 1e3)]
    assert short[0].iterations == short[1].iterations == 6
    np.testing.assert_allclose(short[0].z, short[1].z, rtol=0, atol=1e-9)
    # and the results are equally good
    runs = [minimize(_ScaledObjective(nlp, k), z0, core, "slsqp", 200, 1e-6, math.inf)
            for k in (1.0, 1e3)]
    f = [nlp.evaluate(r.z).f for r in runs]
    assert runs[0].iterations > 6
    np.testing.assert_allclose(f[0], f[1], rtol=1e-4)


def test_slsqp_trial_points_evaluated_for_their_values_alone_change_nothing(compliant_start):
    _, nlp, z0 = compliant_start
    core = np.arange(nlp.layout.n_core)
    z0, _ = phase1(nlp, z0, core, deadline=math.inf)
    n0, v0 = nlp.n_evaluations, nlp.n_values
    run = minimize(nlp, z0, core, "slsqp", 200, 1e-6, math.inf)
    full, values = nlp.n_evaluations - n0, nlp.n_values - v0
    assert values > 0 and full > 0  # (Example 1: about 40% of SLSQP's points are trials)
    again = minimize(_ValuesInFull(nlp), z0, core, "slsqp", 200, 1e-6, math.inf)
    assert again.iterations == run.iterations and again.stop == run.stop
    np.testing.assert_array_equal(again.z, run.z)


def test_minimize_returns_a_feasible_point_no_worse_than_its_feasible_start(compliant_start):
    _, nlp, z0 = compliant_start
    core = np.arange(nlp.layout.n_core)
    z0, _ = phase1(nlp, z0, core, deadline=math.inf)
    assert nlp.worst_violation(z0)[1] <= S.phase1_atol
    run = minimize(nlp, z0, core, "slsqp", 200, 1e-6, math.inf)
    assert run.stop in (StopReason.CONVERGED, StopReason.STALLED)
    z, _ = phase1(nlp, run.z, core, deadline=math.inf)
    assert nlp.worst_violation(z)[1] <= 1e-9
    assert nlp.evaluate(z).f <= nlp.evaluate(z0).f + 1e-9


def test_minimize_tells_each_of_its_stops(compliant_start):
    """Every stop is a returned reason with its message, never an exception: a target
    reached, a target out of reach, a pilot's end, a stall, a deadline passed."""
    _, nlp, z0 = compliant_start
    core = np.arange(nlp.layout.n_core)
    z0, _ = phase1(nlp, z0, core, deadline=math.inf)
    args = (nlp, z0, core, "slsqp", 200, 1e-6)
    reached = minimize(*args, math.inf, good_enough=lambda z: True)
    assert (reached.stop, reached.message, reached.iterations) == (
        StopReason.TARGET_REACHED, "target reached", 0)
    hopeless = minimize(*args, math.inf, hopeless=lambda z: True)
    assert (hopeless.stop, hopeless.message) == (StopReason.OUT_OF_REACH, "target out of reach")
    pilot = minimize(*args, math.inf, pilot=3)
    assert pilot.stop is StopReason.PILOT_DONE and pilot.iterations == 3
    assert pilot.drop is not None and pilot.drop > 0.0
    late = minimize(*args, time.monotonic() - 1.0)
    assert (late.z, late.stop, late.iterations) == (None, StopReason.TIMEOUT, None)
    # (no improvement counts as progress: the first iterate after the first feasible one stalls)
    stalled = minimize(*args, math.inf, settings=SolverSettings(stall_rtol=1.0, stall_iterations=1))
    assert stalled.stop is StopReason.STALLED and "stalled" in stalled.message
    for run in (reached, hopeless, pilot, stalled):
        assert run.z is not None and np.all(np.isfinite(run.z))


# ----------------------------------------------------------------------- squeeze
def test_squeeze_watch_gives_up_on_a_plateau_above_mu_only():
    model = build_kinestatic(example1(tau_lower=0.005))  # μ = 0.5
    identity = type("Identity", (), {"y_from_z": staticmethod(lambda z: z)})()
    demands = iter([0.9, 0.8, 0.7] + [0.6] * (S.squeeze_patience + 5))
    watch = SqueezeWatch(model, identity, S, demand=lambda *a: next(demands))
    verdicts = [watch.stuck(np.array([float(k)])) for k in range(3 + S.squeeze_patience + 5)]
    # falling: not stuck; flat at 0.6 > μ: stuck after squeeze_patience evaluations of it
    assert verdicts.index(True) == 3 + S.squeeze_patience  # the plateau starts at index 3
    # a plateau below μ is no reason to give up (the target test decides there)
    low = iter([0.45] * (S.squeeze_patience + 5))
    watch = SqueezeWatch(model, identity, S, demand=lambda *a: next(low))
    assert not any(watch.stuck(np.array([float(k)])) for k in range(S.squeeze_patience + 5))


def test_the_squeeze_starts_just_above_its_floor():
    """Regression: the squeeze started at initial_forces' scale, made for torque bounds it does
    not have (Example 2: an equilibrium residual near 30, and a phase 1 that moved the contacts
    far; 68 of 256 restarts verified against 95)."""
    from kinegrasp_cli.forces import forces_of

    model = build_kinestatic(helpers.example2(friction=0.45))
    starts = []
    for restart in range(2):
        starts += _named(_restart(model, restart)[1], "squeeze")
    assert len(starts) >= 2
    for e in starts:
        y = e.nlp.y_from_z(e.z_start)
        F = forces_of(e.nlp, y)
        fn = np.sum(F * e.nlp.surface_points(y).m, axis=1)
        np.testing.assert_allclose(fn.min(), S.squeeze_start * model.F0, rtol=1e-9)
        assert np.all(fn > 0)


@pytest.mark.slow
def test_contacts_short_of_friction_send_the_restart_back_to_a_new_placement():
    # Example 2 at μ 0.45: a squeeze short of friction draws a new placement, and a later one
    # can balance within μ and go on to a verified grasp
    model = build_kinestatic(helpers.example2(friction=0.45))
    sent_back = 0
    for restart in range(8):
        result, events = _restart(model, restart)
        squeezes = _named(events, "squeeze")
        assert 1 <= len(squeezes) <= S.squeeze_attempts
        # only the last squeeze may succeed: a failed one draws a new placement
        assert all(e.info["failure"] is not None for e in squeezes[:-1])
        last = squeezes[-1].info
        if last["failure"] is None:
            assert last["demand"] <= 1.05 * model.mu
            if result.feasible:
                assert result.friction_demand == last["demand"]
        if len(squeezes) >= 2 and last["failure"] is None and result.feasible:
            sent_back += 1
    assert sent_back >= 1


def test_a_restart_out_of_time_says_so_and_keeps_its_point():
    # the deadline already passed: every stage returns at once
    spec = helpers.example2(friction=0.45)
    spec = dataclasses.replace(spec, solver=dataclasses.replace(spec.solver, time_limit=1e-12))
    r, events = _restart(build_kinestatic(spec), 0)
    assert r.outcome is Outcome.TIMEOUT and r.optimizer_exit is StopReason.TIMEOUT
    assert r.status == Status.TIMEOUT and not r.feasible
    assert r.grasp is not None and r.verification is not None
    assert r.message == "time limit reached"
    assert len(_named(events, "squeeze")) == 1 and not _named(events, "rigid")


def test_a_squeeze_that_runs_out_of_time_ends_the_restart_as_a_timeout():
    # not as "short of friction", and without drawing another placement
    spec = helpers.example2(friction=0.45)
    spec = dataclasses.replace(spec, solver=dataclasses.replace(spec.solver, time_limit=0.5))
    model = build_kinestatic(spec)
    events = []

    def late(event):  # the squeeze starts after the deadline
        events.append(event)
        if event.name == "touch":
            time.sleep(max(0.0, 0.6 - (time.monotonic() - t0)))

    t0 = time.monotonic()
    r = solve_restart(model, 0, restart_seeds(0, 1)[0], observe=late)
    assert len(_named(events, "squeeze")) == 1
    assert r.outcome is Outcome.TIMEOUT and r.message == "time limit reached"


@pytest.mark.slow
def test_a_squeeze_stops_at_its_target_and_is_polished_to_feasibility():
    # Example 2 at μ 0.45: a squeeze that comes within μ stops there (not run on to the
    # least demand, about 0.376), at an equilibrium to phase 1's tolerance; most restarts
    # whose squeeze succeeds are then polished to a verified grasp
    model = build_kinestatic(helpers.example2(friction=0.45))
    reached, feasible = 0, 0
    for restart in range(6):
        result, events = _restart(model, restart)
        squeezes = _named(events, "squeeze")
        for e in squeezes:
            if e.info["failure"] is None:
                assert e.run.stop is StopReason.TARGET_REACHED
                assert e.run.message == "target reached"
                assert 0.0 < e.info["demand"] <= S.squeeze_target * model.mu * (1 + 1e-3)
                assert e.nlp.worst_violation(e.run.z)[1] <= S.phase1_atol
        if squeezes and squeezes[-1].info["failure"] is None:
            reached += 1
            feasible += result.feasible
    assert reached >= 3 and feasible >= reached - 2


def test_a_step_bound_keeps_every_slsqp_step_within_it():
    """The squeeze's step bound (squeeze_step) on the squeeze NLP of Example 2: every step
    between accepted iterates keeps to it; the same run unbounded steps further."""
    model = build_kinestatic(helpers.example2(friction=0.45))
    e = _named(_restart(model, 0)[1], "squeeze")[0]
    lay = e.nlp.layout
    idx = np.arange(lay.size)
    free = np.concatenate([idx[lay.pose], idx[lay.qt], *[idx[g] for g in lay.gamma],
                           *[idx[f] for f in lay.force]])
    z0, _ = phase1(e.nlp, e.z_start, free, math.inf)
    steps = {}
    for radius in (S.squeeze_step, None):
        nlp = _Recording(e.nlp)
        minimize(nlp, z0, free, "slsqp", 60, 1e-6, math.inf, radius=radius)
        zs = np.array(nlp.points)
        steps[radius] = np.max(np.abs(np.diff(zs, axis=0)), axis=1)
    assert len(steps[S.squeeze_step]) > 1
    assert steps[S.squeeze_step].max() <= S.squeeze_step * (1 + 1e-12)
    assert steps[None].max() > S.squeeze_step


class _Recording(_ScaledObjective):
    """The same NLP, recording the points it is evaluated at in full (accepted iterates)."""

    def __init__(self, nlp: GraspNLP):
        super().__init__(nlp, 1.0)
        self.points = []

    def evaluate(self, z):
        if not self.points or not np.array_equal(z, self.points[-1]):
            self.points.append(np.array(z, dtype=float))
        return self._nlp.evaluate(z)


def test_a_restart_short_of_friction_everywhere_reports_its_least_demand():
    # the paper's μ 0.25: no contact geometry of the SAH on this ellipsoid balances with it
    model = build_kinestatic(helpers.example2(friction=0.25))
    for restart in range(2):
        result, events = _restart(model, restart)
        squeezes = _named(events, "squeeze")
        assert len(squeezes) == S.squeeze_attempts
        assert all(e.info["failure"] is not None for e in squeezes)
        assert not result.feasible and result.outcome is Outcome.STOPPED_EARLY
        assert result.status == Status.INFEASIBLE
        assert result.message.endswith("; compliant stage skipped")
        # on friction (a squeeze across the long axis may find no equilibrium: demand None)
        demands = [e.info["demand"] for e in squeezes if e.info["demand"] is not None]
        if demands:
            assert result.friction_demand == min(demands) > model.mu
            assert f"needs friction {min(demands):.3g}" in result.message
        else:
            assert result.friction_demand is None


def test_a_restart_does_not_pinch_again_across_an_axis_short_of_friction():
    # the paper's μ 0.25, restarts 0 and 1: three squeezes each, each short of friction; no
    # placement after the first pinches across an axis that an earlier squeeze ended on
    model = build_kinestatic(helpers.example2(friction=0.25))
    for restart in range(2):
        result, events = _restart(model, restart)
        squeezes = _named(events, "squeeze")
        assert len(squeezes) == len(result.pinches) == S.squeeze_attempts
        ended = [pinch_axis(e.nlp, e.nlp.y_from_z(e.run.z)) for e in squeezes]
        for k, (axis, balanced) in enumerate(result.pinches):
            assert not balanced
            if len(set(ended[:k])) < 3:
                assert axis not in ended[:k]


# -------------------------------------------------------- the compliant stage's formulation
def _offsets(events) -> list[float]:
    return [e.nlp.stage.touch_offset for e in _named(events, "compliant")
            if e.nlp.stage.touch_offset > 0]


def test_soft_contacts_keep_the_usual_formulation_without_a_pilot():
    # Example 1: contact deflections comparable to the joints' (|q^g − q^t| ≈ 0.2 |q^r − q^g|)
    model = build_kinestatic(example1(tau_lower=0.005))
    verified = 0
    for restart in range(3):
        r, events = _restart(model, restart)
        assert not _offsets(events) and not _named(events, "pilot")
        verified += r.feasible
    assert verified >= 1


def test_stiff_contacts_with_a_flat_pilot_refine_on_the_touch_offset():
    # Allegro on a 40 mm sphere: 2000 N/m fingertips, the seed's forces about right (from a
    # rigid stage run to feasibility only: an optimised one skips the pilot)
    if not ALLEGRO.exists():
        pytest.skip("third-party hands not available")
    model = build_kinestatic(allegro_sphere())
    refined = 0
    for restart in range(3):
        r, events = _restart(model, restart, settings=SolverSettings(rigid_optimise=False))
        pilots = _named(events, "pilot")
        assert len(pilots) <= 1
        flat = bool(pilots) and pilots[0].run.drop is not None and pilots[0].run.drop > S.pilot_drop
        # a flat pilot hands over to the relative formulation, a falling one does not
        assert _offsets(events) == ([S.touch_offset] if flat else [])
        refined += flat and r.feasible and verify_grasp(model, r.grasp).max_violation <= 1e-6
    assert refined >= 1


@pytest.mark.slow
def test_a_falling_pilot_keeps_the_usual_formulation_and_its_result():
    # Example 2 (stiff contacts) from a rigid stage run to feasibility only: where the
    # objective falls fast in the pilot, the restart ends exactly where it ends without any
    # pilot (same machine, same arithmetic), pilot_iterations later
    model = build_kinestatic(load_problem(REPO / "configs" / "example2.yaml"))
    feasibility_only = SolverSettings(rigid_optimise=False)
    fell = []
    for restart in range(4):
        with_pilot, events = _restart(model, restart, settings=feasibility_only)
        if _named(events, "pilot") and not _offsets(events) and with_pilot.feasible:
            fell.append((restart, with_pilot))
    assert fell
    no_pilot = dataclasses.replace(feasibility_only, stiff_contacts=0.0)
    for restart, with_pilot in fell:
        without, events = _restart(model, restart, settings=no_pilot)
        assert not _named(events, "pilot")
        np.testing.assert_array_equal(with_pilot.grasp.q_ref, without.grasp.q_ref)
        assert with_pilot.objective == without.objective
        assert with_pilot.iterations == without.iterations + S.pilot_iterations


@pytest.mark.parametrize("hand,palm,tips", [
    ("leap_hand/leap_hand_right_kin.urdf", "palm_lower",
     ("index_tip_head", "middle_tip_head", "thumb_tip_head")),
    ("shadow_hand/shadow_hand_right_kin.urdf", "palm", ("fftip", "mftip", "thtip")),
], ids=["leap", "shadow"])
def test_stiff_contact_refinement_on_hands_it_was_not_tuned_on(hand, palm, tips):
    # three fingertips on a 40 mm sphere with 2000 N/m contacts: the refinement is taken and
    # its grasp verifies from scratch
    urdf = SHARED_HANDS / hand
    if not urdf.exists():
        pytest.skip("third-party hands not available")
    spec = dataclasses.replace(
        allegro_sphere(),
        name="sphere", hand=HandSpec(urdf=str(urdf), palm_link=palm,
                                     fingers=tuple(FingerSpec(t, t, (0.0, 0.0, 0.0), (0.0, 0.0, 1.0))
                                                   for t in tips),
                                     stiffness=0.3, torque_lower=0.005, torque_upper=0.7))
    model = build_kinestatic(spec)
    refined = 0
    for restart in range(3):
        r, events = _restart(model, restart)
        refined += (S.touch_offset in _offsets(events) and r.feasible
                    and verify_grasp(model, r.grasp).max_violation <= 1e-6)
        if refined:
            break
    assert refined


# --------------------------------------------------------------------- rigid statics
def test_stiff_contacts_optimise_the_rigid_grasp_then_refine_it():
    # Example 2 (5000 N/m contacts): the rigid stage minimises the joint energy, not only
    # reaches feasibility, and the compliant stage refines that grasp on q^t relative to q^g
    # straight away (no pilot) to a verified grasp
    from kinegrasp_cli.forces import force_unit

    model = build_kinestatic(load_problem(REPO / "configs" / "example2.yaml"))
    verified = 0
    for restart in range(3):
        r, events = _restart(model, restart)
        rigid = _named(events, "rigid")
        if not rigid:
            continue  # no squeeze balanced within μ: no rigid stage
        assert len(rigid) == 1
        e = rigid[0]
        assert e.info["optimise"]
        assert e.nlp.evaluate(e.run.z).f < 0.5 * e.nlp.evaluate(e.z_start).f
        assert _offsets(events) == [S.touch_offset] and not _named(events, "pilot")
        # its forces in units of the start's (20-45 F0 on Example 2)
        F = _named(events, "least_energy_forces")[0].info["F"]
        assert e.info["force_unit"] == force_unit(model, F) > 5.0
        verified += r.feasible and verify_grasp(model, r.grasp).max_violation <= 1e-6
    assert verified >= 1


def test_soft_contacts_take_the_rigid_stage_to_feasibility_only():
    # Example 1 (100 N/m contacts, deflections of 3-6 mm): no rigid optimum is of use; the
    # compliant seed probed before the stage is the one the compliant stage starts from
    # when the rigid stage leaves its start as it is
    model = build_kinestatic(example1(tau_lower=0.005))
    verified = 0
    for restart in range(3):
        r, events = _restart(model, restart)
        rigid = _named(events, "rigid")
        assert [e.info["optimise"] for e in rigid] == [False]
        assert rigid[0].run.stop is StopReason.FEASIBLE
        (compliant,) = _named(events, "compliant")
        e = rigid[0]
        if np.array_equal(e.nlp.y_from_z(e.run.z), e.nlp.y_from_z(e.z_start)):
            np.testing.assert_array_equal(compliant.info["y_start"], e.info["seed"])
        verified += r.feasible
    assert verified >= 2


# ------------------------------------------------------------------ the whole restart
@pytest.mark.skipif(not ALLEGRO.exists(), reason="../shared/hands not available")
def test_a_restart_whose_placements_never_touch_goes_on_from_the_closest():
    """Regression: the restart went on from its last placement (Allegro: 56% of 32 restarts
    verified; from the closest, 91%).  Allegro's fixed sites never all touch."""
    model = build_kinestatic(allegro_sphere())
    one = SolverSettings(squeeze_attempts=1)
    for k in range(4):
        _, events = _restart(model, k, settings=one)
        touches = _named(events, "touch")
        violations = [e.nlp.worst_violation(e.run.z)[1] for e in touches]
        if len(touches) < S.touch_attempts or min(violations) <= 1e-6:
            continue  # a placement touched: not the case under test
        # it goes on from the closest, wherever that was among its placements
        closest = touches[int(np.argmin(violations))]
        y_touch = closest.nlp.y_from_z(closest.run.z)
        sq = _named(events, "squeeze")[0]
        y_squeeze = sq.nlp.y_from_z(sq.z_start)
        lay = closest.nlp.layout
        for part in (lay.pose, lay.qt):
            np.testing.assert_allclose(y_squeeze[part], y_touch[part], rtol=1e-12, atol=1e-15)
        return
    pytest.fail("no restart of the four was left without a touching placement")


def test_every_stage_reports_a_stop_reason_and_the_result_keeps_the_last():
    model = build_kinestatic(example1(tau_lower=0.005))
    for restart in range(3):
        r, events = _restart(model, restart)
        runs = [e.run for e in events if e.run is not None]
        assert runs and all(isinstance(run.stop, StopReason) for run in runs)
        assert [e.name for e in events][-1] == "compliant"
        assert r.optimizer_exit is events[-1].run.stop
        assert r.outcome is (Outcome.VERIFIED if r.feasible else Outcome.INFEASIBLE)
        assert r.iterations is not None and r.iterations >= 0
        assert r.objective is not None and r.friction_demand is not None


def test_the_results_file_code_is_a_function_of_outcome_and_exit():
    """/restarts/status as before the two were kept apart: a verified restart is never
    INFEASIBLE, an unverified one never CONVERGED; timeouts, crashes and early stops keep
    their code whatever the optimizer's exit."""
    from kinegrasp_cli.solve import status_code

    V, I = Outcome.VERIFIED, Outcome.INFEASIBLE
    assert status_code(V, StopReason.STALLED, True) == Status.CONVERGED
    assert status_code(I, StopReason.STALLED, False) == Status.INFEASIBLE
    assert status_code(V, StopReason.INCOMPATIBLE, True) == Status.NUMERICAL_FAILURE
    assert status_code(I, StopReason.INCOMPATIBLE, False) == Status.INFEASIBLE
    assert status_code(V, StopReason.ITERATION_LIMIT, True) == Status.ITERATION_LIMIT
    assert status_code(I, StopReason.NON_FINITE, False) == Status.NUMERICAL_FAILURE
    for reason in StopReason:
        assert status_code(Outcome.TIMEOUT, reason, True) == Status.TIMEOUT
        assert status_code(Outcome.STOPPED_EARLY, reason, False) == Status.INFEASIBLE
        assert status_code(Outcome.STOPPED_EARLY, reason, True) == Status.NUMERICAL_FAILURE
        assert status_code(V, reason, True) != Status.INFEASIBLE
        assert status_code(I, reason, False) != Status.CONVERGED
    assert status_code(Outcome.CRASHED, None, False) == Status.CRASHED
