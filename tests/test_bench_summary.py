"""``skillcell bench all`` and ``bench report``: the tasks' reports combined beside the paper's
figures, a failed task recorded while the others run, the table and the PNG figures."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import pytest

from skillcell import cli
from skillcell.errors import SkillcellError
from skillcell.planning import summary

TASKS = [("task1", "scrabble-task1"), ("task2", "scrabble-task2"), ("task3", "scrabble-task3"),
         ("assembly", "assembly")]
FAILED = "no plans to learn a GTN from"


def report(cell: str, success: float = 1.0, t_v: float = 14.2) -> dict:
    """A task report with the keys and shapes ``benchmark.run`` writes (from a real one of
    ``skillcell bench task1 --train 5 --validation 2``)."""
    stats = {"median": 0.34, "p99": 0.64, "max": 0.66}
    return {
        "skills_from": "recording", "t_skills_s": 1.05, "cell": cell, "seed": 0,
        "skillcell_version": "0.1.0", "train": 5, "validation": 2,
        "t_D_s": {"total": 4.52, "per_problem": stats, "each": [0.16, 0.34],
                  "unsolved": [{"problem": 4, "reason": "time limit 5 s"}]},
        "gtn": {"nodes": 12, "edges": 17, "tpgmms": 27,
                "plans": [["Pi_Fl", "Ro_Fl", "Tr_Fl", "Reset"], ["Pi_St", "Tr_St", "Reset"]]},
        "t_L_s": 0.114, "t_E_ms": {"median": 6.02, "p99": 10.0, "max": 10.1},
        "t_V_s": {"planning": {"median": 0.006, "p99": 0.01, "max": 0.01},
                  "with_execution": {"median": t_v, "p99": 20.0, "max": 21.0},
                  "each": [{"problem": 0, "planning": 0.01, "with_execution": t_v}]},
        "goals_out_of_reach": {"training": 0, "validation": 0},
        "success_rate": success,
        "failures": [] if success == 1.0 else
        [{"problem": 1, "reason": "loop: 30 skills", "skills": ["Pi_St"]}],
    }


def fake_task(task: str) -> dict:
    """A task's run: task3 fails as it does today, the others report."""
    cell = dict(TASKS)[task]
    if cell == "scrabble-task3":
        raise SkillcellError(FAILED)
    r = report(cell, success=0.5 if task == "task2" else 1.0)
    if task == "assembly":
        r["goals_out_of_reach"] = {"training": 9, "validation": 6}
    return r


@pytest.fixture
def ran(tmp_path):
    said: list[str] = []
    result = summary.run_tasks(TASKS, fake_task, tmp_path, {"validation": 2, "seed": 0},
                               say=said.append)
    return result, tmp_path, said


def is_png(path: Path) -> tuple[int, int]:
    """The width and height of a PNG file, asserting that it is one."""
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR", path
    assert data[-8:-4] == b"IEND", path
    return struct.unpack(">II", data[16:24])


def test_a_failed_task_is_recorded_and_the_others_still_run(ran):
    result, out, said = ran
    assert [e["task"] for e in result["tasks"]] == [t for t, _ in TASKS]
    assert [e["status"] for e in result["tasks"]] == ["ok", "ok", "failed", "ok"]
    failed = result["tasks"][2]
    assert failed["error"] == FAILED and "report" not in failed and "traceback" not in failed
    assert failed["paper"]["plans"] == 500 and failed["seconds"] >= 0
    assert result["tasks"][3]["report"]["cell"] == "assembly"
    assert result["all_succeeded"] is False
    assert any("task3: FAILED" in line and FAILED in line for line in said)
    assert sum("done in" in line for line in said) == 3
    saved = json.loads((out / "report.json").read_text())   # written as the tasks go
    assert saved["tasks"] == result["tasks"]
    assert saved["tasks"][0]["paper"] == {
        "plans": 100, "t_D_h": 7.3, "gtn": {"nodes": 12, "edges": 20, "tpgmms": 28},
        "t_L_s": 2.8, "t_V_s": 5.8, "t_E_s": 0.7, "success_rate": 1.0}


def test_an_exception_or_a_report_of_another_shape_is_recorded(tmp_path):
    def broken(task):
        if task == "task1":
            raise ZeroDivisionError("division by zero")
        r = report(dict(TASKS)[task])
        if task == "task2":   # a report of another shape: refused as the task's failure
            del r["t_E_ms"]
        return r
    result = summary.run_tasks(TASKS[:3], broken, tmp_path, {}, say=lambda _: None)
    first, second, third = result["tasks"]
    assert first["error"] == "ZeroDivisionError: division by zero"
    assert "Traceback" in first["traceback"] and "broken" in first["traceback"]
    assert second["status"] == "failed" and "the report of task2" in second["error"]
    assert "'t_E_ms' is a required property" in second["error"]
    assert third["status"] == "ok"


def test_the_table_has_a_row_per_task_beside_the_papers_figures(ran):
    result, out, _ = ran
    table = (out / "table.md").read_text()
    assert table.strip() == summary.markdown_table(result)
    rows = [line for line in table.splitlines() if line.startswith("| ") and "---" not in line]
    assert [r.split(" | ")[0] for r in rows[1:]] == [
        "| task1 (scrabble-task1)", "| task2 (scrabble-task2)", "| task3 (scrabble-task3)",
        "| assembly"]
    task1, task2, task3, assembly = rows[1:]
    assert "4 of 5 / 100" in task1 and "(12, 17, 27), 2 plans / (12, 20, 28)" in task1
    assert "7.3 h" in task1 and "2.8 s" in task1 and "0.7 s" in task1 and "14.2 s" in task1
    assert "50 % of 2 / 96 %" in task2 and "(15, 27, 32)" in task2
    assert "failed / 500" in task3 and "101 h" in task3 and "(29, 53, 256)" in task3
    assert "100 % of 2 / 100 %" in assembly and "(12, 19, 27)" in assembly
    assert f"- task3 (scrabble-task3): the task failed: {FAILED}" in table
    assert "- task2 (scrabble-task2): validation problem 1: loop: 30 skills" in table
    assert "no training plan for problem 4: time limit 5 s" in table
    assert table.endswith("reach, redrawn:\n\n- assembly: 9 training, 6 validation\n")


def test_the_figures_are_pngs(ran):
    result, out, _ = ran
    written = summary.figures(result, out)
    assert [p.name for p in written] == ["success.png", "solve_time.png"]
    for p in written:
        width, height = is_png(p)
        assert p.stat().st_size > 5000 and width > 400 and height > 300


def test_bench_report_rebuilds_table_and_figures_from_report_files(ran, tmp_path, capsys):
    result, out, _ = ran
    (out / "table.md").unlink()
    assert cli.main(["bench", "report", str(out)]) == 0
    assert (out / "table.md").read_text().strip() == summary.markdown_table(result)
    for name in summary.FIGURES:
        is_png(out / name)
    assert "task3 (scrabble-task3): the task failed" in capsys.readouterr().out
    single = tmp_path / "task2-report.json"   # a report of bench TASK beside the summary's tasks
    single.write_text(json.dumps(report("scrabble-task2", 0.97)))
    again = tmp_path / "again"
    assert cli.main(["bench", "report", str(again), str(out / "report.json"), str(single)]) == 0
    combined = json.loads((again / "report.json").read_text())
    assert [e["task"] for e in combined["tasks"]] == [
        "task1", "task2", "task3", "assembly", "task2"]
    assert combined["tasks"][-1]["paper"]["success_rate"] == 0.96
    assert "97 % of 2 / 96 %" in (again / "table.md").read_text()


def test_a_bad_report_file_is_refused_naming_file_and_field(tmp_path, capsys):
    bad = report("scrabble-task1")
    del bad["t_V_s"]["planning"]
    path = tmp_path / "report.json"
    path.write_text(json.dumps(bad))
    assert cli.main(["bench", "report", str(tmp_path / "out"), str(path)]) == 2
    err = capsys.readouterr().err
    assert str(path) in err and "/t_V_s" in err and "planning" in err
    assert cli.main(["bench", "report"]) == 2
    assert "bench report DIR" in capsys.readouterr().err


def test_without_matplotlib_the_table_is_written_and_the_message_says_what_to_install(
        ran, monkeypatch, capsys):
    _, out, _ = ran
    monkeypatch.setattr(summary, "can_plot", lambda: False)
    (out / "table.md").unlink()
    assert cli.main(["bench", "report", str(out)]) == 2
    assert "matplotlib" in capsys.readouterr().err and "skillcell[plot]" in summary.NO_PLOT
    assert (out / "table.md").is_file() and not (out / "success.png").exists()


def test_bench_all_runs_every_task_and_its_exit_status_says_one_failed(tmp_path, monkeypatch,
                                                                      capsys):
    ran_in = []

    def task(name, args, out):
        ran_in.append(out)
        return fake_task(name)
    monkeypatch.setattr(cli, "_bench_task", task)
    assert cli.main(["bench", "all", "--validation", "2", "--out", str(tmp_path)]) == 1
    assert ran_in == [tmp_path / cell for _, cell in TASKS]
    result = json.loads((tmp_path / "report.json").read_text())
    assert result["options"]["train"] == "the paper's" and result["options"]["validation"] == 2
    assert [e["status"] for e in result["tasks"]] == ["ok", "ok", "failed", "ok"]
    for name in ("table.md", *summary.FIGURES):
        assert (tmp_path / name).stat().st_size > 0
    out = capsys.readouterr().out
    assert "[3/4] task3 (scrabble-task3)" in out and "3 of 4 tasks ran to their report" in out
    monkeypatch.setattr(cli, "_bench_task", lambda name, args, out: report(dict(TASKS)[name]))
    assert cli.main(["bench", "all", "--out", str(tmp_path / "ok"), "--quiet"]) == 0
