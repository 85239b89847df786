"""The baselines beside the GTN (issue 17) on Task-1's shipped skill bundles and the emulated arm
(PyBullet DIRECT): Hb-lfd online solves validation problems physically, planning again from the
observed state, and reports its planning time; under a budget of expanded states it repeats
exactly; a budget too small fails with its reason; the benchmark's report, its table and the
bench summary carry it, and the schemas accept it."""

from __future__ import annotations

import copy
import re
from pathlib import Path

import numpy as np
import pytest

from skillcell.config import load_cell
from skillcell.errors import SkillcellError
from skillcell.execution.motion import MotionPath
from skillcell.placement import rest_pose
from skillcell.planning import baselines, benchmark, summary
from skillcell.planning.explain import explain_search
from skillcell.planning.problems import draw_problem, goal_reached
from skillcell.plugins import load_driver, load_planner, load_skills
from skillcell.schema import validate
from skillcell.state import CellState

ROOT = Path(__file__).resolve().parents[1]
CELL = load_cell(ROOT / "cells" / "scrabble-task1.yaml")
LETTER = CELL.objects["letter"]
BUDGET = baselines.Budget(expansions=baselines.EXPANSIONS)


@pytest.fixture(scope="module")
def rig():
    bundles = load_skills(CELL)
    driver = load_driver(CELL)
    yield bundles, MotionPath(CELL.robot, driver)
    driver.close()


@pytest.mark.parametrize("index", [0, 1])   # the same stance; a stance change (11 skills)
def test_hb_lfd_solves_a_validation_problem_physically_and_times_its_planning(rig, index):
    bundles, motion = rig
    search = load_planner(CELL, "search", bundles, seed=0)   # the cell's hybrid search plugin
    problem = draw_problem(CELL, "validation", index, 7, motion.driver)
    episode = baselines.solve_with_search(CELL, search, bundles, motion, problem, BUDGET)
    assert episode.success, episode.reason
    home = motion.kinematics.fk(np.asarray(CELL.robot.home, float))
    assert not goal_reached(CELL, motion.driver.state(), problem.goal, home)   # physically there
    assert episode.skills[-1] == "Reset"
    first = episode.decisions[0]
    assert first["planner"] == "hb-lfd" and first["node"] == "<start>" and first["expanded"] > 0
    assert [s["skill"] for s in first["plan"]][:len(first["executed"])] == first["executed"]
    assert sum(len(d["executed"]) for d in episode.decisions) == len(episode.skills)
    assert 0 < episode.planning_s <= 5.0 and episode.planning_s < episode.total_s
    assert episode.planning_s == pytest.approx(sum(d["t_ms"] for d in episode.decisions) / 1e3)
    assert "plan" in explain_search(first)[0]


def test_a_letter_knocked_over_is_seen_and_solved_by_planning_again(rig):
    bundles, motion = rig
    search = load_planner(CELL, "search", bundles, seed=0)
    problem = draw_problem(CELL, "validation", 6, 7, motion.driver)   # standing to standing
    knocked = []

    def fault(skill: str, cycle: int) -> None:   # put down standing, then knocked over lying
        if skill == "Reset" and cycle == 300 and not knocked:
            where = np.r_[problem.initial["letter"][:2], 0.05]
            motion.driver.move_object("letter", rest_pose(LETTER, where, "lying", 0.5))
            knocked.append(cycle)

    episode = baselines.solve_with_search(CELL, search, bundles, motion, problem, BUDGET,
                                          on_cycle=fault)
    assert knocked, "the fault was not injected"
    assert episode.success, (episode.reason, episode.skills)
    first, again = episode.decisions[:2]
    assert "Reset departed from its prediction" in first["left_plan"]
    assert "letter is lying, not standing" in first["left_plan"]
    assert again["node"] == "Reset" and "Re_Fl2St" in again["executed"]   # stood up again
    assert "left the plan: Reset departed" in "\n".join(explain_search(first))


def test_a_budget_too_small_is_a_failure_with_its_reason(rig):
    bundles, motion = rig
    search = load_planner(CELL, "search", bundles, seed=0)
    problem = draw_problem(CELL, "validation", 0, 7, motion.driver)
    for budget, why in [(baselines.Budget(expansions=1), "budget of 1 expanded states"),
                        (baselines.Budget(seconds=1e-4), "time limit of 0.0001 s")]:
        episode = baselines.solve_with_search(CELL, search, bundles, motion, problem, budget)
        assert not episode.success and not episode.skills
        assert why in episode.reason and "<start>" in episode.reason
        assert episode.decisions[0]["plan"] is None
        assert "no plan" in explain_search(episode.decisions[0])[0]


def test_hb_lfd_under_a_budget_of_states_repeats_exactly(rig):
    bundles, motion = rig
    runs = []
    for _ in range(2):   # a search of its own each time, as each worker has
        search = load_planner(CELL, "search", bundles, seed=0)
        problem = draw_problem(CELL, "validation", 3, 7, motion.driver)
        episode = baselines.solve_with_search(CELL, search, bundles, motion, problem, BUDGET,
                                              seed=3)
        runs.append((episode, motion.driver.state().objects["letter"]))
    (first, letter), (again, letter_again) = runs
    assert first.success, first.reason
    assert first.skills == again.skills
    keep = ("node", "budget_expansions", "budget_s", "plan", "expanded", "executed", "left_plan")
    assert [{k: d[k] for k in keep} for d in first.decisions] == \
        [{k: d[k] for k in keep} for d in again.decisions]
    assert first.decisions[0]["budget_expansions"] == baselines.EXPANSIONS
    assert first.decisions[0]["budget_s"] is None
    np.testing.assert_array_equal(letter, letter_again)
    assert "budget left 250 states" in explain_search(first.decisions[0])[0]


def test_a_departure_from_the_prediction_names_the_object():
    pose = np.array([0.5, 0.0, 0.03, 0, 0, 0, 1.0])
    predicted = CellState(0.0, np.zeros(7), np.r_[0.3, 0, 0.5, 1.0, 0, 0, 0], 0.08, 0.08, False,
                          {"letter": pose})
    assert baselines.departure(CELL, predicted, predicted) is None
    moved = CellState(0.0, np.zeros(7), predicted.ee, 0.08, 0.08, False,
                      {"letter": pose + np.r_[0.03, 0, 0, 0, 0, 0, 0]})
    assert baselines.departure(CELL, predicted, moved) == "letter is 3.0 cm from its prediction"


def _report() -> dict:
    """A task report with an Hb-lfd section, of the shapes ``benchmark.run`` writes."""
    stats = {"median": 0.02, "p99": 0.03, "max": 0.03}
    hb = {"planner": "hybrid search online", "budget_expansions": 200,
          "budget_rule": "200 expanded states per problem", "budget_in_gtn_planning_times": 90.0,
          "validation": 2, "success_rate": 0.5, "planning_ratio_to_gtn": 15.0, "solved_by_both": 1,
          "t_V_s": {"planning": {"median": 0.3, "p99": 0.4, "max": 0.4},
                    "with_execution": {"median": 20.0, "p99": 21.0, "max": 21.0}},
          "searches": stats, "expanded": stats, "episodes": "hb-lfd-episodes.json",
          "failures": [{"problem": 1, "reason": "no plan from <start> (search 1): no plan",
                        "skills": []}]}
    return {"cell": CELL.name, "seed": 1, "train": 5, "validation": 2,
            "t_D_s": {"total": 1.0, "per_problem": stats, "unsolved": [], "time_limit": 5.0,
                      "expanded": {**stats, "each": [1]}},
            "gtn": {"nodes": 5, "edges": 6, "tpgmms": 7, "plans": [["Pi_St", "Reset"]]},
            "t_L_s": 0.1, "t_E_ms": stats, "t_V_s": {"planning": stats, "with_execution": stats},
            "success_rate": 1.0, "failures": [], "baselines": {"hb-lfd": hb}}


def test_the_report_and_table_carry_hb_lfd_beside_the_gtn():
    report = _report()
    validate(report, "bench-report")
    text = benchmark.table(report)
    lines = text.split("The planners on the same validation problems:\n")[1].splitlines()
    cells = [re.split(" {2,}", line.strip()) for line in lines]
    assert cells[0] == ["GTN", "Hb-lfd", "paper (Sec. VI-C)"]
    rows = {c[0]: c[1:] for c in cells[2:]}
    assert rows["success"] == ["100 % of 2", "50 % of 2", "GTN 100 %"]
    assert rows["search budget"][:2] == ["–", "200 states/problem"]
    assert rows["planning / GTN's (n both solved)"][:2] == ["1", "15 x (1)"]
    assert rows["failed: no plan found"] == ["–", "1"]
    assert "Hb-lfd failed: validation problem 1: no plan" in text
    bad = copy.deepcopy(report)
    bad["baselines"]["hb-lfd"]["success_rate"] = 2.0
    with pytest.raises(SkillcellError, match="success_rate"):
        validate(bad, "bench-report")


def test_the_bench_summary_lists_hb_lfd_beside_the_gtn(tmp_path):
    entry = {"task": "task1", "cell": CELL.name, "status": "ok", "report": _report(),
             "seconds": 1.0, "paper": summary.paper_figures(CELL.name)}
    result = summary.combine([entry], {"baselines": ["hb-lfd"]})
    summary.save(result, tmp_path)   # checked against both schemas
    text = summary.markdown_table(summary.load([tmp_path / "report.json"]))
    assert "| success | 100 % of 2 | 50 % of 2 | GTN 100 % |" in text
    assert "| planning / GTN's (n both solved) | 1 | 15 x (1) | searches about 100 x |" in text
    assert "- task1 (scrabble-task1): Hb-lfd: validation problem 1: no plan" in text


def test_an_unknown_baseline_is_refused_by_name(tmp_path):
    with pytest.raises(SkillcellError, match="no baseline xgboost"):
        benchmark.run(CELL, {}, tmp_path, train=1, validation=1, baselines=("xgboost",))
