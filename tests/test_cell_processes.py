"""The cell's processes as `skillcell run` and `skillcell driver` start them: the driver starts in
a defined state, and it does not outlive the kernel that started it, however that one ends."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from loopback import task1_on_free_port, wait_for

from skillcell.bus.codec import decode
from skillcell.bus.keys import Keys
from skillcell.bus.session import open_session
from skillcell.config import load_cell
from skillcell.placement import home_placements

pytestmark = [pytest.mark.slow, pytest.mark.realtime]
START_S = 60.0


def skillcell(*args: str, out: Path) -> subprocess.Popen:
    with open(out, "w") as f:
        return subprocess.Popen([sys.executable, "-m", "skillcell", *args], stdout=f,
                                stderr=subprocess.STDOUT)


def running(pid: int) -> bool:
    """The process exists and is not a zombie."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def children(pid: int) -> list[int]:
    return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]


def test_a_driver_started_without_a_problem_starts_with_the_arm_and_objects_at_home(tmp_path):
    """It used to start with the arm at the URDF's zeros (joint 4 outside its limits) and the
    objects parked under the table, falling."""
    path = task1_on_free_port(tmp_path)
    cell = load_cell(path)
    states = []
    with open_session(cell, "kernel") as session:
        sub = session.declare_subscriber(Keys(cell.name).state, lambda s: states.append(
            decode(s.payload.to_bytes(), "bus-state", str(s.key_expr))))
        driver = skillcell("driver", str(path), out=tmp_path / "driver.out")
        try:
            wait_for(lambda: len(states) > 500, START_S, "states")
        finally:
            driver.send_signal(signal.SIGTERM)
            driver.wait(timeout=15)
            sub.undeclare()
    state = states[-1]
    assert np.allclose(state["joints"], cell.robot.home, atol=0.01)
    for name, pose in home_placements(cell).items():
        assert np.allclose(state["objects"][name][:3], pose[:3], atol=0.01), name


def test_the_driver_of_skillcell_run_ends_when_its_kernel_is_killed(tmp_path, task1_gtn_file):
    path = task1_on_free_port(tmp_path)
    kernel = skillcell("run", str(path), "--gtn", str(task1_gtn_file), out=tmp_path / "run.out")
    try:
        driver = wait_for(lambda: children(kernel.pid), START_S, "driver process")[0]
        wait_for(lambda: "driver driver of" in (tmp_path / "run.out").read_text(), START_S,
                 "driver up")
        os.kill(kernel.pid, signal.SIGKILL)                 # no handler runs
        kernel.wait(timeout=10)
        wait_for(lambda: not running(driver), 10, "end of the orphaned driver")
    finally:
        if kernel.poll() is None:
            kernel.kill()
        for pid in children(kernel.pid) if running(kernel.pid) else []:
            os.kill(pid, signal.SIGKILL)
    assert "parent" in (tmp_path / "run.out").read_text()   # it said why it stopped


def test_a_driver_whose_parent_is_not_the_one_named_stops_at_once(tmp_path):
    path = task1_on_free_port(tmp_path)
    driver = skillcell("driver", str(path), "--parent", "1", out=tmp_path / "driver.out")
    assert driver.wait(timeout=START_S) == 0
    assert "parent 1 is gone" in (tmp_path / "driver.out").read_text()
