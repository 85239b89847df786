"""Baselines beside the GTN (shared BENCHMARK.md, issue 17), run on the same validation problems.

**Hb-lfd online**: the hybrid search (the cell's search planner) plans from the observed state
and its plan is executed skill by skill on the arm the way the GTN's loop executes a skill
(:class:`~skillcell.planning.online.OnlineLoop`: the geometry's refusals, the reference checks with
the plan's next skills looked ahead, the learned skill run); it plans again from the observed
state when a skill cannot be done (refused, unreachable, not startable), when a skill's outcome
departs from its prediction (an object off the predicted pose by the goal test's tolerances),
or when the plan ends short of the goal. All searches of one problem share one budget of
``EXPANSIONS`` expanded states (:class:`Budget`), so that the same seed gives the same episodes
on a busy machine as on an idle one.

**MLP and NPI** (learned policies, :mod:`skillcell.planning.policy`, which needs PyTorch): at each
step the policy picks the next skill and its free values from the observed state (and, the NPI,
the steps before); the skill runs as Hb-lfd's do (:func:`run_step`), the policy's own choices
at the predicted states looked ahead. A policy ends at its end class (judged by the goal test),
after ``MAX_STEPS`` skills, when its skill cannot be done, or when it chooses again a skill that
left the cell as it found it.
"""

from __future__ import annotations

import importlib.util
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from skillcell.bus.codec import state_message
from skillcell.config import Cell
from skillcell.errors import SkillcellError
from skillcell.execution.latency import Latency
from skillcell.execution.motion import MotionPath
from skillcell.execution.trial import run_learned, settle
from skillcell.planning import online
from skillcell.planning.admissible import refusal
from skillcell.planning.gtn import END, START
from skillcell.planning.online import Episode, Follow
from skillcell.planning.planner import Policy, SearchPlanner
from skillcell.planning.problems import Problem, goal_reached, unmet
from skillcell.planning.search import NoPlan, Plan
from skillcell.plugins import Hooks
from skillcell.skills.bundle import SkillBundle
from skillcell.state import CellState

HB_LFD, HB_MP, MLP, NPI = "hb-lfd", "hb-mp", "mlp", "npi"
POLICIES = (MLP, NPI)   # learned policies: planner plugins of these names, needing PyTorch
BASELINES = (HB_LFD, HB_MP, *POLICIES)
NAMES = {HB_LFD: "Hb-lfd", HB_MP: "Hb-mp", MLP: "MLP", NPI: "NPI"}   # as the paper names them
DESCRIPTIONS = {
    MLP: "a 3-layer feed-forward network from (state, goal) to the next skill and its free "
         "parameters",
    NPI: "an LSTM policy over the last 5 steps (state, goal, skill run before) to the next skill "
         "and its free parameters"}
NO_OMPL = ("the Hb-mp baseline needs OMPL: pip install 'skillcell[baselines]' (in a checkout: "
           "pip install -e '.[baselines]')")
NO_TORCH = ("the MLP and NPI baselines need PyTorch: pip install 'skillcell[baselines]' (in a "
            "checkout: pip install -e '.[baselines]')")
EXPANSIONS = 250  # Hb-lfd's states per problem: about 100 x the GTN's planning (README, Baselines)
SEARCHES = 5      # searches per problem at most: the first and four re-plans
ALTERNATIVES = 3  # a policy's runners-up kept in its decision record


def require(baselines: Sequence[str]) -> None:
    """Refuse ``baselines`` naming a learned policy when PyTorch is not installed, or Hb-mp
    when OMPL is not."""
    wanted = [b for b in baselines if b in POLICIES]
    if wanted and importlib.util.find_spec("torch") is None:
        raise SkillcellError(f"{', '.join(wanted)}: {NO_TORCH}")
    if HB_MP in baselines and importlib.util.find_spec("ompl") is None:
        raise SkillcellError(f"{HB_MP}: {NO_OMPL}")


@dataclass(frozen=True)
class Budget:
    """What the searches of one problem may spend together: ``expansions`` expanded states and
    ``seconds`` of planning, either None for no bound of that kind (not both)."""

    expansions: int | None = None
    seconds: float | None = None

    def __post_init__(self) -> None:
        assert self.expansions is not None or self.seconds is not None, "a budget bounds something"

    def left(self, expanded: int, seconds: float) -> dict[str, Any]:
        """What is left after ``expanded`` states and ``seconds`` s, as the search's keyword
        arguments ``expansions`` and ``time_limit`` (only the bounds there are)."""
        return {**({"expansions": self.expansions - expanded}
                   if self.expansions is not None else {}),
                **({"time_limit": self.seconds - seconds} if self.seconds is not None else {})}

    def spent(self, left: Mapping[str, Any]) -> str | None:
        """Why nothing is ``left``, if it is so: which bound is used up."""
        if left.get("expansions", 1) <= 0:
            return f"the budget of {self.expansions} expanded states is used up"
        if left.get("time_limit", 1) <= 0:
            return f"the time limit of {self.seconds:.3g} s is used up"
        return None


def solve_with_search(cell: Cell, search: SearchPlanner, bundles: Mapping[str, SkillBundle],
                      motion: MotionPath, problem: Problem, budget: Budget, *, seed: int = 0,
                      searches: int = SEARCHES, max_steps: int = online.MAX_STEPS,
                      on_cycle: Callable[[str, int], None] | None = None) -> Episode:
    """Put the cell in ``problem``'s initial state and solve it with ``search``,
    planning again from the observed state as the module says, at most ``searches`` times and
    ``max_steps`` skills, all searches within ``budget``; ``on_cycle(skill, cycle)`` after every
    control cycle (as for :class:`~skillcell.planning.online.OnlineLoop`). ``planning_s`` is the
    searches' time; each search is one decision record (``planner`` ``hb-lfd``: where it
    started, what was left of the budget, the plan and its effort or why there was none, the
    skills executed and why the plan was left)."""
    t0 = time.perf_counter()
    motion.driver.reset(cell.robot.home, cell.robot.gripper_max, problem.initial)
    settle(motion)
    episode = Episode(problem, False, None)
    search_on(cell, search, bundles, motion, episode, START, budget, seed=seed,
              searches=searches, max_steps=max_steps, on_cycle=on_cycle)
    episode.total_s = time.perf_counter() - t0
    return episode


def search_on(cell: Cell, search: SearchPlanner, bundles: Mapping[str, SkillBundle],
              motion: MotionPath, episode: Episode, node: str, budget: Budget, *, seed: int = 0,
              searches: int = SEARCHES, max_steps: int = online.MAX_STEPS,
              on_cycle: Callable[[str, int], None] | None = None,
              before_step: Callable[[], None] | None = None, hooks: Hooks | None = None) -> None:
    """Go on with ``episode`` from the arm's current state (after skill ``node``) by searching and
    executing as :func:`solve_with_search` does, until the searches from here have spent
    ``budget`` or ``episode.skills`` reaches ``max_steps``; sets its outcome, appends its
    decision records. ``before_step()`` is called before each skill (a pause) and ``hooks`` get
    each skill's start and end, as in :class:`~skillcell.planning.online.OnlineLoop`."""
    problem = episode.problem
    state = motion.driver.state()
    home = motion.kinematics.fk(np.asarray(cell.robot.home, float))
    expanded, planning_before = 0, episode.planning_s
    for k in range(searches):
        missing = goal_reached(cell, state, problem.goal, home)
        if not missing:
            episode.succeed()
            break
        if len(episode.skills) >= max_steps:
            episode.fail(online.STEP_LIMIT,
                         f"no goal after {max_steps} skills ({'; '.join(missing)})")
            break
        left = budget.left(expanded, episode.planning_s - planning_before)
        record: dict[str, Any] = {"planner": HB_LFD, "node": node,
                                  "budget_expansions": left.get("expansions"),
                                  "budget_s": left.get("time_limit"), "t_ms": 0.0, "plan": None,
                                  "expanded": None, "no_plan": None, "executed": [],
                                  "left_plan": None}
        episode.decisions.append(record)
        if k:   # why the last plan was left, or that it ended short of the goal
            episode.decisions[-2]["left_plan"] = (episode.decisions[-2]["left_plan"]
                                                  or "the plan ended short of the goal: "
                                                  + "; ".join(missing))
        spent = budget.spent(left)
        if spent is not None:
            record["no_plan"] = spent
            episode.fail(online.NO_PLAN, f"no plan from {node} (search {k + 1}): {spent}")
            break
        t = time.perf_counter()
        try:
            plan = search.solve(state, problem.goal, seed=seed + 1000 * problem.index + k, **left)
        except NoPlan as e:
            seconds = time.perf_counter() - t
            episode.planning_s += seconds
            record.update(no_plan=e.message, t_ms=1e3 * seconds)
            episode.fail(online.NO_PLAN, f"no plan from {node} (search {k + 1}): {e.message}")
            break
        episode.planning_s += plan.seconds
        expanded += plan.expanded
        record.update(t_ms=1e3 * plan.seconds, expanded=plan.expanded,
                      plan=[{"skill": s.skill, "free": {n: v.tolist() for n, v in s.free.items()}}
                            for s in plan.steps])
        state, node, left_plan = _execute(cell, bundles, motion, plan, state, node, episode,
                                          max_steps, on_cycle, before_step, hooks or Hooks())
        record["left_plan"] = left_plan
    else:
        missing = goal_reached(cell, state, problem.goal, home)
        if not missing:
            episode.succeed()
        else:
            episode.fail(online.SEARCHES_SPENT, f"goal not reached after {searches} searches "
                         f"({'; '.join(missing)}); last plan left: "
                         f"{episode.decisions[-1]['left_plan'] or 'it ended short of the goal'}")


@dataclass(frozen=True)
class PolicyDecision:
    """A learned policy's next ``skill`` (``END``: it ends) after ``node`` and its free values (a
    point (3,) m, world, or a yaw (1,) rad), the score it gives each class (trained towards 1 for
    the class taken, 0 for the others; ``skill`` has the highest) and the time it took (s)."""

    planner: str
    node: str
    skill: str
    free: dict[str, np.ndarray]
    scores: dict[str, float]
    seconds: float

    def to_dict(self) -> dict[str, Any]:
        others = sorted((k for k in self.scores if k != self.skill), key=lambda k: -self.scores[k])
        return {"planner": self.planner, "node": self.node, "skill": self.skill,
                "score": self.scores[self.skill],
                "alternatives": [{"skill": k, "score": self.scores[k]}
                                 for k in others[:ALTERNATIVES]],
                "free": {k: v.tolist() for k, v in self.free.items()}, "t_ms": 1e3 * self.seconds}


def solve_with_policy(cell: Cell, policy: Policy, bundles: Mapping[str, SkillBundle],
                      motion: MotionPath, problem: Problem, *, max_steps: int = online.MAX_STEPS,
                      on_cycle: Callable[[str, int], None] | None = None) -> Episode:
    """Put the cell in ``problem``'s initial state and pursue its goal with ``policy``, a skill
    at a time, until it ends as the module says; ``on_cycle`` as for :func:`solve_with_search`.
    Each decision is one record (:meth:`PolicyDecision.to_dict`, with what became of its
    skill); ``planning_s`` is the decisions' time, as the GTN's counts its decisions."""
    t0 = time.perf_counter()
    motion.driver.reset(cell.robot.home, cell.robot.gripper_max, problem.initial)
    state = settle(motion)
    home = motion.kinematics.fk(np.asarray(cell.robot.home, float))
    episode = Episode(problem, False, None)
    history = [(START, state)]
    idle = None   # the last skill, if it left the cell as it found it
    for _ in range(max_steps):
        decision = policy.decide(history, problem.goal)
        episode.planning_s += decision.seconds
        record = decision.to_dict()
        episode.decisions.append(record)
        if decision.skill == END:
            missing = goal_reached(cell, state, problem.goal, home)
            episode.success = not missing
            if missing:
                record["goal_not_met"] = "; ".join(missing)
                episode.fail(online.OFF_GOAL,
                             f"ended with the goal not met: {record['goal_not_met']}")
            break
        if decision.skill == idle:
            record["chosen_again"] = True
            episode.fail(online.STUCK_AGAIN,
                         f"{idle} chosen again after it left the cell as it found it")
            break
        done = run_step(cell, bundles, motion, decision.skill, decision.free, state,
                        policy_follow(policy, history, problem.goal), on_cycle)
        if done.observed is None:
            record["not_done"] = done.failed or f"{decision.skill} refused: {done.refused}"
            episode.fail(done.kind, record["not_done"])
            break
        episode.skills.append(decision.skill)
        idle = decision.skill if online.unchanged(state, done.observed) else None
        if idle is not None:
            record["no_change"] = True
        state = done.observed
        history.append((decision.skill, state))
    else:
        episode.fail(online.STEP_LIMIT, f"no end after {max_steps} skills")
    episode.total_s = time.perf_counter() - t0
    return episode


def policy_follow(policy: Policy, history: Sequence[tuple[str, CellState]],
                  goal: Mapping[str, np.ndarray]) -> Follow:
    """What ``policy`` would choose after ``history`` and the predicted states of the skills looked
    ahead (:data:`~skillcell.planning.online.Follow`: the one ``k`` skills after the next comes
    after the predictions for ``1 .. k``, which the checks make in that order)."""
    ahead: dict[int, tuple[str, CellState]] = {}

    def follow(skill: str, state: CellState, k: int) -> tuple[str, dict[str, np.ndarray]] | None:
        ahead[k] = (skill, state)
        decision = policy.decide([*history, *(ahead[j] for j in range(1, k + 1))], goal)
        return None if decision.skill == END else (decision.skill, decision.free)
    return follow


def _execute(cell: Cell, bundles: Mapping[str, SkillBundle], motion: MotionPath, plan: Plan,
             state: CellState, node: str, episode: Episode,
             max_steps: int, on_cycle: Callable[[str, int], None] | None,
             before_step: Callable[[], None] | None, hooks: Hooks
             ) -> tuple[CellState, str, str | None]:
    """Run ``plan``'s skills from the observed ``state`` (after skill ``node``) until one cannot be
    done or departs from its prediction; the observed state, the last skill run and why the
    plan was left (None: every step done as predicted)."""
    record = episode.decisions[-1]
    for i, step in enumerate(plan.steps):
        if len(episode.skills) >= max_steps:
            return state, node, f"{max_steps} skills run"
        if before_step is not None:
            before_step()
        clock = Latency()
        hooks.call("skill_started", cell=cell.name, skill=step.skill,
                   free={k: v.tolist() for k, v in step.free.items()})
        try:
            done = run_step(cell, bundles, motion, step.skill, step.free, state,
                            plan_follow(plan, i), on_cycle, clock)
        except BaseException as e:    # stopped, or the driver lost: said, then passed on
            hooks.call("skill_failed", cell=cell.name, skill=step.skill,
                       reason=f"{type(e).__name__}: {e}")
            raise
        if done.refused is not None or done.failed is not None:
            hooks.call("skill_failed", cell=cell.name, skill=step.skill,
                       reason=done.refused or done.failed)
        if done.refused is not None:
            episode.fail(done.kind, done.refused)
            return state, node, f"{step.skill} refused: {done.refused}"
        if done.failed is not None:
            episode.fail(done.kind, done.failed)
            return state, node, done.failed
        hooks.call("skill_finished", cell=cell.name, skill=step.skill,
                   state=state_message(done.observed, -1, False), latency_ms=clock.lap)
        episode.skills.append(step.skill)
        episode.ran(cell, step.skill, step.free, state, step.confidence, done.observed)
        record["executed"].append(step.skill)
        state, node = done.observed, step.skill
        off = departure(cell, step.state, state)
        if off is not None:
            episode.fail(online.OFF_PREDICTION, f"{step.skill} departed from its prediction: {off}")
            return state, node, episode.reason
    return state, node, None


@dataclass(frozen=True)
class Done:
    """What became of a skill sent to the arm: the observed state after it, or why it was not
    done, nothing having moved (``refused`` by the geometry, or ``failed``: it could not start or
    its reference is out of reach)."""

    observed: CellState | None
    refused: str | None = None
    failed: str | None = None
    kind: str | None = None   # of the failure (online.FAILURES), if it was not done


def run_step(cell: Cell, bundles: Mapping[str, SkillBundle], motion: MotionPath, skill: str,
             free: Mapping[str, np.ndarray], state: CellState, follow: Follow,
             on_cycle: Callable[[str, int], None] | None = None,
             clock: Latency | None = None) -> Done:
    """Run ``skill`` with ``free`` from the observed ``state`` as the GTN's loop runs a skill
    (:class:`~skillcell.planning.online.OnlineLoop`): the geometry's refusal, the reference checks
    with what ``follow`` would do next looked ahead ``LOOKAHEAD`` skills, the learned skill on
    the arm; ``on_cycle(skill, cycle)`` after every control cycle; ``clock`` times the latency
    to its first command."""
    why = refusal(cell, cell.skill(skill), free, state)
    if why is not None:
        return Done(None, refused=why, kind=online.REFUSED)
    try:
        valid, room = online.reference_checks(cell, follow, bundles, motion, skill, state, free,
                                              online.LOOKAHEAD, clock=clock)
        cycles = iter(range(10**9))
        hook = (lambda c=cycles: on_cycle(skill, next(c))) if on_cycle else None
        outcome = run_learned(cell, bundles[skill], motion, free, on_cycle=hook, valid=valid,
                              room=room, enough=online.LOOKAHEAD_ROOM, clock=clock)
    except SkillcellError as e:   # its task parameters cannot be set in this state
        return Done(None, failed=f"{skill} could not start: {e.message}", kind=online.NOT_STARTED)
    if outcome.unreachable:   # nothing moved
        return Done(None, failed=f"{skill} unreachable: {outcome.unreachable}",
                    kind=online.OUT_OF_REACH)
    return Done(outcome.observed)


def plan_follow(plan: Plan, i: int) -> Follow:
    """What follows step ``i`` of ``plan`` (:data:`~skillcell.planning.online.Follow`): its next
    steps' skills and free values, whatever the predicted state."""
    def follow(skill: str, state: CellState,
               ahead: int) -> tuple[str, dict[str, np.ndarray]] | None:
        j = i + ahead
        return (plan.steps[j].skill, plan.steps[j].free) if j < len(plan.steps) else None
    return follow


def departure(cell: Cell, predicted: CellState, observed: CellState) -> str | None:
    """How ``observed`` departs from the ``predicted`` state after a skill: each object off by more
    than the goal test's tolerances (:func:`~skillcell.planning.problems.unmet`; the effect models
    predict the objects, not the grasp flag); None if it does not."""
    off = [line.replace("its goal", "its prediction")
           for line in unmet(cell, observed.objects, predicted.objects)]
    return "; ".join(off) or None
