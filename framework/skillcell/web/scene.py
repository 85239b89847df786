"""The cell as the page draws it: fixtures and objects from the config's parts, the arm from its
URDF (collision meshes, placed by forward kinematics with Pinocchio) and the GTN as a graph."""

from __future__ import annotations

from collections import deque
from typing import Any

from skillcell.config import Body, Cell, Fixture, ObjectSpec
from skillcell.errors import SkillcellError
from skillcell.execution.links import LinkMesh
from skillcell.planning.gtn import GTN


def _body(body: Body, kind: str) -> dict[str, Any]:
    parts = [
        {
            "kind": p.kind,
            "size": list(p.size),
            "at": p.at.tolist(),
            "rotation": p.rotation.tolist(),
        }
        for p in body.parts
    ]
    pose = body.pose.tolist() if isinstance(body, Fixture) else None
    stances = list(body.stances) if isinstance(body, ObjectSpec) else []
    return {
        "name": body.name,
        "kind": kind,
        "color": list(body.color or (0.6, 0.6, 0.6, 1)),
        "pose": pose,
        "parts": parts,
        "stances": stances,
    }


def gtn_graph(gtn: GTN) -> dict[str, Any]:
    """Nodes in layers (shortest path from ``<start>``; ``<end>`` last) and edges with the number
    of training plans that hold them."""
    start, end = "<start>", "<end>"
    depth = {start: 0}
    todo = deque([start])
    while todo:
        node = todo.popleft()
        for e in gtn.out.get(node, []):
            if e.target not in depth and e.target != end:
                depth[e.target] = depth[node] + 1
                todo.append(e.target)
    inner = max(depth.values())
    layers = {n: depth.get(n, inner) for n in gtn.nodes if n != end}
    layers[end] = inner + 1
    edges = [{"from": e.source, "to": e.target, "plans": sum(e.counts)} for e in gtn.edges]
    return {
        "nodes": [{"name": n, "layer": layers[n]} for n in gtn.nodes],
        "edges": edges,
        "threshold": gtn.threshold,
    }


def skill_durations(cell: Cell) -> dict[str, float]:
    """Each skill's expected duration, s: the sum of its TP-HSMM's mean stays (left to right,
    one stay per component); a skill whose bundle does not load is left out."""
    from skillcell.plugins import load_skill

    durations = {}
    for name in cell.skills:
        try:
            bundle = load_skill(name, cell=cell.name)
        except SkillcellError:
            continue
        chain = bundle.trajectory.model.chain
        durations[name] = round(float(chain.duration_mean.sum() * bundle.trajectory.dt), 3)
    return durations


def scene(cell: Cell, meshes: list[LinkMesh], gtn: GTN) -> dict[str, Any]:
    """What the page is told once: the bodies (objects with their stances), the arm's meshes, the
    GTN's graph, the workspace a goal's object positions must be in ((3, 2) world m)."""
    bodies = [_body(f, "fixture") for f in cell.fixtures.values()]
    bodies += [_body(o, "object") for o in cell.objects.values()]
    arm = [{"link": m.link, "mesh": m.mesh, "origin": m.origin.tolist()} for m in meshes]
    return {
        "cell": cell.name,
        "description": cell.description,
        "bodies": bodies,
        "arm": arm,
        "home": cell.robot.home.tolist(),
        "workspace": cell.teleop.workspace.tolist(),
        "gtn": gtn_graph(gtn),
        "durations": skill_durations(cell),
    }
