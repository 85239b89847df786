"""Cartesian jogging (:class:`~skillcell.execution.motion.Jog`, what ``cmd/teleop`` drives):
a long turn of the hand is followed smoothly, its target pose a rotation to the last bit."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from skillcell.config import load_cell
from skillcell.execution.kinematics import pose_to_se3
from skillcell.execution.motion import Jog, MotionPath
from skillcell.plugins import load_driver

ROOT = Path(__file__).resolve().parents[1]
AFTER_SIDE_PICK = [-0.82109, 0.9815, 0.04585, -1.56665, 0.88595, 1.19761, 1.26011]   # Task-1


@pytest.fixture(scope="module")
def path():
    cell = load_cell(ROOT / "cells" / "scrabble-task1.yaml")
    driver = load_driver(cell)
    yield cell, MotionPath.for_cell(cell, driver)
    driver.close()


def test_a_quarter_turn_of_the_hand_is_followed_without_a_refusal(path):
    """Laying a side-grasped letter down turns the hand 90 degrees about a horizontal axis. The
    target's orientation used to go through a quaternion every cycle, whose rounding grew
    threefold per cycle until the joints jumped and the jog refused the turn after 24 ms."""
    cell, motion = path
    start = np.r_[AFTER_SIDE_PICK, 0.0]
    jog = Jog(motion, cell.teleop, 1e-3, start)
    begin = pose_to_se3(jog.pose)
    turn = np.array([0.0, -np.pi / 4, 0.0])   # rad/s for 2 s, then at rest
    refusals = []
    for k in range(2600):
        step = jog.step(np.r_[np.zeros(3), turn] if k < 2000 else None, 0.0)
        if step.limited is not None and step.limited[1].startswith("refused"):
            refusals.append((k, step.limited[1]))
    assert not refusals, refusals[:3]
    assert abs(np.linalg.norm(jog.pose[3:]) - 1.0) < 1e-12
    end = pose_to_se3(jog.pose)
    turned = pin.log3(end.rotation @ begin.rotation.T)
    # the turn taken up and braked jerk-limited: a little less than 2 s at full rate
    assert np.allclose(turned[[0, 2]], 0.0, atol=1e-6) and -1.6 < turned[1] < -1.4, turned
    assert np.linalg.norm(end.translation - begin.translation) < 1e-3
