"""A device driver on the bus, in real time: every control period it applies the newest joint
reference (``cmd/joints``) through its safety layer (:mod:`skillcell.execution.safety`: within
the arm's position, velocity, acceleration and jerk limits whoever sent it), steps the device one
cycle and publishes what it observes (``state/observed``, numbered by cycle).

It declares its liveliness token, and it brakes the arm to a stop and holds it, ignoring
references until a valid ``cmd/resume`` (from one of the cell's operators when it names any):
on ``cmd/stop`` (from the cycle after the stop arrives; any message there stops), when the
kernel's token disappears (then a resume is refused until a kernel is back), and where the arm
is when a joint lags its command by more than ``TRACKING_LIMIT`` or moves faster than
``OVERSPEED`` times its limit (a protective stop: the arm is blocked, or pushed in a collision).
Each hold and release is an event (``events/driver_held``, ``events/driver_released``);
malformed or refused messages and limited references are ``events/driver_error`` and
``events/driver_limited``, at most one a second per key and kind, with the count.

Teleoperation (``cmd/teleop``, ``schemas/bus-teleop.schema.json``): the newest twist moves the
arm through the motion path's :class:`~skillcell.execution.motion.Jog` (clamped to the cell's
``teleop`` speeds and workspace, refused past the joint limits) and then the same safety layer,
until the dead-man timeout (``teleop.timeout``) after the command last taken: from that cycle
the arm is brought to rest and held (``events/teleop_held``). A twist is refused while the arm
is stopped or the kernel streams joint references; the kernel's references are ignored while
the arm is teleoperated.
"""

from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np
import zenoh

from skillcell.bus.codec import BusMessageError, decode, encode, state_message
from skillcell.bus.keys import Keys
from skillcell.bus.reports import Throttled
from skillcell.bus.session import realtime_gil
from skillcell.config import Cell
from skillcell.execution.driver import Driver, Velocities
from skillcell.execution.motion import Jog, MotionPath
from skillcell.execution.safety import SafetyLayer, robot_limits
from skillcell.state import CellState

ERROR_EVERY_S = 1.0   # s between two reports of one kind of trouble on one key
TRACKING_LIMIT = 0.2  # rad a joint may lag its command before the driver stops the arm
OVERSPEED = 1.2       # times its velocity limit a joint may move before the driver stops the arm
CATCH_UP_S = 0.05     # s behind schedule the loop still catches up on (cycles back to back)
ROUND_TRIPS = 4096    # states remembered for timing the references that answer them
KERNEL_BUSY_S = 0.1   # s after the kernel's last joint reference that a twist is refused
AT_REST = 1e-6        # rad/s (m/s): an axis commanded slower is at rest


class DriverNode:
    """``driver`` of ``cell`` on ``session`` under the name ``name``."""

    def __init__(self, cell: Cell, driver: Driver, session: zenoh.Session, name: str = "driver") -> None:
        self.cell, self.driver, self.session = cell, driver, session
        self.keys = Keys(cell.name)
        self._lock = threading.Lock()
        self._reference: np.ndarray | None = None   # (8,) joints and finger gap
        self._fresh = False                         # it arrived since the last cycle
        self._stop_reason: str | None = None      # a stop waiting for the next cycle
        self._stop_seq = -1                       # the cycle it arrived in
        self._stopped = False
        self._resume = False
        self._kernel_alive = False
        self._closing = threading.Event()
        self.seq = 0
        self.overruns = 0                         # cycles that started later than one period late
        self.published = np.full(ROUND_TRIPS, np.nan)   # perf_counter() of state seq, by seq % size
        self.round_trips: list[float] = []        # s from a state to the first reference answering it
        self.references = 0                       # references received
        self.references_lost = 0                  # gaps in their numbers
        self.limited = 0                          # cycles whose reference the safety layer changed
        self.protective_stops = 0                 # stops for a lagging or pushed arm
        self._measured: np.ndarray | None = None  # the joints measured in the cycle before
        self._max_speed = np.asarray(cell.robot.limits.velocity, float)
        self._last_reference = -1
        self._reference_seq: int | None = None    # the cycle the newest reference arrived in
        self._teleop: tuple[dict[str, Any], int] | None = None   # newest twist, cycle it came in
        self._jog: Jog | None = None              # the arm is teleoperated
        self._jog_held = False                    # ... and being brought to rest
        self._motion = MotionPath.for_cell(cell, driver)
        self._measures = isinstance(driver, Velocities)   # its states carry velocities
        self._timeout_cycles = round(cell.teleop.timeout / driver.control_period)
        self.teleop_commands = 0                  # twists taken
        state = driver.state()
        self.safety = SafetyLayer(robot_limits(cell.robot), driver.control_period,
                                  np.r_[state.joints, state.gripper_command])
        self._state_pub = session.declare_publisher(self.keys.state)
        self._event_pubs: dict[str, zenoh.Publisher] = {}
        self.errors = Throttled(self._report("driver_error"), ERROR_EVERY_S)
        self._limits = Throttled(self._report("driver_limited"), ERROR_EVERY_S)
        self._subs = [
            session.declare_subscriber(self.keys.cmd("joints"), self._on_joints),
            session.declare_subscriber(self.keys.cmd("stop"), self._on_stop),
            session.declare_subscriber(self.keys.cmd("resume"), self._on_resume),
            session.declare_subscriber(self.keys.cmd("teleop"), self._on_teleop),
            session.liveliness().declare_subscriber(self.keys.alive_kernel, self._on_kernel,
                                                    history=True),
        ]
        self._token = session.liveliness().declare_token(
            self.keys.alive_driver(name, str(session.info.zid())))

    # -- callbacks (zenoh's threads: they only record; the device is touched in run()) ----------
    def _decoded(self, sample: zenoh.Sample, schema: str) -> dict[str, Any] | None:
        key = str(sample.key_expr)
        try:
            return decode(sample.payload.to_bytes(), schema, key)
        except BusMessageError as e:
            self.errors(key, e.field or "message", str(e))
            return None

    def _on_joints(self, sample: zenoh.Sample) -> None:
        m = self._decoded(sample, "bus-joints")
        if m is None:
            return
        now = time.perf_counter()
        if self._jog is not None:
            self.errors(str(sample.key_expr), "teleoperated",
                        "joint reference ignored: the arm is teleoperated")
            return
        with self._lock:
            self._reference, self._fresh = np.r_[m["joints"], m["gripper"]], True
            self._reference_seq = self.seq
            self.references += 1
            if m["seq"] > self._last_reference + 1 and self._last_reference >= 0:
                self.references_lost += m["seq"] - self._last_reference - 1
            self._last_reference = max(self._last_reference, m["seq"])
            k = m["state_seq"]
            if 0 <= k and self.seq - k < ROUND_TRIPS and not np.isnan(self.published[k % ROUND_TRIPS]):
                self.round_trips.append(now - self.published[k % ROUND_TRIPS])
                self.published[k % ROUND_TRIPS] = np.nan   # the first answer counts

    def _on_stop(self, sample: zenoh.Sample) -> None:
        m = self._decoded(sample, "bus-command")   # a malformed stop still stops
        self._request_stop("operator stop" if m is None else m.get("reason", "operator stop"))

    def _request_stop(self, reason: str) -> None:
        with self._lock:
            self._stop_reason, self._stop_seq = reason, self.seq
            self._reference = None

    def _on_resume(self, sample: zenoh.Sample) -> None:
        m = self._decoded(sample, "bus-command")
        if m is None:
            return
        key, allowed, operator = str(sample.key_expr), self.cell.bus.operators, m.get("operator")
        if allowed and operator not in allowed:
            self.errors(key, "operator", f"resume refused: operator {operator!r} may not command "
                        f"this cell (allowed: {', '.join(allowed)})")
            return
        with self._lock:
            if not self._kernel_alive:
                refused = True
            else:
                refused, self._resume = False, True
        if refused:
            self.errors(key, "no kernel", "resume refused: no kernel is alive")

    def _on_teleop(self, sample: zenoh.Sample) -> None:
        m = self._decoded(sample, "bus-teleop")
        if m is None:
            return
        key, allowed, operator = str(sample.key_expr), self.cell.bus.operators, m.get("operator")
        if allowed and operator not in allowed:
            why = (f"operator {operator!r} may not command this cell "
                   f"(allowed: {', '.join(allowed)})")
        elif self._stopped:
            why = "the arm is held by a stop: send resume first"
        elif self._jog is None and self._reference_seq is not None and \
                self.seq - self._reference_seq < KERNEL_BUSY_S * self.rate:
            why = "the kernel is moving the arm"
        else:
            with self._lock:
                self._teleop = (m, self.seq)
                self.teleop_commands += 1
            return
        self.errors(key, "teleop refused", f"teleop refused: {why}")

    @property
    def rate(self) -> float:
        """Control cycles per second."""
        return 1.0 / self.driver.control_period

    def _on_kernel(self, sample: zenoh.Sample) -> None:
        alive = sample.kind != zenoh.SampleKind.DELETE
        with self._lock:
            self._kernel_alive = alive
        if not alive:
            self._request_stop("kernel lost")

    def _report(self, kind: str):
        def report(key: str, trouble: str, reason: str, count: int) -> None:
            self._event(kind, reason=reason, key=key, details={"kind": trouble, "count": count})
        return report

    def _event(self, kind: str, **fields: Any) -> None:
        with self._lock:
            if kind not in self._event_pubs:
                self._event_pubs[kind] = self.session.declare_publisher(self.keys.event(kind))
            pub = self._event_pubs[kind]
        pub.put(encode({"kind": kind, "time": time.time(), **fields}, "bus-event"))

    # -- the control loop ------------------------------------------------------------------------
    def cycle(self) -> None:
        """One control cycle: the reference through the safety layer (or a hold), a step, the state
        published."""
        with self._lock:
            reference, fresh, stop, resume = self._reference, self._fresh, self._stop_reason, \
                self._resume
            self._stop_reason, self._resume, self._fresh = None, False, False
        if stop is not None:
            if not self._stopped:
                self._event("driver_held", reason=stop,
                            details={"arrived_at_seq": self._stop_seq, "at_seq": self.seq})
            self._stopped = True
        elif resume and self._stopped:
            self._stopped = False
            self._event("driver_released", details={"at_seq": self.seq})
        if self._stopped:
            self._jog = None
            with self._lock:
                self._teleop = None
            self._command(self.safety.hold())
        elif self._jog is not None or self._teleop is not None:
            reference, fresh = self._teleoperated(), True
        if not self._stopped and reference is not None:
            limited = self.safety.apply(reference, fresh)
            if limited.reason is not None:
                self.limited += 1
                self._limits(self.keys.cmd("joints"), limited.reason, f"reference {limited.reason}")
            self._command(limited.command)
        self.driver.step(1)
        state = self.driver.state()
        self._watch_tracking(state)
        rates = self.driver.velocities() if self._measures else None
        message = encode(state_message(state, self.seq, self._stopped, rates))
        self.published[self.seq % ROUND_TRIPS] = time.perf_counter()
        self._state_pub.put(message)
        self.seq += 1

    def _teleoperated(self) -> np.ndarray | None:
        """This cycle's reference from the newest twist, or from none after the dead-man timeout
        (then, once the arm is at rest, teleoperation ends: ``None``)."""
        with self._lock:
            m, taken = self._teleop
        safety = self.safety
        if self._jog is None:
            self._jog = Jog(self._motion, self.cell.teleop, self.driver.control_period,
                            safety.position)
            self._jog_held = False
            with self._lock:
                self._reference = None   # the kernel's last reference is not gone back to
            self._event("teleop_started", details={"at_seq": self.seq})
        silent = self.seq - taken >= self._timeout_cycles
        if silent and not self._jog_held:
            self._jog_held = True
            self._event("teleop_held", reason="dead-man timeout", details={
                "last_seq": m["seq"], "taken_at_seq": taken, "held_at_seq": self.seq,
                "silent_s": (self.seq - taken) * self.driver.control_period})
        elif not silent:
            self._jog_held = False
        twist = None if silent else self._jog.world_twist(
            np.asarray(m["linear"], float), np.asarray(m["angular"], float), m["frame"])
        step = self._jog.step(twist, m.get("gripper", self._jog.gripper))
        if step.limited is not None:
            self.limited += 1
            self._limits(self.keys.cmd("teleop"), *step.limited)
        if silent and step.at_rest and np.abs(safety.velocity).max() < AT_REST:
            self._jog = None
            with self._lock:
                if self._teleop is not None and self._teleop[1] == taken:
                    self._teleop = None
        return step.reference

    def _watch_tracking(self, state: CellState) -> None:
        """A protective stop where the arm is, held until a resume, when a joint lags its command
        by more than ``TRACKING_LIMIT`` rad (blocked, or in a collision) or moves faster than
        ``OVERSPEED`` times its velocity limit (pushed)."""
        previous, self._measured = self._measured, state.joints
        if self._stopped or previous is None:
            return
        lag = np.abs(state.joints - self.safety.position[:7])
        speed = np.abs(state.joints - previous) / self.driver.control_period / self._max_speed
        if lag.max() > TRACKING_LIMIT:
            joint = int(np.argmax(lag))
            why = f"joint {joint + 1} lags its command by {lag[joint]:.3f} rad"
        elif speed.max() > OVERSPEED:
            joint = int(np.argmax(speed))
            why = f"joint {joint + 1} moves at {speed[joint]:.2f} times its velocity limit"
        else:
            return
        self.safety.reset(np.r_[state.joints, state.gripper_command])
        self._stopped = True
        self.protective_stops += 1
        self._event("driver_held", reason=f"protective stop: {why} (blocked, or in a collision)",
                    details={"arrived_at_seq": self.seq, "at_seq": self.seq})

    def _command(self, command: np.ndarray) -> None:
        self.driver.command(command[:7], float(command[7]))

    def run(self, duration: float | None = None) -> None:
        """Cycle at the control rate until :meth:`close` (or ``duration`` s)."""
        realtime_gil()
        period = self.driver.control_period
        start = time.perf_counter()
        due = start
        while not self._closing.is_set():
            if duration is not None and time.perf_counter() - start >= duration:
                break
            try:
                self.cycle()
            except Exception as e:   # nothing stops the loop: the next cycles hold, reported
                self._request_stop(f"driver fault: {type(e).__name__}: {e}")
                self.errors(self.keys.state, type(e).__name__, f"control cycle failed: {e}")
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
