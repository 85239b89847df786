"""The control loop over zenoh on loopback, as a cell runs it: the driver (PyBullet DIRECT, its
own process) steps at the control rate and publishes the observed state; the kernel side takes
each state and answers with the next joint reference from Ruckig (the motion path every skill
takes: jerk-limited moves through joint waypoints about the home posture). Prints:

- the state publication rate the driver held, and its overruns (cycles started a period late);
- the states the kernel side received per second, and the longest gap between two;
- state-to-reference round trip p50, p99 and max (from the driver publishing state k to it
  receiving the first reference sent after the kernel had state k), and the kernel's share;
- Ruckig's cycle time p50 and p99;
- messages lost: gaps in the numbers of states and of references;
- with ``--web GTN``: the load a ``skillcell web`` page server adds (its own process, one page
  reading its stream): the states it receives and their bytes per second, the states it sends the
  page, and its CPU time; compare the figures above with and without it.

    python tools/bench_bus.py [cells/scrabble-task1.yaml] [--seconds 10] [--no-pin] [--json FILE]
                              [--web runs/scrabble-task1/gtn.json]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import multiprocessing as mp
import socket
import sys
import time
from pathlib import Path

import numpy as np

from skillcell.bus.remote_driver import BusDriver
from skillcell.bus.session import open_session, pin_to
from skillcell.config import load_cell
from skillcell.execution.motion import JointReference, MotionPath
from skillcell.operate import split_cpus

ROOT = Path(__file__).resolve().parents[1]
SWING = np.array([0.4, 0.3, -0.4, 0.3, 0.4, -0.3, 0.6])   # rad about home, per waypoint
WAYPOINT_S = 0.5


class TimedBusDriver(BusDriver):
    """The kernel's driver across the bus, timing its own share of each round trip: from a
    state's arrival (zenoh's callback) to the reference sent after it."""

    def __init__(self, *a, **kw) -> None:
        super().__init__(*a, **kw)
        self.arrived = 0.0
        self.handling: list[float] = []

    def _on_state(self, sample) -> None:
        t = time.perf_counter()
        super()._on_state(sample)
        self.arrived = t

    def command(self, joints, gripper) -> None:
        if self.arrived:
            self.handling.append(time.perf_counter() - self.arrived)
        super().command(joints, gripper)


def on_port(cell_path: Path, port: int):
    cell = load_cell(cell_path)
    return dataclasses.replace(cell, bus=dataclasses.replace(cell.bus, listen=(f"tcp/127.0.0.1:{port}",),
                                                             connect=()))


def driver_process(cell_path: Path, port: int, done, out: mp.Queue, cpus: list[int] | None) -> None:
    """The driver in real time until ``done`` (an event) is set: the motion's cycles, however
    long a loaded machine makes them take."""
    import threading

    from skillcell.bus.driver_node import DriverNode
    from skillcell.plugins import load_driver
    pin_to(cpus)
    cell = on_port(cell_path, port)
    session = open_session(cell, "driver")
    node = DriverNode(cell, load_driver(cell, gui=False), session, "bench")
    threading.Thread(target=lambda: (done.wait(), node.close()), daemon=True).start()
    t0 = time.perf_counter()
    node.run()
    wall = time.perf_counter() - t0
    out.put({"cycles": node.seq, "wall_s": wall, "overruns": node.overruns, "round_trips": node.round_trips,
             "references": node.references, "references_lost": node.references_lost})
    node.undeclare()
    session.close()


def web_process(cell_path: Path, port: int, gtn: Path, ready: mp.Event, start: mp.Event,
                stop: mp.Event, out: mp.Queue) -> None:
    """A page server on the bench's bus and one page reading its stream, measured from ``start``
    until ``stop`` (the motion)."""
    import urllib.request

    from skillcell.web.server import WebServer
    with WebServer(on_port(cell_path, port), gtn, port=0, token="bench") as web:
        ready.set()
        page_states, page_bytes = 0, 0
        with urllib.request.urlopen(web.url + "api/stream", timeout=10) as stream:
            for line in stream:
                if not start.is_set():
                    continue
                if not page_bytes:
                    before, cpu0, t0 = web.feed.rates(), time.process_time(), time.perf_counter()
                page_bytes += len(line)
                page_states += line.startswith(b'data: {"seq"')
                if stop.is_set():
                    break
            wall, cpu = time.perf_counter() - t0, time.process_time() - cpu0
        after = web.feed.rates()
    out.put({"wall_s": wall, "cpu_share": cpu / wall,
             "bus_states_per_s": (after["states_in"] - before["states_in"]) / wall,
             "bus_bytes_per_s": (after["bytes_in"] - before["bytes_in"]) / wall,
             "page_states_per_s": page_states / wall, "page_bytes_per_s": page_bytes / wall})


def swings(cell, n: int) -> JointReference:
    home = np.asarray(cell.robot.home, float)
    joints = np.array([home + SWING * (1 if k % 2 else -1) if k % 3 else home for k in range(1, n + 1)])
    t = WAYPOINT_S * np.arange(1, n + 1)
    return JointReference(t, joints, np.full(n, cell.robot.gripper_max))


def pct(x, q) -> float:
    return float(np.percentile(x, q)) if len(x) else float("nan")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("cell", nargs="?", type=Path, default=ROOT / "cells" / "scrabble-task1.yaml")
    ap.add_argument("--seconds", type=float, default=10.0, help="s of motion (default 10)")
    ap.add_argument("--json", type=Path, help="also write the figures here")
    ap.add_argument("--no-pin", action="store_true", help="leave both processes to the scheduler (default: "
                    "the driver on the first CPU, the kernel side on the others, as skillcell run --pin)")
    ap.add_argument("--web", type=Path, metavar="GTN",
                    help="also run a skillcell web page server (drawing this GTN) and one page")
    args = ap.parse_args(argv)
    split = None if args.no_pin else split_cpus()
    kernel_cpus, driver_cpus = split or (None, None)
    pin_to(kernel_cpus)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    cell = on_port(args.cell, port)
    session = open_session(cell, "kernel")
    bus = TimedBusDriver(cell, session)
    received_at: list[float] = []
    watch = session.declare_subscriber(bus.keys.state, lambda _: received_at.append(time.perf_counter()))
    ctx = mp.get_context("spawn")
    out = ctx.Queue()
    if args.web:
        web_ready, web_start, web_stop = ctx.Event(), ctx.Event(), ctx.Event()
        web_out = ctx.Queue()
        web = ctx.Process(target=web_process, args=(args.cell, port, args.web, web_ready,
                                                    web_start, web_stop, web_out))
        web.start()
        web_ready.wait(60)
    lead = 2.0   # s of driver cycles before and after the motion
    done = ctx.Event()
    child = ctx.Process(target=driver_process, args=(args.cell, port, done, out, driver_cpus))
    child.start()
    deadline = time.monotonic() + 60
    while bus.seq < 0 and time.monotonic() < deadline:   # the driver's process starts
        time.sleep(0.05)
    time.sleep(lead / 2)
    received_at.clear()
    motion = MotionPath(cell.robot, bus)
    n = int(args.seconds / WAYPOINT_S)
    t0 = time.perf_counter()
    if args.web:
        web_start.set()
    run = motion.execute(swings(cell, n))
    motion_s = time.perf_counter() - t0
    if args.web:
        web_stop.set()
    time.sleep(lead)
    done.set()
    d = out.get(timeout=60)
    child.join(timeout=30)
    if args.web:
        page = web_out.get(timeout=30)
        web.join(timeout=30)
    watch.undeclare()
    bus.close()
    session.close()
    rtt = 1e3 * np.array(d["round_trips"])
    ruckig = 1e6 * np.array(run.ruckig_seconds)
    handling = 1e3 * np.array(bus.handling)
    gaps = 1e3 * np.diff(received_at)
    figures = {
        "pinned": {"kernel": kernel_cpus, "driver": driver_cpus},
        "control_rate_hz": cell.driver.control_rate_hz,
        "driver_rate_hz": d["cycles"] / d["wall_s"], "driver_overruns": d["overruns"],
        "driver_cycles": d["cycles"],
        "motion_s": motion_s, "motion_cycles": run.cycles,
        "kernel_states_per_s": len(received_at) / (received_at[-1] - received_at[0]),
        "kernel_longest_gap_ms": float(gaps.max()), "kernel_gaps_over_2ms": int((gaps > 2.0).sum()),
        "round_trip_ms": {"p50": pct(rtt, 50), "p99": pct(rtt, 99), "max": float(rtt.max()), "n": len(rtt)},
        "kernel_share_ms": {"p50": pct(handling, 50), "p99": pct(handling, 99)},
        "ruckig_us": {"p50": pct(ruckig, 50), "p99": pct(ruckig, 99), "n": len(ruckig)},
        "lost": {"states": bus.lost_states, "states_refused": bus.refused, "references": d["references_lost"],
                 "references_sent": bus.commands, "references_received": d["references"]},
    }
    if args.web:
        figures["web"] = page
    pinned = f"driver on CPU {driver_cpus}, kernel on {kernel_cpus}" if split else "not pinned"
    print(f"control loop over zenoh on loopback ({cell.name}, {args.seconds:g} s of motion, "
          f"{run.cycles} control cycles; {pinned}):")
    print(f"  state publication: {figures['driver_rate_hz']:.1f} Hz held of {cell.driver.control_rate_hz:g} "
          f"({d['overruns']} overruns in {d['cycles']} cycles)")
    print(f"  states at the kernel: {figures['kernel_states_per_s']:.1f} per s, longest gap "
          f"{figures['kernel_longest_gap_ms']:.2f} ms, {figures['kernel_gaps_over_2ms']} gaps over 2 ms")
    r = figures["round_trip_ms"]
    print(f"  state -> reference round trip: p50 {r['p50']:.3f} ms, p99 {r['p99']:.3f} ms, "
          f"max {r['max']:.3f} ms ({r['n']} answered)")
    k = figures["kernel_share_ms"]
    print(f"    of which the kernel (state arrived -> reference sent): p50 {k['p50']:.3f} ms, "
          f"p99 {k['p99']:.3f} ms; the rest: the two zenoh hops")
    ruck = figures["ruckig_us"]
    print(f"  Ruckig cycle: p50 {ruck['p50']:.1f} us, p99 {ruck['p99']:.1f} us")
    lost = figures["lost"]
    print(f"  lost: {lost['states']} states ({lost['states_refused']} refused as malformed), "
          f"{lost['references']} references "
          f"({lost['references_received']} of {lost['references_sent']} references received)")
    if args.web:
        print(f"  web page server: {page['bus_states_per_s']:.0f} states/s from the bus "
              f"({page['bus_bytes_per_s'] / 1e3:.0f} kB/s), "
              f"{page['page_states_per_s']:.1f} states/s to the page "
              f"({page['page_bytes_per_s'] / 1e3:.1f} kB/s), "
              f"{100 * page['cpu_share']:.0f}% of a CPU")
    if args.json:
        args.json.write_text(json.dumps(figures, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
