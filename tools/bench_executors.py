"""Ray's overhead against the local process pool, per problem, on one cell's training plans.

Solves the same training problems (drawn and settled as ``skillcell bench`` draws them, the
installed skill plugins) with each executor and the same number of workers, ``--repeats`` times
in turn, and prints for each the best wall time, the time per problem, the overhead per problem
(the workers' time not spent searching, ``(wall x workers - search) / problems``: setting the
workers up, sending problems and plans, idling at the end) and the steady time per problem
(between the first plan's arrival and the last's, set-up left out: each plan's shard is
written as it arrives); then Ray's against the pool's. Starting the local Ray instance is timed
apart (once per run, not per problem). Checks the two datasets are the same but for the plans'
wall times.

    python tools/bench_executors.py cells/scrabble-task1.yaml --problems 100
    python tools/bench_executors.py cells/scrabble-task1.yaml --ray-address 10.0.0.5:6379
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from skillcell.config import load_cell
from skillcell.planning.dataset import Dataset, generate
from skillcell.planning.executors import Executor, ProcessExecutor, RayExecutor
from skillcell.planning.problems import generate_problems
from skillcell.plugins import load_driver, load_skills


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("cell", type=Path, help="a cell config with skill plugins installed")
    ap.add_argument("--problems", type=int, default=100, help="training problems (default 100)")
    ap.add_argument("--workers", type=int, default=2, help="workers of each executor (default 2)")
    ap.add_argument("--repeats", type=int, default=2, help="runs of each, in turn (default 2)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--ray-address", help="an existing cluster instead of a local instance")
    args = ap.parse_args(argv)
    cell = load_cell(args.cell)
    bundles = load_skills(cell)
    driver = load_driver(cell)
    try:
        problems = generate_problems(cell, "training", args.problems, args.seed, driver)
    finally:
        driver.close()
    t0 = time.perf_counter()
    with RayExecutor(args.ray_address, args.workers) as ray:
        ray_start = time.perf_counter() - t0
        pool = ProcessExecutor(args.workers)
        runs: dict[str, list[tuple[float, float, Dataset]]] = {"processes": [], "ray": []}
        for _ in range(args.repeats):
            for name, executor in (("processes", pool), ("ray", ray)):
                runs[name].append(_solve(cell, bundles, problems, args.seed, executor))
    print(f"{cell.name}: {args.problems} training problems (seed {args.seed}), "
          f"{args.workers} workers, best of {args.repeats}")
    print(f"{'executor':10}  {'wall s':>7}  {'per problem ms':>14}  {'overhead/problem ms':>19}"
          f"  {'steady/problem ms':>17}")
    best = {}
    for name, done in runs.items():
        wall, steady, data = min(done, key=lambda r: r[0])
        search = sum(s.plan.seconds for s in data.solved if s.plan is not None)
        overhead = (wall * args.workers - search) / args.problems
        best[name] = (wall, min(r[1] for r in done), data)
        print(f"{name:10}  {wall:7.2f}  {1e3 * wall / args.problems:14.1f}  {1e3 * overhead:19.1f}"
              f"  {1e3 * best[name][1]:17.1f}")
    (pooled, pooled_steady, a), (on_ray, ray_steady, b) = best["processes"], best["ray"]
    print(f"Ray against processes: {100 * (on_ray / pooled - 1):+.1f} % wall time, "
          f"{1e3 * (on_ray - pooled) / args.problems:+.1f} ms per problem; steady "
          f"{100 * (ray_steady / pooled_steady - 1):+.1f} %; starting Ray {ray_start:.1f} s once; "
          f"same dataset but wall times: {_timeless(a) == _timeless(b)}")
    return 0


def _solve(cell, bundles, problems, seed: int,
           executor: Executor) -> tuple[float, float, Dataset]:
    """The wall time (s), the steady time per problem (s) and the dataset."""
    with tempfile.TemporaryDirectory() as shards:
        t0 = time.perf_counter()
        data, _ = generate(cell, bundles, problems, seed=seed, executor=executor,
                           progress=False, shards=Path(shards))
        wall = time.perf_counter() - t0
        arrived = sorted(p.stat().st_mtime_ns for p in Path(shards).glob("0*.json"))
    return wall, (arrived[-1] - arrived[0]) * 1e-9 / (len(arrived) - 1), data


def _timeless(data: Dataset) -> dict:
    d = data.to_dict()
    for p in d["problems"]:
        p.get("plan", {}).pop("seconds", None)
    return d


if __name__ == "__main__":
    raise SystemExit(main())
