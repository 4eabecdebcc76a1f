#!/usr/bin/env python3
"""Replay timing, side by side (run by hand; prints one line per replay and a median table).

    source tools/ros_env.sh
    python bench/bench_replay.py [--bag BAG] [--seconds 5] [--rounds 5] [--compare NAME=DIR ...] [--trace]
                                 [--listener-slice default|short|both]
                                 [--drop-topic TOPIC ...]
    python bench/bench_replay.py --wakeups [--rounds 3]

Records ``--seconds`` of a node run (offline recorder, 0.1 um probe noise, zstd) unless ``--bag`` is given,
then replays it ``--rounds`` times into a subscriber in this process (raw CDR, the recorded QoS) and reports
the share of inter-message intervals within 2 ms of the recorded ones, timed by the DDS reception stamps
(what ``tests/bag/test_replay.py`` gates) and in the callbacks, their p99 and max (callbacks), the replay's
CPU time and its own publish lateness. ``--trace`` times each of the replay's publish calls and reads and
says where the late intervals arose (late publish calls or late delivery; a block's first message or a later
one; the spread of a block as published, at DDS reception and in the callbacks). ``--listener-slice`` gives
this process's threads a 0.1 ms EEVDF slice (Linux >= 6.12). ``--drop-topic`` replays without that topic
(six messages a block -> five). ``--wakeups`` measures the scheduler wake-up of a thread due every 20 ms
alone (no ROS): sleeping vs spinning the last 0.5 / 1.5 ms, default vs 0.1 ms slice.
``--compare NAME=DIR`` adds a replay of another
checkout (``DIR`` = a tree with its ``compander_model/`` and ``compander_sim_node/``, e.g.
``git archive main compander_model compander_sim_node | tar -x -C /tmp/base``): its
``compander_model`` and ``compander_sim_node`` come first on PYTHONPATH. The variants alternate round by
round, so a noisy machine loads them alike. ``chrt -f 5 python bench/bench_replay.py ...`` (root) keeps the
other users' processes from preempting these ones: what is left is the replay's own timing.
"""

from __future__ import annotations

import argparse
import ctypes
import os
import platform
import resource
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tools"))  # ros_harness

REPLAY = "import sys; from compander_sim_node.replay import main; sys.exit(main())"
# --trace: the same replay, each publish call timed (monotonic before / after) and written at exit
REPLAY_TRACED = """
import atexit, os, sys, time
from compander_sim_node import replay
sent = []
class Timed:
    def __init__(self, pub, topic):
        self.pub, self.topic = pub, topic
    def publish(self, data):
        t = time.monotonic()
        self.pub.publish(data)
        sent.append((self.topic, t, time.monotonic()))
    def __getattr__(self, name):
        return getattr(self.pub, name)
init = replay.Player.__init__
def traced(self, *a, **k):
    init(self, *a, **k)
    self.pubs = {n: Timed(p, n) for n, p in self.pubs.items()}
replay.Player.__init__ = traced
read = replay.iter_messages
def timed_read(plan):
    it = read(plan)
    while True:
        t = time.monotonic()
        item = next(it, None)
        d = time.monotonic()
        if d - t > 2e-4:
            sent.append(("READ", t, d))
        if item is None:
            return
        yield item
replay.iter_messages = timed_read
def dump():
    with open(os.environ["BENCH_REPLAY_TRACE"], "w") as f:
        f.writelines(f"{t} {a!r} {b!r}\\n" for t, a, b in sent)
atexit.register(dump)
sys.exit(replay.main())
"""

# ------------------------------------------------------------------ scheduler slice (Linux >= 6.12, EEVDF)

_SCHED_SETATTR = {"x86_64": 314, "aarch64": 274, "riscv64": 274}
MIN_SLICE_NS = 100_000  # the kernel's range for a requested slice: 0.1 .. 100 ms


class _SchedAttr(ctypes.Structure):  # struct sched_attr (include/uapi/linux/sched/types.h), VER0 layout
    _fields_ = [
        ("size", ctypes.c_uint32),
        ("sched_policy", ctypes.c_uint32),
        ("sched_flags", ctypes.c_uint64),
        ("sched_nice", ctypes.c_int32),
        ("sched_priority", ctypes.c_uint32),
        ("sched_runtime", ctypes.c_uint64),
        ("sched_deadline", ctypes.c_uint64),
        ("sched_period", ctypes.c_uint64),
    ]


def request_short_slice(slice_ns: int = MIN_SLICE_NS, tid: int = 0) -> bool:
    """Ask for a ``slice_ns`` scheduler slice for thread ``tid`` (0: the calling one; 0 ns: the default back).
    Since Linux 6.12 EEVDF reads ``sched_runtime`` of a SCHED_OTHER thread as its slice: a waking thread with a
    shorter slice than the running one preempts it. A thread that is not SCHED_OTHER (chrt) is left alone."""
    nr = _SCHED_SETATTR.get(platform.machine())
    if nr is None or not sys.platform.startswith("linux") or os.sched_getscheduler(tid) != os.SCHED_OTHER:
        return False
    nice = os.getpriority(os.PRIO_PROCESS, tid or threading.get_native_id())
    attr = _SchedAttr(size=ctypes.sizeof(_SchedAttr), sched_policy=os.SCHED_OTHER, sched_nice=nice)
    attr.sched_runtime = min(max(int(slice_ns), MIN_SLICE_NS), 100_000_000) if slice_ns else 0
    return ctypes.CDLL(None, use_errno=True).syscall(nr, tid, ctypes.byref(attr), 0) == 0


def _record(out: Path, seconds: float) -> Path:
    from compander_model.noise import NoiseConfig
    from compander_sim_node.offline import record_offline

    schedule = [(seconds / 5, "inject", "imbalance:pinion2:2.63e-5"), (3 * seconds / 5, "clear", "")]
    record_offline(out, seconds, schedule, noise=NoiseConfig(probe_white_m=1e-7), seed=7)
    return out


def _within(got_s: np.ndarray, log_s: np.ndarray) -> np.ndarray:
    """|interval error| of consecutive messages (s)."""
    return np.abs(np.diff(got_s) - np.diff(log_s))


def _breakdown(recorded, got, sent) -> str:
    """Where the late intervals come from: the replay's publish calls (wake-up lateness, publish cost), the
    DDS reception time stamps or the subscriber's callbacks; first message of a burst (a new log time) or a
    later one."""
    n = len(recorded)
    reads = np.array([(a, b) for t, a, b in sent if t == "READ"]).reshape(-1, 2)
    sent = [x for x in sent if x[0] != "READ"]
    if len(sent) != n or any(s[0] != r[0] for s, r in zip(sent, recorded, strict=True)):
        return "trace: publish order differs from the recording"
    index: dict[tuple[str, int], int] = {}
    seen: dict[str, int] = {}
    for j, (topic, _ns, _d) in enumerate(recorded):
        k = seen.get(topic, 0)
        seen[topic] = k + 1
        index[(topic, k)] = j
    seen = {}
    order = []  # recording index of each arrival
    for _w, topic, _rx in got:
        k = seen.get(topic, 0)
        seen[topic] = k + 1
        order.append(index[(topic, k)])
    order = np.array(order)
    log = np.array([r[1] for r in recorded]) / 1e9
    start = np.array([s[1] for s in sent])
    end = np.array([s[2] for s in sent])
    cb = np.array([g[0] for g in got])
    rx = np.array([g[2] for g in got]) / 1e9
    first = np.r_[True, np.diff(log) > 0]  # first message of its burst
    q = (50, 99)
    ms = lambda a: "/".join(f"{v * 1e3:.2f}" for v in np.percentile(a, q))  # noqa: E731
    wall0 = np.min(start - (log - log[0]))
    wake = (start - (log - log[0]) - wall0)[first]  # lateness of the first publish call of each burst
    pub_cost = end - start
    bursts = np.flatnonzero(first)
    burst_len = [end[b - 1] - start[a] for a, b in zip(bursts, [*bursts[1:], n], strict=True)]
    # late burst starts (> 1 ms) that a reader-thread read (> 0.2 ms) overlapped in the 3 ms before
    due = (log - log[0] + wall0)[first]
    late = np.flatnonzero(wake > 1e-3)
    hit = sum(bool(np.any((reads[:, 0] < start[first][i]) & (reads[:, 1] > due[i] - 3e-3))) for i in late)
    busy = float(np.sum(reads[:, 1] - reads[:, 0]) / (end[-1] - start[0]))
    # spread of a burst (last - first message) as published, as received by DDS, as seen in the callbacks
    pos = np.empty(n, dtype=int)
    pos[order] = np.arange(n)  # arrival position of each recorded message
    burst_id = np.cumsum(first) - 1
    spread = {}
    for name, t in (("publish", end), ("DDS", rx[pos]), ("callback", cb[pos])):
        lo = np.full(len(bursts), np.inf)
        hi = np.full(len(bursts), -np.inf)
        np.minimum.at(lo, burst_id, t)
        np.maximum.at(hi, burst_id, t)
        spread[name] = ms(hi - lo)
    e_pub = _within(end, log)  # publish order = recording order
    e_rx = _within(rx, log[order])
    e_cb = _within(cb, log[order])
    bad = e_cb > 2e-3
    into_first = first[order][1:]  # the interval ends at the first message of a burst
    return (
        f"  publish calls: within 2 ms {np.mean(e_pub <= 2e-3) * 100:5.1f} %, burst start late p50/p99 {ms(wake)} "
        f"ms, publish call {ms(pub_cost)} ms, burst {ms(burst_len)} ms\n"
        f"  reader: {len(reads)} reads > 0.2 ms (busy {busy * 100:.1f} % of the time, longest "
        f"{np.max(reads[:, 1] - reads[:, 0], initial=0) * 1e3:.2f} ms); {len(late)} bursts started > 1 ms late, "
        f"{hit} of them with a read in the 3 ms before\n"
        f"  burst spread p50/p99 (ms): " + ", ".join(f"{k} {v}" for k, v in spread.items()) + "\n"
        f"  DDS receive stamps: within 2 ms {np.mean(e_rx <= 2e-3) * 100:5.1f} %; callback - publish end "
        f"p50/p99 {ms(cb - end[order])} ms\n"
        f"  late callback intervals: {bad.sum()} of {bad.size}, {np.sum(bad & into_first)} into a burst's first "
        f"message, {np.sum(bad & ~into_first)} inside a burst; of these the publish calls were late too: "
        f"{np.sum(bad & (e_pub[np.minimum(order[1:], order[:-1])] > 2e-3))}"
    )


def _replay_once(
    node, plan, recorded, bag: Path, env: dict[str, str], trace: bool, dropped: bool = False
) -> tuple[float, ...]:
    """One replay into ``node``: shares of the inter-message intervals within 2 ms of the recorded ones (callback
    times, DDS reception stamps), p99 and max of the callback-time error (s), the replay's CPU time (s)."""
    import ros_harness
    from compander_sim_node.bag_qos import qos_from_dict
    from rclpy.qos import QoSProfile

    got: list[tuple[float, str, int]] = []  # callback time (monotonic), topic, DDS reception stamp (ns)
    subs = []
    for t in plan.topics.values():
        qos = qos_from_dict(t.qos[0]) if t.qos else QoSProfile(depth=10)
        qos.depth = max(qos.depth, 100)
        subs.append(
            node.create_subscription(
                t.msg_class,
                t.name,
                lambda _m, info, n=t.name: got.append((time.monotonic(), n, info["received_timestamp"])),
                qos,
                raw=True,
            )
        )
    argv = [sys.executable, "-c", REPLAY_TRACED if trace else REPLAY, str(bag), "--wait-subscribers", "1"]
    argv += ["--delay", "0.5", *(["--topics", *plan.topics] if dropped else [])]
    with tempfile.NamedTemporaryFile("r", suffix=".trace") as trace_file:
        env = {**env, "BENCH_REPLAY_TRACE": trace_file.name}
        proc = subprocess.Popen(argv, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        ros_harness.spin_until(node, lambda: len(got) >= len(recorded) or proc.poll() is not None, timeout_s=120)
        ros_harness.spin_until(node, lambda: proc.poll() is not None, timeout_s=15)
        err = proc.communicate()[1]
        sent = [(t, float(a), float(b)) for t, a, b in (ln.split() for ln in trace_file)] if trace else []
    for s in subs:
        node.destroy_subscription(s)
    if len(got) != len(recorded):  # a listener starved for longer than its history depth: count the round as lost
        print(f"received {len(got)} of {len(recorded)} messages (replay: {err.splitlines()[-1:]})", flush=True)
        return 0.0, 0.0, float("inf"), float("inf"), "messages lost"
    by_topic: dict[str, list[int]] = {}
    for topic, ns, _data in recorded:
        by_topic.setdefault(topic, []).append(ns)
    seen: dict[str, int] = {}
    wall, log, rx = [], [], []
    for w, topic, stamp in got:
        k = seen.get(topic, 0)
        seen[topic] = k + 1
        wall.append(w)
        rx.append(stamp / 1e9)
        log.append(by_topic[topic][k] / 1e9)
    err_s = _within(np.array(wall), np.array(log))
    err_rx = _within(np.array(rx), np.array(log))
    own = next((ln.split("; ", 1)[-1] for ln in err.splitlines() if "lateness" in ln), "?")
    if trace:
        own += "\n" + _breakdown(recorded, got, sent)
    shares = float(np.mean(err_s <= 2e-3)), float(np.mean(err_rx <= 2e-3))
    return *shares, float(np.percentile(err_s, 99)), float(err_s.max()), own


def _wakeups(rounds: int, seconds: float = 5.0, period_s: float = 0.02) -> None:
    """Scheduler wake-up lateness alone (no ROS): a thread due every ``period_s``, sleeping to the due time or
    to 0.5 / 1.5 ms before it and spinning, at the default or a 0.1 ms slice; variants alternate."""

    def run(slice_ns: int, spin_s: float) -> tuple[float, float, float]:
        request_short_slice(slice_ns)
        late = []
        cpu0, t0 = time.process_time(), time.monotonic() + period_s
        for k in range(round(seconds / period_s)):
            target = t0 + k * period_s
            now = time.monotonic()
            if target - spin_s > now:
                time.sleep(target - spin_s - now)
            while time.monotonic() < target:
                pass
            late.append(time.monotonic() - target)
        return float(np.mean(np.array(late) <= 1e-3)), float(np.percentile(late, 99)), time.process_time() - cpu0

    rows: dict[tuple[int, float], list[tuple[float, float, float]]] = {}
    for r in range(rounds):
        for key in [(sl, spin) for sl in (0, MIN_SLICE_NS) for spin in (0.0, 5e-4, 1.5e-3)]:
            rows.setdefault(key, []).append(run(*key))
            share, p99, cpu = rows[key][-1]
            print(
                f"round {r} slice {'0.1 ms ' if key[0] else 'default'} spin {key[1] * 1e3:.1f} ms: "
                f"{share * 100:5.1f} % woke <= 1 ms late, p99 {p99 * 1e3:6.2f} ms, CPU {cpu / seconds * 100:.1f} % | "
                f"load {os.getloadavg()[0]:.1f}",
                flush=True,
            )
    print("median over rounds:")
    for (sl, spin), v in rows.items():
        a = np.array(v)
        print(
            f"  slice {'0.1 ms ' if sl else 'default'} spin {spin * 1e3:.1f} ms: {np.median(a[:, 0]) * 100:5.1f} % "
            f"(rounds {a[:, 0].min() * 100:.1f}-{a[:, 0].max() * 100:.1f}), p99 {np.median(a[:, 1]) * 1e3:.2f} ms, "
            f"CPU {np.median(a[:, 2]) / seconds * 100:.1f} %"
        )


def _children_cpu_s() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bag", type=Path, help="bag to replay (default: record one)")
    ap.add_argument("--seconds", type=float, default=5.0, help="length of the recorded bag (s)")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--compare", action="append", default=[], metavar="NAME=DIR", help="another checkout")
    ap.add_argument(
        "--listener-slice",
        choices=("default", "short", "both"),
        default="default",
        help="the listener's threads at the default or a 0.1 ms scheduler slice (both: alternate)",
    )
    ap.add_argument("--drop-topic", action="append", default=[], metavar="TOPIC", help="replay without it")
    ap.add_argument("--wakeups", action="store_true", help="only the scheduler wake-up test (no ROS)")
    ap.add_argument("--trace", action="store_true", help="time every publish call: where late intervals come from")
    args = ap.parse_args()
    if args.wakeups:
        _wakeups(args.rounds)
        return
    import rclpy
    import ros_harness
    from compander_sim_node.replay import iter_messages, open_bag

    lease = ros_harness.claim_domain_id()
    ros_harness.apply_process_env(lease.domain_id)
    base_env = ros_harness.localhost_env(lease.domain_id)
    variants = {"this": base_env}
    for spec in args.compare:
        name, _, root = spec.partition("=")
        env = dict(base_env)
        paths = [str(Path(root) / "compander_model"), str(Path(root) / "compander_sim_node")]
        env["PYTHONPATH"] = os.pathsep.join([*paths, env.get("PYTHONPATH", "")])
        variants[name] = env
    with tempfile.TemporaryDirectory() as tmp:
        bag = args.bag or _record(Path(tmp) / "bench_replay", args.seconds)
        plan = open_bag(str(bag))
        if args.drop_topic:
            if set(args.drop_topic) - set(plan.topics):
                raise SystemExit(f"--drop-topic: the bag has {', '.join(plan.topics)}")
            plan = open_bag(str(bag), topics=[t for t in plan.topics if t not in args.drop_topic])
        recorded = list(iter_messages(plan))
        rclpy.init(domain_id=lease.domain_id)
        node = rclpy.create_node("bench_replay_listener")
        slices = {"default": (0,), "short": (MIN_SLICE_NS,), "both": (0, MIN_SLICE_NS)}[args.listener_slice]
        runs = [(name, sl) for name in variants for sl in slices]
        label = {(n, sl): n + ("/short" if sl and len(slices) > 1 else "") for n, sl in runs}
        results: dict[tuple[str, int], list[tuple[float, ...]]] = {k: [] for k in runs}
        when = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
        print(f"{bag}: {len(recorded)} messages; {os.cpu_count()} cores; {when}")
        try:
            for r in range(args.rounds):
                for name, sl in runs:
                    for tid in os.listdir("/proc/self/task") if len(slices) > 1 or sl else ():
                        request_short_slice(sl, int(tid))  # the listener's threads (rclpy's, DDS's)
                    cpu0 = _children_cpu_s()
                    within, within_rx, p99, worst, own = _replay_once(
                        node, plan, recorded, bag, variants[name], args.trace, bool(args.drop_topic)
                    )
                    cpu = _children_cpu_s() - cpu0
                    results[(name, sl)].append((within, within_rx, p99, worst, cpu))
                    print(
                        f"round {r} {label[(name, sl)]:>8}: within 2 ms {within * 100:5.1f} % (DDS stamps "
                        f"{within_rx * 100:5.1f} %), "
                        f"p99 {p99 * 1e3:5.2f} ms, max {worst * 1e3:6.2f} ms, replay CPU {cpu:.2f} s | {own} | "
                        f"load {os.getloadavg()[0]:.1f}",
                        flush=True,
                    )
        finally:
            node.destroy_node()
            rclpy.try_shutdown()
            lease.release()
    print("median over rounds:")
    for key, rows in results.items():
        within, within_rx, p99, worst, cpu = np.median(np.array(rows), axis=0)
        spread = f"{min(r[0] for r in rows) * 100:.1f}-{max(r[0] for r in rows) * 100:.1f}"
        spread_rx = f"{min(r[1] for r in rows) * 100:.1f}-{max(r[1] for r in rows) * 100:.1f}"
        print(
            f"  {label[key]:>10}: within 2 ms {within * 100:5.1f} % (rounds {spread} %; DDS stamps "
            f"{within_rx * 100:5.1f} %, rounds {spread_rx} %), p99 {p99 * 1e3:5.2f} ms, "
            f"max {worst * 1e3:6.2f} ms, replay CPU {cpu:.2f} s"
        )


if __name__ == "__main__":
    main()
