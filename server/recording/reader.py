"""Reading recordings back: complete files, and files a crash left without a summary.

:func:`messages` yields every message of a file in log-time order as a
:class:`Message` with its payload decoded (JSON channels → dict, Foxglove protobuf
channels → the protobuf message, built from the schema stored in the file). A file
that was not closed (the server was killed) has no summary section; it is read record
by record up to the last complete record (:func:`read_records`). :func:`repair` writes
such a file anew, with a summary, so that every MCAP tool can open it.
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Metadata, Schema
from mcap.records import Message as McapMessage
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from core.errors import UserError

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Message:
    topic: str
    schema: str
    log_time: int  # ns since the epoch
    data: bytes
    decoded: Any


@dataclass
class Contents:
    """What a file holds: schemas, channels, metadata and its messages (raw)."""

    schemas: dict[int, Schema]
    channels: dict[int, Channel]
    metadata: dict[str, dict[str, str]]
    messages: list[McapMessage]
    complete: bool  # has a summary and footer (closed properly)


def _open(path: Path) -> Any:
    try:
        return open(path, "rb")
    except FileNotFoundError:
        raise UserError(f"no recording at {path}") from None
    except OSError as e:
        raise UserError(f"cannot read recording {path}: {e.strerror}") from None


def is_complete(path: Path) -> bool:
    with _open(Path(path)) as f:
        try:
            return make_reader(f).get_summary() is not None
        except (McapError, ValueError, OSError, EOFError):
            return False


def read_records(path: Path) -> Contents:
    """Every complete record of ``path``, in file order; a truncated tail is ignored."""
    path = Path(path)
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    metadata: dict[str, dict[str, str]] = {}
    msgs: list[McapMessage] = []
    complete = False
    with _open(path) as f:
        try:
            for rec in StreamReader(f, skip_magic=False).records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    channels[rec.id] = rec
                elif isinstance(rec, McapMessage):
                    msgs.append(rec)
                elif isinstance(rec, Metadata):
                    metadata[rec.name] = dict(rec.metadata)
                elif type(rec).__name__ == "Footer":
                    complete = True
        except (McapError, EOFError, ValueError) as e:
            if not msgs and not channels:
                raise UserError(
                    f"{path} is not an MCAP recording ({type(e).__name__}: {e})"
                ) from None
            log.info("%s ends early (%s): read %d messages", path, type(e).__name__, len(msgs))
    msgs.sort(key=lambda m: (m.log_time, m.sequence))
    return Contents(schemas, channels, metadata, msgs, complete)


class _Decoders:
    def __init__(self, schemas: dict[int, Schema]) -> None:
        self._schemas = schemas
        self._cls: dict[int, Any] = {}

    def decode(self, channel: Channel, data: bytes) -> Any:
        if channel.message_encoding == "json":
            return json.loads(data)
        if channel.message_encoding == "protobuf":
            cls = self._cls.get(channel.schema_id)
            if cls is None:
                cls = self._cls[channel.schema_id] = protobuf_class(
                    self._schemas[channel.schema_id]
                )
            msg = cls()
            msg.ParseFromString(data)
            return msg
        return data


def protobuf_class(schema: Schema) -> Any:
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
    pool = descriptor_pool.DescriptorPool()
    for fd in fds.file:
        pool.Add(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))


def messages(path: Path, *, topics: set[str] | None = None) -> Iterator[Message]:
    """The decoded messages of ``path`` (complete or truncated), in log-time order."""
    c = read_records(path)
    dec = _Decoders(c.schemas)
    for m in c.messages:
        ch = c.channels[m.channel_id]
        if topics is not None and ch.topic not in topics:
            continue
        schema = c.schemas.get(ch.schema_id)
        yield Message(
            topic=ch.topic,
            schema=schema.name if schema is not None else "",
            log_time=m.log_time,
            data=m.data,
            decoded=dec.decode(ch, m.data),
        )


def repair(path: Path, out: Path | None = None) -> tuple[Path, int]:
    """Rewrite ``path`` with a summary section. In place unless ``out`` is given (the
    original is kept as ``<name>.broken``). Returns (file written, messages kept)."""
    path = Path(path)
    c = read_records(path)
    target = Path(out) if out is not None else path
    tmp = target.with_name(target.name + ".tmp")
    with open(tmp, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile="", library="grasp recording repair")
        for s in c.schemas.values():
            w.register_schema(name=s.name, encoding=s.encoding, data=s.data)
        ids: dict[int, int] = {}
        schema_ids = {sid: i + 1 for i, sid in enumerate(c.schemas)}
        for chan in c.channels.values():
            ids[chan.id] = w.register_channel(
                topic=chan.topic,
                message_encoding=chan.message_encoding,
                schema_id=schema_ids.get(chan.schema_id, 0),
                metadata=dict(chan.metadata),
            )
        for name, meta in c.metadata.items():
            w.add_metadata(name, meta)
        for m in c.messages:
            w.add_message(
                channel_id=ids[m.channel_id],
                log_time=m.log_time,
                publish_time=m.publish_time,
                data=m.data,
                sequence=m.sequence,
            )
        w.finish()
    if out is None:
        os.replace(path, path.with_name(path.name + ".broken"))
    os.replace(tmp, target)
    return target, len(c.messages)


def summary(path: Path) -> dict[str, Any]:
    """Per-topic message counts and schemas, time span, metadata, completeness."""
    c = read_records(path)
    topics: dict[str, dict[str, Any]] = {}
    for chan in c.channels.values():
        s = c.schemas.get(chan.schema_id)
        topics[chan.topic] = {"schema": s.name if s else "", "messages": 0}
    for m in c.messages:
        topics[c.channels[m.channel_id].topic]["messages"] += 1
    t0 = c.messages[0].log_time if c.messages else 0
    t1 = c.messages[-1].log_time if c.messages else 0
    return {
        "file": str(path),
        "bytes": Path(path).stat().st_size,
        "complete": c.complete,
        "messages": len(c.messages),
        "seconds": (t1 - t0) / 1e9,
        "start_ns": t0,
        "end_ns": t1,
        "topics": topics,
        "metadata": c.metadata,
    }
