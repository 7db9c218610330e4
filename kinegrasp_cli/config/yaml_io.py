"""Reading YAML documents (1.2 booleans and floats, duplicate keys reported) and the
dumper's style: the only module of the package that imports yaml."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import yaml

from ..errors import ConfigError
from .checker import got, join

# --------------------------------------------------------------------------------------------
# YAML reading


class _Loader(yaml.SafeLoader):
    """SafeLoader with YAML 1.2 booleans (true/false only) and floats (``1e-6`` is a float)."""


_BOOL_TAG = "tag:yaml.org,2002:bool"
_FLOAT_TAG = "tag:yaml.org,2002:float"
_Loader.yaml_implicit_resolvers = {
    ch: [(tag, rx) for tag, rx in resolvers if tag not in (_BOOL_TAG, _FLOAT_TAG)]
    for ch, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()
}
_Loader.add_implicit_resolver(
    _BOOL_TAG, re.compile(r"^(?:true|True|TRUE|false|False|FALSE)$"), list("tTfF")
)
_Loader.add_implicit_resolver(
    _FLOAT_TAG,
    re.compile(
        r"""^(?:[-+]?[0-9][0-9_]*\.[0-9_]*(?:[eE][-+]?[0-9]+)?
            |[-+]?\.[0-9][0-9_]*(?:[eE][-+]?[0-9]+)?
            |[-+]?[0-9][0-9_]*[eE][-+]?[0-9]+
            |[-+]?\.(?:inf|Inf|INF)
            |\.(?:nan|NaN|NAN))$""",
        re.VERBOSE,
    ),
    list("-+0123456789."),
)


def _duplicate_keys(node: yaml.Node, path: str, source: str, out: list[str]) -> None:
    """Report every mapping key that occurs twice (PyYAML silently keeps the last one)."""
    if isinstance(node, yaml.MappingNode):
        seen: dict[str, int] = {}
        for key_node, value_node in node.value:
            if isinstance(key_node, yaml.ScalarNode) and key_node.tag != "tag:yaml.org,2002:merge":
                key = key_node.value
                line = key_node.start_mark.line + 1
                if key in seen:
                    out.append(
                        f"{source}: {join(path, key)}: expected each key once, got a duplicate "
                        f"on line {line} (first on line {seen[key]})"
                    )
                else:
                    seen[key] = line
                child = join(path, key)
            else:
                child = path
            _duplicate_keys(value_node, child, source, out)
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            _duplicate_keys(item, f"{path}[{i}]", source, out)


def read_yaml(path: Path, what: str, key: str = "") -> Any:
    """Read one YAML document; missing file, bad YAML and duplicate keys raise ConfigError.

    ``key`` names the key that points at this file (for an include), to locate the problem.
    """
    where = f"{key}: " if key else ""
    if not path.exists():
        raise ConfigError(f"{path}: {where}expected an existing {what}, got no such file")
    if path.is_dir():
        raise ConfigError(f"{path}: {where}expected a {what}, got a directory")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: expected UTF-8 text, got an undecodable byte at offset "
                          f"{exc.start}") from None
    except OSError as exc:
        raise ConfigError(f"{path}: {where}expected a readable {what}, got {exc.strerror}") from None
    return yaml_document(text, str(path))


def yaml_document(text: str, source: str) -> Any:
    """The one YAML document in ``text``; bad YAML and duplicate keys raise ConfigError, one
    line each (located by line and column where the parser knows them)."""
    loader = _Loader(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        dups: list[str] = []
        _duplicate_keys(node, "", source, dups)
        if dups:
            raise ConfigError(dups)
        return loader.construct_document(node)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        loc = f"line {mark.line + 1}, column {mark.column + 1}: " if mark else ""
        problem = exc.problem or exc.context or "a syntax error"
        raise ConfigError(f"{source}: {loc}expected valid YAML, got {problem}") from None
    except yaml.YAMLError as exc:
        detail = " ".join(str(exc).split())  # (one line)
        raise ConfigError(f"{source}: expected valid YAML, got {detail}") from None
    finally:
        loader.dispose()


def read_mapping(path: Path, what: str, key: str = "") -> dict:
    data = read_yaml(path, what, key)
    if data is None:
        raise ConfigError(f"{path}: expected a {what} (a YAML mapping), got an empty file")
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a {what} (a YAML mapping), got {got(data)}")
    return data


class _Dumper(yaml.SafeDumper):
    """Block mappings, flow lists of scalars (vectors read best on one line)."""


def _represent_list(dumper: yaml.SafeDumper, data: list) -> yaml.Node:
    flow = all(not isinstance(x, (list, dict)) for x in data) or all(
        isinstance(x, list) and all(not isinstance(y, (list, dict)) for y in x) for x in data)
    return dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=flow and
                                     bool(data) or None)


_Dumper.add_representer(list, _represent_list)


def dump_yaml(data: Any) -> str:
    """Block mappings, flow lists of scalars, keys in their order, lines up to 100 wide."""
    return yaml.dump(data, Dumper=_Dumper, sort_keys=False, default_flow_style=False,
                     allow_unicode=True, width=100)


def yaml_inline(value: Any) -> str:
    """A value on one line, as YAML writes it (for messages naming a grid value)."""
    return yaml.safe_dump(value, default_flow_style=True, width=10**6).strip().removesuffix(
        "\n...").strip()

