"""The learned policies of the paper's baselines (Sec. VI-C), planner plugins ``mlp`` and ``npi``:
``learn(plans, provenance) -> Policy`` and ``load(path) -> Policy``, where the policy has
``decide(history, goal) -> PolicyDecision`` and ``save(path)``
(:mod:`skillcell.planning.policy`). They need PyTorch: ``pip install 'skillcell[baselines]'``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from skillcell.config import Cell
from skillcell.planning.baselines import MLP, NPI
from skillcell.planning.policy import Policy, learn_policy, load_policy
from skillcell.planning.problems import Problem
from skillcell.planning.search import Plan
from skillcell.skills.bundle import SkillBundle


class _PolicyPlanner:
    kind = ""

    def __init__(self, cell: Cell, bundles: Mapping[str, SkillBundle], **options: Any) -> None:
        self.cell, self.options = cell, options

    def learn(self, plans: Sequence[tuple[Problem, Plan]],
              provenance: Mapping[str, Any] | None = None) -> Policy:
        return learn_policy(self.cell, self.kind, plans, provenance, **self.options)

    def load(self, path: str | Path) -> Policy:
        return load_policy(path, self.cell, self.kind)


class MLPPlanner(_PolicyPlanner):
    """The paper's MLP: a 3-layer feed-forward network from (state, goal) to the next skill and
    its free parameters."""

    kind = MLP


class NPIPlanner(_PolicyPlanner):
    """The paper's NPI: an LSTM policy over the last 5 steps (state, goal, skill run before)."""

    kind = NPI
