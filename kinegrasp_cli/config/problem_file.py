"""Problem files (YAML) -> validated ProblemSpecs: the key table.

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
objective                           no        joint_energy | stiffness_match | robust (joint
                                              energy + robust_weight × the mean squared
                                              friction usage, docs/robustness.md)
robust_weight                       no        1.0 (≥ 0): objective robust's friction weight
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
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from ..errors import ConfigError
from ..errors import did_you_mean as _did_you_mean
from ..errors import fmt_num as _fmt_num
from ..specs import (
    METHODS,
    OBJECTIVES,
    SCHEMA_VERSION,
    FingerSpec,
    GeometrySpec,
    HandSpec,
    JointValues,
    ObjectSpec,
    OutputSpec,
    ProblemSpec,
    ShapeSpec,
    SolverSpec,
)
from ..settings import INPUT_RULES as RULES
from .checker import BAD, Bad, Checker, got, Problem
from .yaml_io import read_mapping, yaml_document
from .contacts import parse_contacts
from .loads import parse_loads
from .objects import parse_object

_TOP_KEYS = ("schema", "name", "planar", "hand", "object", "contacts", "objective", "solver",
             "output", "robust", "loads", "robust_weight")
_HAND_KEYS = ("urdf", "palm_link", "stiffness", "torque_limits", "fingers", "geometry")
_GEOMETRY_KEYS = ("urdf", "chains", "links", "margin")
_FINGER_KEYS = ("name", "link", "contact_point", "contact_normal", "contact_sphere")
_SOLVER_KEYS = ("method", "restarts", "workers", "seed", "max_iter", "tolerance", "time_limit")
_OUTPUT_KEYS = ("path", "keep")


# --------------------------------------------------------------------------------------------
# Problem files


def load_problem(path: str | Path) -> ProblemSpec:
    """Read and validate a problem file (SPEC §3).  Raises :class:`ConfigError`."""
    path = Path(path)
    data = read_mapping(path, "problem file")
    return parse_problem(data, str(path), path.resolve().parent)


def parse_problem(data: Mapping[str, Any], source: str, base_dir: str | Path, *,
                  check_files: bool = True) -> ProblemSpec:
    """Validate a problem as parsed from YAML.

    data: the file's top-level mapping.  source: the file name used in messages (and for the
    default name, its stem).  base_dir: the directory relative paths are relative to.
    check_files: require ``hand.urdf`` to exist (off when the URDF text comes from elsewhere,
    e.g. a results file).  Raises :class:`ConfigError` listing every problem.
    """
    spec, problems = parse_collect(data, source, Path(base_dir), check_files)
    if problems:
        raise ConfigError([p.line() for p in problems])
    assert spec is not None
    return spec


def parse_collect(data: Any, source: str, base_dir: Path, check_files: bool = True
                   ) -> tuple[ProblemSpec | None, list[Problem]]:
    ck = Checker(source)
    spec = _parse_into(ck, data, source, base_dir, check_files)
    return (None if ck.problems else spec), ck.problems


def _parse_into(ck: Checker, data: Any, source: str, base_dir: Path, check_files: bool
                ) -> ProblemSpec | None:
    if isinstance(data, Mapping) and not isinstance(data, dict):
        data = dict(data)
    if not isinstance(data, dict):
        ck.add("", f"expected a problem (a YAML mapping), got {got(data)}")
        return None
    if ck.mapping(data, "", _TOP_KEYS, required=("schema", "hand", "object", "contacts")) is BAD:
        return None
    if "schema" in data:
        schema = data["schema"]
        if isinstance(schema, bool) or schema != SCHEMA_VERSION:
            # Another schema's keys mean other things: validating further would only add noise.
            ck.problems.clear()
            ck.add("schema", f"expected {SCHEMA_VERSION} (the only problem schema this version "
                             f"of kinegrasp reads), got {got(schema)}")
            return None

    name = data.get("name", Path(source).stem)
    name = ck.string(name, "name", "a non-empty name")
    if isinstance(name, str) and ("/" in name or "\\" in name):
        name = ck.add("name", f"expected a name without path separators, got {got(name)}")

    obj = parse_object(ck, data.get("object"), base_dir) if "object" in data else BAD
    planar = _parse_planar(ck, data, obj)
    hand_data = data.get("hand")
    contacts_data = data.get("contacts")
    hand, explicit_normals = (_parse_hand(ck, hand_data, base_dir, planar, check_files)
                              if "hand" in data else (BAD, ()))
    n_params = None if obj is BAD else (1 if obj.type == "ellipse" else 2)
    fingers = None if hand is BAD else [f.name for f in hand.fingers]
    robust = ck.boolean(data.get("robust", False), "robust")
    contacts = (parse_contacts(ck, contacts_data, planar, n_params, fingers, robust is True)
                if "contacts" in data else BAD)
    if contacts is not BAD and contacts.normal_alignment and hand is not BAD:
        for i, explicit in enumerate(explicit_normals):
            if not explicit:
                ck.add(f"hand.fingers[{i}].contact_normal",
                       "expected the outward pad normal [x, y, z] (required when "
                       "contacts.normal_alignment is true), got nothing")

    if hand is not BAD:
        _sphere_problems(ck, hand, data, data.get("objective"), robust)
    loads = parse_loads(ck, data.get("loads", [{"push": RULES.robust_push}] if robust is True
                                      else None), planar)
    objective = data.get("objective", "joint_energy")
    objective = ck.choice(objective, "objective", OBJECTIVES)
    robust_weight = ck.number(data.get("robust_weight", 1.0), "robust_weight", lower=0.0)
    solver = _parse_solver(ck, _or_empty(data.get("solver")))
    output = _parse_output(ck, data, base_dir, name)

    parts = (name, planar, hand, obj, contacts, objective, solver, output, loads, robust_weight)
    if ck.problems or any(x is BAD for x in parts):
        return None
    return ProblemSpec(name=name, planar=planar, hand=hand, object=obj, contacts=contacts,
                       objective=objective, solver=solver, output=output, loads=loads,
                       robust_weight=robust_weight,
                       schema=SCHEMA_VERSION, source=source)


def _or_empty(value: Any) -> Any:
    """An optional section written with no keys (``solver:``) is null in YAML: all defaults."""
    return {} if value is None else value


def _parse_planar(ck: Checker, data: dict, obj: ObjectSpec | Bad) -> bool | Bad:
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


def _parse_hand(ck: Checker, data: Any, base_dir: Path, planar: bool | Bad,
                check_files: bool) -> tuple[HandSpec | Bad, tuple[bool, ...]]:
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


def _parse_geometry(ck: Checker, data: Any) -> GeometrySpec | None | Bad:
    """hand.geometry: none | urdf | {urdf, chains, links, margin} (docs/volumes.md)."""
    path = "hand.geometry"
    if data is None or data == "none":
        return None
    if data == "urdf":
        return GeometrySpec(urdf=True)
    if isinstance(data, str):
        return ck.add(path, f"expected none, urdf or a mapping with keys "
                            f"{', '.join(_GEOMETRY_KEYS)}, got {got(data)}"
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
        links = ck.add(f"{path}.links", f"expected a mapping link: [shapes], got {got(raw)}")
    else:
        for link in sorted(raw, key=str):
            lp = f"{path}.links.{link}"
            items = raw[link]
            if not isinstance(items, list):
                ck.add(lp, f"expected a list of shapes ({{sphere: ..}} or {{capsule: ..}}), got "
                           f"{got(items)}")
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


def _parse_shape(ck: Checker, item: Any, path: str) -> ShapeSpec | Bad:
    if not isinstance(item, dict) or len(item) != 1:
        return ck.add(path, f"expected {{sphere: {{centre, radius}}}} or {{capsule: {{a, b, "
                            f"radius}}}}, got {got(item)}")
    kind, body = next(iter(item.items()))
    if kind not in ("sphere", "capsule"):
        return ck.add(path, f"expected sphere or capsule, got {got(kind)}"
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


def _parse_torque_limits(ck: Checker, data: Any) -> tuple[JointValues | Bad, ...]:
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


def _parse_fingers(ck: Checker, data: Any, planar: bool | Bad
                   ) -> tuple[tuple[FingerSpec, ...] | Bad, tuple[bool, ...]]:
    path = "hand.fingers"
    if not isinstance(data, list) or not data:
        ck.add(path, "expected a non-empty list of fingers {name, link, contact_point, "
                     f"contact_normal}}, got {got(data)}")
        return BAD, ()
    fingers: list[FingerSpec | Bad] = []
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
                elif abs(norm - 1.0) > RULES.unit_tol:
                    normal = tuple(x / norm for x in normal)
        if any(x is BAD for x in (name, link, point, normal)):
            fingers.append(BAD)
        else:
            fingers.append(FingerSpec(name=name, link=link, contact_point=point,
                                      contact_normal=normal, contact_radius=radius))
    if any(f is BAD for f in fingers):
        return BAD, tuple(explicit)
    return tuple(fingers), tuple(explicit)


def _contact_point(ck: Checker, item: dict, fp: str, lengths: Sequence[int],
                   planar: bool | Bad) -> tuple[Any, float]:
    """A finger's contact_point, or its contact_sphere's centre and radius: (point, radius),
    radius 0 for a fixed contact point (point BAD on a problem)."""
    if ("contact_point" in item) == ("contact_sphere" in item):
        said = "both" if "contact_point" in item else "neither"
        return ck.add(fp, f"expected contact_point [x, y, z] or contact_sphere {{centre, "
                          f"radius}}, got {said}"), 0.0
    if "contact_point" in item:
        return _point3(ck, item["contact_point"], f"{fp}.contact_point", lengths, planar), 0.0
    sp, body = f"{fp}.contact_sphere", item["contact_sphere"]
    if ck.mapping(body, sp, ("centre", "radius"), required=("centre", "radius")) is BAD \
            or "centre" not in body or "radius" not in body:
        return BAD, 0.0
    centre = _point3(ck, body["centre"], f"{sp}.centre", lengths, planar)
    radius = ck.positive(body["radius"], f"{sp}.radius")
    return (BAD, 0.0) if radius is BAD else (centre, float(radius))


def _sphere_problems(ck: Checker, hand: HandSpec, data: dict, objective: Any,
                     robust: Any) -> None:
    """What a contact sphere rules out (docs/volumes.md): the stiffness-match objective, which
    does not model the touched point moving on the fingertip.  (The grasp stiffness, the
    loads and the robust preset fasten the spring where it touched: docs/robustness.md.)"""
    spheres = [i for i, f in enumerate(hand.fingers) if f.contact_radius > 0]
    if spheres and objective == "stiffness_match":
        ck.add("objective", f"expected joint_energy or robust with a contact sphere "
                            f"(hand.fingers[{spheres[0]}].contact_sphere): the stiffness match "
                            f"does not model a rolling contact, got stiffness_match")


def _point3(ck: Checker, value: Any, path: str, lengths: Sequence[int], planar: bool | Bad
            ) -> tuple[float, float, float] | Bad:
    vec = ck.vector(value, path, lengths)
    if vec is BAD:
        return BAD
    if len(vec) == 2:
        vec = (*vec, 0.0)
    if planar is True and vec[2] != 0.0:
        return ck.add(path, f"expected z = 0 in a planar problem, got z = {_fmt_num(vec[2])}")
    return vec


# -- solver, output --------------------------------------------------------------------------


def _parse_solver(ck: Checker, data: Any) -> SolverSpec | Bad:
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
                               lower=RULES.tolerance_min, upper=RULES.tolerance_max),
        "time_limit": ck.positive(data.get("time_limit", d.time_limit), f"{path}.time_limit",
                                  allow_inf=True),
    }
    if any(v is BAD for v in values.values()):
        return BAD
    return SolverSpec(**values)


def _parse_output(ck: Checker, data: dict, base_dir: Path, name: str | Bad
                  ) -> OutputSpec | None | Bad:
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


def parse_problem_text(text: str, source: str, base_dir: str | Path, *,
                       check_files: bool = True) -> ProblemSpec:
    """Parse a problem from YAML text (e.g. a results file's ``/problem/yaml``)."""
    return parse_problem(yaml_document(text, source), source, base_dir, check_files=check_files)


