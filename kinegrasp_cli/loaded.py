"""Loaded equilibria as variables of the NLP (SPEC §7, docs/robustness.md "Loads").

For each load k (an external wrench w_k on the object: force, moment about the object origin,
world frame) the loaded stage's decision vector carries the grasping configuration under the
load, q^g_k (m), and the object's displacement u_k: (δx, δy, δθ) planar, (δp, δφ) spatial, a
material point p moving to R_o p + δp with R_o = exp(δφ).  q^t, q^r, the palm and γ are the
unloaded grasp's.  In each loaded state the contact springs [5-8] join the fingertip
x_c(q^g_k) to the material point touched at q^t, displaced with the object:

    e_c = x_c(q^g_k) − (R_o x^t_c + δp),   n_c = R_o m_c,
    f_c = k_t e_c + (k_n − k_t)(n_c · e_c) n_c          (PC: k_n (n_c · e_c) n_c)

(the potential of :mod:`kinegrasp_cli.stability`, whose gradient the rows below are), and

    load_controllability  K_q (q^r − q^g_k) − Σ_c J_c(q^g_k)ᵀ f_c = 0            / τ0
    load_equilibrium      Σ_c f_c + w_F = 0,  Σ_c (x_c − δp) × f_c + w_M = 0  / F0, F0 L
    load_friction         μ (n_c · f_c) − sqrt(|f_t|² + (ε F0)²) ≥ 0  (the margin's μ)  / F0
    load_torque_upper     τ^u_j ∓ K_j (q^r_j − q^g_kj) ≥ 0                          / τ0

and q^g_k within the joint limits (variable bounds).  A contact sphere (SPEC §7) rolls, as
in :mod:`kinegrasp_cli.stability`: its tangential springs join the link point that touched,
x_c(q^g_k) = c_c(q^g_k) + R^k_HL R^t_HLᵀ Rᵀ ρ m_c (:func:`kinegrasp_cli.rolling.rolling_offsets`),
to x^t_c = c^t_c + ρ m_c displaced, and its normal spring acts on the sphere's depth in the
displaced object, f = k_n p ∇p at the centre c_c(q^g_k), p = ρ − d(R_oᵀ (c_c − δp))
(:func:`_depth_springs`; its cone is about ∇p, the normal at the closest point).  A relative load ({push: β}) scales with
the unloaded grasp's mean normal force, and a load in the palm frame turns with the palm: both
depend on the variables, and their derivatives are in the Jacobians.

Every loaded quantity depends on columns spread over the unloaded problem's (the palm, q^t,
γ, and for relative loads the unloaded forces' columns) and on the load's own q^g_k and u_k, so
each load's Jacobians are dense over those, its ``w = n_core + m + du`` local columns
(:func:`load_columns`): a handful of loads of a few contacts.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .clearance import point_distances
from .constraints import CONE_EPS, ConstraintGroup, Point, dots
from .geometry import cross3, rotation_z, skews, so3_exp, so3_right_jacobian
from .rolling import rolling_offsets

_PLANAR_WRENCH = np.array([0, 1, 5])  # F_x, F_y, M_z of (F, M)


class LoadLayout(NamedTuple):
    """The loaded states' columns, appended after a :class:`~kinegrasp_cli.problem.Layout`:
    per load k, ``q[k]`` (m columns, q^g_k) then ``u[k]`` (3 planar, 6 spatial)."""

    q: tuple[slice, ...]
    u: tuple[slice, ...]
    size: int  # the whole decision vector's size, loaded states included

    @property
    def count(self) -> int:
        return len(self.q)


def load_layout(start: int, m: int, planar: bool, n_loads: int) -> LoadLayout:
    """The columns of n_loads loaded states from column ``start`` on."""
    du = 3 if planar else 6
    q, u, o = [], [], start
    for _ in range(n_loads):
        q.append(slice(o, o + m))
        u.append(slice(o + m, o + m + du))
        o += m + du
    return LoadLayout(tuple(q), tuple(u), o)


def load_columns(ll: LoadLayout, n_core: int) -> np.ndarray:
    """Each load's local columns: the unloaded problem's n_core, then its own q^g_k and u_k,
    as global column indices, shape (K, n_core + m + du)."""
    return np.array([np.concatenate([np.arange(n_core), np.arange(q.start, u.stop)])
                     for q, u in zip(ll.q, ll.u)], dtype=int).reshape(ll.count, -1 if ll.count
                                                                       else n_core)


class LoadSpecArrays(NamedTuple):
    """The problem's loads as arrays: wrench (K, 6) [N, N·m] (relative ones in units of the
    mean normal force, moments times L); relative, palm: (K,) bool."""

    wrench: np.ndarray
    relative: np.ndarray
    palm: np.ndarray


def load_arrays(loads, L: float) -> LoadSpecArrays:
    """:class:`~kinegrasp_cli.specs.LoadSpec` tuple -> arrays (relative moments times L)."""
    w = np.array([list(ld.force) + [x * (L if ld.relative else 1.0) for x in ld.moment]
                  for ld in loads], dtype=float).reshape(-1, 6)
    return LoadSpecArrays(w, np.array([ld.relative for ld in loads], dtype=bool),
                          np.array([ld.frame == "palm" for ld in loads], dtype=bool))


class LoadedStatics(NamedTuple):
    """The loaded states at one point, K loads, n contacts (Jacobians over y, None without).

    Jacobians are over each load's local columns (:func:`load_columns`), w of them.
    f: (K, n, 3) [N] the fingers' forces, df (K, n, 3, w).  fn: (K, n) their normal parts
    along n_c, dfn (K, n, w); dFF: (K, n, w), d(|f|²/2).  h: (K, m) [N·m], K_q (q^r − q^g_k)
    − Σ J_cᵀ f_c, dh (K, m, w).  wrench: (K, 6), the object's equilibrium Σ f + w_F and
    Σ (x − δp) × f + w_M, dwrench (K, 6, w).  tau: (K, m) [N·m], K_q (q^r − q^g_k).
    """

    f: np.ndarray
    df: np.ndarray | None
    fn: np.ndarray
    dfn: np.ndarray | None
    dFF: np.ndarray | None
    h: np.ndarray
    dh: np.ndarray | None
    wrench: np.ndarray
    dwrench: np.ndarray | None
    tau: np.ndarray


def _unloaded_mean_fn(pt: Point, layout, nz: int, jac: bool):
    """The unloaded grasp's mean normal force [N], with its gradient over y's first nz
    columns (nz,) or None."""
    st = pt.statics
    n = st.fn.size
    mean = float(st.fn.mean())
    if not jac:
        return mean, None
    g = np.zeros(nz)
    g[st.shared] = st.dfn[:, :st.w].sum(axis=0) / n
    a = st.dfn.shape[1] - st.w
    for c, gs in enumerate(layout.gamma):
        if gs.stop > gs.start:
            g[gs] += st.dfn[c, st.w:st.w + a] / n
    return mean, g


def _wrenches_at(pt: Point, nlp, jac: bool):
    """The loads' world wrenches at pt, shape (K, 6), with their Jacobians over the local
    columns (K, 6, w) or None: relative loads scale with the unloaded mean normal force, palm
    ones turn with the palm."""
    lay, ll, loads = nlp.layout, nlp.loads, nlp.load_arrays
    nz, R, B = nlp.load_cols.shape[1], pt.R, pt.B
    mean_fn, dmean = (_unloaded_mean_fn(pt, lay, nz, jac) if loads.relative.any()
                      else (1.0, None))
    W0 = loads.wrench * np.where(loads.relative, mean_fn, 1.0)[:, None]
    W = W0.copy()
    dW = np.zeros((ll.count, 6, nz)) if jac else None
    for k in range(ll.count):
        if loads.palm[k]:
            W[k, :3], W[k, 3:] = R @ W0[k, :3], R @ W0[k, 3:]
        if jac:
            if loads.relative[k]:
                dW[k] = (W[k] / mean_fn)[:, None] * dmean[None, :]
            if loads.palm[k]:
                for part in (slice(0, 3), slice(3, 6)):
                    dW[k, part, lay.rot] += -(skews(W[k, part]) @ B)
    return W, dW


def _displacement(nlp, uk: np.ndarray, cols: slice):  # (cols: u_k's local columns)
    """The object's displacement u_k: δp (3,), R_o (3, 3), J_l (3, n_rot_u) with
    d(R_o v)/d rot = −[R_o v]× J_l, and the columns of δp and of the rotation."""
    if nlp.planar:
        return (np.array([uk[0], uk[1], 0.0]), rotation_z(float(uk[2])),
                np.array([[0.0], [0.0], [1.0]]), slice(cols.start, cols.start + 2),
                slice(cols.start + 2, cols.stop))
    Ro = so3_exp(uk[3:])
    return (uk[:3], Ro, Ro @ so3_right_jacobian(uk[3:]),  # exp(φ + δ) ≈ exp(J_l δ) exp(φ)
            slice(cols.start, cols.start + 3), slice(cols.start + 3, cols.stop))


def _spread(lay, ql: slice, dv: np.ndarray, nz: int) -> np.ndarray:
    """rolling_offsets' derivatives over (rot | q^t | q^g_k | own γ), shape (n, 3, w + a), on
    the load's local columns, shape (n, 3, nz)."""
    nr, m = lay.rot.stop - lay.rot.start, ql.stop - ql.start
    out = np.zeros((dv.shape[0], 3, nz))
    out[:, :, lay.rot] = dv[:, :, :nr]
    out[:, :, lay.qt] = dv[:, :, nr:nr + m]
    out[:, :, ql] = dv[:, :, nr + m:nr + 2 * m]
    for c, gs in enumerate(lay.gamma):
        if gs.stop > gs.start:
            out[c, :, gs] = dv[c, :, nr + 2 * m:]
    return out


def _depth_springs(nlp, sph: np.ndarray, z: np.ndarray, dz, dp: np.ndarray, Ro: np.ndarray,
                   Jl: np.ndarray, cols_p: slice, cols_r: slice, pd):
    """The contact spheres' normal springs k_n p ∇p on their depth p = ρ − d(R_oᵀ (z − δp)) in
    the displaced object (stability.py's rolling potential): the forces (n, 3) [N] and the
    unit inward normals ∇p at the closest points (n, 3), zero rows for fixed points, with
    their Jacobians (n, 3, nz) over the load's local columns (None when dz is None).  z: the
    centres, world (n, 3); dz: their Jacobians; pd: the spheres' centres' distances in the
    object frame, R_oᵀ (z − δp) (clearance.PointDistance, with H when dz is given)."""
    n, nz = z.shape[0], nlp.load_cols.shape[1]
    r = z[sph] - dp
    g = -(pd.n @ Ro.T)
    p = nlp.hand.contact_radius[sph] - pd.d
    k_n = nlp.model.k_contact[0]
    f2, G = np.zeros((n, 3)), np.zeros((n, 3))
    f2[sph], G[sph] = k_n * p[:, None] * g, g
    if dz is None:
        return f2, G, None, None
    Hp = -(Ro @ pd.H @ Ro.T)
    Hp = 0.5 * (Hp + np.swapaxes(Hp, 1, 2))
    dzeta = dz[sph].copy()  # d(R_o ζ) = dr + r × ω, ω = J_l d rot_u
    dzeta[:, :nlp.dpos, cols_p] -= np.eye(nlp.dpos)
    dzeta[:, :, cols_r] += skews(r) @ Jl
    dg = Hp @ dzeta
    dg[:, :, cols_r] -= skews(g) @ Jl
    dpv = (g[:, None, :] @ dzeta)[:, 0]
    df2, dG = np.zeros((n, 3, nz)), np.zeros((n, 3, nz))
    df2[sph] = k_n * (g[:, :, None] * dpv[:, None, :] + p[:, None, None] * dg)
    dG[sph] = dg
    return f2, G, df2, dG


def loaded_statics(pt: Point, nlp, jac: bool) -> LoadedStatics:
    """The loaded states' forces, residuals and Jacobians at pt (module doc).

    nlp: the :class:`~kinegrasp_cli.problem.GraspNLP` (its layout, loads, hand and model)."""
    model, ll = nlp.model, nlp.loads
    n, m, K = model.n, model.m, ll.count
    nz = nlp.load_cols.shape[1]  # each load's local columns: n_core, then q^g_k and u_k
    out = LoadedStatics(np.zeros((K, n, 3)), np.zeros((K, n, 3, nz)) if jac else None,
                        np.zeros((K, n)), np.zeros((K, n, nz)) if jac else None,
                        np.zeros((K, n, nz)) if jac else None, np.zeros((K, m)),
                        np.zeros((K, m, nz)) if jac else None, np.zeros((K, 6)),
                        np.zeros((K, 6, nz)) if jac else None, np.zeros((K, m)))
    Wl, dWl = _wrenches_at(pt, nlp, jac)
    ul = slice(nlp.layout.n_core + m, nz)
    kin = [nlp.hand.kinematics_at(pt.y[ll.q[k]], chains=False) for k in range(K)]
    disp = [_displacement(nlp, pt.y[ll.u[k]], ul) for k in range(K)]
    sph = np.asarray(nlp.hand.contact_radius) > 0
    pds = [None] * K
    if sph.any():  # every load's sphere centres projected at once (R_oᵀ (z − δp))
        zeta = np.concatenate([((kk.p_HC @ pt.R.T + pt.t)[sph] - d[0]) @ d[1]
                               for kk, d in zip(kin, disp)])
        pd = point_distances(nlp.surface, zeta, hessian=jac)
        j = int(sph.sum())
        pds = [type(pd)(*(None if a is None else a[k * j:(k + 1) * j] for a in pd))
               for k in range(K)]
    for k in range(K):
        _one_load(pt, nlp, k, kin[k], disp[k], pds[k], Wl[k],
                  None if dWl is None else dWl[k], out, jac)
    return out


def _point_jacobians(pt: Point, nlp, kk, xk: np.ndarray, a0: np.ndarray, N: np.ndarray,
                     Ro: np.ndarray, Jl: np.ndarray, cols_p: slice, cols_r: slice, dwL):
    """d x_k, d a, d N over a load's local columns, shape (n, 3, nz) each: the fingertip
    points x_k (world), the touched material points a = R_o x^t + δp (a0 = a − δp) and the
    normals N = R_o m; dwL: the touched offsets' Jacobians (:func:`_spread`) or None."""
    lay, n, m, dpos = nlp.layout, nlp.model.n, nlp.model.m, nlp.dpos
    nz = nlp.load_cols.shape[1]
    ql = slice(lay.n_core, lay.n_core + m)
    R, rho = pt.R, nlp.hand.contact_radius
    dx = np.zeros((n, 3, nz))
    dx[:, :dpos, lay.trans] = np.eye(dpos)
    dx[:, :, lay.rot] = -(skews(xk - pt.t) @ pt.B)
    dx[:, :, ql] = R @ kk.J_HC
    if dwL is not None:
        dx += R @ dwL
    da = np.zeros((n, 3, nz))
    da[:, :, lay.trans] = Ro[:, :dpos]
    da[:, :, slice(lay.rot.start, lay.qt.stop)] = Ro @ pt.dW[:n]
    da[:, :dpos, cols_p] += np.eye(dpos)
    da[:, :, cols_r] = -(skews(a0) @ Jl)
    dN = np.zeros((n, 3, nz))
    dN[:, :, cols_r] = -(skews(N) @ Jl)
    for c, gs in enumerate(lay.gamma):
        if gs.stop > gs.start:
            dN[c, :, gs] = Ro @ pt.sp.dm[c]
            if rho[c] > 0:
                da[c, :, gs] += Ro @ (rho[c] * pt.sp.dm[c])
    return dx, da, dN


def _one_load(pt: Point, nlp, k: int, kk, disp, pd, Wk: np.ndarray, dWk, out: LoadedStatics,
              jac: bool) -> None:
    """Load k's rows of :func:`loaded_statics`, written into out: kk its kinematics at q^g_k,
    disp its :func:`_displacement`, pd its spheres' distances (:func:`_depth_springs`)."""
    model, lay, ll, hand = nlp.model, nlp.layout, nlp.loads, nlp.hand
    n, m, dpos = model.n, model.m, nlp.dpos
    nz = nlp.load_cols.shape[1]
    ql = slice(lay.n_core, lay.n_core + m)
    y, R, B, t = pt.y, pt.R, pt.B, pt.t
    k_n, k_t, _ = model.k_contact
    kt_ = k_t if model.contact_model != "PC" else 0.0
    M = pt.sp.m
    rho = np.asarray(hand.contact_radius, dtype=float)[:, None]  # (n, 1) [m]
    sph = rho[:, 0] > 0
    roll = bool(sph.any())
    # the fastened springs' normal stiffness: a contact sphere's is on its depth instead
    cN = np.where(sph, 0.0, k_n) - kt_
    xt = pt.W[:n] + t + (rho * M if roll else 0.0)  # (a contact sphere: c^t + ρ m)
    nr = lay.rot.stop - lay.rot.start

    qk = y[ll.q[k]]
    dp, Ro, Jl, cols_p, cols_r = disp
    J_k, pH = kk.J_HC, kk.p_HC
    if roll:  # the link point that touched, c + w at q^g_k
        _, wH, _, dwH = rolling_offsets(pt, kk, rho, nr, nr + 2 * m, jac)
        J_k, pH = J_k - skews(wH) @ kk.Jw_HL, pH + wH
    xk = pH @ R.T + t
    a = xt @ Ro.T + dp  # the touched material points, displaced
    N = M @ Ro.T
    e = xk - a
    ne = dots(N, e)
    f1 = kt_ * e + (cN * ne)[:, None] * N
    z, dz = kk.p_HC @ R.T + t, None  # the spheres' centres
    if roll and jac:
        dz = np.zeros((n, 3, nz))
        dz[:, :dpos, lay.trans] = np.eye(dpos)
        dz[:, :, lay.rot] = -(skews(z - t) @ B)
        dz[:, :, ql] = R @ kk.J_HC
    if roll:
        f2, G, df2, dG = _depth_springs(nlp, sph, z, dz, dp, Ro, Jl, cols_p, cols_r, pd)
    else:
        f2, G, df2, dG = np.zeros((n, 3)), None, None, None
    Nn = N if G is None else np.where(sph[:, None], G, N)  # each contact's normal
    fk = f1 + f2
    tau = model.stiffness * (y[lay.qr] - qk)
    out.f[k], out.fn[k], out.tau[k] = fk, dots(Nn, fk), tau
    f1H, f2H = f1 @ R, f2 @ R  # Rᵀ f_c
    JT, JzT = J_k.transpose(0, 2, 1), kk.J_HC.transpose(0, 2, 1)
    out.h[k] = tau - ((JT @ f1H[:, :, None]) + (JzT @ f2H[:, :, None]))[:, :, 0].sum(axis=0)
    r1, r2 = xk - dp, z - dp
    out.wrench[k, :3] = fk.sum(axis=0) + Wk[:3]
    out.wrench[k, 3:] = (cross3(r1, f1) + cross3(r2, f2)).sum(axis=0) + Wk[3:]
    if not jac:
        return
    dwL = _spread(lay, ql, dwH, nz) if roll else None
    dx, da, dN = _point_jacobians(pt, nlp, kk, xk, a - dp, N, Ro, Jl, cols_p, cols_r, dwL)
    de = dx - da
    dne = (N[:, None, :] @ de)[:, 0] + (e[:, None, :] @ dN)[:, 0]
    df1 = kt_ * de + cN[:, None, None] * (N[:, :, None] * dne[:, None, :]
                                          + ne[:, None, None] * dN)
    dfk = df1 if df2 is None else df1 + df2
    dNn = dN if dG is None else np.where(sph[:, None, None], dG, dN)
    out.df[k] = dfk
    out.dfn[k] = (Nn[:, None, :] @ dfk)[:, 0] + (fk[:, None, :] @ dNn)[:, 0]
    out.dFF[k] = (fk[:, None, :] @ dfk)[:, 0]
    # hand equilibrium: d(Rᵀ f) = Rᵀ df (+ [Rᵀ f]× Jr on the palm's rotation)
    dh = out.dh[k]
    for JT_, fH, df_ in ((JT, f1H, df1), (JzT, f2H, df2)):
        if df_ is None:
            continue
        dfH = R.T @ df_
        dfH[:, :, lay.rot] += skews(fH) @ pt.Jr
        dh -= (JT_ @ dfH).sum(axis=0)
    dh[:, lay.qr] += np.diag(model.stiffness)
    dh[:, ql] -= np.diag(model.stiffness) + hand.contact_hessians_dot(kk, f1H + f2H)
    if roll:  # the torques Jwᵀ (w × F_H) through w and Jw (rolling.rolling_torques)
        dh += (kk.Jw_HL.transpose(0, 2, 1) @ skews(f1H) @ dwL).sum(axis=0)
        dh[:, ql] -= hand.contact_angular_hessians_dot(kk, np.cross(wH, f1H))
    dr1 = dx.copy()
    dr1[:, :dpos, cols_p] -= np.eye(dpos)
    dM = skews(r1) @ df1 - skews(f1) @ dr1
    if df2 is not None:
        dr2 = dz.copy()
        dr2[:, :dpos, cols_p] -= np.eye(dpos)
        dM = dM + skews(r2) @ df2 - skews(f2) @ dr2
    out.dwrench[k, :3] = dfk.sum(axis=0) + dWk[:3]
    out.dwrench[k, 3:] = dM.sum(axis=0) + dWk[3:]


# --------------------------------------------------------------------------------- the groups
class _LoadGroup(ConstraintGroup):
    """A group with ``per`` rows per load, load after load, whose Jacobian rows are written
    through each load's local columns (``cols``, :func:`load_columns`)."""

    def __init__(self, cols: np.ndarray, per: int, nz: int):
        super().__init__(cols.shape[0] * per, nz)
        self.cols, self.per = cols, per

    def put(self, jacobian: np.ndarray, J: np.ndarray) -> None:
        """J: shape (K, per, w), each load's rows over its local columns."""
        r0, per = self.rows.start, self.per
        for k, cols in enumerate(self.cols):
            jacobian[r0 + k * per:r0 + (k + 1) * per, cols] = J[k]


class LoadControllability(_LoadGroup):
    """Each loaded state's hand equilibrium: (K_q (q^r − q^g_k) − Σ_c J_c(q^g_k)ᵀ f_c) / τ0."""

    name, kind, unit = "load_controllability", "eq", "τ0"

    def __init__(self, cols: np.ndarray, m: int, tau0: float, nz: int):
        super().__init__(cols, m, nz)
        self.tau0 = float(tau0)

    def compute(self, pt, value, jacobian):
        ls = pt.loaded
        value[self.rows] = ls.h.reshape(-1) / self.tau0
        if jacobian is not None:
            self.put(jacobian, ls.dh / self.tau0)


class LoadEquilibrium(_LoadGroup):
    """Each loaded state's object equilibrium with its load: (Σ f + w_F) / F0 and
    (Σ (x_c − δp) × f_c + w_M) / (F0 L) (planar: F_x, F_y, M_z)."""

    name, kind, unit = "load_equilibrium", "eq", "F0, F0·L"

    def __init__(self, cols: np.ndarray, planar: bool, F0: float, L: float, nz: int):
        self.sel = _PLANAR_WRENCH if planar else np.arange(6)
        self.eq_unit = np.array([F0] * 3 + [F0 * L] * 3)[self.sel]
        super().__init__(cols, self.sel.size, nz)

    def compute(self, pt, value, jacobian):
        ls = pt.loaded
        value[self.rows] = (ls.wrench[:, self.sel] / self.eq_unit).reshape(-1)
        if jacobian is not None:
            self.put(jacobian, ls.dwrench[:, self.sel] / self.eq_unit[:, None])


class LoadFriction(_LoadGroup):
    """Each loaded state's friction cones, smoothed and conservative as :class:`Friction`'s:
    PCWF (μ f_n − sqrt(|f_t|² + (ε F0)²)) / F0 ≥ 0, PC f_n / F0 ≥ 0 (μ with the margin)."""

    name, kind, unit = "load_friction", "ineq", "F0"

    def __init__(self, cols: np.ndarray, n: int, contact_model: str, mu: float, F0: float,
                 nz: int):
        if contact_model not in ("PC", "PCWF"):
            raise ValueError(f"LoadFriction: expected a contact model PC or PCWF, got "
                             f"{contact_model!r}")
        super().__init__(cols, n, nz)
        self.pc_only, self.mu, self.F0 = contact_model == "PC", float(mu), float(F0)

    def compute(self, pt, value, jacobian):
        ls, F0, mu = pt.loaded, self.F0, self.mu
        fn = ls.fn
        if self.pc_only:
            value[self.rows] = fn.reshape(-1) / F0
            if jacobian is not None:
                self.put(jacobian, ls.dfn / F0)
            return
        ft2 = np.maximum(np.einsum("kci,kci->kc", ls.f, ls.f) - fn * fn, 0.0)
        sq = np.sqrt(ft2 + (CONE_EPS * F0) ** 2)
        value[self.rows] = ((mu * fn - sq) / F0).reshape(-1)
        if jacobian is not None:
            dft2_half = ls.dFF - fn[:, :, None] * ls.dfn
            self.put(jacobian, (mu * ls.dfn - dft2_half / sq[:, :, None]) / F0)


class LoadTorqueUpper(ConstraintGroup):
    """Each loaded state's upper torque bounds [15]: (τ^u_j ∓ K_j (q^r_j − q^g_kj)) / τ0 ≥ 0
    for the loaded joints with a finite τ^u_j (``joints``), rows alternating; linear."""

    name, kind, unit = "load_torque_upper", "ineq", "τ0"

    def __init__(self, ll: LoadLayout, qr: slice, joints: np.ndarray, tau_upper: np.ndarray,
                 stiffness: np.ndarray, tau0: float):
        self.joints = np.asarray(joints, dtype=int)
        super().__init__(ll.count * 2 * self.joints.size, ll.size)
        self.ll, self.qr, self.tau0 = ll, qr, float(tau0)
        self.K = np.asarray(stiffness, dtype=float)[self.joints]
        self.b = np.repeat(np.asarray(tau_upper, dtype=float)[self.joints], 2)
        self.sign = np.tile([-1.0, 1.0], self.joints.size)

    def constant_jacobian(self, J):
        j, r0 = self.joints, self.rows.start
        for k, qs in enumerate(self.ll.q):
            for i, jj in enumerate(j):
                for s, sg in enumerate((-1.0, 1.0)):
                    row = r0 + (k * j.size + i) * 2 + s
                    J[row, self.qr.start + jj] = sg * self.K[i] / self.tau0
                    J[row, qs.start + jj] = -sg * self.K[i] / self.tau0

    def compute(self, pt, value, jacobian):
        if not self.size:
            return
        tau = pt.loaded.tau[:, self.joints]  # (K, j)
        value[self.rows] = ((self.b + self.sign * np.repeat(tau, 2, axis=1)) / self.tau0
                            ).reshape(-1)


def loaded_groups(nlp) -> list[ConstraintGroup]:
    """The loaded stage's groups (module doc), for :meth:`GraspNLP._make_groups`."""
    model, ll = nlp.model, nlp.loads
    cols, nz = nlp.load_cols, ll.size
    return [LoadControllability(cols, model.m, model.tau0, nz),
            LoadEquilibrium(cols, nlp.planar, model.F0, model.L, nz),
            LoadFriction(cols, model.n, model.contact_model, model.mu, model.F0, nz),
            LoadTorqueUpper(ll, nlp.layout.qr, nlp.upper_idx, model.tau_upper, model.stiffness,
                            model.tau0)]


# ------------------------------------------------------------------------- the loaded stage
def load_wrenches(model, R: np.ndarray, mean_fn: float) -> np.ndarray:
    """The problem's loads as world wrenches for a grasp whose palm turns by R and whose mean
    normal force is mean_fn [N]: shape (K, 6) (force [N], moment [N·m])."""
    la = load_arrays(model.spec.loads, model.L)
    W = la.wrench * np.where(la.relative, mean_fn, 1.0)[:, None]
    W[la.palm, :3] = W[la.palm, :3] @ R.T
    W[la.palm, 3:] = W[la.palm, 3:] @ R.T
    return W

