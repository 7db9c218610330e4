"""Fingerprint of every restart's outcome, for refactors that must not change behaviour.

    python benchmarks/fingerprint.py            # Example 1 (64), Example 2 (16), Allegro (4)
    python benchmarks/fingerprint.py --verbose  # one line per restart as well

For each restart (seed 0, one worker, in process): feasible, status, message, objective and
q^r rounded to 1e-9 rad, hashed per problem.  Run it before and after a change on the same
machine: equal hashes mean every restart ended the same way.  (Another CPU or BLAS rounds
differently and may take other paths: compare on one machine only.)
"""

from __future__ import annotations

import argparse
import hashlib
import os
import sys
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))

from kinegrasp_cli.batch import restart_seeds, run_restarts  # noqa: E402
from kinegrasp_cli.config import load_problem  # noqa: E402


def problems():
    from helpers import ALLEGRO, allegro_sphere

    out = [("example1", load_problem(REPO / "configs" / "example1.yaml"), 64),
           ("example2", load_problem(REPO / "configs" / "example2.yaml"), 16)]
    if ALLEGRO.exists():
        out.append(("allegro", allegro_sphere(), 4))
    return out


def line(r) -> str:
    qr = "none" if r.grasp is None else ",".join(f"{x:.9f}" for x in r.grasp.q_ref)
    obj = "none" if r.objective is None else f"{r.objective:.9g}"
    status = getattr(r.status, "name", str(r.status))
    return f"{r.restart} {int(bool(r.feasible))} {status} {r.message!r} {obj} {qr}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--verbose", action="store_true")
    args = ap.parse_args()
    for name, spec, n in problems():
        done, _, _ = run_restarts(spec, range(n), restart_seeds(0, n), workers=1)
        results = sorted(done, key=lambda r: r.restart)
        lines = [line(r) for r in results]
        digest = hashlib.sha256("\n".join(lines).encode()).hexdigest()[:12]
        feasible = sum(1 for r in results if r.feasible)
        print(f"{name:10s} {n:3d} restarts  {feasible:3d} verified  {digest}")
        if args.verbose:
            print("\n".join("    " + x for x in lines))


if __name__ == "__main__":
    main()
