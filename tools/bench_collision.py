"""Time the motion path's collision check (``robot.collision_check``): one configuration tested
against the fixtures, and the GTN's online loop on the same validation problems with the check
off and on: per decision, the GTN's decision time and the time the motion path spent in the
collision tests of its references (those looked ahead too), and what the check refused.

    python tools/bench_collision.py runs/scrabble-task1/gtn.json cells/scrabble-task1.yaml \
        --problems 5
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from skillcell.config import load_cell
from skillcell.execution.collision import CollisionModel
from skillcell.execution.motion import MotionPath
from skillcell.planning.online import OnlineLoop
from skillcell.planning.problems import draw_problem
from skillcell.plugins import load_driver, load_planner, load_skills


class Timed(CollisionModel):
    """A collision model that adds up the time spent in its path tests."""

    seconds = 0.0

    def first_hit(self, joints, gripper=0.0):
        t0 = time.perf_counter()
        try:
            return super().first_hit(joints, gripper)
        finally:
            self.seconds += time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("gtn", type=Path, help="a GTN file (gtn.json of skillcell bench)")
    parser.add_argument("cell", type=Path, help="the cell config it was learned for")
    parser.add_argument("--problems", type=int, default=5, help="validation problems (default 5)")
    parser.add_argument("--seed", type=int, default=1, help="their seed (default 1)")
    args = parser.parse_args(argv)
    cell = load_cell(args.cell)
    model = CollisionModel(cell)
    home = np.asarray(cell.robot.home, float)
    t0 = time.perf_counter()
    for _ in range(2000):
        model.hit(home, cell.robot.gripper_max)
    print(f"one configuration: {(time.perf_counter() - t0) / 2000 * 1e6:.1f} us")
    bundles = load_skills(cell)
    gtn = load_planner(cell, "online", bundles).load(args.gtn)
    driver = load_driver(cell)
    try:
        for checked in (False, True):
            collision = Timed(cell) if checked else None
            motion = MotionPath(cell.robot, driver, collision=collision)
            loop = OnlineLoop(cell, gtn, bundles, motion)
            decisions, solved, refused, spent = [], 0, [], 0.0
            for k in range(args.problems):
                problem = draw_problem(cell, "validation", k, args.seed, driver)
                before = collision.seconds if collision else 0.0
                episode = loop.solve(problem)
                solved += episode.success
                decisions += [d["t_ms"] for d in episode.decisions]
                spent += (collision.seconds - before) if collision else 0.0
                refused += [d["unreachable"] for d in episode.decisions
                            if "would collide" in d.get("unreachable", "")]
            per = 1e3 * spent / max(len(decisions), 1)
            print(f"collision check {'on ' if checked else 'off'}: {solved}/{args.problems} "
                  f"solved, {len(decisions)} decisions, {np.median(decisions):.1f} ms median "
                  f"per decision, {per:.2f} ms of collision tests per decision; "
                  f"{len(refused)} references refused as colliding")
            for why in refused[:5]:
                print(f"  refused: {why}")
    finally:
        driver.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
