"""tools/bench_tracking.py on PyBullet DIRECT: an arm commanded into a fixture is seen lagging
its command past the driver node's protective stop and touching the fixture; a free motion is
tracked closely and touches nothing."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from bench_tracking import Tracked

from skillcell.bus.driver_node import TRACKING_LIMIT
from skillcell.config import load_cell
from skillcell.execution.collision import CollisionModel
from skillcell.execution.kinematics import ArmKinematics
from skillcell.placement import home_placements
from skillcell.plugins import load_driver

ROOT = Path(__file__).resolve().parents[1]


def _move(driver, joints: np.ndarray, seconds: float) -> None:
    """Command a straight joint path from where the arm is to ``joints`` over ``seconds``."""
    start, n = driver.state().joints, round(seconds / driver.control_period)
    for s in np.linspace(0, 1, n):
        driver.command(start + s * (joints - start), driver.state().gripper_command)
        driver.step(1)


def test_an_arm_pushed_into_the_platform_is_flagged_and_a_free_one_is_not():
    cell = load_cell(ROOT / "cells" / "scrabble-task1.yaml")
    driver = load_driver(cell)
    try:
        driver.reset(cell.robot.home, cell.robot.gripper_max, home_placements(cell))
        collision = CollisionModel(cell)
        collision.place({})
        kin = ArmKinematics(cell.robot)
        home = np.asarray(cell.robot.home, float)
        above = kin.fk(home)
        above[:3] = [0.48, 0.05, 0.20]      # over the platform, whose top is at z = 0.05
        below = above.copy()
        below[2] = -0.15                    # 20 cm into it
        q_above = kin.ik(above, home).joints
        with Tracked(driver, collision) as free:
            _move(driver, q_above, 1.5)
        q_below = kin.ik(below, q_above, clamp=True).joints
        with Tracked(driver, collision) as pushed:
            _move(driver, q_below, 1.5)
    finally:
        driver.close()
    assert max(lag.max() for lag in free.lags) < 0.05 and free.contact is None
    assert max(lag.max() for lag in pushed.lags) > TRACKING_LIMIT
    assert pushed.contact is not None and "platform" in pushed.contact
