"""Collision checking of the arm's joint paths against the cell's fixtures and objects.

The arm is the URDF's collision meshes (each as its convex hull) posed by Pinocchio's forward
kinematics of the full URDF, fingers included; fixtures and objects are their parts (boxes and
cylinders) from the cell config. The tests are coal's (the collision library that comes with
Pinocchio): geometry only, no simulator, so a planner may use it on predicted states. Contacts
shallower than ``TOLERANCE`` do not count (a settled object sinks a little into what it rests on,
and fingertips brush the surface under what they grasp); a held object must pass the other
objects at ``CLEARANCE`` or more (it may sit in the hand a little off where it was grasped). The
arm's fixed base link is not tested: it stands on what carries it.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import coal
import numpy as np
import pinocchio as pin

from skillcell.config import Body, Cell, Skill
from skillcell.execution.kinematics import Unreachable
from skillcell.placement import bodies_under, resting_on
from skillcell.state import CellState, held_among

TOLERANCE = 0.003   # m: a contact at most this deep is no collision
CLEARANCE = 0.005   # m: the least gap a held object keeps from the objects it passes
HAND_MARGIN = 0.01  # m: the least gap the hand keeps from objects a grasp or put-down passes
MAX_STEP = 0.02     # rad: the most a joint turns between two configurations tested on a path


@dataclass(frozen=True)
class Contact:
    """What hits what: an arm ``link`` (or ``held <object>``) and a fixture or object ``body``."""

    link: str
    body: str

    def __str__(self) -> str:
        return f"{self.link} hits {self.body}"


class Collides(Unreachable):
    """A joint path that would hit something (found before anything moves)."""

    def __init__(self, contact: Contact, pose: np.ndarray, index: int) -> None:
        Exception.__init__(self, f"the joint path to waypoint {index} would collide: {contact}")
        self.contact, self.pose, self.index, self.jump = contact, np.asarray(pose), index, None
        self.position_error = self.rotation_error = 0.0


def arm_geometry(cell: Cell) -> tuple[pin.Model, pin.GeometryModel]:
    """The arm's kinematic model and its collision meshes, each made its convex hull."""
    urdf = str(cell.robot.model)
    model = pin.buildModelFromUrdf(urdf)
    geometry = pin.buildGeomFromUrdf(model, urdf, pin.COLLISION,
                                     package_dirs=[str(cell.robot.model.parent)])
    for g in geometry.geometryObjects:
        g.geometry.buildConvexRepresentation(False)
        g.geometry = g.geometry.convex
    return model, geometry


def _shape(part) -> coal.ShapeBase:
    return coal.Box(*part.size) if part.kind == "box" else coal.Cylinder(*part.size)


def _part_in_body(part) -> pin.SE3:
    return pin.XYZQUATToSE3(np.r_[part.at, part.rotation])


class CollisionModel:
    """The arm of ``cell`` against its fixtures (always) and its objects (those :meth:`place`
    puts, none until then), an object held in the hand moving with it."""

    def __init__(self, cell: Cell, *, tolerance: float = TOLERANCE,
                 clearance: float = CLEARANCE) -> None:
        self.model, self.geometry = arm_geometry(cell)
        self.base_from_world = pin.XYZQUATToSE3(np.asarray(cell.robot.base, float)).inverse()
        revolute = [j for j in range(1, self.model.njoints)
                    if self.model.joints[j].shortname().startswith("JointModelR")]
        self.arm_q = [self.model.joints[j].idx_q for j in revolute]
        self.finger_q = [self.model.joints[j].idx_q for j in range(1, self.model.njoints)
                         if j not in revolute]
        self.hand_joint = revolute[-1]
        links = [i for i, g in enumerate(self.geometry.geometryObjects) if g.parentJoint > 0]
        self._names = {i: self.geometry.geometryObjects[i].name.rsplit("_", 1)[0] for i in links}
        self._bodies: dict[int, str] = {}      # geometry -> fixture or object name
        self._held: dict[int, str] = {}        # geometry of an object's copy in the hand -> name
        self._parts: dict[int, pin.SE3] = {}   # object geometry -> its part's pose in the object
        for name, f in cell.fixtures.items():
            self._add(f, name, 0, self._in_base(f.pose))
        for name, o in cell.objects.items():
            self._add(o, name, 0, pin.SE3.Identity())
            self._add(o, name, self.hand_joint, pin.SE3.Identity(), held=True)
        self._pairs: dict[tuple[str, str], list[int]] = {}   # (mover, body) -> pair indices
        held = list(self._held)
        for a in [*links, *held]:
            mover = self._held.get(a)
            for b, body in self._bodies.items():
                if body == mover:
                    continue
                self.geometry.addCollisionPair(pin.CollisionPair(a, b))
                key = (mover or "arm", body)
                self._pairs.setdefault(key, []).append(len(self.geometry.collisionPairs) - 1)
        self.data = self.model.createData()
        self.geometry_data = pin.GeometryData(self.geometry)
        objects = set(cell.objects)
        for k, pair in enumerate(self.geometry.collisionPairs):
            passing = pair.first in self._held and self._bodies[pair.second] in objects
            self.geometry_data.collisionRequests[k].security_margin = (
                clearance if passing else -tolerance)
        self.fixtures = frozenset(cell.fixtures)
        self.objects = frozenset(cell.objects)
        self.place({})

    def _add(self, body: Body, name: str, joint: int, pose: pin.SE3, held: bool = False) -> None:
        for k, part in enumerate(body.parts):
            label = f"{'held ' if held else ''}{name}/{k}"
            i = self.geometry.addGeometryObject(
                pin.GeometryObject(label, joint, pose * _part_in_body(part), _shape(part)))
            (self._held if held else self._bodies)[i] = name
            self._parts[i] = _part_in_body(part)

    def place(self, objects: Mapping[str, np.ndarray], *, ignore: Iterable[str] = (),
              held: str | None = None, joints: np.ndarray | None = None,
              gripper: float = 0.0, support: Iterable[str] = ()) -> None:
        """Test against the objects at ``objects`` (name -> (7,) pose, world) from now on, but
        not those in ``ignore`` (what the fingers are meant to touch); ``held``, at its pose in
        ``objects``, moves with the hand from the arm at ``joints`` (7,) rad and finger gap
        ``gripper`` (m) on, and is tested against the fixtures and the other objects placed but
        those in ``support`` (fixtures or objects it is lifted from or put down on)."""
        ignore, support = set(ignore), set(support)
        for i, name in self._bodies.items():
            if name in objects:
                self.geometry.geometryObjects[i].placement = (
                    self._in_base(objects[name]) * self._parts[i])
        if held is not None:
            assert joints is not None, "a held object needs the arm's joints it is held at"
            pin.forwardKinematics(self.model, self.data, self._q(joints, gripper))
            hand_from_object = self.data.oMi[self.hand_joint].actInv(self._in_base(objects[held]))
            for i, name in self._held.items():
                if name == held:
                    self.geometry.geometryObjects[i].placement = hand_from_object * self._parts[i]
        active = {"arm", held}
        live = self.fixtures | {o for o in objects if o not in ignore and o != held}
        for (mover, body), pairs in self._pairs.items():
            on = mover in active and body in live and not (mover == held and body in support)
            for k in pairs:
                self.geometry_data.activateCollisionPair(k) if on else (
                    self.geometry_data.deactivateCollisionPair(k))

    def tested(self) -> set[tuple[str, str]]:
        """The (mover, body) pairs tested now: mover ``"arm"`` or a held object's name, body a
        fixture's or an object's."""
        active = self.geometry_data.activeCollisionPairs
        return {key for key, pairs in self._pairs.items() if any(active[k] for k in pairs)}

    def _in_base(self, pose: np.ndarray) -> pin.SE3:
        """A world pose (7,) in the robot base's frame, the model's."""
        return self.base_from_world * pin.XYZQUATToSE3(np.asarray(pose, float))

    def _q(self, joints: np.ndarray, gripper: float) -> np.ndarray:
        q = pin.neutral(self.model)
        q[self.arm_q] = joints
        for i in self.finger_q:
            q[i] = np.clip(gripper / 2, self.model.lowerPositionLimit[i],
                           self.model.upperPositionLimit[i])
        return q

    def hit(self, joints: np.ndarray, gripper: float = 0.0) -> Contact | None:
        """The first contact of the arm at ``joints`` (7,) rad with finger gap ``gripper`` (m)
        (the held object with it), or None if it is free."""
        q = self._q(np.asarray(joints, float), gripper)
        if not pin.computeCollisions(self.model, self.data, self.geometry, self.geometry_data, q,
                                     True):
            return None
        data = self.geometry_data
        active, results = data.activeCollisionPairs, data.collisionResults
        k = next(k for k, r in enumerate(results) if active[k] and r.isCollision())   # the first
        pair = self.geometry.collisionPairs[k]
        link = self._names.get(pair.first) or f"held {self._held[pair.first]}"
        return Contact(link, self._bodies[pair.second])

    def first_hit(self, joints: np.ndarray, gripper: np.ndarray | float = 0.0
                  ) -> tuple[int, Contact] | None:
        """The first row of the joint path ``joints`` (T, 7) rad (finger gaps ``gripper`` (T,) m,
        or one for all) at or before which the arm hits something, tested every ``MAX_STEP``
        of the most turning joint along straight joint segments, and the contact; None if the
        path is free."""
        joints = np.asarray(joints, float)
        gaps = np.broadcast_to(np.asarray(gripper, float), (len(joints),))
        contact = self.hit(joints[0], float(gaps[0]))
        if contact is not None:
            return 0, contact
        for i in range(1, len(joints)):
            steps = max(1, int(np.ceil(np.abs(joints[i] - joints[i - 1]).max() / MAX_STEP)))
            for s in np.linspace(0, 1, steps + 1)[1:]:
                q = joints[i - 1] + s * (joints[i] - joints[i - 1])
                contact = self.hit(q, float(gaps[i - 1] + s * (gaps[i] - gaps[i - 1])))
                if contact is not None:
                    return i, contact
        return None



class HandModel:
    """The links the arm's last joint carries (its last link, the hand, the fingers at a gap),
    posed from an end-effector pose alone, no joints needed: what a grasp or a put-down brings
    near the other objects, which the hand and the last link must pass at ``margin`` (m) or
    more and the fingers without a contact deeper than ``TOLERANCE`` (they come down beside
    what they grasp, and brush what stands close). ``home`` (7,) is the end effector's pose at
    the arm's home, world frame."""

    def __init__(self, cell: Cell, *, margin: float = HAND_MARGIN) -> None:
        self.model, geometry = arm_geometry(cell)
        self.data = self.model.createData()
        revolute = [j for j in range(1, self.model.njoints)
                    if self.model.joints[j].shortname().startswith("JointModelR")]
        self._fingers = [self.model.joints[j].idx_q for j in range(1, self.model.njoints)
                         if j not in revolute]
        self._links = [g for g in geometry.geometryObjects if g.parentJoint >= revolute[-1]]
        for g in self._links:
            g.geometry.computeLocalAABB()
        self._ee = self.model.getFrameId(cell.robot.ee_link)
        self._in_ee: dict[int, list[tuple[str, coal.ShapeBase, pin.SE3]]] = {}   # per gap, mm
        self._parts = {name: [(_shape(p), _part_in_body(p), _radius(p)) for p in o.parts]
                       for name, o in cell.objects.items()}
        self._extent = {name: max(float(np.linalg.norm(at.translation)) + r for _, at, r in parts)
                        for name, parts in self._parts.items()}   # m, frame to farthest point
        self._reach = max(float(np.linalg.norm(at.act(shape.aabb_center))) + shape.aabb_radius
                          for gap in (0.0, cell.robot.gripper_max)
                          for _, shape, at in self._links_in_ee(gap))   # m, ee to farthest point
        self.margin = margin
        self._requests = []   # per link
        for g in self._links:
            request = coal.CollisionRequest()
            request.security_margin = margin if g.parentJoint == revolute[-1] else -TOLERANCE
            self._requests.append(request)
        self._result = coal.CollisionResult()
        q = pin.neutral(self.model)
        q[[self.model.joints[j].idx_q for j in revolute]] = cell.robot.home
        pin.framesForwardKinematics(self.model, self.data, q)
        self.home = pin.SE3ToXYZQUAT(pin.XYZQUATToSE3(np.asarray(cell.robot.base, float))
                                     * self.data.oMf[self._ee])

    def _links_in_ee(self, gap: float) -> list[tuple[str, coal.ShapeBase, pin.SE3]]:
        """The links' shapes and poses in the end effector's frame at finger gap ``gap`` (m)."""
        mm = round(1000 * gap)
        if mm not in self._in_ee:
            q = pin.neutral(self.model)
            for i in self._fingers:
                q[i] = np.clip(mm / 2000, self.model.lowerPositionLimit[i],
                               self.model.upperPositionLimit[i])
            pin.framesForwardKinematics(self.model, self.data, q)
            ee_inv = self.data.oMf[self._ee].inverse()
            self._in_ee[mm] = [(g.name.rsplit("_", 1)[0], g.geometry,
                                ee_inv * self.data.oMi[g.parentJoint] * g.placement)
                               for g in self._links]
        return self._in_ee[mm]

    def hit(self, ee: np.ndarray, gap: float, objects: Mapping[str, np.ndarray]
            ) -> Contact | None:
        """The first object of ``objects`` (name -> (7,) pose, world) that the hand at
        end-effector pose ``ee`` (7,, world) with finger gap ``gap`` (m) comes closer to than
        the link's margin, and the link; None if it passes them all. Only the shapes whose
        bounding spheres come that close are tested."""
        ee = np.asarray(ee, float)
        near = [n for n, pose in objects.items() if np.linalg.norm(np.asarray(pose[:3], float)
                - ee[:3]) <= self._reach + self._extent[n] + self.margin]
        if not near:
            return None
        world_ee = pin.XYZQUATToSE3(ee)
        links = [(link, shape, world_ee * in_ee) for link, shape, in_ee in self._links_in_ee(gap)]
        centres = np.array([at.act(shape.aabb_center) for _, shape, at in links])
        radii = np.array([shape.aabb_radius + r.security_margin
                          for (_, shape, _), r in zip(links, self._requests, strict=True)])
        for name in near:
            body = pin.XYZQUATToSE3(np.asarray(objects[name], float))
            for shape, in_body, radius in self._parts[name]:
                placed = body * in_body
                close = np.linalg.norm(centres - placed.translation, axis=1) <= radii + radius
                for k in np.flatnonzero(close):
                    link, link_shape, at = links[k]
                    self._result.clear()
                    if coal.collide(link_shape, _coal(at), shape, _coal(placed),
                                    self._requests[k], self._result):
                        return Contact(link, name)
        return None


def _radius(part) -> float:
    """m from a part's centre to its farthest point."""
    if part.kind == "box":
        return float(np.linalg.norm(part.size)) / 2
    return float(np.hypot(part.size[0], part.size[1] / 2))


def _coal(pose: pin.SE3) -> coal.Transform3s:
    return coal.Transform3s(pose.rotation, pose.translation)


def handled(cell: Cell, skill: Skill, objects: Mapping[str, np.ndarray]) -> set[str]:
    """The objects ``skill``'s fingers are meant to touch with the objects at ``objects`` (name
    -> (7,) pose, world): its own, what they rest on and what rests on them."""
    touched = set(skill.objects)
    for name in skill.objects:
        touched |= bodies_under(cell, objects[name][:3], objects, exclude=name)
    return touched | {o for o, under in resting_on(cell, objects).items() if under in skill.objects}


def keep_clear(collision: CollisionModel, cell: Cell, skill: Skill, state: CellState,
               free: Mapping[str, np.ndarray]) -> None:
    """Place ``state``'s objects in ``collision`` for a run of ``skill`` with free values
    ``free`` (name -> (3,) point or (1,) yaw): the arm is tested against every object but the
    skill's own, what they rest on and what rests on them (the fingers are meant to touch
    those); the object the hand holds (the skill's nearest the hand, if it grasps) moves with
    it and is tested against those objects too, but not against the fixtures or what it stands
    on or is put down on (under a position target)."""
    objects = state.objects
    touched = handled(cell, skill, objects)
    held = held_among(state, skill.objects)
    support = set(cell.fixtures)
    if held is not None:
        support |= bodies_under(cell, objects[held][:3], objects, exclude=held)
    for value in free.values():
        if held is not None and np.size(value) == 3:
            support |= bodies_under(cell, np.asarray(value, float), objects, exclude=held)
    collision.place(objects, ignore=touched, held=held, joints=state.joints,
                    gripper=state.gripper, support=support | touched)
