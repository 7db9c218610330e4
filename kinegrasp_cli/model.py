"""The kinestatic grasp model in numbers: what the NLP and the verifier share.

:class:`Kinestatic` gathers, for one problem, the hand model, the object surface and every
coefficient resolved to arrays in the hand's joint order (SPEC §1).  It is built inside each
worker from the (picklable) :class:`~kinegrasp_cli.specs.ProblemSpec`; it is never pickled.

Natural units (SPEC §1.5) used to nondimensionalise the solver's variables and residuals:

- length ``L``: the object's largest semi-axis [m];
- torque ``tau0``: the largest lower torque bound, or a tenth of the smallest finite upper bound
  when there is no lower bound (or a negligible one), or ``min(K_q)·0.1 rad`` when there is
  no finite upper bound either [N·m] (:func:`torque_unit`);
- force ``F0 = tau0 / L`` [N] and moment ``F0·L`` [N·m].

All of them scale consistently with the unit system, so a problem written in mm solves exactly
as the same problem in m.

:func:`check_problem` is the one check of a problem beyond its file (the URDF, the object, the
per-joint values, the scales, idle joints): ``kinegrasp validate``, ``solve`` and ``sweep`` and
:func:`build_kinestatic` all go through it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from .errors import ConfigError, KinegraspError, ShapeError
from .hand import HandModel
from .joint_values import ProblemArrays, resolve_problem_arrays
from .settings import DEFAULT_MODEL_SETTINGS, ModelSettings
from .shapes import Surface, make_surface
from .specs import ProblemSpec


@dataclass(frozen=True)
class Kinestatic:
    """One problem, numerically.

    stiffness, tau_lower, tau_upper: shape (m,) [N·m/rad], [N·m].
    loaded: shape (m,) bool — joint moves at least one contact link (eqs. 13, 15, 16 apply).
    k_contact: (k_n, k_t, k_torsion) [N/m, N/m, N·m/rad] (unused entries 0).
    gamma_fixed: per contact, the fixed surface parameters (a_c = 0) or None.
    gamma_bounds: per contact, shape (a, 2) bounds of its surface parameters.
    mu, nu: the friction coefficients of the cones the grasp must meet: (1 − friction_margin)
        times the stated ones (mu_stated, nu_stated).
    chain_points: indices of the hand's chain points that non-penetration [3] constrains
        (:func:`distinct_chain_points`).
    """

    spec: ProblemSpec
    hand: HandModel
    surface: Surface
    stiffness: np.ndarray
    tau_lower: np.ndarray
    tau_upper: np.ndarray
    loaded: np.ndarray
    contact_model: str
    mu: float
    nu: float
    k_contact: tuple[float, float, float]
    alignment: bool
    gamma_fixed: tuple[np.ndarray | None, ...]
    gamma_bounds: tuple[np.ndarray, ...]
    L: float
    tau0: float
    table: SurfaceTable
    opposition: np.ndarray
    min_separation: float = 0.0
    chain_points: np.ndarray | None = None
    # μ and ν as stated (mu, nu above are (1 − friction_margin) times them), for reporting
    # how much of the real friction a grasp uses
    mu_stated: float = 0.0
    nu_stated: float = 0.0
    stability_margin: float | None = None
    # What GraspNLP builds for a stage that does not depend on the restart (index arrays,
    # Jacobian templates), per Stage; read-only once built.  Not an init field, so that
    # dataclasses.replace() gives a changed model a cache of its own.
    nlp_constants: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    @property
    def planar(self) -> bool:
        return self.spec.planar

    @property
    def m(self) -> int:
        return self.hand.m

    @property
    def n(self) -> int:
        return self.hand.n_fingers

    @property
    def F0(self) -> float:
        return self.tau0 / self.L

    @property
    def torsion(self) -> bool:
        return self.contact_model == "SF"


def torque_unit(tau_lower: np.ndarray, tau_upper: np.ndarray, stiffness: np.ndarray,
                floor: float = DEFAULT_MODEL_SETTINGS.torque_unit_floor) -> float:
    """The torque unit τ0 [N·m] of joints with these bounds (the loaded joints') and joint
    stiffnesses: the largest lower bound, unless it is below ``floor`` times the problem's
    smallest other torque scale (:attr:`ModelSettings.torque_unit_floor`); otherwise a tenth
    of the smallest finite upper bound, or min K_q · 0.1 rad without one."""
    upper = tau_upper[np.isfinite(tau_upper)]
    joint = 0.1 * float(np.min(stiffness))
    without_lower = 0.1 * float(np.min(upper)) if upper.size else joint
    lower = float(np.max(tau_lower, initial=0.0))
    return lower if lower >= floor * min(without_lower, joint) else without_lower


def loaded_joints(hand: HandModel) -> np.ndarray:
    """Shape (m,) bool: the joints that move at least one contact link (eqs. 13, 15, 16)."""
    loaded = np.zeros(hand.m, dtype=bool)
    for idx in hand.finger_joints:
        loaded[np.asarray(idx, dtype=int)] = True
    return loaded


def input_problems(spec: ProblemSpec, hand: HandModel, arrays: ProblemArrays
                   ) -> tuple[float, float, list[tuple[str, str]]]:
    """(L, τ0, the (key, text) of every problem the solver would fail on by construction): the
    scales it cannot work in (:func:`scale_problems`) or, when they are sound, the loaded
    joints whose lower torque bound no grasp can meet (:func:`idle_joint_problems`)."""
    L, tau0, problems = scale_problems(spec, hand, arrays)
    if not problems:
        problems = idle_joint_problems(spec, hand, arrays, L)
    return L, tau0, problems


# A loaded joint whose every contact lies on its axis (a revolute joint with the contact point
# at its own link's origin, say) is turned by no contact force: its torque K (q^r − q^g) is
# zero at every equilibrium [13], so a positive lower bound on it [16] can never hold.  Such a
# problem used to run all its restarts to "infeasible" with friction and equilibrium named as
# the worst violations (the Barrett hand with contacts at its distal joints: 0 of 16).  The
# contact points' moment arms about each joint, the norms of their Jacobian columns, are
# taken at ModelSettings.arm_samples probe configurations (:func:`probe_configurations`).


def idle_joint_problems(spec: ProblemSpec, hand: HandModel, arrays: ProblemArrays, L: float,
                        settings: ModelSettings = DEFAULT_MODEL_SETTINGS
                        ) -> list[tuple[str, str]]:
    """(key, text) of each loaded joint with a positive lower torque bound that no contact
    can load (see ModelSettings.arm_samples): one line per joint, naming the contact point when one finger
    moves it and the bound otherwise."""
    lower = np.asarray(arrays.torque_lower, dtype=float)
    suspects = loaded_joints(hand) & (lower > 0.0)
    if not suspects.any():
        return []
    arm = np.zeros((hand.n_fingers, hand.m))
    for q in probe_configurations(hand, settings.arm_samples):
        kin = hand.kinematics(q, chains=False)
        a = np.linalg.norm(kin.J_HC, axis=1)  # (n, m): the contact points' moment arms
        if spec.contacts.model == "SF":  # a torsional moment turns a joint through ω
            a = a + L * np.linalg.norm(kin.Jw_HL, axis=1)
        arm = np.maximum(arm, a)
    problems = []
    for j in np.flatnonzero(suspects & np.all(arm <= settings.arm_zero * L, axis=0)):
        name, bound = hand.joint_names[j], f"{lower[j]:g} N·m"
        movers = [c for c, idx in enumerate(hand.finger_joints) if j in idx]
        if len(movers) == 1:
            c = movers[0]
            point = ", ".join(f"{v:g}" for v in spec.hand.fingers[c].contact_point)
            problems.append((
                f"hand.fingers[{c}].contact_point",
                f"expected a point off the axis of joint '{name}', got [{point}] (link "
                f"{hand.finger_links[c]}), on it: no contact force can turn that joint, so its "
                f"lower torque bound {bound} can never hold (move the point, or give "
                f"'{name}' a lower bound of 0)"))
        else:
            fingers = ", ".join(hand.finger_names[c] for c in movers)
            problems.append((
                "hand.torque_limits.lower",
                f"expected 0 for joint '{name}', got {bound}: every contact it moves (fingers "
                f"{fingers}) lies on its axis, so no contact force can turn it"))
    return problems


def scale_problems(spec: ProblemSpec, hand: HandModel, arrays: ProblemArrays,
                   settings: ModelSettings = DEFAULT_MODEL_SETTINGS
                   ) -> tuple[float, float, list[tuple[str, str]]]:
    """(L, τ0, the (key, text) of each scale outside ``settings.unit_range`` (L and τ0 in SI)
    or ``settings.scale_range`` (the hand, the stiffnesses and the upper bounds in natural
    units); outside them every restart divided by zero or overflowed)."""
    unit_range, scale_range = settings.unit_range, settings.scale_range
    loaded = loaded_joints(hand)
    stiffness = np.asarray(arrays.stiffness, dtype=float)
    upper = np.asarray(arrays.torque_upper, dtype=float)[loaded]
    L = float(spec.object.size)
    tau0 = torque_unit(np.asarray(arrays.torque_lower, dtype=float)[loaded], upper, stiffness,
                       settings.torque_unit_floor)
    problems = []
    for key, what, value, unit in (("object", "a size L", L, "m"),
                                   ("hand.torque_limits", "a torque unit τ0", tau0, "N·m")):
        if not 1.0 / unit_range <= value <= unit_range:
            problems.append((key, f"expected {what} between {1.0 / unit_range:g} and "
                                  f"{unit_range:g} {unit}, got {value:g} {unit}"))
    if problems:
        return L, tau0, problems

    def within(key: str, what: str, values, unit: float, unit_text: str) -> None:
        values = np.asarray(values, dtype=float)
        for v in values[(values > 0) & np.isfinite(values)]:  # (0: no such term)
            if not 1.0 / scale_range <= v / unit <= scale_range:
                problems.append((key, f"expected {what} within {1.0 / scale_range:g} to "
                                      f"{scale_range:g} times the problem's unit {unit_text} = "
                                      f"{unit:.3g}, got {v:g} ({v / unit:.3g} times it)"))
                return

    # the hand's own length scale: its contact and chain points' largest distance from the palm
    kin = hand.kinematics(np.clip(np.zeros(hand.m), hand.lower, hand.upper))
    with np.errstate(all="ignore"):  # (an overflowing URDF is what this finds)
        size = float(np.max(np.linalg.norm(np.concatenate([kin.p_HC, kin.p_HR]), axis=1)))
    if not 1.0 / scale_range <= size / L <= scale_range:
        problems.append(("hand.urdf", f"expected a hand within {1.0 / scale_range:g} to "
                                      f"{scale_range:g} times the object's size L = {L:g} m, got "
                                      f"one whose points reach {size:g} m from the palm"))
    c = spec.contacts
    k = [float(x) for x in c.stiffness]
    within("contacts.stiffness", "linear contact stiffnesses", k[:2] if c.model != "PC" else k[:1],
           tau0 / L**2, "τ0/L² [N/m]")
    if c.model == "SF":
        within("contacts.stiffness", "a torsional contact stiffness", k[-1:], tau0, "τ0 [N·m/rad]")
    within("hand.stiffness", "joint stiffnesses", stiffness, tau0, "τ0 [N·m/rad]")
    within("hand.torque_limits", "finite upper torque bounds (.inf for none)", upper, tau0,
           "τ0 [N·m]")
    return L, tau0, problems


class Checked(NamedTuple):
    """A problem that passed every check beyond its file (:func:`check_problem`), with the
    runtime objects the checks built: the hand, the object's surface in its natural chart,
    the per-joint values in the hand's joint order, the natural units L [m] and τ0 [N·m]."""

    spec: ProblemSpec
    hand: HandModel
    surface: Surface
    arrays: ProblemArrays
    L: float
    tau0: float


def check_problem(spec: ProblemSpec, hand: HandModel | None = None) -> Checked:
    """The one check of a problem beyond its file, behind ``kinegrasp validate``, ``solve``,
    ``sweep`` (:func:`problem_lines`) and :func:`build_kinestatic`: the URDF and the fingers
    (``HandModel``; not again when ``hand`` is given), the object (``make_surface``), the
    per-joint values against the hand's joints, then the scales and idle joints
    (:func:`input_problems`).  Raises a :class:`~kinegrasp_cli.errors.KinegraspError`, one
    line per problem naming the key: the URDF's and the object's problems together, else the
    per-joint values', else the scales' (``<file>: <key>: <text>``)."""
    checked, failures, problems = _check(spec, hand)
    if len(failures) == 1:
        raise failures[0]
    if failures:  # report both at once
        raise KinegraspError([line for exc in failures for line in exc.problems]) from failures[0]
    if problems:
        src = f"{spec.source}: " if spec.source else ""
        raise ConfigError([f"{src}{key}: {text}" for key, text in problems])
    assert checked is not None
    return checked


def problem_lines(spec: ProblemSpec, hand: HandModel | KinegraspError | None = None
                  ) -> list[tuple[str, str]]:
    """:func:`check_problem`'s problems as (key, text) pairs, none when the problem is sound
    (a sweep reports them per grid value).  hand: the problem's hand if built already, or the
    error building it raised (a sweep builds each distinct hand once).  A problem of the URDF,
    the object or the per-joint values has the key of its section ("hand", "object") and its
    whole line as text."""
    if isinstance(hand, KinegraspError):
        failures, problems = [hand], []
    else:
        _, failures, problems = _check(spec, hand)
    return [("object" if isinstance(exc, ShapeError) else "hand", line)
            for exc in failures for line in exc.problems] + problems


def _check(spec: ProblemSpec, hand: HandModel | None
           ) -> tuple[Checked | None, list[KinegraspError], list[tuple[str, str]]]:
    """(the checked problem or None, the errors building the hand, the surface or the
    per-joint values raised, the (key, text) of the scales' and idle joints' problems)."""
    failures: list[KinegraspError] = []
    if hand is None:
        try:
            hand = HandModel(spec.hand, planar=spec.planar)
        except KinegraspError as exc:
            failures.append(exc)
    try:
        surface = make_surface(spec.object)
    except KinegraspError as exc:
        failures.append(exc)
    if failures:
        return None, failures, []
    try:
        arrays = resolve_problem_arrays(spec, hand.joint_names)
    except KinegraspError as exc:  # (per-joint values naming other joints)
        return None, [exc], []
    L, tau0, problems = input_problems(spec, hand, arrays)
    if problems:
        return None, [], problems
    return Checked(spec, hand, surface, arrays, L, tau0), [], []


class Dimensions(NamedTuple):
    """Problem size (SPEC §1.2-1.3).

    n_v = D_pose + 3m + Σ a_c variables; n_e = Σ (D − b_c) + D + m equations, with b_c the
    orientation freedom a contact leaves (spatial: 3, 1 with normal alignment; planar: 1, 0
    with alignment); n_s = n_v − n_e = 2m + Σ (a_c + b_c − D).
    """

    D: int
    m: int
    a: tuple[int, ...]
    b: tuple[int, ...]
    n_v: int
    n_e: int
    n_s: int


def problem_dimensions(spec: ProblemSpec, m: int, surface_dim: int) -> Dimensions:
    D = 3 if spec.planar else 6
    regions = spec.contacts.regions or (None,) * spec.n_fingers
    a = tuple(0 if r is not None and r.point is not None else surface_dim for r in regions)
    if spec.planar:
        b_c = 0 if spec.contacts.normal_alignment else 1
    else:
        b_c = 1 if spec.contacts.normal_alignment else 3
    b = (b_c,) * spec.n_fingers
    n_v = D + 3 * m + sum(a)
    n_e = sum(D - bc for bc in b) + D + m
    return Dimensions(D, m, a, b, n_v, n_e, n_v - n_e)


def build_kinestatic(spec: ProblemSpec, hand: HandModel | None = None) -> Kinestatic:
    """Resolve a problem spec into numbers (loads the URDF unless ``hand`` is given), after
    :func:`check_problem`."""
    checked = check_problem(spec, hand)
    hand, surface, arrays, L, tau0 = (checked.hand, checked.surface, checked.arrays, checked.L,
                                      checked.tau0)
    if surface.pole_axes and not any(spec.contacts.regions or ()):
        # Put the parametrisation's poles on the longest axis: its tips are the least likely
        # contact locations, while the flat faces (poles of the natural chart) are the likeliest.
        # (Regions are stated in the natural chart, so then it stays.)
        longest = int(np.argmax(spec.object.semi_axes))
        if longest in surface.pole_axes and longest != surface.pole_axis:
            surface = make_surface(spec.object, pole_axis=longest)
    loaded = loaded_joints(hand)

    c = spec.contacts
    k = list(c.stiffness)
    k_n = float(k[0])
    k_t = float(k[1]) if c.model in ("PCWF", "SF") else 0.0
    k_tor = float(k[-1]) if c.model == "SF" else 0.0

    gamma_fixed: list[np.ndarray | None] = []
    gamma_bounds: list[np.ndarray] = []
    regions = c.regions or (None,) * hand.n_fingers
    natural = np.column_stack([surface.gamma_lower, surface.gamma_upper]).astype(float)
    for region in regions:
        fixed = None
        bounds = natural.copy()
        if region is not None and region.point is not None:
            fixed = np.asarray(region.point, dtype=float)
        elif region is not None and region.gamma_bounds is not None:
            bounds = np.asarray(region.gamma_bounds, dtype=float).reshape(surface.dim, 2)
        gamma_fixed.append(fixed)
        gamma_bounds.append(bounds)

    tau_lower = np.asarray(arrays.torque_lower, dtype=float)
    tau_upper = np.asarray(arrays.torque_upper, dtype=float)
    stiffness = np.asarray(arrays.stiffness, dtype=float)

    return Kinestatic(
        spec=spec,
        hand=hand,
        surface=surface,
        stiffness=stiffness,
        tau_lower=tau_lower,
        tau_upper=tau_upper,
        loaded=loaded,
        contact_model=c.model,
        # the cones every stage and the verifier use: shrunk by the friction margin
        mu=(1.0 - float(c.friction_margin)) * float(c.friction),
        nu=(1.0 - float(c.friction_margin)) * float(c.torsional_friction),
        k_contact=(k_n, k_t, k_tor),
        alignment=bool(c.normal_alignment),
        gamma_fixed=tuple(gamma_fixed),
        gamma_bounds=tuple(gamma_bounds),
        L=L,
        tau0=tau0,
        table=SurfaceTable.build(surface),
        opposition=opposition_weights(hand),
        min_separation=float(c.min_separation),
        chain_points=distinct_chain_points(hand, L),
        mu_stated=float(c.friction),
        nu_stated=float(c.torsional_friction),
        stability_margin=c.stability_margin,
    )


def probe_configurations(hand: HandModel, samples: int) -> list[np.ndarray]:
    """The configurations at which properties that hold at every configuration are judged:
    the neutral one and ``samples − 1`` drawn within the joint limits (continuous joints:
    within ±π) from a fixed seed, so every call sees the same ones."""
    rng = np.random.default_rng(0)
    lo = np.where(np.isfinite(hand.lower), hand.lower, -np.pi)
    hi = np.where(np.isfinite(hand.upper), hand.upper, np.pi)
    return [hand.neutral()] + [rng.uniform(lo, hi) for _ in range(samples - 1)]


def distinct_chain_points(hand: HandModel, L: float, samples: int = 3) -> np.ndarray:
    """Indices of the chain points whose non-penetration rows [3] are not implied by others,
    shape (k',) int, in chain order.

    A chain point that coincides with its finger's contact point (a contact at a link origin:
    Allegro's ``*_tip`` links) has the row ``m·(s − x^t) = 0`` whenever the finger reaches
    [1]; one that coincides with an earlier point of the same chain (SAH: two joints at one
    origin) repeats that point's row.  Both are dropped: such rows are always active together
    with the ones they repeat, and a Jacobian with dependent active rows made SLSQP's steps
    wander (Allegro: hundreds of iterations at scaled violations above 1).  Coincidence is
    judged at ``samples`` probe configurations (:func:`probe_configurations`, to 1e-9 L).
    """
    kins = [hand.kinematics(q) for q in probe_configurations(hand, samples)]
    chains = np.stack([k.p_HR for k in kins])  # (samples, k, 3)
    contacts = np.stack([k.p_HC for k in kins])  # (samples, n, 3)
    finger = np.asarray(hand.chain_finger, dtype=int)

    def coincide(a: np.ndarray, b: np.ndarray) -> bool:  # two (samples, 3) tracks
        return bool(np.all(np.linalg.norm(a - b, axis=1) <= 1e-9 * L))

    keep: list[int] = []
    for i, c in enumerate(finger):
        if coincide(chains[:, i], contacts[:, c]):
            continue
        if any(finger[j] == c and coincide(chains[:, i], chains[:, j]) for j in keep):
            continue
        keep.append(i)
    return np.array(keep, dtype=int)


def opposition_weights(hand: HandModel) -> np.ndarray:
    """Per finger, how likely it is to oppose the others, shape (n,), summing to 1.

    Proportional to the distance of its fingertip from the other fingertips' centroid at the
    neutral configuration (a thumb is far from the others).  Each restart draws its opposing
    finger from these weights, so every split of the fingers is explored.
    """
    tips = hand.contact_points(hand.neutral())
    n = len(tips)
    if n == 1:
        return np.ones(1)
    far = np.array([np.linalg.norm(tips[c] - np.delete(tips, c, axis=0).mean(axis=0)) for c in range(n)])
    far = np.maximum(far, 1e-3 * max(float(far.max()), 1e-12))
    return far / far.sum()


@dataclass(frozen=True)
class SurfaceTable:
    """A fixed, deterministic sample of the surface used to seed γ.

    gammas: shape (K, a); points, normals: shape (K, 3) (inward unit normals).
    """

    gammas: np.ndarray
    points: np.ndarray
    normals: np.ndarray

    @staticmethod
    def build(surface: Surface, count: int = 2000) -> SurfaceTable:
        g = surface.sample_gammas(np.random.default_rng(12345), count if surface.dim > 1 else 360)
        return SurfaceTable(g, surface.points(g), surface.normals(g))

    def nearest(self, p: np.ndarray, u: np.ndarray | None, L: float,
                among: np.ndarray | None = None, weight: float = 4.0) -> int:
        """Index of the sample closest to point p (shape (3,)), and, when ``u`` is given, whose
        inward normal best matches the unit vector u (normal alignment); ``among``: candidate
        indices (all when None)."""
        idx = np.arange(len(self.points)) if among is None else np.asarray(among)
        cost = np.sum((self.points[idx] - p) ** 2, axis=1) / (L * L)
        if u is not None:
            cost = cost + weight * (1.0 - self.normals[idx] @ u)
        return int(idx[int(np.argmin(cost))])

    def candidates(self, bounds: np.ndarray, fixed: np.ndarray | None, surface: Surface) -> np.ndarray:
        """Indices of the samples inside a contact region (shape (a, 2) bounds on γ); all when
        the region is the whole surface, the nearest one to a fixed point."""
        if fixed is not None:
            p = surface.points(np.asarray(fixed, dtype=float))
            return np.array([int(np.argmin(np.sum((self.points - p) ** 2, axis=1)))])
        ok = np.ones(len(self.gammas), dtype=bool)
        for i in range(self.gammas.shape[1]):
            lo, hi = bounds[i]
            g = self.gammas[:, i]
            if surface.periodic[i] and np.isfinite(lo):
                g = lo + np.mod(g - lo, 2.0 * np.pi)
            ok &= (g >= lo) & (g <= hi)
        idx = np.flatnonzero(ok)
        if idx.size == 0:  # a region narrower than the table's spacing: its centre
            return np.array([int(np.argmin(np.sum((self.gammas - bounds.mean(axis=1)) ** 2, axis=1)))])
        return idx
