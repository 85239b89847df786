"""Demonstration recordings: the skillcell demonstration format, version 2.

A recording is an MCAP file (zstd-compressed chunks, one per demonstration) with two channels
of JSON messages, their JSON Schemas embedded (encoding ``jsonschema``) so Foxglove opens it:

- ``/demo`` (``schemas/demo-info.schema.json``): one message per demonstration, logged at its
  start: skill, index, objects, task-parameter frames, free parameters, seed, number of samples
  and duration;
- ``/state`` (``schemas/demo-state.schema.json``): one message per sample: the demonstration's
  index, t, end-effector pose, finger gap and the gap last commanded, grasp flag, joint angles and
  every object's pose.

Log times are integer ns on the file's own clock: the first demonstration starts at 0, each
next one 1 s after the last sample of the one before, so the same demonstrations always give
the same bytes. On close the metadata record ``skillcell`` is written with the keys ``format``,
``format_version``, ``skillcell_version``, ``cell``, ``json`` (the writer's ``meta`` as JSON
text) and ``discarded`` (JSON text: skill -> reason -> number of discarded demonstrations).

:class:`Recorder` makes demonstrations from observed states, whoever moves the arm: the
scripted teleoperator (``tools/teleop.py``, in lock-step) and ``skillcell demos record`` (from
the bus, :mod:`skillcell.bus.demo_recorder`) both record through it.

:func:`read_demonstrations` validates every message against its schema and refuses, with a
:class:`~skillcell.errors.SkillcellError` naming the file and field, a file that is not MCAP,
of another format or version, truncated or corrupt (saying how many complete demonstrations
were readable), or whose messages are inconsistent; :func:`summarize` summarises what a cut
file holds (read as a stream, up to the cut). :class:`DemonstrationWriter` writes to a
temporary file and renames it when done, so no partial recording is ever left behind.
"""

from __future__ import annotations

import json
import math
import os
import secrets
import struct
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import zstandard
from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.records import Message, Metadata
from mcap.writer import CompressionType, Writer

from skillcell import __version__
from skillcell.errors import SkillcellError
from skillcell.mcapfiles import REPAIRED, McapStream, Recovery
from skillcell.schema import schema, validate
from skillcell.state import CellState

FORMAT = "skillcell-demonstrations"
FORMAT_VERSION = 2   # 2: the commanded finger gap of every sample
METADATA = "skillcell"
CHANNELS = {"/demo": "demo-info", "/state": "demo-state"}   # topic -> schema
GAP_NS = 1_000_000_000      # ns between the last sample of a demonstration and the next one
WHAT = "demonstration recording"
# what the mcap library's seeking reader raises on a damaged file (CRC, UTF-8: ValueErrors)
_CORRUPT = (McapError, struct.error, zstandard.ZstdError, ValueError)


@dataclass(frozen=True, eq=False)
class Demonstration:
    """One demonstration of a skill, as observed: T samples.

    skill : the skill demonstrated.
    index : running number of the demonstration in its file, from 0.
    objects : the objects involved; their poses at the start are task-parameter frames.
    frames : task-parameter frames at the start, name -> (7,) pose: ``"robot"`` (the robot
        base), each involved object and each free parameter.
    free : the names in ``frames`` that are free parameters (chosen, e.g. a translation target).
    t : (T,) s from the start of the demonstration, increasing.
    ee : (T, 7) end-effector pose.
    gripper : (T,) finger gap, m.
    gripper_command : (T,) finger gap last commanded, m (fingers closed on an object stop short).
    grasped : (T,) bool, the gripper reports that it holds something.
    joints : (T, 7) arm joint angles, rad.
    poses : object name -> (T, 7) pose, for every object in the cell.
    seed : the seed the demonstration was made with.
    """

    skill: str
    index: int
    objects: tuple[str, ...]
    frames: dict[str, np.ndarray]
    free: tuple[str, ...]
    t: np.ndarray
    ee: np.ndarray
    gripper: np.ndarray
    gripper_command: np.ndarray
    grasped: np.ndarray
    joints: np.ndarray
    poses: dict[str, np.ndarray]
    seed: int


@dataclass(frozen=True)
class Take:
    """What a demonstration starts from: the skill, its objects, task-parameter frames at the
    start (name -> (7,) pose), the names among them of free parameters, the seed."""

    skill: str
    objects: tuple[str, ...]
    frames: dict[str, np.ndarray]
    free: tuple[str, ...]
    seed: int


class Recorder:
    """Records one demonstration at a time: the state at the start, then one sample every
    ``every`` control cycles, at ``rate_hz`` samples per second."""

    def __init__(self, every: int, rate_hz: float) -> None:
        self.every, self.rate_hz = every, rate_hz
        self._take: Take | None = None
        self._samples: list[CellState] = []
        self._cycles = 0

    @property
    def recording(self) -> bool:
        return self._take is not None

    def start(self, take: Take, state: CellState) -> None:
        """Begin ``take`` at ``state`` (sample 0)."""
        self._take, self._samples, self._cycles = take, [state], 0

    def cycle(self, observe: Callable[[], CellState], cycles: int = 1) -> None:
        """``cycles`` control cycles have passed (1 by default); ``observe()`` gives the state
        now, called only when a sample is due."""
        if self._take is None:
            return
        before, self._cycles = self._cycles, self._cycles + cycles
        if self._cycles // self.every > before // self.every:
            self._samples.append(observe())

    def finish(self, index: int) -> Demonstration:
        """The demonstration recorded since :meth:`start`, numbered ``index`` in its file."""
        take, s = self._take, self._samples
        assert take is not None, "finish() without start()"
        self._take, self._samples = None, []
        return Demonstration(
            skill=take.skill, index=index, objects=take.objects, frames=take.frames,
            free=take.free, t=np.arange(len(s)) / self.rate_hz, ee=np.array([x.ee for x in s]),
            gripper=np.array([x.gripper for x in s]),
            gripper_command=np.array([x.gripper_command for x in s]),
            grasped=np.array([x.grasped for x in s]), joints=np.array([x.joints for x in s]),
            poses={name: np.array([x.objects[name] for x in s]) for name in s[0].objects},
            seed=take.seed)

    def discard(self) -> None:
        """Drop the demonstration under way."""
        self._take, self._samples = None, []


class DemonstrationWriter:
    """Writes a demonstration recording; use it as a context manager.

    The file appears at ``path`` (replacing any) only when the ``with`` block ends without an
    exception; until then it is a hidden temporary file in the same folder.

    Parameters
    ----------
    path : the MCAP file to write.
    cell : name of the cell the demonstrations were made in.
    meta : JSON provenance (seed, settings), stored as given.
    """

    def __init__(self, path: str | Path, *, cell: str, meta: dict[str, Any]) -> None:
        self.path = Path(path)
        try:
            self._meta = json.dumps(meta, sort_keys=True, allow_nan=False)
        except (TypeError, ValueError) as e:
            raise SkillcellError(f"meta must be plain JSON (no NaN, no NumPy values): {e}",
                                 path=self.path, field=f"/metadata/{METADATA}/json") from None
        self._cell = cell
        self._discarded: dict[str, dict[str, int]] = {}
        self._demos = 0       # demonstrations written
        self._states = 0      # /state messages written
        self._clock = 0       # ns, log time the next demonstration starts at
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._tmp = self.path.parent / f".{self.path.name}.{secrets.token_hex(8)}.tmp"
        # created like any new file (mode 0666 less the umask), unlike mkstemp's 0600
        self._file = os.fdopen(os.open(self._tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666), "wb")
        try:
            self._mcap = Writer(self._file, compression=CompressionType.ZSTD, enable_data_crcs=True)
            self._mcap.start()
            self._channels = {}
            for topic, name in CHANNELS.items():
                schema_id = self._mcap.register_schema(f"skillcell.{name}", "jsonschema",
                                                       json.dumps(schema(name)).encode())
                self._channels[topic] = self._mcap.register_channel(topic, "json", schema_id)
        except BaseException:
            self._abort()
            raise

    def __enter__(self) -> DemonstrationWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, *_: object) -> None:
        if exc_type is None:
            self.close()
        else:
            self._abort()

    def write(self, demo: Demonstration) -> None:
        """Append ``demo``, whose ``index`` must be the number of demonstrations written before.

        It is checked as :func:`read_demonstrations` would check it; nothing of a refused
        demonstration is written."""
        k, field = self._demos, f"/demo/{self._demos}"
        if demo.index != k:
            raise SkillcellError(f"expected index {k}, the running number of the demonstration in "
                                 "its file", path=self.path, field=f"{field}/index", value=demo.index)
        _check(demo, self.path, field)
        t = np.asarray(demo.t, float)
        info = {"skill": demo.skill, "index": k, "objects": list(demo.objects),
                "frames": {name: np.asarray(p, float).tolist() for name, p in demo.frames.items()},
                "free": list(demo.free), "seed": demo.seed, "samples": len(t),
                "duration": float(t[-1])}
        messages = [("/demo", self._clock, _encode(info, "demo-info", self.path, field))]
        ee, joints = np.asarray(demo.ee, float).tolist(), np.asarray(demo.joints, float).tolist()
        gripper, grasped = np.asarray(demo.gripper, float).tolist(), np.asarray(demo.grasped, bool).tolist()
        command = np.asarray(demo.gripper_command, float).tolist()
        poses = {name: np.asarray(p, float).tolist() for name, p in demo.poses.items()}
        for i, ti in enumerate(t.tolist()):
            state = {"demo": k, "t": ti, "ee": ee[i], "gripper": gripper[i],
                     "gripper_command": command[i], "grasped": grasped[i],
                     "joints": joints[i], "poses": {name: p[i] for name, p in poses.items()}}
            messages.append(("/state", self._clock + round(ti * 1e9),
                             _encode(state, "demo-state", self.path, f"/state/{self._states + i}")))
        for topic, log_time, data in messages:
            self._mcap.add_message(self._channels[topic], log_time, data, log_time)
        self._mcap.flush()    # one chunk per demonstration: a cut file keeps the ones before
        self._demos += 1
        self._states += len(t)
        self._clock = messages[-1][1] + GAP_NS

    def discard(self, skill: str, reason: str) -> None:
        """Count one demonstration of ``skill`` that was discarded because of ``reason``."""
        counts = self._discarded.setdefault(skill, {})
        counts[reason] = counts.get(reason, 0) + 1

    def close(self) -> None:
        """Write the metadata record and the summary, and move the file into place."""
        try:
            self._mcap.add_metadata(METADATA, {
                "format": FORMAT, "format_version": str(FORMAT_VERSION),
                "skillcell_version": __version__, "cell": self._cell, "json": self._meta,
                "discarded": json.dumps(self._discarded, sort_keys=True)})
            self._mcap.finish()
            self._file.flush()
            os.fsync(self._file.fileno())
            self._file.close()
            os.replace(self._tmp, self.path)
        except BaseException:
            self._abort()
            raise
        dir_fd = os.open(self.path.parent, os.O_RDONLY)
        try:
            os.fsync(dir_fd)  # the rename itself survives a power cut
        finally:
            os.close(dir_fd)

    def _abort(self) -> None:
        self._file.close()
        self._tmp.unlink(missing_ok=True)


def read_demonstrations(path: str | Path, *, skill: str | None = None) -> list[Demonstration]:
    """The demonstrations in the recording ``path`` in file order, only those of ``skill`` if
    given (an empty list if there are none). Every message is checked, whatever ``skill``."""
    return _read(Path(path), skill).demos


def read_meta(path: str | Path) -> dict[str, Any]:
    """The metadata of a recording: ``format``, ``format_version``, ``skillcell_version``,
    ``cell``, ``meta`` (the writer's) and ``discarded`` (skill -> reason -> count).

    Reads only the metadata record when the file has a summary; else (a cut file, for one) the
    whole stream, which says what is wrong."""
    path = Path(path)
    McapStream(path, WHAT).close()   # refuses what is no MCAP file at all
    try:
        with open(path, "rb") as f:
            reader = SeekingReader(f, validate_crcs=True)
            records = [] if reader.get_summary() is None else \
                [m.metadata for m in reader.iter_metadata() if m.name == METADATA]
    except (*_CORRUPT, OSError):   # OSError: a file shorter than a footer cannot seek to it
        records = []                # the full read below says what is wrong
    return _meta(path, records[0]) if records else _read(path, None).meta


def summarize(path: str | Path) -> dict[str, Any]:
    """What ``skillcell demos show`` prints, as JSON-ready data: cell, seed (the writer's
    ``meta["seed"]``, None if absent), and per skill the number of demonstrations, their
    duration min/median/max in s, samples, objects and free parameters; plus the discarded
    demonstrations (skill -> reason -> count). Of a cut or damaged file, the complete
    demonstrations before the damage, ``recovered`` saying how much that was (``None`` for a
    whole file), and the metadata ``None`` if it is cut off (it is written last); of a file
    repaired from a cut one, ``repaired`` says what was recovered then (else ``None``)."""
    meta, demos, recovery, repaired = _read(Path(path), None, recover=True)
    skills: dict[str, dict[str, Any]] = {}
    for skill in dict.fromkeys(d.skill for d in demos):
        of = [d for d in demos if d.skill == skill]
        durations = [float(d.t[-1]) for d in of]
        skills[skill] = {
            "demonstrations": len(of),
            "duration_s": {"min": min(durations), "median": float(np.median(durations)),
                           "max": max(durations)},
            "samples": sum(len(d.t) for d in of),
            "objects": list(dict.fromkeys(o for d in of for o in d.objects)),
            "free": list(dict.fromkeys(f for d in of for f in d.free))}
    known = meta or dict.fromkeys(("cell", "format_version", "skillcell_version", "discarded"),
                                  None) | {"meta": {}}
    recovered = None if recovery.damage is None else {
        "damage": recovery.damage, "bytes": recovery.end, "of_bytes": recovery.size,
        "messages": recovery.messages, "span_s": recovery.span_s, "line": recovery.describe()}
    return {"file": str(path), "cell": known["cell"], "seed": known["meta"].get("seed"),
            "format_version": known["format_version"],
            "skillcell_version": known["skillcell_version"], "demonstrations": len(demos),
            "skills": skills, "discarded": known["discarded"], "recovered": recovered,
            "repaired": repaired}


def _check(demo: Demonstration, path: Path, field: str) -> None:
    """What the schemas cannot say: consistent lengths, increasing times, frames that exist."""
    t = np.asarray(demo.t, float)
    if t.ndim != 1 or len(t) == 0:
        raise SkillcellError("a demonstration needs a 1-D array of at least one sample time",
                             path=path, field=field, value=t.shape)
    per_sample = {"ee": demo.ee, "gripper": demo.gripper, "gripper_command": demo.gripper_command,
                  "grasped": demo.grasped,
                  "joints": demo.joints} | {f"poses/{name}": p for name, p in demo.poses.items()}
    for name, values in per_sample.items():
        if len(values) != len(t):
            raise SkillcellError(f"{name} has {len(values)} samples, t has {len(t)}", path=path,
                                 field=field)
    back = np.flatnonzero(np.diff(t) <= 0)
    if len(back):
        i = back[0] + 1
        raise SkillcellError(f"sample times must increase: sample {i} at {t[i]} s follows "
                             f"{t[i - 1]} s", path=path, field=field)
    for name in [*demo.objects, *demo.free]:
        if name not in demo.frames:
            raise SkillcellError(f"{name!r} has no task-parameter frame", path=path,
                                 field=f"{field}/frames")
    for name in demo.objects:
        if name not in demo.poses:
            raise SkillcellError(f"involved object {name!r} has no poses", path=path, field=field)


def _encode(message: dict[str, Any], name: str, path: Path, field: str) -> bytes:
    _validate(message, name, path, field)
    try:
        return json.dumps(message, allow_nan=False, separators=(",", ":")).encode()
    except ValueError:
        raise SkillcellError("values must be finite numbers", path=path, field=field) from None


def _decode(data: bytes, name: str, path: Path, field: str) -> dict[str, Any]:
    try:
        message = json.loads(data, parse_constant=_finite, parse_float=_finite)
    except ValueError as e:  # JSONDecodeError and UnicodeDecodeError are ValueErrors
        raise SkillcellError(f"message is not valid JSON ({e})", path=path, field=field) from None
    _validate(message, name, path, field)
    return message


def _finite(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise ValueError(f"{text} is not a finite number")
    return value


def _validate(message: Any, name: str, path: Path, field: str) -> None:
    """Validate against schema ``name``, naming the field as ``field`` plus the place inside."""
    try:
        validate(message, name, path=path)
    except SkillcellError as e:
        inside = "" if e.field == "/" else e.field
        raise SkillcellError(e.message, path=path, field=f"{field}{inside}", value=e.value) from None


class _Read(NamedTuple):
    meta: dict[str, Any] | None   # None: cut off (only when recovering)
    demos: list[Demonstration]
    recovery: Recovery            # how much of the file was read
    repaired: str | None          # a repaired file: what was recovered of the one it came from


def _read(path: Path, skill: str | None, *, recover: bool = False) -> _Read:
    """The metadata and the demonstrations (of ``skill``, if given), every message checked. A
    cut or damaged file is refused; with ``recover``, only if not one demonstration before the
    damage is complete, else those are returned, and the metadata if it was read; the same
    for a file repaired from a cut one."""
    raw: list[tuple[str, bytes]] = []   # (topic, data) of our messages, in file order
    record = repaired = None
    with McapStream(path, WHAT) as stream:
        for r in stream.records():
            topic = stream.channels[r.channel_id].topic if isinstance(r, Message) else None
            if topic in CHANNELS:
                raw.append((topic, r.data))
            elif isinstance(r, Metadata) and r.name == METADATA:
                record = r.metadata
            elif isinstance(r, Metadata) and r.name == REPAIRED:
                repaired = f"{r.metadata.get('source')}: {r.metadata.get('recovered')}"
    broken = stream.recovery.damage
    lost = recover and (broken is not None or repaired is not None)   # metadata may be cut off
    meta = None
    if (broken is None or recover) and (record is not None or not lost):
        meta = _meta(path, record)   # a version mismatch says more than any message could
    infos, samples = _messages(path, raw)
    whole = [k for k, (info, s) in enumerate(zip(infos, samples, strict=True))
             if len(s) == info["samples"]]
    if broken is not None and not (recover and whole):
        n = len(whole)
        raise SkillcellError(f"recording is truncated or corrupt after {n} complete "
                             f"demonstration{'' if n == 1 else 's'} ({broken})", path=path)
    kept = whole if broken is not None else range(len(infos))   # a whole file: all, checked
    return _Read(meta, [_demonstration(path, k, infos[k], samples[k]) for k in kept
                        if skill is None or infos[k]["skill"] == skill], stream.recovery, repaired)


def _messages(path: Path, raw: list[tuple[str, bytes]]
              ) -> tuple[list[dict[str, Any]], list[list[tuple[int, dict[str, Any]]]]]:
    """The checked /demo messages, and per demonstration its (message number, /state message)s."""
    infos: list[dict[str, Any]] = []
    samples: list[list[tuple[int, dict[str, Any]]]] = []
    n = 0
    for topic, data in raw:
        if topic == "/demo":
            k = len(infos)
            info = _decode(data, "demo-info", path, f"/demo/{k}")
            if info["index"] != k:
                raise SkillcellError(f"expected index {k}: demonstrations are numbered in file "
                                     "order", path=path, field=f"/demo/{k}/index", value=info["index"])
            infos.append(info)
            samples.append([])
        else:
            state = _decode(data, "demo-state", path, f"/state/{n}")
            k = state["demo"]
            if k >= len(infos):
                raise SkillcellError("sample of an unknown demonstration", path=path,
                                     field=f"/state/{n}/demo", value=k)
            if len(samples[k]) == infos[k]["samples"]:
                raise SkillcellError(f"demonstration {k} has more samples than the "
                                     f"{infos[k]['samples']} of its /demo message", path=path,
                                     field=f"/state/{n}")
            samples[k].append((n, state))
            n += 1
    return infos, samples


def _demonstration(path: Path, k: int, info: dict[str, Any],
                   rows: list[tuple[int, dict[str, Any]]]) -> Demonstration:
    """Demonstration ``k`` from its /demo message and its (message number, /state message)s."""
    if len(rows) != info["samples"]:
        raise SkillcellError(f"demonstration {k} has {len(rows)} of its {info['samples']} samples",
                             path=path, field=f"/demo/{k}/samples")
    names = rows[0][1]["poses"].keys()
    for n, state in rows:
        if state["poses"].keys() != names:
            raise SkillcellError(f"poses of other objects than in the first sample of demonstration "
                                 f"{k} ({', '.join(names)})", path=path, field=f"/state/{n}/poses")
    states = [s for _, s in rows]
    demo = Demonstration(
        skill=info["skill"], index=k, objects=tuple(info["objects"]),
        frames={name: np.array(p, float) for name, p in info["frames"].items()},
        free=tuple(info["free"]), t=np.array([s["t"] for s in states], float),
        ee=np.array([s["ee"] for s in states], float),
        gripper=np.array([s["gripper"] for s in states], float),
        gripper_command=np.array([s["gripper_command"] for s in states], float),
        grasped=np.array([s["grasped"] for s in states], bool),
        joints=np.array([s["joints"] for s in states], float),
        poses={name: np.array([s["poses"][name] for s in states], float) for name in names},
        seed=info["seed"])
    _check(demo, path, f"/demo/{k}")
    if info["duration"] != demo.t[-1]:
        raise SkillcellError(f"duration differs from the time of the last sample ({demo.t[-1]} s)",
                             path=path, field=f"/demo/{k}/duration", value=info["duration"])
    return demo


def _meta(path: Path, record: dict[str, str] | None) -> dict[str, Any]:
    """The checked ``skillcell`` metadata record, its JSON texts parsed."""
    field = f"/metadata/{METADATA}"
    if record is None:
        raise SkillcellError(f"not a skillcell demonstration recording (no {METADATA!r} metadata "
                             "record)", path=path)
    if record.get("format") != FORMAT:
        raise SkillcellError(f"not a skillcell demonstration recording (format should be "
                             f"{FORMAT!r})", path=path, field=f"{field}/format", value=record.get("format"))
    if record.get("format_version") != str(FORMAT_VERSION):
        raise SkillcellError(f"format version {record.get('format_version')} is not supported: this "
                             f"skillcell {__version__} reads version {FORMAT_VERSION}", path=path,
                             field=f"{field}/format_version", value=record.get("format_version"))
    for key in ("skillcell_version", "cell", "json", "discarded"):
        if key not in record:
            raise SkillcellError(f"metadata record {METADATA!r} has no {key!r}", path=path, field=field)
    parsed = {}
    for key in ("json", "discarded"):
        try:
            parsed[key] = json.loads(record[key], parse_constant=_finite, parse_float=_finite)
        except ValueError as e:
            raise SkillcellError(f"not valid JSON ({e})", path=path, field=f"{field}/{key}") from None
        if not isinstance(parsed[key], dict):
            raise SkillcellError("expected a JSON object", path=path, field=f"{field}/{key}",
                                 value=parsed[key])
    for skill, counts in parsed["discarded"].items():
        if not (isinstance(counts, dict) and all(type(c) is int and c > 0 for c in counts.values())):
            raise SkillcellError("expected reason -> number of discarded demonstrations", path=path,
                                 field=f"{field}/discarded/{skill}", value=counts)
    return {"format": FORMAT, "format_version": FORMAT_VERSION,
            "skillcell_version": record["skillcell_version"], "cell": record["cell"],
            "meta": parsed["json"], "discarded": parsed["discarded"]}
