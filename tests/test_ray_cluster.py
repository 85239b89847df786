"""Plan generation on a Ray cluster of two nodes on this machine, a head and a second node, each
started with ``ray start --num-cpus 1`` as a process of its own (in a module of its own: a
process joins one Ray cluster at a time, and the executor tests keep a local instance)."""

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

import pytest
from executor_helpers import descends, pids, timeless

from skillcell.config import load_cell
from skillcell.planning.dataset import generate
from skillcell.planning.executors import RayExecutor
from skillcell.planning.problems import generate_problems
from skillcell.plugins import load_skills

pytestmark = pytest.mark.ray

pytest.importorskip("ray")

ROOT = Path(__file__).resolve().parents[1]
CELL = load_cell(ROOT / "cells" / "scrabble-task1.yaml")
SEED = 3


@pytest.fixture(scope="module")
def bundles():
    return load_skills(CELL)


@pytest.fixture(scope="module")
def problems():
    return generate_problems(CELL, "training", 40, seed=SEED)   # enough for both nodes


@pytest.fixture(scope="module")
def alone(bundles, problems):
    """The dataset solved in this process, without its wall times."""
    return timeless(generate(CELL, bundles, problems, seed=SEED, jobs=1, progress=False)[0])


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
def test_a_dataset_generated_across_two_ray_nodes(bundles, problems, alone, tmp_path):
    with _two_nodes() as (address, _), RayExecutor(address) as executor:
        assert executor.workers == 2
        data, _ = generate(CELL, bundles, problems, seed=SEED, executor=executor,
                           progress=False, shards=tmp_path / "shards")
    assert len(executor.nodes) == 2, executor.nodes   # each node solved some problems
    assert sum(executor.nodes.values()) == len(problems)
    assert timeless(data) == alone


@pytest.mark.slow
def test_a_lost_node_costs_only_the_problem_it_was_solving(bundles, problems, alone, tmp_path):
    shards, result = tmp_path / "shards", {}
    with _two_nodes() as (address, nodes), RayExecutor(address) as executor:
        def solve():
            result["data"], _ = generate(CELL, bundles, problems, seed=SEED, executor=executor,
                                         progress=False, shards=shards)

        runner = threading.Thread(target=solve)
        runner.start()
        while ((len(list(shards.glob("0*.json"))) < 10 or len(executor.nodes) < 2)
               and runner.is_alive()):   # both nodes at work (the second may start late)
            time.sleep(0.01)
        assert runner.is_alive(), "the run ended before the node was lost"
        second = nodes[1].pid   # the node is lost: its ray start and all it started, at once
        for pid in [p for p in pids() if descends(p, second)] + [second]:
            os.kill(pid, signal.SIGKILL)
        runner.join(180)
    assert not runner.is_alive()
    assert len(executor.nodes) == 2 and sum(executor.nodes.values()) == len(problems)
    assert timeless(result["data"]) == alone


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
