"""The robust objective's friction term (``objective: robust``, docs/robustness.md).

    U = (1/n) Σ_c r_c / μ²,   r_c = |f_t,c|² / (f_n,c² + (0.1 F0)²)

the contacts' mean squared friction usage (a contact's usage |f_t| / (μ f_n) is the share of
its cone it uses; the regularisation keeps U smooth for any f_n, as the squeeze's friction
demand does), with μ as stated.  The objective is the joint energy in its natural unit plus
``robust_weight`` times U: a weight of 1 prices a mean squared usage of 1 (every contact on
its cone's edge) as one natural unit of joint energy, τ0² / min K_q.
"""

from __future__ import annotations

import numpy as np

from .constraints import Statics, dots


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
