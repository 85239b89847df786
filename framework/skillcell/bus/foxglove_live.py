"""``skillcell foxglove``: the cell's ``/tf`` and ``/scene`` (:mod:`skillcell.bus.foxglove`) served
live over the Foxglove WebSocket protocol by the ``foxglove-sdk`` server, from a bus client of the
cell (``state/observed``; it never touches the simulator). The arm's meshes are served to the
client as assets (``package://skillcell-robot/<mesh>``), so Foxglove on another machine draws
them too."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import zenoh

from skillcell.bus.codec import BusMessageError, decode
from skillcell.bus.foxglove import SCENE_SCHEMA, SCENE_TOPIC, TF_SCHEMA, TF_TOPIC, FoxgloveScene
from skillcell.bus.keys import Keys
from skillcell.bus.remote import default_operator
from skillcell.bus.session import open_session
from skillcell.config import Cell
from skillcell.errors import SkillcellError
from skillcell.schema import schema

TF_HZ = 30.0  # frames sent per second (of the driver's states at 1 kHz), as the logs have them
SCENE_S = 1.0  # s between two scene updates (the shapes, for a panel opened late)
ASSETS = "package://skillcell-robot/"  # the arm's meshes, as the client asks for them
BACKLOG = 64  # messages waiting for one client; the oldest are dropped past it


def _foxglove():
    try:
        import foxglove
    except ImportError:
        raise SkillcellError("skillcell foxglove needs the foxglove-sdk package: "
                             "pip install 'skillcell[foxglove]'") from None
    return foxglove


class FoxgloveLive:
    """``cell``'s frames and shapes on a Foxglove WebSocket server at ``address:port`` (port 0:
    any free one), fed by a client session of the bus (as ``operator``, whose certificate it holds
    in a secured cell; it sends nothing); serves until :meth:`close`."""

    def __init__(self, cell: Cell, *, address: str = "127.0.0.1", port: int = 8765,
                 operator: str | None = None) -> None:
        fg = _foxglove()
        self.scene = FoxgloveScene(cell)
        self.assets = {ASSETS + m.mesh: cell.robot.model.parent / m.mesh
                       for m in self.scene.meshes}
        self.keys = Keys(cell.name)
        self.context = fg.Context()
        self.tf, self.shapes = (
            fg.Channel(topic, message_encoding="json", context=self.context,
                       schema=fg.Schema(name=name, encoding="jsonschema",
                                        data=json.dumps(schema(name)).encode()))
            for topic, name in ((TF_TOPIC, TF_SCHEMA), (SCENE_TOPIC, SCENE_SCHEMA)))
        try:
            self.server = fg.start_server(name=f"skillcell {cell.name}", host=address, port=port,
                                          context=self.context, asset_handler=self._asset,
                                          message_backlog_size=BACKLOG)
        except RuntimeError as e:
            raise SkillcellError(f"cannot serve Foxglove on {address}:{port}: {e}",
                                 field="--port", value=port) from None
        self.address, self.port = address, self.server.port
        self.states_in = self.frames_out = 0
        self._latest: bytes | None = None
        self._closed = threading.Event()
        self.session = open_session(cell, "client", operator or default_operator(cell))
        self._sub = self.session.declare_subscriber(self.keys.state, self._on_state)
        self._thread = threading.Thread(target=self._tick, name="skillcell-foxglove", daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        return f"ws://{self.address}:{self.port}"

    def _asset(self, uri: str) -> bytes | None:
        """A mesh the scene names, by its exact URI; anything else is not there."""
        path: Path | None = self.assets.get(uri)
        return path.read_bytes() if path is not None else None

    def _on_state(self, sample: zenoh.Sample) -> None:
        self._latest = sample.payload.to_bytes()  # decoded only if still the latest at a tick
        self.states_in += 1

    def _tick(self) -> None:
        tick, next_scene = time.monotonic(), 0.0
        while not self._closed.wait(max(0.0, tick - time.monotonic())):
            tick = max(tick + 1 / TF_HZ, time.monotonic() - 1 / TF_HZ)  # no burst after a stall
            now = time.time_ns()
            if tick >= next_scene and self.shapes.has_sinks():
                self.shapes.log(self.scene.scene(now, url=lambda mesh: ASSETS + mesh),
                                log_time=now)
                next_scene = tick + SCENE_S
            raw, self._latest = self._latest, None
            if raw is None or not self.tf.has_sinks():
                continue
            try:
                state = decode(raw, "bus-state", self.keys.state)
            except BusMessageError:
                continue  # the kernel reports malformed states; the next one is sent
            self.tf.log(self.scene.transforms(state, now), log_time=now)
            self.frames_out += 1

    def close(self) -> None:
        self._closed.set()
        self._thread.join(timeout=2.0)
        self._sub.undeclare()
        self.session.close()
        self.server.stop()

    def __enter__(self) -> FoxgloveLive:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def serve(cell: Cell, *, address: str, port: int, operator: str | None) -> int:
    """``skillcell foxglove``: serve until SIGINT/SIGTERM."""
    from skillcell.operate import until_signalled

    stop = threading.Event()
    until_signalled(stop)
    with FoxgloveLive(cell, address=address, port=port, operator=operator) as live:
        print(f"skillcell foxglove: {cell.name} on {live.url} ({TF_TOPIC} at {TF_HZ:g} Hz, "
              f"{SCENE_TOPIC} every {SCENE_S:g} s): open it in Foxglove as a Foxglove WebSocket "
              "connection", flush=True)
        while not stop.wait(0.5):
            pass
    return 0
