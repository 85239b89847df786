"""Validation of files and messages against the JSON Schemas shipped in ``skillcell.schemas``."""

from __future__ import annotations

import copy
import json
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Any

import fastjsonschema
import jsonschema

from skillcell.errors import SkillcellError


@cache
def schema(name: str) -> dict:
    """The JSON Schema ``schemas/<name>.schema.json`` as a dict; ``<name>#<def>`` is the part of
    it under ``$defs/<def>`` (a config section given on its own, as on a command line)."""
    name, _, part = name.partition("#")
    text = resources.files("skillcell.schemas").joinpath(f"{name}.schema.json").read_text()
    whole = json.loads(text)
    if not part:
        return whole
    return {"$schema": whole["$schema"], "$ref": f"#/$defs/{part}", "$defs": whole["$defs"]}


@cache
def _validator(name: str) -> jsonschema.Draft202012Validator:
    return jsonschema.Draft202012Validator(schema(name))


@cache
def _fast(name: str):
    """The schema compiled to Python by fastjsonschema: about 30 times faster than jsonschema on
    valid input. jsonschema runs only when it refuses, to name the field and the expectation."""
    return fastjsonschema.compile(copy.deepcopy(schema(name)))   # it annotates what it is given


def pointer(parts: Any) -> str:
    """A JSON pointer (``/skills/2/objects``) from a sequence of keys and indices."""
    return "/" + "/".join(str(p) for p in parts)


def validate(instance: Any, name: str, *, path: str | Path | None = None, what: str = "") -> None:
    """Raise :class:`SkillcellError` naming field, value and expectation if ``instance`` does not
    match schema ``name``. ``what`` prefixes the message (for example ``"manifest.json"``)."""
    try:
        _fast(name)(instance)
        return
    except fastjsonschema.JsonSchemaValueException as fast:
        refused = fast
    error = jsonschema.exceptions.best_match(_validator(name).iter_errors(instance))
    if error is None:   # the two disagree (they should not): the fast one's words
        raise SkillcellError(f"{what + ' ' if what else ''}{refused.message}", path=path,
                             field=pointer(refused.path[1:]), value=refused.value)
    where = f"{what} " if what else ""
    if error.validator in ("required", "additionalProperties"):
        message, value = f"{where}{error.message}", None
    else:
        message = f"{where}expected {_expectation(error)}"
        value = error.instance
    raise SkillcellError(message, path=path, field=pointer(error.absolute_path), value=value)


def _expectation(error: jsonschema.ValidationError) -> str:
    """What the schema wanted, in words: its description when it has one, else the rule."""
    described = error.schema.get("description") if isinstance(error.schema, dict) else None
    rule = {
        "type": lambda v: f"a value of type {v}",
        "enum": lambda v: "one of " + ", ".join(repr(x) for x in v),
        "const": lambda v: repr(v),
        "minimum": lambda v: f"a number >= {v}",
        "exclusiveMinimum": lambda v: f"a number > {v}",
        "maximum": lambda v: f"a number <= {v}",
        "exclusiveMaximum": lambda v: f"a number < {v}",
        "minItems": lambda v: f"at least {v} items",
        "maxItems": lambda v: f"at most {v} items",
        "pattern": lambda v: f"a string matching {v}",
        "minLength": lambda v: f"a string of at least {v} characters",
    }.get(error.validator)
    text = rule(error.validator_value) if rule else error.message
    return f"{text} ({described})" if described else text
