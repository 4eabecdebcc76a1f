"""Fixtures of the recording / replay tests.

``node_run`` (session scope): the installed ``sim`` executable runs with ``record:=true`` on a private
ROS_DOMAIN_ID for a few seconds while this process subscribes (raw CDR) to its waveform and fault topics,
injects a pinion-2 imbalance through the service, clears it, and stops the node with SIGINT. The bag, what
the live subscriber received and the effective sample indices of both changes are handed to the tests.
"""

from __future__ import annotations

import signal
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import ros_harness

WAVE_TOPICS = ("/compander/probes", "/compander/torsional_speeds", "/compander/keyphasor_pulse")
FAULT_TOPIC = "/compander/fault_state"
REPO = Path(__file__).resolve().parents[2]
INTERFACES = ("WaveformBlock", "KeyphasorEvent", "KeyphasorEvents", "ActiveFault", "FaultState")


@dataclass
class NodeRun:
    bag: Path
    live: dict[str, list[bytes]] = field(default_factory=dict)
    inject_index: int = -1
    clear_index: int = -1
    fault_id: int = -1
    returncode: int | None = None
    stderr: str = ""


def typestore():
    """A rosbags Jazzy typestore with compander_interfaces registered from the installed .msg files."""
    from ament_index_python.packages import get_package_share_directory
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    share = Path(get_package_share_directory("compander_interfaces")) / "msg"
    types = {}
    for name in INTERFACES:
        types.update(get_types_from_msg((share / f"{name}.msg").read_text(), f"compander_interfaces/msg/{name}"))
    store.register(types)
    return store


def _call(node, client, request, timeout_s: float = 10.0):
    future = client.call_async(request)
    assert ros_harness.spin_until(node, future.done, timeout_s=timeout_s), "service call timed out"
    return future.result()


@pytest.fixture(scope="session")
def node_run(tmp_path_factory: pytest.TempPathFactory) -> NodeRun:
    ok, reason = ros_harness.ros_available()
    if not ok:
        pytest.skip(reason)
    import rclpy
    from compander_interfaces.msg import FaultState, WaveformBlock
    from compander_interfaces.srv import ClearFault, InjectFault
    from rclpy.context import Context
    from rclpy.qos import DurabilityPolicy, QoSProfile

    base = tmp_path_factory.mktemp("node_run")
    run = NodeRun(bag=base / "run_bag")
    lease = ros_harness.claim_domain_id()
    env = ros_harness.localhost_env(lease.domain_id)
    sim = ros_harness.start_sim(
        env,
        {"record": True, "record_dir": str(run.bag), "probe_noise_m": 1e-7, "seed": 7},
        log_dir=base / "logs",
    )
    ctx = Context()
    rclpy.init(context=ctx, domain_id=lease.domain_id)
    node = rclpy.create_node("bag_test_client", context=ctx)
    try:
        for topic in WAVE_TOPICS:
            run.live[topic] = []
            node.create_subscription(WaveformBlock, topic, run.live[topic].append, 100, raw=True)
        run.live[FAULT_TOPIC] = []
        latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        node.create_subscription(FaultState, FAULT_TOPIC, run.live[FAULT_TOPIC].append, latched, raw=True)
        inject = node.create_client(InjectFault, "/compander/inject_fault")
        clear = node.create_client(ClearFault, "/compander/clear_fault")
        assert ros_harness.spin_until(node, lambda: inject.service_is_ready() and clear.service_is_ready(), 30)
        probes = run.live[WAVE_TOPICS[0]]
        assert ros_harness.spin_until(node, lambda: len(probes) >= 25, 20), "no probe blocks"
        res = _call(
            node,
            inject,
            InjectFault.Request(
                kind="imbalance", target="pinion2", parameter_names=["amount_kg_m"], parameter_values=[2.63e-5]
            ),
        )
        assert res.success, res.message
        run.fault_id, run.inject_index = int(res.fault_id), int(res.effective_sample_index)
        ros_harness.spin_for(node, 1.0)
        res = _call(node, clear, ClearFault.Request(fault_id=run.fault_id, all=False))
        assert res.success, res.message
        run.clear_index = int(res.effective_sample_index)
        ros_harness.spin_for(node, 0.6)
        stop = sim.stop(signal.SIGINT, timeout_s=20)
        run.returncode, run.stderr = stop.returncode, stop.stderr
        ros_harness.spin_for(node, 0.1)
    finally:
        if sim.alive():
            sim.kill()
        node.destroy_node()
        ctx.try_shutdown()
        lease.release()
    assert run.returncode == 0, run.stderr[-2000:]
    return run


def wait_for(predicate, timeout_s: float, step_s: float = 0.05) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(step_s)
    return bool(predicate())
