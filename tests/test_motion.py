"""The motion path on the PyBullet cell (DIRECT): Ruckig keeps the robot's limits, the arm gets where
it was sent, and an unreachable waypoint is reported before anything moves."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation
from skillcell_plugins.pybullet_cell import PyBulletCell

from skillcell.config import Cell, load_cell
from skillcell.execution.kinematics import Unreachable
from skillcell.execution.motion import JUMP_SHARE, CartesianReference, Execution, MotionPath
from skillcell.placement import home_placements

ROOT = Path(__file__).resolve().parents[1]
TASK1 = ROOT / "cells" / "scrabble-task1.yaml"
SLACK = 1e-9   # relative


@pytest.fixture(scope="module")
def rig():
    cell = load_cell(TASK1)
    driver = PyBulletCell(cell, gui=False)
    try:
        yield cell, driver, MotionPath(cell.robot, driver)
    finally:
        driver.close()


def reset_home(cell: Cell, driver: PyBulletCell) -> None:
    driver.reset(cell.robot.home, cell.robot.gripper_max, home_placements(cell))


def assert_within_limits(run: Execution, cell: Cell) -> None:
    lim, grip = cell.robot.limits, cell.robot.gripper_limits
    for what, peak, bound in (
            ("velocity", run.peak_velocity, np.r_[lim.velocity, grip.velocity]),
            ("acceleration", run.peak_acceleration, np.r_[lim.acceleration, grip.acceleration]),
            ("jerk", run.peak_jerk, np.r_[lim.jerk, grip.jerk])):
        assert peak is not None and peak.shape == (8,), what
        assert np.all(np.isfinite(peak)), what
        assert np.all(peak <= bound * (1 + SLACK)), (what, peak / bound)


def rotation_error(a: np.ndarray, b: np.ndarray) -> float:
    return float((Rotation.from_quat(a[3:]).inv() * Rotation.from_quat(b[3:])).magnitude())


def descent(start: np.ndarray, n: int = 5, drop: float = 0.10, yaw: float = 0.4) -> np.ndarray:
    """(n, 7) poses at 10 Hz: the hand ``drop`` m down and turned ``yaw`` rad about world z."""
    poses = np.empty((n, 7))
    for i, s in enumerate(np.linspace(0, 1, n + 1)[1:]):
        poses[i, :3] = start[:3] + [0.0, 0.0, -drop * s]
        poses[i, 3:] = (Rotation.from_euler("z", yaw * s) * Rotation.from_quat(start[3:])).as_quat()
    return poses


class CountingDriver:
    """A driver that passes everything on and counts the commands and steps it was given."""

    def __init__(self, driver: PyBulletCell) -> None:
        self.driver, self.commands, self.steps = driver, 0, 0
        self.control_period = driver.control_period

    def state(self):
        return self.driver.state()

    def command(self, joints, gripper):
        self.commands += 1
        self.driver.command(joints, gripper)

    def step(self, cycles=1):
        self.steps += cycles
        self.driver.step(cycles)

    def reset(self, joints, gripper, objects):
        self.driver.reset(joints, gripper, objects)

    def close(self):
        pass


def test_descent_with_yaw_and_gripper_closing_keeps_the_limits_and_arrives(rig):
    cell, driver, path = rig
    reset_home(cell, driver)
    before = driver.state()
    n = 5
    t = 0.1 * np.arange(1, n + 1)                                   # 10 Hz
    poses = descent(before.ee, n)
    gripper = np.linspace(cell.robot.gripper_max, 0.02, n + 1)[1:]
    run = path.run(CartesianReference(t, poses, gripper))

    assert_within_limits(run, cell)
    assert np.all(run.peak_velocity > 0)                             # every joint and the fingers moved
    after = driver.state()
    assert np.linalg.norm(after.ee[:3] - poses[-1, :3]) < 2e-3, after.ee - poses[-1]
    assert rotation_error(after.ee, poses[-1]) < 0.02
    assert after.gripper == pytest.approx(gripper[-1], abs=2e-3)
    assert len(run.states) == n
    assert run.cycles == round((after.t - before.t) / driver.control_period)
    assert after.t - before.t >= t[-1] - 1e-9                        # no waypoint came early
    # the arm went down and turned (the reference was followed, not skipped)
    assert after.ee[2] < before.ee[2] - 0.09
    assert rotation_error(after.ee, before.ee) > 0.3


def test_unreachable_waypoint_is_reported_before_any_command(rig):
    cell, driver, _ = rig
    reset_home(cell, driver)
    counting = CountingDriver(driver)
    path = MotionPath(cell.robot, counting)
    before = driver.state()
    poses = descent(before.ee, 4)
    poses[3, :3] += [2.0, 0.0, 0.0]                                  # the last waypoint 2 m away
    reference = CartesianReference(0.1 * np.arange(1, 5), poses, np.full(4, cell.robot.gripper_max))
    with pytest.raises(Unreachable) as info:
        path.run(reference)
    assert info.value.index == 3
    assert "(waypoint 3)" in str(info.value)
    np.testing.assert_allclose(info.value.pose, poses[3])
    assert counting.commands == 0 and counting.steps == 0
    after = driver.state()
    assert after.t == before.t
    np.testing.assert_array_equal(after.joints, before.joints)
    np.testing.assert_array_equal(after.ee, before.ee)


def test_a_reference_after_an_unreachable_one_still_runs(rig):
    cell, driver, path = rig
    reset_home(cell, driver)
    start = driver.state()
    bad = descent(start.ee, 2)
    bad[0, 2] += 2.0
    with pytest.raises(Unreachable):
        path.run(CartesianReference(np.array([0.1, 0.2]), bad, np.full(2, 0.04)))
    poses = descent(start.ee, 3, drop=0.05, yaw=-0.2)
    run = path.run(CartesianReference(np.array([0.1, 0.2, 0.3]), poses, np.full(3, 0.04)))
    assert_within_limits(run, cell)
    assert np.linalg.norm(driver.state().ee[:3] - poses[-1, :3]) < 2e-3


waypoint = st.tuples(st.floats(-0.05, 0.05), st.floats(-0.05, 0.05), st.floats(-0.05, 0.05),   # m
                     st.floats(-0.4, 0.4),                                                       # yaw, rad
                     st.floats(0.0, 0.08),                                                       # gap, m
                     st.floats(0.05, 0.3))                                                       # s


@settings(max_examples=10, deadline=None, database=None)
@given(waypoints=st.lists(waypoint, min_size=1, max_size=4))
def test_random_reachable_waypoints_near_home_keep_the_limits(rig, waypoints):
    cell, driver, path = rig
    reset_home(cell, driver)
    home = driver.state().ee
    w = np.array(waypoints)
    poses = np.empty((len(w), 7))
    poses[:, :3] = home[:3] + w[:, :3]
    poses[:, 3:] = (Rotation.from_euler("z", w[:, 3:4]) * Rotation.from_quat(home[3:])).as_quat()
    run = path.run(CartesianReference(np.cumsum(w[:, 5]), poses, w[:, 4]))
    assert_within_limits(run, cell)
    assert len(run.states) == len(w)
    assert np.linalg.norm(driver.state().ee[:3] - poses[-1, :3]) < 2e-3


# Recorded from validation problem 3 of Task-1: the arm laying a side-grasped letter down at the
# edge, its wrist at its lower limit; the next waypoint turns the hand 1.3 degrees further.
AT_WRIST_LIMIT = np.array([-1.5253, 1.4495, 0.9058, -1.3929, 0.2762, 1.1911, -2.8973])
PAST_WRIST_LIMIT = np.array([0.4319, -0.2635, 0.1137, 0.0234, -0.627, -0.7784, 0.02])


def test_a_pose_past_a_joint_limit_is_reached_by_the_other_joints_when_clamped(rig):
    """Clipping the wrist stalls 1.3 degrees short; holding it at its limit lets the shoulder and
    elbow turn the hand: the pose is reached within the limits, with small joint changes."""
    _, _, motion = rig
    kinematics = motion.kinematics
    with pytest.raises(Unreachable) as info:
        kinematics.ik(PAST_WRIST_LIMIT, AT_WRIST_LIMIT)
    assert np.degrees(info.value.rotation_error) > 1.0
    result = kinematics.ik(PAST_WRIST_LIMIT, AT_WRIST_LIMIT, clamp=True)
    assert kinematics.within_limits(result.joints)
    assert result.joints[6] == pytest.approx(kinematics.lower[6])                # the wrist held there
    assert result.position_error < 1e-3 and result.rotation_error < np.radians(0.1)
    assert np.abs(result.joints - AT_WRIST_LIMIT).max() < 0.15                  # rad: no reconfiguration


def test_a_clamped_solution_faster_than_the_joint_limits_is_a_jump_and_unreachable(rig):
    """The same waypoint 0.1 s away is solved; 1 ms away it would need a joint at tens of rad/s."""
    _, _, motion = rig
    for dt, reachable in ((0.1, True), (0.001, False)):
        reference = CartesianReference(np.array([dt]), PAST_WRIST_LIMIT[None], np.array([0.0]))
        if reachable:
            joints = motion.solve(reference, AT_WRIST_LIMIT, clamp=True).joints
            assert motion.kinematics.within_limits(joints[0])
            continue
        with pytest.raises(Unreachable, match="only by a jump of") as info:
            motion.solve(reference, AT_WRIST_LIMIT, clamp=True)
        assert info.value.index == 0 and info.value.jump > JUMP_SHARE
