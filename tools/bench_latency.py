"""Where a decision's latency goes: a benchmark run's validation problems solved again in this one
process, with the latency of every decision that started a skill and what its IK did.

    python tools/bench_latency.py RUN_DIR CELL [--validation N] [--seed S] [--replay]

``RUN_DIR`` is a ``skillcell bench`` output folder (its ``gtn.json`` and ``skills/``); the problems
are its validation problems ``0 .. N-1`` of seed ``S``, solved by the GTN alone as the benchmark
does. Prints the decision latency less the settle (median, p90, p99, max), each part's median
(:mod:`skillcell.execution.latency`), and the IK's waypoint solves: how many, their iterations,
and the share of the IK's time spent on the waypoints it refused; and how near each executed
skill's effect model put its objects to where they were observed after it (what a next decision
computed from the prediction during the motion could count on); how many references were so
guessed, and how long the guesses took against their motions. With ``--replay`` every one of
those IK calls is solved again running all its iterations (no early refusal), and the verdicts
and joints of both are compared.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from skillcell.config import load_cell
from skillcell.execution import kinematics
from skillcell.execution.latency import PARTS
from skillcell.execution.trial import SkillOutcome
from skillcell.planning import benchmark, online
from skillcell.skills.bundle import load_bundle


class Recorded:
    """Every call of :meth:`ArmKinematics.ik`: its arguments, whether it was refused, and its
    wall time (s)."""

    def __init__(self) -> None:
        self.calls: list[tuple[np.ndarray, np.ndarray, dict]] = []
        self.refused: list[bool] = []
        self.seconds: list[float] = []


@contextmanager
def recording() -> Iterator[tuple[Recorded, list[SkillOutcome]]]:
    """Within the block, every IK call in this process and the outcome of every skill the
    online loop runs; both put back as they were after it."""
    recorded, outcomes = Recorded(), []
    solve, run = kinematics.ArmKinematics.ik, online.run_learned

    def ik(arm, pose, start, *args, **kwargs):
        t0 = time.perf_counter()
        recorded.calls.append((np.array(pose), np.array(start), dict(kwargs)))
        try:
            result = solve(arm, pose, start, *args, **kwargs)
        except kinematics.Unreachable:
            recorded.refused.append(True)
            raise
        else:
            recorded.refused.append(False)
            return result
        finally:
            recorded.seconds.append(time.perf_counter() - t0)

    def run_learned(*args, **kwargs) -> SkillOutcome:
        outcomes.append(run(*args, **kwargs))
        return outcomes[-1]

    kinematics.ArmKinematics.ik, online.run_learned = ik, run_learned
    try:
        yield recorded, outcomes
    finally:
        kinematics.ArmKinematics.ik, online.run_learned = solve, run


def prediction_errors(cell, outcomes: list[SkillOutcome]) -> np.ndarray:
    """Per skill executed (not refused as unreachable), the largest error (cm, degrees) of its
    effect model's prediction over the objects it involves (0, 0 for a skill without any)."""
    out = []
    for o in outcomes:
        if o.unreachable is None:
            errors = o.effect_errors(cell.skill(o.skill).objects).values()
            out.append([max((e[k] for e in errors), default=0.0) for k in (0, 1)])
    return np.array(out).reshape(-1, 2)


def replay(arm: kinematics.ArmKinematics, recorded: Recorded) -> tuple[int, float]:
    """Each recorded call solved with the early refusal and without: the calls whose verdicts
    differ, and the largest joint difference (rad) where both solved."""
    hopeless = kinematics._hopeless
    outcomes = []
    for give_up in (True, False):
        kinematics._hopeless = hopeless if give_up else (lambda misses, max_iter: False)
        solved = []
        for pose, start, kwargs in recorded.calls:
            try:
                solved.append(arm.ik(pose, start, **kwargs).joints)
            except kinematics.Unreachable:
                solved.append(None)
        outcomes.append(solved)
    kinematics._hopeless = hopeless
    differ = sum((a is None) != (b is None) for a, b in zip(*outcomes, strict=True))
    gap = max((float(np.abs(a - b).max()) for a, b in zip(*outcomes, strict=True)
               if a is not None and b is not None), default=0.0)
    return differ, gap


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path, help="a skillcell bench output folder")
    ap.add_argument("cell", type=Path, help="its cell config")
    ap.add_argument("--validation", type=int, default=10, help="validation problems (default 10)")
    ap.add_argument("--seed", type=int, default=0, help="the run's seed (default 0)")
    ap.add_argument("--replay", action="store_true",
                    help="solve every IK call again without the early refusal and compare")
    args = ap.parse_args(argv)
    cell = load_cell(args.cell)
    bundles = {p.name: load_bundle(p) for p in sorted((args.run / "skills").iterdir())
               if p.is_dir()}
    benchmark._init_validation(str(cell.path), str(args.run / "gtn.json"), bundles, None,
                               args.seed, cell.driver.perception)
    laps, guessed, guesses, solved, ran = [], [], [], 0, 0
    with recording() as (recorded, outcomes):
        for k in range(args.validation):
            episode = benchmark._validate((k, args.seed))
            solved += episode.success
            started = [d for d in episode.decisions if "latency_ms" in d]
            laps += [d["latency_ms"] for d in started]
            guessed += [bool(d.get("speculated")) for d in started]
            moved = [o for o in outcomes[ran:] if o.unreachable is None]
            guesses += [(d["guess_ms"], o.motion_s) for d, o in zip(started, moved, strict=True)
                        if "guess_ms" in d]
            ran = len(outcomes)
    if not laps:
        print("no decision started a skill")
        return 1
    deciding = np.array([lap["total"] - lap["settle"] for lap in laps])
    print(f"{cell.name}, validation problems 0-{args.validation - 1} of seed {args.seed}: "
          f"{solved} solved, {len(laps)} decisions started a skill")
    print(f"latency less the settle: median {np.median(deciding):.1f} ms, p90 "
          f"{np.percentile(deciding, 90):.1f}, p99 {np.percentile(deciding, 99):.1f}, max "
          f"{deciding.max():.1f}")
    hit = np.array(guessed, bool)
    if hit.any():
        print(f"references guessed during the motion before: {hit.sum()} of {len(hit)}, their "
              f"latency median {np.median(deciding[hit]):.1f} ms, the others' "
              f"{np.median(deciding[~hit]):.1f} ms")
    if guesses:
        ms, motion = np.array(guesses).T
        print(f"guesses (worked out as a motion starts, outside the latency): median "
              f"{np.median(ms):.1f} ms, max {ms.max():.1f}; {np.sum(ms > 1e3 * motion)} of "
              f"{len(ms)} longer than their motion (median {np.median(motion):.2f} s)")
    print("parts (median ms): " + ", ".join(
        f"{part} {np.median([lap[part] for lap in laps]):.1f}" for part in (*PARTS, "checks")))
    seconds, refused = np.array(recorded.seconds), np.array(recorded.refused, bool)
    print(f"IK: {len(seconds)} waypoint solves in {seconds.sum():.2f} s "
          f"({1e6 * seconds.mean():.0f} us each); {refused.sum()} refused, "
          f"{100 * seconds[refused].sum() / seconds.sum():.0f} % of the IK's time")
    errors = prediction_errors(cell, outcomes)
    within = [np.mean((errors[:, 0] <= cm) & (errors[:, 1] <= 2.0)) for cm in (0.2, 0.5, 1.0)]
    near = ", ".join(f"{share:.0%} within {cm:g} cm"
                     for share, cm in zip(within, (0.2, 0.5, 1.0), strict=True))
    print(f"effect predicted against observed after {len(errors)} skills (their objects, and "
          f"2 degrees): {near}; worst {errors[:, 0].max():.1f} cm, {errors[:, 1].max():.1f} deg")
    if args.replay:
        differ, gap = replay(benchmark._WORKER["motion"].kinematics, recorded)
        print(f"replayed without the early refusal: {differ} verdicts differ, joints within "
              f"{gap:.1e} rad where both solved")
    return 0


if __name__ == "__main__":
    sys.exit(main())
