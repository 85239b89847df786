"""The cells shipped with skillcell (package data ``skillcell.cells``: the ``cells/`` folder of a
checkout, or its copy in an installed wheel) and their demonstration recordings, found by name
from any directory: ``scrabble-task1`` or its short name ``task1``."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from skillcell.errors import SkillcellError

SHORT_NAMES = {"task1": "scrabble-task1", "task2": "scrabble-task2", "task3": "scrabble-task3",
               "assembly": "assembly"}


def cells_folder() -> Path:
    """The folder of the shipped cell configs."""
    return Path(str(resources.files("skillcell.cells")))


def shipped_cells() -> list[Path]:
    """The shipped cell configs, by name."""
    return sorted(cells_folder().glob("*.yaml"))


def cell_path(text: str) -> Path:
    """``text`` as a cell config: a file, else the shipped cell of that (short) name."""
    if Path(text).is_file():
        return Path(text)
    shipped = cells_folder() / f"{SHORT_NAMES.get(text, text)}.yaml"
    if not shipped.is_file():
        names = ", ".join(dict.fromkeys([*SHORT_NAMES, *(p.stem for p in shipped_cells())]))
        raise SkillcellError(f"no cell config {text!r}: neither a file nor a shipped cell "
                             f"({names})")
    return shipped


def recording_of(config: Path, cell: str) -> Path:
    """The demonstration recording of ``cell`` beside its config ``config``."""
    return config.parent / "demos" / f"{cell}.mcap"
