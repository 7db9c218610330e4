"""Problem and sweep files (YAML) -> validated specs.  The only module that imports yaml.

Problem file, schema 1 (SPEC §3).  All values SI: [m], [rad], [N], [N·m], [N/m], [N·m/rad].
Relative paths are relative to the problem file.  Unknown keys are errors.

==================================  ========  ================================================
key                                 required  default / notes
==================================  ========  ================================================
schema                              yes       must be 1
name                                no        the file's stem
planar                              no        true iff the object is an ellipse; an explicit
                                              value must agree with the object
hand.urdf                           yes       path to an existing file
hand.palm_link                      yes
hand.stiffness                      yes       K_q > 0 [N·m/rad]: scalar, list in joint order,
                                              or {joint_name: value} (every joint named)
hand.torque_limits.lower            no        0.0 [N·m], ≥ 0; same three forms
hand.torque_limits.upper            no        .inf [N·m], > lower per joint
hand.fingers[i].name / .link        yes       names unique
hand.fingers[i].contact_point       yes*      [x, y, z] in the link frame [m] (planar: [x, y]
                                              or z = 0); *or contact_sphere, not both
hand.fingers[i].contact_sphere      no        {centre: [x, y, z], radius: r > 0} in the link
                                              frame [m]: the contact rolls on this fingertip
                                              sphere (docs/volumes.md); not with objective
                                              stiffness_match, contacts.stability_margin,
                                              loads or robust
hand.fingers[i].contact_normal      no*       [1, 0, 0]; *required with normal alignment;
                                              normalised; must not be zero
hand.geometry                       no        none (the paper's line model) | urdf | a mapping
                                              {urdf, chains, links, margin}: collision shapes
                                              and clearance (docs/volumes.md)
hand.geometry.urdf                  no        false: read the URDF's <collision> shapes
hand.geometry.chains                no        null | radius > 0 [m]: a capsule along every
                                              chain link, joint origin to joint origin
hand.geometry.links                 no        {link: [{sphere: {centre, radius}} |
                                              {capsule: {a, b, radius}}, ...]}: replaces the
                                              link's other shapes ([] = none)
hand.geometry.margin                no        0 [m], >= 0: least clearance
object                              yes       a mapping, {include: path}, or a plain path to an
                                              object snippet (a YAML mapping of the keys below)
object.type                         yes       ellipse | ellipsoid | sphere | superquadric |
                                              cylinder
object.semi_axes                    yes*      ellipse [a, b]; ellipsoid, superquadric [a, b, c];
                                              sphere: `radius` or semi_axes [r, r, r];
                                              cylinder: `radius` + `half_length`, or semi_axes
                                              [a, b, half_length] (elliptic section)
object.exponents                    no        superquadric only, [ε1, ε2] in (0, 2] (convex),
                                              default [1, 1]
object.rounding                     no        cylinder only: ε1 in (0, 1], default 0.1
                                              (exponents (rounding, 1))
contacts.model                      yes       PC | PCWF | SF
contacts.friction                   yes*      μ > 0; optional for PC (default 0)
contacts.torsional_friction         no        ν, default 0; SF requires ν > 0
contacts.stiffness                  yes       springs > 0 in P_c's order, expanded to length h:
                                              PC [k_n] or k_n; PCWF planar [k_n, k_t] or k;
                                              PCWF spatial [k_n, k_t], [k_n, k_t, k_t] or k
                                              (tangents equal: the basis is arbitrary);
                                              SF planar [k_n, k_t, k_tor]; SF spatial
                                              [k_n, k_t, k_tor] or [k_n, k_t, k_t, k_tor]
                                              (k_tor [N·m/rad]; no scalar form for SF)
contacts.normal_alignment           no        false
contacts.min_separation             no        0 [m]: least distance between two fingers'
                                              contact points (finger-collision guard; 0 = off)
contacts.friction_margin            no        0 (0 .. 0.9; robust: 0.2): every contact force
                                              stays within (1 − margin) μ (and ν) of its cone
contacts.stability_margin           no        null = off (robust: 0): a grasp verifies only
                                              if its grasp stiffness's smallest eigenvalue, in
                                              natural units, exceeds it (docs/robustness.md)
robust                              no        false; true: the robust preset's defaults for
                                              the two keys above (explicit keys win)
loads                               no        [] : external wrenches the grasp must carry,
                                              each {force: [..], moment: [..], frame: object |
                                              palm}, {gravity: {mass, directions: 6 | 4, g}}
                                              (the weight along ±x, ±y(, ±z)), {box: {force,
                                              moment}} (± each along/about each axis) or
                                              {push: β}: β × the grasp's mean normal force
                                              along ±x, ±y, ±z (planar: ±x, ±y and β f_n L
                                              about ±z), as simulate pushes; robust: [{push:
                                              0.5}]
contacts.regions                    no        null; or a list with one entry per finger, or a
                                              map {finger: region}; a region is null,
                                              {gamma_bounds: [[lo, hi], ...]} or {point: [γ...]}
                                              (one entry per surface parameter: 1 for an
                                              ellipse, 2 otherwise)
objective                           no        joint_energy | stiffness_match
solver.method                       no        slsqp | trust-constr
solver.restarts / workers / seed    no        64 (≥ 1) / 0 = all cores (≥ 0) / 0 (≥ 0)
solver.max_iter / tolerance         no        500 (≥ 1) / 1e-6 (1e-14 .. 1e-2)
solver.time_limit                   no        60 [s] per restart (> 0, .inf allowed)
output.path                         no        results/<name>.h5 (relative to the problem file)
output.keep                         no        32 (≥ 1)
==================================  ========  ================================================

``output: null`` means "no output configured" (``ProblemSpec.output is None``).
Booleans are not numbers; integers must be integral; NaN is never accepted and infinity only
for ``hand.torque_limits.upper`` and ``solver.time_limit``.  The YAML dialect is YAML 1.1 with
two YAML-1.2 fixes: only true/false are booleans (not yes/no/on/off), and ``1e-6`` is a float.

Every problem is collected and reported at once as a :class:`ConfigError`, one line each:
``<file>: <key.path>: expected <X>, got <Y>``.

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
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import yaml

from .errors import ConfigError
from .errors import did_you_mean as _did_you_mean
from .errors import fmt_num as _fmt_num
from .joint_values import ProblemArrays, resolve_joint_values, resolve_problem_arrays
from .specs import (
    CONTACT_MODELS,
    GRAVITY,
    METHODS,
    OBJECT_TYPES,
    OBJECTIVES,
    SCHEMA_VERSION,
    ContactSpec,
    FingerSpec,
    GeometrySpec,
    HandSpec,
    ShapeSpec,
    JointValues,
    LoadSpec,
    ObjectSpec,
    OutputSpec,
    ProblemSpec,
    RegionSpec,
    SolverSpec,
)

__all__ = [
    "SWEEP_KEYS",
    "ProblemArrays",
    "SweepSpec",
    "dump_problem",
    "expand_sweep",
    "load_problem",
    "load_sweep",
    "parse_problem",
    "parse_problem_text",
    "problem_to_dict",
    "resolve_joint_values",
    "resolve_problem_arrays",
]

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

_TOP_KEYS = ("schema", "name", "planar", "hand", "object", "contacts", "objective", "solver",
             "output", "robust", "loads")
_HAND_KEYS = ("urdf", "palm_link", "stiffness", "torque_limits", "fingers", "geometry")
_GEOMETRY_KEYS = ("urdf", "chains", "links", "margin")
_FINGER_KEYS = ("name", "link", "contact_point", "contact_normal", "contact_sphere")
_CONTACT_KEYS = ("model", "friction", "torsional_friction", "stiffness", "normal_alignment",
                 "regions", "min_separation", "friction_margin", "stability_margin")
# The robust preset (``robust: true``): what a grasp must have beyond the paper's model to hold
# when replayed in physics and pushed (docs/robustness.md); explicit keys win.
ROBUST_FRICTION_MARGIN = 0.2
ROBUST_STABILITY_MARGIN = 0.0
# A friction margin leaves (1 − margin) μ: above 0.9 almost no friction would be left.
FRICTION_MARGIN_MAX = 0.9
# The verification tolerance a problem may ask for: verified grasps reach violations of 1e-16
# to 1e-12 (Example 1 at 1e-12: 13 of 16 restarts verified, at 1e-13 8 of 16), so a smaller
# one verifies by chance; a larger one than 1e-2 calls a grasp whose springs or equilibrium
# are off by more than a percent feasible.
TOLERANCE_RANGE = (1e-14, 1e-2)
_SOLVER_KEYS = ("method", "restarts", "workers", "seed", "max_iter", "tolerance", "time_limit")
_OUTPUT_KEYS = ("path", "keep")
_SWEEP_TOP_KEYS = ("schema", "name", "base", "grid", "zip", "output")
_OBJECT_KEYS = {
    "ellipse": ("type", "semi_axes"),
    "ellipsoid": ("type", "semi_axes"),
    "sphere": ("type", "radius", "semi_axes"),
    "superquadric": ("type", "semi_axes", "exponents"),
    "cylinder": ("type", "radius", "half_length", "semi_axes", "rounding"),
}
_DEFAULT_ROUNDING = 0.1
_UNIT_TOL = 1e-12  # a normal this close to unit length is kept bit-for-bit (dump round trip)


# --------------------------------------------------------------------------------------------
# YAML reading


class _Loader(yaml.SafeLoader):
    """SafeLoader with YAML 1.2 booleans (true/false only) and floats (``1e-6`` is a float)."""


_BOOL_TAG = "tag:yaml.org,2002:bool"
_FLOAT_TAG = "tag:yaml.org,2002:float"
_Loader.yaml_implicit_resolvers = {
    ch: [(tag, rx) for tag, rx in resolvers if tag not in (_BOOL_TAG, _FLOAT_TAG)]
    for ch, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()
}
_Loader.add_implicit_resolver(
    _BOOL_TAG, re.compile(r"^(?:true|True|TRUE|false|False|FALSE)$"), list("tTfF")
)
_Loader.add_implicit_resolver(
    _FLOAT_TAG,
    re.compile(
        r"""^(?:[-+]?[0-9][0-9_]*\.[0-9_]*(?:[eE][-+]?[0-9]+)?
            |[-+]?\.[0-9][0-9_]*(?:[eE][-+]?[0-9]+)?
            |[-+]?[0-9][0-9_]*[eE][-+]?[0-9]+
            |[-+]?\.(?:inf|Inf|INF)
            |\.(?:nan|NaN|NAN))$""",
        re.VERBOSE,
    ),
    list("-+0123456789."),
)


def _duplicate_keys(node: yaml.Node, path: str, source: str, out: list[str]) -> None:
    """Report every mapping key that occurs twice (PyYAML silently keeps the last one)."""
    if isinstance(node, yaml.MappingNode):
        seen: dict[str, int] = {}
        for key_node, value_node in node.value:
            if isinstance(key_node, yaml.ScalarNode) and key_node.tag != "tag:yaml.org,2002:merge":
                key = key_node.value
                line = key_node.start_mark.line + 1
                if key in seen:
                    out.append(
                        f"{source}: {_join(path, key)}: expected each key once, got a duplicate "
                        f"on line {line} (first on line {seen[key]})"
                    )
                else:
                    seen[key] = line
                child = _join(path, key)
            else:
                child = path
            _duplicate_keys(value_node, child, source, out)
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            _duplicate_keys(item, f"{path}[{i}]", source, out)


def _read_yaml(path: Path, what: str, key: str = "") -> Any:
    """Read one YAML document; missing file, bad YAML and duplicate keys raise ConfigError.

    ``key`` names the key that points at this file (for an include), to locate the problem.
    """
    where = f"{key}: " if key else ""
    if not path.exists():
        raise ConfigError(f"{path}: {where}expected an existing {what}, got no such file")
    if path.is_dir():
        raise ConfigError(f"{path}: {where}expected a {what}, got a directory")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: expected UTF-8 text, got an undecodable byte at offset "
                          f"{exc.start}") from None
    except OSError as exc:
        raise ConfigError(f"{path}: {where}expected a readable {what}, got {exc.strerror}") from None
    return _yaml_document(text, str(path))


def _yaml_document(text: str, source: str) -> Any:
    """The one YAML document in ``text``; bad YAML and duplicate keys raise ConfigError, one
    line each (located by line and column where the parser knows them)."""
    loader = _Loader(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        dups: list[str] = []
        _duplicate_keys(node, "", source, dups)
        if dups:
            raise ConfigError(dups)
        return loader.construct_document(node)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        loc = f"line {mark.line + 1}, column {mark.column + 1}: " if mark else ""
        problem = exc.problem or exc.context or "a syntax error"
        raise ConfigError(f"{source}: {loc}expected valid YAML, got {problem}") from None
    except yaml.YAMLError as exc:
        detail = " ".join(str(exc).split())  # (one line)
        raise ConfigError(f"{source}: expected valid YAML, got {detail}") from None
    finally:
        loader.dispose()


def _read_mapping(path: Path, what: str, key: str = "") -> dict:
    data = _read_yaml(path, what, key)
    if data is None:
        raise ConfigError(f"{path}: expected a {what} (a YAML mapping), got an empty file")
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a {what} (a YAML mapping), got {_got(data)}")
    return data


# --------------------------------------------------------------------------------------------
# Collecting problems


class _Problem(NamedTuple):
    source: str
    path: str
    text: str

    def line(self) -> str:
        return f"{self.source}: {self.path}: {self.text}" if self.path else \
            f"{self.source}: {self.text}"


class _Bad:
    """Sentinel for a value that failed validation (its problem is already recorded)."""

    def __repr__(self) -> str:
        return "<bad>"


BAD = _Bad()


def _join(path: str, key: object) -> str:
    return f"{path}.{key}" if path else str(key)


def _got(value: Any) -> str:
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


class _Checker:
    """Validation helpers that record problems and return the converted value or ``BAD``."""

    def __init__(self, source: str):
        self.source = source
        self.problems: list[_Problem] = []

    def add(self, path: str, text: str, source: str | None = None) -> _Bad:
        self.problems.append(_Problem(source or self.source, path, text))
        return BAD

    def extend(self, problems: Iterable[_Problem]) -> None:
        self.problems.extend(problems)

    # -- structure ----------------------------------------------------------------------------

    def mapping(self, value: Any, path: str, allowed: Sequence[str],
                required: Sequence[str] = ()) -> dict | _Bad:
        if not isinstance(value, dict):
            return self.add(path, f"expected a mapping with keys {', '.join(allowed)}, "
                                  f"got {_got(value)}")
        for key in value:
            if not isinstance(key, str):
                self.add(path, f"expected string keys, got key {_got(key)}")
            elif key not in allowed:
                self.add(_join(path, key), f"unknown key{_did_you_mean(key, allowed)}; "
                                           f"valid keys: {', '.join(allowed)}")
        for key in required:
            if key not in value:
                self.add(_join(path, key), "expected a value (required key), got nothing")
        return value

    def choice(self, value: Any, path: str, choices: Sequence[str]) -> str | _Bad:
        if isinstance(value, str) and value in choices:
            return value
        hint = _did_you_mean(value, choices) if isinstance(value, str) else ""
        return self.add(path, f"expected one of {', '.join(choices)}, got {_got(value)}{hint}")

    def string(self, value: Any, path: str, what: str = "a non-empty string") -> str | _Bad:
        if isinstance(value, str) and value.strip():
            return value
        return self.add(path, f"expected {what}, got {_got(value)}")

    def boolean(self, value: Any, path: str) -> bool | _Bad:
        if isinstance(value, bool):
            return value
        return self.add(path, f"expected true or false, got {_got(value)}")

    # -- numbers ------------------------------------------------------------------------------

    def number(self, value: Any, path: str, *, lower: float | None = None, strict: bool = False,
               upper: float | None = None, allow_inf: bool = False) -> float | _Bad:
        """A real number (bool is not one); ``lower`` with ``strict`` means ``> lower``."""
        want = _number_phrase(lower, strict, upper)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return self.add(path, f"expected {want}, got {_got(value)}")
        x = float(value)
        if math.isnan(x) or (math.isinf(x) and not allow_inf):
            return self.add(path, f"expected {want} (finite), got {_fmt_num(x)}")
        if lower is not None and (x < lower or (strict and x == lower)):
            return self.add(path, f"expected {want}, got {_fmt_num(value)}")
        if upper is not None and x > upper:
            return self.add(path, f"expected {want}, got {_fmt_num(value)}")
        return x

    def positive(self, value: Any, path: str, allow_inf: bool = False) -> float | _Bad:
        return self.number(value, path, lower=0.0, strict=True, allow_inf=allow_inf)

    def integer(self, value: Any, path: str, minimum: int | None = None) -> int | _Bad:
        want = "an integer" if minimum is None else f"an integer >= {minimum}"
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return self.add(path, f"expected {want}, got {_got(value)}")
        if isinstance(value, float) and not (math.isfinite(value) and value.is_integer()):
            return self.add(path, f"expected {want}, got {_fmt_num(value)}")
        n = int(value)
        if minimum is not None and n < minimum:
            return self.add(path, f"expected {want}, got {n}")
        return n

    def vector(self, value: Any, path: str, lengths: Sequence[int], **number_kw: Any
               ) -> tuple[float, ...] | _Bad:
        """A list of numbers whose length is one of ``lengths``."""
        want = " or ".join(str(n) for n in lengths)
        if not isinstance(value, list):
            return self.add(path, f"expected a list of {want} numbers, got {_got(value)}")
        if len(value) not in lengths:
            return self.add(path, f"expected a list of {want} numbers, got {_got(value)}")
        items = [self.number(v, f"{path}[{i}]", **number_kw) for i, v in enumerate(value)]
        if any(x is BAD for x in items):
            return BAD
        return tuple(items)

    def joint_values(self, value: Any, path: str, **number_kw: Any) -> JointValues | _Bad:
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
                    self.add(path, f"expected joint names as keys, got key {_got(name)}")
                    continue
                x = self.number(v, _join(path, name), **number_kw)
                if x is not BAD:
                    pairs.append((name, x))
            if len(pairs) != len(value):
                return BAD
            return tuple(sorted(pairs))
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return self.add(path, "expected a number, a list of numbers (one per joint) or a "
                                  f"{{joint: value}} mapping, got {_got(value)}")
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


# --------------------------------------------------------------------------------------------
# Problem files


def load_problem(path: str | Path) -> ProblemSpec:
    """Read and validate a problem file (SPEC §3).  Raises :class:`ConfigError`."""
    path = Path(path)
    data = _read_mapping(path, "problem file")
    return parse_problem(data, str(path), path.resolve().parent)


def parse_problem(data: Mapping[str, Any], source: str, base_dir: str | Path, *,
                  check_files: bool = True) -> ProblemSpec:
    """Validate a problem as parsed from YAML.

    data: the file's top-level mapping.  source: the file name used in messages (and for the
    default name, its stem).  base_dir: the directory relative paths are relative to.
    check_files: require ``hand.urdf`` to exist (off when the URDF text comes from elsewhere,
    e.g. a results file).  Raises :class:`ConfigError` listing every problem.
    """
    spec, problems = _parse_collect(data, source, Path(base_dir), check_files)
    if problems:
        raise ConfigError([p.line() for p in problems])
    assert spec is not None
    return spec


def _parse_collect(data: Any, source: str, base_dir: Path, check_files: bool = True
                   ) -> tuple[ProblemSpec | None, list[_Problem]]:
    ck = _Checker(source)
    spec = _parse_into(ck, data, source, base_dir, check_files)
    return (None if ck.problems else spec), ck.problems


def _parse_into(ck: _Checker, data: Any, source: str, base_dir: Path, check_files: bool
                ) -> ProblemSpec | None:
    if isinstance(data, Mapping) and not isinstance(data, dict):
        data = dict(data)
    if not isinstance(data, dict):
        ck.add("", f"expected a problem (a YAML mapping), got {_got(data)}")
        return None
    if ck.mapping(data, "", _TOP_KEYS, required=("schema", "hand", "object", "contacts")) is BAD:
        return None
    if "schema" in data:
        schema = data["schema"]
        if isinstance(schema, bool) or schema != SCHEMA_VERSION:
            # Another schema's keys mean other things: validating further would only add noise.
            ck.problems.clear()
            ck.add("schema", f"expected {SCHEMA_VERSION} (the only problem schema this version "
                             f"of kinegrasp reads), got {_got(schema)}")
            return None

    name = data.get("name", Path(source).stem)
    name = ck.string(name, "name", "a non-empty name")
    if isinstance(name, str) and ("/" in name or "\\" in name):
        name = ck.add("name", f"expected a name without path separators, got {_got(name)}")

    obj = _parse_object(ck, data.get("object"), base_dir) if "object" in data else BAD
    planar = _parse_planar(ck, data, obj)
    hand_data = data.get("hand")
    contacts_data = data.get("contacts")
    hand, explicit_normals = (_parse_hand(ck, hand_data, base_dir, planar, check_files)
                              if "hand" in data else (BAD, ()))
    n_params = None if obj is BAD else (1 if obj.type == "ellipse" else 2)
    fingers = None if hand is BAD else [f.name for f in hand.fingers]
    robust = ck.boolean(data.get("robust", False), "robust")
    contacts = (_parse_contacts(ck, contacts_data, planar, n_params, fingers, robust is True)
                if "contacts" in data else BAD)
    if contacts is not BAD and contacts.normal_alignment and hand is not BAD:
        for i, explicit in enumerate(explicit_normals):
            if not explicit:
                ck.add(f"hand.fingers[{i}].contact_normal",
                       "expected the outward pad normal [x, y, z] (required when "
                       "contacts.normal_alignment is true), got nothing")

    if hand is not BAD:
        _sphere_problems(ck, hand, data, data.get("objective"), robust)
    loads = _parse_loads(ck, data.get("loads", [{"push": ROBUST_PUSH}] if robust is True
                                      else None), planar)
    objective = data.get("objective", "joint_energy")
    objective = ck.choice(objective, "objective", OBJECTIVES)
    solver = _parse_solver(ck, _or_empty(data.get("solver")))
    output = _parse_output(ck, data, base_dir, name)

    parts = (name, planar, hand, obj, contacts, objective, solver, output, loads)
    if ck.problems or any(x is BAD for x in parts):
        return None
    return ProblemSpec(name=name, planar=planar, hand=hand, object=obj, contacts=contacts,
                       objective=objective, solver=solver, output=output, loads=loads,
                       schema=SCHEMA_VERSION, source=source)


def _or_empty(value: Any) -> Any:
    """An optional section written with no keys (``solver:``) is null in YAML: all defaults."""
    return {} if value is None else value


def _parse_planar(ck: _Checker, data: dict, obj: ObjectSpec | _Bad) -> bool | _Bad:
    if "planar" not in data:
        return False if obj is BAD else obj.planar
    planar = ck.boolean(data["planar"], "planar")
    if planar is BAD or obj is BAD:
        return planar
    if planar and not obj.planar:
        return ck.add("planar", f"expected false for object type '{obj.type}' (only an ellipse "
                                "is planar), got true")
    if not planar and obj.planar:
        return ck.add("planar", "expected true for an ellipse (a planar object), got false")
    return planar


# -- hand ------------------------------------------------------------------------------------


def _parse_hand(ck: _Checker, data: Any, base_dir: Path, planar: bool | _Bad,
                check_files: bool) -> tuple[HandSpec | _Bad, tuple[bool, ...]]:
    if ck.mapping(data, "hand", _HAND_KEYS, required=("urdf", "palm_link", "stiffness",
                                                      "fingers")) is BAD:
        return BAD, ()
    urdf = BAD
    if "urdf" in data:
        urdf = ck.string(data["urdf"], "hand.urdf", "a path to a URDF file")
        if urdf is not BAD:
            resolved = (base_dir / Path(urdf).expanduser()).resolve()
            if check_files and not resolved.is_file():
                what = "a directory" if resolved.is_dir() else "no such file"
                urdf = ck.add("hand.urdf", f"expected an existing URDF file, got '{urdf}' "
                                           f"({what}: {resolved})")
            else:
                urdf = str(resolved)
    palm = ck.string(data["palm_link"], "hand.palm_link", "a link name") \
        if "palm_link" in data else BAD
    stiffness = ck.joint_values(data["stiffness"], "hand.stiffness", lower=0.0, strict=True) \
        if "stiffness" in data else BAD
    lower, upper = _parse_torque_limits(ck, _or_empty(data.get("torque_limits")))
    fingers, explicit = _parse_fingers(ck, data["fingers"], planar) \
        if "fingers" in data else (BAD, ())
    geometry = _parse_geometry(ck, data.get("geometry", "none"))
    parts = (urdf, palm, stiffness, lower, upper, fingers, geometry)
    if any(x is BAD for x in parts):
        return BAD, explicit
    return HandSpec(urdf=urdf, palm_link=palm, fingers=fingers, stiffness=stiffness,
                    torque_lower=lower, torque_upper=upper, geometry=geometry), explicit


def _parse_geometry(ck: _Checker, data: Any) -> GeometrySpec | None | _Bad:
    """hand.geometry: none | urdf | {urdf, chains, links, margin} (docs/volumes.md)."""
    path = "hand.geometry"
    if data is None or data == "none":
        return None
    if data == "urdf":
        return GeometrySpec(urdf=True)
    if isinstance(data, str):
        return ck.add(path, f"expected none, urdf or a mapping with keys "
                            f"{', '.join(_GEOMETRY_KEYS)}, got {_got(data)}"
                            f"{_did_you_mean(data, ('none', 'urdf'))}")
    if ck.mapping(data, path, _GEOMETRY_KEYS) is BAD:
        return BAD
    urdf = ck.boolean(data.get("urdf", False), f"{path}.urdf")
    chains = data.get("chains")
    if chains is not None:
        chains = ck.positive(chains, f"{path}.chains")
    margin = ck.number(data.get("margin", 0.0), f"{path}.margin", lower=0.0)
    links: list = []
    raw = data.get("links", {})
    if not isinstance(raw, dict):
        links = ck.add(f"{path}.links", f"expected a mapping link: [shapes], got {_got(raw)}")
    else:
        for link in sorted(raw, key=str):
            lp = f"{path}.links.{link}"
            items = raw[link]
            if not isinstance(items, list):
                ck.add(lp, f"expected a list of shapes ({{sphere: ..}} or {{capsule: ..}}), got "
                           f"{_got(items)}")
                links = BAD
                continue
            shapes = [_parse_shape(ck, item, f"{lp}[{i}]") for i, item in enumerate(items)]
            if links is not BAD and all(x is not BAD for x in shapes):
                links.append((str(link), tuple(shapes)))
            else:
                links = BAD
    if any(x is BAD for x in (urdf, chains, margin, links)):
        return BAD
    return GeometrySpec(urdf=urdf, chains=chains, links=tuple(links), margin=margin)


def _parse_shape(ck: _Checker, item: Any, path: str) -> ShapeSpec | _Bad:
    if not isinstance(item, dict) or len(item) != 1:
        return ck.add(path, f"expected {{sphere: {{centre, radius}}}} or {{capsule: {{a, b, "
                            f"radius}}}}, got {_got(item)}")
    kind, body = next(iter(item.items()))
    if kind not in ("sphere", "capsule"):
        return ck.add(path, f"expected sphere or capsule, got {_got(kind)}"
                            f"{_did_you_mean(str(kind), ('sphere', 'capsule'))}")
    keys = ("centre", "radius") if kind == "sphere" else ("a", "b", "radius")
    sp = f"{path}.{kind}"
    if ck.mapping(body, sp, keys, required=keys) is BAD or any(k not in body for k in keys):
        return BAD
    radius = ck.positive(body["radius"], f"{sp}.radius")
    ends = [ck.vector(body[k], f"{sp}.{k}", (3,)) for k in keys[:-1]]
    if radius is BAD or any(e is BAD for e in ends):
        return BAD
    a, b = (ends[0], ends[0]) if kind == "sphere" else (ends[0], ends[1])
    return ShapeSpec(kind=kind, a=tuple(a), b=tuple(b), radius=radius)


def _parse_torque_limits(ck: _Checker, data: Any) -> tuple[JointValues | _Bad, ...]:
    path = "hand.torque_limits"
    if ck.mapping(data, path, ("lower", "upper")) is BAD:
        return BAD, BAD
    lower = ck.joint_values(data.get("lower", 0.0), f"{path}.lower", lower=0.0)
    upper = ck.joint_values(data.get("upper", math.inf), f"{path}.upper", lower=0.0, strict=True,
                            allow_inf=True)
    if lower is BAD or upper is BAD:
        return lower, upper
    # Compare what can be compared before the joint order is known (the rest: at resolve time).
    lo_list = [lower] if isinstance(lower, float) else list(lower)
    up_list = [upper] if isinstance(upper, float) else list(upper)
    lo_is_map = lo_list and isinstance(lo_list[0], tuple)
    up_is_map = up_list and isinstance(up_list[0], tuple)
    comparable = not lo_is_map and not up_is_map and (
        len(lo_list) == 1 or len(up_list) == 1 or len(lo_list) == len(up_list))
    if comparable:
        n = max(len(lo_list), len(up_list))
        los = lo_list * n if len(lo_list) == 1 else lo_list
        ups = up_list * n if len(up_list) == 1 else up_list
        for i, (lo, up) in enumerate(zip(los, ups)):
            if not up > lo:
                which = "" if n == 1 else f" for joint #{i}"
                ck.add(path, f"expected upper > lower{which}, got lower {_fmt_num(lo)} >= "
                             f"upper {_fmt_num(up)}")
                return BAD, BAD
    return lower, upper


def _parse_fingers(ck: _Checker, data: Any, planar: bool | _Bad
                   ) -> tuple[tuple[FingerSpec, ...] | _Bad, tuple[bool, ...]]:
    path = "hand.fingers"
    if not isinstance(data, list) or not data:
        ck.add(path, "expected a non-empty list of fingers {name, link, contact_point, "
                     f"contact_normal}}, got {_got(data)}")
        return BAD, ()
    fingers: list[FingerSpec | _Bad] = []
    explicit: list[bool] = []
    seen: dict[str, int] = {}
    lengths = (2, 3) if planar is True else (3,)
    for i, item in enumerate(data):
        fp = f"{path}[{i}]"
        explicit.append(isinstance(item, dict) and "contact_normal" in item)
        if ck.mapping(item, fp, _FINGER_KEYS, required=("name", "link")) is BAD:
            fingers.append(BAD)
            continue
        name = ck.string(item["name"], f"{fp}.name", "a finger name") if "name" in item else BAD
        if isinstance(name, str):
            if name in seen:
                name = ck.add(f"{fp}.name", f"expected a unique finger name, got '{name}' again "
                                            f"(also {path}[{seen[name]}])")
            else:
                seen[name] = i
        link = ck.string(item["link"], f"{fp}.link", "a link name") if "link" in item else BAD
        point, radius = _contact_point(ck, item, fp, lengths, planar)
        normal: Any = (1.0, 0.0, 0.0)
        if "contact_normal" in item:
            normal = _point3(ck, item["contact_normal"], f"{fp}.contact_normal", lengths, planar)
            if normal is not BAD:
                norm = math.sqrt(sum(x * x for x in normal))
                if norm == 0.0:
                    normal = ck.add(f"{fp}.contact_normal",
                                    "expected a non-zero vector (it is normalised), got [0, 0, 0]")
                elif abs(norm - 1.0) > _UNIT_TOL:
                    normal = tuple(x / norm for x in normal)
        if any(x is BAD for x in (name, link, point, normal)):
            fingers.append(BAD)
        else:
            fingers.append(FingerSpec(name=name, link=link, contact_point=point,
                                      contact_normal=normal, contact_radius=radius))
    if any(f is BAD for f in fingers):
        return BAD, tuple(explicit)
    return tuple(fingers), tuple(explicit)


def _contact_point(ck: _Checker, item: dict, fp: str, lengths: Sequence[int],
                   planar: bool | _Bad) -> tuple[Any, float]:
    """A finger's contact_point, or its contact_sphere's centre and radius: (point, radius),
    radius 0 for a fixed contact point (point BAD on a problem)."""
    if ("contact_point" in item) == ("contact_sphere" in item):
        got = "both" if "contact_point" in item else "neither"
        return ck.add(fp, f"expected contact_point [x, y, z] or contact_sphere {{centre, "
                          f"radius}}, got {got}"), 0.0
    if "contact_point" in item:
        return _point3(ck, item["contact_point"], f"{fp}.contact_point", lengths, planar), 0.0
    sp, body = f"{fp}.contact_sphere", item["contact_sphere"]
    if ck.mapping(body, sp, ("centre", "radius"), required=("centre", "radius")) is BAD \
            or "centre" not in body or "radius" not in body:
        return BAD, 0.0
    centre = _point3(ck, body["centre"], f"{sp}.centre", lengths, planar)
    radius = ck.positive(body["radius"], f"{sp}.radius")
    return (BAD, 0.0) if radius is BAD else (centre, float(radius))


def _sphere_problems(ck: _Checker, hand: HandSpec, data: dict, objective: Any,
                     robust: Any) -> None:
    """What a contact sphere rules out (docs/volumes.md): the stiffness-match objective, and
    what needs the grasp stiffness (stability margin, loads, the robust preset), which is not
    modelled for a rolling contact."""
    spheres = [i for i, f in enumerate(hand.fingers) if f.contact_radius > 0]
    if not spheres:
        return
    first = f"with a contact sphere (hand.fingers[{spheres[0]}].contact_sphere)"
    why = "the grasp stiffness of a rolling contact is not modelled"
    if objective == "stiffness_match":
        ck.add("objective", f"expected joint_energy {first}: the stiffness match does not "
                            f"model a rolling contact, got stiffness_match")
    if robust is True:
        ck.add("robust", f"expected false {first}: its stability margin and loads need the "
                         f"grasp stiffness, and {why}; got true")
        return
    contacts = data.get("contacts")
    if isinstance(contacts, dict) and contacts.get("stability_margin") is not None:
        ck.add("contacts.stability_margin", f"expected null {first}: {why}, got "
                                            f"{_got(contacts['stability_margin'])}")
    if data.get("loads"):
        ck.add("loads", f"expected none {first}: a load's equilibrium needs the grasp "
                        f"stiffness, and {why}; got {len(data['loads'])} load(s)")


def _point3(ck: _Checker, value: Any, path: str, lengths: Sequence[int], planar: bool | _Bad
            ) -> tuple[float, float, float] | _Bad:
    vec = ck.vector(value, path, lengths)
    if vec is BAD:
        return BAD
    if len(vec) == 2:
        vec = (*vec, 0.0)
    if planar is True and vec[2] != 0.0:
        return ck.add(path, f"expected z = 0 in a planar problem, got z = {_fmt_num(vec[2])}")
    return vec


# -- object ----------------------------------------------------------------------------------


def _parse_object(ck: _Checker, data: Any, base_dir: Path) -> ObjectSpec | _Bad:
    source = None
    if isinstance(data, str) or (isinstance(data, dict) and "include" in data):
        if isinstance(data, dict):
            if set(data) != {"include"}:
                return ck.add("object", "expected include to be the only key of an included "
                                        f"object, got keys {', '.join(map(str, data))}")
            if not isinstance(data["include"], str) or not data["include"].strip():
                return ck.add("object.include", f"expected a path to an object file, got "
                                                f"{_got(data['include'])}")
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
            data = _read_mapping(snippet, "object file")
        except ConfigError as exc:
            prefix = f"{snippet}: "
            for line in exc.problems:
                ck.add("", line.removeprefix(prefix), source=str(snippet))
            return BAD
        source = str(snippet)
    return _parse_object_mapping(ck, data, source)


def _parse_object_mapping(ck: _Checker, data: Any, source: str | None) -> ObjectSpec | _Bad:
    # Problems in an included snippet are reported against the snippet's file.
    sub = _Checker(source or ck.source)
    obj = _object_from(sub, data)
    ck.extend(sub.problems)
    return obj


def _object_from(ck: _Checker, data: Any) -> ObjectSpec | _Bad:
    path = "object"
    if not isinstance(data, dict):
        return ck.add(path, f"expected a mapping {{type, semi_axes, ...}}, {{include: path}} or "
                            f"a path to an object file, got {_got(data)}")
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
        rounding = ck.number(data.get("rounding", _DEFAULT_ROUNDING), f"{path}.rounding",
                             lower=0.0, strict=True, upper=1.0)
        exponents = BAD if rounding is BAD else (rounding, 1.0)
    if axes is BAD or exponents is BAD:
        return BAD
    return ObjectSpec(type=kind, semi_axes=tuple(axes), exponents=tuple(exponents))


# -- loads -----------------------------------------------------------------------------------
_LOAD_KEYS = ("force", "moment", "frame", "relative", "gravity", "box", "push")
ROBUST_PUSH = 0.5  # the robust preset's load: simulate's default push
LOAD_FRAMES = ("object", "palm")


def _vector(ck: _Checker, value: Any, path: str, planar: bool, moment: bool):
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
        return ck.add(path, f"expected a list of {want} numbers, got {_got(value)}")
    xs = [ck.number(v, f"{path}[{i}]") for i, v in enumerate(value)]
    if any(x is BAD for x in xs):
        return BAD
    return tuple(xs) + ((0.0,) if planar else ())


def _axes(planar: bool) -> list[tuple[float, float, float]]:
    axes = [(1.0, 0.0, 0.0), (0.0, 1.0, 0.0)] + ([] if planar else [(0.0, 0.0, 1.0)])
    return [tuple(s * a for a in axis) for axis in axes for s in (1.0, -1.0)]


def _parse_loads(ck: _Checker, data: Any, planar: bool | _Bad):
    if data is None:
        return ()
    if not isinstance(data, list):
        return ck.add("loads", f"expected a list of loads, got {_got(data)}")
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


def _gravity_loads(ck: _Checker, data: Any, path: str, planar: bool) -> list:
    if ck.mapping(data, path, ("mass", "directions", "g"), required=("mass",)) is BAD:
        return [BAD]
    mass = ck.positive(data["mass"], f"{path}.mass")
    g = ck.positive(data.get("g", GRAVITY), f"{path}.g")
    n_dirs = 4 if planar else 6
    directions = data.get("directions", n_dirs)
    if directions != n_dirs or isinstance(directions, bool):
        ck.add(f"{path}.directions", f"expected {n_dirs} (the weight along "
                                     f"{'±x, ±y' if planar else '±x, ±y, ±z'}), got "
                                     f"{_got(directions)}")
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


def _box_loads(ck: _Checker, data: Any, path: str, planar: bool) -> list:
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


# -- contacts --------------------------------------------------------------------------------


def _parse_contacts(ck: _Checker, data: Any, planar: bool | _Bad, n_params: int | None,
                    fingers: list[str] | None, robust: bool = False) -> ContactSpec | _Bad:
    path = "contacts"
    if ck.mapping(data, path, _CONTACT_KEYS, required=("model", "stiffness")) is BAD:
        return BAD
    model = ck.choice(data["model"], f"{path}.model", CONTACT_MODELS) if "model" in data else BAD
    if model == "PC":
        friction = ck.number(data.get("friction", 0.0), f"{path}.friction", lower=0.0)
    elif "friction" in data:
        friction = ck.positive(data["friction"], f"{path}.friction")
    elif model is not BAD:
        friction = ck.add(f"{path}.friction", f"expected the friction coefficient μ > 0 "
                                              f"(required for {model}), got nothing")
    else:
        friction = BAD
    if model == "SF":
        torsional = ck.positive(data.get("torsional_friction", 0.0),
                                f"{path}.torsional_friction")
        if torsional is BAD and "torsional_friction" not in data:
            ck.problems[-1] = ck.problems[-1]._replace(
                text="expected the torsional friction ν > 0 (required for SF), got nothing")
    else:
        torsional = ck.number(data.get("torsional_friction", 0.0), f"{path}.torsional_friction",
                              lower=0.0)
    stiffness = BAD
    if "stiffness" in data and model is not BAD and planar is not BAD:
        stiffness = _contact_stiffness(ck, data["stiffness"], f"{path}.stiffness", model, planar)
    alignment = ck.boolean(data.get("normal_alignment", False), f"{path}.normal_alignment")
    regions = _parse_regions(ck, data.get("regions"), f"{path}.regions", n_params, fingers)
    separation = ck.number(data.get("min_separation", 0.0), f"{path}.min_separation", lower=0.0)
    margin = ck.number(data.get("friction_margin", ROBUST_FRICTION_MARGIN if robust else 0.0),
                       f"{path}.friction_margin", lower=0.0, upper=FRICTION_MARGIN_MAX)
    stability = data.get("stability_margin", ROBUST_STABILITY_MARGIN if robust else None)
    if model == "SF" and stability is not None:
        # (the robust preset leaves it off for soft fingers; asked for, it is an error)
        stability = None if "stability_margin" not in data else ck.add(
            f"{path}.stability_margin", f"expected null with SF contacts (a soft finger's "
                                        f"grasp stiffness is not modelled), got {_got(stability)}")
    elif stability is not None:
        stability = ck.number(stability, f"{path}.stability_margin", lower=0.0)
    parts = (model, friction, torsional, stiffness, alignment, regions, separation, margin,
             stability)
    if any(x is BAD for x in parts):
        return BAD
    return ContactSpec(model=model, friction=friction, stiffness=stiffness,
                       torsional_friction=torsional, normal_alignment=alignment, regions=regions,
                       min_separation=separation, friction_margin=margin,
                       stability_margin=stability)


def _contact_stiffness(ck: _Checker, value: Any, path: str, model: str, planar: bool
                       ) -> tuple[float, ...] | _Bad:
    """Expand the user's springs to full length h in P_c's order (SPEC §1.3)."""
    forms = {
        ("PC", True): "k_n or [k_n]",
        ("PC", False): "k_n or [k_n]",
        ("PCWF", True): "k or [k_n, k_t]",
        ("PCWF", False): "k, [k_n, k_t] or [k_n, k_t, k_t]",
        ("SF", True): "[k_n, k_t, k_torsion]",
        ("SF", False): "[k_n, k_t, k_torsion] or [k_n, k_t, k_t, k_torsion]",
    }[(model, planar)]
    where = f"{'planar' if planar else 'spatial'} {model}"
    n_tangent = 1 if planar else 2
    if not isinstance(value, list):
        if model == "SF":
            return ck.add(path, f"expected {forms} for {where} (the torsional spring is in "
                                f"N·m/rad, so no scalar form), got {_got(value)}")
        k = ck.positive(value, path)
        if k is BAD:
            return BAD
        return (k,) if model == "PC" else (k,) * (1 + n_tangent)
    lengths = {("PC", True): (1,), ("PC", False): (1,), ("PCWF", True): (2,),
               ("PCWF", False): (2, 3), ("SF", True): (3,), ("SF", False): (3, 4)}[(model, planar)]
    if len(value) not in lengths:
        return ck.add(path, f"expected {forms} for {where}, got {_got(value)}")
    ks = ck.vector(value, path, lengths, lower=0.0, strict=True)
    if ks is BAD:
        return BAD
    if model == "PC" or planar:
        return ks
    if model == "PCWF":
        if len(ks) == 3 and ks[1] != ks[2]:
            return ck.add(path, "expected equal tangential stiffnesses (the tangent basis is "
                                f"arbitrary), got {_fmt_num(ks[1])} and {_fmt_num(ks[2])}")
        return (ks[0], ks[1], ks[1])
    # spatial SF
    if len(ks) == 4 and ks[1] != ks[2]:
        return ck.add(path, "expected equal tangential stiffnesses (the tangent basis is "
                            f"arbitrary), got {_fmt_num(ks[1])} and {_fmt_num(ks[2])}")
    return (ks[0], ks[1], ks[1], ks[-1])


def _parse_regions(ck: _Checker, value: Any, path: str, n_params: int | None,
                   fingers: list[str] | None) -> tuple[RegionSpec | None, ...] | None | _Bad:
    if value is None:
        return None
    if isinstance(value, list):
        if fingers is not None and len(value) != len(fingers):
            return ck.add(path, f"expected one region per finger ({len(fingers)}: "
                                f"{', '.join(fingers)}), got {_got(value)}")
        items = [_parse_region(ck, v, f"{path}[{i}]", n_params) for i, v in enumerate(value)]
    elif isinstance(value, dict):
        if fingers is None:
            return BAD
        by_name: dict[str, Any] = {}
        for key, v in value.items():
            if key not in fingers:
                ck.add(_join(path, key), f"expected a finger name ({', '.join(fingers)}), got "
                                         f"'{key}'{_did_you_mean(str(key), fingers)}")
            else:
                by_name[key] = v
        items = [_parse_region(ck, by_name.get(f), _join(path, f), n_params) for f in fingers]
    else:
        return ck.add(path, "expected null, a list with one region per finger or a "
                            f"{{finger: region}} mapping, got {_got(value)}")
    if any(r is BAD for r in items):
        return BAD
    return None if all(r is None for r in items) else tuple(items)


def _parse_region(ck: _Checker, value: Any, path: str, n_params: int | None
                  ) -> RegionSpec | None | _Bad:
    if value is None:
        return None
    n_before = len(ck.problems)
    if ck.mapping(value, path, ("gamma_bounds", "point")) is BAD or len(ck.problems) > n_before:
        return BAD
    if len(value) != 1:
        return ck.add(path, "expected exactly one of gamma_bounds or point, got "
                            + ("both" if len(value) == 2 else "neither"))
    if n_params is None:
        return BAD
    what = "1 surface parameter (an ellipse)" if n_params == 1 else "2 surface parameters"
    if "point" in value:
        raw = value["point"]
        if n_params == 1 and not isinstance(raw, list):
            raw = [raw]
        if isinstance(raw, list) and len(raw) != n_params:
            return ck.add(f"{path}.point", f"expected {what}, got {_got(raw)}")
        point = ck.vector(raw, f"{path}.point", (n_params,))
        return BAD if point is BAD else RegionSpec(point=point)
    bounds = value["gamma_bounds"]
    bp = f"{path}.gamma_bounds"
    if not isinstance(bounds, list) or len(bounds) != n_params:
        return ck.add(bp, f"expected a list of [lo, hi] for {what}, got {_got(bounds)}")
    pairs = []
    for i, pair in enumerate(bounds):
        lohi = ck.vector(pair, f"{bp}[{i}]", (2,))
        if lohi is BAD:
            return BAD
        if not lohi[0] < lohi[1]:
            return ck.add(f"{bp}[{i}]", f"expected lo < hi, got [{_fmt_num(lohi[0])}, "
                                        f"{_fmt_num(lohi[1])}]")
        pairs.append(lohi)
    return RegionSpec(gamma_bounds=tuple(pairs))


# -- solver, output --------------------------------------------------------------------------


def _parse_solver(ck: _Checker, data: Any) -> SolverSpec | _Bad:
    path = "solver"
    if ck.mapping(data, path, _SOLVER_KEYS) is BAD:
        return BAD
    d = SolverSpec()
    values = {
        "method": ck.choice(data.get("method", d.method), f"{path}.method", METHODS),
        "restarts": ck.integer(data.get("restarts", d.restarts), f"{path}.restarts", 1),
        "workers": ck.integer(data.get("workers", d.workers), f"{path}.workers", 0),
        "seed": ck.integer(data.get("seed", d.seed), f"{path}.seed", 0),
        "max_iter": ck.integer(data.get("max_iter", d.max_iter), f"{path}.max_iter", 1),
        "tolerance": ck.number(data.get("tolerance", d.tolerance), f"{path}.tolerance",
                               lower=TOLERANCE_RANGE[0], upper=TOLERANCE_RANGE[1]),
        "time_limit": ck.positive(data.get("time_limit", d.time_limit), f"{path}.time_limit",
                                  allow_inf=True),
    }
    if any(v is BAD for v in values.values()):
        return BAD
    return SolverSpec(**values)


def _parse_output(ck: _Checker, data: dict, base_dir: Path, name: str | _Bad
                  ) -> OutputSpec | None | _Bad:
    path = "output"
    if "output" in data and data["output"] is None:
        return None
    out = data.get("output", {})
    if ck.mapping(out, path, _OUTPUT_KEYS) is BAD:
        return BAD
    keep = ck.integer(out.get("keep", OutputSpec.__dataclass_fields__["keep"].default),
                      f"{path}.keep", 1)
    if "path" in out:
        target = ck.string(out["path"], f"{path}.path", "a path to a results file")
    elif name is BAD:
        return BAD
    else:
        target = f"results/{name}.h5"
    if target is BAD or keep is BAD:
        return BAD
    return OutputSpec(path=str((base_dir / Path(target).expanduser()).resolve()), keep=keep)


# --------------------------------------------------------------------------------------------
# Writing problems


def _joint_values_out(value: JointValues) -> Any:
    if isinstance(value, tuple):
        if value and isinstance(value[0], tuple):
            return {str(k): float(v) for k, v in value}
        return [float(v) for v in value]
    return float(value)


def _object_out(obj: ObjectSpec) -> dict:
    axes = [float(a) for a in obj.semi_axes]
    if obj.type == "sphere":
        return {"type": "sphere", "radius": axes[0]}
    if obj.type == "cylinder":
        out: dict[str, Any] = {"type": "cylinder"}
        if axes[0] == axes[1]:
            out.update(radius=axes[0], half_length=axes[2])
        else:
            out["semi_axes"] = axes
        out["rounding"] = float(obj.exponents[0])
        return out
    out = {"type": obj.type, "semi_axes": axes}
    if obj.type == "superquadric":
        out["exponents"] = [float(e) for e in obj.exponents]
    return out


def _region_out(region: RegionSpec | None) -> Any:
    if region is None:
        return None
    if region.point is not None:
        return {"point": [float(g) for g in region.point]}
    if region.gamma_bounds is not None:
        return {"gamma_bounds": [[float(lo), float(hi)] for lo, hi in region.gamma_bounds]}
    return None


def _geometry_out(g: GeometrySpec | None) -> Any:
    if g is None:
        return "none"

    def shape(sh: ShapeSpec) -> dict:
        if sh.kind == "sphere":
            return {"sphere": {"centre": [float(x) for x in sh.a], "radius": float(sh.radius)}}
        return {"capsule": {"a": [float(x) for x in sh.a], "b": [float(x) for x in sh.b],
                            "radius": float(sh.radius)}}

    return {"urdf": bool(g.urdf), "chains": None if g.chains is None else float(g.chains),
            "links": {link: [shape(sh) for sh in shapes] for link, shapes in g.links},
            "margin": float(g.margin)}


def problem_to_dict(spec: ProblemSpec) -> dict[str, Any]:
    """The problem as plain YAML-ready data, every default filled in (the inverse of parse)."""
    hand = spec.hand
    c = spec.contacts
    s = spec.solver
    return {
        "schema": spec.schema,
        "name": spec.name,
        "planar": spec.planar,
        "hand": {
            "urdf": str(Path(hand.urdf).resolve()),
            "palm_link": hand.palm_link,
            "stiffness": _joint_values_out(hand.stiffness),
            "torque_limits": {"lower": _joint_values_out(hand.torque_lower),
                              "upper": _joint_values_out(hand.torque_upper)},
            "fingers": [
                {"name": f.name, "link": f.link,
                 **({"contact_sphere": {"centre": [float(x) for x in f.contact_point],
                                        "radius": float(f.contact_radius)}}
                    if f.contact_radius > 0 else
                    {"contact_point": [float(x) for x in f.contact_point]}),
                 "contact_normal": [float(x) for x in f.contact_normal]}
                for f in hand.fingers
            ],
            "geometry": _geometry_out(hand.geometry),
        },
        "object": _object_out(spec.object),
        "contacts": {
            "model": c.model,
            "friction": float(c.friction),
            "torsional_friction": float(c.torsional_friction),
            "stiffness": [float(k) for k in c.stiffness],
            "normal_alignment": bool(c.normal_alignment),
            "regions": None if c.regions is None else [_region_out(r) for r in c.regions],
            "min_separation": float(c.min_separation),
            "friction_margin": float(c.friction_margin),
            "stability_margin": (None if c.stability_margin is None
                                 else float(c.stability_margin)),
        },
        "loads": [{"force": [float(x) for x in ld.force], "moment": [float(x) for x in ld.moment],
                   "frame": ld.frame, **({"relative": True} if ld.relative else {})}
                  for ld in spec.loads],
        "objective": spec.objective,
        "solver": {"method": s.method, "restarts": int(s.restarts), "workers": int(s.workers),
                   "seed": int(s.seed), "max_iter": int(s.max_iter),
                   "tolerance": float(s.tolerance), "time_limit": float(s.time_limit)},
        "output": None if spec.output is None else {"path": str(Path(spec.output.path).resolve()),
                                                    "keep": int(spec.output.keep)},
    }


def dump_problem(spec: ProblemSpec) -> str:
    """YAML text of the problem with every default filled in and absolute paths.

    ``parse_problem(yaml.safe_load(dump_problem(spec)), ...) == spec`` for any loaded spec.
    """
    header = (f"# kinegrasp problem, schema {spec.schema}; every default filled in"
              + (f" (from {spec.source})" if spec.source else "") + "\n")
    return header + yaml.dump(problem_to_dict(spec), Dumper=_Dumper, sort_keys=False,
                              default_flow_style=False, allow_unicode=True, width=100)


class _Dumper(yaml.SafeDumper):
    """Block mappings, flow lists of scalars (vectors read best on one line)."""


def _represent_list(dumper: yaml.SafeDumper, data: list) -> yaml.Node:
    flow = all(not isinstance(x, (list, dict)) for x in data) or all(
        isinstance(x, list) and all(not isinstance(y, (list, dict)) for y in x) for x in data)
    return dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=flow and
                                     bool(data) or None)


_Dumper.add_representer(list, _represent_list)


def parse_problem_text(text: str, source: str, base_dir: str | Path, *,
                       check_files: bool = True) -> ProblemSpec:
    """Parse a problem from YAML text (e.g. a results file's ``/problem/yaml``)."""
    return parse_problem(_yaml_document(text, source), source, base_dir, check_files=check_files)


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
    data = _read_mapping(path, "sweep file")
    src = str(path)
    base_dir = path.resolve().parent
    ck = _Checker(src)
    ck.mapping(data, "", _SWEEP_TOP_KEYS, required=("base",))
    if "schema" in data and (isinstance(data["schema"], bool) or data["schema"] != SCHEMA_VERSION):
        ck.add("schema", f"expected {SCHEMA_VERSION}, got {_got(data['schema'])}")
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


def _sweep_table(ck: _Checker, value: Any, path: str
                 ) -> tuple[tuple[str, tuple[Any, ...]], ...] | _Bad:
    if not isinstance(value, dict):
        return ck.add(path, f"expected a mapping of dotted keys to lists of values, got "
                            f"{_got(value)}")
    out = []
    for key, values in value.items():
        if key not in SWEEP_KEYS:
            ck.add(_join(path, key), f"unknown sweep key{_did_you_mean(str(key), SWEEP_KEYS)}; "
                                     f"valid keys: {', '.join(SWEEP_KEYS)}")
            continue
        if not isinstance(values, list) or not values:
            ck.add(_join(path, key), f"expected a non-empty list of values, got {_got(values)}")
            continue
        out.append((key, tuple(_freeze(v) for v in values)))
    return tuple(out)


def _inline_object(raw: dict, base_dir: Path) -> None:
    """Replace an included object by the snippet's mapping (so object.* can be overridden)."""
    obj = raw.get("object")
    target = obj if isinstance(obj, str) else (obj.get("include") if isinstance(obj, dict)
                                               else None)
    if isinstance(target, str):
        raw["object"] = _read_mapping((base_dir / Path(target).expanduser()).resolve(),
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
    base_raw = _read_mapping(base, "problem file")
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
        spec, problems = _parse_collect(raw, str(base), base.parent)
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
    return ", ".join(f"{sections[k]}.{k} = {_yaml_inline(point[k])}"
                     for k in (related or list(point)))


def point_failures(sweep: SweepSpec, failures: dict[tuple[str, str], list[int]]) -> list[str]:
    """One line per (where, problem) of the sweep's points, with the points it holds for."""
    lines = []
    for (where, text), idx in failures.items():
        shown = ", ".join(map(str, idx[:5])) + (", ..." if len(idx) > 5 else "")
        lines.append(f"{sweep.source or sweep.name}: {where}: {text} "
                     f"(point{'s' if len(idx) > 1 else ''} {shown})")
    return lines


def _yaml_inline(value: Any) -> str:
    return yaml.safe_dump(value, default_flow_style=True, width=10**6).strip().removesuffix(
        "\n...").strip()
