"""Learning curves: the GTN's success and size against the number of training plans.

    python tools/learning_curve.py TASK [--plans 10,20,50,100,200] [--seeds 1,2,3]
                                        [--validation 30] [--out runs/curve-<cell>] [--jobs 2]

For each seed, the hybrid search solves the seed's training problems in order until it has the
largest number of plans asked for (the problems ``0 .. k`` of a seed are the same whatever their
count, so the first ``n`` plans of one dataset are what a run on ``n`` plans learns from); a GTN
is learned from the first ``n`` plans for each ``n`` (and the paper's dataset size, as plans),
and solves the seed's validation problems ``0 .. validation-1`` online on the emulated arm,
alone. Everything goes to ``OUT/seed-S/``, kept as it arrives (an interrupted run goes on with
``--resume``); ``OUT/curve.json`` has every point, ``OUT/curve.png`` plots success and GTN size
against the plans (mean and range over the seeds), and a table is printed.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from skillcell.config import load_cell
from skillcell.planning import benchmark, summary
from skillcell.planning.dataset import generate
from skillcell.planning.executors import ProcessExecutor
from skillcell.planning.paper import PAPER
from skillcell.planning.problems import generate_problems
from skillcell.plugins import load_driver, load_planner, load_skills
from skillcell.shipped import cell_path

MARGIN = 1.3   # training problems drawn per plan wanted: some find no plan within the budget


def _sizes(text: str) -> list[int]:
    sizes = sorted({int(v) for v in text.split(",")})
    if not sizes or sizes[0] < 1:
        raise argparse.ArgumentTypeError(f"expected positive plan counts, got {text!r}")
    return sizes


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("task", help="a shipped task (task1, task2, task3, assembly) or a cell config")
    ap.add_argument("--plans", type=_sizes, default=[10, 20, 50, 100, 200],
                    help="plan counts to learn from, comma separated (default 10,20,50,100,200; "
                         "the paper's dataset size is added)")
    ap.add_argument("--no-paper-size", action="store_true", help="do not add the paper's size")
    ap.add_argument("--seeds", type=_sizes, default=[1, 2, 3], help="seeds (default 1,2,3)")
    ap.add_argument("--validation", type=int, default=30, help="validation problems (default 30)")
    ap.add_argument("--expansions", type=int, default=None,
                    help="the search's budget per training problem, states (default the bench's)")
    ap.add_argument("--out", type=Path, help="output folder (default runs/curve-<cell>)")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--resume", action="store_true", help="go on from an interrupted run")
    args = ap.parse_args(argv)
    cell = load_cell(cell_path(args.task))
    sizes = list(args.plans)
    paper = PAPER.get(cell.name, (None,))[0]
    if paper is not None and not args.no_paper_size and paper not in sizes:
        sizes = sorted([*sizes, paper])
    out = args.out or Path("runs") / f"curve-{cell.name}"
    bundles = load_skills(cell)
    learner = load_planner(cell, "online", bundles)
    points = []
    for seed in args.seeds:
        where = out / f"seed-{seed}"
        where.mkdir(parents=True, exist_ok=True)
        fan = benchmark.Fan(ProcessExecutor(args.jobs), where, args.resume)
        driver = load_driver(cell)
        try:
            problems = generate_problems(cell, "training", math.ceil(MARGIN * sizes[-1]), seed,
                                         driver)
        finally:
            driver.close()
        search = {"expansions": args.expansions} if args.expansions else {}
        dataset, t_d = generate(cell, bundles, problems, seed=seed, executor=fan.executor,
                                shards=where / "plans.shards", resume=args.resume, **search)
        dataset.save(where / "plans.json")
        plans = dataset.plans
        for n in sizes:
            if n > len(plans):
                print(f"seed {seed}: {len(plans)} plans from {len(problems)} problems, fewer "
                      f"than {n}: no point there", flush=True)
                continue
            gtn = learner.learn(plans[:n], {"dataset": "plans.json", "seed": seed, "plans": n})
            path = gtn.save(where / f"gtn-{n}.json")
            fan_n = benchmark.Fan(fan.executor, where / f"plans-{n}", args.resume)
            episodes = benchmark._run_validation(cell, path, bundles, args.validation, seed, fan_n)
            ok = [e.success for e in episodes]
            points.append({"seed": seed, "plans": n, "success_rate": float(np.mean(ok)),
                           "validation": len(ok), "nodes": len(gtn.nodes),
                           "edges": len(gtn.edges), "tpgmms": gtn.n_tpgmms,
                           "distinct_plans": len(gtn.plans),
                           "failures": [e.reason for e in episodes if not e.success]})
            print(f"seed {seed}, {n} plans: {100 * np.mean(ok):.0f} % of {len(ok)}, GTN "
                  f"({len(gtn.nodes)}, {len(gtn.edges)}, {gtn.n_tpgmms})", flush=True)
    curve = {"cell": cell.name, "seeds": args.seeds, "validation": args.validation,
             "sizes": sizes, "paper_size": paper, "points": points}
    (out / "curve.json").write_text(json.dumps(curve, indent=1) + "\n")
    print(table(curve))
    if summary.can_plot():
        print(f"wrote {plot(curve, out / 'curve.png')}")
    else:
        print(f"no figure: {summary.NO_PLOT}", file=sys.stderr)
    return 0


def _by_size(curve: dict, key: str) -> dict[int, list[float]]:
    out: dict[int, list[float]] = {}
    for p in curve["points"]:
        out.setdefault(p["plans"], []).append(p[key])
    return dict(sorted(out.items()))


def table(curve: dict) -> str:
    """Markdown: per plan count, success (mean, range over the seeds) and the GTN's size."""
    success = _by_size(curve, "success_rate")
    size = {k: _by_size(curve, k) for k in ("nodes", "edges", "tpgmms")}
    lines = [f"{curve['cell']}: the GTN alone on {curve['validation']} validation problems per "
             f"seed, seeds {', '.join(map(str, curve['seeds']))}", "",
             "| plans | success (mean) | min - max | GTN nodes, edges, TP-GMMs (mean) |",
             "|---|---|---|---|"]
    for n, rates in success.items():
        shape = ", ".join(f"{np.mean(size[k][n]):.0f}" for k in size)
        mark = " (the paper's size)" if n == curve["paper_size"] else ""
        lines.append(f"| {n}{mark} | {100 * np.mean(rates):.0f} % | {100 * min(rates):.0f} - "
                     f"{100 * max(rates):.0f} % | ({shape}) |")
    return "\n".join(lines)


def plot(curve: dict, path: Path) -> Path:
    """Success and the GTN's TP-GMM count against the number of plans (log axis)."""
    from matplotlib.figure import Figure
    fig = Figure(figsize=(9, 3.6), layout="constrained")
    for ax, key, label, scale in ((fig.add_subplot(1, 2, 1), "success_rate", "success (%)", 100),
                                  (fig.add_subplot(1, 2, 2), "tpgmms", "GTN TP-GMMs", 1)):
        values = _by_size(curve, key)
        n = np.array(list(values))
        mean = np.array([np.mean(v) for v in values.values()]) * scale
        low = np.array([min(v) for v in values.values()]) * scale
        high = np.array([max(v) for v in values.values()]) * scale
        ax.fill_between(n, low, high, alpha=0.25, label="range over seeds")
        ax.plot(n, mean, "o-", label="mean")
        if curve["paper_size"] in values:
            ax.axvline(curve["paper_size"], color="grey", ls=":", label="the paper's size")
        if key == "success_rate":
            ax.set_ylim(-2, 102)
        ax.set_xscale("log")
        ax.set_xlabel("training plans")
        ax.set_ylabel(label)
        ax.legend(loc="best", fontsize=8)
    fig.suptitle(f"{curve['cell']}: learning curve ({curve['validation']} validation problems "
                 f"per seed)")
    fig.savefig(path, dpi=110)
    return path


if __name__ == "__main__":
    sys.exit(main())
