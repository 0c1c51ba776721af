"""An incremental MCAP writer whose per-message cost is a few microseconds.

``mcap.writer.Writer`` costs ~18 µs per message on the 2-core VM (a record
object, a dozen ``struct.pack`` calls and a seek per message), too much for two
messages in every 2 ms cycle. :class:`McapFile` writes the same format (MCAP
v0, https://mcap.dev/spec) with the ``mcap`` package's record classes for the
rare records (header, schemas, channels, metadata, chunk index, statistics,
summary, footer) and its own hot path for messages: one precompiled
``struct`` header and two ``bytearray`` appends into the open chunk, and the
message index kept as flat lists of ints.

:meth:`McapFile.flush` hands the chunk to a writer thread (at the ordinary
scheduler, not the process's real-time priority) that compresses it (zstd;
compression releases the GIL), writes the chunk and its message indexes and
flushes them to the OS; the caller never waits for the disk. The queue is
bounded: when the thread is that far behind, a chunk is dropped (counted)
rather than let memory grow. :meth:`McapFile.close` writes the summary
(schemas, channels, statistics, chunk and metadata indexes, summary offsets)
and the footer, so a finished file opens indexed; a file cut short (the
process killed) still reads sequentially up to its last written chunk.
"""

from __future__ import annotations

import contextlib
import logging
import os
import queue
import struct
import threading
import zlib
from collections.abc import Mapping, Sequence
from typing import IO, Final

import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

__all__ = ["MAGIC", "McapFile"]

log = logging.getLogger(__name__)

MAGIC: Final = b"\x89MCAP0\r\n"
_MESSAGE: Final = struct.Struct("<BQHIQQ")
"""A message record's head: opcode, record length, channel, sequence, log and
publish times; the data follows."""
_MESSAGE_FIXED: Final = 2 + 4 + 8 + 8
_CHUNK_HEAD: Final = struct.Struct("<BQQQQI")
"""Opcode, record length, start and end times, uncompressed size and crc."""
_RECORD_HEAD: Final = struct.Struct("<BQ")
_QUEUE_CHUNKS: Final = 4
"""Chunks waiting for the writer thread at most; more are dropped."""


class McapFile:
    """One MCAP file written as it goes (module docstring).

    Register the schemas, channels and metadata first, then :meth:`add`
    messages; :meth:`flush` ends a chunk, :meth:`close` finishes the file.

    Args:
        stream: A binary stream opened for writing; closed by :meth:`close`.
        library: The header's ``library`` string.
        zstd_level: The chunks' zstd level.
    """

    def __init__(
        self, stream: IO[bytes], *, library: str = "swerve", zstd_level: int = 3
    ) -> None:
        self._fh = stream
        self._pos = 0
        self._write(MAGIC)
        self._write_records(Header(profile="", library=library))
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        self._metadata_index: list[MetadataIndex] = []
        self._buf = bytearray()
        self._index: dict[int, list[int]] = {}
        self._start_ns = -1
        self._end_ns = 0
        self.message_counts: dict[int, int] = {}
        """Messages added per channel id."""
        self.first_ns = -1
        self.last_ns = 0
        self.dropped_chunks = 0
        """Chunks dropped because the writer thread was behind."""
        self.chunks = 0
        self.error: BaseException | None = None
        """What stopped the writer thread, if something did."""
        self._chunk_indexes = bytearray()
        self._zstd_level = zstd_level
        self._queue: queue.Queue[
            tuple[bytearray, dict[int, list[int]], int, int] | None
        ]
        self._queue = queue.Queue(maxsize=_QUEUE_CHUNKS)
        self._thread: threading.Thread | None = None
        self.closed = False

    # ------------------------------------------------------------ set-up
    def add_schema(self, name: str, encoding: str, data: bytes) -> int:
        """Register a schema (written at once); its id."""
        schema = Schema(
            id=len(self._schemas) + 1, name=name, encoding=encoding, data=data
        )
        self._schemas.append(schema)
        self._write_records(schema)
        return schema.id

    def add_channel(
        self,
        topic: str,
        message_encoding: str,
        schema_id: int,
        metadata: Mapping[str, str] | None = None,
    ) -> int:
        """Register a channel (written at once); its id."""
        channel = Channel(
            id=len(self._channels) + 1,
            topic=topic,
            message_encoding=message_encoding,
            schema_id=schema_id,
            metadata=dict(metadata or {}),
        )
        self._channels.append(channel)
        self._index[channel.id] = []
        self.message_counts[channel.id] = 0
        self._write_records(channel)
        return channel.id

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """A metadata record (written at once, indexed in the summary)."""
        offset = self._pos
        length = self._write_records(Metadata(name=name, metadata=dict(data)))
        self._metadata_index.append(
            MetadataIndex(offset=offset, length=length, name=name)
        )

    def start(self) -> None:
        """Flush what was registered and start the writer thread."""
        self._fh.flush()
        self._thread = threading.Thread(
            target=self._drain, name="mcap-writer", daemon=True
        )
        self._thread.start()

    # ------------------------------------------------------------ hot path
    def add(
        self, channel: int, log_ns: int, publish_ns: int, data: bytes, sequence: int = 0
    ) -> None:
        """Add one message to the open chunk (times in ns)."""
        buf = self._buf
        index = self._index[channel]
        index.append(log_ns)
        index.append(len(buf))
        buf += _MESSAGE.pack(
            Opcode.MESSAGE,
            _MESSAGE_FIXED + len(data),
            channel,
            sequence,
            log_ns,
            publish_ns,
        )
        buf += data
        if self._start_ns < 0 or log_ns < self._start_ns:
            self._start_ns = log_ns
        self._end_ns = max(self._end_ns, log_ns)

    def flush(self) -> None:
        """End the open chunk and hand it to the writer thread (no wait)."""
        if not self._buf:
            return
        item = (self._buf, self._index, self._start_ns, self._end_ns)
        self._buf = bytearray()
        self._index = {channel: [] for channel in self._index}
        self._start_ns, self._end_ns = -1, 0
        if self._thread is None:
            self._write_chunk(*item)
        else:
            try:
                self._queue.put_nowait(item)
            except queue.Full:
                self.dropped_chunks += 1
                return
        for channel, entries in item[1].items():
            self.message_counts[channel] += len(entries) // 2
        if self.first_ns < 0 or item[2] < self.first_ns:
            self.first_ns = item[2]
        self.last_ns = max(self.last_ns, item[3])

    def close(self) -> None:
        """The last chunk, the summary and the footer; closes the stream."""
        if self.closed:
            return
        self.closed = True
        try:
            self.flush()
            if self._thread is not None:
                self._queue.put(None)
                self._thread.join()
            self._finish()
        finally:
            self._fh.close()

    # ------------------------------------------------------------ writer thread
    def _drain(self) -> None:
        with contextlib.suppress(OSError, AttributeError):  # not Linux, or refused
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        while True:
            item = self._queue.get()
            if item is None:
                return
            if self.error is not None:
                continue  # the disk failed: drain the queue, write nothing
            try:
                self._write_chunk(*item)
            except Exception as exc:
                self.error = exc
                log.error("recording: writing a chunk failed: %s", exc)

    def _write_chunk(
        self, data: bytearray, index: dict[int, list[int]], start_ns: int, end_ns: int
    ) -> None:
        compressor = zstandard.ZstdCompressor(level=self._zstd_level)
        compressed = compressor.compress(data)
        compression = b"zstd"
        head = _CHUNK_HEAD.pack(
            Opcode.CHUNK,
            8 + 8 + 8 + 4 + 4 + len(compression) + 8 + len(compressed),
            start_ns,
            end_ns,
            len(data),
            zlib.crc32(data),
        )
        chunk_start = self._pos
        self._write(
            head
            + struct.pack("<I", len(compression))
            + compression
            + struct.pack("<Q", len(compressed))
        )
        self._write(compressed)
        chunk_length = self._pos - chunk_start
        offsets: dict[int, int] = {}
        index_start = self._pos
        for channel, entries in index.items():
            if not entries:
                continue
            offsets[channel] = self._pos
            n = len(entries)
            self._write(
                _RECORD_HEAD.pack(Opcode.MESSAGE_INDEX, 2 + 4 + 8 * n)
                + struct.pack(f"<HI{n}Q", channel, 8 * n, *entries)
            )
        self._fh.flush()
        index_record = ChunkIndex(
            message_start_time=start_ns,
            message_end_time=end_ns,
            chunk_start_offset=chunk_start,
            chunk_length=chunk_length,
            message_index_offsets=offsets,
            message_index_length=self._pos - index_start,
            compression=compression.decode(),
            compressed_size=len(compressed),
            uncompressed_size=len(data),
        )
        self._chunk_indexes += _encode([index_record])
        self.chunks += 1

    # ------------------------------------------------------------ records
    def _write(self, data: bytes | bytearray) -> None:
        self._fh.write(data)
        self._pos += len(data)

    def _write_records(self, *records: McapRecord) -> int:
        data = _encode(records)
        self._write(data)
        return len(data)

    def _finish(self) -> None:
        self._write_records(DataEnd(data_section_crc=0))
        summary_start = self._pos
        summary = bytearray()
        groups: list[McapRecord] = []

        def group(opcode: Opcode, data: bytes | bytearray) -> None:
            if data:
                groups.append(
                    SummaryOffset(
                        group_opcode=opcode,
                        group_start=summary_start + len(summary),
                        group_length=len(data),
                    )
                )
                summary.extend(data)

        group(Opcode.SCHEMA, _encode(self._schemas))
        group(Opcode.CHANNEL, _encode(self._channels))
        statistics = Statistics(
            message_count=sum(self.message_counts.values()),
            schema_count=len(self._schemas),
            channel_count=len(self._channels),
            attachment_count=0,
            metadata_count=len(self._metadata_index),
            chunk_count=self.chunks,
            message_start_time=max(self.first_ns, 0),
            message_end_time=self.last_ns,
            channel_message_counts=dict(self.message_counts),
        )
        group(Opcode.STATISTICS, _encode([statistics]))
        group(Opcode.CHUNK_INDEX, self._chunk_indexes)
        group(Opcode.METADATA_INDEX, _encode(self._metadata_index))
        offsets_start = summary_start + len(summary)
        summary.extend(_encode(groups))
        crc = zlib.crc32(summary)
        crc = zlib.crc32(
            struct.pack(
                "<BQQQ", Opcode.FOOTER, 8 + 8 + 4, summary_start, offsets_start
            ),
            crc,
        )
        self._write(summary)
        footer = Footer(
            summary_start=summary_start,
            summary_offset_start=offsets_start,
            summary_crc=crc,
        )
        self._write_records(footer)
        self._write(MAGIC)
        self._fh.flush()


def _encode(records: Sequence[McapRecord]) -> bytes:
    """The records as written in a file, one after the other."""
    builder = RecordBuilder()
    for record in records:
        record.write(builder)
    data: bytes = builder.end()  # type: ignore[no-untyped-call]
    return data
