"""Plugins through entry points alone: a third party's distribution (tests/thirdparty), installed
with pip into a folder of its own, is found by ``skillcell plugins``; its broken entry point is
reported with its distribution and error while everything else loads; a hook that raises is
reported and the other hooks still run; and every built-in planner provides the contract of
its role (``skillcell.planning.planner``)."""

from __future__ import annotations

import inspect
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from skillcell.config import load_cell
from skillcell.hookspecs import hookimpl
from skillcell.planning import comparison
from skillcell.planning.planner import (
    MotionPlanner,
    OnlinePlanner,
    PolicyPlanner,
    SearchPlanner,
)
from skillcell.plugins import PLANNERS, Hooks, inventory, load, load_planner, load_skills

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "tests" / "thirdparty" / "skillcell-example"


def install_example(target: Path, scratch: Path) -> Path:
    """pip-install the example distribution into ``target`` (from a copy, so that the build
    leaves nothing in the repository); the folder to put on PYTHONPATH."""
    source = scratch / "skillcell-example"
    shutil.copytree(EXAMPLE, source)
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(target),
                    str(source)], check=True, capture_output=True, text=True)
    return target


@pytest.fixture(scope="module")
def example(tmp_path_factory) -> Path:
    return install_example(tmp_path_factory.mktemp("site"), tmp_path_factory.mktemp("build"))


def with_path(folder: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(folder), env.get("PYTHONPATH", "")])
    return env


def test_third_party_plugins_are_found_and_the_broken_one_reported(example):
    out = subprocess.run([sys.executable, "-m", "skillcell", "plugins", "--json"], env=with_path(example),
                         check=True, capture_output=True, text=True).stdout
    records = {(r["group"], r["name"]): r for r in json.loads(out)}
    skill = records[("skillcell.skills", "example.Pi_St")]
    assert skill["loaded"] and skill["distribution"] == "skillcell-example 0.1.0"
    hooks = records[("skillcell.plugins", "example-log")]
    assert hooks["loaded"]
    broken = records[("skillcell.plugins", "example-broken")]
    assert not broken["loaded"]
    assert broken["distribution"] == "skillcell-example 0.1.0"
    assert "ModuleNotFoundError" in broken["error"] and "skillcell_example.missing" in broken["error"]
    # the rest still load: every built-in plugin of every group
    built_in = [r for r in records.values() if r["distribution"].startswith("skillcell ")]
    assert {r["group"] for r in built_in} >= {"skillcell.skills", "skillcell.planners", "skillcell.drivers"}
    assert all(r["loaded"] for r in built_in)


def test_plugins_table_names_the_failure(example):
    out = subprocess.run([sys.executable, "-m", "skillcell", "plugins"], env=with_path(example),
                         check=True, capture_output=True, text=True).stdout
    line = next(ln for ln in out.splitlines() if "example-broken" in ln)
    assert "FAILED" in line and "ModuleNotFoundError" in line
    assert out.strip().splitlines()[-1].endswith("1 failed to load")


def test_without_the_example_nothing_fails():
    records = inventory()
    assert records and all(r.loaded for r in records)
    assert not any(r.name.startswith("example") for r in records)


def test_a_hook_that_raises_does_not_stop_the_others():
    calls = []

    class Broken:
        @hookimpl
        def skillcell_skill_started(self, skill):
            raise ValueError("boom")

    class Counting:
        @hookimpl
        def skillcell_skill_started(self, cell, skill, free):
            calls.append((cell, skill, free))

    hooks = Hooks()
    hooks.register(Broken(), "broken")
    hooks.register(Counting(), "counting")
    hooks.call("skill_started", cell="c", skill="Pi_St", free={})
    hooks.call("skill_started", cell="c", skill="Tr_St", free={"target": [0.0, 0.0, 0.0]})
    assert calls == [("c", "Pi_St", {}), ("c", "Tr_St", {"target": [0.0, 0.0, 0.0]})]
    assert len(hooks.errors) == 2 and "'broken'" in hooks.errors[0] and "ValueError: boom" in hooks.errors[0]


ROLES = {"hybrid-search": SearchPlanner, "gtn": OnlinePlanner, "hb-mp": MotionPlanner,
         "mlp": PolicyPlanner, "npi": PolicyPlanner}   # the built-in planners, by their contract
SHAPES = (SearchPlanner, MotionPlanner, OnlinePlanner)   # a policy planner's is an online one's


def provides(planner: object, protocol: type) -> bool:
    """Whether ``planner`` has every member of ``protocol``, each of its methods taking every
    parameter of the protocol's by name (which ``isinstance`` does not check)."""
    methods = {n: f for n, f in vars(protocol).items()
               if inspect.isfunction(f) and not n.startswith("_")}
    if not all(hasattr(planner, n) for n in [*methods, *protocol.__annotations__]):
        return False
    for name, method in methods.items():
        wanted = list(inspect.signature(method).parameters)[1:]   # but self
        given = inspect.signature(getattr(planner, name)).parameters
        if not all(w in given for w in wanted):
            return False
    return True


@pytest.mark.parametrize("name", ROLES)
def test_each_built_in_planner_provides_the_contract_of_its_role(name):
    if name not in comparison.installed() and name in comparison.NEEDS:
        pytest.skip(f"{name} needs the baselines extra")
    cell = load_cell(ROOT / "cells" / "scrabble-task1.yaml")
    planner = load(PLANNERS, name)(cell, load_skills(cell))
    try:
        assert isinstance(planner, ROLES[name]) and provides(planner, ROLES[name])
        assert [provides(planner, shape) for shape in SHAPES].count(True) == 1
    finally:
        if isinstance(planner, MotionPlanner):
            planner.close()


def test_the_cell_s_planner_of_each_role_provides_its_contract():
    cell = load_cell(ROOT / "cells" / "scrabble-task1.yaml")
    bundles = load_skills(cell)
    assert provides(load_planner(cell, "search", bundles), SearchPlanner)
    assert provides(load_planner(cell, "online", bundles), OnlinePlanner)
