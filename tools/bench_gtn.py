"""Time GTN queries alone: learn the GTN from a plan dataset and query it on the states of its
plans, as the online loop would after each skill; prints t_L and the t_E median, p99 and max,
and how often the query gives the plan's own choice; and the median CPU time of the process per
query, which other work on a shared machine inflates less than the wall-clock time.

``--physics N`` runs N control cycles of the emulated cell (PyBullet DIRECT, the arm held at
home) before each query, as a skill's execution does in the benchmark's lock-step loop: the
physics evicts the query's code and data from the CPU caches, which the figure then includes.

    python tools/bench_gtn.py runs/scrabble-task1/plans.json cells/scrabble-task1.yaml --plans 30
    python tools/bench_gtn.py runs/scrabble-task1/plans.json cells/scrabble-task1.yaml --physics 3000
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from skillcell.config import load_cell
from skillcell.placement import home_placements
from skillcell.planning.dataset import load_dataset
from skillcell.planning.gtn import END, START, learn_gtn
from skillcell.plugins import load_driver


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("dataset", type=Path, help="plan dataset (plans.json of skillcell bench)")
    parser.add_argument("cell", type=Path, help="the cell config it was made for")
    parser.add_argument("--plans", type=int, default=30, help="plans whose states are queried (default 30)")
    parser.add_argument("--repeats", type=int, default=3, help="passes over the queries (default 3)")
    parser.add_argument("--physics", type=int, default=0, metavar="N",
                        help="control cycles of the emulated cell before each query (default 0)")
    args = parser.parse_args(argv)
    cell = load_cell(args.cell)
    plans = load_dataset(args.dataset, cell).plans
    t0 = time.perf_counter()
    gtn = learn_gtn(cell, plans)
    t_l = time.perf_counter() - t0
    queries = []
    for problem, plan in plans[:args.plans]:
        node = START
        states = [plan.initial] + [s.state for s in plan.steps]
        for state, want in zip(states, [*plan.skills, END], strict=True):
            queries.append((node, state, problem.goal, want))
            node = want
    driver = None
    if args.physics:
        driver = load_driver(cell)
        driver.reset(cell.robot.home, cell.robot.gripper_max, home_placements(cell))
    times, cpu, agree = [], [], 0
    for _ in range(args.repeats):
        for node, state, goal, want in queries:
            if driver is not None:
                for _ in range(args.physics):
                    driver.command(np.asarray(cell.robot.home, float), cell.robot.gripper_max)
                    driver.step(1)
            t, c = time.perf_counter(), time.process_time()
            decision = gtn.decide(node, state, goal)
            times.append(time.perf_counter() - t)
            cpu.append(time.process_time() - c)
            agree += decision.skill == want
    ms = 1e3 * np.array(times)
    print(f"GTN of {cell.name} from {len(plans)} plans: {len(gtn.nodes)} nodes, {len(gtn.edges)} edges, "
          f"{gtn.n_tpgmms} TP-GMMs; t_L {t_l:.3f} s")
    if driver is not None:
        driver.close()
    between = f", {args.physics} physics cycles before each" if args.physics else ""
    print(f"t_E over {len(times)} queries{between}: median {np.median(ms):.2f} ms, "
          f"p99 {np.percentile(ms, 99):.2f} ms, max {ms.max():.2f} ms; "
          f"the plan's own choice {100 * agree / len(times):.1f} %")
    print(f"CPU time per query: median {1e3 * np.median(cpu):.3f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
