"""HandModel: FK against yourdfpy, every Jacobian against finite differences, batch = loop, the
geometry of the two shipped hands, mimic coupling, and one test per HandModelError message."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yourdfpy

from kinegrasp_cli.errors import HandModelError
from kinegrasp_cli.hand import HandKinematics, HandModel
from kinegrasp_cli.specs import FingerSpec, HandSpec

ROOT = Path(__file__).resolve().parents[1]
HANDS = ROOT / "hands"
SHARED_HANDS = ROOT.parent / "shared" / "hands"
PLANAR_URDF = HANDS / "planar_2f.urdf"
SAH_URDF = HANDS / "sah_3f.urdf"
DEG = np.pi / 180.0
STEP = 1e-6


def planar_spec(**kw) -> HandSpec:
    fingers = (FingerSpec("right", "right_distal", (0.0, 0.01, 0.0), (0.0, 1.0, 0.0)),
               FingerSpec("left", "left_distal", (0.0, 0.01, 0.0), (0.0, 1.0, 0.0)))
    args = {"urdf": str(PLANAR_URDF), "palm_link": "palm", "fingers": fingers, "stiffness": 0.01}
    args.update(kw)
    return HandSpec(**args)


def sah_spec(**kw) -> HandSpec:
    fingers = tuple(FingerSpec(f, f"{f}_distal", (0.0295, 0.0, 0.0), (1.0, 0.0, 0.0))
                    for f in ("thumb", "index", "middle"))
    args = {"urdf": str(SAH_URDF), "palm_link": "palm", "fingers": fingers, "stiffness": 0.1}
    args.update(kw)
    return HandSpec(**args)


# Third-party hands (../shared/hands/README.md): file, palm link, fingertip links.
THIRD_PARTY = {
    "allegro_right": ("allegro_hand/allegro_hand_right_kin.urdf", "base_link",
                      ("link_3.0_tip", "link_7.0_tip", "link_11.0_tip", "link_15.0_tip")),
    "allegro_left": ("allegro_hand/allegro_hand_left_kin.urdf", "base_link",
                     ("link_3.0_tip", "link_7.0_tip", "link_11.0_tip", "link_15.0_tip")),
    "shadow": ("shadow_hand/shadow_hand_right_kin.urdf", "palm",
               ("fftip", "mftip", "rftip", "lftip", "thtip")),
    # the URDF root is 'world'; with the forearm as palm the two wrist joints are on every chain
    "shadow_forearm": ("shadow_hand/shadow_hand_right_kin.urdf", "forearm",
                       ("fftip", "thtip")),
    "barrett": ("barrett_hand/bhand_model_kin.urdf", "base_link",
                ("finger_1_dist_link", "finger_2_dist_link", "finger_3_dist_link")),
    "dclaw": ("dclaw_gripper/dclaw_gripper_kin.urdf", "base_link",
              ("link_f1_head", "link_f2_head", "link_f3_head")),
    "leap": ("leap_hand/leap_hand_right_kin.urdf", "palm_lower",
             ("index_tip_head", "middle_tip_head", "ring_tip_head", "thumb_tip_head")),
}


def third_party_spec(key: str) -> HandSpec:
    path, palm, tips = THIRD_PARTY[key]
    full = SHARED_HANDS / path
    if not full.is_file():
        pytest.skip(f"third-party hand {full} not available")
    fingers = tuple(FingerSpec(t, t, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0)) for t in tips)
    return HandSpec(urdf=str(full), palm_link=palm, fingers=fingers, stiffness=0.1)


# A test hand for the mimic map: the follower 'a_follower' comes before its leader 'b_leader' in
# Pinocchio's (name-sorted) joint order, which Pinocchio's own mimic support refuses; it follows
# with multiplier 2 and offset 0.1, and its limits are narrower than its leader's.  'c_follower'
# follows the leader too (-1, -0.05); MIMIC_CHAIN_URDF has it follow 'a_follower' instead
# (-0.5, 0), the same motion through a chain of mimics (which yourdfpy does not support).
# 'd_wheel' is continuous, 'e_slider' prismatic.
MIMIC_URDF = """<?xml version="1.0"?>
<robot name="mimic_test">
  <link name="palm"/>
  <link name="la"/><link name="lb"/><link name="lc"/><link name="ld"/><link name="le"/>
  <joint name="b_leader" type="revolute">
    <parent link="palm"/><child link="lb"/>
    <origin xyz="-0.05 0.01 0" rpy="0.1 0.2 0.3"/><axis xyz="0 0 1"/>
    <limit lower="-1.0" upper="1.0" effort="1" velocity="1"/>
  </joint>
  <joint name="a_follower" type="revolute">
    <parent link="palm"/><child link="la"/>
    <origin xyz="0.05 0 0.01" rpy="0 0.3 0"/><axis xyz="0 1 0"/>
    <limit lower="-0.5" upper="1.5" effort="1" velocity="1"/>
    <mimic joint="b_leader" multiplier="2" offset="0.1"/>
  </joint>
  <joint name="c_follower" type="revolute">
    <parent link="la"/><child link="lc"/>
    <origin xyz="0 0.04 0" rpy="0 0 0.2"/><axis xyz="1 0 0"/>
    <limit lower="-3" upper="3" effort="1" velocity="1"/>
    <mimic joint="b_leader" multiplier="-1" offset="-0.05"/>
  </joint>
  <joint name="d_wheel" type="continuous">
    <parent link="lc"/><child link="ld"/>
    <origin xyz="0 0.03 0.01" rpy="0.4 0 0"/><axis xyz="0 0.6 0.8"/>
  </joint>
  <joint name="e_slider" type="prismatic">
    <parent link="ld"/><child link="le"/>
    <origin xyz="0.01 0.02 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-0.01" upper="0.02" effort="1" velocity="1"/>
  </joint>
</robot>
"""


MIMIC_CHAIN_URDF = MIMIC_URDF.replace('<mimic joint="b_leader" multiplier="-1" offset="-0.05"/>',
                                      '<mimic joint="a_follower" multiplier="-0.5" offset="0"/>')
assert MIMIC_CHAIN_URDF != MIMIC_URDF


def mimic_spec(text: str = MIMIC_URDF) -> HandSpec:
    fingers = (FingerSpec("a", "le", (0.01, 0.02, 0.003), (0.0, 0.0, 1.0)),
               FingerSpec("b", "lb", (0.02, 0.0, 0.0), (1.0, 0.0, 0.0)))
    return HandSpec(urdf="mimic_test.urdf", palm_link="palm", fingers=fingers, stiffness=1.0,
                    urdf_text=text)


SHIPPED = {"planar_2f": (planar_spec, True), "sah_3f": (sah_spec, False),
           "mimic_test": (mimic_spec, False)}
ALL_HANDS = list(SHIPPED) + list(THIRD_PARTY)


_MODELS: dict[str, HandModel] = {}


def hand(key: str) -> HandModel:
    if key not in _MODELS:
        if key in SHIPPED:
            make, planar = SHIPPED[key]
            _MODELS[key] = HandModel(make(), planar=planar)
        else:
            _MODELS[key] = HandModel(third_party_spec(key))
    return _MODELS[key]


def random_configurations(h: HandModel, count: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    lo = np.where(np.isfinite(h.lower), h.lower, -np.pi)
    hi = np.where(np.isfinite(h.upper), h.upper, np.pi)
    return rng.uniform(lo, hi, size=(count, h.m))


def load_yourdfpy(h: HandModel) -> yourdfpy.URDF:
    if h.spec.urdf_text is not None:
        import io
        return yourdfpy.URDF.load(io.StringIO(h.spec.urdf_text), load_meshes=False,
                                  build_scene_graph=True)
    return yourdfpy.URDF.load(h.spec.urdf, load_meshes=False, build_scene_graph=True)


# ---------------------------------------------------------------------------- FK vs yourdfpy
@pytest.mark.parametrize("key", ALL_HANDS)
def test_fk_matches_yourdfpy(key):
    h = hand(key)
    urdf = load_yourdfpy(h)
    palm = h.spec.palm_link
    chain = [name for links in h.chain_links for name in links]
    for q in random_configurations(h, 20, seed=1):
        # yourdfpy computes the mimic followers itself from their leaders
        urdf.update_cfg(dict(zip(h.joint_names, q)))
        kin = h.kinematics(q)
        for c, link in enumerate(h.finger_links):
            X_HL = urdf.get_transform(frame_to=link, frame_from=palm)
            p = X_HL[:3, :3] @ h.contact_points_local[c] + X_HL[:3, 3]
            np.testing.assert_allclose(kin.p_HC[c], p, rtol=0, atol=1e-9)
            np.testing.assert_allclose(kin.R_HL[c], X_HL[:3, :3], rtol=0, atol=1e-9)
            np.testing.assert_allclose(kin.u_HC[c], X_HL[:3, :3] @ h.contact_normals_local[c],
                                       rtol=0, atol=1e-9)
        for r, link in enumerate(chain):
            X_HR = urdf.get_transform(frame_to=link, frame_from=palm)
            np.testing.assert_allclose(kin.p_HR[r], X_HR[:3, 3], rtol=0, atol=1e-9)


@pytest.mark.parametrize("key", ALL_HANDS)
def test_joint_order_and_limits_match_yourdfpy(key):
    """Independent joints come in URDF file order (yourdfpy's actuated order), limits as written."""
    h = hand(key)
    urdf = load_yourdfpy(h)
    actuated = [n for n in urdf.actuated_joint_names if n in h.joint_names]
    assert list(h.joint_names) == actuated
    for i, name in enumerate(h.joint_names):
        j = urdf.joint_map[name]
        if j.type == "continuous":
            assert h.lower[i] == -np.inf and h.upper[i] == np.inf
        elif not any(f[1] == i for f in h.mimic):
            assert h.lower[i] == pytest.approx(j.limit.lower)
            assert h.upper[i] == pytest.approx(j.limit.upper)
        assert h.prismatic[i] == (j.type == "prismatic"), name


# ---------------------------------------------------------------------------- Jacobians vs FD
def _fd(h: HandModel, q: np.ndarray, fn) -> np.ndarray:
    """Central differences of fn(kinematics) along every joint; the joint axis goes last."""
    cols = []
    for j in range(h.m):
        e = np.zeros(h.m)
        e[j] = STEP
        cols.append((fn(h.kinematics(q + e)) - fn(h.kinematics(q - e))) / (2 * STEP))
    return np.stack(cols, axis=-1)


def _assert_close(a, b, scale):
    """rtol 1e-6, and atol 1e-8 of the natural unit: observed FD errors are ~1e-10."""
    np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-8 * scale)


JACOBIAN_HANDS = ["planar_2f", "sah_3f", "mimic_test", "allegro_right", "shadow", "shadow_forearm",
                  "barrett", "dclaw", "leap"]


@pytest.mark.parametrize("key", JACOBIAN_HANDS)
def test_jacobians_match_finite_differences(key):
    h = hand(key)
    for q in random_configurations(h, 3, seed=2):
        kin = h.kinematics(q)
        L = float(np.abs(kin.p_HR).max())  # hand size [m]
        _assert_close(kin.J_HC, _fd(h, q, lambda k: k.p_HC), L)
        _assert_close(kin.J_HR, _fd(h, q, lambda k: k.p_HR), L)
        # pad normal: d u / dq_j = Jw[:, :, j] × u
        du = np.cross(np.moveaxis(kin.Jw_HL, -1, 1), kin.u_HC[:, None, :])  # (n, m, 3)
        _assert_close(np.moveaxis(du, 1, -1), _fd(h, q, lambda k: k.u_HC), 1.0)
        # link orientation: dR/dq_j R^T = skew(Jw[:, :, j])
        dR = _fd(h, q, lambda k: k.R_HL)  # (n, 3, 3, m)
        S = np.einsum("nikj,nlk->njil", dR, kin.R_HL)  # (n, m, 3, 3)
        w = np.stack([S[..., 2, 1], S[..., 0, 2], S[..., 1, 0]], axis=-1)  # (n, m, 3)
        _assert_close(np.moveaxis(w, 1, -1), kin.Jw_HL, 1.0)


@pytest.mark.parametrize("key", JACOBIAN_HANDS)
def test_contact_hessians_match_finite_differences(key):
    h = hand(key)
    for q in random_configurations(h, 2, seed=3):
        kin = h.kinematics(q)
        H = h.contact_hessians(kin)
        assert H.shape == (h.n_fingers, 3, h.m, h.m)
        L = float(np.abs(kin.p_HR).max())  # hand size [m]
        _assert_close(H, _fd(h, q, lambda k: k.J_HC), L)
        np.testing.assert_allclose(H, H.swapaxes(2, 3), atol=1e-12 * L)
        Hw = h.contact_angular_hessians(kin)
        _assert_close(Hw, _fd(h, q, lambda k: k.Jw_HL), 1.0)


@pytest.mark.parametrize("key", ["planar_2f", "sah_3f", "mimic_test", "shadow"])
def test_contracted_hessians_equal_the_contracted_tensors(key):
    """contact_(angular_)hessians_dot(kin, v) = Σ_c Σ_x v[c, x] H[c, x], H never formed."""
    h = hand(key)
    v = np.random.default_rng(5).normal(size=(h.n_fingers, 3))
    for q in random_configurations(h, 2, seed=6):
        kin = h.kinematics(q)
        for dot, full in ((h.contact_hessians_dot, h.contact_hessians),
                          (h.contact_angular_hessians_dot, h.contact_angular_hessians)):
            expected = np.einsum("cx,cxab->ab", v, full(kin))
            np.testing.assert_allclose(dot(kin, v), expected, rtol=0,
                                       atol=1e-14 * max(1.0, float(np.abs(expected).max())))


@pytest.mark.parametrize("key", ["planar_2f", "sah_3f", "mimic_test", "shadow"])
def test_kinematics_without_chains_equal_the_full_call(key):
    """Also: Pinocchio's frame Jacobians (few frames) equal those built from data.J (many)."""
    h = hand(key)
    q = random_configurations(h, 1, seed=7)[0]
    full, contacts = h.kinematics(q), h.kinematics(q, chains=False)
    assert contacts.p_HR.shape == (0, 3) and contacts.J_HR.shape == (0, 3, h.m)
    for name in ("p_HC", "R_HL", "u_HC", "J_HC", "Jw_HL", "Jj_HC", "Jwj_HL"):
        np.testing.assert_allclose(getattr(contacts, name), getattr(full, name), rtol=0, atol=1e-15)


@pytest.mark.parametrize("key", ["planar_2f", "sah_3f", "mimic_test", "shadow"])
def test_kinematics_without_jacobians_place_every_point_as_the_full_call(key):
    h = hand(key)
    q = random_configurations(h, 1, seed=8)[0]
    full, bare = h.kinematics(q), h.kinematics(q, jacobians=False)
    for name in ("p_HC", "R_HL", "u_HC", "p_HR"):
        np.testing.assert_array_equal(getattr(bare, name), getattr(full, name))
    assert all(getattr(bare, name) is None
               for name in ("J_HC", "Jw_HL", "J_HR", "Jj_HC", "Jwj_HL"))


# ---------------------------------------------------------------------------- batch = loop
@pytest.mark.parametrize("key", ["planar_2f", "sah_3f", "mimic_test", "shadow"])
def test_batch_equals_loop(key):
    h = hand(key)
    qs = random_configurations(h, 12, seed=4).reshape(3, 4, h.m)
    P = h.contact_points(qs)
    R = h.chain_points(qs)
    assert P.shape == (3, 4, h.n_fingers, 3)
    assert R.shape == (3, 4, h.k, 3)
    for idx in np.ndindex(3, 4):
        kin = h.kinematics(qs[idx])
        np.testing.assert_allclose(P[idx], kin.p_HC, rtol=0, atol=1e-14)
        np.testing.assert_allclose(R[idx], kin.p_HR, rtol=0, atol=1e-14)
    np.testing.assert_allclose(h.contact_points(qs[0, 0]), h.kinematics(qs[0, 0]).p_HC, atol=1e-14)


def test_batch_rejects_wrong_shape():
    h = hand("sah_3f")
    with pytest.raises(ValueError, match=r"\(\.\.\., 10\).*\(5, 9\)"):
        h.contact_points(np.zeros((5, 9)))
    with pytest.raises(ValueError, match=r"shape \(\)"):
        h.chain_points(np.float64(0.0))


def test_kinematics_results_are_independent_arrays():
    """Two calls (q^t, q^g) must not share buffers: the optimizer keeps both."""
    h = hand("sah_3f")
    q1, q2 = random_configurations(h, 2, seed=5)
    k1 = h.kinematics(q1)
    saved = [np.copy(a) for a in k1]
    h.kinematics(q2)
    for a, b in zip(k1, saved):
        np.testing.assert_array_equal(a, b)
    assert isinstance(k1, HandKinematics)


def test_remembered_kinematics_are_the_computed_ones():
    """kinematics_at: the same numbers as kinematics; a result is reused only for the same q
    and chains, and only when it has the Jacobians a request asks for."""
    h = hand("sah_3f")
    q1, q2, q3 = random_configurations(h, 3, seed=6)

    def same(a, b):
        for x, y in zip(a, b):
            if x is None or y is None:
                assert x is None and y is None
            else:
                np.testing.assert_array_equal(x, y)

    bare = h.kinematics_at(q1, jacobians=False)
    assert bare.J_HC is None
    full = h.kinematics_at(q1)  # Jacobians asked for: computed, not the bare result
    same(full, h.kinematics(q1))
    assert h.kinematics_at(q1) is full and h.kinematics_at(q1, jacobians=False) is full
    assert h.kinematics_at(q1.copy()) is full  # the same configuration, another array
    contacts = h.kinematics_at(q1, chains=False)
    assert contacts is not full and contacts.p_HR.shape == (0, 3)
    same(contacts, h.kinematics(q1, chains=False))
    # the last HandModel.RECENT requests are remembered: q1 (chains) is forgotten after two more
    h.kinematics_at(q2)
    k3 = h.kinematics_at(q3)
    assert h.kinematics_at(q1) is not full
    same(h.kinematics_at(q1), full)
    same(k3, h.kinematics(q3))


def test_neutral_is_mid_range():
    h = hand("sah_3f")
    np.testing.assert_allclose(h.neutral(), 0.5 * (h.lower + h.upper))
    hm = hand("mimic_test")
    assert hm.neutral()[hm.joint_names.index("d_wheel")] == 0.0
    assert np.all(hm.neutral() >= hm.lower) and np.all(hm.neutral() <= hm.upper)


def test_urdf_text_gives_the_same_model():
    spec = sah_spec()
    h_text = HandModel(sah_spec(urdf="stored.urdf", urdf_text=SAH_URDF.read_text()))
    h_file = HandModel(spec)
    q = random_configurations(h_file, 1, seed=6)[0]
    for a, b in zip(h_text.kinematics(q), h_file.kinematics(q)):
        np.testing.assert_array_equal(a, b)
    assert h_file.urdf_text == SAH_URDF.read_text()


# ---------------------------------------------------------------------------- planar_2f geometry
def test_planar_2f_layout():
    h = hand("planar_2f")
    assert h.joint_names == ("right_proximal_joint", "right_distal_joint",
                             "left_proximal_joint", "left_distal_joint")
    assert h.m == 4 and h.n_fingers == 2
    np.testing.assert_allclose(h.lower, [0, -np.pi / 2, 0, -np.pi / 2])
    np.testing.assert_allclose(h.upper, [np.pi / 2, np.pi / 4, np.pi / 2, np.pi / 4])
    assert [list(f) for f in h.finger_joints] == [[0, 1], [2, 3]]
    assert h.chain_links == (("right_proximal", "right_distal"), ("left_proximal", "left_distal"))
    np.testing.assert_array_equal(h.chain_finger, [0, 0, 1, 1])
    kin = h.kinematics(np.zeros(4))
    np.testing.assert_allclose(kin.p_HC, [[0.01, 0.02, 0], [-0.01, 0.02, 0]], atol=1e-15)
    np.testing.assert_allclose(kin.p_HR, [[0.01, 0, 0], [0.01, 0.01, 0],
                                          [-0.01, 0, 0], [-0.01, 0.01, 0]], atol=1e-15)
    np.testing.assert_allclose(kin.u_HC, [[0, 1, 0], [0, 1, 0]], atol=1e-15)


@pytest.mark.parametrize("joint", [0, 1])
def test_planar_2f_positive_angles_curl_toward_the_centre(joint):
    h = hand("planar_2f")
    for angle in (10 * DEG, 45 * DEG):
        q = np.zeros(4)
        q[joint] = q[joint + 2] = angle
        p = h.kinematics(q).p_HC
        assert p[0, 0] < 0.01 and p[1, 0] > -0.01  # both tips moved toward x = 0
        np.testing.assert_allclose(p[0], p[1] * [-1, 1, 1], atol=1e-15)  # mirror images
        assert np.all(p[:, 2] == 0.0)


# ---------------------------------------------------------------------------- SAH geometry
def _sah_q(base=0.0, abd=0.0, prox=0.0, mid=4 * DEG, finger_prox=None, finger_mid=None):
    fp = prox if finger_prox is None else finger_prox
    fm = mid if finger_mid is None else finger_mid
    return np.array([base, abd, prox, mid, abd, fp, fm, abd, fp, fm])


def test_sah_layout_and_mimic():
    h = hand("sah_3f")
    assert h.m == 10
    assert h.joint_names == (
        "thumb_base_joint", "thumb_abd_joint", "thumb_prox_joint", "thumb_mid_joint",
        "index_abd_joint", "index_prox_joint", "index_mid_joint",
        "middle_abd_joint", "middle_prox_joint", "middle_mid_joint")
    assert h.mimic == (("thumb_dist_joint", 3, 1.0, 0.0), ("index_dist_joint", 6, 1.0, 0.0),
                       ("middle_dist_joint", 9, 1.0, 0.0))
    np.testing.assert_allclose(h.lower, np.array([0, -15, -4, 4, -15, -4, 4, -15, -4, 4]) * DEG)
    np.testing.assert_allclose(h.upper, np.array([90, 15, 75, 75, 15, 75, 75, 15, 75, 75]) * DEG)
    assert [list(f) for f in h.finger_joints] == [[0, 1, 2, 3], [4, 5, 6], [7, 8, 9]]
    assert h.chain_links[0] == ("thumb_base", "thumb_abduction", "thumb_proximal",
                                "thumb_middle", "thumb_distal")
    assert h.chain_links[1] == ("index_abduction", "index_proximal", "index_middle",
                                "index_distal")


def test_sah_distal_joint_follows_middle_joint():
    """The distal link turns by q_mid relative to the middle link (URDF <mimic>, q3 = q4)."""
    h = hand("sah_3f")
    urdf = load_yourdfpy(h)
    q = random_configurations(h, 1, seed=7)[0]
    urdf.update_cfg(dict(zip(h.joint_names, q)))
    kin = h.kinematics(q)
    for c, f in enumerate(("thumb", "index", "middle")):
        mid = q[h.joint_names.index(f"{f}_mid_joint")]
        X = urdf.get_transform(frame_to=f"{f}_distal", frame_from=f"{f}_middle")
        Rz = np.array([[np.cos(mid), -np.sin(mid), 0], [np.sin(mid), np.cos(mid), 0], [0, 0, 1]])
        np.testing.assert_allclose(X[:3, :3], Rz, atol=1e-12)
        np.testing.assert_allclose(X[:3, 3], [0.03, 0, 0], atol=1e-15)
        # same from our model: contact link orientation = middle link rotated by q_mid
        X_Hm = urdf.get_transform(frame_to=f"{f}_middle", frame_from="palm")
        np.testing.assert_allclose(kin.R_HL[c], X_Hm[:3, :3] @ Rz, atol=1e-12)


def test_sah_straight_fingers_point_along_palm_z():
    kin = hand("sah_3f").kinematics(np.zeros(10))
    # middle finger: base (-0.0043, 0, 0.14543), length 0.0678 + 0.030 + 0.0295 along +z
    np.testing.assert_allclose(kin.p_HC[2], [-0.0043, 0, 0.14543 + 0.1273], atol=1e-12)
    np.testing.assert_allclose(kin.u_HC[2], [0, 0, 1], atol=1e-12)
    # thumb at q0 = 0: base (-0.009, 0.114, 0.097), straight along (0, 0.57358, 0.81915)
    d = np.array([0.0, 0.57358, 0.81915])
    np.testing.assert_allclose(kin.p_HC[0], [-0.009, 0.114, 0.097] + 0.1273 * d / np.linalg.norm(d),
                               atol=1e-6)


@pytest.mark.parametrize("finger", [1, 2])
def test_sah_fingers_flex_toward_the_palm_side(finger):
    """Flexing index/middle moves their tips to palm +x, the side the opposed thumb sits on."""
    h = hand("sah_3f")
    thumb_abduction = h.chain_points(_sah_q(base=90 * DEG))[1]  # opposed thumb's first joint
    assert h.chain_links[0][1] == "thumb_abduction" and thumb_abduction[0] > 0.05
    x_prev, dist_prev = None, None
    for angle in (4 * DEG, 12 * DEG, 20 * DEG, 30 * DEG):  # tip direction up to 90°
        p = h.kinematics(_sah_q(base=90 * DEG, finger_prox=angle, finger_mid=angle))
        tip = p.p_HC[finger]
        dist = np.linalg.norm(tip - thumb_abduction)
        if x_prev is not None:
            assert tip[0] > x_prev  # toward palm +x
            assert dist < dist_prev  # toward the opposed thumb
        x_prev, dist_prev = tip[0], dist
    # the flexed pad faces palm +x
    assert p.u_HC[finger][0] > 0.5


def test_sah_thumb_base_rotation_brings_the_thumb_into_opposition():
    h = hand("sah_3f")
    flex = {"prox": 30 * DEG, "mid": 30 * DEG, "finger_prox": 30 * DEG, "finger_mid": 30 * DEG}
    tips0 = h.kinematics(_sah_q(base=0.0, **flex))
    tips90 = h.kinematics(_sah_q(base=90 * DEG, **flex))
    # the thumb tip swings from the back of the hand plane (x < 0) to the palm side (x > 0)
    assert tips0.p_HC[0, 0] < 0.0 < tips90.p_HC[0, 0]
    # and ends up close to the index/middle fingertips, its pad facing theirs
    for f in (1, 2):
        d0 = np.linalg.norm(tips0.p_HC[0] - tips0.p_HC[f])
        d90 = np.linalg.norm(tips90.p_HC[0] - tips90.p_HC[f])
        assert d90 < 0.5 * d0
        assert tips90.u_HC[0] @ tips90.u_HC[f] < -0.5
    # the motion is monotone in q0
    xs = [h.kinematics(_sah_q(base=b * DEG, **flex)).p_HC[0, 0] for b in range(0, 91, 15)]
    assert np.all(np.diff(xs) > 0)
    # and flexing the opposed thumb moves its tip toward the fingers (palm -x)
    bent = h.kinematics(_sah_q(base=90 * DEG, prox=60 * DEG, mid=60 * DEG,
                               finger_prox=30 * DEG, finger_mid=30 * DEG))
    assert bent.p_HC[0, 0] < tips90.p_HC[0, 0]


# ---------------------------------------------------------------------------- mimic map
def test_mimic_follower_before_leader_chain_and_limits():
    h = hand("mimic_test")
    # file order; followers replaced by their leader
    assert h.joint_names == ("b_leader", "d_wheel", "e_slider")
    assert h.mimic == (("a_follower", 0, 2.0, 0.1), ("c_follower", 0, -1.0, -0.05))
    # a_follower = 2 b + 0.1 in [-0.5, 1.5] => b in [-0.3, 0.7]; c = -b - 0.05 in [-3, 3]
    np.testing.assert_allclose(h.lower, [-0.3, -np.inf, -0.01])
    np.testing.assert_allclose(h.upper, [0.7, np.inf, 0.02])
    assert [list(f) for f in h.finger_joints] == [[0, 1, 2], [0]]
    q = np.array([0.2, 2.5, 0.01])
    cfg = h.full_configuration(q)
    assert cfg["a_follower"] == pytest.approx(0.5)
    assert cfg["c_follower"] == pytest.approx(-0.25)
    assert cfg["d_wheel"] == pytest.approx(2.5)


def test_mimic_of_a_mimic_is_resolved_to_the_leader():
    h = hand("mimic_test")
    hc = HandModel(mimic_spec(MIMIC_CHAIN_URDF))
    assert hc.joint_names == h.joint_names and hc.mimic == h.mimic
    np.testing.assert_array_equal(hc.lower, h.lower)
    for q in random_configurations(h, 5, seed=8):
        for a, b in zip(hc.kinematics(q), h.kinematics(q)):
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-15)


# ---------------------------------------------------------------------------- error messages
def _error(spec: HandSpec, planar: bool = False) -> str:
    with pytest.raises(HandModelError) as info:
        HandModel(spec, planar=planar)
    return str(info.value)


def test_error_unknown_palm_link():
    msg = _error(planar_spec(palm_link="plam"))
    assert "hand.palm_link" in msg and "'plam' not found" in msg and "did you mean 'palm'" in msg


def test_error_unknown_finger_link_lists_available_links():
    fingers = sah_spec().fingers
    bad = (fingers[0], FingerSpec("index", "index_distl", (0.0295, 0, 0)), fingers[2])
    msg = _error(sah_spec(fingers=bad))
    assert "hand.fingers[1].link" in msg and "'index_distl' not found" in msg
    assert "did you mean 'index_distal'" in msg
    assert "available links:" in msg and "thumb_middle" in msg and "palm" in msg


def test_error_finger_not_below_palm():
    msg = _error(planar_spec(palm_link="right_proximal"))
    assert "hand.fingers[1].link" in msg and "'left_distal' is not below the palm link" in msg
    assert "'right_proximal'" in msg


def test_error_finger_rigidly_attached_to_palm():
    text = PLANAR_URDF.read_text().replace("</robot>", """
  <link name="camera"/>
  <joint name="camera_mount" type="fixed">
    <parent link="palm"/><child link="camera"/><origin xyz="0 0 0.01"/>
  </joint>
</robot>""")
    fingers = (planar_spec().fingers[0], FingerSpec("cam", "camera", (0, 0, 0)))
    msg = _error(planar_spec(urdf="camera.urdf", urdf_text=text, fingers=fingers))
    assert "hand.fingers[1].link" in msg
    assert "'camera' is rigidly attached to the palm link 'palm'" in msg


def test_error_missing_urdf_file(tmp_path):
    missing = tmp_path / "nope.urdf"
    msg = _error(planar_spec(urdf=str(missing)))
    assert str(missing) in msg and "file not found" in msg


def test_error_unparsable_urdf_text():
    msg = _error(planar_spec(urdf="broken.urdf", urdf_text="<robot name='x'><link name="))
    assert "broken.urdf" in msg and "not valid XML" in msg


def test_error_urdf_that_is_not_a_model():
    text = PLANAR_URDF.read_text().replace('<parent link="palm"/>', '<parent link="hand"/>', 1)
    msg = _error(planar_spec(urdf="bad.urdf", urdf_text=text))
    assert "bad.urdf" in msg and "cannot build a kinematic model" in msg


def test_error_zero_contact_normal():
    fingers = (planar_spec().fingers[0], FingerSpec("left", "left_distal", (0, 0.01, 0), (0, 0, 0)))
    msg = _error(planar_spec(fingers=fingers))
    assert "hand.fingers[1].contact_normal" in msg and "'left'" in msg and "zero length" in msg


def test_error_planar_hand_with_non_z_axis():
    text = PLANAR_URDF.read_text()
    i = text.index('<joint name="left_distal_joint"')
    text = text[:i] + text[i:].replace('<axis xyz="0 0 -1"/>', '<axis xyz="1 0 0"/>', 1)
    msg = _error(planar_spec(urdf="tilted.urdf", urdf_text=text), planar=True)
    assert "'left_distal_joint'" in msg and "not ±z" in msg
    HandModel(planar_spec(urdf="tilted.urdf", urdf_text=text), planar=False)  # fine in 3D


def test_error_planar_hand_with_contact_point_off_the_plane():
    fingers = (FingerSpec("right", "right_distal", (0, 0.01, 0.002), (0, 1, 0)),
               planar_spec().fingers[1])
    msg = _error(planar_spec(fingers=fingers), planar=True)
    assert "hand.fingers[0].contact_point" in msg and "'right'" in msg and "z = 0" in msg


def test_error_sah_is_not_planar():
    msg = _error(sah_spec(), planar=True)
    assert "'thumb_base_joint'" not in msg  # it does turn about palm z
    assert "'index_abd_joint'" in msg and "not ±z" in msg


def test_error_unsupported_joint_type_on_chain():
    text = PLANAR_URDF.read_text().replace(
        '<joint name="left_distal_joint" type="revolute">',
        '<joint name="left_distal_joint" type="floating">', 1)
    msg = _error(planar_spec(urdf="floating.urdf", urdf_text=text))
    assert "'left_distal_joint'" in msg and "FreeFlyer" in msg and "only revolute" in msg


def test_error_mimic_of_unknown_joint():
    text = MIMIC_URDF.replace('<mimic joint="b_leader"', '<mimic joint="b_leadr"', 1)
    spec = mimic_spec()
    msg = _error(HandSpec(urdf=spec.urdf, palm_link="palm", fingers=spec.fingers,
                          stiffness=1.0, urdf_text=text))
    assert "'a_follower'" in msg and "unknown joint 'b_leadr'" in msg
    assert "did you mean 'b_leader'" in msg


def test_error_duplicate_finger_names():
    f = planar_spec().fingers
    msg = _error(planar_spec(fingers=(f[0], FingerSpec("right", "left_distal", (0, 0.01, 0)))))
    assert "hand.fingers[1].name" in msg and "duplicate finger 'right'" in msg


# ------------------------------------------------------------------ shapes on unused links
ALLEGRO_URDF = Path(__file__).resolve().parents[2] / "shared" / "hands" / "allegro_hand" / \
    "allegro_hand_right_kin.urdf"


@pytest.mark.skipif(not ALLEGRO_URDF.exists(), reason="../shared/hands not available")
def test_an_unused_fingers_shapes_ride_on_the_palm_where_yourdfpy_puts_its_links():
    # three fingertips: the ring finger (link_8.0 .. link_11.0_tip) is on no chain, its joints
    # at neutral; `chains` gives it capsules between its links' origins, and a shape the
    # problem puts on one of its links is carried by the palm
    from kinegrasp_cli.specs import GeometrySpec, ShapeSpec

    fingers = tuple(FingerSpec(n, link, (0.0, 0.0, 0.0), (0.0, 0.0, 1.0), 0.012)
                    for n, link in (("index", "link_3.0_tip"), ("middle", "link_7.0_tip"),
                                    ("thumb", "link_15.0_tip")))
    ball = ShapeSpec("sphere", (0.01, 0.0, 0.02), (0.01, 0.0, 0.02), 0.005)
    geo = GeometrySpec(chains=0.01, links=(("link_9.0", (ball,)),))
    h = HandModel(HandSpec(urdf=str(ALLEGRO_URDF), palm_link="base_link", fingers=fingers,
                           stiffness=0.3, geometry=geo))
    urdf = load_yourdfpy(h)
    urdf.update_cfg({name: 0.0 for name in urdf.actuated_joint_names})

    def origin(link, local=(0.0, 0.0, 0.0)):
        X = urdf.get_transform(frame_to=link, frame_from="base_link")
        return X[:3, :3] @ np.asarray(local) + X[:3, 3]

    ring = [sh for sh in h.shapes if "link link_" in sh.source]
    assert ring and all(sh.link == "base_link" and sh.finger == -1 for sh in ring)
    by_link = {sh.source.split("link ")[-1]: sh for sh in ring}
    for link, child in (("link_8.0", "link_9.0"), ("link_10.0", "link_11.0"),
                        ("link_11.0", "link_11.0_tip")):
        np.testing.assert_allclose(by_link[link].a, origin(link), atol=1e-12)
        np.testing.assert_allclose(by_link[link].b, origin(child), atol=1e-12)
    # link_9.0's own shapes are the problem's: its capsule replaced by the ball
    np.testing.assert_allclose(by_link["link_9.0"].a, origin("link_9.0", ball.a), atol=1e-12)
    assert by_link["link_9.0"].kind == "sphere" and by_link["link_9.0"].source.startswith("problem")
    # riding on the palm: they do not move with the used fingers' joints
    q = random_configurations(h, 1, seed=3)[0]
    P0, J = h.shape_points(h.neutral())
    P1 = h.shape_points(q, jacobians=False)[0]
    s = len(h.shapes)
    rows = [i + e * s for i, sh in enumerate(h.shapes) if "link link_" in sh.source
            for e in (0, 1)]
    np.testing.assert_allclose(P0[rows], P1[rows], atol=1e-12)
    assert not J[rows].any()
    np.testing.assert_allclose(P0[rows[0]], ring[0].a, atol=1e-12)  # (the palm is the root)
