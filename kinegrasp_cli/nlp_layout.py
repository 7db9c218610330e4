"""The grasp NLP's decision-vector layout, its stages, and what one evaluation returns.

:class:`Layout` names the slices of ``y = (palm pose, q^t, q^g, q^r, γ_1 .. γ_n[, forces][,
loaded states])`` (:mod:`kinegrasp_cli.problem`, SPEC §1.2); :class:`Stage` says which
constraint groups and objective a solve uses; :class:`Values` and :class:`Evaluation` are an
evaluation's results.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from .loaded import load_layout

__all__ = ["Evaluation", "Layout", "Stage", "Values"]


class Layout:
    """Named slices of the decision vector (never raw offsets)."""

    def __init__(self, planar: bool, m: int, gamma_dims: tuple[int, ...], torsion: bool = False,
                 n_loads: int = 0):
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
        # SF: each contact's torsional moment f_τ, the last of its force variables
        self.moment = tuple(slice(f.stop - 1, f.stop) for f in self.force) if torsion else ()
        # the loaded stage's states (q^g_k, u_k) per load, last (kinegrasp_cli.loaded)
        self.loads = load_layout(o, m, planar, n_loads)
        self.size = self.loads.size

    @property
    def n_rot(self) -> int:
        return self.rot.stop - self.rot.start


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
        nonpenetration, separation); zero objective.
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
    loads: compliant stage only: every load's equilibrium as variables and constraints
        (:mod:`kinegrasp_cli.loaded`, the loaded stage); no effect without loads.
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
    loads: bool = False
