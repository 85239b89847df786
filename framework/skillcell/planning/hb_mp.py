"""Hb-mp (paper Sec. VI-C): the hybrid search over skills made by a motion planner, the simulator
its model, "distance to goal" its heuristic; no learned skill model at all.

A skill is made from what the cell config says of it: its script's keyframes (a grasp of an
object from the config's grasps, a lift, a carry to a put-down pose or a re-orientation given by
the stances, regions and free values, a retreat, the way home) and finger commands. Each move to
a keyframe is a joint path from the arm's joints to the keyframe's IK solution: the straight
segment where it is free, else RRT-Connect's (OMPL), within the joint limits and collision-free
against the fixtures and the other objects, the held object moving with the hand
(:mod:`~skillcell.execution.collision`; the skill's own objects are what its fingers touch and
are not tested against the arm). The skill is run on a copy of
the cell (a driver with :class:`~skillcell.execution.driver.Snapshots`: every search node is a
saved simulator state), and its outcome is whatever the copy observes.

The search is best-first over the simulated states, ordered by skills so far plus ``heuristic``
times the goal test's unmet conditions (:func:`~skillcell.planning.problems.goal_reached`). The
candidate free values of a skill: the carried object's goal (its position, its heading), the
places the config's demonstration setups of other skills start from (a region's centre and its
yaw range's middle), and ``draws`` uniform draws from the parameter's admissible set. The budget
is counted in expanded states, so that a search is the same on any machine.

OMPL draws RRT-Connect's samples from one generator per process, seeded before its first use
(:func:`seed_ompl`); a process that runs one search problem after another repeats exactly.
"""

from __future__ import annotations

import heapq
import itertools
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pinocchio as pin

from skillcell.config import Cell, Skill
from skillcell.errors import SkillcellError
from skillcell.execution.collision import CollisionModel
from skillcell.execution.driver import Driver, Snapshots
from skillcell.execution.kinematics import ArmKinematics, Unreachable, pose_to_se3
from skillcell.execution.motion import JointReference, MotionPath
from skillcell.execution.trial import settle
from skillcell.placement import region_to_world, stance_of, surface_below
from skillcell.planning import online
from skillcell.planning.admissible import held_object, refusal
from skillcell.planning.baselines import HB_MP, departure
from skillcell.planning.online import Episode, unchanged
from skillcell.planning.planner import MotionPlanner
from skillcell.planning.problems import Problem, goal_reached
from skillcell.skills.parameters import carried_object, draw_free
from skillcell.skills.script import move_poses
from skillcell.state import CellState

EXPANSIONS = 40      # states expanded per search, at most (the budget)
DRAWS = 1            # uniform draws per free parameter and expansion
ITERATIONS = 2000    # RRT-Connect iterations per joint path, at most
DENSE = 0.05         # rad: the most a joint turns between two waypoints sent to the arm
SPEED_SHARE = 0.3    # of the velocity limit: how fast a planned move goes, at most
GRASP_S = 0.5        # s of closed fingers in the copy before a held object is taken as held
MERGE = (0.01, math.radians(10))   # m, rad: simulated states closer than this are one node
_seeded: list[int] = []


def seed_ompl(seed: int) -> None:
    """Seed OMPL's sample generator, once per process (OMPL ignores later seeds)."""
    from ompl import util as ou
    if not _seeded:
        ou.setLogLevel(ou.LOG_NONE)   # a failed query is reported by its caller
        ou.RNG.setSeed(max(1, int(seed) % 2**31))
        _seeded.append(seed)


class JointPlanner:
    """RRT-Connect (OMPL) in the arm's joint space (rad), within ``kinematics``' joint limits, a
    configuration valid where ``collision`` finds no contact at the finger gap of the query."""

    def __init__(self, kinematics: ArmKinematics, collision: CollisionModel, *,
                 iterations: int = ITERATIONS) -> None:
        from ompl import base as ob
        self.collision, self.iterations = collision, iterations
        space = ob.RealVectorStateSpace(7)
        bounds = ob.RealVectorBounds(7)
        for j in range(7):
            bounds.setLow(j, float(kinematics.lower[j]))
            bounds.setHigh(j, float(kinematics.upper[j]))
        space.setBounds(bounds)
        self.si = ob.SpaceInformation(space)
        self.si.setStateValidityChecker(lambda s: self.collision.hit(
            [s[j] for j in range(7)], self._gap) is None)
        self.si.setStateValidityCheckingResolution(0.02 / space.getMaximumExtent())
        self.si.setup()
        self._gap = 0.0
        self.queries = self.searched = 0   # joint paths asked for, and those RRT-Connect searched

    def plan(self, start: np.ndarray, goal: np.ndarray, gap: float) -> np.ndarray | None:
        """A collision-free joint path (K, 7) from ``start`` to ``goal`` (7,) at finger gap
        ``gap`` (m): the straight segment if it is free, else RRT-Connect's path, shortened;
        None if either end collides or RRT-Connect finds none within ``iterations``."""
        from ompl import base as ob
        from ompl import geometric as og
        self.queries += 1
        self._gap = gap
        if self.collision.hit(start, gap) is not None or self.collision.hit(goal, gap) is not None:
            return None
        if self.collision.first_hit(np.array([start, goal]), gap) is None:
            return np.array([start, goal])
        self.searched += 1
        pdef = ob.ProblemDefinition(self.si)
        a, b = self.si.allocState(), self.si.allocState()
        for j in range(7):
            a[j], b[j] = float(start[j]), float(goal[j])
        pdef.setStartAndGoalStates(a, b)
        rrt = og.RRTConnect(self.si)
        rrt.setProblemDefinition(pdef)
        rrt.setup()
        count = itertools.count()
        solved = rrt.solve(ob.PlannerTerminationCondition(lambda: next(count) >= self.iterations))
        if not pdef.hasExactSolution() or not solved:
            return None
        path = pdef.getSolutionPath()
        og.PathSimplifier(self.si).reduceVertices(path)
        return np.array([[s[j] for j in range(7)] for s in path.getStates()])


@dataclass(frozen=True)
class MotionStep:
    """One skill of an Hb-mp plan: its free values (a point (3,) m or a yaw (1,) rad), the joint
    references it sent to the copy in turn, and the state the copy observed after it."""

    skill: str
    free: dict[str, np.ndarray]
    references: tuple[JointReference, ...]
    state: CellState


@dataclass
class MotionPlan:
    """Skills from ``initial`` to the goal, and how the search went: states expanded, skills
    simulated, joint paths planned (RRT-Connect searched for ``searched`` of them), seconds."""

    initial: CellState
    steps: list[MotionStep]
    expanded: int
    simulated: int
    planned: int
    searched: int
    seconds: float

    @property
    def skills(self) -> tuple[str, ...]:
        return tuple(s.skill for s in self.steps)


class NoMotionPlan(SkillcellError):
    """The search ended without reaching the goal (budget used up, or nothing left to expand);
    ``effort`` is the plan it did not find, with no steps: what the search spent."""

    def __init__(self, message: str, effort: MotionPlan) -> None:
        super().__init__(message)
        self.effort = effort


class NotDone(Exception):
    """A skill that cannot be made here (no keyframe reached, no joint path)."""


@dataclass(order=True)
class _Node:
    priority: float
    order: int
    state: CellState = field(compare=False)
    token: Any = field(compare=False)
    steps: tuple[MotionStep, ...] = field(compare=False)
    unmet: list[str] = field(compare=False)


class HbMp:
    """The Hb-mp planner of ``cell``: its copy of the cell is the cell's driver plugin (it must
    offer :class:`~skillcell.execution.driver.Snapshots`); ``expansions`` is the budget per
    search, the rest as the module says."""

    def __init__(self, cell: Cell, driver: Driver, *, expansions: int = EXPANSIONS,
                 draws: int = DRAWS, iterations: int = ITERATIONS, heuristic: float = 1.0,
                 seed: int = 0) -> None:
        if not isinstance(driver, Snapshots):
            raise SkillcellError(f"Hb-mp needs a driver that saves and restores the cell's state; "
                                 f"{cell.driver.plugin}'s does not", path=cell.path,
                                 field="/driver/plugin", value=cell.driver.plugin)
        seed_ompl(seed)
        self.cell, self.driver, self.seed = cell, driver, seed
        self.expansions, self.draws, self.heuristic = expansions, draws, heuristic
        self.motion = MotionPath(cell.robot, driver)
        self.kinematics = self.motion.kinematics
        self.collision = CollisionModel(cell)
        self.joints = JointPlanner(self.kinematics, self.collision, iterations=iterations)
        self.home_ee = self.kinematics.fk(np.asarray(cell.robot.home, float))
        self._starts = _demo_starts(cell)

    def close(self) -> None:
        self.driver.close()

    # -- the search -----------------------------------------------------------------------------
    def solve(self, state: CellState, goal: Mapping[str, np.ndarray], *, seed: int | None = None,
              expansions: int | None = None) -> MotionPlan:
        """A plan from the observed ``state`` to ``goal`` (object -> (7,) pose), the arm home at
        the end, found within ``expansions`` expanded states (default the planner's); raises
        :class:`NoMotionPlan`."""
        rng = np.random.default_rng(self.seed if seed is None else seed)
        budget = self.expansions if expansions is None else expansions
        t0 = time.perf_counter()
        planned, searched = self.joints.queries, self.joints.searched
        start = self._copy_of(state)
        order = itertools.count()
        unmet = self._unmet(start, goal)
        frontier = [_Node(self.heuristic * len(unmet), next(order), start, self.driver.save(), (),
                          unmet)]
        seen: set = set()
        expanded = simulated = 0

        def done(steps: tuple[MotionStep, ...]) -> MotionPlan:
            return MotionPlan(state, list(steps), expanded, simulated,
                              self.joints.queries - planned, self.joints.searched - searched,
                              time.perf_counter() - t0)

        while frontier:
            node = heapq.heappop(frontier)
            if not node.unmet:
                return done(node.steps)
            key = self._key(node.state)
            if key in seen:
                continue
            seen.add(key)
            if expanded >= budget:
                raise NoMotionPlan(f"no plan within the budget of {budget} expanded states "
                                   f"({simulated} skills simulated)", done(()))
            expanded += 1
            for name, free in self._candidates(node.state, goal, rng):
                self.driver.restore(node.token)
                simulated += 1
                try:
                    step = self.run(name, free, node.state)
                except NotDone:
                    continue
                if unchanged(node.state, step.state):
                    continue
                unmet = self._unmet(step.state, goal)
                steps = (*node.steps, step)
                heapq.heappush(frontier, _Node(len(steps) + self.heuristic * len(unmet),
                                               next(order), step.state, self.driver.save(), steps,
                                               unmet))
        raise NoMotionPlan(f"no plan: every state reached was expanded ({expanded}, "
                           f"{simulated} skills simulated) without reaching the goal", done(()))

    def _unmet(self, state: CellState, goal: Mapping[str, np.ndarray]) -> list[str]:
        return goal_reached(self.cell, state, dict(goal), self.home_ee)

    def _copy_of(self, state: CellState) -> CellState:
        """Put the copy in the observed ``state`` (an object held stays held); its state then."""
        self.driver.reset(state.joints, state.gripper_command, state.objects)
        if state.grasped:
            self.driver.command(state.joints, 0.0)
            self.driver.step(round(GRASP_S / self.driver.control_period))
        return settle(self.motion)

    def _key(self, state: CellState) -> tuple:
        dp, dyaw = MERGE
        parts: list = [tuple(np.round(state.ee[:3] / dp).astype(int)), state.grasped]
        for name in sorted(state.objects):
            pose, obj = state.objects[name], self.cell.objects[name]
            st = stance_of(obj, pose)
            yaw = st.yaw % (2 * math.pi / obj.symmetry)
            parts += [tuple(np.round(pose[:3] / dp).astype(int)), st.name, round(yaw / dyaw)]
        return tuple(parts)

    def _candidates(self, state: CellState, goal: Mapping[str, np.ndarray],
                    rng: np.random.Generator) -> list[tuple[str, dict[str, np.ndarray]]]:
        """Every scripted skill with each candidate of its free values that the geometry allows
        at ``state`` (:func:`~skillcell.planning.admissible.refusal`)."""
        out = []
        for name, skill in self.cell.skills.items():
            if skill.demo is None:
                continue
            for free in self._free_values(skill, state, goal, rng):
                if refusal(self.cell, skill, free, state) is None:
                    out.append((name, free))
        return out

    def _free_values(self, skill: Skill, state: CellState, goal: Mapping[str, np.ndarray],
                     rng: np.random.Generator) -> list[dict[str, np.ndarray]]:
        if not skill.free:
            return [{}]
        carried = carried_object(skill)
        obj = self.cell.objects[carried]
        options: dict[str, list[np.ndarray]] = {}
        for p in skill.free:
            values: list[np.ndarray] = []
            if carried in goal:
                there = stance_of(obj, goal[carried])
                values.append(np.r_[goal[carried][:2], surface_below(
                    self.cell, goal[carried], state.objects, exclude=carried)]
                    if p.kind == "position" else np.array([there.yaw]))
            for region, yaw in self._starts.get(carried, []):
                if p.kind == "position" and region in p.regions:
                    r = self.cell.regions[region]
                    centre = np.array([sum(r.x) / 2, sum(r.y) / 2])
                    values.append(region_to_world(self.cell, r, centre, state.objects))
                elif p.kind == "yaw" and yaw is not None:
                    values.append(np.array([yaw]))
            values += [draw_free(self.cell, skill, rng, state)[p.name] for _ in range(self.draws)]
            options[p.name] = values
        names = list(options)
        return [dict(zip(names, combo, strict=True))
                for combo in itertools.product(*options.values())]

    # -- a skill made by the motion planner -----------------------------------------------------
    def run(self, name: str, free: Mapping[str, np.ndarray], state: CellState) -> MotionStep:
        """Make skill ``name`` with ``free`` from the copy's ``state`` and run it on the copy, a
        move of its script at a time (each planned from what the copy observes after the one
        before); raises :class:`NotDone` if a keyframe or a joint path cannot be had."""
        skill = self.cell.skill(name)
        references = []
        gap = state.gripper_command if not state.grasped else 0.0
        for step in skill.demo["steps"]:
            now = self.driver.state()
            command = step.get("gripper", gap)
            target_gap = {"open": self.cell.robot.gripper_max, "close": 0.0}.get(command, command)
            move = step.get("move")
            if move is None:
                path = np.array([now.joints, now.joints])
            else:
                goals = self._keyframes(move, skill, free, now)
                path = self._path(skill, now, goals, gap)
            reference = _timed(path, gap, float(target_gap), step["duration"],
                               self.motion.max_velocity[:7])
            self.motion.execute(reference)
            references.append(reference)
            gap = float(target_gap)
        return MotionStep(name, dict(free), tuple(references), settle(self.motion))

    def _path(self, skill: Skill, now: CellState, goals: list[np.ndarray],
              gap: float) -> np.ndarray:
        """A joint path (K, 7) from the arm's joints to the first of the end-effector poses
        ``goals`` (7,) that IK reaches and that a collision-free path leads to."""
        held = held_object(now)
        self.collision.place(now.objects, ignore=skill.objects, held=held, joints=now.joints,
                             gripper=gap)
        for pose in goals:
            try:
                q = self.kinematics.ik(pose, now.joints).joints
            except Unreachable:
                continue
            path = self.joints.plan(now.joints, q, gap)
            if path is not None:
                return path
        raise NotDone(f"{skill.name}: no keyframe reached")

    def _keyframes(self, move: Mapping[str, Any], skill: Skill, free: Mapping[str, np.ndarray],
                   now: CellState) -> list[np.ndarray]:
        """The end-effector poses (7,) a move of the script may end at, best first."""
        try:
            poses = move_poses(self.cell, move, free, now.ee, now.ee, now.objects, self.home_ee)
        except SkillcellError as e:
            raise NotDone(e.message) from None
        return sorted(poses, key=lambda g: _angle(g, now.ee))


def _demo_starts(cell: Cell) -> dict[str, list[tuple[str, float | None]]]:
    """object -> the (region, yaw or None) the config's demonstration setups start it on, where
    a setup names one region (the places a skill is shown to work from)."""
    out: dict[str, list[tuple[str, float | None]]] = {}
    for skill in cell.skills.values():
        for setup in skill.setups:
            for name, placement in setup.start.items():
                if len(placement.regions) != 1:
                    continue
                lo, hi = placement.yaw
                yaw = None if hi - lo >= 2 * math.pi - 1e-6 else (lo + hi) / 2
                entry = (placement.regions[0], yaw)
                if entry not in out.setdefault(name, []):
                    out[name].append(entry)
    return out


def _timed(path: np.ndarray, gap: float, target_gap: float, duration: float,
           max_velocity: np.ndarray) -> JointReference:
    """The joint reference through ``path`` (K, 7) rad, waypoints at most ``DENSE`` apart, timed
    by their distance over at least ``duration`` s and at most ``SPEED_SHARE`` of the velocity
    limits (7,), the finger gap going from ``gap`` to ``target_gap`` (m) along it."""
    dense = [path[0]]
    for a, b in itertools.pairwise(path):
        n = max(1, int(np.ceil(np.abs(b - a).max() / DENSE)))
        dense += [a + s * (b - a) for s in np.linspace(0, 1, n + 1)[1:]]
    q = np.array(dense[1:])
    cost = (np.abs(np.diff(dense, axis=0)) / (SPEED_SHARE * max_velocity)).max(axis=1)   # s
    total = max(duration, float(cost.sum()))
    share = np.cumsum(cost) / cost.sum() if cost.sum() > 0 else np.linspace(0, 1, len(q) + 1)[1:]
    return JointReference(share * total, q, gap + (target_gap - gap) * share)




def _angle(a: np.ndarray, b: np.ndarray) -> float:
    """rad between the orientations of two poses (7,)."""
    return float(np.linalg.norm(pin.log3(pose_to_se3(a).rotation.T @ pose_to_se3(b).rotation)))




SEARCHES = 3   # searches per validation problem at most: the first and two re-plans


def solve_with_hb_mp(cell: Cell, planner: MotionPlanner, motion: MotionPath, problem: Problem, *,
                     seed: int = 0, searches: int = SEARCHES) -> Episode:
    """Put the cell in ``problem``'s initial state and solve it with ``planner``: search from the
    observed state, send each step's joint references to the arm, and search again from the
    observed state when a step departs from the copy's outcome (an object off it by the goal
    test's tolerances), at most ``searches`` times. ``planning_s`` is the searches' time; each
    search is one decision record (``planner`` ``hb-mp``: its budget, effort, plan or why there
    was none, the skills executed and why the plan was left)."""
    t0 = time.perf_counter()
    motion.driver.reset(cell.robot.home, cell.robot.gripper_max, problem.initial)
    state = settle(motion)
    home = motion.kinematics.fk(np.asarray(cell.robot.home, float))
    episode = Episode(problem, False, None)
    for k in range(searches):
        missing = goal_reached(cell, state, problem.goal, home)
        if not missing:
            break
        record: dict[str, Any] = {"planner": HB_MP, "budget_expansions": planner.expansions,
                                  "t_ms": 0.0, "plan": None, "expanded": None, "no_plan": None,
                                  "executed": [], "left_plan": None}
        episode.decisions.append(record)
        try:
            plan = planner.solve(state, problem.goal, seed=seed + 1000 * problem.index + k)
        except NoMotionPlan as e:
            effort = e.effort
            record.update(no_plan=e.message)
            episode.fail(online.NO_PLAN, f"no plan (search {k + 1}): {e.message}")
        else:
            effort = plan
            record["plan"] = [{"skill": s.skill,
                               "free": {n: v.tolist() for n, v in s.free.items()}}
                              for s in plan.steps]
        episode.planning_s += effort.seconds
        record.update(t_ms=1e3 * effort.seconds, expanded=effort.expanded,
                      simulated=effort.simulated, joint_paths=effort.planned,
                      rrt_connect=effort.searched)
        if record["no_plan"] is not None:
            break
        for step in plan.steps:
            for reference in step.references:
                motion.execute(reference)
            state = settle(motion)
            episode.skills.append(step.skill)
            record["executed"].append(step.skill)
            off = departure(cell, step.state, state)
            if off is not None:
                episode.fail(online.OFF_PREDICTION, f"{step.skill} departed from the copy: {off}")
                record["left_plan"] = episode.reason
                break
    missing = goal_reached(cell, state, problem.goal, home)
    if not missing:
        episode.succeed()
    elif episode.reason is None or episode.decisions[-1]["no_plan"] is None:
        episode.fail(online.SEARCHES_SPENT,
                     f"goal not reached after {len(episode.decisions)} searches "
                     f"({'; '.join(missing)})"
                     + (f"; last: {episode.reason}" if episode.reason else ""))
    episode.total_s = time.perf_counter() - t0
    return episode
