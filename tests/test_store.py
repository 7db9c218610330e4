"""store.py: results files (HDF5 format 1) and the sweep index."""

from __future__ import annotations

import hashlib
import os
import re

import h5py
import numpy as np
import pytest

from kinegrasp_cli import __version__, store
from kinegrasp_cli.errors import StoreError
from kinegrasp_cli.store import read_index, read_results, write_index, write_results

M, N_FINGERS = 4, 2


def solutions(n: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Every SPEC §4 solution array, with N = n rows."""
    gamma = rng.normal(size=(n, N_FINGERS, 2))
    gamma[..., 1] = np.nan
    return {
        "objective": rng.random(n),
        "max_violation": rng.random(n) * 1e-7,
        "restart": rng.integers(0, 100, n),
        "q_touch": rng.normal(size=(n, M)),
        "q_grasp": rng.normal(size=(n, M)),
        "q_ref": rng.normal(size=(n, M)),
        "palm_pose": np.broadcast_to(np.eye(4), (n, 4, 4)).copy(),
        "gamma": gamma,
        "contact_points": rng.normal(size=(n, N_FINGERS, 3)),
        "contact_normals": rng.normal(size=(n, N_FINGERS, 3)),
        "fingertip_points_grasp": rng.normal(size=(n, N_FINGERS, 3)),
        "contact_wrenches": rng.normal(size=(n, N_FINGERS, 6)),
        "joint_torques": rng.normal(size=(n, M)),
    }


def restarts(r: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    return {
        "status": rng.integers(0, 3, r),
        "message": np.array([f"restart {i}: ünïcode ok" for i in range(r)]),
        "objective": rng.random(r),
        "max_violation": rng.random(r),
        "iterations": rng.integers(1, 500, r),
        "wall_time": rng.random(r),
        "seed": rng.integers(0, 2**62, r),
        "stage_violation": rng.random((r, 3)),  # an extra numeric array
    }


def write(path, n: int = 3, r: int = 5, seed_entropy: int = 12345, **kw):
    rng = np.random.default_rng(0)
    args = {
        "problem_yaml": "schema: 1\nname: tést\n",
        "urdf_text": "<robot name='r'/>",
        "joint_names": ["j0", "j1", "j2", "j3"],
        "finger_links": ["right_distal", "left_distal"],
        "contact_points_local": np.array([[0, 0.01, 0], [0, 0.01, 0]]),
        "contact_normals_local": np.array([[0, 1.0, 0], [0, 1.0, 0]]),
        "solutions": solutions(n, rng),
        "restarts": restarts(r, rng),
        "status_names": ["converged", "infeasible", "crashed"],
        "seed_entropy": seed_entropy,
        "command": "kinegrasp solve p.yaml --seed 1",
        "attrs": {"grid.contacts.friction": 0.25, "note": "x", "flags": [1, 2]},
    }
    args.update(kw)
    write_results(path, **args)
    return args


@pytest.mark.parametrize("n", [3, 0])
def test_round_trip_of_every_field(n, tmp_path):
    path = tmp_path / "r.h5"
    given = write(path, n=n)
    res = read_results(path)
    assert res.problem_yaml == given["problem_yaml"]
    assert res.urdf_text == given["urdf_text"]
    assert res.joint_names == tuple(given["joint_names"])
    assert res.finger_links == tuple(given["finger_links"])
    np.testing.assert_array_equal(res.contact_points_local, given["contact_points_local"])
    np.testing.assert_array_equal(res.contact_normals_local, given["contact_normals_local"])
    assert list(res.solutions) == list(given["solutions"])  # written order kept
    for key, value in given["solutions"].items():
        assert res.solutions[key].shape == value.shape, key
        assert res.solutions[key].dtype == value.dtype, key
        np.testing.assert_array_equal(res.solutions[key], value)
    assert res.n_solutions == n
    assert set(res.restarts) == set(given["restarts"])
    for key, value in given["restarts"].items():
        np.testing.assert_array_equal(res.restarts[key], value)
    assert res.restarts["message"][0] == "restart 0: ünïcode ok"
    assert res.status_names == ("converged", "infeasible", "crashed")
    assert res.seed_entropy == 12345
    assert res.command == given["command"]
    a = res.attrs
    assert a["format"] == "kinegrasp-results" and a["format_version"] == 1
    assert a["kinegrasp_version"] == __version__
    assert re.fullmatch(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\dZ", a["created"])
    assert a["problem_sha256"] == hashlib.sha256(given["problem_yaml"].encode()).hexdigest()
    assert a["grid.contacts.friction"] == 0.25 and a["note"] == "x"
    np.testing.assert_array_equal(a["flags"], [1, 2])


def test_empty_solutions_keep_their_trailing_shape(tmp_path):
    path = tmp_path / "r.h5"
    write(path, n=0)
    res = read_results(path)
    assert res.solutions["palm_pose"].shape == (0, 4, 4)
    assert res.solutions["contact_wrenches"].shape == (0, N_FINGERS, 6)
    assert res.solutions["q_ref"].shape == (0, M)


def test_strings_are_variable_length_utf8(tmp_path):
    path = tmp_path / "r.h5"
    write(path)
    with h5py.File(path, "r") as f:
        for name in ("problem/yaml", "problem/urdf", "hand/joint_names", "restarts/message"):
            info = h5py.check_string_dtype(f[name].dtype)
            assert info is not None and info.encoding == "utf-8" and info.length is None, name


def test_128_bit_seed_entropy_round_trips(tmp_path):
    entropy = 2**127 + 12345
    path = tmp_path / "r.h5"
    write(path, seed_entropy=entropy)
    assert read_results(path).seed_entropy == entropy


def test_write_into_a_new_nested_directory(tmp_path):
    path = tmp_path / "a" / "b" / "c" / "r.h5"
    write(path)
    assert read_results(path).joint_names == ("j0", "j1", "j2", "j3")
    assert os.listdir(path.parent) == ["r.h5"]


def test_reserved_attrs_are_refused(tmp_path):
    with pytest.raises(ValueError, match="format_version"):
        write(tmp_path / "r.h5", attrs={"format_version": 2})


class _Interrupt:
    """Raise KeyboardInterrupt on the k-th dataset write (mid-way through the file)."""

    def __init__(self, real, k: int):
        self.real, self.k, self.calls = real, k, 0

    def __call__(self, *args, **kwargs):
        self.calls += 1
        if self.calls == self.k:
            raise KeyboardInterrupt
        return self.real(*args, **kwargs)


def test_interrupted_write_leaves_the_target_untouched(tmp_path, monkeypatch):
    path = tmp_path / "r.h5"
    write(path, n=2)
    before = path.read_bytes()
    interrupt = _Interrupt(store._write_array, 8)
    monkeypatch.setattr(store, "_write_array", interrupt)
    with pytest.raises(KeyboardInterrupt):
        write(path, n=5)
    assert interrupt.calls == 8
    assert path.read_bytes() == before
    assert os.listdir(tmp_path) == ["r.h5"]  # no temporary file left behind
    assert read_results(path).n_solutions == 2


def test_interrupted_first_write_leaves_nothing(tmp_path, monkeypatch):
    monkeypatch.setattr(store, "_write_array", _Interrupt(store._write_array, 3))
    with pytest.raises(KeyboardInterrupt):
        write(tmp_path / "r.h5")
    assert os.listdir(tmp_path) == []


def test_failed_write_raises_store_error_and_keeps_the_target(tmp_path, monkeypatch):
    path = tmp_path / "r.h5"
    write(path)
    before = path.read_bytes()

    def fail(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(store, "_write_array", fail)
    with pytest.raises(StoreError, match="could not write"):
        write(path)
    assert path.read_bytes() == before
    assert os.listdir(tmp_path) == ["r.h5"]


def test_missing_file(tmp_path):
    with pytest.raises(StoreError, match="expected an existing kinegrasp-results file"):
        read_results(tmp_path / "nope.h5")


def test_not_hdf5(tmp_path):
    path = tmp_path / "r.h5"
    path.write_text("hello")
    with pytest.raises(StoreError, match="got a file that is not HDF5"):
        read_results(path)


def test_foreign_hdf5(tmp_path):
    path = tmp_path / "r.h5"
    with h5py.File(path, "w") as f:
        f["x"] = 1
    with pytest.raises(StoreError, match="got an HDF5 file with no format attribute"):
        read_results(path)
    with h5py.File(path, "a") as f:
        f.attrs["format"] = "something-else"
    with pytest.raises(StoreError, match="with format 'something-else'"):
        read_results(path)


def test_unsupported_version(tmp_path):
    path = tmp_path / "r.h5"
    write(path)
    with h5py.File(path, "a") as f:
        f.attrs["format_version"] = 2
    with pytest.raises(StoreError, match="expected kinegrasp-results format_version 1 .*got 2"):
        read_results(path)


def test_missing_groups(tmp_path):
    path = tmp_path / "r.h5"
    write(path)
    with h5py.File(path, "a") as f:
        del f["restarts"]
    with pytest.raises(StoreError, match="/restarts: expected it"):
        read_results(path)


def test_index_round_trip(tmp_path):
    path = tmp_path / "sweep" / "index.h5"
    columns = {
        "contacts.friction": np.array([0.25, 0.5, 1.0]),
        "hand.stiffness": np.array([[0.01, 0.01], [0.02, 0.02], [0.03, 0.03]]),
        "file": np.array(["0000.h5", "0001.h5", "0002.h5"]),
        "best_objective": np.array([1.0, np.nan, 3.0]),
    }
    write_index(path, columns, {"sweep": "s.yaml", "size": 3})
    index = read_index(path)
    assert list(index.columns) == list(columns)
    for key, value in columns.items():
        np.testing.assert_array_equal(index.columns[key], value)
    assert index.attrs["format"] == "kinegrasp-sweep-index"
    assert index.attrs["sweep"] == "s.yaml" and index.attrs["size"] == 3
    with pytest.raises(StoreError, match="expected a kinegrasp-results file"):
        read_results(path)


def test_index_columns_must_have_equal_length(tmp_path):
    with pytest.raises(ValueError, match="equal length"):
        write_index(tmp_path / "i.h5", {"a": np.zeros(2), "b": np.zeros(3)}, {})
    assert not (tmp_path / "i.h5").exists()


def test_unwritable_output_is_reported_before_solving(tmp_path):
    """`kinegrasp solve -o` into a place that cannot be written fails at once (exit 2), not
    after the restarts (no summary line was printed)."""
    from pathlib import Path

    from typer.testing import CliRunner

    from kinegrasp_cli.cli import app

    config = Path(__file__).resolve().parents[1] / "configs" / "example1.yaml"
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    r = CliRunner().invoke(app, ["solve", str(config), "--restarts", "64", "--workers", "1",
                                 "-o", str(blocker / "out.h5")])
    assert r.exit_code == 2
    assert "expected a writable location" in r.output
    assert "Traceback" not in r.output
    assert "restarts (" not in r.output


# --------------------------------------------------------------------------------------------
# /simulation (kinegrasp simulate)


def sim_columns(k: int) -> dict:
    return {"rank": np.arange(k), "held": np.arange(k) % 2 == 0, "force_error": np.full(k, 1e-4),
            "push_translation": np.zeros((k, 6)),
            "push_directions": np.array(["+x", "-x", "+y", "-y", "+z", "-z"], dtype=object)}


def test_simulation_group_added_in_place_keeps_everything_else(tmp_path):
    path = tmp_path / "r.h5"
    args = write(path, n=3)
    before = read_results(path)
    store.write_simulation(path, path, sim_columns(3), {"push": 0.5, "gravity": False})
    after = read_results(path)
    assert after.attrs.keys() == before.attrs.keys()
    for key, value in before.attrs.items():
        np.testing.assert_array_equal(after.attrs[key], value)
    assert after.problem_yaml == args["problem_yaml"]
    for name, value in before.solutions.items():
        np.testing.assert_array_equal(after.solutions[name], value)
    cols, attrs = store.read_simulation(path)
    assert list(cols["held"]) == [True, False, True] and attrs == {"push": 0.5, "gravity": False}
    assert list(cols["push_directions"]) == ["+x", "-x", "+y", "-y", "+z", "-z"]
    assert os.listdir(tmp_path) == ["r.h5"]
    # a second replay replaces the group
    store.write_simulation(path, path, sim_columns(1), {"push": 0.3})
    cols, attrs = store.read_simulation(path)
    assert cols["held"].shape == (1,) and attrs == {"push": 0.3}


def test_simulation_keep_rows_keeps_those_solutions_and_renumbers(tmp_path):
    src, out = tmp_path / "r.h5", tmp_path / "kept.h5"
    write(src, n=3)
    before = read_results(src)
    cols = {k: (v[[0, 2]] if k != "push_directions" else v) for k, v in sim_columns(3).items()}
    store.write_simulation(src, out, cols, {}, keep_rows=[0, 2])
    kept = read_results(out)
    assert kept.n_solutions == 2
    np.testing.assert_array_equal(kept.solutions["q_ref"], before.solutions["q_ref"][[0, 2]])
    assert list(store.read_simulation(out)[0]["rank"]) == [0, 1]
    assert store.read_simulation(src) is None


def test_interrupted_simulation_write_leaves_the_target_untouched(tmp_path, monkeypatch):
    path = tmp_path / "r.h5"
    write(path, n=2)
    before = path.read_bytes()
    monkeypatch.setattr(store, "_write_array", _Interrupt(store._write_array, 2))
    with pytest.raises(KeyboardInterrupt):
        store.write_simulation(path, path, sim_columns(2), {})
    assert path.read_bytes() == before
    assert os.listdir(tmp_path) == ["r.h5"]
