"""Noisy, late perception of an emulated cell: its object poses as a camera would report them.

:class:`Perceived` passes everything on to the cell's driver but the object poses of its states:
those are the true poses ``latency`` s ago, each moved by an isotropic Gaussian error and turned
by a random rotation (:class:`~skillcell.config.Perception`). The arm's joints, hand pose and
gripper come from encoders and stay exact, and so do the velocities. Only the emulated cell is
perceived so: a problem is drawn and judged on the true cell (:meth:`Perceived.truth`).
"""

from __future__ import annotations

import hashlib
from collections import deque
from dataclasses import replace

import numpy as np
from scipy.spatial.transform import Rotation

from skillcell.config import Perception
from skillcell.execution.driver import CellVelocities, Driver, FaultInjection, Velocities
from skillcell.state import CellState, canonical_pose


def perceived(driver: Driver, perception: Perception) -> Driver:
    """``driver`` seen through ``perception``: the driver itself when perception is exact."""
    return driver if perception.exact() else Perceived(driver, perception)


class Perceived:
    """An emulated cell (a driver with velocities and fault injection) whose observed object poses
    carry ``perception``'s noise and latency; see :class:`~skillcell.execution.driver.Driver`.

    The noise is drawn once per cell time (two looks in one control cycle see the same poses) from
    a generator seeded at each reset by ``perception.seed`` and the state reset to, so a problem
    sees the same noise whichever process solves it and whatever ran before. The latency is
    rounded to whole control cycles; until that long after a reset the poses reset to are seen.
    """

    def __init__(self, driver: Driver, perception: Perception) -> None:
        assert isinstance(driver, Velocities) and isinstance(driver, FaultInjection), \
            "perception noise is for an emulated cell (velocities and fault injection)"
        self.driver, self.perception = driver, perception
        self.control_period = driver.control_period
        self.lag = round(perception.latency / driver.control_period)   # control cycles
        self._seen: deque[dict[str, np.ndarray]] = deque(maxlen=self.lag + 1)   # true, by cycle
        self._rng = np.random.default_rng(perception.seed)
        self._looked: tuple[float, dict[str, np.ndarray]] | None = None   # cell time, poses seen
        self._seen.append(driver.state().objects)

    def truth(self) -> CellState:
        """The true state now, as the driver reports it."""
        return self.driver.state()

    def state(self) -> CellState:
        """The true state with the object poses (name -> (7,)) as perceived now."""
        true = self.driver.state()
        if self._looked is None or self._looked[0] != true.t:
            past = self._seen[0] if self.lag else true.objects
            self._looked = (true.t, {name: self._noisy(pose) for name, pose in past.items()})
        return replace(true, objects=dict(self._looked[1]))

    def _noisy(self, pose: np.ndarray) -> np.ndarray:
        """``pose`` (7,) moved by the position noise and turned, in the world frame, by the
        rotation noise (each left exact where its std is zero)."""
        p, pose = self.perception, pose.copy()
        if p.position_noise:
            pose[:3] += self._rng.normal(0.0, p.position_noise, 3)
        if p.angle_noise:
            turn = Rotation.from_rotvec(self._rng.normal(0.0, p.angle_noise, 3))
            pose = canonical_pose(np.r_[pose[:3], (turn * Rotation.from_quat(pose[3:])).as_quat()])
        return pose

    def command(self, joints: np.ndarray, gripper: float) -> None:
        self.driver.command(joints, gripper)

    def step(self, cycles: int = 1) -> None:
        if not self.lag:
            self.driver.step(cycles)
            return
        for _ in range(cycles):
            self.driver.step(1)
            self._seen.append(self.driver.state().objects)

    def reset(self, joints: np.ndarray, gripper: float, objects: dict[str, np.ndarray]) -> None:
        self.driver.reset(joints, gripper, objects)
        seed = [self.perception.seed, *_digest(joints, gripper, objects)]
        self._rng = np.random.default_rng(seed)
        self._seen.clear()
        self._seen.append(self.driver.state().objects)
        self._looked = None

    def close(self) -> None:
        self.driver.close()

    def velocities(self) -> CellVelocities | None:
        """The driver's, true: encoders and the simulator's rates, not the camera's."""
        return self.driver.velocities()

    def move_object(self, name: str, pose: np.ndarray) -> None:
        """As the driver does; the camera sees the move from the next cycle on, latency late."""
        self.driver.move_object(name, pose)
        self._looked = None

    def drop_grasp(self) -> None:
        self.driver.drop_grasp()

    def push_object(self, name: str, impulse: np.ndarray, point: np.ndarray) -> None:
        self.driver.push_object(name, impulse, point)

    def __enter__(self) -> Perceived:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _digest(joints: np.ndarray, gripper: float, objects: dict[str, np.ndarray]) -> list[int]:
    """Four 32-bit words of the SHA-256 of a reset's state (objects in name order)."""
    values = np.concatenate([np.asarray(joints, float), [float(gripper)],
                             *(np.asarray(objects[n], float) for n in sorted(objects))])
    return np.frombuffer(hashlib.sha256(values.tobytes()).digest()[:16], np.uint32).tolist()
