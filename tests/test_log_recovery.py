"""Recordings survive a crash: an execution log or a demonstration recording cut or damaged
anywhere replays (or is summarised) up to the damage, `skillcell log repair` rewrites it whole,
and no byte of it makes a reader raise anything but a one-line SkillcellError.

Each cut is first shown to defeat the footer-needing reader (the defect: `replay` refused such
files as "damaged or cut"), then recovered. Logs are recorded from a real zenoh session on
loopback (its own OS-chosen port)."""

from __future__ import annotations

import json
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh
import zstandard
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.data_stream import RecordBuilder
from mcap.reader import make_reader
from mcap.records import Chunk, Header

from skillcell.bus.keys import Keys
from skillcell.bus.log import PROFILE, BusRecorder, replay
from skillcell.cli import main
from skillcell.demonstrations import read_demonstrations, read_meta, summarize
from skillcell.errors import SkillcellError
from skillcell.mcapfiles import MAGIC, MAX_CHUNK, REPAIRED, repair

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "cells" / "demos" / "scrabble-task1.mcap"
CELL = "cut"
KEYS = Keys(CELL)
MESSAGES = 1200   # events published into the recorded log, 1 ms apart: several chunks


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _session(listen: str | None = None, connect: str | None = None) -> zenoh.Session:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps([listen] if listen else []))
    conf.insert_json5("connect/endpoints", json.dumps([connect] if connect else []))
    return zenoh.open(conf)


def _publish(session: zenoh.Session, n: int) -> None:
    """``n`` events, numbered, alternating between two keys (two channels, one schema), once a
    subscriber (the recorder) is there."""
    pubs = [session.declare_publisher(KEYS.event(k)) for k in ("tick", "tock")]
    _until(lambda: all(p.matching_status.matching for p in pubs))
    for i in range(n):
        pubs[i % 2].put(json.dumps({"kind": "tick", "time": time.time(), "reason": f"{i:06d}"}))
        time.sleep(0.001)
    for p in pubs:
        p.undeclare()


def _until(ok, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while not ok():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.05)


def _recovered(path: Path) -> int:
    return replay(path, lambda *_: None, speed=0)[0] if path.stat().st_size > 100 else 0


@pytest.fixture(scope="module")
def bus_log(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("log") / "bus.mcap"
    with _session(listen=f"tcp/127.0.0.1:{_port()}") as session:
        recorder = BusRecorder(session, CELL, path)
        _publish(session, MESSAGES)
        time.sleep(0.3)
        recorder.close()
    assert recorder.written == MESSAGES
    return path


def _messages(path: Path) -> list[tuple[str, int, bytes]]:
    """(key, log time, payload) of every message, by the footer-needing reader."""
    with open(path, "rb") as f:
        return [(c.topic, m.log_time, m.data) for _, c, m in make_reader(f).iter_messages()]


def _footer_reader_refuses(path: Path) -> bool:
    try:
        _messages(path)
    except Exception:   # noqa: BLE001 - whatever it raises: it cannot read the file
        return True
    return False


def _cuts(path: Path) -> dict[str, tuple[int, int]]:
    """Name -> (offset, log time of the last message in a whole chunk before it)."""
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    chunks, size = summary.chunk_indexes, path.stat().st_size
    assert len(chunks) >= 4, "the log should have several chunks"
    mid = chunks[len(chunks) // 2]
    before = chunks[len(chunks) // 2 - 1].message_end_time
    last = chunks[-1].message_end_time
    return {"mid-chunk": (mid.chunk_start_offset + mid.chunk_length // 2, before),
            "chunk start": (mid.chunk_start_offset, before),
            "first chunk": (chunks[0].chunk_start_offset + 20, -1),
            "before the footer": (size - 8 - 29, last),
            "in the summary": (size - 200, last)}


def _cut(src: Path, dst: Path, offset: int) -> Path:
    dst.write_bytes(src.read_bytes()[:offset])
    return dst


@pytest.mark.parametrize("where", ["mid-chunk", "chunk start", "first chunk", "before the footer",
                                   "in the summary"])
def test_a_cut_log_replays_every_complete_message(tmp_path, bus_log, where, capsys):
    offset, until = _cuts(bus_log)[where]
    cut = _cut(bus_log, tmp_path / "cut.mcap", offset)
    assert _footer_reader_refuses(cut)   # the defect: the old replay read it this way
    expected = [m for m in _messages(bus_log) if m[1] <= until]
    got = []
    sent, recovery = replay(cut, lambda key, data: got.append((key, data)), speed=0)
    assert got == [(k, d) for k, _, d in expected] and sent == len(expected)
    assert recovery.damage is not None and recovery.messages == len(expected)
    assert main(["replay", str(cut), "--print", "--speed", "0"]) == 0
    out, err = capsys.readouterr()
    assert len(out.splitlines()) == len(expected)
    assert f"{cut}: cut or damaged at byte " in err
    assert f"recovered {len(expected)} messages" in err


@pytest.mark.parametrize("where", ["mid-chunk", "before the footer"])
def test_log_repair_writes_a_whole_log_with_the_same_messages(tmp_path, bus_log, where, capsys):
    offset, until = _cuts(bus_log)[where]
    cut = _cut(bus_log, tmp_path / "cut.mcap", offset)
    expected = [m for m in _messages(bus_log) if m[1] <= until]
    assert main(["log", "repair", str(cut)]) == 0
    out = tmp_path / "cut.repaired.mcap"
    assert f"recovered {len(expected)} messages" in capsys.readouterr().out
    assert cut.stat().st_size == offset   # the original is left as it was
    assert _messages(out) == expected
    with open(out, "rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == PROFILE
        summary = reader.get_summary()
        assert summary.statistics.message_count == len(expected)
        topics = {c.topic for c in summary.channels.values()}
        assert topics == {KEYS.event("tick"), KEYS.event("tock")}
        assert {s.name for s in summary.schemas.values()} == {"skillcell.bus-event"}
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert meta["skillcell"]["cell"] == CELL and str(cut) == meta[REPAIRED]["source"]
    sent, recovery = replay(out, lambda *_: None, speed=0)
    assert sent == len(expected) and recovery.damage is None


def test_log_repair_in_place_and_its_refusals(tmp_path, bus_log):
    offset, until = _cuts(bus_log)["mid-chunk"]
    cut = _cut(bus_log, tmp_path / "cut.mcap", offset)
    expected = [m for m in _messages(bus_log) if m[1] <= until]
    assert main(["log", "repair", str(cut), "--out", str(cut)]) == 2   # would overwrite it
    assert cut.stat().st_size == offset
    assert main(["log", "repair", str(cut), "--in-place"]) == 0
    assert _messages(cut) == expected and [p.name for p in tmp_path.iterdir()] == ["cut.mcap"]


def test_a_recorder_killed_with_sigkill_leaves_a_log_that_replays_whole_chunks(tmp_path):
    """A recorder process killed with SIGKILL, its last chunk on disk: every message."""
    endpoint, path = f"tcp/127.0.0.1:{_port()}", tmp_path / "killed.mcap"
    child = ("import sys, time, test_log_recovery as t\n"
             "from skillcell.bus.log import BusRecorder\n"
             "s = t._session(connect=sys.argv[1]); BusRecorder(s, t.CELL, sys.argv[2])\n"
             "print('ready', flush=True); time.sleep(600)\n")
    with _session(listen=endpoint) as session:
        with subprocess.Popen([sys.executable, "-c", child, endpoint, str(path)], text=True,
                              cwd=Path(__file__).parent, stdout=subprocess.PIPE) as proc:
            try:
                assert proc.stdout.readline().strip() == "ready"
                _publish(session, 400)
                _until(lambda: _recovered(path) == 400)   # on disk within a flush (FLUSH_S)
            finally:
                proc.send_signal(signal.SIGKILL)
    assert _footer_reader_refuses(path)
    got = []
    sent, recovery = replay(path, lambda _, data: got.append(json.loads(data)["reason"]), speed=0)
    assert got == [f"{i:06d}" for i in range(400)] and sent == 400 and recovery.damage is not None
    out, _ = repair(path)
    assert [json.loads(d)["reason"] for _, _, d in _messages(out)] == got


def test_a_log_cut_inside_its_header_or_no_mcap_at_all_is_refused(tmp_path, bus_log, capsys):
    for name, data in [("header.mcap", bus_log.read_bytes()[:20]), ("magic.mcap", b"\x89MCA"),
                       ("empty.mcap", b""), ("text.mcap", b"not a log\n" * 10)]:
        bad = tmp_path / name
        bad.write_bytes(data)
        for command in (["replay", str(bad), "--print"], ["log", "repair", str(bad)]):
            assert main(command) == 2
            err = capsys.readouterr().err
            assert err.startswith(f"skillcell: error: {bad}: ") and err.count("\n") == 1, err
    assert main(["replay", str(SHIPPED), "--print"]) == 2   # a recording, not a bus log
    assert "not a skillcell bus log (MCAP profile ''" in capsys.readouterr().err


def _patched(src: Path, dst: Path, offset: int, data: bytes) -> Path:
    raw = bytearray(src.read_bytes())
    raw[offset:offset + len(data)] = data
    dst.write_bytes(bytes(raw))
    return dst


def test_damaged_chunks_and_lying_lengths_give_the_messages_before(tmp_path, bus_log):
    with open(bus_log, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    k = len(chunks) // 2
    c, until = chunks[k], chunks[k - 1].message_end_time
    expected = len([m for m in _messages(bus_log) if m[1] <= until])
    # record header: opcode (1), length (8); chunk: start, end time (8, 8), uncompressed size (8)
    damaged = {"flipped": (c.chunk_start_offset + c.chunk_length - 40, b"\xff\x00\xff"),
               "huge record": (c.chunk_start_offset + 1, (1 << 62).to_bytes(8, "little")),
               "huge chunk": (c.chunk_start_offset + 25, (MAX_CHUNK + 1).to_bytes(8, "little"))}
    for name, (offset, data) in damaged.items():
        bad = _patched(bus_log, tmp_path / f"{name}.mcap", offset, data)
        sent, recovery = replay(bad, lambda *_: None, speed=0)
        assert sent == expected and recovery.end == c.chunk_start_offset, name
        out, _ = repair(bad)
        assert len(_messages(out)) == expected, name


def test_a_chunk_whose_zstd_frame_claims_a_huge_size_is_not_decompressed(tmp_path):
    """zstandard allocates what a frame header claims: 512 GiB here, a MemoryError unchecked."""
    frame = zstandard.compress(b"x" * 1000)
    assert frame[4] == 0x60   # frame header: single segment, a 2-byte content size
    forged = frame[:4] + b"\xe0" + (1 << 39).to_bytes(8, "little") + frame[7:]   # an 8-byte one
    records = RecordBuilder()
    Header(PROFILE, "forged").write(records)
    Chunk(message_start_time=0, message_end_time=0, uncompressed_size=1000, uncompressed_crc=0,
          compression="zstd", data=forged).write(records)
    path = tmp_path / "forged.mcap"
    path.write_bytes(MAGIC + records.end())
    sent, recovery = replay(path, lambda *_: None, speed=0)
    assert sent == 0 and f"claims {1 << 39} bytes uncompressed" in recovery.damage


def test_a_cut_demonstration_recording_is_summarised_and_repaired(tmp_path, capsys):
    with open(SHIPPED, "rb") as f:
        summary = make_reader(f).get_summary()
    chunks, size = summary.chunk_indexes, SHIPPED.stat().st_size
    whole = read_demonstrations(SHIPPED)
    mid = chunks[70]
    for offset, complete in [(mid.chunk_start_offset + mid.chunk_length // 2, 70),
                             (size - 8 - 29, len(whole))]:
        cut = _cut(SHIPPED, tmp_path / f"cut-{offset}.mcap", offset)
        assert _footer_reader_refuses(cut)
        with pytest.raises(SkillcellError, match=f"corrupt after {complete} complete"):
            read_demonstrations(cut)   # learning takes whole recordings only
        s = summarize(cut)
        assert s["demonstrations"] == complete and s["recovered"]["bytes"] <= offset
        assert main(["demos", "show", str(cut)]) == 0
        assert f"{complete} " in capsys.readouterr().out
        out, recovery = repair(cut)
        assert _messages(out) == _messages(SHIPPED)[:recovery.messages]   # read whole
        assert summarize(out)["demonstrations"] == complete
    # before the footer the metadata record survives: the repaired file is learnable again
    repaired = read_demonstrations(out)
    assert [(d.skill, d.seed, d.t.tolist()) for d in repaired] == \
        [(d.skill, d.seed, d.t.tolist()) for d in whole]
    assert summarize(out)["cell"] == "scrabble-task1"


def test_a_demonstration_recording_cut_inside_its_header_is_refused(tmp_path, capsys):
    cut = _cut(SHIPPED, tmp_path / "header.mcap", 30)
    assert main(["demos", "show", str(cut)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"skillcell: error: {cut}: recording is truncated or corrupt after 0 ")
    assert err.count("\n") == 1


@pytest.fixture(scope="module")
def small_recording(tmp_path_factory) -> Path:
    """The first three demonstrations of the shipped recording, repaired into a file."""
    with open(SHIPPED, "rb") as f:
        third = make_reader(f).get_summary().chunk_indexes[3].chunk_start_offset
    tmp = tmp_path_factory.mktemp("small")
    return repair(_cut(SHIPPED, tmp / "cut.mcap", third), tmp / "small.mcap")[0]


def _read_all_ways(path: Path, tmp: Path) -> None:
    """Every reader of a file: replay, demos show, learning's readers, repair."""
    for read in (lambda: replay(path, lambda *_: None, speed=0), lambda: summarize(path),
                 lambda: read_demonstrations(path), lambda: read_meta(path),
                 lambda: repair(path, tmp / "out.mcap")):
        try:
            read()
        except SkillcellError as e:
            assert "\n" not in str(e) and str(path) in str(e)


@settings(max_examples=40, deadline=None)
@given(data=st.data(), flip=st.booleans())
def test_no_cut_or_flipped_byte_raises_anything_but_a_skillcell_error(
        tmp_path_factory, bus_log, small_recording, data, flip):
    src = data.draw(st.sampled_from([bus_log, small_recording]))
    raw = bytearray(src.read_bytes())
    at = data.draw(st.integers(0, len(raw) - 1))
    if flip:
        raw[at] ^= data.draw(st.integers(1, 255))
    else:
        del raw[at:]
    tmp = tmp_path_factory.mktemp("fuzz")
    path = tmp / "bad.mcap"
    path.write_bytes(bytes(raw))
    _read_all_ways(path, tmp)
    shutil.rmtree(tmp)
