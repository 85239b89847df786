"""The paper's two assembly faults (Sec. VI-B) on the emulated cell (PyBullet DIRECT), with a GTN
learned from the hybrid search's plans: (I) the operator takes the lying cap and stands it up
after ``Pi_Fl`` has started, so the pick closes on nothing; (II) the cap, stood up by
``Re_Fl2St``, falls back lying as it is let go. Each is detected (no edge out of the skill just
run scores the threshold), recovered by scoring every edge (eq. 10), and the cap is attached to
the peg all the same, as the benchmark's goal test finds it."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from skillcell.config import Cell, load_cell
from skillcell.execution.motion import MotionPath
from skillcell.placement import region_to_world, rest_pose, stance_of
from skillcell.planning.dataset import generate
from skillcell.planning.explain import explain_decision
from skillcell.planning.gtn import THRESHOLD, learn_gtn
from skillcell.planning.online import OnlineLoop
from skillcell.planning.problems import Problem, draw_problem, generate_problems, unmet
from skillcell.plugins import load_driver, load_skills

ROOT = Path(__file__).resolve().parents[1]
CELL = load_cell(ROOT / "cells" / "assembly.yaml")
CAP = CELL.objects["cap"]
KNOCK = 0.03   # N s at the top of the 60 g cap: enough to tip it over


def _from_the_edge(cell: Cell) -> Cell:
    """``cell`` with its problems' cap starting lying where ``Re_Fl2St``'s demonstrations start it
    and going onto the peg. The cell's own problems draw a lying cap anywhere on the platform,
    from where no script stands it up (such goals are dropped as out of reach), so none of their
    plans re-orients it, as both faults need."""
    at_edge = cell.skill("Re_Fl2St").setups[0].start["cap"]
    onto_peg = tuple(p for p in cell.problems.goal["cap"] if p.stance == "standing")
    return replace(cell, problems=replace(cell.problems, initial={"cap": (at_edge,)},
                                          goal={**cell.problems.goal, "cap": onto_peg}))


EDGE = _from_the_edge(CELL)


@pytest.fixture(scope="module")
def rig():
    """A GTN from 18 training plans (seed 11): 12 of the cell's problems, 6 from the edge."""
    bundles = load_skills(CELL)
    driver = load_driver(CELL)
    problems = (generate_problems(CELL, "training", 12, seed=11, driver=driver)
                + generate_problems(EDGE, "training", 6, seed=11, driver=driver))
    data, _ = generate(CELL, bundles, problems, seed=11, jobs=2, progress=False)
    gtn = learn_gtn(CELL, data.plans)
    assert any("Re_Fl2St" in plan for plan in gtn.plans), gtn.plans
    yield gtn, bundles, MotionPath(CELL.robot, driver), data
    driver.close()


@pytest.fixture(scope="module")
def problem(rig) -> Problem:
    """The first validation problem from the edge (seed 7) that the cell solves without a fault,
    through the re-orientation."""
    gtn, bundles, motion, _ = rig
    for k in range(5):
        p = draw_problem(EDGE, "validation", k, 7, motion.driver)
        episode = OnlineLoop(CELL, gtn, bundles, motion).solve(p)
        if episode.success and "Re_Fl2St" in episode.skills:
            return p
    raise AssertionError("no validation problem from the edge is solved through Re_Fl2St")


def _detected_after(episode, skill: str) -> dict:
    """The first decision after ``skill`` that recovered; asserts that it detected a failure: every
    edge out of ``skill`` scored below the threshold."""
    first = next(d for d in episode.decisions if d["recovery"] and d["node"] == skill)
    out = [a["score"] for a in first["alternatives"] if a["from"] == skill]
    assert out and max(out) < THRESHOLD == first["threshold"], out
    assert first["recovery"]["recovered"]
    assert f"failure detected after {skill}" in "\n".join(explain_decision(first))
    return first


def _goal_met(motion, problem: Problem) -> None:
    assert not unmet(CELL, motion.driver.state().objects, problem.goal)


@pytest.mark.parametrize("where, chosen, after", [
    ("aside", "Pi_St", ["Pi_St", "At_St", "Reset"]),   # Pi_Fl closes on nothing: picked standing
    ("in place", "At_St", ["At_St", "Reset"]),         # Pi_Fl closes on it standing: as held
])
def test_cap_stood_up_by_the_operator_after_the_pick_started_is_detected_and_recovered(
        rig, problem, where, chosen, after):
    """Put down in the platform's middle or where it lay, with the heading ``Re_Fl2St`` would
    give it (no skill turns the cap: another heading would be off the goal)."""
    gtn, bundles, motion, _ = rig
    region = CELL.regions["platform"]
    moved = []

    def fault(skill: str, cycle: int) -> None:   # while the arm comes down to the lying cap
        if skill == "Pi_Fl" and cycle == 800 and not moved:
            state = motion.driver.state()
            cap = state.objects["cap"]
            middle = np.array([np.mean(region.x), np.mean(region.y)])
            point = (region_to_world(CELL, region, middle, state.objects) if where == "aside"
                     else np.r_[cap[:2], CELL.fixtures["platform"].top()])
            standing = rest_pose(CAP, point, "standing", stance_of(CAP, cap).yaw)
            motion.driver.move_object("cap", standing)
            moved.append(cycle)

    episode = OnlineLoop(CELL, gtn, bundles, motion, on_cycle=fault).solve(problem)
    assert moved, "the fault was not injected"
    assert episode.success, (episode.reason, episode.skills)
    assert _detected_after(episode, "Pi_Fl")["chosen"]["skill"] == chosen
    assert episode.skills[episode.skills.index("Pi_Fl") + 1:] == after, episode.skills
    _goal_met(motion, problem)


def test_cap_falling_back_lying_as_Re_Fl2St_lets_go_is_detected_and_recovered(rig, problem):
    gtn, bundles, motion, _ = rig
    held, knocked, then = [], [], []

    def fault(skill: str, cycle: int) -> None:   # as the fingers open, the cap tips back over
        if knocked:
            if skill != "Re_Fl2St" and not then:   # where the first Re_Fl2St left it
                then.append(stance_of(CAP, motion.driver.state().objects["cap"]).name)
            return
        if skill != "Re_Fl2St":
            return
        state = motion.driver.state()
        if state.grasped:
            held.append(cycle)
        elif held:
            cap = state.objects["cap"]
            away = (cap[:2] - state.ee[:2]) / np.linalg.norm(cap[:2] - state.ee[:2])
            top = cap[:3] + np.r_[0, 0, CAP.points()[:, 2].max()]   # it stands: its top is up
            motion.driver.push_object("cap", KNOCK * np.r_[away, 0.0], top)
            knocked.append(cycle)

    episode = OnlineLoop(CELL, gtn, bundles, motion, on_cycle=fault).solve(problem)
    assert knocked, "the fault was not injected"
    assert then == ["lying"]
    assert episode.success, (episode.reason, episode.skills)
    first = _detected_after(episode, "Re_Fl2St")
    assert first["chosen"]["skill"] == "Pi_Fl"   # picked again where it fell
    assert episode.skills.count("Re_Fl2St") == 2   # and stood up again
    _goal_met(motion, problem)


def test_a_symmetric_object_is_judged_in_its_nearest_turn(rig):
    """The square cap looks the same turned by 90 degrees about its axis: the state after a
    plan's ``At_St`` with the cap so turned scores every edge out of ``At_St`` as it is."""
    gtn, _, _, data = rig
    problem, plan = next((p, plan) for p, plan in data.plans if "At_St" in plan.skills)
    state = plan.steps[plan.skills.index("At_St")].state
    cap = state.objects["cap"]
    quarter = Rotation.from_quat(cap[3:]) * Rotation.from_euler("z", 90, degrees=True)
    turned = replace(state, objects={**state.objects, "cap": np.r_[cap[:3], quarter.as_quat()]})
    as_is, other = (gtn.options("At_St", s, problem.goal) for s in (state, turned))
    assert max(o.score for o in as_is) >= THRESHOLD
    assert [o.score for o in other] == pytest.approx([o.score for o in as_is], rel=1e-9)
