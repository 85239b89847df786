"""Demonstration recordings: exact round trips, reproducible bytes, and clear refusals of bad files."""

from __future__ import annotations

import json

import numpy as np
import pytest
from mcap.reader import SeekingReader
from mcap.writer import Writer

from skillcell.cli import main
from skillcell.demonstrations import (
    FORMAT,
    FORMAT_VERSION,
    Demonstration,
    DemonstrationWriter,
    read_demonstrations,
    read_meta,
    summarize,
)
from skillcell.errors import SkillcellError
from skillcell.schema import schema

OBJECTS = ("tile_a", "tile_b", "rack")
FIELDS = ("t", "ee", "gripper", "grasped", "joints")


def _poses(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 7) random poses with unit quaternions."""
    q = rng.normal(size=(n, 4))
    return np.c_[rng.uniform(-1, 1, (n, 3)), q / np.linalg.norm(q, axis=1, keepdims=True)]


def _demo(rng: np.random.Generator, skill: str, index: int, samples: int) -> Demonstration:
    t = np.r_[0.0, np.cumsum(rng.uniform(0.05, 0.15, samples - 1))]
    objects = OBJECTS[:2] if skill == "pick" else OBJECTS[1:]
    free = ("target",) if skill == "place" else ()
    frames = dict(zip(("robot", *objects, *free), _poses(rng, 1 + len(objects) + len(free)), strict=True))
    return Demonstration(
        skill=skill, index=index, objects=objects, frames=frames, free=free, t=t,
        ee=_poses(rng, samples), gripper=rng.uniform(0, 0.08, samples),
        gripper_command=rng.uniform(0, 0.08, samples),
        grasped=rng.uniform(size=samples) < 0.5, joints=rng.uniform(-2, 2, (samples, 7)),
        poses={o: _poses(rng, samples) for o in OBJECTS}, seed=int(rng.integers(1000)))


@pytest.fixture(scope="module")
def demos() -> list[Demonstration]:
    rng = np.random.default_rng(7)
    return [_demo(rng, ("pick", "place")[i % 2], i, 8 + i) for i in range(5)]


def _write(path, demos, *, meta=None) -> None:
    with DemonstrationWriter(path, cell="table", meta={"seed": 7} if meta is None else meta) as w:
        for d in demos:
            w.write(d)
        w.discard("pick", "grasp failed")
        w.discard("pick", "grasp failed")
        w.discard("place", "timeout")


@pytest.fixture(scope="module")
def recording(tmp_path_factory, demos):
    path = tmp_path_factory.mktemp("rec") / "demos.mcap"
    _write(path, demos)
    return path


def _assert_same(a: Demonstration, b: Demonstration) -> None:
    assert (a.skill, a.index, a.objects, a.free, a.seed) == (b.skill, b.index, b.objects, b.free, b.seed)
    for name in FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and np.array_equal(x, y), name
    for mine, theirs in ((a.frames, b.frames), (a.poses, b.poses)):
        assert list(mine) == list(theirs)
        assert all(np.array_equal(mine[k], theirs[k]) for k in mine)


def test_round_trip_is_exact(recording, demos):
    back = read_demonstrations(recording)
    assert len(back) == len(demos)
    for a, b in zip(demos, back, strict=True):
        _assert_same(a, b)


def test_skill_filter_keeps_file_order(recording, demos):
    place = read_demonstrations(recording, skill="place")
    assert [d.index for d in place] == [1, 3]
    _assert_same(place[1], demos[3])
    assert read_demonstrations(recording, skill="stack") == []


def test_metadata_and_layout(recording):
    meta = read_meta(recording)
    assert meta["format"] == FORMAT and meta["format_version"] == FORMAT_VERSION and meta["cell"] == "table"
    assert meta["meta"] == {"seed": 7}
    assert meta["discarded"] == {"pick": {"grasp failed": 2}, "place": {"timeout": 1}}
    with open(recording, "rb") as f:
        reader = SeekingReader(f)
        summary = reader.get_summary()
        assert len(summary.chunk_indexes) == 5     # one chunk per demonstration
        topics = {c.topic: (c.message_encoding, summary.schemas[c.schema_id])
                  for c in summary.channels.values()}
        assert topics["/demo"][0] == "json" and topics["/demo"][1].encoding == "jsonschema"
        assert json.loads(topics["/state"][1].data) == schema("demo-state")
        times = {"/demo": [], "/state": []}
        for _, channel, message in reader.iter_messages(log_time_order=False):
            times[channel.topic].append(message.log_time)
    everything = sorted(times["/demo"] + times["/state"])
    assert times["/demo"][0] == 0 and everything == sorted(everything)
    assert np.all(np.diff(times["/demo"]) > 1_000_000_000)   # 1 s between demonstrations


def test_same_demonstrations_give_the_same_bytes(tmp_path, demos, recording):
    _write(tmp_path / "again.mcap", demos)
    assert (tmp_path / "again.mcap").read_bytes() == recording.read_bytes()


def test_failure_inside_the_block_leaves_no_file(tmp_path, demos):
    path = tmp_path / "demos.mcap"
    with pytest.raises(RuntimeError), DemonstrationWriter(path, cell="table", meta={}) as w:
        w.write(demos[0])
        raise RuntimeError("the simulator crashed")
    assert list(tmp_path.iterdir()) == []
    path.write_bytes(b"an older recording")
    with pytest.raises(SkillcellError, match="sample times must increase"), \
            DemonstrationWriter(path, cell="table", meta={}) as w:
        w.write(demos[0])
        bad = demos[1]
        w.write(Demonstration(**{**vars(bad), "t": bad.t[::-1]}))
    assert list(tmp_path.iterdir()) == [path] and path.read_bytes() == b"an older recording"


def test_writer_refuses_what_the_reader_would(tmp_path, demos):
    path = tmp_path / "demos.mcap"
    d = demos[0]
    cases = [
        ({"index": 3}, "/demo/0/index", "expected index 0"),
        ({"ee": d.ee[:, :6]}, "/state/0/ee", "at least 7 items"),
        ({"gripper": d.gripper[:-1]}, "/demo/0", "gripper has 7 samples, t has 8"),
        ({"joints": np.where(d.joints > 1, np.nan, d.joints)}, "/state/", "finite"),
        ({"free": ("goal",)}, "/demo/0/frames", "'goal' has no task-parameter frame"),
    ]
    for change, field, message in cases:
        with pytest.raises(SkillcellError, match=message) as info, \
                DemonstrationWriter(path, cell="table", meta={}) as w:
            w.write(Demonstration(**{**vars(d), **change}))
        assert info.value.path == str(path) and info.value.field.startswith(field)
    with pytest.raises(SkillcellError, match="meta must be plain JSON"):
        DemonstrationWriter(path, cell="table", meta={"seed": np.int64(1)})
    assert list(tmp_path.iterdir()) == []


def _cuts(recording) -> list[tuple[int, int]]:
    """(offset, complete demonstrations before it): mid-chunk, between chunks, before the footer."""
    with open(recording, "rb") as f:
        chunks = SeekingReader(f).get_summary().chunk_indexes
    size = recording.stat().st_size
    cuts = [(8, 0), (size - 8 - 29, 5), (size - 3, 5)]   # after the magic; before the footer; in the magic
    for k in (0, 2, 4):
        c = chunks[k]
        cuts += [(c.chunk_start_offset + c.chunk_length // 2, k), (c.chunk_start_offset, k)]
    return cuts


def test_a_cut_file_is_refused_saying_how_much_is_readable(tmp_path, recording):
    data = recording.read_bytes()
    for offset, complete in _cuts(recording):
        cut = tmp_path / f"cut-{offset}.mcap"
        cut.write_bytes(data[:offset])
        for read in (read_demonstrations, read_meta):
            with pytest.raises(SkillcellError) as info:
                read(cut)
            assert str(cut) in str(info.value)
            plural = "" if complete == 1 else "s"
            assert f"truncated or corrupt after {complete} complete demonstration{plural} (" \
                in str(info.value), offset


def test_a_damaged_chunk_is_refused(tmp_path, recording):
    data = bytearray(recording.read_bytes())
    with open(recording, "rb") as f:
        c = SeekingReader(f).get_summary().chunk_indexes[3]
    data[c.chunk_start_offset + c.chunk_length - 10] ^= 0x40
    bad = tmp_path / "flipped.mcap"
    bad.write_bytes(bytes(data))
    with pytest.raises(SkillcellError, match="truncated or corrupt after 3 complete"):
        read_demonstrations(bad)


@pytest.mark.parametrize(("content", "message"), [
    (b"", "truncated or corrupt after 0 complete demonstrations"),
    (b"PK\x03\x04 a zip, not a recording", "not an MCAP file"),
    (b"\x89MCAP0\r\n" + bytes(range(256)) * 4, "truncated or corrupt after 0"),
])
def test_garbage_is_refused(tmp_path, content, message):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(content)
    with pytest.raises(SkillcellError, match=message) as info:
        read_demonstrations(bad)
    assert info.value.path == str(bad)
    with pytest.raises(SkillcellError, match="no such demonstration recording"):
        read_meta(tmp_path / "missing.mcap")


def _raw(path, infos: list[dict], states: list[dict], metadata: dict[str, str] | None) -> None:
    """A recording written message by message with the bare MCAP writer, to make bad ones."""
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        ids = {t: w.register_channel(t, "json", w.register_schema(n, "jsonschema", b"{}"))
               for t, n in (("/demo", "demo-info"), ("/state", "demo-state"))}
        for topic, messages in (("/demo", infos), ("/state", states)):
            for m in messages:
                w.add_message(ids[topic], 0, json.dumps(m).encode(), 0)
        if metadata is not None:
            w.add_metadata("skillcell", metadata)
        w.finish()


INFO = {"skill": "pick", "index": 0, "objects": ["tile_a"], "seed": 1, "samples": 2, "duration": 0.1,
        "frames": {"robot": [0, 0, 0, 0, 0, 0, 1], "tile_a": [0.5, 0, 0, 0, 0, 0, 1]}, "free": []}
STATE = {"demo": 0, "t": 0.0, "ee": [0.3, 0, 0.4, 1, 0, 0, 0], "gripper": 0.08, "gripper_command": 0.08,
         "grasped": False,
         "joints": [0.0] * 7, "poses": {"tile_a": [0.5, 0, 0, 0, 0, 0, 1]}}
META = {"format": FORMAT, "format_version": str(FORMAT_VERSION), "skillcell_version": "0.1.0",
        "cell": "table", "json": "{}", "discarded": "{}"}


@pytest.mark.parametrize(("infos", "states", "metadata", "field", "message"), [
    ([INFO], [STATE, STATE | {"t": 0.1}], META | {"format_version": "1"},
     "/metadata/skillcell/format_version", "format version 1 is not supported"),
    ([INFO], [STATE, STATE | {"t": 0.1}], META | {"format": "rosbag"}, "/metadata/skillcell/format",
     "not a skillcell demonstration recording"),
    ([INFO], [STATE, STATE | {"t": 0.1}], None, None, "no 'skillcell' metadata record"),
    ([INFO], [STATE, STATE | {"demo": 1}], META, "/state/1/demo", "sample of an unknown demonstration"),
    ([INFO], [STATE, STATE], META, "/demo/0", "sample times must increase"),
    ([INFO], [], META, "/demo/0/samples", "demonstration 0 has 0 of its 2 samples"),
    ([INFO | {"samples": 0}], [], META, "/demo/0/samples", "a number >= 1"),
    ([INFO], [STATE, STATE | {"t": 0.1, "ee": [0.3]}], META, "/state/1/ee", "at least 7 items"),
    ([INFO], [STATE, STATE | {"t": 0.1, "poses": {}}], META, "/state/1/poses", "other objects"),
    ([INFO | {"duration": 0.2}], [STATE, STATE | {"t": 0.1}], META, "/demo/0/duration", "duration"),
    ([INFO], [STATE, STATE | {"t": 0.1}], META | {"discarded": '{"pick": {"slip": -1}}'},
     "/metadata/skillcell/discarded/pick", "reason -> number"),
])
def test_inconsistent_recordings_are_refused_by_field(tmp_path, infos, states, metadata, field, message):
    path = tmp_path / "bad.mcap"
    _raw(path, infos, states, metadata)
    with pytest.raises(SkillcellError, match=message) as info:
        read_demonstrations(path)
    assert info.value.path == str(path) and info.value.field == field


def test_the_bare_writer_helper_makes_a_valid_recording(tmp_path):
    path = tmp_path / "ok.mcap"
    _raw(path, [INFO], [STATE, STATE | {"t": 0.1}], META)
    [d] = read_demonstrations(path)
    assert d.ee.shape == (2, 7) and d.frames["tile_a"][0] == 0.5 and read_meta(path)["cell"] == "table"


def test_summary(recording, demos):
    s = summarize(recording)
    assert (s["cell"], s["seed"], s["demonstrations"]) == ("table", 7, 5)
    pick = s["skills"]["pick"]
    durations = [d.t[-1] for d in demos if d.skill == "pick"]
    assert pick["demonstrations"] == 3 and pick["samples"] == 8 + 10 + 12
    assert pick["duration_s"] == {"min": min(durations), "median": np.median(durations),
                                  "max": max(durations)}
    assert pick["objects"] == ["tile_a", "tile_b"] and pick["free"] == []
    assert s["skills"]["place"]["free"] == ["target"]


def test_demos_show(recording, capsys):
    assert main(["demos", "show", str(recording)]) == 0
    text = capsys.readouterr().out
    assert "cell table, seed 7, 5 demonstrations" in text
    assert "pick: 3 demonstrations" in text and "place: 2 demonstrations" in text
    assert "objects: tile_b, rack; free: target" in text
    assert "discarded: pick 2 (grasp failed 2); place 1 (timeout 1)" in text
    assert main(["demos", "show", "--json", str(recording)]) == 0
    assert json.loads(capsys.readouterr().out) == json.loads(json.dumps(summarize(recording)))


def test_demos_show_of_a_cut_file_says_what_it_recovered(tmp_path, recording, capsys):
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(recording.read_bytes()[:-100])   # in the summary: every demonstration is there
    assert main(["demos", "show", str(cut)]) == 0
    out = capsys.readouterr().out
    assert "cell table, seed 7, 5 demonstrations" in out
    assert "cut or damaged at byte" in out and "only the summary is cut" in out
