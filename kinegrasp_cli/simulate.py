"""Physics replay of stored grasps in MuJoCo (SPEC §7, "Physics replay").  The only module
that imports ``mujoco`` (optional: ``pip install 'kinegrasp_cli[sim]'``).

What a grasp promises: command q^r to position servos of stiffness K_q from the touching
configuration q^t, and the object is held with the stored contact forces.  This module builds,
from a results file alone (the stored problem and URDF text), a MuJoCo scene that realises the
model of SPEC §1 with as little of its own as possible, and checks the promise:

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

One scene is compiled per problem; the grasps differ only in where the palm and the fingertip
spheres sit (:class:`_Placement`), which are set in the compiled model before each replay.
Objects: MuJoCo's sphere and ellipsoid where exact; a planar ellipse is an ellipsoid with a long
z axis (exact in z = 0, where everything stays); superquadrics and rounded cylinders are fine
convex meshes of the surface.
"""

from __future__ import annotations

import math
import time
import xml.etree.ElementTree as ET
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import mujoco
import numpy as np

from .errors import SimulationError
from .geometry import so3_log
from .hand import HandModel
from .model import Kinestatic, build_kinestatic
from .shapes import make_surface
from .specs import GRAVITY, ProblemSpec
from .store import Results

__all__ = [
    "COMMANDS",
    "GraspReplay",
    "ReplayParams",
    "ReplaySettings",
    "Simulation",
    "format_simulation",
    "scene_xml",
    "simulate_results",
]

COMMANDS = ("reference", "touch", "mirrored")
"""What the servos are commanded to: q^r (the grasp), or the two controls that must fail:
q^t (no squeeze) and q^r mirrored about q^g (2 q^g − q^r, the fingers pull away)."""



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
    # Superquadric / rounded cylinder mesh: longitude × latitude vertices.
    mesh_longitudes: int = 256
    mesh_latitudes: int = 128
    # Halve to study the time step (docs/simulate.md); 1 otherwise.
    dt_scale: float = 1.0


@dataclass(frozen=True)
class ReplayParams:
    """What the user chooses (the ``kinegrasp simulate`` options).

    push: BETA, each push's magnitude as a fraction of the grasp's mean stored normal force
        (planar: the torque push is BETA · mean f_n · L).
    gravity: also load the object with its weight in 6 directions (planar: 4, in the plane).
    friction_scale: μ (and ν) of the replay over the problem's.
    command: one of COMMANDS.
    """

    push: float = 0.5
    gravity: bool = False
    friction_scale: float = 1.0
    command: str = "reference"


class GraspReplay(NamedTuple):
    """The replay of one stored grasp.

    rank: its row in /solutions.  held: every finger still pushes after the settle
    (``contacts`` = n), and the settle and every push (and gravity load) left the object within
    the thresholds.  contacts: the fingers that push after the settle.  stable: no NaN or divergence in the simulation.
    drift_translation [L], drift_rotation [rad]: the settled object pose (the object starts at
    the origin; the model has it fixed there).  joint_error [rad or m]: max |q − q^g| settled.
    force_error: max_c |f_c − f_c^stored| / max_c |f_c^stored| settled (object frame).
    contact_forces: shape (n, 3) [N], settled force of each finger on the object, object frame.
    q_settled: shape (m,) [rad or m], the settled joint configuration (``show --simulated``
    draws it).  object_pose: shape (4, 4), the settled object pose X_WO (translation [m]).
    push_translation [L], push_rotation [rad]: shape (P,), the object's displacement from its
    settled pose at the end of each push; gravity_*: shape (G,) likewise (empty without
    --gravity).  wall_time [s].
    """

    rank: int
    held: bool
    stable: bool
    contacts: int
    drift_translation: float
    drift_rotation: float
    joint_error: float
    force_error: float
    contact_forces: np.ndarray
    q_settled: np.ndarray
    object_pose: np.ndarray
    push_translation: np.ndarray
    push_rotation: np.ndarray
    gravity_translation: np.ndarray
    gravity_rotation: np.ndarray
    wall_time: float


class Simulation(NamedTuple):
    """Replays of a results file's grasps and the parameters they used (stored as attrs)."""

    grasps: tuple[GraspReplay, ...]
    push_directions: tuple[str, ...]
    gravity_directions: tuple[str, ...]
    params: dict
    n_fingers: int

    def arrays(self) -> dict[str, np.ndarray]:
        """The /simulation datasets (SPEC §7): one row per replayed grasp."""
        g = self.grasps
        P, G = len(self.push_directions), len(self.gravity_directions)
        n = self.n_fingers
        col = lambda name, dtype=float: np.array([getattr(r, name) for r in g], dtype=dtype)  # noqa: E731
        return {
            "rank": col("rank", np.int64),
            "held": col("held", bool),
            "stable": col("stable", bool),
            "contacts": col("contacts", np.int64),
            "drift_translation": col("drift_translation"),
            "drift_rotation": col("drift_rotation"),
            "joint_error": col("joint_error"),
            "force_error": col("force_error"),
            "contact_forces": np.array([r.contact_forces for r in g]).reshape(len(g), n, 3),
            "q_settled": np.array([r.q_settled for r in g], dtype=float).reshape(len(g), -1),
            "object_pose": np.array([r.object_pose for r in g]).reshape(len(g), 4, 4),
            "push_translation": np.array([r.push_translation for r in g]).reshape(len(g), P),
            "push_rotation": np.array([r.push_rotation for r in g]).reshape(len(g), P),
            "gravity_translation": np.array([r.gravity_translation for r in g]).reshape(len(g), G),
            "gravity_rotation": np.array([r.gravity_rotation for r in g]).reshape(len(g), G),
            "wall_time": col("wall_time"),
            "push_directions": np.array(self.push_directions, dtype=object),
            "gravity_directions": np.array(self.gravity_directions, dtype=object),
        }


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


class _Problem:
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
        m = _compile(xml, "the object")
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


def _compile(xml: str, what: str) -> mujoco.MjModel:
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


class _Placement(NamedTuple):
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


def _placement(problem: _Problem, X_WH: np.ndarray, q_touch: np.ndarray,
               contact_normals: np.ndarray) -> _Placement:
    """Each sphere touches the object at s(γ_c) at q^t: its centre is r outside, along −m(γ_c)."""
    hand, spec = problem.hand, problem.spec
    r = problem.settings.tip_radius * problem.L
    kin = hand.kinematics(np.asarray(q_touch, dtype=float), chains=False)
    R_WH = X_WH[:3, :3]
    centres, axes = [], []
    for c in range(hand.n_fingers):
        R_WL = R_WH @ kin.R_HL[c]
        m_W = np.asarray(contact_normals[c], dtype=float)
        m_L = R_WL.T @ m_W
        # (a contact sphere: its touched point c + ρ m, a link-fixed site, docs/simulate.md)
        centres.append(hand.contact_points_local[c] + (hand.contact_radius[c] - r) * m_L)
        a = [m_L] + [R_WL.T @ t for t in _tangents(m_W, spec.planar)]
        if problem.model.torsion:
            a.append(R_WL.T @ np.array([0.0, 0.0, 1.0]) if spec.planar else m_L)
        axes.append(a)
    return _Placement(X_WH[:3, 3].copy(), _quat(R_WH), np.array(centres), np.array(axes))


def _tip_joints(problem: _Problem, c: int) -> list[str]:
    """Names of fingertip c's joints, in _Placement.tip_axes order."""
    n_slides = 2 if problem.spec.planar else 3
    return ([f"tip{c}_slide{i}" for i in range(n_slides)]
            + ([f"tip{c}_twist"] if problem.model.torsion else []))


def scene_xml(problem: _Problem, X_WH: np.ndarray, q_touch: np.ndarray,
              contact_normals: np.ndarray, friction_scale: float = 1.0) -> str:
    """The MJCF of one grasp.

    X_WH: shape (4, 4), palm pose.  q_touch: shape (m,).  contact_normals: shape (n, 3), the
    inward normals m(γ_c) at the contacts, world (= object frame).
    """
    P, s, sc = problem, problem.settings, problem.scales
    hand, model, spec = P.hand, P.model, P.spec
    stiffness = model.stiffness
    w0 = sc.omega0
    damp = 2.0 * s.zeta / w0  # c = damp · k
    r = s.tip_radius * sc.L
    place = _placement(problem, X_WH, q_touch, contact_normals)
    index = {name: j for j, name in enumerate(hand.joint_names)}
    follower = {f[0]: f for f in hand.mimic}
    tips: dict[str, list[int]] = {}
    for c, link in enumerate(hand.finger_links):
        tips.setdefault(link, []).append(c)

    # The links to build: every link on a path palm -> contact link.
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
    link_mass = 0.01 * sc.tip_mass
    link_inertial = (f'<inertial pos="0 0 0" mass="{link_mass!r}" '
                     f'diaginertia="{_v([link_mass * (0.1 * sc.L) ** 2] * 3)}"/>')
    k_n, k_t, k_tor = model.k_contact
    if model.contact_model == "PC":
        k_t = 0.0  # the tangents slide freely: no tangential spring in the model
    mu = model.mu * friction_scale
    nu = model.nu * friction_scale
    # SF: spatial, torsional friction about the normal (condim 4); planar, the model's torsion
    # is about z, a tangent of the contact: MuJoCo's rolling friction (condim 6)
    condim = (6 if spec.planar else 4) if model.torsion else 3
    tip_mass = sc.tip_mass
    tip_inertia = _v([tip_mass * r * r] * 3)

    def tip_body(c: int) -> str:
        axes = place.tip_axes[c]
        ks = [k_n] + [k_t] * (len(axes) - 1 - int(model.torsion))
        names = _tip_joints(problem, c)
        joints = "".join(
            f'<joint name="{name}" type="slide" axis="{_v(a)}" stiffness="{k!r}" '
            f'damping="{damp * max(k, k_n)!r}" armature="0"/>'
            for name, a, k in zip(names, axes, ks))
        if model.torsion:
            joints += (f'<joint name="{names[-1]}" type="hinge" axis="{_v(axes[-1])}" '
                       f'stiffness="{k_tor!r}" damping="{damp * k_tor!r}" '
                       f'armature="{k_tor / w0 ** 2!r}"/>')
        return (f'<body name="tip{c}" pos="{_v(place.tip_centres[c])}">'
                f'<inertial pos="0 0 0" mass="{tip_mass!r}" diaginertia="{tip_inertia}"/>'
                f'{joints}<geom name="tip{c}" type="sphere" size="{r!r}" contype="0" '
                'conaffinity="0"/></body>')

    def body(j: _Joint) -> str:
        parts = [f'<body name="{j.child}" pos="{_v(j.xyz)}" quat="{_v(_quat(j.R))}">',
                 link_inertial]
        if j.kind in ("revolute", "continuous", "prismatic"):
            lead = follower[j.name][1] if j.name in follower else index[j.name]
            K = float(stiffness[lead])
            mult = follower[j.name][2] if j.name in follower else 1.0
            arm = K / w0 ** 2 * max(1.0, mult * mult)
            kind = "slide" if j.kind == "prismatic" else "hinge"
            limits = (f' limited="true" range="{j.lower!r} {j.upper!r}"'
                      if j.kind != "continuous" and j.upper > j.lower else ' limited="false"')
            parts.append(f'<joint name="{j.name}" type="{kind}" axis="{_v(j.axis)}"{limits} '
                         f'damping="{damp * K!r}" armature="{arm!r}"/>')
        for c in tips.get(j.child, []):
            parts.append(tip_body(c))
        for k in children.get(j.child, []):
            parts.append(body(k))
        parts.append("</body>")
        return "".join(parts)

    palm = "".join(body(j) for j in children.get(spec.hand.palm_link, []))
    # (a contact on the palm link itself is not a finger: HandModel refuses it)
    solref = f'{s.constraint_time / sc.omega_max!r} 1'
    solimp = f'{s.impedance!r} {s.impedance!r} 0.001 0.5 2'
    fr = f"{mu!r} {mu!r} 0 {nu!r} {nu!r}" if spec.planar else f"{mu!r} {mu!r} {nu!r} 0 0"
    pairs = "".join(f'<pair geom1="tip{c}" geom2="object" condim="{condim}" friction="{fr}" '
                    f'solref="{solref}" solimp="{solimp}" margin="0" gap="0"/>'
                    for c in range(model.n))
    equalities = "".join(
        f'<joint joint1="{name}" joint2="{hand.joint_names[lead]}" '
        f'polycoef="{off!r} {mult!r} 0 0 0" solref="{solref}" solimp="{solimp}"/>'
        for name, lead, mult, off in hand.mimic)
    actuators = "".join(f'<position name="servo_{name}" joint="{name}" kp="{float(stiffness[j])!r}"/>'
                        for j, name in enumerate(hand.joint_names))
    return (
        '<mujoco model="kinegrasp-replay">'
        '<compiler angle="radian" autolimits="true"/>'
        f'<option timestep="{sc.dt!r}" integrator="implicitfast" cone="elliptic" '
        'solver="Newton" iterations="200" tolerance="1e-12" ls_iterations="50" '
        f'gravity="0 0 0" ccd_tolerance="{1e-10 * sc.L!r}" '
        'ccd_iterations="500"/>'
        f'{P._object_asset()}'
        f'<worldbody><body name="palm" pos="{_v(place.palm_pos)}" quat="{_v(place.palm_quat)}">'
        f'{palm}</body>{P._object_body(s.density)}</worldbody>'
        f'<contact>{pairs}</contact>'
        + (f'<equality>{equalities}</equality>' if equalities else '')
        + f'<actuator>{actuators}</actuator></mujoco>'
    )


# --------------------------------------------------------------------------------------------
# Running one grasp


class _Run:
    """One compiled grasp scene and its handles."""

    def __init__(self, problem: _Problem, sol: dict, k: int, params: ReplayParams):
        self.P = problem
        hand = problem.hand
        X = np.asarray(sol["palm_pose"][k], dtype=float)
        self.q_t = np.asarray(sol["q_touch"][k], dtype=float)
        self.q_g = np.asarray(sol["q_grasp"][k], dtype=float)
        q_r = np.asarray(sol["q_ref"][k], dtype=float)
        self.target = {"reference": q_r, "touch": self.q_t, "mirrored": 2 * self.q_g - q_r}[
            params.command]
        self.forces_stored = np.asarray(sol["contact_wrenches"][k][:, :3], dtype=float)
        normals = np.asarray(sol["contact_normals"][k], dtype=float)
        # One compiled scene per problem (and friction): the grasps differ only in the
        # placements, set here, and the constants that depend on them (mj_setConst).  A
        # mesh object's hull then is computed once, not once per grasp.
        m = problem.compiled.get(params.friction_scale)
        if m is None:
            m = _compile(scene_xml(problem, X, self.q_t, normals, params.friction_scale),
                         f"solution {k}")
            problem.compiled[params.friction_scale] = m
        place = _placement(problem, X, self.q_t, normals)
        m.body_pos[m.body("palm").id] = place.palm_pos
        m.body_quat[m.body("palm").id] = place.palm_quat
        for c in range(hand.n_fingers):
            m.body_pos[m.body(f"tip{c}").id] = place.tip_centres[c]
            for name, axis in zip(_tip_joints(problem, c), place.tip_axes[c]):
                m.jnt_axis[m.joint(name).id] = axis
        self.m = m
        self.d = mujoco.MjData(m)
        mujoco.mj_setConst(m, self.d)
        self.obj = m.body("object").id
        self.tip_geoms = np.array([m.geom(f"tip{c}").id for c in range(hand.n_fingers)])
        self.obj_geom = m.geom("object").id
        self.qadr = np.array([m.jnt_qposadr[m.joint(n).id] for n in hand.joint_names])
        d = self.d
        theta = hand.full_configuration(self.q_t)
        for name, value in theta.items():
            d.qpos[m.jnt_qposadr[m.joint(name).id]] = value
        mujoco.mj_forward(m, d)
        self._check_touch(np.asarray(sol["contact_points"][k], dtype=float), k)

    def _check_touch(self, s: np.ndarray, k: int) -> None:
        """At q^t each sphere touches the object at the stored s(γ) (to the stored problem's
        tolerance, which bounds the verified reach error): else the file's solution row does
        not belong to its problem."""
        m, d = self.m, self.d
        r = float(m.geom_size[self.tip_geoms[0], 0])
        gap = np.abs(np.linalg.norm(d.geom_xpos[self.tip_geoms] - s, axis=1) - r)
        tol = 10.0 * max(self.P.spec.solver.tolerance, 1e-6) * self.P.L
        if np.max(gap) > tol:
            c = int(np.argmax(gap))
            raise SimulationError(
                f"/solutions row {k}: expected finger '{self.P.hand.finger_names[c]}' to touch "
                f"the stored contact point at q_touch (within {tol:.2g} m), got "
                f"{np.max(gap):.3g} m from it: the row does not match the stored problem")

    # ---- measurements
    def pose(self) -> tuple[np.ndarray, np.ndarray]:
        return self.d.xpos[self.obj].copy(), self.d.xmat[self.obj].reshape(3, 3).copy()

    def contact_forces(self) -> np.ndarray:
        """Shape (n, 3) [N]: each finger's force on the object, object frame."""
        m, d = self.m, self.d
        f = np.zeros((len(self.tip_geoms), 3))
        out = np.zeros(6)
        which = {int(g): c for c, g in enumerate(self.tip_geoms)}
        for i in range(d.ncon):
            con = d.contact[i]
            g1, g2 = int(con.geom[0]), int(con.geom[1])
            if self.obj_geom not in (g1, g2):
                continue
            c = which.get(g1 if g2 == self.obj_geom else g2)
            if c is None:
                continue
            mujoco.mj_contactForce(m, d, i, out)
            # the contact frame's rows are (normal, tangents), the normal from geom1 to geom2;
            # the force is geom1's on geom2
            fw = con.frame.reshape(3, 3).T @ out[:3]
            f[c] += fw if g2 == self.obj_geom else -fw
        R = d.xmat[self.obj].reshape(3, 3)
        return f @ R  # world -> object frame: R^T f per row

    def stable(self) -> bool:
        bad = self.d.warning[mujoco.mjtWarning.mjWARN_BADQACC].number
        return bad == 0 and bool(np.all(np.isfinite(self.d.qpos)))

    # ---- phases
    def steps(self, duration: float) -> int:
        return max(1, int(round(duration / self.m.opt.timestep)))

    def settle(self) -> None:
        s, w0 = self.P.settings, self.P.scales.omega0
        n_ramp = self.steps(s.settle_ramp / w0)
        d, m = self.d, self.m
        for i in range(n_ramp):
            a = 0.5 - 0.5 * math.cos(math.pi * (i + 1) / n_ramp)
            d.ctrl[:] = (1 - a) * self.q_t + a * self.target
            mujoco.mj_step(m, d)
        d.ctrl[:] = self.target
        mujoco.mj_step(m, d, nstep=self.steps(s.settle_hold / w0))

    def load(self, wrench: np.ndarray, start: mujoco.MjData, p0: np.ndarray,
             R0: np.ndarray) -> tuple[float, float]:
        """From ``start``, ramp the object wrench (world, at its centre) and hold it; the
        object's displacement from (p0, R0): (translation [L], rotation [rad])."""
        s, w0, L = self.P.settings, self.P.scales.omega0, self.P.L
        m, d = self.m, self.d
        mujoco.mj_copyData(d, m, start)
        n_ramp, n_hold = self.steps(s.push_ramp / w0), self.steps(s.push_hold / w0)
        lost_t, lost_r = s.lost_factor * s.max_translation, s.lost_factor * s.max_rotation
        chunk = max(1, n_hold // 20)

        def displacement() -> tuple[float, float]:
            p, R = self.pose()
            return (float(np.linalg.norm(p - p0)) / L, float(np.linalg.norm(so3_log(R0.T @ R))))

        for i in range(n_ramp):
            d.xfrc_applied[self.obj] = wrench * (0.5 - 0.5 * math.cos(math.pi * (i + 1) / n_ramp))
            mujoco.mj_step(m, d)
        d.xfrc_applied[self.obj] = wrench
        done = 0
        while done < n_hold:
            mujoco.mj_step(m, d, nstep=min(chunk, n_hold - done))
            done += chunk
            t, rot = displacement()
            if not self.stable() or t > lost_t or rot > lost_r:
                break
        if not self.stable():
            return math.inf, math.inf
        return displacement()


def _directions(planar: bool) -> tuple[list[str], list[np.ndarray]]:
    """Push directions and their unit wrenches (force; planar: torque about z for 'rz')."""
    names, wrenches = [], []
    axes = ("x", "y", "rz") if planar else ("x", "y", "z")
    for i, ax in enumerate(axes):
        for sign in (1, -1):
            w = np.zeros(6)
            w[5 if ax == "rz" else i] = sign
            names.append(("+" if sign > 0 else "-") + ax)
            wrenches.append(w)
    return names, wrenches


def _gravity_directions(planar: bool) -> tuple[list[str], list[np.ndarray]]:
    names, forces = [], []
    for i, ax in enumerate("xy" if planar else "xyz"):
        for sign in (1, -1):
            w = np.zeros(6)
            w[i] = sign
            names.append(("+" if sign > 0 else "-") + ax)
            forces.append(w)
    return names, forces


def _pose(p: np.ndarray, R: np.ndarray) -> np.ndarray:
    X = np.eye(4)
    X[:3, :3], X[:3, 3] = R, p
    return X


def replay_grasp(problem: _Problem, sol: dict, k: int, params: ReplayParams) -> GraspReplay:
    """Settle, measure, push: one stored grasp (row k of /solutions)."""
    t0 = time.perf_counter()
    s, L = problem.settings, problem.L
    run = _Run(problem, sol, k, params)
    run.settle()
    push_names, push_w = _directions(problem.spec.planar)
    grav_names, grav_w = _gravity_directions(problem.spec.planar) if params.gravity else ([], [])
    P, G = len(push_names), len(grav_names)
    if not run.stable():
        n = problem.model.n
        inf = np.full(P, math.inf)
        return GraspReplay(k, False, False, 0, math.inf, math.inf, math.inf, math.inf,
                           np.full((n, 3), np.nan), np.full(problem.hand.m, np.nan),
                           np.full((4, 4), np.nan), inf, inf.copy(), np.full(G, math.inf),
                           np.full(G, math.inf), time.perf_counter() - t0)
    p0, R0 = run.pose()
    drift_t = float(np.linalg.norm(p0)) / L
    drift_r = float(np.linalg.norm(so3_log(R0)))
    q = run.d.qpos[run.qadr]
    joint_error = float(np.max(np.abs(q - run.q_g)))
    f = run.contact_forces()
    ref = float(np.max(np.linalg.norm(run.forces_stored, axis=1)))
    force_error = float(np.max(np.linalg.norm(f - run.forces_stored, axis=1))) / ref
    normals = np.asarray(sol["contact_normals"][k], dtype=float)
    fn_mean = float(np.mean(np.sum(run.forces_stored * normals, axis=1)))
    # (normal forces in the object frame: the normals are stored in it)
    contacts = int(np.sum(np.sum(f * normals, axis=1) >= s.min_contact_force * fn_mean))
    start = mujoco.MjData(run.m)
    mujoco.mj_copyData(start, run.m, run.d)
    push = fn_mean * params.push
    scale = np.array([push, push, push, push * L, push * L, push * L])
    pushes = [run.load(w * scale, start, p0, R0) for w in push_w]
    weight = problem.scales.mass * GRAVITY
    loads = [run.load(w * weight, start, p0, R0) for w in grav_w]
    ok = lambda t, r: t <= s.max_translation and r <= s.max_rotation  # noqa: E731
    held = (contacts == len(f) and fn_mean > 0 and ok(drift_t, drift_r)
            and all(ok(*x) for x in pushes) and all(ok(*x) for x in loads))
    return GraspReplay(
        rank=k, held=bool(held), stable=True, contacts=contacts, drift_translation=drift_t, drift_rotation=drift_r,
        joint_error=joint_error, force_error=force_error, contact_forces=f,
        q_settled=np.array(q, dtype=float), object_pose=_pose(p0, R0),
        push_translation=np.array([x[0] for x in pushes]),
        push_rotation=np.array([x[1] for x in pushes]),
        gravity_translation=np.array([x[0] for x in loads]),
        gravity_rotation=np.array([x[1] for x in loads]),
        wall_time=time.perf_counter() - t0)


def simulate_results(results: Results, spec: ProblemSpec, *, grasps: int | None = None,
                     params: ReplayParams = ReplayParams(),
                     settings: ReplaySettings = ReplaySettings(),
                     progress: Callable[[GraspReplay], None] | None = None) -> Simulation:
    """Replay the best ``grasps`` stored solutions (all when None) of a results file.

    ``spec`` is the stored problem with the stored URDF text (``cli.stored_problem``).
    Raises :class:`SimulationError` for parameters out of range or a file without the
    solution datasets the replay needs.
    """
    problems = []
    if not (math.isfinite(params.push) and params.push >= 0):
        problems.append(f"--push: expected a finite number >= 0, got {params.push:g}")
    if not (math.isfinite(params.friction_scale) and params.friction_scale > 0):
        problems.append(f"--friction-scale: expected a finite number > 0, got "
                        f"{params.friction_scale:g}")
    if params.command not in COMMANDS:
        problems.append(f"--command: expected one of {', '.join(COMMANDS)}, got "
                        f"'{params.command}'")
    if grasps is not None and grasps < 1:
        problems.append(f"--grasps: expected a number >= 1, got {grasps}")
    if problems:
        raise SimulationError(problems)
    needed = ("palm_pose", "q_touch", "q_grasp", "q_ref", "contact_points", "contact_normals",
              "contact_wrenches")
    results.require(needed)
    N = results.n_solutions
    K = N if grasps is None else min(grasps, N)
    for k in range(K):
        results.require(needed, finite_at=k)
    problem = _Problem(spec, settings)
    sol = results.solutions
    out = []
    for k in range(K):
        r = replay_grasp(problem, sol, k, params)
        out.append(r)
        if progress is not None:
            progress(r)
    sc = problem.scales
    push_names = _directions(spec.planar)[0]
    grav_names = _gravity_directions(spec.planar)[0] if params.gravity else []
    attrs = {
        "push": float(params.push), "gravity": bool(params.gravity),
        "friction_scale": float(params.friction_scale), "command": params.command,
        "density": settings.density, "object_mass": sc.mass, "timestep": sc.dt,
        "omega0": sc.omega0, "tip_radius": settings.tip_radius * sc.L,
        "tip_mass": sc.tip_mass, "zeta": settings.zeta,
        "max_translation": settings.max_translation, "max_rotation": settings.max_rotation,
        "settle_time": (settings.settle_ramp + settings.settle_hold) / sc.omega0,
        "push_time": (settings.push_ramp + settings.push_hold) / sc.omega0,
        "mujoco_version": mujoco.__version__,
        "held_count": int(sum(r.held for r in out)),
    }
    return Simulation(tuple(out), tuple(push_names), tuple(grav_names), attrs, problem.model.n)


# --------------------------------------------------------------------------------------------
# The table


def format_simulation(sim: Simulation, name: str = "") -> str:
    """The table ``kinegrasp simulate`` prints, and a summary line."""
    p = sim.params
    lines = [f"{name + ': ' if name else ''}{len(sim.grasps)} grasps replayed in MuJoCo "
             f"(servos to q^{'r' if p['command'] == 'reference' else p['command']}, "
             f"push {p['push']:g} × mean normal force, friction × {p['friction_scale']:g}"
             + (", gravity" if p["gravity"] else "") + ")"]
    dirs = list(sim.push_directions) + [f"g{d}" for d in sim.gravity_directions]
    if not sim.grasps:
        return "\n".join(lines + ["(no stored solutions to replay)"])
    header = (f"{'rank':>4} {'held':>4} {'fingers':>7} {'drift [L]':>9} {'[deg]':>6} {'|q-q^g|':>8} "
              f"{'force err':>9}  {'worst load':>10} {'[L]':>7} {'[deg]':>7} {'time [s]':>8}")
    lines += ["", header]
    for g in sim.grasps:
        n = g.contact_forces.shape[0]
        t = np.concatenate([g.push_translation, g.gravity_translation])
        r = np.concatenate([g.push_rotation, g.gravity_rotation])
        if t.size:
            worst = int(np.argmax(np.maximum(t / p["max_translation"], r / p["max_rotation"])))
            w = f"{dirs[worst]:>10} {t[worst]:>7.3g} {math.degrees(r[worst]):>7.3g}"
        else:
            w = f"{'-':>10} {'':>7} {'':>7}"
        lines.append(
            f"{g.rank:>4} {'yes' if g.held else 'no':>4} {f'{g.contacts}/{n}':>7} "
            f"{g.drift_translation:>9.2e} "
            f"{math.degrees(g.drift_rotation):>6.2f} {g.joint_error:>8.1e} "
            f"{100 * g.force_error:>8.3g}%  {w} {g.wall_time:>8.2f}")
    if sim.grasps:
        fe = np.array([g.force_error for g in sim.grasps])
        dr = np.array([g.drift_translation for g in sim.grasps])
        wt = np.array([g.wall_time for g in sim.grasps])
        lines += ["", f"held {p['held_count']}/{len(sim.grasps)} (thresholds "
                  f"{p['max_translation']:g} L, {math.degrees(p['max_rotation']):.0f}°); median "
                  f"settled force error {100 * float(np.median(fe)):.3g}%, median drift "
                  f"{float(np.median(dr)):.2e} L; {float(np.mean(wt)):.2f} s per grasp "
                  f"(dt {p['timestep']:.3g} s)"]
    return "\n".join(lines)

