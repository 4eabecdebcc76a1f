"""Block pacing against a monotonic reference: block k is due at t0 + (k - k0) * block / rtf.

The schedule is computed from the anchor, never by accumulating sleeps, so there is no drift. A late
block is still produced (never dropped) and counted; the caller produces due blocks back to back.
"""

from __future__ import annotations

import ctypes
import math
import os
import platform
import sys
import threading
from collections import deque

import numpy as np

LATENESS_WINDOW = 4096  # blocks kept for the percentile statistics
MIN_TICK_NS = 1_000_000  # shortest overrun threshold: above rtf 20 (at 0.02 s blocks) blocks are < 1 ms apart
MAX_PERIOD_NS = 2**62  # a block period must be a representable int64 nanosecond count


class Pacer:
    """Schedule and lateness bookkeeping for one block size; rtf 0 means 'as fast as possible'."""

    def __init__(self, block_ns: int, rtf: float, min_tick_ns: int = MIN_TICK_NS):
        self.block_ns = int(block_ns)  # wall duration of one block at rtf 1
        self.rtf = self._checked(rtf)
        self.min_tick_ns = int(min_tick_ns)
        self.overruns = 0  # blocks finished more than one tick (block period, >= min tick) after due
        self.last_lateness_ns = 0
        self.max_lateness_ns = 0
        self._lateness = deque(maxlen=LATENESS_WINDOW)
        self._t0 = None
        self._k0 = 0

    @property
    def anchored(self) -> bool:
        return self._t0 is not None

    def period_ns(self) -> int:
        """Wall time between two blocks at the current rtf (0 when unpaced)."""
        return 0 if self.rtf == 0.0 else round(self.block_ns / self.rtf)

    def tick_ns(self) -> int:
        """Block period, at least the minimum tick: the overrun threshold (0 when unpaced)."""
        period = self.period_ns()
        return 0 if period == 0 else max(period, self.min_tick_ns)

    def anchor(self, t0_ns: int, k: int) -> None:
        """Block ``k`` is due at ``t0_ns``; later blocks follow at the block period."""
        self._t0, self._k0 = int(t0_ns), int(k)

    def set_rtf(self, rtf: float) -> None:
        """New pacing; the schedule is re-anchored at the next call of the timer."""
        self.rtf = self._checked(rtf)
        self._t0 = None

    def _checked(self, rtf) -> float:
        """``rtf`` if it gives a representable block period (the node's parameter check is the first line)."""
        rtf = float(rtf)
        if rtf != 0.0 and not (math.isfinite(rtf) and rtf > 0.0 and self.block_ns / rtf < MAX_PERIOD_NS):
            raise ValueError(f"real_time_factor {rtf:g} gives no representable block period")
        return rtf

    def due_ns(self, k: int) -> int:
        if self.rtf == 0.0:
            return self._t0
        return self._t0 + round((k - self._k0) * self.block_ns / self.rtf)

    def is_due(self, k: int, now_ns: int) -> bool:
        return self.rtf == 0.0 or now_ns >= self.due_ns(k)

    def note_done(self, k: int, now_ns: int) -> None:
        """Block ``k`` was handed to the middleware at ``now_ns``."""
        if self.rtf == 0.0:
            return
        late = now_ns - self.due_ns(k)
        self.last_lateness_ns = late
        self.max_lateness_ns = max(self.max_lateness_ns, late)
        self._lateness.append(late)
        if late > self.tick_ns():
            self.overruns += 1

    def lag_ns(self, k_next: int, now_ns: int) -> int:
        """How far behind schedule the next block is (0 when on time or unpaced)."""
        if self.rtf == 0.0 or not self.anchored:
            return 0
        return max(0, now_ns - self.due_ns(k_next))

    def lateness_percentiles(self, q=(50.0, 99.0)) -> tuple[float, ...]:
        """Percentiles (ns) of the lateness of the last LATENESS_WINDOW paced blocks."""
        if not self._lateness:
            return tuple(0.0 for _ in q)
        return tuple(float(v) for v in np.percentile(np.fromiter(self._lateness, float), q))

    def reset_max(self) -> None:
        """Start a new window for ``max_lateness_ns`` (the percentile window slides on its own)."""
        self.max_lateness_ns = 0


# --------------------------------------------------------------------------- thread scheduling (Linux)

_SCHED_SETATTR = {"x86_64": 314, "aarch64": 274, "armv7l": 380, "ppc64le": 355, "riscv64": 274}
MIN_SLICE_NS = 100_000  # the kernel's range for a requested slice: 0.1 .. 100 ms
MAX_SLICE_NS = 100_000_000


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
    """Ask the kernel for a short time slice for thread ``tid`` (0: the calling one; SCHED_OTHER, its nice value
    unchanged; threads it starts afterwards inherit it). ``slice_ns`` 0 gives the default slice back; others
    are clamped to 0.1 .. 100 ms.

    Since Linux 6.12 the fair scheduler (EEVDF) reads ``sched_runtime`` of a SCHED_OTHER thread as its
    requested slice: a waking thread with a shorter slice than the running one preempts it at once instead of
    waiting for the running slice (~1.5-3 ms on a busy machine) to end. For a thread that sleeps until a deadline
    and then works briefly that is the wake-up latency. Needs no privilege; older kernels accept and ignore it.
    False where the call does not exist (not Linux, unknown architecture) or is refused, and for a thread that
    is not SCHED_OTHER (e.g. started under ``chrt -f``: a real-time policy is kept)."""
    nr = _SCHED_SETATTR.get(platform.machine())
    if nr is None or not sys.platform.startswith("linux"):
        return False
    try:
        if os.sched_getscheduler(tid) != os.SCHED_OTHER:  # real-time (chrt) or batch/idle: leave it as it is
            return False
        libc = ctypes.CDLL(None, use_errno=True)
        attr = _SchedAttr(
            size=ctypes.sizeof(_SchedAttr),
            sched_policy=os.SCHED_OTHER,
            sched_nice=os.getpriority(os.PRIO_PROCESS, tid or threading.get_native_id()),
            sched_runtime=min(max(int(slice_ns), MIN_SLICE_NS), MAX_SLICE_NS) if slice_ns else 0,
        )
        return libc.syscall(nr, tid, ctypes.byref(attr), 0) == 0
    except (OSError, AttributeError):
        return False


def demote_to_batch() -> bool:
    """Run the calling thread as SCHED_BATCH (same nice): throughput work that never wake-up-preempts the
    latency-critical threads. False where refused or unavailable, and for a thread that is not SCHED_OTHER."""
    try:
        if os.sched_getscheduler(0) != os.SCHED_OTHER:
            return False
        os.sched_setscheduler(0, os.SCHED_BATCH, os.sched_param(0))  # pid 0: the calling thread on Linux
        return True
    except (OSError, AttributeError):
        return False
