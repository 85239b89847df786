"""GTN completion: where the GTN cannot go on, the hybrid search takes over from the observed state.

The GTN's loop (:func:`~skillcell.planning.online.pursue`) ends short of the goal when no option
out of its node scores above the threshold, when every option was tried at the state, when a
skill cannot start, or after its step limit. From the state the arm is in then, the cell's search
planner plans and its plan is executed as Hb-lfd online executes one
(:func:`~skillcell.planning.baselines.search_on`: planning again when a skill departs from its
prediction). The episode's ``completion`` record says where and why the search took over, so the
GTN's own success and the cell's are both read from one run.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from typing import Any

from skillcell.config import Cell
from skillcell.execution.motion import MotionPath
from skillcell.execution.trial import settle
from skillcell.planning import online
from skillcell.planning.baselines import SEARCHES, Budget, search_on
from skillcell.planning.gtn import GTN, START
from skillcell.planning.online import Episode
from skillcell.planning.problems import Problem
from skillcell.skills.bundle import SkillBundle

LIMIT_S = 60.0   # s of search after the GTN stops, per problem


def solve_completed(cell: Cell, gtn: GTN, search: Any, bundles: Mapping[str, SkillBundle],
                    motion: MotionPath, problem: Problem, *, limit: float = LIMIT_S,
                    seed: int = 0, max_steps: int | None = None,
                    on_cycle: Callable[[str, int], None] | None = None) -> Episode:
    """Put the cell in ``problem``'s initial state and solve it with ``gtn``; if it stops short
    of the goal, go on with ``search`` (``solve(state, goal, seed=, time_limit=) -> Plan``) for at
    most ``limit`` s of planning and ``online.MAX_STEPS`` more skills. ``episode.completion`` is
    None when the GTN reached the goal alone, else ``{"after_skills", "node", "gtn_reason"}``."""
    t0 = time.perf_counter()
    motion.driver.reset(cell.robot.home, cell.robot.gripper_max, problem.initial)
    settle(motion)
    episode = online.pursue(cell, gtn, bundles, motion, problem, max_steps=max_steps,
                            on_cycle=on_cycle)
    if not episode.success:
        node = episode.skills[-1] if episode.skills else START
        episode.completion = {"after_skills": len(episode.skills), "node": node,
                              "gtn_reason": episode.reason}
        search_on(cell, search, bundles, motion, episode, node, Budget(seconds=limit),
                  seed=seed, searches=SEARCHES, max_steps=len(episode.skills) + online.MAX_STEPS,
                  on_cycle=on_cycle)
    episode.total_s = time.perf_counter() - t0
    return episode
