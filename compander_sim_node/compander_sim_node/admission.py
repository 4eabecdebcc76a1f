"""Admission control of the service side: bounded work per second, so services never starve the stream.

Two token buckets, both refilled with the wall clock (time.monotonic_ns):
- service time: requests may use at most ``busy_fraction`` of the wall clock sustained and ``burst_s`` at once (the
  serving thread's CPU time per admitted request, time.thread_time_ns: waiting for the model lock does not count;
  rclpy's own take / deserialise / respond is not charged, else answering a flood of refusals alone would keep the
  bucket empty and lock every client out). A model change costs 0.2-0.5 s of it
  (the stability check, then Simulator.prepare builds the new discretisation and mesh excitation, so the stream
  thread only swaps them in), so a person's sequence of a few changes fits in the burst while a client sending
  them back to back gets ``busy_fraction``. When the bucket is empty a request is answered at once with an
  "overloaded" refusal that costs microseconds;
- model changes (inject, clear, setpoint): at most ``changes_per_s`` sustained, ``change_burst`` at once (a change
  the stream could not find prepared, e.g. after the operating point moved, costs it a rediscretisation).
And a feedback: while the stream is behind its schedule by more than ``max_behind_s`` (``behind_s()``, e.g. on a
machine whose other jobs leave the node too little CPU) and services were busy (more than half the burst used, or
a change taken within the last second), changes that rebuild the model are refused until it has caught up, so a
hammering client does not take CPU from a stream that is already late (a single change on a loaded machine still
goes through).
"""

from __future__ import annotations

import threading
import time

NS = 1_000_000_000


class TokenBucket:
    """``rate`` tokens per second, at most ``capacity``; ``take(n)`` fails (False) when fewer than n are left."""

    def __init__(self, rate: float, capacity: float, clock=time.monotonic_ns):
        self.rate = float(rate)
        self.capacity = float(capacity)
        self._clock = clock
        self._tokens = self.capacity
        self._t = clock()

    def _refill(self) -> None:
        now = self._clock()
        self._tokens = min(self.capacity, self._tokens + (now - self._t) * self.rate / NS)
        self._t = now

    def available(self) -> float:
        self._refill()
        return self._tokens

    def take(self, n: float = 1.0) -> bool:
        self._refill()
        if self._tokens < n:
            return False
        self._tokens -= n
        return True

    def charge(self, n: float) -> None:
        """Spend ``n`` tokens that were used already (may go negative: later requests wait for the refill)."""
        self._refill()
        self._tokens -= n

    def wait_s(self, n: float = 1.0) -> float:
        """Seconds until ``n`` tokens are available."""
        return max(0.0, (n - self.available()) / self.rate)


class Admission:
    """Counts refusals; ``refusal()`` before the work, ``done(ns)`` after it, ``change_refusal()`` for changes."""

    def __init__(
        self,
        busy_fraction=0.25,
        burst_s=2.0,
        changes_per_s=10.0,
        change_burst=20.0,
        behind_s=lambda: 0.0,
        max_behind_s=0.25,
        clock=time.monotonic_ns,
    ):
        # service time in ns: busy_fraction of every wall second, at most burst_s worth at once
        self._busy = TokenBucket(busy_fraction * NS, burst_s * NS, clock)
        self._changes = TokenBucket(changes_per_s, change_burst, clock)
        self._behind_s, self.max_behind_s = behind_s, float(max_behind_s)
        self._clock, self._last_change = clock, None
        self.refused = 0

    def refusal(self) -> str | None:
        """Reason to refuse a request now (service time used up), or None."""
        if self._busy.available() > 0.0:
            return None
        self.refused += 1
        wait = self._busy.wait_s(1)
        return f"overloaded: service work is capped so the stream keeps its deadline; retry in {wait:.3f} s"

    def done(self, elapsed_ns: int) -> None:
        self._busy.charge(elapsed_ns)

    def change_refusal(self, rebuilds: bool = True) -> str | None:
        """Reason to refuse a model change now (too many changes per second, or the stream is late, services were
        busy and the change ``rebuilds`` the model), or None (one change taken). A change that rebuilds nothing
        (e.g. a slower real_time_factor, which is what a late stream may need) is not held back by the lateness."""
        now = self._clock()
        recent = self._last_change is not None and now - self._last_change < NS
        busy = recent or self._busy.available() < 0.5 * self._busy.capacity
        behind = self._behind_s() if rebuilds and busy else 0.0
        if behind > self.max_behind_s:
            self.refused += 1
            return (
                f"overloaded: the stream is {behind:.3f} s behind its schedule and services were busy; "
                "retry when it has caught up"
            )
        if self._changes.take():
            self._last_change = now
            return None
        self.refused += 1
        return (
            f"overloaded: at most {self._changes.rate:g} model changes per second "
            f"({self._changes.capacity:g} at once); retry in {self._changes.wait_s():.3f} s"
        )


class HandOffLock:
    """The model lock: the stream holds it for one block, a service for one commit. A plain Lock lets the
    stream, which releases and re-acquires it in a loop while catching up, starve a waiting service; here
    the stream calls ``yield_to_waiters()`` between blocks and a waiting service goes first."""

    def __init__(self):
        self._lock = threading.Lock()
        self._count_lock = threading.Lock()
        self._waiting = 0

    def __enter__(self):
        with self._count_lock:
            self._waiting += 1
        self._lock.acquire()
        with self._count_lock:
            self._waiting -= 1
        return self

    def __exit__(self, *exc) -> None:
        self._lock.release()

    def yield_to_waiters(self, limit_s: float = 0.002) -> None:
        """Let every thread that waits for the lock now take it first (at most ``limit_s``)."""
        end = time.monotonic() + limit_s
        while self._waiting and time.monotonic() < end:
            time.sleep(0.0001)
