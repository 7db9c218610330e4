"""Loads carried by tightening the cones: a continuation around one restart.

Minimum joint energy squeezes just enough to balance, so a grasp may slip under a load that
the loaded stage (:mod:`kinegrasp_cli.loaded`) could not fit in.  How much friction a grasp
keeps in reserve is what carries a load, so a restart whose only failure is a load is solved
again, from the same seed, with its cones shrunk further (the friction margin raised by
``SolverSettings.margin_raise``, up to ``margin_raises`` times), and the first grasp that
verifies against the problem *as stated* is kept.  A grasp within tighter cones meets the
stated ones.  (Measured with the loaded stage on: it still recovers about 1 restart in 8 on
the Allegro hand, docs/robustness.md.)
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable

import numpy as np

from .model import Kinestatic
from .settings import DEFAULT_SETTINGS, SolverSettings
from .solve import RestartResult, solve_restart
from .verify import verify_grasp


def _only_loads_fail(r: RestartResult, tol: float) -> bool:
    if r.verification is None or r.feasible:
        return False
    others = {k: v for k, v in r.verification.violations.items() if k != "loads"}
    return r.verification.violations.get("loads", 0.0) > tol and max(others.values()) <= tol


def tightened(model: Kinestatic, margin: float) -> Kinestatic:
    """The same problem with cones of (1 − margin) times the stated friction."""
    return dataclasses.replace(model, mu=(1.0 - margin) * model.mu_stated,
                               nu=(1.0 - margin) * model.nu_stated)


def solve_carrying_loads(model: Kinestatic, restart: int, seed: np.random.SeedSequence,
                         prior=None, solve: Callable = solve_restart,
                         settings: SolverSettings = DEFAULT_SETTINGS) -> RestartResult:
    """``solve`` (:func:`kinegrasp_cli.solve.solve_restart`), then, while only the loads fail,
    again with tighter cones (module doc).  Returns the first verified result, else the
    first one."""
    t0 = time.monotonic()
    first = solve(model, restart, seed, prior)
    tol = model.spec.solver.tolerance
    if not model.spec.loads or not _only_loads_fail(first, tol):
        return first
    base = model.spec.contacts.friction_margin
    # a loaded stage that found no feasible point is not run again within tighter cones: the
    # verifier decides whether their unloaded optimum carries the loads (docs/robustness.md)
    again = {"settings": dataclasses.replace(settings, loaded_stage=False)} \
        if first.loaded_infeasible and not settings.continuation_loaded_stage else {}
    for k in range(1, settings.margin_raises + 1):
        margin = min(base + k * settings.margin_raise, settings.margin_cap)
        r = solve(tightened(model, margin), restart, seed, prior, **again)
        if r.grasp is None:
            continue
        ver = verify_grasp(model, r.grasp)  # the problem as stated
        if ver.max_violation <= tol:
            return r._replace(verification=ver, max_violation=ver.max_violation, feasible=True,
                              message=f"{r.message} (cones of friction margin {margin:g}, "
                                      f"to carry the loads)",
                              wall_time=time.monotonic() - t0)
        if margin >= settings.margin_cap:
            break
    return first._replace(wall_time=time.monotonic() - t0)
