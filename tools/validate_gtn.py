"""Solve a benchmark run's validation problems again with the GTN it learned, without training.

    python tools/validate_gtn.py RUN_DIR CELL [--validation N] [--seed S] [--completion S]
                                 [--gtn FILE]

``RUN_DIR`` is a ``skillcell bench`` output folder (its ``gtn.json``, or another GTN file in it
such as ``gtn-trained.json``, and ``skills/``); the problems
are the run's validation problems ``0 .. N-1`` of seed ``S`` (the benchmark's own draw), each
solved on the emulated arm as the benchmark does (with ``--completion``, the search takes over
where the GTN stops). Prints the GTN's own success, the success with the search, and one line per
problem; writes ``RUN_DIR/revalidated-episodes.json`` for ``skillcell explain``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from skillcell.config import load_cell
from skillcell.planning import benchmark
from skillcell.planning.executors import ProcessExecutor
from skillcell.skills.bundle import load_bundle


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path, help="a skillcell bench output folder")
    ap.add_argument("cell", type=Path, help="its cell config")
    ap.add_argument("--validation", type=int, default=20, help="validation problems (default 20)")
    ap.add_argument("--seed", type=int, default=0, help="the run's seed (default 0)")
    ap.add_argument("--completion", type=float, metavar="S",
                    help="s of search where the GTN stops (default: the GTN alone)")
    ap.add_argument("--gtn", default="gtn.json", help="the GTN file in RUN_DIR (default gtn.json)")
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args(argv)
    cell = load_cell(args.cell)
    bundles = {p.name: load_bundle(p) for p in sorted((args.run / "skills").iterdir())
               if p.is_dir()}
    fan = benchmark.Fan(ProcessExecutor(args.jobs), None)
    episodes = benchmark._run_validation(cell, args.run / args.gtn, bundles, args.validation,
                                         args.seed, fan, args.completion)
    alone = sum(e.success and e.completion is None for e in episodes)
    print(f"the GTN alone: {alone} of {len(episodes)}; with the search completing it: "
          f"{sum(e.success for e in episodes)} of {len(episodes)}")
    for e in episodes:
        how = "the search completing" if e.completion else "the GTN"
        print(f"  problem {e.problem.index}: {'reached' if e.success else 'FAILED'} by {how}, "
              f"{len(e.skills)} skills{'' if e.success else ': ' + str(e.reason)}")
    out = args.run / "revalidated-episodes.json"
    out.write_text(json.dumps([e.to_dict() for e in episodes], allow_nan=False) + "\n")
    print(f"episodes in {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
