"""The problem as the user stated it: frozen dataclasses of plain values.

Specs are immutable, hashable and picklable; they are what travels to worker processes.  Runtime
objects (the Pinocchio hand model, the NLP) are built from them inside each worker.  All values
are SI: [m], [rad], [N], [N·m], [N/m], [N·m/rad].

Per-joint quantities (stiffness, torque limits) are kept as the user wrote them
(:data:`JointValues`) because the joint order is only known once the URDF is loaded;
:func:`kinegrasp_cli.joint_values.resolve_joint_values` turns them into arrays.
"""

from __future__ import annotations

from dataclasses import dataclass, field

SCHEMA_VERSION = 1
GRAVITY = 9.81  # [m/s²]: a gravity load's default g, and the replay's (--gravity)

CONTACT_MODELS = ("PC", "PCWF", "SF")
OBJECT_TYPES = ("ellipse", "ellipsoid", "sphere", "superquadric", "cylinder")
OBJECTIVES = ("joint_energy", "stiffness_match", "robust")
METHODS = ("slsqp", "trust-constr")

# A per-joint value as written: a scalar, a tuple in joint order, or a tuple of
# (joint_name, value) pairs (a YAML map, kept sorted so that the spec stays hashable).
JointValues = float | tuple[float, ...] | tuple[tuple[str, float], ...]


@dataclass(frozen=True)
class FingerSpec:
    """One finger: its contact point is fixed on ``link``, or rolls on a fingertip sphere.

    contact_point: shape (3,) [m], the contact point in the link frame (``p_LC``); with a
        contact sphere, the sphere's centre.
    contact_normal: shape (3,), unit outward pad normal in the link frame (``u_L``), used by
        normal alignment (with a contact sphere: the axis of the hemisphere it touches with).
    contact_radius: 0 for a fixed contact point; > 0 [m]: the radius of the fingertip sphere
        centred at contact_point that the finger touches with (``contact_sphere``, SPEC §7).
    """

    name: str
    link: str
    contact_point: tuple[float, float, float]
    contact_normal: tuple[float, float, float] = (1.0, 0.0, 0.0)
    contact_radius: float = 0.0


@dataclass(frozen=True)
class ShapeSpec:
    """One collision shape in its link's frame: a capsule, the points within ``radius`` of the
    segment a-b, or a sphere (a = b, its centre).  a, b: shape (3,) [m]; radius > 0 [m]."""

    kind: str  # "sphere" | "capsule"
    a: tuple[float, float, float]
    b: tuple[float, float, float]
    radius: float


@dataclass(frozen=True)
class GeometrySpec:
    """The hand's volumes (SPEC §7, docs/volumes.md).

    urdf: read the URDF's ``<collision>`` shapes of the palm and the chain links.
    chains: a radius [m] for a capsule along every chain link, joint origin to joint origin
        (the contact link's ends behind its contact point, see docs/volumes.md); None: none.
    links: per link name, shapes that replace whatever else the link would get; a sorted
        tuple of (link, shapes) pairs.
    margin: least signed distance [m] every shape keeps from the object and from the shapes
        of other fingers.
    """

    urdf: bool = False
    chains: float | None = None
    links: tuple[tuple[str, tuple[ShapeSpec, ...]], ...] = ()
    margin: float = 0.0


@dataclass(frozen=True)
class HandSpec:
    """The hand: a URDF, its palm link and the fingers in contact.

    urdf: absolute path of the URDF file.
    urdf_text: the URDF's text when the hand comes from a results file rather than from disk
        (then ``urdf`` is informative only); ``None`` to read ``urdf``.
    stiffness: joint stiffness K_q [N·m/rad] per independent joint.
    torque_lower, torque_upper: bounds on |τ_j| [N·m] for joints on contact fingers (eqs. 15-16).
    geometry: the hand's collision shapes; None: the paper's line model (no volumes).
    """

    urdf: str
    palm_link: str
    fingers: tuple[FingerSpec, ...]
    stiffness: JointValues
    torque_lower: JointValues = 0.0
    torque_upper: JointValues = float("inf")
    urdf_text: str | None = field(default=None, compare=False, repr=False)
    geometry: GeometrySpec | None = None


@dataclass(frozen=True)
class ObjectSpec:
    """A parametric object fixed at the world origin, axes aligned with the world.

    type: one of :data:`OBJECT_TYPES`.
    semi_axes: [m]; (a, b) for an ellipse, (a, b, c) otherwise (a sphere has a = b = c, a
        cylinder has (radius, radius, half length)).
    exponents: superquadric shape exponents (ε1, ε2) (ε1 along z, ε2 in the xy-plane); (1, 1)
        is the ellipsoid.  A rounded cylinder is a superquadric with a small ε1 and ε2 = 1.
    """

    type: str
    semi_axes: tuple[float, ...]
    exponents: tuple[float, float] = (1.0, 1.0)

    @property
    def planar(self) -> bool:
        return self.type == "ellipse"

    @property
    def size(self) -> float:
        """Largest semi-axis L [m]: the natural length unit of the problem (SPEC §1.5)."""
        return max(self.semi_axes)


@dataclass(frozen=True)
class RegionSpec:
    """Where one finger may touch: bounds on its surface parameters, or one fixed parameter.

    gamma_bounds: shape (a, 2), [lo, hi] per surface parameter; ``None`` for the whole surface.
    point: shape (a,), a fixed value of the surface parameters (a_c = 0).
    """

    gamma_bounds: tuple[tuple[float, float], ...] | None = None
    point: tuple[float, ...] | None = None


@dataclass(frozen=True)
class ContactSpec:
    """Contact model and springs (paper eqs. 5-10).

    stiffness: springs in P_c's order, expanded to full length h: PC (k_n,); PCWF planar
        (k_n, k_t), spatial (k_n, k_t, k_t); SF adds k_torsion [N·m/rad] last.
    regions: one entry per finger (``None`` = whole surface), or ``None`` for all whole surface.
    min_separation: [m] smallest distance between the contact points of two fingers (a
        finger–finger collision guard beyond the paper); 0 disables it.
    friction_margin: every contact force stays within (1 − margin) μ (and ν) of its cone.
    stability_margin: None, or the least smallest eigenvalue of the grasp stiffness (natural
        units, :mod:`kinegrasp_cli.stability`) a grasp must have to verify.
    """

    model: str
    friction: float
    stiffness: tuple[float, ...]
    torsional_friction: float = 0.0
    normal_alignment: bool = False
    regions: tuple[RegionSpec | None, ...] | None = None
    min_separation: float = 0.0
    friction_margin: float = 0.0
    stability_margin: float | None = None


@dataclass(frozen=True)
class SolverSpec:
    method: str = "slsqp"
    restarts: int = 64
    workers: int = 0
    seed: int = 0
    max_iter: int = 500
    tolerance: float = 1e-6
    time_limit: float = 60.0  # [s] per restart


@dataclass(frozen=True)
class OutputSpec:
    path: str  # absolute
    keep: int = 32


@dataclass(frozen=True)
class LoadSpec:
    """An external wrench on the object that a grasp must carry (beyond the paper).

    force: (3,) [N]; moment: (3,) [N·m] about the object origin; frame: "object" (the world of
    the problem) or "palm" (turned with each grasp's palm, e.g. gravity known in the hand's
    frame).  Planar problems: force in the plane, moment about z.  relative: force and moment
    are in units of each grasp's mean normal force (and that times L): a push that scales
    with the squeeze, as ``kinegrasp simulate --push`` applies.
    """

    force: tuple[float, float, float]
    moment: tuple[float, float, float] = (0.0, 0.0, 0.0)
    frame: str = "object"
    relative: bool = False


@dataclass(frozen=True)
class ProblemSpec:
    """A whole problem file, validated.  ``source`` is the file it came from (informative)."""

    name: str
    planar: bool
    hand: HandSpec
    object: ObjectSpec
    contacts: ContactSpec
    objective: str = "joint_energy"
    solver: SolverSpec = SolverSpec()
    output: OutputSpec | None = None
    loads: tuple[LoadSpec, ...] = ()
    robust_weight: float = 1.0  # objective robust: the friction usage's weight (objectives.py)
    schema: int = SCHEMA_VERSION
    source: str = field(default="", compare=False)

    @property
    def n_fingers(self) -> int:
        return len(self.hand.fingers)
