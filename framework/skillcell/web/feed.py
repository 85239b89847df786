"""The page's view of the bus: the observed state down-sampled, events, explanations and the
kernel's status, fanned out to every open page as JSON messages."""

from __future__ import annotations

import json
import queue
import threading
import time
from collections import deque
from typing import Any

import zenoh

from skillcell.bus.codec import BusMessageError, decode
from skillcell.bus.remote import Remote
from skillcell.errors import SkillcellError
from skillcell.execution.links import ArmPoses
from skillcell.planning.explain import explain_decision

STATE_HZ = 25.0  # states sent to the page per second (the driver publishes 1000)
STATUS_S = 1.0  # s between two status queries
KEPT_EVENTS = 100  # the last events a page gets when it opens
KEPT_DECISIONS = 200  # decisions of the current goal kept for the plan so far
PAGE_QUEUE = 512  # messages waiting for one page; a page further behind is dropped
MAX_PAGES = 16  # pages open at once


class Hub:
    """The open pages: each a bounded queue of JSON texts; a page that falls behind is dropped
    (it reconnects and starts from a fresh snapshot)."""

    def __init__(self) -> None:
        self._pages: set[queue.Queue] = set()
        self._lock = threading.Lock()

    def join(self) -> queue.Queue | None:
        """A new page's queue, or ``None`` if ``MAX_PAGES`` are open."""
        with self._lock:
            if len(self._pages) >= MAX_PAGES:
                return None
            page: queue.Queue = queue.Queue(PAGE_QUEUE)
            self._pages.add(page)
            return page

    def leave(self, page: queue.Queue) -> None:
        with self._lock:
            self._pages.discard(page)

    def send(self, message: dict[str, Any]) -> None:
        text = json.dumps(message)
        with self._lock:
            for page in list(self._pages):
                try:
                    page.put_nowait(text)
                except queue.Full:
                    self._pages.discard(page)
                    page.get_nowait()
                    page.put_nowait(None)  # its reader ends the stream

    def __len__(self) -> int:
        with self._lock:
            return len(self._pages)


class Feed:
    """What ``remote``'s session receives, for the pages: states at ``STATE_HZ`` (the latest one
    decoded each tick, the others never parsed), every event, every explanation, the status."""

    def __init__(self, remote: Remote, arm: ArmPoses) -> None:
        self.remote, self.arm, self.hub = remote, arm, Hub()
        self.states_in = 0
        self.bytes_in = 0
        self.states_out = 0
        self._latest: bytes | None = None
        self._lock = threading.Lock()
        self._closed = threading.Event()
        self._snapshot: dict[str, Any] = {"status": None, "state": None, "explain": None}
        self._events: deque = deque(maxlen=KEPT_EVENTS)
        self._plan: dict[str, Any] = {"goal": None, "decisions": deque(maxlen=KEPT_DECISIONS)}
        keys = remote.keys
        self._subs = [
            remote.session.declare_subscriber(keys.state, self._on_state),
            remote.session.declare_subscriber(keys.explain, self._on_explain),
        ]
        self._threads = [
            threading.Thread(target=f, name=f"skillcell-web-{f.__name__}", daemon=True)
            for f in (self._tick_states, self._pump_events, self._poll_status)
        ]
        for t in self._threads:
            t.start()

    def snapshot(self) -> dict[str, Any]:
        """Everything a page needs when it opens."""
        with self._lock:
            plan = {"goal": self._plan["goal"], "decisions": list(self._plan["decisions"])}
            return {
                "type": "snapshot",
                **self._snapshot,
                "events": list(self._events),
                "plan": plan,
                "rate": self.rates(),
            }

    def rates(self) -> dict[str, float]:
        """States (and their bytes) received from the bus, and sent to the pages, so far."""
        return {"page_hz": STATE_HZ, "states_in": self.states_in, "bytes_in": self.bytes_in,
                "states_out": self.states_out}

    def _on_state(self, sample: zenoh.Sample) -> None:
        raw = self._latest = sample.payload.to_bytes()  # parsed only if still the latest at a tick
        self.states_in += 1
        self.bytes_in += len(raw)

    def _tick_states(self) -> None:
        tick = time.monotonic()
        while not self._closed.wait(max(0.0, tick - time.monotonic())):
            tick = max(
                tick + 1 / STATE_HZ, time.monotonic() - 1 / STATE_HZ
            )  # no burst after a stall
            raw, self._latest = self._latest, None
            if raw is None:
                continue
            try:
                m = decode(raw, "bus-state", self.remote.keys.state)
            except BusMessageError:
                continue  # the kernel reports malformed states; the page shows the next one
            state = {
                k: m[k] for k in ("seq", "t", "joints", "gripper", "grasped", "objects", "stopped")
            }
            state["arm"] = self.arm.poses(m["joints"], m["gripper"])
            state["type"] = "state"
            with self._lock:
                self._snapshot["state"] = state
            self.states_out += 1
            self.hub.send(state)

    def _pump_events(self) -> None:
        for event in self.remote.events(until=self._closed.is_set):
            with self._lock:
                self._events.append(event)
            self.hub.send({"type": "event", "event": event})

    def _on_explain(self, sample: zenoh.Sample) -> None:
        try:
            d = decode(sample.payload.to_bytes(), "bus-explain", str(sample.key_expr))
            lines = explain_decision(d)
        except BusMessageError as e:
            self.hub.send(
                {
                    "type": "event",
                    "event": {"kind": "malformed", "time": time.time(), "reason": str(e)},
                }
            )
            return
        except (KeyError, TypeError, ValueError) as e:  # valid by the schema, yet not explainable
            lines = [f"(cannot be explained: {type(e).__name__} {e})"]
        message = {"type": "explain", "decision": d, "lines": lines}
        with self._lock:
            if self._plan["goal"] != d["goal"]:
                self._plan = {"goal": d["goal"], "decisions": deque(maxlen=KEPT_DECISIONS)}
            self._plan["decisions"].append(d["chosen"])
            self._snapshot["explain"] = message
        self.hub.send(message)

    def _poll_status(self) -> None:
        while not self._closed.is_set():
            try:
                status: dict[str, Any] = {"type": "status", "status": self.remote.status(STATUS_S)}
            except SkillcellError as e:
                status = {"type": "status", "status": None, "error": str(e)}
            status["rate"] = self.rates()
            with self._lock:
                self._snapshot["status"] = status
            self.hub.send(status)
            self._closed.wait(STATUS_S)

    def close(self) -> None:
        self._closed.set()
        for sub in self._subs:
            sub.undeclare()
        for t in self._threads:
            t.join(timeout=STATUS_S + 1)
