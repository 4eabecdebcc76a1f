"""The replay's scheduling requests (pure: no ROS): a short EEVDF slice for the publishing thread, SCHED_BATCH
for the reader thread, and a real-time policy set from outside (chrt) left alone."""

from __future__ import annotations

import os
import sys
import threading
from pathlib import Path

import pytest
from compander_sim_node.pacing import MAX_SLICE_NS, MIN_SLICE_NS, demote_to_batch, request_short_slice

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="Linux scheduling calls")


def _in_thread(fn):
    """Run ``fn`` in a fresh thread (scheduling attributes are per thread); return its result."""
    out = []
    t = threading.Thread(target=lambda: out.append(fn()))
    t.start()
    t.join()
    return out[0]


def _slice_ns() -> int | None:
    """The calling thread's slice as the kernel reports it (None where /proc does not show it)."""
    sched = Path("/proc/thread-self/sched")
    for line in sched.read_text().splitlines() if sched.exists() else ():
        if line.startswith("se.slice"):
            return int(line.split()[-1])
    return None


def _supported() -> bool:
    """The kernel honours a requested slice (Linux >= 6.12 with /proc sched statistics)."""
    return _in_thread(lambda: request_short_slice() and _slice_ns() == MIN_SLICE_NS)


def test_short_slice_is_set_inherited_and_given_back():
    def run():
        default = _slice_ns()
        ok = request_short_slice()
        mine = _slice_ns()
        child = _in_thread(_slice_ns)  # threads started afterwards (the middleware's) inherit it
        ok_back = request_short_slice(0)
        return ok, ok_back, default, mine, child, _slice_ns(), os.sched_getscheduler(0)

    ok, ok_back, default, mine, child, back, policy = _in_thread(run)
    assert ok and ok_back and policy == os.SCHED_OTHER
    if _supported():
        assert mine == child == MIN_SLICE_NS
        assert back == default != MIN_SLICE_NS
    else:  # before 6.12 the kernel accepts the request and ignores it
        assert mine == child == back == default


@pytest.mark.parametrize(
    ("value", "expected"),
    [(1, MIN_SLICE_NS), (MIN_SLICE_NS - 1, MIN_SLICE_NS), (250_000, 250_000), (10**18, MAX_SLICE_NS), (2**70, 10**8)],
)
def test_slice_out_of_range_is_clamped(value, expected):
    got = _in_thread(lambda: request_short_slice(value) and _slice_ns())
    assert got == (expected if _supported() else _in_thread(_slice_ns))


@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_slice_not_a_number_is_refused(value):
    with pytest.raises((ValueError, OverflowError)):
        request_short_slice(value)


def test_reader_thread_runs_batch_and_keeps_it():
    def run():
        assert demote_to_batch()
        # a thread that is not SCHED_OTHER keeps its policy: neither call changes it
        return os.sched_getscheduler(0), request_short_slice(), demote_to_batch(), os.sched_getscheduler(0)

    before, slice_ok, again, after = _in_thread(run)
    assert before == after == os.SCHED_BATCH
    assert not slice_ok and not again
