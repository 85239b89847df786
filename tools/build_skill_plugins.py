"""Rebuild the built-in skill plugins from the shipped recordings: for every cell, the bundle of
each skill in ``plugins/skillcell_plugins/skills/<cell>/<skill>/`` (learned from
``cells/demos/<cell>.mcap`` with the cell's end-effector symmetry, seed 0), and the
``skillcell.skills`` entry points in ``pyproject.toml`` that register them; and the copy of
Task-1's Pi_St that the third-party example distribution ships
(``tests/thirdparty/skillcell-example``). Deterministic: a rebuild gives the same models.

    python tools/build_skill_plugins.py [cells/scrabble-task1.yaml ...]
"""

from __future__ import annotations

import argparse
import re
import shutil
import sys
import time
from pathlib import Path

from skillcell.config import load_cell
from skillcell.skills.library import learn_recordings

ROOT = Path(__file__).resolve().parents[1]
PLUGINS = ROOT / "plugins" / "skillcell_plugins" / "skills"
PYPROJECT = ROOT / "pyproject.toml"
EXAMPLE = ROOT / "tests" / "thirdparty" / "skillcell-example" / "skillcell_example" / "Pi_St"
EXAMPLE_FROM = PLUGINS / "scrabble_task1" / "Pi_St"
BEGIN = "# begin skill plugins (written by tools/build_skill_plugins.py)"
END = "# end skill plugins"
SEED = 0
INIT = '''"""Skill bundles of the {cell} cell, learned from cells/demos/{cell}.mcap (entry points
``skillcell.skills``: ``{cell}.<skill>``)."""

from skillcell_plugins.skills import bundles_in

__getattr__ = bundles_in(__file__)
'''


def package_name(cell: str) -> str:
    return re.sub(r"\W", "_", cell)


def build(cell_path: Path) -> list[str]:
    """Rebuild one cell's bundles; the entry point lines that register them."""
    cell = load_cell(cell_path)
    package = PLUGINS / package_name(cell.name)
    recording = ROOT / "cells" / "demos" / f"{cell.name}.mcap"
    if package.exists():
        shutil.rmtree(package)   # no stale bundle of a skill the cell no longer has
    package.mkdir(parents=True)
    (package / "__init__.py").write_text(INIT.format(cell=cell.name))
    t0 = time.perf_counter()

    def progress(bundle, path):
        ms = 1e3 * sum(bundle.provenance["learning_s"].values())
        print(f"  {bundle.name:12s} learned in {ms:5.1f} ms -> {path.relative_to(ROOT)}", flush=True)

    learn_recordings([recording], package, ee_symmetry=cell.robot.ee_symmetry, seed=SEED,
                     precondition_components=cell.precondition_components(), progress=progress)
    print(f"{cell.name}: {len(cell.skills)} bundles in {time.perf_counter() - t0:.1f} s")
    module = f"skillcell_plugins.skills.{package_name(cell.name)}"
    return [f'"{cell.name}.{s}" = "{module}:{s}"' for s in cell.skills]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("cells", nargs="*", type=Path, help="default: every cell in cells/")
    args = ap.parse_args(argv)
    cells = args.cells or sorted((ROOT / "cells").glob("*.yaml"))
    lines = []
    for c in sorted(cells):
        lines += build(c)
    text = PYPROJECT.read_text()
    block = re.compile(rf"{re.escape(BEGIN)}\n.*?{re.escape(END)}\n", re.S)
    old = {ln for ln in block.search(text).group(0).splitlines()[2:-1]} if block.search(text) else set()
    rebuilt = {load_cell(c).name for c in cells}
    kept = [ln for ln in old if ln.split("=")[0].strip().strip('"').split(".")[0] not in rebuilt]
    entries = "\n".join(sorted(kept + lines))
    new = f'{BEGIN}\n[project.entry-points."skillcell.skills"]\n{entries}\n{END}\n'
    PYPROJECT.write_text(block.sub(new, text) if block.search(text) else text.rstrip("\n") + "\n\n" + new)
    if EXAMPLE_FROM.is_dir():
        shutil.rmtree(EXAMPLE, ignore_errors=True)
        shutil.copytree(EXAMPLE_FROM, EXAMPLE)
    print("entry points written to pyproject.toml; reinstall (pip install -e .) to register new ones")
    return 0


if __name__ == "__main__":
    sys.exit(main())
