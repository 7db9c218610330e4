"""The constraint groups (kinegrasp_cli.constraints) through their own interface: rows and
units per group, each group's value and Jacobian against central finite differences in
isolation, which groups a stage has, and the constructors' input checks."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import example1, example2, random_point, with_contact_spheres, with_geometry

from kinegrasp_cli import constraints as C
from kinegrasp_cli.model import build_kinestatic
from kinegrasp_cli.problem import GraspNLP, Stage


def _setup(spec, seed=0):
    return random_point(spec, seed)


def _signs(m):
    return tuple(np.where(np.arange(m) % 2 == 0, 1.0, -1.0))


UNITS = {"reach": "L", "align": "1", "align_cos": "1", "nonpenetration": "L",
         "separation": "L²", "equilibrium": "F0, F0·L", "controllability": "τ0",
         "friction": "F0", "torque_upper": "τ0", "squeeze": "F0", "squeeze_c": "F0",
         "touch_limits": "rad or m", "clearance_object": "L", "clearance_fingers": "L"}
KINDS = {"reach": "eq", "align": "eq", "equilibrium": "eq", "controllability": "eq"}


@pytest.mark.parametrize("make", [example1, example2], ids=["ex1", "ex2"])
def test_rows_kinds_and_units_per_group(make):
    model, place, _ = _setup(make())
    n, m, planar = model.n, model.m, model.planar
    dpos = 2 if planar else 3
    for stage in (Stage(touch=True), Stage(rigid=True), Stage(), Stage(signs=_signs(m)),
                  Stage(touch_offset=0.01), Stage(rigid=True, squeeze=1.0)):
        nlp = GraspNLP(model, place.R0, place.align_axes, stage)
        size = {g.name: g.size for g in nlp.groups}
        assert size["reach"] == n * dpos
        if "align" in size:
            assert size["align"] == n * (1 if planar else 2) and size["align_cos"] == n
        if not stage.touch:
            assert size["equilibrium"] == (3 if planar else 6)
            assert size["friction"] == n
            assert size["torque_upper"] == 2 * len(nlp.upper_idx)
            assert size["torque_lower"] == len(nlp.lower_idx)
        if "controllability" in size:
            assert size["controllability"] == m
        # the rows of each kind: the groups one after another, equality groups listed first
        kinds = [g.kind for g in nlp.groups]
        assert kinds == sorted(kinds, key=lambda k: k != "eq")
        for kind, total in (("eq", nlp.n_eq), ("ineq", nlp.n_in)):
            o = 0
            for g in (g for g in nlp.groups if g.kind == kind):
                assert g.rows == slice(o, o + g.size), g
                o += g.size
            assert o == total
        for g in nlp.groups:
            assert g.kind == KINDS.get(g.name, "ineq"), g
            if g.name == "torque_lower":  # linear with signs, squared without
                assert g.unit == ("τ0" if stage.signs is not None else "τ0²")
            else:
                assert g.unit == UNITS[g.name], g


def test_a_group_not_active_in_a_stage_is_absent():
    model, place, _ = _setup(example2(min_separation=0.05))

    def names(**kw):
        return {g.name for g in GraspNLP(model, place.R0, place.align_axes, Stage(**kw)).groups}

    touching = {"reach", "align", "align_cos", "nonpenetration", "separation"}
    assert names(touch=True) == touching
    assert names(touch=True, alignment=False) == touching - {"align", "align_cos"}
    forces = {"equilibrium", "friction", "torque_upper", "torque_lower"}
    assert names() == touching | forces | {"controllability"}
    assert names(touch_offset=0.01) == touching | forces | {"controllability", "touch_limits"}
    assert names(rigid=True) == touching | forces  # lower torque bounds: no squeeze row
    assert names(rigid=True, tau_lower_scale=0.0) == touching | forces | {"squeeze"}
    assert names(rigid=True, squeeze=1.0) == touching | forces | {"squeeze_c"}
    plain = build_kinestatic(example2())
    assert "separation" not in {g.name for g in GraspNLP(plain, place.R0, place.align_axes,
                                                         Stage()).groups}
    signed = GraspNLP(model, place.R0, place.align_axes, Stage(signs=_signs(model.m)))
    assert isinstance(signed.groups[[g.name for g in signed.groups].index("torque_lower")],
                      C.SignedTorqueLower)


def _group_fd(nlp, y, group, h=1e-6):
    """Central differences of one group's value over z (y = z · scale, no touch offset)."""
    scale = nlp.scale
    J = np.zeros((group.size, y.size))
    for k in range(y.size):
        e = np.zeros(y.size)
        e[k] = h * scale[k]
        a = group.value(nlp.point(y + e, jac=False))
        b = group.value(nlp.point(y - e, jac=False))
        J[:, k] = (a - b) / (2 * h)
    return J


GROUP_CASES = [
    ("ex1-PCWF", lambda: example1()),
    ("ex1-PC", lambda: example1(model="PC")),
    ("ex2-PCWF", lambda: example2(min_separation=0.05)),
    ("ex2-SF", lambda: example2(model="SF")),
    ("ex2-volumes", lambda: with_geometry(example2(), urdf=True, margin=0.001)),
    # contact spheres (SPEC §7) on two of the three fingers: reach to the offset surface, the
    # third finger's align rows alone, springs and torques at the rolling contacts
    ("ex2-spheres", lambda: with_contact_spheres(example2(), 0.008, fingers=(0, 2))),
    ("ex1-spheres", lambda: with_contact_spheres(example1(model="PC"), 0.002)),
]


@pytest.mark.parametrize("name,make", GROUP_CASES, ids=[c[0] for c in GROUP_CASES])
def test_each_group_alone_against_finite_differences(name, make):
    # a group's value and Jacobian from its own interface (value / jacobian at a Point) are
    # the rows the NLP stacks, and the Jacobian matches central differences of the value
    model, place, y = _setup(make(), 1)
    for stage in (Stage(touch=True), Stage(rigid=True), Stage(), Stage(signs=_signs(model.m)),
                  Stage(rigid=True, tau_lower_scale=0.0), Stage(rigid=True, squeeze=0.5)):
        nlp = GraspNLP(model, place.R0, place.align_axes, stage)
        pt = nlp.point(y)
        ev = nlp.evaluate(nlp.z_from_y(y))
        for g in nlp.groups:
            value, J = g.value(pt), g.jacobian(pt)
            assert value.shape == (g.size,) and J.shape == (g.size, nlp.layout.size)
            c, Jz = (ev.ceq, ev.Jeq) if g.kind == "eq" else (ev.cin, ev.Jin)
            np.testing.assert_array_equal(value, c[g.rows], err_msg=g.name)
            np.testing.assert_array_equal(J * nlp.scale, Jz[g.rows], err_msg=g.name)
            np.testing.assert_array_equal(g.value(nlp.point(y, jac=False)), value)
            if not g.size:
                continue
            fd = _group_fd(nlp, y, g)
            err = np.max(np.abs(J * nlp.scale - fd)) / max(1.0, float(np.max(np.abs(fd))))
            assert err < 1e-5, f"{stage}: group {g.name}: analytic vs FD mismatch {err:.2e}"


def test_violation_per_kind():
    model, place, _ = _setup(example1())
    nlp = GraspNLP(model, place.R0, place.align_axes, Stage())
    eq = next(g for g in nlp.groups if g.kind == "eq")
    ineq = next(g for g in nlp.groups if g.kind == "ineq")
    assert eq.violation(np.array([0.1, -0.3])) == 0.3
    assert ineq.violation(np.array([0.1, -0.3])) == 0.3
    assert ineq.violation(np.array([0.1, 0.3])) == 0.0
    assert eq.violation(np.zeros(0)) == 0.0 and ineq.violation(np.zeros(0)) == 0.0


def test_own_columns_skip_a_contact_at_a_fixed_point():
    # a contact whose region is a fixed point has no γ columns: its rows' own entries are
    # dropped (the flat indices are those of the free contacts' γ only)
    from kinegrasp_cli.problem import Layout

    lay = Layout(False, 4, (2, 0, 2), torsion=False)
    cols = C.OwnColumns(lay, 2)
    ent = cols.per_contact(1)
    nz = lay.size
    want = [0 * nz + lay.gamma[0].start, 0 * nz + lay.gamma[0].start + 1,
            2 * nz + lay.gamma[2].start, 2 * nz + lay.gamma[2].start + 1]
    assert sorted(ent.idx.tolist()) == want and ent.valid is not None
    J = np.zeros((3, nz))
    ent.put(J, np.arange(6.0).reshape(3, 1, 2))
    assert J[0, lay.gamma[0]].tolist() == [0.0, 1.0] and J[2, lay.gamma[2]].tolist() == [4.0, 5.0]
    assert not J[1].any()
    forces = cols.per_contact(1, forces=True)  # force columns first, for every contact
    assert forces.valid is not None and forces.idx.size == 3 * lay.force_dim + 4


def test_constructors_check_their_inputs():
    from kinegrasp_cli.problem import Layout

    lay = Layout(True, 4, (1, 1))
    cols = C.OwnColumns(lay, 1)
    with pytest.raises(ValueError, match="chain_finger"):
        C.NonPenetration(lay, cols, 2, np.array([0, 2]), 0.01)
    with pytest.raises(ValueError, match="min_separation > 0"):
        C.Separation(lay, cols, 2, 0.0, 0.01)
    with pytest.raises(ValueError, match="contact model"):
        C.Friction(lay, cols, 2, "XY", 0.5, 0.0, 1.0, False)
    with pytest.raises(ValueError, match="stiffness of shape"):
        C.Controllability(lay, cols, np.ones(3), 1.0)
    with pytest.raises(ValueError, match="4 signs"):
        C.SignedTorqueLower(np.array([0]), np.ones(4), (1.0,), 4, 1.0, lay.size, None)
    for bad in (np.array([4]), np.array([[0]])):
        with pytest.raises(ValueError, match=r"joint indices of shape \(k,\) in \[0, 4\)"):
            C.TorqueUpper(bad, np.ones(4), 4, 1.0, lay.size, None)
        with pytest.raises(ValueError, match=r"joint indices of shape \(k,\) in \[0, 4\)"):
            C.TorqueLower(bad, np.ones(4), 1.0, lay.size, None)
    with pytest.raises(ValueError, match="size >= 0"):
        C.ConstraintGroup(-1, lay.size)
    a, b = C.Reach(lay, cols, 2, 0.01), C.Reach(lay, cols, 2, 0.01)
    with pytest.raises(ValueError, match="distinct group names"):
        C.stack([a, b])


def test_a_new_group_is_one_class():
    # the interface a new group implements: size, kind, unit, compute (and a constant part),
    # writing its rows (self.rows) of its kind's stacked arrays
    class Gap(C.ConstraintGroup):
        name, kind, unit = "gap", "ineq", "L"

        def __init__(self, layout, L):
            super().__init__(1, layout.size)
            self.col, self.L = layout.trans.start, L

        def constant_jacobian(self, J):
            J[self.rows.start, self.col] = 1.0 / self.L

        def compute(self, pt, value, jacobian):
            value[self.rows.start] = pt.t[0] / self.L

    model, place, y = _setup(example1())
    nlp = GraspNLP(model, place.R0, place.align_axes, Stage(touch=True))
    reach, cos, g = (C.Reach(nlp.layout, C.OwnColumns(nlp.layout, 1), model.n, model.L),
                     C.AlignCos(nlp.layout, C.OwnColumns(nlp.layout, 1), model.n),
                     Gap(nlp.layout, model.L))
    assert C.stack([reach, cos, g]) == {"eq": reach.size, "ineq": model.n + 1}
    assert g.rows == slice(model.n, model.n + 1) and reach.rows == slice(0, reach.size)
    pt = nlp.point(y)
    assert g.value(pt)[0] == y[nlp.layout.trans.start] / model.L
    assert g.jacobian(pt)[0, nlp.layout.trans.start] == 1.0 / model.L


def test_a_contact_sphere_has_no_align_rows_and_touches_on_its_sphere():
    # normal alignment holds by construction on a fingertip sphere: only the fixed-point
    # finger keeps its align rows, every finger its align_cos row (its hemisphere); reach puts
    # the touched point c + ρ m on the object, so the centre sits on the offset surface
    model, place, y = _setup(with_contact_spheres(example2(), 0.008, fingers=(0, 2)), 1)
    nlp = GraspNLP(model, place.R0, place.align_axes, Stage(touch=True))
    assert nlp.group("align").size == 2 and nlp.group("align_cos").size == 3
    pt = nlp.point(y)
    reach = nlp.group("reach").value(pt).reshape(3, 3) * model.L
    centres = pt.W[:3] + pt.t
    rho = np.array([0.008, 0.0, 0.008])[:, None]
    np.testing.assert_allclose(reach, centres + rho * pt.sp.m - pt.sp.s, atol=1e-15)
    all_spheres = with_contact_spheres(example2(), 0.008)
    model, place, _ = _setup(all_spheres, 1)
    names = {g.name for g in GraspNLP(model, place.R0, place.align_axes, Stage()).groups}
    assert "align" not in names and "align_cos" in names
    with pytest.raises(ValueError, match="Reach: expected radii of shape"):
        C.Reach(nlp.layout, C.OwnColumns(nlp.layout, 2), 3, 1.0, np.array([0.1, -1.0, 0.0]))
