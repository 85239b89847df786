"""Draw a GTN file to an image: its nodes (skills, and the virtual start and end), its edges
(labelled with their TP-GMMs' component counts, eq. 5) and the distinct plans it holds, each in
its own colour, as the paper's Fig. 6.

    python tools/draw_gtn.py runs/scrabble-task1/gtn.json cells/scrabble-task1.yaml --out gtn.png

Nodes are placed in columns by the earliest step at which a plan uses them. Needs matplotlib
(``pip install -e '.[plot]'``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import FancyArrowPatch  # noqa: E402

from skillcell.config import load_cell  # noqa: E402
from skillcell.planning.gtn import END, GTN, START, load_gtn  # noqa: E402


def layout(gtn: GTN) -> dict[str, tuple[float, float]]:
    """node -> (x, y): the column is the earliest step any plan uses the node at."""
    column: dict[str, int] = {START: 0}
    for plan in gtn.plans:
        for i, skill in enumerate(plan, start=1):
            column[skill] = min(column.get(skill, i), i)
    end_column = max(column.values()) + 1
    column[END] = end_column
    for node in gtn.nodes:
        column.setdefault(node, end_column - 1)
    rows: dict[int, list[str]] = {}
    for node in sorted(gtn.nodes, key=lambda n: (column[n], n)):
        rows.setdefault(column[node], []).append(node)
    return {n: (float(c), float(i) - (len(ns) - 1) / 2) for c, ns in rows.items() for i, n in enumerate(ns)}


def draw(gtn: GTN, out: Path) -> Path:
    pos = layout(gtn)
    fig, ax = plt.subplots(figsize=(max(8, 1.6 * max(x for x, _ in pos.values())), 6))
    colours = plt.cm.tab10.colors
    for e in gtn.edges:
        (x0, y0), (x1, y1) = pos[e.source], pos[e.target]
        users = [k for k, p in enumerate(gtn.plans) if p in e.modes]
        for j, k in enumerate(users):
            bend = 0.15 * (j - (len(users) - 1) / 2) + (0.3 if x1 <= x0 else 0.0)
            ax.add_patch(FancyArrowPatch((x0, y0), (x1, y1), connectionstyle=f"arc3,rad={bend}",
                                         arrowstyle="-|>", mutation_scale=12, lw=1.4,
                                         color=colours[k % len(colours)], alpha=0.8, shrinkA=18, shrinkB=18))
        n_models = len(e.params) + len(e.entities)
        ax.text((x0 + x1) / 2, (y0 + y1) / 2 + 0.08, f"{n_models}x{len(e.modes)}", fontsize=7, ha="center",
                color="0.3")
    for node, (x, y) in pos.items():
        virtual = node in (START, END)
        ax.text(x, y, node.strip("<>"), ha="center", va="center", fontsize=9,
                bbox={"boxstyle": "round", "fc": "0.85" if virtual else "white", "ec": "0.2"})
    for k, plan in enumerate(gtn.plans):
        ax.plot([], [], color=colours[k % len(colours)], label=f"{len(plan)}: " + " ".join(plan))
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.02), fontsize=7, ncol=1, frameon=False)
    ax.set_title(f"GTN of {gtn.cell.name}: {len(gtn.nodes)} nodes, {len(gtn.edges)} edges, "
                 f"{gtn.n_tpgmms} TP-GMMs, {len(gtn.plans)} plans (edge label: TP-GMMs x components)")
    xs, ys = zip(*pos.values(), strict=True)
    ax.set_xlim(min(xs) - 0.6, max(xs) + 0.6)
    ax.set_ylim(min(ys) - 0.8, max(ys) + 0.8)
    ax.axis("off")
    fig.tight_layout()
    fig.savefig(out, dpi=130)
    plt.close(fig)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("gtn", type=Path, help="GTN file (gtn.json)")
    parser.add_argument("cell", type=Path, help="the cell config it was learned for")
    parser.add_argument("--out", type=Path, help="image to write (default: next to the GTN, .png)")
    args = parser.parse_args(argv)
    gtn = load_gtn(args.gtn, load_cell(args.cell))
    out = draw(gtn, args.out or args.gtn.with_suffix(".png"))
    print(f"{out}: {len(gtn.nodes)} nodes, {len(gtn.edges)} edges, {len(gtn.plans)} plans")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
