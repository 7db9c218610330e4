"""Whole jobs through the CLI: solve -> results file -> check; the paper examples settled."""

from __future__ import annotations

import re
from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from kinegrasp_cli.cli import app
from kinegrasp_cli.store import read_results

pytestmark = pytest.mark.slow

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
runner = CliRunner()


def _solve(config, out, restarts, workers=1):
    r = runner.invoke(app, ["solve", str(CONFIGS / config), "-o", str(out), "--restarts",
                            str(restarts), "--workers", str(workers), "--quiet"])
    assert "Traceback" not in r.output
    return r


def test_example1_solve_then_check(tmp_path):
    out = tmp_path / "ex1.h5"
    r = _solve("example1.yaml", out, 6)
    assert r.exit_code == 0, r.output
    assert "6 restarts (1 worker, " in r.output
    res = read_results(out)
    assert res.n_solutions >= 2
    assert np.all(res.solutions["max_violation"] <= 1e-6)
    assert np.all(np.diff(res.solutions["objective"]) >= 0)
    assert len(res.restarts["status"]) == 6
    r = runner.invoke(app, ["check", str(out)])
    assert r.exit_code == 0, r.output
    assert f"{res.n_solutions}/{res.n_solutions} stored solutions verified" in r.output

    # a tampered grasp must fail the check (exit 1)
    with h5py.File(out, "r+") as f:
        f["solutions/q_ref"][0, 0] += 0.3
    r = runner.invoke(app, ["check", str(out)])
    assert r.exit_code == 1, r.output
    assert "FAILS" in r.output


def test_example1_paper_values_are_reported_infeasible(tmp_path):
    out = tmp_path / "ex1p.h5"
    r = _solve("example1_paper.yaml", out, 4)
    assert r.exit_code == 0, r.output
    assert "no feasible grasp found in 4 restarts" in r.output
    assert "constraint groups still violated" in r.output
    res = read_results(out)
    assert res.n_solutions == 0 and len(res.restarts["status"]) == 4


def test_example2_solves_and_verifies(tmp_path):
    out = tmp_path / "ex2.h5"
    r = _solve("example2.yaml", out, 8)
    assert r.exit_code == 0, r.output
    res = read_results(out)
    assert res.n_solutions >= 1, r.output
    assert np.all(res.solutions["max_violation"] <= 1e-6)
    assert np.all(np.abs(res.solutions["joint_torques"]) >= 0.01 - 1e-9)
    r = runner.invoke(app, ["check", str(out)])
    assert r.exit_code == 0, r.output


def test_example2_paper_values_need_more_friction(tmp_path):
    out = tmp_path / "ex2p.h5"
    r = _solve("example2_paper.yaml", out, 3)
    assert r.exit_code == 0, r.output
    assert "no feasible grasp found" in r.output
    m = re.search(r"squeezing contacts needed: ([0-9.]+) \(μ = 0.25\)", r.output)
    assert m and float(m.group(1)) > 0.25, r.output


@pytest.mark.parametrize("config", ["example1_volumes.yaml", "example2_volumes.yaml"])
def test_the_shipped_volumes_examples_find_clear_grasps(config, tmp_path):
    """With finger volumes and contact on the tip spheres, most restarts verify (86 % and
    100 % of 64 measured, docs/volumes.md), and ``check`` re-verifies every stored grasp with
    the sampled clearance check (the verifier's independent method)."""
    out = tmp_path / "v.h5"
    r = _solve(config, out, 6)
    assert r.exit_code == 0, r.output
    res = read_results(out)
    assert int(np.sum(res.restarts["feasible"])) >= 3, r.output
    r = runner.invoke(app, ["check", str(out)])
    assert r.exit_code == 0, r.output
    assert f"{res.n_solutions}/{res.n_solutions} stored solutions verified" in r.output


def test_the_robust_example2_grasps_hold_in_the_replay(tmp_path):
    """configs/example2_robust.yaml (volumes, rolling tip spheres, the robust preset): some of
    4 restarts verify (3 of the first 4 measured, docs/robustness.md), every stored grasp
    is stable with the rolling stiffness, and at least 80 % of them hold under the replay's
    push, the fingertips rolling (issue 25's bar)."""
    pytest.importorskip("mujoco")
    from kinegrasp_cli.cli import stored_problem
    from kinegrasp_cli.simulate import ReplayParams, simulate_results

    out = tmp_path / "r.h5"
    r = _solve("example2_robust.yaml", out, 4, workers=2)
    assert r.exit_code == 0, r.output
    res = read_results(out)
    assert res.n_solutions >= 1, r.output
    assert np.all(res.solutions["stability"] > 0)
    assert np.all(res.solutions["friction_usage"] <= 0.8 + 1e-9)  # (the preset's margin 0.2)
    sim = simulate_results(res, stored_problem(res), params=ReplayParams(push=0.5))
    held = sum(g.held for g in sim.grasps)
    assert held >= 0.8 * len(sim.grasps), [g.held for g in sim.grasps]
