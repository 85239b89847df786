"""Noisy, late perception of the emulated cell (PyBullet DIRECT): off by default and then the
driver itself; on, it moves and turns only the object poses, with the configured spread, the same
for the same reset; its latency shows the poses of the past; bad settings are refused by field;
the benchmark judges an episode on the true state behind it."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from skillcell.cli import perception_options
from skillcell.config import Perception, load_cell, with_perception
from skillcell.errors import SkillcellError
from skillcell.execution.motion import MotionPath
from skillcell.execution.perception import Perceived, perceived
from skillcell.placement import home_placements
from skillcell.planning import benchmark
from skillcell.planning.online import Episode
from skillcell.planning.problems import Problem
from skillcell.plugins import load_driver

ROOT = Path(__file__).resolve().parents[1]
TASK1 = ROOT / "cells" / "scrabble-task1.yaml"
CELL = load_cell(TASK1)
NOISE = Perception(position_noise=0.003, angle_noise=math.radians(2.0))


@pytest.fixture(scope="module")
def driver():
    d = load_driver(CELL)
    try:
        yield d
    finally:
        d.close()


def at_home(driver, **objects):
    poses = home_placements(CELL) | objects
    driver.reset(CELL.robot.home, CELL.robot.gripper_max, poses)
    return poses


def run(driver, cycles: int) -> list:
    """The states over ``cycles`` control cycles from the home state, the arm told to move."""
    at_home(driver)
    driver.command(np.asarray(CELL.robot.home) + 0.05, 0.02)
    states = []
    for _ in range(cycles):
        driver.step()
        states.append(driver.state())
    return states


def test_perception_is_exact_by_default_and_then_the_driver_itself(driver):
    assert CELL.driver.perception == Perception() and CELL.driver.perception.exact()
    assert perceived(driver, CELL.driver.perception) is driver


def test_an_exact_perception_passes_every_state_on_unchanged(driver):
    before = run(driver, 50)
    after = run(Perceived(driver, Perception()), 50)
    for a, b in zip(before, after, strict=True):
        assert a.t - before[0].t == pytest.approx(b.t - after[0].t)
        for x, y in ((a.joints, b.joints), (a.ee, b.ee), (a.gripper, b.gripper),
                     (a.gripper_command, b.gripper_command), (a.grasped, b.grasped)):
            assert np.array_equal(x, y)
        assert all(np.array_equal(a.objects[o], b.objects[o]) for o in a.objects)


def test_noise_moves_and_turns_object_poses_with_its_spread_and_leaves_the_arm_alone(driver):
    seen = Perceived(driver, NOISE)
    at_home(seen)
    shifts, turns = [], []
    for _ in range(600):
        seen.step()
        looked, true = seen.state(), seen.truth()
        for x, y in ((looked.joints, true.joints), (looked.ee, true.ee)):
            assert np.array_equal(x, y)
        assert looked.gripper == true.gripper and looked.grasped == true.grasped
        pose, truth = looked.objects["letter"], true.objects["letter"]
        assert pose[6] >= 0 and np.linalg.norm(pose[3:]) == pytest.approx(1.0)
        shifts.append(pose[:3] - truth[:3])
        turn = Rotation.from_quat(pose[3:]) * Rotation.from_quat(truth[3:]).inv()
        turns.append(turn.as_rotvec())
    shifts, turns = np.array(shifts), np.array(turns)   # (600, 3) m, rad per world axis
    assert np.allclose(shifts.std(axis=0), NOISE.position_noise, rtol=0.15)
    assert np.allclose(turns.std(axis=0), NOISE.angle_noise, rtol=0.15)
    assert np.all(np.abs(shifts.mean(axis=0)) < 0.2 * NOISE.position_noise)
    assert np.all(np.abs(turns.mean(axis=0)) < 0.2 * NOISE.angle_noise)


def test_two_looks_in_one_cycle_see_the_same_and_a_reset_sees_the_same_noise(driver):
    seen = Perceived(driver, NOISE)

    def looks():
        at_home(seen)
        out = []
        for _ in range(5):
            seen.step()
            first = seen.state().objects["letter"]
            assert np.array_equal(first, seen.state().objects["letter"])
            out.append(first)
        return np.array(out)

    once = looks()
    assert np.array_equal(once, looks())
    assert len({tuple(p) for p in once}) == 5   # a new look each cycle
    other = Perceived(driver, Perception(NOISE.position_noise, NOISE.angle_noise, seed=1))
    seen = other
    assert not np.allclose(once, looks())


def test_latency_shows_the_poses_of_the_past(driver):
    seen = Perceived(driver, Perception(latency=0.03))
    assert seen.lag == 30   # control cycles at 1000 Hz
    dropped = home_placements(CELL)["letter"] + np.r_[0, 0, 0.05, 0, 0, 0, 0]
    at_home(seen, letter=dropped)
    start = seen.truth().objects["letter"]
    looked, true = [], []
    for _ in range(120):   # the letter falls 5 cm and lands
        seen.step()
        looked.append(seen.state().objects["letter"])
        true.append(seen.truth().objects["letter"])
    looked, true = np.array(looked), np.array(true)
    assert true[0, 2] - true[-1, 2] > 0.04
    assert np.array_equal(looked[:30], np.tile(start, (30, 1)))   # none older since the reset
    assert np.array_equal(looked[30:], true[:-30])


def test_a_move_by_hand_is_seen_after_the_latency(driver):
    seen = Perceived(driver, Perception(latency=0.01))
    start = at_home(seen)["letter"]
    moved = start + np.r_[0.05, 0, 0, 0, 0, 0, 0]
    seen.move_object("letter", moved)
    for k in range(13):   # seen as the next cycle leaves it, 10 cycles late
        looked = seen.state().objects["letter"][:3]
        assert np.allclose(looked, (start if k <= 10 else moved)[:3], atol=2e-3), k
        seen.step()


@pytest.mark.parametrize("section, field, value", [
    ("{position_noise: -0.001}", "/driver/perception/position_noise", -0.001),
    ("{angle_noise: 2}", "/driver/perception/angle_noise", 2),
    ("{latency: 5}", "/driver/perception/latency", 5),
    ("{seed: 1.5}", "/driver/perception/seed", 1.5),
    ("{noise: 0.003}", "/driver/perception", None),
])
def test_a_bad_perception_section_is_refused_naming_file_field_and_value(tmp_path, section, field,
                                                                         value):
    text = TASK1.read_text().replace("solver_iterations: 20}",
                                     f"solver_iterations: 20, perception: {section}}}")
    path = tmp_path / "cell.yaml"
    path.write_text(text)
    with pytest.raises(SkillcellError) as info:
        load_cell(path)
    assert info.value.path == str(path) and info.value.field == field
    assert info.value.value == value


def test_a_perception_section_is_read_in_si_units(tmp_path):
    text = TASK1.read_text().replace(
        "solver_iterations: 20}",
        "solver_iterations: 20, perception: {position_noise: 0.003, angle_noise: 0.035, "
        "latency: 0.03, seed: 7}}")
    path = tmp_path / "cell.yaml"
    path.write_text(text)
    assert load_cell(path).driver.perception == Perception(0.003, 0.035, 0.03, 7)


def test_bench_options_give_a_perception_and_bad_ones_are_refused_naming_the_option():
    raw = perception_options("3,2", "30")
    cell = with_perception(CELL, raw, "--perception-noise")
    assert cell.driver.perception == Perception(0.003, math.radians(2), 0.03)
    assert cell.driver.perception.describe() == "3 mm, 2 deg, 30 ms"
    assert with_perception(CELL, {}, "x") == CELL
    for noise, latency, field in (("3", None, "--perception-noise"),
                                  ("3,x", None, "--perception-noise"),
                                  (None, "1,2", "--perception-latency")):
        with pytest.raises(SkillcellError) as info:
            perception_options(noise, latency)
        assert info.value.field == field and info.value.value == (noise or latency)
    with pytest.raises(SkillcellError) as info:
        with_perception(CELL, perception_options("-1,0", None), "--perception-noise")
    assert info.value.path == "--perception-noise" and info.value.field == "/position_noise"


def test_the_benchmark_judges_a_success_on_the_true_state(driver):
    seen = Perceived(driver, NOISE)
    motion = MotionPath.for_cell(CELL, seen)
    start = at_home(seen)
    seen.step(10)
    true = seen.truth().objects

    def episode(goal):
        return Episode(Problem("validation", 0, 4, start, goal), True, None)

    there = benchmark.judged(CELL, motion, episode(true))
    assert there.success and there.observed_success and there.reason is None
    off = {"letter": true["letter"] + np.r_[0.05, 0, 0, 0, 0, 0, 0]}
    missed = benchmark.judged(CELL, motion, episode(off))
    assert not missed.success and missed.observed_success
    assert missed.reason.startswith(benchmark.NOT_IN_TRUTH) and "5.0 cm" in missed.reason
    assert Episode.from_dict(missed.to_dict()).observed_success is True
    exact = benchmark.judged(CELL, MotionPath.for_cell(CELL, driver), episode(off))
    assert exact.success and exact.observed_success is None
    assert "observed_success" not in exact.to_dict()


@pytest.mark.slow
def test_validation_through_a_noisy_perception_keeps_both_verdicts(task1_gtn_file):
    from skillcell.planning.executors import ProcessExecutor
    from skillcell.plugins import load_skills
    cell = with_perception(CELL, perception_options("3,2", "30"), "test")
    fan = benchmark.Fan(ProcessExecutor(1), None, progress=False)
    episodes = benchmark._run_validation(cell, task1_gtn_file, load_skills(cell), 2, 4, fan)
    assert all(e.observed_success is not None for e in episodes)
    assert all(e.observed_success or not e.success for e in episodes)
    exact = benchmark._run_validation(CELL, task1_gtn_file, load_skills(CELL), 1, 4, fan)
    assert exact[0].observed_success is None
    assert [e.problem.initial["letter"].tolist() for e in episodes[:1]] == \
        [e.problem.initial["letter"].tolist() for e in exact]   # drawn on the true cell


def test_the_noise_table_counts_successes_seen_and_true_and_failures_by_kind():
    import bench_perception

    problem = Problem("validation", 0, 4, {}, {})
    episodes = [Episode(problem, True, None, observed_success=True),
                Episode(problem, False, f"{benchmark.NOT_IN_TRUTH}: letter 2.0 cm from its goal",
                        observed_success=True),
                Episode(problem, False, "unrecoverable after Pi_Fl: no edge out of Pi_Fl scores",
                        observed_success=False),
                Episode(problem, False, "no end after 30 decisions (30 skills)",
                        observed_success=False)]
    row = bench_perception.row("3mm-2deg", NOISE, episodes)
    assert (row["success"], row["observed_success"], row["problems"]) == (1, 2, 4)
    assert row["failures"] == {"seen solved, not true": 1, "unrecoverable": 1, "step limit": 1}
    text = bench_perception.table([row], markdown=True).splitlines()
    assert text[2] == ("| 3, 2 | 0 | 1 of 4 | 2 of 4 | seen solved, not true 1, step limit 1, "
                       "unrecoverable 1 |")
    names = [n for n, _ in bench_perception.settings([0, 3], [[3, 2, 30]])]
    assert names == ["0mm-0deg", "3mm-3deg", "3mm-2deg-30ms"]
