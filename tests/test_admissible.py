"""What the geometry forbids whatever the skill models say: moving an object another rests on,
putting one down into another (Task-3's letters, stacked)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from skillcell.config import load_cell
from skillcell.placement import home_placements, rest_pose, surface_height
from skillcell.planning.admissible import movable, moved_objects, needless, refusal
from skillcell.state import CellState

ROOT = Path(__file__).resolve().parents[1]
TASK3 = load_cell(ROOT / "cells" / "scrabble-task3.yaml")


def _state(poses: dict[str, np.ndarray], holding: str | None = None) -> CellState:
    """The hand at 0.5 m, empty; or at the object ``holding``, holding it."""
    if holding is None:
        return CellState(0.0, np.zeros(7), np.r_[0.3, 0, 0.5, 1, 0, 0, 0], 0.08, 0.08, False,
                         poses)
    ee = np.r_[poses[holding][:3] + [0, 0, 0.01], 1, 0, 0, 0]
    return CellState(0.0, np.zeros(7), ee, 0.02, 0.0, True, poses)


def test_a_letter_with_another_on_it_is_not_picked_the_one_on_top_is():
    poses = home_placements(TASK3)
    x, y = 0.48, 0.15
    z = surface_height(TASK3, TASK3.regions["platform"], poses)
    poses["letter_L"] = rest_pose(TASK3.objects["letter_L"], np.array([x, y, z]), "lying", 0.0)
    top = float(poses["letter_L"][2] + TASK3.objects["letter_L"].extent_z(poses["letter_L"][3:])[1])
    poses["letter_C"] = rest_pose(TASK3.objects["letter_C"], np.array([x, y, top]), "lying", 0.0)
    state = _state(poses)
    assert refusal(TASK3, TASK3.skill("Pi_Fl_L"), {}, state) == \
        "letter_C rests on letter_L, which Pi_Fl_L moves"
    assert refusal(TASK3, TASK3.skill("Pi_Fl_C"), {}, state) is None
    beside = np.r_[x + 0.05, y, z]
    holding = _state(poses, "letter_J")
    why = refusal(TASK3, TASK3.skill("Tr_Fl_J"), {"target": beside}, holding)
    assert why is not None and "letter_J down into letter_L, letter_C" in why
    onto = np.r_[x, y, top + 0.025]
    assert refusal(TASK3, TASK3.skill("Tr_Fl_J"), {"target": onto}, holding) is None
    poses["letter_C"] = poses["letter_C"] + np.r_[0.15, 0, 0, 0, 0, 0, 0]   # slid off L
    assert refusal(TASK3, TASK3.skill("Pi_Fl_L"), {}, _state(poses)) is None


def test_a_full_hand_picks_nothing_and_carries_only_what_it_holds():
    poses = home_placements(TASK3)
    holding = _state(poses, "letter_C")
    assert refusal(TASK3, TASK3.skill("Pi_Fl_L"), {}, holding) == \
        "the hand holds letter_C; Pi_Fl_L starts with an empty hand"
    assert refusal(TASK3, TASK3.skill("Ro_Fl_L"), {"yaw": np.zeros(1)}, holding) == \
        "Ro_Fl_L carries letter_L, which the hand does not hold"
    assert refusal(TASK3, TASK3.skill("Ro_Fl_C"), {"yaw": np.zeros(1)}, holding) is None
    empty = _state(poses)
    assert refusal(TASK3, TASK3.skill("Pi_Fl_L"), {}, empty) is None
    assert "which the hand does not hold" in refusal(TASK3, TASK3.skill("Ro_Fl_C"),
                                                     {"yaw": np.zeros(1)}, empty)



def test_moving_an_object_where_the_goal_wants_it_and_in_no_way_is_needless():
    poses = home_placements(TASK3)
    moves = {n: moved_objects(TASK3.skill(n)) for n in TASK3.skills}
    goal = dict(poses)
    goal["letter_C"] = rest_pose(TASK3.objects["letter_C"], np.r_[0.48, 0.13, 0.05], "standing", 0.5)
    worth = movable(TASK3, _state(poses), goal, moves)
    assert needless(moves["Pi_Fl_C"], worth) is None
    assert needless(moves["Reset"], worth) is None
    assert needless(moves["Pi_Fl_L"], worth) == \
        "letter_L is where the goal wants it and in no goal's way"
    assert "letter_L" in movable(TASK3, _state(poses, "letter_L"), goal, moves)   # held: put down
