"""The executors (local processes, Ray) and the shards of a run: the same dataset whatever runs
it, a worker that dies costs only its problem, an interrupted run resumed. Real processes and a
real, local Ray instance (two nodes: ``test_ray_cluster.py``)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import executor_helpers
import pytest
from executor_helpers import descends, pids, timeless

from skillcell.config import load_cell
from skillcell.errors import SkillcellError
from skillcell.planning.dataset import generate, load_dataset
from skillcell.planning.executors import Crashed, ProcessExecutor, RayExecutor, Work
from skillcell.planning.problems import generate_problems
from skillcell.plugins import load_skills

pytestmark = pytest.mark.ray

ray = pytest.importorskip("ray")

ROOT = Path(__file__).resolve().parents[1]
CELL = load_cell(ROOT / "cells" / "scrabble-task1.yaml")
SEED = 3


@pytest.fixture(scope="module")
def bundles():
    return load_skills(CELL)


@pytest.fixture(scope="module")
def problems():
    return generate_problems(CELL, "training", 8, seed=SEED)


@pytest.fixture(scope="module")
def local_ray():
    """A local Ray instance of two workers, shared by this module's tests."""
    ray.cloudpickle.register_pickle_by_value(executor_helpers)   # not installed: sent to Ray's workers
    with RayExecutor(workers=2) as executor:
        yield executor


@pytest.fixture(scope="module")
def expected(bundles, problems):
    """The dataset solved in this process (one worker), without its wall times."""
    data, _ = generate(CELL, bundles, problems, seed=SEED, jobs=1, progress=False)
    return timeless(data)


@pytest.mark.parametrize("kind", ["processes", "ray"])
def test_an_item_that_kills_its_worker_twice_is_crashed_and_the_rest_done(kind, request):
    executor = request.getfixturevalue("local_ray") if kind == "ray" else ProcessExecutor(2)
    out = dict(executor.run(Work(executor_helpers.nothing, (), executor_helpers.square),
                            [(x, x) for x in range(6)]))
    assert sorted(out) == list(range(6))
    killer = out.pop(executor_helpers.KILLER)
    assert isinstance(killer, Crashed) and "died on it 2 times" in killer.reason, killer
    assert out == {x: x * x for x in range(6) if x != executor_helpers.KILLER}


def test_ray_and_the_process_pool_give_the_same_dataset(bundles, problems, expected, local_ray,
                                                          tmp_path):
    pooled, _ = generate(CELL, bundles, problems, seed=SEED, jobs=2, progress=False,
                         shards=tmp_path / "pool")
    on_ray, _ = generate(CELL, bundles, problems, seed=SEED, executor=local_ray, progress=False,
                         shards=tmp_path / "ray")
    assert timeless(pooled) == timeless(on_ray) == expected
    assert len(list((tmp_path / "ray").glob("0*.json"))) == len(problems)


def _solving_actors() -> list[int]:
    """The pids of this process's Ray workers now solving a problem."""
    mine = []
    for pid in pids():
        try:
            title = Path(f"/proc/{pid}/cmdline").read_bytes()
        except OSError:
            continue
        if title.startswith(b"ray::_Actor.solve") and descends(pid, os.getpid()):
            mine.append(pid)
    return mine


def test_a_ray_worker_killed_mid_problem_costs_only_that_problem(bundles, problems, expected,
                                                                  local_ray, tmp_path):
    shards = tmp_path / "plans.shards"
    result = {}

    def solve():
        result["data"], _ = generate(CELL, bundles, problems, seed=SEED, executor=local_ray,
                                     progress=False, shards=shards)

    runner = threading.Thread(target=solve)
    runner.start()
    killed = None
    deadline = time.monotonic() + 60
    while killed is None and runner.is_alive() and time.monotonic() < deadline:
        busy = _solving_actors() if len(list(shards.glob("0*.json"))) >= 1 else []
        if busy:
            os.kill(busy[0], signal.SIGKILL)
            killed = busy[0]
        time.sleep(0.005)
    runner.join(120)
    assert killed is not None, "no worker was caught solving a problem"
    assert timeless(result["data"]) == expected   # every problem, solved as by one worker


TRAIN = 16   # training problems of the interrupted bench


def test_an_interrupted_bench_resumes_on_ray_without_redoing_finished_problems(tmp_path):
    out = tmp_path / "run"
    # every planner runs on Ray after the resume, the two search baselines on a budget of one
    # state: at Hb-mp's default of 40 its one validation problem took minutes (and failed)
    command = [sys.executable, "-m", "skillcell", "bench", "task1", "--skills", "plugins",
               "--train", str(TRAIN), "--validation", "1", "--seed", str(SEED), "--out", str(out),
               "--hb-mp-expansions", "1", "--hb-lfd-expansions", "1", "--quiet"]
    # a shell's background job ignores SIGINT, and a child inherits that: handled here, the child
    # starts with the default and Python turns SIGINT into KeyboardInterrupt as on a terminal
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        first = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    finally:
        signal.signal(signal.SIGINT, previous)
    shards = out / "plans.shards"
    while len(list(shards.glob("0*.json"))) < 4 and first.poll() is None:
        time.sleep(0.01)
    first.send_signal(signal.SIGINT)
    assert first.wait(30) != 0, "the run ended before it was interrupted"
    kept = {p.name: p.stat().st_mtime_ns for p in shards.glob("0*.json")}
    assert 4 <= len(kept) < TRAIN, sorted(kept)
    done = subprocess.run(command + ["--resume", "--executor", "ray", "--jobs", "2"],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    after = {p.name: p.stat().st_mtime_ns for p in shards.glob("0*.json")}
    assert len(after) == TRAIN and all(after[n] == t for n, t in kept.items())
    solved = load_dataset(out / "plans.json", CELL).solved
    assert [s.problem.index for s in solved] == list(range(TRAIN))
    assert "Ray: 2 workers" in done.stdout and (out / "episodes.shards" / "0000.json").exists()


def test_resume_refuses_shards_of_another_seed_naming_it(bundles, problems, tmp_path):
    generate(CELL, bundles, problems[:1], seed=SEED, jobs=1, progress=False, shards=tmp_path)
    with pytest.raises(SkillcellError, match="field /seed: --resume: the shards were made with 3"):
        generate(CELL, bundles, problems[:1], seed=SEED + 1, jobs=1, progress=False,
                 shards=tmp_path, resume=True)
    with pytest.raises(SkillcellError, match="/provenance/search/expansions"):
        generate(CELL, bundles, problems[:1], seed=SEED, jobs=1, progress=False,
                 shards=tmp_path, resume=True, expansions=10)


def test_an_unreachable_ray_address_is_refused_naming_it():
    with socket.socket() as s:   # a port nothing listens on
        s.bind(("127.0.0.1", 0))
        address = f"127.0.0.1:{s.getsockname()[1]}"
    with pytest.raises(SkillcellError, match=f"--ray-address: no Ray cluster answers.*{address}"):
        RayExecutor(address).__enter__()
