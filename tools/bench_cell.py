"""Benchmark of the emulated cells and the motion path, per shipped cell config.

For each cell: physics steps per second with the arm holding still (the control rate is 1 kHz, so
this is the real-time factor x 1000), the time of a reset (the world is rebuilt), and, over
``--demos`` scripted demonstrations of every skill (seeds as ``tools/demonstrate.py`` draws them):
IK time per waypoint, Ruckig time per control cycle (median and p99), simulated seconds per wall
second while demonstrating, and the success rate per skill. One process; ``tools/demonstrate.py``
prints the time to record a whole task with its default counts over two processes.

    python tools/bench_cell.py [--cells cells/scrabble-task1.yaml ...] [--demos 3] [--seed 0] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from demonstrate import attempt_seed  # noqa: E402
from teleop import DemonstrationFailed, Teleoperator  # noqa: E402

import skillcell  # noqa: E402
from skillcell.config import load_cell  # noqa: E402
from skillcell.execution.motion import MotionPath  # noqa: E402
from skillcell.placement import home_placements  # noqa: E402
from skillcell.plugins import load_driver  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


class TimedMotionPath(MotionPath):
    """The motion path, keeping the IK and Ruckig timings of everything it runs."""

    def __init__(self, *args, **kw) -> None:
        super().__init__(*args, **kw)
        self.ik_seconds, self.waypoints, self.ruckig_seconds = 0.0, 0, []

    def solve(self, reference, start):
        joints = super().solve(reference, start)
        self.ik_seconds += joints.ik_seconds
        self.waypoints += len(reference.t)
        return joints

    def execute(self, reference, **kw):
        run = super().execute(reference, **kw)
        self.ruckig_seconds.extend(run.ruckig_seconds)
        return run


def bench_cell(path: Path, demos: int, seed: int) -> dict:
    cell = load_cell(path)
    driver = load_driver(cell)
    try:
        homes = home_placements(cell)
        resets = []
        for _ in range(5):
            t0 = time.perf_counter()
            driver.reset(cell.robot.home, cell.robot.gripper_max, homes)
            resets.append(time.perf_counter() - t0)
        driver.step(200)
        cycles = 3000
        t0 = time.perf_counter()
        driver.step(cycles)
        idle = cycles / (time.perf_counter() - t0)
        motion = TimedMotionPath(cell.robot, driver)
        operator = Teleoperator(cell, driver, motion)
        skills, simulated, wall = {}, 0.0, 0.0
        for name, skill in cell.skills.items():
            if skill.demo is None:
                continue
            ok, reasons = 0, {}
            for attempt in range(demos):
                t_sim0, t0 = driver.state().t, time.perf_counter()
                try:
                    operator.demonstrate(name, attempt_seed(seed, name, attempt))
                    ok += 1
                except DemonstrationFailed as e:
                    reasons[e.reason] = reasons.get(e.reason, 0) + 1
                wall += time.perf_counter() - t0
                simulated += driver.state().t - t_sim0
            skills[name] = {"succeeded": ok, "attempts": demos, "failures": reasons}
    finally:
        driver.close()
    ruckig = np.array(motion.ruckig_seconds)
    return {
        "cell": cell.name, "objects": len(cell.objects), "skills": len(skills),
        "physics_steps_per_s_idle": idle, "reset_ms": 1e3 * float(np.median(resets)),
        "ik_us_per_waypoint": 1e6 * motion.ik_seconds / max(motion.waypoints, 1),
        "ruckig_us_per_cycle_median": 1e6 * float(np.median(ruckig)),
        "ruckig_us_per_cycle_p99": 1e6 * float(np.percentile(ruckig, 99)),
        "demonstrating_sim_s_per_wall_s": simulated / wall,
        "demo_wall_s_mean": wall / max(demos * len(skills), 1),
        "success_rate": sum(s["succeeded"] for s in skills.values()) / max(demos * len(skills), 1),
        "per_skill": skills,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cells", nargs="+", type=Path, default=sorted((ROOT / "cells").glob("*.yaml")))
    ap.add_argument("--demos", type=int, default=3, help="demonstrations tried per skill (default 3)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path, help="also write the figures as JSON")
    args = ap.parse_args(argv)
    if args.demos < 1:
        ap.error("--demos must be at least 1")
    rows = []
    print(f"{'cell':16s} {'steps/s':>8s} {'reset':>8s} {'IK/wp':>8s} {'Ruckig':>14s} "
          f"{'sim/wall':>8s} {'s/demo':>7s} {'success':>8s}")
    for path in args.cells:
        r = bench_cell(path, args.demos, args.seed)
        rows.append(r)
        print(f"{r['cell']:16s} {r['physics_steps_per_s_idle']:8.0f} {r['reset_ms']:6.1f}ms "
              f"{r['ik_us_per_waypoint']:6.0f}us {r['ruckig_us_per_cycle_median']:5.1f}/"
              f"{r['ruckig_us_per_cycle_p99']:4.1f}us {r['demonstrating_sim_s_per_wall_s']:8.2f} "
              f"{r['demo_wall_s_mean']:7.2f} {100 * r['success_rate']:7.1f}%", flush=True)
        for name, s in r["per_skill"].items():
            if s["failures"]:
                print(f"    {name}: {s['succeeded']}/{s['attempts']} ({s['failures']})")
    print("Ruckig: median/p99 per control cycle; sim/wall: simulated s per wall s while demonstrating")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({
            "demos_per_skill": args.demos, "seed": args.seed, "skillcell": skillcell.__version__,
            "python": platform.python_version(), "machine": platform.machine(), "cells": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
