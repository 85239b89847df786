"""The driver's safety layer: whatever joint references it is sent, the arm's commanded
position, velocity, acceleration and jerk stay within the robot's limits.

A reference that keeps every limit (as a jerk-limited trajectory within them does) passes
unchanged. Any other is limited: the command then moves, jerk-limited by Ruckig from the last
commanded position, velocity and acceleration, towards the reference clamped into the position
limits, so that a step, a reference past a limit or one too fast becomes a motion within them. A
reference that is not finite is refused: the arm brakes to a stop where it is.
The velocity and acceleration a reference is judged by are its backward differences from the
commands before it, one control period apart.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from ruckig import (
    ControlInterface,
    InputParameter,
    OutputParameter,
    Result,
    Ruckig,
    RuckigError,
    Synchronization,
)

from skillcell.config import Robot
from skillcell.execution.kinematics import ArmKinematics

TOLERANCE = 1e-6         # relative slack on the rate limits (the rounding of a compliant stream)
POSITION_MARGIN = 0.005  # rad between a limited target and the position limit
INSIDE = 1 - 1e-3        # share of a rate limit to start from where Ruckig fails at it


@dataclass(frozen=True)
class JointLimits:
    """Position bounds ``lower``, ``upper`` (n,) and rate bounds (n,) per second^k of n axes
    (rad for joints, m for a finger gap)."""

    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray

    def braking_distance(self, velocity: np.ndarray, acceleration: np.ndarray) -> np.ndarray:
        """(n,) the distance each axis moving at ``velocity`` needs to stop, jerk-limited (an upper bound: an
        acceleration along the motion counts as the speed it adds while it is taken off)."""
        speed = np.abs(velocity)
        along = np.where(velocity * acceleration > 0, np.abs(acceleration), 0.0)
        speed = speed + along**2 / (2 * self.jerk)
        a, j = self.acceleration, self.jerk
        short = speed * np.sqrt(speed / j)                         # never reaches full deceleration
        full = speed**2 / (2 * a) + speed * a / (2 * j)
        return np.where(speed < a**2 / j, short, full)


def robot_limits(robot: Robot) -> JointLimits:
    """The limits of ``robot``'s 7 arm joints (the URDF's positions, the config's rates) and of
    its finger gap (0 to ``gripper_max`` m), as 8 axes."""
    arm = ArmKinematics(robot, margin=0.0)
    lim, grip = robot.limits, robot.gripper_limits
    return JointLimits(np.r_[arm.lower, 0.0], np.r_[arm.upper, robot.gripper_max],
                       np.r_[lim.velocity, grip.velocity], np.r_[lim.acceleration, grip.acceleration],
                       np.r_[lim.jerk, grip.jerk])


@dataclass(frozen=True)
class Limited:
    """What the layer made of one reference: the command (n,), and why it differs from the
    reference (``None``: it passed unchanged)."""

    command: np.ndarray
    reason: str | None


class SafetyLayer:
    """Limits a stream of references for the axes of ``limits``, one per control period ``dt`` s,
    starting at rest at ``position`` (n,). Each axis is judged on its own: an axis that keeps its
    limits passes unchanged while another is limited."""

    def __init__(self, limits: JointLimits, dt: float, position: np.ndarray) -> None:
        self.limits, self.dt, self.n = limits, dt, len(limits.lower)
        self._otg = Ruckig(self.n, dt)
        self._inp, self._out = InputParameter(self.n), OutputParameter(self.n)
        self._inp.max_velocity = limits.velocity.tolist()
        self._inp.max_acceleration = limits.acceleration.tolist()
        self._inp.max_jerk = limits.jerk.tolist()
        self._inp.synchronization = Synchronization.No   # every axis brakes as fast as it can
        self._brake_otg = Ruckig(self.n, dt)   # to rest, where no profile reaches the target
        self._brake, self._brake_out = InputParameter(self.n), OutputParameter(self.n)
        self._brake.control_interface = ControlInterface.Velocity
        self._brake.max_acceleration = limits.acceleration.tolist()
        self._brake.max_jerk = limits.jerk.tolist()
        self._brake.synchronization = Synchronization.No
        slack = 1 + TOLERANCE
        self._bounds = (limits.velocity * slack, limits.acceleration * slack, limits.jerk * slack)
        self._stopping = limits.braking_distance(self._bounds[0], self._bounds[1])   # the longest
        self.reset(position)

    def reset(self, position: np.ndarray) -> None:
        """At rest at ``position`` (n,) (clamped into the position limits)."""
        self.position = np.clip(np.asarray(position, float), self.limits.lower, self.limits.upper)
        self.velocity = np.zeros(self.n)        # backward differences of the commands
        self.acceleration = np.zeros(self.n)
        self._motion = (np.zeros(self.n), np.zeros(self.n))   # Ruckig's velocity, acceleration
        self._previous: np.ndarray | None = None   # the reference before, for its velocity

    def hold(self) -> np.ndarray:
        """The command of a cycle braking to a stop (n,)."""
        self._previous = None
        everything = np.ones(self.n, bool)
        return self._limited(self.position, np.zeros(self.n), everything)

    def apply(self, reference: np.ndarray, fresh: bool = True) -> Limited:
        """The command for this cycle given ``reference`` (n,); ``fresh``: the reference arrived
        since the last cycle (a stale one is a target to stop at)."""
        r = np.asarray(reference, float)
        if r.shape != (self.n,) or not np.all(np.isfinite(r)):
            return Limited(self.hold(), f"not {self.n} finite numbers")
        breach, reason = self._breach(r)
        if reason is None:
            v = (r - self.position) / self.dt
            a = (v - self.velocity) / self.dt
            self.position, self.velocity, self.acceleration = r, v, a
            self._motion = (v + a * self.dt / 2, a)   # at the sample, as _commanded has it
            self._previous = r
            return Limited(r, None)
        lim = self.limits
        target = np.clip(r, lim.lower + POSITION_MARGIN, lim.upper - POSITION_MARGIN)
        velocity = np.zeros(self.n)
        if fresh and self._previous is not None:
            velocity = np.clip((r - self._previous) / self.dt, -lim.velocity, lim.velocity)
            reach = np.where(velocity > 0, lim.upper - target, target - lim.lower)
            keep = (target == r) & (lim.braking_distance(velocity, np.zeros(self.n)) < reach)
            velocity = np.where(keep, velocity, 0.0)
        self._previous = r if fresh else self._previous
        return Limited(self._limited(target, velocity, breach, r), reason)

    def _breach(self, r: np.ndarray) -> tuple[np.ndarray, str | None]:
        """(n,) the axes whose reference ``r`` breaks a limit from the last command, and the
        first limit broken (``None``: none)."""
        lim, rate = self.limits, 1 / self.dt
        v = (r - self.position) * rate
        a = (v - self.velocity) * rate
        checks = [("past a position limit", (r < lim.lower) | (r > lim.upper)),
                  ("faster than the velocity limit", np.abs(v) > self._bounds[0]),
                  ("beyond the acceleration limit", np.abs(a) > self._bounds[1]),
                  ("beyond the jerk limit", np.abs(a - self.acceleration) * rate > self._bounds[2])]
        reach = np.where(v > 0, lim.upper - r, r - lim.lower)
        near = reach < self._stopping   # only there can an axis be too fast to stop in time
        if near.any():
            checks.append(("too fast to stop before a position limit",
                           near & (lim.braking_distance(v, a) > reach)))
        breach = np.logical_or.reduce([axes for _, axes in checks])
        if not breach.any():
            return breach, None
        return breach, next(text for text, axes in checks if axes.any())

    def _commanded(self, q: np.ndarray, axes: np.ndarray,
                   motion: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        """``q`` (n,) is commanded on ``axes``: their differences follow it, and so does the motion
        Ruckig goes on from (``motion``, or the one the differences give)."""
        v = (q - self.position) / self.dt
        a = (v - self.velocity) / self.dt
        if motion is None:   # at the sample: half a period on from the backward difference
            motion = (v + a * self.dt / 2, a)
        self.position = np.where(axes, q, self.position)
        self.velocity = np.where(axes, v, self.velocity)
        self.acceleration = np.where(axes, a, self.acceleration)
        self._motion = (np.where(axes, motion[0], self._motion[0]),
                        np.where(axes, motion[1], self._motion[1]))

    def _braked(self) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray]]:
        """One jerk-limited step of braking to rest from the motion under way: the position (n,)
        and the motion (velocity, acceleration) it leaves; where even that has no profile, the
        position where it is, at rest."""
        lim, inp, out = self.limits, self._brake, self._brake_out
        inp.current_position = self.position.tolist()
        inp.current_velocity = np.clip(self._motion[0], -lim.velocity, lim.velocity).tolist()
        inp.current_acceleration = np.clip(self._motion[1], -lim.acceleration,
                                           lim.acceleration).tolist()
        inp.target_velocity = inp.target_acceleration = [0.0] * self.n
        try:
            result = self._brake_otg.update(inp, out)
        except RuckigError:
            result = Result.Error
        if result not in (Result.Working, Result.Finished):
            return self.position, (np.zeros(self.n), np.zeros(self.n))
        new = np.clip(np.asarray(out.new_position), lim.lower, lim.upper)
        return new, (np.asarray(out.new_velocity), np.asarray(out.new_acceleration))

    def _limited(self, target: np.ndarray, velocity: np.ndarray, axes: np.ndarray,
                 others: np.ndarray | None = None) -> np.ndarray:
        """The command (n,): ``axes`` one jerk-limited step towards ``target`` (n,) reached at
        ``velocity`` (n,), the other axes at ``others`` (n,) (``None``: where they are)."""
        lim, inp = self.limits, self._inp
        inp.current_position = self.position.tolist()
        inp.target_position = target.tolist()
        inp.target_acceleration = [0.0] * self.n
        result = Result.Error
        for share in (1.0, INSIDE):   # exactly at a limit Ruckig may find no profile
            v_max, a_max = share * lim.velocity, share * lim.acceleration
            inp.current_velocity = np.clip(self._motion[0], -v_max, v_max).tolist()
            inp.current_acceleration = np.clip(self._motion[1], -a_max, a_max).tolist()
            inp.target_velocity = np.clip(velocity, -v_max, v_max).tolist()
            try:
                result = self._otg.update(inp, self._out)
            except RuckigError:
                continue
            if result in (Result.Working, Result.Finished):
                break
        if result in (Result.Working, Result.Finished):
            new = np.clip(np.asarray(self._out.new_position), lim.lower, lim.upper)
            motion = (np.asarray(self._out.new_velocity), np.asarray(self._out.new_acceleration))
        else:                 # no profile to the target: brake to rest within the limits
            new, motion = self._braked()
        command = np.where(axes, new, self.position if others is None else others)
        self._commanded(command, axes, motion)
        if others is not None:
            self._commanded(command, ~axes)
        return command
