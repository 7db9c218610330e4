# A 3 × 3 sweep of paper Example 1 (configs/example1.yaml): Coulomb friction μ × contact spring
# stiffness [k_n, k_t] (planar PCWF).  Run it with
#
#     kinegrasp sweep configs/sweep_example1.yaml --workers 2
#
# It writes results/sweep_example1/0000.h5 ... 0008.h5 (one SPEC §4 results file per point,
# point i = example1-planar-ellipse-<i:04d>) and results/sweep_example1/index.h5 (one row per
# point; see docs/sweeps.md).  Points are ordered with the last grid key varying fastest:
# point 0 = (μ 0.3, 50 N/m), 1 = (0.3, 100), 2 = (0.3, 200), 3 = (0.5, 50), ... 8 = (0.8, 200).
schema: 1
name: sweep_example1
base: example1.yaml
grid:
  # A sweep file has no solver section of its own: a one-value grid key is how a sweep
  # overrides a base value for every point (here: 8 restarts per point instead of the base's
  # 64, to keep the example quick).  It shows up as a constant index column.
  solver.restarts: [8]
  contacts.friction: [0.3, 0.5, 0.8]                    # μ (the base, Table II: 0.5)
  contacts.stiffness: [[50, 50], [100, 100], [200, 200]]  # [N/m] [k_n, k_t] (Table II: 100)
output: ../results/sweep_example1
