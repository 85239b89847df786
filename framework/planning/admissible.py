"""What the cell's geometry forbids a skill in a state, whatever its models say: the search does
not expand it and the online loop passes it over (the skill models only predict the objects they
involve, so neither could foresee the harm).

- moving an object that carries another the skill does not involve (it would carry it off or
  tip it over);
- putting the carried object down where it would overlap another object that is not under the
  point (:func:`~skillcell.placement.crowding`).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from skillcell.config import Cell, Skill
from skillcell.placement import crowding, resting_on
from skillcell.skills.parameters import carried_object
from skillcell.state import CellState


def moves_a_load(skill: Skill, on: Mapping[str, str]) -> str | None:
    """Why ``skill`` may not run while objects rest on others as ``on`` has it
    (:func:`~skillcell.placement.resting_on`), or None."""
    for top, under in on.items():
        if under in skill.objects and top not in skill.objects:
            return f"{top} rests on {under}, which {skill.name} moves"
    return None


def crowded_target(cell: Cell, skill: Skill, free: Mapping[str, np.ndarray],
                   state: CellState) -> str | None:
    """Why a free position of ``skill`` (a surface point (3,), m) may not be used, or None."""
    carried = carried_object(skill)
    for p in skill.free:
        if p.kind == "position" and p.name in free:
            others = crowding(cell, carried, np.asarray(free[p.name], float), state.objects)
            if others:
                return (f"{skill.name} would put {carried} down into {', '.join(others)} "
                        f"(at {np.round(free[p.name], 3).tolist()})")
    return None


def refusal(cell: Cell, skill: Skill, free: Mapping[str, np.ndarray], state: CellState) -> str | None:
    """Why ``skill`` with ``free`` may not run at ``state`` (see the module), or None."""
    return (moves_a_load(skill, resting_on(cell, state.objects))
            or crowded_target(cell, skill, free, state))
