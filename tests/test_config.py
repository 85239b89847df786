"""Cell configs: the shipped ones load, bad ones are refused with file, field, value and expectation,
and a workstation the project does not ship loads with the geometry its parts imply."""

from __future__ import annotations

import copy
import math
from collections.abc import Callable
from functools import cache
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from skillcell.config import Cell, build_cell, load_cell
from skillcell.errors import SkillcellError

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = sorted((ROOT / "cells").glob("*.yaml"))
TASK1 = ROOT / "cells" / "scrabble-task1.yaml"
S = math.sqrt(0.5)   # the components of a quarter turn's quaternion


@cache
def _task1() -> dict:
    return yaml.safe_load(TASK1.read_text(encoding="utf-8"))


def task1() -> dict:
    """The shipped task-1 config as a fresh dict, to break one thing in."""
    return copy.deepcopy(_task1())


def write(tmp_path: Path, raw: dict, name: str = "cell.yaml") -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump(raw, sort_keys=False), encoding="utf-8")
    return path


def refusal(path: Path) -> SkillcellError:
    with pytest.raises(SkillcellError) as info:
        load_cell(path)
    return info.value


def skill(raw: dict, name: str) -> dict:
    return next(s for s in raw["skills"] if s["name"] == name)


def skill_index(raw: dict, name: str) -> int:
    return [s["name"] for s in raw["skills"]].index(name)


def resolve(raw, pointer: str):
    """The value at a JSON pointer in ``raw``."""
    node = raw
    for key in pointer.strip("/").split("/") if pointer.strip("/") else []:
        node = node[int(key)] if isinstance(node, list) else node[key]
    return node


# -- the shipped configs ----------------------------------------------------------------------------

def test_the_project_ships_cell_configs():
    assert TASK1 in SHIPPED


@pytest.mark.parametrize("path", SHIPPED, ids=[p.stem for p in SHIPPED])
def test_shipped_cell_config_loads(path):
    cell = load_cell(path)
    assert isinstance(cell, Cell)
    assert cell.path == path
    assert cell.robot.model.is_file()
    assert cell.fixtures and cell.objects and cell.skills
    for obj in cell.objects.values():
        assert obj.home is not None and all(r in cell.regions for r in obj.home.regions)
        for q in obj.stances.values():
            assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-12)
    for s in cell.skills.values():
        assert set(s.objects) <= set(cell.objects)
        assert cell.skill(s.name) is s


# -- bad configs --------------------------------------------------------------------------------------

def _del(pointer: str) -> Callable[[dict], None]:
    def mutate(raw: dict) -> None:
        parent, key = pointer.rsplit("/", 1)
        node = resolve(raw, parent)
        del node[int(key) if isinstance(node, list) else key]
    return mutate


def _set(pointer: str, value) -> Callable[[dict], None]:
    def mutate(raw: dict) -> None:
        parent, key = pointer.rsplit("/", 1)
        node = resolve(raw, parent)
        node[int(key) if isinstance(node, list) else key] = value
    return mutate


def _in_skill(name: str, pointer: str, value) -> Callable[[dict], None]:
    def mutate(raw: dict) -> None:
        _set(f"/skills/{skill_index(raw, name)}{pointer}", value)(raw)
    return mutate


def _duplicate_object(new_name: str) -> Callable[[dict], None]:
    def mutate(raw: dict) -> None:
        twin = copy.deepcopy(raw["objects"][0])
        twin["name"] = new_name
        raw["objects"].append(twin)
    return mutate


NO_VALUE = object()

# (id, how the config is broken, field pointer, offending value (repr is shown), fragments of the expectation)
BROKEN = [
    ("missing-required-field", _del("/objects/0/mass"), "/objects/0", NO_VALUE,
     ["'mass' is a required property"]),
    ("missing-top-level-field", _del("/robot"), "/", NO_VALUE, ["'robot' is a required property"]),
    ("wrong-type-number", _set("/objects/0/mass", "heavy"), "/objects/0/mass", "heavy",
     ["expected a value of type number"]),
    ("wrong-type-boolean", _set("/driver/gui", "yes"), "/driver/gui", "yes",
     ["expected a value of type boolean"]),
    ("wrong-type-list", _set("/robot/home", 0.5), "/robot/home", 0.5, ["expected a value of type array"]),
    ("negative-mass", _set("/objects/0/mass", -0.08), "/objects/0/mass", -0.08,
     ["expected a number > 0", "kg"]),
    ("non-unit-stance", _set("/objects/0/stances/standing", [0.0, 0.0, 0.0, 2.0]),
     "/objects/0/stances/standing", [0.0, 0.0, 0.0, 2.0], ["expected a unit quaternion", "norm 2.0000"]),
    ("non-unit-grasp", _set("/objects/0/grasps/top", [-0.02, 0.0, 0.025, 0.0, 0.5, 0.0, 0.0]),
     "/objects/0/grasps/top", [0.0, 0.5, 0.0, 0.0], ["expected a unit quaternion", "norm 0.5000"]),
    ("non-unit-robot-base", _set("/robot/base", [0.0, 0.0, 0.0, 0.0, 0.0, 0.5, 0.5]),
     "/robot/base", [0.0, 0.0, 0.5, 0.5], ["expected a unit quaternion"]),
    ("non-unit-part-rotation", _set("/fixtures/0/parts/0/rotation", [0.0, 0.0, 0.0, 0.9]),
     "/fixtures/0/parts/0/rotation", [0.0, 0.0, 0.0, 0.9], ["expected a unit quaternion"]),
    ("unknown-object-in-skill", _set("/skills/0/objects", ["letter", "ghost"]), "/skills/0/objects/1",
     "ghost", ["expected the name of a", "object", "known: {objects})"]),
    ("unknown-region-in-home", _set("/objects/0/home/region", "table"), "/objects/0/home/region", "table",
     ["expected the name of a region", "known: {regions})"]),
    ("unknown-region-in-demo-start", _in_skill("Pi_Si", "/demo/start/letter/region", "shelf"),
     "/skills/{Pi_Si}/demo/start/letter/region", "shelf",
     ["expected the name of a region", "known: {regions})"]),
    ("unknown-region-of-free-position", _in_skill("Tr_St", "/free/0/region", "garden"),
     "/skills/{Tr_St}/free/0/region", "garden", ["expected the name of a region"]),
    ("unknown-stance-in-home", _set("/objects/0/home/stance", "upside_down"), "/objects/0/home/stance",
     "upside_down", ["expected the name of a stance of letter", "known: {stances})"]),
    ("unknown-grasp-in-demo-step", _in_skill("Pi_St", "/demo/steps/0/move/grasp", ["letter", "bottom"]),
     "/skills/{Pi_St}/demo/steps/0/move/grasp/1", "bottom",
     ["expected the name of a grasp of letter", "known: {grasps})"]),
    ("unknown-object-in-demo-step", _in_skill("Pi_St", "/demo/steps/1/move/grasp", ["tile", "top"]),
     "/skills/{Pi_St}/demo/steps/1/move/grasp/0", "tile", ["expected the name of a", "object"]),
    ("carry-missing-free-yaw", _in_skill("Ro_St", "/demo/steps/0/move/carry/yaw", "heading"),
     "/skills/{Ro_St}/demo/steps/0/move/carry/yaw", "heading",
     ["expected 'keep' or a free yaw parameter of Ro_St"]),
    ("carry-free-yaw-as-position", _in_skill("Ro_St", "/demo/steps/0/move/carry/position", "yaw"),
     "/skills/{Ro_St}/demo/steps/0/move/carry/position", "yaw",
     ["expected 'keep' or a free position parameter of Ro_St"]),
    ("carry-free-position-as-yaw", _in_skill("Tr_St", "/demo/steps/1/move/carry/yaw", "target"),
     "/skills/{Tr_St}/demo/steps/1/move/carry/yaw", "target",
     ["expected 'keep' or a free yaw parameter of Tr_St"]),
    ("carry-missing-free-position", _in_skill("Tr_Fl", "/demo/steps/0/move/carry/position", "goal"),
     "/skills/{Tr_Fl}/demo/steps/0/move/carry/position", "goal",
     ["expected 'keep' or a free position parameter of Tr_Fl"]),
    ("duplicate-object-name", _duplicate_object("letter"), "/objects/1/name", "letter",
     ["expected a name no other fixture or object has"]),
    ("object-named-like-a-fixture", _duplicate_object("platform"), "/objects/1/name", "platform",
     ["expected a name no other fixture or object has"]),
    ("no-precondition-components", _in_skill("Reset", "/precondition", {"components": 0}),
     "/skills/{Reset}/precondition/components", 0, ["expected a number >= 1", "Gaussian components"]),
    ("duplicate-skill-name", _set("/skills/1/name", "Pi_St"), "/skills/1/name", "Pi_St",
     ["expected a skill name used once"]),
    ("region-range-reversed", _set("/regions/platform/x", [0.64, 0.36]), "/regions/platform/x", [0.64, 0.36],
     ["expected [low, high] with low <= high"]),
    ("free-range-reversed", _in_skill("Ro_St", "/free/0/range", [1.0, -1.0]), "/skills/{Ro_St}/free/0/range",
     [1.0, -1.0], ["expected [low, high] with low <= high"]),
    ("yaw-range-reversed", _set("/objects/0/home/yaw", [0.5, -0.5]), "/objects/0/home/yaw", [0.5, -0.5],
     ["expected [low, high] with low <= high"]),
    ("after-unknown-skill", _in_skill("Ro_St", "/demo/after", ["Pi_Xx"]), "/skills/{Ro_St}/demo/after/0",
     "Pi_Xx", ["expected the name of a skill other than this one"]),
    ("after-itself", _in_skill("Ro_St", "/demo/after", ["Ro_St"]), "/skills/{Ro_St}/demo/after/0", "Ro_St",
     ["expected the name of a skill other than this one"]),
    ("robot-model-missing", _set("/robot/model", "franka_panda/no_such_panda.urdf"), "/robot/model",
     "franka_panda/no_such_panda.urdf", ["robot model not found"]),
    ("unknown-top-level-key", _set("/colour", [1, 0, 0, 1]), "/", NO_VALUE,
     ["Additional properties are not allowed", "'colour' was unexpected"]),
    ("unknown-nested-key", _set("/objects/0/weight", 0.08), "/objects/0", NO_VALUE,
     ["Additional properties are not allowed", "'weight' was unexpected"]),
    ("watch-token-not-a-flag", _set("/web", {"watch_token": "yes"}), "/web/watch_token", "yes",
     ["expected a value of type boolean"]),
    ("unknown-web-key", _set("/web", {"watch": True}), "/web", NO_VALUE,
     ["Additional properties are not allowed", "'watch' was unexpected"]),
    ("bad-enum", _set("/bus/mode", "router"), "/bus/mode", "router", ["expected one of 'peer', 'client'"]),
    ("bad-format", _set("/format", "skillcell-model"), "/format", "skillcell-model",
     ["expected 'skillcell-cell'"]),
]


@pytest.mark.parametrize(("breakage", "field", "value", "expected"), [b[1:] for b in BROKEN],
                         ids=[b[0] for b in BROKEN])
def test_bad_config_is_refused_naming_file_field_value_and_expectation(tmp_path, breakage, field, value,
                                                                      expected):
    raw = task1()
    names = {s["name"]: i for i, s in enumerate(raw["skills"])}
    names.update(regions=", ".join(sorted(raw["regions"])),
                 objects=", ".join(sorted(o["name"] for o in raw["objects"])),
                 grasps=", ".join(sorted(raw["objects"][0]["grasps"])),
                 stances=", ".join(sorted(raw["objects"][0]["stances"])))
    field = field.format(**names)
    expected = [fragment.format(**names) for fragment in expected]
    breakage(raw)
    path = write(tmp_path, raw)
    error = refusal(path)
    text = str(error)
    assert text.startswith(f"{path}: field {field}: "), text
    assert error.field == field
    if value is not NO_VALUE:
        assert error.value == value
        assert f"(got {value!r})" in text, text
    for fragment in expected:
        assert fragment in text, text
    assert "\n" not in text


def test_not_yaml_is_refused_with_the_line_number(tmp_path):
    lines = TASK1.read_text(encoding="utf-8").splitlines()
    line = next(i for i, s in enumerate(lines) if s.startswith("name:"))
    lines[line] = "name: scrabble: task1"          # a second ':' in a plain scalar
    path = tmp_path / "cell.yaml"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    text = str(refusal(path))
    assert text.startswith(f"{path}: not valid YAML at line {line + 1}, column "), text
    assert "mapping values are not allowed" in text


def test_unclosed_bracket_is_refused_with_a_line_number(tmp_path):
    path = tmp_path / "cell.yaml"
    path.write_text("format: skillcell-cell\nrobot: {model: [panda.urdf\nname: x\n", encoding="utf-8")
    text = str(refusal(path))
    assert text.startswith(f"{path}: not valid YAML at line "), text


def test_yaml_that_is_not_a_mapping_is_refused(tmp_path):
    path = tmp_path / "cell.yaml"
    path.write_text("- robot\n- skills\n", encoding="utf-8")
    text = str(refusal(path))
    assert text.startswith(f"{path}: field /: expected a value of type object"), text
    assert "(got ['robot', 'skills'])" in text


def test_missing_file_is_refused(tmp_path):
    path = tmp_path / "nowhere.yaml"
    text = str(refusal(path))
    assert text.startswith(f"{path}: cannot read cell config"), text


def test_cycle_among_demo_prerequisites_is_refused(tmp_path):
    raw = task1()
    skill(raw, "Pi_St")["demo"]["after"] = ["Reset"]          # Reset comes after Pi_St already
    path = write(tmp_path, raw)
    error = refusal(path)
    text = str(error)
    assert text.startswith(f"{path}: field /skills/"), text
    assert error.field.endswith("/after/0")
    assert "demonstration prerequisites form a cycle: Pi_St -> Reset -> Pi_St" in text
    assert error.value in ("Pi_St", "Reset")


def test_demo_setups_are_used_in_turn_and_checked_by_field(tmp_path):
    raw = task1()
    skill(raw, "Reset")["demo"]["setups"] = [
        {"start": {"letter": {"region": "platform", "stance": "standing"}},
         "after": ["Pi_St", "Tr_St"]},
        {"start": {"letter": {"region": "platform", "stance": "lying"}},
         "after": ["Pi_Fl", "Tr_Fl"]}]
    cell = build_cell(raw, tmp_path / "cell.yaml")
    reset = cell.skill("Reset")
    assert [s.after for s in reset.setups] == [("Pi_St", "Tr_St"), ("Pi_Fl", "Tr_Fl")]
    assert reset.setup(len(reset.setups)) == reset.setups[0]
    skill(raw, "Reset")["demo"]["setups"][1]["after"][1] = "Tr_Nowhere"
    error = refusal(write(tmp_path, raw))
    assert error.field == "/skills/9/demo/setups/1/after/1" and error.value == "Tr_Nowhere", error
    raw = task1()
    skill(raw, "Reset")["demo"]["after"] = ["Pi_St"]   # setups replace start and after: not both
    assert "/skills/9/demo" in str(refusal(write(tmp_path, raw)))


def test_setups_preceding_start_where_every_skill_that_can_precede_leaves_the_hand(tmp_path):
    raw = task1()
    skill(raw, "Reset")["demo"]["setups"] = "preceding"
    cell = build_cell(raw, tmp_path / "cell.yaml")
    reset = cell.skill("Reset")   # empty-handed at its start: after each put-down, from its setups
    assert [s.after for s in reset.setups] == [("Pi_Si", "Re_St2Fl"), ("Pi_Fl", "Re_Fl2St"),
                                               ("Pi_St", "Tr_St"), ("Pi_Fl", "Tr_Fl")]
    assert reset.setups[0].start == cell.skill("Re_St2Fl").setup(0).start
    by_hand = load_cell(TASK1).skill("Reset").setups   # the same as listed by hand
    assert sorted(s.after for s in reset.setups) == sorted(s.after for s in by_hand)
    skill(raw, "Pi_St")["demo"]["after"] = ["Reset"]   # a cycle through the derived setups
    error = refusal(write(tmp_path, raw))
    assert error.field == "/skills/9/demo/setups" and "Pi_St -> Reset -> Pi_St" in str(error)
    raw = task1()   # Ro_St needs the letter held: after the three picks and Ro_Fl
    skill(raw, "Ro_St")["demo"] = {**skill(raw, "Ro_St")["demo"], "setups": "preceding"}
    del skill(raw, "Ro_St")["demo"]["start"], skill(raw, "Ro_St")["demo"]["after"]
    ro_st = build_cell(raw, tmp_path / "cell.yaml").skill("Ro_St")
    assert [s.after[-1] for s in ro_st.setups] == ["Pi_St", "Pi_Si", "Pi_Fl", "Ro_Fl"]
    raw = task1()   # nothing else leaves the hand empty: nothing can precede the only put-down
    raw["skills"] = [s for s in raw["skills"] if s["name"] in ("Pi_St", "Reset")]
    skill(raw, "Reset")["demo"]["setups"] = "preceding"
    error = refusal(write(tmp_path, raw))
    assert error.field == "/skills/1/demo/setups" and error.value == "preceding", error


def test_longer_cycle_is_refused(tmp_path):
    raw = task1()
    skill(raw, "Pi_St")["demo"]["after"] = ["Ro_Fl"]    # Ro_Fl -> Pi_Fl already
    skill(raw, "Pi_Fl")["demo"]["after"] = ["Ro_St"]    # Ro_St -> Pi_St already
    text = str(refusal(write(tmp_path, raw)))
    assert "demonstration prerequisites form a cycle: Pi_St -> Ro_Fl -> Pi_Fl -> Ro_St -> Pi_St" in text, text


def test_cycle_error_points_at_the_after_entry_that_holds_the_value(tmp_path):
    raw = task1()
    skill(raw, "Pi_St")["demo"]["after"] = ["Ro_St"]   # Ro_St -> Pi_St already
    error = refusal(write(tmp_path, raw))
    at = resolve(raw, error.field)
    assert error.value == at or (isinstance(at, list) and error.value in at), (error.field, at, error.value)


def ladder(raw: dict, n: int) -> list[dict]:
    """``n`` skills appended to ``raw``, each demonstrated after the two before it: a cycle
    check without a memo walks every path of the ladder (exponentially many)."""
    steps = [{"name": f"Step{k}", "objects": ["letter"],
              "demo": {"steps": [{"gripper": "open", "duration": 0.5}],
                       "after": [f"Step{j}" for j in (k - 1, k - 2) if j >= 0]}}
             for k in range(n)]
    raw["skills"] += steps
    return steps


def test_a_ladder_of_2000_prerequisites_is_accepted(tmp_path):
    raw = task1()
    ladder(raw, 2000)
    cell = load_cell(write(tmp_path, raw))
    assert cell.skill("Step1999").setups[0].after == ("Step1998", "Step1997")


def test_a_cycle_through_a_long_ladder_names_the_entry_that_closes_it(tmp_path):
    raw = task1()
    steps = ladder(raw, 2000)
    steps[0]["demo"]["after"] = ["Step1999"]
    error = refusal(write(tmp_path, raw))
    assert error.field == f"/skills/{skill_index(raw, 'Step1')}/demo/after/0", error.field
    assert error.value == "Step0"
    assert "form a cycle: Step0 -> Step1999 -> Step1998 -> " in str(error)
    assert str(error).endswith("-> Step1 -> Step0 (got 'Step0')"), str(error)[-80:]


@pytest.mark.parametrize("text, expected", [
    ("xx: " + "9" * 5000, "line 187, column 5: expected an integer of at most 32 digits"),
    ("xx: " + "[" * 5000 + "]" * 5000, "nested more than 64 deep"),
    ("a: &a [1, 1, 1, 1, 1, 1, 1, 1, 1, 1]\n" + "".join(   # a billion laughs
        f"{c}: &{c} [{', '.join(['*' + p] * 10)}]\n"
        for p, c in zip("abcdefgh", "bcdefghi", strict=True)), "more than 1000000 values"),
    ("xx: {1: 2}", "field /xx: expected a string key (got 1)"),
    ("xx: 2024-02-30", "line 187, column 5: day is out of range for month"),
    ("xx: [0.5, -.inf]", "field /xx/1: expected a finite number (got -inf)"),
    ("xx: \x1f", "unacceptable character #x001f"),   # found by the fuzzer: a message of 2 lines
])
def test_hostile_yaml_is_refused_in_one_line_naming_where(tmp_path, text, expected):
    path = tmp_path / "cell.yaml"
    path.write_text(TASK1.read_text(encoding="utf-8") + "\n" + text + "\n", encoding="utf-8")
    message = str(refusal(path))
    assert message.startswith(f"{path}: ") and expected in message and "\n" not in message, message


def test_a_cell_config_larger_than_16_mib_is_refused_unread(tmp_path):
    path = tmp_path / "cell.yaml"
    text = TASK1.read_text(encoding="utf-8") + "#" * 17 * 2 ** 20 + "\n"
    path.write_text(text, encoding="utf-8")
    assert "cell config is larger than 16777216 bytes" in str(refusal(path))


def test_duplicate_yaml_key_is_refused(tmp_path):
    lines = TASK1.read_text(encoding="utf-8").splitlines()
    at = lines.index("regions:") + 1
    assert lines[at].startswith("  ") and ": {" in lines[at]
    lines.insert(at + 1, lines[at])                  # the same region twice
    path = tmp_path / "cell.yaml"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    text = str(refusal(path))
    assert str(path) in text and lines[at].split(":")[0].strip() in text


def test_unknown_end_effector_link_is_refused(tmp_path):
    raw = task1()
    raw["robot"]["ee_link"] = "panda_grasp_target"
    error = refusal(write(tmp_path, raw))
    assert error.field == "/robot/ee_link" and error.value == "panda_grasp_target"


# -- a workstation the project does not ship ----------------------------------------------------------

def quat(axis: str, angle: float) -> list[float]:
    return Rotation.from_euler(axis, angle).as_quat().tolist()


def t_cell() -> dict:
    """Task 1 on a larger, thicker, turned platform with a tilted block, and a "T" for the letter.
    The regions (world x, y) stay as shipped: they still lie on the platform."""
    raw = task1()
    raw["name"] = "t-station"
    raw["fixtures"] = [
        {"name": "platform", "parts": [{"box": [0.50, 0.70, 0.08]}],
         "pose": [0.55, 0.0, 0.03, *quat("z", 0.3)]},
        # a 10 cm cube tilted 45 deg about x, with a rail (cylinder along y) on its own frame
        {"name": "block", "parts": [{"box": [0.10, 0.10, 0.10]},
                                    {"cylinder": [0.01, 0.30], "at": [0.0, 0.0, -0.2],
                                     "rotation": [S, 0, 0, S]}],
         "pose": [0.3, 0.4, 0.2, *quat("x", math.pi / 4)]},
    ]
    letter = raw["objects"][0]
    letter["parts"] = [
        {"box": [0.02, 0.03, 0.07]},                          # stem, z in [-0.035, 0.035]
        {"box": [0.08, 0.03, 0.02], "at": [0.0, 0.0, 0.045]},  # bar, z in [0.035, 0.055]
    ]
    letter["stances"] = {"standing": [0, 0, 0, 1], "lying": [S, 0, 0, S], "upside_down": [1, 0, 0, 0],
                         "on_bar_end": [0, S, 0, S]}
    return raw


def test_unshipped_workstation_loads_and_its_geometry_follows(tmp_path):
    cell = load_cell(write(tmp_path, t_cell(), "t-station.yaml"))
    assert cell.name == "t-station"
    assert set(cell.skills) == {s["name"] for s in task1()["skills"]}

    # platform: 8 cm thick, centre at 3 cm; turning it about z changes no height
    assert cell.fixtures["platform"].top() == pytest.approx(0.03 + 0.04, abs=1e-12)
    # block: the cube's top edge after a 45 deg tilt is half its face diagonal above the centre,
    # 0.05 * sqrt(2); the rail (radius 1 cm, 20 cm below the centre in the block frame) stays lower
    assert cell.fixtures["block"].top() == pytest.approx(0.2 + 0.05 * math.sqrt(2), abs=1e-12)
    block_low, _ = cell.fixtures["block"].extent_z(cell.fixtures["block"].pose[3:])
    # world z = (y + z) sin 45 in the block frame; the rail's axis runs along block y from -0.15 to 0.15
    # at block z = -0.2, its rim 1 cm lower (the 32-point rim has a point there, so the extreme is exact)
    rail_low = min(-0.2 * S - 0.01 * S + s * 0.15 * S for s in (-1, 1))
    assert block_low == pytest.approx(min(rail_low, -0.05 * math.sqrt(2)), abs=1e-9)

    t = cell.objects["letter"]
    assert [p.kind for p in t.parts] == ["box", "box"]
    # standing: the stem's foot is 3.5 cm below the frame
    assert t.rest_height(t.orientation("standing", 0.0)) == pytest.approx(0.035, abs=1e-12)
    # upside down (half turn about x): z -> -z, the bar's top (5.5 cm) is now the lowest point
    assert t.rest_height(t.orientation("upside_down", 0.0)) == pytest.approx(0.055, abs=1e-12)
    # lying (quarter turn about x): z -> y, half the 3 cm thickness
    assert t.rest_height(t.orientation("lying", 0.0)) == pytest.approx(0.015, abs=1e-12)
    # on the end of the bar (quarter turn about y): z -> -x, half the bar's 8 cm width
    assert t.rest_height(t.orientation("on_bar_end", 0.0)) == pytest.approx(0.04, abs=1e-12)
    # a yaw about world z never changes a rest height
    for stance, height in (("standing", 0.035), ("lying", 0.015), ("upside_down", 0.055)):
        for yaw in (-2.0, 0.7, 3.0):
            assert t.rest_height(t.orientation(stance, yaw)) == pytest.approx(height, abs=1e-12)

    # the shipped letter's parts give other heights: the numbers above come from the T's parts
    shipped = load_cell(TASK1).objects["letter"]
    assert shipped.rest_height(shipped.orientation("standing", 0.0)) != pytest.approx(0.035, abs=1e-6)


def test_home_outside_the_joint_limits_is_refused(tmp_path):
    raw = task1()
    raw["robot"]["home"][3] = 0.5          # joint 4 of the Panda stays within [-3.0718, -0.0698]
    error = refusal(write(tmp_path, raw))
    assert error.field == "/robot/home/3" and error.value == 0.5
    assert "limits" in str(error)


@pytest.mark.parametrize("change, field", [
    (lambda raw: skill(raw, "Tr_St")["demo"]["steps"][0]["move"]["carry"].update(object="box"),
     "carry/object"),
    (lambda raw: skill(raw, "Tr_St")["demo"]["after"].append("Pi_Bx"), "after/1"),
    (lambda raw: skill(raw, "Pi_St").update(free=[{"name": "yaw", "kind": "yaw", "range": [0, 1]}]),
     "free/0/name"),
    (lambda raw: raw["regions"]["platform"]["x"].__setitem__(0, float("nan")), "regions/platform/x/0"),
])
def test_scripts_that_could_not_run_are_refused(tmp_path, change, field):
    raw = task1()
    raw["objects"].append({**raw["objects"][0], "name": "box"})
    raw["skills"].append({"name": "Pi_Bx", "objects": ["box"]})   # a skill without a demo script
    change(raw)
    error = refusal(write(tmp_path, raw))
    assert error.field.endswith(field), error
