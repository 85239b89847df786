"""The latency between skills: the stopwatch's parts, and Task-1 decisions on the emulated arm
(PyBullet DIRECT) recording theirs, summarised in the benchmark report beside t_E."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from skillcell.config import load_cell
from skillcell.execution.latency import PARTS, Latency, describe
from skillcell.execution.motion import MotionPath
from skillcell.planning import benchmark
from skillcell.planning.dataset import generate
from skillcell.planning.gtn import learn_gtn
from skillcell.planning.online import OnlineLoop
from skillcell.planning.problems import draw_problem, generate_problems
from skillcell.planning.summary import markdown_table
from skillcell.plugins import load_driver, load_skills
from skillcell.schema import validate

ROOT = Path(__file__).resolve().parents[1]
CELL = load_cell(ROOT / "cells" / "scrabble-task1.yaml")


def test_a_part_inside_another_counts_for_itself_only_and_the_rest_is_checks():
    clock = Latency()
    with clock.part("gtn"):
        time.sleep(0.02)
        with clock.part("ik"):
            time.sleep(0.03)
    time.sleep(0.01)
    lap = clock.stop()
    assert 20 <= lap["gtn"] < 45 and 30 <= lap["ik"] < 55 and 10 <= lap["checks"] < 35   # ms
    assert lap["total"] == pytest.approx(sum(lap[p] for p in (*PARTS, "checks")), rel=1e-9)
    assert clock.calls == {"gtn": 1, "retrieval": 0, "ik": 1, "settle": 0}
    clock.start()   # a new latency: the lap stays until the next stop
    assert clock.lap is lap and clock.stop()["gtn"] == 0.0


@pytest.fixture(scope="module")
def episodes():
    bundles = load_skills(CELL)
    data, _ = generate(CELL, bundles, generate_problems(CELL, "training", 30, seed=11), seed=11,
                       jobs=1, progress=False)
    gtn = learn_gtn(CELL, data.plans)
    driver = load_driver(CELL)
    motion = MotionPath(CELL.robot, driver)
    try:
        runs = []
        for k in range(4):
            runs.append(OnlineLoop(CELL, gtn, bundles, motion).solve(
                draw_problem(CELL, "validation", k, 7, driver)))
            if len(runs[-1].skills) >= 3:
                break
        yield data, gtn, runs
    finally:
        driver.close()


@pytest.mark.slow
def test_every_skill_started_records_its_latency_and_the_cycle_time_exceeds_the_motion(episodes):
    _, _, runs = episodes
    episode = runs[-1]
    started = [d for d in episode.decisions if "latency_ms" in d]
    assert len(started) == len(episode.skills) >= 3, (episode.reason, episode.skills)
    for i, d in enumerate(started):
        lap, calls = d["latency_ms"], d["latency_calls"]
        assert lap["total"] == pytest.approx(sum(lap[p] for p in (*PARTS, "checks")))
        assert calls["gtn"] >= 1 and calls["retrieval"] >= 1 and calls["ik"] >= 1
        assert lap["gtn"] >= d["t_ms"] * 0.5   # t_E is inside the loop's own query
        assert (calls["settle"] >= 1) == (i > 0) and (d["settle_s"] > 0) == (i > 0)
    settles = sum(d["settle_s"] for d in started)
    assert episode.motion_s > 0 and episode.cycle_s >= episode.motion_s + settles


@pytest.mark.slow
def test_the_report_and_its_tables_carry_the_latency_beside_t_e(episodes):
    data, gtn, runs = episodes
    report = benchmark._report(CELL, data, 1.0, gtn, 0.1, runs, 7)
    validate(report, "bench-report")
    laps = [d["latency_ms"] for e in runs for d in e.decisions if "latency_ms" in d]
    latency = report["latency_ms"]
    assert latency["decisions"] == len(laps)
    assert latency["total"]["median"] >= latency["deciding"]["median"] > 0
    assert latency["total"]["p99"] >= latency["total"]["p90"] >= latency["total"]["median"]
    moved = [e for e in runs if e.motion_s > 0]
    assert [c["problem"] for c in report["cycle"]["each"]] == [e.problem.index for e in moved]
    assert report["cycle"]["ratio"]["median"] > 1
    text = benchmark.table(report)
    assert "t_E: one GTN query" in text and "latency: motion end to next start" in text
    entry = {"task": "task1", "cell": CELL.name, "status": "ok", "report": report, "paper": None}
    table = markdown_table({"skillcell_version": "0", "options": {}, "tasks": [entry]})
    assert "- task1 (scrabble-task1): " in table and "x motion time median" in table


def test_a_latency_is_described_in_one_line_by_part():
    lap = {"total": 37.04, "gtn": 2.7, "retrieval": 12.2, "ik": 15.0, "settle": 2.2, "checks": 4.94}
    assert describe(lap) == ("latency 37.0 ms (gtn 2.7, retrieval 12.2, ik 15.0, settle 2.2, "
                             "checks 4.9)")
    assert describe({"total": 5.0}) == "latency 5.0 ms"   # a peer's lap without parts
