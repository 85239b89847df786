"""A demonstration recording as Foxglove replays it: the arm's, fixtures' and objects' frames
(``/tf`` at every sample, at most :data:`~skillcell.bus.log.TF_HZ`) and their shapes (``/scene`` at each
demonstration's start and every :data:`~skillcell.bus.log.SCENE_S`), in Foxglove's well-known
schemas (:mod:`skillcell.bus.foxglove`), each demonstration after the one before with
:data:`GAP_S` between them, and a ``/demonstration`` log line at each start naming it.
The recording itself is not changed: its own channels are the project's schemas, which
Foxglove shows only as raw JSON."""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path

from mcap.writer import CompressionType, Writer

from skillcell import __version__
from skillcell.bus.foxglove import SCENE_SCHEMA, SCENE_TOPIC, TF_SCHEMA, TF_TOPIC, FoxgloveScene
from skillcell.bus.log import SCENE_S, TF_HZ
from skillcell.config import Cell
from skillcell.demonstrations import Demonstration
from skillcell.schema import schema

PROFILE = "skillcell-scene"
GAP_S = 1.0           # s of log time between two demonstrations
LOG_TOPIC, LOG_SCHEMA = "/demonstration", "foxglove.Log"


def write_scene(cell: Cell, demos: Sequence[Demonstration], path: Path) -> dict[str, int]:
    """Write ``demos`` (of ``cell``'s recording) to ``path`` as Foxglove's scene, atomically;
    the number of messages per topic."""
    scene = FoxgloveScene(cell)
    counts = {TF_TOPIC: 0, SCENE_TOPIC: 0, LOG_TOPIC: 0}

    def write(f) -> None:
        mcap = Writer(f, compression=CompressionType.ZSTD)
        mcap.start(profile=PROFILE, library=f"skillcell {__version__}")
        mcap.add_metadata("skillcell", {"cell": cell.name})
        channels = {}
        for topic, name in ((TF_TOPIC, TF_SCHEMA), (SCENE_TOPIC, SCENE_SCHEMA)):
            sid = mcap.register_schema(name, "jsonschema", json.dumps(schema(name)).encode())
            channels[topic] = mcap.register_channel(topic, "json", sid)
        sid = mcap.register_schema(LOG_SCHEMA, "jsonschema", json.dumps(_LOG).encode())
        channels[LOG_TOPIC] = mcap.register_channel(LOG_TOPIC, "json", sid)

        def add(topic: str, data: bytes, t_ns: int) -> None:
            mcap.add_message(channels[topic], log_time=t_ns, data=data, publish_time=t_ns)
            counts[topic] += 1

        start = 0.0
        for d in demos:
            t0 = int(start * 1e9)
            add(LOG_TOPIC, _log_line(t0, f"{d.skill} demonstration {d.index} (seed {d.seed})"),
                t0)
            next_tf, next_scene = -1.0, -1.0
            for k, t in enumerate(d.t):
                t_ns = int((start + t) * 1e9)
                if t >= next_scene:
                    add(SCENE_TOPIC, scene.scene(t_ns), t_ns)
                    next_scene = t + SCENE_S
                if t >= next_tf or k == len(d.t) - 1:
                    state = {"joints": d.joints[k].tolist(), "gripper": float(d.gripper[k]),
                             "objects": {o: p[k].tolist() for o, p in d.poses.items()}}
                    add(TF_TOPIC, scene.transforms(state, t_ns), t_ns)
                    next_tf = t + 1.0 / TF_HZ
            start += float(d.t[-1]) + GAP_S
        mcap.finish()

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb") as f:
            write(f)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return counts


_LOG = {"title": "foxglove.Log", "type": "object",
        "properties": {"timestamp": {"type": "object"}, "level": {"type": "integer"},
                       "message": {"type": "string"}, "name": {"type": "string"},
                       "file": {"type": "string"}, "line": {"type": "integer"}}}


def _log_line(t_ns: int, message: str) -> bytes:
    """A ``foxglove.Log`` message at level INFO (2)."""
    return json.dumps({"timestamp": {"sec": t_ns // 10**9, "nsec": t_ns % 10**9}, "level": 2,
                       "message": message, "name": "skillcell", "file": "", "line": 0}).encode()
