"""Skill bundles: learned from the shipped recordings, written and read back exactly, refused
clearly when corrupt; the shipped skill plugins are found through their entry points and are
what a rebuild from the recordings gives; the planner-facing answers of a bundle."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from skillcell.config import load_cell
from skillcell.demonstrations import read_demonstrations
from skillcell.errors import SkillcellError
from skillcell.plugins import load_skill, skill_names
from skillcell.skills.bundle import MANIFEST, SkillBundle, learn_skill, load_bundle
from skillcell.skills.library import learn_recordings
from skillcell.state import CellState

ROOT = Path(__file__).resolve().parents[1]
CELLS = ("scrabble-task1", "scrabble-task2", "scrabble-task3", "assembly")
RECORDING = ROOT / "cells" / "demos" / "scrabble-task1.mcap"
TASK1 = load_cell(ROOT / "cells" / "scrabble-task1.yaml")


@pytest.fixture(scope="module")
def tr_st(tmp_path_factory) -> tuple[SkillBundle, Path]:
    bundle = learn_skill(read_demonstrations(RECORDING, skill="Tr_St"), ee_symmetry=2, seed=0)
    return bundle, bundle.save(tmp_path_factory.mktemp("bundles") / "Tr_St")


def arrays(b: SkillBundle) -> dict[str, np.ndarray]:
    t, p, e = b.trajectory.model, b.precondition.model, b.effect.model
    c = t.chain
    return {"t.means": t.tpgmm.means, "t.cov": t.tpgmm.covariances, "t.weights": t.tpgmm.weights,
            "t.init": c.log_initial, "t.trans": c.log_transition, "t.exit": c.log_exit,
            "t.dur": c.duration_mean, "t.dur_std": c.duration_std,
            "p.means": p.means, "p.cov": p.covariances, "e.means": e.means, "e.cov": e.covariances}


def same(a: SkillBundle, b: SkillBundle) -> None:
    assert (a.name, a.objects, a.frames, a.ee_symmetry) == (b.name, b.objects, b.frames, b.ee_symmetry)
    assert (a.trajectory.frames, a.precondition.frames, a.effect.frames) == \
        (b.trajectory.frames, b.precondition.frames, b.effect.frames)
    for key, x in arrays(a).items():   # to the last bits a CPU's vector kernels may change
        np.testing.assert_allclose(x, arrays(b)[key], rtol=1e-9, atol=1e-12, err_msg=key)
    for f, g in zip(a.free, b.free, strict=True):
        assert f.name == g.name and np.array_equal(f.position, g.position) and np.array_equal(f.yaw, g.yaw)


def test_a_saved_bundle_loads_back_exactly(tr_st):
    bundle, path = tr_st
    loaded = load_bundle(path)
    same(bundle, loaded)
    assert loaded.provenance == bundle.provenance
    manifest = json.loads((path / MANIFEST).read_text())
    assert manifest["format"] == "skillcell-skill-bundle" and manifest["format_version"] == 1
    assert manifest["frames"] == ["robot", "letter", "target"]
    assert manifest["provenance"]["demonstrations"] == 12


def test_provenance_names_the_recordings_and_their_hash(tmp_path):
    learn_recordings([RECORDING], tmp_path, skills=["Reset"], ee_symmetry=2)
    p = load_bundle(tmp_path / "Reset").provenance
    [rec] = p["recordings"]
    assert rec["file"] == RECORDING.name and rec["cell"] == "scrabble-task1" and len(rec["sha256"]) == 64
    assert p["seed"] == 0 and len(p["demonstration_seeds"]) == 40 and p["skillcell_version"]
    assert set(p["learning_s"]) == {"trajectory", "precondition", "effect"}


def test_a_precondition_gets_the_components_its_config_gives(tmp_path):
    [bic] = learn_recordings([RECORDING], tmp_path / "bic", skills=["Reset"], ee_symmetry=2)
    [given] = learn_recordings([RECORDING], tmp_path / "given", skills=["Reset"], ee_symmetry=2,
                               precondition_components={"Reset": 3, "Pi_St": 2})
    assert load_bundle(bic).precondition.model.means.shape[0] == 2   # Task-1's Reset, by BIC
    assert load_bundle(given).precondition.model.means.shape[0] == 3
    assert json.loads((given / MANIFEST).read_text())["models"]["precondition"]["components"] == 3


def test_the_free_range_is_what_the_demonstrations_covered(tr_st):
    bundle, _ = tr_st
    [target] = bundle.free
    demos = read_demonstrations(RECORDING, skill="Tr_St")
    points = np.array([d.frames["target"][:3] for d in demos])
    assert np.allclose(target.position[:, 0], points.min(0))
    assert np.allclose(target.position[:, 1], points.max(0))
    region = TASK1.regions["workspace"]
    assert region.x[0] - 0.01 <= target.position[0, 0] < target.position[0, 1] <= region.x[1] + 0.01


def copy(path: Path, tmp_path: Path) -> Path:
    return Path(shutil.copytree(path, tmp_path / "copy"))


@pytest.mark.parametrize("damage, message", [
    (lambda p: (p / MANIFEST).unlink(), "has no skill.json"),
    (lambda p: (p / MANIFEST).write_text("{not json"), "not valid JSON"),
    (lambda p: (p / "effect.zip").unlink(), "effect model file effect.zip is missing"),
    (lambda p: (p / "trajectory.zip").write_bytes((p / "trajectory.zip").read_bytes()[:-40]),
     "does not match its checksum"),
])
def test_a_damaged_bundle_is_refused_naming_what_is_wrong(tr_st, tmp_path, damage, message):
    path = copy(tr_st[1], tmp_path)
    damage(path)
    with pytest.raises(SkillcellError, match=message):
        load_bundle(path)


def edit_manifest(path: Path, edit) -> None:
    manifest = json.loads((path / MANIFEST).read_text())
    edit(manifest)
    (path / MANIFEST).write_text(json.dumps(manifest))


@pytest.mark.parametrize("edit, message", [
    (lambda m: m.update(format_version=2), "format version 2 is not supported"),
    (lambda m: m.update(format="something-else"), "not a skill bundle"),
    (lambda m: m.update(ee_symmetry=0), "/ee_symmetry"),
    (lambda m: m["free"][0].update(yaw=[0.0]), "/free/0/yaw"),
    (lambda m: m["models"]["effect"].update(frames=["robot", "letter"]), "the effect model has 3 frames"),
    (lambda m: m.update(objects=["letter", "box"]), "the trajectory model has|the precondition model has"),
])
def test_a_manifest_that_disagrees_is_refused_naming_the_field(tr_st, tmp_path, edit, message):
    path = copy(tr_st[1], tmp_path)
    edit_manifest(path, edit)
    with pytest.raises(SkillcellError, match=message) as e:
        load_bundle(path)
    assert str(path / MANIFEST) in str(e.value)


@pytest.mark.parametrize("edit, message", [
    (lambda t: t.replace('"skill": ', '"skill": "Ro_St", "skill": ', 1), "key 'skill' appears twice"),
    (lambda t: t.replace('"dt": ', '"dt": NaN, "x": ', 1), "/dt: not valid JSON: NaN"),
    (lambda t: t.replace('"free": [', '"free": [' + "[" * 3000 + "]" * 3000 + ", ", 1),
     "nested more than 64 deep"),
])
def test_hostile_manifest_json_is_refused_in_one_line(tr_st, tmp_path, edit, message):
    path = copy(tr_st[1], tmp_path)
    (path / MANIFEST).write_text(edit((path / MANIFEST).read_text()))
    with pytest.raises(SkillcellError, match=message) as e:
        load_bundle(path)
    assert str(path / MANIFEST) in str(e.value) and "\n" not in str(e.value)


def test_a_missing_bundle_and_too_few_demonstrations_are_refused(tmp_path):
    with pytest.raises(SkillcellError, match="no such skill bundle"):
        load_bundle(tmp_path / "nothing")
    with pytest.raises(SkillcellError, match="Pi_St has 2 demonstrations; at least 3"):
        learn_skill(read_demonstrations(RECORDING, skill="Pi_St")[:2])
    with pytest.raises(SkillcellError, match="no demonstrations of Fly in"):
        learn_recordings([RECORDING], tmp_path, skills=["Fly"])


def test_saving_over_a_bundle_replaces_it_whole(tr_st, tmp_path):
    bundle, path = tr_st
    target = copy(path, tmp_path)
    (target / "stale.txt").write_text("left from before")
    bundle.save(target)
    assert not (target / "stale.txt").exists()
    same(bundle, load_bundle(target))
    assert [p.name for p in tmp_path.iterdir()] == ["copy"]   # no temporary directory left


def test_every_skill_of_every_shipped_cell_is_an_installed_plugin():
    names = set(skill_names())
    for cell_name in CELLS:
        cell = load_cell(ROOT / "cells" / f"{cell_name}.yaml")
        for skill in cell.skills:
            assert f"{cell.name}.{skill}" in names
        bundle = load_skill(next(iter(cell.skills)), cell=cell.name)
        assert bundle.name == next(iter(cell.skills))
        assert bundle.ee_symmetry == cell.robot.ee_symmetry


@pytest.mark.parametrize("cell_name", CELLS)
def test_the_shipped_bundles_are_what_the_recordings_rebuild(cell_name, tmp_path):
    cell = load_cell(ROOT / "cells" / f"{cell_name}.yaml")
    recording = ROOT / "cells" / "demos" / f"{cell.name}.mcap"
    learn_recordings([recording], tmp_path, ee_symmetry=cell.robot.ee_symmetry, seed=0,
                     precondition_components=cell.precondition_components())
    for skill in cell.skills:
        shipped = load_skill(skill, cell=cell.name)
        rebuilt = load_bundle(tmp_path / skill)
        same(shipped, rebuilt)
        strip = {k: v for k, v in shipped.provenance.items() if k != "learning_s"}
        assert strip == {k: v for k, v in rebuilt.provenance.items() if k != "learning_s"}


def test_an_unknown_skill_plugin_lists_what_is_installed():
    with pytest.raises(SkillcellError, match="no plugin 'Fly' in entry point group skillcell.skills"):
        load_skill("Fly", cell="scrabble-task1")
    with pytest.raises(SkillcellError, match="no such skill bundle"):
        load_skill("runs/none/Fly")


def state_of(demo, at=0) -> CellState:
    return CellState(t=float(demo.t[at]), joints=demo.joints[at], ee=demo.ee[at],
                     gripper=float(demo.gripper[at]), gripper_command=float(demo.gripper_command[at]),
                     grasped=bool(demo.grasped[at]),
                     objects={o: p[at] for o, p in demo.poses.items()})


def test_planners_get_confidence_effect_and_free_range_from_a_bundle():
    """Through the bundle API, from observed states: a side pick applies at the edge and not in
    the middle of the platform; a pick does not apply to a letter already held; the effect of a
    translation is the letter at its target."""
    base = TASK1.robot.base
    pi_si, pi_st, tr = (load_skill(s, cell="scrabble-task1") for s in ("Pi_Si", "Pi_St", "Tr_St"))
    at_edge = read_demonstrations(RECORDING, skill="Pi_Si")[-1]
    in_middle = read_demonstrations(RECORDING, skill="Pi_St")[-1]
    held = read_demonstrations(RECORDING, skill="Tr_St")[-1]
    assert pi_si.confidence(state_of(at_edge), base) > 0.5
    assert pi_si.confidence(state_of(in_middle), base) < 1e-3
    assert pi_st.confidence(state_of(held), base) < 1e-3
    assert pi_si.precondition_log_likelihood(state_of(at_edge), base) > \
        pi_si.precondition_log_likelihood(state_of(in_middle), base)
    after = tr.predict_effect(state_of(held), base, {"target": held.frames["target"]})
    assert np.linalg.norm(after.objects["letter"][:2] - held.poses["letter"][-1][:2]) < 0.01
    with pytest.raises(SkillcellError, match="takes free parameters"):
        tr.predict_effect(state_of(held), base, {})
    [target] = tr.free
    assert target.name == "target" and target.position.shape == (3, 2)
