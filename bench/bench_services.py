#!/usr/bin/env python3
"""Benchmark (run by hand): does service traffic starve the real-time stream? Before vs after, side by side.

    source tools/ros_env.sh && python bench/bench_services.py [--duration 20] [--before SRC] [--burst 300]

For each variant (``--before SRC``: a source tree of another commit, e.g. ``git archive main | tar -x -C SRC``,
whose compander_model and compander_sim_node are put first on PYTHONPATH; then this tree), one node at
real_time_factor 1 (fs 25.6 kHz, 0.02 s blocks) and:
1. a hammer client in its own process sends requests back to back, each as soon as the previous one is
   answered, for --duration s: the fuzz mix of tools/fuzz_requests.py (valid injections and clears,
   list_faults, NaN / inf / denormals, unknown kinds, NUL bytes, 10,000 names, 100 KB strings);
2. then a burst: --burst requests issued at once from one client, answered within 30 s or not.
Reported per variant: the node's own block lateness p99 and max, the largest lag, the lag when the hammering
ends and the overruns during the hammering (from /diagnostics), gaps in the probe stream seen by a subscriber,
requests sent / answered / rate, model changes accepted, refusals as overloaded, and how many of the burst were
answered.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))

import ros_harness
from fuzz_requests import fault_request
from ros_harness import spin_until

REPO = Path(__file__).resolve().parents[1]


def hammer(duration_s: float, burst: int) -> dict:
    """The client process: back-to-back requests, then a burst; prints a JSON summary."""
    import rclpy
    from compander_interfaces.srv import ClearFault, InjectFault, ListFaults
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    rclpy.init()
    node = rclpy.create_node("bench_hammer")
    deep = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)  # the client never drops a response
    clients = {
        "inject": node.create_client(InjectFault, "compander/inject_fault", qos_profile=deep),
        "clear": node.create_client(ClearFault, "compander/clear_fault", qos_profile=deep),
        "list": node.create_client(ListFaults, "compander/list_faults", qos_profile=deep),
    }
    for c in clients.values():
        c.wait_for_service(timeout_sec=20)
    rng = random.Random(1)
    sent = answered = unanswered = accepted = overloaded = 0
    types = {"inject": InjectFault, "clear": ClearFault, "list": ListFaults}
    end = time.monotonic() + duration_s
    latencies = []
    while time.monotonic() < end:
        key, fields = fault_request(rng)
        t0 = time.monotonic()
        future = clients[key].call_async(types[key].Request(**fields))
        sent += 1
        if spin_until(node, future.done, timeout_s=10.0, step_s=0.01):
            answered += 1
            latencies.append(time.monotonic() - t0)
            res = future.result()
            accepted += bool(getattr(res, "success", False)) and key != "list"
            overloaded += "overloaded" in getattr(res, "message", "")
        else:
            unanswered += 1
    hammer_end = time.monotonic()
    futures = [clients["list"].call_async(ListFaults.Request()) for _ in range(burst)]
    spin_until(node, lambda: all(f.done() for f in futures), timeout_s=30.0, step_s=0.01)
    burst_answered = sum(f.done() for f in futures)
    lat = sorted(latencies) or [0.0]
    out = {
        "sent": sent,
        "answered": answered,
        "unanswered": unanswered,
        "changes_accepted": accepted,
        "refused_overloaded": overloaded,
        "rate_per_s": sent / duration_s,
        "latency_p50_ms": 1e3 * lat[len(lat) // 2],
        "latency_p99_ms": 1e3 * lat[int(0.99 * (len(lat) - 1))],
        "hammer_end_monotonic": hammer_end,
        "burst": burst,
        "burst_answered": burst_answered,
    }
    print(json.dumps(out))
    node.destroy_node()
    rclpy.try_shutdown()
    return out


class Watch:
    """Subscriber to the probes (gaps) and /diagnostics (the node's pacing figures)."""

    def __init__(self, node):
        from compander_interfaces.msg import WaveformBlock
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        self.diag, self.blocks = [], []
        node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 50)
        qos = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE)
        node.create_subscription(WaveformBlock, "compander/probes", self._on_probes, qos)

    def _on_diag(self, msg):
        for status in msg.status:
            if status.hardware_id == "compander_sim":
                values = {kv.key: kv.value for kv in status.values}
                values["_wall"] = time.monotonic()
                self.diag.append(values)

    def _on_probes(self, msg):
        self.blocks.append((msg.first_sample_index, msg.num_samples))

    def gaps(self) -> int:
        return sum(1 for (i, n), (j, _) in zip(self.blocks, self.blocks[1:], strict=False) if j != i + n)


def run_variant(label: str, source: Path | None, args) -> dict:
    env = ros_harness.localhost_env(args.domain_id)
    if source is not None:
        paths = [str(source / "compander_model"), str(source / "compander_sim_node")]
        env["PYTHONPATH"] = os.pathsep.join([*paths, env.get("PYTHONPATH", "")])
    proc = ros_harness.start_sim(env, {"real_time_factor": 1.0, "seed": 1}, log_dir=Path(args.log_dir) / label)
    import rclpy
    from rclpy.context import Context

    ctx = Context()
    rclpy.init(context=ctx, domain_id=args.domain_id)
    node = rclpy.create_node(f"bench_watch_{label}", context=ctx)
    watch = Watch(node)
    try:
        assert spin_until(node, lambda: len(watch.blocks) > 50 or not proc.alive(), 30), proc.stderr()
        ros_harness.spin_for(node, 3.0)
        n_diag = len(watch.diag)
        base = watch.diag[-1]
        client = subprocess.Popen(
            [sys.executable, __file__, "--hammer", "--duration", str(args.duration), "--burst", str(args.burst)],
            env=ros_harness.localhost_env(args.domain_id),
            stdout=subprocess.PIPE,
            text=True,
        )
        spin_until(node, lambda: client.poll() is not None, timeout_s=args.duration + 90)
        ros_harness.spin_for(node, 2.0)
        out = client.communicate(timeout=30)[0]
        result = json.loads(out.strip().splitlines()[-1])
        during = watch.diag[n_diag:] or watch.diag[-1:]
        last = watch.diag[-1]
        # the reports up to the hammer's last request (CLOCK_MONOTONIC is one clock for every process of the host)
        at_end = [d for d in during if d["_wall"] <= result["hammer_end_monotonic"]] or during
        result.update(
            label=label,
            node_alive=proc.alive(),
            p99_lateness_ms=1e3 * max(float(d["p99_lateness_s"]) for d in during),
            max_lateness_ms=1e3 * max(float(d["max_lateness_s"]) for d in during),
            max_lag_s=max(float(d["lag_s"]) for d in during),
            end_lag_s=float(at_end[-1]["lag_s"]),
            overruns=int(last["overruns"]) - int(base["overruns"]),
            blocks=int(last["blocks_published"]) - int(base["blocks_published"]),
            probe_gaps=watch.gaps(),
        )
        return result
    finally:
        proc.stop()
        node.destroy_node()
        ctx.try_shutdown()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--duration", type=float, default=20.0)
    parser.add_argument("--burst", type=int, default=300)
    parser.add_argument("--before", type=Path, help="source tree of the 'before' commit")
    parser.add_argument("--hammer", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--log-dir", default="/tmp/compander_bench_services")
    args = parser.parse_args()
    if args.hammer:
        hammer(args.duration, args.burst)
        return 0
    lease = ros_harness.claim_domain_id()
    args.domain_id = lease.domain_id
    ros_harness.apply_process_env(lease.domain_id)
    variants = ([("before", args.before)] if args.before else []) + [("after", None)]
    results = [run_variant(label, src, args) for label, src in variants]
    keys = [
        "sent",
        "answered",
        "unanswered",
        "changes_accepted",
        "refused_overloaded",
        "rate_per_s",
        "latency_p50_ms",
        "latency_p99_ms",
        "burst_answered",
        "p99_lateness_ms",
        "max_lateness_ms",
        "max_lag_s",
        "end_lag_s",
        "overruns",
        "blocks",
        "probe_gaps",
        "node_alive",
    ]
    print(f"{'':18}" + "".join(f"{r['label']:>14}" for r in results))
    for k in keys:
        cells = "".join(f"{r[k]:>14.3f}" if isinstance(r[k], float) else f"{r[k]!s:>14}" for r in results)
        print(f"{k:18}{cells}")
    lease.release()
    return 0


if __name__ == "__main__":
    sys.exit(main())
