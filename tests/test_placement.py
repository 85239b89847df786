"""Where objects rest: stances (with symmetry and yaw wrap), surfaces, region heights, random
placements clear of each other, homes."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from skillcell.config import Placement, load_cell
from skillcell.placement import (
    crowding,
    footprint_radius,
    home_placements,
    in_region,
    nearest_stance,
    rest_pose,
    resting_on,
    sample_placements,
    stance_of,
    surface_below,
    surface_height,
    wrap,
)

ROOT = Path(__file__).resolve().parents[1]
TASK3 = load_cell(ROOT / "cells" / "scrabble-task3.yaml")
ASSEMBLY = load_cell(ROOT / "cells" / "assembly.yaml")


@pytest.mark.parametrize("yaw", [0.0, 1.0, math.pi - 1e-9, -math.pi + 1e-9, 3.1, -3.1])
def test_stance_and_yaw_are_read_back_across_the_wrap(yaw):
    letter = TASK3.objects["letter_L"]
    for stance in letter.stances:
        seen = stance_of(letter, rest_pose(letter, np.zeros(3), stance, yaw))
        assert seen.name == stance and abs(wrap(seen.yaw - yaw)) < 1e-9 and seen.tilt < 1e-9


def test_a_tilted_object_is_in_no_stance():
    letter = TASK3.objects["letter_L"]
    q = (Rotation.from_euler("x", 0.5) * Rotation.from_quat(letter.stances["standing"])).as_quat()
    assert stance_of(letter, np.r_[0, 0, 0, q]).name is None


def test_a_tilted_object_is_nearest_the_stance_it_tipped_from():
    letter = TASK3.objects["letter_L"]
    lying = Rotation.from_quat(letter.orientation("lying", 0.7))
    q = (Rotation.from_euler("x", 0.4) * lying).as_quat()
    near = nearest_stance(letter, np.r_[0, 0, 0, q])
    assert near.name == "lying" and near.tilt == pytest.approx(0.4)
    assert stance_of(letter, np.r_[0, 0, 0, q]) == type(near)(None, near.yaw, near.tilt)


def test_a_symmetric_object_is_lying_on_any_of_its_equivalent_sides():
    cap, letter = ASSEMBLY.objects["cap"], TASK3.objects["letter_L"]
    assert cap.symmetry == 4 and letter.symmetry == 1
    for obj in (cap, letter):
        lying = Rotation.from_quat(obj.orientation("lying", 0.3))
        turned = (lying * Rotation.from_euler("z", math.pi / 2)).as_quat()   # about its own axis
        seen = stance_of(obj, np.r_[0, 0, 0, turned]).name
        assert seen == ("lying" if obj.symmetry == 4 else None)


def test_a_region_height_overrides_the_fixture_top():
    hole, pallet = ASSEMBLY.regions["hole"], ASSEMBLY.regions["pallet"]
    assert surface_height(ASSEMBLY, hole, {}) == pytest.approx(0.06)
    assert surface_height(ASSEMBLY, pallet, {}) == pytest.approx(ASSEMBLY.fixtures["pallet"].top())


def test_regions_on_an_object_follow_it():
    poses = home_placements(TASK3)
    box = poses["box"]
    top = surface_height(TASK3, TASK3.regions["box_middle"], poses)
    assert top == pytest.approx(box[2] + 0.05)
    assert in_region(TASK3, TASK3.regions["box_top"], box[:3], poses)
    assert not in_region(TASK3, TASK3.regions["box_top"], box[:3] + [0.05, 0, 0], poses)
    assert surface_below(TASK3, np.r_[box[:2], 1.0], poses) == pytest.approx(top)


def test_random_placements_rest_in_their_regions_clear_of_each_other():
    rng = np.random.default_rng(3)
    wanted = {n: Placement(("platform",), "lying") for n in ("letter_L", "letter_C", "letter_J")}
    for _ in range(20):
        poses = sample_placements(rng, TASK3, wanted)
        for name in wanted:
            obj = TASK3.objects[name]
            assert in_region(TASK3, TASK3.regions["platform"], poses[name][:3], poses)
            assert stance_of(obj, poses[name]).name == "lying"
            assert poses[name][2] == pytest.approx(TASK3.fixtures["platform"].top() + obj.rest_height(
                poses[name][3:]))
        names = list(poses)
        for i, a in enumerate(names):
            for b in names[i + 1:]:
                gap = np.linalg.norm(poses[a][:2] - poses[b][:2])
                assert gap > footprint_radius(TASK3.objects[a]) + footprint_radius(TASK3.objects[b])


def test_objects_not_asked_for_stay_exactly_at_home():
    rng = np.random.default_rng(0)
    homes = home_placements(ASSEMBLY)
    poses = sample_placements(rng, ASSEMBLY, {"cap": Placement(("platform",), "lying")})
    assert np.array_equal(poses["peg"], homes["peg"])
    assert not np.array_equal(poses["cap"], homes["cap"])


def test_a_letter_on_the_box_edge_takes_its_yaw_from_the_box():
    rng = np.random.default_rng(1)
    start = TASK3.skill("Pi_Si_L").setup(0).start
    for _ in range(10):
        poses = sample_placements(rng, TASK3, start)
        box_yaw = stance_of(TASK3.objects["box"], poses["box"]).yaw
        letter_yaw = stance_of(TASK3.objects["letter_L"], poses["letter_L"]).yaw
        assert -1.65 <= wrap(letter_yaw - box_yaw) <= -1.49


def _stack() -> dict[str, np.ndarray]:
    """Task-3's letters lying stacked, J on C on L, on the platform; the box at home."""
    poses = home_placements(TASK3)
    x, y, z = 0.48, 0.15, surface_height(TASK3, TASK3.regions["platform"], poses)
    for name in ("letter_L", "letter_C", "letter_J"):
        poses[name] = rest_pose(TASK3.objects[name], np.array([x, y, z]), "lying", 0.0)
        z = float(poses[name][2] + TASK3.objects[name].extent_z(poses[name][3:])[1])
    return poses


def test_what_rests_on_what_is_read_from_the_poses():
    poses = _stack()
    assert resting_on(TASK3, poses) == {"letter_C": "letter_L", "letter_J": "letter_C"}
    poses["letter_C"] = poses["letter_C"] + np.r_[0.12, 0, 0, 0, 0, 0, 0]   # slid out from under J
    assert resting_on(TASK3, poses) == {}


def test_a_put_down_into_another_object_is_crowding_onto_it_is_not():
    poses = _stack()
    top = poses["letter_J"][:3] + [0, 0, TASK3.objects["letter_J"].extent_z(poses["letter_J"][3:])[1]]
    assert crowding(TASK3, "letter_C", top, poses) == []         # on J, over C and L
    floor = np.r_[top[:2] + [0.06, 0.0], 0.05]
    assert set(crowding(TASK3, "letter_C", floor, poses)) == {"letter_L", "letter_J"}
    far = np.r_[0.36, 0.26, 0.05]
    assert crowding(TASK3, "letter_C", far, poses) == []
