"""Benchmark of learned skills: for every skill of a cell, learn its models from the recording and
run the learned skill on new random starts in the physics (issue 4's figures).

For each skill: learning time of the trajectory model (TP-HSMM) and of the precondition and
effect models; over ``--trials`` new starts (prepared by the teleoperator as for a demonstration,
with seeds the recordings never used), the success rate of the *learned* skill judged physically
as a demonstration is, and the effect-prediction error (predicted vs observed final pose of each
object involved, cm and degrees).

    python tools/bench_skills.py [--cell cells/scrabble-task1.yaml] [--trials 50] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).resolve().parent))

from demonstrate import attempt_seed  # noqa: E402
from teleop import DemonstrationFailed, Teleoperator  # noqa: E402

from skillcell.config import load_cell  # noqa: E402
from skillcell.demonstrations import read_demonstrations  # noqa: E402
from skillcell.execution.kinematics import Unreachable  # noqa: E402
from skillcell.execution.motion import MotionPath  # noqa: E402
from skillcell.execution.runner import run_skill  # noqa: E402
from skillcell.plugins import load_driver  # noqa: E402
from skillcell.skills.conditions import learn_effect, learn_precondition  # noqa: E402
from skillcell.skills.trajectory import learn_trajectory  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
NEW_SEED = 1_000_003   # the recordings use seed 0


def effect_errors(predicted: np.ndarray, final: dict[str, np.ndarray],
                  objects: tuple[str, ...]) -> list[tuple[float, float]]:
    """(cm, degrees) between the predicted and observed pose of each object."""
    out = []
    for i, name in enumerate(objects):
        p = predicted[8 + 7 * i:15 + 7 * i]
        turn = Rotation.from_quat(p[3:] / np.linalg.norm(p[3:])).inv() * Rotation.from_quat(final[name][3:])
        cm = 100 * float(np.linalg.norm(p[:3] - final[name][:3]))
        out.append((cm, float(np.degrees(turn.magnitude()))))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cell", type=Path, default=ROOT / "cells" / "scrabble-task1.yaml")
    ap.add_argument("--recording", type=Path, help="default cells/demos/<cell>.mcap")
    ap.add_argument("--trials", type=int, default=50)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    if args.trials < 1:
        ap.error("--trials must be at least 1")
    cell = load_cell(args.cell)
    recording = args.recording or ROOT / "cells" / "demos" / f"{cell.name}.mcap"
    driver = load_driver(cell)
    motion = MotionPath(cell.robot, driver)
    operator = Teleoperator(cell, driver, motion)
    rows = []
    print(f"{cell.name}: learned skills on {args.trials} new starts each")
    print(f"{'skill':12s} {'demos':>5s} {'learn θ':>8s} {'learn γ':>8s} {'success':>8s} "
          f"{'effect cm':>10s} {'effect deg':>10s}  failures")
    try:
        for name in cell.skills:
            demos = read_demonstrations(recording, skill=name)
            t0 = time.perf_counter()
            trajectory = learn_trajectory(demos, seed=0)
            t1 = time.perf_counter()
            learn_precondition(demos, seed=0)
            effect = learn_effect(demos, seed=0)
            t2 = time.perf_counter()
            ok, failures, errors, tried = 0, {}, [], 0
            for k in range(args.trials * 3):
                if tried == args.trials:
                    break
                try:
                    trial = operator.setup(name, attempt_seed(NEW_SEED, name, k))
                except DemonstrationFailed:
                    continue   # the start could not be prepared: not the learned skill's doing
                tried += 1
                try:
                    run_skill(trajectory, motion, trial.frames)
                    operator.judge(trial)
                    ok += 1
                except (DemonstrationFailed, Unreachable) as e:
                    reason = e.reason if isinstance(e, DemonstrationFailed) else "unreachable"
                    failures[reason] = failures.get(reason, 0) + 1
                errors += effect_errors(effect.predict(trial.frames), driver.state().objects, effect.objects)
            cm = np.array([e[0] for e in errors]) if errors else np.zeros(1)
            deg = np.array([e[1] for e in errors]) if errors else np.zeros(1)
            row = {"skill": name, "demonstrations": len(demos), "learn_trajectory_ms": 1e3 * (t1 - t0),
                   "learn_conditions_ms": 1e3 * (t2 - t1), "trials": tried,
                   "success_rate": ok / max(tried, 1), "failures": failures,
                   "effect_cm_median": float(np.median(cm)), "effect_cm_max": float(cm.max()),
                   "effect_deg_median": float(np.median(deg)), "effect_deg_max": float(deg.max())}
            rows.append(row)
            print(f"{name:12s} {len(demos):5d} {row['learn_trajectory_ms']:6.1f}ms "
                  f"{row['learn_conditions_ms']:6.1f}ms {100 * row['success_rate']:7.1f}% "
                  f"{row['effect_cm_median']:4.2f}/{row['effect_cm_max']:4.2f} "
                  f"{row['effect_deg_median']:4.1f}/{row['effect_deg_max']:5.1f}  {failures or ''}",
                  flush=True)
    finally:
        driver.close()
    print("effect: median/max over objects and trials (skills with no object show 0)")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"cell": cell.name, "trials": args.trials, "skills": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
