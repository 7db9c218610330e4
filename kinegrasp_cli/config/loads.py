"""The ``loads`` section: wrenches, gravity, box and push shorthands -> LoadSpecs."""

from __future__ import annotations

from typing import Any

from ..specs import (
    GRAVITY,
    LoadSpec,
)
from .checker import BAD, Bad, Checker, got

# -- loads -----------------------------------------------------------------------------------
_LOAD_KEYS = ("force", "moment", "frame", "relative", "gravity", "box", "push")
LOAD_FRAMES = ("object", "palm")


def _vector(ck: Checker, value: Any, path: str, planar: bool, moment: bool):
    """A force (planar [fx, fy]) or moment (planar: a number, about z) -> 3 floats."""
    if planar and moment:
        if isinstance(value, list) and len(value) == 3 and value[0] == value[1] == 0:
            value = value[2]  # the dumped form [0, 0, mz]
        x = ck.number(value, path)
        return BAD if x is BAD else (0.0, 0.0, x)
    want = 2 if planar else 3
    if isinstance(value, list) and planar and len(value) == 3 and value[2] == 0:
        value = value[:2]
    if not isinstance(value, list) or len(value) != want:
        return ck.add(path, f"expected a list of {want} numbers, got {got(value)}")
    xs = [ck.number(v, f"{path}[{i}]") for i, v in enumerate(value)]
    if any(x is BAD for x in xs):
        return BAD
    return tuple(xs) + ((0.0,) if planar else ())


def _axes(planar: bool) -> list[tuple[float, float, float]]:
    axes = [(1.0, 0.0, 0.0), (0.0, 1.0, 0.0)] + ([] if planar else [(0.0, 0.0, 1.0)])
    return [tuple(s * a for a in axis) for axis in axes for s in (1.0, -1.0)]


def parse_loads(ck: Checker, data: Any, planar: bool | Bad):
    if data is None:
        return ()
    if not isinstance(data, list):
        return ck.add("loads", f"expected a list of loads, got {got(data)}")
    if planar is BAD:
        return BAD
    out: list[LoadSpec] = []
    for i, item in enumerate(data):
        path = f"loads[{i}]"
        if ck.mapping(item, path, _LOAD_KEYS) is BAD:
            out.append(BAD)
            continue
        shorthand = [k for k in ("gravity", "box", "push") if k in item]
        if shorthand and (len(item) > 1):
            ck.add(path, f"expected {shorthand[0]} alone, got also "
                         f"{', '.join(k for k in item if k != shorthand[0])}")
            out.append(BAD)
        elif "gravity" in item:
            out += _gravity_loads(ck, item["gravity"], f"{path}.gravity", planar)
        elif "box" in item:
            out += _box_loads(ck, item["box"], f"{path}.box", planar)
        elif "push" in item:
            beta = ck.positive(item["push"], f"{path}.push")
            out += [BAD] if beta is BAD else push_loads(beta, planar)
        else:
            if "force" not in item and "moment" not in item:
                ck.add(path, "expected a force and/or a moment (or gravity, box), got neither")
                out.append(BAD)
                continue
            force = _vector(ck, item.get("force", [0, 0, 0] if not planar else [0, 0]),
                            f"{path}.force", planar, False)
            moment = _vector(ck, item.get("moment", 0 if planar else [0, 0, 0]),
                             f"{path}.moment", planar, True)
            frame = ck.choice(item.get("frame", "object"), f"{path}.frame", LOAD_FRAMES)
            relative = ck.boolean(item.get("relative", False), f"{path}.relative")
            out.append(BAD if BAD in (force, moment, frame, relative)
                       else LoadSpec(force, moment, frame, relative))
    return BAD if any(x is BAD for x in out) else tuple(out)


def _gravity_loads(ck: Checker, data: Any, path: str, planar: bool) -> list:
    if ck.mapping(data, path, ("mass", "directions", "g"), required=("mass",)) is BAD:
        return [BAD]
    mass = ck.positive(data["mass"], f"{path}.mass")
    g = ck.positive(data.get("g", GRAVITY), f"{path}.g")
    n_dirs = 4 if planar else 6
    directions = data.get("directions", n_dirs)
    if directions != n_dirs or isinstance(directions, bool):
        ck.add(f"{path}.directions", f"expected {n_dirs} (the weight along "
                                     f"{'±x, ±y' if planar else '±x, ±y, ±z'}), got "
                                     f"{got(directions)}")
        return [BAD]
    if BAD in (mass, g):
        return [BAD]
    return [LoadSpec(tuple(mass * g * a for a in axis)) for axis in _axes(planar)]


def push_loads(beta: float, planar: bool) -> list[LoadSpec]:
    """simulate's pushes as relative loads: β along each axis (planar: and β L about ±z)."""
    out = [LoadSpec(tuple(beta * a for a in axis), relative=True) for axis in _axes(planar)]
    if planar:
        out += [LoadSpec((0.0, 0.0, 0.0), (0.0, 0.0, s * beta), relative=True) for s in (1, -1)]
    return out


def _box_loads(ck: Checker, data: Any, path: str, planar: bool) -> list:
    if ck.mapping(data, path, ("force", "moment")) is BAD:
        return [BAD]
    force = ck.number(data.get("force", 0.0), f"{path}.force", lower=0.0)
    moment = ck.number(data.get("moment", 0.0), f"{path}.moment", lower=0.0)
    if BAD in (force, moment):
        return [BAD]
    out = [LoadSpec(tuple(force * a for a in axis)) for axis in _axes(planar)] if force else []
    if moment:
        turns = [(0.0, 0.0, 1.0), (0.0, 0.0, -1.0)] if planar else _axes(False)
        out += [LoadSpec((0.0, 0.0, 0.0), tuple(moment * a for a in axis)) for axis in turns]
    return out


