"""What a planner plugin provides (entry point group ``skillcell.planners``), as
:mod:`skillcell.execution.driver` says it for drivers.

A planner plugin is a callable ``factory(cell, bundles, **options)`` (:class:`PlannerFactory`;
``bundles``: skill name -> bundle). The cell config names one per role (``planner.search``,
``planner.online``), and ``skillcell bench --planners`` names the baselines. The factory gives:

- a search planner (``hybrid-search``; Hb-lfd online plans again with it): :class:`SearchPlanner`;
- an online planner (``gtn``): :class:`OnlinePlanner`, learning the GTN the online loop
  (:class:`~skillcell.planning.online.OnlineLoop`) queries;
- a learned policy (``mlp``, ``npi``): :class:`PolicyPlanner`, learning a :class:`Policy`;
- a search over motion-planned skills (``hb-mp``): :class:`MotionPlanner`.

Every planner sees states (:class:`~skillcell.state.CellState`) and goals (object name -> (7,)
world pose), never the simulator; seeds are explicit, budgets are expanded states or seconds.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

from skillcell.config import Cell
from skillcell.skills.bundle import SkillBundle
from skillcell.state import CellState

if TYPE_CHECKING:   # the planning modules that implement the contract import it
    from skillcell.planning.baselines import PolicyDecision
    from skillcell.planning.gtn import GTN
    from skillcell.planning.hb_mp import MotionPlan
    from skillcell.planning.problems import Problem
    from skillcell.planning.search import Plan

Goal = Mapping[str, np.ndarray]              # object name -> (7,) world pose
Plans = Sequence[tuple["Problem", "Plan"]]   # the plan dataset Xi: problems and their plans


@runtime_checkable
class SearchPlanner(Protocol):
    def solve(self, state: CellState, goal: Goal, *, seed: int | None = None,
              time_limit: float | None = None, expansions: int | None = None) -> Plan:
        """A plan from ``state`` to ``goal``, the arm home at the end, within ``expansions``
        expanded states and ``time_limit`` s (neither given: the planner's own budget); raises
        :class:`~skillcell.planning.search.NoPlan`."""


@runtime_checkable
class OnlinePlanner(Protocol):
    def learn(self, plans: Plans, provenance: Mapping[str, Any] | None = None) -> GTN:
        """The GTN learned from ``plans`` (Alg. 1), ``provenance`` kept in its file."""

    def load(self, path: str | Path) -> GTN:
        """The GTN saved at ``path``, checked against the cell."""


@runtime_checkable
class Policy(Protocol):
    def decide(self, history: Sequence[tuple[str, CellState]], goal: Goal) -> PolicyDecision:
        """The next skill and its free values from the ``history`` of ``(skill run before,
        observed state)`` pairs (``START`` first, oldest first)."""

    def save(self, path: str | Path) -> Path:
        """Write the policy to ``path``; returns it."""


@runtime_checkable
class PolicyPlanner(Protocol):
    def learn(self, plans: Plans, provenance: Mapping[str, Any] | None = None) -> Policy:
        """The policy trained on ``plans``, ``provenance`` kept in its file."""

    def load(self, path: str | Path) -> Policy:
        """The policy saved at ``path``, checked against the cell."""


@runtime_checkable
class MotionPlanner(Protocol):
    expansions: int   # expanded states per search, by default

    def solve(self, state: CellState, goal: Goal, *, seed: int | None = None,
              expansions: int | None = None) -> MotionPlan:
        """A plan of simulated skills from ``state`` to ``goal``, the arm home at the end;
        raises :class:`~skillcell.planning.hb_mp.NoMotionPlan`."""

    def close(self) -> None:
        """Release the planner's copy of the cell."""


Planner = SearchPlanner | OnlinePlanner | PolicyPlanner | MotionPlanner


class PlannerFactory(Protocol):
    def __call__(self, cell: Cell, bundles: Mapping[str, SkillBundle],
                 **options: Any) -> Planner:
        """The planner for ``cell`` over ``bundles``; ``options`` are the planner's own."""
