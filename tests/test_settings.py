"""The restart's tuning constants (kinegrasp_cli.settings)."""

from __future__ import annotations

import dataclasses
import pickle

import pytest

from kinegrasp_cli import settings as settings_module
from kinegrasp_cli.settings import (
    DEFAULT_SETTINGS,
    BatchSettings,
    InputRules,
    ModelSettings,
    SolverSettings,
)


def test_settings_are_frozen_picklable_and_compare_by_value():
    s = SolverSettings()
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.squeeze_step = 0.5  # type: ignore[misc]
    assert pickle.loads(pickle.dumps(s)) == s == DEFAULT_SETTINGS
    assert dataclasses.replace(s, squeeze_step=0.5) != s


SETTINGS_CLASSES = [SolverSettings, ModelSettings, BatchSettings, InputRules]


@pytest.mark.parametrize("cls", SETTINGS_CLASSES, ids=lambda c: c.__name__)
def test_every_setting_says_why(cls):
    """Each field carries a docstring (the attribute docstring below it in the source)."""
    import ast
    import inspect

    tree = ast.parse(inspect.getsource(settings_module))
    node = next(n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == cls.__name__)
    body = node.body
    documented = {
        a.target.id for a, b in zip(body, body[1:])
        if isinstance(a, ast.AnnAssign) and isinstance(b, ast.Expr)
        and isinstance(b.value, ast.Constant) and isinstance(b.value.value, str)}
    fields = {f.name for f in dataclasses.fields(cls)}
    assert fields == documented


@pytest.mark.parametrize("cls", SETTINGS_CLASSES[1:], ids=lambda c: c.__name__)
def test_the_other_settings_are_frozen_and_picklable(cls):
    s = cls()
    name = dataclasses.fields(cls)[0].name
    with pytest.raises(dataclasses.FrozenInstanceError):
        setattr(s, name, 1)
    assert pickle.loads(pickle.dumps(s)) == s


def test_the_defaults_are_the_tuned_values():
    """The values the fingerprint (benchmarks/fingerprint.py) was taken with."""
    s = SolverSettings()
    assert (s.touch_attempts, s.squeeze_attempts, s.uncross_draws, s.prior_restarts) == (5, 3, 8, 8)
    assert (s.squeeze_step, s.squeeze_start, s.squeeze_target, s.demand_power) == (0.3, 1.5, 1.0, 4)
    assert (s.stall_iterations, s.stall_rtol, s.stall_violation, s.stall_lower) == (
        10, 1e-6, 1e-4, 1e-3)
    assert (s.phase1_atol, s.phase1_ftol, s.handover, s.newton_start) == (1e-11, 1e-4, 1e-3, 1e-2)
    assert (s.stiff_contacts, s.pilot_iterations, s.pilot_drop, s.touch_offset) == (
        0.1, 5, 0.3, 0.01)
    assert s.loaded_stage and s.loaded_max_iter == 100
    assert (s.margin_raise, s.margin_raises, s.margin_cap) == (0.2, 3, 0.9)
    assert s.continuation_loaded_stage is False
    assert len(dataclasses.fields(SolverSettings)) == 45


@pytest.mark.parametrize("field, value", [("squeeze_attempts", 0), ("touch_attempts", 0),
                                          ("squeeze_step", -0.1), ("phase1_atol", float("nan"))])
def test_settings_the_pipeline_cannot_run_with_are_refused_by_name(field, value):
    with pytest.raises(ValueError, match=f"{field}: expected at least"):
        SolverSettings(**{field: value})
    SolverSettings(uncross_draws=0, slsqp_restarts=0, prior_restarts=0)  # (these may be 0)
