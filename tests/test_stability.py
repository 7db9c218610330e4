"""stability.py: the potential's Hessian against finite differences, the grasp stiffness, and
what it says of known grasps (stiffer servos stabilise a pinch; the verifier's filter)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from helpers import ALLEGRO, allegro_sphere, example1, example2

from kinegrasp_cli.batch import restart_seeds
from kinegrasp_cli.model import build_kinestatic
from kinegrasp_cli.solve import solve_restart
from kinegrasp_cli.stability import grasp_stiffness, potential, spring_matrices, supported
from kinegrasp_cli.verify import verify_grasp


def _grasps(spec, count=2, restarts=6):
    model = build_kinestatic(spec)
    seeds = restart_seeds(0, restarts)
    found = []
    for k in range(restarts):
        r = solve_restart(model, k, seeds[k])
        if r.feasible:
            found.append(r.grasp)
        if len(found) == count:
            return model, found
    assert found, f"no restart of {spec.name} verified"
    return model, found


@pytest.fixture(scope="module")
def planar():
    return _grasps(example1())


@pytest.fixture(scope="module")
def spatial():
    return _grasps(example2(friction=0.45))


def _fd_hessian(model, g, h=1e-5):
    """Central second differences of V over y = (q, δp, δφ), in (rad, m / L, rad)."""
    m, L = model.m, model.L
    P = np.concatenate([np.ones(m), np.full(3, L), np.ones(3)])
    y0 = np.concatenate([g.q_grasp, np.zeros(6)])

    def V(dy):
        y = y0 + P * dy
        return potential(model, g, y[m:], y[:m])

    E = np.eye(m + 6)
    H = np.array([[(V(h * (a + b)) - V(h * (a - b)) - V(h * (b - a)) + V(-h * (a + b)))
                   / (4 * h * h) for b in E] for a in E])
    return H / P[:, None] / P[None, :]


@pytest.mark.parametrize("which", ["planar", "spatial"])
def test_hessian_matches_finite_differences(which, request):
    model, grasps = request.getfixturevalue(which)
    for g in grasps:
        st = grasp_stiffness(model, g)
        H = _fd_hessian(model, g)
        np.testing.assert_allclose(st.hessian, H, rtol=0, atol=1e-6 * np.abs(H).max())
        assert np.allclose(st.hessian, st.hessian.T)


@pytest.mark.parametrize("which", ["planar", "spatial"])
def test_a_verified_grasp_is_an_equilibrium_of_the_potential(which, request):
    # isotropic springs (k_n = k_t): the potential's gradient is the model's equilibrium and
    # controllability, which the grasp meets
    model, grasps = request.getfixturevalue(which)
    m, L = model.m, model.L
    for g in grasps:
        y0 = np.concatenate([g.q_grasp, np.zeros(6)])
        P = np.concatenate([np.ones(m), np.full(3, L), np.ones(3)])
        h = 1e-6
        grad = [(potential(model, g, (y0 + h * P * e)[m:], (y0 + h * P * e)[:m])
                 - potential(model, g, (y0 - h * P * e)[m:], (y0 - h * P * e)[:m])) / (2 * h)
                for e in np.eye(m + 6)]
        v = verify_grasp(model, g)
        F = float(np.max(np.linalg.norm(v.contact_wrenches[:, :3], axis=1)))
        assert np.max(np.abs(grad)) <= 1e-6 * F * L


@pytest.mark.parametrize("which", ["planar", "spatial"])
def test_the_grasp_stiffness_is_the_schur_complement(which, request):
    # of the finite-difference Hessian: the object's stiffness with the joints re-balanced
    model, grasps = request.getfixturevalue(which)
    g = grasps[0]
    st = grasp_stiffness(model, g)
    m = model.m
    H = _fd_hessian(model, g)
    dofs = m + (np.array([0, 1, 5]) if model.planar else np.arange(6))
    S = H[np.ix_(dofs, dofs)] - H[dofs, :m] @ np.linalg.solve(H[:m, :m], H[:m, dofs])
    np.testing.assert_allclose(st.stiffness, S, rtol=0, atol=1e-5 * np.abs(S).max())
    # in natural units: translations in L, divided by the largest force times L
    v = verify_grasp(model, g)
    F = float(np.max(np.linalg.norm(v.contact_wrenches[:, :3], axis=1)))
    P = np.array([model.L if k < 3 else 1.0 for k in dofs - m])
    np.testing.assert_allclose(st.scaled, st.stiffness * np.outer(P, P) / (F * model.L))
    assert st.smallest_eigenvalue == pytest.approx(np.linalg.eigvalsh(st.scaled)[0])


def test_stiffer_servos_stabilise_the_planar_pinch(planar):
    """The paper's Example 1 pinches are unstable at its 0.01 N·m/rad servos (the physics
    replay throws the object out); the same forces with 10× stiffer servos are stable."""
    model, grasps = planar
    for g in grasps:
        assert grasp_stiffness(model, g).smallest_eigenvalue < 0
        tau = model.stiffness * (g.q_ref - g.q_grasp)
        stiff = dataclasses.replace(model, stiffness=10 * model.stiffness)
        same_forces = g._replace(q_ref=g.q_grasp + tau / stiff.stiffness)
        st = grasp_stiffness(stiff, same_forces)
        assert st.fingers_stable and st.smallest_eigenvalue > 0


@pytest.mark.skipif(not ALLEGRO.exists(), reason="../shared/hands not available")
def test_allegro_fingertips_on_a_sphere_are_stable():
    model, grasps = _grasps(allegro_sphere(), count=2)
    for g in grasps:
        st = grasp_stiffness(model, g)
        assert st.fingers_stable and st.smallest_eigenvalue > 0
        assert verify_grasp(model, g).stability == pytest.approx(st.smallest_eigenvalue)


def test_spring_matrices():
    model = build_kinestatic(example2())
    m = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
    K = spring_matrices(model, m)
    np.testing.assert_allclose(K, 5000.0 * np.eye(3)[None].repeat(2, 0))
    pc = dataclasses.replace(model, contact_model="PC")
    np.testing.assert_allclose(spring_matrices(pc, m)[0], np.diag([0.0, 0.0, 5000.0]))


def test_soft_fingers_are_not_modelled():
    model = build_kinestatic(example1(model="SF"))
    assert not supported(model)
    with pytest.raises(ValueError, match="soft-finger"):
        grasp_stiffness(model, None)


def test_the_verifier_filters_on_a_stability_margin(planar):
    model, grasps = planar
    g = grasps[0]
    lam = verify_grasp(model, g).stability
    assert lam is not None and lam < 0  # (Example 1's pinches: about -0.7 to -1)
    strict = dataclasses.replace(model, stability_margin=0.0)
    v = verify_grasp(strict, g)
    assert v.violations["stability"] == pytest.approx(-lam)
    assert max(v.violations, key=v.violations.get) == "stability"
    loose = dataclasses.replace(model, stability_margin=None)
    assert "stability" not in verify_grasp(loose, g).violations
