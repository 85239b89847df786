"""tools/learning_curve.py on Task-1 at toy sizes: one dataset per seed, a GTN per plan count
learned from that dataset's first plans, each validated; the points, the table and the figure."""

from __future__ import annotations

import json

import learning_curve  # tools/, importable through conftest
import pytest

from skillcell.config import load_cell
from skillcell.planning.dataset import load_dataset
from skillcell.planning.gtn import load_gtn
from skillcell.shipped import cell_path

CELL = load_cell(cell_path("task1"))


@pytest.mark.slow
def test_a_learning_curve_learns_each_gtn_from_the_first_plans_of_one_dataset(tmp_path, capsys):
    out = tmp_path / "curve"
    assert learning_curve.main(["task1", "--plans", "2,5", "--no-paper-size", "--seeds", "1",
                                "--validation", "2", "--jobs", "1", "--out", str(out)]) == 0
    curve = json.loads((out / "curve.json").read_text())
    assert [(p["seed"], p["plans"], p["validation"]) for p in curve["points"]] == [
        (1, 2, 2), (1, 5, 2)]
    dataset = load_dataset(out / "seed-1" / "plans.json", CELL)
    assert len(dataset.solved) == 7   # 1.3 problems per plan wanted
    for point in curve["points"]:
        gtn = load_gtn(out / "seed-1" / f"gtn-{point['plans']}.json", CELL)
        first = {p.skills for _, p in dataset.plans[:point["plans"]]}
        assert set(gtn.plans) == first and gtn.provenance["plans"] == point["plans"]
        assert (point["nodes"], point["tpgmms"]) == (len(gtn.nodes), gtn.n_tpgmms)
        assert point["success_rate"] == 1 - len(point["failures"]) / 2
    printed = capsys.readouterr().out
    assert "| plans | success (mean) | min - max |" in printed
    assert f"| 5 | {100 * curve['points'][1]['success_rate']:.0f} % |" in printed
    assert (out / "curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
