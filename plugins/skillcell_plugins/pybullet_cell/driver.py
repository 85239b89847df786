"""A headless (DIRECT) or GUI PyBullet cell driven by joint position commands."""

from __future__ import annotations

import ctypes
import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np
import pybullet
from pybullet_utils.bullet_client import BulletClient

from skillcell.config import Body, Cell
from skillcell.execution.driver import CellVelocities
from skillcell.state import CellState, canonical_pose

GRAVITY = -9.81            # m/s^2
CONTACT_CHECK_CYCLES = 5   # the grasp sensor is read every this many cycles
GRASP_MAX_FORCE = 300.0    # N, the fixed constraint that holds a closed, contacting grasp
FINGER_FORCE = 40.0        # N per finger while closing
RELEASE_OPENING = 0.004    # m commanded beyond the grasped width: the grasp lets go

_libc = ctypes.CDLL(None)


@contextmanager
def _quiet() -> Iterator[None]:
    """Silence what PyBullet's C code prints to stdout on connecting (``argv[0]=``)."""
    sys.stdout.flush()
    saved, null = os.dup(1), os.open(os.devnull, os.O_WRONLY)
    os.dup2(null, 1)
    try:
        yield
    finally:
        _libc.fflush(None)   # C's stdio buffer, before stdout is restored
        os.dup2(saved, 1)
        os.close(saved)
        os.close(null)


class PyBulletCell:
    """The emulated cell of ``cell``; see :class:`skillcell.execution.driver.Driver`.

    A grasp is made when the fingers are closing and both touch the same object: a fixed
    constraint then holds the object in the hand (common PyBullet practice) until the fingers are
    told to open. Then, and when a grasp slips, the fingers pass through the object until they
    are clear of it: PyBullet's contact between a finger and the object it held can turn inwards
    after a fast turn and hold a finger that opens, which a real finger moving away never is.
    """

    def __init__(self, cell: Cell, *, gui: bool | None = None) -> None:
        self.cell = cell
        self.control_period = 1.0 / cell.driver.control_rate_hz
        gui = cell.driver.gui if gui is None else gui
        with _quiet():
            self.sim = BulletClient(connection_mode=pybullet.GUI if gui else pybullet.DIRECT)
        self._com: dict[str, list[float]] = {}
        self.held: str | None = None
        self._constraint: int | None = None
        self._grasp_gap = 0.0
        self._passing: int | None = None   # the body the fingers pass through until clear of it
        self._gripper_ref = cell.robot.gripper_max
        self._cycles = 0        # since the driver started: its clock
        self._build()

    def _build(self) -> None:
        """A fresh world: every reset rebuilds it, so that nothing of what ran before (contact
        caches, solver warm starts) carries over and a reset repeats exactly."""
        cell, robot = self.cell, self.cell.robot
        self.sim.resetSimulation()
        self.sim.setTimeStep(self.control_period)
        self.sim.setGravity(0, 0, GRAVITY)
        self.sim.setPhysicsEngineParameter(numSolverIterations=cell.driver.solver_iterations,
                                           deterministicOverlappingPairs=1)
        self.robot = self.sim.loadURDF(str(robot.model), robot.base[:3], robot.base[3:], useFixedBase=True)
        joints = [self.sim.getJointInfo(self.robot, j) for j in range(self.sim.getNumJoints(self.robot))]
        links = {j[12].decode(): j[0] for j in joints}
        self.arm = [j[0] for j in joints if j[2] == pybullet.JOINT_REVOLUTE]
        self.fingers = [j[0] for j in joints if j[2] == pybullet.JOINT_PRISMATIC]
        assert len(self.arm) == 7 and len(self.fingers) == 2, "expected a 7-joint arm with two fingers"
        self.arm_force = [joints[j][10] for j in self.arm]
        self.ee_link, self.hand_link = links[robot.ee_link], links[robot.hand_link]
        for f in self.fingers:
            self.sim.changeDynamics(self.robot, f, lateralFriction=1.0)
        self.fixtures = {name: self._body(f, 0.0, f.pose) for name, f in cell.fixtures.items()}
        parked = np.r_[0, 0, -1.0, 0, 0, 0, 1]   # until reset() places them
        self.objects = {name: self._body(o, o.mass, parked) for name, o in cell.objects.items()}
        for name, o in cell.objects.items():
            self.sim.changeDynamics(self.objects[name], -1, lateralFriction=o.friction)
        self._constraint, self.held, self._passing = None, None, None
        self._since_reset = 0   # the grasp sensor's phase

    def _body(self, body: Body, mass: float, pose: np.ndarray) -> int:
        shapes = dict(shapeTypes=[], halfExtents=[], radii=[], lengths=[], collisionFrameOrientations=[],
                      collisionFramePositions=[])
        visual = dict(shapeTypes=[], halfExtents=[], radii=[], lengths=[], visualFrameOrientations=[],
                      visualFramePositions=[], rgbaColors=[])
        for p in body.parts:
            box = p.kind == "box"
            kind = pybullet.GEOM_BOX if box else pybullet.GEOM_CYLINDER
            half = [s / 2 for s in p.size] if box else [0, 0, 0]
            radius, length = (0.0, 0.0) if box else p.size
            for d in (shapes, visual):
                d["shapeTypes"].append(kind)
                d["halfExtents"].append(half)
                d["radii"].append(radius)
                d["lengths"].append(length)
            shapes["collisionFrameOrientations"].append(p.rotation.tolist())
            shapes["collisionFramePositions"].append(p.at.tolist())
            visual["visualFrameOrientations"].append(p.rotation.tolist())
            visual["visualFramePositions"].append(p.at.tolist())
            visual["rgbaColors"].append(list(body.color or (0.6, 0.6, 0.6, 1.0)))
        collision = self.sim.createCollisionShapeArray(**shapes)
        look = self.sim.createVisualShapeArray(**visual)
        com = body.center_of_mass().tolist()
        self._com[body.name] = com
        # created at its own frame; PyBullet's reset and read calls take the centre-of-mass frame
        return self.sim.createMultiBody(baseMass=mass, baseCollisionShapeIndex=collision,
                                        baseVisualShapeIndex=look, basePosition=pose[:3],
                                        baseOrientation=pose[3:], baseInertialFramePosition=com)

    def _com_pose(self, name: str, pose: np.ndarray) -> tuple:
        """Position and orientation of the centre-of-mass frame (what PyBullet moves) of a body
        whose frame is at ``pose``."""
        return self.sim.multiplyTransforms(pose[:3], pose[3:], self._com[name], [0, 0, 0, 1])

    def _pose(self, name: str) -> np.ndarray:
        """(7,) pose of the frame of object ``name`` (PyBullet reports its centre of mass)."""
        position, orientation = self.sim.getBasePositionAndOrientation(self.objects[name])
        back = [-c for c in self._com[name]]
        position, orientation = self.sim.multiplyTransforms(position, orientation, back, [0, 0, 0, 1])
        return canonical_pose(np.r_[position, orientation])

    # -- Driver -------------------------------------------------------------------------------
    def state(self) -> CellState:
        joints = np.array([s[0] for s in self.sim.getJointStates(self.robot, self.arm)])
        fingers = self.sim.getJointStates(self.robot, self.fingers)
        link = self.sim.getLinkState(self.robot, self.ee_link, computeForwardKinematics=True)
        objects = {name: self._pose(name) for name in self.objects}
        return CellState(t=self._cycles * self.control_period, joints=joints,
                         ee=canonical_pose(np.r_[link[4], link[5]]),
                         gripper=float(fingers[0][0] + fingers[1][0]), gripper_command=self._gripper_ref,
                         grasped=self.held is not None,
                         objects=objects)

    def velocities(self) -> CellVelocities:
        """The joints' and the finger gap's rates, and each object's centre-of-mass velocity
        (:class:`~skillcell.execution.driver.Velocities`)."""
        joints = np.array([s[1] for s in self.sim.getJointStates(self.robot, self.arm)])
        gap = sum(s[1] for s in self.sim.getJointStates(self.robot, self.fingers))
        objects = {name: np.r_[tuple(self.sim.getBaseVelocity(body))]
                   for name, body in self.objects.items()}
        return CellVelocities(joints, float(gap), objects)

    def command(self, joints: np.ndarray, gripper: float) -> None:
        self.sim.setJointMotorControlArray(self.robot, self.arm, pybullet.POSITION_CONTROL,
                                           targetPositions=list(joints), forces=self.arm_force)
        self._gripper_ref = float(np.clip(gripper, 0.0, self.cell.robot.gripper_max))
        self.sim.setJointMotorControlArray(self.robot, self.fingers, pybullet.POSITION_CONTROL,
                                           targetPositions=[self._gripper_ref / 2] * 2,
                                           forces=[FINGER_FORCE] * 2)

    def step(self, cycles: int = 1) -> None:
        for _ in range(cycles):
            self.sim.stepSimulation()
            self._cycles += 1
            self._since_reset += 1
            if self._since_reset % CONTACT_CHECK_CYCLES == 0:
                self._grasp_sensor()

    def reset(self, joints: np.ndarray, gripper: float, objects: dict[str, np.ndarray]) -> None:
        missing = self.cell.objects.keys() - objects.keys()
        assert not missing, f"reset needs the pose of every object; missing {sorted(missing)}"
        self._build()
        for j, q in zip(self.arm, joints, strict=True):
            self.sim.resetJointState(self.robot, j, q, 0.0)
        for f in self.fingers:
            self.sim.resetJointState(self.robot, f, gripper / 2, 0.0)
        for name, pose in objects.items():
            self.move_object(name, pose)
        self.command(joints, gripper)

    def close(self) -> None:
        if self.sim is not None:
            self.sim.disconnect()
            self.sim = None

    # -- Snapshots ----------------------------------------------------------------------------
    def save(self) -> tuple:
        """PyBullet's saved state (bodies and contacts) and what it does not keep: the grasp's
        constraint (its frames), the commands and the grasp sensor's clocks."""
        grasp = None
        if self._constraint is not None:
            info = self.sim.getConstraintInfo(self._constraint)
            grasp = (self.held, info[6], info[8], self._grasp_gap)   # parent frame pos, orn
        state = self.sim.saveState()
        joints = [s[0] for s in self.sim.getJointStates(self.robot, self.arm)]
        return (state, grasp, self._passing, self._gripper_ref, joints, self._cycles,
                self._since_reset)

    def restore(self, token: tuple) -> None:
        state, grasp, passing, gripper_ref, joints, cycles, since = token
        self._release()
        self._pass_through(None)
        self.sim.restoreState(stateId=state)
        if grasp is not None:
            name, position, orientation, gap = grasp
            self._constraint = self.sim.createConstraint(
                self.robot, self.hand_link, self.objects[name], -1, pybullet.JOINT_FIXED,
                [0, 0, 0], parentFramePosition=position, childFramePosition=[0, 0, 0],
                parentFrameOrientation=orientation)
            self.sim.changeConstraint(self._constraint, maxForce=GRASP_MAX_FORCE)
            self.held, self._grasp_gap = name, gap
        self._pass_through(passing)
        self.command(np.asarray(joints), gripper_ref)
        self._cycles, self._since_reset = cycles, since

    # -- FaultInjection -----------------------------------------------------------------------
    def move_object(self, name: str, pose: np.ndarray) -> None:
        if self.held == name:
            self._release()
        body = self.objects[name]
        self.sim.resetBasePositionAndOrientation(body, *self._com_pose(name, pose))
        self.sim.resetBaseVelocity(body, [0, 0, 0], [0, 0, 0])

    def drop_grasp(self) -> None:
        """The object slips out: the grasp goes and the fingers pass through it until it has fallen
        clear of them."""
        self._let_go()

    def push_object(self, name: str, impulse: np.ndarray, point: np.ndarray) -> None:
        """PyBullet applies an external force during the next step only: the impulse over one."""
        force = np.asarray(impulse, float) / self.control_period
        self.sim.applyExternalForce(self.objects[name], -1, force.tolist(),
                                    np.asarray(point, float).tolist(), pybullet.WORLD_FRAME)

    def _let_go(self) -> None:
        """The grasp goes; the fingers pass through what they held until they are clear of it."""
        if self.held is not None:
            self._pass_through(self.objects[self.held])
        self._release()

    def _release(self) -> None:
        if self._constraint is not None:
            self.sim.removeConstraint(self._constraint)
        self._constraint, self.held = None, None

    def _pass_through(self, body: int | None) -> None:
        """The fingers stop touching ``body`` (``None``: they touch the one they passed through again)."""
        was, self._passing = self._passing, body
        for b, on in ((was, 1), (body, 0)):
            if b is not None:
                for f in self.fingers:
                    self.sim.setCollisionFilterPair(self.robot, b, f, -1, on)

    def _clear_of(self, body: int) -> bool:
        return not any(self.sim.getClosestPoints(self.robot, body, 0.0, linkIndexA=f) for f in self.fingers)

    # -- the grasp sensor ---------------------------------------------------------------------
    def _grasp_sensor(self) -> None:
        if self._passing is not None and self._clear_of(self._passing):
            self._pass_through(None)
        if self.held is not None:
            if self._gripper_ref > self._grasp_gap + RELEASE_OPENING:   # told to open: let go
                self._let_go()
            return
        gap = sum(s[0] for s in self.sim.getJointStates(self.robot, self.fingers))
        if self._gripper_ref > gap - 0.002:       # not closing
            return
        for name, body in self.objects.items():
            if all(self.sim.getContactPoints(self.robot, body, linkIndexA=f) for f in self.fingers):
                self._hold(name, body)
                return

    def _hold(self, name: str, body: int) -> None:
        hand = self.sim.getLinkState(self.robot, self.hand_link, computeForwardKinematics=True)
        position, orientation = self.sim.getBasePositionAndOrientation(body)   # both inertial frames
        inv_p, inv_q = self.sim.invertTransform(hand[0], hand[1])
        rel_p, rel_q = self.sim.multiplyTransforms(inv_p, inv_q, position, orientation)
        self._constraint = self.sim.createConstraint(
            self.robot, self.hand_link, body, -1, pybullet.JOINT_FIXED, [0, 0, 0],
            parentFramePosition=rel_p, childFramePosition=[0, 0, 0], parentFrameOrientation=rel_q)
        self.sim.changeConstraint(self._constraint, maxForce=GRASP_MAX_FORCE)
        self.held = name
        self._grasp_gap = sum(s[0] for s in self.sim.getJointStates(self.robot, self.fingers))

    def __enter__(self) -> PyBulletCell:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
