"""pyproject.toml declares every third-party module the package imports: what `kinegrasp` loads
at start in the core dependencies, the rest (inside functions, or in a module only imported
inside functions) at least in an extra.  (typer 0.29 stopped depending on
click, and a `pip install .` then crashed on cli.py's undeclared `import click`.)"""

from __future__ import annotations

import ast
import re
import sys
import tomllib
from importlib.metadata import packages_distributions
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
# modules whose distribution is not found from an installed package's metadata by name
KNOWN = {"pinocchio": "pin", "yaml": "pyyaml", "mpl_toolkits": "matplotlib"}


def _names(requirement: str) -> set[str]:
    """'dask[distributed]>=1' -> {'dask', 'distributed'} (normalised names)."""
    m = re.match(r"\s*([A-Za-z0-9_.-]+)(?:\[([^\]]*)\])?", requirement)
    found = [m.group(1), *(m.group(2) or "").split(",")]
    return {x.strip().lower().replace("_", "-") for x in found if x.strip()}


def _declared(meta) -> tuple[set[str], set[str]]:
    """(core, extras) distribution names; an extra that names the package's own extras
    (dev = kinegrasp_cli[test, ...]) adds nothing of its own."""
    own = _names(meta["name"])
    core = set().union(*map(_names, meta["dependencies"]))
    extras = set().union(*(_names(r) for reqs in meta["optional-dependencies"].values()
                           for r in reqs if not _names(r) & own))
    return core, extras


def _loaded_at_start() -> set[str]:
    """The package's modules that ``kinegrasp`` loads at start: those the entry point and the
    package import at module level, transitively.  The others (simulate, plot) are imported
    inside functions, where a missing extra becomes a one-line message."""
    edges: dict[str, set[str]] = {}
    for path in (REPO / "kinegrasp_cli").glob("*.py"):
        tree = ast.parse(path.read_text())
        out = edges.setdefault(path.stem, set())
        for node in tree.body:
            if isinstance(node, ast.ImportFrom) and node.level == 1:
                out.update([node.module.split(".")[0]] if node.module else
                           [a.name for a in node.names])
    seen, todo = set(), ["__init__", "__main__", "cli"]
    while todo:
        mod = todo.pop()
        if mod not in seen and mod in edges:
            seen.add(mod)
            todo.extend(edges[mod])
    return seen


def _imports():
    """(file, line, module, loaded with a bare install) of every absolute import in the
    package: at module level in a module loaded at start."""
    start = _loaded_at_start()
    for path in sorted((REPO / "kinegrasp_cli").rglob("*.py")):
        tree = ast.parse(path.read_text())
        top = {id(node) for node in tree.body} if path.stem in start else set()
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                mods = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                mods = [node.module]
            else:
                continue
            for mod in mods:
                yield path.name, node.lineno, mod.split(".")[0], id(node) in top


def test_every_imported_module_is_declared():
    meta = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    core, extras = _declared(meta)
    dists = {k: {d.lower().replace("_", "-") for d in v} for k, v in packages_distributions().items()}
    problems = []
    for name, line, mod, top in _imports():
        if mod in sys.stdlib_module_names or mod in ("kinegrasp_cli", "__future__"):
            continue
        have = dists.get(mod, set()) | {KNOWN.get(mod, mod).lower().replace("_", "-")}
        if top and not have & core:
            problems.append(f"{name}:{line} imports {mod} at module level: not a core dependency")
        elif not have & (core | extras):
            problems.append(f"{name}:{line} imports {mod}: declared nowhere in pyproject.toml")
    assert not problems, "\n".join(problems)


def test_the_constraints_file_pins_every_declared_dependency():
    meta = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    core, extras = _declared(meta)
    declared = core | extras
    pinned = {}
    for line in (REPO / "constraints.txt").read_text().splitlines():
        line = line.split("#")[0].strip()
        if line:
            name, _, version = line.partition("==")
            assert version, f"constraints.txt: expected name==version, got {line!r}"
            pinned[name.strip().lower().replace("_", "-")] = version
    assert declared <= set(pinned), sorted(declared - set(pinned))
