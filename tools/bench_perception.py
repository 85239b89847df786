"""Success against perception noise: one learned GTN validated at several noise levels.

    python tools/bench_perception.py RUN_DIR TASK [--levels 0,1,3,5] [--extra 3,2,30]
        [--validation 30] [--seed S] [--jobs 2]

``RUN_DIR`` is a ``skillcell bench`` output folder (its ``gtn.json`` and ``skills/``); if it has
no GTN, ``skillcell bench TASK --planners gtn --seed S --out RUN_DIR`` learns one first. The same
validation problems ``0 .. N-1`` of seed ``S`` (default: the run's) are then solved on the emulated
cell with its object poses observed through each perception: every level ``L`` of ``--levels``
is ``L`` mm and ``L`` degrees of noise (std per world axis, :mod:`skillcell.execution.perception`),
each ``--extra MM,DEG,MS`` a row with latency too. Success is judged on the true state; the GTN's
own verdict on what it observed is shown beside it. Prints a table (also as Markdown) with the
failures by kind; writes ``RUN_DIR/perception.json``, ``RUN_DIR/perception.png`` and the episodes
of each row (``RUN_DIR/perception-<row>-episodes.json``, for ``skillcell explain``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections import Counter
from pathlib import Path
from typing import Any

from skillcell import cli
from skillcell.config import Perception, load_cell, with_perception
from skillcell.planning import benchmark
from skillcell.planning.executors import ProcessExecutor
from skillcell.planning.online import Episode
from skillcell.planning.summary import NO_PLOT, can_plot
from skillcell.shipped import cell_path
from skillcell.skills.bundle import load_bundle

KINDS = (   # failure reason -> its kind, by how the reason starts
    (benchmark.NOT_IN_TRUTH, "seen solved, not true"),
    ("unrecoverable", "unrecoverable"),
    ("no end after", "step limit"),
)


def kind(reason: str | None) -> str:
    """The kind of a failure's reason (:data:`KINDS`; else its text up to a colon)."""
    text = reason or "none given"
    return next((k for start, k in KINDS if text.startswith(start)), text.split(":")[0])


def row(name: str, perception: Perception, episodes: list[Episode]) -> dict[str, Any]:
    """One setting's figures: true and observed successes of the GTN alone, failures by kind."""
    observed = [e.success if e.observed_success is None else e.observed_success
                for e in episodes]
    return {"row": name, "perception": perception.to_dict(), "problems": len(episodes),
            "success": sum(e.success for e in episodes), "observed_success": sum(observed),
            "failures": dict(Counter(kind(e.reason) for e in episodes if not e.success))}


def settings(levels: list[float], extra: list[list[float]]) -> list[tuple[str, dict[str, float]]]:
    """(row name, driver/perception section in m, rad, s) per level, then per extra row."""
    out = [(f"{v:g}mm-{v:g}deg", {"position_noise": v / 1e3, "angle_noise": math.radians(v)})
           for v in levels]
    out += [(f"{mm:g}mm-{deg:g}deg-{ms:g}ms", {"position_noise": mm / 1e3,
                                               "angle_noise": math.radians(deg),
                                               "latency": ms / 1e3}) for mm, deg, ms in extra]
    return out


def table(rows: list[dict[str, Any]], markdown: bool = False) -> str:
    """The rows as a text table or, with ``markdown``, a Markdown one."""
    head = ("noise (mm, deg)", "latency (ms)", "success", "seen solved by the GTN",
            "failures by kind")
    body = []
    for r in rows:
        p = Perception(**r["perception"])
        n = r["problems"]
        body.append((f"{1e3 * p.position_noise:g}, {math.degrees(p.angle_noise):.3g}",
                     f"{1e3 * p.latency:g}", f"{r['success']} of {n}",
                     f"{r['observed_success']} of {n}",
                     ", ".join(f"{k} {c}" for k, c in sorted(r["failures"].items())) or "none"))
    if markdown:
        lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        return "\n".join(lines + ["| " + " | ".join(b) + " |" for b in body])
    widths = [max(len(x[i]) for x in (head, *body)) for i in range(len(head))]
    return "\n".join("  ".join(f"{x:{w}}" for x, w in zip(line, widths, strict=True))
                     for line in (head, *body))


def plot(rows: list[dict[str, Any]], path: Path, title: str) -> None:
    """Success (true) and the GTN's observed success (%) against the noise level; latency rows
    as their own markers."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.0, 3.8), layout="constrained")
    ax = fig.add_subplot()
    plain = [r for r in rows if r["perception"]["latency"] == 0]
    late = [r for r in rows if r["perception"]["latency"] > 0]

    def xs(rs):
        return [1e3 * r["perception"]["position_noise"] for r in rs]

    def pct(rs, key):
        return [100 * r[key] / r["problems"] for r in rs]

    ax.plot(xs(plain), pct(plain, "observed_success"), "s--", color="tab:gray", ms=8,
            label="seen solved by the GTN")
    ax.plot(xs(plain), pct(plain, "success"), "o-", color="tab:blue", label="success (true state)")
    for r in late:
        ax.plot(xs([r]), pct([r], "success"), "D", color="tab:red",
                label=f"success at {Perception(**r['perception']).describe()}")
    ax.set(xlabel="perception noise: mm and degrees (std per world axis)",
           ylabel=f"% of {rows[0]['problems']} validation problems", ylim=(-3, 103), title=title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower left")
    fig.savefig(path, dpi=120)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path, help="a skillcell bench output folder (made if missing)")
    ap.add_argument("task", help="task1, task2, task3, assembly, or a cell config file")
    ap.add_argument("--levels", default="0,1,3,5",
                    help="noise levels, each L mm and L degrees (default 0,1,3,5)")
    ap.add_argument("--extra", action="append", metavar="MM,DEG,MS",
                    help="a row with latency too (default 3,2,30; repeatable)")
    ap.add_argument("--validation", type=int, default=30, help="validation problems (default 30)")
    ap.add_argument("--seed", type=int, help="the problems' seed (default: the run's, else 4)")
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args(argv)
    path = cell_path(args.task)
    cell = load_cell(path)
    report = args.run / "report.json"
    seed = args.seed if args.seed is not None else (
        json.loads(report.read_text())["seed"] if report.is_file() else 4)
    if not (args.run / "gtn.json").is_file():
        code = cli.main(["bench", str(path), "--planners", "gtn", "--seed", str(seed),
                         "--validation", "0", "--out", str(args.run), "--quiet"])
        if code:
            return code
    bundles = {p.name: load_bundle(p) for p in sorted((args.run / "skills").iterdir())
               if p.is_dir()}
    levels = [float(v) for v in args.levels.split(",")]
    extra = [[float(v) for v in e.split(",")] for e in (args.extra or ["3,2,30"])]
    fan = benchmark.Fan(ProcessExecutor(args.jobs), None)
    rows = []
    for name, raw in settings(levels, extra):
        seen = with_perception(cell, raw, "--levels/--extra")
        print(f"{name}: {seen.driver.perception.describe()}", flush=True)
        episodes = benchmark._run_validation(seen, args.run / "gtn.json", bundles,
                                             args.validation, seed, fan)
        (args.run / f"perception-{name}-episodes.json").write_text(
            json.dumps([e.to_dict() for e in episodes], allow_nan=False) + "\n")
        rows.append(row(name, seen.driver.perception, episodes))
        print(table(rows[-1:]), flush=True)
    (args.run / "perception.json").write_text(json.dumps(
        {"cell": cell.name, "seed": seed, "gtn": str(args.run / "gtn.json"), "rows": rows},
        indent=1) + "\n")
    print(f"\n{cell.name}, seed {seed}, the GTN of {args.run}:\n{table(rows)}\n")
    print(table(rows, markdown=True))
    if can_plot():
        plot(rows, args.run / "perception.png", f"{cell.name}, seed {seed}")
        print(f"wrote {args.run / 'perception.png'}, {args.run / 'perception.json'}")
    else:
        print(f"no PNG: {NO_PLOT}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
