"""Running a learned skill on the arm: the observed state and the task-parameter frames go to the
skill's trajectory model, whose references (TP-HSMM stays tracked by LQT) are solved by IK in
turn until one is reachable, and that one goes down the motion path. The outcome is whatever the
driver observes afterwards."""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping

import numpy as np

from skillcell.execution.collision import Collides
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
                     room: Room | None = None, enough: float = 0.0, solves: int | None = None,
                     clock: Latency | None = None) -> tuple[JointReference, float]:
    """The joint reference to execute from end-effector state ``x_now`` (8,) and joint angles
    ``joints`` (7,), and the ``room`` it leaves (``inf`` without ``room``), among the skill's
    references that are ``valid`` (in the order :meth:`TrajectoryModel.references` gives them):
    the first the arm reaches whose room is at least ``enough``, or else the one reached with the
    most room (the first of equals). The arm reaches a reference with joints clipped at their
    limits, or else (a second pass over those it did not reach, the farthest reached along its
    waypoints first) with joints held at their limits (``clamp``: the arm reconfigures rather
    than stops short, as for a wrist a degree past its limit). With ``solves``, after that many
    path solves (both passes) the best reached so far is taken. Raises the first reference's
    :class:`~skillcell.execution.kinematics.Unreachable` if it reaches none, and
    :class:`NoReference` if none is valid. ``clock`` times the retrieval and the IK."""
    clock = clock or Latency()
    made: list[np.ndarray] = []
    along: dict[int, float] = {}   # how far along its waypoints the first pass got, unreached

    def attempts() -> Iterator[tuple[bool, int, np.ndarray]]:   # clamp, index, reference
        references = model.references(x_now, frame_poses, holding=holding)
        while True:
            with clock.part("retrieval"):
                x = next(references, None)
            if x is None:
                break
            if valid is None or valid(x):
                made.append(x)
                yield False, len(made) - 1, x
        for i in sorted(along, key=lambda i: -along[i]):
            yield True, i, made[i]

    first: Unreachable | None = None
    best: tuple[JointReference, float] | None = None
    for n, (clamp, i, x) in enumerate(attempts()):
        if solves is not None and n >= solves:
            break
        try:
            with clock.part("ik"):
                solved = motion.solve(cartesian(x, model.dt, motion.robot.gripper_max), joints,
                                      clamp=clamp)
        except Unreachable as e:
            first = first or e
            if not clamp:   # a path that collides is not freed by reconfiguring: tried last
                along[i] = -1.0 if isinstance(e, Collides) else e.index / len(x)
            continue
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
              clock: Latency | None = None, reference: JointReference | None = None,
              started: Callable[[JointReference], None] | None = None) -> Execution:
    """Retrieve the skill's references from the arm's current state and execute the one
    :func:`choose_reference` chooses (or ``reference``, chosen before); raises
    :class:`~skillcell.execution.kinematics.Unreachable` or :class:`NoReference` (before moving).
    ``clock`` times the retrieval and the IK, and is stopped as the motion starts;
    ``started(reference)`` is called then, before the first command."""
    clock = clock or Latency()
    if reference is None:
        state = motion.driver.state()
        reference, _ = choose_reference(model, motion, np.r_[state.ee, state.gripper_command],
                                        state.joints, frame_poses, holding=state.grasped,
                                        valid=valid, room=room, enough=enough, clock=clock)
    clock.stop()
    if started is not None:
        started(reference)
    return motion.execute(reference, on_cycle=on_cycle)
