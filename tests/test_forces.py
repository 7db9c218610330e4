"""Contact forces of the rigid stages and the compliant seed (kinegrasp_cli.forces)."""

from __future__ import annotations

import helpers
import numpy as np
import pytest
from helpers import example1

from kinegrasp_cli.batch import restart_seeds
from kinegrasp_cli.forces import (demand_at_ceiling, fingertip_ik, force_unit, squeeze_friction)
from kinegrasp_cli.model import build_kinestatic
from kinegrasp_cli.settings import SolverSettings
from kinegrasp_cli.solve import solve_restart

S = SolverSettings()


def test_fingertip_ik_reaches_a_far_reachable_target():
    """Regression: the compliant seed's IK (undamped Gauss-Newton steps) settled into a
    two-cycle millimetres from targets like this one, on Example 1's two-link fingers."""
    model = build_kinestatic(example1())
    hand = model.hand
    q_star = np.array([0.9, -0.5, 0.7, -0.3])
    q0 = np.array([0.2, -0.03, 0.07, 0.09])
    target = hand.kinematics(q_star).p_HC
    q = fingertip_ik(hand, q0, target, model.L)
    err = np.abs(hand.kinematics(q).p_HC - target).max()
    assert err <= 1e-9 * model.L
    assert np.all((hand.lower <= q) & (q <= hand.upper))


def test_fingertip_ik_of_an_unreachable_target_is_a_least_squares_point():
    model = build_kinestatic(example1())
    hand = model.hand
    q0 = np.array([0.2, -0.03, 0.07, 0.09])
    k0 = hand.kinematics(q0)
    target = k0.p_HC * 3.0  # three times as far from the palm: out of reach
    q = fingertip_ik(hand, q0, target, model.L)
    k = hand.kinematics(q)
    err = (k.p_HC - target).reshape(-1)
    assert err @ err < ((k0.p_HC - target).reshape(-1) ** 2).sum()
    # stationary within the joint limits: no free joint has a descent direction left
    g = k.J_HC.reshape(err.size, -1).T @ err
    at_lo, at_hi = q <= hand.lower + 1e-12, q >= hand.upper - 1e-12
    inner = ~(at_lo | at_hi)
    assert np.all(np.abs(g[inner]) <= 1e-3 * np.abs(g).max())
    assert np.all(g[at_lo] >= 0.0) and np.all(g[at_hi] <= 0.0)


def test_the_rigid_stage_force_unit_is_the_rms_start_force_at_least_f0():
    model = build_kinestatic(helpers.example2())
    F0 = model.F0
    F = np.zeros((model.n, 3))
    F[:, 0] = [30.0 * F0, 40.0 * F0, 0.0][: model.n]
    want = np.sqrt(np.mean(np.sum(F * F, axis=1))) / F0
    assert force_unit(model, F) == pytest.approx(want, rel=1e-14)
    assert force_unit(model, 0.1 * F0 * np.ones((model.n, 3))) == 1.0  # small: F0 stays
    assert force_unit(model, np.zeros((model.n, 3))) == 1.0
    assert force_unit(model, np.full((model.n, 3), np.nan)) == 1.0


def test_a_demand_at_the_loosened_cone_is_only_a_lower_bound():
    # the squeeze allows max(2μ, 1)
    assert squeeze_friction(0.45) == 1.0 and squeeze_friction(0.8) == 1.6
    assert demand_at_ceiling(1.0009, 0.45) and demand_at_ceiling(0.9995, 0.45)
    assert not demand_at_ceiling(0.53, 0.45)
    assert not demand_at_ceiling(0.9995, 0.45, SolverSettings(demand_at_ceiling=1e-4))


# --------------------------------------------------------------- least-energy forces
def _energy_forces_calls(spec, restarts):
    """(model, [(nlp, y, signs, F in, F out)]) of every least-energy forces computation in
    the restarts ``restarts`` (indices, seed 0)."""
    model = build_kinestatic(spec)
    events = []
    seeds = restart_seeds(0, max(restarts) + 1)
    for i in restarts:
        solve_restart(model, i, seeds[i], observe=events.append)
    calls = [(e.nlp, e.info["y"], e.info["signs"], e.info["F_in"], e.info["F"])
             for e in events if e.name == "least_energy_forces"]
    return model, calls


def _statics(model, nlp, y, F):
    """(net force [N], net moment [N·m], torques τ (m,) [N·m], friction demand per contact)."""
    R = nlp.palm_rotation(y)
    kt = model.hand.kinematics(y[nlp.layout.qt])
    gam = np.stack([np.asarray(g, dtype=float) for g in nlp.gammas(y)])
    S_, M = model.surface.points(gam), model.surface.normals(gam)
    tau = sum(kt.J_HC[c].T @ (R.T @ F[c]) for c in range(model.n))
    fn = np.sum(F * M, axis=1)
    ft = np.linalg.norm(F - fn[:, None] * M, axis=1)
    return F.sum(axis=0), np.cross(S_, F).sum(axis=0), tau, ft / fn


@pytest.mark.slow
@pytest.mark.parametrize("which, options, restarts", [
    ("example1", {}, range(4)),
    ("example2", {"friction": 0.45}, range(8)),  # some squeezes leave room within 0.9 μ
])
def test_least_energy_forces_meet_their_bounds_with_less_energy(which, options, restarts):
    model, calls = _energy_forces_calls(getattr(helpers, which)(**options), restarts)
    changed = [c for c in calls if not np.array_equal(c[3], c[4])]
    assert changed, "no restart reached the forces, or none improved"
    for nlp, y, signs, F_in, F in changed:
        net_f, net_m, tau, demand = _statics(model, nlp, y, F)
        assert np.abs(net_f).max() <= 1e-8 * model.F0
        assert np.abs(net_m).max() <= 1e-8 * model.F0 * model.L
        assert np.all(demand <= S.energy_friction * model.mu * (1 + 1e-6) + 1e-3)
        lo = model.loaded & (model.tau_lower > 0)
        s = np.asarray(signs)
        assert np.all(s[lo] * tau[lo] >= S.energy_lower * model.tau_lower[lo] * (1 - 1e-6))
        up = model.loaded & np.isfinite(model.tau_upper)
        assert np.all(np.abs(tau[up]) <= S.energy_upper * model.tau_upper[up] * (1 + 1e-6))
        tau_in = _statics(model, nlp, y, F_in)[2]
        energy = lambda t: 0.5 * float(t @ (t / model.stiffness))  # noqa: E731
        assert energy(tau) < energy(tau_in)


def test_least_energy_forces_of_two_planar_contacts_are_the_least_squeeze():
    """Two contacts in the plane balance only with opposite forces along the line through
    them; the least energy is then the smallest squeeze that meets a lower torque bound."""
    model, calls = _energy_forces_calls(example1(), range(4))
    changed = [c for c in calls if not np.array_equal(c[3], c[4])]
    assert changed
    for nlp, y, signs, _, F in changed:
        gam = np.stack([np.asarray(g, dtype=float) for g in nlp.gammas(y)])
        P = model.surface.points(gam)
        d = (P[1] - P[0]) / np.linalg.norm(P[1] - P[0])
        np.testing.assert_allclose(F[0], -F[1], atol=1e-8 * model.F0)
        assert np.linalg.norm(np.cross(F[0], d)) <= 1e-6 * np.linalg.norm(F[0])
        tau = _statics(model, nlp, y, F)[2]
        lo = model.loaded & (model.tau_lower > 0)
        slack = np.asarray(signs)[lo] * tau[lo] - S.energy_lower * model.tau_lower[lo]
        assert abs(slack.min()) <= 1e-6 * model.tau0
