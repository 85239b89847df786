"""Executors for the work that fans out (plan generation, validation episodes, baseline runs).

An executor runs ``work.solve(item)`` for many items over workers each set up once by
``work.init(*work.args)`` (the cell and bundles loaded once per worker, not per item) and yields
each result as it arrives. :class:`ProcessExecutor` uses local processes, :class:`RayExecutor`
a Ray cluster (the ``ray`` extra). A worker that dies costs only its item, which is tried again
on a fresh worker; an item that kills its worker twice comes back as :class:`Crashed`.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import socket
import traceback
from collections import Counter, deque
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from multiprocessing.connection import Connection, wait
from typing import Any, Protocol

from skillcell.errors import SkillcellError

TRIES = 2          # deaths of its worker before an item is given up as crashed


@dataclass(frozen=True)
class Work:
    """What each worker runs: ``init(*args)`` once, ``solve(item)`` per item, ``close()`` (if
    given) before it stops; with ``fresh``, a new worker for every item."""

    init: Callable[..., None]
    args: tuple
    solve: Callable[[Any], Any]
    close: Callable[[], None] | None = None
    fresh: bool = False


@dataclass(frozen=True)
class Crashed:
    """An item whose worker died on it :data:`TRIES` times; ``reason`` says how it died last."""

    reason: str


class Executor(Protocol):
    """``with executor:`` holds its resources (a Ray connection); :meth:`run` may be called
    many times inside. ``in_flight`` is the number of items being solved right now."""

    workers: int
    in_flight: int

    def __enter__(self) -> Executor: ...

    def __exit__(self, *exc: object) -> None: ...

    def run(self, work: Work, items: Sequence[tuple[int, Any]]) -> Iterator[tuple[int, Any]]:
        """``(key, work.solve(item))`` for each ``(key, item)``, as each finishes, a
        :class:`Crashed` in place of the result of an item that killed its worker twice. An
        exception raised by ``init`` or ``solve`` ends the run and is raised here."""
        ...


# -- local processes ----------------------------------------------------------------------------
def _serve(conn: Connection, work: Work) -> None:
    """A worker process: set up, then solve each item received until told to stop (None)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)   # Ctrl-C stops the parent, which stops us
    try:
        work.init(*work.args)
        conn.send(("ready", None))
        try:
            while (item := conn.recv()) is not None:
                conn.send(("done", work.solve(item)))
                if work.fresh:
                    break
        finally:
            if work.close is not None:
                work.close()
    except BaseException as e:   # sent to the parent, which raises it
        e.add_note(f"in a worker process:\n{traceback.format_exc()}")
        conn.send(("raised", e))


def _death(code: int | None) -> str:
    if code is not None and code < 0:
        return f"killed by {signal.Signals(-code).name}"
    return f"exit code {code}"


class _Process:
    def __init__(self, work: Work) -> None:
        self.conn, child = multiprocessing.Pipe()
        spawn = multiprocessing.get_context("spawn")
        self.process = spawn.Process(target=_serve, args=(child, work), daemon=True)
        self.process.start()
        child.close()
        self.job: tuple[int, Any] | None = None   # the item it is solving
        self.ready = False

    def receive(self) -> tuple[str, Any]:
        """The next message, or ``("died", how)`` if the process has gone."""
        try:
            if self.conn.poll():
                return self.conn.recv()
        except (EOFError, OSError):
            pass
        self.process.join()
        return "died", _death(self.process.exitcode)

    def stop(self) -> None:
        """Tell an idle worker to stop (it closes what it holds); kill a busy one."""
        if self.process.is_alive() and self.job is None:
            try:
                self.conn.send(None)
            except OSError:
                pass
            self.process.join(5)
        if self.process.is_alive():
            self.process.kill()
            self.process.join()
        self.conn.close()


class ProcessExecutor:
    """``workers`` local processes (spawned); with one worker, items are solved in this process
    (no crash protection, no set-up cost)."""

    def __init__(self, workers: int = 2) -> None:
        self.workers, self.in_flight = workers, 0

    def __enter__(self) -> ProcessExecutor:
        return self

    def __exit__(self, *exc: object) -> None:
        pass

    def run(self, work: Work, items: Sequence[tuple[int, Any]]) -> Iterator[tuple[int, Any]]:
        if not items:
            return
        if self.workers == 1 and not work.fresh:
            yield from _inline(self, work, items)
            return
        queue, crashes = deque(items), Counter()
        pool = [_Process(work) for _ in range(min(self.workers, len(items)))]
        try:
            while queue or any(p.job is not None for p in pool):
                for p in pool:
                    if p.ready and p.job is None and queue:
                        p.job = queue.popleft()
                        try:
                            p.conn.send(p.job[1])
                        except OSError:
                            pass   # it died: seen below, and the item is tried again
                self.in_flight = sum(p.job is not None for p in pool)
                wait([p.conn for p in pool] + [p.process.sentinel for p in pool])
                for p in [p for p in pool if p.conn.poll() or not p.process.is_alive()]:
                    kind, value = p.receive()
                    if kind == "ready":
                        p.ready = True
                        continue
                    if kind == "raised":
                        raise value
                    if kind == "done":
                        yield p.job[0], value
                    elif p.job is None:
                        raise RuntimeError(f"a worker died while setting up ({value})")
                    else:
                        yield from _died(p.job, f"last {value}", queue, crashes)
                    p.job = None
                    if kind == "died" or work.fresh:
                        pool.remove(p)
                        p.stop()
                        if queue:
                            pool.append(_Process(work))
        finally:
            self.in_flight = 0
            for p in pool:
                p.stop()


def _died(job: tuple[int, Any], how: str, queue: deque,
          crashes: Counter) -> Iterator[tuple[int, Crashed]]:
    """``job``'s worker died (``how``): it goes back to the front of ``queue``, or after
    :data:`TRIES` deaths comes out as :class:`Crashed`."""
    crashes[job[0]] += 1
    if crashes[job[0]] >= TRIES:
        yield job[0], Crashed(f"its worker died on it {TRIES} times, {how}")
    else:
        queue.appendleft(job)


def _inline(executor: ProcessExecutor, work: Work,
            items: Sequence[tuple[int, Any]]) -> Iterator[tuple[int, Any]]:
    work.init(*work.args)
    try:
        for key, item in items:
            executor.in_flight = 1
            yield key, work.solve(item)
    finally:
        executor.in_flight = 0
        if work.close is not None:
            work.close()


# -- Ray ----------------------------------------------------------------------------------------
class _Actor:
    """A Ray worker: ``work`` set up once, then items one at a time."""

    def __init__(self, work: Work) -> None:
        import ray
        work.init(*work.args)
        self.work, self.node = work, ray.get_runtime_context().get_node_id()

    def ready(self) -> str:
        return self.node

    def solve(self, item: Any) -> Any:
        return self.work.solve(item)

    def close(self) -> None:
        if self.work.close is not None:
            self.work.close()


def _reachable(address: str) -> None:
    """Refuse a ``host:port`` with nothing listening (Ray itself would retry for a minute)."""
    host, _, port = address.rpartition(":")
    try:
        socket.create_connection((host, int(port)), timeout=5).close()
    except ValueError:
        raise SkillcellError("expected the head node's HOST:PORT or auto", field="--ray-address",
                             value=address) from None
    except OSError as e:
        raise SkillcellError(f"no Ray cluster answers there ({e.strerror or e})",
                             field="--ray-address", value=address) from None


class RayExecutor:
    """Workers as Ray actors (one CPU each) on the cluster at ``address`` (``host:port`` of the
    head node, or ``auto``), or on a local Ray instance started and stopped here. ``workers``
    defaults to the cluster's CPUs. ``nodes`` counts the items solved on each node."""

    def __init__(self, address: str | None = None, workers: int | None = None) -> None:
        self.address, self.workers, self.in_flight = address, workers or 0, 0
        self.nodes: Counter[str] = Counter()

    def __enter__(self) -> RayExecutor:
        try:
            import ray
        except ImportError:
            raise SkillcellError("--executor ray needs Ray: pip install 'skillcell[ray]'",
                                 field="--executor", value="ray") from None
        if self.address is not None and self.address != "auto":
            _reachable(self.address)
        if self.address is None:
            ray.init(address="local", num_cpus=self.workers or os.cpu_count(),   # not one found
                     include_dashboard=False, log_to_driver=False)             # running here
        else:
            ray.init(address=self.address, log_to_driver=False)
        self.workers = self.workers or int(ray.cluster_resources().get("CPU", 1))
        return self

    def __exit__(self, *exc: object) -> None:
        import ray
        ray.shutdown()

    def run(self, work: Work, items: Sequence[tuple[int, Any]]) -> Iterator[tuple[int, Any]]:
        import ray
        from ray.exceptions import RayActorError, RayTaskError
        actor = ray.remote(num_cpus=1, max_restarts=0)(_Actor)
        shared = ray.put(work)   # the bundles go to the object store once, not once per worker
        queue, crashes = deque(items), Counter()
        starting: dict[Any, Any] = {}   # ready() reference -> actor
        solving: dict[Any, tuple] = {}  # solve() reference -> actor, its node, job
        idle: list[tuple[Any, str]] = []

        def start() -> None:
            """One more actor, unless the cluster has no CPU for it (a node went away)."""
            if queue and len(starting) + len(solving) + len(idle) < _cpus(ray):
                a = actor.remote(shared)
                starting[a.ready.remote()] = a

        for _ in range(min(self.workers, len(items))):
            start()
        try:
            while queue or solving:
                while idle and queue:
                    (a, node), job = idle.pop(), queue.popleft()
                    solving[a.solve.remote(job[1])] = (a, node, job)
                self.in_flight = len(solving)
                if not starting and not solving:
                    raise SkillcellError("the Ray cluster has no CPU left for a worker")
                [ref], _ = ray.wait(list(starting) + list(solving), num_returns=1)
                if ref in starting:
                    a = starting.pop(ref)
                    try:
                        idle.append((a, ray.get(ref)))
                    except RayActorError as e:
                        if getattr(e, "actor_init_failed", False):
                            raise RuntimeError(f"a Ray worker could not set up: {e}") from e
                        start()
                    continue
                a, node, job = solving.pop(ref)
                try:
                    result = ray.get(ref)
                except RayTaskError as e:
                    raise e.as_instanceof_cause() from None
                except RayActorError as e:
                    yield from _died(job, f"last: {str(e).splitlines()[0]}", queue, crashes)
                    start()
                    continue
                self.nodes[node] += 1
                yield job[0], result
                if work.fresh:
                    ray.kill(a)
                    start()
                else:
                    idle.append((a, node))
        finally:
            self.in_flight = 0
            closing = [a.close.remote() for a, _ in idle]
            ray.wait(closing, num_returns=len(closing), timeout=30)
            held = [a for a, _ in idle] + list(starting.values())
            for a in held + [a for a, _, _ in solving.values()]:
                ray.kill(a)


def _cpus(ray: Any) -> int:
    return int(ray.cluster_resources().get("CPU", 0))
