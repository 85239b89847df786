"""Every file reader fuzzed with hostile input: cell configs, model archives, skill bundles, plan
datasets and GTN files, each mutated from a real one (bit flips, cuts, a value replaced by NaN,
an infinity, a huge integer, deep nesting, a wrong type or an unknown name, a key given twice,
lying array headers). The property: the reader loads the file, or refuses it with a one-line
``SkillcellError`` naming it; never another exception, a hang or a MemoryError (the address
space is bounded, so an allocation a header asks for fails instead of swapping). A GTN that
loads must also decide. ``SKILLCELL_FUZZ_SCALE=10`` runs ten times the examples."""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import os
import pickle
import resource
import shutil
import signal
import zipfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from skillcell.config import load_cell
from skillcell.errors import SkillcellError
from skillcell.models.storage import load_model
from skillcell.planning.dataset import generate, load_dataset
from skillcell.planning.gtn import START, learn_gtn, load_gtn
from skillcell.planning.problems import generate_problems
from skillcell.plugins import load_skills
from skillcell.skills.bundle import MANIFEST, load_bundle

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = sorted((ROOT / "cells").glob("*.yaml"))
# one with a free parameter
BUNDLE = ROOT / "plugins" / "skillcell_plugins" / "skills" / "scrabble_task1" / "Tr_St"
ARCHIVES = sorted(BUNDLE.glob("*.zip"))
SCALE = int(os.environ.get("SKILLCELL_FUZZ_SCALE", "1"))
TIMEOUT_S = 30            # one example taking longer is a hang
MEMORY = 2 * 2 ** 30      # address space an example may take beyond what the tests hold


def fuzz(examples: int):
    """Hypothesis settings for ``examples`` inputs (times the scale), without per-example
    deadlines: ``TIMEOUT_S`` bounds each, whatever the machine's load; no example database (an
    example stored before the seed files changed replays as flaky data generation); the same
    examples every run (random ones made CI fail now and then on Hypothesis's own "inconsistent
    data generation" in the GTN test, not on a reader)."""
    return settings(max_examples=examples * SCALE, deadline=None, database=None,
                    derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                           HealthCheck.function_scoped_fixture])


@pytest.fixture(scope="module", autouse=True)
def bounded_memory() -> Iterator[None]:
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    status = Path("/proc/self/status").read_text()
    in_use = int(next(line.split()[1] for line in status.splitlines()
                      if line.startswith("VmSize")))
    limit = in_use * 1024 + MEMORY
    resource.setrlimit(resource.RLIMIT_AS, (limit if hard == resource.RLIM_INFINITY
                                            else min(limit, hard), hard))
    yield
    resource.setrlimit(resource.RLIMIT_AS, (soft, hard))


@contextlib.contextmanager
def time_limit(seconds: float) -> Iterator[None]:
    def hang(*_: Any) -> None:
        raise TimeoutError(f"a reader took more than {seconds} s")
    previous = signal.signal(signal.SIGALRM, hang)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def read_or_refuse(read: Callable[[], Any], named: Path) -> Any:
    """What ``read`` returns, or None if it refused with a one-line error naming ``named``."""
    with time_limit(TIMEOUT_S):
        try:
            return read()
        except SkillcellError as e:
            text = str(e)
            assert "\n" not in text and str(named) in text, text
            return None


# -- mutations ------------------------------------------------------------------------------------
PLACE = "\x00place\x00"   # stands in for a snippet of text in a dumped document
DEEP = "[" * 3000 + "]" * 3000   # beyond json's and PyYAML's recursion
SNIPPETS = ["NaN", "Infinity", "-Infinity", "1e999", "-1e400", "9" * 5000, str(2 ** 64),
            "-" + "9" * 30, DEEP, "[" * 70 + "]" * 70, '{"a": ' * 70 + "1" + "}" * 70,
            '"Ghost"', '""', '"<ee>"', "null", "true", "[]", "{}", "0", "-1", "1.5", "1e300",
            "[1, 2, 3]", '[0, 0, 0, 0, 0, 0, 1]', '{"a": 1}', '["now", "Ghost"]']
YAML_SNIPPETS = [".nan", ".inf", "-.inf", "2024-02-30", "{1: 2}", "*nowhere", "!!binary aGk=",
                 "!!python/object:os.system {}", "&a [*a]", "{a: 1, a: 2}", "? [1]\n: 2"]


def paths(tree: Any) -> list[tuple]:
    """The path (keys and indices) of every value of a parsed document, the root first."""
    out, stack = [], [((), tree)]
    while stack:
        at, node = stack.pop()
        out.append(at)
        items = node.items() if isinstance(node, dict) else enumerate(node) \
            if isinstance(node, list) else ()
        stack.extend((at + (k,), v) for k, v in items)
    return out


def at(tree: Any, path: tuple) -> Any:
    for k in path:
        tree = tree[k]
    return tree


def flow(node: dict, duplicate: str, value: str) -> str:
    """``node`` as a JSON object with the key ``duplicate`` given once more (``value``)."""
    items = [f"{json.dumps(k)}: {json.dumps(v)}" for k, v in node.items()]
    return "{" + ", ".join([*items, f"{json.dumps(duplicate)}: {value}"]) + "}"


def mutated_tree(data: st.DataObject, tree: Any, where: list[tuple], snippets: list[str]) -> str:
    """The document ``tree`` (left unchanged) as JSON text with one value replaced by a hostile
    snippet, removed, or its mapping given one of its keys twice."""
    tree = pickle.loads(pickle.dumps(tree))
    path = where[data.draw(st.integers(0, len(where) - 1), label="value")]
    op = data.draw(st.sampled_from(["replace", "remove", "key twice", "scale"]), label="op")
    node = at(tree, path)
    snippet = data.draw(st.sampled_from(snippets), label="snippet")
    if op == "remove" and path:
        parent = at(tree, path[:-1])
        del parent[path[-1]]
        return json.dumps(tree)
    if op == "key twice" and isinstance(node, dict) and node:
        key = data.draw(st.sampled_from(sorted(node)), label="key")
        again = data.draw(st.sampled_from([json.dumps(node[key]), snippet]), label="again")
        text = flow(node, key, again)
    elif op == "scale" and isinstance(node, float | int) and not isinstance(node, bool):
        text = json.dumps(node * data.draw(st.sampled_from([-1, 0, 1e-9, 1e6, 1e300]), label="by"))
    else:
        text = snippet
    if not path:
        return text
    at(tree, path[:-1])[path[-1]] = PLACE
    return json.dumps(tree).replace(json.dumps(PLACE), text, 1)


def mutated_bytes(data: st.DataObject, blob: bytes) -> bytes:
    """``blob`` cut short and/or with a few bytes flipped."""
    blob = bytearray(blob)
    if data.draw(st.booleans(), label="cut"):
        blob = blob[:data.draw(st.integers(0, max(len(blob) - 1, 0)), label="length")]
    for _ in range(data.draw(st.integers(0, 8), label="flips")):
        if blob:
            blob[data.draw(st.integers(0, len(blob) - 1), label="at")] ^= \
                data.draw(st.integers(1, 255), label="xor")
    return bytes(blob)


class Seed:
    """A real file's bytes, its parsed tree and the paths of its values (found once)."""

    def __init__(self, blob: bytes, tree: Any) -> None:
        self.blob, self.tree, self.where = blob, tree, paths(tree)

    def mutated(self, data: st.DataObject, snippets: list[str] = SNIPPETS) -> bytes:
        if data.draw(st.integers(0, 3), label="bytes or tree") == 0:
            return mutated_bytes(data, self.blob)
        return mutated_tree(data, self.tree, self.where, snippets).encode()


# -- cell configs ---------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("fuzz")


@pytest.fixture(scope="module")
def configs() -> list[tuple[str, Seed]]:
    import yaml
    return [(p.read_text(encoding="utf-8"), Seed(p.read_bytes(), yaml.safe_load(p.read_text())))
            for p in CONFIGS]


def mutated_lines(data: st.DataObject, text: str) -> bytes:
    """The YAML ``text`` with a line given twice (a key twice, in block style), removed, or its
    value replaced by a snippet."""
    lines = text.splitlines()
    i = data.draw(st.integers(0, len(lines) - 1), label="line")
    op = data.draw(st.sampled_from(["twice", "remove", "value"]), label="line op")
    if op == "twice":
        lines.insert(i, lines[i])
    elif op == "remove":
        del lines[i]
    elif ": " in lines[i]:
        snippet = data.draw(st.sampled_from(SNIPPETS + YAML_SNIPPETS), label="snippet")
        lines[i] = lines[i].split(": ", 1)[0] + ": " + snippet
    return ("\n".join(lines) + "\n").encode()


@fuzz(100)
@given(data=st.data())
def test_cell_configs_load_or_are_refused_in_one_line(work, configs, data):
    text, seed = data.draw(st.sampled_from(configs), label="config")
    path = work / "cell.yaml"
    if data.draw(st.booleans(), label="lines"):
        path.write_bytes(mutated_lines(data, text))
    else:
        path.write_bytes(seed.mutated(data, SNIPPETS + YAML_SNIPPETS))
    read_or_refuse(lambda: load_cell(path), path)


# -- model archives -------------------------------------------------------------------------------
def members(path: Path) -> dict[str, bytes]:
    with zipfile.ZipFile(path) as z:
        return {n: z.read(n) for n in z.namelist()}


def zipped(content: dict[str, bytes]) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        for name, blob in content.items():
            z.writestr(name, blob)
    return buf.getvalue()


def npy(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, array, allow_pickle=False)
    return buf.getvalue()


def mutated_array(data: st.DataObject, blob: bytes) -> bytes:
    """An .npy file changed in a value, its shape, its type, or its header's claim."""
    array = np.load(io.BytesIO(blob))
    op = data.draw(st.sampled_from(["value", "shape", "dtype", "header", "bytes"]),
                   label="array op")
    if op == "value" and array.size:
        array = array.copy()
        array.flat[data.draw(st.integers(0, array.size - 1), label="element")] = data.draw(
            st.sampled_from([np.nan, np.inf, -np.inf, 1e308, -1e308, 0.0, -1.0, 1e-320]),
            label="to")
    elif op == "shape":
        array = array.reshape(-1)[:data.draw(st.integers(0, array.size), label="size")]
    elif op == "dtype":
        kind = data.draw(st.sampled_from(["int64", "float32", "bool", "complex128", "<U3", ">f8"]))
        with np.errstate(all="ignore"):   # -inf as an integer
            array = array.astype(kind)
    elif op == "header":
        shape = tuple(data.draw(st.lists(st.integers(0, 10 ** 6), max_size=4), label="claims"))
        buf = io.BytesIO()
        np.lib.format.write_array_header_1_0(
            buf, {"descr": array.dtype.str, "fortran_order": False, "shape": shape})
        return buf.getvalue() + array.tobytes()
    else:
        return mutated_bytes(data, blob)
    return npy(array)


@pytest.fixture(scope="module")
def archives() -> list[tuple[dict[str, bytes], Seed]]:
    out = []
    for p in ARCHIVES:
        content = members(p)
        out.append((content, Seed(content["manifest.json"], json.loads(content["manifest.json"]))))
    return out


def mutated_archive(data: st.DataObject, content: dict[str, bytes], manifest: Seed) -> bytes:
    """A model archive with its bytes, its manifest, or one array (its checksum mostly fixed, so
    that the reader looks inside) mutated."""
    op = data.draw(st.sampled_from(["bytes", "manifest", "array"]), label="archive op")
    content = dict(content)
    if op == "bytes":
        return mutated_bytes(data, zipped(content))
    if op == "manifest":
        content["manifest.json"] = manifest.mutated(data)
        return zipped(content)
    arrays = sorted(n for n in content if n.endswith(".npy"))
    name = data.draw(st.sampled_from(arrays), label="member")
    content[name] = mutated_array(data, content[name])
    if data.draw(st.integers(0, 9), label="fix checksum") > 0:
        tree = json.loads(content["manifest.json"])
        tree["arrays"][name[len("arrays/"):-len(".npy")]]["sha256"] = \
            hashlib.sha256(content[name]).hexdigest()
        content["manifest.json"] = json.dumps(tree).encode()
    return zipped(content)


@fuzz(1500)
@given(data=st.data())
def test_model_archives_load_or_are_refused_in_one_line(work, archives, data):
    content, manifest = data.draw(st.sampled_from(archives), label="archive")
    path = work / "model.zip"
    path.write_bytes(mutated_archive(data, content, manifest))
    read_or_refuse(lambda: load_model(path), path)


# -- skill bundles --------------------------------------------------------------------------------
@fuzz(300)
@given(data=st.data())
def test_skill_bundles_load_or_are_refused_in_one_line(work, archives, data):
    directory = work / "bundle"
    shutil.rmtree(directory, ignore_errors=True)
    shutil.copytree(BUNDLE, directory)
    manifest = directory / MANIFEST
    op = data.draw(st.sampled_from(["manifest", "model", "model unchecked", "missing"]),
                   label="op")
    if op == "manifest":
        tree = json.loads(manifest.read_text())
        manifest.write_bytes(Seed(manifest.read_bytes(), tree).mutated(data))
    elif op == "missing":
        gone = data.draw(st.sampled_from(sorted(os.listdir(directory))), label="file")
        (directory / gone).unlink()
    else:
        i = data.draw(st.integers(0, len(ARCHIVES) - 1), label="model")
        model = directory / ARCHIVES[i].name
        model.write_bytes(mutated_archive(data, *archives[i]))
        if op == "model":
            tree = json.loads(manifest.read_text())
            kind = next(k for k, m in tree["models"].items() if m["file"] == model.name)
            tree["models"][kind]["sha256"] = hashlib.sha256(model.read_bytes()).hexdigest()
            manifest.write_text(json.dumps(tree))
    read_or_refuse(lambda: load_bundle(directory), directory)


# -- plan datasets and GTN files ------------------------------------------------------------------
@pytest.fixture(scope="module")
def planned():
    """Task 1's cell, a plan dataset of four problems from its shipped bundles, and the seeds
    of the dataset and of the GTN learned from it."""
    cell = load_cell(ROOT / "cells" / "scrabble-task1.yaml")
    bundles = load_skills(cell)
    problems = generate_problems(cell, "training", 4, seed=3)
    dataset, _ = generate(cell, bundles, problems, seed=3, jobs=1, progress=False, time_limit=10.0)
    gtn = learn_gtn(cell, dataset.plans)
    return cell, dataset, *(Seed(json.dumps(d).encode(), d) for d in (dataset.to_dict(),
                                                                     gtn.to_dict()))


@fuzz(600)
@given(data=st.data())
def test_plan_datasets_load_or_are_refused_in_one_line(work, planned, data):
    cell, _, seed, _ = planned
    path = work / "plans.json"
    path.write_bytes(seed.mutated(data))
    read_or_refuse(lambda: load_dataset(path, cell), path)


@fuzz(500)
@given(data=st.data())
def test_gtn_files_load_and_decide_or_are_refused_in_one_line(work, planned, data):
    cell, dataset, _, seed = planned
    path = work / "gtn.json"
    path.write_bytes(seed.mutated(data))
    loaded = read_or_refuse(lambda: load_gtn(path, cell), path)
    if loaded is not None:
        problem, plan = dataset.plans[0]
        with time_limit(TIMEOUT_S):
            loaded.decide(START, plan.initial, problem.goal)

