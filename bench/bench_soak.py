#!/usr/bin/env python3
"""Soak benchmark (run by hand): the node's resident memory over a long recording run must stay flat.

    source tools/ros_env.sh && python bench/bench_soak.py [--duration 600] [--warmup 60] [--no-record]

One node at real_time_factor 1 recording every topic to a bag in a temporary directory, a subscriber on the
probes (gaps), and a client that injects a fault and clears it every --period s. The node's VmRSS
(/proc/<pid>/status) is sampled every 5 s; reported: RSS at the end of the warm-up and at the end, the
spread (max - min) after warm-up and the slope of a straight-line fit (MB/h), the RSS each minute, the load
average (os.getloadavg, 1 min) over the run, and the issue-10 criterion: flat within --limit MB (2) after
the warm-up. Exit status 1 when the criterion fails.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))

import ros_harness
from ros_harness import spin_until


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    raise RuntimeError("no VmRSS")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--duration", type=float, default=600.0, help="s of run after the warm-up")
    parser.add_argument("--warmup", type=float, default=60.0)
    parser.add_argument("--period", type=float, default=5.0, help="s between fault changes")
    parser.add_argument("--no-record", action="store_true")
    parser.add_argument("--keep", action="store_true", help="keep the bag (a 10-min soak writes ~2.7 GB)")
    parser.add_argument("--limit", type=float, default=2.0, help="MB: the largest RSS spread after warm-up")
    args = parser.parse_args()

    lease = ros_harness.claim_domain_id()
    ros_harness.apply_process_env(lease.domain_id)
    env = ros_harness.localhost_env(lease.domain_id)
    out = Path(tempfile.mkdtemp(prefix="compander_soak_"))
    params = {"real_time_factor": 1.0, "record": not args.no_record, "record_dir": str(out / "bag")}
    proc = ros_harness.start_sim(env, params, log_dir=out)

    import rclpy
    from compander_interfaces.msg import WaveformBlock
    from compander_interfaces.srv import ClearFault, InjectFault

    rclpy.init(domain_id=lease.domain_id)
    node = rclpy.create_node("soak_client")
    blocks = {"n": 0, "next": None, "gaps": 0}

    def on_probes(msg):
        if blocks["next"] is not None and msg.first_sample_index != blocks["next"]:
            blocks["gaps"] += 1
        blocks["next"] = msg.first_sample_index + msg.num_samples
        blocks["n"] += 1

    node.create_subscription(WaveformBlock, "compander/probes", on_probes, 50)
    inject = node.create_client(InjectFault, "compander/inject_fault")
    clear = node.create_client(ClearFault, "compander/clear_fault")
    assert inject.wait_for_service(timeout_sec=30) and clear.wait_for_service(timeout_sec=30), proc.stderr()
    request = InjectFault.Request(
        kind="imbalance", target="pinion2", parameter_names=["amount_kg_m"], parameter_values=[2.63e-5]
    )
    t0 = time.monotonic()
    samples, loads, next_sample, next_change, active = [], [], t0, t0, False
    while time.monotonic() - t0 < args.warmup + args.duration and proc.alive():
        now = time.monotonic()
        if now >= next_change:
            future = clear.call_async(ClearFault.Request(all=True)) if active else inject.call_async(request)
            spin_until(node, future.done, 10.0)
            active, next_change = not active, next_change + args.period
        if now >= next_sample:
            samples.append((now - t0, rss_mb(proc.pid)))
            loads.append(os.getloadavg()[0])
            next_sample += 5.0
        ros_harness.spin_for(node, 0.05)
    res = proc.stop()
    t = np.array([s[0] for s in samples])
    rss = np.array([s[1] for s in samples])
    after = t >= args.warmup
    slope_mb_h = np.polyfit(t[after], rss[after], 1)[0] * 3600.0 if after.sum() > 2 else float("nan")
    print(f"node exit status {res.returncode}; {blocks['n']} probe blocks received, {blocks['gaps']} gaps")
    print(f"RSS at start {rss[0]:.1f} MB, after the {args.warmup:g} s warm-up {rss[after][0]:.1f} MB, at the end "
          f"{rss[-1]:.1f} MB; after warm-up min {rss[after].min():.1f} / max {rss[after].max():.1f} MB "
          f"(spread {np.ptp(rss[after]):.2f} MB), fitted slope {slope_mb_h:+.2f} MB/h over {args.duration:g} s; "
          f"recording {'off' if args.no_record else out / 'bag'}{'' if args.keep else ' (removed)'}")  # fmt: skip
    minutes = [f"{ti / 60:.0f} min {r:.1f}" for ti, r in zip(t, rss, strict=True) if round(ti) % 60 < 5]
    print("RSS (MB) each minute: " + ", ".join(minutes))
    load = f"min {min(loads):.2f}, median {np.median(loads):.2f}, max {max(loads):.2f}"
    print(f"load average (1 min) during the run: {load}")
    spread = float(np.ptp(rss[after])) if after.any() else float("nan")
    flat = res.returncode == 0 and spread <= args.limit
    print(f"criterion (issue 10): RSS flat within {args.limit:g} MB after the {args.warmup:g} s warm-up: "
          f"{'MET' if flat else 'NOT MET'} (spread {spread:.2f} MB, slope {slope_mb_h:+.2f} MB/h)")  # fmt: skip
    node.destroy_node()
    rclpy.try_shutdown()
    lease.release()
    if not args.keep:
        shutil.rmtree(out, ignore_errors=True)
    return 0 if flat else 1


if __name__ == "__main__":
    sys.exit(main())
