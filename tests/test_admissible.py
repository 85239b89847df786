"""What the geometry forbids whatever the skill models say: moving an object another rests on,
putting one down into another (Task-3's letters, stacked)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from skillcell.config import load_cell
from skillcell.placement import home_placements, rest_pose, surface_height
from skillcell.planning.admissible import (
    clear_target,
    movable,
    moved_objects,
    needless,
    onto_surface,
    refusal,
    target_refusal,
)
from skillcell.planning.online import current_stage, worth_moving
from skillcell.state import CellState

ROOT = Path(__file__).resolve().parents[1]
TASK3 = load_cell(ROOT / "cells" / "scrabble-task3.yaml")


def _state(poses: dict[str, np.ndarray], holding: str | None = None) -> CellState:
    """The hand at 0.5 m, empty; or at the object ``holding``, holding it."""
    if holding is None:
        return CellState(0.0, np.zeros(7), np.r_[0.3, 0, 0.5, 1, 0, 0, 0], 0.08, 0.08, False,
                         poses)
    ee = np.r_[poses[holding][:3] + [0, 0, 0.01], 1, 0, 0, 0]
    return CellState(0.0, np.zeros(7), ee, 0.02, 0.0, True, poses)


def test_a_letter_with_another_on_it_is_not_picked_the_one_on_top_is():
    poses = home_placements(TASK3)
    x, y = 0.48, 0.15
    z = surface_height(TASK3, TASK3.regions["platform"], poses)
    poses["letter_L"] = rest_pose(TASK3.objects["letter_L"], np.array([x, y, z]), "lying", 0.0)
    top = float(poses["letter_L"][2] + TASK3.objects["letter_L"].extent_z(poses["letter_L"][3:])[1])
    poses["letter_C"] = rest_pose(TASK3.objects["letter_C"], np.array([x, y, top]), "lying", 0.0)
    state = _state(poses)
    assert refusal(TASK3, TASK3.skill("Pi_Fl_L"), {}, state) == \
        "letter_C rests on letter_L, which Pi_Fl_L moves"
    assert refusal(TASK3, TASK3.skill("Pi_Fl_C"), {}, state) is None
    beside = np.r_[x + 0.05, y, z]
    holding = _state(poses, "letter_J")
    why = refusal(TASK3, TASK3.skill("Tr_Fl_J"), {"target": beside}, holding)
    assert why is not None and "letter_J down into letter_L, letter_C" in why
    onto = np.r_[x, y, top + 0.025]
    assert refusal(TASK3, TASK3.skill("Tr_Fl_J"), {"target": onto}, holding) is None
    poses["letter_C"] = poses["letter_C"] + np.r_[0.15, 0, 0, 0, 0, 0, 0]   # slid off L
    assert refusal(TASK3, TASK3.skill("Pi_Fl_L"), {}, _state(poses)) is None


def test_a_full_hand_picks_nothing_and_carries_only_what_it_holds():
    poses = home_placements(TASK3)
    holding = _state(poses, "letter_C")
    assert refusal(TASK3, TASK3.skill("Pi_Fl_L"), {}, holding) == \
        "the hand holds letter_C; Pi_Fl_L starts with an empty hand"
    assert refusal(TASK3, TASK3.skill("Ro_Fl_L"), {"yaw": np.zeros(1)}, holding) == \
        "Ro_Fl_L carries letter_L, which the hand does not hold"
    assert refusal(TASK3, TASK3.skill("Ro_Fl_C"), {"yaw": np.zeros(1)}, holding) is None
    empty = _state(poses)
    assert refusal(TASK3, TASK3.skill("Pi_Fl_L"), {}, empty) is None
    assert "which the hand does not hold" in refusal(TASK3, TASK3.skill("Ro_Fl_C"),
                                                     {"yaw": np.zeros(1)}, empty)



def test_moving_an_object_where_the_goal_wants_it_and_in_no_way_waits():
    poses = home_placements(TASK3)
    moves = {n: moved_objects(TASK3.skill(n)) for n in TASK3.skills}
    goal = dict(poses)
    goal["letter_C"] = rest_pose(TASK3.objects["letter_C"], np.r_[0.48, 0.13, 0.05], "standing", 0.5)
    worth = movable(TASK3, _state(poses), goal, moves)
    state = _state(poses)
    assert needless(moves["Pi_Fl_C"], worth, goal, state) is None
    assert needless(moves["Reset"], worth, goal, state) is None
    assert needless(moves["Pi_Fl_L"], worth, goal, state) == \
        "letter_L is not to be moved now (next: letter_C)"
    assert "letter_L" in movable(TASK3, _state(poses, "letter_L"), goal, moves)   # held: put down


def _lying(name: str, x: float, y: float, yaw: float = 0.0) -> np.ndarray:
    return rest_pose(TASK3.objects[name], np.r_[x, y, 0.05], "lying", yaw)


def test_a_put_down_where_another_object_is_to_go_is_moved_to_the_nearest_clear_point():
    poses = home_placements(TASK3)
    goal = {**poses, "letter_C": _lying("letter_C", 0.48, 0.15)}
    holding = _state(poses, "letter_L")
    there = {"target": np.r_[0.48, 0.16, 0.05]}
    skill = TASK3.skill("Tr_Fl_L")
    assert refusal(TASK3, skill, there, holding) is None   # nothing stands there yet
    assert target_refusal(TASK3, skill, there, holding, goal) == \
        "Tr_Fl_L would put letter_L down where letter_C is to go (at [0.48, 0.16, 0.05])"
    moved = clear_target(TASK3, skill, there, holding, goal, np.random.default_rng(0))
    assert moved is not None and target_refusal(TASK3, skill, moved, holding, goal) is None
    draws = [clear_target(TASK3, skill, there, holding, goal, np.random.default_rng(k))
             for k in range(5)]   # the nearest of 200 draws: never far from the learned target
    assert max(float(np.linalg.norm(d["target"] - there["target"])) for d in draws) < 0.12
    assert target_refusal(TASK3, skill, there, holding, poses) is None   # C's goal is where it is
    assert clear_target(TASK3, TASK3.skill("Pi_Fl_L"), {}, holding, goal,
                        np.random.default_rng(0)) is None   # no free position to move


def test_a_put_down_outside_the_skills_regions_is_moved_into_the_nearest():
    poses = home_placements(TASK3)
    holding = _state(poses, "letter_C")
    skill = TASK3.skill("Tr_Fl_C")   # the workspace, the box's middle, on L, on J
    off = {"target": np.r_[0.422, -0.218, 0.0]}   # on the table, beside the platform
    assert target_refusal(TASK3, skill, off, holding, poses) == (
        "Tr_Fl_C's target [0.422, -0.218, 0.0] is outside its regions "
        "(workspace, box_middle, on_L, on_J)")
    moved = clear_target(TASK3, skill, off, holding, poses, np.random.default_rng(0))
    assert moved is not None and target_refusal(TASK3, skill, moved, holding, poses) is None
    box = poses["box"]
    assert np.linalg.norm(moved["target"][:2] - box[:2]) < 0.01   # the box's middle, nearest
    near_edge = {"target": np.r_[0.604, 0.20, 0.05]}   # 4 mm past the workspace: numeric slack
    assert target_refusal(TASK3, skill, near_edge, holding, poses) is None


def test_a_put_down_goes_onto_the_surface_under_it_and_only_one_of_its_regions():
    poses = {**home_placements(TASK3), "letter_J": _lying("letter_J", 0.47, 0.17)}
    holding = _state(poses, "letter_L")
    skill = TASK3.skill("Tr_St_L")   # standing: the workspace, the box's edge or middle
    air = onto_surface(TASK3, skill, {"target": np.r_[0.40, 0.12, 0.075]}, holding)
    assert air["target"].tolist() == [0.40, 0.12, 0.05]   # the platform's top, not in the air
    assert target_refusal(TASK3, skill, air, holding, poses) is None
    on_j = onto_surface(TASK3, skill, {"target": np.r_[0.47, 0.17, 0.06]}, holding)
    top = float(poses["letter_J"][2] + TASK3.objects["letter_J"].extent_z(poses["letter_J"][3:])[1])
    assert on_j["target"][2] == pytest.approx(top)   # on the lying J
    assert target_refusal(TASK3, skill, on_j, holding, poses) == (
        f"Tr_St_L's target {np.round(on_j['target'], 3).tolist()} is outside its regions "
        "(workspace, box_edge_L, box_middle)")
    assert target_refusal(TASK3, TASK3.skill("Tr_Fl_L"), on_j, holding, poses) is None   # on_J


def test_the_online_loop_moves_what_stands_in_the_next_goal_first():
    poses = home_placements(TASK3)
    moves = {n: moved_objects(TASK3.skill(n)) for n in TASK3.skills}
    poses["letter_C"] = _lying("letter_C", 0.48, 0.15)   # where L is to go
    goal = {**poses, "letter_L": _lying("letter_L", 0.48, 0.15, 1.0),
            "letter_C": _lying("letter_C", 0.42, 0.10)}
    state = _state(poses)
    stage = current_stage(TASK3, state, goal)
    assert "letter_C" in stage and "letter_L" not in stage   # C first: it blocks L's goal
    assert worth_moving(TASK3, state, stage, moves) == {"letter_C"}
    goal["letter_C"] = _lying("letter_C", 0.48, 0.15)
    goal["letter_L"] = poses["letter_L"] = _lying("letter_L", 0.48, 0.15)   # both placed
    assert current_stage(TASK3, _state(poses), goal) == goal


def test_in_a_circle_the_blocker_is_moved_aside_and_the_blocked_waits_unless_held():
    poses = home_placements(TASK3)
    moves = {n: moved_objects(TASK3.skill(n)) for n in TASK3.skills}
    poses["letter_L"], poses["letter_C"] = _lying("letter_L", 0.40, 0.15), \
        _lying("letter_C", 0.52, 0.15)
    goal = {**poses, "letter_L": _lying("letter_L", 0.52, 0.15, 1.0),
            "letter_C": _lying("letter_C", 0.40, 0.15, 1.0)}   # each where the other is
    state = _state(poses)
    stage = current_stage(TASK3, state, goal)
    first = next(o for o in ("letter_L", "letter_C") if o in stage)
    other = "letter_C" if first == "letter_L" else "letter_L"
    assert worth_moving(TASK3, state, stage, moves) == {other}
    assert first in worth_moving(TASK3, _state(poses, first), stage, moves)
    assert needless(moves[f"Pi_Fl_{first[-1]}"], {other}, stage, state) == \
        f"{first} is not to be moved now (next: {other})"


def test_a_letter_to_be_stacked_on_does_not_reserve_its_own_goal():
    """Task-3 goal C lying on L: L's goal, under C's, is L's to take (seed 4 problem 12 put L
    down beside it, 7 cm off, round and round); a J to go there still reserves it."""
    poses = home_placements(TASK3)
    under = _lying("letter_L", 0.40, 0.20)
    top = rest_pose(TASK3.objects["letter_C"], np.r_[0.40, 0.20, under[2] + 0.0125], "lying", 0.0)
    goal = {**poses, "letter_L": under, "letter_C": top}
    holding = _state(poses, "letter_L")
    there = {"target": np.r_[0.40, 0.20, 0.05]}
    skill = TASK3.skill("Tr_Fl_L")
    assert target_refusal(TASK3, skill, there, holding, goal) is None
    beside = {**goal, "letter_J": _lying("letter_J", 0.41, 0.21)}
    assert target_refusal(TASK3, skill, there, holding, beside) == \
        "Tr_Fl_L would put letter_L down where letter_J is to go (at [0.4, 0.2, 0.05])"


def test_a_put_down_on_an_object_still_to_move_is_refused_on_one_in_place_taken():
    """Seed 4 problem 3: L's goal was under C, C had to go; the put-down, moved clear of C's
    reservation, landed on C, and C could not move with L on it, to the end."""
    poses = {**home_placements(TASK3), "letter_C": _lying("letter_C", 0.48, 0.15)}
    holding = _state(poses, "letter_L")
    skill = TASK3.skill("Tr_Fl_L")
    on_c = onto_surface(TASK3, skill, {"target": np.r_[0.48, 0.15, 0.2]}, holding)
    assert on_c["target"][2] == pytest.approx(poses["letter_C"][2] + 0.0125, abs=1e-3)
    elsewhere = {**poses, "letter_C": _lying("letter_C", 0.40, 0.22)}
    assert target_refusal(TASK3, skill, on_c, holding, elsewhere) == (
        "Tr_Fl_L would put letter_L down on letter_C, still to move (at "
        f"{np.round(on_c['target'], 3).tolist()})")
    assert target_refusal(TASK3, skill, on_c, holding, poses) is None   # C stays: L may go on it
    box = poses["box"]
    on_box = onto_surface(TASK3, skill, {"target": np.r_[box[:2], 0.3]}, holding)
    assert target_refusal(TASK3, skill, on_box, holding, poses) is None   # the box stays
    moved = clear_target(TASK3, skill, on_c, holding, elsewhere, np.random.default_rng(0))
    assert moved is not None and target_refusal(TASK3, skill, moved, holding, elsewhere) is None
