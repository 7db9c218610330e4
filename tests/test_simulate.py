"""kinegrasp simulate: the MuJoCo physics replay, through simulate_results and the CLI.

Every assertion is a property (a grasp with margin settles on its equilibrium, the controls
fail, the step does not matter), never a trajectory.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

pytest.importorskip("mujoco")

from helpers import SHARED_HANDS, allegro_sphere, example1, example2, planar_problem_data  # noqa: E402

from kinegrasp_cli.cli import app, stored_problem  # noqa: E402
from kinegrasp_cli.jobs import solve_problem  # noqa: E402
from kinegrasp_cli.simulate import (  # noqa: E402
    ReplayParams,
    ReplaySettings,
    simulate_results,
)
from kinegrasp_cli.specs import OutputSpec  # noqa: E402
from kinegrasp_cli.store import read_results, read_simulation  # noqa: E402

runner = CliRunner()


def solved(spec, path: Path):
    """Solve ``spec`` into ``path``; the results file read back and its stored problem."""
    spec = dataclasses.replace(spec, output=OutputSpec(path=str(path)))
    solve_problem(spec)
    res = read_results(path)
    assert res.n_solutions > 0
    return res, stored_problem(res)


@pytest.fixture(scope="module")
def ex1(tmp_path_factory):
    return solved(example1(tau_lower=0.006, restarts=2), tmp_path_factory.mktemp("ex1") / "r.h5")


@pytest.fixture(scope="module")
def ex2(tmp_path_factory):
    # Example 2 at μ = 0.45 (configs/example2.yaml); its grasps use up to μ at some contact,
    # so the replay is given twice that friction to leave them a margin.
    return solved(example2(friction=0.45, restarts=2), tmp_path_factory.mktemp("ex2") / "r.h5")


# Example 2's grasps turn 7-15° under a push along the ellipsoid's short axis, about the
# 15° threshold, so whether one is held is not asserted here (the Allegro test does); the
# controls fail at any push.
MARGIN = ReplayParams(push=0.25, friction_scale=2.0)


def test_a_grasp_with_margin_settles_on_its_stored_equilibrium(ex2):
    res, spec = ex2
    (g,) = simulate_results(res, spec, grasps=1, params=MARGIN).grasps
    assert g.stable and g.contacts == 3
    assert g.force_error < 0.01
    assert g.joint_error < 1e-3  # [rad]
    assert g.drift_translation < 1e-3 and g.drift_rotation < 1e-3


@pytest.mark.parametrize("params", [
    dataclasses.replace(MARGIN, command="touch"),
    dataclasses.replace(MARGIN, command="mirrored"),
    dataclasses.replace(MARGIN, friction_scale=0.25),
], ids=["q_touch-commanded", "q_ref-mirrored", "friction-over-4"])
def test_the_controls_are_not_held(ex2, params):
    res, spec = ex2
    (g,) = simulate_results(res, spec, grasps=1, params=params).grasps
    assert not g.held


def test_halving_the_time_step_changes_the_settled_forces_by_less_than_0_1_percent(ex2):
    res, spec = ex2
    short = ReplaySettings(push_ramp=1.0, push_hold=1.0)  # the forces are measured before
    a = simulate_results(res, spec, grasps=1, params=MARGIN, settings=short).grasps[0]
    b = simulate_results(res, spec, grasps=1, params=MARGIN,
                         settings=dataclasses.replace(short, dt_scale=0.5)).grasps[0]
    scale = np.max(np.linalg.norm(a.contact_forces, axis=1))
    assert np.max(np.linalg.norm(a.contact_forces - b.contact_forces, axis=1)) < 1e-3 * scale


@pytest.mark.skipif(not (SHARED_HANDS / "allegro_hand").exists(),
                    reason="third-party hands not available")
def test_the_allegro_hand_with_margin_reproduces_its_forces_and_holds(tmp_path):
    res, spec = solved(allegro_sphere(restarts=2), tmp_path / "allegro.h5")
    (g,) = simulate_results(res, spec, grasps=1,
                            params=ReplayParams(friction_scale=2.0)).grasps
    assert g.force_error < 0.01 and g.joint_error < 1e-3
    assert g.held


def test_a_planar_replay_measures_every_direction(ex1):
    res, spec = ex1
    sim = simulate_results(res, spec, grasps=1, params=ReplayParams(gravity=True))
    assert sim.push_directions == ("+x", "-x", "+y", "-y", "+rz", "-rz")
    assert sim.gravity_directions == ("+x", "-x", "+y", "-y")
    cols = sim.arrays()
    assert cols["push_translation"].shape == (1, 6) and cols["gravity_rotation"].shape == (1, 4)
    assert cols["held"].dtype == bool
    # the settled state, for show --simulated: configuration and object pose
    m = np.asarray(res.solutions["q_grasp"]).shape[1]
    assert cols["q_settled"].shape == (1, m) and cols["object_pose"].shape == (1, 4, 4)
    assert np.isclose(np.linalg.norm(cols["object_pose"][0, :3, 3]) / spec.object.size,
                      cols["drift_translation"][0])
    assert np.isclose(np.max(np.abs(cols["q_settled"][0] - res.solutions["q_grasp"][0])),
                      cols["joint_error"][0])


# --------------------------------------------------------------------------------------------
# The hand's collision shapes (hand.geometry) in the scene


def with_geometry(spec, **geometry):
    from kinegrasp_cli.specs import GeometrySpec

    return dataclasses.replace(spec, hand=dataclasses.replace(
        spec.hand, geometry=GeometrySpec(**geometry)))


@pytest.mark.parametrize("which, count", [("ex1", 4), ("ex2", 13)])
def test_the_scene_has_the_hand_shapes_on_their_links(which, count, request):
    """Each shape is a geom of its radius on its link's body, its ends where HandModel's FK
    puts them at q^t; pairs: every fingertip with the object, every shape with the object,
    every pair of shapes that can meet.  The shipped URDFs' capsules: planar_2f one per
    phalanx; the SAH three per finger and four on the palm."""
    import mujoco

    from kinegrasp_cli.simulate_scene import ReplayProblem, compile_scene, scene_xml

    res, spec = request.getfixturevalue(which)
    sol = res.solutions
    X, q = np.asarray(sol["palm_pose"][0]), np.asarray(sol["q_touch"][0])
    plain = ReplayProblem(spec, ReplaySettings())
    assert "shape" not in scene_xml(plain, X, q, sol["contact_normals"][0])
    P = ReplayProblem(with_geometry(spec, urdf=True), ReplaySettings())
    shapes = P.hand.shapes
    assert len(shapes) == count and len(P.shape_pairs) > 0
    m = compile_scene(scene_xml(P, X, q, sol["contact_normals"][0]), "the test")
    d = mujoco.MjData(m)
    for name, value in P.hand.full_configuration(q).items():
        d.qpos[m.jnt_qposadr[m.joint(name).id]] = value
    mujoco.mj_forward(m, d)
    ends = P.hand.shape_points(q, jacobians=False)[0] @ X[:3, :3].T + X[:3, 3]
    for i, sh in enumerate(shapes):
        names = [f"shape{i}"] + ([f"shape{i}_object"] if sh.fingertip else [])
        for name in names:
            g = m.geom(name).id
            assert m.geom_size[g, 0] == pytest.approx(sh.radius, rel=1e-12)
            half = m.geom_size[g, 1] if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE else 0
            axis = d.geom_xmat[g].reshape(3, 3)[:, 2]
            got = np.array([d.geom_xpos[g] - half * axis, d.geom_xpos[g] + half * axis])
            want = np.array([ends[i], ends[len(shapes) + i]])
            if np.linalg.norm(got[0] - want[0]) > np.linalg.norm(got[0] - want[1]):
                got = got[::-1]  # (MuJoCo's capsule axis may point either way)
            np.testing.assert_allclose(got, want, atol=1e-9)
    assert m.npair == P.model.n + len(shapes) + len(P.shape_pairs)


def _palm_capsule(res, spec, through: bool):
    """The problem with one palm capsule (radius 3 mm): through the object's centre, or at
    the palm origin, clear of the object."""
    from kinegrasp_cli.specs import ShapeSpec

    X = np.asarray(res.solutions["palm_pose"][0])
    centre_H = X[:3, :3].T @ -X[:3, 3]  # the object's centre in the palm frame
    L = spec.object.size
    assert np.linalg.norm(centre_H) > 2 * L  # the palm origin is far from the object
    c = centre_H if through else np.zeros(3)
    e = np.array([0.0, 0.0, 0.005])
    shape = ShapeSpec("capsule", tuple(c - e), tuple(c + e), 0.003)
    return with_geometry(spec, links=(("palm", (shape,)),))


def test_a_capsule_through_the_object_is_not_held(ex2):
    res, spec = ex2
    (free,) = simulate_results(res, spec, grasps=1, params=MARGIN).grasps
    assert free.link_penetration == 0 and free.link_force == 0
    (clear,) = simulate_results(res, _palm_capsule(res, spec, through=False), grasps=1,
                                params=MARGIN).grasps
    assert clear.link_penetration == 0 and clear.link_force == 0
    assert clear.held == free.held
    # (the same settle, to the constraint solver's tolerance: an inactive pair changes nothing)
    scale = np.max(np.linalg.norm(free.contact_forces, axis=1))
    np.testing.assert_allclose(clear.contact_forces, free.contact_forces, atol=1e-4 * scale)
    sim = simulate_results(res, _palm_capsule(res, spec, through=True), grasps=1,
                           params=MARGIN)
    (through,) = sim.grasps
    assert through.link_penetration > 0.05  # [L]: the capsule sits deep inside
    assert not through.held
    assert sim.params["hand_shapes"] == 1 and "link_penetration" in sim.arrays()


def test_cli_simulate_reports_the_shapes(ex1, tmp_path):
    """A file whose stored problem has hand.geometry (here Example 1's line-model grasps
    with planar_2f's capsules, written through the public store): the table has the shapes'
    columns, the group their penetration, and these grasps' distal capsules start inside the
    ellipse (docs/volumes.md finds the same with another method)."""
    from kinegrasp_cli.config import dump_problem
    from kinegrasp_cli.store import write_results

    res, spec = ex1
    shaped = with_geometry(spec, urdf=True)
    path = tmp_path / "shapes.h5"
    write_results(path, problem_yaml=dump_problem(shaped), urdf_text=res.urdf_text,
                  joint_names=res.joint_names, finger_links=res.finger_links,
                  contact_points_local=res.contact_points_local,
                  contact_normals_local=res.contact_normals_local, solutions=res.solutions,
                  restarts=res.restarts, status_names=res.status_names,
                  seed_entropy=res.seed_entropy, command="test")
    result = invoke("simulate", path, "--grasps", "1")
    assert result.exit_code == 0, result.output
    assert "link pen [L]" in result.output and "link f [N]" in result.output
    cols, attrs = read_simulation(path)
    assert attrs["hand_shapes"] == 4
    assert cols["link_penetration"][0] > 1e-3 and not cols["held"][0]
    assert "link pen" not in invoke("simulate", res.path, "--grasps", "1", "-o",
                                    tmp_path / "plain.h5").output


def test_a_fingertip_shape_may_press_in_by_the_spring_deflection(ex2):
    """The thumb's distal capsule ends where its contact point is (as chains capsules do);
    at q^g it is inside the object by the contact spring's deflection, as the model intends:
    the replay does not count that as a link contact."""
    from kinegrasp_cli.specs import ShapeSpec

    res, spec = ex2
    sol = res.solutions
    r = 0.004
    capsule = ShapeSpec("capsule", (0.012, 0.0, 0.0), (0.0295 - r, 0.0, 0.0), r)
    shaped = with_geometry(spec, links=(("thumb_distal", (capsule,)),))
    c = spec.hand.fingers.index(next(f for f in spec.hand.fingers if f.name == "thumb"))
    m = np.asarray(sol["contact_normals"][0][c])
    sink = float(m @ (sol["fingertip_points_grasp"][0][c] - sol["contact_points"][0][c]))
    assert sink > 1e-5  # [m]: the capsule at full radius would be inside by this much
    (free,) = simulate_results(res, spec, grasps=1, params=MARGIN).grasps
    (g,) = simulate_results(res, shaped, grasps=1, params=MARGIN).grasps
    fn = float(np.mean(np.sum(free.contact_forces * sol["contact_normals"][0], axis=1)))
    assert g.link_penetration == 0 and g.link_force <= 0.01 * fn
    assert g.held == free.held


# --------------------------------------------------------------------------------------------
# CLI


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


def assert_bad_input(result, fragment: str) -> None:
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and fragment in lines[0], lines


def test_cli_simulate_writes_the_group_into_another_file(ex1, tmp_path):
    res, _ = ex1
    out = tmp_path / "sim.h5"
    result = invoke("simulate", res.path, "--grasps", "2", "-o", out)
    assert result.exit_code == 0, result.output
    assert "held" in result.output and "force err" in result.output
    assert read_simulation(res.path) is None  # the source is left as it was
    cols, attrs = read_simulation(out)
    assert list(cols["rank"]) == [0, 1]
    assert attrs["push"] == 0.5 and attrs["friction_scale"] == 1.0
    assert attrs["rolling_tips"]  # (the default; --fastened-tips: the small fixed tip)
    fastened = tmp_path / "fastened.h5"
    assert invoke("simulate", res.path, "--grasps", "1", "--fastened-tips",
                  "-o", fastened).exit_code == 0
    assert not read_simulation(fastened)[1]["rolling_tips"]
    assert invoke("check", out).exit_code == 0
    assert invoke("show", out, "-o", tmp_path / "fig.png").exit_code == 0


def test_cli_simulate_in_place_keeps_the_file_checkable(ex1, tmp_path):
    res, _ = ex1
    copy = tmp_path / "copy.h5"
    copy.write_bytes(Path(res.path).read_bytes())
    result = invoke("simulate", copy, "--grasps", "1", "--push", "0.3")
    assert result.exit_code == 0, result.output
    cols, attrs = read_simulation(copy)
    assert attrs["push"] == 0.3 and cols["held"].shape == (1,)
    assert read_results(copy).n_solutions == res.n_solutions
    assert invoke("check", copy).exit_code == 0


def test_cli_simulate_bad_input_is_one_line(tmp_path):
    assert_bad_input(invoke("simulate", tmp_path / "missing.h5"), "no such file")


def test_cli_simulate_bad_options_are_one_line_each(ex1, tmp_path):
    res, _ = ex1
    assert_bad_input(invoke("simulate", res.path, "--friction-scale", "0", "-o",
                            tmp_path / "x.h5"), "--friction-scale")
    assert not (tmp_path / "x.h5").exists()
    assert_bad_input(invoke("simulate", res.path, "--command", "nope", "-o", tmp_path / "x.h5"),
                     "--command")


def test_cli_simulate_without_mujoco_says_how_to_install_it(ex1, monkeypatch, tmp_path):
    import kinegrasp_cli

    res, _ = ex1
    copy = tmp_path / "copy.h5"
    copy.write_bytes(Path(res.path).read_bytes())
    monkeypatch.setitem(sys.modules, "mujoco", None)  # import mujoco -> ImportError
    monkeypatch.delitem(sys.modules, "kinegrasp_cli.simulate", raising=False)
    monkeypatch.delattr(kinegrasp_cli, "simulate", raising=False)
    assert_bad_input(invoke("simulate", copy), "kinegrasp_cli[sim]")
    assert read_simulation(copy) is None


def test_cli_solve_simulate_keep_held_keeps_only_held_grasps(tmp_path):
    data = planar_problem_data()
    data["solver"] = {"restarts": 2}
    problem = tmp_path / "p.yaml"
    problem.write_text(yaml.safe_dump(data))
    out = tmp_path / "r.h5"
    result = invoke("solve", problem, "-o", out, "--workers", "1", "--simulate", "--keep-held")
    assert result.exit_code == 0, result.output
    cols, _ = read_simulation(out)
    res = read_results(out)
    assert res.n_solutions == len(cols["held"]) == int(np.sum(cols["held"]))
    assert invoke("check", out).exit_code == 0


def test_cli_keep_held_needs_simulate(tmp_path):
    problem = tmp_path / "p.yaml"
    problem.write_text(yaml.safe_dump(planar_problem_data()))
    assert_bad_input(invoke("solve", problem, "--keep-held"), "--simulate")


def test_show_marks_held_grasps_in_the_caption(ex1):
    from kinegrasp_cli.plot import caption, scene_from_results

    res, spec = ex1
    s = scene_from_results(res, spec, 0)
    assert "replay" not in caption(s)
    assert "HELD" in caption(s._replace(held=True))
    assert "not held" in caption(s._replace(held=False))


def test_cli_simulate_refuses_a_row_that_does_not_match_its_problem(ex1, tmp_path):
    import h5py

    res, _ = ex1
    copy = tmp_path / "tampered.h5"
    copy.write_bytes(Path(res.path).read_bytes())
    with h5py.File(copy, "r+") as f:  # move the first contact point off the fingertip
        f["solutions/contact_points"][0, 0, 0] += 1e-3
    before = copy.read_bytes()
    assert_bad_input(invoke("simulate", copy), "does not match the stored problem")
    assert copy.read_bytes() == before


def test_cli_simulate_a_file_without_grasps_is_one_line(tmp_path):
    # μ = 0.01: no restart verifies, so the file stores no solution to replay
    spec = example1(tau_lower=0.006, restarts=1)
    spec = dataclasses.replace(spec, contacts=dataclasses.replace(spec.contacts, friction=0.01))
    solve_problem(dataclasses.replace(spec, output=OutputSpec(path=str(tmp_path / "none.h5"))))
    res = read_results(tmp_path / "none.h5")
    assert res.n_solutions == 0
    assert_bad_input(invoke("simulate", res.path, "-o", tmp_path / "sim.h5"), "/solutions")
    assert not (tmp_path / "sim.h5").exists()


@pytest.mark.skipif(not (SHARED_HANDS / "allegro_hand").exists(),
                    reason="third-party hands not available")
def test_a_contact_sphere_replays_as_the_rolling_fingertip_sphere(tmp_path):
    # the replay's tip is the fingertip sphere itself (centre, radius ρ) and settles on the
    # stored forces; the fastened small tip (rolling_tips=False) does too
    from kinegrasp_cli.simulate_scene import ReplayProblem, tip_radii

    res, spec = solved(allegro_sphere(restarts=2, contact_sphere=True, fingers=3),
                       tmp_path / "roll.h5")
    problem = ReplayProblem(spec, ReplaySettings())
    np.testing.assert_allclose(tip_radii(problem), problem.hand.contact_radius)
    fastened = ReplayProblem(spec, ReplaySettings(rolling_tips=False))
    assert np.all(tip_radii(fastened) < problem.hand.contact_radius)
    for settings in (ReplaySettings(), ReplaySettings(rolling_tips=False)):
        (g,) = simulate_results(res, spec, grasps=1, params=ReplayParams(friction_scale=2.0),
                                settings=settings).grasps
        assert g.stable and g.force_error < 0.01, settings
