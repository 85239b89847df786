"""The lifecycle hooks a ``skillcell.plugins`` entry point may implement (pluggy, project name
``skillcell``). The kernel calls them in this order while it pursues a goal:

    state_received -> decision_made [-> recovery] -> skill_started -> skill_finished | skill_failed
    -> state_received -> ...  -> goal_finished

Every argument is plain data (JSON-like dicts, lists, numbers, strings), as on the bus, so a hook
may log, forward or check it without importing the framework's types. A hook that raises is
reported with its plugin name and the kernel goes on; hooks never change what the kernel does.
"""

from __future__ import annotations

from typing import Any

import pluggy

PROJECT = "skillcell"
hookspec = pluggy.HookspecMarker(PROJECT)
hookimpl = pluggy.HookimplMarker(PROJECT)


@hookspec
def skillcell_state_received(cell: str, state: dict[str, Any]) -> None:
    """The observed state (``state`` message of the bus) the next decision is made on."""


@hookspec
def skillcell_decision_made(cell: str, decision: dict[str, Any]) -> None:
    """A GTN decision with its explanation (the ``explain`` message)."""


@hookspec
def skillcell_recovery(cell: str, recovery: dict[str, Any]) -> None:
    """Failure detected (eq. 9) and what recovery over all edges (eq. 10) found."""


@hookspec
def skillcell_skill_started(cell: str, skill: str, free: dict[str, list[float]]) -> None:
    """``skill`` starts with these free parameter values (point (3,) m or yaw (1,) rad)."""


@hookspec
def skillcell_skill_finished(cell: str, skill: str, state: dict[str, Any],
                             latency_ms: dict[str, float]) -> None:
    """``skill`` ran to its end; ``state`` is what was observed after it. ``latency_ms``: the
    computation from the end of the motion before to this skill's first command, ms, in total
    and by part (:mod:`skillcell.execution.latency`)."""


@hookspec
def skillcell_skill_failed(cell: str, skill: str, reason: str) -> None:
    """``skill`` could not start, was unreachable, or was stopped."""


@hookspec
def skillcell_goal_finished(cell: str, goal: str, result: dict[str, Any]) -> None:
    """Goal ``goal`` (its id) ended: ``result`` says whether it was reached, and why not."""
