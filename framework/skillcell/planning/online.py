"""The online loop (paper Alg. 2 with physical execution): the GTN decides the next skill and its
parameters from the observed state, the skill's reference is retrieved from its bundle and
executed on the arm, the new observed state comes back, until the GTN reaches its end node or
finds the state unrecoverable. Success is judged physically, by the benchmark's goal test: a
state the GTN cannot go on from where the test passes is the goal reached.
Before a skill moves, its references are checked against what the skill is for and what the GTN
would do next (:func:`reference_checks`), and against the geometry: only the objects worth
moving towards the goal's current stage (the search's stages, from the observed state:
:func:`current_stage`) may move, unless none of those will do at a state, and a put-down target
where an object is still to go is moved to the nearest clear one
(:mod:`~skillcell.planning.admissible`). What cannot be done at a state, or did nothing, is
passed over there and the GTN decides again. The same :class:`OnlineLoop` runs a simulator in
lock-step (the benchmark) and a cell in real time over the bus (the kernel): only the driver
behind the motion path differs.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import pinocchio as pin

from skillcell.bus.codec import state_message
from skillcell.config import Cell
from skillcell.errors import SkillcellError
from skillcell.execution.kinematics import ArmKinematics, Unreachable
from skillcell.execution.latency import Latency
from skillcell.execution.motion import JointReference, MotionPath
from skillcell.execution.runner import NoReference, Room, Valid, choose_reference
from skillcell.execution.trial import SkillOutcome, run_learned, settle
from skillcell.models.frames import normalize_quaternion, pose_error
from skillcell.placement import stance_of
from skillcell.planning.admissible import (
    blocked,
    clear_target,
    held_object,
    movable,
    moved_objects,
    needless,
    onto_surface,
    refusal,
    target_refusal,
)
from skillcell.planning.dataset import action_dict, state_dict
from skillcell.planning.gtn import END, GTN, START, Decision
from skillcell.planning.problems import POSITION_TOL, Problem, goal_reached, unmet
from skillcell.planning.records import StepRecord
from skillcell.planning.search import Step, goal_distance, goal_stages
from skillcell.planning.speculation import Guess, Speculator
from skillcell.plugins import Hooks
from skillcell.skills.bundle import SkillBundle
from skillcell.skills.parameters import task_frames
from skillcell.state import CellState, held_among

MAX_STEPS = 30   # decisions per problem before the loop is called stuck, at least
STUCK = 2        # times the GTN's longest plan: decisions before the loop is called stuck
LOOKAHEAD = 2    # skills after the next whose reachability its choice of reference keeps
LOOKAHEAD_ROOM = 0.15   # rad from every joint limit that is enough for a skill looked ahead (it
                        # starts from a prediction)
LOOKAHEAD_SOLVES = 4    # path solves (IK along a reference) a skill looked ahead gets; its room is
                        # the most its likeliest references reached in them leave
FINGER_TURN = 20.0     # degrees the hand may turn while its fingers move
FINGER_SPEED = 0.01    # m/s of commanded gap: the fingers move
AT_OBJECT = 0.06       # m from an object's frame: the fingers there may touch it
AGAIN = 1        # times a skill is done again from a state it led back to (after the same skill)
REPEATS = 2      # times a skill may follow a node with the goal come no nearer: not once more
UNCHANGED = (1.0, 5.0)   # cm, degrees: a skill that moved nothing farther left the cell as it was
HELD_ERROR = (10.0, 90.0)   # cm, degrees off the skill's effect: a held object not moved by it
KNOCKED = 3.0    # cm from where the effect model puts an object after a skill: knocked or slipped
SPECULATE = (None, "thread", "inline")   # how the next reference is guessed during a motion

GOAL_MET = "the goal test passes: the goal is reached, though no end edge scores the threshold"

# why an episode ends short of its goal (Episode.kind), in the order the benchmark's tables list
NO_OPTION, NO_PLAN, SEARCHES_SPENT = "no option scores", "no plan found", "searches used up"
STEP_LIMIT, STUCK_AGAIN, NOT_STARTED = "step limit", "stuck", "could not start"
OUT_OF_REACH, REFUSED, OFF_PREDICTION = "out of reach", "refused", "off its prediction"
OFF_GOAL, NOT_IN_TRUTH, WORKER_DIED = "ended off the goal", "not in truth", "worker died"
FAILURES = (WORKER_DIED, NO_OPTION, SEARCHES_SPENT, NO_PLAN, STEP_LIMIT, STUCK_AGAIN, NOT_STARTED,
            OUT_OF_REACH, REFUSED, OFF_PREDICTION, OFF_GOAL, NOT_IN_TRUTH)

Follow = Callable[[str, CellState, int], tuple[str, dict[str, np.ndarray]] | None]
"""What the planner would do after ``skill`` at a predicted ``state``, ``k`` skills after the one
checked (1 the next): the skill and its free values, or None (nothing follows, or the end)."""


@dataclass
class Episode:
    """One problem solved online: the outcome, every decision (as JSON records: the GTN's
    :class:`~skillcell.planning.records.StepRecord`, a baseline's own) and times:
    ``motion_s`` the executed skills' joint references, ``cycle_s`` what a real-time cell takes
    (the cell's time, motions and settles, and the computation between them)."""

    problem: Problem
    success: bool
    reason: str | None
    decisions: list[dict[str, Any]] = field(default_factory=list)
    skills: list[str] = field(default_factory=list)
    planning_s: float = 0.0
    total_s: float = 0.0
    completion: dict[str, Any] | None = None   # where a search took over from the GTN, and why
    motion_s: float = 0.0
    cycle_s: float = 0.0
    executed: dict[str, Any] | None = None   # the observed start and what was done, as a plan
    observed_success: bool | None = None   # the loop's verdict where the cell was judged on the
                                           # truth behind a noisy perception (None: it was exact)
    kind: str | None = None   # why it failed, one of FAILURES (None: it did not, or not yet)

    def fail(self, kind: str, reason: str) -> None:
        """Say why the episode is (so far) short of its goal: ``kind``, one of ``FAILURES``."""
        self.kind, self.reason = kind, reason

    def succeed(self) -> None:
        self.success, self.kind, self.reason = True, None, None

    def ran(self, cell: Cell, skill: str, free: Mapping[str, np.ndarray], before: CellState,
            confidence: float, after: CellState) -> None:
        """Record ``skill`` done with ``free`` from ``before``, observed at ``after``, in the plan
        dataset's layout (:mod:`~skillcell.planning.dataset`; the first ``before`` its start),
        so that it can be learned from."""
        frames = task_frames(cell, cell.skill(skill), before, free)
        step = Step(skill, dict(free), {p.name: frames[p.name] for p in cell.skill(skill).free},
                    float(confidence), after)
        if self.executed is None:
            self.executed = {"states": [state_dict(before)], "actions": []}
        self.executed["actions"].append(action_dict(step))
        self.executed["states"].append(state_dict(after))

    def to_dict(self) -> dict[str, Any]:
        return {"problem": self.problem.to_dict(), "success": self.success, "reason": self.reason,
                "skills": self.skills, "planning_s": self.planning_s, "total_s": self.total_s,
                "motion_s": self.motion_s, "cycle_s": self.cycle_s, "decisions": self.decisions,
                **({"completion": self.completion} if self.completion else {}),
                **({"executed": self.executed} if self.executed else {}),
                **({"observed_success": self.observed_success}
                   if self.observed_success is not None else {}),
                **({"kind": self.kind} if self.kind else {})}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Episode:
        return cls(Problem.from_dict(d["problem"]), d["success"], d["reason"], d["decisions"],
                   d["skills"], d["planning_s"], d["total_s"], d.get("completion"),
                   d.get("motion_s", 0.0), d.get("cycle_s", 0.0), d.get("executed"),
                   d.get("observed_success"), d.get("kind"))


OptionKey = tuple[str, str, int]   # an option of the GTN: source node, skill, mode


class OnlineLoop:
    """The online loop of ``cell``: ``gtn`` decides, ``bundles`` give the skills' references,
    ``motion`` executes them, ``hooks`` get the lifecycle (:mod:`skillcell.hookspecs`).
    ``on_cycle(skill, cycle)`` is called after every control cycle (faults injected in tests, an
    operator's stop) and ``before_decision()`` before every decision (a pause); what these raise
    ends the pursuit and passes on to the caller. After ``max_steps`` decisions (default
    ``STUCK`` times the GTN's longest plan, at least ``MAX_STEPS``) a pursuit gives up. With
    ``speculate`` (and no collision model, whose placed objects belong to the skill moving), the
    next skill's reference is guessed as a skill's motion starts, on a motion path of its own
    (:mod:`~skillcell.planning.speculation`): ``"thread"`` beside the motion (a cell in real
    time), ``"inline"`` before it, outside the latency (a lock-step run)."""

    def __init__(self, cell: Cell, gtn: GTN, bundles: Mapping[str, SkillBundle],
                 motion: MotionPath, *, hooks: Hooks | None = None, max_steps: int | None = None,
                 on_cycle: Callable[[str, int], None] | None = None,
                 before_decision: Callable[[], None] | None = None,
                 speculate: str | None = None) -> None:
        if speculate not in SPECULATE:
            raise ValueError(f"speculate is one of {SPECULATE}, not {speculate!r}")
        self.cell, self.gtn, self.bundles, self.motion = cell, gtn, bundles, motion
        self.speculate = speculate if motion.collision is None else None
        self.guessing = (MotionPath(cell.robot, motion.driver, ArmKinematics(cell.robot))
                         if self.speculate else None)
        self.hooks = hooks or Hooks()
        self.on_cycle, self.before_decision = on_cycle, before_decision
        self.max_steps = (max(MAX_STEPS, STUCK * max((len(p) for p in gtn.plans), default=0))
                          if max_steps is None else max_steps)
        self.moves = {n: moved_objects(cell.skill(n)) for n in cell.skills}

    def solve(self, problem: Problem) -> Episode:
        """Put the cell in ``problem``'s initial state and pursue its goal (:meth:`pursue`)."""
        t0 = time.perf_counter()
        self.motion.driver.reset(self.cell.robot.home, self.cell.robot.gripper_max,
                                 problem.initial)
        settle(self.motion)
        episode = self.pursue(problem)
        episode.total_s = time.perf_counter() - t0
        return episode

    def pursue(self, problem: Problem) -> Episode:
        """Reach ``problem.goal`` from the arm's current state: decide, execute, observe, until
        the GTN reaches its end node or cannot go on. Each decision is recorded
        (:class:`~skillcell.planning.records.StepRecord`); one that starts a skill records its
        latency (:mod:`~skillcell.execution.latency`) and the cell's time its settles took."""
        return _Pursuit(self, problem).run()


class _Pursuit:
    """One problem's goal pursued by ``loop``, and what is known on the way: the node and
    state it is at, what was tried there, what was done where."""

    def __init__(self, loop: OnlineLoop, problem: Problem) -> None:
        self.t0 = time.perf_counter()
        self.loop, self.cell, self.gtn, self.problem = loop, loop.cell, loop.gtn, problem
        self.clock, self.computed_ms, self.settled_s, self.cell_s = Latency(), 0.0, 0.0, 0.0
        self.state = loop.motion.driver.state()
        self.home = loop.motion.kinematics.fk(np.asarray(self.cell.robot.home, float))
        self.episode = Episode(problem, False, None)
        self.records: list[StepRecord] = []
        self.node = START
        self.passed_over: list[OptionKey] = []   # tried at this state: unreachable, a false end,
                                                 # no change
        self.waited: list[OptionKey] = []   # of those, refused only as off the current stage
        self.staged = True   # at this state, only what the current stage moves may move
        self.been: list[tuple[str, CellState, OptionKey]] = []   # node, state, a skill done there
        self.progress = Progress(self.cell, problem.goal)
        self.mishap: str | None = None   # the last skill that left an object far off its effect
                                         # model's prediction, and how
        self.speculator = (Speculator(concurrent=loop.speculate == "thread")
                           if loop.speculate else None)

    def run(self) -> Episode:
        """Decide and act until the pursuit ends or ``max_steps`` decisions are made."""
        for _ in range(self.loop.max_steps):
            if self._step():
                break
        else:
            self._out_of_steps()
        return self._finish()

    def _step(self) -> bool:
        """One decision at the current state, acted on; whether the pursuit ended."""
        decision, record = self._decide()
        if decision.chosen is None:
            return self._nothing_scores(decision, record)
        tried = (decision.chosen.source, decision.chosen.skill, decision.chosen.mode)
        if decision.skill == END:
            return self._at_end(tried, record)
        free = self._admitted(decision.skill, decision.chosen.free, tried, record)
        if free is not None:
            self._execute(decision.skill, free, decision.chosen.score, tried, record)
        return False

    def _decide(self) -> tuple[Decision, StepRecord]:
        """The GTN's decision at the current state, less what was tried or done too often here
        and what loops (:class:`Progress`), recorded and told the hooks."""
        hooks, name, state = self.loop.hooks, self.cell.name, self.state
        if self.speculator is not None:
            self.speculator.wait()   # the GTN is the loop's again
        if self.loop.before_decision is not None:
            self.loop.before_decision()
        hooks.call("state_received", cell=name, state=state_message(state, -1, False))
        seen = [t for n, s, t in self.been if n == self.node and same_state(self.cell, s, state)]
        done_here = sorted({t for t in seen if seen.count(t) > AGAIN})
        looping = self.progress.looping(self.node, state)
        exclude = self.passed_over + done_here + self.gtn.options_into(looping)
        with self.clock.part("gtn"):
            decision = self.gtn.decide(self.node, state, self.problem.goal, exclude=exclude)
        self.episode.planning_s += decision.seconds
        record = StepRecord(decision.to_dict(), been_here=[list(t) for t in done_here] or None,
                            no_progress=sorted(looping) or None)
        self.records.append(record)
        hooks.call("decision_made", cell=name, decision=record.to_dict())
        if decision.recovery is not None:
            hooks.call("recovery", cell=name, recovery=decision.recovery)
        return decision, record

    def _nothing_scores(self, decision: Decision, record: StepRecord) -> bool:
        """No option scores: the goal reached, or the stage relaxed, or the pursuit failed;
        whether it ended."""
        episode = self.episode
        if not goal_reached(self.cell, self.state, self.problem.goal, self.home):
            episode.succeed()   # there, though no end scores
            record.goal_met = GOAL_MET
            return True
        if self.waited:   # nothing the stage moves will do: whatever the whole goal moves may
            record.stage_relaxed = [list(t) for t in self.waited]
            self.passed_over = [t for t in self.passed_over if t not in self.waited]
            self.staged, self.waited = False, []
            return False
        last = f" (last: {episode.reason})" if self.passed_over and episode.reason else ""
        episode.fail(NO_OPTION, f"unrecoverable after {self.node}: "
                                f"{decision.recovery['reason']}{last}")
        return True

    def _at_end(self, tried: OptionKey, record: StepRecord) -> bool:
        """The GTN chose its end: the goal reached, or the end passed over here; whether the
        pursuit ended."""
        missing = goal_reached(self.cell, self.state, self.problem.goal, self.home)
        if not missing:
            self.episode.succeed()
            return True
        self.episode.fail(OFF_GOAL, "; ".join(missing))
        record.goal_not_met = self.episode.reason   # decide again without the end
        self.passed_over += [(tried[0], END, m) for m in range(self.gtn.modes(tried[0], END))]
        return False

    def _admitted(self, skill: str, free: Mapping[str, np.ndarray], tried: OptionKey,
                  record: StepRecord) -> dict[str, np.ndarray] | None:
        """``free`` for ``skill`` as the geometry admits it at the current state (onto its
        surface, a put-down target moved clear), or None if it forbids it (recorded, and passed
        over here)."""
        cell, state, goal, moves = self.cell, self.state, self.problem.goal, self.loop.moves
        free = onto_surface(cell, cell.skill(skill), free, state)
        record.decision["chosen"]["free"] = _lists(free)
        stage = current_stage(cell, state, goal)
        worth = (worth_moving(cell, state, stage, moves) if self.staged
                 else movable(cell, state, goal, moves))
        why = refusal(cell, cell.skill(skill), free, state, target=False)
        if why is None and (why := needless(moves[skill], worth, stage, state)) and self.staged:
            self.waited.append(tried)
        if why is None and (off := target_refusal(cell, cell.skill(skill), free,
                                                  state, stage)) is not None:
            rng = np.random.default_rng([self.problem.seed, self.problem.index, len(self.records)])
            moved = clear_target(cell, cell.skill(skill), free, state, stage, rng)
            if moved is None:
                why = off
            else:   # the learned target, moved to the nearest clear one
                record.target_moved = {"reason": off, "from": _lists(free), "to": _lists(moved)}
                free = moved
        if why is not None:   # the geometry forbids it: decide again without this option
            record.refused = why
            self.episode.fail(REFUSED, why)
            self.passed_over.append(tried)
            return None
        return free

    def _execute(self, skill: str, free: Mapping[str, np.ndarray], score: float, tried: OptionKey,
                 record: StepRecord) -> None:
        """Run ``skill`` with ``free`` from the current state (:meth:`_run`); one that cannot
        start or reach its references is passed over here, one done is observed
        (:meth:`_observed`)."""
        hooks, name, episode = self.loop.hooks, self.cell.name, self.episode
        episode.skills.append(skill)
        hooks.call("skill_started", cell=name, skill=skill,
                   free={k: v.tolist() for k, v in free.items()})
        try:
            outcome = self._run(skill, free)
        except SkillcellError as e:   # its task parameters cannot be set here: decide again
            record.not_started = e.message
            self._not_done(skill, tried, NOT_STARTED, f"{skill} could not start: {e.message}")
            return
        except BaseException as e:    # stopped, or the driver lost: said, then passed on
            if self.speculator is not None:
                self.speculator.wait()   # no guess outlives the pursuit
            hooks.call("skill_failed", cell=name, skill=skill, reason=f"{type(e).__name__}: {e}")
            raise
        self.cell_s += outcome.executed_s + outcome.settle_s
        if outcome.unreachable:   # nothing moved: decide again without this option
            self.settled_s += outcome.settle_s
            record.unreachable = outcome.unreachable
            self._not_done(skill, tried, OUT_OF_REACH,
                           f"{skill} unreachable: {outcome.unreachable}")
            return
        self._observed(skill, free, score, tried, record, outcome)

    def _run(self, skill: str, free: Mapping[str, np.ndarray]) -> SkillOutcome:
        """``skill`` run on the arm with ``free``, its references checked for what it is for
        and what the GTN would do next (:func:`reference_checks`)."""
        loop, clock, speculator, state = self.loop, self.clock, self.speculator, self.state
        on_cycle, cycles = loop.on_cycle, itertools.count()
        hook = (lambda: on_cycle(skill, next(cycles))) if on_cycle else None
        valid = room = started = reference = None
        if speculator is not None:
            reference = speculator.take(skill, free, state, self._involved(skill, state))
            self.records[-1].speculated = reference is not None or None

            def started(joints: JointReference) -> None:
                speculator.start(lambda: self._guess(skill, state, free, joints))
                if not speculator.concurrent:
                    self.records[-1].guess_ms = 1e3 * speculator.seconds
        if reference is None:
            valid, room = reference_checks(self.cell, gtn_follow(self.gtn, self.problem.goal,
                                                                 clock),
                                           loop.bundles, loop.motion, skill, state, free,
                                           LOOKAHEAD, clock=clock)
        return run_learned(self.cell, loop.bundles[skill], loop.motion, free, on_cycle=hook,
                           valid=valid, room=room, enough=LOOKAHEAD_ROOM, clock=clock,
                           reference=reference, started=started)

    def _involved(self, skill: str, state: CellState) -> list[str]:
        """The objects a reference of ``skill`` from ``state`` depends on: its own and the held
        one."""
        held = held_object(state)
        return [*self.cell.skill(skill).objects, *([held] if held else [])]

    def _gripped(self, skill: str, state: CellState, joints: JointReference
                 ) -> tuple[str, np.ndarray] | None:
        """The object of ``skill`` that the hand holds at the end of ``joints`` from ``state``
        and the hand's pose (7,) where it took hold of it: the one held at the start, held
        throughout, or the one nearest the hand where the fingers close to stay closed (the
        hand still there while they close); None if the fingers end open."""
        half, objects = self.cell.robot.gripper_max / 2, self.cell.skill(skill).objects
        closed = joints.gripper < half
        if not objects or not closed[-1]:
            return None
        held = held_among(state, objects)
        if held is not None:
            return (held, state.ee) if closed.all() else None
        opened = np.flatnonzero(~closed)
        k = opened[-1] + 1 if opened.size else 0   # where they close for good
        hand = self.loop.guessing.kinematics.fk(joints.joints[k])
        held = min(objects, key=lambda o: np.linalg.norm(state.objects[o][:3] - hand[:3]))
        return held, hand

    def _guess(self, skill: str, state: CellState, free: Mapping[str, np.ndarray],
               joints: JointReference) -> Guess:
        """What follows ``skill`` done from ``state`` with ``free`` along ``joints``
        (:mod:`~skillcell.planning.speculation`): the state its effect model predicts with the
        arm at the reference's end (an object gripped carried with the hand), the GTN's
        choice there, and that skill's reference as the loop would choose it (on the loop's own
        motion path, timed by a clock of its own)."""
        cell, loop, goal = self.cell, self.loop, self.problem.goal
        motion, clock = loop.guessing, Latency()
        gap = float(joints.gripper[-1])
        end = replace(predicted_effect(cell, loop.bundles[skill], state, free),
                      joints=joints.joints[-1], ee=motion.kinematics.fk(joints.joints[-1]),
                      gripper=gap, gripper_command=gap, grasped=gap < cell.robot.gripper_max / 2)
        grip = self._gripped(skill, state, joints)
        if grip is not None:
            held, hand = grip
            end.objects[held] = carried(hand, end.ee, state.objects[held])
        decision = self.gtn.decide(skill, end, goal)
        if decision.chosen is None or decision.skill == END:
            return Guess(end)
        following = decision.skill
        after = onto_surface(cell, cell.skill(following), decision.chosen.free, end)
        try:
            valid, room = reference_checks(cell, gtn_follow(self.gtn, goal, clock), loop.bundles,
                                           motion, following, end, after, LOOKAHEAD, clock=clock)
            frames = task_frames(cell, cell.skill(following), end, after)
            reference, _ = choose_reference(
                loop.bundles[following].trajectory, motion, np.r_[end.ee, end.gripper_command],
                end.joints, frames, holding=end.grasped, valid=valid, room=room,
                enough=LOOKAHEAD_ROOM, clock=clock)
        except (SkillcellError, Unreachable, NoReference):
            return Guess(end, following, after)
        return Guess(end, following, after, reference)

    def _not_done(self, skill: str, tried: OptionKey, kind: str, reason: str) -> None:
        """``skill`` did not move the arm (``kind``, one of ``FAILURES``, and ``reason``):
        told the hooks, and passed over at this state."""
        self.episode.fail(kind, reason)
        self.loop.hooks.call("skill_failed", cell=self.cell.name, skill=skill, reason=reason)
        self.passed_over.append(tried)
        self.episode.skills.pop()

    def _observed(self, skill: str, free: Mapping[str, np.ndarray], score: float, tried: OptionKey,
                  record: StepRecord, outcome: SkillOutcome) -> None:
        """``skill`` done with ``free`` (chosen with ``score``): its latency and what it left
        recorded, and the observed state the current one; one that changed nothing is passed
        over there."""
        clock, episode, before, after = self.clock, self.episode, self.state, outcome.observed
        record.latency_ms, record.latency_calls = clock.lap, clock.calls
        record.settle_s = self.settled_s
        if off := off_effect(self.cell, self.loop.bundles[skill], before, free, after):
            record.off_effect = off
            self.mishap = f"{skill} left " + "; ".join(f"{o} {v}" for o, v in off.items())
        self.computed_ms += clock.lap["total"] - clock.lap["settle"]
        self.settled_s = outcome.settle_s
        episode.motion_s += outcome.motion_s
        self.loop.hooks.call("skill_finished", cell=self.cell.name, skill=skill,
                             state=state_message(after, -1, False), latency_ms=clock.lap)
        episode.ran(self.cell, skill, free, before, score, after)
        if unchanged(before, after):   # back where it was: deciding the same again would loop
            record.no_change = True
            self.passed_over.append(tried)
        else:
            self.passed_over, self.waited, self.staged = [], [], True
            self.been += [(self.node, before, (tried[0], skill, m))
                          for m in range(self.gtn.modes(tried[0], skill))]
            self.progress.took(self.node, skill, before)
        self.node, self.state = skill, after

    def _out_of_steps(self) -> None:
        """``max_steps`` decisions made and no end: stuck, unless the goal test passes."""
        if goal_reached(self.cell, self.state, self.problem.goal, self.home):
            self.episode.fail(STEP_LIMIT, f"no end after {self.loop.max_steps} decisions "
                                          f"({len(self.episode.skills)} skills)")
        else:
            self.episode.succeed()
            self.records[-1].goal_met = GOAL_MET

    def _finish(self) -> Episode:
        """The episode with its decisions' records and its times."""
        episode = self.episode
        if self.speculator is not None:
            self.speculator.wait()
        if not episode.success and self.mishap:
            episode.reason = f"{episode.reason} (earlier, {self.mishap})"
        tail = self.clock.stop()
        episode.cycle_s = self.cell_s + 1e-3 * (self.computed_ms + tail["total"] - tail["settle"])
        episode.decisions = [r.to_dict() for r in self.records]
        episode.total_s = time.perf_counter() - self.t0
        return episode


class Progress:
    """What the hand has done with what it holds after which node, and how far the goal was then
    (:func:`~skillcell.planning.search.goal_distance`): a skill done ``REPEATS`` times after a
    node with an object in the hand, the goal no nearer now than at the first of those, is
    looping (an object put down off its goal and picked up again, time after time) and is not
    done there once more; the hand does something else with it. The search's plans never do
    that."""

    def __init__(self, cell: Cell, goal: Mapping[str, np.ndarray]) -> None:
        self.cell, self.goal = cell, goal
        self._done: dict[tuple[str, str], list[int]] = {}   # node, skill -> distances then

    def took(self, node: str, skill: str, state: CellState) -> None:
        """``skill`` was done after ``node`` from ``state``."""
        if state.grasped:
            self._done.setdefault((node, skill), []).append(
                goal_distance(self.cell, state, self.goal))

    def looping(self, node: str, state: CellState) -> set[str]:
        """The skills not to be done after ``node`` at ``state``."""
        if not state.grasped:
            return set()
        now = goal_distance(self.cell, state, self.goal)
        return {skill for (n, skill), then in self._done.items()
                if n == node and len(then) >= REPEATS and now >= then[-REPEATS]}


def current_stage(cell: Cell, state: CellState, goal: Mapping[str, np.ndarray]
                  ) -> dict[str, np.ndarray]:
    """The part of ``goal`` to reach next from ``state``: the first of the search's stages
    (:func:`~skillcell.planning.search.goal_stages`, from ``state``) that it has not reached."""
    return next((stage for stage in goal_stages(cell, state, goal)
                 if unmet(cell, state.objects, stage)), dict(goal))


def worth_moving(cell: Cell, state: CellState, stage: Mapping[str, np.ndarray],
                 moves: Mapping[str, tuple[str, ...]]) -> set[str]:
    """The objects a skill may move at ``state``: those worth moving towards ``stage`` (the
    current stage of the goal, :func:`current_stage`;
    :func:`~skillcell.planning.admissible.movable`; ``moves`` skill -> the objects it moves), but
    not one whose goal there another object still stands in, unless the hand already holds it."""
    held = {held_object(state)}
    return movable(cell, state, stage, moves) - (blocked(cell, state, stage) - held)


def _lists(free: Mapping[str, np.ndarray]) -> dict[str, list[float]]:
    return {k: np.asarray(v, float).tolist() for k, v in free.items()}


def gtn_follow(gtn: GTN, goal: Mapping[str, np.ndarray], clock: Latency | None = None) -> Follow:
    """What ``gtn`` would choose next towards ``goal`` (:data:`Follow`), its queries timed by
    ``clock``."""
    clock = clock or Latency()

    def follow(skill: str, state: CellState, k: int) -> tuple[str, dict[str, np.ndarray]] | None:
        with clock.part("gtn"):
            decision = gtn.decide(skill, state, goal)
        if decision.chosen is None or decision.skill == END:
            return None
        return decision.skill, onto_surface(gtn.cell, gtn.cell.skill(decision.skill),
                                            decision.chosen.free, state)
    return follow


def reference_checks(cell: Cell, follow: Follow, bundles: Mapping[str, SkillBundle],
                     motion: MotionPath, skill: str, state: CellState,
                     free: Mapping[str, np.ndarray], depth: int, ahead: int = 1, *,
                     clock: Latency | None = None) -> tuple[Valid, Room | None]:
    """For the references of ``skill`` from ``state`` with ``free``: whether one does what the
    skill is for (``valid``), and the room it leaves the next ``depth`` skills (``room``; ``None``
    for ``depth`` 0), as ``follow`` chooses them (``ahead`` the index it gets for the next): the
    least distance (rad) of a joint from its limit along their references, ``-inf`` if one is
    unreachable, ``inf`` if none follows.

    What it is for: the hand turns no more than ``FINGER_TURN`` while the fingers move at an
    object (a grasp closing on a spinning hand knocks the object away, as a reference turned the
    long way round into its grasp does; fingers shaped on the way there touch nothing); an
    object held from the start moves with the hand until the fingers open, and so must end
    within ``HELD_ERROR`` of where the skill's effect model puts it (a reference from the
    gripper's other variant turns it a half-turn off). What follows: the
    state after the skill as its effect model predicts it, the arm where the reference ends (its
    joints, pose and gap; holding if the fingers are closed past half-way), the skill the planner
    then chooses, and its references solved from there
    (:func:`~skillcell.execution.runner.choose_reference`, taking one with ``LOOKAHEAD_ROOM``, or
    else the roomiest of those reached in ``LOOKAHEAD_SOLVES`` path solves), and so on. Among
    references the arm reaches alike, a pick so keeps the wrist's room for the turn and the
    put-down that follow. ``clock`` times their retrieval and IK."""
    spec = cell.skill(skill)
    predicted = predicted_effect(cell, bundles[skill], state, free)
    held = held_among(state, spec.objects)
    at = np.array([p[:3] for p in state.objects.values()]).reshape(-1, 3)

    def valid(x: np.ndarray) -> bool:
        if _turn_while_fingers_move(x, bundles[skill].trajectory.dt, at) > FINGER_TURN:
            return False
        if held is None:
            return True
        opened = np.flatnonzero(x[:, 7] > cell.robot.gripper_max / 2)   # the fingers let go there
        last = max(opened[0] - 1, 0) if opened.size else -1
        end = carried(_pose(x[0]), _pose(x[last]), state.objects[held])
        cm, deg = pose_error(end, predicted.objects[held])
        return cm <= HELD_ERROR[0] and deg <= HELD_ERROR[1]

    def room(joints: JointReference, x: np.ndarray) -> float:
        gap = float(x[-1, 7])
        end = replace(predicted, joints=joints.joints[-1], ee=_pose(x[-1]), gripper=gap,
                      gripper_command=gap, grasped=gap < cell.robot.gripper_max / 2)
        chosen = follow(skill, end, ahead)
        if chosen is None:
            return np.inf
        following, after = chosen
        try:
            frames_next = task_frames(cell, cell.skill(following), end, after)
        except SkillcellError:   # its parameters cannot be set there: not the arm's matter
            return np.inf
        valid_next, room_next = reference_checks(cell, follow, bundles, motion, following, end,
                                                 after, depth - 1, ahead + 1, clock=clock)

        def room_along(joints_next: JointReference, x_next: np.ndarray) -> float:
            own = motion.kinematics.room(joints_next.joints)
            return own if room_next is None else min(own, room_next(joints_next, x_next))
        try:
            _, left = choose_reference(bundles[following].trajectory, motion, np.r_[end.ee, gap],
                                       end.joints, frames_next, holding=end.grasped,
                                       valid=valid_next, room=room_along, enough=LOOKAHEAD_ROOM,
                                       solves=LOOKAHEAD_SOLVES, clock=clock)
        except (Unreachable, NoReference):
            return -np.inf
        return left

    return valid, (room if depth > 0 else None)


def _turn_while_fingers_move(x: np.ndarray, dt: float, objects: np.ndarray) -> float:
    """Degrees the hand turns in a reference ``x`` (T, 8) between rows where the commanded gap
    moves faster than ``FINGER_SPEED`` with the hand within ``AT_OBJECT`` of one of the positions
    ``objects`` (N, 3), in the world."""
    near = (np.linalg.norm(x[:, None, :3] - objects[None], axis=2) <= AT_OBJECT).any(axis=1)
    moving = (np.abs(np.diff(x[:, 7])) > FINGER_SPEED * dt) & (near[1:] | near[:-1])
    if not moving.any():
        return 0.0
    q = x[:, 3:7] / np.linalg.norm(x[:, 3:7], axis=1, keepdims=True)
    dots = np.abs(np.sum(q[1:][moving] * q[:-1][moving], axis=1))
    return float(np.degrees(2 * np.arccos(np.minimum(dots, 1.0))).sum())


def _pose(x: np.ndarray) -> np.ndarray:
    """The end-effector pose (7,) of a reference's row (8,), its quaternion made unit."""
    return np.r_[x[:3], normalize_quaternion(x[3:7])]


def predicted_effect(cell: Cell, bundle: SkillBundle, state: CellState,
                     free: Mapping[str, np.ndarray]) -> CellState:
    """The state after ``bundle``'s skill done from ``state`` with ``free``, as its effect model
    predicts it (:meth:`~skillcell.skills.bundle.SkillBundle.predict_effect`)."""
    spec = cell.skill(bundle.name)
    frames = task_frames(cell, spec, state, free)
    return bundle.predict_effect(state, cell.robot.base,
                                 {p.name: frames[p.name] for p in spec.free})


def off_effect(cell: Cell, bundle: SkillBundle, state: CellState, free: Mapping[str, np.ndarray],
               observed: CellState) -> dict[str, str]:
    """The objects a skill done from ``state`` with ``free`` left ``observed`` farther than
    ``KNOCKED`` from where its effect model puts them, or in another stance (tipped over, or
    tilted in the fingers): object -> how far off, e.g. ``"11.4 cm off, tilted, not
    upright"``."""
    predicted = predicted_effect(cell, bundle, state, free)
    out = {}
    for name, pose in observed.objects.items():
        obj, want = cell.objects[name], predicted.objects[name]
        cm = 100 * float(np.linalg.norm(pose[:3] - want[:3]))
        expected, seen = stance_of(obj, want).name, stance_of(obj, pose).name
        turned = expected is not None and seen != expected
        if cm > KNOCKED or turned:
            out[name] = f"{cm:.1f} cm off" + (f", {seen or 'tilted'}, not {expected}"
                                              if turned else "")
    return out


def same_state(cell: Cell, a: CellState, b: CellState) -> bool:
    """Whether ``a`` and ``b`` are one state within the goal test's tolerances: every object
    (:func:`~skillcell.planning.problems.unmet`), the hand's position, the grasp."""
    return (a.grasped == b.grasped and float(np.linalg.norm(a.ee[:3] - b.ee[:3])) <= POSITION_TOL
            and not unmet(cell, b.objects, a.objects))


def unchanged(before: CellState, after: CellState) -> bool:
    """Whether a skill left the cell as it found it: the hand and every object within
    ``UNCHANGED``, holding what it held."""
    if before.grasped != after.grasped:
        return False
    pairs = [(before.ee, after.ee), *((p, after.objects[o]) for o, p in before.objects.items())]
    errors = (pose_error(a, b) for a, b in pairs)
    return all(cm <= UNCHANGED[0] and deg <= UNCHANGED[1] for cm, deg in errors)


def carried(ee_start: np.ndarray, ee_end: np.ndarray, obj: np.ndarray) -> np.ndarray:
    """Pose (7,) of an object at ``obj`` (7,) held rigidly by a hand moving from ``ee_start`` to
    ``ee_end`` (7,), all in the world."""
    hand_to_obj = pin.XYZQUATToSE3(ee_start).actInv(pin.XYZQUATToSE3(obj))
    return pin.SE3ToXYZQUAT(pin.XYZQUATToSE3(ee_end) * hand_to_obj)
