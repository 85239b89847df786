"""The driver's safety layer: whatever stream of references it is given (steps, references past
the position limits, too fast, random, non-finite), the commands it gives keep the Franka's
position, velocity, acceleration and jerk limits; a jerk-limited stream within them passes
unchanged, to the bit."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from ruckig import InputParameter, OutputParameter, Result, Ruckig

from skillcell.config import load_cell
from skillcell.execution.safety import POSITION_MARGIN, SafetyLayer, robot_limits

ROOT = Path(__file__).resolve().parents[1]
DT = 1e-3
SLACK = 1 + 1e-6   # rounding of differences taken over 1 ms


@pytest.fixture(scope="module")
def cell():
    return load_cell(ROOT / "cells" / "scrabble-task1.yaml")


@pytest.fixture(scope="module")
def limits(cell):
    return robot_limits(cell.robot)


def start(cell) -> np.ndarray:
    return np.r_[cell.robot.home, 0.04]


def commands(layer: SafetyLayer, references, fresh=None) -> np.ndarray:
    """(T + 1, 8) the commands for ``references``, after the starting position."""
    out = [layer.position.copy()]
    for i, r in enumerate(references):
        out.append(layer.apply(r, True if fresh is None else fresh[i]).command)
    return np.array(out)


def rate_ratios(q: np.ndarray, limits) -> tuple[float, float, float]:
    """The largest |velocity|, |acceleration|, |jerk| of commands ``q`` over their limits."""
    v = np.diff(q, axis=0) / DT
    a = np.diff(v, axis=0) / DT
    j = np.diff(a, axis=0) / DT
    return (float(np.max(np.abs(v) / limits.velocity)), float(np.max(np.abs(a) / limits.acceleration)),
            float(np.max(np.abs(j) / limits.jerk)))


def assert_within(q: np.ndarray, limits) -> None:
    assert np.all(q >= limits.lower) and np.all(q <= limits.upper), "past a position limit"
    assert max(rate_ratios(q, limits)) <= SLACK, rate_ratios(q, limits)


def ruckig_stream(position: np.ndarray, target: np.ndarray, limits) -> list[np.ndarray]:
    """A jerk-limited trajectory within ``limits`` from rest at ``position`` to ``target``."""
    otg, inp, out = Ruckig(8, DT), InputParameter(8), OutputParameter(8)
    inp.current_position, inp.target_position = position.tolist(), target.tolist()
    inp.max_velocity = limits.velocity.tolist()
    inp.max_acceleration = limits.acceleration.tolist()
    inp.max_jerk = limits.jerk.tolist()
    stream, result = [], Result.Working
    while result == Result.Working:
        result = otg.update(inp, out)
        stream.append(np.array(out.new_position))
        out.pass_to_input(inp)
    return stream


def test_a_jerk_limited_stream_within_the_limits_passes_unchanged(cell, limits):
    stream = ruckig_stream(start(cell), start(cell) + np.r_[0.5, -0.4, 0.6, 0.5, -0.8, 0.7, 1.0, 0.03],
                           limits)
    layer = SafetyLayer(limits, DT, start(cell))
    limited = [layer.apply(r) for r in stream]
    assert all(x.reason is None for x in limited)
    assert np.array_equal(np.array([x.command for x in limited]), np.array(stream))


def test_a_step_past_a_limit_becomes_a_motion_within_every_limit(cell, limits):
    step = start(cell)
    step[0] = 2.9 + 1.0                        # 1 rad past joint 1's upper limit, from rest
    layer = SafetyLayer(limits, DT, start(cell))
    q = commands(layer, [step] * 4000)
    assert_within(q, limits)
    assert q[-1, 0] == pytest.approx(limits.upper[0] - POSITION_MARGIN, abs=1e-9)   # got there
    assert layer.apply(step).reason == "past a position limit"


def test_a_ramp_into_a_limit_is_braked_before_it(cell, limits):
    """At full speed towards the limit, then held there: stopping at once would break the
    acceleration limit, going on would pass the position limit."""
    q0 = start(cell)
    ramp, x = [], q0.copy()
    for _ in range(3000):
        x = x.copy()
        x[0] = min(x[0] + 0.99 * limits.velocity[0] * DT, limits.upper[0])
        ramp.append(x)
    q = commands(SafetyLayer(limits, DT, q0), ramp)
    assert_within(q, limits)


def test_a_non_finite_reference_brakes_the_arm_to_a_stop_where_it_is(cell, limits):
    layer = SafetyLayer(limits, DT, start(cell))
    moving = ruckig_stream(start(cell), start(cell) + 1.0, limits)[:300]   # under way
    q = commands(layer, moving)
    bad = moving[-1].copy()
    bad[3] = np.nan
    held = [layer.apply(bad) for _ in range(1000)]
    assert all(h.reason == "not 8 finite numbers" for h in held)
    q = np.r_[q, [h.command for h in held]]
    assert_within(q, limits)
    assert np.allclose(q[-1], q[-2], atol=1e-12), "not at rest"
    assert np.max(np.abs(q[-1] - moving[-1])) < 0.05      # stopped within its braking distance
    assert np.all(np.isfinite(q))


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1))
@example(162141557)   # Ruckig found no profile at cycle 10; the wrist stopped dead from 0.12 rad/s
def test_any_stream_of_references_keeps_every_limit(cell, limits, seed):
    """Random mixes of references anywhere (past the limits too), jitter of 1 cm a cycle, a held
    reference, the start position, fresh or stale."""
    rng = np.random.default_rng(seed)
    layer = SafetyLayer(limits, DT, start(cell))
    q, last = [layer.position.copy()], layer.position.copy()
    for _ in range(400):
        kind = rng.integers(4)
        r = (rng.uniform(limits.lower - 1, limits.upper + 1) if kind == 0 else
             last + rng.normal(0, 0.01, 8) if kind == 1 else last if kind == 2 else start(cell))
        last = layer.apply(r, bool(rng.integers(2))).command
        q.append(last)
    assert_within(np.array(q), limits)
