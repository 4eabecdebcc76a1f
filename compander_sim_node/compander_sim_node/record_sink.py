"""Optional recording of every published message through compander_sim_node.recorder.BagRecorder.

The recorder module belongs to the recording feature (issue 4); when it is not installed the node runs
without recording and says so once. Errors raised inside an installed recorder are not masked.
"""

from __future__ import annotations

import importlib
import importlib.util
import time
from pathlib import Path

RECORDER_MODULE = "compander_sim_node.recorder"
MB = 1_000_000


def recorder_class():
    """BagRecorder, or None when the recorder module is not part of this installation."""
    if importlib.util.find_spec(RECORDER_MODULE) is None:
        return None
    return importlib.import_module(RECORDER_MODULE).BagRecorder


def default_bag_dir(now_s: float | None = None) -> Path:
    stamp = time.strftime("%Y%m%d_%H%M%S", time.gmtime(time.time() if now_s is None else now_s))
    return Path("bags") / f"compander_{stamp}"


def type_name(msg_class) -> str:
    """'compander_interfaces/msg/WaveformBlock' for the generated message class."""
    package = msg_class.__module__.split(".")[0]
    return f"{package}/msg/{msg_class.__name__}"


class RecordSink:
    """Forwards (topic, message, log time) to a BagRecorder; topics are registered from publishers."""

    def __init__(self, recorder):
        self._rec = recorder
        self.path = None

    @classmethod
    def open(cls, values: dict, custom_data: dict[str, str]):
        """A sink for the record_* parameters, or None when recording is off; RuntimeError if unavailable."""
        if not values["record"]:
            return None
        bag_recorder = recorder_class()
        if bag_recorder is None:
            raise RuntimeError(f"record is true but {RECORDER_MODULE} is not installed")
        out_dir = Path(values["record_dir"]) if values["record_dir"] else default_bag_dir()
        rec = bag_recorder(
            out_dir,
            values["record_compression"],
            int(values["record_split_size_mb"] * MB),
            float(values["record_split_duration_s"]),
            custom_data,
        )
        sink = cls(rec)
        sink.path = out_dir
        return sink

    def add_publisher(self, publisher) -> None:
        self._rec.add_topic(publisher.topic_name, type_name(publisher.msg_type), publisher.qos_profile)

    def write(self, topic: str, msg, log_time_ns: int) -> None:
        self._rec.write(topic, msg, log_time_ns)

    def close(self, metadata: dict[str, dict[str, str]]) -> None:
        for name, data in metadata.items():
            self._rec.add_metadata(name, data)
        self._rec.close()
