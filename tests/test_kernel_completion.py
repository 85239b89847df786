"""A kernel that completes by search where its GTN stops, and learns the plan it completed: the
kernel and a driver node in this process on loopback zenoh sessions, the emulated Task-1 arm in
real time (PyBullet DIRECT). Its GTN is learned from plans that keep the letter's stance, so a
goal that turns the letter over is beyond it; the search completes that goal, the GTN file is
rewritten with the plan, and the same goal from the same start is then the GTN's alone."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from loopback import task1_on_free_port, wait_for

from skillcell.bus.driver_node import DriverNode
from skillcell.bus.session import open_session
from skillcell.config import load_cell
from skillcell.errors import SkillcellError
from skillcell.kernel import Kernel
from skillcell.operate import kernel_completion
from skillcell.placement import stance_of
from skillcell.planning.dataset import generate, load_dataset
from skillcell.planning.gtn import load_gtn
from skillcell.planning.problems import draw_problem, generate_problems
from skillcell.plugins import load_driver, load_planner, load_skills

pytestmark = [pytest.mark.slow, pytest.mark.realtime]
GOAL_S = 300.0   # s of real time a goal may take, the search's included
ATTEMPTS = 3     # goals sent for one the search completes to the goal


def _turns(cell, problem) -> bool:
    letter = cell.objects["letter"]
    return (stance_of(letter, problem.initial["letter"]).name
            != stance_of(letter, problem.goal["letter"]).name)


class Driver:
    """A driver node on its own session and thread, over ``device``, until :meth:`close`."""

    def __init__(self, cell, device) -> None:
        self.session = open_session(cell, "driver")
        self.node = DriverNode(cell, device, self.session)
        self.loop = threading.Thread(target=self.node.run, daemon=True)
        self.loop.start()

    def close(self) -> None:
        self.node.close()
        self.loop.join(timeout=5)
        self.node.undeclare()
        self.session.close()


@pytest.fixture(scope="module")
def learned(tmp_path_factory):
    """A cell on a free port and its GTN file beside its training plans, as bench writes them."""
    tmp = tmp_path_factory.mktemp("kernel-completion")
    cell = load_cell(task1_on_free_port(tmp))
    bundles = load_skills(cell)
    problems = [p for p in generate_problems(cell, "training", 16, seed=3) if not _turns(cell, p)]
    data, _ = generate(cell, bundles, problems[:6], seed=3, jobs=1, progress=False)
    data.save(tmp / "plans.json")
    gtn = load_planner(cell, "online", bundles).learn(data.plans, {"dataset": "plans.json"})
    return cell, bundles, gtn.save(tmp / "gtn.json")


def test_the_kernel_completes_learns_and_then_reaches_the_same_goal_alone(learned):
    cell, bundles, path = learned
    device = load_driver(cell, gui=False)
    letter = cell.objects["letter"]
    problem = next(p for k in range(20)   # a letter lying, to stand: a shorter plan to complete
                   if _turns(cell, p := draw_problem(cell, "validation", k, 7, device))
                   and stance_of(letter, p.initial["letter"]).name == "lying")
    completion = kernel_completion(cell, load_gtn(path, cell), path, bundles, 10.0, learn=True)
    session = open_session(cell, "kernel")
    kernel = Kernel(cell, session, load_gtn(path, cell), bundles, completion=completion)

    def run(gid: str) -> dict:
        """The goal pursued from the problem's start, the driver restarted for it."""
        device.reset(cell.robot.home, cell.robot.gripper_max, problem.initial)
        driver = Driver(cell, device)
        try:
            wait_for(lambda: kernel.driver_status == "alive", 30, "driver")
            kernel.submit(gid, problem.goal, "test")
            return wait_for(lambda: (kernel.last_result or {}).get("goal") == gid
                            and kernel.last_result, GOAL_S, f"the result of {gid}")
        finally:
            driver.close()
            wait_for(lambda: kernel.driver_status != "alive", 30, "the driver gone")

    try:
        tries = []   # the real-time arm does not repeat a motion exactly: a completion may fail
        while not (tries and tries[-1]["reached"]) and len(tries) < ATTEMPTS:
            tries.append(run(f"turn-{len(tries)}"))
        again = run("again")
    finally:
        kernel.close()
        session.close()
        device.close()
    assert tries[-1]["reached"] and tries[-1]["completed"], tries   # by the search
    assert again["reached"] and not again["completed"], again["reason"]
    gtn = load_gtn(path, cell)   # rewritten with the plan completed
    [online] = gtn.provenance["online_plans"]
    assert online["split"] == "bus" and tuple(online["skills"]) in gtn.plans
    kept = load_dataset(path.with_name("gtn-online-plans.json"), cell)
    assert [p.skills for _, p in kept.plans] == [tuple(online["skills"])]
    assert np.allclose(kept.plans[0][0].goal["letter"], problem.goal["letter"])
    assert kernel.gtn.plans == gtn.plans


def test_learning_needs_the_completion_and_the_training_plans(learned, tmp_path):
    cell, bundles, path = learned
    gtn = load_gtn(path, cell)
    with pytest.raises(SkillcellError, match="needs the completion"):
        kernel_completion(cell, gtn, path, bundles, None, learn=True)
    alone = tmp_path / "gtn.json"
    alone.write_bytes(path.read_bytes())   # no plans.json beside it
    with pytest.raises(SkillcellError, match="training plans") as e:
        kernel_completion(cell, gtn, alone, bundles, 10.0, learn=True)
    assert e.value.field == "/provenance/dataset" and e.value.path == str(alone)
    assert kernel_completion(cell, gtn, alone, bundles, 10.0, learn=False).learning is None
    assert kernel_completion(cell, gtn, alone, bundles, None, learn=False) is None
