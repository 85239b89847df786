"""The task benchmark (shared BENCHMARK.md): training plans by the hybrid search, the GTN learned
from them, and validation problems solved online with physical execution; one JSON report and a
table beside the paper's row.

Everything it makes goes to ``out/``: ``plans.json`` (the dataset Xi), ``gtn.json``,
``episodes.json`` (each validation problem's decisions, for ``skillcell explain``),
``<baseline>-episodes.json`` for each baseline asked for (:mod:`skillcell.planning.baselines`,
run on the same validation problems after the GTN), ``<policy>.zip`` for each learned policy
(:mod:`skillcell.planning.policy`, trained on the same plans) and ``report.json``. Each of the
fanned-out parts (plans, validation, each baseline) runs over one executor and keeps its results
as they arrive in ``<file>.shards/`` beside its file, from which ``resume`` goes on.

Validation runs on the cell as the config's ``driver/perception`` sees it (noisy, late object
poses: :mod:`~skillcell.execution.perception`), so the planners and their goal tests decide on
what they observe; the problems are drawn on the true cell, and a success is judged on the true
state (:func:`judged`; the report's ``perception`` keeps the GTN's own verdicts too).
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from skillcell import __version__
from skillcell.config import Cell, Perception, load_cell
from skillcell.errors import SkillcellError
from skillcell.execution.latency import PARTS
from skillcell.execution.motion import MotionPath
from skillcell.execution.perception import Perceived, perceived
from skillcell.planning import baselines as baseline_planners
from skillcell.planning import comparison, online
from skillcell.planning.completion import LIMIT_S, Learn, learn_completed, solve_completed
from skillcell.planning.dataset import Dataset, generate
from skillcell.planning.executors import Executor, ProcessExecutor, Work
from skillcell.planning.gtn import GTN
from skillcell.planning.hb_mp import EXPANSIONS, solve_with_hb_mp
from skillcell.planning.online import Episode, OnlineLoop
from skillcell.planning.paper import PAPER
from skillcell.planning.problems import Problem, draw_problem, generate_problems, goal_reached
from skillcell.planning.search import EXPANSIONS as SEARCH_EXPANSIONS
from skillcell.planning.search import Plan
from skillcell.planning.shards import Records, Shards, fan_out
from skillcell.plugins import PLANNERS, load, load_driver, load_planner
from skillcell.skills.bundle import SkillBundle

_WORKER: dict[str, Any] = {}
TRAINED = "gtn-trained.json"   # with practice: the GTN learned from the training plans alone
BEFORE = "before-practice"      # with practice: the validation of that GTN

NOT_IN_TRUTH = "reached as observed, not in truth"   # a noisy perception's false success


def _operated(cell: Cell, perception: Perception) -> dict[str, Any]:
    """A worker's cell as validation runs it: the true driver (``truth``, which problems are
    drawn on) and the motion path over it seen through ``perception`` (``motion``)."""
    truth = load_driver(cell)
    return {"truth": truth, "motion": MotionPath.for_cell(cell, perceived(truth, perception))}


def judged(cell: Cell, motion: MotionPath, episode: Episode) -> Episode:
    """``episode`` judged on the true cell where ``motion``'s driver perceives it with noise: a
    success only if the goal test passes on the true state too (``observed_success`` keeps the
    online loop's own verdict, on what it observed)."""
    driver = motion.driver
    if not isinstance(driver, Perceived):
        return episode
    episode.observed_success = episode.success
    home = motion.kinematics.fk(np.asarray(cell.robot.home, float))
    missing = episode.success and goal_reached(cell, driver.truth(), episode.problem.goal, home)
    if missing:
        episode.success = False
        episode.fail(online.NOT_IN_TRUTH, f"{NOT_IN_TRUTH}: {'; '.join(missing)}")
    return episode


def _init_validation(cell_path: str, model_path: str, bundles: Mapping[str, SkillBundle],
                     completion: float | None, seed: int, perception: Perception,
                     split: str = "validation") -> None:
    cell = load_cell(cell_path)
    model = load_planner(cell, "online", bundles).load(model_path)
    search = (load_planner(cell, "search", bundles, time_limit=completion, seed=seed)
              if completion is not None else None)
    _WORKER.update(cell=cell, gtn=model, bundles=bundles, search=search, limit=completion,
                   seed=seed, split=split, **_operated(cell, perception))


def _validate(job: tuple[int, int]) -> Episode:
    index, seed = job
    w = _WORKER
    problem = draw_problem(w["cell"], w["split"], index, seed, w["truth"])
    if w["search"] is not None:
        episode = solve_completed(w["cell"], w["gtn"], w["search"], w["bundles"], w["motion"],
                                  problem, limit=w["limit"], seed=w["seed"])
    else:
        episode = OnlineLoop(w["cell"], w["gtn"], w["bundles"], w["motion"],
                             speculate="inline").solve(problem)
    return judged(w["cell"], w["motion"], episode)


def _init_hb_lfd(cell_path: str, bundles: Mapping[str, SkillBundle], expansions: int,
                 seed: int, perception: Perception) -> None:
    cell = load_cell(cell_path)
    _WORKER.update(cell=cell, bundles=bundles, seed=seed,
                   budget=baseline_planners.Budget(expansions=expansions),
                   search=load_planner(cell, "search", bundles, seed=seed),
                   **_operated(cell, perception))


def _solve_hb_lfd(job: tuple[int, int]) -> Episode:
    index, seed = job
    w = _WORKER
    problem = draw_problem(w["cell"], "validation", index, seed, w["truth"])
    episode = baseline_planners.solve_with_search(w["cell"], w["search"], w["bundles"],
                                                  w["motion"], problem, w["budget"],
                                                  seed=w["seed"])
    return judged(w["cell"], w["motion"], episode)


def _defer_hb_mp(cell_path: str, expansions: int, perception: Perception) -> None:
    _WORKER.update(hb_mp=(cell_path, expansions, perception))


def _solve_hb_mp(job: tuple[int, int]) -> Episode:
    """One problem in a process of its own (``maxtasksperchild=1``), whose OMPL sample generator
    is seeded by the problem: its searches are the same whatever process runs them."""
    index, seed = job
    cell_path, expansions, perception = _WORKER.pop("hb_mp")
    cell = load_cell(cell_path)
    planner = load(PLANNERS, baseline_planners.HB_MP)(cell, {}, expansions=expansions,
                                                      seed=seed + 1000 * index)
    cell_run = _operated(cell, perception)
    motion = cell_run["motion"]
    try:
        problem = draw_problem(cell, "validation", index, seed, cell_run["truth"])
        return judged(cell, motion, solve_with_hb_mp(cell, planner, motion, problem, seed=seed))
    finally:
        planner.close()
        motion.driver.close()


def _init_policy(cell_path: str, model_path: str, name: str,
                 bundles: Mapping[str, SkillBundle], perception: Perception) -> None:
    cell = load_cell(cell_path)
    policy = load(PLANNERS, name)(cell, bundles).load(model_path)
    _WORKER.update(cell=cell, bundles=bundles, policy=policy, **_operated(cell, perception))


def _solve_policy(job: tuple[int, int]) -> Episode:
    index, seed = job
    w = _WORKER
    problem = draw_problem(w["cell"], "validation", index, seed, w["truth"])
    episode = baseline_planners.solve_with_policy(w["cell"], w["policy"], w["bundles"],
                                                  w["motion"], problem)
    return judged(w["cell"], w["motion"], episode)


def run(cell: Cell, bundles: Mapping[str, SkillBundle], out: Path, *, train: int, validation: int,
        seed: int = 0, jobs: int = 2, expansions: int | None = SEARCH_EXPANSIONS,
        time_limit: float | None = None, progress: bool = True,
        extra: Mapping[str, Any] | None = None, baselines: Sequence[str] = (),
        completion: float | None = None, practice: int = 0, hb_mp_expansions: int = EXPANSIONS,
        hb_lfd_expansions: int = baseline_planners.EXPANSIONS,
        executor: Executor | None = None, resume: bool = False) -> dict[str, Any]:
    """The whole benchmark; returns the report (also written to ``out/report.json``).
    ``baselines`` (names in :data:`~skillcell.planning.baselines.BASELINES`) are run after the
    GTN on the same validation problems and reported under ``baselines``; a learned policy is
    the planner plugin of its name, trained on the GTN's plans with ``seed``. With
    ``completion`` (s), the search takes over where the GTN stops, for at most that long per
    problem (:mod:`~skillcell.planning.completion`); ``success_rate`` stays the GTN's own.
    With ``practice`` problems (:func:`_practise`), the GTN learns from its completed ones before
    the validation, and the GTN before that is validated too (``practice`` in the report).
    Hb-lfd's searches of a problem share a budget of ``hb_lfd_expansions`` expanded states, and
    Hb-mp searches with a budget of ``hb_mp_expansions`` expanded states per search. The
    training search's budget per problem is ``expansions`` expanded states and ``time_limit`` s
    (either None for none): with the time limit off the dataset does not depend on the load.
    The training plans, validation episodes and baseline runs go over ``executor`` (default
    ``jobs`` local processes); with ``resume`` a run interrupted goes on from its shards."""
    unknown = [b for b in baselines if b not in baseline_planners.BASELINES]
    if unknown:
        raise SkillcellError(f"no baseline {', '.join(unknown)} (built: "
                             f"{', '.join(baseline_planners.BASELINES)})")
    baseline_planners.require(baselines)
    perception = cell.driver.perception
    out.mkdir(parents=True, exist_ok=True)
    driver = load_driver(cell)   # training goals settled as the validation ones are (an object put on another
    try:                         # slides down over it): the search's goal test is the same
        problems = generate_problems(cell, "training", train, seed, driver)
    finally:
        driver.close()
    fan = Fan(executor or ProcessExecutor(jobs), out, resume, progress)
    dataset, t_d = generate(cell, bundles, problems, seed=seed, executor=fan.executor,
                            progress=progress, shards=out / "plans.shards", resume=resume,
                            expansions=expansions, time_limit=time_limit)
    dataset.save(out / "plans.json")
    plans = dataset.plans
    planner = load_planner(cell, "online", bundles)
    t0 = time.perf_counter()
    gtn = planner.learn(plans, {"dataset": "plans.json", "seed": seed})
    t_l = time.perf_counter() - t0
    gtn.save(out / "gtn.json")
    if practice:
        gtn, practised = _practise(cell, planner.learn, gtn, plans, bundles, out, practice, seed,
                                   fan, completion or LIMIT_S,
                                   {"dataset": "plans.json", "seed": seed})
    episodes = _run_validation(cell, out / "gtn.json", bundles, validation, seed, fan, completion)
    (out / "episodes.json").write_text(json.dumps([e.to_dict() for e in episodes], allow_nan=False) + "\n")
    report = {**(extra or {}), **_report(cell, dataset, t_d, gtn, t_l, episodes, seed),
              "planners": [comparison.GTN, *baselines]}
    if completion is not None:
        report["completion"] = _completion_report(episodes, completion)
    if practice:
        before = _run_validation(cell, out / TRAINED, bundles, validation, seed, fan, completion,
                                 name=BEFORE)
        report["practice"] = {**practised, "episodes_before": _episodes_file(out, BEFORE, before),
                              "before": _before_report(before)}
    for baseline in baselines:
        if baseline == baseline_planners.HB_LFD:
            work = Work(_init_hb_lfd, (str(cell.path), dict(bundles), hb_lfd_expansions, seed,
                                       perception), _solve_hb_lfd, _close_worker)
            runs = _run_jobs(cell, fan, baseline, work, validation, seed,
                             {"expansions": hb_lfd_expansions})
            entry = _hb_lfd_report(runs, hb_lfd_expansions, dataset, episodes,
                                   _episodes_file(out, baseline, runs))
        elif baseline == baseline_planners.HB_MP:
            work = Work(_defer_hb_mp, (str(cell.path), hb_mp_expansions, perception), _solve_hb_mp,
                        fresh=True)
            runs = _run_jobs(cell, fan, baseline, work, validation, seed,
                             {"expansions": hb_mp_expansions})
            entry = _hb_mp_report(runs, hb_mp_expansions, episodes,
                                  _episodes_file(out, baseline, runs))
        else:
            learner = load(PLANNERS, baseline)(cell, bundles, seed=seed)
            t0 = time.perf_counter()
            policy = learner.learn(plans, {"dataset": "plans.json", "seed": seed})
            t_policy = time.perf_counter() - t0
            model = policy.save(out / f"{baseline}.zip")
            work = Work(_init_policy, (str(cell.path), str(model), baseline, dict(bundles),
                                       perception), _solve_policy, _close_worker)
            runs = _run_jobs(cell, fan, baseline, work, validation, seed,
                             {"model_sha256": _sha256(model)})
            entry = _policy_report(baseline, policy.training, t_policy, model.name, runs, episodes,
                                   _episodes_file(out, baseline, runs))
        report.setdefault("baselines", {})[baseline] = entry
    (out / "report.json").write_text(json.dumps(report, indent=1, allow_nan=False) + "\n")
    return report


def _episodes_file(out: Path, baseline: str, runs: list[Episode]) -> str:
    """Write ``runs`` to ``out/<baseline>-episodes.json``; its name."""
    name = f"{baseline}-episodes.json"
    (out / name).write_text(json.dumps([e.to_dict() for e in runs], allow_nan=False) + "\n")
    return name


@dataclass(frozen=True)
class Fan:
    """Where a benchmark's fanned-out parts run (``executor``) and are kept: each part's
    results in ``out/<name>.shards/`` as they arrive (``out`` None: nowhere), gone on from with
    ``resume``; ``progress`` for the progress bars."""

    executor: Executor
    out: Path | None
    resume: bool = False
    progress: bool = True


def _run_validation(cell: Cell, model: Path, bundles: Mapping[str, SkillBundle], count: int,
                    seed: int, fan: Fan, completion: float | None = None,
                    split: str = "validation", name: str = "validation") -> list[Episode]:
    """Problems ``0 .. count - 1`` of ``split`` and ``seed`` solved with the GTN file ``model``
    (and the search after it, with ``completion`` s), in problem order, as part ``name``."""
    work = Work(_init_validation, (str(cell.path), str(model), dict(bundles), completion, seed,
                                   cell.driver.perception, split), _validate, _close_worker)
    return _run_jobs(cell, fan, name, work, count, seed,
                     {"gtn_sha256": _sha256(model), "completion": completion, "split": split})


def _run_jobs(cell: Cell, fan: Fan, name: str, work: Work, count: int, seed: int,
              options: Mapping[str, Any]) -> list[Episode]:
    """Problems ``0 .. count - 1`` of ``seed``, each ``work.solve((index, seed))`` over
    ``fan``, part ``name`` (its shards ``episodes.shards`` for validation, else
    ``<name>-episodes.shards``, made by ``options``); the episodes in problem order."""
    run = {"kind": name, "cell": cell.name, "seed": seed, "count": count,
           "skillcell_version": __version__, **options}
    if not cell.driver.perception.exact():   # without, the shards of runs before it was kept
        run["perception"] = cell.driver.perception.to_dict()
    file = "episodes" if name == "validation" else f"{name}-episodes"
    shards = (Shards(fan.out / f"{file}.shards", run, resume=fan.resume)
              if fan.out is not None else None)
    records = Records(Episode.to_dict, lambda job, why: _crashed(cell, job, why).to_dict(),
                      lambda r: r["success"])
    done = fan_out(fan.executor, work, records, [(k, (k, seed)) for k in range(count)], shards,
                   desc=name, progress=fan.progress)
    return [Episode.from_dict(r) for r in done]


def _crashed(cell: Cell, job: tuple[int, int], reason: str) -> Episode:
    """The failed episode of validation problem ``job`` (index, seed), whose worker died."""
    driver = load_driver(cell)
    try:
        return Episode(draw_problem(cell, "validation", *job, driver), False, reason,
                       kind=online.WORKER_DIED)
    finally:
        driver.close()


def _close_worker() -> None:
    _WORKER["motion"].driver.close()


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _budget(t_d: Mapping[str, Any]) -> str:
    """The training search's budget as the table has it."""
    parts = [f"{t_d['expansions']} states" if t_d.get("expansions") is not None else "",
             f"{t_d['time_limit']:g} s" if t_d.get("time_limit") is not None else ""]
    return "budget " + " and ".join(p for p in parts if p)


def _stats(x: list[float]) -> dict[str, float]:
    a = np.asarray(x, float) if x else np.zeros(1)
    return {"median": float(np.median(a)), "p90": float(np.percentile(a, 90)),
            "p99": float(np.percentile(a, 99)), "max": float(a.max())}


def _latency(episodes: list[Episode]) -> dict[str, Any]:
    """The decisions' latency (:mod:`~skillcell.execution.latency`) over the decisions that
    started a skill: the total, of it the deciding (all but the settle), each part's median (ms)
    and calls, and the median cell time of the settles in it (s)."""
    laps = [d for e in episodes for d in e.decisions if "latency_ms" in d]
    ms = [d["latency_ms"] for d in laps]
    parts = (*PARTS, "checks")
    return {"decisions": len(laps), "total": _stats([m["total"] for m in ms]),
            "deciding": _stats([m["total"] - m["settle"] for m in ms]),
            "parts": {p: _stats([m[p] for m in ms])["median"] for p in parts},
            "calls": {p: _stats([d["latency_calls"][p] for d in laps])["median"] for p in PARTS},
            "settle_cell_s": _stats([d["settle_s"] for d in laps])["median"]}


def _cycle(episodes: list[Episode]) -> dict[str, Any]:
    """Per problem that executed a skill, its cycle time (s, as a real-time cell takes it)
    against the pure motion time of its skills: their ratio summarised, and each."""
    moved = [e for e in episodes if e.motion_s > 0]
    return {"ratio": _stats([e.cycle_s / e.motion_s for e in moved]),
            "cycle_s": _stats([e.cycle_s for e in moved]),
            "motion_s": _stats([e.motion_s for e in moved]),
            "each": [{"problem": e.problem.index, "cycle_s": e.cycle_s, "motion_s": e.motion_s}
                     for e in moved]}


def _report(cell: Cell, dataset: Dataset, t_d: float, gtn: GTN, t_l: float, episodes: list[Episode],
            seed: int) -> dict:
    per_problem = [s.plan.seconds for s in dataset.solved if s.plan is not None]
    expanded = [s.plan.expanded for s in dataset.solved if s.plan is not None]
    t_e = [d["t_ms"] for e in episodes for d in e.decisions if "planner" not in d]
    return {
        "cell": cell.name, "seed": seed, "skillcell_version": __version__,
        "train": len(dataset.solved), "validation": len(episodes),
        "t_D_s": {"total": t_d, "per_problem": _stats(per_problem), "each": per_problem,
                  "time_limit": dataset.provenance["search"].get("time_limit"),
                  "expansions": dataset.provenance["search"].get("expansions"),
                  "expanded": {**_stats(expanded), "each": expanded},
                  "unsolved": [{"problem": s.problem.index, "reason": s.reason}
                               for s in dataset.solved if s.plan is None]},
        "gtn": {"nodes": len(gtn.nodes), "edges": len(gtn.edges), "tpgmms": gtn.n_tpgmms,
                "plans": [list(p) for p in gtn.plans]},
        "t_L_s": t_l,
        "t_E_ms": _stats(t_e),
        "latency_ms": _latency(episodes),
        "cycle": _cycle(episodes),
        "t_V_s": {"planning": _stats([e.planning_s for e in episodes]),
                  "with_execution": _stats([e.total_s for e in episodes]),
                  "each": [{"problem": e.problem.index, "planning": e.planning_s, "with_execution": e.total_s}
                           for e in episodes]},
        "goals_out_of_reach": {   # drawn, found out of the scripts' reach, redrawn (problems.py)
            "training": sum(len(s.problem.unreachable) for s in dataset.solved),
            "validation": sum(len(e.problem.unreachable) for e in episodes)},
        "success_rate": _alone_rate(episodes),
        "perception": _perception_report(cell.driver.perception, episodes),
        "failures": _gtn_failures(episodes),
    }


def _alone(episode: Episode) -> bool:
    """Whether the GTN reached the goal without a search."""
    return episode.success and episode.completion is None


def _alone_rate(episodes: Sequence[Episode]) -> float:
    return float(np.mean([_alone(e) for e in episodes])) if episodes else 0.0


def _gtn_failures(episodes: Sequence[Episode]) -> list[dict[str, Any]]:
    """The problems the GTN did not reach alone: where and why it stopped, its skills."""
    return [{"problem": e.problem.index,
             "reason": e.completion["gtn_reason"] if e.completion else e.reason,
             "kind": e.completion.get("gtn_kind") if e.completion else e.kind,
             "skills": e.skills[:e.completion["after_skills"]] if e.completion else e.skills}
            for e in episodes if not _alone(e)]


def _perception_report(perception: Perception, episodes: list[Episode]) -> dict[str, Any]:
    """The perception the validation ran with (SI units) and, where it was not exact, the GTN's
    own verdicts on what it observed: how often it saw its goal reached, and how often that was
    not true (success is judged on the true state: :func:`judged`)."""
    out: dict[str, Any] = perception.to_dict()
    if not perception.exact():
        observed = [bool(e.observed_success) and e.completion is None for e in episodes]
        out["observed_success_rate"] = float(np.mean(observed)) if episodes else 0.0
        out["not_in_truth"] = sum(bool(e.observed_success) and not e.success for e in episodes)
    return out


def _completion_report(episodes: list[Episode], limit: float) -> dict[str, Any]:
    """The search's part where it took over from the GTN: how often, the success of the two
    together, their planning times and the failures left."""
    taken = [e for e in episodes if e.completion is not None]
    return {
        "search_limit_s": limit,
        "used": len(taken),
        "solved_by_search": sum(e.success for e in taken),
        "success_rate": float(np.mean([e.success for e in episodes])) if episodes else 0.0,
        "t_V_s": {"planning": _stats([e.planning_s for e in episodes]),
                  "with_execution": _stats([e.total_s for e in episodes])},
        "failures": [{"problem": e.problem.index, "reason": e.reason, "kind": e.kind,
                      "skills": e.skills}
                     for e in episodes if not e.success],
    }


def _practise(cell: Cell, learn: Learn, trained_gtn: GTN, plans: Sequence[tuple[Problem, Plan]],
              bundles: Mapping[str, SkillBundle], out: Path, count: int, seed: int, fan: Fan,
              limit: float, provenance: Mapping[str, Any]) -> tuple[GTN, dict[str, Any]]:
    """Practice problems ``0 .. count - 1`` of ``seed`` solved with ``trained_gtn`` (saved as
    ``out/gtn.json``) and the search completing it (``limit`` s each), then the GTN learned
    again (``learn``, the online planner's) with the completed plans
    (:func:`~skillcell.planning.completion.learn_completed`) into ``out/gtn.json``, the GTN
    before kept as ``out/gtn-trained.json``; the new GTN and the report's ``practice`` part."""
    trained = (out / "gtn.json").replace(out / TRAINED)
    runs = _run_validation(cell, trained, bundles, count, seed, fan, limit, split="practice",
                           name="practice")
    t0 = time.perf_counter()
    gtn = learn_completed(learn, cell, plans, runs, provenance)
    t_l = time.perf_counter() - t0
    gtn.save(out / "gtn.json")
    return gtn, {"problems": count, "search_limit_s": limit,
                 "gtn_alone": sum(_alone(e) for e in runs),
                 "used": sum(e.completion is not None for e in runs),
                 "solved_by_search": sum(e.success and e.completion is not None for e in runs),
                 "plans_added": len(gtn.provenance["online_plans"]), "t_L_s": t_l,
                 "gtn_before": {"nodes": len(trained_gtn.nodes),
                                "edges": len(trained_gtn.edges),
                                "tpgmms": trained_gtn.n_tpgmms},
                 "episodes": _episodes_file(out, "practice", runs)}


def _before_report(episodes: list[Episode]) -> dict[str, Any]:
    """The validation of the GTN before practice: its own success, and with the search."""
    return {"success_rate": _alone_rate(episodes),
            "completed_success_rate": float(np.mean([e.success for e in episodes]))
            if episodes else 0.0,
            "failures": _gtn_failures(episodes)}


def _solution_times(episodes: list[Episode]) -> list[float]:
    """The GTN's planning time (s) per problem it solved, or per problem if it solved none."""
    return [e.planning_s for e in episodes if e.success] or [e.planning_s for e in episodes]


def _hb_lfd_report(runs: list[Episode], expansions: int, dataset: Dataset,
                   gtn_episodes: list[Episode], episodes_file: str) -> dict[str, Any]:
    """Hb-lfd online's part of the report: its budget, what that is in GTN planning times in
    this run, success, times, effort and failures, and its planning time against the GTN's: the
    median ratio per problem, over the problems both solved (``runs`` and ``gtn_episodes`` in
    the same problem order)."""
    searches = [e.decisions for e in runs]
    times = _solution_times(gtn_episodes)
    gtn_median = float(np.median(times)) if times else 0.0
    plans = [s.plan for s in dataset.solved if s.plan is not None]
    expanded = sum(p.expanded for p in plans)
    state_s = sum(p.seconds for p in plans) / expanded if expanded else None
    in_gtn = expansions * state_s / gtn_median if state_s and gtn_median > 0 else None
    return {
        "planner": "the hybrid search online, planning again from the observed state",
        "budget_expansions": expansions,
        "budget_rule": (f"{expansions} expanded states per problem, shared by its searches (at "
                        f"most {baseline_planners.SEARCHES}); no time limit, so the same seed "
                        "gives the same episodes"
                        + (f"; at the {1e3 * state_s:.1f} ms a state took in the training "
                           f"searches, about {in_gtn:.0f} x the GTN's median planning time per "
                           f"problem it solved ({1e3 * gtn_median:.1f} ms)"
                           if in_gtn is not None else "")),
        "budget_in_gtn_planning_times": in_gtn,
        "validation": len(runs),
        "success_rate": float(np.mean([e.success for e in runs])) if runs else 0.0,
        "t_V_s": {"planning": _stats([e.planning_s for e in runs]),
                  "with_execution": _stats([e.total_s for e in runs]),
                  "each": [{"problem": e.problem.index, "planning": e.planning_s,
                            "with_execution": e.total_s} for e in runs]},
        "searches": _stats([len(d) for d in searches]),
        "search_ms": _stats([r["t_ms"] for d in searches for r in d]),
        "expanded": _stats([r["expanded"] for d in searches for r in d
                            if r["expanded"] is not None]),
        **_ratios(runs, gtn_episodes),
        "episodes": episodes_file,
        "failures": [{"problem": e.problem.index, "reason": e.reason, "kind": e.kind,
                      "skills": e.skills}
                     for e in runs if not e.success],
    }


def _ratios(runs: list[Episode], gtn_episodes: list[Episode]) -> dict[str, Any]:
    """A planner's times over the GTN's, planning and with execution, each the median ratio per
    problem over the problems both solved (``runs`` and ``gtn_episodes`` in problem order), and
    how many those are."""
    both = [(b, g) for b, g in zip(runs, gtn_episodes, strict=True)
            if b.success and g.success and g.planning_s > 0]

    def median(ratios: list[float]) -> float | None:
        return float(np.median(ratios)) if ratios else None
    return {"planning_ratio_to_gtn": median([b.planning_s / g.planning_s for b, g in both]),
            "with_execution_ratio_to_gtn": median([b.total_s / g.total_s for b, g in both]),
            "solved_by_both": len(both)}


def _hb_mp_report(runs: list[Episode], expansions: int, gtn_episodes: list[Episode],
                  episodes_file: str) -> dict[str, Any]:
    """Hb-mp's part of the report: its budget, success, times, effort (states expanded, skills
    simulated, joint paths and RRT-Connect searches) and failures, and its planning time against
    the GTN's: the median ratio per problem over the problems both solved."""
    searches = [r for e in runs for r in e.decisions]

    def effort(key: str) -> dict[str, float]:
        return _stats([r[key] for r in searches if r.get(key) is not None])
    return {
        "planner": ("the hybrid search over skills made by RRT-Connect (OMPL) in joint space, "
                    "simulated in a copy of the cell; heuristic: the goal test's unmet conditions"),
        "budget_expansions": expansions,
        "validation": len(runs),
        "success_rate": float(np.mean([e.success for e in runs])) if runs else 0.0,
        "t_V_s": {"planning": _stats([e.planning_s for e in runs]),
                  "with_execution": _stats([e.total_s for e in runs]),
                  "each": [{"problem": e.problem.index, "planning": e.planning_s,
                            "with_execution": e.total_s} for e in runs]},
        "searches": _stats([len(e.decisions) for e in runs]),
        "search_ms": effort("t_ms"),
        "expanded": effort("expanded"), "simulated": effort("simulated"),
        "joint_paths": effort("joint_paths"), "rrt_connect": effort("rrt_connect"),
        **_ratios(runs, gtn_episodes),
        "episodes": episodes_file,
        "failures": [{"problem": e.problem.index, "reason": e.reason, "kind": e.kind,
                      "skills": e.skills}
                     for e in runs if not e.success],
    }


def _policy_report(name: str, training: Mapping[str, Any], t_l: float, model: str,
                   runs: list[Episode], gtn_episodes: list[Episode],
                   episodes_file: str) -> dict[str, Any]:
    """A learned policy's part of the report: how it was trained (``t_L_s``, the stopping rule,
    per epoch the loss, next-skill accuracy and frame error), its success, times and failures,
    and its decision time against the GTN's (the ratio of the medians)."""
    t_e = [d["t_ms"] for e in runs for d in e.decisions]
    gtn_t_e = [d["t_ms"] for e in gtn_episodes for d in e.decisions if "planner" not in d]
    ratio = (float(np.median(t_e) / np.median(gtn_t_e))
             if t_e and gtn_t_e and np.median(gtn_t_e) > 0 else None)
    return {
        "planner": baseline_planners.DESCRIPTIONS[name], "model": model, "t_L_s": t_l,
        "training": {k: training[k] for k in ("plans", "samples", "epochs", "max_epochs",
                                              "loss_goal", "stopped", "loss", "accuracy",
                                              "frame_mse", "history")},
        "validation": len(runs),
        "success_rate": float(np.mean([e.success for e in runs])) if runs else 0.0,
        "t_E_ms": _stats(t_e),
        "decision_ratio_to_gtn": ratio,
        **_ratios(runs, gtn_episodes),
        "t_V_s": {"planning": _stats([e.planning_s for e in runs]),
                  "with_execution": _stats([e.total_s for e in runs]),
                  "each": [{"problem": e.problem.index, "planning": e.planning_s,
                            "with_execution": e.total_s} for e in runs]},
        "skills": _stats([len(e.skills) for e in runs]),
        "episodes": episodes_file,
        "failures": [{"problem": e.problem.index, "reason": e.reason, "kind": e.kind,
                      "skills": e.skills}
                     for e in runs if not e.success],
    }


def table(report: dict[str, Any]) -> str:
    """The report as a table beside the paper's row for the same task, then the planners side
    by side if baselines ran (:func:`~skillcell.planning.comparison.table`)."""
    xi, t_d, g, t_l, t_v, t_e, success = PAPER.get(report["cell"], (None,) * 7)
    gtn = report["gtn"]
    rows = []
    if report.get("skills_from") == "recording":
        rows.append(("skills: bundles from the recording", f"{report['t_skills_s']:.1f} s",
                     "about 7 s per skill"))
    rows += [
        ("training problems (Xi)", f"{report['train']}", f"{xi}"),
        ("t_D: plan generation", f"{report['t_D_s']['total']:.1f} s "
         f"({report['t_D_s']['per_problem']['median']:.2f} s/problem median)", f"{t_d} h"),
        ("|G|: nodes, edges, TP-GMMs", f"({gtn['nodes']}, {gtn['edges']}, {gtn['tpgmms']}), "
         f"{len(gtn['plans'])} plans", f"{g}"),
        ("t_L: GTN learning", f"{report['t_L_s']:.3f} s", f"{t_l} s"),
        ("t_E: one GTN query", f"{report['t_E_ms']['median']:.2f} ms median, "
         f"{report['t_E_ms']['p99']:.2f} ms p99", f"{t_e} s"),
        ("t_V: per problem, planning", f"{report['t_V_s']['planning']['median'] * 1e3:.1f} ms median", ""),
        ("t_V: per problem, with execution", f"{report['t_V_s']['with_execution']['median']:.1f} s median",
         f"{t_v} s"),
        ("success", f"{100 * report['success_rate']:.0f} % of {report['validation']}",
         f"{100 * success:.0f} %" if success is not None else ""),
    ]
    if "expanded" in report["t_D_s"]:   # reports before it was kept lack it
        effort = report["t_D_s"]["expanded"]
        after = next(i for i, r in enumerate(rows) if r[0].startswith("t_D")) + 1
        rows.insert(after, ("search effort: states expanded", f"{effort['median']:.0f} median, "
                        f"{effort['max']:.0f} max ({_budget(report['t_D_s'])})", ""))
    if "latency_ms" in report:   # reports before it was kept lack it
        after = next(i for i, r in enumerate(rows) if r[0].startswith("t_E")) + 1
        rows[after:after] = latency_rows(report)
    dropped = report.get("goals_out_of_reach", {})
    if any(dropped.values()):
        rows.append(("goals drawn out of reach, redrawn", f"{dropped['training']} training, "
                     f"{dropped['validation']} validation", ""))
    seen = report.get("perception", {})
    if "observed_success_rate" in seen:   # noisy: success is the true state's
        camera = Perception(*(seen[k] for k in ("position_noise", "angle_noise", "latency")))
        rows.append(("perception of the object poses", f"{camera.describe()}: the GTN saw "
                     f"{100 * seen['observed_success_rate']:.0f} % solved; "
                     f"{seen['not_in_truth']} successes seen were not true", ""))
    done = report.get("completion")
    if done is not None:
        rows.append(("success, the search completing the GTN",
                     f"{100 * done['success_rate']:.0f} % of {report['validation']} (search in "
                     f"{done['used']}, solved {done['solved_by_search']}; "
                     f"{done['search_limit_s']:g} s each)", ""))
    practised = report.get("practice")
    if practised is not None:
        before, g = practised["before"], practised["gtn_before"]
        rows.append(("success before practice (the GTN alone)",
                     f"{100 * before['success_rate']:.0f} % of {report['validation']}, GTN "
                     f"({g['nodes']}, {g['edges']}, {g['tpgmms']}); practice on "
                     f"{practised['problems']}: search in {practised['used']}, "
                     f"{practised['plans_added']} plans learned", ""))
    w = max(len(r[0]) for r in rows)
    v = max(len(r[1]) for r in rows)
    lines = [f"{'':{w}}  {'skillcell':{v}}  paper", f"{'-' * w}  {'-' * v}  -----"]
    lines += [f"{a:{w}}  {b:{v}}  {c}" for a, b, c in rows]
    for f in report["failures"]:
        lines.append(f"  failed: validation problem {f['problem']}: {f['reason']}")
    for f in done["failures"] if done is not None else []:
        lines.append(f"  failed, completed by the search too: validation problem {f['problem']}: "
                     f"{f['reason']}")
    for f in report["t_D_s"]["unsolved"]:
        lines.append(f"  no training plan: problem {f['problem']}: {f['reason']}")
    if report.get("baselines"):
        lines += ["", comparison.table(report)]
    return "\n".join(lines)


def latency_rows(report: Mapping[str, Any]) -> list[tuple[str, str, str]]:
    """The table's rows for the decisions' latency and the cycle time, which t_E is not."""
    lat, cycle = report["latency_ms"], report["cycle"]
    total, deciding, parts, calls = lat["total"], lat["deciding"], lat["parts"], lat["calls"]
    return [
        ("latency: motion end to next start", f"{total['median']:.1f} ms median, "
         f"{total['p90']:.1f} p90, {total['p99']:.1f} p99 (t_E is one GTN query in it)", ""),
        ("latency less the settle: deciding", f"{deciding['median']:.1f} ms median, "
         f"{deciding['p90']:.1f} p90, {deciding['p99']:.1f} p99", ""),
        ("latency parts (medians)", ", ".join(f"{p} {parts[p]:.1f}" for p in parts) + " ms; "
         f"{calls['gtn']:.0f} GTN queries, {calls['ik']:.0f} IK solves", ""),
        ("settle after a skill (cell time)", f"{1e3 * lat['settle_cell_s']:.0f} ms median", ""),
        ("cycle time / pure motion time", f"{cycle['ratio']['median']:.2f} median, "
         f"{cycle['ratio']['max']:.2f} max ({cycle['cycle_s']['median']:.1f} s against "
         f"{cycle['motion_s']['median']:.1f} s median)", ""),
    ]
