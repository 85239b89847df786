"""The executors (local processes, Ray) and the shards of a run: the same dataset whatever runs
it, a worker that dies costs only its problem, an interrupted run resumed. Real processes and a
real Ray (a local instance; in the slow test, two nodes started with ``ray start``)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import crashing
import pytest

from skillcell.config import load_cell
from skillcell.errors import SkillcellError
from skillcell.planning.dataset import generate, load_dataset
from skillcell.planning.executors import Crashed, ProcessExecutor, RayExecutor, Work
from skillcell.planning.problems import generate_problems
from skillcell.plugins import load_skill

ray = pytest.importorskip("ray")

ROOT = Path(__file__).resolve().parents[1]
CELL = load_cell(ROOT / "cells" / "scrabble-task1.yaml")
SEED = 3


@pytest.fixture(scope="module")
def bundles():
    return {s: load_skill(s, cell=CELL.name) for s in CELL.skills}


@pytest.fixture(scope="module")
def problems():
    return generate_problems(CELL, "training", 8, seed=SEED)


@pytest.fixture(scope="module")
def local_ray():
    """A local Ray instance of two workers, shared by this module's tests."""
    ray.cloudpickle.register_pickle_by_value(crashing)   # not installed: sent to Ray's workers
    with RayExecutor(workers=2) as executor:
        yield executor


@pytest.fixture(scope="module")
def expected(bundles, problems):
    """The dataset solved in this process (one worker), without its wall times."""
    data, _ = generate(CELL, bundles, problems, seed=SEED, jobs=1, progress=False)
    return _timeless(data)


def _timeless(dataset) -> dict:
    """The dataset as its file holds it, each plan's wall time (``seconds``) left out."""
    d = dataset.to_dict()
    for p in d["problems"]:
        p.get("plan", {}).pop("seconds", None)
    return d


@pytest.mark.parametrize("kind", ["processes", "ray"])
def test_an_item_that_kills_its_worker_twice_is_crashed_and_the_rest_done(kind, request):
    executor = request.getfixturevalue("local_ray") if kind == "ray" else ProcessExecutor(2)
    out = dict(executor.run(Work(crashing.nothing, (), crashing.square),
                            [(x, x) for x in range(6)]))
    assert sorted(out) == list(range(6))
    killer = out.pop(crashing.KILLER)
    assert isinstance(killer, Crashed) and "died on it 2 times" in killer.reason, killer
    assert out == {x: x * x for x in range(6) if x != crashing.KILLER}


def test_ray_and_the_process_pool_give_the_same_dataset(bundles, problems, expected, local_ray,
                                                          tmp_path):
    pooled, _ = generate(CELL, bundles, problems, seed=SEED, jobs=2, progress=False,
                         shards=tmp_path / "pool")
    on_ray, _ = generate(CELL, bundles, problems, seed=SEED, executor=local_ray, progress=False,
                         shards=tmp_path / "ray")
    assert _timeless(pooled) == _timeless(on_ray) == expected
    assert len(list((tmp_path / "ray").glob("0*.json"))) == len(problems)


def _pids() -> list[int]:
    return [int(p) for p in os.listdir("/proc") if p.isdigit()]


def _solving_actors() -> list[int]:
    """The pids of this process's Ray workers now solving a problem."""
    mine = []
    for pid in _pids():
        try:
            title = Path(f"/proc/{pid}/cmdline").read_bytes()
        except OSError:
            continue
        if title.startswith(b"ray::_Actor.solve") and _descends(pid, os.getpid()):
            mine.append(pid)
    return mine


def _descends(pid: int, ancestor: int) -> bool:
    while pid > 1:
        try:
            pid = int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])
        except OSError:
            return False
        if pid == ancestor:
            return True
    return False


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
    assert _timeless(result["data"]) == expected   # every problem, solved as by one worker


def test_an_interrupted_bench_resumes_on_ray_without_redoing_finished_problems(tmp_path):
    out = tmp_path / "run"
    command = [sys.executable, "-m", "skillcell", "bench", "task1", "--skills", "plugins",
               "--train", "16", "--validation", "1", "--seed", str(SEED), "--out", str(out),
               "--quiet"]
    first = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    shards = out / "plans.shards"
    while len(list(shards.glob("0*.json"))) < 4 and first.poll() is None:
        time.sleep(0.01)
    first.send_signal(signal.SIGINT)
    assert first.wait(30) != 0, "the run ended before it was interrupted"
    kept = {p.name: p.stat().st_mtime_ns for p in shards.glob("0*.json")}
    assert 4 <= len(kept) < 16, sorted(kept)
    done = subprocess.run(command + ["--resume", "--executor", "ray", "--jobs", "2"],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    after = {p.name: p.stat().st_mtime_ns for p in shards.glob("0*.json")}
    assert len(after) == 16 and all(after[n] == t for n, t in kept.items())
    solved = load_dataset(out / "plans.json", CELL).solved
    assert [s.problem.index for s in solved] == list(range(16))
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


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextmanager
def _two_nodes() -> Iterator[tuple[str, list[subprocess.Popen]]]:
    """A Ray head and a second node on this machine, one CPU each, each started by ``ray start``
    as a process of its own; their address and processes, stopped at the end."""
    port = _free_port()
    temp = tempfile.mkdtemp(prefix="ray", dir="/tmp")   # short: Ray's sockets live in it
    start = [sys.executable, "-m", "ray.scripts.scripts", "start", "--num-cpus", "1",
             "--object-store-memory", str(100 * 2**20), "--block"]
    nodes = [subprocess.Popen(start + ["--head", "--port", str(port), "--temp-dir", temp,
                                       "--include-dashboard", "false"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        _wait_for_cpus(port, 1, nodes)
        nodes.append(subprocess.Popen(start + ["--address", f"127.0.0.1:{port}"],
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        _wait_for_cpus(port, 2, nodes)
        yield f"127.0.0.1:{port}", nodes
    finally:
        for node in reversed(nodes):
            node.send_signal(signal.SIGTERM)
            node.wait(60)


@pytest.mark.slow
def test_a_dataset_generated_across_two_ray_nodes(bundles, tmp_path):
    problems = generate_problems(CELL, "training", 40, seed=SEED)   # enough for both to get some
    with _two_nodes() as (address, _), RayExecutor(address) as executor:
        assert executor.workers == 2
        data, _ = generate(CELL, bundles, problems, seed=SEED, executor=executor,
                           progress=False, shards=tmp_path / "shards")
    assert len(executor.nodes) == 2, executor.nodes   # each node solved some problems
    assert sum(executor.nodes.values()) == len(problems)
    alone, _ = generate(CELL, bundles, problems, seed=SEED, jobs=1, progress=False)
    assert _timeless(data) == _timeless(alone)


@pytest.mark.slow
def test_a_lost_node_costs_only_the_problem_it_was_solving(bundles, tmp_path):
    problems = generate_problems(CELL, "training", 40, seed=SEED)
    shards, result = tmp_path / "shards", {}
    with _two_nodes() as (address, nodes), RayExecutor(address) as executor:
        def solve():
            result["data"], _ = generate(CELL, bundles, problems, seed=SEED, executor=executor,
                                         progress=False, shards=shards)

        runner = threading.Thread(target=solve)
        runner.start()
        while len(list(shards.glob("0*.json"))) < 10 and runner.is_alive():
            time.sleep(0.01)
        assert runner.is_alive(), "the run ended before the node was lost"
        second = nodes[1].pid   # the node is lost: its ray start and all it started, at once
        for pid in [p for p in _pids() if _descends(p, second)] + [second]:
            os.kill(pid, signal.SIGKILL)
        runner.join(180)
    assert not runner.is_alive()
    assert len(executor.nodes) == 2 and sum(executor.nodes.values()) == len(problems)
    alone, _ = generate(CELL, bundles, problems, seed=SEED, jobs=1, progress=False)
    assert _timeless(result["data"]) == _timeless(alone)


def _wait_for_cpus(port: int, cpus: int, nodes: list[subprocess.Popen]) -> None:
    """Until the cluster at ``port`` has ``cpus`` CPUs (its nodes still running)."""
    probe = (f"import ray; ray.init(address='127.0.0.1:{port}', log_to_driver=False); "
             "print(int(ray.cluster_resources().get('CPU', 0)))")
    for _ in range(60):
        assert all(n.poll() is None for n in nodes), "a ray start process ended"
        got = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True)
        if got.returncode == 0 and got.stdout.strip() == str(cpus):
            return
        time.sleep(1)
    raise AssertionError(f"the cluster never had {cpus} CPUs")
