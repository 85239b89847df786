"""Versioned JSON files checked against their schema (plan datasets, GTN files): written
atomically (a temporary file renamed into place, so a file is never half-written), read back
(:mod:`skillcell.parsing`: no duplicate keys, NaN, excessive nesting or size) refusing a
missing, unparsable, other-format, other-version or schema-breaking file with a
:class:`~skillcell.errors.SkillcellError` naming the file, the field and the value."""

from __future__ import annotations

import json
import os
from collections.abc import Collection
from pathlib import Path
from typing import Any

from skillcell import __version__
from skillcell.errors import SkillcellError
from skillcell.parsing import parse_json, read_bytes
from skillcell.schema import validate


def write_checked(path: str | Path, data: dict[str, Any], schema: str, what: str) -> Path:
    """Write ``data`` to ``path`` after checking it against ``schema``; ``what`` names the kind."""
    path = Path(path)
    validate(data, schema, path=path, what=f"{what} to write:")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(data, allow_nan=False) + "\n")
    os.replace(tmp, path)
    return path


def read_checked(path: str | Path, schema: str, fmt: str, version: int, what: str) -> dict[str, Any]:
    """The contents of ``path``, a ``what`` of format ``fmt`` version ``version`` matching ``schema``."""
    path = Path(path)
    data = parse_json(read_bytes(path, what), path)
    if not isinstance(data, dict) or data.get("format") != fmt:
        raise SkillcellError(f"not a {what} (format should be {fmt!r})", path=path, field="/format",
                             value=data.get("format") if isinstance(data, dict) else None)
    v = data.get("format_version")
    if v != version:
        raise SkillcellError(f"format version {v} is not supported: this skillcell {__version__} reads "
                             f"version {version}", path=path, field="/format_version", value=v)
    validate(data, schema, path=path, what="does not match its schema:")
    return data


def expect_name(name: str, known: Collection[str], what: str, path: Path, field: str) -> None:
    """Refuse ``name``, at ``field`` of ``path``, unless one of ``known`` (``what`` they are)."""
    if not isinstance(name, str) or name not in known:
        listed = ", ".join(repr(k) for k in sorted(known)) or "none"
        raise SkillcellError(f"expected {what} (one of {listed})", path=path, field=field,
                             value=name)
