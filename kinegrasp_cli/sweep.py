"""Sweeps: every point of a parameter grid, in parallel, resumable, locally or on Dask.

A sweep file (see :mod:`kinegrasp_cli.config`) expands into points ``i = 0 .. P-1``, each a
complete problem (``<base name>-<i:04d>``).  All the restarts of all the points are tasks
``(point, restart)`` run by one pool: ``W`` local worker processes (spawn, BLAS limited to one
thread, SIGINT ignored) or the workers of a Dask distributed cluster (``--scheduler``).  A
worker builds the model of a point from its (frozen, hashable) spec the first time it meets
that point and keeps it in a small per-process cache (:data:`_MODELS`); models never travel.
Restart ``i`` of a point uses child ``i`` of ``SeedSequence(point.solver.seed)``, exactly as
``kinegrasp solve`` does, so a point's file holds the same ranked restarts (and the same
``q`` arrays) as solving that point's problem on its own, for any ``W`` and on Dask.

Only the client (the ``kinegrasp sweep`` process) writes files.  Output directory ``OUT``::

    OUT/sweep.json     manifest, written once at the start: format "kinegrasp-sweep-manifest",
                       sweep_sha256 (the sweep file's bytes), problems_sha256 (over every
                       point's problem), sweep_file, name, n_points, started, kinegrasp_version
    OUT/0000.h5 ...    one results file per point (SPEC §4 layout): /problem/yaml is the point's
                       problem with every default filled in (the values actually used); root
                       attr problem_sha256 = sha256 of that text.  Written as the point's last
                       restart completes.
    OUT/index.h5       the index (:func:`kinegrasp_cli.store.write_index`), rewritten
                       atomically after every point: one row per point, all points, in order

Index columns (``/columns/<name>``, P rows each):

====================  =====  ==============================================================
point                 int    point index i
<dotted key>          float  one column per swept key, named by the key (``contacts.friction``)
                             when every value is a number (booleans 0/1); otherwise str labels:
                             lists joined by "," (``contacts.stiffness`` [50, 50] -> "50,50",
                             ``hand.stiffness`` [0.4, 0.3, ...] -> "0.4,0.3,..."), maps as
                             "name=value,...", strings as they are
restarts              int    restarts that ran (0 while the point is not finished)
feasible              int    verified-feasible restarts
best_objective        float  objective of the best verified solution (NaN if none)
median_wall_time      float  median wall time per restart [s] (NaN if not finished)
mean_normal_force     float  mean contact normal force f_n [N] over every contact of the kept
                             solutions (NaN when none); f_n = force · inward normal
file                  str    the point's results file relative to the index ("" if unfinished)
====================  =====  ==============================================================

Index root attrs: format="kinegrasp-sweep-index", format_version=1, kinegrasp_version, created
(time of this write, ISO 8601 UTC), plus sweep_sha256, problems_sha256, sweep_file, sweep_name,
keys (the swept keys), n_points, n_completed, started (the sweep's first start), command.

Rules for ``OUT``:

- without ``--resume``, ``OUT`` must not exist or be empty; anything else is an error (exit 2) —
  results are never silently overwritten;
- with ``--resume``, ``OUT`` must be empty/missing (then it just starts) or hold this sweep's
  manifest.  A different sweep file (sha256) or different point problems (an edited base file)
  is an error (exit 2).  A point counts as finished when its file reads back, is not marked
  interrupted, and holds the point's problem: its ``problem_sha256`` equals the sha256 of
  ``config.dump_problem(point)``, or (a copied or moved ``OUT``, where only the stored
  ``output.path`` differs) its parsed ``/problem/yaml`` equals the point's problem apart from
  the output path.  Every other point is run again from its first restart; the temporaries a
  killed run leaves (``.<name>.tmp-*``) are removed.

Ctrl-C stops the pool: finished points and the index are kept, the partial point is dropped
(it is redone on ``--resume``), and :class:`SweepOutcome` reports ``interrupted``.
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import hashlib
import json
import math
import os
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from . import __version__
from .batch import (
    BatchResult,
    crashed_result,
    default_workers,
    learned_prior,
    prior_restarts,
    rank,
    restart_seeds,
    safe_restart,
)
from .config import (
    SweepSpec,
    dump_problem,
    parse_problem_text,
    point_failures,
    point_where,
)
from .errors import ConfigError, KinegraspError, StoreError
from .executor import InProcess, ProcessPool, WorkerDied, limit_threads
from .hand import HandModel
from .model import Kinestatic, build_kinestatic, problem_lines
from .settings import BATCH_SETTINGS, DEFAULT_SETTINGS, SolverSettings
from .solve import RestartResult
from .specs import ProblemSpec
from .store import Results, read_results, write_index

__all__ = [
    "INDEX_COLUMNS",
    "MANIFEST_FORMAT",
    "SweepError",
    "SweepOutcome",
    "format_sweep_summary",
    "index_row",
    "problem_sha256",
    "restart_task",
    "run_sweep",
]

MANIFEST = "sweep.json"
INDEX = "index.h5"
MANIFEST_FORMAT = "kinegrasp-sweep-manifest"
# Fixed index columns, around the swept keys: point, <keys...>, then these.
INDEX_COLUMNS = ("restarts", "feasible", "best_objective", "median_wall_time",
                 "mean_normal_force", "file")


class SweepError(KinegraspError):
    """The output directory does not fit the request (exit 2)."""


class SweepOutcome(NamedTuple):
    """What a sweep run did.

    columns: the index columns as written (see the module docstring).
    skipped: points already finished before this run (``--resume``).
    computed: points finished by this run.
    """

    out: str
    index_path: str
    columns: dict[str, np.ndarray]
    n_points: int
    skipped: int
    computed: int
    interrupted: bool
    wall_time: float
    workers: int
    backend: str


# --------------------------------------------------------------------------------------------
# Worker side: one restart of one point, with a per-process model cache


# spec -> model, per worker process; filled lazily (never at import), never pickled.
_MODELS: collections.OrderedDict[ProblemSpec, Kinestatic] = collections.OrderedDict()
_THREADS_LIMITED = False


def _model_for(spec: ProblemSpec) -> Kinestatic:
    model = _MODELS.get(spec)
    if model is None:
        model = build_kinestatic(spec)
        _MODELS[spec] = model
        while len(_MODELS) > BATCH_SETTINGS.model_cache:
            _MODELS.popitem(last=False)
    else:
        _MODELS.move_to_end(spec)
    return model


def restart_task(spec: ProblemSpec, restart: int, seed: np.random.SeedSequence,
                 prior=None, settings: SolverSettings | None = None) -> RestartResult:
    """Run restart ``restart`` of ``spec`` in this process (a pool or Dask worker), drawing
    pinch axes by ``prior`` (:func:`kinegrasp_cli.batch.learned_prior`; None: uniform), with
    the restart's tuning constants ``settings`` (None: the defaults).

    Never raises for a failing restart: a crash (also while building the model) becomes a
    CRASHED result, as in :func:`kinegrasp_cli.batch.run_batch`.
    """
    global _THREADS_LIMITED
    if not _THREADS_LIMITED:  # Dask workers have no initializer: limit BLAS on first use
        limit_threads()
        _THREADS_LIMITED = True
    t0 = time.monotonic()
    try:
        model = _model_for(spec)
    except Exception as exc:  # noqa: BLE001 - a bad point is a CRASHED restart, not a dead sweep
        return crashed_result(restart, seed, f"building the model: {type(exc).__name__}: {exc}",
                              time.monotonic() - t0)
    return safe_restart(model, restart, seed, prior, settings)


def _init_pool_worker() -> None:
    """(after the executor's common set-up: SIGINT ignored, one BLAS thread)"""
    global _THREADS_LIMITED
    _THREADS_LIMITED = True


# --------------------------------------------------------------------------------------------
# Executors: local (:mod:`kinegrasp_cli.executor`) or Dask distributed


class _Dask:
    """The tasks on a Dask distributed cluster; only futures and results cross the wire."""

    name = "dask"

    def __init__(self, address: str):
        try:
            import distributed
        except ImportError:
            raise SweepError(f"--scheduler {address}: expected dask.distributed to be installed, "
                             "got no module 'distributed' (pip install 'kinegrasp_cli[dask]')"
                             ) from None
        self._distributed = distributed
        try:
            self.client = distributed.Client(address, timeout=10, set_as_default=False)
        except (OSError, TimeoutError, ValueError) as exc:
            raise SweepError(f"--scheduler: expected a reachable Dask scheduler, could not "
                             f"connect to '{address}': {exc}") from None
        threads = sum(self.client.nthreads().values())
        self.workers = max(1, threads)

    def submit(self, fn, *args):
        return self.client.submit(fn, *args, pure=False)

    def wait_any(self, futures) -> set:
        with self.client.as_current():
            done, _ = self._distributed.wait(list(futures), return_when="FIRST_COMPLETED")
        return set(done)

    def result(self, future) -> RestartResult:
        try:
            return future.result()
        except Exception as exc:  # noqa: BLE001 - KilledWorker (a task kills workers), lost data
            raise WorkerDied(f"dask: {type(exc).__name__}: {exc}") from None

    def terminate(self) -> None:
        self.close()

    def close(self) -> None:
        with contextlib.suppress(Exception):  # closing a lost connection
            self.client.close()


# --------------------------------------------------------------------------------------------
# Index rows and labels


def problem_sha256(spec: ProblemSpec) -> str:
    """The ``problem_sha256`` a results file of ``spec`` carries (sha256 of its dump)."""
    return hashlib.sha256(dump_problem(spec).encode("utf-8")).hexdigest()


def _located_nowhere(spec: ProblemSpec) -> ProblemSpec:
    return dataclasses.replace(spec, output=None, source="")


def _point_sha256(spec: ProblemSpec) -> str:
    """sha256 of a point's problem wherever its output directory lives (output path left out)."""
    keep = spec.output.keep if spec.output is not None else 0
    text = dump_problem(_located_nowhere(spec)) + f"# keep {keep}\n"
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def _holds_problem(res: Results, spec: ProblemSpec) -> bool:
    """Whether a results file was solved from ``spec`` (possibly in another directory)."""
    if res.attrs.get("problem_sha256") == problem_sha256(spec):
        return True
    try:  # a copied or moved output directory: the stored output path differs
        stored = parse_problem_text(res.problem_yaml, res.path, Path(res.path).parent,
                                    check_files=False)
    except KinegraspError:
        return False
    keep = (lambda s: s.output.keep if s.output is not None else None)
    return (_located_nowhere(stored) == _located_nowhere(spec)
            and keep(stored) == keep(spec))


def _label(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return format(value, ".12g")
    if isinstance(value, (list, tuple)):
        return ",".join(_label(v) for v in value)
    if isinstance(value, Mapping):
        return ",".join(f"{k}={_label(v)}" for k, v in value.items())
    return str(value)


def _is_number(value: Any) -> bool:
    return isinstance(value, (bool, int, float)) and not isinstance(value, np.ndarray)


def key_column(values: Sequence[Any]) -> np.ndarray:
    """One swept key's column: float64 when every value is a number, else str labels."""
    if all(_is_number(v) for v in values):
        return np.array([float(v) for v in values], dtype=np.float64)
    return np.array([_label(v) for v in values], dtype=object)


def index_row(results: Results) -> dict[str, Any]:
    """The per-point figures of the index, from a point's results file (read back)."""
    rs, sol = results.restarts, results.solutions
    status = rs.get("status", np.zeros(0))
    n_r = int(np.shape(status)[0])
    if "feasible" in rs:
        feasible = int(np.count_nonzero(rs["feasible"]))
    else:  # pragma: no cover - every writer stores it
        feasible = results.n_solutions
    n = results.n_solutions
    best = float(sol["objective"][0]) if n else math.nan
    wall = float(np.median(rs["wall_time"])) if n_r and "wall_time" in rs else math.nan
    if n and "contact_wrenches" in sol and "contact_normals" in sol:
        force = np.asarray(sol["contact_wrenches"], dtype=float)[..., :3]
        normal = np.asarray(sol["contact_normals"], dtype=float)
        f_n = np.einsum("knj,knj->kn", force, normal)  # shape (N, n) [N]
        mean_fn = float(np.mean(f_n))
    else:
        mean_fn = math.nan
    return {"restarts": n_r, "feasible": feasible, "best_objective": best,
            "median_wall_time": wall, "mean_normal_force": mean_fn}


_EMPTY_ROW = {"restarts": 0, "feasible": 0, "best_objective": math.nan,
              "median_wall_time": math.nan, "mean_normal_force": math.nan}


def index_columns(sweep: SweepSpec, points: Sequence[tuple[dict, ProblemSpec]],
                  rows: Mapping[int, dict[str, Any]], out: Path) -> dict[str, np.ndarray]:
    """All index columns; ``rows`` holds the finished points (point -> :func:`index_row`)."""
    P = len(points)
    cols: dict[str, np.ndarray] = {"point": np.arange(P, dtype=np.int64)}
    for key in sweep.keys:
        cols[key] = key_column([overrides[key] for overrides, _ in points])
    full = [rows.get(i, _EMPTY_ROW) for i in range(P)]
    cols["restarts"] = np.array([r["restarts"] for r in full], dtype=np.int64)
    cols["feasible"] = np.array([r["feasible"] for r in full], dtype=np.int64)
    for name in ("best_objective", "median_wall_time", "mean_normal_force"):
        cols[name] = np.array([r[name] for r in full], dtype=np.float64)
    cols["file"] = np.array([os.path.relpath(spec.output.path, out) if i in rows else ""
                             for i, (_, spec) in enumerate(points)], dtype=object)
    return cols


# --------------------------------------------------------------------------------------------
# The output directory: manifest, resume, stale temporaries


def _sha256_file(path: str | Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _write_json_atomic(path: Path, data: dict) -> None:
    tmp = path.parent / f".{path.name}.tmp-{os.getpid()}"
    try:
        with open(tmp, "w", encoding="utf-8") as fh:
            json.dump(data, fh, indent=2)
            fh.write("\n")
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise StoreError(f"{path}: could not write the sweep manifest: {exc}") from None


def _is_stale_tmp(name: str) -> bool:
    # store.py and _write_json_atomic write ".<target>.tmp-<pid>[-<random>]" beside the target
    return name.startswith(".") and ".tmp-" in name


class _Plan(NamedTuple):
    manifest: dict
    finished: dict[int, dict[str, Any]]  # point -> index row


def _prepare_out(sweep: SweepSpec, points: Sequence[tuple[dict, ProblemSpec]], out: Path,
                 resume: bool) -> _Plan:
    sweep_sha = _sha256_file(sweep.source) if sweep.source else ""
    problems_sha = hashlib.sha256("\n".join(_point_sha256(spec) for _, spec in points)
                                  .encode()).hexdigest()
    if out.exists() and not out.is_dir():
        raise SweepError(f"{out}: expected an output directory, got a file")
    entries = sorted(out.iterdir()) if out.is_dir() else []
    mpath = out / MANIFEST
    if not entries:
        manifest = {"format": MANIFEST_FORMAT, "format_version": 1,
                    "sweep_file": str(Path(sweep.source).resolve()) if sweep.source else "",
                    "sweep_sha256": sweep_sha, "problems_sha256": problems_sha,
                    "name": sweep.name, "n_points": len(points),
                    "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                    "kinegrasp_version": __version__}
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise SweepError(f"{out}: expected a writable output directory, got "
                             f"{exc.strerror}") from None
        _write_json_atomic(mpath, manifest)
        return _Plan(manifest, {})
    manifest = _read_manifest(mpath)
    if manifest is None:
        shown = ", ".join(p.name for p in entries[:3]) + (", ..." if len(entries) > 3 else "")
        raise SweepError(f"{out}: expected an empty or new output directory (or one holding a "
                         f"kinegrasp sweep, for --resume), got a directory with other files "
                         f"({shown}); choose another -o")
    if not resume:
        same = manifest.get("sweep_sha256") == sweep_sha
        hint = ("it holds this sweep already: pass --resume to finish it, or remove the "
                "directory to start over" if same else
                f"it holds another sweep ({manifest.get('sweep_file', '?')}); choose another -o "
                "or remove the directory")
        raise SweepError(f"{out}: expected an empty or new output directory, got a non-empty "
                         f"one; {hint}")
    if manifest.get("sweep_sha256") != sweep_sha:
        raise SweepError(f"{sweep.source}: expected the sweep file that started {out} "
                         f"(sha256 {str(manifest.get('sweep_sha256'))[:12]}…), got a changed file "
                         f"(sha256 {sweep_sha[:12]}…); --resume only finishes an unchanged "
                         "sweep: restore it, or run the new sweep into another -o")
    if manifest.get("problems_sha256") != problems_sha:
        raise SweepError(f"{sweep.source}: expected the points' problems of the sweep that "
                         f"started {out}, got different ones (the base problem {sweep.base} or "
                         "a file it includes changed?); --resume only finishes an unchanged "
                         "sweep: run it into another -o")
    for p in entries:
        if _is_stale_tmp(p.name) and p.is_file():  # left by a killed run
            p.unlink(missing_ok=True)
    finished: dict[int, dict[str, Any]] = {}
    for i, (_, spec) in enumerate(points):
        path = Path(spec.output.path)
        if not path.is_file():
            continue
        try:
            res = read_results(path)
        except StoreError:
            continue
        if bool(res.attrs.get("interrupted", False)) or not _holds_problem(res, spec):
            continue
        finished[i] = index_row(res)
    return _Plan(manifest, finished)


def _read_manifest(path: Path) -> dict | None:
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) and data.get("format") == MANIFEST_FORMAT else None


# --------------------------------------------------------------------------------------------
# The sweep


def check_points(sweep: SweepSpec, points: Sequence[tuple[dict, ProblemSpec]]) -> None:
    """Raise ConfigError for the points whose hand, object or scales no solver could work with
    (:func:`kinegrasp_cli.model.problem_lines`, what ``kinegrasp validate`` checks beyond the
    file), one line per grid value and problem, before anything is written.  Each distinct
    hand is loaded once."""
    hands: dict[tuple, HandModel | KinegraspError] = {}
    failures: dict[tuple[str, str], list[int]] = {}
    for i, (point, spec) in enumerate(points):
        key = (spec.hand, spec.planar)
        if key not in hands:
            try:
                hands[key] = HandModel(spec.hand, planar=spec.planar)
            except KinegraspError as exc:
                hands[key] = exc
        for path, text in problem_lines(spec, hands[key]):
            failures.setdefault((point_where(sweep, point, path), f"{path}: {text}"), []).append(i)
    if failures:
        raise ConfigError(point_failures(sweep, failures))


def run_sweep(sweep: SweepSpec, points: Sequence[tuple[dict, ProblemSpec]], *,
              workers: int | None = None, scheduler: str | None = None, resume: bool = False,
              command: str = "kinegrasp sweep",
              progress: Callable[[int, RestartResult], None] | None = None,
              on_start: Callable[[int, int, int], None] | None = None,
              on_point: Callable[[int, dict[str, Any]], None] | None = None,
              settings: SolverSettings | None = None) -> SweepOutcome:
    """Run every unfinished point of ``sweep`` and write its files into ``sweep.output``.

    points: ``config.expand_sweep(sweep)``.  workers: local worker processes (``None``: the
    base problem's ``solver.workers``; 0 = all cores); ignored with ``scheduler`` (a Dask
    scheduler address, e.g. ``tcp://host:8786``).  progress(point, result) is called per
    finished restart, on_start(n_points, n_skipped, n_restarts_to_run) once before solving,
    on_point(point, row) per written point.  settings: the restarts' tuning constants (None:
    the defaults), as :func:`kinegrasp_cli.batch.run_batch` takes them.  Raises
    :class:`SweepError` when ``OUT`` does not fit (see the module docstring); Ctrl-C returns
    with ``interrupted=True``.
    """
    t0 = time.monotonic()
    out = Path(sweep.output)
    check_points(sweep, points)
    # Connect first: an unreachable scheduler must leave no trace in OUT.
    dask = _Dask(scheduler) if scheduler else None
    try:
        plan = _prepare_out(sweep, points, out, resume)
    except BaseException:
        if dask is not None:
            dask.close()
        raise
    rows = dict(plan.finished)
    todo = [i for i in range(len(points)) if i not in rows]
    index_path = out / INDEX
    attrs = {"sweep_sha256": plan.manifest["sweep_sha256"],
             "problems_sha256": plan.manifest["problems_sha256"],
             "sweep_file": plan.manifest["sweep_file"], "sweep_name": sweep.name,
             "keys": list(sweep.keys), "n_points": len(points),
             "started": plan.manifest["started"], "command": command}

    def write_idx() -> dict[str, np.ndarray]:
        cols = index_columns(sweep, points, rows, out)
        write_index(index_path, cols, {**attrs, "n_completed": len(rows)})
        return cols

    columns = write_idx()
    n_tasks = sum(points[i][1].solver.restarts for i in todo)
    if on_start:
        on_start(len(points), len(rows), n_tasks)
    if not todo:
        if dask is not None:
            dask.close()
        return SweepOutcome(str(out), str(index_path), columns, len(points), len(rows), 0,
                            False, time.monotonic() - t0, 0, "none")

    if dask is not None:
        backend: Any = dask
    else:
        base_workers = points[0][1].solver.workers if workers is None else workers
        w = min(default_workers(base_workers), n_tasks)
        backend = ProcessPool(w, _init_pool_worker) if w > 1 else InProcess()

    def finished(i: int, by_restart: dict[int, RestartResult], wall: float, prior) -> None:
        rows[i] = _write_point(points[i][1], by_restart, wall, backend.workers, command, prior)
        write_idx()
        if on_point:
            on_point(i, rows[i])

    tasks = _Tasks(points, todo, backend, settings)
    interrupted = False
    try:
        tasks.run(finished, progress)
    except KeyboardInterrupt:
        interrupted = True
        backend.terminate()
    else:
        backend.close()
    columns = write_idx()
    return SweepOutcome(str(out), str(index_path), columns, len(points), len(plan.finished),
                        tasks.computed, interrupted, time.monotonic() - t0, backend.workers,
                        "dask" if dask is not None else "local")


class _Tasks:
    """The tasks (point, restart) of a sweep's unfinished points, run by one backend.

    Tasks are submitted in order, at most ``2 W`` at a time, which keeps points finishing (and
    being written) in order.  A point's restarts from ``prior_restarts(...)`` on wait for its
    first ones, whose pinches give their axis prior, exactly as ``kinegrasp solve`` runs them
    (:func:`kinegrasp_cli.batch.run_restarts`).  A task whose worker died runs again alone,
    so that the task that kills workers is the only one recorded as CRASHED (after
    ``BatchSettings.worker_attempts`` deaths).
    """

    def __init__(self, points: Sequence[tuple[dict, ProblemSpec]], todo: list[int], backend,
                 settings: SolverSettings | None):
        self.points, self.backend, self.settings = points, backend, settings
        self.queue = collections.deque((i, r) for i in todo
                                       for r in range(points[i][1].solver.restarts))
        self.retry: collections.deque[tuple[int, int]] = collections.deque()
        self.seeds = {i: restart_seeds(points[i][1].solver.seed, points[i][1].solver.restarts)
                      for i in todo}
        self.done: dict[int, dict[int, RestartResult]] = {i: {} for i in todo}
        self.first = {i: _first_restarts(points[i][1], settings) for i in todo}
        self.priors: dict[int, Any] = {i: None for i in todo if self.first[i] == 0}  # known
        self.held: dict[int, list[tuple[int, int]]] = collections.defaultdict(list)
        self.started: dict[int, float] = {}
        self.attempts: collections.Counter[tuple[int, int]] = collections.Counter()
        self.inflight: dict[Any, tuple[int, int]] = {}
        self.window = 2 * backend.workers
        self.computed = 0

    def submit(self, i: int, r: int) -> None:
        if r >= self.first[i] and i not in self.priors:  # its first restarts are still running
            self.held[i].append((i, r))
            return
        self.started.setdefault(i, time.monotonic())
        future = self.backend.submit(restart_task, self.points[i][1], r, self.seeds[i][r],
                                     self.priors.get(i), self.settings)
        self.inflight[future] = (i, r)

    def release(self, i: int) -> None:
        """The point's first restarts are done: its prior, and the restarts held for it."""
        if i in self.priors or any(r not in self.done[i] for r in range(self.first[i])):
            return
        self.priors[i] = learned_prior(self.done[i].values(), self.settings or DEFAULT_SETTINGS)
        self.queue.extendleft(reversed(self.held.pop(i, [])))

    def run(self, finished: Callable[[int, dict[int, RestartResult], float, Any], None],
            progress: Callable[[int, RestartResult], None] | None) -> None:
        """Run every task; finished(point, its results by restart, wall time, prior) as each
        point's last restart completes, then progress(point, result) per restart."""
        while self.queue or self.retry or self.inflight:
            if self.retry:
                if not self.inflight:
                    self.submit(*self.retry.popleft())
            else:
                while self.queue and len(self.inflight) < self.window:
                    self.submit(*self.queue.popleft())
            for f in self.backend.wait_any(self.inflight):
                i, r = self.inflight.pop(f)
                try:
                    res = self.backend.result(f)
                except WorkerDied as exc:
                    self.attempts[(i, r)] += 1
                    if self.attempts[(i, r)] < BATCH_SETTINGS.worker_attempts:
                        self.retry.append((i, r))
                        continue
                    res = crashed_result(r, self.seeds[i][r], str(exc))
                self.done[i][r] = res
                self.release(i)
                if len(self.done[i]) == self.points[i][1].solver.restarts:
                    finished(i, self.done.pop(i), time.monotonic() - self.started[i],
                             self.priors.get(i))
                    self.computed += 1
                if progress:
                    progress(i, res)


def _first_restarts(spec: ProblemSpec, settings: SolverSettings | None = None) -> int:
    """:func:`~kinegrasp_cli.batch.prior_restarts` of a point (0 for a point whose model
    cannot be built: its restarts are CRASHED results, in any order)."""
    try:
        return prior_restarts(_model_for(spec), spec.solver.restarts,
                              settings or DEFAULT_SETTINGS)
    except Exception:  # noqa: BLE001 - restart_task reports it, restart by restart
        return 0


def _write_point(spec: ProblemSpec, by_restart: dict[int, RestartResult], wall: float,
                 workers: int, command: str, prior=None) -> dict[str, Any]:
    """Assemble one finished point exactly as ``kinegrasp solve`` would, write it, index it."""
    from .jobs import write_batch

    results = [by_restart[r] for r in sorted(by_restart)]
    model = _model_for(spec)  # (built already for _first_restarts, as a rule)
    batch = BatchResult(results, rank(results, model.L), False, wall, workers, prior)
    path = write_batch(spec, model, batch, command)
    return index_row(read_results(path))


# --------------------------------------------------------------------------------------------
# Text


def _cell(value: Any, fmt: str) -> str:
    if isinstance(value, (float, np.floating)):
        return "-" if math.isnan(value) else format(value, fmt)
    return str(value)


def format_sweep_summary(outcome: SweepOutcome, sweep: SweepSpec) -> str:
    """The index as a table, and the run's figures."""
    cols = outcome.columns
    P = outcome.n_points
    done = int(np.count_nonzero(cols["file"] != "")) if P else 0
    how = (f"{outcome.workers} {'Dask threads' if outcome.backend == 'dask' else 'workers'}"
           if outcome.backend != "none" else "nothing to run")
    lines = [(f"sweep {sweep.name}: {done}/{P} points done ({outcome.computed} computed now, "
              f"{outcome.skipped} already done; {how}, {outcome.wall_time:.1f} s)")]
    if outcome.interrupted:
        lines.append("interrupted: the finished points are kept; run again with --resume")
    keys = list(sweep.keys)
    heads = ["point", *keys, "restarts", "feasible", "best objective", "median [ms]",
             "mean f_n [N]", "file"]
    table = []
    for k in range(P):
        table.append([str(int(cols["point"][k])),
                      *[_cell(cols[key][k], ".4g") for key in keys],
                      str(int(cols["restarts"][k])), str(int(cols["feasible"][k])),
                      _cell(float(cols["best_objective"][k]), ".6g"),
                      _cell(1e3 * float(cols["median_wall_time"][k]), ".0f"),
                      _cell(float(cols["mean_normal_force"][k]), ".4g"),
                      str(cols["file"][k]) or "(not done)"])
    widths = [max(len(h), *(len(row[c]) for row in table)) if table else len(h)
              for c, h in enumerate(heads)]
    lines.append("")
    lines.append("  ".join(h.rjust(w) for h, w in zip(heads, widths)))
    for row in table:
        lines.append("  ".join(v.rjust(w) for v, w in zip(row, widths)))
    lines.append(f"index: {outcome.index_path}")
    return "\n".join(lines)
