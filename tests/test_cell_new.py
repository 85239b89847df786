"""``skillcell cell new``: a new workstation config from the shipped template or an existing
cell, which ``cell check`` validates; every config names its schema on its first line; and the
README's guide "A new workstation", run as written, takes the template's cell from ``cell new``
through demonstrations and learning to ``bench``."""

from __future__ import annotations

import json
import shlex
from pathlib import Path

import demonstrate  # tools/, importable through conftest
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


def guide_commands(section: str) -> list[list[str]]:
    """The commands of the README section ``section``'s first ``bash`` block, one per line."""
    text = (ROOT / "README.md").read_text().split(f"\n## {section}\n", 1)[1]
    block = text.split("```bash\n", 1)[1].split("\n```", 1)[0]
    return [shlex.split(line, comments=True) for line in block.splitlines()]


@pytest.mark.slow
def test_the_new_workstation_guide_runs_from_cell_new_to_bench(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    for argv in guide_commands("A new workstation"):
        if argv[:2] == ["python", "tools/demonstrate.py"]:
            assert demonstrate.main(argv[2:]) == 0, argv
        else:
            assert argv[0] == "skillcell", f"the guide runs {argv[0]}, which this test does not"
            assert main(argv[1:]) == 0, argv
    assert "cell station-1 is valid" in capsys.readouterr().out
    report = json.loads(Path("runs/station-1/report.json").read_text())
    assert report["cell"] == "station-1" and report["skills_from"] == "recording"
    assert (report["train"], report["validation"]) == (10, 2)
    assert len(report["t_D_s"]["unsolved"]) <= 2, report["t_D_s"]["unsolved"]
    assert ["Pick", "Place", "Reset"] in report["gtn"]["plans"]
    assert report["success_rate"] >= 0.5, report["failures"]
