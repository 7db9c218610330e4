"""Feasible means verified: re-evaluate every constraint of a grasp from scratch (SPEC §1.5).

This module does not reuse the NLP's residuals or its scaling.  From a grasp (palm pose, the
three configurations and the surface parameters) it recomputes, in physical units, the contact
points and normals, the spring forces, the wrenches and torques, and measures each constraint's
violation in the natural unit of *that* grasp:

- lengths by the object's largest semi-axis ``L``;
- forces (equilibrium, friction cones) by the grasp's largest contact force, moments by that
  force times ``L``;
- torques (controllability, torque bounds) by the grasp's largest joint torque;
- angles (normal alignment, joint limits) in radians, as they are;
- with ``contacts.stability_margin``: the grasp stiffness's smallest eigenvalue in its own
  natural unit (:mod:`kinegrasp_cli.stability`), which must exceed the margin.

The friction cones are those of ``model.mu`` (and ``nu``): the stated friction shrunk by the
friction margin.  ``friction_usage`` reports how much of the *stated* friction each contact
uses, and ``stability`` the grasp stiffness's smallest eigenvalue, for every grasp.

``max_violation`` is the largest of them; a grasp is feasible when it is at most the tolerance.
NaN anywhere makes it infinite.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .geometry import so3_log
from .model import Kinestatic
from .stability import grasp_stiffness, load_violations, loaded_equilibria, supported
from .settings import DEFAULT_MODEL_SETTINGS


class Grasp(NamedTuple):
    """A candidate grasp in physical units.

    palm_pose: shape (4, 4), X_WH.  q_touch, q_grasp, q_ref: shape (m,) [rad].
    gamma: list of n arrays, shape (a_c,) surface parameters of each contact.
    """

    palm_pose: np.ndarray
    q_touch: np.ndarray
    q_grasp: np.ndarray
    q_ref: np.ndarray
    gamma: tuple[np.ndarray, ...]


class Verification(NamedTuple):
    """What a grasp does, and how far it is from feasible.

    violations: per constraint group, the largest violation in natural units (see module doc).
    contact_points, contact_normals, fingertip_points_grasp: shape (n, 3), world.
    contact_wrenches: shape (n, 6), world, applied by each finger on the object,
        [force [N], moment about s(γ_c) [N·m]].
    contact_forces_local: shape (n, 3), (f_n, |f_t|, f_τ) [N, N, N·m].
    joint_torques: shape (m,) [N·m], K_q (q^r − q^g).
    friction_usage: shape (n,), the friction each contact uses over the stated friction
        (PCWF |f_t| / (μ f_n); SF (|f_t| / μ + |f_τ| / ν) / f_n; PC 0); inf where f_n ≤ 0.
    stability: the grasp stiffness's smallest eigenvalue in natural units (> 0: stable), or
        None where it is not modelled (SF contacts) or not finite.
    """

    max_violation: float
    violations: dict[str, float]
    contact_points: np.ndarray
    contact_normals: np.ndarray
    fingertip_points_grasp: np.ndarray
    contact_wrenches: np.ndarray
    contact_forces_local: np.ndarray
    joint_torques: np.ndarray
    friction_usage: np.ndarray
    stability: float | None


def angles_between(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Angles [rad] between the rows of u and v (shape (k, 3) each), as atan2(|u × v|, u · v).

    (arccos of the dot product cannot resolve angles below sqrt(2 eps) = 2.1e-8 rad: it made
    every aligned grasp of Example 2 verify at 1.5e-8 to 3e-8 however exactly it was aligned,
    and a tolerance of 1e-10 verified 1 of 8 restarts instead of 7.)"""
    return np.arctan2(np.linalg.norm(np.cross(u, v), axis=1), np.sum(u * v, axis=1))


def _touch_violations(model: Kinestatic, grasp: Grasp, R: np.ndarray, t: np.ndarray, kt,
                      xt: np.ndarray, s: np.ndarray, mW: np.ndarray) -> dict[str, float]:
    """Feasibility of the touching configuration [1-4], the joint limits of q^t and q^g and the
    region bounds, in units of L (rad for alignment)."""
    hand, n, L = model.hand, model.n, model.L
    qt = np.asarray(grasp.q_touch, dtype=float)
    qg = np.asarray(grasp.q_grasp, dtype=float)
    viol = {"reach": float(np.max(np.abs(xt - s))) / L}
    if model.alignment:  # (a contact sphere: its contact on the hemisphere about u)
        rolling = hand.contact_radius > 0
        angle = angles_between(kt.u_HC @ R.T, mW)
        viol["align"] = float(np.max(np.where(rolling, np.maximum(angle - 0.5 * math.pi, 0.0),
                                              angle)))
    r = kt.p_HR @ R.T + t
    fingers = np.asarray(hand.chain_finger, dtype=int)
    depth = np.sum(mW[fingers] * (s[fingers] - r), axis=1)
    viol["nonpenetration"] = float(max(0.0, -np.min(depth))) / L if depth.size else 0.0
    if model.min_separation > 0 and n > 1:
        gaps = [float(np.linalg.norm(s[c] - s[d])) for c in range(n) for d in range(c + 1, n)]
        viol["separation"] = max(0.0, model.min_separation - min(gaps)) / L
    lo, hi = hand.lower, hand.upper
    viol["joint_limits"] = float(
        max(0.0, np.max(lo - qt), np.max(qt - hi), np.max(lo - qg), np.max(qg - hi))
    )
    viol["gamma_bounds"] = _region_violation(model, grasp.gamma)
    return viol


def verify_grasp(model: Kinestatic, grasp: Grasp) -> Verification:
    hand, surface = model.hand, model.surface
    n, L = model.n, model.L
    X = np.asarray(grasp.palm_pose, dtype=float)
    R, t = X[:3, :3], X[:3, 3]
    qt = np.asarray(grasp.q_touch, dtype=float)
    qg = np.asarray(grasp.q_grasp, dtype=float)
    qr = np.asarray(grasp.q_ref, dtype=float)
    viol: dict[str, float] = {}

    kt = hand.kinematics(qt)
    kg = hand.kinematics(qg)
    s = np.array([surface.points(np.asarray(g, dtype=float)) for g in grasp.gamma])
    mW = np.array([surface.normals(np.asarray(g, dtype=float)) for g in grasp.gamma])
    rolling = hand.contact_radius > 0
    if rolling.any():  # contact spheres: the points of the fingertips that touch
        kt, kg = _touched_points(hand.contact_radius, R, kt, kg, mW)
    xt = kt.p_HC @ R.T + t
    xg = kg.p_HC @ R.T + t

    viol.update(_touch_violations(model, grasp, R, t, kt, xt, s, mW))

    forces, local, torsion_moment = _spring_forces(model, R, kt, kg, xt, xg, mW)

    Fmax = float(np.max(np.linalg.norm(forces, axis=1)))
    tau = model.stiffness * (qr - qg)
    loaded = model.loaded
    tau_max = float(np.max(np.abs(tau[loaded]))) if loaded.any() else 0.0
    f_unit = Fmax if Fmax > 0 else math.inf
    t_unit = tau_max if tau_max > 0 else math.inf

    # Object equilibrium [9] (moments about the object origin).
    Fsum = forces.sum(axis=0)
    Msum = np.cross(s, forces).sum(axis=0) + torsion_moment.sum(axis=0)
    if model.planar:
        viol["equilibrium"] = max(float(np.max(np.abs(Fsum[:2]))) / f_unit, abs(Msum[2]) / (f_unit * L))
    else:
        viol["equilibrium"] = max(float(np.max(np.abs(Fsum))) / f_unit, float(np.max(np.abs(Msum))) / (f_unit * L))

    # Friction cones [10] (exact forms); a grasp that does not push at all is not prehensile.
    fn, ftn, ftau = local[:, 0], local[:, 1], local[:, 2]
    if model.contact_model == "PC":
        cone = -fn
    elif model.contact_model == "PCWF":
        cone = ftn - model.mu * fn
    else:
        cone = ftn / model.mu + np.abs(ftau) / model.nu - fn
    viol["friction"] = float(max(0.0, np.max(cone))) / f_unit if Fmax > 0 else math.inf

    # Force controllability [13]: K_q (q^r − q^g) = Σ_c J_c(q^g)^T W_c.
    tau_c = np.zeros(model.m)
    for c in range(n):
        tau_c += kg.J_HC[c].T @ (R.T @ forces[c])
        if model.torsion:
            tau_c += kg.Jw_HL[c].T @ (R.T @ torsion_moment[c])
    viol["controllability"] = float(np.max(np.abs(tau - tau_c))) / t_unit

    # Torque limits [15, 16] on the joints that carry load.
    at = np.abs(tau[loaded])
    viol["torque_upper"] = float(max(0.0, np.max(at - model.tau_upper[loaded], initial=0.0))) / t_unit
    viol["torque_lower"] = float(max(0.0, np.max(model.tau_lower[loaded] - at, initial=0.0))) / t_unit

    if hand.shapes:  # hand.geometry (docs/volumes.md)
        deflection = np.maximum(0.0, np.einsum("ci,ci->c", mW, xg - xt))
        viol.update(clearance_violations(model, R, t, qt, qg, deflection))

    usage = _friction_usage(model, fn, ftn, ftau)
    stability = None
    if supported(model) and Fmax > 0 and np.all(np.isfinite(forces)):
        stability = grasp_stiffness(model, grasp).smallest_eigenvalue
        stability = stability if math.isfinite(stability) else None
    if model.stability_margin is not None:
        viol["stability"] = (math.inf if stability is None
                             else max(0.0, model.stability_margin - stability))
    if model.spec.loads:
        viol["loads"] = (_loads_violation(model, grasp, R, float(np.mean(fn)))
                         if supported(model) and np.all(np.isfinite(forces)) else math.inf)

    values = np.array(list(viol.values()), dtype=float)
    finite_inputs = all(np.all(np.isfinite(a)) for a in (X, qt, qg, qr, s, mW, forces, tau))
    max_violation = float(np.max(values)) if finite_inputs and np.all(np.isfinite(values)) else math.inf

    wrenches = np.zeros((n, 6))
    wrenches[:, :3] = forces
    wrenches[:, 3:] = torsion_moment  # moment about s(γ_c): only the torsional part
    return Verification(
        max_violation=max_violation,
        violations=viol,
        contact_points=s,
        contact_normals=mW,
        fingertip_points_grasp=xg,
        contact_wrenches=wrenches,
        contact_forces_local=local,
        joint_torques=tau,
        friction_usage=usage,
        stability=stability,
    )


# The clearance check samples the object's surface (parametrically, roughly uniform by area) and
# the shapes' segments, then refines around the closest sample twice on a finer local grid
# (ModelSettings.clearance_samples, segment_samples).
_SAMPLES = DEFAULT_MODEL_SETTINGS


def _segment_point_distances(A, B, S):
    """Distances of points S (N, 3) to segments A_i-B_i (k, 3): shape (k, N) [m]."""
    E = B - A
    e2 = np.maximum(np.einsum("ki,ki->k", E, E), 1e-300)
    t = np.clip(np.einsum("kni,ki->kn", S[None] - A[:, None], E) / e2[:, None], 0.0, 1.0)
    return np.linalg.norm(S[None] - A[:, None] - t[..., None] * E[:, None], axis=2)


def _object_distances(surface, A, B, radius):
    """Sampled clearance of capsules (ends A, B (k, 3), radius (k,)) to the object [m]: the
    least distance from a surface sample to the segment minus the radius, refined around
    the best sample; a segment point inside the object counts as at least its radius plus its
    radial depth inside."""
    rng = np.random.default_rng(0)
    N = _SAMPLES.clearance_samples // (5 if surface.planar else 1)
    G = surface.sample_gammas(rng, N)
    d = _segment_point_distances(A, B, surface.points(G))
    best = G[np.argmin(d, axis=1)]
    out = d.min(axis=1)
    h = (2.0 * np.pi / N) * 4 if surface.planar else np.sqrt(4.0 * np.pi / N) * 3
    for _ in range(3):
        if surface.planar:
            offs = np.linspace(-h, h, 41)[:, None]
        else:
            u = np.linspace(-h, h, 21)
            offs = np.stack(np.meshgrid(u, u), axis=-1).reshape(-1, 2)
        for i in range(A.shape[0]):
            Gi = best[i] + offs
            di = _segment_point_distances(A[i:i + 1], B[i:i + 1], surface.points(Gi))[0]
            j = int(np.argmin(di))
            if di[j] < out[i]:
                out[i], best[i] = di[j], Gi[j]
        h /= 10.0
    out = out - radius
    T = np.linspace(0.0, 1.0, _SAMPLES.segment_samples)
    P = A[:, None] + T[None, :, None] * (B - A)[:, None]
    F = surface.implicit(P)
    depth = np.linalg.norm(P - surface.radial_projection(P), axis=2)
    inside = np.where(F < 0.0, -(radius[:, None] + depth), np.inf).min(axis=1)
    return np.minimum(out, inside)


def _pair_distances(A1, B1, A2, B2):
    """Sampled distances between segment pairs (k, 3) each, refined twice locally [m]."""
    k = A1.shape[0]
    out = np.full(k, np.inf)
    T = np.linspace(0.0, 1.0, _SAMPLES.segment_samples)
    for i in range(k):
        lo1 = lo2 = 0.0
        w = 1.0
        for _ in range(3):
            t1 = np.clip(lo1 + w * T, 0.0, 1.0)
            t2 = np.clip(lo2 + w * T, 0.0, 1.0)
            P1 = A1[i] + t1[:, None] * (B1[i] - A1[i])
            P2 = A2[i] + t2[:, None] * (B2[i] - A2[i])
            D = np.linalg.norm(P1[:, None] - P2[None], axis=2)
            a, b = np.unravel_index(int(np.argmin(D)), D.shape)
            out[i] = min(out[i], float(D[a, b]))
            w_new = 8.0 * w / (_SAMPLES.segment_samples - 1)
            lo1, lo2 = t1[a] - 0.5 * w_new, t2[b] - 0.5 * w_new
            w = w_new
    return out


def clearance_violations(model: Kinestatic, R: np.ndarray, t: np.ndarray, qt: np.ndarray,
                         qg: np.ndarray, deflection: np.ndarray) -> dict[str, float]:
    """The clearance of hand.geometry's shapes, sampled (not the NLP's projection), in units
    of L: ``clearance_object`` (every shape at q^t, a fingertip shape down to
    −FINGERTIP_ALLOWANCE r; at q^g every shape, a fingertip shape down to that plus its
    contact's normal spring deflection, shape (n,) [m]) and ``clearance_fingers`` (pairs of
    shapes on different fingers and palm-finger pairs, at q^t and q^g, a fingertip shape at
    q^g allowed its deflection)."""
    from .hand import FINGERTIP_ALLOWANCE
    hand, surface, L = model.hand, model.surface, model.L
    shapes = hand.shapes
    margin = model.spec.hand.geometry.margin
    radius = np.array([sh.radius for sh in shapes])
    tip = np.array([sh.fingertip for sh in shapes])
    finger = np.array([sh.finger for sh in shapes])
    worst_obj = worst_ff = 0.0
    k = len(shapes)
    # every pair of shapes on different fingers, and every palm-finger pair but those the
    # finger's base joins by construction (HandModel.palm_joined_pairs)
    joined = {tuple(p) for p in hand.palm_joined_pairs(margin)}
    pairs = [(i, j) for i in range(k) for j in range(i + 1, k)
             if finger[i] != finger[j] and (i, j) not in joined]
    for c, q in enumerate((qt, qg)):
        P, _ = hand.shape_points(q, jacobians=False)
        W = P @ R.T + t
        A, B = W[:k], W[k:]
        D = _object_distances(surface, A, B, radius)
        allowed = np.where(tip, -FINGERTIP_ALLOWANCE * radius, margin)
        if c == 1:
            allowed = np.where(tip, allowed - deflection[np.maximum(finger, 0)], allowed)
        worst_obj = max(worst_obj, float(np.max(allowed - D, initial=0.0)))
        if pairs:
            i, j = np.array(pairs).T
            Dp = _pair_distances(A[i], B[i], A[j], B[j]) - radius[i] - radius[j]
            allowed = np.full(len(pairs), margin)
            if c == 1:  # a fingertip shape where its spring's deflection puts it (as above)
                allowed = (allowed - np.where(tip[i], deflection[np.maximum(finger[i], 0)], 0.0)
                           - np.where(tip[j], deflection[np.maximum(finger[j], 0)], 0.0))
            worst_ff = max(worst_ff, float(np.max(allowed - Dp, initial=0.0)))
    return {"clearance_object": worst_obj / L, "clearance_fingers": worst_ff / L}


def _loads_violation(model: Kinestatic, grasp: Grasp, R: np.ndarray, mean_fn: float) -> float:
    """The worst violation, over the problem's loads, of the grasp's loaded equilibria
    (:func:`kinegrasp_cli.stability.loaded_equilibria`): friction within the stated μ and
    the upper torque bounds, each in its natural unit; infinite where one finds none."""
    wrenches = []
    for load in model.spec.loads:
        F, M = np.asarray(load.force, dtype=float), np.asarray(load.moment, dtype=float)
        if load.relative:  # in units of the grasp's mean normal force (moments: times L)
            F, M = F * mean_fn, M * mean_fn * model.L
        if load.frame == "palm":
            F, M = R @ F, R @ M
        wrenches.append(np.concatenate([F, M]))
    states = loaded_equilibria(model, grasp, np.array(wrenches))
    return max(max(load_violations(model, grasp, st).values()) for st in states)


def _region_violation(model: Kinestatic, gamma) -> float:
    """How far any contact's γ is outside its region (bounds or fixed point) [rad]."""
    worst = 0.0
    for c, g in enumerate(gamma):
        g = np.asarray(g, dtype=float)
        if model.gamma_fixed[c] is not None:
            worst = max(worst, float(np.max(np.abs(g - model.gamma_fixed[c]), initial=0.0)))
            continue
        b = model.gamma_bounds[c]
        finite = np.isfinite(b)
        below = np.where(finite[:, 0], b[:, 0] - g, -np.inf)
        above = np.where(finite[:, 1], g - b[:, 1], -np.inf)
        worst = max(worst, float(np.max(np.concatenate([below, above, [0.0]]))))
    return worst


def _touched_points(radius: np.ndarray, R: np.ndarray, kt, kg, mW: np.ndarray):
    """Contact spheres (SPEC §7): kt and kg with p_HC the point of each fingertip that touches
    and J_HC its Jacobian (fixed contact points as they are).  A sphere of radius ρ centred at
    the hand's contact point touches where its outward normal is the object's inward normal m
    at s(γ): at c + ρ m, the offset ρ (R R^t_HL)ᵀ m from c in the link frame; the springs
    and the torques act at that link point, at q^t and at q^g."""
    off_L = np.array([radius[c] * (R @ kt.R_HL[c]).T @ mW[c] for c in range(len(radius))])

    def at(kin):
        off = np.einsum("cij,cj->ci", kin.R_HL, off_L)  # palm frame
        J = kin.J_HC - np.cross(off[:, :, None], kin.Jw_HL, axis=1)  # v = J dq − off × ω
        return kin._replace(p_HC=kin.p_HC + off, J_HC=J)

    return at(kt), at(kg)


def _spring_forces(model: Kinestatic, R: np.ndarray, kt, kg, xt: np.ndarray, xg: np.ndarray,
                   mW: np.ndarray):
    """The contact springs [5-8]: the fingertip point's displacement between touch and grasp.

    Returns (forces (n, 3) world [N], local (n, 3) (f_n, |f_t|, f_τ), torsional moments (n, 3)
    world [N·m]), each applied by the finger on the object."""
    n = model.n
    k_n, k_t, k_tor = model.k_contact
    forces = np.zeros((n, 3))
    local = np.zeros((n, 3))
    torsion_moment = np.zeros((n, 3))
    for c in range(n):
        D = xg[c] - xt[c]
        dn = float(mW[c] @ D)
        Dt = D - dn * mW[c]
        fn = k_n * dn
        ft = k_t * Dt if model.contact_model != "PC" else np.zeros(3)
        forces[c] = fn * mW[c] + ft
        ftau = 0.0
        if model.torsion:
            Rt = R @ kt.R_HL[c]
            Rg = R @ kg.R_HL[c]
            axis = np.array([0.0, 0.0, 1.0]) if model.planar else mW[c]
            ftau = k_tor * float(axis @ so3_log(Rg @ Rt.T))
            torsion_moment[c] = ftau * axis
        local[c] = (fn, float(np.linalg.norm(ft)), ftau)
    return forces, local, torsion_moment


def _friction_usage(model: Kinestatic, fn: np.ndarray, ftn: np.ndarray,
                    ftau: np.ndarray) -> np.ndarray:
    """Per contact, the share of the stated friction cone the force uses (see Verification)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        if model.contact_model == "PC":
            used = np.zeros_like(fn)
        elif model.contact_model == "PCWF":
            used = ftn / (model.mu_stated * fn)
        else:
            used = (ftn / model.mu_stated + np.abs(ftau) / model.nu_stated) / fn
    return np.where(fn > 0, used, math.inf)
