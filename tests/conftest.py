"""Shared test setup: the tools folder (teleoperator, demonstrator) is importable; a Task-1 GTN
file for the tests that run a kernel."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))


def pytest_collection_modifyitems(items) -> None:
    """Real-time tests share one pytest-xdist worker, one after another (a second one beside it
    would take the CPU its control loop needs), and so do the Ray tests (one instance at a time)."""
    for item in items:
        for mark in ("realtime", "ray"):
            if item.get_closest_marker(mark):
                item.add_marker(pytest.mark.xdist_group(mark))


@pytest.fixture(scope="session")
def task1_gtn_file(tmp_path_factory) -> Path:
    """A Task-1 GTN learned from 60 training plans (seed 11), saved as a file."""
    from skillcell.config import load_cell
    from skillcell.planning.dataset import generate
    from skillcell.planning.gtn import learn_gtn
    from skillcell.planning.problems import generate_problems
    from skillcell.plugins import load_skills
    cell = load_cell(Path(__file__).resolve().parents[1] / "cells" / "scrabble-task1.yaml")
    bundles = load_skills(cell)
    data, _ = generate(cell, bundles, generate_problems(cell, "training", 60, seed=11), seed=11, jobs=2,
                       progress=False)
    return learn_gtn(cell, data.plans).save(tmp_path_factory.mktemp("gtn") / "gtn.json")
