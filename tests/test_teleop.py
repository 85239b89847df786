"""The scripted teleoperator in the physics (PyBullet DIRECT): every skill of every shipped cell is
demonstrated successfully on fixed seeds, and what it records is only the observed state."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from demonstrate import attempt_seed, with_dependents
from teleop import DemonstrationFailed, Teleoperator

from skillcell.config import load_cell
from skillcell.demonstrations import read_demonstrations, read_meta
from skillcell.execution.motion import MotionPath
from skillcell.placement import stance_of
from skillcell.plugins import load_driver

ROOT = Path(__file__).resolve().parents[1]
CELLS = sorted((ROOT / "cells").glob("*.yaml"))
ATTEMPTS = 3       # seeds tried per skill, as tools/demonstrate.py draws them
FIRST_SHARE = 0.8  # skills that must succeed at the first seed


@pytest.fixture(scope="module", params=CELLS, ids=lambda p: p.stem)
def operator(request):
    cell = load_cell(request.param)
    driver = load_driver(cell)
    try:
        yield Teleoperator(cell, driver, MotionPath(cell.robot, driver))
    finally:
        driver.close()


def test_every_skill_is_demonstrated_successfully(operator):
    """Each skill succeeds within its first ATTEMPTS seeds (a broken script never does), and most
    succeed on the first: physics may fail a demonstration now and then, which the demonstrator
    discards and counts."""
    first, failed = 0, {}
    for name, skill in operator.cell.skills.items():
        reasons = []
        for attempt in range(ATTEMPTS):
            try:
                demo = operator.demonstrate(name, attempt_seed(0, name, attempt))
            except DemonstrationFailed as e:
                reasons.append(str(e))
                continue
            first += attempt == 0
            assert demo.skill == name and demo.objects == skill.objects
            assert set(demo.frames) == {"robot", *skill.objects, *(p.name for p in skill.free)}
            assert np.all(np.diff(demo.t) > 0) and np.allclose(np.diff(demo.t), 0.1, atol=1e-9)
            break
        else:
            failed[name] = reasons
    assert not failed, failed
    assert first >= FIRST_SHARE * len(operator.cell.skills), f"only {first} succeeded at once"


def test_a_translation_records_its_target_as_the_pose_it_asks_of_the_object(operator):
    cell = operator.cell
    name = next((n for n, s in cell.skills.items()
                 if any(p.kind == "position" for p in s.free) and len(s.objects) == 1), None)
    if name is None:
        pytest.skip("no translation skill")
    demo = operator.demonstrate(name, attempt_seed(0, name, 0))
    obj = cell.objects[demo.objects[0]]
    target = demo.frames[next(p.name for p in cell.skill(name).free if p.kind == "position")]
    final = demo.poses[obj.name][-1]
    assert np.linalg.norm(final[:2] - target[:2]) < 0.015
    assert stance_of(obj, final).name == stance_of(obj, target).name


@pytest.mark.parametrize("path", sorted((ROOT / "cells" / "demos").glob("*.mcap")), ids=lambda p: p.stem)
def test_shipped_recordings_hold_enough_demonstrations_of_every_skill(path):
    meta = read_meta(path)
    cell = load_cell(ROOT / "cells" / f"{meta['cell']}.yaml")
    demos = read_demonstrations(path)
    for name, skill in cell.skills.items():
        mine = [d for d in demos if d.skill == name]
        assert len(mine) >= 10, name
        assert all(d.objects == skill.objects for d in mine)
    assert len({d.seed for d in demos}) == len(demos)   # every demonstration from its own start


def test_a_shipped_demonstration_is_rebuilt_exactly_from_its_seed():
    """The recordings are rebuilt by tools/demonstrate.py: the same seed, the same demonstration
    (to 0.1 mm and 1e-5 rad: another CPU's vector kernels change the last bits, and the
    simulated contacts carry that on)."""
    path = ROOT / "cells" / "demos" / "scrabble-task1.mcap"
    shipped = read_demonstrations(path, skill="Pi_St")[0]
    cell = load_cell(ROOT / "cells" / "scrabble-task1.yaml")
    driver = load_driver(cell)
    try:
        operator = Teleoperator(cell, driver, MotionPath(cell.robot, driver))
        again = operator.demonstrate("Pi_St", shipped.seed)
    finally:
        driver.close()
    assert np.array_equal(again.t, shipped.t)
    assert np.allclose(again.ee, shipped.ee, atol=1e-5)
    assert np.allclose(again.joints, shipped.joints, atol=1e-5)
    assert all(np.allclose(again.poses[n], shipped.poses[n], atol=1e-4) for n in shipped.poses)


def test_reusing_a_recording_redemonstrates_the_skills_that_start_after_a_new_one():
    task3 = load_cell(ROOT / "cells" / "scrabble-task3.yaml")
    assert with_dependents(task3, ["Tr_Fl_L"]) == ["Tr_Fl_L", "Reset"]   # Reset starts after it
    assert with_dependents(task3, ["Reset"]) == ["Reset"]
    anew = with_dependents(task3, ["Pi_Fl_L"])   # and those after those, in the config's order
    assert {"Pi_Fl_L", "Tr_Fl_L", "Ro_Fl_L", "Reset"} <= set(anew)
    assert anew == [s for s in task3.skills if s in anew]
