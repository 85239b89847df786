"""A learned skill tried in a cell (``skillcell skill run``): objects placed at random as for the
skill's demonstrations, its prerequisite skills run as learned skills too, then the skill itself
with the free parameters given (the rest drawn), and the outcome observed. Nothing here is
scripted motion: every move comes from a bundle.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np

from skillcell.config import Cell
from skillcell.execution.collision import keep_clear
from skillcell.execution.driver import CellVelocities, Velocities
from skillcell.execution.kinematics import Unreachable
from skillcell.execution.latency import Latency
from skillcell.execution.motion import Execution, JointReference, MotionPath
from skillcell.execution.runner import NoReference, Room, Valid, run_skill
from skillcell.models.frames import pose_error
from skillcell.placement import sample_placements, stance_of
from skillcell.skills.bundle import SkillBundle
from skillcell.skills.parameters import draw_free, free_value, task_frames
from skillcell.state import CellState

SETTLE_S = 0.3          # s of physics at most after placing the objects and after each skill
SETTLE_CHUNK_S = 0.01   # s of physics between two looks at whether the cell is still
STILL_LOOKS = 2         # looks in a row that find the cell still: it has settled
STILL_JOINT = 0.01      # rad/s: an arm joint slower than this is still
STILL_GAP = 0.005       # m/s: a finger gap changing slower than this is still
STILL_LINEAR = 0.005    # m/s: an object slower than this (and turning slower than
STILL_ANGULAR = 0.05    # rad/s) is still


@dataclass
class SkillOutcome:
    """One skill run: its free parameters, start confidence, predicted and observed end state."""

    skill: str
    free: dict[str, np.ndarray]
    confidence: float
    predicted: CellState
    observed: CellState
    unreachable: str | None = None
    motion_s: float = 0.0      # duration of the joint reference executed (0: none)
    executed_s: float = 0.0    # of the cell's time, its motion as executed
    settle_s: float = 0.0      # and the settle after it

    def effect_errors(self, objects: tuple[str, ...]) -> dict[str, tuple[float, float]]:
        """Object -> (cm, degrees) between its predicted and observed pose."""
        return {o: pose_error(self.predicted.objects[o], self.observed.objects[o]) for o in objects}


def settle(motion: MotionPath) -> CellState:
    """Step the cell until it is still (:func:`still` at ``STILL_LOOKS`` looks in a row,
    ``SETTLE_CHUNK_S`` apart), for at most ``SETTLE_S``; the state then. A driver that measures
    no velocities (:class:`~skillcell.execution.driver.Velocities`) is stepped ``SETTLE_S``."""
    driver = motion.driver
    cycles = round(SETTLE_S / driver.control_period)
    if not isinstance(driver, Velocities):
        driver.step(cycles)
        return driver.state()
    chunk, looks = round(SETTLE_CHUNK_S / driver.control_period), 0
    for done in range(0, cycles, chunk):
        driver.step(min(chunk, cycles - done))
        looks = looks + 1 if still(driver.velocities()) else 0
        if looks == STILL_LOOKS:
            break
    return driver.state()


def still(v: CellVelocities | None) -> bool:
    """Whether every joint, the finger gap and every object move slower than the ``STILL_*``
    rates; no reading, or one that is not finite, is not still."""
    if v is None or not v.finite():
        return False
    rates = [np.abs(v.joints).max() < STILL_JOINT, abs(v.gripper) < STILL_GAP]
    rates += [np.linalg.norm(o[:3]) < STILL_LINEAR and np.linalg.norm(o[3:]) < STILL_ANGULAR
              for o in v.objects.values()]
    return all(rates)


def run_learned(cell: Cell, bundle: SkillBundle, motion: MotionPath, free: Mapping[str, np.ndarray], *,
                on_cycle: Callable[[], None] | None = None, valid: Valid | None = None,
                room: Room | None = None, enough: float = 0.0,
                clock: Latency | None = None, reference: JointReference | None = None,
                started: Callable[[JointReference], None] | None = None) -> SkillOutcome:
    """Run ``bundle`` from the arm's current state with these free parameter values;
    ``on_cycle()`` after every control cycle of its motion; ``valid``, ``room`` and ``enough`` as for
    :func:`~skillcell.execution.runner.choose_reference`; ``reference`` and ``started`` as for
    :func:`~skillcell.execution.runner.run_skill`. ``clock`` is stopped as the motion
    starts and started again as it ends; it times the retrieval, the IK and the settle after."""
    clock = clock or Latency()
    skill = cell.skill(bundle.name)
    state = motion.driver.state()
    frames = task_frames(cell, skill, state, free)
    free_frames = {p.name: frames[p.name] for p in skill.free}
    confidence = bundle.confidence(state, cell.robot.base)
    predicted = bundle.predict_effect(state, cell.robot.base, free_frames)
    unreachable, run = None, Execution()
    if motion.collision is not None:
        keep_clear(motion.collision, cell, skill, state, free)
    try:
        run = run_skill(bundle.trajectory, motion, frames, on_cycle=on_cycle, valid=valid,
                        room=room, enough=enough, clock=clock, reference=reference,
                        started=started)
        clock.start()
    except (Unreachable, NoReference) as e:
        unreachable = str(e)
    finally:
        if motion.collision is not None:
            motion.collision.place({})   # the fixtures only, as for teleoperation
    with clock.part("settle"):
        settling = motion.driver.state().t
        observed = settle(motion)
    return SkillOutcome(bundle.name, dict(free), confidence, predicted, observed, unreachable,
                        run.reference_s, run.cycles * motion.driver.control_period,
                        observed.t - settling)


def try_skill(cell: Cell, name: str, motion: MotionPath, load: Callable[[str], SkillBundle], *,
              free: Mapping[str, list[float]] | None = None, seed: int = 0) -> list[SkillOutcome]:
    """From a random start (``seed``) for skill ``name``, run its prerequisites and then it; the
    outcome of each, the skill's last. ``load(skill)`` gives a bundle; ``free`` the operator's
    numbers for some free parameters (:func:`~skillcell.skills.parameters.free_value`), the
    others are drawn."""
    skill = cell.skill(name)
    rng = np.random.default_rng(seed)
    setup = skill.setup(skill.setup_index(rng))
    poses = sample_placements(rng, cell, setup.start)
    motion.driver.reset(cell.robot.home, cell.robot.gripper_max, poses)
    state = settle(motion)
    outcomes = []
    for before in setup.after:
        drawn = draw_free(cell, cell.skill(before), rng, state)
        outcomes.append(run_learned(cell, load(before), motion, drawn))
        state = outcomes[-1].observed
    chosen = draw_free(cell, skill, rng, state)
    chosen |= {k: free_value(cell, skill, k, list(v), state) for k, v in (free or {}).items()}
    outcomes.append(run_learned(cell, load(name), motion, chosen))
    return outcomes


def describe(cell: Cell, state: CellState, objects: tuple[str, ...]) -> list[str]:
    """One line per object: where it is, its stance and heading."""
    lines = []
    for o in objects:
        p = state.objects[o]
        st = stance_of(cell.objects[o], p)
        lines.append(f"{o}: at {np.round(p[:3], 3).tolist()} m, {st.name or 'tilted'} "
                     f"(yaw {np.degrees(st.yaw):.0f} deg)")
    return lines
