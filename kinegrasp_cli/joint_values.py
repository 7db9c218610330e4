"""Per-joint values resolved against the hand's joint order (plain numpy, no YAML).

A problem file states K_q and the torque limits per joint as a scalar, a list in joint order or
a ``{joint: value}`` map (:data:`kinegrasp_cli.specs.JointValues`); the order is known only once
the URDF is loaded.  :func:`resolve_problem_arrays` turns them into arrays for the model
(:mod:`kinegrasp_cli.model`), collecting every problem into one :class:`ConfigError`.
:mod:`kinegrasp_cli.config` re-exports these names.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from .errors import ConfigError, did_you_mean, fmt_num
from .specs import JointValues, ProblemSpec

__all__ = ["ProblemArrays", "resolve_joint_values", "resolve_problem_arrays"]


class ProblemArrays(NamedTuple):
    """Per-joint arrays in the hand's independent-joint order.

    stiffness: shape (m,) [N·m/rad], K_q's diagonal.
    torque_lower, torque_upper: shape (m,) [N·m], bounds on |τ_j| (eqs. 15-16).
    """

    stiffness: np.ndarray
    torque_lower: np.ndarray
    torque_upper: np.ndarray


def _resolve(value: JointValues, joint_names: Sequence[str], key: str, source: str,
             problems: list[str]) -> np.ndarray | None:
    names = list(joint_names)
    m = len(names)
    if isinstance(value, tuple) and value and isinstance(value[0], tuple):
        given = dict(value)
        bad = False
        for name in given:
            if name not in names:
                bad = True
                problems.append(f"{source}: {key}.{name}: expected an independent joint of the "
                                f"hand ({', '.join(names)}), got unknown joint "
                                f"'{name}'{did_you_mean(name, names)}")
        missing = [n for n in names if n not in given]
        if missing:
            bad = True
            problems.append(f"{source}: {key}: expected a value for every independent joint, "
                            f"got none for {', '.join(missing)}")
        return None if bad else np.array([given[n] for n in names], dtype=np.float64)
    if isinstance(value, tuple):
        if len(value) != m:
            problems.append(f"{source}: {key}: expected {m} values, one per independent joint "
                            f"({', '.join(names)}), got a list of {len(value)}")
            return None
        return np.array(value, dtype=np.float64)
    return np.full(m, float(value), dtype=np.float64)


def resolve_joint_values(value: JointValues, joint_names: Sequence[str], key: str,
                         source: str) -> np.ndarray:
    """Per-joint value -> shape (m,) float64 array in ``joint_names`` order.

    A scalar is broadcast; a list must have one entry per joint; a map must name every joint
    (and only those).  Raises :class:`ConfigError` naming ``key``.
    """
    problems: list[str] = []
    out = _resolve(value, joint_names, key, source, problems)
    if problems:
        raise ConfigError(problems)
    return out


def resolve_problem_arrays(spec: ProblemSpec, joint_names: Sequence[str]) -> ProblemArrays:
    """Resolve K_q and the torque limits against the hand's joint order; checks upper > lower."""
    src = spec.source or spec.name
    problems: list[str] = []
    k = _resolve(spec.hand.stiffness, joint_names, "hand.stiffness", src, problems)
    lo = _resolve(spec.hand.torque_lower, joint_names, "hand.torque_limits.lower", src, problems)
    up = _resolve(spec.hand.torque_upper, joint_names, "hand.torque_limits.upper", src, problems)
    if lo is not None and up is not None:
        for name, a, b in zip(joint_names, lo, up):
            if not b > a:
                problems.append(f"{src}: hand.torque_limits: expected upper > lower for joint "
                                f"'{name}', got lower {fmt_num(float(a))} >= upper "
                                f"{fmt_num(float(b))}")
    if problems:
        raise ConfigError(problems)
    return ProblemArrays(stiffness=k, torque_lower=lo, torque_upper=up)
