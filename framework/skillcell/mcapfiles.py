"""MCAP files read without trusting them, and rewritten whole.

:class:`McapStream` reads a file front to back with the ``mcap`` library's stream reader, which
needs no footer: a file cut or damaged anywhere (a recorder killed mid-way) gives every record
before the damage, and :class:`Recovery` says how much that was. Nothing in the file is believed
that could make a reader allocate or loop without bound: no record may claim more bytes than the
file holds, nor a chunk more than :data:`MAX_CHUNK` uncompressed. :func:`repair` rewrites what a
stream read recovers as a complete file, with its summary and footer.
"""

from __future__ import annotations

import mmap
import os
import secrets
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import lz4.frame
import zstandard
from mcap.exceptions import EndOfFile, McapError
from mcap.records import (
    Attachment,
    Channel,
    Chunk,
    DataEnd,
    Header,
    McapRecord,
    Message,
    Metadata,
    Schema,
)
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

from skillcell.errors import SkillcellError

MAGIC = b"\x89MCAP0\r\n"
REPAIRED = "skillcell-repair"   # metadata of a repaired file: its source, what was recovered
MAX_CHUNK = 1 << 28   # bytes a chunk may hold uncompressed (the writers here make 1 MiB ones)
# what the mcap library raises on damage (CRC and UTF-8 errors are ValueErrors; lz4 RuntimeErrors)
_DAMAGE = (McapError, struct.error, zstandard.ZstdError, ValueError, RuntimeError)
DataRecord = Schema | Channel | Message | Metadata | Attachment


@dataclass
class Recovery:
    """How far a stream read got in ``path`` (``size`` bytes).

    damage : why reading stopped before the file's closing magic; ``None``: the file is whole.
    end : bytes up to the end of the last record read whole (``size`` if whole).
    data_end : the data section was read to its end (damage, if any, is in the summary).
    messages, first_ns, last_ns : how many messages were read, their first and last log time.
    """

    path: Path
    size: int
    damage: str | None = None
    end: int = 0
    data_end: bool = False
    messages: int = 0
    first_ns: int | None = None
    last_ns: int | None = None

    @property
    def span_s(self) -> float:
        """s from the first to the last message read (0 without messages)."""
        return 0.0 if self.first_ns is None else (self.last_ns - self.first_ns) / 1e9

    def describe(self) -> str:
        """One line: how much was recovered and where the file is cut (whole: just the count)."""
        got = f"{self.messages} messages over {self.span_s:.3f} s"
        if self.damage is None:
            return f"{got} (the file is whole)"
        summary = "; the data section is whole, only the summary is cut" if self.data_end else ""
        return (f"cut or damaged at byte {self.end} of {self.size} ({self.damage}): recovered "
                f"{got}{summary}")

    def _count(self, message: Message) -> None:
        self.messages += 1
        if self.first_ns is None:
            self.first_ns = message.log_time
        self.last_ns = message.log_time


class McapStream:
    """An MCAP file opened for a stream read; use it as a context manager.

    Opening refuses (with :class:`~skillcell.errors.SkillcellError` naming the file) a missing
    or unreadable file (``what`` names the kind of file) and one that does not start with the
    MCAP magic. It reads the header (``header``: ``None`` if the file is
    cut or damaged inside it); :meth:`records` then yields the data section's records up to the
    first damage, every message's channel (``channels``) and schema (``schemas``) before it.
    """

    def __init__(self, path: str | Path, what: str) -> None:
        self.path = Path(path)
        self.channels: dict[int, Channel] = {}
        self.schemas: dict[int, Schema] = {}
        try:
            with open(self.path, "rb") as f:
                size = os.fstat(f.fileno()).st_size
                self._map = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) if size else None
        except FileNotFoundError:
            raise SkillcellError(f"no such {what}", path=self.path) from None
        except OSError as e:
            raise SkillcellError(f"cannot read the {what} ({e.strerror or e})",
                                 path=self.path) from None
        self.recovery = Recovery(self.path, size)
        head = self._map[:len(MAGIC)] if self._map is not None else b""
        if head != MAGIC and not (len(head) < len(MAGIC) and MAGIC.startswith(head)):
            self.close()
            raise SkillcellError("not an MCAP file (no MCAP magic at its start)", path=self.path)
        self._records = self._read()
        first = next(self._records, None)
        self.header = first if isinstance(first, Header) else None

    def __enter__(self) -> McapStream:
        return self

    def __exit__(self, *_: object) -> None:
        self.close()

    def close(self) -> None:
        if self._map is not None:
            self._map.close()
            self._map = None

    def records(self) -> Iterator[DataRecord]:
        """Schemas, channels, messages, metadata and attachments in file order, up to the first
        damage (then :attr:`recovery` says what it was); the summary is only checked."""
        return self._records

    def _read(self) -> Iterator[Header | DataRecord]:
        """The header, then the data records, recording in :attr:`recovery` how far it got."""
        rec = self.recovery
        if rec.size < len(MAGIC):
            rec.damage = "it ends within the MCAP magic"
            return
        reader = StreamReader(self._map, emit_chunks=True, validate_crcs=True,
                              record_size_limit=rec.size)
        try:
            for record in reader.records:
                if rec.end == 0 and not isinstance(record, Header):
                    raise McapError(f"the first record is a {type(record).__name__}, not a Header")
                if not rec.data_end:
                    yield from self._data(record)
                rec.data_end |= isinstance(record, DataEnd)
                rec.end = self._map.tell()
        except _DAMAGE as e:
            cut = isinstance(e, EndOfFile | struct.error) and self._map.tell() == rec.size
            rec.damage = "it ends before its footer" if cut else \
                " ".join(str(e).split()) or type(e).__name__

    def _data(self, record: McapRecord) -> Iterator[Header | DataRecord]:
        """The data records in ``record`` (a chunk's, checked first), noting what they define."""
        for r in _unchunk(record) if isinstance(record, Chunk) else [record]:
            if isinstance(r, Schema):
                self.schemas[r.id] = r
            elif isinstance(r, Channel):
                if r.schema_id and r.schema_id not in self.schemas:
                    raise McapError(f"channel {r.id} names schema {r.schema_id}, not defined "
                                    "before")
                self.channels[r.id] = r
            elif isinstance(r, Message):
                if r.channel_id not in self.channels:
                    raise McapError(f"a message on channel {r.channel_id}, not defined before")
                self.recovery._count(r)
            if isinstance(r, Header | DataRecord):
                yield r


def _unchunk(chunk: Chunk) -> list[McapRecord]:
    """The records of ``chunk``, refused before decompression if it claims too much."""
    claimed = chunk.uncompressed_size
    if chunk.compression == "zstd":
        claimed = max(claimed, zstandard.frame_content_size(chunk.data))
    elif chunk.compression == "lz4":
        claimed = max(claimed, lz4.frame.get_frame_info(chunk.data)["content_size"])
    if claimed > MAX_CHUNK:
        raise McapError(f"a chunk claims {claimed} bytes uncompressed (at most {MAX_CHUNK} read)")
    return breakup_chunk(chunk, validate_crc=True)


def repair(path: str | Path, out: str | Path | None = None, *, in_place: bool = False
           ) -> tuple[Path, Recovery]:
    """Rewrite every record a stream read of ``path`` recovers into a complete MCAP file with
    the same profile, library, schemas, channels, messages, metadata and attachments, a
    metadata record :data:`REPAIRED` (``source``, ``recovered``: what was), and a summary and
    footer. Written to a temporary file renamed to ``out`` (default: beside
    ``path`` as ``<stem>.repaired.mcap``); ``path`` itself only with ``in_place``. Returns the
    file written and what was recovered."""
    path = Path(path)
    target = path if in_place else Path(out) if out is not None else \
        path.with_name(f"{path.stem}.repaired.mcap")
    if not in_place and target.resolve() == path.resolve():
        raise SkillcellError("repair would overwrite the file it reads: give another --out, or "
                             "--in-place", path=path)
    tmp = target.parent / f".{target.name}.{secrets.token_hex(8)}.tmp"
    with McapStream(path, "MCAP file") as stream:
        if stream.header is None:
            raise SkillcellError(f"nothing to repair: {stream.recovery.describe()}", path=path)
        try:
            with open(tmp, "wb") as f:
                _rewrite(stream, f)
                os.fsync(f.fileno())
            os.replace(tmp, target)
        except OSError as e:
            raise SkillcellError(f"cannot write the repaired file ({e.strerror or e})",
                                 path=target) from None
        finally:
            tmp.unlink(missing_ok=True)
    return target, stream.recovery


def _rewrite(stream: McapStream, f) -> None:
    """Write what ``stream`` recovers to ``f`` as a complete MCAP file."""
    writer = Writer(f, compression=CompressionType.ZSTD)
    writer.start(profile=stream.header.profile, library=stream.header.library)
    schemas, channels = {0: 0}, {}   # id in the damaged file -> id in the new one
    for r in stream.records():
        if isinstance(r, Schema) and r.id not in schemas:
            schemas[r.id] = writer.register_schema(r.name, r.encoding, r.data)
        elif isinstance(r, Channel) and r.id not in channels:
            channels[r.id] = writer.register_channel(r.topic, r.message_encoding,
                                                     schemas[r.schema_id], r.metadata)
        elif isinstance(r, Message):
            writer.add_message(channels[r.channel_id], r.log_time, r.data, r.publish_time,
                               r.sequence)
        elif isinstance(r, Metadata):
            writer.add_metadata(r.name, r.metadata)
        elif isinstance(r, Attachment):
            writer.add_attachment(r.create_time, r.log_time, r.name, r.media_type, r.data)
    writer.add_metadata(REPAIRED, {"source": str(stream.path),
                                   "recovered": stream.recovery.describe()})
    writer.finish()
