"""The hybrid task-and-motion search over skill models (paper Sec. V-A-2, the Hb-lfd planner).

Best-first search over states *predicted* by the skills' effect models, never simulated. At each
state every skill whose precondition holds (confidence at least ``precondition``) is expanded,
with the task parameters the state gives and, for each free parameter, a few candidate values:

- the carried object's goal (its goal position, its goal heading when in the goal stance);
- where the other skills' preconditions want the object (the mean of their Gaussian over it in
  the robot's frame or another object's, where it is narrow): the paper samples free parameters
  "from the precondition models";
- values drawn uniformly from the parameter's admissible set: none at first; each time the
  search runs out of states it starts again with one more, up to ``samples``.

An edge costs ``1 - log(confidence)``: a step, plus how atypical its start is for the skill. The
search is ordered by cost so far plus ``heuristic`` times the number of unmet goal conditions
(:func:`~skillcell.planning.problems.unmet`, the arm's way home counted too); states are merged
when they agree to ``MERGE`` (position, heading, gap). Nothing here names a task, skill or object:
all comes from the cell config and the bundles.
"""

from __future__ import annotations

import heapq
import itertools
import math
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field, replace

import numpy as np

from skillcell.config import Cell, Skill, held_at_end
from skillcell.errors import SkillcellError
from skillcell.execution.kinematics import ArmKinematics
from skillcell.models.frames import Frame, Layout
from skillcell.placement import in_the_way, resting_on, stance_of, surface_below
from skillcell.planning import admissible
from skillcell.planning.problems import POSITION_TOL, goal_reached, unmet
from skillcell.skills.bundle import SkillBundle
from skillcell.skills.parameters import carried_object, draw_free, task_frames
from skillcell.skills.trajectory import ROBOT
from skillcell.state import CellState

MERGE = (0.01, math.radians(10), 0.01)   # m, rad, m: states closer than this are one search node
MIN_CONFIDENCE = 1e-300
PINNED = 0.01                             # m: a precondition this narrow in x or y names a place
DRAW_TRIES = 20                           # uniform draws of a position before one is clear
ASIDE = 3                                 # skills to move an object out of the way, at least
EXPANSIONS = 2000                         # expanded states per problem, by default


@dataclass(frozen=True)
class Step:
    """One skill of a plan: its free values (a point (3,) m or a yaw (1,) rad), the frames (7,)
    the models see for them, the start's confidence and the state predicted after it."""

    skill: str
    free: dict[str, np.ndarray]
    frames: dict[str, np.ndarray]
    confidence: float
    state: CellState


@dataclass
class Plan:
    """``s0 (a0, TP0) s1 ... sG`` (paper eq. 3) and how the search went."""

    initial: CellState
    steps: list[Step]
    cost: float
    expanded: int
    seconds: float

    @property
    def skills(self) -> tuple[str, ...]:
        """The discrete plan ``xi_d``."""
        return tuple(s.skill for s in self.steps)


class NoPlan(SkillcellError):
    """The search ended without reaching the goal (budget spent or nothing left to expand)."""


@dataclass(frozen=True)
class _Budget:
    """What one :meth:`HybridSearch.solve` may spend: from ``t0`` (``time.perf_counter``),
    ``seconds`` and ``expansions`` expanded states (either may be infinite)."""

    t0: float
    seconds: float
    expansions: float


@dataclass(order=True)
class _Node:
    priority: float
    order: int
    cost: float = field(compare=False)
    state: CellState = field(compare=False)
    steps: tuple[Step, ...] = field(compare=False)
    unmet: list[str] = field(compare=False)


def initial_state(cell: Cell, objects: Mapping[str, np.ndarray], kinematics: ArmKinematics) -> CellState:
    """The state a problem starts in: the arm at home, the gripper open, the objects at their poses."""
    home = np.asarray(cell.robot.home, float)
    return CellState(0.0, home, kinematics.fk(home), cell.robot.gripper_max, cell.robot.gripper_max,
                     False, {k: np.asarray(v, float) for k, v in objects.items()})


class HybridSearch:
    """The exhaustive planner over ``bundles`` (skill name -> bundle) of ``cell``."""

    def __init__(self, cell: Cell, bundles: Mapping[str, SkillBundle], *, precondition: float = 0.01,
                 samples: int = 1, heuristic: float = 1.0, expansions: int | None = EXPANSIONS,
                 time_limit: float | None = None, seed: int = 0) -> None:
        missing = [s for s in cell.skills if s not in bundles]
        if missing:
            raise SkillcellError(f"no skill bundle for {', '.join(missing)} of cell {cell.name}")
        self.cell, self.bundles = cell, dict(bundles)
        self.precondition, self.samples, self.heuristic = precondition, samples, heuristic
        if expansions is None and time_limit is None:
            raise SkillcellError("the hybrid search needs a budget: expansions or a time limit")
        self.expansions, self.time_limit, self.seed = expansions, time_limit, seed
        self.kinematics = ArmKinematics(cell.robot)
        self.home_ee = self.kinematics.fk(np.asarray(cell.robot.home, float))
        self.base = np.asarray(cell.robot.base, float)
        self._wanted = self._precondition_poses()
        self._moves = {name: admissible.moved_objects(cell.skill(name)) for name in cell.skills}

    def _precondition_poses(self) -> dict[str, list[tuple[str, np.ndarray]]]:
        """object -> the places skills' preconditions pin it to, each ``(frame, pose (7,))``: the
        mean of a component's Gaussian over the object's block in one of the model's frames (the
        robot base or another object), where it is narrower than ``PINNED`` (m, standard
        deviation) in x or y (a precondition that holds anywhere adds nothing to random values)."""
        out: dict[str, list[tuple[str, np.ndarray]]] = {}
        for bundle in self.bundles.values():
            model = bundle.precondition
            for p, frame in enumerate(model.frames):
                for i, o in enumerate(model.objects):
                    if frame == o:
                        continue
                    block = slice(8 + 7 * i, 15 + 7 * i)
                    for mean, cov in zip(model.model.means[:, p], model.model.covariances[:, p],
                                         strict=True):
                        if np.sqrt(np.diag(cov)[block][:2]).min() < PINNED:
                            out.setdefault(o, []).append((frame, mean[block]))
        return out

    def _wanted_poses(self, name: str, state: CellState) -> list[np.ndarray]:
        """The world poses (7,) the preconditions pin object ``name`` to in ``state``."""
        out = []
        for frame, local in self._wanted.get(name, []):
            pose = self.base if frame == ROBOT else state.objects.get(frame)
            if pose is not None:
                out.append(Frame.from_pose(pose, Layout.pose_and(0)).to_world(local))
        return out

    # -- the search -----------------------------------------------------------------------------
    def solve(self, state: CellState, goal: Mapping[str, np.ndarray], *, seed: int | None = None,
              time_limit: float | None = None, expansions: int | None = None) -> Plan:
        """A plan from ``state`` to ``goal`` (object -> (7,) pose), the arm home at the end;
        raises :class:`NoPlan`. The goal is pursued in stages (:func:`goal_stages`), each a
        search from where the one before ended: first with the informed candidates only, then,
        each time it runs out of states, again with one more uniform draw per free parameter (up
        to ``samples``). The budget covers all of it: ``expansions`` expanded states and
        ``time_limit`` s, either None for none; given neither, the search's own. Only an
        expansion budget gives the same plan on a busy machine as on an idle one."""
        rng = np.random.default_rng(self.seed if seed is None else seed)
        if time_limit is None and expansions is None:
            time_limit, expansions = self.time_limit, self.expansions
        budget = _Budget(time.perf_counter(), math.inf if time_limit is None else time_limit,
                         math.inf if expansions is None else expansions)
        steps: list[Step] = []
        cost, expanded, now = 0.0, 0, state
        for stage in goal_stages(self.cell, state, goal):
            for draws in range(self.samples + 1):
                try:
                    plan, n = self._search(now, stage, rng, draws, budget, expanded)
                except NoPlan as e:
                    raise NoPlan(f"{e.message}, reaching {_names(stage)}") from None
                expanded += n
                if plan is not None:
                    break
            else:
                raise NoPlan(f"no plan: every state reaching {_names(stage)} was expanded "
                             f"({expanded}, with up to {self.samples} uniform draws per free "
                             "parameter) without reaching the goal")
            steps += plan.steps
            cost += plan.cost
            now = plan.steps[-1].state if plan.steps else now
        return Plan(state, steps, cost, expanded, time.perf_counter() - budget.t0)

    def _search(self, state: CellState, goal: Mapping[str, np.ndarray], rng: np.random.Generator,
                draws: int, budget: _Budget, spent: int) -> tuple[Plan | None, int]:
        """One best-first search with ``draws`` uniform draws per free parameter, within
        ``budget`` of which ``spent`` states are already expanded: the plan (None if the
        frontier empties) and the states expanded."""
        order = itertools.count()
        unmet = goal_reached(self.cell, state, dict(goal), self.home_ee)
        frontier = [_Node(self.heuristic * self._togo(state, goal, unmet), next(order), 0.0, state,
                          (), unmet)]
        seen: set = set()
        expanded = 0
        while frontier:
            node = heapq.heappop(frontier)
            if not node.unmet:
                return Plan(state, list(node.steps), node.cost, expanded, 0.0), expanded
            key = self._key(node.state)
            if key in seen:
                continue
            seen.add(key)
            if spent + expanded >= budget.expansions:
                raise NoPlan(f"no plan within the budget of {budget.expansions} expanded states "
                             f"({draws} uniform draws)")
            if time.perf_counter() - budget.t0 > budget.seconds:
                raise NoPlan(f"no plan within the time limit of {budget.seconds:.3g} s "
                             f"({spent + expanded} states expanded with {draws} uniform draws)")
            expanded += 1
            for step in self.successors(node.state, goal, rng, draws):
                cost = node.cost + 1.0 - math.log(max(step.confidence, MIN_CONFIDENCE))
                unmet = goal_reached(self.cell, step.state, dict(goal), self.home_ee)
                togo = self._togo(step.state, goal, unmet)
                heapq.heappush(frontier, _Node(cost + self.heuristic * togo, next(order), cost,
                                               step.state, (*node.steps, step), unmet))
        return None, expanded

    def _togo(self, state: CellState, goal: Mapping[str, np.ndarray], unmet: list[str]) -> int:
        """The heuristic's count: the unmet goal conditions (``unmet``, the arm's included) and
        ``ASIDE`` for each object in the way (:func:`in_the_way_count`)."""
        return len(unmet) + ASIDE * in_the_way_count(self.cell, state, goal)

    def successors(self, state: CellState, goal: Mapping[str, np.ndarray], rng: np.random.Generator,
                   draws: int = 0) -> Iterator[Step]:
        """Every skill whose precondition holds at ``state``, with each candidate of its free values
        (``draws`` of them uniform)."""
        on = resting_on(self.cell, state.objects)
        movable = admissible.movable(self.cell, state, goal, self._moves)
        for name, bundle in self.bundles.items():
            skill = self.cell.skill(name)
            if (self._moves[name] and not set(self._moves[name]) <= movable
                    or admissible.wrong_hand(skill, state) or admissible.moves_a_load(skill, on)):
                continue
            confidence = bundle.confidence(state, self.base)
            if confidence < self.precondition:
                continue
            for free in self.candidates(skill, state, goal, rng, draws):
                if admissible.hand_hits(self.cell, skill, free, state):
                    continue
                try:
                    frames = task_frames(self.cell, skill, state, free)
                except SkillcellError:   # the object is out of every stance: no target can be set
                    continue
                free_frames = {p.name: frames[p.name] for p in skill.free}
                after = bundle.predict_effect(state, self.base, free_frames)
                after = replace(after, grasped=self._holds_after(skill, after))
                yield Step(name, free, free_frames, confidence, after)

    def _holds_after(self, skill: Skill, after: CellState) -> bool:
        """Whether the hand holds an object after ``skill`` (predicted ``after``): as its script
        expects, else if the gap is under half the gripper's opening."""
        if skill.demo is not None:
            return held_at_end(skill) is not None
        return after.gripper < self.cell.robot.gripper_max / 2

    def candidates(self, skill: Skill, state: CellState, goal: Mapping[str, np.ndarray],
                   rng: np.random.Generator, draws: int = 0) -> list[dict[str, np.ndarray]]:
        """Candidate free values of ``skill`` at ``state`` (see the module); ``[{}]`` if it has none."""
        if not skill.free:
            return [{}]
        carried = carried_object(skill)
        obj = self.cell.objects[carried]
        now = stance_of(obj, state.objects[carried])
        wanted = ([goal[carried]] if carried in goal else []) + self._wanted_poses(carried, state)
        options: dict[str, list[np.ndarray]] = {}
        for p in skill.free:
            values = []
            for pose in wanted:
                if stance_of(obj, pose).name != now.name and pose is not goal.get(carried):
                    continue   # another stance: not reached by this skill
                if p.kind == "position":
                    point = np.r_[pose[:2], surface_below(self.cell, pose, state.objects, exclude=carried)]
                    values.append(point)
                else:
                    there = stance_of(obj, pose)
                    if there.name == now.name and p.range[0] <= there.yaw <= p.range[1]:
                        values.append(np.array([there.yaw]))
            if p.kind == "position":
                values = [v for v in values
                          if not admissible.crowded_target(self.cell, skill, {p.name: v}, state)]
            for _ in range(draws):   # a uniform draw where nothing stands or is to go (aside)
                for _ in range(DRAW_TRIES):
                    v = draw_free(self.cell, skill, rng, state)[p.name]
                    if p.kind != "position" or not (
                            admissible.crowded_target(self.cell, skill, {p.name: v}, state)
                            or admissible.reserved(self.cell, carried, v, state, goal)):
                        values.append(v)
                        break
            options[p.name] = _distinct(values, p.kind)
        names = list(options)
        return [dict(zip(names, combo, strict=True)) for combo in itertools.product(*options.values())]

    def _key(self, state: CellState) -> tuple:
        """What makes two predicted states the same search node (see ``MERGE``)."""
        dp, dyaw, dgap = MERGE
        parts = [tuple(np.round(state.ee[:3] / dp).astype(int)), round(state.gripper / dgap)]
        for name in sorted(state.objects):
            pose, obj = state.objects[name], self.cell.objects[name]
            st = stance_of(obj, pose)
            yaw = st.yaw % (2 * math.pi / obj.symmetry)
            parts += [tuple(np.round(pose[:3] / dp).astype(int)), st.name, round(yaw / dyaw)]
        return tuple(parts)


def goal_stages(cell: Cell, state: CellState, goal: Mapping[str, np.ndarray]
                ) -> list[dict[str, np.ndarray]]:
    """The goals the search reaches one after the other, each adding an object to the one before:
    first the objects already at their goal (kept there from then on), then the others, an
    object after the one its goal rests on (a stack is built from the bottom) and after those
    of its level or below that stand where its goal is or in the hand's way of its every grasp
    there, or whose every grasp, where they are or at their goal, it would stand in the hand's
    way of there
    (:func:`~skillcell.planning.admissible.grasp_hits`), else in the cell's order (a circle of
    them is cut where it closes). The last stage is ``goal``."""
    placed = [o for o in goal if not unmet(cell, state.objects, {o: goal[o]})]
    below = resting_on(cell, {**state.objects, **goal})
    order: list[str] = []

    def level(o: str, seen: tuple[str, ...] = ()) -> int:   # in the goal's stacks, from 0
        under = below.get(o)
        return 0 if under not in goal or under in seen else 1 + level(under, (*seen, o))

    def first(o: str) -> list[str]:
        # what goes before o: its support, what stands in its way or its hand's at its goal, and
        # what its goal would stand in the hand's way of
        crowded = in_the_way(cell, o, goal[o], state.objects)
        there = {o: goal[o]}
        others = {p: state.objects[p] for p in goal if p not in (o, *placed)}
        hands = [p for p in others if admissible.grasp_hits(cell, p, state.objects[p], there)
                 or admissible.grasp_hits(cell, p, goal[p], there)]
        if others and (p := admissible.grasp_hits(cell, o, goal[o], others)):
            crowded.append(p)
        return [p for p in [below.get(o), *crowded, *hands] if p in goal and level(p) <= level(o)]

    def add(o: str, seen: tuple[str, ...] = ()) -> None:
        if o in order or o in placed or o in seen:
            return
        for p in first(o):
            add(p, (*seen, o))
        order.append(o)

    for o in sorted(goal, key=level):
        add(o)
    stages = [{o: goal[o] for o in placed}] if placed else []
    for k in range(len(order)):
        stages.append({o: goal[o] for o in (*placed, *order[:k + 1])})
    return stages or [dict(goal)]


def goal_distance(cell: Cell, state: CellState, goal: Mapping[str, np.ndarray]) -> int:
    """How far ``state`` is from ``goal`` in the search's terms: the objects' unmet goal
    conditions and ``ASIDE`` for each object in the way (:func:`in_the_way_count`)."""
    return (len(unmet(cell, state.objects, dict(goal)))
            + ASIDE * in_the_way_count(cell, state, goal))


def in_the_way_count(cell: Cell, state: CellState, goal: Mapping[str, np.ndarray]) -> int:
    """For each object not yet at its goal, the objects that stand where its goal is."""
    return sum(len(in_the_way(cell, o, pose, state.objects)) for o, pose in goal.items()
               if unmet_for(cell, state, o, pose))


def unmet_for(cell: Cell, state: CellState, name: str, pose: np.ndarray) -> bool:
    """Whether object ``name`` is off its goal ``pose`` in ``state``."""
    return bool(unmet(cell, state.objects, {name: pose}))


def _names(goal: Mapping[str, np.ndarray]) -> str:
    return ", ".join(goal) if goal else "the arm home"


def _distinct(values: list[np.ndarray], kind: str) -> list[np.ndarray]:
    """``values`` without near-repeats (1.5 cm apart, or 5 degrees)."""
    out: list[np.ndarray] = []
    for v in values:
        if kind == "position":
            close = any(np.linalg.norm(v[:2] - u[:2]) < POSITION_TOL for u in out)
        else:
            close = any(abs(math.remainder(float(v[0] - u[0]), 2 * math.pi)) < math.radians(5) for u in out)
        if not close:
            out.append(v)
    return out
