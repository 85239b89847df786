"""Task-3's stacking order on the emulated cell (PyBullet DIRECT) with its shipped skill bundles: a
goal with J on C on L is planned from the bottom up and reached physically (the hybrid search
online, planning again from the observed state); in the stack only the top letter may be
picked; and C pulled out from under J afterwards is seen: J no longer rests on C, and the goal
test names both letters."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from skillcell.config import load_cell
from skillcell.execution.motion import MotionPath
from skillcell.execution.trial import settle
from skillcell.placement import rest_pose, resting_on, surface_height
from skillcell.planning.admissible import refusal
from skillcell.planning.baselines import Budget, solve_with_search
from skillcell.planning.problems import Problem, generate_problems, goal_reached
from skillcell.plugins import load_driver, load_planner, load_skills

ROOT = Path(__file__).resolve().parents[1]
CELL = load_cell(ROOT / "cells" / "scrabble-task3.yaml")
LETTERS = ("letter_L", "letter_C", "letter_J")


def _stack_problem(driver) -> Problem:
    """Training problem 0 (seed 0) with its goal changed to L lying at C's goal spot, C lying on
    L and J lying on C, each turned as L is."""
    problem = generate_problems(CELL, "training", 1, seed=0, driver=driver)[0]
    goal = dict(problem.goal)
    x, y = 0.48, 0.17
    z = surface_height(CELL, CELL.regions["platform"], goal)
    for name in LETTERS:
        goal[name] = rest_pose(CELL.objects[name], np.array([x, y, z]), "lying", 0.0)
        z = float(goal[name][2] + CELL.objects[name].extent_z(goal[name][3:])[1])
    return Problem("validation", 0, 0, problem.initial, goal)


@pytest.mark.slow
def test_a_stack_of_three_is_reached_and_a_letter_pulled_from_under_another_is_seen():
    bundles = load_skills(CELL)
    driver = load_driver(CELL)
    try:
        motion = MotionPath(CELL.robot, driver)
        problem = _stack_problem(driver)
        search = load_planner(CELL, "search", bundles, seed=0)
        episode = solve_with_search(CELL, search, bundles, motion, problem,
                                    Budget(seconds=120.0))
        assert episode.success, (episode.reason, episode.skills)
        planned = [s["skill"] for d in episode.decisions for s in (d["plan"] or [])]
        last_put = {o: max(i for i, s in enumerate(planned) if s.startswith("Tr_") and
                           s.endswith(o[-1])) for o in LETTERS}
        assert last_put["letter_L"] < last_put["letter_C"] < last_put["letter_J"], planned
        state = driver.state()
        assert resting_on(CELL, state.objects) == {"letter_C": "letter_L",
                                                   "letter_J": "letter_C"}
        home = motion.kinematics.fk(np.asarray(CELL.robot.home, float))
        assert not goal_reached(CELL, state, problem.goal, home)
        assert refusal(CELL, CELL.skill("Pi_Fl_L"), {}, state) == \
            "letter_C rests on letter_L, which Pi_Fl_L moves"   # only the top may be taken
        assert refusal(CELL, CELL.skill("Pi_Fl_C"), {}, state) == \
            "letter_J rests on letter_C, which Pi_Fl_C moves"
        assert refusal(CELL, CELL.skill("Pi_Fl_J"), {}, state) is None

        aside = rest_pose(CELL.objects["letter_C"], np.r_[0.40, 0.24, 0.05], "lying", 0.0)
        driver.move_object("letter_C", aside)   # pulled out from under J
        state = settle(motion)
        assert "letter_J" not in resting_on(CELL, state.objects)   # fallen, tilted on L
        missing = goal_reached(CELL, state, problem.goal, home)
        assert any(m.startswith("letter_C is") for m in missing), missing
        assert any(m.startswith("letter_J is") for m in missing), missing
    finally:
        driver.close()
