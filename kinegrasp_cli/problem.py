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

The NLP is the list of its constraint groups (:attr:`GraspNLP.groups`), objects that own their
rows, natural unit, value and Jacobian; :mod:`kinegrasp_cli.constraints` tabulates them
against the paper's equation numbers.  :meth:`GraspNLP._make_groups` makes a stage's groups,
stacked per kind in this order (each only where it applies)::

    eq:    reach [1], align [2], equilibrium [9], controllability [13]
    ineq:  align_cos [2], nonpenetration [3], separation, squeeze_c | squeeze, friction [10],
           torque_upper [15], torque_lower [16], touch_limits [4]
    (the loaded stage, Stage.loads: then load_controllability, load_equilibrium (eq) and
     load_friction, load_torque_upper (ineq), kinegrasp_cli.loaded)

With Stage.loads the decision vector ends with each load's loaded state (q^g_k, u_k),
``Layout.loads``.

This module computes what the groups read (:class:`~kinegrasp_cli.constraints.Point`): the
touching configuration, each stage's contact forces (springs [5-8], or the rigid stage's
force variables) with their wrenches and torques, and the objectives.

Joint limits [4, 14] are variable bounds (but for q^t with Stage.touch_offset).  The smoothed
friction cone is *conservative*: it implies the exact cone, so verification with the exact
form can only be easier.
"""

from __future__ import annotations


import numpy as np

from .constraints import (
    Align,
    AlignCos,
    ConstraintGroup,
    Controllability,
    Equilibrium,
    FingerClearance,
    Friction,
    NonPenetration,
    ObjectClearance,
    OwnColumns,
    Point,
    Reach,
    Separation,
    ShapePoints,
    SignedTorqueLower,
    Squeeze,
    SqueezeEach,
    Statics,
    TorqueLower,
    TorqueUpper,
    TouchLimits,
    dots,
    stack,
)
from .constraints import CONE_EPS as CONE_EPS  # (re-exported: its home was here)
from .geometry import (
    rotation_z,
    skews,
    so3_exp,
    so3_left_jacobian_inverse,
    so3_log,
    so3_right_jacobian,
)
from .loaded import load_arrays, load_columns, loaded_groups, loaded_statics
from .model import Kinestatic
from .nlp_layout import Evaluation, Layout, Stage, Values
from .settings import DEFAULT_MODEL_SETTINGS
from .objectives import friction_usage, stiffness_match
from .rolling import rolling_offsets, rolling_torques, touched_kinematics
from .shapes import SurfacePoint

_Z = np.array([0.0, 0.0, 1.0])
_EZ_COL = _Z[:, None]  # planar: the one rotation parameter turns about z

def _rotate(R: np.ndarray, V: np.ndarray) -> np.ndarray:
    """R v for every row v of V, shape (k, 3) -> (k, 3), rounded as ``R @ v`` is."""
    return (R @ V[:, :, None])[:, :, 0]


def _rot_jacobian(W: np.ndarray, B: np.ndarray) -> np.ndarray:
    """d(R v)/d rot for palm-fixed vectors v, from W = R v, shape (k, 3) -> (k, 3, n_rot)."""
    return -(skews(W) @ B)


class _LastPoints:
    """One NLP's caches, keyed on the bytes of z (resp. γ): its last full evaluation, its last
    values alone and its last surface points.  Kept apart from the constants that NLPs of one
    (model, stage) share."""

    __slots__ = ("evaluation_key", "evaluation", "values_key", "values", "surface_key",
                 "surface")

    def __init__(self):
        self.evaluation_key = self.values_key = self.surface_key = None  # bytes | None
        self.evaluation: Evaluation | None = None
        self.values: Values | None = None
        self.surface: SurfacePoint | None = None


class GraspNLP:
    """Objective, constraints and exact Jacobians of one restart's NLP: the list of its
    constraint groups (:attr:`groups`, :mod:`kinegrasp_cli.constraints`) over a
    :class:`Layout`.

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

    What depends on the model and the stage alone (the layout, the groups, the Jacobian
    templates) is built once per (model, stage) and shared read-only; what depends on the point
    lives in the per-evaluation :class:`~kinegrasp_cli.constraints.Point` and in this NLP's own
    caches (the last evaluation, the last values, the last surface points).
    """

    def __init__(self, model: Kinestatic, R0: np.ndarray, align_axes: np.ndarray, stage: Stage,
                 force_unit: float = 1.0):
        self.R0 = np.asarray(R0, dtype=float)
        self.align_axes = np.asarray(align_axes, dtype=float)
        shared = model.nlp_constants.get(stage)
        if shared is None:
            self._build(model, stage)
            shared = {k: v for k, v in vars(self).items() if k not in ("R0", "align_axes")}
            if len(model.nlp_constants) >= DEFAULT_MODEL_SETTINGS.nlp_constants_kept:
                del model.nlp_constants[next(iter(model.nlp_constants))]
            model.nlp_constants[stage] = shared
        else:
            vars(self).update(shared)
        if force_unit != 1.0:  # (the shared scale is read-only: this NLP gets its own)
            self.scale = self.scale.copy()
            for sl in self.layout.force:
                self.scale[sl] *= force_unit
        self._align_skews = skews(self.align_axes)  # [e]× of the tangent-basis axes
        self._last = _LastPoints()  # this NLP's caches (never shared)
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
        n_loads = len(model.spec.loads) if stage.loads and not (stage.touch or stage.rigid) else 0
        self.layout = lay = Layout(self.planar, model.m, dims, model.torsion, n_loads)
        self.loads = lay.loads
        self.load_arrays = load_arrays(model.spec.loads, model.L) if n_loads else None
        self.load_cols = load_columns(lay.loads, lay.n_core)
        self.scale = np.ones(lay.size)
        self.scale[lay.trans] = model.L
        for u in lay.loads.u:  # the object's displacements δp, in units of L
            self.scale[u.start:u.start + (2 if self.planar else 3)] = model.L
        for sl in lay.force:
            self.scale[sl] = model.F0
        for sl in lay.moment:
            self.scale[sl] = model.F0 * model.L
        self.dpos = 2 if self.planar else 3
        self.loaded_idx = np.flatnonzero(model.loaded)
        self.upper_idx = self.loaded_idx[np.isfinite(model.tau_upper[self.loaded_idx])]
        self.tau_lower = model.tau_lower * stage.tau_lower_scale
        self.lower_idx = self.loaded_idx[self.tau_lower[self.loaded_idx] > 0]
        chains = model.chain_points
        self._chains = (np.arange(self.hand.k) if chains is None else np.asarray(chains, dtype=int))
        self._all_chains = self._chains.size == self.hand.k
        self.chain_finger = np.asarray(self.hand.chain_finger, dtype=int)[self._chains]
        self.alignment = (model.alignment if stage.alignment is None
                          else (stage.alignment and model.alignment))
        # Stage.touch_offset: q^t = q^g + s x_t (0: q^t is a variable itself)
        self.offset = stage.touch_offset if not (stage.touch or stage.rigid) else 0.0
        self._energy_unit = model.tau0**2 / float(np.min(model.stiffness))
        self._build_constants()
        # the equality groups, then the inequality ones (each kind in the order made)
        self.groups = sorted(self._make_groups(), key=lambda g: g.kind != "eq")
        counts = stack(self.groups)
        self.n_eq, self.n_in = counts["eq"], counts["ineq"]
        self._rows = {g.name: g.rows for g in self.groups}
        # (the evaluation loop's calls, looked up once: the per-group overhead stays < 0.1 µs)
        self._eq_calls = tuple(g.compute for g in self.groups if g.kind == "eq")
        self._in_calls = tuple(g.compute for g in self.groups if g.kind == "ineq")
        # the Jacobians' entries that never change, copied into every evaluation
        self._Jeq0 = np.zeros((self.n_eq, lay.size))
        self._Jin0 = np.zeros((self.n_in, lay.size))
        for g in self.groups:
            g.constant_jacobian(self._Jeq0 if g.kind == "eq" else self._Jin0)

    def _make_groups(self) -> list[ConstraintGroup]:
        """The stage's constraint groups, in the order they are stacked (per kind)."""
        model, lay, stage = self.model, self.layout, self.stage
        n, m, nz, L, F0, tau0 = model.n, model.m, lay.size, model.L, model.F0, model.tau0
        cols = OwnColumns(lay, self.surface.dim)
        groups: list[ConstraintGroup] = [Reach(lay, cols, n, L,
                                               self._rho[:, 0] if self._rolling else None)]
        if self.alignment:  # (a contact sphere is aligned by construction: no align rows)
            fixed = np.flatnonzero(self.hand.contact_radius == 0)
            if fixed.size:
                groups.append(Align(lay, cols, n, None if fixed.size == n else fixed))
            groups.append(AlignCos(lay, cols, n))
        groups.append(NonPenetration(lay, cols, n, self.chain_finger, L))
        if model.min_separation > 0:
            groups.append(Separation(lay, cols, n, model.min_separation, L))
        if stage.touch:  # (hand.geometry: the shapes kept clear from the touch on)
            return groups + self._clearance_groups()
        groups.append(Equilibrium(lay, cols, F0, L, stage.rigid))
        if not stage.rigid:
            groups.append(Controllability(lay, cols, model.stiffness, tau0))
        elif stage.squeeze > 0:
            groups.append(SqueezeEach(lay, cols, n, F0, stage.squeeze))
        elif not len(self.lower_idx):
            groups.append(Squeeze(lay, cols, n, F0))
        groups.append(Friction(lay, cols, n, model.contact_model, model.mu, model.nu, F0,
                               stage.rigid))
        dtau = None if stage.rigid else self._dtau_spring  # (compliant: constant)
        groups.append(TorqueUpper(self.upper_idx, model.tau_upper, m, tau0, nz, dtau))
        if stage.signs is not None:
            groups.append(SignedTorqueLower(self.lower_idx, self.tau_lower, stage.signs, m, tau0,
                                            nz, dtau))
        else:
            groups.append(TorqueLower(self.lower_idx, self.tau_lower, tau0, nz, dtau))
        if self.offset:
            groups.append(TouchLimits(lay, self.hand.lower, self.hand.upper))
        if lay.loads.count:
            groups += loaded_groups(self)
        return groups + self._clearance_groups()

    # ---------------------------------------------------------------- hand.geometry (volumes)
    def _clearance_groups(self) -> list[ConstraintGroup]:
        """The clearance groups of hand.geometry (docs/volumes.md); none without shapes.

        Object clearance at q^t for every shape (a fingertip shape: D ≥ −FINGERTIP_ALLOWANCE
        r instead of the margin), and but in the touch and rigid stages at q^g for every shape
        that is no fingertip shape (those press into the object by the springs' deflection, by design);
        hand-shape clearance at q^t for every pair :meth:`HandModel.shape_pairs` keeps (finger
        pairs and palm-finger pairs), and at q^g for those without a fingertip shape.
        """
        shapes = self.hand.shapes
        if not shapes:
            return []
        from .hand import FINGERTIP_ALLOWANCE
        margin = self.model.spec.hand.geometry.margin
        radius = np.array([sh.radius for sh in shapes])
        tip = np.array([sh.fingertip for sh in shapes])
        # (a contact sphere touches by construction at q^t: its row would be reach's twin)
        at_qt = np.flatnonzero(~self.hand.contact_sphere_shapes)
        cfg, idx = [np.zeros(at_qt.size, dtype=int)], [at_qt]
        marg = [np.where(tip, -FINGERTIP_ALLOWANCE * radius, margin)[at_qt]]
        # q^g only where it is a variable: the touch and rigid stages have q^t alone (a rigid
        # stage's q^g is a stale copy of the placement's joints)
        configs = (0,) if self.stage.touch or self.stage.rigid else (0, 1)
        if len(configs) == 2:
            rest = np.flatnonzero(~tip)
            cfg.append(np.ones(rest.size, dtype=int))
            idx.append(rest)
            marg.append(np.full(rest.size, margin))
        idx = np.concatenate(idx)
        groups: list[ConstraintGroup] = [ObjectClearance(
            self.surface, np.concatenate(cfg), idx, radius[idx], np.concatenate(marg),
            self.model.L, self.layout.size)]
        pairs = self.hand.shape_pairs(margin)
        # at q^g a fingertip shape is where its contact spring's deflection puts it, inside
        # the object by design (as above): only the pairs without one
        by_config = {c: pairs if c == 0 else pairs[~(tip[pairs[:, 0]] | tip[pairs[:, 1]])]
                     for c in configs}
        if len(pairs):
            groups.append(FingerClearance(by_config, radius, margin, self.model.L,
                                          self.layout.size))
        return groups

    def _shape_points(self, pt: Point, q: np.ndarray, qcols: slice, jac: bool) -> ShapePoints:
        """The shapes' segment ends at configuration q in the world, with their Jacobians over
        y (palm translation and rotation, and the configuration's columns qcols)."""
        P, J = self.hand.shape_points(q, jacobians=jac)
        W = P @ pt.R.T + pt.t
        dW = None
        if jac:
            lay = self.layout
            dW = np.zeros((P.shape[0], 3, lay.size))
            dW[:, :self.dpos, lay.trans] = np.eye(self.dpos)
            dW[:, :, lay.rot] = _rot_jacobian(W - pt.t, pt.B)
            dW[:, :, qcols] = pt.R @ J
        s = P.shape[0] // 2
        return ShapePoints(W[:s], W[s:], None if dW is None else dW[:s],
                           None if dW is None else dW[s:])

    def _build_constants(self) -> None:
        """Index arrays and matrices that the forces and torques use (they depend on the
        layout)."""
        model, lay = self.model, self.layout
        n, m, nz, dpos = model.n, model.m, lay.size, self.dpos
        a, fd, nr = self.surface.dim, lay.force_dim, lay.n_rot
        self._nr = nr
        self._blk = slice(lay.rot.start, lay.qg.stop)  # rot | q^t | q^g, contiguous
        self._rho = np.asarray(self.hand.contact_radius, dtype=float)[:, None]  # (n, 1) [m]
        self._rolling = bool(self._rho.any())  # contact spheres (SPEC §7)
        self._free = np.array([c for c, g in enumerate(lay.gamma) if g.stop > g.start], dtype=int)
        self._gblock = slice(lay.qr.stop, lay.n_core)  # the free contacts' γ, one after another
        self._fblock = slice(lay.n_core, lay.size)
        self._gamma0 = np.array([np.zeros(a) if g is None else np.asarray(g, dtype=float)
                                 for g in model.gamma_fixed]).reshape(n, a)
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
        if self.stage.rigid:  # the rigid torques' and the friction demand's own columns
            cols = OwnColumns(lay, a)
            self._own_torques = cols.summed(m, True)
            self._own_objective = cols.summed(1, True)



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
        last = self._last
        if key != last.surface_key:
            last.surface_key, last.surface = key, self.surface.evaluate_each(gam)
        return last.surface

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
        for q, u in zip(L.loads.q, L.loads.u):  # loaded states: joint limits; the object
            lo[q], hi[q] = self.hand.lower, self.hand.upper  # within L and a quarter turn
            lo[u], hi[u] = -0.5 * np.pi, 0.5 * np.pi
            p = slice(u.start, u.start + self.dpos)
            lo[p], hi[p] = -self.model.L, self.model.L
        if self.offset:  # x_t: the offsets the joint ranges allow (the limits are rows)
            span = self.hand.upper - self.hand.lower
            lo[L.qt], hi[L.qt] = -span / self.offset, span / self.offset
        return lo / self.scale, hi / self.scale


    # ------------------------------------------------------------------------------ evaluate
    def evaluate(self, z: np.ndarray) -> Evaluation:
        key = z.tobytes()
        last = self._last
        if key == last.evaluation_key:
            return last.evaluation
        ev = self._evaluate(self.y_from_z(z), True)
        # Chain rule for the variable map (in place: _evaluate's arrays are its own).
        qt, qg = self.layout.qt, self.layout.qg
        for a in (ev.df, ev.Jeq, ev.Jin):
            if self.offset:  # q^t = q^g + s x_t
                a[..., qg] += a[..., qt]
                a[..., qt] *= self.offset
            a *= self.scale
        last.evaluation_key, last.evaluation = key, ev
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
        last = self._last
        if key == last.evaluation_key:
            return last.evaluation
        if key != last.values_key:
            ev = self._evaluate(self.y_from_z(z), False)
            last.values_key, last.values = key, Values(ev.f, ev.ceq, ev.cin)
            self.n_values += 1
        return last.values

    def point(self, y: np.ndarray, jac: bool = True) -> Point:
        """The per-evaluation workspace at the unscaled point y: the palm, the touching
        configuration, the surface points, the pad normals and (but in the touch stage) the
        forces and torques; their Jacobians too when jac."""
        lay = self.layout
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
        U = dU = None
        if self.alignment:  # the pad normals u = R u_HC
            U = _rotate(R, kt.u_HC)
            if jac:  # d u / d(rot, q^t) = −[u]× (B | R Jw_HL): both rotate the palm-fixed u_HC
                X = np.empty((self.model.n, 3, self._nr + self.model.m))
                X[:, :, :self._nr] = B
                X[:, :, self._nr:] = R @ kt.Jw_HL
                dU = -(skews(U) @ X)
        pt = Point(y, R, Jr, B, t, kt, W, dW, self.surface_points(y), U, dU, self._align_skews)
        if self.hand.shapes:  # hand.geometry: the shapes at q^t (and q^g)
            pt.shapes = (self._shape_points(pt, y[lay.qt], lay.qt, jac),)
            if not (self.stage.touch or self.stage.rigid):
                pt.shapes += (self._shape_points(pt, y[lay.qg], lay.qg, jac),)
        if self.stage.touch:
            return pt
        pt.statics = (self._rigid_statics(pt, jac) if self.stage.rigid
                      else self._compliant_statics(pt, jac))
        if self.loads.count:
            pt.loaded = loaded_statics(pt, self, jac)
        return pt

    def _evaluate(self, y: np.ndarray, jac: bool) -> Evaluation:
        """Objective, constraints and (jac) Jacobians at the unscaled point y (fresh arrays).

        Without jac the Jacobian fields (df, Jeq, Jin) are None and only the values are
        computed: every group skips its derivatives then.
        """
        pt = self.point(y, jac)
        ceq = np.zeros(self.n_eq)
        cin = np.zeros(self.n_in)
        Jeq, Jin = (self._Jeq0.copy(), self._Jin0.copy()) if jac else (None, None)
        for compute in self._eq_calls:
            compute(pt, ceq, Jeq)
        for compute in self._in_calls:
            compute(pt, cin, Jin)
        f, df = self._objective(pt, jac)
        return Evaluation(f, df, ceq, Jeq, cin, Jin)

    # ------------------------------------------------------------------------- the objective
    def _objective(self, pt: Point, jac: bool) -> tuple[float, np.ndarray | None]:
        """The stage's objective at pt, with its gradient over y (None without jac): zero in
        the touch stage; the joint energy (or the stiffness match) in the compliant one; in the
        rigid one the energy ½ τᵀ K_q⁻¹ τ, or the friction demand (Stage.demand_power)."""
        lay, model, st = self.layout, self.model, pt.statics
        df = np.zeros(lay.size) if jac else None
        if self.stage.touch:
            return 0.0, df
        if self.stage.rigid:
            if self.stage.demand_power > 0 and model.contact_model != "PC":
                return self._friction_demand(st, df)
            K = model.stiffness
            E = 0.5 * float(st.tau @ (st.tau / K))
            if jac:
                df = (st.tau / K) @ st.dtau / self._energy_unit
            return E / self._energy_unit, df
        if model.spec.objective in ("joint_energy", "robust"):
            E = 0.5 * float(st.dq @ st.tau) / self._energy_unit
            if jac:
                df[lay.qr] = st.tau / self._energy_unit
                df[lay.qg] = -df[lay.qr]
            if model.spec.objective == "robust":  # plus the weighted friction usage
                U, dU = friction_usage(st, lay, model.mu_stated, model.F0, jac)
                E += model.spec.robust_weight * U
                if jac:
                    df += model.spec.robust_weight * dU
            return E, df
        return stiffness_match(self.model, self.layout, pt.R, pt.Jr, st.kin, pt.sp.m, pt.sp.dm,
                               jac)

    def _friction_demand(self, st: Statics, df: np.ndarray | None):
        """Σ_c r_c^p, r = |f_t|² / (f_n² + (0.1 F0)²) (regularised: smooth for any f_n): how
        much friction the contact geometry needs to balance a squeeze."""
        F, fn, dfn, dFF = st.F, st.fn, st.dfn, st.dFF
        den = fn * fn + (0.1 * self.model.F0) ** 2
        ft2 = dots(F, F) - fn * fn
        r = ft2 / den
        p = self.stage.demand_power
        if df is not None:
            dr = ((2.0 * dFF - 2.0 * fn[:, None] * dfn) / den[:, None]
                  - (2.0 * ft2 * fn)[:, None] * dfn / (den**2)[:, None])
            self._own_objective.put(df, ((p * r ** (p - 1))[:, None] * dr)[:, None, self._nr:])
        return float((r**p).sum()), df

    # ---------------------------------------------------------------- forces and torques
    def _compliant_statics(self, pt: Point, jac: bool) -> Statics:
        """Contact springs [5-8] at the grasping configuration q^g: the forces, their wrench
        and the torques they need.

        A contact's quantities depend on the columns (rot | q^t | q^g), one contiguous block of
        width w, and on its own γ: their Jacobians are arrays (n, ·, w + a) over both.
        """
        model, lay, y = self.model, self.layout, pt.y
        nr = self._nr
        w = self._blk.stop - self._blk.start
        own = slice(w, None)
        R, B, kt = pt.R, pt.B, pt.kt
        M, DM = pt.sp.m, pt.sp.dm
        qg, qr = y[lay.qg], y[lay.qr]
        kg = self.hand.kinematics_at(qg, chains=False)  # (its J_HC carries the torques)
        k_n, k_t, _ = model.k_contact
        kt_ = k_t if model.contact_model != "PC" else 0.0

        # ---- spring law [5-8]: F = k_t Δ + (k_n − k_t)(m·Δ) m  (PC: k_n (m·Δ) m), Δ = x^g − x^t
        roll = self._rolling
        if roll:  # the point of the fingertip that touched: x = c + w, w = Q v at q^g
            vH, wH, dX, dwH = rolling_offsets(pt, kg, self._rho, nr, w, jac)
            D = _rotate(R, kg.p_HC - kt.p_HC + wH - vH)
        else:
            D = _rotate(R, kg.p_HC - kt.p_HC)
        dn = dots(M, D)
        F = kt_ * D
        if k_n != kt_:  # (equal stiffnesses: the normal terms are exact zeros)
            F += ((k_n - kt_) * dn)[:, None] * M
        dD = ddn = dF = None
        if jac:
            dD = np.concatenate([_rot_jacobian(D, B), -pt.dW[:model.n, :, nr:], R @ kg.J_HC,
                                 self._zeros_own], axis=2)
            if roll:
                dD += R @ dX
            ddn = (M[:, None, :] @ dD)[:, 0]
            ddn[:, own] += (D[:, None, :] @ DM)[:, 0]  # (+ m · dΔ/dγ: contact spheres)
            dF = kt_ * dD
            if k_n != kt_:
                dF += (k_n - kt_) * (M[:, :, None] * ddn[:, None, :])
                dF[:, :, own] += ((k_n - kt_) * dn)[:, None, None] * DM
        ftau = dftau = None
        if model.torsion:
            ftau, dftau = self._torsion_spring(pt, kg, w, jac)
        if roll:  # the torques of the touched point: J = J_c − [w]× Jw at q^g
            kg = kg._replace(p_HC=kg.p_HC + wH, J_HC=kg.J_HC - skews(wH) @ kg.Jw_HL)
        Fsum, Msum, dM, tau_c, P, Hq = self._contact_wrenches(pt, kg, F, dF, ftau, dftau, own)
        if roll and jac:  # ... and d(Jw^T (w × F_H)) through w and Jw
            P, Hq = rolling_torques(self.hand, pt.R, kg, F, wH, dwH, P, Hq)
        # friction [10] on the normal force k_n (m·Δ)
        fn = k_n * dn
        dfn = k_n * ddn if jac else None
        dFF = (F[:, None, :] @ dF)[:, 0] if jac else None
        dq = qr - qg
        tau = model.stiffness * dq  # the springs' torques K (q^r − q^g)
        return Statics(F, dF, fn, dfn, dFF, ftau, dftau, Fsum, Msum, dM, tau, None, tau_c, P, Hq,
                       self._blk, w, own, kg, dq)

    def _rigid_statics(self, pt: Point, jac: bool) -> Statics:
        """Rigid-body statics at the touching configuration with free contact forces.

        A contact's force depends on its own columns (force variables, then γ); the torques
        also on rot and q^t.  Jacobians are arrays (n, ·, n_rot + force_dim + a) over
        (rot | own force | own γ).
        """
        model, lay = self.model, self.layout
        n, m, nr, fd = model.n, model.m, self._nr, lay.force_dim
        M, DM = pt.sp.m, pt.sp.dm
        own_g = slice(nr + fd, None)
        pc = model.contact_model != "PC"
        Yf = pt.y[self._fblock].reshape(n, fd)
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
        fn = dots(M, F)
        if jac:
            dfn = (M[:, None, :] @ dF)[:, 0]
            dfn[:, own_g] += (F[:, None, :] @ DM)[:, 0]
            dFF = (F[:, None, :] @ dF)[:, 0]
        ftau, dftau = (Yf[:, -1], self._dftau_rigid) if model.torsion else (None, None)
        kin = pt.kt
        if self._rolling:  # the contact point c + v of the sphere, v = ρ m (palm: R^T v)
            vH = _rotate(pt.R.T, self._rho * M)
            kin = kin._replace(p_HC=kin.p_HC + vH, J_HC=kin.J_HC - skews(vH) @ kin.Jw_HL)
        Fsum, Msum, dM, tau, P, Hq = self._contact_wrenches(pt, kin, F, dF, ftau, dftau, own_g)
        if self._rolling and jac:  # v turns with the palm and moves with γ, not with q^t
            dvH = np.zeros((n, 3, P.shape[2]))
            dvH[:, :, :nr] = skews(vH) @ pt.Jr
            dvH[:, :, own_g] = pt.R.T @ (self._rho[:, :, None] * DM)
            P, Hq = rolling_torques(self.hand, pt.R, kin, F, vH, dvH, P, Hq)
        if jac:
            dtau = np.zeros((m, lay.size))
            dtau[:, lay.rot] = P[:, :, :nr].sum(axis=0)
            dtau[:, lay.qt] = Hq
            self._own_torques.put(dtau, P[:, :, nr:])
        return Statics(F, dF, fn, dfn, dFF, ftau, dftau, Fsum, Msum, dM, tau, dtau, None, None,
                       None, None, nr, slice(nr, None), kin)

    def touched(self, y: np.ndarray, kin, kt=None):
        """kin (the hand's kinematics at some q) with each contact sphere's contact point moved
        to the point of its link that touches at y (kt: the kinematics at q^t, default kin);
        kin itself without spheres (:func:`rolling.touched_kinematics`).  For the
        initialisation (:mod:`kinegrasp_cli.forces`)."""
        if not self._rolling:
            return kin
        return touched_kinematics(kin, kin if kt is None else kt, self.palm_rotation(y),
                                  self._rho * self.surface_points(y).m)

    def _torsion_spring(self, pt: Point, kg, w: int, jac: bool = True):
        """Torsional spring moments f_τ = k_τ a_H · log(R^g_HL R^t_HLᵀ) [N·m], a = m_c (planar:
        z), shape (n,), with their Jacobians over (rot | q^t | q^g | own γ), shape (n, w + a)
        (None without jac)."""
        m, nr, k_tor = self.model.m, self._nr, self.model.k_contact[2]
        kt = pt.kt
        Q = kg.R_HL @ kt.R_HL.transpose(0, 2, 1)
        psi = np.array([so3_log(Qc) for Qc in Q])
        _, aH, daH, daH_g = self._torsion_axes(pt)
        ftau = k_tor * dots(aH, psi)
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

    def _torsion_axes(self, pt: Point):
        """The torsion axes a (m_c; planar: z) in the world and in the palm frame, a_H = Rᵀ a,
        shape (n, 3) each, with d a_H / d rot, shape (n, 3, n_rot), and d a_H / d γ, shape
        (n, 3, a) (both None when planar: a_H = z)."""
        if self.planar:
            return self._ez, self._ez, None, None
        M = pt.sp.m
        aH = _rotate(pt.R.T, M)
        return M, aH, skews(aH) @ pt.Jr, pt.R.T @ pt.sp.dm

    def _contact_wrenches(self, pt: Point, kin, F, dF, ftau, dftau, own: slice):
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


    # ---------------------------------------------------------------------------------------
    # ---------------------------------------------------------------------------------------
    def group(self, name: str) -> ConstraintGroup:
        """The constraint group called ``name`` (its ``rows`` index its kind's vector)."""
        for g in self.groups:
            if g.name == name:
                return g
        raise KeyError(f"constraint group '{name}' not in this stage; available: "
                       f"{', '.join(g.name for g in self.groups)}")

    def worst_violation(self, z: np.ndarray) -> tuple[str, float]:
        """The most violated constraint group at z and its scaled violation."""
        v = self.group_violations(self.values(z))
        name = max(v, key=v.get)
        return name, v[name]

    def group_violations(self, ev: Values | Evaluation) -> dict[str, float]:
        """Largest scaled violation per constraint group at an evaluation (for diagnosis)."""
        return {g.name: g.violation((ev.ceq if g.kind == "eq" else ev.cin)[g.rows])
                for g in self.groups}
