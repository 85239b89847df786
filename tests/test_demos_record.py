"""A skill demonstrated entirely over the bus (real zenoh sessions on loopback, the driver node
in real time on PyBullet DIRECT): the scripted teleoperator, as a client of the bus
(``tools/teleop_bus.py``), steers the arm with twists on ``cmd/teleop`` and marks the
demonstrations on ``cmd/demo`` while ``skillcell demos record``'s recorder writes them;
``skillcell skill learn`` learns the skill from that recording alone, and the learned skill then
succeeds from a start none of the demonstrations had."""

from __future__ import annotations

import numpy as np
import pytest
from loopback import task1_on_free_port
from teleop_bus import record_over_bus  # tools/, importable through conftest

from skillcell.cli import main
from skillcell.config import load_cell
from skillcell.demonstrations import read_demonstrations, read_meta
from skillcell.execution.motion import MotionPath
from skillcell.execution.trial import try_skill
from skillcell.plugins import load_driver
from skillcell.skills.bundle import load_bundle

pytestmark = [pytest.mark.slow, pytest.mark.realtime]
SKILL = "Pi_St"        # Task-1's simplest: pick a standing letter from the top
DEMOS = 6
NEW_START = 1000       # the seed of the learned skill's start (the demonstrations': 0 to DEMOS)


def test_a_skill_recorded_over_the_bus_is_learned_and_runs_from_a_new_start(tmp_path):
    cell = load_cell(task1_on_free_port(tmp_path))
    recording = tmp_path / "bus-demos.mcap"
    written, discarded = record_over_bus(cell, SKILL, recording, DEMOS, seed=0)
    assert written == DEMOS and len(discarded) <= 1, discarded
    assert read_meta(recording)["meta"]["tool"] == "skillcell demos record"

    demos = read_demonstrations(recording)
    assert [d.skill for d in demos] == [SKILL] * DEMOS
    assert all(set(d.frames) == {"robot", "letter"} and np.allclose(np.diff(d.t), 0.1)
               for d in demos)
    assert all(d.grasped[-1] and not d.grasped[0] for d in demos)

    bundles = tmp_path / "skills"
    assert main(["skill", "learn", str(recording), "--out", str(bundles),
                 "--cell", str(cell.path)]) == 0
    bundle = load_bundle(bundles / SKILL)
    driver = load_driver(cell)
    try:
        outcome = try_skill(cell, SKILL, MotionPath.for_cell(cell, driver), lambda _: bundle,
                            seed=NEW_START)[-1]
    finally:
        driver.close()
    assert outcome.unreachable is None
    letter, ee = outcome.observed.objects["letter"], outcome.observed.ee
    assert outcome.observed.grasped and np.linalg.norm(letter[:3] - ee[:3]) < 0.05
    assert letter[2] > 0.12   # lifted off the platform (its top at 5 cm)
