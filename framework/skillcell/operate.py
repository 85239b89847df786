"""Operating a cell from the command line: ``skillcell run`` (kernel and driver in one go),
``skillcell kernel``, ``skillcell driver``, ``skillcell remote`` (the operator's client),
``skillcell replay`` (an execution log back onto the bus, or printed), ``skillcell teleop``
(the arm from the keyboard) and ``skillcell demos record`` (demonstrations from the bus)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from skillcell.bus.foxglove import FoxgloveScene
from skillcell.bus.keys import Keys
from skillcell.bus.log import BusRecorder, replay
from skillcell.bus.remote import Remote
from skillcell.bus.session import kernel_listen, open_session, pin_to
from skillcell.config import Cell
from skillcell.errors import SkillcellError
from skillcell.execution.latency import describe
from skillcell.execution.perception import perceived
from skillcell.placement import home_placements
from skillcell.planning.completion import Completion, Learning
from skillcell.planning.dataset import load_dataset
from skillcell.planning.gtn import GTN
from skillcell.planning.problems import draw_problem
from skillcell.plugins import load_driver, load_hooks, load_planner, load_skills
from skillcell.skills.bundle import SkillBundle

PROBLEM_SEED = 0   # --problem K: validation problem K under this seed, as `skillcell bench` draws them
PARENT_WATCH_S = 0.2   # s between two checks that a driver's parent kernel is still there
_PRINT = threading.Lock()   # events and explanations come from two threads: whole lines each


def default_gtn(cell: Cell) -> Path:
    """Where ``skillcell bench`` writes the cell's GTN."""
    return Path("runs") / cell.name / "gtn.json"


def problem_goal(cell: Cell, index: int) -> dict[str, np.ndarray]:
    """The goal of validation problem ``index`` (drawn on an emulated cell of the config)."""
    driver = load_driver(cell, gui=False)
    try:
        return draw_problem(cell, "validation", index, PROBLEM_SEED, driver).goal
    finally:
        driver.close()


def until_signalled(stop: threading.Event) -> None:
    """Set ``stop`` on SIGINT or SIGTERM."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())


def watch_parent(parent: int, stop: threading.Event) -> None:
    """Set ``stop`` once process ``parent`` is no longer this process's parent (it died: the
    child was handed to another), checked every ``PARENT_WATCH_S``."""
    def watch() -> None:
        while not stop.wait(PARENT_WATCH_S):
            if os.getppid() != parent:
                print(f"parent {parent} is gone: stopping", flush=True)
                stop.set()
    threading.Thread(target=watch, name="skillcell-parent-watch", daemon=True).start()


def run_driver(cell: Cell, *, problem: int | None = None, gui: bool | None = None,
               name: str = "driver", cpus: list[int] | None = None, parent: int | None = None) -> int:
    """The cell's driver on the bus in real time until SIGINT/SIGTERM (or, with ``parent``, until
    that process is gone); the emulated cell starts with the arm home and every object at its
    home, or with ``problem`` in validation problem ``problem``'s initial state; on ``cpus`` only.
    Its object poses are published as the config's ``driver/perception`` sees them."""
    from skillcell.bus.driver_node import DriverNode
    pin_to(cpus)
    truth = load_driver(cell, gui=gui)
    if problem is not None:
        objects = draw_problem(cell, "validation", problem, PROBLEM_SEED, truth).initial
    else:
        objects = home_placements(cell)
    driver = perceived(truth, cell.driver.perception)   # the config's camera, if not exact
    driver.reset(cell.robot.home, cell.robot.gripper_max, objects)
    session = open_session(cell, "driver")
    node = DriverNode(cell, driver, session, name)
    stop = threading.Event()
    until_signalled(stop)
    if parent is not None:
        watch_parent(parent, stop)
    loop = threading.Thread(target=node.run, daemon=True)
    loop.start()
    print(f"driver {name} of {cell.name}: {cell.driver.plugin} at {cell.driver.control_rate_hz:g} Hz "
          f"on {Keys(cell.name).state}", flush=True)
    while not stop.wait(0.2) and loop.is_alive():
        pass
    node.close()
    loop.join(timeout=2)
    node.undeclare()
    session.close()
    driver.close()
    print(f"driver {name}: {node.seq} cycles, {node.overruns} overruns", flush=True)
    return 0


def _print_event(event: dict[str, Any]) -> None:
    bits = [event["kind"]] + [str(event[k]) for k in ("goal", "skill", "reason") if event.get(k)]
    if event.get("operator"):
        bits.append(f"(by {event['operator']})")
    if event["kind"] == "goal_finished":
        bits.append("reached" if event.get("reached") else "NOT reached")
        bits.append(" ".join(event.get("skills", [])))
    if event.get("latency_ms"):
        bits.append(describe(event["latency_ms"]))
    with _PRINT:
        print(time.strftime("%H:%M:%S", time.localtime(event["time"])), " ".join(bits), flush=True)


def run_kernel(cell: Cell, *, gtn: Path | None = None, log: Path | None = None,
               driver: list[str] | None = None, goal_problem: int | None = None, once: bool = False,
               cpus: list[int] | None = None, web: int | None = None,
               completion: float | None = None, learn: bool = False) -> int:
    """The kernel on the bus until SIGINT/SIGTERM (or, with ``once``, until its first goal ends).
    ``driver``: a command line started as the cell's driver beside it (``skillcell run``) and
    stopped with it. ``web``: serve the cell's web page on this port (``skillcell web``, a child
    process stopped with it). ``goal_problem``: pursue validation problem K's goal as soon as the
    driver is up. ``log``: record the bus to this MCAP file. ``cpus``: run on these CPUs only.
    ``completion``: where the GTN stops short of a goal, the search takes over for up to that
    many s; with ``learn``, each plan it completes is learned (:func:`kernel_completion`)."""
    from skillcell.kernel import Kernel
    pin_to(cpus)
    gtn_path = gtn or default_gtn(cell)
    if not gtn_path.is_file():
        raise SkillcellError(f"no GTN at {gtn_path}: learn one with `skillcell bench` (it writes "
                             f"{default_gtn(cell)}) or name one with --gtn")
    bundles = load_skills(cell)
    model = load_planner(cell, "online", bundles).load(gtn_path)
    hooks = load_hooks()
    for failed in hooks.failed:
        print(f"plugin {failed.name} ({failed.distribution}) failed to load: {failed.error}", file=sys.stderr)
    session = open_session(cell, "kernel")
    recorder = BusRecorder(session, cell.name, log, FoxgloveScene(cell)) if log else None
    kernel = Kernel(cell, session, model, bundles, hooks,
                    kernel_completion(cell, model, gtn_path, bundles, completion, learn))
    child = subprocess.Popen(driver) if driver else None
    page = subprocess.Popen(web_command(cell, web, gtn_path)) if web is not None else None
    stop = threading.Event()
    until_signalled(stop)
    remote = Remote(cell, session)
    print(f"kernel of {cell.name}: GTN {gtn_path}, {len(bundles)} skills; bus {cell.bus.mode} mode, "
          f"listening on {kernel_listen(cell)}{' (secured)' if cell.bus.tls else ''}", flush=True)
    code = 0
    try:
        goal_id = None
        if goal_problem is not None:
            goal = problem_goal(cell, goal_problem)
            deadline = time.monotonic() + 60
            while kernel.driver_status != "alive" and time.monotonic() < deadline and not stop.is_set():
                time.sleep(0.1)
            goal_id = f"problem-{goal_problem}"
            kernel.submit(goal_id, goal, "kernel")
        def ended() -> bool:
            return stop.is_set() or (child is not None and child.poll() is not None)

        for event in remote.events(until=ended):
            _print_event(event)
            if once and event["kind"] == "goal_finished" and (goal_id is None or event["goal"] == goal_id):
                code = 0 if event.get("reached") else 1
                break
    finally:
        remote.close()
        kernel.close()
        if recorder is not None:
            recorder.close()
            print(f"execution log: {log} ({recorder.written} messages; {recorder.refused} malformed, "
                  "not written)", flush=True)
        for process in (child, page):
            if process is not None:
                process.send_signal(signal.SIGTERM)
                try:
                    process.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    process.kill()
        session.close()
    return code


def kernel_completion(cell: Cell, gtn: GTN, path: Path, bundles: Mapping[str, SkillBundle],
                      limit: float | None, learn: bool) -> Completion | None:
    """The kernel's completion by the search for ``limit`` s (None: none). With ``learn``, the
    training plans are the dataset the GTN file ``path`` names (``provenance.dataset``, beside
    it, as ``skillcell bench`` writes it), the completed plans are kept in
    ``<stem>-online-plans.json`` beside it, and the GTN file is rewritten with each."""
    if limit is None:
        if learn:
            raise SkillcellError("learning from completed plans needs the completion: give "
                                 "--completion S too")
        return None
    search = load_planner(cell, "search", bundles, time_limit=limit)
    if not learn:
        return Completion(search, limit)
    name = gtn.provenance.get("dataset")
    beside = isinstance(name, str) and name not in ("", ".", "..") and Path(name).name == name
    plans = path.parent / name if beside else None   # a file name, not a path elsewhere
    if plans is None or not plans.is_file():
        raise SkillcellError(f"cannot learn from completed plans: the GTN's training plans "
                             f"({name or 'not named'}) are not beside it", path=path,
                             field="/provenance/dataset", value=name)
    training = load_dataset(plans, cell).plans
    learner = load_planner(cell, "online", bundles)
    kept = {k: v for k, v in gtn.provenance.items() if k in ("dataset", "seed")}
    return Completion(search, limit, Learning(learner.learn, cell, training, path,
                                              path.with_name(f"{path.stem}-online-plans.json"),
                                              kept))


def driver_command(cell: Cell, problem: int | None, gui: bool | None, cpus: list[int] | None = None
                   ) -> list[str]:
    """The command line of ``skillcell driver`` for ``cell``, a child of this process that ends
    when this one does (its own process: the driver's control loop then never waits on the
    kernel's interpreter)."""
    cmd = [sys.executable, "-m", "skillcell", "driver", str(cell.path), "--parent", str(os.getpid())]
    if problem is not None:
        cmd += ["--problem", str(problem)]
    if gui:
        cmd += ["--gui"]
    if cpus:
        cmd += ["--cpus", ",".join(map(str, cpus))]
    return cmd


def web_command(cell: Cell, port: int, gtn: Path) -> list[str]:
    """The command line of ``skillcell web`` for ``cell`` on ``port``, drawing ``gtn``, a child
    of this process that ends when this one does."""
    return [sys.executable, "-m", "skillcell", "web", str(cell.path), "--port", str(port),
            "--gtn", str(gtn), "--parent", str(os.getpid())]


def split_cpus() -> tuple[list[int], list[int]] | None:
    """CPUs for the kernel and for the driver, one apart from the other, or ``None`` with one CPU."""
    available = sorted(os.sched_getaffinity(0))
    return None if len(available) < 2 else (available[1:], available[:1])


def parse_poses(texts: list[str], cell: Cell) -> dict[str, np.ndarray]:
    """``OBJECT=x,y,z,qx,qy,qz,qw`` (m) -> object -> pose (7,)."""
    poses = {}
    for text in texts:
        name, _, values = text.partition("=")
        if name not in cell.objects:
            raise SkillcellError(f"--pose {text!r}: the cell has no object {name!r} "
                                 f"(objects: {', '.join(cell.objects)})")
        try:
            pose = np.array([float(v) for v in values.split(",")])
        except ValueError:
            pose = np.zeros(0)
        if pose.shape != (7,) or np.linalg.norm(pose[3:]) < 1e-9:
            raise SkillcellError(f"--pose {text!r}: expected {name}=x,y,z,qx,qy,qz,qw "
                                 "(m, a nonzero quaternion)")
        poses[name] = pose
    return poses


def remote(cell: Cell, action: str, *, poses: list[str] | None = None, problem: int | None = None,
           wait: bool = True, timeout: float = 300.0, reason: str | None = None,
           duration: float | None = None, as_json: bool = False, explain: bool = False,
           operator: str | None = None) -> int:
    """The operator's client: one action against the cell's kernel, as ``operator``."""
    client = Remote(cell, operator=operator)
    try:
        client.wait_for_kernel()
        if action == "status" or action == "plan":
            goal = None
            if action == "plan" and (poses or problem is not None):
                goal = parse_poses(poses or [], cell) if poses else problem_goal(cell, problem)
            answer = client.status() if action == "status" else client.plan(goal)
            print(json.dumps(answer, indent=None if as_json else 1))
            return 0
        if action == "watch":
            sub = client.session.declare_subscriber(client.keys.explain, _explanation_printer(as_json)) \
                if explain else None
            print(f"watching {cell.name}: events{', explanations' if explain else ''}",
                  file=sys.stderr, flush=True)
            try:
                for event in client.events(duration):
                    if as_json:
                        with _PRINT:
                            print(json.dumps(event), flush=True)
                    else:
                        _print_event(event)
            finally:
                if sub is not None:
                    sub.undeclare()
            return 0
        if action == "goal":
            if bool(poses) == (problem is not None):
                raise SkillcellError("goal needs either --pose OBJECT=x,y,z,qx,qy,qz,qw (repeatable) "
                                     "or --problem K")
            goal = parse_poses(poses, cell) if poses else problem_goal(cell, problem)
            gid = client.send_goal(goal)
            print(f"goal {gid} sent", flush=True)
            if not wait:
                return 0
            event = client.wait_goal(gid, timeout, on_event=None if as_json else _print_event)
            if as_json:
                print(json.dumps(event))
            return 0 if event.get("reached") else 1
        client.command(action, reason)
        print(f"{action} sent", flush=True)
        return 0
    finally:
        client.close()


def _explanation_printer(as_json: bool):
    """A callback printing each ``explain`` message: as JSON, or as ``skillcell explain`` does."""
    from skillcell.bus.codec import BusMessageError, decode
    from skillcell.planning.explain import explain_decision

    def show(sample) -> None:
        try:
            d = decode(sample.payload.to_bytes(), "bus-explain", str(sample.key_expr))
        except BusMessageError as e:
            print(f"malformed explanation: {e}", file=sys.stderr, flush=True)
            return
        with _PRINT:
            print(json.dumps(d) if as_json else "\n".join(explain_decision(d)), flush=True)
    return show


def replay_log(path: Path, cell: Cell | None, *, speed: float, keys: str | None, printing: bool,
               wait: float = 1.0) -> int:
    """Print an execution log, or publish it again on ``cell``'s bus (standing in for the
    kernel's endpoint, so run it while the cell's kernel is down), ``wait`` s after opening the
    session so that subscribers can connect. A cut log is replayed up to the cut, and stderr
    says how much that was."""
    if printing:
        def emit(key: str, data: bytes) -> None:
            print(key, data.decode())
        n, recovery = replay(path, emit, speed=speed, keys=keys)
        print(f"{n} messages", file=sys.stderr)
    else:
        if cell is None:
            raise SkillcellError("replay onto a bus needs --cell CELL (its bus settings); or "
                                 "--print")
        session = open_session(cell, "kernel")
        time.sleep(wait)
        try:
            n, recovery = replay(path, lambda key, data: session.put(key, data), speed=speed,
                                 keys=keys)
        finally:
            session.close()
        print(f"{n} messages replayed from {path}", file=sys.stderr)
    if recovery.damage is not None:
        print(f"{path}: {recovery.describe()} (`skillcell log repair {path}` rewrites it whole)",
              file=sys.stderr)
    return 0


def teleop_keyboard(cell: Cell, *, operator: str | None = None, hub: bool = False) -> int:
    """``skillcell teleop``: drive the cell's arm from this terminal's keys (its own session;
    ``hub``: standing where the kernel listens, when neither a kernel nor a recorder runs)."""
    import termios
    import tty

    from skillcell.bus.teleop_client import HELP, Keyboard, TeleopClient
    if not sys.stdin.isatty():
        raise SkillcellError("skillcell teleop reads keys: run it in a terminal")
    session = open_session(cell, "kernel" if hub else "client", operator)
    client = TeleopClient(cell, session, operator)
    keyboard = Keyboard(client, cell.teleop.max_linear, cell.teleop.max_angular,
                        cell.robot.gripper_max)
    loop = threading.Thread(target=keyboard.run, daemon=True)
    loop.start()
    print(f"teleoperating {cell.name} on {client.keys.cmd('teleop')}\n{HELP}", flush=True)
    saved = termios.tcgetattr(sys.stdin)
    try:
        tty.setcbreak(sys.stdin)
        while not keyboard.closed.is_set():
            said = keyboard.press(sys.stdin.read(1))
            if said:
                print(said, flush=True)
    finally:
        termios.tcsetattr(sys.stdin, termios.TCSADRAIN, saved)
        keyboard.closed.set()
        loop.join(timeout=1)
        client.close()
        session.close()
    return 0


def record_demos(cell: Cell, skill: str, out: Path, *, count: int | None = None, seed: int = 0,
                 stop: threading.Event | None = None) -> int:
    """``skillcell demos record``: demonstrations of ``skill`` from the bus into ``out`` between
    the operator's marks, until ``count`` are written, ``stop`` is set or SIGINT/SIGTERM. It
    stands where the kernel listens (recording needs no kernel), so run it while none runs."""
    import hashlib

    from skillcell.bus.demo_recorder import DemoRecorder
    from skillcell.demonstrations import DemonstrationWriter
    stop = stop or threading.Event()
    if threading.current_thread() is threading.main_thread():
        until_signalled(stop)
    meta = {"seed": seed, "tool": "skillcell demos record", "rate_hz": 10, "skill": skill,
            "config_sha256": hashlib.sha256(cell.path.read_bytes()).hexdigest()}
    session = open_session(cell, "kernel")
    remote = Remote(cell, session)
    try:
        with DemonstrationWriter(out, cell=cell.name, meta=meta) as writer:
            recorder = DemoRecorder(cell, session, skill, writer, seed)
            print(f"recording {skill} of {cell.name} into {out}: marks on "
                  f"{recorder.keys.cmd('demo')} (start, stop, discard; keys 1 2 3 in skillcell "
                  "teleop); Ctrl-C ends", flush=True)
            try:
                for event in remote.events(until=lambda: stop.is_set() or (
                        count is not None and recorder.written >= count)):
                    _print_event(event)
            finally:
                recorder.close()
    finally:
        remote.close()
        session.close()
    print(f"{recorder.written} demonstrations written to {out}, {recorder.discarded} discarded",
          flush=True)
    return 0
