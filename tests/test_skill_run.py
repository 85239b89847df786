"""Skills learned only from the shipped recordings, run on the emulated arm (PyBullet DIRECT) from
new random configurations: the outcome is judged physically, by the observed state afterwards."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from skillcell.config import load_cell
from skillcell.demonstrations import read_demonstrations
from skillcell.execution.motion import MotionPath
from skillcell.execution.runner import NoReference, cartesian, choose_reference, run_skill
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
    poses = sample_placements(rng, CELL, CELL.skill("Pi_St").setup(0).start)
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


@pytest.mark.parametrize("skill, free, seed", [("Ro_St", {"yaw": [2.0]}, 11), ("Re_St2Fl", {}, 12)])
def test_shipped_bundles_run_with_their_learned_prerequisites(skill, free, seed):
    """From a new random start, the prerequisite (a learned pick) and the skill, both from their
    shipped bundles: a held letter is turned to the yaw asked for, a side-picked one laid down."""
    from skillcell.execution.trial import try_skill
    from skillcell.placement import wrap
    from skillcell.plugins import load_skill

    driver = load_driver(CELL)
    try:
        outcomes = try_skill(CELL, skill, MotionPath(CELL.robot, driver),
                             lambda s: load_skill(s, cell=CELL.name), free=free, seed=seed)
    finally:
        driver.close()
    assert [o.unreachable for o in outcomes] == [None, None]
    assert outcomes[0].confidence > 0.5 and outcomes[1].confidence > 0.5   # each applied where it applies
    end = outcomes[-1].observed
    stance = stance_of(CELL.objects["letter"], end.objects["letter"])
    if skill == "Ro_St":
        assert end.grasped and stance.name == "standing" and abs(wrap(stance.yaw - 2.0)) < np.radians(10)
    else:
        assert not end.grasped and stance.name == "lying"
    for cm, deg in outcomes[-1].effect_errors(("letter",)).values():
        assert cm < 2 and deg < 10


def test_a_skill_takes_the_first_valid_reference_the_arm_reaches_with_room_enough(rig):
    """choose_reference: references ``valid`` rejects are never taken (none left: NoReference);
    among those the arm reaches, the first whose ``room`` is ``enough``, else the roomiest (of
    those solved within ``solves``, when bounded)."""
    driver, motion, _ = rig
    model = learn_trajectory(read_demonstrations(RECORDING, skill="Pi_St"), ee_symmetry=2, seed=0)
    rng = np.random.default_rng(1004)
    driver.reset(CELL.robot.home, CELL.robot.gripper_max,
                 sample_placements(rng, CELL, CELL.skill("Pi_St").setup(0).start))
    state = driver.state()
    x_now, frames = np.r_[state.ee, state.gripper_command], {"robot": CELL.robot.base,
                                                             "letter": state.objects["letter"]}
    refs = list(model.references(x_now, frames, holding=False))
    assert len(refs) >= 2                                     # the gripper's two variants at least
    solved = [motion.solve(cartesian(x, model.dt, CELL.robot.gripper_max), state.joints) for x in refs[:2]]

    def choose(**kw):
        return choose_reference(model, motion, x_now, state.joints, frames, holding=False, **kw)

    first, room = choose()
    assert room == np.inf and np.array_equal(first.joints, solved[0].joints)
    seen = []
    second, room = choose(room=lambda joints, x: seen.append(x) or float(len(seen)), enough=2.0)
    assert room == 2.0 and np.array_equal(second.joints, solved[1].joints)
    assert np.array_equal(seen[1], refs[1])
    assert len(seen) == 2                                     # none solved after one with room enough
    seen.clear()
    roomiest, room = choose(room=lambda joints, x: seen.append(x) or [0.1, 0.3, 0.2][min(len(seen), 3) - 1],
                            enough=1.0)
    assert room == 0.3 and np.array_equal(roomiest.joints, solved[1].joints)
    seen.clear()
    bounded, room = choose(room=lambda joints, x: seen.append(x) or 0.1, enough=1.0, solves=1)
    assert len(seen) == 1 and room == 0.1 and np.array_equal(bounded.joints, solved[0].joints)
    other, room = choose(valid=lambda x: not np.array_equal(x, refs[0]))
    assert room == np.inf and np.array_equal(other.joints, solved[1].joints)
    with pytest.raises(NoReference, match="no reference of Pi_St"):
        choose(valid=lambda x: False)
