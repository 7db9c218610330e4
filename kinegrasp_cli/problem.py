"""The grasp NLP: variable layout, objective, constraints and their exact Jacobians.

Decision vector (SPEC §1.2), addressed only through :class:`Layout`'s named slices::

    y = (palm pose, q^t, q^g, q^r, γ_1 .. γ_n)

The palm pose is ``(x, y, θ)`` for planar problems and ``(t, φ)`` otherwise, with
``R_WH = R0 exp(φ)`` about the restart's initial rotation ``R0`` (no singularity near the start).
Contacts with a fixed region point have no γ variables.

The optimizer works on the scaled vector ``z = y / scale`` (translations in units of the object
size ``L``, everything else as is) and sees residuals in natural units (lengths / L, forces / F0,
moments / (F0 L), torques / τ0); see :mod:`kinegrasp_cli.model`.

Everything at one point is computed once (:meth:`GraspNLP.evaluate`, cached on ``z``): SLSQP asks
for the objective, the constraints and their Jacobians separately at the same ``z``.

Constraint groups, in the order they are stacked (paper equation numbers in brackets):

=================  ====  ==================================================================
name               kind  residual
=================  ====  ==================================================================
reach              eq    (x^t_c − s(γ_c)) / L                                        [1]
align              eq    u^t_c · t_i(γ_c)  (tangent components of the pad normal)    [2]
equilibrium        eq    Σ_c F_c / F0,  Σ_c (s_c × F_c + f_τ m_c) / (F0 L)            [9]
controllability    eq    (K_q (q^r − q^g) − Σ_c J_c(q^g)^T W_c) / τ0                  [13]
align_cos          ineq  u^t_c · m_c ≥ 0                                             [2]
nonpenetration     ineq  m_c · (s_c − r_i) / L ≥ 0 for every chain origin r_i         [3]
separation         ineq  (|s_c − s_d|² − d_min²) / L² ≥ 0 per finger pair (optional, not in the paper)
friction           ineq  (μ f_n − sqrt(|f_t|² + (ε F0)²)) / F0 ≥ 0 (PCWF; SF: two
                         sign-split halves of ||f_t||/μ + |f_τ|/ν ≤ f_n; PC: f_n ≥ 0) [10]
torque_upper       ineq  (τ^u ∓ τ_j) / τ0 ≥ 0                                         [15]
torque_lower       ineq  (τ_j² − (τ^l_j)²) / τ0² ≥ 0                                   [16]
=================  ====  ==================================================================

Joint limits [4, 14] are variable bounds.  The smoothed friction cone is *conservative*: it
implies the exact cone, so verification with the exact form can only be easier.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from .geometry import (
    cross3,
    rotation_z,
    skew,
    so3_exp,
    so3_left_jacobian_inverse,
    so3_log,
    so3_right_jacobian,
)
from .model import Kinestatic

_Z = np.array([0.0, 0.0, 1.0])

# Smoothing of ||f_t|| in the friction cone, as a fraction of F0 (conservative).
CONE_EPS = 1e-3


class Layout:
    """Named slices of the decision vector (never raw offsets)."""

    def __init__(self, planar: bool, m: int, gamma_dims: tuple[int, ...], torsion: bool = False):
        self.planar = planar
        self.m = m
        n_pose = 3 if planar else 6
        self.pose = slice(0, n_pose)
        self.trans = slice(0, 2) if planar else slice(0, 3)
        self.rot = slice(2, 3) if planar else slice(3, 6)
        o = n_pose
        self.qt = slice(o, o + m)
        self.qg = slice(o + m, o + 2 * m)
        self.qr = slice(o + 2 * m, o + 3 * m)
        o += 3 * m
        gam = []
        for a in gamma_dims:
            gam.append(slice(o, o + a))
            o += a
        self.gamma = tuple(gam)
        self.n_core = o  # variables of the compliant problem (everything but the force block)
        # Contact forces (world) of the rigid stage only: (F_x, F_y[, F_z][, f_τ]) per contact.
        self.force_dim = (2 if planar else 3) + (1 if torsion else 0)
        self.force = tuple(slice(o + c * self.force_dim, o + (c + 1) * self.force_dim)
                           for c in range(len(gamma_dims)))
        o += self.force_dim * len(gamma_dims)
        self.size = o

    @property
    def n_rot(self) -> int:
        return self.rot.stop - self.rot.start


class Group(NamedTuple):
    name: str
    kind: str  # "eq" | "ineq"
    rows: slice


class Evaluation(NamedTuple):
    """Everything at one point z (scaled)."""

    f: float
    df: np.ndarray  # (nz,)
    ceq: np.ndarray  # (n_eq,)
    Jeq: np.ndarray  # (n_eq, nz)
    cin: np.ndarray  # (n_in,)  feasible when >= 0
    Jin: np.ndarray  # (n_in, nz)


@dataclass(frozen=True)
class Stage:
    """Which constraint groups and objective a solve uses.

    touch: only feasibility of the touching configuration (groups reach, align, align_cos,
        nonpenetration); zero objective.
    rigid: the touching configuration plus contact forces as free variables (the force block of
        the layout) in rigid-body statics: equilibrium [9] and friction [10] on those forces, and
        torque bounds [15, 16] on τ = Σ J_c(q^t)ᵀ W_c.  The objective is the joint energy those
        torques would store, ½ τᵀ K_q⁻¹ τ.  Its solution seeds the compliant problem.
    tau_lower_scale: multiplies τ^l (homotopy on the lower torque bound).
    alignment: False drops normal alignment [2] (a homotopy step: the rest first).
    signs: per joint (m,), the sign each loaded joint's torque must have; the lower bound [16]
        then becomes the linear ``s_j τ_j ≥ τ^l_j`` instead of the smooth ``τ_j² ≥ (τ^l_j)²``,
        whose gradient vanishes at τ_j = 0 (a joint that does not push yet gets no direction).
    squeeze: rigid stage only: every contact pushes, ``f_n ≥ squeeze · F0`` (group squeeze_c).
    demand_power: rigid stage only: when p > 0 the objective is the friction demand
        ``Σ_c (|f_t| / f_n)^(2p)`` instead of the joint energy (how much friction the contact
        geometry needs to balance a squeeze).
    """

    touch: bool = False
    rigid: bool = False
    tau_lower_scale: float = 1.0
    alignment: bool | None = None  # override the problem's normal alignment (None: as stated)
    signs: tuple[float, ...] | None = None
    squeeze: float = 0.0
    demand_power: int = 0


class _Wrenches:
    """Accumulates Σ_c of contact wrenches on the object and the joint torques they need.

    F, M: total force and moment about the object origin (world) with Jacobians dF, dM (3, nz);
    tau: Σ_c J_c(q)ᵀ W_c (palm frame, joint space) with Jacobian dtau (m, nz).
    """

    def __init__(self, m: int, nz: int):
        self.F, self.M = np.zeros(3), np.zeros(3)
        self.dF, self.dM = np.zeros((3, nz)), np.zeros((3, nz))
        self.tau, self.dtau = np.zeros(m), np.zeros((m, nz))


class GraspNLP:
    """Objective, constraints and exact Jacobians of one restart's NLP.

    R0: shape (3, 3), the palm rotation about which ``φ`` is measured (spatial problems).
    align_axes: shape (n, 3), per contact a world axis far from the expected normal, used to build
        a smooth tangent basis ``t1 = normalize(e × m)``, ``t2 = m × t1`` for the alignment
        equations (avoids the pole singularity of any one global tangent field).
    """

    def __init__(self, model: Kinestatic, R0: np.ndarray, align_axes: np.ndarray, stage: Stage):
        self.model = model
        self.hand = model.hand
        self.surface = model.surface
        self.stage = stage
        self.R0 = np.asarray(R0, dtype=float)
        self.align_axes = np.asarray(align_axes, dtype=float)
        self.planar = model.planar
        dims = tuple(0 if g is not None else model.surface.dim for g in model.gamma_fixed)
        self.layout = Layout(self.planar, model.m, dims, model.torsion)
        self.scale = np.ones(self.layout.size)
        self.scale[self.layout.trans] = model.L
        for c, sl in enumerate(self.layout.force):
            self.scale[sl] = model.F0
            if model.torsion:
                self.scale[sl.stop - 1] = model.F0 * model.L
        self.dpos = 2 if self.planar else 3
        self.loaded_idx = np.flatnonzero(model.loaded)
        self.upper_idx = self.loaded_idx[np.isfinite(model.tau_upper[self.loaded_idx])]
        self.tau_lower = model.tau_lower * stage.tau_lower_scale
        self.lower_idx = self.loaded_idx[self.tau_lower[self.loaded_idx] > 0]
        self.chain_finger = np.asarray(self.hand.chain_finger, dtype=int)
        self._chain_rows = [np.flatnonzero(self.chain_finger == c) for c in range(model.n)]
        self.alignment = model.alignment if stage.alignment is None else (stage.alignment and model.alignment)
        self._energy_unit = model.tau0**2 / float(np.min(model.stiffness))
        self._build_groups()
        self._cache_key: bytes | None = None
        self._cache: Evaluation | None = None
        self.n_evaluations = 0

    # ----------------------------------------------------------------------------------------
    def _build_groups(self) -> None:
        n, m = self.model.n, self.model.m
        touch = self.stage.touch
        eq: list[tuple[str, int]] = [("reach", n * self.dpos)]
        if self.alignment:
            eq.append(("align", n * (1 if self.planar else 2)))
        ineq: list[tuple[str, int]] = []
        if self.alignment:
            ineq.append(("align_cos", n))
        ineq.append(("nonpenetration", len(self.chain_finger)))
        self.pairs = ([(c, d) for c in range(n) for d in range(c + 1, n)]
                      if self.model.min_separation > 0 else [])
        if self.pairs:
            ineq.append(("separation", len(self.pairs)))
        if not touch:
            eq.append(("equilibrium", 3 if self.planar else 6))
            if not self.stage.rigid:
                eq.append(("controllability", m))
            elif self.stage.squeeze > 0:
                ineq.append(("squeeze_c", n))
            elif not len(self.lower_idx):
                ineq.append(("squeeze", 1))
            n_cone = n * (2 if self.model.torsion else 1)
            ineq.append(("friction", n_cone))
            ineq.append(("torque_upper", 2 * len(self.upper_idx)))
            ineq.append(("torque_lower", len(self.lower_idx)))
        self.groups: list[Group] = []
        for kind, lst in (("eq", eq), ("ineq", ineq)):
            o = 0
            for name, k in lst:
                self.groups.append(Group(name, kind, slice(o, o + k)))
                o += k
            setattr(self, "n_eq" if kind == "eq" else "n_in", o)
        self._rows = {g.name: g.rows for g in self.groups}

    # ------------------------------------------------------------------------- variable maps
    def y_from_z(self, z: np.ndarray) -> np.ndarray:
        return z * self.scale

    def z_from_y(self, y: np.ndarray) -> np.ndarray:
        return y / self.scale

    def palm_rotation(self, y: np.ndarray) -> np.ndarray:
        """R_WH, shape (3, 3)."""
        if self.planar:
            return rotation_z(float(y[self.layout.rot][0]))
        return self.R0 @ so3_exp(y[self.layout.rot])

    def palm_pose(self, y: np.ndarray) -> np.ndarray:
        """X_WH, shape (4, 4)."""
        X = np.eye(4)
        X[:3, :3] = self.palm_rotation(y)
        X[: self.dpos, 3] = y[self.layout.trans]
        return X

    def gammas(self, y: np.ndarray) -> list[np.ndarray]:
        out = []
        for c, fixed in enumerate(self.model.gamma_fixed):
            out.append(fixed if fixed is not None else y[self.layout.gamma[c]])
        return out

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Bounds on z: joint limits on q^t, q^g [4, 14], region bounds on γ.

        q^r gets the bounds the other constraints imply, ``[q_lo − τ^u/K, q_hi + τ^u/K]``: a
        loaded joint's torque ``K (q^r − q^g)`` is at most τ^u [15] with q^g within its limits
        [14], and an unloaded joint has q^r = q^g [13].  They cut off no feasible point; they
        stop SLSQP's quasi-Newton steps from sending q^r tens of radians away (seen on the
        Allegro hand, where such excursions cost a hundred iterations).
        """
        lo = np.full(self.layout.size, -np.inf)
        hi = np.full(self.layout.size, np.inf)
        L = self.layout
        for s in (L.qt, L.qg):
            lo[s] = self.hand.lower
            hi[s] = self.hand.upper
        reach = self.model.tau_upper / self.model.stiffness
        lo[L.qr] = self.hand.lower - reach
        hi[L.qr] = self.hand.upper + reach
        for c, sl in enumerate(L.gamma):
            if sl.stop > sl.start:
                b = self.model.gamma_bounds[c]
                lo[sl], hi[sl] = b[:, 0], b[:, 1]
        return lo / self.scale, hi / self.scale

    # ------------------------------------------------------------------------------ evaluate
    def evaluate(self, z: np.ndarray) -> Evaluation:
        key = z.tobytes()
        if key == self._cache_key:
            return self._cache
        ev = self._evaluate(self.y_from_z(z))
        # Chain rule for the variable scaling.
        ev = Evaluation(ev.f, ev.df * self.scale, ev.ceq, ev.Jeq * self.scale, ev.cin, ev.Jin * self.scale)
        self._cache_key, self._cache = key, ev
        self.n_evaluations += 1
        return ev

    def _rot_derivative(self, R: np.ndarray, Jr: np.ndarray | None, v_H: np.ndarray) -> np.ndarray:
        """d(R v_H)/d(rotation params), shape (3, n_rot) for v_H fixed in the palm frame."""
        if self.planar:
            w = R @ v_H
            return np.array([[-w[1]], [w[0]], [0.0]])
        return -R @ skew(v_H) @ Jr

    def _rot_derivatives(self, R: np.ndarray, Jr: np.ndarray | None, P_H: np.ndarray) -> np.ndarray:
        """d(R p)/d(rotation params) for many palm-frame points, (k, 3) -> (k, 3, n_rot)."""
        if self.planar:
            W = P_H @ R.T
            out = np.zeros((len(P_H), 3, 1))
            out[:, 0, 0], out[:, 1, 0] = -W[:, 1], W[:, 0]
            return out
        # −R [p]× Jr = −R (p × Jr[:, j]) column-wise
        C = cross3(P_H[:, None, :], Jr.T[None, :, :])  # (k, j, 3): p × Jr[:, j]
        return -np.einsum("ab,kjb->kaj", R, C)

    def _rotT_derivative(self, R: np.ndarray, Jr: np.ndarray | None, w_W: np.ndarray) -> np.ndarray:
        """d(R^T w_W)/d(rotation params), shape (3, n_rot) for w_W fixed in the world."""
        v = R.T @ w_W
        if self.planar:
            return np.array([[v[1]], [-v[0]], [0.0]])
        return skew(v) @ Jr

    def _evaluate(self, y: np.ndarray) -> Evaluation:
        model, L, lay = self.model, self.model.L, self.layout
        hand, n, m, dpos = self.hand, model.n, model.m, self.dpos
        nz = lay.size
        touch = self.stage.touch
        R = self.palm_rotation(y)
        Jr = None if self.planar else so3_right_jacobian(y[lay.rot])
        t = np.zeros(3)
        t[:dpos] = y[lay.trans]

        qt = y[lay.qt]
        kt = hand.kinematics(qt)
        gam = self.gammas(y)
        sps = [self.surface.evaluate(g) for g in gam]

        ceq = np.zeros(self.n_eq)
        Jeq = np.zeros((self.n_eq, nz))
        cin = np.zeros(self.n_in)
        Jin = np.zeros((self.n_in, nz))

        # ---- reachability [1]
        r0 = self._rows["reach"].start
        S = np.array([sp.s for sp in sps])
        xt = kt.p_HC @ R.T + t
        rows = slice(r0, r0 + n * dpos)
        ceq[rows] = ((xt - S)[:, :dpos] / L).reshape(-1)
        J = Jeq[rows]
        J[:, lay.trans] = np.tile(np.eye(dpos), (n, 1)) / L
        J[:, lay.rot] = (self._rot_derivatives(R, Jr, kt.p_HC)[:, :dpos] / L).reshape(n * dpos, -1)
        J[:, lay.qt] = (np.matmul(R, kt.J_HC)[:, :dpos] / L).reshape(n * dpos, -1)
        for c in range(n):
            gs = lay.gamma[c]
            if gs.stop > gs.start:
                J[c * dpos:(c + 1) * dpos, gs] = -sps[c].ds[:dpos] / L

        # ---- normal alignment [2]
        if self.alignment:
            ra = self._rows["align"].start
            rc = self._rows["align_cos"].start
            for c in range(n):
                uH = kt.u_HC[c]
                u = R @ uH
                du_rot = self._rot_derivative(R, Jr, uH)
                du_qt = R @ (-skew(uH) @ kt.Jw_HL[c])
                mvec, dm = sps[c].m, sps[c].dm
                gs = lay.gamma[c]
                has_g = gs.stop > gs.start
                if self.planar:
                    tang = [(np.array([-mvec[1], mvec[0], 0.0]), np.vstack([-dm[1], dm[0], np.zeros(dm.shape[1])]))]
                else:
                    e = self.align_axes[c]
                    v = cross3(e, mvec)
                    nv = np.linalg.norm(v)
                    t1 = v / nv
                    dt1 = ((np.eye(3) - np.outer(t1, t1)) / nv) @ (skew(e) @ dm)
                    t2 = cross3(mvec, t1)
                    dt2 = skew(mvec) @ dt1 - skew(t1) @ dm
                    tang = [(t1, dt1), (t2, dt2)]
                for i, (ti, dti) in enumerate(tang):
                    row = ra + c * len(tang) + i
                    ceq[row] = u @ ti
                    Jeq[row, lay.rot] = ti @ du_rot
                    Jeq[row, lay.qt] = ti @ du_qt
                    if has_g:
                        Jeq[row, gs] = u @ dti
                row = rc + c
                cin[row] = u @ mvec
                Jin[row, lay.rot] = mvec @ du_rot
                Jin[row, lay.qt] = mvec @ du_qt
                if has_g:
                    Jin[row, gs] = u @ dm

        # ---- non-penetration [3], all chain origins at once
        rows = self._rows["nonpenetration"]
        cf = self.chain_finger
        Mk = np.array([sp.m for sp in sps])[cf]
        P = kt.p_HR
        r = P @ R.T + t
        gap = S[cf] - r
        cin[rows] = np.sum(Mk * gap, axis=1) / L
        Jn = Jin[rows]
        Jn[:, lay.trans] = -Mk[:, :dpos] / L
        Jn[:, lay.rot] = -np.einsum("ki,kij->kj", Mk, self._rot_derivatives(R, Jr, P)) / L
        Jn[:, lay.qt] = -np.einsum("ki,kij->kj", Mk @ R, kt.J_HR) / L
        for c in range(n):
            gs = lay.gamma[c]
            if gs.stop > gs.start:
                sel = self._chain_rows[c]
                Jn[sel, gs] = (gap[sel] @ sps[c].dm + sps[c].m @ sps[c].ds) / L

        # ---- finger-finger separation of the contact points (beyond the paper)
        if self.pairs:
            r0 = self._rows["separation"].start
            d2 = model.min_separation**2
            for i, (c, d) in enumerate(self.pairs):
                diff = sps[c].s - sps[d].s
                cin[r0 + i] = (float(diff @ diff) - d2) / L**2
                for e, sign in ((c, 2.0), (d, -2.0)):
                    gs = lay.gamma[e]
                    if gs.stop > gs.start:
                        Jin[r0 + i, gs] += sign * (diff @ sps[e].ds) / L**2

        if touch:
            return Evaluation(0.0, np.zeros(nz), ceq, Jeq, cin, Jin)
        if self.stage.rigid:
            return self._rigid(y, R, Jr, kt, sps, ceq, Jeq, cin, Jin)

        # ---- contact springs [5-8], equilibrium [9], friction [10], controllability [13]
        qg, qr = y[lay.qg], y[lay.qr]
        kg = hand.kinematics(qg)
        Hg = hand.contact_hessians(kg)  # (n, 3, m, m): d J_HC[c, :, a] / d q_b
        Hw = hand.contact_angular_hessians(kg) if model.torsion else None
        k_n, k_t, k_tor = model.k_contact
        pc = model.contact_model != "PC"
        ctrl_rows = self._rows["controllability"]
        fr0 = self._rows["friction"].start
        acc = _Wrenches(m, nz)
        for c in range(n):
            sp = sps[c]
            mvec, dm = sp.m, sp.dm
            gs = lay.gamma[c]
            has_g = gs.stop > gs.start
            dH = kg.p_HC[c] - kt.p_HC[c]
            D = R @ dH  # Δ_W = x^g − x^t
            dD = np.zeros((3, nz))
            dD[:, lay.rot] = self._rot_derivative(R, Jr, dH)
            dD[:, lay.qg] = R @ kg.J_HC[c]
            dD[:, lay.qt] = -R @ kt.J_HC[c]
            dn = float(mvec @ D)
            ddn = mvec @ dD
            if has_g:
                ddn[gs] += D @ dm
            # spring law [5-8]: F = k_t Δ + (k_n − k_t)(m·Δ) m  (PC: k_n (m·Δ) m)
            kt_ = k_t if pc else 0.0
            F = kt_ * D + (k_n - kt_) * dn * mvec
            dF = kt_ * dD + (k_n - kt_) * np.outer(mvec, ddn)
            if has_g:
                dF[:, gs] += (k_n - kt_) * dn * dm
            ftau, dftau = 0.0, None
            if model.torsion:
                # φ = a_H · log(R^g_HL R^t_HLᵀ) [rad], a = m_c (planar: z)
                Q = kg.R_HL[c] @ kt.R_HL[c].T
                psi = so3_log(Q)
                Jli = so3_left_jacobian_inverse(psi)
                axis = _Z if self.planar else mvec
                aH = R.T @ axis
                dpsi = np.zeros((3, nz))
                dpsi[:, lay.qg] = Jli @ kg.Jw_HL[c]
                dpsi[:, lay.qt] = -Jli @ Q @ kt.Jw_HL[c]
                dftau = k_tor * (aH @ dpsi)
                if not self.planar:
                    daH = np.zeros((3, nz))
                    daH[:, lay.rot] = self._rotT_derivative(R, Jr, mvec)
                    if has_g:
                        daH[:, gs] = R.T @ dm
                    dftau += k_tor * (psi @ daH)
                ftau = k_tor * float(aH @ psi)
            self._add_wrench(acc, c, sp, F, dF, ftau, dftau, R, Jr, kg, Hg, Hw, lay.qg)
            self._cone_rows(c, fr0, F, dF, k_n * dn, k_n * ddn, ftau, dftau, cin, Jin, pc)
        self._equilibrium_rows(acc.F, acc.M, acc.dF, acc.dM, ceq, Jeq)
        tau_c, dtau_c = acc.tau, acc.dtau

        K = model.stiffness
        dq = qr - qg
        tau = K * dq
        ceq[ctrl_rows] = (tau - tau_c) / model.tau0
        Jc_rows = -dtau_c
        Jc_rows[:, lay.qr] += np.diag(K)
        Jc_rows[:, lay.qg] -= np.diag(K)
        Jeq[ctrl_rows] = Jc_rows / model.tau0

        # ---- torque limits [15, 16] on loaded joints
        dtau = np.zeros((m, nz))
        dtau[:, lay.qr] = np.diag(K)
        dtau[:, lay.qg] = -np.diag(K)
        self._torque_rows(tau, dtau, cin, Jin)

        # ---- objective
        df = np.zeros(nz)
        if model.spec.objective == "joint_energy":
            E = 0.5 * float(dq @ (K * dq))
            f = E / self._energy_unit
            df[lay.qr] = K * dq / self._energy_unit
            df[lay.qg] = -K * dq / self._energy_unit
        else:
            f, df = self._stiffness_match(R, Jr, kg, Hg, sps, y)
        return Evaluation(f, df, ceq, Jeq, cin, Jin)

    # ---------------------------------------------------------------------------------------
    def _rigid(self, y, R, Jr, kt, sps, ceq, Jeq, cin, Jin) -> Evaluation:
        """Rigid-body statics at the touching configuration with free contact forces."""
        model, lay = self.model, self.layout
        n, m, dpos, nz = model.n, model.m, self.dpos, lay.size
        F0 = model.F0
        Ht = self.hand.contact_hessians(kt)
        Hw = self.hand.contact_angular_hessians(kt) if model.torsion else None
        pc = model.contact_model != "PC"
        acc = _Wrenches(m, nz)
        fr0 = self._rows["friction"].start
        fn_total, dfn_total = 0.0, np.zeros(nz)
        fns, dfns = [], []
        demand = self.stage.demand_power > 0 and pc
        f_demand, df_demand = 0.0, np.zeros(nz)
        for c in range(n):
            fs = lay.force[c]
            sp = sps[c]
            gs = lay.gamma[c]
            F = np.zeros(3)
            dF = np.zeros((3, nz))
            if pc:
                F[:dpos] = y[fs.start:fs.start + dpos]
                dF[:dpos, fs.start:fs.start + dpos] = np.eye(dpos)
            else:
                # frictionless: the force is f_n m_c (first force variable)
                F = y[fs.start] * sp.m
                dF[:, fs.start] = sp.m
                if gs.stop > gs.start:
                    dF[:, gs] = y[fs.start] * sp.dm
            fn = float(sp.m @ F)
            dfn = sp.m @ dF
            if gs.stop > gs.start:
                dfn[gs] += F @ sp.dm
            fn_total += fn
            dfn_total += dfn
            fns.append(fn)
            dfns.append(dfn)
            if demand:
                # r = |f_t|² / (f_n² + (0.1 F0)²) (regularised: smooth for any f_n), Σ r^p
                den = fn * fn + (0.1 * model.F0) ** 2
                ft2 = float(F @ F) - fn * fn
                r = ft2 / den
                dr = (2.0 * (F @ dF) - 2.0 * fn * dfn) / den - 2.0 * ft2 * fn * dfn / den**2
                p = self.stage.demand_power
                f_demand += r**p
                df_demand += p * r ** (p - 1) * dr
            ftau, dftau = 0.0, None
            if model.torsion:
                ftau = float(y[fs.stop - 1])
                dftau = np.zeros(nz)
                dftau[fs.stop - 1] = 1.0
            self._add_wrench(acc, c, sp, F, dF, ftau, dftau, R, Jr, kt, Ht, Hw, lay.qt)
            self._cone_rows(c, fr0, F, dF, fn, dfn, ftau, dftau, cin, Jin, pc)
        self._equilibrium_rows(acc.F, acc.M, acc.dF, acc.dM, ceq, Jeq)
        tau, dtau = acc.tau, acc.dtau
        if "squeeze" in self._rows:
            row = self._rows["squeeze"].start
            cin[row] = fn_total / F0 - 0.1 * n
            Jin[row] = dfn_total / F0
        if "squeeze_c" in self._rows:
            rows = self._rows["squeeze_c"]
            cin[rows] = np.array(fns) / F0 - self.stage.squeeze
            Jin[rows] = np.array(dfns) / F0
        self._torque_rows(tau, dtau, cin, Jin)
        if demand:
            return Evaluation(f_demand, df_demand, ceq, Jeq, cin, Jin)
        K = model.stiffness
        E = 0.5 * float(tau @ (tau / K))
        f = E / self._energy_unit
        df = (tau / K) @ dtau / self._energy_unit
        return Evaluation(f, df, ceq, Jeq, cin, Jin)

    def _add_wrench(self, acc: _Wrenches, c: int, sp, F, dF, ftau, dftau, R, Jr, kin, H, Hw,
                    qs: slice) -> None:
        """Add contact c's force F (world, Jacobian dF) and torsional moment f_τ about its axis
        to the equilibrium sums, and the torques J(q)ᵀ W it needs at configuration block ``qs``.

        H, Hw: contact (angular) Jacobian derivatives at that configuration, shape (n, 3, m, m).
        """
        lay = self.layout
        gs = lay.gamma[c]
        has_g = gs.stop > gs.start
        acc.F += F
        acc.dF += dF
        acc.M += cross3(sp.s, F)
        acc.dM += skew(sp.s) @ dF
        if has_g:
            acc.dM[:, gs] -= skew(F) @ sp.ds
        FH = R.T @ F
        dFH = R.T @ dF
        dFH[:, lay.rot] += self._rotT_derivative(R, Jr, F)
        J = kin.J_HC[c]
        acc.tau += J.T @ FH
        acc.dtau += J.T @ dFH
        acc.dtau[:, qs] += np.einsum("x,xab->ab", FH, H[c])
        if not self.model.torsion:
            return
        # torsional moment f_τ a (a = m_c; planar: z) and its torques Jw(q)ᵀ f_τ a_H
        axis = _Z if self.planar else sp.m
        aH = R.T @ axis
        daH = np.zeros((3, dF.shape[1]))
        if not self.planar:
            daH[:, lay.rot] = self._rotT_derivative(R, Jr, sp.m)
            if has_g:
                daH[:, gs] = R.T @ sp.dm
        acc.M += ftau * axis
        acc.dM += np.outer(axis, dftau)
        if has_g and not self.planar:
            acc.dM[:, gs] += ftau * sp.dm
        Jw = kin.Jw_HL[c]
        acc.tau += ftau * (Jw.T @ aH)
        acc.dtau += np.outer(Jw.T @ aH, dftau) + ftau * (Jw.T @ daH)
        acc.dtau[:, qs] += ftau * np.einsum("x,xab->ab", aH, Hw[c])

    def _cone_rows(self, c, fr0, F, dF, fn, dfn, ftau, dftau, cin, Jin, pc) -> None:
        """Friction cone [10] rows of contact c for a world force F with normal part fn."""
        model = self.model
        F0 = model.F0
        row = fr0 + c * (2 if model.torsion else 1)
        if not pc:
            cin[row] = fn / F0
            Jin[row] = dfn / F0
            return
        ft2 = max(float(F @ F) - fn * fn, 0.0)
        dft2 = 2.0 * (F @ dF) - 2.0 * fn * dfn
        sq = math.sqrt(ft2 + (CONE_EPS * F0) ** 2)
        if model.torsion:
            for i, sgn in enumerate((1.0, -1.0)):
                cin[row + i] = (fn - sq / model.mu - sgn * ftau / model.nu) / F0
                Jin[row + i] = (dfn - 0.5 * dft2 / (sq * model.mu) - sgn * dftau / model.nu) / F0
        else:
            cin[row] = (model.mu * fn - sq) / F0
            Jin[row] = (model.mu * dfn - 0.5 * dft2 / sq) / F0

    def _equilibrium_rows(self, Fsum, Msum, dFsum, dMsum, ceq, Jeq) -> None:
        F0, L = self.model.F0, self.model.L
        rows = self._rows["equilibrium"]
        if self.planar:
            ceq[rows] = np.array([Fsum[0] / F0, Fsum[1] / F0, Msum[2] / (F0 * L)])
            Jeq[rows] = np.vstack([dFsum[0] / F0, dFsum[1] / F0, dMsum[2] / (F0 * L)])
        else:
            ceq[rows] = np.concatenate([Fsum / F0, Msum / (F0 * L)])
            Jeq[rows] = np.vstack([dFsum / F0, dMsum / (F0 * L)])

    def _torque_rows(self, tau, dtau, cin, Jin) -> None:
        """Torque bounds [15, 16] on loaded joints, for torques tau with Jacobian dtau."""
        model = self.model
        tau0 = model.tau0
        u = self.upper_idx
        if len(u):
            ru = self._rows["torque_upper"].start
            up, dn = slice(ru, ru + 2 * len(u), 2), slice(ru + 1, ru + 2 * len(u), 2)
            cin[up] = (model.tau_upper[u] - tau[u]) / tau0
            Jin[up] = -dtau[u] / tau0
            cin[dn] = (model.tau_upper[u] + tau[u]) / tau0
            Jin[dn] = dtau[u] / tau0
        lo = self.lower_idx
        if len(lo):
            rows = self._rows["torque_lower"]
            if self.stage.signs is not None:
                sg = np.asarray(self.stage.signs, dtype=float)[lo]
                cin[rows] = (sg * tau[lo] - self.tau_lower[lo]) / tau0
                Jin[rows] = (sg / tau0)[:, None] * dtau[lo]
            else:
                cin[rows] = (tau[lo] ** 2 - self.tau_lower[lo] ** 2) / tau0**2
                Jin[rows] = (2.0 * tau[lo] / tau0**2)[:, None] * dtau[lo]

    # ---------------------------------------------------------------------------------------
    def _stiffness_match(self, R, Jr, kg, Hg, sps, y):
        """||K_q − J^T K' J||_F at q^g (paper eq. 22), in units of min(K_q); with its gradient.

        J stacks the world contact-point Jacobians; K'_c = k_t I + (k_n − k_t) m mᵀ (PCWF) or
        k_n m mᵀ (PC) is the contact stiffness in world coordinates.  Since Jᵀ K' J is
        invariant to the palm rotation, it is computed in the palm frame with m_H = R^T m.
        """
        model, lay = self.model, self.layout
        m, nz = model.m, lay.size
        k_n, k_t, _ = model.k_contact
        pc = model.contact_model != "PC"
        A = np.diag(model.stiffness).astype(float)
        dA = np.zeros((m, m, nz))
        for c in range(model.n):
            mW, dmW = sps[c].m, sps[c].dm
            mH = R.T @ mW
            dmH = np.zeros((3, nz))
            dmH[:, lay.rot] = self._rotT_derivative(R, Jr, mW)
            gs = lay.gamma[c]
            if gs.stop > gs.start:
                dmH[:, gs] = R.T @ dmW
            kt_, kn_ = (k_t, k_n) if pc else (0.0, k_n)
            Kc = kt_ * np.eye(3) + (kn_ - kt_) * np.outer(mH, mH)
            J = kg.J_HC[c]
            A -= J.T @ Kc @ J
            # d(J^T Kc J) = dJ^T Kc J + J^T Kc dJ + J^T dKc J
            H = Hg[c]  # (3, m, m): d J[:, a] / d q_b
            KJ = Kc @ J
            T = np.einsum("xab,xc->acb", H, KJ)  # (m, m, m): (dJ/dq_b)^T Kc J
            dA[:, :, lay.qg] -= T + T.transpose(1, 0, 2)
            # dKc = (kn − kt)(dm m^T + m dm^T)
            Jm = J.T @ mH  # (m,)
            JdM = J.T @ dmH  # (m, nz)
            dA -= (kn_ - kt_) * (np.einsum("a,bz->abz", Jm, JdM) + np.einsum("az,b->abz", JdM, Jm))
        unit = float(np.min(model.stiffness))
        nrm = math.sqrt(float(np.sum(A * A)))
        f = nrm / unit
        df = np.einsum("ab,abz->z", A, dA) / (max(nrm, 1e-300) * unit)
        return f, df

    # ---------------------------------------------------------------------------------------
    def worst_violation(self, z: np.ndarray) -> tuple[str, float]:
        """The most violated constraint group at z and its scaled violation."""
        v = self.group_violations(self.evaluate(z))
        name = max(v, key=v.get)
        return name, v[name]

    def group_violations(self, ev: Evaluation) -> dict[str, float]:
        """Largest scaled violation per constraint group at an evaluation (for diagnosis)."""
        out = {}
        for g in self.groups:
            if g.kind == "eq":
                v = ev.ceq[g.rows]
                out[g.name] = float(np.max(np.abs(v))) if v.size else 0.0
            else:
                v = ev.cin[g.rows]
                out[g.name] = float(max(0.0, -np.min(v))) if v.size else 0.0
        return out
