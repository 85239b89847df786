"""What the demonstrator can reach: a drawn goal checked against the skills' demonstration scripts
(the cell config) before it is kept.

Each script that leaves an object it involves at rest is a *move* of that object: from where its
setup places it (regions, stance, heading range) to a stance and places (its expected region, the
regions of the free position it is carried to, the region it is carried onto, or where it was).
A goal is reachable for an object when its goal stance is its start stance or a move changes one
to the other from a placement the object is in or that a move in the start stance puts it in (a
heading no skill turns must then already be in the move's range), and some move leaves it in its
goal stance where the goal has it (within the goal test's 1.5 cm). One level deep, and only what
the scripts say: a goal this reports unreachable is one the demonstrator's scripts do not lead to.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from skillcell.config import Cell, Placement
from skillcell.placement import in_region, round_about_z, stance_of, surface_yaw, wrap
from skillcell.skills.parameters import carried_object

POSITION_TOL = 0.015   # m: the goal test's (problems.py)


@dataclass(frozen=True)
class Move:
    """A script that leaves ``obj`` at rest: from ``need`` to ``stance`` on one of ``places``
    (None: where it was)."""

    skill: str
    obj: str
    need: Placement
    stance: str
    places: tuple[str, ...] | None


def moves(cell: Cell) -> list[Move]:
    """Every move of every object by the cell's scripts (each setup of each skill)."""
    out = []
    for skill in cell.skills.values():
        if skill.demo is None:
            continue
        expect = skill.demo.get("expect", {})
        carried = carried_object(skill)
        for o in skill.objects:
            e = expect.get(o, {})
            if e.get("held", False) or (o != carried and not e):
                continue   # left in the hand, or not moved
            free = {p.name: p for p in skill.free}
            places: tuple[str, ...] | None = None
            if "region" in e:
                places = (e["region"],)
            for step in skill.demo["steps"]:
                carry = (step.get("move") or {}).get("carry", {})
                if carry.get("object") == o and "onto" in carry:
                    places = (carry["onto"],)
                elif carry.get("object") == o and carry.get("position", "keep") in free:
                    places = free[carry["position"]].regions
            for setup in skill.setups:
                need = setup.start.get(o)
                if need is not None:
                    out.append(Move(skill.name, o, need, e.get("stance", need.stance), places))
    return out


def unreachable(cell: Cell, initial: dict[str, np.ndarray], goal: dict[str, np.ndarray],
                goal_placements: dict[str, Placement]) -> str | None:
    """Why the goal is out of the scripts' reach from ``initial`` (see the module), or None."""
    all_moves = moves(cell)
    turned = {o for s in cell.skills.values() for p in s.free if p.kind == "yaw"
              for o in [carried_object(s)]}
    for o, placement in goal_placements.items():
        obj = cell.objects[o]
        start, end = stance_of(obj, initial[o]).name, placement.stance
        mine = [m for m in all_moves if m.obj == o]

        def can_be_at(need: Placement, o=o, start=start, mine=mine, obj=obj) -> bool:
            if need.stance != start:
                return False
            yaw_free = (o in turned or round_about_z(obj)
                        or need.yaw[1] - need.yaw[0] >= 2 * np.pi - 1e-6)
            here = any(in_region(cell, cell.regions[r], initial[o], initial) for r in need.regions)
            if here:
                yaw = wrap(stance_of(obj, initial[o]).yaw
                           - surface_yaw(cell, cell.regions[need.regions[0]], initial))
                return yaw_free or need.yaw[0] <= yaw <= need.yaw[1]
            put = any(m.stance == start and m.need.stance == start and m.places is not None
                      and any(_overlap(cell, a, b) for a in m.places for b in need.regions)
                      for m in mine)
            return put and yaw_free

        if start != end and not any(m.stance == end and can_be_at(m.need) for m in mine):
            return (f"{o}: no script turns it from {start} to {end} from where it is or can "
                    "be put (the scripts' reach)")
        ends = [m for m in mine if m.stance == end and m.places is not None
                and any(in_region(cell, cell.regions[a], goal[o], goal, margin=POSITION_TOL)
                        for a in m.places)]
        if not ends and not (start == end and any(
                in_region(cell, cell.regions[r], goal[o], goal) for r in placement.regions)
                and np.linalg.norm(goal[o][:2] - initial[o][:2]) < 1e-9):
            return f"{o}: no script leaves it {end} where the goal has it"
    return None


def _overlap(cell: Cell, a: str, b: str) -> bool:
    """Whether regions ``a`` and ``b`` share a surface and overlap on it."""
    ra, rb = cell.regions[a], cell.regions[b]
    return (ra.surface == rb.surface and ra.x[0] <= rb.x[1] and rb.x[0] <= ra.x[1]
            and ra.y[0] <= rb.y[1] and rb.y[0] <= ra.y[1])
