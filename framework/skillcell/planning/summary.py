"""The task benchmarks as one (``skillcell bench all``): the tasks run in turn, a failed one
recorded with its error while the others still run, and their reports combined beside the
paper's figures into one summary, one markdown table and PNG figures.

Everything goes to ``out/``: ``report.json`` (the summary, ``schemas/bench-summary.schema.json``,
each task's report as ``benchmark.run`` returns it), ``table.md``, ``success.png`` (success rate
per planner and task, ours and the paper's), ``solve_time.png`` (t_V per planner and task, log
scale) and, if MLP or NPI ran, ``training.png`` (their training curves). The table and figures
are rebuilt from report files alone (:func:`load`), without running anything.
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
from skillcell.planning import comparison, paper
from skillcell.planning.baselines import POLICIES
from skillcell.planning.comparison import LABELS, duration
from skillcell.planning.paper import PAPER
from skillcell.schema import validate
from skillcell.shipped import SHORT_NAMES

FORMAT = "skillcell-bench-summary"
FORMAT_VERSION = 1
FIGURES = ("success.png", "solve_time.png")
TRAINING = "training.png"   # written if MLP or NPI ran
NO_PLOT = ("the PNG figures need matplotlib: pip install 'skillcell[plot]' (in a checkout: "
           "pip install -e '.[plot]')")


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


COLORS = {"gtn": "tab:blue", "hb-lfd": "tab:orange", "hb-mp": "tab:red", "mlp": "tab:green",
          "npi": "tab:purple"}


def _methods(tasks: Sequence[Mapping[str, Any]]) -> list[str]:
    """The planners that ran in any of ``tasks``, in the table's order (the GTN always)."""
    ran = {p for e in tasks for p in e.get("report", {}).get("baselines", {})}
    return [p for p in comparison.PLANNERS if p == comparison.GTN or p in ran]


def _ours(entry: Mapping[str, Any], method: str, key: str) -> float | None:
    """Planner ``method``'s success [%] (``key`` ``success``) or median t_V [s] (``planning``,
    ``with_execution``) in task ``entry``; None if it did not run there."""
    report = entry.get("report")
    if report is not None and method != comparison.GTN:
        report = report.get("baselines", {}).get(method)
    if report is None:
        return None
    return 100 * report["success_rate"] if key == "success" else report["t_V_s"][key]["median"]


def _papers(entry: Mapping[str, Any], method: str, key: str) -> float | None:
    """The paper's figure for the same, where it gives one: the GTN's success and t_V per task,
    the MLP's and NPI's success (about 30 % on every task)."""
    given = entry["paper"]
    if given is None:
        return None
    if method == comparison.GTN:
        return {"success": 100 * given["success_rate"], "with_execution": given["t_V_s"]}.get(key)
    return 100 * paper.POLICY_SUCCESS if method in POLICIES and key == "success" else None


def figures(summary: Mapping[str, Any], out: Path) -> list[Path]:
    """Write ``out/success.png`` (success rate per planner and task), ``out/solve_time.png``
    (t_V per planner and task, planning only and with execution, log scale), each with the
    paper's figures as markers, and ``out/training.png`` if MLP or NPI ran (their training
    curves: loss, next-skill accuracy, parameter error); returns their paths. A failed task is
    marked ``failed`` where its bars would be."""
    if not can_plot():
        raise SkillcellError(NO_PLOT)
    from matplotlib.figure import Figure

    tasks = summary["tasks"]
    methods = _methods(tasks)
    x = np.arange(len(tasks), dtype=float)
    width = min(0.8 / len(methods), 0.3)
    labels = [_name(e, "\n") for e in tasks]
    out.mkdir(parents=True, exist_ok=True)
    written = []

    def panel(ax, key: str, text, log: bool) -> list[float]:
        """Bars per planner of figure ``key``, the paper's as markers; the values drawn."""
        ax.set(xticks=x, xticklabels=labels)
        drawn, marked = [], False
        for j, method in enumerate(methods):
            at = x + (j - (len(methods) - 1) / 2) * width
            ours = [_ours(e, method, key) for e in tasks]
            keep = [i for i, v in enumerate(ours) if v is not None and (v > 0 or not log)]
            if keep:
                bars = ax.bar(at[keep], [ours[i] for i in keep], width,
                              label=comparison.LABELS[method], color=COLORS[method])
                ax.bar_label(bars, labels=[text(ours[i]) for i in keep], fontsize=7,
                             rotation=90 if len(methods) > 2 else 0, padding=2)
                drawn += [ours[i] for i in keep]
            given = [(i, _papers(e, method, key)) for i, e in enumerate(tasks)]
            given = [(i, v) for i, v in given if v is not None]
            if given:
                ax.scatter([at[i] for i, _ in given], [v for _, v in given], marker="D", s=22,
                           color="black", zorder=3, label=None if marked else "paper")
                marked = True
                drawn += [v for _, v in given]
        for i, e in enumerate(tasks):
            if e["status"] != "ok":
                ax.text(x[i], 0.5, "failed", ha="center", va="bottom", rotation=90,
                        color="tab:red", transform=ax.get_xaxis_transform())
        return drawn

    def figure(rows: int):
        return Figure(figsize=(max(7.0, 0.45 * len(tasks) * len(methods) + 3.0), 1.0 + 3.6 * rows),
                      layout="constrained")

    fig = figure(1)
    ax = fig.subplots()
    panel(ax, "success", lambda v: f"{v:.0f} %", log=False)
    ax.set(title="success rate on the validation problems (paper: markers)",
           ylabel="success [%]", ylim=(0, 135))
    ax.legend(loc="upper center", ncols=len(methods) + 1, fontsize=8)
    written.append(out / FIGURES[0])
    fig.savefig(written[-1], dpi=110)

    fig = figure(2)
    for ax, key, what in zip(fig.subplots(2, 1, sharex=True), ("planning", "with_execution"),
                             ("planning only", "with execution"), strict=True):
        drawn = panel(ax, key, duration, log=True)
        ax.set(title=f"t_V per validation problem, {what} (median, log scale)",
               ylabel="t_V [s]", yscale="log")
        ax.set_ylim(min(drawn, default=1e-3) / 3, max(drawn, default=1.0) * 300)
        ax.legend(loc="upper center", ncols=len(methods) + 1, fontsize=8)
    written.append(out / FIGURES[1])
    fig.savefig(written[-1], dpi=110)

    curves = [(f"{_name(e)} {comparison.LABELS[p]}", entry["training"]["history"])
              for e in tasks for p, entry in e.get("report", {}).get("baselines", {}).items()
              if p in POLICIES and entry["training"].get("history", {}).get("loss")]
    if curves:
        fig = Figure(figsize=(13.0, 4.2), layout="constrained")
        axes = fig.subplots(1, 3)
        for label, history in curves:
            epochs = np.arange(1, len(history["loss"]) + 1)
            axes[0].plot(epochs, history["loss"], label=label)
            axes[1].plot(epochs, 100 * np.asarray(history["accuracy"]), label=label)
            axes[2].plot(epochs, history["frame_mse"], label=label)
        for ax, title, ylabel, log in [
                (axes[0], "training loss (MSE)", "loss", True),
                (axes[1], "next-skill accuracy", "accuracy [%]", False),
                (axes[2], "parameter error (frames' MSE)", "MSE", True)]:
            ax.set(title=title, xlabel="epoch", ylabel=ylabel, yscale="log" if log else "linear")
        axes[0].legend(fontsize=8)
        fig.suptitle("MLP and NPI on their training plans")
        written.append(out / TRAINING)
        fig.savefig(written[-1], dpi=110)
    return written
