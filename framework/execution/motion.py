"""The motion path every motion takes to the arm, demonstrated or learned.

Cartesian reference (end-effector pose and finger gap over time)
-> inverse kinematics for every waypoint, warm-started (all solved before anything moves, so an
   unreachable pose is reported, never sent), and, where the cell asks for it
   (``robot.collision_check``), the joint path tested against the cell's fixtures: one that
   would hit a fixture is refused as unreachable too
-> Ruckig: a jerk-limited trajectory through the joint waypoints within the robot's limits,
   one segment per waypoint, at the driver's control rate
-> joint position commands to the driver, one per control cycle.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from ruckig import InputParameter, OutputParameter, Result, Ruckig

from skillcell.config import Cell, Robot
from skillcell.execution.collision import Collides, CollisionModel
from skillcell.execution.driver import Driver
from skillcell.execution.kinematics import ArmKinematics, Unreachable
from skillcell.state import CellState

VELOCITY_SHARE = 0.9   # waypoint velocities are kept within this share of the velocity limit
JUMP_SHARE = 2.0       # a clamped IK solution faster than this share of the velocity limit is a jump


@dataclass(frozen=True)
class CartesianReference:
    """Waypoints at times ``t`` (T,) s from now: poses (T, 7) in the world, finger gaps (T,) m."""

    t: np.ndarray
    poses: np.ndarray
    gripper: np.ndarray

    def __post_init__(self) -> None:
        n = len(self.t)
        assert self.poses.shape == (n, 7) and self.gripper.shape == (n,), "inconsistent reference shapes"
        assert n >= 1 and np.all(np.diff(self.t) > 0) and self.t[0] >= 0, "times must increase from >= 0"


@dataclass(frozen=True)
class JointReference:
    """Joint waypoints (T, 7) rad and finger gaps (T,) m at times ``t`` (T,) s."""

    t: np.ndarray
    joints: np.ndarray
    gripper: np.ndarray
    ik_seconds: float = 0.0     # wall time spent in IK


@dataclass
class Execution:
    """What one execution did."""

    cycles: int = 0
    ruckig_seconds: list[float] = field(default_factory=list)   # wall time of each Ruckig update
    states: list[CellState] = field(default_factory=list)       # observed at each waypoint
    peak_velocity: np.ndarray | None = None      # (8,) max |velocity| commanded: joints, gripper
    peak_acceleration: np.ndarray | None = None
    peak_jerk: np.ndarray | None = None


class MotionPath:
    """IK, smoothing and execution of references for ``robot`` on ``driver``; with
    ``collision``, joint paths that would hit a fixture are refused (objects are not tested: the
    fingers are meant to touch them)."""

    def __init__(self, robot: Robot, driver: Driver, kinematics: ArmKinematics | None = None,
                 collision: CollisionModel | None = None) -> None:
        self.robot, self.driver, self.collision = robot, driver, collision
        self.kinematics = kinematics or ArmKinematics(robot)
        lim, grip = robot.limits, robot.gripper_limits
        self.max_velocity = np.r_[lim.velocity, grip.velocity]
        self.max_acceleration = np.r_[lim.acceleration, grip.acceleration]
        self.max_jerk = np.r_[lim.jerk, grip.jerk]

    @classmethod
    def for_cell(cls, cell: Cell, driver: Driver) -> MotionPath:
        """The motion path of ``cell``'s arm on ``driver``, testing for collisions with the cell's
        fixtures if its config asks for it (``robot.collision_check``)."""
        collision = CollisionModel(cell) if cell.robot.collision_check else None
        return cls(cell.robot, driver, collision=collision)

    def solve(self, reference: CartesianReference, start: np.ndarray, *,
              clamp: bool = False) -> JointReference:
        """Joint waypoints for ``reference`` from joint angles ``start``; raises :class:`Unreachable`.
        With ``clamp`` (:meth:`ArmKinematics.ik`) a waypoint the arm reaches only by a jump, some
        joint faster than ``JUMP_SHARE`` of its velocity limit since the waypoint before, is
        unreachable too: the IK switched the arm's configuration instead of following the path.
        With a collision model, a path from ``start`` through the waypoints that would hit a
        fixture raises :class:`~skillcell.execution.collision.Collides` (an ``Unreachable``)."""
        t0 = time.perf_counter()
        joints = np.empty((len(reference.t), 7))
        q, t = start, 0.0
        for i, pose in enumerate(reference.poses):
            try:
                solution = self.kinematics.ik(pose, q, clamp=clamp)
            except Unreachable as e:
                raise Unreachable(e.pose, e.position_error, e.rotation_error, index=i) from None
            if clamp:
                speed = np.abs(solution.joints - q) / (reference.t[i] - t) / self.max_velocity[:7]
                if np.any(speed > JUMP_SHARE):
                    raise Unreachable(pose, solution.position_error, solution.rotation_error, index=i,
                                      jump=float(speed.max()))
            q, t = solution.joints, reference.t[i]
            joints[i] = q
        if self.collision is not None:
            hit = self.collision.first_hit(np.r_[[start], joints],
                                           np.r_[reference.gripper[0], reference.gripper])
            if hit is not None:
                i = max(hit[0] - 1, 0)
                raise Collides(hit[1], reference.poses[i], i)
        return JointReference(reference.t, joints, reference.gripper, time.perf_counter() - t0)

    def execute(self, reference: JointReference, *, on_cycle: Callable[[], None] | None = None) -> Execution:
        """Drive the arm through ``reference`` from its current state, jerk-limited; ``on_cycle()``
        is called after every control cycle. The fingers go on from the gap last commanded, not the
        measured one, which an object between them holds open."""
        dt = self.driver.control_period
        state = self.driver.state()
        now = np.r_[state.joints, state.gripper_command]
        targets = np.c_[reference.joints, reference.gripper]                      # (T, 8)
        times = np.r_[0.0, reference.t]
        velocities = _waypoint_velocities(times, np.r_[[now], targets])[1:]
        bound = VELOCITY_SHARE * self.max_velocity
        velocities = np.clip(velocities, -bound, bound)
        otg = Ruckig(8, dt)
        inp, out = InputParameter(8), OutputParameter(8)
        inp.current_position = now.tolist()
        inp.current_velocity = [0.0] * 8
        inp.current_acceleration = [0.0] * 8
        inp.max_velocity = self.max_velocity.tolist()
        inp.max_acceleration = self.max_acceleration.tolist()
        inp.max_jerk = self.max_jerk.tolist()
        run = Execution()
        peak_v, peak_a, peak_j = np.zeros(8), np.zeros(8), np.zeros(8)
        for i, (target, velocity) in enumerate(zip(targets, velocities, strict=True)):
            inp.target_position = target.tolist()
            inp.target_velocity = velocity.tolist()
            inp.target_acceleration = [0.0] * 8
            inp.minimum_duration = float(times[i + 1] - times[i])
            result = Result.Working
            while result == Result.Working:
                t0 = time.perf_counter()
                result = otg.update(inp, out)
                run.ruckig_seconds.append(time.perf_counter() - t0)
                if result not in (Result.Working, Result.Finished):
                    raise RuntimeError(f"Ruckig failed ({result}) on segment {i}")
                q = np.asarray(out.new_position)
                peak_v = np.maximum(peak_v, np.abs(out.new_velocity))
                peak_a = np.maximum(peak_a, np.abs(out.new_acceleration))
                peak_j = np.maximum(peak_j, np.abs(out.new_jerk))
                self.driver.command(q[:7], float(q[7]))
                self.driver.step(1)
                run.cycles += 1
                if on_cycle is not None:
                    on_cycle()
                out.pass_to_input(inp)
            run.states.append(self.driver.state())
        run.peak_velocity, run.peak_acceleration, run.peak_jerk = peak_v, peak_a, peak_j
        return run

    def run(self, reference: CartesianReference, **kw) -> Execution:
        """Solve ``reference`` from the arm's current joints, then execute it."""
        return self.execute(self.solve(reference, self.driver.state().joints), **kw)


def _waypoint_velocities(t: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Velocities (T, n) at waypoints x (T, n): central differences, zero at both ends."""
    v = np.zeros_like(x)
    if len(t) > 2:
        v[1:-1] = (x[2:] - x[:-2]) / (t[2:] - t[:-2])[:, None]
    return v
