"""Helpers of the executor tests, light to import in a worker process: an item that kills its
worker, the processes this one started, a dataset without its wall times."""

import os
from pathlib import Path

KILLER = 3


def square(x: int) -> int:
    """``x * x``; the process taking :data:`KILLER` exits at once, as a crashed worker does."""
    if x == KILLER:
        os._exit(7)
    return x * x


def nothing() -> None:
    """Set-up with nothing to load."""


def timeless(dataset) -> dict:
    """The dataset as its file holds it, each plan's wall time (``seconds``) left out."""
    d = dataset.to_dict()
    for p in d["problems"]:
        p.get("plan", {}).pop("seconds", None)
    return d


def pids() -> list[int]:
    return [int(p) for p in os.listdir("/proc") if p.isdigit()]


def descends(pid: int, ancestor: int) -> bool:
    """Whether process ``pid`` was started by ``ancestor``, or by a process it started."""
    while pid > 1:
        try:
            pid = int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])
        except OSError:
            return False
        if pid == ancestor:
            return True
    return False
