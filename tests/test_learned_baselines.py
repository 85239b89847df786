"""The paper's MLP and NPI baselines (issue 17) on Task-1's shipped skill bundles: trained on a
small seeded plan set they stop by the paper's rule and reproduce its decisions; training is
seeded; a saved policy decides as the trained one and a damaged file is refused by field; the
policy loop ends as it should on the emulated arm; a short bench runs both beside the GTN and
its report, table, summary and explanations carry them; without PyTorch asking for them says
which extra to install."""

from __future__ import annotations

import copy
import hashlib
import io
import json
import math
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from skillcell import cli
from skillcell.config import load_cell
from skillcell.errors import SkillcellError
from skillcell.execution.motion import MotionPath
from skillcell.planning import baselines, benchmark, summary
from skillcell.planning.dataset import generate
from skillcell.planning.explain import explain_policy
from skillcell.planning.gtn import END, START
from skillcell.planning.problems import draw_problem, generate_problems
from skillcell.plugins import PLANNERS, load, load_driver, load_skills
from skillcell.schema import validate

ROOT = Path(__file__).resolve().parents[1]
CELL = load_cell(ROOT / "cells" / "scrabble-task1.yaml")
KINDS = (baselines.MLP, baselines.NPI)


@pytest.fixture(scope="module")
def bundles():
    return load_skills(CELL)


@pytest.fixture(scope="module")
def plans(bundles):
    """The hybrid search's plans of 8 Task-1 training problems (seed 3)."""
    data, _ = generate(CELL, bundles, generate_problems(CELL, "training", 8, seed=3), seed=3,
                       jobs=1, progress=False)
    assert len(data.plans) == 8
    return data.plans


@pytest.fixture(scope="module")
def policy_module():
    return pytest.importorskip("skillcell.planning.policy")


@pytest.fixture(scope="module")
def trained(policy_module, plans, bundles):
    """kind -> the policy its planner plugin learned from ``plans`` (seed 0)."""
    return {k: load(PLANNERS, k)(CELL, bundles, seed=0).learn(plans, {"dataset": "test"})
            for k in KINDS}


def decisions(plans):
    """Each decision of each plan: the history up to it, the goal, the skill and free values."""
    for problem, plan in plans:
        history = [(START, plan.initial)]
        for step in plan.steps:
            yield list(history), problem.goal, step.skill, step.free
            history.append((step.skill, step.state))
        yield history, problem.goal, END, {}


@pytest.mark.parametrize("kind", KINDS)
def test_training_stops_when_the_loss_is_below_the_papers_bound(trained, policy_module, plans,
                                                                kind):
    p = policy_module
    t = trained[kind].training
    loss = t["history"]["loss"]
    assert t["stopped"] == "loss below 0.0001" and t["epochs"] < p.MAX_EPOCHS
    assert len(loss) == t["epochs"] and loss[-1] == t["loss"] < p.LOSS_GOAL
    assert min(loss[:-1]) >= p.LOSS_GOAL   # it stopped at the first epoch below
    assert t["samples"] == sum(len(plan.steps) + 1 for _, plan in plans)
    assert t["accuracy"] == 1.0
    # the loss reported is the trained network's on the training set
    policy = trained[kind]
    data = p.samples(policy.features, policy.scaling, kind, plans)
    torch = pytest.importorskip("torch")
    with torch.no_grad():
        out = policy.net(torch.as_tensor(data.inputs, dtype=torch.float32))
        again, _ = p._losses(out, torch.as_tensor(data.classes), torch.as_tensor(
            data.targets, dtype=torch.float32), torch.as_tensor(data.mask, dtype=torch.float32),
            len(policy.features.classes))
    assert float(again) == pytest.approx(t["loss"], rel=1e-5)


@pytest.mark.parametrize("kind", KINDS)
def test_training_stops_after_its_epochs_if_the_loss_stays_above(policy_module, plans, kind):
    policy = policy_module.learn_policy(CELL, kind, plans, seed=0, max_epochs=3)
    t = policy.training
    assert (t["epochs"], t["stopped"]) == (3, "3 epochs")
    assert len(t["history"]["loss"]) == 3 and t["loss"] > policy_module.LOSS_GOAL


@pytest.mark.parametrize("kind", KINDS)
def test_a_trained_policy_makes_its_plans_decisions(trained, plans, kind):
    """On the training plans' own histories: the skill taken, and free values within 1 cm and
    5 degrees of the plan's."""
    for history, goal, skill, free in decisions(plans):
        d = trained[kind].decide(history, goal)
        assert d.skill == skill and set(d.free) == set(free)
        assert d.scores[skill] == max(d.scores.values())
        for name, value in free.items():
            if len(value) == 3:
                assert np.linalg.norm(d.free[name][:2] - value[:2]) < 0.01, (skill, name)
            else:
                assert abs(math.remainder(d.free[name][0] - value[0], 2 * math.pi)) < \
                    math.radians(5), (skill, name)


@pytest.mark.parametrize("kind", KINDS)
def test_training_is_seeded(policy_module, plans, kind):
    learn = policy_module.learn_policy
    a, b, c = (learn(CELL, kind, plans, seed=s, max_epochs=5) for s in (0, 0, 1))
    assert a.training["history"] == b.training["history"]
    assert all((x == y).all() for x, y in zip(a.net.state_dict().values(),
                                              b.net.state_dict().values(), strict=True))
    assert a.training["history"] != c.training["history"]


@pytest.mark.parametrize("kind", KINDS)
def test_a_saved_policy_decides_as_the_trained_one(trained, plans, policy_module, tmp_path,
                                                   bundles, kind):
    path = trained[kind].save(tmp_path / f"{kind}.zip")
    loaded = load(PLANNERS, kind)(CELL, bundles).load(path)   # through the plugin
    assert loaded.training == trained[kind].training
    for history, goal, _, _ in decisions(plans):
        a, b = (p.decide(history, goal).to_dict() for p in (trained[kind], loaded))
        a.pop("t_ms"), b.pop("t_ms")
        assert a == b
    assert path.read_bytes() == trained[kind].save(tmp_path / "again.zip").read_bytes()


def _rewrite(path: Path, header=None, weights=None) -> None:
    """Rewrite the policy file ``path``: ``header(dict)`` edits its header, ``weights(bytes)``
    gives its new weights (the header's checksum left as it was)."""
    with zipfile.ZipFile(path) as z:
        h, w = json.loads(z.read("header.json")), z.read("weights.pt")
    if header is not None:
        header(h)
    if weights is not None:
        w = weights(w)
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("header.json", json.dumps(h))
        z.writestr("weights.pt", w)


def _torch_bytes(state) -> bytes:
    torch = pytest.importorskip("torch")
    buf = io.BytesIO()
    torch.save(state, buf)
    return buf.getvalue()


def _nan_weights(trained):
    state = {k: v.clone() for k, v in trained.net.state_dict().items()}
    first = next(iter(state))
    state[first].view(-1)[0] = float("nan")
    return _torch_bytes(state), f"/weights/tensors/{first}"


def _wrong_shapes(trained):
    state = {k: v.clone() for k, v in trained.net.state_dict().items()}
    first = next(iter(state))
    state[first] = state[first][:1]
    return _torch_bytes(state), f"/weights/tensors/{first}"


DAMAGE = {   # what is done to the file -> (header edit, weights edit, the field named, words)
    "version": (lambda h: h.update(format_version=2), None, "/format_version", "version 2"),
    "cell": (lambda h: h.update(cell="scrabble-task2"), None, "/cell", "for cell"),
    "classes": (lambda h: h["classes"].pop(0), None, "/classes", "skills and the end"),
    "objects": (lambda h: h.update(objects=["box"]), None, "/objects", "objects"),
    "slots": (lambda h: h["slots"][0].update(start=1), None, "/slots", "free parameters"),
    "hidden": (lambda h: h["network"].update(hidden=64), None, "/weights/tensors", "hidden"),
    "scaling": (lambda h: h["scaling"]["input_mean"].pop(), None, "/scaling/input_mean",
                "numbers"),
    "scale": (lambda h: h["scaling"]["target_scale"].__setitem__(0, 0.0), None, "/scaling",
              "positive"),
    "schema": (lambda h: h.pop("training"), None, "/", "training"),
    "altered": (None, lambda w: w[:-20] + bytes(20), "/weights/sha256", "checksum"),
}


@pytest.mark.parametrize("damage", sorted(DAMAGE))
def test_a_damaged_policy_file_is_refused_by_field(trained, policy_module, tmp_path, damage):
    header, weights, field, words = DAMAGE[damage]
    path = trained[baselines.NPI].save(tmp_path / "npi.zip")
    _rewrite(path, header, weights)
    with pytest.raises(SkillcellError, match=words) as e:
        policy_module.load_policy(path, CELL, baselines.NPI)
    assert e.value.path == str(path)
    assert e.value.field == field


@pytest.mark.parametrize("make", [_nan_weights, _wrong_shapes])
def test_weights_that_disagree_with_the_header_are_refused_by_tensor(trained, policy_module,
                                                                    tmp_path, make):
    blob, field = make(trained[baselines.MLP])
    path = trained[baselines.MLP].save(tmp_path / "mlp.zip")
    _rewrite(path, lambda h: h["weights"].update(sha256=hashlib.sha256(blob).hexdigest()),
             lambda w: blob)
    with pytest.raises(SkillcellError) as e:
        policy_module.load_policy(path, CELL, baselines.MLP)
    assert e.value.field == field and e.value.path == str(path)


def test_a_truncated_or_other_file_is_refused(trained, policy_module, tmp_path):
    path = trained[baselines.MLP].save(tmp_path / "mlp.zip")
    with pytest.raises(SkillcellError, match="kind") as e:   # an MLP is not an NPI
        policy_module.load_policy(path, CELL, baselines.NPI)
    assert e.value.field == "/kind"
    path.write_bytes(path.read_bytes()[:200])
    with pytest.raises(SkillcellError, match="not a policy file"):
        policy_module.load_policy(path, CELL, baselines.MLP)
    with pytest.raises(SkillcellError, match="no such policy file"):
        policy_module.load_policy(tmp_path / "none.zip", CELL, baselines.MLP)


class Scripted:
    """A policy that decides ``skills`` in turn, whatever it observes."""

    def __init__(self, *skills: str) -> None:
        self.skills = list(skills)

    def decide(self, history, goal):
        skill = self.skills[min(len(history), len(self.skills)) - 1]
        return baselines.PolicyDecision("scripted", history[-1][0], skill, {}, {skill: 1.0}, 1e-3)


@pytest.fixture(scope="module")
def motion():
    driver = load_driver(CELL)
    yield MotionPath(CELL.robot, driver)
    driver.close()


def test_the_policy_loop_ends_at_its_end_class_judged_by_the_goal_test(bundles, motion):
    problem = draw_problem(CELL, "validation", 0, 7, motion.driver)
    episode = baselines.solve_with_policy(CELL, Scripted(END), bundles, motion, problem)
    assert not episode.success and not episode.skills
    assert episode.reason.startswith("ended with the goal not met: letter is")
    assert episode.decisions[0]["goal_not_met"] in episode.reason
    assert episode.planning_s == pytest.approx(1e-3)
    assert "the goal is not met" in "\n".join(explain_policy(episode.decisions[0]))


def test_the_policy_loop_stops_a_skill_chosen_again_that_changed_nothing(bundles, motion):
    problem = draw_problem(CELL, "validation", 0, 7, motion.driver)
    policy = Scripted("Reset")   # the arm is home: Reset leaves the cell as it is
    episode = baselines.solve_with_policy(CELL, policy, bundles, motion, problem)
    assert episode.skills == ["Reset"] and not episode.success
    assert episode.reason == "Reset chosen again after it left the cell as it found it"
    first, again = episode.decisions
    assert first["no_change"] and again["chosen_again"] and again["node"] == "Reset"


def test_the_policy_loop_stops_after_its_steps(bundles, motion):
    problem = draw_problem(CELL, "validation", 0, 7, motion.driver)
    episode = baselines.solve_with_policy(CELL, Scripted("Reset"), bundles, motion, problem,
                                          max_steps=1)
    assert episode.reason == "no end after 1 skills" and episode.skills == ["Reset"]


def _report() -> dict:
    """A task report with MLP and NPI sections, of the shapes ``benchmark.run`` writes."""
    stats = {"median": 0.02, "p99": 0.03, "max": 0.03}

    def policy(success: float) -> dict:
        return {"planner": "a network", "model": "mlp.zip", "t_L_s": 6.5, "validation": 2,
                "training": {"plans": 5, "samples": 35, "epochs": 500, "max_epochs": 500,
                             "loss_goal": 1e-4, "stopped": "500 epochs", "loss": 1.3e-4,
                             "accuracy": 1.0, "frame_mse": 1e-5, "history": {}},
                "success_rate": success, "t_E_ms": {"median": 0.1, "p99": 0.2, "max": 0.2},
                "decision_ratio_to_gtn": 0.1,
                "t_V_s": {"planning": stats, "with_execution": {**stats, "median": 12.0}},
                "episodes": "mlp-episodes.json",
                "failures": [] if success == 1 else [
                    {"problem": 1, "reason": "ended with the goal not met: letter is 2 cm",
                     "skills": ["Pi_St"]}]}
    return {"cell": CELL.name, "seed": 1, "train": 5, "validation": 2,
            "t_D_s": {"total": 1.0, "per_problem": stats, "unsolved": [], "time_limit": 5.0},
            "gtn": {"nodes": 5, "edges": 6, "tpgmms": 7, "plans": [["Pi_St", "Reset"]]},
            "t_L_s": 0.1, "t_E_ms": {"median": 1.0, "p99": 2.0, "max": 2.0},
            "t_V_s": {"planning": stats, "with_execution": stats},
            "success_rate": 1.0, "failures": [],
            "baselines": {baselines.MLP: policy(0.5), baselines.NPI: policy(1.0)}}


def test_the_report_table_and_summary_carry_the_policies_beside_the_gtn(tmp_path):
    report = _report()
    validate(report, "bench-report")
    text = benchmark.table(report)
    assert "6.5 s (500 epochs)" in text and "GTN 2.8 s; MLP 53 s, NPI 182 s" in text
    assert "0.1 ms (pass)" in text and "MLP, NPI about 0.1 s" in text
    assert "MLP failed: validation problem 1: ended with the goal not met" in text
    assert "NPI failed" not in text
    entry = {"task": "task1", "cell": CELL.name, "status": "ok", "report": report,
             "seconds": 1.0, "paper": summary.paper_figures(CELL.name)}
    summary.save(summary.combine([entry], {"baselines": list(KINDS)}), tmp_path)
    table = summary.markdown_table(summary.load([tmp_path / "report.json"]))
    assert ("| success | 100 % of 2 | 50 % of 2 | 100 % of 2 | GTN 100 %; MLP, NPI about 30 % |"
            in table)
    assert "| failed: ended off the goal | – | 1 | – |  |" in table
    assert "- task1 (scrabble-task1): MLP: validation problem 1: ended with" in table
    bad = copy.deepcopy(report)
    del bad["baselines"][baselines.NPI]["training"]["stopped"]
    with pytest.raises(SkillcellError, match="stopped"):
        validate(bad, "bench-report")


def test_without_torch_asking_for_mlp_or_npi_names_the_extra(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "torch", None)   # import torch now fails
    for name in ("skillcell.planning.policy", "skillcell_plugins.planners.policies"):
        monkeypatch.delitem(sys.modules, name, raising=False)
    assert cli.main(["bench", "task1", "--planners", "gtn,hb-lfd,npi", "--out",
                     str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "npi: the MLP and NPI baselines need PyTorch" in err
    assert "pip install 'skillcell[baselines]'" in err and not (tmp_path / "plans.json").exists()
    baselines.require([baselines.HB_LFD])   # needs no torch
    with pytest.raises(SkillcellError, match=r"skillcell\[baselines\]"):
        load(PLANNERS, baselines.MLP)
