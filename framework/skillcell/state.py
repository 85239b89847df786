"""The observed state of a cell: what a real cell's encoders, gripper and perception report.

Planners and skills see only this, never the simulator. Poses are ``(7,)`` arrays
``[x, y, z, qx, qy, qz, qw]`` in the world frame (m); quaternions are unit with ``qw >= 0``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from skillcell.models.frames import canonical_quaternion, normalize_quaternion


@dataclass(frozen=True)
class CellState:
    """One observation of a cell at time ``t``.

    t : s since the driver started.
    joints : (7,) arm joint angles, rad.
    ee : (7,) end-effector (grasp point) pose.
    gripper : finger gap, m.
    gripper_command : finger gap last commanded, m (closed on an object, the fingers stop short).
    grasped : the gripper reports that it holds something.
    objects : object name -> (7,) pose.
    """

    t: float
    joints: np.ndarray
    ee: np.ndarray
    gripper: float
    gripper_command: float
    grasped: bool
    objects: dict[str, np.ndarray]


def canonical_pose(pose: np.ndarray) -> np.ndarray:
    """The same pose with its quaternion normalised and ``qw >= 0``."""
    pose = np.array(pose, dtype=float)
    pose[3:] = canonical_quaternion(normalize_quaternion(pose[3:]))
    return pose


def held_among(state: CellState, objects: Sequence[str]) -> str | None:
    """The object among ``objects`` the gripper holds at ``state`` (the nearest to the hand), or
    None if it holds nothing or ``objects`` is empty."""
    if not state.grasped or not objects:
        return None
    return min(objects, key=lambda o: float(np.linalg.norm(state.objects[o][:3] - state.ee[:3])))
