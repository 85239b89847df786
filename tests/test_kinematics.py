"""Pinocchio kinematics against PyBullet's, and the inverse kinematics' promises."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation
from skillcell_plugins.pybullet_cell import PyBulletCell

from skillcell.config import build_cell
from skillcell.execution import kinematics as kinematics_module
from skillcell.execution.kinematics import (
    ACCEPT_POSITION,
    ACCEPT_ROTATION,
    POSITION_TOL,
    ROTATION_TOL,
    ArmKinematics,
    Unreachable,
)
from skillcell.placement import home_placements

ROOT = Path(__file__).resolve().parents[1]
TASK1 = ROOT / "cells" / "scrabble-task1.yaml"
MOVED_BASE = [0.3, -0.2, 0.1, *Rotation.from_euler("z", 0.7).as_quat()]   # translated and yawed
BASES = {"base-at-origin": None, "base-moved": MOVED_BASE}


def position_error(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(a[:3] - b[:3]))


def rotation_error(a: np.ndarray, b: np.ndarray) -> float:
    """Angle (rad) of the rotation between the orientations of poses ``a`` and ``b``."""
    return float((Rotation.from_quat(a[3:]).inv() * Rotation.from_quat(b[3:])).magnitude())


@pytest.fixture(scope="module", params=list(BASES), ids=list(BASES))
def rig(request):
    """(cell, kinematics, driver) for the task-1 cell, with its robot base at the origin or moved."""
    raw = yaml.safe_load(TASK1.read_text(encoding="utf-8"))
    if BASES[request.param] is not None:
        raw["robot"]["base"] = BASES[request.param]
    cell = build_cell(raw, TASK1)
    driver = PyBulletCell(cell, gui=False)
    try:
        yield cell, ArmKinematics(cell.robot), driver
    finally:
        driver.close()


def test_fk_with_a_moved_base_is_the_base_pose_times_the_fk_at_the_origin():
    raw = yaml.safe_load(TASK1.read_text(encoding="utf-8"))
    at_origin = ArmKinematics(build_cell(raw, TASK1).robot)
    raw["robot"]["base"] = MOVED_BASE
    moved = build_cell(raw, TASK1)
    np.testing.assert_allclose(moved.robot.base, MOVED_BASE, atol=1e-12)
    kinematics = ArmKinematics(moved.robot)
    base_rotation = Rotation.from_quat(MOVED_BASE[3:])
    for joints in np.random.default_rng(5).uniform(kinematics.lower, kinematics.upper, size=(5, 7)):
        local = at_origin.fk(joints)
        expected = np.r_[base_rotation.apply(local[:3]) + MOVED_BASE[:3],
                         (base_rotation * Rotation.from_quat(local[3:])).as_quat()]
        pose = kinematics.fk(joints)
        assert position_error(pose, expected) < 1e-9
        assert rotation_error(pose, expected) < 1e-9


def test_fk_matches_pybullet_link_pose(rig):
    cell, kinematics, driver = rig
    rng = np.random.default_rng(20240611)
    configurations = [cell.robot.home, kinematics.lower, kinematics.upper,
                      *rng.uniform(kinematics.lower, kinematics.upper, size=(20, 7))]
    for joints in configurations:
        driver.reset(joints, cell.robot.gripper_max / 2, home_placements(cell))
        state = driver.state()
        np.testing.assert_allclose(state.joints, joints, atol=1e-12)     # at rest where it was put
        pose = kinematics.fk(joints)
        assert pose.shape == (7,)
        assert position_error(pose, state.ee) < 1e-6, (joints, pose, state.ee)
        assert rotation_error(pose, state.ee) < 1e-6, (joints, pose, state.ee)


def assert_round_trip(kinematics: ArmKinematics, joints: np.ndarray, start: np.ndarray) -> None:
    goal = kinematics.fk(joints)
    result = kinematics.ik(goal, start)
    reached = kinematics.fk(result.joints)
    assert position_error(reached, goal) < POSITION_TOL, (joints, start, result)
    assert rotation_error(reached, goal) < ROTATION_TOL, (joints, start, result)
    # what the result reports is what it reaches
    assert result.position_error == pytest.approx(position_error(reached, goal), abs=2e-5)
    assert result.rotation_error == pytest.approx(rotation_error(reached, goal), abs=2e-4)
    assert kinematics.within_limits(result.joints)


def test_ik_round_trip_from_a_warm_start(rig):
    """Configurations within 0.5 rad of home per joint, solved from 0.05 rad away."""
    cell, kinematics, _ = rig
    rng = np.random.default_rng(7)
    for _ in range(12):
        joints = np.clip(cell.robot.home + rng.uniform(-0.5, 0.5, 7), kinematics.lower, kinematics.upper)
        assert_round_trip(kinematics, joints, joints + rng.normal(0.0, 0.05, 7))


def test_ik_round_trip_from_a_warm_start_anywhere_within_limits(rig):
    _, kinematics, _ = rig
    rng = np.random.default_rng(7)
    middle, half = (kinematics.lower + kinematics.upper) / 2, (kinematics.upper - kinematics.lower) / 2
    for _ in range(12):
        joints = rng.uniform(middle - 0.8 * half, middle + 0.8 * half)
        assert_round_trip(kinematics, joints, joints + rng.normal(0.0, 0.05, 7))


def test_ik_round_trip_from_home_near_the_home_pose(rig):
    """Poses a few cm and a fraction of a radian from home, solved from home: the motion path's case."""
    cell, kinematics, _ = rig
    rng = np.random.default_rng(11)
    home = kinematics.fk(cell.robot.home)
    for _ in range(10):
        goal = home.copy()
        goal[:3] += rng.uniform(-0.08, 0.08, 3)
        turn = Rotation.from_rotvec(rng.uniform(-0.3, 0.3, 3))
        goal[3:] = (turn * Rotation.from_quat(home[3:])).as_quat()
        result = kinematics.ik(goal, cell.robot.home)
        reached = kinematics.fk(result.joints)
        assert position_error(reached, goal) < ACCEPT_POSITION
        assert rotation_error(reached, goal) < ACCEPT_ROTATION
        assert kinematics.within_limits(result.joints)


def test_ik_respects_the_joint_limits(rig):
    """Poses the arm reaches only just outside its (soft) joint limits, solved from there: the
    solution stays within kinematics.lower/upper, or the pose is reported unreachable."""
    cell, kinematics, _ = rig
    margin = 0.5 * (kinematics.lower - kinematics.model.lowerPositionLimit)   # inside the URDF range
    assert np.all(margin > 0)
    solved = unreachable = 0
    for j in range(7):
        for side in (-1, 1):
            joints = np.clip(cell.robot.home, kinematics.lower + 0.3, kinematics.upper - 0.3)
            joints[j] = kinematics.lower[j] - margin[j] if side < 0 else kinematics.upper[j] + margin[j]
            try:
                result = kinematics.ik(kinematics.fk(joints), joints)
            except Unreachable:
                unreachable += 1
                continue
            solved += 1
            assert np.all(result.joints >= kinematics.lower), (j, side, result.joints - kinematics.lower)
            assert np.all(result.joints <= kinematics.upper), (j, side, kinematics.upper - result.joints)
            assert kinematics.within_limits(result.joints)
    assert solved + unreachable == 14 and solved > 0


def test_ik_of_a_pose_out_of_reach_raises_unreachable_naming_it(rig):
    cell, kinematics, _ = rig
    goal = kinematics.fk(cell.robot.home)
    goal[:3] += [2.0, 0.0, 0.0]                                        # 2 m further out
    with pytest.raises(Unreachable) as info:
        kinematics.ik(goal, cell.robot.home)
    error = info.value
    np.testing.assert_allclose(error.pose, goal)
    text = str(error)
    assert str(np.round(goal, 4).tolist()) in text, text
    assert "unreachable" in text
    assert error.position_error > 1.0                                  # the arm reaches < 1 m
    match = re.search(r"best solution is ([\d.]+) mm and ([\d.]+) deg off", text)
    assert match and float(match.group(1)) == pytest.approx(error.position_error * 1e3, abs=0.1)
    assert error.index is None


def test_ik_gives_up_early_on_a_pose_it_cannot_accept_and_on_no_other(rig, monkeypatch):
    """The IK stops when the pace of its error cannot bring it within the acceptance by its last
    iteration: on poses just past the joint limits (solved with clipping and with clamping), the
    same verdicts and solutions as running every iteration, in fewer iterations."""
    cell, kinematics, _ = rig
    rng = np.random.default_rng(3)
    margin = 0.5 * (kinematics.lower - kinematics.model.lowerPositionLimit)
    cases = []
    for j in range(7):
        for side in (-1, 1):
            joints = np.clip(cell.robot.home, kinematics.lower + 0.3, kinematics.upper - 0.3)
            joints += rng.uniform(-0.2, 0.2, 7)
            joints[j] = kinematics.lower[j] - margin[j] if side < 0 else kinematics.upper[j] + margin[j]
            start = np.clip(joints + rng.uniform(-0.3, 0.3, 7), kinematics.lower, kinematics.upper)
            cases += [(kinematics.fk(joints), start, clamp) for clamp in (False, True)]

    steps = []
    step = ArmKinematics._step
    monkeypatch.setattr(ArmKinematics, "_step", lambda self, *a: steps.append(1) or step(self, *a))

    def verdicts() -> tuple[list[np.ndarray | None], int]:
        steps.clear()
        out = []
        for pose, start, clamp in cases:
            try:
                out.append(kinematics.ik(pose, start, clamp=clamp).joints)
            except Unreachable:
                out.append(None)
        return out, len(steps)

    early, early_steps = verdicts()
    monkeypatch.setattr(kinematics_module, "_hopeless", lambda misses, max_iter: False)
    full, full_steps = verdicts()
    assert [e is None for e in early] == [f is None for f in full]
    assert all(np.array_equal(e, f) for e, f in zip(early, full, strict=True) if e is not None)
    assert sum(f is None for f in full) >= 3                       # some are given up on
    assert early_steps < full_steps - 100 * sum(f is None for f in full)
