"""Precondition and effect models learned from the shipped recordings: the precondition's
confidence separates states where a skill applies from ones where it does not, and the effect
model predicts where the objects end up."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from skillcell.demonstrations import read_demonstrations
from skillcell.errors import SkillcellError
from skillcell.skills.conditions import learn_effect, learn_precondition, state_vector

RECORDING = Path(__file__).resolve().parents[1] / "cells" / "demos" / "scrabble-task1.mcap"
APPLIES = 0.5        # confidence of a state the skill applies to
DOES_NOT = 1e-3      # ... and of one it does not


def demos(skill):
    return read_demonstrations(RECORDING, skill=skill)


def start(demo, objects):
    """The state before ``demo`` over ``objects``, and the frames it gives."""
    poses = {o: demo.poses[o][0] for o in objects}
    return state_vector(demo.ee[0], demo.gripper[0], poses, objects), {**poses, "robot": demo.frames["robot"]}


@pytest.mark.parametrize("skill", ["Pi_St", "Pi_Si", "Tr_St", "Ro_St", "Re_St2Fl"])
def test_held_out_starts_are_confidently_in_the_precondition(skill):
    d = demos(skill)
    model = learn_precondition(d[:10])
    for demo in d[10:]:
        assert model.confidence(*start(demo, demo.objects)) > APPLIES


def test_a_side_pick_away_from_the_edge_is_not_in_its_precondition():
    model = learn_precondition(demos("Pi_Si")[:10])
    for demo in demos("Pi_St")[:6]:   # standing letters anywhere on the platform
        assert model.confidence(*start(demo, demo.objects)) < DOES_NOT


def test_picking_a_letter_already_held_is_not_in_the_precondition():
    model = learn_precondition(demos("Pi_St")[:10])
    for demo in demos("Tr_St")[:6]:   # starts holding the letter
        assert model.confidence(*start(demo, demo.objects)) < DOES_NOT


@pytest.mark.parametrize("skill, cm, degrees", [("Pi_St", 1, 5), ("Tr_St", 1, 5), ("Ro_St", 1, 5)])
def test_the_effect_model_predicts_where_the_letter_ends(skill, cm, degrees):
    d = demos(skill)
    model = learn_effect(d[:10])
    for demo in d[10:]:
        predicted = model.predict(demo.frames)[8:15]
        observed = demo.poses["letter"][-1]
        assert np.linalg.norm(predicted[:3] - observed[:3]) < cm / 100
        turn = Rotation.from_quat(predicted[3:] / np.linalg.norm(predicted[3:])).inv() * Rotation.from_quat(
            observed[3:])
        assert np.degrees(turn.magnitude()) < degrees


def test_a_confidence_is_comparable_across_dimensions():
    """Reset's state has 8 dimensions, Pi_St's 15: both give confidences in [0, 1], near 1 at the mean."""
    for skill in ("Reset", "Pi_St"):
        d = demos(skill)
        model = learn_precondition(d[:10])
        frames = start(d[0], d[0].objects)[1]
        mean = model.predict(frames)
        assert model.confidence(mean, frames) == pytest.approx(1.0)


def test_too_few_demonstrations_are_refused():
    with pytest.raises(SkillcellError, match="at least 3"):
        learn_precondition(demos("Pi_St")[:2])
