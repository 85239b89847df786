"""The planners side by side on one task's validation problems (``skillcell bench TASK
--planners``, issue 17), beside the paper's figures (Sec. VI-C): per planner its learning time,
one decision, the solution time per problem (planning alone and with execution), its planning
time against the GTN's, the success rate and the failures by kind. Everything is read from the
task's report, so ``bench report`` rebuilds it from report files."""

from __future__ import annotations

import importlib
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from skillcell.errors import SkillcellError
from skillcell.planning import online, paper
from skillcell.planning.baselines import BASELINES, HB_LFD, HB_MP, MLP, NAMES, NPI, POLICIES, require

GTN = "gtn"
PLANNERS = (GTN, *BASELINES)    # the table's columns, in this order
LABELS = {GTN: "GTN", **NAMES}
NEEDS = {HB_MP: "ompl.geometric", MLP: "torch", NPI: "torch"}   # the baselines extra's imports

# what a failure's reason says -> its kind; the first that matches (the reasons of online.py,
# baselines.py, hb_mp.py and the executors)
# the kind a failure's reason says, for reports written before episodes kept their kind
FAILURE_KINDS = (
    ("its worker died", online.WORKER_DIED),
    ("unrecoverable after", online.NO_OPTION),
    ("goal not reached after", online.SEARCHES_SPENT),
    ("no plan", online.NO_PLAN),
    ("no end after", online.STEP_LIMIT),
    ("no goal after", online.STEP_LIMIT),
    ("chosen again", online.STUCK_AGAIN),
    ("could not start", online.NOT_STARTED),
    ("unreachable", online.OUT_OF_REACH),
    ("refused", online.REFUSED),
    ("departed", online.OFF_PREDICTION),
    ("goal not met", online.OFF_GOAL),
    ("not in truth", online.NOT_IN_TRUTH),
)


def duration(s: float) -> str:
    """Seconds in the unit that reads best: ms, s, min or h."""
    if s < 1:
        return f"{s * 1e3:.3g} ms"
    if s < 120:
        return f"{s:.3g} s"
    if s < 7200:
        return f"{s / 60:.3g} min"
    return f"{s / 3600:.3g} h"


def installed() -> tuple[str, ...]:
    """The planners that can run here: the GTN and Hb-lfd always, Hb-mp if OMPL imports, the
    MLP and NPI if PyTorch does (the baselines extra)."""
    return tuple(p for p in PLANNERS if p not in NEEDS or _imports(NEEDS[p]))


def _imports(module: str) -> bool:
    try:
        importlib.import_module(module)
    except ImportError:
        return False
    return True


def chosen(planners: str | None, baselines: str | None = None) -> tuple[str, ...]:
    """The planners ``--planners`` names (comma separated; None: every one :func:`installed`),
    or ``--baselines`` (its old spelling, the GTN then the baselines named), in table order.

    An unknown name, a list without the GTN (what the others are compared with, on its plans)
    and a baseline whose extra is not installed are refused by name."""
    if planners is not None and baselines is not None:
        raise SkillcellError("--baselines is the old spelling of --planners: give one of them",
                             field="--baselines", value=baselines)
    if baselines is not None:
        option, text = "--baselines", ",".join((GTN, baselines))
    elif planners is not None:
        option, text = "--planners", planners
    else:
        return installed()
    names = {n.strip() for n in text.split(",") if n.strip()}
    unknown = sorted(names - set(PLANNERS))
    if unknown:
        raise SkillcellError(f"{option}: no planner {', '.join(unknown)} (built: "
                             f"{', '.join(PLANNERS)})")
    if GTN not in names:
        raise SkillcellError(f"{option}: the planners must include gtn: the others run beside it, "
                             "on its training plans and validation problems", value=text)
    ordered = tuple(p for p in PLANNERS if p in names)
    require(ordered[1:])
    return ordered


@dataclass(frozen=True)
class Column:
    """One planner's figures in a task's report (s unless said; None: it has none)."""

    name: str
    learning_s: float | None
    learning: str         # what the learning was, beside its time
    decision_ms: float | None
    decision: str         # what one decision is: a GTN query, a policy's pass, a search
    budget: str
    planning_s: float     # t_V, planning per problem, median
    total_s: float        # t_V, with execution, median
    ratio: float | None   # planning over the GTN's, median per problem both solved
    total_ratio: float | None   # the same with execution
    both: int
    success_rate: float
    validation: int
    failures: list[Mapping[str, Any]]


def columns(report: Mapping[str, Any]) -> list[Column]:
    """The GTN's column and one per baseline that ran, in table order."""
    ran = report.get("baselines", {})
    return [_gtn(report)] + [_column(p, ran[p]) for p in BASELINES if p in ran]


def _gtn(report: Mapping[str, Any]) -> Column:
    plans, t_v = len(report["gtn"]["plans"]), report["t_V_s"]
    return Column(name=GTN, learning_s=report["t_L_s"],
                  learning=f"{plans} plan" + "s" * (plans != 1),
                  decision_ms=report["t_E_ms"]["median"], decision="query", budget="",
                  planning_s=t_v["planning"]["median"], total_s=t_v["with_execution"]["median"],
                  ratio=None, total_ratio=None, both=0, success_rate=report["success_rate"],
                  validation=report["validation"], failures=report["failures"])


def _column(name: str, entry: Mapping[str, Any]) -> Column:
    policy, t_v = name in POLICIES, entry["t_V_s"]
    search_ms = entry.get("search_ms", {}).get("median")   # reports before it lack it
    return Column(name=name, learning_s=entry["t_L_s"] if policy else None,
                  learning=f"{entry['training']['epochs']} epochs" if policy else "",
                  decision_ms=entry["t_E_ms"]["median"] if policy else search_ms,
                  decision="pass" if policy else "search",
                  budget="" if policy else _budget(name, entry),
                  planning_s=t_v["planning"]["median"], total_s=t_v["with_execution"]["median"],
                  ratio=entry.get("planning_ratio_to_gtn"),
                  total_ratio=entry.get("with_execution_ratio_to_gtn"),
                  both=entry.get("solved_by_both", 0), success_rate=entry["success_rate"],
                  validation=entry["validation"], failures=entry["failures"])


def _budget(name: str, entry: Mapping[str, Any]) -> str:
    """A search planner's budget (Hb-lfd's, in reports before it counted states, a time limit)."""
    if name == HB_MP:
        return f"{entry['budget_expansions']} states/search"
    if "budget_expansions" in entry:
        return f"{entry['budget_expansions']} states/problem"
    return f"{entry['time_limit_s']:.3g} s/problem"


def failure_kind(failure: Mapping[str, Any]) -> str:
    """The kind of a report's failure (one of :data:`~skillcell.planning.online.FAILURES`): its
    own, or in a report from before kinds were kept, the one its reason says
    (:data:`FAILURE_KINDS`; else ``other``)."""
    if failure.get("kind"):
        return failure["kind"]
    text = failure.get("reason") or ""
    return next((kind for said, kind in FAILURE_KINDS if said in text), "other")


def rows(report: Mapping[str, Any]) -> tuple[list[str], list[list[str]]]:
    """The table: its header (a label column, one per planner, the paper's) and its rows."""
    cols = columns(report)
    says = _paper(report["cell"], [c.name for c in cols])

    def ratio(x: float | None, both: int) -> str:
        return "–" if x is None else f"{x:.3g} x ({both})"

    def row(label: str, key: str, cells: Sequence[str]) -> list[str]:
        return [label, *cells, says.get(key, "")]
    table = [
        row("learning time", "learning",
            [f"{duration(c.learning_s)} ({c.learning})" if c.learning_s is not None else "none"
             for c in cols]),
        row("one decision (median)", "decision",
            [f"{duration(c.decision_ms / 1e3)} ({c.decision})" if c.decision_ms is not None
             else "–" for c in cols]),
        row("search budget", "budget", [c.budget or "–" for c in cols]),
        row("t_V: planning per problem", "planning", [duration(c.planning_s) for c in cols]),
        row("t_V: with execution", "total", [duration(c.total_s) for c in cols]),
        row("planning / GTN's (n both solved)", "ratio",
            ["1"] + [ratio(c.ratio, c.both) for c in cols[1:]]),
        row("with execution / GTN's", "total_ratio",
            ["1"] + [ratio(c.total_ratio, c.both) for c in cols[1:]]),
        row("success", "success",
            [f"{100 * c.success_rate:.0f} % of {c.validation}" for c in cols]),
    ]
    kinds = [Counter(failure_kind(f) for f in c.failures) for c in cols]
    for kind in sorted(set().union(*kinds)):
        table.append(row(f"failed: {kind}", "", [str(k[kind]) if k[kind] else "–"
                                                 for k in kinds]))
    header = ["", *(LABELS[c.name] for c in cols), "paper (Sec. VI-C)"]
    return header, table


def _paper(cell: str, ran: Sequence[str]) -> dict[str, str]:
    """What the paper gives for each row, of the planners in ``ran``, for ``cell``."""
    gtn = paper.PAPER.get(cell)
    learning = paper.LEARNING_S.get(cell, {})
    policies = [LABELS[p] for p in POLICIES if p in ran]
    searches = [LABELS[p] for p in (HB_LFD, HB_MP) if p in ran]
    both = ", ".join(policies)

    def join(*parts: str) -> str:
        return "; ".join(p for p in parts if p)
    return {
        "learning": join(f"GTN {gtn[3]:g} s" if gtn else "",
                         ", ".join(f"{LABELS[p]} {learning[p]} s" for p in POLICIES
                                   if p in ran and p in learning)),
        "decision": join(f"GTN {gtn[5]:g} s" if gtn else "",
                         f"{both} about {paper.POLICY_DECISION_S:g} s" if policies else "",
                         f"Hb-mp about {paper.HB_MP_QUERY_S:g} s a query" if HB_MP in ran else ""),
        "budget": (f"{' and '.join(searches)}: a time limit of {paper.SEARCH_RATIO} x GTN's "
                   "time" if searches else ""),
        "total": f"GTN {gtn[4]:g} s" if gtn else "",
        "ratio": f"searches about {paper.SEARCH_RATIO} x" if searches else "",
        "total_ratio": f"searches about {paper.SEARCH_RATIO} x" if searches else "",
        "success": join(f"GTN {100 * gtn[6]:.0f} %" if gtn else "",
                        f"{both} about {100 * paper.POLICY_SUCCESS:.0f} %" if policies else ""),
    }


def table(report: Mapping[str, Any]) -> str:
    """The planners side by side as text, then each baseline's failures with its reason."""
    header, body = rows(report)
    widths = [max(len(r[i]) for r in (header, *body)) for i in range(len(header))]
    lines = ["  ".join(f"{c:{w}}" for c, w in zip(r, widths, strict=True)).rstrip()
             for r in (header, ["-" * w for w in widths], *body)]
    return "\n".join(["The planners on the same validation problems:", *lines,
                      *(f"  {LABELS[c.name]} failed: validation problem {f['problem']}: "
                        f"{f['reason']}" for c in columns(report)[1:] for f in c.failures)])


def markdown(report: Mapping[str, Any]) -> list[str]:
    """The planners side by side as a markdown table (without the failures)."""
    header, body = rows(report)
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header),
            *("| " + " | ".join(r) + " |" for r in body)]
