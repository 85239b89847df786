"""The arm's links for drawing it: the URDF's collision meshes, and the links' world poses by
Pinocchio's forward kinematics of the full URDF (fingers included) from the observed joints and
finger gap."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin
from scipy.spatial.transform import Rotation

from skillcell.config import Cell
from skillcell.errors import SkillcellError

PACKAGE = "package://"


@dataclass(frozen=True)
class LinkMesh:
    """A mesh of link ``link``: file ``mesh`` (relative to the URDF's folder) at pose ``origin``
    (7,) in the link's frame."""

    link: str
    mesh: str
    origin: np.ndarray


def _origin(element: ET.Element | None) -> np.ndarray:
    xyz = [
        float(v) for v in (element.get("xyz", "0 0 0") if element is not None else "0 0 0").split()
    ]
    rpy = [
        float(v) for v in (element.get("rpy", "0 0 0") if element is not None else "0 0 0").split()
    ]
    return np.r_[xyz, Rotation.from_euler("xyz", rpy).as_quat()]


def urdf_meshes(model: Path) -> list[LinkMesh]:
    """The collision meshes of the URDF ``model`` that lie in its folder (``.obj`` files; the
    collision meshes, not the visual ones: a few hundred kB, not megabytes)."""
    try:
        root = ET.parse(model).getroot()
    except (OSError, ET.ParseError) as e:
        raise SkillcellError(f"cannot read the robot's URDF: {e}", path=model) from None
    meshes = []
    folder = model.parent.resolve()
    for link in root.iter("link"):
        for collision in link.iter("collision"):
            mesh = collision.find("geometry/mesh")
            name = mesh.get("filename", "") if mesh is not None else ""
            relative = name.removeprefix(PACKAGE)
            if not relative.endswith(".obj") or not (folder / relative).resolve().is_relative_to(
                folder
            ):
                continue
            meshes.append(LinkMesh(link.get("name"), relative, _origin(collision.find("origin"))))
    return meshes


class ArmPoses:
    """World poses of the arm's links for joint angles and a finger gap (each of two prismatic
    finger joints at half the gap), by Pinocchio's forward kinematics of the full URDF."""

    def __init__(self, cell: Cell, links: list[str]) -> None:
        self.model = pin.buildModelFromUrdf(str(cell.robot.model))
        self.data = self.model.createData()
        self.frames = [self.model.getFrameId(link) for link in links]
        self.world_from_base = pin.XYZQUATToSE3(np.asarray(cell.robot.base, float))
        self.revolute = [
            j
            for j in range(1, self.model.njoints)
            if self.model.joints[j].shortname().startswith("JointModelR")
        ]
        self.prismatic = [j for j in range(1, self.model.njoints) if j not in self.revolute]

    def poses(self, joints: list[float], gripper: float) -> list[list[float]]:
        """(7,) pose per link, in the order given."""
        q = pin.neutral(self.model)
        for j, angle in zip(self.revolute, joints, strict=False):
            q[self.model.joints[j].idx_q] = angle
        for j in self.prismatic:
            i = self.model.joints[j].idx_q
            q[i] = np.clip(
                gripper / 2, self.model.lowerPositionLimit[i], self.model.upperPositionLimit[i]
            )
        pin.framesForwardKinematics(self.model, self.data, q)
        return [
            np.round(pin.SE3ToXYZQUAT(self.world_from_base * self.data.oMf[f]), 5).tolist()
            for f in self.frames
        ]
