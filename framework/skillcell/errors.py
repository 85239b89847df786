"""The one exception type for errors a user can cause (bad files, configs, messages)."""

from __future__ import annotations

from pathlib import Path
from typing import Any


class SkillcellError(Exception):
    """A user-facing error naming where it happened.

    Parameters
    ----------
    message : what is wrong, in a sentence.
    path : the file (or bus key) the bad input came from, if any.
    field : the field inside it (a JSON pointer such as ``/arrays/means/shape``), if any.
    value : the offending value, if any; shown with ``repr``, shortened.
    """

    def __init__(self, message: str, *, path: str | Path | None = None,
                 field: str | None = None, value: Any = None) -> None:
        self.message = message
        self.path = None if path is None else str(path)
        self.field = field
        self.value = value
        super().__init__(str(self))

    def __str__(self) -> str:
        where = []
        if self.path is not None:
            where.append(self.path)
        if self.field is not None:
            where.append(f"field {self.field}")
        text = f"{': '.join(where)}: {self.message}" if where else self.message
        if self.value is not None:
            shown = repr(self.value)
            text += f" (got {shown[:80] + '...' if len(shown) > 80 else shown})"
        return _one_line(text)


def _one_line(text: str) -> str:
    """``text`` with its control characters escaped (a key or a path from hostile input can hold
    a newline, which would forge a line of the log)."""
    if text.isprintable():
        return text
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)
