"""Bus payloads: JSON (UTF-8) objects validated against their schema at both ends. A payload that
does not parse or validate raises :class:`BusMessageError`, which says what and where: besides
the schema, a payload is refused when it is larger than ``MAX_PAYLOAD`` bytes, nested deeper than
the interpreter parses, repeats a key, or holds a non-finite number (``NaN``, ``Infinity``,
``1e999``) or an integer of more than ``MAX_DIGITS`` digits."""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np

from skillcell.errors import SkillcellError
from skillcell.execution.driver import CellVelocities
from skillcell.schema import validate
from skillcell.state import CellState

MAX_PAYLOAD = 1 << 22   # bytes of one message
MAX_DIGITS = 20         # of an integer (a 64-bit one has at most 20)


class BusMessageError(SkillcellError):
    """A malformed or unknown message on the bus."""


def _finite(text: str) -> float:
    x = float(text)
    if not math.isfinite(x):
        raise ValueError(f"non-finite number {text[:20]}")
    return x


def _bounded_int(text: str) -> int:
    if len(text.lstrip("-")) > MAX_DIGITS:
        raise ValueError(f"integer of {len(text)} digits")
    return int(text)


def _no_constant(text: str) -> float:
    raise ValueError(f"non-finite number {text}")


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    d = dict(pairs)
    if len(d) != len(pairs):
        seen: set[str] = set()
        twice = next(k for k, _ in pairs if k in seen or seen.add(k))
        raise ValueError(f"key {twice[:40]!r} given twice")
    return d


_STRICT = json.JSONDecoder(parse_float=_finite, parse_int=_bounded_int, parse_constant=_no_constant,
                           object_pairs_hook=_unique_keys)


def encode(message: dict[str, Any], schema: str | None = None) -> bytes:
    """``message`` as JSON bytes, validated against ``schema`` first if given."""
    if schema is not None:
        validate(message, schema, what=f"{schema} message")
    return json.dumps(message, allow_nan=False, separators=(",", ":")).encode()


def decode(payload: bytes, schema: str, key: str) -> dict[str, Any]:
    """The message in ``payload`` received on ``key``; raises :class:`BusMessageError`."""
    if len(payload) > MAX_PAYLOAD:
        raise BusMessageError(f"message on {key} is {len(payload)} bytes, more than {MAX_PAYLOAD}")
    try:
        message = _STRICT.decode(payload.decode())
    except RecursionError:
        raise BusMessageError(f"message on {key} is nested too deeply") from None
    except ValueError as e:   # UnicodeDecodeError and JSONDecodeError are ValueErrors
        raise BusMessageError(f"message on {key} is not JSON: {e}") from None
    try:
        validate(message, schema, what=f"message on {key} ({schema})")
    except SkillcellError as e:
        raise BusMessageError(e.message, field=e.field, value=e.value) from None
    return message


def state_message(state: CellState, seq: int, stopped: bool,
                  velocities: CellVelocities | None = None) -> dict[str, Any]:
    """The ``state/observed`` message of an observation (number ``seq`` of the driver), with
    the velocities measured with it if given."""
    m = {"seq": seq, "t": state.t, "joints": state.joints.tolist(), "ee": state.ee.tolist(),
         "gripper": state.gripper, "gripper_command": state.gripper_command,
         "grasped": state.grasped, "objects": {k: v.tolist() for k, v in state.objects.items()},
         "stopped": stopped}
    if velocities is not None:
        m["velocities"] = {"joints": np.asarray(velocities.joints, float).tolist(),
                           "gripper": float(velocities.gripper),
                           "objects": {k: np.asarray(v, float).tolist()
                                       for k, v in velocities.objects.items()}}
    return m


def velocities_from_message(m: dict[str, Any]) -> CellVelocities | None:
    """The velocities a ``state/observed`` message carries, or ``None``."""
    v = m.get("velocities")
    if v is None:
        return None
    return CellVelocities(np.asarray(v["joints"], float), v["gripper"],
                          {k: np.asarray(x, float) for k, x in v["objects"].items()})


def state_from_message(m: dict[str, Any]) -> CellState:
    return CellState(m["t"], np.asarray(m["joints"], float), np.asarray(m["ee"], float), m["gripper"],
                     m["gripper_command"], m["grasped"],
                     {k: np.asarray(v, float) for k, v in m["objects"].items()})
