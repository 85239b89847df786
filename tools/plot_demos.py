"""Plot the demonstrations of one skill from a recording to PNG.

Top view (x-y) of the end-effector paths with each involved object's start (o) and end (x), the
height of the end effector over time, and the finger gap over time; one colour per
demonstration. Needs matplotlib (``pip install -e '.[plot]'``).

    python tools/plot_demos.py cells/demos/scrabble-task1.mcap Tr_St    # -> Tr_St.png
    python tools/plot_demos.py RECORDING SKILL --out plot.png
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from skillcell.demonstrations import read_demonstrations
from skillcell.errors import SkillcellError


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("recording", type=Path, help="MCAP recording")
    ap.add_argument("skill", help="skill to plot")
    ap.add_argument("--out", type=Path, help="PNG to write (default: SKILL.png)")
    args = ap.parse_args(argv)
    try:
        demos = read_demonstrations(args.recording, skill=args.skill)
    except SkillcellError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if not demos:
        print(f"error: {args.recording}: no demonstrations of {args.skill}", file=sys.stderr)
        return 2

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (top, height, grip) = plt.subplots(1, 3, figsize=(15, 4.8))
    colors = plt.cm.viridis([i / max(len(demos) - 1, 1) for i in range(len(demos))])
    for demo, c in zip(demos, colors, strict=True):
        top.plot(demo.ee[:, 0], demo.ee[:, 1], color=c, lw=1)
        for name in demo.objects:
            p = demo.poses[name]
            top.plot(p[0, 0], p[0, 1], "o", color=c, ms=5)
            top.plot(p[-1, 0], p[-1, 1], "x", color=c, ms=6)
        for name in demo.free:
            top.plot(*demo.frames[name][:2], "*", color=c, ms=9)
        height.plot(demo.t, demo.ee[:, 2], color=c, lw=1)
        grip.plot(demo.t, demo.gripper * 100, color=c, lw=1)
    top.set(xlabel="x [m]", ylabel="y [m]", aspect="equal",
            title=f"{args.skill}: {len(demos)} demonstrations (top view)\n"
                  "o object at start, x at end, * free target")
    height.set(xlabel="t [s]", ylabel="end-effector z [m]", title="height")
    grip.set(xlabel="t [s]", ylabel="finger gap [cm]", title="gripper")
    for ax in (top, height, grip):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    out = args.out or Path(f"{args.skill}.png")
    fig.savefig(out, dpi=110)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
