"""Reading a hand's URDF for :class:`~kinegrasp_cli.hand.HandModel`: the text, the joints
and their ``<mimic>`` tags (Pinocchio keeps neither), the Pinocchio model, the fingers' links
and chains, and the collision shapes of ``hand.geometry`` (docs/volumes.md).

Every problem raises :class:`~kinegrasp_cli.errors.HandModelError`, one line per problem.
"""

from __future__ import annotations

import contextlib
import difflib
import logging
import os
import sys
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Iterator
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
import pinocchio as pin

from .errors import HandModelError
from .settings import DEFAULT_MODEL_SETTINGS
from .specs import GeometrySpec, HandSpec

if TYPE_CHECKING:
    from .hand import HandModel

_log = logging.getLogger("kinegrasp_cli.hand")

REVOLUTE = frozenset({"JointModelRX", "JointModelRY", "JointModelRZ",
                       "JointModelRevoluteUnaligned"})
CONTINUOUS = frozenset({"JointModelRUBX", "JointModelRUBY", "JointModelRUBZ",
                         "JointModelRevoluteUnboundedUnaligned"})
PRISMATIC = frozenset({"JointModelPX", "JointModelPY", "JointModelPZ",
                        "JointModelPrismaticUnaligned"})
SUPPORTED = REVOLUTE | CONTINUOUS | PRISMATIC


class CollisionShape(NamedTuple):
    """One collision shape of the hand (docs/volumes.md), in its link's frame.

    link: the link's name.  finger: the finger whose chain carries it (-1: the palm).
    kind: "sphere" | "capsule".  a, b: shape (3,) [m], the segment's ends (a sphere: a = b, its
    centre).  radius [m].  source: "urdf", "chains" or "problem".  fingertip: on its finger's
    contact link (it touches the object by design: see docs/volumes.md).
    """

    link: str
    finger: int
    kind: str
    a: np.ndarray
    b: np.ndarray
    radius: float
    source: str
    fingertip: bool


# A fingertip shape may sink this fraction of its radius into the object at the touching
# configuration (so that its clearance row is not degenerate with reach and alignment, which
# put the contact point, on the shape's surface, on the object).
FINGERTIP_ALLOWANCE = DEFAULT_MODEL_SETTINGS.fingertip_allowance



# ------------------------------------------------------------------------------ URDF loading
class _UrdfJoint(NamedTuple):
    name: str
    mimic: tuple[str, float, float] | None  # (leader, multiplier, offset)


@contextlib.contextmanager
def _stderr_to(sink: list[str]) -> Iterator[None]:
    """Collect what C++ code writes on file descriptor 2 (urdfdom's diagnostics) into ``sink``."""
    try:
        fd = sys.stderr.fileno()
    except (AttributeError, OSError, ValueError):
        fd = 2
    try:
        saved = os.dup(fd)
    except OSError:  # no usable stderr: nothing to capture
        yield
        return
    with tempfile.TemporaryFile() as tmp:
        sys.stderr.flush()
        os.dup2(tmp.fileno(), fd)
        try:
            yield
        finally:
            os.dup2(saved, fd)
            os.close(saved)
            tmp.seek(0)
            sink.append(tmp.read().decode("utf-8", errors="replace"))


def _parse_joints(text: str, where: str) -> list[_UrdfJoint]:
    """The URDF's joints in file order with their <mimic> tags (Pinocchio keeps neither)."""
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise HandModelError(f"{where}: hand.urdf: not valid XML ({exc})") from None
    if root.tag != "robot":
        raise HandModelError(f"{where}: hand.urdf: expected a <robot> root element, "
                             f"got <{root.tag}>")
    joints = []
    problems = _joint_problems(root, where)
    if problems:
        raise HandModelError(problems)
    for el in root.findall("joint"):
        mimic = None
        mel = el.find("mimic")
        if mel is not None:
            try:
                mimic = (mel.get("joint", ""), float(mel.get("multiplier", 1.0)),
                         float(mel.get("offset", 0.0)))
            except ValueError:
                raise HandModelError(f"{where}: joint '{el.get('name')}': <mimic> multiplier "
                                     f"and offset must be numbers") from None
        joints.append(_UrdfJoint(el.get("name", ""), mimic))
    return joints


def _joint_problems(root: ET.Element, where: str) -> list[str]:
    """What urdfdom accepts but no kinematics can use: a movable joint's zero <axis> (its
    normalisation divides by zero) and a <limit> whose lower end is above its upper end (which
    the limits' folding below would silently swap)."""
    problems = []
    for el in root.findall("joint"):
        kind, name = el.get("type", ""), el.get("name", "")
        if kind not in ("revolute", "continuous", "prismatic"):
            continue
        axis = el.find("axis")
        text = axis.get("xyz", "1 0 0") if axis is not None else "1 0 0"
        try:
            norm = float(np.linalg.norm([float(v) for v in text.split()]))
        except ValueError:
            continue  # (urdfdom reports what is not a number)
        if not norm > 1e-9:
            problems.append(f"{where}: joint '{name}': expected a nonzero <axis>, got "
                            f"xyz=\"{text}\"")
        limit = el.find("limit")
        if kind != "continuous" and limit is not None:
            try:
                lo, hi = float(limit.get("lower", 0.0)), float(limit.get("upper", 0.0))
            except ValueError:
                continue
            if lo > hi:
                problems.append(f"{where}: joint '{name}': expected <limit> lower <= upper, "
                                f"got lower {lo:g} > upper {hi:g}")
    return problems


def load_urdf(spec: HandSpec) -> tuple[str, str, list[_UrdfJoint], pin.Model]:
    """(where, URDF text, its joints in file order, Pinocchio model without mimic coupling)."""
    where = spec.urdf if spec.urdf_text is None else f"{spec.urdf} (stored URDF text)"
    if spec.urdf_text is not None:
        text = spec.urdf_text
    elif not os.path.isfile(spec.urdf):
        raise HandModelError(f"{where}: hand.urdf: file not found")
    else:
        try:
            with open(spec.urdf, encoding="utf-8") as fh:
                text = fh.read()
        except (OSError, UnicodeDecodeError) as exc:
            raise HandModelError(f"{where}: hand.urdf: cannot read the file ({exc})") from None
    joints = _parse_joints(text, where)
    said: list[str] = []
    try:
        with _stderr_to(said):
            model = pin.buildModelFromXML(text, mimic=False)
    except (RuntimeError, ValueError) as exc:  # Boost.Python's mapping of C++ exceptions
        detail = _first_diagnostic("".join(said)) or str(exc).strip() or type(exc).__name__
        raise HandModelError(f"{where}: hand.urdf: cannot build a kinematic model: "
                             f"{detail}") from None
    if "".join(said).strip():
        _log.debug("%s: URDF parser said: %s", where, "".join(said).strip())
    return where, text, joints, model


def _first_diagnostic(said: str) -> str:
    for line in said.splitlines():
        line = line.strip()
        if line.lower().startswith("error:"):
            line = line[len("error:"):].strip()
        if line and not line.startswith("at line"):
            return line
    return ""


def _did_you_mean(name: str, choices: list[str]) -> str:
    close = difflib.get_close_matches(name, choices, n=1)
    return f"; did you mean '{close[0]}'?" if close else ""


def fmt_vector(v: np.ndarray) -> str:
    v = np.where(np.abs(v) < 1e-12, 0.0, np.asarray(v, dtype=float))
    return "(" + ", ".join(f"{x:.6g}" for x in v) + ")"


def joint_kind(model: pin.Model, jid: int) -> str:
    return model.joints[jid].shortname()



# ------------------------------------------------------------------------------ construction
def finger_frames(model: pin.Model, spec: HandSpec, where: str
             ) -> tuple[int, list[int], np.ndarray, np.ndarray]:
    """Palm frame id, finger link frame ids, p_LC (n, 3) and unit u_L (n, 3), all checked."""
    problems: list[str] = []
    if not spec.fingers:
        raise HandModelError(f"{where}: hand.fingers: expected at least one finger")
    names = [f.name for f in spec.fingers]
    for i, name in enumerate(names):
        if names.index(name) != i:
            problems.append(f"{where}: hand.fingers[{i}].name: duplicate finger '{name}'")
    links = [f.name for f in model.frames if f.type == pin.BODY]

    def body(name: str, key: str) -> int:
        if model.existFrame(name, pin.BODY):
            return model.getFrameId(name, pin.BODY)
        problems.append(f"{where}: {key}: link '{name}' not found{_did_you_mean(name, links)}"
                        f" (available links: {', '.join(links)})")
        return -1

    palm = body(spec.palm_link, "hand.palm_link")
    tips = [body(f.link, f"hand.fingers[{i}].link") for i, f in enumerate(spec.fingers)]
    n = len(spec.fingers)
    p_local, u_local = np.zeros((n, 3)), np.zeros((n, 3))
    for i, f in enumerate(spec.fingers):
        key = f"{where}: hand.fingers[{i}]"
        p = np.asarray(f.contact_point, dtype=float)
        u = np.asarray(f.contact_normal, dtype=float)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            problems.append(f"{key}.contact_point: expected 3 finite numbers [m], "
                            f"got {f.contact_point!r}")
        elif u.shape != (3,) or not np.all(np.isfinite(u)):
            problems.append(f"{key}.contact_normal: expected 3 finite numbers, "
                            f"got {f.contact_normal!r}")
        elif np.linalg.norm(u) < 1e-12:
            problems.append(f"{key}.contact_normal: the pad normal of finger '{f.name}' has "
                            f"zero length, got {f.contact_normal!r}")
        else:
            p_local[i], u_local[i] = p, u / np.linalg.norm(u)
            # (two contacts at one point of one link push against each other inside one
            # friction cone: no equilibrium but zero forces, every restart "infeasible")
            same = [j for j in range(i) if spec.fingers[j].link == f.link
                    and np.array_equal(p_local[j], p)]
            if same:
                problems.append(f"{key}.contact_point: expected a contact of its own, got "
                                f"link {f.link} and point {fmt_vector(p)}, the contact of "
                                f"hand.fingers[{same[0]}] ('{spec.fingers[same[0]].name}')")
    if problems:
        raise HandModelError(problems)
    return palm, tips, p_local, u_local


def finger_chains(model: pin.Model, spec: HandSpec, palm: int, tips: list[int], where: str
            ) -> tuple[list[list[int]], list[list[int]]]:
    """Per finger: the link frames below its first movable joint after the palm, and the
    movable Pinocchio joints from the palm to its link (both ordered palm -> tip)."""
    palm_joint = model.frames[palm].parentJoint
    problems: list[str] = []
    chain_frames, chain_joints = [], []
    for i, (f, fid) in enumerate(zip(spec.fingers, tips)):
        key = f"{where}: hand.fingers[{i}].link"
        path, cur = [], fid
        while cur not in (palm, 0):  # frame 0 (universe) is the root of the frame tree
            path.append(cur)
            cur = model.frames[cur].parentFrame
        if cur != palm:
            problems.append(f"{key}: link '{f.link}' is not below the palm link "
                            f"'{spec.palm_link}' in the URDF tree")
            continue
        path.reverse()
        jids = [model.frames[x].parentJoint for x in path if model.frames[x].type == pin.JOINT]
        if not jids:
            problems.append(f"{key}: link '{f.link}' is rigidly attached to the palm link "
                            f"'{spec.palm_link}' (no movable joint between them)")
            continue
        for jid in jids:
            if joint_kind(model, jid) not in SUPPORTED:
                problems.append(f"{key}: joint '{model.names[jid]}' on the chain to '{f.link}' "
                                f"is a {joint_kind(model, jid)[10:]} joint; only revolute, "
                                f"continuous and prismatic joints are supported")
        chain_joints.append(jids)
        chain_frames.append([x for x in path if model.frames[x].type == pin.BODY
                             and model.frames[x].parentJoint != palm_joint])
    if problems:
        raise HandModelError(problems)
    return chain_frames, chain_joints


def _rpy(rpy) -> np.ndarray:
    r, p, y = rpy
    return pin.rpy.rpyToMatrix(float(r), float(p), float(y))


def _urdf_collisions(text: str, links: list[str], where: str
                     ) -> tuple[dict[str, list[tuple[str, np.ndarray, np.ndarray, float]]],
                                dict[str, str]]:
    """Per link, its <collision> shapes as (kind, a, b, radius) in the link frame (sphere ->
    sphere; cylinder and capsule -> the capsule along the axis with the same radius, which
    contains the cylinder), and per link the first unsupported geometry (box, mesh)."""
    root = ET.fromstring(text)
    want = set(links)
    shapes: dict[str, list] = {x: [] for x in links}
    unsupported: dict[str, str] = {}
    for el in root.iter("link"):
        name = el.get("name")
        if name not in want:
            continue
        for col in el.findall("collision"):
            org = col.find("origin")
            xyz = np.zeros(3)
            R = np.eye(3)
            if org is not None:
                xyz = np.array([float(v) for v in (org.get("xyz") or "0 0 0").split()])
                R = _rpy([float(v) for v in (org.get("rpy") or "0 0 0").split()])
            geom = col.find("geometry")
            if geom is None or not len(geom):
                continue
            g = geom[0]
            if g.tag == "sphere":
                shapes[name].append(("sphere", xyz, xyz.copy(), float(g.get("radius"))))
            elif g.tag in ("cylinder", "capsule"):
                h = 0.5 * float(g.get("length")) * R[:, 2]
                shapes[name].append(("capsule", xyz - h, xyz + h, float(g.get("radius"))))
            else:
                unsupported.setdefault(name, g.tag)
    return shapes, unsupported


def geometry_shapes(hand: HandModel, geo: GeometrySpec, links: list[str],
                    owner: dict[str, int], chain_offsets: list[list[np.ndarray]] | None,
                    where: str, carried: dict | None = None) -> list[CollisionShape]:
    """The shapes of ``geo`` (docs/volumes.md), read from the hand's public attributes.
    links: the palm and chain links in order; owner: link -> its finger (-1: the palm);
    chain_offsets: per finger, per chain link but the last, the next link's origin in its
    frame [m] (needed with ``geo.chains``); carried: every other link, as
    ``HandModel._carried_links`` gives them, whose shapes go to their carrier link."""
    problems = []
    carried = carried or {}
    override = dict(geo.links)
    known = list(owner) + list(carried)
    for link in override:
        if link not in owner and link not in carried:
            problems.append(f"{where}: hand.geometry.links.{link}: link '{link}' is not a link "
                            f"of the hand{_did_you_mean(link, known)} (links: "
                            f"{', '.join(known)})")
    per_link: dict[str, list[tuple]] = {x: [] for x in known}
    if geo.urdf:
        found, unsupported = _urdf_collisions(hand.urdf_text, known, where)
        for link, tag in unsupported.items():
            if link not in override:
                problems.append(f"{where}: hand.geometry: link '{link}': its <collision> is a "
                                f"{tag}, which kinegrasp cannot use (spheres, cylinders and "
                                f"capsules only); give the link's shapes in "
                                f"hand.geometry.links.{link}")
        for link, items in found.items():
            per_link[link] += [(*it, "urdf") for it in items]
    if geo.chains is not None:
        r = float(geo.chains)
        for c, chain in enumerate(hand.chain_links):
            for i, link in enumerate(chain):
                if i + 1 < len(chain):
                    b = chain_offsets[c][i]
                elif hand.contact_radius[c] > 0:  # to the contact sphere's centre (none there)
                    b = hand.contact_points_local[c]
                    if not b.any():
                        continue
                else:  # behind the contact point: its tip sphere touches there along u_L
                    b = hand.contact_points_local[c] - r * hand.contact_normals_local[c]
                per_link[link].append(("capsule", np.zeros(3), b, r, "chains"))
        for link, b in _branch_offsets(carried):  # the unused fingers' links
            per_link[link].append(("capsule", np.zeros(3), b, r, "chains"))
    for link, items in override.items():
        if link in per_link:
            per_link[link] = [(sh.kind, np.array(sh.a, dtype=float), np.array(sh.b, dtype=float),
                               float(sh.radius), "problem") for sh in items]
    if problems:
        raise HandModelError(problems)
    for c, link in enumerate(hand.finger_links):  # a contact sphere is its link's shape
        p, rho = hand.contact_points_local[c], hand.contact_radius[c]
        if rho > 0 and not any(np.array_equal(a, p) and np.array_equal(b, p) and r == rho
                               for _, a, b, r, _ in per_link[link]):
            per_link[link].append(("sphere", p.copy(), p.copy(), float(rho), "contact_sphere"))
    for link, (host, R, p, _, _) in carried.items():  # onto the link that carries them
        per_link[host] += [(kind, R @ a + p, R @ b + p, r, f"{src}, link {link}")
                           for kind, a, b, r, src in per_link.pop(link)]
    tips = {x: c for c, x in enumerate(hand.finger_links)}
    shapes = []
    for link in dict.fromkeys(links):
        for kind, a, b, r, src in per_link.get(link, []):
            kind = "sphere" if np.array_equal(a, b) else "capsule"
            shapes.append(CollisionShape(link, owner[link], kind, np.asarray(a, dtype=float),
                                         np.asarray(b, dtype=float), float(r), src,
                                         tips.get(link) == owner[link]))
    # a contact point inside its own link's shape: the link would have to enter the object
    for c, link in enumerate(hand.finger_links):
        p = hand.contact_points_local[c]
        if hand.contact_radius[c] > 0:  # (it touches on its sphere, which is a shape)
            continue
        for sh in shapes:
            if sh.link != link:
                continue
            e = sh.b - sh.a
            t = 0.0 if not e.any() else float(np.clip((p - sh.a) @ e / (e @ e), 0.0, 1.0))
            depth = sh.radius - float(np.linalg.norm(p - sh.a - t * e))
            if depth > FINGERTIP_ALLOWANCE * sh.radius:
                problems.append(f"{where}: hand.fingers[{c}].contact_point: {depth * 1e3:.3g} mm "
                                f"inside the {sh.kind} (radius {sh.radius * 1e3:.3g} mm, "
                                f"{sh.source}) of its link '{link}': the link would have to "
                                f"enter the object; put the contact point on the shape's "
                                f"surface")
    if problems:
        raise HandModelError(problems)
    return shapes


def carried_links(model: pin.Model, data: pin.Data, palm: str, owner: dict[str, int]
                  ) -> dict[str, tuple]:
    """The links that neither are the palm nor lie on a finger chain (unused fingers, links
    fixed to a chain link, links above the palm): each is carried rigidly by its nearest
    ancestor in ``owner`` (the palm when it has none), since every joint between them is
    held at neutral.  data: after ``framesForwardKinematics`` at the neutral configuration.
    Per link: (host, R, p, below, parent) with x_host = R x_link + p; below: it hangs from
    the palm on a branch of its own (an unused finger's link); parent: its parent link."""
    out = {}
    for fid, fr in enumerate(model.frames):
        if fr.type != pin.BODY or fr.name in owner:
            continue
        host, parent, up = None, None, fr.parentFrame
        while up != 0 and host is None:
            if model.frames[up].type == pin.BODY:
                parent = parent or model.frames[up].name
                if model.frames[up].name in owner:
                    host = model.frames[up].name
            up = model.frames[up].parentFrame
        X = data.oMf[model.getFrameId(host or palm, pin.BODY)].inverse() * data.oMf[fid]
        out[fr.name] = (host or palm, X.rotation.copy(), X.translation.copy(), host == palm,
                        parent)
    return out


def _branch_offsets(carried: dict) -> list[tuple[str, np.ndarray]]:
    """For ``geometry: {chains: r}`` on the unused fingers: each link below the palm on a
    branch of its own, with each child link's origin in its frame [m] (a capsule between)."""
    out = []
    for link, (_, R, p, below, _) in carried.items():
        if below:
            out += [(link, R.T @ (pc - p)) for _, _, pc, _, parent in carried.values()
                    if parent == link]
    return out


class MimicResolver:
    """``resolve(name) -> (leader, multiplier, offset)`` with ``q_name = mult · q_leader + off``,
    following chains of <mimic> tags; a joint that mimics nothing is its own leader."""

    def __init__(self, joints: list[_UrdfJoint], model: pin.Model, where: str):
        self.file_order = {j.name: i for i, j in enumerate(joints)}
        self._of = {j.name: j.mimic for j in joints if j.mimic is not None}
        self._joint_names = [n for n in model.names[1:]]
        self._where = where

    def __call__(self, name: str) -> tuple[str, float, float]:
        mult, off, cur, seen = 1.0, 0.0, name, {name}
        while cur in self._of:
            lead, k, o = self._of[cur]
            if lead in seen:
                raise HandModelError(f"{self._where}: joint '{name}': <mimic> tags form a "
                                     f"cycle through '{lead}'")
            if lead not in self._joint_names:
                raise HandModelError(f"{self._where}: joint '{cur}': <mimic> follows unknown "
                                     f"joint '{lead}'{_did_you_mean(lead, self._joint_names)}")
            # q_name = mult (k q_lead + o) + off
            mult, off, cur = mult * k, mult * o + off, lead
            seen.add(cur)
        return cur, mult, off
