"""Forward and inverse kinematics of the arm with Pinocchio, in the world frame.

The URDF's arm joints (revolute) are kept and its finger joints locked, so the model has 7
degrees of freedom. Joint limits are the URDF's shrunk by ``margin`` (0.0698 rad gives the Franka
Panda's published soft limits).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from skillcell.config import Robot

JOINT_MARGIN = 0.0698     # rad kept clear of each URDF joint limit
POSITION_TOL = 1e-4       # m: IK converged
ROTATION_TOL = 1e-3       # rad
ACCEPT_POSITION = 2e-3    # m: an unconverged solution still within this is used
ACCEPT_ROTATION = 2e-2    # rad
DAMPING = 1e-2            # damped least squares, rad-equivalent
POSTURE_GAIN = 0.05       # pull towards the posture (home) in the null space, per iteration
PACE_WINDOW = 10          # iterations over which the IK's pace towards acceptance is measured


class Unreachable(Exception):
    """A pose the arm cannot reach within its joint limits (not sent to the arm)."""

    def __init__(self, pose: np.ndarray, position_error: float, rotation_error: float,
                 index: int | None = None, jump: float | None = None) -> None:
        self.pose, self.index, self.jump = pose, index, jump
        self.position_error, self.rotation_error = position_error, rotation_error
        at = "" if index is None else f" (waypoint {index})"
        why = (f"best solution is {position_error * 1e3:.1f} mm and {np.degrees(rotation_error):.1f} deg off"
               if jump is None else f"only by a jump of {jump:.1f} times a joint's velocity limit")
        super().__init__(f"pose {np.round(pose, 4).tolist()} is unreachable{at}: {why}")


@dataclass(frozen=True)
class IKResult:
    joints: np.ndarray        # (7,) rad
    position_error: float     # m
    rotation_error: float     # rad
    iterations: int


def pose_to_se3(pose: np.ndarray) -> pin.SE3:
    """``[x, y, z, qx, qy, qz, qw]`` -> SE3."""
    return pin.XYZQUATToSE3(np.asarray(pose, dtype=float))


def se3_to_pose(m: pin.SE3) -> np.ndarray:
    return pin.SE3ToXYZQUAT(m)


class ArmKinematics:
    """The arm of ``robot``: ``fk(joints)`` and warm-started damped-least-squares ``ik``."""

    def __init__(self, robot: Robot, margin: float = JOINT_MARGIN) -> None:
        full = pin.buildModelFromUrdf(str(robot.model))
        locked = [j for j in range(1, full.njoints)
                  if not full.joints[j].shortname().startswith("JointModelR")]   # fingers
        self.model = pin.buildReducedModel(full, locked, pin.neutral(full))
        assert self.model.nq == 7, f"expected 7 revolute arm joints, found {self.model.nq}"
        self.data = self.model.createData()
        self.ee = self.model.getFrameId(robot.ee_link)
        assert self.ee < len(self.model.frames), f"no link {robot.ee_link} in {robot.model}"
        self.world_from_base = pose_to_se3(robot.base)
        self.lower = self.model.lowerPositionLimit + margin
        self.upper = self.model.upperPositionLimit - margin
        self.posture = np.clip(robot.home, self.lower, self.upper)

    def fk(self, joints: np.ndarray) -> np.ndarray:
        """(7,) end-effector pose in the world for joint angles (7,) rad."""
        return se3_to_pose(self._fk(joints))

    def _fk(self, joints: np.ndarray) -> pin.SE3:
        pin.framesForwardKinematics(self.model, self.data, joints)
        return self.world_from_base * self.data.oMf[self.ee]

    def within_limits(self, joints: np.ndarray) -> bool:
        return self.room(joints) >= -1e-9

    def room(self, joints: np.ndarray) -> float:
        """Least distance (rad) of joint angles (..., 7) from a limit; negative past one."""
        return float(min(np.min(joints - self.lower), np.min(self.upper - joints)))

    def _step(self, q: np.ndarray, jac: np.ndarray, error: np.ndarray, eye: np.ndarray,
              clamp: bool, gain: float = POSTURE_GAIN) -> np.ndarray:
        """One damped-least-squares step from ``q`` towards ``error`` (6,) with the task Jacobian
        ``jac`` (6, 7), and the posture in its null space. A joint the step takes past its limit is
        clipped there; with ``clamp`` it is held at the limit instead while the others solve what
        is left, so the task is still met where the other joints can meet it (at a wrist limit
        the shoulder and elbow turn the hand), where clipping stalls short of the pose."""
        free = np.ones(7, dtype=bool)
        step, posture = np.zeros(7), np.zeros(7)
        while True:
            J, left = (jac, error) if free.all() else (jac[:, free], error - jac[:, ~free] @ step[~free])
            step[free] = J.T @ np.linalg.solve(J @ J.T + eye, left)
            if gain:
                posture[free] = _null(J, gain * (self.posture - q)[free])
            new = q + step + posture
            past = free & ((new < self.lower) | (new > self.upper))
            if not clamp or not past.any() or past.sum() == free.sum():
                return np.clip(new, self.lower, self.upper)
            step[past] = np.clip(new[past], self.lower[past], self.upper[past]) - q[past]
            posture[past] = 0.0
            free &= ~past

    def ik(self, pose: np.ndarray, start: np.ndarray, max_iter: int = 200, *,
           clamp: bool = False, posture: float = POSTURE_GAIN,
           tolerance: tuple[float, float] = (POSITION_TOL, ROTATION_TOL)) -> IKResult:
        """Joint angles reaching ``pose`` (world), started from ``start``; raises :class:`Unreachable`,
        as soon as the pace of its error cannot bring it within the acceptance by ``max_iter``.
        ``clamp``: joints at a limit are held there and the others solve the pose (see :meth:`_step`);
        it may reach poses that clipping does not, by reconfiguring the arm. ``posture``: the
        pull towards the posture per iteration (0: none, for small steps at the control rate);
        ``tolerance``: m and rad of a converged solution (a small one makes even a tiny step
        iterate, so that the joints follow it smoothly)."""
        goal = self.world_from_base.actInv(pose_to_se3(pose))   # target in the base frame
        q = np.clip(np.array(start, dtype=float), self.lower, self.upper)
        eye = np.eye(6) * DAMPING**2
        misses: list[float] = []   # per iteration, the error in multiples of the acceptance
        model, data = self.model, self.data
        for it in range(max_iter):
            pin.computeJointJacobians(model, data, q)   # and the placements: one pass for both
            pin.updateFramePlacement(model, data, self.ee)
            off = data.oMf[self.ee].actInv(goal)
            error = pin.log6(off).vector          # in the end-effector frame
            dp, dr = float(np.linalg.norm(error[:3])), float(np.linalg.norm(error[3:]))
            if dp < tolerance[0] and dr < tolerance[1]:
                return IKResult(q, dp, dr, it)
            misses.append(max(dp / ACCEPT_POSITION, dr / ACCEPT_ROTATION))
            if _hopeless(misses, max_iter):
                raise Unreachable(np.asarray(pose), dp, dr)
            jac = pin.getFrameJacobian(model, data, self.ee, pin.LOCAL)
            q = self._step(q, pin.Jlog6(off) @ jac, error, eye, clamp, posture)
        pin.framesForwardKinematics(self.model, self.data, q)   # the error of the joints returned
        error = pin.log6(self.data.oMf[self.ee].actInv(goal)).vector
        dp, dr = float(np.linalg.norm(error[:3])), float(np.linalg.norm(error[3:]))
        if dp < ACCEPT_POSITION and dr < ACCEPT_ROTATION:
            return IKResult(q, dp, dr, max_iter)
        raise Unreachable(np.asarray(pose), dp, dr)


def _null(jac: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``v`` projected into the null space of ``jac`` (exactly: the task never feels it)."""
    return (np.eye(jac.shape[1]) - np.linalg.pinv(jac) @ jac) @ v


def _hopeless(misses: list[float], max_iter: int) -> bool:
    """Whether an IK whose error, in multiples of the acceptance, was ``misses`` at each
    iteration so far cannot be accepted within ``max_iter``: still unacceptable after
    ``2 PACE_WINDOW`` iterations, and at its pace over the last ``PACE_WINDOW`` (geometric,
    never taken as rising) unacceptable at the last iteration too."""
    it, now = len(misses) - 1, misses[-1]
    if now <= 1.0 or it < 2 * PACE_WINDOW:
        return False
    pace = min(1.0, now / misses[it - PACE_WINDOW])
    return now * pace ** ((max_iter - it) / PACE_WINDOW) > 1.0
