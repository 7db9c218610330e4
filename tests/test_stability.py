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


@pytest.fixture(scope="module")
def rolling():
    # contact spheres (SPEC §7): the springs fastened at the fingertip points that touched
    if not ALLEGRO.exists():
        pytest.skip("../shared/hands not available")
    return _grasps(allegro_sphere(contact_sphere=True, fingers=3))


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


@pytest.mark.parametrize("which", ["planar", "spatial", "rolling"])
def test_hessian_matches_finite_differences(which, request):
    model, grasps = request.getfixturevalue(which)
    for g in grasps:
        st = grasp_stiffness(model, g)
        H = _fd_hessian(model, g)
        np.testing.assert_allclose(st.hessian, H, rtol=0, atol=1e-6 * np.abs(H).max())
        assert np.allclose(st.hessian, st.hessian.T)


@pytest.mark.parametrize("which", ["planar", "spatial", "rolling"])
def test_a_verified_grasp_is_an_equilibrium_of_the_potential(which, request):
    # isotropic springs (k_n = k_t): the potential's gradient is the model's equilibrium and
    # controllability, which the grasp meets.  A contact sphere's normal spring acts on its
    # depth in the object, which equals the NLP's m · Δ to second order in the deflection
    # (docs/robustness.md): the grasp is an equilibrium to within that (1e-3 of F L measured)
    model, grasps = request.getfixturevalue(which)
    m, L = model.m, model.L
    tol = 1e-2 if which == "rolling" else 1e-6
    for g in grasps:
        y0 = np.concatenate([g.q_grasp, np.zeros(6)])
        P = np.concatenate([np.ones(m), np.full(3, L), np.ones(3)])
        h = 1e-6
        grad = [(potential(model, g, (y0 + h * P * e)[m:], (y0 + h * P * e)[:m])
                 - potential(model, g, (y0 - h * P * e)[m:], (y0 - h * P * e)[:m])) / (2 * h)
                for e in np.eye(m + 6)]
        v = verify_grasp(model, g)
        F = float(np.max(np.linalg.norm(v.contact_wrenches[:, :3], axis=1)))
        assert np.max(np.abs(grad)) <= tol * F * L
        assert np.max(np.abs(grad - P * grasp_stiffness(model, g).gradient)) <= 1e-6 * F * L


@pytest.mark.parametrize("which", ["planar", "spatial", "rolling"])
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
    # (a contact sphere's forces on its depth: within 1e-2 of the NLP's, above)
    np.testing.assert_allclose(st.scaled, st.stiffness * np.outer(P, P) / (F * model.L),
                               rtol=1e-2 if which == "rolling" else 1e-7)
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


# ------------------------------------------------------------------------------ loaded states
@pytest.mark.skipif(not ALLEGRO.exists(), reason="../shared/hands not available")
def test_a_loaded_equilibrium_balances_the_load_and_matches_the_grasp_stiffness():
    from kinegrasp_cli.stability import loaded_equilibrium

    model, grasps = _grasps(allegro_sphere(), count=1)
    g = grasps[0]
    X = g.palm_pose
    R, t = X[:3, :3], X[:3, 3]
    v = verify_grasp(model, g)
    F0 = float(np.mean(v.contact_forces_local[:, 0]))
    assert loaded_equilibrium(model, g, np.zeros(6)).iterations <= 1  # the grasp itself
    st = grasp_stiffness(model, g)
    for k in range(6):
        w = np.zeros(6)
        w[k] = 0.3 * F0 * (1.0 if k < 3 else model.L)
        ls = loaded_equilibrium(model, g, w)
        assert ls.converged
        # balanced, recomputed from the kinematics: the object, and every joint
        x = model.hand.kinematics(ls.q).p_HC @ R.T + t
        f = ls.forces
        assert np.abs(f.sum(axis=0) + w[:3]).max() <= 1e-8 * F0
        assert np.abs(np.cross(x - ls.translation, f).sum(axis=0) + w[3:]).max() \
            <= 1e-8 * F0 * model.L
        J = R @ model.hand.kinematics(ls.q).J_HC
        joints = model.stiffness * (ls.q - g.q_ref) + np.einsum("cim,ci->m", J, f)
        assert np.abs(joints).max() <= 1e-8 * F0 * model.L
        # small loads: the displacement is the grasp stiffness's answer, to first order
        ls = loaded_equilibrium(model, g, 1e-4 * w)
        from kinegrasp_cli.geometry import so3_log

        u = np.concatenate([ls.translation, so3_log(ls.rotation)])
        np.testing.assert_allclose(u, np.linalg.solve(st.stiffness, 1e-4 * w),
                                   rtol=1e-2, atol=1e-3 * np.abs(u).max())


def test_an_unstable_grasp_finds_no_loaded_equilibrium_nearby_or_slips(planar):
    # Example 1's pinches are unstable: a push either has no equilibrium within L or one
    # outside the cones; the verifier's loads group says so
    model, grasps = planar
    strict = dataclasses.replace(model, spec=dataclasses.replace(
        model.spec, loads=tuple(load for load in _push(0.5, planar=True))))
    v = verify_grasp(strict, grasps[0])
    assert v.violations["loads"] > 1e-6


def _push(beta, planar):
    from kinegrasp_cli.specs import LoadSpec

    axes = [np.eye(3)[k] * s for k in range(2 if planar else 3) for s in (1.0, -1.0)]
    return [LoadSpec(tuple(beta * a), relative=True) for a in axes]


def test_an_unstable_pinch_diverges_in_physics_and_the_stable_one_settles(tmp_path):
    """Example 1's pinches at the paper's 0.01 N·m/rad servos: reported unstable, and the
    MuJoCo replay throws the object out even with 4× the friction.  The same forces with
    servos stiff enough to be reported stable (10-30×): the replay settles on them.  (A
    pinch whose line misses the object's centre stays about neutral however stiff the
    servos: its 6 mm spring deflections equal its lever arm.  It is skipped.)"""
    pytest.importorskip("mujoco")
    from kinegrasp_cli.cli import stored_problem
    from kinegrasp_cli.jobs import solve_problem
    from kinegrasp_cli.simulate import ReplayParams, simulate_results
    from kinegrasp_cli.specs import OutputSpec
    from kinegrasp_cli.store import read_results
    from kinegrasp_cli.verify import Grasp

    spec = dataclasses.replace(example1(tau_lower=0.006, restarts=4),
                               output=OutputSpec(path=str(tmp_path / "r.h5")))
    solve_problem(spec)
    res = read_results(tmp_path / "r.h5")
    stored = stored_problem(res)
    model = build_kinestatic(stored)
    sol = res.solutions
    params = ReplayParams(friction_scale=4.0, push=0.1)

    def grasp(model_, k, q_ref):
        gam = tuple(model_.surface.gamma_from_point(p) for p in sol["contact_points"][k])
        return Grasp(sol["palm_pose"][k], sol["q_touch"][k], sol["q_grasp"][k], q_ref, gam)

    def stiffened(k):
        """(problem, q^r) with servos stiff enough to stabilise grasp k, or None."""
        for scale in (10, 30):  # the same torques, and so the same forces
            spec_ = dataclasses.replace(stored, hand=dataclasses.replace(
                stored.hand, stiffness=scale * 0.01))
            model_ = build_kinestatic(spec_)
            q_ref = sol["q_grasp"][k] + sol["joint_torques"][k] / model_.stiffness
            if grasp_stiffness(model_, grasp(model_, k, q_ref)).smallest_eigenvalue > 0.05:
                return spec_, q_ref
        return None

    k = next((k for k in range(res.n_solutions) if stiffened(k) is not None), None)
    assert k is not None, "no stored pinch is stabilised by 10-30× stiffer servos"
    assert grasp_stiffness(model, grasp(model, k, sol["q_ref"][k])).smallest_eigenvalue < 0
    keep = {name: a[k:k + 1] for name, a in sol.items()}
    one = dataclasses.replace(res, solutions=keep)
    unstable = simulate_results(one, stored, params=params)
    assert not unstable.grasps[0].held and unstable.grasps[0].force_error > 0.5

    stiff_spec, q_ref = stiffened(k)
    keep["q_ref"] = q_ref[None, :]
    stable = simulate_results(dataclasses.replace(res, solutions=keep), stiff_spec,
                              params=params)
    # settled on its forces: a few percent at most on any CPU (1.3 % seen), the unstable one > 50 %
    assert stable.grasps[0].force_error < 0.05
    assert stable.grasps[0].drift_translation < 0.05
