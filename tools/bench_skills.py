"""Benchmark of learned skills (issue 4's figures): for every skill of the given cells, learn its
bundle from the cell's recording and run the learned skill on new random starts in the physics.

For each skill: the learning time of the bundle (trajectory TP-HSMM, precondition and effect
TP-GMMs); over ``--trials`` new starts (prepared by the teleoperator as for a demonstration, with
seeds the recordings never used), the success rate of the *learned* skill, judged physically as a
demonstration is, and the effect-prediction error (predicted vs observed final pose of each object
involved, cm and degrees). Skills run in parallel over ``--jobs`` processes.

    python tools/bench_skills.py [--cells cells/scrabble-task1.yaml ...] [--trials 50] [--json FILE]
    python tools/bench_skills.py --cells CELL --recording FILE   # another recording of one cell
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from demonstrate import attempt_seed  # noqa: E402
from teleop import DemonstrationFailed, Teleoperator  # noqa: E402

from skillcell.config import load_cell  # noqa: E402
from skillcell.demonstrations import read_demonstrations, read_meta  # noqa: E402
from skillcell.execution.kinematics import Unreachable  # noqa: E402
from skillcell.execution.motion import MotionPath  # noqa: E402
from skillcell.execution.runner import run_skill  # noqa: E402
from skillcell.models.frames import pose_error  # noqa: E402
from skillcell.skills.bundle import learn_skill  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
CELLS = [ROOT / "cells" / f"{c}.yaml"
         for c in ("scrabble-task1", "scrabble-task2", "scrabble-task3", "assembly")]
NEW_SEED = 1_000_003   # the recordings use seed 0
NOT_THE_SKILL = ("setup", "unstable start")   # discarded demonstrations that never tried the skill
_RIGS: dict[str, tuple] = {}


def effect_errors(predicted: np.ndarray, final: dict[str, np.ndarray],
                  objects: tuple[str, ...]) -> list[tuple[float, float]]:
    """(cm, degrees) between the predicted (a condition-model state) and observed pose of each object."""
    return [pose_error(predicted[8 + 7 * i:15 + 7 * i], final[name]) for i, name in enumerate(objects)]


def _rig(cell_path: str):
    """The cell, driver, motion path and teleoperator of this process (made once per cell)."""
    if cell_path not in _RIGS:
        from skillcell.plugins import load_driver
        cell = load_cell(cell_path)
        driver = load_driver(cell)
        motion = MotionPath(cell.robot, driver)
        _RIGS[cell_path] = (cell, driver, motion, Teleoperator(cell, driver, motion))
    return _RIGS[cell_path]


def bench_skill(cell_path: str, recording: str, name: str, trials: int, verbose: bool) -> dict:
    """Learn one skill's bundle and run it on ``trials`` new starts; its row of the table."""
    cell, driver, motion, operator = _rig(cell_path)
    demos = read_demonstrations(recording, skill=name)
    bundle = learn_skill(demos, ee_symmetry=cell.robot.ee_symmetry, seed=0,
                         precondition_components=cell.skill(name).precondition_components)
    discarded = read_meta(recording)["discarded"].get(name, {})
    failed = sum(n for reason, n in discarded.items() if not reason.startswith(NOT_THE_SKILL))
    ok, failures, errors, tried, log = 0, {}, [], 0, []
    t0 = time.perf_counter()
    for k in range(trials * 3):
        if tried == trials:
            break
        try:
            trial = operator.setup(name, attempt_seed(NEW_SEED, name, k))
        except DemonstrationFailed:
            continue   # the start could not be prepared: not the learned skill's doing
        tried += 1
        try:
            run_skill(bundle.trajectory, motion, trial.frames)
            operator.judge(trial)
            ok += 1
        except (DemonstrationFailed, Unreachable) as e:
            reason = e.reason if isinstance(e, DemonstrationFailed) else "unreachable"
            failures[reason] = failures.get(reason, 0) + 1
            if verbose:
                log.append(f"  {name} trial {k}: {e}")
        errors += effect_errors(bundle.effect.predict(trial.frames), driver.state().objects, bundle.objects)
    cm = np.array([e[0] for e in errors]) if errors else np.zeros(1)
    deg = np.array([e[1] for e in errors]) if errors else np.zeros(1)
    learning = bundle.provenance["learning_s"]
    return {"cell": cell.name, "skill": name, "demonstrations": len(demos),
            "learn_trajectory_ms": 1e3 * learning["trajectory"],
            "learn_conditions_ms": 1e3 * (learning["precondition"] + learning["effect"]),
            "trials": tried, "success_rate": ok / max(tried, 1), "failures": failures,
            "demonstrator_success_rate": len(demos) / (len(demos) + failed),
            "effect_cm_median": float(np.median(cm)), "effect_cm_p95": float(np.percentile(cm, 95)),
            "effect_cm_max": float(cm.max()), "effect_deg_median": float(np.median(deg)),
            "effect_deg_p95": float(np.percentile(deg, 95)), "effect_deg_max": float(deg.max()),
            "wall_s": time.perf_counter() - t0, "log": log}


def _row(r: dict) -> str:
    return (f"{r['cell']:15s} {r['skill']:12s} {r['demonstrations']:5d} {r['learn_trajectory_ms']:6.1f}ms "
            f"{r['learn_conditions_ms']:6.1f}ms {100 * r['success_rate']:6.1f}% ({r['trials']:2d}) "
            f"{100 * r['demonstrator_success_rate']:5.1f}% "
            f"{r['effect_cm_median']:4.2f}/{r['effect_cm_p95']:5.2f} {r['effect_deg_median']:4.1f}/"
            f"{r['effect_deg_p95']:5.1f}  {r['failures'] or ''}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cells", type=Path, nargs="+", default=CELLS, help="default: the four shipped cells")
    ap.add_argument("--trials", type=int, default=50)
    ap.add_argument("--skills", nargs="+", help="only these skills (default: all of each cell)")
    ap.add_argument("--jobs", type=int, default=2, help="processes")
    ap.add_argument("--json", type=Path)
    ap.add_argument("--recording", type=Path,
                    help="learn from this recording (one cell; default: cells/demos/CELL.mcap)")
    ap.add_argument("--verbose", action="store_true", help="print every failed trial with its detail")
    args = ap.parse_args(argv)
    if args.trials < 1 or args.jobs < 1:
        ap.error("--trials and --jobs must be at least 1")
    if args.recording and len(args.cells) != 1:
        ap.error("--recording needs one cell (--cells CELL)")
    work = []
    for path in args.cells:
        cell = load_cell(path)
        recording = args.recording or ROOT / "cells" / "demos" / f"{cell.name}.mcap"
        recorded = ({d.skill for d in read_demonstrations(recording)} if args.recording
                    else set(cell.skills))
        work += [(str(path), str(recording), s, args.trials, args.verbose)
                 for s in cell.skills if (not args.skills or s in args.skills) and s in recorded]
    print(f"learned skills on {args.trials} new starts each ({len(work)} skills, {args.jobs} processes)")
    print(f"{'cell':15s} {'skill':12s} {'demos':>5s} {'learn θ':>8s} {'learn γ':>8s} {'success':>12s} "
          f"{'teleop':>6s} "
          f"{'cm med/p95':>10s} {'deg med/p95':>10s}  failures", flush=True)
    rows, crashed = [], []
    t0 = time.perf_counter()
    with ProcessPoolExecutor(args.jobs) as pool:
        futures = [pool.submit(bench_skill, *w) for w in work]
        for w, future in zip(work, futures, strict=True):
            try:
                r = future.result()
            except Exception as e:   # a defect: reported, and the other skills still measured
                crashed.append(f"{w[2]} of {Path(w[0]).stem}: {type(e).__name__}: {e}")
                print(f"{Path(w[0]).stem:15s} {w[2]:12s} CRASHED: {crashed[-1]}", flush=True)
                continue
            rows.append(r)
            print("\n".join([_row(r), *r.pop("log")]), flush=True)
    wall = time.perf_counter() - t0
    success = np.array([r["success_rate"] for r in rows])
    learn = np.array([r["learn_trajectory_ms"] + r["learn_conditions_ms"] for r in rows])
    cm = np.array([r["effect_cm_median"] for r in rows if r["effect_cm_max"] > 0] or [0.0])
    deg = np.array([r["effect_deg_median"] for r in rows if r["effect_cm_max"] > 0] or [0.0])
    print(f"{len(rows)} skills in {wall:.0f} s: success mean {100 * success.mean():.1f} %, "
          f"{int((success >= 0.98).sum())} of {len(rows)} at 98 % or more; learning "
          f"{learn.max():.1f} ms at most per skill (median {np.median(learn):.1f}); effect error "
          f"median over skills {np.median(cm):.2f} cm, {np.median(deg):.1f} deg")
    print("effect: median/p95 over the objects of each skill's trials (skills with no object show 0); "
          "teleop: the scripted demonstrator's success when recording (its physical ceiling)")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"trials": args.trials, "seed": NEW_SEED, "wall_s": wall,
                                         "skills": rows, "crashed": crashed}, indent=1))
    return 1 if crashed else 0


if __name__ == "__main__":
    sys.exit(main())
