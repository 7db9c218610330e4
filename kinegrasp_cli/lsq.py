"""Small dense least squares within a box (pure numpy), where scipy's ``least_squares`` costs
more per iteration than the functions it fits.

- :func:`box_levenberg_marquardt`: projected Levenberg-Marquardt, for the restarts' inner
  fits on a handful of joint variables (the placement's hand shape, the compliant seed's
  finger IK): on Example 2's placement scipy's trust-region reflective method spent about
  0.5 ms of its own per evaluation against 30 µs for the forward kinematics.
- :func:`trust_region_reflective`: scipy's trust-region reflective algorithm itself, step for
  step, for phase 1 (the constraint-violation least squares of every stage), without the
  machinery around it (219 -> 169 µs of its own per evaluation on Example 1, 356 -> 280 µs
  on Example 2).
"""

from __future__ import annotations

import math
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


# ------------------------------------------------------------------ trust-region reflective
_EPS = float(np.finfo(float).eps)


def trust_region_reflective(fun: Callable[[np.ndarray], np.ndarray],
                            jac: Callable[[np.ndarray], np.ndarray],
                            x0: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                            max_nfev: int | None = None, ftol: float = 1e-8,
                            xtol: float = 1e-8, gtol: float = 1e-8) -> BoxFit:
    """Minimise ½ |r(x)|² over lo ≤ x ≤ hi by the trust-region reflective method.

    The algorithm of scipy's ``least_squares(method="trf")`` with its defaults (exact
    trust-region subproblem by SVD, ``x_scale`` 1, linear loss), step for step: Coleman-Li
    scaling, the reflective step selection, the radius update and the termination tests are
    scipy's (``scipy/optimize/_lsq/trf.py`` and ``common.py``), so it takes the same iterates
    to rounding.  What it leaves out is the per-call and per-iteration machinery around them
    (argument checks, the ``VectorFunction`` wrapper with its copies, the loss and scaling
    options, the result object): on Example 1's phase 1 that machinery cost about as much as
    the constraint evaluations it drives.

    fun: x (k,) -> r (p,); jac: x -> dr/dx (p, k), asked for at accepted points only, after
    ``fun`` at the same point.  lo, hi: shape (k,), infinite entries allowed; x0 within them
    (moved strictly inside as scipy does).  Exceptions raised by fun or jac propagate.
    Returns the last accepted point, its cost and the number of evaluations of fun.
    """
    x = _strictly_feasible(np.asarray(x0, dtype=float), lo, hi, 1e-10)
    f = np.asarray(fun(x), dtype=float)
    J = np.asarray(jac(x), dtype=float)
    m, n = J.shape
    nfev = 1
    max_nfev = 100 * n if max_nfev is None else max_nfev
    cost = 0.5 * float(f @ f)
    g = J.T @ f
    v, dv = _coleman_li(x, g, lo, hi)
    Delta = _norm(x / np.sqrt(v)) or 1.0
    alpha = 0.0  # the Levenberg-Marquardt parameter of the subproblem, carried over
    status = None
    while True:
        v, dv = _coleman_li(x, g, lo, hi)
        g_norm = float(np.max(np.abs(g * v), initial=0.0))
        # (a zero scaled gradient admits no step, whatever gtol: scipy's would divide by zero)
        if g_norm < gtol or g_norm == 0.0 or status is not None or nfev >= max_nfev:
            break
        d = np.sqrt(v)
        diag_h = g * dv  # ≥ 0: dv has g's sign where it is not zero
        g_h = d * g
        J_h = J * d
        U, s, Vt = np.linalg.svd(np.vstack([J_h, np.diag(np.sqrt(diag_h))]),
                                 full_matrices=False)
        uf = U[:m].T @ f  # the augmented residual is (f, 0)
        theta = max(0.995, 1.0 - g_norm)
        actual = -1.0
        while actual <= 0.0 and nfev < max_nfev:
            p_h, alpha = _trust_region_step(m, n, uf, s, Vt, Delta, alpha)
            step, step_h, predicted = _select_step(x, J_h, diag_h, g_h, d * p_h, p_h, d, Delta,
                                                   lo, hi, theta)
            x_new = _strictly_feasible(x + step, lo, hi, 0.0)
            f_new = np.asarray(fun(x_new), dtype=float)
            nfev += 1
            step_h_norm = _norm(step_h)
            if not np.all(np.isfinite(f_new)):
                Delta = 0.25 * step_h_norm
                continue
            cost_new = 0.5 * float(f_new @ f_new)
            actual = cost - cost_new
            if predicted > 0.0:
                ratio = actual / predicted
            else:
                ratio = 1.0 if predicted == actual == 0.0 else 0.0
            if ratio < 0.25:
                Delta_new = 0.25 * step_h_norm
            elif ratio > 0.75 and step_h_norm > 0.95 * Delta:
                Delta_new = 2.0 * Delta
            else:
                Delta_new = Delta
            ftol_met = actual < ftol * cost and ratio > 0.25
            xtol_met = _norm(step) < xtol * (xtol + _norm(x))
            if ftol_met or xtol_met:
                status = 1
                break
            alpha *= Delta / Delta_new
            Delta = Delta_new
        if actual > 0.0:
            x, f, cost = x_new, f_new, cost_new
            J = np.asarray(jac(x), dtype=float)
            g = J.T @ f
    return BoxFit(x, cost, nfev)


def _norm(v: np.ndarray) -> float:
    """|v| of a vector, computed as ``np.linalg.norm`` computes it (sqrt of v·v), without its
    argument handling."""
    return math.sqrt(v.dot(v))


def _coleman_li(x, g, lo, hi):
    """Coleman and Li's scaling: the distance to the bound the gradient points at (1 where
    there is none), and its derivative's sign."""
    v = np.ones_like(x)
    dv = np.zeros_like(x)
    up = (g < 0.0) & np.isfinite(hi)
    v[up] = hi[up] - x[up]
    dv[up] = -1.0
    down = (g > 0.0) & np.isfinite(lo)
    v[down] = x[down] - lo[down]
    dv[down] = 1.0
    return v, dv


def _strictly_feasible(x, lo, hi, rstep: float):
    """x moved strictly inside the box (scipy's ``make_strictly_feasible``)."""
    x_new = x.copy()
    if rstep == 0.0:
        low, high = x <= lo, x >= hi
        x_new[low] = np.nextafter(lo[low], hi[low])
        x_new[high] = np.nextafter(hi[high], lo[high])
    else:
        dl, du = x - lo, hi - x
        low = np.isfinite(lo) & (dl <= np.minimum(du, rstep * np.maximum(1.0, np.abs(lo))))
        high = np.isfinite(hi) & (du <= np.minimum(dl, rstep * np.maximum(1.0, np.abs(hi))))
        x_new[low] = lo[low] + rstep * np.maximum(1.0, np.abs(lo[low]))
        x_new[high] = hi[high] - rstep * np.maximum(1.0, np.abs(hi[high]))
    tight = (x_new < lo) | (x_new > hi)
    x_new[tight] = 0.5 * (lo[tight] + hi[tight])
    return x_new


def _trust_region_step(m: int, n: int, uf, s, Vt, Delta: float, alpha: float,
                       rtol: float = 0.01, max_iter: int = 10):
    """min |J p + f| subject to |p| ≤ Δ from the SVD of J (Moré's method; scipy's
    ``solve_lsq_trust_region``).  Returns (p, the Levenberg-Marquardt parameter)."""
    suf = s * uf
    full_rank = m >= n and s[-1] > _EPS * m * s[0]
    if full_rank:
        p = -Vt.T @ (uf / s)
        if _norm(p) <= Delta:
            return p, 0.0

    def phi(a):
        denom = s * s + a
        p_norm = _norm(suf / denom)
        return p_norm - Delta, -float((suf * suf / denom ** 3).sum()) / p_norm

    alpha_upper = _norm(suf) / Delta
    if full_rank:
        value, slope = phi(0.0)
        alpha_lower = -value / slope
    else:
        alpha_lower = 0.0
    if not full_rank and alpha == 0.0:
        alpha = max(0.001 * alpha_upper, (alpha_lower * alpha_upper) ** 0.5)
    for _ in range(max_iter):
        if alpha < alpha_lower or alpha > alpha_upper:
            alpha = max(0.001 * alpha_upper, (alpha_lower * alpha_upper) ** 0.5)
        value, slope = phi(alpha)
        if value < 0.0:
            alpha_upper = alpha
        ratio = value / slope
        alpha_lower = max(alpha_lower, alpha - ratio)
        alpha -= (value + Delta) * ratio / Delta
        if abs(value) < rtol * Delta:
            break
    p = -Vt.T @ (suf / (s * s + alpha))
    p *= Delta / _norm(p)
    return p, alpha


def _quadratic(J_h, g_h, diag_h, s) -> float:
    """The model's change ½ |J s|² + ½ sᵀ diag s + gᵀ s."""
    Js = J_h @ s
    return 0.5 * (float(Js @ Js) + float(s @ (diag_h * s))) + float(s @ g_h)


def _line_minimum(a: float, b: float, lo: float, hi: float, c: float = 0.0):
    """The minimum of a t² + b t + c over lo ≤ t ≤ hi: (t, value)."""
    ts = [lo, hi]
    if a != 0.0 and lo < -0.5 * b / a < hi:
        ts.append(-0.5 * b / a)
    values = [t * (a * t + b) + c for t in ts]
    k = int(np.argmin(values))
    return ts[k], values[k]


def _to_bound(x, s, lo, hi):
    """The step length along s to the nearest bound, and which bounds it hits (±1, 0)."""
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        steps = np.where(s != 0.0, np.maximum((lo - x) / s, (hi - x) / s), np.inf)
    t = float(np.min(steps))
    return t, (steps == t) * np.sign(s)


def _select_step(x, J_h, diag_h, g_h, p, p_h, d, Delta: float, lo, hi, theta: float):
    """The trust-region reflective step: the subproblem's step if it stays inside the box,
    otherwise the best of that step cut back at the bound, its reflection off the bound and
    the scaled gradient step (scipy's ``select_step``).  Returns (step, hat step, predicted
    reduction)."""
    xp = x + p
    if ((xp >= lo) & (xp <= hi)).all():
        return p, p_h, -_quadratic(J_h, g_h, diag_h, p_h)
    p_stride, hits = _to_bound(x, p, lo, hi)
    r_h = p_h.copy()
    r_h[hits != 0] *= -1.0
    r = d * r_h
    p = p * p_stride
    p_h = p_h * p_stride
    # the reflected direction first crosses the box or the trust region's boundary
    a, b, c = float(r_h @ r_h), float(p_h @ r_h), float(p_h @ p_h) - Delta ** 2
    q = -(b + np.copysign(np.sqrt(b * b - a * c), b))
    to_tr = max(q / a, c / q)
    to_bound, _ = _to_bound(x + p, r, lo, hi)
    r_stride = min(to_bound, to_tr)
    if r_stride > 0.0:
        r_lo = (1.0 - theta) * p_stride / r_stride
        r_hi = theta * to_bound if r_stride == to_bound else to_tr
    else:
        r_lo, r_hi = 0.0, -1.0
    if r_lo <= r_hi:
        Jr, Jp = J_h @ r_h, J_h @ p_h
        qa = 0.5 * (float(Jr @ Jr) + float(r_h @ (diag_h * r_h)))
        qb = float(g_h @ r_h) + float(Jp @ Jr) + float(p_h @ (diag_h * r_h))
        qc = 0.5 * (float(Jp @ Jp) + float(p_h @ (diag_h * p_h))) + float(g_h @ p_h)
        t, r_value = _line_minimum(qa, qb, r_lo, r_hi, qc)
        r_h = p_h + t * r_h
        r = d * r_h
    else:
        r_value = np.inf
    # the cut-back step, strictly inside
    p, p_h = theta * p, theta * p_h
    p_value = _quadratic(J_h, g_h, diag_h, p_h)
    # the scaled gradient step
    ag_h = -g_h
    ag = d * ag_h
    to_tr = Delta / _norm(ag_h)
    to_bound, _ = _to_bound(x, ag, lo, hi)
    ag_stride = theta * to_bound if to_bound < to_tr else to_tr
    Ja = J_h @ ag_h
    t, ag_value = _line_minimum(0.5 * (float(Ja @ Ja) + float(ag_h @ (diag_h * ag_h))),
                                float(g_h @ ag_h), 0.0, ag_stride)
    if p_value < r_value and p_value < ag_value:
        return p, p_h, -p_value
    if r_value < p_value and r_value < ag_value:
        return r, r_h, -r_value
    return t * ag, t * ag_h, -ag_value
