"""What the geometry forbids whatever the skill models say: moving an object another rests on,
putting one down into another (Task-3's letters, stacked)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from skillcell.config import load_cell
from skillcell.placement import home_placements, rest_pose, surface_height
from skillcell.planning.admissible import refusal
from skillcell.state import CellState

ROOT = Path(__file__).resolve().parents[1]
TASK3 = load_cell(ROOT / "cells" / "scrabble-task3.yaml")


def _state(poses: dict[str, np.ndarray]) -> CellState:
    return CellState(0.0, np.zeros(7), np.r_[0.3, 0, 0.5, 1, 0, 0, 0], 0.08, 0.08, False, poses)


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
    why = refusal(TASK3, TASK3.skill("Tr_Fl_J"), {"target": beside}, state)
    assert why is not None and "letter_J down into letter_L, letter_C" in why
    onto = np.r_[x, y, top + 0.025]
    assert refusal(TASK3, TASK3.skill("Tr_Fl_J"), {"target": onto}, state) is None
    poses["letter_C"] = poses["letter_C"] + np.r_[0.15, 0, 0, 0, 0, 0, 0]   # slid off L
    assert refusal(TASK3, TASK3.skill("Pi_Fl_L"), {}, _state(poses)) is None
