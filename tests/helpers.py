"""Problem specs built in code for the tests (the shipped configs are tested separately)."""

from __future__ import annotations

from pathlib import Path

from kinegrasp_cli.specs import (
    ContactSpec,
    FingerSpec,
    HandSpec,
    ObjectSpec,
    ProblemSpec,
    SolverSpec,
)

REPO = Path(__file__).resolve().parents[1]
HANDS = REPO / "hands"
SHARED_HANDS = REPO.parent / "shared" / "hands"


def planar_problem_data(urdf: Path | str = HANDS / "planar_2f.urdf") -> dict:
    """A small valid planar problem as YAML data (Example 1's shape, feasible torque bounds)."""
    return {
        "schema": 1,
        "name": "tiny",
        "planar": True,
        "hand": {
            "urdf": str(urdf),
            "palm_link": "palm",
            "stiffness": 0.01,
            "torque_limits": {"lower": 0.001, "upper": 0.1},
            "fingers": [
                {"name": "right", "link": "right_distal", "contact_point": [0, 0.01, 0],
                 "contact_normal": [0, 1, 0]},
                {"name": "left", "link": "left_distal", "contact_point": [0, 0.01, 0],
                 "contact_normal": [0, 1, 0]},
            ],
        },
        "object": {"type": "ellipse", "semi_axes": [0.008, 0.007]},
        "contacts": {"model": "PCWF", "friction": 0.5, "stiffness": [100, 100]},
    }


def example1(tau_lower: float = 0.005, model: str = "PCWF", objective: str = "joint_energy",
             restarts: int = 8, **solver) -> ProblemSpec:
    stiffness = {"PC": (100.0,), "PCWF": (100.0, 100.0), "SF": (100.0, 100.0, 1e-4)}[model]
    return ProblemSpec(
        name="example1-test", planar=True,
        hand=HandSpec(urdf=str(HANDS / "planar_2f.urdf"), palm_link="palm",
                      fingers=(FingerSpec("right", "right_distal", (0.0, 0.01, 0.0), (0.0, 1.0, 0.0)),
                               FingerSpec("left", "left_distal", (0.0, 0.01, 0.0), (0.0, 1.0, 0.0))),
                      stiffness=0.01, torque_lower=tau_lower, torque_upper=0.1),
        object=ObjectSpec("ellipse", (0.008, 0.007)),
        contacts=ContactSpec(model, 0.5, stiffness, torsional_friction=0.01 if model == "SF" else 0.0),
        objective=objective,
        solver=SolverSpec(restarts=restarts, max_iter=300, **solver),
    )


def example2(tau_lower: float = 0.01, model: str = "PCWF", objective: str = "joint_energy",
             restarts: int = 8, alignment: bool = True, min_separation: float = 0.0,
             friction: float = 0.25, **solver) -> ProblemSpec:
    stiffness = {"PC": (5000.0,), "PCWF": (5000.0, 5000.0, 5000.0), "SF": (5000.0, 5000.0, 5000.0, 0.05)}[model]
    fingers = tuple(FingerSpec(f, f"{f}_distal", (0.0295, 0.0, 0.0), (1.0, 0.0, 0.0))
                    for f in ("thumb", "index", "middle"))
    return ProblemSpec(
        name="example2-test", planar=False,
        hand=HandSpec(urdf=str(HANDS / "sah_3f.urdf"), palm_link="palm", fingers=fingers,
                      stiffness=(0.4, 0.3, 0.2, 0.1, 0.3, 0.2, 0.1, 0.3, 0.2, 0.1),
                      torque_lower=tau_lower, torque_upper=1.0),
        object=ObjectSpec("ellipsoid", (0.060, 0.040, 0.020)),
        contacts=ContactSpec(model, friction, stiffness, torsional_friction=0.01 if model == "SF" else 0.0,
                             normal_alignment=alignment, min_separation=min_separation),
        objective=objective,
        solver=SolverSpec(restarts=restarts, max_iter=500, **solver),
    )


ALLEGRO = SHARED_HANDS / "allegro_hand" / "allegro_hand_right_kin.urdf"


# The Allegro fingertips' spherical ends: radius 12 mm about the *_tip link origins (the
# fingertip is 24 mm across; allegro_hand_description's fingertip collision sphere).
ALLEGRO_TIP_RADIUS = 0.012


def allegro_sphere(restarts: int = 8, tau_lower: float = 0.005, contact_sphere: bool = False,
                   fingers: int = 4, **solver) -> ProblemSpec:
    """Allegro right hand (third-party URDF), four fingertips on a 40 mm sphere.

    The contact point is the origin of each ``*_tip`` link (the centre of the fingertip's
    distal end); the palm is ``base_link``, the link the fingers are mounted on.
    contact_sphere: touch on the fingertip hemisphere instead (centre there, radius
    ALLEGRO_TIP_RADIUS, SPEC §7).  fingers: 4, or 3 (index, middle, thumb).
    """
    tips = [("index", "link_3.0_tip"), ("middle", "link_7.0_tip"), ("ring", "link_11.0_tip"),
            ("thumb", "link_15.0_tip")]
    if fingers == 3:
        tips = [tips[0], tips[1], tips[3]]
    radius = ALLEGRO_TIP_RADIUS if contact_sphere else 0.0
    return ProblemSpec(
        name="allegro-sphere", planar=False,
        hand=HandSpec(urdf=str(ALLEGRO), palm_link="base_link",
                      fingers=tuple(FingerSpec(n, l, (0.0, 0.0, 0.0), (0.0, 0.0, 1.0), radius)
                                    for n, l in tips),
                      stiffness=0.3, torque_lower=tau_lower, torque_upper=0.7),
        object=ObjectSpec("sphere", (0.04, 0.04, 0.04)),
        contacts=ContactSpec("PCWF", 0.5, (2000.0, 2000.0, 2000.0)),
        solver=SolverSpec(restarts=restarts, max_iter=500, **solver),
    )


def fake_pinches(restart: int) -> tuple[tuple[int, bool], ...]:
    """A fake restart's squeezes (axis, balanced): a deterministic mix of axes and outcomes,
    for the tests of the pinch-axis prior's scheduling."""
    return tuple((k % 3, (restart + k) % 3 == 1) for k in range(restart % 3 + 1))


def with_geometry(spec: ProblemSpec, chains: float | None = None, urdf: bool = False,
                  margin: float = 0.0, links=()) -> ProblemSpec:
    """spec with hand.geometry (docs/volumes.md): chain capsules of radius ``chains``, the
    URDF's collision shapes, per-link shapes ``links`` ((link, (ShapeSpec, ..)), ..)."""
    from dataclasses import replace

    from kinegrasp_cli.specs import GeometrySpec
    geo = GeometrySpec(urdf=urdf, chains=chains, links=tuple(links), margin=margin)
    return replace(spec, hand=replace(spec.hand, geometry=geo))


def with_contact_spheres(spec: ProblemSpec, radius: float, fingers=None) -> ProblemSpec:
    """spec with its fingers (all, or the indices ``fingers``) touching on fingertip spheres
    of ``radius`` (SPEC §7), centred ``radius`` behind the contact point along the pad normal
    (so that an aligned touch is where the fixed point touched)."""
    from dataclasses import replace

    out = []
    for c, f in enumerate(spec.hand.fingers):
        if fingers is None or c in fingers:
            centre = tuple(p - radius * u for p, u in zip(f.contact_point, f.contact_normal))
            f = replace(f, contact_point=centre, contact_radius=radius)
        out.append(f)
    return replace(spec, hand=replace(spec.hand, fingers=tuple(out)))


def random_point(spec: ProblemSpec, seed: int):
    """(model, placement, y): a restart's placement with its seeded forces, perturbed (scale
    0.05 in the touch stage's units): a generic point to check derivatives at."""
    import numpy as np

    from kinegrasp_cli.model import build_kinestatic
    from kinegrasp_cli.problem import GraspNLP, Stage
    from kinegrasp_cli.solve import initial_placement, seed_forces

    model = build_kinestatic(spec)
    rng = np.random.default_rng(seed)
    place = initial_placement(model, rng)
    touch = GraspNLP(model, place.R0, place.align_axes, Stage(touch=True))
    y = seed_forces(model, touch, place.y0)
    y = y + rng.normal(scale=0.05, size=y.shape) * touch.scale
    return model, place, y
