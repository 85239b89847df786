"""The motion path's collision check against the objects a skill does not handle (Task-3's cell
with ``robot.collision_check`` on, PyBullet DIRECT, its shipped skill bundles): a put-down that
would bring the held letter down on a standing one is refused before anything moves, and one
clear of it runs; what the fingers and the held letter are meant to touch is left out."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from skillcell.config import build_cell
from skillcell.execution.collision import CollisionModel, keep_clear
from skillcell.execution.motion import MotionPath
from skillcell.execution.trial import run_learned, settle
from skillcell.parsing import parse_yaml
from skillcell.placement import rest_pose
from skillcell.plugins import load_driver, load_skill
from skillcell.state import CellState

TASK3 = Path(__file__).resolve().parents[1] / "cells" / "scrabble-task3.yaml"
TOP = 0.05   # m, the platform's top


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    raw = parse_yaml(TASK3.read_text(), TASK3)
    raw["robot"]["collision_check"] = True
    return build_cell(raw, tmp_path_factory.mktemp("cell") / "checked.yaml")


def _poses(cell) -> dict[str, np.ndarray]:
    """L lying where it is picked, J standing 10 cm from it, C and the box at their homes."""
    objects = cell.objects
    return {"letter_L": rest_pose(objects["letter_L"], np.r_[0.42, 0.15, TOP], "lying", 0.0),
            "letter_J": rest_pose(objects["letter_J"], np.r_[0.52, 0.15, TOP], "standing", 0.0),
            "letter_C": rest_pose(objects["letter_C"], np.r_[0.60, 0.26, TOP], "lying", 0.0),
            "box": rest_pose(objects["box"], np.r_[0.45, -0.115, TOP], "upright", 0.0)}


def test_what_the_fingers_and_the_held_letter_touch_is_left_out(cell):
    collision = CollisionModel(cell)
    poses = _poses(cell)
    poses["letter_C"] = rest_pose(cell.objects["letter_C"], np.r_[0.42, 0.15, TOP + 0.025],
                                  "lying", 0.0)   # on L
    hand = np.r_[0.42, 0.15, TOP + 0.10, 0, 1, 0, 0]   # above L, holding it
    state = CellState(0.0, np.asarray(cell.robot.home, float), hand, 0.0, 0.0, True, poses)
    keep_clear(collision, cell, cell.skill("Tr_Fl_L"), state,
               {"target": np.r_[0.60, 0.26, TOP + 0.025]})
    tested = collision.tested()
    assert ("arm", "letter_J") in tested and ("letter_L", "letter_J") in tested
    assert ("arm", "platform") in tested and ("arm", "box") in tested
    assert ("arm", "letter_L") not in tested     # the fingers hold it
    assert ("arm", "letter_C") not in tested     # it rests on the letter the skill handles
    assert ("letter_L", "platform") not in tested   # put down on it
    assert ("letter_L", "letter_C") not in tested
    collision.place({})
    assert collision.tested() == {("arm", "table"), ("arm", "platform")}


@pytest.mark.slow
def test_a_put_down_onto_a_standing_letter_is_refused_before_anything_moves(cell):
    bundles = {s: load_skill(s, cell=cell.name) for s in ("Pi_Fl_L", "Tr_Fl_L")}
    driver = load_driver(cell)
    try:
        motion = MotionPath.for_cell(cell, driver)
        driver.reset(cell.robot.home, cell.robot.gripper_max, _poses(cell))
        start = settle(motion)
        picked = run_learned(cell, bundles["Pi_Fl_L"], motion, {})
        assert picked.unreachable is None and picked.observed.grasped
        refused = run_learned(cell, bundles["Tr_Fl_L"], motion, {"target": np.r_[0.53, 0.15, TOP]})
        assert refused.unreachable is not None
        assert "letter_L hits letter_J" in refused.unreachable
        j = refused.observed.objects["letter_J"]
        assert np.linalg.norm(j[:3] - start.objects["letter_J"][:3]) < 0.002   # untouched
        assert refused.observed.grasped   # still held: nothing moved
        clear = run_learned(cell, bundles["Tr_Fl_L"], motion, {"target": np.r_[0.40, 0.22, TOP]})
        assert clear.unreachable is None
        assert np.linalg.norm(clear.observed.objects["letter_L"][:2] - [0.40, 0.22]) < 0.015
        j = clear.observed.objects["letter_J"]
        assert np.linalg.norm(j[:3] - start.objects["letter_J"][:3]) < 0.002
    finally:
        driver.close()
