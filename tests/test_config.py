"""config.py: problem and sweep files -> specs (the CLI tests cover each message end to end)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from kinegrasp_cli.config import (
    SweepSpec,
    dump_problem,
    expand_sweep,
    load_problem,
    load_sweep,
    parse_problem,
    parse_problem_text,
    problem_to_dict,
    resolve_joint_values,
    resolve_problem_arrays,
)
from kinegrasp_cli.errors import ConfigError
from kinegrasp_cli.shapes import Ellipse, make_surface
from kinegrasp_cli.specs import ProblemSpec, RegionSpec

from helpers import HANDS, REPO, planar_problem_data

CONFIGS = REPO / "configs"
PLANAR_URDF = HANDS / "planar_2f.urdf"
JOINTS = ("right_proximal_joint", "right_distal_joint", "left_proximal_joint",
          "left_distal_joint")


def planar_problem(urdf: Path) -> dict:
    """A small valid planar problem as YAML data (Example 1's shape)."""
    return planar_problem_data(urdf)


def spatial_problem(urdf: Path) -> dict:
    data = planar_problem(urdf)
    data["planar"] = False
    data["object"] = {"type": "ellipsoid", "semi_axes": [0.06, 0.04, 0.02]}
    data["contacts"]["stiffness"] = [5000, 5000, 5000]
    return data


def parse(data: dict, tmp_path: Path, name: str = "p.yaml") -> ProblemSpec:
    return parse_problem(data, str(tmp_path / name), tmp_path)


def errors(data: dict, tmp_path: Path) -> list[str]:
    with pytest.raises(ConfigError) as info:
        parse(data, tmp_path)
    return list(info.value.problems)


def write(path: Path, data: dict | str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(data if isinstance(data, str) else yaml.safe_dump(data, sort_keys=False))
    return path


# -- shipped configs -------------------------------------------------------------------------


@pytest.mark.parametrize("name,tau_lower", [("example1_paper.yaml", 0.01), ("example1.yaml", 0.006)])
def test_example1_parses_to_the_paper_values(name, tau_lower):
    """example1.yaml differs from the table only in τ^l (documented there)."""
    spec = load_problem(CONFIGS / name)
    assert spec.planar and spec.object.type == "ellipse"
    assert spec.object.semi_axes == (0.008, 0.007)
    assert spec.hand.urdf == str(PLANAR_URDF.resolve())
    assert [f.link for f in spec.hand.fingers] == ["right_distal", "left_distal"]
    assert spec.hand.fingers[0].contact_point == (0.0, 0.01, 0.0)
    assert spec.hand.stiffness == 0.01
    assert (spec.hand.torque_lower, spec.hand.torque_upper) == (tau_lower, 0.1)
    assert spec.contacts.model == "PCWF" and spec.contacts.friction == 0.5
    assert spec.contacts.stiffness == (100.0, 100.0)
    assert spec.contacts.normal_alignment is False
    assert spec.solver.method == "slsqp" and spec.solver.restarts == 64
    assert spec.solver.seed == 0


@pytest.mark.parametrize("name,mu", [("example2_paper.yaml", 0.25), ("example2.yaml", 0.45)])
def test_example2_parses_to_the_paper_values(name, mu):
    """example2.yaml differs from the table only in μ (documented there)."""
    spec = load_problem(CONFIGS / name)
    assert not spec.planar and spec.object.type == "ellipsoid"
    assert spec.object.semi_axes == (0.060, 0.040, 0.020)
    assert [f.name for f in spec.hand.fingers] == ["thumb", "index", "middle"]
    assert all(f.contact_point == (0.0295, 0.0, 0.0) for f in spec.hand.fingers)
    assert all(f.contact_normal == (1.0, 0.0, 0.0) for f in spec.hand.fingers)
    assert spec.hand.stiffness == (0.4, 0.3, 0.2, 0.1, 0.3, 0.2, 0.1, 0.3, 0.2, 0.1)
    assert (spec.hand.torque_lower, spec.hand.torque_upper) == (0.01, 1.0)
    assert spec.contacts.friction == mu
    assert spec.contacts.stiffness == (5000.0, 5000.0, 5000.0)
    assert spec.contacts.normal_alignment is True


@pytest.mark.parametrize("name", ["example1.yaml", "example2.yaml"])
def test_dump_parse_round_trip_of_the_examples(name, tmp_path):
    spec = load_problem(CONFIGS / name)
    text = dump_problem(spec)
    again = parse_problem(yaml.safe_load(text), str(tmp_path / "elsewhere.yaml"), tmp_path)
    assert again == spec
    assert Path(yaml.safe_load(text)["hand"]["urdf"]).is_absolute()


def test_dump_round_trip_of_every_optional_feature(tmp_path):
    data = spatial_problem(PLANAR_URDF)
    data["hand"]["stiffness"] = {j: 0.01 * (i + 1) for i, j in enumerate(JOINTS)}
    data["hand"]["torque_limits"] = {"lower": [0.0, 0.001, 0.002, 0.003], "upper": 0.5}
    data["hand"]["fingers"][0]["contact_normal"] = [0, 3, 4]
    data["contacts"] = {"model": "SF", "friction": 0.3, "torsional_friction": 0.01,
                        "stiffness": [1000, 500, 0.02], "normal_alignment": True,
                        "regions": {"left": {"point": [0.5, 1.0]},
                                    "right": {"gamma_bounds": [[0, 3.14], [0.1, 3.0]]}}}
    data["object"] = {"type": "superquadric", "semi_axes": [0.05, 0.04, 0.03],
                      "exponents": [0.5, 1.5]}
    data["objective"] = "stiffness_match"
    data["solver"] = {"method": "trust-constr", "restarts": 3, "workers": 2, "seed": 7,
                      "max_iter": 20, "tolerance": 1e-8, "time_limit": math.inf}
    data["output"] = {"path": "out/x.h5", "keep": 2}
    spec = parse(data, tmp_path)
    assert spec.hand.fingers[0].contact_normal == (0.0, 0.6, 0.8)
    assert spec.contacts.stiffness == (1000.0, 500.0, 500.0, 0.02)
    assert spec.contacts.regions == (RegionSpec(gamma_bounds=((0.0, 3.14), (0.1, 3.0))),
                                     RegionSpec(point=(0.5, 1.0)))
    assert spec.output.path == str((tmp_path / "out" / "x.h5").resolve())
    again = parse_problem_text(dump_problem(spec), "dumped.yaml", "/")
    assert again == spec


@pytest.mark.parametrize("obj, axes, exponents", [
    ({"type": "sphere", "radius": 0.03}, (0.03, 0.03, 0.03), (1.0, 1.0)),
    ({"type": "sphere", "semi_axes": [0.03, 0.03, 0.03]}, (0.03, 0.03, 0.03), (1.0, 1.0)),
    ({"type": "cylinder", "radius": 0.02, "half_length": 0.05, "rounding": 0.2},
     (0.02, 0.02, 0.05), (0.2, 1.0)),
    ({"type": "cylinder", "semi_axes": [0.02, 0.01, 0.05]}, (0.02, 0.01, 0.05), (0.1, 1.0)),
    ({"type": "superquadric", "semi_axes": [0.02, 0.01, 0.05]}, (0.02, 0.01, 0.05), (1.0, 1.0)),
])
def test_object_forms_and_their_round_trip(obj, axes, exponents, tmp_path):
    data = spatial_problem(PLANAR_URDF)
    data["object"] = obj
    spec = parse(data, tmp_path)
    assert spec.object.semi_axes == axes and spec.object.exponents == exponents
    assert parse_problem_text(dump_problem(spec), "d.yaml", "/") == spec


def test_defaults_name_output_and_planar(tmp_path):
    data = planar_problem(PLANAR_URDF)
    del data["name"], data["planar"]
    spec = parse(data, tmp_path, "my-problem.yaml")
    assert spec.name == "my-problem"
    assert spec.planar is True
    assert spec.output.path == str((tmp_path / "results" / "my-problem.h5").resolve())
    assert spec.output.keep == 32
    assert spec.objective == "joint_energy"
    assert spec.solver.tolerance == 1e-6
    assert spec.hand.torque_lower == 0.001
    data["output"] = None
    assert parse(data, tmp_path).output is None


def test_relative_paths_are_relative_to_the_problem_file(tmp_path):
    (tmp_path / "hands").mkdir()
    (tmp_path / "hands" / "h.urdf").write_text(PLANAR_URDF.read_text())
    data = planar_problem(Path("../hands/h.urdf"))
    path = write(tmp_path / "configs" / "p.yaml", data)
    spec = load_problem(path)
    assert spec.hand.urdf == str((tmp_path / "hands" / "h.urdf").resolve())


def test_yaml_dialect_floats_with_exponent_and_no_yes_booleans(tmp_path):
    text = yaml.safe_dump(planar_problem(PLANAR_URDF), sort_keys=False)
    text += "solver: {tolerance: 1e-9}\n"
    spec = load_problem(write(tmp_path / "p.yaml", text))
    assert spec.solver.tolerance == 1e-9
    text2 = text.replace("solver: {tolerance: 1e-9}", "solver: {tolerance: 1e-9}\n") \
        .replace("planar: true", "planar: yes")
    with pytest.raises(ConfigError, match=r"planar: expected true or false, got 'yes'"):
        load_problem(write(tmp_path / "q.yaml", text2))


# -- includes --------------------------------------------------------------------------------


@pytest.mark.parametrize("form", ["mapping", "string"])
def test_object_include(form, tmp_path):
    write(tmp_path / "objects" / "egg.yaml", {"type": "ellipsoid", "semi_axes": [0.03, 0.02, 0.01]})
    data = spatial_problem(PLANAR_URDF)
    data["object"] = {"include": "../objects/egg.yaml"} if form == "mapping" else \
        "../objects/egg.yaml"
    spec = load_problem(write(tmp_path / "configs" / "p.yaml", data))
    assert spec.object.semi_axes == (0.03, 0.02, 0.01)


def test_every_shipped_object_snippet_loads_and_builds(tmp_path):
    # through the loader, as `object: {include: …}` takes them (objects/cylinder_can.yaml still
    # had the cylinder's old `exponents` key, which the loader refuses, until 15 December)
    files = sorted((REPO / "objects").glob("*.yaml"))
    assert {"ellipse_paper.yaml", "ellipsoid_paper.yaml", "sphere_40mm.yaml",
            "superquadric_box.yaml", "cylinder_can.yaml"} <= {f.name for f in files}
    built = {}
    for f in files:
        kind = yaml.safe_load(f.read_text())["type"]
        data = planar_problem(PLANAR_URDF) if kind == "ellipse" else spatial_problem(PLANAR_URDF)
        data["object"] = {"include": str(f)}
        spec = load_problem(write(tmp_path / f"{f.stem}.yaml", data))
        assert spec.object.type == kind, f.name
        built[f.name] = make_surface(spec.object)
    assert isinstance(built["ellipse_paper.yaml"], Ellipse)
    np.testing.assert_array_equal(built["ellipse_paper.yaml"].semi_axes, [0.008, 0.007])
    np.testing.assert_array_equal(built["ellipsoid_paper.yaml"].semi_axes, [0.060, 0.040, 0.020])
    np.testing.assert_array_equal(built["sphere_40mm.yaml"].semi_axes, [0.04] * 3)
    np.testing.assert_array_equal(built["cylinder_can.yaml"].semi_axes, [0.033, 0.033, 0.0575])
    np.testing.assert_array_equal(built["cylinder_can.yaml"].exponents, [0.1, 1.0])


def test_object_include_errors_name_the_snippet(tmp_path):
    snippet = write(tmp_path / "egg.yaml", {"type": "ellipsoid", "semi_axes": [0.03, -1, 0.01]})
    data = spatial_problem(PLANAR_URDF)
    data["object"] = {"include": "egg.yaml"}
    (line,) = errors(data, tmp_path)
    assert line.startswith(f"{snippet.resolve()}: object.semi_axes[1]: expected a positive")
    data["object"] = {"include": "nope.yaml"}
    (line,) = errors(data, tmp_path)
    assert "object.include: expected an existing object file, got 'nope.yaml'" in line


# -- contact springs -------------------------------------------------------------------------


@pytest.mark.parametrize("model, planar, given, expanded", [
    ("PC", True, 100, (100.0,)),
    ("PC", False, [100], (100.0,)),
    ("PCWF", True, 100, (100.0, 100.0)),
    ("PCWF", True, [100, 50], (100.0, 50.0)),
    ("PCWF", False, 100, (100.0, 100.0, 100.0)),
    ("PCWF", False, [100, 50], (100.0, 50.0, 50.0)),
    ("PCWF", False, [100, 50, 50], (100.0, 50.0, 50.0)),
    ("SF", True, [100, 50, 0.1], (100.0, 50.0, 0.1)),
    ("SF", False, [100, 50, 0.1], (100.0, 50.0, 50.0, 0.1)),
    ("SF", False, [100, 50, 50, 0.1], (100.0, 50.0, 50.0, 0.1)),
])
def test_contact_stiffness_expansion(model, planar, given, expanded, tmp_path):
    data = planar_problem(PLANAR_URDF) if planar else spatial_problem(PLANAR_URDF)
    data["contacts"] = {"model": model, "friction": 0.5, "stiffness": given,
                        "torsional_friction": 0.01}
    assert parse(data, tmp_path).contacts.stiffness == expanded


@pytest.mark.parametrize("model, planar, given, message", [
    ("PCWF", False, [100, 50, 40], "expected equal tangential stiffnesses"),
    ("SF", False, [100, 50, 40, 0.1], "expected equal tangential stiffnesses"),
    ("SF", False, 100, "no scalar form"),
    ("PCWF", True, [100, 50, 50], "expected k or [k_n, k_t] for planar PCWF, got a list of 3"),
    ("PC", False, [100, 50], "expected k_n or [k_n] for spatial PC"),
    ("PCWF", False, [100, 0], "contacts.stiffness[1]: expected a positive number, got 0"),
])
def test_contact_stiffness_errors(model, planar, given, message, tmp_path):
    data = planar_problem(PLANAR_URDF) if planar else spatial_problem(PLANAR_URDF)
    data["contacts"] = {"model": model, "friction": 0.5, "stiffness": given,
                        "torsional_friction": 0.01}
    (line,) = errors(data, tmp_path)
    assert "contacts.stiffness" in line and message in line


def test_soft_finger_needs_torsional_friction(tmp_path):
    data = spatial_problem(PLANAR_URDF)
    data["contacts"] = {"model": "SF", "friction": 0.5, "stiffness": [1, 1, 1]}
    (line,) = errors(data, tmp_path)
    assert "contacts.torsional_friction: expected the torsional friction ν > 0" in line
    data["contacts"]["torsional_friction"] = 0.0
    (line,) = errors(data, tmp_path)
    assert "contacts.torsional_friction: expected a positive number, got 0.0" in line


def test_point_contact_needs_no_friction(tmp_path):
    data = planar_problem(PLANAR_URDF)
    data["contacts"] = {"model": "PC", "stiffness": 100}
    assert parse(data, tmp_path).contacts.friction == 0.0
    data["contacts"]["model"] = "PCWF"
    (line,) = errors(data, tmp_path)
    assert "contacts.friction: expected the friction coefficient μ > 0 (required" in line


# -- regions ---------------------------------------------------------------------------------


def test_regions_list_and_map_agree(tmp_path):
    data = planar_problem(PLANAR_URDF)
    data["contacts"]["regions"] = [None, {"gamma_bounds": [[0, 1.5]]}]
    a = parse(data, tmp_path).contacts.regions
    data["contacts"]["regions"] = {"left": {"gamma_bounds": [[0, 1.5]]}}
    b = parse(data, tmp_path).contacts.regions
    assert a == b == (None, RegionSpec(gamma_bounds=((0.0, 1.5),)))
    data["contacts"]["regions"] = {"right": {"point": 0.5}}
    assert parse(data, tmp_path).contacts.regions == (RegionSpec(point=(0.5,)), None)
    data["contacts"]["regions"] = [None, None]
    assert parse(data, tmp_path).contacts.regions is None


@pytest.mark.parametrize("regions, where, message", [
    ([None], "contacts.regions", "expected one region per finger (2: right, left)"),
    ({"rigth": None}, "contacts.regions.rigth", "did you mean 'right'?"),
    ([{"gamma_bounds": [[1, 0]]}, None], "contacts.regions[0].gamma_bounds[0]",
     "expected lo < hi, got [1.0, 0.0]"),
    ([{"gamma_bounds": [[0, 1], [0, 1]]}, None], "contacts.regions[0].gamma_bounds",
     "expected a list of [lo, hi] for 1 surface parameter"),
    ([{"point": [0, 1]}, None], "contacts.regions[0].point", "expected 1 surface parameter"),
    ([{"point": [0], "gamma_bounds": [[0, 1]]}, None], "contacts.regions[0]",
     "expected exactly one of gamma_bounds or point, got both"),
    ([{"gama_bounds": [[0, 1]]}, None], "contacts.regions[0].gama_bounds",
     "did you mean 'gamma_bounds'?"),
])
def test_region_errors(regions, where, message, tmp_path):
    data = planar_problem(PLANAR_URDF)
    data["contacts"]["regions"] = regions
    (line,) = errors(data, tmp_path)
    assert f": {where}: " in line and message in line


# -- other checks that need no hand ----------------------------------------------------------


@pytest.mark.parametrize("edit, where, message", [
    (lambda d: d.update(planar=False), "planar", "expected true for an ellipse"),
    (lambda d: d["hand"]["fingers"][0].update(contact_normal=[0, 0, 0]),
     "hand.fingers[0].contact_normal", "expected a non-zero vector"),
    (lambda d: d["hand"]["fingers"][1].update(contact_point=[0, 0.01, 0.002]),
     "hand.fingers[1].contact_point", "expected z = 0 in a planar problem"),
    (lambda d: d["hand"]["fingers"][1].update(name="right"), "hand.fingers[1].name",
     "expected a unique finger name, got 'right' again"),
    (lambda d: d["hand"].update(urdf="missing.urdf"), "hand.urdf",
     "expected an existing URDF file, got 'missing.urdf'"),
    (lambda d: d["hand"].pop("palm_link"), "hand.palm_link", "(required key)"),
    (lambda d: d["hand"].update(fingers=[]), "hand.fingers", "expected a non-empty list"),
    (lambda d: d["solver"].update(workers=-1), "solver.workers", "expected an integer >= 0"),
    (lambda d: d["solver"].update(restarts=2.5), "solver.restarts", "expected an integer >= 1"),
    (lambda d: d["solver"].update(tolerance=math.inf), "solver.tolerance", "(finite), got inf"),
    (lambda d: d["solver"].update(tolerance=1e-300), "solver.tolerance",
     "expected a number >= 1e-14 and <= 0.01, got 1e-300"),
    (lambda d: d["solver"].update(tolerance=1.0), "solver.tolerance",
     "expected a number >= 1e-14 and <= 0.01, got 1"),
    (lambda d: d["output"].update(keep=0), "output.keep", "expected an integer >= 1, got 0"),
    (lambda d: d["hand"]["torque_limits"].update(lower=[0.0, 0.2, 0.0, 0.0]),
     "hand.torque_limits", "expected upper > lower for joint #1"),
    (lambda d: d["hand"].update(stiffness={"j": True}), "hand.stiffness.j",
     "got true (a boolean)"),
    (lambda d: d["object"].update(semi_axes=[0.008, "big"]), "object.semi_axes[1]",
     "expected a positive number, got 'big' (a string)"),
])
def test_validation_messages(edit, where, message, tmp_path):
    data = planar_problem(PLANAR_URDF)
    data["solver"] = {}
    data["output"] = {}
    edit(data)
    (line,) = errors(data, tmp_path)
    assert line.startswith(f"{tmp_path / 'p.yaml'}: {where}: "), line
    assert message in line


def test_spatial_problem_with_alignment_requires_pad_normals(tmp_path):
    data = spatial_problem(PLANAR_URDF)
    data["contacts"]["normal_alignment"] = True
    del data["hand"]["fingers"][1]["contact_normal"]
    (line,) = errors(data, tmp_path)
    assert "hand.fingers[1].contact_normal: expected the outward pad normal" in line


def test_planar_true_with_a_spatial_object(tmp_path):
    data = spatial_problem(PLANAR_URDF)
    data["planar"] = True
    (line,) = errors(data, tmp_path)
    assert "planar: expected false for object type 'ellipsoid'" in line


def test_wrong_schema_reports_only_the_schema(tmp_path):
    data = planar_problem(PLANAR_URDF)
    data["schema"] = 2
    data["bogus"] = 1
    assert errors(data, tmp_path) == [
        (f"{tmp_path / 'p.yaml'}: schema: expected 1 (the only problem schema this version of "
         "kinegrasp reads), got 2")]


def test_errors_are_collected(tmp_path):
    data = planar_problem(PLANAR_URDF)
    data["contacts"]["friction"] = -1
    data["hand"]["stiffness"] = float("nan")
    data["solver"] = {"restarts": 0, "metod": "slsqp"}
    lines = errors(data, tmp_path)
    assert len(lines) == 4
    for key in ("contacts.friction", "hand.stiffness", "solver.restarts", "solver.metod"):
        assert any(f": {key}: " in line for line in lines), key


def test_duplicate_keys_report_the_lines(tmp_path):
    text = yaml.safe_dump(planar_problem(PLANAR_URDF), sort_keys=False)
    text = text.replace("  friction: 0.5\n", "  friction: 0.5\n  friction: 0.6\n")
    with pytest.raises(ConfigError) as info:
        load_problem(write(tmp_path / "p.yaml", text))
    (line,) = info.value.problems
    assert "contacts.friction: expected each key once, got a duplicate on line" in line


def test_unparsable_yaml_reports_line_and_column(tmp_path):
    path = write(tmp_path / "p.yaml", "schema: 1\nhand: [unclosed\n")
    with pytest.raises(ConfigError, match=r"p.yaml: line \d+, column \d+: expected valid YAML"):
        load_problem(path)


def test_not_a_mapping(tmp_path):
    with pytest.raises(ConfigError, match="expected a problem file .a YAML mapping., got a list"):
        load_problem(write(tmp_path / "p.yaml", "- 1\n- 2\n"))


# -- per-joint values ------------------------------------------------------------------------


def test_resolve_joint_values_forms():
    names = ("a", "b", "c")
    np.testing.assert_array_equal(resolve_joint_values(2.0, names, "k", "f"), [2.0, 2.0, 2.0])
    np.testing.assert_array_equal(resolve_joint_values((1.0, 2.0, 3.0), names, "k", "f"),
                                  [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(
        resolve_joint_values((("a", 1.0), ("b", 2.0), ("c", 3.0)), names, "k", "f"),
        [1.0, 2.0, 3.0])
    assert resolve_joint_values(2.0, names, "k", "f").dtype == np.float64


@pytest.mark.parametrize("value, message", [
    ((1.0, 2.0), ("f: hand.stiffness: expected 3 values, one per independent joint (alpha, "
                  "beta, gamma), got a list of 2")),
    ((("alpha", 1.0), ("beta", 1.0), ("gama", 1.0)),
     ("f: hand.stiffness.gama: expected an independent joint of the hand (alpha, beta, gamma), "
      "got unknown joint 'gama' (did you mean 'gamma'?)")),
    ((("alpha", 1.0),), ("f: hand.stiffness: expected a value for every independent joint, got "
                         "none for beta, gamma")),
])
def test_resolve_joint_values_errors(value, message):
    with pytest.raises(ConfigError) as info:
        resolve_joint_values(value, ("alpha", "beta", "gamma"), "hand.stiffness", "f")
    assert message in info.value.problems


def test_resolve_problem_arrays_checks_limits_per_joint(tmp_path):
    data = planar_problem(PLANAR_URDF)
    data["hand"]["torque_limits"] = {"lower": {j: 0.01 for j in JOINTS},
                                     "upper": {**{j: 0.1 for j in JOINTS}, JOINTS[2]: 0.005}}
    spec = parse(data, tmp_path)
    with pytest.raises(ConfigError) as info:
        resolve_problem_arrays(spec, JOINTS)
    (line,) = info.value.problems
    assert "hand.torque_limits: expected upper > lower for joint 'left_proximal_joint'" in line
    data["hand"]["torque_limits"]["upper"][JOINTS[2]] = 0.2
    arrays = resolve_problem_arrays(parse(data, tmp_path), JOINTS)
    np.testing.assert_array_equal(arrays.torque_upper, [0.1, 0.1, 0.2, 0.1])
    np.testing.assert_array_equal(arrays.stiffness, [0.01] * 4)


# -- sweeps ----------------------------------------------------------------------------------


def sweep_files(tmp_path: Path, sweep: dict) -> Path:
    write(tmp_path / "base.yaml", planar_problem(PLANAR_URDF))
    return write(tmp_path / "sweep.yaml", {"base": "base.yaml", **sweep})


def test_sweep_product_and_zip(tmp_path):
    path = sweep_files(tmp_path, {
        "grid": {"contacts.friction": [0.25, 0.5, 1.0], "hand.stiffness": [0.01, [0.01, 0.02,
                                                                                0.01, 0.02]]},
        "zip": {"hand.torque_limits.lower": [0.001, 0.002],
                "hand.torque_limits.upper": [0.05, 0.1]},
        "output": "out",
    })
    sweep = load_sweep(path)
    assert isinstance(sweep, SweepSpec)
    assert sweep.size == 12 and sweep.name == "sweep"
    assert sweep.output == str((tmp_path / "out").resolve())
    points = expand_sweep(sweep)
    assert len(points) == 12
    overrides, spec = points[0]
    assert overrides == {"contacts.friction": 0.25, "hand.stiffness": 0.01,
                         "hand.torque_limits.lower": 0.001, "hand.torque_limits.upper": 0.05}
    assert spec.contacts.friction == 0.25 and spec.hand.torque_upper == 0.05
    overrides, spec = points[-1]
    assert overrides["hand.stiffness"] == [0.01, 0.02, 0.01, 0.02]
    assert spec.hand.stiffness == (0.01, 0.02, 0.01, 0.02)
    assert spec.contacts.friction == 1.0 and spec.hand.torque_lower == 0.002
    assert [p[1].output.path for p in points[:2]] == [
        str(tmp_path / "out" / "0000.h5"), str(tmp_path / "out" / "0001.h5")]
    assert len({p[1].name for p in points}) == 12
    # the zip index varies fastest
    assert [p[0]["hand.torque_limits.lower"] for p in points[:4]] == [0.001, 0.002] * 2


def test_sweep_unknown_dotted_key(tmp_path):
    path = sweep_files(tmp_path, {"grid": {"contacts.fricton": [0.1]}})
    with pytest.raises(ConfigError) as info:
        load_sweep(path)
    (line,) = info.value.problems
    assert "grid.contacts.fricton: unknown sweep key (did you mean 'contacts.friction'?)" in line
    assert "valid keys: contacts.friction, contacts.stiffness" in line


def test_sweep_zip_lengths_must_agree(tmp_path):
    path = sweep_files(tmp_path, {"zip": {"contacts.friction": [0.1, 0.2, 0.3],
                                          "solver.seed": [1, 2]}})
    with pytest.raises(ConfigError) as info:
        load_sweep(path)
    (line,) = info.value.problems
    assert "zip: expected lists of equal length (they vary together), got " \
           "contacts.friction: 3, solver.seed: 2" in line


def test_sweep_bad_value_names_the_grid_key_and_value(tmp_path):
    path = sweep_files(tmp_path, {"grid": {"contacts.friction": [0.5, -0.1],
                                           "solver.seed": [0, 1]}})
    with pytest.raises(ConfigError) as info:
        load_sweep(path)
    (line,) = info.value.problems
    assert line.startswith(f"{path}: grid.contacts.friction = -0.1: contacts.friction: "
                           "expected a positive number, got -0.1 (points 2, 3)")


def test_sweep_needs_an_existing_base(tmp_path):
    path = write(tmp_path / "sweep.yaml", {"base": "nope.yaml", "grid": {"solver.seed": [1]}})
    with pytest.raises(ConfigError, match=r"base: expected an existing problem file"):
        load_sweep(path)


# -- robustness: friction margin, stability margin, the robust preset ------------------------


def test_robustness_defaults_keep_the_paper_model(tmp_path):
    c = parse(planar_problem(PLANAR_URDF), tmp_path).contacts
    assert c.friction_margin == 0.0 and c.stability_margin is None


def test_the_robust_preset_and_explicit_keys(tmp_path):
    data = planar_problem(PLANAR_URDF)
    data["robust"] = True
    c = parse(data, tmp_path).contacts
    assert (c.friction_margin, c.stability_margin) == (0.2, 0.0)
    data["contacts"].update(friction_margin=0.1, stability_margin=None)
    c = parse(data, tmp_path).contacts
    assert (c.friction_margin, c.stability_margin) == (0.1, None)  # explicit keys win
    data["robust"] = False
    data["contacts"].update(stability_margin=0.5)
    assert parse(data, tmp_path).contacts.stability_margin == 0.5


def test_the_friction_margin_shrinks_the_cones_the_model_uses(tmp_path):
    from kinegrasp_cli.model import build_kinestatic

    data = planar_problem(PLANAR_URDF)
    data["contacts"]["friction_margin"] = 0.25
    model = build_kinestatic(parse(data, tmp_path))
    assert model.mu == pytest.approx(0.375) and model.mu_stated == 0.5


@pytest.mark.parametrize("key, value, message", [
    ("friction_margin", 0.95, "contacts.friction_margin: expected a number >= 0.0 and <= 0.9, got 0.95"),
    ("friction_margin", -0.1, "contacts.friction_margin: expected a number >= 0.0 and <= 0.9, got -0.1"),
    ("stability_margin", "high", "contacts.stability_margin: expected a number >= 0.0, got 'high'"),
])
def test_robustness_key_errors(key, value, message, tmp_path):
    data = planar_problem(PLANAR_URDF)
    data["contacts"][key] = value
    (line,) = errors(data, tmp_path)
    assert message in line


def test_a_stability_margin_with_soft_fingers_is_refused(tmp_path):
    data = spatial_problem(PLANAR_URDF)
    data["contacts"] = {"model": "SF", "friction": 0.5, "torsional_friction": 0.01,
                        "stiffness": [1, 1, 1], "stability_margin": 0.0}
    (line,) = errors(data, tmp_path)
    assert "contacts.stability_margin: expected null with SF contacts" in line
    del data["contacts"]["stability_margin"]
    data["robust"] = True  # the preset leaves it off for soft fingers
    assert parse(data, tmp_path).contacts.stability_margin is None


def test_the_robust_objective_and_its_weight(tmp_path):
    data = planar_problem(PLANAR_URDF)
    assert parse(data, tmp_path).robust_weight == 1.0
    data.update(objective="robust", robust_weight=0.25)
    spec = parse(data, tmp_path)
    assert (spec.objective, spec.robust_weight) == ("robust", 0.25)
    data["robust_weight"] = -1
    (line,) = errors(data, tmp_path)
    assert "robust_weight: expected a number >= 0.0, got -1" in line


def test_robust_must_be_a_boolean(tmp_path):
    data = planar_problem(PLANAR_URDF)
    data["robust"] = "yes"
    (line,) = errors(data, tmp_path)
    assert "robust: expected" in line


def test_loads_explicit_and_shorthands(tmp_path):
    data = spatial_problem(PLANAR_URDF)
    data["loads"] = [{"force": [0, 0, -1.0], "moment": [0, 0.01, 0], "frame": "palm"},
                     {"gravity": {"mass": 0.1}}, {"box": {"force": 0.5, "moment": 0.02}},
                     {"push": 0.25}]
    loads = parse(data, tmp_path).loads
    assert loads[0].force == (0.0, 0.0, -1.0) and loads[0].frame == "palm"
    gravity = loads[1:7]
    assert {tuple(round(x, 6) for x in ld.force) for ld in gravity} == {
        (0.981, 0, 0), (-0.981, 0, 0), (0, 0.981, 0), (0, -0.981, 0), (0, 0, 0.981),
        (0, 0, -0.981)}
    assert len(loads[7:19]) == 12  # 6 forces, 6 moments
    assert all(ld.relative for ld in loads[19:]) and len(loads[19:]) == 6


def test_planar_loads_and_the_robust_default(tmp_path):
    data = planar_problem(PLANAR_URDF)
    data["loads"] = [{"force": [0.1, 0.0], "moment": 0.001}, {"gravity": {"mass": 0.01}}]
    loads = parse(data, tmp_path).loads
    assert loads[0].force == (0.1, 0.0, 0.0) and loads[0].moment == (0.0, 0.0, 0.001)
    assert len(loads) == 5  # the weight along ±x, ±y
    del data["loads"]
    data["robust"] = True
    pushes = parse(data, tmp_path).loads
    assert len(pushes) == 6 and all(ld.relative for ld in pushes)  # ±x, ±y, ± a torque
    assert pushes[0].force == (0.5, 0.0, 0.0) and pushes[-1].moment == (0.0, 0.0, -0.5)


def test_loads_round_trip(tmp_path):
    from kinegrasp_cli.config import problem_to_dict

    data = planar_problem(PLANAR_URDF)
    data["loads"] = [{"push": 0.5}, {"force": [0.1, -0.2]}]
    spec = parse(data, tmp_path)
    again = parse(problem_to_dict(spec), tmp_path)
    assert again.loads == spec.loads


@pytest.mark.parametrize("loads, message", [
    ({"force": [1, 0, 0]}, "loads: expected a list of loads"),
    ([{"force": [1, 0]}], "loads[0].force: expected a list of 3 numbers, got a list of 2 items"),
    ([{}], "loads[0]: expected a force and/or a moment (or gravity, box), got neither"),
    ([{"gravity": {"mass": 0.1}, "force": [1, 0, 0]}], "loads[0]: expected gravity alone"),
    ([{"gravity": {"mass": -1}}], "loads[0].gravity.mass: expected a positive number"),
    ([{"gravity": {"mass": 1, "directions": 3}}], "loads[0].gravity.directions: expected 6"),
    ([{"push": 0}], "loads[0].push: expected a positive number"),
    ([{"force": [1, 0, 0], "frame": "hand"}], "loads[0].frame: expected one of"),
])
def test_load_errors(loads, message, tmp_path):
    data = spatial_problem(PLANAR_URDF)
    data["loads"] = loads
    lines = errors(data, tmp_path)
    assert any(message in line for line in lines), lines


# -- contact spheres (SPEC §7) ---------------------------------------------------------------
def _sphere_finger(data, c=0, centre=(0, 0.008, 0), radius=0.002):
    f = data["hand"]["fingers"][c]
    del f["contact_point"]
    f["contact_sphere"] = {"centre": list(centre), "radius": radius}


def test_a_contact_sphere_parses_and_round_trips(tmp_path):
    data = planar_problem(PLANAR_URDF)
    _sphere_finger(data)
    spec = parse(data, tmp_path)
    f0, f1 = spec.hand.fingers
    assert f0.contact_point == (0.0, 0.008, 0.0) and f0.contact_radius == 0.002
    assert f1.contact_radius == 0.0
    dumped = problem_to_dict(spec)["hand"]["fingers"]
    assert dumped[0]["contact_sphere"] == {"centre": [0.0, 0.008, 0.0], "radius": 0.002}
    assert "contact_point" not in dumped[0] and "contact_sphere" not in dumped[1]


@pytest.mark.parametrize("edit, where, message", [
    (lambda f: f.update(contact_sphere={"centre": [0, 0, 0], "radius": 0.002}),
     "hand.fingers[0]", "expected contact_point [x, y, z] or contact_sphere {centre, radius}, "
                        "got both"),
    (lambda f: f.pop("contact_point"), "hand.fingers[0]", "got neither"),
    (lambda f: (f.pop("contact_point"), f.update(contact_sphere={"centre": [0, 0, 0],
                                                                 "radius": 0.0})),
     "hand.fingers[0].contact_sphere.radius", "expected a positive number, got 0"),
    (lambda f: (f.pop("contact_point"), f.update(contact_sphere={"radius": 0.001})),
     "hand.fingers[0].contact_sphere.centre", "(required key)"),
    (lambda f: (f.pop("contact_point"), f.update(contact_sphere={"centre": [0, 0, 1e-3],
                                                                 "radius": 0.001})),
     "hand.fingers[0].contact_sphere.centre", "expected z = 0 in a planar problem"),
    (lambda f: (f.pop("contact_point"), f.update(contact_sphere=[0, 0, 0])),
     "hand.fingers[0].contact_sphere", "expected a mapping with keys centre, radius"),
])
def test_contact_sphere_errors(edit, where, message, tmp_path):
    data = planar_problem(PLANAR_URDF)
    edit(data["hand"]["fingers"][0])
    (line,) = errors(data, tmp_path)
    assert line.startswith(f"{tmp_path / 'p.yaml'}: {where}: "), line
    assert message in line


def test_what_a_contact_sphere_rules_out(tmp_path):
    # the stiffness match does not model a rolling contact
    data = planar_problem(PLANAR_URDF)
    _sphere_finger(data)
    data.update(objective="stiffness_match")
    (line,) = errors(data, tmp_path)
    assert line.startswith(f"{tmp_path / 'p.yaml'}: objective: "), line
    assert "expected joint_energy or robust with a contact sphere (hand.fingers[0]" in line


@pytest.mark.parametrize("edit", [
    lambda d: d["contacts"].update(stability_margin=0.0),
    lambda d: d.update(loads=[{"push": 0.5}]),
    lambda d: d.update(robust=True),
])
def test_a_contact_sphere_takes_the_stability_margin_loads_and_the_robust_preset(edit, tmp_path):
    # the grasp stiffness fastens a contact sphere's spring where it touched (stability.py)
    data = planar_problem(PLANAR_URDF)
    _sphere_finger(data)
    edit(data)
    spec = parse(data, tmp_path)
    assert spec.hand.fingers[0].contact_radius == 0.002
