"""Leave-one-out check of a skill's trajectory model, without physics: for each demonstration,
learn from the others, retrieve from its start in its frames, and compare where the reference
opens or closes the gripper and where it ends with what the demonstration did (mm).

The model's covariance prior can be varied (``--prior-position``, m^2) to see how much the frames
that do not matter pull where the skill lets go.

    python tools/bench_holdout.py cells/demos/scrabble-task3.mcap Tr_Fl_J [--prior-position 1e-5]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

import skillcell.skills.prior as prior
from skillcell.demonstrations import read_demonstrations, read_meta
from skillcell.skills.trajectory import learn_trajectory, observed

ROOT = Path(__file__).resolve().parents[1]


def _switch(gap: np.ndarray) -> int:
    """The first step where the commanded gap changes by more than 1 cm from its start."""
    moved = np.flatnonzero(np.abs(gap - gap[0]) > 0.01)
    return int(moved[0]) if moved.size else len(gap) - 1


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("recording", type=Path)
    ap.add_argument("skill")
    ap.add_argument("--prior-position", type=float, default=prior.POSITION,
                    help=f"prior variance of positions, m^2 (default {prior.POSITION:g})")
    ap.add_argument("--ee-symmetry", type=int, default=2)
    args = ap.parse_args(argv)
    prior.POSITION = args.prior_position
    demos = read_demonstrations(args.recording, skill=args.skill)
    print(f"{args.skill} of {read_meta(args.recording)['cell']}: {len(demos)} demonstrations, "
          f"position prior {args.prior_position:g} m^2")
    print(f"{'held out':>8s} {'gripper switch dz':>17s} {'dxy':>6s} {'end error':>9s}   (mm)")
    dz, ends = [], []
    for h, held in enumerate(demos):
        model = learn_trajectory([d for i, d in enumerate(demos) if i != h], ee_symmetry=args.ee_symmetry)
        x = observed(held)
        reference = model.retrieve(x[0], held.frames)
        i, j = _switch(x[:, 7]), _switch(reference[:, 7])
        dz.append(1e3 * (reference[j, 2] - x[i, 2]))
        ends.append(1e3 * float(np.linalg.norm(reference[-1, :3] - x[-1, :3])))
        print(f"{held.index:8d} {dz[-1]:17.1f} {1e3 * np.linalg.norm(reference[j, :2] - x[i, :2]):6.1f} "
              f"{ends[-1]:9.1f}")
    print(f"gripper switch height: worst {max(map(abs, dz)):.1f} mm; end: median {np.median(ends):.1f} mm, "
          f"worst {max(ends):.1f} mm")
    return 0


if __name__ == "__main__":
    sys.exit(main())
