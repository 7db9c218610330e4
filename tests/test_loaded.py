"""The loaded stage (loaded.py): each load's equilibrium as variables of the NLP, with exact
Jacobians; its rows vanish at the loaded states the verifier's Newton finds."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from helpers import ALLEGRO, allegro_sphere, example1, example2, random_point, with_contact_spheres

from kinegrasp_cli.batch import restart_seeds
from kinegrasp_cli.config import ROBUST_PUSH, push_loads
from kinegrasp_cli.loaded import load_wrenches
from kinegrasp_cli.model import build_kinestatic
from kinegrasp_cli.problem import GraspNLP, Stage
from kinegrasp_cli.solve import grasp_from_y, loaded_start
from kinegrasp_cli.settings import SolverSettings
from kinegrasp_cli.solve import solve_restart
from kinegrasp_cli.specs import LoadSpec
from kinegrasp_cli.stability import loaded_equilibria

LOADED = {"load_controllability": ("eq", "τ0"), "load_equilibrium": ("eq", "F0, F0·L"),
          "load_friction": ("ineq", "F0"), "load_torque_upper": ("ineq", "τ0")}


def _with_loads(spec):
    """Two relative pushes and an absolute wrench in the palm frame (both kinds of load whose
    wrench depends on the variables, and one that does not)."""
    loads = (*push_loads(0.5, spec.planar)[:2],
             LoadSpec((0.1, -0.2, 0.3), (0.001, 0.002, -0.003), frame="palm"))
    return dataclasses.replace(spec, loads=loads)


def _loaded_point(spec, seed):
    """A random point of the loaded stage: a perturbed seed, loaded states near q^g."""
    model, place, y = random_point(spec, seed)
    rng = np.random.default_rng([seed, 1])  # the loaded states' perturbation
    nlp = GraspNLP(model, place.R0, place.align_axes, Stage(loads=True))
    lay = nlp.layout
    out = np.zeros(lay.size)
    out[:y.size] = y
    for q, u in zip(lay.loads.q, lay.loads.u):
        out[q] = y[lay.qg] + rng.normal(scale=0.02, size=q.stop - q.start)
        out[u] = rng.normal(scale=0.05, size=u.stop - u.start) * nlp.scale[u]
    return model, nlp, out


CASES = [("ex1-PCWF", lambda: example1()), ("ex1-PC", lambda: example1(model="PC")),
         ("ex2-PCWF", lambda: example2()), ("ex2-PC", lambda: example2(model="PC")),
         # contact spheres (SPEC §7), mixed with a fixed point
         ("ex1-spheres", lambda: with_contact_spheres(example1(), 0.002)),
         ("ex2-spheres", lambda: with_contact_spheres(example2(), 0.008, fingers=(0, 2))),
         ("ex2-PC-spheres", lambda: with_contact_spheres(example2(model="PC"), 0.008))]


@pytest.mark.parametrize("name,make", CASES, ids=[c[0] for c in CASES])
def test_loaded_groups_rows_units_and_finite_differences(name, make):
    model, nlp, y = _loaded_point(_with_loads(make()), 1)
    K, lay = len(nlp.model.spec.loads), nlp.layout
    assert lay.loads.count == K and lay.size == lay.loads.size
    size = {g.name: g for g in nlp.groups}
    assert size["load_controllability"].size == K * model.m
    assert size["load_equilibrium"].size == K * (3 if model.planar else 6)
    assert size["load_friction"].size == K * model.n
    assert size["load_torque_upper"].size == K * 2 * len(nlp.upper_idx)
    pt = nlp.point(y)
    ev = nlp.evaluate(nlp.z_from_y(y))
    for name_, (kind, unit) in LOADED.items():
        g = size[name_]
        assert (g.kind, g.unit) == (kind, unit)
        value, J = g.value(pt), g.jacobian(pt)
        c, Jz = (ev.ceq, ev.Jeq) if kind == "eq" else (ev.cin, ev.Jin)
        np.testing.assert_array_equal(value, c[g.rows])
        np.testing.assert_array_equal(J * nlp.scale, Jz[g.rows])
        np.testing.assert_array_equal(g.value(nlp.point(y, jac=False)), value)
        h, fd = 1e-6, np.zeros_like(J)
        for k in range(y.size):
            e = np.zeros(y.size)
            e[k] = h * nlp.scale[k]
            fd[:, k] = (g.value(nlp.point(y + e, jac=False))
                        - g.value(nlp.point(y - e, jac=False))) / (2 * h)
        err = np.max(np.abs(J * nlp.scale - fd)) / max(1.0, float(np.max(np.abs(fd))))
        assert err < 1e-5, f"{name_}: analytic vs FD mismatch {err:.2e}"
        assert np.max(np.abs(value)) > 0  # (a random point is no loaded equilibrium)


def test_only_the_loaded_stage_has_loaded_states():
    model, nlp, _ = _loaded_point(_with_loads(example1()), 0)
    for stage in (Stage(), Stage(rigid=True, loads=True), Stage(touch=True, loads=True)):
        other = GraspNLP(model, nlp.R0, nlp.align_axes, stage)
        assert other.layout.loads.count == 0 and not set(LOADED) & {g.name for g in other.groups}
    plain = build_kinestatic(example1())
    assert GraspNLP(plain, nlp.R0, nlp.align_axes, Stage(loads=True)).layout.loads.count == 0


@pytest.mark.slow
@pytest.mark.parametrize("radius", [0.0, 0.001], ids=["points", "spheres"])
def test_the_loaded_rows_vanish_at_the_verifiers_loaded_states(radius):
    """At a verified grasp, the loaded states of the verifier's own Newton (stability.py, on
    the springs' potential) satisfy the loaded stage's equations: two implementations of the
    same equilibria agree (fixed contact points, and contact spheres fastened where they
    touched)."""
    # (1 mm tip spheres squeeze with τ^l = 0.001, as configs/example1_volumes.yaml)
    spec = example1(tau_lower=0.001 if radius else 0.006, restarts=4)
    if radius:
        spec = with_contact_spheres(spec, radius)
    spec = dataclasses.replace(spec, hand=dataclasses.replace(spec.hand, stiffness=0.05),
                               loads=tuple(push_loads(0.05, True)))
    model = build_kinestatic(spec)
    seeds = restart_seeds(0, 4)
    checked = 0
    for k in range(4):
        r = solve_restart(model, k, seeds[k])
        if not r.feasible:
            continue
        nlp = GraspNLP(model, np.eye(3), np.tile([1.0, 0.0, 0.0], (model.n, 1)),
                       Stage(loads=True))
        base = GraspNLP(model, np.eye(3), np.tile([1.0, 0.0, 0.0], (model.n, 1)), Stage())
        y = np.zeros(base.layout.size)
        lay = base.layout
        g = r.grasp
        y[lay.pose] = [g.palm_pose[0, 3], g.palm_pose[1, 3],
                       np.arctan2(g.palm_pose[1, 0], g.palm_pose[0, 0])]
        y[lay.qt], y[lay.qg], y[lay.qr] = g.q_touch, g.q_grasp, g.q_ref
        for c, gs in enumerate(lay.gamma):
            y[gs] = g.gamma[c]
        assert np.allclose(grasp_from_y(base, y).palm_pose, g.palm_pose)
        yl = loaded_start(nlp, y)
        ev = nlp.values(nlp.z_from_y(yl))
        pt = nlp.point(yl, False)
        W = load_wrenches(model, pt.R, float(pt.statics.fn.mean()))
        states = loaded_equilibria(model, grasp_from_y(nlp, yl), W)
        K = len(states)
        for name in ("load_controllability", "load_equilibrium"):
            rows = ev.ceq[nlp.group(name).rows].reshape(K, -1)
            for k, st in enumerate(states):  # (an unstable grasp may lose a load: not checked)
                if st.converged:
                    assert np.max(np.abs(rows[k])) < 1e-6, (name, k)
                    checked += 1
    assert checked >= 1


@pytest.mark.slow
@pytest.mark.skipif(not ALLEGRO.exists(), reason="../shared/hands not available")
def test_the_loaded_stage_finds_grasps_that_carry_a_push():
    """The Allegro hand's four fingertips on a sphere, robust preset: the compliant stage's
    least-energy grasps slip under the push (verification fails on `loads`); with the loaded
    stage the same restarts verify, loads included, without the cone continuation."""
    spec = allegro_sphere()
    spec = dataclasses.replace(spec, loads=tuple(push_loads(ROBUST_PUSH, False)),
                               contacts=dataclasses.replace(spec.contacts, friction_margin=0.2,
                                                            stability_margin=0.0))
    model = build_kinestatic(spec)
    seeds = restart_seeds(0, 2)
    carried = 0
    for k in range(2):
        stages: list[str] = []
        r = solve_restart(model, k, seeds[k], observe=lambda ev, out=stages: out.append(ev.name))
        assert "loaded" in stages or "carries its loads" in r.message
        if not r.feasible:
            continue
        assert r.verification.violations["loads"] <= 1e-6
        plain = solve_restart(model, k, seeds[k], settings=SolverSettings(loaded_stage=False))
        carried += int(not plain.feasible)
    assert carried >= 1
