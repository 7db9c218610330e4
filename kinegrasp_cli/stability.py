"""Grasp stiffness and stability of a compliant grasp (Cutkosky & Kao 1989; Bicchi 1995).

The mechanism the kinestatic model describes: the palm fixed at ``X_WH``; every joint a servo
spring ``K_q`` about ``q^r``; at each contact a spring between the fingertip point ``x_c(q)``
and the material point ``s_c`` of the object it touched, of world stiffness
``K_c = k_t I + (k_n − k_t) m_c m_cᵀ`` (PC: ``k_n m_c m_cᵀ``), which turns with the object.
Displace the object rigidly by ``u = (δp, δφ)`` (translation, rotation vector, about the object
origin); its potential is

    V(u, q) = Σ_c ½ e_cᵀ K_c e_c + ½ (q − q^r)ᵀ K_q (q − q^r),
    e_c = R(δφ)ᵀ (x_c(q) − δp) − s_c,

and at the grasp (u = 0, q = q^g) its gradient is the model's equilibrium [9] and
controllability [13] (for k_n = k_t exactly; otherwise the springs' own moments D_c × f_c are
left over, which the model leaves out).  With f_c = K_c (x_c − s_c) the force finger c applies,
J_c its world point Jacobian and ``H_c`` the second derivatives of x_c, the Hessian is

    V_qq = K_q + Σ J_cᵀ K_c J_c + Σ_c f_c · H_c           (the preload's geometric stiffness)
    V_pp = Σ K_c            V_pq = −Σ K_c J_c
    V_φq = Σ ([x_c]×ᵀ K_c J_c + [f_c]× J_c)
    V_pφ = Σ (−K_c [x_c]× + [f_c]×)
    V_φφ = Σ ([x_c]×ᵀ K_c [x_c]× + sym(f_c x_cᵀ) − (f_c · x_c) I)

(x_c at q^g).  The **grasp stiffness** is the object's stiffness with the joints free under their
servos, the Schur complement ``S = V_uu − V_uq V_qq⁻¹ V_qu``; the equilibrium is stable when
``V_qq`` and ``S`` are positive definite.  A fixed contact point is fastened to a point of the
object (a point fingertip cannot roll on it), so the contact curvature has no term of its own.

A **contact sphere** (SPEC §7; centre z_c(q), radius ρ_c) rolls.  Its tangential springs stay
on the fingertip point that touched at q^t, x_c = z_c + R_HL off_c (a link point,
:func:`touched_offsets`), and the object's point s_c, as the NLP's do; its normal spring acts
on the sphere's depth in the object, p_c = ρ_c − d(R_oᵀ (z_c − δp)) (d: the signed distance to
the surface, :func:`kinegrasp_cli.clearance.point_distances`):

    V_c = ½ k_t |(I − m_c m_cᵀ) e_c|² + ½ k_n p_c²         (PC: ½ k_n p_c²)

Rolling leaves the tangential springs unstretched to first order, while p follows the contact
point as it moves on both surfaces: ``∇²p`` carries the curvatures, about 1 / (ρ + R) for an
object radius of curvature R (Montana 1988).  Every term above holds for any energy of a point
g(R_oᵀ (x − δp)) with f = ∇g and K = ∇²g, so the depth springs add the same blocks at z_c with
``f = k_n p ∇p`` and ``K = k_n (∇p ∇pᵀ + p ∇²p)``.  At the NLP's grasp p equals m · e to second
order in the deflection, so the gradient there is the model's equilibrium to about 1e-3 of
F L (:attr:`GraspStiffness.gradient`).

Natural units: translations in L, rotations in rad, S divided by the grasp's largest contact
force times L.  ``smallest_eigenvalue`` is λ_min of that S when V_qq is positive definite, and
λ_min(V_qq) / (F_max L) (negative) when the fingers themselves buckle under the preload.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .clearance import point_distances
from .geometry import skews, so3_exp
from .model import Kinestatic


class GraspStiffness(NamedTuple):
    """The potential's Hessian at a grasp, and what it says about stability.

    hessian: shape (m + 6, m + 6) [SI], over y = (q, δp, δφ) (planar: the same, 6 kept).
    stiffness: shape (d, d), the grasp stiffness S over u ((δx, δy, δθ) planar, d = 3;
        (δp, δφ) spatial, d = 6) [N/m, N, N·m/rad].
    scaled: S in natural units (u as (δp / L, δφ), divided by F_max L), shape (d, d).
    smallest_eigenvalue: see the module doc (natural units; > 0 means stable).
    fingers_stable: V_qq positive definite.
    gradient: shape (m + 6,) [N·m, N, N·m], V's gradient at the grasp: 0 for fixed contact
        points (the model's equilibrium); with contact spheres, what their depth springs
        leave over (module doc).
    """

    hessian: np.ndarray
    stiffness: np.ndarray
    scaled: np.ndarray
    smallest_eigenvalue: float
    fingers_stable: bool
    gradient: np.ndarray


def supported(model: Kinestatic) -> bool:
    """Whether :func:`grasp_stiffness` models the problem's contacts: PC and PCWF, at fixed
    contact points or on contact spheres (rolling, module doc); not a soft finger's
    torsional spring."""
    return not model.torsion


def touched_offsets(model: Kinestatic, grasp, normals: np.ndarray) -> np.ndarray | None:
    """Each contact sphere's touched point c + ρ m as an offset from its centre in its link
    frame, ρ (R R^t_HL)ᵀ m_c, shape (n, 3) [m] (0 for a fixed contact point); None without
    contact spheres.  normals: the inward normals m_c, world, shape (n, 3)."""
    rho = np.asarray(model.hand.contact_radius, dtype=float)
    if not rho.any():
        return None
    R = np.asarray(grasp.palm_pose, dtype=float)[:3, :3]
    kt = model.hand.kinematics(np.asarray(grasp.q_touch, dtype=float), chains=False,
                               jacobians=False)
    return rho[:, None] * np.einsum("cji,cj->ci", R @ kt.R_HL, normals)


def _fastened(kin, off_L: np.ndarray | None):
    """kin with each contact point moved to the link point p_HC + R_HL off_L and its
    Jacobians (``J − [off]× Jw``, both the independent joints' and Pinocchio's) to match."""
    if off_L is None:
        return kin
    off = np.einsum("cij,cj->ci", kin.R_HL, off_L)  # palm frame
    S = skews(off)
    return kin._replace(p_HC=kin.p_HC + off, J_HC=kin.J_HC - S @ kin.Jw_HL,
                        Jj_HC=kin.Jj_HC - S @ kin.Jwj_HL)


def _object_dofs(model: Kinestatic) -> np.ndarray:
    """Indices of u in (δp, δφ) that the problem moves: planar (δx, δy, δθ), else all six."""
    return np.array([0, 1, 5]) if model.planar else np.arange(6)


def spring_matrices(model: Kinestatic, normals: np.ndarray) -> np.ndarray:
    """World stiffness K_c of each contact spring, shape (n, 3, 3) [N/m]; normals (n, 3)."""
    k_n, k_t, _ = model.k_contact
    mm = normals[:, :, None] * normals[:, None, :]
    if model.contact_model == "PC":
        return k_n * mm
    return k_t * np.eye(3) + (k_n - k_t) * mm


def _contacts(model: Kinestatic, gamma) -> tuple[np.ndarray, np.ndarray]:
    """The touch points s_c and inward normals m_c of a grasp's γ, shape (n, 3) each."""
    gam = [np.asarray(g, dtype=float) for g in gamma]
    return (np.array([model.surface.points(g) for g in gam]),
            np.array([model.surface.normals(g) for g in gam]))


def _rolling_springs(model: Kinestatic, normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The springs fastened at the touched points: K_c of :func:`spring_matrices`, with a
    contact sphere's normal part taken out (PC: nothing left), shape (n, 3, 3); and the
    contact spheres' mask, shape (n,) bool."""
    rolling = np.asarray(model.hand.contact_radius, dtype=float) > 0
    K = spring_matrices(model, normals)
    if rolling.any():
        k_n = model.k_contact[0]
        mm = normals[:, :, None] * normals[:, None, :]
        K[rolling] -= k_n * mm[rolling]
    return K, rolling


def _gaps(model: Kinestatic, z: np.ndarray, Ro: np.ndarray, hessian: bool):
    """Each contact sphere's penetration p = ρ − d(R_oᵀ z) of its centre z (world, relative to
    the object's origin; the object turned by Ro): p (k,) [m], ∇p (k, 3), ∇²p (k, 3, 3) [1/m]
    (None unless hessian), world axes, and whether every projection converged."""
    rho = np.asarray(model.hand.contact_radius, dtype=float)
    rho = rho[rho > 0]
    pd = point_distances(model.surface, z @ Ro, hessian=hessian)
    grad = -(pd.n @ Ro.T)
    H = None
    if hessian:
        H = -(Ro @ pd.H @ Ro.T)
        H = 0.5 * (H + np.swapaxes(H, 1, 2))
    return rho - pd.d, grad, H, bool(np.all(pd.exact))


def potential(model: Kinestatic, grasp, u: np.ndarray, q: np.ndarray) -> float:
    """V(u, q) [J] of the module doc, exactly (finite displacements).

    grasp: a :class:`kinegrasp_cli.verify.Grasp` (its palm pose, q^r and γ are used).
    u: shape (6,), (δp [m], δφ [rad]).  q: shape (m,), the joints [rad or m].
    """
    X = np.asarray(grasp.palm_pose, dtype=float)
    R, t = X[:3, :3], X[:3, 3]
    s, normals = _contacts(model, grasp.gamma)
    K, rolling = _rolling_springs(model, normals)
    kc = model.hand.kinematics(np.asarray(q, dtype=float), chains=False)
    kin = _fastened(kc, touched_offsets(model, grasp, normals))
    x = kin.p_HC @ R.T + t
    Ro = so3_exp(np.asarray(u[3:], dtype=float))
    e = (x - u[:3]) @ Ro - s  # rows: R_oᵀ (x_c − δp) − s_c
    dq = np.asarray(q, dtype=float) - np.asarray(grasp.q_ref, dtype=float)
    V = 0.5 * np.einsum("ci,ci->", e, (K @ e[:, :, None])[:, :, 0])
    if rolling.any():  # the normal springs on the spheres' depth in the object
        z = (kc.p_HC @ R.T + t)[rolling] - u[:3]
        p = _gaps(model, z, Ro, False)[0]
        V += 0.5 * model.k_contact[0] * float(p @ p)
    return float(V + 0.5 * dq @ (model.stiffness * dq))


class _State(NamedTuple):
    """The springs at one state: gradient and Hessian of V over (q, δp, δφ) about it.

    x: fingertip points, f: the forces the fingers apply, normals: the contacts' inward
    normals (a contact sphere's: at its centre's closest surface point), shape (n, 3), world,
    relative to the object's current origin.  gradient: shape (m + 6,); hessian:
    (m + 6, m + 6).  exact: every contact sphere's projection converged.
    """

    x: np.ndarray
    f: np.ndarray
    normals: np.ndarray
    gradient: np.ndarray
    hessian: np.ndarray
    exact: bool


def _point_terms(model: Kinestatic, R: np.ndarray, kin, x: np.ndarray, f: np.ndarray,
                 K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Gradient and Hessian over (q, δp, δφ) of Σ_c g_c(R_oᵀ (x_c(q) − δp)) at u = 0, for
    energies g_c of the points x_c of ``kin`` (world x, shape (n, 3)) with gradients f_c and
    Hessians K_c there (the module doc's formulas, which hold for any such g_c)."""
    m = model.m
    J = R @ kin.J_HC  # (n, 3, m), world
    Xs, Fs = skews(x), skews(f)  # [x_c]×, [f_c]×
    KJ = K @ J
    Vqq = np.einsum("cim,cin->mn", J, KJ)
    Vqq += model.hand.contact_hessians_dot(kin, f @ R)  # Σ f_c · H_c, f in the palm frame
    Vpq = -KJ.sum(axis=0)
    Vfq = (np.swapaxes(Xs, 1, 2) @ KJ + Fs @ J).sum(axis=0)
    Vpf = (-K @ Xs + Fs).sum(axis=0)
    fx = f[:, :, None] * x[:, None, :]
    Vff = (np.swapaxes(Xs, 1, 2) @ K @ Xs + 0.5 * (fx + np.swapaxes(fx, 1, 2))
           - np.einsum("ci,ci->c", f, x)[:, None, None] * np.eye(3)).sum(axis=0)
    H = np.zeros((m + 6, m + 6))
    H[:m, :m] = Vqq
    H[m:m + 3, m:m + 3] = K.sum(axis=0)
    H[m + 3:, m + 3:] = Vff
    H[m:m + 3, :m], H[:m, m:m + 3] = Vpq, Vpq.T
    H[m + 3:, :m], H[:m, m + 3:] = Vfq, Vfq.T
    H[m:m + 3, m + 3:], H[m + 3:, m:m + 3] = Vpf, Vpf.T
    grad = np.concatenate([np.einsum("cim,ci->m", J, f), -f.sum(axis=0),
                           -np.cross(x, f).sum(axis=0)])
    return grad, H


def _state(model: Kinestatic, R: np.ndarray, t: np.ndarray, q: np.ndarray, q_ref: np.ndarray,
           s: np.ndarray, normals: np.ndarray, off_L: np.ndarray | None = None,
           Ro: np.ndarray | None = None) -> _State:
    """V's gradient and Hessian at joints q with the object's points s and normals (n, 3),
    everything relative to the object's origin (palm at R, t), its increments about it;
    off_L: the contact spheres' touched points (:func:`touched_offsets`) or None; Ro: the
    object's rotation (its surface, for the spheres' depths), default none."""
    m = model.m
    kc = model.hand.kinematics(np.asarray(q, dtype=float), chains=False)
    kg = _fastened(kc, off_L)
    x = kg.p_HC @ R.T + t
    K, rolling = _rolling_springs(model, normals)
    f = (K @ (x - s)[:, :, None])[:, :, 0]  # the springs' law [5-8], as the verifier has it
    grad, H = _point_terms(model, R, kg, x, f, K)
    grad[:m] += model.stiffness * (q - q_ref)
    H[:m, :m] += np.diag(model.stiffness)
    normals, exact = normals.copy(), True
    if rolling.any():  # ½ k_n p² on each sphere's depth p, at its centre z
        k_n = model.k_contact[0]
        z = kc.p_HC @ R.T + t
        p, dp, Hp, exact = _gaps(model, z[rolling], np.eye(3) if Ro is None else Ro, True)
        f2, K2 = np.zeros_like(f), np.zeros_like(K)
        f2[rolling] = k_n * p[:, None] * dp
        K2[rolling] = k_n * (dp[:, :, None] * dp[:, None, :] + p[:, None, None] * Hp)
        g2, H2 = _point_terms(model, R, kc, z, f2, K2)
        grad, H, f = grad + g2, H + H2, f + f2
        normals[rolling] = dp  # (∇p: the inward normal at the closest point)
    return _State(x, f, normals, grad, H, exact)


def grasp_stiffness(model: Kinestatic, grasp) -> GraspStiffness:
    """The Hessian of V at (u = 0, q^g) and the grasp stiffness (module doc).

    grasp: a :class:`kinegrasp_cli.verify.Grasp`.  Point contacts only (PC, PCWF): a soft
    finger's torsional spring is not modelled here (:func:`supported`).
    """
    if not supported(model):
        raise ValueError("grasp stiffness: soft-finger (SF) contacts are not modelled")
    X = np.asarray(grasp.palm_pose, dtype=float)
    m = model.m
    s, normals = _contacts(model, grasp.gamma)
    st = _state(model, X[:3, :3], X[:3, 3], np.asarray(grasp.q_grasp, dtype=float),
                np.asarray(grasp.q_ref, dtype=float), s, normals,
                touched_offsets(model, grasp, normals))
    H, f = st.hessian, st.f
    Vqq = H[:m, :m]

    dofs = m + _object_dofs(model)
    Huu = H[np.ix_(dofs, dofs)]
    Huq = H[dofs, :m]
    S = Huu - Huq @ np.linalg.solve(Vqq, Huq.T)
    S = 0.5 * (S + S.T)

    L = model.L
    Fmax = float(np.max(np.linalg.norm(f, axis=1)))
    unit = Fmax * L if Fmax > 0 else 1.0
    P = np.array([L if k < 3 else 1.0 for k in _object_dofs(model)])
    scaled = S * P[:, None] * P[None, :] / unit
    lam_q = float(np.linalg.eigvalsh(Vqq)[0])
    fingers_stable = lam_q > 0.0
    smallest = float(np.linalg.eigvalsh(scaled)[0]) if fingers_stable else lam_q / unit
    return GraspStiffness(H, S, scaled, smallest, fingers_stable, st.gradient)



# ------------------------------------------------------------------------------ loaded states
class LoadedState(NamedTuple):
    """A grasp's equilibrium under an external wrench on the object, with the same q^t and q^r
    (the servos keep their targets; the joints and the object move until the springs balance).

    q: shape (m,), the loaded grasping configuration.  translation: (3,) [m] and rotation:
    (3, 3), the object's displacement.  forces, normals: shape (n, 3), world: what each finger
    applies, and the displaced inward normals.  converged: Newton's residual fell below 1e-10
    of the grasp's natural units within its iterations.
    """

    q: np.ndarray
    translation: np.ndarray
    rotation: np.ndarray
    forces: np.ndarray
    normals: np.ndarray
    converged: bool
    iterations: int


def loaded_equilibria(model: Kinestatic, grasp, wrenches, max_iter: int = 50
                      ) -> list[LoadedState]:
    """Newton on V's gradient = each load, from the unloaded grasp (module doc's potential);
    the unloaded state, every Newton's first iterate, is evaluated once for all of them.

    wrenches: shape (k, 6), rows (force [N], moment [N·m] about the object origin), world.
    Planar problems keep to (x, y, θ).  The Jacobian is V's exact Hessian at each iterate.
    """
    if not supported(model):
        raise ValueError("loaded equilibrium: soft-finger (SF) contacts are not modelled")
    X = np.asarray(grasp.palm_pose, dtype=float)
    R, t = X[:3, :3], X[:3, 3]
    m, L = model.m, model.L
    s0, m0 = _contacts(model, grasp.gamma)
    q_ref = np.asarray(grasp.q_ref, dtype=float)
    q0 = np.asarray(grasp.q_grasp, dtype=float)
    dofs = np.concatenate([np.arange(m), m + _object_dofs(model)])
    off_L = touched_offsets(model, grasp, m0)
    start = _state(model, R, t, q0, q_ref, s0, m0, off_L)
    F0 = float(np.max(np.linalg.norm(start.f, axis=1)))
    out = []
    for wrench in np.atleast_2d(np.asarray(wrenches, dtype=float)):
        load = np.concatenate([np.zeros(m), wrench])
        # the natural units: the larger of the grasp's forces and the load
        F = max(F0, float(np.linalg.norm(wrench[:3])), float(np.linalg.norm(wrench[3:])) / L)
        unit = np.concatenate([np.full(m, F * L), np.full(3, F), np.full(3, F * L)])[dofs]
        q, p, Ro, st = q0.copy(), np.zeros(3), np.eye(3), start
        for it in range(max_iter + 1):
            if it:
                st = _state(model, R, t - p, q, q_ref, s0 @ Ro.T, m0 @ Ro.T, off_L, Ro)
            r = (st.gradient - load)[dofs]
            if np.max(np.abs(r) / unit) <= 1e-10:
                out.append(LoadedState(q, p, Ro, st.f, st.normals, st.exact, it))
                break
            if it == max_iter or np.linalg.norm(p) > L:  # (more than L away: the object is lost)
                out.append(LoadedState(q, p, Ro, st.f, st.normals, False, it))
                break
            try:
                step = np.linalg.solve(st.hessian[np.ix_(dofs, dofs)], -r)
            except np.linalg.LinAlgError:
                out.append(LoadedState(q, p, Ro, st.f, st.normals, False, it))
                break
            full = np.zeros(m + 6)
            full[dofs] = step
            q = q + full[:m]
            p = p + full[m:m + 3]
            Ro = so3_exp(full[m + 3:]) @ Ro
    return out


def loaded_equilibrium(model: Kinestatic, grasp, wrench: np.ndarray,
                       max_iter: int = 50) -> LoadedState:
    """One load's equilibrium (:func:`loaded_equilibria`); wrench shape (6,), world."""
    return loaded_equilibria(model, grasp, np.asarray(wrench, dtype=float)[None, :],
                             max_iter)[0]


def load_violations(model: Kinestatic, grasp, state: LoadedState) -> dict[str, float]:
    """What a loaded state violates, in the grasp's natural units (as the verifier's groups):
    friction within the stated μ (PC: pushing), forces / the state's largest; the upper torque
    bounds / the state's largest torque; infinite when Newton found no equilibrium.

    Joint limits and lower torque bounds are not checked under a load: a joint pushed onto
    its stop is held by the stop (the springs' model without it is then conservative), and
    the lower bound is a margin the unloaded grasp keeps so that every finger pushes, which
    the loaded cones check directly.
    """
    if not state.converged:
        return {"equilibrium": np.inf}
    f, n = state.forces, state.normals
    F = float(np.max(np.linalg.norm(f, axis=1)))
    fn = np.sum(f * n, axis=1)
    ft = np.linalg.norm(f - fn[:, None] * n, axis=1)
    # the stated friction: a load is a modelled disturbance, the margin is for the others
    cone = -fn if model.contact_model == "PC" else np.maximum(ft - model.mu_stated * fn, -fn)
    tau = model.stiffness * (np.asarray(grasp.q_ref, dtype=float) - state.q)
    at = np.abs(tau[model.loaded])
    t_unit = float(np.max(at)) if at.size and np.max(at) > 0 else np.inf
    return {
        "friction": max(0.0, float(np.max(cone))) / F if F > 0 else np.inf,
        "torque_upper": max(0.0, float(np.max(at - model.tau_upper[model.loaded], initial=0.0)))
        / t_unit,
    }
