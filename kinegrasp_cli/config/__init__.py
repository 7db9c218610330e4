"""Problem and sweep files (YAML) -> validated specs; the only package that imports yaml.

The file formats are in docs/problem-format.md and docs/sweeps.md; the key table is in
:mod:`kinegrasp_cli.config.problem_file`.
"""

from __future__ import annotations

from ..joint_values import ProblemArrays, resolve_joint_values, resolve_problem_arrays
from .dump import dump_problem, problem_to_dict
from ..settings import INPUT_RULES
from .loads import push_loads
from .problem_file import load_problem, parse_problem, parse_problem_text
from .sweep_file import SWEEP_KEYS, SweepSpec, expand_sweep, load_sweep, point_failures, point_where

ROBUST_PUSH = INPUT_RULES.robust_push
"""The robust preset's push β (``robust: true`` adds the loads ``{push: β}``)."""

__all__ = [
    "ROBUST_PUSH",
    "SWEEP_KEYS",
    "ProblemArrays",
    "SweepSpec",
    "dump_problem",
    "expand_sweep",
    "load_problem",
    "load_sweep",
    "parse_problem",
    "parse_problem_text",
    "point_failures",
    "point_where",
    "problem_to_dict",
    "push_loads",
    "resolve_joint_values",
    "resolve_problem_arrays",
]

