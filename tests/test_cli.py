"""The command line: the README's main job, and clear errors on bad files."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from skillcell.cli import main

TASK1 = Path(__file__).resolve().parents[1] / "cells" / "scrabble-task1.yaml"


def test_models_demo_reproduces_skill_and_writes_report(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["models-demo", "--out", str(out), "--demos", "6", "--steps", "40",
                 "--situations", "2"]) == 0
    report = json.loads((out / "models-demo.json").read_text())
    assert len(report["situations"]) == 2
    for s in report["situations"]:
        assert s["end_error_m"] < 0.01
        assert len(s["trajectory"]) == sum(d for _, d in s["stays"])
    assert (out / "skill.tphsmm.zip").is_file()
    assert "median end error" in capsys.readouterr().out


def test_inspect_summarises_an_archive(tmp_path, capsys):
    out = tmp_path / "demo"
    main(["models-demo", "--out", str(out), "--demos", "4", "--steps", "30", "--situations", "1"])
    capsys.readouterr()
    assert main(["inspect", str(out / "skill.tphsmm.zip")]) == 0
    text = capsys.readouterr().out
    assert "tphsmm model, format version 1" in text
    assert "durations [steps]" in text


def test_inspect_of_a_bad_file_is_one_clear_line(tmp_path, capsys):
    bad = tmp_path / "broken.zip"
    bad.write_bytes(b"PK\x03\x04 not really")
    assert main(["inspect", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("skillcell: error: ") and str(bad) in err and "\n" not in err


def test_nonsense_arguments_are_refused_by_name(capsys):
    with pytest.raises(SystemExit) as info:
        main(["models-demo", "--demos", "0"])
    assert info.value.code == 2
    assert "--demos: must be a positive integer, got 0" in capsys.readouterr().err


def test_cell_check_summarises_a_valid_config(capsys):
    assert main(["cell", "check", str(TASK1)]) == 0
    out = capsys.readouterr().out
    assert "cell scrabble-task1 is valid" in out and "skill Pi_Si" in out and "object letter" in out


def test_cell_check_refuses_a_bad_config_naming_file_field_and_value(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text(TASK1.read_text().replace("mass: 0.08", "mass: -1"))
    assert main(["cell", "check", str(bad)]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and "/objects/0/mass" in err and "-1" in err
