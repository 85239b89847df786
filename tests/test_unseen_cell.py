"""The planners on a cell the project does not ship (``tools/bench_unseen.py``'s wide-long-foot):
a wider platform (so its edge, and the places at the edge where the letter is re-oriented, move)
and another letter shape (a taller stem and a longer foot, so every grasp moves). Its skills are
demonstrated by the teleoperator and learned here; the hybrid search and the GTN then run on it
unchanged."""

from __future__ import annotations

from pathlib import Path

import bench_unseen  # tools/, importable through conftest
import demonstrate
import pytest
import yaml

from skillcell.config import load_cell
from skillcell.planning.dataset import generate
from skillcell.planning.gtn import END, START, distinct_plans, learn_gtn
from skillcell.planning.problems import generate_problems
from skillcell.skills.bundle import load_bundle
from skillcell.skills.library import learn_recordings

ROOT = Path(__file__).resolve().parents[1]


def unseen_config(path: Path) -> Path:
    """``tools/bench_unseen.py``'s wide-long-foot workstation, with fewer demonstrations than the
    shipped cells to keep the test short."""
    raw = yaml.safe_load(bench_unseen.write_config("wide-long-foot", path).read_text())
    for skill in raw["skills"]:
        skill["demo"]["count"] = 24 if skill["name"] == "Reset" else 10
    path.write_text(yaml.safe_dump(raw, sort_keys=False))
    return path


@pytest.fixture(scope="module")
def unseen(tmp_path_factory):
    root = tmp_path_factory.mktemp("unseen")
    config = unseen_config(root / "cell.yaml")
    recording = root / "demos.mcap"
    assert demonstrate.main([str(config), "--out", str(recording), "--jobs", "2"]) == 0
    cell = load_cell(config)
    learned = learn_recordings([recording], root / "skills", ee_symmetry=cell.robot.ee_symmetry)
    return cell, {b.name: load_bundle(b) for b in learned}


def test_search_and_gtn_run_unchanged_on_an_unseen_cell(unseen):
    cell, bundles = unseen
    data, _ = generate(cell, bundles, generate_problems(cell, "training", 30, seed=5), seed=5, jobs=2,
                       progress=False)
    plans = data.plans
    assert len(plans) >= 27, [s.reason for s in data.solved if s.plan is None]
    assert any("Re_St2Fl" in p.skills for _, p in plans) and any("Re_Fl2St" in p.skills for _, p in plans)
    edge_y = [s.frames["target"][1] for _, p in plans for s in p.steps
              if s.skill == "Tr_St" and "Pi_Si" in p.skills[p.skills.index("Tr_St"):]]
    assert edge_y and all(-0.22 < y < -0.20 for y in edge_y), edge_y   # the new edge, not the shipped one
    gtn = learn_gtn(cell, plans)
    assert gtn.plans == distinct_plans(plans) and {START, END} <= set(gtn.nodes)
    agree = total = 0
    for problem, plan in plans:
        node = START
        states = [plan.initial] + [s.state for s in plan.steps]
        for state, want in zip(states, [*plan.skills, END], strict=True):
            agree += gtn.decide(node, state, problem.goal).skill == want
            total += 1
            node = want
    assert agree >= 0.95 * total, (agree, total)
