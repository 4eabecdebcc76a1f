"""Record ROS 2 messages into a rosbag2 (Jazzy) MCAP bag directory.

Layout (what ``ros2 bag record -s mcap`` writes): ``<out_dir>/metadata.yaml`` (version 9) and
``<out_dir>/<name>_<k>.mcap`` with profile ``ros2``, one ``ros2msg`` schema per type (full definition text
with nested types), ``cdr`` channels carrying ``offered_qos_profiles`` and ``topic_type_hash``, and the
``rosbag2`` metadata record (``serialized_metadata``) that rosbag2 adds on close.

Crash safety: messages are grouped in chunks of ``chunk_size`` bytes (uncompressed), and a chunk is also
closed once it is ``max_chunk_age_s`` old; a closed chunk goes straight to the OS (unbuffered file), so a
SIGKILL loses at most the open chunk: <= ``max_chunk_age_s`` (0.5 s) of data. ``python -m
compander_sim_node.bag_tools reindex BAG`` then rebuilds the summary and ``metadata.yaml``.

Writing (chunk building, compression, file I/O) runs on a background thread so that the caller (the node's
timer) only pays for serialization and a queue put; with that thread running the interpreter's GIL switch
interval is lowered to 1 ms (process-wide; ``switch_interval_s``), so it never holds up the caller for long.
"""

from __future__ import annotations

import os
import queue
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from . import bag_tools as bt
from .bag_cdr import clean_serialized
from .bag_qos import qos_to_dict
from .bag_yaml import emit_yaml

COMPRESSIONS = ("none", "lz4", "zstd")
LIBRARY = "compander_sim_node.recorder"
CUSTOM_DATA_RECORD = bt.CUSTOM_DATA_RECORD
_STOP = object()
_FLUSH = object()


class RecorderError(RuntimeError):
    pass


class _RawSink:
    """Unbuffered file sink for mcap.Writer: every write reaches the kernel (survives SIGKILL)."""

    def __init__(self, path: Path) -> None:
        self._f = open(path, "xb", buffering=0)  # noqa: SIM115 - closed in close()
        self._pos = 0

    def write(self, data: bytes) -> int:
        view = memoryview(data)
        while view:
            n = self._f.write(view)
            view = view[n:]
            self._pos += n
        return len(data)

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        pass

    def close(self) -> None:
        self._f.close()


@dataclass
class _Topic:
    name: str
    type: str
    qos: list[dict[str, Any]]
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
    schema_ids: dict[str, int] = field(default_factory=dict)
    start_ns: int | None = None
    end_ns: int | None = None
    count: int = 0
    opened_mono: float = 0.0


class BagRecorder:
    """Write a rosbag2 MCAP bag.

    ``out_dir`` must not exist yet (or be empty). ``compression``: "none" | "lz4" | "zstd" (chunk
    compression inside the MCAP, as rosbag2's mcap storage does it). ``split_size_bytes`` /
    ``split_duration_s``: start a new ``.mcap`` file once the current one is that large / spans that much log
    time (0 = never). ``custom_data`` goes to ``metadata.yaml``'s ``custom_data``.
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
        threaded: bool = True,
        queue_limit: int = 10000,
        switch_interval_s: float = 0.001,
    ) -> None:
        if compression not in COMPRESSIONS:
            raise ValueError(f"compression must be one of {COMPRESSIONS}, got {compression!r}")
        if split_size_bytes < 0 or split_duration_s < 0 or split_duration_s != split_duration_s:
            raise ValueError("split_size_bytes and split_duration_s must be >= 0")
        from mcap.writer import CompressionType

        if compression == "zstd" and not bt.ensure_zstd():
            raise RecorderError("zstd compression needs 'zstandard' or the standard-library zstd module")
        self._ctype = {
            "none": CompressionType.NONE,
            "lz4": CompressionType.LZ4,
            "zstd": CompressionType.ZSTD,
        }[compression]
        self.compression = compression
        self.path = Path(out_dir)
        if self.path.exists() and (not self.path.is_dir() or any(self.path.iterdir())):
            raise RecorderError(f"{self.path} already exists and is not an empty directory")
        self.path.mkdir(parents=True, exist_ok=True)
        self.name = self.path.name
        self.split_size_bytes = int(split_size_bytes)
        self.split_duration_ns = int(split_duration_s * 1e9)
        self.custom_data: dict[str, str] = {str(k): str(v) for k, v in (custom_data or {}).items()}
        self.chunk_size = int(chunk_size)
        self.max_chunk_age_s = float(max_chunk_age_s)
        self._topics: dict[str, _Topic] = {}
        self._metadata: list[tuple[str, dict[str, str]]] = []
        self._files: list[_File] = []
        self._closed = False
        self._error: BaseException | None = None
        self._lock = threading.Lock()
        self._chunk_opened: float | None = None
        self._serialize = None
        self._open_file()
        if self.custom_data:  # also in the file itself, so that reindex after a crash recovers it
            self._add_metadata((CUSTOM_DATA_RECORD, dict(self.custom_data)))
        self._queue: queue.Queue | None = None
        self._thread: threading.Thread | None = None
        if threaded:
            # The writer thread's Python work (chunk building, indexes) would otherwise hold the GIL for up
            # to the default 5 ms switch interval whenever the caller's thread (the node's timer) wants it:
            # measured p99 block work 6.3 ms -> 1.5 ms at 25.6 kHz with zstd. Process-wide, only lowered.
            if switch_interval_s and sys.getswitchinterval() > switch_interval_s:
                sys.setswitchinterval(switch_interval_s)
            self._queue = queue.Queue(maxsize=queue_limit)
            self._thread = threading.Thread(target=self._run, name="bag-recorder", daemon=True)
            self._thread.start()

    # ------------------------------------------------------------------ public API

    def add_topic(self, name: str, type_name: str, qos: Any = None) -> None:
        """Declare a topic before writing to it. ``type_name`` "pkg/msg/Type"; ``qos``: the rclpy
        QoSProfile the publisher offers (or a list of them, or rosbag2 dicts; None = rclpy default)."""
        self._check()
        full = bt.normalize_type_name(type_name)
        if name in self._topics:
            if self._topics[name].type != full:
                raise RecorderError(f"topic {name} already added with type {self._topics[name].type}")
            return
        if qos is None:
            from rclpy.qos import QoSProfile

            qos = QoSProfile(depth=10)
        profiles = [qos_to_dict(q) for q in (qos if isinstance(qos, list | tuple) else [qos])]
        topic = _Topic(name, full, profiles, bt.message_definition(full), bt.type_hash(full))
        self._topics[name] = topic  # visible to write() at once; the channel is registered in order
        self._call(self._register, topic)

    def write(self, topic: str, msg: Any, log_time_ns: int, publish_time_ns: int | None = None) -> None:
        """Serialize ``msg`` (CDR, rclpy) and record it at ``log_time_ns`` (ns since the epoch of the
        clock the node uses; rosbag2 records the receive time)."""
        if self._serialize is None:
            from rclpy.serialization import serialize_message

            self._serialize = serialize_message
        data = clean_serialized(msg, self._serialize(msg))  # exact length, zero padding
        self.write_serialized(topic, data, log_time_ns, publish_time_ns)

    def write_serialized(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int | None = None) -> None:
        """Record an already CDR-serialized message."""
        self._check()
        if topic not in self._topics:
            raise RecorderError(f"unknown topic {topic!r}: call add_topic first")
        t = int(log_time_ns)
        self._call(self._write, topic, bytes(data), t, t if publish_time_ns is None else int(publish_time_ns))

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """Store a key/value MCAP metadata record (repeated in every split file)."""
        self._check()
        rec = (str(name), {str(k): str(v) for k, v in data.items()})
        self._call(self._add_metadata, rec)

    def update_custom_data(self, data: dict[str, str]) -> None:
        """Add/replace entries of metadata.yaml's custom_data (written at close)."""
        with self._lock:
            self.custom_data.update({str(k): str(v) for k, v in data.items()})

    def flush(self) -> None:
        """Close the open chunk now (it reaches the OS)."""
        self._check()
        self._call(self._flush_chunk)
        if self._queue is not None:
            self._queue.join()

    @property
    def files(self) -> list[Path]:
        return [f.path for f in self._files]

    def close(self) -> Path:
        """Finish every file (summary + index) and write metadata.yaml. Idempotent; returns the bag dir."""
        if self._closed:
            return self.path
        self._closed = True
        if self._thread is not None:
            self._queue.put(_STOP)
            self._thread.join()
        if self._files:
            self._finish_file(self._files[-1])
        bt.write_metadata(self.path, self._metadata_dict())
        if self._error is not None:
            raise RecorderError(f"recording failed: {self._error}") from self._error
        return self.path

    def __enter__(self) -> BagRecorder:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    # ------------------------------------------------------------------ internals

    def _check(self) -> None:
        if self._closed:
            raise RecorderError("recorder is closed")
        if self._error is not None:
            raise RecorderError(f"recording failed: {self._error}") from self._error

    def _call(self, fn: Any, *args: Any) -> None:
        if self._queue is None:
            fn(*args)
            self._maybe_age_flush()
        else:
            self._queue.put((fn, args))

    def _run(self) -> None:
        q = self._queue
        while True:
            timeout = None
            if self._chunk_opened is not None:
                timeout = max(0.0, self._chunk_opened + self.max_chunk_age_s - time.monotonic())
            try:
                item = q.get(timeout=timeout)
            except queue.Empty:
                self._guard(self._flush_chunk)
                continue
            try:
                if item is _STOP:
                    return
                fn, args = item
                self._guard(fn, *args)
                self._maybe_age_flush()
            finally:
                q.task_done()

    def _guard(self, fn: Any, *args: Any) -> None:
        if self._error is not None:
            return
        try:
            fn(*args)
        except BaseException as exc:  # noqa: BLE001 - reported to the caller on the next call
            self._error = exc

    def _maybe_age_flush(self) -> None:
        if self._chunk_opened is not None and time.monotonic() - self._chunk_opened >= self.max_chunk_age_s:
            self._guard(self._flush_chunk)

    def _flush_chunk(self) -> None:
        if self._files and self._chunk_opened is not None:
            self._files[-1].writer.flush()
        self._chunk_opened = None

    def _file_name(self, k: int) -> str:
        return f"{self.name}_{k}.mcap"

    def _open_file(self) -> None:
        from mcap.writer import Writer

        path = self.path / self._file_name(len(self._files))
        sink = _RawSink(path)
        writer = Writer(sink, chunk_size=self.chunk_size, compression=self._ctype, enable_crcs=True)
        writer.start(profile="ros2", library=LIBRARY)
        f = _File(path, writer, sink, opened_mono=time.monotonic())
        self._files.append(f)
        for name, data in self._metadata:
            writer.add_metadata(name, data)
        for topic in self._topics.values():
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
        self._files[-1].writer.add_metadata(*rec)

    def _write(self, name: str, data: bytes, log_ns: int, pub_ns: int) -> None:
        f = self._files[-1]
        if f.count and (
            (self.split_size_bytes and f.sink.tell() >= self.split_size_bytes)
            or (self.split_duration_ns and log_ns - f.start_ns >= self.split_duration_ns)
        ):
            self._finish_file(f)
            self._open_file()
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

    def _file_infos(self) -> list[bt.FileInfo]:
        return [
            bt.FileInfo(
                f.path.name,
                f.start_ns or 0,
                (f.end_ns - f.start_ns) if f.start_ns is not None else 0,
                f.count,
            )
            for f in self._files
        ]

    def _metadata_dict(self) -> dict[str, Any]:
        topics = [bt.TopicInfo(t.name, t.type, t.qos, t.hash, t.count, "cdr") for t in self._topics.values()]
        with self._lock:
            custom = dict(self.custom_data)
        return bt.build_metadata(self._file_infos(), topics, custom)

    def _finish_file(self, f: _File) -> None:
        try:
            f.writer.add_metadata("rosbag2", {"serialized_metadata": emit_yaml(self._metadata_dict())})
            f.writer.finish()
        finally:
            f.sink.close()
            self._chunk_opened = None
