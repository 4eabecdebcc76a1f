"""Issue 10: valid model changes sent back to back must not starve the real-time stream.

Each accepted change (inject, clear, setpoint) needs a new discretisation and mesh excitation (50-400 ms of CPU).
When the stream thread built them, a client injecting and clearing as fast as it was answered pushed the stream's
lag up by about half a second per second (34 s after 75 s). Now the service thread builds them (Simulator.prepare)
and pays for them from its bounded budget, so the stream only swaps them in."""

from __future__ import annotations

import collections
import random
import signal
import time

import pytest
from ros_harness import spin_until

pytestmark = pytest.mark.ros

HAMMER_S = 20.0
# The stream's lag (the node's own /diagnostics lag_s) must stay below this while the client hammers. Before the
# fix it grew past it within a few seconds; after, it stays near 0 on a quiet machine and a few 0.1 s on a loaded
# 2-core one (the figures are printed).
MAX_LAG_S = 2.0
MIN_ACCEPTED = 3  # injections: the node may refuse as overloaded, but must not pass by refusing every change


def test_valid_changes_back_to_back_keep_the_stream_on_schedule(ros_env):
    from compander_interfaces.srv import ClearFault, InjectFault
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    proc = ros_env.start_sim({"real_time_factor": 1.0, "seed": 3, "diagnostics_period_s": 0.5})
    node = ros_env.create_node("lag_client")
    reports = []

    def on_diag(msg):
        for status in msg.status:
            if status.hardware_id == "compander_sim":
                reports.append({kv.key: kv.value for kv in status.values})

    node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 50)
    deep = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    inject = node.create_client(InjectFault, "compander/inject_fault", qos_profile=deep)
    clear = node.create_client(ClearFault, "compander/clear_fault", qos_profile=deep)
    assert inject.wait_for_service(timeout_sec=30) and clear.wait_for_service(timeout_sec=30), proc.stderr()
    assert spin_until(node, lambda: len(reports) >= 2 or not proc.alive(), 30), proc.stderr()
    first = len(reports)
    rng = random.Random(4)
    sent = answered = accepted = 0
    answers = collections.Counter()
    end = time.monotonic() + HAMMER_S
    while time.monotonic() < end:
        if sent % 2 == 0:
            amount = rng.uniform(1e-6, 2e-5)  # a new condition every time: nothing is cached
            future = inject.call_async(
                InjectFault.Request(
                    kind="imbalance", target="pinion2", parameter_names=["amount_kg_m"], parameter_values=[amount]
                )
            )
        else:
            future = clear.call_async(ClearFault.Request(all=True))
        sent += 1
        if spin_until(node, future.done, 15.0):
            answered += 1
            res = future.result()
            accepted += res.success and sent % 2 == 1  # an injection (a clear may find nothing to clear)
            answers[res.message.split("refused: ")[-1][:30] if not res.success else "accepted"] += 1
    spin_until(node, lambda: False, 1.5)  # the reports of the last second
    lags = [float(r["lag_s"]) for r in reports[first:]]
    print(
        f"{sent} requests, {answered} answered, {accepted} accepted in {HAMMER_S:g} s; lag max {max(lags):.3f} s, "
        f"last {lags[-1]:.3f} s over {len(lags)} reports; overruns {int(reports[-1]['overruns'])}"
    )
    print(f"answers: {dict(answers)}")
    print(f"lag_s of each report: {[round(x, 2) for x in lags]}")
    assert proc.alive() and answered == sent
    assert accepted >= MIN_ACCEPTED, "the node refused nearly every valid injection"
    assert max(lags) < MAX_LAG_S, f"the stream fell {max(lags):.2f} s behind while valid changes were served"
    assert proc.stop(signal.SIGINT).returncode == 0


def test_changes_wait_while_the_stream_is_behind_but_a_slower_pace_does_not():
    from compander_sim_node.admission import Admission

    behind, now = [0.0], [0]
    adm = Admission(burst_s=2.0, behind_s=lambda: behind[0], max_behind_s=0.25, clock=lambda: now[0])
    assert adm.change_refusal() is None
    behind[0] = 0.3
    now[0] += 2_000_000_000
    assert adm.change_refusal() is None  # late (e.g. a loaded machine), but the services were idle: one goes through
    reason = adm.change_refusal()  # a second one within a second
    assert reason is not None and "0.300 s behind" in reason and adm.refused == 1
    now[0] += 2_000_000_000
    adm.done(1_500_000_000)  # 1.5 s of service CPU: a client hammering
    assert "behind" in adm.change_refusal() and adm.refused == 2
    assert adm.change_refusal(rebuilds=False) is None  # e.g. a lower real_time_factor, what a late stream needs
    behind[0] = 0.0
    assert adm.change_refusal() is None
