"""Speculative planning (skillcell.planning.speculation): a guess is used only where the loop
chose the same skill with the same free values and the cell is where the guess had it; on
Task-1 (PyBullet DIRECT) the loop with guesses solves the problems it solves without them, using
guessed references for part of its skills, and a guess that fails is no guess."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from skillcell.config import load_cell
from skillcell.execution.motion import JointReference, MotionPath
from skillcell.planning.gtn import load_gtn
from skillcell.planning.online import OnlineLoop
from skillcell.planning.problems import draw_problem
from skillcell.planning.speculation import Guess, Speculator, agrees, same_free
from skillcell.plugins import load_driver, load_skills
from skillcell.state import CellState

ROOT = Path(__file__).resolve().parents[1]
CELL = load_cell(ROOT / "cells" / "scrabble-task1.yaml")


def _state(**change) -> CellState:
    state = CellState(t=0.0, joints=np.zeros(7), ee=np.array([0.5, 0, 0.3, 0, 0, 0, 1.0]),
                      gripper=0.08, gripper_command=0.08, grasped=False,
                      objects={"letter": np.array([0.5, 0.1, 0.06, 0, 0, 0, 1.0])})
    return replace(state, **change)


def _reference() -> JointReference:
    return JointReference(np.array([0.1]), np.zeros((1, 7)), np.array([0.08]), 0.0)


def test_a_guess_is_taken_only_where_skill_free_values_and_cell_agree():
    guessed = _state()
    letter = guessed.objects["letter"]
    free = {"target": np.array([0.5, 0.1, 0.05])}
    speculator = Speculator()

    def take(skill="Tr_Fl", chosen=free, state=guessed):
        speculator.start(lambda: Guess(guessed, "Tr_Fl", dict(free), _reference()))
        return speculator.take(skill, chosen, state, ["letter"])

    assert take() is not None
    assert take(skill="Ro_Fl") is None
    assert take(chosen={"target": free["target"] + [0.003, 0, 0]}) is None
    moved = dict(guessed.objects, letter=np.r_[letter[:3] + [0, 0.003, 0], letter[3:]])
    assert take(state=replace(guessed, objects=moved)) is None
    assert take(state=replace(guessed, grasped=True)) is None
    assert take(state=replace(guessed, joints=np.full(7, 0.02))) is None
    near = dict(guessed.objects, letter=np.r_[letter[:3] + [0, 0.001, 0], letter[3:]])
    assert take(state=replace(guessed, objects=near)) is not None
    assert speculator.take("Tr_Fl", free, guessed, ["letter"]) is None   # used up


def test_yaws_compare_across_the_wrap_and_a_failing_guess_is_none():
    assert same_free({"yaw": np.array([np.pi - 0.01])}, {"yaw": np.array([-np.pi + 0.01])})
    assert not same_free({"yaw": np.array([0.0])}, {"yaw": np.array([0.1])})
    assert not same_free({"yaw": np.array([0.0])}, {})
    assert agrees(_state(), _state(), ["letter"])
    speculator = Speculator()
    speculator.start(lambda: 1 / 0)
    assert speculator.take("Tr_Fl", {}, _state(), []) is None
    assert isinstance(speculator.error, ZeroDivisionError)


@pytest.mark.slow
def test_the_loop_with_guesses_solves_what_it_solves_without(task1_gtn_file):
    gtn = load_gtn(task1_gtn_file, CELL)
    bundles = load_skills(CELL)
    driver = load_driver(CELL)
    try:
        motion = MotionPath.for_cell(CELL, driver)
        runs = {}
        for speculate in (None, "inline", "thread"):
            loop = OnlineLoop(CELL, gtn, bundles, motion, speculate=speculate)
            runs[speculate] = [loop.solve(draw_problem(CELL, "validation", k, 7, driver))
                               for k in range(4)]
    finally:
        driver.close()
    assert [e.success for e in runs["inline"]] == [e.success for e in runs[None]]
    assert [e.success for e in runs["thread"]] == [e.success for e in runs[None]]
    assert sum(e.success for e in runs["inline"]) >= 3
    assert [e.skills for e in runs["inline"]] == [e.skills for e in runs["thread"]]
    started = [d for e in runs["inline"] for d in e.decisions if "latency_ms" in d]
    guessed = [d for d in started if d.get("speculated")]
    assert guessed and len(guessed) < len(started)   # the first skill of a problem never is
    assert all(d["guess_ms"] > 0 for d in started if d is not started[-1])
    assert not any(d.get("speculated") for e in runs[None] for d in e.decisions)
    fastest = np.median([d["latency_ms"]["total"] - d["latency_ms"]["settle"] for d in guessed])
    slowest = np.median([d["latency_ms"]["total"] - d["latency_ms"]["settle"]
                         for d in started if not d.get("speculated")])
    assert fastest < slowest
