"""cli.py: one test per validation error message, through ``kinegrasp validate``."""

from __future__ import annotations

import math
import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from kinegrasp_cli import __version__
from kinegrasp_cli.cli import app
from kinegrasp_cli.store import read_results, write_results

from helpers import planar_problem_data

REPO = Path(__file__).resolve().parents[1]
CONFIGS = REPO / "configs"
PLANAR_URDF = REPO / "hands" / "planar_2f.urdf"

runner = CliRunner()


def problem() -> dict:
    """A valid planar problem (Example 1's shape, feasible torque bounds)."""
    data = planar_problem_data(PLANAR_URDF)
    data["solver"] = {"method": "slsqp", "restarts": 4}
    return data


def write_problem(tmp_path: Path, data: dict | str, name: str = "p.yaml") -> Path:
    path = tmp_path / name
    path.write_text(data if isinstance(data, str) else yaml.safe_dump(data, sort_keys=False))
    return path


def invoke(*args: str):
    return runner.invoke(app, [str(a) for a in args])


def assert_bad_input(result, *fragments: str) -> list[str]:
    """Exit 2, every fragment in one ``error:`` line, no traceback; returns the error lines."""
    output = result.output
    assert result.exit_code == 2, output
    assert "Traceback" not in output
    lines = [line for line in output.splitlines() if line.startswith("error: ")]
    assert lines, output
    for fragment in fragments:
        assert any(fragment in line for line in lines), (fragment, output)
    return lines


def edited(edit: Callable[[dict], None]) -> dict:
    data = problem()
    edit(data)
    return data


# -- the valid case --------------------------------------------------------------------------


def test_valid_problem_validates(tmp_path):
    result = invoke("validate", write_problem(tmp_path, problem()))
    assert result.exit_code == 0, result.output
    assert "n_s = 6" in result.output


def test_version():
    result = invoke("--version")
    assert result.exit_code == 0
    assert result.output.strip() == f"kinegrasp {__version__}"


def test_validate_example1():
    result = invoke("validate", CONFIGS / "example1.yaml")
    assert result.exit_code == 0, result.output
    assert "joints (4 independent)" in result.output
    assert "fingers (2)" in result.output
    assert "n_s = 6" in result.output


def test_validate_example2():
    result = invoke("validate", CONFIGS / "example2.yaml")
    assert result.exit_code == 0, result.output
    assert "joints (10 independent)" in result.output
    assert "fingers (3)" in result.output
    for name in ("thumb", "index", "middle"):
        assert name in result.output
    assert "n_v = 42" in result.output and "n_e = 31" in result.output
    assert "n_s = 11" in result.output


def _sphere_tip(d):
    f = d["hand"]["fingers"][0]
    del f["contact_point"]
    f["contact_sphere"] = {"centre": [0, 0.008, 0], "radius": 0.002}


def test_validate_prints_a_contact_sphere(tmp_path):
    result = invoke("validate", write_problem(tmp_path, edited(_sphere_tip)))
    assert result.exit_code == 0, result.output
    assert "contact sphere centre [0, 0.008, 0] m, radius 0.002 m" in result.output


def test_a_contact_sphere_with_both_keys_is_bad_input(tmp_path):
    def both(d):
        _sphere_tip(d)
        d["hand"]["fingers"][0]["contact_point"] = [0, 0.01, 0]
    result = invoke("validate", write_problem(tmp_path, edited(both)))
    assert_bad_input(result, "hand.fingers[0]: expected contact_point", "got both")


# -- one test per message --------------------------------------------------------------------


def test_bad_type(tmp_path):
    path = write_problem(tmp_path, edited(lambda d: d["hand"].update(palm_link=[1, 2])))
    assert_bad_input(invoke("validate", path),
                     "p.yaml: hand.palm_link: expected a link name, got a list of 2 items")


def test_negative_value(tmp_path):
    path = write_problem(tmp_path, edited(lambda d: d["contacts"].update(friction=-0.5)))
    assert_bad_input(invoke("validate", path),
                     "contacts.friction: expected a positive number, got -0.5")


def test_negative_min_separation(tmp_path):
    path = write_problem(tmp_path, edited(lambda d: d["contacts"].update(min_separation=-0.01)))
    r = invoke("validate", path)
    assert_bad_input(r, "contacts.min_separation: expected")


def test_nan_value(tmp_path):
    path = write_problem(tmp_path, edited(lambda d: d["hand"].update(stiffness=math.nan)))
    assert_bad_input(invoke("validate", path),
                     "hand.stiffness: expected a positive number (finite), got nan")


def test_wrong_length(tmp_path):
    path = write_problem(tmp_path, edited(lambda d: d["object"].update(semi_axes=[0.008])))
    assert_bad_input(invoke("validate", path),
                     "object.semi_axes: expected a list of 2 numbers, got a list of 1 item")


def test_wrong_per_joint_length(tmp_path):
    path = write_problem(tmp_path, edited(lambda d: d["hand"].update(stiffness=[0.01] * 3)))
    assert_bad_input(invoke("validate", path),
                     "hand.stiffness: expected 4 values, one per independent joint")


def test_unknown_key_with_did_you_mean(tmp_path):
    data = problem()
    data["contacts"]["frction"] = data["contacts"].pop("friction")
    lines = assert_bad_input(invoke("validate", write_problem(tmp_path, data)),
                             "contacts.frction: unknown key (did you mean 'friction'?); valid "
                             "keys: model, friction, torsional_friction, stiffness")
    assert any("contacts.friction: expected the friction coefficient" in x for x in lines)


def test_unknown_link(tmp_path):
    data = problem()
    data["hand"]["fingers"][1]["link"] = "left_distl"
    assert_bad_input(invoke("validate", write_problem(tmp_path, data)),
                     "hand.fingers[1].link", "'left_distl'", "left_distal")


def test_unknown_palm_link(tmp_path):
    path = write_problem(tmp_path, edited(lambda d: d["hand"].update(palm_link="plam")))
    assert_bad_input(invoke("validate", path), "hand.palm_link", "'plam'")


def test_inverted_torque_limits(tmp_path):
    path = write_problem(tmp_path, edited(
        lambda d: d["hand"].update(torque_limits={"lower": 0.1, "upper": 0.01})))
    assert_bad_input(invoke("validate", path),
                     "hand.torque_limits: expected upper > lower, got lower 0.1 >= upper 0.01")


def test_inverted_torque_limits_per_joint(tmp_path):
    upper = {"right_proximal_joint": 0.1, "right_distal_joint": 0.1,
             "left_proximal_joint": 0.0005, "left_distal_joint": 0.1}
    path = write_problem(tmp_path, edited(
        lambda d: d["hand"].update(torque_limits={"lower": 0.001, "upper": upper})))
    assert_bad_input(invoke("validate", path),
                     "hand.torque_limits: expected upper > lower for joint 'left_proximal_joint'")


def test_missing_file(tmp_path):
    assert_bad_input(invoke("validate", tmp_path / "nope.yaml"),
                     "nope.yaml: expected an existing problem file, got no such file")


def test_missing_urdf(tmp_path):
    path = write_problem(tmp_path, edited(lambda d: d["hand"].update(urdf="../nope.urdf")))
    assert_bad_input(invoke("validate", path),
                     "hand.urdf: expected an existing URDF file, got '../nope.urdf'")


def test_unparsable_urdf(tmp_path):
    urdf = tmp_path / "broken.urdf"
    urdf.write_text("<robot name='x'><link name='palm'></robot")
    path = write_problem(tmp_path, edited(lambda d: d["hand"].update(urdf="broken.urdf")))
    assert_bad_input(invoke("validate", path), "broken.urdf", "hand.urdf")


@pytest.mark.parametrize("old, new, fragment", [
    ('<axis xyz="0 0 1"/>', '<axis xyz="0 0 0"/>',
     "h.urdf: joint 'right_proximal_joint': expected a nonzero <axis>, got xyz=\"0 0 0\""),
    ('lower="0" upper="1.5707963267948966"', 'lower="2" upper="1"',
     "h.urdf: joint 'right_proximal_joint': expected <limit> lower <= upper, got lower 2 > "
     "upper 1"),
    ('<origin xyz="0.01 0 0" rpy="0 0 0"/>', '<origin xyz="1e300 0 0" rpy="0 0 0"/>',
     "hand.urdf: expected a hand within 1e-12 to 1e+12 times the object's size L = 0.008 m, "
     "got one whose points reach inf m from the palm"),
], ids=["zero-axis", "inverted-limit", "overflowing-origin"])
def test_urdf_that_parses_but_no_kinematics_can_use(tmp_path, old, new, fragment):
    """Joints urdfdom accepts: a zero axis, an inverted limit (silently swapped before), an
    origin that overflows (every restart crashed)."""
    text = PLANAR_URDF.read_text()
    assert old in text
    (tmp_path / "h.urdf").write_text(text.replace(old, new, 1))
    path = write_problem(tmp_path, edited(lambda d: d["hand"].update(urdf="h.urdf")))
    assert_bad_input(invoke("validate", path), fragment)
    out = tmp_path / "r.h5"
    assert_bad_input(invoke("solve", path, "-o", out), fragment)
    assert not out.exists()


def test_empty_file(tmp_path):
    path = write_problem(tmp_path, "# nothing here\n")
    assert_bad_input(invoke("validate", path),
                     "p.yaml: expected a problem file (a YAML mapping), got an empty file")


def test_not_a_mapping(tmp_path):
    path = write_problem(tmp_path, "just a string\n")
    assert_bad_input(invoke("validate", path), "expected a problem file (a YAML mapping), got "
                                               "'just a string' (a string)")


def test_unparsable_yaml(tmp_path):
    path = write_problem(tmp_path, "schema: 1\nhand: {urdf: x\nobject: 3\n")
    assert_bad_input(invoke("validate", path), "p.yaml: line ", ", column ",
                     "expected valid YAML")


def test_duplicate_key(tmp_path):
    text = yaml.safe_dump(problem(), sort_keys=False)
    text = text.replace("  model: PCWF\n", "  model: PCWF\n  model: PC\n")
    lines = assert_bad_input(invoke("validate", write_problem(tmp_path, text)),
                             "contacts.model: expected each key once, got a duplicate on line")
    assert len(lines) == 1


def test_unknown_contact_model(tmp_path):
    path = write_problem(tmp_path, edited(lambda d: d["contacts"].update(model="PWCF")))
    assert_bad_input(invoke("validate", path),
                     "contacts.model: expected one of PC, PCWF, SF, got 'PWCF' (a string) "
                     "(did you mean 'PCWF'?)")


def test_unknown_object_type(tmp_path):
    path = write_problem(tmp_path, edited(lambda d: d["object"].update(type="elipse")))
    assert_bad_input(invoke("validate", path),
                     "object.type: expected one of ellipse, ellipsoid, sphere, superquadric, "
                     "cylinder, got 'elipse' (a string) (did you mean 'ellipse'?)")


def test_unknown_method(tmp_path):
    path = write_problem(tmp_path, edited(lambda d: d["solver"].update(method="ipopt")))
    assert_bad_input(invoke("validate", path),
                     "solver.method: expected one of slsqp, trust-constr, got 'ipopt'")


def test_unknown_objective(tmp_path):
    path = write_problem(tmp_path, edited(lambda d: d.update(objective="min_effort")))
    assert_bad_input(invoke("validate", path),
                     "objective: expected one of joint_energy, stiffness_match, robust, got "
                     "'min_effort'")


def test_restarts_below_one(tmp_path):
    path = write_problem(tmp_path, edited(lambda d: d["solver"].update(restarts=0)))
    assert_bad_input(invoke("validate", path),
                     "solver.restarts: expected an integer >= 1, got 0")


def test_wrong_schema_version(tmp_path):
    path = write_problem(tmp_path, edited(lambda d: d.update(schema=2)))
    lines = assert_bad_input(invoke("validate", path), "schema: expected 1 (the only problem "
                                                        "schema this version of kinegrasp "
                                                        "reads), got 2")
    assert len(lines) == 1


def test_missing_schema(tmp_path):
    path = write_problem(tmp_path, edited(lambda d: d.pop("schema")))
    assert_bad_input(invoke("validate", path), "schema: expected a value (required key)")


def test_bool_where_number_expected(tmp_path):
    path = write_problem(tmp_path, edited(lambda d: d["contacts"].update(friction=True)))
    assert_bad_input(invoke("validate", path),
                     "contacts.friction: expected a positive number, got true (a boolean)")


def test_zero_contact_normal(tmp_path):
    path = write_problem(tmp_path, edited(
        lambda d: d["hand"]["fingers"][0].update(contact_normal=[0, 0, 0])))
    assert_bad_input(invoke("validate", path),
                     "hand.fingers[0].contact_normal: expected a non-zero vector")


def test_planar_mismatch(tmp_path):
    path = write_problem(tmp_path, edited(lambda d: d.update(planar=False)))
    assert_bad_input(invoke("validate", path), "planar: expected true for an ellipse")


def test_multiple_errors_reported_together(tmp_path):
    def edit(d):
        d["contacts"]["friction"] = -1
        d["contacts"]["model"] = "XX"
        d["solver"]["restarts"] = 0
        d["hand"]["stiffness"] = "stiff"
        d["bogus"] = 1

    lines = assert_bad_input(invoke("validate", write_problem(tmp_path, edited(edit))),
                             "contacts.friction", "contacts.model", "solver.restarts",
                             "hand.stiffness", "bogus: unknown key")
    assert len(lines) == 5


def test_debug_shows_the_traceback(tmp_path):
    path = write_problem(tmp_path, edited(lambda d: d["solver"].update(restarts=0)))
    result = invoke("--debug", "validate", path)
    assert result.exit_code == 2
    assert "error: " in result.output and "solver.restarts" in result.output
    assert "Traceback" in result.output
    assert "ConfigError" in result.output


# -- the other commands reject bad input with exit 2 -----------------------------------------


@pytest.mark.parametrize("edit, fragment", [
    (lambda d: d["object"].update(semi_axes=[1e150, 1e150]),
     "object: expected a size L between 1e-100 and 1e+100 m, got 1e+150 m"),
    (lambda d: d["contacts"].update(stiffness=[1e300, 1e300]),
     "contacts.stiffness: expected linear contact stiffnesses within 1e-12 to 1e+12 times the "
     "problem's unit τ0/L² [N/m] = 15.6, got 1e+300"),
    (lambda d: d["hand"].update(stiffness=1e-300),
     "hand.stiffness: expected joint stiffnesses within 1e-12 to 1e+12 times the problem's unit "
     "τ0 [N·m/rad] = 0.001, got 1e-300"),
    (lambda d: d["hand"].update(torque_limits={"lower": 0.001, "upper": 1e300}),
     "hand.torque_limits: expected finite upper torque bounds (.inf for none) within 1e-12 to "
     "1e+12 times the problem's unit τ0 [N·m] = 0.001, got 1e+300"),
], ids=["object-size", "contact-stiffness", "joint-stiffness", "upper-bound"])
def test_scales_the_solver_cannot_work_in_are_refused(tmp_path, edit, fragment):
    """Values each valid alone but out of floating-point reach in the solver's natural units
    (every restart divided by zero or overflowed): exit 2 before any solving, no output."""
    path = write_problem(tmp_path, edited(edit))
    assert_bad_input(invoke("validate", path), fragment)
    out = tmp_path / "r.h5"
    assert_bad_input(invoke("solve", path, "-o", out), fragment)
    assert not out.exists()


def test_a_lower_torque_bound_no_contact_can_meet_is_refused(tmp_path):
    """The right finger's contact at its distal link's origin, on the distal joint's axis: no
    contact force turns that joint, so its |τ| ≥ τ^l can never hold.  Refused before solving
    (it used to run every restart to "infeasible"), naming the point and the joint."""
    def on_axis(d):
        d["hand"]["fingers"][0]["contact_point"] = [0, 0, 0]

    path = write_problem(tmp_path, edited(on_axis))
    fragment = ("hand.fingers[0].contact_point: expected a point off the axis of joint "
                "'right_distal_joint', got [0, 0, 0] (link right_distal), on it")
    lines = assert_bad_input(invoke("validate", path), fragment, "lower torque bound 0.001 N·m")
    assert len(lines) == 1  # the left finger and the right proximal joint are fine
    out = tmp_path / "r.h5"
    assert_bad_input(invoke("solve", path, "-o", out), fragment)
    assert not out.exists()


@pytest.mark.parametrize("edit", [
    lambda d: d["hand"]["fingers"][0].update(contact_point=[0.0, 1e-4, 0.0]),  # 0.1 mm off it
    lambda d: d["hand"]["torque_limits"].update(
        lower={"right_proximal_joint": 0.001, "right_distal_joint": 0.0,
               "left_proximal_joint": 0.001, "left_distal_joint": 0.001}),
], ids=["point-off-the-axis", "no-lower-bound-there"])
def test_what_the_idle_joint_refusal_suggests_validates(tmp_path, edit):
    def on_axis(d):
        d["hand"]["fingers"][0]["contact_point"] = [0, 0, 0]
        edit(d)

    result = invoke("validate", write_problem(tmp_path, edited(on_axis)))
    assert result.exit_code == 0, result.output


COAXIAL_URDF = """<robot name="coaxial">
  <link name="palm"/><link name="hub"/><link name="a"/><link name="b"/>
  <joint name="wrist" type="revolute"><parent link="palm"/><child link="hub"/>
    <origin xyz="0 0 0.05"/><axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
  <joint name="a_joint" type="revolute"><parent link="hub"/><child link="a"/>
    <origin xyz="0 0 0.02"/><axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
  <joint name="b_joint" type="revolute"><parent link="hub"/><child link="b"/>
    <origin xyz="0 0 0.04"/><axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
</robot>
"""


def hand_problem(tmp_path: Path, urdf_text: str, fingers: list[tuple[str, str, list]], *,
                 stiffness: float, torque_limits: tuple[float, float], radius: float,
                 springs: float, **extra) -> Path:
    """A spatial problem on a sphere for a URDF given as text (palm link ``palm``); fingers:
    (name, link, pad normal) with contact points at the links' origins."""
    (tmp_path / "hand.urdf").write_text(urdf_text)
    data = {"schema": 1, "name": "custom-hand", "planar": False,
            "hand": {"urdf": "hand.urdf", "palm_link": "palm", "stiffness": stiffness,
                     "torque_limits": dict(zip(("lower", "upper"), torque_limits)),
                     "fingers": [{"name": n, "link": link, "contact_point": [0, 0, 0],
                                  "contact_normal": normal} for n, link, normal in fingers]},
            "object": {"type": "sphere", "radius": radius},
            "contacts": {"model": "PCWF", "friction": 0.5, "stiffness": [springs] * 3}, **extra}
    return write_problem(tmp_path, data)


def test_a_shared_joint_no_contact_can_turn_names_its_bound(tmp_path):
    # a wrist moving both fingers, whose contacts lie on its axis (and each on its own joint's)
    path = hand_problem(tmp_path, COAXIAL_URDF, [(n, n, [1, 0, 0]) for n in ("a", "b")],
                        stiffness=0.1, torque_limits=(0.001, 0.1), radius=0.02, springs=100)
    lines = assert_bad_input(
        invoke("validate", path),
        "hand.torque_limits.lower: expected 0 for joint 'wrist', got 0.001 N·m: every contact it "
        "moves (fingers a, b) lies on its axis",
        "hand.fingers[0].contact_point: expected a point off the axis of joint 'a_joint'",
        "hand.fingers[1].contact_point: expected a point off the axis of joint 'b_joint'")
    assert len(lines) == 3


def test_two_fingers_at_one_point_of_one_link_are_refused(tmp_path):
    # (they could only push against each other inside one cone: every restart "infeasible")
    def same(d):
        d["hand"]["fingers"][1].update(link="right_distal")

    lines = assert_bad_input(invoke("validate", write_problem(tmp_path, edited(same))),
                             "hand.fingers[1].contact_point: expected a contact of its own, got "
                             "link right_distal and point (0, 0.01, 0), the contact of "
                             "hand.fingers[0] ('right')")
    assert len(lines) == 1

    def apart(d):  # two contacts on one link, at different points: a valid problem
        same(d)
        d["hand"]["fingers"][1].update(contact_point=[0.0, 0.005, 0.0])

    result = invoke("validate", write_problem(tmp_path, edited(apart)))
    assert result.exit_code == 0, result.output


@pytest.mark.parametrize("demand, says", [
    # Example 2 with 20 mm finger separation ended its squeezes at 1.0009 on the loosened cone
    # (friction 1): the geometry needs more than 1, not 1
    (1.0009, "least friction any restart's squeezing contacts needed: more than 1 (μ = 0.45; "
             "every squeeze that balanced did so only at the friction 1 it allows)"),
    (0.53, "least friction any restart's squeezing contacts needed: 0.53 (μ = 0.45) — friction "
           "is what is missing"),
])
def test_a_demand_at_the_squeezes_friction_is_reported_as_a_lower_bound(demand, says):
    from helpers import example2

    from kinegrasp_cli.batch import BatchResult
    from kinegrasp_cli.cli import format_solve_summary
    from kinegrasp_cli.jobs import Diagnosis, SolveOutcome
    from kinegrasp_cli.model import build_kinestatic

    model = build_kinestatic(example2(friction=0.45))
    diagnosis = Diagnosis(restarts=3, best_violation=0.2, best_restart=1,
                          worst_groups={"friction": 3}, group_best={"friction": 0.2},
                          least_demand=demand)
    outcome = SolveOutcome(BatchResult([], [], False, 0.0, 1), model, None, diagnosis)
    text = format_solve_summary(outcome)
    assert "no feasible grasp found in 3 restarts." in text
    assert says in text


PARALLEL_URDF = """<robot name="parallel_gripper">
  <link name="palm"/><link name="left_finger"/><link name="right_finger"/>
  <joint name="left_slide" type="prismatic"><parent link="palm"/><child link="left_finger"/>
    <origin xyz="0 0.05 0.05"/><axis xyz="0 -1 0"/><limit lower="0" upper="0.05" effort="50" velocity="0.1"/></joint>
  <joint name="right_slide" type="prismatic"><parent link="palm"/><child link="right_finger"/>
    <origin xyz="0 -0.05 0.05"/><axis xyz="0 1 0"/><limit lower="0" upper="0.05" effort="50" velocity="0.1"/></joint>
</robot>
"""


def test_a_parallel_gripper_slides_in_millimetres_and_newtons(tmp_path):
    # two prismatic fingers on a 30 mm sphere: validate prints their limits in mm (not 0-2.86
    # degrees) with their units, solve labels the joint forces [N], and the restarts whose
    # last SLSQP run ended on a singular LSQ matrix (mode 6) at a verified grasp are no
    # longer reported "infeasible"
    path = hand_problem(tmp_path, PARALLEL_URDF,
                        [("left", "left_finger", [0, -1, 0]), ("right", "right_finger", [0, 1, 0])],
                        stiffness=1000, torque_limits=(0.5, 20), radius=0.03, springs=2000,
                        solver={"restarts": 8})
    result = invoke("validate", path)
    assert result.exit_code == 0, result.output
    rows = [line for line in result.output.splitlines()
            if line.split()[:2] in (["0", "left_slide"], ["1", "right_slide"])]
    assert len(rows) == 2 and all("0.00    50.00" in r and "(prismatic: mm, N/m, N)" in r for r in rows)
    result = invoke("solve", path, "-o", tmp_path / "r.h5", "-q")
    assert result.exit_code == 0, result.output
    stored = read_results(tmp_path / "r.h5")
    restarts, names = stored.restarts, stored.status_names
    feasible = np.asarray(restarts["feasible"], dtype=bool)
    assert feasible.sum() >= 6  # (measured: 8 of 8)
    assert f"{feasible.sum()} verified feasible" in result.output
    assert "min|τ| [N]" in result.output
    # a verified restart is never reported infeasible, whatever its last SLSQP mode
    status = restarts["status"][feasible]
    infeasible = [k for k, name in enumerate(names) if name == "infeasible"]
    assert infeasible
    assert not np.isin(status, infeasible).any()


def test_the_ranked_table_keeps_its_columns_for_a_wider_objective_unit(tmp_path):
    path = write_problem(tmp_path, edited(lambda d: d.update(objective="stiffness_match")))
    result = invoke("solve", path, "-o", tmp_path / "r.h5", "-q")
    assert result.exit_code == 0, result.output
    lines = result.output.splitlines()
    h = next(i for i, line in enumerate(lines) if line.startswith("rank"))
    header, row = lines[h], lines[h + 1]
    label = "objective [N·m/rad]"
    end = header.index(label) + len(label)
    assert row[end - 1] != " " and row[end] == " ", (header, row)  # right-aligned under it


def test_solve_bad_problem(tmp_path):
    path = write_problem(tmp_path, edited(lambda d: d["contacts"].update(friction=-1)))
    assert_bad_input(invoke("solve", path), "contacts.friction")


def test_solve_bad_option(tmp_path):
    result = invoke("solve", write_problem(tmp_path, problem()), "--restarts", "0")
    assert result.exit_code == 2
    assert "Traceback" not in result.output
    assert "--restarts" in result.output


def test_check_not_a_results_file(tmp_path):
    path = tmp_path / "r.h5"
    path.write_text("not hdf5")
    assert_bad_input(invoke("check", path), "r.h5: expected a kinegrasp-results file (HDF5), "
                                            "got a file that is not HDF5")


def test_show_rank_out_of_range(tmp_path):
    spec_yaml = yaml.safe_dump(problem(), sort_keys=False)
    path = tmp_path / "r.h5"
    write_results(
        path, problem_yaml=spec_yaml, urdf_text=PLANAR_URDF.read_text(),
        joint_names=["a", "b", "c", "d"], finger_links=["right_distal", "left_distal"],
        contact_points_local=np.zeros((2, 3)), contact_normals_local=np.zeros((2, 3)),
        solutions={"objective": np.zeros(1), "q_touch": np.zeros((1, 4))},
        restarts={"status": np.zeros(1, int), "message": np.array(["ok"])},
        status_names=["converged"], seed_entropy=1, command="test")
    assert_bad_input(invoke("show", path, "--rank", "3", "-o", tmp_path / "f.png"),
                     "--rank: expected a rank in 0..0 (1 stored solutions), got 3")
    assert_bad_input(invoke("show", path, "-o", tmp_path / "f.txt"),
                     "-o: expected a figure file")


@pytest.fixture(scope="module")
def solved(tmp_path_factory) -> Path:
    """A real results file of the small planar problem (2 restarts, both verified)."""
    tmp = tmp_path_factory.mktemp("solved")
    out = tmp / "r.h5"
    result = invoke("solve", write_problem(tmp, problem()), "--restarts", "2", "--workers", "1",
                    "-o", out)
    assert result.exit_code == 0, result.output
    return out


def corrupted(solved: Path, tmp_path: Path, edit: Callable) -> Path:
    import shutil

    import h5py

    path = tmp_path / "bad.h5"
    shutil.copy(solved, path)
    with h5py.File(path, "a") as f:
        edit(f)
    return path


def _replace(f, name: str, value) -> None:
    del f[name]
    f.create_dataset(name, data=value)


def test_results_file_with_misshapen_solutions(solved, tmp_path):
    """A /solutions dataset of the wrong shape (an IndexError traceback before)."""
    path = corrupted(solved, tmp_path, lambda f: _replace(f, "solutions/q_ref", [[1.0]]))
    for command in (("check", path), ("show", path, "-o", tmp_path / "f.png")):
        assert_bad_input(invoke(*command), "bad.h5: /solutions/q_ref: expected shape (2, 4) "
                                           "(N = 2 solutions, m = 4 joints, n = 2 fingers), "
                                           "got (1, 1)")
    assert not (tmp_path / "f.png").exists()


def test_results_file_with_a_nan_solution(solved, tmp_path):
    """check reports it as failing verification (exit 1); show cannot draw it: bad input
    (matplotlib's ValueError traceback before)."""
    def nan(f):
        f["solutions/q_ref"][0, 0] = np.nan

    path = corrupted(solved, tmp_path, nan)
    result = invoke("check", path)
    assert result.exit_code == 1, result.output
    assert "FAILS" in result.output.splitlines()[1] and "ok" in result.output.splitlines()[2]
    assert_bad_input(invoke("show", path, "-o", tmp_path / "f.png"),
                     "bad.h5: /solutions/q_ref[0]: expected finite values, got NaN")
    assert invoke("show", path, "--rank", "1", "-o", tmp_path / "f.png").exit_code == 0


def test_results_file_with_bad_stored_yaml_is_one_line(solved, tmp_path):
    path = corrupted(solved, tmp_path, lambda f: _replace(f, "problem/yaml", "schema: ["))
    lines = assert_bad_input(invoke("check", path),
                             "bad.h5:/problem/yaml: line 1, column 10: expected valid YAML")
    assert len(lines) == 1 and len(invoke("check", path).output.strip().splitlines()) == 1


def test_sweep_bad_file(tmp_path):
    write_problem(tmp_path, problem(), "base.yaml")
    sweep = tmp_path / "s.yaml"
    sweep.write_text(yaml.safe_dump({"base": "base.yaml", "grid": {"solver.restart": [1, 2]}}))
    assert_bad_input(invoke("sweep", sweep),
                     "grid.solver.restart: unknown sweep key (did you mean 'solver.restarts'?)")


def test_sweep_point_out_of_scale_is_refused_before_anything_is_written(tmp_path):
    write_problem(tmp_path, problem(), "base.yaml")
    sweep = tmp_path / "s.yaml"
    sweep.write_text(yaml.safe_dump({"schema": 1, "base": "base.yaml", "output": "out",
                                     "grid": {"contacts.stiffness": [[100, 100], [1e300, 1e300]]}}))
    assert_bad_input(invoke("sweep", sweep),
                     "s.yaml: grid.contacts.stiffness = [1.0e+300, 1.0e+300]: contacts.stiffness: "
                     "expected linear contact stiffnesses within 1e-12", "(point 1)")
    assert not (tmp_path / "out").exists()


# -- the real entry point --------------------------------------------------------------------


def run_module(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run([sys.executable, "-m", "kinegrasp_cli", *map(str, args)],
                          capture_output=True, text=True, env=env, cwd=cwd, timeout=120,
                          check=False)


def test_module_version():
    proc = run_module("--version")
    assert proc.returncode == 0
    assert proc.stdout.strip() == f"kinegrasp {__version__}"


def test_module_bad_input_exit_code(tmp_path):
    path = write_problem(tmp_path, edited(lambda d: d["contacts"].update(model="PWCF")))
    proc = run_module("validate", path)
    assert proc.returncode == 2
    assert proc.stderr.startswith("error: ") and "contacts.model" in proc.stderr
    assert "Traceback" not in proc.stderr + proc.stdout


def test_module_debug_traceback(tmp_path):
    proc = run_module("--debug", "validate", tmp_path / "nope.yaml")
    assert proc.returncode == 2
    assert "Traceback" in proc.stderr


def test_module_usage_error():
    proc = run_module("validate")
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    proc = run_module("frobnicate")
    assert proc.returncode == 2


def test_ctrl_c_exits_130(tmp_path, monkeypatch):
    from kinegrasp_cli import cli

    def interrupted(path):
        raise KeyboardInterrupt

    monkeypatch.setattr(cli, "load_problem", interrupted)
    result = invoke("validate", write_problem(tmp_path, problem()))
    assert result.exit_code == 130
    assert "Traceback" not in result.output
