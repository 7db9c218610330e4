"""Many restarts: seeds, the process pool, ranking, and the arrays a results file holds.

Reproducibility: restart ``i`` always gets child ``i`` of ``SeedSequence(seed).spawn(N)``, and a
restart depends on nothing else but, when placements pinch across an object axis, the axis
weights that the first ``SolverSettings.prior_restarts`` restarts learned
(:func:`kinegrasp_cli.placement.axis_prior`):
those run first, and the rest after them.  So the same seed gives identical ranked results with
any number of workers (and restart i the same result in any run of more than i restarts).
Ranking is by (objective, restart index) among verified-feasible restarts.

Each worker builds its own Pinocchio model from the (picklable) problem spec in its
initializer, with BLAS limited to one thread; models are never pickled.  Worker processes ignore
SIGINT: on Ctrl-C the parent stops the pool and returns what is done.  A restart that raises is a
CRASHED result; a worker that dies takes the restarts in flight with it, and those are re-run
one at a time so that only the one that kills its worker is recorded as CRASHED.
"""

from __future__ import annotations

import functools
import math
import os
import time
import traceback
from collections.abc import Callable, Iterable
from typing import NamedTuple

import numpy as np

from .executor import ProcessPool, WorkerDied
from .model import Kinestatic, build_kinestatic
from .placement import axis_prior, pinches_across_axes
from .robust import solve_carrying_loads
from .settings import BATCH_SETTINGS, DEFAULT_SETTINGS, SolverSettings
from .solve import STATUS_NAMES, RestartResult, crashed_result, solve_restart
from .specs import ProblemSpec
from .stability import supported as stability_supported


class BatchResult(NamedTuple):
    """All restarts (by restart index) and the ranking of the verified ones.

    ranked: restart indices of verified-feasible restarts, best first.
    interrupted: True when Ctrl-C stopped the run; ``results`` then holds the finished restarts.
    prior: the pinch-axis weights the restarts from ``prior_restarts`` on drew by (None: uniform).
    """

    results: list[RestartResult]
    ranked: list[int]
    interrupted: bool
    wall_time: float
    workers: int
    prior: tuple[float, float, float] | None = None


def restart_seeds(seed: int, restarts: int) -> list[np.random.SeedSequence]:
    return np.random.SeedSequence(seed).spawn(restarts)


def default_workers(requested: int) -> int:
    if requested and requested > 0:
        return requested
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


# Per-worker state, set by the initializer (never at import, never pickled).
_WORKER_MODEL: Kinestatic | None = None


def _init_worker(spec: ProblemSpec) -> None:
    """(after the executor's common set-up: SIGINT ignored, one BLAS thread)"""
    global _WORKER_MODEL
    _WORKER_MODEL = build_kinestatic(spec)


def safe_restart(model: Kinestatic, restart: int, seed: np.random.SeedSequence,
                  prior=None, settings: SolverSettings | None = None) -> RestartResult:
    """One restart; an exception is a CRASHED result.  settings: None for the solver's
    defaults (:func:`~kinegrasp_cli.solve.solve_restart`'s)."""
    t0 = time.monotonic()
    extra = {} if settings is None else {"settings": settings}
    try:
        return solve_carrying_loads(model, restart, seed, prior,
                                    solve=functools.partial(solve_restart, **extra),
                                    settings=DEFAULT_SETTINGS if settings is None else settings)
    except Exception as exc:  # a bug or a pathological point: record it, keep the run going
        return crashed_result(restart, seed, f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}",
                              time.monotonic() - t0)


# Fault injection for the tests: a worker given this restart index dies (os._exit) as if it had
# segfaulted, so that the pool's recovery can be exercised.
FAULT_ENV = "KINEGRASP_FAULT_CRASH_RESTART"


def _task(restart: int, seed: np.random.SeedSequence, prior=None,
          settings: SolverSettings | None = None) -> RestartResult:
    assert _WORKER_MODEL is not None, "worker not initialised"
    if os.environ.get(FAULT_ENV, "") == str(restart):
        os._exit(70)
    return safe_restart(_WORKER_MODEL, restart, seed, prior, settings)


def prior_restarts(model: Kinestatic, restarts: int,
                   settings: SolverSettings = DEFAULT_SETTINGS) -> int:
    """How many of a problem's first restarts run before the others (they learn the
    pinch-axis prior): ``settings.prior_restarts`` when placements pinch across axes and more
    restarts follow, else 0 (no prior, no wait)."""
    k = settings.prior_restarts
    return k if pinches_across_axes(model) and restarts > k else 0


def learned_prior(results: Iterable[RestartResult], settings: SolverSettings = DEFAULT_SETTINGS):
    """:func:`~kinegrasp_cli.placement.axis_prior` of the restarts below
    ``settings.prior_restarts``."""
    return axis_prior([r for r in results if r.restart < settings.prior_restarts])


def run_restarts(spec: ProblemSpec, restarts: Iterable[int], seeds: list[np.random.SeedSequence],
                 workers: int, progress: Callable[[RestartResult], None] | None = None,
                 model: Kinestatic | None = None, settings: SolverSettings | None = None
                 ) -> tuple[list[RestartResult], bool, tuple[float, float, float] | None]:
    """Run the given restart indices; returns (results in completion order, interrupted, the
    pinch-axis prior the later restarts drew by or None).  settings: the restarts' tuning
    constants (None: the defaults; they are picklable and reach the workers as they are).

    When the problem learns a prior (:func:`prior_restarts`), the given restarts below
    ``prior_restarts`` run first and the others after them, with :func:`learned_prior` of the
    first: a run of ``range(N)`` gives every restart the result it has in any other such run.
    """
    todo = list(restarts)
    model = model if model is not None else build_kinestatic(spec)
    learn = DEFAULT_SETTINGS if settings is None else settings
    k = prior_restarts(model, len(todo), learn)
    phases = [[i for i in todo if i < k], [i for i in todo if i >= k]] if k else [todo]
    done: list[RestartResult] = []
    prior = None
    if workers <= 1:
        # In-process, with the same single-threaded BLAS as the workers so that results are
        # bitwise identical to a pool run.
        from threadpoolctl import threadpool_limits

        with threadpool_limits(1):
            try:
                for n, phase in enumerate(phases):
                    prior = learned_prior(done, learn) if n else None
                    for i in phase:
                        _record(done, progress,
                                safe_restart(model, i, seeds[i], prior, settings))
            except KeyboardInterrupt:
                return done, True, prior
        return done, False, prior

    pool = ProcessPool(min(workers, len(todo)), _init_worker, (spec,))
    try:
        for n, phase in enumerate(phases):
            prior = learned_prior(done, learn) if n else None
            survivors = _run_phase(pool, phase, seeds, prior, done, progress, settings)
            if survivors:
                # a worker died and took these restarts with it: re-run them one at a time,
                # then go on (the pool starts anew on its next submit)
                pool.close()
                more, interrupted = _run_serially(spec, sorted(survivors), seeds, progress,
                                                  prior, settings)
                done += more
                if interrupted:
                    return done, True, prior
    except KeyboardInterrupt:
        pool.terminate()
        return done, True, prior
    pool.close()
    return done, False, prior


def _run_phase(pool: ProcessPool, todo: list[int], seeds, prior, done: list, progress,
               settings: SolverSettings | None = None) -> list[int]:
    """Run ``todo`` in ``pool``, recording into ``done``; returns the restarts lost with a
    worker that died (an exception in a restart is a CRASHED result, not a loss)."""
    futures = {pool.submit(_task, i, seeds[i], prior, settings): i for i in todo}
    survivors: list[int] = []
    pending = set(futures)
    while pending:
        finished = pool.wait_any(pending)
        pending -= finished
        for f in finished:
            i = futures[f]
            try:
                r = pool.result(f)
            except WorkerDied:
                # every restart still in flight fails with the worker
                survivors.append(i)
                continue
            _record(done, progress, r)
    return survivors


def _record(done: list[RestartResult], progress, r: RestartResult) -> None:
    done.append(r)
    if progress:
        progress(r)


def _run_serially(spec: ProblemSpec, todo: list[int], seeds, progress, prior=None,
                  settings: SolverSettings | None = None) -> tuple[list[RestartResult], bool]:
    """Restarts that were in flight when a worker died, one at a time in a one-worker pool,
    so that the restart that kills its worker is identified and recorded as CRASHED."""
    done: list[RestartResult] = []
    pool = ProcessPool(1, _init_worker, (spec,))
    try:
        for i in todo:
            try:
                r = pool.result(pool.submit(_task, i, seeds[i], prior, settings))
            except WorkerDied:
                r = crashed_result(i, seeds[i], "worker process died while running this restart")
            _record(done, progress, r)
    except KeyboardInterrupt:
        pool.terminate()
        return done, True
    pool.close()
    return done, False


def run_batch(spec: ProblemSpec, restarts: int | None = None, workers: int | None = None,
              seed: int | None = None, progress: Callable[[RestartResult], None] | None = None,
              model: Kinestatic | None = None,
              settings: SolverSettings | None = None) -> BatchResult:
    """Run a whole problem: N restarts, ranked (settings: the restarts' tuning constants,
    None for the defaults)."""
    s = spec.solver
    restarts = s.restarts if restarts is None else restarts
    seed = s.seed if seed is None else seed
    workers = default_workers(s.workers if workers is None else workers)
    seeds = restart_seeds(seed, restarts)
    t0 = time.monotonic()
    model = model if model is not None else build_kinestatic(spec)
    done, interrupted, prior = run_restarts(spec, range(restarts), seeds, workers, progress, model,
                                            settings)
    results = sorted(done, key=lambda r: r.restart)
    return BatchResult(results, rank(results, model.L), interrupted, time.monotonic() - t0,
                       workers, prior)


def rank(results: list[RestartResult], L: float | None = None,
         tol: float = BATCH_SETTINGS.duplicate_tol) -> list[int]:
    """Restart indices of the distinct verified grasps, best objective first.

    Restarts that converged to the same grasp (within ``tol``: every joint angle [rad] of the
    three configurations and the palm pose, translation / L and rotation entries,
    :attr:`~kinegrasp_cli.settings.BatchSettings.duplicate_tol`) are listed once, by
    the first of them in rank order; every restart keeps its row in ``/restarts``.
    """
    ok = [r for r in results if r.feasible]
    ok.sort(key=lambda r: (r.objective, r.restart))
    kept: list[RestartResult] = []
    keys: list[np.ndarray] = []
    for r in ok:
        g = r.grasp
        scale = L if L else max(float(np.max(np.abs(g.palm_pose[:3, 3]))), 1e-12)
        key = np.concatenate([g.q_touch, g.q_grasp, g.q_ref, g.palm_pose[:3, 3] / scale,
                              g.palm_pose[:3, :3].ravel()])
        if any(np.max(np.abs(key - k)) <= tol for k in keys):
            continue
        kept.append(r)
        keys.append(key)
    return [r.restart for r in kept]


# ------------------------------------------------------------------------------ storage arrays
def solution_arrays(model: Kinestatic, batch: BatchResult, keep: int) -> dict[str, np.ndarray]:
    """The ``/solutions`` datasets (SPEC §4) for the best ``keep`` verified restarts."""
    by_index = {r.restart: r for r in batch.results}
    best = [by_index[i] for i in batch.ranked[:keep]]
    n, m = model.n, model.m
    N = len(best)
    out = {
        "objective": np.array([r.objective for r in best], dtype=float),
        "max_violation": np.array([r.max_violation for r in best], dtype=float),
        "restart": np.array([r.restart for r in best], dtype=np.int64),
        "q_touch": np.zeros((N, m)), "q_grasp": np.zeros((N, m)), "q_ref": np.zeros((N, m)),
        "palm_pose": np.zeros((N, 4, 4)), "gamma": np.full((N, n, 2), np.nan),
        "contact_points": np.zeros((N, n, 3)), "contact_normals": np.zeros((N, n, 3)),
        "fingertip_points_grasp": np.zeros((N, n, 3)), "contact_wrenches": np.zeros((N, n, 6)),
        "joint_torques": np.zeros((N, m)),
        "friction_usage": np.zeros((N, n)),
    }
    if stability_supported(model):  # (the grasp stiffness of SF contacts is not modelled)
        out["stability"] = np.array([np.nan if r.verification.stability is None
                                     else r.verification.stability for r in best], dtype=float)
    for k, r in enumerate(best):
        g, v = r.grasp, r.verification
        out["q_touch"][k], out["q_grasp"][k], out["q_ref"][k] = g.q_touch, g.q_grasp, g.q_ref
        out["palm_pose"][k] = g.palm_pose
        for c, gc in enumerate(g.gamma):
            gc = model.surface.wrap(np.asarray(gc, dtype=float)) if len(gc) else gc
            out["gamma"][k, c, : len(gc)] = gc
        out["contact_points"][k] = v.contact_points
        out["contact_normals"][k] = v.contact_normals
        out["fingertip_points_grasp"][k] = v.fingertip_points_grasp
        out["contact_wrenches"][k] = v.contact_wrenches
        out["joint_torques"][k] = v.joint_torques
        out["friction_usage"][k] = v.friction_usage
    return out


def restart_arrays(batch: BatchResult) -> dict[str, np.ndarray]:
    """The ``/restarts`` datasets (SPEC §4), one row per restart that ran."""
    rs = batch.results
    return {
        "status": np.array([int(r.status) for r in rs], dtype=np.int64),
        "message": np.array([r.message for r in rs], dtype=object),
        "objective": np.array([_nan_if_none(r.objective) for r in rs], dtype=float),
        "max_violation": np.array([r.max_violation for r in rs], dtype=float),
        "iterations": np.array([r.iterations or 0 for r in rs], dtype=np.int64),
        "wall_time": np.array([r.wall_time for r in rs], dtype=float),
        "seed": np.array([r.seed for r in rs], dtype=np.int64),
        "restart": np.array([r.restart for r in rs], dtype=np.int64),
        "feasible": np.array([r.feasible for r in rs], dtype=bool),
        "friction_demand": np.array([_nan_if_none(r.friction_demand) for r in rs], dtype=float),
    }


def _nan_if_none(x: float | None) -> float:
    """A missing value as the results file stores it (NaN: docs/results-format.md)."""
    return math.nan if x is None else x


__all__ = ["STATUS_NAMES", "BatchResult", "rank", "restart_arrays", "run_batch", "solution_arrays"]
