"""The MuJoCo scene of a stored grasp (``kinegrasp simulate``, docs/simulate.md), built from a
results file alone (the stored problem and URDF text).  With simulate.py the only modules that
import ``mujoco``.

============================  ===============================================================
model (SPEC §1)               scene
============================  ===============================================================
palm pose X_WH                the palm link is a body without joints at X_WH (welded)
hand kinematics               the URDF's links and joints from the palm down to the contact
                              links, converted here (:func:`scene_xml`; MuJoCo's URDF import
                              needs inertias and meshes these hands lack, and drops <mimic>)
mimic coupling                an equality constraint per follower joint
K_q (q^r − q^g) [13]          a position servo per independent joint, kp = K_q, its target
                              ramped from q^t to q^r
contact springs [5-8]         a small sphere on slide joints (normal, tangents) fixed to the
                              contact link, springs k_n, k_t (PC: k_t = 0), SF: a hinge about
                              the normal with k_torsion; it touches the object at s(γ) at q^t
friction cone [10]            a near-rigid sphere–object contact with friction μ (elliptic
                              cone; condim 3, SF 4 with torsional friction ν, planar SF 6:
                              its torsion is about z, a tangent, MuJoCo's rolling friction)
fixed object                  a free body (planar: slide x, slide y, hinge z) of stated density
============================  ===============================================================

The hand's masses do not exist in the model (it is static), so they are chosen for the
simulation alone: every spring gets an inertia that gives it the same natural frequency ω0 (the
object's on its contact springs) and a stiffness-proportional damping (ζ = 1 at ω0), so that the
whole scene settles in a few tens of 1/ω0 and one time step resolves every mode.  None of them
changes an equilibrium; the dt study of docs/simulate.md checks that the settled forces do not
depend on the step either.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import mujoco
import numpy as np

from .errors import SimulationError
from .hand import HandModel
from .model import Kinestatic, build_kinestatic
from .shapes import make_surface
from .specs import ProblemSpec

__all__ = ["Placement", "ReplayProblem", "ReplaySettings", "compile_scene", "fingertip_radii",
           "placement", "scene_xml", "shape_object_geom", "tip_joints"]


@dataclass(frozen=True)
class ReplaySettings:
    """Tuning constants of the replay, each with its reason (measurements: docs/simulate.md)."""

    # Plastic-like household objects; only gravity (--gravity) and the object's inertia depend
    # on it, and the latter only through ω0 below.
    density: float = 1000.0  # [kg/m³]
    # A planar problem's object is a slab of this thickness (times L): its forces are in N, so
    # it has a mass only once it is given one.
    planar_thickness: float = 2.0
    # Fingertip sphere radius (times L): small enough to act as the model's point contact,
    # large enough for a well-conditioned sphere–object collision.
    tip_radius: float = 0.02
    # Time step as a fraction of 1/ω_max (ω_max: the fastest spring–inertia pair, ≥ ω0):
    # 0.08 rad per step, far inside explicit stability (2); halving it changes the settled
    # forces by < 1e-4 (docs/simulate.md).
    step: float = 0.08
    # Damping ratio at ω0 of every spring (stiffness-proportional: c = 2ζ k / ω0).
    zeta: float = 1.0
    # Sphere–object contact and mimic equalities: time constant (times 1/ω_max; ≥ 2 dt, as
    # MuJoCo needs) and impedance.  Their stiffness in series with k_n is then about
    # 1e6 k_n, so the contact's own compliance changes the forces by ~1e-6.
    constraint_time: float = 0.2
    impedance: float = 0.9999
    # Horizons in units of 1/ω0: the squeeze is ramped, then held until settled; each push
    # (and gravity direction) is ramped and held likewise.
    settle_ramp: float = 10.0
    settle_hold: float = 60.0
    push_ramp: float = 10.0
    push_hold: float = 40.0
    # Held: every push leaves the object within these of its settled pose.  Held grasps move
    # < 0.01 L and < 1°, lost ones leave the hand (> 1 L); see docs/simulate.md.
    max_translation: float = 0.2  # [L]
    max_rotation: float = math.radians(15.0)  # [rad]
    # A finger still takes part in the grasp when its settled normal force is at least this
    # fraction of the grasp's mean stored one: a grasp whose fingers stopped pushing (the q^t
    # control) is not the grasp, even if the object rests caged between them.
    min_contact_force: float = 0.01
    # A push is stopped once the object is this many thresholds away (it has left the hand).
    lost_factor: float = 5.0
    # Hand shapes (hand.geometry): a grasp is not held when, at q^t, a shape penetrates the
    # object or another finger's shape deeper than this (times L; a verified grasp keeps them
    # clear to 1e-6 L), or when after the settle the shapes carry more than min_contact_force
    # (times the mean stored normal force): then links, not the fingertips, hold the object.
    max_penetration: float = 1e-3
    # A fingertip shape's radius never shrinks below this fraction of itself (see
    # fingertip_radii): a segment that still catches its link passing through the object.
    min_fingertip_radius: float = 1e-3
    # A contact sphere's replay tip is the fingertip sphere itself (centre and radius), which
    # rolls on the object as a real fingertip does; False puts the small tip sphere at the
    # touched point, fixed on the link (the fastened contact, docs/simulate.md).
    rolling_tips: bool = True
    # Superquadric / rounded cylinder mesh: longitude × latitude vertices.
    mesh_longitudes: int = 256
    mesh_latitudes: int = 128
    # Halve to study the time step (docs/simulate.md); 1 otherwise.
    dt_scale: float = 1.0


# --------------------------------------------------------------------------------------------
# URDF -> MJCF bodies


class _Joint(NamedTuple):
    name: str
    kind: str
    parent: str
    child: str
    xyz: np.ndarray
    R: np.ndarray
    axis: np.ndarray
    lower: float
    upper: float


def _rpy(r: float, p: float, y: float) -> np.ndarray:
    """URDF's fixed-axis roll-pitch-yaw: R = Rz(y) Ry(p) Rx(r)."""
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def _floats(text: str | None, default: str) -> np.ndarray:
    return np.array([float(v) for v in (text or default).split()], dtype=float)


def _urdf_joints(urdf_text: str) -> dict[str, _Joint]:
    """The URDF's joints by child link (the text was already accepted by HandModel)."""
    root = ET.fromstring(urdf_text)
    joints = {}
    for el in root.findall("joint"):
        origin, axis, limit = el.find("origin"), el.find("axis"), el.find("limit")
        xyz = _floats(origin.get("xyz") if origin is not None else None, "0 0 0")
        rpy = _floats(origin.get("rpy") if origin is not None else None, "0 0 0")
        a = _floats(axis.get("xyz") if axis is not None else None, "1 0 0")
        lo = float(limit.get("lower", 0.0)) if limit is not None else 0.0
        hi = float(limit.get("upper", 0.0)) if limit is not None else 0.0
        child = el.find("child").get("link")
        joints[child] = _Joint(el.get("name"), el.get("type"), el.find("parent").get("link"),
                               child, xyz, _rpy(*rpy), a / np.linalg.norm(a), lo, hi)
    return joints


def _quat(R: np.ndarray) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=float).reshape(9))
    return q


def _v(a) -> str:
    return " ".join(f"{float(x):.17g}" for x in np.ravel(a))


# --------------------------------------------------------------------------------------------
# The scene


class _Scales(NamedTuple):
    """Per-problem simulation scales (module docstring)."""

    L: float
    omega0: float  # [rad/s] the object's frequency on its contact springs
    omega_max: float  # [rad/s] the fastest spring-inertia pair
    dt: float  # [s]
    mass: float  # [kg] object
    tip_mass: float  # [kg]


class ReplayProblem:
    """What every grasp of one results file shares: model, hand, object geometry and scales."""

    def __init__(self, spec: ProblemSpec, settings: ReplaySettings):
        self.spec = spec
        self.settings = settings
        self.model: Kinestatic = build_kinestatic(spec)
        self.hand: HandModel = self.model.hand
        self.joints = _urdf_joints(self.hand.urdf_text)
        self.surface = make_surface(spec.object)
        self.L = float(spec.object.size)
        self.mesh_vertices: np.ndarray | None = None  # (V, 3) [m], for objects without a primitive
        self.compiled: dict[float, mujoco.MjModel] = {}  # friction scale -> scene (_Run)
        self.object_geom = self._object_geom()
        self.scales = self._scales()
        # hand.geometry's shapes: collide with the object, and with other fingers' shapes
        # where they can meet (HandModel.shape_pairs; palm-finger pairs are not modelled)
        self.shapes = self.hand.shapes
        geometry = spec.hand.geometry
        self.shape_pairs = (self.hand.shape_pairs(geometry.margin) if self.shapes
                            else np.zeros((0, 2), dtype=int))

    # ---- object
    def _object_geom(self) -> str:
        """The object's geom (and asset), exact where MuJoCo has the primitive."""
        o, s = self.spec.object, self.settings
        a = o.semi_axes
        if o.type == "ellipse":
            # An ellipsoid whose z semi-axis is long: its z = 0 section is the ellipse and its
            # normals there are the ellipse's, exactly, and nothing leaves z = 0.  (A mesh of
            # the elliptic cylinder would replace the curve by a polygon.)
            return (f'<geom name="object" type="ellipsoid" size="{_v([a[0], a[1], 4 * self.L])}"'
                    ' contype="0" conaffinity="0"/>')
        if o.type == "sphere":
            return f'<geom name="object" type="sphere" size="{a[0]!r}" contype="0" conaffinity="0"/>'
        if o.type == "ellipsoid" or (o.type == "superquadric" and tuple(o.exponents) == (1.0, 1.0)):
            return (f'<geom name="object" type="ellipsoid" size="{_v(a)}" contype="0" '
                    'conaffinity="0"/>')
        # superquadric, rounded cylinder: MuJoCo has no primitive; a fine mesh of the surface
        # (convex for exponents <= 2, so its hull is the mesh itself)
        eta = self._even(int(s.mesh_latitudes) + 1, lambda t: np.stack(
            [t, np.zeros_like(t)], axis=1), -math.pi / 2, math.pi / 2)[1:-1]
        om = self._even(int(s.mesh_longitudes) + 1, lambda t: np.stack(
            [np.zeros_like(t), t], axis=1), 0.0, 2 * math.pi)[:-1]
        E, W = np.meshgrid(eta, om, indexing="ij")
        gam = np.stack([E.ravel(), W.ravel()], axis=1)
        pts = np.vstack([self.surface.points(gam),
                         self.surface.points(np.array([[-math.pi / 2, 0.0], [math.pi / 2, 0.0]]))])
        self.mesh_vertices = pts
        return ('<geom name="object" type="mesh" mesh="object_mesh" contype="0" conaffinity="0"/>')

    def _even(self, count: int, gammas: Callable[[np.ndarray], np.ndarray], lo: float,
              hi: float) -> np.ndarray:
        """``count`` parameters from lo to hi spaced evenly in normal turning angle plus arc
        length / L along the curve γ(t): a rounded cylinder's edges (ε1 = 0.1) get as many
        vertices as its flat faces, so every facet's normal is within the same angle of the
        surface's."""
        t = np.linspace(lo, hi, 20001)
        g = gammas(t)
        p, n = self.surface.points(g), self.surface.normals(g)
        step = (np.linalg.norm(np.diff(p, axis=0), axis=1) / self.L
                + np.arccos(np.clip(np.sum(n[1:] * n[:-1], axis=1), -1.0, 1.0)))
        c = np.concatenate([[0.0], np.cumsum(step)])
        return np.interp(np.linspace(0.0, c[-1], count), c, t)

    def _object_asset(self) -> str:
        if self.mesh_vertices is None:
            return ""
        return f'<asset><mesh name="object_mesh" vertex="{_v(self.mesh_vertices)}"/></asset>'

    def _object_body(self, density: float) -> str:
        if self.spec.planar:
            a, b = self.spec.object.semi_axes[:2]
            mass = density * math.pi * a * b * self.settings.planar_thickness * self.L
            T = self.settings.planar_thickness * self.L
            inertia = [mass * (b * b / 4 + T * T / 12), mass * (a * a / 4 + T * T / 12),
                       mass * (a * a + b * b) / 4]
            # (the explicit inertial overrides the long ellipsoid's own volume)
            return (f'<body name="object"><inertial pos="0 0 0" mass="{mass!r}" '
                    f'diaginertia="{_v(inertia)}"/>'
                    '<joint name="object_x" type="slide" axis="1 0 0"/>'
                    '<joint name="object_y" type="slide" axis="0 1 0"/>'
                    '<joint name="object_rz" type="hinge" axis="0 0 1"/>'
                    f'{self.object_geom}</body>')
        geom = self.object_geom.replace("/>", f' density="{density!r}"/>')
        return f'<body name="object"><freejoint name="object_free"/>{geom}</body>'

    def _scales(self) -> _Scales:
        s = self.settings
        xml = (f'<mujoco>{self._object_asset()}<worldbody>{self._object_body(s.density)}'
               '</worldbody></mujoco>')
        m = compile_scene(xml, "the object")
        b = m.body("object").id
        mass = float(m.body_mass[b])
        inertia = float(np.min(m.body_inertia[b]))
        k = self.model.k_contact
        n = self.model.n
        k_max = max(k[0], k[1])
        omega0 = math.sqrt(n * k[0] / mass)
        # rotation: contacts at most L from the centre, every spring at most k_max
        omega_rot = math.sqrt(n * k_max * self.L ** 2 / inertia)
        omega_max = max(omega0, omega_rot)
        dt = s.step * s.dt_scale / omega_max
        return _Scales(self.L, omega0, omega_max, dt, mass, k[0] / omega0 ** 2)


def compile_scene(xml: str, what: str) -> mujoco.MjModel:
    try:
        return mujoco.MjModel.from_xml_string(xml)
    except ValueError as exc:  # a scene this module built and MuJoCo refused: a bug
        raise RuntimeError(f"MuJoCo could not compile the scene of {what}: {exc}") from exc


def _tangents(m: np.ndarray, planar: bool) -> list[np.ndarray]:
    if planar:
        return [np.array([-m[1], m[0], 0.0])]
    a = np.array([1.0, 0.0, 0.0]) if abs(m[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    t1 = np.cross(m, a)
    t1 /= np.linalg.norm(t1)
    return [t1, np.cross(m, t1)]


class Placement(NamedTuple):
    """What differs between the scenes of one problem's grasps.

    palm_pos: shape (3,) [m], palm_quat: shape (4,), the palm body (X_WH).
    tip_centres: shape (n, 3) [m], each fingertip sphere's centre in its link frame at rest.
    tip_axes: shape (n, h, 3), its slide axes (normal, tangents) in the link frame, then the
        twist hinge's axis for SF.
    """

    palm_pos: np.ndarray
    palm_quat: np.ndarray
    tip_centres: np.ndarray
    tip_axes: np.ndarray


def tip_radii(problem: ReplayProblem) -> np.ndarray:
    """Each replay fingertip sphere's radius [m], shape (n,): ReplaySettings.tip_radius × L,
    or with ``rolling_tips`` a contact sphere's own radius."""
    hand = problem.hand
    small = np.full(hand.n_fingers, problem.settings.tip_radius * problem.L)
    if not problem.settings.rolling_tips:
        return small
    return np.where(hand.contact_radius > 0, hand.contact_radius, small)


def placement(problem: ReplayProblem, X_WH: np.ndarray, q_touch: np.ndarray,
               contact_normals: np.ndarray) -> Placement:
    """Each sphere touches the object at s(γ_c) at q^t: its centre is r outside, along −m(γ_c)."""
    hand, spec = problem.hand, problem.spec
    radii = tip_radii(problem)
    kin = hand.kinematics(np.asarray(q_touch, dtype=float), chains=False)
    R_WH = X_WH[:3, :3]
    centres, axes = [], []
    for c in range(hand.n_fingers):
        r = radii[c]
        R_WL = R_WH @ kin.R_HL[c]
        m_W = np.asarray(contact_normals[c], dtype=float)
        m_L = R_WL.T @ m_W
        # (a contact sphere: its touched point c + ρ m, a link-fixed site, or with rolling
        # tips (r = ρ) its centre; docs/simulate.md)
        centres.append(hand.contact_points_local[c] + (hand.contact_radius[c] - r) * m_L)
        a = [m_L] + [R_WL.T @ t for t in _tangents(m_W, spec.planar)]
        if problem.model.torsion:
            a.append(R_WL.T @ np.array([0.0, 0.0, 1.0]) if spec.planar else m_L)
        axes.append(a)
    return Placement(X_WH[:3, 3].copy(), _quat(R_WH), np.array(centres), np.array(axes))


def tip_joints(problem: ReplayProblem, c: int) -> list[str]:
    """Names of fingertip c's joints, in Placement.tip_axes order."""
    n_slides = 2 if problem.spec.planar else 3
    return ([f"tip{c}_slide{i}" for i in range(n_slides)]
            + ([f"tip{c}_twist"] if problem.model.torsion else []))


def scene_xml(problem: ReplayProblem, X_WH: np.ndarray, q_touch: np.ndarray,
              contact_normals: np.ndarray, friction_scale: float = 1.0) -> str:
    """The MJCF of one grasp.

    X_WH: shape (4, 4), palm pose.  q_touch: shape (m,).  contact_normals: shape (n, 3), the
    inward normals m(γ_c) at the contacts, world (= object frame).
    """
    P, s, sc = problem, problem.settings, problem.scales
    place = placement(problem, X_WH, q_touch, contact_normals)
    children = _chain_tree(P)
    tips: dict[str, list[int]] = {}
    for c, link in enumerate(P.hand.finger_links):
        tips.setdefault(link, []).append(c)
    bodies = [_link_body(P, place, j, children, tips)
              for j in children.get(P.spec.hand.palm_link, [])]
    # (a contact on the palm link itself is not a finger: HandModel refuses it)
    return (
        '<mujoco model="kinegrasp-replay">'
        '<compiler angle="radian" autolimits="true"/>'
        f'<option timestep="{sc.dt!r}" integrator="implicitfast" cone="elliptic" '
        'solver="Newton" iterations="200" tolerance="1e-12" ls_iterations="50" '
        f'gravity="0 0 0" ccd_tolerance="{1e-10 * sc.L!r}" '
        'ccd_iterations="500"/>'
        f'{P._object_asset()}'
        f'<worldbody><body name="palm" pos="{_v(place.palm_pos)}" quat="{_v(place.palm_quat)}">'
        f'{_shape_geoms(P, P.spec.hand.palm_link)}'
        f'{"".join(bodies)}</body>{P._object_body(s.density)}</worldbody>'
        + _constraints_xml(P, friction_scale)
        + '</mujoco>'
    )


def _chain_tree(P: ReplayProblem) -> dict[str, list[_Joint]]:
    """The links to build, every link on a path palm -> contact link: parent link -> the
    joints to its kept children."""
    hand, spec = P.hand, P.spec
    keep = set()
    for link in hand.finger_links:
        cur = link
        while cur != spec.hand.palm_link:
            keep.add(cur)
            cur = P.joints[cur].parent
    built = {P.joints[link].name for link in keep}
    for name, lead, _, _ in hand.mimic:
        if name in built and hand.joint_names[lead] not in built:
            raise SimulationError(
                f"{spec.hand.urdf}: joint '{name}': expected the joint it mimics to be on a "
                f"finger chain, got '{hand.joint_names[lead]}' on none (the replay builds the "
                "chains only)")
    children: dict[str, list[_Joint]] = {}
    for j in P.joints.values():
        if j.child in keep:
            children.setdefault(j.parent, []).append(j)
    return children


def _link_body(P: ReplayProblem, place: Placement, j: _Joint,
               children: dict[str, list[_Joint]], tips: dict[str, list[int]]) -> str:
    """The body of joint j's child link, its joint (armature and damping for ω0), its
    fingertip spheres and, recursively, its children."""
    s, sc, hand = P.settings, P.scales, P.hand
    damp = 2.0 * s.zeta / sc.omega0  # c = damp · k
    link_mass = 0.01 * sc.tip_mass
    parts = [f'<body name="{j.child}" pos="{_v(j.xyz)}" quat="{_v(_quat(j.R))}">',
             f'<inertial pos="0 0 0" mass="{link_mass!r}" '
             f'diaginertia="{_v([link_mass * (0.1 * sc.L) ** 2] * 3)}"/>']
    if j.kind in ("revolute", "continuous", "prismatic"):
        follower = {f[0]: f for f in hand.mimic}
        lead = follower[j.name][1] if j.name in follower else hand.joint_names.index(j.name)
        K = float(P.model.stiffness[lead])
        mult = follower[j.name][2] if j.name in follower else 1.0
        arm = K / sc.omega0 ** 2 * max(1.0, mult * mult)
        kind = "slide" if j.kind == "prismatic" else "hinge"
        limits = (f' limited="true" range="{j.lower!r} {j.upper!r}"'
                  if j.kind != "continuous" and j.upper > j.lower else ' limited="false"')
        parts.append(f'<joint name="{j.name}" type="{kind}" axis="{_v(j.axis)}"{limits} '
                     f'damping="{damp * K!r}" armature="{arm!r}"/>')
    parts.append(_shape_geoms(P, j.child))
    for c in tips.get(j.child, []):
        parts.append(_tip_body(P, place, c))
    for k in children.get(j.child, []):
        parts.append(_link_body(P, place, k, children, tips))
    parts.append("</body>")
    return "".join(parts)


def _shape_geoms(P: ReplayProblem, link: str) -> str:
    """The geoms of ``link``'s collision shapes (hand.geometry), in its body's frame, which
    is the URDF link frame: ``shape<i>`` (i the shape's index in HandModel.shapes), a capsule
    from a to b or a sphere at a.  A fingertip shape has a twin ``shape<i>_object`` for the
    object pair, whose radius each grasp shrinks (:func:`fingertip_radii`)."""
    out = []
    for i, sh in enumerate(P.shapes):
        if sh.link != link:
            continue
        where = (f'type="sphere" pos="{_v(sh.a)}"' if sh.kind == "sphere"
                 or np.allclose(sh.a, sh.b) else f'type="capsule" fromto="{_v(sh.a)} {_v(sh.b)}"')
        for name in [f"shape{i}"] + ([f"shape{i}_object"] if sh.fingertip else []):
            out.append(f'<geom name="{name}" {where} size="{sh.radius!r}" contype="0" '
                       'conaffinity="0" group="3"/>')
    return "".join(out)


def shape_object_geom(P: ReplayProblem, i: int) -> str:
    """The geom of shape i that collides with the object."""
    return f"shape{i}_object" if P.shapes[i].fingertip else f"shape{i}"


def fingertip_radii(P: ReplayProblem, contact_normals: np.ndarray, contact_points: np.ndarray,
                    fingertips_grasp: np.ndarray | None = None) -> dict[int, float]:
    """Shape index -> the radius of its object twin, for every fingertip shape: its radius
    less what the model lets it sink into the object (docs/volumes.md, the verifier's
    allowance): FINGERTIP_ALLOWANCE r at q^t (``fingertips_grasp`` None), plus at q^g the
    contact spring's deflection along the inward normal, m_c · (x^g_c − x^t_c).
    contact_normals, contact_points (x^t_c = s(γ_c)), fingertips_grasp (x^g_c): shape (n, 3),
    object frame [m]."""
    from .hand import FINGERTIP_ALLOWANCE

    out = {}
    for i, sh in enumerate(P.shapes):
        if sh.fingertip:
            c = sh.finger
            sink = 0.0 if fingertips_grasp is None else max(0.0, float(np.dot(
                contact_normals[c], fingertips_grasp[c] - contact_points[c])))
            out[i] = max(sh.radius - FINGERTIP_ALLOWANCE * sh.radius - sink,
                         P.settings.min_fingertip_radius * sh.radius)
    return out


def _tip_body(P: ReplayProblem, place: Placement, c: int) -> str:
    """Fingertip c's sphere on its spring joints: slides along the normal and tangents
    (k_n, k_t; PC: k_t = 0, the tangents slide freely), SF: a twist hinge (k_torsion)."""
    s, sc, model = P.settings, P.scales, P.model
    damp = 2.0 * s.zeta / sc.omega0
    r = float(tip_radii(P)[c])
    k_n, k_t, k_tor = model.k_contact
    if model.contact_model == "PC":
        k_t = 0.0  # the tangents slide freely: no tangential spring in the model
    axes = place.tip_axes[c]
    ks = [k_n] + [k_t] * (len(axes) - 1 - int(model.torsion))
    names = tip_joints(P, c)
    joints = "".join(
        f'<joint name="{name}" type="slide" axis="{_v(a)}" stiffness="{k!r}" '
        f'damping="{damp * max(k, k_n)!r}" armature="0"/>'
        for name, a, k in zip(names, axes, ks))
    if model.torsion:
        joints += (f'<joint name="{names[-1]}" type="hinge" axis="{_v(axes[-1])}" '
                   f'stiffness="{k_tor!r}" damping="{damp * k_tor!r}" '
                   f'armature="{k_tor / sc.omega0 ** 2!r}"/>')
    tip_inertia = _v([sc.tip_mass * r * r] * 3)
    return (f'<body name="tip{c}" pos="{_v(place.tip_centres[c])}">'
            f'<inertial pos="0 0 0" mass="{sc.tip_mass!r}" diaginertia="{tip_inertia}"/>'
            f'{joints}<geom name="tip{c}" type="sphere" size="{r!r}" contype="0" '
            'conaffinity="0"/></body>')


def _constraints_xml(P: ReplayProblem, friction_scale: float) -> str:
    """The contact pairs (each fingertip sphere with the object, friction μ), the mimic
    equalities and the servos."""
    s, sc, model, hand, spec = P.settings, P.scales, P.model, P.hand, P.spec
    mu = model.mu * friction_scale
    nu = model.nu * friction_scale
    # SF: spatial, torsional friction about the normal (condim 4); planar, the model's torsion
    # is about z, a tangent of the contact: MuJoCo's rolling friction (condim 6)
    condim = (6 if spec.planar else 4) if model.torsion else 3
    solref = f'{s.constraint_time / sc.omega_max!r} 1'
    solimp = f'{s.impedance!r} {s.impedance!r} 0.001 0.5 2'
    fr = f"{mu!r} {mu!r} 0 {nu!r} {nu!r}" if spec.planar else f"{mu!r} {mu!r} {nu!r} 0 0"
    geom_pairs = [(f"tip{c}", "object", condim) for c in range(model.n)]
    # the hand's shapes: with the object and with other fingers' shapes (condim 3: friction,
    # no torsion; a link that meets something is not the modelled contact)
    geom_pairs += [(shape_object_geom(P, i), "object", 3) for i in range(len(P.shapes))]
    geom_pairs += [(f"shape{i}", f"shape{j}", 3) for i, j in P.shape_pairs]
    fr3 = f"{mu!r} {mu!r} 0 0 0"
    pairs = "".join(f'<pair geom1="{g1}" geom2="{g2}" condim="{dim}" '
                    f'friction="{fr if g1.startswith("tip") else fr3}" '
                    f'solref="{solref}" solimp="{solimp}" margin="0" gap="0"/>'
                    for g1, g2, dim in geom_pairs)
    equalities = "".join(
        f'<joint joint1="{name}" joint2="{hand.joint_names[lead]}" '
        f'polycoef="{off!r} {mult!r} 0 0 0" solref="{solref}" solimp="{solimp}"/>'
        for name, lead, mult, off in hand.mimic)
    actuators = "".join(f'<position name="servo_{name}" joint="{name}" '
                        f'kp="{float(model.stiffness[j])!r}"/>'
                        for j, name in enumerate(hand.joint_names))
    return (f'<contact>{pairs}</contact>'
            + (f'<equality>{equalities}</equality>' if equalities else '')
            + f'<actuator>{actuators}</actuator>')
