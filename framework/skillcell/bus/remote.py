"""The operator's client of a cell's kernel: goals, stop, pause, resume, status, plan, and the
event stream, from any process or machine that reaches the cell's bus."""

from __future__ import annotations

import json
import queue
import time
import uuid
from collections.abc import Callable, Iterator, Mapping
from typing import Any

import numpy as np
import zenoh

from skillcell.bus.codec import BusMessageError, decode, encode
from skillcell.bus.keys import Keys
from skillcell.bus.session import open_session
from skillcell.config import Cell
from skillcell.errors import SkillcellError

FIND_KERNEL_S = 5.0    # s to wait for the kernel's liveliness token


def default_operator(cell: Cell) -> str:
    """Who a client commands as unless told: the cell's first operator, or ``operator``."""
    return cell.bus.operators[0] if cell.bus.operators else "operator"


class Remote:
    """A client of ``cell``'s kernel, on ``session`` (opened from the cell config if not given),
    commanding as ``operator`` (default :func:`default_operator`; in a secured cell, the common
    name of the certificate its session holds). Each command names its publisher as its source,
    so that the kernel can bind the identity to the certificate."""

    def __init__(self, cell: Cell, session: zenoh.Session | None = None,
                 operator: str | None = None) -> None:
        self.cell, self.keys = cell, Keys(cell.name)
        self.operator = operator or default_operator(cell)
        self._own = session is None
        self.session = session or open_session(cell, "client", self.operator)
        self._pubs: dict[str, zenoh.Publisher] = {}
        self._sent = 0
        self._events: queue.Queue = queue.Queue()
        self._sub = self.session.declare_subscriber(self.keys.events, self._on_event)

    def _on_event(self, sample: zenoh.Sample) -> None:
        try:
            self._events.put(decode(sample.payload.to_bytes(), "bus-event", str(sample.key_expr)))
        except BusMessageError as e:
            self._events.put({"kind": "malformed", "time": time.time(), "reason": str(e)})

    def wait_for_kernel(self, timeout: float = FIND_KERNEL_S) -> None:
        """Return once the kernel's liveliness token is seen; raise :class:`SkillcellError` if not."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if list(self.session.liveliness().get(self.keys.alive_kernel, timeout=0.5)):
                return
            time.sleep(0.1)
        raise SkillcellError(f"no kernel of cell {self.cell.name} answers on the bus within {timeout:g} s "
                             f"(is `skillcell run` or `skillcell kernel` running? endpoints: "
                             f"{list(self.cell.bus.connect or self.cell.bus.listen) or 'the default'})",
                             path=self.cell.path, field="/bus")

    # -- commands -------------------------------------------------------------------------------
    def _put(self, name: str, payload: bytes) -> None:
        """Put ``payload`` on ``cmd/<name>``, naming its publisher as the source."""
        if name not in self._pubs:
            self._pubs[name] = self.session.declare_publisher(self.keys.cmd(name))
        pub = self._pubs[name]
        self._sent += 1
        pub.put(payload, source_info=zenoh.SourceInfo(pub.id, self._sent))

    def send_goal(self, objects: Mapping[str, np.ndarray], goal_id: str | None = None) -> str:
        gid = goal_id or uuid.uuid4().hex[:12]
        message = {"id": gid, "operator": self.operator,
                   "objects": {k: np.asarray(v, float).tolist() for k, v in objects.items()}}
        self._put("goal", encode(message, "bus-goal"))
        return gid

    def command(self, name: str, reason: str | None = None) -> None:
        """``stop``, ``pause`` or ``resume``."""
        message = {"operator": self.operator, **({"reason": reason} if reason else {})}
        self._put(name, encode(message, "bus-command"))

    def wait_goal(self, gid: str, timeout: float, on_event: Callable[[dict], None] | None = None
                  ) -> dict[str, Any]:
        """The ``goal_finished`` event of goal ``gid``; every event on the way goes to ``on_event``.
        Raises :class:`SkillcellError` if the kernel refuses the goal or the time runs out."""
        deadline = time.monotonic() + timeout
        accepted = False
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise SkillcellError(f"goal {gid} not finished within {timeout:g} s")
            try:
                event = self._events.get(timeout=min(left, 0.5))
            except queue.Empty:
                continue
            if on_event is not None:
                on_event(event)
            if event.get("goal") == gid and event["kind"] == "goal_accepted":
                accepted = True
            if (not accepted and event["kind"] == "error"
                    and self.keys.relative(event.get("key", "")) == "cmd/goal"):
                raise SkillcellError(f"the kernel refused goal {gid}: {event.get('reason')}")
            if event.get("goal") == gid and event["kind"] == "goal_finished":
                return event

    def events(self, timeout: float | None = None, until: Callable[[], bool] | None = None
               ) -> Iterator[dict[str, Any]]:
        """The events as they come, for ``timeout`` s (or for ever), or until ``until()`` (asked
        at least every 0.2 s)."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while (deadline is None or time.monotonic() < deadline) and not (until and until()):
            try:
                yield self._events.get(timeout=0.2)
            except queue.Empty:
                continue

    # -- queries --------------------------------------------------------------------------------
    def _query(self, key: str, schema: str, payload: bytes | None = None, timeout: float = 5.0) -> dict:
        replies = list(self.session.get(key, payload=payload, timeout=timeout))
        if not replies:
            raise SkillcellError(f"no answer on {key} within {timeout:g} s (is the kernel running?)")
        reply = replies[0]
        if reply.ok is None:
            text = reply.err.payload.to_bytes().decode(errors="replace")
            try:
                text = json.loads(text).get("error", text)
            except (json.JSONDecodeError, AttributeError):
                pass
            raise SkillcellError(f"{key}: {text}")
        return decode(reply.ok.payload.to_bytes(), schema, key)

    def status(self, timeout: float = 5.0) -> dict[str, Any]:
        return self._query(self.keys.status, "bus-status", timeout=timeout)

    def plan(self, objects: Mapping[str, np.ndarray] | None = None, timeout: float = 5.0) -> dict[str, Any]:
        payload = None
        if objects is not None:
            payload = encode({"id": "plan", "objects": {k: np.asarray(v, float).tolist()
                                                        for k, v in objects.items()}}, "bus-goal")
        return self._query(self.keys.plan, "bus-plan", payload, timeout)

    def close(self) -> None:
        self._sub.undeclare()
        for pub in self._pubs.values():
            pub.undeclare()
        if self._own:
            self.session.close()
