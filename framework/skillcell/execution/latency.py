"""Where the time between two skills goes: the computation from the end of one skill's motion to
the start of the next one's (a decision's latency), by part."""

from __future__ import annotations

import time
from collections.abc import Iterator, Mapping
from contextlib import contextmanager

PARTS = ("gtn", "retrieval", "ik", "settle")   # timed parts; the rest of a latency is "checks"


class Latency:
    """A stopwatch over one decision's latency at a time. Parts exclude each other: a part timed
    inside another (the lookahead's IK inside a reference check) counts for itself alone, and
    time in no part counts as ``checks``."""

    def __init__(self) -> None:
        self.lap: dict[str, float] = {}    # ms of the latency stopped last: total, parts, checks
        self.calls: dict[str, int] = {}    # and how often each part was timed in it
        self.start()

    def start(self) -> None:
        """Begin a latency now (a motion ended), every part at zero."""
        self._t0 = self._since = time.perf_counter()
        self._seconds = dict.fromkeys(PARTS, 0.0)
        self._calls = dict.fromkeys(PARTS, 0)
        self._open: list[str] = []

    @contextmanager
    def part(self, name: str) -> Iterator[None]:
        """Time the block as part ``name`` (one of ``PARTS``), less the parts timed inside it."""
        assert name in PARTS, f"no latency part {name}"
        self._switch()
        self._open.append(name)
        self._calls[name] += 1
        try:
            yield
        finally:
            self._switch()
            self._open.pop()

    def _switch(self) -> None:
        now = time.perf_counter()
        if self._open:
            self._seconds[self._open[-1]] += now - self._since
        self._since = now

    def stop(self) -> dict[str, float]:
        """End the latency now (a motion starts); :attr:`lap` and :attr:`calls` become its own."""
        total = 1e3 * (time.perf_counter() - self._t0)
        parts = {name: 1e3 * s for name, s in self._seconds.items()}
        self.lap = {"total": total, **parts, "checks": max(total - sum(parts.values()), 0.0)}
        self.calls = dict(self._calls)
        return self.lap


def describe(lap: Mapping[str, float]) -> str:
    """One line for a latency (a :attr:`Latency.lap`): its total and its parts, ms."""
    parts = ", ".join(f"{k} {lap[k]:.1f}" for k in (*PARTS, "checks") if k in lap)
    return f"latency {lap['total']:.1f} ms" + (f" ({parts})" if parts else "")
