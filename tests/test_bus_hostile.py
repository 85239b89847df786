"""A hostile or buggy peer on a cell's bus (real zenoh sessions on loopback, the real PyBullet
driver in real time): it cannot crash the driver, move the arm past a limit, release a hold with
garbage, or have the kernel's view plan on a state that is not its driver's."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh
from loopback import task1_on_free_port

from skillcell.bus.codec import decode, encode, state_message
from skillcell.bus.demo_recorder import DemoRecorder
from skillcell.bus.driver_node import DriverNode
from skillcell.bus.keys import Keys
from skillcell.bus.remote_driver import BusDriver
from skillcell.bus.session import open_session
from skillcell.bus.teleop_client import TeleopClient
from skillcell.config import load_cell
from skillcell.demonstrations import DemonstrationWriter, read_demonstrations
from skillcell.execution.driver import CellVelocities, Velocities
from skillcell.execution.motion import MotionPath
from skillcell.execution.safety import robot_limits
from skillcell.execution.trial import SETTLE_S, settle, still
from skillcell.placement import home_placements
from skillcell.plugins import load_driver

pytestmark = pytest.mark.realtime

NAN_REFERENCE = b'{"seq":1,"state_seq":-1,"joints":[NaN,-0.5,0,-2.3,0,1.8,0.785],"gripper":0.04}'


class Bus:
    """A Task-1 cell on its own port: the kernel's session (listening), a driver node running in
    real time in a thread, and a peer that connects like any client."""

    def __init__(self, tmp: Path, name: str = "driver", bus: str = "") -> None:
        self.cell = load_cell(task1_on_free_port(tmp, bus))
        self.keys = Keys(self.cell.name)
        self.kernel = open_session(self.cell, "kernel")
        self.peer = open_session(self.cell, "client")
        self.events: list[dict] = []
        self.states: list[dict] = []
        self._subs = [
            self.kernel.declare_subscriber(self.keys.events, lambda s: self.events.append(
                decode(s.payload.to_bytes(), "bus-event", str(s.key_expr)))),
            self.kernel.declare_subscriber(self.keys.state, lambda s: self.states.append(
                decode(s.payload.to_bytes(), "bus-state", str(s.key_expr)))),
        ]
        self.nodes: list[tuple[DriverNode, threading.Thread, zenoh.Session]] = []
        self.node = self.start_driver(name)

    def start_driver(self, name: str) -> DriverNode:
        driver = load_driver(self.cell)
        driver.reset(self.cell.robot.home, self.cell.robot.gripper_max, home_placements(self.cell))
        session = open_session(self.cell, "driver")
        node = DriverNode(self.cell, driver, session, name)
        loop = threading.Thread(target=node.run, daemon=True)
        loop.start()
        self.nodes.append((node, loop, session))
        return node

    def wait(self, ok, timeout: float = 10.0) -> None:
        deadline = time.monotonic() + timeout
        while not ok():
            assert time.monotonic() < deadline, "timed out"
            time.sleep(0.02)

    def event(self, kind: str) -> list[dict]:
        return [e for e in self.events if e["kind"] == kind]

    def send_joints(self, joints, seconds: float, gripper: float = 0.04) -> None:
        """Publish ``joints`` from the peer at about 1 kHz for ``seconds``."""
        end, seq = time.monotonic() + seconds, 0
        while time.monotonic() < end:
            self.peer.put(self.keys.cmd("joints"), encode(
                {"seq": seq, "state_seq": -1, "joints": list(joints), "gripper": gripper}))
            seq += 1
            time.sleep(1e-3)

    def joints(self, since: int = 0) -> np.ndarray:
        return np.array([m["joints"] for m in self.states[since:]])

    def close(self) -> None:
        for node, loop, session in self.nodes:
            node.close()
            loop.join(timeout=5)
            node.undeclare()
            node.driver.close()
            session.close()
        for sub in self._subs:
            sub.undeclare()
        self.peer.close()
        self.kernel.close()


@pytest.fixture
def bus(tmp_path, request):
    b = Bus(tmp_path, bus=getattr(request, "param", ""))
    try:
        b.wait(lambda: len(b.states) > 50)
        yield b
    finally:
        b.close()


def test_a_nan_joint_reference_is_refused_and_the_driver_stays_up(bus):
    bus.peer.put(bus.keys.cmd("joints"), NAN_REFERENCE)
    bus.wait(lambda: bus.event("driver_error"))
    seen = len(bus.states)
    # the driver goes on publishing: 100 states take 0.1 s idle, longer on a loaded machine
    bus.wait(lambda: len(bus.states) - seen > 100)
    assert all(loop.is_alive() for _, loop, _ in bus.nodes)
    assert "non-finite" in bus.event("driver_error")[0]["reason"]
    assert np.all(np.isfinite(bus.joints()))


def test_references_past_the_limits_and_too_fast_keep_the_arm_within_them(bus):
    """From rest, joint 1 sent to 2.9 rad (reached in 0.2 s at 32 rad/s without the safety
    layer), then 1 rad past its upper limit: the emulated joints stay within the URDF limits and
    never move faster than the velocity limit."""
    lim = robot_limits(bus.cell.robot)
    first = len(bus.states)
    target = bus.cell.robot.home.copy()
    target[0] = 2.9
    bus.send_joints(target, 1.0)
    target[0] = lim.upper[0] + 1.0
    target[3] = lim.lower[3] - 1.0
    bus.send_joints(target, 2.5)
    states = bus.states[first:]                   # taken once: more arrive meanwhile
    q = np.array([m["joints"] for m in states])
    seq = np.array([m["seq"] for m in states])
    speed = np.abs(np.diff(q, axis=0)) / (np.diff(seq)[:, None] * bus.node.driver.control_period)
    assert np.all(q >= lim.lower[:7]) and np.all(q <= lim.upper[:7])
    assert np.max(speed / lim.velocity[:7]) <= 1.02, np.max(speed / lim.velocity[:7])
    assert q[-1, 0] > lim.upper[0] - 0.02 and q[-1, 3] < lim.lower[3] + 0.02   # it went, slowly
    assert bus.event("driver_limited") and bus.node.limited > 0


def test_a_malformed_resume_does_not_release_a_hold(bus):
    token = bus.kernel.liveliness().declare_token(bus.keys.alive_kernel)
    try:
        time.sleep(0.2)
        bus.peer.put(bus.keys.cmd("stop"), b'{"reason": "test"}')
        bus.wait(lambda: bus.event("driver_held"))
        for garbage in (b"", b"\xff", b"{not json", b'{"reason": 3}', b'{"extra": 1}'):
            bus.peer.put(bus.keys.cmd("resume"), garbage)
        before = len(bus.states)
        moved = bus.cell.robot.home + 0.3
        bus.send_joints(moved, 0.5)
        assert not bus.event("driver_released")
        assert np.max(np.abs(bus.joints(before) - bus.joints(before)[0])) < 1e-3   # held
        assert len(bus.event("driver_error")) >= 1
        bus.peer.put(bus.keys.cmd("resume"), b'{"reason": "test"}')   # a valid one releases
        bus.wait(lambda: bus.event("driver_released"))
    finally:
        token.undeclare()


def test_without_a_kernel_a_resume_is_refused_and_the_arm_stays_held(bus):
    token = bus.kernel.liveliness().declare_token(bus.keys.alive_kernel)
    time.sleep(0.2)
    token.undeclare()                                   # the kernel is lost: the driver holds
    bus.wait(lambda: bus.event("driver_held"))
    assert bus.event("driver_held")[0]["reason"] == "kernel lost"
    bus.peer.put(bus.keys.cmd("resume"), b"{}")
    before = len(bus.states)
    bus.send_joints(bus.cell.robot.home + 0.3, 0.5)
    assert not bus.event("driver_released")
    assert np.max(np.abs(bus.joints(before) - bus.joints(before)[0])) < 1e-3
    assert any("no kernel" in e["reason"] for e in bus.event("driver_error"))


def spoofed_state(bus: Bus, seq: int) -> bytes:
    message = bus.states[-1] | {"seq": seq}
    message["objects"] = {k: [0.9, 0.9, 0.3, 0, 0, 0, 1] for k in message["objects"]}
    return json.dumps(message).encode()


def test_states_from_another_session_are_refused(bus):
    """A peer publishing its own states at about 1 kHz, numbered ahead of the driver's."""
    view = BusDriver(bus.cell, bus.kernel)
    try:
        bus.wait(lambda: view.received > 20)
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            bus.peer.put(bus.keys.state, spoofed_state(bus, bus.states[-1]["seq"] + 5))
            time.sleep(1e-3)
        assert view.source == str(bus.nodes[0][2].info.zid())
        assert view.refused > 200
        assert np.allclose(view.state().objects["letter"], home_placements(bus.cell)["letter"],
                           atol=0.01)
    finally:
        view.close()


def test_a_demonstration_records_the_drivers_states_only(bus, tmp_path):
    """A peer publishing its own states at about 1 kHz (numbered ahead of the driver's, the
    letter elsewhere) while a demonstration is recorded: none is in the recording, each is
    refused and the refusals are reported."""
    client, path = TeleopClient(bus.cell, bus.peer), tmp_path / "demos.mcap"
    with DemonstrationWriter(path, cell=bus.cell.name, meta={"tool": "test"}) as writer:
        recorder = DemoRecorder(bus.cell, bus.kernel, "Pi_St", writer)
        try:
            bus.wait(lambda: recorder.states.received > 20)
            client.mark("start")
            bus.wait(lambda: bus.event("demo_started"))
            # one second of the driver's clock, however far a loaded machine lags real time
            start, cycles = bus.node.seq, round(1.0 / bus.node.driver.control_period)
            end, deadline = time.monotonic() + 1.0, time.monotonic() + 10.0
            while time.monotonic() < end or bus.node.seq - start < cycles:
                assert time.monotonic() < deadline, "the driver stalled"
                bus.peer.put(bus.keys.state, spoofed_state(bus, bus.states[-1]["seq"] + 5))
                time.sleep(1e-3)
            client.mark("stop")
            bus.wait(lambda: bus.event("demo_recorded"))
        finally:
            recorder.close()
            client.close()
    demo, = read_demonstrations(path)
    assert len(demo.t) >= 8 and np.allclose(np.diff(demo.t), 0.1)   # the driver's clock
    home = home_placements(bus.cell)["letter"]
    assert np.abs(demo.poses["letter"] - home).max() < 0.01
    assert np.abs(demo.frames["letter"] - home).max() < 0.01
    assert recorder.states.refused > 200 and recorder.states.source == \
        str(bus.nodes[0][2].info.zid())
    assert any("not the driver's" in e["reason"] for e in bus.event("demo_error"))


def test_an_implausible_state_from_the_driver_is_refused(bus):
    """The driver's own session (a buggy driver): a state numbered far ahead, one whose joints
    jumped, one with a quaternion of norm 2."""
    view = BusDriver(bus.cell, bus.kernel)
    driver_session = bus.nodes[0][2]
    try:
        bus.wait(lambda: view.received > 20)
        state = bus.node.driver.state()
        jumped = state.joints + 1.0
        bad = [state_message(state, 10**12, False),
               state_message(state, bus.node.seq + 1, False) | {"joints": jumped.tolist()},
               state_message(state, bus.node.seq + 1, False) | {"ee": [0, 0, 0.5, 0, 0, 0, 2]}]
        before = view.refused
        for m in bad:
            driver_session.put(bus.keys.state, encode(m))
        bus.wait(lambda: view.refused - before >= len(bad))
        assert view.seq < 10**12
        assert not np.allclose(view.state().joints, jumped)
    finally:
        view.close()


def test_the_drivers_velocities_settle_the_kernel_and_implausible_ones_are_refused(bus):
    """The kernel's view takes the velocities each state carries, and its settle ends as soon
    as they are still; a state whose velocities have a joint faster than the arm, or objects
    not the cell's, is refused."""
    reports = []
    view = BusDriver(bus.cell, bus.kernel, report=lambda *r: reports.append(r))
    driver_session = bus.nodes[0][2]
    try:
        bus.wait(lambda: view.received > 20)
        assert isinstance(view, Velocities) and still(view.velocities())
        t0 = view.state().t
        assert settle(MotionPath(bus.cell.robot, view)).t - t0 < SETTLE_S / 2
        state, rates = bus.node.driver.state(), bus.node.driver.velocities()
        fast = CellVelocities(rates.joints + 10.0, rates.gripper, rates.objects)
        foreign = CellVelocities(rates.joints, rates.gripper, {"ghost": np.zeros(6)})
        for bad, why in ((fast, "faster than the arm"), (foreign, "objects are not the cell's")):
            reports.clear()
            ahead = view.seq + 500   # after the newest state, not too far ahead of it
            driver_session.put(bus.keys.state, encode(state_message(state, ahead, False, bad)))
            bus.wait(lambda: reports)
            assert why in reports[0][2]
            time.sleep(1.0)   # the reports of one kind are throttled to one a second
    finally:
        view.close()


def test_a_second_driver_of_the_same_name_is_refused_and_reported(bus):
    changes = []
    view = BusDriver(bus.cell, bus.kernel, on_change=lambda *c: changes.append(c))
    try:
        bus.wait(lambda: view.received > 20)
        first = view.source
        bus.start_driver("driver")
        bus.wait(lambda: any(c[0] == "refused" for c in changes))
        refused = next(c for c in changes if c[0] == "refused")
        assert refused[1] == "driver" and refused[2] != first and "second driver" in refused[3]
        received = view.received
        time.sleep(0.3)
        assert view.source == first and view.received > received   # the first one's states go on
    finally:
        view.close()


@pytest.mark.parametrize("bus", [", operators: [alice]"], indirect=True)
def test_a_resume_from_an_operator_the_cell_does_not_name_is_refused(bus):
    token = bus.kernel.liveliness().declare_token(bus.keys.alive_kernel)
    try:
        time.sleep(0.2)
        bus.peer.put(bus.keys.cmd("stop"), b'{"operator": "mallory"}')   # any stop stops
        bus.wait(lambda: bus.event("driver_held"))
        for who in (b'{"operator": "mallory"}', b"{}"):
            bus.peer.put(bus.keys.cmd("resume"), who)
        bus.wait(lambda: len(bus.event("driver_error")) >= 1)
        time.sleep(0.2)
        assert not bus.event("driver_released")
        assert "operator 'mallory' may not command" in bus.event("driver_error")[0]["reason"]
        bus.peer.put(bus.keys.cmd("resume"), b'{"operator": "alice"}')
        bus.wait(lambda: bus.event("driver_released"))
    finally:
        token.undeclare()
