"""The matplotlib pictures of a stored grasp (``kinegrasp show -o FILE``): one planar panel
(paper Fig. 4), three 3D views (Fig. 5), or the best few side by side; the legend and caption
under them.  :mod:`kinegrasp_cli.plot` describes what is drawn.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .plot_mpl import Label, display, drawn_texts, place_labels, pyplot, save, tidy_ticks3d
from .plot_scene import (
    COLORS, CONFIGS, DRAW_ORDER, LABELS, STYLE, Replay, Scene, bounds, capsule_mesh,
    capsule_outline, caption, cone_length,
    cone_surface, dense_points, force_reference, force_scale, force_text, frame_length,
    group_name, label_groups, objective_text, runtime, scene_from_results, tangent2, unit,
    view_angles, with_replay,
)

if TYPE_CHECKING:
    from .specs import ProblemSpec
    from .store import Results


def _legend_handles(s: Scene) -> list:
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    h = [Line2D([], [], color=COLORS[c], lw=STYLE.line(c)[0], ls=STYLE.line(c)[1], marker="o",
                ms=STYLE.line(c)[2], mfc="white", label=LABELS[c]) for c in CONFIGS]
    if s.shapes:
        h.append(Patch(facecolor=(0.5, 0.5, 0.5, 2 * STYLE.shape_alpha),
                       edgecolor=(0.2, 0.2, 0.2, STYLE.shape_edge_alpha),
                       label="collision shapes (configuration's colour)"))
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


def _scene_labels(ax, s: Scene) -> list[Label]:
    """Finger names (merged when their contacts are closer than a label on screen), the palm
    frame's axes and the force scale, for :func:`place_labels`."""
    labels = []
    scr = display(ax, s.contact_points)
    for g in label_groups(s, scr, size=1.5 * 8.0 * ax.figure.dpi / 72.0):
        anchor = s.contact_points[g].mean(axis=0)
        out = -unit(s.contact_normals[g].mean(axis=0))
        labels.append(Label(anchor, out * s.L, group_name(s, g), "#303030", italic=True))
    R, t = s.X_WH[:3, :3], s.X_WH[:3, 3]
    ell = frame_length(s)
    names = ("$x_H$", "$y_H$") if s.planar else ("$x_H$", "$y_H$", "$z_H$")
    for i, lab in enumerate(names):
        labels.append(Label(t + ell * R[:, i], R[:, i] * s.L, lab, COLORS["frame"]))
    return labels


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
    pts = dense_points(s)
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


def _draw_force_scale(ax, s: Scene) -> Label | None:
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
    return Label(p0 + 0.5 * v, up * s.L, f"force scale: {force_text(ref)}", COLORS["force"])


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
    cl, sc = cone_length(s), force_scale(s)
    alpha = math.atan(s.mu)
    for p, m in zip(s.contact_points, s.contact_normals):
        t = tangent2(m)
        a = p + cl * (math.cos(alpha) * m + math.sin(alpha) * t)
        b = p + cl * (math.cos(alpha) * m - math.sin(alpha) * t)
        ax.add_patch(Polygon(np.array([p[:2], a[:2], b[:2]]), closed=True,
                             facecolor=COLORS["cone"], edgecolor=COLORS["cone"], alpha=0.45,
                             lw=0.8, zorder=2))
    if len(s.palm) >= 2:
        ax.plot(s.palm[:, 0], s.palm[:, 1], color=COLORS["palm"], lw=6, solid_capstyle="round",
                zorder=3)
    _draw_shapes(ax, s)
    _draw_hand(ax, s)
    _draw_forces(ax, s, sc)
    ax.plot(s.contact_points[:, 0], s.contact_points[:, 1], ls="none", marker="o", ms=5,
            mfc="white", mec=COLORS["contact"], mew=1.5, zorder=9)
    _draw_displacements(ax, s)
    R, t = s.X_WH[:3, :3], s.X_WH[:3, 3]
    ell = frame_length(s)
    for i in (0, 1):
        e = t + ell * R[:, i]
        ax.annotate("", xy=(e[0], e[1]), xytext=(t[0], t[1]),
                    arrowprops={"arrowstyle": "-|>", "color": COLORS["frame"], "lw": 1.3,
                                "shrinkA": 0, "shrinkB": 0, "mutation_scale": 9}, zorder=10)
    lo, hi = bounds(s)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("y [mm]")
    ax.grid(True, lw=0.4, alpha=0.5)


def _shape_layers(s: Scene) -> list[tuple[str, str, Any]]:
    """(artist id, colour, shapes) to draw: the palm's shapes once (they do not move), then
    each configuration's finger shapes, in the hand's drawing order."""
    palm = s.palm_shapes()
    layers = [("shape:palm", COLORS["palm_edge"], palm)] if palm is not None and len(palm.radius) \
        else []
    for name in DRAW_ORDER:
        sh = s.finger_shapes(name)
        if sh is not None and len(sh.radius):
            layers.append((f"shape:{name}", COLORS[name], sh))
    return layers


def _draw_shapes(ax, s: Scene) -> None:
    """The collision shapes: planar, each capsule's outline (a stadium) as a faint patch;
    spatial, its surface.  Under the hand's lines, over the object and the cones; every
    artist's gid is ``shape:<configuration>`` (or ``shape:palm``)."""
    from matplotlib.colors import to_rgba
    from matplotlib.patches import Polygon

    for z, (gid, color, sh) in enumerate(_shape_layers(s)):
        ls = STYLE.line(gid.split(":")[1])[1] if gid != "shape:palm" else "-"
        face = to_rgba(color, STYLE.shape_alpha)
        edge = to_rgba(color, STYLE.shape_edge_alpha)
        for a, b, r in zip(sh.a, sh.b, sh.radius):
            if s.planar:
                o = capsule_outline(a, b, r, STYLE.outline_points)
                art = ax.add_patch(Polygon(o[:, :2], closed=True, facecolor=face, edgecolor=edge,
                                           lw=STYLE.shape_edge_width, ls=ls, zorder=3.2 + 0.1 * z))
            else:
                X, Y, Z = capsule_mesh(a, b, r, STYLE.mesh_around, STYLE.mesh_along)
                # no mesh lines: a dozen shapes in three configurations would be a thicket
                art = ax.plot_surface(X, Y, Z, color=face, linewidth=0, shade=True,
                                      antialiased=False, zorder=3.2 + 0.1 * z)
            art.set_gid(gid)


def _draw_hand(ax, s: Scene) -> None:
    """The three configurations, touching (widest) at the bottom, grasping over it, reference
    (thin, dashed) on top: where they coincide they read as nested strokes."""
    for z, name in enumerate(DRAW_ORDER):
        lw, ls, ms = STYLE.line(name)
        for poly, jt in zip(s.fingers[name], s.joints[name]):
            ax.plot(*poly.T[: 2 if s.planar else 3], color=COLORS[name], lw=lw, ls=ls,
                    solid_capstyle="round", zorder=4 + z)
            ax.plot(*jt.T[: 2 if s.planar else 3], ls="none", marker="o", ms=ms, mfc="white",
                    mec=COLORS[name], mew=1.2, zorder=4.5 + z)
    for poly in s.settled_fingers or []:  # show --simulated: the replay's settled hand
        ax.plot(*poly.T[: 2 if s.planar else 3], color=COLORS["settled"], lw=1.3,
                ls=(0, (2, 1.5)), marker="o", ms=2.5, zorder=7)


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
    lo, hi = bounds(s, margin=0.02)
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
    cl, sc = cone_length(s), force_scale(s)
    for p, m in zip(s.contact_points, s.contact_normals):
        cx, cy, cz = cone_surface(p, m, s.mu, cl)
        ax.plot_surface(cx, cy, cz, color=COLORS["cone"], alpha=0.35, linewidth=0,
                        shade=False, zorder=2)
    if len(s.palm) >= 3:
        ax.add_collection3d(Poly3DCollection([s.palm], facecolor=COLORS["palm"], alpha=0.55,
                                             edgecolor=COLORS["palm_edge"], lw=1.0, zorder=3))
    elif len(s.palm) == 2:
        ax.plot(*s.palm.T, color=COLORS["palm"], lw=5, zorder=3)
    _draw_shapes(ax, s)
    _draw_hand(ax, s)
    _draw_forces(ax, s, sc)
    ax.plot(*s.contact_points.T, ls="none", marker="o", ms=5, mfc="white",
            mec=COLORS["contact"], mew=1.4, zorder=9)
    _draw_displacements(ax, s)
    R, t = s.X_WH[:3, :3], s.X_WH[:3, 3]
    ell = frame_length(s)
    for i in range(3):
        ax.quiver(*t, *(ell * R[:, i]), color=COLORS["frame"], lw=1.2,
                  arrow_length_ratio=0.2, zorder=10)
    lo, hi = bounds(s, margin=0.02)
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
    plt = pyplot()
    fig = figure_results(results, spec, rank=rank, count=count, views=views, held=held,
                         replays=replays, simulated=simulated)
    try:
        return save(fig, Path(path))
    finally:
        plt.close(fig)


def figure_results(results: Results, spec: ProblemSpec, *, rank: int = 0,
                   count: int | None = None, views: int = 3,
                   held: Mapping[int, bool] | None = None,
                   replays: Mapping[int, Replay] | None = None, simulated: bool = False):
    """The matplotlib figure :func:`draw_results` saves (the caller closes it)."""
    plt = pyplot()
    hand, surface = runtime(spec)
    if count is None:
        scenes = [scene_from_results(results, spec, rank, hand, surface)]
    else:
        k = min(int(count), results.n_solutions)
        scenes = [scene_from_results(results, spec, r, hand, surface) for r in range(k)]
    scenes = [with_replay(s, held, replays, simulated, hand) for s in scenes]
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
            ax.set_title(f"rank {s.rank} (restart {s.restart}){mark}\n{objective_text(s)}, "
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
        tidy_ticks3d(fig, axes)
    for ax, s, full in panels:
        labels = _scene_labels(ax, s) if full else []
        scale = _draw_force_scale(ax, s)
        if scale is not None:
            labels.append(scale)
        place_labels(fig, ax, labels)
    _footer(fig, axes, _legend_handles(s0), text,
            ncol=3 if (s0.planar and len(axes) == 1) else 4 + (len(axes) > 2))
    return fig
