"""Re-verify a results file's stored grasps with finger volumes (docs/volumes.md).

    python benchmarks/volumes_recheck.py RESULTS.h5 VOLUMES_PROBLEM.yaml

Takes the stored grasps (solved with any model, e.g. the paper's line model) and verifies each
against VOLUMES_PROBLEM (the same problem with hand.geometry): prints, per grasp, the clearance
violations [mm] and whether it still verifies, and the counts.
"""

from __future__ import annotations

import sys

import numpy as np

from kinegrasp_cli.config import load_problem
from kinegrasp_cli.model import build_kinestatic
from kinegrasp_cli.shapes import make_surface
from kinegrasp_cli.store import read_results
from kinegrasp_cli.verify import Grasp, verify_grasp


def main(results_path: str, problem_path: str) -> int:
    results = read_results(results_path)
    spec = load_problem(problem_path)
    model = build_kinestatic(spec)
    natural = make_surface(spec.object)
    sol = results.solutions
    tol = spec.solver.tolerance
    n = results.n_solutions
    bad = ok = 0
    for k in range(n):
        gam = [model.surface.gamma_from_point(natural.points(
            np.asarray(sol["gamma"][k, c, :natural.dim], dtype=float))) for c in range(model.n)]
        g = Grasp(np.asarray(sol["palm_pose"][k]), np.asarray(sol["q_touch"][k]),
                  np.asarray(sol["q_grasp"][k]), np.asarray(sol["q_ref"][k]), tuple(gam))
        v = verify_grasp(model, g)
        co = v.violations["clearance_object"] * model.L * 1e3
        cf = v.violations["clearance_fingers"] * model.L * 1e3
        clash = max(v.violations["clearance_object"], v.violations["clearance_fingers"]) > tol
        bad += clash
        ok += v.max_violation <= tol
        print(f"grasp {k}: object {co:.3f} mm, fingers {cf:.3f} mm past the clearance; "
              f"{'clash' if clash else 'clear'}")
    print(f"{n} stored grasps: {bad} violate clearance, {ok} verify with volumes")
    return 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:3]))
