"""The bag room without ROS: write a bag with ``compander_model.rosbag2.BagWriter`` from messages that rosbags
(an independent, pure-Python CDR serializer) encoded, read it back with the loader, in a process that never
imports rclpy."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

MSG_DIR = Path(__file__).resolve().parents[2] / "ros2_ws" / "src" / "compander_interfaces" / "msg"
NAMES = ("WaveformBlock", "KeyphasorEvent", "KeyphasorEvents", "ActiveFault", "FaultState")

WRITE_AND_LOAD = r"""
import json, sys
import numpy as np
from pathlib import Path
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from compander_model.bag import load_bag
from compander_model.rosbag2 import BagWriter, open_bag

msg_dir, bag = Path(sys.argv[1]), Path(sys.argv[2])
store = get_typestore(Stores.ROS2_JAZZY)
types = {}
for name in sys.argv[3].split(","):
    types.update(get_types_from_msg((msg_dir / f"{name}.msg").read_text(), f"compander_interfaces/msg/{name}"))
store.register(types)
T = store.types
Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
wave_t, fault_t = "compander_interfaces/msg/WaveformBlock", "compander_interfaces/msg/FaultState"
qos = [{"history": "keep_last", "depth": 10, "reliability": "reliable", "durability": "volatile",
        "deadline": {"sec": 9223372036, "nsec": 854775807}, "lifespan": {"sec": 9223372036, "nsec": 854775807},
        "liveliness": "automatic", "liveliness_lease_duration": {"sec": 9223372036, "nsec": 854775807},
        "avoid_ros_namespace_conventions": False}]
rng = np.random.default_rng(3)
values = rng.normal(size=(2, 40))
with BagWriter(bag, compression="zstd", chunk_size=4096) as w:
    w.register_topic("/probes", wave_t, qos, (msg_dir / "WaveformBlock.msg").read_text(), "RIHS01_x")
    w.register_topic("/faults", fault_t, qos, (msg_dir / "FaultState.msg").read_text(), "RIHS01_y")
    fault = T[fault_t](header=Header(stamp=Time(sec=0, nanosec=0), frame_id="faults"),
                       effective_sample_index=0, change="start", active=[])
    w.write_serialized("/faults", bytes(store.serialize_cdr(fault, fault_t)), 1)
    for k in range(10):
        msg = T[wave_t](header=Header(stamp=Time(sec=0, nanosec=k), frame_id="probes"), sample_rate_hz=1000.0,
                        first_sample_index=4 * k, num_samples=4, channel_names=["a", "b"], channel_units=["m", "m"],
                        data=np.ascontiguousarray(values[:, 4 * k : 4 * k + 4]).ravel())
        w.write_serialized("/probes", bytes(store.serialize_cdr(msg, wave_t)), 1_000 + k)
d = load_bag(bag)
assert np.array_equal(d.channels["a"], values[0]) and np.array_equal(d.channels["b"], values[1])
assert len(d.t) == 40 and d.fault_labels == []
b = open_bag(bag)
assert [t.name for t in b.topics.values()] == ["/probes", "/faults"] and b.topics["/probes"].offered_qos_profiles == qos
print(json.dumps({"rclpy": "rclpy" in sys.modules, "samples": len(d.t)}))
"""


def test_write_and_load_without_ros(tmp_path):
    pytest.importorskip("rosbags")
    pytest.importorskip("mcap")
    out = subprocess.run(
        [sys.executable, "-c", WRITE_AND_LOAD, str(MSG_DIR), str(tmp_path / "bag"), ",".join(NAMES)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result == {"rclpy": False, "samples": 40}


def test_metadata_emitter_round_trip_without_ros(tmp_path):
    from compander_model.rosbag2.metadata import (
        FileInfo,
        TopicInfo,
        build_metadata,
        read_metadata,
        write_metadata,
    )

    (tmp_path / "b_0.mcap").write_bytes(b"")
    meta = build_metadata(
        [FileInfo("b_0.mcap", 5, 10, 3)],
        [TopicInfo("/x", "std_msgs/msg/String", [], "RIHS01_ab", 3)],
        {"text": 'multi\nline: "q" # not a comment', "n": "123"},
    )
    write_metadata(tmp_path, meta)
    assert read_metadata(tmp_path) == meta
    assert np.isclose(read_metadata(tmp_path)["duration"]["nanoseconds"], 10)


def _overlapping_mcap(path: Path, compression: str) -> None:
    """Three ros2msg/cdr channels; log times out of order, so that chunks overlap in time."""
    from mcap.writer import CompressionType, Writer

    rng = np.random.default_rng(5)
    codec = {"none": CompressionType.NONE, "lz4": CompressionType.LZ4, "zstd": CompressionType.ZSTD}[compression]
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=2048, compression=codec)
        w.start(profile="ros2", library="test")
        sid = w.register_schema("std_msgs/msg/String", "ros2msg", b"string data\n")
        cids = [w.register_channel(f"/t{k}", "cdr", sid, {}) for k in range(3)]
        times = rng.permutation(600) * 1000 + 10**9  # unique log times, shuffled
        for i, t in enumerate(times):
            data = b"\x00\x01\x00\x00" + rng.bytes(int(rng.integers(1, 400)))
            w.add_message(cids[i % 3], int(t), data, int(t), sequence=i)
        w.finish()


@pytest.mark.parametrize("compression", ["none", "lz4", "zstd"])
def test_log_time_order_is_mcaps_order(tmp_path, compression):
    """The replay's log-time read (our chunk walk) gives exactly what mcap's own reader gives: all messages,
    overlapping chunks merged by log time, a topic filter applied."""
    pytest.importorskip("mcap")
    from compander_model.rosbag2 import open_bag
    from mcap.reader import make_reader

    path = tmp_path / "overlap.mcap"
    _overlapping_mcap(path, compression)
    bag = open_bag(path)
    assert len(bag.summaries[0].chunk_indexes) > 10
    for topics in (None, ["/t0", "/t2"]):
        with open(path, "rb") as f:
            ref = [
                (c.topic, m.log_time, m.data) for _s, c, m in make_reader(f).iter_messages(topics, log_time_order=True)
            ]
        ours = [(m.topic, m.log_time_ns, m.data) for m in bag.messages(topics, log_time_order=True)]
        assert ours == ref and len(ours) == (600 if topics is None else 400)
        assert [t for _c, t, _d in ours] == sorted(t for _c, t, _d in ours)


def test_log_time_order_refuses_a_chunk_changed_after_opening(tmp_path):
    pytest.importorskip("mcap")
    from compander_model.rosbag2 import ReaderError, open_bag

    path = tmp_path / "overlap.mcap"
    _overlapping_mcap(path, "zstd")
    bag = open_bag(path)
    ci = bag.summaries[0].chunk_indexes[4]
    data = bytearray(path.read_bytes())
    data[ci.chunk_start_offset + ci.chunk_length - 20] ^= 0x40  # inside the compressed records
    path.write_bytes(bytes(data))
    with pytest.raises(ReaderError, match="corrupt data"):
        for _m in bag.messages(log_time_order=True):
            pass


def test_bag_room_and_replay_do_not_load_the_physics():
    """The bag room, the argument helpers and the node's replay import without numpy/scipy's linear algebra
    (compander_model's physics names load on first use): the replay's start-up CPU was 1.7 s, now ~0.1 s."""
    code = (
        "import sys, importlib.util as u\n"
        "import compander_model.rosbag2, compander_model.cli_args, compander_model.rosbag2.__main__\n"
        "if u.find_spec('rclpy') is not None:\n"
        "    import compander_sim_node.replay\n"
        "print(sorted(m for m in ('scipy', 'compander_model.simulator') if m in sys.modules))\n"
        "import compander_model as cm\n"
        "print(all(getattr(cm, n) is not None for n in cm.__all__), cm.Simulator.__module__)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split("\n")
    assert out[0] == "[]", out
    assert out[1] == "True compander_model.simulator", out
