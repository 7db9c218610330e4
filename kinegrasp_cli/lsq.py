"""Small dense least squares within a box: projected Levenberg-Marquardt (pure numpy).

For the restarts' inner fits on a handful of joint variables (the placement's hand shape,
the compliant seed's finger IK), where scipy's ``least_squares`` costs more per iteration
than the kinematics it fits: on Example 2's placement its trust-region reflective method
spent about 0.5 ms of its own per evaluation against 30 µs for the forward kinematics.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

# The damping λ's start, relative to JᵀJ's diagonal (Marquardt's scaling), its floor, and the
# ceiling past which no step can reduce the cost (a least-squares minimum at the bounds).
DAMPING_START = 1e-3
DAMPING_MIN = 1e-9
DAMPING_MAX = 1e12


class BoxFit(NamedTuple):
    x: np.ndarray  # shape (k,), the best point found
    cost: float  # ½ |r(x)|²
    nfev: int  # evaluations of the residual (with its Jacobian)


def box_levenberg_marquardt(fun: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
                            x0: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                            max_nfev: int = 100, ftol: float = 1e-8,
                            cost_tol: float = 0.0) -> BoxFit:
    """Minimise ½ |r(x)|² over lo ≤ x ≤ hi.

    fun: x (k,) -> (r (p,), J = dr/dx (p, k)), one call per trial point.  lo, hi: shape (k,),
    infinite entries allowed.  Steps solve ``(JᵀJ + λ D) dx = −Jᵀ r`` over the variables that
    the gradient does not press against their bound (D: JᵀJ's diagonal, floored), and are
    projected onto the box; λ follows Nielsen's rule on the ratio of the actual to the
    predicted reduction.  Stops after ``max_nfev`` evaluations, once an accepted step reduces
    the cost by less than ``ftol`` (relative), once the cost is at most ``cost_tol``, or when λ
    passes DAMPING_MAX.
    """
    x = np.clip(np.asarray(x0, dtype=float), lo, hi)
    r, J = fun(x)
    cost = 0.5 * float(r @ r)
    nfev = 1
    lam, nu = DAMPING_START, 2.0
    while nfev < max_nfev and cost > cost_tol and lam < DAMPING_MAX:
        g = J.T @ r
        free = ~(((x <= lo) & (g > 0.0)) | ((x >= hi) & (g < 0.0)))
        Jf = J[:, free]
        A = Jf.T @ Jf
        d = np.diag(A)
        d = np.maximum(d, 1e-6 * max(float(np.max(d, initial=0.0)), 1e-300))
        step = np.zeros_like(x)
        step[free] = -np.linalg.solve(A + lam * np.diag(d), g[free])
        x_new = np.clip(x + step, lo, hi)
        Js = J @ (x_new - x)
        predicted = -(float(r @ Js) + 0.5 * float(Js @ Js))
        r_new, J_new = fun(x_new)
        nfev += 1
        cost_new = 0.5 * float(r_new @ r_new)
        rho = (cost - cost_new) / predicted if predicted > 0.0 else -1.0
        if rho > 0.0 and cost_new < cost:
            small = cost - cost_new < ftol * cost
            x, r, J, cost = x_new, r_new, J_new, cost_new
            if small:
                break
            lam = max(lam * max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3), DAMPING_MIN)
            nu = 2.0
        else:
            lam, nu = lam * nu, 2.0 * nu
    return BoxFit(x, cost, nfev)
