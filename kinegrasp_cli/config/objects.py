"""The ``object`` section: a mapping, an included snippet or a path -> ObjectSpec."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ..errors import ConfigError
from ..specs import (
    OBJECT_TYPES,
    ObjectSpec,
)
from ..settings import INPUT_RULES as RULES
from .checker import BAD, Bad, Checker, got
from .yaml_io import read_mapping

_OBJECT_KEYS = {
    "ellipse": ("type", "semi_axes"),
    "ellipsoid": ("type", "semi_axes"),
    "sphere": ("type", "radius", "semi_axes"),
    "superquadric": ("type", "semi_axes", "exponents"),
    "cylinder": ("type", "radius", "half_length", "semi_axes", "rounding"),
}


# -- object ----------------------------------------------------------------------------------


def parse_object(ck: Checker, data: Any, base_dir: Path) -> ObjectSpec | Bad:
    source = None
    if isinstance(data, str) or (isinstance(data, dict) and "include" in data):
        if isinstance(data, dict):
            if set(data) != {"include"}:
                return ck.add("object", "expected include to be the only key of an included "
                                        f"object, got keys {', '.join(map(str, data))}")
            if not isinstance(data["include"], str) or not data["include"].strip():
                return ck.add("object.include", f"expected a path to an object file, got "
                                                f"{got(data['include'])}")
            target = data["include"]
        else:
            target = data
        snippet = (base_dir / Path(target).expanduser()).resolve()
        key = "object.include" if isinstance(data, dict) else "object"
        if not snippet.is_file():
            what = "a directory" if snippet.is_dir() else "no such file"
            return ck.add(key, f"expected an existing object file, got '{target}' "
                               f"({what}: {snippet})")
        try:
            data = read_mapping(snippet, "object file")
        except ConfigError as exc:
            prefix = f"{snippet}: "
            for line in exc.problems:
                ck.add("", line.removeprefix(prefix), source=str(snippet))
            return BAD
        source = str(snippet)
    return _parse_object_mapping(ck, data, source)


def _parse_object_mapping(ck: Checker, data: Any, source: str | None) -> ObjectSpec | Bad:
    # Problems in an included snippet are reported against the snippet's file.
    sub = Checker(source or ck.source)
    obj = _object_from(sub, data)
    ck.extend(sub.problems)
    return obj


def _object_from(ck: Checker, data: Any) -> ObjectSpec | Bad:
    path = "object"
    if not isinstance(data, dict):
        return ck.add(path, f"expected a mapping {{type, semi_axes, ...}}, {{include: path}} or "
                            f"a path to an object file, got {got(data)}")
    if "type" not in data:
        return ck.add(f"{path}.type", "expected one of " + ", ".join(OBJECT_TYPES) +
                      " (required key), got nothing")
    kind = ck.choice(data["type"], f"{path}.type", OBJECT_TYPES)
    if kind is BAD:
        return BAD
    allowed = _OBJECT_KEYS[kind]
    n_before = len(ck.problems)
    ck.mapping(data, path, allowed)
    if len(ck.problems) > n_before:
        return BAD
    exponents = (1.0, 1.0)
    if kind in ("ellipse", "ellipsoid", "superquadric"):
        n = 2 if kind == "ellipse" else 3
        if "semi_axes" not in data:
            return ck.add(f"{path}.semi_axes", f"expected a list of {n} positive numbers "
                                               "(required key), got nothing")
        axes = ck.vector(data["semi_axes"], f"{path}.semi_axes", (n,), lower=0.0, strict=True)
        if kind == "superquadric" and "exponents" in data:
            exponents = ck.vector(data["exponents"], f"{path}.exponents", (2,), lower=0.0,
                                  strict=True, upper=2.0)
    elif kind == "sphere":
        if ("radius" in data) == ("semi_axes" in data):
            return ck.add(f"{path}.radius", "expected either radius or semi_axes for a sphere, "
                                            "got " + ("both" if "radius" in data else "neither"))
        if "radius" in data:
            r = ck.positive(data["radius"], f"{path}.radius")
            axes = BAD if r is BAD else (r, r, r)
        else:
            axes = ck.vector(data["semi_axes"], f"{path}.semi_axes", (3,), lower=0.0, strict=True)
            if axes is not BAD and len(set(axes)) != 1:
                axes = ck.add(f"{path}.semi_axes", "expected three equal semi-axes for a sphere "
                                                   f"(use type: ellipsoid), got {list(axes)}")
    else:  # cylinder
        if "semi_axes" in data:
            if "radius" in data or "half_length" in data:
                return ck.add(f"{path}.semi_axes", "expected either semi_axes or radius + "
                                                   "half_length for a cylinder, got both")
            axes = ck.vector(data["semi_axes"], f"{path}.semi_axes", (3,), lower=0.0, strict=True)
        else:
            r = ck.positive(data["radius"], f"{path}.radius") if "radius" in data else \
                ck.add(f"{path}.radius", "expected a positive number (required key), got nothing")
            hl = ck.positive(data["half_length"], f"{path}.half_length") \
                if "half_length" in data else \
                ck.add(f"{path}.half_length", "expected a positive number (required key), got "
                                              "nothing")
            axes = BAD if r is BAD or hl is BAD else (r, r, hl)
        rounding = ck.number(data.get("rounding", RULES.cylinder_rounding), f"{path}.rounding",
                             lower=0.0, strict=True, upper=1.0)
        exponents = BAD if rounding is BAD else (rounding, 1.0)
    if axes is BAD or exponents is BAD:
        return BAD
    return ObjectSpec(type=kind, semi_axes=tuple(axes), exponents=tuple(exponents))


