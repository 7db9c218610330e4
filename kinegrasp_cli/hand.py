"""The hand: forward kinematics and contact Jacobians over Pinocchio (with hand_urdf.py, which
reads the URDF, the only Pinocchio users).

Frames
------
Everything this module returns is expressed in the **palm frame** ``H`` (the frame of the link
named ``HandSpec.palm_link``), not in the URDF's root frame.  Pinocchio computes in its world,
which is the URDF root link (for the Shadow hand a forearm, for the SAH the palm itself); the
constant transform ``X_H0`` from that root to the palm is computed once, and every position is
re-expressed as ``p_H = R_H0 p_0 + p_H0`` and every Jacobian as ``R_H0 J_0``.  This is exact
because no independent joint moves the palm (checked).

Joints
------
``q ∈ R^m`` are the **independent** joints that move the contact links: the movable joints on the
chains palm -> finger link, with every URDF ``<mimic>`` follower replaced by its leader.  They are
ordered as their ``<joint>`` elements appear in the URDF file, which is also yourdfpy's order of
actuated joints.  (Pinocchio's own joint order visits sibling branches sorted by joint name: it
would put the SAH's thumb last and the planar hand's left finger first.)  Joints on no chain
(above the palm, on unused fingers) are held at Pinocchio's neutral configuration (angle 0):
they cannot move any point reported here.  Supported chain joints: revolute, continuous (two
coordinates cos, sin in Pinocchio; one angle here) and prismatic.

Mimic joints
------------
The model is built with ``mimic=False`` and the coupling ``q_f = multiplier · q_l + offset`` is
applied here through a constant affine map from the independent joints to Pinocchio's joints,
``θ_pin = A q + b``, so that ``J = J_pin A``: a follower's Jacobian column is added, scaled, to
its leader's.  Pinocchio 4.1's own mimic support (``buildModelFromUrdf(..., mimic=True)`` and
``transformJointIntoMimic``) refuses a follower that precedes its leader in its (name-sorted)
joint order; the map has no such restriction and also resolves a follower of a follower.  A
follower's joint limits are folded into its leader's range.

Contacts
--------
Finger ``c`` touches with the point ``p_LC`` fixed on its link ``L`` (an operational frame is
added there), with outward pad normal ``u_L``: ``u_HC = R_HL u_L`` and
``d u_HC / d q_j = Jw_HL[:, j] × u_HC``.
"""

from __future__ import annotations

import logging
import os
from typing import NamedTuple

import numpy as np
import pinocchio as pin

from .errors import HandModelError
from .geometry import skews
from .hand_urdf import (
    CONTINUOUS,
    FINGERTIP_ALLOWANCE,
    PRISMATIC,
    SUPPORTED,
    CollisionShape,
    MimicResolver,
    carried_links,
    finger_chains,
    finger_frames,
    fmt_vector,
    geometry_shapes,
    joint_kind,
    load_urdf,
)
from .settings import DEFAULT_MODEL_SETTINGS
from .specs import HandSpec

__all__ = ["FINGERTIP_ALLOWANCE", "CollisionShape", "HandKinematics", "HandModel"]

_log = logging.getLogger(__name__)

_LWA = pin.LOCAL_WORLD_ALIGNED
_CONTACT_FRAME = "kinegrasp_contact_{}"
_frame_jacobian = pin.getFrameJacobian
_frame_placement = pin.updateFramePlacement
_FRAME_JACOBIAN_CALLS = DEFAULT_MODEL_SETTINGS.frame_jacobian_calls


class HandKinematics(NamedTuple):
    """Kinematics of the hand at one configuration ``q``, all in the palm frame ``H`` [m].

    n fingers, m independent joints, k chain points (all fingers' chains concatenated).

    p_HC: shape (n, 3), contact points.
    R_HL: shape (n, 3, 3), orientation of each contact link.
    u_HC: shape (n, 3), outward unit pad normals ``R_HL u_L``.
    J_HC: shape (n, 3, m), ``d p_HC / d q`` [m/rad or m/m].
    Jw_HL: shape (n, 3, m), angular Jacobian of each contact link [1/rad]:
        ``d u_HC / d q_j = Jw_HL[:, :, j] × u_HC``.
    p_HR: shape (k, 3), origins of the links on the chains (joint positions), per finger in
        chain order (palm -> tip), fingers one after the other.
    J_HR: shape (k, 3, m), ``d p_HR / d q``.
    Jj_HC, Jwj_HL: shape (n, 3, a), the same Jacobians as J_HC and Jw_HL with one column per
        moving Pinocchio joint (before the mimic coupling, in Pinocchio order), for
        :meth:`HandModel.contact_hessians`.
    Every Jacobian field is None when computed with ``jacobians=False``.
    """

    p_HC: np.ndarray
    R_HL: np.ndarray
    u_HC: np.ndarray
    J_HC: np.ndarray
    Jw_HL: np.ndarray
    p_HR: np.ndarray
    J_HR: np.ndarray
    Jj_HC: np.ndarray
    Jwj_HL: np.ndarray




# ------------------------------------------------------------------------------ hessian helper
def _support(model: pin.Model, frame_ids: list[int]) -> np.ndarray:
    """Shape (F, nv): 1 where a velocity column moves frame i (its parent joint's support)."""
    support = np.zeros((len(frame_ids), model.nv))
    for i, fid in enumerate(frame_ids):
        for jid in model.supports[model.frames[fid].parentJoint]:
            if jid > 0:
                jm = model.joints[jid]
                support[i, jm.idx_v:jm.idx_v + jm.nv] = 1.0
    return support


def _independent_joints(model: pin.Model, spec: HandSpec, palm: int,
                        chain_joints: list[list[int]], mimic: MimicResolver, where: str
                        ) -> list[str]:
    """The chain joints' leaders, in URDF file order: the hand's independent joints q."""
    palm_support = set(model.supports[model.frames[palm].parentJoint])
    leaders: list[str] = []
    for jid in (j for jids in chain_joints for j in jids):
        lead = mimic(model.names[jid])[0]
        if lead not in leaders:
            leaders.append(lead)
    leaders.sort(key=mimic.file_order.__getitem__)
    problems = []
    for lead in leaders:
        ljid = model.getJointId(lead)
        if joint_kind(model, ljid) not in SUPPORTED:
            problems.append(f"{where}: joint '{lead}': drives a finger chain through "
                            f"<mimic> but is a {joint_kind(model, ljid)[10:]} joint; only "
                            f"revolute, continuous and prismatic joints are supported")
        elif ljid in palm_support:
            problems.append(f"{where}: joint '{lead}': drives a finger chain through "
                            f"<mimic> but also moves the palm link '{spec.palm_link}'")
    if problems:
        raise HandModelError(problems)
    return leaders


def _levi_civita() -> np.ndarray:
    eps = np.zeros((3, 3, 3))
    for x, y, z in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
        eps[x, y, z], eps[x, z, y] = 1.0, -1.0
    return eps.transpose(0, 2, 1).reshape(9, 3)  # [(x, z), y]


_EPS_XZ_Y = _levi_civita()


def _cross_pairs(U: np.ndarray, V: np.ndarray) -> np.ndarray:
    """All column cross products: U, V shape (n, 3, a) -> shape (n, 3, a, a), [.., i, j] = U_i × V_j.

    ``(U_i × V_j)_x = Σ_z (Σ_y ε_xyz U_yi) V_zj``: two matrix products, no Python loop.
    """
    n, _, a = U.shape
    G = (_EPS_XZ_Y @ U).reshape(n, 3, 3, a).transpose(0, 1, 3, 2)  # [n, x, i, z]
    return G @ V[:, None]


# ------------------------------------------------------------------------------ the model
class HandModel:
    """Forward kinematics and Jacobians of a hand's contact points, in the palm frame.

    Built from a :class:`~kinegrasp_cli.specs.HandSpec`; every problem with the URDF or the
    finger description raises :class:`~kinegrasp_cli.errors.HandModelError` (one line per
    problem).  ``planar=True`` also requires every chain joint to turn about ±z of the palm (a
    prismatic one to slide in its xy-plane) and every contact point, chain point and pad normal
    to lie in the palm's xy-plane.

    Attributes (read-only by convention):
        joint_names: tuple of m names, the independent joints (URDF file order).
        lower, upper: shape (m,), joint limits [rad or m], mimic followers' limits folded in;
            ±inf for continuous joints.
        prismatic: shape (m,) bool, the joints that slide: their values are in m, their
            stiffness in N/m and their "torques" are forces [N].
        finger_names, finger_links: tuple of n names (from the spec).
        n_fingers, m, k: numbers of fingers, independent joints, chain points.
        finger_joints: per finger, shape (m_c,) int, the independent joints moving its link
            (fingers may share joints, e.g. a wrist below the palm).
        chain_links: per finger, the names of the links on the chain after the palm, palm ->
            tip (links rigidly attached to the palm are left out; the contact link is last).
        chain_finger: shape (k,) int, finger index of each chain point.
        contact_points_local: shape (n, 3) [m], ``p_LC`` (a contact sphere's centre).
        contact_radius: shape (n,) [m], each finger's contact sphere radius (0: a fixed point).
        contact_normals_local: shape (n, 3), unit ``u_L``.
        mimic: tuple of (follower_name, leader_index, multiplier, offset), every URDF joint
            other than the m joints themselves that one of them drives.
        urdf_text: the URDF's text as loaded.
    """

    def __init__(self, spec: HandSpec, planar: bool = False):
        self.spec = spec
        self.planar = bool(planar)
        where, text, urdf_joints, model = load_urdf(spec)
        self.urdf_text = text
        palm, tips, p_local, u_local = finger_frames(model, spec, where)
        chain_frames, chain_joints = finger_chains(model, spec, palm, tips, where)
        mimic = MimicResolver(urdf_joints, model, where)
        leaders = _independent_joints(model, spec, palm, chain_joints, mimic, where)
        self.joint_names: tuple[str, ...] = tuple(leaders)
        self.m = len(leaders)
        lead_index = {name: i for i, name in enumerate(leaders)}
        act, cont, iq = self._set_joint_map(model, mimic, lead_index)
        self._set_limits(model, mimic, act, cont, iq, where)

        # ---- fingers and chains
        self.finger_names = tuple(f.name for f in spec.fingers)
        self.finger_links = tuple(f.link for f in spec.fingers)
        self.n_fingers = len(spec.fingers)
        self.finger_joints = tuple(
            np.array(sorted({lead_index[mimic(model.names[j])[0]] for j in jids}), dtype=int)
            for jids in chain_joints)
        self.chain_links = tuple(tuple(model.frames[x].name for x in fr) for fr in chain_frames)
        self.chain_finger = np.concatenate(
            [np.full(len(fr), c, dtype=int) for c, fr in enumerate(chain_frames)])
        self.k = int(self.chain_finger.size)
        self.contact_points_local = p_local
        self.contact_normals_local = u_local
        # contact spheres (SPEC §7): p_local is the centre; 0 for a fixed contact point
        self.contact_radius = np.array([f.contact_radius for f in spec.fingers], dtype=float)

        self._add_frames(model, tips, chain_frames, chain_joints)
        self._set_palm_transform(palm)
        if self.planar:
            self._check_planar(where)
        self._build_shapes(where)

    def _set_joint_map(self, model: pin.Model, mimic: MimicResolver, lead_index: dict[str, int]
                       ) -> tuple[list[tuple[int, int, float, float]], np.ndarray, np.ndarray]:
        """The affine map θ_pin = A q + b over the Pinocchio joints it moves ("active"), and the
        index arrays that apply it and symmetrise Hessians.  Returns (the active joints as
        (joint id, leader index, multiplier, offset) in Pinocchio order, which of them are
        continuous, their configuration indices)."""
        m = self.m
        act = []
        for jid in range(1, model.njoints):
            if joint_kind(model, jid) in SUPPORTED:
                lead, k, o = mimic(model.names[jid])
                if lead in lead_index:
                    act.append((jid, lead_index[lead], k, o))
        self._act_j = [a[0] for a in act]
        self._act_leader = np.array([a[1] for a in act], dtype=int)
        self._act_mult = np.array([a[2] for a in act], dtype=float)
        self._act_off = np.array([a[3] for a in act], dtype=float)
        iq = np.array([model.joints[j].idx_q for j in self._act_j], dtype=int)
        cont = np.array([joint_kind(model, j) in CONTINUOUS for j in self._act_j], dtype=bool)
        self._sel_lin, self._iq_lin = np.flatnonzero(~cont), iq[~cont]
        self._sel_cont, self._iq_cont = np.flatnonzero(cont), iq[cont]
        self._iv_act = np.array([model.joints[j].idx_v for j in self._act_j], dtype=int)
        a = len(act)
        self._A = np.zeros((a, m))  # d θ_pin[active] / d q
        self._A[np.arange(a), self._act_leader] = self._act_mult
        self._A_is_identity = bool(a == m and np.array_equal(self._A, np.eye(m)))  # no mimic
        # Active joints on one chain are ordered root -> tip (Pinocchio numbers parents first).
        ia = np.arange(a)
        self._upper_mask = ia[:, None] <= ia[None, :]
        self._lower_mask = ia[:, None] >= ia[None, :]
        # H[i, j] = G[min(i, j), max(i, j)] as one flat take: an upper triangle made symmetric
        self._sym_take = np.minimum.outer(ia, ia) * a + np.maximum.outer(ia, ia)
        self._lower_float = self._lower_mask.astype(float)
        return act, cont, iq

    def _set_limits(self, model: pin.Model, mimic: MimicResolver,
                    act: list[tuple[int, int, float, float]], cont: np.ndarray, iq: np.ndarray,
                    where: str) -> None:
        """``lower``, ``upper`` (mimic followers' limits folded into their leader's),
        ``prismatic`` and ``mimic``."""
        m, leaders = self.m, self.joint_names
        lower, upper = np.full(m, -np.inf), np.full(m, np.inf)
        followers = []
        for (jid, li, k, o), is_cont, iqa in zip(act, cont, iq):
            name = model.names[jid]
            if name != leaders[li]:
                followers.append((name, li, k, o))
            if is_cont or k == 0.0:
                continue
            lo, hi = float(model.lowerPositionLimit[iqa]), float(model.upperPositionLimit[iqa])
            lo, hi = sorted(((lo - o) / k, (hi - o) / k))  # identity for a leader
            lower[li], upper[li] = max(lower[li], lo), min(upper[li], hi)
        problems = [f"{where}: joint '{leaders[i]}': its limits and those of the joints that "
                    f"mimic it leave no common range [{lower[i]:.6g}, {upper[i]:.6g}]"
                    for i in range(m) if lower[i] > upper[i]]
        if problems:
            raise HandModelError(problems)
        self.lower, self.upper = lower, upper
        self.prismatic = np.array([joint_kind(model, model.getJointId(name)) in PRISMATIC
                                   for name in self.joint_names], dtype=bool)
        followers.sort(key=lambda f: mimic.file_order[f[0]])
        self.mimic: tuple[tuple[str, int, float, float], ...] = tuple(followers)

    def _add_frames(self, model: pin.Model, tips: list[int], chain_frames: list[list[int]],
                    chain_joints: list[list[int]]) -> None:
        """Pinocchio frames: one operational frame per contact point, then the chain links;
        which velocity columns move each; the model's data and configuration buffer."""
        p_local = self.contact_points_local
        contact_ids = []
        for c, fid in enumerate(tips):
            fr = model.frames[fid]
            placement = fr.placement * pin.SE3(np.eye(3), p_local[c])
            contact_ids.append(model.addFrame(pin.Frame(
                _CONTACT_FRAME.format(c), fr.parentJoint, fid, placement, pin.OP_FRAME)))
        self._contact_ids = contact_ids
        self._chain_ids = [x for fr in chain_frames for x in fr]
        self._chain_jids = sorted({j for jids in chain_joints for j in jids})
        self._frame_ids = contact_ids + self._chain_ids
        # Which of Pinocchio's velocity columns move each frame (its parent joint's support): a
        # frame's Jacobian is the joint Jacobian's columns there, moved to the frame's origin.
        self._support_act = _support(model, self._frame_ids)[:, None, self._iv_act]  # (F, 1, a)
        self._model = model
        self._data = model.createData()
        self._q_full = pin.neutral(model)  # joints on no chain stay here
        self._recent: list[tuple[bytes, bool, HandKinematics]] = []  # see kinematics_at

    def _set_palm_transform(self, palm: int) -> None:
        """The constant root -> palm transform (no independent joint moves the palm)."""
        pin.framesForwardKinematics(self._model, self._data, self._q_full)
        X_0H = self._data.oMf[palm]
        self._R_H0 = X_0H.rotation.T.copy()
        self._p_H0 = -self._R_H0 @ X_0H.translation
        self._palm_is_root = bool(np.array_equal(self._R_H0, np.eye(3))
                                  and not np.any(self._p_H0))

    # ------------------------------------------------------------------- collision shapes
    def _build_shapes(self, where: str) -> None:
        """``shapes``: the collision shapes of spec.geometry (none without), their end points
        as operational frames, and ``shape_links``, the palm and chain links in order."""
        geo = self.spec.geometry
        model = self._model
        palm = self.spec.palm_link
        links = [palm] + [x for chain in self.chain_links for x in chain]
        owner = {palm: -1}
        for c, chain in enumerate(self.chain_links):
            for x in chain:
                owner.setdefault(x, c)
        shapes: list[CollisionShape] = []
        if geo is not None:
            offsets = self._chain_offsets() if geo.chains is not None else None
            pin.framesForwardKinematics(model, self._data,
                                        self._full_configuration(self.neutral()))
            shapes = geometry_shapes(self, geo, links, owner, offsets, where,
                                     carried_links(model, self._data, palm, owner))
        self.shapes: tuple[CollisionShape, ...] = tuple(shapes)
        self.shape_links = tuple(dict.fromkeys(links))
        ids = []
        for end in ("a", "b"):
            for i, sh in enumerate(shapes):
                fid = model.getFrameId(sh.link, pin.BODY)
                fr = model.frames[fid]
                placement = fr.placement * pin.SE3(np.eye(3), getattr(sh, end))
                ids.append(model.addFrame(pin.Frame(f"kinegrasp_shape_{i}_{end}", fr.parentJoint,
                                                    fid, placement, pin.OP_FRAME)))
        self._data = model.createData()
        self._shape_ids = ids
        self._shape_support = _support(model, ids)[:, None, self._iv_act]

    def _chain_offsets(self) -> list[list[np.ndarray]]:
        """Per finger, per chain link but the last, the next link's origin in its frame [m]
        (constant: the joint between them moves the next link about its own origin)."""
        model, data = self._model, self._data
        pin.framesForwardKinematics(model, data, self._full_configuration(self.neutral()))
        out = []
        for chain in self.chain_links:
            X = [data.oMf[model.getFrameId(x, pin.BODY)] for x in chain]
            out.append([(X[i].inverse() * X[i + 1]).translation.copy()
                        for i in range(len(chain) - 1)])
        return out

    @property
    def contact_sphere_shapes(self) -> np.ndarray:
        """shape (s,) bool: the shapes that are a finger's contact sphere (SPEC §7)."""
        out = np.zeros(len(self.shapes), dtype=bool)
        for i, sh in enumerate(self.shapes):
            c = sh.finger
            out[i] = (c >= 0 and sh.fingertip and self.contact_radius[c] > 0
                      and sh.kind == "sphere" and sh.radius == self.contact_radius[c]
                      and np.array_equal(sh.a, self.contact_points_local[c]))
        return out

    def shape_pairs(self, margin: float = 0.0) -> np.ndarray:
        """Pairs (i, j), i < j, of shapes that some configuration may bring within ``margin``
        [m] of each other: shapes on different fingers, and a palm shape with a finger's;
        shape (p, 2) int.  Shapes of one finger are never paired.

        A finger whose chain joints all turn (none slides) keeps every point p of a shape on
        its link k within ``Σ_{i<k} |o_{i+1} − o_i| + |p − o_k|`` of its first chain link's
        origin o_1 (fixed in the palm: it lies on its joint's axis), by the triangle inequality
        along the joint origins o_i.  A pair of finger shapes whose balls (that bound plus the
        radius, about each o_1) are farther apart than the margin can never meet, and so can a
        palm shape farther than its radius, the margin and the ball's radius from o_1.  A palm
        shape and a shape of the finger's first link with shapes (only shapeless links between
        it and the palm) that already meet at the neutral configuration are joined at the
        finger's base by construction (its proximal phalanx starts at the palm's edge) and are
        not paired either (:meth:`palm_joined_pairs`).
        """
        shapes = self.shapes
        if not shapes:
            return np.zeros((0, 2), dtype=int)
        roots, reach = self._shape_reach()
        joined = {tuple(p) for p in self.palm_joined_pairs(margin)}
        pairs = []
        for i, si in enumerate(shapes):
            for j in range(i + 1, len(shapes)):
                sj = shapes[j]
                if si.finger == sj.finger:
                    continue
                if si.finger < 0 or sj.finger < 0:
                    palm, other = (si, sj) if si.finger < 0 else (sj, si)
                    f = j if si.finger < 0 else i
                    c = other.finger
                    gap = _point_segment_distance(roots[c], palm.a, palm.b) - palm.radius
                    if gap > reach[f] + margin or (i, j) in joined:
                        continue
                elif (np.linalg.norm(roots[si.finger] - roots[sj.finger])
                      > self._finger_reach(reach, si.finger) + self._finger_reach(reach, sj.finger)
                      + margin):
                    continue
                pairs.append((i, j))
        return np.array(pairs, dtype=int).reshape(-1, 2)

    def _finger_reach(self, reach: np.ndarray, c: int) -> float:
        own = [reach[i] for i, sh in enumerate(self.shapes) if sh.finger == c]
        return max(own) if own else 0.0

    def _shape_reach(self) -> tuple[np.ndarray, np.ndarray]:
        """Per finger, its first chain link's origin o_1 (palm frame), shape (F, 3) [m]; per
        shape, the radius of the ball about its finger's o_1 that holds it in every
        configuration (:meth:`shape_pairs`; inf on a finger with a sliding joint, 0 for a palm
        shape), shape (s,) [m]."""
        kin = self.kinematics(self.neutral(), jacobians=False)
        roots = np.zeros((self.n_fingers, 3))
        reach = np.zeros(len(self.shapes))
        at: dict[str, float] = {}
        r0 = 0
        for c, chain in enumerate(self.chain_links):
            o = kin.p_HR[r0:r0 + len(chain)]
            r0 += len(chain)
            roots[c] = o[0]
            slides = bool(self.prismatic[self.finger_joints[c]].any())
            cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(o, axis=0), axis=1))])
            for i, x in enumerate(chain):
                at[x] = np.inf if slides else cum[i]
        for i, sh in enumerate(self.shapes):
            if sh.finger >= 0:
                reach[i] = (at[sh.link] + max(np.linalg.norm(sh.a), np.linalg.norm(sh.b))
                            + sh.radius)
        return roots, reach

    def palm_joined_pairs(self, margin: float = 0.0) -> np.ndarray:
        """Pairs (i, j), i < j, of a palm shape and a shape on its finger's first link with
        shapes that are within ``margin`` [m] of each other at the neutral configuration: the
        finger's base joins them by construction (:meth:`shape_pairs`), shape (p, 2) int.  The
        verifier does not check these pairs either."""
        shapes = self.shapes
        if not shapes or not any(sh.finger < 0 for sh in shapes):
            return np.zeros((0, 2), dtype=int)
        first = {}
        for c, chain in enumerate(self.chain_links):
            carrying = [x for x in chain if any(sh.link == x and sh.finger == c for sh in shapes)]
            if carrying:
                first[c] = carrying[0]
        P, _ = self.shape_points(self.neutral(), jacobians=False)
        k = len(shapes)
        out = []
        for i, si in enumerate(shapes):
            for j in range(i + 1, len(shapes)):
                sj = shapes[j]
                if (si.finger < 0) == (sj.finger < 0):
                    continue
                other = sj if si.finger < 0 else si
                if first.get(other.finger) != other.link:
                    continue
                d = _segment_segment_distance(P[i], P[k + i], P[j], P[k + j])
                if d - si.radius - sj.radius <= margin:
                    out.append((i, j))
        return np.array(out, dtype=int).reshape(-1, 2)

    def shape_points(self, q: np.ndarray, jacobians: bool = True
                     ) -> tuple[np.ndarray, np.ndarray | None]:
        """The shapes' segment ends at q (shape (m,)), palm frame: P shape (2 s, 3) [m], the
        ends a of every shape, then the ends b; J shape (2 s, 3, m), ``d P / d q`` (None
        without jacobians).  Leaves Pinocchio's data at q."""
        model, data = self._model, self._data
        ids = self._shape_ids
        if not ids:
            return np.zeros((0, 3)), (np.zeros((0, 3, self.m)) if jacobians else None)
        if jacobians:
            pin.computeJointJacobians(model, data, self._full_configuration(q))
        else:
            pin.forwardKinematics(model, data, self._full_configuration(q))
        P = np.array([_frame_placement(model, data, f).translation for f in ids])
        J = None
        if jacobians:
            F = len(ids)
            J0 = data.J[:, self._iv_act]
            if not self._palm_is_root:
                J0 = (self._R_H0 @ J0.reshape(2, 3, -1)).reshape(6, -1)
            P0 = P if self._palm_is_root else P @ self._R_H0.T
            a = J0.shape[1]
            Jj = J0[:3] - (skews(P0).reshape(3 * F, 3) @ J0[3:]).reshape(F, 3, a)
            Jj *= self._shape_support
            J = Jj if self._A_is_identity else (Jj.reshape(-1, a) @ self._A).reshape(F, 3, -1)
        if not self._palm_is_root:
            P = P @ self._R_H0.T + self._p_H0
        return P, J

    def _check_planar(self, where: str) -> None:
        """Planar hands: axes ±z; contact points, chain points and pad normals in z = 0.

        Checked at :meth:`neutral`: rotations about z and slides in the xy-plane preserve both
        properties, so one configuration decides for all.  Axis problems are reported first and
        alone (misplaced points are then their consequence).
        """
        model, data = self._model, self._data
        q = self.neutral()
        kin = self.kinematics(q)  # leaves the joint Jacobians of q in data
        problems = []
        for jid in self._chain_jids:
            col = pin.getJointJacobian(model, data, jid, _LWA)[:, model.joints[jid].idx_v]
            name = model.names[jid]
            if joint_kind(model, jid) in PRISMATIC:
                d = self._R_H0 @ col[:3]
                if abs(d[2]) > 1e-9 * np.linalg.norm(d):
                    problems.append(f"{where}: joint '{name}': planar hand, but this prismatic "
                                    f"joint slides along {fmt_vector(d)} in the palm frame, not in "
                                    f"its xy-plane")
            else:
                w = self._R_H0 @ col[3:]
                if np.linalg.norm(w[:2]) > 1e-9 * np.linalg.norm(w):
                    problems.append(f"{where}: joint '{name}': planar hand, but its axis in "
                                    f"the palm frame is {fmt_vector(w)}, not ±z")
        if problems:
            raise HandModelError(problems)
        tol = 1e-9 * max(1.0, float(np.abs(kin.p_HR).max()), float(np.abs(kin.p_HC).max()))
        for c, name in enumerate(self.finger_names):
            if abs(kin.p_HC[c, 2]) > tol:
                problems.append(f"{where}: hand.fingers[{c}].contact_point: planar hand, but "
                                f"finger '{name}' touches at {fmt_vector(kin.p_HC[c])} in the palm "
                                f"frame, not in its z = 0 plane")
            if abs(kin.u_HC[c, 2]) > 1e-9:
                problems.append(f"{where}: hand.fingers[{c}].contact_normal: planar hand, but "
                                f"the pad normal of finger '{name}' is {fmt_vector(kin.u_HC[c])} in "
                                f"the palm frame, not in its xy-plane")
        links = [x for chain in self.chain_links for x in chain]
        for r, name in enumerate(links):
            if abs(kin.p_HR[r, 2]) > tol:
                problems.append(f"{where}: link '{name}': planar hand, but its origin is at "
                                f"{fmt_vector(kin.p_HR[r])} in the palm frame, not in its z = 0 "
                                f"plane")
        if problems:
            raise HandModelError(problems)

    # -------------------------------------------------------------------------- evaluation
    def _full_configuration(self, q: np.ndarray) -> np.ndarray:
        """Pinocchio configuration, shape (nq,), for independent joints q (m,); a shared buffer."""
        theta = self._act_mult * q[self._act_leader] + self._act_off
        qf = self._q_full
        qf[self._iq_lin] = theta[self._sel_lin]
        if self._sel_cont.size:
            tc = theta[self._sel_cont]
            qf[self._iq_cont] = np.cos(tc)
            qf[self._iq_cont + 1] = np.sin(tc)
        return qf

    def kinematics(self, q: np.ndarray, chains: bool = True,
                   jacobians: bool = True) -> HandKinematics:
        """Contact points, normals, chain points and all their Jacobians at ``q`` (palm frame).

        q: ndarray of shape (m,) [rad or m], in :attr:`joint_names` order.  Not validated (this
        is the optimizer's hot path).  chains: False leaves the chain points out (``p_HR`` and
        ``J_HR`` then have k = 0 rows), for callers that need the contacts only.  jacobians:
        False computes the placements alone (one ``forwardKinematics``; the SAH's, chains
        included, in 12 instead of 44 µs) and leaves every Jacobian field None.

        One ``computeJointJacobians`` (which includes the forward kinematics) and one placement
        per frame.  With many frames the frame Jacobians come from the joint Jacobian ``data.J``
        (world axes, velocities of the point at the root's origin O): a frame at p moves with
        ``v_p = v_O − p × ω`` over the joints that support it, which is Pinocchio's
        LOCAL_WORLD_ALIGNED frame Jacobian (asked for directly, one call per frame, with few
        frames).  The arrays returned are new on every call.
        """
        model, data = self._model, self._data
        if jacobians:
            pin.computeJointJacobians(model, data, self._full_configuration(q))
        else:
            pin.forwardKinematics(model, data, self._full_configuration(q))
        ids = self._frame_ids if chains else self._contact_ids
        X = np.array([_frame_placement(model, data, f).np for f in ids])  # (F, 4, 4)
        n, F = self.n_fingers, len(ids)
        P, R_HL = X[:, :3, 3], X[:n, :3, :3]
        if jacobians:
            Jj = self._frame_jacobians(ids, P)
            J = Jj.copy() if self._A_is_identity else (Jj.reshape(-1, Jj.shape[2]) @ self._A).reshape(F, 6, -1)
        if not self._palm_is_root:
            P, R_HL = P @ self._R_H0.T + self._p_H0, self._R_H0 @ R_HL
        u_HC = (R_HL @ self.contact_normals_local[:, :, None])[:, :, 0]
        if not jacobians:
            return HandKinematics(p_HC=P[:n], R_HL=R_HL, u_HC=u_HC, J_HC=None, Jw_HL=None,
                                  p_HR=P[n:], J_HR=None, Jj_HC=None, Jwj_HL=None)
        return HandKinematics(
            p_HC=P[:n], R_HL=R_HL, u_HC=u_HC, J_HC=J[:n, :3], Jw_HL=J[:n, 3:],
            p_HR=P[n:], J_HR=J[n:, :3], Jj_HC=Jj[:n, :3], Jwj_HL=Jj[:n, 3:])

    # How many configurations kinematics_at remembers: the compliant stage's q^t and q^g.
    RECENT = 2

    def kinematics_at(self, q: np.ndarray, chains: bool = True,
                      jacobians: bool = True) -> HandKinematics:
        """:meth:`kinematics`, remembered for the last RECENT configurations.

        An optimizer asks for the values at a trial point and, once it accepts the point, for
        its Jacobians (SLSQP on Example 2: 80% of the rigid stage's Jacobian evaluations follow
        the values at the same point, whose kinematics already had the Jacobians for the
        torques).  A remembered result serves a request for the same q (bytewise) and chains
        when it has the Jacobians or none are asked for.  The result is shared between such
        calls: callers must not modify its arrays (none does), and unlike :meth:`kinematics`
        this leaves Pinocchio's data as it was when the result was computed.
        """
        key = q.tobytes()
        for k, c, kin in self._recent:
            if k == key and c == chains and (kin.J_HC is not None or not jacobians):
                return kin
        kin = self.kinematics(q, chains=chains, jacobians=jacobians)
        self._recent = [e for e in self._recent if e[0] != key or e[1] != chains]
        self._recent = (self._recent + [(key, chains, kin)])[-self.RECENT:]
        return kin

    def _frame_jacobians(self, ids, P: np.ndarray) -> np.ndarray:
        """Jacobians (F, 6, a) of the frames ``ids`` over the active Pinocchio joints, palm axes,
        after ``computeJointJacobians``; P: their positions (F, 3) in the root frame."""
        model, data = self._model, self._data
        if len(ids) <= _FRAME_JACOBIAN_CALLS:  # Pinocchio's, one call per frame
            Jj = np.array([_frame_jacobian(model, data, f, _LWA) for f in ids])[:, :, self._iv_act]
            if not self._palm_is_root:
                Jj = (self._R_H0 @ Jj.reshape(-1, 3, Jj.shape[2])).reshape(Jj.shape)
            return Jj
        # the same from data.J for all frames at once
        F = len(ids)
        J0 = data.J[:, self._iv_act]  # (6, a): the active joints' columns
        if not self._palm_is_root:  # velocities in palm axes
            J0 = (self._R_H0 @ J0.reshape(2, 3, -1)).reshape(6, -1)
        P0 = P if self._palm_is_root else P @ self._R_H0.T  # offsets from O, palm axes
        a = J0.shape[1]
        Jj = np.empty((F, 6, a))
        Jj[:, :3] = J0[:3] - (skews(P0).reshape(3 * F, 3) @ J0[3:]).reshape(F, 3, a)
        Jj[:, 3:] = J0[3:]
        Jj *= self._support_act[:F]  # zero where a joint does not support the frame
        return Jj

    def contact_hessians(self, kin: HandKinematics) -> np.ndarray:
        """Second derivatives of the contact points, ``H[c, :, a, b] = d J_HC[c, :, a] / d q_b``.

        kin: the result of :meth:`kinematics` at the configuration of interest.
        Returns shape (n, 3, m, m) [m/rad²], symmetric in (a, b).  For joints i, j on the
        chain of a point, i above j or i = j: ``d² p / dθ_i dθ_j = ω_i × J_j`` (ω: angular,
        J: point Jacobian column; ω = 0 for a prismatic joint).  The mimic map is affine, so
        ``H = Aᵀ H_pin A``.
        """
        H = _cross_pairs(kin.Jwj_HL, kin.Jj_HC)  # [.., i, j] = ω_i × J_j
        return self._mimic(np.where(self._upper_mask, H, H.swapaxes(2, 3)))

    def contact_hessians_dot(self, kin: HandKinematics, v: np.ndarray) -> np.ndarray:
        """``d (Σ_c J_HC[c]ᵀ v_c) / d q`` for fixed vectors v (shape (n, 3)), shape (m, m).

        Equals ``Σ_c Σ_x v[c, x] H[c, x]`` with H from :meth:`contact_hessians`, without forming
        H: ``v · (ω_i × J_j) = J_j · (v × ω_i)``.
        """
        a = kin.Jj_HC.shape[2]
        P = (skews(v) @ kin.Jwj_HL).reshape(-1, a)  # v_c × ω_i, contacts stacked
        G = P.T @ kin.Jj_HC.reshape(-1, a)  # [i, j] = Σ_c J_j · (v_c × ω_i)
        return self._mimic(G.reshape(-1)[self._sym_take])

    def _mimic(self, H: np.ndarray) -> np.ndarray:
        """Second derivatives over the active Pinocchio joints, shape (..., a, a), in the
        independent joints: ``Aᵀ H A``, shape (..., m, m) (the mimic map is affine)."""
        return H if self._A_is_identity else self._A.T @ H @ self._A

    def contact_angular_hessians(self, kin: HandKinematics) -> np.ndarray:
        """``Hw[c, :, a, b] = d Jw_HL[c, :, a] / d q_b``, shape (n, 3, m, m) [1/rad²].

        For joints i, j on the chain: ``d ω_i / dθ_j = ω_j × ω_i`` if j is above i, else 0.
        """
        W = kin.Jwj_HL
        H = np.where(self._lower_mask, -_cross_pairs(W, W), 0.0)  # [.., i, j] = ω_j × ω_i
        return self._mimic(H)

    def contact_angular_hessians_dot(self, kin: HandKinematics, v: np.ndarray) -> np.ndarray:
        """``d (Σ_c Jw_HL[c]ᵀ v_c) / d q`` for fixed vectors v (shape (n, 3)), shape (m, m).

        Equals ``Σ_c Σ_x v[c, x] Hw[c, x]`` with Hw from :meth:`contact_angular_hessians`:
        ``v · (ω_j × ω_i) = ω_i · (v × ω_j)``.
        """
        W = kin.Jwj_HL
        a = W.shape[2]
        G = W.reshape(-1, a).T @ (skews(v) @ W).reshape(-1, a)  # [i, j] = Σ_c ω_i · (v_c × ω_j)
        return self._mimic(G * self._lower_float)

    def _check_batch(self, qs: np.ndarray) -> np.ndarray:
        qs = np.asarray(qs, dtype=float)
        if qs.ndim < 1 or qs.shape[-1] != self.m:
            raise ValueError(f"expected joint configurations of shape (..., {self.m}), "
                             f"got shape {qs.shape}")
        return qs

    def _points(self, qs: np.ndarray, ids: list[int]) -> np.ndarray:
        qs = self._check_batch(qs)
        model, data = self._model, self._data
        flat = qs.reshape(-1, self.m)
        out = np.empty((flat.shape[0], len(ids), 3))
        for b, q in enumerate(flat):
            pin.forwardKinematics(model, data, self._full_configuration(q))
            for i, fid in enumerate(ids):
                out[b, i] = _frame_placement(model, data, fid).translation
        if not self._palm_is_root:
            out = out @ self._R_H0.T + self._p_H0
        return out.reshape(qs.shape[:-1] + (len(ids), 3))

    def contact_points(self, qs: np.ndarray) -> np.ndarray:
        """Contact points ``p_HC`` [m] of a batch of configurations.

        qs: shape (..., m).  Returns shape (..., n, 3), palm frame.
        """
        return self._points(qs, self._contact_ids)

    def chain_points(self, qs: np.ndarray) -> np.ndarray:
        """Chain link origins ``p_HR`` [m] of a batch of configurations.

        qs: shape (..., m).  Returns shape (..., k, 3), palm frame, in ``p_HR``'s order.
        """
        return self._points(qs, self._chain_ids)

    def full_configuration(self, q: np.ndarray) -> dict[str, float]:
        """Every URDF joint that ``q`` (shape (m,)) drives, leaders and followers, by name.

        For other URDF tools (e.g. yourdfpy's ``update_cfg``) [rad or m].
        """
        q = self._check_batch(q)
        if q.ndim != 1:
            raise ValueError(f"expected one configuration of shape ({self.m},), "
                             f"got shape {q.shape}")
        theta = self._act_mult * q[self._act_leader] + self._act_off
        return dict(zip((self._model.names[j] for j in self._act_j), theta.tolist()))

    def neutral(self) -> np.ndarray:
        """Mid-range configuration, shape (m,): the middle of each joint's range; 0 clipped
        to the range when one side is unbounded, 0 when both are."""
        lo, hi = self.lower, self.upper
        bounded = np.isfinite(lo) & np.isfinite(hi)
        mid = 0.5 * (np.where(bounded, lo, 0.0) + np.where(bounded, hi, 0.0))
        return np.clip(mid, lo, hi)

    def __repr__(self) -> str:
        return (f"HandModel({os.path.basename(self.spec.urdf)!r}, palm={self.spec.palm_link!r}, "
                f"fingers={self.finger_names}, m={self.m})")


def _point_segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """|p − c| for c the point of segment a-b closest to p, shapes (3,) [m]."""
    e = b - a
    ee = float(e @ e)
    t = 0.0 if ee <= 0.0 else min(max(float((p - a) @ e) / ee, 0.0), 1.0)
    return float(np.linalg.norm(p - a - t * e))


def _segment_segment_distance(a1, b1, a2, b2) -> float:
    """The distance between segments a1-b1 and a2-b2, shapes (3,) [m]."""
    from .clearance import segment_pair_distances
    return float(segment_pair_distances(a1, b1, a2, b2).d[0])
