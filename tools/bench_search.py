"""The hybrid search's effort per problem: training problems of a cell solved one after the
other in this process, with the states expanded, the seconds and the plan's length or why none
was found, then the totals.

    python tools/bench_search.py cells/scrabble-task3.yaml --problems 10 --seed 0
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

from skillcell.config import load_cell
from skillcell.errors import SkillcellError
from skillcell.execution.kinematics import ArmKinematics
from skillcell.planning.problems import generate_problems
from skillcell.planning.search import HybridSearch, NoPlan, initial_state
from skillcell.plugins import load_driver, load_skills


def _indices(text: str) -> list[int]:
    try:
        indices = sorted({int(i) for i in text.split(",")})
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected indices like 8,27, got {text!r}") from None
    if indices[0] < 0:
        raise argparse.ArgumentTypeError(f"expected indices of 0 or more, got {text!r}")
    return indices


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("cell")
    parser.add_argument("--problems", type=int, default=10, help="training problems (default 10)")
    parser.add_argument("--first", type=int, default=0, help="index of the first (default 0)")
    parser.add_argument("--only", type=_indices,
                        help="these indices alone, comma-separated (e.g. 8,27)")
    parser.add_argument("--seed", type=int, default=0, help="the problems' seed (default 0)")
    parser.add_argument("--expansions", type=int, default=5000,
                        help="expanded states per problem at most (default 5000)")
    args = parser.parse_args()
    try:
        cell = load_cell(args.cell)
        bundles = load_skills(cell)
    except SkillcellError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    driver = load_driver(cell)
    try:
        only = args.only
        count = only[-1] + 1 if only else args.first + args.problems
        problems = generate_problems(cell, "training", count, args.seed, driver)
        problems = [p for p in problems if p.index in only] if only else problems[args.first:]
    finally:
        driver.close()
    search = HybridSearch(cell, bundles, expansions=args.expansions, seed=args.seed)
    kinematics = ArmKinematics(cell.robot)
    rows = []
    print(f"{'problem':>7} {'expanded':>8} {'seconds':>8}  outcome")
    for problem in problems:
        start = initial_state(cell, problem.initial, kinematics)
        t0 = time.perf_counter()
        try:
            plan = search.solve(start, problem.goal, seed=problem.index)
            outcome, expanded = f"{len(plan.steps)} skills", plan.expanded
        except NoPlan as e:
            outcome, expanded = f"no plan: {e.message}", None
        seconds = time.perf_counter() - t0
        rows.append((expanded, seconds))
        print(f"{problem.index:>7} {expanded if expanded is not None else '-':>8} "
              f"{seconds:>8.2f}  {outcome}")
    solved = [r for r in rows if r[0] is not None]
    print(f"solved {len(solved)} of {len(rows)}; seconds per problem: median "
          f"{statistics.median(r[1] for r in rows):.2f}, total {sum(r[1] for r in rows):.1f}"
          + (f"; expanded per solved problem: median {statistics.median(r[0] for r in solved):.0f}"
             if solved else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
