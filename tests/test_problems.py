"""A task's problems: drawn from the cell config under a seed, reproducible one by one, training
and validation disjoint, physically stable when checked in PyBullet DIRECT; the goal test."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from skillcell.config import Placement, build_cell, load_cell
from skillcell.errors import SkillcellError
from skillcell.placement import in_region, stance_of
from skillcell.planning import reach
from skillcell.planning.problems import Problem, draw_problem, generate_problems, unmet
from skillcell.plugins import load_driver

ROOT = Path(__file__).resolve().parents[1]
TASK1 = load_cell(ROOT / "cells" / "scrabble-task1.yaml")
TASK2 = load_cell(ROOT / "cells" / "scrabble-task2.yaml")


def test_problems_follow_the_config_and_are_reproducible_one_by_one():
    problems = generate_problems(TASK1, "training", 30, seed=7)
    stances = set()
    for p in problems:
        for pose in (p.initial["letter"], p.goal["letter"]):
            st = stance_of(TASK1.objects["letter"], pose)
            stances.add(st.name)
            assert in_region(TASK1, TASK1.regions["platform"], pose, p.initial, margin=1e-6)
    assert stances == {"standing", "lying"}
    again = draw_problem(TASK1, "training", 17, seed=7)
    assert all(np.array_equal(again.goal[o], problems[17].goal[o]) for o in again.goal)
    assert Problem.from_dict(problems[3].to_dict()).to_dict() == problems[3].to_dict()


def test_training_and_validation_sets_are_disjoint():
    train = generate_problems(TASK1, "training", 50, seed=0)
    valid = generate_problems(TASK1, "validation", 50, seed=0)
    starts = {tuple(np.round(p.initial["letter"], 9)) for p in train}
    assert not starts & {tuple(np.round(p.initial["letter"], 9)) for p in valid}
    assert len(starts) == 50


def test_an_object_the_goal_does_not_name_stays_where_it_started():
    for p in generate_problems(TASK2, "validation", 5, seed=1):
        assert np.array_equal(p.goal["box"], p.initial["box"])


@pytest.mark.parametrize("name", ["scrabble-task1", "scrabble-task2", "scrabble-task3", "assembly"])
def test_checked_problems_rest_where_they_are(name):
    """Made physical, a problem's states are where the objects rest: placed there again they stay
    (a cap drawn on top of the peg is kept where it slid down to)."""
    cell = load_cell(ROOT / "cells" / f"{name}.yaml")
    driver = load_driver(cell)
    try:
        for p in generate_problems(cell, "training", 3, seed=3, driver=driver):
            for poses in (p.initial, p.goal):
                driver.reset(cell.robot.home, cell.robot.gripper_max, poses)
                driver.step(500)
                assert unmet(cell, driver.state().objects, poses) == []
    finally:
        driver.close()


def test_the_goal_test_names_what_is_off():
    goal = draw_problem(TASK1, "validation", 0, seed=0).goal
    pose = goal["letter"].copy()
    assert unmet(TASK1, {"letter": pose}, goal) == []
    moved = pose + np.r_[0.02, 0, 0, 0, 0, 0, 0]
    assert unmet(TASK1, {"letter": moved}, goal) == ["letter is 2.0 cm from its goal"]
    turned = pose.copy()
    turned[3:] = (Rotation.from_euler("z", 0.3) * Rotation.from_quat(pose[3:])).as_quat()
    assert unmet(TASK1, {"letter": turned}, goal) == ["letter is 17 deg from its goal yaw"]
    tipped = pose.copy()
    tipped[3:] = (Rotation.from_quat(pose[3:]) * Rotation.from_euler("x", 0.8)).as_quat()
    assert "letter is tilted" in unmet(TASK1, {"letter": tipped}, goal)[0]


def test_a_bad_problems_section_is_refused_naming_the_field(tmp_path):
    raw = yaml.safe_load((ROOT / "cells" / "scrabble-task1.yaml").read_text())
    raw["problems"]["goal"] = {"ghost": [{"region": "platform", "stance": "standing"}]}
    with pytest.raises(SkillcellError, match="/problems/goal/ghost"):
        build_cell(raw, tmp_path / "x.yaml")
    raw["problems"]["goal"] = {"letter": [{"region": "platform", "stance": "upside_down"}]}
    with pytest.raises(SkillcellError, match="/problems/goal/letter/0/stance"):
        build_cell(raw, tmp_path / "x.yaml")
    del raw["problems"]
    with pytest.raises(SkillcellError, match="no problems section"):
        draw_problem(build_cell(raw, ROOT / "cells" / "x.yaml"), "training", 0, seed=0)


ASSEMBLY = load_cell(ROOT / "cells" / "assembly.yaml")


def test_assembly_goals_are_what_the_scripts_reach_and_the_others_are_reported():
    problems = generate_problems(ASSEMBLY, "training", 40, seed=3)
    cap = ASSEMBLY.objects["cap"]
    for p in problems:
        start, end = stance_of(cap, p.initial["cap"]), stance_of(cap, p.goal["cap"])
        assert start.name == end.name   # no script re-orients a cap from where the problems put it
        assert abs(start.yaw - end.yaw) < 1e-6   # and none turns it: it keeps its heading
        region = "peg_top" if end.name == "standing" else "pallet_inside"
        assert in_region(ASSEMBLY, ASSEMBLY.regions[region], p.goal["cap"], p.goal, margin=1e-6)
    dropped = [why for p in problems for why in p.unreachable]
    assert dropped and all(why.startswith("cap: no script turns it from") for why in dropped)
    assert Problem.from_dict(problems[0].to_dict()).unreachable == problems[0].unreachable
    lying = next(p for p in problems if stance_of(cap, p.goal["cap"]).name == "lying")
    aside = {**lying.goal, "cap": lying.goal["cap"] + [0.04, 0, 0, 0, 0, 0, 0]}   # Dr_Fl drops it
    why = reach.unreachable(ASSEMBLY, lying.initial, aside,   # at the pallet's middle only
                            {"cap": Placement(("pallet_inside",), "lying")})
    assert why == "cap: no script leaves it lying where the goal has it", why
    assert not any(p.unreachable for p in generate_problems(TASK1, "training", 40, seed=3))


def test_a_cylinder_is_at_its_goal_at_any_heading_a_letter_is_not():
    p = draw_problem(ASSEMBLY, "validation", 0, seed=0)
    turned = {o: pose.copy() for o, pose in p.goal.items()}
    turned["peg"][3:] = Rotation.from_euler("z", 1.3).as_quat()
    assert not [line for line in unmet(ASSEMBLY, turned, p.goal) if line.startswith("peg")]
    q = draw_problem(TASK1, "validation", 0, seed=0)
    letter = q.goal["letter"].copy()
    letter[3:] = (Rotation.from_euler("z", 1.3) * Rotation.from_quat(letter[3:])).as_quat()
    assert "deg from its goal yaw" in " ".join(unmet(TASK1, {"letter": letter}, q.goal))


def test_three_letters_without_room_for_the_last_are_drawn_again():
    """Where the first letters leave no room for the third the problem is drawn again; a region
    that can never hold them all is reported naming it."""
    task3 = load_cell(ROOT / "cells" / "scrabble-task3.yaml")
    redrawn = [p for p in generate_problems(task3, "training", 60, seed=0) if p.redraws]
    assert redrawn, "seed 0 has a problem whose first draw left no room (55)"
    for p in redrawn:
        names = sorted(p.goal)
        for i, a in enumerate(names):
            for b in names[i + 1:]:
                assert np.linalg.norm(p.initial[a][:2] - p.initial[b][:2]) > 0.05
    raw = yaml.safe_load((ROOT / "cells" / "scrabble-task3.yaml").read_text())
    raw["regions"]["platform"] = {"surface": "platform", "x": [0.40, 0.45], "y": [0.10, 0.14]}
    with pytest.raises(SkillcellError, match="no room: cannot place letter_. on region platform"):
        draw_problem(build_cell(raw, ROOT / "cells" / "x.yaml"), "training", 0, seed=0)
