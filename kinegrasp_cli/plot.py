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
- with ``hand.geometry``, the hand's collision shapes (capsules, spheres) in each
  configuration's colour, a faint fill under the lines: planar outlines, 3D surfaces, plotly
  meshes; the palm's once (they do not move);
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

The modules: :mod:`~kinegrasp_cli.plot_scene` (the scene and caption, pure numpy),
:mod:`~kinegrasp_cli.plot_mpl` (matplotlib plumbing: headless, atomic saves, texts that do not
overlap), :mod:`~kinegrasp_cli.plot_figure` (the matplotlib pictures),
:mod:`~kinegrasp_cli.plot_html` (the plotly page), :mod:`~kinegrasp_cli.plot_sweep` (sweeps).
"""

from .plot_figure import draw_results, figure_results
from .plot_html import figure_html, html_title, write_html
from .plot_mpl import drawn_texts, overlapping_texts
from .plot_scene import (
    COLORS, CONFIGS, STYLE, PlotStyle, Replay, Scene, ShapeSet, caption, cone_surface,
    enters_object, force_reference, label_groups, replays_from_simulation, scene_from_results,
    view_angles, with_replay,
)
from .plot_sweep import plot_sweep, sweep_keys

__all__ = [
    "COLORS",
    "CONFIGS",
    "STYLE",
    "PlotStyle",
    "Replay",
    "Scene",
    "ShapeSet",
    "caption",
    "cone_surface",
    "draw_results",
    "drawn_texts",
    "enters_object",
    "figure_html",
    "figure_results",
    "force_reference",
    "html_title",
    "label_groups",
    "overlapping_texts",
    "plot_sweep",
    "replays_from_simulation",
    "scene_from_results",
    "sweep_keys",
    "view_angles",
    "with_replay",
    "write_html",
]
