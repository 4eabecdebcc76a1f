"""The installed `sim` executable unpaced (real_time_factor 0), at a runtime-changed rtf, with initial
faults, probe volts; clean SIGTERM; start-up refusals (exit status 2 with a one-line error)."""

from __future__ import annotations

import signal
import time

import numpy as np
import pytest
from ros_harness import spin_until

pytestmark = pytest.mark.ros

FS = 25600.0
BLOCK_S = 0.1  # larger blocks at rtf 0: fewer, bigger messages for the Python listener
INITIAL = "imbalance:pinion2:2.63e-5"


class FastListener:
    def __init__(self, node):
        from compander_interfaces.msg import FaultState, WaveformBlock
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from rosgraph_msgs.msg import Clock

        self.node = node
        self.probes, self.clock, self.faults, self.diag = [], [], [], []
        node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 10)
        deep = QoSProfile(depth=500, reliability=ReliabilityPolicy.RELIABLE)
        node.create_subscription(WaveformBlock, "compander/probes", self._on_probes, deep)
        node.create_subscription(Clock, "/clock", self._on_clock, deep)
        latched = QoSProfile(
            depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
        )
        node.create_subscription(FaultState, "compander/fault_state", self.faults.append, latched)

    def _on_probes(self, msg):
        self.probes.append((time.monotonic(), msg.first_sample_index, msg.num_samples, msg.channel_units[0]))

    def _on_diag(self, msg):
        for status in msg.status:
            if status.name == "compander_sim: pacing":
                values = {kv.key: kv.value for kv in status.values}
                self.diag.append((status.level, status.message, values))

    def _on_clock(self, msg):
        self.clock.append((time.monotonic(), msg.clock.sec + msg.clock.nanosec * 1e-9))


@pytest.fixture(scope="module")
def fast_sim(ros_env):
    params = {
        "real_time_factor": 0.0,
        "block_duration_s": BLOCK_S,
        "initial_faults": [INITIAL],
        "probe_output": "volts",
        "wait_for_acks_s": 1.0,  # flow control: a reliable subscriber slower than the node loses nothing
    }
    proc = ros_env.start_sim(params)
    node = ros_env.create_node("fast_test_listener")
    listener = FastListener(node)
    ok = spin_until(node, lambda: len(listener.probes) >= 5 or not proc.alive(), timeout_s=30)
    assert ok and proc.alive(), f"no probe blocks from the node:\n{proc.stderr()}"
    yield proc, node, listener
    proc.stop(signal.SIGINT)


def assert_contiguous(items) -> None:
    indices = np.array([i for _, i, _, _ in items])
    sizes = np.array([n for _, _, n, _ in items])
    assert np.array_equal(indices[1:], indices[:-1] + sizes[:-1]), "gap or duplicate in the sample indices"


def test_rtf0_clock_runs_faster_than_wall_and_samples_contiguous(fast_sim):
    _, node, listener = fast_sim
    n0, c0 = len(listener.probes), len(listener.clock)
    spin_until(node, lambda: False, timeout_s=2.0)
    clock = listener.clock[c0:]
    (w0, s0), (w1, s1) = clock[0], clock[-1]
    speedup = (s1 - s0) / (w1 - w0)
    print(f"/clock advanced {s1 - s0:.2f} s in {w1 - w0:.2f} s of wall time: {speedup:.1f}x")
    assert speedup > 2.0
    assert np.all(np.diff([s for _, s in clock]) > 0), "/clock is not monotonic"
    assert_contiguous(listener.probes[n0:])
    assert_contiguous(listener.probes)


def test_initial_fault_and_probe_volts(fast_sim):
    from compander_interfaces.srv import ListFaults

    _, node, listener = fast_sim
    assert spin_until(node, lambda: bool(listener.faults), 10.0)
    first = listener.faults[0]
    assert first.effective_sample_index == 0 and first.change.startswith("start")
    assert [(a.kind, a.target, a.start_sample_index) for a in first.active] == [("imbalance", "pinion2", 0)]
    client = node.create_client(ListFaults, "compander/list_faults")
    assert client.wait_for_service(timeout_sec=10)
    future = client.call_async(ListFaults.Request())
    assert spin_until(node, future.done, 10.0)
    active = future.result().active
    assert len(active) == 1 and dict(zip(active[0].parameter_names, active[0].parameter_values, strict=True)) == {
        "amount_kg_m": 2.63e-5,
        "phase_rad": 0.0,
    }
    assert listener.probes[-1][3] == "V"


def set_rtf(node, rtf: float) -> None:
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter

    client = node.create_client(SetParameters, "compander_sim/set_parameters")
    assert client.wait_for_service(timeout_sec=10)
    request = SetParameters.Request(parameters=[Parameter("real_time_factor", value=rtf).to_parameter_msg()])
    future = client.call_async(request)
    assert spin_until(node, future.done, 10.0) and future.result().results[0].successful
    node.destroy_client(client)


def test_runtime_rtf_change_paces_at_new_rate(fast_sim):
    _, node, listener = fast_sim
    set_rtf(node, 4.0)
    spin_until(node, lambda: False, timeout_s=0.5)
    n0 = len(listener.probes)
    spin_until(node, lambda: False, timeout_s=3.0)
    window = listener.probes[n0:]
    arrival = np.array([t for t, _, _, _ in window])
    index = np.array([i for _, i, _, _ in window], dtype=float)
    rate = np.polyfit(arrival - arrival[0], index, 1)[0]
    print(f"after real_time_factor := 4: {rate:.0f} samples/s ({rate / FS:.3f}x real time)")
    assert abs(rate / (4.0 * FS) - 1.0) < 0.02
    assert_contiguous(listener.probes)


def test_falling_behind_is_reported_and_drops_nothing(fast_sim):
    from diagnostic_msgs.msg import DiagnosticStatus

    _, node, listener = fast_sim
    set_rtf(node, 1000.0)  # far beyond what the model can do
    n0 = len(listener.diag)

    def reported_late() -> bool:
        return any(lvl == DiagnosticStatus.WARN and float(v["lag_s"]) > 0.1 for lvl, _, v in listener.diag[n0:])

    assert spin_until(node, reported_late, 10.0), listener.diag[-3:]
    level, message, values = listener.diag[-1]
    print(f"at rtf 1000: {message}; lag {values['lag_s']} s, overruns {values['overruns']}")
    assert int(values["overruns"]) > 0 and "behind" in message
    assert_contiguous(listener.probes)
    set_rtf(node, 1.0)


def test_sigterm_exits_cleanly(fast_sim):
    proc, _, _ = fast_sim
    res = proc.stop(signal.SIGTERM)
    assert not res.killed and res.returncode == 0, res.stderr
    assert "Traceback" not in res.stderr + res.stdout
    assert "stopped after" in res.stderr + res.stdout


@pytest.mark.parametrize(
    ("params", "mention"),
    [
        ({"fs_hz": -5.0}, "fs_hz"),
        ({"start_mode": "flying"}, "start_mode"),
        ({"initial_faults": ["imbalance:pinion7:1e-5"]}, "pinion7"),
        ({"model_params_file": "/nonexistent/compander.toml"}, "model_params_file"),
        ({"record": True, "record_dir": "/proc/compander_no_such_dir/run"}, "record_dir"),
    ],
)
def test_bad_startup_parameters_exit_2_with_message(ros_env, params, mention):
    proc = ros_env.start_sim(params)
    code = proc.wait(timeout_s=30)
    out = proc.stderr() + proc.stdout()
    print(out.strip().splitlines()[-1])
    assert code == 2, out
    assert "Traceback" not in out and "cannot start" in out and mention in out
