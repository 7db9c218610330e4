"""Figures: a grasp in its three configurations (paper Figs. 2, 4, 5) and sweep summaries.

The only module that imports matplotlib or plotly (both optional: ``pip install
kinegrasp_cli[plot]``).  matplotlib is switched to the non-interactive Agg backend inside the
drawing functions, never at import, so it works headless and leaves other users of pyplot alone.

Scene (world = object frame, SPEC §1.1), drawn in millimetres:

- the object: the ellipse (planar) or the surface on an (η, ω) grid (spatial), light grey and,
  in 3D, mostly transparent; drawn first and not depth-sorted, so that forces and fingertips
  stay visible through it;
- the palm: the polygon through the palm origin and each finger's first chain point, brown
  (apart from the grey object), with the palm frame ``X_WH`` as three (planar: two) labelled
  axes;
- the hand in the three configurations, with the paper's colour code (Fig. 2): touching ``q^t``
  black (widest), grasping ``q^g`` green (over it), reference ``q^r`` blue (thin, dashed), so
  that configurations that coincide read as nested strokes.  Each finger is a polyline through
  its chain link origins (palm -> tip, :meth:`HandModel.chain_points`) ending at the contact
  point (:meth:`HandModel.contact_points`); no meshes, so any URDF works;
- per fingertip: a marker at ``x^g`` and an arrow from ``x^t``; its length, the contact
  spring's deflection, is in the caption (with the note that ``q^g`` enters the object by
  design when it does);
- per contact: the surface point ``s(γ_c)``, the friction cone (apex at ``s(γ_c)``, axis the
  inward normal, half-angle ``atan μ``) and the force applied by the finger on the object;
  a force-scale arrow (a round force, e.g. "0.5 N") in every view;
- labels (finger names, palm frame axes, force scale) placed by :func:`_place_labels` so that
  no two texts of the figure overlap (:func:`overlapping_texts`): offset along the outward
  normal, turned or moved out until free, with a leader line; fingers whose contacts are
  closer on screen than a label merge into one label ("index + middle").  3D views get as
  many ticks as each axis' projected length has room for, none when it is edge-on;
- a caption: objective, max violation, joint torques ``τ = K_q (q^r − q^g)`` (wrapped between
  fingers), normal forces, the deflections, friction use and grasp stiffness, and, after
  ``kinegrasp simulate``, the held flag and the worst push (``--simulated``: also the settled
  forces and hand, purple).

The HTML view (:func:`figure_html`) has the same content, each element a trace in a legend
group (toggle configurations, forces, cones, labels), hover texts with units, a page title.

Public functions: :func:`scene_from_results`, :func:`draw_results` (PNG/SVG/PDF, one solution or
small multiples), :func:`write_html` (interactive plotly file, self-contained), :func:`plot_sweep`
(a sweep index: line plots, heat maps or a table).
"""

from __future__ import annotations

import contextlib
import math
import os
import secrets
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from .errors import KinegraspError

if TYPE_CHECKING:
    from .hand import HandModel
    from .shapes import Surface
    from .specs import ProblemSpec
    from .store import Index, Results

__all__ = [
    "COLORS",
    "Replay",
    "Scene",
    "draw_results",
    "plot_sweep",
    "scene_from_results",
    "write_html",
]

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
_STYLE = {  # (line width, line style, marker size)
    # Drawn touching (widest) first, then grasping, then reference (thinnest, dashed) on top,
    # so that configurations that coincide stay visible as nested strokes.
    "touch": (4.2, "-", 6.0),
    "grasp": (2.4, "-", 4.5),
    "ref": (1.5, (0, (3, 1.5)), 3.5),
}
_DRAW_ORDER = ("touch", "grasp", "ref")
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


def _world(X_WH: np.ndarray, p_H: np.ndarray) -> np.ndarray:
    """World points from palm-frame points: X_WH (4, 4), p_H (..., 3) -> (..., 3)."""
    return p_H @ X_WH[:3, :3].T + X_WH[:3, 3]


def _palm_polygon(p_H: np.ndarray, planar: bool) -> np.ndarray:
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


def _surface_outline(surface: Surface, planar: bool, resolution: int = 48) -> np.ndarray:
    if planar:
        g = np.linspace(0.0, 2.0 * math.pi, 4 * resolution + 1)[:, None]
        return surface.points(g)
    eta = np.linspace(-math.pi / 2, math.pi / 2, resolution + 1)
    omega = np.linspace(0.0, 2.0 * math.pi, 2 * resolution + 1)
    E, W = np.meshgrid(eta, omega, indexing="ij")
    p = surface.points(np.stack([E, W], axis=-1))
    return np.moveaxis(p, -1, 0)  # (3, A, B)


def _runtime(spec: ProblemSpec) -> tuple[HandModel, Surface]:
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
        h, s = _runtime(spec)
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
        chain = _world(X, hand.chain_points(q)) * MM
        tips[name] = _world(X, hand.contact_points(q)) * MM
        joints[name] = [chain[hand.chain_finger == c] for c in range(n)]
        fingers[name] = [np.vstack([joints[name][c], tips[name][c]]) for c in range(n)]
        if base_H is None:
            cp = hand.chain_points(q)
            base_H = np.vstack([np.zeros((1, 3))] +
                               [cp[hand.chain_finger == c][:1] for c in range(n)])
    palm = _world(X_mm, _palm_polygon(base_H * MM, spec.planar))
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
        object_outline=_surface_outline(surface, spec.planar) * MM,
    )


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


def _objective_text(s: Scene) -> str:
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
    head = (f"{s.name} · rank {s.rank} (restart {s.restart}) · {_objective_text(s)} · "
            f"max violation {s.max_violation:.2g}")
    parts = []
    for c, f in enumerate(s.finger_names):
        tau = ", ".join(f"{s.torques[j]:+.4g}" for j in s.finger_joints[c])
        parts.append(f"{f} ({tau})")
    lines = [head, _join_parts("τ = K_q(q^r − q^g) [N·m]: ", parts, "; ", width)]
    forces = [f"{f} {fn:.3g}" for f, fn in zip(s.finger_names, s.normal_forces)]
    lines.append(_join_parts("normal forces [N]: ", forces, ", ", width,
                             tail=f" · {s.contact_model}, μ = {s.mu:g}"))
    d = np.linalg.norm(s.displacements, axis=1)
    defl = [f"{f} {v:.3g}" for f, v in zip(s.finger_names, d)]
    if enters_object(s):
        lines.append(_join_parts(
            "contact-spring deflection |x^g − x^t| [mm] (q^g's fingertips enter the object by "
            "design): ", defl, ", ", width))
    else:
        lines.append(_join_parts("fingertip displacement |x^g − x^t| [mm]: ", defl, ", ",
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
        lines.append(_join_parts("", sim, " · ", width))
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
            lines.append(_join_parts(f"{what} beside the predicted, normal [N]: ",
                                     settled, ", ", width, tail=" · " + " · ".join(extra)))
    return "\n".join(lines)


def _join_parts(prefix: str, parts: Sequence[str], sep: str, width: int,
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


def _tangent2(m: np.ndarray) -> np.ndarray:
    return np.array([-m[1], m[0], 0.0])


def _basis(m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors orthogonal to the unit vector m."""
    a = np.array([1.0, 0.0, 0.0]) if abs(m[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(m, a)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(m, e1)


def _cone_length(s: Scene) -> float:
    return 0.45 * s.L


def _force_scale(s: Scene) -> float:
    """mm per N: the largest contact force is drawn 0.6 L long."""
    fmax = float(np.max(np.linalg.norm(s.forces, axis=1))) if len(s.forces) else 0.0
    return 0.6 * s.L / fmax if fmax > 0 else 0.0


def force_reference(s: Scene) -> tuple[float, float]:
    """The force-scale arrow: a round force [N] (1, 2 or 5 × 10^k, at most the largest contact
    force) and its drawn length [mm]."""
    sc = _force_scale(s)
    fmax = 0.6 * s.L / sc if sc > 0 else 1.0
    k = math.floor(math.log10(fmax))
    ref = max(v * 10.0 ** k for v in (1, 2, 5) if v * 10.0 ** k <= fmax * (1 + 1e-9))
    return ref, ref * sc


def _force_text(f: float) -> str:
    return f"{f:g} N"


def cone_surface(apex: np.ndarray, m: np.ndarray, mu: float, length: float,
                 segments: int = 32) -> np.ndarray:
    """Friction cone as a grid for plot_surface: shape (3, 2, segments + 1) [apex row, rim]."""
    e1, e2 = _basis(m)
    phi = np.linspace(0.0, 2.0 * math.pi, segments + 1)
    h = length / math.sqrt(1.0 + mu * mu)  # slant length = ``length``
    rim = apex + h * (m[None] + mu * (np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2))
    grid = np.stack([np.repeat(apex[None], segments + 1, axis=0), rim])  # (2, S, 3)
    return np.moveaxis(grid, -1, 0)


def _all_points(s: Scene) -> np.ndarray:
    pts = [s.palm, s.contact_points, s.X_WH[:3, 3][None]]
    for name in CONFIGS:
        pts += s.fingers[name]
    if s.planar:
        pts.append(s.object_outline)
    else:
        pts.append(s.object_outline.reshape(3, -1).T)
    sc, cl = _force_scale(s), _cone_length(s)
    pts.append(s.contact_points + sc * s.forces)
    pts.append(s.contact_points + cl * s.contact_normals)
    return np.vstack(pts)


def _bounds(s: Scene, margin: float = 0.08) -> tuple[np.ndarray, np.ndarray]:
    p = _all_points(s)
    lo, hi = p.min(axis=0), p.max(axis=0)
    pad = margin * float(np.max(hi - lo))
    return lo - pad, hi + pad


def _dense_points(s: Scene) -> np.ndarray:
    """Points along everything drawn (segments sampled), shape (K, 3) [mm]: for finding
    empty room for the force scale."""
    out = [_all_points(s)]
    for name in CONFIGS:
        for poly in s.fingers[name]:
            t = np.linspace(0, 1, 12)[:, None]
            out += [a + t * (b - a) for a, b in zip(poly[:-1], poly[1:])]
    return np.vstack(out)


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


def _group_name(s: Scene, group: Sequence[int]) -> str:
    return " + ".join(s.finger_names[c] for c in group)


# --------------------------------------------------------------------------------------------
# matplotlib


def _pyplot():
    try:
        import matplotlib
    except ImportError:  # pragma: no cover - depends on the environment
        raise KinegraspError("show: expected matplotlib to be installed, got none "
                             "(pip install 'kinegrasp_cli[plot]')") from None
    matplotlib.use("Agg", force=False)  # no-op if pyplot already runs another backend
    import matplotlib.pyplot as plt

    return plt


@contextlib.contextmanager
def _atomic_output(path: Path) -> Iterator[Path]:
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


def _save(fig, path: Path) -> Path:
    fmt = Path(path).suffix.lower().lstrip(".")
    fmt = "jpeg" if fmt == "jpg" else fmt
    with _atomic_output(path) as tmp:
        fig.savefig(tmp, format=fmt, dpi=150, bbox_inches="tight", pad_inches=0.15,
                    facecolor="white")
    return Path(path)


def _legend_handles(s: Scene) -> list:
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    h = [Line2D([], [], color=COLORS[c], lw=_STYLE[c][0], ls=_STYLE[c][1], marker="o",
                ms=_STYLE[c][2], mfc="white", label=LABELS[c]) for c in CONFIGS]
    h += [
        Line2D([], [], color=COLORS["grasp"], lw=1.2, marker="D", ms=4.5, mec="black",
               mew=0.6, label="fingertip $x^t \\to x^g$"),
        Line2D([], [], color=COLORS["force"], lw=2.0, marker=">", ms=6,
               label="contact force on object"),
    ]
    if s.simulated and s.replay is not None and s.replay.settled_forces is not None:
        h.append(Line2D([], [], color=COLORS["settled"], lw=1.8, ls=(0, (3, 1.5)), marker=">",
                        ms=5, label="settled force (MuJoCo)"))
    if s.settled_fingers is not None:
        h.append(Line2D([], [], color=COLORS["settled"], lw=1.3, ls=(0, (2, 1.5)), marker="o",
                        ms=2.5, label="settled hand (MuJoCo)"))
    h += [
        Patch(facecolor=COLORS["cone"], edgecolor=COLORS["cone"], alpha=0.5,
              label=f"friction cone (μ = {s.mu:g})"),
        Line2D([], [], color=COLORS["contact"], ls="none", marker="o", ms=6, mfc="white",
               label="contact point $s(γ_c)$"),
        Patch(facecolor=COLORS["palm"], edgecolor=COLORS["palm_edge"], label="palm, frame $H$"),
        Patch(facecolor=COLORS["object"], edgecolor=COLORS["object_edge"], label="object"),
    ]
    return h


class _Label(NamedTuple):
    """A text to place near a point: anchor [mm, world], preferred offset direction (world)."""

    anchor: np.ndarray
    direction: np.ndarray
    text: str
    color: str
    italic: bool = False
    fontsize: float = 8.0


def _display(ax, p: np.ndarray) -> np.ndarray:
    """Display coordinates [px] of world points p (..., 3) [mm] in axes ``ax`` (2D or 3D)."""
    p = np.atleast_2d(p)
    if getattr(ax, "name", "") == "3d":
        from mpl_toolkits.mplot3d import proj3d

        x, y, _ = proj3d.proj_transform(p[:, 0], p[:, 1], p[:, 2], ax.get_proj())
        return ax.transData.transform(np.column_stack([x, y]))
    return ax.transData.transform(p[:, :2])


def _axes_of(ax) -> list:
    return [ax.xaxis, ax.yaxis] + ([ax.zaxis] if getattr(ax, "name", "") == "3d" else [])


def drawn_texts(fig) -> list:
    """Every non-empty visible text the figure draws: tick labels (of the ticks inside the
    view only), axis labels, titles, axes and figure texts, legend entries."""
    out = []
    for ax in fig.axes:
        if not ax.get_visible():
            continue
        for axis in _axes_of(ax):
            lo, hi = sorted(axis.get_view_interval())
            tol = 1e-9 * max(abs(hi - lo), 1.0)
            locs = axis.get_majorticklocs()
            for v, tick in zip(locs, axis.get_major_ticks(len(locs))):
                if lo - tol <= v <= hi + tol and tick.get_visible():
                    out += [t for t in (tick.label1, tick.label2)
                            if t.get_visible() and t.get_text().strip()]
            out.append(axis.label)
        out += [ax.title, ax._left_title, ax._right_title, *ax.texts]
        leg = ax.get_legend()
        if leg is not None:
            out += leg.get_texts()
    out += list(fig.texts)
    for leg in fig.legends:
        out += leg.get_texts()
    return [t for t in out if t.get_visible() and t.get_text().strip()]


def overlapping_texts(fig, pad: float = 0.0) -> list[tuple]:
    """Pairs of :func:`drawn_texts` whose window extents overlap by more than ``pad`` px."""
    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    texts = drawn_texts(fig)
    boxes = [t.get_window_extent(r) for t in texts]
    out = []
    for i in range(len(texts)):
        for j in range(i + 1, len(texts)):
            if _overlap(boxes[i], boxes[j], pad):
                out.append((texts[i], texts[j]))
    return out


def _overlap(a, b, pad: float = 0.0) -> bool:
    return (min(a.x1, b.x1) - max(a.x0, b.x0) > pad
            and min(a.y1, b.y1) - max(a.y0, b.y0) > pad)


def _tidy_ticks3d(fig, axes: Sequence) -> None:
    """Tick density per 3D view: as many ticks as the axis' projected length has room for,
    none where the axis is nearly edge-on (its label goes too); then drop tick labels that
    still overlap any other text of the figure."""
    from matplotlib.ticker import MaxNLocator

    fig.canvas.draw()
    for ax in axes:
        lims = [ax.get_xlim3d(), ax.get_ylim3d(), ax.get_zlim3d()]
        ctr = np.array([0.5 * (a + b) for a, b in lims])
        for i, axis in enumerate(_axes_of(ax)):
            p0, p1 = ctr.copy(), ctr.copy()
            p0[i], p1[i] = lims[i]
            d = np.diff(_display(ax, np.vstack([p0, p1])), axis=0)[0]
            length = float(np.hypot(*d))
            if length < 45.0:  # edge-on: ticks would pile up
                axis.set_ticks([])
                axis.label.set_visible(False)
                continue
            c = abs(d[0]) / length
            room = 30.0 * c + 13.0 * (1 - c) + 10.0  # px per tick label along the axis
            axis.set_major_locator(MaxNLocator(nbins=max(1, int(length / room)),
                                               steps=[1, 2, 2.5, 5, 10]))
    for _ in range(6):
        pairs = overlapping_texts(fig, pad=0.5)
        if not pairs:
            break
        ticks = _tick_owner(axes)
        drop: dict[Any, set[float]] = {}
        for a, b in pairs:
            for t in (a, b):
                if t in ticks:
                    axis, v = ticks[t]
                    drop.setdefault(axis, set()).add(v)
                    break  # one of the two is enough
            else:  # two non-tick texts (axis labels): hide the axis label of the pair
                for t in (a, b):
                    if any(t is axis.label for ax in axes for axis in _axes_of(ax)):
                        t.set_visible(False)
                        break
        for axis, vals in drop.items():
            lo, hi = sorted(axis.get_view_interval())
            keep = [v for v in axis.get_majorticklocs() if lo <= v <= hi and v not in vals]
            axis.set_ticks(keep)


def _tick_owner(axes: Sequence) -> dict:
    out = {}
    for ax in axes:
        for axis in _axes_of(ax):
            locs = axis.get_majorticklocs()
            for v, tick in zip(locs, axis.get_major_ticks(len(locs))):
                out[tick.label1] = (axis, float(v))
                out[tick.label2] = (axis, float(v))
    return out


def _place_labels(fig, ax, labels: Sequence[_Label]) -> list:
    """Write each label near its anchor without overlapping any other text of the figure:
    the first free spot along its preferred direction (then turning away from it, then
    further out), inside the axes when there is room, with a leader line from the anchor
    when the label sits away from it.  Returns the text artists."""
    from matplotlib.lines import Line2D

    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    fw, fh = fig.bbox.width, fig.bbox.height
    taken = [t.get_window_extent(r) for t in drawn_texts(fig)]
    frame = ax.get_window_extent(r)
    pt = fig.dpi / 72.0
    out = []
    turns = [0, 25, -25, 50, -50, 80, -80, 110, -110, 145, -145, 180]
    for lab in labels:
        a = _display(ax, lab.anchor)[0]
        tip = _display(ax, lab.anchor + lab.direction)[0] - a
        n = float(np.hypot(*tip))
        d0 = tip / n if n > 1e-6 else np.array([0.0, 1.0])
        t = fig.text(0, 0, lab.text, color=lab.color, fontsize=lab.fontsize, ha="center",
                     va="center", style="italic" if lab.italic else "normal", zorder=20,
                     bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none",
                           "alpha": 0.75})
        best = None
        for dist in (10, 18, 28, 40, 55, 75):
            for inside in (True,):
                for turn in turns:
                    th = math.radians(turn)
                    u = np.array([d0[0] * math.cos(th) - d0[1] * math.sin(th),
                                  d0[0] * math.sin(th) + d0[1] * math.cos(th)])
                    t.set_position((0.0, 0.0))
                    w = t.get_window_extent(r)
                    half = np.array([w.width, w.height]) / 2 + 2 * pt
                    # centre far enough along u that the box clears the anchor by ``dist``
                    reach = float(np.min(np.where(np.abs(u) > 1e-9,
                                                  half / np.maximum(np.abs(u), 1e-9), np.inf)))
                    c = a + (dist * pt + reach) * u
                    t.set_position((c[0] / fw, c[1] / fh))
                    bb = t.get_window_extent(r).padded(2 * pt)
                    if inside and not (frame.x0 <= bb.x0 and bb.x1 <= frame.x1
                                       and frame.y0 <= bb.y0 and bb.y1 <= frame.y1):
                        continue
                    if not any(_overlap(bb, o) for o in taken):
                        best = c
                        break
                if best is not None:
                    break
            if best is not None:
                break
        if best is None:  # no free spot inside the axes: the first free one anywhere
            for dist in (10, 28, 55, 90, 130):
                for turn in turns:
                    th = math.radians(turn)
                    u = np.array([d0[0] * math.cos(th) - d0[1] * math.sin(th),
                                  d0[0] * math.sin(th) + d0[1] * math.cos(th)])
                    c = a + dist * pt * u + u * 20 * pt
                    t.set_position((c[0] / fw, c[1] / fh))
                    bb = t.get_window_extent(r).padded(2 * pt)
                    if not any(_overlap(bb, o) for o in taken):
                        best = c
                        break
                if best is not None:
                    break
        if best is None:
            best = a + 30 * pt * d0
        t.set_position((best[0] / fw, best[1] / fh))
        bb = t.get_window_extent(r)
        taken.append(bb.padded(2 * pt))
        # leader: anchor -> the nearest point of the label's box
        near = np.clip(a, [bb.x0, bb.y0], [bb.x1, bb.y1])
        if np.hypot(*(near - a)) > 6 * pt:
            fig.add_artist(Line2D([a[0] / fw, near[0] / fw], [a[1] / fh, near[1] / fh],
                                  transform=fig.transFigure, color=lab.color, lw=0.6,
                                  alpha=0.8, zorder=19))
        out.append(t)
    return out


def _scene_labels(ax, s: Scene) -> list[_Label]:
    """Finger names (merged when their contacts are closer than a label on screen), the palm
    frame's axes and the force scale, for :func:`_place_labels`."""
    labels = []
    scr = _display(ax, s.contact_points)
    for g in label_groups(s, scr, size=1.5 * 8.0 * ax.figure.dpi / 72.0):
        anchor = s.contact_points[g].mean(axis=0)
        out = -_unit(s.contact_normals[g].mean(axis=0))
        labels.append(_Label(anchor, out * s.L, _group_name(s, g), "#303030", italic=True))
    R, t = s.X_WH[:3, :3], s.X_WH[:3, 3]
    ell = _frame_length(s)
    names = ("$x_H$", "$y_H$") if s.planar else ("$x_H$", "$y_H$", "$z_H$")
    for i, lab in enumerate(names):
        labels.append(_Label(t + ell * R[:, i], R[:, i] * s.L, lab, COLORS["frame"]))
    return labels


def _frame_length(s: Scene) -> float:
    return (0.35 if s.planar else 0.4) * s.L


def _scale_anchor(ax, s: Scene, length: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where to draw the force-scale arrow: start [mm], screen-right and screen-up unit
    vectors (world).  In the corner of the view with the least drawn around it."""
    if s.planar:
        right, up = np.array([1.0, 0, 0]), np.array([0, 1.0, 0])
    else:
        el, az = math.radians(ax.elev), math.radians(ax.azim)
        right = np.array([-math.sin(az), math.cos(az), 0.0])
        up = np.array([-math.sin(el) * math.cos(az), -math.sin(el) * math.sin(az),
                       math.cos(el)])
    pts = _dense_points(s)
    u, v = pts @ right, pts @ up
    lo_u, hi_u, lo_v, hi_v = u.min(), u.max(), v.min(), v.max()
    w, h = length, 0.18 * (hi_v - lo_v)
    best, start = None, None
    for cu in (lo_u, hi_u - w):
        for cv in (lo_v, hi_v - h):
            n = int(np.sum((u >= cu - 0.1 * w) & (u <= cu + 1.1 * w) & (v >= cv) & (v <= cv + h)))
            if best is None or n < best:
                best, start = n, (cu, cv + 0.3 * h)
    depth = float(np.mean(pts @ np.cross(right, up)))
    p0 = start[0] * right + start[1] * up + depth * np.cross(right, up)
    if s.planar:
        p0[2] = 0.0
    return p0, right, up


def _draw_force_scale(ax, s: Scene) -> _Label | None:
    """The reference arrow ("1 N" or another round force) in this view; its label."""
    ref, length = force_reference(s)
    if length <= 0:
        return None
    p0, right, up = _scale_anchor(ax, s, length)
    v = length * right
    if s.planar:
        ax.annotate("", xy=(p0[0] + v[0], p0[1] + v[1]), xytext=(p0[0], p0[1]),
                    arrowprops={"arrowstyle": "-|>", "color": COLORS["force"], "lw": 2.0,
                                "shrinkA": 0, "shrinkB": 0, "mutation_scale": 12}, zorder=8)
    else:
        ax.quiver(*p0, *v, color=COLORS["force"], lw=2.0, arrow_length_ratio=0.25, zorder=8)
    return _Label(p0 + 0.5 * v, up * s.L, f"force scale: {_force_text(ref)}", COLORS["force"])


def _draw_displacements(ax, s: Scene) -> None:
    """A marker at each grasping fingertip x^g and a short arrow from x^t to it."""
    xt = s.fingertips_grasp - s.displacements
    for a, b in zip(xt, s.fingertips_grasp):
        if s.planar:
            if np.linalg.norm(b - a) > 1e-3 * s.L:
                ax.annotate("", xy=(b[0], b[1]), xytext=(a[0], a[1]),
                            arrowprops={"arrowstyle": "-|>", "color": COLORS["grasp"],
                                        "lw": 1.2, "shrinkA": 0, "shrinkB": 0,
                                        "mutation_scale": 8}, zorder=7.5)
            ax.plot([b[0]], [b[1]], ls="none", marker="D", ms=4.5, mfc=COLORS["grasp"],
                    mec="black", mew=0.6, zorder=9.5)
        else:
            if np.linalg.norm(b - a) > 1e-3 * s.L:
                ax.quiver(*a, *(b - a), color=COLORS["grasp"], lw=1.2, arrow_length_ratio=0.3,
                          zorder=7.5)
            ax.plot(*np.column_stack([b]), ls="none", marker="D", ms=4.5, mfc=COLORS["grasp"],
                    mec="black", mew=0.6, zorder=9.5)


def _draw_forces(ax, s: Scene, sc: float) -> None:
    sets = [(s.forces, COLORS["force"], "-", 2.0)]
    if s.simulated and s.replay is not None and s.replay.settled_forces is not None:
        sets.append((s.replay.settled_forces, COLORS["settled"], "--", 1.6))
    for forces, color, ls, lw in sets:
        for p, f in zip(s.contact_points, forces):
            if not (sc > 0 and np.linalg.norm(f) > 0):
                continue
            if s.planar:
                ax.annotate("", xy=(p[0] + sc * f[0], p[1] + sc * f[1]), xytext=(p[0], p[1]),
                            arrowprops={"arrowstyle": "-|>", "color": color, "lw": lw,
                                        "ls": ls, "shrinkA": 0, "shrinkB": 0,
                                        "mutation_scale": 12}, zorder=8)
            else:
                ax.quiver(*p, *(sc * f), color=color, lw=lw, ls=ls, arrow_length_ratio=0.25,
                          zorder=8)


def _draw_planar(ax, s: Scene) -> None:
    from matplotlib.patches import Polygon

    o = s.object_outline
    ax.add_patch(Polygon(o[:, :2], closed=True, facecolor=COLORS["object"],
                         edgecolor=COLORS["object_edge"], lw=1.2, zorder=1))
    # friction cones (2D wedges) and forces
    cl, sc = _cone_length(s), _force_scale(s)
    alpha = math.atan(s.mu)
    for p, m in zip(s.contact_points, s.contact_normals):
        t = _tangent2(m)
        a = p + cl * (math.cos(alpha) * m + math.sin(alpha) * t)
        b = p + cl * (math.cos(alpha) * m - math.sin(alpha) * t)
        ax.add_patch(Polygon(np.array([p[:2], a[:2], b[:2]]), closed=True,
                             facecolor=COLORS["cone"], edgecolor=COLORS["cone"], alpha=0.45,
                             lw=0.8, zorder=2))
    if len(s.palm) >= 2:
        ax.plot(s.palm[:, 0], s.palm[:, 1], color=COLORS["palm"], lw=6, solid_capstyle="round",
                zorder=3)
    _draw_hand(ax, s)
    _draw_forces(ax, s, sc)
    ax.plot(s.contact_points[:, 0], s.contact_points[:, 1], ls="none", marker="o", ms=5,
            mfc="white", mec=COLORS["contact"], mew=1.5, zorder=9)
    _draw_displacements(ax, s)
    R, t = s.X_WH[:3, :3], s.X_WH[:3, 3]
    ell = _frame_length(s)
    for i in (0, 1):
        e = t + ell * R[:, i]
        ax.annotate("", xy=(e[0], e[1]), xytext=(t[0], t[1]),
                    arrowprops={"arrowstyle": "-|>", "color": COLORS["frame"], "lw": 1.3,
                                "shrinkA": 0, "shrinkB": 0, "mutation_scale": 9}, zorder=10)
    lo, hi = _bounds(s)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("y [mm]")
    ax.grid(True, lw=0.4, alpha=0.5)


def _draw_hand(ax, s: Scene) -> None:
    """The three configurations, touching (widest) at the bottom, grasping over it, reference
    (thin, dashed) on top: where they coincide they read as nested strokes."""
    for z, name in enumerate(_DRAW_ORDER):
        lw, ls, ms = _STYLE[name]
        for poly, jt in zip(s.fingers[name], s.joints[name]):
            ax.plot(*poly.T[: 2 if s.planar else 3], color=COLORS[name], lw=lw, ls=ls,
                    solid_capstyle="round", zorder=4 + z)
            ax.plot(*jt.T[: 2 if s.planar else 3], ls="none", marker="o", ms=ms, mfc="white",
                    mec=COLORS[name], mew=1.2, zorder=4.5 + z)
    for poly in s.settled_fingers or []:  # show --simulated: the replay's settled hand
        ax.plot(*poly.T[: 2 if s.planar else 3], color=COLORS["settled"], lw=1.3,
                ls=(0, (2, 1.5)), marker="o", ms=2.5, zorder=7)


def _unit(v: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v / n if n > 0 else v


def _hand_axes(s: Scene) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World unit vectors (a, n, b): palm -> fingertips, the palm's normal toward the side the
    fingers close on, and lateral b = a × n (the axis the fingers flex about)."""
    palm_c = s.palm.mean(axis=0) if len(s.palm) else s.X_WH[:3, 3]
    a = _unit(s.contact_points.mean(axis=0) - palm_c)
    if len(s.palm) >= 3:
        n = np.linalg.svd(s.palm - palm_c, full_matrices=False)[2][-1]
    elif len(s.contact_points) >= 3:
        n = np.linalg.svd(s.contact_points - s.contact_points.mean(axis=0),
                          full_matrices=False)[2][-1]
    else:
        n = _basis(a)[0]
    n = _unit(n - (n @ a) * a)
    # the fingers close on the palm's inner side: where the contacts lie relative to the palm
    if (s.contact_points.mean(axis=0) - palm_c) @ n < 0 and len(s.palm) >= 3:
        n = -n
    if not np.all(np.isfinite(n)) or np.linalg.norm(n) < 0.5:
        n = _basis(a)[0]
    return a, n, _unit(np.cross(a, n))


def view_angles(s: Scene, count: int = 3) -> list[tuple[float, float, str]]:
    """(elev, azim, title) view directions [deg] for a spatial scene, from the hand's axes
    (:func:`_hand_axes`): 1. side view along the flexion axis (shows the three configurations'
    curl, like the paper's Fig. 4); 2. facing the palm's inner side, with the object in front;
    3. oblique, from the fingertips' side.  matplotlib keeps world z up.  Elevations are kept
    in [12, 65] deg in absolute value, so that no world axis is seen exactly edge-on (its
    ticks would pile up)."""

    def ea(v: np.ndarray) -> tuple[float, float]:
        v = _unit(v)
        elev = math.degrees(math.asin(float(np.clip(v[2], -1, 1))))
        # further down than -15 deg matplotlib's labels turn over; near 0 the z axis' ticks
        # stay readable but x and y lie in one screen line
        elev = float(np.clip(elev, -15.0, 65.0))
        if abs(elev) < 12.0:
            elev = 12.0 if elev >= 0 else -12.0
        return elev, math.degrees(math.atan2(v[1], v[0]))

    a, n, b = _hand_axes(s)
    views = [(*ea(b + 0.15 * n), "side (along the flexion axis)"),
             (*ea(n + 0.25 * b - 0.2 * a), "facing the palm"),
             (*ea(a + 0.7 * n + 0.7 * b), "oblique, from the fingertips")]
    return views[:count]


def _projected_aspect(lo: np.ndarray, hi: np.ndarray, elev: float, azim: float) -> float:
    """Height / width of the box [lo, hi] seen orthographically from (elev, azim) [deg]."""
    el, az = math.radians(elev), math.radians(azim)
    right = np.array([-math.sin(az), math.cos(az), 0.0])
    up = np.array([-math.sin(el) * math.cos(az), -math.sin(el) * math.sin(az), math.cos(el)])
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                        for z in (lo[2], hi[2])])
    w = np.ptp(corners @ right)
    return float(np.ptp(corners @ up) / w) if w > 0 else 1.0


def _panel_height(s: Scene, views: Sequence[tuple[float, float, str]], width: float) -> float:
    """Figure height [in] for 3D panels ``width`` wide: tall enough for the tallest view."""
    lo, hi = _bounds(s, margin=0.02)
    aspect = max(_projected_aspect(lo, hi, el, az) for el, az, _ in views)
    return float(np.clip(width * aspect * 1.0 + 0.6, 2.8, 1.3 * width))


def _set_axes3d(ax, lo: np.ndarray, hi: np.ndarray) -> None:
    """Equal scale on the three axes with a box fitted to the data (not a cube)."""
    ext = np.maximum(hi - lo, 0.05 * float(np.max(hi - lo)))
    ctr = 0.5 * (lo + hi)
    ax.set_xlim(ctr[0] - ext[0] / 2, ctr[0] + ext[0] / 2)
    ax.set_ylim(ctr[1] - ext[1] / 2, ctr[1] + ext[1] / 2)
    ax.set_zlim(ctr[2] - ext[2] / 2, ctr[2] + ext[2] / 2)
    ax.set_box_aspect(tuple(ext), zoom=1.1)
    ax.set_proj_type("ortho")
    ax.set_xlabel("x [mm]", labelpad=0, fontsize=8)
    ax.set_ylabel("y [mm]", labelpad=0, fontsize=8)
    ax.set_zlabel("z [mm]", labelpad=0, fontsize=8)
    ax.tick_params(labelsize=6.5, pad=-1)
    for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
        axis.set_pane_color((0.97, 0.97, 0.97, 1.0))
        axis._axinfo["grid"]["linewidth"] = 0.4


def _draw_spatial(ax, s: Scene, elev: float, azim: float) -> None:
    """One 3D view.  Drawn in a fixed order (object, cones, palm, hand, forces, markers) rather
    than depth-sorted: forces and fingertips stay visible through the (transparent) object."""
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    ax.computed_zorder = False
    X, Y, Z = s.object_outline
    ax.plot_surface(X, Y, Z, color=COLORS["object"], alpha=0.22, linewidth=0.2,
                    edgecolor=COLORS["object_edge"], rstride=4, cstride=4, shade=True,
                    antialiased=True, zorder=1)
    cl, sc = _cone_length(s), _force_scale(s)
    for p, m in zip(s.contact_points, s.contact_normals):
        cx, cy, cz = cone_surface(p, m, s.mu, cl)
        ax.plot_surface(cx, cy, cz, color=COLORS["cone"], alpha=0.35, linewidth=0,
                        shade=False, zorder=2)
    if len(s.palm) >= 3:
        ax.add_collection3d(Poly3DCollection([s.palm], facecolor=COLORS["palm"], alpha=0.55,
                                             edgecolor=COLORS["palm_edge"], lw=1.0, zorder=3))
    elif len(s.palm) == 2:
        ax.plot(*s.palm.T, color=COLORS["palm"], lw=5, zorder=3)
    _draw_hand(ax, s)
    _draw_forces(ax, s, sc)
    ax.plot(*s.contact_points.T, ls="none", marker="o", ms=5, mfc="white",
            mec=COLORS["contact"], mew=1.4, zorder=9)
    _draw_displacements(ax, s)
    R, t = s.X_WH[:3, :3], s.X_WH[:3, 3]
    ell = _frame_length(s)
    for i in range(3):
        ax.quiver(*t, *(ell * R[:, i]), color=COLORS["frame"], lw=1.2,
                  arrow_length_ratio=0.2, zorder=10)
    lo, hi = _bounds(s, margin=0.02)
    _set_axes3d(ax, lo, hi)
    ax.view_init(elev=elev, azim=azim)


def _footer(fig, axes: list, handles: list, text: str, ncol: int) -> None:
    """The colour-code legend right under the panels, and the caption under the legend."""
    from matplotlib.transforms import Bbox

    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    inv = fig.transFigure.inverted()
    boxes = [ax.get_tightbbox(r) for ax in axes]
    if axes and getattr(axes[0], "name", "") == "3d":
        boxes = [ax.get_window_extent(r) for ax in axes]  # 3D tight boxes are far too loose
        boxes += [t.get_window_extent(r) for t in drawn_texts(fig)]
    bb = Bbox.union(boxes).transformed(inv)
    leg = fig.legend(handles=handles, loc="upper center", ncol=ncol, fontsize=8.5,
                     frameon=False, bbox_to_anchor=(0.5 * (bb.x0 + bb.x1), bb.y0 - 0.005),
                     bbox_transform=fig.transFigure, columnspacing=1.4, handlelength=2.4)
    fig.canvas.draw()
    lb = leg.get_window_extent(r).transformed(inv)
    fig.text(0.5 * (bb.x0 + bb.x1), lb.y0 - 0.01, text, ha="center", va="top", fontsize=8.5,
             transform=fig.transFigure, linespacing=1.4)


def _with_replay(s: Scene, held: Mapping[int, bool] | None,
                 replays: Mapping[int, Replay] | None, simulated: bool,
                 hand: HandModel | None = None) -> Scene:
    if replays is not None and s.rank in replays:
        r = replays[s.rank]
        s = s._replace(held=r.held, replay=r, simulated=simulated)
        if simulated and hand is not None and r.q_settled is not None \
                and r.object_pose is not None:
            s = s._replace(settled_fingers=_settled_fingers(s, hand, r))
        return s
    if held is not None and s.rank in held:
        return s._replace(held=bool(held[s.rank]))
    return s


def _settled_fingers(s: Scene, hand: HandModel, r: Replay) -> list[np.ndarray]:
    """The replay's settled hand, finger polylines (chain points, then the contact point) in
    the settled object's frame [mm]: the hand as the object sees it (the palm is fixed in the
    world, the object moved by ``drift``)."""
    X_WH = s.X_WH.copy()
    X_WH[:3, 3] /= MM
    q = np.asarray(r.q_settled, dtype=float)
    chain = _world(X_WH, hand.chain_points(q))
    tips = _world(X_WH, hand.contact_points(q))
    R, p = r.object_pose[:3, :3], r.object_pose[:3, 3]
    to_object = lambda P: (P - p) @ R * MM  # noqa: E731  (R^T (P − p) per row)
    return [to_object(np.vstack([chain[hand.chain_finger == c], tips[c]]))
            for c in range(hand.n_fingers)]


def draw_results(results: Results, spec: ProblemSpec, path: str | Path, *, rank: int = 0,
                 count: int | None = None, views: int = 3,
                 held: Mapping[int, bool] | None = None,
                 replays: Mapping[int, Replay] | None = None,
                 simulated: bool = False) -> Path:
    """Draw stored solution ``rank``, or the ``count`` best side by side, into ``path``.

    The format follows the suffix (.png, .svg, .pdf, .jpg).  Planar problems: one 2D panel per
    solution (paper Fig. 4).  Spatial: ``views`` view angles of one solution side by side
    (paper Fig. 5), or one oblique view per solution with ``count``.  The file is written
    atomically.  held: /solutions row -> the MuJoCo replay's verdict; replays: row -> the
    replay's :class:`Replay` (held flag, worst push: in the caption); simulated: also draw the
    replay's settled forces.  No two texts of the figure overlap (:func:`overlapping_texts`).
    Returns the path.
    """
    plt = _pyplot()
    fig = figure_results(results, spec, rank=rank, count=count, views=views, held=held,
                         replays=replays, simulated=simulated)
    try:
        return _save(fig, Path(path))
    finally:
        plt.close(fig)


def figure_results(results: Results, spec: ProblemSpec, *, rank: int = 0,
                   count: int | None = None, views: int = 3,
                   held: Mapping[int, bool] | None = None,
                   replays: Mapping[int, Replay] | None = None, simulated: bool = False):
    """The matplotlib figure :func:`draw_results` saves (the caller closes it)."""
    plt = _pyplot()
    hand, surface = _runtime(spec)
    if count is None:
        scenes = [scene_from_results(results, spec, rank, hand, surface)]
    else:
        k = min(int(count), results.n_solutions)
        scenes = [scene_from_results(results, spec, r, hand, surface) for r in range(k)]
    scenes = [_with_replay(s, held, replays, simulated, hand) for s in scenes]
    s0 = scenes[0]
    panels: list[tuple[Any, Scene, bool]] = []  # (axes, scene, with finger/frame labels)
    if count is None:
        if s0.planar:
            fig, ax = plt.subplots(figsize=(6.4, 6.0))
            _draw_planar(ax, s0)
            ax.set_title(f"{s0.name}: rank {s0.rank}", fontsize=11)
            panels.append((ax, s0, True))
        else:
            vs = view_angles(s0, views)
            w = 5.0
            fig = plt.figure(figsize=(w * len(vs), _panel_height(s0, vs, w)))
            for i, (el, az, title) in enumerate(vs):
                ax = fig.add_subplot(1, len(vs), i + 1, projection="3d")
                _draw_spatial(ax, s0, el, az)
                ax.set_title(f"{title}\n(elev {el:.0f}°, azim {az:.0f}°)", fontsize=9)
                panels.append((ax, s0, True))
            fig.subplots_adjust(left=0.0, right=1.0, wspace=0.0, top=0.9, bottom=0.05)
        text = caption(s0, width=120 if len(panels) > 1 else 95)
    else:
        k = len(scenes)
        cols = min(k, 4 if s0.planar else 3)
        rows = math.ceil(k / cols)
        w, h = (4.0, 3.9) if s0.planar else (4.4, 4.4)
        fig = plt.figure(figsize=(w * cols, h * rows + 0.3))
        for i, s in enumerate(scenes):
            if s.planar:
                ax = fig.add_subplot(rows, cols, i + 1)
                _draw_planar(ax, s)
            else:
                ax = fig.add_subplot(rows, cols, i + 1, projection="3d")
                el, az, _ = view_angles(s, 3)[2]
                _draw_spatial(ax, s, el, az)
            tau = np.abs(s.torques[np.concatenate(s.finger_joints)])
            mark = "" if s.held is None else (" · HELD" if s.held else " · not held")
            ax.set_title(f"rank {s.rank} (restart {s.restart}){mark}\n{_objective_text(s)}, "
                         f"viol {s.max_violation:.1g}, |τ| ∈ [{tau.min():.3g}, {tau.max():.3g}]"
                         " N·m", fontsize=8)
            panels.append((ax, s, i == 0))
        fig.tight_layout()
        text = (f"{s0.name}: the {k} best of {results.n_solutions} stored solutions "
                f"({s0.contact_model}, μ = {s0.mu:g})")
        if count > results.n_solutions:
            text += f"; {count} requested"
    axes = [p[0] for p in panels]
    if not s0.planar:
        _tidy_ticks3d(fig, axes)
    for ax, s, full in panels:
        labels = _scene_labels(ax, s) if full else []
        scale = _draw_force_scale(ax, s)
        if scale is not None:
            labels.append(scale)
        _place_labels(fig, ax, labels)
    _footer(fig, axes, _legend_handles(s0), text,
            ncol=3 if (s0.planar and len(axes) == 1) else 4 + (len(axes) > 2))
    return fig


# --------------------------------------------------------------------------------------------
# plotly


def _plotly():
    try:
        import plotly.graph_objects as go
    except ImportError:  # pragma: no cover - depends on the environment
        raise KinegraspError("show --html: expected plotly to be installed, got none "
                             "(pip install 'kinegrasp_cli[plot]')") from None
    return go


def _grid_mesh(grid: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Triangles of a (3, A, B) grid of points: vertices (A·B, 3) and index arrays i, j, k."""
    _, A, B = grid.shape
    v = grid.reshape(3, -1).T
    a, b = np.meshgrid(np.arange(A - 1), np.arange(B - 1), indexing="ij")
    p00 = (a * B + b).ravel()
    p01, p10, p11 = p00 + 1, p00 + B, p00 + B + 1
    return v, np.concatenate([p00, p01]), np.concatenate([p10, p11]), np.concatenate([p11, p10])


HTML_LABELS = {"touch": "touching q<sup>t</sup>", "grasp": "grasping q<sup>g</sup>",
               "ref": "reference q<sup>r</sup>"}


def _hover(planar: bool, what: str = "%{text}") -> str:
    """A hover template with units: the point's name, then its coordinates [mm]."""
    xyz = "x %{x:.2f} mm, y %{y:.2f} mm" + ("" if planar else ", z %{z:.2f} mm")
    return f"{what}<br>{xyz}<extra></extra>"


def html_title(s: Scene) -> str:
    """The page's ``<title>``."""
    return f"kinegrasp · {s.name} · rank {s.rank}"


def _html_arrow(go, s: Scene, p: np.ndarray, e: np.ndarray, color: str, width: float,
                name: str, group: str, show: bool, hover: str, dash: str = "solid"):
    """A force-like arrow p -> e as traces (a line, and an arrowhead: a cone in 3D, an
    arrow marker in 2D), in legend group ``group``: the legend toggles it."""
    traces = []
    if s.planar:
        traces.append(go.Scatter(
            x=[p[0], e[0]], y=[p[1], e[1]], mode="lines+markers",
            line={"color": color, "width": width, "dash": dash},
            marker={"symbol": "arrow", "size": [0, 14], "angleref": "previous",
                    "color": color}, legendgroup=group, showlegend=show, name=name,
            text=[hover, hover], hovertemplate=_hover(True)))
    else:
        d = e - p
        traces.append(go.Scatter3d(
            x=[p[0], e[0]], y=[p[1], e[1]], z=[p[2], e[2]], mode="lines",
            line={"color": color, "width": width, "dash": dash}, legendgroup=group,
            showlegend=show, name=name, text=[hover, hover], hovertemplate=_hover(False)))
        traces.append(go.Cone(
            x=[e[0]], y=[e[1]], z=[e[2]], u=[d[0]], v=[d[1]], w=[d[2]], sizemode="absolute",
            sizeref=0.1 * s.L, anchor="tip", showscale=False, legendgroup=group,
            colorscale=[[0, color], [1, color]], name=name, showlegend=False,
            hovertemplate=f"{hover}<extra></extra>"))
    return traces


def figure_html(s: Scene):
    """The plotly figure of a scene: the PNG's content, each element a trace in a legend group
    (configurations, forces, cones, palm and frame, labels toggle from the legend)."""
    go = _plotly()
    fig = go.Figure()
    cl, sc = _cone_length(s), _force_scale(s)
    planar = s.planar
    Scatter = go.Scatter if planar else go.Scatter3d

    def xyz(P: np.ndarray) -> dict:
        P = np.atleast_2d(P)
        d = {"x": P[:, 0], "y": P[:, 1]}
        if not planar:
            d["z"] = P[:, 2]
        return d

    if planar:
        o = s.object_outline
        fig.add_trace(go.Scatter(x=o[:, 0], y=o[:, 1], fill="toself", mode="lines",
                                 line={"color": COLORS["object_edge"]},
                                 fillcolor=COLORS["object"], name="object", hoverinfo="skip"))
        alpha = math.atan(s.mu)
        for c, (p, m) in enumerate(zip(s.contact_points, s.contact_normals)):
            t = _tangent2(m)
            a = p + cl * (math.cos(alpha) * m + math.sin(alpha) * t)
            b = p + cl * (math.cos(alpha) * m - math.sin(alpha) * t)
            w = np.array([p, a, b, p])
            fig.add_trace(go.Scatter(x=w[:, 0], y=w[:, 1], fill="toself", mode="lines",
                                     line={"color": COLORS["cone"], "width": 1},
                                     fillcolor="rgba(253,174,97,0.45)", legendgroup="cone",
                                     showlegend=c == 0, name=f"friction cone (μ = {s.mu:g})",
                                     hoverinfo="skip"))
        fig.add_trace(go.Scatter(x=s.palm[:, 0], y=s.palm[:, 1], mode="lines",
                                 line={"color": COLORS["palm"], "width": 10}, name="palm",
                                 legendgroup="palm", text=["palm"] * len(s.palm),
                                 hovertemplate=_hover(True)))
    else:
        v, i, j, k = _grid_mesh(s.object_outline)
        fig.add_trace(go.Mesh3d(x=v[:, 0], y=v[:, 1], z=v[:, 2], i=i, j=j, k=k,
                                color=COLORS["object"], opacity=0.3, name="object",
                                showlegend=True, flatshading=False, hoverinfo="skip"))
        for c, (p, m) in enumerate(zip(s.contact_points, s.contact_normals)):
            cv, ci, cj, ck = _grid_mesh(cone_surface(p, m, s.mu, cl))
            fig.add_trace(go.Mesh3d(x=cv[:, 0], y=cv[:, 1], z=cv[:, 2], i=ci, j=cj, k=ck,
                                    color=COLORS["cone"], opacity=0.4, legendgroup="cone",
                                    showlegend=c == 0, name=f"friction cone (μ = {s.mu:g})",
                                    hoverinfo="skip"))
        if len(s.palm) >= 3:
            P = s.palm
            fig.add_trace(go.Mesh3d(x=P[:, 0], y=P[:, 1], z=P[:, 2],
                                    i=[0] * (len(P) - 2), j=list(range(1, len(P) - 1)),
                                    k=list(range(2, len(P))), color=COLORS["palm"],
                                    opacity=0.6, name="palm", legendgroup="palm",
                                    showlegend=True, hoverinfo="skip"))
    for name in _DRAW_ORDER:
        width = {"touch": 12, "grasp": 5, "ref": 3} if not planar else \
            {"touch": 7, "grasp": 3.5, "ref": 2}
        for c, poly in enumerate(s.fingers[name]):
            fig.add_trace(Scatter(
                **xyz(poly), mode="lines+markers",
                line={"color": COLORS[name], "width": width[name],
                      "dash": "dash" if name == "ref" else "solid"},
                marker={"size": {"touch": 6, "grasp": 4.5, "ref": 3.5}[name] + (2 if planar else 0),
                        "color": "white", "line": {"color": COLORS[name], "width": 2}},
                legendgroup=name, showlegend=c == 0, name=HTML_LABELS[name],
                # the wide touching line half transparent: WebGL draws it after the opaque
                # grasping line, which then shows through where the two coincide
                opacity=0.8 if (name == "touch" and not planar) else 1.0,
                text=[f"{s.finger_names[c]}, {PLAIN_LABELS[name]}"] * len(poly),
                hovertemplate=_hover(planar)))
    # fingertip displacement x^t -> x^g (the contact springs' deflection)
    d = s.displacements
    xt = s.fingertips_grasp - d
    for c in range(len(s.finger_names)):
        msg = (f"{s.finger_names[c]}: x<sup>g</sup> − x<sup>t</sup> = "
               f"{np.linalg.norm(d[c]):.3g} mm ({s.depths[c]:+.3g} mm into the object)")
        fig.add_trace(Scatter(
            **xyz(np.vstack([xt[c], s.fingertips_grasp[c]])), mode="lines+markers",
            line={"color": COLORS["grasp"], "width": 3},
            marker={"symbol": "diamond", "size": [0, 7 if planar else 4],
                    "color": COLORS["grasp"], "line": {"color": "black", "width": 1}},
            legendgroup="tip", showlegend=c == 0, name="fingertip x<sup>t</sup> → x<sup>g</sup>",
            text=[msg, msg], hovertemplate=_hover(planar)))
    # forces, the settled forces (--simulated), the force scale
    for c, (p, f) in enumerate(zip(s.contact_points, s.forces)):
        msg = (f"{s.finger_names[c]}: force on object |f| = {np.linalg.norm(f):.3g} N, "
               f"normal {s.normal_forces[c]:.3g} N")
        for t in _html_arrow(go, s, p, p + sc * f, COLORS["force"], 6 if not planar else 3,
                             "contact force on object", "force", c == 0, msg):
            fig.add_trace(t)
    if s.simulated and s.replay is not None and s.replay.settled_forces is not None:
        for c, (p, f) in enumerate(zip(s.contact_points, s.replay.settled_forces)):
            msg = f"{s.finger_names[c]}: settled force (MuJoCo) |f| = {np.linalg.norm(f):.3g} N"
            for t in _html_arrow(go, s, p, p + sc * f, COLORS["settled"], 4 if not planar else 2,
                                 "settled force (MuJoCo)", "settled", c == 0, msg, dash="dash"):
                fig.add_trace(t)
    for c, poly in enumerate(s.settled_fingers or []):
        fig.add_trace(Scatter(
            **xyz(poly), mode="lines+markers",
            line={"color": COLORS["settled"], "width": 3 if not planar else 2, "dash": "dot"},
            marker={"size": 3, "color": COLORS["settled"]}, legendgroup="settled_hand",
            showlegend=c == 0, name="settled hand (MuJoCo)",
            text=[f"{s.finger_names[c]}, settled (MuJoCo, object frame)"] * len(poly),
            hovertemplate=_hover(planar)))
    ref, length = force_reference(s)
    if length > 0:
        lo, hi = _bounds(s, margin=0.02)
        p0 = np.array([lo[0], lo[1], hi[2] if not planar else 0.0])
        msg = f"force scale: {_force_text(ref)}"
        for t in _html_arrow(go, s, p0, p0 + np.array([length, 0, 0]), COLORS["force"],
                             6 if not planar else 3, msg, "scale", True, msg):
            fig.add_trace(t)
        fig.add_trace(Scatter(**xyz(p0 + np.array([0.5 * length, 0.08 * s.L, 0])),
                              mode="text", text=[_force_text(ref)], legendgroup="scale",
                              showlegend=False, textfont={"color": COLORS["force"]},
                              hoverinfo="skip"))
    fig.add_trace(Scatter(
        **xyz(s.contact_points), mode="markers",
        marker={"size": 9 if planar else 5, "color": "white",
                "line": {"color": COLORS["contact"], "width": 2}},
        name="contact point s(γ<sub>c</sub>)", legendgroup="contact",
        text=[f"{f}: contact point, normal force {fn:.3g} N" for f, fn in
              zip(s.finger_names, s.normal_forces)], hovertemplate=_hover(planar)))
    # palm frame H
    R, t = s.X_WH[:3, :3], s.X_WH[:3, 3]
    ell = _frame_length(s)
    for a, lab in enumerate(("x", "y") if planar else ("x", "y", "z")):
        e = t + ell * R[:, a]
        fig.add_trace(Scatter(**xyz(np.vstack([t, e, t + 1.25 * ell * R[:, a]])),
                              mode="lines+text", text=["", "", f"{lab}<sub>H</sub>"],
                              line={"color": COLORS["frame"], "width": 4},
                              textfont={"color": COLORS["frame"], "size": 14},
                              legendgroup="frame", showlegend=a == 0, name="palm frame H",
                              hovertemplate=_hover(planar, f"palm frame H, {lab}<sub>H</sub>")))
    # finger labels, merged where contacts are close; a leader line from label to contact
    for gi, g in enumerate(label_groups(s, s.contact_points, 0.15 * s.L)):
        anchor = s.contact_points[g].mean(axis=0)
        out = -_unit(s.contact_normals[g].mean(axis=0))
        at = anchor + 0.35 * s.L * out
        fig.add_trace(Scatter(**xyz(np.vstack([anchor, at])), mode="lines+text",
                              text=["", _group_name(s, g)], textposition="middle center",
                              line={"color": "#606060", "width": 1},
                              textfont={"color": "#303030", "size": 13},
                              legendgroup="labels", showlegend=gi == 0, name="finger names",
                              hoverinfo="skip"))
    axis = lambda name: {"title": f"{name} [mm]", "ticksuffix": ""}  # noqa: E731
    if planar:
        fig.update_yaxes(scaleanchor="x", scaleratio=1, **axis("y"))
        fig.update_xaxes(**axis("x"))
    else:
        fig.update_layout(scene={"aspectmode": "data", "xaxis": axis("x"), "yaxis": axis("y"),
                                 "zaxis": axis("z")})
    title = caption(s, width=150).replace("\n", "<br>")
    n_lines = title.count("<br>") + 1
    fig.update_layout(title={"text": title, "font": {"size": 12}}, template="plotly_white",
                      margin={"l": 10, "r": 10, "t": 24 + 17 * n_lines, "b": 10},
                      legend={"itemsizing": "constant", "groupclick": "togglegroup"})
    return fig


def write_html(results: Results, spec: ProblemSpec, path: str | Path, *,
               rank: int = 0, held: Mapping[int, bool] | None = None,
               replays: Mapping[int, Replay] | None = None, simulated: bool = False) -> Path:
    """Write an interactive, self-contained (plotly.js inline, works offline) HTML view of
    stored solution ``rank``: 3D for spatial problems, 2D (equal axes) for planar ones; the
    same content as the PNG (:func:`figure_html`), a page ``<title>``."""
    import html as html_lib

    hand, surface = _runtime(spec)
    s = _with_replay(scene_from_results(results, spec, rank, hand, surface), held, replays,
                     simulated, hand)
    fig = figure_html(s)
    page = fig.to_html(include_plotlyjs=True, full_html=True)
    title = f"<title>{html_lib.escape(html_title(s))}</title>"
    page = page.replace("<head>", "<head>" + title, 1) if "<head>" in page else title + page
    out = Path(path)
    with _atomic_output(out) as tmp:
        tmp.write_text(page, encoding="utf-8")
    return out


# --------------------------------------------------------------------------------------------
# Sweeps

RESULT_COLUMNS = ("point", "restarts", "feasible", "best_objective", "median_wall_time",
                  "mean_normal_force", "file")
_METRICS = (("feasible_fraction", "feasible fraction"), ("best_objective", "best objective"),
            ("mean_normal_force", "mean contact normal force [N]"))


def sweep_keys(index: Index) -> list[str]:
    """The swept dotted keys of an index: attr ``keys`` when present, else every column that
    is not one of the per-point results (in column order).  Keys that take a single value
    (a one-value grid key overriding the base, e.g. ``solver.restarts: [8]``) are not axes and
    are left out, unless every key is constant."""
    keys = index.attrs.get("keys", index.attrs.get("grid_keys"))
    if keys is not None:
        keys = [str(k) for k in np.atleast_1d(keys)]
        if not all(k in index.columns for k in keys):
            keys = None
    if keys is None:
        keys = [k for k in index.columns if k not in RESULT_COLUMNS]
    varying = [k for k in keys if len({str(v) for v in np.asarray(index.columns[k]).tolist()}) > 1]
    return varying or keys


def _metrics(index: Index) -> dict[str, np.ndarray]:
    cols = index.columns
    P = len(next(iter(cols.values()))) if cols else 0

    def col(name: str) -> np.ndarray:
        if name not in cols:
            return np.full(P, np.nan)
        return np.asarray(cols[name], dtype=float)

    restarts = col("restarts")
    feasible = col("feasible")
    with np.errstate(invalid="ignore", divide="ignore"):
        frac = np.where(restarts > 0, feasible / restarts, np.nan)
    return {"feasible_fraction": frac, "best_objective": col("best_objective"),
            "mean_normal_force": col("mean_normal_force")}


def _levels(values: np.ndarray) -> tuple[list, np.ndarray, list[str]]:
    """Unique values of a key column (sorted), the position of each point, tick labels."""
    vals = np.asarray(values)
    if vals.dtype.kind in "fiu":
        uniq = sorted(set(vals.astype(float).tolist()))
        pos = np.array([uniq.index(float(v)) for v in vals])
        return uniq, pos, [f"{u:g}" for u in uniq]
    strs = [str(v) for v in vals]
    uniq = list(dict.fromkeys(strs))  # keep first-seen order for labels
    pos = np.array([uniq.index(v) for v in strs])
    return uniq, pos, uniq


def _objective_label(index: Index) -> str:
    obj = index.attrs.get("objective")
    unit = {"joint_energy": " [J]", "robust": " [J]", "stiffness_match": " [N·m/rad]"}.get(str(obj), "")
    return f"best objective{unit}"


def plot_sweep(index: Index, path: str | Path) -> Path:
    """Summaries of a sweep index (:func:`kinegrasp_cli.store.read_index`) into ``path``.

    Three panels — feasible fraction (feasible / restarts), best objective, mean contact normal
    force — as line plots over one swept key, heat maps over two (NaN cells: no feasible grasp),
    heat maps of the first two keys in one row per combination of the others for three or more
    (up to 6 rows), and otherwise a table (one row per grid point).  Written atomically.
    """
    plt = _pyplot()
    keys = sweep_keys(index)
    metrics = _metrics(index)
    labels = dict(_METRICS)
    labels["best_objective"] = _objective_label(index)
    P = len(metrics["feasible_fraction"])
    title = str(index.attrs.get("name", index.attrs.get("sweep", "sweep")))
    title = f"{title}: {P} grid points" + (f" over {', '.join(keys)}" if keys else "")
    if P == 0:
        raise KinegraspError("show: expected a sweep index with at least one grid point, "
                             "got none")
    levels = {k: _levels(index.columns[k]) for k in keys}
    rest_combos = 1
    for k in keys[2:]:
        rest_combos *= len(levels[k][0])

    if len(keys) == 0 or (len(keys) >= 3 and rest_combos > 6):
        fig = _sweep_table(plt, index, keys, metrics, labels)
    elif len(keys) == 1:
        uniq, pos, ticks = levels[keys[0]]
        numeric = np.asarray(index.columns[keys[0]]).dtype.kind in "fiu"
        fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
        x = np.asarray(index.columns[keys[0]], dtype=float) if numeric else pos.astype(float)
        order = np.argsort(x, kind="stable")
        for ax, (name, _) in zip(axes, _METRICS):
            y = metrics[name]
            ax.plot(x[order], y[order], "o-", color="#2166ac", lw=1.8, ms=5)
            miss = ~np.isfinite(y)
            if miss.any():
                ax.plot(x[miss], np.full(miss.sum(), 0.04), "x", color="#d7191c", ms=7,
                        mew=2, label="no feasible grasp", transform=ax.get_xaxis_transform(),
                        clip_on=False)
                ax.legend(fontsize=7, loc="best")
            ax.set_xlabel(keys[0])
            ax.set_title(labels[name], fontsize=10)
            if not numeric:
                ax.set_xticks(range(len(ticks)), ticks, rotation=30, ha="right", fontsize=8)
            elif len(uniq) > 2 and min(uniq) > 0 and max(uniq) / min(uniq) > 50:
                ax.set_xscale("log")
            ax.grid(True, lw=0.4, alpha=0.5)
        axes[0].set_ylim(-0.03, 1.03)
        fig.tight_layout()
    else:
        rows = [np.ones(P, dtype=bool)]
        row_titles = [""]
        if len(keys) >= 3:
            import itertools

            rows, row_titles = [], []
            for combo in itertools.product(*[range(len(levels[k][0])) for k in keys[2:]]):
                sel = np.ones(P, dtype=bool)
                for k, lv in zip(keys[2:], combo):
                    sel &= levels[k][1] == lv
                rows.append(sel)
                row_titles.append(", ".join(f"{k} = {levels[k][2][lv]}"
                                            for k, lv in zip(keys[2:], combo)))
        kx, ky = keys[0], keys[1]
        nx, ny = len(levels[kx][0]), len(levels[ky][0])
        cell = max(0.5, min(0.9, 6.0 / max(nx, 1)))
        fig, axes = plt.subplots(len(rows), 3, squeeze=False,
                                 figsize=(3 * max(3.6, cell * nx + 1.6),
                                          len(rows) * max(3.0, cell * ny + 1.3)))
        shared: dict[str, tuple[float, float] | None] = {"feasible_fraction": (0.0, 1.0)}
        for name in ("best_objective", "mean_normal_force"):  # one colour scale for all rows
            v = metrics[name][np.isfinite(metrics[name])]
            shared[name] = (float(v.min()), float(v.max())) if v.size else None
        for r, (sel, rt) in enumerate(zip(rows, row_titles)):
            for ax, (name, _) in zip(axes[r], _METRICS):
                grid = np.full((ny, nx), np.nan)
                for p in np.flatnonzero(sel):
                    grid[levels[ky][1][p], levels[kx][1][p]] = metrics[name][p]
                _heatmap(ax, grid, levels[kx][2], levels[ky][2], kx, ky,
                         vmin_max=shared[name],
                         cmap="viridis" if name == "feasible_fraction" else "magma_r")
                ax.set_title(labels[name] + (f"\n{rt}" if rt else ""), fontsize=9)
        fig.tight_layout()
    fig.suptitle(title, fontsize=11, y=1.02)
    try:
        return _save(fig, Path(path))
    finally:
        plt.close(fig)


def _heatmap(ax, grid: np.ndarray, xt: Sequence[str], yt: Sequence[str], kx: str, ky: str,
             vmin_max: tuple[float, float] | None, cmap: str) -> None:
    import matplotlib.pyplot as plt

    finite = grid[np.isfinite(grid)]
    vmin, vmax = vmin_max if vmin_max else ((finite.min(), finite.max()) if finite.size
                                            else (0.0, 1.0))
    if vmin == vmax:
        vmin, vmax = vmin - 0.5 * abs(vmin or 1), vmax + 0.5 * abs(vmax or 1)
    ax.set_facecolor("#f0f0f0")
    im = ax.imshow(np.ma.masked_invalid(grid), origin="lower", cmap=cmap, vmin=vmin, vmax=vmax,
                   aspect="auto")
    ny, nx = grid.shape
    for yi in range(ny):
        for xi in range(nx):
            v = grid[yi, xi]
            if np.isfinite(v):
                frac = (v - vmin) / (vmax - vmin)
                dark = frac < 0.5 if cmap == "viridis" else frac > 0.5
                ax.text(xi, yi, f"{v:.3g}", ha="center", va="center", fontsize=7,
                        color="white" if dark else "black")
            else:
                ax.text(xi, yi, "none", ha="center", va="center", fontsize=7, color="#7f7f7f")
    ax.set_xticks(range(nx), list(xt), fontsize=8, rotation=30 if nx > 4 else 0)
    ax.set_yticks(range(ny), list(yt), fontsize=8)
    ax.set_xlabel(kx)
    ax.set_ylabel(ky)
    plt.colorbar(im, ax=ax, fraction=0.046, pad=0.03)


def _sweep_table(plt, index: Index, keys: list[str], metrics: dict[str, np.ndarray],
                 labels: dict[str, str]):
    """One row per grid point: its key values, then the three metrics as coloured cells."""
    P = len(metrics["feasible_fraction"])
    point = np.asarray(index.columns.get("point", np.arange(P)))
    row_labels = []
    for p in range(P):
        vals = ", ".join(f"{k.split('.')[-1]}={_fmt_value(index.columns[k][p])}" for k in keys)
        row_labels.append(f"#{point[p]}  {vals}")
    fig, ax = plt.subplots(figsize=(9, max(2.5, 0.28 * P + 1.2)))
    cmaps = ["viridis", "magma_r", "cividis"]
    for col, (name, _) in enumerate(_METRICS):
        v = metrics[name]
        finite = v[np.isfinite(v)]
        lo, hi = ((0.0, 1.0) if name == "feasible_fraction" else
                  ((finite.min(), finite.max()) if finite.size else (0.0, 1.0)))
        norm = (v - lo) / (hi - lo) if hi > lo else np.full(P, 0.5)
        colors = plt.get_cmap(cmaps[col])(np.nan_to_num(norm, nan=0.0))
        colors[~np.isfinite(v)] = (0.94, 0.94, 0.94, 1.0)
        ax.scatter(np.full(P, col), np.arange(P), c=colors, s=420, marker="s")
        for p in range(P):
            ax.text(col, p, f"{v[p]:.3g}" if np.isfinite(v[p]) else "none", ha="center",
                    va="center", fontsize=7,
                    color="white" if np.isfinite(v[p]) and (norm[p] < 0.45 if col != 1
                                                            else norm[p] > 0.55) else "black")
    ax.set_xticks(range(3), [labels[n] for n, _ in _METRICS], fontsize=8)
    ax.xaxis.tick_top()
    ax.set_yticks(range(P), row_labels, fontsize=7)
    ax.set_xlim(-0.6, 2.6)
    ax.set_ylim(P - 0.5, -0.5)
    for side in ("right", "bottom", "left", "top"):
        ax.spines[side].set_visible(False)
    ax.tick_params(length=0)
    fig.tight_layout()
    return fig


def _fmt_value(v: Any) -> str:
    if isinstance(v, (float, np.floating)):
        return f"{float(v):g}"
    return str(v)
