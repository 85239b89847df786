"""Bus payloads: JSON (UTF-8) objects validated against their schema at both ends. A payload that
does not parse or validate raises :class:`BusMessageError`, which says what and where."""

from __future__ import annotations

import json
from typing import Any

import numpy as np

from skillcell.errors import SkillcellError
from skillcell.schema import validate
from skillcell.state import CellState


class BusMessageError(SkillcellError):
    """A malformed or unknown message on the bus."""


def encode(message: dict[str, Any], schema: str | None = None) -> bytes:
    """``message`` as JSON bytes, validated against ``schema`` first if given."""
    if schema is not None:
        validate(message, schema, what=f"{schema} message")
    return json.dumps(message, allow_nan=False, separators=(",", ":")).encode()


def decode(payload: bytes, schema: str, key: str) -> dict[str, Any]:
    """The message in ``payload`` received on ``key``; raises :class:`BusMessageError`."""
    try:
        message = json.loads(payload)
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise BusMessageError(f"message on {key} is not JSON: {e}") from None
    try:
        validate(message, schema, what=f"message on {key} ({schema})")
    except SkillcellError as e:
        raise BusMessageError(e.message, field=e.field, value=e.value) from None
    return message


def state_message(state: CellState, seq: int, stopped: bool) -> dict[str, Any]:
    """The ``state/observed`` message of an observation (number ``seq`` of the driver)."""
    return {"seq": seq, "t": state.t, "joints": state.joints.tolist(), "ee": state.ee.tolist(),
            "gripper": state.gripper, "gripper_command": state.gripper_command,
            "grasped": state.grasped, "objects": {k: v.tolist() for k, v in state.objects.items()},
            "stopped": stopped}


def state_from_message(m: dict[str, Any]) -> CellState:
    return CellState(m["t"], np.asarray(m["joints"], float), np.asarray(m["ee"], float), m["gripper"],
                     m["gripper_command"], m["grasped"],
                     {k: np.asarray(v, float) for k, v in m["objects"].items()})
