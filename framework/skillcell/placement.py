"""Where objects can rest: surfaces, rest poses, stance recognition and random placements.

Shared by the demonstrator, the problem generator and the goal tests. All in the world frame;
poses ``(7,)`` ``[x, y, z, qx, qy, qz, qw]``, m and rad. An object's orientation in a stance is
``Rz(yaw) * stance``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache

import numpy as np
from scipy.spatial import ConvexHull
from scipy.spatial.transform import Rotation

from skillcell.config import Cell, ObjectSpec, Placement, Region
from skillcell.errors import SkillcellError
from skillcell.models.frames import normalize_quaternion, rotation_matrix

STANCE_TOLERANCE = math.radians(10)   # an object is in a stance when its tilt from it is below this
MAX_TRIES = 200                       # random placements drawn before giving up
TIE = 1e-6                            # rad: tilts closer than this are equal
SUPPORT_GAP = 0.01                    # m: an object this close above another's top rests on it
CLEARANCE = 0.01                      # m between objects put down side by side


class PlacementFailed(SkillcellError):
    """No rest pose clear of the other objects was found in a region (it may be too small)."""


@dataclass(frozen=True)
class Stance:
    name: str | None    # None when the object is in none of its stances (tilted)
    yaw: float          # rad, in (-pi, pi]
    tilt: float         # rad between the object's and the stance's up axes


def wrap(angle: float) -> float:
    """``angle`` wrapped to (-pi, pi]."""
    return float(math.pi - (math.pi - angle) % (2 * math.pi))


def round_about_z(obj: ObjectSpec) -> bool:
    """Whether ``obj`` looks the same turned by any angle about its own z axis: every part a
    cylinder on that axis (a pin)."""
    if any(part.kind != "cylinder" for part in obj.parts):   # first: the goal test asks often
        return False
    for part in obj.parts:
        axis = Rotation.from_quat(part.rotation).apply([0.0, 0.0, 1.0])
        if abs(abs(axis[2]) - 1) > 1e-6 or np.abs(part.at[:2]).max() > 1e-6:
            return False
    return True


def stance_of(obj: ObjectSpec, pose: np.ndarray) -> Stance:
    """The stance ``obj`` is in at ``pose`` and its yaw, or ``name=None`` if it is tilted."""
    best = nearest_stance(obj, pose)
    return best if best.tilt <= STANCE_TOLERANCE else Stance(None, best.yaw, best.tilt)


def nearest_stance(obj: ObjectSpec, pose: np.ndarray) -> Stance:
    """The stance ``obj`` at ``pose`` is least tilted from, its yaw, and that tilt however
    large."""
    names, turns = _stance_turns(obj.symmetry, tuple((n, tuple(q)) for n, q in obj.stances.items()))
    m = rotation_matrix(normalize_quaternion(pose[3:])) @ turns   # Rz(yaw) where the object is in that stance
    tilts = np.arccos(np.clip(m[:, 2, 2], -1.0, 1.0))
    i = int(np.argmax(tilts <= tilts.min() + TIE))   # a symmetric object's turns tie: keep the first
    return Stance(names[i], wrap(math.atan2(m[i, 1, 0], m[i, 0, 0])), float(tilts[i]))


@cache
def _stance_turns(symmetry: int, stances: tuple[tuple[str, tuple[float, ...]], ...]
                  ) -> tuple[tuple[str, ...], np.ndarray]:
    """For each turn of the object about its own axis and each stance: the stance's name and the
    rotation (3, 3) that takes the object's orientation to a pure yaw if it is in that stance."""
    names, turns = [], []
    for k in range(symmetry):
        own = Rotation.from_euler("z", 2 * math.pi * k / symmetry)
        for name, q in stances:
            names.append(name)
            turns.append((own * Rotation.from_quat(q).inv()).as_matrix())
    return tuple(names), np.array(turns)


def surface_height(cell: Cell, region: Region, poses: dict[str, np.ndarray]) -> float:
    """Height (m) of the top of the fixture or object ``region`` lies on."""
    if region.surface in cell.fixtures:
        return cell.fixtures[region.surface].top() if region.height is None else region.height
    pose = poses[region.surface]
    return float(pose[2] + cell.objects[region.surface].extent_z(pose[3:])[1])


def surface_yaw(cell: Cell, region: Region, poses: dict[str, np.ndarray]) -> float:
    """Yaw (rad) of the frame ``region`` is given in: 0 on a fixture, the object's on an object."""
    if region.surface in cell.fixtures:
        return 0.0
    return stance_of(cell.objects[region.surface], poses[region.surface]).yaw


def region_to_world(cell: Cell, region: Region, xy: np.ndarray, poses: dict[str, np.ndarray]) -> np.ndarray:
    """(3,) world point of region coordinates ``xy`` (2,), on the surface."""
    z = surface_height(cell, region, poses)
    if region.surface in cell.fixtures:
        return np.r_[xy, z]
    pose = poses[region.surface]
    yaw = surface_yaw(cell, region, poses)
    c, s = math.cos(yaw), math.sin(yaw)
    return np.r_[pose[0] + c * xy[0] - s * xy[1], pose[1] + s * xy[0] + c * xy[1], z]


def in_region(cell: Cell, region: Region, point: np.ndarray, poses: dict[str, np.ndarray],
              margin: float = 0.0) -> bool:
    """Whether the world point's x, y lie in ``region`` (grown by ``margin`` m)."""
    if region.surface in cell.fixtures:
        local = point[:2]
    else:
        pose = poses[region.surface]
        yaw = surface_yaw(cell, region, poses)
        c, s = math.cos(yaw), math.sin(yaw)
        d = point[:2] - pose[:2]
        local = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])
    return bool(region.x[0] - margin <= local[0] <= region.x[1] + margin
                and region.y[0] - margin <= local[1] <= region.y[1] + margin)


def rest_pose(obj: ObjectSpec, point: np.ndarray, stance: str, yaw: float, height: float = 0.0) -> np.ndarray:
    """(7,) pose of ``obj`` resting in ``stance`` at ``yaw`` on the surface point ``point`` (3,),
    raised by ``height`` m."""
    q = obj.orientation(stance, yaw)
    return np.r_[point[0], point[1], point[2] + obj.rest_height(q) + height, q]


def _bounds(cell: Cell, poses: dict[str, np.ndarray], exclude: str = ""
            ) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """(name, lowest corner (3,), highest corner (3,)) of the world-aligned box around each
    fixture and each object at ``poses`` but ``exclude``, m."""
    bodies = [(n, f, f.pose) for n, f in cell.fixtures.items()]
    bodies += [(n, cell.objects[n], p) for n, p in poses.items() if n != exclude]
    out = []
    for name, body, pose in bodies:
        hull = body.points() @ rotation_matrix(normalize_quaternion(pose[3:])).T + pose[:3]
        out.append((name, hull.min(axis=0), hull.max(axis=0)))
    return out


def surface_below(cell: Cell, point: np.ndarray, poses: dict[str, np.ndarray], exclude: str = "") -> float:
    """Height (m) of the highest fixture or object top under the world point's x, y (0 if none),
    ignoring object ``exclude`` (for example the one being carried)."""
    best = 0.0
    for _, lo, hi in _bounds(cell, poses, exclude):
        if lo[0] <= point[0] <= hi[0] and lo[1] <= point[1] <= hi[1] and hi[2] <= point[2] + 1e-6:
            best = max(best, float(hi[2]))
    return best


def bodies_under(cell: Cell, point: np.ndarray, poses: dict[str, np.ndarray],
                 exclude: str = "") -> set[str]:
    """The fixtures and objects (at ``poses``, but ``exclude``) whose top is at most the world
    point's height and whose extent covers its x, y: what something put down there rests on."""
    return {name for name, lo, hi in _bounds(cell, poses, exclude)
            if lo[0] <= point[0] <= hi[0] and lo[1] <= point[1] <= hi[1]
            and hi[2] <= point[2] + SUPPORT_GAP}


def resting_on(cell: Cell, poses: dict[str, np.ndarray]) -> dict[str, str]:
    """object -> the object it rests on (its bottom within ``SUPPORT_GAP`` m of that object's top,
    its origin's x, y inside that object's hull), for the objects that rest on another."""
    hulls = {n: cell.objects[n].points() @ rotation_matrix(normalize_quaternion(p[3:])).T + p[:3]
             for n, p in poses.items()}
    out = {}
    for name, pose in poses.items():
        bottom = float(hulls[name][:, 2].min())
        for other, hull in hulls.items():
            lo, hi = hull.min(axis=0), hull.max(axis=0)
            if (other != name and abs(bottom - hi[2]) <= SUPPORT_GAP
                    and lo[0] <= pose[0] <= hi[0] and lo[1] <= pose[1] <= hi[1]):
                out[name] = other
                break
    return out


def crowding(cell: Cell, name: str, point: np.ndarray, poses: dict[str, np.ndarray],
             clearance: float = CLEARANCE) -> list[str]:
    """The objects that object ``name``, put down at the surface point ``point`` (3,) as it is
    turned now (``poses[name]``), would crowd: their footprints (the convex hulls of the bodies
    seen from above) come closer than ``clearance`` m, and they are not under the point (what it
    is put on, and what that rests on)."""
    mine = _outline(cell.objects[name], poses[name][3:])[0] + point[:2]
    out = []
    for other, pose in poses.items():
        if other == name:
            continue
        outline, lo, hi = _outline(cell.objects[other], pose[3:])
        lo, hi = lo + pose[:3], hi + pose[:3]
        under = (hi[2] <= point[2] + SUPPORT_GAP and lo[0] <= point[0] <= hi[0]
                 and lo[1] <= point[1] <= hi[1])
        if under or (np.maximum(lo[:2] - mine.max(axis=0), mine.min(axis=0) - hi[:2])
                     >= clearance).any():   # their boxes seen from above are apart already
            continue
        if _apart(mine, outline + pose[:2]) < clearance:
            out.append(other)
    return out


_OUTLINES: dict[tuple[int, bytes], tuple[ObjectSpec, tuple[np.ndarray, np.ndarray, np.ndarray]]] = {}
OUTLINES_KEPT = 4096   # orientations whose outline is kept, for every object together


def _outline(obj: ObjectSpec, orientation: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`footprint` and the bounding box's corners (3,) of the body turned by
    ``orientation`` (relative to its frame origin, m), kept for orientations seen before."""
    key = (id(obj), np.asarray(orientation, float).tobytes())
    kept = _OUTLINES.get(key)
    if kept is not None and kept[0] is obj:
        return kept[1]
    points = obj.points() @ rotation_matrix(normalize_quaternion(orientation)).T
    xy = points[:, :2]
    shape = (xy[ConvexHull(xy).vertices], points.min(axis=0), points.max(axis=0))
    if len(_OUTLINES) >= OUTLINES_KEPT:
        _OUTLINES.clear()
    _OUTLINES[key] = (obj, shape)
    return shape


def in_the_way(cell: Cell, name: str, pose: np.ndarray, poses: dict[str, np.ndarray]) -> list[str]:
    """The objects of ``poses`` that object ``name`` at rest at ``pose`` (7,) would crowd
    (:func:`crowding` at the point under its bottom)."""
    bottom = np.r_[pose[:2], pose[2] + cell.objects[name].extent_z(pose[3:])[0]]
    return crowding(cell, name, bottom, {**poses, name: pose})


def footprint(obj: ObjectSpec, orientation: np.ndarray) -> np.ndarray:
    """(n, 2) vertices, counter-clockwise, of the object's outline seen from above at
    ``orientation`` (x, y relative to its frame origin, m)."""
    return _outline(obj, orientation)[0].copy()


def _apart(a: np.ndarray, b: np.ndarray) -> float:
    """The widest gap (m) between convex polygons ``a`` and ``b`` (n, 2) along an edge normal of
    either; negative when they overlap (separating axes)."""
    best = -np.inf
    for poly in (a, b):
        edges = np.roll(poly, -1, axis=0) - poly
        normals = np.c_[edges[:, 1], -edges[:, 0]] / np.linalg.norm(edges, axis=1)[:, None]
        pa, pb = a @ normals.T, b @ normals.T
        gaps = np.maximum(pb.min(axis=0) - pa.max(axis=0), pa.min(axis=0) - pb.max(axis=0))
        best = max(best, float(gaps.max()))
    return best


def footprint_radius(obj: ObjectSpec) -> float:
    """Radius (m) of a vertical cylinder about the object frame holding it in any orientation."""
    return float(np.linalg.norm(obj.points(), axis=1).max())


def sample_placements(rng: np.random.Generator, cell: Cell, wanted: dict[str, Placement],
                      clearance: float = 0.01) -> dict[str, np.ndarray]:
    """Random rest poses for the objects in ``wanted`` at their placement, the others at home (see
    :func:`home_placements`); objects on the same surface keep ``clearance`` m apart.

    Objects at home are placed first, objects resting on a region of another object after it.
    """
    chosen = {}
    for name, obj in cell.objects.items():
        p = wanted.get(name, obj.home)
        at = p.regions[rng.integers(len(p.regions))] if name in wanted else p.regions[0]
        chosen[name] = (p, cell.regions[at])
    poses: dict[str, np.ndarray] = {}
    while len(poses) < len(chosen):
        ready = sorted((n for n, (_, r) in chosen.items() if n not in poses
                        and (r.surface in cell.fixtures or r.surface in poses)),
                       key=lambda n: n in wanted)   # objects at home first: they cannot move aside
        if not ready:
            raise SkillcellError("objects are placed on each other in a circle: "
                                 + ", ".join(f"{n} on {r.surface}" for n, (_, r) in chosen.items()
                                             if n not in poses), path=cell.path)
        for name in ready:
            if name in wanted:
                poses[name] = _place(rng, cell, name, *chosen[name], poses, chosen, clearance)
            else:
                poses[name] = _home(cell, name, poses)
    return poses


def _place(rng: np.random.Generator, cell: Cell, name: str, p: Placement, region: Region,
           poses: dict[str, np.ndarray], chosen: dict, clearance: float) -> np.ndarray:
    obj = cell.objects[name]
    turn = surface_yaw(cell, region, poses)
    for _ in range(MAX_TRIES):
        xy = np.array([rng.uniform(*region.x), rng.uniform(*region.y)])
        pose = rest_pose(obj, region_to_world(cell, region, xy, poses), p.stance, turn + rng.uniform(*p.yaw))
        if all(np.linalg.norm(pose[:2] - other[:2]) > footprint_radius(obj)
               + footprint_radius(cell.objects[n]) + clearance
               for n, other in poses.items() if chosen[n][1].surface == region.surface):
            return pose
    raise PlacementFailed(f"cannot place {name} on region {region.name} clear of the other objects "
                         f"in {MAX_TRIES} tries: the region is too small", path=cell.path,
                         field=f"/regions/{region.name}")


def home_placements(cell: Cell) -> dict[str, np.ndarray]:
    """Each object at its home: the centre of its (first) home region, the middle of its yaw range."""
    return sample_placements(np.random.default_rng(0), cell, {})   # asks for nothing: draws nothing


def _home(cell: Cell, name: str, poses: dict[str, np.ndarray]) -> np.ndarray:
    obj = cell.objects[name]
    region = cell.regions[obj.home.regions[0]]
    xy = np.array([sum(region.x) / 2, sum(region.y) / 2])
    point = region_to_world(cell, region, xy, poses)
    return rest_pose(obj, point, obj.home.stance, surface_yaw(cell, region, poses) + sum(obj.home.yaw) / 2)
