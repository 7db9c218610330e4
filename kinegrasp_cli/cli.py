"""The ``kinegrasp`` command line (typer).  No math here: every command is a thin call.

Exit codes: 0 ran, 1 a bug or not implemented, 2 bad input (one ``error: ...`` line per
problem on stderr, no traceback unless ``--debug``), 130 interrupted.
"""

from __future__ import annotations

import contextlib
import dataclasses
import sys
import traceback
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import numpy as np
import typer

from . import __version__
from .config import expand_sweep, load_problem, load_sweep, parse_problem_text
from .errors import KinegraspError
from .specs import ProblemSpec

if TYPE_CHECKING:
    from .model import Checked
    from .store import Results

app = typer.Typer(
    name="kinegrasp",
    help="Batch synthesis of feasible and prehensile precision grasps "
         "(kinestatic formulation, Rosales et al., ICRA 2012).",
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)


# --------------------------------------------------------------------------------------------
# Error reporting


def _debug(ctx: typer.Context) -> bool:
    root = ctx.find_root()
    return bool(isinstance(root.obj, dict) and root.obj.get("debug"))


def report(exc: KinegraspError) -> None:
    """Print one ``error: ...`` line per problem on stderr."""
    for line in exc.problems:
        typer.echo(f"error: {line}", err=True)


@contextlib.contextmanager
def _reporting(ctx: typer.Context) -> Iterator[None]:
    """Turn user errors into exit 2 (traceback only with --debug), Ctrl-C into exit 130."""
    try:
        yield
    except KinegraspError as exc:
        report(exc)
        if _debug(ctx):
            traceback.print_exc(file=sys.stderr)
        raise typer.Exit(2) from None
    except NotImplementedError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(1) from None
    except KeyboardInterrupt:
        typer.echo("interrupted", err=True)
        raise typer.Exit(130) from None


def _version(value: bool) -> None:
    if value:
        typer.echo(f"kinegrasp {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    ctx: typer.Context,
    version: Annotated[bool, typer.Option("--version", callback=_version, is_eager=True,
                                          help="Print the version and exit.")] = False,
    debug: Annotated[bool, typer.Option("--debug",
                                        help="Show tracebacks for reported errors.")] = False,
) -> None:
    ctx.obj = {"debug": debug}


# --------------------------------------------------------------------------------------------
# Shared input handling


def prepare(spec: ProblemSpec) -> Checked:
    """Build the hand and the surface, resolve the per-joint values and check the scales: what
    ``validate`` checks (:func:`kinegrasp_cli.model.check_problem`; raises on bad input)."""
    from .model import check_problem  # Pinocchio is slow to import: only when needed

    return check_problem(spec)


def _fmt_vec(v: Sequence[float]) -> str:
    return "[" + ", ".join(f"{x:.6g}" for x in v) + "]"


def summary(p: Checked) -> str:
    """The text ``kinegrasp validate`` prints."""
    from .model import problem_dimensions

    spec, hand = p.spec, p.hand
    c = spec.contacts
    lines = [
        f"problem      {spec.name}" + (f"  ({spec.source})" if spec.source else ""),
        f"hand         {spec.hand.urdf}",
        f"palm         {spec.hand.palm_link}",
        f"joints ({hand.m} independent):",
        (f"  {'#':>3}  {'name':<24} {'lower':>8} {'upper':>8}  {'K_q':>10}  "
         f"{'|τ| lower':>10} {'|τ| upper':>10}"),
        (f"  {'':>3}  {'':<24} {'[deg]':>8} {'[deg]':>8}  {'[N·m/rad]':>10}  "
         f"{'[N·m]':>10} {'[N·m]':>10}"),
    ]
    for j, name in enumerate(hand.joint_names):
        # (a prismatic joint's values are in mm, N/m and N, as its row says)
        scale, note = (1e3, "  (prismatic: mm, N/m, N)") if hand.prismatic[j] else (np.degrees(1.0), "")
        lines.append(
            f"  {j:>3}  {name:<24} {scale * hand.lower[j]:>8.2f} "
            f"{scale * hand.upper[j]:>8.2f}  {p.arrays.stiffness[j]:>10.4g}  "
            f"{p.arrays.torque_lower[j]:>10.4g} {p.arrays.torque_upper[j]:>10.4g}{note}"
        )
    lines.append(f"fingers ({spec.n_fingers}):")
    for i, f in enumerate(spec.hand.fingers):
        joints = ", ".join(hand.joint_names[j] for j in hand.finger_joints[i])
        where = (f"contact sphere centre {_fmt_vec(f.contact_point)} m, radius "
                 f"{f.contact_radius:g} m" if f.contact_radius > 0
                 else f"contact point {_fmt_vec(f.contact_point)} m")
        lines.append(f"  {f.name:<10} link {f.link:<16} {where}, pad normal "
                     f"{_fmt_vec(f.contact_normal)}; joints: {joints}")
    geo = spec.hand.geometry
    if geo is None:
        lines.append("geometry     none (the paper's line model: no finger volumes)")
    else:
        lines.append(f"geometry     margin {geo.margin * 1e3:g} mm; shapes per link (link frame, mm):")
        for link in hand.shape_links:
            mine = [sh for sh in hand.shapes if sh.link == link]
            if not mine:
                lines.append(f"  {link:<20} none")
            for sh in mine:
                where = (f"centre {_fmt_vec(np.round(1e3 * sh.a, 3) + 0.0)}" if sh.kind == "sphere"
                         else f"a {_fmt_vec(np.round(1e3 * sh.a, 3) + 0.0)} b {_fmt_vec(np.round(1e3 * sh.b, 3) + 0.0)}")
                lines.append(f"  {link:<20} {sh.kind} {where} radius {sh.radius * 1e3:g}"
                             f" ({sh.source}{', fingertip' if sh.fingertip else ''})")
    o = spec.object
    shape = f"semi-axes {_fmt_vec(o.semi_axes)} m"
    if o.type in ("superquadric", "cylinder"):
        shape += f", exponents {_fmt_vec(o.exponents)}"
    lines.append(f"object       {o.type}, {shape}")
    contact = f"{c.model}, μ = {c.friction:g}"
    if c.model == "SF":
        contact += f", ν = {c.torsional_friction:g}"
    contact += (f", springs {_fmt_vec(c.stiffness)}, normal alignment "
                f"{'on' if c.normal_alignment else 'off'}")
    lines.append(f"contacts     {contact}")
    robust = []
    if c.friction_margin > 0:
        robust.append(f"friction margin {c.friction_margin:g} (cones of "
                      f"{(1 - c.friction_margin) * c.friction:g})")
    if c.stability_margin is not None:
        robust.append(f"grasp stiffness > {c.stability_margin:g} (natural units)")
    if spec.loads:
        relative = sum(1 for ld in spec.loads if ld.relative)
        robust.append(f"{len(spec.loads)} loads to carry"
                      + (f" ({relative} in units of the grasp's mean normal force)"
                         if relative else ""))
    if robust:
        lines.append(f"robustness   {', '.join(robust)}")
    if c.regions is not None:
        for f, r in zip(spec.hand.fingers, c.regions):
            if r is None:
                where = "whole surface"
            elif r.point is not None:
                where = f"fixed point γ = {_fmt_vec(r.point)}"
            else:
                where = "γ in " + ", ".join(f"[{lo:g}, {hi:g}]" for lo, hi in r.gamma_bounds)
            lines.append(f"  region {f.name}: {where}")
    s = spec.solver
    lines.append(f"objective    {spec.objective}")
    lines.append(f"solver       {s.method}, {s.restarts} restarts, seed {s.seed}, "
                 f"workers {s.workers or 'all cores'}, max_iter {s.max_iter}, "
                 f"tolerance {s.tolerance:g}, time limit {s.time_limit:g} s")
    if spec.output is not None:
        lines.append(f"output       {spec.output.path} (keep {spec.output.keep})")
    d = problem_dimensions(spec, hand.m, p.surface.dim)
    lines.append(
        f"dimensions   n_v = {d.n_v} (D_pose {d.D} + 3m {3 * d.m} + Σa_c {sum(d.a)}), "
        f"n_e = {d.n_e} (Σ(D − b_c) {sum(d.D - b for b in d.b)} + D {d.D} + m {d.m}), "
        f"n_s = {d.n_s}"
    )
    return "\n".join(lines)


def _load(problem: Path, restarts: int | None = None, workers: int | None = None,
          seed: int | None = None, output: Path | None = None) -> ProblemSpec:
    """Load a problem file and apply the command-line overrides."""
    spec = load_problem(problem)
    solver = spec.solver
    changes: dict[str, Any] = {}
    if restarts is not None:
        changes["restarts"] = restarts
    if workers is not None:
        changes["workers"] = workers
    if seed is not None:
        changes["seed"] = seed
    if changes:
        spec = dataclasses.replace(spec, solver=dataclasses.replace(solver, **changes))
    if output is not None:
        from .specs import OutputSpec

        keep = spec.output.keep if spec.output is not None else OutputSpec("").keep
        spec = dataclasses.replace(spec, output=OutputSpec(path=str(output.resolve()), keep=keep))
    return spec


# --------------------------------------------------------------------------------------------
# Command bodies (replace these to implement the commands)


def run_solve(prepared: Checked, *, command: str, quiet: bool) -> str | None:
    """Solve, print the ranked table; returns the results file written (None without one)."""
    from .jobs import solve_problem

    spec = prepared.spec
    total = spec.solver.restarts
    feasible = 0
    show_bar = not quiet and sys.stderr.isatty()
    with contextlib.ExitStack() as stack:
        bar = None
        if show_bar:
            bar = stack.enter_context(typer.progressbar(
                length=total, label=f"{spec.name}: {total} restarts", file=sys.stderr,
                show_pos=True, show_eta=True, item_show_func=lambda _: f"{feasible} feasible"))

        def progress(r) -> None:
            nonlocal feasible
            feasible += int(r.feasible)
            if bar is not None:
                bar.update(1, r)

        outcome = solve_problem(spec, command=command, progress=progress)
    typer.echo(format_solve_summary(outcome))
    if outcome.batch.interrupted:
        raise KeyboardInterrupt
    return outcome.path


def format_solve_summary(outcome, top: int = 10) -> str:
    """The ranked table and the run's figures (or the infeasibility diagnosis)."""
    batch, model = outcome.batch, outcome.model
    rs = batch.results
    by_index = {r.restart: r for r in rs}
    n_ok = len(batch.ranked)  # distinct grasps
    n_feasible = sum(1 for r in rs if r.feasible)
    times = np.array([r.wall_time for r in rs]) if rs else np.zeros(1)
    statuses = ", ".join(f"{name} {sum(1 for r in rs if r.status.name.lower() == name)}"
                         for name in sorted({r.status.name.lower() for r in rs}))
    lines = [
        f"{model.spec.name}: {len(rs)} restarts ({batch.workers} worker"
        f"{'s' if batch.workers != 1 else ''}, {batch.wall_time:.1f} s), "
        f"{n_feasible} verified feasible ({100.0 * n_feasible / max(len(rs), 1):.0f}%) = "
        f"{n_ok} distinct grasps, median "
        f"{1e3 * float(np.median(times)):.0f} ms per restart",
        f"solver statuses: {statuses}",
    ]
    if batch.prior is not None:
        from .settings import DEFAULT_SETTINGS

        k = DEFAULT_SETTINGS.prior_restarts
        lines.append("pinch axes (x, y, z) drawn with weights "
                     + " / ".join(f"{w:.2f}" for w in batch.prior)
                     + f" from restart {k} on (learned from the first {k})")
    if batch.interrupted:
        lines.append("interrupted: the results cover the restarts that finished")
    if n_ok:
        lines.append("friction: the largest share of the stated μ a contact uses; stability: "
                     "the grasp stiffness's smallest eigenvalue (natural units, > 0 stable)")
        unit = "N·m/rad" if model.spec.objective == "stiffness_match" else "J"
        prismatic = model.hand.prismatic[model.loaded]  # their |τ| are forces [N]
        tu = "N" if prismatic.all() else "N·m, N" if prismatic.any() else "N·m"
        label = f"objective [{unit}]"
        wo = max(16, len(label))  # (the stiffness match's unit is wider than the energy's)
        wt = max(12, len(tu) + 9)
        header = (f"{'rank':>4} {'restart':>7} {label:>{wo}} {'max viol':>9} "
                  f"{'min|τ| [' + tu + ']':>{wt}} {'max|τ| [' + tu + ']':>{wt}} "
                  f"{'friction':>8} {'stability':>9}  contact normal forces [N]")
        lines += ["", header]
        for k, i in enumerate(batch.ranked[:top]):
            r = by_index[i]
            tau = np.abs(r.verification.joint_torques[model.loaded])
            fn = " ".join(f"{f:.3g}" for f in r.verification.contact_forces_local[:, 0])
            used = float(np.max(r.verification.friction_usage))
            st = r.verification.stability
            st = "-" if st is None else f"{st:.3g}"
            lines.append(f"{k:>4} {i:>7} {r.objective:>{wo}.6g} {r.max_violation:>9.1e} "
                         f"{tau.min():>{wt}.4g} {tau.max():>{wt}.4g} {used:>8.3f} {st:>9}  {fn}")
        if n_ok > top:
            lines.append(f"... {n_ok - top} more")
    elif outcome.diagnosis is not None:
        d = outcome.diagnosis
        lines += ["", f"no feasible grasp found in {d.restarts} restarts.",
                  f"best max_violation {d.best_violation:.3g} (restart {d.best_restart}).",
                  "constraint groups still violated (restarts in which each was the worst): "
                  + ", ".join(f"{k} {v}" for k, v in d.worst_groups.items()),
                  "smallest violation reached per group: "
                  + ", ".join(f"{k} {v:.2g}" for k, v in sorted(d.group_best.items(),
                                                                   key=lambda kv: -kv[1]))]
        if d.least_demand is not None:
            # the cone the grasps must meet: μ, or μ shrunk by the friction margin
            mu = (f"{model.mu:g}" if model.mu == model.mu_stated else
                  f"{model.mu:g}, μ {model.mu_stated:g} less the friction margin")
            cap = d.demand_ceiling(model.mu)
            if cap is not None:  # a lower bound only
                lines.append(f"least friction any restart's squeezing contacts needed: more "
                             f"than {cap:g} (μ = {mu}; every squeeze that balanced did so "
                             f"only at the friction {cap:g} it allows) — friction is what is "
                             f"missing for the contact geometries reached")
            else:
                lines.append(f"least friction any restart's squeezing contacts needed: "
                             f"{d.least_demand:.3g} (μ = {mu})"
                             + (" — friction is what is missing" if d.least_demand > model.mu
                                else ""))
    if outcome.path:
        lines.append(f"results: {outcome.path}")
    return "\n".join(lines)


def run_check(results: Results, spec: ProblemSpec) -> None:
    from .jobs import check_results

    rows = check_results(results, spec)
    tol = spec.solver.tolerance
    if not rows:
        typer.echo(f"{results.path}: no stored solutions to check")
        return
    typer.echo(f"{'rank':>4} {'restart':>7} {'stored viol':>11} {'recomputed':>10}  worst group")
    for r in rows:
        flag = "ok" if r.ok else "FAILS"
        typer.echo(f"{r.rank:>4} {r.restart:>7} {r.stored_violation:>11.2e} {r.violation:>10.2e}  "
                   f"{r.worst_group} {flag}")
    bad = [r for r in rows if not r.ok]
    typer.echo(f"{len(rows) - len(bad)}/{len(rows)} stored solutions verified (tolerance {tol:g})")
    if bad:
        raise typer.Exit(1)


def run_show(results: Results, spec: ProblemSpec, *, rank: int, count: int | None,
             figure: Path | None, html: Path | None, simulated: bool = False) -> None:
    from .plot import draw_results, replays_from_simulation, write_html
    from .store import read_simulation

    stored = read_simulation(results.path)
    replays = None if stored is None else replays_from_simulation(*stored, spec.object.size)
    if simulated:
        if replays is None:
            raise KinegraspError(f"--simulated: expected a results file with a /simulation "
                                 f"group (kinegrasp simulate {results.path}), got none")
        missing = [r for r in ([rank] if count is None else range(min(count, results.n_solutions)))
                   if r not in replays or replays[r].settled_forces is None]
        if missing:
            raise KinegraspError(f"--simulated: expected settled forces of rank "
                                 f"{', '.join(map(str, missing))} in /simulation, got none "
                                 f"(replayed: {', '.join(map(str, sorted(replays))) or 'none'})")
    if figure is not None:
        draw_results(results, spec, figure, rank=rank, count=count, replays=replays,
                     simulated=simulated)
        typer.echo(f"figure: {figure}")
    if html is not None:
        write_html(results, spec, html, rank=rank, replays=replays, simulated=simulated)
        typer.echo(f"interactive figure: {html}")


def run_show_index(index_path: Path, *, figure: Path) -> None:
    from .plot import plot_sweep
    from .store import read_index

    plot_sweep(read_index(index_path), figure)
    typer.echo(f"figure: {figure}")


def run_sweep(sweep: Any, points: list, *, workers: int | None, scheduler: str | None,
              resume: bool, quiet: bool = False) -> None:
    from .sweep import format_sweep_summary
    from .sweep import run_sweep as sweep_points

    show_bar = not quiet and sys.stderr.isatty()
    done_points = 0
    with contextlib.ExitStack() as stack:
        bar = None

        def on_start(n_points: int, skipped: int, n_restarts: int) -> None:
            nonlocal bar
            if skipped:
                typer.echo(f"resuming: {skipped}/{n_points} points already done, "
                           f"{n_points - skipped} to run", err=True)
            if show_bar and n_restarts:
                bar = stack.enter_context(typer.progressbar(
                    length=n_restarts, file=sys.stderr, show_pos=True, show_eta=True,
                    label=f"{sweep.name}: {n_points - skipped} points",
                    item_show_func=lambda _: f"{done_points}/{n_points - skipped} points done"))

        def progress(point: int, result) -> None:
            if bar is not None:
                bar.update(1, result)

        def on_point(point: int, row) -> None:
            nonlocal done_points
            done_points += 1

        outcome = sweep_points(sweep, points, workers=workers, scheduler=scheduler,
                               resume=resume, command=_command_line(), progress=progress,
                               on_start=on_start, on_point=on_point)
    typer.echo(format_sweep_summary(outcome, sweep))
    if outcome.interrupted:
        raise KeyboardInterrupt


def _simulate_module():
    """kinegrasp_cli.simulate, or a one-line error when the optional mujoco is missing."""
    try:
        from . import simulate
    except ImportError as exc:
        if exc.name != "mujoco":
            raise
        raise KinegraspError("simulate: expected mujoco to be installed, got none "
                             "(pip install 'kinegrasp_cli[sim]')") from None
    return simulate


def run_simulate(path: Path, *, output: Path | None, grasps: int | None, push: float,
                 gravity: bool, friction_scale: float, command: str = "reference",
                 keep_held: bool = False, quiet: bool = False, fastened: bool = False) -> None:
    """Replay the stored grasps of ``path`` in MuJoCo, print the table, write /simulation
    into ``output`` (``path`` itself when None), atomically."""
    sim_mod = _simulate_module()
    from .store import check_writable, read_results, write_simulation

    res = read_results(path)
    spec = stored_problem(res)
    target = path if output is None else output
    check_writable(target)
    params = sim_mod.ReplayParams(push=push, gravity=gravity, friction_scale=friction_scale,
                                  command=command)
    n = res.n_solutions if grasps is None else min(grasps, res.n_solutions)
    with contextlib.ExitStack() as stack:
        bar = None
        if not quiet and sys.stderr.isatty() and n:
            bar = stack.enter_context(typer.progressbar(
                length=n, label=f"{spec.name}: replaying {n} grasps", file=sys.stderr,
                show_pos=True, show_eta=True))
        sim = sim_mod.simulate_results(res, spec, grasps=grasps, params=params,
                                       settings=sim_mod.ReplaySettings(rolling_tips=not fastened),
                                       progress=None if bar is None else lambda r: bar.update(1))
    typer.echo(sim_mod.format_simulation(sim, spec.name))
    columns = sim.arrays()
    keep = None
    if keep_held:
        keep = [g.rank for g in sim.grasps if g.held]
        columns = {k: (v[[g.held for g in sim.grasps]] if k not in ("push_directions",
                                                                    "gravity_directions") else v)
                   for k, v in columns.items()}
        typer.echo(f"--keep-held: keeping {len(keep)} of {res.n_solutions} stored solutions")
    write_simulation(path, target, columns, sim.params, keep_rows=keep)
    typer.echo(f"simulation: {target}")


def stored_problem(results: Results) -> ProblemSpec:
    """The problem a results file was solved from, with the stored URDF text."""
    spec = parse_problem_text(results.problem_yaml, f"{results.path}:/problem/yaml",
                              Path(results.path).resolve().parent, check_files=False)
    hand = dataclasses.replace(spec.hand, urdf_text=results.urdf_text)
    return dataclasses.replace(spec, hand=hand)


def _command_line() -> str:
    return " ".join(["kinegrasp", *sys.argv[1:]])


# --------------------------------------------------------------------------------------------
# Commands


ProblemArg = Annotated[Path, typer.Argument(help="Problem file (YAML).", show_default=False)]
ResultsArg = Annotated[Path, typer.Argument(help="Results file (HDF5).", show_default=False)]
WorkersOpt = Annotated[int | None, typer.Option("--workers", min=0,
                                                help="Worker processes, 0 = all cores.")]


@app.command()
def validate(ctx: typer.Context, problem: ProblemArg) -> None:
    """Check a problem file and its URDF without solving; print a summary."""
    with _reporting(ctx):
        prepared = prepare(load_problem(problem))
        typer.echo(summary(prepared))
        typer.echo("ok")


@app.command()
def solve(
    ctx: typer.Context,
    problem: ProblemArg,
    output: Annotated[Path | None, typer.Option(
        "-o", "--output", help="Results file (default: output.path).")] = None,
    restarts: Annotated[int | None, typer.Option(
        "--restarts", min=1, help="Number of restarts (default: solver.restarts).")] = None,
    workers: WorkersOpt = None,
    seed: Annotated[int | None, typer.Option("--seed", min=0, help="Root random seed.")] = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar.")] = False,
    simulate: Annotated[bool, typer.Option(
        "--simulate", help="Then replay the stored grasps in MuJoCo (kinegrasp simulate).")] = False,
    keep_held: Annotated[bool, typer.Option(
        "--keep-held", help="With --simulate: keep only the grasps the replay holds.")] = False,
) -> None:
    """Synthesize grasps: run the restarts, rank them, write the results file."""
    with _reporting(ctx):
        if keep_held and not simulate:
            raise KinegraspError("--keep-held: expected it with --simulate, got it alone")
        spec = _load(problem, restarts, workers, seed, output)
        if simulate:
            if spec.output is None:
                raise KinegraspError("--simulate: expected a results file to replay (-o or "
                                     "output.path), got none")
            _simulate_module()  # before the solve, not after it
        prepared = prepare(spec)
        path = run_solve(prepared, command=_command_line(), quiet=quiet)
        if simulate and path is not None:
            run_simulate(Path(path), output=None, grasps=None, push=0.5, gravity=False,
                         friction_scale=1.0, keep_held=keep_held, quiet=quiet)


@app.command()
def check(ctx: typer.Context, results: ResultsArg) -> None:
    """Re-verify every stored solution from the stored problem."""
    with _reporting(ctx):
        from .store import read_results

        res = read_results(results)
        run_check(res, stored_problem(res))


@app.command()
def simulate(
    ctx: typer.Context,
    results: ResultsArg,
    grasps: Annotated[int | None, typer.Option(
        "--grasps", min=1, help="Replay the K best stored grasps (default: all).")] = None,
    push: Annotated[float, typer.Option(
        "--push", help="Push magnitude, × the grasp's mean stored normal force.")] = 0.5,
    gravity: Annotated[bool, typer.Option(
        "--gravity", help="Also load the object with its weight in 6 directions.")] = False,
    friction_scale: Annotated[float, typer.Option(
        "--friction-scale", help="Replay friction over the problem's.")] = 1.0,
    command: Annotated[str, typer.Option(
        "--command", help="Servo targets: reference (q^r), or the controls that must fail: "
                          "touch (q^t), mirrored (2 q^g − q^r).")] = "reference",
    output: Annotated[Path | None, typer.Option(
        "-o", "--output", help="Write here (default: add /simulation to RESULTS itself).")] = None,
    fastened: Annotated[bool, typer.Option(
        "--fastened-tips", help="A contact sphere replayed as a small tip fixed where it "
                                "touched, not as the rolling fingertip sphere.")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar.")] = False,
) -> None:
    """Replay stored grasps in MuJoCo (servos to q^r, spring fingertips, free object), push
    the object, and record whether each grasp holds (a /simulation group)."""
    with _reporting(ctx):
        run_simulate(results, output=output, grasps=grasps, push=push, gravity=gravity,
                     friction_scale=friction_scale, command=command, quiet=quiet,
                     fastened=fastened)


@app.command()
def show(
    ctx: typer.Context,
    results: ResultsArg,
    figure: Annotated[Path | None, typer.Option(
        "-o", "--output", help="Figure file (.png, .pdf, .svg, .jpg).",
        show_default=False)] = None,
    rank: Annotated[int, typer.Option("--rank", min=0,
                                      help="Which solution (0 = best).")] = 0,
    count: Annotated[int | None, typer.Option(
        "--all", min=1, help="Draw the N best solutions side by side.")] = None,
    html: Annotated[Path | None, typer.Option(
        "--html", help="Write an interactive HTML figure (with or without -o).")] = None,
    simulated: Annotated[bool, typer.Option(
        "--simulated", help="Also draw the MuJoCo replay's settled forces "
        "(needs a /simulation group: kinegrasp simulate).")] = False,
) -> None:
    """Draw the object, the hand in its three configurations, forces and friction cones.

    Given a sweep index file instead, draw the feasible fraction, best objective and mean
    contact force over the grid."""
    with _reporting(ctx):
        if figure is None and html is None:
            raise KinegraspError("-o/--html: expected a figure file (-o FIG.png), an HTML "
                                 "file (--html FIG.html) or both, got neither")
        if figure is not None and figure.suffix.lower() not in (
                ".png", ".pdf", ".svg", ".jpg", ".jpeg"):
            raise KinegraspError(f"-o: expected a figure file ending in .png, .pdf, .svg or "
                                 f".jpg, got '{figure}'")
        if html is not None and html.suffix.lower() not in (".html", ".htm"):
            raise KinegraspError(f"--html: expected a file ending in .html, got '{html}'")
        from .store import file_kind, read_results

        if file_kind(results) == "sweep-index":
            given = [name for name, used in (("--rank", rank != 0), ("--all", count is not None),
                                             ("--html", html is not None),
                                             ("--simulated", simulated)) if used]
            if given:
                raise KinegraspError(f"{', '.join(given)}: expected only with a results file, "
                                     f"got a sweep index ({results})")
            if figure is None:
                raise KinegraspError("-o: expected a figure file for a sweep index, got none")
            run_show_index(results, figure=figure)
            return

        res = read_results(results)
        spec = stored_problem(res)
        n = res.n_solutions
        if n == 0:
            raise KinegraspError(f"{results}: expected at least one stored solution to show, "
                                 "got none (the solve found no verified grasp)")
        if rank >= n:
            raise KinegraspError(f"--rank: expected a rank in 0..{n - 1} ({n} stored "
                                 f"solutions), got {rank}")
        run_show(res, spec, rank=rank, count=count, figure=figure, html=html,
                 simulated=simulated)


@app.command()
def sweep(
    ctx: typer.Context,
    sweep_file: Annotated[Path, typer.Argument(metavar="SWEEP", help="Sweep file (YAML).",
                                               show_default=False)],
    output: Annotated[Path | None, typer.Option(
        "-o", "--output", help="Output directory (default: the sweep's).")] = None,
    workers: WorkersOpt = None,
    scheduler: Annotated[str | None, typer.Option(
        "--scheduler", help="Dask scheduler address (default: local processes).")] = None,
    resume: Annotated[bool, typer.Option("--resume",
                                         help="Skip points already written.")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar.")] = False,
) -> None:
    """Solve every point of a parameter grid (one results file per point + index.h5)."""
    with _reporting(ctx):
        spec = load_sweep(sweep_file)
        if output is not None:
            spec = dataclasses.replace(spec, output=str(output.resolve()))
        points = expand_sweep(spec)
        run_sweep(spec, points, workers=workers, scheduler=scheduler, resume=resume,
                  quiet=quiet)


# --------------------------------------------------------------------------------------------


def main(argv: Sequence[str] | None = None) -> None:
    """Console-script entry point: ``kinegrasp``."""
    try:
        app(args=None if argv is None else list(argv), prog_name="kinegrasp")
    except KinegraspError as exc:  # raised outside a command body (should not happen)
        report(exc)
        if "--debug" in (sys.argv if argv is None else argv):
            raise
        sys.exit(2)
    except KeyboardInterrupt:
        typer.echo("interrupted", err=True)
        sys.exit(130)
