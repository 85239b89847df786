"""What the cell's geometry forbids a skill in a state, whatever its models say: the search does
not expand it and the online loop passes it over (the skill models only predict the objects they
involve, so neither could foresee the harm).

- moving an object that carries another the skill does not involve (it would carry it off or
  tip it over);
- putting the carried object down where it would overlap another object that is not under the
  point (:func:`~skillcell.placement.crowding`);
- a scripted skill whose hand would come too close to an object it does not touch where its
  script takes it (:func:`hand_hits`: a flat grasp's hand, 20 cm across its fingers, coming down
  beside a standing object), where the config's ``robot.hand_clearance`` is on;
- a scripted skill that starts with the hand empty while it holds an object, or one that starts
  carrying an object the hand does not hold (:func:`~skillcell.config.held_at_start`);
- putting an object down outside the free parameter's regions (:func:`outside_range`), where
  another object is still to go (:func:`reserved`), or on one still to move
  (:func:`onto_unplaced`); online, such a target is moved to the nearest
  clear admissible point instead (:func:`clear_target`);
- moving an object that is not worth moving towards the goal's current stage (:func:`movable`,
  :func:`needless`).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from skillcell.config import Cell, Skill, held_at_start
from skillcell.errors import SkillcellError
from skillcell.execution.collision import HandModel, handled
from skillcell.placement import (
    bodies_under,
    crowding,
    in_region,
    in_the_way,
    resting_on,
    stance_of,
    surface_below,
    surface_height,
)
from skillcell.planning.problems import unmet
from skillcell.skills.parameters import carried_object, draw_free
from skillcell.skills.script import gap_command, grasp_poses, keyframes
from skillcell.state import CellState

CLEAR_DRAWS = 200     # admissible targets drawn when a put-down's own target is not clear
RANGE_MARGIN = 0.005  # m a free position may lie outside its regions (numeric slack)

_HANDS: dict[int, tuple[Cell, HandModel]] = {}   # id(cell) -> the cell, its hand
_GRASPS: dict[tuple[int, str], tuple[Cell, list]] = {}   # id(cell), object -> the cell, _grasps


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


def hand_model(cell: Cell) -> HandModel:
    """The hand of ``cell``'s arm (:class:`~skillcell.execution.collision.HandModel`), made once
    per cell."""
    if id(cell) not in _HANDS or _HANDS[id(cell)][0] is not cell:
        _HANDS[id(cell)] = (cell, HandModel(cell))
    return _HANDS[id(cell)][1]


def hand_hits(cell: Cell, skill: Skill, free: Mapping[str, np.ndarray],
              state: CellState) -> str | None:
    """Why ``skill`` with ``free`` may not run from ``state``: at a keyframe of its script
    (:func:`~skillcell.skills.script.keyframes`; every symmetric turn of a grasp alike) its hand
    would come closer than the hand's margin to an object it does not touch (not one of its
    own, what they rest on or what rests on them, or what lies under a position target); or
    None (also for a skill without a script, or whose keyframes cannot be set, or a cell whose
    ``robot.hand_clearance`` is off)."""
    if not cell.robot.hand_clearance:
        return None
    objects = state.objects
    touched = handled(cell, skill, objects)
    carried = carried_object(skill) or ""
    for value in free.values():
        if np.size(value) == 3:
            touched |= bodies_under(cell, np.asarray(value, float), objects, exclude=carried)
    others = {o: pose for o, pose in objects.items() if o not in touched}
    if not others:
        return None
    hand = hand_model(cell)
    try:
        frames = list(keyframes(cell, skill, free, state, hand.home))
    except SkillcellError:   # out of every stance in the hand: no target can be set
        return None
    for frame in frames:
        contacts = [hand.hit(pose, frame.gap, others) for pose in frame.poses]
        if all(contacts):
            return (f"{skill.name}'s hand would hit {contacts[0].body} ({contacts[0].link}, at "
                    f"step {frame.step + 1} of its script)")
    return None


def grasp_hits(cell: Cell, name: str, pose: np.ndarray, objects: Mapping[str, np.ndarray]
               ) -> str | None:
    """The first of ``objects`` (name -> (7,) pose; not ``name``, what it rests on there or what
    rests on it) that the hand would come too close to grasping object ``name`` at ``pose``
    (7,) by any of the grasps the cell's scripted skills take it by in its stance there (each
    move to it at every symmetric turn alike); None if one of those grasps keeps clear of them
    all, or no skill takes it in that stance, or ``robot.hand_clearance`` is off."""
    if not cell.robot.hand_clearance:
        return None
    stance = stance_of(cell.objects[name], pose).name
    grasps = [moves for stances, moves in _grasps(cell, name) if not stances or stance in stances]
    if not grasps:
        return None
    hand = hand_model(cell)
    where = {**objects, name: np.asarray(pose, float)}
    touched = bodies_under(cell, where[name][:3], where, exclude=name) | {
        top for top, under in resting_on(cell, where).items() if under == name}
    others = {o: p for o, p in objects.items() if o != name and o not in touched}
    first = None
    for moves in grasps:
        hit = None
        for move, gap in moves:
            contacts = [hand.hit(g, gap, others) for g in grasp_poses(cell, move, where)]
            if all(contacts):
                hit = contacts[0]
                break
        if hit is None:
            return None
        first = first or hit.body
    return first


def _grasps(cell: Cell, name: str) -> list[tuple[set[str], list[tuple[dict, float]]]]:
    """For each scripted skill of ``cell`` that grasps object ``name``: the stances its setups
    start the object in (empty: not said) and its grasp moves of it, each with the finger gap
    (m) there (found once per cell and object)."""
    key = (id(cell), name)
    if key in _GRASPS and _GRASPS[key][0] is cell:
        return _GRASPS[key][1]
    out = []
    for skill in cell.skills.values():
        if skill.demo is None:
            continue
        gap, moves = cell.robot.gripper_max, []
        for step in skill.demo["steps"]:
            gap = gap_command(cell, step, gap)
            move = step.get("move") or {}
            if "grasp" in move and move["grasp"][0] == name:
                moves.append((move, gap))
        if moves:
            stances = {setup.start[name].stance for setup in skill.setups if name in setup.start}
            out.append((stances, moves))
    _GRASPS[key] = (cell, out)
    return out


def has_position(skill: Skill) -> bool:
    """Whether ``skill`` has a free position (a put-down target)."""
    return any(p.kind == "position" for p in skill.free)


def reserved(cell: Cell, name: str, point: np.ndarray, state: CellState,
             goal: Mapping[str, np.ndarray]) -> list[str]:
    """The objects off their ``goal`` (object -> pose (7,)) whose goal object ``name`` put down
    at surface point ``point`` (3,) as it is turned now would stand in, or stand in the hand's
    way of every grasp of them there (:func:`grasp_hits`); not those the goal stacks on ``name``
    (directly or on what rests on it), whose place is on top of it."""
    now = state.objects[name]
    there = ({name: np.r_[point[:2], point[2] - cell.objects[name].extent_z(now[3:])[0], now[3:]]}
             if cell.robot.hand_clearance else None)   # the hand's rule only when it is on
    taken = [o for o, pose in goal.items() if o != name and unmet(cell, state.objects, {o: pose})
             and (crowding(cell, name, point, {name: now, o: pose})
                  or (there is not None and grasp_hits(cell, o, pose, there)))]
    if not taken:
        return taken
    on = _goal_supports(cell, goal)
    return [o for o in taken if name not in _below(on, o)]


def onto_unplaced(cell: Cell, name: str, point: np.ndarray, state: CellState,
                  goal: Mapping[str, np.ndarray]) -> list[str]:
    """The objects that object ``name`` put down at surface point ``point`` (3,) would rest on
    (directly or further down) and that ``goal`` (object -> pose (7,)) neither holds where they
    are nor stacks ``name`` on: each still has to move, and could not with ``name`` on it
    (:func:`moves_a_load`)."""
    under = bodies_under(cell, np.asarray(point, float), state.objects, exclude=name)
    stack = _below(_goal_supports(cell, goal), name)
    return sorted(o for o in under - set(cell.fixtures) - stack
                  if o not in goal or unmet(cell, state.objects, {o: goal[o]}))


def _goal_supports(cell: Cell, goal: Mapping[str, np.ndarray]) -> dict[str, str]:
    """object -> the object ``goal`` has it rest on (:func:`~skillcell.placement.resting_on`)."""
    return resting_on(cell, {o: np.asarray(p, float) for o, p in goal.items()})


def _below(on: Mapping[str, str], name: str) -> set[str]:
    """The objects ``name`` rests on as ``on`` has it, directly or further down."""
    below = [name]
    while below[-1] in on and on[below[-1]] not in below:
        below.append(on[below[-1]])
    return set(below[1:])


def onto_surface(cell: Cell, skill: Skill, free: Mapping[str, np.ndarray],
                 state: CellState) -> dict[str, np.ndarray]:
    """``free`` with each free position (a point (3,), m) lowered or raised onto the highest
    surface under its x, y (a fixture's or an object's top, not the carried object's): where the
    object is put down, whatever height a model proposed."""
    carried = carried_object(skill)
    out = dict(free)
    for p in skill.free:
        if p.kind == "position" and p.name in free:
            x, y = np.asarray(free[p.name], float)[:2]
            out[p.name] = np.r_[x, y, surface_below(cell, np.r_[x, y, np.inf], state.objects,
                                                    exclude=carried or "")]
    return out


def outside_range(cell: Cell, skill: Skill, free: Mapping[str, np.ndarray],
                  state: CellState) -> str | None:
    """Why a free position of ``skill`` (a surface point (3,), m) lies outside its admissible
    set, every region the config gives it, by more than ``RANGE_MARGIN`` (beside the region or
    above or below its surface); or None."""
    for p in skill.free:
        if p.kind == "position" and p.name in free:
            point = np.asarray(free[p.name], float)
            if not any(in_region(cell, cell.regions[r], point, state.objects, RANGE_MARGIN)
                       and abs(point[2] - surface_height(cell, cell.regions[r], state.objects))
                       <= RANGE_MARGIN for r in p.regions):
                return (f"{skill.name}'s {p.name} {np.round(point, 3).tolist()} is outside "
                        f"its regions ({', '.join(p.regions)})")
    return None


def target_refusal(cell: Cell, skill: Skill, free: Mapping[str, np.ndarray], state: CellState,
                   goal: Mapping[str, np.ndarray]) -> str | None:
    """Why ``skill``'s free position may not be used: it lies outside the admissible set
    (:func:`outside_range`), crowds another object (:func:`crowded_target`), takes the hand too
    close to one (:func:`hand_hits`), stands where an object is still to go (:func:`reserved`)
    or rests on one still to move (:func:`onto_unplaced`)."""
    why = (outside_range(cell, skill, free, state) or crowded_target(cell, skill, free, state)
           or (hand_hits(cell, skill, free, state) if has_position(skill) else None))
    if why is not None or not skill.free:
        return why
    carried = carried_object(skill)
    for p in skill.free:
        if p.kind == "position" and p.name in free:
            point = np.asarray(free[p.name], float)
            if taken := reserved(cell, carried, point, state, goal):
                return (f"{skill.name} would put {carried} down where {', '.join(taken)} "
                        f"{'is' if len(taken) == 1 else 'are'} to go (at "
                        f"{np.round(point, 3).tolist()})")
            if loads := onto_unplaced(cell, carried, point, state, goal):
                return (f"{skill.name} would put {carried} down on {', '.join(loads)}, still to "
                        f"move (at {np.round(point, 3).tolist()})")
    return None


def clear_target(cell: Cell, skill: Skill, free: Mapping[str, np.ndarray], state: CellState,
                 goal: Mapping[str, np.ndarray], rng: np.random.Generator
                 ) -> dict[str, np.ndarray] | None:
    """``free`` with its positions moved to the nearest of ``CLEAR_DRAWS`` admissible points
    (:func:`~skillcell.skills.parameters.draw_free`) that :func:`target_refusal` allows, or None
    if none is (or ``skill`` has no free position)."""
    names = [p.name for p in skill.free if p.kind == "position" and p.name in free]
    if not names:
        return None
    draws = [{**free, **{n: v for n, v in draw_free(cell, skill, rng, state).items() if n in names}}
             for _ in range(CLEAR_DRAWS)]
    nearest_first = sorted(draws, key=lambda d: sum(float(np.linalg.norm(d[n] - free[n]))
                                                    for n in names))
    return next((d for d in nearest_first if target_refusal(cell, skill, d, state, goal) is None),
                None)


def held_object(state: CellState) -> str | None:
    """The object the hand holds at ``state`` (the one nearest the hand), or None."""
    if not state.grasped:
        return None
    return min(state.objects, key=lambda o: float(np.linalg.norm(state.objects[o][:3]
                                                                 - state.ee[:3])), default=None)


def wrong_hand(skill: Skill, state: CellState) -> str | None:
    """Why the hand at ``state`` cannot start scripted ``skill``: it holds an object where the
    script starts empty-handed, or not the one the script carries (the held object is the one
    nearest the hand); None for a skill without a script."""
    if skill.demo is None:
        return None
    needs = held_at_start(skill)
    holds = held_object(state)
    if needs is None and holds is not None:
        return f"the hand holds {holds}; {skill.name} starts with an empty hand"
    if needs is not None and holds != needs:
        return f"{skill.name} carries {needs}, which the hand does not hold"
    return None


def refusal(cell: Cell, skill: Skill, free: Mapping[str, np.ndarray], state: CellState, *,
            target: bool = True) -> str | None:
    """Why ``skill`` with ``free`` may not run at ``state`` (see the module), or None; with
    ``target`` False, whatever its free position (:func:`crowded_target` left out, and
    :func:`hand_hits` for a skill with one)."""
    return (wrong_hand(skill, state) or moves_a_load(skill, resting_on(cell, state.objects))
            or (crowded_target(cell, skill, free, state) if target else None)
            or (hand_hits(cell, skill, free, state) if target or not has_position(skill)
                else None))


def moved_objects(skill: Skill) -> tuple[str, ...]:
    """The objects ``skill`` moves: those its script carries, starts holding or expects an
    effect on (none for a script that only moves the arm); a skill without a script, all its
    objects."""
    if skill.demo is None:
        return skill.objects
    moved = {s["move"]["carry"]["object"] for s in skill.demo.get("steps", [])
             if "carry" in (s.get("move") or {})}
    moved.update(skill.demo.get("expect", {}))
    start = held_at_start(skill)
    return tuple(sorted(moved | ({start} if start else set())))


def movable(cell: Cell, state: CellState, goal: Mapping[str, np.ndarray],
            moves: Mapping[str, tuple[str, ...]]) -> set[str]:
    """The objects worth moving at ``state`` towards ``goal`` (object -> pose (7,)): those off
    it; those that stand where one of them is to go, or in the hand's way of every grasp of one
    where it is or at its goal (:func:`grasp_hits`), or rest on an object that a skill moving
    one of them involves (``moves``: skill -> :func:`moved_objects`), or are such an object and
    not in ``goal``; and the one the hand holds (nearest the hand)."""
    off = [o for o, pose in goal.items() if unmet(cell, state.objects, {o: pose})]
    out = set(off)
    involved = {o for name, moved in moves.items() if set(moved) & out
                for o in cell.skill(name).objects}
    out.update(o for o in involved if o not in goal)
    out.update(t for t, u in resting_on(cell, state.objects).items() if u in involved)
    for o in off:
        out.update(in_the_way(cell, o, goal[o], state.objects))
        for pose in (state.objects[o], goal[o]):   # its pick, its put-down at the goal
            if crowd := grasp_hits(cell, o, pose, state.objects):
                out.add(crowd)
    held = held_object(state)
    return out | {held} if held else out


def blocked(cell: Cell, state: CellState, goal: Mapping[str, np.ndarray]) -> set[str]:
    """The objects off their ``goal`` (object -> pose (7,)) that another object stands in the way
    of there (:func:`~skillcell.placement.in_the_way`): carried there now, they could not be put
    down."""
    return {o for o, pose in goal.items() if unmet(cell, state.objects, {o: pose})
            and in_the_way(cell, o, pose, state.objects)}


def needless(moved: tuple[str, ...], worth: set[str], stage: Mapping[str, np.ndarray],
             state: CellState) -> str | None:
    """Why a skill moving ``moved`` waits at ``state`` when only ``worth`` are worth moving
    towards ``stage`` (object -> pose (7,); :func:`movable`), or None."""
    idle = sorted(set(moved) - worth)
    if not idle:
        return None
    wanted = sorted(o for o in worth if o in stage and o != held_object(state)) or sorted(worth)
    return (f"{', '.join(idle)} {'is' if len(idle) == 1 else 'are'} not to be moved now "
            f"(next: {', '.join(wanted) or 'nothing'})")
