"""Trouble on the bus reported without flooding: one report per key and kind of trouble at most
every ``every`` seconds, carrying how many occurred since the last report of that key and kind."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

ReportFn = Callable[[str, str, str, int], None]   # (key, kind, reason, count) -> None


class Throttled:
    """Calls ``report(key, kind, reason, count)`` for the first trouble of a key and kind, then at
    most once every ``every`` s with the count since (the reason is the newest one's)."""

    def __init__(self, report: ReportFn, every: float = 1.0) -> None:
        self._report, self.every = report, every
        self._lock = threading.Lock()
        self._since: dict[tuple[str, str], int] = {}     # troubles not yet reported
        self._last: dict[tuple[str, str], float] = {}    # time.monotonic() of the last report
        self.total = 0                                   # troubles seen, reported or not

    def __call__(self, key: str, kind: str, reason: str) -> None:
        now = time.monotonic()
        with self._lock:
            self.total += 1
            k = (key, kind)
            count = self._since.get(k, 0) + 1
            if now - self._last.get(k, -float("inf")) < self.every:
                self._since[k] = count
                return
            self._since[k], self._last[k] = 0, now
        self._report(key, kind, reason, count)
