"""Running a learned skill on the arm: the observed state and the task-parameter frames go to the
skill's trajectory model, whose references (TP-HSMM stays tracked by LQT) are solved by IK in
turn until one is reachable, and that one goes down the motion path. The outcome is whatever the
driver observes afterwards."""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping

import numpy as np

from skillcell.execution.kinematics import Unreachable
from skillcell.execution.latency import Latency
from skillcell.execution.motion import CartesianReference, Execution, JointReference, MotionPath
from skillcell.skills.trajectory import TrajectoryModel


def cartesian(x: np.ndarray, dt: float, gripper_max: float) -> CartesianReference:
    """The Cartesian reference (waypoints every ``dt`` s from now) of a retrieved reference
    ``x`` (T, 8) whose first row is the current end-effector pose and commanded gap."""
    x = x[1:]
    q = x[:, 3:7] / np.linalg.norm(x[:, 3:7], axis=1, keepdims=True)
    t = dt * np.arange(1, len(x) + 1)
    return CartesianReference(t, np.c_[x[:, :3], q], np.clip(x[:, 7], 0.0, gripper_max))


Valid = Callable[[np.ndarray], bool]                   # Cartesian reference (T, 8) -> does the skill's work?
Room = Callable[[JointReference, np.ndarray], float]   # (joint reference, its Cartesian (T, 8)) -> rad left


class NoReference(Exception):
    """None of a skill's references does the skill's work (nothing was sent to the arm)."""


def choose_reference(model: TrajectoryModel, motion: MotionPath, x_now: np.ndarray, joints: np.ndarray,
                     frame_poses: Mapping[str, np.ndarray], *, holding: bool, valid: Valid | None = None,
                     room: Room | None = None, enough: float = 0.0,
                     clock: Latency | None = None) -> tuple[JointReference, float]:
    """The joint reference to execute from end-effector state ``x_now`` (8,) and joint angles
    ``joints`` (7,), and the ``room`` it leaves (``inf`` without ``room``), among the skill's
    references that are ``valid`` (in the order :meth:`TrajectoryModel.references` gives them):
    the first the arm reaches whose room is at least ``enough``, or else the one reached with the
    most room (the first of equals). The arm reaches a reference with joints clipped at their
    limits, or else (a second pass over those it did not reach) with joints held at their limits
    (``clamp``: the arm reconfigures rather than stops short, as for a wrist a degree past its
    limit). Raises the first reference's :class:`~skillcell.execution.kinematics.Unreachable` if
    it reaches none, and :class:`NoReference` if none is valid. ``clock`` times the retrieval
    and the IK."""
    clock = clock or Latency()
    made: list[np.ndarray] = []

    def made_as_asked() -> Iterator[np.ndarray]:   # the valid references, made lazily, and kept
        references = model.references(x_now, frame_poses, holding=holding)
        while True:
            with clock.part("retrieval"):
                x = next(references, None)
            if x is None:
                return
            if valid is None or valid(x):
                made.append(x)
                yield x

    first: Unreachable | None = None
    best: tuple[JointReference, float] | None = None
    reached: set[int] = set()
    for clamp, references in ((False, made_as_asked()), (True, made)):
        for i, x in enumerate(references):
            if i in reached:
                continue
            try:
                with clock.part("ik"):
                    solved = motion.solve(cartesian(x, model.dt, motion.robot.gripper_max), joints,
                                          clamp=clamp)
            except Unreachable as e:
                first = first or e
                continue
            reached.add(i)
            left = np.inf if room is None else room(solved, x)
            if left >= enough:
                return solved, left
            if best is None or left > best[1]:
                best = (solved, left)
    if best is not None:
        return best
    if first is None:
        raise NoReference(f"no reference of {model.skill} does what the skill is for from here")
    raise first


def run_skill(model: TrajectoryModel, motion: MotionPath, frame_poses: Mapping[str, np.ndarray], *,
              on_cycle: Callable[[], None] | None = None, valid: Valid | None = None,
              room: Room | None = None, enough: float = 0.0,
              clock: Latency | None = None) -> Execution:
    """Retrieve the skill's references from the arm's current state and execute the one
    :func:`choose_reference` chooses; raises
    :class:`~skillcell.execution.kinematics.Unreachable` or :class:`NoReference` (before moving).
    ``clock`` times the retrieval and the IK, and is stopped as the motion starts."""
    clock = clock or Latency()
    state = motion.driver.state()
    joints, _ = choose_reference(model, motion, np.r_[state.ee, state.gripper_command], state.joints,
                                 frame_poses, holding=state.grasped, valid=valid, room=room,
                                 enough=enough, clock=clock)
    clock.stop()
    return motion.execute(joints, on_cycle=on_cycle)
