"""The kernel: one cell's skills, online planner and motion path, driven from the bus.

It takes goals (``cmd/goal``), stop, pause and resume; answers the ``status`` and ``plan``
queries; publishes lifecycle events (``events/<kind>``) and every decision's explanation
(``explain``), and calls the installed lifecycle hooks with the same. Goals are pursued one at a
time by :class:`skillcell.planning.online.OnlineLoop`, the same loop the benchmark runs in
lock-step; here the motion path's driver is the cell's driver across the bus
(:class:`~skillcell.bus.remote_driver.BusDriver`), whose rate sets the clock. With a
:class:`~skillcell.planning.completion.Completion`, the search goes on where the GTN stops short
of a goal, and the kernel may learn the plan it completed, so that the next goal in the same
situation is the GTN's.

A malformed or unknown message is answered with an ``events/error`` (a query with an error
reply) and logged; nothing a message holds can stop the kernel. When the driver's liveliness
token disappears, the skill under way is aborted and the goal fails; the driver holds the arm
when the kernel disappears.

A command names its operator, who must be one of the cell's operators when it names any, and in
a secured cell the common name of the certificate of the session it came from; the events that
answer it name the operator.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Mapping
from typing import Any

import numpy as np
import zenoh

from skillcell.bus.codec import BusMessageError, decode, encode
from skillcell.bus.keys import Keys
from skillcell.bus.remote_driver import BusDriver, DriverLost
from skillcell.bus.reports import Throttled
from skillcell.bus.security import CertifiedSources
from skillcell.config import Cell
from skillcell.errors import SkillcellError
from skillcell.execution.motion import MotionPath
from skillcell.hookspecs import hookimpl
from skillcell.planning.completion import Completion, complete
from skillcell.planning.gtn import GTN, START
from skillcell.planning.online import Episode, OnlineLoop
from skillcell.planning.problems import Problem
from skillcell.plugins import Hooks
from skillcell.skills.bundle import SkillBundle

log = logging.getLogger(__name__)
LOG_EVERY_S = 1.0   # s between two log lines of one kind of refusal on one key


class Stopped(Exception):
    """The operator stopped the cell."""


class BusEvents:
    """Lifecycle hooks that publish to the bus: events, and each decision on ``explain``."""

    def __init__(self, kernel: Kernel) -> None:
        self.kernel = kernel

    @hookimpl
    def skillcell_decision_made(self, decision: dict[str, Any]) -> None:
        self.kernel.publish_explain(decision)

    @hookimpl
    def skillcell_recovery(self, recovery: dict[str, Any]) -> None:
        self.kernel.event("recovery", reason=recovery["reason"], details=recovery)

    @hookimpl
    def skillcell_skill_started(self, skill: str, free: dict[str, list[float]]) -> None:
        self.kernel.skill = skill
        self.kernel.event("skill_started", skill=skill, free=free)

    @hookimpl
    def skillcell_skill_finished(self, skill: str, state: dict[str, Any],
                                 latency_ms: dict[str, float]) -> None:
        self.kernel.node, self.kernel.skill = skill, None
        self.kernel.event("skill_finished", skill=skill, latency_ms=latency_ms,
                          details={"objects": state["objects"]})

    @hookimpl
    def skillcell_skill_failed(self, skill: str, reason: str) -> None:
        self.kernel.skill = None
        self.kernel.event("skill_failed", skill=skill, reason=reason)


class Kernel:
    """The kernel of ``cell`` on ``session``, planning with ``gtn`` over ``bundles``. ``hooks``:
    the installed lifecycle hooks (:func:`skillcell.plugins.load_hooks`)."""

    def __init__(self, cell: Cell, session: zenoh.Session, gtn: GTN, bundles: Mapping[str, SkillBundle],
                 hooks: Hooks | None = None, completion: Completion | None = None) -> None:
        self.cell, self.session, self.gtn, self.bundles = cell, session, gtn, dict(bundles)
        self.completion = completion
        self.keys = Keys(cell.name)
        self.hooks = hooks or Hooks()
        self.hooks.register(BusEvents(self), "skillcell-bus")
        self.mode = "idle"              # idle, running, paused, stopped
        self.goal: str | None = None                               # the id of the goal pursued
        self._current_goal: dict[str, np.ndarray] | None = None   # and its poses
        self.node: str | None = None
        self.skill: str | None = None
        self.driver_status = "unknown"
        self.results = {"reached": 0, "failed": 0}
        self.last_result: dict[str, Any] | None = None
        self._goals: queue.Queue = queue.Queue()
        self._stop = threading.Event()
        self._resume = threading.Event()
        self._paused = False
        self._closing = threading.Event()
        self._pub_lock = threading.Lock()
        self._event_pubs: dict[str, zenoh.Publisher] = {}
        self._logged = Throttled(_log_refusal, LOG_EVERY_S)
        self._sources = CertifiedSources(session) if cell.bus.tls else None   # before commands
        self._explain = session.declare_publisher(self.keys.explain)
        self.driver = BusDriver(cell, session, report=self._bus_trouble, on_change=self._on_driver)
        self.motion = MotionPath.for_cell(cell, self.driver)
        self._decls = [
            session.declare_subscriber(self.keys.commands, self._on_command),
            session.declare_queryable(self.keys.status, self._on_status),
            session.declare_queryable(self.keys.plan, self._on_plan),
        ]
        self._token = session.liveliness().declare_token(self.keys.alive_kernel)
        self._worker = threading.Thread(target=self._serve, name="skillcell-kernel", daemon=True)
        self._worker.start()

    # -- out ----------------------------------------------------------------------------------
    def event(self, kind: str, **fields: Any) -> None:
        """Publish ``events/<kind>`` (validated)."""
        message = {"kind": kind, "time": time.time(), "goal": self.goal, **fields}
        with self._pub_lock:
            if kind not in self._event_pubs:
                self._event_pubs[kind] = self.session.declare_publisher(self.keys.event(kind))
            self._event_pubs[kind].put(encode(_plain(message), "bus-event"))

    def publish_explain(self, decision: dict[str, Any]) -> None:
        message = {"goal": self.goal or "", **{k: decision[k] for k in (
            "node", "chosen", "decided_by", "threshold", "alternatives", "recovery", "t_ms")}}
        self._explain.put(encode(_plain(message), "bus-explain"))

    def refuse(self, key: str, reason: str, kind: str = "refused", **fields: Any) -> None:
        """Answer a refused message with an ``events/error`` (with ``fields``); logged once a
        second per key and kind."""
        self._logged(key, kind, reason)
        self.event("error", key=key, reason=reason, **fields)

    def _bus_trouble(self, key: str, kind: str, reason: str, count: int) -> None:
        """States the driver view refused, reported at most once a second per key and kind."""
        _log_refusal(key, kind, reason, count)
        self.event("error", key=key, reason=reason, details={"kind": kind, "count": count})

    # -- in -----------------------------------------------------------------------------------
    def _on_command(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        name = self.keys.relative(key).removeprefix("cmd/")
        if name in ("joints", "teleop", "demo"):
            return   # the driver's, and the demonstration recorder's
        who: dict[str, str] = {}
        try:
            schema = self.keys.schema_of(key)
            if schema is None:
                raise BusMessageError(f"unknown command {name!r} (known: goal, stop, pause, resume)")
            message = decode(sample.payload.to_bytes() if sample.payload is not None else b"", schema, key)
            who = {"operator": message["operator"]} if "operator" in message else {}
            getattr(self, f"_cmd_{name}")(message, self._operator(message.get("operator"), sample))
        except SkillcellError as e:
            self.refuse(key, str(e), e.field or "malformed", **who)
        except Exception as e:   # whatever a message does, the kernel goes on
            self.refuse(key, f"{type(e).__name__}: {e}", type(e).__name__, **who)

    def _operator(self, operator: str | None, sample: zenoh.Sample) -> str:
        """``operator``, refused if it is missing, not one the cell allows, or (in a secured
        cell) not the certificate of the session the command came from."""
        if operator is None:
            raise BusMessageError("a command must name its operator", field="/operator")
        allowed = self.cell.bus.operators
        if allowed and operator not in allowed:
            raise BusMessageError(f"operator {operator!r} may not command this cell (allowed: "
                                  f"{', '.join(allowed)})", field="/operator", value=operator)
        if self._sources is not None:
            certified = self._sources.of(sample)
            if certified != operator:
                raise BusMessageError(f"operator {operator!r} is not the certificate of the "
                                      f"session it came from ({certified or 'none known'})",
                                      field="/operator", value=operator)
        return operator

    def _cmd_goal(self, m: dict[str, Any], operator: str) -> None:
        unknown = sorted(set(m["objects"]) - set(self.cell.objects))
        if unknown:
            raise BusMessageError(f"goal {m['id']!r} names objects the cell has not: {', '.join(unknown)}",
                                  field="/objects", value=unknown)
        if self.mode == "stopped":
            raise BusMessageError(f"goal {m['id']!r} refused: the cell is stopped; send resume first")
        goal = {k: np.asarray(v, float) for k, v in m["objects"].items()}
        for k, v in goal.items():
            if np.linalg.norm(v[3:]) < 1e-9:
                raise BusMessageError(f"goal {m['id']!r}: the quaternion of {k} is zero",
                                      field=f"/objects/{k}")
        self.submit(m["id"], goal, operator)

    def submit(self, gid: str, goal: dict[str, np.ndarray], operator: str) -> None:
        """Queue goal ``gid`` (object -> pose) from ``operator``: the bus's goals, and the one
        the kernel's own command line names (``skillcell run --problem``, operator ``kernel``)."""
        self._goals.put((gid, goal, operator))
        self.event("goal_accepted", goal=gid, operator=operator,
                   details={"queued": self._goals.qsize()})

    def _cmd_stop(self, m: dict[str, Any], operator: str) -> None:
        self._stop.set()
        while not self._goals.empty():   # queued goals go too
            gid, _, by = self._goals.get_nowait()
            self.event("goal_finished", goal=gid, operator=by, reached=False,
                       reason="stopped before it started")
        self.mode = "stopped"
        self.event("stopped", reason=m.get("reason", "operator stop"), operator=operator)

    def _cmd_pause(self, m: dict[str, Any], operator: str) -> None:
        self._paused = True
        self._resume.clear()
        if self.mode == "running":
            self.mode = "paused"
        self.event("paused", reason=m.get("reason", "operator pause"), operator=operator)

    def _cmd_resume(self, m: dict[str, Any], operator: str) -> None:
        self._paused = False
        self._stop.clear()
        self._resume.set()
        self.mode = "running" if self.goal else "idle"
        self.event("resumed", reason=m.get("reason", "operator resume"), operator=operator)

    def _on_driver(self, change: str, name: str, session: str, reason: str) -> None:
        details = {"driver": name, "session": session}
        if change == "found":
            self.driver_status = "alive"
            self.event("driver_found", details=details)
        elif change == "lost":
            self.driver_status = "lost"
            self.event("driver_lost", reason=reason, details=details)
        else:
            log.warning("%s", reason)
            self.event("driver_refused", reason=reason, details=details)

    def status(self) -> dict[str, Any]:
        last = self.driver.last_received
        age = None if last is None else round(time.monotonic() - last, 4)
        return {"cell": self.cell.name, "kernel": self.mode, "goal": self.goal, "node": self.node,
                "skill": self.skill, "driver": self.driver_status, "driver_session": self.driver.source,
                "state_age_s": age, "states_refused": self.driver.refused,
                "goals": dict(self.results), "last_result": self.last_result}

    def _on_status(self, query: zenoh.Query) -> None:
        query.reply(self.keys.status, encode(_plain(self.status()), "bus-status"))

    def _on_plan(self, query: zenoh.Query) -> None:
        key = self.keys.plan
        try:
            goal = self._current_goal
            if query.payload is not None and query.payload.to_bytes():
                m = decode(query.payload.to_bytes(), "bus-goal", key)
                goal = {k: np.asarray(v, float) for k, v in m["objects"].items()}
            if goal is None:
                raise BusMessageError("no goal: give one in the query (a bus-goal message) or send one")
            node = self.node or START
            decision = self.gtn.decide(node, self.driver.state(), goal)
            query.reply(key, encode(_plain({"node": node, "decision": decision.to_dict()}), "bus-plan"))
        except SkillcellError as e:
            self.refuse(key, str(e), e.field or "malformed")
            query.reply_err(encode({"error": str(e)}))
        except Exception as e:
            self._logged(key, type(e).__name__, f"plan query failed: {type(e).__name__}: {e}")
            query.reply_err(encode({"error": f"{type(e).__name__}: {e}"}))

    # -- the goals ----------------------------------------------------------------------------
    def _serve(self) -> None:
        while not self._closing.is_set():
            try:
                gid, goal, operator = self._goals.get(timeout=0.1)
            except queue.Empty:
                continue
            self._pursue(gid, goal, operator)

    def _between(self) -> None:
        """Before each decision: wait out a pause, end on a stop."""
        while self._paused and not self._stop.is_set() and not self._closing.is_set():
            self._resume.wait(0.05)
        if self._stop.is_set():
            raise Stopped("stopped by the operator")

    def _on_cycle(self, skill: str, cycle: int) -> None:
        if self._stop.is_set():
            raise Stopped(f"stopped by the operator during {skill}")
        if self._closing.is_set():
            raise Stopped("the kernel is shutting down")

    def _pursue(self, gid: str, goal: dict[str, np.ndarray], operator: str) -> None:
        self.goal, self.node, self.skill, self._current_goal = gid, START, None, goal
        self.mode = "paused" if self._paused else "running"
        self.event("goal_started", goal=gid, operator=operator)
        result: dict[str, Any]
        try:
            state = self.driver.state()
            problem = Problem("bus", sum(self.results.values()), 0, dict(state.objects), goal)
            loop = OnlineLoop(self.cell, self.gtn, self.bundles, self.motion, hooks=self.hooks,
                              on_cycle=self._on_cycle, before_decision=self._between,
                              speculate="thread")
            episode = loop.pursue(problem)
            if not episode.success and self.completion is not None:
                self._complete(episode, self.completion)
            result = {"reached": episode.success, "reason": episode.reason, "skills": episode.skills,
                      "planning_s": episode.planning_s, "total_s": episode.total_s,
                      "completed": episode.completion is not None}
        except (Stopped, DriverLost) as e:
            result = {"reached": False, "reason": str(e), "skills": [], "completed": False}
        except Exception as e:   # a bug must not take the kernel down: the goal fails, said why
            log.exception("goal %s", gid)
            result = {"reached": False, "reason": f"{type(e).__name__}: {e}", "skills": [],
                      "completed": False}
        self.results["reached" if result["reached"] else "failed"] += 1
        self.last_result = {"goal": gid, **result}
        self.event("goal_finished", goal=gid, operator=operator, reached=result["reached"],
                   reason=result["reason"] or "", skills=result["skills"],
                   details={k: result[k] for k in ("planning_s", "total_s", "completed")
                            if k in result})
        self.hooks.call("goal_finished", cell=self.cell.name, goal=gid, result=_plain(result))
        self.goal, self.skill, self._current_goal = None, None, None
        if self.mode != "stopped":
            self.mode = "idle"

    def _complete(self, episode: Episode, c: Completion) -> None:
        """The search goes on where the GTN stopped (``events/completion_started``); a plan
        completed to the goal is learned if the kernel learns (``events/gtn_learned``)."""
        self.event("completion_started", reason=episode.reason or "",
                   details={"after_skills": len(episode.skills), "search_limit_s": c.limit})
        complete(self.cell, c.search, self.bundles, self.motion, episode, limit=c.limit,
                 on_cycle=self._on_cycle, before_step=self._between, hooks=self.hooks)
        if episode.success and c.learning is not None:
            gtn = c.learning.add(episode)
            if gtn is not None:
                self.gtn = gtn
                self.event("gtn_learned", skills=list(gtn.plans[-1]) if gtn.plans else [],
                           details={"file": str(c.learning.path), "plans": len(gtn.plans),
                                    "online_plans": len(gtn.provenance["online_plans"])})

    def close(self) -> None:
        self._closing.set()
        self._worker.join(timeout=5)
        for d in self._decls:
            d.undeclare()
        self._token.undeclare()
        if self._sources is not None:
            self._sources.close()
        self.driver.close()


def _log_refusal(key: str, kind: str, reason: str, count: int) -> None:
    log.warning("refused %d message(s) on %s (%s): %s", count, key, kind, reason)


def _plain(x: Any) -> Any:
    """JSON-ready: arrays to lists, non-finite numbers to None."""
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_plain(v) for v in x]
    if isinstance(x, np.ndarray):
        return _plain(x.tolist())
    if isinstance(x, np.generic):
        return _plain(x.item())
    if isinstance(x, float) and not np.isfinite(x):
        return None
    return x
