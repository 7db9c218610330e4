"""Whole jobs behind the commands: solve a problem into a results file, re-check a file.

Surface parameters are stored in the object's *natural* chart (``make_surface(spec.object)``,
poles on the z axis); the solver may work in another chart of the same surface (see
:func:`kinegrasp_cli.model.build_kinestatic`) and converts on the way in and out.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from .batch import BatchResult, restart_arrays, run_batch, solution_arrays
from .config import dump_problem
from .forces import demand_at_ceiling, squeeze_friction
from .model import Kinestatic, build_kinestatic
from .shapes import make_surface
from .solve import STATUS_NAMES, RestartResult
from .specs import ProblemSpec
from .store import Results, check_writable, write_results
from .verify import Grasp, verify_grasp


class Diagnosis(NamedTuple):
    """Why no restart was feasible.

    worst_groups: constraint group -> number of restarts in which it was the most violated.
    best_violation: the smallest max_violation reached, and its restart.
    group_best: per constraint group, the smallest violation any restart reached.
    least_demand: the least friction coefficient any restart's squeezing contact geometry
        needed (None when no restart got that far); above μ means friction is what is missing.
    """

    restarts: int
    best_violation: float
    best_restart: int
    worst_groups: dict[str, int]
    group_best: dict[str, float]
    least_demand: float | None = None

    def demand_ceiling(self, mu: float) -> float | None:
        """The friction the squeezes allow for μ when ``least_demand`` only reached it (the
        demand is then a lower bound: the geometries need more), else None."""
        if self.least_demand is not None and demand_at_ceiling(self.least_demand, mu):
            return squeeze_friction(mu)
        return None


class SolveOutcome(NamedTuple):
    batch: BatchResult
    model: Kinestatic
    path: str | None
    diagnosis: Diagnosis | None


def _natural_gamma(model: Kinestatic, natural, arrays: dict) -> None:
    """Convert stored γ to the natural chart (in place), from the stored contact points."""
    if natural.dim == model.surface.dim and natural.pole_axis == model.surface.pole_axis:
        return
    N, n = arrays["contact_points"].shape[:2]
    for k in range(N):
        for c in range(n):
            g = natural.wrap(natural.gamma_from_point(arrays["contact_points"][k, c]))
            arrays["gamma"][k, c, :] = np.nan
            arrays["gamma"][k, c, : natural.dim] = g


def solve_problem(spec: ProblemSpec, command: str = "kinegrasp solve",
                  progress: Callable[[RestartResult], None] | None = None) -> SolveOutcome:
    """Run every restart of ``spec``, rank them and write the results file (atomically).

    The file is written even when interrupted (what is done) and when nothing is feasible
    (every restart is recorded; ``/solutions`` is empty).
    """
    if spec.output is not None:
        check_writable(spec.output.path)  # before the solve, not after it
    model = build_kinestatic(spec)
    batch = run_batch(spec, progress=progress, model=model)
    path = write_batch(spec, model, batch, command) if spec.output is not None else None
    diagnosis = diagnose(batch) if not batch.ranked else None
    return SolveOutcome(batch, model, path, diagnosis)


def _shape_arrays(hand) -> dict[str, np.ndarray]:
    """hand.geometry's shapes as the results file's /hand/shape_* arrays."""
    sh = hand.shapes
    return {"link": np.array([x.link for x in sh], dtype=object),
            "finger": np.array([x.finger for x in sh], dtype=np.int64),
            "kind": np.array([x.kind for x in sh], dtype=object),
            "a": np.array([x.a for x in sh], dtype=float).reshape(-1, 3),
            "b": np.array([x.b for x in sh], dtype=float).reshape(-1, 3),
            "radius": np.array([x.radius for x in sh], dtype=float),
            "fingertip": np.array([x.fingertip for x in sh], dtype=bool)}


def write_batch(spec: ProblemSpec, model: Kinestatic, batch: BatchResult,
                command: str = "kinegrasp solve") -> str:
    """Assemble the results arrays of ``batch`` and write them to ``spec.output.path`` (atomic).

    ``model`` is ``build_kinestatic(spec)``; ``batch`` may come from :func:`run_batch` or be
    assembled from restarts run elsewhere (a sweep).  Returns the path written.
    """
    if spec.output is None:
        raise ValueError("write_batch needs a problem with an output path")
    keep = spec.output.keep
    sols = solution_arrays(model, batch, keep)
    _natural_gamma(model, make_surface(spec.object), sols)
    hand = model.hand
    write_results(
        spec.output.path,
        problem_yaml=dump_problem(spec),
        urdf_text=hand.urdf_text,
        joint_names=list(hand.joint_names),
        finger_links=[f.link for f in spec.hand.fingers],
        contact_points_local=np.asarray(hand.contact_points_local, dtype=float),
        contact_normals_local=np.asarray(hand.contact_normals_local, dtype=float),
        shapes=_shape_arrays(hand) if hand.shapes else None,
        solutions=sols,
        restarts=restart_arrays(batch),
        status_names=list(STATUS_NAMES),
        seed_entropy=int(spec.solver.seed),
        command=command,
        attrs={"interrupted": bool(batch.interrupted), "workers": int(batch.workers),
               "wall_time": float(batch.wall_time), "restarts_requested": int(spec.solver.restarts),
               **({"pinch_axis_prior": np.asarray(batch.prior, dtype=float)}
                  if batch.prior is not None else {})},
    )
    return spec.output.path


def diagnose(batch: BatchResult) -> Diagnosis:
    """Summarise the constraint groups that stayed violated across restarts."""
    worst: Counter[str] = Counter()
    group_best: dict[str, float] = {}
    best, best_i = float("inf"), -1
    for r in batch.results:
        if r.verification is None:
            worst["crashed"] += 1
            continue
        v = r.verification.violations
        worst[max(v, key=v.get)] += 1
        for k, x in v.items():
            group_best[k] = min(group_best.get(k, float("inf")), x)
        if r.max_violation < best:
            best, best_i = r.max_violation, r.restart
    demands = [r.friction_demand for r in batch.results if r.friction_demand is not None]
    least = float(min(demands)) if demands else None
    return Diagnosis(len(batch.results), best, best_i, dict(worst.most_common()), group_best, least)


class CheckRow(NamedTuple):
    rank: int
    restart: int
    stored_violation: float
    violation: float
    worst_group: str
    ok: bool


def check_results(results: Results, spec: ProblemSpec) -> list[CheckRow]:
    """Re-verify every stored solution from the stored problem (and URDF)."""
    results.require(("palm_pose", "q_touch", "q_grasp", "q_ref", "gamma", "restart",
                     "max_violation"))
    model = build_kinestatic(spec)
    natural = make_surface(spec.object)
    sol = results.solutions
    tol = spec.solver.tolerance
    rows = []
    for k in range(results.n_solutions):
        gam = []
        for c in range(model.n):
            g = np.asarray(sol["gamma"][k, c, : natural.dim], dtype=float)
            if model.gamma_fixed[c] is not None:
                gam.append(model.gamma_fixed[c])
            else:
                gam.append(model.surface.gamma_from_point(natural.points(g)))
        grasp = Grasp(np.asarray(sol["palm_pose"][k]), np.asarray(sol["q_touch"][k]),
                      np.asarray(sol["q_grasp"][k]), np.asarray(sol["q_ref"][k]), tuple(gam))
        v = verify_grasp(model, grasp)
        worst = max(v.violations, key=v.violations.get)
        rows.append(CheckRow(k, int(sol["restart"][k]), float(sol["max_violation"][k]),
                             v.max_violation, worst, bool(v.max_violation <= tol)))
    return rows
