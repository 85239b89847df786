"""The task benchmarks as one (``skillcell bench all``): the tasks run in turn, a failed one
recorded with its error while the others still run, and their reports combined beside the
paper's figures into one summary, one markdown table and PNG figures.

Everything goes to ``out/``: ``report.json`` (the summary, ``schemas/bench-summary.schema.json``,
each task's report as ``benchmark.run`` returns it), ``table.md``, ``success.png`` (success rate
per task, ours and the paper's) and ``solve_time.png`` (t_V per task, log scale). The table and
figures are rebuilt from report files alone (:func:`load`), without running anything.
"""

from __future__ import annotations

import importlib.util
import os
import time
import traceback
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from skillcell import __version__
from skillcell.errors import SkillcellError
from skillcell.jsonfile import read_checked, write_checked
from skillcell.parsing import parse_json, read_bytes
from skillcell.planning import comparison
from skillcell.planning.comparison import LABELS, duration
from skillcell.planning.paper import PAPER
from skillcell.schema import validate
from skillcell.shipped import SHORT_NAMES

FORMAT = "skillcell-bench-summary"
FORMAT_VERSION = 1
FIGURES = ("success.png", "solve_time.png")
NO_PLOT = ("the PNG figures need matplotlib: pip install 'skillcell[plot]' (in a checkout: "
           "pip install -e '.[plot]'), then skillcell bench report DIR")


def paper_figures(cell: str) -> dict[str, Any] | None:
    """The paper's figures for ``cell`` (``paper.PAPER``) by name; None for a cell that the
    paper has not."""
    if cell not in PAPER:
        return None
    xi, t_d, (nodes, edges, tpgmms), t_l, t_v, t_e, success = PAPER[cell]
    return {"plans": xi, "t_D_h": t_d, "gtn": {"nodes": nodes, "edges": edges, "tpgmms": tpgmms},
            "t_L_s": t_l, "t_V_s": t_v, "t_E_s": t_e, "success_rate": success}


def combine(entries: Sequence[Mapping[str, Any]], options: Mapping[str, Any], *,
            cpus: int | None = None, started: str | None = None,
            seconds: float | None = None) -> dict[str, Any]:
    """The summary of task ``entries`` (``task``, ``cell``, ``status`` ok with its ``report`` or
    failed with its ``error``, ``seconds``, ``paper``) run with ``options`` on ``cpus``."""
    return {"format": FORMAT, "format_version": FORMAT_VERSION, "skillcell_version": __version__,
            "options": dict(options), "cpus": cpus, "started": started,
            "seconds": seconds, "all_succeeded": all(e["status"] == "ok" for e in entries),
            "tasks": [dict(e) for e in entries]}


def run_tasks(tasks: Sequence[tuple[str, str]], run_one: Callable[[str], Mapping[str, Any]],
              out: Path, options: Mapping[str, Any],
              say: Callable[[str], None] = print) -> dict[str, Any]:
    """Run each ``(task, cell)`` in turn as ``run_one(task)``, which returns the task's report.

    A task that raises, or whose report lacks what the table needs, is recorded with its error
    (and traceback, unless a ``SkillcellError``) and the next one runs. The summary is saved to
    ``out`` (:func:`save`) after every task, so an interrupted run keeps the tasks done; it is
    returned. ``say`` gets one line per task started and finished."""
    started = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    t0 = time.perf_counter()
    entries: list[dict[str, Any]] = []
    summary: dict[str, Any] = {}
    for k, (task, cell) in enumerate(tasks, start=1):
        say(f"[{k}/{len(tasks)}] {task} ({cell})")
        t = time.perf_counter()
        try:
            report = dict(run_one(task))
            validate(report, "bench-report", what=f"the report of {task}:")
            result: dict[str, Any] = {"status": "ok", "report": report}
        except Exception as e:   # recorded, and the other tasks still run
            result = {"status": "failed", "error": _error_text(e)}
            if not isinstance(e, SkillcellError):
                result["traceback"] = traceback.format_exc()
        seconds = time.perf_counter() - t
        entries.append({"task": task, "cell": cell, **result, "seconds": seconds,
                        "paper": paper_figures(cell)})
        if result["status"] == "ok":
            r = result["report"]
            say(f"[{k}/{len(tasks)}] {task}: done in {duration(seconds)}, success "
                f"{100 * r['success_rate']:.0f} % of {r['validation']}")
        else:
            say(f"[{k}/{len(tasks)}] {task}: FAILED after {duration(seconds)}: {result['error']}")
            if "traceback" in result:
                say(result["traceback"].rstrip())
        summary = combine(entries, options, cpus=os.cpu_count(), started=started,
                          seconds=time.perf_counter() - t0)
        save(summary, out)
    return summary


def _error_text(e: Exception) -> str:
    return str(e) if isinstance(e, SkillcellError) else f"{type(e).__name__}: {e}"


def save(summary: Mapping[str, Any], out: Path) -> list[Path]:
    """Write ``out/report.json`` (checked against its schema, each task's report too) and
    ``out/table.md``; returns their paths."""
    _check_reports(summary, out / "report.json")
    report = write_checked(out / "report.json", dict(summary), "bench-summary", "bench summary")
    table = out / "table.md"
    table.write_text(markdown_table(summary) + "\n")
    return [report, table]


def load(paths: Sequence[Path]) -> dict[str, Any]:
    """The summary of report files: one summary (``bench all``'s report.json) as it is; else the
    tasks of every summary and task report (``bench TASK``'s report.json) given, in order.

    A file that is neither, or whose reports lack what the table needs, is refused with the
    file, the field and the value."""
    entries: list[dict[str, Any]] = []
    summaries = []
    for path in paths:
        data = parse_json(read_bytes(path, "report"), path)
        if isinstance(data, dict) and "format" in data:
            summary = read_checked(path, "bench-summary", FORMAT, FORMAT_VERSION, "bench summary")
            _check_reports(summary, path)
            summaries.append(summary)
            entries += summary["tasks"]
        else:
            validate(data, "bench-report", path=path,
                     what="neither a bench summary nor a task's report of skillcell bench:")
            task = {c: t for t, c in SHORT_NAMES.items()}.get(data["cell"], data["cell"])
            entries.append({"task": task, "cell": data["cell"], "status": "ok", "report": data,
                            "seconds": None, "paper": paper_figures(data["cell"])})
    if len(paths) == 1 and summaries:
        return summaries[0]
    return combine(entries, {"from": [str(p) for p in paths]})


def _check_reports(summary: Mapping[str, Any], path: Path) -> None:
    for i, e in enumerate(summary["tasks"]):
        if "report" in e:
            validate(e["report"], "bench-report", path=path,
                     what=f"/tasks/{i}/report ({e['task']}) is not a task's report:")


def _name(entry: Mapping[str, Any], between: str = " ") -> str:
    """A task by name, and its cell's if that differs: ``task1 (scrabble-task1)``."""
    task, cell = entry["task"], entry["cell"]
    return task if task == cell else f"{task}{between}({cell})"


def _columns(entry: Mapping[str, Any]) -> list[str]:
    """One task's row: each figure as ``ours / paper's``."""
    p = entry["paper"]
    paper = ["–"] * 7 if p is None else [
        f"{p['plans']}", f"{p['t_D_h']} h",
        f"({p['gtn']['nodes']}, {p['gtn']['edges']}, {p['gtn']['tpgmms']})",
        f"{p['t_L_s']} s", f"{p['t_E_s']} s", f"{p['t_V_s']} s",
        f"{100 * p['success_rate']:.0f} %"]
    if entry["status"] != "ok":
        ours = ["failed"] + ["–"] * 6
    else:
        r = entry["report"]
        g, t_v = r["gtn"], r["t_V_s"]
        ours = [
            f"{r['train'] - len(r['t_D_s']['unsolved'])} of {r['train']}",
            f"{duration(r['t_D_s']['total'])} ({duration(r['t_D_s']['per_problem']['median'])}"
            "/problem)",
            f"({g['nodes']}, {g['edges']}, {g['tpgmms']}), {len(g['plans'])} "
            + ("plan" if len(g["plans"]) == 1 else "plans"),
            duration(r["t_L_s"]), f"{r['t_E_ms']['median']:.3g} ms",
            f"{duration(t_v['with_execution']['median'])} "
            f"({duration(t_v['planning']['median'])} planning)",
            f"{100 * r['success_rate']:.0f} % of {r['validation']}"]
    return [f"{a} / {b}" for a, b in zip(ours, paper, strict=True)]


def markdown_table(summary: Mapping[str, Any]) -> str:
    """The summary as markdown: one row per task, our figures beside the paper's, then every
    failure with its reason (a task's error, validation problems, training problems unsolved)."""
    header = ["task", "Ξ: plans of training problems", "t_D: plan generation",
              r"\|G\|: nodes, edges, TP-GMMs", "t_L: GTN learning", "t_E: one GTN query (median)",
              "t_V: per problem, with execution (median)", "success"]
    run = ", ".join(f"{k} {', '.join(v) if isinstance(v, list) else v}"
                    for k, v in summary["options"].items()) or "no options"
    cpus, seconds = summary.get("cpus"), summary.get("seconds")
    on = f" on {cpus} CPUs" if cpus is not None else ""
    took = f", {duration(seconds)} in all" if seconds is not None else ""
    lines = [f"skillcell {summary['skillcell_version']} bench ({run}){on}{took}. Each cell: "
             "skillcell / the paper's (Sec. VI, an 8-core Xeon laptop).", "",
             "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for e in summary["tasks"]:
        lines.append(f"| {_name(e)} | " + " | ".join(_columns(e)) + " |")
    failures = []
    for e in summary["tasks"]:
        name = _name(e)
        if e["status"] != "ok":
            failures.append(f"- {name}: the task failed: {e['error']}")
            continue
        failures += [f"- {name}: validation problem {f['problem']}: {f['reason']}"
                     for f in e["report"]["failures"]]
        failures += [f"- {name}: no training plan for problem {f['problem']}: {f['reason']}"
                     for f in e["report"]["t_D_s"]["unsolved"]]
    if failures:
        lines += ["", "Failures:", "", *failures]
    latency = [f"- {_name(e)}: {_latency(e['report'])}" for e in summary["tasks"]
               if e["status"] == "ok" and "latency_ms" in e["report"]]
    if latency:
        lines += ["", "Decision latency, from the end of one skill's motion to the start of the "
                  "next (t_E is one GTN query in it), and cycle time against pure motion time:",
                  "", *latency]
    lines += _baselines(summary)
    redrawn = []
    for e in summary["tasks"]:
        g = e.get("report", {}).get("goals_out_of_reach", {})
        if any(g.values()):
            redrawn.append(f"- {_name(e)}: {g['training']} training, {g['validation']} validation")
    if redrawn:
        lines += ["", "Goals drawn out of the scripts' reach, redrawn:", "", *redrawn]
    return "\n".join(lines)


def _latency(report: Mapping[str, Any]) -> str:
    """One task's decision latency and cycle time, as the summary's line has them."""
    lat, ratio = report["latency_ms"], report["cycle"]["ratio"]
    total, deciding = lat["total"], lat["deciding"]
    return (f"{total['median']:.3g} ms median, {total['p90']:.3g} ms p90, {total['p99']:.3g} ms "
            f"p99 (deciding {deciding['median']:.3g} ms median, the settle "
            f"{1e3 * lat['settle_cell_s']:.0f} ms of the cell's time); cycle time "
            f"{ratio['median']:.2f} x motion time median")


def _baselines(summary: Mapping[str, Any]) -> list[str]:
    """Markdown lines for each task that ran baselines (``bench --planners``): the planners side
    by side (:func:`~skillcell.planning.comparison.markdown`), then the baselines' failures;
    none if no task ran one."""
    lines, failures = [], []
    for e in summary["tasks"]:
        report = e.get("report", {})
        if not report.get("baselines"):
            continue
        lines += ["", f"The planners on {_name(e)}'s validation problems:", "",
                  *comparison.markdown(report)]
        failures += [f"- {_name(e)}: {LABELS[c.name]}: validation problem {f['problem']}: "
                     f"{f['reason']}" for c in comparison.columns(report)[1:]
                     for f in c.failures]
    return lines + (["", "Baseline failures:", "", *failures] if failures else [])


def can_plot() -> bool:
    """Whether matplotlib, which the figures need, is installed."""
    return importlib.util.find_spec("matplotlib") is not None


def figures(summary: Mapping[str, Any], out: Path) -> list[Path]:
    """Write ``out/success.png`` and ``out/solve_time.png``; returns their paths. A failed task
    is marked ``failed`` where its bars would be."""
    if not can_plot():
        raise SkillcellError(NO_PLOT)
    from matplotlib.figure import Figure

    tasks = summary["tasks"]
    x = np.arange(len(tasks), dtype=float)
    labels = [_name(e, "\n") for e in tasks]
    ok = [e["status"] == "ok" for e in tasks]
    has_paper = [e["paper"] is not None for e in tasks]
    out.mkdir(parents=True, exist_ok=True)
    written = []

    def axes(title: str, ylabel: str):
        fig = Figure(figsize=(2.0 * len(tasks) + 2.5, 4.5), layout="constrained")
        ax = fig.subplots()
        ax.set(title=title, ylabel=ylabel, xticks=x, xticklabels=labels)
        return fig, ax

    def bars(ax, offset, values, mask, label, color, texts):
        values = np.asarray(values, float)
        keep = np.flatnonzero(mask)
        if keep.size:
            drawn = ax.bar(x[keep] + offset, values[keep], 0.25, label=label, color=color)
            ax.bar_label(drawn, labels=[texts[i] for i in keep], fontsize=8)

    def failed(ax, offset, y):
        for i in np.flatnonzero(~np.asarray(ok)):
            ax.text(x[i] + offset, y, "failed", ha="center", va="bottom", rotation=90,
                    color="tab:red")

    fig, ax = axes("success rate on the validation problems", "success [%]")
    ours = [100 * e["report"]["success_rate"] if e["status"] == "ok" else 0.0 for e in tasks]
    paper = [100 * e["paper"]["success_rate"] if e["paper"] else 0.0 for e in tasks]
    bars(ax, -0.13, ours, ok, "skillcell", "tab:blue",
         [f"{v:.0f} % of {e['report']['validation']}" if "report" in e else ""
          for v, e in zip(ours, tasks, strict=True)])
    bars(ax, 0.13, paper, has_paper, "paper", "0.6", [f"{v:.0f} %" for v in paper])
    failed(ax, -0.13, 3)
    ax.set_ylim(0, 125)
    ax.legend(loc="upper center", ncols=2, fontsize=8)
    written.append(out / FIGURES[0])
    fig.savefig(written[-1], dpi=110)

    fig, ax = axes("t_V: solution time per validation problem (median, log scale)", "t_V [s]")
    planning = [e["report"]["t_V_s"]["planning"]["median"] if e["status"] == "ok" else 0.0
                for e in tasks]
    total = [e["report"]["t_V_s"]["with_execution"]["median"] if e["status"] == "ok" else 0.0
             for e in tasks]
    paper = [e["paper"]["t_V_s"] if e["paper"] else 0.0 for e in tasks]
    for offset, values, label, color in [   # a log scale has no zero: missing times left out
            (-0.26, planning, "skillcell, planning only", "tab:cyan"),
            (0.0, total, "skillcell, with execution", "tab:blue"),
            (0.26, paper, "paper", "0.6")]:
        bars(ax, offset, values, np.asarray(values) > 0, label, color,
             [duration(v) for v in values])
    ax.set_yscale("log")
    drawn = [v for v in planning + total + paper if v > 0]
    low = min(drawn, default=1e-3)
    ax.set_ylim(low / 3, max(drawn, default=1.0) * 30)
    failed(ax, 0.0, low / 2)
    ax.legend(loc="upper center", ncols=3, fontsize=8)
    written.append(out / FIGURES[1])
    fig.savefig(written[-1], dpi=110)
    return written
