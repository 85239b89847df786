"""A skill's task parameters in a cell (skills/parameters.py): a free target is the carried
object at rest there in its stance, and a held object tilted in the fingers is put down as if in
the stance it is nearest."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from skillcell.config import load_cell
from skillcell.errors import SkillcellError
from skillcell.placement import rest_pose, stance_of
from skillcell.skills.parameters import task_frames
from skillcell.state import CellState

ROOT = Path(__file__).resolve().parents[1]
CELL = load_cell(ROOT / "cells" / "scrabble-task3.yaml")
LETTER = CELL.objects["letter_L"]
TARGET = {"target": np.array([0.5, 0.1, 0.05])}


def _state(letter: np.ndarray, grasped: bool) -> CellState:
    hand = np.r_[letter[:3] + [0.0, 0.0, 0.02], 1.0, 0.0, 0.0, 0.0]
    objects = {name: np.r_[0.3 + 0.1 * k, -0.2, 0.1, 0, 0, 0, 1.0]
               for k, name in enumerate(CELL.objects)}
    return CellState(0.0, np.zeros(7), hand, 0.02, 0.0, grasped, {**objects, "letter_L": letter})


def _tipped(radians: float) -> np.ndarray:
    standing = Rotation.from_quat(LETTER.orientation("standing", 0.6))
    return np.r_[0.45, 0.15, 0.2, (Rotation.from_euler("y", radians) * standing).as_quat()]


def test_a_target_is_the_carried_object_at_rest_there_in_its_stance():
    letter = _tipped(0.0)
    frames = task_frames(CELL, CELL.skill("Tr_St_L"), _state(letter, True), TARGET)
    want = rest_pose(LETTER, TARGET["target"], "standing", stance_of(LETTER, letter).yaw)
    np.testing.assert_allclose(frames["target"], want, atol=1e-9)


def test_a_letter_tilted_in_the_hand_is_put_down_in_the_stance_it_is_nearest():
    letter = _tipped(np.radians(25))
    assert stance_of(LETTER, letter).name is None
    frames = task_frames(CELL, CELL.skill("Tr_St_L"), _state(letter, True), TARGET)
    assert stance_of(LETTER, frames["target"]).name == "standing"
    np.testing.assert_allclose(frames["target"][:2], TARGET["target"][:2], atol=1e-9)


def test_a_tilted_letter_the_hand_does_not_hold_gets_no_target():
    with pytest.raises(SkillcellError, match="letter_L is tilted 25 deg out of every stance"):
        task_frames(CELL, CELL.skill("Tr_St_L"), _state(_tipped(np.radians(25)), False), TARGET)
