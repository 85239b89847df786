"""Demonstrations recorded from the bus (``skillcell demos record``): the observed state
(``state/observed``) while an operator teleoperates, between the operator's marks on
``cmd/demo`` (``schemas/bus-demo.schema.json``: ``start``, ``stop``, ``discard``), through the
same :class:`~skillcell.demonstrations.Recorder` as the scripted teleoperator, into a
demonstration recording (:class:`~skillcell.demonstrations.DemonstrationWriter`).

States are taken as the kernel takes them (:class:`~skillcell.bus.remote_driver.DriverStates`):
only from the driver found by liveliness, numbered in order and plausible; a state from any
other session is refused (reported as ``events/demo_error``), and a demonstration under way when
the driver is lost or replaced is discarded. At ``start`` the task-parameter frames are taken
from the newest state, with the free
parameters the mark gives and the others drawn (announced in ``events/demo_started``); a sample
is taken every ``1 / rate_hz`` s of the driver's clock (its cycle numbers). ``stop`` writes the
demonstration (``events/demo_recorded``), ``discard`` drops it and counts it in the recording
(``events/demo_discarded``). A malformed or untimely mark is answered with
``events/demo_error``; nothing a message holds stops the recorder.
"""

from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np
import zenoh

from skillcell.bus.codec import BusMessageError, decode, encode
from skillcell.bus.keys import Keys
from skillcell.bus.remote_driver import DriverStates
from skillcell.config import Cell
from skillcell.demonstrations import DemonstrationWriter, Recorder, Take
from skillcell.errors import SkillcellError
from skillcell.skills.parameters import draw_free, free_value, task_frames
from skillcell.state import CellState

RATE_HZ = 10.0   # samples per second of a demonstration, as the scripted teleoperator records


class DemoRecorder:
    """Records demonstrations of skill ``skill`` of ``cell`` from ``session`` into ``writer``;
    ``seed`` draws the free parameters the operator does not give (demonstration k's from
    ``[seed, k]``)."""

    def __init__(self, cell: Cell, session: zenoh.Session, skill: str,
                 writer: DemonstrationWriter, seed: int = 0) -> None:
        self.cell, self.session, self.writer, self.seed = cell, session, writer, seed
        self.skill = cell.skill(skill)
        self.keys = Keys(cell.name)
        every = cell.driver.control_rate_hz / RATE_HZ
        if abs(every - round(every)) > 1e-9:
            raise SkillcellError(f"the control rate must be a multiple of the {RATE_HZ:g} Hz "
                                 "recording rate", path=cell.path, field="/driver/control_rate_hz",
                                 value=cell.driver.control_rate_hz)
        self.recorder = Recorder(round(every), RATE_HZ)
        self.written = 0       # demonstrations written
        self.discarded = 0
        self._lock = threading.Lock()
        self._state: CellState | None = None
        self._seq = -1         # the newest state's cycle number
        self._pubs: dict[str, zenoh.Publisher] = {}
        self._mark = session.declare_subscriber(self.keys.cmd("demo"), self._on_mark)
        self.states = DriverStates(cell, session, report=self._refused,
                                   on_change=self._on_driver, on_state=self._on_state)

    def _on_state(self, seq: int, state: CellState) -> None:
        with self._lock:
            cycles = seq - self._seq if 0 <= self._seq < seq else 1
            self._state, self._seq = state, seq
            self.recorder.cycle(lambda: state, cycles)

    def _on_driver(self, change: str, name: str, session: str, reason: str) -> None:
        """A driver found or lost: the states before it are not this driver's."""
        if change == "refused":
            self._event("error", reason=reason, details={"driver": name, "session": session})
            return
        with self._lock:
            self._state, self._seq = None, -1
            if self.recorder.recording:
                self._discard({"reason": f"driver {name} {change} during the demonstration"})

    def _refused(self, key: str, kind: str, reason: str, count: int) -> None:
        self._event("error", key=key, reason=f"state refused: {reason}",
                    details={"kind": kind, "count": count})

    def _on_mark(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        try:
            m = decode(sample.payload.to_bytes(), "bus-demo", key)
            allowed, operator = self.cell.bus.operators, m.get("operator")
            if allowed and operator not in allowed:
                raise BusMessageError(f"operator {operator!r} may not mark demonstrations here "
                                      f"(allowed: {', '.join(allowed)})", field="/operator",
                                      value=operator)
            with self._lock:
                getattr(self, f"_{m['mark']}")(m)
        except SkillcellError as e:
            self._event("error", key=key, reason=str(e))
        except Exception as e:   # whatever a mark does, the recorder goes on
            self._event("error", key=key, reason=f"{type(e).__name__}: {e}")

    def _start(self, m: dict[str, Any]) -> None:
        if self.recorder.recording:
            raise BusMessageError("a demonstration is under way: stop or discard it first")
        state = self._state
        if state is None:
            raise BusMessageError(f"no state from the driver yet on {self.keys.state}")
        k = self.written
        seed = int(np.random.SeedSequence([self.seed, k]).generate_state(1)[0])
        free = draw_free(self.cell, self.skill, np.random.default_rng(seed), state)
        free |= {name: free_value(self.cell, self.skill, name, list(values), state)
                 for name, values in m.get("free", {}).items()}
        frames = task_frames(self.cell, self.skill, state, free)
        names = tuple(p.name for p in self.skill.free)
        self.recorder.start(Take(self.skill.name, self.skill.objects, frames, names, seed), state)
        self._event("started", details={"index": k, "at_seq": self._seq},
                    free={n: free[n].tolist() for n in names})

    def _stop(self, m: dict[str, Any]) -> None:
        if not self.recorder.recording:
            raise BusMessageError("no demonstration under way: start one first")
        demo = self.recorder.finish(self.written)
        self.writer.write(demo)
        self.written += 1
        self._event("recorded", details={"index": demo.index, "samples": len(demo.t),
                                         "duration_s": float(demo.t[-1]), "at_seq": self._seq})

    def _discard(self, m: dict[str, Any]) -> None:
        if not self.recorder.recording:
            raise BusMessageError("no demonstration under way to discard")
        self.recorder.discard()
        reason = m.get("reason", "discarded by the operator")
        self.writer.discard(self.skill.name, reason)
        self.discarded += 1
        self._event("discarded", reason=reason)

    def _event(self, what: str, **fields: Any) -> None:
        kind = f"demo_{what}"
        if kind not in self._pubs:
            self._pubs[kind] = self.session.declare_publisher(self.keys.event(kind))
        self._pubs[kind].put(encode({"kind": kind, "time": time.time(), "skill": self.skill.name,
                                     **fields}, "bus-event"))

    def close(self) -> None:
        """Stop listening (a demonstration under way is dropped, not written)."""
        self.states.close()
        self._mark.undeclare()
        with self._lock:
            self.recorder.discard()
