"""``skillcell bench TASK --planners`` (issue 17): which planners run (named, or every one
installed), ``--baselines`` as the old spelling, a failure's kind from its reason, the figures
per planner and task (success, solve time, the policies' training curves), and the planners side
by side from a short Task-1 run: one table beside the paper's figures, a valid report, PNGs."""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

import numpy as np
import pytest
from test_baselines import _report as with_hb_lfd
from test_bench_summary import is_png, report
from test_learned_baselines import _report as with_policies

from skillcell import cli
from skillcell.config import load_cell
from skillcell.errors import SkillcellError
from skillcell.planning import benchmark, comparison, summary
from skillcell.planning.baselines import MLP, NPI
from skillcell.planning.explain import explain_episodes
from skillcell.schema import validate

ALL = ("gtn", "hb-lfd", "hb-mp", "mlp", "npi")
CELL = load_cell(Path(__file__).resolve().parents[1] / "cells" / "scrabble-task1.yaml")


def test_the_planners_named_run_in_table_order_with_the_gtn():
    assert comparison.chosen("npi, gtn,hb-lfd") == ("gtn", "hb-lfd", "npi")
    assert comparison.chosen(",".join(reversed(ALL))) == ALL
    assert comparison.chosen(None, "mlp,hb-lfd") == ("gtn", "hb-lfd", "mlp")   # --baselines
    assert comparison.chosen(None, "gtn") == ("gtn",)
    with pytest.raises(SkillcellError, match=r"--planners: no planner rrt, xgboost \(built: gtn"):
        comparison.chosen("gtn,xgboost,rrt")
    with pytest.raises(SkillcellError, match="must include gtn"):
        comparison.chosen("hb-lfd,mlp")
    with pytest.raises(SkillcellError, match="--baselines: no planner xgboost"):
        comparison.chosen(None, "xgboost")
    with pytest.raises(SkillcellError, match="give one of them"):
        comparison.chosen("gtn", "mlp")


def test_by_default_every_installed_planner_runs(monkeypatch):
    assert comparison.chosen(None) == comparison.installed() == ALL   # the baselines extra is here
    monkeypatch.setitem(sys.modules, "torch", None)   # import torch now fails
    assert comparison.installed() == ("gtn", "hb-lfd", "hb-mp")
    with pytest.raises(SkillcellError, match=r"mlp: the MLP and NPI baselines need PyTorch"):
        comparison.chosen("gtn,mlp")
    monkeypatch.setitem(sys.modules, "ompl.geometric", None)
    assert comparison.installed() == ("gtn", "hb-lfd")


def test_baselines_is_said_to_be_deprecated_and_still_checked(tmp_path, capsys):
    assert cli.main(["bench", "task1", "--baselines", "hb-lfd,xgboost", "--out",
                     str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "--baselines is deprecated: use --planners gtn,NAMES" in err
    assert "--baselines: no planner xgboost" in err and not (tmp_path / "plans.json").exists()


@pytest.mark.parametrize("reason, kind", [
    ("unrecoverable after Pi_St: no edge scores 1e-4 (last: Tr_St unreachable: pose 3)",
     "no option scores"),
    ("no plan from <start> (search 1): no plan within the budget of 200 expanded states",
     "no plan found"),
    ("goal not reached after 5 searches (letter is 3 cm from its goal); last plan left: "
     "Reset departed from its prediction", "searches used up"),
    ("Re_St2Fl could not start: no grasp", "could not start"),
    ("Tr_St unreachable: waypoint 12 out of reach", "out of reach"),
    ("Reset refused: the hand holds letter", "refused"),
    ("Ro_St chosen again after it left the cell as it found it", "stuck"),
    ("no end after 30 skills", "step limit"),
    ("ended with the goal not met: letter is 6.1 cm from its goal", "ended off the goal"),
    ("its worker died on it 2 times, last killed by SIGKILL", "worker died"),
    ("something new", "other"),
])
def test_an_old_report_s_failure_is_counted_by_the_kind_its_reason_says(reason, kind):
    assert comparison.failure_kind({"problem": 0, "reason": reason}) == kind
    assert comparison.failure_kind({"problem": 0, "reason": reason, "kind": "stuck"}) == "stuck"


def cells(text: str) -> dict[str, list[str]]:
    """The rows of the planners' table in ``text`` (printed by bench), by label; ``""`` the
    header."""
    lines = text.split("The planners on the same validation problems:\n")[1].splitlines()
    rows = [re.split(" {2,}", line.strip()) for line in lines[2:] if not line.startswith("  ")]
    header = lines[0].split()
    return {"": header[:header.index("paper")], **{r[0]: r[1:] for r in rows}}


@pytest.mark.slow
def test_a_short_bench_prints_the_planners_side_by_side(tmp_path, capsys):
    policy = pytest.importorskip("skillcell.planning.policy")
    out = tmp_path / "bench"
    assert cli.main(["bench", "task1", "--train", "10", "--validation", "2", "--jobs", "1",
                     "--seed", "1", "--skills", "plugins", "--planners", "gtn,hb-lfd,mlp,npi",
                     "--hb-lfd-expansions", "150", "--out", str(out), "--quiet"]) == 0
    printed = capsys.readouterr().out
    report = json.loads((out / "report.json").read_text())
    validate(report, "bench-report")
    assert report["planners"] == ["gtn", "hb-lfd", "mlp", "npi"]
    assert set(report["baselines"]) == {"hb-lfd", "mlp", "npi"}
    table = cells(printed)
    gtn = json.loads((out / "episodes.json").read_text())
    assert table[""] == ["GTN", "Hb-lfd", "MLP", "NPI"]
    for label in ("learning time", "one decision (median)", "t_V: planning per problem",
                  "t_V: with execution", "planning / GTN's (n both solved)", "success"):
        assert len(table[label]) >= 4, label
    hb = report["baselines"]["hb-lfd"]
    assert hb["budget_expansions"] == 150 and "150 expanded states per problem" in hb["budget_rule"]
    assert table["search budget"][1] == "150 states/problem"
    for name, entry in [("gtn", report), *report["baselines"].items()]:
        label = comparison.LABELS[name]
        column = table[""].index(label)
        assert table["success"][column] == f"{100 * entry['success_rate']:.0f} % of 2"
        failed = {f["problem"] for f in entry["failures"]}
        assert entry["success_rate"] == 1 - len(failed) / 2
        counted = sum(int(row[column]) for key, row in table.items()
                      if key.startswith("failed: ") and row[column] != "–")
        assert counted == len(failed), label
        if name != "gtn":   # on the GTN's problems, each decision its own, explained
            episodes = json.loads((out / f"{name}-episodes.json").read_text())
            assert [e["problem"]["index"] for e in episodes] == [0, 1]
            assert [e["problem"]["goal"] for e in episodes] == [e["problem"]["goal"] for e in gtn]
            assert all(d["planner"] == name for e in episodes for d in e["decisions"])
            assert f"  {name}" in explain_episodes(out / f"{name}-episodes.json")
    for kind in (MLP, NPI):
        entry = report["baselines"][kind]
        assert entry["model"] == f"{kind}.zip" and entry["training"]["samples"] > 10
        assert entry["t_L_s"] > 0 and entry["t_E_ms"]["median"] > 0
        policy.load_policy(out / f"{kind}.zip", CELL, kind)
    assert table["learning time"][2].endswith("epochs)") and table["learning time"][1] == "none"
    text = summary.markdown_table(summary.load([out / "report.json"]))
    assert "|  | GTN | Hb-lfd | MLP | NPI | paper (Sec. VI-C) |" in text
    figures = [out / name for name in (*summary.FIGURES, summary.TRAINING)]
    assert f"wrote {', '.join(map(str, figures))}" in printed
    for path in figures:
        is_png(path)


def test_a_report_without_baselines_prints_no_planners_table():
    assert "The planners" not in benchmark.table(report("scrabble-task1"))
    assert "The planners" not in summary.markdown_table(summary.combine(
        [{"task": "task1", "cell": "scrabble-task1", "status": "ok",
          "report": report("scrabble-task1"), "seconds": 1.0, "paper": None}], {}))


def with_planners(cell: str, history: bool = True) -> dict:
    """A task report with Hb-lfd, MLP and NPI beside the GTN, of the shapes bench writes."""
    made = with_hb_lfd()
    made["cell"] = cell
    made["baselines"].update(with_policies()["baselines"])
    for k, name in enumerate((MLP, NPI)):
        epochs = 40 * (k + 1)
        made["baselines"][name]["training"]["history"] = {
            "loss": list(np.geomspace(1.0, 1e-4, epochs)) if history else [],
            "accuracy": list(np.linspace(0.3, 1.0, epochs)) if history else [],
            "frame_mse": list(np.geomspace(0.1, 1e-5, epochs)) if history else []}
    return made


def task(name: str, cell: str, made: dict | None) -> dict:
    entry = {"task": name, "cell": cell, "seconds": 1.0, "paper": summary.paper_figures(cell)}
    return {**entry, "status": "ok", "report": made} if made else {
        **entry, "status": "failed", "error": "no plans to learn a GTN from"}


def test_the_figures_show_every_planner_per_task_and_the_training_curves(tmp_path):
    tasks = [task("task1", "scrabble-task1", with_planners("scrabble-task1")),
             task("task3", "scrabble-task3", None),
             task("assembly", "assembly", report("assembly"))]   # the GTN alone there
    written = summary.figures(summary.combine(tasks, {}), tmp_path)
    assert [p.name for p in written] == ["success.png", "solve_time.png", "training.png"]
    sizes = [is_png(p) for p in written]
    assert sizes[1][1] > sizes[0][1] > 300 and sizes[2][0] > 1000   # two panels; three plots
    alone = summary.figures(summary.combine(tasks[2:], {}), tmp_path / "alone")
    assert [p.name for p in alone] == ["success.png", "solve_time.png"]
    unrecorded = [task("task1", "scrabble-task1", with_planners("scrabble-task1", False))]
    assert len(summary.figures(summary.combine(unrecorded, {}), tmp_path / "old")) == 2


def test_without_matplotlib_bench_task_warns_naming_the_extra(tmp_path, monkeypatch, capsys):
    (tmp_path / "report.json").write_text(json.dumps(with_planners("scrabble-task1")))
    monkeypatch.setattr(summary, "can_plot", lambda: False)
    cli._bench_figures(tmp_path)
    err = capsys.readouterr().err
    assert "no PNG figures" in err and "pip install 'skillcell[plot]'" in err
    assert not list(tmp_path.glob("*.png"))
