"""Running a learned skill on the arm: the observed state and the task-parameter frames go to the
skill's trajectory model, whose references (TP-HSMM stays tracked by LQT) are solved by IK in
turn until one is reachable, and that one goes down the motion path. The outcome is whatever the
driver observes afterwards."""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping

import numpy as np

from skillcell.execution.kinematics import Unreachable
from skillcell.execution.motion import CartesianReference, Execution, MotionPath
from skillcell.skills.trajectory import TrajectoryModel


def cartesian(x: np.ndarray, dt: float, gripper_max: float) -> CartesianReference:
    """The Cartesian reference (waypoints every ``dt`` s from now) of a retrieved reference
    ``x`` (T, 8) whose first row is the current end-effector pose and commanded gap."""
    x = x[1:]
    q = x[:, 3:7] / np.linalg.norm(x[:, 3:7], axis=1, keepdims=True)
    t = dt * np.arange(1, len(x) + 1)
    return CartesianReference(t, np.c_[x[:, :3], q], np.clip(x[:, 7], 0.0, gripper_max))


def run_skill(model: TrajectoryModel, motion: MotionPath, frame_poses: Mapping[str, np.ndarray], *,
              on_cycle: Callable[[], None] | None = None) -> Execution:
    """Retrieve the skill's references from the arm's current state and execute the first (in the
    order :meth:`TrajectoryModel.references` gives them) the arm can reach; if none can, the first
    it reaches with joints held at their limits (``clamp``: the arm reconfigures rather than
    stops short, as for a wrist a degree past its limit); raises the first reference's
    :class:`~skillcell.execution.kinematics.Unreachable` (before moving) if none can be."""
    state = motion.driver.state()
    x_now = np.r_[state.ee, state.gripper_command]
    made: list[np.ndarray] = []

    def made_as_asked() -> Iterator[np.ndarray]:   # the references are made lazily, and kept
        for x in model.references(x_now, frame_poses, holding=state.grasped):
            made.append(x)
            yield x

    first: Unreachable | None = None
    for clamp, references in ((False, made_as_asked()), (True, made)):
        for x in references:
            try:
                joints = motion.solve(cartesian(x, model.dt, motion.robot.gripper_max), state.joints,
                                      clamp=clamp)
            except Unreachable as e:
                first = first or e
                continue
            return motion.execute(joints, on_cycle=on_cycle)
    assert first is not None, "a trajectory model gives at least one reference"
    raise first
