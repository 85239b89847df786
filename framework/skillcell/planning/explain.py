"""Explanations (paper Sec. V-B-4), readable: for every decision, why this skill and these
parameters, the alternatives with their scores, which entity's constraint decided, how each
frame of the current and goal state pulled each free parameter, and what recovery did.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from skillcell.errors import SkillcellError
from skillcell.planning.records import StepRecord


def explain_decision(d: dict[str, Any]) -> list[str]:
    """Lines explaining one decision record (:meth:`skillcell.planning.gtn.Decision.to_dict`)."""
    lines = []
    c = d["chosen"]
    if d.get("excluded"):
        passed = ", ".join(f"{x['from']} -> {x['skill']} (mode {x['mode']})" for x in d["excluded"])
        lines.append(f"  passed over, tried at this state already: {passed}")
    if d["recovery"]:
        r = d["recovery"]
        lines.append(f"  failure detected after {d['node']}: {r['reason']}; scored all {r['edges_scored']} "
                     "edges (eq. 10)")
        if not r["recovered"]:
            best = r["best"]
            if not best:
                lines.append("  unrecoverable: no edge scores")
            elif best["score"] < d["threshold"]:
                lines.append(f"  unrecoverable: the best edge {best['from']} -> {best['skill']} "
                             f"scores {best['score']:.3g}, below {d['threshold']:g}")
            else:   # above the threshold, but tried here already or refused
                lines.append(f"  unrecoverable: the best edge {best['from']} -> {best['skill']} "
                             f"scores {best['score']:.3g}, but every option above "
                             f"{d['threshold']:g} was tried here")
            return lines
        lines.append(f"  recovered: resuming as after {c['from']}")
    free = ", ".join(f"{k} = [{', '.join(f'{x:.3f}' for x in v)}]" for k, v in c["free"].items()) or "none"
    lines.append(f"  {c['from']} -> {c['skill']}  score {c['score']:.3g} (threshold {d['threshold']:g}), "
                 f"mode {c['mode']} (as in plan {' '.join(c['plan'])}), free: {free}  [{d['t_ms']:.2f} ms]")
    lines.append("    confidence per entity: " + ", ".join(f"{k} {v:.3g}" for k, v in c["entities"].items()) +
                 f"; decided by {d['decided_by']}")
    for name, frames in c["pulls"].items():
        pulls = ", ".join(f"{f} {w['position']:.0%}/{w['orientation']:.0%}" for f, w in frames.items())
        lines.append(f"    {name} pulled by (position/orientation): {pulls}")
    others = [a for a in d["alternatives"] if (a["from"], a["skill"]) != (c["from"], c["skill"])][:4]
    if others:
        listed = ", ".join(f"{a['from']} -> {a['skill']} {a['score']:.3g}" for a in others)
        lines.append(f"    alternatives: {listed}")
    return lines


def explain_outcome(r: StepRecord) -> list[str]:
    """Lines explaining what came of one decision of the online loop, besides the GTN's."""
    lines = []
    if r.been_here is not None:
        lines.append("    been here before after the same skill: not repeating "
                     + ", ".join(sorted({t[1] for t in r.been_here})))
    if r.no_progress is not None:
        lines.append("    done here before with the goal come no nearer: not repeating "
                     + ", ".join(r.no_progress))
    if r.refused is not None:
        lines.append(f"    refused: {r.refused}; deciding again without it")
    if r.unreachable is not None:
        lines.append(f"    execution: {r.unreachable}; nothing moved, deciding again without it")
    if r.off_effect is not None:
        lines.append("    left far from its effect model's prediction: " + "; ".join(
            f"{o} {v}" for o, v in r.off_effect.items()))
    if r.not_started is not None:
        lines.append(f"    could not start: {r.not_started}; deciding again without it")
    if r.no_change:
        lines.append("    it left the cell as it found it: not chosen again from here")
    if r.goal_met is not None:
        lines.append(f"    {r.goal_met}")
    if r.goal_not_met is not None:
        lines.append(f"    the goal is not met ({r.goal_not_met}): deciding again without this "
                     "end")
    return lines


def explain_search(d: dict[str, Any]) -> list[str]:
    """Lines explaining one search of a baseline
    (:func:`~skillcell.planning.baselines.solve_with_search`)."""
    left = [f"{d['budget_expansions']} states" if d.get("budget_expansions") is not None else "",
            f"{d['budget_s']:.3g} s" if d.get("budget_s") is not None else ""]
    head = (f"  {d['planner']} search from {d['node']} (budget left "
            f"{' and '.join(b for b in left if b)})")
    if d["plan"] is None:
        return [f"{head}: no plan: {d['no_plan']}  [{d['t_ms']:.1f} ms]"]
    plan = " ".join(s["skill"] for s in d["plan"])
    lines = [f"{head}: plan {plan}, {d['expanded']} states expanded  [{d['t_ms']:.1f} ms]",
             f"    executed: {' '.join(d['executed']) or 'nothing'}"]
    if d["left_plan"]:
        lines.append(f"    left the plan: {d['left_plan']}")
    return lines


def explain_policy(d: dict[str, Any]) -> list[str]:
    """Lines explaining one decision of a learned policy
    (:func:`~skillcell.planning.baselines.solve_with_policy`)."""
    free = ", ".join(f"{k} = [{', '.join(f'{x:.3f}' for x in v)}]"
                     for k, v in d["free"].items()) or "none"
    others = ", ".join(f"{a['skill']} {a['score']:.3g}" for a in d["alternatives"])
    lines = [f"  {d['planner']}: {d['node']} -> {d['skill']}  score {d['score']:.3g}, free: "
             f"{free}  [{d['t_ms']:.2f} ms]", f"    alternatives: {others}"]
    outcome = {"goal_not_met": "the goal is not met: {}", "not_done": "not done: {}",
               "no_change": "it left the cell as it found it",
               "chosen_again": "chosen again after it changed nothing: the policy is stuck"}
    lines += [f"    {text.format(d[k])}" for k, text in outcome.items() if d.get(k)]
    return lines


def explain_episodes(path: str | Path, *, problem: int | None = None, failed_only: bool = False) -> str:
    """The decisions of the episodes in ``path`` (``episodes.json`` of ``skillcell bench``)."""
    path = Path(path)
    try:
        episodes = json.loads(path.read_text())
    except FileNotFoundError:
        raise SkillcellError("no such episodes file", path=path) from None
    except ValueError as e:
        raise SkillcellError(f"not an episodes file: not valid JSON ({e})", path=path) from None
    if not isinstance(episodes, list) or not all(isinstance(e, dict) and "decisions" in e for e in episodes):
        raise SkillcellError("not an episodes file: expected a list of episodes with decisions", path=path)
    chosen = [e for e in episodes if (problem is None or e["problem"]["index"] == problem)
              and not (failed_only and e["success"])]
    if problem is not None and not chosen:
        raise SkillcellError(f"no validation problem {problem} in the file", path=path)
    out = []
    for e in chosen:
        verdict = "solved" if e["success"] else f"FAILED: {e['reason']}"
        out.append(f"problem {e['problem']['index']}: {verdict}; {len(e['skills'])} skills, "
                   f"planning {1e3 * e['planning_s']:.1f} ms, {e['total_s']:.1f} s in all")
        completion = e.get("completion")
        for d in e["decisions"]:
            if "planner" in d:   # a baseline's search or policy (skillcell.planning.baselines)
                if completion:
                    out.append(f"  after {completion['after_skills']} skills the GTN could not go "
                               f"on ({completion['gtn_reason']}): the search takes over")
                    completion = None
                out += explain_search(d) if "plan" in d else explain_policy(d)
                continue
            out += explain_decision(d) + explain_outcome(StepRecord.from_dict(d))
    return "\n".join(out)
