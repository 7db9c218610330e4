"""robust.py: restarts that fail only their loads are solved again with tighter cones."""

from __future__ import annotations

import dataclasses
import functools

import pytest
from helpers import ALLEGRO, allegro_sphere, example1

from kinegrasp_cli.batch import restart_seeds
from kinegrasp_cli.config import ROBUST_PUSH, push_loads
from kinegrasp_cli.model import build_kinestatic
from kinegrasp_cli.robust import solve_carrying_loads, tightened
from kinegrasp_cli.settings import SolverSettings
from kinegrasp_cli.solve import solve_restart
from kinegrasp_cli.verify import verify_grasp


def test_tightened_cones():
    model = build_kinestatic(example1())
    tight = tightened(model, 0.4)
    assert tight.mu == pytest.approx(0.6 * model.mu_stated) and tight.mu_stated == model.mu_stated


def test_a_problem_without_loads_is_solved_once():
    model = build_kinestatic(example1())
    seed = restart_seeds(0, 1)[0]
    calls = []

    def counting(*args):
        calls.append(args)
        return solve_restart(*args)

    solve_carrying_loads(model, 0, seed, solve=counting)
    assert len(calls) == 1


@pytest.mark.slow
@pytest.mark.skipif(not ALLEGRO.exists(), reason="../shared/hands not available")
def test_tighter_cones_find_grasps_that_carry_a_push():
    """The Allegro hand's four fingertips on a sphere with a push of half the mean normal
    force: its least-energy grasps use all of μ and slip (16 of 16 failed only the loads);
    solved again within tighter cones, they carry it (14 of 16)."""
    spec = allegro_sphere()
    spec = dataclasses.replace(spec, loads=tuple(push_loads(ROBUST_PUSH, False)),
                               contacts=dataclasses.replace(spec.contacts, friction_margin=0.2))
    model = build_kinestatic(spec)
    seeds = restart_seeds(0, 3)
    continued = 0
    # (without the loaded stage, which carries most of these loads itself: test_loaded.py)
    solve = functools.partial(solve_restart, settings=SolverSettings(loaded_stage=False))
    for k in range(3):
        r = solve_carrying_loads(model, k, seeds[k], solve=solve)
        if not r.feasible:
            continue
        v = verify_grasp(model, r.grasp)  # the problem as stated, loads included
        assert v.max_violation <= 1e-6 and v.violations["loads"] <= 1e-6
        if "to carry the loads" in r.message:
            continued += 1
            plain = solve(model, k, seeds[k])
            assert not plain.feasible and max(plain.verification.violations,
                                              key=plain.verification.violations.get) == "loads"
    assert continued >= 1


@pytest.mark.parametrize("again", [False, True])
def test_a_loaded_stage_that_found_nothing_is_run_again_only_if_asked(again):
    # a restart failing only its loads after an infeasible loaded stage: the tighter cones'
    # solves leave the loaded stage out unless SolverSettings.continuation_loaded_stage
    spec = example1()
    model = build_kinestatic(dataclasses.replace(spec, loads=tuple(push_loads(0.5, True))))
    seed = restart_seeds(0, 1)[0]
    real = solve_restart(build_kinestatic(spec), 0, seed)
    first = real._replace(feasible=False, loaded_infeasible=True, verification=(
        real.verification._replace(violations={"loads": 1.0, "reach": 0.0})))
    calls = []

    def solve(m, k, s, prior=None, **kw):
        calls.append(kw)
        return first if len(calls) == 1 else real._replace(grasp=None)

    settings = SolverSettings(continuation_loaded_stage=again)
    solve_carrying_loads(model, 0, seed, solve=solve, settings=settings)
    assert len(calls) == 1 + settings.margin_raises
    for kw in calls[1:]:
        assert kw == {} if again else kw["settings"].loaded_stage is False
