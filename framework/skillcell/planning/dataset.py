"""The plan dataset Xi (paper Sec. V-A-2): the hybrid search's plans for a set of problems.

A JSON file, format ``skillcell-plan-dataset`` version 1, checked against
``schemas/plan-dataset.schema.json``: the cell, the seed, provenance (skillcell version, the
search's options, the SHA-256 of every skill bundle's manifest), and for each problem either its
plan ``s0 (a0, TP0) s1 ... sG`` (states as end-effector pose, gap and object poses; each action
with its free values, their frames and the start's confidence) with the search's effort, or why
no plan was found. Written atomically; :func:`load_dataset` refuses a damaged file by field.

:func:`generate` solves problems over an executor (:mod:`~skillcell.planning.executors`), each
plan written to a shard as it arrives (:mod:`~skillcell.planning.shards`), with a progress bar.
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
from skillcell.config import Cell, load_cell
from skillcell.errors import SkillcellError
from skillcell.execution.kinematics import ArmKinematics
from skillcell.jsonfile import expect_name, read_checked, write_checked
from skillcell.planning.executors import Executor, ProcessExecutor, Work
from skillcell.planning.problems import Problem
from skillcell.planning.search import NoPlan, Plan, Step, initial_state
from skillcell.planning.shards import Records, Shards, fan_out
from skillcell.skills.bundle import SkillBundle
from skillcell.state import CellState

FORMAT = "skillcell-plan-dataset"
FORMAT_VERSION = 1


@dataclass
class Solved:
    """One problem of the dataset: its plan, or why there is none."""

    problem: Problem
    plan: Plan | None
    reason: str | None = None


@dataclass
class Dataset:
    cell: str
    seed: int
    solved: list[Solved]
    provenance: dict[str, Any]

    @property
    def plans(self) -> list[tuple[Problem, Plan]]:
        return [(s.problem, s.plan) for s in self.solved if s.plan is not None]

    def to_dict(self) -> dict[str, Any]:
        return {"format": FORMAT, "format_version": FORMAT_VERSION, "cell": self.cell, "seed": self.seed,
                "provenance": self.provenance, "problems": [_solved_dict(s) for s in self.solved]}

    def save(self, path: str | Path) -> Path:
        """Write the dataset to ``path`` (JSON), atomically."""
        return write_checked(path, self.to_dict(), "plan-dataset", "plan dataset")


def state_dict(s: CellState) -> dict[str, Any]:
    return {"ee": s.ee.tolist(), "gripper": float(s.gripper),
            "objects": {k: v.tolist() for k, v in s.objects.items()}}


def state_from_dict(d: Mapping[str, Any], joints: np.ndarray) -> CellState:
    return CellState(0.0, joints, np.array(d["ee"], float), float(d["gripper"]), float(d["gripper"]), False,
                     {k: np.array(v, float) for k, v in d["objects"].items()})


def _solved_dict(s: Solved) -> dict[str, Any]:
    out: dict[str, Any] = {"problem": s.problem.to_dict()}
    if s.plan is None:
        out["reason"] = s.reason
        return out
    p = s.plan
    out["plan"] = {"states": [state_dict(p.initial)] + [state_dict(step.state) for step in p.steps],
                   "actions": [action_dict(step) for step in p.steps],
                   "cost": p.cost, "expanded": p.expanded, "seconds": p.seconds}
    return out


def action_dict(step: Step) -> dict[str, Any]:
    """A plan's action as the dataset file has it: the skill, its start's confidence, its free
    values and their frames."""
    return {"skill": step.skill, "confidence": step.confidence,
            "free": {k: v.tolist() for k, v in step.free.items()},
            "frames": {k: v.tolist() for k, v in step.frames.items()}}


def plan_from_dict(d: Mapping[str, Any], joints: np.ndarray) -> Plan:
    """A plan as the dataset file has it (``states``, ``actions``; ``cost``, ``expanded`` and
    ``seconds`` 0 where absent), every state at arm ``joints`` (7,) rad."""
    states = [state_from_dict(s, joints) for s in d["states"]]
    steps = [Step(a["skill"], {k: np.array(v, float) for k, v in a["free"].items()},
                  {k: np.array(v, float) for k, v in a["frames"].items()}, a["confidence"], s)
             for a, s in zip(d["actions"], states[1:], strict=True)]
    return Plan(states[0], steps, d.get("cost", 0.0), d.get("expanded", 0), d.get("seconds", 0.0))


def load_dataset(path: str | Path, cell: Cell) -> Dataset:
    """Read a dataset written for ``cell``; refuses another format, version or cell, a file
    that breaks the schema or names skills, objects or free parameters the cell does not have,
    naming the field."""
    path = Path(path)
    data = read_checked(path, "plan-dataset", FORMAT, FORMAT_VERSION, "plan dataset")
    if data["cell"] != cell.name:
        raise SkillcellError(f"the dataset is for cell {data['cell']}, not {cell.name}", path=path,
                             field="/cell", value=data["cell"])
    joints = np.asarray(cell.robot.home, float)
    for i, s in enumerate(data["problems"]):
        _check_names(s, cell, path, f"/problems/{i}")
    solved = [_solved_from_dict(s, joints) for s in data["problems"]]
    return Dataset(data["cell"], data["seed"], solved, data["provenance"])


def _solved_from_dict(d: Mapping[str, Any], joints: np.ndarray) -> Solved:
    plan = plan_from_dict(d["plan"], joints) if "plan" in d else None
    return Solved(Problem.from_dict(d["problem"]), plan, d.get("reason"))


def _check_names(solved: Mapping[str, Any], cell: Cell, path: Path, field: str) -> None:
    """Refuse a problem (at ``field``) naming objects, skills or free parameters ``cell`` does
    not have, or a plan without one state more than it has actions."""
    objects = f"an object of cell {cell.name}"
    poses = [(f"{field}/problem/{part}", solved["problem"][part]) for part in ("initial", "goal")]
    plan = solved.get("plan")
    if plan is not None:
        if len(plan["states"]) != len(plan["actions"]) + 1:
            raise SkillcellError("a plan must have one state more than it has actions", path=path,
                                 field=f"{field}/plan/states")
        poses += [(f"{field}/plan/states/{j}/objects", s["objects"])
                  for j, s in enumerate(plan["states"])]
        for j, a in enumerate(plan["actions"]):
            g = f"{field}/plan/actions/{j}"
            expect_name(a["skill"], cell.skills, f"a skill of cell {cell.name}", path,
                        f"{g}/skill")
            free = {p.name: 3 if p.kind == "position" else 1 for p in cell.skill(a["skill"]).free}
            for part in ("free", "frames"):
                if set(a[part]) != set(free):
                    raise SkillcellError(f"expected the free parameters of {a['skill']}",
                                         path=path, field=f"{g}/{part}", value=sorted(a[part]))
            for name, value in a["free"].items():
                if len(value) != free[name]:
                    raise SkillcellError(f"expected {free[name]} numbers", path=path,
                                         field=f"{g}/free/{name}", value=value)
    for g, named in poses:
        for name in named:
            expect_name(name, cell.objects, objects, path, f"{g}/{name}")


# -- generating ---------------------------------------------------------------------------------
_WORKER: dict[str, Any] = {}


def _init_worker(cell_path: str, bundles: Mapping[str, SkillBundle], options: Mapping[str, Any]) -> None:
    from skillcell.plugins import load_planner
    cell = load_cell(cell_path)
    _WORKER.update(cell=cell, kinematics=ArmKinematics(cell.robot),
                   search=load_planner(cell, "search", bundles, **options))


def _solve(problem: Problem) -> Solved:
    start = initial_state(_WORKER["cell"], problem.initial, _WORKER["kinematics"])
    try:
        return Solved(problem, _WORKER["search"].solve(start, problem.goal, seed=problem.index))
    except NoPlan as e:
        return Solved(problem, None, e.message)


def generate(cell: Cell, bundles: Mapping[str, SkillBundle], problems: Sequence[Problem], *, seed: int,
             jobs: int = 2, progress: bool = True, executor: Executor | None = None,
             shards: Path | None = None, resume: bool = False,
             **options: Any) -> tuple[Dataset, float]:
    """Solve ``problems`` with the cell's search planner (``options`` for it, for example the
    :class:`~skillcell.planning.search.HybridSearch` budget) over ``executor`` (default ``jobs``
    local processes); the dataset and the wall time (s). With ``shards`` (a directory) each plan
    is written there as it arrives, and with ``resume`` the problems already there are not
    solved again (:class:`~skillcell.planning.shards.Shards`). A problem that killed its worker
    twice is in the dataset without a plan, the reason saying so."""
    t0 = time.perf_counter()
    provenance = {"skillcell_version": __version__, "search": {"plugin": cell.planner.search, **options},
                  "skills": {n: b.provenance.get("recordings", []) for n, b in bundles.items()}}
    listed = json.dumps([p.to_dict() for p in problems], allow_nan=False).encode()
    run = {"kind": "plans", "cell": cell.name, "seed": seed, "count": len(problems),
           "provenance": provenance, "problems_sha256": hashlib.sha256(listed).hexdigest()}
    store = Shards(shards, run, resume=resume) if shards is not None else None
    work = Work(_init_worker, (str(cell.path), dict(bundles), options), _solve)
    records = Records(_solved_dict, lambda p, reason: _solved_dict(Solved(p, None, reason)),
                      lambda r: "plan" in r)
    done = fan_out(executor or ProcessExecutor(jobs), work, records, list(enumerate(problems)),
                   store, desc="hybrid search", progress=progress)
    joints = np.asarray(cell.robot.home, float)
    solved = [_solved_from_dict(r, joints) for r in done]
    return Dataset(cell.name, seed, solved, provenance), time.perf_counter() - t0
