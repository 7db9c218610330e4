"""Stage 1 of a restart: where the fingers go first (contact sites, palm pose, hand shape).

:func:`initial_placement` draws an opposing finger and two opposing surface sites and places
the palm to span them from outside the object; with normal alignment it first shapes the hand so
that the pads face each other (:func:`facing_shape`), and the sites pinch across a principal
axis of the object drawn by the weights the problem's first restarts learned
(:func:`axis_prior`).  Pure numpy on the model's hand and surface; every draw comes from the
restart's random stream, so a restart is deterministic.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .geometry import least_aligned_axis, rotation_aligning, rotation_z, skews, so3_exp
from .lsq import box_levenberg_marquardt
from .model import Kinestatic
from .problem import GraspNLP, Layout
from .settings import DEFAULT_SETTINGS, SolverSettings


class Placement(NamedTuple):
    """A restart's starting point.

    R0: the palm rotation the NLP's rotation increment is about, shape (3, 3).
    y0: the full physical vector (q^g and q^r copied from q^t), shape (ny,).
    align_axes: per contact, the tangent axis least aligned with its normal, shape (n, 3).
    axis: the principal object axis (0, 1, 2) the placement pinches across; None when none
    was drawn (:func:`pinches_across_axes`).
    """

    R0: np.ndarray
    y0: np.ndarray
    align_axes: np.ndarray
    axis: int | None = None


def _axis_pinch(model: Kinestatic) -> bool:
    """Whether placements put the thumb's site on a principal axis of the object (normal
    alignment, a spatial object, a thumb opposing two or more fingers)."""
    return model.alignment and not model.planar and model.n >= 3


def pinches_across_axes(model: Kinestatic) -> bool:
    """Whether the axis a placement pinches across is a random draw that matters: an axis
    pinch (:func:`_axis_pinch`) with a site that is not fixed."""
    return _axis_pinch(model) and any(g is None for g in model.gamma_fixed)


def axis_prior(results) -> tuple[float, float, float] | None:
    """Weights for drawing the pinch axis, from the squeezes of ``results`` (RestartResult,
    normally the first ``SolverSettings.prior_restarts`` restarts): the square of
    ``(s_k + 1/2) / (n_k + 1)`` for axis k (n_k squeezes across it, s_k of them within μ: the
    estimate of its chance to balance), normalised; None when none pinched.  (Squared: it
    verified more than the estimates themselves, docs/speed.md.)"""
    n, ok = np.zeros(3), np.zeros(3)
    for r in results:
        for k, balanced in r.pinches:
            n[k] += 1
            ok[k] += balanced
    if not n.any():
        return None
    w = ((ok + 0.5) / (n + 1.0)) ** 2
    return tuple(float(x) for x in w / w.sum())


def initial_placement(model: Kinestatic, rng: np.random.Generator,
                      avoid: frozenset = frozenset(), prior=None,
                      settings: SolverSettings = DEFAULT_SETTINGS) -> Placement:
    """Stage 1: contact sites that oppose each other, and a palm pose that reaches for them.

    Each restart draws an opposing finger (a "thumb"; weights favour fingertips far from the
    others at the neutral configuration, :func:`~kinegrasp_cli.model.opposition_weights`) to
    oppose the rest.  It samples the thumb's site ``p_A`` on the surface (within its region;
    with normal alignment, where a principal axis of the object pierces it), casts a ray along
    the inward normal to the far side for the site ``p_B`` of the other fingers, turns the palm
    (random roll about the axis) so that the hand's opposition axis (thumb tip → centroid of
    the other tips) runs from ``p_A`` to ``p_B`` and places it so that the fingertips'
    midpoint sits between the two sites.  The other fingers' sites are spread around ``p_B``
    like their fingertips.  Joints start at a random perturbation
    of the neutral configuration (without normal alignment, drawn again while the tips cross:
    :func:`tips_crossed`).  ``avoid``: principal axes (0, 1, 2) not to pinch across (those whose
    squeeze this restart found short of friction; all three allowed again if it names all).
    ``prior``: weights of the three axes (:func:`axis_prior`), None for a uniform draw.
    """
    hand, surface, planar, table = model.hand, model.surface, model.planar, model.table
    lo, hi = hand.lower, hand.upper
    half = np.where(np.isfinite(hi - lo), 0.5 * (hi - lo), 0.5)

    def draw():
        qt = np.clip(hand.neutral() + 0.5 * half * rng.uniform(-1.0, 1.0, size=model.m), lo, hi)
        return qt, hand.kinematics(qt)

    qt, kin = draw()
    A = int(rng.choice(model.n, p=model.opposition))
    B = tuple(c for c in range(model.n) if c != A) or (A,)
    if not model.alignment and B[0] != A:
        # Without alignment the hand keeps the drawn shape, and the palm is turned by the tips:
        # tips that have crossed (finger A's beyond the others', seen from the finger roots;
        # Example 1's mid-range shape does) would reach each other's sides of the object.
        for _draw in range(settings.uncross_draws):
            if not tips_crossed(hand, kin, A, B):
                break
            qt, kin = draw()
    tip_A = kin.p_HC[A]
    tips_B = kin.p_HC[list(B)]
    mid_B = tips_B.mean(axis=0)
    opp_H = mid_B - tip_A
    opp_H /= max(float(np.linalg.norm(opp_H)), 1e-12)

    # Sites: the thumb's within its region, the others' across the object.
    cand = table.candidates(model.gamma_bounds[A], model.gamma_fixed[A], surface)
    axis_pinch = _axis_pinch(model)  # (B then holds two fingers or more)
    k_ax = None
    if axis_pinch:
        # Head-on pads balance best across a principal axis of the object: put the opposing
        # site where the inward normal is (close to) ∓e_k (sites drawn anywhere mostly landed
        # on Example 2's flat faces, a pinch that never balanced within μ: docs/speed.md).
        k_ax = _draw_pinch_axis(rng, avoid, prior)
        want = np.zeros(3)
        want[k_ax] = rng.choice((-1.0, 1.0))
        kA = table.nearest(-want * model.L, want, model.L, cand)
    else:
        kA = int(rng.choice(cand))
    g_A = table.gammas[kA] if model.gamma_fixed[A] is None else model.gamma_fixed[A]
    p_A, m_A = surface.points(g_A), surface.normals(g_A)
    p_B = far_side(surface, p_A, m_A, model.L)
    axis = p_B - p_A
    axis /= max(float(np.linalg.norm(axis)), 1e-12)
    if model.alignment and len(B) and B[0] != A:
        return _facing_placement(model, rng, A, B, g_A, p_A, m_A, p_B, k_ax, settings)
    if planar:
        theta = math.atan2(axis[1], axis[0]) - math.atan2(opp_H[1], opp_H[0])
        R = rotation_z(theta)
    else:
        roll = rng.uniform(-math.pi, math.pi)
        R = so3_exp(roll * axis) @ rotation_aligning(opp_H, axis)
    # Back the palm off along its approach direction (palm → fingertips, orthogonal to the
    # opposition axis) until the fingertips sit in front of the object, not inside it: least
    # squares then closes the fingers around the object rather than through it.
    mid_tips = 0.5 * (tip_A + mid_B)
    a_H = mid_tips - (mid_tips @ opp_H) * opp_H
    a_W = R @ (a_H / max(float(np.linalg.norm(a_H)), 1e-12))
    extent = float(np.max(table.points @ a_W)) - float((0.5 * (p_A + p_B)) @ a_W)
    t = 0.5 * (p_A + p_B) - R @ mid_tips - max(extent, 0.0) * a_W
    return _placement(model, rng, A, B, qt, kin, R, t, g_A, p_B, theta if planar else 0.0)



def _draw_pinch_axis(rng: np.random.Generator, avoid: frozenset, prior) -> int:
    """The principal axis (0, 1, 2) a placement pinches across: by the ``prior`` weights
    among the axes not in ``avoid`` (all three when it names all), else uniformly."""
    allowed = [k for k in range(3) if k not in avoid] or [0, 1, 2]
    w = np.array([prior[k] for k in allowed]) if prior is not None else None
    if w is not None and w.sum() > 0.0:
        return int(allowed[int(rng.choice(len(allowed), p=w / w.sum()))])
    if avoid:  # axes whose pinch this restart has squeezed short of friction already
        return int(rng.choice(allowed))
    return int(rng.integers(3))


def _facing_placement(model: Kinestatic, rng: np.random.Generator, A: int, B: tuple[int, ...],
                      g_A, p_A: np.ndarray, m_A: np.ndarray, p_B: np.ndarray, k_ax: int | None,
                      settings: SolverSettings) -> Placement:
    """With normal alignment the pads must face the surface head-on: shape the hand so that
    the opposing pad (finger A) faces the others across the sites' distance, then turn it so
    that the opposing pad's normal is the inward normal ``m_A`` at its site ``p_A``."""
    hand, planar = model.hand, model.planar
    axis_pinch = k_ax is not None
    qt = facing_shape(model, rng, A, B, float(np.linalg.norm(p_B - p_A)), settings=settings)
    kin = hand.kinematics(qt)
    tip_A, tips_B = kin.p_HC[A], kin.p_HC[list(B)]
    mid_B = tips_B.mean(axis=0)
    u_A = kin.u_HC[A]
    if planar:
        theta = math.atan2(m_A[1], m_A[0]) - math.atan2(u_A[1], u_A[0])
        R = rotation_z(theta)
    else:
        R = rotation_aligning(u_A, m_A)
        roll = rng.uniform(-math.pi, math.pi)
        if axis_pinch:
            # and the other fingers side by side along the longest remaining object axis
            spread = R @ (tips_B[-1] - tips_B[0])
            spread -= (spread @ m_A) * m_A
            axes_left = [i for i in range(3) if i != k_ax]
            longest = max(axes_left, key=lambda i: model.spec.object.semi_axes[i])
            target = np.eye(3)[longest] * rng.choice((-1.0, 1.0))
            if np.linalg.norm(spread) > 1e-9:
                sp = spread / np.linalg.norm(spread)
                roll = math.atan2(float(m_A @ np.cross(sp, target)), float(sp @ target))
        R = so3_exp(roll * m_A) @ R
    t = p_A - hand.contact_radius[A] * m_A - R @ tip_A  # (a contact sphere: its centre off p_A)
    # the other fingers' sites: nearest to where their tips are, normals matching the pads
    return _placement(model, rng, A, B, qt, kin, R, t, g_A, R @ mid_B + t,
                      theta if planar else 0.0)._replace(axis=k_ax)


def tips_crossed(hand, kin, A: int, B: tuple[int, ...]) -> bool:
    """Whether finger A's tip lies beyond the other fingers' tips as seen along the line from
    A's root (its first chain point) to theirs: their chains then cross."""
    roots = [kin.p_HR[np.flatnonzero(hand.chain_finger == c)[0]]
             if np.any(hand.chain_finger == c) else kin.p_HC[c] for c in (A, *B)]
    along = np.mean(roots[1:], axis=0) - roots[0]
    return float((kin.p_HC[list(B)].mean(axis=0) - kin.p_HC[A]) @ along) < 0.0


def _placement(model: Kinestatic, rng, A: int, B: tuple[int, ...], qt, kin, R, t, g_A, p_B,
               theta: float) -> Placement:
    """Assemble a placement: the other fingers' sites spread around ``p_B`` like their tips."""
    surface, planar, table = model.surface, model.planar, model.table
    tips_B = kin.p_HC[list(B)]
    mid_B = tips_B.mean(axis=0)
    gam: list[np.ndarray] = [np.zeros(0)] * model.n
    gam[A] = np.asarray(g_A, dtype=float)
    m_B = surface.normals(surface.gamma_from_point(p_B))
    for c, tip in zip(B, tips_B):
        if model.gamma_fixed[c] is not None:
            gam[c] = model.gamma_fixed[c]
            continue
        offset = R @ (tip - mid_B)
        offset -= (offset @ m_B) * m_B
        want_u = (R @ kin.u_HC[c]) if model.alignment else None
        k = table.nearest(p_B + offset, want_u, model.L,
                          table.candidates(model.gamma_bounds[c], None, surface))
        gam[c] = table.gammas[k]

    lay = Layout(planar, model.m, tuple(0 if g is not None else surface.dim for g in model.gamma_fixed),
                 model.torsion)
    y = np.zeros(lay.size)
    y[lay.trans] = t[: 2 if planar else 3]
    if planar:
        y[lay.rot] = theta
    y[lay.qt] = qt
    y[lay.qg] = qt
    y[lay.qr] = qt
    axes = np.zeros((model.n, 3))
    for c in range(model.n):
        sl = lay.gamma[c]
        if sl.stop > sl.start:
            y[sl] = gam[c]
        axes[c] = least_aligned_axis(surface.normals(np.asarray(gam[c], dtype=float)))
    return Placement(np.eye(3) if planar else R, y, axes)


def facing_shape(model: Kinestatic, rng: np.random.Generator, A: int, B: tuple[int, ...],
                 span: float, tries: int = 3,
                 settings: SolverSettings = DEFAULT_SETTINGS) -> np.ndarray:
    """A joint configuration whose opposing pad (finger A) faces the pads of fingers B.

    Least squares on ``u_A + u_c = 0`` and ``(p_c − p_A)·u_A = span`` for c in B (pads
    antiparallel, tips ``span`` apart along the opposing pad's normal), within joint limits,
    from random starts; the best of ``tries``.  Shape (m,).
    """
    hand = model.hand
    lo, hi = hand.lower, hand.upper
    lo_f = np.where(np.isfinite(lo), lo, -math.pi)
    hi_f = np.where(np.isfinite(hi), hi, math.pi)
    scale = 1.0 / model.L

    sep = model.min_separation
    pairs = [(c, d) for i, c in enumerate(B) for d in B[i + 1:]] if sep > 0 else []

    def fun(q):
        """Residuals and their Jacobian, shape (p,) and (p, m), from one kinematics call."""
        k = hand.kinematics(q, chains=False)
        uA, pA = k.u_HC[A], k.p_HC[A]
        du = -(skews(k.u_HC) @ k.Jw_HL)  # (n, 3, m)
        r = [k.u_HC[c] + uA for c in B]
        rows = [du[c] + du[A] for c in B]
        r.append(np.array([scale * ((k.p_HC[c] - pA) @ uA - span) for c in B]))
        rows.append(np.array([scale * ((k.J_HC[c] - k.J_HC[A]).T @ uA + du[A].T @ (k.p_HC[c] - pA))
                              for c in B]))
        if pairs:  # the other fingers' tips at least min_separation apart (hinge)
            hinge, dhinge = [], []
            for c, d in pairs:
                diff = k.p_HC[c] - k.p_HC[d]
                dist = float(np.linalg.norm(diff))
                active = 0.0 < dist < sep
                hinge.append(scale * (dist - sep) if active else 0.0)
                dhinge.append(scale * (diff / dist) @ (k.J_HC[c] - k.J_HC[d]) if active
                              else np.zeros(model.m))
            r.append(np.array(hinge))
            rows.append(np.array(dhinge))
        return np.concatenate(r), np.vstack(rows)

    best = None
    for _ in range(tries):
        fit = box_levenberg_marquardt(fun, rng.uniform(lo_f, hi_f), lo_f, hi_f,
                                      max_nfev=settings.facing_nfev, ftol=settings.facing_ftol)
        if best is None or fit.cost < best.cost:
            best = fit
        if best.cost < 1e-4:
            break
    return np.clip(best.x, lo, hi)


def far_side(surface, p: np.ndarray, m: np.ndarray, L: float) -> np.ndarray:
    """Where the ray from surface point p along the inward normal m leaves the object [m].

    Bisection on the implicit function (the object is star-shaped about its centre and convex
    for the supported shapes), shape (3,) -> (3,).
    """
    lo, hi = 1e-6 * L, 4.0 * L
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        if float(surface.implicit(p + mid * m)) < 0.0:
            lo = mid
        else:
            hi = mid
    return surface.radial_projection(p + lo * m)

def pinch_axis(nlp: GraspNLP, y: np.ndarray) -> int:
    """The principal object axis (0, 1, 2) that the contact normals in ``y`` line up with most
    (the largest Σ_c |m_c,k|): the axis a pinch squeezes across."""
    return int(np.argmax(np.sum(np.abs(nlp.surface_points(y).m), axis=0)))


__all__ = ["Placement", "axis_prior", "facing_shape", "far_side", "initial_placement",
           "pinch_axis", "pinches_across_axes", "tips_crossed"]
