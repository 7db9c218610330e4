"""The NLP's analytic Jacobians against central finite differences, block by block."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from helpers import (
    random_point,
    ALLEGRO,
    allegro_sphere,
    example1,
    example2,
    with_contact_spheres,
    with_geometry,
)

from kinegrasp_cli.model import build_kinestatic
from kinegrasp_cli.specs import ObjectSpec
from kinegrasp_cli.problem import GraspNLP, Stage
from kinegrasp_cli.solve import initial_placement


_random_point = random_point


def _fd_check(nlp, z, h=1e-6):
    ev = nlp.evaluate(z)
    nz = z.size
    Jeq = np.zeros_like(ev.Jeq)
    Jin = np.zeros_like(ev.Jin)
    df = np.zeros(nz)
    for k in range(nz):
        e = np.zeros(nz)
        e[k] = h
        a, b = nlp.evaluate(z + e), nlp.evaluate(z - e)
        Jeq[:, k] = (a.ceq - b.ceq) / (2 * h)
        Jin[:, k] = (a.cin - b.cin) / (2 * h)
        df[k] = (a.f - b.f) / (2 * h)
    ev = nlp.evaluate(z)
    for g in nlp.groups:
        A = ev.Jeq[g.rows] if g.kind == "eq" else ev.Jin[g.rows]
        B = Jeq[g.rows] if g.kind == "eq" else Jin[g.rows]
        scale = max(1.0, float(np.max(np.abs(B), initial=0.0)))
        err = float(np.max(np.abs(A - B), initial=0.0)) / scale
        assert err < 1e-5, f"group {g.name}: analytic vs FD mismatch {err:.2e}"
    scale = max(1.0, float(np.max(np.abs(df))))
    assert float(np.max(np.abs(ev.df - df))) / scale < 1e-5, "objective gradient"


CASES = [
    ("ex1-PCWF", lambda: example1()),
    ("ex1-PC", lambda: example1(model="PC")),
    ("ex1-SF", lambda: example1(model="SF")),
    ("ex1-stiffness", lambda: example1(objective="stiffness_match")),
    ("ex2-PCWF", lambda: example2()),
    ("ex2-PC", lambda: example2(model="PC")),
    ("ex2-SF", lambda: example2(model="SF")),
    ("ex2-noalign", lambda: example2(alignment=False)),
    ("ex2-stiffness", lambda: example2(objective="stiffness_match")),
    ("ex1-robust", lambda: replace(example1(objective="robust"), robust_weight=2.5)),
    ("ex2-robust", lambda: replace(example2(objective="robust"), robust_weight=2.5)),
    ("ex2-separation", lambda: example2(min_separation=0.05)),
    ("ex1-volumes", lambda: with_geometry(example1(), chains=0.002, margin=0.001)),
    ("ex2-volumes", lambda: with_geometry(example2(), chains=0.006)),
    ("ex2-superquadric-volumes", lambda: with_geometry(replace(example2(), object=ObjectSpec(
        "superquadric", (0.06, 0.04, 0.03), (0.6, 0.8))), chains=0.006)),
    # the rounded cylinder: capsules inside take the certified joint Newton (docs/volumes.md)
    ("ex2-cylinder-volumes", lambda: with_geometry(replace(example2(), object=ObjectSpec(
        "cylinder", (0.035, 0.035, 0.06))), chains=0.006)),
    # contact spheres (SPEC §7): every contact model, mixed with a fixed point, with volumes
    ("ex1-spheres", lambda: with_contact_spheres(example1(), 0.002)),
    ("ex2-spheres", lambda: with_contact_spheres(example2(), 0.008, fingers=(0, 2))),
    ("ex2-PC-spheres", lambda: with_contact_spheres(example2(model="PC"), 0.008)),
    ("ex2-SF-spheres", lambda: with_contact_spheres(example2(model="SF"), 0.008)),
    ("ex2-spheres-volumes", lambda: with_geometry(
        with_contact_spheres(example2(alignment=False), 0.008), chains=0.006)),
]


@pytest.mark.parametrize("name,make", CASES, ids=[c[0] for c in CASES])
@pytest.mark.parametrize("seed", [0, 1])
def test_jacobians_match_finite_differences(name, make, seed):
    if "volumes" in name and seed:  # one point: an evaluation with volumes costs 40-60×
        pytest.skip("finger volumes: checked at seed 0 only (docs/volumes.md, speed)")
    model, place, y = _random_point(make(), seed)
    signs = tuple(np.where(np.arange(model.m) % 2 == 0, 1.0, -1.0))
    stages = (Stage(touch=True), Stage(rigid=True), Stage(), Stage(tau_lower_scale=0.0),
              Stage(rigid=True, tau_lower_scale=0.0, squeeze=1.0, demand_power=3),
              Stage(rigid=True, signs=signs), Stage(signs=signs),
              Stage(signs=signs, touch_offset=0.01), Stage(touch_offset=0.3))
    if "volumes" in name:
        # the clearance rows differ only by which configurations they see (q^t alone in the
        # touch and rigid stages, q^g too in a compliant one, q^t = q^g + s x_t with an offset):
        # those four stages; the others' groups are the line model's cases above
        stages = (stages[0], stages[1], stages[2], stages[8])
    if "superquadric-volumes" in name:
        # seed 0's point has capsule cores deep inside the superquadric, where the distance
        # takes the slow nested search (~0.2 s an evaluation): that point in the compliant
        # stage only, the four stages at seed 2's point (capsules near the surface, 5 ms)
        nlp = GraspNLP(model, place.R0, place.align_axes, stages[2])
        _fd_check(nlp, nlp.z_from_y(y))
        model, place, y = _random_point(make(), 2)
    for stage in stages:
        nlp = GraspNLP(model, place.R0, place.align_axes, stage)
        _fd_check(nlp, nlp.z_from_y(y))


@pytest.mark.parametrize("name,make", CASES, ids=[c[0] for c in CASES])
def test_values_alone_are_the_full_evaluation_s(name, make):
    # GraspNLP.values (an optimizer's trial points) computes no derivatives, and must give
    # the very numbers evaluate gives, at a fresh point and at one evaluated in full before
    model, place, y = _random_point(make(), 2)
    signs = tuple(np.where(np.arange(model.m) % 2 == 0, 1.0, -1.0))
    for stage in (Stage(touch=True), Stage(rigid=True), Stage(),
                  Stage(rigid=True, tau_lower_scale=0.0, squeeze=1.0, demand_power=3),
                  Stage(rigid=True, signs=signs), Stage(signs=signs),
                  Stage(signs=signs, touch_offset=0.01)):
        nlp = GraspNLP(model, place.R0, place.align_axes, stage)
        z = nlp.z_from_y(y)
        fresh = nlp.values(z)
        assert nlp.n_values == 1 and nlp.n_evaluations == 0
        full = nlp.evaluate(z)
        assert fresh.f == full.f
        np.testing.assert_array_equal(fresh.ceq, full.ceq)
        np.testing.assert_array_equal(fresh.cin, full.cin)
        assert nlp.values(z) is full and nlp.n_values == 1  # from the full evaluation's cache


@pytest.mark.parametrize("make", [example1, example2], ids=["ex1", "ex2"])
def test_touch_offset_is_the_same_problem_in_other_variables(make):
    # q^t = q^g + s x_t: the same point gives the same objective and rows (q^t's joint limits
    # become the rows touch_limits), and the variable maps invert each other
    model, place, y = _random_point(make(), 3)
    plain = GraspNLP(model, place.R0, place.align_axes, Stage())
    rel = GraspNLP(model, place.R0, place.align_axes, Stage(touch_offset=0.01))
    lay = rel.layout
    np.testing.assert_allclose(rel.y_from_z(rel.z_from_y(y)), y, rtol=0, atol=1e-15)
    z = rel.z_from_y(y)
    np.testing.assert_allclose(z[lay.qt], (y[lay.qt] - y[lay.qg]) / 0.01, rtol=1e-12)
    a, b = plain.evaluate(plain.z_from_y(y)), rel.evaluate(z)  # (q^t round-trips to 1 ulp)
    assert b.f == pytest.approx(a.f, rel=1e-12)
    np.testing.assert_allclose(b.ceq, a.ceq, rtol=0, atol=1e-9)
    extra = rel.group("touch_limits").rows
    assert extra.stop == rel.n_in and plain.n_in == extra.start
    np.testing.assert_allclose(b.cin[: extra.start], a.cin, rtol=0, atol=1e-9)
    finite = np.isfinite(model.hand.lower)
    np.testing.assert_allclose(b.cin[extra][: finite.sum()],
                               (y[lay.qt] - model.hand.lower)[finite], rtol=0, atol=1e-15)
    # a q^t outside its limits violates its row (the variable bounds no longer hold it)
    j = int(np.flatnonzero(finite)[0])
    y_out = y.copy()
    y_out[lay.qt.start + j] = model.hand.lower[j] - 0.1
    assert rel.evaluate(rel.z_from_y(y_out)).cin[extra][0] == pytest.approx(-0.1, abs=1e-12)
    lo, hi = rel.bounds()
    span = model.hand.upper - model.hand.lower
    np.testing.assert_allclose(hi[lay.qt], span / 0.01)
    np.testing.assert_allclose(lo[lay.qg], plain.bounds()[0][lay.qg])


def test_reference_bounds_are_those_the_torque_limits_imply():
    # q^r ∈ [q_lo − τ^u/K, q_hi + τ^u/K]: at the edge (q^g at its limit, q^r at the bound) the
    # spring torque K (q^r − q^g) is exactly ±τ^u, so the bound cuts off no feasible point
    # and is tight.
    model, place, y = _random_point(example1(), 0)
    nlp = GraspNLP(model, place.R0, place.align_axes, Stage())
    lay = nlp.layout
    lo, hi = (b * nlp.scale for b in nlp.bounds())
    reach = model.tau_upper / model.stiffness
    np.testing.assert_allclose(lo[lay.qr], model.hand.lower - reach)
    np.testing.assert_allclose(hi[lay.qr], model.hand.upper + reach)
    rows = nlp.group("torque_upper").rows
    for q_g, q_r, side in ((model.hand.upper, hi[lay.qr], 0), (model.hand.lower, lo[lay.qr], 1)):
        edge = y.copy()
        edge[lay.qg], edge[lay.qr] = q_g, q_r
        cin = nlp.evaluate(nlp.z_from_y(edge)).cin[rows]
        # rows alternate τ^u − τ and τ^u + τ; the one for this side is active
        np.testing.assert_allclose(cin[side::2], 0.0, atol=1e-12)


# ------------------------------------------------------------- non-penetration points
def test_non_penetration_skips_chain_points_that_repeat_a_row():
    """SAH: each finger has two joints at one origin (proximal abduction and flexion); only the
    first of the pair is constrained."""
    model = build_kinestatic(example2())
    hand = model.hand
    keep = set(model.chain_points.tolist())
    dropped = sorted(set(range(hand.k)) - keep)
    assert dropped == [2, 6, 10]
    rng = np.random.default_rng(5)
    for _ in range(3):
        k = hand.kinematics(rng.uniform(hand.lower, hand.upper))
        for i in dropped:  # coincides with the previous point of its own finger
            assert hand.chain_finger[i - 1] == hand.chain_finger[i]
            np.testing.assert_allclose(k.p_HR[i], k.p_HR[i - 1], atol=1e-12)
    model_, place, y = _random_point(example2(), 0)
    nlp = GraspNLP(model_, place.R0, place.align_axes, Stage())
    rows = nlp.group("nonpenetration").rows
    assert rows.stop - rows.start == len(keep)


@pytest.mark.skipif(not ALLEGRO.exists(), reason="../shared/hands not available")
def test_non_penetration_skips_a_chain_point_at_the_contact():
    """Allegro: the contact is the origin of each ``*_tip`` link, the last chain point, whose row
    m·(s − x^t) is zero whenever the finger reaches."""
    model = build_kinestatic(allegro_sphere())
    hand = model.hand
    last = [int(np.flatnonzero(hand.chain_finger == c)[-1]) for c in range(hand.n_fingers)]
    assert sorted(set(range(hand.k)) - set(model.chain_points.tolist())) == last
    k = hand.kinematics(hand.neutral())
    np.testing.assert_allclose(k.p_HR[last], k.p_HC, atol=1e-12)


def _snapshot(shared: dict) -> dict:
    return {k: v.copy() for k, v in shared.items() if isinstance(v, np.ndarray)}


def test_nlps_of_one_stage_share_constants_and_evaluate_as_if_built_afresh():
    """GraspNLP builds what depends on (model, stage) once per model: an NLP from the shared
    constants (its groups among them) evaluates bit for bit as one built on a fresh model,
    whatever its own R0 and alignment axes, and evaluating never changes the shared arrays."""
    spec = example2()
    model, place_a, y = _random_point(spec, 4)
    place_b = initial_placement(model, np.random.default_rng(5))
    fresh_model = build_kinestatic(spec)
    signs = tuple(np.where(np.arange(model.m) % 2 == 0, 1.0, -1.0))
    for stage in (Stage(touch=True), Stage(rigid=True, signs=signs), Stage(signs=signs),
                  Stage(signs=signs, touch_offset=0.01), Stage()):
        first = GraspNLP(model, place_a.R0, place_a.align_axes, stage)
        before = _snapshot(model.nlp_constants[stage])
        shared = GraspNLP(model, place_b.R0, place_b.align_axes, stage)
        afresh = GraspNLP(fresh_model, place_b.R0, place_b.align_axes, stage)
        assert shared._Jeq0 is first._Jeq0 and afresh._Jeq0 is not first._Jeq0
        assert all(a is b for a, b in zip(shared.groups, first.groups))
        z = shared.z_from_y(y)
        for nlp in (first, shared):
            nlp.evaluate(z)
            nlp.values(z * (1.0 + 1e-3))
        a, b = shared.evaluate(z), afresh.evaluate(z)
        assert a.f == b.f
        for field in ("df", "ceq", "Jeq", "cin", "Jin"):
            np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=field)
        after = _snapshot(model.nlp_constants[stage])
        assert before.keys() == after.keys()
        for k in before:
            np.testing.assert_array_equal(before[k], after[k], err_msg=k)


def test_a_changed_model_builds_its_own_constants():
    import dataclasses

    from kinegrasp_cli.settings import DEFAULT_MODEL_SETTINGS

    model, place, y = _random_point(example1(), 6)
    GraspNLP(model, place.R0, place.align_axes, Stage())
    stiffer = dataclasses.replace(model, stiffness=2.0 * model.stiffness)
    assert stiffer.nlp_constants == {} and model.nlp_constants
    nlp = GraspNLP(stiffer, place.R0, place.align_axes, Stage())
    np.testing.assert_array_equal(nlp._K_diag, np.diag(2.0 * model.stiffness))
    # the cache is bounded: the oldest stages go first
    for k in range(DEFAULT_MODEL_SETTINGS.nlp_constants_kept + 3):
        GraspNLP(model, place.R0, place.align_axes, Stage(tau_lower_scale=1.0 + k))
    assert len(model.nlp_constants) == DEFAULT_MODEL_SETTINGS.nlp_constants_kept
    assert Stage() not in model.nlp_constants


def test_a_group_is_found_by_name():
    model, place, _ = _random_point(example1(), 0)
    nlp = GraspNLP(model, place.R0, place.align_axes, Stage(touch=True))
    assert nlp.group("reach").rows == slice(0, 2 * model.n)
    with pytest.raises(KeyError, match="'friction' not in this stage; available: reach, "):
        nlp.group("friction")


def test_surface_points_remember_the_last_point_only():
    model, place, y = _random_point(example2(), 7)
    nlp = GraspNLP(model, place.R0, place.align_axes, Stage())
    y2 = y.copy()
    y2[nlp.layout.gamma[0]] += 0.1
    a = nlp.surface_points(y)
    assert nlp.surface_points(y.copy()) is a  # the same γ: remembered
    b = nlp.surface_points(y2)
    assert not np.array_equal(b.s, a.s)
    for got, gam in ((nlp.surface_points(y), nlp.gamma_array(y)), (b, nlp.gamma_array(y2))):
        want = model.surface.evaluate_each(gam)
        for field in ("s", "ds", "m", "dm"):
            np.testing.assert_array_equal(getattr(got, field), getattr(want, field))


UNIT_CASES = [c for c in CASES if c[0] in ("ex1-PCWF", "ex2-PCWF", "ex2-SF")]


@pytest.mark.parametrize("name,make", UNIT_CASES, ids=[c[0] for c in UNIT_CASES])
def test_a_force_unit_is_the_same_problem_in_other_units(name, make):
    # the rigid stage's forces (SF: and moments) in units of u F0: at the same point y the
    # same values; the force columns of every Jacobian u times those in units of F0, the
    # others equal; the bounds and variable maps consistent; the shared scale untouched
    model, place, y = _random_point(make(), 8)
    signs = tuple(np.where(np.arange(model.m) % 2 == 0, 1.0, -1.0))
    stage = Stage(rigid=True, signs=signs)
    plain = GraspNLP(model, place.R0, place.align_axes, stage)
    shared_scale = model.nlp_constants[stage]["scale"].copy()
    u = 7.5
    scaled = GraspNLP(model, place.R0, place.align_axes, stage, force_unit=u)
    force = np.concatenate([np.arange(s.start, s.stop) for s in plain.layout.force])
    assert force.size
    np.testing.assert_array_equal(model.nlp_constants[stage]["scale"], shared_scale)
    np.testing.assert_array_equal(plain.scale, shared_scale)
    ratio = np.ones(plain.layout.size)
    ratio[force] = u
    np.testing.assert_allclose(scaled.scale, plain.scale * ratio, rtol=1e-15)
    z1, zu = plain.z_from_y(y), scaled.z_from_y(y)
    np.testing.assert_allclose(scaled.y_from_z(zu), y, rtol=1e-14, atol=1e-300)
    np.testing.assert_allclose(zu * ratio, z1, rtol=1e-14)
    a, b = plain.evaluate(z1), scaled.evaluate(zu)
    np.testing.assert_allclose(b.f, a.f, rtol=1e-12)
    np.testing.assert_allclose(b.ceq, a.ceq, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(b.cin, a.cin, rtol=1e-12, atol=1e-12)
    for fa, fb in ((a.df, b.df), (a.Jeq, b.Jeq), (a.Jin, b.Jin)):
        np.testing.assert_allclose(fb, fa * ratio, rtol=1e-12, atol=1e-12)
    for lo_hi_a, lo_hi_b in zip(plain.bounds(), scaled.bounds()):
        np.testing.assert_allclose(lo_hi_b * ratio, lo_hi_a, rtol=1e-15)
    _fd_check(scaled, zu)


@pytest.mark.skipif(not ALLEGRO.exists(), reason="../shared/hands not available")
def test_allegro_fingertip_spheres_jacobians_match_finite_differences():
    # contact spheres on a hand whose contact links hang on fixed joints (the *_tip links,
    # their origins the spheres' centres): every stage's Jacobian against central differences
    model, place, y = _random_point(allegro_sphere(contact_sphere=True), 0)
    for stage in (Stage(touch=True), Stage(rigid=True), Stage(), Stage(touch_offset=0.3)):
        nlp = GraspNLP(model, place.R0, place.align_axes, stage)
        _fd_check(nlp, nlp.z_from_y(y))
