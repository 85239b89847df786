"""The end effector's symmetry: a parallel gripper turned a half-turn about its approach axis (z)
grasps the same way, so a person picks either variant by comfort and the demonstrations of one
skill hold end-effector orientations 180 degrees apart relative to the object. Learned as they
come, the two modes blur into one broad component and a held object's start looks like its end.

So before learning, every demonstration is turned (all its samples by the same
``2 pi k / n`` about the end effector's z) to agree, while it holds an object, with the first
demonstration's grasp of that object; and online the current end-effector pose is tried in each
variant, the reference retrieved for it and turned back (:func:`turn`), which the gripper
executes as the same motion.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.spatial.transform import Rotation

from skillcell.demonstrations import Demonstration
from skillcell.models.frames import quaternion_left_matrix


def _turns(k: np.ndarray, n: int) -> np.ndarray:
    """Quaternions (..., 4) of turns by ``2 pi k / n`` about z."""
    half = np.pi * np.asarray(k, dtype=float) / n
    return np.stack([np.zeros_like(half), np.zeros_like(half), np.sin(half), np.cos(half)], axis=-1)


def turn(poses: np.ndarray, k: int, n: int) -> np.ndarray:
    """``(..., 7)`` end-effector poses turned by ``2 pi k / n`` about their own z axis."""
    poses = np.array(poses, dtype=float)
    if k % n == 0:
        return poses
    poses[..., 3:] = quaternion_left_matrix(poses[..., 3:]) @ _turns(k, n)
    return poses


def turn_state(x: np.ndarray, k: int, n: int) -> np.ndarray:
    """``(..., D)`` states whose first 7 coordinates are an end-effector pose, that pose turned."""
    x = np.asarray(x, dtype=float)
    return np.concatenate([turn(x[..., :7], k, n), x[..., 7:]], axis=-1)


def variants(x: np.ndarray, n: int) -> np.ndarray:
    """``(n, D)`` the state ``x`` (D,) whose first 7 coordinates are a pose (the end effector's,
    or a symmetric object's) with that pose turned about its own z into each of the ``n``
    variants (the first ``x`` itself)."""
    out = np.repeat(np.asarray(x, dtype=float)[None], n, axis=0)
    if n > 1:
        out[1:, 3:7] = _turns(np.arange(1, n), n) @ quaternion_left_matrix(out[0, 3:7]).T
    return out


def _grasp(demo: Demonstration) -> Rotation | None:
    """The hand's orientation in the frame of the object it holds, at the first sample it holds
    one (the involved object nearest the hand); None if it holds none."""
    held = np.flatnonzero(demo.grasped)
    if not held.size or not demo.objects:
        return None
    i = int(held[0])
    nearest = min(demo.objects, key=lambda o: np.linalg.norm(demo.poses[o][i, :3] - demo.ee[i, :3]))
    return Rotation.from_quat(demo.poses[nearest][i, 3:]).inv() * Rotation.from_quat(demo.ee[i, 3:])


def canonical_turns(demos: Sequence[Demonstration], n: int) -> list[int]:
    """For each demonstration the turn ``k`` (of ``2 pi / n``) that makes its grasp agree with
    the first demonstration that holds an object; 0 for those that hold none."""
    grasps = [_grasp(d) for d in demos]
    reference = next((g for g in grasps if g is not None), None)
    if reference is None or n == 1:
        return [0] * len(demos)
    variants = Rotation.from_euler("z", 2 * np.pi * np.arange(n)[:, None] / n)
    return [0 if g is None else int(np.argmin((reference.inv() * g * variants).magnitude()))
            for g in grasps]
