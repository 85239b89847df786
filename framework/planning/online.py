"""The online loop (paper Alg. 2 with physical execution): the GTN decides the next skill and its
parameters from the observed state, the skill's reference is retrieved from its bundle and
executed on the arm, the new observed state comes back, until the GTN reaches its end node or
finds the state unrecoverable. Success is judged physically, by the benchmark's goal test.
The same :func:`pursue` runs a simulator in lock-step (the benchmark) and a cell in real time
over the bus (the kernel): only the driver behind the motion path differs.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from skillcell.bus.codec import state_message
from skillcell.config import Cell
from skillcell.errors import SkillcellError
from skillcell.execution.motion import MotionPath
from skillcell.execution.trial import run_learned, settle
from skillcell.planning.gtn import END, GTN, START
from skillcell.planning.problems import Problem, goal_reached
from skillcell.plugins import Hooks
from skillcell.skills.bundle import SkillBundle

MAX_STEPS = 30   # skills per problem before the loop is called stuck


@dataclass
class Episode:
    """One problem solved online: the outcome, every decision (as explanation records) and times."""

    problem: Problem
    success: bool
    reason: str | None
    decisions: list[dict[str, Any]] = field(default_factory=list)
    skills: list[str] = field(default_factory=list)
    planning_s: float = 0.0
    total_s: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        return {"problem": self.problem.to_dict(), "success": self.success, "reason": self.reason,
                "skills": self.skills, "planning_s": self.planning_s, "total_s": self.total_s,
                "decisions": self.decisions}


def solve_online(cell: Cell, gtn: GTN, bundles: Mapping[str, SkillBundle], motion: MotionPath,
                 problem: Problem, *, max_steps: int = MAX_STEPS,
                 on_cycle: Callable[[str, int], None] | None = None) -> Episode:
    """Put the cell in ``problem``'s initial state and solve it with ``gtn`` (:func:`pursue`)."""
    t0 = time.perf_counter()
    motion.driver.reset(cell.robot.home, cell.robot.gripper_max, problem.initial)
    settle(motion)
    episode = pursue(cell, gtn, bundles, motion, problem, max_steps=max_steps, on_cycle=on_cycle)
    episode.total_s = time.perf_counter() - t0
    return episode


def pursue(cell: Cell, gtn: GTN, bundles: Mapping[str, SkillBundle], motion: MotionPath,
           problem: Problem, *, max_steps: int = MAX_STEPS,
           on_cycle: Callable[[str, int], None] | None = None,
           before_decision: Callable[[], None] | None = None, hooks: Hooks | None = None) -> Episode:
    """Reach ``problem.goal`` from the arm's current state: decide, execute, observe, until the GTN
    reaches its end node or cannot go on. ``on_cycle(skill, cycle)`` is called after every
    control cycle (faults injected in tests, an operator's stop), ``before_decision()`` before
    every decision (a pause), and ``hooks`` get the lifecycle (:mod:`skillcell.hookspecs`).
    What these raise ends the pursuit and passes on to the caller."""
    t0 = time.perf_counter()
    hooks = hooks or Hooks()
    name = cell.name
    state = motion.driver.state()
    home = motion.kinematics.fk(np.asarray(cell.robot.home, float))
    episode = Episode(problem, False, None)
    node = START
    unreachable: list[tuple[str, str, int]] = []   # options that found the arm unable, at this state
    for _ in range(max_steps):
        if before_decision is not None:
            before_decision()
        hooks.call("state_received", cell=name, state=state_message(state, -1, False))
        decision = gtn.decide(node, state, problem.goal, exclude=unreachable)
        episode.planning_s += decision.seconds
        record = decision.to_dict()
        episode.decisions.append(record)
        hooks.call("decision_made", cell=name, decision=record)
        if decision.recovery is not None:
            hooks.call("recovery", cell=name, recovery=decision.recovery)
        if decision.chosen is None:
            episode.reason = f"unrecoverable after {node}: {decision.recovery['reason']}" + (
                f" (last: {episode.reason})" if unreachable else "")
            break
        if decision.skill == END:
            missing = goal_reached(cell, state, problem.goal, home)
            episode.success = not missing
            episode.reason = "; ".join(missing) or None
            break
        skill = decision.skill
        episode.skills.append(skill)
        cycles = iter(range(10**9))
        hook = (lambda s=skill, c=cycles: on_cycle(s, next(c))) if on_cycle else None
        hooks.call("skill_started", cell=name, skill=skill,
                   free={k: v.tolist() for k, v in decision.chosen.free.items()})
        try:
            outcome = run_learned(cell, bundles[skill], motion, decision.chosen.free, on_cycle=hook)
        except SkillcellError as e:   # its task parameters cannot be set in this state
            episode.decisions[-1]["not_started"] = e.message
            episode.reason = f"{skill} could not start: {e.message}"
            hooks.call("skill_failed", cell=name, skill=skill, reason=episode.reason)
            break
        except BaseException as e:    # stopped, or the driver lost: said, then passed on
            hooks.call("skill_failed", cell=name, skill=skill, reason=f"{type(e).__name__}: {e}")
            raise
        if outcome.unreachable:   # nothing moved: decide again without this option
            episode.decisions[-1]["unreachable"] = outcome.unreachable
            episode.reason = f"{skill} unreachable: {outcome.unreachable}"
            hooks.call("skill_failed", cell=name, skill=skill, reason=episode.reason)
            unreachable.append((decision.chosen.source, skill, decision.chosen.mode))
            episode.skills.pop()
            continue
        node, state, unreachable = skill, outcome.observed, []
        hooks.call("skill_finished", cell=name, skill=skill, state=state_message(state, -1, False))
    else:
        episode.reason = f"no end after {max_steps} skills"
    episode.total_s = time.perf_counter() - t0
    return episode
