"""The motion path every motion takes to the arm, demonstrated or learned.

Cartesian reference (end-effector pose and finger gap over time)
-> inverse kinematics for every waypoint, warm-started (all solved before anything moves, so an
   unreachable pose is reported, never sent), and, where the cell asks for it
   (``robot.collision_check``), the joint path tested against the cell's fixtures and the
   objects placed for it (a learned skill's: :func:`~skillcell.execution.collision.keep_clear`):
   one that would hit something is refused as unreachable too
-> Ruckig: a jerk-limited trajectory through the joint waypoints within the robot's limits,
   one segment per waypoint, at the driver's control rate
-> joint position commands to the driver, one per control cycle.

Teleoperation (:class:`Jog`) takes the same path one control cycle at a time: a twist moves a
target pose, IK gives its joints, Ruckig steps towards them within the same limits.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin
from ruckig import ControlInterface, InputParameter, OutputParameter, Result, Ruckig

from skillcell.config import Cell, Robot, TeleopConfig
from skillcell.execution.collision import Collides, CollisionModel
from skillcell.execution.driver import Driver
from skillcell.execution.kinematics import ArmKinematics, Unreachable, pose_to_se3, se3_to_pose
from skillcell.execution.safety import POSITION_MARGIN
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
    reference_s: float = 0.0    # duration of the joint reference executed
    ruckig_seconds: list[float] = field(default_factory=list)   # wall time of each Ruckig update
    states: list[CellState] = field(default_factory=list)       # observed at each waypoint
    peak_velocity: np.ndarray | None = None      # (8,) max |velocity| commanded: joints, gripper
    peak_acceleration: np.ndarray | None = None
    peak_jerk: np.ndarray | None = None


class MotionPath:
    """IK, smoothing and execution of references for ``robot`` on ``driver``; with
    ``collision``, joint paths that would hit a fixture or an object placed in it are refused."""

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
        fixtures and objects if its config asks for it (``robot.collision_check``)."""
        collision = CollisionModel(cell) if cell.robot.collision_check else None
        return cls(cell.robot, driver, collision=collision)

    def solve(self, reference: CartesianReference, start: np.ndarray, *,
              clamp: bool = False) -> JointReference:
        """Joint waypoints for ``reference`` from joint angles ``start``; raises :class:`Unreachable`.
        With ``clamp`` (:meth:`ArmKinematics.ik`) a waypoint the arm reaches only by a jump, some
        joint faster than ``JUMP_SHARE`` of its velocity limit since the waypoint before, is
        unreachable too: the IK switched the arm's configuration instead of following the path.
        With a collision model, a path from ``start`` through the waypoints that would hit a
        fixture or a placed object raises :class:`~skillcell.execution.collision.Collides` (an
        ``Unreachable``)."""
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
        run = Execution(reference_s=float(reference.t[-1]))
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


FRAMES = ("world", "base", "ee")   # what a teleoperated twist may be expressed in
JOG_ACCELERATION = (1.0, 4.0)      # m/s^2, rad/s^2: how fast a jog's target takes up a twist
JOG_JERK = (10.0, 40.0)            # m/s^3, rad/s^3: and how smoothly
JOG_BRAKING = (3.0, 12.0, 100.0, 400.0)   # the same coming to rest: m/s^2, rad/s^2, m/s^3, rad/s^3
JOG_IK_ITERATIONS = 1              # per control cycle: a step is small, what is left carries on
JOG_IK_TOLERANCE = (1e-7, 1e-6)    # m, rad: every step moves the joints, however small


@dataclass(frozen=True)
class JogStep:
    """One control cycle of a :class:`Jog`: the reference (8,) (joints rad, finger gap m), why
    the twist or gap asked for was clamped or refused (``None``: taken as given; the kind of
    limit and the words), and whether the target is at rest."""

    reference: np.ndarray
    limited: tuple[str, str] | None
    at_rest: bool


class Jog:
    """Cartesian velocity control of ``path``'s arm, one control period ``dt`` s a step, from
    ``position`` (8,) at rest (joints, finger gap).

    Each step a twist moves the target pose (the end effector's, world frame), scaled down to
    ``teleop``'s speeds, taken up within ``JOG_ACCELERATION`` and ``JOG_JERK`` (Ruckig's
    velocity interface; coming to rest within ``JOG_BRAKING``) and kept in its workspace; IK
    warm-started from the target before gives its joints, within the joint limits, and a step
    the IK cannot follow (out of reach, past a joint limit, a joint faster than its velocity
    limit, a fixture hit where the cell checks collisions) is refused: the target stops there.
    The finger gap follows its target jerk-limited (Ruckig), kept ``POSITION_MARGIN`` inside
    its limits (closing to 0 closes the fingers as far). The reference is for a
    :class:`~skillcell.execution.safety.SafetyLayer`, which passes it unchanged where it keeps
    the joints' limits (a smooth target's joints do) and moves towards it within them where not
    (a refusal's stop)."""

    def __init__(self, path: MotionPath, teleop: TeleopConfig, dt: float,
                 position: np.ndarray) -> None:
        self.path, self.teleop, self.dt = path, teleop, dt
        self.joints = np.asarray(position[:7], float)           # (7,) the target's joints
        self.pose = path.kinematics.fk(self.joints)             # (7,) the target pose
        self.gripper = float(position[7])                       # m, the gap asked for
        self.twist = np.zeros(6)                                # (6,) the target's, world frame
        self._arm = self.joints                      # (7,) the last reference, and its backward
        self._velocity, self._acceleration = np.zeros(7), np.zeros(7)   # differences
        self._brake: tuple[Ruckig, InputParameter, OutputParameter] | None = None
        self._base = pose_to_se3(path.robot.base).rotation
        self._ramp = _ruckig(6, dt, np.zeros(6), ControlInterface.Velocity,
                             np.repeat(JOG_ACCELERATION, 3), np.repeat(JOG_JERK, 3))
        self._ramp_in = self._ramp[1]
        grip = path.robot.gripper_limits
        self._fingers = _ruckig(1, dt, position[7:], ControlInterface.Position,
                                [grip.acceleration], [grip.jerk], [grip.velocity])

    def world_twist(self, linear: np.ndarray, angular: np.ndarray, frame: str) -> np.ndarray:
        """(6,) the twist ``linear`` m/s, ``angular`` rad/s given in ``frame`` (``FRAMES``: the
        end effector's is the target's), in the world frame."""
        turn = {"world": np.eye(3), "base": self._base,
                "ee": pose_to_se3(self.pose).rotation}[frame]
        return np.r_[turn @ linear, turn @ angular]

    def step(self, twist: np.ndarray | None, gripper: float) -> JogStep:
        """The reference for this cycle, the target moving by ``twist`` (6,) (world: m/s, rad/s;
        ``None``: coming to rest) and the fingers towards gap ``gripper`` m."""
        limited = None
        if self._brake is None:
            wanted = np.zeros(6) if twist is None else np.asarray(twist, float).copy()
            limited = self._scale(wanted) or self._slow_at_walls(wanted)
            self._take_up(wanted, braking=twist is None)
            if np.any(self.twist != 0):
                limited = self._move() or limited
        arm = self.joints if self._brake is None else self._braked()
        top = self.path.robot.gripper_max
        if not 0.0 <= gripper <= top:
            limited = limited or ("gripper", f"finger gap {gripper:g} m clamped to [0, {top:g}] m")
        gap = float(np.clip(gripper, POSITION_MARGIN, top - POSITION_MARGIN))
        self.gripper = gap
        _step(*self._fingers, target_position=[gap])
        velocity = (arm - self._arm) / self.dt
        self._acceleration = (velocity - self._velocity) / self.dt
        self._velocity, self._arm = velocity, arm
        return JogStep(np.r_[arm, self._fingers[1].current_position], limited,
                       self._brake is None and not np.any(self.twist != 0))

    def _braked(self) -> np.ndarray:
        """(7,) the joints of one cycle of braking to the target after it stopped at once."""
        if _step(*self._brake, target_position=self.joints.tolist()):
            self._brake = None
            return self.joints
        return np.asarray(self._brake[1].current_position)

    def _scale(self, twist: np.ndarray) -> tuple[str, str] | None:
        """Scale ``twist`` (6,) down to the teleop speeds in place; the limit met, or ``None``."""
        limited = None
        for part, (name, top) in enumerate((("linear", self.teleop.max_linear),
                                            ("angular", self.teleop.max_angular))):
            v = twist[3 * part:3 * part + 3]
            speed = float(np.linalg.norm(v))
            if speed > top * (1 + 1e-9):
                v *= top / speed
                unit = "m/s" if part == 0 else "rad/s"
                limited = limited or (f"{name} speed", f"{name} speed {speed:.3g} {unit} "
                                      f"scaled down to {top:g} {unit}")
        return limited

    def _slow_at_walls(self, twist: np.ndarray) -> tuple[str, str] | None:
        """Slow ``twist`` (6,) down in place towards a workspace wall near the target, so that
        it comes to rest there (at half ``JOG_ACCELERATION``): the limit met, or ``None``."""
        box, at = self.teleop.workspace, self.pose[:3]
        room = np.where(twist[:3] > 0, box[:, 1] - at, at - box[:, 0])
        top = np.sqrt(JOG_ACCELERATION[0] * np.maximum(room, 0.0))
        slowed = np.clip(twist[:3], -top, top)
        if np.all(slowed == twist[:3]):
            return None
        twist[:3] = slowed
        return "workspace", f"end effector kept in the workspace {box.tolist()} m"

    def _take_up(self, twist: np.ndarray, braking: bool) -> None:
        """The target's twist one step towards ``twist`` (6,), jerk-limited (harder
        ``braking``)."""
        inp = self._ramp_in
        a, j = (JOG_BRAKING[:2], JOG_BRAKING[2:]) if braking else (JOG_ACCELERATION, JOG_JERK)
        inp.max_acceleration, inp.max_jerk = np.repeat(a, 3).tolist(), np.repeat(j, 3).tolist()
        inp.current_acceleration = np.clip(inp.current_acceleration, -np.repeat(a, 3),
                                           np.repeat(a, 3)).tolist()
        _step(*self._ramp, target_velocity=twist.tolist())
        self.twist = np.asarray(self._ramp_in.current_velocity)

    def _stop(self, axes: np.ndarray) -> None:
        """The target's twist on ``axes`` (6,) bool stops at once; the arm brakes to it within
        the joints' limits (Ruckig, from the motion of the references before)."""
        self.twist = np.where(axes, 0.0, self.twist)
        inp = self._ramp_in
        inp.current_velocity = self.twist.tolist()
        inp.current_acceleration = np.where(axes, 0.0, inp.current_acceleration).tolist()
        v_max, a_max = self.path.max_velocity[:7], self.path.max_acceleration[:7]
        self._brake = _ruckig(7, self.dt, self._arm, ControlInterface.Position, a_max,
                              self.path.max_jerk[:7], v_max)
        inp = self._brake[1]   # the motion at the sample, as the safety layer judges it
        inp.current_velocity = np.clip(self._velocity + self._acceleration * self.dt / 2,
                                       -v_max, v_max).tolist()
        inp.current_acceleration = np.clip(self._acceleration, -a_max, a_max).tolist()

    def _move(self) -> tuple[str, str] | None:
        """Move the target by its twist for one period; the limit met, or ``None``."""
        box, twist = self.teleop.workspace, self.twist
        moved = self.pose[:3] + twist[:3] * self.dt
        position = np.clip(moved, box[:, 0], box[:, 1])
        limited = None
        if np.any(position != moved):
            limited = ("workspace", f"end effector kept in the workspace {box.tolist()} m")
            self._stop(np.r_[position != moved, np.zeros(3, bool)])
        turned = pin.exp3(self.twist[3:] * self.dt) @ pose_to_se3(self.pose).rotation
        pose = se3_to_pose(pin.SE3(turned, position))
        pose[3:] /= np.linalg.norm(pose[3:])   # fed back every cycle: rounding would grow
        refused = self._follow(pose)
        if refused is not None:
            self._stop(np.ones(6, bool))
        return refused or limited

    def _follow(self, pose: np.ndarray) -> tuple[str, str] | None:
        """Take ``pose`` (7,) as the target if the arm can follow it there in one period; else
        leave the target and say why not (kind, words)."""
        try:
            joints = self.path.kinematics.ik(pose, self.joints, JOG_IK_ITERATIONS, posture=0.0,
                                             tolerance=JOG_IK_TOLERANCE).joints
        except Unreachable as e:
            return "joint limits", f"refused: {e} (out of reach or past a joint limit)"
        why = self._too_fast(joints)
        if why is not None:
            return "joint limits", f"refused: {why}"
        collision = self.path.collision
        hit = None if collision is None else collision.hit(joints, self.gripper)
        if hit is not None:
            return "collision", f"refused: {hit}"
        self.joints, self.pose = joints, pose
        return None


    def _too_fast(self, joints: np.ndarray) -> str | None:
        """Why the arm cannot go on to ``joints`` (7,) from the last reference within the joints'
        velocity and acceleration limits and still stop before a joint limit; or ``None``."""
        kin, v_max, a_max = self.path.kinematics, self.path.max_velocity[:7], \
            self.path.max_acceleration[:7]
        v = (joints - self._arm) / self.dt
        a = (v - self._velocity) / self.dt
        k = int(np.argmax(np.abs(v) / v_max))
        if abs(v[k]) > v_max[k]:
            return (f"joint {k + 1} would move at {abs(v[k]) / v_max[k]:.1f} times its "
                    "velocity limit")
        k = int(np.argmax(np.abs(a) / a_max))
        if abs(a[k]) > a_max[k]:
            return f"joint {k + 1} would stop or turn at once (at a joint limit, or the IK jumped)"
        room = np.where(v > 0, kin.upper - joints, joints - kin.lower)
        stopping = v**2 / (2 * a_max) + np.abs(v) * a_max / (2 * self.path.max_jerk[:7])
        k = int(np.argmax(stopping - room))
        if stopping[k] > room[k]:
            return f"joint {k + 1} would come too near its limit to stop before it"
        return None


def _ruckig(n: int, dt: float, start, interface, acceleration, jerk, velocity=None
            ) -> tuple[Ruckig, InputParameter, OutputParameter]:
    """A Ruckig of ``n`` axes at rest at ``start`` (n,) with these limits, its input and output
    (which holds the trajectory under way)."""
    inp = InputParameter(n)
    inp.control_interface = interface
    inp.current_position = list(start)
    inp.current_velocity = inp.current_acceleration = [0.0] * n
    inp.max_acceleration, inp.max_jerk = list(acceleration), list(jerk)
    if velocity is not None:
        inp.max_velocity = list(velocity)
    return Ruckig(n, dt), inp, OutputParameter(n)


def _step(otg: Ruckig, inp: InputParameter, out: OutputParameter, **target: list[float]) -> bool:
    """One Ruckig step towards ``target`` (``target_position`` or ``target_velocity``): the
    current state in ``inp`` moves on, exactly to the target once there (then True)."""
    for name, value in target.items():
        setattr(inp, name, value)
    result = otg.update(inp, out)
    if result == Result.Working:
        out.pass_to_input(inp)
        return False
    if result == Result.Finished:
        rest = [0.0] * inp.degrees_of_freedom
        if "target_position" in target:
            inp.current_position, inp.current_velocity = target["target_position"], rest
        else:
            inp.current_velocity = target["target_velocity"]
        inp.current_acceleration = rest
        return True
    raise RuntimeError(f"Ruckig failed ({result}) on a jog")


def _waypoint_velocities(t: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Velocities (T, n) at waypoints x (T, n): central differences, zero at both ends."""
    v = np.zeros_like(x)
    if len(t) > 2:
        v[1:-1] = (x[2:] - x[:-2]) / (t[2:] - t[:-2])[:, None]
    return v
