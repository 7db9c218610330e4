"""End-to-end solves: verified grasps, determinism, unit-scaling invariance, diagnosis."""

from __future__ import annotations

import dataclasses
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from helpers import ALLEGRO, HANDS, SHARED_HANDS, allegro_sphere, example1, example2

from kinegrasp_cli.batch import restart_seeds, run_batch
from kinegrasp_cli.model import build_kinestatic
from kinegrasp_cli.solve import solve_restart
from kinegrasp_cli.specs import ObjectSpec
from kinegrasp_cli.verify import verify_grasp

pytestmark = pytest.mark.slow


def _reverified(model, r):
    return verify_grasp(model, r.grasp).max_violation


def test_example1_finds_distinct_verified_grasps():
    spec = example1(tau_lower=0.005, restarts=12)
    model = build_kinestatic(spec)
    batch = run_batch(spec, workers=1, model=model)
    by = {r.restart: r for r in batch.results}
    assert len(batch.ranked) >= 2
    for i in batch.ranked:
        r = by[i]
        assert r.feasible and r.max_violation <= 1e-6
        assert _reverified(model, r) <= 1e-6
        tau = np.abs(r.verification.joint_torques)
        assert np.all(tau >= 0.005 - 1e-9) and np.all(tau <= 0.1 + 1e-9)
    # at least two different touching configurations, as in the paper's Fig. 4
    qts = np.array([by[i].grasp.q_touch for i in batch.ranked])
    assert np.max(np.abs(qts - qts[0])) > 1e-2
    # ranked by objective, each grasp once
    objs = [by[i].objective for i in batch.ranked]
    assert objs == sorted(objs)
    keys = [np.concatenate([by[i].grasp.q_touch, by[i].grasp.q_grasp, by[i].grasp.q_ref,
                            by[i].grasp.palm_pose[:3, :3].ravel(),
                            by[i].grasp.palm_pose[:3, 3] / model.L])
            for i in batch.ranked]
    for a in range(len(keys)):
        for b in range(a):
            assert np.max(np.abs(keys[a] - keys[b])) > 1e-6


def test_same_seed_same_ranking_for_any_worker_count():
    spec = example1(tau_lower=0.005, restarts=6)
    one = run_batch(spec, workers=1)
    two = run_batch(spec, workers=2)
    assert one.ranked == two.ranked
    for a, b in zip(one.results, two.results):
        assert a.restart == b.restart and a.status == b.status
        np.testing.assert_array_equal(a.grasp.q_ref, b.grasp.q_ref)
        np.testing.assert_array_equal(a.grasp.palm_pose, b.grasp.palm_pose)


@pytest.mark.slow
def test_same_seed_same_ranking_with_a_learned_pinch_prior():
    # Example 2: restarts from prior_restarts on draw their pinch axes by what the first ones
    # found, on one worker as on two
    from kinegrasp_cli.settings import SolverSettings

    spec = example2(friction=0.45, restarts=SolverSettings().prior_restarts + 2)
    one = run_batch(spec, workers=1)
    two = run_batch(spec, workers=2)
    assert one.prior is not None and one.prior == two.prior
    assert one.ranked == two.ranked
    for a, b in zip(one.results, two.results):
        assert a.restart == b.restart and a.status == b.status and a.pinches == b.pinches
        np.testing.assert_array_equal(a.grasp.q_ref, b.grasp.q_ref)


def _scaled_urdf(src, dst, factor):
    tree = ET.parse(src)
    for origin in tree.iter("origin"):
        xyz = origin.get("xyz")
        if xyz:
            origin.set("xyz", " ".join(repr(float(v) * factor) for v in xyz.split()))
    tree.write(dst)


def _mm_problem(tmp_path):
    spec_m = example1(tau_lower=0.005, restarts=1)
    k = 1000.0  # m -> mm: lengths ×1000; N stays; N·m -> N·mm; N/m -> N/mm
    urdf = tmp_path / "planar_2f_mm.urdf"
    _scaled_urdf(HANDS / "planar_2f.urdf", urdf, k)
    h = spec_m.hand
    spec_mm = dataclasses.replace(
        spec_m,
        hand=dataclasses.replace(
            h, urdf=str(urdf), stiffness=0.01 * k, torque_lower=0.005 * k, torque_upper=0.1 * k,
            fingers=tuple(dataclasses.replace(f, contact_point=tuple(k * x for x in f.contact_point))
                          for f in h.fingers)),
        object=ObjectSpec("ellipse", (8.0, 7.0)),
        contacts=dataclasses.replace(spec_m.contacts, stiffness=(100.0 / k, 100.0 / k)),
    )
    return build_kinestatic(spec_m), build_kinestatic(spec_mm), k


def test_nlp_in_millimetres_equals_metres(tmp_path):
    """The scaled NLP (variables, residuals, Jacobians) does not depend on the unit system."""
    from kinegrasp_cli.problem import GraspNLP, Stage
    from kinegrasp_cli.placement import initial_placement

    m, mm, _ = _mm_problem(tmp_path)
    for i, seed in enumerate(restart_seeds(5, 3)):
        pa = initial_placement(m, np.random.default_rng(seed))
        pb = initial_placement(mm, np.random.default_rng(seed))
        for stage in (Stage(touch=True), Stage(rigid=True), Stage()):
            a = GraspNLP(m, pa.R0, pa.align_axes, stage)
            b = GraspNLP(mm, pb.R0, pb.align_axes, stage)
            za, zb = a.z_from_y(pa.y0), b.z_from_y(pb.y0)
            np.testing.assert_allclose(zb, za, atol=1e-12)
            ea, eb = a.evaluate(za), b.evaluate(zb)
            for x, y in ((ea.ceq, eb.ceq), (ea.cin, eb.cin), (ea.Jeq, eb.Jeq), (ea.Jin, eb.Jin),
                         (ea.df, eb.df)):
                np.testing.assert_allclose(y, x, atol=1e-11)


def test_problem_in_millimetres_solves_like_metres(tmp_path):
    """SPEC §2: the solver must not depend on the unit system.

    From the same (dimensionless) start, the optimizer follows the same path in mm as in m and
    returns the same configurations.  (Whole restarts contain discrete decisions on thresholds,
    e.g. whether a placement reached touch, that rounding can flip, so they are compared from
    a common start rather than end to end.)
    """
    from kinegrasp_cli.problem import GraspNLP, Stage
    from kinegrasp_cli.placement import initial_placement
    from kinegrasp_cli.stages import run_stage

    m, mm, k = _mm_problem(tmp_path)
    seeds = restart_seeds(3, 8)
    compared = 0
    for i in range(8):
        a = solve_restart(m, i, seeds[i])
        if not a.feasible:
            continue
        place = initial_placement(m, np.random.default_rng(seeds[i]))
        nlp_m = GraspNLP(m, place.R0, place.align_axes, Stage())
        nlp_mm = GraspNLP(mm, place.R0, place.align_axes, Stage())
        lay = nlp_m.layout
        y = np.zeros(lay.size)
        y[lay.trans] = a.grasp.palm_pose[:2, 3]
        y[lay.rot] = np.arctan2(a.grasp.palm_pose[1, 0], a.grasp.palm_pose[0, 0])
        y[lay.qt], y[lay.qg], y[lay.qr] = a.grasp.q_touch, a.grasp.q_grasp, a.grasp.q_ref
        for c, g in enumerate(lay.gamma):
            y[g] = a.grasp.gamma[c]
        z0 = nlp_m.z_from_y(y) + np.random.default_rng(i).normal(scale=1e-2, size=lay.size)
        free = np.arange(lay.n_core)
        ra = run_stage(nlp_m, z0, free, "slsqp", 300, 1e-6, float("inf"))
        rb = run_stage(nlp_mm, z0.copy(), free, "slsqp", 300, 1e-6, float("inf"))
        np.testing.assert_allclose(rb.z, ra.z, atol=1e-6)
        ya, yb = nlp_m.y_from_z(ra.z), nlp_mm.y_from_z(rb.z)
        np.testing.assert_allclose(yb[lay.trans], k * ya[lay.trans], atol=1e-3)
        compared += 1
    assert compared >= 1


def test_infeasible_problem_is_diagnosed():
    from kinegrasp_cli.jobs import diagnose

    spec = example1(tau_lower=0.03, restarts=3)  # three times the paper's bound: out of reach
    batch = run_batch(spec, workers=1)
    assert batch.ranked == []
    d = diagnose(batch)
    assert d.restarts == 3 and d.best_violation > 1e-6
    assert sum(d.worst_groups.values()) == 3
    assert set(d.worst_groups) <= set(d.group_best) | {"crashed"}


@pytest.mark.skipif(not ALLEGRO.exists(), reason="../shared/hands not available")
def test_allegro_four_fingers_on_a_sphere():
    spec = allegro_sphere(restarts=3)
    model = build_kinestatic(spec)
    batch = run_batch(spec, workers=1, model=model)
    assert batch.ranked, [r.message for r in batch.results]
    r = {r.restart: r for r in batch.results}[batch.ranked[0]]
    assert _reverified(model, r) <= 1e-6
    # every fingertip pushes on the sphere
    assert np.all(r.verification.contact_forces_local[:, 0] > 0)


@pytest.mark.skipif(not ALLEGRO.exists(), reason="../shared/hands not available")
def test_allegro_fingertip_hemispheres_roll_on_a_sphere():
    # contact spheres (SPEC §7): each fingertip touches on its 12 mm hemisphere, at the point
    # whose outward normal is the object's inward one, and the verifier agrees
    spec = allegro_sphere(restarts=3, contact_sphere=True)
    model = build_kinestatic(spec)
    batch = run_batch(spec, workers=1, model=model)
    assert batch.ranked, [r.message for r in batch.results]
    for i in batch.ranked:
        r = {r.restart: r for r in batch.results}[i]
        assert _reverified(model, r) <= 1e-6
        X = r.grasp.palm_pose
        c = model.hand.kinematics(r.grasp.q_touch).p_HC @ X[:3, :3].T + X[:3, 3]
        v = r.verification
        np.testing.assert_allclose(v.contact_points, c + 0.012 * v.contact_normals,
                                   atol=1e-6 * model.L)
        assert np.all(v.contact_forces_local[:, 0] > 0)


@pytest.mark.parametrize("hand,palm,tips,point,obj", [
    # the Barrett hand's distal links have their tips at about (-0.038, 0.034, 0); its
    # coupled distal joints are not encoded, so each is a joint of its own
    ("barrett_hand/bhand_model_kin.urdf", "base_link",
     ("finger_1_dist_link", "finger_2_dist_link", "finger_3_dist_link"), (-0.038, 0.034, 0.0),
     ObjectSpec("cylinder", (0.035, 0.035, 0.06))),
    ("dclaw_gripper/dclaw_gripper_kin.urdf", "base", ("link_f1_head", "link_f2_head", "link_f3_head"),
     (0.0, 0.0, 0.0), ObjectSpec("sphere", (0.04, 0.04, 0.04))),
], ids=["barrett-cylinder", "dclaw-sphere"])
def test_three_finger_hands_it_was_not_tuned_on(hand, palm, tips, point, obj):
    urdf = SHARED_HANDS / hand
    if not urdf.exists():
        pytest.skip("third-party hands not available")
    spec = allegro_sphere(restarts=3)
    spec = dataclasses.replace(
        spec, name=hand.split("/")[0], object=obj,
        hand=dataclasses.replace(spec.hand, urdf=str(urdf), palm_link=palm,
                                 fingers=tuple(dataclasses.replace(spec.hand.fingers[0], name=t,
                                                                   link=t, contact_point=point)
                                               for t in tips)),
        contacts=dataclasses.replace(spec.contacts, friction=0.6, normal_alignment=False))
    model = build_kinestatic(spec)
    batch = run_batch(spec, workers=1, model=model)
    feasible = [r for r in batch.results if r.feasible]
    assert len(feasible) >= 2, [r.message for r in batch.results]  # (measured: 16 of 16)
    for r in feasible:
        assert _reverified(model, r) <= 1e-6
        assert np.all(r.verification.contact_forces_local[:, 0] > 0)


def test_trust_constr_behind_the_same_interface():
    spec = example1(tau_lower=0.006, restarts=3, method="trust-constr")
    model = build_kinestatic(spec)
    batch = run_batch(spec, workers=1, model=model)
    assert batch.ranked, [(r.status.name, r.message) for r in batch.results]
    for i in batch.ranked:
        r = {r.restart: r for r in batch.results}[i]
        assert _reverified(model, r) <= 1e-6
        assert r.message  # scipy's raw message is kept


def test_a_dying_worker_is_recorded_and_the_run_completes(monkeypatch):
    """A worker that dies (here: os._exit in restart 2) costs only that restart."""
    from kinegrasp_cli.batch import FAULT_ENV
    from kinegrasp_cli.solve import Outcome, Status

    monkeypatch.setenv(FAULT_ENV, "2")
    spec = example1(tau_lower=0.006, restarts=5)
    batch = run_batch(spec, workers=2)
    assert [r.restart for r in batch.results] == [0, 1, 2, 3, 4]
    status = {r.restart: r.status for r in batch.results}
    assert status[2] == Status.CRASHED
    crashed = batch.results[2]
    assert crashed.outcome is Outcome.CRASHED and crashed.optimizer_exit is None
    assert crashed.objective is None and crashed.iterations is None and crashed.grasp is None
    assert all(status[i] != Status.CRASHED for i in (0, 1, 3, 4))
    clean = run_batch(spec, workers=1)  # the survivors are unaffected by the crash
    for a, b in zip(batch.results, clean.results):
        if a.restart != 2:
            assert a.feasible == b.feasible and a.objective == pytest.approx(b.objective)


def test_a_negligible_lower_torque_bound_is_not_the_torque_unit():
    """τ0 is the largest lower bound unless that is below 1e-3 of the problem's smallest other
    torque scale; then it is the unit the problem has without one."""
    assert build_kinestatic(example1(tau_lower=0.005)).tau0 == 0.005
    assert build_kinestatic(example2()).tau0 == 0.01
    without = build_kinestatic(example1(tau_lower=0.0)).tau0
    assert without == pytest.approx(0.01)  # a tenth of the upper bound
    # the smallest other scale is min K_q · 0.1 rad = 0.001: the floor is 1e-6
    assert build_kinestatic(example1(tau_lower=1e-6)).tau0 == 1e-6
    for tiny in (9e-7, 1e-11, 1e-300):
        assert build_kinestatic(example1(tau_lower=tiny)).tau0 == without
    spec = example1(tau_lower=0.0)  # no finite upper bound either: the joints' own scale
    spec = dataclasses.replace(spec, hand=dataclasses.replace(spec.hand, torque_upper=np.inf))
    assert build_kinestatic(spec).tau0 == pytest.approx(0.001)


def test_a_negligible_lower_torque_bound_still_solves_and_holds():
    """τ^l = 1e-300 N·m: as the unit, its energy unit τ0²/K underflowed to zero and every restart
    crashed (ZeroDivisionError); 1e-11 verified 3 of 4 restarts."""
    for tiny in (1e-300, 1e-11):
        model = build_kinestatic(example1(tau_lower=tiny))
        seeds = restart_seeds(0, 4)
        results = [solve_restart(model, k, seeds[k]) for k in range(4)]
        feasible = [r for r in results if r.feasible]
        assert len(feasible) >= 2, (tiny, [r.message for r in results])
        for r in feasible:
            assert np.min(np.abs(r.grasp.q_ref - r.grasp.q_grasp) * model.stiffness) >= tiny


def test_verification_resolves_alignment_angles_below_arccos_precision():
    """The alignment angle from atan2(|u × m|, u · m) is exact down to tiny angles, where
    arccos(u · m) gives 0 or about 1.5e-8 (its floor is sqrt(2 eps))."""
    from kinegrasp_cli.verify import angles_between

    rng = np.random.default_rng(0)
    for angle in (1e-13, 1e-10, 1e-7, 0.3, 3.0):
        u = rng.normal(size=(4, 3))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        w = np.cross(u, rng.normal(size=(4, 3)))  # perpendicular to u
        w /= np.linalg.norm(w, axis=1, keepdims=True)
        v = np.cos(angle) * u + np.sin(angle) * w
        np.testing.assert_allclose(angles_between(u, v), angle, rtol=1e-6, atol=1e-15)


@pytest.mark.slow
def test_aligned_grasps_verify_to_a_tight_tolerance():
    """Example 2's grasps verified at 1.5e-8 to 3e-8 (the align group) while aligned to
    1e-12; now every verified restart of these verifies well below 1e-10 too."""
    model = build_kinestatic(example2(friction=0.45))
    seeds = restart_seeds(0, 4)
    verified = [r for r in (solve_restart(model, k, seeds[k]) for k in range(4)) if r.feasible]
    assert verified
    for r in verified:
        assert r.verification.violations["align"] < 1e-10, r.verification.violations
        assert r.max_violation < 1e-10, r.verification.violations


def test_settings_reach_every_restart_on_one_worker_as_on_two():
    """SolverSettings given to run_batch reach the restarts in process and in the workers: on
    the paper's μ 0.25 (no squeeze balances) each restart makes squeeze_attempts squeezes."""
    from kinegrasp_cli.settings import SolverSettings
    from kinegrasp_cli.solve import Outcome

    spec = example2(friction=0.25, restarts=2)
    one_squeeze = SolverSettings(squeeze_attempts=1)
    runs = [run_batch(spec, workers=w, settings=one_squeeze) for w in (1, 2)]
    for batch in runs:
        assert [len(r.pinches) for r in batch.results] == [1, 1]
        assert all(r.outcome is Outcome.STOPPED_EARLY for r in batch.results)
    for a, b in zip(*(batch.results for batch in runs)):
        assert a.message == b.message and a.friction_demand == b.friction_demand
    default = run_batch(spec, workers=1)
    assert [len(r.pinches) for r in default.results] == [3, 3]
