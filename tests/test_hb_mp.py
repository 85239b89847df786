"""Collision-checked motion and the Hb-mp baseline (issue 17) on Task-1 with the emulated arm
(PyBullet DIRECT), real OMPL and real coal: a reference through a fixture is refused before
anything moves; RRT-Connect goes around a fixture put in the way, and the checker agrees along its
path; Hb-mp solves a Task-1 problem physically; a budget too small fails with its reason."""

from __future__ import annotations

import copy
import dataclasses
from pathlib import Path

import numpy as np
import pytest

from skillcell.config import build_cell, load_cell
from skillcell.execution.collision import Collides, CollisionModel
from skillcell.execution.kinematics import ArmKinematics
from skillcell.execution.motion import CartesianReference, MotionPath
from skillcell.execution.trial import settle
from skillcell.parsing import parse_yaml
from skillcell.placement import rest_pose
from skillcell.planning import benchmark, summary
from skillcell.planning.baselines import HB_MP
from skillcell.planning.hb_mp import JointPlanner, NoMotionPlan, seed_ompl, solve_with_hb_mp
from skillcell.planning.online import Episode
from skillcell.planning.problems import Problem
from skillcell.plugins import PLANNERS, load, load_driver
from skillcell.schema import validate

pytest.importorskip("ompl")

ROOT = Path(__file__).resolve().parents[1]
TASK1 = ROOT / "cells" / "scrabble-task1.yaml"
CELL = load_cell(TASK1)
LETTER = CELL.objects["letter"]


def task1_with(path: Path, *, collision_check: bool = False,
               fixtures: list[dict] | None = None):
    """Task-1's config with the motion path's collision check and more fixtures."""
    raw = copy.deepcopy(parse_yaml(TASK1.read_text(), TASK1))
    raw["robot"]["collision_check"] = collision_check
    raw["fixtures"] += fixtures or []
    return build_cell(raw, path)


def test_a_reference_through_a_fixture_is_refused_before_anything_moves(tmp_path):
    cell = task1_with(tmp_path / "checked.yaml", collision_check=True)
    driver = load_driver(cell)
    try:
        motion = MotionPath.for_cell(cell, driver)
        driver.reset(cell.robot.home, cell.robot.gripper_max, {"letter": rest_pose(
            LETTER, np.array([0.55, 0.2, 0.05]), "standing", 0.0)})
        before = driver.state()
        ee = motion.kinematics.fk(np.asarray(cell.robot.home, float))
        down = np.linspace(ee[:3], [0.45, 0.0, 0.03], 20)   # ends 2 cm deep in the platform
        reference = CartesianReference(0.1 * np.arange(1, 21),
                                       np.c_[down, np.tile(ee[3:], (20, 1))],
                                       np.full(20, cell.robot.gripper_max))
        with pytest.raises(Collides, match="would collide: panda_.* hits platform") as refused:
            motion.run(reference)
        assert 0 < refused.value.index < 20
        after = driver.state()
        assert after.t == before.t and np.array_equal(after.joints, before.joints)
        unchecked = MotionPath(cell.robot, driver)   # the same reference, reachable without it
        assert len(unchecked.solve(reference, before.joints).joints) == 20
    finally:
        driver.close()


def test_the_collision_check_is_an_option_of_the_cell_config_off_by_default(tmp_path):
    assert CELL.robot.collision_check is False
    assert MotionPath.for_cell(CELL, None).collision is None
    with pytest.raises(Exception, match="collision_check"):
        raw = parse_yaml(TASK1.read_text(), TASK1)
        raw["robot"]["collision_check"] = "yes"
        build_cell(raw, tmp_path / "bad.yaml")


def test_rrt_connect_goes_around_a_fixture_in_the_way_and_the_checker_agrees(tmp_path):
    wall = {"name": "wall", "parts": [{"box": [0.30, 0.04, 0.40]}],
            "pose": [0.45, 0.0, 0.20, 0, 0, 0, 1]}
    cell = task1_with(tmp_path / "wall.yaml", fixtures=[wall])
    kinematics = ArmKinematics(cell.robot)
    collision = CollisionModel(cell)
    home = np.asarray(cell.robot.home, float)
    down = kinematics.fk(home)[3:]
    start = kinematics.ik(np.r_[0.45, 0.25, 0.15, down], home).joints
    goal = kinematics.ik(np.r_[0.45, -0.25, 0.15, down], home).joints
    straight = collision.first_hit(np.array([start, goal]), 0.08)
    assert straight is not None and straight[1].body == "wall"
    seed_ompl(1)
    path = JointPlanner(kinematics, collision).plan(start, goal, 0.08)
    assert path is not None and len(path) > 2
    np.testing.assert_allclose(path[0], start)
    np.testing.assert_allclose(path[-1], goal)
    assert collision.first_hit(path, 0.08) is None
    assert all(kinematics.within_limits(q) for q in path)
    tops = [kinematics.fk(q)[2] for q in path]
    assert max(tops) > 0.40   # over the wall


@pytest.fixture(scope="module")
def hb_mp():
    planner = load(PLANNERS, HB_MP)(CELL, {}, expansions=12, seed=1)
    driver = load_driver(CELL)
    yield planner, MotionPath(CELL.robot, driver)
    planner.close()
    driver.close()


def standing_problem() -> Problem:
    """The letter standing, to be brought 10 cm along the platform, still standing and turned."""
    start = rest_pose(LETTER, np.array([0.45, 0.10, 0.05]), "standing", 0.0)
    goal = rest_pose(LETTER, np.array([0.52, 0.0, 0.05]), "standing", 0.0)
    return Problem("validation", 0, 1, {"letter": start}, {"letter": goal})


@pytest.mark.slow
def test_hb_mp_solves_a_task1_problem_physically(hb_mp):
    planner, motion = hb_mp
    episode = solve_with_hb_mp(CELL, planner, motion, standing_problem(), seed=1)
    assert episode.success, episode.reason
    search = episode.decisions[0]
    assert search["planner"] == HB_MP and search["expanded"] <= 12
    assert search["simulated"] >= len(episode.skills) and search["joint_paths"] > 0
    assert episode.skills[-1] == "Reset" and episode.planning_s > 0
    assert episode.total_s > episode.planning_s


def test_a_budget_too_small_fails_with_its_reason(hb_mp):
    planner, motion = hb_mp
    problem = standing_problem()
    motion.driver.reset(CELL.robot.home, CELL.robot.gripper_max, problem.initial)
    with pytest.raises(NoMotionPlan, match="budget of 1 expanded states"):
        planner.solve(settle(motion), problem.goal, expansions=1)
    small = load(PLANNERS, HB_MP)(CELL, {}, expansions=1, seed=1)
    try:
        episode = solve_with_hb_mp(CELL, small, motion, standing_problem(), seed=1)
    finally:
        small.close()
    assert not episode.success
    assert "no plan (search 1): no plan within the budget of 1 expanded states" in episode.reason
    search = episode.decisions[0]
    assert episode.skills == [] and search["no_plan"] and search["plan"] is None
    assert search["expanded"] == 1 and search["simulated"] > 0 and search["t_ms"] > 0


def test_the_report_table_and_summary_carry_hb_mp_beside_the_gtn(tmp_path):
    first, second = standing_problem(), dataclasses.replace(standing_problem(), index=1)
    search = {"planner": HB_MP, "expanded": 6, "simulated": 30, "joint_paths": 90,
              "rrt_connect": 2, "no_plan": None}
    runs = [Episode(first, True, None, [search], planning_s=12.0, total_s=30.0),
            Episode(second, False, "no plan (search 1): no plan within the budget of 40 "
                    "expanded states (200 skills simulated)",
                    [{"planner": HB_MP, "expanded": None, "no_plan": "budget"}],
                    planning_s=50.0, total_s=51.0)]
    gtn = [Episode(first, True, None, planning_s=0.01, total_s=5.0),
           Episode(second, True, None, planning_s=0.01, total_s=5.0)]
    entry = benchmark._hb_mp_report(runs, 40, gtn, "hb-mp-episodes.json")
    assert entry["planning_ratio_to_gtn"] == pytest.approx(1200.0)
    assert entry["simulated"]["median"] == 30 and entry["success_rate"] == 0.5
    stats = {"median": 0.02, "p99": 0.03, "max": 0.03}
    report = {"cell": CELL.name, "seed": 1, "train": 5, "validation": 2,
              "t_D_s": {"total": 1.0, "per_problem": stats, "unsolved": [], "time_limit": 5.0},
              "gtn": {"nodes": 5, "edges": 6, "tpgmms": 7, "plans": [["Pi_St", "Reset"]]},
              "t_L_s": 0.1, "t_E_ms": stats, "t_V_s": {"planning": stats, "with_execution": stats},
              "success_rate": 1.0, "failures": [], "baselines": {HB_MP: entry}}
    validate(report, "bench-report")
    text = benchmark.table(report)
    assert "40 states/search" in text and "1.2e+03 x (1)" in text
    assert "Hb-mp about 7 s a query" in text
    assert "Hb-mp failed: validation problem 1: no plan (search 1)" in text
    task = {"task": "task1", "cell": CELL.name, "status": "ok", "report": report, "seconds": 1.0,
            "paper": summary.paper_figures(CELL.name)}
    summary.save(summary.combine([task], {"baselines": [HB_MP]}), tmp_path)
    lines = summary.markdown_table(summary.load([tmp_path / "report.json"]))
    assert "| success | 100 % of 2 | 50 % of 2 | GTN 100 % |" in lines
    assert "| search budget | – | 40 states/search | Hb-mp: a time limit of 100 x GTN's time |" \
        in lines
