"""The scripted teleoperator: the stand-in for the paper's 6D mouse (Sec. VI-A).

It reads a skill's ``demo`` script from the cell config (keyframes relative to what it observes:
grasps on objects, lifts, carries to free targets), adds a human's variation (step durations,
a small bow on longer moves), and drives the arm through the motion path in the physics. What it
records is only the observed state at 10 Hz; its script never reaches learning.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from scipy.spatial.transform import Rotation, Slerp

from skillcell.config import Cell, Skill
from skillcell.demonstrations import Demonstration, Recorder, Take
from skillcell.errors import SkillcellError
from skillcell.execution.driver import Driver
from skillcell.execution.kinematics import Unreachable, pose_to_se3, se3_to_pose
from skillcell.execution.motion import CartesianReference, MotionPath
from skillcell.placement import (
    in_region,
    region_to_world,
    rest_pose,
    sample_placements,
    stance_of,
    surface_below,
    wrap,
)
from skillcell.skills.parameters import draw_free, task_frames
from skillcell.state import CellState

RATE_HZ = 10.0            # waypoints and recorded samples per second
SETTLE_S = 0.3            # s of physics after a demonstration before it is judged
START_SETTLE_S = 0.3      # s of physics after placing the objects
DURATION_SPREAD = 0.15    # step durations vary by up to this share
BOW_SHARE = 0.03          # a move bows sideways by up to this share of its length ...
BOW_MAX = 0.01            # ... and at most this much, m
POSITION_TOL = 0.015      # m, outcome checks (the benchmark's tolerances)
YAW_TOL = math.radians(10)
HELD_DISTANCE = 0.10      # m: a grasped object this close to the hand counts as held
UNDISTURBED = 0.015       # m an object not involved may move


class DemonstrationFailed(Exception):
    """A demonstration that failed physically; it is discarded and counted by ``reason``."""

    def __init__(self, reason: str, detail: str = "") -> None:
        self.reason = reason
        super().__init__(f"{reason}: {detail}" if detail else reason)


@dataclass
class _Run:
    """One skill being performed: the free targets and, if recorded, its recorder (10 Hz)."""

    skill: Skill
    recorder: Recorder | None
    start: CellState
    free: dict[str, np.ndarray]          # free parameter -> point (3,) or yaw (1,)

    def cycle(self, driver: Driver) -> None:
        if self.recorder is not None:
            self.recorder.cycle(driver.state)


@dataclass
class Trial:
    """A start prepared for a skill: its random stream, the state, free targets and frames."""

    skill: Skill
    rng: np.random.Generator
    start: CellState
    free: dict[str, np.ndarray]          # free parameter -> point (3,) or yaw (1,)
    frames: dict[str, np.ndarray]        # task-parameter frames, name -> (7,) pose


class Teleoperator:
    """Demonstrates the skills of ``cell`` on ``driver`` through ``motion``."""

    def __init__(self, cell: Cell, driver: Driver, motion: MotionPath) -> None:
        self.cell, self.driver, self.motion = cell, driver, motion
        self.home_pose = motion.kinematics.fk(cell.robot.home)
        every = 1 / (RATE_HZ * driver.control_period)
        if abs(every - round(every)) > 1e-9:
            raise SkillcellError(f"the control rate must be a multiple of the {RATE_HZ:g} Hz recording rate",
                                 path=cell.path, field="/driver/control_rate_hz",
                                 value=cell.driver.control_rate_hz)

    def demonstrate(self, skill_name: str, seed: int, index: int = 0) -> Demonstration:
        """One recorded demonstration of ``skill_name`` from a random start (``seed``); raises
        :class:`DemonstrationFailed` if it fails physically."""
        trial = self.setup(skill_name, seed, index)
        skill = trial.skill
        free = tuple(p.name for p in skill.free)
        take = Take(skill.name, skill.objects, trial.frames, free, seed)
        run = self._perform(skill, trial.rng, take, free=trial.free)
        return run.recorder.finish(index)

    def setup(self, skill_name: str, seed: int, index: int | None = None) -> Trial:
        """A random start for ``skill_name`` (``seed``) from the script's setup ``index`` (or one
        drawn): objects placed, the setup's prerequisite skills performed, free targets drawn. For
        running a learned skill from the same starts as its demonstrations, then :meth:`judge`
        the outcome."""
        skill = self.cell.skill(skill_name)
        assert skill.demo is not None, f"skill {skill_name} has no demonstration script"
        rng = np.random.default_rng(seed)
        if index is None:
            index = skill.setup_index(rng)
        setup = skill.setup(index)
        poses = sample_placements(rng, self.cell, setup.start)
        self.driver.reset(self.cell.robot.home, self.cell.robot.gripper_max, poses)
        self.driver.step(round(START_SETTLE_S / self.driver.control_period))
        settled = self.driver.state().objects
        for name, pose in poses.items():
            moved = float(np.linalg.norm(settled[name][:3] - pose[:3]))
            if moved > UNDISTURBED or stance_of(self.cell.objects[name], settled[name]).name is None:
                raise DemonstrationFailed("unstable start", f"{name} moved {moved * 100:.1f} cm when placed")
        for before in setup.after:
            try:
                self._perform(self.cell.skill(before), rng, None)
            except DemonstrationFailed as e:
                raise DemonstrationFailed(f"setup {before} failed", str(e)) from None
        state = self.driver.state()
        free = draw_free(self.cell, skill, rng, state)
        try:
            frames = task_frames(self.cell, skill, state, free)
        except SkillcellError as e:   # the prerequisite left the object tilted in the hand
            raise DemonstrationFailed("object tilted in the hand", str(e)) from None
        return Trial(skill, rng, state, free, frames)

    def judge(self, trial: Trial) -> None:
        """Let the cell settle and judge the outcome as a demonstration's; raises
        :class:`DemonstrationFailed`."""
        run = _Run(trial.skill, None, trial.start, trial.free)
        self.driver.step(round(SETTLE_S / self.driver.control_period))
        self._check(run)

    # -- performing a skill -------------------------------------------------------------------
    def _perform(self, skill: Skill, rng: np.random.Generator, take: Take | None,
                 free: dict[str, np.ndarray] | None = None) -> _Run:
        """Perform ``skill``, recorded as ``take`` if given."""
        state = self.driver.state()
        free = draw_free(self.cell, skill, rng, state) if free is None else free
        recorder = None
        if take is not None:
            recorder = Recorder(round(1 / (RATE_HZ * self.driver.control_period)), RATE_HZ)
            recorder.start(take, state)
        run = _Run(skill, recorder, state, free)
        gripper = state.gripper if not state.grasped else 0.0
        cursor = state.ee
        for step in skill.demo["steps"]:
            duration = step["duration"] * (1 + rng.uniform(-DURATION_SPREAD, DURATION_SPREAD))
            n = max(1, round(duration * RATE_HZ))
            command = step.get("gripper", gripper)
            target_gripper = {"open": self.cell.robot.gripper_max, "close": 0.0}.get(command, command)
            gaps = gripper + (target_gripper - gripper) * np.linspace(0, 1, n + 1)[1:]
            move = step.get("move")
            if move is None:
                poses = np.repeat(cursor[None], n, axis=0)
                self._execute(run, poses, gaps)
            elif "carry" in move:
                poses = self._carry(run, move["carry"], cursor, n, rng, gaps)
            else:
                poses = _path(cursor, self._target(move, cursor), n, rng)
                self._execute(run, poses, gaps)
            cursor, gripper = poses[-1], target_gripper
        for _ in range(round(SETTLE_S / self.driver.control_period)):
            self.driver.step(1)
            run.cycle(self.driver)
        self._check(run)
        return run

    def _check(self, run: _Run) -> None:
        judge_outcome(self.cell, run.skill, run.start, run.free, self.driver.state(),
                      self.home_pose)

    def _execute(self, run: _Run, poses: np.ndarray, gaps: np.ndarray) -> None:
        t = np.arange(1, len(poses) + 1) / RATE_HZ
        reference = CartesianReference(t, poses, gaps)
        try:
            joints = self.motion.solve(reference, self.driver.state().joints)
        except Unreachable as e:
            raise DemonstrationFailed("unreachable", str(e)) from None
        self.motion.execute(joints, on_cycle=lambda: run.cycle(self.driver))

    def _target(self, move: dict, cursor: np.ndarray) -> np.ndarray:
        """The end-effector pose a grasp, lift, retreat or home move ends at."""
        if "home" in move:
            return self.home_pose
        if "lift" in move:
            return np.r_[cursor[:3] + [0, 0, move["lift"]], cursor[3:]]
        if "retreat" in move:
            return np.r_[cursor[:3] - move["retreat"] * _approach(cursor), cursor[3:]]
        name, grasp = move["grasp"]
        obj = self.driver.state().objects[name]
        base = pose_to_se3(obj) * pose_to_se3(self.cell.objects[name].grasps[grasp])
        flip = pin.SE3(pin.utils.rotate("z", math.pi), np.zeros(3))   # the gripper is symmetric
        candidates = []
        for g in (se3_to_pose(base), se3_to_pose(base * flip)):
            g[:3] += np.asarray(move.get("offset", [0, 0, 0])) - move.get("back", 0.0) * _approach(g)
            candidates.append(g)
        return max(candidates, key=lambda g: self._comfort(g, cursor))

    def _comfort(self, pose: np.ndarray, cursor: np.ndarray) -> float:
        """How a person would rank a grasp: reachable, joints far from their limits, little turning."""
        kin = self.motion.kinematics
        try:
            q = kin.ik(pose, self.driver.state().joints).joints
        except Unreachable:
            return -math.inf
        margin = np.minimum(q - kin.lower, kin.upper - q) / (kin.upper - kin.lower)
        return float(margin.min()) - 0.01 * _angle(pose, cursor)

    def _carry(self, run: _Run, carry: dict, cursor: np.ndarray, n: int, rng: np.random.Generator,
               gaps: np.ndarray) -> np.ndarray:
        """Move the held object to its target pose; the hand keeps the grasp it observes."""
        state = self.driver.state()
        name = carry["object"]
        obj = self.cell.objects[name]
        held = state.objects[name]
        hand_in_obj = pose_to_se3(held).actInv(pose_to_se3(cursor))
        now = stance_of(obj, held)
        stance = now.name if carry.get("stance", "keep") == "keep" else carry["stance"]
        if stance is None:
            raise DemonstrationFailed("object tilted in the hand",
                                      f"{name} tilt {math.degrees(now.tilt):.0f} deg")
        yaw = now.yaw if carry.get("yaw", "keep") == "keep" else float(run.free[carry["yaw"]][0])
        if "onto" in carry:
            region = self.cell.regions[carry["onto"]]
            centre = np.array([sum(region.x) / 2, sum(region.y) / 2])
            point = region_to_world(self.cell, region, centre, state.objects)
        elif carry.get("position", "keep") != "keep":
            point = run.free[carry["position"]]
        else:
            point = np.r_[held[:2], surface_below(self.cell, held[:3], state.objects, exclude=name)]
        goal = rest_pose(obj, point, stance, yaw, carry.get("height", 0.0))
        turn = wrap(yaw - now.yaw)
        tries = [(goal, turn)]
        if abs(turn) > 1e-3:   # the long way round, should the short one be out of reach
            tries.append((goal, turn - math.copysign(2 * math.pi, turn)))
        for k in range(1, obj.symmetry):   # a symmetric object may go down turned about its own axis
            turned = Rotation.from_quat(goal[3:]) * Rotation.from_euler("z", 2 * math.pi * k / obj.symmetry)
            tries.append((np.r_[goal[:3], turned.as_quat()], 0.0))
        for k, (target, delta) in enumerate(tries):
            object_path = _object_path(held, target, delta, n)
            bow = _bow(held[:3], goal[:3], n, rng)
            poses = np.array([se3_to_pose(pose_to_se3(np.r_[p[:3] + b, p[3:]]) * hand_in_obj)
                              for p, b in zip(object_path, bow, strict=True)])
            try:
                self._execute(run, poses, gaps)
                return poses
            except DemonstrationFailed:
                if k == len(tries) - 1:
                    raise
        raise AssertionError("unreachable")


def judge_outcome(cell: Cell, skill: Skill, start: CellState, free: dict[str, np.ndarray],
                  state: CellState, home: np.ndarray) -> None:
    """Judge ``state``, where ``skill`` (started at ``start`` with ``free``) left the cell, as a
    demonstration's outcome (the script's ``expect``; nothing else disturbed; home if it goes
    there, ``home`` (7,) the hand's home pose); raises :class:`DemonstrationFailed`."""
    demo = skill.demo
    for name, pose in start.objects.items():
        moved = np.linalg.norm(state.objects[name][:3] - pose[:3])
        if name not in skill.objects and moved > UNDISTURBED:
            raise DemonstrationFailed("disturbed another object", f"{name} moved {moved * 100:.1f} cm")
    for name, expect in demo.get("expect", {}).items():
        obj, pose = cell.objects[name], state.objects[name]
        held = state.grasped and np.linalg.norm(state.ee[:3] - pose[:3]) < HELD_DISTANCE
        if "held" in expect and held != expect["held"]:
            raise DemonstrationFailed(f"{name} {'not ' if expect['held'] else ''}held")
        st = stance_of(obj, pose)
        if "stance" in expect and st.name != expect["stance"]:
            raise DemonstrationFailed(f"{name} not {expect['stance']}", f"stance {st.name}, tilt "
                                      f"{math.degrees(st.tilt):.0f} deg")
        if "position" in expect:
            miss = float(np.linalg.norm(pose[:2] - free[expect["position"]][:2]))
            if miss > POSITION_TOL:
                raise DemonstrationFailed(f"{name} missed its position", f"{miss * 100:.1f} cm off")
        if "yaw" in expect:
            miss = abs(wrap(st.yaw - float(free[expect["yaw"]][0])))
            if miss > YAW_TOL:
                raise DemonstrationFailed(f"{name} missed its yaw", f"{math.degrees(miss):.0f} deg off")
        if "region" in expect and not in_region(cell, cell.regions[expect["region"]],
                                                 pose, state.objects, margin=POSITION_TOL):
            raise DemonstrationFailed(f"{name} outside region {expect['region']}")
    if any("home" in s.get("move", {}) for s in demo["steps"]):
        miss = float(np.linalg.norm(state.ee[:3] - home[:3]))
        if miss > POSITION_TOL:
            raise DemonstrationFailed("arm not home", f"{miss * 100:.1f} cm off")


def _approach(pose: np.ndarray) -> np.ndarray:
    """(3,) the approach axis (z) of an end-effector pose, world frame."""
    return Rotation.from_quat(pose[3:]).apply([0.0, 0.0, 1.0])


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    return float((Rotation.from_quat(a[3:]).inv() * Rotation.from_quat(b[3:])).magnitude())


def _minimum_jerk(n: int) -> np.ndarray:
    s = np.linspace(0, 1, n + 1)[1:]
    return 10 * s**3 - 15 * s**4 + 6 * s**5


def _bow(p0: np.ndarray, p1: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 3) a human's sideways bow on a move from p0 to p1, zero at both ends."""
    size = min(BOW_SHARE * float(np.linalg.norm(p1 - p0)), BOW_MAX)
    return np.sin(np.pi * np.linspace(0, 1, n + 1)[1:])[:, None] * rng.normal(0, size / 2, 3)


def _path(p0: np.ndarray, p1: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 7) minimum-jerk positions and slerped orientations from pose p0 (excluded) to p1."""
    s = _minimum_jerk(n)
    turn = Slerp([0, 1], Rotation.from_quat([p0[3:], p1[3:]]))(s).as_quat()
    return np.c_[p0[:3] + s[:, None] * (p1[:3] - p0[:3]) + _bow(p0[:3], p1[:3], n, rng), turn]


def _object_path(p0: np.ndarray, p1: np.ndarray, turn: float, n: int) -> np.ndarray:
    """(n, 7) object poses from p0 to p1, turning by ``turn`` rad about world z on the way
    (which may be the long way round) while tilting between the two stances."""
    s = _minimum_jerk(n)
    r0, r1 = Rotation.from_quat(p0[3:]), Rotation.from_quat(p1[3:])
    tilt = Slerp([0, 1], Rotation.concatenate([r0, Rotation.from_euler("z", -turn) * r1]))(s)
    q = (Rotation.from_euler("z", (s * turn)[:, None]) * tilt).as_quat()
    return np.c_[p0[:3] + s[:, None] * (p1[:3] - p0[:3]), q]
