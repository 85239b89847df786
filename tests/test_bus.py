"""The kernel, the driver and the operator's client as separate processes on real zenoh sessions
over loopback (PyBullet DIRECT, in real time at the driver's 1 kHz): a goal sent from the client
is executed and its result comes back, with the third-party example's hooks called; malformed
and unknown messages are refused with an answer and the kernel goes on; pause waits at the next
skill; stop halts the arm within one control cycle; a killed driver is detected; the bus is
recorded to an MCAP log that replays onto a bus.

The tests share one kernel and run in file order: each leaves the cell usable for the next."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh
from loopback import end, wait_for
from mcap.reader import make_reader
from test_plugins import install_example, with_path

from skillcell.bus.codec import decode
from skillcell.bus.keys import Keys
from skillcell.bus.remote import Remote
from skillcell.bus.session import open_session, pin_to, zenoh_config
from skillcell.config import load_cell
from skillcell.errors import SkillcellError
from skillcell.operate import problem_goal

ROOT = Path(__file__).resolve().parents[1]
pytestmark = [pytest.mark.slow, pytest.mark.realtime]
SAME_STANCE = 0      # validation problem 0 (seed 0): the letter stays flat, Pi_Fl Ro_Fl Tr_Fl Reset
SECOND = 4           # another goal (the letter turned over: 11 skills), test_web's to stop
NEXT = 1             # the goal paused on: the letter stays flat, 4 skills from where 0 left it
START_S = 60.0       # s for a process to come up


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Cell:
    """A Task-1 cell on its own loopback port: kernel and driver processes, a client, a log."""

    def __init__(self, tmp: Path, gtn: Path, env: dict[str, str]) -> None:
        text = (ROOT / "cells" / "scrabble-task1.yaml").read_text()
        port = free_port()
        text = text.replace("bus: {mode: peer, multicast_scouting: false}",
                            f'bus: {{mode: peer, multicast_scouting: false, '
                            f'listen: ["tcp/127.0.0.1:{port}"]}}')
        assert str(port) in text, "the shipped bus line changed"
        self.path = tmp / "cell.yaml"
        self.path.write_text(text)
        self.cell = load_cell(self.path)
        self.keys = Keys(self.cell.name)
        self.tmp, self.env, self.log = tmp, env, tmp / "bus.mcap"
        self.kernel = self.spawn("kernel", "--gtn", str(gtn), "--log", str(self.log))
        self.driver = self.spawn("driver", "--problem", str(SAME_STANCE))
        self.client = Remote(self.cell)
        self.seen: list[dict] = []
        self._watch = self.client.session.declare_subscriber(self.keys.events, lambda smp: self.seen.append(
            decode(smp.payload.to_bytes(), "bus-event", str(smp.key_expr))))
        try:
            self.client.wait_for_kernel(START_S)
            assert self.wait_status(lambda s: s["driver"] == "alive")["driver"] == "alive"
        except BaseException:
            self.close()
            raise

    def spawn(self, role: str, *args: str) -> subprocess.Popen:
        with open(self.tmp / f"{role}.out", "w") as out:   # the child keeps its own handle
            return subprocess.Popen([sys.executable, "-m", "skillcell", role, str(self.path), *args],
                                    stdout=out, stderr=subprocess.STDOUT, env=self.env)

    def wait_status(self, ok, timeout: float = START_S) -> dict:
        deadline = time.monotonic() + timeout
        while True:
            status = self.client.status()
            if ok(status) or time.monotonic() > deadline:
                return status
            time.sleep(0.2)

    def mark(self) -> int:
        """Where the events seen so far end: wait_event(since=) looks only after it."""
        return len(self.seen)

    def wait_event(self, kind: str, timeout: float = 30.0, since: int = 0, **match) -> dict:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for event in self.seen[since:]:
                if event["kind"] == kind and all(event.get(k) == v for k, v in match.items()):
                    return event
            time.sleep(0.05)
        raise AssertionError(f"no {kind} event {match} within {timeout} s")

    def events_after(self, since: int) -> list[dict]:
        return self.seen[since:]

    def output(self, role: str) -> str:
        return (self.tmp / f"{role}.out").read_text()

    def close(self) -> None:
        self._watch.undeclare()
        self.client.close()
        for p in (self.driver, self.kernel):
            end(p)


@pytest.fixture(scope="module")
def rig(tmp_path_factory, task1_gtn_file):
    tmp = tmp_path_factory.mktemp("bus")
    example = install_example(tmp / "site", tmp_path_factory.mktemp("build"))
    env = with_path(example)
    env["SKILLCELL_EXAMPLE_LOG"] = str(tmp / "hooks.jsonl")
    cell = Cell(tmp, task1_gtn_file, env)
    yield cell
    cell.close()


def test_malformed_and_unknown_messages_are_refused_with_an_answer(rig):
    s = rig.client.session
    bad = [(rig.keys.cmd("goal"), b"{not json", "not JSON"),
           (rig.keys.cmd("goal"), json.dumps({"id": "g", "objects": {"letter": [0, 0, 0]}}).encode(),
            "/objects/letter"),
           (rig.keys.cmd("goal"),
            json.dumps({"id": "g", "operator": "operator",
                        "objects": {"crate": [0, 0, 0, 0, 0, 0, 1]}}).encode(), "crate"),
           (rig.keys.cmd("pause"), b"{}", "must name its operator"),
           (rig.keys.cmd("dance"), b"{}", "unknown command 'dance'"),
           (rig.keys.cmd("pause"), b"[1, 2]", "cmd/pause")]
    for key, payload, words in bad:
        mark = rig.mark()
        s.put(key, payload)
        event = rig.wait_event("error", since=mark, key=key)
        assert words in event["reason"], event
    replies = list(s.get(rig.keys.plan, payload=b"garbage", timeout=5))
    assert replies and replies[0].ok is None and b"not JSON" in replies[0].err.payload.to_bytes()
    # the driver refuses a malformed reference without moving, and says so
    bad_reference = {"seq": 0, "state_seq": 0, "joints": [0.0] * 6, "gripper": 0.0}
    mark = rig.mark()
    s.put(rig.keys.cmd("joints"), json.dumps(bad_reference).encode())
    assert "/joints" in rig.wait_event("driver_error", since=mark)["reason"]
    status = rig.client.status()
    assert status["kernel"] == "idle" and status["driver"] == "alive"


def test_a_goal_from_the_client_is_executed_and_its_result_comes_back(rig):
    goal = problem_goal(rig.cell, SAME_STANCE)
    plan = rig.client.plan(goal)                 # asked first: what the GTN would do, nothing moves
    assert plan["node"] == "<start>" and plan["decision"]["chosen"]["from"] == "<start>"
    assert rig.client.status()["kernel"] == "idle"
    watch = subprocess.Popen([sys.executable, "-m", "skillcell", "remote", str(rig.path), "watch",
                              "--explain", "--json", "--for", "300"], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True, env=rig.env)
    for line in watch.stderr:                     # until it has found the kernel and subscribed
        if line.startswith("watching"):
            break
    time.sleep(1.0)                              # its subscriptions reach the kernel
    mark = rig.mark()
    gid = rig.client.send_goal(goal)
    result = rig.wait_event("goal_finished", 180, since=mark, goal=gid)
    seen = rig.events_after(mark)
    time.sleep(0.5)
    watch.terminate()
    watched = [json.loads(line) for line in watch.communicate(timeout=30)[0].splitlines()]
    explained = [w["chosen"]["skill"] for w in watched if "chosen" in w and w.get("goal") == gid]
    assert explained == [*result["skills"], "<end>"]   # every decision, explained, as it was made
    assert any(w.get("kind") == "goal_finished" and w["goal"] == gid for w in watched)
    assert result["reached"], result
    assert result["skills"][-1] == "Reset" and len(result["skills"]) >= 3
    assert result["skills"][0] == plan["decision"]["chosen"]["skill"]
    kinds = [e["kind"] for e in seen if e.get("goal") == gid]
    assert kinds[:2] == ["goal_accepted", "goal_started"]
    assert kinds.count("skill_started") == len(result["skills"])
    finished = [e for e in seen if e["kind"] == "skill_finished" and e.get("goal") == gid]
    assert [e["skill"] for e in finished] == result["skills"]
    for lap in (e["latency_ms"] for e in finished):   # what the operator waited before each skill
        assert lap["total"] > 0 and sum(v for k, v in lap.items() if k != "total") <= lap["total"] + 1e-6
        assert {"gtn", "retrieval", "ik", "settle", "checks"} <= set(lap)
    status = rig.client.status()
    assert status["goals"]["reached"] == 1 and status["last_result"]["goal"] == gid
    # the third party's hooks were called by the kernel, found through their entry points alone
    hooks = [json.loads(line) for line in (rig.tmp / "hooks.jsonl").read_text().splitlines()]
    assert [h["skill"] for h in hooks if h["hook"] == "skill_started"] == result["skills"]
    assert hooks[-1] == {"hook": "goal_finished", "cell": rig.cell.name, "goal": gid, "reached": True}
    assert "example-broken" in rig.output("kernel")   # reported, and the rest loaded


def test_pause_waits_at_the_next_skill_and_resume_goes_on(rig):
    mark = rig.mark()
    gid = rig.client.send_goal(problem_goal(rig.cell, NEXT))
    first = rig.wait_event("skill_started", 60, since=mark, goal=gid)
    rig.client.command("pause", "test")
    finished = rig.wait_event("skill_finished", 60, since=mark, goal=gid)
    assert finished["skill"] == first["skill"]     # the skill under way ends
    assert rig.wait_status(lambda s: s["kernel"] == "paused", 5)["kernel"] == "paused"
    quiet = rig.mark()
    time.sleep(1.5)
    assert not [e for e in rig.events_after(quiet) if e["kind"] == "skill_started"], "started while paused"
    rig.client.command("resume")
    result = rig.wait_event("goal_finished", 180, since=mark, goal=gid)
    assert result["skills"][0] == first["skill"] and len(result["skills"]) >= 2


def test_stop_halts_the_arm_within_one_control_cycle(rig):
    states = []
    sub = rig.client.session.declare_subscriber(rig.keys.state, lambda smp: states.append(
        decode(smp.payload.to_bytes(), "bus-state", rig.keys.state)))
    mark = rig.mark()
    gid = rig.client.send_goal(problem_goal(rig.cell, SAME_STANCE))
    rig.wait_event("skill_started", 60, since=mark, goal=gid)
    time.sleep(1.0)                                   # the arm is moving
    rig.client.command("stop", "test")
    held = rig.wait_event("driver_held", 10, since=mark)
    result = rig.wait_event("goal_finished", 30, since=mark, goal=gid)
    arrived, at = held["details"]["arrived_at_seq"], held["details"]["at_seq"]
    wait_for(lambda: states and states[-1]["seq"] >= at + 500, 10, "states 0.5 s after the hold")
    sub.undeclare()
    assert at - arrived <= 1, held                   # held from the cycle after the stop arrived
    by_seq = {m["seq"]: m for m in states}
    assert by_seq[at]["stopped"] and not by_seq[at - 2]["stopped"]
    moving = np.abs(np.subtract(by_seq[at - 1]["joints"], by_seq[at - 11]["joints"])).max()
    assert moving > 1e-4, "the arm was not moving when stopped"
    later = [m for m in states if m["seq"] >= at + 400]   # 0.4 s after: at rest where it was held
    assert later and np.abs(np.subtract(later[-1]["joints"], later[0]["joints"])).max() < 1e-3
    assert not result["reached"] and "stopped" in result["reason"]
    assert rig.client.status()["kernel"] == "stopped"
    mark = rig.mark()
    rig.client.send_goal(problem_goal(rig.cell, SAME_STANCE))   # refused until resumed
    assert "resume" in rig.wait_event("error", 10, since=mark, key=rig.keys.cmd("goal"))["reason"]
    rig.client.command("resume")
    rig.wait_event("driver_released", 10, since=mark)
    assert rig.wait_status(lambda s: s["kernel"] == "idle", 5)["kernel"] == "idle"


def test_a_killed_driver_is_detected(rig):
    mark = rig.mark()   # the letter is at NEXT's goal: a goal it is not at makes the arm move
    gid = rig.client.send_goal(problem_goal(rig.cell, SAME_STANCE))
    rig.wait_event("skill_started", 60, since=mark, goal=gid)
    rig.driver.send_signal(signal.SIGKILL)
    lost = rig.wait_event("driver_lost", 15, since=mark)
    result = rig.wait_event("goal_finished", 15, since=mark, goal=gid)
    assert not result["reached"] and ("disappeared" in result["reason"] or "no state" in result["reason"])
    assert "disappeared" in lost["reason"]
    assert rig.client.status()["driver"] == "lost"


def test_the_bus_is_logged_to_mcap_and_replays(rig):
    rig.kernel.send_signal(signal.SIGTERM)
    assert rig.kernel.wait(timeout=30) == 0
    with open(rig.log, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = {c.topic: c for c in summary.channels.values()}
        schemas = {s.id: s for s in summary.schemas.values()}
        counts = summary.statistics.channel_message_counts
        for key in (rig.keys.state, rig.keys.cmd("joints"), rig.keys.explain,
                    rig.keys.event("goal_finished")):
            channel = topics[key]
            assert channel.message_encoding == "json" and schemas[channel.schema_id].encoding == "jsonschema"
            assert counts[channel.id] > 0
        finished = [json.loads(m.data) for _, _, m in
                    reader.iter_messages(topics=[rig.keys.event("goal_finished")])]
    assert [e["reached"] for e in finished][:1] == [True]
    printed = subprocess.run([sys.executable, "-m", "skillcell", "replay", str(rig.log), "--print",
                              "--speed", "0", "--keys", "events/goal_finished"],
                             check=True, capture_output=True, text=True).stdout
    assert len(printed.splitlines()) == len(finished)
    # onto a bus: a subscriber of the cell gets the recorded events again
    got = []
    listener = zenoh.open(_client_config(rig.cell))
    sub = listener.declare_subscriber(rig.keys.events, lambda smp: got.append(str(smp.key_expr)))
    try:
        subprocess.run([sys.executable, "-m", "skillcell", "replay", str(rig.log), "--cell", str(rig.path),
                        "--speed", "0", "--keys", "events/", "--wait", "2"],
                       check=True, capture_output=True)
        time.sleep(0.5)
    finally:
        sub.undeclare()
        listener.close()
    assert got.count(rig.keys.event("goal_finished")) == len(finished)


def _client_config(cell):
    return zenoh_config(cell, "client")


def test_sessions_refuse_a_taken_endpoint(tmp_path):
    port = free_port()
    cell = load_cell(ROOT / "cells" / "scrabble-task1.yaml")
    text = (ROOT / "cells" / "scrabble-task1.yaml").read_text().replace(
        "bus: {mode: peer, multicast_scouting: false}",
        f'bus: {{mode: peer, multicast_scouting: false, listen: ["tcp/127.0.0.1:{port}"]}}')
    (tmp_path / "c.yaml").write_text(text)
    cell = load_cell(tmp_path / "c.yaml")
    first = open_session(cell, "kernel")
    try:
        with pytest.raises(SkillcellError, match="/bus"):
            open_session(cell, "kernel")
    finally:
        first.close()



def _with_bus(tmp_path: Path, bus: str) -> Path:
    text = (ROOT / "cells" / "scrabble-task1.yaml").read_text().replace(
        "bus: {mode: peer, multicast_scouting: false}", bus)
    (tmp_path / "c.yaml").write_text(text)
    return tmp_path / "c.yaml"


def test_a_zenoh_config_file_is_the_sessions_base(tmp_path):
    port = free_port()
    (tmp_path / "zenoh.json5").write_text('{ metadata: { name: "cell-42" }, transport: { unicast: '
                                          '{ max_links: 2 } } }')
    cell = load_cell(_with_bus(tmp_path, f'bus: {{zenoh_config: zenoh.json5, '
                                         f'listen: ["tcp/127.0.0.1:{port}"]}}'))
    conf = zenoh_config(cell, "kernel")
    assert json.loads(conf.get_json("metadata")) == {"name": "cell-42"}
    assert json.loads(conf.get_json("transport/unicast/max_links")) == 2
    assert json.loads(conf.get_json("listen/endpoints")) == [f"tcp/127.0.0.1:{port}"]   # the cell's, over it
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    open_session(cell, "kernel").close()
    with pytest.raises(SkillcellError, match="/bus/zenoh_config"):
        load_cell(_with_bus(tmp_path, "bus: {zenoh_config: missing.json5}"))


def test_pinning_to_cpus_and_a_refusal():
    before = os.sched_getaffinity(0)
    try:
        pin_to([min(before)])
        assert os.sched_getaffinity(0) == {min(before)}
        with pytest.raises(SkillcellError, match="cannot run on CPUs"):
            pin_to([os.cpu_count() + 7])
    finally:
        os.sched_setaffinity(0, before)
