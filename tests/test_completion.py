"""Where the GTN cannot go on, the hybrid search takes over from the observed state (GTN completion,
planning/completion.py), and the online loop does not repeat a skill from a state it has already
been in after the same skill. Task-1's shipped skill bundles on the emulated arm (PyBullet
DIRECT); the GTN learned from plans that keep the letter's stance, so a problem that turns the
letter over is beyond it."""

from __future__ import annotations

import copy
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from skillcell import cli
from skillcell.config import load_cell
from skillcell.execution.motion import MotionPath
from skillcell.execution.trial import settle
from skillcell.placement import stance_of
from skillcell.planning import benchmark, online
from skillcell.planning.completion import completed_plan, learn_completed, solve_completed
from skillcell.planning.dataset import generate, state_from_dict
from skillcell.planning.explain import explain_episodes
from skillcell.planning.gtn import learn_gtn, load_gtn
from skillcell.planning.online import OnlineLoop, same_state
from skillcell.planning.problems import draw_problem, generate_problems, goal_reached
from skillcell.plugins import load_driver, load_planner, load_skills
from skillcell.schema import validate
from skillcell.state import CellState

ROOT = Path(__file__).resolve().parents[1]
CELL = load_cell(ROOT / "cells" / "scrabble-task1.yaml")
LETTER = CELL.objects["letter"]


def _turns(problem) -> bool:
    return (stance_of(LETTER, problem.initial["letter"]).name
            != stance_of(LETTER, problem.goal["letter"]).name)


@pytest.fixture(scope="module")
def rig():
    bundles = load_skills(CELL)
    problems = [p for p in generate_problems(CELL, "training", 16, seed=3) if not _turns(p)]
    data, _ = generate(CELL, bundles, problems[:6], seed=3, jobs=1, progress=False)
    gtn = learn_gtn(CELL, data.plans)
    assert not any(s.startswith("Re_") for s in gtn.nodes)   # it cannot turn the letter over
    driver = load_driver(CELL)
    yield gtn, bundles, MotionPath(CELL.robot, driver), data
    driver.close()


def _turning_problem(motion):
    return next(p for k in range(20)
                if _turns(p := draw_problem(CELL, "validation", k, 7, motion.driver)))


def test_the_search_completes_what_the_gtn_cannot_and_says_where(rig, tmp_path):
    gtn, bundles, motion, _ = rig
    problem = _turning_problem(motion)
    alone = OnlineLoop(CELL, gtn, bundles, motion).solve(problem)
    assert not alone.success and alone.completion is None
    search = load_planner(CELL, "search", bundles, seed=0)
    episode = solve_completed(CELL, gtn, search, bundles, motion, problem, limit=10.0)
    assert episode.success, episode.reason
    home = motion.kinematics.fk(np.asarray(CELL.robot.home, float))
    assert not goal_reached(CELL, motion.driver.state(), problem.goal, home)   # physically there
    done = episode.completion
    assert done is not None and done["gtn_reason"] == alone.reason
    assert done["after_skills"] == len(alone.skills)
    searches = [d for d in episode.decisions if "planner" in d]
    assert searches and episode.decisions.index(searches[0]) == len(alone.decisions)
    assert searches[0]["node"] == done["node"]
    assert any(s.startswith("Re_") for s in episode.skills[done["after_skills"]:])
    path = tmp_path / "episodes.json"
    path.write_text(json.dumps([episode.to_dict()]))
    assert "the search takes over" in explain_episodes(path)


def test_a_completed_plan_learned_covers_the_situation_the_gtn_stopped_in(rig, tmp_path):
    """The GTN cannot turn the letter over; the search completes the problem; learned again with
    that plan, the GTN decides where it stopped before, and solves the problem alone."""
    gtn, bundles, motion, dataset = rig
    problem = _turning_problem(motion)
    search = load_planner(CELL, "search", bundles, seed=0)
    episode = solve_completed(CELL, gtn, search, bundles, motion, problem, limit=10.0)
    assert episode.success and episode.completion is not None, episode.reason
    episode = online.Episode.from_dict(json.loads(json.dumps(episode.to_dict())))   # as stored
    problem_done, plan = completed_plan(CELL, episode)
    assert all(np.array_equal(problem_done.goal[o], g) for o, g in problem.goal.items())
    assert plan.skills[0] == episode.skills[0] and plan.skills[-1] == episode.skills[-1]
    assert set(plan.skills) <= set(episode.skills) and len(plan.skills) >= 2
    home = motion.kinematics.fk(np.asarray(CELL.robot.home, float))
    assert not goal_reached(CELL, plan.steps[-1].state, problem.goal, home)   # observed there
    learn = load_planner(CELL, "online", bundles).learn
    completed = learn_completed(learn, CELL, dataset.plans, [episode], {"seed": 3})
    assert completed.provenance["training_plans"] == len(dataset.plans)
    [listed] = completed.provenance["online_plans"]
    assert (listed["index"], listed["node"]) == (problem.index, episode.completion["node"])
    assert tuple(listed["skills"]) == plan.skills and plan.skills in completed.plans
    completed = load_gtn(completed.save(tmp_path / "gtn.json"), CELL)
    assert completed.provenance["online_plans"] == [listed]
    joints = np.asarray(CELL.robot.home, float)
    after = episode.completion["after_skills"]
    stopped = state_from_dict(episode.executed["states"][after], joints)
    node = episode.completion["node"]
    assert gtn.decide(node, stopped, problem.goal).chosen is None   # where it stopped before
    decision = completed.decide(node, stopped, problem.goal)
    assert decision.chosen is not None and decision.skill == episode.skills[after]
    again = solve_completed(CELL, completed, search, bundles, motion, problem, limit=10.0)
    assert again.success and again.completion is None, again.reason   # the GTN alone
    assert not any("planner" in d for d in again.decisions)
    assert completed_plan(CELL, again) is None   # nothing more to learn from it


def test_a_completed_plan_leaves_out_every_detour_back_to_a_state_passed_before():
    home = np.r_[0.3, 0.0, 0.5, 1.0, 0, 0, 0]
    start = np.array([0.5, 0.0, 0.03, 0, 0, 0, 1.0])

    def state(letter_x: float, hand_x: float = 0.3, gap: float = 0.08) -> dict:
        letter = start + np.r_[letter_x, 0, 0, 0, 0, 0, 0]
        return {"ee": (home + np.r_[hand_x - 0.3, 0, 0, 0, 0, 0, 0]).tolist(), "gripper": gap,
                "objects": {"letter": letter.tolist()}}

    walk = [("Pi_St", state(0.0, 0.5, 0.02)), ("Reset", state(0.0)),     # back to the start
            ("Pi_St", state(0.0, 0.5, 0.02)), ("Tr_St", state(0.1, 0.6, 0.02)),
            ("Reset", state(0.1)), ("Reset", state(0.1, 0.305)),        # changed nothing
            ("Pi_St", state(0.1, 0.6, 0.02)), ("Tr_St", state(0.1, 0.6, 0.02)),
            ("Reset", state(0.1))]                                      # back after the Reset
    executed = {"states": [state(0.0)] + [s for _, s in walk],
                "actions": [{"skill": k, "confidence": 1.0, "free": {}, "frames": {}}
                            for k, _ in walk]}
    goal = {"letter": start + np.r_[0.1, 0, 0, 0, 0, 0, 0]}
    problem = replace(draw_problem(CELL, "validation", 0, 7), goal=goal)
    episode = online.Episode(problem, True, None, skills=[k for k, _ in walk],
                             completion={"after_skills": 2, "node": "Reset", "gtn_reason": "x"},
                             executed=executed)
    _, plan = completed_plan(CELL, episode)
    assert plan.skills == ("Pi_St", "Tr_St", "Reset")
    assert plan.initial.objects["letter"][0] == start[0]
    assert [s.state.ee[0] for s in plan.steps] == [0.5, 0.6, 0.3]
    assert completed_plan(CELL, replace(episode, completion=None)) is None   # the GTN's own
    assert completed_plan(CELL, replace(episode, success=False)) is None


def test_the_report_keeps_the_gtn_success_apart_from_the_completed_one(rig):
    gtn, bundles, motion, dataset = rig
    search = load_planner(CELL, "search", bundles, seed=0)
    problems = [draw_problem(CELL, "validation", k, 7, motion.driver) for k in range(8)]
    turning = next(p for p in problems if _turns(p))
    keeping = next(p for p in problems
                   if not _turns(p) and OnlineLoop(CELL, gtn, bundles, motion).solve(p).success)
    episodes = [solve_completed(CELL, gtn, search, bundles, motion, p, limit=10.0)
                for p in (keeping, turning)]
    assert [e.completion is None for e in episodes] == [True, False]
    assert all(e.success for e in episodes), [e.reason for e in episodes]
    report = benchmark._report(CELL, dataset, 1.0, gtn, 0.1, episodes, 7)
    report["completion"] = benchmark._completion_report(episodes, 10.0)
    validate(report, "bench-report")
    assert report["success_rate"] == 0.5   # the GTN's own
    assert report["failures"][0]["reason"] == episodes[1].completion["gtn_reason"]
    kind = report["failures"][0]["kind"]
    assert kind is not None and kind == episodes[1].completion["gtn_kind"]
    done = report["completion"]
    assert (done["used"], done["solved_by_search"], done["success_rate"]) == (1, 1, 1.0)
    text = benchmark.table(report)
    assert "success, the search completing the GTN  100 % of 2 (search in 1, solved 1" in text


def test_a_state_seen_after_the_same_skill_is_not_left_by_the_same_skill_again(rig):
    gtn, bundles, motion, _ = rig
    problem = next(p for k in range(20)
                   if not _turns(p := draw_problem(CELL, "validation", k, 7, motion.driver)))
    undone = []

    def undo(skill: str, cycle: int) -> None:   # an operator puts the letter back, every time
        if skill == "Reset" and cycle == 200:
            motion.driver.move_object("letter", problem.initial["letter"])
            undone.append(cycle)

    motion.driver.reset(CELL.robot.home, CELL.robot.gripper_max, problem.initial)
    settle(motion)
    episode = OnlineLoop(CELL, gtn, bundles, motion, on_cycle=undo).pursue(problem)
    assert len(undone) == 1 + online.AGAIN and not episode.success
    again = [d for d in episode.decisions if "been_here" in d]
    assert again, [d["node"] for d in episode.decisions]
    for d in again:   # what it did there twice before, it does not do a third time
        assert d["chosen"] is None or d["chosen"]["skill"] not in {t[1] for t in d["been_here"]}
    assert "unrecoverable" in episode.reason and episode.kind == online.NO_OPTION
    assert len(episode.skills) < online.MAX_STEPS   # it stopped, it did not go round
    assert "(earlier, Reset left letter " in episode.reason   # put back: not where Reset keeps it


def test_a_skill_that_keeps_the_goal_no_nearer_is_not_done_a_third_time_after_a_node(rig):
    gtn, bundles, motion, _ = rig
    problem = next(p for k in range(20)
                   if not _turns(p := draw_problem(CELL, "validation", k, 7, motion.driver)))
    aside = iter(np.array([[0.04, 0.0], [-0.04, 0.0], [0.0, 0.04], [0.0, -0.04]] * 10))
    moved = []

    def elsewhere(skill: str, cycle: int) -> None:   # the letter put back, a new place each time
        if skill == "Reset" and cycle == 200:
            pose = problem.initial["letter"].copy()
            pose[:2] += next(aside)
            motion.driver.move_object("letter", pose)
            moved.append(pose)

    motion.driver.reset(CELL.robot.home, CELL.robot.gripper_max, problem.initial)
    settle(motion)
    episode = OnlineLoop(CELL, gtn, bundles, motion, on_cycle=elsewhere).pursue(problem)
    assert not episode.success and len(moved) == online.REPEATS
    assert not any("been_here" in d for d in episode.decisions)   # never the same state twice
    stopped = [d for d in episode.decisions if "no_progress" in d]
    assert stopped, episode.skills
    first = stopped[0]["node"]   # the node a cycle came back to: its skill done there twice
    assert episode.skills.count(first) == 1 + online.REPEATS, episode.skills
    for d in stopped:
        assert d["chosen"] is None or d["chosen"]["skill"] not in d["no_progress"]
    assert "unrecoverable" in episode.reason
    assert len(episode.skills) < online.MAX_STEPS


def test_the_training_plans_never_repeat_a_skill_the_goal_came_no_nearer_by(rig):
    *_, dataset = rig
    for problem, plan in dataset.plans:
        progress, node, state = online.Progress(CELL, problem.goal), "<start>", plan.initial
        for step in plan.steps:
            assert step.skill not in progress.looping(node, state)
            progress.took(node, step.skill, state)
            node, state = step.skill, step.state
        assert progress.looping(node, plan.steps[-1].state) == set()


def test_one_state_within_the_goal_tolerances():
    pose = np.array([0.5, 0.0, 0.03, 0, 0, 0, 1.0])
    a = CellState(0.0, np.zeros(7), np.r_[0.3, 0, 0.5, 1.0, 0, 0, 0], 0.08, 0.08, False,
                  {"letter": pose})
    b = CellState(1.0, np.ones(7), np.r_[0.305, 0, 0.5, 1.0, 0, 0, 0], 0.08, 0.08, False,
                  {"letter": pose + np.r_[0.01, 0, 0, 0, 0, 0, 0]})
    assert same_state(CELL, a, b)
    far = CellState(1.0, np.ones(7), a.ee, 0.08, 0.08, False,
                    {"letter": pose + np.r_[0.03, 0, 0, 0, 0, 0, 0]})
    assert not same_state(CELL, a, far)
    holding = CellState(1.0, np.ones(7), a.ee, 0.02, 0.0, True, {"letter": pose})
    assert not same_state(CELL, a, holding)



def test_a_goal_met_where_no_end_edge_scores_is_reached_all_the_same(rig):
    """The goal already holds at the start and a GTN whose threshold no option passes cannot
    go on: the goal test ends the pursuit with success, nothing moved; where the goal does not
    hold, the same GTN fails as unrecoverable."""
    gtn, bundles, motion, _ = rig
    strict = copy.copy(gtn)
    strict.threshold = 2.0   # above every score (scores are in [0, 1])
    problem = draw_problem(CELL, "validation", 0, 7, motion.driver)
    there = replace(problem, goal=dict(problem.initial))
    motion.driver.reset(CELL.robot.home, CELL.robot.gripper_max, there.initial)
    settle(motion)
    episode = OnlineLoop(CELL, strict, bundles, motion).pursue(there)
    assert episode.success and episode.reason is None and not episode.skills
    assert episode.decisions[-1]["chosen"] is None
    assert episode.decisions[-1]["goal_met"] == online.GOAL_MET
    episode = OnlineLoop(CELL, strict, bundles, motion).pursue(problem)
    assert not episode.success and episode.reason.startswith("unrecoverable after <start>")
    assert episode.kind == online.NO_OPTION and episode.to_dict()["kind"] == online.NO_OPTION
    assert "goal_met" not in episode.decisions[-1]



@pytest.mark.slow
def test_a_bench_with_practice_learns_the_completed_plans_and_validates_both_gtns(tmp_path,
                                                                                   capsys):
    out = tmp_path / "bench"
    assert cli.main(["bench", "task1", "--train", "6", "--validation", "2", "--practice", "3",
                     "--completion", "10", "--jobs", "1", "--seed", "5", "--skills", "plugins",
                     "--planners", "gtn", "--out", str(out), "--quiet"]) == 0
    report = json.loads((out / "report.json").read_text())
    validate(report, "bench-report")
    done = report["practice"]
    practice = [online.Episode.from_dict(e)
                for e in json.loads((out / done["episodes"]).read_text())]
    assert [(e.problem.split, e.problem.index) for e in practice] == [("practice", k)
                                                                      for k in range(3)]
    learned = [e for e in practice if completed_plan(CELL, e) is not None]
    assert done["plans_added"] == len(learned) == done["solved_by_search"] > 0
    trained = load_gtn(out / benchmark.TRAINED, CELL)
    gtn = load_gtn(out / "gtn.json", CELL)
    assert "online_plans" not in trained.provenance
    assert [p["index"] for p in gtn.provenance["online_plans"]] == [e.problem.index
                                                                     for e in learned]
    assert {tuple(p["skills"]) for p in gtn.provenance["online_plans"]} <= set(gtn.plans)
    assert gtn.provenance["plans"] == trained.provenance["plans"] + len(learned)
    assert done["gtn_before"]["tpgmms"] == trained.n_tpgmms
    before = json.loads((out / done["episodes_before"]).read_text())
    after = json.loads((out / "episodes.json").read_text())
    assert [e["problem"]["goal"] for e in before] == [e["problem"]["goal"] for e in after]
    assert done["before"]["success_rate"] == np.mean([e["success"] and "completion" not in e
                                                      for e in before])
    assert "success before practice (the GTN alone)" in capsys.readouterr().out
