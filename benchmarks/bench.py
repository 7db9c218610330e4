"""kinegrasp throughput benchmark (``make bench``): prints a table and writes JSON.

Per problem, with one worker (in-process, BLAS pinned to one thread):
restarts, fraction verified feasible (a "verified grasp" is a restart whose end point passes
verification; "distinct" counts them once per grasp, as the results file stores them), median / p90 wall time per restart, verified grasps per
CPU-second, median optimizer iterations, time of one NLP evaluation (objective, constraints and
all Jacobians at a point, which is what SLSQP's separate callbacks share through the cache),
median and best objective of the verified grasps (the physical objective, J for joint energy:
speed bought with worse optima shows there); then the same restarts with 2 workers
(wall-clock throughput, pool start included, and scaling factor).

Before every problem's runs a probe times a fixed small-array numpy workload that uses no
kinegrasp code (:func:`machine_step`): the machine's speed drifts by up to 1.4× between hours,
and the probe tells a slow hour from a slower kinegrasp.

``--repeat N`` runs every measurement N times and reports the medians of the timings (the
scaling is the ratio of the median throughputs); the counts and objectives, which do not depend
on timing, come from the first run, and the JSON records whether every run agreed on them and
each run's timings.  (This machine's speed varies by up to 2× from run to run.)

A naive reference runs in the same process for comparison: the same compliant problem with
scipy's finite-difference gradients and naive starts (uniform random joints, random palm pose
near the object, random surface parameters), SLSQP, verified the same way.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import multiprocessing as mp
import os
import platform
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np
from scipy.optimize import Bounds, minimize
from threadpoolctl import threadpool_limits

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))

from kinegrasp_cli.batch import restart_seeds, run_batch, run_restarts
from kinegrasp_cli.config import load_problem, push_loads
from kinegrasp_cli.executor import limit_threads
from kinegrasp_cli.model import build_kinestatic
from kinegrasp_cli.problem import GraspNLP, Stage
from kinegrasp_cli.placement import initial_placement
from kinegrasp_cli.settings import INPUT_RULES
from kinegrasp_cli.solve import grasp_from_y
from kinegrasp_cli.verify import verify_grasp


def cpu_name() -> str:
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def problems(quick: bool):
    import dataclasses

    from helpers import ALLEGRO, allegro_sphere

    out = []
    ex1 = load_problem(REPO / "configs" / "example1.yaml")
    out.append((f"example1 (τl {ex1.hand.torque_lower:g}, shipped)", ex1, 8 if quick else 64))
    ex1b = dataclasses.replace(ex1, hand=dataclasses.replace(ex1.hand, torque_lower=0.005))
    out.append(("example1 (τl 0.005)", ex1b, 8 if quick else 64))
    ex2 = load_problem(REPO / "configs" / "example2.yaml")
    # (64: the shipped file's restarts.  With 32 the two-worker run ends on one long restart
    # while the other worker idles: 1.65× where 64 give 1.9×.)
    out.append((f"example2 (μ {ex2.contacts.friction:g}, shipped)", ex2, 4 if quick else 64))
    if ALLEGRO.exists():
        out.append(("allegro 4 fingers, sphere", allegro_sphere(), 3 if quick else 16))
        # the robust preset (robust: true): margin 0.2, stability, a push of 0.5 f_n
        robust = allegro_sphere()
        robust = dataclasses.replace(
            robust, loads=tuple(push_loads(INPUT_RULES.robust_push, False)),
            contacts=dataclasses.replace(robust.contacts,
                                         friction_margin=INPUT_RULES.robust_friction_margin,
                                         stability_margin=INPUT_RULES.robust_stability_margin))
        out.append(("allegro 4 fingers, sphere, robust", robust, 3 if quick else 16))
    return out


def evaluation_time(model, n: int = 300, stage: Stage | None = None) -> float:
    """Mean seconds of one full NLP evaluation (f, c, all Jacobians) at nearby points.  With
    ``Stage(loads=True)``: the loaded stage's NLP, every loaded state at the unloaded one."""
    place = initial_placement(model, np.random.default_rng(1))
    nlp = GraspNLP(model, place.R0, place.align_axes, stage or Stage())
    y = np.zeros(nlp.layout.size)
    y[:place.y0.size] = place.y0
    for q in nlp.layout.loads.q:
        y[q] = y[nlp.layout.qg]
    z = nlp.z_from_y(y)
    rng = np.random.default_rng(2)
    dz = rng.normal(scale=1e-6, size=(n, z.size))
    t = time.perf_counter()
    for k in range(n):
        nlp.evaluate(z + dz[k])
    return (time.perf_counter() - t) / n


def volumes_evaluation_times(n: int = 200) -> dict[str, dict[str, float]]:
    """Median CPU seconds of one NLP evaluation with Jacobians (one thread) of the compliant
    problem, with and without finger volumes (configs/exampleN.yaml against
    exampleN_volumes.yaml), at points 1e-6 apart around a restart's start point (seed 1's
    placement: shapes deep in the object, the projections' dearest case)."""
    out = {}
    for name in ("example1", "example2"):
        row = {}
        for suffix in ("", "_volumes"):
            model = build_kinestatic(load_problem(REPO / "configs" / f"{name}{suffix}.yaml"))
            place = initial_placement(model, np.random.default_rng(1))
            nlp = GraspNLP(model, place.R0, place.align_axes, Stage())
            z = nlp.z_from_y(place.y0)
            dz = np.random.default_rng(2).normal(scale=1e-6, size=(n, z.size))
            times = []
            for k in range(n):  # (CPU time: a busy machine's preemptions stay out of it)
                t = time.process_time()
                nlp.evaluate(z + dz[k])
                times.append(time.process_time() - t)
            row["volumes" if suffix else "lines"] = float(np.median(times))
        out[name] = row
    return out


def machine_step(n: int = 20000) -> float:
    """CPU seconds of one step of a fixed small-array workload that uses no kinegrasp code (a
    3×3 matrix-vector product, a dot product and a division, as numpy runs them on the tiny
    arrays of an NLP evaluation).  The machine's speed drifts between runs, and with it every
    timing of this benchmark; this probe changes only with the machine (and numpy), so runs
    of different hours or commits can be told apart from changes of kinegrasp's speed."""
    A = np.arange(9.0).reshape(3, 3) / 10.0
    v = np.ones(3)
    t = time.process_time()
    for _ in range(n):
        v = A @ v
        v = v / (1.0 + float(v @ v))
    return (time.process_time() - t) / n


def _evaluation_loop(job) -> float:
    """Seconds for ``n`` NLP evaluations of ``spec`` (model built first, not timed)."""
    spec, n = job
    limit_threads()
    return evaluation_time(build_kinestatic(spec), n) * n


def hardware_scaling(spec, n: int = 2000, rounds: int = 3) -> list[float]:
    """What two cores give this workload without any batch machinery: per round, the time of
    ``n`` NLP evaluations in one process against two processes doing ``n`` each side by side,
    as the ratio of their throughputs (2 on two free cores).  Returns one ratio per round."""
    ctx = mp.get_context("fork")
    out = []
    with ctx.Pool(2) as pool:
        for _ in range(rounds):
            one = pool.apply(_evaluation_loop, ((spec, n),))
            both = pool.map(_evaluation_loop, [(spec, n)] * 2, chunksize=1)
            out.append(2.0 * one / max(both))
    return out


def _g(x) -> str:
    return "-" if x is None else f"{x:.4g}"


def run_one_worker(model, restarts: int, seed: int = 0):
    """The restarts as run_batch runs them (batch.run_restarts on one worker: the later ones
    with the pinch-axis prior that the first learned), in this process, each timed."""
    seeds = restart_seeds(seed, restarts)
    c0 = time.process_time()
    results, _, _ = run_restarts(model.spec, range(restarts), seeds, 1, model=model)
    cpu = time.process_time() - c0
    # (a restart is feasible when kinegrasp's verification passed at its end point)
    objectives = [r.objective for r in results if r.feasible]
    walls = np.array([r.wall_time for r in results])
    iters = np.array([r.iterations or 0 for r in results])  # (None: a crash)
    return len(objectives), cpu, walls, iters, np.array(objectives)


def naive_reference(model, restarts: int, seed: int = 0, max_iter: int = 200):
    """Finite-difference SLSQP on the full problem from naive random starts."""
    rng = np.random.default_rng(seed)
    hand, L = model.hand, model.L
    ok, c0 = 0, time.process_time()
    for k in range(restarts):
        # only for R0 / axes / layout, from a stream of its own: the naive starts below do not
        # change with what kinegrasp's placement draws
        place = initial_placement(model, np.random.default_rng([seed, k]))
        nlp = GraspNLP(model, place.R0, place.align_axes, Stage())
        lay = nlp.layout
        y = np.zeros(lay.size)
        lo, hi = hand.lower, hand.upper
        lo_f = np.where(np.isfinite(lo), lo, -np.pi)
        hi_f = np.where(np.isfinite(hi), hi, np.pi)
        q = rng.uniform(lo_f, hi_f)
        y[lay.qt], y[lay.qg], y[lay.qr] = q, q, q + 0.1 * rng.normal(size=q.size)
        y[lay.trans] = rng.normal(scale=2 * L, size=lay.trans.stop - lay.trans.start)
        y[lay.rot] = rng.uniform(-np.pi, np.pi, size=lay.n_rot)
        for c, g in enumerate(lay.gamma):
            if g.stop > g.start:
                y[g] = model.surface.sample_gammas(rng, 1)[0]
        core = np.arange(lay.n_core)
        z0 = nlp.z_from_y(y)[core]
        blo, bhi = nlp.bounds()

        def full(x, nlp=nlp, core=core, size=lay.size):
            z = np.zeros(size)
            z[core] = x
            # values only, no cache: what a naive code computes
            return nlp._evaluate(nlp.y_from_z(z), False)

        res = minimize(lambda x: full(x).f, np.clip(z0, blo[core], bhi[core]), method="SLSQP",
                       bounds=Bounds(blo[core], bhi[core]),
                       constraints=[{"type": "eq", "fun": lambda x: full(x).ceq},
                                    {"type": "ineq", "fun": lambda x: full(x).cin}],
                       options={"maxiter": max_iter})
        z = np.zeros(lay.size)
        z[core] = res.x
        v = verify_grasp(model, grasp_from_y(nlp, nlp.y_from_z(z)))
        ok += int(v.max_violation <= model.spec.solver.tolerance)
    return ok, time.process_time() - c0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default=str(REPO / "benchmarks" / "out" / "bench.json"))
    ap.add_argument("--quick", action="store_true", help="few restarts (smoke test of the script)")
    ap.add_argument("--naive", type=int, default=16, help="restarts of the naive FD reference")
    ap.add_argument("--only", default="", help="only the problems whose name contains this")
    ap.add_argument("--repeat", type=int, default=1,
                    help="runs of every measurement; timings reported as their medians")
    args = ap.parse_args()
    if args.repeat < 1:
        ap.error(f"--repeat: expected a positive integer, found {args.repeat}")

    info = {"date": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"), "cpu": cpu_name(),
            "cores": os.cpu_count(), "python": platform.python_version(),
            "numpy": np.__version__}
    import pinocchio
    import scipy

    info.update(scipy=scipy.__version__, pinocchio=pinocchio.__version__)
    info["repeat"] = args.repeat
    runs = "" if args.repeat == 1 else f" — timings: medians of {args.repeat} runs"
    print(f"kinegrasp bench — {info['date']} — {info['cpu']} ({info['cores']} cores){runs}")
    probe = problems(True)[0][1]  # example1 as shipped
    hw = hardware_scaling(probe)
    info["two_process_scaling"] = hw
    print(f"hardware: 2 processes evaluating Example 1's NLP side by side run "
          f"{np.median(hw):.2f}× one (rounds: {', '.join(f'{x:.2f}' for x in hw)})")
    rows = []
    header = (f"{'problem':<30} {'restarts':>8} {'feasible':>8} {'med ms':>8} {'p90 ms':>8} "
              f"{'grasps/CPU-s':>12} {'med it':>6} {'eval µs':>8} {'2w grasps/s':>11} {'scale':>6} "
              f"{'distinct':>8} {'med obj':>9} {'best obj':>9}")
    print(header)
    with threadpool_limits(1):
        for name, spec, n in problems(args.quick):
            if args.only not in name:
                continue
            model = build_kinestatic(spec)
            timings, outcomes = [], []
            for _ in range(args.repeat):
                probe_s = machine_step()
                t_eval = evaluation_time(model)
                ok, cpu, walls, iters, objectives = run_one_worker(model, n)
                t0 = time.perf_counter()
                b2 = run_batch(spec, restarts=n, workers=2, seed=0)
                wall2 = time.perf_counter() - t0
                ok2 = sum(r.feasible for r in b2.results)
                timings.append({"machine_step_s": probe_s, "evaluation_s": t_eval, "cpu_s": cpu,
                                "grasps_per_cpu_s": ok / cpu if cpu > 0 else 0.0,
                                "median_wall_s": float(np.median(walls)),
                                "p90_wall_s": float(np.percentile(walls, 90)),
                                "two_workers_wall_s": wall2,
                                "two_workers_grasps_per_s": ok2 / wall2})
                outcomes.append((ok, ok2, len(b2.ranked), iters.tolist(), objectives.tolist()))
            ok, ok2, distinct, iters, objectives = outcomes[0]
            med = {k: float(np.median([t[k] for t in timings])) for k in timings[0]}
            rate1, rate2 = med["grasps_per_cpu_s"], med["two_workers_grasps_per_s"]
            t_eval = med["evaluation_s"]
            row = {"problem": name, "restarts": n, "feasible": ok, "feasible_fraction": ok / n,
                   "machine_step_s": med["machine_step_s"],
                   "median_wall_s": med["median_wall_s"], "p90_wall_s": med["p90_wall_s"],
                   "cpu_s": med["cpu_s"], "grasps_per_cpu_s": rate1,
                   "median_iterations": float(np.median(iters)), "evaluation_s": t_eval,
                   "median_objective": float(np.median(objectives)) if ok else None,
                   "best_objective": float(np.min(objectives)) if ok else None,
                   "two_workers_wall_s": med["two_workers_wall_s"],
                   "two_workers_feasible": ok2, "distinct_grasps": distinct,
                   "two_workers_grasps_per_s": rate2,
                   "scaling": rate2 / rate1 if rate1 > 0 else None,
                   "runs_agree": all(o == outcomes[0] for o in outcomes), "runs": timings}
            if spec.loads:  # the loaded stage's NLP: every load's equilibrium as variables
                row["loaded_evaluation_s"] = evaluation_time(model, stage=Stage(loads=True))
                nlp = GraspNLP(model, np.eye(3), np.eye(3)[[0] * model.n], Stage(loads=True))
                row["loaded_nlp"] = {"variables": nlp.layout.size, "eq": nlp.n_eq,
                                     "ineq": nlp.n_in}
                print(f"  ({name}: loaded stage NLP {nlp.layout.size} variables, {nlp.n_eq} eq, "
                      f"{nlp.n_in} ineq rows, {1e6 * row['loaded_evaluation_s']:.0f} µs per "
                      f"evaluation)")
            rows.append(row)
            scale = f"{row['scaling']:.2f}" if row["scaling"] else "-"
            if args.repeat > 1:
                spread = [t["grasps_per_cpu_s"] for t in timings]
                agree = "" if row["runs_agree"] else "; the runs' counts or objectives DIFFER"
                print(f"  ({name}: grasps/CPU-s {min(spread):.2f}–{max(spread):.2f} over "
                      f"{args.repeat} runs{agree})")
            print(f"{name:<30} {n:>8} {ok / n:>8.0%} {1e3 * row['median_wall_s']:>8.0f} "
                  f"{1e3 * row['p90_wall_s']:>8.0f} {rate1:>12.2f} {row['median_iterations']:>6.0f} "
                  f"{1e6 * t_eval:>8.0f} {rate2:>11.2f} {scale:>6} {distinct:>8} "
                  f"{_g(row['median_objective']):>9} {_g(row['best_objective']):>9}", flush=True)
        naive = {}
        if args.naive > 0 and not args.only:
            spec = problems(True)[1][1]  # example1, τl 0.005
            model = build_kinestatic(spec)
            naive_runs = [naive_reference(model, args.naive) for _ in range(args.repeat)]
            ok = naive_runs[0][0]
            cpu = float(np.median([c for _, c in naive_runs]))
            fast = next(r for r in rows if r["problem"].startswith("example1 (τl 0.005"))
            naive = {"problem": "example1 (τl 0.005)", "restarts": args.naive, "feasible": ok,
                     "cpu_s": cpu, "grasps_per_cpu_s": ok / cpu,
                     "runs_agree": all(o == ok for o, _ in naive_runs),
                     "runs_cpu_s": [c for _, c in naive_runs],
                     "speedup": (fast["grasps_per_cpu_s"] / (ok / cpu)) if ok else None,
                     # none found: as if the next restart had found one, a lower bound
                     "speedup_lower_bound": fast["grasps_per_cpu_s"] * cpu / max(ok, 1)}
            sp = (f"{naive['speedup']:.0f}×" if ok else
                  f"more than {naive['speedup_lower_bound']:.0f}× (naive found none)")
            print(f"naive FD SLSQP reference (example1 τl 0.005): {ok}/{args.naive} feasible in "
                  f"{cpu:.1f} CPU-s = {ok / cpu:.3f} grasps/CPU-s; kinegrasp speed-up {sp}")
    with threadpool_limits(1):
        volumes = volumes_evaluation_times(50 if args.quick else 200)
    for name, row in volumes.items():
        print(f"one NLP evaluation with Jacobians, {name}: {1e3 * row['lines']:.2f} ms (lines), "
              f"{1e3 * row['volumes']:.2f} ms ({name}_volumes.yaml; median, one thread)")
    steps = [t["machine_step_s"] for r in rows for t in r["runs"]]
    info["machine_step_s"] = float(np.median(steps))
    print(f"machine speed probe (a fixed 3×3 numpy step, no kinegrasp code; slower hours read "
          f"higher): {1e6 * np.median(steps):.2f} µs, range {1e6 * min(steps):.2f}–"
          f"{1e6 * max(steps):.2f} over the run's {len(steps)} probes")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps({"machine": info, "problems": rows, "naive": naive,
                                          "volumes_evaluation_s": volumes}, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
