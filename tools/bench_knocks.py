"""What a learned skill knocks over: a sequence of learned skills run from random placements in the
physics, and, for its last skill, every object that moved
(more than ``--cm`` or ``--deg``) that the skill does not involve, per trial and in all.

    python tools/bench_knocks.py cells/scrabble-task3.yaml Pi_Fl_L Ro_Fl_L:yaw=3.12 Re_Fl2St_L \
        Reset --start box=box_area:upright:-0.2,0.2 letter_L=box_middle:lying:-0.3,0.3 --trials 16

Each skill is ``NAME`` or ``NAME:PARAM=VALUE[,VALUE...]`` (values as ``skillcell skill run
--param`` takes them; unset free parameters are drawn). ``--start`` places objects as
``OBJECT=REGION:STANCE[:YAW_MIN,YAW_MAX]`` (rad); the others are at home. ``--bundles DIR``
takes a skill's bundle from ``DIR/<skill>/`` where there is one, else from the installed plugins.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from skillcell.config import Cell, Placement, load_cell
from skillcell.errors import SkillcellError
from skillcell.execution.motion import MotionPath
from skillcell.execution.trial import run_learned, settle
from skillcell.models.frames import pose_error
from skillcell.placement import sample_placements
from skillcell.plugins import load_driver, load_skill
from skillcell.skills.bundle import SkillBundle
from skillcell.skills.parameters import draw_free, free_value, parse_free_values


def parse_step(text: str) -> tuple[str, dict[str, list[float]]]:
    """``NAME[:P=V[,V...][:P=V...]]`` -> (name, {param: values})."""
    name, *params = text.split(":")
    return name, parse_free_values(params, f"skill step {text!r}")


def parse_start(cell: Cell, texts: list[str]) -> dict[str, Placement]:
    """``OBJECT=REGION:STANCE[:YAW_MIN,YAW_MAX]`` each -> placements, checked against the cell."""
    out = {}
    for text in texts:
        obj, _, rest = text.partition("=")
        region, _, rest = rest.partition(":")
        stance, _, yaw = rest.partition(":")
        if obj not in cell.objects or region not in cell.regions:
            raise SkillcellError(f"--start {text!r}: no object {obj!r} or region {region!r} in "
                                 f"{cell.path}")
        if stance not in cell.objects[obj].stances:
            raise SkillcellError(f"--start {text!r}: {obj} has no stance {stance!r}")
        try:
            bounds = tuple(float(v) for v in yaw.split(",")) if yaw else (-np.pi, np.pi)
        except ValueError:
            bounds = ()
        if len(bounds) != 2 or not np.all(np.isfinite(bounds)) or bounds[0] > bounds[1]:
            raise SkillcellError(f"--start {text!r}: expected yaw bounds YAW_MIN,YAW_MAX (rad)")
        out[obj] = Placement((region,), stance, bounds)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("cell", type=Path)
    parser.add_argument("skills", nargs="+", help="NAME or NAME:PARAM=VALUE, run in order")
    parser.add_argument("--start", nargs="*", default=[], help="OBJECT=REGION:STANCE[:YMIN,YMAX]")
    parser.add_argument("--trials", type=int, default=16)
    parser.add_argument("--seed", type=int, default=0, help="of the first trial's placements")
    parser.add_argument("--bundles", type=Path, help="DIR/<skill>/ before the installed plugins")
    parser.add_argument("--cm", type=float, default=1.0)
    parser.add_argument("--deg", type=float, default=5.0)
    args = parser.parse_args(argv)
    try:
        cell = load_cell(args.cell)
        steps = [parse_step(s) for s in args.skills]
        for name, _ in steps:
            cell.skill(name)
        start = parse_start(cell, args.start)
    except SkillcellError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    bundles: dict[str, SkillBundle] = {}

    def load(name: str) -> SkillBundle:
        if name not in bundles:
            local = args.bundles / name if args.bundles else None
            bundles[name] = load_skill(local if local and local.is_dir() else name, cell=cell.name)
        return bundles[name]

    last = cell.skill(steps[-1][0])
    knocked, not_run = 0, 0
    driver = load_driver(cell)
    try:
        motion = MotionPath.for_cell(cell, driver)
        for trial in range(args.trials):
            rng = np.random.default_rng(args.seed + trial)
            driver.reset(cell.robot.home, cell.robot.gripper_max,
                         sample_placements(rng, cell, start))
            state, outcome, failed = settle(motion), None, None
            for name, given in steps:
                skill = cell.skill(name)
                free = draw_free(cell, skill, rng, state)
                free |= {k: free_value(cell, skill, k, v, state) for k, v in given.items()}
                before = state
                outcome = run_learned(cell, load(name), motion, free)
                state = outcome.observed
                if outcome.unreachable:
                    failed = f"{name} not run: {outcome.unreachable[:70]}"
                    break
            if failed:
                not_run += 1
                print(f"trial {trial}: {failed}", flush=True)
                continue
            moved = {o: pose_error(before.objects[o], state.objects[o]) for o in cell.objects
                     if o not in last.objects}
            hits = {o: e for o, e in moved.items() if e[0] > args.cm or e[1] > args.deg}
            knocked += bool(hits)
            text = ", ".join(f"{o} {c:.1f} cm {d:.0f} deg" for o, (c, d) in hits.items())
            print(f"trial {trial}: {last.name} moved {text or 'nothing it does not carry'}",
                  flush=True)
    finally:
        driver.close()
    ran = args.trials - not_run
    print(f"{last.name} knocked something in {knocked} of {ran} trials "
          f"({not_run} stopped short: a skill could not run)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
