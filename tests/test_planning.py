"""Planning on Task-1's shipped skill bundles: the hybrid search, the plan dataset, the GTN
(learning, choice, files) and explanations. Small seeded problem sets; the full sizes are
`skillcell bench task1`."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from scipy.special import chdtrc

from skillcell.config import load_cell
from skillcell.errors import SkillcellError
from skillcell.models.frames import Frame, Layout, canonical_quaternion
from skillcell.placement import crowding, stance_of
from skillcell.planning.dataset import generate, load_dataset
from skillcell.planning.explain import explain_decision, explain_episodes
from skillcell.planning.gtn import (
    EE,
    END,
    START,
    distinct_plans,
    free_value,
    learn_gtn,
    load_gtn,
)
from skillcell.planning.problems import generate_problems, goal_reached
from skillcell.planning.search import HybridSearch, NoPlan, initial_state
from skillcell.plugins import load_driver, load_skills
from skillcell.skills.bundle import SkillBundle
from skillcell.skills.symmetry import variants

ROOT = Path(__file__).resolve().parents[1]
CELL = load_cell(ROOT / "cells" / "scrabble-task1.yaml")


@pytest.fixture(scope="module")
def bundles() -> dict[str, SkillBundle]:
    return load_skills(CELL)


@pytest.fixture(scope="module")
def dataset(bundles):
    problems = generate_problems(CELL, "training", 12, seed=3)
    data, _ = generate(CELL, bundles, problems, seed=3, jobs=2, progress=False, time_limit=20.0)
    return data


def test_search_reaches_the_goal_in_prediction_with_a_stance_change(bundles, dataset):
    search = HybridSearch(CELL, bundles)
    lengths = set()
    for problem, plan in dataset.plans:
        last = plan.steps[-1].state
        assert not goal_reached(CELL, last, problem.goal, search.home_ee), problem.index
        assert all(step.confidence >= search.precondition for step in plan.steps)
        lengths.add(len(plan.steps))
    assert len(dataset.plans) == len(dataset.solved), [s.reason for s in dataset.solved if s.plan is None]
    # the same stance needs a pick, a turn, a put-down and a reset; a stance change re-orients
    assert min(lengths) <= 4 and max(lengths) >= 9, lengths
    assert any("Re_St2Fl" in p.skills or "Re_Fl2St" in p.skills for _, p in dataset.plans)


def test_search_stops_at_its_time_limit(bundles, dataset):
    problem, plan = max(dataset.plans, key=lambda pp: len(pp[1].steps))
    search = HybridSearch(CELL, bundles, time_limit=1e-4)
    with pytest.raises(NoPlan, match="time limit"):
        search.solve(initial_state(CELL, problem.initial, search.kinematics), problem.goal)


def test_an_expansion_budget_is_exact_and_the_plan_repeats(bundles, dataset):
    problem, plan = max(dataset.plans, key=lambda pp: pp[1].expanded)
    search = HybridSearch(CELL, bundles, expansions=plan.expanded)
    start = initial_state(CELL, problem.initial, search.kinematics)
    again = search.solve(start, problem.goal, seed=problem.index)
    assert again.skills == plan.skills and again.expanded == plan.expanded
    with pytest.raises(NoPlan, match=f"budget of {plan.expanded - 1} expanded states"):
        search.solve(start, problem.goal, seed=problem.index, expansions=plan.expanded - 1)
    with pytest.raises(SkillcellError, match="needs a budget"):
        HybridSearch(CELL, bundles, expansions=None, time_limit=None)


def test_the_cli_default_budget_is_the_search_default():
    from skillcell.cli import build_parser
    from skillcell.planning.search import EXPANSIONS
    args = build_parser().parse_args(["bench", "task1"])
    assert args.expansions == EXPANSIONS and args.time_limit is None


def test_dataset_round_trip_and_refusals(dataset, tmp_path):
    path = dataset.save(tmp_path / "plans.json")
    again = load_dataset(path, CELL)
    assert [p.skills for _, p in again.plans] == [p.skills for _, p in dataset.plans]
    a, b = again.plans[0][1].steps[-1], dataset.plans[0][1].steps[-1]
    assert np.allclose(a.state.objects["letter"], b.state.objects["letter"])
    raw = json.loads(path.read_text())
    cases = {
        "bad JSON": (lambda p: p.write_text(path.read_text()[:-50]), "not valid JSON"),
        "version": (lambda p: p.write_text(json.dumps({**raw, "format_version": 9})), "/format_version"),
        "field": (lambda p: p.write_text(json.dumps(
            _set(raw, ["problems", 0, "plan", "actions", 0, "confidence"], 7))),
                  "/problems/0/plan/actions/0/confidence"),
        "cell": (lambda p: p.write_text(json.dumps({**raw, "cell": "elsewhere"})), "not scrabble-task1"),
    }
    for name, (damage, expected) in cases.items():
        bad = tmp_path / f"{name}.json"
        damage(bad)
        with pytest.raises(SkillcellError) as e:
            load_dataset(bad, CELL)
        assert expected in str(e.value) and str(bad) in str(e.value), (name, str(e.value))


def test_gtn_holds_the_distinct_plans_and_replays_them(dataset):
    gtn = learn_gtn(CELL, dataset.plans)
    assert gtn.plans == distinct_plans(dataset.plans)
    assert START in gtn.nodes and END in gtn.nodes
    for edge in gtn.edges:   # eq. (5): one component per distinct plan holding the edge
        holding = [p for p in gtn.plans if any((a, b) == (edge.source, edge.target)
                                               for a, b in zip((START, *p), (*p, END), strict=True))]
        assert list(edge.modes) == holding
        for t in edge.params.values():
            assert t.model.n_components == len(holding) and t.modes == tuple(range(len(holding)))
        for t in edge.entities.values():   # a mode may take a few components to follow a curved relation
            assert set(t.modes) == set(range(len(holding))) and t.model.n_components >= len(holding)
    for problem, plan in dataset.plans:   # on the states the plans predict, the GTN makes their choices
        node, states = START, [plan.initial] + [s.state for s in plan.steps]
        for state, want in zip(states, [*plan.skills, END], strict=True):
            decision = gtn.decide(node, state, problem.goal)
            assert decision.skill == want and decision.recovery is None, (problem.index, node,
                                                                          decision.to_dict())
            node = want


def test_gtn_options_are_the_tpgmms_own_figures(dataset):
    """The compiled query (planning/scoring.py) gives, for every edge and mode, what the edge's
    TP-GMMs give one at a time: the free parameter's frame is its component's product mean in
    the state's and goal's frames (eq. 6); an entity's confidence is the chi-square tail of its
    worst frame's Mahalanobis distance (eq. 9); the density is the harmonic mean over entities of
    the mode's weighted density per dimension (eq. 7)."""
    gtn = learn_gtn(CELL, dataset.plans)
    edge_of = {(e.source, e.target): e for e in gtn.edges}
    checked = 0
    for problem, plan in dataset.plans[:4]:
        nodes = [START, *plan.skills]
        states = [plan.initial] + [s.state for s in plan.steps]
        for node, state in zip(nodes, states, strict=True):
            refs = {("robot", ""): np.asarray(CELL.robot.base, float),
                    **{("now", o): p for o, p in state.objects.items()},
                    **{("goal", o): np.asarray(p, float) for o, p in problem.goal.items()}}
            for option in gtn.options(node, state, problem.goal):
                edge, m = edge_of[(option.source, option.skill)], option.mode
                for name, t in edge.params.items():
                    frames = [Frame.from_pose(refs[r], t.model.layout) for r in t.frames]
                    mean = t.model.in_frames(frames).means[m]
                    mean[3:7] /= np.linalg.norm(mean[3:7])                       # a frame: a unit quaternion
                    np.testing.assert_allclose(option.frames[name], mean, atol=1e-9)
                    refs[("free", name)] = option.frames[name]
                densities = []
                for entity, t in edge.entities.items():
                    layout = t.model.layout
                    x = np.r_[state.ee, state.gripper] if entity == EE else state.objects[entity]
                    xs = variants(x, CELL.robot.ee_symmetry if entity == EE
                                  else CELL.objects[entity].symmetry)
                    frames = [Frame.from_pose(refs[r], layout) for r in t.frames]
                    mine = [c for c, mode in enumerate(t.modes) if mode == m]
                    worst = min(max(_mahalanobis(f.to_local(v), t.model, c, p) for p, f in enumerate(frames))
                                for c in mine for v in xs)
                    confidence = chdtrc(layout.dim, worst)
                    assert option.entities[entity] == pytest.approx(confidence, rel=1e-6, abs=1e-300)
                    gmm = t.model.in_frames(frames)
                    log_pdf = (gmm.component_log_pdf(xs).max(axis=0) + np.log(gmm.weights))[mine].max()
                    densities.append(np.exp(log_pdf / layout.dim))
                harmonic = len(densities) / sum(1 / d for d in densities)
                assert option.density == pytest.approx(harmonic, rel=1e-6)
                checked += 1
    assert checked > 20


def _mahalanobis(local: np.ndarray, model, c: int, p: int) -> float:
    """Squared distance to component ``c`` in frame ``p``, the local quaternion taken on the mean's
    side (q and -q: one rotation)."""
    local, mean, cov = local.copy(), model.means[c, p], model.covariances[c, p]
    for qs in model.layout.quaternion_slices:
        if local[qs] @ mean[qs] < 0:
            local[qs] *= -1
    d = local - mean
    return float(d @ np.linalg.solve(cov, d))


def test_a_gtn_decision_is_a_plain_reference_decisions(dataset, task1_gtn_file):
    """On the shipped Task-1 GTN, at the states of plans it has not seen (at the node each was
    reached by, a letter tipped off the platform for recovery, the first choice excluded), the
    decision is what scoring each edge and mode one TP-GMM at a time gives: the chosen skill,
    mode, score, density and free values, and the alternatives (the best of each edge)."""
    gtn = load_gtn(task1_gtn_file, CELL)
    cases = []
    for problem, plan in dataset.plans[:6]:
        states = [plan.initial] + [s.state for s in plan.steps]
        cases += [(n, s, problem.goal, ()) for n, s in zip([START, *plan.skills], states, strict=True)]
    problem, plan = dataset.plans[0]
    tipped = {**plan.steps[0].state.objects, "letter": np.r_[0.3, 0.6, 0.3, 0.3826834, 0, 0, 0.9238795]}
    cases.append((plan.skills[0], replace(plan.steps[0].state, objects=tipped), problem.goal, ()))
    first = gtn.decide(START, plan.initial, problem.goal).chosen
    cases.append((START, plan.initial, problem.goal, ((first.source, first.skill, first.mode),)))
    recovered = 0
    for node, state, goal, exclude in cases:
        decision = gtn.decide(node, state, goal, exclude=exclude)
        chosen, options = _reference_decision(gtn, node, state, goal, exclude)
        recovered += decision.recovery is not None
        assert (decision.chosen is None) == (chosen is None), node
        if chosen is not None:
            got = decision.chosen
            assert (got.source, got.skill, got.mode) == chosen[:3], node
            assert got.score == pytest.approx(chosen[3], rel=1e-9)
            assert got.density == pytest.approx(chosen[4], rel=1e-9)
            for name, frame in chosen[5].items():
                want = free_value(CELL, got.skill, name, frame, state)
                np.testing.assert_allclose(got.free[name], want, atol=1e-9)
                pulls = {(f, block): w for f, ws in got.pulls[name].items()
                         for block, w in ws.items()}
                want = _reference_pulls(gtn, got, name, state, goal)
                assert pulls == pytest.approx(want, abs=1e-3)
        best_per_edge = {}
        for o in sorted(options, key=lambda o: -o[3]):
            best_per_edge.setdefault(o[:2], o)
        alternatives = [(a.source, a.skill, a.mode) for a in decision.alternatives]
        assert alternatives == [o[:3] for o in best_per_edge.values()], node
        np.testing.assert_allclose([a.score for a in decision.alternatives],
                                   [o[3] for o in best_per_edge.values()], rtol=1e-9, atol=1e-300)
    assert len(cases) > 20 and recovered >= 1


def _reference_decision(gtn, node, state, goal, exclude):
    """Alg. 2 one option at a time: the chosen (source, skill, mode, score, density, frames) or
    None, and every option scored where the choice was made."""
    def choose(options):
        passing = [o for o in options if o[3] >= gtn.threshold and o[:3] not in exclude]
        return max(passing, key=lambda o: o[4], default=None)
    options = [o for e in gtn.edges if e.source == node for o in _reference_options(gtn, e, state, goal)]
    chosen = choose(options)
    if chosen is None:
        options = [o for e in gtn.edges for o in _reference_options(gtn, e, state, goal)]
        chosen = choose(options)
    return chosen, options


def _reference_options(gtn, edge, state, goal):
    """Every mode of ``edge`` scored from its TP-GMMs' own figures (see the test above)."""
    refs = {("robot", ""): np.asarray(CELL.robot.base, float),
            **{("now", o): p for o, p in state.objects.items()},
            **{("goal", o): np.asarray(p, float) for o, p in goal.items()}}
    models = [*edge.params.values(), *edge.entities.values(), *edge.gates.values()]
    if any(r not in refs for t in models for r in t.frames if r[0] != "free"):
        return []
    judged = [*edge.entities.items(), *((f"{g} (in place)", t) for g, t in edge.gates.items())]
    out = []
    for m in range(len(edge.modes)):
        frames = {}
        for name, t in edge.params.items():
            mean = t.model.in_frames([Frame.from_pose(refs[r], t.model.layout) for r in t.frames]).means[m]
            frames[name] = np.r_[mean[:3], canonical_quaternion(mean[3:7] / np.linalg.norm(mean[3:7]))]
        mine_refs = {**refs, **{("free", n): f for n, f in frames.items()}}
        confidences, densities = [], []
        for entity, t in judged:
            name = entity.removesuffix(" (in place)")
            x = np.r_[state.ee, state.gripper] if name == EE else state.objects[name]
            xs = variants(x, CELL.robot.ee_symmetry if name == EE else CELL.objects[name].symmetry)
            fs = [Frame.from_pose(mine_refs[r], t.model.layout) for r in t.frames]
            mine = [c for c, mode in enumerate(t.modes) if mode == m]
            worst = min(max(_mahalanobis(f.to_local(v), t.model, c, p) for p, f in enumerate(fs))
                        for c in mine for v in xs)
            confidences.append(chdtrc(t.model.dim, worst))
            if entity in edge.entities:
                gmm = t.model.in_frames(fs)
                log_pdf = (gmm.component_log_pdf(xs).max(axis=0) + np.log(gmm.weights))[mine].max()
                densities.append(np.exp(log_pdf / t.model.dim))
        out.append((edge.source, edge.target, m, _harmonic(confidences), _harmonic(densities), frames))
    return out


def _reference_pulls(gtn, option, name, state, goal) -> dict[tuple[str, str], float]:
    """Each frame's share of the trace of the free parameter's precision in the world, over the
    position and over the orientation."""
    edge = next(e for e in gtn.edges if (e.source, e.target) == (option.source, option.skill))
    t = edge.params[name]
    poses = {("robot", ""): CELL.robot.base, **{("now", o): p for o, p in state.objects.items()},
             **{("goal", o): p for o, p in goal.items()}}
    shares = []
    for ref, local in zip(t.frames, t.model.local_precisions[option.mode], strict=True):
        A = Frame.from_pose(np.asarray(poses[ref], float), t.model.layout).A
        world = A @ local @ A.T
        shares.append([np.trace(world[:3, :3]), np.trace(world[3:7, 3:7])])
    shares = np.array(shares) / np.sum(shares, axis=0)
    return {(":".join(x for x in r if x), block): w for r, ws in zip(t.frames, shares, strict=True)
            for block, w in zip(("position", "orientation"), ws, strict=True)}


def _harmonic(values) -> float:
    """The harmonic mean, 0 if a value is under 1e-300 (as the compiled query takes it)."""
    values = np.asarray(values, float)
    if values.min() < 1e-300:
        return 0.0
    return float(len(values) / np.sum(1.0 / values))


def test_gtn_detects_a_state_it_has_not_learned_and_reports_it_unrecoverable(dataset):
    gtn = learn_gtn(CELL, dataset.plans)
    problem, plan = dataset.plans[0]
    state = plan.steps[0].state                 # just after the pick: held up high
    tilted = dict(state.objects)
    tilted["letter"] = np.r_[0.3, 0.6, 0.3, 0.3826834, 0, 0, 0.9238795]   # off the platform, tipped 45 deg
    decision = gtn.decide(plan.skills[0], replace(state, objects=tilted), problem.goal)
    assert decision.skill is None and decision.recovery and not decision.recovery["recovered"]
    assert decision.recovery["edges_scored"] == len(gtn.edges)


def test_gtn_passes_over_options_found_unreachable(dataset):
    """An option the arm could not reach at this state (nothing moved) is not chosen again: the
    next passing one is, and with none left the record says every passing one was unreachable."""
    gtn = learn_gtn(CELL, dataset.plans)
    problem, plan = dataset.plans[0]
    first = gtn.decide(START, plan.initial, problem.goal)
    excluded = [(first.chosen.source, first.chosen.skill, first.chosen.mode)]
    while True:
        decision = gtn.decide(START, plan.initial, problem.goal, exclude=excluded)
        source, skill, mode = excluded[-1]
        assert decision.to_dict()["excluded"][-1] == {"from": source, "skill": skill, "mode": mode}
        if decision.chosen is None:
            break
        assert (decision.chosen.source, decision.chosen.skill, decision.chosen.mode) not in excluded
        assert decision.chosen.score >= gtn.threshold
        excluded.append((decision.chosen.source, decision.chosen.skill, decision.chosen.mode))
    passing = [o for o in gtn.options(START, plan.initial, problem.goal) if o.score >= gtn.threshold]
    assert len(passing) >= 1 and all((o.source, o.skill, o.mode) in excluded for o in passing)
    assert "was tried here" in decision.recovery["reason"]


def test_gtn_file_round_trip_and_refusals(dataset, tmp_path):
    gtn = learn_gtn(CELL, dataset.plans)
    path = gtn.save(tmp_path / "gtn.json")
    again = load_gtn(path, CELL)
    problem, plan = dataset.plans[0]
    assert again.decide(START, plan.initial, problem.goal).to_dict()["chosen"]["score"] == pytest.approx(
        gtn.decide(START, plan.initial, problem.goal).to_dict()["chosen"]["score"])
    raw = json.loads(path.read_text())
    edge = next(i for i, e in enumerate(raw["edges"]) if e["params"])
    name = next(iter(raw["edges"][edge]["params"]))
    means = raw["edges"][edge]["params"][name]["means"]
    truncated = _set(raw, ["edges", edge, "params", name, "means"], means[:1] if len(means) > 1 else [])
    cases = {
        "bad JSON": (path.read_text()[:100], "not valid JSON"),
        "format": (json.dumps({**raw, "format": "skillcell-plan-dataset"}), "/format"),
        "schema": (json.dumps(_set(raw, ["edges", 0, "from"], "")), "/edges/0/from"),
        "arrays": (json.dumps(truncated), f"/edges/{edge}/params/{name}"),
        "skill": (json.dumps(_set(raw, ["edges", 1, "to"], "Fly")), "/edges/1"),
    }
    for case, (text, expected) in cases.items():
        bad = tmp_path / f"{case}.json"
        bad.write_text(text)
        with pytest.raises(SkillcellError) as e:
            load_gtn(bad, CELL)
        assert expected in str(e.value) and str(bad) in str(e.value), (case, str(e.value))


def _refused(load, path: Path, text: str) -> SkillcellError:
    path.write_text(text)
    with pytest.raises(SkillcellError) as e:
        load(path, CELL)
    assert str(path) in str(e.value) and "\n" not in str(e.value), str(e.value)
    return e.value


def test_gtn_files_naming_what_the_cell_lacks_or_holding_nan_are_refused(dataset, tmp_path):
    """Each used to load: a NaN threshold, and names the cell does not have (an entity named an
    unknown object was a KeyError at the first decision)."""
    raw = learn_gtn(CELL, dataset.plans).to_dict()
    i = next(i for i, e in enumerate(raw["edges"]) if e["params"] and "letter" in e["entities"])
    edge = raw["edges"][i]
    param = next(iter(edge["params"]))
    ghost = {**edge["entities"], "ghost": edge["entities"]["letter"]}
    ghost_frame = json.loads(json.dumps(edge["params"]))
    ghost_frame[param]["frames"][1] = ["now", "ghost"]
    cases = [
        (json.dumps(raw).replace('"threshold": 0.0001', '"threshold": NaN'), "/threshold", "NaN"),
        (json.dumps(_set(raw, ["edges", i, "entities"], ghost)), f"/edges/{i}/entities/ghost",
         "ghost"),
        (json.dumps(_set(raw, ["edges", i, "params"], ghost_frame)),
         f"/edges/{i}/params/{param}/frames/1/1", "ghost"),
        (json.dumps(_set(raw, ["edges", i, "params"], {})), f"/edges/{i}/params", [param]),
        (json.dumps(_set(raw, ["plans", 0, 0], "Fly")), "/plans/0/0", "Fly"),
        (json.dumps(_set(raw, ["edges", i, "modes", 0, 0], "Fly")), f"/edges/{i}/modes/0/0", "Fly"),
        (json.dumps(_set(raw, ["edges", i, "counts"], [1] * 9)), f"/edges/{i}/counts", [1] * 9),
        (json.dumps(raw).replace('"cell": ', '"cell": "x", "cell": ', 1), "/", "cell"),
        (json.dumps(raw).replace('"provenance": {', '"provenance": {"x": ' + "[" * 3000
                                 + "]" * 3000 + ", ", 1), None, None),   # a RecursionError

        # found by tests/test_fuzz_files.py: a TypeError, a KeyError and a TypeError
        (json.dumps(_set(raw, ["edges", i, "params", param, "means"], [{}])),
         f"/edges/{i}/params/{param}", None),
        (json.dumps(_set(raw, ["edges", i, "params", param, "frames", 0], ["Ghost", ""])),
         f"/edges/{i}/params/{param}/frames/0/0", "Ghost"),
        (json.dumps(_set(raw, ["edges", i, "params", param, "frames", 0], ["now", []])),
         f"/edges/{i}/params/{param}/frames/0/1", []),
    ]
    for k, (text, field, value) in enumerate(cases):
        error = _refused(load_gtn, tmp_path / f"gtn{k}.json", text)
        assert (error.field, error.value) == (field, value), (k, str(error))


def test_plan_datasets_naming_what_the_cell_lacks_or_holding_nan_are_refused(dataset, tmp_path):
    raw = dataset.to_dict()
    j = next(j for j, a in enumerate(raw["problems"][0]["plan"]["actions"]) if a["free"])
    name = next(iter(raw["problems"][0]["plan"]["actions"][j]["free"]))
    action = ["problems", 0, "plan", "actions", j]
    cases = [
        (_set(raw, ["problems", 0, "plan", "actions", 0, "skill"], "Fly"),
         "/problems/0/plan/actions/0/skill", "Fly"),
        (_set(raw, [*action, "free"], {}), f"/problems/0/plan/actions/{j}/free", []),
        (_set(raw, [*action, "free", name], [0.0, 0.0]), f"/problems/0/plan/actions/{j}/free/{name}",
         [0.0, 0.0]),
        (_set(raw, ["problems", 0, "problem", "goal", "ghost"], [0, 0, 0, 0, 0, 0, 1]),
         "/problems/0/problem/goal/ghost", "ghost"),
        (_set(raw, ["problems", 0, "plan", "states", 1, "objects", "ghost"], [0, 0, 0, 0, 0, 0, 1]),
         "/problems/0/plan/states/1/objects/ghost", "ghost"),
    ]
    texts = [(json.dumps(r), f, v) for r, f, v in cases] + [
        (json.dumps(_set(raw, ["problems", 0, "plan", "cost"], float("nan"))),
         "/problems/0/plan/cost", "NaN"),
        (json.dumps(raw).replace('"seed": ', '"seed": 1, "seed": ', 1), "/", "seed"),
    ]
    for k, (text, field, value) in enumerate(texts):
        error = _refused(load_dataset, tmp_path / f"plans{k}.json", text)
        assert (error.field, error.value) == (field, value), (k, str(error))


def test_explain_prints_choices_alternatives_and_frame_pulls(dataset, tmp_path):
    gtn = learn_gtn(CELL, dataset.plans)
    problem, plan = max(dataset.plans, key=lambda pp: len(pp[1].steps))
    node, decisions = START, []
    for state, want in zip([plan.initial] + [s.state for s in plan.steps], [*plan.skills, END], strict=True):
        decisions.append(gtn.decide(node, state, problem.goal).to_dict())
        node = want
    episode = {"problem": problem.to_dict(), "success": True, "reason": None, "skills": list(plan.skills),
               "planning_s": 0.01, "total_s": 1.0, "decisions": decisions}
    path = tmp_path / "episodes.json"
    path.write_text(json.dumps([episode]))
    text = explain_episodes(path)
    assert f"problem {problem.index}: solved" in text
    assert "Ro_" in text and "pulled by" in text and "decided by letter" in text and "alternatives" in text
    with pytest.raises(SkillcellError, match="no validation problem 999"):
        explain_episodes(path, problem=999)


def _set(raw, keys, value):
    out = json.loads(json.dumps(raw))
    node = out
    for k in keys[:-1]:
        node = node[k]
    node[keys[-1]] = value
    return out


def test_a_free_parameter_of_few_plans_is_decided_by_the_frame_that_holds_it():
    """Two plans put a parameter 10 cm apart along x in one frame (the robot's, say) and at one
    place, 3 cm along y, in another (the goal's). Their scatter says nothing of the first frame
    across x, so with the prior alone both frames had 2 cm there and the product took the middle
    (1.5 cm). Shrunk, the first frame's variance across is 6/7 of its mean spread (OAS for two
    samples), as a third sample might have had, and the product lies 82 % of the way to the
    second frame's place."""
    from skillcell.models.gaussians import product
    from skillcell.models.tpgmm import fit_tpgmm
    from skillcell.planning.gtn import _layout, _prior, _shrunk

    layout = _layout(7)
    at = np.array([[0.00, 0.0, 0.0], [0.10, 0.0, 0.0]]), np.array([[0.0, 0.03, 0.0], [0.0, 0.03, 0.0]])
    Z = np.stack([np.c_[p, np.tile([0, 0, 0, 1.0], (2, 1))] for p in at], axis=1)   # (2 plans, 2 frames, 7)
    reg = _prior(layout)
    fit = fit_tpgmm(Z, 1, layout, init="kmeans", reg_covar=reg).model

    def across(covariances):   # the product's y, and each frame's variance along y
        mean, _ = product(fit.means[0][:, :3], np.linalg.inv(covariances[:, :3, :3]))
        return mean[1], covariances[:, 1, 1]

    y, var = across(fit.covariances[0])
    assert y == pytest.approx(0.015, abs=1e-3) and var[0] == pytest.approx(var[1])
    shrunk = _shrunk(fit.covariances[0], 2, reg, layout)
    y, var = across(shrunk)
    prior = reg[1]
    assert var[0] == pytest.approx((2 * 6 / 7 * 0.05**2 / 3 + prior) / 3, rel=1e-9)   # (n S + reg) / (n + 1)
    assert var[1] == pytest.approx(prior / 3, rel=1e-9)
    assert y == pytest.approx(0.03 * var[0] / (var[0] + var[1]), rel=1e-6) and y > 0.024
    np.testing.assert_allclose(shrunk[1], fit.covariances[0][1])   # nothing spread in the second


def test_search_candidates_follow_what_a_precondition_pins_in_another_objects_frame():
    """Task-2's Pi_Si wants the letter standing on the box's edge, turned to the box: held over the
    platform, the letter is offered a yaw and a put-down there, wherever the box stands."""
    cell = load_cell(ROOT / "cells" / "scrabble-task2.yaml")
    task2 = load_skills(cell)
    search = HybridSearch(cell, task2)
    problem = next(p for p in generate_problems(cell, "training", 10, seed=0)
                   if stance_of(cell.objects["letter"], p.initial["letter"]).name == "standing")
    rng = np.random.default_rng(0)
    for box_yaw in (0.0, 0.15):
        state = initial_state(cell, problem.initial, search.kinematics)
        box = state.objects["box"].copy()
        box[:2] += [0.03, -0.01]
        box[3:] = [0, 0, np.sin(box_yaw / 2), np.cos(box_yaw / 2)]
        state = next(s.state for s in search.successors(state, problem.goal, rng) if s.skill == "Pi_St")
        state.objects["box"] = box
        yaws = [float(c["yaw"][0]) for c in search.candidates(cell.skill("Ro_St"), state,
                                                              problem.goal, rng)]
        assert any(abs(y - (box_yaw - np.pi / 2)) < 0.1 for y in yaws), (box_yaw, yaws)
        edge = Frame.from_pose(box, Layout.pose_and(0))
        targets = [c["target"] for c in search.candidates(cell.skill("Tr_St"), state, problem.goal,
                                                          rng)]
        local = [np.linalg.solve(edge.A[:3, :3], t - edge.b[:3]) for t in targets]
        assert any(abs(p[0]) < 0.01 and abs(p[1] + 0.025) < 0.01 for p in local), local


TASK3 = load_cell(ROOT / "cells" / "scrabble-task3.yaml")


def _stacked_goal() -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Task-3 problem 0's start, and a goal with J on C on L lying where L is to go."""
    from skillcell.placement import rest_pose, surface_height
    problem = generate_problems(TASK3, "training", 1, seed=0)[0]
    goal = dict(problem.goal)
    x, y = goal["letter_L"][:2]
    z = surface_height(TASK3, TASK3.regions["platform"], goal)
    for name in ("letter_L", "letter_C", "letter_J"):
        goal[name] = rest_pose(TASK3.objects[name], np.array([x, y, z]), "lying", 0.3)
        z = float(goal[name][2] + TASK3.objects[name].extent_z(goal[name][3:])[1])
    return problem.initial, goal


def test_a_stack_is_searched_from_the_bottom_after_what_is_already_in_place():
    from skillcell.planning.search import goal_stages
    initial, goal = _stacked_goal()
    kinematics = HybridSearch(CELL, load_skills(CELL)).kinematics
    state = initial_state(TASK3, initial, kinematics)
    stages = goal_stages(TASK3, state, {k: goal[k] for k in ("letter_J", "letter_C", "letter_L", "box")})
    assert [list(s) for s in stages] == [["box"], ["box", "letter_L"], ["box", "letter_L", "letter_C"],
                                         ["box", "letter_L", "letter_C", "letter_J"]]
    assert goal_stages(TASK3, state, {"box": goal["box"]}) == [{"box": goal["box"]}]
def test_an_object_with_another_on_it_is_not_moved_and_nothing_is_put_down_into_another():
    """With C lying on L, no skill that moves L is expanded (it would carry C off or tip it, which
    no effect model predicts); a letter held over the platform is offered no put-down into C."""
    task3 = load_skills(TASK3)
    search = HybridSearch(TASK3, task3)
    initial, goal = _stacked_goal()
    from skillcell.placement import home_placements
    stack = {**initial, "letter_L": goal["letter_L"], "letter_C": goal["letter_C"],
             "letter_J": home_placements(TASK3)["letter_J"]}   # 4 cm off, no hand could take J
    state = initial_state(TASK3, stack, search.kinematics)
    rng = np.random.default_rng(0)
    assert task3["Pi_Fl_L"].confidence(state, search.base) >= search.precondition
    expanded = {s.skill for s in search.successors(state, goal, rng)}
    assert "Pi_Fl_L" not in expanded, expanded
    pick = "Pi_Fl_J" if stance_of(TASK3.objects["letter_J"], stack["letter_J"]).name == "lying" \
        else "Pi_St_J"
    held = next(s.state for s in search.successors(state, goal, rng) if s.skill == pick)
    put = "Tr_" + pick[3:]
    targets = [c["target"] for c in search.candidates(TASK3.skill(put), held, goal, rng, draws=40)]
    assert targets
    for t in targets:
        assert not crowding(TASK3, "letter_J", t, held.objects), t
    crowded = {**goal, "letter_J": np.r_[stack["letter_L"][:2] + [0.05, 0], goal["letter_J"][2:]]}
    near = [c["target"] for c in search.candidates(TASK3.skill(put), held, crowded, rng)]
    assert not any(np.linalg.norm(t[:2] - crowded["letter_J"][:2]) < 0.015 for t in near), near


def test_a_stage_moves_only_what_is_off_its_goal_in_its_way_or_on_its_support():
    """An object neither off the stage's goal, nor where one is to go, nor resting on what the
    skills moving those involve, is left alone; a pick's predicted state holds its object, so
    only the held object is carried next."""
    from skillcell.placement import rest_pose
    from skillcell.planning.admissible import movable, moved_objects
    task3 = load_skills(TASK3)
    search = HybridSearch(TASK3, task3)
    assert moved_objects(TASK3.skill("Pi_Si_L")) == ("letter_L",)
    assert moved_objects(TASK3.skill("Tr_Fl_C")) == ("letter_C",)
    assert moved_objects(TASK3.skill("Reset")) == ()
    initial, _ = _stacked_goal()
    state = initial_state(TASK3, initial, search.kinematics)
    rng = np.random.default_rng(0)
    goal = {o: state.objects[o] for o in ("letter_L", "letter_J", "box")}   # all in place
    goal["letter_C"] = rest_pose(TASK3.objects["letter_C"], np.r_[0.48, 0.13, 0.05], "standing",
                                 0.5)
    worth = movable(TASK3, state, goal, search._moves)
    assert "letter_C" in worth and "letter_J" not in worth and "box" not in worth
    steps = list(search.successors(state, goal, rng))
    assert steps and all(moved_objects(TASK3.skill(s.skill)) in ((), ("letter_C",))
                         for s in steps), sorted({s.skill for s in steps})
    on_box = np.r_[state.objects["box"][:2], 0.15]   # the box's top
    state.objects["letter_L"] = rest_pose(TASK3.objects["letter_L"], on_box, "lying", 0.0)
    assert "letter_L" in movable(TASK3, state, goal, search._moves)   # C is turned over on the box
    pick = next(s for s in steps if s.skill.startswith("Pi_"))
    assert pick.state.grasped
    after = {s.skill for s in search.successors(pick.state, goal, rng)}
    assert after and not any(s.startswith("Pi_") for s in after), after


def test_what_a_stage_skills_need_is_moved_though_the_stage_does_not_place_it():
    """The assembly's cap goes onto the peg (At_St, which involves the peg) before the stage that
    places the peg: the peg is inserted first all the same."""
    from skillcell.planning.admissible import moved_objects
    cell = load_cell(ROOT / "cells" / "assembly.yaml")
    assert moved_objects(cell.skill("In_Pg")) == ("peg",)   # picked and carried in one script
    bundles = load_skills(cell)
    search = HybridSearch(cell, bundles)
    driver = load_driver(cell)   # the goals settled, as the benchmark draws them
    try:
        problems = generate_problems(cell, "training", 6, seed=11, driver=driver)
    finally:
        driver.close()
    problem = next(p for p in problems
                   if np.linalg.norm(p.goal["cap"][:2] - p.goal["peg"][:2]) < 0.01)
    plan = search.solve(initial_state(cell, problem.initial, search.kinematics), problem.goal)
    assert plan.skills.index("In_Pg") < plan.skills.index("At_St"), plan.skills


@pytest.mark.parametrize("score, says", [
    (2e-7, "scores 2e-07, below 0.0001"),
    (0.937, "scores 0.937, but every option above 0.0001 was tried here"),
    (None, "no edge scores")])
def test_an_unrecoverable_decision_says_why_its_best_edge_was_not_taken(score, says):
    """Seed 4's Task-3 problem 3 said 'the best edge Reset -> Pi_Fl_J scores 0.937, below
    0.0001': the edge scored above the threshold, but every option there had been tried."""
    best = None if score is None else {"from": "Reset", "skill": "Pi_Fl_J", "score": score}
    record = {"node": "Ro_Fl_L", "chosen": None, "excluded": [], "threshold": 1e-4,
              "recovery": {"reason": "every option out of Ro_Fl_L that scores 0.0001 was tried",
                           "edges_scored": 56, "recovered": False, "best": best}}
    assert explain_decision(record)[-1].endswith(says)
