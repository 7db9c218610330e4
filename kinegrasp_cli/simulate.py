"""Physics replay of stored grasps in MuJoCo (SPEC §7, "Physics replay").  With
:mod:`~kinegrasp_cli.simulate_scene` the only modules that import ``mujoco`` (optional:
``pip install 'kinegrasp_cli[sim]'``).

What a grasp promises: command q^r to position servos of stiffness K_q from the touching
configuration q^t, and the object is held with the stored contact forces.  This module builds,
from a results file alone (the stored problem and URDF text), a MuJoCo scene that realises the
model of SPEC §1 with as little of its own as possible (:mod:`~kinegrasp_cli.simulate_scene`
tabulates model against scene), and checks the promise.

The masses, damping and time step, chosen for the simulation alone, are described there.

One scene is compiled per problem; the grasps differ only in where the palm and the fingertip
spheres sit (:class:`Placement`), which are set in the compiled model before each replay.
Objects: MuJoCo's sphere and ellipsoid where exact; a planar ellipse is an ellipsoid with a long
z axis (exact in z = 0, where everything stays); superquadrics and rounded cylinders are fine
convex meshes of the surface.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import mujoco
import numpy as np

from .errors import SimulationError
from .geometry import so3_log
from .simulate_scene import (
    ReplayProblem, ReplaySettings, compile_scene, fingertip_radii, placement, scene_xml,
    tip_joints,
)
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
    --gravity).  wall_time [s].  link_penetration [L]: at q^t, the deepest a hand shape
    (hand.geometry) enters the object or another finger's shape; link_force [N]: the normal
    force the shapes carry after the settle (both 0 without shapes).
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
    link_penetration: float = 0.0
    link_force: float = 0.0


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
            "link_penetration": col("link_penetration"),
            "link_force": col("link_force"),
            "push_directions": np.array(self.push_directions, dtype=object),
            "gravity_directions": np.array(self.gravity_directions, dtype=object),
        }


# --------------------------------------------------------------------------------------------
# Running one grasp


class _Run:
    """One compiled grasp scene and its handles."""

    def __init__(self, problem: ReplayProblem, sol: dict, k: int, params: ReplayParams):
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
            m = compile_scene(scene_xml(problem, X, self.q_t, normals, params.friction_scale),
                         f"solution {k}")
            problem.compiled[params.friction_scale] = m
        place = placement(problem, X, self.q_t, normals)
        m.body_pos[m.body("palm").id] = place.palm_pos
        m.body_quat[m.body("palm").id] = place.palm_quat
        for c in range(hand.n_fingers):
            m.body_pos[m.body(f"tip{c}").id] = place.tip_centres[c]
            for name, axis in zip(tip_joints(problem, c), place.tip_axes[c]):
                m.jnt_axis[m.joint(name).id] = axis
        s_c = np.asarray(sol["contact_points"][k], dtype=float)
        # fingertip shapes' object twins: the verifier's allowance at q^t for the check
        # below, then at q^g (the spring's deflection too) for the replay
        touch_radii = fingertip_radii(problem, normals, s_c) if problem.shapes else {}
        self.grasp_radii = fingertip_radii(
            problem, normals, s_c, np.asarray(sol["fingertip_points_grasp"][k], dtype=float)
        ) if problem.shapes else {}
        for i, r in touch_radii.items():
            m.geom_size[m.geom(f"shape{i}_object").id, 0] = r
        self.shape_geoms = {m.geom(f"shape{i}").id for i in range(len(problem.shapes))} | {
            m.geom(f"shape{i}_object").id for i in touch_radii}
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
        self._check_touch(s_c, k)
        self.link_penetration = self.shape_contacts()[0] / problem.L
        if self.grasp_radii:
            for i, r in self.grasp_radii.items():
                m.geom_size[m.geom(f"shape{i}_object").id, 0] = r
            mujoco.mj_forward(m, d)

    def shape_contacts(self) -> tuple[float, float]:
        """The hand shapes' contacts now: (the deepest penetration [m], >= 0; the sum of their
        normal forces [N]).  Both 0 without shapes or contacts."""
        m, d = self.m, self.d
        depth, force = 0.0, 0.0
        out = np.zeros(6)
        for i in range(d.ncon):
            con = d.contact[i]
            if int(con.geom[0]) in self.shape_geoms or int(con.geom[1]) in self.shape_geoms:
                depth = max(depth, -float(con.dist))
                mujoco.mj_contactForce(m, d, i, out)
                force += abs(float(out[0]))
        return depth, force

    def _check_touch(self, s: np.ndarray, k: int) -> None:
        """At q^t each sphere touches the object at the stored s(γ) (to the stored problem's
        tolerance, which bounds the verified reach error): else the file's solution row does
        not belong to its problem."""
        m, d = self.m, self.d
        r = m.geom_size[self.tip_geoms, 0]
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


def replay_grasp(problem: ReplayProblem, sol: dict, k: int, params: ReplayParams) -> GraspReplay:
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
                           np.full(G, math.inf), time.perf_counter() - t0,
                           run.link_penetration, math.inf)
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
    link_force = run.shape_contacts()[1]
    start = mujoco.MjData(run.m)
    mujoco.mj_copyData(start, run.m, run.d)
    push = fn_mean * params.push
    scale = np.array([push, push, push, push * L, push * L, push * L])
    pushes = [run.load(w * scale, start, p0, R0) for w in push_w]
    weight = problem.scales.mass * GRAVITY
    loads = [run.load(w * weight, start, p0, R0) for w in grav_w]
    ok = lambda t, r: t <= s.max_translation and r <= s.max_rotation  # noqa: E731
    # links that enter the object or each other, or that carry the load, are not the grasp
    links_clear = (run.link_penetration <= s.max_penetration
                   and link_force <= s.min_contact_force * fn_mean)
    held = (contacts == len(f) and fn_mean > 0 and ok(drift_t, drift_r) and links_clear
            and all(ok(*x) for x in pushes) and all(ok(*x) for x in loads))
    return GraspReplay(
        rank=k, held=bool(held), stable=True, contacts=contacts, drift_translation=drift_t, drift_rotation=drift_r,
        joint_error=joint_error, force_error=force_error, contact_forces=f,
        q_settled=np.array(q, dtype=float), object_pose=_pose(p0, R0),
        push_translation=np.array([x[0] for x in pushes]),
        push_rotation=np.array([x[1] for x in pushes]),
        gravity_translation=np.array([x[0] for x in loads]),
        gravity_rotation=np.array([x[1] for x in loads]),
        wall_time=time.perf_counter() - t0, link_penetration=run.link_penetration,
        link_force=link_force)


def simulate_results(results: Results, spec: ProblemSpec, *, grasps: int | None = None,
                     params: ReplayParams = ReplayParams(),
                     settings: ReplaySettings | None = None,
                     progress: Callable[[GraspReplay], None] | None = None) -> Simulation:
    """Replay the best ``grasps`` stored solutions (all when None) of a results file.

    ``spec`` is the stored problem with the stored URDF text (``cli.stored_problem``).
    Raises :class:`SimulationError` for parameters out of range or a file without the
    solution datasets the replay needs.  settings: the replay's tuning (default
    :class:`ReplaySettings`).
    """
    settings = ReplaySettings() if settings is None else settings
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
    if N == 0:
        raise SimulationError(f"{results.path}: /solutions: expected at least one stored grasp "
                              f"to replay, got none (the solve verified no grasp)")
    K = N if grasps is None else min(grasps, N)
    for k in range(K):
        results.require(needed, finite_at=k)
    problem = ReplayProblem(spec, settings)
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
        "rolling_tips": bool(settings.rolling_tips),
        "tip_mass": sc.tip_mass, "zeta": settings.zeta,
        "max_translation": settings.max_translation, "max_rotation": settings.max_rotation,
        "settle_time": (settings.settle_ramp + settings.settle_hold) / sc.omega0,
        "push_time": (settings.push_ramp + settings.push_hold) / sc.omega0,
        "mujoco_version": mujoco.__version__,
        "held_count": int(sum(r.held for r in out)),
        "hand_shapes": len(problem.shapes), "shape_pairs": len(problem.shape_pairs),
        "max_penetration": settings.max_penetration,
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
    shapes = bool(p.get("hand_shapes"))
    if shapes:  # the hand's shapes: how deep they start inside, what they carry settled
        header += f" {'link pen [L]':>12} {'link f [N]':>10}"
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
            f"{100 * g.force_error:>8.3g}%  {w} {g.wall_time:>8.2f}"
            + (f" {g.link_penetration:>12.2e} {g.link_force:>10.3g}" if shapes else ""))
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
