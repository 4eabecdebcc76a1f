"""Replay a rosbag2 MCAP bag (ours, or one ``ros2 bag record -s mcap`` wrote) with its original timing.

    replay BAG [--rate F] [--loop] [--topics T ...] [--start-offset S] [--clock | --no-clock]
               [--clock-rate HZ] [--wait-subscribers N] [--wait-timeout S] [--delay S]

Everything is checked before the first publisher exists: the path, metadata.yaml, every file's index and
every chunk (CRC, decompression, message counts), the topics asked for, and that each type is importable.
A bad input gets one line on stderr and exit status 2; nothing is published.

Messages are republished as recorded (the serialized CDR bytes, ``publish_raw``), each at
``start + (log_time - t0) / rate`` on the monotonic clock, so the schedule does not drift; a reader thread
loads, decompresses and CRC-checks chunks ahead of the schedule (the bag room's log-time read: C code that
releases the GIL, then a lean walk over the chunk's records) and hands the messages over in batches, so the
publishing thread only waits and publishes. With ``--clock``
(default) ``/clock`` carries the bag time at ``--clock-rate`` Hz and a recorded ``/clock`` topic is not
replayed. Topics recorded transient-local (the fault state) also get, at a start offset, the last message
before the offset. SIGINT / SIGTERM stop the replay cleanly (exit status 0).
"""

from __future__ import annotations

import argparse
import collections
import importlib
import math
import queue
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from compander_model.cli_args import OneLineParser, UsageError, float_in, int_in, print_error
from compander_model.rosbag2 import Bag, BagError, QosProfile
from compander_model.rosbag2 import open_bag as open_room_bag

from . import bag_tools as bt
from .bag_qos import qos_from_dict
from .signals import stop_event

PROG = "replay"
NODE_NAME = "compander_replay"
CLOCK_TOPIC = "/clock"
MIN_DEPTH = 100  # history depth of the replay publishers (see Player._qos)
ACK_TIMEOUT_S = 2.0  # at the end, longest wait for reliable subscribers to acknowledge
NS = 1_000_000_000
LOOKAHEAD = 512  # messages read ahead of the schedule (~2 s at the defaults)
BATCH = 64  # messages per hand-over from the reader thread to the publishing one
_END = object()
SWITCH_INTERVAL_S = 0.0005  # GIL hand-over to the publishing thread while the reader parses a chunk
SPIN_S = 0.0015  # busy-wait this close to a message's due time instead of sleeping
LATENESS_KEEP = 1 << 17  # publish lateness samples kept for the p99 report (Player.lateness)
# argument ranges: wide, but no value may overflow a timer, a time stamp or the schedule
RATE = float_in(1e-6, 1e6)
CLOCK_RATE = float_in(1e-3, 1e4)
SECONDS = float_in(0.0, 1e9)  # ~31 years
SUBSCRIBERS = int_in(0, 10_000)


def _fail(message: str) -> int:
    return print_error(PROG, message)


def build_parser() -> argparse.ArgumentParser:
    p = OneLineParser(prog=PROG, description="Replay a rosbag2 MCAP bag with its original timing.")
    p.add_argument("bag", help="bag directory (with metadata.yaml) or a single .mcap file")
    p.add_argument("--rate", type=RATE, default=1.0, help="rate factor (default 1; 1e-6 to 1e6)")
    p.add_argument("--loop", action="store_true", help="play again from the start when done")
    p.add_argument("--topics", nargs="+", metavar="T", help="replay only these topics")
    p.add_argument("--start-offset", type=SECONDS, default=0.0, metavar="S", help="skip the first S seconds")
    p.add_argument("--clock", action=argparse.BooleanOptionalAction, default=True, help="publish /clock")
    p.add_argument("--clock-rate", type=CLOCK_RATE, default=100.0, metavar="HZ", help="/clock rate (default 100)")
    p.add_argument("--wait-subscribers", type=SUBSCRIBERS, default=0, metavar="N", help="wait for N subscribers/topic")
    p.add_argument("--wait-timeout", type=SECONDS, default=10.0, metavar="S", help="max wait for subscribers")
    p.add_argument("--delay", type=SECONDS, default=0.0, metavar="S", help="sleep S seconds before playing")
    return p


# ------------------------------------------------------------------------------------- validation


@dataclass
class Topic:
    name: str
    type: str
    qos: list[QosProfile]
    count: int = 0
    msg_class: Any = None


@dataclass
class Plan:
    bag: Bag
    topics: dict[str, Topic]
    start_ns: int
    end_ns: int
    offset_ns: int
    notes: list[str] = field(default_factory=list)

    @property
    def files(self) -> list[Path]:
        return self.bag.files

    @property
    def latched(self) -> set[str]:
        return {t.name for t in self.topics.values() if any(q.get("durability") == "transient_local" for q in t.qos)}


def _import_type(type_name: str) -> Any:
    pkg, ns, name = bt.split_type_name(type_name)
    try:
        return getattr(importlib.import_module(f"{pkg}.{ns}"), name)
    except (ImportError, AttributeError):
        raise BagError(f"message type {type_name} is not importable (is {pkg} installed and sourced?)") from None


def open_bag(bag: str, topics: list[str] | None = None, start_offset_s: float = 0.0, clock: bool = True) -> Plan:
    """Validate ``bag`` completely (the bag room's reader, then every message once: all CRCs) and return what
    to play. Raises BagError (one-line message)."""
    room = open_room_bag(bag)
    room.verify()
    found = {t.name: Topic(t.name, t.type, t.offered_qos_profiles, t.message_count) for t in room.topics.values()}
    notes = []
    if topics:
        wanted = [t if t.startswith("/") else "/" + t for t in topics]
        unknown = [t for t in wanted if t not in room.topics]
        if unknown:
            raise BagError(f"unknown topic(s) {', '.join(unknown)}; the bag has: {', '.join(sorted(room.topics))}")
        found = {t: found[t] for t in wanted}
    if clock and CLOCK_TOPIC in found:
        del found[CLOCK_TOPIC]
        notes.append("the recorded /clock is not replayed: /clock is generated (use --no-clock to replay it)")
    if not found:
        raise BagError(f"{bag}: nothing to replay (no topics)")
    if not room.message_count or not any(t.count for t in found.values()):
        raise BagError(f"{bag}: the bag holds no messages")
    for t in found.values():
        t.msg_class = _import_type(t.type)
    start, end = room.start_ns, room.end_ns
    offset_ns = round(start_offset_s * NS)
    if offset_ns > end - start:
        raise BagError(f"start offset {start_offset_s:g} s is beyond the bag's duration {(end - start) / NS:g} s")
    return Plan(room, found, start, end, offset_ns, notes)


# ------------------------------------------------------------------------------------------ playing


def iter_messages(plan: Plan) -> Iterator[tuple[str, int, bytes]]:
    """(topic, log_time_ns, data) of the selected topics in log-time order, file after file (chunk CRCs
    checked again: a file changed after validation raises BagError)."""
    for m in plan.bag.messages(topics=list(plan.topics), log_time_order=True):
        yield m.topic, m.log_time_ns, m.data


class Player:
    def __init__(self, node: Any, plan: Plan, rate: float, clock: bool, clock_rate: float, stop: threading.Event):
        from rosgraph_msgs.msg import Clock

        self.node, self.plan, self.rate, self.stop = node, plan, rate, stop
        self.pubs = {t.name: node.create_publisher(t.msg_class, t.name, self._qos(t)) for t in plan.topics.values()}
        self._clock_cls = Clock
        self.clock_pub = node.create_publisher(Clock, CLOCK_TOPIC, 10) if clock else None
        self.clock_period = 1.0 / clock_rate
        self.published = 0
        # publish lateness (s) of the most recent LATENESS_KEEP messages: bounded under --loop (a list grew by
        # ~35 MB/h), enough for a p99; the worst over the whole replay is kept apart
        self.lateness: collections.deque[float] = collections.deque(maxlen=LATENESS_KEEP)
        self.worst_lateness = 0.0

    @staticmethod
    def _qos(t: Topic) -> Any:
        """The recorded (first offered) QoS; volatile topics get a history of at least MIN_DEPTH. The depth is
        local to the publisher (not part of QoS matching), and a deeper history keeps a briefly slow reliable
        subscriber from losing samples that keep-last would overwrite before they are acknowledged. Transient-local
        topics (the fault state) keep their depth, so a late subscriber still gets only the last sample(s)."""
        from rclpy.qos import DurabilityPolicy, QoSProfile

        qos = qos_from_dict(t.qos[0]) if t.qos else QoSProfile(depth=MIN_DEPTH)
        if qos.durability != DurabilityPolicy.TRANSIENT_LOCAL:
            qos.depth = max(qos.depth, MIN_DEPTH)
        return qos

    def wait_for_acks(self, timeout_s: float) -> bool:
        """Before the publishers go away: wait until reliable subscribers have acknowledged everything sent
        (deleting a DDS writer drops samples still in flight)."""
        from rclpy.duration import Duration

        deadline = time.monotonic() + timeout_s
        for pub in self.pubs.values():
            left = max(0.0, deadline - time.monotonic())
            if not pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9))):
                return False
        return True

    def wait_for_subscribers(self, n: int, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while not self.stop.is_set():
            if all(p.get_subscription_count() >= n for p in self.pubs.values()):
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.02)
        return False

    def _publish_clock(self, bag_ns: int) -> None:
        msg = self._clock_cls()
        msg.clock.sec, msg.clock.nanosec = divmod(int(bag_ns), NS)
        assert self.clock_pub is not None
        self.clock_pub.publish(msg)

    def _wait_until(self, target: float, t0_bag: int, wall0: float) -> bool:
        """Sleep until monotonic ``target``, publishing /clock on its ticks; False if stopped."""
        while True:
            if self.stop.is_set():
                return False
            now = time.monotonic()
            due = now >= target
            # a tick that fell due less than a period ago waits until the messages due now are out
            if (
                self.clock_pub is not None
                and now >= self._next_tick
                and not (due and now < self._next_tick + self.clock_period)
            ):
                self._publish_clock(t0_bag + round((now - wall0) * self.rate * NS))
                self._next_tick += self.clock_period * max(1, math.ceil((now - self._next_tick) / self.clock_period))
            if due:
                return True
            # Sleep, but wake SPIN_S before a message is due and spin from there. Alone, a spinning thread
            # wakes later on a loaded machine (bench/bench_replay.py --wakeups), but end to end the replay was
            # more punctual with the spin than without it (docs/recording.md, Replay timing). /clock ticks need
            # no such precision.
            wake = target - SPIN_S
            if self.clock_pub is not None:
                wake = min(wake, self._next_tick)
            if wake > now:
                time.sleep(min(wake - now, 0.05))

    def _reader(self, out: queue.Queue, done: threading.Event) -> None:
        """Read the bag into ``out`` in batches of about BATCH messages (at most LOOKAHEAD ahead): chunk
        loading, decompression and CRCs happen here, off the publishing thread, and this thread wakes once per
        batch, not once per message. Ends with _END, or an exception object."""

        def put(item: object) -> bool:
            while not done.is_set():
                try:
                    out.put(item, timeout=0.1)
                    return True
                except queue.Full:
                    continue
            return False

        try:
            batch: list[tuple[str, int, bytes]] = []
            for item in iter_messages(self.plan):
                # batches end between log times: a burst of same-time messages never waits for a hand-over,
                # and this thread, woken by the hand-over, reads while the publishing one waits for the next
                if len(batch) >= BATCH and (item[1] != batch[-1][1] or len(batch) >= LOOKAHEAD):
                    if not put(batch):
                        return
                    batch = []
                batch.append(item)
            if batch and not put(batch):
                return
            put(_END)
        except Exception as exc:
            put(exc)

    def play_once(self) -> bool:
        """One pass over the bag; False if stopped. A reader thread keeps up to LOOKAHEAD messages ready;
        this thread only waits and publishes."""
        plan = self.plan
        t0 = plan.start_ns + plan.offset_ns
        latched = plan.latched
        pending: dict[str, bytes] = {}
        ahead: queue.Queue = queue.Queue(maxsize=max(1, LOOKAHEAD // BATCH))
        done = threading.Event()
        reader = threading.Thread(target=self._reader, args=(ahead, done), name="bag-reader", daemon=True)
        reader.start()
        wall0 = time.monotonic()
        self._next_tick = wall0
        started = False
        due_ns, target = -1, wall0
        batch: list[tuple[str, int, bytes]] = []
        i = 0
        try:
            while True:
                if i == len(batch):
                    try:
                        got = ahead.get(timeout=0.1)
                    except queue.Empty:
                        if self.stop.is_set():
                            return False
                        continue
                    if got is _END:
                        break
                    if isinstance(got, Exception):
                        raise got
                    batch, i = got, 0
                    continue
                topic, log_ns, data = batch[i]
                i += 1
                if log_ns < t0:
                    if topic in latched:
                        pending[topic] = data
                    continue
                if not started:
                    started = True
                    wall0 = time.monotonic()
                    self._next_tick = wall0
                    for name, buf in pending.items():
                        self.pubs[name].publish(buf)
                        self.published += 1
                if log_ns != due_ns:
                    # a new log time: one wake-up, then the messages recorded at that time (a block's waveform
                    # topics) go out back to back, no /clock tick or clock read between them
                    due_ns = log_ns
                    target = wall0 + (log_ns - t0) / NS / self.rate
                    if not self._wait_until(target, t0, wall0):
                        return False
                self.pubs[topic].publish(data)
                late = time.monotonic() - target
                self.lateness.append(late)
                self.worst_lateness = max(self.worst_lateness, late)
                self.published += 1
            return not self.stop.is_set()
        finally:
            done.set()
            reader.join(timeout=5)

    def lateness_report(self) -> str:
        if not self.lateness:
            return "no messages"
        late = sorted(self.lateness)
        p99 = late[min(len(late) - 1, int(0.99 * len(late)))]
        return (
            f"publish lateness p99 {p99 * 1e3:.2f} ms (last {len(late)} messages), "
            f"max {self.worst_lateness * 1e3:.2f} ms"
        )


def main(argv: list[str] | None = None) -> int:
    if argv is None:
        argv = sys.argv[1:]
    from rclpy.utilities import remove_ros_args

    ros_argv = list(argv)
    try:
        args = build_parser().parse_args(remove_ros_args([PROG, *argv])[1:])
    except UsageError as exc:
        return _fail(str(exc))
    except SystemExit as exc:  # --help
        return int(exc.code or 0)
    stop = stop_event()
    try:
        plan = open_bag(args.bag, args.topics, args.start_offset, args.clock)
    except BagError as exc:
        return _fail(str(exc))
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    sys.setswitchinterval(SWITCH_INTERVAL_S)
    rclpy.init(args=[PROG, *ros_argv], signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node(NODE_NAME)
    log = node.get_logger()
    try:
        for note in plan.notes:
            log.info(note)
        player = Player(node, plan, args.rate, args.clock, args.clock_rate, stop)
        if args.wait_subscribers and not player.wait_for_subscribers(args.wait_subscribers, args.wait_timeout):
            if not stop.is_set():
                log.warning(f"not every topic has {args.wait_subscribers} subscriber(s) after {args.wait_timeout:g} s")
        if args.delay and not stop.is_set():
            stop.wait(args.delay)
        log.info(
            f"replaying {sum(t.count for t in plan.topics.values())} messages on {len(plan.topics)} topics "
            f"from {plan.bag.path} at rate {args.rate:g}{' (loop)' if args.loop else ''}"
        )
        t_play = time.monotonic()
        while not stop.is_set():
            if not player.play_once() or not args.loop:
                break
        played = time.monotonic() - t_play
        if not player.wait_for_acks(ACK_TIMEOUT_S):
            log.warning(f"not every reliable subscriber acknowledged the last messages within {ACK_TIMEOUT_S:g} s")
        log.info(f"published {player.published} messages in {played:.3f} s; {player.lateness_report()}")
        return 0
    except Exception as exc:
        print(f"{PROG}: error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    sys.exit(main())
