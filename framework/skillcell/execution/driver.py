"""What the motion path needs from a device driver (entry point group ``skillcell.drivers``).

A driver is made from a cell config by its entry point's callable, ``factory(cell) -> Driver``.
Time advances only through :meth:`Driver.step`: in lock-step runs the caller steps as fast as it
likes; a real-time runner calls it at the control rate. Both use the same code.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from skillcell.state import CellState


@runtime_checkable
class Driver(Protocol):
    control_period: float  # s between two control cycles

    def state(self) -> CellState:
        """The observed state now."""

    def command(self, joints: np.ndarray, gripper: float) -> None:
        """Joint position reference (7,) rad and finger gap (m) for the coming cycles."""

    def step(self, cycles: int = 1) -> None:
        """Advance by ``cycles`` control cycles."""

    def reset(self, joints: np.ndarray, gripper: float, objects: dict[str, np.ndarray]) -> None:
        """Put the arm at ``joints`` (at rest, nothing held) and every object at its pose (name -> (7,))."""

    def close(self) -> None:
        """Release the device."""


@dataclass(frozen=True)
class CellVelocities:
    """How fast a cell moves at one observation: the arm's joints (7,) rad/s, the finger gap's
    rate m/s, and each object's (name -> (6,)): linear (m/s) then angular (rad/s), world frame."""

    joints: np.ndarray
    gripper: float
    objects: dict[str, np.ndarray]

    def finite(self) -> bool:
        """Whether it is a reading at all: every rate finite and of its shape."""
        arrays = [np.asarray(self.joints, float), np.asarray([self.gripper], float),
                  *(np.asarray(v, float) for v in self.objects.values())]
        shapes = [(7,), (1,), *((6,) for _ in self.objects)]
        return all(a.shape == shape and np.isfinite(a).all()
                   for a, shape in zip(arrays, shapes, strict=True))


@runtime_checkable
class Velocities(Protocol):
    """A driver that measures how fast the arm and the objects move (encoders, a tracker)."""

    def velocities(self) -> CellVelocities | None:
        """The velocities now (``None``: none measured with the newest state)."""


@runtime_checkable
class FaultInjection(Protocol):
    """Faults an emulated cell can inject for tests: the world changing behind the planner."""

    def move_object(self, name: str, pose: np.ndarray) -> None:
        """Put object ``name`` at ``pose`` (7,), as if moved by hand; a grasp on it is lost."""

    def drop_grasp(self) -> None:
        """Let go of whatever the gripper holds, as if it slipped."""

    def push_object(self, name: str, impulse: np.ndarray, point: np.ndarray) -> None:
        """Strike object ``name`` with ``impulse`` (3,) N s at ``point`` (3,) m, both in the world,
        during the next control cycle, as if knocked; the physics decides where it goes."""


@runtime_checkable
class Snapshots(Protocol):
    """An emulated cell whose whole state can be kept and gone back to: a planner's model."""

    def save(self) -> object:
        """A token for the cell as it is now: arm, objects, grasp, commands, clock."""

    def restore(self, token: object) -> None:
        """Put the cell back as it was when ``token`` was saved (by this driver)."""
