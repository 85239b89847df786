"""Zenoh sessions from a cell config's ``bus`` section.

Peer mode with multicast scouting off by default: nothing to start besides the cell's own
processes. The kernel listens on ``bus.listen`` (default ``DEFAULT_ENDPOINT``, loopback); every
other process of the cell (driver, operator's client, recorder) connects to ``bus.connect`` if
the config names endpoints (a router), else to the kernel's ``listen`` endpoints, and listens on
``bus.peer_listen`` (default loopback, a port the system picks): the kernel tells each peer of
the others (gossip scouting), and they connect directly, so a client's stop reaches the driver
in one hop. ``bus.zenoh_config`` names a zenoh config file the sessions start from. In a secured
cell (``bus.tls``) every session holds its role's certificate, mutual TLS is required on every
link and zenoh's access control (:mod:`skillcell.bus.security`) is applied over that file.
"""

from __future__ import annotations

import json
import sys

import zenoh

from skillcell.bus import security
from skillcell.config import Cell
from skillcell.errors import SkillcellError

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
DEFAULT_PEER_ENDPOINT = "tcp/127.0.0.1:0"   # loopback, a port the system picks
SWITCH_INTERVAL_S = 1e-4   # GIL hand-over in a process with a control loop (Python's default: 5 ms)

zenoh.init_log_from_env_or("error")


def kernel_listen(cell: Cell) -> list[str]:
    """The endpoints the kernel listens on."""
    return list(cell.bus.listen) or [_secured(cell, DEFAULT_ENDPOINT)]


def peer_listen(cell: Cell) -> list[str]:
    """The endpoints every other peer listens on."""
    return list(cell.bus.peer_listen) or [_secured(cell, DEFAULT_PEER_ENDPOINT)]


def _secured(cell: Cell, endpoint: str) -> str:
    return endpoint.replace("tcp/", "tls/", 1) if cell.bus.tls else endpoint


def zenoh_config(cell: Cell, role: str, operator: str | None = None) -> zenoh.Config:
    """The zenoh configuration of ``role`` (``security.ROLES``; ``kernel`` is the one the others
    connect to); ``operator``: a client's identity in a secured cell (default: the first one)."""
    if role not in security.ROLES:
        raise ValueError(f"role must be one of {security.ROLES}, got {role!r}")
    bus = cell.bus
    try:
        conf = zenoh.Config.from_file(str(bus.zenoh_config)) if bus.zenoh_config else zenoh.Config()
    except zenoh.ZError as e:
        raise SkillcellError(f"zenoh config {bus.zenoh_config} is not valid: {e}", path=cell.path,
                             field="/bus/zenoh_config") from None
    conf.insert_json5("mode", json.dumps(bus.mode))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(bus.multicast_scouting))
    conf.insert_json5("timestamping/enabled", "true")   # a sample's timestamp names its session
    if role == "kernel":
        conf.insert_json5("listen/endpoints", json.dumps(kernel_listen(cell)))
        conf.insert_json5("connect/endpoints", json.dumps(list(bus.connect)))
    else:
        if bus.mode == "peer":   # a zenoh client reaches the others through its router
            conf.insert_json5("listen/endpoints", json.dumps(peer_listen(cell)))
        connect = list(bus.connect) or kernel_listen(cell)
        conf.insert_json5("connect/endpoints", json.dumps(connect))
    if bus.tls is not None:
        name = security.identity(cell, role, operator)
        conf.insert_json5("transport/link/tls", json.dumps(security.tls_settings(cell, name)))
        conf.insert_json5("access_control", json.dumps(security.access_control(cell)))
    return conf


def open_session(cell: Cell, role: str, operator: str | None = None) -> zenoh.Session:
    """A zenoh session of ``role`` for ``cell``; a clear error if it cannot open (for example a
    kernel's endpoint already taken by another kernel)."""
    try:
        return zenoh.open(zenoh_config(cell, role, operator))
    except zenoh.ZError as e:
        raise SkillcellError(f"zenoh session ({role}) could not open: {e}", path=cell.path,
                             field="/bus") from None


def realtime_gil() -> None:
    """Let this process's threads take the GIL within ``SWITCH_INTERVAL_S``: with Python's 5 ms
    default, a message arriving while the control loop runs waits for it (measured with
    ``tools/bench_bus.py``: the round trip's p99 was several control periods)."""
    sys.setswitchinterval(SWITCH_INTERVAL_S)


def pin_to(cpus: list[int] | None) -> None:
    """Run this process on ``cpus`` only (Linux ``sched_setaffinity``), as real-time control
    processes are: the driver's loop and the kernel's then stop competing for one core (with
    ``tools/bench_bus.py`` on 2 cores, the round trip's p99 went from 2.3 to 1.8 ms). ``None``:
    leave it to the scheduler."""
    if cpus is None:
        return
    import os
    try:
        os.sched_setaffinity(0, set(cpus))
    except (OSError, ValueError) as e:
        raise SkillcellError(f"cannot run on CPUs {cpus} (this machine has {os.cpu_count()}): {e}") from None
