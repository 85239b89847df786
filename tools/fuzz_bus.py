"""Fuzz a running cell over its bus, on loopback only, for a bounded time: the cell's driver (and
its kernel, given a GTN) as `skillcell` processes on a free loopback port, and a hostile peer
sending generated messages on every key the cell reads (``cmd/**``, ``state/observed``, the
``plan`` and ``status`` queries): malformed JSON, non-finite numbers, huge integers, deep
nesting, repeated keys, wrong types, damaged valid messages, and valid joint references anywhere
in (and past) the joint space. Prints what was sent, answered and refused, whether the cell is
alive after, and whether the arm kept its limits (from the driver's own states):

    python tools/fuzz_bus.py [cells/scrabble-task1.yaml] [--seconds 30] [--gtn FILE] [--seed 0]

Exits 1 if a process of the cell died or stopped publishing or answering. The arm's figures
are measured, not judged: references into the platform push the emulated arm off its command,
which the driver answers with a protective stop (counted).
"""

from __future__ import annotations

import argparse
import json
import socket
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np

from skillcell.bus.codec import BusMessageError, decode, encode
from skillcell.bus.keys import Keys
from skillcell.bus.session import open_session
from skillcell.config import load_cell
from skillcell.execution.safety import robot_limits

ROOT = Path(__file__).resolve().parents[1]
START_S = 60.0
WEIGHTS = {"cmd/joints": 20.0, "cmd/resume": 3.0, "cmd/stop": 0.2}   # of each key (others 1)
NASTY = [b"NaN", b"-Infinity", b"1e999", b"9" * 5000, b"[" * 3000, b"\x00", b"\xff", b'"', b"{}",
         b"null", b"true", b"-0", b"[]", b'"\\ud800"']


def on_free_port(cell_path: Path, folder: Path) -> Path:
    """A copy of the cell config whose bus listens on a free loopback port (and nowhere else)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    import yaml
    config = yaml.safe_load(cell_path.read_text())
    config["bus"] = {"mode": "peer", "multicast_scouting": False,
                     "listen": [f"tcp/127.0.0.1:{port}"]}
    path = folder / cell_path.name
    path.write_text(yaml.safe_dump(config, sort_keys=False))
    return path


class Fuzzer:
    """Generated payloads for each key, from ``rng``."""

    def __init__(self, rng: np.random.Generator, cell) -> None:
        self.rng, self.cell = rng, cell
        self.limits = robot_limits(cell.robot)

    def value(self, depth: int = 0):
        """A JSON value of any kind, nested up to 3 deep."""
        r = self.rng
        kind = int(r.integers(8 if depth < 3 else 5))
        if kind == 0:
            return None if r.integers(2) else bool(r.integers(2))
        if kind == 1:
            return float(r.normal(0, 10.0 ** r.integers(0, 6)))
        if kind == 2:
            return int(r.integers(-(2**62), 2**62))
        if kind in (3, 4):
            return "x" * int(r.integers(0, 30))
        if kind == 5:
            return [self.value(depth + 1) for _ in range(int(r.integers(0, 8)))]
        if kind == 6:
            return {f"k{int(r.integers(5))}": self.value(depth + 1) for _ in range(int(r.integers(5)))}
        return [float(x) for x in r.normal(0, 2, 7)]

    def joints(self) -> bytes:
        """A valid joint reference anywhere within 1 rad of the joint space."""
        lim, r = self.limits, self.rng
        q = r.uniform(lim.lower[:7] - 1, lim.upper[:7] + 1)
        return encode({"seq": int(r.integers(0, 2**31)), "state_seq": -1, "joints": q.tolist(),
                       "gripper": float(r.uniform(0, 0.2))})

    def damaged(self, valid: bytes) -> bytes:
        raw, r = bytearray(valid), self.rng
        for _ in range(int(r.integers(1, 4))):
            i = int(r.integers(0, len(raw)))
            op = int(r.integers(3))
            if op == 0:
                raw[i] ^= 1 << int(r.integers(8))
            elif op == 1:
                raw = raw[:i]
                break
            else:
                raw[i:i] = NASTY[int(r.integers(len(NASTY)))]
        return bytes(raw)

    def payload(self, valid: bytes) -> bytes:
        kind = int(self.rng.integers(4))
        if kind == 0:
            return json.dumps(self.value(), allow_nan=True).encode()
        if kind == 1:
            return self.damaged(valid)
        if kind == 2:
            return bytes(self.rng.integers(0, 256, int(self.rng.integers(0, 200)), dtype=np.uint8))
        return valid


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("cell", nargs="?", type=Path, default=ROOT / "cells" / "scrabble-task1.yaml")
    ap.add_argument("--seconds", type=float, default=30.0, help="s of fuzzing (default 30)")
    ap.add_argument("--gtn", type=Path, help="a GTN file: the cell's kernel runs too (default: "
                    "runs/<cell>/gtn.json if it exists)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--rate", type=float, default=2000.0, help="messages a second (default 2000)")
    ap.add_argument("--json", type=Path, help="also write the figures here")
    args = ap.parse_args(argv)
    folder = Path(tempfile.mkdtemp(prefix="skillcell-fuzz-"))
    path = on_free_port(args.cell, folder)
    cell = load_cell(path)
    keys = Keys(cell.name)
    gtn = args.gtn or ROOT / "runs" / cell.name / "gtn.json"
    procs = {"driver": [sys.executable, "-m", "skillcell", "driver", str(path)]}
    if gtn.is_file():
        procs["kernel"] = [sys.executable, "-m", "skillcell", "kernel", str(path), "--gtn", str(gtn)]
    session = open_session(cell, "kernel" if "kernel" not in procs else "client")
    states, events = [], []
    me = str(session.info.zid())
    subs = [session.declare_subscriber(keys.state, lambda s: states.append(s.payload.to_bytes())
                                       if s.timestamp and str(s.timestamp.get_id()) != me else None),
            session.declare_subscriber(keys.events, lambda s: events.append(s.payload.to_bytes()))]
    running = {role: subprocess.Popen(cmd, stdout=open(folder / f"{role}.out", "w"),
                                      stderr=subprocess.STDOUT) for role, cmd in procs.items()}
    deadline = time.monotonic() + START_S
    while len(states) < 100 and time.monotonic() < deadline:
        time.sleep(0.05)
    fuzz = Fuzzer(np.random.default_rng(args.seed), cell)
    sent, answered = Counter(), Counter()
    valid = {
        "cmd/joints": None, "cmd/goal": encode({"id": "fuzz", "operator": "fuzz", "objects": {
            name: [0.5, 0.1, 0.1, 0, 0, 0, 1] for name in cell.objects}}),
        "cmd/pause": b'{"operator": "fuzz"}', "cmd/resume": b'{"operator": "fuzz"}',
        "cmd/stop": b'{"reason": "fuzz", "operator": "fuzz"}',
        "cmd/unknown": b"{}", "state/observed": states[-1] if states else b"{}",   # forged
    }
    # without a kernel the fuzzer stands in for one (as any peer of an unsecured cell can), so
    # that a resume releases the driver and references reach the arm
    token = None if "kernel" in running else session.liveliness().declare_token(keys.alive_kernel)
    names, weights = list(valid), np.array([WEIGHTS.get(k, 1.0) for k in valid])
    first_state = len(states)
    t0 = time.monotonic()
    while time.monotonic() - t0 < args.seconds:
        rel = names[int(fuzz.rng.choice(len(names), p=weights / weights.sum()))]
        payload = fuzz.joints() if rel == "cmd/joints" and fuzz.rng.random() < 0.5 else \
            fuzz.payload(valid[rel] or fuzz.joints())
        session.put(f"{keys.prefix}/{rel}", payload)
        sent[rel] += 1
        if fuzz.rng.random() < 0.002 and "kernel" in running:
            for reply in session.get(keys.plan if fuzz.rng.random() < 0.5 else keys.status,
                                     payload=fuzz.payload(valid["cmd/goal"]), timeout=2.0):
                answered["query " + ("ok" if reply.ok is not None else "error")] += 1
            sent["queries"] += 1
        time.sleep(1 / args.rate)
    session.put(keys.cmd("resume"), b'{"operator": "fuzz"}')
    time.sleep(1.0)
    if token is not None:
        token.undeclare()
    alive = {role: p.poll() is None for role, p in running.items()}
    status_ok = False
    if "kernel" in running:
        status_ok = any(r.ok is not None for r in session.get(keys.status, timeout=5.0))
    publishing = len(states)
    time.sleep(0.5)
    publishing = len(states) - publishing > 100
    for p in running.values():
        p.terminate()
    for p in running.values():
        try:
            p.wait(timeout=15)
        except subprocess.TimeoutExpired:
            p.kill()
    for sub in subs:
        sub.undeclare()
    session.close()

    kinds = Counter()
    refusals = Counter()
    protective = 0
    for raw in events:
        try:
            e = decode(raw, "bus-event", keys.events)
        except BusMessageError:
            continue
        kinds[e["kind"]] += 1
        protective += e["kind"] == "driver_held" and "protective" in e.get("reason", "")
        if e["kind"] in ("driver_error", "driver_limited"):
            refusals[e["kind"]] += e.get("details", {}).get("count", 1)
    lim = robot_limits(cell.robot)
    own = []
    for raw in states[first_state:]:
        try:
            own.append(decode(raw, "bus-state", keys.state))
        except BusMessageError:
            continue
    q = np.array([m["joints"] for m in own]).reshape(-1, 7)
    seq = np.array([m["seq"] for m in own])
    period = 1.0 / cell.driver.control_rate_hz
    speed = np.abs(np.diff(q, axis=0)) / (np.diff(seq)[:, None] * period) / lim.velocity[:7]
    room = float(min((q - lim.lower[:7]).min(), (lim.upper[:7] - q).min()))
    figures = {"seconds": args.seconds, "seed": args.seed, "sent": dict(sent),
               "messages_sent": sum(v for k, v in sent.items() if k != "queries"),
               "answered": {"events": dict(kinds), **answered},
               "refused_by_driver": dict(refusals), "alive": alive,
               "kernel_answers_status": status_ok, "driver_publishes": publishing,
               "arm": {"least_room_to_a_limit_rad": room,
                       "peak_speed_over_limit": float(speed.max()) if len(speed) else 0.0,
                       "share_over_speed_limit": float((speed.max(1) > 1.0).mean()) if len(speed) else 0.0,
                       "protective_stops": protective}}
    ok = all(alive.values()) and publishing and (status_ok or "kernel" not in running)
    print(f"bus fuzz of {cell.name} on loopback, {args.seconds:g} s, seed {args.seed} "
          f"({'driver and kernel' if 'kernel' in running else 'driver only'}):")
    print(f"  sent {figures['messages_sent']} messages: " +
          ", ".join(f"{k} {v}" for k, v in sorted(sent.items())))
    print("  answered: " + ", ".join(f"{k} {v}" for k, v in sorted((kinds | answered).items())))
    print("  refused or limited by the driver: " +
          (", ".join(f"{k} {v}" for k, v in sorted(refusals.items())) or "none"))
    print(f"  after: {', '.join(f'{k} alive' if v else f'{k} DEAD' for k, v in alive.items())}; "
          f"driver publishing: {publishing}; kernel answers status: {status_ok}")
    arm = figures["arm"]
    print(f"  arm (measured): least room to a joint limit {room:.4f} rad, peak joint speed "
          f"{arm['peak_speed_over_limit']:.3f} of its limit, over it in "
          f"{100 * arm['share_over_speed_limit']:.3f} % of cycles; {protective} protective stops")
    print("  " + ("OK" if ok else "FAILED") + f" (logs in {folder})")
    if args.json:
        args.json.write_text(json.dumps(figures, indent=1) + "\n")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
