"""GTN completion: where the GTN cannot go on, the hybrid search takes over from the observed state.

The GTN's loop (:class:`~skillcell.planning.online.OnlineLoop`) ends short of the goal when no
option out of its node scores above the threshold, when every option was tried at the state, when
a skill cannot start, or after its step limit. From the state the arm is in then, the cell's search
planner plans and its plan is executed as Hb-lfd online executes one
(:func:`~skillcell.planning.baselines.search_on`: planning again when a skill departs from its
prediction). The episode's ``completion`` record says where and why the search took over, so the
GTN's own success and the cell's are both read from one run.

A completed episode that reached its goal is a plan of the cell's own (:func:`completed_plan`):
its observed start and every skill that changed the cell, with the observed state after it.
:func:`learn_completed` learns the GTN again from the training plans and these (eq. 5: each
new discrete plan a mode of the edges it passes), so that the situation where the GTN stopped is
covered next time; the GTN file lists them under ``provenance.online_plans``.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from skillcell import __version__
from skillcell.config import Cell
from skillcell.execution.motion import MotionPath
from skillcell.planning import online
from skillcell.planning.baselines import SEARCHES, Budget, search_on
from skillcell.planning.dataset import Dataset, Solved, load_dataset, plan_from_dict
from skillcell.planning.gtn import GTN, START
from skillcell.planning.online import Episode, OnlineLoop, same_state
from skillcell.planning.planner import SearchPlanner
from skillcell.planning.problems import Problem
from skillcell.planning.search import Plan, Step
from skillcell.plugins import Hooks
from skillcell.skills.bundle import SkillBundle
from skillcell.state import CellState

LIMIT_S = 60.0   # s of search after the GTN stops, per problem
FINGERS = 0.01   # m of finger gap within which two states of a plan hold the same


def solve_completed(cell: Cell, gtn: GTN, search: SearchPlanner,
                    bundles: Mapping[str, SkillBundle], motion: MotionPath, problem: Problem, *,
                    limit: float = LIMIT_S, seed: int = 0, max_steps: int | None = None,
                    on_cycle: Callable[[str, int], None] | None = None) -> Episode:
    """Put the cell in ``problem``'s initial state and solve it with ``gtn``; if it stops short
    of the goal, go on with ``search`` (:func:`complete`)."""
    t0 = time.perf_counter()
    loop = OnlineLoop(cell, gtn, bundles, motion, max_steps=max_steps, on_cycle=on_cycle)
    episode = loop.solve(problem)
    if not episode.success:
        complete(cell, search, bundles, motion, episode, limit=limit, seed=seed,
                 on_cycle=on_cycle)
    episode.total_s = time.perf_counter() - t0
    return episode


def complete(cell: Cell, search: SearchPlanner, bundles: Mapping[str, SkillBundle],
             motion: MotionPath, episode: Episode, *, limit: float = LIMIT_S, seed: int = 0,
             on_cycle: Callable[[str, int], None] | None = None,
             before_step: Callable[[], None] | None = None, hooks: Hooks | None = None) -> None:
    """Go on with ``episode``, which the GTN ended short of its goal, from the arm's state with
    ``search`` (given a time limit) for at most ``limit`` s of
    planning and ``online.MAX_STEPS`` more skills; its outcome becomes the search's, and
    ``episode.completion`` says where and why the search took over (``after_skills``,
    ``node``, ``gtn_reason``). ``on_cycle``, ``before_step`` and ``hooks`` as for
    :func:`~skillcell.planning.baselines.search_on`."""
    node = episode.skills[-1] if episode.skills else START
    episode.completion = {"after_skills": len(episode.skills), "node": node,
                          "gtn_reason": episode.reason, "gtn_kind": episode.kind}
    search_on(cell, search, bundles, motion, episode, node, Budget(seconds=limit), seed=seed,
              searches=SEARCHES, max_steps=len(episode.skills) + online.MAX_STEPS,
              on_cycle=on_cycle, before_step=before_step, hooks=hooks)


def completed_plan(cell: Cell, episode: Episode) -> tuple[Problem, Plan] | None:
    """``episode``'s problem from its observed start and the skills done in it, each with the
    observed state after it, less every stretch that led back to a state passed before (a skill
    that changed nothing, a letter put down and picked up again where it was): a plan that never
    returns to an earlier state, as the search's. None unless the search completed the episode
    and the goal was reached."""
    if not (episode.success and episode.completion and episode.executed):
        return None
    plan = plan_from_dict(episode.executed, np.asarray(cell.robot.home, float))
    steps: list[Step] = []
    passed = [plan.initial]
    for step in plan.steps:
        back = next((i for i, s in enumerate(passed) if _same(cell, s, step.state)), None)
        if back is None:
            steps.append(step)
            passed.append(step.state)
        else:   # back where it was after the back-th step: the detour is left out
            del steps[back:], passed[back + 1:]
    problem = replace(episode.problem, initial=dict(plan.initial.objects))
    return problem, replace(plan, steps=steps, cost=float(len(steps)), seconds=episode.planning_s)


def _same(cell: Cell, a: CellState, b: CellState) -> bool:
    """One state within the goal test's tolerances (:func:`~skillcell.planning.online.same_state`)
    with the fingers as far open (the grasp is not kept in a plan's states)."""
    return same_state(cell, a, b) and abs(a.gripper - b.gripper) <= FINGERS


Learn = Callable[[Sequence[tuple[Problem, Plan]], Mapping[str, Any]], GTN]
"""An online planner's ``learn(plans, provenance)``."""


def learn_completed(learn: Learn, cell: Cell, plans: Sequence[tuple[Problem, Plan]],
                    episodes: Sequence[Episode], provenance: Mapping[str, Any] | None = None
                    ) -> GTN:
    """``learn`` on the training ``plans`` and the completed ``episodes``' plans
    (:func:`_learn_with`; each listed with the node and skill count where the search took
    over)."""
    online = [(*done, {"after_skills": e.completion["after_skills"], "node": e.completion["node"]})
              for e in episodes if (done := completed_plan(cell, e)) is not None]
    return _learn_with(learn, plans, online, provenance or {})


def _learn_with(learn: Learn, training: Sequence[tuple[Problem, Plan]],
                online: Sequence[tuple[Problem, Plan, Mapping[str, Any]]],
                provenance: Mapping[str, Any]) -> GTN:
    """``learn`` on the ``training`` plans and the ``online`` ones (each with what its entry in
    the list adds); the provenance counts the training plans and lists the online ones
    (``online_plans``: problem split, index and seed, the skills)."""
    listed = [{"split": p.split, "index": p.index, "seed": p.seed, **extra,
               "skills": list(plan.skills)} for p, plan, extra in online]
    return learn([*training, *((p, plan) for p, plan, _ in online)],
                 {**provenance, "training_plans": len(training), "online_plans": listed})


class Learning:
    """A cell that learns from what the search completes: the online planner's ``learn`` over
    the ``training`` plans and the plans completed so far, kept in the plan dataset file
    ``online`` (read at the start if it is there, rewritten with each new plan); the GTN file
    ``path`` is rewritten with each."""

    def __init__(self, learn: Learn, cell: Cell, training: Sequence[tuple[Problem, Plan]],
                 path: Path, online: Path, provenance: Mapping[str, Any] | None = None) -> None:
        self.learn, self.cell, self.training = learn, cell, list(training)
        self.path, self.online, self.provenance = path, online, dict(provenance or {})
        self.done = (load_dataset(online, cell) if online.is_file()
                     else Dataset(cell.name, 0, [], {"skillcell_version": __version__,
                                                     "search": "completed online"}))

    def add(self, episode: Episode) -> GTN | None:
        """Learn ``episode``'s completed plan (:func:`completed_plan`) and save both files; the
        new GTN, or None if the episode gives no plan."""
        done = completed_plan(self.cell, episode)
        if done is None:
            return None
        self.done.solved.append(Solved(*done))
        self.done.save(self.online)
        gtn = _learn_with(self.learn, self.training,
                          [(p, plan, {}) for p, plan in self.done.plans],
                          {**self.provenance, "online_dataset": self.online.name})
        gtn.save(self.path)
        return gtn


@dataclass(frozen=True)
class Completion:
    """What a cell's kernel does where its GTN stops short of a goal: ``search`` completes it
    (:func:`complete`, at most ``limit`` s of planning); with ``learning``, the plan completed
    is learned and the GTN replaced."""

    search: SearchPlanner
    limit: float = LIMIT_S
    learning: Learning | None = None
