"""Replay of the recorded node run into a subscriber (this process): same messages, same order, same timing."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest
import ros_harness
from conftest import FAULT_TOPIC, wait_for

pytestmark = pytest.mark.ros
RX_WITHIN = 0.85  # share of inter-message intervals within 2 ms of the recording (see the timing test)


def _recorded(bag):
    """(topic, log_time_ns, bytes) of the bag in log-time order, /clock left out."""
    from compander_sim_node.replay import iter_messages, open_bag

    plan = open_bag(str(bag))
    return plan, list(iter_messages(plan))


def _subscribe_all(node, plan, got):
    """Raw subscriptions to every topic of ``plan``; ``got`` collects (callback time s (monotonic), topic,
    bytes, DDS reception time stamp ns)."""
    from compander_sim_node.bag_qos import qos_from_dict
    from rclpy.qos import QoSProfile

    for t in plan.topics.values():
        qos = qos_from_dict(t.qos[0]) if t.qos else QoSProfile(depth=10)
        qos.depth = max(qos.depth, 100)

        def cb(raw, info, topic=t.name):
            got.append((time.monotonic(), topic, bytes(raw), info["received_timestamp"]))

        node.create_subscription(t.msg_class, t.name, cb, qos, raw=True)


def _replay(ros_env, bag, *args):
    return ros_env.start_process(
        [ros_harness.executable("replay"), str(bag), "--wait-subscribers", "1", "--delay", "0.5", *args],
        label="replay",
    )


def _replay_once(ros_env, node_run, plan, recorded, attempt: int) -> tuple[float, float, float]:
    """Replay the whole bag into a subscriber in this process; check content, return the share of the
    inter-message intervals within 2 ms of the recorded ones, timed by the DDS reception stamps and by the
    callbacks, and the worst interval error (s, reception stamps)."""
    from rosgraph_msgs.msg import Clock

    node = ros_env.create_node(f"replay_listener_{attempt}")
    got: list[tuple[float, str, bytes, int]] = []
    _subscribe_all(node, plan, got)
    clock: list[int] = []
    node.create_subscription(Clock, "/clock", lambda m: clock.append(m.clock.sec * 10**9 + m.clock.nanosec), 10)
    proc = _replay(ros_env, node_run.bag)
    ok = ros_harness.spin_until(node, lambda: len(got) >= len(recorded) or not proc.alive(), timeout_s=60)
    # a replay that played everything exits by itself once its reliable subscribers acknowledged; a SIGINT sent
    # while it is already finalising would kill it with the default handler (returncode -2), so wait for that
    ros_harness.spin_until(node, lambda: not proc.alive(), timeout_s=15)
    res = proc.stop()
    ros_env.destroy_node(node)  # the next replay's --wait-subscribers must see the next listener, not this one
    assert ok and res.returncode == 0, res.stderr
    lost = {t: sum(r == t for r, _n, _d in recorded) - sum(g[1] == t for g in got) for t in plan.topics}
    assert len(got) == len(recorded), f"received {len(got)} of {len(recorded)}; missing per topic {lost}"
    # same messages, same order on each topic (bytes: recorded ones are exact CDR; DDS may pad to 4)
    for topic in plan.topics:
        rec = [d for t, _ns, d in recorded if t == topic]
        live = [g[2] for g in got if g[1] == topic]
        assert len(rec) == len(live), topic
        for a, b in zip(rec, live, strict=True):
            assert b[: len(a)] == a and not any(b[len(a) :]), topic
    # /clock carried the bag time
    assert clock and plan.start_ns <= clock[-1] <= plan.end_ns + 50_000_000
    # timing: each arrival against the recorded log time of the same message
    position: dict[str, int] = {}
    rec_by_topic: dict[str, list[int]] = {}
    for t, ns, _d in recorded:
        rec_by_topic.setdefault(t, []).append(ns)
    log = []
    for _w, topic, _d, _rx in got:
        k = position.get(topic, 0)
        position[topic] = k + 1
        log.append(rec_by_topic[topic][k] / 1e9)
    log = np.array(log)
    rx = np.array([g[3] for g in got]) / 1e9  # DDS reception stamps (system clock; intervals only)
    assert np.all(rx > 0), "the middleware gave no reception time stamps"
    callback = np.array([g[0] for g in got])
    err = (rx - rx[0]) - (log - log[0])
    err -= np.median(err)
    rx_err = np.abs(np.diff(rx) - np.diff(log))
    cb_err = np.abs(np.diff(callback) - np.diff(log))
    late = next((ln.split("; ", 1)[-1] for ln in res.stderr.splitlines() if "lateness" in ln), "?")
    print(
        f"\nreplay timing (attempt {attempt}): {len(log)} messages over {log[-1] - log[0]:.2f} s; inter-message "
        f"error at reception: {np.mean(rx_err <= 2e-3) * 100:.1f} % within 2 ms, p99 "
        f"{np.percentile(rx_err, 99) * 1e3:.3f} ms, max {rx_err.max() * 1e3:.3f} ms; in the callbacks: "
        f"{np.mean(cb_err <= 2e-3) * 100:.1f} % within 2 ms, max {cb_err.max() * 1e3:.3f} ms; schedule error max "
        f"{np.abs(err).max() * 1e3:.3f} ms; replay's own {late}"
    )
    return float(np.mean(rx_err <= 2e-3)), float(np.mean(cb_err <= 2e-3)), float(rx_err.max())


def test_replay_same_messages_order_and_timing(ros_env, node_run):
    """Every message, byte for byte, in order per topic; timing, each message's DDS reception stamp against its
    recorded log time: >= RX_WITHIN of the inter-message intervals within 2 ms of the recording and none past
    20 ms; one more attempt is allowed for the timing when other processes load both cores (the content is
    checked on every attempt).

    Why the reception stamps and not the callback times: a block's messages share one log time and arrive
    within ~0.3 ms, but this process's single-threaded executor takes ~0.25 ms per callback, so the last of
    a block's six messages (five waveform topics since the casing accelerometers, plus the keyphasor events)
    is seen ~1.4 ms after the first, and the interval to the next block's first message is short by that
    much, leaving ~0.6 ms of the 2 ms for any jitter: most late callback intervals end at a block's first
    message, with the replay's publish calls on time. That spread (one callback shorter with the five messages
    per block of 2026-12-14) is the most likely cause of the fall from 100 % to 88-91 % of the callback
    intervals at load 0.9 (bench/bench_replay.py --trace; docs/recording.md, Replay timing). When nothing
    preempts the two processes the reception stamps give 98.7-100 %.

    The gate stays at 85 % (as before this change, now on the reception stamps): on the quiet machine
    (2026-12-16 15:55 UTC, load 0.1-0.5) three runs gave 97.8 %; 83.2 % then 91.1 %; 94.3 % then 99.4 % at
    reception, so 95 % failed one run in three with both attempts. KNOWN REGRESSION (open, issue 12): on
    2026-12-14 every interval was within 2 ms on a quiet machine; the late ones now come with late publish
    calls of the replay itself in some runs (publish lateness p99 up to 11.9 ms on the quiet machine)."""
    plan, recorded = _recorded(node_run.bag)
    results = []
    for attempt in (1, 2):
        within_rx, within_cb, worst = _replay_once(ros_env, node_run, plan, recorded, attempt)
        results.append((within_rx, within_cb, worst))
        if within_rx >= RX_WITHIN and worst < 20e-3:
            return
    pytest.fail(
        f"replay timing off in both attempts (share within 2 ms at reception, in the callbacks, worst interval "
        f"error s): {results}"
    )


def test_replay_rate_offset_topics(ros_env, node_run):
    """--rate 4 --start-offset 1 --topics probes fault_state: only those, from 1 s on, 4x as fast, and the
    transient-local fault state in force at the offset comes first."""
    plan, recorded = _recorded(node_run.bag)
    offset_ns = 1_000_000_000
    t0 = plan.start_ns + offset_ns
    probes = [(ns, d) for t, ns, d in recorded if t == "/compander/probes" and ns >= t0]
    faults = [(ns, d) for t, ns, d in recorded if t == FAULT_TOPIC]
    latched_before = [d for ns, d in faults if ns < t0][-1:]
    expected_faults = latched_before + [d for ns, d in faults if ns >= t0]
    node = ros_env.create_node("replay_offset_listener")
    got: list[tuple[float, str, bytes, int]] = []
    sub_plan = dataclasses.replace(plan, topics={k: plan.topics[k] for k in ("/compander/probes", FAULT_TOPIC)})
    _subscribe_all(node, sub_plan, got)
    proc = _replay(
        ros_env, node_run.bag, "--rate", "4", "--start-offset", "1", "--topics", "compander/probes", FAULT_TOPIC
    )
    total = len(probes) + len(expected_faults)
    ok = ros_harness.spin_until(node, lambda: len(got) >= total or not proc.alive(), timeout_s=60)
    # a replay that played everything exits by itself once its reliable subscribers acknowledged; a SIGINT sent
    # while it is already finalising would kill it with the default handler (returncode -2), so wait for that
    ros_harness.spin_until(node, lambda: not proc.alive(), timeout_s=15)
    res = proc.stop()
    ros_env.destroy_node(node)
    assert ok and res.returncode == 0, res.stderr
    live_probes = [(w, d) for w, t, d, _rx in got if t == "/compander/probes"]
    live_faults = [d for _w, t, d, _rx in got if t == FAULT_TOPIC]
    assert len(live_probes) == len(probes)
    assert [d[: len(e)] for d, e in zip(live_faults, expected_faults, strict=True)] == expected_faults
    span_wall = live_probes[-1][0] - live_probes[0][0]
    span_log = (probes[-1][0] - probes[0][0]) / 1e9
    assert span_wall == pytest.approx(span_log / 4, abs=0.02)


def test_replay_sigint_is_clean(ros_env, node_run):
    proc = ros_env.start_process([ros_harness.executable("replay"), str(node_run.bag), "--loop"], label="replay_loop")
    assert wait_for(lambda: "replaying" in proc.stderr() + proc.stdout(), 20), proc.stderr()
    time.sleep(0.5)
    res = proc.stop()
    assert res.returncode == 0 and not res.killed, res.stderr
    assert "Traceback" not in res.stderr
