"""Running a learned skill on the arm: the observed state and the task-parameter frames go to the
skill's trajectory model, whose reference (TP-HSMM stays tracked by LQT) goes down the motion
path. The outcome is whatever the driver observes afterwards."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from skillcell.execution.motion import CartesianReference, Execution, MotionPath
from skillcell.skills.trajectory import TrajectoryModel


def reference_from(model: TrajectoryModel, x_now: np.ndarray, frame_poses: Mapping[str, np.ndarray],
                   gripper_max: float) -> CartesianReference:
    """The Cartesian reference (waypoints every ``model.dt`` from now) the model gives from the
    end-effector pose and commanded gap ``x_now`` (8,) in these frames."""
    x = model.retrieve(x_now, frame_poses)[1:]   # its first row is x_now
    q = x[:, 3:7] / np.linalg.norm(x[:, 3:7], axis=1, keepdims=True)
    t = model.dt * np.arange(1, len(x) + 1)
    return CartesianReference(t, np.c_[x[:, :3], q], np.clip(x[:, 7], 0.0, gripper_max))


def run_skill(model: TrajectoryModel, motion: MotionPath, frame_poses: Mapping[str, np.ndarray]) -> Execution:
    """Retrieve the skill's reference from the arm's current state and execute it; raises
    :class:`~skillcell.execution.kinematics.Unreachable` (before moving) if a waypoint cannot be reached."""
    state = motion.driver.state()
    x_now = np.r_[state.ee, state.gripper_command]
    return motion.run(reference_from(model, x_now, frame_poses, motion.robot.gripper_max))
