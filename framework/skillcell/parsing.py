"""Strict parsing of the files a user hands skillcell (cell configs, manifests, plan datasets,
GTN files), below every reader of them.

JSON and YAML as the libraries parse them, refusing what they let through: a key twice in one
mapping (both keep the last), NaN and infinities (``json`` reads ``NaN``, YAML ``.nan``), integers
beyond 64 bits, keys that are not strings, nesting deeper than :data:`MAX_DEPTH` and files larger
than a bound. Each refusal is a one-line :class:`~skillcell.errors.SkillcellError` naming the
file, the field (a JSON pointer) where known, and the value.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import yaml

from skillcell.errors import SkillcellError

MAX_DEPTH = 64              # nesting of lists and mappings; skillcell's own files need about 10
MAX_BYTES = 256 * 2 ** 20   # a data file (GTN, plan dataset, model archive) read whole
SMALL_BYTES = 16 * 2 ** 20  # a cell config or a manifest
MAX_NODES = 10 ** 6         # values in a YAML document, aliases counted each time they are used
MAX_INT = 2 ** 63           # integers are within (-MAX_INT, MAX_INT)
_INT_DIGITS = 32            # longer integer literals are refused before they are converted


def read_bytes(path: str | Path, what: str, limit: int = MAX_BYTES) -> bytes:
    """The contents of the file ``path`` (a ``what``), refused when missing, unreadable or larger
    than ``limit`` bytes."""
    path = Path(path)
    try:
        with path.open("rb") as f:
            data = f.read(limit + 1)   # not stat: a device or a growing file has no honest size
    except OSError as e:
        raise SkillcellError(f"cannot read {what} ({e.strerror or e})", path=path) from None
    if len(data) > limit:
        raise SkillcellError(f"{what} is larger than {limit} bytes", path=path)
    return data


class _Refused:
    """Stands in for what the JSON parser met and may not accept, until :func:`check_tree` finds
    it and names its field."""

    __slots__ = ("message", "value")

    def __init__(self, message: str, value: Any) -> None:
        self.message, self.value = message, value


def _object(pairs: list[tuple[str, Any]]) -> dict[str, Any] | _Refused:
    out = dict(pairs)
    if len(out) == len(pairs):
        return out
    seen: set[str] = set()
    key = next(k for k, _ in pairs if k in seen or seen.add(k))
    return _Refused(f"key {key!r} appears twice in one object", key)


def _constant(name: str) -> _Refused:
    return _Refused("not valid JSON: NaN and infinities are not JSON numbers", name)


def _float(text: str) -> float | _Refused:
    value = float(text)
    return value if math.isfinite(value) else _Refused(
        "not valid JSON: a number beyond the range of a double", text)


def _int(text: str) -> int | _Refused:
    if len(text) > _INT_DIGITS:
        return _Refused(f"expected an integer of at most {_INT_DIGITS} digits", text)
    return int(text)


def parse_json(data: bytes | str, path: str | Path, what: str = "") -> Any:
    """The JSON document ``data`` read from ``path`` (``what`` prefixes messages, for example the
    member of an archive), checked by :func:`check_tree`."""
    where = f"{what}: " if what else ""
    try:
        tree = json.loads(data, object_pairs_hook=_object, parse_constant=_constant,
                          parse_float=_float, parse_int=_int)
    except RecursionError:
        raise SkillcellError(f"{where}nested more than {MAX_DEPTH} deep", path=path) from None
    except ValueError as e:   # JSONDecodeError, UnicodeDecodeError
        raise SkillcellError(f"{where}not valid JSON ({e})", path=path) from None
    check_tree(tree, path, what)
    return tree


class StrictYamlLoader(yaml.SafeLoader):
    """YAML's safe loader refusing a key twice in one mapping (PyYAML keeps the last), nesting
    deeper than :data:`MAX_DEPTH`, integer literals too long to convert, and dates that do not
    exist, each as a :class:`yaml.YAMLError` with its line."""

    _depth = 0

    def compose_node(self, parent: Any, index: Any) -> yaml.Node:
        self._depth += 1
        try:
            if self._depth > MAX_DEPTH:
                raise yaml.composer.ComposerError(None, None, f"nested more than {MAX_DEPTH} deep",
                                                  self.peek_event().start_mark)
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict:
        seen = set()
        for key_node, _ in node.value:
            if isinstance(key_node, yaml.ScalarNode):   # others: the safe loader refuses them
                key = self.construct_object(key_node, deep=deep)
                if key in seen:
                    raise yaml.constructor.ConstructorError(
                        None, None, f"key {key!r} appears twice in the same mapping",
                        key_node.start_mark)
                seen.add(key)
        return super().construct_mapping(node, deep=deep)

    def construct_yaml_int(self, node: yaml.ScalarNode) -> int:
        if len(node.value) > _INT_DIGITS:
            raise yaml.constructor.ConstructorError(
                None, None, f"expected an integer of at most {_INT_DIGITS} digits",
                node.start_mark)
        return super().construct_yaml_int(node)

    def construct_yaml_timestamp(self, node: yaml.ScalarNode) -> Any:
        try:
            return super().construct_yaml_timestamp(node)
        except ValueError as e:   # 2024-02-30
            raise yaml.constructor.ConstructorError(None, None, str(e), node.start_mark) from None


StrictYamlLoader.add_constructor("tag:yaml.org,2002:int", StrictYamlLoader.construct_yaml_int)
StrictYamlLoader.add_constructor("tag:yaml.org,2002:timestamp",
                                 StrictYamlLoader.construct_yaml_timestamp)


def parse_yaml(text: str, path: str | Path) -> Any:
    """The YAML document ``text`` read from ``path`` (:class:`StrictYamlLoader`), checked by
    :func:`check_tree`; a YAML error names its line and column."""
    try:
        tree = yaml.load(text, Loader=StrictYamlLoader)   # noqa: S506 (a SafeLoader)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = " ".join(str(getattr(e, "problem", e)).split())   # a ReaderError has lines
        raise SkillcellError(f"not valid YAML{where}: {problem}", path=path) from None
    check_tree(tree, path, max_nodes=MAX_NODES)
    return tree


def check_tree(tree: Any, path: str | Path, what: str = "", max_nodes: int | None = None) -> None:
    """Refuse a parsed document (dicts, lists, scalars) holding a non-finite float, an integer
    beyond 64 bits, a key that is not a string, what the JSON parser stood in for, nesting deeper
    than :data:`MAX_DEPTH` or more than ``max_nodes`` values; the first found is named by its
    field. Visits every value once, iteratively (no recursion on hostile input)."""
    where = f"{what}: " if what else ""

    def refuse(message: str, field: str, value: Any = None) -> SkillcellError:
        return SkillcellError(where + message, path=path, field=field or "/", value=value)

    stack: list[tuple[Any, str, int]] = [({"": tree}, "", -1)]   # the root, as a child
    visited = 0
    while stack:
        node, field, depth = stack.pop()
        if depth > MAX_DEPTH:
            raise refuse(f"nested more than {MAX_DEPTH} deep", field)
        visited += len(node)
        if max_nodes is not None and visited > max_nodes:
            raise refuse(f"more than {max_nodes} values", field)
        if isinstance(node, dict):
            bad = [k for k in node if not isinstance(k, str)]
            if bad:
                raise refuse("expected a string key", field, bad[0])
        for key, value in node.items() if isinstance(node, dict) else enumerate(node):
            kind = type(value)   # the common cases first: most of a file is floats
            if kind is float and math.isfinite(value) or kind is str or kind is bool:
                continue
            at = f"{field}/{key}" if depth >= 0 else ""
            if kind is dict or kind is list:
                stack.append((value, at, depth + 1))
                continue
            problem = _problem(value)
            if problem is not None:
                raise refuse(problem[0], at, problem[1])


def _problem(value: Any) -> tuple[str, Any] | None:
    """What is wrong with one scalar of a parsed document, and the value to show, if anything."""
    if isinstance(value, _Refused):
        return value.message, value.value
    if isinstance(value, float) and not math.isfinite(value):
        return "expected a finite number", value
    if isinstance(value, int) and not -MAX_INT < value < MAX_INT:
        return "expected an integer within 64 bits", value
    return None
