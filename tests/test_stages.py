"""The building blocks of a restart: Newton projection, phase 1, the optimizer wrapper."""

from __future__ import annotations

import dataclasses
import math
from types import SimpleNamespace

import numpy as np
import pytest
import helpers
from helpers import ALLEGRO, REPO, SHARED_HANDS, allegro_sphere, example1

from kinegrasp_cli import solve
from kinegrasp_cli.batch import restart_seeds
from kinegrasp_cli.config import load_problem
from kinegrasp_cli.model import build_kinestatic
from kinegrasp_cli.problem import GraspNLP
from kinegrasp_cli.solve import PHASE1_ATOL, _minimize, _newton_projection, _phase1
from kinegrasp_cli.specs import FingerSpec, HandSpec
from kinegrasp_cli.verify import verify_grasp

NO_BOUNDS = (np.full(2, -np.inf), np.full(2, np.inf))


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
    x, ok = _newton_projection(circle.residual, circle.J, x0, *NO_BOUNDS, start=1.0)
    assert ok
    assert abs(x @ x - 1.0) <= PHASE1_ATOL
    assert circle.calls <= 8  # (quadratic convergence: 5 residuals from a residual of 0.1)
    # radial: the direction of x0 is kept
    assert math.atan2(x[1], x[0]) == pytest.approx(math.atan2(x0[1], x0[0]), abs=1e-9)


def test_newton_projection_holds_a_variable_at_its_bound():
    # x0 + x1 = 1 with x0 <= 0.2: the minimum-norm step would push x0 past its bound
    line = _Counted(lambda x: np.array([x[0] + x[1] - 1.0]), lambda x: np.array([[1.0, 1.0]]))
    lo, hi = np.array([0.0, -np.inf]), np.array([0.2, np.inf])
    x, ok = _newton_projection(line.residual, line.J, np.array([0.2, 0.7]), lo, hi, start=1.0)
    assert ok
    assert x[0] == 0.2 and x[1] == pytest.approx(0.8, abs=1e-12)


def test_newton_projection_leaves_far_starts_and_failures_to_the_caller():
    circle = _Counted(lambda x: np.array([x @ x - 1.0]), lambda x: 2.0 * x[None, :])
    x0 = np.array([3.0, 0.0])
    x, ok = _newton_projection(circle.residual, circle.J, x0, *NO_BOUNDS, start=1.0)
    assert not ok and np.array_equal(x, x0) and circle.calls == 1
    # no real solution (x² + 1 = 0): no step decreases the residual, the start comes back
    imaginary = _Counted(lambda x: np.array([x @ x + 0.5]), lambda x: 2.0 * x[None, :])
    x, ok = _newton_projection(imaginary.residual, imaginary.J, np.array([0.0, 0.0]),
                               *NO_BOUNDS, start=1.0)
    assert not ok and np.array_equal(x, [0.0, 0.0])


def _full_stage_point(monkeypatch, seed=0):
    """Example 1's compliant-stage NLP and the start point the pipeline gives it."""
    model = build_kinestatic(example1(tau_lower=0.005))
    seen = []
    stage = solve._stage

    def spy(nlp, z, *args, **kwargs):
        if not (nlp.stage.touch or nlp.stage.rigid):
            seen.append((nlp, z.copy()))
        return stage(nlp, z, *args, **kwargs)

    monkeypatch.setattr(solve, "_stage", spy)
    r = solve.solve_restart(model, 0, restart_seeds(seed, 1)[0])
    assert r.feasible and len(seen) == 1
    return model, *seen[0]


def test_phase1_from_a_feasible_point_costs_one_evaluation(monkeypatch):
    _, nlp, z0 = _full_stage_point(monkeypatch)
    core = np.arange(nlp.layout.n_core)
    z, _ = _phase1(nlp, z0, core, deadline=math.inf)
    assert nlp.worst_violation(z)[1] <= PHASE1_ATOL
    before = nlp.n_evaluations
    z2, n = _phase1(nlp, z, core, deadline=math.inf)
    assert n <= 1 and nlp.n_evaluations - before <= 1
    np.testing.assert_array_equal(z2, z)


@pytest.mark.parametrize("newton_finishes", [True, False])
def test_phase1_hands_over_to_newton_near_feasibility(newton_finishes, monkeypatch):
    """From Example 1's compliant seed (residual about 0.4, beyond Newton's start) the trust
    region runs until the residual is below HANDOVER, Newton steps finish; when they do not,
    the trust region goes on alone, to the same tolerance."""
    _, nlp, z0 = _full_stage_point(monkeypatch)
    core = np.arange(nlp.layout.n_core)
    assert nlp.worst_violation(z0)[1] > solve.NEWTON_START
    starts = []
    newton = solve._newton_projection

    def spy(residual, jacobian, x, lo, hi, start=solve.NEWTON_START):
        starts.append((start, float(np.max(np.abs(residual(x))))))
        if start == solve.HANDOVER and not newton_finishes:
            return x, False
        return newton(residual, jacobian, x, lo, hi, start)

    monkeypatch.setattr(solve, "_newton_projection", spy)
    z, n = _phase1(nlp, z0, core, deadline=math.inf)
    assert nlp.worst_violation(z)[1] <= PHASE1_ATOL
    assert [s for s, _ in starts] == [solve.NEWTON_START, solve.HANDOVER]
    assert starts[1][1] <= solve.HANDOVER
    assert n <= 200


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


def test_slsqp_runs_do_not_depend_on_the_objective_unit(monkeypatch):
    # The optimizer sees the objective rescaled to a fixed value at its start point, so a
    # change of energy unit (J vs mJ) changes neither the iterates nor the result.
    _, nlp, z0 = _full_stage_point(monkeypatch)
    core = np.arange(nlp.layout.n_core)
    z0, _ = _phase1(nlp, z0, core, deadline=math.inf)
    # the first iterates agree to rounding (later, SLSQP's creeping phase amplifies rounding:
    # a full run may stop a few iterations apart, a few 1e-3 further along)
    short = [_minimize(_ScaledObjective(nlp, k), z0, core, "slsqp", 6, 1e-6, math.inf)
             for k in (1.0, 1e3)]
    assert short[0].iterations == short[1].iterations == 6
    np.testing.assert_allclose(short[0].z, short[1].z, rtol=0, atol=1e-9)
    # and the results are equally good
    runs = [_minimize(_ScaledObjective(nlp, k), z0, core, "slsqp", 200, 1e-6, math.inf)
            for k in (1.0, 1e3)]
    f = [nlp.evaluate(r.z).f for r in runs]
    assert runs[0].iterations > 6
    np.testing.assert_allclose(f[0], f[1], rtol=1e-4)


def test_slsqp_trial_points_evaluated_for_their_values_alone_change_nothing(monkeypatch):
    _, nlp, z0 = _full_stage_point(monkeypatch)
    core = np.arange(nlp.layout.n_core)
    z0, _ = _phase1(nlp, z0, core, deadline=math.inf)
    n0, v0 = nlp.n_evaluations, nlp.n_values
    run = _minimize(nlp, z0, core, "slsqp", 200, 1e-6, math.inf)
    full, values = nlp.n_evaluations - n0, nlp.n_values - v0
    assert values > 0 and full > 0  # (Example 1: about 40% of SLSQP's points are trials)
    monkeypatch.setattr(nlp, "values", nlp.evaluate)  # every point in full, as before
    again = _minimize(nlp, z0, core, "slsqp", 200, 1e-6, math.inf)
    assert again.iterations == run.iterations
    np.testing.assert_array_equal(again.z, run.z)


def test_minimize_returns_a_feasible_point_no_worse_than_its_feasible_start(monkeypatch):
    model, nlp, z0 = _full_stage_point(monkeypatch)
    core = np.arange(nlp.layout.n_core)
    z0, _ = _phase1(nlp, z0, core, deadline=math.inf)
    assert nlp.worst_violation(z0)[1] <= PHASE1_ATOL
    run = _minimize(nlp, z0, core, "slsqp", 200, 1e-6, math.inf)
    z, _ = _phase1(nlp, run.z, core, deadline=math.inf)
    assert nlp.worst_violation(z)[1] <= 1e-9
    assert nlp.evaluate(z).f <= nlp.evaluate(z0).f + 1e-9


def test_squeeze_watch_gives_up_on_a_plateau_above_mu_only(monkeypatch):
    model = build_kinestatic(example1(tau_lower=0.005))  # μ = 0.5
    demands = iter([0.9, 0.8, 0.7] + [0.6] * (solve.SQUEEZE_PATIENCE + 5))
    monkeypatch.setattr(solve, "friction_demand", lambda *a: next(demands))
    identity = SimpleNamespace(y_from_z=lambda z: z)
    watch = solve._SqueezeWatch(model, identity)
    verdicts = [watch.stuck(np.array([float(k)])) for k in range(3 + solve.SQUEEZE_PATIENCE + 5)]
    first = verdicts.index(True)
    # falling: not stuck; flat at 0.6 > μ: stuck after SQUEEZE_PATIENCE evaluations of it
    assert first == 3 + solve.SQUEEZE_PATIENCE  # the plateau starts at index 3
    # a plateau below μ is no reason to give up (the target test decides there)
    low = iter([0.45] * (solve.SQUEEZE_PATIENCE + 5))
    monkeypatch.setattr(solve, "friction_demand", lambda *a: next(low))
    watch = solve._SqueezeWatch(model, identity)
    assert not any(watch.stuck(np.array([float(k)])) for k in range(solve.SQUEEZE_PATIENCE + 5))


# ------------------------------------------------------------------------- inner fits
def test_fingertip_ik_reaches_a_far_reachable_target():
    """Regression: the compliant seed's IK (undamped Gauss-Newton steps) settled into a
    two-cycle millimetres from targets like this one, on Example 1's two-link fingers."""
    model = build_kinestatic(example1())
    hand = model.hand
    q_star = np.array([0.9, -0.5, 0.7, -0.3])
    q0 = np.array([0.2, -0.03, 0.07, 0.09])
    target = hand.kinematics(q_star).p_HC
    q = solve.fingertip_ik(hand, q0, target, model.L)
    err = np.abs(hand.kinematics(q).p_HC - target).max()
    assert err <= 1e-9 * model.L
    assert np.all((hand.lower <= q) & (q <= hand.upper))


def test_fingertip_ik_of_an_unreachable_target_is_a_least_squares_point():
    model = build_kinestatic(example1())
    hand = model.hand
    q0 = np.array([0.2, -0.03, 0.07, 0.09])
    k0 = hand.kinematics(q0)
    target = k0.p_HC * 3.0  # three times as far from the palm: out of reach
    q = solve.fingertip_ik(hand, q0, target, model.L)
    k = hand.kinematics(q)
    err = (k.p_HC - target).reshape(-1)
    assert err @ err < ((k0.p_HC - target).reshape(-1) ** 2).sum()
    # stationary within the joint limits: no free joint has a descent direction left
    g = k.J_HC.reshape(err.size, -1).T @ err
    at_lo, at_hi = q <= hand.lower + 1e-12, q >= hand.upper - 1e-12
    inner = ~(at_lo | at_hi)
    assert np.all(np.abs(g[inner]) <= 1e-3 * np.abs(g).max())
    assert np.all(g[at_lo] >= 0.0) and np.all(g[at_hi] <= 0.0)


@pytest.mark.slow
@pytest.mark.parametrize("problem", ["example1", "example2"])
def test_facing_shape_fits_as_well_as_scipy_from_the_same_starts(problem):
    """The placement's hand shape (one box Levenberg-Marquardt fit per try) against scipy's
    trust-region least squares of the same facing conditions from the same 20 starts: as good
    a best fit, and a median no more than 2% worse (they end in the same basins mostly)."""
    from scipy.optimize import least_squares

    model = build_kinestatic(getattr(helpers, problem)())
    hand, L, span = model.hand, model.L, 1.5 * model.L
    B = tuple(range(1, model.n))

    def residual(q):  # finger 0's pad against the others' (solve.facing_shape)
        k = hand.kinematics(q)
        return np.concatenate([*(k.u_HC[c] + k.u_HC[0] for c in B),
                               [((k.p_HC[c] - k.p_HC[0]) @ k.u_HC[0] - span) / L for c in B]])

    lo, hi = hand.lower, hand.upper
    ours, scipys = [], []
    for seed in range(20):
        q = solve.facing_shape(model, np.random.default_rng(seed), 0, B, span, tries=1)
        ours.append(0.5 * float(residual(q) @ residual(q)))
        x0 = np.random.default_rng(seed).uniform(lo, hi)  # the start facing_shape drew
        scipys.append(least_squares(residual, x0, bounds=(lo, hi)).cost)
    assert min(ours) <= min(scipys) + 1e-9
    assert np.median(ours) <= 1.02 * np.median(scipys) + 1e-9


@pytest.mark.skipif(not ALLEGRO.exists(), reason="../shared/hands not available")
def test_a_restart_whose_placements_never_touch_goes_on_from_the_closest(monkeypatch):
    """Regression: the restart went on from its last placement (Allegro: 56% of 32 restarts
    verified; from the closest, 91%).  Allegro's fixed sites never all touch."""
    model = build_kinestatic(allegro_sphere())
    touches, squeezed = [], {}
    stage = solve._stage

    def recording_stage(nlp, z, free, *args, **kwargs):
        run = stage(nlp, z, free, *args, **kwargs)
        if nlp.stage.touch:
            touches.append((nlp.worst_violation(run.z)[1], nlp.y_from_z(run.z)))
        return run

    def squeeze(model, place, y, *args, **kwargs):
        squeezed["y"] = y
        raise solve._Timeout  # the rest of the restart is not under test

    monkeypatch.setattr(solve, "_stage", recording_stage)
    monkeypatch.setattr(solve, "_squeeze", squeeze)
    seeds = restart_seeds(0, 4)
    for k in range(4):
        touches.clear()
        squeezed.clear()
        solve.solve_restart(model, k, seeds[k])
        violations = [v for v, _ in touches]
        if len(touches) < solve.TOUCH_ATTEMPTS or min(violations) <= 1e-6:
            continue  # a placement touched: not the case under test
        # it goes on from the closest, wherever that was among its placements
        np.testing.assert_array_equal(squeezed["y"], min(touches, key=lambda t: t[0])[1])
        return
    pytest.fail("no restart of the four was left without a touching placement")


def test_crossed_tips_are_told_from_open_ones():
    model = build_kinestatic(example1())
    hand = model.hand
    closed = hand.kinematics(hand.neutral())  # mid-range: the tips are 0.9 mm past x = 0
    assert closed.p_HC[0, 0] < 0.0 < closed.p_HC[1, 0]
    assert solve._crossed(hand, closed, 0, (1,)) and solve._crossed(hand, closed, 1, (0,))
    opened = hand.kinematics(np.array([0.3, 0.0, 0.3, 0.0]))
    assert not solve._crossed(hand, opened, 0, (1,)) and not solve._crossed(hand, opened, 1, (0,))


def test_placements_without_alignment_draw_hands_whose_tips_do_not_cross(monkeypatch):
    """Regression: Example 1's palm was turned by tips that had crossed in 87 of its 152
    placements (seed 0, 64 restarts), and 85 of those did not touch (2 of 65 others)."""
    model = build_kinestatic(example1())
    touched = {}
    for draws in (0, solve.UNCROSS_DRAWS):
        monkeypatch.setattr(solve, "UNCROSS_DRAWS", draws)
        rng = np.random.default_rng(7)
        crossed, touches = 0, 0
        for _ in range(24):
            place = solve.initial_placement(model, rng)
            touch = GraspNLP(model, place.R0, place.align_axes, solve.Stage(touch=True))
            lay = touch.layout
            kin = model.hand.kinematics(place.y0[lay.qt])
            # the thumb is the finger whose site the palm was turned to: either way round
            crossed += solve._crossed(model.hand, kin, 0, (1,))
            idx = np.arange(lay.size)
            run = solve._stage(touch, touch.z_from_y(place.y0),
                               np.concatenate([idx[lay.pose], idx[lay.qt]]), "slsqp", 300,
                               1e-9, math.inf, optimise=False)
            touches += touch.worst_violation(run.z)[1] <= 1e-6
        touched[draws] = (crossed, touches)
    assert touched[0][0] >= 4  # mid-range draws cross often ...
    assert touched[solve.UNCROSS_DRAWS][0] == 0  # ... and are drawn again
    # most uncrossed placements touch, and more than when crossed ones are kept (measured on
    # one machine: 21 and 13 of 24; margins for another CPU's rounding)
    assert touched[solve.UNCROSS_DRAWS][1] >= 16 and touched[solve.UNCROSS_DRAWS][1] > touched[0][1]


def test_aligned_placements_pinch_across_a_principal_axis():
    """Regression: half of Example 2's placements took the thumb's site anywhere; those mostly
    landed on the flat faces, whose thin-axis pinch never balanced within μ."""
    model = build_kinestatic(load_problem(REPO / "configs" / "example2.yaml"))
    rng = np.random.default_rng(3)
    axes, aligned = [], []
    for _ in range(24):
        place = solve.initial_placement(model, rng)
        lay = GraspNLP(model, place.R0, place.align_axes, solve.Stage(touch=True)).layout
        M = model.surface.normals(np.stack([place.y0[g] for g in lay.gamma]))
        # the thumb's site: where a principal axis pierces the surface (normal ±e_k)
        aligned.append(float(np.max(np.abs(M))))
        axes.append(int(np.argmax(np.max(np.abs(M), axis=0))))
    # (the site table's nearest is 0.987 or more; 8 of these 24 were below 0.98 when half
    # the sites were drawn anywhere)
    assert sum(a >= 0.97 for a in aligned) >= 22
    assert set(axes) == {0, 1, 2}  # every axis gets its turn


# --------------------------------------------------------------- least-energy forces
def _energy_forces_calls(spec, restarts, monkeypatch):
    """(model, nlp, y, signs, F in, F out) of every least_energy_forces call in the restarts
    ``restarts`` (indices, seed 0)."""
    model = build_kinestatic(spec)
    calls = []
    inner = solve.least_energy_forces

    def recording(model_, nlp, y, signs, F):
        out = inner(model_, nlp, y, signs, F)
        calls.append((nlp, y, signs, F, out))
        return out

    monkeypatch.setattr(solve, "least_energy_forces", recording)
    seeds = restart_seeds(0, max(restarts) + 1)
    for i in restarts:
        solve.solve_restart(model, i, seeds[i])
    return model, calls


def _statics(model, nlp, y, F):
    """(net force [N], net moment [N·m], torques τ (m,) [N·m], friction demand per contact)."""
    R = nlp.palm_rotation(y)
    kt = model.hand.kinematics(y[nlp.layout.qt])
    gam = np.stack([np.asarray(g, dtype=float) for g in nlp.gammas(y)])
    S, M = model.surface.points(gam), model.surface.normals(gam)
    tau = sum(kt.J_HC[c].T @ (R.T @ F[c]) for c in range(model.n))
    fn = np.sum(F * M, axis=1)
    ft = np.linalg.norm(F - fn[:, None] * M, axis=1)
    return F.sum(axis=0), np.cross(S, F).sum(axis=0), tau, ft / fn


@pytest.mark.slow
@pytest.mark.parametrize("which, options, restarts", [
    ("example1", {}, range(4)),
    ("example2", {"friction": 0.45}, range(8)),  # some squeezes leave room within 0.9 μ
])
def test_least_energy_forces_meet_their_bounds_with_less_energy(which, options, restarts,
                                                                 monkeypatch):
    model, calls = _energy_forces_calls(getattr(helpers, which)(**options), restarts, monkeypatch)
    changed = [c for c in calls if not np.array_equal(c[3], c[4])]
    assert changed, "no restart reached the forces, or none improved"
    for nlp, y, signs, F_in, F in changed:
        net_f, net_m, tau, demand = _statics(model, nlp, y, F)
        assert np.abs(net_f).max() <= 1e-8 * model.F0
        assert np.abs(net_m).max() <= 1e-8 * model.F0 * model.L
        assert np.all(demand <= solve.ENERGY_FRICTION * model.mu * (1 + 1e-6) + 1e-3)
        lo = model.loaded & (model.tau_lower > 0)
        s = np.asarray(signs)
        assert np.all(s[lo] * tau[lo] >= solve.ENERGY_LOWER * model.tau_lower[lo] * (1 - 1e-6))
        up = model.loaded & np.isfinite(model.tau_upper)
        assert np.all(np.abs(tau[up]) <= solve.ENERGY_UPPER * model.tau_upper[up] * (1 + 1e-6))
        tau_in = _statics(model, nlp, y, F_in)[2]
        energy = lambda t: 0.5 * float(t @ (t / model.stiffness))  # noqa: E731
        assert energy(tau) < energy(tau_in)


def test_least_energy_forces_of_two_planar_contacts_are_the_least_squeeze(monkeypatch):
    """Two contacts in the plane balance only with opposite forces along the line through
    them; the least energy is then the smallest squeeze that meets a lower torque bound."""
    model, calls = _energy_forces_calls(example1(), range(4), monkeypatch)
    changed = [c for c in calls if not np.array_equal(c[3], c[4])]
    assert changed
    for nlp, y, signs, _, F in changed:
        gam = np.stack([np.asarray(g, dtype=float) for g in nlp.gammas(y)])
        S = model.surface.points(gam)
        d = (S[1] - S[0]) / np.linalg.norm(S[1] - S[0])
        np.testing.assert_allclose(F[0], -F[1], atol=1e-8 * model.F0)
        assert np.linalg.norm(np.cross(F[0], d)) <= 1e-6 * np.linalg.norm(F[0])
        tau = _statics(model, nlp, y, F)[2]
        lo = model.loaded & (model.tau_lower > 0)
        slack = np.asarray(signs)[lo] * tau[lo] - solve.ENERGY_LOWER * model.tau_lower[lo]
        assert abs(slack.min()) <= 1e-6 * model.tau0


def test_the_squeeze_starts_just_above_its_floor(monkeypatch):
    """Regression: the squeeze started at initial_forces' scale, made for torque bounds it does
    not have (Example 2: an equilibrium residual near 30, and a phase 1 that moved the contacts
    far; 68 of 256 restarts verified against 95)."""
    model = build_kinestatic(helpers.example2(friction=0.45))
    starts = []
    stage = solve._stage

    def spy(nlp, z, *args, **kwargs):
        if nlp.stage.squeeze > 0:
            starts.append((nlp, z.copy()))
        return stage(nlp, z, *args, **kwargs)

    monkeypatch.setattr(solve, "_stage", spy)
    solve.solve_restart(model, 0, restart_seeds(0, 1)[0])
    assert starts  # restart 0 squeezes more than once (its first contacts need friction 0.53)
    for nlp, z in starts:
        y = nlp.y_from_z(z)
        F = solve.forces_of(nlp, y)
        gam = np.stack([np.asarray(g, dtype=float) for g in nlp.gammas(y)])
        fn = np.sum(F * model.surface.normals(gam), axis=1)
        np.testing.assert_allclose(fn.min(), solve.SQUEEZE_START * model.F0, rtol=1e-12)
        assert np.all(fn > 0)


def _squeezes(model, restart, monkeypatch, whole=False):
    """Runs one restart, recording (demand, failure) of every squeeze it makes (whole: all of
    what :func:`solve._squeeze` returned, (run, nlp, demand, failure))."""
    calls = []
    real = solve._squeeze

    def recording(*args, **kwargs):
        out = real(*args, **kwargs)
        calls.append(out if whole else (out[2], out[3]))
        return out

    monkeypatch.setattr(solve, "_squeeze", recording)
    return _restart(model, restart), calls


@pytest.mark.slow
def test_contacts_short_of_friction_send_the_restart_back_to_a_new_placement(monkeypatch):
    # Example 2 at μ 0.45: a squeeze short of friction draws a new placement, and a later one
    # can balance within μ and go on to a verified grasp
    model = build_kinestatic(helpers.example2(friction=0.45))
    sent_back = 0
    for restart in range(8):
        result, calls = _squeezes(model, restart, monkeypatch)
        assert 1 <= len(calls) <= solve.SQUEEZE_ATTEMPTS
        # only the last squeeze may succeed: a failed one draws a new placement
        assert all(failure is not None for _, failure in calls[:-1])
        if calls[-1][1] is None:
            assert calls[-1][0] <= 1.05 * model.mu
            if result.feasible:
                assert result.friction_demand == calls[-1][0]
        if len(calls) >= 2 and calls[-1][1] is None and result.feasible:
            sent_back += 1
    assert sent_back >= 1  # (measured: restart 0 needs 0.53 first, then balances within μ)


def test_a_restart_out_of_time_says_so_and_keeps_its_point(monkeypatch):
    # the deadline already passed: every evaluation raises the stages' timeout
    spec = helpers.example2(friction=0.45)
    spec = dataclasses.replace(spec, solver=dataclasses.replace(spec.solver, time_limit=1e-12))
    r = _restart(build_kinestatic(spec), 0)
    assert r.status == solve.Status.TIMEOUT and not r.feasible
    assert r.grasp is not None and r.verification is not None
    assert r.message == "time limit reached"


def test_a_squeeze_that_runs_out_of_time_ends_the_restart_as_a_timeout(monkeypatch):
    # not as "short of friction", and without drawing another placement
    model = build_kinestatic(helpers.example2(friction=0.45))
    calls = []
    real = solve._squeeze

    def out_of_time(*args, **kwargs):
        run, sq, demand, failure = real(*args, **kwargs)
        calls.append(1)
        return run._replace(status=solve.Status.TIMEOUT), sq, demand, "stopped"

    monkeypatch.setattr(solve, "_squeeze", out_of_time)
    r = _restart(model, 0)
    assert len(calls) == 1
    assert r.status == solve.Status.TIMEOUT and r.message == "time limit reached"


@pytest.mark.slow
def test_a_squeeze_stops_at_its_target_and_is_polished_to_feasibility(monkeypatch):
    # Example 2 at μ 0.45: a squeeze that comes within μ stops there (not run on to the
    # least demand, about 0.376), at an equilibrium to phase 1's tolerance; most restarts
    # whose squeeze succeeds are then polished to a verified grasp
    model = build_kinestatic(helpers.example2(friction=0.45))
    reached, feasible = 0, 0
    for restart in range(6):
        result, ends = _squeezes(model, restart, monkeypatch, whole=True)
        for run, sq, demand, failure in ends:
            if failure is None:
                assert run.message == "target reached"
                assert 0.0 < demand <= solve.SQUEEZE_TARGET * model.mu * (1 + 1e-3)
                assert sq.worst_violation(run.z)[1] <= PHASE1_ATOL
        if ends and ends[-1][3] is None:
            reached += 1
            feasible += result.feasible
    assert reached >= 3 and feasible >= reached - 2


@pytest.mark.slow
def test_only_the_squeeze_bounds_its_steps(monkeypatch):
    """The squeeze's SLSQP runs with SQUEEZE_STEP as its step bound, and its iterates keep to
    it; every other SLSQP run (touch, rigid and compliant stages, the least-energy forces)
    steps freely (Example 2's first restarts, which run them all)."""
    model = build_kinestatic(helpers.example2(friction=0.45))
    stage, runs = [], []
    real_minimize, real_slsqp = solve._minimize, solve.slsqp

    def minimize(nlp, *args, **kwargs):
        stage.append("squeeze" if nlp.stage.squeeze > 0 else "other")
        try:
            return real_minimize(nlp, *args, **kwargs)
        finally:
            stage.pop()

    def slsqp(fun, grad, x0, *args, **kwargs):
        run = {"stage": stage[-1] if stage else "outside", "radius": kwargs.get("radius"),
               "steps": [], "at": np.array(x0, dtype=float)}
        runs.append(run)

        def recording_grad(x):  # an accepted iterate: the step from the one before
            run["steps"].append(float(np.max(np.abs(x - run["at"]))))
            run["at"] = np.array(x, dtype=float)
            return grad(x)

        return real_slsqp(fun, recording_grad, x0, *args, **kwargs)

    monkeypatch.setattr(solve, "_minimize", minimize)
    monkeypatch.setattr(solve, "slsqp", slsqp)
    assert sum(_restart(model, k).feasible for k in range(4)) >= 1
    squeezes = [r for r in runs if r["stage"] == "squeeze"]
    others = [r for r in runs if r["stage"] != "squeeze"]
    assert squeezes and {r["stage"] for r in others} == {"other", "outside"}
    assert all(r["radius"] is None for r in others)
    assert all(r["radius"] == solve.SQUEEZE_STEP for r in squeezes)
    steps = [s for r in squeezes for s in r["steps"]]
    assert len(steps) > 1 and max(steps) <= solve.SQUEEZE_STEP * (1 + 1e-12)
    assert max(s for r in others for s in r["steps"]) > solve.SQUEEZE_STEP


def test_a_restart_short_of_friction_everywhere_reports_its_least_demand(monkeypatch):
    # the paper's μ 0.25: no contact geometry of the SAH on this ellipsoid balances with it
    model = build_kinestatic(helpers.example2(friction=0.25))
    result, calls = _squeezes(model, 0, monkeypatch)
    assert len(calls) == solve.SQUEEZE_ATTEMPTS
    assert all(failure is not None for _, failure in calls)
    # on friction (a squeeze across the long axis, the last one drawn, may find no equilibrium)
    demands = [d for d, _ in calls if np.isfinite(d)]
    assert len(demands) >= 2
    assert not result.feasible and result.status == solve.Status.INFEASIBLE
    assert result.friction_demand == min(demands) > model.mu
    assert f"needs friction {min(demands):.3g}" in result.message


def test_a_restart_does_not_pinch_again_across_an_axis_short_of_friction(monkeypatch):
    # the paper's μ 0.25, restart 0: three squeezes, each short of friction; no placement
    # after the first pinches across an axis that an earlier squeeze ended on
    model = build_kinestatic(helpers.example2(friction=0.25))
    placed = []  # (avoid, the axis the placement pinches across)
    real = solve.initial_placement

    def recording(model_, rng, avoid=frozenset(), prior=None):
        place = real(model_, rng, avoid, prior)
        lay = GraspNLP(model, place.R0, place.align_axes, solve.Stage(touch=True)).layout
        M = np.abs(model.surface.normals(np.stack([place.y0[g] for g in lay.gamma])))
        placed.append((avoid, int(np.argmax(M.max(axis=0)))))  # the thumb's site: ±e_k
        return place

    monkeypatch.setattr(solve, "initial_placement", recording)
    _, ends = _squeezes(model, 0, monkeypatch, whole=True)
    assert len(ends) == solve.SQUEEZE_ATTEMPTS
    ended = [solve.pinch_axis(sq, sq.y_from_z(run.z)) for run, sq, _, _ in ends]
    assert placed[0][0] == frozenset() and placed[-1][0] == frozenset(ended[:-1])
    assert len(set(ended[:-1])) == len(ended) - 1 < 3  # (so one axis is left to draw)
    assert all(axis not in avoid for avoid, axis in placed)


class _StageSpy:
    """Records the stage (and force unit) of every GraspNLP that ``solve`` builds."""

    def __init__(self, monkeypatch):
        self.stages = []
        self.force_units = []
        spy = self

        class Recording(GraspNLP):
            def __init__(self, model, R0, axes, stage, force_unit=1.0):
                spy.stages.append(stage)
                spy.force_units.append(force_unit)
                super().__init__(model, R0, axes, stage, force_unit=force_unit)

        monkeypatch.setattr(solve, "GraspNLP", Recording)

    @property
    def offsets(self) -> list[float]:
        return [s.touch_offset for s in self.stages if s.touch_offset > 0]


def _restart(model, i, seed=0):
    return solve.solve_restart(model, i, restart_seeds(seed, i + 1)[i])


def _pilots(monkeypatch) -> list[int]:
    """Records the ``pilot`` argument of every optimizer run."""
    pilots = []
    real = solve._minimize

    def recording(*args, **kwargs):
        pilots.append(kwargs.get("pilot", 0))
        return real(*args, **kwargs)

    monkeypatch.setattr(solve, "_minimize", recording)
    return pilots


def test_soft_contacts_keep_the_usual_formulation_without_a_pilot(monkeypatch):
    # Example 1: contact deflections comparable to the joints' (|q^g − q^t| ≈ 0.2 |q^r − q^g|)
    model = build_kinestatic(example1(tau_lower=0.005))
    spy = _StageSpy(monkeypatch)
    pilots = _pilots(monkeypatch)
    r = _restart(model, 0)
    assert r.feasible and not spy.offsets and not any(pilots)


def test_stiff_contacts_with_a_flat_pilot_refine_on_the_touch_offset(monkeypatch):
    # Allegro on a 40 mm sphere: 2000 N/m fingertips, the seed's forces about right (from a
    # rigid stage run to feasibility only: an optimised one skips the pilot)
    if not ALLEGRO.exists():
        pytest.skip("third-party hands not available")
    monkeypatch.setattr(solve, "RIGID_OPTIMISE", False)
    model = build_kinestatic(allegro_sphere())
    spy = _StageSpy(monkeypatch)
    r = _restart(model, 0)
    assert spy.offsets == [solve.TOUCH_OFFSET]
    assert r.feasible and verify_grasp(model, r.grasp).max_violation <= 1e-6


@pytest.mark.slow
def test_a_falling_pilot_keeps_the_usual_formulation_and_its_result(monkeypatch):
    # Example 2 (stiff contacts) from a rigid stage run to feasibility only: where the
    # objective falls fast in the pilot, the restart ends exactly where it ends without any
    # pilot (same machine, same arithmetic), PILOT_ITERATIONS later
    monkeypatch.setattr(solve, "RIGID_OPTIMISE", False)
    model = build_kinestatic(load_problem(REPO / "configs" / "example2.yaml"))
    spy = _StageSpy(monkeypatch)
    fell = []
    for restart in range(4):
        spy.stages.clear()
        with_pilot = _restart(model, restart)
        if not spy.offsets and with_pilot.grasp is not None and with_pilot.feasible:
            fell.append((restart, with_pilot))
    assert fell
    monkeypatch.setattr(solve, "STIFF_CONTACTS", 0.0)
    for restart, with_pilot in fell:
        without = _restart(model, restart)
        np.testing.assert_array_equal(with_pilot.grasp.q_ref, without.grasp.q_ref)
        assert with_pilot.objective == without.objective
        assert with_pilot.iterations == without.iterations + solve.PILOT_ITERATIONS


@pytest.mark.parametrize("hand,palm,tips", [
    ("leap_hand/leap_hand_right_kin.urdf", "palm_lower",
     ("index_tip_head", "middle_tip_head", "thumb_tip_head")),
    ("shadow_hand/shadow_hand_right_kin.urdf", "palm", ("fftip", "mftip", "thtip")),
], ids=["leap", "shadow"])
def test_stiff_contact_refinement_on_hands_it_was_not_tuned_on(hand, palm, tips, monkeypatch):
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
    spy = _StageSpy(monkeypatch)
    r = _restart(model, 0)
    assert solve.TOUCH_OFFSET in spy.offsets
    assert r.feasible and verify_grasp(model, r.grasp).max_violation <= 1e-6


def _rigid_stages(monkeypatch):
    """Records (optimise, joint energy at the start, at the end) of every rigid-statics stage
    after the squeeze."""
    seen = []
    real = solve._stage

    def spy(nlp, z, free, *args, optimise=True, **kwargs):
        run = real(nlp, z, free, *args, optimise=optimise, **kwargs)
        if nlp.stage.rigid and not nlp.stage.squeeze:
            seen.append((optimise, nlp.evaluate(z).f, nlp.evaluate(run.z).f))
        return run

    monkeypatch.setattr(solve, "_stage", spy)
    return seen


def test_stiff_contacts_optimise_the_rigid_grasp_then_refine_it(monkeypatch):
    # Example 2 (5000 N/m contacts): the rigid stage minimises the joint energy, not only
    # reaches feasibility, and the compliant stage refines that grasp on q^t relative to q^g
    # straight away (no pilot) to a verified grasp
    model = build_kinestatic(load_problem(REPO / "configs" / "example2.yaml"))
    seen = _rigid_stages(monkeypatch)
    spy = _StageSpy(monkeypatch)
    pilots = _pilots(monkeypatch)
    verified = 0
    for restart in range(3):
        seen.clear(), spy.stages.clear(), spy.force_units.clear(), pilots.clear()
        r = _restart(model, restart)
        if not seen:
            continue  # no squeeze balanced within μ: no rigid stage
        assert len(seen) == 1
        optimise, start, end = seen[0]
        assert optimise and end < 0.5 * start
        assert spy.offsets == [solve.TOUCH_OFFSET] and not any(pilots)
        # its forces in units of the start's (20-45 F0 on Example 2), every other NLP's in F0
        rigid = [u for st, u in zip(spy.stages, spy.force_units) if st.rigid and not st.squeeze]
        others = [u for st, u in zip(spy.stages, spy.force_units)
                  if not (st.rigid and not st.squeeze)]
        assert len(rigid) == 1 and rigid[0] > 5.0
        assert set(others) == {1.0}
        verified += r.feasible and verify_grasp(model, r.grasp).max_violation <= 1e-6
    assert verified >= 1


def test_soft_contacts_take_the_rigid_stage_to_feasibility_only(monkeypatch):
    # Example 1 (100 N/m contacts, deflections of 3-6 mm): no rigid optimum is of use; the
    # compliant seed probed before the stage is the one the compliant stage starts from
    model = build_kinestatic(example1(tau_lower=0.005))
    seen = _rigid_stages(monkeypatch)
    seeds = []
    real = solve.compliant_seed
    monkeypatch.setattr(solve, "compliant_seed", lambda *a: seeds.append(real(*a)) or seeds[-1])
    starts = []
    compliant = solve._compliant_stage
    monkeypatch.setattr(solve, "_compliant_stage",
                        lambda model_, full, y, *a, **k: starts.append(y)
                        or compliant(model_, full, y, *a, **k))
    verified = 0
    for restart in range(3):
        seen.clear(), seeds.clear(), starts.clear()
        r = _restart(model, restart)
        assert [optimise for optimise, _, _ in seen] == [False]
        assert len(seeds) == 1 and starts[0] is seeds[0]
        verified += r.feasible
    assert verified >= 2
