"""Record demonstrations of every skill of a cell with the scripted teleoperator.

    python tools/demonstrate.py cells/scrabble-task1.yaml            # -> cells/demos/scrabble-task1.mcap
    python tools/demonstrate.py CELL --skills Pi_St Tr_St --count 3 --out /tmp/few.mcap
    python tools/demonstrate.py CELL --skills Reset --reuse cells/demos/CELL.mcap   # only Reset anew

Each skill is demonstrated until ``count`` demonstrations succeed physically (its ``demo.count``
in the config by default), from random starts drawn under ``--seed``; failed ones are discarded
and counted in the recording's metadata. Skills run in parallel over ``--jobs`` processes; the
file is the same whatever the number of jobs. With ``--reuse FILE``, the skills not named by
``--skills`` keep their demonstrations (and discard counts) from ``FILE``: since every skill's
demonstrations come from their own seeds, the file is the one a full run would write as long as
their scripts are unchanged; a skill whose setups perform a re-demonstrated skill first is
demonstrated anew too (its starts come from that skill's script).
"""

from __future__ import annotations

import argparse
import hashlib
import sys
import time
import zlib
from collections import Counter
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from teleop import DemonstrationFailed, Teleoperator  # noqa: E402

from skillcell.config import load_cell  # noqa: E402
from skillcell.demonstrations import (  # noqa: E402
    Demonstration,
    DemonstrationWriter,
    read_demonstrations,
    read_meta,
)
from skillcell.errors import SkillcellError  # noqa: E402
from skillcell.execution.motion import MotionPath  # noqa: E402

DEFAULT_COUNT = 12
ATTEMPTS_PER_DEMO = 3     # give up on a skill after this many attempts per wanted demonstration


def attempt_seed(seed: int, skill: str, attempt: int) -> int:
    """The seed of one attempt: independent of which process runs it and in which order."""
    return int(np.random.SeedSequence([seed, zlib.crc32(skill.encode()), attempt]).generate_state(1)[0])


def record_skill(cell_path: str, skill: str, count: int | None,
                 seed: int) -> tuple[str, list[Demonstration], Counter, float]:
    """Demonstrate ``skill`` until ``count`` succeed: (skill, demonstrations, discarded reasons, s)."""
    from skillcell.plugins import load_driver

    t0 = time.perf_counter()
    cell = load_cell(cell_path)
    wanted = count or cell.skill(skill).demo.get("count", DEFAULT_COUNT)
    driver = load_driver(cell)
    demos: list[Demonstration] = []
    discarded: Counter = Counter()
    try:
        operator = Teleoperator(cell, driver, MotionPath(cell.robot, driver))
        for attempt in range(wanted * ATTEMPTS_PER_DEMO):
            if len(demos) == wanted:
                break
            try:
                demos.append(operator.demonstrate(skill, attempt_seed(seed, skill, attempt), len(demos)))
            except DemonstrationFailed as e:
                discarded[e.reason] += 1
            except SkillcellError as e:   # the script cannot run in this cell: no use trying again
                discarded[f"script error: {e}"] += 1
                break
    finally:
        driver.close()
    return skill, demos, discarded, time.perf_counter() - t0


def with_dependents(cell, skills: list[str]) -> list[str]:
    """``skills`` and every skill whose demonstration setups perform one of them first (and so
    on): their recorded starts came from the old scripts, so they are demonstrated anew too."""
    anew = set(skills)
    while True:
        more = {name for name, s in cell.skills.items() if name not in anew and s.demo is not None
                and any(set(setup.after) & anew for setup in s.setups)}
        if not more:
            return [name for name in cell.skills if name in anew]
        anew |= more


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("cell", type=Path, help="cell config (YAML)")
    parser.add_argument("--skills", nargs="+",
                        help="skills to demonstrate (default: all with a demo script)")
    parser.add_argument("--count", type=int,
                        help="successful demonstrations per skill (default: the config's)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--jobs", type=int, default=2, help="processes (default 2)")
    parser.add_argument("--out", type=Path, help="recording to write (default cells/demos/<cell>.mcap)")
    parser.add_argument("--reuse", type=Path,
                        help="a recording of this cell to take the skills not in --skills from")
    args = parser.parse_args(argv)
    try:
        cell = load_cell(args.cell)
        skills = args.skills or [s.name for s in cell.skills.values() if s.demo is not None]
        for name in skills:
            if cell.skill(name).demo is None:
                raise SkillcellError(f"skill {name} has no demo script", path=args.cell)
        reused = {}
        if args.reuse is not None:
            if not args.skills:
                raise SkillcellError("--reuse needs --skills: the skills to demonstrate anew")
            skills = with_dependents(cell, skills)
            discarded = read_meta(args.reuse)["discarded"]
            for name in cell.skills:
                if name not in skills and cell.skill(name).demo is not None:
                    demos = read_demonstrations(args.reuse, skill=name)
                    reused[name] = (demos, Counter(discarded.get(name, {})))
    except SkillcellError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.count is not None and args.count < 1:
        parser.error("--count must be at least 1")
    out = args.out or Path(__file__).resolve().parents[1] / "cells" / "demos" / f"{cell.name}.mcap"
    out.parent.mkdir(parents=True, exist_ok=True)
    print(f"demonstrating {len(skills)} skills of {cell.name} (seed {args.seed}, {args.jobs} jobs) -> {out}")
    t0 = time.perf_counter()
    results = {}
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        futures = [pool.submit(record_skill, str(args.cell), s, args.count, args.seed) for s in skills]
        for done, (name, future) in enumerate(zip(skills, futures, strict=True), 1):   # in order
            try:
                skill, demos, discarded, seconds = future.result()
            except Exception as e:   # a bug in one skill's run: report it, keep the others
                skill, demos, discarded, seconds = name, [], Counter({f"crashed: {e!r}": 1}), 0.0
            results[skill] = (demos, discarded)
            tried = len(demos) + sum(discarded.values())
            why = ", ".join(f"{n} {r}" for r, n in discarded.most_common()) or "none discarded"
            print(f"  [{done}/{len(skills)}] {skill:12s} {len(demos):3d}/{tried:<3d} succeeded "
                  f"({100 * len(demos) / max(tried, 1):5.1f} %), {seconds:6.1f} s; {why}", flush=True)
    results |= reused
    skills = [s for s in cell.skills if s in results]   # config order, as a full run writes
    meta = {"seed": args.seed, "tool": "tools/demonstrate.py", "rate_hz": 10,
            "config_sha256": hashlib.sha256(args.cell.read_bytes()).hexdigest()}
    with DemonstrationWriter(out, cell=cell.name, meta=meta) as writer:
        index = 0
        for skill in skills:
            demos, discarded = results[skill]
            for demo in demos:
                writer.write(replace(demo, index=index))
                index += 1
            for reason, n in discarded.items():
                for _ in range(n):
                    writer.discard(skill, reason)
    total = sum(len(d) for d, _ in results.values())
    short = [s for s in skills
             if len(results[s][0]) < (args.count or cell.skill(s).demo.get("count", DEFAULT_COUNT))]
    print(f"{total} demonstrations in {time.perf_counter() - t0:.1f} s, "
          f"{out.stat().st_size / 1e6:.2f} MB" + (f"; too few for {', '.join(short)}" if short else ""))
    return 1 if short else 0


if __name__ == "__main__":
    sys.exit(main())
