"""A skill's trajectory model learned from the shipped recordings reproduces held-out
demonstrations: from a held-out start and its frames, the retrieved reference ends where the
demonstration ended and closes the gripper as it did."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from skillcell.demonstrations import read_demonstrations
from skillcell.errors import SkillcellError
from skillcell.skills.trajectory import learn_trajectory, observed

RECORDING = Path(__file__).resolve().parents[1] / "cells" / "demos" / "scrabble-task1.mcap"


@pytest.mark.parametrize("skill", ["Pi_St", "Pi_Si", "Tr_St", "Reset"])
def test_a_learned_skill_reproduces_held_out_demonstrations(skill):
    demos = read_demonstrations(RECORDING, skill=skill)
    model = learn_trajectory(demos[:10], seed=0)
    assert model.frames == tuple(demos[0].frames) and model.dt == pytest.approx(0.1)
    for demo in demos[10:]:
        x = observed(demo)
        reference = model.retrieve(x[0], demo.frames)
        assert np.linalg.norm(reference[-1, :3] - x[-1, :3]) < 0.01          # ends where it ended
        assert abs(reference[:, 7].min() - x[:, 7].min()) < 0.005            # grips as it gripped
        assert abs(len(reference) - len(x)) <= 0.2 * len(x)                  # takes about as long


def test_the_reference_follows_a_moved_free_target():
    """Moving the translation target moves where the skill ends: the frames, not the examples, matter."""
    demos = read_demonstrations(RECORDING, skill="Tr_St")
    model = learn_trajectory(demos[:10], seed=0)
    held_out = demos[10]
    shift = np.array([0.05, -0.03])
    moved = dict(held_out.frames)
    moved["target"] = moved["target"] + np.r_[shift, 0, 0, 0, 0, 0]
    reference = model.retrieve(observed(held_out)[0], moved)
    place = observed(held_out)[-1]
    assert np.linalg.norm(reference[-1, :2] - (place[:2] + shift)) < 0.015


def test_too_few_demonstrations_are_refused_naming_the_skill():
    demos = read_demonstrations(RECORDING, skill="Pi_St")
    with pytest.raises(SkillcellError, match="Pi_St has 2 demonstrations"):
        learn_trajectory(demos[:2])


def test_demonstrations_of_two_skills_are_not_mixed():
    a = read_demonstrations(RECORDING, skill="Pi_St")[:3]
    b = read_demonstrations(RECORDING, skill="Reset")[:3]
    with pytest.raises(SkillcellError, match="mixed"):
        learn_trajectory(a + b)
