"""The grasp NLP's constraint groups: one object per group, owning its rows, its natural unit,
its value and its exact Jacobian (paper equation numbers in brackets).

A group is built once per (model, stage) from problem constants and is immutable afterwards
(:class:`~kinegrasp_cli.problem.GraspNLP` shares it through ``model.nlp_constants``).  At a
point it reads the per-evaluation workspace :class:`Point` (the palm, the touching
configuration's kinematics, the surface points and, but for the touch stage, the contact
forces and torques, :class:`Statics`) and writes its rows::

    group.compute(point, value, jacobian)   # writes value[group.rows], jacobian[group.rows]

into the stacked vector of its kind, shape (n_kind,), and its Jacobian, shape (n_kind, nz)
(None for the values alone); the entries of :meth:`ConstraintGroup.constant_jacobian` (those
that never change, written once into the NLP's template) are in place on entry.
``group.value(point)`` and ``group.jacobian(point)`` give the group's rows alone.  Residuals are
in the group's natural unit (``unit``): lengths / L, forces / F0, moments / (F0 L), torques /
τ0 (SPEC §1.5).  ``eq`` rows are zero at a solution, ``ineq`` rows non-negative.

===============  =================  ====  ========  =========================================

``clearance_object`` (ObjectClearance) and ``clearance_fingers`` (FingerClearance), ineq,
unit L: (D − margin) / L ≥ 0 at q^t and q^g.  These groups (hand.geometry, docs/volumes.md)
read ``Point.shapes``: per configuration the world positions of the shapes' segment ends and their Jacobians, and
measure signed distances with :mod:`kinegrasp_cli.clearance`.

The loaded stage's groups (``load_controllability``, ``load_equilibrium``, eq;
``load_friction``, ``load_torque_upper``, ineq) live in :mod:`kinegrasp_cli.loaded` and read
``Point.loaded``.

Contact spheres (``hand.fingers[i].contact_sphere``, SPEC §7) have no group of their own:
``reach`` (Reach's radii) puts a sphere's centre on the offset surface s − ρ m, and the
finger has no ``align`` rows (Align's contacts); its springs and torques are the statics'
(:mod:`kinegrasp_cli.rolling`).

Adding a group: write a subclass (its constructor checks its inputs and computes everything
that does not depend on the point; ``compute`` only reads the point) and list it in
:meth:`GraspNLP._make_groups`; its test goes in ``tests/test_constraints.py``.
"""

from __future__ import annotations

from typing import ClassVar, NamedTuple

import numpy as np

from .clearance import segment_distances, segment_pair_distances
from .geometry import skew, skews
from .hand import HandKinematics
from .shapes import SurfacePoint

_Z = np.array([0.0, 0.0, 1.0])
_Z_CROSS = skew(_Z)  # planar tangent t = z × m
_SIGNS = np.array([1.0, -1.0])  # the two sign-split halves of the SF cone
_PLANAR_WRENCH = np.array([0, 1, 5])  # F_x, F_y, M_z of the wrench (F, M)

# Smoothing of ||f_t|| in the friction cone, as a fraction of F0 (conservative).
CONE_EPS = 1e-3


def dots(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Row-wise dot products, shape (k, 3) twice -> (k,), rounded as ``a @ b`` is."""
    return (A[:, None, :] @ B[:, :, None])[:, 0, 0]


# ------------------------------------------------------------------- per-evaluation workspace
class Statics(NamedTuple):
    """The contact forces and joint torques at one point (not the touch stage).

    Per-contact Jacobians are arrays (n, ·, q) over per-contact columns: a block shared by every
    contact (the layout's columns ``shared``, the first ``w`` of q; None in the rigid stage,
    whose shared columns enter the torques only) and the contact's own columns ``own`` (its
    force variables in the rigid stage, then its γ).  Jacobian fields are None for the values
    alone.

    F: shape (n, 3) [N], world forces of finger c on the object, dF (n, 3, q).
    fn: shape (n,) [N], their normal parts, dfn (n, q); dFF: (n, q), d(|F|²/2).
    ftau: shape (n,) [N·m] torsional moments (SF; else None), dftau (n, q).
    Fsum, Msum: shape (3,) each, Σ F_c [N] and Σ s_c × F_c + f_τ a_c [N·m], dM (n, 3, q).
    tau: shape (m,) [N·m], the torques the torque bounds bound (compliant: K (q^r − q^g);
        rigid: Σ J_c(q^t)ᵀ W_c); dtau: shape (m, nz), or None when constant (compliant).
    tau_c: shape (m,) [N·m], Σ J_c(q^g)ᵀ W_c (compliant; else None), with P (n, m, q), its
        per-contact Jacobians at fixed q, and Hq (m, m), d tau_c / d q^g at fixed forces.
    shared, w, own: the per-contact columns (above).
    """

    F: np.ndarray
    dF: np.ndarray | None
    fn: np.ndarray
    dfn: np.ndarray | None
    dFF: np.ndarray | None
    ftau: np.ndarray | None
    dftau: np.ndarray | None
    Fsum: np.ndarray
    Msum: np.ndarray
    dM: np.ndarray | None
    tau: np.ndarray
    dtau: np.ndarray | None
    tau_c: np.ndarray | None
    P: np.ndarray | None
    Hq: np.ndarray | None
    shared: slice | None
    w: int
    own: slice
    kin: HandKinematics  # the hand's kinematics at the configuration that transmits them
    dq: np.ndarray | None = None  # compliant: q^r − q^g, shape (m,) [rad or m]


class Point:
    """Everything the groups read at one unscaled point y (rebuilt for every point).

    R: shape (3, 3), R_WH.  Jr: shape (3, n_rot), with ``d(Rᵀ w)/d rot = [Rᵀ w]× Jr`` for w fixed
    in the world (the right Jacobian of SO(3); planar: e_z).  B: shape (3, n_rot), ``R Jr``, with
    ``d(R v)/d rot = −[R v]× B`` for v fixed in the palm.  t: shape (3,), the palm position [m].
    kt: the hand's kinematics at q^t.  W: shape (n + k, 3), ``R p`` for the contact points, then
    the chain points, with dW: shape (n + k, 3, n_rot + m), their Jacobians over (rot | q^t).
    sp: the contacts' surface points, fields shaped (n, 3) and (n, 3, a).
    U: shape (n, 3), the pad normals R u_HC (None without alignment), with dU (n, 3, n_rot + m).
    align_skews: shape (n, 3, 3), [e]× of the NLP's tangent-basis axes.
    statics: the forces and torques (None in the touch stage).
    """

    # (a slotted class: built once per evaluation, its statics set after the forces)
    __slots__ = ("y", "R", "Jr", "B", "t", "kt", "W", "dW", "sp", "U", "dU", "align_skews",
                 "statics", "shapes", "loaded")

    def __init__(self, y: np.ndarray, R: np.ndarray, Jr: np.ndarray, B: np.ndarray,
                 t: np.ndarray, kt: HandKinematics, W: np.ndarray, dW: np.ndarray | None,
                 sp: SurfacePoint, U: np.ndarray | None, dU: np.ndarray | None,
                 align_skews: np.ndarray):
        self.y, self.R, self.Jr, self.B, self.t, self.kt = y, R, Jr, B, t, kt
        self.W, self.dW, self.sp, self.U, self.dU = W, dW, sp, U, dU
        self.align_skews = align_skews
        self.statics: Statics | None = None
        self.shapes: tuple[ShapePoints, ...] = ()  # hand.geometry: at q^t (and q^g)
        self.loaded = None  # the loaded stage's states (kinegrasp_cli.loaded.LoadedStatics)


class ShapePoints(NamedTuple):
    """The collision shapes' segment ends at one configuration, world frame (hand.geometry).

    A, B: shape (s, 3) [m], the ends a and b of every shape; dA, dB: shape (s, 3, nz), their
    Jacobians over y (None for the values alone).
    """

    A: np.ndarray
    B: np.ndarray
    dA: np.ndarray | None
    dB: np.ndarray | None


# ------------------------------------------------------------------ per-contact own columns
class OwnEntries(NamedTuple):
    """Flat indices of a group's rows against their contacts' own columns: ``rel`` into the
    group's own (size, nz) block, ``idx`` into the stacked (rows, nz) matrix, once the group
    is placed (:meth:`ConstraintGroup.place`)."""

    idx: np.ndarray
    valid: np.ndarray | None  # None: every entry is written
    rel: np.ndarray

    def put(self, J: np.ndarray, G: np.ndarray) -> None:
        """Write G, shape (k, r, q_own), into J (C-contiguous, shape (rows, nz))."""
        np.put(J, self.idx, G if self.valid is None else G.reshape(-1)[self.valid])

    def shifted(self, offset: int) -> OwnEntries:
        """The entries of the same rows placed ``offset`` flat entries further."""
        return OwnEntries(self.rel + offset, self.valid, self.rel)


class OwnColumns:
    """Each contact's own columns of the decision vector: its force variables (rigid stage),
    then its γ (none at a fixed region point); hides the flat indices ``rows * nz + cols``."""

    def __init__(self, layout, a: int):
        """layout: the decision vector's; a: the surface's parameter count (γ per contact)."""
        n, fd = len(layout.gamma), layout.force_dim
        free = np.array([c for c, g in enumerate(layout.gamma) if g.stop > g.start], dtype=int)
        self.nz = layout.size
        self.gcols = np.zeros((n, a), dtype=int)
        self.gcols[free] = np.array([np.arange(g.start, g.stop) for g in layout.gamma
                                     if g.stop > g.start], dtype=int).reshape(-1, a)
        self.has_g = np.zeros((n, a), dtype=bool)
        self.has_g[free] = True
        self.fcols = np.array([np.arange(f.start, f.stop) for f in layout.force]).reshape(n, fd)

    def entries(self, rows: np.ndarray, owner: np.ndarray, forces: bool) -> OwnEntries:
        """rows: shape (k, r), row indices within a block; owner: shape (k,), their contacts;
        forces: whether the own columns begin with the contact's force variables."""
        cols, valid = self.gcols[owner], self.has_g[owner]
        if forces:
            cols = np.concatenate([self.fcols[owner], cols], axis=1)
            valid = np.concatenate([np.ones((len(owner), self.fcols.shape[1]), dtype=bool),
                                    valid], axis=1)
        idx = rows[:, :, None] * self.nz + cols[:, None, :]
        valid = np.broadcast_to(valid[:, None, :], idx.shape)
        if valid.all():
            return OwnEntries(idx, None, idx)
        return OwnEntries(idx[valid], valid.reshape(-1), idx[valid])

    def per_contact(self, r: int, forces: bool = False) -> OwnEntries:
        """r rows per contact, contact after contact."""
        n = self.gcols.shape[0]
        return self.entries(np.arange(n * r).reshape(n, r), np.arange(n), forces)

    def summed(self, size: int, forces: bool) -> OwnEntries:
        """``size`` rows that every contact's own columns enter (sums over contacts)."""
        n = self.gcols.shape[0]
        return self.entries(np.broadcast_to(np.arange(size), (n, size)), np.arange(n), forces)


# --------------------------------------------------------------------------------- the groups
class ConstraintGroup:
    """One block of rows of the NLP's equality (``eq``) or inequality (``ineq``) constraints.

    name: the group's name in diagnoses (``worst_violation``); kind: "eq" | "ineq"; unit: the
    natural unit its residual is measured in; size: its number of rows; rows: its rows in the
    stacked constraint vector of its kind (set when the NLP stacks its groups).
    """

    name: ClassVar[str]
    kind: ClassVar[str]
    unit: ClassVar[str]

    def __init__(self, size: int, nz: int):
        if size < 0 or nz <= 0:
            raise ValueError(f"{type(self).__name__}: expected size >= 0 and nz > 0, got "
                             f"size {size}, nz {nz}")
        self.size = int(size)
        self.nz = int(nz)
        self.rows = slice(0, self.size)

    def place(self, start: int) -> None:
        """Put the group's rows at ``start`` of its kind's stacked vector (:func:`stack`)."""
        self.rows = slice(start, start + self.size)
        for k, v in list(vars(self).items()):
            if isinstance(v, OwnEntries):
                setattr(self, k, v.shifted(start * self.nz))

    def __repr__(self) -> str:
        r = self.rows
        return f"{type(self).__name__}({self.name}, {self.kind}, rows {r.start}:{r.stop})"

    def constant_jacobian(self, J: np.ndarray) -> None:
        """Write the Jacobian entries of the rows ``self.rows`` that never change into J, the
        stacked Jacobian of the group's kind, shape (n_kind, nz)."""

    def compute(self, pt: Point, value: np.ndarray, jacobian: np.ndarray | None) -> None:
        """Write the values at pt into ``value[self.rows]`` (value: the stacked constraint
        vector of the group's kind, shape (n_kind,)) and, when jacobian is not None, their
        Jacobian over y into ``jacobian[self.rows]`` (shape (n_kind, nz)), whose entries of
        :meth:`constant_jacobian` are in place on entry.  (The stacked arrays, not views of
        the rows: a view per group and per evaluation would cost more than the group.)"""
        raise NotImplementedError

    # (for tests and diagnosis; the NLP writes into its stacked arrays instead)
    def value(self, pt: Point) -> np.ndarray:
        """The rows' values at pt, shape (size,)."""
        out = np.zeros(self.rows.stop)
        self.compute(pt, out, None)
        return out[self.rows]

    def jacobian(self, pt: Point) -> np.ndarray:
        """The rows' Jacobian over y at pt, shape (size, nz) (pt must carry Jacobians)."""
        J = np.zeros((self.rows.stop, self.nz))
        self.constant_jacobian(J)
        self.compute(pt, np.zeros(self.rows.stop), J)
        return J[self.rows]

    def violation(self, value: np.ndarray) -> float:
        """The largest violation among the rows' values (0 when none is violated)."""
        if not value.size:
            return 0.0
        if self.kind == "eq":
            return float(np.max(np.abs(value)))
        return float(max(0.0, -np.min(value)))


class _TouchGroup(ConstraintGroup):
    """A group of the touching configuration: columns (rot | q^t) are one block."""

    def __init__(self, size: int, layout, own: OwnEntries | None):
        super().__init__(size, layout.size)
        self.rq = slice(layout.rot.start, layout.qt.stop)
        self.nr = layout.n_rot
        self.own = own


class Reach(_TouchGroup):
    """Reachability [1]: x^t_c − s(γ_c) = 0, D_pos rows per contact, in units of L.

    radius: shape (n,) [m], the contact spheres' radii ρ_c (0: a fixed contact point), or
    None for none: a contact sphere touches at x^t_c = c^t_c + ρ_c m_c (its centre c^t_c is
    the hand's contact point ``pt.W``), so its rows are c^t_c − (s_c − ρ_c m_c): the centre on
    the offset surface (SPEC §7).
    """

    name, kind, unit = "reach", "eq", "L"

    def __init__(self, layout, cols: OwnColumns, n: int, L: float,
                 radius: np.ndarray | None = None):
        self.dpos = 2 if layout.planar else 3
        super().__init__(n * self.dpos, layout, cols.per_contact(self.dpos))
        self.n, self.L, self.trans = n, float(L), layout.trans
        rho = None if radius is None else np.asarray(radius, dtype=float)
        if rho is not None and (rho.shape != (n,) or not np.all(rho >= 0)):
            raise ValueError(f"Reach: expected radii of shape ({n},), >= 0, got "
                             f"{np.asarray(radius).tolist()}")
        self.rho = None if rho is None or not rho.any() else rho[:, None]

    def constant_jacobian(self, J):
        J[self.rows, self.trans] = np.tile(np.eye(self.dpos), (self.n, 1)) / self.L

    def compute(self, pt, value, jacobian):
        n, dpos, L, rho = self.n, self.dpos, self.L, self.rho
        if rho is None:
            value[self.rows] = ((pt.W[:n] + pt.t - pt.sp.s)[:, :dpos] / L).reshape(-1)
        else:
            value[self.rows] = ((pt.W[:n] + pt.t + rho * pt.sp.m - pt.sp.s)[:, :dpos]
                                / L).reshape(-1)
        if jacobian is not None:
            jacobian[self.rows, self.rq] = (pt.dW[:n, :dpos] / L).reshape(n * dpos, -1)
            ds = pt.sp.ds if rho is None else pt.sp.ds - rho[:, :, None] * pt.sp.dm
            self.own.put(jacobian, -ds[:, :dpos] / L)


class Align(_TouchGroup):
    """Normal alignment [2], tangent part: u^t_c · t_i(γ_c) = 0 (planar: t = z × m; spatial:
    t1 = normalize(e × m), t2 = m × t1 with the NLP's per-contact axes e).

    contacts: shape (k,), the contacts that have these rows (None: all n).  A contact on a
    fingertip sphere has none: its normal is aligned by construction (SPEC §7).
    """

    name, kind, unit = "align", "eq", "1"

    def __init__(self, layout, cols: OwnColumns, n: int, contacts: np.ndarray | None = None):
        r = 1 if layout.planar else 2
        self.sel = None if contacts is None else np.asarray(contacts, dtype=int)
        if self.sel is None:
            super().__init__(n * r, layout, cols.per_contact(r))
        else:
            k = self.sel.size
            super().__init__(k * r, layout,
                             cols.entries(np.arange(k * r).reshape(k, r), self.sel, False))
        self.planar = layout.planar

    def compute(self, pt, value, jacobian):
        U, M, DM, sel = pt.U, pt.sp.m, pt.sp.dm, self.sel
        SkE = pt.align_skews
        if sel is not None:
            U, M, DM, SkE = U[sel], M[sel], DM[sel], SkE[sel]
        if self.planar:  # t = z × m
            T = (M @ _Z_CROSS.T)[:, None, :]
        else:  # t1 = normalize(e × m), t2 = m × t1
            SkM = skews(M)
            V = (SkE @ M[:, :, None])[:, :, 0]
            nv = np.sqrt(dots(V, V))[:, None]
            T1 = V / nv
            T2 = (SkM @ T1[:, :, None])[:, :, 0]
            T = np.concatenate([T1[:, None], T2[:, None]], axis=1)
        value[self.rows] = (T @ U[:, :, None]).reshape(-1)
        if jacobian is None:
            return
        dU = pt.dU if sel is None else pt.dU[sel]
        if self.planar:
            dT = (_Z_CROSS @ DM)[:, None]
        else:
            X1 = SkE @ DM
            dT1 = (X1 - T1[:, :, None] * (T1[:, None, :] @ X1)) / nv[:, :, None]
            dT2 = SkM @ dT1 - skews(T1) @ DM
            dT = np.concatenate([dT1[:, None], dT2[:, None]], axis=1)
        jacobian[self.rows, self.rq] = (T @ dU).reshape(-1, dU.shape[2])
        self.own.put(jacobian, (U[:, None, None, :] @ dT)[:, :, 0])


class AlignCos(_TouchGroup):
    """Normal alignment [2], the side: u^t_c · m_c ≥ 0.  (On a fingertip sphere: the contact
    lies on the hemisphere about the pad normal u, since the contact point is c + ρ m.)"""

    name, kind, unit = "align_cos", "ineq", "1"

    def __init__(self, layout, cols: OwnColumns, n: int):
        super().__init__(n, layout, cols.per_contact(1))

    def compute(self, pt, value, jacobian):
        U, M = pt.U, pt.sp.m
        value[self.rows] = dots(U, M)
        if jacobian is not None:
            jacobian[self.rows, self.rq] = (M[:, None, :] @ pt.dU)[:, 0]
            self.own.put(jacobian, U[:, None, :] @ pt.sp.dm)


class NonPenetration(_TouchGroup):
    """Non-penetration [3]: m_c · (s_c − r_i) / L ≥ 0 for the chain origins r_i of finger c
    (chain_finger: shape (k,), the finger of each constrained origin)."""

    name, kind, unit = "nonpenetration", "ineq", "L"

    def __init__(self, layout, cols: OwnColumns, n: int, chain_finger: np.ndarray, L: float):
        cf = np.asarray(chain_finger, dtype=int)
        if cf.ndim != 1 or (cf.size and not (0 <= cf.min() and cf.max() < n)):
            raise ValueError(f"NonPenetration: expected chain_finger of shape (k,) in [0, {n}), "
                             f"got {cf.tolist()}")
        super().__init__(cf.size, layout, cols.entries(np.arange(cf.size)[:, None], cf, False))
        self.n, self.cf, self.L = n, cf, float(L)
        self.trans, self.dpos = layout.trans, 2 if layout.planar else 3

    def compute(self, pt, value, jacobian):
        n, cf, L = self.n, self.cf, self.L
        S, DS, M, DM = pt.sp
        Mk = M[cf]
        gap = S[cf] - (pt.W[n:] + pt.t)
        value[self.rows] = (Mk * gap).sum(axis=1) / L
        if jacobian is not None:
            jacobian[self.rows, self.trans] = -Mk[:, :self.dpos] / L
            jacobian[self.rows, self.rq] = -(Mk[:, None, :] @ pt.dW[n:])[:, 0] / L
            self.own.put(jacobian, (gap[:, None, :] @ DM[cf] + (M[:, None, :] @ DS)[cf]) / L)


class Separation(_TouchGroup):
    """Finger-finger separation of the contact points (beyond the paper):
    (|s_c − s_d|² − d_min²) / L² ≥ 0 per pair c < d."""

    name, kind, unit = "separation", "ineq", "L²"

    def __init__(self, layout, cols: OwnColumns, n: int, min_separation: float, L: float):
        if not min_separation > 0:
            raise ValueError(f"Separation: expected min_separation > 0, got {min_separation}")
        pairs = [(c, d) for c in range(n) for d in range(c + 1, n)]
        super().__init__(len(pairs), layout, None)
        self.pc = np.array([c for c, _ in pairs], dtype=int)
        self.pd = np.array([d for _, d in pairs], dtype=int)
        rows = np.arange(len(pairs))[:, None]
        self.own_c = cols.entries(rows, self.pc, False)
        self.own_d = cols.entries(rows, self.pd, False)
        self.d2, self.L = float(min_separation) ** 2, float(L)

    def compute(self, pt, value, jacobian):
        S, DS, L = pt.sp.s, pt.sp.ds, self.L
        diff = S[self.pc] - S[self.pd]
        value[self.rows] = (dots(diff, diff) - self.d2) / L**2
        if jacobian is not None:
            self.own_c.put(jacobian, 2.0 * (diff[:, None, :] @ DS[self.pc]) / L**2)
            self.own_d.put(jacobian, -2.0 * (diff[:, None, :] @ DS[self.pd]) / L**2)


# --------------------------------------------------------------- groups on forces and torques
class Equilibrium(ConstraintGroup):
    """Object equilibrium [9]: Σ_c F_c / F0 = 0 and Σ_c (s_c × F_c + f_τ a_c) / (F0 L) = 0
    (planar: F_x, F_y, M_z)."""

    name, kind, unit = "equilibrium", "eq", "F0, F0·L"

    def __init__(self, layout, cols: OwnColumns, F0: float, L: float, rigid: bool):
        self.sel = _PLANAR_WRENCH if layout.planar else slice(None)
        self.eq_unit = np.array([F0] * 3 + [F0 * L] * 3)[self.sel]
        super().__init__(self.eq_unit.size, layout.size)
        self.own = cols.summed(self.size, rigid)

    def compute(self, pt, value, jacobian):
        st = pt.statics
        value[self.rows] = np.concatenate([st.Fsum, st.Msum])[self.sel] / self.eq_unit
        if jacobian is not None:
            unit = self.eq_unit[:, None]
            dW = np.concatenate([st.dF, st.dM], axis=1)[:, self.sel]
            if st.shared is not None:
                jacobian[self.rows, st.shared] = dW[:, :, :st.w].sum(axis=0) / unit
            self.own.put(jacobian, dW[:, :, st.own] / unit)


class Controllability(ConstraintGroup):
    """Force controllability [13]: (K_q (q^r − q^g) − Σ_c J_c(q^g)ᵀ W_c) / τ0 = 0 (compliant
    stage; its q^r columns are constant)."""

    name, kind, unit = "controllability", "eq", "τ0"

    def __init__(self, layout, cols: OwnColumns, stiffness: np.ndarray, tau0: float):
        K = np.asarray(stiffness, dtype=float)
        if K.shape != (layout.m,):
            raise ValueError(f"Controllability: expected stiffness of shape ({layout.m},), got "
                             f"{K.shape}")
        super().__init__(layout.m, layout.size)
        self.K_diag, self.tau0, self.qr = np.diag(K), float(tau0), layout.qr
        self.qgc = slice(layout.n_rot + layout.m, layout.n_rot + 2 * layout.m)  # in the block
        self.own = cols.summed(self.size, False)

    def constant_jacobian(self, J):
        J[self.rows, self.qr] = self.K_diag / self.tau0

    def compute(self, pt, value, jacobian):
        st, tau0 = pt.statics, self.tau0
        value[self.rows] = (st.tau - st.tau_c) / tau0
        if jacobian is not None:
            X = -st.P[:, :, :st.w].sum(axis=0)
            X[:, self.qgc] -= st.Hq
            X[:, self.qgc] -= self.K_diag
            jacobian[self.rows, st.shared] = X / tau0
            self.own.put(jacobian, -st.P[:, :, st.own] / tau0)


class Friction(ConstraintGroup):
    """Friction cone [10], smoothed and conservative: PCWF (μ f_n − sqrt(|f_t|² + (ε F0)²)) / F0
    ≥ 0; SF the two sign-split halves of ||f_t||/μ + |f_τ|/ν ≤ f_n; PC f_n / F0 ≥ 0."""

    name, kind, unit = "friction", "ineq", "F0"

    def __init__(self, layout, cols: OwnColumns, n: int, contact_model: str, mu: float,
                 nu: float, F0: float, rigid: bool):
        if contact_model not in ("PC", "PCWF", "SF"):
            raise ValueError(f"Friction: expected a contact model PC, PCWF or SF, got "
                             f"{contact_model!r}")
        self.pc_only, self.torsion = contact_model == "PC", contact_model == "SF"
        r = 2 if self.torsion else 1
        super().__init__(n * r, layout.size)
        self.F0, self.mu, self.nu = float(F0), float(mu), float(nu)
        self.own = cols.per_contact(r, rigid)

    def cone(self, st: Statics, value: np.ndarray) -> np.ndarray | None:
        """Write the rows' values into value; return their Jacobians, shape (n, r, q), over
        the per-contact columns (None without them)."""
        F, fn, dfn, dFF, ftau, dftau = st.F, st.fn, st.dfn, st.dFF, st.ftau, st.dftau
        F0, mu, nu = self.F0, self.mu, self.nu
        if self.pc_only:
            value[self.rows] = fn / F0
            return None if dfn is None else dfn[:, None, :] / F0
        ft2 = np.maximum(dots(F, F) - fn * fn, 0.0)
        sq = np.sqrt(ft2 + (CONE_EPS * F0) ** 2)
        if self.torsion:  # two sign-split halves of ||f_t||/μ + |f_τ|/ν ≤ f_n
            value[self.rows] = (((fn - sq / mu)[:, None] - _SIGNS * ftau[:, None] / nu) / F0).reshape(-1)
        else:
            value[self.rows] = (mu * fn - sq) / F0
        if dfn is None:
            return None
        dft2_half = dFF - fn[:, None] * dfn  # ½ d|f_t|² (the factors 2 are exact)
        if self.torsion:
            rest = dfn - dft2_half / (sq * mu)[:, None]
            return (rest[:, None, :] - _SIGNS[:, None] * dftau[:, None, :] / nu) / F0
        return ((mu * dfn - dft2_half / sq[:, None]) / F0)[:, None, :]

    def compute(self, pt, value, jacobian):
        st = pt.statics
        Jc = self.cone(st, value)
        if jacobian is not None:
            if st.shared is not None:
                jacobian[self.rows, st.shared] = Jc[:, :, :st.w].reshape(-1, st.w)
            self.own.put(jacobian, Jc[:, :, st.own])


def _joint_indices(joints, m: int, who: str) -> np.ndarray:
    j = np.asarray(joints, dtype=int)
    if j.ndim != 1 or (j.size and not (0 <= j.min() and j.max() < m)):
        raise ValueError(f"{who}: expected joint indices of shape (k,) in [0, {m}), got "
                         f"{np.asarray(joints).tolist()}")
    return j


class _AffineTorque(ConstraintGroup):
    """Rows (b + S τ) / τ0 ≥ 0, S shape (k, m), b shape (k,): constant Jacobian in the compliant
    stage (τ = K (q^r − q^g), dtau_const shape (m, nz)), (S dτ) / τ0 in the rigid stage."""

    unit = "τ0"

    def __init__(self, S: np.ndarray, b: np.ndarray, tau0: float, nz: int,
                 dtau_const: np.ndarray | None):
        S, b = np.asarray(S, dtype=float), np.asarray(b, dtype=float)
        if S.ndim != 2 or b.shape != (S.shape[0],):
            raise ValueError(f"{type(self).__name__}: expected S of shape (k, m) and b of shape "
                             f"(k,), got {S.shape} and {b.shape}")
        super().__init__(S.shape[0], nz)
        self.S, self.b, self.tau0, self.dtau_const = S, b, float(tau0), dtau_const

    def constant_jacobian(self, J):
        if self.dtau_const is not None:
            J[self.rows] = (self.S @ self.dtau_const) / self.tau0

    def compute(self, pt, value, jacobian):
        st = pt.statics
        value[self.rows] = (self.b + self.S @ st.tau) / self.tau0
        if st.dtau is not None and jacobian is not None:
            jacobian[self.rows] = (self.S @ st.dtau) / self.tau0


class TorqueUpper(_AffineTorque):
    """Upper torque bounds [15]: (τ^u_j − τ_j) / τ0 ≥ 0 and (τ^u_j + τ_j) / τ0 ≥ 0 for the
    loaded joints j with a finite τ^u_j (``joints``), rows alternating."""

    name, kind = "torque_upper", "ineq"

    def __init__(self, joints: np.ndarray, tau_upper: np.ndarray, m: int, tau0: float, nz: int,
                 dtau_const: np.ndarray | None):
        joints, eye = _joint_indices(joints, m, "TorqueUpper"), np.eye(m)
        S = [sg * eye[j] for j in joints for sg in (-1.0, 1.0)]
        b = [tau_upper[j] for j in joints for _ in (0, 1)]
        super().__init__(np.array(S).reshape(-1, m), np.array(b, dtype=float), tau0, nz,
                         dtau_const)


class SignedTorqueLower(_AffineTorque):
    """Lower torque bounds [16] with known signs (Stage.signs): (s_j τ_j − τ^l_j) / τ0 ≥ 0 for
    the loaded joints j with τ^l_j > 0 (``joints``); linear, unlike :class:`TorqueLower`."""

    name, kind = "torque_lower", "ineq"

    def __init__(self, joints: np.ndarray, tau_lower: np.ndarray, signs, m: int, tau0: float,
                 nz: int, dtau_const: np.ndarray | None):
        if len(signs) != m:
            raise ValueError(f"SignedTorqueLower: expected {m} signs, got {len(signs)}")
        joints, eye = _joint_indices(joints, m, "SignedTorqueLower"), np.eye(m)
        S = [float(signs[j]) * eye[j] for j in joints]
        b = [-tau_lower[j] for j in joints]
        super().__init__(np.array(S).reshape(-1, m), np.array(b, dtype=float), tau0, nz,
                         dtau_const)


class TorqueLower(ConstraintGroup):
    """Lower torque bounds [16], smooth: (τ_j² − (τ^l_j)²) / τ0² ≥ 0 for the loaded joints j
    with τ^l_j > 0 (``joints``).  dtau_const: shape (m, nz), d τ / d y in the compliant stage."""

    name, kind, unit = "torque_lower", "ineq", "τ0²"

    def __init__(self, joints: np.ndarray, tau_lower: np.ndarray, tau0: float, nz: int,
                 dtau_const: np.ndarray | None):
        self.joints = _joint_indices(joints, len(tau_lower), "TorqueLower")
        super().__init__(self.joints.size, nz)
        self.tau_lower2 = np.asarray(tau_lower, dtype=float)[self.joints] ** 2
        self.tau0 = float(tau0)
        self.dtau_lo = None if dtau_const is None else dtau_const[self.joints]

    def compute(self, pt, value, jacobian):
        lo, tau0, st = self.joints, self.tau0, pt.statics
        if not lo.size:
            return
        tau = st.tau
        value[self.rows] = (tau[lo] ** 2 - self.tau_lower2) / tau0**2
        if jacobian is not None:
            dtau_lo = self.dtau_lo if st.dtau is None else st.dtau[lo]
            jacobian[self.rows] = (2.0 * tau[lo] / tau0**2)[:, None] * dtau_lo


class Squeeze(ConstraintGroup):
    """Rigid stage without lower torque bounds: the contacts push, Σ_c f_n / F0 − 0.1 n ≥ 0."""

    name, kind, unit = "squeeze", "ineq", "F0"

    def __init__(self, layout, cols: OwnColumns, n: int, F0: float):
        super().__init__(1, layout.size)
        self.n, self.F0, self.nr = n, float(F0), layout.n_rot
        self.own = cols.summed(1, True)

    def compute(self, pt, value, jacobian):
        st = pt.statics
        value[self.rows.start] = st.fn.sum() / self.F0 - 0.1 * self.n
        if jacobian is not None:
            self.own.put(jacobian, st.dfn[:, None, self.nr:] / self.F0)


class SqueezeEach(ConstraintGroup):
    """Rigid stage with Stage.squeeze: every contact pushes, f_n / F0 − squeeze ≥ 0."""

    name, kind, unit = "squeeze_c", "ineq", "F0"

    def __init__(self, layout, cols: OwnColumns, n: int, F0: float, squeeze: float):
        super().__init__(n, layout.size)
        self.F0, self.squeeze, self.nr = float(F0), float(squeeze), layout.n_rot
        self.own = cols.per_contact(1, True)

    def compute(self, pt, value, jacobian):
        st = pt.statics
        value[self.rows] = st.fn / self.F0 - self.squeeze
        if jacobian is not None:
            self.own.put(jacobian, st.dfn[:, None, self.nr:] / self.F0)


class TouchLimits(ConstraintGroup):
    """q^t's joint limits [4] as rows when q^t is not a variable (Stage.touch_offset):
    q^t_j − q_lo ≥ 0 for the finite lower limits, then q_hi − q^t_j ≥ 0 for the upper ones."""

    name, kind, unit = "touch_limits", "ineq", "rad or m"

    def __init__(self, layout, lower: np.ndarray, upper: np.ndarray):
        lo_idx, hi_idx = (np.flatnonzero(np.isfinite(b)) for b in (lower, upper))
        self.idx = np.concatenate([lo_idx, hi_idx])
        self.sign = np.repeat([1.0, -1.0], [lo_idx.size, hi_idx.size])
        self.limit = np.concatenate([lower[lo_idx], upper[hi_idx]])
        super().__init__(self.idx.size, layout.size)
        self.qt = layout.qt

    def constant_jacobian(self, J):  # d(sign · (q^t_j − limit))/dq^t_j = sign
        J[self.rows.start + np.arange(self.idx.size), self.qt.start + self.idx] = self.sign

    def compute(self, pt, value, jacobian):
        value[self.rows] = self.sign * (pt.y[self.qt][self.idx] - self.limit)


class ObjectClearance(ConstraintGroup):
    """Object clearance (hand.geometry): (D − margin_r) / L ≥ 0 per row, D the signed
    distance of a shape (capsule or sphere) to the object (:func:`clearance.segment_distances`
    minus its radius), rows given as (configuration, shape, margin_r): configuration 0 is q^t,
    1 is q^g (``Point.shapes``).  Gradient by the envelope theorem, ``n* ((1 − t*) dA + t* dB)``.
    """

    name, kind, unit = "clearance_object", "ineq", "L"

    def __init__(self, surface, config: np.ndarray, shape: np.ndarray, radius: np.ndarray,
                 margin: np.ndarray, L: float, nz: int):
        config, shape = np.asarray(config, dtype=int), np.asarray(shape, dtype=int)
        radius, margin = np.asarray(radius, dtype=float), np.asarray(margin, dtype=float)
        if not (config.shape == shape.shape == radius.shape == margin.shape and config.ndim == 1):
            raise ValueError(f"ObjectClearance: expected config, shape, radius and margin of one "
                             f"shape (k,), got {config.shape}, {shape.shape}, {radius.shape}, "
                             f"{margin.shape}")
        if config.size and not set(np.unique(config)) <= {0, 1}:
            raise ValueError(f"ObjectClearance: expected configurations 0 (q^t) or 1 (q^g), got "
                             f"{sorted(set(config.tolist()))}")
        super().__init__(config.size, nz)
        self.surface, self.L = surface, float(L)
        self.config, self.shape, self.offset = config, shape, radius + margin
        self.parts = [(c, np.flatnonzero(config == c)) for c in (0, 1) if (config == c).any()]

    def compute(self, pt, value, jacobian):
        # (no warm start from the last evaluation: a point's values must not depend on which
        # points were evaluated before it, to the last bit)
        for c, rows in self.parts:  # rows: the group's own; + rows.start: the stacked ones
            sp = pt.shapes[c]
            idx = self.shape[rows]
            sd = segment_distances(self.surface, sp.A[idx], sp.B[idx])
            out = self.rows.start + rows
            value[out] = (sd.d - self.offset[rows]) / self.L
            if jacobian is not None:
                jacobian[out] = ((sd.dA[:, None, :] @ sp.dA[idx])[:, 0]
                                 + (sd.dB[:, None, :] @ sp.dB[idx])[:, 0]) / self.L


class FingerClearance(ConstraintGroup):
    """Hand-shape clearance (hand.geometry): (|c_i − c_j| − r_i − r_j − margin) / L ≥ 0 per
    pair of shapes (i, j) (on different fingers, or a palm shape and a finger's), closed form
    (:func:`clearance.segment_pair_distances`).  pairs: per configuration (0: q^t, 1: q^g),
    its pairs, shape (p_c, 2) int; the rows are the configurations' pairs one after another."""

    name, kind, unit = "clearance_fingers", "ineq", "L"

    def __init__(self, pairs: dict[int, np.ndarray], radius: np.ndarray, margin: float,
                 L: float, nz: int):
        if not set(pairs) <= {0, 1}:
            raise ValueError(f"FingerClearance: expected configurations 0 or 1, got "
                             f"{sorted(pairs)}")
        radius = np.asarray(radius, dtype=float)
        self.parts = []
        start = 0
        for c, pc in sorted(pairs.items()):
            pc = np.asarray(pc, dtype=int).reshape(-1, 2)
            if len(pc):
                i, j = pc[:, 0], pc[:, 1]
                self.parts.append((c, i, j, radius[i] + radius[j] + float(margin),
                                   slice(start, start + len(pc))))
                start += len(pc)
        super().__init__(start, nz)
        self.L = float(L)

    def compute(self, pt, value, jacobian):
        L = self.L
        for c, i, j, offset, own in self.parts:
            sp = pt.shapes[c]
            d = segment_pair_distances(sp.A[i], sp.B[i], sp.A[j], sp.B[j])
            rows = slice(self.rows.start + own.start, self.rows.start + own.stop)
            value[rows] = (d.d - offset) / L
            if jacobian is not None:
                jacobian[rows] = ((d.dA1[:, None, :] @ sp.dA[i])[:, 0]
                                  + (d.dB1[:, None, :] @ sp.dB[i])[:, 0]
                                  + (d.dA2[:, None, :] @ sp.dA[j])[:, 0]
                                  + (d.dB2[:, None, :] @ sp.dB[j])[:, 0]) / L


def stack(groups: list[ConstraintGroup]) -> dict[str, int]:
    """Give each group its rows: the equality groups one after another, then the inequality
    groups, in list order.  Returns the number of rows per kind, {"eq": n_eq, "ineq": n_in}."""
    n = {"eq": 0, "ineq": 0}
    names = [g.name for g in groups]
    if len(set(names)) != len(names):
        raise ValueError(f"stack: expected distinct group names, got {', '.join(names)}")
    for g in groups:
        g.place(n[g.kind])
        n[g.kind] += g.size
    return n
