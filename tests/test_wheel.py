"""The built wheel, installed in a fresh virtual environment outside the checkout, runs every
command a user starts with: the shipped cells by name, the plugins through their entry points,
and a cell on the bus answering a remote client."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from loopback import task1_on_free_port

ROOT = Path(__file__).resolve().parents[1]
pytestmark = [pytest.mark.slow, pytest.mark.realtime]


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    """The ``bin`` folder of a fresh venv with the wheel built from this checkout installed."""
    tmp = tmp_path_factory.mktemp("wheel")
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(tmp),
                    str(ROOT)], check=True, cwd=tmp)
    wheel = next(tmp.glob("skillcell-*.whl"))
    subprocess.run([sys.executable, "-m", "venv", str(tmp / "venv")], check=True)
    subprocess.run([str(tmp / "venv" / "bin" / "python"), "-m", "pip", "install", "-q", str(wheel)],
                   check=True, cwd=tmp)
    return tmp / "venv" / "bin"


def skillcell(bin_: Path, *args: str, cwd: Path) -> str:
    done = subprocess.run([str(bin_ / "skillcell"), *args], capture_output=True, text=True,
                          cwd=cwd, timeout=300, env={**os.environ, "PYTHONPATH": ""})
    assert done.returncode == 0, done.stderr
    return done.stdout


def test_the_installed_wheel_runs_every_command_outside_the_checkout(installed, tmp_path,
                                                                     task1_gtn_file):
    assert "skillcell.skills" in skillcell(installed, "plugins", cwd=tmp_path)
    listed = skillcell(installed, "cell", "list", cwd=tmp_path)
    assert all(name in listed for name in ("task1", "task2", "task3", "assembly"))
    assert "is valid" in skillcell(installed, "cell", "check", "task1", cwd=tmp_path)
    assert "--train" in skillcell(installed, "bench", "--help", cwd=tmp_path)
    task1_on_free_port(tmp_path)
    run = subprocess.Popen([str(installed / "skillcell"), "run", "cell.yaml", "--gtn",
                            str(task1_gtn_file)], cwd=tmp_path, stdout=subprocess.DEVNULL,
                           stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 90
        while True:
            done = subprocess.run([str(installed / "skillcell"), "remote", "cell.yaml", "status"],
                                  capture_output=True, text=True, cwd=tmp_path, timeout=120)
            if (done.returncode == 0 and '"alive"' in done.stdout) or time.monotonic() > deadline:
                break
            time.sleep(1)
        assert '"kernel": "idle"' in done.stdout and '"driver": "alive"' in done.stdout, done
    finally:
        run.terminate()
        run.wait(timeout=30)
