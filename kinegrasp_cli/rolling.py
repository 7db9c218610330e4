"""Contact on a fingertip sphere (SPEC §7, docs/volumes.md): the touched fingertip point.

A finger with a contact sphere of radius ρ, centred at the hand's contact point c, touches the
object at x^t = c^t + ρ m(γ), the point of the sphere whose outward normal is the object's
inward normal m.  The contact springs [5-8] and the joint torques act at the point of the link
that touched: its offset from the centre is vH = Rᵀ ρ m (palm frame) at q^t and wH = Q vH at
q^g, with Q = R^g_HL R^t_HLᵀ the link's turn from q^t to q^g.  A force F at a link point c + w
gives the torques ``J_cᵀ F_H + Jwᵀ (w × F_H)``: the point's Jacobian is ``J_c − [w]× Jw``.

Pure numpy, used by :class:`~kinegrasp_cli.problem.GraspNLP` (its statics and the
initialisation's :meth:`~kinegrasp_cli.problem.GraspNLP.touched`).  The verifier
(:mod:`kinegrasp_cli.verify`) has its own implementation on purpose.
"""

from __future__ import annotations

import numpy as np

from .geometry import skews


def rolling_offsets(pt, kg, rho: np.ndarray, nr: int, w: int, jac: bool):
    """Where the fingertip spheres touched, as offsets from their centres, palm frame.

    pt: the NLP's :class:`~kinegrasp_cli.constraints.Point` (palm R, Jr, kinematics kt at
    q^t, surface normals m and dm); kg: the kinematics at q^g; rho: shape (n, 1) [m], the
    radii (0 for a fixed contact point); nr: the rotation's columns; w: the columns
    (rot | q^t | q^g).  Returns vH, wH, shape (n, 3) [m], and (jac) d(wH − vH) and d wH,
    shape (n, 3, w + a), over (rot | q^t | q^g | own γ); None without jac.
    """
    kt, DM = pt.kt, pt.sp.dm
    m = (w - nr) // 2  # (w = n_rot + 2 m)
    vH = (rho * pt.sp.m) @ pt.R
    Q = kg.R_HL @ kt.R_HL.transpose(0, 2, 1)
    wH = (Q @ vH[:, :, None])[:, :, 0]
    if not jac:
        return vH, wH, None, None
    Sv = skews(vH)
    QSv = Q @ Sv
    dvg = pt.R.T @ (rho[:, :, None] * DM)  # d vH / d γ; d vH / d rot = [vH]× Jr
    dwH = np.empty((len(vH), 3, w + DM.shape[2]))
    dwH[:, :, :nr] = QSv @ pt.Jr
    dwH[:, :, nr:nr + m] = QSv @ kt.Jw_HL  # d(R^t_HLᵀ vH)/dq^t = R^t_HLᵀ [vH]× Jw^t
    dwH[:, :, nr + m:w] = -(skews(wH) @ kg.Jw_HL)
    dwH[:, :, w:] = Q @ dvg
    dX = dwH.copy()
    dX[:, :, :nr] -= Sv @ pt.Jr
    dX[:, :, w:] -= dvg
    return vH, wH, dX, dwH


def rolling_torques(hand, R: np.ndarray, kin, F: np.ndarray, off: np.ndarray,
                    doff: np.ndarray, P: np.ndarray, Hq: np.ndarray):
    """P and Hq of ``GraspNLP._contact_wrenches`` for contact points c + off on the links
    (off: shape (n, 3), palm frame, with its Jacobians doff (n, 3, q) over P's columns; F:
    shape (n, 3), world), whose torques are J_cᵀ F_H + Jwᵀ (off × F_H): adds −Jwᵀ [F_H]× d off
    to P and d Jwᵀ/dq (off × F_H) to Hq (``HandModel.contact_angular_hessians_dot``)."""
    FH = F @ R
    P = P - (kin.Jw_HL.transpose(0, 2, 1) @ skews(FH)) @ doff
    return P, Hq + hand.contact_angular_hessians_dot(kin, np.cross(off, FH))


def touched_kinematics(kin, kt, R: np.ndarray, V: np.ndarray):
    """kin (the hand's kinematics at some q) with each contact point moved to the link point
    that touched at q^t (kt: the kinematics at q^t; V: shape (n, 3) [m], the world offsets
    ρ m of the touch from the centres, 0 for a fixed point) and J_HC to its Jacobian."""
    off = kin.R_HL @ (kt.R_HL.transpose(0, 2, 1) @ (V @ R)[:, :, None])  # (n, 3, 1)
    J = None if kin.J_HC is None else kin.J_HC - skews(off[:, :, 0]) @ kin.Jw_HL
    return kin._replace(p_HC=kin.p_HC + off[:, :, 0], J_HC=J)
