"""The kernel's view of a driver across the bus: a :class:`~skillcell.execution.driver.Driver`
whose state is the newest ``state/observed`` message and whose commands go out on
``cmd/joints``. :meth:`BusDriver.step` waits for the driver's next cycles, so the same motion
code that runs a simulator in lock-step runs a cell in real time at the driver's rate.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import zenoh

from skillcell.bus.codec import BusMessageError, decode, encode, state_from_message
from skillcell.bus.keys import Keys
from skillcell.bus.session import realtime_gil
from skillcell.config import Cell
from skillcell.errors import SkillcellError
from skillcell.state import CellState

TIMEOUT_CYCLES = 1000   # control periods without a new state before the driver is called lost


class DriverLost(RuntimeError):
    """The driver stopped publishing its state (or its liveliness token disappeared): what was
    under way ends (not a user's error, so not a :class:`SkillcellError`)."""


class BusDriver:
    """The driver of ``cell`` over ``session``."""

    def __init__(self, cell: Cell, session: zenoh.Session, timeout_cycles: int = TIMEOUT_CYCLES) -> None:
        realtime_gil()   # the motion loop waits on states that zenoh's callbacks deliver
        self.cell = cell
        self.keys = Keys(cell.name)
        self.control_period = 1.0 / cell.driver.control_rate_hz
        self.timeout = timeout_cycles * self.control_period
        self._cond = threading.Condition()
        self._state: CellState | None = None
        self._seq = -1
        self.commands = 0
        self.refused = 0        # state messages that did not validate
        self.received = 0       # state messages taken
        self.lost_states = 0    # gaps in their numbers
        self.lost: str | None = None   # set from outside (liveliness) to fail the next wait
        self.last_received: float | None = None   # time.monotonic() of the newest state
        self._pub = session.declare_publisher(self.keys.cmd("joints"))
        self._sub = session.declare_subscriber(self.keys.state, self._on_state)

    def _on_state(self, sample: zenoh.Sample) -> None:
        try:
            m = decode(sample.payload.to_bytes(), "bus-state", str(sample.key_expr))
        except BusMessageError:
            self.refused += 1
            return
        state = state_from_message(m)
        with self._cond:
            self.received += 1
            if self._seq >= 0 and m["seq"] > self._seq + 1:
                self.lost_states += m["seq"] - self._seq - 1
            self._state, self._seq, self.last_received = state, m["seq"], time.monotonic()
            self._cond.notify_all()

    @property
    def seq(self) -> int:
        """The newest state's cycle number (-1 before the first)."""
        return self._seq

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
        self._sub.undeclare()
        self._pub.undeclare()
