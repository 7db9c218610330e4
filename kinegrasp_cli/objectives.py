"""Objective terms beyond the joint energy: the robust objective's friction term
(``objective: robust``, docs/robustness.md) and the paper's stiffness match (eq. 22).

    U = (1/n) Σ_c r_c / μ²,   r_c = |f_t,c|² / (f_n,c² + (0.1 F0)²)

the contacts' mean squared friction usage (a contact's usage |f_t| / (μ f_n) is the share of
its cone it uses; the regularisation keeps U smooth for any f_n, as the squeeze's friction
demand does), with μ as stated.  The objective is the joint energy in its natural unit plus
``robust_weight`` times U: a weight of 1 prices a mean squared usage of 1 (every contact on
its cone's edge) as one natural unit of joint energy, τ0² / min K_q.
"""

from __future__ import annotations

import math

import numpy as np

from .constraints import Statics, dots
from .geometry import skew


def friction_usage(st: Statics, layout, mu: float, F0: float, jac: bool
                   ) -> tuple[float, np.ndarray | None]:
    """U at the compliant statics st, with its gradient over y (shape (nz,), None without
    jac).  layout: the NLP's (its γ columns receive the contacts' own derivatives)."""
    F, fn = st.F, st.fn
    n = fn.size
    den = fn * fn + (0.1 * F0) ** 2
    ft2 = dots(F, F) - fn * fn
    scale = 1.0 / (n * mu * mu)
    U = float(np.sum(ft2 / den)) * scale
    if not jac:
        return U, None
    dr = ((2.0 * st.dFF - 2.0 * fn[:, None] * st.dfn) / den[:, None]
          - (2.0 * ft2 * fn / den**2)[:, None] * st.dfn) * scale  # (n, w + a)
    g = np.zeros(layout.size)
    g[st.shared] = dr[:, :st.w].sum(axis=0)
    for c, gs in enumerate(layout.gamma):
        if gs.stop > gs.start:
            g[gs] += dr[c, st.w:st.w + (gs.stop - gs.start)]
    return U, g


def stiffness_match(model, lay, R, Jr, kg, M, DM, jac: bool = True):
    """||K_q − J^T K' J||_F at q^g (paper eq. 22), in units of min(K_q); with its gradient
    (None without jac).

    J stacks the world contact-point Jacobians; K'_c = k_t I + (k_n − k_t) m mᵀ (PCWF) or
    k_n m mᵀ (PC) is the contact stiffness in world coordinates.  Since Jᵀ K' J is
    invariant to the palm rotation, it is computed in the palm frame with m_H = R^T m.
    M, DM: the contacts' inward normals (n, 3) and their derivatives (n, 3, a).  model: the
    Kinestatic; lay: the NLP's Layout; R, Jr: the palm rotation and its Jacobian; kg: the hand's
    kinematics at q^g.
    """
    m, nz = model.m, lay.size
    k_n, k_t, _ = model.k_contact
    pc = model.contact_model != "PC"
    Hg = model.hand.contact_hessians(kg) if jac else None  # (n, 3, m, m): dJ_HC[c,:,a]/dq_b
    A = np.diag(model.stiffness).astype(float)
    dA = np.zeros((m, m, nz)) if jac else None
    for c in range(model.n):
        mW, dmW = M[c], DM[c]
        mH = R.T @ mW
        kt_, kn_ = (k_t, k_n) if pc else (0.0, k_n)
        Kc = kt_ * np.eye(3) + (kn_ - kt_) * np.outer(mH, mH)
        J = kg.J_HC[c]
        A -= J.T @ Kc @ J
        if not jac:
            continue
        dmH = np.zeros((3, nz))
        dmH[:, lay.rot] = skew(mH) @ Jr
        gs = lay.gamma[c]
        if gs.stop > gs.start:
            dmH[:, gs] = R.T @ dmW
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
    if not jac:
        return f, None
    df = np.einsum("ab,abz->z", A, dA) / (max(nrm, 1e-300) * unit)
    return f, df
