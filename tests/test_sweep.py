"""sweep.py: grids of problems, one results file per point, index, resume, Dask.

The solver-heavy tests share one small sweep of Example 1 (2 points × 3 restarts, run once per
module with 2 workers).  The tests of the directory rules and of the CLI replace the restart
by an instant fake (``restart_task`` monkeypatched, in-process with ``--workers 1``).
"""

from __future__ import annotations

import dataclasses
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml
import helpers
from typer.testing import CliRunner

from kinegrasp_cli import sweep as sweep_mod
from kinegrasp_cli.batch import crashed_result
from kinegrasp_cli.cli import app
from kinegrasp_cli.config import expand_sweep, load_sweep
from kinegrasp_cli.jobs import solve_problem
from kinegrasp_cli.settings import DEFAULT_SETTINGS, SolverSettings
from kinegrasp_cli.specs import OutputSpec
from kinegrasp_cli.store import read_index, read_results, write_results
from kinegrasp_cli.sweep import SweepError, index_row, key_column, run_sweep

REPO = Path(__file__).resolve().parents[1]
CONFIGS = REPO / "configs"
runner = CliRunner()

KEYS = ("contacts.stiffness", "hand.stiffness")
COLUMNS = ["point", *KEYS, "restarts", "feasible", "best_objective", "median_wall_time",
           "mean_normal_force", "file"]


def write_sweep(directory: Path, restarts: int = 3, **extra) -> Path:
    """Example 1 (τ^l = 0.005 N·m, absolute URDF path) and a 2-point sweep over it."""
    base = yaml.safe_load((CONFIGS / "example1.yaml").read_text())
    base["hand"]["urdf"] = str((CONFIGS / base["hand"]["urdf"]).resolve())
    base["hand"]["torque_limits"]["lower"] = 0.005
    # seed 1: today 2 of the 3 restarts verify at both points, so the index figures of kept
    # solutions are compared too (the tests hold whatever the solver finds)
    base["solver"].update(restarts=restarts, workers=1, max_iter=300, seed=1)
    base["output"] = None
    directory.mkdir(parents=True, exist_ok=True)
    (directory / "base.yaml").write_text(yaml.safe_dump(base, sort_keys=False))
    sweep = {"name": "tiny", "base": "base.yaml",
             "grid": {"contacts.stiffness": [[100, 100], [200, 200]]},
             "zip": {"hand.stiffness": [[0.01, 0.01, 0.01, 0.01]]},
             "output": "out", **extra}
    path = directory / "sweep.yaml"
    path.write_text(yaml.safe_dump(sweep, sort_keys=False))
    return path


def loaded(path: Path, out: Path | None = None):
    sweep = load_sweep(path)
    if out is not None:
        sweep = dataclasses.replace(sweep, output=str(out))
    return sweep, expand_sweep(sweep)


def snapshot(directory: Path) -> dict[str, tuple[bytes, int]]:
    return {p.name: (p.read_bytes(), p.stat().st_mtime_ns) for p in sorted(directory.iterdir())}


def assert_same_results(a, b) -> None:
    """Same ranked solutions and the same restarts (everything but timings)."""
    assert a.solutions.keys() == b.solutions.keys()
    for name in a.solutions:
        np.testing.assert_array_equal(a.solutions[name], b.solutions[name], err_msg=name)
    for name in a.restarts:
        if name != "wall_time":
            np.testing.assert_array_equal(a.restarts[name], b.restarts[name], err_msg=name)
    assert a.seed_entropy == b.seed_entropy


# -- the real sweep (shared) -----------------------------------------------------------------


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    """One solved sweep: (sweep file, sweep, points, outcome)."""
    root = tmp_path_factory.mktemp("sweep")
    path = write_sweep(root)
    sweep, points = loaded(path)
    outcome = run_sweep(sweep, points, workers=2)
    return path, sweep, points, outcome


@pytest.mark.slow
def test_sweep_writes_one_file_per_point_and_the_index(swept):
    _, sweep, points, outcome = swept
    out = Path(sweep.output)
    assert not outcome.interrupted and outcome.computed == 2 and outcome.skipped == 0
    assert sorted(p.name for p in out.iterdir()) == ["0000.h5", "0001.h5", "index.h5",
                                                      "sweep.json"]
    index = read_index(out / "index.h5")
    assert list(index.columns) == COLUMNS
    cols = index.columns
    np.testing.assert_array_equal(cols["point"], [0, 1])
    assert list(cols["contacts.stiffness"]) == ["100,100", "200,200"]
    assert list(cols["hand.stiffness"]) == ["0.01,0.01,0.01,0.01"] * 2
    assert list(cols["file"]) == ["0000.h5", "0001.h5"]
    np.testing.assert_array_equal(cols["restarts"], [3, 3])
    assert cols["feasible"].dtype.kind == "i" and cols["best_objective"].dtype == np.float64
    attrs = index.attrs
    assert attrs["n_points"] == 2 and attrs["n_completed"] == 2
    assert attrs["sweep_sha256"] == sweep_mod._sha256_file(sweep.source)
    assert attrs["kinegrasp_version"] and attrs["created"]
    for i, (_, spec) in enumerate(points):
        res = read_results(out / f"{i:04d}.h5")
        assert res.attrs["problem_sha256"] == sweep_mod.problem_sha256(spec)
        assert yaml.safe_load(res.problem_yaml)["contacts"]["stiffness"] == \
            [[100.0, 100.0], [200.0, 200.0]][i]
        row = index_row(res)
        assert row["feasible"] == cols["feasible"][i] == int(np.sum(res.restarts["feasible"]))


@pytest.mark.slow
def test_point_files_equal_kinegrasp_solve_of_the_point(swept, tmp_path):
    """Same seeds per point as ``kinegrasp solve``: same ranked restarts and q arrays."""
    _, sweep, points, _ = swept
    cols = read_index(Path(sweep.output) / "index.h5").columns
    for i, (_, spec) in enumerate(points):
        alone = dataclasses.replace(spec, output=OutputSpec(str(tmp_path / f"alone{i}.h5")))
        outcome = solve_problem(alone)  # solver.workers = 1: in-process, vs the sweep's pool
        a, b = read_results(tmp_path / f"alone{i}.h5"), read_results(spec.output.path)
        assert_same_results(a, b)
        assert a.problem_yaml.replace(alone.output.path, spec.output.path) == b.problem_yaml
        kept = [r for r in outcome.batch.results if r.restart in outcome.batch.ranked]
        if kept:
            f_n = np.concatenate([r.verification.contact_forces_local[:, 0] for r in kept])
            assert cols["mean_normal_force"][i] == pytest.approx(float(np.mean(f_n)), rel=1e-9)
            assert cols["best_objective"][i] == b.solutions["objective"][0]
        else:
            assert math.isnan(cols["mean_normal_force"][i])
        # verified restarts (the ranked grasps are the distinct ones among them)
        assert cols["feasible"][i] == sum(r.feasible for r in outcome.batch.results)
        assert cols["feasible"][i] >= len(outcome.batch.ranked)


@pytest.mark.slow
def test_resume_recomputes_only_the_missing_point(swept, tmp_path):
    """A sweep killed after point 0: --resume redoes point 1 only, point 0 is untouched."""
    path, sweep, _, _ = swept
    out = tmp_path / "out"
    shutil.copytree(sweep.output, out)
    (out / "0001.h5").unlink()  # as if killed while point 1 was running
    (out / ".0001.h5.tmp-999-abcd").write_bytes(b"half-written")
    before = snapshot(out)
    sweep2, points2 = loaded(path, out)
    outcome = run_sweep(sweep2, points2, workers=1, resume=True)
    assert (outcome.skipped, outcome.computed, outcome.interrupted) == (1, 1, False)
    after = snapshot(out)
    assert after["0000.h5"] == before["0000.h5"]
    assert after["sweep.json"] == before["sweep.json"]
    assert ".0001.h5.tmp-999-abcd" not in after
    assert_same_results(read_results(out / "0001.h5"),
                        read_results(Path(sweep.output) / "0001.h5"))
    assert read_index(out / "index.h5").attrs["n_completed"] == 2


@pytest.mark.slow
def test_dask_local_cluster_gives_the_local_results(swept, tmp_path):
    distributed = pytest.importorskip("distributed")
    path, sweep, _, _ = swept
    sweep2, points2 = loaded(path, tmp_path / "dask")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        outcome = run_sweep(sweep2, points2, scheduler=cluster.scheduler_address)
    assert outcome.backend == "dask" and outcome.computed == 2 and outcome.workers == 2
    for i in range(2):
        assert_same_results(read_results(tmp_path / "dask" / f"{i:04d}.h5"),
                            read_results(Path(sweep.output) / f"{i:04d}.h5"))
    a = read_index(tmp_path / "dask" / "index.h5").columns
    b = read_index(Path(sweep.output) / "index.h5").columns
    for name in COLUMNS:
        if name != "median_wall_time":
            np.testing.assert_array_equal(a[name], b[name], err_msg=name)


# -- directory rules and the CLI, with an instant fake restart -------------------------------


@pytest.fixture
def fake_restarts(monkeypatch):
    """Restarts that 'crash' instantly; ``calls`` counts them, ``interrupt_at`` raises ^C."""
    state = {"calls": 0, "interrupt_at": None}

    def fake(spec, restart, seed, prior=None, settings=None):
        state["calls"] += 1
        if state["calls"] == state["interrupt_at"]:
            raise KeyboardInterrupt
        return crashed_result(restart, seed, "fake restart")

    monkeypatch.setattr(sweep_mod, "restart_task", fake)
    return state


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


def assert_bad_input(result, *fragments: str) -> None:
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output
    lines = [line for line in result.output.splitlines() if line.startswith("error: ")]
    for fragment in fragments:
        assert any(fragment in line for line in lines), (fragment, result.output)


def test_cli_sweep_prints_the_summary(tmp_path, fake_restarts):
    path = write_sweep(tmp_path)
    result = invoke("sweep", path, "--workers", "1")
    assert result.exit_code == 0, result.output
    assert "sweep tiny: 2/2 points done (2 computed now, 0 already done" in result.output
    assert "contacts.stiffness" in result.output and "200,200" in result.output
    assert fake_restarts["calls"] == 6
    index = read_index(tmp_path / "out" / "index.h5")
    assert list(index.columns) == COLUMNS
    np.testing.assert_array_equal(index.columns["feasible"], [0, 0])
    assert np.isnan(index.columns["best_objective"]).all()
    assert np.isnan(index.columns["mean_normal_force"]).all()


def test_without_resume_a_non_empty_output_is_refused(tmp_path, fake_restarts):
    path = write_sweep(tmp_path)
    assert invoke("sweep", path, "--workers", "1").exit_code == 0
    before = snapshot(tmp_path / "out")
    assert_bad_input(invoke("sweep", path, "--workers", "1"),
                     "expected an empty or new output directory, got a non-empty one; it "
                     "holds this sweep already: pass --resume")
    assert snapshot(tmp_path / "out") == before


def test_a_foreign_output_directory_is_refused(tmp_path, fake_restarts):
    path = write_sweep(tmp_path)
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "notes.txt").write_text("mine")
    for extra in ((), ("--resume",)):
        assert_bad_input(invoke("sweep", path, *extra),
                         "got a directory with other files (notes.txt); choose another -o")
    assert fake_restarts["calls"] == 0


def test_resume_refuses_a_changed_sweep_file(tmp_path, fake_restarts):
    path = write_sweep(tmp_path)
    assert invoke("sweep", path, "--workers", "1").exit_code == 0
    path.write_text(path.read_text() + "# edited\n")
    assert_bad_input(invoke("sweep", path, "--resume"),
                     "sweep.yaml: expected the sweep file that started",
                     "got a changed file")


def test_resume_refuses_a_changed_base_problem(tmp_path, fake_restarts):
    path = write_sweep(tmp_path)
    assert invoke("sweep", path, "--workers", "1").exit_code == 0
    base = tmp_path / "base.yaml"
    data = yaml.safe_load(base.read_text())
    data["contacts"]["friction"] = 0.6
    base.write_text(yaml.safe_dump(data, sort_keys=False))
    assert_bad_input(invoke("sweep", path, "--resume"),
                     "expected the points' problems of the sweep that started")


def test_resume_of_a_finished_sweep_runs_nothing(tmp_path, fake_restarts):
    path = write_sweep(tmp_path)
    assert invoke("sweep", path, "--workers", "1").exit_code == 0
    before = snapshot(tmp_path / "out")
    result = invoke("sweep", path, "--resume")
    assert result.exit_code == 0, result.output
    assert "resuming: 2/2 points already done, 0 to run" in result.output
    assert fake_restarts["calls"] == 6
    after = snapshot(tmp_path / "out")
    assert {k: v for k, v in after.items() if k != "index.h5"} == \
        {k: v for k, v in before.items() if k != "index.h5"}


def test_ctrl_c_keeps_finished_points_and_resume_finishes(tmp_path, fake_restarts):
    """^C during point 1 (restart 4 of 6): exit 130, point 0 and the index kept."""
    path = write_sweep(tmp_path)
    fake_restarts["interrupt_at"] = 5
    result = invoke("sweep", path, "--workers", "1")
    assert result.exit_code == 130, result.output
    assert "interrupted: the finished points are kept" in result.output
    out = tmp_path / "out"
    assert sorted(p.name for p in out.iterdir()) == ["0000.h5", "index.h5", "sweep.json"]
    index = read_index(out / "index.h5")
    assert index.attrs["n_completed"] == 1
    assert list(index.columns["file"]) == ["0000.h5", ""]
    np.testing.assert_array_equal(index.columns["restarts"], [3, 0])
    point0 = snapshot(out)["0000.h5"]

    fake_restarts["interrupt_at"] = None
    result = invoke("sweep", path, "--resume", "--workers", "1")
    assert result.exit_code == 0, result.output
    assert "resuming: 1/2 points already done, 1 to run" in result.output
    assert fake_restarts["calls"] == 5 + 3
    assert snapshot(out)["0000.h5"] == point0
    assert read_index(out / "index.h5").attrs["n_completed"] == 2


def test_resume_redoes_a_point_whose_file_holds_another_problem(tmp_path, fake_restarts):
    path = write_sweep(tmp_path)
    sweep, points = loaded(path)
    run_sweep(sweep, points, workers=1)
    res = read_results(tmp_path / "out" / "0001.h5")
    assert "friction: 0.5\n" in res.problem_yaml
    write_results(  # same file, but for another problem (μ 0.6)
        tmp_path / "out" / "0001.h5",
        problem_yaml=res.problem_yaml.replace("friction: 0.5\n", "friction: 0.6\n"),
        urdf_text=res.urdf_text, joint_names=res.joint_names, finger_links=res.finger_links,
        contact_points_local=res.contact_points_local,
        contact_normals_local=res.contact_normals_local, solutions=res.solutions,
        restarts=res.restarts, status_names=res.status_names, seed_entropy=res.seed_entropy,
        command="test")
    outcome = run_sweep(sweep, points, workers=1, resume=True)
    assert (outcome.skipped, outcome.computed) == (1, 1)


def test_run_sweep_raises_sweep_error_not_exit(tmp_path, fake_restarts):
    path = write_sweep(tmp_path)
    sweep, points = loaded(path)
    run_sweep(sweep, points, workers=1)
    with pytest.raises(SweepError, match="pass --resume"):
        run_sweep(sweep, points, workers=1)


@pytest.mark.parametrize("settings", [None, SolverSettings(prior_restarts=3)])
def test_a_points_later_restarts_wait_for_its_prior(tmp_path, monkeypatch, settings):
    """Example 2 (its placements pinch across axes), 2 points × (k + 3) restarts, fake
    restarts: each point's restarts from k = SolverSettings.prior_restarts on run after its
    first ones, with their prior, as kinegrasp solve runs them; every task gets the sweep's
    settings; the file records the prior."""
    from kinegrasp_cli.batch import learned_prior

    learn = settings or DEFAULT_SETTINGS
    k = learn.prior_restarts
    calls = []

    def fake(spec, restart, seed, prior=None, settings=None):
        calls.append((spec.contacts.friction, restart, prior, settings))
        return crashed_result(restart, seed, "fake restart")._replace(
            pinches=helpers.fake_pinches(restart))

    monkeypatch.setattr(sweep_mod, "restart_task", fake)
    base = yaml.safe_load((CONFIGS / "example2.yaml").read_text())
    base["hand"]["urdf"] = str((CONFIGS / base["hand"]["urdf"]).resolve())
    base["solver"].update(restarts=k + 3, workers=1)
    base["output"] = None
    (tmp_path / "base.yaml").write_text(yaml.safe_dump(base, sort_keys=False))
    (tmp_path / "sweep.yaml").write_text(yaml.safe_dump(
        {"name": "pinch", "base": "base.yaml", "grid": {"contacts.friction": [0.45, 0.5]},
         "output": "out"}, sort_keys=False))
    sweep, points = loaded(tmp_path / "sweep.yaml")
    run_sweep(sweep, points, workers=1, settings=settings)
    assert calls and all(given == settings for *_, given in calls)
    for mu, (_, spec) in zip((0.45, 0.5), points):
        mine = [(r, prior) for m, r, prior, _ in calls if m == mu]
        order = [r for r, _ in mine]
        assert sorted(order) == list(range(k + 3))
        assert max(order.index(r) for r in range(k)) < min(
            order.index(r) for r in range(k, k + 3))
        res = read_results(spec.output.path)
        expected = learned_prior(
            (crashed_result(r, np.random.SeedSequence(0), "")._replace(
                pinches=helpers.fake_pinches(r)) for r in range(k)), learn)
        assert expected is not None
        assert all(prior is None for r, prior in mine if r < k)
        assert all(prior == expected for r, prior in mine if r >= k)
        np.testing.assert_array_equal(res.attrs["pinch_axis_prior"], expected)


# -- index columns -----------------------------------------------------------------------------


def test_key_columns_are_floats_or_labels():
    np.testing.assert_array_equal(key_column([0.3, 1, True]), [0.3, 1.0, 1.0])
    assert key_column([0.3, 1]).dtype == np.float64
    assert list(key_column([[50, 50], [100.0, 1e-6]])) == ["50,50", "100,1e-06"]
    assert list(key_column([0.01, [0.4, 0.3]])) == ["0.01", "0.4,0.3"]
    assert list(key_column([{"a": 0.1, "b": 2}])) == ["a=0.1,b=2"]
    assert list(key_column(["PC", "PCWF"])) == ["PC", "PCWF"]


def test_index_row_from_a_results_file(tmp_path):
    """mean_normal_force = mean over kept solutions and contacts of force · inward normal."""
    force = np.array([[[0, 2.0, 0], [0, -1.0, 0]], [[3.0, 0, 0], [0, 0, 0]]])  # (N=2, n=2, 3)
    normal = np.array([[[0, 1.0, 0], [0, -1.0, 0]], [[1.0, 0, 0], [0, 1.0, 0]]])
    wrenches = np.concatenate([force, np.zeros_like(force)], axis=-1)
    write_results(
        tmp_path / "r.h5", problem_yaml="p", urdf_text="u", joint_names=["a"],
        finger_links=["l1", "l2"], contact_points_local=np.zeros((2, 3)),
        contact_normals_local=np.zeros((2, 3)),
        solutions={"objective": np.array([0.5, 0.7]), "contact_wrenches": wrenches,
                   "contact_normals": normal},
        restarts={"status": np.zeros(3, int), "feasible": np.array([True, False, True]),
                  "wall_time": np.array([1.0, 3.0, 2.0])},
        status_names=["converged"], seed_entropy=0, command="test")
    row = index_row(read_results(tmp_path / "r.h5"))
    assert row == {"restarts": 3, "feasible": 2, "best_objective": 0.5,
                   "median_wall_time": 2.0, "mean_normal_force": (2 + 1 + 3 + 0) / 4}


def test_example_sweep_config_is_a_3x3_grid():
    sweep = load_sweep(CONFIGS / "sweep_example1.yaml")
    points = expand_sweep(sweep)
    assert len(points) == 9
    assert {spec.solver.restarts for _, spec in points} == {8}
    assert sorted({spec.contacts.friction for _, spec in points}) == [0.3, 0.5, 0.8]
    cols = sweep_mod.index_columns(sweep, points, {}, Path(sweep.output))
    assert list(cols) == ["point", "solver.restarts", "contacts.friction", "contacts.stiffness",
                          *sweep_mod.INDEX_COLUMNS]
