"""``skillcell cell new``: a new workstation config from the shipped template or an existing
cell, which ``cell check`` validates; every config names its schema on its first line."""

from __future__ import annotations

from pathlib import Path

import pytest

from skillcell.cli import main
from skillcell.config import load_cell
from skillcell.shipped import SCHEMA_LINE, shipped_cells

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("source", [None, "task1"], ids=["template", "from-task1"])
def test_a_cell_made_with_cell_new_passes_cell_check(tmp_path, capsys, source):
    out = tmp_path / "bench" / "station-7.yaml"
    assert main(["cell", "new", "station-7", "--out", str(out),
                 *(["--from", source] if source else [])]) == 0
    assert main(["cell", "check", str(out)]) == 0
    assert "cell station-7 is valid" in capsys.readouterr().out
    schema = Path(out.read_text().splitlines()[0].removeprefix(SCHEMA_LINE))
    assert schema.is_file() and schema.name == "cell.schema.json"
    assert load_cell(out).name == "station-7"


def test_cell_new_refuses_a_bad_name_and_an_existing_file(tmp_path, capsys):
    assert main(["cell", "new", "7up", "--out", str(tmp_path / "a.yaml")]) == 2
    assert "field /name" in capsys.readouterr().err and not (tmp_path / "a.yaml").exists()
    (tmp_path / "b.yaml").write_text("keep")
    assert main(["cell", "new", "b", "--out", str(tmp_path / "b.yaml")]) == 2
    assert "will not overwrite" in capsys.readouterr().err
    assert (tmp_path / "b.yaml").read_text() == "keep"


@pytest.mark.parametrize("path", [*shipped_cells(), *sorted((ROOT / "cells").glob("*/*.yaml"))],
                         ids=lambda p: f"{p.parent.name}/{p.name}")
def test_every_shipped_config_names_its_schema_on_its_first_line(path):
    first = path.read_text().splitlines()[0]
    assert first.startswith(SCHEMA_LINE)
    assert (path.parent / first.removeprefix(SCHEMA_LINE)).resolve() == \
        (ROOT / "schemas" / "cell.schema.json").resolve()
