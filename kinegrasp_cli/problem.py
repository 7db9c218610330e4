"""The grasp NLP: variable layout, objective, constraints and their exact Jacobians.

Decision vector (SPEC §1.2), addressed only through :class:`Layout`'s named slices::

    y = (palm pose, q^t, q^g, q^r, γ_1 .. γ_n)

The palm pose is ``(x, y, θ)`` for planar problems and ``(t, φ)`` otherwise, with
``R_WH = R0 exp(φ)`` about the restart's initial rotation ``R0`` (no singularity near the start).
Contacts with a fixed region point have no γ variables.

The optimizer works on the scaled vector ``z = y / scale`` (translations in units of the object
size ``L``, the rigid stage's contact forces in units of ``force_unit · F0``, everything else as
is) and sees residuals in natural units (lengths / L, forces / F0,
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
nonpenetration     ineq  m_c · (s_c − r_i) / L ≥ 0 for every chain origin r_i (but those  [3]
                         that repeat another's row: model.distinct_chain_points)
separation         ineq  (|s_c − s_d|² − d_min²) / L² ≥ 0 per finger pair (optional, not in the paper)
friction           ineq  (μ f_n − sqrt(|f_t|² + (ε F0)²)) / F0 ≥ 0 (PCWF; SF: two
                         sign-split halves of ||f_t||/μ + |f_τ|/ν ≤ f_n; PC: f_n ≥ 0) [10]
torque_upper       ineq  (τ^u ∓ τ_j) / τ0 ≥ 0                                         [15]
torque_lower       ineq  (τ_j² − (τ^l_j)²) / τ0² ≥ 0                                   [16]
touch_limits       ineq  q^t − q_lo ≥ 0, q_hi − q^t ≥ 0 (finite limits; only with
                         Stage.touch_offset, where q^t is not a variable)          [4]
=================  ====  ==================================================================

Joint limits [4, 14] are variable bounds (but for q^t with Stage.touch_offset).  The smoothed
friction cone is *conservative*: it implies the exact cone, so verification with the exact
form can only be easier.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from .geometry import (
    rotation_z,
    skew,
    skews,
    so3_exp,
    so3_left_jacobian_inverse,
    so3_log,
    so3_right_jacobian,
)
from .hand import HandKinematics
from .model import Kinestatic
from .shapes import SurfacePoint

_Z = np.array([0.0, 0.0, 1.0])
_EZ_COL = _Z[:, None]  # planar: the one rotation parameter turns about z
_Z_CROSS = skew(_Z)  # planar tangent t = z × m
_SIGNS = np.array([1.0, -1.0])  # the two sign-split halves of the SF cone

# Smoothing of ||f_t|| in the friction cone, as a fraction of F0 (conservative).
CONE_EPS = 1e-3
# Stages whose constants a model keeps (GraspNLP._build; one per torque-sign pattern and
# stage kind: a handful per problem), the oldest dropped first.
NLP_CONSTANTS_KEPT = 64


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


class Values(NamedTuple):
    """The objective and constraint values at one point z (scaled), without derivatives."""

    f: float
    ceq: np.ndarray  # (n_eq,)
    cin: np.ndarray  # (n_in,)  feasible when >= 0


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
    touch_offset: compliant stage only: when s > 0, the optimizer's variables for q^t are the
        offsets ``x_t = (q^t − q^g) / s`` from the grasping configuration (in units of s rad
        or m), so that a step in q^g carries q^t along and holds the contact deflections,
        which the stiff contact springs turn into large forces; q^t's joint limits [4] become
        the rows ``touch_limits``.  The same problem, conditioned for a stiff refinement.
    """

    touch: bool = False
    rigid: bool = False
    tau_lower_scale: float = 1.0
    alignment: bool | None = None  # override the problem's normal alignment (None: as stated)
    signs: tuple[float, ...] | None = None
    squeeze: float = 0.0
    demand_power: int = 0
    touch_offset: float = 0.0


class _Point(NamedTuple):
    """The palm and the touching configuration at one point y: what every stage needs.

    R: shape (3, 3), R_WH.  Jr: shape (3, n_rot), with ``d(Rᵀ w)/d rot = [Rᵀ w]× Jr`` for w fixed
    in the world (the right Jacobian of SO(3); planar: e_z).  B: shape (3, n_rot), ``R Jr``, with
    ``d(R v)/d rot = −[R v]× B`` for v fixed in the palm.  t: shape (3,), the palm position [m].
    kt: the hand's kinematics at q^t.  W: shape (n + k, 3), ``R p`` for the contact points, then
    the chain points, with dW: shape (n + k, 3, n_rot + m), their Jacobians over (rot | q^t).
    sp: the contacts' surface points, fields shaped (n, 3) and (n, 3, a).
    """

    R: np.ndarray
    Jr: np.ndarray
    B: np.ndarray
    t: np.ndarray
    kt: HandKinematics
    W: np.ndarray
    dW: np.ndarray
    sp: SurfacePoint


def _dots(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Row-wise dot products, shape (k, 3) twice -> (k,), rounded as ``a @ b`` is."""
    return (A[:, None, :] @ B[:, :, None])[:, 0, 0]


def _rotate(R: np.ndarray, V: np.ndarray) -> np.ndarray:
    """R v for every row v of V, shape (k, 3) -> (k, 3), rounded as ``R @ v`` is."""
    return (R @ V[:, :, None])[:, :, 0]


def _rot_jacobian(W: np.ndarray, B: np.ndarray) -> np.ndarray:
    """d(R v)/d rot for palm-fixed vectors v, from W = R v, shape (k, 3) -> (k, 3, n_rot)."""
    return -(skews(W) @ B)


class GraspNLP:
    """Objective, constraints and exact Jacobians of one restart's NLP.

    R0: shape (3, 3), the palm rotation about which ``φ`` is measured (spatial problems).
    align_axes: shape (n, 3), per contact a world axis far from the expected normal, used to build
        a smooth tangent basis ``t1 = normalize(e × m)``, ``t2 = m × t1`` for the alignment
        equations (avoids the pole singularity of any one global tangent field).
    force_unit: the rigid stage's force variables (and torsional moments) are in units of
        ``force_unit`` times F0 (resp. F0 L) in z.  The problem is the same; only the
        optimizer's view of it changes (SLSQP's first quasi-Newton step and phase 1's trust
        region treat every variable of z alike).  :func:`kinegrasp_cli.solve.solve_restart`
        gives its rigid stage the root mean square of the start's contact forces
        (:func:`kinegrasp_cli.solve.force_unit`).
    """

    def __init__(self, model: Kinestatic, R0: np.ndarray, align_axes: np.ndarray, stage: Stage,
                 force_unit: float = 1.0):
        self.R0 = np.asarray(R0, dtype=float)
        self.align_axes = np.asarray(align_axes, dtype=float)
        shared = model.nlp_constants.get(stage)
        if shared is None:
            self._build(model, stage)
            shared = {k: v for k, v in vars(self).items() if k not in ("R0", "align_axes")}
            if len(model.nlp_constants) >= NLP_CONSTANTS_KEPT:
                del model.nlp_constants[next(iter(model.nlp_constants))]
            model.nlp_constants[stage] = shared
        else:
            vars(self).update(shared)
        if force_unit != 1.0:  # (the shared scale is read-only: this NLP gets its own)
            self.scale = self.scale.copy()
            for sl in self.layout.force:
                self.scale[sl] *= force_unit
        self._align_skews = skews(self.align_axes)  # [e]× of the tangent-basis axes
        self._cache_key: bytes | None = None
        self._values_key: bytes | None = None
        self._cache: Evaluation | None = None
        self._values: Values | None = None
        self._surface_key: bytes | None = None
        self._surface: SurfacePoint | None = None
        self.n_evaluations = 0
        self.n_values = 0  # evaluations of the values alone (:meth:`values`)

    def _build(self, model: Kinestatic, stage: Stage) -> None:
        """Everything that depends on the model and the stage alone (not on R0 or the
        alignment axes): a restart builds several NLPs per stage, and every restart the same
        ones, so these are built once per (model, stage) and shared (read-only) through
        ``model.nlp_constants``."""
        self.model = model
        self.hand = model.hand
        self.surface = model.surface
        self.stage = stage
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
        chains = model.chain_points
        self._chains = (np.arange(self.hand.k) if chains is None else np.asarray(chains, dtype=int))
        self._all_chains = self._chains.size == self.hand.k
        self.chain_finger = np.asarray(self.hand.chain_finger, dtype=int)[self._chains]
        self.alignment = model.alignment if stage.alignment is None else (stage.alignment and model.alignment)
        # Stage.touch_offset: q^t = q^g + s x_t (0: q^t is a variable itself)
        self.offset = stage.touch_offset if not (stage.touch or stage.rigid) else 0.0
        # its rows touch_limits, sign · (q^t_j − limit) ≥ 0: the finite lower limits, then upper
        lo, hi = self.hand.lower, self.hand.upper
        lo_idx, hi_idx = (np.flatnonzero(np.isfinite(b)) if self.offset else np.zeros(0, int)
                          for b in (lo, hi))
        self._limit_idx = np.concatenate([lo_idx, hi_idx])
        self._limit_sign = np.repeat([1.0, -1.0], [lo_idx.size, hi_idx.size])
        self._limit_value = np.concatenate([lo[lo_idx], hi[hi_idx]])
        self._energy_unit = model.tau0**2 / float(np.min(model.stiffness))
        self._build_groups()
        self._build_constants()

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
            if self.offset:
                ineq.append(("touch_limits", self._limit_idx.size))
        self.groups: list[Group] = []
        for kind, lst in (("eq", eq), ("ineq", ineq)):
            o = 0
            for name, k in lst:
                self.groups.append(Group(name, kind, slice(o, o + k)))
                o += k
            setattr(self, "n_eq" if kind == "eq" else "n_in", o)
        self._rows = {g.name: g.rows for g in self.groups}

    def _build_constants(self) -> None:
        """Index arrays and matrices that every evaluation uses (they depend on the layout)."""
        model, lay, stage = self.model, self.layout, self.stage
        n, m, nz, dpos, L, F0 = model.n, model.m, lay.size, self.dpos, model.L, model.F0
        a, fd, nr = self.surface.dim, lay.force_dim, lay.n_rot
        self._nr = nr
        self._blk = slice(lay.rot.start, lay.qg.stop)  # rot | q^t | q^g, contiguous
        self._free = np.array([c for c, g in enumerate(lay.gamma) if g.stop > g.start], dtype=int)
        self._gblock = slice(lay.qr.stop, lay.n_core)  # the free contacts' γ, one after another
        self._fblock = slice(lay.n_core, lay.size)
        self._gamma0 = np.array([np.zeros(a) if g is None else np.asarray(g, dtype=float)
                                 for g in model.gamma_fixed]).reshape(n, a)
        # rows of (F, M) in the equilibrium group (planar: F_x, F_y, M_z)
        self._eq_sel = np.array([0, 1, 5]) if self.planar else slice(None)
        self._eq_unit = np.array([F0] * 3 + [F0 * L] * 3)[self._eq_sel]
        self._K_diag = np.diag(model.stiffness)
        self._dtau_spring = np.zeros((m, nz))  # d(K (q^r − q^g)) / dy
        self._dtau_spring[:, lay.qr] = self._K_diag
        self._dtau_spring[:, lay.qg] = -self._K_diag
        # rigid stage, over (rot | own force | own γ): d F (with friction) and d f_τ (SF)
        self._dF_rigid = np.zeros((n, 3, nr + fd + a))
        self._dF_rigid[:, :dpos, nr:nr + dpos] = np.eye(dpos)
        self._dftau_rigid = np.zeros((n, nr + fd + a))
        self._dftau_rigid[:, nr + fd - 1] = 1.0
        self._ez = np.tile(_Z, (n, 1))
        self._zeros_own = np.zeros((n, 3, a))  # d Δ / d γ: Δ = x^g − x^t does not depend on γ
        self._pair_idx = (np.array([c for c, _ in self.pairs], dtype=int),
                          np.array([d for _, d in self.pairs], dtype=int))

        # ---- torque bounds [15, 16] affine in τ, rows (b + S τ) / τ0: τ^u ∓ τ_j for the upper
        # bounds, then s_j τ_j − τ^l_j for the lower ones when signs are given
        if not stage.touch:
            u, lo, eye = self.upper_idx, self.lower_idx, np.eye(m)
            S = [sg * eye[j] for j in u for sg in (-1.0, 1.0)]
            b = [model.tau_upper[j] for j in u for _ in (0, 1)]
            if stage.signs is not None:
                S += [float(stage.signs[j]) * eye[j] for j in lo]
                b += [-self.tau_lower[j] for j in lo]
            start = self._rows["torque_upper"].start
            self._torque_affine = (slice(start, start + len(b)), np.array(S).reshape(-1, m),
                                   np.array(b, dtype=float))
            self._tau_lower2 = self.tau_lower[lo] ** 2
            self._dtau_spring_lo = self._dtau_spring[lo]

        # ---- the Jacobians' entries that never change, copied into every evaluation
        self._Jeq0 = np.zeros((self.n_eq, nz))
        self._Jin0 = np.zeros((self.n_in, nz))
        self._Jeq0[self._rows["reach"], lay.trans] = np.tile(np.eye(dpos), (n, 1)) / L
        if not (stage.touch or stage.rigid):
            self._Jeq0[self._rows["controllability"], lay.qr] = self._K_diag / model.tau0
            self._torque_rows(np.zeros(m), self._dtau_spring, np.zeros(self.n_in), self._Jin0)
        if self.offset:  # touch_limits: d(sign · (q^t_j − limit))/dq^t_j = sign
            rows = self._rows["touch_limits"].start + np.arange(self._limit_idx.size)
            self._Jin0[rows, lay.qt.start + self._limit_idx] = self._limit_sign

        # ---- flat indices (into (rows, nz) matrices) of rows against each contact's own
        # columns: its force variables (rigid stage only), then its γ (none at a fixed point)
        gcols = np.zeros((n, a), dtype=int)
        gcols[self._free] = np.array([np.arange(g.start, g.stop) for g in lay.gamma
                                      if g.stop > g.start], dtype=int).reshape(-1, a)
        has_g = np.zeros((n, a), dtype=bool)
        has_g[self._free] = True
        fcols = np.array([np.arange(f.start, f.stop) for f in lay.force]).reshape(n, fd)

        def own_index(rows, owner, forces):
            """rows shape (k, r) of the contacts ``owner`` (k,) -> (indices, valid)."""
            cols, valid = gcols[owner], has_g[owner]
            if forces:
                cols = np.concatenate([fcols[owner], cols], axis=1)
                valid = np.concatenate([np.ones((len(owner), fd), dtype=bool), valid], axis=1)
            idx = rows[:, :, None] * nz + cols[:, None, :]
            valid = np.broadcast_to(valid[:, None, :], idx.shape)
            return (idx, None) if valid.all() else (idx[valid], valid.reshape(-1))

        self._own: dict[str, tuple[np.ndarray, np.ndarray | None]] = {}
        contacts = np.arange(n)
        per_contact = {"reach": (dpos, False), "align": (1 if self.planar else 2, False),
                       "align_cos": (1, False), "friction": (2 if model.torsion else 1, stage.rigid),
                       "squeeze_c": (1, True)}  # name: (rows per contact, force columns?)
        for name, (r, forces) in per_contact.items():
            if name in self._rows:
                rows = self._rows[name].start + np.arange(n * r).reshape(n, r)
                self._own[name] = own_index(rows, contacts, forces)
        rows = self._rows["nonpenetration"].start + np.arange(len(self.chain_finger))[:, None]
        self._own["nonpenetration"] = own_index(rows, self.chain_finger, False)
        if self.pairs:
            rows = self._rows["separation"].start + np.arange(len(self.pairs))[:, None]
            self._own["separation_c"] = own_index(rows, self._pair_idx[0], False)
            self._own["separation_d"] = own_index(rows, self._pair_idx[1], False)
        # rows that every contact's own columns enter (sums over contacts)
        shared = {"equilibrium": self._rows.get("equilibrium"),
                  "controllability": self._rows.get("controllability"),
                  "squeeze": self._rows.get("squeeze")}
        if stage.rigid:
            shared.update(torques=slice(0, m), objective=slice(0, 1))  # of dtau (m, nz), df
        for name, sl in shared.items():
            if sl is not None:
                rows = np.broadcast_to(np.arange(sl.start, sl.stop), (n, sl.stop - sl.start))
                self._own[name] = own_index(rows, contacts, stage.rigid)

    # ------------------------------------------------------------------------- variable maps
    def y_from_z(self, z: np.ndarray) -> np.ndarray:
        y = z * self.scale
        if self.offset:  # q^t = q^g + s x_t
            y[self.layout.qt] = self.offset * y[self.layout.qt] + y[self.layout.qg]
        return y

    def z_from_y(self, y: np.ndarray) -> np.ndarray:
        if self.offset:
            y = y.copy()
            y[self.layout.qt] = (y[self.layout.qt] - y[self.layout.qg]) / self.offset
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

    def gamma_array(self, y: np.ndarray) -> np.ndarray:
        """The contacts' surface parameters at y, fixed ones included, shape (n, a)."""
        free = y[self._gblock].reshape(len(self._free), self.surface.dim)
        if len(self._free) == self.model.n:
            return free
        gam = self._gamma0.copy()
        gam[self._free] = free
        return gam

    def surface_points(self, y: np.ndarray) -> SurfacePoint:
        """The contacts' surface points at y (s, m and their derivatives; fields shaped
        (n, 3) and (n, 3, a)), computed as every evaluation computes them.

        The last result is remembered (an optimizer asks for a point's values, then its
        Jacobians; the squeeze's friction demand asks again: a third of the calls on
        Examples 1 and 2) and shared: callers must not modify its arrays (none does)."""
        gam = self.gamma_array(y)
        key = gam.tobytes()
        if key != self._surface_key:
            self._surface_key, self._surface = key, self.surface.evaluate_each(gam)
        return self._surface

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
        if self.offset:  # x_t: the offsets the joint ranges allow (the limits are rows)
            span = self.hand.upper - self.hand.lower
            lo[L.qt], hi[L.qt] = -span / self.offset, span / self.offset
        return lo / self.scale, hi / self.scale

    # ------------------------------------------------------------------------------ evaluate
    def evaluate(self, z: np.ndarray) -> Evaluation:
        key = z.tobytes()
        if key == self._cache_key:
            return self._cache
        ev = self._evaluate(self.y_from_z(z), True)
        # Chain rule for the variable map (in place: _evaluate's arrays are its own).
        qt, qg = self.layout.qt, self.layout.qg
        for a in (ev.df, ev.Jeq, ev.Jin):
            if self.offset:  # q^t = q^g + s x_t
                a[..., qg] += a[..., qt]
                a[..., qt] *= self.offset
            a *= self.scale
        self._cache_key, self._cache = key, ev
        self.n_evaluations += 1
        return ev

    def values(self, z: np.ndarray) -> Values | Evaluation:
        """The objective and constraint values at z alone, for points whose derivatives may
        never be asked for (an optimizer's trial points).  Cached like :meth:`evaluate`, and
        taken from its cache when z was evaluated in full: either way ``f``, ``ceq`` and
        ``cin`` are the numbers :meth:`evaluate` gives.  (0.33-0.48 of the cost of a full
        evaluation on Examples 1 and 2; 62% of the points SLSQP evaluates on Example 2 are
        such trials.)"""
        key = z.tobytes()
        if key == self._cache_key:
            return self._cache
        if key != self._values_key:
            ev = self._evaluate(self.y_from_z(z), False)
            self._values_key, self._values = key, Values(ev.f, ev.ceq, ev.cin)
            self.n_values += 1
        return self._values

    def _evaluate(self, y: np.ndarray, jac: bool) -> Evaluation:
        """Objective, constraints and (jac) Jacobians at the unscaled point y (fresh arrays).

        Without jac the Jacobian fields (df, Jeq, Jin) are None and only the values are
        computed: every row function below skips its derivatives then.
        """
        lay, nz = self.layout, self.layout.size
        R = self.palm_rotation(y)
        if self.planar:
            Jr = B = _EZ_COL
        else:
            Jr = so3_right_jacobian(y[lay.rot])
            B = R @ Jr
        t = np.zeros(3)
        t[: self.dpos] = y[lay.trans]
        # (the rigid stage's torques need J(q^t) for their values too)
        kt = self.hand.kinematics_at(y[lay.qt], jacobians=jac or self.stage.rigid)
        p_HR = kt.p_HR if self._all_chains else kt.p_HR[self._chains]
        W = np.concatenate([kt.p_HC, p_HR]) @ R.T
        dW = None
        if jac:
            J_HR = kt.J_HR if self._all_chains else kt.J_HR[self._chains]
            dW = np.concatenate([_rot_jacobian(W, B), R @ np.concatenate([kt.J_HC, J_HR])],
                                axis=2)
        pt = _Point(R, Jr, B, t, kt, W, dW, self.surface_points(y))

        ceq = np.zeros(self.n_eq)
        cin = np.zeros(self.n_in)
        Jeq = self._Jeq0.copy() if jac else None
        Jin = self._Jin0.copy() if jac else None
        self._touching_rows(pt, ceq, Jeq, cin, Jin)
        if self.stage.touch:
            return Evaluation(0.0, np.zeros(nz) if jac else None, ceq, Jeq, cin, Jin)
        if self.stage.rigid:
            return self._rigid(y, pt, ceq, Jeq, cin, Jin)
        return self._compliant(y, pt, ceq, Jeq, cin, Jin)

    def _put_own(self, J: np.ndarray, name: str, G: np.ndarray) -> None:
        """Write the entries of ``name``'s rows against each contact's own columns (its force
        variables in the rigid stage, then its γ), G shape (k, r, q), into J (see
        :meth:`_build_constants`)."""
        idx, valid = self._own[name]
        np.put(J, idx, G if valid is None else G.reshape(-1)[valid])

    # --------------------------------------------------------------- touching configuration
    def _touching_rows(self, pt: _Point, ceq, Jeq, cin, Jin) -> None:
        """Reach [1], alignment [2], non-penetration [3] and separation rows (every stage);
        their Jacobians too unless Jeq and Jin are None."""
        lay, L, n, dpos = self.layout, self.model.L, self.model.n, self.dpos
        R, B, t, kt = pt.R, pt.B, pt.t, pt.kt
        S, DS, M, DM = pt.sp
        jac = Jeq is not None

        rq = slice(lay.rot.start, lay.qt.stop)
        W, Wr = pt.W[:n], pt.W[n:]

        # ---- reachability [1] (its translation columns are in the Jacobian template)
        rows = self._rows["reach"]
        ceq[rows] = ((W + t - S)[:, :dpos] / L).reshape(-1)
        if jac:
            Jeq[rows, rq] = (pt.dW[:n, :dpos] / L).reshape(n * dpos, -1)
            self._put_own(Jeq, "reach", -DS[:, :dpos] / L)

        # ---- normal alignment [2]: tangent components and cosine of u = R u_HC against m
        if self.alignment:
            U = _rotate(R, kt.u_HC)
            if self.planar:  # t = z × m
                T = (M @ _Z_CROSS.T)[:, None, :]
            else:  # t1 = normalize(e × m), t2 = m × t1
                SkE, SkM = self._align_skews, skews(M)
                V = (SkE @ M[:, :, None])[:, :, 0]
                nv = np.sqrt(_dots(V, V))[:, None]
                T1 = V / nv
                T2 = (SkM @ T1[:, :, None])[:, :, 0]
                T = np.concatenate([T1[:, None], T2[:, None]], axis=1)
            ceq[self._rows["align"]] = (T @ U[:, :, None]).reshape(-1)
            cin[self._rows["align_cos"]] = _dots(U, M)
            if jac:
                # d u / d(rot, q^t) = −[u]× (B | R Jw_HL): both rotate the palm-fixed u_HC
                X = np.empty((n, 3, rq.stop - rq.start))
                X[:, :, :self._nr] = B
                X[:, :, self._nr:] = R @ kt.Jw_HL
                dU = -(skews(U) @ X)
                if self.planar:
                    dT = (_Z_CROSS @ DM)[:, None]
                else:
                    X1 = SkE @ DM
                    dT1 = (X1 - T1[:, :, None] * (T1[:, None, :] @ X1)) / nv[:, :, None]
                    dT2 = SkM @ dT1 - skews(T1) @ DM
                    dT = np.concatenate([dT1[:, None], dT2[:, None]], axis=1)
                Jeq[self._rows["align"], rq] = (T @ dU).reshape(-1, dU.shape[2])
                self._put_own(Jeq, "align", (U[:, None, None, :] @ dT)[:, :, 0])
                Jin[self._rows["align_cos"], rq] = (M[:, None, :] @ dU)[:, 0]
                self._put_own(Jin, "align_cos", U[:, None, :] @ DM)

        # ---- non-penetration [3], all chain origins at once
        rows = self._rows["nonpenetration"]
        cf = self.chain_finger
        Mk = M[cf]
        gap = S[cf] - (Wr + t)
        cin[rows] = (Mk * gap).sum(axis=1) / L
        if jac:
            Jn = Jin[rows]
            Jn[:, lay.trans] = -Mk[:, :dpos] / L
            Jn[:, rq] = -(Mk[:, None, :] @ pt.dW[n:])[:, 0] / L
            self._put_own(Jin, "nonpenetration",
                          (gap[:, None, :] @ DM[cf] + (M[:, None, :] @ DS)[cf]) / L)

        # ---- finger-finger separation of the contact points (beyond the paper)
        if self.pairs:
            rows = self._rows["separation"]
            pc, pd = self._pair_idx
            diff = S[pc] - S[pd]
            cin[rows] = (_dots(diff, diff) - self.model.min_separation**2) / L**2
            if jac:
                self._put_own(Jin, "separation_c", 2.0 * (diff[:, None, :] @ DS[pc]) / L**2)
                self._put_own(Jin, "separation_d", -2.0 * (diff[:, None, :] @ DS[pd]) / L**2)

    # ---------------------------------------------------------------------- compliant stage
    def _compliant(self, y, pt: _Point, ceq, Jeq, cin, Jin) -> Evaluation:
        """Contact springs [5-8], equilibrium [9], friction [10], controllability [13] and
        torque bounds [15, 16] at the grasping configuration q^g.

        A contact's quantities depend on the columns (rot | q^t | q^g), one contiguous block of
        width w, and on its own γ: their Jacobians are arrays (n, ·, w + a) over both.  Without
        Jacobians (Jeq None) only the values.
        """
        model, lay = self.model, self.layout
        m, nr = model.m, self._nr
        w = self._blk.stop - self._blk.start
        qgc = slice(nr + m, w)  # q^g within the block
        own = slice(w, None)
        R, B, kt = pt.R, pt.B, pt.kt
        M, DM = pt.sp.m, pt.sp.dm
        qg, qr = y[lay.qg], y[lay.qr]
        kg = self.hand.kinematics_at(qg, chains=False)  # (its J_HC carries the torques)
        k_n, k_t, _ = model.k_contact
        kt_ = k_t if model.contact_model != "PC" else 0.0
        jac = Jeq is not None

        # ---- spring law [5-8]: F = k_t Δ + (k_n − k_t)(m·Δ) m  (PC: k_n (m·Δ) m), Δ = x^g − x^t
        D = _rotate(R, kg.p_HC - kt.p_HC)
        dn = _dots(M, D)
        F = kt_ * D
        if k_n != kt_:  # (equal stiffnesses: the normal terms are exact zeros)
            F += ((k_n - kt_) * dn)[:, None] * M
        dD = ddn = dF = None
        if jac:
            dD = np.concatenate([_rot_jacobian(D, B), -pt.dW[:model.n, :, nr:], R @ kg.J_HC,
                                 self._zeros_own], axis=2)
            ddn = (M[:, None, :] @ dD)[:, 0]
            ddn[:, own] = (D[:, None, :] @ DM)[:, 0]
            dF = kt_ * dD
            if k_n != kt_:
                dF += (k_n - kt_) * (M[:, :, None] * ddn[:, None, :])
                dF[:, :, own] += ((k_n - kt_) * dn)[:, None, None] * DM
        ftau = dftau = None
        if model.torsion:
            ftau, dftau = self._torsion_spring(pt, kg, w, jac)
        Fsum, Msum, dM, tau_c, P, Hq = self._contact_wrenches(pt, kg, F, dF, ftau, dftau, own)

        # ---- equilibrium [9]
        rows = self._rows["equilibrium"]
        ceq[rows] = np.concatenate([Fsum, Msum])[self._eq_sel] / self._eq_unit
        if jac:
            unit = self._eq_unit[:, None]
            dW = np.concatenate([dF, dM], axis=1)[:, self._eq_sel]
            Jeq[rows, self._blk] = dW[:, :, :w].sum(axis=0) / unit
            self._put_own(Jeq, "equilibrium", dW[:, :, own] / unit)

        # ---- friction [10] on the normal force k_n (m·Δ)
        Jc = self._cone_rows(F, k_n * dn, k_n * ddn if jac else None,
                             (F[:, None, :] @ dF)[:, 0] if jac else None, ftau, dftau, cin)
        if jac:
            Jin[self._rows["friction"], self._blk] = Jc[:, :, :w].reshape(-1, w)
            self._put_own(Jin, "friction", Jc[:, :, own])

        # ---- controllability [13] (its q^r columns are in the Jacobian template)
        K, tau0 = model.stiffness, model.tau0
        dq = qr - qg
        tau = K * dq
        rows = self._rows["controllability"]
        ceq[rows] = (tau - tau_c) / tau0
        if jac:
            X = -P[:, :, :w].sum(axis=0)
            X[:, qgc] -= Hq
            X[:, qgc] -= self._K_diag
            Jeq[rows, self._blk] = X / tau0
            self._put_own(Jeq, "controllability", -P[:, :, own] / tau0)

        # ---- torque limits [15, 16] on loaded joints
        self._torque_rows(tau, None, cin, Jin)

        # ---- q^t's joint limits [4] when q^t is not a variable (Jacobian in the template)
        if self.offset:
            cin[self._rows["touch_limits"]] = self._limit_sign * (y[lay.qt][self._limit_idx]
                                                                  - self._limit_value)

        # ---- objective
        df = np.zeros(lay.size) if jac else None
        if model.spec.objective == "joint_energy":
            E = 0.5 * float(dq @ tau)
            f = E / self._energy_unit
            if jac:
                df[lay.qr] = tau / self._energy_unit
                df[lay.qg] = -df[lay.qr]
        else:
            f, df = self._stiffness_match(R, pt.Jr, kg, M, DM, jac)
        return Evaluation(f, df, ceq, Jeq, cin, Jin)

    def _torsion_spring(self, pt: _Point, kg, w: int, jac: bool = True):
        """Torsional spring moments f_τ = k_τ a_H · log(R^g_HL R^t_HLᵀ) [N·m], a = m_c (planar:
        z), shape (n,), with their Jacobians over (rot | q^t | q^g | own γ), shape (n, w + a)
        (None without jac)."""
        m, nr, k_tor = self.model.m, self._nr, self.model.k_contact[2]
        kt = pt.kt
        Q = kg.R_HL @ kt.R_HL.transpose(0, 2, 1)
        psi = np.array([so3_log(Qc) for Qc in Q])
        _, aH, daH, daH_g = self._torsion_axes(pt)
        ftau = k_tor * _dots(aH, psi)
        if not jac:
            return ftau, None
        Jli = np.array([so3_left_jacobian_inverse(p) for p in psi])
        aT = aH[:, None, :]
        dftau = np.zeros((len(psi), w + self.surface.dim))
        dftau[:, nr:nr + m] = k_tor * (aT @ (-Jli @ Q @ kt.Jw_HL))[:, 0]
        dftau[:, nr + m:w] = k_tor * (aT @ (Jli @ kg.Jw_HL))[:, 0]
        if not self.planar:
            dftau[:, :nr] = k_tor * (psi[:, None, :] @ daH)[:, 0]
            dftau[:, w:] = k_tor * (psi[:, None, :] @ daH_g)[:, 0]
        return ftau, dftau

    def _torsion_axes(self, pt: _Point):
        """The torsion axes a (m_c; planar: z) in the world and in the palm frame, a_H = Rᵀ a,
        shape (n, 3) each, with d a_H / d rot, shape (n, 3, n_rot), and d a_H / d γ, shape
        (n, 3, a) (both None when planar: a_H = z)."""
        if self.planar:
            return self._ez, self._ez, None, None
        M = pt.sp.m
        aH = _rotate(pt.R.T, M)
        return M, aH, skews(aH) @ pt.Jr, pt.R.T @ pt.sp.dm

    def _contact_wrenches(self, pt: _Point, kin, F, dF, ftau, dftau, own: slice):
        """The contacts' wrench on the object and the joint torques Σ J_c(q)ᵀ W_c it needs.

        F: shape (n, 3), world forces, with Jacobians dF, shape (n, 3, q), over per-contact
        columns that begin with the rotation's and hold the contact's own γ at ``own``.
        ftau, dftau: torsional moments about the axes a (shape (n,)) and their Jacobians
        (n, q), or None.  kin: the hand's kinematics at the configuration q that transmits them.

        Returns (Σ F_c, Σ s_c × F_c + f_τ a_c, the moments' Jacobians dM (n, 3, q), τ (m,), its
        per-contact Jacobians at fixed q, P (n, m, q), and d τ / d q at fixed forces (m, m));
        dM, P and that last one are None when dF is (the values alone).
        """
        R, S, DS = pt.R, pt.sp.s, pt.sp.ds
        SkS = skews(S)
        FH = _rotate(R.T, F)
        tau = kin.J_HC.reshape(-1, self.model.m).T @ FH.reshape(-1)
        Msum = (SkS @ F[:, :, None]).sum(axis=0)[:, 0]  # Σ s_c × F_c
        if ftau is not None:  # torsional moments f_τ a, torques Jw(q)ᵀ f_τ a_H
            axis, aH, daH, daH_g = self._torsion_axes(pt)
            Jw = kin.Jw_HL
            JwTa = (aH[:, None, :] @ Jw)[:, 0]
            Msum = Msum + ftau @ axis
            tau = tau + ftau @ JwTa
        if dF is None:
            return F.sum(axis=0), Msum, None, tau, None, None
        nr = self._nr
        dM = SkS @ dF
        dM[:, :, own] -= skews(F) @ DS
        dFH = R.T @ dF
        dFH[:, :, :nr] += skews(FH) @ pt.Jr
        P = kin.J_HC.transpose(0, 2, 1) @ dFH
        Hq = self.hand.contact_hessians_dot(kin, FH)
        if ftau is not None:
            dM += axis[:, :, None] * dftau[:, None, :]
            P += JwTa[:, :, None] * dftau[:, None, :]
            if not self.planar:
                f3 = ftau[:, None, None]
                dM[:, :, own] += f3 * pt.sp.dm
                JwT = Jw.transpose(0, 2, 1)
                P[:, :, :nr] += f3 * (JwT @ daH)
                P[:, :, own] += f3 * (JwT @ daH_g)
            Hq = Hq + self.hand.contact_angular_hessians_dot(kin, ftau[:, None] * aH)
        return F.sum(axis=0), Msum, dM, tau, P, Hq

    # --------------------------------------------------------------------------- rigid stage
    def _rigid(self, y, pt: _Point, ceq, Jeq, cin, Jin) -> Evaluation:
        """Rigid-body statics at the touching configuration with free contact forces.

        A contact's force depends on its own columns (force variables, then γ); the torques
        also on rot and q^t.  Jacobians are arrays (n, ·, n_rot + force_dim + a) over
        (rot | own force | own γ).
        """
        model, lay = self.model, self.layout
        n, m, nr, fd = model.n, model.m, self._nr, lay.force_dim
        F0 = model.F0
        M, DM = pt.sp.m, pt.sp.dm
        own_g = slice(nr + fd, None)
        pc = model.contact_model != "PC"
        jac = Jeq is not None
        Yf = y[self._fblock].reshape(n, fd)
        dF = dfn = dFF = dtau = None
        if pc:
            F = np.zeros((n, 3))
            F[:, : self.dpos] = Yf[:, : self.dpos]
            if jac:
                dF = self._dF_rigid
        else:  # frictionless: the force is f_n m_c (first force variable)
            F = Yf[:, :1] * M
            if jac:
                dF = np.zeros((n, 3, nr + fd + DM.shape[2]))
                dF[:, :, nr] = M
                dF[:, :, own_g] = Yf[:, 0, None, None] * DM
        fn = _dots(M, F)
        if jac:
            dfn = (M[:, None, :] @ dF)[:, 0]
            dfn[:, own_g] += (F[:, None, :] @ DM)[:, 0]
            dFF = (F[:, None, :] @ dF)[:, 0]
        ftau, dftau = (Yf[:, -1], self._dftau_rigid) if model.torsion else (None, None)
        Fsum, Msum, dM, tau, P, Hq = self._contact_wrenches(pt, pt.kt, F, dF, ftau, dftau, own_g)

        rows = self._rows["equilibrium"]
        ceq[rows] = np.concatenate([Fsum, Msum])[self._eq_sel] / self._eq_unit
        if jac:
            dW = np.concatenate([dF, dM], axis=1)[:, self._eq_sel, nr:]
            self._put_own(Jeq, "equilibrium", dW / self._eq_unit[:, None])
            dtau = np.zeros((m, lay.size))
            dtau[:, lay.rot] = P[:, :, :nr].sum(axis=0)
            dtau[:, lay.qt] = Hq
            self._put_own(dtau, "torques", P[:, :, nr:])

        # ---- friction [10], squeeze
        Jc = self._cone_rows(F, fn, dfn, dFF, ftau, dftau, cin)
        if jac:
            self._put_own(Jin, "friction", Jc[:, :, nr:])
        if "squeeze" in self._rows:
            cin[self._rows["squeeze"].start] = fn.sum() / F0 - 0.1 * n
            if jac:
                self._put_own(Jin, "squeeze", dfn[:, None, nr:] / F0)
        if "squeeze_c" in self._rows:
            cin[self._rows["squeeze_c"]] = fn / F0 - self.stage.squeeze
            if jac:
                self._put_own(Jin, "squeeze_c", dfn[:, None, nr:] / F0)
        self._torque_rows(tau, dtau, cin, Jin)

        df = np.zeros(lay.size) if jac else None
        if self.stage.demand_power > 0 and pc:
            # r = |f_t|² / (f_n² + (0.1 F0)²) (regularised: smooth for any f_n), Σ r^p
            den = fn * fn + (0.1 * F0) ** 2
            ft2 = _dots(F, F) - fn * fn
            r = ft2 / den
            p = self.stage.demand_power
            if jac:
                dr = ((2.0 * dFF - 2.0 * fn[:, None] * dfn) / den[:, None]
                      - (2.0 * ft2 * fn)[:, None] * dfn / (den**2)[:, None])
                self._put_own(df, "objective", ((p * r ** (p - 1))[:, None] * dr)[:, None, nr:])
            return Evaluation(float((r**p).sum()), df, ceq, Jeq, cin, Jin)
        K = model.stiffness
        E = 0.5 * float(tau @ (tau / K))
        f = E / self._energy_unit
        if jac:
            df = (tau / K) @ dtau / self._energy_unit
        return Evaluation(f, df, ceq, Jeq, cin, Jin)

    def _cone_rows(self, F, fn, dfn, dFF, ftau, dftau, cin) -> np.ndarray:
        """Friction cone [10] rows for world forces F, shape (n, 3), with normal parts fn and
        torsional moments ftau, shape (n,): writes the values into cin and returns the rows'
        Jacobians, shape (n, rows per contact, q), from those of f_n, |F|²/2 and f_τ over the
        same q columns, dfn, dFF, dftau, shape (n, q) each (None when dfn is: values only)."""
        model = self.model
        F0, mu, nu = model.F0, model.mu, model.nu
        rows = self._rows["friction"]
        if model.contact_model == "PC":
            cin[rows] = fn / F0
            return None if dfn is None else dfn[:, None, :] / F0
        ft2 = np.maximum(_dots(F, F) - fn * fn, 0.0)
        sq = np.sqrt(ft2 + (CONE_EPS * F0) ** 2)
        if model.torsion:  # two sign-split halves of ||f_t||/μ + |f_τ|/ν ≤ f_n
            cin[rows] = (((fn - sq / mu)[:, None] - _SIGNS * ftau[:, None] / nu) / F0).reshape(-1)
        else:
            cin[rows] = (mu * fn - sq) / F0
        if dfn is None:
            return None
        dft2_half = dFF - fn[:, None] * dfn  # ½ d|f_t|² (the factors 2 are exact)
        if model.torsion:
            rest = dfn - dft2_half / (sq * mu)[:, None]
            return (rest[:, None, :] - _SIGNS[:, None] * dftau[:, None, :] / nu) / F0
        return ((mu * dfn - dft2_half / sq[:, None]) / F0)[:, None, :]

    def _torque_rows(self, tau, dtau, cin, Jin) -> None:
        """Torque bounds [15, 16] on loaded joints, for torques tau, shape (m,), with Jacobian
        dtau, shape (m, nz).  dtau None: the spring torques K (q^r − q^g), whose rows that do
        not depend on τ are in the Jacobian template already.  Jin None: the values alone."""
        tau0 = self.model.tau0
        rows, S, b = self._torque_affine
        cin[rows] = (b + S @ tau) / tau0
        if dtau is not None and Jin is not None:
            Jin[rows] = (S @ dtau) / tau0
        lo = self.lower_idx
        if len(lo) and self.stage.signs is None:
            rows = self._rows["torque_lower"]
            cin[rows] = (tau[lo] ** 2 - self._tau_lower2) / tau0**2
            if Jin is not None:
                dtau_lo = self._dtau_spring_lo if dtau is None else dtau[lo]
                Jin[rows] = (2.0 * tau[lo] / tau0**2)[:, None] * dtau_lo

    # ---------------------------------------------------------------------------------------
    def _stiffness_match(self, R, Jr, kg, M, DM, jac: bool = True):
        """||K_q − J^T K' J||_F at q^g (paper eq. 22), in units of min(K_q); with its gradient
        (None without jac).

        J stacks the world contact-point Jacobians; K'_c = k_t I + (k_n − k_t) m mᵀ (PCWF) or
        k_n m mᵀ (PC) is the contact stiffness in world coordinates.  Since Jᵀ K' J is
        invariant to the palm rotation, it is computed in the palm frame with m_H = R^T m.
        M, DM: the contacts' inward normals (n, 3) and their derivatives (n, 3, a).
        """
        model, lay = self.model, self.layout
        m, nz = model.m, lay.size
        k_n, k_t, _ = model.k_contact
        pc = model.contact_model != "PC"
        Hg = self.hand.contact_hessians(kg) if jac else None  # (n, 3, m, m): dJ_HC[c,:,a]/dq_b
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

    # ---------------------------------------------------------------------------------------
    def worst_violation(self, z: np.ndarray) -> tuple[str, float]:
        """The most violated constraint group at z and its scaled violation."""
        v = self.group_violations(self.values(z))
        name = max(v, key=v.get)
        return name, v[name]

    def group_violations(self, ev: Values | Evaluation) -> dict[str, float]:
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
