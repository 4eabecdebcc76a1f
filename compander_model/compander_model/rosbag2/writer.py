"""The one writer of rosbag2 (Jazzy) MCAP bag directories (ROS-free: messages arrive CDR-serialized).

Layout (what ``ros2 bag record -s mcap`` writes): ``<out_dir>/metadata.yaml`` (version 9) and
``<out_dir>/<name>_<k>.mcap`` with profile ``ros2``, one ``ros2msg`` schema per type, ``cdr`` channels carrying
``offered_qos_profiles`` and ``topic_type_hash``, and the ``rosbag2`` metadata record (``serialized_metadata``)
that rosbag2 adds on close. Chunk, summary and data-section CRCs are written.

Crash safety: messages are grouped in chunks of ``chunk_size`` bytes (uncompressed); a chunk is also closed
once it is ``max_chunk_age_s`` old, and a closed chunk goes straight to the OS (unbuffered file), so a SIGKILL
loses at most the open chunk. ``metadata.yaml`` is written when the bag opens, refreshed every
``metadata_period_s`` and on each split, and finished on close, so a killed bag still says what it holds;
``python -m compander_model.rosbag2 reindex BAG`` then rebuilds the summary and ``metadata.yaml``.
The bag directory is checked every ``health_period_s``: a vanished or unwritable directory (or a deleted file)
fails the writer, and the next call raises ``WriterError``.

Writing (chunk building, compression, file I/O) runs on a background thread so that the caller only pays for
a queue put; with that thread running the interpreter's GIL switch interval is lowered to 1 ms (process-wide;
``switch_interval_s``), so it never holds up the caller for long.

Memory (issue 10, measured in bench/bench_soak.py and tests/model/test_writer_memory.py): flat while
recording. Three parts used to grow: mcap.Writer's chunk index (~0.9 KB of Python objects per chunk, ~20
MB/h at the node's ~6 chunks/s) now waits in an unnamed temporary file in the bag directory
(``_ChunkIndexSpill``) until the summary is written; mcap's record builders, which started a new buffer
per chunk grown by reallocation (the writer thread's glibc arena kept growing), now keep one
(``_reused_record_builder``); and the messages queued for the writer thread, heap bytes freed by another
thread seconds later under load, now wait in one anonymous mapping used as a ring (``_Ring``) whose pages
go back to the OS when it empties. The queue is bounded in bytes (``queue_limit_bytes``): once that much
is queued the caller waits (back-pressure, the recording stays complete).
"""

from __future__ import annotations

import mmap
import os
import queue
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, cast

from .errors import WriterError
from .metadata import (
    CUSTOM_DATA_RECORD,
    ROSBAG2_RECORD,
    BagMetadata,
    FileInfo,
    QosProfile,
    TopicInfo,
    build_metadata,
    checked_path,
    emit_yaml,
    write_metadata,
)

COMPRESSIONS = ("none", "lz4", "zstd")
LIBRARY = "compander_model.rosbag2"
_STOP = object()


class _RawSink:
    """Unbuffered file sink for mcap.Writer: every write reaches the kernel (survives SIGKILL)."""

    def __init__(self, path: Path) -> None:
        self._f = open(path, "xb", buffering=0)
        self._pos = 0

    def write(self, data: bytes) -> int:
        view = memoryview(data)
        while view:
            n = self._f.write(view)
            if not n:
                raise OSError(f"{self._f.name}: write made no progress")
            view = view[n:]
            self._pos += n
        return len(data)

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        pass

    def linked(self) -> bool:
        return os.fstat(self._f.fileno()).st_nlink > 0

    def close(self) -> None:
        self._f.close()


class _Ring:
    """The message bytes queued for the writer thread: copied into one anonymous mapping of ``size`` bytes
    used as a FIFO ring (a message larger than the ring waits for an empty ring and is queued as it is).

    Queued messages used to be heap ``bytes`` made by one thread and freed by another, seconds later under CPU
    load: glibc kept the arena grown to the largest backlog seen, and the node's RSS rose in steps through
    the run. The ring's pages past its first ``KEEP`` bytes go back to the OS whenever it empties (madvise),
    so memory follows the backlog and returns with it. ``used`` (guarded by ``cond``): bytes held, including
    the end of the ring skipped by a message that wrapped to the start."""

    KEEP = 4 << 20  # a multiple of the page size

    def __init__(self, size: int) -> None:
        self.size = max(int(size), 1)
        self._map = mmap.mmap(-1, self.size)
        self._view = memoryview(self._map)
        self.cond = threading.Condition()
        self.used = 0
        self._head = 0  # where the next message goes
        self._touched = 0  # [0, _touched) may be resident

    def put(self, data: bytes, failed: Callable[[], bool]) -> tuple[int, int, int, bytes | None]:
        """Wait for room (back-pressure), copy ``data`` in; the slot (start, size, skipped, own bytes) for
        ``get`` and ``release``. WriterError once ``failed()`` (the writer thread stopped)."""
        n = len(data)
        with self.cond:
            while True:
                if failed():
                    raise WriterError("recording failed while waiting for the writer thread")
                if n > self.size:
                    if not self.used:
                        self.used = n
                        return 0, n, 0, bytes(data)
                else:
                    start, skip = (self._head, 0) if self._head + n <= self.size else (0, self.size - self._head)
                    if self.used + skip + n <= self.size:
                        self.used += skip + n
                        self._head = start + n
                        self._touched = max(self._touched, self._head)
                        break
                self.cond.wait(0.1)
        self._view[start : start + n] = data  # the slot is ours: no madvise while used > 0
        return start, n, skip, None

    def get(self, slot: tuple[int, int, int, bytes | None]) -> bytes | memoryview:
        start, n, _, own = slot
        return own if own is not None else self._view[start : start + n]

    def release(self, slot: tuple[int, int, int, bytes | None]) -> None:
        with self.cond:
            self.used -= slot[1] + slot[2]
            if not self.used:
                self._head = 0
                if self._touched > self.KEEP and hasattr(mmap, "MADV_DONTNEED"):
                    self._map.madvise(mmap.MADV_DONTNEED, self.KEEP, self._touched - self.KEEP)
                    self._touched = self.KEEP
            self.cond.notify_all()

    def close(self) -> None:
        try:
            self._view.release()
            self._map.close()
        except BufferError:  # a view still referenced somewhere: the mapping goes with it
            pass


class _ChunkIndexSpill:
    """Stands in for mcap.Writer's in-memory list of chunk indexes: each index is serialized (~150 B) at once to
    an unnamed temporary file in the bag directory and read back, in blocks, when ``finish`` writes the
    summary. So a file's chunk index costs no memory while recording (the list held ~1 KB of Python
    objects per chunk: 20 MB/h at the node's rate); it goes to disk with the data, and vanishes with the
    process (reindex rebuilds a killed file's summary)."""

    BLOCK = 1 << 16

    def __init__(self, directory: Path) -> None:
        from mcap.data_stream import RecordBuilder

        self._builder = RecordBuilder()
        self._f = tempfile.TemporaryFile(dir=directory, prefix=".chunk-index-")
        self.count = 0

    def append(self, index: Any) -> None:
        index.write(self._builder)
        self._f.write(self._builder.end())
        self.count += 1

    def __len__(self) -> int:
        return self.count

    def __iter__(self) -> Any:
        """The serialized indexes, in blocks with the ``write(builder)`` of a record (all that finish uses)."""
        self._f.flush()
        self._f.seek(0)
        while block := self._f.read(self.BLOCK):
            yield _Serialized(block)
        self._f.seek(0, os.SEEK_END)

    def close(self) -> None:
        self._f.close()


@dataclass(frozen=True)
class _Serialized:
    data: bytes

    def write(self, builder: Any) -> None:
        builder.write(self.data)


def _reused_record_builder() -> Any:
    """mcap's RecordBuilder, but with one buffer for good: ``end`` returns a view of what was written and
    rewinds (mcap.Writer only checksums, compresses or writes that view before its next record). A view
    still referenced when the next record starts (gc.get_objects(), a debugger) makes that record start a
    new buffer instead (BytesIO refuses writes while a view exists, so written data never changes).

    mcap's own starts a new BytesIO per chunk that grows by reallocation, 1/8 at a time, to the chunk size,
    and ``end`` hands it over: in the writer thread's glibc arena those reallocations left a growing amount of
    free but resident memory (node soak: the writer thread's arena 15 -> 21 MB in one minute while the rest
    of the process stayed flat), and each chunk held 2-3 MB-size copies at once."""
    from io import BytesIO

    from mcap.data_stream import RecordBuilder

    class ReusedRecordBuilder(RecordBuilder):
        def start_record(self, opcode: Any) -> None:
            try:
                self._buffer.write(b"")  # BufferError while a view from end() is alive
            except BufferError:
                self._buffer = BytesIO()
            super().start_record(opcode)

        def end(self) -> memoryview:
            n = self._buffer.tell()
            self._buffer.seek(0)
            return self._buffer.getbuffer()[:n]

    return ReusedRecordBuilder()


def _adapt_mcap_writer(writer: Any, directory: Path) -> _ChunkIndexSpill | None:
    """Keep ``writer``'s (mcap.Writer's) memory flat: record builders that reuse their buffers, and its chunk
    index list replaced by a ``_ChunkIndexSpill`` (returned). A part this mcap version keeps otherwise is left
    as it is (None: the chunk index list stays, and grows); tests/model/test_writer_memory.py pins both."""
    from mcap.data_stream import RecordBuilder

    if type(getattr(writer, "_Writer__record_builder", None)) is RecordBuilder:
        writer._Writer__record_builder = _reused_record_builder()
    chunks: Any = getattr(writer, "_Writer__chunk_builder", None)
    if type(getattr(chunks, "record_writer", None)) is RecordBuilder:
        chunks.record_writer = _reused_record_builder()
    if type(getattr(writer, "_Writer__chunk_indices", None)) is not list or writer._Writer__chunk_indices:
        return None
    spill = _ChunkIndexSpill(directory)
    writer._Writer__chunk_indices = spill
    return spill


@dataclass
class _Topic:
    name: str
    type: str
    qos: list[QosProfile]
    definition: str
    hash: str
    count: int = 0
    channel_id: int = 0
    sequence: int = 0


@dataclass
class _File:
    path: Path
    writer: Any
    sink: _RawSink
    index: _ChunkIndexSpill | None = None
    schema_ids: dict[str, int] = field(default_factory=dict)
    start_ns: int | None = None
    end_ns: int | None = None
    count: int = 0


class BagWriter:
    """Write a rosbag2 MCAP bag.

    ``out_dir`` must not exist yet (or be empty). ``compression``: "none" | "lz4" | "zstd" (chunk compression
    inside the MCAP, as rosbag2's mcap storage does it). ``split_size_bytes`` / ``split_duration_s``: start a
    new ``.mcap`` file once the current one is that large / spans that much log time (0 = never).
    ``custom_data`` goes to ``metadata.yaml``'s ``custom_data``.
    """

    def __init__(
        self,
        out_dir: str | os.PathLike[str],
        compression: str = "zstd",
        split_size_bytes: int = 0,
        split_duration_s: float = 0.0,
        custom_data: dict[str, str] | None = None,
        *,
        chunk_size: int = 1 << 20,
        max_chunk_age_s: float = 0.5,
        metadata_period_s: float = 5.0,
        health_period_s: float = 0.25,
        threaded: bool = True,
        queue_limit: int = 10000,
        queue_limit_bytes: int = 32 << 20,
        switch_interval_s: float = 0.001,
    ) -> None:
        if compression not in COMPRESSIONS:
            raise WriterError(f"compression must be one of {', '.join(COMPRESSIONS)}, got {compression!r}")
        if not (split_size_bytes >= 0 and split_duration_s >= 0 and split_duration_s < 1e12):
            raise WriterError("split_size_bytes and split_duration_s must be finite and >= 0")
        from mcap.writer import CompressionType

        self._ctype = {"none": CompressionType.NONE, "lz4": CompressionType.LZ4, "zstd": CompressionType.ZSTD}[
            compression
        ]
        self.compression = compression
        self.path = checked_path(out_dir, WriterError)
        try:
            if self.path.exists() and (not self.path.is_dir() or any(self.path.iterdir())):
                raise WriterError(f"{self.path} already exists and is not an empty directory")
            self.path.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise WriterError(f"{self.path}: cannot create the bag directory: {exc.strerror or exc}") from None
        self.name = self.path.name
        self.split_size_bytes = int(split_size_bytes)
        self.split_duration_ns = int(split_duration_s * 1e9)
        self.custom_data: dict[str, str] = {str(k): str(v) for k, v in (custom_data or {}).items()}
        self.chunk_size = int(chunk_size)
        self.max_chunk_age_s = float(max_chunk_age_s)
        self.metadata_period_s = float(metadata_period_s)
        self.health_period_s = float(health_period_s)
        self._topics: dict[str, _Topic] = {}
        self._metadata: list[tuple[str, dict[str, str]]] = []
        self._files: list[_File] = []
        self._closed = False
        self._error: str | None = None
        self._lock = threading.Lock()
        self._chunk_opened: float | None = None
        self._next_metadata = time.monotonic() + self.metadata_period_s
        self._next_health = time.monotonic() + self.health_period_s
        self._open_file()
        if self.custom_data:  # also in the file itself, so that reindex after a crash recovers it
            self._add_metadata((CUSTOM_DATA_RECORD, dict(self.custom_data)))
        self._refresh_metadata()
        self.queue_limit_bytes = int(queue_limit_bytes)
        self._ring: _Ring | None = None
        self._queue: queue.Queue[Any] | None = None
        self._thread: threading.Thread | None = None
        if threaded:
            # The writer thread's Python work (chunk building, indexes) would otherwise hold the GIL for up
            # to the default 5 ms switch interval whenever the caller's thread (the node's timer) wants it:
            # measured p99 block work 6.3 ms -> 1.5 ms at 25.6 kHz with zstd. Process-wide, only lowered.
            if switch_interval_s and sys.getswitchinterval() > switch_interval_s:
                sys.setswitchinterval(switch_interval_s)
            self._ring = _Ring(self.queue_limit_bytes)
            self._queue = queue.Queue(maxsize=queue_limit)
            self._thread = threading.Thread(target=self._run, name="bag-writer", daemon=True)
            self._thread.start()

    # ------------------------------------------------------------------ public API

    @property
    def error(self) -> str | None:
        """Why the writer failed (one line), or None while it works."""
        return self._error

    @property
    def files(self) -> list[Path]:
        return [f.path for f in self._files]

    def register_topic(self, name: str, type_name: str, qos: list[QosProfile], definition: str, type_hash: str) -> None:
        """Declare a topic before writing to it: ``type_name`` 'pkg/msg/Type', the offered QoS profiles
        (rosbag2 dicts), the full ``ros2msg`` definition text and the RIHS01 type hash."""
        self._check()
        if name in self._topics:
            if self._topics[name].type != type_name:
                raise WriterError(f"topic {name} already added with type {self._topics[name].type}")
            return
        topic = _Topic(name, type_name, [dict(q) for q in qos], definition, type_hash)  # type: ignore[misc]
        with self._lock:  # the writer thread lists the topics for metadata.yaml
            self._topics[name] = topic  # visible to write at once; the channel is registered in order
        self._call(self._register, topic)

    def write_serialized(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int | None = None) -> None:
        """Record a CDR-serialized message at ``log_time_ns`` (ns since the epoch of the clock the node uses;
        rosbag2 records the receive time)."""
        self._check()
        if topic not in self._topics:
            raise WriterError(f"unknown topic {topic!r}: register the topic first")
        t = int(log_time_ns)
        pub = t if publish_time_ns is None else int(publish_time_ns)
        if not isinstance(data, bytes | bytearray):  # (a memoryview may count items, not bytes)
            data = bytes(data)
        if self._ring is None:
            self._call(self._write, topic, bytes(data), t, pub)
        else:  # back-pressure: waits while queue_limit_bytes are queued
            self._call(self._write_queued, topic, self._ring.put(data, lambda: self._error is not None), t, pub)

    @property
    def backlog_bytes(self) -> int:
        """Message bytes queued for the writer thread and not yet written."""
        return 0 if self._ring is None else self._ring.used

    def add_metadata(self, name: str, data: dict[str, str], repeat: bool = True) -> None:
        """Store a key/value MCAP metadata record, repeated in every later split file unless ``repeat`` is
        False (then it is written once and not kept in memory: a record in parts, e.g. the node's fault
        timeline; readers merge the records of one name)."""
        self._check()
        rec = (str(name), {str(k): str(v) for k, v in data.items()})
        self._call(self._add_metadata if repeat else self._add_metadata_once, rec)

    def update_custom_data(self, data: dict[str, str]) -> None:
        """Add/replace entries of metadata.yaml's custom_data."""
        with self._lock:
            self.custom_data.update({str(k): str(v) for k, v in data.items()})

    def flush(self) -> None:
        """Close the open chunk now (it reaches the OS)."""
        self._check()
        self._call(self._flush_chunk)
        if self._queue is not None:
            self._queue.join()
        self._check()

    def close(self) -> Path:
        """Finish every file (summary + index) and write metadata.yaml. Idempotent; returns the bag dir;
        WriterError if the recording failed (what could be finished is)."""
        if self._closed:
            if self._error is not None:
                raise WriterError(f"recording failed: {self._error}")
            return self.path
        self._closed = True
        if self._thread is not None and self._queue is not None:
            self._queue.put(_STOP)
            self._thread.join()
            cast(_Ring, self._ring).close()
        if self._files:
            self._guard(self._finish_file, self._files[-1])
        self._guard(self._refresh_metadata)
        if self._error is not None:
            raise WriterError(f"recording failed: {self._error}")
        return self.path

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ internals

    def _check(self) -> None:
        if self._error is not None:
            raise WriterError(f"recording failed: {self._error}")
        if self._closed:
            raise WriterError("the bag writer is closed")

    def _call(self, fn: Callable[..., None], *args: Any) -> None:
        if self._queue is None:
            self._guard(fn, *args)
            self._housekeeping()
            self._check()
        else:
            self._queue.put((fn, args))

    def _run(self) -> None:
        q = self._queue
        assert q is not None
        while True:
            timeout = self._next_health - time.monotonic()
            if self._chunk_opened is not None:
                timeout = min(timeout, self._chunk_opened + self.max_chunk_age_s - time.monotonic())
            try:
                item = q.get(timeout=max(0.0, timeout))
            except queue.Empty:
                self._housekeeping()
                continue
            try:
                if item is _STOP:
                    return
                fn, args = item
                self._guard(fn, *args)
                self._housekeeping()
            finally:
                if item is not _STOP and item[0] == self._write_queued:
                    cast(_Ring, self._ring).release(item[1][1])
                q.task_done()

    def _guard(self, fn: Callable[..., None], *args: Any) -> None:
        if self._error is not None:
            return
        try:
            fn(*args)
        except WriterError as exc:
            self._error = str(exc)
        except Exception as exc:  # OSError (disk full, directory gone), mcap / compressor errors
            text = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
            self._error = f"{type(exc).__name__}: {' '.join(str(text).split())[:160]}"

    def _housekeeping(self) -> None:
        now = time.monotonic()
        if self._chunk_opened is not None and now - self._chunk_opened >= self.max_chunk_age_s:
            self._guard(self._flush_chunk)
        if now >= self._next_health:
            self._next_health = now + self.health_period_s
            self._guard(self._check_health)
        if now >= self._next_metadata:
            self._next_metadata = now + self.metadata_period_s
            self._guard(self._refresh_metadata)

    def _check_health(self) -> None:
        if not self.path.is_dir():
            raise WriterError(f"bag directory {self.path} vanished")
        if not os.access(self.path, os.W_OK | os.X_OK):
            raise WriterError(f"bag directory {self.path} is not writable")
        if self._files and not self._files[-1].sink.linked():
            raise WriterError(f"{self._files[-1].path.name} was deleted")

    def _flush_chunk(self) -> None:
        if self._files and self._chunk_opened is not None:
            self._chunk_opened = None
            self._files[-1].writer.flush()

    def _open_file(self) -> None:
        from mcap.writer import Writer

        path = self.path / f"{self.name}_{len(self._files)}.mcap"
        sink = _RawSink(path)
        writer = Writer(
            cast(IO[bytes], sink),
            chunk_size=self.chunk_size,
            compression=self._ctype,
            enable_crcs=True,
            enable_data_crcs=True,
        )
        index = _adapt_mcap_writer(writer, self.path)
        writer.start(profile="ros2", library=LIBRARY)
        f = _File(path, writer, sink, index)
        self._files.append(f)
        for name, data in self._metadata:
            writer.add_metadata(name, data)
        with self._lock:
            topics = list(self._topics.values())
        for topic in topics:
            if topic.channel_id:  # registered in the previous file
                self._register_in(f, topic)

    def _register_in(self, f: _File, topic: _Topic) -> None:
        if topic.type not in f.schema_ids:
            f.schema_ids[topic.type] = f.writer.register_schema(topic.type, "ros2msg", topic.definition.encode("utf-8"))
        topic.channel_id = f.writer.register_channel(
            topic.name,
            "cdr",
            f.schema_ids[topic.type],
            {
                "offered_qos_profiles": emit_yaml(topic.qos).rstrip("\n") if topic.qos else "",
                "topic_type_hash": topic.hash,
            },
        )

    def _register(self, topic: _Topic) -> None:
        self._register_in(self._files[-1], topic)

    def _add_metadata(self, rec: tuple[str, dict[str, str]]) -> None:
        self._metadata.append(rec)
        self._add_metadata_once(rec)

    def _add_metadata_once(self, rec: tuple[str, dict[str, str]]) -> None:
        self._files[-1].writer.add_metadata(*rec)

    def _write_queued(self, name: str, slot: tuple[int, int, int, bytes | None], log_ns: int, pub_ns: int) -> None:
        self._write(name, cast(_Ring, self._ring).get(slot), log_ns, pub_ns)

    def _write(self, name: str, data: bytes | memoryview, log_ns: int, pub_ns: int) -> None:
        f = self._files[-1]
        if f.count and (
            (self.split_size_bytes and f.sink.tell() >= self.split_size_bytes)
            or (self.split_duration_ns and f.start_ns is not None and log_ns - f.start_ns >= self.split_duration_ns)
        ):
            self._finish_file(f)
            self._open_file()
            self._refresh_metadata()
            f = self._files[-1]
        topic = self._topics[name]
        topic.sequence += 1
        f.writer.add_message(topic.channel_id, log_ns, data, pub_ns, topic.sequence)
        if self._chunk_opened is None:
            self._chunk_opened = time.monotonic()
        topic.count += 1
        f.count += 1
        f.start_ns = log_ns if f.start_ns is None else min(f.start_ns, log_ns)
        f.end_ns = log_ns if f.end_ns is None else max(f.end_ns, log_ns)

    def _metadata_dict(self) -> BagMetadata:
        files = [
            FileInfo(f.path.name, f.start_ns or 0, (f.end_ns or 0) - (f.start_ns or 0), f.count) for f in self._files
        ]
        with self._lock:
            topics = [TopicInfo(t.name, t.type, t.qos, t.hash, t.count, "cdr") for t in self._topics.values()]
            custom = dict(self.custom_data)
        return build_metadata(files, topics, custom)

    def _refresh_metadata(self) -> None:
        write_metadata(self.path, self._metadata_dict())

    def _finish_file(self, f: _File) -> None:
        try:
            f.writer.add_metadata(ROSBAG2_RECORD, {"serialized_metadata": emit_yaml(self._metadata_dict())})
            f.writer.finish()
        finally:
            f.sink.close()
            if f.index is not None:
                f.index.close()
            self._chunk_opened = None
