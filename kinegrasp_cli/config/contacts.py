"""The ``contacts`` section: the contact model, friction, springs, regions and margins."""

from __future__ import annotations

from typing import Any

from ..errors import did_you_mean as _did_you_mean
from ..errors import fmt_num as _fmt_num
from ..specs import (
    CONTACT_MODELS,
    ContactSpec,
    RegionSpec,
)
from ..settings import INPUT_RULES as RULES
from .checker import BAD, Bad, Checker, got, join

_CONTACT_KEYS = ("model", "friction", "torsional_friction", "stiffness", "normal_alignment",
                 "regions", "min_separation", "friction_margin", "stability_margin")


# -- contacts --------------------------------------------------------------------------------


def parse_contacts(ck: Checker, data: Any, planar: bool | Bad, n_params: int | None,
                    fingers: list[str] | None, robust: bool = False) -> ContactSpec | Bad:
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
    margin = ck.number(data.get("friction_margin", RULES.robust_friction_margin if robust else 0.0),
                       f"{path}.friction_margin", lower=0.0, upper=RULES.friction_margin_max)
    stability = data.get("stability_margin", RULES.robust_stability_margin if robust else None)
    if model == "SF" and stability is not None:
        # (the robust preset leaves it off for soft fingers; asked for, it is an error)
        stability = None if "stability_margin" not in data else ck.add(
            f"{path}.stability_margin", f"expected null with SF contacts (a soft finger's "
                                        f"grasp stiffness is not modelled), got {got(stability)}")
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


def _contact_stiffness(ck: Checker, value: Any, path: str, model: str, planar: bool
                       ) -> tuple[float, ...] | Bad:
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
                                f"N·m/rad, so no scalar form), got {got(value)}")
        k = ck.positive(value, path)
        if k is BAD:
            return BAD
        return (k,) if model == "PC" else (k,) * (1 + n_tangent)
    lengths = {("PC", True): (1,), ("PC", False): (1,), ("PCWF", True): (2,),
               ("PCWF", False): (2, 3), ("SF", True): (3,), ("SF", False): (3, 4)}[(model, planar)]
    if len(value) not in lengths:
        return ck.add(path, f"expected {forms} for {where}, got {got(value)}")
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


def _parse_regions(ck: Checker, value: Any, path: str, n_params: int | None,
                   fingers: list[str] | None) -> tuple[RegionSpec | None, ...] | None | Bad:
    if value is None:
        return None
    if isinstance(value, list):
        if fingers is not None and len(value) != len(fingers):
            return ck.add(path, f"expected one region per finger ({len(fingers)}: "
                                f"{', '.join(fingers)}), got {got(value)}")
        items = [_parse_region(ck, v, f"{path}[{i}]", n_params) for i, v in enumerate(value)]
    elif isinstance(value, dict):
        if fingers is None:
            return BAD
        by_name: dict[str, Any] = {}
        for key, v in value.items():
            if key not in fingers:
                ck.add(join(path, key), f"expected a finger name ({', '.join(fingers)}), got "
                                         f"'{key}'{_did_you_mean(str(key), fingers)}")
            else:
                by_name[key] = v
        items = [_parse_region(ck, by_name.get(f), join(path, f), n_params) for f in fingers]
    else:
        return ck.add(path, "expected null, a list with one region per finger or a "
                            f"{{finger: region}} mapping, got {got(value)}")
    if any(r is BAD for r in items):
        return BAD
    return None if all(r is None for r in items) else tuple(items)


def _parse_region(ck: Checker, value: Any, path: str, n_params: int | None
                  ) -> RegionSpec | None | Bad:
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
            return ck.add(f"{path}.point", f"expected {what}, got {got(raw)}")
        point = ck.vector(raw, f"{path}.point", (n_params,))
        return BAD if point is BAD else RegionSpec(point=point)
    bounds = value["gamma_bounds"]
    bp = f"{path}.gamma_bounds"
    if not isinstance(bounds, list) or len(bounds) != n_params:
        return ck.add(bp, f"expected a list of [lo, hi] for {what}, got {got(bounds)}")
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


