"""The scripted teleoperator as a client of the bus: it performs a skill's ``demo`` script (the
one :mod:`teleop` performs in-process) the way an operator at a teleoperation device does, with
twists on ``cmd/teleop`` that steer the observed hand along the script's moves, and marks the
demonstration on ``cmd/demo`` for the recorder of ``skillcell demos record``: ``start`` with the
free parameters it aims at, ``stop`` when the outcome passes the script's checks, ``discard``
with the reason otherwise. What is recorded is what any device's demonstration gives.

    python tools/teleop_bus.py cells/scrabble-task1.yaml --skill Pi_St --count 5 --out demos.mcap

runs the recorder, the driver node in real time and this operator in one process, on the
cell's bus; each demonstration starts from a start of the script's setups, placed in the
emulated cell as a person places the objects by hand (its prerequisite skills performed there,
unrecorded). The shipped recordings come from :mod:`demonstrate` in-process, faster than real
time and the same to the bit on every machine; this path records in real time.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pinocchio as pin
import zenoh

sys.path.insert(0, str(Path(__file__).resolve().parent))

from teleop import DURATION_SPREAD, SETTLE_S, DemonstrationFailed, Teleoperator, judge_outcome  # noqa: E402,I001

from skillcell.bus.codec import BusMessageError, decode  # noqa: E402
from skillcell.bus.driver_node import DriverNode  # noqa: E402
from skillcell.bus.keys import Keys  # noqa: E402
from skillcell.bus.remote_driver import DriverStates  # noqa: E402
from skillcell.bus.session import open_session  # noqa: E402
from skillcell.bus.teleop_client import TeleopClient  # noqa: E402
from skillcell.config import Cell, Skill, load_cell  # noqa: E402
from skillcell.errors import SkillcellError  # noqa: E402
from skillcell.execution.kinematics import ArmKinematics, pose_to_se3, se3_to_pose  # noqa: E402
from skillcell.execution.motion import MotionPath  # noqa: E402
from skillcell.skills.script import gap_command, move_poses  # noqa: E402
from skillcell.state import CellState  # noqa: E402

PUBLISH_HZ = 100.0     # twists per second
GAIN = 4.0             # 1/s: the twist per metre (radian) the hand is off its path
REACHED = (0.002, np.radians(1.0))   # m, rad: a move's end reached
CONVERGE_S = 1.0       # s a move may take past its duration to reach its end
TIMEOUT_S = 15.0       # s to wait for a state or an event


class BusTeleoperator:
    """The scripted teleoperator on ``cell``'s bus from ``session``: it sees the driver's states
    as the kernel takes them (:class:`~skillcell.bus.remote_driver.DriverStates`) and the
    recorder's events (a malformed one dropped), and publishes twists and marks."""

    def __init__(self, cell: Cell, session: zenoh.Session) -> None:
        self.cell, self.keys = cell, Keys(cell.name)
        self.client = TeleopClient(cell, session)
        self.home = ArmKinematics(cell.robot).fk(np.asarray(cell.robot.home, float))
        self.states = DriverStates(cell, session)
        self.events: list[dict] = []
        self._events = session.declare_subscriber(self.keys.events, self._on_event)

    def _on_event(self, sample: zenoh.Sample) -> None:
        try:
            self.events.append(decode(sample.payload.to_bytes(), "bus-event",
                                      str(sample.key_expr)))
        except BusMessageError:
            pass

    def observed(self) -> CellState:
        return _wait(lambda: self.states.newest, "a state from the driver")

    def demonstrate(self, skill: Skill, free: dict[str, np.ndarray],
                    rng: np.random.Generator) -> None:
        """One marked demonstration of ``skill`` aiming at ``free`` from the arm's state now:
        ``stop`` if its outcome passes, else ``discard``; raises :class:`DemonstrationFailed`
        (after the discard) for a failed one."""
        since = len(self.events)
        self.client.mark("start", free={k: np.asarray(v, float).tolist() for k, v in free.items()})
        self._event("demo_started", since)
        start = self.observed()
        try:
            self.perform(skill, free, rng)
            judge_outcome(self.cell, skill, start, free, self.observed(), self.home)
        except DemonstrationFailed as e:
            self.client.mark("discard", reason=str(e))
            self._event("demo_discarded", since)
            raise
        self.client.mark("stop")
        self._event("demo_recorded", since)

    def perform(self, skill: Skill, free: dict[str, np.ndarray],
                rng: np.random.Generator) -> None:
        """Follow ``skill``'s script from the observed state, each step over its duration (varied
        as a person's), then hold still while the cell settles."""
        state = self.observed()
        gap = state.gripper_command if not state.grasped else 0.0
        cursor = pose_to_se3(state.ee)
        for step in skill.demo["steps"]:
            seconds = step["duration"] * (1 + rng.uniform(-DURATION_SPREAD, DURATION_SPREAD))
            target_gap = gap_command(self.cell, step, gap)
            path = self._path(step.get("move"), cursor, free)
            self._follow(path, gap, target_gap, seconds)
            cursor, gap = path(1.0), target_gap
        self._follow(lambda s: cursor, gap, gap, SETTLE_S, converge=False)

    def _path(self, move: dict | None, cursor: pin.SE3, free: dict[str, np.ndarray]
              ) -> Callable[[float], pin.SE3]:
        """The hand's path of one move from ``cursor``, its progress 0..1 -> pose: a carry moves
        the held object in a straight line and turns it evenly, the hand keeping its grasp
        (as the in-process teleoperator carries); any other move does so with the hand."""
        if move is None:
            return lambda s: cursor
        now = self.observed()
        try:
            poses = move_poses(self.cell, move, free, se3_to_pose(cursor), now.ee, now.objects,
                               self.home)
        except SkillcellError as e:   # a carry of an object tilted in the hand
            raise DemonstrationFailed("object tilted in the hand", str(e)) from None
        target = pose_to_se3(min(poses, key=lambda p: _turn(pose_to_se3(p), cursor)))
        if "carry" not in move:
            return _straight(cursor, target)
        held = pose_to_se3(now.objects[move["carry"]["object"]])
        grasp = held.actInv(pose_to_se3(now.ee))   # the hand in the object's frame
        carried = _straight(held, target * grasp.inverse())
        return lambda s: carried(s) * grasp

    def _follow(self, path: Callable[[float], pin.SE3], gap0: float, gap1: float,
                seconds: float, converge: bool = True) -> None:
        """Steer the hand along ``path`` (progress 0..1 -> pose, world) over ``seconds`` with
        minimum-jerk timing, the fingers from ``gap0`` to ``gap1``; then, if ``converge``, on
        until the hand is at the path's end (at most ``CONVERGE_S``)."""
        t0, dt = time.monotonic(), 1.0 / PUBLISH_HZ
        while True:
            t = time.monotonic() - t0
            s = _minimum_jerk(min(t / seconds, 1.0))
            ahead = _minimum_jerk(min((t + dt) / seconds, 1.0))
            want, then = path(s), path(ahead)
            ee = pose_to_se3(self.observed().ee)
            feed = (then.translation - want.translation) / dt, \
                pin.log3(then.rotation @ want.rotation.T) / dt
            off = want.translation - ee.translation, pin.log3(want.rotation @ ee.rotation.T)
            if t >= seconds and (not converge or t >= seconds + CONVERGE_S or (
                    np.linalg.norm(off[0]) < REACHED[0] and np.linalg.norm(off[1]) < REACHED[1])):
                return
            self.client.twist(feed[0] + GAIN * off[0], feed[1] + GAIN * off[1],
                              gripper=gap0 + (gap1 - gap0) * s)
            time.sleep(dt)

    def _event(self, kind: str, since: int) -> dict:
        return _wait(lambda: next((e for e in self.events[since:] if e["kind"] == kind), None),
                     f"{kind} from the recorder")

    def close(self) -> None:
        self.states.close()
        self._events.undeclare()
        self.client.close()


def _wait(ok, what: str):
    deadline = time.monotonic() + TIMEOUT_S
    while not (value := ok()):
        if time.monotonic() > deadline:
            raise TimeoutError(f"no {what} within {TIMEOUT_S:g} s")
        time.sleep(0.005)
    return value


def _minimum_jerk(s: float) -> float:
    return 10 * s**3 - 15 * s**4 + 6 * s**5


def _straight(a: pin.SE3, b: pin.SE3) -> Callable[[float], pin.SE3]:
    """Progress 0..1 -> the pose a straight line and an even turn take from ``a`` to ``b``."""
    turn = pin.log3(b.rotation @ a.rotation.T)
    return lambda s: pin.SE3(pin.exp3(s * turn) @ a.rotation,
                             a.translation + s * (b.translation - a.translation))


def _turn(a: pin.SE3, b: pin.SE3) -> float:
    return float(np.linalg.norm(pin.log3(a.rotation.T @ b.rotation)))


def record_over_bus(cell: Cell, skill: str, out: Path, count: int, seed: int = 0,
                    attempts: int | None = None) -> tuple[int, list[str]]:
    """``count`` demonstrations of ``skill`` recorded over ``cell``'s bus into ``out`` by
    ``skillcell demos record``'s recorder, performed by :class:`BusTeleoperator` against the
    driver node in real time, demonstration k from setup seed ``[seed, k]``; at most
    ``attempts`` (default 3 x ``count``). Returns (written, reasons of the discarded)."""
    from skillcell.operate import record_demos
    from skillcell.plugins import load_driver

    done = threading.Event()
    recorder = threading.Thread(target=record_demos, args=(cell, skill, out),
                                kwargs={"count": count, "seed": seed, "stop": done}, daemon=True)
    recorder.start()
    driver = load_driver(cell)
    scripted = Teleoperator(cell, driver, MotionPath.for_cell(cell, driver))
    driver_session, operator_session = open_session(cell, "driver"), open_session(cell, "client")
    operator = BusTeleoperator(cell, operator_session)
    written, discarded = 0, []
    try:
        for k in range(attempts or 3 * count):
            if written == count:
                break
            trial_seed = int(np.random.SeedSequence([seed, k]).generate_state(1)[0])
            try:
                trial = scripted.setup(skill, trial_seed)   # the objects placed by hand
            except DemonstrationFailed as e:
                discarded.append(f"setup: {e}")
                continue
            node = DriverNode(cell, driver, driver_session)
            loop = threading.Thread(target=node.run, daemon=True)
            loop.start()
            try:   # states of this node: numbered from its start, not the one before's
                _wait(lambda n=node: n.seq > 50 and 0 <= operator.states.seq <= n.seq,
                      "states of the driver node")
                operator.demonstrate(trial.skill, trial.free, trial.rng)
                written += 1
            except DemonstrationFailed as e:
                discarded.append(str(e))
            finally:
                node.close()
                loop.join(timeout=5)
                node.undeclare()
    finally:
        done.set()
        recorder.join(timeout=30)
        operator.close()
        operator_session.close()
        driver_session.close()
        driver.close()
    return written, discarded


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("cell", type=Path)
    ap.add_argument("--skill", required=True)
    ap.add_argument("--count", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    cell = load_cell(args.cell)
    written, discarded = record_over_bus(cell, args.skill, args.out, args.count, args.seed)
    print(f"{written} of {args.count} demonstrations of {args.skill} recorded over the bus into "
          f"{args.out}; {len(discarded)} discarded" + "".join(f"\n  {r}" for r in discarded))
    return 0 if written == args.count else 1


if __name__ == "__main__":
    sys.exit(main())
