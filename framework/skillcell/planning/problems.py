"""A task's problems (paper Sec. IV): an initial and a goal state drawn at random from the cell
config's ``problems`` section under a seed, and the goal test of the benchmark (every object
within 1.5 cm and 10 degrees of its goal, in its goal stance, and the arm home).

Goals respect what the skills can do: an object no skill turns (none has a free yaw parameter
that carries it) keeps the heading it starts with in the drawn goal, and the heading of an object
that looks the same turned by any angle about its axis (a cylinder) is not tested at all; a
symmetric object is tested in its nearest turn.

Problem ``k`` of a split is drawn from its own random stream ``(seed, split, k)``, so the training,
validation and practice sets (:data:`SPLITS`) are disjoint and any problem can be redrawn
alone. With a driver, each
drawn state is made physical: placed, left to settle, and kept as it settled (a cap put on a peg
slides down over it) if it then holds still, every object in the stance drawn and within
``SETTLE_MOVE`` of where it was put; else it is redrawn (counted). So every state is one the
objects rest in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from skillcell.config import Cell, Placement
from skillcell.errors import SkillcellError
from skillcell.execution.driver import Driver
from skillcell.placement import (
    PlacementFailed,
    round_about_z,
    sample_placements,
    stance_of,
    wrap,
)
from skillcell.planning import reach
from skillcell.skills.parameters import carried_object
from skillcell.state import CellState

POSITION_TOL = 0.015            # m
ANGLE_TOL = math.radians(10)    # rad, the goal's yaw
SPLITS = {"training": 0, "validation": 1, "practice": 2}   # practice: solved, then learned from
SETTLE_S = 0.5                  # s an object is left to settle when a drawn state is checked
SETTLE_MOVE = 0.05              # m an object may settle from where it was drawn
MAX_DRAWS = 20                  # draws of one state before the cell config is blamed


@dataclass(frozen=True)
class Problem:
    """One problem: object -> (7,) world pose at the start and in the goal."""

    split: str
    index: int
    seed: int
    initial: dict[str, np.ndarray]
    goal: dict[str, np.ndarray]
    redraws: int = 0
    unreachable: tuple[str, ...] = ()   # why each goal drawn before was dropped

    def to_dict(self) -> dict[str, Any]:
        return {"split": self.split, "index": self.index, "seed": self.seed, "redraws": self.redraws,
                "unreachable": list(self.unreachable),
                "initial": {k: v.tolist() for k, v in self.initial.items()},
                "goal": {k: v.tolist() for k, v in self.goal.items()}}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Problem:
        poses = {part: {k: np.array(v, float) for k, v in d[part].items()} for part in ("initial", "goal")}
        return cls(d["split"], d["index"], d["seed"], poses["initial"], poses["goal"],
                   d.get("redraws", 0), tuple(d.get("unreachable", ())))


def _choose(rng: np.random.Generator, options: dict[str, tuple[Placement, ...]]) -> dict[str, Placement]:
    return {name: placements[rng.integers(len(placements))] for name, placements in options.items()}


def _settled(cell: Cell, driver: Driver, poses: dict[str, np.ndarray]) -> dict[str, np.ndarray] | None:
    """Where objects placed at ``poses`` come to rest, or None if they do not (see the module)."""
    driver.reset(cell.robot.home, cell.robot.gripper_max, poses)
    steps = round(SETTLE_S / driver.control_period)
    driver.step(steps)
    settled = driver.state().objects
    driver.step(steps)
    still = not unmet(cell, driver.state().objects, settled)
    kept = all(np.linalg.norm(settled[o][:3] - p[:3]) <= SETTLE_MOVE
               and stance_of(cell.objects[o], settled[o]).name == stance_of(cell.objects[o], p).name
               for o, p in poses.items())
    return settled if still and kept else None


def draw_problem(cell: Cell, split: str, index: int, seed: int, driver: Driver | None = None) -> Problem:
    """Problem ``index`` of ``split`` (a key of :data:`SPLITS`) under ``seed``."""
    if cell.problems is None:
        raise SkillcellError("the cell config has no problems section to draw problems from", path=cell.path,
                             field="/problems")
    if split not in SPLITS:
        raise SkillcellError(f"split must be one of {', '.join(SPLITS)}, got {split!r}")
    rng = np.random.default_rng([seed, SPLITS[split], index])
    redraws = 0
    dropped: list[str] = []
    placing: list[str] = []
    for _ in range(MAX_DRAWS):
        try:   # an unlucky first object can leave no room for the last: drawn again
            initial = sample_placements(rng, cell, _choose(rng, cell.problems.initial))
            if driver is not None and (initial := _settled(cell, driver, initial)) is None:
                redraws += 1
                continue
            chosen = _choose(rng, cell.problems.goal)
            goal = sample_placements(rng, cell, chosen)
        except PlacementFailed as e:
            placing.append(e.message)
            redraws += 1
            continue
        kept = {o: initial[o] for o in cell.objects if o not in cell.problems.goal}
        goal = {o: _keep_heading(cell, o, pose, initial[o]) for o, pose in goal.items()}
        goal |= kept   # not named in the goal: stays where it started (and supports the same)
        if (why := reach.unreachable(cell, initial, goal, chosen)) is not None:
            dropped.append(why)
            continue
        if driver is not None and (goal := _settled(cell, driver, goal)) is None:
            redraws += 1
            continue
        return Problem(split, index, seed, initial, goal, redraws, tuple(dropped))
    why = f" (out of the scripts' reach: {'; '.join(sorted(set(dropped)))})" if dropped else ""
    why += f" (no room: {'; '.join(sorted(set(placing)))})" if placing else ""
    raise SkillcellError(f"no physically stable, reachable {split} problem {index} in "
                         f"{MAX_DRAWS} draws; the problems section asks for placements the "
                         f"objects cannot rest in or the skills cannot reach{why}",
                         path=cell.path, field="/problems")


def turned_by_skills(cell: Cell, name: str) -> bool:
    """Whether some skill of ``cell`` sets the heading of object ``name`` (a free yaw parameter of
    a skill that carries it)."""
    return any(p.kind == "yaw" and carried_object(s) == name
               for s in cell.skills.values() for p in s.free)


def _keep_heading(cell: Cell, name: str, goal: np.ndarray, start: np.ndarray) -> np.ndarray:
    """The goal pose (7,) of ``name`` with the heading it starts with if no skill turns it (and
    it would not be tested anyway for a round object), else ``goal``."""
    obj = cell.objects[name]
    if turned_by_skills(cell, name):
        return goal
    want = stance_of(obj, goal)
    if want.name is None:
        return goal
    return np.r_[goal[:3], obj.orientation(want.name, stance_of(obj, start).yaw)]


def generate_problems(cell: Cell, split: str, count: int, seed: int,
                      driver: Driver | None = None) -> list[Problem]:
    """Problems ``0 .. count-1`` of ``split``."""
    return [draw_problem(cell, split, k, seed, driver) for k in range(count)]


def unmet(cell: Cell, poses: dict[str, np.ndarray], goal: dict[str, np.ndarray]) -> list[str]:
    """What keeps ``poses`` from the goal: one line per object off by more than the tolerances
    (position, stance, yaw; symmetric objects in their nearest turn); empty when it is reached."""
    out = []
    for name, target in goal.items():
        obj, pose = cell.objects[name], poses[name]
        miss = float(np.linalg.norm(pose[:3] - target[:3]))
        want, have = stance_of(obj, target), stance_of(obj, pose)
        if miss > POSITION_TOL:
            out.append(f"{name} is {100 * miss:.1f} cm from its goal")
        if have.name != want.name:
            out.append(f"{name} is {have.name or 'tilted'}, not {want.name}")
        elif round_about_z(obj):
            continue   # the same at every heading
        elif _yaw_miss(have.yaw, want.yaw, obj.symmetry) > ANGLE_TOL:
            out.append(f"{name} is {math.degrees(_yaw_miss(have.yaw, want.yaw, obj.symmetry)):.0f} deg "
                       "from its goal yaw")
    return out


def goal_reached(cell: Cell, state: CellState, goal: dict[str, np.ndarray], home_ee: np.ndarray) -> list[str]:
    """:func:`unmet` and, if the arm is not home (``home_ee`` (7,) its pose there), that too."""
    out = unmet(cell, state.objects, goal)
    miss = float(np.linalg.norm(state.ee[:3] - home_ee[:3]))
    if miss > POSITION_TOL:
        out.append(f"the arm is {100 * miss:.1f} cm from home")
    return out


def _yaw_miss(a: float, b: float, symmetry: int) -> float:
    step = 2 * math.pi / symmetry
    d = wrap(a - b)
    return min(abs(wrap(d - k * step)) for k in range(symmetry))
