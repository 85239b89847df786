"""A device driver on the bus, in real time: every control period it applies the newest joint
reference (``cmd/joints``), steps the device one cycle and publishes what it observes
(``state/observed``, numbered by cycle). It declares its liveliness token, and it holds the arm
where it is, ignoring references until ``cmd/resume``, on ``cmd/stop`` (from the cycle after the
stop arrives) and when the kernel's token disappears; each hold and release is an event
(``events/driver_held``, ``events/driver_released``), as are malformed references
(``events/driver_error``, at most one a second).
"""

from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np
import zenoh

from skillcell.bus.codec import BusMessageError, decode, encode, state_message
from skillcell.bus.keys import Keys
from skillcell.bus.session import realtime_gil
from skillcell.config import Cell
from skillcell.execution.driver import Driver

ERROR_EVERY_S = 1.0   # s between two reports of malformed references
CATCH_UP_S = 0.05     # s behind schedule the loop still catches up on (cycles back to back)
ROUND_TRIPS = 4096    # states remembered for timing the references that answer them


class DriverNode:
    """``driver`` of ``cell`` on ``session`` under the name ``name``."""

    def __init__(self, cell: Cell, driver: Driver, session: zenoh.Session, name: str = "driver") -> None:
        self.cell, self.driver, self.session = cell, driver, session
        self.keys = Keys(cell.name)
        self._lock = threading.Lock()
        self._reference: tuple[np.ndarray, float] | None = None
        self._stop_reason: str | None = None      # a stop waiting for the next cycle
        self._stop_seq = -1                       # the cycle it arrived in
        self._stopped = False
        self._resume = False
        self._closing = threading.Event()
        self.seq = 0
        self.overruns = 0                         # cycles that started later than one period late
        self.published = np.full(ROUND_TRIPS, np.nan)   # perf_counter() of state seq, by seq % size
        self.round_trips: list[float] = []        # s from a state to the first reference answering it
        self.references = 0                       # references received
        self.references_lost = 0                  # gaps in their numbers
        self._last_reference = -1
        self._state_pub = session.declare_publisher(self.keys.state)
        self._event_pubs: dict[str, zenoh.Publisher] = {}
        self._refused_since = 0          # malformed references not yet reported
        self._reported = -np.inf         # time.monotonic() of the last error event
        self._subs = [
            session.declare_subscriber(self.keys.cmd("joints"), self._on_joints),
            session.declare_subscriber(self.keys.cmd("stop"), lambda s: self._request_stop("operator stop")),
            session.declare_subscriber(self.keys.cmd("resume"), self._on_resume),
            session.liveliness().declare_subscriber(self.keys.alive_kernel, self._on_kernel),
        ]
        self._token = session.liveliness().declare_token(self.keys.alive_driver(name))

    # -- callbacks (zenoh's threads: they only record; the device is touched in run()) ----------
    def _on_joints(self, sample: zenoh.Sample) -> None:
        try:
            m = decode(sample.payload.to_bytes(), "bus-joints", str(sample.key_expr))
        except BusMessageError as e:   # reported at most once a second, with the count
            self._refused_since += 1
            if time.monotonic() - self._reported >= ERROR_EVERY_S:
                self._reported = time.monotonic()
                self._event("driver_error", reason=str(e), key=str(sample.key_expr),
                            details={"refused": self._refused_since})
                self._refused_since = 0
            return
        now = time.perf_counter()
        with self._lock:
            self._reference = (np.asarray(m["joints"], float), float(m["gripper"]))
            self.references += 1
            if m["seq"] > self._last_reference + 1 and self._last_reference >= 0:
                self.references_lost += m["seq"] - self._last_reference - 1
            self._last_reference = max(self._last_reference, m["seq"])
            k = m["state_seq"]
            if 0 <= k and self.seq - k < ROUND_TRIPS and not np.isnan(self.published[k % ROUND_TRIPS]):
                self.round_trips.append(now - self.published[k % ROUND_TRIPS])
                self.published[k % ROUND_TRIPS] = np.nan   # the first answer counts

    def _request_stop(self, reason: str) -> None:
        with self._lock:
            self._stop_reason, self._stop_seq = reason, self.seq
            self._reference = None

    def _on_resume(self, sample: zenoh.Sample) -> None:
        with self._lock:
            self._resume = True

    def _on_kernel(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.DELETE:
            self._request_stop("kernel lost")

    def _event(self, kind: str, **fields: Any) -> None:
        with self._lock:
            if kind not in self._event_pubs:
                self._event_pubs[kind] = self.session.declare_publisher(self.keys.event(kind))
            pub = self._event_pubs[kind]
        pub.put(encode({"kind": kind, "time": time.time(), **fields}, "bus-event"))

    # -- the control loop ------------------------------------------------------------------------
    def cycle(self) -> None:
        """One control cycle: apply the reference (or hold), step, publish the state."""
        with self._lock:
            reference, stop, resume = self._reference, self._stop_reason, self._resume
            self._stop_reason, self._resume = None, False
            if stop:
                self._reference = None
        if stop is not None:
            held = self.driver.state()
            self.driver.command(held.joints, held.gripper_command)   # hold where it is now
            if not self._stopped:
                self._event("driver_held", reason=stop,
                            details={"arrived_at_seq": self._stop_seq, "at_seq": self.seq})
            self._stopped = True
        elif resume and self._stopped:
            self._stopped = False
            self._event("driver_released", details={"at_seq": self.seq})
        elif reference is not None and not self._stopped:
            self.driver.command(*reference)
        self.driver.step(1)
        message = encode(state_message(self.driver.state(), self.seq, self._stopped))
        self.published[self.seq % ROUND_TRIPS] = time.perf_counter()
        self._state_pub.put(message)
        self.seq += 1

    def run(self, duration: float | None = None) -> None:
        """Cycle at the control rate until :meth:`close` (or ``duration`` s)."""
        realtime_gil()
        period = self.driver.control_period
        start = time.perf_counter()
        due = start
        while not self._closing.is_set():
            if duration is not None and time.perf_counter() - start >= duration:
                break
            self.cycle()
            due += period
            delay = due - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            elif delay < -period:   # late: the next cycles run at once, until on time again
                self.overruns += 1
                if delay < -CATCH_UP_S:   # too far behind to catch up: the schedule starts anew
                    due = time.perf_counter()

    def close(self) -> None:
        self._closing.set()

    def undeclare(self) -> None:
        for s in self._subs:
            s.undeclare()
        self._token.undeclare()
