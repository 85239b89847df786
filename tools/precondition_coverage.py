"""How well a skill's precondition covers the states the hybrid search predicts after the skills
that can precede it: the search's successors from the initial states of training problems, up to
``--depth`` skills deep, and of them the states after a skill that can precede SKILL. For the
installed bundle and for the precondition refitted with 1 to ``--components`` components (from
the cell's recording), the share of those states under the search's threshold (where a plan
through them dead-ends) and the confidence's quantiles.

    python tools/precondition_coverage.py task3 Reset --problems 60 --seed 0
"""

from __future__ import annotations

import argparse

import numpy as np

from skillcell.config import can_precede, load_cell
from skillcell.demonstrations import read_demonstrations
from skillcell.planning.problems import draw_problem
from skillcell.planning.search import HybridSearch, initial_state
from skillcell.plugins import load_skills
from skillcell.shipped import cell_path, recording_of
from skillcell.skills.conditions import learn_precondition


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("cell", help="a shipped cell's name or a cell config")
    parser.add_argument("skill")
    parser.add_argument("--problems", type=int, default=60, help="training problems (default 60)")
    parser.add_argument("--seed", type=int, default=0, help="their seed (default 0)")
    parser.add_argument("--depth", type=int, default=2, help="skills from the start (default 2)")
    parser.add_argument("--components", type=int, default=6, help="refit 1..N (default 6)")
    args = parser.parse_args(argv)
    path = cell_path(args.cell)
    cell = load_cell(path)
    target = cell.skill(args.skill)
    before = {n for n, s in cell.skills.items() if can_precede(s, target)}
    bundles = load_skills(cell)
    search = HybridSearch(cell, bundles, precondition=0.01)
    rng = np.random.default_rng(args.seed)
    states = []
    for i in range(args.problems):
        problem = draw_problem(cell, "training", i, args.seed)
        frontier = [initial_state(cell, problem.initial, search.kinematics)]
        for _ in range(args.depth):
            steps = [s for state in frontier for s in search.successors(state, problem.goal, rng, 1)
                     if s.skill != target.name]
            states += [s.state for s in steps if s.skill in before]
            frontier = [s.state for s in steps]
    bundle = bundles[target.name]
    demos = read_demonstrations(recording_of(path, cell.name), skill=target.name)
    print(f"{target.name}: {len(states)} predicted states after {', '.join(sorted(before))}; "
          f"training problems 0-{args.problems - 1} of seed {args.seed}, {args.depth} skills deep")
    print(f"{'precondition':>22}  {'under 0.01':>10}  {'min':>8}  {'p10':>8}  {'median':>6}")
    installed = bundle.precondition
    models = [(f"installed, {installed.model.means.shape[0]}", installed)] + [
        (f"refit, {k} components", learn_precondition(demos, n_components=k,
                                                       ee_symmetry=cell.robot.ee_symmetry))
        for k in range(1, args.components + 1)]
    for name, model in models:
        c = np.array([model.confidence(bundle.state_vector(s), bundle.given_frames(s, search.base))
                      for s in states])
        print(f"{name:>22}  {np.mean(c < search.precondition):>9.1%}  {c.min():>8.1e}  "
              f"{np.quantile(c, 0.1):>8.1e}  {np.median(c):>6.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
