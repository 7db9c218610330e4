"""Tests of kinegrasp_cli.shapes: derivatives vs finite differences, implicit/parametric
consistency, charts (pole_axis), batch vs loop, sampling, object snippets and every ShapeError."""

from __future__ import annotations

import math

import numpy as np
import pytest

from kinegrasp_cli.errors import ShapeError
from kinegrasp_cli.shapes import (
    CYLINDER_EXPONENTS,
    DERIVATIVE_EPS,
    Ellipse,
    Ellipsoid,
    Superquadric,
    SurfacePoint,
    make_surface,
)
from kinegrasp_cli.specs import ObjectSpec


SPECS = {
    "ellipse": ObjectSpec("ellipse", (0.008, 0.007)),
    "ellipsoid": ObjectSpec("ellipsoid", (0.060, 0.040, 0.020)),
    "sphere": ObjectSpec("sphere", (0.04, 0.04, 0.04)),
    "box": ObjectSpec("superquadric", (0.03, 0.02, 0.015), (0.3, 0.3)),
    "pinched": ObjectSpec("superquadric", (0.02, 0.03, 0.025), (1.6, 1.6)),
    "sq_mixed": ObjectSpec("superquadric", (0.03, 0.02, 0.04), (0.5, 1.5)),
    "sq_mixed2": ObjectSpec("superquadric", (0.025, 0.035, 0.02), (1.4, 0.6)),
    "cylinder": ObjectSpec("cylinder", (0.033, 0.033, 0.061)),
}


def _charts(spec):
    surface = make_surface(spec)
    return surface.pole_axes or (None,)


CASES = [pytest.param(name, k, id=f"{name}-pole{k}") for name, spec in SPECS.items()
         for k in _charts(spec)]


def _surface(name, k):
    return make_surface(SPECS[name], pole_axis=k)


def _exponents(surface):
    return getattr(surface, "exponents", (1.0, 1.0))


def _random_gammas(surface, rng, n, margin=0.15):
    """Random canonical γ away from the chart's poles and, when an exponent exceeds 1, from the
    coordinate planes (a superset of the documented singular set)."""
    if surface.dim == 1:
        return rng.uniform(0.0, 2 * np.pi, (n, 1))
    out = np.empty((0, 2))
    while len(out) < n:
        g = np.stack([rng.uniform(-np.pi / 2 + margin, np.pi / 2 - margin, n),
                      rng.uniform(0.0, 2 * np.pi, n)], axis=-1)
        if max(_exponents(surface)) > 1.0:
            q = surface.points(g) / surface.semi_axes
            q = q / np.max(np.abs(q), axis=-1, keepdims=True)
            g = g[np.min(np.abs(q), axis=-1) > np.sin(margin)]
        out = np.concatenate([out, g])
    return out[:n]


def _textbook_points(spec, gammas):
    """The textbook signed-power superquadric parametrisation (natural axes), for comparison."""
    a, b, c = spec.semi_axes
    e1, e2 = make_surface(spec).exponents
    eta, om = gammas[..., 0], gammas[..., 1]

    def sp(t, e):
        return np.sign(t) * np.abs(t) ** e

    return np.stack([a * sp(np.cos(eta), e1) * sp(np.cos(om), e2),
                     b * sp(np.cos(eta), e1) * sp(np.sin(om), e2),
                     c * sp(np.sin(eta), e1)], axis=-1)


def _classical_inside_outside(spec, p):
    """The textbook superquadric function of the brief, F_in − 1 (world frame, natural axes)."""
    a, b, c = spec.semi_axes
    e1, e2 = make_surface(spec).exponents
    x, y, z = np.abs(p[..., 0]) / a, np.abs(p[..., 1]) / b, np.abs(p[..., 2]) / c
    return (x ** (2 / e2) + y ** (2 / e2)) ** (e2 / e1) + z ** (2 / e1) - 1.0


# ---------------------------------------------------------------------------------------------
# Derivatives


@pytest.mark.parametrize("name, k", CASES)
def test_derivatives_match_central_differences(name, k):
    surface = _surface(name, k)
    rng = np.random.default_rng(1)
    h = 1e-6
    for gamma in _random_gammas(surface, rng, 25):
        pt = surface.evaluate(gamma)
        assert pt.s.shape == (3,) and pt.m.shape == (3,)
        assert pt.ds.shape == (3, surface.dim) and pt.dm.shape == (3, surface.dim)
        for j in range(surface.dim):
            step = np.zeros(surface.dim)
            step[j] = h
            plus, minus = surface.evaluate(gamma + step), surface.evaluate(gamma - step)
            ds_fd = (plus.s - minus.s) / (2 * h)
            dm_fd = (plus.m - minus.m) / (2 * h)
            np.testing.assert_allclose(pt.ds[:, j], ds_fd, rtol=1e-6,
                                       atol=1e-7 * np.abs(pt.ds).max())
            np.testing.assert_allclose(pt.dm[:, j], dm_fd, rtol=1e-6,
                                       atol=1e-7 * np.abs(pt.dm).max() + 1e-9)


@pytest.mark.parametrize("name, k", CASES)
def test_implicit_grad_matches_central_differences(name, k):
    surface = _surface(name, k)
    rng = np.random.default_rng(2)
    gammas = _random_gammas(surface, rng, 20)
    p = surface.points(gammas) * rng.uniform(0.5, 2.0, (len(gammas), 1))
    grad = surface.implicit_grad(p)
    h = 1e-7 * surface.size
    for j in range(3):
        step = np.zeros(3)
        step[j] = h
        fd = (surface.implicit(p + step) - surface.implicit(p - step)) / (2 * h)
        np.testing.assert_allclose(grad[:, j], fd, rtol=1e-6, atol=1e-6 / surface.size)


@pytest.mark.parametrize("name, k", CASES)
def test_implicit_hessian_matches_central_differences(name, k):
    surface = _surface(name, k)
    rng = np.random.default_rng(21)
    gammas = _random_gammas(surface, rng, 20)
    p = surface.points(gammas) * rng.uniform(0.5, 2.0, (len(gammas), 1))
    hess = surface.implicit_hessian(p)
    assert hess.shape == (len(p), 3, 3)
    np.testing.assert_allclose(hess, np.swapaxes(hess, -1, -2), atol=1e-12 * np.abs(hess).max())
    h = 1e-6 * surface.size
    for j in range(3):
        step = np.zeros(3)
        step[j] = h
        fd = (surface.implicit_grad(p + step) - surface.implicit_grad(p - step)) / (2 * h)
        # FD round-off is ~1e-16 |∇F| / h ~ 1e-10 / L²; flat faces have a tiny Hessian
        assert np.all(np.abs(hess[:, :, j] - fd) <= 1e-5 * np.abs(fd) + 1e-6 / surface.size**2)


# ---------------------------------------------------------------------------------------------
# Points, normals and the implicit function


@pytest.mark.parametrize("name, k", CASES)
def test_points_lie_on_implicit_surface(name, k):
    surface = _surface(name, k)
    rng = np.random.default_rng(3)
    gammas = np.concatenate([_random_gammas(surface, rng, 50),
                             rng.uniform(-4, 4, (50, surface.dim))])  # incl. the singular set
    for gamma in gammas:
        assert abs(surface.implicit(surface.evaluate(gamma).s)) < 1e-12
    assert np.all(np.abs(surface.implicit(surface.points(gammas))) < 1e-12)
    if surface.planar:
        assert np.all(surface.points(gammas)[:, 2] == 0.0)
        assert np.all(surface.normals(gammas)[:, 2] == 0.0)


@pytest.mark.parametrize("name, k", CASES)
def test_normal_is_unit_tangent_orthogonal_and_inward(name, k):
    surface = _surface(name, k)
    rng = np.random.default_rng(4)
    h = 1e-3 * surface.size
    for gamma in _random_gammas(surface, rng, 50):
        pt = surface.evaluate(gamma)
        assert abs(np.linalg.norm(pt.m) - 1.0) < 1e-14
        tangent_scale = np.linalg.norm(pt.ds, axis=0)
        np.testing.assert_allclose(pt.m @ pt.ds / tangent_scale, 0.0, atol=1e-12)
        assert surface.implicit(pt.s + h * pt.m) < 0.0
        assert surface.implicit(pt.s - h * pt.m) > 0.0
        # m stays unit: its derivative is tangent
        np.testing.assert_allclose(pt.m @ pt.dm, 0.0, atol=1e-12 * (1 + np.abs(pt.dm).max()))


@pytest.mark.parametrize("name, k", CASES)
def test_normal_agrees_with_cross_product_and_implicit_gradient(name, k):
    surface = _surface(name, k)
    rng = np.random.default_rng(5)
    for gamma in _random_gammas(surface, rng, 50):
        pt = surface.evaluate(gamma)
        if surface.planar:
            t = pt.ds[:, 0]
            cross = np.cross([0.0, 0.0, 1.0], t)
        else:
            cross = np.cross(pt.ds[:, 0], pt.ds[:, 1])
        np.testing.assert_allclose(pt.m, cross / np.linalg.norm(cross), atol=1e-12)
        grad = surface.implicit_grad(pt.s)
        np.testing.assert_allclose(pt.m, -grad / np.linalg.norm(grad), atol=1e-12)


@pytest.mark.parametrize("name, k", CASES)
def test_implicit_is_the_relative_radial_distance(name, k):
    """F(λ s) = λ − 1: F is the radial distance to the surface over the radius (documented)."""
    surface = _surface(name, k)
    rng = np.random.default_rng(6)
    s = surface.points(rng.uniform(-4, 4, (40, surface.dim)))
    lam = rng.uniform(0.0, 3.0, 40)
    np.testing.assert_allclose(surface.implicit(s * lam[:, None]), lam - 1.0, atol=1e-12)
    assert surface.implicit(np.zeros(3)) == -1.0
    np.testing.assert_array_equal(surface.implicit_grad(np.zeros(3)), 0.0)
    # shapes: (...) and (..., 3)
    assert surface.implicit(np.zeros((2, 5, 3))).shape == (2, 5)
    assert surface.implicit_grad(np.zeros((2, 5, 3))).shape == (2, 5, 3)


@pytest.mark.parametrize("name", [n for n in SPECS if n != "ellipse"])
def test_implicit_matches_classical_inside_outside_function(name):
    spec = SPECS[name]
    surface = make_surface(spec)
    rng = np.random.default_rng(7)
    s = surface.points(_random_gammas(surface, rng, 40))
    assert np.all(np.abs(_classical_inside_outside(spec, s)) < 1e-12)
    p = s * rng.uniform(0.3, 1.7, (40, 1))
    e1 = surface.exponents[0]
    np.testing.assert_allclose((1.0 + surface.implicit(p)) ** (2 / e1) - 1.0,
                               _classical_inside_outside(spec, p), rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("name", ["box", "pinched", "sq_mixed", "sq_mixed2", "cylinder"])
def test_superquadric_is_the_textbook_surface(name):
    """Same surface as the textbook signed-power parametrisation (only the γ differ)."""
    spec = SPECS[name]
    surface = make_surface(spec)
    rng = np.random.default_rng(22)
    t = _textbook_points(spec, rng.uniform(-4, 4, (200, 2)))
    assert np.all(np.abs(surface.implicit(t)) < 1e-12)
    back = surface.points(surface.gamma_from_point(t))
    np.testing.assert_allclose(back, t, atol=1e-12 * surface.size)


@pytest.mark.parametrize("name", ["box", "cylinder"])
def test_exponents_below_one_have_bounded_derivatives(name):
    """Regression: the textbook parametrisation's |∂s/∂γ| ∝ |cos|^(ε−1) is unbounded for ε < 1
    (a can's whole side in |η| < 1e-3); the radial one stays of the order of the size."""
    surface = make_surface(SPECS[name])
    eta = np.linspace(-np.pi / 2, np.pi / 2, 201)
    omega = np.linspace(0, 2 * np.pi, 201)
    many = surface.evaluate_many(np.stack(np.meshgrid(eta, omega, indexing="ij"), axis=-1))
    assert np.abs(many.ds).max() < 3 * surface.size
    assert np.all(np.isfinite(many.dm))
    assert np.abs(many.dm).max() < 100  # rim curvature ≤ 1/(radius of rounding)


def test_cylinder_points_near_the_cap_centre_invert_exactly():
    """Regression: in the textbook parametrisation a point 1 % of the radius from the cap
    centre rounds to the pole; here it inverts exactly (and the cap centre is not a pole of the
    x or y chart)."""
    for k in (0, 1, 2):
        cyl = make_surface(SPECS["cylinder"], pole_axis=k)
        p = cyl.radial_projection(np.array([0.00033, 0.0001, 0.061]))
        np.testing.assert_allclose(cyl.points(cyl.gamma_from_point(p)), p, atol=1e-15)


def test_implicit_is_finite_far_away_for_small_exponents():
    """Regression: the classical F_in ~ |p|^(2/ε1) overflows for ε1 = 0.1; r(p) must not."""
    surface = make_surface(SPECS["cylinder"])
    p = np.array([[1e3, 2e3, -5e3], [1e-300, 0.0, 1e-300]])
    assert np.all(np.isfinite(surface.implicit(p)))
    assert np.all(np.isfinite(surface.implicit_grad(p)))
    np.testing.assert_allclose(surface.implicit(p[:1] * 2) + 1, 2 * (surface.implicit(p[:1]) + 1))


# ---------------------------------------------------------------------------------------------
# Inverse map and radial projection


@pytest.mark.parametrize("name, k", CASES)
def test_gamma_from_point_inverts_points(name, k):
    surface = _surface(name, k)
    rng = np.random.default_rng(8)
    gammas = _random_gammas(surface, rng, 100)
    back = surface.gamma_from_point(surface.points(gammas))
    np.testing.assert_allclose(back, surface.wrap(gammas), atol=1e-9)
    assert back.shape == gammas.shape


@pytest.mark.parametrize("name, k", CASES)
def test_gamma_from_point_is_the_radial_projection(name, k):
    surface = _surface(name, k)
    rng = np.random.default_rng(9)
    gammas = _random_gammas(surface, rng, 50)
    s = surface.points(gammas)
    lam = rng.uniform(0.2, 5.0, (50, 1))
    np.testing.assert_allclose(surface.gamma_from_point(s * lam), surface.wrap(gammas), atol=1e-9)
    # arbitrary points: the surface point found lies on the surface and on the ray through p
    p = rng.normal(size=(50, 3)) * surface.size
    if surface.planar:
        p[:, 2] = 0.0
    q = surface.points(surface.gamma_from_point(p))
    assert np.all(np.abs(surface.implicit(q)) < 1e-12)
    cos = np.sum(p * q, axis=-1) / np.linalg.norm(p, axis=-1) / np.linalg.norm(q, axis=-1)
    np.testing.assert_allclose(cos, 1.0, atol=1e-12)
    np.testing.assert_allclose(surface.radial_projection(p), q, atol=1e-12 * surface.size)


def test_gamma_from_point_at_pole_and_origin():
    surface = make_surface(SPECS["ellipsoid"])
    np.testing.assert_allclose(surface.gamma_from_point([0.0, 0.0, 0.5]), [np.pi / 2, 0.0])
    np.testing.assert_allclose(surface.gamma_from_point([0.0, 0.0, -0.02]), [-np.pi / 2, 0.0])
    np.testing.assert_array_equal(surface.gamma_from_point(np.zeros(3)), [0.0, 0.0])


# ---------------------------------------------------------------------------------------------
# Batches, special cases, charts


@pytest.mark.parametrize("name, k", CASES)
def test_evaluate_each_equals_loop_of_evaluate(name, k):
    surface = _surface(name, k)
    gammas = np.random.default_rng(11).uniform(-4, 4, (5, surface.dim))
    each = surface.evaluate_each(gammas)
    assert each.s.shape == (5, 3) and each.ds.shape == (5, 3, surface.dim)
    for i, gamma in enumerate(gammas):
        for a, b in zip(each, surface.evaluate(gamma)):
            np.testing.assert_array_equal(a[i], b)


@pytest.mark.parametrize("name, k", CASES)
def test_batched_equals_loop_of_evaluate(name, k):
    surface = _surface(name, k)
    rng = np.random.default_rng(10)
    gammas = rng.uniform(-4, 4, (3, 4, surface.dim))
    many = surface.evaluate_many(gammas)
    pts, nrm = surface.points(gammas), surface.normals(gammas)
    assert pts.shape == (3, 4, 3) and nrm.shape == (3, 4, 3)
    assert many.ds.shape == (3, 4, 3, surface.dim) and many.dm.shape == (3, 4, 3, surface.dim)
    for idx in np.ndindex(3, 4):
        one = surface.evaluate(gammas[idx])
        np.testing.assert_allclose(pts[idx], one.s, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(nrm[idx], one.m, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(many.ds[idx], one.ds, rtol=1e-11, atol=1e-14)
        np.testing.assert_allclose(many.dm[idx], one.dm, rtol=1e-11, atol=1e-12)


@pytest.mark.parametrize("k", [0, 1, 2])
def test_unit_exponent_superquadric_equals_ellipsoid(k):
    axes = (0.060, 0.040, 0.020)
    ellipsoid = make_surface(ObjectSpec("ellipsoid", axes), pole_axis=k)
    general = Superquadric(axes, (1.0, 1.0), k)  # the general signed-power path
    via_spec = make_surface(ObjectSpec("superquadric", axes, (1.0, 1.0)), pole_axis=k)
    assert type(ellipsoid) is Ellipsoid and type(general) is Superquadric
    rng = np.random.default_rng(11)
    gammas = rng.uniform(-4, 4, (60, 2))
    for gamma in gammas:
        for other in (general, via_spec):
            a, b = ellipsoid.evaluate(gamma), other.evaluate(gamma)
            for fa, fb in zip(a, b, strict=True):
                np.testing.assert_allclose(fa, fb, rtol=1e-12, atol=1e-15)
    p = rng.normal(size=(60, 3)) * 0.05
    np.testing.assert_allclose(general.implicit(p), ellipsoid.implicit(p), rtol=1e-12)
    np.testing.assert_allclose(general.implicit(p),
                               np.sqrt(np.sum((p / np.array(axes)) ** 2, axis=-1)) - 1, rtol=1e-12)
    np.testing.assert_allclose(general.implicit_grad(p), ellipsoid.implicit_grad(p), rtol=1e-12)
    np.testing.assert_allclose(general.gamma_from_point(p), ellipsoid.gamma_from_point(p),
                               atol=1e-12)


@pytest.mark.parametrize("k", [0, 1, 2])
def test_sphere_equals_ellipsoid_with_equal_axes_and_the_analytic_sphere(k):
    r = 0.04
    sphere = make_surface(ObjectSpec("sphere", (r, r, r)), pole_axis=k)
    ellipsoid = make_surface(ObjectSpec("ellipsoid", (r, r, r)), pole_axis=k)
    rng = np.random.default_rng(12)
    for gamma in rng.uniform(-4, 4, (40, 2)):
        a, b = sphere.evaluate(gamma), ellipsoid.evaluate(gamma)
        for fa, fb in zip(a, b, strict=True):
            np.testing.assert_allclose(fa, fb, rtol=1e-14, atol=1e-16)
        np.testing.assert_allclose(a.m, -a.s / r, atol=1e-14)  # the inward radius
        np.testing.assert_allclose(a.dm, -a.ds / r, atol=1e-13)
    p = rng.normal(size=(40, 3))
    np.testing.assert_allclose(sphere.implicit(p), np.linalg.norm(p, axis=-1) / r - 1, rtol=1e-12)


@pytest.mark.parametrize("name", [n for n in SPECS if n != "ellipse"])
def test_every_chart_describes_the_same_surface(name):
    spec = SPECS[name]
    natural = make_surface(spec)
    rng = np.random.default_rng(13)
    for k in (0, 1):
        chart = make_surface(spec, pole_axis=k)
        gammas = _random_gammas(chart, rng, 60)
        s = chart.points(gammas)
        assert np.all(np.abs(natural.implicit(s)) < 1e-12)
        assert np.all(np.abs(_classical_inside_outside(spec, s)) < 1e-11)
        same = natural.normals(natural.gamma_from_point(s))
        np.testing.assert_allclose(chart.normals(gammas), same, atol=1e-9)
        # the chart's poles lie on world axis k
        pole = chart.points(np.array([np.pi / 2, 0.3]))
        expected = np.zeros(3)
        expected[k] = spec.semi_axes[k]
        np.testing.assert_allclose(pole, expected, atol=1e-12 * chart.size)
        ds_omega = chart.evaluate(np.array([np.pi / 2, 0.3])).ds[:, 1]
        np.testing.assert_allclose(ds_omega, 0.0, atol=1e-12 * chart.size)


def test_natural_pole_is_on_z_and_chart_attributes():
    surface = make_surface(SPECS["ellipsoid"])
    assert surface.pole_axis == 2 and surface.pole_axes == (0, 1, 2)
    np.testing.assert_allclose(surface.points(np.array([np.pi / 2, 1.0])), [0, 0, 0.02], atol=1e-17)
    np.testing.assert_allclose(surface.normals(np.array([np.pi / 2, 1.0])), [0, 0, -1], atol=1e-15)
    assert make_surface(SPECS["sq_mixed"]).pole_axes == (0, 1, 2)
    assert make_surface(SPECS["cylinder"]).pole_axes == (0, 1, 2)
    e = make_surface(SPECS["ellipse"])
    assert (e.dim, e.planar, e.pole_axis, e.pole_axes) == (1, True, None, ())
    assert isinstance(e, Ellipse) and make_surface(SPECS["ellipse"], pole_axis=2).pole_axis is None
    assert surface.size == 0.06 and e.size == 0.008
    np.testing.assert_array_equal(surface.periodic, [False, True])
    np.testing.assert_array_equal(surface.gamma_lower, [-np.pi / 2, -np.inf])
    np.testing.assert_array_equal(surface.gamma_upper, [np.pi / 2, np.inf])
    np.testing.assert_array_equal(e.periodic, [True])
    np.testing.assert_array_equal(e.gamma_lower, [-np.inf])


def test_ellipse_matches_paper_example_1():
    e = make_surface(SPECS["ellipse"])
    for g in (0.0, 0.7, 2.0, 4.5):
        pt = e.evaluate(np.array([g]))
        np.testing.assert_allclose(pt.s, [0.008 * math.cos(g), 0.007 * math.sin(g), 0.0])
    np.testing.assert_allclose(e.evaluate([0.0]).m, [-1.0, 0.0, 0.0])
    np.testing.assert_allclose(e.evaluate([np.pi / 2]).m, [0.0, -1.0, 0.0], atol=1e-15)


def test_cylinder_defaults_and_shape():
    cyl = make_surface(SPECS["cylinder"])
    assert cyl.exponents == CYLINDER_EXPONENTS
    assert make_surface(ObjectSpec("cylinder", (0.033, 0.033, 0.061), (0.2, 1.0))).exponents \
        == (0.2, 1.0)
    # side: circular cross-section of radius r; cap flat at z = ±h over most of its radius
    side = cyl.points(np.array([[0.0, w] for w in np.linspace(0, 6, 7)]))
    np.testing.assert_allclose(np.hypot(side[:, 0], side[:, 1]), 0.033)
    assert abs(cyl.implicit([0.0, 0.0, 0.061])) < 1e-15
    assert cyl.implicit([0.02, 0.0, 0.061]) == pytest.approx(0.0, abs=1e-3)


def test_values_stay_finite_on_the_singular_set():
    """Coordinate planes, axes, poles: derivatives clipped where ε > 1, points and normals exact."""
    for name in ("box", "pinched", "sq_mixed", "sq_mixed2", "cylinder"):
        surface = make_surface(SPECS[name])
        for gamma in ([0.0, 0.0], [0.0, np.pi / 2], [np.pi / 2, 0.0], [-np.pi / 2, np.pi],
                      [1e-300, -1e-300], [0.0, 0.7], [0.5, np.pi]):
            pt = surface.evaluate(np.array(gamma))
            many = surface.evaluate_many(np.array(gamma))
            for f in (*pt, *many):
                assert np.all(np.isfinite(f))
            assert abs(surface.implicit(pt.s)) < 1e-12
            assert abs(np.linalg.norm(pt.m) - 1) < 1e-14
    assert DERIVATIVE_EPS > 0


# ---------------------------------------------------------------------------------------------
# Wrapping and sampling


@pytest.mark.parametrize("name, k", CASES)
def test_wrap_keeps_the_point_and_is_canonical(name, k):
    surface = _surface(name, k)
    rng = np.random.default_rng(14)
    gammas = rng.uniform(-20, 20, (200, surface.dim))
    wrapped = surface.wrap(gammas)
    np.testing.assert_allclose(surface.points(wrapped), surface.points(gammas),
                               atol=1e-12 * surface.size)
    np.testing.assert_allclose(surface.normals(wrapped), surface.normals(gammas), atol=1e-11)
    assert np.all((wrapped[:, -1] >= 0.0) & (wrapped[:, -1] < 2 * np.pi))
    if surface.dim == 2:
        assert np.all(np.abs(wrapped[:, 0]) <= np.pi / 2)
    np.testing.assert_allclose(surface.wrap(wrapped), wrapped, atol=1e-12)
    assert gammas is not wrapped


def test_wrap_details():
    e = make_surface(SPECS["ellipse"])
    np.testing.assert_allclose(e.wrap([-0.5]), [2 * np.pi - 0.5])
    np.testing.assert_allclose(e.wrap([-0.5], lower=[-np.pi]), [-0.5])
    assert e.wrap([-1e-20])[0] == 0.0  # not 2π
    s = make_surface(SPECS["ellipsoid"])
    np.testing.assert_allclose(s.wrap([np.pi / 2 + 0.2, 1.0]), [np.pi / 2 - 0.2, 1.0 + np.pi])
    np.testing.assert_allclose(s.wrap([-np.pi / 2 - 0.2, 4.0]), [-np.pi / 2 + 0.2, 4.0 - np.pi])
    np.testing.assert_allclose(s.wrap([np.pi / 2, 2.5]), [np.pi / 2, 0.0])  # pole: ω arbitrary
    np.testing.assert_allclose(s.wrap([0.1, 3.5], lower=[0.0, -np.pi]), [0.1, 3.5 - 2 * np.pi])


@pytest.mark.parametrize("name, k", CASES)
def test_sample_gammas_cover_the_surface(name, k):
    surface = _surface(name, k)
    rng = np.random.default_rng(15)
    gammas = surface.sample_gammas(rng, 4000)
    assert gammas.shape == (4000, surface.dim)
    np.testing.assert_allclose(surface.wrap(gammas), gammas, atol=1e-12)
    p = surface.points(gammas)
    assert np.linalg.norm(p.mean(axis=0)) < 0.05 * surface.size
    n_axes = 2 if surface.planar else 3
    octants = {tuple(row) for row in (p[:, :n_axes] > 0)}
    assert len(octants) == 2 ** n_axes


def test_sample_gammas_are_uniform_in_area():
    rng = np.random.default_rng(16)
    # sphere (Archimedes): the zone z > r/2 holds a quarter of the area
    sphere = make_surface(SPECS["sphere"], pole_axis=0)
    z = sphere.points(sphere.sample_gammas(rng, 20000))[:, 2]
    assert np.mean(z > 0.02) == pytest.approx(0.25, abs=0.015)
    # ellipse: fraction of samples in an arc equals its share of the perimeter
    e = make_surface(SPECS["ellipse"])
    g = e.sample_gammas(rng, 20000)[:, 0]
    t = np.linspace(0, 2 * np.pi, 200001)
    speed = np.hypot(0.008 * np.sin(t), 0.007 * np.cos(t))
    arc = np.cumsum(speed) / np.sum(speed)
    share = np.interp(1.0, t, arc)  # γ in [0, 1)
    assert np.mean(g < 1.0) == pytest.approx(share, abs=0.015)
    # rounded box: share of samples with x > 0.8 a equals that region's share of the area,
    # integrated independently from the parametric area element |∂s/∂η × ∂s/∂ω|
    box = make_surface(SPECS["box"])
    p = box.points(box.sample_gammas(rng, 20000))
    eta = (np.arange(300) + 0.5) / 300 * np.pi - np.pi / 2
    omega = (np.arange(600) + 0.5) / 600 * 2 * np.pi
    grid = np.stack(np.meshgrid(eta, omega, indexing="ij"), axis=-1)
    many = box.evaluate_many(grid)
    area = np.linalg.norm(np.cross(many.ds[..., 0], many.ds[..., 1]), axis=-1)
    region = many.s[..., 0] > 0.8 * 0.03
    share = area[region].sum() / area.sum()
    assert 0.1 < share < 0.4
    assert np.mean(p[:, 0] > 0.8 * 0.03) == pytest.approx(share, abs=0.015)


def test_sample_gammas_end_on_a_surface_rejection_hardly_ever_accepts():
    """An ellipsoid 1e30 m long and 4 cm wide (a problem file's typo) accepts almost no
    rejection draw: the sampler finishes by weighted resampling, with points on the surface."""
    s = make_surface(ObjectSpec("ellipsoid", (0.06, 0.04, 1e30)))
    g = s.sample_gammas(np.random.default_rng(4), 200)
    assert g.shape == (200, 2) and np.all(np.isfinite(g))
    np.testing.assert_allclose(s.wrap(g), g, atol=1e-12)


def test_sample_gammas_by_weighted_resampling_are_uniform_in_area():
    # the fallback alone (no rejection round), on the sphere: Archimedes' zone z > r/2
    # holds a quarter of the area
    sphere = make_surface(SPECS["sphere"], pole_axis=0)
    z = sphere.points(sphere.sample_gammas(np.random.default_rng(17), 20000, rounds=0))[:, 2]
    assert np.mean(z > 0.02) == pytest.approx(0.25, abs=0.015)
    # and an ellipse's arcs, by their share of the perimeter
    e = make_surface(SPECS["ellipse"])
    g = e.sample_gammas(np.random.default_rng(18), 20000, rounds=0)[:, 0]
    t = np.linspace(0, 2 * np.pi, 200001)
    arc = np.cumsum(np.hypot(0.008 * np.sin(t), 0.007 * np.cos(t)))
    assert np.mean(g < 1.0) == pytest.approx(np.interp(1.0, t, arc / arc[-1]), abs=0.015)


def test_sample_gammas_are_reproducible():
    s = make_surface(SPECS["ellipsoid"])
    a = s.sample_gammas(np.random.default_rng(3), 50)
    b = s.sample_gammas(np.random.default_rng(3), 50)
    np.testing.assert_array_equal(a, b)


# ---------------------------------------------------------------------------------------------
# Errors: one test per message


def _problems(spec, pole_axis=None):
    with pytest.raises(ShapeError) as info:
        make_surface(spec, pole_axis)
    return info.value.problems


def _only_problem(spec, pole_axis=None):
    (line,) = _problems(spec, pole_axis)
    return line


def test_error_unknown_type_lists_valid_ones():
    assert _only_problem(ObjectSpec("cube", (1, 1, 1))) == (
        "object.type: expected one of ellipse, ellipsoid, sphere, superquadric, cylinder, "
        "got 'cube'")


def test_error_ellipse_with_three_semi_axes():
    assert _only_problem(ObjectSpec("ellipse", (0.008, 0.007, 0.001))) == (
        "object.semi_axes: expected 2 positive finite numbers for an ellipse, "
        "got [0.008, 0.007, 0.001]")


def test_error_ellipsoid_with_two_semi_axes():
    assert _only_problem(ObjectSpec("ellipsoid", (0.06, 0.04))) == (
        "object.semi_axes: expected 3 positive finite numbers for an ellipsoid, got [0.06, 0.04]")


def test_error_non_positive_semi_axis():
    assert _only_problem(ObjectSpec("superquadric", (0.06, -0.04, 0.0), (0.5, 0.5))) == (
        "object.semi_axes: expected 3 positive finite numbers for a superquadric, "
        "got [0.06, -0.04, 0.0]")


def test_error_nan_or_non_numeric_semi_axis():
    assert _only_problem(ObjectSpec("ellipsoid", (0.06, float("nan"), 0.02))) == (
        "object.semi_axes: expected 3 positive finite numbers for an ellipsoid, "
        "got [0.06, nan, 0.02]")
    assert _only_problem(ObjectSpec("sphere", ("big", 1, 1))) == (
        "object.semi_axes: expected 3 positive finite numbers for a sphere, got ['big', 1, 1]")


def test_error_sphere_with_unequal_axes():
    assert _only_problem(ObjectSpec("sphere", (0.04, 0.04, 0.03))) == (
        "object.semi_axes: expected 3 equal positive finite numbers (the radius three times) for "
        "a sphere, got [0.04, 0.04, 0.03]")


def test_error_cylinder_semi_axes():
    assert _only_problem(ObjectSpec("cylinder", (0.03, 0.02, 0.06))) == (
        "object.semi_axes: expected (radius, radius, half length) with equal first two for a "
        "cylinder, got [0.03, 0.02, 0.06]")
    assert _only_problem(ObjectSpec("cylinder", (0.03, 0.03))) == (
        "object.semi_axes: expected 3 positive finite numbers (radius, radius, half length) for a "
        "cylinder, got [0.03, 0.03]")


@pytest.mark.parametrize("exponents", [(0.0, 1.0), (2.5, 1.0), (1.0,), (float("nan"), 1.0)])
def test_error_superquadric_exponents_out_of_range(exponents):
    (line,) = _problems(ObjectSpec("superquadric", (0.03, 0.02, 0.01), exponents))
    assert line.startswith("object.exponents: expected 2 numbers (ε1, ε2) in (0, 2] for a "
                           "superquadric, got [")


def test_error_cylinder_exponents():
    assert _only_problem(ObjectSpec("cylinder", (0.03, 0.03, 0.06), (0.1, 0.5))) == (
        "object.exponents: expected (ε1, 1) with ε1 in (0, 1) for a rounded cylinder (ε1 sets the "
        "edge rounding), got [0.1, 0.5]")


def test_error_exponents_on_an_ellipsoid():
    assert _only_problem(ObjectSpec("ellipsoid", (0.06, 0.04, 0.02), (0.5, 1.0))) == (
        "object.exponents: expected (1, 1) or none for an ellipsoid, got [0.5, 1.0] "
        "(use type: superquadric for other exponents)")


def test_error_bad_pole_axis():
    assert _only_problem(SPECS["ellipsoid"], 3) == "pole_axis: expected None, 0, 1 or 2, got 3"


def test_error_pole_axis_on_an_ellipse():
    assert _only_problem(SPECS["ellipse"], 0) == (
        "pole_axis: an ellipse is a curve without poles; expected None (or 2), got 0")


def test_errors_are_collected():
    problems = _problems(ObjectSpec("superquadric", (0.03, 0.0, 0.01), (3.0, 1.0)), pole_axis=5)
    assert len(problems) == 3
    assert [p.split(":")[0] for p in problems] == ["object.semi_axes", "object.exponents",
                                                   "pole_axis"]


def test_surface_point_fields():
    assert SurfacePoint._fields == ("s", "ds", "m", "dm")
