"""A skill's trajectory model learned from the shipped recordings reproduces held-out
demonstrations: from a held-out start and its frames, the retrieved reference ends where the
demonstration ended and closes the gripper as it did."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from skillcell.demonstrations import read_demonstrations
from skillcell.errors import SkillcellError
from skillcell.skills.symmetry import canonical_turns, turn, turn_state, variants
from skillcell.skills.trajectory import START, learn_trajectory, observed

DEMOS = Path(__file__).resolve().parents[1] / "cells" / "demos"
RECORDING = DEMOS / "scrabble-task1.mcap"


@pytest.mark.parametrize("skill", ["Pi_St", "Pi_Si", "Tr_St", "Reset"])
def test_a_learned_skill_reproduces_held_out_demonstrations(skill):
    demos = read_demonstrations(RECORDING, skill=skill)
    model = learn_trajectory(demos[:10], seed=0)
    starts = (START,) if skill == "Reset" else ()   # it involves no object
    assert model.frames == tuple(demos[0].frames) + starts and model.dt == pytest.approx(0.1)
    for demo in demos[10:]:
        x = observed(demo)
        reference = model.retrieve(x[0], demo.frames)
        assert np.linalg.norm(reference[-1, :3] - x[-1, :3]) < 0.01          # ends where it ended
        assert abs(reference[:, 7].min() - x[:, 7].min()) < 0.005            # grips as it gripped
        assert abs(len(reference) - len(x)) <= 0.2 * len(x)                  # takes about as long


@pytest.mark.parametrize("skill", ["Pi_St", "Tr_St"])
def test_a_skill_learned_by_hsmm_em_reproduces_held_out_demonstrations(skill):
    demos = read_demonstrations(RECORDING, skill=skill)
    model = learn_trajectory(demos[:10], segmentation="hsmm", seed=0)
    assert model.model.chain.n_components == 8
    for demo in demos[10:]:
        x = observed(demo)
        reference = model.retrieve(x[0], demo.frames)
        assert np.linalg.norm(reference[-1, :3] - x[-1, :3]) < 0.01
        assert abs(reference[:, 7].min() - x[:, 7].min()) < 0.005
        assert abs(len(reference) - len(x)) <= 0.2 * len(x)


def test_a_skill_with_no_object_leaves_every_start_as_shown():
    """Task-3's Reset goes up 10 cm first, from wherever the skill before left the hand (13
    setups), and home after. In the robot's frame alone the start is the mean of all starts:
    from a hand turned a half-turn after a letter was stood up on the box, it swept the letter
    off at the height it started. In its start's frame too, it rises from either hand."""
    demos = read_demonstrations(DEMOS / "scrabble-task3.mcap", skill="Reset")
    model = learn_trajectory(demos[::2], ee_symmetry=2, seed=0)
    assert model.frames == ("robot", START)
    lift = round(0.8 / model.dt)        # the demonstrations' lift takes 0.8 s
    for demo in demos[1::6]:
        x = observed(demo)
        for k in (0, 1):
            reference = model.retrieve(turn_state(x[0], k, 2), demo.frames)
            shown = x[lift, :3] - x[0, :3]
            assert shown[2] > 0.09
            assert np.linalg.norm(reference[lift, :3] - x[lift, :3]) < 0.03, (demo.index, k)
            assert np.linalg.norm(reference[-1, :3] - x[-1, :3]) < 0.01


def test_a_component_count_is_chosen_only_for_hsmm_em():
    demos = read_demonstrations(RECORDING, skill="Pi_St")
    with pytest.raises(SkillcellError, match="segmentation 'time' with n_components None"):
        learn_trajectory(demos, n_components=None)
    with pytest.raises(SkillcellError, match="segmentation 'em'"):
        learn_trajectory(demos, segmentation="em")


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


def angle_deg(a, b):
    turn_between = Rotation.from_quat(a / np.linalg.norm(a)).inv() * Rotation.from_quat(b)
    return float(np.degrees(turn_between.magnitude()))


@pytest.mark.parametrize("skill", ["Ro_St", "Ro_Fl", "Tr_Fl"])
def test_a_held_letter_is_turned_and_placed_as_demonstrated(skill):
    """Skills that start holding the letter, with both grasp variants among their demonstrations:
    the end effector's half-turn symmetry taken out, the reference ends in the held-out pose."""
    demos = read_demonstrations(RECORDING, skill=skill)
    model = learn_trajectory(demos[:10], ee_symmetry=2, seed=0)
    for demo in demos[10:]:
        x = observed(demo)
        reference = model.retrieve(x[0], demo.frames)
        assert np.linalg.norm(reference[-1, :3] - x[-1, :3]) < 0.01
        # the same grasp: the reference ends in the demonstrated orientation or its half-turn
        assert min(angle_deg(reference[-1, 3:7], turn(x[-1, :7], k, 2)[3:]) for k in (0, 1)) < 5


def test_both_grasp_variants_are_demonstrated_and_made_to_agree():
    demos = read_demonstrations(RECORDING, skill="Ro_St")
    turns = canonical_turns(demos, 2)
    assert set(turns) == {0, 1}                      # the teleoperator used both variants
    grasps = []
    for d, k in zip(demos, turns, strict=True):
        ee = turn(d.ee[0], k, 2)
        grasps.append(Rotation.from_quat(d.poses["letter"][0, 3:]).inv() * Rotation.from_quat(ee[3:]))
    for g in grasps[1:]:
        assert np.degrees((grasps[0].inv() * g).magnitude()) < 5


def test_without_symmetry_a_half_turned_grasp_is_not_the_same():
    demos = read_demonstrations(RECORDING, skill="Ro_St")
    assert canonical_turns(demos, 1) == [0] * len(demos)
    x = demos[0].ee[0]
    assert angle_deg(turn(x, 1, 2)[3:], x[3:]) == pytest.approx(180, abs=1e-6)
    assert angle_deg(turn(turn(x, 1, 2), 1, 2)[3:], x[3:]) < 1e-6   # two half-turns: the same
    assert np.array_equal(turn(x, 1, 2)[:3], x[:3])


def test_a_turn_is_about_the_end_effectors_own_z_and_variants_are_the_turns():
    rng = np.random.default_rng(2)
    poses = np.c_[rng.normal(size=(6, 3)), Rotation.random(6, random_state=3).as_quat()]
    for k, n in ((1, 2), (1, 3), (2, 3), (-1, 4)):
        want = Rotation.from_quat(poses[:, 3:]) * Rotation.from_euler("z", 2 * np.pi * k / n)
        got = turn(poses, k, n)
        assert all(angle_deg(g, w) < 1e-9 for g, w in zip(got[:, 3:], want.as_quat(), strict=True))
        assert np.array_equal(got[:, :3], poses[:, :3])
    x = np.r_[poses[0], 0.04]
    for n in (1, 2, 3):
        v = variants(x, n)
        assert v.shape == (n, 8) and np.array_equal(v[0], x)
        assert all(np.allclose(v[k], turn_state(x, k, n), atol=1e-15) for k in range(n))


def test_a_held_letter_is_not_turned_the_long_way_against_the_surface():
    """Holding a letter, a lay-down (a turn that tilts the vertical) is offered neither the long
    way round nor from the gripper's unlikely variant, which would roll the letter over; a turn
    about the vertical keeps both, and so does a motion that holds nothing."""
    def count(skill: str, holding: bool) -> int:
        demos = read_demonstrations(RECORDING, skill=skill)
        model = learn_trajectory(demos, ee_symmetry=2, seed=0)
        return len(list(model.references(observed(demos[0])[0], demos[0].frames, holding=holding)))

    assert count("Re_St2Fl", holding=True) < count("Re_St2Fl", holding=False)
    assert count("Ro_St", holding=True) == count("Ro_St", holding=False)


@pytest.mark.parametrize("skill", ["Pi_St", "Pi_Fl"])
def test_references_turned_the_long_way_do_not_turn_while_the_fingers_close(skill):
    """From a hand turned far from the grasp (as a Reset in the gripper's other variant leaves
    it), the references with the orientation let free, and those the long way round, finish the
    turn before the fingers close: the hand turns less than 20 degrees while they move."""
    demos = read_demonstrations(RECORDING, skill=skill)
    model = learn_trajectory(demos, ee_symmetry=2, seed=0)
    start = observed(demos[0])[0].copy()
    start[3:7] = (Rotation.from_quat(start[3:7]) * Rotation.from_euler("z", 100, degrees=True)).as_quat()
    references = list(model.references(start, demos[0].frames))
    assert len(references) > 2    # the loosened and the long-way ones are among them
    for x in references:
        moving = np.flatnonzero(np.abs(np.diff(x[:, 7])) > 0.01 * model.dt)
        assert moving.size
        assert sum(angle_deg(x[i, 3:7], x[i + 1, 3:7]) for i in moving) < 20.0
