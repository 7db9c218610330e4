"""Writing a problem back: every default filled in, absolute paths (the inverse of parse)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ..specs import (
    GeometrySpec,
    JointValues,
    ObjectSpec,
    ProblemSpec,
    RegionSpec,
    ShapeSpec,
)
from .yaml_io import dump_yaml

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
        "robust_weight": float(spec.robust_weight),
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
    return header + dump_yaml(problem_to_dict(spec))


