"""Cells for tests on their own loopback port: a free port, Task-1's config listening on one, its
processes ended, and waiting for what they do."""

from __future__ import annotations

import signal
import socket
import subprocess
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SHIPPED_BUS = "bus: {mode: peer, multicast_scouting: false}"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def task1_on_free_port(folder: Path, bus: str = "", name: str = "cell.yaml") -> Path:
    """Task-1's config written to ``folder/name`` with its bus listening on a free loopback
    port; ``bus``: more fields of the bus mapping (``", operators: [alice]"``)."""
    text = (ROOT / "cells" / "scrabble-task1.yaml").read_text()
    assert SHIPPED_BUS in text, "the shipped bus line changed"
    text = text.replace(SHIPPED_BUS, f'bus: {{mode: peer, multicast_scouting: false, '
                                     f'listen: ["tcp/127.0.0.1:{free_port()}"]{bus}}}')
    (folder / name).write_text(text)
    return folder / name


def end(process: subprocess.Popen, timeout: float = 15.0) -> None:
    """``process`` ended: asked with SIGTERM, killed if it is still there after ``timeout`` s."""
    if process.poll() is None:
        process.send_signal(signal.SIGTERM)
    try:
        process.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()


def wait_for(ok, timeout: float, what: str, poll: float = 0.01):
    """``ok()``'s first true value within ``timeout`` s (polled every ``poll`` s); else an
    AssertionError naming ``what``."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if (value := ok()):
            return value
        time.sleep(poll)
    raise AssertionError(f"no {what} within {timeout} s")
