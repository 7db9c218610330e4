"""verify.py: each constraint group, violated alone just past the tolerance, fails verification
naming that group; the same perturbation within the tolerance passes.

A group is violated alone either by moving the grasp along a direction no other group sees
(palm translation: reach; q^r: controllability; q^t along a redundant finger's self-motion:
non-penetration; q^g with q^r re-balanced: equilibrium) or by tightening that group's own bound
in the problem (joint and torque limits, region bounds, μ, the pad normal). The spring law has
no group of its own: the verifier computes the forces from it, so a spring that does not hold
shows up as equilibrium or controllability.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from helpers import example1, example2, with_contact_spheres

from kinegrasp_cli.batch import restart_seeds
from kinegrasp_cli.config import load_problem
from kinegrasp_cli.geometry import so3_exp
from kinegrasp_cli.model import build_kinestatic
from kinegrasp_cli.solve import solve_restart
from kinegrasp_cli.verify import Grasp, verify_grasp

TOL = 1e-6
PAST, WITHIN = 10.0 * TOL, 0.1 * TOL


def _verified(spec, restarts=6):
    model = build_kinestatic(spec)
    seeds = restart_seeds(0, restarts)
    for k in range(restarts):
        r = solve_restart(model, k, seeds[k])
        if r.feasible and verify_grasp(model, r.grasp).max_violation <= 1e-9:
            return model, r.grasp
    pytest.fail(f"none of {restarts} restarts of {spec.name} verified to 1e-9")


@pytest.fixture(scope="module")
def planar():
    return _verified(example1(tau_lower=0.005))


@pytest.fixture(scope="module")
def spatial():
    return _verified(example2(friction=0.45))


def _assert_alone(model, grasp, group, eps):
    v = verify_grasp(model, grasp)
    others = {k: x for k, x in v.violations.items() if k != group}
    assert max(others.values()) <= WITHIN, others
    if eps > TOL:
        assert v.max_violation > TOL and max(v.violations, key=v.violations.get) == group
    else:
        assert v.max_violation <= TOL
    return v.violations[group]


@pytest.mark.parametrize("eps", [PAST, WITHIN])
@pytest.mark.parametrize("which", ["planar", "spatial"])
def test_reach(which, eps, request):
    model, g = request.getfixturevalue(which)
    # the palm translated, so the fingertips leave the contact points; the springs, forces
    # and Jacobians move with it.  Along a direction that takes no chain point nearer to a
    # tangent plane (the shipped grasps touch them: non-penetration is active).
    M = verify_grasp(model, g).contact_normals
    d = np.array([-M[0, 1], M[0, 0], 0.0]) if model.planar else np.cross(M[0], M[1])
    d /= np.linalg.norm(d)
    d *= -np.sign(M[1 if model.planar else 2] @ d) or 1.0
    X = g.palm_pose.copy()
    X[:3, 3] += eps * model.L * d
    got = _assert_alone(model, g._replace(palm_pose=X), "reach", eps)
    assert got >= eps / math.sqrt(3) * (1 - 1e-3) and got <= eps * (1 + 1e-3)


@pytest.mark.parametrize("eps", [PAST, WITHIN])
def test_alignment(spatial, eps):
    model, g = spatial
    # the thumb's pad normal turned by eps in the problem: only the alignment sees it
    spec = model.spec
    u = np.asarray(spec.hand.fingers[0].contact_normal, dtype=float)
    axis = np.cross(u, [0.0, 0.0, 1.0] if abs(u[2]) < 0.9 else [1.0, 0.0, 0.0])
    u2 = so3_exp(eps * axis / np.linalg.norm(axis)) @ u
    fingers = (dataclasses.replace(spec.hand.fingers[0], contact_normal=tuple(u2)),
               *spec.hand.fingers[1:])
    turned = build_kinestatic(dataclasses.replace(
        spec, hand=dataclasses.replace(spec.hand, fingers=fingers)))
    got = _assert_alone(turned, g, "align", eps)
    assert got == pytest.approx(eps, rel=1e-2, abs=1e-12)


def _hand_with_limits(model, j, lower=None, upper=None):
    hand = model.hand.__class__.__new__(model.hand.__class__)
    hand.__dict__.update(model.hand.__dict__)
    hand.lower, hand.upper = model.hand.lower.copy(), model.hand.upper.copy()
    if lower is not None:
        hand.lower[j] = lower
    if upper is not None:
        hand.upper[j] = upper
    return dataclasses.replace(model, hand=hand)


@pytest.mark.parametrize("eps", [PAST, WITHIN])
@pytest.mark.parametrize("which", ["planar", "spatial"])
def test_joint_limits(which, eps, request):
    model, g = request.getfixturevalue(which)
    j = 0
    tight = _hand_with_limits(model, j, upper=max(g.q_touch[j], g.q_grasp[j]) - eps)
    got = _assert_alone(tight, g, "joint_limits", eps)
    assert got == pytest.approx(eps, rel=1e-6)


@pytest.mark.parametrize("eps", [PAST, WITHIN])
def test_region_bounds(planar, eps):
    model, g = planar
    gamma0 = float(g.gamma[0][0])
    bounds = list(model.gamma_bounds)
    bounds[0] = np.array([[gamma0 + eps, gamma0 + 1.0]])
    got = _assert_alone(dataclasses.replace(model, gamma_bounds=tuple(bounds)), g,
                        "gamma_bounds", eps)
    assert got == pytest.approx(eps, rel=1e-6)


@pytest.mark.parametrize("eps", [PAST, WITHIN])
@pytest.mark.parametrize("which", ["planar", "spatial"])
def test_friction_cone(which, eps, request):
    model, g = request.getfixturevalue(which)
    v = verify_grasp(model, g)
    fn, ft = v.contact_forces_local[:, 0], v.contact_forces_local[:, 1]
    Fmax = float(np.max(np.linalg.norm(v.contact_wrenches[:, :3], axis=1)))
    # μ lowered until the most demanding contact is eps (in the grasp's force unit) outside
    c = int(np.argmax(ft / fn))
    mu = (ft[c] - eps * Fmax) / fn[c]
    got = _assert_alone(dataclasses.replace(model, mu=mu), g, "friction", eps)
    assert got == pytest.approx(eps, rel=1e-6)


def _torque_unit(model, v):
    return float(np.max(np.abs(v.joint_torques[model.loaded])))


@pytest.mark.parametrize("eps", [PAST, WITHIN])
@pytest.mark.parametrize("which", ["planar", "spatial"])
@pytest.mark.parametrize("bound", ["torque_lower", "torque_upper"])
def test_torque_bounds(which, bound, eps, request):
    model, g = request.getfixturevalue(which)
    v = verify_grasp(model, g)
    unit = _torque_unit(model, v)
    tau = np.abs(v.joint_torques)
    j = int(np.flatnonzero(model.loaded)[0])
    if bound == "torque_lower":
        lo = model.tau_lower.copy()
        lo[j] = tau[j] + eps * unit
        tight = dataclasses.replace(model, tau_lower=lo)
    else:
        hi = model.tau_upper.copy()
        hi[j] = tau[j] - eps * unit
        tight = dataclasses.replace(model, tau_upper=hi)
    got = _assert_alone(tight, g, bound, eps)
    assert got == pytest.approx(eps, rel=1e-6)


@pytest.mark.parametrize("eps", [PAST, WITHIN])
@pytest.mark.parametrize("which", ["planar", "spatial"])
def test_controllability(which, eps, request):
    model, g = request.getfixturevalue(which)
    v = verify_grasp(model, g)
    # q^r of the joint with the most torque, moved to raise that torque by eps of it: the
    # springs' torques no longer match; the bounds (checked loose here) are not what is tested
    unit = _torque_unit(model, v)
    j = int(np.argmax(np.abs(v.joint_torques) * model.loaded))
    qr = g.q_ref.copy()
    grow = eps * unit / (1.0 + eps)  # so that the new largest torque, as the unit, sees eps
    qr[j] += math.copysign(grow, v.joint_torques[j]) / model.stiffness[j]
    loose = dataclasses.replace(model, tau_lower=np.zeros(model.m),
                                tau_upper=np.full(model.m, np.inf))
    got = _assert_alone(loose, g._replace(q_ref=qr), "controllability", eps)
    assert got == pytest.approx(eps, rel=1e-3)


@pytest.mark.parametrize("eps", [PAST, WITHIN])
@pytest.mark.parametrize("which", ["planar", "spatial"])
def test_equilibrium(which, eps, request):
    model, g = request.getfixturevalue(which)
    # q^g of one joint moved so that its finger's force changes, and q^r moved with it so that
    # the joints balance the new forces exactly: only the object's equilibrium is broken (the
    # torque bounds and the cone, active in these grasps, are loosened: not what is tested)
    loose = dataclasses.replace(model, tau_lower=np.zeros(model.m),
                                tau_upper=np.full(model.m, np.inf), mu=2.0 * model.mu)
    j = int(np.flatnonzero(model.loaded)[0])

    def moved(delta):
        qg = g.q_grasp.copy()
        qg[j] += delta
        moved_grasp = g._replace(q_grasp=qg)
        v = verify_grasp(loose, moved_grasp)
        kg = model.hand.kinematics(qg)
        R = g.palm_pose[:3, :3]
        tau = sum(kg.J_HC[c].T @ (R.T @ v.contact_wrenches[c, :3]) for c in range(model.n))
        return moved_grasp._replace(q_ref=qg + tau / model.stiffness)

    def equilibrium(delta):
        return verify_grasp(loose, moved(delta)).violations["equilibrium"]

    # the step that gives eps: equilibrium grows linearly with it; one secant step and a check
    d1 = 1e-6
    delta = d1 * eps / equilibrium(d1)
    delta *= eps / equilibrium(delta)
    got = _assert_alone(loose, moved(delta), "equilibrium", eps)
    assert got == pytest.approx(eps, rel=1e-2)


# ----------------------------------------------------------------------- non-penetration
REDUNDANT_URDF = """<robot name="planar_3r">
  <link name="palm"/>
  {links}
</robot>"""


def _redundant_hand(tmp: Path) -> Path:
    """Example 1's hand with three 8 mm phalanges per finger: the fingertip's position leaves
    one self-motion per finger (the distal phalanx turns about the fingertip)."""
    parts = []
    for side, x, axis in (("right", 0.01, 1), ("left", -0.01, -1)):
        parent = "palm"
        for k, origin in enumerate(((x, 0.0), (0.0, 0.008), (0.0, 0.008))):
            link = f"{side}_{k}"
            parts.append(f'<link name="{link}"/>')
            parts.append(
                f'<joint name="{side}_j{k}" type="revolute"><parent link="{parent}"/>'
                f'<child link="{link}"/><origin xyz="{origin[0]} {origin[1]} 0"/>'
                f'<axis xyz="0 0 {axis}"/><limit lower="-2.8" upper="2.8" effort="1" '
                f'velocity="1"/></joint>')
            parent = link
    path = tmp / "planar_3r.urdf"
    path.write_text(REDUNDANT_URDF.format(links="\n  ".join(parts)))
    return path


@pytest.fixture(scope="module")
def redundant(tmp_path_factory):
    urdf = _redundant_hand(tmp_path_factory.mktemp("hand"))
    spec = example1(tau_lower=0.002)
    fingers = tuple(dataclasses.replace(f, link=f"{f.name}_2", contact_point=(0.0, 0.008, 0.0))
                    for f in spec.hand.fingers)
    spec = dataclasses.replace(spec, hand=dataclasses.replace(spec.hand, urdf=str(urdf),
                                                              fingers=fingers))
    return _verified(spec, restarts=8)


def _depth(model, grasp, c, point):
    """Signed distance [m] of chain point ``point`` of finger c outside contact c's tangent
    line, in the touching configuration."""
    v = verify_grasp(model, grasp)
    X = grasp.palm_pose
    r = model.hand.kinematics(grasp.q_touch).p_HR[point] @ X[:3, :3].T + X[:3, 3]
    return float(v.contact_normals[c] @ (v.contact_points[c] - r))


def _self_motion(model, grasp, c, angle):
    """q^t with finger c's distal joint turned by ``angle`` and its first two joints solved so
    that the fingertip stays where it was (Newton on the 2 x 2 position Jacobian)."""
    hand = model.hand
    joints = np.flatnonzero(np.abs(hand.kinematics(grasp.q_touch).J_HC[c][:2]).sum(axis=0) > 0)
    first, distal = joints[:2], joints[2]
    target = hand.kinematics(grasp.q_touch).p_HC[c]
    q = grasp.q_touch.copy()
    q[distal] += angle
    for _ in range(30):
        k = hand.kinematics(q)
        err = (k.p_HC[c] - target)[:2]
        if np.max(np.abs(err)) <= 1e-15:
            break
        q[first] -= np.linalg.solve(k.J_HC[c][:2][:, first], err)
    return q


@pytest.mark.parametrize("eps", [PAST, WITHIN])
def test_nonpenetration(redundant, eps):
    model, g = redundant
    c = 0
    chain = np.flatnonzero(np.asarray(model.hand.chain_finger) == c)
    # the distal joint's origin: the self-motion swings it about the fixed fingertip
    point = int(chain[-1])
    L = model.L

    def excess(angle):  # how far inside the tangent line, in L, minus eps
        q = _self_motion(model, g, c, angle)
        return -_depth(model, g._replace(q_touch=q), c, point) / L - eps

    # turn the distal phalanx (either way) until its joint crosses the tangent line by eps
    angles = [s * a for a in np.linspace(0.02, 2.5, 125) for s in (1.0, -1.0)]
    hi = next(a for a in angles if excess(a) > 0)
    lo = hi - math.copysign(0.02, hi)
    assert excess(lo) < 0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if excess(mid) > 0 else (mid, hi)
    q = _self_motion(model, g, c, hi)
    got = _assert_alone(model, g._replace(q_touch=q), "nonpenetration", eps)
    assert got == pytest.approx(eps, rel=1e-3)


def test_every_group_of_a_shipped_problem_is_covered():
    """The groups the tests above violate are every group the verifier reports for the
    shipped examples (a new group needs its own test here)."""
    covered = {"reach", "align", "nonpenetration", "joint_limits", "gamma_bounds", "equilibrium",
               "friction", "controllability", "torque_upper", "torque_lower"}
    repo = Path(__file__).resolve().parents[1] / "configs"
    for name in ("example1.yaml", "example2.yaml"):
        model = build_kinestatic(load_problem(repo / name))
        m, n = model.m, model.n
        gamma = tuple(np.zeros(model.surface.dim) for _ in range(n))
        g = Grasp(np.eye(4), np.zeros(m), np.zeros(m), np.zeros(m), gamma)
        assert set(verify_grasp(model, g).violations) <= covered


def test_a_contact_sphere_is_verified_at_its_rolling_point():
    # the verifier recomputes the contact from the sphere and the object normal at the
    # returned γ: s(γ) = c + ρ m(γ), the sphere's point whose outward normal is m; read as
    # fixed points at the centres, the same grasp misses the object by the radius
    rho = 0.008
    spec = with_contact_spheres(example2(friction=0.45), rho)
    model, g = _verified(spec, restarts=4)
    v = verify_grasp(model, g)
    X = g.palm_pose
    c = model.hand.kinematics(g.q_touch).p_HC @ X[:3, :3].T + X[:3, 3]
    np.testing.assert_allclose(v.contact_points, c + rho * v.contact_normals,
                               atol=TOL * model.L)
    centres = tuple(dataclasses.replace(f, contact_radius=0.0) for f in spec.hand.fingers)
    fixed = build_kinestatic(dataclasses.replace(
        spec, hand=dataclasses.replace(spec.hand, fingers=centres)))
    reach = verify_grasp(fixed, g).violations["reach"]
    assert rho / (math.sqrt(3) * model.L) * (1 - 1e-3) <= reach <= rho / model.L * (1 + 1e-3)
    # and as fixed points at the link points that touched (c + ρ (R R^t_HL)ᵀ m), the paper's
    # model, it is the same grasp: every constraint holds there too, but for the alignment of
    # the pad normal, which the rolling contact does not need
    kt = model.hand.kinematics(g.q_touch)
    touched = tuple(dataclasses.replace(
        f, contact_point=tuple(np.asarray(f.contact_point) + rho * (X[:3, :3] @ kt.R_HL[c]).T
                               @ v.contact_normals[c]), contact_radius=0.0)
        for c, f in enumerate(spec.hand.fingers))
    paper = build_kinestatic(dataclasses.replace(
        spec, hand=dataclasses.replace(spec.hand, fingers=touched),
        contacts=dataclasses.replace(spec.contacts, normal_alignment=False)))
    assert verify_grasp(paper, g).max_violation <= TOL
