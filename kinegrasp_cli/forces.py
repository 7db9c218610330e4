"""Contact forces of a restart's rigid stages, and the compliant seed built from them.

The squeeze's start forces (:func:`initial_forces`), the torque signs and the least-energy
balancing forces at a touching configuration (:func:`torque_signs_and_forces`,
:func:`least_energy_forces`), the rigid stage's force unit (:func:`force_unit`), the friction a
contact geometry needs (:func:`friction_demand`) and the compliant (q^g, q^r) consistent with
given forces (:func:`compliant_seed`).  Forces are world vectors [N], shape (n, 3).
"""

from __future__ import annotations

import math

import numpy as np

from .geometry import skew
from .lsq import box_levenberg_marquardt
from .model import Kinestatic
from .problem import GraspNLP
from .settings import DEFAULT_SETTINGS, SolverSettings
from .sqp import slsqp


def initial_forces(model: Kinestatic, nlp: GraspNLP, y: np.ndarray) -> np.ndarray:
    """Squeezing contact forces for a touching configuration, shape (n, 3), world [N].

    The least-squares forces that balance the object best with unit total normal force and
    small tangential parts, clipped into the friction cones, then scaled so that the joint
    torques at q^t fall inside [τ^l, τ^u].
    """
    hand, lay, n, m = model.hand, nlp.layout, model.n, model.m
    R = nlp.palm_rotation(y)
    kt = nlp.touched(y, hand.kinematics(y[lay.qt]))  # (contact spheres: the touched points)
    gam = nlp.gammas(y)
    s = np.array([model.surface.points(np.asarray(g, dtype=float)) for g in gam])
    mW = np.array([model.surface.normals(np.asarray(g, dtype=float)) for g in gam])
    pc = model.contact_model != "PC"
    L = model.L

    # min |ΣF|² + |Σ s×F|²/L² + ρ Σ|F_t|²  s.t.  Σ m_c·F_c = n
    rows = [np.hstack([np.eye(3)] * n) * 10.0, np.hstack([skew(s[c]) for c in range(n)]) * (10.0 / L)]
    rho = 1.0 if pc else 1e6
    for c in range(n):
        P = np.zeros((3, 3 * n))
        P[:, 3 * c:3 * c + 3] = np.eye(3) - np.outer(mW[c], mW[c])
        rows.append(P * math.sqrt(rho))
    A = np.vstack(rows)
    C = np.concatenate(list(mW))[None, :]
    KKT = np.block([[A.T @ A, C.T], [C, np.zeros((1, 1))]])
    rhs = np.zeros(3 * n + 1)
    rhs[-1] = float(n)
    F = np.linalg.lstsq(KKT, rhs, rcond=None)[0][: 3 * n].reshape(n, 3)
    for c in range(n):
        fn = max(float(F[c] @ mW[c]), 0.2)
        ft = F[c] - (F[c] @ mW[c]) * mW[c]
        lim = 0.8 * model.mu * fn if pc else 0.0
        nt = float(np.linalg.norm(ft))
        if nt > lim:
            ft *= lim / max(nt, 1e-300)
        F[c] = fn * mW[c] + ft

    tau_unit = np.zeros(m)
    for c in range(n):
        tau_unit += kt.J_HC[c].T @ (R.T @ F[c])
    loaded = model.loaded
    at = np.abs(tau_unit[loaded])
    at = np.maximum(at, 1e-9 * max(float(at.max(initial=0.0)), 1e-300))
    lo_scale = float(np.max(model.tau_lower[loaded] / at, initial=0.0))
    hi_scale = float(np.min(model.tau_upper[loaded] / at, initial=np.inf))
    if lo_scale > 0:
        scale = min(1.3 * lo_scale, 0.8 * hi_scale) if np.isfinite(hi_scale) else 1.3 * lo_scale
    elif np.isfinite(hi_scale):
        scale = 0.3 * hi_scale
    else:
        scale = model.tau0 / float(np.max(at))
    return F * scale


def set_forces(nlp: GraspNLP, y: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Write world contact forces (n, 3) into the rigid stage's force block of ``y``."""
    y = y.copy()
    lay, d = nlp.layout, nlp.dpos
    mW = None
    for c, sl in enumerate(lay.force):
        if nlp.model.contact_model == "PC":
            if mW is None:
                mW = [nlp.surface.normals(np.asarray(g, dtype=float)) for g in nlp.gammas(y)]
            y[sl.start] = float(F[c] @ mW[c])
        else:
            y[sl.start:sl.start + d] = F[c, :d]
    return y


def forces_of(nlp: GraspNLP, y: np.ndarray) -> np.ndarray:
    """World contact forces (n, 3) held in the rigid stage's force block of ``y``."""
    lay, d = nlp.layout, nlp.dpos
    F = np.zeros((nlp.model.n, 3))
    for c, sl in enumerate(lay.force):
        if nlp.model.contact_model == "PC":
            g = nlp.gammas(y)[c]
            F[c] = y[sl.start] * nlp.surface.normals(np.asarray(g, dtype=float))
        else:
            F[c, :d] = y[sl.start:sl.start + d]
    return F


def friction_demand(nlp: GraspNLP, y: np.ndarray) -> float:
    """max_c |f_t| / f_n of the rigid stage's forces in ``y``: the friction the grasp needs."""
    F = forces_of(nlp, y)
    # (the squeeze asks at every evaluation: the NLP's few-point path, cheaper here than the
    # batched array code of surface.normals)
    mW = nlp.surface_points(y).m
    fn = np.sum(F * mW, axis=1)
    ft = np.linalg.norm(F - fn[:, None] * mW, axis=1)
    with np.errstate(over="ignore"):  # a contact that does not push needs infinite friction
        return float(np.max(ft / np.maximum(fn, 1e-300)))


def torque_signs_and_forces(model: Kinestatic, nlp: GraspNLP, y: np.ndarray):
    """Signs of the loaded joints' torques under the rigid forces in ``y`` and those forces
    scaled so that every loaded joint meets its lower bound with margin (within the upper).

    Returns (signs (m,) as a tuple, forces (n, 3)).
    """
    lay = nlp.layout
    R = nlp.palm_rotation(y)
    kt = nlp.touched(y, model.hand.kinematics(y[lay.qt]))
    F = forces_of(nlp, y)
    tau = sum(kt.J_HC[c].T @ (R.T @ F[c]) for c in range(model.n))
    signs = np.where(tau >= 0.0, 1.0, -1.0)
    loaded = model.loaded
    at = np.maximum(np.abs(tau[loaded]), 1e-12 * max(float(np.abs(tau).max()), 1e-300))
    scale = 1.5 * float(np.max(model.tau_lower[loaded] / at, initial=0.0))
    cap = 0.8 * float(np.min(model.tau_upper[loaded] / at, initial=np.inf))
    if scale <= 0.0:
        scale = min(1.0, cap) if np.isfinite(cap) else 1.0
    return tuple(signs), F * min(scale, cap)


def force_unit(model: Kinestatic, F: np.ndarray) -> float:
    """The rigid stage's force unit in F0 (:class:`GraspNLP`'s ``force_unit``): the root mean
    square of the start's contact forces F (n, 3), at least F0.

    In units of F0 the start forces of Example 2 are 20–45 (its lower torque bounds, over the
    SAH's short distal levers) while every other variable of z is of order 1, so SLSQP's
    identity first Hessian and phase 1's trust region would take steps in the forces that are
    tiny next to the rest (measurements: docs/speed.md).  The squeeze keeps F0.
    """
    rms = math.sqrt(float(np.mean(np.sum(F * F, axis=1)))) / model.F0
    return max(1.0, rms) if math.isfinite(rms) else 1.0


def least_energy_forces(model: Kinestatic, nlp: GraspNLP, y: np.ndarray, signs, F: np.ndarray,
                        settings: SolverSettings = DEFAULT_SETTINGS) -> np.ndarray:
    """The contact forces (n, 3), world [N], that balance the object at the touching
    configuration in ``y`` with the least joint energy ½ τᵀ K_q⁻¹ τ (τ = Σ J_c(q^t)ᵀ F_c):
    within ``energy_friction`` μ of the cones [10], each loaded joint's torque of sign
    ``signs`` at least ``energy_lower`` τ^l [16] and at most ``energy_upper`` τ^u [15]
    (:class:`~kinegrasp_cli.settings.SolverSettings`).

    A small convex problem in the forces alone (the geometry is held), solved by SLSQP from
    the forces ``F`` of :func:`torque_signs_and_forces`; F is returned when that fails (the
    bounds cannot all be met at this geometry: the rigid stage then moves it).  PCWF only
    (other contact models: F).  The compliant stage starts from these forces: its seed's
    energy halves (Examples 1 and 2; docs/speed.md).
    """
    if model.contact_model != "PCWF":
        return F
    lay, n, dims = nlp.layout, model.n, nlp.dpos
    R = nlp.palm_rotation(y)
    kt = nlp.touched(y, model.hand.kinematics(y[lay.qt], chains=False))
    gam = nlp.gamma_array(y)
    S, M = model.surface.points(gam), model.surface.normals(gam)
    F0, L, tau0 = model.F0, model.L, model.tau0
    # τ = A f and the object's wrench W f, over the forces' free components f (n·dims, in F0)
    A = np.concatenate([kt.J_HC[c].T @ R.T[:, :dims] for c in range(n)], axis=1) * (F0 / tau0)
    W = np.vstack([np.hstack([np.eye(3)[:, :dims]] * n),
                   np.hstack([skew(S[c])[:, :dims] / L for c in range(n)])])
    W = W[[0, 1, 5]] if model.planar else W
    Md = M[:, :dims]
    loaded = np.flatnonzero(model.loaded)
    lower = loaded[model.tau_lower[loaded] > 0]
    upper = loaded[np.isfinite(model.tau_upper[loaded])]
    sg = np.asarray(signs, dtype=float)
    # linear torque rows G f ≥ h: the lower bounds, then ∓ the upper ones
    G = np.vstack([sg[lower, None] * A[lower], -A[upper], A[upper]])
    h = np.concatenate([settings.energy_lower * model.tau_lower[lower],
                        -settings.energy_upper * model.tau_upper[upper],
                        -settings.energy_upper * model.tau_upper[upper]]) / tau0
    Kinv = float(np.min(model.stiffness)) / model.stiffness  # energy in τ0² / min K
    mu, eps = settings.energy_friction * model.mu, 1e-3

    def energy(f):
        tau = A @ f
        return 0.5 * float(tau @ (Kinv * tau)), (Kinv * tau) @ A

    def cones(f):
        Fc = f.reshape(n, dims)
        fn = np.sum(Fc * Md, axis=1)
        Ft = Fc - fn[:, None] * Md
        sq = np.sqrt(np.sum(Ft * Ft, axis=1) + eps**2)
        J = np.zeros((n, n * dims))
        for c in range(n):
            J[c, c * dims:(c + 1) * dims] = mu * Md[c] - Ft[c] / sq[c]
        return mu * fn - sq, J

    f0 = (F[:, :dims] / F0).reshape(-1)
    unbounded = np.full(f0.size, np.inf)
    res = slsqp(lambda f: energy(f)[0], lambda f: energy(f)[1], f0, -unbounded, unbounded,
                lambda f: W @ f, lambda f: W,
                lambda f: np.concatenate([cones(f)[0], G @ f - h]),
                lambda f: np.vstack([cones(f)[1], G]),
                maxiter=settings.energy_iterations, ftol=1e-10)
    f = np.asarray(res.x, dtype=float)
    ok = (np.all(np.isfinite(f)) and float(np.max(np.abs(W @ f), initial=0.0)) <= 1e-9
          and float(np.min(np.concatenate([cones(f)[0], G @ f - h]), initial=0.0)) >= -1e-9
          and energy(f)[0] < energy(f0)[0])
    if not ok:
        return F
    out = np.zeros((n, 3))
    out[:, :dims] = f.reshape(n, dims) * F0
    return out


def compliant_seed(model: Kinestatic, nlp: GraspNLP, y: np.ndarray, F: np.ndarray,
                   settings: SolverSettings = DEFAULT_SETTINGS) -> np.ndarray:
    """(q^g, q^r) consistent with contact forces F (n, 3) at a touching configuration.

    Inverts the contact springs for the fingertip displacements, solves the finger IK for q^g
    (damped Gauss-Newton within the joint limits) and sets q^r = q^g + K_q⁻¹ Σ J^T W with the
    forces the achieved displacements produce.
    """
    hand, lay, n, m = model.hand, nlp.layout, model.n, model.m
    R = nlp.palm_rotation(y)
    qt = y[lay.qt]
    kt0 = hand.kinematics(qt)
    kt = nlp.touched(y, kt0)  # (contact spheres: the touched points, carried to q^g below)
    mW = np.array([model.surface.normals(np.asarray(g, dtype=float)) for g in nlp.gammas(y)])
    k_n, k_t, _ = model.k_contact
    pc = model.contact_model != "PC"
    L = model.L
    D = np.zeros((n, 3))
    for c in range(n):
        fn = float(F[c] @ mW[c])
        ft = F[c] - fn * mW[c]
        D[c] = (fn / k_n) * mW[c] + (ft / k_t if pc and k_t > 0 else 0.0)
    # Where they are out of the finger's reach (Example 1: the springs want 9 mm on fingers
    # 25 mm long), the nearest reachable point; phase 1 repairs the rest.
    touched = None if kt is kt0 else (lambda k: nlp.touched(y, k, kt0))
    qg = fingertip_ik(hand, qt, kt.p_HC + D @ R, L, settings.ik_nfev,  # palm: p^t + R^T Δ
                      touched)
    kg = hand.kinematics(qg, chains=False)
    kg = kg if touched is None else touched(kg)
    tau = np.zeros(m)
    for c in range(n):
        Dw = R @ (kg.p_HC[c] - kt.p_HC[c])
        dn = float(mW[c] @ Dw)
        Fc = k_n * dn * mW[c] + (k_t * (Dw - dn * mW[c]) if pc else 0.0)
        tau += kg.J_HC[c].T @ (R.T @ Fc)
    y = y.copy()
    y[lay.qg] = qg
    y[lay.qr] = qg + tau / model.stiffness
    return y


def fingertip_ik(hand, q0: np.ndarray, target: np.ndarray, L: float,
                 max_nfev: int = DEFAULT_SETTINGS.ik_nfev, touched=None) -> np.ndarray:
    """Joint configuration whose contact points are nearest ``target`` (n, 3, palm frame) [m],
    within the joint limits, from ``q0`` (m,), shape (m,).  touched: None, or a map of the
    hand's kinematics to those of the points that touched (contact spheres,
    :meth:`GraspNLP.touched`).

    Box Levenberg-Marquardt (:mod:`kinegrasp_cli.lsq`), to 1e-9 L.  (Its predecessor, undamped
    Gauss-Newton steps, settled into a two-cycle 4-6 mm from Example 1's targets.)
    """

    def fun(q):
        k = hand.kinematics(q, chains=False)
        k = k if touched is None else touched(k)
        return (k.p_HC - target).reshape(-1), k.J_HC.reshape(-1, q.size)

    return box_levenberg_marquardt(fun, q0, hand.lower, hand.upper, max_nfev=max_nfev,
                                   cost_tol=0.5 * (1e-9 * L) ** 2).x


def seed_forces(model: Kinestatic, nlp: GraspNLP, y: np.ndarray) -> np.ndarray:
    """A compliant (q^g, q^r) seed directly from a touching configuration (no rigid stage)."""
    return compliant_seed(model, nlp, y, initial_forces(model, nlp, y))


def squeeze_friction(mu: float) -> float:
    """The friction coefficient the squeeze allows for a problem's μ: loosened to max(2μ, 1), so
    that a contact geometry's demand is measured even where it exceeds μ."""
    return max(2.0 * mu, 1.0)


def demand_at_ceiling(demand: float, mu: float,
                      settings: SolverSettings = DEFAULT_SETTINGS) -> bool:
    """Whether a squeeze's friction demand is only the bound its loosened cone sets: a squeeze
    that ends at the friction it allows (within ``settings.demand_at_ceiling``; its equilibrium
    then sits on the loosened cone) measured only a lower bound of its geometry's demand."""
    return bool(demand >= (1.0 - settings.demand_at_ceiling) * squeeze_friction(mu))


__all__ = ["compliant_seed", "demand_at_ceiling", "fingertip_ik", "force_unit", "forces_of",
           "friction_demand", "initial_forces", "least_energy_forces", "seed_forces",
           "set_forces", "squeeze_friction", "torque_signs_and_forces"]
