"""Execution logs: everything published on a cell's bus, recorded to MCAP, one channel per key
with its payload's JSON Schema (encoding ``jsonschema``, message encoding ``json``), so Foxglove
opens it; and replayed onto a bus with the recorded timing.

A message that does not validate is not written to its key's channel (its refusal, an
``events/error``, is). The file is written in chunks as it goes and finished on close, so a
recorder killed halfway leaves the chunks before.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import zenoh
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from skillcell import __version__
from skillcell.bus.codec import BusMessageError, decode
from skillcell.bus.keys import Keys
from skillcell.errors import SkillcellError
from skillcell.schema import schema

PROFILE = "skillcell-bus"
CHUNK = 1 << 20   # bytes per MCAP chunk


class BusRecorder:
    """Records ``skillcell/<cell>/**`` on ``session`` to ``path`` until :meth:`close`."""

    def __init__(self, session: zenoh.Session, cell: str, path: str | Path) -> None:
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
        self._closed = False
        self._sub = session.declare_subscriber(self.keys.all, self._on_sample)

    def _channel(self, key: str, name: str) -> int:
        if name not in self._schemas:
            self._schemas[name] = self._mcap.register_schema(f"skillcell.{name}", "jsonschema",
                                                             json.dumps(schema(name)).encode())
        if key not in self._channels:
            self._channels[key] = self._mcap.register_channel(key, "json", self._schemas[name])
        return self._channels[key]

    def _on_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        name = self.keys.schema_of(key)
        if name is None:
            return
        data = sample.payload.to_bytes()
        try:
            decode(data, name, key)
        except BusMessageError:
            self.refused += 1
            return
        now = time.time_ns()
        with self._lock:
            if self._closed:
                return
            self._mcap.add_message(self._channel(key, name), log_time=now, data=data, publish_time=now)
            self.written += 1

    def close(self) -> None:
        self._sub.undeclare()
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._mcap.finish()
            self._file.close()


def read_log(path: str | Path) -> Iterator[tuple[str, int, bytes]]:
    """``(key, log time ns, payload)`` of every message of a bus log, in log-time order."""
    path = Path(path)
    if not path.is_file():
        raise SkillcellError("no such execution log", path=path)
    try:
        with open(path, "rb") as f:
            reader = make_reader(f)
            header = reader.get_header()
            if header.profile != PROFILE:
                raise SkillcellError(f"not a skillcell bus log (MCAP profile {header.profile!r}, "
                                     f"expected {PROFILE!r})", path=path)
            for _, channel, message in reader.iter_messages(log_time_order=True):
                yield channel.topic, message.log_time, message.data
    except (McapError, ValueError, EOFError) as e:
        raise SkillcellError(f"execution log is damaged or cut: {type(e).__name__}: {e}", path=path) from None


def replay(path: str | Path, emit: Callable[[str, bytes], None], speed: float = 1.0,
           keys: str | None = None) -> int:
    """Send each message of the log at ``path`` to ``emit(key, payload)`` with its recorded
    spacing divided by ``speed`` (0: as fast as possible); only keys containing ``keys`` if
    given. Returns how many were sent."""
    start_wall, start_log, sent = time.perf_counter(), None, 0
    for key, t, data in read_log(path):
        if keys is not None and keys not in key:
            continue
        if start_log is None:
            start_log = t
        if speed > 0:
            delay = (t - start_log) / 1e9 / speed - (time.perf_counter() - start_wall)
            if delay > 0:
                time.sleep(delay)
        emit(key, data)
        sent += 1
    return sent
