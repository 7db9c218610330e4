"""The scene of a stored grasp, in pure numpy: what every picture draws (paper Figs. 2, 4, 5).

:class:`Scene` holds one stored solution in the world (= object) frame, in millimetres: the
object, the palm, the hand's three configurations, contacts, cones and forces; the caption
(:func:`caption`), the colour code and the geometry both the matplotlib and the plotly
pictures share (cone surfaces, bounds, label groups, view angles).  No matplotlib or plotly
here (:mod:`kinegrasp_cli.plot` describes the pictures).
"""

from __future__ import annotations

import contextlib
import math
import os
import secrets
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from .errors import KinegraspError

if TYPE_CHECKING:
    from .hand import HandModel
    from .shapes import Surface
    from .specs import ProblemSpec
    from .store import Results

CONFIGS = ("touch", "grasp", "ref")
"""The three hand configurations, drawn in this order bottom to top: reference first."""

COLORS = {
    "touch": "#000000",   # paper Fig. 2: outer (touching) configuration black
    "grasp": "#1a9641",   # middle (grasping) configuration green
    "ref": "#2166ac",     # inner (reference) configuration blue
    "object": "#d9d9d9",
    "object_edge": "#7f7f7f",
    "palm": "#a6784e",    # brown: apart from the grey object and the three configurations
    "palm_edge": "#6b4a2b",
    "force": "#d7191c",
    "cone": "#fdae61",
    "frame": "#6a3d9a",
    "contact": "#d7191c",
    "settled": "#7b3294",  # the MuJoCo replay's settled forces (show --simulated)
}
LABELS = {
    "touch": "touching $q^t$",
    "grasp": "grasping $q^g$",
    "ref": "reference $q^r$",
}
PLAIN_LABELS = {"touch": "touching q^t", "grasp": "grasping q^g", "ref": "reference q^r"}


@dataclass(frozen=True)
class PlotStyle:
    """How the pictures draw the hand, a line of why each (units: matplotlib points)."""

    # (line width, line style, marker size) per configuration.  Drawn touching (widest) first,
    # then grasping, then reference (thinnest, dashed) on top, so that configurations that
    # coincide stay visible as nested strokes.
    touch: tuple = (4.2, "-", 6.0)
    grasp: tuple = (2.4, "-", 4.5)
    ref: tuple = (1.5, (0, (3, 1.5)), 3.5)
    # Collision shapes (hand.geometry): a faint fill in the configuration's colour and a thin
    # edge, so that contacts, forces and the hand's lines stay readable through them.
    shape_alpha: float = 0.10
    shape_edge_alpha: float = 0.55
    shape_edge_width: float = 0.8
    # Points per half circle of a planar outline; around the axis and per hemisphere of a 3D
    # capsule (coarse: three configurations of a dozen shapes in three views).
    outline_points: int = 24
    mesh_around: int = 12
    mesh_along: int = 4

    def line(self, config: str) -> tuple:
        """(line width, line style, marker size) of configuration ``config``."""
        return getattr(self, config)


STYLE = PlotStyle()
DRAW_ORDER = ("touch", "grasp", "ref")
MM = 1e3  # scene coordinates are drawn in millimetres


# --------------------------------------------------------------------------------------------
# The scene


class Replay(NamedTuple):
    """What ``kinegrasp simulate`` stored about one grasp (a /simulation row), for drawing.

    push_translation [mm], push_rotation [deg]: the object's largest displacement from its
    settled pose over the pushes (None without pushes), push_direction: the push that moved
    it most.  settled_forces: shape (n, 3) [N], each finger's settled force on the object
    (object frame), or None.  force_error: max_c |f_c − f_c^stored| / max_c |f_c^stored|.
    drift [mm]: the settled object's distance from where the solve put it.  q_settled:
    shape (m,), the settled joint configuration, object_pose: shape (4, 4), the settled object
    pose X_WO [m] (both None in files written before they were stored).
    """

    held: bool
    push_translation: float | None = None
    push_rotation: float | None = None
    push_direction: str = ""
    settled_forces: np.ndarray | None = None
    force_error: float | None = None
    drift: float | None = None
    q_settled: np.ndarray | None = None
    object_pose: np.ndarray | None = None


class ShapeSet(NamedTuple):
    """The hand's collision shapes (hand.geometry, docs/volumes.md) in one configuration,
    world frame [mm]: segment ends a, b shape (s, 3) (a sphere: a = b), radius shape (s,),
    finger shape (s,) int (-1: the palm), link names (s,)."""

    a: np.ndarray
    b: np.ndarray
    radius: np.ndarray
    finger: np.ndarray
    links: tuple[str, ...]

    def select(self, keep: np.ndarray) -> ShapeSet:
        """The shapes where ``keep`` (shape (s,) bool) holds."""
        return ShapeSet(self.a[keep], self.b[keep], self.radius[keep], self.finger[keep],
                        tuple(x for x, k in zip(self.links, keep) if k))


class Scene(NamedTuple):
    """Everything drawn for one stored solution; coordinates in the world frame [mm].

    fingers: config name -> list over fingers of shape (k_c + 1, 3) polylines (chain link
        origins palm -> tip, then the contact point).
    joints: config name -> list over fingers of shape (k_c, 3), the chain link origins.
    palm: shape (P, 3), the palm polygon (planar: 2 end points of a segment).
    X_WH: shape (4, 4), palm pose with the translation in mm.
    contact_points, contact_normals, forces, fingertips_grasp, fingertips_touch: shape (n, 3)
        — s(γ_c) [mm], inward unit normals, force on the object [N], x^g_c and x^t_c [mm].
    normal_forces: shape (n,) [N], force · inward normal.  torques: shape (m,) [N·m].
    """

    name: str
    planar: bool
    rank: int
    restart: int
    objective: float
    objective_name: str
    max_violation: float
    finger_names: tuple[str, ...]
    joint_names: tuple[str, ...]
    finger_joints: tuple[np.ndarray, ...]
    fingers: dict[str, list[np.ndarray]]
    joints: dict[str, list[np.ndarray]]
    palm: np.ndarray
    X_WH: np.ndarray
    contact_points: np.ndarray
    contact_normals: np.ndarray
    forces: np.ndarray
    normal_forces: np.ndarray
    fingertips_grasp: np.ndarray
    torques: np.ndarray
    mu: float
    contact_model: str
    L: float  # object size [mm]
    object_outline: np.ndarray  # planar: (K, 3); spatial: (3, A, B) grid of surface points
    held: bool | None = None  # the MuJoCo replay's verdict (kinegrasp simulate), if any
    friction_usage: float | None = None  # the largest share of the stated μ a contact uses
    stability: float | None = None  # the grasp stiffness's smallest eigenvalue (natural units)
    fingertips_touch: np.ndarray | None = None  # x^t_c [mm], shape (n, 3)
    replay: Replay | None = None  # the /simulation row of this grasp, if any
    simulated: bool = False  # draw the replay's settled forces beside the predicted ones
    settled_fingers: list[np.ndarray] | None = None  # --simulated: the replay's hand [mm]
    shapes: dict[str, ShapeSet] | None = None  # config -> the collision shapes; None: none

    def finger_shapes(self, config: str) -> ShapeSet | None:
        """The shapes on finger links in configuration ``config`` (None without shapes)."""
        sh = (self.shapes or {}).get(config)
        return None if sh is None else sh.select(sh.finger >= 0)

    def palm_shapes(self) -> ShapeSet | None:
        """The palm's shapes (the same in every configuration; None without shapes)."""
        sh = (self.shapes or {}).get("touch")
        return None if sh is None else sh.select(sh.finger < 0)

    @property
    def displacements(self) -> np.ndarray:
        """x^g_c − x^t_c per finger [mm], shape (n, 3): the contact springs' deflection."""
        xt = self.contact_points if self.fingertips_touch is None else self.fingertips_touch
        return self.fingertips_grasp - xt

    @property
    def depths(self) -> np.ndarray:
        """How deep each grasping fingertip x^g_c sits inside the object along the inward
        normal [mm], shape (n,) (negative: outside)."""
        return np.einsum("ij,ij->i", self.displacements, self.contact_normals)


def world(X_WH: np.ndarray, p_H: np.ndarray) -> np.ndarray:
    """World points from palm-frame points: X_WH (4, 4), p_H (..., 3) -> (..., 3)."""
    return p_H @ X_WH[:3, :3].T + X_WH[:3, 3]


def palm_polygon(p_H: np.ndarray, planar: bool) -> np.ndarray:
    """Ordered outline of the palm points (palm frame), shape (P, 3)."""
    pts = np.unique(np.round(p_H, 12), axis=0)
    if len(pts) <= 2:
        return pts
    c = pts.mean(axis=0)
    if planar:  # a segment between the extreme points along the main direction
        d = pts - c
        u = np.linalg.svd(d[:, :2], full_matrices=False)[2][0]
        s = d[:, :2] @ u
        return pts[[int(np.argmin(s)), int(np.argmax(s))]]
    d = pts - c
    _, _, vt = np.linalg.svd(d, full_matrices=False)
    ang = np.arctan2(d @ vt[1], d @ vt[0])
    return pts[np.argsort(ang)]


def surface_outline(surface: Surface, planar: bool, resolution: int = 48) -> np.ndarray:
    if planar:
        g = np.linspace(0.0, 2.0 * math.pi, 4 * resolution + 1)[:, None]
        return surface.points(g)
    eta = np.linspace(-math.pi / 2, math.pi / 2, resolution + 1)
    omega = np.linspace(0.0, 2.0 * math.pi, 2 * resolution + 1)
    E, W = np.meshgrid(eta, omega, indexing="ij")
    p = surface.points(np.stack([E, W], axis=-1))
    return np.moveaxis(p, -1, 0)  # (3, A, B)


def runtime(spec: ProblemSpec) -> tuple[HandModel, Surface]:
    from .hand import HandModel
    from .shapes import make_surface

    return HandModel(spec.hand, planar=spec.planar), make_surface(spec.object)


def scene_from_results(results: Results, spec: ProblemSpec, rank: int = 0,
                       hand: HandModel | None = None,
                       surface: Surface | None = None) -> Scene:
    """The scene of stored solution ``rank`` (0 = best).

    spec: the stored problem (:func:`kinegrasp_cli.cli.stored_problem`); hand, surface: the
    runtime objects built from it (built here when not given).
    """
    n_sol = results.n_solutions
    if not 0 <= rank < n_sol:
        raise KinegraspError(f"rank: expected 0..{n_sol - 1} ({n_sol} stored solutions), "
                             f"got {rank}")
    # (what cannot be drawn is bad input: a NaN configuration made matplotlib raise)
    results.require(("palm_pose", "q_touch", "q_grasp", "q_ref", "contact_wrenches",
                     "contact_normals", "contact_points", "fingertip_points_grasp",
                     "joint_torques", "objective", "max_violation"), finite_at=rank)
    if hand is None or surface is None:
        h, s = runtime(spec)
        hand, surface = hand or h, surface or s
    sol = {k: np.asarray(v) for k, v in results.solutions.items()}
    X = np.array(sol["palm_pose"][rank], dtype=float)
    X_mm = X.copy()
    X_mm[:3, 3] *= MM
    qs = {"touch": sol["q_touch"][rank], "grasp": sol["q_grasp"][rank], "ref": sol["q_ref"][rank]}
    n = hand.n_fingers
    fingers: dict[str, list[np.ndarray]] = {}
    joints: dict[str, list[np.ndarray]] = {}
    tips: dict[str, np.ndarray] = {}
    base_H = None
    for name, q in qs.items():
        chain = world(X, hand.chain_points(q)) * MM
        tips[name] = world(X, hand.contact_points(q)) * MM
        joints[name] = [chain[hand.chain_finger == c] for c in range(n)]
        fingers[name] = [np.vstack([joints[name][c], tips[name][c]]) for c in range(n)]
        if base_H is None:
            cp = hand.chain_points(q)
            base_H = np.vstack([np.zeros((1, 3))] +
                               [cp[hand.chain_finger == c][:1] for c in range(n)])
    palm = world(X_mm, palm_polygon(base_H * MM, spec.planar))
    wrench = sol["contact_wrenches"][rank]
    normals = sol["contact_normals"][rank]
    forces = wrench[:, :3]
    return Scene(
        name=spec.name, planar=spec.planar, rank=rank,
        restart=int(sol["restart"][rank]) if "restart" in sol else -1,
        objective=float(sol["objective"][rank]), objective_name=spec.objective,
        max_violation=float(sol["max_violation"][rank]),
        finger_names=tuple(hand.finger_names), joint_names=tuple(hand.joint_names),
        finger_joints=tuple(hand.finger_joints),
        fingers=fingers, joints=joints, palm=palm, X_WH=X_mm,
        contact_points=sol["contact_points"][rank] * MM, contact_normals=normals,
        forces=forces, normal_forces=np.einsum("ij,ij->i", forces, normals),
        fingertips_grasp=sol["fingertip_points_grasp"][rank] * MM,
        fingertips_touch=tips["touch"],
        torques=np.asarray(sol["joint_torques"][rank], dtype=float),
        mu=float(spec.contacts.friction), contact_model=spec.contacts.model,
        friction_usage=(float(np.max(sol["friction_usage"][rank]))
                        if "friction_usage" in sol else None),
        stability=(float(sol["stability"][rank]) if "stability" in sol
                   and np.isfinite(sol["stability"][rank]) else None),
        L=float(spec.object.size) * MM,
        object_outline=surface_outline(surface, spec.planar) * MM,
        shapes=shape_sets(hand, X, qs),
    )


def shape_sets(hand: HandModel, X_WH: np.ndarray, qs: Mapping[str, np.ndarray]
               ) -> dict[str, ShapeSet] | None:
    """The hand's collision shapes in each configuration of ``qs`` (name -> q, shape (m,)),
    world frame [mm]; None when the hand has none.  X_WH: shape (4, 4), translation [m]."""
    shapes = hand.shapes
    if not shapes:
        return None
    s = len(shapes)
    radius = np.array([sh.radius for sh in shapes]) * MM
    finger = np.array([sh.finger for sh in shapes], dtype=int)
    links = tuple(sh.link for sh in shapes)
    out = {}
    for name, q in qs.items():
        P = world(X_WH, hand.shape_points(np.asarray(q, dtype=float), jacobians=False)[0]) * MM
        out[name] = ShapeSet(P[:s], P[s:], radius, finger, links)
    return out


def replays_from_simulation(columns: Mapping[str, Any], attrs: Mapping[str, Any],
                            L: float) -> dict[int, Replay]:
    """/solutions row -> :class:`Replay`, from a /simulation group
    (:func:`kinegrasp_cli.store.read_simulation`).  L: the object size [m] (the replay stores
    displacements in units of L)."""
    rows = np.asarray(columns.get("rank", []), dtype=int)
    held = np.asarray(columns.get("held", np.zeros(len(rows), bool)), dtype=bool)
    names = [str(d) for d in np.atleast_1d(columns.get("push_directions", []))]

    def col(name: str) -> np.ndarray | None:
        return np.asarray(columns[name], dtype=float) if name in columns else None

    push_t, push_r = col("push_translation"), col("push_rotation")
    forces, ferr, drift = col("contact_forces"), col("force_error"), col("drift_translation")
    q_set, poses = col("q_settled"), col("object_pose")
    out = {}
    for i, r in enumerate(rows):
        pt = pr = None
        direction = ""
        if push_t is not None and push_t.ndim == 2 and push_t.shape[1] > 0:
            j = int(np.argmax(push_t[i]))
            pt = float(push_t[i, j]) * L * MM
            direction = names[j] if j < len(names) else ""
            if push_r is not None and push_r.shape == push_t.shape:
                pr = math.degrees(float(np.max(push_r[i])))
        f = forces[i] if forces is not None and np.all(np.isfinite(forces[i])) else None
        out[int(r)] = Replay(
            held=bool(held[i]), push_translation=pt, push_rotation=pr, push_direction=direction,
            settled_forces=f,
            force_error=float(ferr[i]) if ferr is not None and np.isfinite(ferr[i]) else None,
            drift=float(drift[i]) * L * MM if drift is not None and np.isfinite(drift[i])
            else None,
            q_settled=q_set[i] if q_set is not None and np.all(np.isfinite(q_set[i])) else None,
            object_pose=poses[i] if poses is not None and np.all(np.isfinite(poses[i]))
            else None)
    return out


def objective_text(s: Scene) -> str:
    if s.objective_name == "joint_energy":
        return f"joint energy {s.objective:.4g} J"
    return f"stiffness mismatch {s.objective:.4g} N·m/rad"


def enters_object(s: Scene) -> bool:
    """Whether the grasping fingertips x^g sit inside the object (by design: the contact
    springs' deflection, paper eq. 6), by more than 0.2% of the object size."""
    return bool(np.any(s.depths > 2e-3 * s.L))


def caption(s: Scene, width: int = 110) -> str:
    """The figure caption: objective, max violation, torques per finger, normal forces, each
    fingertip's x^g − x^t (the contact-spring deflection), robustness, the MuJoCo replay."""
    head = (f"{s.name} · rank {s.rank} (restart {s.restart}) · {objective_text(s)} · "
            f"max violation {s.max_violation:.2g}")
    parts = []
    for c, f in enumerate(s.finger_names):
        tau = ", ".join(f"{s.torques[j]:+.4g}" for j in s.finger_joints[c])
        parts.append(f"{f} ({tau})")
    lines = [head, join_parts("τ = K_q(q^r − q^g) [N·m]: ", parts, "; ", width)]
    forces = [f"{f} {fn:.3g}" for f, fn in zip(s.finger_names, s.normal_forces)]
    lines.append(join_parts("normal forces [N]: ", forces, ", ", width,
                             tail=f" · {s.contact_model}, μ = {s.mu:g}"))
    d = np.linalg.norm(s.displacements, axis=1)
    defl = [f"{f} {v:.3g}" for f, v in zip(s.finger_names, d)]
    if enters_object(s):
        lines.append(join_parts(
            "contact-spring deflection |x^g − x^t| [mm] (q^g's fingertips enter the object by "
            "design): ", defl, ", ", width))
    else:
        lines.append(join_parts("fingertip displacement |x^g − x^t| [mm]: ", defl, ", ",
                                 width))
    robust = []
    if s.friction_usage is not None:
        robust.append(f"friction use {s.friction_usage:.2f} of μ")
    if s.stability is not None:
        robust.append(f"grasp stiffness λ_min {s.stability:.3g} "
                      f"({'stable' if s.stability > 0 else 'unstable'})")
    if robust:
        lines.append(" · ".join(robust))
    held = s.held if s.replay is None else s.replay.held
    if held is not None:
        sim = ["MuJoCo replay (kinegrasp simulate): " + ("HELD" if held else "not held")]
        r = s.replay
        if r is not None and r.push_translation is not None:
            rot = "" if r.push_rotation is None else f", {r.push_rotation:.3g}°"
            push = f" (push {r.push_direction})" if r.push_direction else ""
            sim.append(f"worst push displacement {r.push_translation:.3g} mm{rot}{push}")
        lines.append(join_parts("", sim, " · ", width))
        if s.simulated and r is not None and r.settled_forces is not None:
            fn = np.einsum("ij,ij->i", r.settled_forces, s.contact_normals)
            settled = [f"{f} {v:.3g}" for f, v in zip(s.finger_names, fn)]
            extra = []
            if r.force_error is not None:
                extra.append(f"force error {100 * r.force_error:.3g}%")
            if r.drift is not None:
                extra.append(f"object drift {r.drift:.3g} mm")
            if s.settled_fingers is None:
                extra.append("the replay stores no settled configuration: the hand is drawn "
                             "as predicted")
                what = "settled forces (dashed)"
            else:
                extra.append("settled hand in the settled object's frame")
                what = "settled hand and forces (MuJoCo, purple dashed)"
            lines.append(join_parts(f"{what} beside the predicted, normal [N]: ",
                                     settled, ", ", width, tail=" · " + " · ".join(extra)))
    return "\n".join(lines)


def join_parts(prefix: str, parts: Sequence[str], sep: str, width: int,
                tail: str = "") -> str:
    """prefix + parts joined by sep, wrapped at ``width`` only between parts (a finger's
    entry is never split), continuation lines indented."""
    lines, cur = [], prefix
    items = [p + (sep.rstrip() if i < len(parts) - 1 else "") for i, p in enumerate(parts)]
    if tail:
        items.append(tail.strip())
    import textwrap

    words = []  # an item too long for a line is split between its words
    for item in items:
        words += textwrap.wrap(item, width - 4, break_long_words=False) if len(item) > width \
            else [item]
    for i, item in enumerate(words):
        cand = cur + ("" if i == 0 else " ") + item
        if len(cand) > width and cur.strip():
            lines.append(cur)
            cur = "    " + item
        else:
            cur = cand
    lines.append(cur)
    return "\n".join(lines)


# --------------------------------------------------------------------------------------------
# Geometry helpers (pure numpy)


def tangent2(m: np.ndarray) -> np.ndarray:
    return np.array([-m[1], m[0], 0.0])


def basis(m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors orthogonal to the unit vector m."""
    a = np.array([1.0, 0.0, 0.0]) if abs(m[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(m, a)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(m, e1)


def cone_length(s: Scene) -> float:
    return 0.45 * s.L


def force_scale(s: Scene) -> float:
    """mm per N: the largest contact force is drawn 0.6 L long."""
    fmax = float(np.max(np.linalg.norm(s.forces, axis=1))) if len(s.forces) else 0.0
    return 0.6 * s.L / fmax if fmax > 0 else 0.0


def force_reference(s: Scene) -> tuple[float, float]:
    """The force-scale arrow: a round force [N] (1, 2 or 5 × 10^k, at most the largest contact
    force) and its drawn length [mm]."""
    sc = force_scale(s)
    fmax = 0.6 * s.L / sc if sc > 0 else 1.0
    k = math.floor(math.log10(fmax))
    ref = max(v * 10.0 ** k for v in (1, 2, 5) if v * 10.0 ** k <= fmax * (1 + 1e-9))
    return ref, ref * sc


def force_text(f: float) -> str:
    return f"{f:g} N"


def cone_surface(apex: np.ndarray, m: np.ndarray, mu: float, length: float,
                 segments: int = 32) -> np.ndarray:
    """Friction cone as a grid for plot_surface: shape (3, 2, segments + 1) [apex row, rim]."""
    e1, e2 = basis(m)
    phi = np.linspace(0.0, 2.0 * math.pi, segments + 1)
    h = length / math.sqrt(1.0 + mu * mu)  # slant length = ``length``
    rim = apex + h * (m[None] + mu * (np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2))
    grid = np.stack([np.repeat(apex[None], segments + 1, axis=0), rim])  # (2, S, 3)
    return np.moveaxis(grid, -1, 0)


def all_points(s: Scene) -> np.ndarray:
    pts = [s.palm, s.contact_points, s.X_WH[:3, 3][None]]
    for name in CONFIGS:
        pts += s.fingers[name]
    if s.planar:
        pts.append(s.object_outline)
    else:
        pts.append(s.object_outline.reshape(3, -1).T)
    for sh in (s.shapes or {}).values():  # the shapes' extent: their ends ± the radius
        for end in (sh.a, sh.b):
            pts += [end - sh.radius[:, None], end + sh.radius[:, None]]
    sc, cl = force_scale(s), cone_length(s)
    pts.append(s.contact_points + sc * s.forces)
    pts.append(s.contact_points + cl * s.contact_normals)
    return np.vstack(pts)


def bounds(s: Scene, margin: float = 0.08) -> tuple[np.ndarray, np.ndarray]:
    p = all_points(s)
    lo, hi = p.min(axis=0), p.max(axis=0)
    pad = margin * float(np.max(hi - lo))
    return lo - pad, hi + pad


def dense_points(s: Scene) -> np.ndarray:
    """Points along everything drawn (segments sampled), shape (K, 3) [mm]: for finding
    empty room for the force scale."""
    out = [all_points(s)]
    for name in CONFIGS:
        for poly in s.fingers[name]:
            t = np.linspace(0, 1, 12)[:, None]
            out += [a + t * (b - a) for a, b in zip(poly[:-1], poly[1:])]
    return np.vstack(out)


def capsule_outline(a: np.ndarray, b: np.ndarray, radius: float, points: int = 24
                    ) -> np.ndarray:
    """The planar outline of a capsule (a sphere when a = b) in the xy plane: shape (2 points
    + 1, 3) [same unit as a, b], closed (the last point is the first), every point at
    ``radius`` from the segment a–b: a half circle about b, a side, a half circle about a."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    d = (b - a)[:2]
    n = float(np.hypot(*d))
    phi0 = math.atan2(d[1], d[0]) - math.pi / 2 if n > 1e-12 else 0.0
    t = np.linspace(0.0, math.pi, points)
    arc = lambda c, start: c[:2] + radius * np.column_stack(  # noqa: E731
        [np.cos(start + t), np.sin(start + t)])
    ring = np.vstack([arc(b, phi0), arc(a, phi0 + math.pi)])
    ring = np.vstack([ring, ring[:1]])
    z = np.full((len(ring), 1), 0.5 * (a[2] + b[2]))
    return np.hstack([ring, z])


def capsule_mesh(a: np.ndarray, b: np.ndarray, radius: float, around: int = 18,
                 along: int = 6) -> np.ndarray:
    """A capsule's surface (a sphere when a = b) as a grid for plot_surface and
    Mesh3d: shape (3, 2 along + 2, around + 1), rows from the pole beyond a to the pole
    beyond b."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    ell = float(np.linalg.norm(b - a))
    u = (b - a) / ell if ell > 1e-12 else np.array([0.0, 0.0, 1.0])
    e1, e2 = basis(u)
    th = np.linspace(-math.pi / 2, 0.0, along + 1)
    z = np.concatenate([radius * np.sin(th), ell + radius * np.sin(-th[::-1])])
    rho = np.concatenate([radius * np.cos(th), radius * np.cos(th[::-1])])
    phi = np.linspace(0.0, 2.0 * math.pi, around + 1)
    ring = np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2  # (B, 3)
    grid = a + z[:, None, None] * u + rho[:, None, None] * ring[None]  # (A, B, 3)
    return np.moveaxis(grid, -1, 0)


def label_groups(s: Scene, points: np.ndarray, size: float) -> list[list[int]]:
    """Fingers whose label anchors (``points``, shape (n, k)) are closer than ``size``: one
    group per label, in finger order (merged labels read "index + middle")."""
    n = len(points)
    parent = list(range(n))

    def root(i: int) -> int:
        while parent[i] != i:
            i = parent[i]
        return i

    for i in range(n):
        for j in range(i + 1, n):
            if np.linalg.norm(points[i] - points[j]) < size:
                parent[root(j)] = root(i)
    groups: dict[int, list[int]] = {}
    for i in range(n):
        groups.setdefault(root(i), []).append(i)
    return list(groups.values())


def group_name(s: Scene, group: Sequence[int]) -> str:
    return " + ".join(s.finger_names[c] for c in group)


# --------------------------------------------------------------------------------------------
# Views and frames


def frame_length(s: Scene) -> float:
    return (0.35 if s.planar else 0.4) * s.L


def unit(v: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v / n if n > 0 else v


def hand_axes(s: Scene) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World unit vectors (a, n, b): palm -> fingertips, the palm's normal toward the side the
    fingers close on, and lateral b = a × n (the axis the fingers flex about)."""
    palm_c = s.palm.mean(axis=0) if len(s.palm) else s.X_WH[:3, 3]
    a = unit(s.contact_points.mean(axis=0) - palm_c)
    if len(s.palm) >= 3:
        n = np.linalg.svd(s.palm - palm_c, full_matrices=False)[2][-1]
    elif len(s.contact_points) >= 3:
        n = np.linalg.svd(s.contact_points - s.contact_points.mean(axis=0),
                          full_matrices=False)[2][-1]
    else:
        n = basis(a)[0]
    n = unit(n - (n @ a) * a)
    # the fingers close on the palm's inner side: where the contacts lie relative to the palm
    if (s.contact_points.mean(axis=0) - palm_c) @ n < 0 and len(s.palm) >= 3:
        n = -n
    if not np.all(np.isfinite(n)) or np.linalg.norm(n) < 0.5:
        n = basis(a)[0]
    return a, n, unit(np.cross(a, n))


def view_angles(s: Scene, count: int = 3) -> list[tuple[float, float, str]]:
    """(elev, azim, title) view directions [deg] for a spatial scene, from the hand's axes
    (:func:`hand_axes`): 1. side view along the flexion axis (shows the three configurations'
    curl, like the paper's Fig. 4); 2. facing the palm's inner side, with the object in front;
    3. oblique, from the fingertips' side.  matplotlib keeps world z up.  Elevations are kept
    in [12, 65] deg in absolute value, so that no world axis is seen exactly edge-on (its
    ticks would pile up)."""

    def ea(v: np.ndarray) -> tuple[float, float]:
        v = unit(v)
        elev = math.degrees(math.asin(float(np.clip(v[2], -1, 1))))
        # further down than -15 deg matplotlib's labels turn over; near 0 the z axis' ticks
        # stay readable but x and y lie in one screen line
        elev = float(np.clip(elev, -15.0, 65.0))
        if abs(elev) < 12.0:
            elev = 12.0 if elev >= 0 else -12.0
        return elev, math.degrees(math.atan2(v[1], v[0]))

    a, n, b = hand_axes(s)
    views = [(*ea(b + 0.15 * n), "side (along the flexion axis)"),
             (*ea(n + 0.25 * b - 0.2 * a), "facing the palm"),
             (*ea(a + 0.7 * n + 0.7 * b), "oblique, from the fingertips")]
    return views[:count]


# --------------------------------------------------------------------------------------------
# The MuJoCo replay, drawn beside the prediction


def with_replay(s: Scene, held: Mapping[int, bool] | None,
                 replays: Mapping[int, Replay] | None, simulated: bool,
                 hand: HandModel | None = None) -> Scene:
    if replays is not None and s.rank in replays:
        r = replays[s.rank]
        s = s._replace(held=r.held, replay=r, simulated=simulated)
        if simulated and hand is not None and r.q_settled is not None \
                and r.object_pose is not None:
            s = s._replace(settled_fingers=settled_fingers(s, hand, r))
        return s
    if held is not None and s.rank in held:
        return s._replace(held=bool(held[s.rank]))
    return s


def settled_fingers(s: Scene, hand: HandModel, r: Replay) -> list[np.ndarray]:
    """The replay's settled hand, finger polylines (chain points, then the contact point) in
    the settled object's frame [mm]: the hand as the object sees it (the palm is fixed in the
    world, the object moved by ``drift``)."""
    X_WH = s.X_WH.copy()
    X_WH[:3, 3] /= MM
    q = np.asarray(r.q_settled, dtype=float)
    chain = world(X_WH, hand.chain_points(q))
    tips = world(X_WH, hand.contact_points(q))
    R, p = r.object_pose[:3, :3], r.object_pose[:3, 3]
    to_object = lambda P: (P - p) @ R * MM  # noqa: E731  (R^T (P − p) per row)
    return [to_object(np.vstack([chain[hand.chain_finger == c], tips[c]]))
            for c in range(hand.n_fingers)]


# --------------------------------------------------------------------------------------------
# Output


@contextlib.contextmanager
def atomic_output(path: Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path`` that is renamed onto it if the block completes."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.parent / f".{path.stem}.tmp-{os.getpid()}-{secrets.token_hex(4)}{path.suffix}"
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
