"""Finger volumes (docs/volumes.md): signed distances and their gradients against brute force
and finite differences, hand.geometry's input, and the clearance verifier."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import HANDS, example1, example2, with_contact_spheres, with_geometry

from kinegrasp_cli.clearance import point_distances, segment_distances, segment_pair_distances
from kinegrasp_cli.config import parse_problem
from kinegrasp_cli.errors import ConfigError
from kinegrasp_cli.errors import HandModelError
from kinegrasp_cli.hand import HandModel
from kinegrasp_cli.shapes import Ellipse, Ellipsoid, Superquadric
from kinegrasp_cli.specs import ShapeSpec

SURFACES = [
    ("ellipse", lambda: Ellipse(0.05, 0.03)),
    ("ellipsoid", lambda: Ellipsoid((0.05, 0.03, 0.02))),
    ("superquadric", lambda: Superquadric((0.03, 0.04, 0.05), (0.5, 0.7))),
    ("rounded-cylinder", lambda: Superquadric((0.03, 0.03, 0.05), (0.1, 1.0))),
]


def _random(surface, rng, k, scale=0.04):
    P = rng.normal(size=(k, 3)) * scale
    if surface.planar:
        P[:, 2] = 0.0
    return P


@pytest.mark.parametrize("name,make", SURFACES, ids=[s[0] for s in SURFACES])
def test_point_distance_is_the_least_distance_to_dense_surface_samples(name, make):
    surface, rng = make(), np.random.default_rng(0)
    S = surface.points(surface.sample_gammas(rng, 100000))
    P = _random(surface, rng, 40)
    d = point_distances(surface, P)
    brute = np.linalg.norm(P[:, None] - S[None], axis=2).min(axis=1) * np.sign(surface.implicit(P))
    ok = d.exact
    assert ok.mean() > 0.9
    assert np.all(np.abs(d.d - brute)[ok] < 2e-4)  # the samples' spacing, ~0.3 mm


@pytest.mark.parametrize("name,make", SURFACES, ids=[s[0] for s in SURFACES])
def test_distance_gradients_match_finite_differences(name, make):
    # (few points: each projection is a Python Newton loop, a superquadric's the dearest)
    surface, rng, h = make(), np.random.default_rng(1), 1e-7
    P = _random(surface, rng, 10)
    d = point_distances(surface, P, hessian=True)
    E = np.eye(3)[:2] if surface.planar else np.eye(3)
    for i, e in enumerate(E):
        up, dn = point_distances(surface, P + h * e), point_distances(surface, P - h * e)
        ok = d.exact & up.exact & dn.exact & (d.d > -0.005)  # (inside: kinks at the medial axis)
        assert np.all(np.abs((up.d - dn.d) / (2 * h) - d.n[:, i])[ok] < 1e-6)
        assert np.all(np.abs((up.n - dn.n) / (2 * h) - d.H[:, :, i])[ok] < 1e-4 * 100)
    A, B = _random(surface, rng, 12), _random(surface, rng, 12)
    sd = segment_distances(surface, A, B)
    near = sd.exact & (sd.d > -0.002)
    assert near.sum() >= 2
    A, B, sd = A[near][:4], B[near][:4], segment_distances(surface, A[near][:4], B[near][:4])
    near = np.ones(len(A), dtype=bool)
    for i, e in enumerate(E):
        fa = (segment_distances(surface, A + h * e, B).d - segment_distances(surface, A - h * e, B).d) / (2 * h)
        fb = (segment_distances(surface, A, B + h * e).d - segment_distances(surface, A, B - h * e).d) / (2 * h)
        assert np.all(np.abs(fa - sd.dA[:, i])[near] < 1e-6)
        assert np.all(np.abs(fb - sd.dB[:, i])[near] < 1e-6)


@pytest.mark.parametrize("name,make", SURFACES, ids=[s[0] for s in SURFACES])
def test_segment_distance_is_the_least_over_the_segment(name, make):
    """Pins the rounded cylinder's rim: undamped Newton overshot there and a segment missed
    its minimum by 1.5 mm."""
    surface, rng = make(), np.random.default_rng(2)
    A, B = _random(surface, rng, 16, 0.06), _random(surface, rng, 16, 0.06)
    sd = segment_distances(surface, A, B)
    T = np.linspace(0.0, 1.0, 801)
    pts = (A[:, None] + T[None, :, None] * (B - A)[:, None]).reshape(-1, 3)
    brute = point_distances(surface, pts).d.reshape(16, -1).min(axis=1)
    # (deep inside, past the smallest radius of curvature, the signed distance has kinks at
    # the medial axis; clearance lives near the surface)
    near = brute > -0.005
    assert near.sum() >= 3
    assert np.all((sd.d <= brute + 1e-12)[near])
    assert np.all((brute - sd.d < 1e-4)[near])  # the grid's spacing, 0.2 mm


@pytest.mark.parametrize("name,make", SURFACES, ids=[s[0] for s in SURFACES])
def test_the_joint_newton_and_a_warm_start_agree_with_the_safe_search(name, make):
    """segment_distances solves every capsule by one Newton iteration on (x, λ, t) first and
    keeps it only where it is certified the global minimum; from any start (cold, a warm
    start at another segment's witness) it must give what the nested search gives."""
    from kinegrasp_cli.clearance import _segment_search
    surface, rng = make(), np.random.default_rng(4)
    A, B = _random(surface, rng, 24, 0.05), _random(surface, rng, 24, 0.05)
    B[:3] = A[:3]  # spheres
    safe = _segment_search(surface, A, B)
    cold = segment_distances(surface, A, B)
    warm = segment_distances(surface, A, B, warm=(cold.t[::-1].copy(), cold.x[::-1].copy()))
    ok = safe.exact & (safe.d > -0.005)  # (deep inside: the medial axis, as above)
    assert ok.sum() >= 8
    for got in (cold, warm):
        assert np.all(np.abs(got.d - safe.d)[ok] < 1e-10)
        assert np.all(np.abs(got.dA - safe.dA)[ok] < 1e-6)
        assert np.all(np.abs(got.dB - safe.dB)[ok] < 1e-6)


REVOLUTION = [
    ("rounded-cylinder", lambda: Superquadric((0.035, 0.035, 0.06), (0.1, 1.0))),
    ("superquadric-of-revolution", lambda: Superquadric((0.03, 0.03, 0.05), (0.5, 1.0))),
]


def _capsules_through_the_surface(surface, rng, k):
    """k segments (about 20 mm) whose middles lie up to 6 mm inside the surface, at random
    surface points: cores partly inside, as a finger's during a solve."""
    S = surface.points(surface.sample_gammas(rng, k))
    n = surface.implicit_grad(S)
    n /= np.linalg.norm(n, axis=1)[:, None]
    M = S - rng.uniform(0.0, 0.006, size=(k, 1)) * n
    half = rng.normal(size=(k, 3)) * 0.006
    return M - half, M + half


def _joint_newton(surface, A, B):
    from kinegrasp_cli.clearance import _segment_newton
    E = B - A
    t0 = np.full(len(A), 0.5)
    return _segment_newton(surface, A, E, t0, surface.radial_projection(A + 0.5 * E))


@pytest.mark.parametrize("name,make", REVOLUTION, ids=[s[0] for s in REVOLUTION])
def test_capsules_inside_a_superquadric_of_revolution_take_the_certified_fast_path(name, make):
    """docs/volumes.md: inside a rounded cylinder the joint Newton result is certified the
    global minimum (a convex Lagrangian on the ball B(p, δ)); it must agree with the nested
    search and with a dense grid along the segment, and most such capsules must take it."""
    from kinegrasp_cli.clearance import _segment_search
    surface, rng = make(), np.random.default_rng(5)
    A, B = _capsules_through_the_surface(surface, rng, 32)
    _, _, _, d, certified = _joint_newton(surface, A, B)
    inside = certified & (d < 0.0)
    assert inside.sum() >= 12
    # (the nested search and the grid on 6 of them: each inside point takes seven projections)
    A, B = A[inside][:6], B[inside][:6]
    inside = np.ones(len(A), dtype=bool)
    fast = segment_distances(surface, A, B)
    safe = _segment_search(surface, A, B)
    assert np.all(safe.exact[inside])
    assert np.all(np.abs(fast.d - safe.d)[inside] < 1e-10)
    assert np.all(np.abs(fast.dA - safe.dA)[inside] < 1e-6)
    assert np.all(np.abs(fast.dB - safe.dB)[inside] < 1e-6)
    T = np.linspace(0.0, 1.0, 801)
    pts = (A[:, None] + T[None, :, None] * (B - A)[:, None]).reshape(-1, 3)
    brute = point_distances(surface, pts).d.reshape(len(A), -1).min(axis=1)
    assert np.all(fast.d <= brute + 1e-12)
    assert np.all(brute - fast.d < 5e-5)  # the grid's spacing (30 µm)


@pytest.mark.parametrize("name,make", REVOLUTION, ids=[s[0] for s in REVOLUTION])
def test_fast_path_gradients_inside_match_finite_differences(name, make):
    surface, rng, h = make(), np.random.default_rng(6), 1e-7
    A, B = _capsules_through_the_surface(surface, rng, 16)
    _, _, _, d, certified = _joint_newton(surface, A, B)
    pick = np.flatnonzero(certified & (d < 0.0))[:6]
    assert pick.size >= 4
    A, B = A[pick], B[pick]
    sd = segment_distances(surface, A, B)
    for i, e in enumerate(np.eye(3)):
        fa = (segment_distances(surface, A + h * e, B).d
              - segment_distances(surface, A - h * e, B).d) / (2 * h)
        fb = (segment_distances(surface, A, B + h * e).d
              - segment_distances(surface, A, B - h * e).d) / (2 * h)
        assert np.all(np.abs(fa - sd.dA[:, i]) < 1e-6)
        assert np.all(np.abs(fb - sd.dB[:, i]) < 1e-6)


def test_a_farther_stationary_point_inside_is_not_certified():
    """A point 5 mm below a rounded cylinder's cap and 30 mm from its side: Newton started on
    the side converges to the side's stationary point (30 mm deep), which the certificate
    must refuse; the distance is the cap's."""
    surface = Superquadric((0.03, 0.03, 0.05), (0.1, 1.0))
    P = np.array([[0.0, 0.0, 0.045]])
    from kinegrasp_cli.clearance import _segment_newton
    _, _, _, d, certified = _segment_newton(surface, P, np.zeros((1, 3)), np.zeros(1),
                                            np.array([[0.03, 0.0, 0.045]]))
    assert d[0] < -0.02 and not certified[0]
    assert abs(segment_distances(surface, P, P).d[0] + 0.005) < 1e-9


def test_a_singular_newton_system_fails_only_its_own_capsule():
    """Pins the batch failure: a capsule whose start is the object's centre (∇r = 0 there: an
    exactly singular joint Newton system) sent every capsule of its batch to the nested
    search; the others must still be certified."""
    from kinegrasp_cli.clearance import _segment_newton
    surface = Superquadric((0.035, 0.035, 0.06), (0.1, 1.0))
    A = np.array([[-0.01, 0.0, 0.0], [0.05, 0.0, 0.0], [0.0, 0.06, 0.02], [0.0, 0.0, 0.08]])
    B = np.array([[0.01, 0.0, 0.0], [0.06, 0.01, 0.0], [0.01, 0.07, 0.02], [0.01, 0.0, 0.09]])
    E = B - A
    t0 = np.array([0.5, 0.0, 0.0, 0.0])
    _, _, _, d, certified = _segment_newton(surface, A, E, t0, surface.radial_projection(A + t0[:, None] * E))
    assert not certified[0] and certified[1:].all()
    assert np.allclose(d[1:], [0.015, 0.025, 0.02], atol=1e-3)


def test_palm_finger_pairs_skip_the_finger_bases_and_the_verifier_checks_the_rest():
    """SAH: the index's and middle's proximal capsules start at the palm box's edge (joined by
    construction, not paired); the thumb, which can fold onto the palm, is paired with every
    palm capsule; a grasp with a finger through the palm fails verification."""
    from kinegrasp_cli.model import build_kinestatic
    from kinegrasp_cli.verify import clearance_violations
    model = build_kinestatic(with_geometry(example2(), urdf=True))
    hand = model.hand
    shapes = hand.shapes
    palm = [i for i, sh in enumerate(shapes) if sh.finger < 0]
    joined = {tuple(p) for p in hand.palm_joined_pairs()}
    assert joined and all(shapes[j].link in ("index_proximal", "middle_proximal")
                          for _, j in joined)
    pairs = {tuple(p) for p in hand.shape_pairs()}
    assert not pairs & joined
    thumb = [i for i, sh in enumerate(shapes) if sh.link.startswith("thumb")]
    assert all((min(p, t), max(p, t)) in pairs for p in palm for t in thumb)
    q = hand.neutral()
    free = clearance_violations(model, np.eye(3), np.zeros(3), q, q, np.zeros(model.n))
    assert free["clearance_fingers"] == 0.0  # (the joined pairs overlap here: not checked)
    # a sphere on the thumb's middle link big enough to reach into a palm capsule
    P, _ = hand.shape_points(q, jacobians=False)
    k = len(shapes)
    mid = [i for i in thumb if shapes[i].link == "thumb_middle"][0]
    o = P[mid]  # the capsule's end a: the link's origin
    gap = min(segment_pair_distances(o, o, P[i], P[k + i]).d[0] - shapes[i].radius
              for i in palm)
    ball = ShapeSpec("sphere", (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), gap + 0.003)
    fat = build_kinestatic(with_geometry(example2(), urdf=True,
                                         links=(("thumb_middle", (ball,)),)))
    found = clearance_violations(fat, np.eye(3), np.zeros(3), q, q, np.zeros(fat.n))
    assert found["clearance_fingers"] * fat.L >= 0.003 - 1e-4  # (it may reach other fingers too)
    sphere = [i for i, sh in enumerate(fat.hand.shapes) if sh.link == "thumb_middle"][0]
    assert any(sphere in p for p in fat.hand.shape_pairs())


def test_segment_pair_distance_against_dense_samples_and_finite_differences():
    rng, h = np.random.default_rng(3), 1e-7
    A1, B1, A2, B2 = (rng.normal(size=(60, 3)) for _ in range(4))
    B1[:5] = A1[:5]  # spheres
    B2[3:8] = A2[3:8]
    d = segment_pair_distances(A1, B1, A2, B2)
    T = np.linspace(0.0, 1.0, 801)
    s1 = A1[:, None] + T[None, :, None] * (B1 - A1)[:, None]
    s2 = A2[:, None] + T[None, :, None] * (B2 - A2)[:, None]
    brute = np.linalg.norm(s1[:, :, None] - s2[:, None], axis=3).min(axis=(1, 2))
    assert np.all(d.d <= brute + 1e-12) and np.all(brute - d.d < 1e-4)
    grads = (d.dA1, d.dB1, d.dA2, d.dB2)
    for k in range(4):
        for i, e in enumerate(np.eye(3)):
            up = [A1, B1, A2, B2]
            dn = [A1, B1, A2, B2]
            up[k], dn[k] = up[k] + h * e, dn[k] - h * e
            fd = (segment_pair_distances(*up).d - segment_pair_distances(*dn).d) / (2 * h)
            # (a sphere's end moved alone makes it a segment: not differentiable there)
            assert np.all(np.abs(fd - grads[k][:, i])[8:] < 1e-6)


def test_urdf_collisions_become_capsules_and_the_chains_radius_adds_capsules():
    hand = HandModel(with_geometry(example2(), urdf=True).hand)
    distal = [sh for sh in hand.shapes if sh.link == "index_distal"]
    assert len(distal) == 1 and distal[0].kind == "capsule" and distal[0].fingertip
    assert distal[0].radius == pytest.approx(0.01)
    assert np.allclose(distal[0].b, [0.0195, 0.0, 0.0])
    assert sum(sh.finger == -1 for sh in hand.shapes) == 4  # the palm's
    chains = HandModel(with_geometry(example1(), chains=0.002).hand, planar=True)
    assert len(chains.shapes) == 4 and all(sh.source == "chains" for sh in chains.shapes)
    # the tip sphere of the contact link passes through the contact point
    tip = [sh for sh in chains.shapes if sh.fingertip][0]
    assert np.linalg.norm(np.array([0.0, 0.01, 0.0]) - tip.b) == pytest.approx(0.002)


def test_shape_point_jacobians_match_finite_differences():
    hand = HandModel(with_geometry(example2(), urdf=True).hand)
    q = hand.neutral() + 0.2
    P, J = hand.shape_points(q)
    h = 1e-7
    fd = np.stack([(hand.shape_points(q + h * e, False)[0] - hand.shape_points(q - h * e, False)[0])
                   / (2 * h) for e in np.eye(hand.m)], axis=2)
    assert np.abs(fd - J).max() < 1e-7


def test_a_box_collision_names_the_link_unless_overridden(tmp_path):
    text = (HANDS / "sah_3f.urdf").read_text().replace(
        '<collision>\n      <origin xyz="-0.0043 -0.01 0.07" rpy="0 0 0"/>\n      '
        '<geometry><cylinder radius="0.01" length="0.12"/></geometry>',
        '<collision>\n      <origin xyz="-0.0043 -0.01 0.07" rpy="0 0 0"/>\n      '
        '<geometry><box size="0.02 0.08 0.14"/></geometry>')
    urdf = tmp_path / "sah_box.urdf"
    urdf.write_text(text)
    from dataclasses import replace
    spec = with_geometry(example2(), urdf=True)
    spec = replace(spec, hand=replace(spec.hand, urdf=str(urdf)))
    with pytest.raises(HandModelError, match="link 'palm': its <collision> is a box"):
        HandModel(spec.hand)
    sphere = ShapeSpec("sphere", (0.0, 0.02, 0.07), (0.0, 0.02, 0.07), 0.01)
    spec = with_geometry(spec, urdf=True, links=(("palm", (sphere,)),))
    spec = replace(spec, hand=replace(spec.hand, urdf=str(urdf)))
    hand = HandModel(spec.hand)
    assert [sh.kind for sh in hand.shapes if sh.finger == -1] == ["sphere"]


def test_a_contact_point_inside_its_shape_is_reported():
    sphere = ShapeSpec("sphere", (0.0295, 0.0, 0.0), (0.0295, 0.0, 0.0), 0.01)
    spec = with_geometry(example2(), links=(("index_distal", (sphere,)),))
    with pytest.raises(HandModelError, match=r"hand.fingers\[1\].contact_point: 10 mm inside"):
        HandModel(spec.hand)


def _problem(geometry):
    return {"schema": 1, "hand": {"urdf": str(HANDS / "sah_3f.urdf"), "palm_link": "palm",
                                  "stiffness": 1.0, "geometry": geometry,
                                  "fingers": [{"name": "t", "link": "thumb_distal",
                                               "contact_point": [0.0295, 0, 0]}]},
            "object": {"type": "sphere", "radius": 0.03},
            "contacts": {"model": "PC", "stiffness": 1000.0}}


@pytest.mark.parametrize("geometry,message", [
    ("urfd", "hand.geometry: expected none, urdf or a mapping"),
    ({"chains": -1.0}, "hand.geometry.chains: expected a positive number, got -1.0"),
    ({"margin": -0.001}, "hand.geometry.margin: expected a number >= 0"),
    ({"links": {"palm": [{"cube": {}}]}}, r"hand.geometry.links.palm\[0\]: expected sphere or capsule"),
    ({"links": {"palm": [{"sphere": {"radius": 0.01}}]}}, r"hand.geometry.links.palm\[0\].sphere.centre"),
    ({"colour": 1}, "hand.geometry.colour: unknown key"),
])
def test_geometry_input_errors_name_the_key(geometry, message):
    with pytest.raises(ConfigError, match=message):
        parse_problem(_problem(geometry), "p.yaml", ".", check_files=False)


def _grasp_through(model, shape_index, offset):
    """A grasp whose shape ``shape_index`` has its segment's midpoint at ``offset`` from the
    object's centre (world), every configuration the neutral one."""
    from kinegrasp_cli.verify import Grasp
    hand = model.hand
    q = np.clip(hand.neutral(), hand.lower, hand.upper)
    P, _ = hand.shape_points(q, jacobians=False)
    k = len(hand.shapes)
    mid = 0.5 * (P[shape_index] + P[k + shape_index])
    X = np.eye(4)
    X[:3, 3] = np.asarray(offset) - mid
    return Grasp(X, q, q, q, tuple(np.zeros(model.surface.dim) for _ in range(model.n)))


def test_a_link_through_the_object_fails_verification_naming_the_group():
    from kinegrasp_cli.model import build_kinestatic
    from kinegrasp_cli.verify import verify_grasp
    model = build_kinestatic(with_geometry(example2(), urdf=True))
    i = next(j for j, sh in enumerate(model.hand.shapes) if sh.link == "index_proximal")
    inside = verify_grasp(model, _grasp_through(model, i, [0.0, 0.0, 0.0]))
    # the capsule's axis passes through the centre: at least its radius plus the object's
    # smallest semi-axis deep
    assert inside.violations["clearance_object"] * model.L >= 0.01 + 0.02 - 1e-6
    assert inside.max_violation > model.spec.solver.tolerance
    far = verify_grasp(model, _grasp_through(model, i, [1.0, 1.0, 1.0]))
    assert far.violations["clearance_object"] == 0.0
    # one sphere alone, its centre 1 µm less than its radius above the ellipsoid's +z pole:
    # 1 µm inside, well past the verifier's tolerance (1e-6 L = 60 nm)
    sphere = ShapeSpec("sphere", (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.01)
    one = build_kinestatic(with_geometry(example2(), links=(("index_proximal", (sphere,)),)))
    near = verify_grasp(one, _grasp_through(one, 0, [0.0, 0.0, 0.02 + 0.01 - 1e-6]))
    assert 0.5e-6 < near.violations["clearance_object"] * one.L < 1.5e-6
    clear = verify_grasp(one, _grasp_through(one, 0, [0.0, 0.0, 0.02 + 0.01 + 1e-6]))
    assert clear.violations["clearance_object"] == 0.0


@pytest.mark.slow
def test_fingers_that_must_overlap_are_infeasible_naming_the_clearance_group():
    """Example 1 whose two proximal links carry spheres of radius 15 mm about their joints,
    20 mm apart: every configuration overlaps them by 10 mm."""
    from kinegrasp_cli.jobs import solve_problem
    ball = ShapeSpec("sphere", (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.015)
    spec = with_geometry(example1(restarts=2), links=(("right_proximal", (ball,)),
                                                      ("left_proximal", (ball,))))
    out = solve_problem(spec)
    assert not out.batch.ranked
    d = out.diagnosis
    assert d.group_best["clearance_fingers"] * out.model.L >= 0.01 - 1e-9
    assert "clearance_fingers" in d.worst_groups


def test_a_contact_sphere_is_its_links_fingertip_shape_without_rows_at_touch():
    # hand.geometry with contact spheres (SPEC §7): each contact link gets its sphere as a
    # shape (chains: a capsule from the link's origin to the sphere's centre as well); the
    # sphere touches by construction at q^t, so clearance_object has no row for it there
    from kinegrasp_cli.model import build_kinestatic
    from kinegrasp_cli.problem import GraspNLP, Stage

    model = build_kinestatic(with_geometry(with_contact_spheres(example2(), 0.008), chains=0.006))
    hand = model.hand
    spheres = hand.contact_sphere_shapes
    assert spheres.sum() == 3
    for i in np.flatnonzero(spheres):
        sh = hand.shapes[i]
        c = sh.finger
        assert sh.source == "contact_sphere" and sh.radius == 0.008 and sh.fingertip
        np.testing.assert_array_equal(sh.a, hand.contact_points_local[c])
        stems = [x for x in hand.shapes if x.link == sh.link and x.source == "chains"]
        assert len(stems) == 1 and np.array_equal(stems[0].b, sh.a)
    g = GraspNLP(model, np.eye(3), np.eye(3), Stage()).group("clearance_object")
    at_touch = g.shape[g.config == 0].tolist()
    assert sorted(at_touch) == np.flatnonzero(~spheres).tolist()
    assert sorted(g.shape[g.config == 1].tolist()) == [
        i for i, x in enumerate(hand.shapes) if not x.fingertip]
