"""The package's layout rules (CONTRIBUTING.md): module and function sizes, tuning constants in
the settings dataclasses, and a math layer that reads no files."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

import kinegrasp_cli

PACKAGE = Path(kinegrasp_cli.__file__).resolve().parent
MODULES = sorted(PACKAGE.rglob("*.py"))
IDS = [str(p.relative_to(PACKAGE)) for p in MODULES]
MAX_MODULE_LINES = 800
MAX_FUNCTION_LINES = 100
PORTS = {"lsq.py", "sqp.py"}  # faithful ports of scipy's routines: their functions stay whole
MAX_CONSTANTS = 15
# The math layer: pure numerics on specs, which must not read (or import what reads) files.
MATH_LAYER = ("problem", "nlp_layout", "constraints", "loaded", "rolling", "objectives",
              "model", "hand", "hand_urdf", "shapes", "geometry", "clearance", "stability")


def _tree(path: Path) -> ast.Module:
    return ast.parse(path.read_text(encoding="utf-8"), str(path))


def _numeric(node: ast.expr) -> bool:
    """A number literal, arithmetic of them, or a tuple of such."""
    if isinstance(node, ast.Constant):
        return isinstance(node.value, (int, float)) and not isinstance(node.value, bool)
    if isinstance(node, ast.UnaryOp):
        return _numeric(node.operand)
    if isinstance(node, ast.BinOp):
        return _numeric(node.left) and _numeric(node.right)
    if isinstance(node, ast.Tuple):
        return bool(node.elts) and all(_numeric(e) for e in node.elts)
    return False


def numeric_constants(path: Path) -> list[str]:
    """The module-level names of ``path`` bound to a numeric literal (see :func:`_numeric`)."""
    names = []
    for st in _tree(path).body:
        if isinstance(st, ast.Assign) and _numeric(st.value):
            names += [t.id for t in st.targets if isinstance(t, ast.Name)]
        elif isinstance(st, ast.AnnAssign) and st.value is not None and _numeric(st.value):
            names.append(st.target.id)
    return names


def test_the_constant_counter_finds_what_it_should():
    src = ("A = 1\nB: float = 2.5\nC = -1e-3 * 2\nD = (1e-14, 1e-2)\nE = True\nF = 'x'\n"
           "G = SETTINGS.x\nH = (SETTINGS.x, 1.0)\ndef f():\n    I = 3\n")
    tree = ast.parse(src)
    found = [t.id for st in tree.body if isinstance(st, ast.Assign) and _numeric(st.value)
             for t in st.targets] + [st.target.id for st in tree.body
                                     if isinstance(st, ast.AnnAssign) and _numeric(st.value)]
    assert sorted(found) == ["A", "B", "C", "D"]


@pytest.mark.parametrize("path", MODULES, ids=IDS)
def test_every_module_is_at_most_800_lines(path):
    n = len(path.read_text(encoding="utf-8").splitlines())
    assert n <= MAX_MODULE_LINES, f"{path.name}: {n} lines (split it by job)"


@pytest.mark.parametrize("path", [p for p in MODULES if p.name not in PORTS],
                         ids=[i for p, i in zip(MODULES, IDS) if p.name not in PORTS])
def test_every_function_is_at_most_100_lines(path):
    long = [f"{node.name} ({node.end_lineno - node.lineno + 1} lines, line {node.lineno})"
            for node in ast.walk(_tree(path))
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef))
            and node.end_lineno - node.lineno + 1 > MAX_FUNCTION_LINES]
    assert not long, f"{path.name}: " + ", ".join(long)


def test_at_most_15_module_level_numeric_constants():
    """Tuning constants live in the frozen settings dataclasses (settings.py); the few left at
    module level are format and physical constants."""
    found = {i: numeric_constants(p) for p, i in zip(MODULES, IDS)}
    found = {i: names for i, names in found.items() if names}
    total = sum(len(names) for names in found.values())
    assert total <= MAX_CONSTANTS, f"{total} module-level numeric constants: {found}"


def test_the_math_layer_imports_no_config_and_no_yaml():
    """problem, constraints, model, hand (and hand_urdf), shapes and geometry are pure
    numerics: yaml is read only by the config package."""
    code = ("import sys\n"
            + "".join(f"import kinegrasp_cli.{m}\n" for m in MATH_LAYER)
            + "print(sorted(m for m in sys.modules if m == 'yaml' "
              "or m.startswith('kinegrasp_cli.config')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "[]"


def test_only_the_config_package_imports_yaml():
    importers = [i for p, i in zip(MODULES, IDS)
                 if any(isinstance(n, (ast.Import, ast.ImportFrom))
                        and any(a.name.split(".")[0] == "yaml" for a in n.names)
                        or isinstance(n, ast.ImportFrom) and (n.module or "").split(".")[0] == "yaml"
                        for n in ast.walk(_tree(p)))]
    assert importers == ["config/yaml_io.py"]
