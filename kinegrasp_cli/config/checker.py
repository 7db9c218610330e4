"""The validation helpers: problems collected one line each, values checked and converted."""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any, NamedTuple

from ..errors import did_you_mean as _did_you_mean
from ..errors import fmt_num as _fmt_num
from ..specs import JointValues

# --------------------------------------------------------------------------------------------
# Collecting problems


class Problem(NamedTuple):
    source: str
    path: str
    text: str

    def line(self) -> str:
        return f"{self.source}: {self.path}: {self.text}" if self.path else \
            f"{self.source}: {self.text}"


class Bad:
    """Sentinel for a value that failed validation (its problem is already recorded)."""

    def __repr__(self) -> str:
        return "<bad>"


BAD = Bad()


def join(path: str, key: object) -> str:
    return f"{path}.{key}" if path else str(key)


def got(value: Any) -> str:
    """A short description of a YAML value for ``got ...``."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return f"{str(value).lower()} (a boolean)"
    if isinstance(value, (int, float)):
        return _fmt_num(value)
    if isinstance(value, str):
        shown = value if len(value) <= 60 else value[:57] + "..."
        return f"'{shown}' (a string)" if value else "an empty string"
    if isinstance(value, list):
        return f"a list of {len(value)} item{'s' if len(value) != 1 else ''}"
    if isinstance(value, dict):
        return "a mapping"
    return f"{value!r} (a {type(value).__name__})"


class Checker:
    """Validation helpers that record problems and return the converted value or ``BAD``."""

    def __init__(self, source: str):
        self.source = source
        self.problems: list[Problem] = []

    def add(self, path: str, text: str, source: str | None = None) -> Bad:
        self.problems.append(Problem(source or self.source, path, text))
        return BAD

    def extend(self, problems: Iterable[Problem]) -> None:
        self.problems.extend(problems)

    # -- structure ----------------------------------------------------------------------------

    def mapping(self, value: Any, path: str, allowed: Sequence[str],
                required: Sequence[str] = ()) -> dict | Bad:
        if not isinstance(value, dict):
            return self.add(path, f"expected a mapping with keys {', '.join(allowed)}, "
                                  f"got {got(value)}")
        for key in value:
            if not isinstance(key, str):
                self.add(path, f"expected string keys, got key {got(key)}")
            elif key not in allowed:
                self.add(join(path, key), f"unknown key{_did_you_mean(key, allowed)}; "
                                           f"valid keys: {', '.join(allowed)}")
        for key in required:
            if key not in value:
                self.add(join(path, key), "expected a value (required key), got nothing")
        return value

    def choice(self, value: Any, path: str, choices: Sequence[str]) -> str | Bad:
        if isinstance(value, str) and value in choices:
            return value
        hint = _did_you_mean(value, choices) if isinstance(value, str) else ""
        return self.add(path, f"expected one of {', '.join(choices)}, got {got(value)}{hint}")

    def string(self, value: Any, path: str, what: str = "a non-empty string") -> str | Bad:
        if isinstance(value, str) and value.strip():
            return value
        return self.add(path, f"expected {what}, got {got(value)}")

    def boolean(self, value: Any, path: str) -> bool | Bad:
        if isinstance(value, bool):
            return value
        return self.add(path, f"expected true or false, got {got(value)}")

    # -- numbers ------------------------------------------------------------------------------

    def number(self, value: Any, path: str, *, lower: float | None = None, strict: bool = False,
               upper: float | None = None, allow_inf: bool = False) -> float | Bad:
        """A real number (bool is not one); ``lower`` with ``strict`` means ``> lower``."""
        want = _number_phrase(lower, strict, upper)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return self.add(path, f"expected {want}, got {got(value)}")
        x = float(value)
        if math.isnan(x) or (math.isinf(x) and not allow_inf):
            return self.add(path, f"expected {want} (finite), got {_fmt_num(x)}")
        if lower is not None and (x < lower or (strict and x == lower)):
            return self.add(path, f"expected {want}, got {_fmt_num(value)}")
        if upper is not None and x > upper:
            return self.add(path, f"expected {want}, got {_fmt_num(value)}")
        return x

    def positive(self, value: Any, path: str, allow_inf: bool = False) -> float | Bad:
        return self.number(value, path, lower=0.0, strict=True, allow_inf=allow_inf)

    def integer(self, value: Any, path: str, minimum: int | None = None) -> int | Bad:
        want = "an integer" if minimum is None else f"an integer >= {minimum}"
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return self.add(path, f"expected {want}, got {got(value)}")
        if isinstance(value, float) and not (math.isfinite(value) and value.is_integer()):
            return self.add(path, f"expected {want}, got {_fmt_num(value)}")
        n = int(value)
        if minimum is not None and n < minimum:
            return self.add(path, f"expected {want}, got {n}")
        return n

    def vector(self, value: Any, path: str, lengths: Sequence[int], **number_kw: Any
               ) -> tuple[float, ...] | Bad:
        """A list of numbers whose length is one of ``lengths``."""
        want = " or ".join(str(n) for n in lengths)
        if not isinstance(value, list):
            return self.add(path, f"expected a list of {want} numbers, got {got(value)}")
        if len(value) not in lengths:
            return self.add(path, f"expected a list of {want} numbers, got {got(value)}")
        items = [self.number(v, f"{path}[{i}]", **number_kw) for i, v in enumerate(value)]
        if any(x is BAD for x in items):
            return BAD
        return tuple(items)

    def joint_values(self, value: Any, path: str, **number_kw: Any) -> JointValues | Bad:
        """A per-joint value: a scalar, a list in joint order or a {joint_name: value} map."""
        if isinstance(value, list):
            if not value:
                return self.add(path, "expected a number, a list of numbers (one per joint) or "
                                      "a {joint: value} mapping, got an empty list")
            items = [self.number(v, f"{path}[{i}]", **number_kw) for i, v in enumerate(value)]
            return BAD if any(x is BAD for x in items) else tuple(items)
        if isinstance(value, dict):
            if not value:
                return self.add(path, "expected a number, a list of numbers (one per joint) or "
                                      "a {joint: value} mapping, got an empty mapping")
            pairs = []
            for name, v in value.items():
                if not isinstance(name, str) or not name:
                    self.add(path, f"expected joint names as keys, got key {got(name)}")
                    continue
                x = self.number(v, join(path, name), **number_kw)
                if x is not BAD:
                    pairs.append((name, x))
            if len(pairs) != len(value):
                return BAD
            return tuple(sorted(pairs))
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return self.add(path, "expected a number, a list of numbers (one per joint) or a "
                                  f"{{joint: value}} mapping, got {got(value)}")
        return self.number(value, path, **number_kw)


def _number_phrase(lower: float | None, strict: bool, upper: float | None) -> str:
    if lower == 0.0 and strict and upper is None:
        return "a positive number"
    parts = []
    if lower is not None:
        parts.append(f"{'>' if strict else '>='} {_fmt_num(lower)}")
    if upper is not None:
        parts.append(f"<= {_fmt_num(upper)}")
    return "a number" + (" " + " and ".join(parts) if parts else "")


