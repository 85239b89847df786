"""The settle after a skill ends when the cell is still, not after a fixed time: the PyBullet
driver's velocities (DIRECT), an object dropped waited for until it rests, and a driver that
measures no velocities, or reads them as nonsense, settled the whole ``SETTLE_S``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from skillcell.config import load_cell
from skillcell.execution import trial
from skillcell.execution.driver import CellVelocities, Velocities
from skillcell.execution.motion import MotionPath
from skillcell.execution.trial import settle, still
from skillcell.placement import home_placements
from skillcell.plugins import load_driver

ROOT = Path(__file__).resolve().parents[1]
CELL = load_cell(ROOT / "cells" / "scrabble-task1.yaml")
LETTER = CELL.objects["letter"]


@pytest.fixture(scope="module")
def driver():
    driver = load_driver(CELL)
    try:
        yield driver
    finally:
        driver.close()


def _placed(driver, height: float = 0.0) -> np.ndarray:
    """Reset with the letter at its home, at rest, or ``height`` m above; the pose it rests at."""
    poses = home_placements(CELL)
    rest = poses["letter"]
    driver.reset(CELL.robot.home, CELL.robot.gripper_max,
                 poses | {"letter": rest + np.r_[0, 0, height, 0, 0, 0, 0]})
    return rest


class Passing:
    """A driver passing everything on to ``driver``, with its velocities read as ``rates``
    (a function of the true ones) or, with ``rates`` None, measuring none."""

    def __init__(self, driver, rates=None) -> None:
        self.driver, self.control_period = driver, driver.control_period
        if rates is not None:
            self.velocities = lambda: rates(driver.velocities())

    def state(self):
        return self.driver.state()

    def command(self, joints, gripper):
        self.driver.command(joints, gripper)

    def step(self, cycles=1):
        self.driver.step(cycles)

    def reset(self, joints, gripper, objects):
        self.driver.reset(joints, gripper, objects)

    def close(self):
        pass


def test_the_driver_measures_an_objects_velocity_from_a_push(driver):
    assert isinstance(driver, Velocities)
    _placed(driver)
    driver.step(50)
    at = driver.state().objects["letter"]
    assert still(driver.velocities())
    driver.push_object("letter", np.array([0.0, 0.0, 0.02]), at[:3])   # 2 cN s up, 80 g
    driver.step(1)
    v = driver.velocities().objects["letter"]
    assert v[2] == pytest.approx(0.02 / LETTER.mass, rel=0.1) and not still(driver.velocities())


def test_a_cell_at_rest_settles_at_once_and_a_dropped_letter_once_it_rests(driver):
    motion = MotionPath(CELL.robot, driver)
    _placed(driver)
    t0 = driver.state().t
    assert settle(motion).t - t0 < 0.05
    rest = _placed(driver, height=0.05)
    t0 = driver.state().t
    state = settle(motion)
    assert 0.1 < state.t - t0 <= trial.SETTLE_S + 1e-9   # falling 5 cm takes 0.1 s
    assert state.objects["letter"][2] == pytest.approx(rest[2], abs=0.003)
    v = driver.velocities()
    assert np.abs(v.joints).max() < trial.STILL_JOINT
    assert np.linalg.norm(v.objects["letter"][:3]) < trial.STILL_LINEAR
    assert np.linalg.norm(v.objects["letter"][3:]) < trial.STILL_ANGULAR


def test_without_velocities_or_with_nonsense_ones_the_settle_takes_its_whole_time(driver):
    def nonsense(v: CellVelocities) -> CellVelocities:
        return CellVelocities(v.joints * np.nan, v.gripper, v.objects)

    for rates in (None, nonsense):
        wrapped = Passing(driver, rates)
        assert isinstance(wrapped, Velocities) == (rates is not None)
        _placed(driver)
        t0 = driver.state().t
        assert settle(MotionPath(CELL.robot, wrapped)).t - t0 == pytest.approx(trial.SETTLE_S)
