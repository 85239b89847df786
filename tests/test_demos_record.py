"""A skill demonstrated entirely over the bus (real zenoh sessions on loopback, the driver node
in real time on PyBullet DIRECT): an operator's client teleoperates the arm with twists on
``cmd/teleop`` and marks the demonstrations on ``cmd/demo`` while ``skillcell demos record``'s
recorder writes them; ``skillcell skill learn`` learns the skill from that recording alone, and
the learned skill then succeeds from a start none of the demonstrations had."""

from __future__ import annotations

import json
import threading
import time

import numpy as np
import pinocchio as pin
import pytest
from loopback import task1_on_free_port, wait_for

from skillcell.bus.codec import decode
from skillcell.bus.driver_node import DriverNode
from skillcell.bus.keys import Keys
from skillcell.bus.session import open_session
from skillcell.bus.teleop_client import TeleopClient
from skillcell.cli import main
from skillcell.config import load_cell
from skillcell.demonstrations import read_demonstrations
from skillcell.execution.kinematics import pose_to_se3, se3_to_pose
from skillcell.execution.motion import MotionPath
from skillcell.execution.trial import try_skill
from skillcell.operate import record_demos
from skillcell.placement import sample_placements
from skillcell.plugins import load_driver
from skillcell.skills.bundle import load_bundle

pytestmark = [pytest.mark.slow, pytest.mark.realtime]
SKILL = "Pi_St"        # Task-1's simplest: pick a standing letter from the top
DEMOS = 7
NEW_START = 1000       # the seed of the learned skill's start (the demonstrations': 0 to DEMOS)
GAIN = 6.0             # 1/s: the operator's twist per metre (radian) still to go
REACHED = (0.003, np.radians(2.0))   # m, rad: close enough to go on


class Operator:
    """A person at a teleoperation device: sees the observed state, moves the hand to poses
    with twists, opens and closes the gripper, marks the demonstrations."""

    def __init__(self, cell, session) -> None:
        self.cell, self.keys = cell, Keys(cell.name)
        self.client = TeleopClient(cell, session)
        self.state: dict | None = None
        self.events: list[dict] = []
        self.gripper = cell.robot.gripper_max
        self._subs = [
            session.declare_subscriber(self.keys.state, self._on_state),
            session.declare_subscriber(self.keys.events, lambda s: self.events.append(
                decode(s.payload.to_bytes(), "bus-event", str(s.key_expr))))]

    def _on_state(self, sample) -> None:
        self.state = json.loads(sample.payload.to_bytes())

    def wait(self, ok, what: str, timeout: float = 15.0):
        return wait_for(ok, timeout, what)

    def event(self, kind: str, since: int) -> dict:
        return self.wait(lambda: next((e for e in self.events[since:] if e["kind"] == kind),
                                      None), f"{kind} event")

    def move_to(self, pose: np.ndarray) -> None:
        """Twists towards ``pose`` (world) until the hand is there."""
        def there() -> bool:
            ee = pose_to_se3(np.asarray(self.state["ee"]))
            error = pose_to_se3(pose).translation - ee.translation
            turn = pin.log3(pose_to_se3(pose).rotation @ ee.rotation.T)
            if np.linalg.norm(error) < REACHED[0] and np.linalg.norm(turn) < REACHED[1]:
                return True
            self.client.twist(GAIN * error, GAIN * turn, gripper=self.gripper)
            time.sleep(0.01)
            return False
        self.wait(there, f"the hand at {np.round(pose, 3).tolist()}")

    def grip(self, gap: float, seconds: float) -> None:
        """Open or close the fingers to ``gap``, holding the hand still for ``seconds``."""
        self.gripper = gap
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.client.twist(gripper=gap)
            time.sleep(0.01)

    def grasp_pose(self, name: str, grasp: str) -> np.ndarray:
        """The hand's pose for ``grasp`` of object ``name`` as observed, the way round of the
        two (a parallel gripper) that turns the hand least."""
        obj = pose_to_se3(np.asarray(self.state["objects"][name]))
        base = obj * pose_to_se3(self.cell.objects[name].grasps[grasp])
        flip = pin.SE3(pin.utils.rotate("z", np.pi), np.zeros(3))
        ee = pose_to_se3(np.asarray(self.state["ee"])).rotation
        return se3_to_pose(min((base, base * flip), key=lambda g: np.linalg.norm(
            pin.log3(g.rotation @ ee.T))))

    def demonstrate_pick(self, name: str, grasp: str) -> None:
        """Pi_St as a person does it: above the object, down, close, lift; marked."""
        mark = len(self.events)
        self.client.mark("start")
        self.event("demo_started", mark)
        target = self.grasp_pose(name, grasp)
        above = np.r_[target[:3] + [0, 0, 0.10], target[3:]]
        self.move_to(above)
        self.move_to(target)
        self.grip(0.0, 0.8)
        self.move_to(np.r_[target[:3] + [0, 0, 0.12], target[3:]])
        self.client.mark("stop")
        self.event("demo_recorded", mark)

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        self.client.close()


def test_a_skill_recorded_over_the_bus_is_learned_and_runs_from_a_new_start(tmp_path):
    cell = load_cell(task1_on_free_port(tmp_path))
    skill = cell.skill(SKILL)
    recording = tmp_path / "bus-demos.mcap"
    done = threading.Event()
    recorder = threading.Thread(target=record_demos, args=(cell, SKILL, recording),
                                kwargs={"count": DEMOS, "stop": done}, daemon=True)
    recorder.start()   # it stands where a kernel would listen: the others connect to it
    driver = load_driver(cell)
    driver_session, operator_session = open_session(cell, "driver"), open_session(cell, "client")
    operator = Operator(cell, operator_session)
    try:
        for k in range(DEMOS):   # each from its own start: the letter placed by hand, arm home
            poses = sample_placements(np.random.default_rng(k), cell, skill.setup(0).start)
            driver.reset(cell.robot.home, cell.robot.gripper_max, poses)
            driver.step(300)
            node = DriverNode(cell, driver, driver_session)
            loop = threading.Thread(target=node.run, daemon=True)
            loop.start()
            operator.gripper = cell.robot.gripper_max
            operator.wait(lambda n=node: n.seq > 100 and operator.state["seq"] > 50, "states")
            try:
                operator.demonstrate_pick("letter", "top")
            finally:
                node.close()
                loop.join(timeout=5)
                node.undeclare()
        recorder.join(timeout=30)
        assert not recorder.is_alive()
    finally:
        done.set()
        operator.close()
        operator_session.close()
        driver_session.close()
        driver.close()

    demos = read_demonstrations(recording)
    assert [d.skill for d in demos] == [SKILL] * DEMOS
    assert all(set(d.frames) == {"robot", "letter"} and np.allclose(np.diff(d.t), 0.1)
               for d in demos)
    assert all(d.grasped[-1] and not d.grasped[0] for d in demos)

    bundles = tmp_path / "skills"
    assert main(["skill", "learn", str(recording), "--out", str(bundles),
                 "--cell", str(cell.path)]) == 0
    bundle = load_bundle(bundles / SKILL)
    driver = load_driver(cell)
    try:
        outcome = try_skill(cell, SKILL, MotionPath.for_cell(cell, driver), lambda _: bundle,
                            seed=NEW_START)[-1]
    finally:
        driver.close()
    assert outcome.unreachable is None
    letter, ee = outcome.observed.objects["letter"], outcome.observed.ee
    assert outcome.observed.grasped and np.linalg.norm(letter[:3] - ee[:3]) < 0.05
    assert letter[2] > 0.12   # lifted off the platform (its top at 5 cm)
