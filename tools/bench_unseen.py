"""Workstations the repository does not ship, each demonstrated, learned and benched from scratch.

    python tools/bench_unseen.py [--variants shifted-heavy,wide-long-foot,narrow-light]
                                 [--train 100] [--validation 60] [--seed 4] [--out runs/unseen]

Each variant is the Task-1 cell changed as a new workstation would be: the platform moved or of
another size (its regions and edge with it), the letter heavier or lighter, or of another shape
(its grasps and the edge's standing places with it). For each, the config is written to
``OUT/<variant>/cell.yaml`` and checked, every skill is demonstrated by the scripted
teleoperator (``tools/demonstrate.py``; kept and not redone if the recording is there), and
``skillcell bench`` learns the bundles from that recording, solves the training problems, learns
the GTN and solves the validation problems online. Prints one row per variant (plans found,
GTN size, success, failures by kind: runs to the step limit are loops) and writes
``OUT/unseen.json``.
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
import time
from collections.abc import Callable
from pathlib import Path

import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))

import demonstrate  # noqa: E402

from skillcell import cli  # noqa: E402
from skillcell.config import load_cell  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
LOOP = "no end after"   # the online loop's step-limit reason: it went round


def _shift(raw: dict, dx: float, dy: float) -> None:
    """The platform and every region on it moved by ``dx``, ``dy`` (m)."""
    platform = next(f for f in raw["fixtures"] if f["name"] == "platform")
    platform["pose"][0] += dx
    platform["pose"][1] += dy
    for region in raw["regions"].values():
        region["x"] = [round(v + dx, 4) for v in region["x"]]
        region["y"] = [round(v + dy, 4) for v in region["y"]]


def shifted_heavy(raw: dict) -> None:
    """Platform 4 cm farther and 3 cm to the right (its edge at y = -0.23), letter 120 g."""
    _shift(raw, 0.04, -0.03)
    raw["objects"][0]["mass"] = 0.12


def wide_long_foot(raw: dict) -> None:
    """Platform 6 cm wider (its edge at y = -0.23), the letter's stem 1 cm taller and its foot
    0.6 cm longer (every grasp and the edge's standing places moved)."""
    platform = next(f for f in raw["fixtures"] if f["name"] == "platform")
    platform["parts"] = [{"box": [0.36, 0.56, 0.05]}]
    letter = raw["objects"][0]
    letter["parts"] = [{"box": [0.02, 0.025, 0.09], "at": [-0.023, 0, 0]},
                       {"box": [0.046, 0.025, 0.02], "at": [0.010, 0, -0.035]}]
    letter["grasps"] = {"top": [-0.023, 0, 0.03, 0, 1, 0, 0],
                        "side": [0.023, 0, -0.035, 0, -0.7071068, 0, 0.7071068],
                        "flat": [-0.023, 0, 0.025, 0.5, 0.5, -0.5, 0.5]}
    regions = raw["regions"]
    regions["workspace"]["y"] = [-0.215, 0.24]
    regions["edge"]["y"] = [-0.215, -0.209]
    regions["edge_lying"]["y"] = [-0.187, -0.181]


def narrow_light(raw: dict) -> None:
    """Platform 6 cm shorter and narrower (its edge at y = -0.17, regions 3 cm in from every
    side), letter 50 g."""
    platform = next(f for f in raw["fixtures"] if f["name"] == "platform")
    platform["parts"] = [{"box": [0.30, 0.44, 0.05]}]
    for name, region in raw["regions"].items():
        region["x"] = [round(max(region["x"][0], 0.39), 4), round(min(region["x"][1], 0.57), 4)]
        low = region["y"][0] + 0.03
        high = (min(region["y"][1], 0.21) if name in ("platform", "workspace")
                else region["y"][1] + 0.03)
        region["y"] = [round(low, 4), round(high, 4)]
    raw["objects"][0]["mass"] = 0.05


VARIANTS: dict[str, Callable[[dict], None]] = {
    "shifted-heavy": shifted_heavy, "wide-long-foot": wide_long_foot, "narrow-light": narrow_light}


def write_config(variant: str, path: Path) -> Path:
    """The Task-1 config changed by ``variant``, named ``unseen-<variant>``, written to ``path``
    (its first line naming the schema, as the shipped configs do) and checked by loading it."""
    raw = yaml.safe_load((ROOT / "cells" / "scrabble-task1.yaml").read_text())
    raw = copy.deepcopy(raw)
    VARIANTS[variant](raw)
    raw["name"] = f"unseen-{variant}"
    raw["description"] = f"Task-1 as an unseen workstation: {VARIANTS[variant].__doc__.strip()}"
    schema = (ROOT / "schemas" / "cell.schema.json").resolve()
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(f"# yaml-language-server: $schema={schema}\n"
                    + yaml.safe_dump(raw, sort_keys=False, default_flow_style=None, width=99))
    load_cell(path)
    return path


def _variants(text: str) -> list[str]:
    names = [v for v in text.split(",") if v]
    unknown = [v for v in names if v not in VARIANTS]
    if unknown or not names:
        raise argparse.ArgumentTypeError(f"variants are {', '.join(VARIANTS)}; got {text!r}")
    return names


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variants", type=_variants, default=list(VARIANTS),
                    help=f"comma separated (default all: {','.join(VARIANTS)})")
    ap.add_argument("--train", type=int, default=100, help="training problems (default 100)")
    ap.add_argument("--validation", type=int, default=60, help="validation problems (default 60)")
    ap.add_argument("--seed", type=int, default=4, help="the benches' seed (default 4)")
    ap.add_argument("--demo-count", type=int, metavar="N",
                    help="demonstrations per skill (default each skill's count in the config)")
    ap.add_argument("--out", type=Path, default=Path("runs") / "unseen")
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args(argv)
    rows = []
    for variant in args.variants:
        where = args.out / variant
        config = write_config(variant, where / "cell.yaml")
        recording = where / "demos.mcap"
        t0 = time.perf_counter()
        if not recording.is_file():
            count = ["--count", str(args.demo_count)] if args.demo_count else []
            if demonstrate.main([str(config), "--out", str(recording), "--jobs", str(args.jobs),
                                 *count]) != 0:
                raise SystemExit(f"{variant}: the demonstrations failed")
        t_demo = time.perf_counter() - t0
        status = cli.main(["bench", str(config), "--recording", str(recording), "--train",
                           str(args.train), "--validation", str(args.validation), "--seed",
                           str(args.seed), "--planners", "gtn", "--jobs", str(args.jobs),
                           "--out", str(where / "bench"), "--quiet"])
        report = json.loads((where / "bench" / "report.json").read_text())
        failures = [f["reason"] for f in report["failures"]]
        rows.append({"variant": variant, "bench_status": status, "t_demonstrate_s": t_demo,
                     "plans": len(report["t_D_s"]["each"]),
                     "train": report["train"], "validation": report["validation"],
                     "gtn": [report["gtn"][k] for k in ("nodes", "edges", "tpgmms")],
                     "success_rate": report["success_rate"], "failures": failures,
                     "loops": sum(LOOP in f for f in failures)})
        print(row_text(rows[-1]), flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "unseen.json").write_text(json.dumps({"seed": args.seed, "rows": rows},
                                                     indent=1) + "\n")
    print(table(rows))
    return 0 if all(r["bench_status"] == 0 for r in rows) else 1


def row_text(row: dict) -> str:
    return (f"{row['variant']}: {row['plans']} of {row['train']} training plans, GTN "
            f"{tuple(row['gtn'])}, {100 * row['success_rate']:.0f} % of {row['validation']} "
            f"({row['loops']} loops)")


def table(rows: list[dict]) -> str:
    """Markdown: one row per variant."""
    lines = ["| workstation | training plans | GTN (nodes, edges, TP-GMMs) | success | loops |",
             "|---|---|---|---|---|"]
    lines += [f"| {r['variant']} | {r['plans']} of {r['train']} | ({', '.join(map(str, r['gtn']))}) "
              f"| {100 * r['success_rate']:.1f} % of {r['validation']} | {r['loops']} |"
              for r in rows]
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
