"""Signed distances between the hand's collision shapes and the object, and between shapes.

Pure numpy over :class:`~kinegrasp_cli.shapes.Surface`'s implicit side (the radial function
r, homogeneous of degree 1, with r = 1 on the surface, and its gradient and Hessian).  Every
distance comes with its exact gradient (envelope theorem); docs/volumes.md states the method
and its limits.

Point to object (:func:`point_distances`).  The closest surface point x of p solves the
Lagrange conditions ``x − p + λ ∇r(x) = 0, r(x) = 1``, solved by Newton's method on (x, λ) from
the radial projection ``p / r(p)``.  The signed distance is ``d = (p − x) · n`` with the outward
unit normal ``n = ∇r(x) / |∇r(x)|``, and ``∇_p d = n`` exactly (envelope theorem);
``∇²_p d = (I − n nᵀ) ∇²r(x) / |∇r(x)| · dx/dp``, with dx/dp from the linearised conditions.
Exact (to rounding) for every convex surface kinegrasp has (ellipse, ellipsoid, superquadric,
rounded cylinder): none is approximated, the projection is exact wherever Newton converges.
Where it does not (a point deeper inside than the smallest radius of curvature, near the
medial axis, so far from any grasp), the first-order estimate ``(r(p) − 1) / |∇r(p)|`` (with
its own exact gradient) is used instead, flagged in ``PointDistance.exact``.

Segment to object (:func:`segment_distances`): a capsule (segment A-B, radius ρ) is at
``D = min_{t ∈ [0, 1]} d(A + t (B − A)) − ρ``.  The signed distance to a convex set is a convex
function, so the minimum over t is one-dimensional and convex.  Every capsule is first solved by
one Newton iteration on the joint conditions in (x, λ, t), vectorised over the capsules (with
backtracking on a superquadric), and kept where it is certified the global minimum: outside
the object; on an ellipse/ellipsoid on the closest point's branch λ > −min a_i²; inside a
superquadric of revolution (the rounded cylinder) where ``|y − p|²/2 + λ (r(y) − 1)`` is
convex on the ball of the depth (:func:`_nearest_inside_revolution`).  The others are tried
once more from both ends and the midpoint, and what is still not certified gets a safeguarded
Newton iteration on ``φ'(t) = n · (B − A)``, ``φ'' = (B − A)ᵀ ∇²d (B − A)``, a projection per
trial t.  Its gradient
is ``∂D/∂A = (1 − t*) n*``, ``∂D/∂B = t* n*`` (envelope theorem).  A sphere is a capsule with
A = B.  On an ellipse or ellipsoid a point's closest boundary point is computed directly
(:func:`_ellipsoid_nearest`).

Segment to segment (:func:`segment_pair_distances`): closed form (the clamped closest points of
two segments, as in Ericson, *Real-Time Collision Detection* §5.1.9), D = |c1 − c2| − ρ1 − ρ2
with gradient ``u (1 − s), u s, −u (1 − t), −u t`` for A1, B1, A2, B2 (u the unit vector c2→c1).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .settings import DEFAULT_MODEL_SETTINGS
from .shapes import Ellipse, Ellipsoid, Superquadric, Surface

__all__ = ["PointDistance", "SegmentDistance", "SegmentPairDistance", "point_distances",
           "segment_distances", "segment_pair_distances"]

# Newton's method on the Lagrange conditions, and the safeguarded Newton iteration over a
# capsule's segment parameter t: iterations and convergence steps (relative to L).
_S = DEFAULT_MODEL_SETTINGS
PROJECTION_ITERATIONS = _S.projection_iterations
PROJECTION_TOL = _S.projection_tol
SEGMENT_ITERATIONS = _S.segment_iterations
SEGMENT_TOL = _S.segment_tol


class PointDistance(NamedTuple):
    """Signed distances of points to the object (> 0 outside).

    d: shape (k,) [m].  n: shape (k, 3), ``∇_p d`` (the outward normal at x).  x: shape (k, 3),
    the closest surface points.  H: shape (k, 3, 3) [1/m], ``∇²_p d`` (None unless asked for).
    exact: shape (k,) bool, False where the first-order estimate replaced the projection.
    """

    d: np.ndarray
    n: np.ndarray
    x: np.ndarray
    H: np.ndarray | None
    exact: np.ndarray


class SegmentDistance(NamedTuple):
    """Signed distances of capsules to the object: d shape (k,) [m], ``d = D + ρ`` before the
    radius is taken off (the caller subtracts ρ); dA, dB: shape (k, 3), its gradients;
    t: shape (k,), the parameter of the deepest point; exact as in :class:`PointDistance`;
    x: the closest surface point of A + t (B − A) (a warm start for the next call)."""

    d: np.ndarray
    dA: np.ndarray
    dB: np.ndarray
    t: np.ndarray
    exact: np.ndarray
    x: np.ndarray | None = None  # shape (k, 3): the closest surface points (the witnesses)


class SegmentPairDistance(NamedTuple):
    """Distances between segment pairs: d shape (k,) [m]; dA1, dB1, dA2, dB2: shape (k, 3);
    s, t: shape (k,), the closest points' parameters on each segment."""

    d: np.ndarray
    dA1: np.ndarray
    dB1: np.ndarray
    dA2: np.ndarray
    dB2: np.ndarray
    s: np.ndarray
    t: np.ndarray


def _size(surface: Surface) -> float:
    axes = getattr(surface, "semi_axes", None)
    if axes is None:
        axes = (surface.a, surface.b)
    return float(np.max(axes))


def point_distances(surface: Surface, P: np.ndarray, hessian: bool = False,
                    x0: np.ndarray | None = None) -> PointDistance:
    """Signed distance of each point of P, shape (k, 3) [m], to the surface (module doc).

    hessian: also ∇²d.  x0: shape (k, 3), starting points on or near the surface (a warm start;
    default the radial projections).

    A point inside has several stationary distances to the boundary (an ellipsoid's centre:
    one per semi-axis); its signed distance is the largest (the least depth).  Inside points
    are therefore projected from seven starts (x0 or the radial projection, and the radial
    projections of p ± L e_i), keeping the largest converged d; so is a point outside whose
    first projection did not converge (the rounded cylinder's edges).
    """
    P = np.asarray(P, dtype=float).reshape(-1, 3)
    if _nearest_multiplier(surface) is not None:
        # an ellipse or ellipsoid: the closest point directly (inside too), then the same
        # checks and derivatives as any projection (its Newton step is ~0 from there)
        best = _project(surface, P, hessian, _ellipsoid_nearest(surface, P))
        if best.exact.all():
            return best
    else:
        best = _project(surface, P, hessian, x0)
    inside = np.flatnonzero((best.d < 0.0) | ~best.exact)
    if inside.size:
        L, m = _size(surface), inside.size
        Pi = P[inside]
        # the six starts in one projection (rows are independent), then taken in turn
        dirs = np.concatenate([np.eye(3), -np.eye(3)])
        trials = _project(surface, np.tile(Pi, (6, 1)), hessian,
                          surface.radial_projection((Pi[None] + L * dirs[:, None]).reshape(-1, 3)))
        for j in range(6):
            trial = [None if f is None else f[j * m:(j + 1) * m] for f in trials]
            trial = PointDistance(*trial)
            better = trial.exact & ((trial.d > best.d[inside]) | ~best.exact[inside])
            if better.any():
                rows = inside[better]
                for field, src in zip(best, trial):
                    if field is not None:
                        field[rows] = src[better]
    return best


def _project(surface: Surface, P: np.ndarray, hessian: bool,
             x0: np.ndarray | None) -> PointDistance:
    """One Newton projection per point (:func:`point_distances`, one start each)."""
    k = P.shape[0]
    L = _size(surface)
    x = surface.radial_projection(P) if x0 is None else np.array(x0, dtype=float)
    g = surface.implicit_grad(x)
    gg = np.einsum("ki,ki->k", g, g)
    lam = np.einsum("ki,ki->k", P - x, g) / np.where(gg > 0, gg, 1.0)
    eye = np.eye(3)
    done = np.zeros(k, dtype=bool)
    ok = np.ones(k, dtype=bool)
    K = np.zeros((k, 4, 4))
    combined = type(surface).implicit_hessian is Superquadric.implicit_hessian
    for _ in range(PROJECTION_ITERATIONS):
        if combined:  # (one pass of the general superquadric for r, ∇r and ∇²r)
            r, g, Hr = surface._radial_v(x, 2)
        else:
            r, g, Hr = surface.radial(x), surface.implicit_grad(x), surface.implicit_hessian(x)
        res = np.concatenate([x - P + lam[:, None] * g, (r - 1.0)[:, None]], 1)
        K[:, :3, :3] = eye + lam[:, None, None] * Hr
        K[:, :3, 3] = g
        K[:, 3, :3] = g
        K[:, 3, 3] = 0.0
        try:
            step = np.linalg.solve(K, -res[:, :, None])[:, :, 0]
        except np.linalg.LinAlgError:
            ok &= False
            break
        step[done] = 0.0
        # backtracking on the residual's norm (Newton overshoots near sharp edges: a rounded
        # cylinder's rim has radii of curvature far below L)
        # (only the rows still being halved are evaluated)
        norm0 = np.linalg.norm(res, axis=1)
        pending = ~done & (np.abs(step[:, :3]).max(axis=1) > PROJECTION_TOL * L)
        for _ in range(12):
            idx = np.flatnonzero(pending)
            if not idx.size:
                break
            xt, lt = x[idx] + step[idx, :3], lam[idx] + step[idx, 3]
            rt_r, rt_g = _rg(surface, xt)
            rt = np.concatenate([xt - P[idx] + lt[:, None] * rt_g, (rt_r - 1.0)[:, None]], 1)
            worse = np.linalg.norm(rt, axis=1) > norm0[idx]
            pending[idx[~worse]] = False
            step[idx[worse]] *= 0.5
            pending &= np.abs(step[:, :3]).max(axis=1) > PROJECTION_TOL * L
        x = x + step[:, :3]
        lam = lam + step[:, 3]
        small = np.abs(step[:, :3]).max(axis=1) <= PROJECTION_TOL * L
        done |= small
        if done.all():
            break
    g = surface.implicit_grad(x)
    Hr = surface.implicit_hessian(x)
    gn = np.sqrt(np.einsum("ki,ki->k", g, g))
    n = g / np.where(gn > 0, gn, 1.0)[:, None]
    d = np.einsum("ki,ki->k", P - x, n)
    # a converged stationary point that is the closest one: x − p along the normal, and
    # I + λ ∇²r positive definite on the tangent plane (a minimum of |p − x| on the surface)
    resid = np.linalg.norm(x - P - np.einsum("ki,ki->k", x - P, n)[:, None] * n, axis=1)
    lam = d / np.where(gn > 0, gn, 1.0)
    Pt = eye - n[:, :, None] * n[:, None, :]
    T = Pt @ (eye + lam[:, None, None] * Hr) @ Pt + n[:, :, None] * n[:, None, :]
    try:
        pd = np.linalg.eigvalsh(T).min(axis=1) > 1e-9
    except np.linalg.LinAlgError:
        pd = np.zeros(k, dtype=bool)
    side = surface.radial(P) - 1.0  # the side of the surface p is on must be d's sign
    agree = (np.sign(side) == np.sign(d)) | (np.abs(d) <= 1e-9 * L)
    on = np.abs(surface.radial(x) - 1.0) <= 1e-9
    exact = (ok & done & on & (resid <= 1e-9 * L) & pd & agree
             & np.all(np.isfinite(x), axis=1))
    H = None
    if hessian:
        K[:, :3, :3] = eye + lam[:, None, None] * Hr
        K[:, :3, 3] = g
        K[:, 3, :3] = g
        K[:, 3, 3] = 0.0
        rhs = np.zeros((k, 4, 3))
        rhs[:, :3, :] = eye
        with np.errstate(all="ignore"):
            dx = np.linalg.solve(np.where(exact[:, None, None], K, np.eye(4)), rhs)[:, :3, :]
        H = (Pt @ Hr / np.where(gn > 0, gn, 1.0)[:, None, None]) @ dx
    if not exact.all():  # the first-order estimate (r(p) − 1) / |∇r(p)|, its own gradients
        bad = ~exact
        e = _first_order(surface, P[bad], hessian)
        d[bad], n[bad] = e[0], e[1]
        x[bad] = P[bad] - e[0][:, None] * e[1]
        if hessian:
            H[bad] = e[2]
    return PointDistance(d, n, x, H, exact)


def _first_order(surface: Surface, P: np.ndarray, hessian: bool):
    """(r(p) − 1) / |∇r(p)|, its gradient and (hessian) a symmetric approximation of its
    Hessian (only the step direction of the segment search uses it)."""
    r = surface.radial(P)
    g = surface.implicit_grad(P)
    Hr = surface.implicit_hessian(P)
    gn = np.sqrt(np.einsum("ki,ki->k", g, g))
    gn = np.where(gn > 0, gn, 1.0)
    f = (r - 1.0) / gn
    # ∇f = g / |g| − (r − 1) Hr g / |g|³
    Hg = (Hr @ g[:, :, None])[:, :, 0]
    grad = g / gn[:, None] - ((r - 1.0) / gn**3)[:, None] * Hg
    H = Hr / gn[:, None, None] if hessian else None
    return f, grad, H


def segment_distances(surface: Surface, A: np.ndarray, B: np.ndarray,
                      warm: tuple[np.ndarray, np.ndarray] | None = None) -> SegmentDistance:
    """Least signed distance to the surface over each segment A_i-B_i (shapes (k, 3) [m]),
    with its gradients (module doc).  Subtract the capsule's radius to get its clearance.

    warm: (t, x), shapes (k,) and (k, 3), a previous result's witnesses (``t``, ``x``) to
    start from.  Every segment is first solved by a joint Newton iteration
    (:func:`_segment_newton`, from ``warm`` or from the best of its ends and midpoint), one
    that it cannot certify as the global minimum once more from each end and the midpoint;
    one still not certified (its core deep inside the object, a flat face parallel to it, no
    convergence) is solved by the safeguarded nested search.  Both converge
    to the same unique minimum, so the start changes the result only by rounding.
    """
    A = np.asarray(A, dtype=float).reshape(-1, 3)
    B = np.asarray(B, dtype=float).reshape(-1, 3)
    E = B - A
    k = A.shape[0]
    if warm is not None:
        t0, x0 = np.asarray(warm[0], dtype=float), np.asarray(warm[1], dtype=float)
    else:
        ends = np.stack([A, A + 0.5 * E, B])  # (3, k, 3)
        t0 = np.array([0.0, 0.5, 1.0])[np.argmin(surface.radial(ends), axis=0)]
        x0 = surface.radial_projection(A + t0[:, None] * E)
    t, x, n, d, ok = _segment_newton(surface, A, E, t0, x0)
    if not ok.all():  # the others again from both ends and the midpoint, in one call
        retry = np.flatnonzero(~ok)
        m = retry.size
        Ar, Er = np.tile(A[retry], (3, 1)), np.tile(E[retry], (3, 1))
        tr = np.repeat([0.0, 0.5, 1.0], m)
        rt, rx, rn, rd, rok = _segment_newton(surface, Ar, Er, tr,
                                              surface.radial_projection(Ar + tr[:, None] * Er))
        rok = rok.reshape(3, m)
        got = rok.any(axis=0)
        src = (np.argmax(rok, axis=0) * m + np.arange(m))[got]
        rows = retry[got]
        t, x, n, d, ok = t.copy(), x.copy(), n.copy(), d.copy(), ok.copy()
        t[rows], x[rows], n[rows], d[rows], ok[rows] = rt[src], rx[src], rn[src], rd[src], True
    if ok.all():
        return SegmentDistance(d, (1.0 - t)[:, None] * n, t[:, None] * n, t,
                               np.ones(k, dtype=bool), x)
    slow = np.flatnonzero(~ok)
    s = _segment_search(surface, A[slow], B[slow])
    dA, dB = (1.0 - t)[:, None] * n, t[:, None] * n
    t, x, d = t.copy(), x.copy(), d.copy()
    t[slow], x[slow], d[slow], dA[slow], dB[slow] = s.t, s.x, s.d, s.dA, s.dB
    exact = np.ones(k, dtype=bool)
    exact[slow] = s.exact
    return SegmentDistance(d, dA, dB, t, exact, x)


def _rgh(surface: Surface, x: np.ndarray):
    """r, ∇r and ∇²r at x, shape (k, 3), in one pass where the surface has one."""
    inv = _inverse_axes(surface)
    if inv is not None:  # r = |x / a|, ∇r = x / (a² r), ∇²r = (diag(1 / a²) − ∇r ∇rᵀ) / r
        q = x * inv
        r = np.sqrt(np.einsum("ki,ki->k", q, q))
        rs = np.where(r > 0.0, r, 1.0)
        g = np.where((r > 0.0)[:, None], q * inv / rs[:, None], 0.0)
        H = (np.diag(inv * inv) - g[:, :, None] * g[:, None, :]) / rs[:, None, None]
        return r, g, np.where((r > 0.0)[:, None, None], H, 0.0)
    if type(surface).implicit_hessian is Superquadric.implicit_hessian:
        return surface._radial_v(x, 2)  # (the general superquadric's own combined pass)
    return surface.radial(x), surface.implicit_grad(x), surface.implicit_hessian(x)


def _segment_newton(surface: Surface, A: np.ndarray, E: np.ndarray, t: np.ndarray,
                    x: np.ndarray):
    """Newton's method on the joint conditions of a segment's closest point outside the object.

    Unknowns (x, λ, t): ``x − A − t E + λ ∇r(x) = 0, r(x) = 1`` (x the closest surface point
    of P = A + t E) and ``∇r(x) · E = 0`` (φ'(t) = 0), the last replaced by ``t = 0`` or
    ``t = 1`` while the segment's end is the closest point (φ' of the right sign there).  From
    a start near the witness it converges in a few steps, where :func:`segment_distances`'s
    nested search (a projection per step of t) takes tens.  Returns (t, x, n, d, certified):
    certified only where the result is provably the global minimum (module doc of
    :func:`segment_distances`); the caller solves the others the safe way.
    """
    k = A.shape[0]
    L = _size(surface)
    eye = np.eye(3)
    t = np.clip(t, 0.0, 1.0)
    e2 = np.einsum("ki,ki->k", E, E)
    point = e2 <= 1e-24 * L * L  # a sphere (A = B): t stays 0
    t = np.where(point, 0.0, t)
    P = A + t[:, None] * E
    _, g, _ = _rgh(surface, x)
    gg = np.einsum("ki,ki->k", g, g)
    lam = np.einsum("ki,ki->k", P - x, g) / np.where(gg > 0, gg, 1.0)
    floor = _nearest_multiplier(surface)
    if floor is not None:  # (start, and stay, on the closest point's branch: λ > floor)
        lam = np.maximum(lam, 0.5 * floor)
    K = np.zeros((k, 5, 5))
    res = np.zeros((k, 5))
    done = np.zeros(k, dtype=bool)
    failed = np.zeros(k, dtype=bool)
    tol = SEGMENT_TOL * L
    for _ in range(SEGMENT_ITERATIONS):
        r, g, Hr = _rgh(surface, x)
        gE = np.einsum("ki,ki->k", g, E)
        # the end stays the closest point while φ' points out of [0, 1]
        fixed = point | ((t <= 0.0) & (gE >= 0.0)) | ((t >= 1.0) & (gE <= 0.0))
        res[:, :3] = x - P + lam[:, None] * g
        res[:, 3] = r - 1.0
        res[:, 4] = np.where(fixed, 0.0, gE)
        K[:, :3, :3] = eye + lam[:, None, None] * Hr
        K[:, :3, 3] = g
        K[:, :3, 4] = -E
        K[:, 3, :3] = g
        K[:, 4, :3] = np.where(fixed[:, None], 0.0, np.einsum("kij,kj->ki", Hr, E))
        K[:, 4, 4] = fixed
        with np.errstate(all="ignore"):
            try:
                step = np.linalg.solve(K, -res[:, :, None])[:, :, 0]
            except np.linalg.LinAlgError:  # (one singular row must not fail the others)
                singular = np.linalg.det(K) == 0.0
                failed |= singular
                K[singular] = np.eye(5)
                step = np.linalg.solve(K, -res[:, :, None])[:, :, 0]
                step[failed] = 0.0
        step[done | failed] = 0.0
        if floor is not None:
            over = lam + step[:, 3] <= floor
            if over.any():
                step[over] *= (0.5 * (floor - lam[over]) / step[over, 3])[:, None]
        else:  # (a superquadric: undamped Newton overshoots at a rounded cylinder's rim)
            step = _backtrack(surface, A, E, (x, lam, t), fixed, step, res, done | failed, tol)
        x = x + step[:, :3]
        lam = lam + step[:, 3]
        tn = np.clip(t + step[:, 4], 0.0, 1.0)
        dt = np.abs(tn - t)
        t = tn
        P = A + t[:, None] * E
        small = (np.abs(step[:, :3]).max(axis=1) <= tol) & (dt * np.sqrt(e2) <= tol)
        done |= small | failed | ~np.isfinite(step).all(axis=1)
        if done.all():
            break
    with np.errstate(all="ignore"):  # (a row that diverged is not certified below)
        r, g, Hr = _rgh(surface, x)
        gn = np.sqrt(np.einsum("ki,ki->k", g, g))
        n = g / np.where(gn > 0, gn, 1.0)[:, None]
        d = np.einsum("ki,ki->k", P - x, n)
        gE = np.einsum("ki,ki->k", n, E)
        # Outside a convex set, a surface point x with p − x along its outward normal is the
        # projection of p; φ is convex in t, so φ'(t) = 0 (or the right sign at an end) is its
        # global minimum over the segment.
        resid = np.linalg.norm(x - P + d[:, None] * n, axis=1)
    stat = np.where(point, True, np.where(t <= 0.0, gE >= -1e-9 * np.sqrt(e2),
                                          np.where(t >= 1.0, gE <= 1e-9 * np.sqrt(e2),
                                                   np.abs(gE) <= 1e-9 * np.sqrt(e2))))
    nearest = (d > 1e-9 * L) & (surface.radial(P) > 1.0)
    if _revolution_exponent(surface) is not None:
        nearest |= _nearest_inside_revolution(surface, P, d, gn)
    if floor is not None:
        # An ellipse or ellipsoid: x_i = p_i a_i² / (a_i² + λ), and the closest boundary point
        # (inside too) is the one stationary point with λ > −min a_i² (Eberly, "Distance from
        # a point to an ellipse, an ellipsoid, or a hyperellipsoid").
        nearest |= lam > floor
    certified = (done & ~failed & np.isfinite(d) & (np.abs(r - 1.0) <= 1e-9) & (resid <= 1e-9 * L)
                 & stat & nearest)
    return t, x, n, d, certified


def _backtrack(surface: Surface, A: np.ndarray, E: np.ndarray, state, fixed: np.ndarray,
               step: np.ndarray, res: np.ndarray, frozen: np.ndarray, tol: float) -> np.ndarray:
    """Halve each joint Newton step of :func:`_segment_newton` (shape (k, 5), on (x, λ, t) =
    state) that would increase the residual's norm, up to 12 times; rows ``frozen`` and steps
    below ``tol`` are kept.  Only the rows still being halved are evaluated."""
    x, lam, t = state
    with np.errstate(all="ignore"):  # (a diverging row's norm may overflow: it is halved)
        norm0 = np.linalg.norm(res, axis=1)
    pending = ~frozen & (np.abs(step[:, :3]).max(axis=1) > tol)
    for _ in range(12):
        idx = np.flatnonzero(pending)
        if not idx.size:
            break
        xt = x[idx] + step[idx, :3]
        tt = np.clip(t[idx] + step[idx, 4], 0.0, 1.0)
        r, g = _rg(surface, xt)
        rt = np.concatenate([xt - A[idx] - tt[:, None] * E[idx]
                             + (lam[idx] + step[idx, 3])[:, None] * g, (r - 1.0)[:, None],
                             np.where(fixed[idx], 0.0, np.einsum("ki,ki->k", g, E[idx]))[:, None]],
                            axis=1)
        with np.errstate(all="ignore"):
            worse = ~(np.linalg.norm(rt, axis=1) <= norm0[idx])
        pending[idx[~worse]] = False
        step[idx[worse]] *= 0.5
        pending &= np.abs(step[:, :3]).max(axis=1) > tol
    return step


def _rg(surface: Surface, x: np.ndarray):
    """r and ∇r at x, shape (k, 3), in one pass where the surface has one."""
    if type(surface).implicit_hessian is Superquadric.implicit_hessian:
        return surface._radial_v(x, 1)
    return surface.radial(x), surface.implicit_grad(x)


def _revolution_exponent(surface: Surface) -> float | None:
    """p = 2 / ε1 for a superquadric of revolution about z whose meridian is a superellipse
    ``(ρ/a)^p + (|z|/c)^p = 1`` with p ≥ 2 (exponents (ε1 ≤ 1, 1), semi-axes (a, a, c): the
    rounded cylinder), else None."""
    if type(surface) is not Superquadric:
        return None
    e1, e2 = surface.exponents
    a, b, _ = surface.semi_axes
    if e2 != 1.0 or a != b or not 0.0 < e1 <= 1.0:
        return None
    return 2.0 / e1


def _nearest_inside_revolution(surface: Surface, P: np.ndarray, d: np.ndarray,
                               gn: np.ndarray) -> np.ndarray:
    """Whether the surface point x at depth δ = −d < 0 below each point of P (shape (k, 3)),
    with ``x − p + λ ∇r(x) = 0`` (λ = −δ / |∇r(x)|, gn = |∇r(x)|), is p's closest boundary
    point, on a superquadric of revolution (:func:`_revolution_exponent`).

    The meridian: a boundary point y at (ρ_y, θ_y, z_y) is at |y − p|² ≥ (ρ_y − ρ0)² +
    (z_y − z0)² from p (equality at θ_y = θ0), so p's distance to the boundary is that of
    (ρ0, z0) to the superellipse R(u, v) = ((|u|/a)^p + (|v|/c)^p)^(1/p) = 1, and x (in p's
    meridian plane, as x − p ∥ ∇r(x)) is the 2-D candidate with the same λ.
    Certificate: L(w) = |w − w_p|² / 2 + λ (R(w) − 1) has ∇L = 0 at x and equals
    |w − w_p|² / 2 on the curve.  If ∇²L = I + λ ∇²R ⪰ 0 on the convex K = disk(w_p, δ) ∩
    section, which holds every curve point closer than x, L is convex there and L(w) ≥ L(x):
    none is closer.  The same with R²/2 in place of R (the same λ at x, where R = 1), whose
    Hessian R ∇²R + ∇R ∇Rᵀ has no 1/N: the deeper points' certificate.  ∇²R(w) has the
    eigenvalues 0 and (p − 1)/N [s^α (1 − s)/a² + (1 − s)^α s/c²], N = R(w), s = ũ^p the share
    of (|u|/a)^p in N^p, α = 1 − 2/p; |∇R|² = [s^(2 − 2/p)/a² + (1 − s)^(2 − 2/p)/c²] (both
    homogeneous).  Over K, N ≥ N_lo (from |u|, |v| and R's Lipschitz bound), and s lies in
    the interval that K's ranges of |u|, |v| and polar angle allow; the two terms of the
    eigenvalue are unimodal in s and those of |∇R|² monotone, so their largest values over
    that interval bound them.  Returns shape (k,) bool (False where d ≥ 0)."""
    p = _revolution_exponent(surface)
    a, _, c = (float(v) for v in surface.semi_axes)
    delta = np.maximum(-d, 0.0)
    rho0 = np.hypot(P[:, 0], P[:, 1])
    z0 = np.abs(P[:, 2])
    rho_lo, rho_hi = np.maximum(rho0 - delta, 0.0), np.minimum(rho0 + delta, a)
    z_lo, z_hi = np.maximum(z0 - delta, 0.0), np.minimum(z0 + delta, c)
    N_lo = np.maximum.reduce([rho_lo / a, z_lo / c, surface.radial(P) - delta / min(a, c)])
    alpha = 1.0 - 2.0 / p
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        # s = 1 / (1 + w^p), w = (|v|/c) / (|u|/a): decreasing in w.  K's (|u|, |v|) lie in
        # the disk of radius δ about (ρ0, |z0|), so their polar angle within asin(δ / R0)
        # of its centre's; and in the box of the ranges above
        R0 = np.hypot(rho0, z0)
        beta = np.where(delta < R0, np.arcsin(np.minimum(delta / R0, 1.0)), np.pi)
        theta = np.arctan2(z0, rho0)
        w_lo = np.maximum((z_lo / c) / (rho_hi / a),
                          a / c * np.tan(np.clip(theta - beta, 0.0, 0.5 * np.pi)))
        w_hi = np.minimum(np.where(rho_lo > 0.0, (z_hi / c) / np.where(rho_lo > 0.0, rho_lo,
                                                                         1.0) * a, np.inf),
                          np.where(theta + beta < 0.5 * np.pi, a / c * np.tan(theta + beta),
                                   np.inf))
        s_lo, s_hi = 1.0 / (1.0 + w_hi**p), 1.0 / (1.0 + w_lo**p)
        sa = np.clip(alpha / (1.0 + alpha), s_lo, s_hi)  # the peak of s^α (1 − s)
        sb = np.clip(1.0 / (1.0 + alpha), s_lo, s_hi)  # the peak of (1 − s)^α s
        meridian = (p - 1.0) * (sa**alpha * (1.0 - sa) / a**2 + (1.0 - sb)**alpha * sb / c**2)
        grad2 = s_hi**(2.0 - 2.0 / p) / a**2 + (1.0 - s_lo)**(2.0 - 2.0 / p) / c**2
        # L with R (∇²R ≤ the unit level's bound / N) or with R²/2 (the level's bound +
        # |∇R|², no 1/N): either certifies
        bound = np.minimum(meridian / N_lo, meridian + grad2)
        # (a relative margin for the candidate's own convergence error)
        ok = (d < 0.0) & (N_lo > 0.0) & (delta / gn * bound <= 1.0 - 1e-6)
    return ok & np.isfinite(bound)


def _ellipsoid_nearest(surface: Surface, P: np.ndarray) -> np.ndarray:
    """The closest boundary point of an ellipse or ellipsoid to each point of P, shape (k, 3)
    (inside or outside): ``x_i = a_i² p_i / (a_i² + μ)`` with μ the root in (−min a_i², ∞) of
    the decreasing convex ``F(μ) = Σ (a_i p_i / (a_i² + μ))² − 1`` (Eberly), by Newton's method
    from its left, where it converges monotonically.  A point on the plane of the shortest axis
    (where the root may not exist) gets the radial projection (the caller's projection goes on
    from there)."""
    if isinstance(surface, Ellipse):
        axes = np.array([surface.a, surface.b])
    else:
        axes = np.asarray(surface.semi_axes, dtype=float)
    dim = axes.size
    Q = P[:, :dim]
    a2 = axes**2
    j = int(np.argmin(axes))
    mu = -a2[j] + axes[j] * np.abs(Q[:, j])  # F(μ0) ≥ 0
    ok = np.abs(Q[:, j]) > 1e-12 * axes[j]
    for _ in range(PROJECTION_ITERATIONS * 2):
        w = axes * Q / (a2 + mu[:, None])
        F = np.einsum("ki,ki->k", w, w) - 1.0
        dF = -2.0 * np.einsum("ki,ki->k", w * w, 1.0 / (a2 + mu[:, None]))
        with np.errstate(all="ignore"):
            step = np.where(ok, -F / dF, 0.0)
        mu = mu + step
        if np.all(np.abs(step) <= PROJECTION_TOL * a2.max()):
            break
    x = surface.radial_projection(P)
    x[ok, :dim] = a2 * Q[ok] / (a2 + mu[ok, None])
    return x


def _inverse_axes(surface: Surface) -> np.ndarray | None:
    """1 / a_i per world axis, shape (3,) [1/m] (an ellipse's z: 0), for an ellipse or an
    ellipsoid, else None."""
    if isinstance(surface, Ellipse):
        return np.array([1.0 / surface.a, 1.0 / surface.b, 0.0])
    if type(surface) is Ellipsoid:
        return 1.0 / np.asarray(surface.semi_axes, dtype=float)
    return None


def _nearest_multiplier(surface: Surface) -> float | None:
    """−min a_i² (with a small relative margin) for an ellipse or an ellipsoid, else None."""
    if isinstance(surface, Ellipse):
        axes = np.array([surface.a, surface.b])
    elif isinstance(surface, Ellipsoid):
        axes = np.asarray(surface.semi_axes, dtype=float)
    else:
        return None
    return -float(np.min(axes)) ** 2 * (1.0 - 1e-9)


def _segment_search(surface: Surface, A: np.ndarray, B: np.ndarray) -> SegmentDistance:
    """The safeguarded nested search of :func:`segment_distances`: a Newton iteration over t,
    bracketed, with a full projection (:func:`point_distances`) of every trial point."""
    E = B - A
    k = A.shape[0]
    L = _size(surface)
    e2 = np.einsum("ki,ki->k", E, E)
    lo, hi = np.zeros(k), np.ones(k)
    d0 = point_distances(surface, A)
    d1 = point_distances(surface, B)
    s0 = np.einsum("ki,ki->k", d0.n, E)
    s1 = np.einsum("ki,ki->k", d1.n, E)
    t = np.where(s0 >= 0.0, 0.0, np.where(s1 <= 0.0, 1.0, 0.5))
    interior = (s0 < 0.0) & (s1 > 0.0) & (e2 > 0.0)
    x = surface.radial_projection(A + t[:, None] * E)
    tol = SEGMENT_TOL * L
    for _ in range(SEGMENT_ITERATIONS):
        if not interior.any():
            break
        idx = np.flatnonzero(interior)
        pdist = point_distances(surface, A[idx] + t[idx, None] * E[idx], hessian=True,
                                x0=x[idx])
        x[idx] = pdist.x
        g1 = np.einsum("ki,ki->k", pdist.n, E[idx])
        g2 = np.einsum("ki,kij,kj->k", E[idx], pdist.H, E[idx])
        ti = t[idx]
        lo[idx] = np.where(g1 < 0.0, ti, lo[idx])
        hi[idx] = np.where(g1 > 0.0, ti, hi[idx])
        with np.errstate(all="ignore"):
            tn = ti - g1 / g2
        bis = 0.5 * (lo[idx] + hi[idx])
        tn = np.where(np.isfinite(tn) & (tn >= lo[idx]) & (tn <= hi[idx]), tn, bis)
        conv = (np.abs(tn - ti) * np.sqrt(e2[idx]) <= tol) | (g1 == 0.0)
        t[idx] = np.where(g1 == 0.0, ti, tn)
        interior[idx[conv]] = False
    P = A + t[:, None] * E
    x = np.where((t <= 0.0)[:, None], d0.x, np.where((t >= 1.0)[:, None], d1.x, x))
    pdist = point_distances(surface, P, x0=x)
    n = pdist.n
    return SegmentDistance(pdist.d, (1.0 - t)[:, None] * n, t[:, None] * n, t, pdist.exact,
                           pdist.x)


def _clamp(v):
    return np.clip(v, 0.0, 1.0)


def segment_pair_distances(A1, B1, A2, B2) -> SegmentPairDistance:
    """Distance between segments A1_i-B1_i and A2_i-B2_i (shapes (k, 3) [m]), the closest
    points' parameters and the distance's gradients (module doc).  Degenerate segments (a
    point) are allowed; a pair that intersects gets the gradient along d1 × d2 (or any
    direction normal to both)."""
    A1, B1, A2, B2 = (np.asarray(v, dtype=float).reshape(-1, 3) for v in (A1, B1, A2, B2))
    d1, d2, r = B1 - A1, B2 - A2, A1 - A2
    a = np.einsum("ki,ki->k", d1, d1)
    e = np.einsum("ki,ki->k", d2, d2)
    f = np.einsum("ki,ki->k", d2, r)
    c = np.einsum("ki,ki->k", d1, r)
    b = np.einsum("ki,ki->k", d1, d2)
    scale = np.maximum(np.maximum(a, e), 1e-300)
    eps = 1e-24 * scale
    pa, pe = a <= eps, e <= eps
    sa = np.where(pa, 1.0, a)
    se = np.where(pe, 1.0, e)
    denom = a * e - b * b
    with np.errstate(all="ignore"):
        s = np.where(denom > 1e-14 * a * e, _clamp((b * f - c * e) / np.where(denom > 0, denom,
                                                                              1.0)), 0.0)
        t = (b * s + f) / se
        s = np.where(t < 0.0, _clamp(-c / sa), np.where(t > 1.0, _clamp((b - c) / sa), s))
        t = _clamp(t)
    # degenerate segments
    s = np.where(pa, 0.0, np.where(pe, _clamp(-c / sa), s))
    t = np.where(pa, np.where(pe, 0.0, _clamp(f / se)), np.where(pe, 0.0, t))
    C1 = A1 + s[:, None] * d1
    C2 = A2 + t[:, None] * d2
    D = C1 - C2
    dist = np.sqrt(np.einsum("ki,ki->k", D, D))
    u = D / np.where(dist > 0, dist, 1.0)[:, None]
    touching = dist <= 1e-15 * np.sqrt(scale)
    if touching.any():
        w = np.cross(d1[touching], d2[touching])
        wn = np.linalg.norm(w, axis=1)
        w = np.where(wn[:, None] > 0, w / np.where(wn > 0, wn, 1.0)[:, None], [1.0, 0.0, 0.0])
        u[touching] = w
    return SegmentPairDistance(dist, (1.0 - s)[:, None] * u, s[:, None] * u,
                               -(1.0 - t)[:, None] * u, -t[:, None] * u, s, t)
