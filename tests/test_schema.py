"""The fast validator (fastjsonschema) and the one that words the errors (jsonschema) agree on what
the shipped schemas accept, so no bad input slips through the fast path; and the schemas keep to
ajv's strict mode, which CI (without Node) cannot run."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import fastjsonschema
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from skillcell.errors import SkillcellError
from skillcell.schema import _fast, _validator, validate

ROOT = Path(__file__).resolve().parents[1]
TASK1 = yaml.safe_load((ROOT / "cells" / "scrabble-task1.yaml").read_text())
VALUES = [-1, 0, 0.5, 1e9, "x", "", None, True, [], [1.0] * 7, {}, {"a": 1}]


def paths(node, prefix=()):
    """Every (path, value) of a JSON tree."""
    yield prefix, node
    items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
    for k, v in items:
        yield from paths(v, prefix + (k,))


PATHS = [p for p, _ in paths(TASK1) if p]


def replaced(tree, path, value):
    tree = copy.deepcopy(tree)
    node = tree
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = value
    return tree


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(PATHS), st.sampled_from(VALUES))
def test_fast_and_worded_validators_agree_on_a_changed_cell_config(path, value):
    config = replaced(TASK1, path, value)
    worded = not any(True for _ in _validator("cell").iter_errors(config))
    try:
        _fast("cell")(config)
        fast = True
    except fastjsonschema.JsonSchemaValueException:
        fast = False
    assert fast == worded, (path, value)


def test_a_refusal_names_the_field_and_the_value():
    config = replaced(TASK1, ("driver", "control_rate_hz"), 5)
    with pytest.raises(SkillcellError) as info:
        validate(config, "cell", path="cell.yaml")
    assert info.value.field == "/driver/control_rate_hz" and info.value.value == 5


SCHEMAS = sorted((ROOT / "schemas").glob("*.schema.json"))
# the keywords of JSON Schema 2020-12 whose values are subschemas, lists or maps of them
SUBSCHEMA = ("additionalProperties", "propertyNames", "items", "contains", "unevaluatedItems",
             "unevaluatedProperties", "not", "if", "then", "else")
SUBSCHEMA_LISTS = ("allOf", "anyOf", "oneOf", "prefixItems")
SUBSCHEMA_MAPS = ("properties", "patternProperties", "dependentSchemas", "$defs")


def subschemas(node, where="#"):
    """Every (JSON pointer, subschema) of a schema, itself first; values of ``const``, ``enum``,
    ``default`` and the like are data and are not entered."""
    if not isinstance(node, dict):
        return
    yield where, node
    for key in SUBSCHEMA:
        if key in node:
            yield from subschemas(node[key], f"{where}/{key}")
    for key in SUBSCHEMA_LISTS:
        for i, sub in enumerate(node.get(key, [])):
            yield from subschemas(sub, f"{where}/{key}/{i}")
    for key in SUBSCHEMA_MAPS:
        for name, sub in node.get(key, {}).items():
            yield from subschemas(sub, f"{where}/{key}/{name}")


@pytest.mark.parametrize("path", SCHEMAS, ids=lambda p: p.name)
def test_every_required_property_is_declared_beside_it(path):
    """ajv's strict mode (strictRequired) refuses a schema whose ``required`` names a property that
    is not declared: in the same subschema's ``properties``, or in one ajv has compiled before it
    for the same instance (an earlier ``allOf`` branch, say; never the parent of an ``allOf``,
    ``oneOf`` or ``then``). The order is ajv's own, so this asks for the simple rule: declared in
    the subschema's own ``properties``, as ``true`` where the parent already gives the type."""
    tree = json.loads(path.read_text())
    undeclared = [f"{where}: {name}" for where, sub in subschemas(tree)
                  for name in sub.get("required", []) if name not in sub.get("properties", {})]
    assert not undeclared, f"required but not in its properties: {', '.join(undeclared)}"
