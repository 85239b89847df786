"""The hand's clearance from the objects a skill does not touch (Task-3's letters): a flat grasp's
hand, 20 cm across its fingers, coming down beside a standing letter knocks it over. The rule
refuses such a pick or put-down, moves a put-down's target clear, orders the goal's stages so
that a letter is picked before another is put down beside it, and lets a letter that crowds
another's grasp be moved."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from skillcell.config import load_cell
from skillcell.execution.collision import HAND_MARGIN, HandModel
from skillcell.placement import home_placements, rest_pose
from skillcell.planning.admissible import (
    clear_target,
    grasp_hits,
    hand_hits,
    movable,
    moved_objects,
    refusal,
    reserved,
    target_refusal,
)
from skillcell.planning.search import goal_stages
from skillcell.skills.script import keyframes
from skillcell.state import CellState

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = load_cell(ROOT / "cells" / "scrabble-task3.yaml")
TASK3 = replace(SHIPPED, robot=replace(SHIPPED.robot, hand_clearance=True))
HAND = HandModel(TASK3)
X, Y, TOP = 0.44, 0.16, 0.05   # on the platform, whose top is at z = 0.05


def _pose(name: str, x: float, y: float, stance: str, yaw: float = 0.0) -> np.ndarray:
    return rest_pose(TASK3.objects[name], np.r_[x, y, TOP], stance, yaw)


def _empty(poses: dict[str, np.ndarray]) -> CellState:
    return CellState(0.0, np.zeros(7), HAND.home, 0.08, 0.08, False, poses)


def _flat_grasp(poses: dict[str, np.ndarray]) -> tuple[np.ndarray, float]:
    """Pi_Fl_L's keyframe at its grasp of lying letter_L: a pose (7,) and the finger gap."""
    frames = list(keyframes(TASK3, TASK3.skill("Pi_Fl_L"), {}, _empty(poses), HAND.home))
    return frames[1].poses[0], frames[1].gap


def test_a_flat_grasp_comes_down_where_the_config_has_it_and_spans_across_its_fingers():
    poses = {**home_placements(TASK3), "letter_L": _pose("letter_L", X, Y, "lying")}
    grasp, gap = _flat_grasp(poses)
    top = np.r_[poses["letter_L"][:3], 0, 0, 0, 1]
    expected = TASK3.objects["letter_L"].grasps["flat"]
    in_letter = Rotation.from_quat(poses["letter_L"][3:]).inv()
    assert np.allclose(in_letter.apply(grasp[:3] - top[:3]), expected[:3], atol=1e-9)
    assert gap == 0.05   # the script's opening at its grasp
    finger_axis = Rotation.from_quat(grasp[3:]).as_matrix()[:, 1]
    beside = {}
    for d in (0.08, 0.12, 0.14, 0.20, 0.30):
        at = grasp[:2] + d * finger_axis[:2]
        beside[d] = HAND.hit(grasp, gap, {"letter_C": _pose("letter_C", *at, "standing")})
    assert all(beside[d] is not None and beside[d].body == "letter_C"
               for d in (0.08, 0.12, 0.14))
    assert beside[0.20] is None and beside[0.30] is None
    lying = _pose("letter_C", *(grasp[:2] + 0.12 * finger_axis[:2]), "lying")
    assert HAND.hit(grasp, gap, {"letter_C": lying}) is None   # low: passes under the hand
    assert HAND.hit(grasp, gap, {"letter_L": poses["letter_L"]}) is None   # open around it
    assert HAND.hit(grasp, 0.0, {"letter_L": poses["letter_L"]}).link.endswith("finger")
    assert HandModel(TASK3, margin=-0.003).margin == -0.003 and HAND.margin == HAND_MARGIN


def test_the_rule_is_off_unless_the_config_turns_it_on():
    poses = {**home_placements(TASK3), "letter_L": _pose("letter_L", X, Y, "lying")}
    grasp, _ = _flat_grasp(poses)
    finger_axis = Rotation.from_quat(grasp[3:]).as_matrix()[:, 1]
    poses["letter_C"] = _pose("letter_C", *(grasp[:2] + 0.11 * finger_axis[:2]), "standing")
    assert hand_hits(TASK3, TASK3.skill("Pi_Fl_L"), {}, _empty(poses)) is not None
    assert hand_hits(SHIPPED, SHIPPED.skill("Pi_Fl_L"), {}, _empty(poses)) is None
    assert grasp_hits(SHIPPED, "letter_L", poses["letter_L"], {"letter_C": poses["letter_C"]}) \
        is None


def test_a_pick_beside_a_standing_letter_is_refused_and_a_put_down_moved_clear_of_it():
    poses = {**home_placements(TASK3), "letter_L": _pose("letter_L", X, Y, "lying")}
    grasp, _ = _flat_grasp(poses)
    finger_axis = Rotation.from_quat(grasp[3:]).as_matrix()[:, 1]
    near = grasp[:2] + 0.11 * finger_axis[:2]
    assert refusal(TASK3, TASK3.skill("Pi_Fl_L"), {}, _empty(poses)) is None
    poses["letter_C"] = _pose("letter_C", *near, "standing")
    why = refusal(TASK3, TASK3.skill("Pi_Fl_L"), {}, _empty(poses), target=False)
    assert why == "Pi_Fl_L's hand would hit letter_C (panda_hand, at step 2 of its script)"
    assert hand_hits(TASK3, TASK3.skill("Pi_St_C"), {}, _empty(poses)) is None   # C's own pick
    # held in its flat grasp above the platform, L is to go down where C stands beside the hand
    held = {**poses, "letter_L": poses["letter_L"] + np.r_[0, 0, 0.15, 0, 0, 0, 0]}
    holding = CellState(0.0, np.zeros(7), grasp + np.r_[0, 0, 0.15, 0, 0, 0, 0], 0.025, 0.0,
                        True, held)
    skill, there = TASK3.skill("Tr_Fl_L"), {"target": np.r_[X, Y, TOP]}
    assert refusal(TASK3, skill, there, holding, target=False) is None   # the target is moved
    why = target_refusal(TASK3, skill, there, holding, {})
    assert why is not None and why.startswith("Tr_Fl_L's hand would hit letter_C")
    moved = clear_target(TASK3, skill, there, holding, {}, np.random.default_rng(0))
    assert moved is not None and hand_hits(TASK3, skill, moved, holding) is None
    assert np.linalg.norm(moved["target"][:2] - near) > 0.13


def test_a_letter_goes_before_one_whose_goal_would_crowd_its_grasp_and_a_crowder_may_move():
    poses = {**home_placements(TASK3), "letter_L": _pose("letter_L", X, Y, "lying")}
    grasp, _ = _flat_grasp(poses)
    finger_axis = Rotation.from_quat(grasp[3:]).as_matrix()[:, 1]
    near = grasp[:2] + 0.11 * finger_axis[:2]
    far = np.r_[X - 0.04, Y - 0.09]
    goal = {"letter_L": _pose("letter_L", *far, "lying"),
            "letter_C": _pose("letter_C", *near, "standing")}
    assert grasp_hits(TASK3, "letter_L", poses["letter_L"], {"letter_C": goal["letter_C"]}) \
        == "letter_C"
    assert grasp_hits(TASK3, "letter_L", goal["letter_L"], {"letter_C": goal["letter_C"]}) is None
    stages = goal_stages(TASK3, _empty(poses), goal)
    assert [list(s) for s in stages] == [["letter_L"], ["letter_L", "letter_C"]]
    # L's goal beside C's: L is put down (flat, the wide hand) before C stands there
    swapped = {"letter_C": _pose("letter_C", *near, "standing"),
               "letter_L": _pose("letter_L", X, Y, "lying")}
    poses["letter_L"] = _pose("letter_L", *far, "lying")
    stages = goal_stages(TASK3, _empty(poses), swapped)
    assert [list(s) for s in stages] == [["letter_L"], ["letter_L", "letter_C"]]
    # C already stands beside L, at its goal: C may move aside for L's pick
    poses = {**home_placements(TASK3), "letter_L": _pose("letter_L", X, Y, "lying"),
             "letter_C": goal["letter_C"]}
    moves = {n: moved_objects(TASK3.skill(n)) for n in TASK3.skills}
    assert "letter_C" in movable(TASK3, _empty(poses), goal, moves)
    poses["letter_C"] = _pose("letter_C", *(grasp[:2] + 0.3 * finger_axis[:2]), "standing")
    assert "letter_C" not in movable(TASK3, _empty(poses), {**goal, "letter_C": poses["letter_C"]},
                                     moves)
    # C stands at its goal beside where L is to be put down (flat): C may move aside
    poses = {**home_placements(TASK3), "letter_L": _pose("letter_L", *far, "lying"),
             "letter_C": _pose("letter_C", *near, "standing")}
    goal = {"letter_L": _pose("letter_L", X, Y, "lying"), "letter_C": poses["letter_C"]}
    assert "letter_C" in movable(TASK3, _empty(poses), goal, moves)
    poses["letter_C"] = goal["letter_C"] = _pose("letter_C", X, Y + 0.08, "standing")
    assert "letter_C" not in movable(TASK3, _empty(poses), goal, moves)


def test_a_put_down_may_not_crowd_the_grasp_another_object_needs_at_its_goal():
    goal = {"letter_C": _pose("letter_C", X, Y, "lying")}
    poses = {**home_placements(TASK3), "letter_L": _pose("letter_L", 0.56, 0.24, "standing")}
    frames = list(keyframes(TASK3, TASK3.skill("Pi_Fl_C"), {}, _empty({**poses, **goal}),
                            HAND.home))
    grasp = frames[1].poses[0]
    finger_axis = Rotation.from_quat(grasp[3:]).as_matrix()[:, 1]
    near = np.r_[grasp[:2] + 0.11 * finger_axis[:2], TOP]
    assert reserved(TASK3, "letter_L", near, _empty(poses), goal) == ["letter_C"]
    far = np.r_[grasp[:2] + 0.3 * finger_axis[:2], TOP]
    assert reserved(TASK3, "letter_L", far, _empty(poses), goal) == []
    lying = {**poses, "letter_L": _pose("letter_L", 0.56, 0.24, "lying")}
    assert reserved(TASK3, "letter_L", near, _empty(lying), goal) == []   # low: under the hand
