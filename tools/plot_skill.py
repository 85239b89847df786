"""Plot a learned skill over its demonstrations to PNG.

One column per task-parameter frame: the demonstrations' end-effector positions in that frame
(x-y above, x-z below; one colour per demonstration) and the TP-HSMM components there (2-sigma
ellipses, numbered in their order). A last column shows, in the world, a reference retrieved
from the first demonstration's start in its frames beside what that demonstration did.
Needs matplotlib (``pip install -e '.[plot]'``).

    python tools/plot_skill.py scrabble-task1.Tr_St cells/demos/scrabble-task1.mcap   # -> Tr_St-model.png
    python tools/plot_skill.py BUNDLE_DIR RECORDING --out plot.png
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from skillcell.demonstrations import read_demonstrations
from skillcell.errors import SkillcellError
from skillcell.models.frames import Frame, project
from skillcell.plugins import load_skill
from skillcell.skills.symmetry import canonical_turns
from skillcell.skills.trajectory import LAYOUT, observed


def ellipse(ax, mean, cov, color, label):
    vals, vecs = np.linalg.eigh(cov)
    t = np.linspace(0, 2 * np.pi, 60)
    circle = np.array([np.cos(t), np.sin(t)])
    pts = mean[:, None] + 2 * vecs @ (np.sqrt(np.maximum(vals, 0))[:, None] * circle)
    ax.plot(pts[0], pts[1], color=color, lw=1.2)
    ax.text(*mean, label, fontsize=7, ha="center", va="center")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("skill", help="a bundle directory or an installed skill (<cell>.<skill>)")
    ap.add_argument("recording", type=Path, help="the MCAP recording it was learned from")
    ap.add_argument("--out", type=Path, help="PNG to write (default: <skill>-model.png)")
    args = ap.parse_args(argv)
    try:
        bundle = load_skill(args.skill)
        demos = read_demonstrations(args.recording, skill=bundle.name)
    except SkillcellError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if not demos:
        print(f"error: {args.recording}: no demonstrations of {bundle.name}", file=sys.stderr)
        return 2

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    model = bundle.trajectory
    names = model.frames
    turns = canonical_turns(demos, bundle.ee_symmetry)
    local = [project(observed(d, k, bundle.ee_symmetry),
                     [Frame.from_pose(d.frames[n], LAYOUT) for n in names])
             for d, k in zip(demos, turns, strict=True)]
    fig, axes = plt.subplots(2, len(names) + 1, figsize=(4.2 * (len(names) + 1), 8), squeeze=False)
    colors = plt.cm.viridis(np.linspace(0, 1, len(demos)))
    tp = model.model.tpgmm
    for p, name in enumerate(names):
        for row, (i, j) in enumerate(((0, 1), (0, 2))):
            ax = axes[row, p]
            for z, c in zip(local, colors, strict=True):
                ax.plot(z[:, p, i], z[:, p, j], color=c, lw=0.8, alpha=0.8)
            for k in range(tp.n_components):
                sel = [i, j]
                ellipse(ax, tp.means[k, p, sel], tp.covariances[k, p][np.ix_(sel, sel)], "crimson", str(k))
            ax.set(xlabel=f"{'xyz'[i]} in {name} [m]", ylabel=f"{'xyz'[j]} in {name} [m]",
                   aspect="equal" if row == 0 else "auto")
            ax.grid(alpha=0.3)
        axes[0, p].set_title(f"frame {name}")
    first = demos[0]
    x = observed(first)
    reference = model.retrieve(x[0], first.frames)
    for row, (i, j) in enumerate(((0, 1), (0, 2))):
        ax = axes[row, -1]
        ax.plot(x[:, i], x[:, j], color="0.5", lw=2, label=f"demonstration {first.index}")
        ax.plot(reference[:, i], reference[:, j], color="crimson", lw=1.2, label="retrieved")
        ax.set(xlabel=f"{'xyz'[i]} world [m]", ylabel=f"{'xyz'[j]} world [m]",
               aspect="equal" if row == 0 else "auto")
        ax.grid(alpha=0.3)
    axes[0, -1].set_title("world: retrieved from its start")
    axes[0, -1].legend(fontsize=8)
    chain = model.model.chain
    stays = ", ".join(f"{d * model.dt:.2f}" for d in chain.duration_mean)
    fig.suptitle(f"{bundle.name}: TP-HSMM of {chain.n_components} components over {len(demos)} "
                 f"demonstrations (stays {stays} s)", fontsize=10)
    fig.tight_layout()
    out = args.out or Path(f"{bundle.name}-model.png")
    fig.savefig(out, dpi=100)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
