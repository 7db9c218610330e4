"""The interactive page of a stored grasp (``kinegrasp show --html``): the PNG's content as
plotly traces in legend groups, hover texts with units, self-contained (plotly.js inline).
"""

from __future__ import annotations

import math
from functools import partial
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .errors import KinegraspError
from .plot_scene import (
    COLORS, DRAW_ORDER, PLAIN_LABELS, STYLE, Replay, Scene, atomic_output, bounds,
    capsule_mesh, capsule_outline, caption,
    cone_length, cone_surface, force_reference, force_scale, force_text, frame_length,
    group_name, label_groups, runtime, scene_from_results, tangent2, unit, with_replay,
)

if TYPE_CHECKING:
    from .specs import ProblemSpec
    from .store import Results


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
    for add in (_add_object, _add_shapes, _add_hand, _add_fingertips, _add_forces, _add_contacts_and_frame,
                _add_finger_labels):
        for trace in add(go, s):
            fig.add_trace(trace)
    _layout(fig, s)
    return fig


def _xyz(s: Scene, P: np.ndarray) -> dict:
    """Trace coordinates of points P (k, 3) [mm]: x, y (and z when spatial)."""
    P = np.atleast_2d(P)
    d = {"x": P[:, 0], "y": P[:, 1]}
    if not s.planar:
        d["z"] = P[:, 2]
    return d


def _add_object(go, s: Scene) -> list:
    """The object, the friction cones and the palm."""
    fig = _Traces()
    cl = cone_length(s)
    if s.planar:
        o = s.object_outline
        fig.add_trace(go.Scatter(x=o[:, 0], y=o[:, 1], fill="toself", mode="lines",
                                 line={"color": COLORS["object_edge"]},
                                 fillcolor=COLORS["object"], name="object", hoverinfo="skip"))
        alpha = math.atan(s.mu)
        for c, (p, m) in enumerate(zip(s.contact_points, s.contact_normals)):
            t = tangent2(m)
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
    return fig


def _add_shapes(go, s: Scene) -> list:
    """The collision shapes: the palm's once, each configuration's finger shapes in a legend
    group of their own (``shapes_<configuration>``, ``shapes_palm``); planar, each capsule's
    outline filled; spatial, its surface as a mesh."""
    out = []
    palm = s.palm_shapes()
    layers = [("palm", COLORS["palm_edge"], palm, "collision shapes, palm")] \
        if palm is not None and len(palm.radius) else []
    for name in DRAW_ORDER:
        sh = s.finger_shapes(name)
        if sh is not None and len(sh.radius):
            layers.append((name, COLORS[name], sh, f"collision shapes, {PLAIN_LABELS[name]}"))
    for name, color, sh, label in layers:
        group = f"shapes_{name}"
        for i, (a, b, r) in enumerate(zip(sh.a, sh.b, sh.radius)):
            hover = f"{sh.links[i]}: {'sphere' if np.allclose(a, b) else 'capsule'}, " \
                f"radius {r:.3g} mm"
            common = {"legendgroup": group, "showlegend": i == 0, "name": label}
            if s.planar:
                o = capsule_outline(a, b, r, STYLE.outline_points)
                out.append(go.Scatter(x=o[:, 0], y=o[:, 1], fill="toself", mode="lines",
                                      line={"color": color, "width": 1},
                                      fillcolor=_rgba(color, 2 * STYLE.shape_alpha),
                                      opacity=1.0, hoverinfo="text", text=hover, **common))
            else:
                v, i_, j_, k_ = _grid_mesh(capsule_mesh(a, b, r, STYLE.mesh_around,
                                                        STYLE.mesh_along))
                out.append(go.Mesh3d(x=v[:, 0], y=v[:, 1], z=v[:, 2], i=i_, j=j_, k=k_,
                                     color=color, opacity=0.25, flatshading=False,
                                     hovertemplate=f"{hover}<extra></extra>", **common))
    return out


def _rgba(color: str, alpha: float) -> str:
    """'#rrggbb' -> 'rgba(r,g,b,alpha)'."""
    r, g, b = (int(color[i:i + 2], 16) for i in (1, 3, 5))
    return f"rgba({r},{g},{b},{alpha:g})"


def _add_hand(go, s: Scene) -> list:
    """The three configurations, one trace per finger, in a legend group each."""
    fig = _Traces()
    planar = s.planar
    Scatter = go.Scatter if planar else go.Scatter3d
    xyz = partial(_xyz, s)
    for name in DRAW_ORDER:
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
    return fig


def _add_fingertips(go, s: Scene) -> list:
    """Each fingertip's displacement x^t -> x^g (the contact springs' deflection)."""
    fig = _Traces()
    planar = s.planar
    Scatter = go.Scatter if planar else go.Scatter3d
    xyz = partial(_xyz, s)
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
    return fig


def _add_forces(go, s: Scene) -> list:
    """The forces, the settled forces and hand (--simulated), the force scale."""
    fig = _Traces()
    planar = s.planar
    Scatter = go.Scatter if planar else go.Scatter3d
    xyz = partial(_xyz, s)
    sc = force_scale(s)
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
        lo, hi = bounds(s, margin=0.02)
        p0 = np.array([lo[0], lo[1], hi[2] if not planar else 0.0])
        msg = f"force scale: {force_text(ref)}"
        for t in _html_arrow(go, s, p0, p0 + np.array([length, 0, 0]), COLORS["force"],
                             6 if not planar else 3, msg, "scale", True, msg):
            fig.add_trace(t)
        fig.add_trace(Scatter(**xyz(p0 + np.array([0.5 * length, 0.08 * s.L, 0])),
                              mode="text", text=[force_text(ref)], legendgroup="scale",
                              showlegend=False, textfont={"color": COLORS["force"]},
                              hoverinfo="skip"))
    return fig


def _add_contacts_and_frame(go, s: Scene) -> list:
    """The contact points and the palm frame H."""
    fig = _Traces()
    planar = s.planar
    Scatter = go.Scatter if planar else go.Scatter3d
    xyz = partial(_xyz, s)
    fig.add_trace(Scatter(
        **xyz(s.contact_points), mode="markers",
        marker={"size": 9 if planar else 5, "color": "white",
                "line": {"color": COLORS["contact"], "width": 2}},
        name="contact point s(γ<sub>c</sub>)", legendgroup="contact",
        text=[f"{f}: contact point, normal force {fn:.3g} N" for f, fn in
              zip(s.finger_names, s.normal_forces)], hovertemplate=_hover(planar)))
    # palm frame H
    R, t = s.X_WH[:3, :3], s.X_WH[:3, 3]
    ell = frame_length(s)
    for a, lab in enumerate(("x", "y") if planar else ("x", "y", "z")):
        e = t + ell * R[:, a]
        fig.add_trace(Scatter(**xyz(np.vstack([t, e, t + 1.25 * ell * R[:, a]])),
                              mode="lines+text", text=["", "", f"{lab}<sub>H</sub>"],
                              line={"color": COLORS["frame"], "width": 4},
                              textfont={"color": COLORS["frame"], "size": 14},
                              legendgroup="frame", showlegend=a == 0, name="palm frame H",
                              hovertemplate=_hover(planar, f"palm frame H, {lab}<sub>H</sub>")))
    return fig


def _add_finger_labels(go, s: Scene) -> list:
    """Finger names, merged where contacts are close, with a leader line to the contact."""
    fig = _Traces()
    Scatter = go.Scatter if s.planar else go.Scatter3d
    xyz = partial(_xyz, s)
    for gi, g in enumerate(label_groups(s, s.contact_points, 0.15 * s.L)):
        anchor = s.contact_points[g].mean(axis=0)
        out = -unit(s.contact_normals[g].mean(axis=0))
        at = anchor + 0.35 * s.L * out
        fig.add_trace(Scatter(**xyz(np.vstack([anchor, at])), mode="lines+text",
                              text=["", group_name(s, g)], textposition="middle center",
                              line={"color": "#606060", "width": 1},
                              textfont={"color": "#303030", "size": 13},
                              legendgroup="labels", showlegend=gi == 0, name="finger names",
                              hoverinfo="skip"))
    return fig


def _layout(fig, s: Scene) -> None:
    """Axes in mm (equal scale), the caption as the title, the legend toggling groups."""
    planar = s.planar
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


class _Traces(list):
    """A list of traces with plotly's ``add_trace`` spelling."""

    def add_trace(self, trace) -> None:
        self.append(trace)


def write_html(results: Results, spec: ProblemSpec, path: str | Path, *,
               rank: int = 0, held: Mapping[int, bool] | None = None,
               replays: Mapping[int, Replay] | None = None, simulated: bool = False) -> Path:
    """Write an interactive, self-contained (plotly.js inline, works offline) HTML view of
    stored solution ``rank``: 3D for spatial problems, 2D (equal axes) for planar ones; the
    same content as the PNG (:func:`figure_html`), a page ``<title>``."""
    import html as html_lib

    hand, surface = runtime(spec)
    s = with_replay(scene_from_results(results, spec, rank, hand, surface), held, replays,
                     simulated, hand)
    fig = figure_html(s)
    page = fig.to_html(include_plotlyjs=True, full_html=True)
    title = f"<title>{html_lib.escape(html_title(s))}</title>"
    page = page.replace("<head>", "<head>" + title, 1) if "<head>" in page else title + page
    out = Path(path)
    with atomic_output(out) as tmp:
        tmp.write_text(page, encoding="utf-8")
    return out
