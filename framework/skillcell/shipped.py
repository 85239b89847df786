"""The cells shipped with skillcell (package data ``skillcell.cells``: the ``cells/`` folder of a
checkout, or its copy in an installed wheel) and their demonstration recordings, found by name
from any directory: ``scrabble-task1`` or its short name ``task1``."""

from __future__ import annotations

import re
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


TEMPLATE = "templates/workstation.yaml"   # of the shipped cells' folder: what `cell new` starts from
SCHEMA_LINE = "# yaml-language-server: $schema="   # the first line YAML editors read


def schema_line(schema: str) -> str:
    """The first line of a cell config naming its JSON Schema (a path or URL) for editors."""
    return f"{SCHEMA_LINE}{schema}\n"


def new_cell(name: str, source: Path | None = None) -> str:
    """The text of a new cell config named ``name``: a copy of the config ``source`` (default:
    the shipped template) with its name replaced, naming the installed cell schema on its
    first line (an absolute path, so that it holds wherever the file goes)."""
    path = source or cells_folder() / TEMPLATE
    text = path.read_text()
    if text.startswith(SCHEMA_LINE):
        text = text.split("\n", 1)[1]
    text, found = re.subn(r"^name: .*$", f"name: {name}", text, count=1, flags=re.MULTILINE)
    if not found:
        raise SkillcellError("no top-level 'name:' line to replace", path=path, field="/name")
    schema = Path(str(resources.files("skillcell.schemas").joinpath("cell.schema.json")))
    return schema_line(str(schema.resolve())) + text
