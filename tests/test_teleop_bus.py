"""Teleoperation over the bus (real zenoh sessions on loopback, the driver node in real time on
PyBullet DIRECT): a twist on ``cmd/teleop`` moves the arm within the cell's teleop speeds,
workspace and joint limits; when twists stop the arm is held at the dead-man timeout after the
last one, within one control period; malformed and refused commands are answered with an error
event and the driver goes on.

The tests share one driver node and run in file order, each from where the one before left the
arm."""

from __future__ import annotations

import json
import threading
import time

import numpy as np
import pytest
from loopback import task1_on_free_port, wait_for

from skillcell.bus.codec import decode, encode
from skillcell.bus.driver_node import DriverNode
from skillcell.bus.keys import Keys
from skillcell.bus.session import open_session
from skillcell.config import load_cell
from skillcell.execution.kinematics import ArmKinematics
from skillcell.placement import home_placements
from skillcell.plugins import load_driver

pytestmark = [pytest.mark.slow, pytest.mark.realtime]
FLOOR = 0.36       # m: the test cell's workspace ends here, 7 cm below the hand at home
RATE_HZ = 100      # twists per second, as a device sends them
TELEOP = f"teleop: {{workspace: {{x: [0.2, 0.7], y: [-0.3, 0.3], z: [{FLOOR}, 0.7]}}}}\n"


class Rig:
    """A driver node running in real time and an operator's session, both on loopback."""

    def __init__(self, folder) -> None:
        path = task1_on_free_port(folder)
        path.write_text(path.read_text().replace("\nfixtures:", f"\n{TELEOP}\nfixtures:", 1))
        self.cell = load_cell(path)
        self.keys = Keys(self.cell.name)
        self.driver = load_driver(self.cell)
        self.driver.reset(self.cell.robot.home, self.cell.robot.gripper_max,
                          home_placements(self.cell))
        self.operator = open_session(self.cell, "kernel")   # it stands where a kernel listens
        self.session = open_session(self.cell, "driver")
        self.node = DriverNode(self.cell, self.driver, self.session)
        self.states: list[dict] = []
        self.events: list[dict] = []
        self._subs = [
            self.operator.declare_subscriber(self.keys.state, lambda s: self.states.append(
                json.loads(s.payload.to_bytes()))),
            self.operator.declare_subscriber(self.keys.events, lambda s: self.events.append(
                decode(s.payload.to_bytes(), "bus-event", str(s.key_expr)))),
        ]
        self._teleop = self.operator.declare_publisher(self.keys.cmd("teleop"))
        self.seq = 0
        self.loop = threading.Thread(target=self.node.run, daemon=True)
        self.loop.start()
        self.wait(lambda: self.states, "a state")

    def wait(self, ok, what: str, timeout: float = 10.0):
        return wait_for(ok, timeout, what)

    def event(self, name: str, since: int, **details) -> dict:
        def found():
            return next((e for e in self.events[since:] if e["kind"] == name and all(
                e.get("details", {}).get(k) == v for k, v in details.items())), None)
        return self.wait(found, f"{name} event {details}")

    def twist(self, seconds: float, linear=(0, 0, 0), angular=(0, 0, 0), frame: str = "world",
              until=None) -> None:
        """Publish one twist at RATE_HZ for ``seconds`` (or until ``until()``), then stop."""
        end = time.monotonic() + seconds
        while time.monotonic() < end and not (until and until()):
            self.put({"seq": self.seq, "frame": frame, "linear": list(linear),
                      "angular": list(angular)})
            self.seq += 1
            time.sleep(1 / RATE_HZ)

    def put(self, message: dict) -> None:
        self._teleop.put(encode(message, "bus-teleop"))

    def settle(self) -> None:
        """Until the arm is at rest (teleoperation over)."""
        self.wait(lambda: self.node._jog is None and self.node._teleop is None, "rest")

    def close(self) -> None:
        self.node.close()
        self.loop.join(timeout=5)
        for s in self._subs:
            s.undeclare()
        self.node.undeclare()
        self.session.close()
        self.operator.close()
        self.driver.close()


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    rig = Rig(tmp_path_factory.mktemp("teleop"))
    yield rig
    rig.close()


def ee_track(states: list[dict]) -> tuple[np.ndarray, np.ndarray]:
    """(T,) state times s and (T, 3) end-effector positions m."""
    return np.array([s["t"] for s in states]), np.array([s["ee"][:3] for s in states])


def speeds(states: list[dict], window: int = 20) -> np.ndarray:
    """End-effector speeds m/s over ``window`` control cycles."""
    t, p = ee_track(states)
    return np.linalg.norm(p[window:] - p[:-window], axis=1) / (t[window:] - t[:-window])


def test_a_twist_past_the_speed_limit_is_scaled_down_to_it(rig):
    top = rig.cell.teleop.max_linear
    n, mark = len(rig.states), len(rig.events)
    rig.twist(0.6, linear=(4 * top, 0, 0))
    rig.settle()
    moved = rig.states[n:]
    event = rig.event("driver_limited", mark, kind="linear speed")
    assert "scaled down" in event["reason"] and event["key"] == rig.keys.cmd("teleop")
    assert top * 0.95 < speeds(moved).max() < top * 1.02   # at the limit, not beyond
    _, p = ee_track(moved)
    assert np.abs(p[-1, 1:] - p[0, 1:]).max() < 0.002     # along the twist


def test_the_dead_man_timeout_holds_the_arm_one_period_after_it_at_most(rig):
    """The last twist is taken for teleop.timeout s of the driver's clock, then the arm brakes
    to rest and stays there."""
    timeout, period = rig.cell.teleop.timeout, rig.node.driver.control_period
    n, mark = len(rig.states), len(rig.events)
    rig.twist(0.5, linear=(0, 0.1, 0))
    held = rig.event("teleop_held", mark)["details"]
    rig.settle()
    rest = held["held_at_seq"] + 500      # control cycles after the hold: the physics settled
    rig.wait(lambda: rig.states[-1]["seq"] >= rest + 100, "states well after the hold")
    assert timeout <= held["silent_s"] <= timeout + period
    assert held["held_at_seq"] - held["taken_at_seq"] <= round(timeout / period) + 1
    assert held["last_seq"] == rig.seq - 1   # the last twist sent
    by_seq = {s["seq"]: s for s in rig.states[n:]}
    before = [by_seq[k] for k in range(held["held_at_seq"] - 60, held["held_at_seq"])]
    assert speeds(before).min() > 0.09   # the twist held until the timeout
    after = [s for s in rig.states[n:] if s["seq"] >= rest]
    assert speeds(after).max() < 2e-3    # then at rest (the physics settling), held
    _, p = ee_track([by_seq[held["held_at_seq"]], after[-1]])
    assert np.linalg.norm(p[1] - p[0]) < 0.005   # braked within 5 mm


def test_the_end_effector_is_kept_in_the_workspace(rig):
    n, mark = len(rig.states), len(rig.events)
    rig.twist(1.0, linear=(0, 0, -0.25))
    rig.settle()
    event = rig.event("driver_limited", mark, kind="workspace")
    assert "workspace" in event["reason"]
    _, p = ee_track(rig.states[n:])
    assert p[:, 2].min() > FLOOR - 0.002 and p[-1, 2] < FLOOR + 0.005


def test_a_turn_past_a_joint_limit_is_refused_and_the_joints_stay_within_theirs(rig):
    kinematics = ArmKinematics(rig.cell.robot, margin=0.0)   # the URDF's limits
    n, mark = len(rig.states), len(rig.events)

    def refused():
        return any(e["kind"] == "driver_limited" and e["details"]["kind"] == "joint limits"
                   for e in rig.events[mark:])
    rig.twist(6.0, angular=(0, 0, 1.0), frame="ee", until=refused)
    rig.settle()
    assert refused()
    joints = np.array([s["joints"] for s in rig.states[n:]])
    assert np.all(joints >= kinematics.lower) and np.all(joints <= kinematics.upper)
    assert not any(e["kind"] == "driver_held" for e in rig.events[mark:])   # no protective stop
    rig.twist(1.0, angular=(0, 0, -1.0), frame="ee")   # back, for the tests after
    rig.settle()


MALFORMED = [   # each of its own kind (errors of one kind are reported once a second)
    (b'{"seq":0,"frame":"world","linear":[NaN,0,0],"angular":[0,0,0]}', "message"),
    (b'{"seq":0,"frame":"tool","linear":[0,0,0],"angular":[0,0,0]}', "/frame"),
    (b'{"seq":0,"frame":"world","linear":[0,0],"angular":[0,0,0]}', "/linear"),
    (b'{"frame":"world","linear":[0,0,0],"angular":[0,0,0]}', "/"),       # no seq
]


@pytest.mark.parametrize("payload, field", MALFORMED, ids=range(len(MALFORMED)))
def test_a_malformed_twist_is_answered_with_an_error_event_and_moves_nothing(rig, payload, field):
    seq, mark, taken = rig.node.seq, len(rig.events), rig.node.teleop_commands
    rig.operator.put(rig.keys.cmd("teleop"), payload)
    event = rig.event("driver_error", mark, kind=field)
    assert event["key"] == rig.keys.cmd("teleop")
    rig.wait(lambda: rig.node.seq > seq + 100, "cycles after it")   # the driver goes on
    assert rig.node.teleop_commands == taken and rig.node._jog is None
    assert not any(e["kind"] == "teleop_started" for e in rig.events[mark:])


def test_a_twist_is_refused_while_the_arm_is_stopped(rig):
    mark = len(rig.events)
    rig.operator.put(rig.keys.cmd("stop"), encode({"reason": "test"}, "bus-command"))
    rig.event("driver_held", mark)
    rig.twist(0.2, linear=(0.1, 0, 0))
    event = rig.event("driver_error", mark, kind="teleop refused")
    assert "stop" in event["reason"]
