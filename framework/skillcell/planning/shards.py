"""A fanned-out run's results written as they arrive, so that an interrupted run resumes.

A shard directory holds ``run.json`` (what the run is: its cell, seed, options and work items,
as a JSON object) and one ``NNNN.json`` per finished item (its record, as the file made from
them will hold it). :func:`fan_out` solves the items not yet there over an executor, with a
progress bar, and returns every record in item order: the same whatever the executor, the
number of workers and the order in which items finished.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tqdm import tqdm

from skillcell.errors import SkillcellError
from skillcell.parsing import parse_json, read_bytes
from skillcell.planning.executors import Crashed, Executor, Work

RUN = "run.json"


@dataclass(frozen=True)
class Records:
    """How one kind of result is kept: ``encode(result)`` and ``crashed(item, reason)`` give a
    JSON record, ``ok(record)`` says whether it succeeded (for the progress bar)."""

    encode: Callable[[Any], dict[str, Any]]
    crashed: Callable[[Any, str], dict[str, Any]]
    ok: Callable[[Mapping[str, Any]], bool]


class Shards:
    """The shard directory ``directory`` of the run described by ``run`` (JSON-able). With
    ``resume`` the records already there are kept if the directory was made by the same run,
    and refused, naming the first difference, if not; without, it is emptied."""

    def __init__(self, directory: str | Path, run: Mapping[str, Any], *, resume: bool) -> None:
        self.directory = Path(directory)
        run = json.loads(json.dumps(run, allow_nan=False))
        made = self.directory / RUN
        if resume and made.exists():
            _same_run(parse_json(read_bytes(made, "shard directory's run"), made), run, made)
        else:
            self.directory.mkdir(parents=True, exist_ok=True)
            for old in self._shards():
                old.unlink()
            _write(made, run)

    def _shards(self) -> list[Path]:
        return sorted(p for p in self.directory.glob("[0-9]*.json") if p.stem.isdigit())

    def done(self) -> dict[int, dict[str, Any]]:
        """The records written so far, by item key."""
        return {int(p.stem): parse_json(read_bytes(p, "shard"), p) for p in self._shards()}

    def write(self, key: int, record: Mapping[str, Any]) -> None:
        _write(self.directory / f"{key:04d}.json", record)


def _write(path: Path, data: Any) -> None:
    """``data`` as JSON at ``path``, atomically: an interrupted write leaves no half shard."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(data, allow_nan=False) + "\n")
    os.replace(tmp, path)


def _same_run(made: Any, run: Any, path: Path, field: str = "") -> None:
    """Refuse a shard directory made by another run than ``run``, naming where they differ."""
    if isinstance(made, dict) and isinstance(run, dict):
        for key in [*run, *(k for k in made if k not in run)]:
            _same_run(made.get(key), run.get(key), path, f"{field}/{key}")
    elif made != run:
        raise SkillcellError(f"--resume: the shards were made with {_shown(made)}, this run has "
                             f"{_shown(run)}; resume with the same options, or start afresh "
                             "without --resume", path=path, field=field or "/")


def _shown(value: Any) -> str:
    text = json.dumps(value)
    return text if len(text) <= 40 else text[:37] + "..."


def fan_out(executor: Executor, work: Work, records: Records, items: Sequence[tuple[int, Any]],
            shards: Shards | None = None, *, desc: str, progress: bool) -> list[dict[str, Any]]:
    """The record of every ``(key, item)``, in order: those in ``shards`` as they are, the
    others solved over ``executor`` and each written to ``shards`` as it arrives."""
    done = shards.done() if shards is not None else {}
    failed = sum(not records.ok(r) for r in done.values())
    bar = tqdm(total=len(items), initial=len(done), desc=desc, unit="problem",
               disable=not progress, leave=False)
    bar.set_postfix(failed=failed, in_flight=0)
    todo = [(k, item) for k, item in items if k not in done]
    by_key = dict(todo)
    for key, result in executor.run(work, todo):
        record = (records.crashed(by_key[key], result.reason) if isinstance(result, Crashed)
                  else records.encode(result))
        if shards is not None:
            shards.write(key, record)
        done[key] = record
        failed += not records.ok(record)
        bar.set_postfix(failed=failed, in_flight=executor.in_flight, refresh=False)
        bar.update()
    bar.close()
    return [done[k] for k, _ in items]
