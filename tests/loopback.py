"""Cells for tests on their own loopback port: a free port, and Task-1's config listening on one."""

from __future__ import annotations

import socket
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
