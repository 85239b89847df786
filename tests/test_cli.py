"""The command line: the README's main job, and clear errors on bad files."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from skillcell.cli import main

ROOT = Path(__file__).resolve().parents[1]
TASK1 = ROOT / "cells" / "scrabble-task1.yaml"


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


def test_skill_learn_writes_a_bundle_per_skill_and_show_summarises_it(tmp_path, capsys):
    recording = ROOT / "cells" / "demos" / "scrabble-task1.mcap"
    assert main(["skill", "learn", str(recording), "--out", str(tmp_path), "--skills", "Pi_St", "Tr_St",
                 "--cell", str(TASK1)]) == 0
    assert "2 skill bundles" in capsys.readouterr().out
    assert sorted(p.name for p in tmp_path.iterdir()) == ["Pi_St", "Tr_St"]
    assert main(["skill", "show", str(tmp_path / "Tr_St")]) == 0
    out = capsys.readouterr().out
    assert "end effector symmetry 2" in out                              # from the cell config
    assert "frames robot, letter, target" in out and "component 7" in out and "free target" in out
    assert main(["skill", "show", "scrabble-task1.Tr_St", "--json"]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert shown["skill"] == "Tr_St" and len(shown["durations_s"]) == shown["components"]


def test_skill_run_runs_the_learned_prerequisites_and_the_skill(capsys):
    cell = ROOT / "cells" / "scrabble-task1.yaml"
    argv = ["skill", "run", "Tr_St", "--cell", str(cell), "--param", "target=0.5,0.1", "--seed", "1"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert out.startswith("Pi_St: no free parameters")               # the prerequisite, learned too
    assert "Tr_St: target [0.5, 0.1, 0.05]" in out and "2 learned skills run" in out
    assert out.count("holds nothing") == 1 and "standing" in out


@pytest.mark.parametrize("argv, message", [
    (["skill", "run", "Tr_St", "--param", "goal=1"], "Tr_St has no free parameter goal (it has: target)"),
    (["skill", "run", "Tr_St", "--param", "target"], "--param expects NAME=NUMBER"),
    (["skill", "run", "Fly"], "no skill 'Fly'|unknown skill|Fly"),
    (["skill", "learn", str(ROOT / "cells" / "demos" / "assembly.mcap"), "--out", "unused", "--cell",
      str(TASK1)], "recorded in cell 'assembly', not 'scrabble-task1'"),
    (["skill", "show", "scrabble-task1.Fly"],
     "no plugin 'scrabble-task1.Fly' in entry point group skillcell.skills"),
])
def test_skill_commands_refuse_bad_input_in_one_line(argv, message, capsys):
    if argv[1] == "run":
        argv = [*argv, "--cell", str(ROOT / "cells" / "scrabble-task1.yaml")]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("skillcell: error:") and err.count("\n") == 1
    assert any(m in err for m in message.split("|"))
