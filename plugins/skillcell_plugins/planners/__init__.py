"""The built-in planners (entry point group ``skillcell.planners``), each a factory
``factory(cell, bundles, **options)`` as :mod:`skillcell.planning.planner` states the contract:
``hybrid-search`` gives a search planner (:class:`~skillcell.planning.search.HybridSearch`),
``hb-mp`` a motion planner (:class:`~skillcell.planning.hb_mp.HbMp`), ``gtn`` an online planner
(:class:`GTNPlanner`); the learned policies ``mlp`` and ``npi`` are in
:mod:`skillcell_plugins.planners.policies`.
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
