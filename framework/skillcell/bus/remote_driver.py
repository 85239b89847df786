"""The kernel's view of a driver across the bus: a :class:`~skillcell.execution.driver.Driver`
whose state is the newest ``state/observed`` message and whose commands go out on
``cmd/joints``. :meth:`BusDriver.step` waits for the driver's next cycles, so the same motion
code that runs a simulator in lock-step runs a cell in real time at the driver's rate.

A state is taken (:class:`DriverStates`, which every client acting on states uses) only from the
zenoh session of the driver found by liveliness (``source``: the first driver token seen; a
second driver while it lives is refused and reported; the session id is in each sample's
timestamp), numbered after the state before
and not further ahead than the time since allows, and plausible: no joint moved faster than
``JUMP_SHARE`` times its velocity limit since the state before, unit quaternions, and the
velocities measured with it (if any) no joint faster than that either and one per object of the
cell. Anything else is refused and reported, never planned on.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import numpy as np
import zenoh

from skillcell.bus.codec import (
    BusMessageError,
    decode,
    encode,
    state_from_message,
    velocities_from_message,
)
from skillcell.bus.keys import Keys
from skillcell.bus.reports import ReportFn, Throttled
from skillcell.bus.session import realtime_gil
from skillcell.config import Cell
from skillcell.errors import SkillcellError
from skillcell.execution.driver import CellVelocities
from skillcell.state import CellState

DriverChange = Callable[[str, str, str, str], None]   # (found|lost|refused, name, session, why)

TIMEOUT_CYCLES = 1000   # control periods without a new state before the driver is called lost
JUMP_SHARE = 2.0        # a joint faster than this share of its velocity limit is implausible
JUMP_SLACK = 0.02       # rad a joint may move beyond that (the simulator's contact pushes)
AHEAD_SLACK = 1000      # cycles a state's number may run ahead of the time since the one before
UNIT = 1e-3             # tolerance on a quaternion's norm


class DriverLost(RuntimeError):
    """The driver stopped publishing its state (or its liveliness token disappeared): what was
    under way ends (not a user's error, so not a :class:`SkillcellError`)."""


StateFn = Callable[[int, CellState], None]   # (cycle number, state) of each state taken


class DriverStates:
    """The states of ``cell``'s driver over ``session``, taken as the module says; each one
    taken is passed to ``on_state`` (outside any lock held here), each refusal to ``report``
    (throttled), each driver found, lost or refused to ``on_change``."""

    def __init__(self, cell: Cell, session: zenoh.Session, report: ReportFn | None = None,
                 on_change: DriverChange | None = None, on_state: StateFn | None = None) -> None:
        self.cell = cell
        self.keys = Keys(cell.name)
        self.control_period = 1.0 / cell.driver.control_rate_hz
        self._cond = threading.Condition()
        self._state: CellState | None = None
        self._velocities: CellVelocities | None = None   # measured with the newest state
        self._seq = -1
        self.refused = 0        # state messages refused (malformed, foreign, implausible)
        self.received = 0       # state messages taken
        self.source: str | None = None   # zenoh session id of the driver states are taken from
        self._max_speed = JUMP_SHARE * np.asarray(cell.robot.limits.velocity, float)
        self._report = Throttled(report or (lambda *a: None))
        self._on_change = on_change or (lambda *a: None)
        self._on_taken = on_state or (lambda *a: None)
        self.lost_states = 0    # gaps in their numbers
        self.lost: str | None = None   # set from outside (liveliness) to fail the next wait
        self.last_received: float | None = None   # time.monotonic() of the newest state
        self._sub = session.declare_subscriber(self.keys.state, self._on_state)
        self._tokens = session.liveliness().declare_subscriber(self.keys.alive_drivers,
                                                               self._on_token, history=True)

    def _on_token(self, sample: zenoh.Sample) -> None:
        name, session = self.keys.driver_of(str(sample.key_expr))
        if sample.kind == zenoh.SampleKind.DELETE:
            if session != self.source:
                return
            self.lost = f"driver {name} of {self.cell.name} disappeared"
            self.take_from(None)
            self._on_change("lost", name, session, self.lost)
        elif self.source is None:
            self.lost = None
            self.take_from(session)
            self._on_change("found", name, session, "")
        elif session != self.source:
            self._on_change("refused", name, session,
                            f"a second driver ({name}, session {session}) refused: states are "
                            f"taken from session {self.source} only")

    def _on_state(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        stamp = sample.timestamp
        sender = None if stamp is None else str(stamp.get_id())
        if sender is None or sender != self.source:
            self._refuse(key, "foreign", f"state from session {sender}, not the driver's "
                         f"({self.source})")
            return
        try:
            m = decode(sample.payload.to_bytes(), "bus-state", key)
        except BusMessageError as e:
            self._refuse(key, "malformed", str(e))
            return
        state, rates = state_from_message(m), velocities_from_message(m)
        with self._cond:
            why = self._implausible(m["seq"], state) or self._implausible_rates(rates)
            if why is not None:
                self.refused += 1
        if why is not None:
            self._report(key, "implausible", f"state {m['seq']} refused: {why}")
            return
        with self._cond:
            self.received += 1
            if self._seq >= 0 and m["seq"] > self._seq + 1:
                self.lost_states += m["seq"] - self._seq - 1
            self._state, self._seq, self.last_received = state, m["seq"], time.monotonic()
            self._velocities = rates
            self._cond.notify_all()
        self._on_taken(m["seq"], state)

    def _refuse(self, key: str, kind: str, reason: str) -> None:
        with self._cond:
            self.refused += 1
        self._report(key, kind, reason)

    def _implausible(self, seq: int, state: CellState) -> str | None:
        """Why the state numbered ``seq`` cannot follow the one before, or ``None``."""
        norms = [np.linalg.norm(state.ee[3:])] + [np.linalg.norm(p[3:]) for p in state.objects.values()]
        if np.any(np.abs(np.asarray(norms) - 1) > UNIT):
            return "a quaternion is not of unit norm"
        if set(state.objects) != set(self.cell.objects):
            return "its objects are not the cell's"
        if self._state is None:
            return None
        if seq <= self._seq:
            return f"numbered {seq}, not after {self._seq}"
        elapsed = time.monotonic() - self.last_received
        if seq - self._seq > elapsed / self.control_period * 2 + AHEAD_SLACK:
            return f"numbered {seq}, too far ahead of {self._seq} after {elapsed:.3f} s"
        dt = (seq - self._seq) * self.control_period
        if np.any(np.abs(state.joints - self._state.joints) > self._max_speed * dt + JUMP_SLACK):
            return "a joint moved faster than the arm can"
        return None

    def _implausible_rates(self, rates: CellVelocities | None) -> str | None:
        """Why the velocities that came with a state cannot be the arm's, or ``None``."""
        if rates is None:
            return None
        if set(rates.objects) != set(self.cell.objects):
            return "its velocities' objects are not the cell's"
        if np.any(np.abs(rates.joints) > self._max_speed):
            return "a joint's velocity is faster than the arm can move"
        return None

    def take_from(self, source: str | None) -> None:
        """Take states from the zenoh session ``source`` only (``None``: from none), anew."""
        with self._cond:
            self.source, self._state, self._seq = source, None, -1
            self._velocities = None

    @property
    def seq(self) -> int:
        """The newest state's cycle number (-1 before the first)."""
        return self._seq

    @property
    def newest(self) -> CellState | None:
        """The newest state taken (None before the first, and since the driver changed)."""
        return self._state

    def close(self) -> None:
        self._tokens.undeclare()
        self._sub.undeclare()


class BusDriver(DriverStates):
    """The driver of ``cell`` over ``session``: its states (:class:`DriverStates`), waited for
    cycle by cycle, and the joint references sent to it."""

    def __init__(self, cell: Cell, session: zenoh.Session, timeout_cycles: int = TIMEOUT_CYCLES,
                 report: ReportFn | None = None, on_change: DriverChange | None = None) -> None:
        realtime_gil()   # the motion loop waits on states that zenoh's callbacks deliver
        self.commands = 0
        self._pub = session.declare_publisher(Keys(cell.name).cmd("joints"))
        super().__init__(cell, session, report, on_change)
        self.timeout = timeout_cycles * self.control_period

    def _wait(self, until_seq: int) -> None:
        with self._cond:
            if not self._cond.wait_for(lambda: self._seq >= until_seq or self.lost is not None,
                                       timeout=self.timeout):
                raise DriverLost(f"no state on {self.keys.state} for {self.timeout:.2f} s")
            if self.lost is not None:
                raise DriverLost(self.lost)

    def state(self) -> CellState:
        if self._state is None:
            self._wait(0)
        return self._state

    def velocities(self) -> CellVelocities | None:
        """The velocities measured with the newest state (``None``: its driver measures none;
        :class:`~skillcell.execution.driver.Velocities`)."""
        self.state()
        return self._velocities

    def command(self, joints: np.ndarray, gripper: float) -> None:
        self._pub.put(encode({"seq": self.commands, "state_seq": self._seq,
                              "joints": np.asarray(joints, float).tolist(),
                              "gripper": max(float(gripper), 0.0)}))   # Ruckig may undershoot 0 by 1e-6
        self.commands += 1

    def step(self, cycles: int = 1) -> None:
        """Wait until the driver has run ``cycles`` more control cycles."""
        self._wait(self._seq + cycles)

    def reset(self, joints: np.ndarray, gripper: float, objects: dict[str, np.ndarray]) -> None:
        raise SkillcellError("a cell on the bus is not reset by its kernel: start its driver in the "
                             "state wanted (skillcell driver CELL --problem K)")

    def close(self) -> None:
        super().close()
        self._pub.undeclare()
