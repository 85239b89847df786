"""Plot a ``skillcell models-demo`` run: demonstrations, and the skill reproduced in new situations.

Top view (x-y) and side view (x-z) of the end-effector positions, plus the gripper opening over
time. Needs matplotlib (``pip install -e '.[plot]'``).

    python -m skillcell models-demo --out runs/models-demo
    python tools/plot_models_demo.py runs/models-demo      # writes runs/models-demo/models-demo.png
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from skillcell.models.synthetic import demonstrations


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path, help="folder written by `skillcell models-demo`")
    ap.add_argument("--out", type=Path, help="PNG to write (default: RUN/models-demo.png)")
    args = ap.parse_args(argv)

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    report = json.loads((args.run / "models-demo.json").read_text())
    demos = demonstrations(report["demonstrations"], report["steps"], report["seed"])
    fig, (top, side, grip) = plt.subplots(1, 3, figsize=(15, 4.8))
    for d in demos:
        top.plot(d.x[:, 0], d.x[:, 1], color="0.75", lw=1)
        side.plot(d.x[:, 0], d.x[:, 2], color="0.75", lw=1)
        grip.plot(d.x[:, 7], color="0.75", lw=1)
    for s in report["situations"]:
        x = np.array(s["trajectory"])
        poses = np.array(s["frame_poses"])
        line, = top.plot(x[:, 0], x[:, 1], lw=2,
                         label=f"situation {s['situation']}: {s['end_error_m'] * 1e3:.1f} mm")
        top.plot(*poses[1, :2], "o", color=line.get_color())
        top.plot(*poses[2, :2], "s", color=line.get_color())
        side.plot(x[:, 0], x[:, 2], lw=2, color=line.get_color())
        grip.plot(x[:, 7], lw=2, color=line.get_color())
    top.set(title="top view (o object, s target)", xlabel="x [m]", ylabel="y [m]", aspect="equal")
    side.set(title="side view", xlabel="x [m]", ylabel="z [m]")
    grip.set(title="gripper opening", xlabel="step", ylabel="[m]")
    top.legend(fontsize=8, loc="best")
    fig.suptitle("grey: demonstrations; colour: TP-HSMM + LQT in unseen situations "
                 f"(skillcell {report['skillcell_version']}, seed {report['seed']})")
    fig.tight_layout()
    out = args.out or args.run / "models-demo.png"
    fig.savefig(out, dpi=110)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
