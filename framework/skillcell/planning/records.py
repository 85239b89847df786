"""What the online loop (:class:`~skillcell.planning.online.OnlineLoop`) records of each
decision: the GTN's explanation and what came of the option chosen, one object of an episode's
``decisions`` in ``episodes.json``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any


@dataclass
class StepRecord:
    """One decision of the online loop and what came of it. ``decision`` is the GTN's
    explanation (:meth:`~skillcell.planning.gtn.Decision.to_dict`) with the chosen free values
    as the skill got them before a target was moved; each other field is None (``no_change``
    False) unless it happened, and then left out of the JSON."""

    decision: dict[str, Any]
    been_here: list[list[Any]] | None = None      # options not chosen: done here too often before
    no_progress: list[str] | None = None          # skills not done again: the goal came no nearer
    stage_relaxed: list[list[Any]] | None = None  # options refused off the stage, allowed again
    goal_not_met: str | None = None               # the end chosen off the goal: what is missing
    target_moved: dict[str, Any] | None = None    # a put-down target moved clear: reason, from, to
    refused: str | None = None                    # why the geometry forbids the option here
    not_started: str | None = None                # why its task parameters cannot be set here
    unreachable: str | None = None                # why the arm cannot follow its references
    latency_ms: dict[str, float] | None = None    # the decision's latency: ms in all and per part
    latency_calls: dict[str, int] | None = None   # how often each part was timed in it
    settle_s: float | None = None                 # the cell's time its settles took
    off_effect: dict[str, str] | None = None      # objects left off the effect model's prediction
    no_change: bool = False                       # the skill left the cell as it found it
    goal_met: str | None = None                   # the goal test passes though no end was chosen
    speculated: bool | None = None                # its reference was guessed as the motion before
                                                  # started
    guess_ms: float | None = None                 # ms the guess at the next reference took, as
                                                  # this one's motion started (lock-step)

    def to_dict(self) -> dict[str, Any]:
        """The record as JSON: the decision's keys, then each field that happened, in order."""
        noted = {f.name: getattr(self, f.name) for f in fields(self)[1:]}
        return {**self.decision,
                **{k: v for k, v in noted.items() if v is not None and v is not False}}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> StepRecord:
        """The record of :meth:`to_dict`'s JSON; keys of no field are the decision's."""
        noted = {f.name for f in fields(cls)[1:]}
        return cls({k: v for k, v in d.items() if k not in noted},
                   **{k: v for k, v in d.items() if k in noted})
