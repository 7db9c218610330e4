"""Summaries of a sweep index (``kinegrasp show INDEX``): line plots over one swept key, heat
maps over two (and rows of them for more), otherwise a table.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .errors import KinegraspError
from .plot_mpl import pyplot, save

if TYPE_CHECKING:
    from .store import Index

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
    plt = pyplot()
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
        return save(fig, Path(path))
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
