"""Where a skill's script (its ``demo`` steps in the cell config) takes the hand from a state:
the end-effector pose each move ends at (a keyframe) and the finger gap there. A grasp move ends
at the object's grasp of that name, turned by each of the gripper's symmetric turns; a carry move
keeps the hand's grasp of the object and puts the object at rest at its target; lift, retreat and
home moves follow the pose before. Poses (7,) are in the world frame, gaps in m.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin

from skillcell.config import Cell, Skill
from skillcell.errors import SkillcellError
from skillcell.execution.kinematics import pose_to_se3, se3_to_pose
from skillcell.placement import region_to_world, rest_pose, stance_of, surface_below
from skillcell.state import CellState


@dataclass(frozen=True)
class Keyframe:
    """Where one move of a script ends: the end-effector poses (K, 7) it may end at (the
    gripper's symmetric turns of a grasp; one otherwise) and the finger gap (m) commanded there."""

    step: int
    poses: np.ndarray
    gap: float


def gap_command(cell: Cell, step: Mapping[str, Any], gap: float) -> float:
    """The finger gap (m) a script step commands, ``gap`` if it commands none."""
    command = step.get("gripper", gap)
    return float({"open": cell.robot.gripper_max, "close": 0.0}.get(command, command))


def approach(pose: np.ndarray) -> np.ndarray:
    """(3,) the approach axis (z) of an end-effector pose (7,), world frame."""
    return pin.Quaternion(pose[6], *pose[3:6]).toRotationMatrix()[:, 2]


def grasp_poses(cell: Cell, move: Mapping[str, Any], objects: Mapping[str, np.ndarray]
                ) -> np.ndarray:
    """(K, 7) the end-effector poses of a grasp move ``{grasp: [object, name], offset, back}``
    with the objects at ``objects`` (name -> (7,)): the grasp turned by each of the gripper's
    ``ee_symmetry`` turns about its approach axis, shifted by ``offset`` (world) and ``back``
    along the approach axis."""
    name, grasp = move["grasp"]
    base = pose_to_se3(objects[name]) * pose_to_se3(cell.objects[name].grasps[grasp])
    k = cell.robot.ee_symmetry
    poses = []
    for turn in range(k):
        g = se3_to_pose(base * pin.SE3(pin.utils.rotate("z", 2 * math.pi * turn / k), np.zeros(3)))
        g[:3] += np.asarray(move.get("offset", [0, 0, 0])) - move.get("back", 0.0) * approach(g)
        poses.append(g)
    return np.array(poses)


def carry_pose(cell: Cell, carry: Mapping[str, Any], free: Mapping[str, np.ndarray],
               ee: np.ndarray, objects: Mapping[str, np.ndarray]) -> np.ndarray:
    """(7,) the end-effector pose that puts the held object where ``carry`` asks (its stance,
    yaw, position or region, height above the surface), the hand at ``ee`` (7,) keeping its
    grasp of the object at ``objects``; raises SkillcellError if the object is out of every
    stance."""
    name = carry["object"]
    obj, held = cell.objects[name], np.asarray(objects[name], float)
    hand_in_obj = pose_to_se3(held).actInv(pose_to_se3(ee))
    st = stance_of(obj, held)
    stance = st.name if carry.get("stance", "keep") == "keep" else carry["stance"]
    if stance is None:
        raise SkillcellError(f"{name} is tilted in the hand: no pose puts it down")
    yaw = st.yaw if carry.get("yaw", "keep") == "keep" else float(free[carry["yaw"]][0])
    if "onto" in carry:
        region = cell.regions[carry["onto"]]
        centre = np.array([sum(region.x) / 2, sum(region.y) / 2])
        point = region_to_world(cell, region, centre, objects)
    elif carry.get("position", "keep") != "keep":
        point = np.asarray(free[carry["position"]], float)
    else:
        point = np.r_[held[:2], surface_below(cell, held[:3], objects, exclude=name)]
    goal = rest_pose(obj, point, stance, yaw, carry.get("height", 0.0))
    return se3_to_pose(pose_to_se3(goal) * hand_in_obj)


def move_poses(cell: Cell, move: Mapping[str, Any], free: Mapping[str, np.ndarray],
               cursor: np.ndarray, grasped: np.ndarray, objects: Mapping[str, np.ndarray],
               home: np.ndarray) -> np.ndarray:
    """(K, 7) the end-effector poses one move of a script may end at: from the hand at ``cursor``
    (7,), which took what it holds at ``grasped`` (7,), the objects at ``objects``, ``home``
    (7,) the arm's home pose; raises SkillcellError for a carry of an object out of every
    stance."""
    if "home" in move:
        return np.asarray(home, float)[None]
    if "lift" in move:
        return np.r_[cursor[:3] + [0, 0, move["lift"]], cursor[3:]][None]
    if "retreat" in move:
        return np.r_[cursor[:3] - move["retreat"] * approach(cursor), cursor[3:]][None]
    if "carry" in move:
        return carry_pose(cell, move["carry"], free, grasped, objects)[None]
    return grasp_poses(cell, move, objects)


def keyframes(cell: Cell, skill: Skill, free: Mapping[str, np.ndarray], state: CellState,
              home: np.ndarray) -> Iterator[Keyframe]:
    """The keyframes of ``skill``'s script from ``state`` (none without a script), the objects
    where ``state`` has them (a carried one's target aside), ``home`` (7,) the arm's home pose.
    A move that follows the pose before follows the first of its keyframe's poses; a carry keeps
    the grasp the hand holds at ``state`` or took in an earlier move of the script."""
    if skill.demo is None:
        return
    gap = state.gripper_command if not state.grasped else 0.0
    cursor = grasped = np.asarray(state.ee, float)   # the hand where it took what it holds
    for i, step in enumerate(skill.demo["steps"]):
        gap = gap_command(cell, step, gap)
        move = step.get("move")
        if move is None:
            continue
        poses = move_poses(cell, move, free, cursor, grasped, state.objects, home)
        if "grasp" in move:
            grasped = poses[0]
        yield Keyframe(i, poses, gap)
        cursor = poses[0]
