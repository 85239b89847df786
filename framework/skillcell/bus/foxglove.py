"""The cell in Foxglove's well-known schemas, for its 3D panel: the arm's links, the fixtures and
the objects as ``foxglove.FrameTransforms`` (topic ``/tf``, parent frame ``world``), their shapes
as ``foxglove.SceneUpdate`` (topic ``/scene``: boxes and cylinders from the config's parts, the
arm's URDF meshes by ``file://`` URL). Schemas: ``schemas/foxglove.*.schema.json``, the JSON
Schemas of the npm package ``@foxglove/schemas`` 2.1.0 (MIT)."""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Any

from skillcell.config import Body, Cell
from skillcell.execution.links import ArmPoses, urdf_meshes

TF_TOPIC, SCENE_TOPIC = "/tf", "/scene"
TF_SCHEMA, SCENE_SCHEMA = "foxglove.FrameTransforms", "foxglove.SceneUpdate"
WORLD = "world"
ENTITY_PARTS = ("metadata", "arrows", "cubes", "spheres", "cylinders", "lines", "triangles",
                "texts", "models")


def _time(t_ns: int) -> dict[str, int]:
    return {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000}


def _pose(p: list[float]) -> dict[str, dict[str, float]]:
    return {"position": dict(zip("xyz", p[:3], strict=True)),
            "orientation": dict(zip("xyzw", p[3:], strict=True))}


def _transform(t_ns: int, child: str, p: list[float]) -> dict[str, Any]:
    return {"timestamp": _time(t_ns), "parent_frame_id": WORLD, "child_frame_id": child,
            "translation": dict(zip("xyz", p[:3], strict=True)),
            "rotation": dict(zip("xyzw", p[3:], strict=True))}


def _color(body: Body) -> dict[str, float]:
    return dict(zip("rgba", body.color or (0.6, 0.6, 0.6, 1), strict=True))


def _entity(t_ns: int, frame: str, **parts: list) -> dict[str, Any]:
    entity = {"timestamp": _time(t_ns), "frame_id": frame, "id": frame,
              "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": True}
    return entity | {k: parts.get(k, []) for k in ENTITY_PARTS}


def _shapes(body: Body) -> dict[str, list]:
    cubes, cylinders = [], []
    for part in body.parts:
        pose = _pose([*part.at.tolist(), *part.rotation.tolist()])
        if part.kind == "box":
            cubes.append({"pose": pose, "size": dict(zip("xyz", part.size, strict=True)),
                          "color": _color(body)})
        else:
            radius, length = part.size
            cylinders.append({"pose": pose, "size": {"x": 2 * radius, "y": 2 * radius, "z": length},
                              "bottom_scale": 1, "top_scale": 1, "color": _color(body)})
    return {"cubes": cubes, "cylinders": cylinders}


class FoxgloveScene:
    """``/tf`` and ``/scene`` messages (JSON bytes) of ``cell``."""

    def __init__(self, cell: Cell) -> None:
        self.cell = cell
        self.meshes = urdf_meshes(cell.robot.model)
        self.arm = ArmPoses(cell, [m.link for m in self.meshes])
        self.links = list(dict.fromkeys(m.link for m in self.meshes))

    def transforms(self, state: dict[str, Any], t_ns: int) -> bytes:
        """The frames of an observed state (a ``bus-state`` message)."""
        poses = dict(zip([m.link for m in self.meshes],
                         self.arm.poses(state["joints"], state["gripper"]), strict=True))
        frames = [_transform(t_ns, link, poses[link]) for link in self.links]
        frames += [_transform(t_ns, name, f.pose.tolist()) for name, f in self.cell.fixtures.items()]
        frames += [_transform(t_ns, name, list(p)) for name, p in state["objects"].items()]
        return json.dumps({"transforms": frames}).encode()

    def scene(self, t_ns: int, url: Callable[[str], str] | None = None) -> bytes:
        """Every body's shapes in its own frame; the arm's meshes by ``url(mesh)`` (``mesh``: its
        path in the URDF's folder; default its ``file://`` URL)."""
        bodies = [*self.cell.fixtures.values(), *self.cell.objects.values()]
        entities = [_entity(t_ns, b.name, **_shapes(b)) for b in bodies]
        folder = self.cell.robot.model.parent.resolve()
        for m in self.meshes:
            where = url(m.mesh) if url else (folder / m.mesh).as_uri()
            model = {"pose": _pose(m.origin.tolist()), "scale": {"x": 1, "y": 1, "z": 1},
                     "color": {"r": 0.9, "g": 0.9, "b": 0.9, "a": 1}, "override_color": True,
                     "url": where, "media_type": "model/obj", "data": ""}
            entities.append(_entity(t_ns, m.link, models=[model]) | {"id": f"{m.link}/{m.mesh}"})
        return json.dumps({"deletions": [], "entities": entities}).encode()
