"""Issue 10, memory while recording: the bag writer's queue is bounded in bytes (a starved writer thread makes
the caller wait instead of holding the run in memory), and the node's fault timeline leaves memory in parts
that the bag reader merges back into one whole ``fault_timeline`` record, across split files."""

from __future__ import annotations

import json
import os
import threading
import time

from compander_model.rosbag2 import BagWriter, open_bag
from compander_sim_node.model_setup import TIMELINE_RECORD, TimelineSpill, timeline_entries

from compander_model import FaultSpec, Simulator

HASH = "RIHS01_" + "0" * 64


def test_writer_queue_is_bounded_in_bytes(tmp_path):
    limit, size, n = 1_000_000, 100_000, 60
    w = BagWriter(tmp_path / "bag", "none", queue_limit_bytes=limit)
    w.register_topic("/t", "pkg/msg/T", [], "uint8[] data", HASH)
    gate, original = threading.Event(), w._write

    def slow_write(*args):  # the writer thread starved (CPU load, slow disk)
        gate.wait()
        original(*args)

    w._write = slow_write  # type: ignore[method-assign]
    done = threading.Event()

    def produce():
        for i in range(n):
            w.write_serialized("/t", bytes([i % 251]) * size, 1_000 + i)
        done.set()

    producer = threading.Thread(target=produce)
    producer.start()
    deadline = time.monotonic() + 5.0
    while w.backlog_bytes < limit - size and time.monotonic() < deadline:
        time.sleep(0.01)
    time.sleep(0.2)
    assert not done.is_set(), "the caller must wait once queue_limit_bytes are queued"
    assert limit - size <= w.backlog_bytes <= limit  # the old writer would hold all 60 (6 MB) here
    gate.set()
    producer.join(10.0)
    assert done.is_set()
    w.close()
    assert w.backlog_bytes == 0
    assert open_bag(tmp_path / "bag").topics["/t"].message_count == n  # back-pressure loses nothing


def test_fault_timeline_leaves_memory_in_parts_and_reads_back_whole(tmp_path):
    sim = Simulator(fs_hz=2560.0)
    spill = TimelineSpill(part=4)
    w = BagWriter(tmp_path / "bag", "zstd", split_size_bytes=20_000, threaded=False, chunk_size=4096)
    w.register_topic("/t", "pkg/msg/T", [], "uint8[] data", HASH)
    all_events, parts = [], 0
    for k in range(11):
        rec = sim.inject(FaultSpec("imbalance", "pinion2", {"amount_kg_m": 1e-5 * (1 + k % 3)}))
        sim.advance(64)
        sim.clear(rec.id)
        all_events += sim.fault_timeline
        part = spill.take(sim)
        assert sim.fault_timeline == []  # drained: the simulator keeps nothing
        assert spill.pending < spill.part  # at most one part in memory
        if part is not None:
            w.add_metadata(TIMELINE_RECORD, part, repeat=False)
            parts += 1
        w.write_serialized("/t", os.urandom(10_000), 10_000 + k)  # 10 KB: a split every ~2 changes
    rest = spill.take(sim, final=True)
    assert rest is not None and spill.take(sim, final=True) is None
    w.add_metadata(TIMELINE_RECORD, rest, repeat=False)
    w.close()
    bag = open_bag(tmp_path / "bag")
    assert len(bag.files) > 3 and parts == 5  # 22 events in parts of 4, across split files
    record = bag.records[TIMELINE_RECORD]
    assert record == timeline_entries(all_events)  # whole, in order, numbered across the parts
    assert [json.loads(record[key])["action"] for key in sorted(record)] == ["inject", "clear"] * 11
    assert spill.count == 22


def _write_chunks(w: BagWriter, first: int, n: int, channels: int = 7) -> None:
    for i in range(first, first + n):  # one chunk: one message per channel
        for c in range(channels):
            w.write_serialized(f"/t{c}", bytes([i % 251]) * 64, 1_000 + 10 * i + c)
        w.flush()


def test_chunk_index_memory_stays_flat_and_the_summary_is_whole(tmp_path):
    """The MCAP summary needs one chunk index per chunk; mcap.Writer kept them as Python objects (~1 KB each
    with their message-index offsets; the node closes ~6 chunks/s). Now they wait on disk: 3,000 more chunks
    cost < 0.1 KB each of traced memory (main: ~0.9 KB each, > 2.5 MB), and the file's summary indexes every chunk."""
    import tracemalloc

    from compander_model.rosbag2.reader import read_summary

    channels, warm, more = 7, 200, 3_000
    w = BagWriter(tmp_path / "bag", "none", threaded=False, metadata_period_s=1e9)
    for c in range(channels):
        w.register_topic(f"/t{c}", "pkg/msg/T", [], "uint8[] data", HASH)
    _write_chunks(w, 0, warm, channels)
    tracemalloc.start()
    try:
        before = tracemalloc.take_snapshot()
        _write_chunks(w, warm, more, channels)
        after = tracemalloc.take_snapshot()
    finally:
        tracemalloc.stop()
    grown = sum(s.size_diff for s in after.compare_to(before, "filename"))
    assert grown < 0.1e3 * more, f"{grown / more:.0f} B of traced memory per chunk"
    w.close()
    summary = read_summary(w.files[0])
    assert len(summary.chunk_indexes) == summary.statistics.chunk_count == warm + more
    assert all(len(ci.message_index_offsets) == channels for ci in summary.chunk_indexes)
    assert [ci.message_start_time for ci in summary.chunk_indexes[:2]] == [1_000, 1_010]
    assert not [p for p in (tmp_path / "bag").iterdir() if p.suffix not in (".mcap", ".yaml")]  # no index file left
    bag = open_bag(tmp_path / "bag")
    assert [bag.topics[f"/t{c}"].message_count for c in range(channels)] == [warm + more] * channels


def test_record_builders_keep_one_buffer_and_survive_a_held_view(tmp_path):
    """mcap's record builders started a new buffer per chunk, grown by reallocation to the chunk size (glibc
    kept the writer thread's arena growing); ours keep one. A view of a finished chunk that is still held
    (gc.get_objects() did it in a diagnostic run) makes the next record start a fresh buffer instead of failing."""
    import gc

    w = BagWriter(tmp_path / "bag", "zstd", threaded=False, chunk_size=4096)
    w.register_topic("/t", "pkg/msg/T", [], "uint8[] data", HASH)
    builders = (w._files[-1].writer._Writer__record_builder, w._files[-1].writer._Writer__chunk_builder.record_writer)
    w.write_serialized("/t", os.urandom(5000), 1_000)  # > chunk_size: one chunk
    buffers = [b._buffer for b in builders]
    for i in range(1, 200):
        w.write_serialized("/t", os.urandom(5000), 1_000 + i)
    assert all(b._buffer is buf for b, buf in zip(builders, buffers, strict=True))  # the same two for 200 chunks
    held = [o for o in gc.get_objects() if isinstance(o, memoryview)]  # keeps any live view alive
    held.append(builders[0].end())  # and one for sure
    for i in range(200, 210):
        w.write_serialized("/t", os.urandom(5000), 1_000 + i)
    assert builders[0]._buffer is not buffers[0]  # the held one stays as it is; writing went on in a fresh one
    del held
    w.close()
    assert open_bag(tmp_path / "bag").topics["/t"].message_count == 210
