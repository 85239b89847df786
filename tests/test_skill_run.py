"""Skills learned only from the shipped recordings, run on the emulated arm (PyBullet DIRECT) from
new random configurations: the outcome is judged physically, by the observed state afterwards."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from skillcell.config import load_cell
from skillcell.demonstrations import read_demonstrations
from skillcell.execution.motion import MotionPath
from skillcell.execution.runner import run_skill
from skillcell.placement import region_to_world, rest_pose, sample_placements, stance_of
from skillcell.plugins import load_driver
from skillcell.skills.trajectory import learn_trajectory

ROOT = Path(__file__).resolve().parents[1]
CELL = load_cell(ROOT / "cells" / "scrabble-task1.yaml")
RECORDING = ROOT / "cells" / "demos" / "scrabble-task1.mcap"
NEW_SEEDS = (1001, 1002, 1003)   # demonstrations were drawn with other seeds


@pytest.fixture(scope="module")
def rig():
    driver = load_driver(CELL)
    models = {s: learn_trajectory(read_demonstrations(RECORDING, skill=s), seed=0)
              for s in ("Pi_St", "Tr_St")}
    try:
        yield driver, MotionPath(CELL.robot, driver), models
    finally:
        driver.close()


@pytest.mark.parametrize("seed", NEW_SEEDS)
def test_a_learned_pick_and_place_reproduces_on_a_new_configuration(rig, seed):
    driver, motion, models = rig
    rng = np.random.default_rng(seed)
    poses = sample_placements(rng, CELL, CELL.skill("Pi_St").start)
    driver.reset(CELL.robot.home, CELL.robot.gripper_max, poses)
    driver.step(300)
    robot = CELL.robot.base
    letter = CELL.objects["letter"]

    start = driver.state()
    run_skill(models["Pi_St"], motion, {"robot": robot, "letter": start.objects["letter"]})
    driver.step(200)
    picked = driver.state()
    assert picked.grasped and np.linalg.norm(picked.ee[:3] - picked.objects["letter"][:3]) < 0.1
    assert picked.objects["letter"][2] > start.objects["letter"][2] + 0.05

    region = CELL.regions["platform"]
    point = region_to_world(CELL, region, np.array([rng.uniform(*region.x), rng.uniform(*region.y)]), {})
    held = stance_of(letter, picked.objects["letter"])
    target = rest_pose(letter, point, held.name, held.yaw)
    run_skill(models["Tr_St"], motion, {"robot": robot, "letter": picked.objects["letter"], "target": target})
    driver.step(300)
    placed = driver.state()
    assert not placed.grasped
    assert np.linalg.norm(placed.objects["letter"][:2] - target[:2]) < 0.015
    assert stance_of(letter, placed.objects["letter"]).name == "standing"
