"""The built-in planners (entry point group ``skillcell.planners``).

A planner plugin is a callable ``factory(cell, bundles, **options)``. A search planner's factory
gives an object with ``solve(state, goal, seed=, expansions=, time_limit=) -> Plan`` (raising
``NoPlan``; a budget of expanded states and a time limit in s, given neither the planner's own;
Hb-lfd online passes only ``expansions``); an online planner's gives an object with
``learn(plans) -> model``, where the model has ``decide(node, state, goal) -> Decision``,
``save(path)`` and ``load(path)``; a learned policy's (the MLP and NPI baselines,
:mod:`skillcell_plugins.planners.policies`) the same, its model's decision
``decide(history, goal) -> PolicyDecision``. Hb-mp's (``hb-mp``) gives an
:class:`~skillcell.planning.hb_mp.HbMp`, ``solve(state, goal, seed=, expansions=) -> MotionPlan``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from skillcell.config import Cell
from skillcell.planning.gtn import GTN, learn_gtn, load_gtn
from skillcell.planning.hb_mp import HbMp
from skillcell.planning.problems import Problem
from skillcell.planning.search import HybridSearch, Plan
from skillcell.plugins import load_driver
from skillcell.skills.bundle import SkillBundle


def hb_mp(cell: Cell, bundles: Mapping[str, SkillBundle], **options: Any) -> HbMp:
    """The paper's Hb-mp: the hybrid search over skills made by RRT-Connect, simulated in a copy
    of the cell (a driver of the cell's own plugin); it needs no skill bundle."""
    return HbMp(cell, load_driver(cell), **options)


def hybrid_search(cell: Cell, bundles: Mapping[str, SkillBundle], **options: Any) -> HybridSearch:
    """The paper's Hb-lfd: best-first search over the skills' effect models."""
    return HybridSearch(cell, bundles, **options)


class GTNPlanner:
    """Geometric task networks, learned from plans (Alg. 1) and queried online (Alg. 2)."""

    def __init__(self, cell: Cell, bundles: Mapping[str, SkillBundle], **options: Any) -> None:
        self.cell, self.options = cell, options

    def learn(self, plans: Sequence[tuple[Problem, Plan]],
              provenance: Mapping[str, Any] | None = None) -> GTN:
        return learn_gtn(self.cell, plans, provenance, **self.options)

    def load(self, path: str | Path) -> GTN:
        return load_gtn(path, self.cell)
