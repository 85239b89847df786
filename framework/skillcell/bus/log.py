"""Execution logs: everything published on a cell's bus, recorded to MCAP, one channel per key
with its payload's JSON Schema (encoding ``jsonschema``, message encoding ``json``), so Foxglove
opens it; and replayed onto a bus with the recorded timing. Given the cell, the recorder also
writes the arm's, fixtures' and objects' frames at :data:`TF_HZ` and their shapes every
:data:`SCENE_S` in Foxglove's well-known schemas (:mod:`skillcell.bus.foxglove`), for its 3D
panel; those are not bus messages and are not replayed.

A message that does not validate is not written to its key's channel (its refusal, an
``events/error``, is). The file is written in chunks as it goes, one at least every
:data:`FLUSH_S`, and finished on close; a log read back is streamed, footer or not, so a
recorder killed halfway leaves a log that replays up to its last whole chunk.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import zenoh
from mcap.records import Message
from mcap.writer import CompressionType, Writer

from skillcell import __version__
from skillcell.bus.codec import BusMessageError, decode
from skillcell.bus.foxglove import SCENE_SCHEMA, SCENE_TOPIC, TF_SCHEMA, TF_TOPIC, FoxgloveScene
from skillcell.bus.keys import ROOT, Keys
from skillcell.errors import SkillcellError
from skillcell.mcapfiles import McapStream, Recovery
from skillcell.schema import schema

PROFILE = "skillcell-bus"
CHUNK = 1 << 20   # bytes per MCAP chunk at most
FLUSH_S = 0.25    # s between chunks at most: what a killed recorder loses
TF_HZ = 30.0      # Foxglove frames per second (of the driver's states at 1 kHz)
SCENE_S = 1.0     # s between two Foxglove scene updates (the shapes, for a panel opened late)


class BusRecorder:
    """Records ``skillcell/<cell>/**`` on ``session`` to ``path`` until :meth:`close`; with
    ``scene``, also the cell's frames and shapes for Foxglove."""

    def __init__(self, session: zenoh.Session, cell: str, path: str | Path,
                 scene: FoxgloveScene | None = None) -> None:
        self.keys, self.path = Keys(cell), Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")
        self._mcap = Writer(self._file, chunk_size=CHUNK, compression=CompressionType.ZSTD)
        self._mcap.start(profile=PROFILE, library=f"skillcell {__version__}")
        self._mcap.add_metadata("skillcell", {"cell": cell, "started": str(time.time())})
        self._lock = threading.Lock()
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self.written = 0
        self.refused = 0
        self.scene = scene
        self._next_tf = self._next_scene = 0
        self._closed = threading.Event()
        self._flusher = threading.Thread(target=self._flush_every, daemon=True)
        self._flusher.start()
        self._sub = session.declare_subscriber(self.keys.all, self._on_sample)

    def _flush_every(self) -> None:
        while not self._closed.wait(FLUSH_S):
            with self._lock:
                if not self._closed.is_set():
                    self._mcap.flush()   # the chunk so far, on disk

    def _channel(self, key: str, name: str) -> int:
        if name not in self._schemas:
            self._schemas[name] = self._mcap.register_schema(f"skillcell.{name}", "jsonschema",
                                                             json.dumps(schema(name)).encode())
        if key not in self._channels:
            self._channels[key] = self._mcap.register_channel(key, "json", self._schemas[name])
        return self._channels[key]

    def _foxglove(self, topic: str, name: str, data: bytes, now: int) -> None:
        """Write ``data`` on Foxglove topic ``topic`` of schema ``name`` (under the lock)."""
        if topic not in self._channels:
            sid = self._mcap.register_schema(name, "jsonschema", json.dumps(schema(name)).encode())
            self._channels[topic] = self._mcap.register_channel(topic, "json", sid)
        self._mcap.add_message(self._channels[topic], log_time=now, data=data, publish_time=now)

    def _add_frames(self, state: dict, now: int) -> None:
        """The Foxglove frames of ``state`` if due, and the shapes if due (under the lock)."""
        if now >= self._next_scene:
            self._foxglove(SCENE_TOPIC, SCENE_SCHEMA, self.scene.scene(now), now)
            self._next_scene = now + int(SCENE_S * 1e9)
        if now >= self._next_tf:
            self._foxglove(TF_TOPIC, TF_SCHEMA, self.scene.transforms(state, now), now)
            self._next_tf = now + int(1e9 / TF_HZ)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        name = self.keys.schema_of(key)
        if name is None:
            return
        data = sample.payload.to_bytes()
        try:
            message = decode(data, name, key)
        except BusMessageError:
            self.refused += 1
            return
        with self._lock:
            if self._closed.is_set():
                return
            now = time.time_ns()   # under the lock: file order is log-time order
            self._mcap.add_message(self._channel(key, name), log_time=now, data=data, publish_time=now)
            self.written += 1
            if self.scene is not None and name == "bus-state":
                self._add_frames(message, now)

    def close(self) -> None:
        self._sub.undeclare()
        with self._lock:
            if self._closed.is_set():
                return
            self._closed.set()
            self._mcap.finish()
            self._file.close()
        self._flusher.join()


def open_log(path: str | Path) -> McapStream:
    """An execution log opened for a stream read (:class:`~skillcell.mcapfiles.McapStream`);
    refused if it is not MCAP, is cut inside its header, or is of another profile."""
    log = McapStream(path, "execution log")
    if log.header is None:
        log.close()
        raise SkillcellError(f"execution log is cut or damaged inside its MCAP header, nothing to "
                             f"replay ({log.recovery.damage})", path=log.path)
    if log.header.profile != PROFILE:
        log.close()
        raise SkillcellError(f"not a skillcell bus log (MCAP profile {log.header.profile!r}, "
                             f"expected {PROFILE!r})", path=log.path)
    return log


def log_messages(log: McapStream) -> Iterator[tuple[str, int, bytes]]:
    """``(key, log time ns, payload)`` of every message of ``log`` up to any damage, in file
    order (log-time order, as :class:`BusRecorder` writes)."""
    for r in log.records():
        if isinstance(r, Message):
            yield log.channels[r.channel_id].topic, r.log_time, r.data


def replay(path: str | Path, emit: Callable[[str, bytes], None], speed: float = 1.0,
           keys: str | None = None) -> tuple[int, Recovery]:
    """Send each message of the log at ``path`` to ``emit(key, payload)`` with its recorded
    spacing divided by ``speed`` (0: as fast as possible); only keys containing ``keys`` if
    given. Returns how many were sent and how much of the log was read (all of it unless
    the log is cut or damaged)."""
    start_wall, start_log, sent = time.perf_counter(), None, 0
    with open_log(path) as log:
        for key, t, data in log_messages(log):
            if not key.startswith(f"{ROOT}/") or (keys is not None and keys not in key):
                continue
            if start_log is None:
                start_log = t
            if speed > 0:
                delay = (t - start_log) / 1e9 / speed - (time.perf_counter() - start_wall)
                if delay > 0:
                    time.sleep(delay)
            emit(key, data)
            sent += 1
    return sent, log.recovery
