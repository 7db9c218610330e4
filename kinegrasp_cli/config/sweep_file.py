"""Sweep files -> SweepSpec, and the points they expand into.

Sweep file:

    schema: 1                  # optional
    name: friction-sweep       # optional, default the file's stem
    base: example1.yaml        # required, a problem file (relative to the sweep file)
    grid:                      # dotted key -> list of values; Cartesian product
      contacts.friction: [0.25, 0.5, 1.0]
    zip:                       # optional: equal-length lists that vary together
      hand.torque_limits.lower: [0.001, 0.002]
      hand.torque_limits.upper: [0.05, 0.1]
    output: results/friction-sweep   # optional directory, default results/<name>

The points are ``itertools.product(*grid values, zip index)`` in file order (the last grid key,
then the zip index, vary fastest).  Point ``i`` is the base problem with the overrides applied,
named ``<base name>-<i:04d>`` and with ``output.path = <output>/<i:04d>.h5``.
"""

from __future__ import annotations

import copy
import itertools
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import ConfigError
from ..errors import did_you_mean as _did_you_mean
from ..specs import (
    SCHEMA_VERSION,
    ProblemSpec,
)
from .checker import BAD, Bad, Checker, got, join
from .yaml_io import read_mapping, yaml_inline
from .problem_file import parse_collect, load_problem, parse_problem

# Dotted keys a sweep may vary.
SWEEP_KEYS = (
    "contacts.friction",
    "contacts.stiffness",
    "contacts.torsional_friction",
    "contacts.model",
    "contacts.normal_alignment",
    "contacts.min_separation",
    "contacts.friction_margin",
    "contacts.stability_margin",
    "hand.stiffness",
    "hand.torque_limits.lower",
    "hand.torque_limits.upper",
    "object.semi_axes",
    "object.exponents",
    "objective",
    "solver.method",
    "solver.restarts",
    "solver.seed",
    "solver.max_iter",
    "solver.tolerance",
    "solver.time_limit",
)

_SWEEP_TOP_KEYS = ("schema", "name", "base", "grid", "zip", "output")


# --------------------------------------------------------------------------------------------
# Sweeps


def _freeze(value: Any) -> Any:
    if isinstance(value, list):
        return tuple(_freeze(v) for v in value)
    return value


def _thaw(value: Any) -> Any:
    if isinstance(value, tuple):
        return [_thaw(v) for v in value]
    if isinstance(value, dict):
        return {k: _thaw(v) for k, v in value.items()}
    return value


@dataclass(frozen=True)
class SweepSpec:
    """A validated sweep file.

    base: absolute path of the base problem file.
    grid, zip: (dotted key, values) pairs in file order; values are YAML values with lists
        turned into tuples.  All zip value lists have the same length.
    output: absolute directory the points' results go to.
    """

    name: str
    base: str
    grid: tuple[tuple[str, tuple[Any, ...]], ...]
    zip: tuple[tuple[str, tuple[Any, ...]], ...] = ()
    output: str = ""
    source: str = field(default="", compare=False)

    @property
    def keys(self) -> tuple[str, ...]:
        return tuple(k for k, _ in self.grid) + tuple(k for k, _ in self.zip)

    @property
    def size(self) -> int:
        n = math.prod(len(v) for _, v in self.grid)
        return n * (len(self.zip[0][1]) if self.zip else 1)

    def points(self) -> list[dict[str, Any]]:
        """The overrides of every point, in order (plain YAML values)."""
        grid_values = [v for _, v in self.grid]
        n_zip = len(self.zip[0][1]) if self.zip else 1
        out = []
        for combo in itertools.product(*grid_values, range(n_zip)):
            point = {k: _thaw(v) for (k, _), v in zip(self.grid, combo[:-1])}
            for k, values in self.zip:
                point[k] = _thaw(values[combo[-1]])
            out.append(point)
        return out


def load_sweep(path: str | Path) -> SweepSpec:
    """Read and validate a sweep file, including its base problem and every grid point."""
    path = Path(path)
    data = read_mapping(path, "sweep file")
    src = str(path)
    base_dir = path.resolve().parent
    ck = Checker(src)
    ck.mapping(data, "", _SWEEP_TOP_KEYS, required=("base",))
    if "schema" in data and (isinstance(data["schema"], bool) or data["schema"] != SCHEMA_VERSION):
        ck.add("schema", f"expected {SCHEMA_VERSION}, got {got(data['schema'])}")
    name = ck.string(data.get("name", path.stem), "name", "a non-empty name")
    base = BAD
    if "base" in data:
        base = ck.string(data["base"], "base", "a path to a problem file")
        if base is not BAD:
            resolved = (base_dir / Path(base).expanduser()).resolve()
            if not resolved.is_file():
                base = ck.add("base", f"expected an existing problem file, got '{base}' "
                                      f"(no such file: {resolved})")
            else:
                base = str(resolved)
    grid = _sweep_table(ck, data.get("grid", {}), "grid")
    zipped = _sweep_table(ck, data.get("zip", {}), "zip")
    if grid is not BAD and zipped is not BAD:
        if not data.get("grid") and not data.get("zip"):
            ck.add("grid", "expected at least one dotted key with a list of values (in grid or "
                           "zip), got nothing")
        for key, _ in zipped:
            if key in dict(grid):
                ck.add(f"zip.{key}", "expected each key in grid or zip, not both, got it in both")
        lengths = {key: len(values) for key, values in zipped}
        if len(set(lengths.values())) > 1:
            ck.add("zip", "expected lists of equal length (they vary together), got "
                          + ", ".join(f"{k}: {n}" for k, n in lengths.items()))
    output = data.get("output", f"results/{name}" if isinstance(name, str) else "results")
    output = ck.string(output, "output", "a directory path")
    if output is not BAD:
        output = str((base_dir / Path(output).expanduser()).resolve())
    if ck.problems:
        raise ConfigError([p.line() for p in ck.problems])
    load_problem(base)  # the base itself must be valid
    sweep = SweepSpec(name=name, base=base, grid=grid, zip=zipped, output=output, source=src)
    expand_sweep(sweep)  # every point must be valid too
    return sweep


def _sweep_table(ck: Checker, value: Any, path: str
                 ) -> tuple[tuple[str, tuple[Any, ...]], ...] | Bad:
    if not isinstance(value, dict):
        return ck.add(path, f"expected a mapping of dotted keys to lists of values, got "
                            f"{got(value)}")
    out = []
    for key, values in value.items():
        if key not in SWEEP_KEYS:
            ck.add(join(path, key), f"unknown sweep key{_did_you_mean(str(key), SWEEP_KEYS)}; "
                                     f"valid keys: {', '.join(SWEEP_KEYS)}")
            continue
        if not isinstance(values, list) or not values:
            ck.add(join(path, key), f"expected a non-empty list of values, got {got(values)}")
            continue
        out.append((key, tuple(_freeze(v) for v in values)))
    return tuple(out)


def _inline_object(raw: dict, base_dir: Path) -> None:
    """Replace an included object by the snippet's mapping (so object.* can be overridden)."""
    obj = raw.get("object")
    target = obj if isinstance(obj, str) else (obj.get("include") if isinstance(obj, dict)
                                               else None)
    if isinstance(target, str):
        raw["object"] = read_mapping((base_dir / Path(target).expanduser()).resolve(),
                                      "object file", key="object")


def _set_dotted(raw: dict, key: str, value: Any) -> None:
    *parents, last = key.split(".")
    node = raw
    for part in parents:
        if not isinstance(node.get(part), dict):
            node[part] = {}
        node = node[part]
    node[last] = value


def expand_sweep(sweep: SweepSpec) -> list[tuple[dict[str, Any], ProblemSpec]]:
    """Every point of the sweep: (its overrides, the validated problem), in order.

    Point problems are reported per offending grid value, naming the grid key and the value:
    ``sweep.yaml: grid.contacts.friction = -0.1: contacts.friction: expected ... (points 2, 5)``.
    """
    base = Path(sweep.base)
    base_raw = read_mapping(base, "problem file")
    _inline_object(base_raw, base.parent)
    base_spec = parse_problem(base_raw, str(base), base.parent)
    width = max(4, len(str(sweep.size - 1)))
    out: list[tuple[dict[str, Any], ProblemSpec]] = []
    failures: dict[tuple[str, str], list[int]] = {}
    for i, point in enumerate(sweep.points()):
        raw = copy.deepcopy(base_raw)
        for key, value in point.items():
            _set_dotted(raw, key, copy.deepcopy(value))
        raw["name"] = f"{base_spec.name}-{i:0{width}d}"
        out_section = raw.get("output")
        raw["output"] = dict(out_section) if isinstance(out_section, dict) else {}
        raw["output"]["path"] = str(Path(sweep.output) / f"{i:0{width}d}.h5")
        spec, problems = parse_collect(raw, str(base), base.parent)
        for p in problems:
            failures.setdefault((point_where(sweep, point, p.path),
                                 f"{p.path}: {p.text}" if p.path else p.text), []).append(i)
        if spec is not None:
            out.append((point, spec))
    if failures:
        raise ConfigError(point_failures(sweep, failures))
    return out


def point_where(sweep: SweepSpec, point: dict[str, Any], path: str) -> str:
    """The grid or zip values of ``point`` that a problem at key ``path`` comes from (all of
    the point's values when none is related), as ``grid.key = value, ...``."""
    sections = {k: "grid" for k, _ in sweep.grid} | {k: "zip" for k, _ in sweep.zip}
    related = [k for k in point if k == path or k.startswith(path + ".")
               or path.startswith(k + ".") or path.startswith(k + "[")]
    return ", ".join(f"{sections[k]}.{k} = {yaml_inline(point[k])}"
                     for k in (related or list(point)))


def point_failures(sweep: SweepSpec, failures: dict[tuple[str, str], list[int]]) -> list[str]:
    """One line per (where, problem) of the sweep's points, with the points it holds for."""
    lines = []
    for (where, text), idx in failures.items():
        shown = ", ".join(map(str, idx[:5])) + (", ..." if len(idx) > 5 else "")
        lines.append(f"{sweep.source or sweep.name}: {where}: {text} "
                     f"(point{'s' if len(idx) > 1 else ''} {shown})")
    return lines


