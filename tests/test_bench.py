"""`make bench`'s script runs end to end and writes what it promises (no timing asserted)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from helpers import ALLEGRO

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_bench_quick_writes_every_problem_and_the_naive_reference(tmp_path):
    out = tmp_path / "bench.json"
    run = subprocess.run([sys.executable, str(REPO / "benchmarks" / "bench.py"), "--quick",
                          "--naive", "1", "--out", str(out)],
                         capture_output=True, text=True, timeout=600, cwd=REPO)
    assert run.returncode == 0, run.stderr[-2000:]
    data = json.loads(out.read_text())
    names = [p["problem"] for p in data["problems"]]
    assert len(names) == (5 if ALLEGRO.exists() else 3)  # (Allegro: as stated and robust)
    assert names[0].startswith("example1") and names[2].startswith("example2")
    for p in data["problems"]:
        assert 0 <= p["feasible"] <= p["restarts"] and p["cpu_s"] > 0
        assert p["two_workers_feasible"] == p["feasible"]  # the same restarts on 2 workers
        assert p["distinct_grasps"] <= p["feasible"] and p["runs_agree"]
        assert p["feasible"] == 0 or p["best_objective"] <= p["median_objective"]
    assert data["problems"][0]["feasible"] > 0  # Example 1 finds grasps even in 8 restarts
    assert data["naive"]["restarts"] == 1 and len(data["machine"]["two_process_scaling"]) == 3
    # the machine-speed probe: before every problem's run, and its median in the machine info
    steps = [t["machine_step_s"] for p in data["problems"] for t in p["runs"]]
    assert len(steps) == len(names) and all(0 < x < 1e-3 for x in steps)
    assert min(steps) <= data["machine"]["machine_step_s"] <= max(steps)
    assert "machine speed probe" in run.stdout
    for name in names:
        assert name in run.stdout  # the printed table has a row per problem
    vol = data["volumes_evaluation_s"]  # one evaluation with and without finger volumes
    assert set(vol) == {"example1", "example2"}
    assert all(0 < t for row in vol.values() for t in row.values())
    assert "example2_volumes.yaml; median, one thread" in run.stdout
