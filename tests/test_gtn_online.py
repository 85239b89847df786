"""The GTN online on the emulated arm (PyBullet DIRECT): Task-1 problems solved physically, and
the paper's two faults (Sec. VI-B): the letter re-oriented by hand after a pick has started, and
a re-orientation that fails so the letter falls back. Each is detected (no edge out of the last
skill passes the threshold), recovered by scoring every edge (eq. 10), and the task completed;
the explanation records say so."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from skillcell.config import load_cell
from skillcell.execution.motion import MotionPath
from skillcell.execution.trial import run_learned
from skillcell.models.frames import pose_error
from skillcell.placement import rest_pose, stance_of
from skillcell.planning.dataset import generate
from skillcell.planning.explain import explain_decision
from skillcell.planning.gtn import learn_gtn
from skillcell.planning.online import OnlineLoop, carried, gtn_follow, reference_checks
from skillcell.planning.problems import Problem, draw_problem, generate_problems
from skillcell.plugins import load_driver, load_skills
from skillcell.skills.parameters import task_frames
from skillcell.skills.symmetry import turn_state

ROOT = Path(__file__).resolve().parents[1]
CELL = load_cell(ROOT / "cells" / "scrabble-task1.yaml")
LETTER = CELL.objects["letter"]


@pytest.fixture(scope="module")
def rig():
    bundles = load_skills(CELL)
    data, _ = generate(CELL, bundles, generate_problems(CELL, "training", 60, seed=11), seed=11, jobs=2,
                       progress=False)
    gtn = learn_gtn(CELL, data.plans)
    driver = load_driver(CELL)
    yield gtn, bundles, MotionPath(CELL.robot, driver)
    driver.close()


def _problem(rig, initial: str, goal: str) -> Problem:
    """The first validation problem (seed 7) from stance ``initial`` to stance ``goal`` that the
    cell solves without a fault (a fault test needs one: some skills still fail physically now
    and then, see skillcell bench)."""
    gtn, bundles, motion = rig
    for k in range(60):
        p = draw_problem(CELL, "validation", k, 7, motion.driver)
        stances = stance_of(LETTER, p.initial["letter"]).name, stance_of(LETTER, p.goal["letter"]).name
        if stances == (initial, goal) and OnlineLoop(CELL, gtn, bundles, motion).solve(p).success:
            return p
    raise AssertionError(f"no validation problem from {initial} to {goal} is solved")


def _recoveries(episode, after: str | None = None) -> list[dict]:
    """The decisions that recovered (or tried to), only those after skill ``after`` if given."""
    return [d for d in episode.decisions if d["recovery"] and after in (None, d["node"])]


def test_problems_without_faults_are_solved_physically(rig):
    gtn, bundles, motion = rig
    solved = []
    for k in range(8):
        problem = draw_problem(CELL, "validation", k, 7, motion.driver)
        episode = OnlineLoop(CELL, gtn, bundles, motion).solve(problem)
        if episode.success:
            solved.append(episode)
            assert not _recoveries(episode)
            assert episode.skills[-1] == "Reset" and episode.decisions[-1]["chosen"]["skill"] == "<end>"
        else:   # a failure is reported with its reason, never left open
            assert episode.reason
    assert len(solved) >= 6, [(e.problem.index, e.reason) for e in solved]


def test_letter_reoriented_by_hand_during_the_pick_is_detected_and_recovered(rig):
    gtn, bundles, motion = rig
    problem = _problem(rig, "standing", "standing")
    moved = []

    def fault(skill: str, cycle: int) -> None:   # while the arm comes down to pick it standing
        if skill == "Pi_St" and cycle == 800 and not moved:
            where = problem.initial["letter"]
            motion.driver.move_object("letter", rest_pose(LETTER, np.r_[where[:2], 0.05], "lying", 0.5))
            moved.append(cycle)

    episode = OnlineLoop(CELL, gtn, bundles, motion, on_cycle=fault).solve(problem)
    assert moved, "the fault was not injected"
    assert episode.success, (episode.reason, episode.skills)
    first = _recoveries(episode, after="Pi_St")[0]
    assert first["recovery"]["recovered"]
    assert first["chosen"]["skill"] == "Pi_Fl"   # it now lies: picked as a lying letter
    picked = next(d for d in episode.decisions if d["chosen"] and d["chosen"]["skill"] == "Pi_St")
    assert picked["off_effect"]["letter"].endswith("lying, not standing")   # not in the hand
    text = "\n".join(explain_decision(first))
    assert "failure detected after Pi_St" in text and "recovered" in text


def test_reorientation_that_drops_the_letter_is_detected_and_recovered(rig):
    gtn, bundles, motion = rig
    problem = _problem(rig, "lying", "standing")
    dropped = []

    def fault(skill: str, cycle: int) -> None:   # the letter slips as it is being stood up
        if skill == "Re_Fl2St" and cycle == 30 and not dropped:
            motion.driver.drop_grasp()
            dropped.append(cycle)

    episode = OnlineLoop(CELL, gtn, bundles, motion, on_cycle=fault).solve(problem)
    assert dropped, "the fault was not injected"
    assert episode.success, (episode.reason, episode.skills)
    first = _recoveries(episode, after="Re_Fl2St")[0]
    assert first["recovery"]["recovered"]
    assert episode.skills.count("Re_Fl2St") == 2   # stood up again after picking it again
    assert "failure detected after Re_Fl2St" in "\n".join(explain_decision(first))


def test_a_held_object_is_carried_rigidly_with_the_hand():
    hand = np.r_[0.4, 0.1, 0.3, 0.0, 0.0, 0.0, 1.0]
    turned = np.r_[0.5, 0.1, 0.3, 0.0, 0.0, np.sin(np.pi / 4), np.cos(np.pi / 4)]   # 10 cm on, 90 deg about z
    obj = np.r_[0.42, 0.1, 0.3, 0.0, 0.0, 0.0, 1.0]                                 # 2 cm along the hand's x
    end = carried(hand, turned, obj)
    np.testing.assert_allclose(end[:3], [0.5, 0.12, 0.3], atol=1e-12)
    assert pose_error(end, turned)[1] == pytest.approx(0.0, abs=1e-6)


def test_a_reference_that_turns_the_held_letter_off_its_effect_is_not_valid(rig):
    """After a pick, Ro_St's reference is valid; the same ending with the hand a half-turn about
    its own axis (as from the gripper's other variant) carries the letter a half-turn off what
    the skill's effect model predicts, and is not."""
    gtn, bundles, motion = rig
    problem = draw_problem(CELL, "validation", 0, 7, motion.driver)
    motion.driver.reset(CELL.robot.home, CELL.robot.gripper_max, problem.initial)
    state = motion.driver.state()
    start = stance_of(LETTER, state.objects["letter"]).name
    pick = "Pi_St" if start == "standing" else "Pi_Fl"
    run_learned(CELL, bundles[pick], motion, {})
    held = motion.driver.state()
    assert held.grasped
    turn_skill = "Ro_St" if start == "standing" else "Ro_Fl"
    free = {"yaw": np.array([stance_of(LETTER, held.objects["letter"]).yaw + 1.0])}
    follow = gtn_follow(gtn, problem.goal)
    valid, room = reference_checks(CELL, follow, bundles, motion, turn_skill, held, free, 0)
    assert room is None   # nothing ahead to check at depth 0
    frames = task_frames(CELL, CELL.skill(turn_skill), held, free)
    x = next(bundles[turn_skill].trajectory.references(np.r_[held.ee, held.gripper_command], frames,
                                                       holding=True))
    assert valid(x)
    half_turned = x.copy()
    half_turned[1:] = turn_state(x[1:], 1, 2)
    assert not valid(half_turned)


def test_a_grasp_closing_on_a_turning_hand_is_not_valid(rig):
    """A pick's reference is valid; the same with the hand turning 60 degrees about its axis while
    the fingers close (as a reference turned the long way round into its grasp does) is not."""
    gtn, bundles, motion = rig
    problem = draw_problem(CELL, "validation", 0, 7, motion.driver)
    motion.driver.reset(CELL.robot.home, CELL.robot.gripper_max, problem.initial)
    state = motion.driver.state()
    pick = "Pi_St" if stance_of(LETTER, state.objects["letter"]).name == "standing" else "Pi_Fl"
    valid, _ = reference_checks(CELL, gtn_follow(gtn, problem.goal), bundles, motion, pick, state,
                                {}, 0)
    frames = task_frames(CELL, CELL.skill(pick), state, {})
    x = next(bundles[pick].trajectory.references(np.r_[state.ee, state.gripper_command], frames))
    assert valid(x)
    closing = np.flatnonzero(np.abs(np.diff(x[:, 7])) > 0.01 * bundles[pick].trajectory.dt)
    assert closing.size >= 3
    spun = x.copy()
    for i, row in enumerate(closing):
        turn = Rotation.from_quat(x[row + 1, 3:7]) * Rotation.from_euler("z", 60.0 * (i + 1) / closing.size,
                                                                         degrees=True)
        spun[row + 1, 3:7] = turn.as_quat()
    spun[closing[-1] + 2:, 3:7] = spun[closing[-1] + 1, 3:7]
    assert not valid(spun)


def test_a_skill_that_moved_nothing_left_the_cell_as_it_was(rig):
    """What the loop passes over at a state (deciding it again would loop): the hand and every
    object within 1 cm and 5 degrees, holding what it held."""
    from dataclasses import replace

    from skillcell.planning.online import unchanged
    gtn, bundles, motion = rig
    motion.driver.reset(CELL.robot.home, CELL.robot.gripper_max,
                        draw_problem(CELL, "validation", 0, 7, motion.driver).initial)
    state = motion.driver.state()
    assert unchanged(state, state)
    nudged = dict(state.objects, letter=state.objects["letter"] + np.r_[0.005, 0, 0, 0, 0, 0, 0])
    assert unchanged(state, replace(state, objects=nudged))
    moved = dict(state.objects, letter=state.objects["letter"] + np.r_[0.02, 0, 0, 0, 0, 0, 0])
    assert not unchanged(state, replace(state, objects=moved))
    assert not unchanged(state, replace(state, ee=state.ee + np.r_[0, 0, 0.05, 0, 0, 0, 0]))
    assert not unchanged(state, replace(state, grasped=not state.grasped))


def test_a_pick_takes_the_gripper_variant_that_leaves_the_turn_after_it_room_at_the_joints(rig):
    """The lookahead's room: among a pick's references, the room each leaves (the least distance
    of a joint from its limit along the next skill the GTN chooses, solved from where the pick
    ends; ``-inf`` where that skill is out of reach) tells the gripper's variants apart where
    the turn that follows is beyond the wrist for one (validation problem 44 of seed 7); the
    pick then run ends where the roomiest ends."""
    from skillcell.execution.kinematics import Unreachable
    from skillcell.execution.runner import cartesian
    from skillcell.planning.online import LOOKAHEAD_ROOM

    gtn, bundles, motion = rig
    model = bundles["Pi_St"].trajectory
    for k in range(60):
        problem = draw_problem(CELL, "validation", k, 7, motion.driver)
        if {stance_of(LETTER, p["letter"]).name for p in (problem.initial, problem.goal)} != {"standing"}:
            continue
        motion.driver.reset(CELL.robot.home, CELL.robot.gripper_max, problem.initial)
        state = motion.driver.state()
        follow = gtn_follow(gtn, problem.goal)
        valid, room = reference_checks(CELL, follow, bundles, motion, "Pi_St", state, {}, 1)
        frames = task_frames(CELL, CELL.skill("Pi_St"), state, {})
        rooms = []
        for x in model.references(np.r_[state.ee, state.gripper_command], frames):
            try:
                solved = motion.solve(cartesian(x, model.dt, CELL.robot.gripper_max), state.joints)
            except Unreachable:
                continue
            if valid(x):
                rooms.append((room(solved, x), solved.joints[-1]))
        if len(rooms) >= 2 and min(r for r, _ in rooms) < LOOKAHEAD_ROOM <= max(r for r, _ in rooms):
            break
    else:
        raise AssertionError("no standing-to-standing problem where one pick variant leaves no room")
    roomiest = max(rooms, key=lambda r: r[0])[1]
    run_learned(CELL, bundles["Pi_St"], motion, {}, valid=valid, room=room, enough=LOOKAHEAD_ROOM)
    assert np.abs(motion.driver.state().joints - roomiest).max() < 0.1
