"""matplotlib plumbing for the pictures: loading it headless, saving atomically, and texts
that never overlap (labels placed into free room, 3D ticks thinned to what each axis has room
for).  matplotlib is switched to the Agg backend inside :func:`pyplot`, never at import.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from .errors import KinegraspError
from .plot_scene import atomic_output


def pyplot():
    try:
        import matplotlib
    except ImportError:  # pragma: no cover - depends on the environment
        raise KinegraspError("show: expected matplotlib to be installed, got none "
                             "(pip install 'kinegrasp_cli[plot]')") from None
    matplotlib.use("Agg", force=False)  # no-op if pyplot already runs another backend
    import matplotlib.pyplot as plt

    return plt


def save(fig, path: Path) -> Path:
    fmt = Path(path).suffix.lower().lstrip(".")
    fmt = "jpeg" if fmt == "jpg" else fmt
    with atomic_output(path) as tmp:
        fig.savefig(tmp, format=fmt, dpi=150, bbox_inches="tight", pad_inches=0.15,
                    facecolor="white")
    return Path(path)


class Label(NamedTuple):
    """A text to place near a point: anchor [mm, world], preferred offset direction (world)."""

    anchor: np.ndarray
    direction: np.ndarray
    text: str
    color: str
    italic: bool = False
    fontsize: float = 8.0


def display(ax, p: np.ndarray) -> np.ndarray:
    """Display coordinates [px] of world points p (..., 3) [mm] in axes ``ax`` (2D or 3D)."""
    p = np.atleast_2d(p)
    if getattr(ax, "name", "") == "3d":
        from mpl_toolkits.mplot3d import proj3d

        x, y, _ = proj3d.proj_transform(p[:, 0], p[:, 1], p[:, 2], ax.get_proj())
        return ax.transData.transform(np.column_stack([x, y]))
    return ax.transData.transform(p[:, :2])


def axes_of(ax) -> list:
    return [ax.xaxis, ax.yaxis] + ([ax.zaxis] if getattr(ax, "name", "") == "3d" else [])


def drawn_texts(fig) -> list:
    """Every non-empty visible text the figure draws: tick labels (of the ticks inside the
    view only), axis labels, titles, axes and figure texts, legend entries."""
    out = []
    for ax in fig.axes:
        if not ax.get_visible():
            continue
        for axis in axes_of(ax):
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
            if overlap(boxes[i], boxes[j], pad):
                out.append((texts[i], texts[j]))
    return out


def overlap(a, b, pad: float = 0.0) -> bool:
    return (min(a.x1, b.x1) - max(a.x0, b.x0) > pad
            and min(a.y1, b.y1) - max(a.y0, b.y0) > pad)


def tidy_ticks3d(fig, axes: Sequence) -> None:
    """Tick density per 3D view: as many ticks as the axis' projected length has room for,
    none where the axis is nearly edge-on (its label goes too); then drop tick labels that
    still overlap any other text of the figure."""
    from matplotlib.ticker import MaxNLocator

    fig.canvas.draw()
    for ax in axes:
        lims = [ax.get_xlim3d(), ax.get_ylim3d(), ax.get_zlim3d()]
        ctr = np.array([0.5 * (a + b) for a, b in lims])
        for i, axis in enumerate(axes_of(ax)):
            p0, p1 = ctr.copy(), ctr.copy()
            p0[i], p1[i] = lims[i]
            d = np.diff(display(ax, np.vstack([p0, p1])), axis=0)[0]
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
        pairs = overlapping_texts(fig)  # (any overlap: the check the tests make)
        if not pairs:
            break
        ticks = tick_owner(axes)
        drop: dict[Any, set[float]] = {}
        for a, b in pairs:
            for t in (a, b):
                if t in ticks:
                    axis, v = ticks[t]
                    drop.setdefault(axis, set()).add(v)
                    break  # one of the two is enough
            else:  # two non-tick texts (axis labels): hide the axis label of the pair
                for t in (a, b):
                    if any(t is axis.label for ax in axes for axis in axes_of(ax)):
                        t.set_visible(False)
                        break
        for axis, vals in drop.items():
            lo, hi = sorted(axis.get_view_interval())
            keep = [v for v in axis.get_majorticklocs() if lo <= v <= hi and v not in vals]
            axis.set_ticks(keep)


def tick_owner(axes: Sequence) -> dict:
    out = {}
    for ax in axes:
        for axis in axes_of(ax):
            locs = axis.get_majorticklocs()
            for v, tick in zip(locs, axis.get_major_ticks(len(locs))):
                out[tick.label1] = (axis, float(v))
                out[tick.label2] = (axis, float(v))
    return out


def place_labels(fig, ax, labels: Sequence[Label]) -> list:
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
        a = display(ax, lab.anchor)[0]
        tip = display(ax, lab.anchor + lab.direction)[0] - a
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
                    if not any(overlap(bb, o) for o in taken):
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
                    if not any(overlap(bb, o) for o in taken):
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
