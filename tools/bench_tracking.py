"""Whether the scripted demonstrations are physically clean: each skill's script performed
in-process (as :mod:`demonstrate` records it) while the commanded and the measured joints are
compared every control cycle, and the measured arm is tested against the cell's fixtures.

    python tools/bench_tracking.py cells/scrabble-task1.yaml [--skills Re_St2Fl,Pi_Si] [--trials 3]

Per skill: the demonstrations that passed the script's checks, the most any joint lagged its
command (rad, and which joint), the share of control cycles with a lag past the driver node's
protective stop (:data:`~skillcell.bus.driver_node.TRACKING_LIMIT`: a real-time cell would have
stopped the arm there), and the first fixture the arm touched (coal, every ``CHECK_EVERY``
cycles; contacts up to 3 mm deep do not count). A joint that lags its command far is blocked:
the arm pushes against something, which the in-process path does not notice.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from teleop import DemonstrationFailed, Teleoperator  # noqa: E402,I001

from skillcell.bus.driver_node import TRACKING_LIMIT  # noqa: E402
from skillcell.config import load_cell  # noqa: E402
from skillcell.execution.collision import CollisionModel  # noqa: E402
from skillcell.execution.driver import Driver  # noqa: E402
from skillcell.execution.motion import MotionPath  # noqa: E402
from skillcell.plugins import load_driver  # noqa: E402

CHECK_EVERY = 10   # control cycles between two collision tests of the measured arm


class Tracked:
    """``driver``'s commanded and measured joints at every control cycle, and the first fixture
    the measured arm touches (``collision``: the fixtures only), while :meth:`watching`."""

    def __init__(self, driver: Driver, collision: CollisionModel) -> None:
        self.driver, self.collision = driver, collision
        self.lags: list[np.ndarray] = []     # (7,) rad per cycle
        self.contact: str | None = None
        self._command = self._step = None
        self._commanded: np.ndarray | None = None

    def __enter__(self) -> Tracked:
        driver = self.driver
        self._command, self._step = driver.command, driver.step

        def command(joints, gripper):
            self._commanded = np.asarray(joints, float)
            self._command(joints, gripper)

        def step(n: int = 1):
            for _ in range(n):
                self._step(1)
                if self._commanded is None:
                    continue
                state = driver.state()
                self.lags.append(np.abs(state.joints - self._commanded))
                if self.contact is None and len(self.lags) % CHECK_EVERY == 0:
                    hit = self.collision.hit(state.joints, state.gripper)
                    self.contact = None if hit is None else str(hit)

        driver.command, driver.step = command, step
        return self

    def __exit__(self, *exc) -> None:
        self.driver.command, self.driver.step = self._command, self._step


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("cell", type=Path)
    ap.add_argument("--skills", help="comma-separated skills (default: every scripted one)")
    ap.add_argument("--trials", type=int, default=3, help="demonstrations per skill (default 3)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    cell = load_cell(args.cell)
    names = args.skills.split(",") if args.skills else [
        n for n, s in cell.skills.items() if s.demo is not None]
    unknown = [n for n in names if n not in cell.skills or cell.skill(n).demo is None]
    if unknown:
        ap.error(f"no scripted skill {', '.join(unknown)} in {args.cell}")
    driver = load_driver(cell)
    teleoperator = Teleoperator(cell, driver, MotionPath.for_cell(cell, driver))
    collision = CollisionModel(cell)
    collision.place({})
    print(f"{cell.name}: {args.trials} demonstrations a skill, protective stop past "
          f"{TRACKING_LIMIT} rad of lag")
    print(f"{'skill':<14} {'passed':>6} {'max lag rad':>11} {'joint':>5} {'past stop':>9}  "
          "first fixture contact")
    worst = 0.0
    for name in names:
        lags, passed, contact = [], 0, None
        for k in range(args.trials):
            seed = int(np.random.SeedSequence([args.seed, k]).generate_state(1)[0])
            with Tracked(driver, collision) as tracked:
                try:
                    teleoperator.demonstrate(name, seed)
                    passed += 1
                except DemonstrationFailed:
                    pass
            lags += tracked.lags
            contact = contact or tracked.contact
        lag = np.array(lags).reshape(-1, 7)
        top = lag.max(axis=0) if len(lag) else np.zeros(7)
        past = float(np.mean(lag.max(axis=1) > TRACKING_LIMIT)) if len(lag) else 0.0
        worst = max(worst, float(top.max()))
        print(f"{name:<14} {passed:>3}/{args.trials:<2} {top.max():>11.3f} "
              f"{int(np.argmax(top)) + 1:>5} {past:>9.1%}  {contact or '-'}")
    driver.close()
    return 0 if worst <= TRACKING_LIMIT else 1


if __name__ == "__main__":
    sys.exit(main())
