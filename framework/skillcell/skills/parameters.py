"""A skill's task parameters in a cell: the frames the state gives (the robot base, each object
involved) and the free ones, each a value a planner or an operator chooses, expressed as the pose
it asks of the carried object (a position target: the object at rest there in its current stance
and heading; a yaw target: the object where it is, turned to that heading). An object the hand
holds tilted out of every stance (a pick that tipped it in the fingers) is taken in the stance
it is nearest, so that it can be put down and picked up again.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from skillcell.config import Cell, Skill
from skillcell.errors import SkillcellError
from skillcell.placement import nearest_stance, region_to_world, rest_pose, stance_of
from skillcell.state import CellState, held_among


def carried_object(skill: Skill) -> str | None:
    """The object the skill's free targets are about: the one its script carries, else its only one."""
    steps = skill.demo["steps"] if skill.demo else []
    carried = next((s["move"]["carry"]["object"] for s in steps if "carry" in s.get("move", {})), None)
    if carried is None and len(skill.objects) == 1:
        return skill.objects[0]
    return carried


def draw_free(cell: Cell, skill: Skill, rng: np.random.Generator, state: CellState) -> dict[str, np.ndarray]:
    """Random values of the skill's free parameters within their admissible set: a point (3,)
    in one of the parameter's regions (world, on its surface), or a yaw (1,) in its range."""
    free: dict[str, np.ndarray] = {}
    for p in skill.free:
        if p.kind == "position":
            region = cell.regions[p.regions[rng.integers(len(p.regions))]]
            xy = np.array([rng.uniform(*region.x), rng.uniform(*region.y)])
            free[p.name] = region_to_world(cell, region, xy, state.objects)
        else:
            free[p.name] = np.array([rng.uniform(*p.range)])
    return free


def task_frames(cell: Cell, skill: Skill, state: CellState,
                free: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """name -> (7,) pose of every task parameter: ``robot``, each object involved, each free one."""
    frames = {"robot": np.asarray(cell.robot.base, float)}
    frames.update({name: state.objects[name] for name in skill.objects})
    missing = [p.name for p in skill.free if p.name not in free]
    if missing:
        raise SkillcellError(f"skill {skill.name} needs values of its free parameters {', '.join(missing)}")
    carried = carried_object(skill)
    for p in skill.free:
        obj = cell.objects[carried]
        now = stance_of(obj, state.objects[carried])
        if now.name is None and held_among(state, skill.objects) == carried:
            now = nearest_stance(obj, state.objects[carried])
        if now.name is None:
            raise SkillcellError(f"{carried} is tilted {np.degrees(now.tilt):.0f} deg out of every "
                                 f"stance: no target of skill {skill.name} can be set for it")
        if p.kind == "position":
            frames[p.name] = rest_pose(obj, np.asarray(free[p.name], float), now.name, now.yaw)
        else:
            turned = obj.orientation(now.name, float(np.asarray(free[p.name]).reshape(-1)[0]))
            frames[p.name] = np.r_[state.objects[carried][:3], turned]
    return frames


def parse_free_values(texts: list[str], what: str) -> dict[str, list[float]]:
    """``NAME=NUMBER[,NUMBER...]`` each (an operator's free values, as :func:`free_value` takes
    them) -> {name: numbers}; ``what`` names the option in the error for anything else,
    non-finite numbers included."""
    out = {}
    for text in texts:
        name, sep, values = text.partition("=")
        try:
            numbers = [float(v) for v in values.split(",")]
        except ValueError:
            numbers = []
        if not sep or not name or not numbers or not all(np.isfinite(numbers)):
            raise SkillcellError(f"{what} expects NAME=NUMBER[,NUMBER...], e.g. yaw=1.57 or "
                                 f"target=0.5,0.1; got {text!r}")
        out[name] = numbers
    return out


def free_value(cell: Cell, skill: Skill, name: str, values: list[float], state: CellState) -> np.ndarray:
    """The value of free parameter ``name`` from numbers an operator gives: a yaw (rad); a position
    as ``x, y`` in its first region's coordinates (the world's for a fixture's region, the surface
    object's for an object's), on that surface, or as a world point ``x, y, z`` (m)."""
    param = next((p for p in skill.free if p.name == name), None)
    if param is None:
        known = ", ".join(p.name for p in skill.free) or "none"
        raise SkillcellError(f"skill {skill.name} has no free parameter {name!r} (it has: {known})")
    if param.kind == "yaw":
        if len(values) != 1:
            raise SkillcellError(f"free parameter {name} of {skill.name} is a yaw: give one number (rad), "
                                 f"got {values}")
        return np.array(values, float)
    if len(values) == 2:
        return region_to_world(cell, cell.regions[param.regions[0]], np.array(values, float), state.objects)
    if len(values) == 3:
        return np.array(values, float)
    raise SkillcellError(f"free parameter {name} of {skill.name} is a position: give x,y in region "
                         f"{param.regions[0]} or a world point x,y,z (m), got {values}")
