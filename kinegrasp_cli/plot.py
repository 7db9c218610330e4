"""Figures: a grasp in its three configurations (paper Figs. 2, 4, 5) and sweep summaries.

The only module that imports matplotlib or plotly (both optional: ``pip install
kinegrasp_cli[plot]``).  matplotlib is switched to the non-interactive Agg backend inside the
drawing functions, never at import, so it works headless and leaves other users of pyplot alone.

Scene (world = object frame, SPEC §1.1), drawn in millimetres:

- the object: the ellipse (planar) or the surface on an (η, ω) grid (spatial), light grey;
- the palm: the polygon through the palm origin and each finger's first chain point, grey, with
  the palm frame ``X_WH`` as three (planar: two) labelled axes;
- the hand in the three configurations, with the paper's colour code (Fig. 2): touching ``q^t``
  black, grasping ``q^g`` green, reference ``q^r`` blue.  Each finger is a polyline through its
  chain link origins (palm -> tip, :meth:`HandModel.chain_points`) ending at the contact point
  (:meth:`HandModel.contact_points`); no meshes, so any URDF works;
- per contact: the surface point ``s(γ_c)``, the friction cone (apex at ``s(γ_c)``, axis the
  inward normal, half-angle ``atan μ``) and the force applied by the finger on the object;
- a caption: objective, max violation, joint torques ``τ = K_q (q^r − q^g)``, normal forces.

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
    "palm": "#8c8c8c",
    "force": "#d7191c",
    "cone": "#fdae61",
    "frame": "#6a3d9a",
    "contact": "#d7191c",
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


class Scene(NamedTuple):
    """Everything drawn for one stored solution; coordinates in the world frame [mm].

    fingers: config name -> list over fingers of shape (k_c + 1, 3) polylines (chain link
        origins palm -> tip, then the contact point).
    joints: config name -> list over fingers of shape (k_c, 3), the chain link origins.
    palm: shape (P, 3), the palm polygon (planar: 2 end points of a segment).
    X_WH: shape (4, 4), palm pose with the translation in mm.
    contact_points, contact_normals, forces, fingertips_grasp: shape (n, 3) — s(γ_c) [mm],
        inward unit normals, force on the object [N], x^g_c [mm].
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
    base_H = None
    for name, q in qs.items():
        chain = _world(X, hand.chain_points(q)) * MM
        tips = _world(X, hand.contact_points(q)) * MM
        joints[name] = [chain[hand.chain_finger == c] for c in range(n)]
        fingers[name] = [np.vstack([joints[name][c], tips[c]]) for c in range(n)]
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
        torques=np.asarray(sol["joint_torques"][rank], dtype=float),
        mu=float(spec.contacts.friction), contact_model=spec.contacts.model,
        friction_usage=(float(np.max(sol["friction_usage"][rank]))
                        if "friction_usage" in sol else None),
        stability=(float(sol["stability"][rank]) if "stability" in sol
                   and np.isfinite(sol["stability"][rank]) else None),
        L=float(spec.object.size) * MM,
        object_outline=_surface_outline(surface, spec.planar) * MM,
    )


def _objective_text(s: Scene) -> str:
    if s.objective_name == "joint_energy":
        return f"joint energy {s.objective:.4g} J"
    return f"stiffness mismatch {s.objective:.4g} N·m/rad"


def caption(s: Scene, width: int = 110) -> str:
    """The figure caption: objective, max violation, torques per finger, normal forces."""
    head = (f"{s.name} · rank {s.rank} (restart {s.restart}) · {_objective_text(s)} · "
            f"max violation {s.max_violation:.2g}")
    parts = []
    for c, f in enumerate(s.finger_names):
        tau = ", ".join(f"{s.torques[j]:+.4g}" for j in s.finger_joints[c])
        parts.append(f"{f} ({tau})")
    tau_line = "τ = K_q(q^r − q^g) [N·m]: " + "; ".join(parts)
    force_line = ("normal forces [N]: " + ", ".join(
        f"{f} {fn:.3g}" for f, fn in zip(s.finger_names, s.normal_forces))
        + f" · {s.contact_model}, μ = {s.mu:g}")
    lines = [head, tau_line, force_line]
    robust = []
    if s.friction_usage is not None:
        robust.append(f"friction use {s.friction_usage:.2f} of μ")
    if s.stability is not None:
        robust.append(f"grasp stiffness λ_min {s.stability:.3g} "
                      f"({'stable' if s.stability > 0 else 'unstable'})")
    if robust:
        lines.append(" · ".join(robust))
    if s.held is not None:
        lines.append("MuJoCo replay (kinegrasp simulate): " + ("HELD" if s.held else "not held"))
    return "\n".join(_wrap(line, width) for line in lines)


def _wrap(line: str, width: int) -> str:
    import textwrap

    return "\n".join(textwrap.wrap(line, width, subsequent_indent="    ",
                                   break_long_words=False)) or line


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
        Line2D([], [], color=COLORS["force"], lw=2.0, marker=">", ms=6,
               label="contact force on object"),
        Patch(facecolor=COLORS["cone"], edgecolor=COLORS["cone"], alpha=0.5,
              label=f"friction cone (μ = {s.mu:g})"),
        Line2D([], [], color=COLORS["contact"], ls="none", marker="o", ms=6, mfc="white",
               label="contact point $s(γ_c)$"),
        Patch(facecolor=COLORS["palm"], label="palm, frame $H$"),
        Patch(facecolor=COLORS["object"], edgecolor=COLORS["object_edge"], label="object"),
    ]
    return h


def _finger_label_at(s: Scene, c: int) -> tuple[np.ndarray, str]:
    """Where to write finger c's name (planar): beside the middle of its touching chain, on
    the outside of the hand; and the horizontal alignment."""
    poly = s.fingers["touch"][c]
    centre = np.vstack(s.fingers["touch"]).mean(axis=0)
    mid = 0.5 * (poly[len(poly) // 2 - 1] + poly[len(poly) // 2]) if len(poly) > 1 else poly[0]
    out = _unit(mid - centre)
    xy = mid + 0.12 * s.L * out
    return xy, "left" if out[0] >= 0 else "right"


def _draw_planar(ax, s: Scene, labels: bool = True) -> None:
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
    # palm
    if len(s.palm) >= 2:
        ax.plot(s.palm[:, 0], s.palm[:, 1], color=COLORS["palm"], lw=6, solid_capstyle="round",
                zorder=3)
    # hand: reference (bottom), grasping, touching (top)
    for z, name in enumerate(_DRAW_ORDER):
        lw, ls, ms = _STYLE[name]
        for poly, jt in zip(s.fingers[name], s.joints[name]):
            ax.plot(poly[:, 0], poly[:, 1], color=COLORS[name], lw=lw, ls=ls,
                    solid_capstyle="round", zorder=4 + z)
            ax.plot(jt[:, 0], jt[:, 1], ls="none", marker="o", ms=ms, mfc="white",
                    mec=COLORS[name], mew=1.3, zorder=4.5 + z)
    for p, f in zip(s.contact_points, s.forces):
        if sc > 0 and np.linalg.norm(f) > 0:
            ax.annotate("", xy=(p[0] + sc * f[0], p[1] + sc * f[1]), xytext=(p[0], p[1]),
                        arrowprops={"arrowstyle": "-|>", "color": COLORS["force"], "lw": 2.0,
                                        "shrinkA": 0, "shrinkB": 0, "mutation_scale": 12}, zorder=8)
    ax.plot(s.contact_points[:, 0], s.contact_points[:, 1], ls="none", marker="o", ms=5,
            mfc="white", mec=COLORS["contact"], mew=1.5, zorder=9)
    # palm frame
    R, t = s.X_WH[:3, :3], s.X_WH[:3, 3]
    ell = 0.35 * s.L
    for i, lab in ((0, "$x_H$"), (1, "$y_H$")):
        e = t + ell * R[:, i]
        ax.annotate("", xy=(e[0], e[1]), xytext=(t[0], t[1]),
                    arrowprops={"arrowstyle": "-|>", "color": COLORS["frame"], "lw": 1.3,
                                    "shrinkA": 0, "shrinkB": 0, "mutation_scale": 9}, zorder=10)
        if labels:
            ax.text(e[0], e[1], lab, color=COLORS["frame"], fontsize=9, ha="center",
                    va="center", zorder=10,
                    bbox={"boxstyle": "round,pad=0.1", "fc": "white", "ec": "none", "alpha": 0.7})
    if labels:
        for c, f in enumerate(s.finger_names):
            xy, ha = _finger_label_at(s, c)
            ax.text(xy[0], xy[1], f, fontsize=9, color="#404040", ha=ha, va="center",
                    zorder=10, style="italic")
    lo, hi = _bounds(s)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("y [mm]")
    ax.grid(True, lw=0.4, alpha=0.5)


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
    3. oblique, from the fingertips' side.  matplotlib keeps world z up."""

    def ea(v: np.ndarray) -> tuple[float, float]:
        v = _unit(v)
        # elevations are kept in [-15, 65] deg: further down matplotlib's labels turn over
        elev = math.degrees(math.asin(float(np.clip(v[2], -1, 1))))
        return float(np.clip(elev, -15.0, 65.0)), math.degrees(math.atan2(v[1], v[0]))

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
    return float(np.clip(width * aspect * 1.15 + 0.8, 2.8, 1.3 * width))


def _set_axes3d(ax, lo: np.ndarray, hi: np.ndarray) -> None:
    """Equal scale on the three axes with a box fitted to the data (not a cube)."""
    ext = np.maximum(hi - lo, 0.05 * float(np.max(hi - lo)))
    ctr = 0.5 * (lo + hi)
    ax.set_xlim(ctr[0] - ext[0] / 2, ctr[0] + ext[0] / 2)
    ax.set_ylim(ctr[1] - ext[1] / 2, ctr[1] + ext[1] / 2)
    ax.set_zlim(ctr[2] - ext[2] / 2, ctr[2] + ext[2] / 2)
    ax.set_box_aspect(tuple(ext), zoom=1.1)
    ax.set_proj_type("ortho")
    ax.set_xlabel("x [mm]", labelpad=-4, fontsize=8)
    ax.set_ylabel("y [mm]", labelpad=-4, fontsize=8)
    ax.set_zlabel("z [mm]", labelpad=-4, fontsize=8)
    ax.tick_params(labelsize=6.5, pad=-1)
    for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
        axis.set_pane_color((0.97, 0.97, 0.97, 1.0))
        axis._axinfo["grid"]["linewidth"] = 0.4


def _draw_spatial(ax, s: Scene, elev: float, azim: float, labels: bool = True) -> None:
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    X, Y, Z = s.object_outline
    ax.plot_surface(X, Y, Z, color=COLORS["object"], alpha=0.35, linewidth=0.2,
                    edgecolor=COLORS["object_edge"], rstride=4, cstride=4, shade=True,
                    antialiased=True)
    cl, sc = _cone_length(s), _force_scale(s)
    for p, m in zip(s.contact_points, s.contact_normals):
        cx, cy, cz = cone_surface(p, m, s.mu, cl)
        ax.plot_surface(cx, cy, cz, color=COLORS["cone"], alpha=0.4, linewidth=0,
                        shade=False)
    if len(s.palm) >= 3:
        ax.add_collection3d(Poly3DCollection([s.palm], facecolor=COLORS["palm"], alpha=0.55,
                                             edgecolor="#595959", lw=1.0))
    elif len(s.palm) == 2:
        ax.plot(*s.palm.T, color=COLORS["palm"], lw=5)
    for name in _DRAW_ORDER:
        lw, ls, ms = _STYLE[name]
        for poly, jt in zip(s.fingers[name], s.joints[name]):
            ax.plot(*poly.T, color=COLORS[name], lw=lw + 0.4, ls=ls, solid_capstyle="round")
            ax.plot(*jt.T, ls="none", marker="o", ms=ms - 0.5, mfc="white",
                    mec=COLORS[name], mew=1.1)
    for p, f in zip(s.contact_points, s.forces):
        if sc > 0 and np.linalg.norm(f) > 0:
            v = sc * f
            ax.quiver(*p, *v, color=COLORS["force"], lw=2.0, arrow_length_ratio=0.25)
    ax.plot(*s.contact_points.T, ls="none", marker="o", ms=5, mfc="white",
            mec=COLORS["contact"], mew=1.4)
    R, t = s.X_WH[:3, :3], s.X_WH[:3, 3]
    ell = 0.4 * s.L
    for i, lab in enumerate(("$x_H$", "$y_H$", "$z_H$")):
        ax.quiver(*t, *(ell * R[:, i]), color=COLORS["frame"], lw=1.2,
                  arrow_length_ratio=0.2)
        if labels:
            ax.text(*(t + 1.15 * ell * R[:, i]), lab, color=COLORS["frame"], fontsize=8)
    if labels:
        for c, f in enumerate(s.finger_names):
            p = s.contact_points[c] - 0.3 * s.L * s.contact_normals[c]
            ax.text(*p, f, fontsize=7.5, color="#404040", style="italic", ha="center")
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
    bb = Bbox.union(boxes).transformed(inv)
    leg = fig.legend(handles=handles, loc="upper center", ncol=ncol, fontsize=8.5,
                     frameon=False, bbox_to_anchor=(0.5 * (bb.x0 + bb.x1), bb.y0 - 0.005),
                     bbox_transform=fig.transFigure, columnspacing=1.4, handlelength=2.4)
    fig.canvas.draw()
    lb = leg.get_window_extent(r).transformed(inv)
    fig.text(0.5 * (bb.x0 + bb.x1), lb.y0 - 0.01, text, ha="center", va="top", fontsize=8.5,
             transform=fig.transFigure, linespacing=1.4)


def _with_held(s: Scene, held: Mapping[int, bool] | None) -> Scene:
    return s if held is None or s.rank not in held else s._replace(held=bool(held[s.rank]))


def draw_results(results: Results, spec: ProblemSpec, path: str | Path, *, rank: int = 0,
                 count: int | None = None, views: int = 3,
                 held: Mapping[int, bool] | None = None) -> Path:
    """Draw stored solution ``rank``, or the ``count`` best side by side, into ``path``.

    The format follows the suffix (.png, .svg, .pdf, .jpg).  Planar problems: one 2D panel per
    solution (paper Fig. 4).  Spatial: ``views`` view angles of one solution side by side
    (paper Fig. 5), or one oblique view per solution with ``count``.  The file is written
    atomically.  held: /solutions row -> the MuJoCo replay's verdict, marked in the caption.
    Returns the path.
    """
    plt = _pyplot()
    hand, surface = _runtime(spec)
    if count is None:
        scenes = [scene_from_results(results, spec, rank, hand, surface)]
    else:
        k = min(int(count), results.n_solutions)
        scenes = [scene_from_results(results, spec, r, hand, surface) for r in range(k)]
    scenes = [_with_held(s, held) for s in scenes]
    s0 = scenes[0]
    if count is None:
        if s0.planar:
            fig, ax = plt.subplots(figsize=(6.4, 6.0))
            _draw_planar(ax, s0)
            ax.set_title(f"{s0.name}: rank {s0.rank}", fontsize=11)
            axes = [ax]
        else:
            vs = view_angles(s0, views)
            w = 5.0
            fig = plt.figure(figsize=(w * len(vs), _panel_height(s0, vs, w)))
            axes = []
            for i, (el, az, title) in enumerate(vs):
                ax = fig.add_subplot(1, len(vs), i + 1, projection="3d")
                _draw_spatial(ax, s0, el, az)
                ax.set_title(f"{title}\n(elev {el:.0f}°, azim {az:.0f}°)", fontsize=9)
                axes.append(ax)
            fig.subplots_adjust(left=0.0, right=1.0, wspace=0.0, top=0.9, bottom=0.05)
        text = caption(s0, width=120 if len(axes) > 1 else 95)
    else:
        k = len(scenes)
        cols = min(k, 4 if s0.planar else 3)
        rows = math.ceil(k / cols)
        w, h = (4.0, 3.9) if s0.planar else (4.4, 4.4)
        fig = plt.figure(figsize=(w * cols, h * rows + 0.3))
        axes = []
        for i, s in enumerate(scenes):
            if s.planar:
                ax = fig.add_subplot(rows, cols, i + 1)
                _draw_planar(ax, s, labels=(i == 0))
            else:
                ax = fig.add_subplot(rows, cols, i + 1, projection="3d")
                el, az, _ = view_angles(s, 3)[2]
                _draw_spatial(ax, s, el, az, labels=(i == 0))
            tau = np.abs(s.torques[np.concatenate(s.finger_joints)])
            mark = "" if s.held is None else (" · HELD" if s.held else " · not held")
            ax.set_title(f"rank {s.rank} (restart {s.restart}){mark}\n{_objective_text(s)}, "
                         f"viol {s.max_violation:.1g}, |τ| ∈ [{tau.min():.3g}, {tau.max():.3g}]"
                         " N·m", fontsize=8)
            axes.append(ax)
        fig.tight_layout()
        text = (f"{s0.name}: the {k} best of {results.n_solutions} stored solutions "
                f"({s0.contact_model}, μ = {s0.mu:g})")
        if count > results.n_solutions:
            text += f"; {count} requested"
    _footer(fig, axes, _legend_handles(s0), text,
            ncol=3 if (s0.planar and len(axes) == 1) else 4 + (len(axes) > 2))
    try:
        return _save(fig, Path(path))
    finally:
        plt.close(fig)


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


def write_html(results: Results, spec: ProblemSpec, path: str | Path, *,
               rank: int = 0, held: Mapping[int, bool] | None = None) -> Path:
    """Write an interactive, self-contained (plotly.js inline, works offline) HTML view of
    stored solution ``rank``: 3D for spatial problems, 2D (equal axes) for planar ones."""
    go = _plotly()
    s = _with_held(scene_from_results(results, spec, rank), held)
    fig = go.Figure()
    cl, sc = _cone_length(s), _force_scale(s)
    title = caption(s, width=160).replace("\n", "<br>")
    if s.planar:
        o = s.object_outline
        fig.add_trace(go.Scatter(x=o[:, 0], y=o[:, 1], fill="toself", mode="lines",
                                 line={"color": COLORS["object_edge"]},
                                 fillcolor=COLORS["object"], name="object"))
        alpha = math.atan(s.mu)
        for c, (p, m) in enumerate(zip(s.contact_points, s.contact_normals)):
            t = _tangent2(m)
            a = p + cl * (math.cos(alpha) * m + math.sin(alpha) * t)
            b = p + cl * (math.cos(alpha) * m - math.sin(alpha) * t)
            w = np.array([p, a, b, p])
            fig.add_trace(go.Scatter(x=w[:, 0], y=w[:, 1], fill="toself", mode="lines",
                                     line={"color": COLORS["cone"], "width": 1},
                                     fillcolor="rgba(253,174,97,0.45)", legendgroup="cone",
                                     showlegend=c == 0, name=f"friction cone (μ = {s.mu:g})"))
        fig.add_trace(go.Scatter(x=s.palm[:, 0], y=s.palm[:, 1], mode="lines",
                                 line={"color": COLORS["palm"], "width": 10}, name="palm"))
        for name in _DRAW_ORDER:
            for c, poly in enumerate(s.fingers[name]):
                fig.add_trace(go.Scatter(
                    x=poly[:, 0], y=poly[:, 1], mode="lines+markers",
                    line={"color": COLORS[name], "width": 3,
                              "dash": "dash" if name == "ref" else "solid"},
                    marker={"size": 7, "color": "white", "line": {"color": COLORS[name], "width": 2}},
                    legendgroup=name, showlegend=c == 0, name=PLAIN_LABELS[name],
                    hovertext=[f"{s.finger_names[c]} ({name})"] * len(poly)))
        for c, (p, f) in enumerate(zip(s.contact_points, s.forces)):
            e = p + sc * f
            fig.add_annotation(x=e[0], y=e[1], ax=p[0], ay=p[1], xref="x", yref="y",
                               axref="x", ayref="y", showarrow=True, arrowhead=2,
                               arrowwidth=2.5, arrowcolor=COLORS["force"], text="")
        fig.add_trace(go.Scatter(
            x=s.contact_points[:, 0], y=s.contact_points[:, 1], mode="markers",
            marker={"size": 9, "color": "white", "line": {"color": COLORS["contact"], "width": 2}},
            name="contact point / force (red arrow)",
            hovertext=[f"{f}: f_n = {fn:.3g} N" for f, fn in
                       zip(s.finger_names, s.normal_forces)]))
        fig.update_yaxes(scaleanchor="x", scaleratio=1, title="y [mm]")
        fig.update_xaxes(title="x [mm]")
    else:
        v, i, j, k = _grid_mesh(s.object_outline)
        fig.add_trace(go.Mesh3d(x=v[:, 0], y=v[:, 1], z=v[:, 2], i=i, j=j, k=k,
                                color=COLORS["object"], opacity=0.45, name="object",
                                showlegend=True, flatshading=False))
        for c, (p, m) in enumerate(zip(s.contact_points, s.contact_normals)):
            cv, ci, cj, ck = _grid_mesh(cone_surface(p, m, s.mu, cl))
            fig.add_trace(go.Mesh3d(x=cv[:, 0], y=cv[:, 1], z=cv[:, 2], i=ci, j=cj, k=ck,
                                    color=COLORS["cone"], opacity=0.45, legendgroup="cone",
                                    showlegend=c == 0, name=f"friction cone (μ = {s.mu:g})"))
        if len(s.palm) >= 3:
            P = s.palm
            fig.add_trace(go.Mesh3d(x=P[:, 0], y=P[:, 1], z=P[:, 2],
                                    i=[0] * (len(P) - 2), j=list(range(1, len(P) - 1)),
                                    k=list(range(2, len(P))), color=COLORS["palm"],
                                    opacity=0.6, name="palm", showlegend=True))
        for name in _DRAW_ORDER:
            for c, poly in enumerate(s.fingers[name]):
                fig.add_trace(go.Scatter3d(
                    x=poly[:, 0], y=poly[:, 1], z=poly[:, 2], mode="lines+markers",
                    line={"color": COLORS[name], "width": 7,
                              "dash": "dash" if name == "ref" else "solid"},
                    marker={"size": 3.5, "color": "white", "line": {"color": COLORS[name], "width": 2}},
                    legendgroup=name, showlegend=c == 0, name=PLAIN_LABELS[name],
                    hovertext=[f"{s.finger_names[c]} ({name})"] * len(poly)))
        tips = s.contact_points + sc * s.forces
        for c, (p, e) in enumerate(zip(s.contact_points, tips)):
            fig.add_trace(go.Scatter3d(x=[p[0], e[0]], y=[p[1], e[1]], z=[p[2], e[2]],
                                       mode="lines", line={"color": COLORS["force"], "width": 6},
                                       legendgroup="force", showlegend=c == 0,
                                       name="contact force on object"))
        d = sc * s.forces
        fig.add_trace(go.Cone(x=tips[:, 0], y=tips[:, 1], z=tips[:, 2], u=d[:, 0], v=d[:, 1],
                              w=d[:, 2], sizemode="absolute", sizeref=0.12 * s.L,
                              anchor="tip", showscale=False, legendgroup="force",
                              colorscale=[[0, COLORS["force"]], [1, COLORS["force"]]],
                              name="force", showlegend=False))
        fig.add_trace(go.Scatter3d(
            x=s.contact_points[:, 0], y=s.contact_points[:, 1], z=s.contact_points[:, 2],
            mode="markers+text", text=list(s.finger_names), textposition="top center",
            marker={"size": 5, "color": "white", "line": {"color": COLORS["contact"], "width": 2}},
            name="contact point", hovertext=[f"{f}: f_n = {fn:.3g} N" for f, fn in
                                             zip(s.finger_names, s.normal_forces)]))
        R, t = s.X_WH[:3, :3], s.X_WH[:3, 3]
        ell = 0.4 * s.L
        for a, lab in enumerate(("x_H", "y_H", "z_H")):
            e = t + ell * R[:, a]
            fig.add_trace(go.Scatter3d(x=[t[0], e[0]], y=[t[1], e[1]], z=[t[2], e[2]],
                                       mode="lines+text", text=["", lab],
                                       line={"color": COLORS["frame"], "width": 4},
                                       legendgroup="frame", showlegend=a == 0,
                                       name="palm frame H"))
        fig.update_layout(scene={"aspectmode": "data", "xaxis_title": "x [mm]",
                                     "yaxis_title": "y [mm]", "zaxis_title": "z [mm]"})
    fig.update_layout(title={"text": title, "font": {"size": 12}}, template="plotly_white",
                      margin={"l": 10, "r": 10, "t": 110, "b": 10}, legend={"itemsizing": "constant"})
    out = Path(path)
    with _atomic_output(out) as tmp:
        fig.write_html(tmp, include_plotlyjs=True, full_html=True)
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
    unit = {"joint_energy": " [J]", "stiffness_match": " [N·m/rad]"}.get(str(obj), "")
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
