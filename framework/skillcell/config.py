"""Cell configs: one YAML file per workstation, checked against ``schemas/cell.schema.json``.

:func:`load_cell` refuses a bad config before anything starts, with the file, the field (a JSON
pointer), the value and what was expected. The result is a tree of frozen dataclasses; nothing in
``skillcell`` names a particular cell, object or skill.

Conventions: metres, radians; poses ``[x, y, z, qx, qy, qz, qw]`` in the world frame; an object at
``yaw`` in ``stance`` has orientation ``Rz(yaw) * stance``; a grasp is the pose of the gripper's
end-effector link (z = approach, y = finger axis) in the object frame.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from functools import cached_property
from pathlib import Path
from typing import Any
from xml.etree import ElementTree

import numpy as np
from scipy.spatial.transform import Rotation

from skillcell.errors import SkillcellError
from skillcell.parsing import MAX_NODES, SMALL_BYTES, check_tree, parse_yaml, read_bytes
from skillcell.schema import validate

UNIT_TOLERANCE = 1e-3  # |q| may differ from 1 by this much; the quaternion is then normalised
WORKSPACE_HEIGHT = 1.0  # m the default teleop workspace reaches above the lowest fixture top


@dataclass(frozen=True)
class Part:
    """A box (full sides ``size``) or cylinder (``size = (radius, length)``, axis z) in its body."""

    kind: str
    size: tuple[float, ...]
    at: np.ndarray          # (3,) m, in the body frame
    rotation: np.ndarray    # (4,) quaternion, in the body frame

    def points(self) -> np.ndarray:
        """(n, 3) points in the body frame whose convex hull is the part (cylinders: 2 x 32 rim);
        computed once, not to be modified."""
        return self._points

    @cached_property
    def _points(self) -> np.ndarray:
        if self.kind == "box":
            half = np.array(self.size) / 2
            local = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * half
        else:
            radius, length = self.size
            a = np.linspace(0, 2 * math.pi, 32, endpoint=False)
            rim = np.stack([radius * np.cos(a), radius * np.sin(a)], axis=1)
            ends = [np.c_[rim, np.full(32, z)] for z in (-length / 2, length / 2)]
            local = np.concatenate(ends)
        return Rotation.from_quat(self.rotation).apply(local) + self.at


@dataclass(frozen=True)
class Body:
    """A rigid body built from parts: a fixture (static, ``pose`` set) or an object."""

    name: str
    parts: tuple[Part, ...]
    color: tuple[float, ...] | None

    def points(self) -> np.ndarray:
        """(n, 3) hull points of all parts in the body frame; computed once, not to be modified."""
        return self._points

    @cached_property
    def _points(self) -> np.ndarray:
        return np.concatenate([p.points() for p in self.parts])

    def center_of_mass(self) -> np.ndarray:
        """(3,) centre of mass in the body frame (m), for a uniform density."""
        volumes = np.array([np.prod(p.size) if p.kind == "box" else math.pi * p.size[0] ** 2 * p.size[1]
                            for p in self.parts])
        return (volumes[:, None] * np.array([p.at for p in self.parts])).sum(axis=0) / volumes.sum()

    def extent_z(self, orientation: np.ndarray) -> tuple[float, float]:
        """Lowest and highest z of the body (m) relative to its frame origin, at ``orientation``."""
        z = Rotation.from_quat(orientation).apply(self.points())[:, 2]
        return float(z.min()), float(z.max())


@dataclass(frozen=True)
class Fixture(Body):
    pose: np.ndarray = field(default_factory=lambda: np.r_[0, 0, 0, 0, 0, 0, 1.0])

    def top(self) -> float:
        """Height (m, world) of the fixture's highest point: where regions on it lie."""
        return float(self.pose[2] + self.extent_z(self.pose[3:])[1])


@dataclass(frozen=True)
class Placement:
    """Resting on one of ``regions`` (chosen at random) in ``stance``, yaw in ``yaw`` (rad; relative
    to the supporting object's yaw on a region of an object)."""

    regions: tuple[str, ...]
    stance: str
    yaw: tuple[float, float] = (-math.pi, math.pi)


@dataclass(frozen=True)
class ObjectSpec(Body):
    mass: float = 0.1
    friction: float = 0.8
    stances: dict[str, np.ndarray] = field(default_factory=dict)   # name -> (4,) quaternion
    grasps: dict[str, np.ndarray] = field(default_factory=dict)    # name -> (7,) ee in object
    home: Placement | None = None
    symmetry: int = 1   # looks the same turned by 360/symmetry degrees about its own z axis

    def orientation(self, stance: str, yaw: float) -> np.ndarray:
        """Quaternion of the object resting in ``stance`` turned by ``yaw`` about world z."""
        return (Rotation.from_euler("z", yaw) * Rotation.from_quat(self.stances[stance])).as_quat()

    def rest_height(self, orientation: np.ndarray) -> float:
        """Height (m) of the object frame above the surface it rests on at ``orientation``."""
        return -self.extent_z(orientation)[0]


@dataclass(frozen=True)
class Region:
    """A rectangle on the top of a fixture (world x, y) or of an object (its yaw-turned frame)."""

    name: str
    surface: str   # fixture or object name
    x: tuple[float, float]
    y: tuple[float, float]
    height: float | None = None   # m, world: the surface on a fixture when not its top (a hole's floor)


@dataclass(frozen=True)
class FreeParameter:
    """A task parameter chosen by a planner: a position on one of ``regions``, or a yaw in ``range``."""

    name: str
    kind: str
    regions: tuple[str, ...] = ()
    range: tuple[float, float] | None = None


@dataclass(frozen=True)
class DemoSetup:
    """Where a demonstration starts: objects placed at random, then skills performed unrecorded."""

    start: dict[str, Placement] = field(default_factory=dict)
    after: tuple[str, ...] = ()


PRECEDING = "preceding"   # demo setups: from where every skill that can precede leaves the cell


def held_at_start(skill: Skill) -> str | None:
    """The object ``skill``'s script needs held when it starts (its first move carries it), or None
    for a script that starts with the hand empty."""
    for step in (skill.demo or {}).get("steps", []):
        move = step.get("move")
        if move:
            return move["carry"]["object"] if "carry" in move else None
    return None


def held_at_end(skill: Skill) -> str | None:
    """The object ``skill``'s script leaves held (its ``expect``), or None."""
    held = [o for o, e in (skill.demo or {}).get("expect", {}).items() if e.get("held")]
    return held[0] if held else None


def can_precede(before: Skill, skill: Skill) -> bool:
    """Whether ``before`` can be followed by ``skill`` in a demonstration: both scripted, the hand
    left as ``skill`` needs it, ``before`` with setups of its own and not ending at home (the arm
    where every other start of ``skill`` already has it)."""
    if before.name == skill.name or before.demo is None or skill.demo is None:
        return False
    if before.demo.get("setups") == PRECEDING:
        return False
    homes = any("home" in (st.get("move") or {}) for st in before.demo["steps"])
    return not homes and held_at_end(before) == held_at_start(skill)


@dataclass(frozen=True)
class Skill:
    name: str
    objects: tuple[str, ...]
    free: tuple[FreeParameter, ...]
    description: str = ""
    demo: dict[str, Any] | None = None   # the teleoperator's script, as validated; never learned from
    setups: tuple[DemoSetup, ...] = (DemoSetup(),)   # the script's random starts, used in turn
    precondition_components: int | None = None   # None: as many as the BIC prefers

    def setup(self, k: int) -> DemoSetup:
        """The setup of demonstration ``k`` (the setups in turn)."""
        return self.setups[k % len(self.setups)]

    def setup_index(self, rng: np.random.Generator) -> int:
        """A setup drawn from ``rng`` (which is left untouched when there is only one)."""
        return int(rng.integers(len(self.setups))) if len(self.setups) > 1 else 0


@dataclass(frozen=True)
class Limits:
    """Velocity, acceleration and jerk bounds: (7,) per joint (rad/s^k) or a scalar (gripper, m/s^k)."""

    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray


@dataclass(frozen=True)
class Robot:
    model: Path
    base: np.ndarray          # (7,) pose of the robot base in the world
    home: np.ndarray          # (7,) joint angles, rad
    ee_link: str
    hand_link: str
    ee_symmetry: int          # the same turned by 2 pi / ee_symmetry about the approach axis
    gripper_max: float        # m
    limits: Limits
    gripper_limits: Limits
    collision_check: bool = False   # the motion path refuses joint paths that hit a fixture
    hand_clearance: bool = False    # the hand keeps clear of what a skill does not touch


@dataclass(frozen=True)
class Perception:
    """What an emulated cell's camera adds to the object poses it observes: an isotropic Gaussian
    error of ``position_noise`` m std along each world axis, a turn by a rotation vector of
    ``angle_noise`` rad std per world axis, a lag of ``latency`` s; drawn under ``seed``."""

    position_noise: float = 0.0
    angle_noise: float = 0.0
    latency: float = 0.0
    seed: int = 0

    def exact(self) -> bool:
        """Whether the observed poses are the true ones (no noise, no latency)."""
        return self.position_noise == self.angle_noise == self.latency == 0

    def to_dict(self) -> dict[str, float]:
        return {"position_noise": self.position_noise, "angle_noise": self.angle_noise,
                "latency": self.latency, "seed": self.seed}

    def describe(self) -> str:
        """One line in the units a camera's sheet gives: mm, degrees, ms."""
        return (f"{1e3 * self.position_noise:.3g} mm, {math.degrees(self.angle_noise):.3g} deg, "
                f"{1e3 * self.latency:.3g} ms")


@dataclass(frozen=True)
class DriverConfig:
    plugin: str
    gui: bool
    control_rate_hz: float
    solver_iterations: int
    perception: Perception = Perception()


@dataclass(frozen=True)
class TeleopConfig:
    """What a teleoperation device may do (``cmd/teleop``): end-effector speeds ``max_linear``
    m/s and ``max_angular`` rad/s, the dead-man ``timeout`` s, and ``workspace`` (3, 2), the
    box [low, high] per world axis (m) the end effector is kept in."""

    max_linear: float
    max_angular: float
    timeout: float
    workspace: np.ndarray


@dataclass(frozen=True)
class WebConfig:
    """The operator's web page: ``watch_token``, watching it needs the cell's token too."""

    watch_token: bool = False


@dataclass(frozen=True)
class PlannerConfig:
    """The planner plugins: ``search`` makes training plans, ``online`` is learned from them."""

    search: str = "hybrid-search"
    online: str = "gtn"


@dataclass(frozen=True)
class TlsConfig:
    """A secured cell's certificates: ``certs`` holds ``ca.pem`` and ``<common name>.pem``,
    ``.key`` per identity; ``identities``: kernel, driver, recorder -> their common names."""

    certs: Path
    verify_name: bool
    identities: dict[str, str]


@dataclass(frozen=True)
class BusConfig:
    mode: str
    multicast_scouting: bool
    connect: tuple[str, ...]
    listen: tuple[str, ...]
    zenoh_config: Path | None = None   # a zenoh JSON5 file the sessions start from
    peer_listen: tuple[str, ...] = ()  # the endpoints of the peers other than the kernel
    operators: tuple[str, ...] = ()    # who may command; empty: anyone
    tls: TlsConfig | None = None       # a secured cell (mutual TLS, access control)


@dataclass(frozen=True)
class ProblemSpace:
    """How a task's problems are drawn: object -> the placements its initial and its goal pose are
    drawn from (one chosen at random). An object not in ``initial`` starts at home; one not in
    ``goal`` must end where it started."""

    initial: dict[str, tuple[Placement, ...]]
    goal: dict[str, tuple[Placement, ...]]


@dataclass(frozen=True)
class Cell:
    """A validated cell config."""

    name: str
    path: Path
    description: str
    robot: Robot
    driver: DriverConfig
    bus: BusConfig
    fixtures: dict[str, Fixture]
    objects: dict[str, ObjectSpec]
    regions: dict[str, Region]
    skills: dict[str, Skill]
    teleop: TeleopConfig
    problems: ProblemSpace | None = None
    planner: PlannerConfig = PlannerConfig()
    web: WebConfig = WebConfig()

    def precondition_components(self) -> dict[str, int]:
        """skill -> the components its config gives its precondition model (where it gives any)."""
        return {n: s.precondition_components for n, s in self.skills.items()
                if s.precondition_components is not None}

    def skill(self, name: str) -> Skill:
        try:
            return self.skills[name]
        except KeyError:
            raise SkillcellError(f"no skill {name!r} in this cell (it has {', '.join(self.skills)})",
                                 path=self.path) from None


def load_cell(path: str | Path) -> Cell:
    """Read, validate and build the cell config at ``path`` (YAML or JSON)."""
    path = Path(path)
    try:
        text = read_bytes(path, "cell config", SMALL_BYTES).decode("utf-8")
    except UnicodeDecodeError as e:
        raise SkillcellError(f"cannot read cell config ({e})", path=path) from None
    return build_cell(parse_yaml(text, path), path)


def build_cell(raw: Any, path: str | Path) -> Cell:
    """Validate a parsed config (``path`` names it in errors) and build the :class:`Cell`."""
    path = Path(path)
    check_tree(raw, path, max_nodes=MAX_NODES)   # finite numbers, bounded depth and size
    validate(raw, "cell", path=path)
    return _Builder(raw, path).cell()


def perception_of(raw: dict[str, Any]) -> Perception:
    """The :class:`Perception` of a ``driver/perception`` section (already validated)."""
    return Perception(**{k: float(v) for k, v in raw.items() if k != "seed"},
                      seed=int(raw.get("seed", 0)))


def with_perception(cell: Cell, raw: dict[str, Any], source: str) -> Cell:
    """``cell`` with the fields of ``raw`` (a ``driver/perception`` section, SI units) over its
    perception; ``source`` names where they came from (a command-line option) in a refusal."""
    merged = {**cell.driver.perception.to_dict(), **raw}
    validate(merged, "cell#perception", path=source, what="perception (m, rad, s):")
    return replace(cell, driver=replace(cell.driver, perception=perception_of(merged)))


class _Builder:
    """The checks a schema cannot express (names that refer to each other, unit quaternions)."""

    def __init__(self, raw: dict, path: Path) -> None:
        self.raw, self.path = raw, path

    def fail(self, message: str, field: str, value: Any = None) -> SkillcellError:
        return SkillcellError(message, path=self.path, field=field, value=value)

    def quat(self, q: list[float], field: str) -> np.ndarray:
        q = np.asarray(q, dtype=float)
        if abs(np.linalg.norm(q) - 1) > UNIT_TOLERANCE:
            raise self.fail(f"expected a unit quaternion [qx, qy, qz, qw] (norm {np.linalg.norm(q):.4f})",
                            field, q.tolist())
        return q / np.linalg.norm(q)

    def pose(self, p: list[float], field: str) -> np.ndarray:
        return np.r_[np.asarray(p[:3], dtype=float), self.quat(p[3:], field)]

    def range(self, r: list[float], field: str) -> tuple[float, float]:
        if r[0] > r[1]:
            raise self.fail("expected [low, high] with low <= high", field, r)
        return float(r[0]), float(r[1])

    def name_in(self, name: str, known: dict | set, what: str, field: str) -> str:
        if name not in known:
            listed = ", ".join(sorted(known)) or "none"
            raise self.fail(f"expected the name of a {what} (known: {listed})", field, name)
        return name

    def parts(self, raw_parts: list[dict], field: str) -> tuple[Part, ...]:
        out = []
        for i, p in enumerate(raw_parts):
            kind = "box" if "box" in p else "cylinder"
            out.append(Part(kind, tuple(float(s) for s in p[kind]), np.asarray(p.get("at", [0, 0, 0]), float),
                            self.quat(p.get("rotation", [0, 0, 0, 1]), f"{field}/{i}/rotation")))
        return tuple(out)

    def robot(self) -> Robot:
        r = self.raw["robot"]
        model = Path(r["model"])
        if not model.is_absolute():
            import pybullet_data

            candidates = [self.path.parent / model, Path(pybullet_data.getDataPath()) / model]
            model = next((c for c in candidates if c.is_file()), candidates[0])
        if not model.is_file():
            raise self.fail("robot model not found (looked next to the config and in pybullet_data)",
                            "/robot/model", r["model"])
        links, limits = _urdf_links_and_limits(model, r["model"], self.path)
        for key in ("ee_link", "hand_link"):
            self.name_in(r[key], links, f"link of {model.name}", f"/robot/{key}")
        home = np.asarray(r["home"], float)
        for j, (q, (lo, hi)) in enumerate(zip(home, limits, strict=False)):
            if not lo <= q <= hi:
                raise self.fail(f"expected a joint angle within the URDF's limits [{lo}, {hi}] rad",
                                f"/robot/home/{j}", q)
        if len(limits) != 7:
            raise self.fail(f"expected a URDF with 7 revolute arm joints, found {len(limits)}",
                            "/robot/model", r["model"])
        return Robot(model.resolve(), self.pose(r["base"], "/robot/base"), home,
                     r["ee_link"], r["hand_link"], int(r.get("ee_symmetry", 1)),
                     float(r.get("gripper_max", 0.08)), _limits(r["limits"]), _limits(r["gripper_limits"]),
                     bool(r.get("collision_check", False)), bool(r.get("hand_clearance", False)))

    def cell(self) -> Cell:
        raw = self.raw
        fixtures: dict[str, Fixture] = {}
        objects: dict[str, ObjectSpec] = {}
        for kind, items in (("fixtures", raw["fixtures"]), ("objects", raw["objects"])):
            for i, b in enumerate(items):
                f = f"/{kind}/{i}"
                if b["name"] in fixtures or b["name"] in objects:
                    raise self.fail("expected a name no other fixture or object has", f"{f}/name", b["name"])
                parts = self.parts(b["parts"], f"{f}/parts")
                color = tuple(b["color"]) if "color" in b else None
                if kind == "fixtures":
                    fixtures[b["name"]] = Fixture(b["name"], parts, color, self.pose(b["pose"], f"{f}/pose"))
                    continue
                stances = {k: self.quat(q, f"{f}/stances/{k}") for k, q in b["stances"].items()}
                grasps = {k: self.pose(g, f"{f}/grasps/{k}") for k, g in b["grasps"].items()}
                objects[b["name"]] = ObjectSpec(b["name"], parts, color, float(b["mass"]),
                                                float(b.get("friction", 0.8)), stances, grasps, None,
                                                int(b.get("symmetry", 1)))
        regions = {}
        for name, r in raw.get("regions", {}).items():
            f = f"/regions/{name}"
            self.name_in(r["surface"], fixtures.keys() | objects.keys(), "fixture or object", f"{f}/surface")
            if "height" in r and r["surface"] not in fixtures:
                raise self.fail("expected no height on a region of an object (it moves with the object)",
                                f"{f}/height", r["height"])
            regions[name] = Region(name, r["surface"], self.range(r["x"], f"{f}/x"),
                                   self.range(r["y"], f"{f}/y"), r.get("height"))
        for i, b in enumerate(raw["objects"]):
            objects[b["name"]] = replace(objects[b["name"]], home=self.placement(
                b["home"], objects[b["name"]], regions, f"/objects/{i}/home"))
        skills = self.skills(objects, regions)
        bus = raw.get("bus", {})
        d = raw["driver"]
        return Cell(
            name=raw["name"], path=self.path, description=raw.get("description", ""), robot=self.robot(),
            driver=DriverConfig(d["plugin"], bool(d.get("gui", False)), float(d.get("control_rate_hz", 1000)),
                                int(d.get("solver_iterations", 50)),
                                perception_of(d.get("perception", {}))),
            bus=self.bus(bus),
            fixtures=fixtures, objects=objects, regions=regions, skills=skills,
            problems=self.problems(objects, regions),
            planner=PlannerConfig(**raw.get("planner", {})),
            web=WebConfig(bool(raw.get("web", {}).get("watch_token", False))),
            teleop=self.teleop(raw.get("teleop", {}), fixtures))

    def teleop(self, t: dict[str, Any], fixtures: dict[str, Fixture]) -> TeleopConfig:
        """The teleop section; the default workspace spans the fixtures' footprint, from the
        lowest fixture top up ``WORKSPACE_HEIGHT`` m."""
        if "workspace" in t:
            box = np.array([self.range(t["workspace"][a], f"/teleop/workspace/{a}")
                            for a in "xyz"])
        else:
            xy = np.concatenate([Rotation.from_quat(f.pose[3:]).apply(f.points())[:, :2]
                                 + f.pose[:2] for f in fixtures.values()])
            floor = min(f.top() for f in fixtures.values())
            box = np.array([[xy[:, 0].min(), xy[:, 0].max()], [xy[:, 1].min(), xy[:, 1].max()],
                            [floor, floor + WORKSPACE_HEIGHT]])
        return TeleopConfig(float(t.get("max_linear", 0.25)), float(t.get("max_angular", 1.0)),
                            float(t.get("timeout", 0.2)), box)

    def bus(self, bus: dict[str, Any]) -> BusConfig:
        extra = None
        if "zenoh_config" in bus:
            extra = (self.path.parent / bus["zenoh_config"]).resolve()
            if not extra.is_file():
                raise self.fail("expected an existing zenoh config file (relative to the cell config)",
                                "/bus/zenoh_config", bus["zenoh_config"])
        return BusConfig(bus.get("mode", "peer"), bool(bus.get("multicast_scouting", False)),
                         tuple(bus.get("connect", [])), tuple(bus.get("listen", [])), extra,
                         tuple(bus.get("peer_listen", [])), tuple(bus.get("operators", [])),
                         self.tls(bus))

    def tls(self, bus: dict[str, Any]) -> TlsConfig | None:
        """A secured cell: tls/ endpoints only, operators named, one role per identity."""
        if "tls" not in bus:
            return None
        for key in ("listen", "peer_listen", "connect"):
            for i, endpoint in enumerate(bus.get(key, [])):
                if not endpoint.startswith("tls/"):
                    raise self.fail("expected a tls/ endpoint in a secured cell (bus.tls is set)",
                                    f"/bus/{key}/{i}", endpoint)
        if not bus.get("operators"):
            raise self.fail("expected the operators who may command a secured cell",
                            "/bus/operators", bus.get("operators"))
        given = bus["tls"].get("identities", {})
        identities = {r: given.get(r, f"{r}.{self.raw['name']}")
                      for r in ("kernel", "driver", "recorder")}
        seen = dict.fromkeys(bus["operators"], "/bus/operators")
        for role, name in identities.items():
            if name in seen:
                raise self.fail(f"expected an identity of its own (it is also in {seen[name]})",
                                f"/bus/tls/identities/{role}", name)
            seen[name] = f"/bus/tls/identities/{role}"
        return TlsConfig((self.path.parent / bus["tls"]["certs"]).resolve(),
                         bool(bus["tls"].get("verify_name", True)), identities)

    def problems(self, objects: dict[str, ObjectSpec], regions: dict[str, Region]) -> ProblemSpace | None:
        raw = self.raw.get("problems")
        if raw is None:
            return None
        space = {}
        for part in ("initial", "goal"):
            space[part] = {}
            for name, placements in raw[part].items():
                f = f"/problems/{part}/{name}"
                self.name_in(name, objects, "object", f)
                space[part][name] = tuple(self.placement(p, objects[name], regions, f"{f}/{i}")
                                          for i, p in enumerate(placements))
        return ProblemSpace(space["initial"], space["goal"])

    def regions(self, names: str | list[str], regions: dict, field: str) -> tuple[str, ...]:
        listed = isinstance(names, list)
        names = names if listed else [names]
        for j, name in enumerate(names):
            self.name_in(name, regions, "region", f"{field}/{j}" if listed else field)
        return tuple(names)

    def placement(self, p: dict, obj: ObjectSpec, regions: dict, field: str) -> Placement:
        names = self.regions(p["region"], regions, f"{field}/region")
        for name in names:
            if regions[name].surface == obj.name:
                raise self.fail("an object cannot rest on a region of itself", f"{field}/region", name)
        self.name_in(p["stance"], obj.stances, f"stance of {obj.name}", f"{field}/stance")
        yaw = p.get("yaw", [-math.pi, math.pi])
        return Placement(names, p["stance"], self.range(yaw, f"{field}/yaw"))

    def skills(self, objects: dict[str, ObjectSpec], regions: dict[str, Region]) -> dict[str, Skill]:
        skills: dict[str, Skill] = {}
        raw_skills = self.raw["skills"]
        names = {s["name"]: s for s in raw_skills}   # the raw skill of each name
        for i, s in enumerate(raw_skills):
            f = f"/skills/{i}"
            if s["name"] in skills:
                raise self.fail("expected a skill name used once", f"{f}/name", s["name"])
            for j, o in enumerate(s["objects"]):
                self.name_in(o, objects, "object", f"{f}/objects/{j}")
            free = []
            for j, p in enumerate(s.get("free", [])):
                if any(q.name == p["name"] for q in free):
                    raise self.fail("expected a free parameter name used once", f"{f}/free/{j}/name",
                                    p["name"])
                if p["kind"] == "position":
                    on = self.regions(p["region"], regions, f"{f}/free/{j}/region")
                    free.append(FreeParameter(p["name"], "position", regions=on))
                else:
                    yaw_range = self.range(p["range"], f"{f}/free/{j}/range")
                    free.append(FreeParameter(p["name"], "yaw", range=yaw_range))
            setups = (DemoSetup(),)
            if "demo" in s and s["demo"].get("setups") != PRECEDING:
                setups = tuple(self.setup(raw, objects, regions, names, s["name"], g)
                               for raw, g in self.setup_fields(s["demo"], f"{f}/demo"))
            skill = Skill(s["name"], tuple(s["objects"]), tuple(free), s.get("description", ""),
                          s.get("demo"), setups, s.get("precondition", {}).get("components"))
            if skill.demo is not None:
                self.demo(skill, objects, regions, names, f"{f}/demo")
            skills[skill.name] = skill
        self.no_cycles(skills)
        for i, s in enumerate(raw_skills):
            if s.get("demo", {}).get("setups") == PRECEDING:
                skills[s["name"]] = replace(skills[s["name"]], setups=self.preceding(
                    skills[s["name"]], skills, f"/skills/{i}/demo/setups"))
        self.no_cycles(skills)   # again, through the derived setups
        return skills

    def preceding(self, skill: Skill, skills: dict[str, Skill], f: str) -> tuple[DemoSetup, ...]:
        """The setups of a script that starts from wherever a skill that can precede it leaves the
        arm and the objects: each setup of each such skill (config order), followed by it."""
        out = tuple(DemoSetup(setup.start, (*setup.after, p.name))
                    for p in skills.values() if can_precede(p, skill) for setup in p.setups)
        if not out:
            raise self.fail("expected at least one skill that can precede this one (one with a "
                            "demo script that leaves the hand as this one needs it)", f, PRECEDING)
        return out

    @staticmethod
    def setup_fields(demo: dict, f: str) -> list[tuple[dict, str]]:
        """The raw setups of a demo script with their fields: its ``setups``, else the script itself."""
        if demo.get("setups") == PRECEDING:
            return []   # derived from the other skills' setups once they are built
        if "setups" in demo:
            return [(raw, f"{f}/setups/{i}") for i, raw in enumerate(demo["setups"])]
        return [(demo, f)]

    def setup(self, raw: dict, objects: dict, regions: dict, skill_names: dict[str, dict],
              skill: str, f: str) -> DemoSetup:
        start = {name: self.placement(p, objects[self.name_in(name, objects, "object", f"{f}/start/{name}")],
                                      regions, f"{f}/start/{name}")
                 for name, p in raw.get("start", {}).items()}
        for j, a in enumerate(raw.get("after", [])):
            # the others, worked out only for a refusal
            others = skill_names.keys() - {skill} if a == skill else skill_names
            self.name_in(a, others, "skill other than this one", f"{f}/after/{j}")
            if "demo" not in skill_names[a]:
                raise self.fail("expected a skill with a demo script to perform first", f"{f}/after/{j}", a)
        return DemoSetup(start, tuple(raw.get("after", [])))

    def demo(self, skill: Skill, objects: dict, regions: dict, skill_names: dict[str, dict],
             f: str) -> None:
        demo = skill.demo
        free = {p.name: p for p in skill.free}
        used = set()
        for j, step in enumerate(demo["steps"]):
            move = step.get("move", {})
            g = f"{f}/steps/{j}/move"
            if "grasp" in move:
                o, grasp = move["grasp"]
                self.name_in(o, objects, "object", f"{g}/grasp/0")
                self.name_in(o, set(skill.objects), f"object {skill.name} involves", f"{g}/grasp/0")
                self.name_in(grasp, objects[o].grasps, f"grasp of {o}", f"{g}/grasp/1")
            kinds = [k for k in ("grasp", "lift", "retreat", "carry", "home") if k in move]
            if len(kinds) > 1:
                raise self.fail(f"expected one kind of move, got {' and '.join(kinds)}", g)
            if move and not kinds:
                raise self.fail("expected one of grasp, lift, retreat, carry, home", g)
            if "carry" in move:
                c = move["carry"]
                self.name_in(c["object"], objects, "object", f"{g}/carry/object")
                self.name_in(c["object"], set(skill.objects), f"object {skill.name} involves",
                             f"{g}/carry/object")
                used.update(c.get(k) for k in ("position", "yaw"))
                if "onto" in c:
                    self.name_in(c["onto"], regions, "region", f"{g}/carry/onto")
                    if regions[c["onto"]].surface == c["object"]:
                        raise self.fail("an object cannot be carried onto a region of itself",
                                        f"{g}/carry/onto", c["onto"])
                for key, kind in (("position", "position"), ("yaw", "yaw")):
                    value = c.get(key, "keep")
                    if value != "keep" and (value not in free or free[value].kind != kind):
                        raise self.fail(f"expected 'keep' or a free {kind} parameter of {skill.name}",
                                        f"{g}/carry/{key}", value)
                stance = c.get("stance", "keep")
                if stance != "keep":
                    self.name_in(stance, objects[c["object"]].stances, f"stance of {c['object']}",
                                 f"{g}/carry/stance")
        for j, p in enumerate(skill.free):
            if p.name not in used:
                raise self.fail("expected the demo script to carry an object to this free parameter",
                                f"{f.rsplit('/demo', 1)[0]}/free/{j}/name", p.name)
        for name, e in demo.get("expect", {}).items():
            g = f"{f}/expect/{name}"
            self.name_in(name, objects, "object", g)
            if "stance" in e:
                self.name_in(e["stance"], objects[name].stances, f"stance of {name}", f"{g}/stance")
            if "region" in e:
                self.name_in(e["region"], regions, "region", f"{g}/region")
            for key in ("position", "yaw"):
                if key in e and (e[key] not in free or free[e[key]].kind != key):
                    raise self.fail(f"expected a free {key} parameter of {skill.name}", f"{g}/{key}", e[key])

    def no_cycles(self, skills: dict[str, Skill]) -> None:
        """Refuse a cycle in the skills' demonstration prerequisites (``after``), naming the entry
        that closes it: a depth-first search that visits each skill and entry once, iteratively
        (a chain of prerequisites may be longer than Python's recursion limit)."""
        index = {s["name"]: i for i, s in enumerate(self.raw["skills"])}

        def entries(name: str) -> Iterator[tuple[str, str]]:
            demo = skills[name].demo or {}
            f = f"/skills/{index[name]}/demo"
            if demo.get("setups") == PRECEDING:   # derived: the field is the `setups` that asks
                for setup in skills[name].setups:
                    for a in setup.after:
                        yield f"{f}/setups", a
                return
            for raw, g in self.setup_fields(demo, f):
                for j, a in enumerate(raw.get("after", [])):
                    yield f"{g}/after/{j}", a

        done: set[str] = set()
        for root in (name for name in skills if name not in done):
            trail, pending = [root], [entries(root)]   # the path searched, and what is left of it
            on_trail = {root}
            while pending:
                field, a = next(pending[-1], (None, None))
                if field is None:
                    on_trail.discard(trail[-1])
                    done.add(trail.pop())
                    pending.pop()
                elif a in on_trail:
                    cycle = " -> ".join(trail[trail.index(a):] + [a])
                    raise self.fail(f"demonstration prerequisites form a cycle: {cycle}", field, a)
                elif a not in done:
                    trail.append(a)
                    on_trail.add(a)
                    pending.append(entries(a))


def _urdf_links_and_limits(model: Path, given: str,
                           config: Path) -> tuple[set[str], list[tuple[float, float]]]:
    """Link names and the position limits (rad) of the revolute joints of a URDF."""
    try:
        root = ElementTree.parse(model).getroot()
    except (OSError, ElementTree.ParseError) as e:
        raise SkillcellError(f"robot model is not a readable URDF ({e})", path=config,
                             field="/robot/model", value=given) from None
    limits = []
    for joint in root.iter("joint"):
        limit = joint.find("limit")
        if joint.get("type") == "revolute" and limit is not None:
            limits.append((float(limit.get("lower", "-inf")), float(limit.get("upper", "inf"))))
    return {link.get("name") for link in root.iter("link")}, limits


def _limits(raw: dict) -> Limits:
    return Limits(*(np.asarray(raw[k], dtype=float) for k in ("velocity", "acceleration", "jerk")))
