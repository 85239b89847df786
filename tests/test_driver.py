"""The PyBullet cell driver (DIRECT): it is found through its entry point, places objects where it
is told (their frames, not PyBullet's centre-of-mass frames), grasps by closing on an object,
lets go when the fingers open, and injects the faults tests need."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pybullet
import pytest
from skillcell_plugins.pybullet_cell.driver import CONTACT_CHECK_CYCLES, RELEASE_OPENING

from skillcell.config import load_cell
from skillcell.errors import SkillcellError
from skillcell.execution.driver import Driver, FaultInjection
from skillcell.execution.kinematics import pose_to_se3, se3_to_pose
from skillcell.execution.motion import CartesianReference, MotionPath
from skillcell.placement import home_placements, rest_pose, stance_of
from skillcell.plugins import load_driver

ROOT = Path(__file__).resolve().parents[1]
TASK1 = ROOT / "cells" / "scrabble-task1.yaml"


@pytest.fixture(scope="module")
def rig():
    cell = load_cell(TASK1)
    driver = load_driver(cell)
    try:
        yield cell, driver, MotionPath(cell.robot, driver)
    finally:
        driver.close()


def at_home(cell, driver, **objects):
    poses = home_placements(cell) | objects
    driver.reset(cell.robot.home, cell.robot.gripper_max, poses)
    return poses


def test_the_driver_is_found_through_its_entry_point(rig):
    cell, driver, _ = rig
    assert type(driver).__module__.startswith("skillcell_plugins.pybullet_cell")
    assert isinstance(driver, Driver) and isinstance(driver, FaultInjection)
    assert driver.control_period == pytest.approx(1 / cell.driver.control_rate_hz)


def test_an_unknown_driver_plugin_is_refused_naming_the_field(tmp_path):
    text = TASK1.read_text().replace("plugin: pybullet", "plugin: gazebo")
    path = tmp_path / "cell.yaml"
    path.write_text(text)
    with pytest.raises(SkillcellError) as info:
        load_driver(load_cell(path))
    assert "/driver/plugin" in str(info.value) and "gazebo" in str(info.value)
    assert "pybullet" in str(info.value)   # what is installed


def test_objects_are_read_back_where_they_were_put(rig):
    """The letter's centre of mass is not its frame origin: the driver converts both ways."""
    cell, driver, _ = rig
    letter = cell.objects["letter"]
    assert np.linalg.norm(letter.center_of_mass()) > 0.005
    pose = rest_pose(letter, np.array([0.5, 0.1, cell.fixtures["platform"].top()]), "lying", 0.7)
    at_home(cell, driver, letter=pose)
    read = driver.state().objects["letter"]
    assert np.allclose(read[:3], pose[:3], atol=1e-9)
    assert abs(abs(read[3:] @ pose[3:]) - 1) < 1e-12


def test_a_resting_object_stays_at_rest(rig):
    cell, driver, _ = rig
    poses = at_home(cell, driver)
    driver.step(500)
    after = driver.state().objects["letter"]
    assert np.linalg.norm(after[:3] - poses["letter"][:3]) < 1e-3
    assert stance_of(cell.objects["letter"], after).name == cell.objects["letter"].home.stance


def test_time_advances_by_control_cycles(rig):
    cell, driver, _ = rig
    at_home(cell, driver)
    t0 = driver.state().t
    driver.step(250)
    assert driver.state().t - t0 == pytest.approx(250 * driver.control_period)


def _grasp(cell, driver, motion):
    """Top-grasp the letter at home and lift it by 10 cm; return the state."""
    poses = at_home(cell, driver)
    grasp = se3_to_pose(pose_to_se3(poses["letter"]) * pose_to_se3(cell.objects["letter"].grasps["top"]))
    above = grasp + np.r_[0, 0, 0.10, 0, 0, 0, 0]
    gap = cell.robot.gripper_max
    poses_ = np.array([above, grasp, grasp, above])
    gaps = np.array([gap, gap, 0.0, 0.0])
    motion.run(CartesianReference(np.array([1.5, 2.5, 3.3, 4.3]), poses_, gaps))
    return driver.state()


def test_closing_on_an_object_grasps_it_and_opening_lets_go(rig):
    cell, driver, motion = rig
    held = _grasp(cell, driver, motion)
    letter = held.objects["letter"]
    assert held.grasped and driver.held == "letter"
    assert letter[2] > cell.fixtures["platform"].top() + 0.1        # lifted with the hand
    assert 0.02 < held.gripper < 0.03                               # closed on its 2.5 cm thickness
    ee = held.ee
    motion.run(CartesianReference(np.array([0.8]), ee[None], np.array([cell.robot.gripper_max])))
    driver.step(500)
    after = driver.state()
    assert not after.grasped
    assert after.objects["letter"][2] < letter[2] - 0.05             # it fell out of the open hand


def test_a_grasp_told_to_open_lets_go_though_the_fingers_are_held_back(rig):
    """The grasp goes when the fingers are told to open, not when they have opened, and the
    fingers pass through the object until they are clear of it. PyBullet can keep a pad's contact
    with its normal turned inwards after a fast turn, which holds back a finger told to open
    (seed 1, problem 74 of ``bench task1``); here the test's own motors hold them back."""
    cell, driver, motion = rig
    held = _grasp(cell, driver, motion)
    hand_to_letter = pose_to_se3(held.ee).actInv(pose_to_se3(held.objects["letter"]))
    driver.command(held.joints, cell.robot.gripper_max)
    fingers = [s[0] for s in driver.sim.getJointStates(driver.robot, driver.fingers)]
    driver.sim.setJointMotorControlArray(driver.robot, driver.fingers, pybullet.POSITION_CONTROL,
                                         targetPositions=fingers, forces=[1000.0] * 2)
    driver.step(CONTACT_CHECK_CYCLES)
    assert not driver.state().grasped
    driver.step(500)
    fallen = driver.state()
    assert fallen.gripper < held.gripper + RELEASE_OPENING                # still held back
    assert fallen.objects["letter"][2] < held.objects["letter"][2] - 0.05  # it fell through them
    driver.command(fallen.joints, cell.robot.gripper_max)   # the fingers open, clear of it
    driver.step(100)
    driver.move_object("letter", se3_to_pose(pose_to_se3(fallen.ee) * hand_to_letter))   # back in the hand
    driver.command(fallen.joints, 0.0)
    driver.step(100)
    assert driver.state().grasped                                          # they touch it again


def test_closing_on_nothing_grasps_nothing(rig):
    cell, driver, motion = rig
    at_home(cell, driver)
    ee = driver.state().ee
    motion.run(CartesianReference(np.array([1.0]), ee[None], np.array([0.0])))
    state = driver.state()
    assert not state.grasped and state.gripper < 0.002


def test_a_dropped_grasp_lets_the_object_fall(rig):
    cell, driver, motion = rig
    held = _grasp(cell, driver, motion)
    driver.drop_grasp()
    driver.step(600)
    state = driver.state()
    assert not state.grasped
    assert state.objects["letter"][2] < held.objects["letter"][2] - 0.05


def test_an_object_moved_by_hand_is_where_it_was_put_and_no_longer_held(rig):
    cell, driver, motion = rig
    _grasp(cell, driver, motion)
    letter = cell.objects["letter"]
    there = rest_pose(letter, np.array([0.4, 0.15, cell.fixtures["platform"].top()]), "standing", -2.0)
    driver.move_object("letter", there)
    assert not driver.state().grasped
    driver.step(300)
    now = driver.state().objects["letter"]
    assert np.linalg.norm(now[:3] - there[:3]) < 2e-3
    assert stance_of(letter, now).name == "standing"


def test_an_object_struck_at_its_top_falls_over_at_the_next_cycle(rig):
    """An impulse across a standing letter's thickness at its top knocks it over: it comes to
    rest lying beside where it stood; nothing moves before the next control cycle."""
    cell, driver, _ = rig
    at_home(cell, driver)
    driver.step(100)
    standing = driver.state().objects["letter"]
    driver.push_object("letter", np.array([0.0, -0.02, 0.0]), standing[:3] + np.r_[0, 0, 0.04])
    np.testing.assert_array_equal(driver.state().objects["letter"], standing)
    driver.step(1500)
    fallen = driver.state().objects["letter"]
    assert stance_of(cell.objects["letter"], fallen).name == "lying"
    assert 0.02 < standing[1] - fallen[1] < 0.08 and abs(fallen[0] - standing[0]) < 0.02


@pytest.mark.parametrize("name", ["scrabble-task1", "assembly"])
def test_fixtures_stand_where_the_config_puts_them(name):
    """PyBullet's bounding box of each fixture has the top the config computes (the station's
    centre of mass is well above its frame, so a frame mix-up would show)."""
    cell = load_cell(ROOT / "cells" / f"{name}.yaml")
    driver = load_driver(cell)
    try:
        for fixture_name, fixture in cell.fixtures.items():
            lo, hi = driver.sim.getAABB(driver.fixtures[fixture_name])
            assert hi[2] == pytest.approx(fixture.top(), abs=2e-3), fixture_name
    finally:
        driver.close()
